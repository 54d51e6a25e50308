"""``adit demo --compare`` (issue 16): the comparison table and goals from two runs' files (no
flights), and the option's plumbing (the commands it runs, with a fake ``adit``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from services.tools import demo
from services.tools.demo_compare import (
    COMPARE_LENGTH_M,
    PUBLISHED,
    CompareRun,
    common_area,
    compare_rows,
    goal_checks,
    run_compare,
)


def _paper_quality(bins: tuple[float, ...], majority: tuple[float | None, ...],
                   table2: tuple[float, ...]) -> dict:
    return {
        "n_points": 2074, "validated_fraction": 0.91,
        "fig9_pair": {"image_a": "a", "image_b": "b", "distance_m": 1.2, "validated": 150,
                      "invalidated": 50},
        "tie_points": [{"share_of_tie_points": s, "share_images_majority_validated": m}
                       for s, m in zip(bins, majority, strict=True)],
        "table2": [{"colour": c, "percentage": p}
                   for c, p in zip(("red", "yellow", "green", "blue"), table2, strict=True)]}


PAPER = CompareRun(
    method="paper",
    summary={"distance_m": 39.6, "mean_speed_mps": 2.11, "centring_rms_m": 0.25,
             "centring_max_m": 1.1, "centring_lateral_rms_m": 0.12,
             "centring_vertical_rms_m": 0.21, "collisions": 0, "min_clearance_m": 2.09},
    report={"images_total": 400, "images_selected": 35, "registered_images": 33,
            "reproj_rms_px_median": 0.61, "points_sparse": 5000,
            "area_error_pct_median": 0.9, "area_error_pct_median_lidar": 0.8},
    paper=_paper_quality((1.0, 0.0, 0.0, 0.0), (0.73, None, None, None), (10, 60, 25, 5)))
ADIT = CompareRun(
    method="adit",
    summary={"distance_m": 40.2, "mean_speed_mps": 2.8, "centering_rms_m": 0.03,
             "centring_max_m": 0.1, "collisions": 0},
    report={"images_total": 200, "images_selected": 30, "registered_images": 30,
            "reproj_rms_px_median": 0.5, "points_sparse": 4000, "area_error_pct_median": 0.85})


def test_the_table_has_each_measure_for_both_methods_and_the_published_numbers() -> None:
    rows = {r[0]: r[1:] for r in compare_rows(PAPER, ADIT)}
    assert rows["mean speed [m/s]"] == ("2.11", "2.80", PUBLISHED["speed"])
    # the new key and the old alias both read
    assert rows["centring RMS [m] (vs the true section centre)"][:2] == ("0.250", "0.030")
    assert rows["centring max [m]"][:2] == ("1.100", "0.100")
    assert rows["  lateral / vertical RMS [m]"][0] == "0.120 / 0.210"
    assert rows["collisions"][:2] == ("0", "0")
    assert rows["images kept"][:2] == ("35 of 400", "30 of 200")
    assert rows["registered images"][:2] == ("33", "30")
    assert rows["reprojection RMS per image (Eq. 5), median [px]"][:2] == ("0.61", "0.50")
    assert rows["tie points (3D points of the sparse model)"][:2] == ("5000", "4000")
    assert rows["tie points validated by Eqs. 3-4 at 95 %"][0].startswith(
        "2074 points, 91 % validated; best pair: 200 matches, 150 validated (75 %)")
    key = "tie points by pair distance [%] (<= 50 m / 50-100 m / 100-200 m / > 200 m)"
    assert rows[key] == ("100 / 0 / 0 / 0", "n/a", "55 / 28 / 10 / 7")
    assert rows["images with > half their tie points validated [%]"][0] == "73 / - / - / -"
    assert rows["confidence classes red / yellow / green / blue [%] (Table 2)"][:2] == (
        "10.0 / 60.0 / 25.0 / 5.0", "n/a")
    # an older report's area error is against the design; a newer one has both
    design = "area vs the design [%] (median |difference| over stations, dense; the paper's " \
        "measure)"
    truth = "area error vs the as-built truth [%] (median |error|, dense; simulation)"
    assert rows[design] == ("0.90", "0.85", PUBLISHED["area"])
    assert rows[truth][:2] == ("n/a", "n/a")
    newer = CompareRun("paper", report={"area_vs_design_pct_median": 0.92,
                                        "area_error_pct_median": 0.31})
    rows2 = {r[0]: r[1:] for r in compare_rows(newer, ADIT)}
    assert rows2[design][0] == "0.92" and rows2[truth][0] == "0.31"
    assert rows["  LiDAR cross-sections [%]"][:2] == ("0.80", "n/a")


def test_the_goals_are_checked_on_the_two_runs() -> None:
    g = {c.goal: c for c in goal_checks(PAPER, ADIT)}
    assert g["paper mode: no collision"].met is True
    ratio = g["adit beats paper on centring RMS by >= 5x"]
    assert ratio.met is True and "8.3x" in ratio.detail
    assert g["adit beats paper on area error"].met is True
    worse = CompareRun("adit", summary={"centring_rms_m": 0.06},
                       report={"area_error_pct_median": 1.2})
    g = {c.goal: c.met for c in goal_checks(
        CompareRun("paper", summary={**PAPER.summary, "collisions": 2}, report=PAPER.report),
        worse)}
    assert g == {"paper mode: no collision": False,
                 "adit beats paper on centring RMS by >= 5x": False,
                 "adit beats paper on area error": False}
    none = {c.goal: c.met for c in goal_checks(CompareRun("paper"), CompareRun("adit"))}
    assert set(none.values()) == {None}


def _station(m: float, counted: bool, err: float | None) -> dict:
    return {"station_m": m, "measured": counted, "counted": counted, "area_error_pct": err,
            "area_m2": 70.0 if counted else None}


def _report(stations: list[dict]) -> dict:
    n = sum(1 for s in stations if s["counted"])
    errs = sorted(abs(s["area_error_pct"]) for s in stations if s["counted"])
    return {"stations": stations, "stations_counted": n,
            "area_vs_design_pct_median": 0.9 if n else None,
            "area_error_pct_median": errs[len(errs) // 2] if errs else None}


def test_the_area_goal_compares_the_stations_both_methods_counted() -> None:
    # paper counted 15-30 m, adit 20-35 m (35 m beyond the paper's flown stretch): the goal
    # is on 20, 25, 30 m only; the medians by hand: paper |-0.3, 0.5, 0.4| -> 0.4, adit 0.2
    paper = CompareRun("paper", report=_report([
        _station(15, True, 0.1), _station(20, True, -0.3), _station(25, True, 0.5),
        _station(30, True, 0.4), _station(35, False, None)]))
    adit = CompareRun("adit", report=_report([
        _station(15, False, None), _station(20, True, 0.1), _station(25, True, -0.2),
        _station(30, True, 0.3), _station(35, True, 2.0)]))
    c = common_area(paper, adit)
    assert c.stations == (20.0, 25.0, 30.0) and c.counted == {"paper": 4, "adit": 4}
    assert c.paper_pct == 0.4 and abs(c.adit_pct - 0.2) < 1e-12
    g = {x.goal: x for x in goal_checks(paper, adit)}["adit beats paper on area error"]
    assert g.met is True and "20, 25, 30 m" in g.detail and "0.20 %" in g.detail
    rows = {r[0]: r[1:] for r in compare_rows(paper, adit)}
    assert rows["  on the stations both counted (20, 25, 30 m) [%]"][:2] == ("0.40", "0.20")
    key = "stations counted (area measured: >= 95 % coverage, no gap > 1 m, flown stretch)"
    assert rows[key][:2] == ("4 (15, 20, 25, 30 m)", "4 (20, 25, 30, 35 m)")


def test_a_method_that_counted_no_station_is_not_measured_not_passed() -> None:
    paper = CompareRun("paper", report=_report([_station(15, True, 0.3),
                                                _station(20, True, 0.4)]))
    adit = CompareRun("adit", report=_report([_station(15, False, None),
                                              _station(20, False, None)]))
    g = {x.goal: x for x in goal_checks(paper, adit)}["adit beats paper on area error"]
    assert g.met is None and g.detail.startswith("not measured")
    assert "adit run counted no station" in g.detail
    rows = {r[0]: r[1:] for r in compare_rows(paper, adit)}
    key = "stations counted (area measured: >= 95 % coverage, no gap > 1 m, flown stretch)"
    assert rows[key][1] == "0: no station passed the coverage gate"
    truth = "area error vs the as-built truth [%] (median |error|, dense; simulation)"
    assert rows[truth][:2] == ("0.40", "not measured (no station counted)")
    assert rows["  on the stations both counted (none) [%]"][1].startswith("not measured")
    # no common station although each counted some: not measured either
    adit2 = CompareRun("adit", report=_report([_station(25, True, 0.1)]))
    g2 = {x.goal: x for x in goal_checks(paper, adit2)}["adit beats paper on area error"]
    assert g2.met is None and "no station was counted by both" in g2.detail


def test_a_missing_run_reads_na_everywhere() -> None:
    rows = compare_rows(CompareRun("paper"), CompareRun("adit"))
    assert all(r[1] == r[2] for r in rows)
    assert {r[1] for r in rows} <= {"n/a", "n/a / n/a"}


def _fake_adit(calls: list[tuple[str, ...]]):  # type: ignore[no-untyped-def]
    """Writes what each command would: a summary for a flight, a report for a reconstruction."""

    def adit(*argv: str) -> int:
        calls.append(argv)
        if argv[0] == "mission":
            run = Path(argv[argv.index("--run-dir") + 1])
            run.mkdir(parents=True)
            src = PAPER if argv[argv.index("--method") + 1] == "paper" else ADIT
            (run / "summary.json").write_text(json.dumps(dict(src.summary)))
        elif argv[0] == "reconstruct":
            out = Path(argv[argv.index("--out") + 1])
            out.mkdir(parents=True)
            src = PAPER if out.parent.name == "paper" else ADIT
            (out / "report.json").write_text(json.dumps(dict(src.report)))
            (out / "paper_quality.json").write_text(json.dumps(dict(src.paper)))
            (out / "report.html").write_text("<html></html>")
            (out / "figures" / "paper").mkdir(parents=True)
            (out / "figures" / "paper" / "fig06_sectors.png").write_bytes(b"png")
        return 0
    return adit


def test_compare_flies_both_methods_on_the_same_world_then_reconstructs_and_reports(
        tmp_path: Path) -> None:
    calls: list[tuple[str, ...]] = []
    assert run_compare(tmp_path, 30.0, 900.0, _fake_adit(calls)) == 0
    flights = [c for c in calls if c[0] == "mission"]
    assert [c[c.index("--method") + 1] for c in flights] == ["paper", "adit"]
    for c in flights:  # the same world, length, camera on, the profile's lockstep
        assert c[c.index("--world") + 1] == "highway" and c[c.index("--length") + 1] == "30"
        assert "--camera" in c and "--mode" not in c and "--set" not in c
    assert [c[1] for c in calls if c[0] == "reconstruct"] == [
        str(tmp_path / "paper"), str(tmp_path / "adit")]
    data = json.loads((tmp_path / "compare.json").read_text())
    assert data["runs"]["paper"]["report_html"] == "paper/reconstruction/report.html"
    assert {g["goal"]: g["met"] for g in data["goals"]}["adit beats paper on area error"]
    page = (tmp_path / "compare.html").read_text()
    assert "paper method (ours)" in page and "0.250" in page and "30 m" in page
    assert "paper/reconstruction/report.html" in page
    assert "paper/reconstruction/figures/paper/fig06_sectors.png" in page
    assert "Fig. 6 (paper method)" in page and "Fig. 6 (adit method)" in page
    md = (tmp_path / "compare.md").read_text()
    assert md.count("|") > 50
    # every row of the 4-column table has 5 column bars ("median |error|" is escaped)
    table = [ln for ln in md.splitlines() if ln.startswith("| ") and "paper" not in ln[:9]]
    rows4 = [ln for ln in table if ln.replace("\\|", "").count("|") == 5]
    assert len(rows4) >= len(compare_rows(PAPER, ADIT))
    assert all(ln.replace("\\|", "").count("|") in (4, 5) for ln in table)


def test_a_failed_flight_still_writes_the_report_and_fails(tmp_path: Path) -> None:
    calls: list[tuple[str, ...]] = []
    def adit(*argv: str) -> int:
        calls.append(argv)
        return 1  # nothing written
    assert run_compare(tmp_path, 30.0, 900.0, adit) == 1
    assert not [c for c in calls if c[0] == "reconstruct"]
    assert "n/a" in (tmp_path / "compare.html").read_text()


def test_the_demo_option_runs_the_comparison_with_its_default_length(monkeypatch,
                                                                     tmp_path: Path) -> None:
    p = argparse.ArgumentParser()
    demo.add_args(p)
    seen: dict = {}

    def fake(out: Path, length: float, timeout: float, adit) -> int:  # type: ignore[no-untyped-def]
        seen.update(out=out, length=length, timeout=timeout, adit=adit)
        return 0

    monkeypatch.setattr("services.tools.demo_compare.run_compare", fake)
    assert demo.demo(p.parse_args(["--compare", "--run-dir", str(tmp_path)])) == 0
    assert seen["length"] == COMPARE_LENGTH_M and seen["out"] == tmp_path.resolve()
    assert seen["adit"] is demo._adit
    demo.demo(p.parse_args(["--compare", "--length", "25"]))
    assert seen["length"] == 25.0 and seen["out"].name.startswith("compare-")
    assert p.parse_args([]).compare is False and p.parse_args([]).length is None
