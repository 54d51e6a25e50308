"""The analysis settings, in one place, with their defaults and why (issue 13: settings are
frozen and documented, not chosen per flight or per scan)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

__all__ = ["AnalysisConfig"]


@dataclass(frozen=True)
class AnalysisConfig:
    """Settings of :func:`~services.inspection.analysis.analyse.analyse_cloud` and its parts.

    Lengths in metres, angles in degrees.
    """

    # --- the robust lining surface (per angle bin, or per map cell) --------------------------
    n_bins: int = 360
    """Angle bins of a station's section (1 deg: ~5 cm of lining at 3 m radius)."""
    slab_half_width_m: float = 0.25
    """A station's section uses the points within this distance along the axis."""
    band_inside_m: float = 0.5
    """Points farther than this inside the design are never lining (vehicles, the drone's own
    path, catenary supports): they are dropped before the fit."""
    band_outside_m: float = 1.0
    """Points farther than this outside the design are not lining either (through-holes,
    cross-passages, stray returns)."""
    layer_halfwidth_m: float = 0.03
    """Half-thickness of the lining's point layer: ~3 sigma of a TLS/dense-cloud's range noise.
    Clutter closer to the lining than this cannot be told from it."""
    layer_support: float = 0.3
    """The lining is the *outermost* layer holding at least this fraction of the densest
    layer's points (and ``min_points``): cables, wires, ducts and rails lie inside it, sparse
    noise behind it has too little support."""
    min_points: int = 3
    """Fewest points for a bin or cell to count as measured."""
    spike_max_jump_m: float = 0.15
    """A section bin that differs from the median of its +-2 neighbours by more than this is an
    isolated object (a lamp, a sign), not lining: it becomes a gap."""

    # --- a station's area and shape ---------------------------------------------------------
    area_min_coverage: float = 0.90
    """A station's area is given only when this fraction of the design perimeter is measured
    (otherwise it is "not measured")..."""
    area_max_gap_deg: float = 15.0
    """...and no single gap is wider than this: the area closes the small gaps with chords
    between the measured ends (the design is never used)."""
    shape_min_coverage: float = 0.60
    """Axis offset and ovalisation (a harmonic fit) need this coverage and measured bins in all
    four quadrants."""

    # --- the deviation map ------------------------------------------------------------------
    map_cell_m: float | None = None
    """Map cell size along the axis and along the perimeter. ``None``: from the point density,
    ``map_points_per_cell`` per cell, clipped to ``[map_cell_min_m, map_cell_max_m]``."""
    map_points_per_cell: float = 8.0
    map_cell_min_m: float = 0.03
    map_cell_max_m: float = 0.25

    # --- anomalies --------------------------------------------------------------------------
    trend_order: int = 4
    """Per map row, the smooth as-built shape is a robust Fourier series in the angle up to
    this order (0: uniform, 1: axis offset, 2: ovalisation, ...); pockets are what is left."""
    trend_window_m: float = 5.0
    """...and along the tunnel, per map column, the running median of the rows' residuals over
    this length is trend too (a longitudinal line such as the floor-to-wall bend of a lining on
    a flat floor is not a pocket); pockets up to ~half of it long are kept. 0: off."""
    pocket_min_depth_m: float = 0.015
    """A pocket is reported when its depth (or height) reaches this: below the 20 mm spalling
    criterion so that 20 mm features are not lost to noise."""
    pocket_grow_fraction: float = 0.5
    """A pocket's extent: the connected cells deeper than this fraction of its depth ("size at
    half depth")."""
    pocket_min_size_m: float = 0.15
    """Pockets narrower than this in either direction are dropped as noise."""
    spall_min_depth_m: float = 0.020
    spall_min_size_m: float = 0.30
    """An outward pocket at least this deep and this wide (largest extent) is a spall."""
    zone_tolerance_m: float = 0.05
    """Over-break / under-break zones: where the lining is more than this outside / inside the
    design (a lining specification's tolerance)."""
    zone_min_area_m2: float = 0.25
    ovalisation_tol_m: float = 0.02
    """A station's ovalisation (largest minus smallest diameter) above this is reported."""
    axis_offset_tol_m: float = 0.05
    """A station's axis offset from the design above this is reported."""

    # --- change between surveys -------------------------------------------------------------
    chord_window_deg: float = 3.0
    """A chord's end is the mean deviation within +- this angle of the nominal point."""
    icp_max_points: int = 20000
    icp_iterations: int = 30
    icp_max_distance_m: float = 0.3

    def to_dict(self) -> dict:
        return asdict(self)

    def with_overrides(self, **kw) -> AnalysisConfig:
        """A copy with some settings changed; an unknown name raises ``KeyError`` naming it."""
        names = {f.name for f in fields(self)}
        for k in kw:
            if k not in names:
                raise KeyError(f"unknown analysis setting {k!r}")
        return replace(self, **kw)
