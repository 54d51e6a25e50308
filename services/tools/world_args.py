"""The world options ``adit mission`` and ``adit sim`` share, and the surveyed take-off point.

``--world KIND|FILE``: a built-in world (``highway``, ``mine``, ``metro``, ``horseshoe``,
``rail``, ``box``, ``twin``, ``mine_junction``; :class:`domain.world.WorldKind`) or a tunnel
mesh (OBJ/PLY, the as-built surface the simulator renders). A built-in world takes
``--curve-radius`` [m, + turns left], ``--grade`` (rise over run) and ``--seed`` (its as-built
deviation, the mine's shape, textures). A mesh takes the design files ``--design PROFILE``
(profiles, JSON/CSV) and ``--centreline CL`` (JSON/CSV): in the section frame of
:mod:`domain.design` (a profile point ``(y, z)`` at station ``s`` is ``P(s) + y L(s) + z U(s)``:
``y`` left, ``z`` up, origin at the road centre on the centreline). Without them the mesh is
**bare**: the simulator estimates a centreline from it (for its own use: anchors, start pose,
evaluation) and the onboard stack flies with no design. A design that does not fit the mesh
is refused when the world is built (:func:`sim.worlds.tunnel.load_tunnel`).

:func:`takeoff_overrides`: the onboard EKF's initial pose is the **surveyed take-off point**:
where the simulator's physics puts the airframe at rest (:func:`sim.physics_core.takeoff_point`,
on the world's mesh, plus a few centimetres of survey error), as a team on site would survey
the pad and enter it in the profile. The EKF never reads the truth stream.
"""

from __future__ import annotations

import argparse
import dataclasses
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from domain.world import WorldKind

__all__ = ["BUILT_IN", "TAKEOFF_SURVEY_STD_M", "add_world_options", "anchor_rows_under_roof",
           "takeoff_overrides", "world_fields"]

BUILT_IN = frozenset(k.value for k in WorldKind) - {WorldKind.FILE.value}
"""The built-in worlds ``--world`` names."""
TAKEOFF_SURVEY_STD_M = 0.03
"""1-sigma survey error per axis of the take-off point [m] (the anchors' survey error)."""


def add_world_options(p: argparse.ArgumentParser) -> None:
    """``--curve-radius``, ``--grade``, ``--seed`` (built-in worlds) and ``--design``,
    ``--centreline`` (a mesh world); ``--world`` itself is the command's."""
    p.add_argument("--curve-radius", type=float, default=None, metavar="M",
                   help="built-in world: plan curve radius [m], + turns left (default: the "
                        "profile's, straight)")
    p.add_argument("--grade", type=float, default=None,
                   help="built-in world: grade, rise over run (default: the profile's)")
    p.add_argument("--seed", type=int, default=None,
                   help="built-in world: seed of its as-built deviation / shape / textures")
    p.add_argument("--design", default=None, metavar="PROFILE",
                   help="mesh world: the design profile file (JSON/CSV, section frame of "
                        "domain/design.py); needs --centreline or a centreline estimated "
                        "from the mesh")
    p.add_argument("--centreline", default=None, metavar="CL",
                   help="mesh world: the design centreline file (JSON/CSV)")


def world_fields(args: argparse.Namespace, prog: str, length_m: float | None) -> dict[str, Any]:
    """The ``[world]`` keys the options mean (``length_m``: a built-in world's length, None:
    the profile's). Raises ``SystemExit`` naming the option on a bad combination."""
    world: dict[str, Any] = {}
    design = getattr(args, "design", None)
    centreline = getattr(args, "centreline", None)
    if args.world in BUILT_IN:
        if design or centreline:
            raise SystemExit(f"{prog}: --design / --centreline are for a mesh world, not "
                             f"{args.world!r} (it has its own design)")
        world["kind"] = args.world
        if length_m is not None:
            world["length_m"] = float(length_m)
        for opt, key in (("curve_radius", "curve_radius_m"), ("grade", "grade"),
                         ("seed", "seed")):
            if getattr(args, opt, None) is not None:
                world[key] = getattr(args, opt)
        return world
    mesh = Path(args.world)
    if not mesh.is_file():
        raise SystemExit(f"{prog}: world {args.world!r}: not a built-in world "
                         f"({', '.join(sorted(BUILT_IN))}) or a file")
    for opt in ("curve_radius", "grade"):
        if getattr(args, opt, None) is not None:
            raise SystemExit(f"{prog}: --{opt.replace('_', '-')} is for a built-in world; a "
                             "mesh has its own alignment")
    world = {"kind": "file", "mesh_path": str(mesh.resolve())}
    for opt, key, path in (("--design", "profile_path", design),
                           ("--centreline", "centreline_path", centreline)):
        if path:
            if not Path(path).is_file():
                raise SystemExit(f"{prog}: {opt} {path!r}: no such file")
            world[key] = str(Path(path).resolve())
    if getattr(args, "seed", None) is not None:
        world["seed"] = args.seed
    return world


def takeoff_overrides(profile: Any, tunnel: Any, user: dict[str, Any],
                      survey_error: bool = True) -> dict[str, Any]:
    """``services.<loc>.params.initial_pos_w_m`` / ``initial_yaw_rad`` of every
    ``localisation`` service of ``profile``: the surveyed take-off point of the profile's
    ``sim.physics`` start in ``tunnel`` (the world it simulates), with a survey error of
    :data:`TAKEOFF_SURVEY_STD_M` per axis drawn from the world's seed (``survey_error``;
    ``--ideal``: none). Keys the user set (``user``) are left alone; no physics, nothing."""
    from sim.physics_core import start_heading_rad, takeoff_point

    phys = next((s for s in profile.services.values() if s.kind == "sim.physics"), None)
    if phys is None:
        return {}
    start = phys.config.start
    shape = getattr(phys.config, "shape", None)  # the node flies the default airframe shape
    pos = takeoff_point(tunnel, start, shape)
    if survey_error:
        g = np.random.default_rng([int(profile.world.seed) & 0xFFFFFFFF,
                                   zlib.crc32(b"takeoff survey")])
        pos = pos + TAKEOFF_SURVEY_STD_M * g.standard_normal(3)
    yaw = start_heading_rad(tunnel, start)
    out: dict[str, Any] = {}
    for name, spec in profile.services.items():
        fields = {f.name for f in dataclasses.fields(spec.config)}
        if spec.kind != "localisation" or "initial_pos_w_m" not in fields:
            continue
        for key, val in (("initial_pos_w_m", [round(float(v), 4) for v in pos]),
                         ("initial_yaw_rad", round(float(yaw), 6))):
            k = f"services.{name}.params.{key}"
            if k not in user:
                out[k] = val
    return out


ROOF_MARGIN_M = 0.9
"""An anchor row is moved down to this far below the lowest crown of the design [m]."""


def anchor_rows_under_roof(world: Any, layouts: Any) -> list[dict[str, Any]] | None:
    """The extra UWB anchor rows ``layouts`` (:class:`sim.sensors.uwb.AnchorLayout`) with any
    row that would stand above the lowest crown of ``world``'s **design** (a 6 m metro bore, a
    4.5 m mine drift: the highway's 5.5 m row is over their roof, and placing it failed) moved
    down to :data:`ROOF_MARGIN_M` below it (rows that fit stay where they are); ``None`` when
    every row fits or the world has no design (its rows are then placed on the mesh, and one
    over the crown is an error naming it)."""
    from domain.world import design_for

    design = design_for(world)
    if design is None or design.profiles is None:
        return None
    crown = min(float(np.ptp(p.points[:, 1])) for p in design.profiles.profiles)
    # an unset field (first_station_m = None: the layout's default) is left out: a profile
    # override is TOML, which has no null
    rows = [{k: v for k, v in dataclasses.asdict(lay).items() if v is not None}
            for lay in layouts]
    moved = False
    for row in rows:
        if row["height_m"] > crown + 1e-6:  # above the roof: no wall there to stand on
            row["height_m"] = round(crown - ROOF_MARGIN_M, 2)
            moved = True
    return rows if moved else None
