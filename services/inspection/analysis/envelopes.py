"""Built-in clearance envelopes for the built-in worlds, and how a run picks one.

Illustrative envelopes in the section frame (``y`` left, ``z`` up [m], origin at the road or
rail-top centre), simplified from the usual shapes; a real check takes the owner's gauge file
(:func:`~.clearance.read_envelope`):

* ``road_box_9.0x4.8`` (highway): a two-lane carriageway (2 x 3.5 m lanes, 1 m hard strips) with
  4.8 m headroom, the order of European motorway tunnels' clearance (4.5-4.8 m);
* ``road_box_8.0x4.5`` (box section): two lanes with 4.5 m headroom;
* ``rail_gauge_gc`` (rail, metro, twin): a structure-gauge polygon with the proportions of the
  UIC GC kinematic gauge (3.29 m wide from 0.4 m to 3.53 m above the rail, tapering to 1.9 m
  at 4.7 m), lowered to 4.3 m for the circular metro bores (``metro_gauge``).

The world kinds without an envelope (the mine drifts, the lay-by horseshoe, file worlds) get
none unless one is named.

A run's envelope (:func:`run_envelope`): ``adit reconstruct --envelope NAME|FILE|none``, else
the run config's ``[inspection] envelope = NAME|FILE|none``, else the world kind's default
above.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from services.inspection.analysis.clearance import Envelope, EnvelopeKind, read_envelope

__all__ = ["BUILTIN_ENVELOPES", "WORLD_ENVELOPES", "builtin_envelope", "run_envelope"]


def _box(width: float, height: float) -> list[list[float]]:
    a = width / 2.0
    return [[-a, 0.0], [a, 0.0], [a, height], [-a, height]]


def _gauge(top: float) -> list[list[float]]:
    return [[-1.2, 0.0], [1.2, 0.0], [1.645, 0.4], [1.645, 3.53], [0.95, top], [-0.95, top],
            [-1.645, 3.53], [-1.645, 0.4]]


BUILTIN_ENVELOPES: dict[str, tuple[EnvelopeKind, list[list[float]]]] = {
    "road_box_9.0x4.8": (EnvelopeKind.ROAD_CLEARANCE_BOX, _box(9.0, 4.8)),
    "road_box_8.0x4.5": (EnvelopeKind.ROAD_CLEARANCE_BOX, _box(8.0, 4.5)),
    "rail_gauge_gc": (EnvelopeKind.RAIL_STRUCTURE_GAUGE, _gauge(4.7)),
    "metro_gauge": (EnvelopeKind.RAIL_STRUCTURE_GAUGE,
                    [[-1.1, 0.0], [1.1, 0.0], [1.45, 0.4], [1.45, 3.0], [0.9, 4.3],
                     [-0.9, 4.3], [-1.45, 3.0], [-1.45, 0.4]]),
}
"""Name -> (kind, polygon (y, z) [m]) (see the module docstring)."""

WORLD_ENVELOPES: dict[str, str] = {
    "highway": "road_box_9.0x4.8", "box": "road_box_8.0x4.5", "rail": "rail_gauge_gc",
    "metro": "metro_gauge", "twin": "metro_gauge",
}
"""World kind -> its default envelope."""


def builtin_envelope(name: str) -> Envelope:
    """A built-in envelope by name (``KeyError`` naming the known ones)."""
    if name not in BUILTIN_ENVELOPES:
        raise KeyError(f"no built-in envelope {name!r}; known: {', '.join(BUILTIN_ENVELOPES)}")
    kind, pts = BUILTIN_ENVELOPES[name]
    return Envelope(name, kind, np.asarray(pts, dtype=np.float64), 0.0, None)


def run_envelope(world: Mapping[str, Any] | None, config: Mapping[str, Any] | None = None,
                 override: str | None = None) -> tuple[Envelope | None, str]:
    """The envelope a run is checked against and where it comes from, in words (see the module
    docstring). A name that is neither built in nor a file raises ``KeyError``; a bad file
    :class:`~domain.errors.WorldFileError`."""
    choice, source = override, "--envelope"
    if choice is None and isinstance(config, Mapping):
        insp = config.get("inspection")
        if isinstance(insp, Mapping) and insp.get("envelope") is not None:
            choice, source = str(insp["envelope"]), "the run config's [inspection] envelope"
    if choice is None:
        kind = str((world or {}).get("kind", "highway")) if world is not None else None
        name = WORLD_ENVELOPES.get(kind) if kind else None
        if name is None:
            return None, (f"none (no default envelope for a {kind!r} world)" if kind else
                          "none (the run names no world)")
        return builtin_envelope(name), f"the {kind} world's default"
    if choice.lower() == "none":
        return None, f"none ({source})"
    if choice in BUILTIN_ENVELOPES:
        return builtin_envelope(choice), f"built-in, from {source}"
    path = Path(choice)
    if path.suffix.lower() in (".json", ".csv") or path.exists():
        return read_envelope(path), f"file {path}, from {source}"
    raise KeyError(f"{source}: {choice!r} is neither a file nor a built-in envelope "
                   f"({', '.join(BUILTIN_ENVELOPES)})")
