"""Cross-sections of a measured point cloud against the design profile (paper Fig. 22).

Pure geometry (no bus, no clock). Input: a point cloud in the world frame (reconstruction or
LiDAR), the tunnel centreline (:class:`domain.design.Centreline`) and the design profile(s).
The settings are frozen in :class:`SectionSettings` (one place, documented defaults; the
report records them), not chosen per flight.

The design locates the section (its frame, its centroid as the centre of the angular bins, its
perimeter as the ruler of coverage) and is what the measured section is compared with; it is
**never** part of a measurement: no radius, area or deviation figure contains a design point.

Method, per station ``s_k`` (every ``station_spacing_m``):

1. **Slab**: the points with ``|s - s_k| < slab_width_m / 2``, stations and section coordinates
   ``(y, z)`` from ``centreline.world_to_section`` (``y`` left, ``z`` up, origin at the road
   centre). A constant section is assumed across the slab.
2. **Angular binning** around the *design* area centroid ``c``: angle
   ``theta = atan2(z - c_z, y - c_y)`` (0 deg = left, 90 deg = crown, 180 deg = right,
   270 deg = road), radius ``r = |(y, z) - c|``, ``n_bins`` equal bins (1 deg).
   The design profiles of road tunnels are star-shaped about their centroid, so each bin holds
   one stretch of lining.
3. **Robust radius per bin**: median ``r``; points farther than ``max(mad_k * 1.4826 MAD,
   min_tol_m)`` from it are rejected and the median recomputed; bins with fewer than
   ``min_points`` points are empty. A bin whose radius jumps more than ``max_jump_m`` from the
   median of its ``±jump_window`` neighbours (an isolated spike: a cable, a lamp, a stray
   point) is rejected too.
4. **Coverage**: the fraction of the design perimeter whose bins hold a measured radius (the
   design boundary, sampled every ~1 cm, is binned the same way; the floor counts), overall and
   per sector (:data:`SECTORS`: crown, walls, floor).
5. **Gaps**: every run of unmeasured bins of at least ``gap_min_deg`` is a gap, reported as its
   angle range and its length along the design perimeter [m]. For the polygon, unmeasured bins
   take the radius interpolated in angle between the measured bins on either side (the
   lining's own shape, never the design's).
6. **The gate**: the area is given only when ``coverage >= min_coverage`` and no gap is longer
   than ``max_gap_m`` (:attr:`SectionMeasurement.area_measured`); otherwise the station is
   *not measured* (area ``nan``, the reason in :attr:`SectionMeasurement.not_measured_reason`).
   Within the gate the interpolated part is at most ``1 - min_coverage`` of the perimeter.
7. **Measured profile**: the polygon ``c + r_b (cos theta_b, sin theta_b)`` over bin centres;
   area by the shoelace formula; ``area_vs_design_pct = 100 (A - A_design) / A_design`` (the
   finding: how the built section differs from its design).
8. **Deviation** from the design per measured bin, signed normal distance of the measured vertex
   from the design boundary: **+ = overbreak** (outside the design), **- = underbreak**
   (inside); plus the radial difference ``r_b - r_design(theta_b)``. Statistics over measured
   bins only: mean, std, RMS, min, max, p95 of ``|dev|``, the angles of the largest
   over/underbreak.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from domain.profiles import Profile, polygon_area, ray_hits, resample_closed

__all__ = [
    "SECTORS",
    "SectionGap",
    "SectionMeasurement",
    "SectionSettings",
    "design_radius",
    "measure_section",
    "measure_sections",
    "sections_summary",
    "settings_from_file",
]

SECTORS: Mapping[str, tuple[float, float]] = {
    "left_wall": (-45.0, 45.0),
    "crown": (45.0, 135.0),
    "right_wall": (135.0, 225.0),
    "floor": (225.0, 315.0),
}
"""Named sectors of the perimeter, angle ranges [deg] about the design centroid (0 = left,
90 = crown); coverage is given per sector."""


@dataclass(frozen=True)
class SectionSettings:
    """The cross-section measurement's settings (frozen; the defaults are the measurement's,
    recorded in the report as ``measurement_settings``). Lengths [m], angles [deg].

    ``station_spacing_m`` (5): a station every 5 m (the paper's Fig. 22 spacing).
    ``slab_width_m`` (1.0): the slab of points about each station; at the dense cloud's 5 cm
    voxels this is ~20 points per 1-degree bin, enough for a robust median; the lining is
    smooth over 1 m (the as-built deviations vary over metres), and a wider slab would average
    over the pockets the report should show.
    ``n_bins`` (360): 1-degree bins (~5-10 cm of lining at 3-7 m from the centroid).
    ``min_points`` (3), ``mad_k`` (3), ``min_tol_m`` (0.03): a bin's robust median (3-sigma
    MAD rejection, never tighter than 3 cm, the dense cloud's noise).
    ``max_jump_m`` (0.5), ``jump_window`` (2): an isolated spike (a cable, a lamp) is dropped.
    ``gap_min_deg`` (2): unmeasured runs this long or longer are reported as gaps (a single
    empty 1-degree bin in a sparse cloud is not).
    ``min_coverage`` (0.95): the gate: a station's area is given only when at least 95 % of
    the design perimeter is measured (the inspection goal), so at most 5 % of its polygon is
    interpolated between measured neighbours.
    ``max_gap_m`` (1.0): ... and no single gap is longer than 1 m of perimeter (an
    interpolated chord of 1 m on an arch of >= 5 m radius misses < 2.5 cm of sagitta).
    """

    station_spacing_m: float = 5.0
    slab_width_m: float = 1.0
    n_bins: int = 360
    min_points: int = 3
    mad_k: float = 3.0
    min_tol_m: float = 0.03
    max_jump_m: float = 0.5
    jump_window: int = 2
    gap_min_deg: float = 2.0
    min_coverage: float = 0.95
    max_gap_m: float = 1.0

    def __post_init__(self) -> None:
        if self.station_spacing_m <= 0 or self.slab_width_m <= 0:
            raise ValueError("SectionSettings: station_spacing_m and slab_width_m must be > 0")
        if not 0.0 <= self.min_coverage <= 1.0:
            raise ValueError(f"SectionSettings: min_coverage must be within 0..1, got "
                             f"{self.min_coverage}")
        if self.n_bins < 8 or self.min_points < 1 or self.max_gap_m < 0:
            raise ValueError("SectionSettings: n_bins >= 8, min_points >= 1, max_gap_m >= 0")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], source: str = "settings") -> SectionSettings:
        """From a mapping (a TOML table); an unknown key names the key and ``source``."""
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(values) - names)
        if bad:
            raise ValueError(f"{source}: unknown section setting(s) {', '.join(bad)} "
                             f"(known: {', '.join(sorted(names))})")
        return cls(**dict(values))


def settings_from_file(path: str | Path) -> SectionSettings:
    """The ``[sections]`` table of a TOML file (keys of :class:`SectionSettings`; the rest
    keep their defaults). A missing file, bad TOML, a missing table or an unknown key raises
    ``ValueError`` naming the file (and the key)."""
    import tomllib

    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise ValueError(f"{p}: cannot read the settings file ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{p}: not valid TOML ({exc})") from None
    table = data.get("sections")
    if not isinstance(table, dict):
        raise ValueError(f"{p}: no [sections] table")
    try:
        return SectionSettings.from_mapping(table, f"{p} [sections]")
    except TypeError as exc:
        raise ValueError(f"{p} [sections]: {exc}") from None


def design_radius(profile: Profile, centre: ArrayLike, angles: ArrayLike) -> NDArray[np.float64]:
    """Distance [m] from ``centre (2,)`` to the profile boundary along rays at ``angles`` [rad]
    (nearest crossing; ``nan`` where a ray misses): :func:`domain.profiles.ray_hits`."""
    return ray_hits(profile, centre, angles)[0]


@dataclass(frozen=True)
class SectionGap:
    """An unmeasured sector: from ``start_deg`` to ``end_deg`` (counter-clockwise, may wrap
    through 0) about the design centroid, ``length_m`` of design perimeter."""

    start_deg: float
    end_deg: float
    length_m: float

    def to_dict(self) -> dict[str, float]:
        return {"start_deg": round(self.start_deg, 1), "end_deg": round(self.end_deg, 1),
                "length_m": round(self.length_m, 3)}


@dataclass
class SectionMeasurement:
    """One measured cross-section (see the module docstring). Angles in degrees ``[0, 360)``
    about ``centre`` (0 = left, 90 = crown, 180 = right, 270 = road)."""

    station: float
    n_points: int
    centre: NDArray[np.float64]
    angles_deg: NDArray[np.float64]
    radius: NDArray[np.float64]
    """Measured radius per bin [m], ``nan`` where not measured."""
    radius_filled: NDArray[np.float64]
    """Per bin [m]: measured, or interpolated between measured bins (never the design's);
    ``nan`` everywhere when nothing was measured."""
    measured: NDArray[np.bool_]
    design_radius: NDArray[np.float64]
    deviation: NDArray[np.float64]
    """Signed normal deviation per bin [m], + overbreak; ``nan`` where not measured."""
    radial_deviation: NDArray[np.float64]
    polygon: NDArray[np.float64]
    """Profile ``(B, 2)`` (y, z) [m] of :attr:`radius_filled`."""
    area: float
    """Area of the measured profile [m²]; ``nan`` when the station fails the gate."""
    design_area: float
    coverage: float
    coverage_by_sector: dict[str, float]
    gaps: list[SectionGap]
    area_measured: bool
    not_measured_reason: str | None
    settings: SectionSettings
    stats: dict = field(default_factory=dict)

    @property
    def complete(self) -> bool:
        """No gap (unmeasured run of ``gap_min_deg`` or more)."""
        return not self.gaps

    @property
    def gaps_deg(self) -> list[tuple[float, float]]:
        return [(g.start_deg, g.end_deg) for g in self.gaps]

    @property
    def longest_gap_m(self) -> float:
        return max((g.length_m for g in self.gaps), default=0.0)

    @property
    def area_vs_design_pct(self) -> float:
        """``100 (A - A_design) / A_design`` [%] (``nan`` when not measured)."""
        return 100.0 * (self.area - self.design_area) / self.design_area

    def to_dict(self) -> dict:
        """The station's report row (measurement only; the evaluation adds its keys)."""

        def r(v: float, n: int = 4) -> float | None:
            return round(float(v), n) if np.isfinite(v) else None

        return {
            "station_m": round(self.station, 3),
            "n_points": self.n_points,
            "measured": self.area_measured,
            "not_measured_reason": self.not_measured_reason,
            "area_m2": r(self.area),
            "design_area_m2": round(self.design_area, 4),
            "area_vs_design_pct": r(self.area_vs_design_pct),
            "coverage": round(self.coverage, 4),
            "coverage_by_sector": {k: round(v, 4) for k, v in self.coverage_by_sector.items()},
            "complete": self.complete,
            "gaps": [g.to_dict() for g in self.gaps],
            "longest_gap_m": round(self.longest_gap_m, 3),
            "deviation_vs_design_m": {k: round(v, 4) for k, v in self.stats.items()},
        }


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Circular runs of ``True``: (start, length) with start in [0, B)."""
    b = len(mask)
    if mask.all():
        return [(0, b)]
    if not mask.any():
        return []
    # rotate so that index 0 is False
    off = int(np.flatnonzero(~mask)[0])
    m = np.roll(mask, -off)
    out = []
    i = 0
    while i < b:
        if m[i]:
            j = i
            while j < b and m[j]:
                j += 1
            out.append(((i + off) % b, j - i))
            i = j
        else:
            i += 1
    return out


def _circ_interp(vals: NDArray[np.float64], known: NDArray[np.bool_]) -> NDArray[np.float64]:
    b = len(vals)
    idx = np.flatnonzero(known)
    x = np.concatenate([idx - b, idx, idx + b]).astype(np.float64)
    y = np.tile(vals[idx], 3)
    return np.interp(np.arange(b, dtype=np.float64), x, y)


def _sector_mask(centres_deg: NDArray[np.float64], lo: float, hi: float) -> NDArray[np.bool_]:
    a = np.mod(centres_deg - lo, 360.0)
    return a < (hi - lo)


def measure_section(
    yz: ArrayLike,
    design: Profile,
    *,
    station: float = 0.0,
    settings: SectionSettings | None = None,
) -> SectionMeasurement:
    """Measure one cross-section from section points ``yz (N, 2)`` [m] against ``design``
    with ``settings`` (default :class:`SectionSettings`)."""
    cfg = settings or SectionSettings()
    n_bins = cfg.n_bins
    q = np.asarray(yz, dtype=np.float64).reshape(-1, 2)
    q = q[np.all(np.isfinite(q), axis=1)]
    c = design.centroid
    width = 2 * np.pi / n_bins
    centres = (np.arange(n_bins) + 0.5) * width
    centres_deg = np.rad2deg(centres)
    r_des = design_radius(design, c, centres)

    rel = q - c
    th = np.mod(np.arctan2(rel[:, 1], rel[:, 0]), 2 * np.pi)
    r = np.hypot(rel[:, 0], rel[:, 1])
    b = np.minimum((th / width).astype(np.int64), n_bins - 1)
    order = np.argsort(b, kind="stable")
    bounds = np.searchsorted(b[order], np.arange(n_bins + 1))
    radius = np.full(n_bins, np.nan)
    for k in range(n_bins):
        rr = r[order[bounds[k] : bounds[k + 1]]]
        if len(rr) < cfg.min_points:
            continue
        med = np.median(rr)
        tol = max(cfg.mad_k * 1.4826 * np.median(np.abs(rr - med)), cfg.min_tol_m)
        keep = rr[np.abs(rr - med) <= tol]
        if len(keep) >= cfg.min_points:
            radius[k] = np.median(keep)
    measured = np.isfinite(radius)
    # isolated spikes against the neighbours' median
    jw = cfg.jump_window
    if cfg.max_jump_m is not None and measured.sum() > 2 * jw:
        offs = [o for o in range(-jw, jw + 1) if o != 0]
        neigh = np.stack([np.roll(radius, -o) for o in offs])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN neighbourhoods
            nmed = np.nanmedian(neigh, axis=0)
        spike = measured & np.isfinite(nmed) & (np.abs(radius - nmed) > cfg.max_jump_m)
        radius[spike] = np.nan
        measured = np.isfinite(radius)

    # perimeter weight of each bin (design boundary sampled ~1 cm): the ruler of coverage
    dense = resample_closed(design.points, 0.01)
    seg = np.linalg.norm(np.roll(dense, -1, axis=0) - dense, axis=1)
    mid = 0.5 * (dense + np.roll(dense, -1, axis=0)) - c
    bd = np.minimum(
        (np.mod(np.arctan2(mid[:, 1], mid[:, 0]), 2 * np.pi) / width).astype(np.int64), n_bins - 1
    )
    w = np.bincount(bd, weights=seg, minlength=n_bins)
    coverage = float(w[measured].sum() / w.sum())
    by_sector = {}
    for name, (lo, hi) in SECTORS.items():
        sm = _sector_mask(centres_deg, lo, hi)
        by_sector[name] = float(w[sm & measured].sum() / w[sm].sum()) if w[sm].sum() > 0 else 1.0

    deg = np.rad2deg(width)
    gaps: list[SectionGap] = []
    min_gap_bins = max(1, int(np.ceil(cfg.gap_min_deg / deg - 1e-9)))
    for start, length in _runs(~measured):
        if length >= min_gap_bins:
            ii = (start + np.arange(length)) % n_bins
            gaps.append(SectionGap(start * deg, ((start + length) % n_bins) * deg,
                                   float(w[ii].sum())))
    reason = None
    if not measured.any():
        filled = np.full(n_bins, np.nan)
        poly = np.full((n_bins, 2), np.nan)
        reason = "no point measured"
    else:
        # the unmeasured bins between measured ones: the lining's own radius, interpolated
        filled = np.where(measured, radius, _circ_interp(radius, measured))
        poly = c + filled[:, None] * np.column_stack([np.cos(centres), np.sin(centres)])
        longest = max((g.length_m for g in gaps), default=0.0)
        if coverage < cfg.min_coverage:
            reason = (f"coverage {coverage:.1%} below the gate {cfg.min_coverage:.0%}")
        elif longest > cfg.max_gap_m:
            reason = f"a gap of {longest:.2f} m, longer than {cfg.max_gap_m:g} m"
    ok = reason is None
    area = polygon_area(poly) if ok else float("nan")

    dev = np.full(n_bins, np.nan)
    if measured.any():
        dev[measured] = -design.signed_distance(poly[measured])
    rad_dev = np.where(measured, radius - r_des, np.nan)
    stats: dict = {}
    if measured.any():
        d = dev[measured]
        ang = centres_deg[measured]
        stats = {
            "mean": float(d.mean()),
            "std": float(d.std()),
            "rms": float(np.sqrt(np.mean(d**2))),
            "min": float(d.min()),
            "max": float(d.max()),
            "p95_abs": float(np.percentile(np.abs(d), 95)),
            "max_overbreak_angle_deg": float(ang[np.argmax(d)]),
            "max_underbreak_angle_deg": float(ang[np.argmin(d)]),
        }
    return SectionMeasurement(
        station=float(station),
        n_points=len(q),
        centre=c,
        angles_deg=centres_deg,
        radius=radius,
        radius_filled=filled,
        measured=measured,
        design_radius=r_des,
        deviation=dev,
        radial_deviation=rad_dev,
        polygon=poly,
        area=float(area),
        design_area=design.area,
        coverage=coverage,
        coverage_by_sector=by_sector,
        gaps=gaps,
        area_measured=ok,
        not_measured_reason=reason,
        settings=cfg,
        stats=stats,
    )


def _design_fn(design) -> Callable[[float], Profile]:
    if isinstance(design, Profile):
        return lambda s: design
    if hasattr(design, "profile_at"):  # Tunnel
        return design.profile_at
    if hasattr(design, "at"):  # ProfileTable
        return design.at
    if callable(design):
        return design
    raise TypeError(f"cannot get design profiles from {type(design).__name__}")


def measure_sections(
    points_w: ArrayLike,
    centreline,
    design,
    *,
    settings: SectionSettings | None = None,
    stations: ArrayLike | None = None,
) -> list[SectionMeasurement]:
    """Cross-sections of a world point cloud ``(N, 3)`` at ``stations`` (default every
    ``settings.station_spacing_m``, multiples of it, over the cloud's station range).

    ``centreline``: a :class:`~domain.design.Centreline` (or a ``TunnelDesign``, whose centreline
    and design profiles are then used when ``design`` is ``None``); ``design``: a
    :class:`Profile`, a ``ProfileTable``, a ``Tunnel`` or ``s -> Profile``.
    """
    cfg = settings or SectionSettings()
    if hasattr(centreline, "centreline"):
        tunnel = centreline
        centreline = tunnel.centreline
        design = tunnel if design is None else design
    prof = _design_fn(design)
    half_width = 0.5 * cfg.slab_width_m
    spacing = cfg.station_spacing_m
    pts = np.asarray(points_w, dtype=np.float64).reshape(-1, 3)
    s, yz = centreline.world_to_section(pts)
    if stations is None:
        if len(s) == 0:
            return []
        k0 = np.ceil((s.min() + half_width) / spacing - 1e-9)
        k1 = np.floor((s.max() - half_width) / spacing + 1e-9)
        stations = np.arange(k0, k1 + 1) * spacing
    order = np.argsort(s)
    ss = s[order]
    out = []
    for sk in np.asarray(stations, dtype=np.float64).ravel():
        lo, hi = np.searchsorted(ss, [sk - half_width, sk + half_width])
        sel = order[lo:hi]
        out.append(measure_section(yz[sel], prof(float(sk)), station=float(sk), settings=cfg))
    return out


def sections_summary(sections: Sequence[SectionMeasurement]) -> dict:
    """Aggregate over stations: per-station rows, how many passed the gate, the median / max
    |area vs design| over those, and the coverage (mean, min)."""
    rows = [m.to_dict() for m in sections]
    ok = [m for m in sections if m.area_measured]
    dev = np.array([m.area_vs_design_pct for m in ok])
    cov = np.array([m.coverage for m in sections])
    return {
        "n_sections": len(sections),
        "n_measured": len(ok),
        "area_vs_design_pct_median_abs": float(np.median(np.abs(dev))) if len(dev) else None,
        "area_vs_design_pct_max_abs": float(np.abs(dev).max()) if len(dev) else None,
        "coverage_mean": float(cov.mean()) if len(cov) else None,
        "coverage_min": float(cov.min()) if len(cov) else None,
        "n_incomplete": int(sum(not m.complete for m in sections)),
        "sections": rows,
    }
