"""The design the inspection measures against, from the run's configuration (never the
simulator's world object).

The run's config (``config.json`` or the recording's ``adit.config``) names the tunnel's world
(a :class:`domain.world.WorldSpec`): the profile's top-level ``world`` section, or, for runs
recorded before it existed, the simulator's ``services.<sim.physics service>.params.world``
(any service's ``params.world`` when there is no physics). Its design
(:func:`domain.world.design_for`):

* ``kind = "highway"``: the built-in highway design (the 70.72 m² profile on the straight /
  curved / graded alignment the block gives: ``length_m``, ``curve_radius_m``,
  ``curve_start_m``, ``grade``);
* ``kind = "file"`` with ``centreline_path`` and ``profile_path``: those design files;
* anything else (the mine drift, a bare mesh, a design centreline without design profiles): no
  design to measure against. The report then has no cross-sections against a design and the
  image selection falls back to image content.

:func:`design_surface` sweeps the design profile along the design centreline into the surface
the geometric image selection casts its rays against (for the highway this is the surface the
simulator builds, ring for ring).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from domain.design import Centreline, ProfileTable, TunnelDesign
from domain.design import design_surface as domain_design_surface
from domain.errors import WorldFileError
from domain.meshio import TriangleMesh
from domain.world import WorldKind, WorldSpec, design_for

__all__ = ["DesignError", "RunDesign", "design_from_config", "design_surface", "world_block"]

RING_SPACING_M = 2.0
"""Station spacing of the design surface's rings [m] (the simulator's highway rings)."""


class DesignError(ValueError):
    """The run's world block names a design that cannot be built or read (one line)."""


@dataclass(frozen=True, eq=False)
class RunDesign:
    """A run's tunnel design: the design ``centreline``, the design ``profiles`` and where they
    come from (``source``, in words: ``built-in highway design``, or the design files)."""

    centreline: Centreline
    profiles: ProfileTable
    source: str


def world_block(config: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The run config's world block (see the module docstring), or ``None``."""
    if not isinstance(config, Mapping):
        return None
    top = config.get("world")
    if isinstance(top, Mapping):
        return dict(top)
    services = config.get("services")
    if not isinstance(services, Mapping):
        return None
    ordered = sorted((s for s in services.values() if isinstance(s, Mapping)),
                     key=lambda s: s.get("kind") != "sim.physics")
    for svc in ordered:
        world = (svc.get("params") or {}).get("world")
        if isinstance(world, Mapping):
            return dict(world)
    return None


def design_from_config(config: Mapping[str, Any] | None) -> RunDesign | None:
    """The design of the run's world (see the module docstring), ``None`` when it has none;
    raises :class:`DesignError` for a design that cannot be built or read."""
    world = world_block(config)
    if world is None:
        return None
    names = {f.name for f in dataclasses.fields(WorldSpec)}
    try:
        spec = WorldSpec(**{k: v for k, v in world.items() if k in names})
        design = design_for(spec)
    except (TypeError, ValueError, OSError, WorldFileError) as exc:
        raise DesignError(f"the run's world block gives no usable design: {exc}") from None
    if design is None or design.profiles is None:
        return None
    source = (f"design files {spec.profile_path}, {spec.centreline_path}"
              if spec.kind is WorldKind.FILE else f"built-in {spec.kind.value} design")
    return RunDesign(design.centreline, design.profiles, source)


def design_surface(design: RunDesign, ring_spacing_m: float = RING_SPACING_M) -> TriangleMesh:
    """The run's design surface (:func:`domain.design.design_surface`: the design profile at
    rings every ``ring_spacing_m`` [m] along the design centreline, swept inward-wound)."""
    return domain_design_surface(TunnelDesign(design.centreline, design.profiles),
                                 ring_spacing_m)
