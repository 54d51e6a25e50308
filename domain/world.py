"""Which tunnel: the ``[world]`` section of a profile, shared by every service that needs it.

A :class:`WorldSpec` names a tunnel once for the whole stack. The simulator builds its world
(the mesh it renders and ray-casts) from it (:func:`sim.worlds.spec.build_world`); onboard
services get only its **design** (:func:`design_for`): the built-in parametric highway design,
a tunnel family's (:mod:`domain.families`), or a design read from its files (centreline, and
optionally design profiles). The simulator's mine drift and a bare mesh have no design (their
walls are the as-built truth), so :func:`design_for` gives ``None`` for them. The simulator
builds every built-in world **as built** around its design (``as_built = true``, the default:
:mod:`sim.worlds.asbuilt`); the design stays nominal either way.

No length limit here: the simulator checks its own mesh limits when it builds a world.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path

from domain.design import TunnelDesign, highway_design, read_design
from domain.families import family_design
from domain.paths import ExistingFile

__all__ = ["FAMILY_KINDS", "InjectedAnomaly", "WorldKind", "WorldSpec", "design_for"]


class WorldKind(enum.StrEnum):
    HIGHWAY = "highway"
    """The paper's road tunnel: 70.72 m² arched section, optional curve and grade."""
    MINE = "mine"
    """An irregular mine drift like the paper's Edgar-mine segment (simulator only, no design)."""
    FILE = "file"
    """A tunnel from files: the as-built mesh (OBJ/PLY, for the simulator) and/or the design
    (``centreline_path``, optionally ``profile_path``)."""
    METRO = "metro"
    """Circular TBM bore, 5-9 m (``diameter_m``, default 6 m), flat track bed."""
    HORSESHOE = "horseshoe"
    """Horseshoe NATM road tunnel (9 m x 6.3 m, 47.8 m²) with a lay-by at mid-length."""
    RAIL = "rail"
    """Narrow single-track rail tunnel (28 m², 5.5 m wide, 5.6 m rail-to-crown) with an overhead
    contact wire 5 m above the rails."""
    BOX = "box"
    """Rectangular cut-and-cover box (10 m x 5.5 m) with a parked vehicle and a hanging duct."""
    TWIN = "twin"
    """Twin circular bores 20 m apart with a cross passage at mid-length (the drone's bore is
    the design)."""
    MINE_JUNCTION = "mine_junction"
    """D-shaped mine drift (5 m x 4.5 m) with a side drift at mid-length; both end blind."""


FAMILY_KINDS = frozenset({WorldKind.METRO, WorldKind.HORSESHOE, WorldKind.RAIL, WorldKind.BOX,
                          WorldKind.TWIN, WorldKind.MINE_JUNCTION})
"""The tunnel families (:mod:`domain.families` designs, :mod:`sim.worlds.families` worlds)."""


@dataclass(frozen=True)
class InjectedAnomaly:
    """A spall (``depth_m > 0``: a cavity beyond the design line) or bulge (``< 0``) the
    simulator puts into the as-built lining: at ``station_m`` [m], polar angle ``angle_deg``
    [deg] about the design section centroid (0 left wall, 90 crown, 180 right wall),
    ``diameter_m`` [m] across, ``depth_m`` [m] at its centre."""

    station_m: float
    angle_deg: float = 90.0
    diameter_m: float = 0.6
    depth_m: float = 0.05


@dataclass(frozen=True)
class WorldSpec:
    """A tunnel. Lengths [m]; ``curve_radius_m`` signed (+ turns left, 0 = straight; from
    ``curve_start_m`` to the end; ``s_curve`` reverses it half way); ``grade`` rise over run;
    ``seed`` the mine's shape, the as-built deviation and the textures; the file paths are for
    ``kind = "file"`` (``mesh_path`` the as-built mesh the simulator renders, ``profile_path`` /
    ``centreline_path`` the design files). ``as_built``: the simulator builds a built-in world
    with construction deviations around its design (``false``: the mesh is the design sweep, as
    before); ``anomalies`` are injected spalls/bulges and ``anomaly_density_per_100m`` the
    density of generated over/under-break pockets (negative: the model's default);
    ``diameter_m`` the circular bores' diameter (0: 6 m); ``convergence_m``: a known
    deformation of the drone's bore since the as-built survey, ``[springline, crown]`` [m] (the
    springline chord's change and the crown's radial move, negative closing; the floor stays;
    :class:`sim.worlds.asbuilt.Deformation`), for change-between-flights evaluation: two
    flights of one seed with and without it see the same lining otherwise."""

    kind: WorldKind = WorldKind.HIGHWAY
    length_m: float = 250.0
    curve_radius_m: float = 0.0
    curve_start_m: float = 0.0
    grade: float = 0.0
    seed: int = 0
    mesh_path: ExistingFile = ""
    profile_path: ExistingFile = ""
    centreline_path: ExistingFile = ""
    s_curve: bool = False
    as_built: bool = True
    anomalies: tuple[InjectedAnomaly, ...] = ()
    anomaly_density_per_100m: float = -1.0
    diameter_m: float = 0.0
    convergence_m: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", WorldKind(self.kind))  # a plain str too
        object.__setattr__(self, "anomalies", tuple(
            a if isinstance(a, InjectedAnomaly) else InjectedAnomaly(**a)
            for a in self.anomalies))
        conv = tuple(float(v) for v in self.convergence_m)
        if len(conv) != 2:
            raise ValueError(f"convergence_m is [springline_m, crown_m], got {self.convergence_m}")
        object.__setattr__(self, "convergence_m", conv)
        if self.diameter_m and not 5.0 <= self.diameter_m <= 9.0:
            raise ValueError(f"diameter_m must be 5..9 m (or 0), got {self.diameter_m}")
        if self.kind is not WorldKind.FILE and not self.length_m > 0:
            raise ValueError(f"length_m must be > 0, got {self.length_m}")
        if self.kind is WorldKind.FILE and not (self.mesh_path or self.centreline_path):
            raise ValueError("a 'file' world needs mesh_path (as built) and/or centreline_path "
                             "(design)")
        if self.profile_path and not self.centreline_path and self.kind is WorldKind.FILE \
                and not self.mesh_path:
            raise ValueError("profile_path needs a centreline_path (or a mesh to estimate it)")

    @property
    def name(self) -> str:
        if self.kind is WorldKind.FILE:
            return Path(self.mesh_path or self.centreline_path).stem
        return self.kind.value

    @property
    def has_design(self) -> bool:
        """Whether :func:`design_for` gives a design (without reading any file)."""
        return self.kind is WorldKind.HIGHWAY or self.kind in FAMILY_KINDS or (
            self.kind is WorldKind.FILE and bool(self.centreline_path))


def design_for(spec: WorldSpec) -> TunnelDesign | None:
    """The design of the tunnel ``spec`` names, or ``None`` when it has none (the mine drift,
    a bare mesh). Reads the design files of a ``file`` world (errors name the file)."""
    if spec.kind is WorldKind.HIGHWAY and not spec.s_curve:
        return highway_design(spec.length_m, curve_radius=spec.curve_radius_m or None,
                              curve_start=spec.curve_start_m, grade=spec.grade)
    if spec.kind in FAMILY_KINDS or spec.kind is WorldKind.HIGHWAY:  # an S-curved highway too
        return family_design(spec.kind.value, spec.length_m,
                             curve_radius=spec.curve_radius_m or None,
                             curve_start=spec.curve_start_m, s_curve=spec.s_curve,
                             grade=spec.grade, diameter=spec.diameter_m)
    if spec.kind is WorldKind.FILE and spec.centreline_path:
        return read_design(spec.centreline_path, spec.profile_path or None)
    return None
