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

Convergence: the fit has converged when one iteration's update is below ``tol_scale`` in scale,
``tol_rot_rad`` in rotation and ``tol_m`` in translation (each settled well below what a
cross-section can see: 1e-5 of scale is 0.002 % of area); otherwise it stops after
``max_iter`` with ``converged = False`` and :attr:`Similarity.last_step_scale` says how far from
settled it was. The axial translation is not held to ``tol_m`` (the tube slides freely along
its axis and nothing measured depends on it).

Scale uncertainty (:attr:`Similarity.scale_sigma`): at the final transform the kept pairs are
split into ``n_blocks`` blocks along the cloud's main axis and the same 7-parameter update is
solved on each block alone; the standard error of the fitted scale is ``std(block scales) /
sqrt(n_blocks)``. Neighbouring points of a dense cloud are not independent, so the formal
least-squares error would be far too small; whole blocks of tunnel are closer to independent.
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
    last_step_scale: float = math.nan
    """Relative scale change of the last iteration (``ds``)."""
    scale_sigma: float = math.nan
    """Standard error of :attr:`scale` (relative, see the module docstring); ``nan`` when the
    blocks could not be fitted."""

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
                "iterations": self.iterations, "converged": self.converged,
                "last_step_scale_pct": _pct(self.last_step_scale),
                "scale_sigma_pct": _pct(self.scale_sigma)}


def _pct(v: float) -> float | None:
    return round(100.0 * float(v), 5) if math.isfinite(v) else None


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
    max_iter: int = 60,
    sample: int = 200_000,
    tol_scale: float = 1e-5,
    tol_rot_rad: float = 1e-5,
    tol_m: float = 1e-4,
    n_blocks: int = 6,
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
    # the cloud's main (tunnel) axis: the axial translation is free
    _, _, vt = np.linalg.svd(src - c, full_matrices=False)
    axis = vt[0]
    s, r, t = 1.0, np.eye(3), np.zeros(3)
    rms, pairs, converged, iterations, ds = math.nan, 0, False, 0, math.nan
    a = res = u = np.zeros((0, 7))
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
        dt_cross = dt - (dt @ axis) * axis
        if (abs(ds) < tol_scale and float(np.linalg.norm(w)) < tol_rot_rad
                and float(np.linalg.norm(dt_cross)) < tol_m):
            converged = True
            break
    return Similarity(s, r, t, c, rms, pairs, iterations, converged, last_step_scale=ds,
                      scale_sigma=_block_scale_sigma(a, res, u @ axis, n_blocks))


def _block_scale_sigma(a: NDArray[np.float64], res: NDArray[np.float64],
                       along: NDArray[np.float64], n_blocks: int) -> float:
    """Standard error of the scale from the update solved on ``n_blocks`` along-track blocks
    of the last iteration's pairs (rows of ``a``, residuals ``res``, positions ``along``)."""
    if n_blocks < 2 or len(res) < 100 * n_blocks:
        return math.nan
    edges = np.quantile(along, np.linspace(0.0, 1.0, n_blocks + 1))
    which = np.clip(np.searchsorted(edges, along, side="right") - 1, 0, n_blocks - 1)
    scales = []
    for b in range(n_blocks):
        m = which == b
        if m.sum() < 100:
            continue
        sol, *_ = np.linalg.lstsq(a[m], -res[m], rcond=None)
        scales.append(float(sol[6]))
    if len(scales) < 2:
        return math.nan
    return float(np.std(scales, ddof=1) / math.sqrt(len(scales)))
