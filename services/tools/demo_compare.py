"""``adit demo --compare``: the paper's method beside adit's own, on the same flight (issue 16).

1. ``adit mission --method paper --camera`` (``deploy/paper.toml``: Algorithm 1 as published, the
   paper's D435i at 1280 x 720, 10 fps) and ``adit mission --method adit --camera``
   (``deploy/mission.toml``) on the same world (the as-built highway), length and seeds,
   lockstep (so the load of the machine does not change either flight);
2. ``adit reconstruct`` of each run (its report carries the paper's figures,
   :mod:`services.inspection.paper_report`);
3. one report, ``compare.md`` / ``compare.html`` / ``compare.json`` in the comparison's folder:
   the table paper method vs adit method vs the paper's published numbers
   (:func:`compare_rows`), the goals checked (:func:`goal_checks`) and links to both runs'
   reports.

The published numbers (:data:`PUBLISHED`) are the paper's own (Sect. 3); where the paper gives
none the cell says so. The paper flew 200 m; the default here is shorter so that both flights
and both reconstructions fit the 20 minutes on 2 cores (the reason is written into the report).
"""

from __future__ import annotations

import html
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["COMPARE_LENGTH_M", "PUBLISHED", "CommonArea", "CompareRun", "common_area",
           "compare_rows", "counted_stations", "goal_checks", "load_compare_run", "run_compare",
           "write_compare_report"]

COMPARE_LENGTH_M = 30.0
"""Default ``--compare`` flight [m]. The paper's 200 m twice, with its 1280 x 720 camera at
10 fps (about a second of rendering per frame on one core) and two reconstructions, takes well
over an hour on 2 cores. Measured on the shared 2-core VM, step by step at a lighter load: a
30 m paper-mode flight with its camera 213 s, its reconstruction 277 s, adit's flight 89 s and
reconstruction 152 s (12 min in all). One whole ``adit demo --compare`` from a clean clone
(2026-12-18, while the full test suite and other flights ran: 1-min load average median 9.9,
max 25 on 2 cores) took 29.4 min: paper flight 306 s, its reconstruction 971 s (image
selection of its 341 frames 461 s), adit's flight 312 s, reconstruction 172 s; 1067 s of CPU
(user + system) in all. 30 m gives each method 3 counted stations (20, 25, 30 m): the first
~15 m are seen only ahead of the forward camera (never framed whole), and the flown stretch
ends ~2 m past the length. Again after 306c733 (the faster image selection), from the clean
clone of 2bca4b9 that had just run .ci/run, on the quiet 2-core VM (load average 1.5-3.0, no
other job): 707 s = 11.8 min (paper flight 244 s, its reconstruction 264 s, adit's flight 92 s,
reconstruction 107 s; 14 min 16 s of user CPU)."""

PUBLISHED: Mapping[str, str] = {
    "length": "200 (real highway tunnel); ~250 (simulated mine)",
    "speed": "2.08 (200 m in 96 s)",
    "centring": "not published",
    "collisions": "none reported",
    "images": "122 selected (simulated mine, ~250 m, 70 % overlap)",
    "registered": "not published",
    "reprojection": "< 1 where > 100 matches, > 2 where < 40 (Fig. 23 text)",
    "tie_points": "Fig. 9: 282 matches, 138 validated (49 %)",
    "tie_bins": "55 / 28 / 10 / 7",
    "tie_majority": "73 / 50 / - / -",
    "classes": "14.4 / 70.2 / 14.9 / 0.5 (Table 2, pixels of the confidence map)",
    "area": "0.21 (70.57 vs 70.72 m²)",
}
"""The paper's published figures, as the table shows them."""

_BINS = ("<= 50 m", "50-100 m", "100-200 m", "> 200 m")


@dataclass(frozen=True)
class CompareRun:
    """One method's results: ``summary`` (``summary.json`` of ``adit mission``), ``report``
    (``report.json`` of ``adit reconstruct``) and ``paper`` (``paper_quality.json``); an empty
    dict where the file is missing (the step failed). ``report_html``: the run's HTML report,
    relative to the comparison's folder (``""``: none)."""

    method: str
    summary: Mapping[str, Any] = field(default_factory=dict)
    report: Mapping[str, Any] = field(default_factory=dict)
    paper: Mapping[str, Any] = field(default_factory=dict)
    report_html: str = ""
    run_dir: str = ""


def _read(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def load_compare_run(method: str, run_dir: Path, base: Path) -> CompareRun:
    """The files a flight + reconstruction wrote under ``run_dir`` (reconstruction in
    ``run_dir/reconstruction``); paths in the result relative to ``base``."""
    rec = run_dir / "reconstruction"
    html_path = rec / "report.html"
    return CompareRun(method=method, summary=_read(run_dir / "summary.json"),
                      report=_read(rec / "report.json"), paper=_read(rec / "paper_quality.json"),
                      report_html=str(html_path.relative_to(base)) if html_path.is_file() else "",
                      run_dir=str(run_dir))


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _f(v: Any, nd: int = 2, unit: str = "") -> str:
    f = _num(v)
    if f is None:
        return "n/a"
    return f"{f:.{nd}f}{unit}"


def _centring(s: Mapping[str, Any], k: str) -> Any:
    return s.get(f"centring_{k}", s.get(f"centering_{k}"))


def _bins(p: Mapping[str, Any], key: str) -> str:
    rows = p.get("tie_points") or []
    if not rows:
        return "n/a"
    vals = []
    for r in rows:
        v = _num(r.get(key))
        vals.append("-" if v is None else f"{100 * v:.0f}")
    return " / ".join(vals)


def _classes(p: Mapping[str, Any]) -> str:
    rows = p.get("table2") or []
    if not rows:
        return "n/a"
    return " / ".join(f"{_num(r.get('percentage')) or 0.0:.1f}" for r in rows)


def _fig9(p: Mapping[str, Any]) -> str:
    f = p.get("fig9_pair")
    if not f:
        return "n/a"
    v, i = int(f.get("validated", 0)), int(f.get("invalidated", 0))
    n = v + i
    share = 100 * (_num(p.get("validated_fraction")) or 0.0)
    head = f"{p.get('n_points', 'n/a')} points, {share:.0f} % validated"
    return f"{head}; best pair: {n} matches, {v} validated ({100 * v / n:.0f} %)" if n else head


def _images(r: Mapping[str, Any]) -> str:
    if not r:
        return "n/a"
    return f"{r.get('images_selected', 'n/a')} of {r.get('images_total', 'n/a')}"


def compare_rows(paper: CompareRun, adit: CompareRun) -> list[tuple[str, str, str, str]]:
    """The table: (measure, paper method (ours), adit method, the paper's published numbers).
    Pure: reads the runs' dicts only (missing values are ``n/a``)."""
    def both(fn: Callable[[CompareRun], str], published: str, label: str
             ) -> tuple[str, str, str, str]:
        return (label, fn(paper), fn(adit), published)

    common = common_area(paper, adit)

    rows = [
        both(lambda c: _f(c.summary.get("distance_m"), 1), PUBLISHED["length"],
             "length flown [m]"),
        both(lambda c: _f(c.summary.get("mean_speed_mps")), PUBLISHED["speed"],
             "mean speed [m/s]"),
        both(lambda c: _f(_centring(c.summary, "rms_m"), 3), PUBLISHED["centring"],
             "centring RMS [m] (vs the true section centre)"),
        both(lambda c: (f"{_f(_centring(c.summary, 'lateral_rms_m'), 3)} / "
                        f"{_f(_centring(c.summary, 'vertical_rms_m'), 3)}"),
             PUBLISHED["centring"], "  lateral / vertical RMS [m]"),
        both(lambda c: _f(_centring(c.summary, "max_m"), 3), PUBLISHED["centring"],
             "centring max [m]"),
        both(lambda c: str(c.summary.get("collisions", "n/a")), PUBLISHED["collisions"],
             "collisions"),
        both(lambda c: _f(c.summary.get("min_clearance_m")), "not published",
             "min clearance [m]"),
        both(lambda c: _images(c.report), PUBLISHED["images"], "images kept"),
        both(lambda c: str(c.report.get("registered_images", "n/a")), PUBLISHED["registered"],
             "registered images"),
        both(lambda c: _f(c.report.get("reproj_rms_px_median")), PUBLISHED["reprojection"],
             "reprojection RMS per image (Eq. 5), median [px]"),
        both(lambda c: str(c.report.get("points_sparse", "n/a")), "not published",
             "tie points (3D points of the sparse model)"),
        both(lambda c: _fig9(c.paper), PUBLISHED["tie_points"],
             "tie points validated by Eqs. 3-4 at 95 %"),
        both(lambda c: _bins(c.paper, "share_of_tie_points"), PUBLISHED["tie_bins"],
             f"tie points by pair distance [%] ({' / '.join(_BINS)})"),
        both(lambda c: _bins(c.paper, "share_images_majority_validated"),
             PUBLISHED["tie_majority"], "images with > half their tie points validated [%]"),
        both(lambda c: _classes(c.paper), PUBLISHED["classes"],
             "confidence classes red / yellow / green / blue [%] (Table 2)"),
        both(_stations_cell, "not published",
             "stations counted (area measured: >= 95 % coverage, no gap > 1 m, flown stretch)"),
        both(lambda c: _area_cell(c, c.report.get("area_vs_design_pct_median",
                                                  c.report.get("area_error_pct_median"))),
             PUBLISHED["area"], "area vs the design [%] (median |difference| over stations, "
             "dense; the paper's measure)"),
        both(lambda c: _area_cell(c, c.report.get("area_error_pct_median"))
             if "area_vs_design_pct_median" in c.report else "n/a",
             "n/a (no as-built truth)",
             "area error vs the as-built truth [%] (median |error|, dense; simulation)"),
        both(lambda c: _common_cell(common, c), "n/a",
             f"  on the stations both counted ({_common_label(common)}) [%]"),
        both(lambda c: _f(c.report.get("area_error_pct_median_lidar")), "n/a (no LiDAR model)",
             "  LiDAR cross-sections [%]"),
    ]
    return rows


def counted_stations(report: Mapping[str, Any]) -> dict[float, float | None]:
    """The stations a reconstruction counted (measured by the inspection's coverage gate, in
    the flown stretch, framed whole by a camera: ``counted`` in ``report.json``), station [m]
    -> its area error against the true as-built section [%] (None: no truth). Empty when the
    report has no station list (an older report, or none)."""
    out: dict[float, float | None] = {}
    for s in report.get("stations") or []:
        st = _num(s.get("station_m"))
        if st is not None and s.get("counted"):
            out[round(st, 3)] = _num(s.get("area_error_pct"))
    return out


@dataclass(frozen=True)
class CommonArea:
    """The area error of both methods on the stations both counted, against the as-built
    truth: ``stations`` [m], ``paper_pct`` / ``adit_pct`` the median |error| there [%] (None
    where no station is common). ``counted``: how many stations each method counted."""

    stations: tuple[float, ...]
    paper_pct: float | None
    adit_pct: float | None
    counted: Mapping[str, int]


def common_area(paper: CompareRun, adit: CompareRun) -> CommonArea:
    """Median |area error| vs the as-built truth of each method over the stations both counted
    (the same sections of the same tunnel: a fair comparison where the two flights measured
    different stretches). Nothing is filled in: a station one method did not count is not in
    the set."""
    sp, sa = counted_stations(paper.report), counted_stations(adit.report)
    common = tuple(sorted(s for s in sp.keys() & sa.keys()
                          if sp[s] is not None and sa[s] is not None))

    def med(d: Mapping[float, float | None]) -> float | None:
        if not common:
            return None
        return float(np.median([abs(d[s]) for s in common]))  # type: ignore[arg-type]
    return CommonArea(common, med(sp), med(sa), {"paper": len(sp), "adit": len(sa)})


def _stations_cell(c: CompareRun) -> str:
    if not c.report:
        return "n/a"
    n = _num(c.report.get("stations_counted"))
    st = counted_stations(c.report)
    if n is None and not st:
        return "n/a"
    k = int(n if n is not None else len(st))
    where = f" ({', '.join(f'{s:g}' for s in st)} m)" if st else ""
    return f"{k}{where}" if k else "0: no station passed the coverage gate"


def _area_cell(c: CompareRun, v: Any) -> str:
    """An area figure, or why there is none: a run that counted no station measured none."""
    if _num(v) is None and c.report and _num(c.report.get("stations_counted")) == 0:
        return "not measured (no station counted)"
    return _f(v)


def _common_label(common: CommonArea) -> str:
    if not common.stations:
        return "none"
    return ", ".join(f"{s:g}" for s in common.stations) + " m"


def _common_cell(common: CommonArea, c: CompareRun) -> str:
    if c.report.get("stations") is None:
        return "n/a"
    v = common.paper_pct if c.method == "paper" else common.adit_pct
    if v is None:
        return "not measured (no station counted by both)"
    return f"{v:.2f}"


@dataclass(frozen=True)
class GoalCheck:
    """One of issue 16's goals on this comparison: ``met`` (None: not measurable, ``detail``
    says why)."""

    goal: str
    met: bool | None
    detail: str


def goal_checks(paper: CompareRun, adit: CompareRun) -> list[GoalCheck]:
    """The issue's goals, checked on the two runs."""
    out = []
    col = _num(paper.summary.get("collisions"))
    out.append(GoalCheck(
        "paper mode: no collision", None if col is None else col == 0,
        "no summary" if col is None else
        (f"{int(col)} collision(s), min clearance {_f(paper.summary.get('min_clearance_m'))} m"
         if col else f"none; min clearance {_f(paper.summary.get('min_clearance_m'))} m")))
    cp, ca = _num(_centring(paper.summary, "rms_m")), _num(_centring(adit.summary, "rms_m"))
    ratio = cp / ca if cp is not None and ca else None
    out.append(GoalCheck(
        "adit beats paper on centring RMS by >= 5x", None if ratio is None else ratio >= 5.0,
        "n/a" if ratio is None else f"{cp:.3f} / {ca:.3f} m = {ratio:.1f}x"))
    out.append(_area_goal(paper, adit))
    return out


def _area_goal(paper: CompareRun, adit: CompareRun) -> GoalCheck:
    """Area error against the as-built truth on the stations both methods counted
    (:func:`common_area`); not measured (``met`` None) where a method counted no station or
    none is common: the coverage gate is not loosened and nothing is filled in. Reports
    without a station list (older ones) compare their medians."""
    goal = "adit beats paper on area error"
    if paper.report.get("stations") is None and adit.report.get("stations") is None:
        # older reports: their medians (against the truth when the report has it, else the
        # error they called so, against the design)
        truth = "area_vs_design_pct_median" in paper.report and \
            "area_vs_design_pct_median" in adit.report
        ap, aa = (_num(paper.report.get("area_error_pct_median")),
                  _num(adit.report.get("area_error_pct_median")))
        what = "vs the as-built truth" if truth else "vs the design"
        if ap is None or aa is None:
            return GoalCheck(goal, None, "not measured: " + _why_none(paper, adit))
        return GoalCheck(goal, aa < ap, f"{what}: adit {aa:.2f} % vs paper {ap:.2f} %")
    c = common_area(paper, adit)
    if c.paper_pct is None or c.adit_pct is None:
        return GoalCheck(goal, None, "not measured: " + _why_none(paper, adit, c))
    return GoalCheck(
        goal, c.adit_pct < c.paper_pct,
        f"vs the as-built truth, median |error| on the {len(c.stations)} station(s) both "
        f"counted ({_common_label(c)}): adit {c.adit_pct:.2f} % vs paper {c.paper_pct:.2f} %")


def _why_none(paper: CompareRun, adit: CompareRun, c: CommonArea | None = None) -> str:
    parts = []
    for run in (paper, adit):
        if not run.report:
            parts.append(f"the {run.method} run has no reconstruction report")
        elif _num(run.report.get("stations_counted")) == 0 or (
                c is not None and c.counted.get(run.method) == 0):
            parts.append(f"the {run.method} run counted no station (none passed the coverage "
                         "gate: >= 95 % of the perimeter, no gap > 1 m, in the flown stretch)")
    if not parts and c is not None:
        parts.append("no station was counted by both runs with an as-built truth")
    return "; ".join(parts) or "no area error in the reports"


def _md_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    def cell(c: object) -> str:  # a '|' in a cell ("median |error|") would split the column
        return str(c).replace("|", "\\|")
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *("| " + " | ".join(cell(c) for c in r) + " |" for r in rows), ""]


def _html_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    h = ["<table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in head) + "</tr>"]
    h.extend("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>"
             for r in rows)
    return "\n".join([*h, "</table>"])


HEAD = ("measure", "paper method (ours)", "adit method", "the paper's published numbers")


def write_compare_report(out_dir: Path, paper: CompareRun, adit: CompareRun,
                         notes: Sequence[str] = (), timings_s: Mapping[str, float] | None = None
                         ) -> dict[str, str]:
    """``compare.md``, ``compare.html`` and ``compare.json`` under ``out_dir``; returns their
    paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = compare_rows(paper, adit)
    goals = goal_checks(paper, adit)
    verdict = {True: "met", False: "NOT met", None: "not measured"}
    goal_rows = [(g.goal, verdict[g.met], g.detail) for g in goals]
    links = [(c.method, c.report_html or "(no report: the reconstruction failed)", c.run_dir)
             for c in (paper, adit)]
    t = dict(timings_s or {})
    md = ["# adit demo --compare: the paper's method vs adit's, on the same flight", ""]
    md += [f"{n}\n" for n in notes]
    md += _md_table(HEAD, rows)
    md += ["## Goals (issue 16)", "", *_md_table(("goal", "result", "figures"), goal_rows)]
    md += ["## The runs", "", *_md_table(("method", "report", "run folder"), links)]
    if t:
        md += ["Wall time [s]: " + ", ".join(f"{k} {v:.0f}" for k, v in t.items()), ""]
    (out_dir / "compare.md").write_text("\n".join(md) + "\n")
    h = ["<!doctype html><html><head><meta charset='utf-8'><title>adit demo --compare</title>"
         "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
         "table{border-collapse:collapse}td,th{border:1px solid #aaa;padding:2px 6px}</style>"
         "</head><body><h1>The paper's method vs adit's, on the same flight</h1>"]
    h += [f"<p>{html.escape(n)}</p>" for n in notes]
    h.append(_html_table(HEAD, rows))
    h.append("<h2>Goals (issue 16)</h2>")
    h.append(_html_table(("goal", "result", "figures"), goal_rows))
    h.append("<h2>The runs</h2><ul>")
    for method, rel, run in links:
        link = (f"<a href='{html.escape(rel)}'>{html.escape(rel)}</a>" if rel.endswith(".html")
                else html.escape(rel))
        h.append(f"<li>{html.escape(method)}: {link} (run {html.escape(run)}); its report "
                 "holds the paper's figures and tables from that run</li>")
    h.append("</ul>")
    for c in (paper, adit):  # the paper's figures of each run (its report has their captions)
        figs = _paper_figures(out_dir, c)
        if figs:
            h.append(f"<h2>The paper's figures from the {html.escape(c.method)} run</h2>")
            h.extend(f"<figure><img src='{html.escape(rel)}' style='max-width:100%'>"
                     f"<figcaption>{html.escape(label)}</figcaption></figure>"
                     for label, rel in figs)
    if t:
        h.append("<p>Wall time [s]: " + html.escape(
            ", ".join(f"{k} {v:.0f}" for k, v in t.items())) + "</p>")
    h.append("</body></html>")
    (out_dir / "compare.html").write_text("\n".join(h) + "\n")
    data = {"rows": [dict(zip(HEAD, r, strict=True)) for r in rows],
            "goals": [{"goal": g.goal, "met": g.met, "detail": g.detail} for g in goals],
            "runs": {c.method: {"run_dir": c.run_dir, "report_html": c.report_html,
                                "summary": dict(c.summary)} for c in (paper, adit)},
            "notes": list(notes), "timings_s": t}
    (out_dir / "compare.json").write_text(json.dumps(data, indent=2, default=str) + "\n")
    return {k: str(out_dir / f"compare.{k}") for k in ("md", "html", "json")}


def _paper_figures(base: Path, c: CompareRun) -> list[tuple[str, str]]:
    """(label, path relative to ``base``) of the paper's figures a run's reconstruction drew
    (``figures/paper/figNN_*.png``, :mod:`services.inspection.paper_report`)."""
    if not c.run_dir:
        return []
    d = Path(c.run_dir) / "reconstruction" / "figures" / "paper"
    out = []
    for f in sorted(d.glob("fig*.png")):
        num = f.stem[3:5].lstrip("0")
        out.append((f"Fig. {num} ({c.method} method)", os.path.relpath(f, base)))
    return out


Runner = Callable[..., int]


def run_compare(out_dir: Path, length_m: float, timeout_s: float, adit: Runner) -> int:
    """Fly, reconstruct and compare (the module docstring); ``adit(*argv)`` runs one ``adit``
    command and returns its status. Returns 0 when both runs produced a summary and the
    report was written."""
    t0 = time.monotonic()
    timings: dict[str, float] = {}
    runs = {}
    for method in ("paper", "adit"):
        run_dir = out_dir / method
        print(f"adit demo --compare: flying {length_m:g} m of the highway, {method} method -> "
              f"{run_dir}", flush=True)
        t = time.monotonic()
        adit("mission", "--method", method, "--world", "highway", "--length", f"{length_m:g}",
             "--camera", "--run-dir", str(run_dir), "--no-status", "--timeout", str(timeout_s))
        timings[f"{method} flight"] = time.monotonic() - t
        if (run_dir / "summary.json").is_file():
            print(f"adit demo --compare: reconstructing the {method} run", flush=True)
            t = time.monotonic()
            adit("reconstruct", str(run_dir), "--out", str(run_dir / "reconstruction"))
            timings[f"{method} reconstruction"] = time.monotonic() - t
        runs[method] = load_compare_run(method, run_dir, out_dir)
    timings["total"] = time.monotonic() - t0
    notes = [
        f"Both methods flew the first {length_m:g} m of the simulated as-built highway tunnel "
        "(the paper's 70.72 m² section), lockstep, the same world and sensor seeds; sensor "
        "errors on. Paper method: deploy/paper.toml (Algorithm 1 as published, the paper's "
        "D435i at 1280 x 720, 10 fps, 87° FoV); adit method: deploy/mission.toml (polygon "
        "centroid, heading along the centre chain; its camera 1280 x 720 at 5 fps, 69° FoV, the "
        "D435i's RGB sensor).",
        f"The paper flew 200 m. {length_m:g} m is flown here so that both flights and both "
        "reconstructions aim at 20 minutes on 2 cores (about 12 min measured step by step on a "
        "lightly loaded 2-core VM; a whole run on the same VM at a load average of ~10 took "
        "29 min, and 11.8 min on the quiet VM after a faster image selection): the paper's "
        "camera renders about a frame a second on one core at 10 fps "
        "(twice adit's 5 fps); `adit demo --compare --length 200` flies the paper's length "
        "(over an hour here).",
        f"The paper's tie-point bins (50 / 100 / 200 m between a pair's cameras) need "
        f"baselines a {length_m:g} m flight cannot have: every pair falls in the first; Table "
        "2's classes are by GSD, and the simulated 1280 x 720 camera a few metres from the "
        "lining resolves ~1 cm, so nearly every point is 'blue' (the paper's GoPro model was "
        "mostly 'yellow', 4.5 cm).",
        "Centring against the simulator's true section centre (evaluation only). Area: "
        "against the 70.72 m² design (the paper's measure; the as-built lining deviates from "
        "it by a few cm, so this includes that real deviation) and, the accuracy, against the "
        "simulator's true as-built section at each station. A station counts only where the "
        "inspection measured it (>= 95 % of the perimeter covered, no gap > 1 m, in the "
        "flown stretch, framed whole by a camera; gaps are never filled with the design); the "
        "goal compares the two methods on the stations both counted, and says 'not measured' "
        "where a method counted none.",
    ]
    files = write_compare_report(out_dir, runs["paper"], runs["adit"], notes, timings)
    print()
    w = [max(len(r[i]) for r in [HEAD, *compare_rows(runs["paper"], runs["adit"])])
         for i in range(4)]
    for r in [HEAD, *compare_rows(runs["paper"], runs["adit"])]:
        print("| " + " | ".join(f"{c:<{w[i]}}" for i, c in enumerate(r)) + " |")
    print()
    for g in goal_checks(runs["paper"], runs["adit"]):
        print(f"goal: {g.goal}: {g.met} ({g.detail})")
    print(f"\nreport: {files['html']}  ({timings['total']:.0f} s)")
    ok = all(r.summary for r in runs.values())
    return 0 if ok else 1
