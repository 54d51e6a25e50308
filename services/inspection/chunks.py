"""Long tunnels: SfM in overlapping chunks, in parallel on a Dask cluster, merged into one cloud.

One reconstruction does not scale to a 5 km line (thousands of images: the matching and the
bundle adjustment grow faster than linearly, and one process holds everything). Here the
flight's selected images are cut into **chunks** along the camera path (:func:`plan_chunks`:
``chunk_length_m`` of path each, neighbours sharing ``overlap_m`` of it, so the images of the
overlap are in both), and each chunk is a job of its own (:func:`run_chunk`): its own SfM with
the pose priors (:func:`services.inspection.reconstruct.reconstruct`: the priors in the bundle
adjustment make each chunk metric and in the world frame already) and its own dense cloud
(:mod:`services.inspection.dense`).

**Parallel** (:func:`reconstruct_chunked`): the chunks are mapped onto a Dask cluster, a
``LocalCluster`` of ``n_workers`` single-threaded worker processes by default, or an existing
cluster by its scheduler address (``scheduler="tcp://host:8786"``; its workers must see the
image folder, e.g. on a shared file system). **Memory per chunk is bounded** by the chunk's
size (its images: ``chunk_length_m`` over the image spacing) and by each worker's
``memory_limit`` (Dask pauses a worker at 80 % of it and restarts it beyond 95 %, so a chunk that
outgrows it fails alone instead of taking the machine); each worker runs one chunk at a time
(``threads_per_worker = 1``) and COLMAP in it uses ``colmap_threads`` threads.

**Merge** (:func:`merge_chunks`), on the shared priors and the overlaps:

1. every chunk gets the similarity (scale, rotation, shift; Umeyama least squares,
   :func:`similarity`: without a roll about a straight path, which the centres do not fix)
   taking its registered camera centres onto their pose priors, the images of the overlaps
   included: the priors are the same for both chunks of a seam, so both are pulled onto one
   frame;
2. each seam is then checked on the images the two chunks share: their centres in the two
   merged chunks (``seam_centre_rms_m``) and the similarity from one chunk's shared centres to
   the other's, whose scale is the **along-track scale step** at the seam
   (``seam_scale_step``, ``s - 1``; a cross-section's area scales with ``s^2``);
3. with a design (:func:`seam_sections`, evaluation of the seams on the *dense* surface): at
   stations every metre where both chunks' clouds reach, each chunk's own section (the robust
   lining of :mod:`services.inspection.analysis.stations`), and the median relative radius
   step between the two over the bins both measured: ``radius_step`` (a cross-section's area
   changes by about twice it);
4. the dense clouds are joined without doubling the overlaps: each chunk keeps the points whose
   nearest camera (of the whole flight, by prior) is one of its own *core* images: every image
   belongs to the core of exactly one chunk, the overlap cut at its middle.

A chunk that fails (too few images registered, no dense point) is reported with its reason; the
merge goes on with the others (its stretch is then a gap in the cloud, never filled).
"""

from __future__ import annotations

import os
import resource
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.inspection.dense import DenseOptions
from services.inspection.reconstruct import FrameInput, ReconstructOptions

__all__ = ["ChunkOptions", "ChunkResult", "ChunkTask", "ChunkedResult", "Seam", "merge_chunks",
           "plan_chunks", "reconstruct_chunked", "run_chunk", "seam_sections", "similarity"]


@dataclass(frozen=True)
class ChunkOptions:
    """See the module docstring. ``memory_limit``: per worker, Dask's notation (``"3GiB"``) or
    bytes; ``colmap_threads``: COLMAP's threads inside one chunk (``0``: the cores over the
    workers, at least 1)."""

    chunk_length_m: float = 100.0
    overlap_m: float = 15.0
    n_workers: int = 2
    memory_limit: str | int = "3GiB"
    scheduler: str | None = None
    colmap_threads: int = 0


def plan_chunks(centres_w_m: ArrayLike, chunk_length_m: float, overlap_m: float
                ) -> list[tuple[int, int]]:
    """Index ranges ``[start, end)`` of the chunks over images at ``centres (N, 3)`` [m] (in
    flight order): each about ``chunk_length_m`` of camera path, the next starting
    ``chunk_length_m - overlap_m`` after it, the last reaching the end (a short tail joins the
    last chunk). Every chunk has at least 3 images; neighbours share at least 2."""
    c = np.asarray(centres_w_m, dtype=np.float64).reshape(-1, 3)
    if not chunk_length_m > overlap_m >= 0:
        raise ValueError(f"need chunk_length_m > overlap_m >= 0, got {chunk_length_m}, "
                         f"{overlap_m}")
    n = len(c)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    total = float(arc[-1]) if n else 0.0
    if n < 3 or total <= chunk_length_m:
        return [(0, n)]
    step = chunk_length_m - overlap_m
    out: list[tuple[int, int]] = []
    a0 = 0.0
    while True:
        i0 = int(np.searchsorted(arc, a0 - 1e-9))
        last = a0 + chunk_length_m >= total - 0.5 * step
        i1 = n if last else int(np.searchsorted(arc, a0 + chunk_length_m, side="right"))
        i1 = max(i1, min(n, i0 + 3))
        if out:
            i0 = min(i0, out[-1][1] - 2)  # at least two shared images
        out.append((i0, i1))
        if i1 >= n:
            return out
        a0 += step


@dataclass(frozen=True)
class ChunkTask:
    """One chunk's job: its ``frames`` (FrameInput with image *paths*), the pinhole intrinsics,
    its work folder, the SfM and dense settings."""

    index: int
    frames: tuple[FrameInput, ...]
    intrinsics: object
    workdir: str
    reconstruct: ReconstructOptions
    dense: DenseOptions


@dataclass
class ChunkResult:
    """What a chunk gave: its registered image names, their SfM centres ``(R, 3)`` and priors
    ``(R, 3)`` [m, world], the dense ``points (M, 3)`` (float32) and ``colors``, timings [s],
    the worker process's peak resident memory [MiB] and pid, or ``error`` (why it failed)."""

    index: int
    names: list[str] = field(default_factory=list)
    centres_w_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    priors_w_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    points: NDArray[np.float32] = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    colors: NDArray[np.uint8] = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    n_images: int = 0
    timings_s: dict[str, float] = field(default_factory=dict)
    peak_rss_mib: float = 0.0
    pid: int = 0
    error: str | None = None


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def run_chunk(task: ChunkTask) -> ChunkResult:
    """SfM (with the pose priors) and the dense cloud of one chunk (runs in a Dask worker;
    module-level so that it pickles by reference). Failures come back as ``error``."""
    from services.inspection.dense import dense_cloud
    from services.inspection.reconstruct import ReconstructionError, reconstruct

    out = ChunkResult(task.index, n_images=len(task.frames), pid=os.getpid())
    t0 = time.perf_counter()
    try:
        res = reconstruct(list(task.frames), task.intrinsics, task.workdir, task.reconstruct)
        out.timings_s["sfm"] = round(time.perf_counter() - t0, 3)
        t1 = time.perf_counter()
        dense = dense_cloud(res.reconstruction, res.image_dir, image_order=res.registered,
                            options=task.dense)
        out.timings_s["dense"] = round(time.perf_counter() - t1, 3)
    except (ReconstructionError, ValueError) as exc:
        out.error = str(exc)
        out.peak_rss_mib = _peak_rss_mib()
        return out
    prior = {f.name: np.asarray(f.position_w_m, dtype=np.float64) for f in task.frames}
    out.names = list(res.registered)
    out.centres_w_m = np.array([res.per_image[n].centre_w_m for n in out.names])
    out.priors_w_m = np.array([prior[n] for n in out.names])
    out.points = dense.points.astype(np.float32)
    out.colors = dense.colors
    out.peak_rss_mib = _peak_rss_mib()
    return out


def similarity(src: NDArray[np.float64], dst: NDArray[np.float64]
               ) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Similarity ``dst ~ s R src + t`` (least squares, Umeyama) between camera centres. A
    (nearly) straight camera path does not fix the rotation about itself (Umeyama's SVD then
    turns the chunk about the path by an arbitrary angle): when the centres' second principal
    spread is under 5 % of the first, only the path direction is turned onto the other's (no
    roll: the chunk keeps the roll its SfM fixed against the attitude priors) and the scale is
    the ratio along it."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    _, sv, vt_s = np.linalg.svd(xs, full_matrices=False)
    if len(src) >= 3 and sv[1] > 0.05 * sv[0]:
        return _umeyama(src, dst)
    u_s = vt_s[0]
    u_d = np.linalg.svd(xd, full_matrices=False)[2][0]
    if (xs @ u_s) @ (xd @ u_d) < 0:
        u_d = -u_d
    axis = np.cross(u_s, u_d)
    sin, cos = float(np.linalg.norm(axis)), float(u_s @ u_d)
    rot = np.eye(3)
    if sin > 1e-12:
        k = axis / sin
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rot = np.eye(3) + sin * kx + (1 - cos) * kx @ kx
    a, b = xs @ u_s, xd @ u_d
    scale = float(a @ b / (a @ a)) if a @ a > 0 else 1.0
    return scale, rot, mu_d - scale * rot @ mu_s


def _umeyama(src: NDArray[np.float64], dst: NDArray[np.float64]
             ) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Similarity ``dst ~ s R src + t`` (least squares)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    u, sig, vt = np.linalg.svd(xd.T @ xs / len(src))
    sgn = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sgn[2, 2] = -1
    r = u @ sgn @ vt
    var = (xs ** 2).sum() / len(src)
    s = float(np.trace(np.diag(sig) @ sgn) / var) if var > 0 else 1.0
    return s, r, mu_d - s * r @ mu_s


@dataclass(frozen=True)
class Seam:
    """Chunks ``a`` and ``a + 1`` on the images they share (see the module docstring)."""

    a: int
    n_shared: int
    seam_centre_rms_m: float | None
    seam_scale_step: float | None

    def to_dict(self) -> dict:
        return {"chunks": [self.a, self.a + 1], "n_shared": self.n_shared,
                "seam_centre_rms_m": None if self.seam_centre_rms_m is None
                else round(self.seam_centre_rms_m, 5),
                "seam_scale_step": None if self.seam_scale_step is None
                else round(self.seam_scale_step, 7)}


@dataclass(frozen=True, eq=False)
class ChunkedResult:
    """The merged cloud ``points (N, 3)`` [m, world] and ``colors``, per chunk its result and
    the similarity applied (``transforms``: ``(s, R, t)``, ``None`` for a failed chunk), the
    seams, the wall time [s] and the workers used."""

    points: NDArray[np.float64]
    colors: NDArray[np.uint8]
    chunks: tuple[ChunkResult, ...]
    ranges: tuple[tuple[int, int], ...]
    transforms: tuple[tuple[float, NDArray[np.float64], NDArray[np.float64]] | None, ...]
    seams: tuple[Seam, ...]
    wall_s: float
    n_workers: int | None

    @property
    def scales(self) -> tuple[float | None, ...]:
        return tuple(None if t is None else t[0] for t in self.transforms)

    def merged_centres(self, k: int) -> NDArray[np.float64]:
        """Chunk ``k``'s registered camera centres after the merge ``(R, 3)`` [m, world]."""
        s, rot, t = self.transforms[k]
        return s * self.chunks[k].centres_w_m @ rot.T + t

    def summary(self) -> dict:
        steps = [abs(s.seam_scale_step) for s in self.seams if s.seam_scale_step is not None]
        return {
            "n_chunks": len(self.chunks), "n_workers": self.n_workers,
            "wall_s": round(self.wall_s, 2), "n_points": len(self.points),
            "chunks": [{"index": c.index, "images": list(self.ranges[c.index]),
                        "n_images": c.n_images, "n_registered": len(c.names),
                        "n_points": len(c.points), "timings_s": c.timings_s,
                        "peak_rss_mib": round(c.peak_rss_mib, 1), "pid": c.pid,
                        "scale_to_priors": None if self.scales[c.index] is None
                        else round(self.scales[c.index], 7), "error": c.error}
                       for c in self.chunks],
            "seams": [s.to_dict() for s in self.seams],
            "seam_scale_step_abs_max": round(max(steps), 7) if steps else None,
            "seam_area_error_pct_max": round(100 * ((1 + max(steps)) ** 2 - 1), 5)
            if steps else None,
        }


def merge_chunks(results: Sequence[ChunkResult], ranges: Sequence[tuple[int, int]],
                 prior_centres_w_m: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.uint8],
                                                        list, list[Seam]]:
    """Merge the chunks' clouds (see the module docstring). ``ranges``: each chunk's image
    range (:func:`plan_chunks`); ``prior_centres_w_m (N, 3)``: every image's prior centre in
    flight order. Returns the points, colours, each chunk's similarity ``(s, R, t)`` (``None``
    for a failed one) and the seams."""
    pri = np.asarray(prior_centres_w_m, dtype=np.float64).reshape(-1, 3)
    by_index = {r.index: r for r in results}
    transforms: dict[int, tuple[float, NDArray, NDArray]] = {}
    for r in results:
        if r.error is None and len(r.names) >= 3:
            transforms[r.index] = similarity(r.centres_w_m, r.priors_w_m)

    def moved(r: ChunkResult, x: NDArray) -> NDArray:
        s, rot, t = transforms[r.index]
        return s * np.asarray(x, dtype=np.float64) @ rot.T + t

    seams = []
    for a in range(len(ranges) - 1):
        ra, rb = by_index.get(a), by_index.get(a + 1)
        if ra is None or rb is None or a not in transforms or a + 1 not in transforms:
            seams.append(Seam(a, 0, None, None))
            continue
        shared = sorted(set(ra.names) & set(rb.names))
        if len(shared) < 2:
            seams.append(Seam(a, len(shared), None, None))
            continue
        ia = [ra.names.index(n) for n in shared]
        ib = [rb.names.index(n) for n in shared]
        ca, cb = moved(ra, ra.centres_w_m[ia]), moved(rb, rb.centres_w_m[ib])
        rms = float(np.sqrt(np.mean(np.sum((ca - cb) ** 2, axis=1))))
        step = similarity(cb, ca)[0] - 1.0 if len(shared) >= 3 else None
        seams.append(Seam(a, len(shared), rms, step))
    # the core of each chunk: the overlap with a neighbour cut at its middle
    cores = []
    for k, (i0, i1) in enumerate(ranges):
        lo = i0 if k == 0 else (i0 + ranges[k - 1][1]) // 2
        hi = i1 if k == len(ranges) - 1 else (ranges[k + 1][0] + i1) // 2
        cores.append((lo, hi))
    owner = np.empty(len(pri), dtype=np.int64)
    for k, (lo, hi) in enumerate(cores):
        owner[lo:hi] = k
    from scipy.spatial import cKDTree

    tree = cKDTree(pri)
    pts, cols = [], []
    for r in results:
        if r.index not in transforms or len(r.points) == 0:
            continue
        p = moved(r, r.points)
        _, nearest = tree.query(p)
        keep = owner[nearest] == r.index
        pts.append(p[keep])
        cols.append(r.colors[keep])
    tf = [transforms.get(k) for k in range(len(ranges))]
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8), tf, seams
    return np.vstack(pts), np.vstack(cols), tf, seams


def reconstruct_chunked(frames: Sequence[FrameInput], intrinsics: object, workdir: str | Path,
                        options: ChunkOptions | None = None, *,
                        reconstruct_options: ReconstructOptions | None = None,
                        dense_options: DenseOptions | None = None) -> ChunkedResult:
    """Plan, run on Dask and merge the chunks of ``frames`` (selected images in flight order,
    each with a prior position and an image path) seen by the pinhole camera ``intrinsics``
    (see the module docstring). Work folders ``workdir/chunk_NNN``."""
    import dataclasses

    from dask.distributed import Client, LocalCluster

    opt = options or ChunkOptions()
    if any(f.position_w_m is None for f in frames):
        raise ValueError("every frame of a chunked reconstruction needs a prior position")
    pri = np.array([f.position_w_m for f in frames], dtype=np.float64)
    ranges = plan_chunks(pri, opt.chunk_length_m, opt.overlap_m)
    threads = opt.colmap_threads or max(1, (os.cpu_count() or 1) // max(opt.n_workers, 1))
    ropt = dataclasses.replace(reconstruct_options or ReconstructOptions(), num_threads=threads,
                               progress=False)
    dopt = dataclasses.replace(dense_options or DenseOptions(), progress=False)
    work = Path(workdir)
    tasks = [ChunkTask(k, tuple(frames[i0:i1]), intrinsics, str(work / f"chunk_{k:03d}"), ropt,
                       dopt) for k, (i0, i1) in enumerate(ranges)]
    t0 = time.perf_counter()
    cluster = None
    if opt.scheduler:
        client = Client(opt.scheduler)
    else:
        cluster = LocalCluster(n_workers=opt.n_workers, threads_per_worker=1, processes=True,
                               memory_limit=opt.memory_limit, dashboard_address=None)
        client = Client(cluster)
    try:
        n_workers = len(client.scheduler_info().get("workers", {})) or None
        futures = client.map(run_chunk, tasks, pure=False)
        results = client.gather(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    pts, cols, tf, seams = merge_chunks(results, ranges, pri)
    return ChunkedResult(pts, cols, tuple(results), tuple(ranges), tuple(tf), tuple(seams),
                         time.perf_counter() - t0, n_workers)


def seam_sections(res: ChunkedResult, design: object, axis: object, *, spacing_m: float = 1.0,
                  min_bins: int = 30) -> list[dict]:
    """Per seam, the two chunks' dense surfaces compared at the same stations (see the module
    docstring): ``stations`` compared, ``radius_step_median`` (``(r_b - r_a) / r_a``, median
    over the stations' medians) and ``area_step_pct`` (about ``2 x`` it, in %). ``design``: the
    design profile(s) (what :func:`~services.inspection.analysis.analyse.analyse_cloud` takes);
    ``axis``: the section frame (the design centreline)."""
    from services.inspection.analysis.config import AnalysisConfig
    from services.inspection.analysis.geometry import DesignLookup
    from services.inspection.analysis.stations import fit_stations

    lookup = DesignLookup(design)
    cfg = AnalysisConfig()
    out = []
    for seam in res.seams:
        a, b = seam.a, seam.a + 1
        if res.transforms[a] is None or res.transforms[b] is None:
            out.append({"chunks": [a, b], "stations": 0, "radius_step_median": None,
                        "area_step_pct": None})
            continue
        sides = []
        for k in (a, b):
            sc, rot, t = res.transforms[k]
            p = sc * res.chunks[k].points.astype(np.float64) @ rot.T + t
            sides.append(axis.world_to_section(p))
        lo = max(float(np.percentile(x[0], 5)) for x in sides)
        hi = min(float(np.percentile(x[0], 95)) for x in sides)
        stations = np.arange(np.ceil(lo), np.floor(hi) + 1e-9, spacing_m)
        steps = []
        if len(stations):
            secs = [fit_stations(stations, s_, yz, lookup, cfg) for s_, yz in sides]
            for sa, sb in zip(*secs, strict=True):
                both = sa.measured & sb.measured
                if both.sum() < min_bins:
                    continue
                r = sa.design.radius(np.deg2rad(sa.angles_deg[both]))
                ra, rb = r + sa.radial_dev_m[both], r + sb.radial_dev_m[both]
                steps.append(float(np.median((rb - ra) / ra)))
        med = float(np.median(steps)) if steps else None
        out.append({"chunks": [a, b], "stations": len(steps),
                    "radius_step_median": None if med is None else round(med, 7),
                    "area_step_pct": None if med is None else round(100 * 2 * med, 5)})
    return out
