"""Image selection by geometric overlap: keep the fewest images with >= 70 % successive overlap.

The paper selects "as few images as possible that maintain at least 70 % overlap between two
successive images". What "overlap" means changes the answer by a factor of ~2 in a tunnel (field
notes), so this module fixes one definition and computes it from geometry (poses + intrinsics +
the tunnel surface), not from image content.

Overlap definition (pixel-weighted, directional, occlusion-aware)
-----------------------------------------------------------------
For image ``i`` (pose world <- optical, pinhole intrinsics, image size):

1. **Footprint** ``F_i``: cast one ray through each pixel of a regular grid (default 96 x 54
   cell centres over the full image; 32 x 18 quantises the overlap by up to ~0.03, 96 x 54 is
   within ~0.005 of a 512 x 288 reference) against the tunnel surface mesh; the hits (within
   ``max_range_m``) are the footprint samples. Each sample stands for an equal share of the image
   area, so the overlap is an *image-area* fraction (what matters for feature matching and
   photogrammetric tie points), not a surface-area one. Pixels whose ray leaves the tunnel (the
   vanishing point of a forward camera) or hits beyond ``max_range_m`` are not part of the
   footprint.
2. **Visible in j**: a footprint point ``P`` is visible in image ``j`` when it projects inside
   ``j``'s image (``-0.5 <= u <= W - 0.5``, same for ``v``), lies in front of it (``Z > 0``) and
   within ``max_range_m``, and is not occluded: its depth ``Z_j(P)`` is at most the depth of
   ``j``'s own surface at that pixel, ``Z_map * (1 + rel_tol) + abs_tol``. ``Z_map`` comes from a
   denser ray-cast depth map of ``j`` (default 128 x 72 rays) interpolated bilinearly in inverse
   depth, which is exact on planar patches (``1/Z`` is affine in the pixel coordinates of a
   plane).
3. ``overlap(i -> j) = |{P in F_i visible in j}| / |F_i|`` — the fraction of image ``i``'s
   content that image ``j`` also sees. It is asymmetric: a camera flying forward sees everything
   its predecessor sees *except* the near ring that has left the frame, so
   ``overlap(i -> i+1) < overlap(i+1 -> i) ~ 1``.
4. The **pair overlap** used for selection is the conservative symmetric
   ``min(overlap(i -> j), overlap(j -> i))`` (for a forward flight this is ``overlap(i -> j)``,
   i.e. "70 % of frame i is still visible in frame i+1"; it also holds for backward or mixed
   flights). The surface-sample IoU estimate ``1 / (1/a + 1/b - 1)`` (``a``, ``b`` the two
   directional overlaps) is reported alongside for comparison with looser definitions.

With a forward-looking D435i-like camera (69 x 42 deg) at 3.5 m in the 12 x 7 m highway tunnel the
nearest ~8.7 m of tunnel is never in view and the frame border sees the surface 9-12 m ahead, so
this definition is strict: 70 % needs roughly 1.5 m spacing (see the inspection report numbers).

Selection
---------
Among the candidate images (in acquisition order ``0 .. n-1``) choose the fewest, always keeping
the first and the last, such that every pair of *successive* selected images has pair overlap
``>= threshold``. This is a shortest path in the DAG whose edges are ``i -> j`` (``i < j``) with
``overlap(i, j) >= threshold``; it is solved exactly by dynamic programming in index order
(:func:`select_images`), ties broken by the largest minimum overlap along the chain.

Why not just greedy? Greedy "from the current image jump to the farthest image still
``>= threshold``" is optimal when reachability is *nested*: with ``reach(i)`` the farthest ``j``
reachable from ``i``, (a) every ``j`` in ``(i, reach(i)]`` is reachable from ``i`` and (b)
``reach`` is non-decreasing in ``i``. Both hold when overlap decreases monotonically with
separation. Proof (greedy stays ahead): let ``g_k`` be greedy's ``k``-th image and ``o_k`` any
feasible chain's. ``g_0 = o_0 = 0``; if ``g_k >= o_k`` then ``o_{k+1} <= reach(o_k) <=
reach(g_k) = g_{k+1}`` by (b); so greedy reaches ``n-1`` no later than any chain, and by (a) it
can stop exactly at ``n-1``. Real overlaps are not monotone (occluders, pose jitter, turns,
image blur), so (a)/(b) can fail and greedy may overshoot or get stuck; the DP is exact in all
cases and costs the same pair overlaps. :func:`select_greedy` is kept for comparison.

If the overlap graph is disconnected (a gap where no pair reaches the threshold), the chain is
bridged with consecutive-image edges that violate the threshold; the DP first minimises the
number of such violations, then the image count, and the violating pairs are reported.

Image-based fallback
--------------------
Without poses, :func:`image_overlap` estimates overlap from image content: ORB (or SIFT)
features, ratio-test matches and a RANSAC homography or fundamental matrix; the inlier ratio
(inliers / keypoints of image ``a``) is the overlap proxy, and the fraction of ``a``'s image area
covered by the convex hull of the inliers is reported too. It is a proxy only (weak texture,
repetitive lining and LED fall-off all bias it); prefer the geometric definition.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import pybullet as p
from numpy.typing import ArrayLike, NDArray

from domain.camera import CameraModel, Intrinsics, unproject
from domain.camera import project as project_optical
from domain.meshio import TriangleMesh

__all__ = [
    "CameraView",
    "Footprint",
    "ImageOverlap",
    "MeshRayCaster",
    "NumpyRayCaster",
    "SelectionResult",
    "compute_footprints",
    "forward_views",
    "image_overlap",
    "iou_from_directional",
    "overlap",
    "overlap_matrix",
    "pair_overlap_matrix",
    "pair_overlaps",
    "select_greedy",
    "select_images",
    "select_images_from_views",
]

_BATCH = 8192  # below pybullet's MAX_RAY_INTERSECTION_BATCH_SIZE (16384, which drops one ray)


# ------------------------------------------------------------------------------ ray casting


class MeshRayCaster:
    """Ray caster against a triangle mesh: a static concave trimesh in a private PyBullet
    ``DIRECT`` client, queried with ``rayTestBatch`` (BVH, ~0.4 M rays/s on one core).

    Both sides of every triangle are hit. Call :meth:`close` (or use as a context manager) to
    free the client.
    """

    def __init__(self, mesh: TriangleMesh) -> None:
        self._client = p.connect(p.DIRECT)
        shape = p.createCollisionShape(
            p.GEOM_MESH,
            vertices=mesh.vertices.tolist(),
            indices=mesh.faces.ravel().astype(int).tolist(),
            flags=p.GEOM_FORCE_CONCAVE_TRIMESH,
            physicsClientId=self._client,
        )
        p.createMultiBody(0, shape, physicsClientId=self._client)

    def cast(
        self, origins: ArrayLike, directions: ArrayLike, max_range: float
    ) -> NDArray[np.float64]:
        """Distance [m] along each unit ``direction (N, 3)`` from ``origins (N, 3)`` (or one
        ``(3,)`` origin) to the first hit; ``inf`` where nothing is hit within ``max_range``."""
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        o = np.broadcast_to(np.asarray(origins, dtype=np.float64), d.shape)
        to = o + max_range * d
        out = np.full(len(d), np.inf)
        for k in range(0, len(d), _BATCH):
            res = p.rayTestBatch(
                o[k : k + _BATCH].tolist(),
                to[k : k + _BATCH].tolist(),
                numThreads=0,
                physicsClientId=self._client,
            )
            ids = np.fromiter((r[0] for r in res), dtype=np.int64, count=len(res))
            fr = np.fromiter((r[2] for r in res), dtype=np.float64, count=len(res))
            out[k : k + _BATCH] = np.where(ids >= 0, fr * max_range, np.inf)
        return out

    def close(self) -> None:
        if self._client is not None and p.isConnected(self._client):
            p.disconnect(self._client)
        self._client = None

    def __enter__(self) -> MeshRayCaster:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class NumpyRayCaster:
    """Brute-force Möller–Trumbore ray caster in numpy (reference / no-PyBullet fallback).

    Cost ``O(rays x faces)``: fine for small meshes and tests, use :class:`MeshRayCaster` for
    whole tunnels.
    """

    def __init__(self, mesh: TriangleMesh, chunk: int = 2_000_000) -> None:
        v = mesh.vertices[mesh.faces]
        self._v0 = v[:, 0]
        self._e1 = v[:, 1] - v[:, 0]
        self._e2 = v[:, 2] - v[:, 0]
        self._chunk = chunk

    def cast(
        self, origins: ArrayLike, directions: ArrayLike, max_range: float
    ) -> NDArray[np.float64]:
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        o = np.broadcast_to(np.asarray(origins, dtype=np.float64), d.shape)
        out = np.full(len(d), np.inf)
        step = max(1, self._chunk // max(1, len(self._v0)))
        for k in range(0, len(d), step):
            dd = d[k : k + step, None, :]
            oo = o[k : k + step, None, :]
            pv = np.cross(dd, self._e2)
            det = np.einsum("rfk,fk->rf", pv, self._e1)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                tv = oo - self._v0
                u = np.einsum("rfk,rfk->rf", tv, pv) * inv
                qv = np.cross(tv, self._e1)
                w = np.einsum("rfk,rfk->rf", dd, qv) * inv
                t = np.einsum("rfk,fk->rf", qv, self._e2) * inv
                ok = (np.abs(det) > 1e-12) & (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 1e-9)
                ok &= t <= max_range
            t = np.where(ok, t, np.inf)
            out[k : k + step] = t.min(axis=1)
        return out

    def close(self) -> None:
        pass


RayCaster = MeshRayCaster | NumpyRayCaster


# ------------------------------------------------------------------------------ views


@dataclass(frozen=True)
class CameraView:
    """One image's geometry: optical-frame position ``t_w_opt (3,)`` [m, world], rotation
    optical -> world ``r_w_opt (3, 3)`` (optical: x right, y down, z forward) and the pinhole
    :class:`~domain.camera.Intrinsics` (which carry the image size and the distortion)."""

    t_w_opt: NDArray[np.float64]
    r_w_opt: NDArray[np.float64]
    intrinsics: Intrinsics

    @classmethod
    def from_body_pose(
        cls, config: CameraModel, position_w_m: ArrayLike, quat_wb_xyzw: ArrayLike
    ) -> CameraView:
        """The view of a camera (:class:`~domain.camera.CameraModel`, or anything with its
        ``intrinsics`` and ``mount``, e.g. the simulator's camera config) mounted on a body at a
        pose (:func:`domain.camera.optical_pose`)."""
        t, r = CameraModel(config.intrinsics, config.mount).optical_pose(position_w_m,
                                                                          quat_wb_xyzw)
        return cls(t, r, config.intrinsics)

    def pixel_rays(self, u: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
        """Unit world directions ``(N, 3)`` through pixels ``(u, v)``."""
        u = np.asarray(u, dtype=np.float64).ravel()
        v = np.asarray(v, dtype=np.float64).ravel()
        d = unproject(self.intrinsics, np.column_stack([u, v]))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d @ self.r_w_opt.T

    def project(
        self, points_w: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Pixels ``(N, 2)``, optical depth ``Z (N,)`` and range ``(N,)`` [m] of world points."""
        pc = (np.asarray(points_w, dtype=np.float64).reshape(-1, 3) - self.t_w_opt) @ self.r_w_opt
        uv, z = project_optical(self.intrinsics, pc)
        return uv, z, np.linalg.norm(pc, axis=1)


def forward_views(
    centreline,
    stations: ArrayLike,
    config: CameraModel | None = None,
    *,
    height_m: float = 3.5,
    lateral_m: float = 0.0,
) -> list[CameraView]:
    """Views of a camera flying the centreline at ``height_m`` above the road (and
    ``lateral_m`` left of its centre), looking along the local tangent — the canonical
    inspection flight. ``centreline`` is a :class:`domain.design.Centreline`."""
    cfg = config if config is not None else CameraModel.realsense_d435i()
    s = np.asarray(stations, dtype=np.float64).ravel()
    o, r = centreline.frame(s)
    out = []
    for k in range(len(s)):
        t, left, up = r[k, :, 0], r[k, :, 1], r[k, :, 2]
        r_w_opt = np.column_stack([-left, -up, t])  # optical x right, y down, z forward
        out.append(CameraView(o[k] + lateral_m * left + height_m * up, r_w_opt, cfg.intrinsics))
    return out


# ------------------------------------------------------------------------------ footprints


def _grid(n: int, size: int) -> NDArray[np.float64]:
    """``n`` cell-centre pixel coordinates spanning ``size`` pixels (pixel centres at 0..size-1)."""
    return (np.arange(n) + 0.5) * size / n - 0.5


@dataclass(eq=False)
class Footprint:
    """Ray-cast geometry of one view: footprint ``points (N, 3)`` [m, world] (hits of the
    footprint grid), ``n_rays`` (grid size, hits or not) and the inverse-depth map
    ``inv_depth (gh, gw)`` [1/m] sampled at pixel coordinates ``grid_u (gw,)``, ``grid_v (gh,)``
    (0 where nothing is hit); ``cells (N, 2)`` the footprint grid's (column, row) of each
    point (``None`` if unknown)."""

    view: CameraView
    points: NDArray[np.float64]
    n_rays: int
    grid_u: NDArray[np.float64]
    grid_v: NDArray[np.float64]
    inv_depth: NDArray[np.float64]
    max_range_m: float = field(default=150.0)
    cells: NDArray[np.int64] | None = None

    def depth_at(self, uv: NDArray[np.float64]) -> NDArray[np.float64]:
        """Surface depth ``Z`` [m] at pixels ``uv (N, 2)`` (bilinear in inverse depth; ``inf``
        where no surface)."""
        gu, gv = self.grid_u, self.grid_v
        fu = np.clip(np.interp(uv[:, 0], gu, np.arange(len(gu))), 0, len(gu) - 1)
        fv = np.clip(np.interp(uv[:, 1], gv, np.arange(len(gv))), 0, len(gv) - 1)
        i0 = np.minimum(fu.astype(np.int64), len(gu) - 2)
        j0 = np.minimum(fv.astype(np.int64), len(gv) - 2)
        a, b = fu - i0, fv - j0
        m = self.inv_depth
        inv = (
            (1 - a) * (1 - b) * m[j0, i0]
            + a * (1 - b) * m[j0, i0 + 1]
            + (1 - a) * b * m[j0 + 1, i0]
            + a * b * m[j0 + 1, i0 + 1]
        )
        with np.errstate(divide="ignore"):
            return np.where(inv > 0, 1.0 / inv, np.inf)


def compute_footprints(
    views: Sequence[CameraView],
    caster: RayCaster,
    *,
    grid: tuple[int, int] = (96, 54),
    depth_grid: tuple[int, int] = (128, 72),
    max_range_m: float = 150.0,
) -> list[Footprint]:
    """Ray-cast the footprint (``grid`` = columns x rows) and depth map (``depth_grid``) of
    every view (see the module docstring)."""
    out = []
    # the optical-frame rays of both grids, once per camera (undistorting them is a 20-step
    # iteration); world rays are these rotated, as CameraView.pixel_rays does
    rays: dict[Intrinsics, tuple[NDArray[np.float64], ...]] = {}
    for view in views:
        k = view.intrinsics
        if k not in rays:
            uu, vv = np.meshgrid(_grid(grid[0], k.width), _grid(grid[1], k.height))
            du = np.linspace(-0.5, k.width - 0.5, depth_grid[0])
            dv = np.linspace(-0.5, k.height - 0.5, depth_grid[1])
            uu_d, vv_d = np.meshgrid(du, dv)
            unit = CameraView(np.zeros(3), np.eye(3), k).pixel_rays
            rays[k] = (unit(uu, vv), unit(uu_d, vv_d), du, dv)
        ray_opt, ray_opt_d, du, dv = rays[k]
        d = ray_opt @ view.r_w_opt.T
        t = caster.cast(view.t_w_opt, d, max_range_m)
        hit = np.isfinite(t)
        pts = view.t_w_opt + t[hit, None] * d[hit]
        dd = ray_opt_d @ view.r_w_opt.T
        td = caster.cast(view.t_w_opt, dd, max_range_m)
        z = td * (dd @ view.r_w_opt[:, 2])  # optical depth Z = range * cos(off-axis)
        inv = np.where(np.isfinite(z), 1.0 / np.where(np.isfinite(z), z, 1.0), 0.0)
        cell = np.flatnonzero(hit)
        out.append(
            Footprint(
                view, pts, grid[0] * grid[1], du, dv, inv.reshape(dv.size, du.size), max_range_m,
                cells=np.column_stack([cell % grid[0], cell // grid[0]]),
            )
        )
    return out


def overlap(fa: Footprint, fb: Footprint, *, rel_tol: float = 0.02, abs_tol: float = 0.05) -> float:
    """Directional overlap ``overlap(a -> b)``: fraction of ``a``'s footprint samples visible in
    ``b`` (in ``b``'s image, in front, within range, not occluded). 0 for an empty footprint."""
    if len(fa.points) == 0:
        return 0.0
    ok = _visible(fa.points, fb, rel_tol, abs_tol)
    return float(ok.sum() / len(fa.points))


def _visible(
    points_w: NDArray[np.float64], fb: Footprint, rel_tol: float, abs_tol: float
) -> NDArray[np.bool_]:
    """Which world points ``(N, 3)`` are visible in ``fb`` (the test of :func:`overlap`, point
    by point: the mask of a subset is the subset of the mask)."""
    k = fb.view.intrinsics
    uv, z, rng = fb.view.project(points_w)
    ok = (z > 1e-6) & (rng <= fb.max_range_m)
    ok &= (uv[:, 0] >= -0.5) & (uv[:, 0] <= k.width - 0.5)
    ok &= (uv[:, 1] >= -0.5) & (uv[:, 1] <= k.height - 0.5)
    if np.any(ok):
        zmap = fb.depth_at(uv[ok])
        vis = z[ok] <= zmap * (1.0 + rel_tol) + abs_tol
        ok[np.flatnonzero(ok)[~vis]] = False
    return ok


def overlap_matrix(
    footprints: Sequence[Footprint],
    *,
    max_pair_distance_m: float = 30.0,
    rel_tol: float = 0.02,
    abs_tol: float = 0.05,
) -> NDArray[np.float64]:
    """Directional overlaps ``M[i, j] = overlap(i -> j)`` ``(n, n)`` for camera centres at most
    ``max_pair_distance_m`` apart (0 beyond; 1 on the diagonal)."""
    n = len(footprints)
    m = np.zeros((n, n))
    centres = np.array([f.view.t_w_opt for f in footprints]).reshape(n, 3)
    for i in range(n):
        m[i, i] = 1.0
        near = np.flatnonzero(np.linalg.norm(centres - centres[i], axis=1) <= max_pair_distance_m)
        for j in near:
            if j != i:
                m[i, j] = overlap(footprints[i], footprints[j], rel_tol=rel_tol, abs_tol=abs_tol)
    return m


def pair_overlap_matrix(directional: ArrayLike) -> NDArray[np.float64]:
    """Symmetric pair overlap ``min(M[i, j], M[j, i])`` (the selection criterion)."""
    m = np.asarray(directional, dtype=np.float64)
    return np.minimum(m, m.T)


def pair_overlaps(
    footprints: Sequence[Footprint],
    threshold: float = 0.70,
    *,
    max_pair_distance_m: float = 30.0,
    rel_tol: float = 0.02,
    abs_tol: float = 0.05,
    chunks: Sequence[float] = (0.5,),
) -> NDArray[np.float64]:
    """The pair overlaps the selection reads, without computing what it does not read.

    Returns a symmetric ``(n, n)`` matrix ``P`` (1 on the diagonal, 0 for camera centres more
    than ``max_pair_distance_m`` apart) where ``P[i, j]`` is exactly
    ``pair_overlap_matrix(overlap_matrix(...))[i, j]`` wherever that is ``>= threshold`` and
    for every successive pair ``j = i + 1``; elsewhere it is an upper bound of it that is
    ``< threshold``. :func:`select_images` only reads whether a non-successive pair reaches
    the threshold and, where it does or the pair is successive, its value, so its result on
    ``P`` is the same as on the full matrix.

    Why: the full directional matrix costs two footprint projections (~5000 samples each) per
    pair, ``O(n^2)``: a 30 m flight at 10 frames/s has every pair within 30 m, and nearly all
    pairs are far below the threshold. Here:

    1. :func:`_block_bounds` bounds every ``overlap(i -> j)`` from blocks of 8 x 6 footprint
       cells, each in a sphere: a block wholly behind ``j``, beyond its range or outside every
       direction ``j``'s lens can image is culled (none of its samples is visible). A pair
       whose bound is below the threshold is done (~70 % of the pairs of a recorded flight).
    2. Otherwise the direction with the lower bound is counted first, over the samples of the
       blocks not culled, nearest to its camera first (the near ring is what leaves the view
       of a camera moving on), in prefixes of ``chunks`` (fractions); as soon as the samples
       found not visible make ``>= threshold`` impossible, the bound is stored. The culled
       samples are counted too once the pair may reach the threshold, so every value stored
       at or above the threshold is counted over all samples; the other direction is counted
       only when the first reaches the threshold.

    Every sample's visibility is :func:`overlap`'s test, so the counts, and the overlaps, are
    the same (tests/services/inspection/test_selection.py checks it against the full matrix).
    """
    n = len(footprints)
    m = np.eye(n)
    if n == 0:
        return m
    centres = np.array([f.view.t_w_opt for f in footprints]).reshape(n, 3)
    ub, culled, block_of = _block_bounds(footprints)
    order = [
        np.argsort(np.linalg.norm(f.points - f.view.t_w_opt, axis=1), kind="stable")
        for f in footprints
    ]
    nearest_first = [f.points[o] for f, o in zip(footprints, order, strict=True)]
    block_nf = [None if b is None else b[o] for b, o in zip(block_of, order, strict=True)]

    def directional(a: int, b: int, exact: bool) -> float:
        pts = nearest_first[a]
        n_pts = len(pts)
        if n_pts == 0:
            return 0.0
        if exact:
            return float(_visible(pts, footprints[b], rel_tol, abs_tol).sum() / n_pts)
        # the samples of blocks culled for b are not visible in b (_block_bounds): count the
        # others first, and the culled ones only when the pair may reach the threshold, so the
        # value returned is counted over every sample
        blk = block_nf[a]
        off = None if blk is None or not culled[a][b].any() else culled[a][b][blk]
        rest, later = (pts, pts[:0]) if off is None else (pts[~off], pts[off])
        n_rest, seen, visible = len(rest), 0, 0
        for frac in (*chunks, 1.0):
            end = max(seen, min(n_rest, int(np.ceil(frac * n_rest))))
            if end == seen:
                continue
            visible += int(_visible(rest[seen:end], footprints[b], rel_tol, abs_tol).sum())
            # all not yet counted assumed visible, the culled samples not
            bound = (n_rest - (end - visible)) / n_pts
            seen = end
            if seen < n_rest and bound < threshold:
                return bound
        if len(later) and visible / n_pts >= threshold:
            visible += int(_visible(later, footprints[b], rel_tol, abs_tol).sum())
        return visible / n_pts

    for i in range(n - 1):
        dist = np.linalg.norm(centres[i + 1 :] - centres[i], axis=1)
        for j in (i + 1 + np.flatnonzero(dist <= max_pair_distance_m)).tolist():
            successive = j == i + 1
            if not successive and min(ub[i, j], ub[j, i]) < threshold:
                m[i, j] = m[j, i] = min(ub[i, j], ub[j, i])
                continue
            first, second = (i, j) if ub[i, j] <= ub[j, i] else (j, i)
            a = directional(first, second, successive)
            if a >= threshold or successive:
                a = min(a, directional(second, first, successive))
            m[i, j] = m[j, i] = a
    return m


@dataclass(frozen=True)
class _ImageRegion:
    """Where in a view a world point can be in the image, as cones and planes of its optical
    frame (conservative: every direction that :func:`overlap`'s test can count is inside).
    Directions with off-axis angle ``theta`` in ``intervals`` (radians, ``(k, 2)``) only;
    within the first interval also ``x_lo <= X/Z <= x_hi`` and ``y_lo <= Y/Z <= y_hi``."""

    intervals: NDArray[np.float64]
    box: tuple[float, float, float, float]


_REGIONS: dict[Intrinsics, _ImageRegion] = {}


def _image_region(k: Intrinsics) -> _ImageRegion:
    """The :class:`_ImageRegion` of a camera, from its distortion by dense sampling.

    A polynomial lens is not monotone far off axis (``k3 < 0`` folds rays ~65 deg off axis
    back into the image), so the region is found, not assumed: the distorted radius is at least
    ``g(r) = |r (1 + k1 r^2 + k2 r^4 + k3 r^6)| - 4 (|p1| + |p2|) r^2`` (``r = tan theta``), so
    ``theta`` can be in the image only where ``g(r)`` is at most the image corners' normalised
    radius; this is sampled every ~1e-5 rad and each admissible run widened by 3 samples. The box
    is the extent of the in-image samples of a 1201 x 1201 grid of the first interval's
    directions, widened by 3 grid steps and 1 %."""
    if k in _REGIONS:
        return _REGIONS[k]
    d = k.distortion
    cu = np.array([-0.5 - k.cx, k.width - 0.5 - k.cx]) / k.fx
    cv = np.array([-0.5 - k.cy, k.height - 0.5 - k.cy]) / k.fy
    rho_img = float(np.sqrt(np.max(cu**2) + np.max(cv**2)))
    theta = np.linspace(0.0, np.pi / 2, 160_001)[:-1]
    r = np.tan(theta)
    r2 = r * r
    g = np.abs(r * (1.0 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3)))) - 4 * (abs(d.p1) + abs(d.p2)) * r2
    ok = g <= rho_img * (1 + 1e-6) + 1e-9
    ok = np.convolve(ok.astype(np.int64), np.ones(7, dtype=np.int64), mode="same") > 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int64), [0]])))
    step = theta[1]
    intervals = []
    for a, b in edges.reshape(-1, 2):
        hi = np.pi if b >= len(theta) else theta[b - 1] + step  # open to the end: no bound
        intervals.append((theta[a] if a > 0 else 0.0, hi))
    iv = np.array(intervals, dtype=np.float64).reshape(-1, 2)
    rmax = np.tan(min(iv[0, 1], np.pi / 2 - 1e-3)) if len(iv) else 0.0
    g1 = np.linspace(-rmax, rmax, 1201)
    gx, gy = np.meshgrid(g1, g1)
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    xy = xy[np.hypot(xy[:, 0], xy[:, 1]) <= rmax]
    uv, _ = project_optical(k, np.column_stack([xy, np.ones(len(xy))]))
    inside = ((uv[:, 0] >= -0.5) & (uv[:, 0] <= k.width - 0.5)
              & (uv[:, 1] >= -0.5) & (uv[:, 1] <= k.height - 0.5))
    pad = 3 * (g1[1] - g1[0]) if len(g1) > 1 else 0.0
    if np.any(inside):
        lo, hi = xy[inside].min(axis=0), xy[inside].max(axis=0)
        box = (lo[0] - pad - 0.01 * abs(lo[0]), hi[0] + pad + 0.01 * abs(hi[0]),
               lo[1] - pad - 0.01 * abs(lo[1]), hi[1] + pad + 0.01 * abs(hi[1]))
    else:
        box = (-np.inf, np.inf, -np.inf, np.inf)
    _REGIONS[k] = out = _ImageRegion(iv, tuple(float(b) for b in box))
    return out


def _block_bounds(
    footprints: Sequence[Footprint], block: tuple[int, int] = (8, 6)
) -> tuple[NDArray[np.float64], list[NDArray[np.bool_]], list[NDArray[np.int64] | None]]:
    """Upper bounds ``U[i, j] >= overlap(i -> j)`` ``(n, n)`` from blocks of footprint samples,
    with, per footprint ``i``, the culled blocks ``(n, B_i)`` (True: no sample of the block is
    visible in ``j``) and each sample's block ``(N_i,)`` (``None`` where unknown).

    ``i``'s samples are grouped by ``block`` (columns x rows) of its footprint grid, each block
    bounded by a sphere (centroid, farthest sample); a block whose sphere lies wholly behind
    ``j``, beyond its range or outside every direction of :func:`_image_region` has no sample
    visible in ``j``, so ``U[i, j] = 1 - (samples in such blocks) / N``. Spheres are widened by
    1e-6 (relative and in metres) against rounding. 1 (and nothing culled) where nothing is
    known."""
    n = len(footprints)
    u = np.ones((n, n))
    culled: list[NDArray[np.bool_]] = [np.zeros((n, 0), dtype=bool)] * n
    block_of: list[NDArray[np.int64] | None] = [None] * n
    if n == 0 or any(f.cells is None for f in footprints):
        return u, culled, block_of
    views = [f.view for f in footprints]
    t = np.array([v.t_w_opt for v in views])
    rot = np.array([v.r_w_opt for v in views])
    groups: dict[Intrinsics, list[int]] = {}
    for j, v in enumerate(views):
        groups.setdefault(v.intrinsics, []).append(j)
    for i, f in enumerate(footprints):
        if len(f.points) == 0:
            u[i] = 0.0
            u[i, i] = 1.0
            continue
        key = (f.cells[:, 0] // block[0]) * 100_003 + f.cells[:, 1] // block[1]
        _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        block_of[i] = inv
        c = np.zeros((len(cnt), 3))
        np.add.at(c, inv, f.points)
        c /= cnt[:, None]
        rad = np.zeros(len(cnt))
        np.maximum.at(rad, inv, np.linalg.norm(f.points - c[inv], axis=1))
        rad = rad * (1 + 1e-6) + 1e-6
        q = np.einsum("jbk,jkl->jbl", c[None, :, :] - t[:, None, :], rot)  # (n, B, 3) optical
        dist = np.linalg.norm(q, axis=2)
        out = (q[..., 2] + rad < 1e-6) | (dist - rad > f.max_range_m)
        for k, js in groups.items():
            rr = np.broadcast_to(rad, (len(js), len(rad))).reshape(-1)
            see = _may_see(q[js].reshape(-1, 3), dist[js].reshape(-1), rr, _image_region(k))
            out[js] |= ~see.reshape(len(js), -1)
        out[i] = False
        culled[i] = out
        u[i] = 1.0 - (cnt[None, :] * out).sum(axis=1) / len(f.points)
        u[i, i] = 1.0
    return u, culled, block_of


def _may_see(q: NDArray[np.float64], dist: NDArray[np.float64], rad: NDArray[np.float64],
             region: _ImageRegion) -> NDArray[np.bool_]:
    """Whether spheres (optical centres ``q (B, 3)``, ``dist (B,)`` from the camera, radii
    ``rad (B,)``) may hold a direction of ``region``."""
    theta = np.arctan2(np.hypot(q[:, 0], q[:, 1]), q[:, 2])
    with np.errstate(invalid="ignore", divide="ignore"):
        alpha = np.where(rad < dist, np.arcsin(np.clip(rad / dist, 0.0, 1.0)), np.pi)
    lo, hi = theta - alpha, theta + alpha
    iv = region.intervals
    if len(iv) == 0:
        return np.zeros(len(q), dtype=bool)
    hits = (lo[:, None] <= iv[None, :, 1]) & (hi[:, None] >= iv[None, :, 0])
    x_lo, x_hi, y_lo, y_hi = region.box
    # wholly on the far side of one of the box's planes through the camera (x = x_hi z, ...)
    planes = np.array([[1.0, 0.0, -x_hi], [-1.0, 0.0, x_lo], [0.0, 1.0, -y_hi], [0.0, -1.0, y_lo]])
    planes = planes[np.all(np.isfinite(planes), axis=1)]
    planes /= np.linalg.norm(planes, axis=1, keepdims=True)
    outside_box = np.any(q @ planes.T > rad[:, None], axis=1)
    first = hits[:, 0] & ~outside_box
    return first | np.any(hits[:, 1:], axis=1)


def iou_from_directional(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Sample-count IoU ``1 / (1/a + 1/b - 1)`` of two footprints from their directional
    overlaps ``a = |A∩B|/|A|`` and ``b = |A∩B|/|B|`` (0 where either is 0)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = 1.0 / (1.0 / a + 1.0 / b - 1.0)
    return np.where((a > 0) & (b > 0), r, 0.0)


# ------------------------------------------------------------------------------ selection


@dataclass
class SelectionResult:
    """Selected ``indices`` (into the candidates, increasing); ``n_candidates``;
    ``successive_overlaps`` (pair overlap of each selected successive pair); ``violations``
    (successive pairs below the threshold, only where the graph had a gap); ``length_m`` (path
    length of the candidate camera centres from the first to the last image, 0 if unknown)."""

    indices: list[int]
    n_candidates: int
    threshold: float
    successive_overlaps: NDArray[np.float64]
    violations: list[tuple[int, int]]
    length_m: float = 0.0

    @property
    def count(self) -> int:
        return len(self.indices)

    @property
    def images_per_100m(self) -> float:
        return 100.0 * self.count / self.length_m if self.length_m > 0 else float("nan")

    @property
    def min_overlap(self) -> float:
        s = self.successive_overlaps
        return float(s.min()) if len(s) else float("nan")

    @property
    def median_overlap(self) -> float:
        s = self.successive_overlaps
        return float(np.median(s)) if len(s) else float("nan")

    def summary(self) -> dict:
        return {
            "count": self.count,
            "n_candidates": self.n_candidates,
            "threshold": self.threshold,
            "length_m": round(self.length_m, 3),
            "images_per_100m": round(self.images_per_100m, 3),
            "min_overlap": round(self.min_overlap, 4),
            "median_overlap": round(self.median_overlap, 4),
            "violations": [list(v) for v in self.violations],
        }


def select_images(
    pair_overlap: ArrayLike | Callable[[int, int], float],
    n: int | None = None,
    threshold: float = 0.70,
    *,
    centres: ArrayLike | None = None,
) -> SelectionResult:
    """Exact fewest-image selection (DAG shortest path, see the module docstring).

    ``pair_overlap``: an ``(n, n)`` matrix (only ``[i, j]`` with ``i < j`` is read) or a function
    ``(i, j) -> overlap`` (then ``n`` is required). Path costs are ``(threshold violations,
    images, -min overlap)`` compared lexicographically; violations are only allowed on
    consecutive-image edges. ``centres (n, 3)`` gives the length for ``images_per_100m``.
    """
    if callable(pair_overlap):
        if n is None:
            raise ValueError("n is required with an overlap function")
        m = np.zeros((n, n))
        for j in range(1, n):
            for i in range(j):
                m[i, j] = pair_overlap(i, j)
    else:
        m = np.asarray(pair_overlap, dtype=np.float64)
        n = m.shape[0] if n is None else n
    if n == 0:
        return SelectionResult([], 0, threshold, np.zeros(0), [], 0.0)
    big = n + 1
    viol = np.full(n, big, dtype=np.int64)
    cnt = np.full(n, big, dtype=np.int64)
    bott = np.zeros(n)  # -(min overlap along the best chain)
    pred = np.full(n, -1, dtype=np.int64)
    viol[0], cnt[0], bott[0] = 0, 1, -np.inf
    for j in range(1, n):
        o = m[:j, j]
        ok = o >= threshold
        cv = viol[:j] + (~ok).astype(np.int64)
        allowed = ok.copy()
        allowed[j - 1] = True
        idx = np.flatnonzero(allowed)
        cc = cnt[idx] + 1
        cb = np.maximum(bott[idx], -o[idx])
        best = idx[np.lexsort((cb, cc, cv[idx]))[0]]
        viol[j], cnt[j] = cv[best], cnt[best] + 1
        bott[j], pred[j] = max(bott[best], -o[best]), best
    path = [n - 1]
    while pred[path[-1]] >= 0:
        path.append(int(pred[path[-1]]))
    path.reverse()
    pairs = list(itertools.pairwise(path))
    succ = np.array([m[a, b] for a, b in pairs])
    bad = [pr for pr, o in zip(pairs, succ, strict=True) if o < threshold]
    length = 0.0
    if centres is not None:
        c = np.asarray(centres, dtype=np.float64).reshape(n, 3)
        length = float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum())
    return SelectionResult(path, n, threshold, succ, bad, length)


def select_greedy(pair_overlap: ArrayLike, threshold: float = 0.70) -> list[int] | None:
    """Greedy "farthest next image still >= threshold" chain (optimal only for nested
    reachability, see the module docstring); ``None`` when it gets stuck."""
    m = np.asarray(pair_overlap, dtype=np.float64)
    n = len(m)
    path = [0]
    while path[-1] < n - 1:
        i = path[-1]
        ok = np.flatnonzero(m[i, i + 1 :] >= threshold)
        if not len(ok):
            return None
        path.append(i + 1 + int(ok.max()))
    return path


def select_images_from_views(
    views: Sequence[CameraView],
    mesh: TriangleMesh,
    threshold: float = 0.70,
    *,
    grid: tuple[int, int] = (96, 54),
    depth_grid: tuple[int, int] = (128, 72),
    max_range_m: float = 150.0,
    max_pair_distance_m: float = 30.0,
) -> tuple[SelectionResult, NDArray[np.float64]]:
    """End to end: footprints on ``mesh``, pair overlaps, DP selection. Returns the result and
    the pair-overlap matrix of :func:`pair_overlaps` (exact wherever the selection reads a
    value, an upper bound below ``threshold`` elsewhere; the selection is the one the full
    :func:`overlap_matrix` gives, at a fraction of its cost)."""
    with MeshRayCaster(mesh) as caster:
        fps = compute_footprints(
            views, caster, grid=grid, depth_grid=depth_grid, max_range_m=max_range_m
        )
    m = pair_overlaps(fps, threshold, max_pair_distance_m=max_pair_distance_m)
    centres = np.array([v.t_w_opt for v in views])
    return select_images(m, threshold=threshold, centres=centres), m


# ------------------------------------------------------------------------------ image fallback


@dataclass(frozen=True)
class ImageOverlap:
    """Image-content overlap proxy between images ``a`` and ``b``."""

    n_keypoints_a: int
    n_keypoints_b: int
    n_matches: int
    n_inliers: int
    inlier_ratio: float
    """Inliers / keypoints of ``a`` — the overlap proxy."""
    hull_fraction: float
    """Area of the convex hull of ``a``'s inlier keypoints / ``a``'s image area."""

    @property
    def overlap(self) -> float:
        return self.inlier_ratio


def _gray(img: NDArray) -> NDArray[np.uint8]:
    a = np.asarray(img)
    if a.ndim == 3:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)
    if a.dtype != np.uint8:
        a = np.clip(a * (255.0 if a.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    return a


def image_overlap(
    img_a: ArrayLike,
    img_b: ArrayLike,
    *,
    detector: str = "orb",
    model: str = "homography",
    n_features: int = 2000,
    ratio: float = 0.75,
    ransac_px: float = 3.0,
) -> ImageOverlap:
    """Feature-based overlap proxy (no poses): ``detector`` ``"orb"`` or ``"sift"``, Lowe ratio
    test, RANSAC ``model`` ``"homography"`` (near-planar / pure rotation) or ``"fundamental"``
    (general 3D scene)."""
    a, b = _gray(img_a), _gray(img_b)
    if detector == "orb":
        det = cv2.ORB_create(nfeatures=n_features)
        norm = cv2.NORM_HAMMING
    elif detector == "sift":
        det = cv2.SIFT_create(nfeatures=n_features)
        norm = cv2.NORM_L2
    else:
        raise ValueError(f"unknown detector {detector!r}")
    ka, da = det.detectAndCompute(a, None)
    kb, db = det.detectAndCompute(b, None)
    na, nb = len(ka), len(kb)
    if da is None or db is None or na < 2 or nb < 2:
        return ImageOverlap(na, nb, 0, 0, 0.0, 0.0)
    knn = cv2.BFMatcher(norm).knnMatch(da, db, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if len(good) < 8:
        return ImageOverlap(na, nb, len(good), 0, 0.0, 0.0)
    pa = np.float32([ka[m.queryIdx].pt for m in good])
    pb = np.float32([kb[m.trainIdx].pt for m in good])
    if model == "homography":
        _, mask = cv2.findHomography(pa, pb, cv2.RANSAC, ransac_px)
    elif model == "fundamental":
        _, mask = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, ransac_px, 0.999)
    else:
        raise ValueError(f"unknown model {model!r}")
    if mask is None:
        return ImageOverlap(na, nb, len(good), 0, 0.0, 0.0)
    inl = mask.ravel().astype(bool)
    hull = 0.0
    if inl.sum() >= 3:
        hull = float(cv2.contourArea(cv2.convexHull(pa[inl]))) / float(a.shape[0] * a.shape[1])
    return ImageOverlap(na, nb, len(good), int(inl.sum()), float(inl.sum() / na), hull)
