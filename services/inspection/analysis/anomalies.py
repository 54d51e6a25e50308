"""Anomalies on the deviation map: pockets, spalls, over-/under-break zones.

**Pockets** are local departures from the lining's own smooth shape:

1. the smooth as-built shape of each map row is a robust (trimmed) least-squares Fourier series
   in the angle, orders ``0..trend_order`` (uniform over/under-break, axis offset, ovalisation,
   ...), fitted to the row's measured cells; along the tunnel, the running median of what is
   left over ``trend_window_m`` (per column) is trend too: a longitudinal line the angular
   series cannot follow (the bend where a lining laid on a flat floor rises into the wall, a
   joint line) is not a pocket. The **residual** is the deviation minus both;
2. the cell noise ``sigma`` is 1.4826 MAD of all measured residuals;
3. candidate regions: 8-connected cells (the perimeter wraps round) with ``+-residual >=
   max(pocket_grow_fraction * pocket_min_depth_m, 3 sigma)``; a region is a pocket when its
   **depth** reaches ``pocket_min_depth_m``. Depth (height for inward pockets) = the mean
   residual of its cells within 90 % of its deepest cell (a flat-bottomed spall's floor, not
   its noisiest cell);
4. its **extent**: the region's cells at least ``pocket_grow_fraction`` of the depth deep
   ("size at half depth"): station range -> ``length_m``, perimeter range -> ``width_m``;
   pockets narrower than ``pocket_min_size_m`` in either direction are dropped (a real pocket
   spans more than one cell each way; a single sparse cell where a cable hid the lining does
   not);
5. kind: outward and ``>= spall_min_depth_m`` deep and ``>= spall_min_size_m`` across: a
   **spall** (spalling cavity); other outward pockets: **over-break pockets**; inward:
   **under-break pockets** (bulges, intrusions);
6. **confidence** in [0, 1]: ``fill * (1 - exp(-(depth / (3 sigma))^2 / 2))``, ``fill`` the
   measured fraction of the pocket's bounding box (gaps inside it lower it).

**Zones** are where the lining lies beyond the design's tolerance, whatever its shape: connected
cells with ``normal deviation >= +zone_tolerance_m`` (**over-break zone**) or ``<= -tol``
(**under-break zone**), at least ``zone_min_area_m2``; depth = the largest deviation.

Station-level findings (axis offset, ovalisation) come from the sections
(:mod:`.stations`) and are added by :func:`station_anomalies`.
"""

from __future__ import annotations

import enum
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from services.inspection.analysis.config import AnalysisConfig
from services.inspection.analysis.devmap import DeviationMap
from services.inspection.analysis.stations import StationSection

__all__ = ["Anomaly", "AnomalyKind", "Detection", "detect_anomalies", "station_anomalies"]

DEPTH_FRACTION = 0.9
"""A pocket's depth is the mean residual of its cells within this fraction of its deepest: the
floor of a flat-floored spall. At 0.8, cells straddling the rim of a 0.35 m spall (5 cells of
6 cm across) pulled the depth 6 mm short; the deepest cell alone is biased deep by the noise."""


class AnomalyKind(enum.StrEnum):
    SPALL = "spall"
    OVERBREAK_POCKET = "overbreak_pocket"
    UNDERBREAK_POCKET = "underbreak_pocket"
    OVERBREAK_ZONE = "overbreak_zone"
    UNDERBREAK_ZONE = "underbreak_zone"
    OVALISATION = "ovalisation"
    AXIS_OFFSET = "axis_offset"


@dataclass(frozen=True)
class Anomaly:
    """One finding. Station range [m], angle range [deg] (start to end counter-clockwise, may
    wrap through 0) and perimeter range [m] of its extent; ``length_m`` along the axis,
    ``width_m`` along the perimeter; ``depth_m`` + outward (a cavity's depth), - inward (a
    bulge's height); for station findings ``depth_m`` is the ovalisation or the offset."""

    kind: AnomalyKind
    station_start_m: float
    station_end_m: float
    angle_start_deg: float
    angle_end_deg: float
    arc_start_m: float
    arc_end_m: float
    length_m: float
    width_m: float
    depth_m: float
    area_m2: float
    n_points: int
    confidence: float

    @property
    def station_m(self) -> float:
        return 0.5 * (self.station_start_m + self.station_end_m)

    def to_dict(self) -> dict:
        d = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in self.__dict__.items()}
        d["kind"] = self.kind.value
        return d


@dataclass(frozen=True, eq=False)
class Detection:
    """The anomalies of a map, with the smooth trend and the residual ``(S, A)`` [m] and the
    cell noise ``sigma_m`` they were found against."""

    anomalies: tuple[Anomaly, ...]
    trend_m: NDArray[np.float64]
    residual_m: NDArray[np.float64]
    sigma_m: float


def _row_trend(theta: NDArray[np.float64], dev: NDArray[np.float64], order: int) -> NDArray:
    m = np.isfinite(dev)
    out = np.full(len(dev), np.nan)
    if m.sum() < 3:
        return out
    k = order
    quads = len(np.unique((theta[m] // (np.pi / 2)).astype(int)))
    while k > 0 and (m.sum() < 4 * (2 * k + 1) or quads < 4):
        k -= 1  # too few cells or a one-sided row: a lower order, down to a constant
    cols = [np.ones_like(theta)]
    for j in range(1, k + 1):
        cols += [np.cos(j * theta), np.sin(j * theta)]
    a = np.column_stack(cols)
    w = m.copy()
    for _ in range(4):
        x, *_ = np.linalg.lstsq(a[w], dev[w], rcond=None)
        res = dev - a @ x
        mad = 1.4826 * np.median(np.abs(res[w]))
        w = m & (np.abs(res) <= max(3.0 * mad, 0.003))
        if w.sum() < a.shape[1] + 2:
            w = m
            break
    out[:] = a @ x
    return out


def _column_trend(res: NDArray[np.float64], cell_m: float, window_m: float) -> NDArray:
    """Per column of ``res (S, A)``, its running median along the rows over ``window_m`` (nan
    gaps ignored, 0 where a window has nothing), from medians every quarter window
    interpolated linearly between (cost ~4 S A, not S A window)."""
    n = res.shape[0]
    w = max(3, round(window_m / cell_m))
    if n == 0:
        return np.zeros_like(res)
    step = max(1, w // 4)
    centres = np.arange(0, n, step)
    if centres[-1] != n - 1:
        centres = np.append(centres, n - 1)
    meds = np.zeros((len(centres), res.shape[1]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-gap window: nan, then 0
        for i, c in enumerate(centres):
            meds[i] = np.nanmedian(res[max(0, c - w // 2):min(n, c + w // 2 + 1)], axis=0)
    meds = np.nan_to_num(meds, nan=0.0)
    rows = np.arange(n)
    j = np.clip(np.searchsorted(centres, rows, side="right") - 1, 0, max(len(centres) - 2, 0))
    if len(centres) == 1:
        return np.repeat(meds, n, axis=0)
    a = ((rows - centres[j]) / (centres[j + 1] - centres[j]))[:, None]
    return (1.0 - a) * meds[j] + a * meds[j + 1]


def _label_wrapped(mask: NDArray[np.bool_]) -> tuple[NDArray[np.int64], int]:
    """8-connected labels of ``mask (S, A)`` with the columns wrapping round (the perimeter)."""
    lab, n = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return lab, 0
    parent = np.arange(n + 1)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    left, right = lab[:, 0], lab[:, -1]
    for r in range(lab.shape[0]):
        for dr in (-1, 0, 1):
            rr = r + dr
            if 0 <= rr < lab.shape[0] and left[r] and right[rr]:
                a, b = find(int(left[r])), find(int(right[rr]))
                if a != b:
                    parent[max(a, b)] = min(a, b)
    roots = np.array([find(i) for i in range(n + 1)])
    uniq, inv = np.unique(roots, return_inverse=True)
    return inv[lab], len(uniq) - 1


def _span(idx: NDArray[np.int64], n: int) -> tuple[int, int]:
    """Smallest circular index range ``(start, length)`` covering the indices ``idx``."""
    u = np.unique(idx)
    if len(u) == n:
        return 0, n
    gaps = np.diff(np.concatenate([u, [u[0] + n]]))
    k = int(np.argmax(gaps))
    start = int(u[(k + 1) % len(u)])
    return start, n - int(gaps[k]) + 1


def _extent(dmap: DeviationMap, rows: NDArray[np.int64], cols: NDArray[np.int64]) -> dict:
    n_cols = len(dmap.arc_m)
    r0, r1 = int(rows.min()), int(rows.max())
    c0, nc = _span(cols, n_cols)
    half = 0.5 * dmap.cell_m
    arc0 = (dmap.arc_m[c0] - 0.5 * dmap.arc_cell_m) % dmap.perimeter_m
    ang = dmap.angle_deg
    a_end = (c0 + nc - 1) % n_cols
    return {
        "station_start_m": float(dmap.stations_m[r0] - half),
        "station_end_m": float(dmap.stations_m[r1] + half),
        "angle_start_deg": float(ang[c0]), "angle_end_deg": float(ang[a_end]),
        "arc_start_m": float(arc0),
        "arc_end_m": float((arc0 + nc * dmap.arc_cell_m) % dmap.perimeter_m),
        "length_m": float((r1 - r0 + 1) * dmap.cell_m), "width_m": float(nc * dmap.arc_cell_m),
        "_box": (r0, r1, c0, nc),
    }


def _fill(dmap: DeviationMap, box: tuple[int, int, int, int]) -> float:
    r0, r1, c0, nc = box
    cols = (c0 + np.arange(nc)) % len(dmap.arc_m)
    return float(dmap.measured[r0:r1 + 1][:, cols].mean())


def detect_anomalies(dmap: DeviationMap, cfg: AnalysisConfig | None = None) -> Detection:
    """Pockets, spalls and zones of ``dmap`` (see the module docstring)."""
    cfg = cfg or AnalysisConfig()
    theta = np.deg2rad(dmap.angle_deg)
    dev = dmap.normal_dev_m
    trend = np.vstack([_row_trend(theta, row, cfg.trend_order) for row in dev]) if len(dev) \
        else np.zeros_like(dev)
    if cfg.trend_window_m > 0:
        trend = trend + _column_trend(dev - trend, dmap.cell_m, cfg.trend_window_m)
    res = dev - trend
    meas = np.isfinite(res)
    sigma = float(1.4826 * np.median(np.abs(res[meas]))) if meas.any() else float("nan")
    cell_area = dmap.cell_m * dmap.arc_cell_m
    found: list[Anomaly] = []
    if meas.any():
        low = max(cfg.pocket_grow_fraction * cfg.pocket_min_depth_m, 3.0 * sigma)
        for sign in (+1.0, -1.0):
            v = np.where(meas, sign * res, -np.inf)
            lab, n = _label_wrapped(v >= low)
            for k in range(1, n + 1):
                rr, cc = np.nonzero(lab == k)
                vals = v[rr, cc]
                top = vals.max()
                depth = float(vals[vals >= DEPTH_FRACTION * top].mean())
                if depth < cfg.pocket_min_depth_m:
                    continue
                core = vals >= cfg.pocket_grow_fraction * depth
                ext = _extent(dmap, rr[core], cc[core])
                if min(ext["length_m"], ext["width_m"]) < cfg.pocket_min_size_m:
                    continue
                across = max(ext["length_m"], ext["width_m"])
                if sign < 0:
                    kind = AnomalyKind.UNDERBREAK_POCKET
                elif depth >= cfg.spall_min_depth_m and across >= cfg.spall_min_size_m:
                    kind = AnomalyKind.SPALL
                else:
                    kind = AnomalyKind.OVERBREAK_POCKET
                box = ext.pop("_box")
                conf = _fill(dmap, box) * (1.0 - np.exp(-0.5 * (depth / (3.0 * sigma)) ** 2))
                found.append(Anomaly(
                    kind=kind, **ext, depth_m=sign * depth,
                    area_m2=float(core.sum() * cell_area),
                    n_points=int(dmap.count[rr[core], cc[core]].sum()),
                    confidence=float(np.clip(conf, 0.0, 1.0))))
        for sign, kind in ((+1.0, AnomalyKind.OVERBREAK_ZONE), (-1.0, AnomalyKind.UNDERBREAK_ZONE)):
            v = np.where(np.isfinite(dev), sign * dev, -np.inf)
            lab, n = _label_wrapped(v >= cfg.zone_tolerance_m)
            for k in range(1, n + 1):
                rr, cc = np.nonzero(lab == k)
                area = len(rr) * cell_area
                if area < cfg.zone_min_area_m2:
                    continue
                ext = _extent(dmap, rr, cc)
                box = ext.pop("_box")
                found.append(Anomaly(
                    kind=kind, **ext, depth_m=float(sign * v[rr, cc].max()), area_m2=float(area),
                    n_points=int(dmap.count[rr, cc].sum()),
                    confidence=float(_fill(dmap, box))))
    found.sort(key=lambda a: (a.station_start_m, a.angle_start_deg))
    return Detection(tuple(found), trend, res, sigma)


def station_anomalies(sections: Sequence[StationSection],
                      cfg: AnalysisConfig | None = None) -> list[Anomaly]:
    """Axis offsets and ovalisations of the stations beyond ``axis_offset_tol_m`` and
    ``ovalisation_tol_m``; confidence ``1 - exp(-(value / (3 sigma))^2 / 2)`` from the fit's
    own uncertainty."""
    cfg = cfg or AnalysisConfig()
    out = []
    for sec in sections:
        sh = sec.shape
        if sh is None:
            continue
        for kind, value, tol, sig, ang in (
            (AnomalyKind.AXIS_OFFSET, sh.offset_m, cfg.axis_offset_tol_m, sh.sigma_offset_m,
             float(np.rad2deg(np.arctan2(sh.offset_z_m, sh.offset_y_m)) % 360.0)),
            (AnomalyKind.OVALISATION, sh.ovalisation_m, cfg.ovalisation_tol_m,
             sh.sigma_ovalisation_m, sh.ovalisation_axis_deg),
        ):
            if value <= tol:
                continue
            conf = 1.0 - np.exp(-0.5 * (value / max(3.0 * sig, 1e-9)) ** 2)
            half = cfg.slab_half_width_m
            out.append(Anomaly(
                kind=kind, station_start_m=sec.station_m - half, station_end_m=sec.station_m + half,
                angle_start_deg=ang, angle_end_deg=ang, arc_start_m=float("nan"),
                arc_end_m=float("nan"), length_m=2 * half, width_m=float("nan"), depth_m=value,
                area_m2=float("nan"), n_points=sec.n_points, confidence=float(conf)))
    return out
