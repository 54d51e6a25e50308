"""What the simulator reads off a tunnel's **mesh** alone: exact ray hits, the floor, the wall
at a height, the distance to the surface, the take-off point, and how well a design fits.

A bare mesh (``adit mission --world my_tunnel.obj``) has no design: its centreline is
estimated from the mesh (:func:`sim.worlds.tunnel.estimate_centreline`, the surface centroid of
slices along the main direction) and everything placed in it (UWB anchors, the start pose) is
found on the mesh itself. All of it is simulator-side: the mesh is the as-built truth, which
the onboard stack never reads.

Frames: world ``_w`` [m]; section coordinates ``(y, z)`` in the centreline's section frame
(:mod:`domain.design`: ``y`` along the horizontal left normal ``L``, ``z`` along ``U``).

The ray casts are exact Möller-Trumbore tests in float64 numpy against the faces whose
centroid lies within a station window of the query (:class:`MeshProbe`), so they need neither
PyBullet nor Embree and give the same answer in every process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from domain.design import Centreline, ProfileTable
from domain.meshio import TriangleMesh

__all__ = [
    "AXIS_SPACING_M",
    "DESIGN_FIT_MEDIAN_M",
    "DESIGN_FIT_P95_M",
    "DesignFit",
    "MeshProbe",
    "closest_distance",
    "design_fit",
    "mesh_axis",
]

AXIS_SPACING_M = 2.0
"""Station spacing [m] of the cross-sections :func:`mesh_axis` measures."""

DESIGN_FIT_MEDIAN_M = 0.10
"""A design fits a mesh when the median distance of the mesh's vertices to the design surface
is at most this [m]: the built-in as-built worlds fit their own design at ~0.02 m (a few cm of
construction deviation), the 28 m² rail section's mesh is ~0.22 m from a 6 m metro bore's
design, a box's 0.5-1.8 m from the others'."""
DESIGN_FIT_P95_M = 0.40
"""... and their 95th percentile at most this [m] (~0.08 m for a built-in world and its own
design: over-break pockets and scene items such as a contact wire or a parked vehicle are a
few per cent of the vertices; 0.5-2.7 m against another family's design)."""


class MeshProbe:
    """Exact ray casts against ``mesh`` near stations of centreline ``cl``.

    ``window_m`` [m]: a cast at station ``s`` tests the faces whose centroid's station is
    within ``s +- window_m`` (rays here are short and cross-sectional)."""

    def __init__(self, mesh: TriangleMesh, cl: Centreline, window_m: float = 8.0) -> None:
        self.mesh = mesh
        self.cl = cl
        self.window_m = float(window_m)
        tri = mesh.vertices[mesh.faces]
        self._v0 = tri[:, 0]
        self._e1 = tri[:, 1] - tri[:, 0]
        self._e2 = tri[:, 2] - tri[:, 0]
        s, _ = cl.world_to_section(mesh.face_centroids())
        order = np.argsort(s, kind="stable")
        self._s_sorted = s[order]
        self._order = order

    def _faces_near(self, s: float, window_m: float | None = None) -> NDArray[np.int64]:
        w = self.window_m if window_m is None else window_m
        lo = np.searchsorted(self._s_sorted, s - w, side="left")
        hi = np.searchsorted(self._s_sorted, s + w, side="right")
        return self._order[lo:hi]

    def cast(self, origin_w: ArrayLike, direction_w: ArrayLike, s: float,
             max_range_m: float = 100.0) -> float:
        """Distance [m] along the unit ``direction_w (3,)`` from ``origin_w (3,)`` to the first
        face hit (either side), ``inf`` when nothing within ``max_range_m`` is hit; faces
        considered: those near station ``s`` [m]."""
        o = np.asarray(origin_w, dtype=np.float64).reshape(3)
        d = np.asarray(direction_w, dtype=np.float64).reshape(3)
        d = d / np.linalg.norm(d)
        f = self._faces_near(s)
        if len(f) == 0:
            return math.inf
        e1, e2, v0 = self._e1[f], self._e2[f], self._v0[f]
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = o - v0
        u = np.einsum("ij,ij->i", tv, p) * inv
        q = np.cross(tv, e1)
        v = (q @ d) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9) & (t <= max_range_m)
        return float(t[hit].min()) if hit.any() else math.inf

    def cast_many(self, origins_w: ArrayLike, directions_w: ArrayLike, s: float,
                  max_range_m: float = 100.0, window_m: float | None = None
                  ) -> NDArray[np.float64]:
        """:meth:`cast` for ``R`` rays at once: ``origins_w (R, 3)`` (or one ``(3,)``),
        unit ``directions_w (R, 3)`` -> distances ``(R,)`` [m], ``inf`` on a miss; faces
        within ``window_m`` (default the probe's) of station ``s``."""
        d = np.asarray(directions_w, dtype=np.float64).reshape(-1, 3)
        o = np.broadcast_to(np.asarray(origins_w, dtype=np.float64), d.shape)
        f = self._faces_near(s, window_m)
        if len(f) == 0:
            return np.full(len(d), math.inf)
        if len(d) * len(f) > 200_000:  # bound the (R, F, 3) temporaries
            k = max(1, 200_000 // len(f))
            return np.concatenate([self.cast_many(o[i:i + k], d[i:i + k], s, max_range_m,
                                                  window_m) for i in range(0, len(d), k)])
        e1, e2, v0 = self._e1[f][None], self._e2[f][None], self._v0[f][None]  # (1, F, 3)
        p = np.cross(d[:, None, :], e2)  # (R, F, 3)
        det = np.einsum("rfi,rfi->rf", np.broadcast_to(e1, p.shape), p)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = o[:, None, :] - v0
        u = np.einsum("rfi,rfi->rf", tv, p) * inv
        q = np.cross(tv, e1)
        v = np.einsum("rfi,ri->rf", q, d) * inv
        tt = np.einsum("rfi,rfi->rf", np.broadcast_to(e2, q.shape), q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (tt > 1e-9) & (tt <= max_range_m)
        return np.where(hit, tt, math.inf).min(axis=1)

    def section(self, s: float, n_rays: int = 120) -> NDArray[np.float64] | None:
        """The mesh's cross-section at station ``s`` seen from the centreline point: ``n_rays``
        rays in the section plane (angle 0 along ``L``, counter-clockwise toward ``U``), their
        hits as a counter-clockwise polygon ``(M, 2)`` in section coordinates [m] (star-shaped
        about the centreline point, which is what a bore seen from inside is); ``None`` when
        more than a tenth of the rays miss (an open end)."""
        o, r = self.cl.frame(float(s))
        a = np.linspace(0.0, 2 * np.pi, n_rays, endpoint=False)
        dirs = np.cos(a)[:, None] * r[:, 1] + np.sin(a)[:, None] * r[:, 2]
        # a ray in the section plane meets the lining within a few metres along the tunnel
        d = self.cast_many(o, dirs, float(s), window_m=3.0)
        ok = np.isfinite(d)
        if ok.mean() < 0.9:
            return None
        return np.column_stack([d[ok] * np.cos(a[ok]), d[ok] * np.sin(a[ok])])

    def floor_z(self, s: float) -> float:
        """Section ``z`` [m] of the floor at station ``s``: the hit straight down (``-U``)
        from the centreline point. Raises ``ValueError`` when there is none."""
        o, r = self.cl.frame(float(s))
        d = self.cast(o, -r[:, 2], s)
        if not math.isfinite(d):
            raise ValueError(f"no floor below the centreline at station {s:.1f} m")
        return -d

    def wall_y(self, s: float, z: float, side: int) -> float:
        """Section ``y`` [m] of the wall at station ``s``, height ``z`` (section) on ``side``
        (+1 left, -1 right): the hit along ``side * L`` from the section point ``(0, z)``.
        Raises ``ValueError`` when the line misses the wall (the height is above the crown)."""
        o = self.cl.section_to_world(float(s), np.array([0.0, float(z)]))
        _, r = self.cl.frame(float(s))
        d = self.cast(o, side * r[:, 1], s)
        if not math.isfinite(d):
            raise ValueError(f"no wall on side {side:+d} at station {s:.1f} m, section "
                             f"z = {z:.2f} m")
        return side * d

    def below(self, point_w: ArrayLike, s: float, depth_m: float = 50.0) -> float | None:
        """World ``z`` [m] of the first surface straight below ``point_w`` (world ``-z``),
        ``None`` when there is none within ``depth_m``."""
        p = np.asarray(point_w, dtype=np.float64).reshape(3)
        d = self.cast(p, (0.0, 0.0, -1.0), s, depth_m)
        return None if not math.isfinite(d) else float(p[2] - d)


def _closest_on_triangles(p: NDArray[np.float64], a: NDArray[np.float64],
                          b: NDArray[np.float64], c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Closest points ``(..., 3)`` on triangles ``a, b, c (..., 3)`` to points ``p (..., 3)``
    (Ericson, Real-Time Collision Detection, 5.1.5, vectorised)."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("...i,...i", ab, ap)
    d2 = np.einsum("...i,...i", ac, ap)
    bp = p - b
    d3 = np.einsum("...i,...i", ab, bp)
    d4 = np.einsum("...i,...i", ac, bp)
    cp = p - c
    d5 = np.einsum("...i,...i", ab, cp)
    d6 = np.einsum("...i,...i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        w = vc / denom
        out = a + ab * v[..., None] + ac * w[..., None]  # inside the face
        # edges
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    e_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    out = np.where(e_bc[..., None], b + (c - b) * t_bc[..., None], out)
    e_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out = np.where(e_ac[..., None], a + ac * t_ac[..., None], out)
    e_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out = np.where(e_ab[..., None], a + ab * t_ab[..., None], out)
    # vertices
    out = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, out)
    return out


def closest_distance(mesh: TriangleMesh, points: ArrayLike, k: int = 24) -> NDArray[np.float64]:
    """Distance [m] from each of ``points (N, 3)`` to the surface of ``mesh`` (not just its
    vertices): the exact point-triangle distance to the ``k`` faces whose centroids, and to
    the faces around the ``k`` vertices, are nearest. ``(N,)``."""
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.empty(0)
    tri = mesh.vertices[mesh.faces]
    kk = min(k, len(mesh.faces))
    _, near = cKDTree(mesh.face_centroids()).query(p, k=kk)
    near = np.asarray(near).reshape(len(p), -1)
    # faces sharing the nearest vertex too (a long sliver's centroid can be far from p)
    _, vnear = cKDTree(mesh.vertices).query(p)
    v2f = np.full(len(mesh.vertices), -1, dtype=np.int64)
    v2f[mesh.faces.ravel()] = np.repeat(np.arange(len(mesh.faces)), 3)
    cand = np.column_stack([near, v2f[np.asarray(vnear)]])
    cand = np.where(cand < 0, near[:, :1], cand)
    out = np.empty(len(p))
    for i0 in range(0, len(p), 2048):
        sl = slice(i0, i0 + 2048)
        t = tri[cand[sl]]
        q = _closest_on_triangles(p[sl, None, :], t[..., 0, :], t[..., 1, :], t[..., 2, :])
        out[sl] = np.linalg.norm(q - p[sl, None, :], axis=-1).min(axis=1)
    return out


@dataclass(frozen=True)
class DesignFit:
    """How well a design (centreline + profiles) fits a mesh: the distance [m] of the mesh's
    vertices (a subsample) to the design surface (``|signed distance|`` to the profile at each
    vertex's station), its ``median_m``, ``p95_m`` and ``max_m``; ``n`` vertices measured,
    ``outside_share``: the share of vertices whose station lies off the centreline's ends by
    more than 1 m; ``ok`` against :data:`DESIGN_FIT_MEDIAN_M` / :data:`DESIGN_FIT_P95_M`."""

    median_m: float
    p95_m: float
    max_m: float
    n: int
    outside_share: float

    @property
    def ok(self) -> bool:
        return (self.median_m <= DESIGN_FIT_MEDIAN_M and self.p95_m <= DESIGN_FIT_P95_M
                and self.outside_share <= 0.05)

    def describe(self) -> str:
        return (f"median {self.median_m:.3f} m, p95 {self.p95_m:.3f} m, max {self.max_m:.3f} m "
                f"of {self.n} mesh vertices to the design surface (tolerance: median <= "
                f"{DESIGN_FIT_MEDIAN_M} m, p95 <= {DESIGN_FIT_P95_M} m); "
                f"{100 * self.outside_share:.1f} % of them beyond the centreline's ends "
                "(tolerance 5 %)")


def design_fit(mesh: TriangleMesh, cl: Centreline, profiles: ProfileTable,
               max_vertices: int = 20000) -> DesignFit:
    """:class:`DesignFit` of design ``cl`` + ``profiles`` to ``mesh`` (every
    ``n_vertices / max_vertices``-th vertex)."""
    v = mesh.vertices[:: max(1, mesh.n_vertices // max_vertices)]
    s, yz = cl.world_to_section(v)
    outside = (s < cl.start - 1.0) | (s > cl.end + 1.0)
    d = np.empty(len(v))
    if len(profiles) == 1:
        d[:] = np.abs(profiles.at(float(s[0])).signed_distance(yz))
    else:
        # group by the nearest table entry (tables are dense where the section changes)
        st = profiles.stations
        idx = np.clip(np.searchsorted(0.5 * (st[1:] + st[:-1]), s), 0, len(st) - 1)
        for i in np.unique(idx):
            sel = idx == i
            d[sel] = np.abs(profiles.profiles[int(i)].signed_distance(yz[sel]))
    inside = d[~outside] if (~outside).any() else d
    return DesignFit(median_m=float(np.median(inside)), p95_m=float(np.percentile(inside, 95)),
                     max_m=float(inside.max()), n=len(v),
                     outside_share=float(outside.mean()))


def mesh_axis(mesh: TriangleMesh, cl: Centreline, spacing_m: float = AXIS_SPACING_M,
              iterations: int = 2) -> Centreline:
    """A bare mesh's **axis**: the area centroid of its cross-section (:meth:`MeshProbe.
    section`) every ``spacing_m`` [m], refined ``iterations`` times from the first guess
    ``cl`` (e.g. :func:`sim.worlds.tunnel.estimate_centreline`'s surface centroids, which a
    flat floor pulls down and a curve's oblique slices pull sideways). The line spans ``cl``'s
    stations: its ends continue along the end tangents to where ``cl`` ends. Simulator-side
    only: this is the mesh's (as-built) geometry, the evaluation's and the simulator's axis,
    never a design."""
    from domain.profiles import Profile

    for _ in range(iterations):
        probe = MeshProbe(mesh, cl)
        pts = []
        for s in np.arange(cl.start + 0.5 * spacing_m, cl.end - 0.25 * spacing_m, spacing_m):
            poly = probe.section(float(s))
            if poly is None or len(poly) < 8:
                continue
            c = Profile(poly, "mesh section").centroid
            pts.append(cl.section_to_world(float(s), c))
        if len(pts) < 2:
            return cl
        pts_a = np.asarray(pts)
        p0, p1 = cl.point(cl.start), cl.point(cl.end)
        t0 = pts_a[1] - pts_a[0]
        t1 = pts_a[-1] - pts_a[-2]
        t0, t1 = t0 / np.linalg.norm(t0), t1 / np.linalg.norm(t1)
        head = pts_a[0] - max(float((pts_a[0] - p0) @ t0), 0.0) * t0
        tail = pts_a[-1] + max(float((p1 - pts_a[-1]) @ t1), 0.0) * t1
        line = np.vstack([head, pts_a, tail])
        keep = np.concatenate([[True], np.linalg.norm(np.diff(line, axis=0), axis=1) > 1e-6])
        cl = Centreline.from_points(line[keep])
    return cl
