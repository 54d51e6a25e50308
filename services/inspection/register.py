"""Similarity registration of a point cloud onto another (pure geometry, no bus, no clock).

Used to put the photogrammetric surface on the LiDAR's metric scale: the SfM model is metric
only through the position priors, so an along-track error of a few centimetres in the estimate
over a few tens of metres is a scale error of ~0.1 %, which is ~0.2 % of cross-section area.
The LiDAR measures ranges directly (centimetre noise, no scale drift), so a similarity fit of
the photogrammetric cloud to the LiDAR cloud corrects the scale (and any small rigid offset)
while every point measured stays a photogrammetric one.

Method: point-to-plane ICP with a similarity transform ``x' = s R (x - c) + c + t`` about the
source centroid ``c``. Target normals from PCA of the ``k`` nearest target points. Each iteration
matches every (sub-sampled) source point to its nearest target point within ``max_dist_m``,
keeps the ``trim`` fraction of smallest point-to-plane residuals, and solves the linearised
7-parameter least-squares problem (rotation vector, translation, scale change) for the update.
A tunnel is a long, nearly uniform tube: sliding along its axis is nearly unobservable (and
irrelevant for cross-sections), the cross-section fixes the scale and the roll.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from messages.rotation import quat_from_rotvec, quat_to_matrix

__all__ = ["Similarity", "estimate_normals", "register_similarity"]


@dataclass(frozen=True)
class Similarity:
    """``x' = scale * R (x - centre) + centre + t`` [m]; fit statistics of the last iteration."""

    scale: float
    rotation: NDArray[np.float64]
    translation_m: NDArray[np.float64]
    centre_m: NDArray[np.float64]
    rms_m: float
    """Point-to-plane RMS of the kept pairs [m]."""
    pairs: int
    iterations: int
    converged: bool

    def apply(self, points: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(points, dtype=np.float64)
        return self.scale * (x - self.centre_m) @ self.rotation.T + self.centre_m + \
            self.translation_m

    @property
    def rotation_deg(self) -> float:
        c = (float(np.trace(self.rotation)) - 1.0) / 2.0
        return math.degrees(math.acos(max(-1.0, min(1.0, c))))

    def to_dict(self) -> dict:
        return {"scale": round(self.scale, 6), "scale_change_pct": round(100 * (self.scale - 1), 4),
                "rotation_deg": round(self.rotation_deg, 4),
                "translation_m": [round(float(v), 4) for v in self.translation_m],
                "rms_m": round(self.rms_m, 4), "pairs": self.pairs,
                "iterations": self.iterations, "converged": self.converged}


def estimate_normals(points: ArrayLike, k: int = 12) -> NDArray[np.float64]:
    """Unit normals ``(N, 3)`` by PCA of each point's ``k`` nearest neighbours (sign arbitrary;
    point-to-plane residuals do not care)."""
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    _, idx = cKDTree(p).query(p, k=min(k, len(p)))
    nb = p[idx]  # (N, k, 3)
    d = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", d, d)
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0]


def register_similarity(
    source: ArrayLike,
    target: ArrayLike,
    *,
    max_dist_m: float = 0.3,
    trim: float = 0.9,
    max_iter: int = 30,
    sample: int = 200_000,
    tol: float = 1e-7,
    seed: int = 0,
) -> Similarity:
    """Similarity that maps ``source (N, 3)`` onto ``target (M, 3)`` (both [m], roughly aligned
    already: within ``max_dist_m``). Raises ValueError with fewer than 100 usable pairs."""
    from scipy.spatial import cKDTree

    src = np.asarray(source, dtype=np.float64).reshape(-1, 3)
    tgt = np.asarray(target, dtype=np.float64).reshape(-1, 3)
    src = src[np.all(np.isfinite(src), axis=1)]
    tgt = tgt[np.all(np.isfinite(tgt), axis=1)]
    if len(src) < 100 or len(tgt) < 100:
        raise ValueError(f"too few points to register ({len(src)} source, {len(tgt)} target)")
    rng = np.random.default_rng(seed)
    if len(src) > sample:
        src = src[rng.choice(len(src), sample, replace=False)]
    normals = estimate_normals(tgt)
    tree = cKDTree(tgt)
    c = src.mean(axis=0)
    s, r, t = 1.0, np.eye(3), np.zeros(3)
    rms, pairs, converged, iterations = math.nan, 0, False, 0
    for iterations in range(1, max_iter + 1):  # noqa: B007 - reported after the loop
        x = s * (src - c) @ r.T + c + t
        d, j = tree.query(x, distance_upper_bound=max_dist_m)
        ok = np.isfinite(d)
        if ok.sum() < 100:
            raise ValueError(f"only {int(ok.sum())} point pairs within {max_dist_m} m: "
                             "the clouds are not roughly aligned")
        xs, q, n = x[ok], tgt[j[ok]], normals[j[ok]]
        res = np.einsum("ij,ij->i", xs - q, n)
        keep = np.abs(res) <= np.quantile(np.abs(res), trim)
        xs, n, res = xs[keep], n[keep], res[keep]
        u = xs - c  # about the centroid: scale and rotation do not move it
        # residual after a small update (w, dt, ds): res + n.(w x u) + n.dt + ds n.u
        a = np.column_stack([np.cross(u, n), n, np.einsum("ij,ij->i", n, u)])
        sol, *_ = np.linalg.lstsq(a, -res, rcond=None)
        w, dt, ds = sol[:3], sol[3:6], float(sol[6])
        dr = quat_to_matrix(quat_from_rotvec(w))
        # compose: x'' = (1 + ds) dR (x' - c) + c + dt
        s, r, t = s * (1.0 + ds), dr @ r, (1.0 + ds) * dr @ t + dt
        rms, pairs = float(np.sqrt(np.mean(res**2))), len(res)
        if float(np.linalg.norm(sol)) < tol:
            converged = True
            break
    return Similarity(s, r, t, c, rms, pairs, iterations, converged)
