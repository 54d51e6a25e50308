"""``adit images`` and ``adit reconstruct`` (pipeline: :mod:`services.inspection.pipeline`).

``images RUN [--export DIR] [--json]``
    Lists the run's camera frames: count, rate, path length, images per 100 m and where the
    poses come from; ``--export`` writes every frame as a file plus ``poses.csv`` and
    ``poses.json``.
``reconstruct RUN [--threshold 0.7] [--settings FILE] [--out DIR] [--max-images N]
[--truth DIR]``
    Selection -> SfM -> dense -> cross-sections -> evaluation -> report (``report.json``,
    ``report.md``, ``report.html``, figures, COLMAP model, PLY clouds) under ``--out`` (default
    ``RUN/reconstruction`` for a run folder, ``<file stem>_reconstruction`` beside an ``.mcap``).
    The ground truth for the evaluation (:mod:`services.inspection.truth`) is ``--truth DIR``
    (a world's export, ``adit world --out DIR``), else the run's own ``truth/`` folder (``adit
    mission`` writes it), else none: the report then has no ground-truth figures and says so.
    The cross-section settings (station spacing, slab width, the coverage gate, ...) are the
    documented defaults of :class:`services.inspection.sections.SectionSettings`; ``--settings
    FILE`` reads a TOML file's ``[sections]`` table instead (the report names the file). They
    are the measurement's, fixed before a flight, not tuned on it.

Errors are one line on stderr, ``adit <command>: <step>: why``, exit status 1; no traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from services.runtime.results import to_jsonable

__all__ = ["add_images_args", "add_reconstruct_args", "images", "reconstruct"]


def add_images_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run folder (*.mcap + config.json) or a .mcap recording")
    p.add_argument("--export", default=None, metavar="DIR",
                   help="write the frames as files plus poses.csv / poses.json into DIR")
    p.add_argument("--json", action="store_true", help="machine-readable summary")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def add_reconstruct_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run folder (*.mcap + config.json) or a .mcap recording")
    p.add_argument("--threshold", type=float, default=0.70,
                   help="minimum overlap between successive selected images (default 0.7)")
    p.add_argument("--settings", default=None, metavar="FILE",
                   help="cross-section settings: a TOML file's [sections] table (station "
                        "spacing, slab width, coverage gate, ...; default: the documented "
                        "defaults, services.inspection.sections.SectionSettings)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder")
    p.add_argument("--envelope", default=None, metavar="NAME|FILE|none",
                   help="clearance envelope: a built-in name, a JSON/CSV polygon file or none "
                        "(default: the run config's [inspection] envelope, else the world's "
                        "default; services/inspection/analysis/envelopes.py)")
    p.add_argument("--max-images", type=int, default=None, metavar="N",
                   help="use at most N selected images (the first N of the selected chain)")
    p.add_argument("--truth", default=None, metavar="DIR",
                   help="ground truth to evaluate against (a world's export: mesh + "
                        "centreline; default: the run's truth/ folder when it has one)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _fail(cmd: str, msg: str) -> int:
    print(f"adit {cmd}: {msg}", file=sys.stderr)
    return 1


def images(args: argparse.Namespace) -> int:
    from services.inspection.pipeline import RunError, export_images, load_run

    progress = not getattr(args, "no_progress", False)
    try:
        run = load_run(args.run, progress=progress)
    except RunError as exc:
        return _fail("images", str(exc))
    summary = run.summary()
    s = to_jsonable(summary)
    if args.export:
        try:
            paths = export_images(run, args.export, progress=progress)
        except OSError as exc:
            return _fail("images", f"export: {exc}")
        s["exported"] = {k: str(v) for k, v in paths.items()}
    if getattr(args, "json", False):
        print(json.dumps(s, indent=2))
        return 0
    src = s["pose_source"] + (" (simulator ground truth: evaluation only)"
                              if s["pose_source_is_ground_truth"] else "")
    print(f"{s['images_total']} images ({s['images_with_pose']} with a pose) over "
          f"{s['duration_s']:.1f} s" + (f" at {s['rate_hz']:.2f} Hz" if s["rate_hz"] else ""))
    if s["images_per_100m"]:
        print(f"path {s['path_length_m']:.1f} m, {s['images_per_100m']:.1f} images per 100 m")
    print(f"poses: {src}")
    k = s["intrinsics"]
    print("intrinsics: " + (f"{k['width']}x{k['height']} fx {k['fx']:.1f} fy {k['fy']:.1f} "
                            f"cx {k['cx']:.1f} cy {k['cy']:.1f}" if k else "none (no calibration)"))
    if s["world"]:
        w = s["world"]
        print(f"world: {w.get('kind', 'highway')}"
              + (f" {w['length_m']} m" if "length_m" in w else ""))
    print("design: " + (run.design.source if run.design is not None
                        else "none (no cross-sections against a design)"))
    if s["skipped"]:
        print(f"warning: {len(s['skipped'])} unreadable part(s) skipped: {s['skipped'][0]}")
    if args.export:
        print(f"exported {s['images_total']} images + poses.csv + poses.json to {args.export}")
    return 0


def reconstruct(args: argparse.Namespace) -> int:
    from services.inspection.pipeline import PipelineOptions, RunError, load_run, run_pipeline
    from services.inspection.reconstruct import ReconstructionError
    from services.inspection.truth import TruthError, default_truth_dir, load_truth

    if not 0.0 < args.threshold < 1.0:
        return _fail("reconstruct", f"--threshold must be in (0, 1), got {args.threshold}")
    from services.inspection.sections import SectionSettings, settings_from_file

    try:
        sections = (settings_from_file(args.settings) if args.settings
                    else SectionSettings())
    except ValueError as exc:
        return _fail("reconstruct", f"settings: {exc}")
    if args.max_images is not None and args.max_images < 2:
        return _fail("reconstruct", "--max-images must be at least 2")
    progress = not args.no_progress
    t0 = time.perf_counter()
    try:
        run = load_run(args.run, progress=progress)
    except RunError as exc:
        return _fail("reconstruct", f"load: {exc}")
    truth_dir = Path(args.truth) if args.truth else default_truth_dir(args.run)
    try:
        truth = load_truth(truth_dir) if truth_dir is not None else None
    except TruthError as exc:
        return _fail("reconstruct", f"truth: {exc}")
    p = Path(args.run)
    out = Path(args.out) if args.out else (
        p / "reconstruction" if p.is_dir() else p.with_name(p.stem + "_reconstruction"))
    opt = PipelineOptions(threshold=args.threshold, sections=sections,
                          settings_source=str(args.settings) if args.settings else "defaults",
                          max_images=args.max_images, progress=progress,
                          envelope=args.envelope)
    try:
        rep = run_pipeline(run, out, opt, truth)
    except ReconstructionError as exc:
        return _fail("reconstruct", str(exc))
    except RunError as exc:
        return _fail("reconstruct", f"load: {exc}")
    except OSError as exc:
        return _fail("reconstruct", f"output: {exc}")

    def f(v, spec=".3g"):
        return "n/a" if v is None or isinstance(v, str) else format(v, spec)

    print(f"selected {rep.images_selected}/{rep.images_total} images "
          f"(overlap min {f(rep.overlap_min)}, {f(rep.images_per_100m)} per 100 m), "
          f"registered {rep.registered_images}, {rep.points_sparse} sparse / "
          f"{rep.points_dense} dense points")
    gt = (f"c2m median {f(rep.c2m_median_m)} m, F@5cm {f(rep.fscore_5cm)}"
          if rep.groundtruth_source else "no ground truth")
    print(f"reprojection RMS median {f(rep.reproj_rms_px_median)} px; "
          f"{rep.stations_counted} station(s) measured ({rep.stations_not_measured} of the "
          f"flown stretch not), coverage min {f(rep.coverage_min)}; area vs design median "
          f"{f(rep.area_vs_design_pct_median)} %")
    print(f"area error vs the as-built truth: median {f(rep.area_error_pct_median)} %, p95 "
          f"{f(rep.area_error_pct_p95)} %, max {f(rep.area_error_pct_max)} % (dense), LiDAR "
          f"median {f(rep.area_error_pct_median_lidar)}; {gt}")
    for w in rep.warnings:
        print(f"warning: {w}")
    print(f"report: {out / 'report.html'} ({time.perf_counter() - t0:.1f} s)")
    return 0
