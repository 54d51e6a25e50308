"""The inspection pipeline behind ``adit images`` and ``adit reconstruct``: run in, report out.

Pure orchestration over the existing pieces (no bus, no clock): it reads a run, picks the images
(:mod:`~services.inspection.selection`), runs SfM (:mod:`~services.inspection.reconstruct`), the
CPU dense surface (:mod:`~services.inspection.dense`), the cross-sections
(:mod:`~services.inspection.sections`) against the design (:mod:`~services.inspection.design`)
and, when the run comes with ground truth (:mod:`~services.inspection.truth`), the
ground-truth comparison (:mod:`~services.inspection.groundtruth`), and hands the typed report
(:class:`~services.inspection.results.ReconstructionReport`) and the figures' data
(:class:`~services.inspection.results.FigureData`) to :mod:`services.inspection.report`.

Loading a run (:func:`load_run`)
    A run folder (``*.mcap`` + ``config.json``) or one ``.mcap`` file. Topics are matched by their
    default names under any vehicle (``adit/<vehicle>/sensors/camera/front/image``, ...). The
    configuration is the folder's ``config.json`` or else the recording's ``adit.config``
    metadata; its world block gives the design
    (:func:`~services.inspection.design.design_from_config`).
    Camera poses, in this order of preference (the source is named in the report):

    1. ``camera_pose``: the :data:`~messages.topics.CAMERA_POSE` messages of the camera recorder
       (optical-frame pose at exposure, matched to the frame by stamp, within 1 ms);
    2. ``state_estimate``: :data:`~messages.topics.STATE_ESTIMATE` interpolated at each frame's
       stamp (slerp) through the camera mount of the config (``vehicle.camera_mount``, or in
       older runs the ``camera_recorder`` or ``sim.camera`` params; default ``(0.15, 0, 0)``);
    3. ``sim_truth``: the simulator's :data:`~messages.topics.SIM_TRUTH`, **evaluation-only**:
       used only when the run has neither, and flagged in the report (the priors are then exact).

    A missing, empty or unreadable run raises :class:`RunError` with a one-line reason.

Tie points vs pair distance (the paper's Fig. 23)
    From the COLMAP database: for every matched image pair, *validated* tie points are the
    geometrically verified inlier matches (two-view geometry), *invalidated* ones the raw
    descriptor matches that verification rejected; pairs are binned by the distance between
    their camera (prior) centres.

Confidence of the surface (after the paper's Table 2)
    Per sparse tie point, from its track length ``n`` (images that see it), its largest
    triangulation angle ``a`` between two observing rays and its mean reprojection error ``e``:

    ============  =========================================
    very high     ``n >= 6`` and ``a >= 5 deg`` and ``e <= 0.5 px``
    high          ``n >= 4`` and ``a >= 3 deg`` and ``e <= 1.0 px``
    moderate      ``n >= 3`` and ``a >= 1.5 deg`` and ``e <= 2.0 px``
    low           everything else (two-view points, grazing rays, large errors)
    ============  =========================================

    Each point's ground sampling distance is ``GSD = Z * pixel pitch / focal = Z / f_px`` [m/px]
    with ``Z`` its smallest optical depth among the observing images; the report gives the
    median GSD per class. The classes describe the **sparse** surface (the dense cloud has no
    tracks).

Cross-sections: on the **dense** cloud (photogrammetric surface) at stations every
``station_spacing_m`` (:class:`~services.inspection.sections.SectionSettings`, frozen defaults
or a settings file, recorded in the report). A station whose coverage of the design perimeter
fails the gate is *not measured* (no area); unmeasured sectors are gaps, reported and drawn,
never filled with the design. Stations outside the flown stretch (first to last registered
camera), or never whole in a registered camera's frame (the first metres after take-off, for
a forward camera: :func:`stations_in_full_view`), are listed but not counted, and the coverage
statistics are over the others. When the run has LiDAR scans the dense cloud is first put
on the LiDAR's scale by a similarity ICP (:mod:`services.inspection.register`): the SfM model
is metric only through the position priors, and a 0.15 % scale error from the estimate's
along-track error is 0.3 % of area; the points stay photogrammetric. The scale's uncertainty
(the fit's block spread, its convergence, the priors' along-track scale) is in ``scale``, and
a fit that did not converge is a warning, not a silent number. The figure on the priors'
scale is kept as ``area_error_pct_median_prior_scale``. The LiDAR figure is computed the same
way from the run's scans placed with the body poses (estimate, else truth:
``run.body_pose_source`` says which) when the run has scans, else "n/a".

Two separate things per station: the measured area against the design (``area_vs_design_pct``,
``deviation_vs_design_m``: the finding a real report shows) and, in simulation, the measured
area against the **true as-built** section cut from the world's mesh
(:func:`~services.inspection.groundtruth.true_section_areas`; ``area_error_pct``: adit's
accuracy). The truth enters in the evaluation stage only, after every measurement is made.

Image selection: geometric (rays cast against the design surface,
:func:`~services.inspection.design.design_surface`) when the run has a design, else from the
images' content. Ground truth (the as-built mesh and the true centreline, read from files by
:mod:`services.inspection.truth`) is used by the ground-truth comparison only.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from tqdm.auto import tqdm

from domain.camera import Distortion, Intrinsics
from domain.poses import PoseBuffer, camera_pose
from messages import codec
from messages.rotation import quat_to_matrix
from messages.sensors import CameraCalibration, CameraImage, LidarScan
from messages.sim import SimTruth
from messages.state import PoseStamped, StateEstimate
from messages.topics import (
    CAMERA_CALIBRATION,
    CAMERA_IMAGE,
    CAMERA_POSE,
    LIDAR_SCAN,
    SIM_TRUTH,
    STATE_ESTIMATE,
)
from services.inspection.design import DesignError, RunDesign, design_from_config, world_block
from services.inspection.reconstruct import ReconstructionError
from services.inspection.results import (
    NA,
    CentringSeries,
    CentringSummary,
    ConfidenceArrays,
    ConfidenceClass,
    ConfidenceSummary,
    DistanceStats,
    Exports,
    FigureData,
    GapResult,
    GroundTruthResult,
    LidarRegistration,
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
    TiePoints,
)
from services.inspection.sections import SectionSettings
from services.inspection.truth import GroundTruth
from services.runtime.results import write_json

__all__ = [
    "Frame",
    "PipelineOptions",
    "RunData",
    "RunError",
    "confidence_classes",
    "export_images",
    "load_run",
    "run_pipeline",
    "scale_uncertainty",
    "stations_in_full_view",
    "tie_points_vs_distance",
]

CONFIDENCE_CLASSES = ("low", "moderate", "high", "very high")
DEFAULT_CAMERA_MOUNT = ((0.15, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
DEFAULT_LIDAR_MOUNT = ((0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0))
POSE_MATCH_TOL_NS = 1_000_000


class RunError(Exception):
    """The run cannot be used (missing, empty, corrupt); the message says why in one line."""


@dataclass
class Frame:
    """One recorded camera frame: exposure stamp, compressed bytes, format (``jpeg``/``png``),
    and its camera pose (optical frame in the world) or ``None``."""

    t_ns: int
    data: bytes
    fmt: str
    position_w_m: NDArray[np.float64] | None = None
    q_w_opt: NDArray[np.float64] | None = None

    @property
    def name(self) -> str:
        return f"frame_{self.t_ns:019d}.{'jpg' if self.fmt in ('jpeg', 'jpg') else self.fmt}"


@dataclass
class RunData:
    """What :func:`load_run` read. ``pose_source`` / ``body_source``: where the camera poses /
    the body poses (for the LiDAR) come from (:class:`~services.inspection.results.PoseSource`);
    ``world``: the config's world block or ``None``; ``design``: the tunnel design
    (:class:`~services.inspection.design.RunDesign`) or ``None``;
    ``body_poses``: ``(t_ns, position, q_wb)`` of the estimate (else the truth) for the LiDAR;
    ``skipped``: notes on unreadable parts of the recording."""

    path: Path
    files: list[Path]
    config: dict | None
    world: dict[str, Any] | None
    design: RunDesign | None
    frames: list[Frame]
    intrinsics: Intrinsics | None
    pose_source: PoseSource
    body_source: PoseSource
    body_poses: list[tuple[int, NDArray[np.float64], NDArray[np.float64]]]
    lidar: list[LidarScan]
    lidar_mount: tuple[tuple[float, ...], tuple[float, ...]]
    camera_mount: tuple[tuple[float, ...], tuple[float, ...]]
    skipped: list[str] = field(default_factory=list)
    decode_errors: int = 0

    @property
    def posed_frames(self) -> list[Frame]:
        return [f for f in self.frames if f.position_w_m is not None]

    @property
    def path_length_m(self) -> float:
        c = np.array([f.position_w_m for f in self.posed_frames]).reshape(-1, 3)
        return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) if len(c) > 1 else 0.0

    def summary(self) -> RunSummary:
        posed = self.posed_frames
        dur = (self.frames[-1].t_ns - self.frames[0].t_ns) / 1e9 if len(self.frames) > 1 else 0.0
        length = self.path_length_m
        return RunSummary(
            run=str(self.path),
            images_total=len(self.frames),
            images_with_pose=len(posed),
            duration_s=round(dur, 3),
            rate_hz=round((len(self.frames) - 1) / dur, 3) if dur > 0 else None,
            path_length_m=round(length, 3),
            images_per_100m=round(100.0 * len(posed) / length, 2) if length > 0 else None,
            pose_source=self.pose_source,
            pose_source_is_ground_truth=self.pose_source is PoseSource.SIM_TRUTH,
            body_pose_source=self.body_source,
            intrinsics=self.intrinsics,
            world=self.world,
            design=self.design.source if self.design is not None else None,
            lidar_scans=len(self.lidar),
            skipped=tuple(self.skipped),
        )


# ------------------------------------------------------------------------------ loading


def _topic_of(key: str) -> str:
    """``adit/<vehicle>/<name>`` -> ``<name>``."""
    parts = key.split("/", 2)
    return parts[2] if len(parts) == 3 and parts[0] == "adit" else key


def _services(config: dict | None) -> dict[str, dict]:
    if not isinstance(config, dict):
        return {}
    s = config.get("services")
    return s if isinstance(s, dict) else {}


def _mount(config: dict | None, section: str, kinds: tuple[str, ...], default):
    """A sensor mount ``(t_bs_m, q_bs)`` of the run: the config's ``vehicle.<section>`` (the
    profile's ``[vehicle]``), else (runs recorded before it) the ``mount_position_b_m`` /
    ``mount_quat_b_xyzw`` params of a service of one of ``kinds``, else ``default``."""
    vehicle = config.get("vehicle") if isinstance(config, dict) else None
    mount = vehicle.get(section) if isinstance(vehicle, dict) else None
    if isinstance(mount, dict) and ("t_bs_m" in mount or "q_bs" in mount):
        return (tuple(float(v) for v in mount.get("t_bs_m", default[0])),
                tuple(float(v) for v in mount.get("q_bs", default[1])))
    for svc in _services(config).values():
        if isinstance(svc, dict) and svc.get("kind") in kinds:
            p = svc.get("params") or {}
            if "mount_position_b_m" in p or "mount_quat_b_xyzw" in p:
                return (tuple(float(v) for v in p.get("mount_position_b_m", default[0])),
                        tuple(float(v) for v in p.get("mount_quat_b_xyzw", default[1])))
    return default


def _read_config(path: Path, metadata: dict) -> dict | None:
    folder = path if path.is_dir() else path.parent
    cfg_file = folder / "config.json"
    if cfg_file.is_file():
        try:
            return json.loads(cfg_file.read_text())
        except (OSError, ValueError) as exc:
            raise RunError(f"{cfg_file} is not valid JSON: {exc}") from None
    meta = metadata.get("adit.config") or {}
    if "json" in meta:
        try:
            return json.loads(meta["json"])
        except ValueError:
            return None
    return None


def load_run(path: str | Path, *, progress: bool = False) -> RunData:
    """Read a run folder or ``.mcap`` (see the module docstring); raises :class:`RunError`."""
    from services.runtime.recorder.reader import RecordingError, open_recording, recording_files

    p = Path(path)
    if not p.exists():
        raise RunError(f"run {p} does not exist")
    if p.is_dir() and not sorted(p.glob("*.mcap")):
        raise RunError(f"run folder {p} has no recording (no .mcap file)")
    try:
        files = recording_files(p)
        rec = open_recording(p)
    except RecordingError as exc:
        raise RunError(f"run {p}: {exc}") from None
    except (OSError, ValueError) as exc:
        raise RunError(f"run {p}: cannot read the recording ({exc})") from None
    wanted = {CAMERA_IMAGE.name: CameraImage, CAMERA_CALIBRATION.name: CameraCalibration,
              CAMERA_POSE.name: PoseStamped, STATE_ESTIMATE.name: StateEstimate,
              SIM_TRUTH.name: SimTruth, LIDAR_SCAN.name: LidarScan}
    got: dict[str, list] = {k: [] for k in wanted}
    errors = 0
    with rec:
        metadata = dict(rec.metadata)
        skipped = [str(s) for s in rec.skipped]
        total = rec.message_count
        try:
            for m in tqdm(rec.messages(), total=total or None, desc="reading run", unit="msg",
                          disable=not progress, leave=False):
                name = _topic_of(m.key)
                t = wanted.get(name)
                if t is None:
                    continue
                try:
                    got[name].append(codec.decode(t, m.payload))
                except Exception:  # noqa: BLE001 - a bad sample is counted, not fatal
                    errors += 1
        except Exception as exc:  # noqa: BLE001 - the reader should not raise; be safe
            raise RunError(f"run {p}: the recording is corrupt ({type(exc).__name__}: {exc})") \
                from None
        skipped += [str(s) for s in rec.skipped if str(s) not in skipped]
    images: list[CameraImage] = got[CAMERA_IMAGE.name]
    if not images:
        extra = f" ({len(skipped)} unreadable part(s): {skipped[0]})" if skipped else ""
        raise RunError(f"no camera frames in {p}{extra}")
    config = _read_config(p, metadata)
    world = world_block(config)
    try:
        design = design_from_config(config)
    except DesignError as exc:
        raise RunError(str(exc)) from None
    cam_mount = _mount(config, "camera_mount", ("camera_recorder", "sim.camera"),
                       DEFAULT_CAMERA_MOUNT)
    lidar_mount = _mount(config, "lidar_mount", ("sim.lidar",), DEFAULT_LIDAR_MOUNT)
    by_t: dict[int, CameraImage] = {}
    for im in images:
        by_t[im.t_ns] = im  # a duplicate stamp keeps the last
    frames = [Frame(t, im.data, str(getattr(im.format, "value", im.format)).lower())
              for t, im in sorted(by_t.items())]
    calibs: list[CameraCalibration] = got[CAMERA_CALIBRATION.name]
    intr = None
    if calibs:
        c = calibs[-1]
        intr = Intrinsics.from_calibration(c)
    # camera poses
    est: list[StateEstimate] = got[STATE_ESTIMATE.name]
    truth: list[SimTruth] = got[SIM_TRUTH.name]
    cam_poses: list[PoseStamped] = got[CAMERA_POSE.name]
    pose_source = PoseSource.NONE
    if cam_poses:
        pose_source = PoseSource.CAMERA_POSE
        ts = np.array(sorted({q.t_ns for q in cam_poses}), dtype=np.int64)
        pmap = {q.t_ns: q for q in cam_poses}
        for f in frames:
            k = int(np.argmin(np.abs(ts - f.t_ns)))
            if abs(int(ts[k]) - f.t_ns) <= POSE_MATCH_TOL_NS:
                q = pmap[int(ts[k])]
                f.position_w_m = np.asarray(q.pos_f_m, dtype=np.float64)
                f.q_w_opt = np.asarray(q.q_fb, dtype=np.float64)
    body_src, body = PoseSource.NONE, []
    if est:
        body_src = PoseSource.STATE_ESTIMATE
        body = [(e.t_ns, np.asarray(e.pos_w_m, float), np.asarray(e.q_wb, float)) for e in est]
    elif truth:
        body_src = PoseSource.SIM_TRUTH
        body = [(e.t_ns, np.asarray(e.pos_w_m, float), np.asarray(e.q_wb, float)) for e in truth]
    if pose_source is PoseSource.NONE and body:
        pose_source = body_src
        buf = _buffer(body)
        for f in frames:
            bp = buf.pose_at(f.t_ns)
            if bp is not None:
                f.position_w_m, f.q_w_opt = camera_pose(bp.position, bp.quat_xyzw, *cam_mount)
    return RunData(p, files, config, world, design, frames, intr, pose_source, body_src, body,
                   got[LIDAR_SCAN.name], lidar_mount, cam_mount, skipped, errors)


def _buffer(body: list, max_gap_s: float = 0.5) -> PoseBuffer:
    buf = PoseBuffer(max_len=max(2, len(body)), max_gap_s=max_gap_s)
    for t, pos, q in body:
        buf.add(t, pos, q)
    return buf


# ------------------------------------------------------------------------------ export


def export_images(run: RunData, out_dir: str | Path, *, progress: bool = False) -> dict[str, Path]:
    """Write every frame as a file plus ``poses.csv`` and ``poses.json`` (stamp, file, camera
    position [m], quaternion ``q_w_opt`` (x, y, z, w) of the optical frame, intrinsics)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    k = run.intrinsics
    kd = dataclasses.asdict(k) if k is not None else None
    rows = []
    for f in tqdm(run.frames, desc="export", unit="img", disable=not progress, leave=False):
        (out / f.name).write_bytes(f.data)
        rows.append({
            "t_ns": f.t_ns,
            "file": f.name,
            "position": None if f.position_w_m is None else [float(v) for v in f.position_w_m],
            "quaternion": None if f.q_w_opt is None else [float(v) for v in f.q_w_opt],
            "intrinsics": kd,
        })
    csv_path = out / "poses.csv"
    with csv_path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_ns", "file", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw",
                    "width", "height", "fx", "fy", "cx", "cy"])
        for r in rows:
            pos = r["position"] or [""] * 3
            q = r["quaternion"] or [""] * 4
            intr = [kd[n] for n in ("width", "height", "fx", "fy", "cx", "cy")] if kd else [""] * 6
            w.writerow([r["t_ns"], r["file"], *pos, *q, *intr])
    json_path = out / "poses.json"
    json_path.write_text(json.dumps({
        "pose_source": run.pose_source.value,
        "pose_source_is_ground_truth": run.pose_source is PoseSource.SIM_TRUTH,
        "frame": "camera optical frame (x right, y down, z forward) in the world; "
                 "quaternion (x, y, z, w) optical -> world; intrinsics OpenCV convention",
        "intrinsics": kd,
        "images": rows,
    }, indent=1) + "\n")
    return {"dir": out, "csv": csv_path, "json": json_path}


# ------------------------------------------------------------------------------ analysis helpers


def tie_points_vs_distance(database_path: str | Path, centres: dict[str, NDArray],
                           n_bins: int = 8) -> TiePoints:
    """Validated (verified inliers) vs invalidated (raw matches rejected by verification) tie
    points per image pair, binned by the distance between the pair's camera centres."""
    import pycolmap

    with pycolmap.Database.open(str(database_path)) as db:
        names = {im.image_id: im.name for im in db.read_all_images()}
        pair_ids, matches = db.read_all_matches()
        raw = {int(pid): len(m) for pid, m in zip(pair_ids, matches, strict=True)}
        tv_ids, tvgs = db.read_two_view_geometries()
        inl = {int(pid): len(g.inlier_matches) for pid, g in zip(tv_ids, tvgs, strict=True)}
    pairs = []
    for pid, n_raw in raw.items():
        a, b = pycolmap.pair_id_to_image_pair(pid)
        na, nb = names.get(a), names.get(b)
        if na not in centres or nb not in centres:
            continue
        d = float(np.linalg.norm(np.asarray(centres[na]) - np.asarray(centres[nb])))
        v = min(inl.get(pid, 0), n_raw)
        pairs.append((d, v, n_raw - v))
    if not pairs:
        return TiePoints((), ())
    arr = np.array(pairs)
    edges = np.histogram_bin_edges(arr[:, 0], bins=min(n_bins, max(1, len(arr))))
    idx = np.clip(np.digitize(arr[:, 0], edges) - 1, 0, len(edges) - 2)
    bins = []
    for k in range(len(edges) - 1):
        sel = arr[idx == k]
        if len(sel) == 0:
            continue
        bins.append(TieBin(
            distance_lo_m=round(float(edges[k]), 3), distance_hi_m=round(float(edges[k + 1]), 3),
            n_pairs=len(sel), validated=int(sel[:, 1].sum()), invalidated=int(sel[:, 2].sum()),
            validated_fraction=round(float(sel[:, 1].sum() / max(1, sel[:, 1:].sum())), 4)))
    return TiePoints(tuple((round(d, 3), int(v), int(i)) for d, v, i in pairs), tuple(bins))


def confidence_classes(rec, f_px: float) -> tuple[ConfidenceSummary, ConfidenceArrays]:
    """Per sparse point confidence class and GSD (rule in the module docstring): the summary
    for the report and the per-point arrays for the figure."""
    centres, axes = {}, {}
    for iid in rec.reg_image_ids():
        img = rec.image(iid)
        cfw = img.cam_from_world
        pose = cfw() if callable(cfw) else cfw
        r = np.asarray(pose.rotation.matrix())
        centres[iid] = np.asarray(img.projection_center(), dtype=np.float64)
        axes[iid] = r[2]  # optical z axis in the world
    n_track, angle, err, gsd = [], [], [], []
    for p3 in rec.points3D.values():
        ids = [el.image_id for el in p3.track.elements if el.image_id in centres]
        if not ids:
            continue
        x = np.asarray(p3.xyz, dtype=np.float64)
        rays = np.array([x - centres[i] for i in ids])
        depth = np.array([float(rays[k] @ axes[i]) for k, i in enumerate(ids)])
        u = rays / np.linalg.norm(rays, axis=1, keepdims=True)
        cosm = np.clip(u @ u.T, -1.0, 1.0)
        a = float(np.degrees(np.arccos(cosm.min()))) if len(ids) > 1 else 0.0
        n_track.append(len(ids))
        angle.append(a)
        err.append(float(p3.error))
        gsd.append(float(depth[depth > 0].min() / f_px) if np.any(depth > 0) else np.nan)
    n = np.asarray(n_track)
    a = np.asarray(angle)
    e = np.asarray(err)
    g = np.asarray(gsd)
    cls = np.zeros(len(n), dtype=np.int64)
    cls[(n >= 3) & (a >= 1.5) & (e <= 2.0)] = 1
    cls[(n >= 4) & (a >= 3.0) & (e <= 1.0)] = 2
    cls[(n >= 6) & (a >= 5.0) & (e <= 0.5)] = 3
    classes = {}
    for k, name in enumerate(CONFIDENCE_CLASSES):
        m = cls == k
        gm = g[m & np.isfinite(g)]
        classes[name] = ConfidenceClass(
            count=int(m.sum()),
            fraction=round(float(m.mean()), 4) if len(n) else 0.0,
            gsd_median_mm=round(float(np.median(gm)) * 1e3, 3) if len(gm) else None)
    summary = ConfidenceSummary(
        rule="very high: track>=6, angle>=5 deg, err<=0.5 px; high: >=4, >=3 deg, "
             "<=1 px; moderate: >=3, >=1.5 deg, <=2 px; low: the rest. "
             "GSD = depth / focal_px (sparse tie points)",
        surface="sparse", n_points=len(n), classes=classes)
    return summary, ConfidenceArrays(klass=cls, gsd=g, track=n, angle=a, error=e)


def centring(points: NDArray, design: RunDesign | None) -> CentringSeries:
    """Station and lateral / vertical offset of camera centres from the design centreline
    (or, without a design, from the fitted line through them)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if design is not None:
        s, yz = design.centreline.world_to_section(pts)
        return CentringSeries(s, yz[:, 0], yz[:, 1], "centreline")
    from services.inspection.reconstruct import fit_line

    c, d = fit_line(pts)
    rel = pts - c
    s = rel @ d
    off = rel - np.outer(s, d)
    return CentringSeries(s - s.min(), np.linalg.norm(off, axis=1), pts[:, 2], "fitted line")


def lidar_world_cloud(run: RunData, voxel_m: float = 0.05) -> NDArray[np.float64]:
    """LiDAR scans placed in the world with the body poses and the LiDAR mount."""
    from services.inspection.dense import _voxel_fuse

    if not run.lidar or not run.body_poses:
        return np.zeros((0, 3))
    buf = _buffer(run.body_poses)
    r_bm = quat_to_matrix(run.lidar_mount[1])
    t_bm = np.asarray(run.lidar_mount[0], dtype=np.float64)
    out = []
    for scan in run.lidar:
        bp = buf.pose_at(scan.t_ns)
        if bp is None:
            continue
        xyz = np.asarray(scan.xyzi[:, :3], dtype=np.float64)
        xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
        r_wb = quat_to_matrix(bp.quat_xyzw)
        out.append((xyz @ r_bm.T + t_bm) @ r_wb.T + bp.position)
    if not out:
        return np.zeros((0, 3))
    pts = np.concatenate(out)
    fused, _ = _voxel_fuse(pts, np.zeros((len(pts), 3), np.uint8), voxel_m)
    return fused


# ------------------------------------------------------------------------------ pipeline


@dataclass
class PipelineOptions:
    """``threshold``: selection overlap; ``max_images``: keep at most this many selected
    images (a prefix of the selected chain, so the overlap guarantee holds; ``None``: all);
    ``sections``: the cross-section measurement's settings (station spacing, slab width, the
    coverage gate, ...: :class:`~services.inspection.sections.SectionSettings`, frozen
    defaults; never chosen per flight) and ``settings_source`` (where they come from, in the
    report: ``defaults`` or the settings file); ``prior_sigma_m``: std of the position priors;
    ``dense_scale`` / ``dense_planes``: dense matching image scale / depth planes;
    ``n_gt_samples``: ground-truth surface samples;
    ``image_window``: pairs compared by the image-based fallback selection;
    ``register_to_lidar``: put the dense surface on the LiDAR's scale (similarity ICP, see
    :mod:`services.inspection.register`) when the run has scans; ``envelope``: the clearance
    envelope, a built-in name, a file or ``none`` (``None``: the run config's, else the world
    kind's default, :func:`services.inspection.analysis.envelopes.run_envelope`)."""

    threshold: float = 0.70
    max_images: int | None = None
    sections: SectionSettings = field(default_factory=SectionSettings)
    settings_source: str = "defaults"
    prior_sigma_m: float = 0.1
    dense_scale: float = 0.5
    dense_planes: int = 96
    n_gt_samples: int = 100_000
    image_window: int = 8
    register_to_lidar: bool = True
    progress: bool = True
    seed: int = 0
    envelope: str | None = None


class _Stages:
    STAGES = ("selection", "sfm", "dense", "lidar", "sections", "groundtruth", "quality",
              "analysis", "report")

    def __init__(self, progress: bool) -> None:
        self.bar = tqdm(total=len(self.STAGES), desc="adit reconstruct", unit="step",
                        disable=not progress)
        self.timings: dict[str, float] = {}

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        self.bar.set_postfix_str(name)
        t0 = time.perf_counter()
        try:
            yield
        except (ReconstructionError, RunError):
            raise
        except Exception as exc:
            raise ReconstructionError(name, f"{type(exc).__name__}: {exc}") from exc
        finally:
            self.timings[name] = round(time.perf_counter() - t0, 3)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _undistorted_jpeg(jpeg: bytes, k: Intrinsics, quality: int = 95) -> bytes:
    """A camera frame (JPEG) undistorted with its calibration's plumb_bob coefficients onto the
    same camera matrix ``K`` (pixels that map outside the source image come out black)."""
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ReconstructionError("sfm", "a camera frame is not a decodable image")
    flat = cv2.undistort(img, k.K, np.asarray(k.distortion.coefficients), newCameraMatrix=k.K)
    ok, buf = cv2.imencode(".jpg", flat, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ReconstructionError("sfm", "could not re-encode an undistorted frame")
    return buf.tobytes()


def _select(run: RunData, frames: list[Frame], design: RunDesign | None,
            opt: PipelineOptions):
    from services.inspection.design import design_surface
    from services.inspection.selection import (
        CameraView,
        image_overlap,
        select_images,
        select_images_from_views,
    )

    k = run.intrinsics
    centres = np.array([f.position_w_m for f in frames])
    if design is not None:
        views = [CameraView(f.position_w_m, quat_to_matrix(f.q_w_opt), k) for f in frames]
        sel, _ = select_images_from_views(views, design_surface(design), opt.threshold)
        return sel, "geometric (design surface ray casting, pair overlap = min of directional)"
    grey = [cv2.imdecode(np.frombuffer(f.data, np.uint8), cv2.IMREAD_GRAYSCALE) for f in frames]
    n = len(frames)
    m = np.zeros((n, n))
    pairs = [(i, j) for i in range(n) for j in range(i + 1, min(n, i + 1 + opt.image_window))]
    for i, j in tqdm(pairs, desc="image overlap", unit="pair", disable=not opt.progress,
                     leave=False):
        m[i, j] = min(image_overlap(grey[i], grey[j]).overlap,
                      image_overlap(grey[j], grey[i]).overlap)
    return (select_images(m, threshold=opt.threshold, centres=centres),
            "image-based fallback (ORB inlier ratio; no design)")


def run_pipeline(run: RunData, out_dir: str | Path, options: PipelineOptions | None = None,
                 truth: GroundTruth | None = None) -> ReconstructionReport:
    """Selection -> SfM -> dense -> sections -> (LiDAR) -> (ground truth) -> quality -> report.
    Writes everything under ``out_dir`` and returns the report (what ``report.json`` holds);
    the paper's own measures go to ``paper_quality.json``
    (:class:`services.inspection.paper.PaperQuality`).
    The measurement uses the run and its design only; ``truth`` (evaluation only) adds the
    ground-truth comparison. Raises :class:`ReconstructionError` (``step: why``) or
    :class:`RunError`."""
    from domain.meshio import write_point_cloud_ply
    from services.inspection import report as report_mod
    from services.inspection.dense import DenseOptions, dense_cloud
    from services.inspection.groundtruth import (
        compare_to_mesh,
        sample_mesh_surface,
        true_section_areas,
    )
    from services.inspection.reconstruct import FrameInput, ReconstructOptions, reconstruct
    from services.inspection.register import register_similarity
    from services.inspection.sections import measure_sections

    opt = options or PipelineOptions()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if run.intrinsics is None:
        raise ReconstructionError("load", f"no camera calibration in {run.path}")
    frames = run.posed_frames
    if len(frames) < 2:
        raise ReconstructionError(
            "load", f"{len(frames)} of {len(run.frames)} frames have a pose "
                    f"(pose source: {run.pose_source.value}); need at least 2")
    k = run.intrinsics
    design = run.design

    def cut(points: NDArray[np.float64]) -> list:
        assert design is not None
        return measure_sections(points, design.centreline, design.profiles,
                                settings=opt.sections)
    st = _Stages(opt.progress)
    try:
        # -------------------------------------------------------------- selection
        with st.stage("selection"):
            sel, method = _select(run, frames, design, opt)
            idx = list(sel.indices)
            if opt.max_images is not None and len(idx) > opt.max_images:
                idx = idx[: max(2, opt.max_images)]
            chosen = [frames[i] for i in idx]
            succ = np.asarray(sel.successive_overlaps)[: max(0, len(idx) - 1)]
            selection = _selection_summary(sel, method, idx, succ)
        # -------------------------------------------------------------- SfM
        with st.stage("sfm"):
            img_dir = out / "work" / "selected"
            img_dir.mkdir(parents=True, exist_ok=True)
            inputs = []
            # A distorted camera (the calibration's plumb_bob) is undistorted here, once, onto
            # the same K: SfM and the dense stereo then work on pinhole images, as COLMAP's
            # image_undistorter does before MVS.
            k_pin = k if k.distortion.is_zero else dataclasses.replace(k, distortion=Distortion())
            for f in chosen:
                data = f.data if k is k_pin else _undistorted_jpeg(f.data, k)
                (img_dir / f.name).write_bytes(data)
                inputs.append(FrameInput(
                    name=f.name, image=img_dir / f.name, position_w_m=f.position_w_m,
                    position_cov_m2=np.eye(3) * opt.prior_sigma_m**2, quat_xyzw=f.q_w_opt,
                    attitude_frame="optical", t_s=f.t_ns / 1e9))
            res = reconstruct(inputs, k_pin, out / "colmap",
                              ReconstructOptions(prior_sigma_m=opt.prior_sigma_m,
                                                 progress=opt.progress, random_seed=opt.seed))
        # -------------------------------------------------------------- dense
        with st.stage("dense"):
            try:
                dense = dense_cloud(res.reconstruction, res.image_dir, image_order=res.registered,
                                    options=DenseOptions(scale=opt.dense_scale,
                                                         n_planes=opt.dense_planes,
                                                         progress=opt.progress),
                                    ply_path=out / "dense.ply")
            except ValueError as exc:
                raise ReconstructionError("dense", str(exc)) from None
            if len(dense.points) == 0:
                raise ReconstructionError(
                    "dense", "no dense point survived the filters (too little texture or "
                             "parallax between the registered images)")
        # -------------------------------------------------------------- LiDAR
        lidar_sections, dense_prior, scaled_ply = [], None, None
        registration: LidarRegistration | None = None
        with st.stage("lidar"):
            lidar_pts = lidar_world_cloud(run) if design is not None else np.zeros((0, 3))
            if len(lidar_pts):
                lidar_sections = cut(lidar_pts)
            if len(lidar_pts) and opt.register_to_lidar:
                try:
                    fit = register_similarity(dense.points, lidar_pts, seed=opt.seed)
                except ValueError as exc:
                    registration = LidarRegistration(status=f"not registered: {exc}")
                else:
                    dense_prior = dense.points
                    dense = dataclasses.replace(dense, points=fit.apply(dense.points))
                    scaled_ply = write_point_cloud_ply(out / "dense_lidar_scaled.ply",
                                                       dense.points, rgb=dense.colors)
                    registration = LidarRegistration(status="registered", **fit.to_dict())
        # -------------------------------------------------------------- sections
        sections, design_area, sections_prior = [], None, []
        with st.stage("sections"):
            if design is not None:
                sections = cut(dense.points)
                if dense_prior is not None:
                    sections_prior = cut(dense_prior)
                if sections:
                    design_area = float(np.median([m.design_area for m in sections]))
                else:
                    design_area = float(np.median(design.profiles.areas()))
        # -------------------------------------------------------------- ground truth
        gt_dense = gt_sparse = gt_stretch = None
        true_areas: dict[float, float] = {}
        with st.stage("groundtruth"):
            if truth is not None and design is not None:
                # the as-built section in the measurement's own planes (the design
                # centreline's), for every station any surface measured
                st_all = sorted({m.station for m in (*sections, *lidar_sections,
                                                     *sections_prior)})
                areas = true_section_areas(truth.mesh, design.centreline, st_all,
                                           slab_width_m=opt.sections.slab_width_m)
                true_areas = dict(zip(st_all, (float(a) for a in areas), strict=True))
            if truth is not None:
                # the stretch the dense cloud covers, in the true centreline's stations
                s_d, _ = truth.centreline.world_to_section(dense.points)
                lo, hi = np.percentile(s_d, [1, 99])
                gt = sample_mesh_surface(truth.mesh, opt.n_gt_samples, seed=opt.seed)
                s_g, _ = truth.centreline.world_to_section(gt)
                gt = gt[(s_g >= lo) & (s_g <= hi)]
                gt_dense = compare_to_mesh(dense.points, truth.mesh, gt_points=gt)
                sparse_xyz = np.array([p.xyz for p in res.reconstruction.points3D.values()])
                gt_sparse = compare_to_mesh(sparse_xyz, truth.mesh, gt_points=gt)
                gt_stretch = (round(float(lo), 3), round(float(hi), 3))
        # -------------------------------------------------------------- quality
        with st.stage("quality"):
            centres = {f.name: f.position_w_m for f in chosen}
            ties = tie_points_vs_distance(res.database_path, centres)
            conf, conf_arrays = confidence_classes(res.reconstruction, float(k.fx))
            from services.inspection.paper import paper_quality  # the paper's measures (issue 16)

            paper_q = paper_quality(res.reconstruction, res.database_path, centres,
                                    conf_arrays.gsd)
            reg_c = np.array([res.per_image[n].centre_w_m for n in res.registered])
            cent = centring(np.array([f.position_w_m for f in frames]), design)
            cent_sfm = centring(reg_c, design)
        # -------------------------------------------------------------- analysis (issue 14)
        with st.stage("analysis"):  # deviation map, anomalies, clearance, exports
            from services.inspection.analysis.injob import analyse_run, report_items

            job = analyse_run(run.world, run.config, design, dense.points, out,
                              spacing_m=opt.sections.station_spacing_m, envelope=opt.envelope,
                              truth_dir=truth.source if truth is not None else None)
        # -------------------------------------------------------------- report
        with st.stage("report"):
            flown = None
            in_view: set[float] = set()
            if design is not None and len(reg_c):
                s_c, _ = design.centreline.world_to_section(reg_c)
                flown = (float(s_c.min()), float(s_c.max()))
                reg = set(res.registered)
                in_view = stations_in_full_view(
                    sorted({m.station for m in (*sections, *lidar_sections)}), design,
                    [f for f in chosen if f.name in reg], k)
            rep = _build_report(
                run, selection, sel, chosen, res, dense, opt,
                registration=registration,
                groundtruth_source=str(truth.source) if truth is not None else None,
                groundtruth_stretch=gt_stretch, sections=sections,
                lidar_sections=lidar_sections, sections_prior=sections_prior,
                design_area=design_area, flown=flown, in_view=in_view, true_areas=true_areas,
                prior_scale_sigma=_prior_scale_sigma(res, chosen, design),
                gt_dense=gt_dense, gt_sparse=gt_sparse,
                ties=ties, conf=conf, cent=cent,
                exports=Exports(colmap_model=str(res.model_dir), sparse_ply=str(res.sparse_ply),
                                dense_ply=str(dense.ply) if dense.ply else None,
                                database=str(res.database_path),
                                dense_lidar_scaled_ply=str(scaled_ply) if scaled_ply else None),
                timings={**st.timings, "sfm_steps": res.timings_s})
            figs = FigureData(centring=cent, centring_sfm=cent_sfm, sections=tuple(sections),
                              lidar_sections=tuple(lidar_sections), confidence=conf_arrays,
                              tie_bins=ties.bins, per_image=res.per_image,
                              registered=tuple(res.registered), dense_points=dense.points)
            from services.inspection.paper_report import figure_inputs, paper_section

            # the paper's figures and tables from this run (issue 16)
            paper_items = paper_section(figure_inputs(run, res, k_pin, paper_q, dense), out)
            rep = report_mod.write_report(rep, figs, out,
                                          extra=[*report_items(job), *paper_items])
    finally:
        st.close()
    rep = dataclasses.replace(rep, timings_s={**rep.timings_s, **st.timings})
    write_json(rep, out / "report.json")
    write_json(paper_q, out / "paper_quality.json")
    return rep


def _r(v, n=4):
    return None if v is None or not np.isfinite(v) else round(float(v), n)


def _selection_summary(sel, method: str, idx: list[int], succ: NDArray) -> SelectionSummary:
    return SelectionSummary(
        count=sel.count, n_candidates=sel.n_candidates, threshold=sel.threshold,
        length_m=round(sel.length_m, 3), images_per_100m=round(sel.images_per_100m, 3),
        min_overlap=round(sel.min_overlap, 4), median_overlap=round(sel.median_overlap, 4),
        violations=tuple(tuple(v) for v in sel.violations), method=method,
        count_used=len(idx), indices=tuple(idx),
        successive_overlaps=tuple(round(float(v), 4) for v in succ))


def _pct_stats(v) -> tuple[float | None, float | None, float | None]:
    """Median, p95 and max of ``|v|`` (``None`` for none)."""
    a = np.abs(np.asarray([x for x in v if x is not None and np.isfinite(x)], dtype=np.float64))
    if not len(a):
        return None, None, None
    return float(np.median(a)), float(np.percentile(a, 95)), float(a.max())


@dataclass(frozen=True)
class _Block:
    """A surface's station rows and their statistics (see :func:`_sections_block`)."""

    rows: tuple[StationResult, ...]
    error: tuple[float | None, float | None, float | None]
    vs_design_median: float | None
    counted: int
    not_measured: int
    coverage_min: float | None
    coverage_median: float | None
    sector_min: dict[str, float] | None
    deviation_max_abs: float | None
    never_in_view: int


def stations_in_full_view(stations, design: RunDesign, frames: list[Frame], k: Intrinsics,
                          spacing_m: float = 0.25) -> set[float]:
    """The ``stations`` [m] whose whole design section (its boundary sampled every
    ``spacing_m``) lies in front of and inside the frame of at least one of the ``frames``'
    cameras (their recorded optical-frame poses, pinhole ``k``). A station that no camera
    ever framed whole cannot reach full coverage whatever the lighting (a forward camera
    taking off at the portal frames a station whole only from ~10 m before it)."""
    if not frames:
        return set()
    t = np.array([f.position_w_m for f in frames], dtype=np.float64)
    r = np.array([quat_to_matrix(f.q_w_opt) for f in frames])  # optical -> world
    out = set()
    for st in stations:
        prof = design.profiles.at(float(st)).resampled(spacing_m)
        ring = design.centreline.section_to_world(float(st), prof.points)  # (P, 3)
        pc = np.einsum("cpj,cji->cpi", ring[None, :, :] - t[:, None, :], r)  # (C, P, 3)
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = k.fx * pc[..., 0] / z + k.cx
            v = k.fy * pc[..., 1] / z + k.cy
        ok = (z > 0) & (u >= -0.5) & (u <= k.width - 0.5) & (v >= -0.5) & (v <= k.height - 0.5)
        if np.any(ok.all(axis=1)):
            out.add(float(st))
    return out


def _sections_block(sections, flown: tuple[float, float] | None = None,
                    true_areas: dict[float, float] | None = None,
                    in_view: set[float] | None = None) -> _Block:
    """Rows for the report and their statistics. A station *counts* when it is measured
    (passed the gate), inside the ``flown`` stretch of stations between the first and the
    last registered camera (when known; a station beyond the landing point is seen only from
    afar, at a grazing angle) and was whole in a camera's frame (``in_view``, when given:
    :func:`stations_in_full_view`). ``true_areas`` (station -> the as-built section's area,
    evaluation only) gives each row its error against the truth; the error statistics are
    over the counted stations. Coverage statistics are over the stations of the flown
    stretch that a camera framed whole, measured or not (what the flight could see and
    failed to measure counts against it)."""
    truths = true_areas or {}
    rows, err, vsd, cov, sectors, dev = [], [], [], [], [], []
    not_measured = never = 0
    for m in sections:
        inside = flown is None or flown[0] <= m.station <= flown[1]
        viewed = in_view is None or m.station in in_view
        if inside and not viewed:
            never += 1
        inside = inside and viewed
        counts = bool(m.area_measured and inside)
        d = m.to_dict()
        gaps = tuple(GapResult(**g) for g in d.pop("gaps"))
        a_true = truths.get(m.station)
        a_true = a_true if a_true is not None and np.isfinite(a_true) else None
        e = (100.0 * (m.area - a_true) / a_true) if (a_true and m.area_measured) else None
        rows.append(StationResult(
            **d, gaps=gaps, in_flown_stretch=flown is None or flown[0] <= m.station <= flown[1],
            in_full_view=viewed, counted=counts,
            true_area_m2=_r(a_true), area_error_pct=_r(e),
            true_area_vs_design_pct=_r(100.0 * (a_true - m.design_area) / m.design_area)
            if a_true else None))
        if inside:
            cov.append(m.coverage)
            sectors.append(m.coverage_by_sector)
            not_measured += not m.area_measured
        if counts:
            err.append(e)
            vsd.append(m.area_vs_design_pct)
            if m.stats:
                dev.append(max(abs(m.stats["min"]), abs(m.stats["max"])))
    sector_min = ({k: round(min(s[k] for s in sectors), 4) for k in sectors[0]}
                  if sectors else None)
    return _Block(tuple(rows), _pct_stats(err), _pct_stats(vsd)[0],
                  sum(r.counted for r in rows), not_measured,
                  _r(min(cov)) if cov else None, _r(float(np.median(cov))) if cov else None,
                  sector_min, _r(max(dev)) if dev else None, never)


def _prior_scale_sigma(res, chosen: list[Frame], design: RunDesign | None) -> float | None:
    """Along-track scale uncertainty from the priors (relative): the along-track residual of
    the registered SfM centres to their position priors, over the spread of their stations,
    ``rms / sqrt(sum (s - mean s)^2)`` (the standard error of a scale fitted to independent
    along-track errors). ``None`` with fewer than 3 registered images."""
    priors = {f.name: f.position_w_m for f in chosen}
    names = [n for n in res.registered if n in priors]
    if len(names) < 3:
        return None
    c = np.array([res.per_image[n].centre_w_m for n in names], dtype=np.float64)
    p = np.array([priors[n] for n in names], dtype=np.float64)
    if design is not None:
        s_c, _ = design.centreline.world_to_section(c)
        s_p, _ = design.centreline.world_to_section(p)
    else:
        from services.inspection.reconstruct import fit_line

        _, axis = fit_line(p)
        s_c, s_p = c @ axis, p @ axis
    resid = s_c - s_p
    spread = float(np.sum((s_p - s_p.mean()) ** 2))
    if spread <= 0:
        return None
    return float(np.sqrt(np.mean((resid - resid.mean()) ** 2)) / np.sqrt(spread))


def scale_uncertainty(registration: LidarRegistration | None, prior_sigma: float | None,
                      has_lidar: bool, lidar_median_range_m: float | None = None
                      ) -> tuple[ScaleUncertainty, list[str]]:
    """The report's ``scale`` block and the warnings about the scale (see
    :class:`~services.inspection.results.ScaleUncertainty`). ``lidar_median_range_m``: the
    LiDAR returns' median range, for what a range offset of the LiDAR makes of an area."""
    warn: list[str] = []
    prior_pct = None if prior_sigma is None else 100.0 * prior_sigma
    if registration is not None and registration.status == "registered":
        sigma = registration.scale_sigma_pct
        ok = bool(registration.converged)
        if not ok:
            warn.append(
                f"the LiDAR registration did not converge in {registration.iterations} "
                f"iterations (last scale step {_fmt_pct(registration.last_step_scale_pct)}): "
                f"the metric scale is uncertain by at least that much")
        if (ok and sigma is not None and prior_pct is not None
                and registration.scale_change_pct is not None
                and abs(registration.scale_change_pct) > 3.0 * max(prior_pct, 1e-9)):
            warn.append(
                f"the LiDAR fit changed the priors' scale by {registration.scale_change_pct:+.3f}"
                f" %, more than 3 x their along-track uncertainty ({prior_pct:.3f} %): the "
                "position priors drifted along the track")
        per_cm = (200.0 * 0.01 / lidar_median_range_m
                  if lidar_median_range_m and lidar_median_range_m > 0 else None)
        if per_cm is not None:
            # a range offset moves every return along its ray: in a tube round the sensor a
            # similarity fit takes it for a scale, which nothing else in the run can tell apart
            warn.append(
                f"the scale is the LiDAR's: a range offset of the LiDAR (not observable in "
                f"this fit) makes {per_cm:.2f} % of area per cm at its median range "
                f"{lidar_median_range_m:.1f} m")
        return ScaleUncertainty(
            source="lidar", sigma_pct=_r(sigma, 5),
            area_sigma_pct=_r(2.0 * sigma, 5) if sigma is not None else None,
            prior_scale_sigma_pct=_r(prior_pct, 5),
            lidar_vs_prior_scale_pct=registration.scale_change_pct,
            converged=registration.converged, ok=ok,
            area_pct_per_cm_lidar_range_offset=_r(per_cm, 4)), warn
    if registration is not None:
        warn.append(f"the LiDAR registration failed ({registration.status}): the metric "
                    "scale is the position priors' only")
    elif has_lidar:
        warn.append("the LiDAR registration is off: the metric scale is the position "
                    "priors' only")
    else:
        warn.append("no LiDAR scans in the run: the metric scale is the position priors' only")
    return ScaleUncertainty(
        source="priors", sigma_pct=_r(prior_pct, 5),
        area_sigma_pct=_r(2.0 * prior_pct, 5) if prior_pct is not None else None,
        prior_scale_sigma_pct=_r(prior_pct, 5), lidar_vs_prior_scale_pct=None,
        converged=None, ok=registration is None or registration.status == "registered"), warn


def _median_range(run: RunData) -> float | None:
    """Median range [m] of the run's LiDAR returns (every 16th of each scan), or ``None``."""
    r = [np.linalg.norm(np.asarray(sc.xyzi[::16, :3], dtype=np.float64), axis=1)
         for sc in run.lidar]
    a = np.concatenate(r) if r else np.zeros(0)
    a = a[np.isfinite(a) & (a > 0)]
    return float(np.median(a)) if len(a) else None


def _fmt_pct(v: float | None) -> str:
    return "n/a" if v is None else f"{v:+.4f} %"


def _groundtruth(g) -> GroundTruthResult | None:
    """The report's view of a :class:`~services.inspection.groundtruth.GroundTruthComparison`
    (its ``to_dict``, typed)."""
    if g is None:
        return None
    d = g.to_dict()
    return GroundTruthResult(
        n_points=d["n_points"], n_gt_samples=d["n_gt_samples"],
        cloud_to_mesh_m=DistanceStats(**d["cloud_to_mesh_m"]),
        mesh_to_cloud_m=DistanceStats(**d["mesh_to_cloud_m"]),
        thresholds={k: ThresholdScores(**v) for k, v in d["thresholds"].items()})


def _build_report(run: RunData, selection: SelectionSummary, sel, chosen: list[Frame], res,
                  dense, opt: PipelineOptions, *, registration: LidarRegistration | None,
                  groundtruth_source: str | None,
                  groundtruth_stretch: tuple[float, float] | None, sections: list,
                  lidar_sections: list, sections_prior: list, design_area: float | None,
                  flown: tuple[float, float] | None, in_view: set[float],
                  true_areas: dict[float, float],
                  prior_scale_sigma: float | None, gt_dense, gt_sparse, ties: TiePoints,
                  conf: ConfidenceSummary, cent: CentringSeries, exports: Exports,
                  timings: dict) -> ReconstructionReport:
    rms = [s.rms_reprojection_px for s in res.per_image.values()]
    dense_b = _sections_block(sections, flown, true_areas, in_view)
    lidar_b = _sections_block(lidar_sections, flown, true_areas)  # it scans all round
    prior_b = _sections_block(sections_prior, flown, true_areas, in_view)
    scale, warnings = scale_uncertainty(registration, prior_scale_sigma,
                                        has_lidar=bool(run.lidar),
                                        lidar_median_range_m=_median_range(run))
    if sections and dense_b.never_in_view:
        warnings.append(
            f"{dense_b.never_in_view} station(s) of the flown stretch were never whole in a "
            "registered camera's frame (the first metres after take-off, seen only ahead of "
            "a forward camera): listed, not counted, not in coverage_min")
    if sections and dense_b.not_measured:
        warnings.append(
            f"{dense_b.not_measured} station(s) of the flown stretch not measured (coverage "
            f"below {opt.sections.min_coverage:.0%} of the perimeter or a gap longer than "
            f"{opt.sections.max_gap_m:g} m): no area is given for them")
    gtd, gts = _groundtruth(gt_dense), _groundtruth(gt_sparse)

    def c2m(key: str) -> float | None:
        return None if gtd is None else getattr(gtd.cloud_to_mesh_m, key)

    def fs(tau: str) -> float | None:
        return None if gtd is None or tau not in gtd.thresholds else gtd.thresholds[tau].fscore

    length = sel.length_m
    lat = np.asarray(cent.lateral_m)
    overlaps = sel.successive_overlaps[: len(chosen) - 1]
    from_truth = run.pose_source is PoseSource.SIM_TRUTH
    return ReconstructionReport(
        run=run.summary(),
        surfaces=Surfaces(
            sparse="SfM tie points (COLMAP): registered_images, points_sparse, "
                   "reproj_rms_px_*, tie points, confidence, groundtruth_sparse",
            dense="CPU plane-sweep dense cloud"
                  + (", similarity-registered to the LiDAR cloud (lidar_registration; "
                     "area_error_pct_median_prior_scale: before, on the priors' scale)"
                     if sections_prior else "")
                  + ": stations, area_error_pct_median, c2m_*, fscore_*, groundtruth_dense",
            lidar="LiDAR scans placed with the body poses: *_lidar"
                  + ("" if lidar_sections else " (n/a: no LiDAR scans in the run)"),
            poses=f"camera poses from {run.pose_source.value}"
                  + (" (simulator ground truth, evaluation only)" if from_truth else "")),
        selection=selection,
        lidar_registration=registration,
        groundtruth_source=groundtruth_source,
        groundtruth_stretch_m=groundtruth_stretch,
        images_total=len(run.frames),
        images_with_pose=len(run.posed_frames),
        pose_source=run.pose_source,
        pose_source_is_ground_truth=from_truth,
        images_selected=len(chosen),
        selection_threshold=opt.threshold,
        images_per_100m=_r(100.0 * len(chosen) / length if length > 0 else np.nan, 3),
        overlap_min=_r(float(np.min(overlaps)) if len(chosen) > 1 else np.nan),
        overlap_median=_r(float(np.median(overlaps)) if len(chosen) > 1 else np.nan),
        registered_images=res.n_registered,
        points_sparse=res.n_points,
        points_dense=len(dense.points),
        reproj_rms_px_median=_r(float(np.nanmedian(rms)) if rms else np.nan),
        reproj_rms_px_all=_r(res.rms_reprojection_px),
        tie_points_per_image_median=_r(float(np.median(
            [s.n_tie_points for s in res.per_image.values()])) if rms else np.nan, 1),
        centre_rms_to_prior_m=_r(res.centre_rms_to_prior_m),
        roll_fix_deg=_r(res.roll_fix_deg, 3),
        attitude_rms_deg=_r(res.attitude_rms_deg, 3),
        warnings=tuple(warnings),
        scale=scale,
        design_area_m2=_r(design_area),
        measurement_settings=opt.sections.to_dict(),
        measurement_settings_source=opt.settings_source,
        stations=dense_b.rows,
        stations_counted=dense_b.counted,
        stations_not_measured=dense_b.not_measured,
        stations_never_in_full_view=dense_b.never_in_view,
        coverage_min=dense_b.coverage_min,
        coverage_median=dense_b.coverage_median,
        coverage_by_sector_min=dense_b.sector_min,
        area_vs_design_pct_median=_r(dense_b.vs_design_median),
        deviation_vs_design_m_max_abs=dense_b.deviation_max_abs,
        area_error_pct_median=_r(dense_b.error[0]),
        area_error_pct_p95=_r(dense_b.error[1]),
        area_error_pct_max=_r(dense_b.error[2]),
        area_error_pct_median_prior_scale=_r(prior_b.error[0]) if sections_prior else NA,
        flown_stretch_m=(_r(flown[0], 2), _r(flown[1], 2)) if flown else None,
        area_error_pct_median_lidar=_r(lidar_b.error[0]) if lidar_sections else NA,
        stations_lidar=lidar_b.rows if lidar_sections else NA,
        c2m_median_m=_r(c2m("median"), 5),
        c2m_p95_m=_r(c2m("p95"), 5),
        fscore_2cm=_r(fs("2cm")),
        fscore_5cm=_r(fs("5cm")),
        fscore_10cm=_r(fs("10cm")),
        groundtruth_dense=gtd,
        groundtruth_sparse=gts,
        per_image=tuple(PerImageResult(name=n,
                                       rms_reprojection_px=_r(res.per_image[n].rms_reprojection_px),
                                       n_tie_points=res.per_image[n].n_tie_points,
                                       prior_error_m=_r(res.per_image[n].prior_error_m))
                        for n in res.registered),
        tie_points_vs_distance=ties.bins,
        confidence=conf,
        centring=CentringSummary(
            reference=cent.reference,
            lateral_abs_median_m=_r(float(np.median(np.abs(lat))) if len(lat) else np.nan),
            lateral_abs_max_m=_r(float(np.max(np.abs(lat))) if len(lat) else np.nan)),
        exports=exports,
        timings_s=timings,
    )
