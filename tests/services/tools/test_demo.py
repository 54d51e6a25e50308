"""The headline table of ``adit demo`` (paper vs adit) from a summary and a report."""

from __future__ import annotations

from services.tools.demo import headline, print_table


def test_headline_takes_adit_figures_from_summary_and_report(capsys) -> None:
    summary = {"distance_m": 58.4, "mean_speed_mps": 2.9, "centering_rms_m": 0.081,
               "collisions": 0}
    report = {"images_total": 290, "images_selected": 41, "registered_images": 41,
              "reproj_rms_px_median": 0.52, "design_area_m2": 70.72,
              "area_error_pct_median": 0.31, "area_error_pct_p95": 0.42,
              "area_error_pct_max": 0.5, "area_vs_design_pct_median": 0.8,
              "stations_counted": 2, "stations_not_measured": 1, "coverage_min": 0.93,
              "scale": {"source": "lidar", "sigma_pct": 0.012, "ok": False},
              "c2m_median_m": 0.034, "fscore_5cm": 0.66,
              "stations": [{"station_m": 10.0, "area_m2": 70.5, "counted": True},
                           {"station_m": 15.0, "area_m2": 70.9, "counted": True},
                           {"station_m": 20.0, "area_m2": 60.0, "counted": False}]}
    rows = {r[0]: (r[1], r[2]) for r in headline(summary, report)}
    assert rows["length flown [m]"] == ("200", "58.4")
    assert rows["mean speed [m/s]"] == ("2.08", "2.90")
    assert rows["images kept"][1] == "41 of 290"
    assert rows["cross-section area [m²] (median station)"] == ("70.57", "70.90")
    assert rows["area error [%] vs the as-built truth, median / p95 / max"] == (
        "0.21 (median, vs design)", "0.31 / 0.42 / 0.50")
    assert rows["area vs design [%] (median |.|: the as-built's deviation)"][1] == "0.80"
    assert rows["stations measured / not measured (flown stretch)"][1] == "2 / 1"
    assert rows["metric scale (uncertainty [%])"][1] == \
        "lidar (0.012), NOT TRUSTED: see the warnings"
    print_table(headline(summary, report))
    out = capsys.readouterr().out
    assert "| measure" in out and "70.72" in out


def test_headline_with_no_reconstruction_says_na() -> None:
    rows = {r[0]: r[2] for r in headline({"distance_m": 12.0}, {})}
    assert rows["registered images"] == "n/a" and rows["F-score at 5 cm"] == "n/a"


def test_headline_reads_the_centring_key_and_its_old_alias() -> None:
    new = {r[0]: r[2] for r in headline({"centring_rms_m": 0.05, "centering_rms_m": 0.05}, {})}
    old = {r[0]: r[2] for r in headline({"centering_rms_m": 0.081}, {})}
    assert new["centring RMS [m]"] == "0.050" and old["centring RMS [m]"] == "0.081"


def test_the_demo_runs_in_the_repository_and_records_under_its_recordings_folder() -> None:
    # services/tools/demo.py: the run folder and the diagnostics profile are the repository's
    # (a layout move once put them under services/)
    from services.tools import demo

    assert (demo.ROOT / "pyproject.toml").is_file() and (demo.ROOT / "recordings").is_dir()
    assert demo.CHATTER.is_file()
