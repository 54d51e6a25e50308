"""``adit sim``: launch the simulator profile (``deploy/sim.toml``) with a world and mode.

``adit sim --world KIND|FILE [--length M] [--curve-radius M] [--grade G] [--seed N]
[--design PROFILE] [--centreline CL] [--mode realtime|lockstep|fast]
[--duration S] [--save-frames DIR] [--ideal] [--profile P] [--run-dir DIR] [--no-status]
[--instance N] [--set K=V]``

The world becomes an override of the profile's ``[world]`` and the mode one of every sim
service that has a ``mode`` parameter (the physics and, once they exist, the sensor nodes),
then the profile runs under the supervisor exactly like ``adit launch``. ``FILE`` is a tunnel
mesh (OBJ/PLY). ``--ideal`` turns every sensor error model off (:func:`ideal_overrides`), for
regression against the ideal sensors. ``--instance N`` moves every port by N
(:mod:`services.runtime.instance`), e.g. a MAVSDK client of instance 1 connects on udpin 14541.
The world options (built-in worlds, a bare mesh or one with its design files) are
:mod:`services.tools.world_args`'s.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from services.runtime.instance import instance_overrides
from services.runtime.profile import load_profile, parse_override
from services.tools.cli import add_instance_arg

DEFAULT_PROFILE = Path(__file__).resolve().parents[2] / "deploy" / "sim.toml"


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", default="highway", metavar="KIND|FILE",
                   help="the tunnel: a built-in world (highway, mine, metro, horseshoe, rail, "
                        "box, twin, mine_junction) or a mesh file (default highway)")
    p.add_argument("--length", type=float, default=None, metavar="M",
                   help="tunnel length of a built-in world [m] (default: the profile's)")
    from services.tools.world_args import add_world_options

    add_world_options(p)
    p.add_argument("--mode", choices=["realtime", "lockstep", "fast"], default=None,
                   help="physics stepping (default: the profile's, lockstep)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds of wall time (default: until Ctrl-C)")
    p.add_argument("--save-frames", default=None, metavar="DIR",
                   help="save camera frames to DIR (needs a camera node in the profile)")
    p.add_argument("--ideal", action="store_true",
                   help="turn every error model off (errors.enabled = false), for regression")
    p.add_argument("--profile", default=str(DEFAULT_PROFILE), help="base profile")
    p.add_argument("--run-dir", default=None, metavar="DIR")
    p.add_argument("--no-status", action="store_true")
    add_instance_arg(p)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="any other profile override (repeatable)")


def ideal_overrides(profile: Any) -> dict[str, Any]:
    """``--ideal``: ``services.<name>.params.errors.enabled = false`` for every service of
    ``profile`` whose ``Config`` has an ``errors`` field (the sensors' and the SITL's error
    models: lens distortion, motion blur, antenna-delay bias, survey error, ...), enabled in
    the profile or not (``--camera`` / ``--set`` may enable one)."""
    out: dict[str, Any] = {}
    for name, spec in profile.services.items():
        if any(f.name == "errors" for f in dataclasses.fields(spec.config)):
            out[f"services.{name}.params.errors.enabled"] = False
    return out


def sim_overrides(args: argparse.Namespace, profile_path: str | Path) -> dict[str, Any]:
    """The dotted overrides ``adit sim``'s options mean for the profile at ``profile_path``."""
    base = load_profile(profile_path)
    from services.tools.world_args import world_fields

    world = world_fields(args, "adit sim", args.length)
    out: dict[str, Any] = {f"world.{k}": v for k, v in world.items()}  # the one [world]
    out.update(instance_overrides(args))  # --instance N: every port + N
    for name, spec in base.services.items():
        fields = {f.name for f in dataclasses.fields(spec.config)}
        if "mode" in fields and args.mode is not None:
            out[f"services.{name}.params.mode"] = args.mode
        if "save_frames_dir" in fields and args.save_frames:
            out[f"services.{name}.params.save_frames_dir"] = str(Path(args.save_frames).resolve())
    if getattr(args, "ideal", False):
        out.update(ideal_overrides(base))
    if args.save_frames and not any(k.endswith("save_frames_dir") for k in out):
        # TODO(sensors): the camera node gets a save_frames_dir parameter; until then, say so.
        print("adit sim: --save-frames: no service of the profile saves frames yet; ignored",
              file=sys.stderr)
    out.update(dict(parse_override(t) for t in args.overrides))
    return out


def sim(args: argparse.Namespace) -> int:
    from services.runtime.supervisor.runner import Supervisor

    overrides = sim_overrides(args, args.profile)
    profile = load_profile(args.profile, overrides)
    return Supervisor(profile, run_dir=args.run_dir, duration_s=args.duration,
                      show_status=not args.no_status).run()


def add_world_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", default="highway", metavar="KIND|FILE",
                   help="the tunnel: a built-in world (highway, mine, metro, horseshoe, rail, "
                        "box, twin, mine_junction) or a mesh file (default highway)")
    p.add_argument("--length", type=float, default=250.0, metavar="M",
                   help="length of a built-in world [m] (default 250)")
    p.add_argument("--curve-radius", type=float, default=0.0, metavar="M",
                   help="highway: horizontal curve radius [m], + turns left (default straight)")
    p.add_argument("--grade", type=float, default=0.0, help="highway: rise over run")
    p.add_argument("--s-curve", action="store_true",
                   help="the curve reverses half way (an S-curve)")
    p.add_argument("--no-as-built", action="store_true",
                   help="the mesh is the design sweep (no construction deviation)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for the mesh (OBJ, PLY), design profiles and centreline")


def world(args: argparse.Namespace) -> int:
    """``adit world``: export a world's ground truth (mesh, design profiles, true centreline)."""
    from domain.errors import WorldFileError
    from sim.worlds.spec import WorldKind, WorldSpec, build_world

    try:
        if args.world in {k.value for k in WorldKind} - {WorldKind.FILE.value}:
            spec = WorldSpec(kind=WorldKind(args.world), length_m=args.length,
                             curve_radius_m=args.curve_radius, grade=args.grade, seed=args.seed,
                             s_curve=args.s_curve, as_built=not args.no_as_built)
        else:
            spec = WorldSpec(kind=WorldKind.FILE, mesh_path=args.world, seed=args.seed)
        tunnel = build_world(spec)
    except (ValueError, WorldFileError) as exc:
        print(f"adit world: {exc}", file=sys.stderr)
        return 2
    files = tunnel.export(args.out)
    if tunnel.profiles is not None:
        areas = tunnel.profiles.areas()
        what = f"design area {min(areas):.2f}..{max(areas):.2f} m2"
    else:  # a bare mesh
        what = ("no design: its centreline files are the simulator's ESTIMATE of the mesh's "
                "axis, not a design")
    print(f"{tunnel.name}: {tunnel.centreline.stations[-1]:.1f} m, {len(tunnel.mesh.faces)} "
          f"triangles, {what}")
    for what, path in files.items():
        print(f"  {what:<16} {path}")
    return 0
