"""``adit images`` / ``adit reconstruct`` end to end on a synthetic run.

One module-scoped fixture renders 24 frames (640x360, the sim camera with its default mount
(0.15, 0, 0), LED on, textures on) every 0.5 m along the centre line of a straight 60 m highway
tunnel at 3.5 m height and writes them with :class:`~services.runtime.recorder.core.McapRecorder`
as a
run folder would hold them: ``CameraImage`` + ``CameraCalibration`` per frame, the camera
recorder's ``PoseStamped`` optical-frame pose at exposure, and the resolved config (with the
world spec) as ``adit.config`` metadata and ``config.json``, and the world's ground truth in
``truth/`` as ``adit mission`` writes it. ``adit reconstruct`` runs once on it.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from messages import codec
from messages.state import PoseStamped
from messages.topics import CAMERA_CALIBRATION, CAMERA_IMAGE, CAMERA_POSE, IMU
from services.inspection import report as report_mod
from services.inspection.report import REQUIRED_KEYS
from services.inspection.results import (
    REPORT_SCHEMA_VERSION,
    CentringSummary,
    ConfidenceClass,
    ConfidenceSummary,
    DistanceStats,
    Exports,
    GapResult,
    GroundTruthResult,
    PerImageResult,
    PoseSource,
    ReconstructionReport,
    RunSummary,
    ScaleUncertainty,
    SelectionSummary,
    StationResult,
    Surfaces,
    ThresholdScores,
    TieBin,
)
from services.inspection.sections import SectionSettings
from services.onboard.camera_recorder.core import camera_pose
from services.runtime.recorder.core import McapRecorder
from services.runtime.results import write_json
from services.tools.cli import main
from sim.pybullet_world import connect_direct, load_tunnel_into_pybullet
from sim.sensors.camera import Camera, CameraConfig
from sim.worlds.tunnel import highway_tunnel

N_FRAMES = 24
SPACING_M = 0.5
X0_M = 5.0
HEIGHT_M = 3.5
T0_NS = 1_000_000_000
MOUNT = (0.15, 0.0, 0.0)
CONFIG = {
    "profile": {"name": "synthetic"},
    "services": {
        "physics": {"kind": "sim.physics",
                    "params": {"world": {"kind": "highway", "length_m": 60.0}}},
        "camera": {"kind": "sim.camera",
                   "params": {"mount_position_b_m": list(MOUNT),
                              "mount_quat_b_xyzw": [0.0, 0.0, 0.0, 1.0]}},
    },
}


def _write(rec: McapRecorder, name: str, msg, t_ns: int) -> None:
    c = codec.codec_for(type(msg))
    rec.write(f"adit/test/{name}", c.encode(msg), codec.zenoh_encoding(c), t_ns)


@dataclass
class SynthRun:
    folder: Path
    t_w_opt: np.ndarray
    out: Path
    rc: int
    report: dict


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SynthRun]:
    folder = tmp_path_factory.mktemp("run")
    cid = connect_direct()
    world = highway_tunnel(60.0)
    world.export(folder / "truth", mesh_formats=("ply",))  # as adit mission does
    try:
        load_tunnel_into_pybullet(world, cid)
        cfg = CameraConfig(width=640, height=360, supersample=1, mount_position_b_m=MOUNT)
        cam = Camera(cid, cfg, seed=1)
        q_wb = np.array([0.0, 0.0, 0.0, 1.0])
        rec = McapRecorder(folder, "recording", config=CONFIG)
        ts = []
        for i in range(N_FRAMES):
            t_ns = T0_NS + i * 100_000_000
            body = np.array([X0_M + SPACING_M * i, 0.0, HEIGHT_M])
            rgb = cam.render(body, q_wb)
            t, q = camera_pose(body, q_wb, MOUNT)
            ts.append(t)
            _write(rec, CAMERA_IMAGE.name, cam.to_message(rgb, t_ns, "camera_front_optical"),
                   t_ns)
            _write(rec, CAMERA_CALIBRATION.name, cam.calibration(t_ns, "camera_front_optical"),
                   t_ns)
            _write(rec, CAMERA_POSE.name,
                   PoseStamped(t_ns=t_ns, frame_id="world", pos_f_m=tuple(map(float, t)),
                               q_fb=tuple(map(float, q))), t_ns + 1)
        rec.finish()
    finally:
        p.disconnect(physicsClientId=cid)
    (folder / "config.json").write_text(json.dumps(CONFIG))
    out = folder / "recon"
    # the settings from a file (a gate of 90 % instead of the defaults' 95 %)
    settings = folder / "sections.toml"
    settings.write_text("[sections]\nmin_coverage = 0.9\n")
    rc = main(["reconstruct", str(folder), "--out", str(out), "--no-progress",
               "--settings", str(settings)])
    report = json.loads((out / "report.json").read_text()) if rc == 0 else {}
    yield SynthRun(folder, np.array(ts), out, rc, report)


def test_images_export_writes_files_and_poses(synth: SynthRun, tmp_path: Path, capsys) -> None:
    exp = tmp_path / "export"
    assert main(["images", str(synth.folder), "--export", str(exp), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert f"{N_FRAMES} images" in text and "camera_pose" in text
    jpgs = sorted(exp.glob("*.jpg"))
    assert len(jpgs) == N_FRAMES
    assert all(f.read_bytes()[:2] == b"\xff\xd8" for f in jpgs)
    with (exp / "poses.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == N_FRAMES
    assert [r["file"] for r in rows] == [f.name for f in jpgs]
    pos = np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m")] for r in rows])
    np.testing.assert_allclose(pos, synth.t_w_opt, atol=1e-9)
    assert int(rows[1]["t_ns"]) - int(rows[0]["t_ns"]) == 100_000_000
    assert float(rows[0]["fx"]) > 0 and int(rows[0]["width"]) == 640
    js = json.loads((exp / "poses.json").read_text())
    assert js["pose_source"] == "camera_pose" and len(js["images"]) == N_FRAMES
    assert js["images"][0]["intrinsics"]["height"] == 360
    assert len(js["images"][0]["quaternion"]) == 4


def test_reconstruct_end_to_end(synth: SynthRun) -> None:
    assert synth.rc == 0
    r = synth.report
    for k in REQUIRED_KEYS:
        assert k in r, k
    assert r["images_total"] == N_FRAMES
    assert 2 <= r["images_selected"] < N_FRAMES
    assert r["overlap_min"] >= 0.7
    assert r["registered_images"] == r["images_selected"]
    assert r["points_sparse"] > 100
    assert r["reproj_rms_px_median"] < 2.0
    assert r["design_area_m2"] == pytest.approx(70.7, abs=1.0)
    assert r["stations"] and {"station_m", "area_m2", "area_error_pct", "measured",
                              "deviation_vs_design_m", "gaps", "true_area_m2",
                              "coverage_by_sector"} <= set(r["stations"][0])
    assert r["measurement_settings"]["min_coverage"] == 0.9
    assert r["measurement_settings_source"].endswith("sections.toml")
    # 12 m of flight looking ahead: the stations ahead (20, 25 m) are seen whole, the one
    # under the flight (15 m) only in part (not measured), and none inside the flown stretch
    # (5-17 m) is measured, so nothing is counted and the statistics say so (null)
    measured = [st for st in r["stations"] if st["measured"]]
    assert len(measured) >= 2
    for st in measured:
        assert st["coverage"] >= 0.9 and abs(st["area_error_pct"]) < 15.0
    counted = [st for st in r["stations"] if st["counted"]]
    assert r["stations_counted"] == len(counted)
    assert all(st["in_flown_stretch"] and st["measured"] for st in counted)
    if counted:
        assert r["area_error_pct_median"] <= r["area_error_pct_p95"] <= r["area_error_pct_max"]
    else:
        assert r["area_error_pct_median"] is None and r["area_error_pct_max"] is None
        assert any("not measured" in w for w in r["warnings"])
    assert 0.0 <= r["coverage_min"] <= 1.0
    for st in r["stations"]:
        # the as-built of this world is its design sweep: the truth is the design's area
        assert st["true_area_m2"] == pytest.approx(70.72, abs=0.01)
        if st["measured"]:
            assert st["area_error_pct"] == pytest.approx(
                100 * (st["area_m2"] - st["true_area_m2"]) / st["true_area_m2"], abs=1e-3)
        else:
            assert st["area_m2"] is None and st["area_error_pct"] is None
            assert st["not_measured_reason"] and not st["counted"]
    # no LiDAR: the scale is the priors' and the report says so
    assert r["scale"]["source"] == "priors" and r["warnings"]
    assert any("no LiDAR scans" in w for w in r["warnings"])
    assert r["area_error_pct_median_lidar"] == "n/a"
    assert r["c2m_median_m"] is not None and r["c2m_median_m"] < 0.1
    assert 0.0 <= r["fscore_5cm"] <= 1.0
    assert r["pose_source"] == "camera_pose" and not r["pose_source_is_ground_truth"]
    assert r["schema_version"] == REPORT_SCHEMA_VERSION == 2
    assert r["groundtruth_source"] == str(synth.folder / "truth")
    assert r["run"]["design"] == "built-in highway design"
    assert r["selection"]["method"].startswith("geometric (design surface")
    assert r["tie_points_vs_distance"]
    assert sum(v["count"] for v in r["confidence"]["classes"].values()) == r["points_sparse"]
    out = synth.out
    for name in ("report.md", "report.html", "dense.ply", "colmap/sparse.ply"):
        assert (out / name).is_file(), name
    for fig in ("trajectory", "sections", "confidence", "tie_points"):
        assert (out / "figures" / f"{fig}.png").stat().st_size > 1000, fig
    assert (out / "colmap" / "sparse" / "cameras.bin").is_file()
    assert "figures/sections.png" in (out / "report.html").read_text()
    # the inspection analysis beside the report (issue 14): map, anomalies, clearance, exports
    for name in ("analysis.json", "deviation_map.png", "deviation_map.npz", "anomalies.csv",
                 "sections.dxf", "sections.csv", "stations.csv", "cloud.las", "cloud.ply",
                 "report.pdf"):
        assert (out / name).is_file(), name
    assert (out / "report.pdf").read_bytes().startswith(b"%PDF")
    an = json.loads((out / "analysis.json").read_text())
    assert an["axis"]["source"] == "given" and an["summary"]["map_coverage"] < 1.0
    assert an["clearance"]["envelope"]["name"] == "road_box_9.0x4.8"  # the highway's default
    assert "deviation_map.png" in (out / "report.html").read_text()
    # the paper's figures from this run (issue 16; no navigator graph recorded here)
    page = (out / "report.html").read_text()
    for fig in ("fig08_cameras_sparse", "fig09_matches", "fig13_confidence_model",
                "fig14_overlap", "fig15_model", "fig20_model_views", "fig21_confidence_map",
                "fig23_tie_points"):
        assert (out / "figures" / "paper" / f"{fig}.png").stat().st_size > 5000, fig
        assert f"figures/paper/{fig}.png" in page, fig
    assert "Table 1" in page and "Table 2" in page and "nav/graph" in page  # Figs. 5-6: why
    # the paper's measures (issue 16): Eqs. 3-4 per tie point, the 50/100/200 m bins, Table 2
    pq = json.loads((out / "paper_quality.json").read_text())
    assert pq["n_points"] == r["points_sparse"] and 0 < pq["n_validated"] <= pq["n_points"]
    assert pq["threshold_m"] == 0.02 and pq["z"] == pytest.approx(1.96, abs=1e-3)
    assert [b["distance_hi_m"] for b in pq["tie_points"]] == [50.0, 100.0, 200.0, None]
    assert sum(b["share_of_tie_points"] for b in pq["tie_points"]) == pytest.approx(1.0, abs=1e-3)
    assert sum(c["count"] for c in pq["table2"]) <= pq["n_points"]
    print("\n  paper quality:", json.dumps({k: pq[k] for k in (
        "n_points", "n_validated", "validated_fraction", "variation_median_m")}),
        [(b["share_of_tie_points"], b["share_images_majority_validated"])
         for b in pq["tie_points"]], [(c["colour"], c["percentage"]) for c in pq["table2"]])


def test_chunked_reconstruction_of_the_run(synth: SynthRun, tmp_path: Path, capsys) -> None:
    """``adit chunked`` (issue 14): the run in two overlapping chunks on a local Dask cluster
    of 2 workers, merged, analysed, reported."""
    out = tmp_path / "chunked"
    rc = main(["chunked", str(synth.folder), "--chunk-length", "7", "--overlap", "3",
               "--workers", "2", "--memory-limit", "2GiB", "--out", str(out)])
    printed = capsys.readouterr()
    assert rc == 0, printed.err
    ch = json.loads((out / "chunks.json").read_text())
    assert ch["n_chunks"] == 2 and ch["n_workers"] == 2
    assert all(c["error"] is None and c["n_registered"] >= 3 for c in ch["chunks"])
    assert ch["seams"][0]["n_shared"] >= 2
    for name in ("dense.ply", "report.html", "report.pdf", "analysis.json",
                 "deviation_map.png", "sections.dxf", "cloud.las"):
        assert (out / name).is_file(), name
    assert "Seams" in (out / "report.html").read_text()


def test_empty_run_folder_is_a_clear_error(tmp_path: Path, capsys) -> None:
    assert main(["images", str(tmp_path)]) == 1
    assert "has no recording" in capsys.readouterr().err
    assert main(["reconstruct", str(tmp_path / "nope")]) == 1
    assert "does not exist" in capsys.readouterr().err


def test_corrupt_recording_is_a_clear_error(tmp_path: Path, capsys) -> None:
    (tmp_path / "recording.mcap").write_bytes(b"this is not an mcap file at all")
    assert main(["reconstruct", str(tmp_path), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("adit reconstruct: load:") and "Traceback" not in err


def test_run_without_camera_frames_is_a_clear_error(tmp_path: Path, capsys) -> None:
    rec = McapRecorder(tmp_path, "recording", config=CONFIG)
    rec.write(f"adit/test/{IMU.name}", b"{}", "application/json;adit.ImuSample", T0_NS)
    rec.finish()
    assert main(["images", str(tmp_path)]) == 1
    assert "no camera frames in" in capsys.readouterr().err


def test_reconstruct_with_an_unusable_truth_folder_is_a_clear_error(synth: SynthRun,
                                                                     tmp_path: Path,
                                                                     capsys) -> None:
    assert main(["reconstruct", str(synth.folder), "--out", str(tmp_path / "out"),
                 "--truth", str(tmp_path / "nope"), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("adit reconstruct: truth:") and "does not exist" in err
    assert not (tmp_path / "out").exists()


def _report(**changes) -> ReconstructionReport:
    """A small report (every figure filled in), with ``changes``."""
    gt = GroundTruthResult(10, 20, DistanceStats(0.01, 0.008, 0.03, 0.012, 0.05),
                           DistanceStats(0.02, 0.01, 0.04, 0.02, 0.06),
                           {t: ThresholdScores(0.9, 0.8, 0.85) for t in ("2cm", "5cm", "10cm")})
    station = StationResult(10.0, 500, True, None, 70.5, 70.72, -0.31, 0.97,
                            {"left_wall": 1.0, "crown": 0.9, "right_wall": 1.0, "floor": 1.0},
                            False, (GapResult(80.0, 95.0, 0.9),), 0.9, {"mean": 0.01}, True,
                            True, True, true_area_m2=70.6, area_error_pct=-0.14,
                            true_area_vs_design_pct=-0.17)
    rep = ReconstructionReport(
        run=RunSummary("run", 3, 3, 1.0, 2.0, 2.0, 150.0, PoseSource.CAMERA_POSE, False,
                       PoseSource.NONE, None, {"kind": "highway"}, "built-in highway design",
                       0, ()),
        surfaces=Surfaces("sparse", "dense", "lidar", "poses"),
        selection=SelectionSummary(2, 3, 0.7, 2.0, 100.0, 0.75, 0.75, (), "geometric", 2,
                                   (0, 2), (0.75,)),
        lidar_registration=None, groundtruth_source="truth", groundtruth_stretch_m=(1.0, 2.0),
        images_total=3, images_with_pose=3, pose_source=PoseSource.CAMERA_POSE,
        pose_source_is_ground_truth=False, images_selected=2, selection_threshold=0.7,
        images_per_100m=100.0, overlap_min=0.75, overlap_median=0.75, registered_images=2,
        points_sparse=100, points_dense=1000, reproj_rms_px_median=0.5, reproj_rms_px_all=0.5,
        tie_points_per_image_median=80.0, centre_rms_to_prior_m=0.01, roll_fix_deg=0.1,
        attitude_rms_deg=0.2, warnings=("no LiDAR scans in the run",),
        scale=ScaleUncertainty("priors", 0.05, 0.1, 0.05, None, None, True),
        design_area_m2=70.72, measurement_settings=SectionSettings().to_dict(),
        measurement_settings_source="defaults", stations=(station,), stations_counted=1,
        stations_not_measured=0, stations_never_in_full_view=0, coverage_min=0.97,
        coverage_median=0.97,
        coverage_by_sector_min={"crown": 0.9}, area_vs_design_pct_median=0.31,
        deviation_vs_design_m_max_abs=0.05, area_error_pct_median=0.14,
        area_error_pct_p95=0.14, area_error_pct_max=0.14,
        area_error_pct_median_prior_scale="n/a",
        flown_stretch_m=(0.0, 20.0), area_error_pct_median_lidar="n/a", stations_lidar="n/a",
        c2m_median_m=0.008, c2m_p95_m=0.03, fscore_2cm=0.85, fscore_5cm=0.85, fscore_10cm=0.85,
        groundtruth_dense=gt, groundtruth_sparse=gt,
        per_image=(PerImageResult("a.jpg", 0.5, 80, float("nan")),),
        tie_points_vs_distance=(TieBin(0.5, 1.0, 1, 80, 20, 0.8),),
        confidence=ConfidenceSummary("rule", "sparse", 100,
                                     {"low": ConfidenceClass(100, 1.0, None)}),
        centring=CentringSummary("centreline", 0.01, 0.02),
        exports=Exports("model", "sparse.ply", None, "db"),
        timings_s={"sfm": 1.0, "sfm_steps": {"mapping": 0.5}})
    return dataclasses.replace(rep, **changes)


def test_report_json_keys_and_the_report_without_ground_truth(tmp_path: Path) -> None:
    d = json.loads(write_json(_report(), tmp_path / "report.json").read_text())
    assert next(iter(d)) == "schema_version" and d["schema_version"] == 2
    assert set(REQUIRED_KEYS) <= set(d)
    assert d["pose_source"] == "camera_pose" and d["run"]["body_pose_source"] == "none"
    assert d["per_image"][0]["prior_error_m"] is None  # NaN -> null
    assert d["groundtruth_dense"]["thresholds"]["5cm"]["fscore"] == 0.85
    assert d["groundtruth_dense"]["cloud_to_mesh_m"]["median"] == 0.008
    assert d["stations"][0]["counted"] is True and d["stations_lidar"] == "n/a"
    for k in ("area_error_pct_p95", "area_error_pct_max", "coverage_min"):
        assert k in d and k in REQUIRED_KEYS, k
    assert d["stations"][0]["measured"] is True
    assert d["stations"][0]["deviation_vs_design_m"] == {"mean": 0.01}
    assert d["stations"][0]["gaps"] == [{"start_deg": 80.0, "end_deg": 95.0, "length_m": 0.9}]
    with_gt = report_mod._markdown(report_mod._lines(_report(), {}))
    assert "Ground truth from `truth`" in with_gt and "0.008" in with_gt
    assert "80-95 deg (0.90 m)" in with_gt and "**warning:** no LiDAR scans" in with_gt
    assert "0.14 / 0.14 / 0.14" in with_gt
    no_gt = _report(groundtruth_source=None, groundtruth_stretch_m=None, c2m_median_m=None,
                    c2m_p95_m=None, fscore_2cm=None, fscore_5cm=None, fscore_10cm=None,
                    groundtruth_dense=None, groundtruth_sparse=None)
    text = report_mod._markdown(report_mod._lines(no_gt, {}))
    assert "n/a: no ground truth for this run" in text and "--truth DIR" in text
    d = json.loads(write_json(no_gt, tmp_path / "no_gt.json").read_text())
    assert d["groundtruth_source"] is None and d["c2m_median_m"] is None
    assert d["groundtruth_dense"] is None and d["fscore_5cm"] is None

