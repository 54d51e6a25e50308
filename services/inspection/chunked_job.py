"""``adit chunked``: a long run reconstructed in overlapping chunks on Dask, then analysed.

``chunked RUN [--chunk-length 100] [--overlap 15] [--workers 2] [--scheduler ADDRESS]
[--memory-limit 3GiB] [--threshold 0.7] [--envelope NAME|FILE|none] [--truth DIR] [--out DIR]``

The run's images are selected as ``adit reconstruct`` selects them (the same overlap
threshold), undistorted onto a pinhole camera, cut into chunks along the camera path and
reconstructed on a Dask cluster (:mod:`services.inspection.chunks`: each chunk its own SfM with
the pose priors and its own dense cloud; a ``LocalCluster`` of ``--workers`` processes with
``--memory-limit`` each, or the cluster at ``--scheduler``), merged, and the merged cloud is
analysed against the design (:mod:`services.inspection.analysis.injob`: deviation map,
anomalies, clearance, exports). Written under ``--out`` (default ``RUN/chunked``):
``dense.ply`` (merged), ``chunks.json`` (per chunk: images, registered, points, timings, peak
memory of its worker; per seam: shared images, their centres' disagreement, the scale step,
and on the dense surface the radius / area step), ``report.md`` / ``.html`` / ``.pdf`` and the
analysis files. The merged cloud is on the pose priors' scale (the LiDAR registration of
``adit reconstruct`` is not run per chunk) and the report says so.

Errors are one line on stderr, ``adit chunked: why``, exit status 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["add_args", "chunked"]


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run folder (*.mcap + config.json) or a .mcap recording")
    p.add_argument("--chunk-length", type=float, default=100.0, metavar="M",
                   help="camera path per chunk [m] (default 100)")
    p.add_argument("--overlap", type=float, default=15.0, metavar="M",
                   help="path two neighbouring chunks share [m] (default 15)")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="local Dask worker processes (default 2; ignored with --scheduler)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask cluster's scheduler (tcp://host:8786); its workers "
                        "must see the output folder")
    p.add_argument("--memory-limit", default="3GiB", metavar="BYTES",
                   help="memory limit per local worker (Dask notation, default 3GiB)")
    p.add_argument("--threshold", type=float, default=0.70,
                   help="minimum overlap between successive selected images (default 0.7)")
    p.add_argument("--envelope", default=None, metavar="NAME|FILE|none",
                   help="clearance envelope (default: the run's, else the world's default)")
    p.add_argument("--truth", default=None, metavar="DIR",
                   help="ground truth (evaluation only; default: the run's truth/ folder)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder")


def _fail(msg: str) -> int:
    print(f"adit chunked: {msg}", file=sys.stderr)
    return 1


def chunked(args: argparse.Namespace) -> int:
    from domain.camera import Distortion
    from domain.meshio import write_point_cloud_ply
    from services.inspection import report as report_mod
    from services.inspection.analysis.injob import analyse_run, report_items
    from services.inspection.analysis.pdf import write_pdf
    from services.inspection.chunks import ChunkOptions, reconstruct_chunked, seam_sections
    from services.inspection.pipeline import (
        PipelineOptions,
        RunError,
        _select,
        _undistorted_jpeg,
        load_run,
    )
    from services.inspection.reconstruct import FrameInput, ReconstructionError
    from services.inspection.truth import default_truth_dir
    from services.runtime.results import write_json

    if not args.chunk_length > args.overlap >= 0:
        return _fail("need --chunk-length > --overlap >= 0")
    if args.workers < 1:
        return _fail("--workers must be at least 1")
    t0 = time.perf_counter()
    try:
        run = load_run(args.run, progress=False)
    except RunError as exc:
        return _fail(f"load: {exc}")
    if run.intrinsics is None:
        return _fail(f"load: no camera calibration in {run.path}")
    frames = run.posed_frames
    if len(frames) < 3:
        return _fail(f"load: {len(frames)} frames have a pose; need at least 3")
    p = Path(args.run)
    out = Path(args.out) if args.out else (p / "chunked" if p.is_dir()
                                           else p.with_name(p.stem + "_chunked"))
    img_dir = out / "work" / "selected"
    img_dir.mkdir(parents=True, exist_ok=True)
    sel, _ = _select(run, frames, run.design, PipelineOptions(threshold=args.threshold,
                                                              progress=False))
    chosen = [frames[i] for i in sel.indices]
    k = run.intrinsics
    k_pin = k if k.distortion.is_zero else dataclasses.replace(k, distortion=Distortion())
    inputs = []
    try:
        for f in chosen:
            (img_dir / f.name).write_bytes(f.data if k is k_pin else _undistorted_jpeg(f.data, k))
            inputs.append(FrameInput(name=f.name, image=img_dir / f.name,
                                     position_w_m=f.position_w_m,
                                     position_cov_m2=np.eye(3) * 0.1 ** 2, quat_xyzw=f.q_w_opt,
                                     attitude_frame="optical", t_s=f.t_ns / 1e9))
        res = reconstruct_chunked(inputs, k_pin, out / "work",
                                  ChunkOptions(chunk_length_m=args.chunk_length,
                                               overlap_m=args.overlap, n_workers=args.workers,
                                               memory_limit=args.memory_limit,
                                               scheduler=args.scheduler))
    except (ReconstructionError, ValueError, OSError) as exc:
        return _fail(str(exc))
    if len(res.points) == 0:
        return _fail("no chunk gave a dense cloud: " + "; ".join(
            f"chunk {c.index}: {c.error}" for c in res.chunks if c.error))
    write_point_cloud_ply(out / "dense.ply", res.points, rgb=res.colors)
    summary = res.summary()
    design = run.design
    if design is not None:
        summary["seams_dense"] = seam_sections(res, design.profiles, design.centreline)
    truth_dir = Path(args.truth) if args.truth else default_truth_dir(args.run)
    job = analyse_run(run.world, run.config, design, res.points, out,
                      spacing_m=5.0, envelope=args.envelope, truth_dir=truth_dir)
    write_json(summary, out / "chunks.json")
    items = [("h1", "adit inspection report (chunked reconstruction)"),
             ("p", f"Run: `{run.path}`; {len(chosen)} of {len(frames)} images selected; "
                   f"{summary['n_chunks']} chunks of {args.chunk_length:g} m overlapping "
                   f"{args.overlap:g} m on {summary['n_workers']} Dask workers, "
                   f"{summary['wall_s']:.0f} s. The merged dense cloud is on the pose priors' "
                   "scale (no LiDAR registration per chunk)."),
             ("h2", "Chunks"),
             ("t", (["chunk", "images", "registered", "dense points", "SfM [s]", "dense [s]",
                     "peak memory [MiB]", "error"],
                    [[c["index"], f"{c['images'][0]}-{c['images'][1] - 1}", c["n_registered"],
                      c["n_points"], c["timings_s"].get("sfm", ""),
                      c["timings_s"].get("dense", ""), c["peak_rss_mib"], c["error"] or ""]
                     for c in summary["chunks"]])),
             ("h2", "Seams"),
             ("t", (["seam", "shared images", "centre RMS [m]", "scale step (cameras)",
                     "area step on the dense surface [%]"],
                    [[f"{s['chunks'][0]}|{s['chunks'][1]}", s["n_shared"],
                      s["seam_centre_rms_m"], s["seam_scale_step"],
                      (summary.get("seams_dense") or [{}] * len(summary["seams"]))[i].get(
                          "area_step_pct")]
                     for i, s in enumerate(summary["seams"])])),
             *report_items(job)]
    (out / "report.md").write_text(report_mod._markdown(items))
    (out / "report.html").write_text(report_mod._html(items))
    write_pdf(items, out, out / "report.pdf")
    print(f"{summary['n_chunks']} chunks on {summary['n_workers']} workers in "
          f"{summary['wall_s']:.0f} s, {len(res.points)} merged points; seams: "
          + (", ".join(f"scale step {s['seam_scale_step']}" for s in summary["seams"]) or
             "none"))
    if job.error:
        print(f"warning: {job.error}")
    print(f"report: {out / 'report.html'} ({time.perf_counter() - t0:.1f} s)")
    return 0
