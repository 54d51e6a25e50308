"""``adit demo``: the main job on the embedded defaults (what ``make demo`` runs).

1. ``adit mission --world highway --length L --camera``: the whole process stack under the
   supervisor (simulator, EKF, MAVLink bridge, navigator, tracker, MPC, mission manager, camera
   recorder, recorder) takes off at the tunnel entrance, flies the section, lands;
2. ``adit reconstruct RUN``: image selection, SfM, dense surface, cross-sections, evaluation;
3. a table **paper vs adit** from the run's ``summary.json`` and ``report.json``.

The default section is short enough for about 15 minutes on 2 cores; ``--length 200`` flies the
paper-sized section. ``--diagnostics`` runs the old plumbing check instead (talker -> listener,
recorded) for machines where the simulator cannot run. ``--compare`` flies the paper's method and
adit's on the same world and seeds and writes one comparison report
(:mod:`services.tools.demo_compare`).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]  # services/tools/demo.py -> the repository
CHATTER = ROOT / "deploy" / "chatter.toml"
DEFAULT_LENGTH_M = 60.0

# The paper's figures (Sect. 3): the real highway-tunnel flight and its reconstruction.
PAPER = {
    "length_m": 200.0,
    "mean_speed_mps": 2.08,
    "images_selected": "122 (over ~250 m, simulated)",
    "area_m2": 70.57,
    "design_area_m2": 70.72,
    "area_error_pct": 0.21,
}


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--length", type=float, default=None, metavar="M",
                   help="highway section to fly [m] (default 60, 30 with --compare; the paper "
                        "flew 200)")
    p.add_argument("--run-dir", default=None, metavar="DIR")
    p.add_argument("--timeout", type=float, default=1500.0, metavar="S",
                   help="give up the flight after S seconds of wall time")
    p.add_argument("--compare", action="store_true",
                   help="fly the paper's method (deploy/paper.toml) and adit's on the same world "
                        "and seeds, reconstruct both, write one comparison report (issue 16; "
                        "--length defaults to 30 m then)")
    p.add_argument("--diagnostics", action="store_true",
                   help="only the plumbing check: talker -> listener under the supervisor")


def _adit(*args: str) -> int:
    return subprocess.call([sys.executable, "-m", "services.tools.cli", *args], cwd=ROOT)


def _fmt(v: Any, nd: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def _centring_rms(summary: dict[str, Any]) -> Any:
    # summary.json schema 1 writes centring_rms_m and its alias centering_rms_m; older files
    # have only the alias
    return summary.get("centring_rms_m", summary.get("centering_rms_m"))


def headline(summary: dict[str, Any], report: dict[str, Any]) -> list[tuple[str, str, str]]:
    """Rows (measure, paper, adit) of the headline table."""
    stations = [s for s in report.get("stations", []) if s.get("area_m2") is not None]
    areas = [s["area_m2"] for s in stations if s.get("counted", s.get("used_in_median", True))]
    area = sorted(areas)[len(areas) // 2] if areas else None
    scale = report.get("scale") or {}
    n_meas = report.get("stations_counted")
    n_not = report.get("stations_not_measured")
    return [
        ("length flown [m]", _fmt(PAPER["length_m"], 0), _fmt(summary.get("distance_m"), 1)),
        ("mean speed [m/s]", _fmt(PAPER["mean_speed_mps"]), _fmt(summary.get("mean_speed_mps"))),
        ("centring RMS [m]", "n/a", _fmt(_centring_rms(summary), 3)),
        ("collisions", "n/a", _fmt(summary.get("collisions"))),
        ("images kept", str(PAPER["images_selected"]),
         f"{_fmt(report.get('images_selected'))} of {_fmt(report.get('images_total'))}"),
        ("registered images", "n/a", _fmt(report.get("registered_images"))),
        ("reprojection RMS, median per image [px]", "n/a",
         _fmt(report.get("reproj_rms_px_median"))),
        ("cross-section area [m²] (median station)", _fmt(PAPER["area_m2"]), _fmt(area)),
        ("design area [m²]", _fmt(PAPER["design_area_m2"]), _fmt(report.get("design_area_m2"))),
        ("area error [%] vs the as-built truth, median / p95 / max",
         f"{_fmt(PAPER['area_error_pct'])} (median, vs design)",
         " / ".join(_fmt(report.get(f"area_error_pct_{k}")) for k in ("median", "p95", "max"))),
        ("  on the priors' scale, before the LiDAR fit, median [%]", "n/a",
         _fmt(report.get("area_error_pct_median_prior_scale"))),
        ("  LiDAR cross-sections, median [%]", "n/a",
         _fmt(report.get("area_error_pct_median_lidar"))),
        ("area vs design [%] (median |.|: the as-built's deviation)", "n/a",
         _fmt(report.get("area_vs_design_pct_median"))),
        ("stations measured / not measured (flown stretch)", "n/a",
         f"{_fmt(n_meas)} / {_fmt(n_not)}"),
        ("perimeter coverage, min over the flown stretch", "n/a",
         _fmt(report.get("coverage_min"))),
        ("metric scale (uncertainty [%])", "n/a",
         f"{scale.get('source', 'n/a')} ({_fmt(scale.get('sigma_pct'), 3)})"
         + ("" if scale.get("ok", True) else ", NOT TRUSTED: see the warnings")),
        ("cloud-to-mesh median [m]", "n/a", _fmt(report.get("c2m_median_m"), 3)),
        ("F-score at 5 cm", "n/a", _fmt(report.get("fscore_5cm"))),
    ]


def print_table(rows: list[tuple[str, str, str]]) -> None:
    w = [max(len(r[i]) for r in [("measure", "paper", "adit"), *rows]) for i in range(3)]
    line = f"+-{'-' * w[0]}-+-{'-' * w[1]}-+-{'-' * w[2]}-+"
    print(line)
    print(f"| {'measure':<{w[0]}} | {'paper':<{w[1]}} | {'adit':<{w[2]}} |")
    print(line)
    for a, b, c in rows:
        print(f"| {a:<{w[0]}} | {b:<{w[1]}} | {c:<{w[2]}} |")
    print(line)


def _diagnostics(run_dir: Path) -> int:
    rc = _adit("launch", str(CHATTER), "--duration", "10", "--run-dir", str(run_dir),
               "--no-status")
    if rc == 0:
        for rec in sorted(run_dir.glob("*.mcap")):
            rc = _adit("info", str(rec)) or rc
    return rc


def demo(args: argparse.Namespace) -> int:
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    run_dir = Path(args.run_dir or ROOT / "recordings" / f"demo-{stamp}").resolve()
    if args.diagnostics:
        return _diagnostics(run_dir)
    if getattr(args, "compare", False):
        from services.tools.demo_compare import COMPARE_LENGTH_M, run_compare

        if args.run_dir is None:
            run_dir = run_dir.with_name(f"compare-{stamp}")
        length = args.length if args.length is not None else COMPARE_LENGTH_M
        return run_compare(run_dir, length, args.timeout, _adit)
    if args.length is None:
        args.length = DEFAULT_LENGTH_M
    print(f"adit demo: 1/2 flying {args.length:g} m of the highway tunnel -> {run_dir}",
          flush=True)
    rc = _adit("mission", "--world", "highway", "--length", str(args.length), "--camera",
               "--run-dir", str(run_dir), "--no-status", "--timeout", str(args.timeout))
    summary_path = run_dir / "summary.json"
    if not summary_path.is_file():
        print(f"adit demo: the flight produced no summary (status {rc}); logs in "
              f"{run_dir}/logs", file=sys.stderr)
        return rc or 1
    summary = json.loads(summary_path.read_text())
    print("adit demo: 2/2 reconstructing from the recorded images", flush=True)
    out = run_dir / "reconstruction"
    rc = _adit("reconstruct", str(run_dir), "--out", str(out))
    report_path = out / "report.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else {}
    print()
    print_table(headline(summary, report))
    for w in report.get("warnings", []):
        print(f"warning: {w}")
    print(f"\nrun folder: {run_dir}\nreport:     {out / 'report.html'}")
    return rc
