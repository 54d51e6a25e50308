"""Ground-truth comparison of a reconstructed point cloud with the tunnel surface mesh.

Pure geometry (no bus, no clock).

* **Cloud-to-mesh distance** (:class:`MeshDistance`): exact Euclidean distance from each point to
  the nearest triangle. Long triangles are bisected (same surface) so that a ``cKDTree`` of
  piece centroids gives tight candidates; the exact point-to-triangle distance (Ericson's
  closest-point-on-triangle, vectorised) is taken over the ``k`` nearest pieces whose
  centroid-radius lower bound can beat the best so far. The answer is *certified* exact (the
  bound in :class:`MeshDistance`); uncertified points are re-queried with ``2k``.
* **Profile distance** (:func:`profile_distance`): for swept tunnels, the signed distance to the
  design profile in section coordinates (``centreline.world_to_section``) — cheaper, and exact
  for a constant section on a straight alignment.
* **True section area** (:func:`true_section_areas`): the as-built mesh cut by the section
  plane of a station (the same plane the measurement cuts, from the design centreline), the
  cut's segments chained into closed loops and the largest loop's shoelace area (scene items
  inside the bore, a wire or a parked van, make smaller loops); averaged over planes across
  the measurement's slab. This is what a measured area is scored against (adit's accuracy);
  the measurement never sees it.
* **Metrics** (:func:`compare_to_mesh`), at thresholds ``tau`` (default 2, 5, 10 cm):
  *accuracy* (precision) = fraction of reconstructed points within ``tau`` of the GT surface;
  *completeness* (recall) = fraction of GT surface samples (uniform by area, seeded, optionally
  restricted to a face subset or given explicitly) within ``tau`` of the nearest reconstructed
  point; *F-score* = their harmonic mean. Distance statistics: mean, median, p95, RMS, max.

Signed distances follow the face winding: positive on the side the face normal points to. The
sim tunnel meshes are wound inward, so a positive mesh distance is *inside* the tunnel; the
:func:`profile_distance` convention instead matches the cross-sections (**+ = outside the design,
overbreak**).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from domain.meshio import TriangleMesh
from domain.profiles import polygon_area

__all__ = [
    "GroundTruthComparison",
    "MeshDistance",
    "closest_point_on_triangles",
    "compare_to_mesh",
    "fscore",
    "profile_distance",
    "sample_mesh_surface",
    "section_of_mesh",
    "true_section_areas",
]

DEFAULT_TAUS_M = (0.02, 0.05, 0.10)


def _dot(a: NDArray, b: NDArray) -> NDArray:
    return np.einsum("...k,...k->...", a, b)


def closest_point_on_triangles(
    p: ArrayLike, a: ArrayLike, b: ArrayLike, c: ArrayLike
) -> NDArray[np.float64]:
    """Closest point ``(..., 3)`` on triangle ``(a, b, c)`` to ``p`` (all broadcast to
    ``(..., 3)``), by Voronoi regions (Ericson, *Real-Time Collision Detection*, 5.1.5).
    Degenerate triangles fall back to their nearest edge/vertex."""
    p, a, b, c = (np.asarray(x, dtype=np.float64) for x in (p, a, b, c))
    p, a, b, c = np.broadcast_arrays(p, a, b, c)
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = p - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = p - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4

    def safe(num, den):
        return num / np.where(np.abs(den) > 1e-300, den, 1.0)

    den = va + vb + vc
    v = safe(vb, den)[..., None]
    w = safe(vc, den)[..., None]
    out = a + ab * v + ac * w  # interior
    bad = ~(np.abs(den) > 1e-300)
    # edge BC
    m_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    t = safe(d4 - d3, (d4 - d3) + (d5 - d6))[..., None]
    out = np.where(m_bc[..., None], b + t * (c - b), out)
    # edge AC
    m_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    t = safe(d2, d2 - d6)[..., None]
    out = np.where(m_ac[..., None], a + t * ac, out)
    # vertex C
    out = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, out)
    # edge AB
    m_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    t = safe(d1, d1 - d3)[..., None]
    out = np.where(m_ab[..., None], a + t * ab, out)
    # vertex B
    out = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, out)
    # vertex A
    out = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, out)
    if np.any(bad):
        # degenerate (zero-area) triangles: nearest point on the three edges
        cand = []
        for s, e in ((a, b), (b, c), (c, a)):
            se = e - s
            tt = np.clip(safe(_dot(p - s, se), _dot(se, se)), 0.0, 1.0)[..., None]
            cand.append(s + tt * se)
        cand = np.stack(cand)
        k = np.argmin(_dot(cand - p, cand - p), axis=0)
        fb = np.take_along_axis(cand, k[None, ..., None], axis=0)[0]
        out = np.where(bad[..., None], fb, out)
    return out


def _bisect_long_triangles(
    tri: NDArray[np.float64], max_edge: float
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Split triangles ``(F, 3, 3)`` at the midpoint of their longest edge until every edge is
    ``<= max_edge`` (same surface). Returns the pieces and each piece's parent face index."""
    parent = np.arange(len(tri))
    out_t, out_p = [], []
    while len(tri):
        e = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2)  # edge i: v_i -> v_{i+1}
        longest = e.argmax(axis=1)
        ok = e.max(axis=1) <= max_edge
        out_t.append(tri[ok])
        out_p.append(parent[ok])
        t, par, li = tri[~ok], parent[~ok], longest[~ok]
        # rotate so that the longest edge is v0 -> v1
        r = t[np.arange(len(t))[:, None], (li[:, None] + np.arange(3)) % 3]
        m = 0.5 * (r[:, 0] + r[:, 1])
        a = np.stack([r[:, 0], m, r[:, 2]], axis=1)  # keeps the winding
        b = np.stack([m, r[:, 1], r[:, 2]], axis=1)
        tri = np.concatenate([a, b])
        parent = np.concatenate([par, par])
    return np.concatenate(out_t), np.concatenate(out_p)


class MeshDistance:
    """Exact point-to-mesh distance queries (see the module docstring).

    The mesh is first split (longest-edge bisection, same surface) into pieces with edges at
    most ``max_edge_m``, so that the candidate index, a ``cKDTree`` of piece centroids, is
    tight. A piece with centroid ``c`` and radius ``r`` (largest centroid-to-vertex distance)
    is at least ``|p - c| - r`` from ``p``; pieces whose bound beats the current best are
    evaluated exactly. A piece outside the ``k`` nearest centroids is at least
    ``d_k - r_max`` away, so a query whose best distance is ``<= d_k - r_max`` is certified
    exact; others are repeated with ``2k`` neighbours (up to all pieces).
    """

    def __init__(self, mesh: TriangleMesh, max_edge_m: float = 0.5) -> None:
        if mesh.n_faces == 0:
            raise ValueError("mesh has no faces")
        if max_edge_m <= 0:
            raise ValueError("max_edge_m must be > 0")
        self.mesh = mesh
        self._normals = mesh.face_normals()
        tri, self._parent = _bisect_long_triangles(mesh.vertices[mesh.faces], max_edge_m)
        self._tri = tri
        cen = tri.mean(axis=1)
        self._r = np.linalg.norm(tri - cen[:, None], axis=2).max(axis=1)
        self._r_max = float(self._r.max())
        self._tree = cKDTree(cen)
        self._n = len(tri)

    def _exact(self, q: NDArray, pieces: NDArray) -> tuple[NDArray, NDArray]:
        t = self._tri[pieces]
        cp = closest_point_on_triangles(q, t[:, 0], t[:, 1], t[:, 2])
        return np.linalg.norm(cp - q, axis=1), cp

    def query(
        self, points: ArrayLike, k: int = 32, chunk: int = 50000
    ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
        """Distances ``(N,)`` [m], nearest (original) face indices ``(N,)`` and closest points
        ``(N, 3)``."""
        q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        dist = np.empty(len(q))
        piece = np.empty(len(q), dtype=np.int64)
        close = np.empty((len(q), 3))
        for s0 in range(0, len(q), chunk):
            idx = np.arange(s0, min(s0 + chunk, len(q)))
            kk = min(k, self._n)
            while len(idx):
                qq = q[idx]
                dk, ik = self._tree.query(qq, k=kk, workers=-1)
                dk, ik = dk.reshape(len(idx), -1), ik.reshape(len(idx), -1)
                best, cp = self._exact(qq, ik[:, 0])
                bi = ik[:, 0].copy()
                need = (dk - self._r[ik]) < best[:, None]
                need[:, 0] = False
                rows, cols = np.nonzero(need)
                if len(rows):
                    d, c = self._exact(qq[rows], ik[rows, cols])
                    order = np.lexsort((d, rows))
                    first = order[np.r_[True, rows[order][1:] != rows[order][:-1]]]
                    r, d, c, pc = rows[first], d[first], c[first], ik[rows[first], cols[first]]
                    better = d < best[r]
                    r, d, c, pc = r[better], d[better], c[better], pc[better]
                    best[r], cp[r], bi[r] = d, c, pc
                dist[idx], piece[idx], close[idx] = best, bi, cp
                if kk >= self._n:
                    break
                idx = idx[best > dk[:, -1] - self._r_max]
                kk = min(2 * kk, self._n)
        return dist, self._parent[piece], close

    def distance(self, points: ArrayLike, k: int = 32) -> NDArray[np.float64]:
        """Unsigned distances ``(N,)`` [m]."""
        return self.query(points, k)[0]

    def signed_distance(self, points: ArrayLike, k: int = 32) -> NDArray[np.float64]:
        """Distances ``(N,)`` [m], positive on the face-normal side of the nearest face."""
        q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        d, f, c = self.query(q, k)
        s = _dot(q - c, self._normals[f])
        return np.where(s < 0, -d, d)


def sample_mesh_surface(
    mesh: TriangleMesh,
    n: int,
    *,
    seed: int = 0,
    faces: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """``n`` points ``(n, 3)`` uniform by area on the mesh (or on the ``faces`` subset)."""
    f = np.arange(mesh.n_faces) if faces is None else np.asarray(faces, dtype=np.int64).ravel()
    area = mesh.face_areas()[f]
    if len(f) == 0 or area.sum() <= 0:
        raise ValueError("no surface to sample")
    rng = np.random.default_rng(seed)
    pick = f[rng.choice(len(f), size=n, p=area / area.sum())]
    r1, r2 = rng.random(n), rng.random(n)
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    t = mesh.vertices[mesh.faces[pick]]
    return t[:, 0] + r1[:, None] * (t[:, 1] - t[:, 0]) + r2[:, None] * (t[:, 2] - t[:, 0])


def profile_distance(points: ArrayLike, tunnel) -> NDArray[np.float64]:
    """Signed distance ``(N,)`` [m] of world points to the design profile in section
    coordinates, **+ = outside the design** (overbreak); needs ``tunnel.profiles``."""
    if tunnel.profiles is None:
        raise ValueError("tunnel has no design profiles")
    q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    s, yz = tunnel.centreline.world_to_section(q)
    table = tunnel.profiles
    if len(table) == 1:
        return -table.profiles[0].signed_distance(yz)
    out = np.empty(len(q))
    keys = np.round(s, 2)  # group by centimetre station for the interpolated profile
    for key in np.unique(keys):
        sel = keys == key
        out[sel] = -table.at(float(key)).signed_distance(yz[sel])
    return out


def fscore(precision: float, recall: float) -> float:
    """Harmonic mean (0 when both are 0)."""
    return 0.0 if precision + recall <= 0 else 2 * precision * recall / (precision + recall)


@dataclass
class GroundTruthComparison:
    """Cloud vs ground truth: distance statistics [m] and per-threshold metrics."""

    n_points: int
    n_gt_samples: int
    taus_m: tuple[float, ...]
    accuracy: NDArray[np.float64]
    completeness: NDArray[np.float64]
    fscore: NDArray[np.float64]
    distance_stats: dict = field(default_factory=dict)
    completeness_stats: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        per = {
            f"{round(t * 100)}cm": {
                "accuracy": round(float(a), 4),
                "completeness": round(float(c), 4),
                "fscore": round(float(f), 4),
            }
            for t, a, c, f in zip(
                self.taus_m, self.accuracy, self.completeness, self.fscore, strict=True
            )
        }
        return {
            "n_points": self.n_points,
            "n_gt_samples": self.n_gt_samples,
            "cloud_to_mesh_m": {k: round(v, 5) for k, v in self.distance_stats.items()},
            "mesh_to_cloud_m": {k: round(v, 5) for k, v in self.completeness_stats.items()},
            "thresholds": per,
        }


def _stats(d: NDArray[np.float64]) -> dict:
    if len(d) == 0:
        return {}
    return {
        "mean": float(d.mean()),
        "median": float(np.median(d)),
        "p95": float(np.percentile(d, 95)),
        "rms": float(np.sqrt(np.mean(d**2))),
        "max": float(d.max()),
    }


def compare_to_mesh(
    cloud: ArrayLike,
    mesh: TriangleMesh,
    taus_m: Sequence[float] = DEFAULT_TAUS_M,
    *,
    gt_points: ArrayLike | None = None,
    gt_faces: ArrayLike | None = None,
    n_gt_samples: int = 100_000,
    seed: int = 0,
    k: int = 32,
) -> GroundTruthComparison:
    """Accuracy / completeness / F-score of ``cloud (N, 3)`` against ``mesh`` at ``taus_m``.

    Completeness uses ``gt_points`` when given, else ``n_gt_samples`` area-uniform samples of the
    mesh (restricted to ``gt_faces``, e.g. the faces of the surveyed stretch).
    """
    pts = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    taus = tuple(float(t) for t in taus_m)
    d = MeshDistance(mesh).distance(pts, k=k) if len(pts) else np.zeros(0)
    if gt_points is None:
        gt = sample_mesh_surface(mesh, n_gt_samples, seed=seed, faces=gt_faces)
    else:
        gt = np.asarray(gt_points, dtype=np.float64).reshape(-1, 3)
    if len(pts):
        dg, _ = cKDTree(pts).query(gt)
    else:
        dg = np.full(len(gt), np.inf)
    t = np.asarray(taus)
    acc = (d[:, None] <= t).mean(axis=0) if len(d) else np.zeros(len(t))
    comp = (dg[:, None] <= t).mean(axis=0) if len(dg) else np.zeros(len(t))
    f = np.array([fscore(a, c) for a, c in zip(acc, comp, strict=True)])
    return GroundTruthComparison(
        len(pts), len(gt), taus, acc, comp, f, _stats(d), _stats(dg[np.isfinite(dg)])
    )


def section_of_mesh(
    mesh: TriangleMesh, centreline, station: float, *, reach_m: float = 30.0
) -> list[NDArray[np.float64]]:
    """The closed loops ``[(K, 2), ...]`` (section ``y, z`` [m]) where the plane of ``station``
    (normal: the ``centreline``'s tangent there) cuts ``mesh``, largest area first; only faces
    within ``reach_m`` of the plane's origin (a curved tunnel meets the plane again far away).
    Open chains (a mesh ending in the plane) are dropped."""
    o, rot = centreline.frame(float(station))
    t, left, up = rot[:, 0], rot[:, 1], rot[:, 2]
    v = mesh.vertices
    near_v = np.linalg.norm(v - o, axis=1) <= reach_m
    f = mesh.faces[near_v[mesh.faces].all(axis=1)]
    if len(f) == 0:
        return []
    d = (v - o) @ t
    d = np.where(d == 0.0, 1e-12, d)  # a vertex in the plane counts as in front of it
    df = d[f]
    cross = (df.min(axis=1) < 0) & (df.max(axis=1) > 0)
    f, df = f[cross], df[cross]
    # every crossing face has exactly two edges with a sign change
    ends = []
    for e0, e1 in ((0, 1), (1, 2), (2, 0)):
        ch = (df[:, e0] < 0) != (df[:, e1] < 0)
        a, b = v[f[:, e0]], v[f[:, e1]]
        da, db = df[:, e0], df[:, e1]
        # the same point for every face sharing the edge (seam vertices may be duplicated):
        # order each edge's ends by their coordinates before interpolating
        swap = (b[:, 0] < a[:, 0]) | ((b[:, 0] == a[:, 0]) & (
            (b[:, 1] < a[:, 1]) | ((b[:, 1] == a[:, 1]) & (b[:, 2] < a[:, 2]))))
        a2 = np.where(swap[:, None], b, a)
        b2 = np.where(swap[:, None], a, b)
        da2 = np.where(swap, db, da)
        db2 = np.where(swap, da, db)
        with np.errstate(divide="ignore", invalid="ignore"):  # edges without a crossing
            p = a2 + (b2 - a2) * (da2 / (da2 - db2))[:, None]
        ends.append((ch, p))
    chm = np.stack([c for c, _ in ends], axis=1)  # (F, 3)
    pp = np.stack([p for _, p in ends], axis=1)  # (F, 3, 3)
    first = np.argmax(chm, axis=1)
    second = 2 - np.argmax(chm[:, ::-1], axis=1)
    rows = np.arange(len(f))
    p0, p1 = pp[rows, first], pp[rows, second]
    yz0 = np.column_stack([(p0 - o) @ left, (p0 - o) @ up])
    yz1 = np.column_stack([(p1 - o) @ left, (p1 - o) @ up])
    q0 = [tuple(k) for k in np.round(yz0 / 1e-6).astype(np.int64)]
    q1 = [tuple(k) for k in np.round(yz1 / 1e-6).astype(np.int64)]
    adj: dict[tuple, list[int]] = {}
    for i, (ka, kb) in enumerate(zip(q0, q1, strict=True)):
        adj.setdefault(ka, []).append(i)
        adj.setdefault(kb, []).append(i)
    used = np.zeros(len(f), dtype=bool)
    loops = []
    for i0 in range(len(f)):
        if used[i0]:
            continue
        used[i0] = True
        chain, start, cur, closed = [yz0[i0]], q0[i0], q1[i0], False
        while True:
            if cur == start:
                closed = True
                break
            nxt = [j for j in adj.get(cur, []) if not used[j]]
            if not nxt:
                break
            j = nxt[0]
            used[j] = True
            if q0[j] == cur:
                chain.append(yz0[j])
                cur = q1[j]
            else:
                chain.append(yz1[j])
                cur = q0[j]
        if closed and len(chain) >= 3:
            loops.append(np.array(chain))
    loops.sort(key=lambda lp: -abs(polygon_area(lp)))
    return loops


def true_section_areas(
    mesh: TriangleMesh,
    centreline,
    stations: ArrayLike,
    *,
    slab_width_m: float = 1.0,
    n_planes: int = 5,
) -> NDArray[np.float64]:
    """The as-built section area [m²] per station ``(S,)``: the mean over ``n_planes`` planes
    spread evenly across the slab ``station +- slab_width_m / 2`` of the largest loop's area
    (:func:`section_of_mesh`); ``nan`` where no plane cuts a closed loop."""
    out = []
    offs = (np.arange(n_planes) + 0.5) / n_planes - 0.5
    for s in np.asarray(stations, dtype=np.float64).ravel():
        areas = []
        for o in offs * slab_width_m:
            loops = section_of_mesh(mesh, centreline, float(s + o))
            if loops:
                areas.append(abs(polygon_area(loops[0])))
        out.append(float(np.mean(areas)) if areas else float("nan"))
    return np.asarray(out)
