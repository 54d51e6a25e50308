"""Which world to simulate, as a frozen config shared by every simulator process.

The physics, the sensor models and the evaluation tools each build the same :class:`Tunnel`
from one :class:`WorldSpec` (worlds are deterministic given the spec), so no process has to ship
meshes to another. Profiles carry it as ``[services.<sim service>.params.world]``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path

from sim.worlds.tunnel import (
    MAX_LENGTH_M,
    MIN_LENGTH_M,
    Tunnel,
    highway_tunnel,
    load_tunnel,
    mine_drift,
)


class WorldKind(enum.StrEnum):
    HIGHWAY = "highway"
    """The paper's road tunnel: 70.72 m² arched section, optional curve and grade."""
    MINE = "mine"
    """An irregular mine drift like the paper's Edgar-mine segment."""
    FILE = "file"
    """Any tunnel from an OBJ/PLY mesh (+ optional design profile and centreline files)."""


@dataclass(frozen=True)
class WorldSpec:
    """A world. Lengths [m]; ``curve_radius_m`` signed (+ turns left, 0 = straight);
    ``grade`` rise over run; the file paths are for ``kind = "file"``."""

    kind: WorldKind = WorldKind.HIGHWAY
    length_m: float = 250.0
    curve_radius_m: float = 0.0
    curve_start_m: float = 0.0
    grade: float = 0.0
    seed: int = 0
    mesh_path: str = ""
    profile_path: str = ""
    centreline_path: str = ""

    def __post_init__(self) -> None:
        if self.kind is WorldKind.FILE:
            if not self.mesh_path:
                raise ValueError("a 'file' world needs mesh_path")
        elif not MIN_LENGTH_M <= self.length_m <= MAX_LENGTH_M:
            raise ValueError(f"length_m {self.length_m} outside {MIN_LENGTH_M}..{MAX_LENGTH_M}")

    @property
    def name(self) -> str:
        return Path(self.mesh_path).stem if self.kind is WorldKind.FILE else self.kind.value


def build_world(spec: WorldSpec) -> Tunnel:
    """The tunnel a spec describes (deterministic: the same spec gives the same tunnel)."""
    if spec.kind is WorldKind.HIGHWAY:
        return highway_tunnel(
            spec.length_m, curve_radius=spec.curve_radius_m or None,
            curve_start=spec.curve_start_m, grade=spec.grade, seed=spec.seed)
    if spec.kind is WorldKind.MINE:
        return mine_drift(seed=spec.seed, length=spec.length_m)
    return load_tunnel(spec.mesh_path, spec.profile_path or None, spec.centreline_path or None,
                       seed=spec.seed)
