"""The analysis in adit's own inspection job (issue 14): the files beside report.html, gaps as
"not measured", the built-in envelopes, the anomaly score from the world's export, the report's
section in HTML and PDF."""

from __future__ import annotations

import json

import ezdxf
import laspy
import numpy as np
import pytest

from domain.world import InjectedAnomaly
from services.inspection.analysis.clearance import write_envelope
from services.inspection.analysis.devmap import DeviationMap
from services.inspection.analysis.envelopes import (
    BUILTIN_ENVELOPES,
    builtin_envelope,
    run_envelope,
)
from services.inspection.analysis.injob import analyse_job, report_items
from services.inspection.analysis.pdf import write_pdf
from services.inspection.design import RunDesign
from tests.services.inspection.analysis.simbuilt import built_tunnel, write_truth

LENGTH = 20.0


@pytest.fixture(scope="module")
def highway(tmp_path_factory):
    """A 20 m stretch of the as-built highway with two spalls, its crown unseen between
    stations 8 and 12 (a gap), the world's truth files in ``truth/``."""
    t = built_tunnel("highway", LENGTH, seed=3, injected=(
        InjectedAnomaly(5.0, 60.0, 0.6, 0.04), InjectedAnomaly(15.0, 120.0, 0.8, 0.05)))
    root = tmp_path_factory.mktemp("job")
    write_truth(t, root / "truth", "highway")
    pts = t.sample(400.0, 0.003, 1)
    s, yz = t.design.centreline.world_to_section(pts)
    hidden = (s > 8.0) & (s < 12.0) & (yz[:, 1] > 6.0)
    design = RunDesign(t.design.centreline, t.design.profiles, "built-in highway design")
    env, src = run_envelope({"kind": "highway"})
    job = analyse_job(pts[~hidden], design, root / "out", envelope=env, envelope_source=src,
                      truth_dir=root / "truth")
    return job, root / "out"


def test_files_beside_the_report_and_gaps_unmeasured(highway):
    job, out = highway
    assert job.error is None and job.analysis is not None
    for key in ("analysis_json", "deviation_map_png", "deviation_map_npz", "deviation_map_csv",
                "anomalies_csv", "stations_csv", "sections_csv", "sections_dxf", "cloud_las",
                "cloud_ply", "clearance_png", "anomaly_score_json"):
        assert (out / job.files[key]).is_file(), key
    dmap = DeviationMap.load(out / job.files["deviation_map_npz"])
    rows = (dmap.stations_m > 8.5) & (dmap.stations_m < 11.5)
    crown = np.abs(dmap.angle_deg - 90.0) < 20.0
    assert not dmap.measured[np.ix_(rows, crown)].any()  # the gap is not filled
    assert dmap.measured[~rows].mean() > 0.95
    st = {round(x.station_m): x for x in job.analysis.sections}
    assert st[10].area_m2 is None and st[10].gaps  # "not measured", not the design's area
    assert st[5].area_m2 is not None
    assert ezdxf.readfile(out / job.files["sections_dxf"]).modelspace().query("LWPOLYLINE")
    las = laspy.read(out / job.files["cloud_las"])
    assert len(las.points) == len(job.analysis.s)


def test_clearance_and_score_in_the_report(highway, tmp_path):
    job, out = highway
    c = json.loads((out / job.files["analysis_json"]).read_text())["clearance"]
    assert c["envelope"]["name"] == "road_box_9.0x4.8"
    assert c["min_margin_m"] > 0.1  # the 4.8 m road box fits the highway with room
    assert c["n_fail"] == 0
    score = json.loads((out / "anomaly_score.json").read_text())
    assert score["n_true"] == 2 and score["recall"] == 1.0 and score["precision"] == 1.0
    items = report_items(job)
    imgs = [x[1] for k, x in items if k == "img"]
    assert job.files["deviation_map_png"] in imgs and job.files["clearance_png"] in imgs
    text = " ".join(str(x) for _, x in items)
    assert "not measured" in text and "precision 1.0" in text
    assert "**warning:** the cloud's cell noise" not in text  # 3 mm noise: fine for 20 mm
    pdf = write_pdf([("h1", "adit inspection report"), *items], out, tmp_path / "r.pdf")
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF") and data.count(b"/Type /Page\n") + data.count(
        b"/Type /Page ") >= 2


def test_run_envelopes(tmp_path):
    env, src = run_envelope({"kind": "rail"})
    assert env is not None and env.name == "rail_gauge_gc" and "rail" in src
    assert run_envelope({"kind": "mine"})[0] is None
    assert run_envelope(None)[0] is None
    assert run_envelope({"kind": "highway"}, {"inspection": {"envelope": "none"}})[0] is None
    p = write_envelope(builtin_envelope("road_box_8.0x4.5"), tmp_path / "box.json")
    env, src = run_envelope({"kind": "highway"}, override=str(p))
    assert env.name == "road_box_8.0x4.5" and "file" in src
    with pytest.raises(KeyError, match=r"road_box_9\.0x4\.8"):
        run_envelope({"kind": "highway"}, override="no_such_gauge")
    assert set(BUILTIN_ENVELOPES) >= {"road_box_9.0x4.8", "rail_gauge_gc"}


def test_a_cloud_off_the_design_is_an_error_not_a_crash(tmp_path):
    t = built_tunnel("metro", 5.0, seed=1)
    design = RunDesign(t.design.centreline, t.design.profiles, "x")
    job = analyse_job(np.random.default_rng(0).normal(50.0, 1.0, (500, 3)), design, tmp_path)
    assert job.analysis is None and "near the design" in job.error
    assert "Not analysed" in report_items(job)[1][1]


def test_a_noisy_cloud_is_flagged(tmp_path):
    """Range noise of 3 cm (a poor dense cloud): the report says the anomaly list is noise."""
    t = built_tunnel("metro", 8.0, seed=2)
    design = RunDesign(t.design.centreline, t.design.profiles, "x")
    job = analyse_job(t.sample(1500.0, 0.03, 1), design, tmp_path)
    assert job.analysis.detection.sigma_m > 0.007
    assert any("the anomaly list below holds noise" in str(x) for _, x in report_items(job))
