"""``adit mission``: fly a mission in simulation (``deploy/mission.toml``) and summarise it.

``adit mission --world KIND|FILE [--length M] [--curve-radius M] [--grade G] [--seed N]
[--design PROFILE] [--centreline CL] [--mode lockstep|fast|realtime]
[--centring algorithm1|polygon] [--method adit|paper] [--timeout S] [--camera] [--ideal]
[--profile P] [--run-dir DIR] [--no-status] [--instance N] [--set K=V]``

``--method paper`` flies ``deploy/paper.toml`` (the paper's Algorithm 1 as published and its
camera settings; ``adit``: ``deploy/mission.toml``, the default); ``--profile`` names another.

The options become profile overrides (like ``adit sim``): the profile's ``[world]`` (a built-in
world is made ``--length`` long, so the drone flies the whole section and lands at the tunnel
end), the physics' stepping mode, the mission length of the mission manager and the navigator,
and the navigator's centring (``algorithm1``: the paper's mean of means, ``polygon``: the area
centroid), the localisation's initial pose (the surveyed take-off point of the world,
:func:`services.tools.world_args.takeoff_overrides`), and ``--ideal`` (every error model off:
:func:`services.tools.sim_cli.ideal_overrides`). The profile then runs under the supervisor
exactly like ``adit launch`` (run folder, logs, recording); this command also watches the
mission status on the bus and stops the stack once the mission is LANDED or ABORTED (or after
``--timeout`` wall seconds). Then it writes the world's ground truth into the run folder
(``<run>/truth/``: mesh, profiles, true centreline, as ``adit world --out`` does; ``adit
reconstruct RUN`` compares against it), reads the recording (:mod:`services.tools.evaluate`),
prints the summary and writes ``summary.json``
(:class:`~services.tools.evaluate.MissionSummary`, whose docstring lists the keys) into the run
folder. ``--instance N`` moves every port of the stack by N
(:mod:`services.runtime.instance`), so missions with different instances fly at the same time.
Exit status 0 when the drone landed, 1 otherwise, 2 for a profile error.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

from messages.topics import CAMERA_IMAGE
from services.runtime.instance import instance_overrides
from services.runtime.profile import Profile, load_profile, parse_override
from services.tools.cli import add_instance_arg
from services.tools.world_args import (
    BUILT_IN,
    add_world_options,
    anchor_rows_under_roof,
    takeoff_overrides,
    world_fields,
)

DEFAULT_PROFILE = Path(__file__).resolve().parents[2] / "deploy" / "mission.toml"
PAPER_PROFILE = DEFAULT_PROFILE.with_name("paper.toml")
METHOD_PROFILES = {"adit": DEFAULT_PROFILE, "paper": PAPER_PROFILE}
"""``--method``: the profile of each navigation method."""
CENTRING = {"algorithm1": "mean_of_means", "polygon": "polygon_centroid"}
UNLIMITED_M = 1.0e6
END_MARGIN_M = 10.0
"""A built-in world is built this much longer than the mission [m]."""


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", default="highway", metavar="KIND|FILE",
                   help="the tunnel: a built-in world (highway, mine, metro, horseshoe, rail, "
                        "box, twin, mine_junction) or a mesh file (OBJ/PLY; default highway)")
    add_world_options(p)
    p.add_argument("--length", type=float, default=None, metavar="M",
                   help="mission length [m]; a built-in world is built 10 m longer "
                        "(default: the profile's)")
    p.add_argument("--mode", choices=["realtime", "lockstep", "fast"], default=None,
                   help="physics stepping (default: the profile's, lockstep)")
    p.add_argument("--centring", choices=sorted(CENTRING), default=None,
                   help="navigator centring: algorithm1 (the paper's Eq. 1) or polygon "
                        "(area centroid; the default)")
    p.add_argument("--method", choices=sorted(METHOD_PROFILES), default=None,
                   help="navigation method: adit (deploy/mission.toml, the default) or paper "
                        "(deploy/paper.toml: Algorithm 1 as published)")
    p.add_argument("--timeout", type=float, default=1800.0, metavar="S",
                   help="stop after S seconds of wall time whatever the mission does "
                        "(default 1800)")
    p.add_argument("--camera", action="store_true", help="run the camera node too")
    p.add_argument("--ideal", action="store_true",
                   help="turn every error model off (errors.enabled = false), for regression")
    p.add_argument("--profile", default=None,
                   help="base profile (default: the --method's, deploy/mission.toml)")
    p.add_argument("--run-dir", default=None, metavar="DIR")
    p.add_argument("--no-status", action="store_true")
    add_instance_arg(p)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="any other profile override (repeatable)")


def profile_path(args: argparse.Namespace) -> Path:
    """The profile to fly: ``--profile`` if given, else the ``--method``'s."""
    if getattr(args, "profile", None):
        return Path(args.profile)
    return METHOD_PROFILES[getattr(args, "method", None) or "adit"]


def _fields(spec: Any) -> set[str]:
    return {f.name for f in dataclasses.fields(spec.config)}


def mission_overrides(args: argparse.Namespace, profile_path: str | Path) -> dict[str, Any]:
    """The dotted overrides ``adit mission``'s options mean for the profile."""
    out: dict[str, Any] = instance_overrides(args)  # --instance N: every port + N
    if args.camera:
        out["services.camera.enabled"] = True
        out["services.camera_recorder.enabled"] = True
    user = dict(parse_override(t) for t in args.overrides)
    base = load_profile(profile_path, {**out, **user})
    world_length = None
    if args.world in BUILT_IN and args.length is not None:
        from sim.worlds.tunnel import MIN_LENGTH_M  # the shortest world the builders make

        # the tunnel goes on past the landing point: "fly the first L metres" (a 200 m
        # tunnel for a 200 m mission ended under the drone while it braked: the mine run
        # stopped at station 201 of 200 and its landing fell through the open end)
        world_length = max(float(args.length) + END_MARGIN_M, MIN_LENGTH_M)
    world = world_fields(args, "adit mission", world_length)
    length = args.length
    if length is None and args.world not in BUILT_IN:
        length = UNLIMITED_M  # fly to the end of the mesh
    for k, v in world.items():  # the profile's one [world], read by every service needing it
        out[f"world.{k}"] = v
    if getattr(args, "ideal", False):
        from services.tools.sim_cli import ideal_overrides

        out.update(ideal_overrides(base))
    for name, spec in base.services.items():
        fields = _fields(spec)
        if "mode" in fields and args.mode is not None:
            out[f"services.{name}.params.mode"] = args.mode
        if spec.kind == "localisation" and "axis" in fields and world.get("kind") != "highway":
            # The EKF's axis fusion measures against the [world]'s *design* axis: the highway
            # tunnel is built to its design profile; the mine drift and a bare mesh have none
            # (their walls are the as-built truth), so there it is off. The families and a
            # mesh flown with its design files have a design, but the fusion is off there
            # too for now: on a horseshoe mesh with its own design files (lay-by at mid
            # length) the estimate ran 2 m off at the lay-by and the drone hit the wall.
            out[f"services.{name}.params.axis.enabled"] = False
        if spec.kind == "sim.uwb" and world.get("kind") == "mine" and "extra_layouts" in fields:
            # the mine drift is 4-5 m high: its second anchor row goes under the roof
            out[f"services.{name}.params.extra_layouts"] = [{"height_m": 3.6, "first_side": -1}]
        elif spec.kind == "sim.uwb" and "extra_layouts" in fields:
            # a lower section (a metro bore, a mine drift junction): its rows under its roof
            rows = anchor_rows_under_roof(dataclasses.replace(base.world, **world),
                                          spec.config.extra_layouts)
            if rows is not None:
                out[f"services.{name}.params.extra_layouts"] = rows
        if spec.kind == "sim.physics" and args.camera and "lockstep_topics" in fields:
            # the camera's frames gate the sim too, so none is skipped on a slow machine
            cam = next((c for c in base.services.values() if c.kind == "sim.camera"), None)
            gates = [dataclasses.asdict(g) for g in spec.config.lockstep_topics]
            if cam is not None and not any(g["topic"] == CAMERA_IMAGE.name for g in gates):
                gates.append({"topic": CAMERA_IMAGE.name,
                              "period_s": 1.0 / cam.config.rate_hz})
                out[f"services.{name}.params.lockstep_topics"] = gates
        if spec.kind == "mission" and length is not None:
            out[f"services.{name}.params.core.length_m"] = float(length)
        if spec.kind == "navigator":
            if length is not None:
                out[f"services.{name}.params.mission_length_m"] = float(length)
            if args.centring is not None:
                out[f"services.{name}.params.core.centring"] = CENTRING[args.centring]
    out.update(user)
    return out


def world_of(profile: Profile) -> Any:
    """The :class:`~sim.worlds.tunnel.Tunnel` the profile's physics simulates (its
    ``[world]``)."""
    from sim.worlds.spec import build_world

    if not any(spec.kind == "sim.physics" for spec in profile.services.values()):
        raise SystemExit("adit mission: the profile has no simulated world to evaluate against")
    return build_world(profile.world)


def _supervisor_class() -> type:
    from messages import codec as _codec
    from messages.common import ServiceState
    from messages.mission import MissionPhase, MissionStatus
    from messages.system import Heartbeat
    from messages.topics import MISSION_STATUS, health_topic
    from services.runtime.bus import Bus, RawSample
    from services.runtime.supervisor.runner import Supervisor

    class MissionSupervisor(Supervisor):
        """The supervisor, plus: stop the stack when the mission status says it is over."""

        last_status: MissionStatus | None = None
        sim_failure: str = ""

        def _attach_bus(self, bus: Bus) -> None:
            super()._attach_bus(bus)
            codec = _codec.codec_for(MissionStatus)
            keys = {bus.key(MISSION_STATUS.name)}
            for spec in self.profile.services.values():
                if spec.kind == "mission" and "status" in spec.topics:
                    keys.add(bus.key(spec.topics["status"]))
            put = self._events.put

            def on_status(sample: RawSample) -> None:  # Zenoh thread
                try:
                    st = codec.decode(sample.payload)
                except Exception:  # noqa: BLE001 - a bad sample is not our business here
                    return
                put(("mission", st, time.monotonic()))

            for key in keys:
                bus.subscribe_raw(key, on_status)
            # the physics ends the flight on a collision (state FAILED): nothing will land then
            hb_codec = _codec.codec_for(Heartbeat)
            for name, spec in self.profile.services.items():
                if spec.kind != "sim.physics":
                    continue

                def on_health(sample: RawSample, name: str = name) -> None:  # Zenoh thread
                    try:
                        hb = hb_codec.decode(sample.payload)
                    except Exception:  # noqa: BLE001
                        return
                    if hb.state is ServiceState.FAILED:
                        put(("sim_failed", name, hb.last_error, time.monotonic()))

                bus.subscribe_raw(bus.key(health_topic(name).name), on_health)

        def _handle(self, item: tuple[Any, ...]) -> None:
            if item[0] == "sim_failed":
                _, name, why, t = item
                if not self.core.stopping:
                    self.sim_failure = f"{name}: {why}"
                    self._apply(self.core.stop(t, f"simulation over ({name}: {why})"))
                return
            if item[0] != "mission":
                super()._handle(item)
                return
            _, st, t = item
            prev = self.last_status
            self.last_status = st
            if prev is None or prev.phase is not st.phase:
                from messages.common import LogLevel
                from services.runtime.supervisor import core

                self._event(core.SUPERVISOR, LogLevel.INFO,
                            f"mission {st.phase.value} at {st.distance_m:.1f} m: {st.reason}")
            if st.phase in (MissionPhase.LANDED, MissionPhase.ABORTED) and not (
                    self.core.stopping):
                self._apply(self.core.stop(t, f"mission {st.phase.value}: {st.reason}"))

    return MissionSupervisor


def mission(args: argparse.Namespace) -> int:
    from domain.errors import WorldFileError
    from services.inspection.truth import TRUTH_DIR
    from services.runtime.results import write_json
    from services.tools.evaluate import MissionSummary, evaluate_run, format_summary

    path = profile_path(args)
    overrides = mission_overrides(args, path)
    profile = load_profile(path, overrides)
    try:
        world = world_of(profile)
    except (WorldFileError, ValueError) as exc:  # a design that does not fit the mesh, ...
        print(f"adit mission: world: {exc}", file=sys.stderr)
        return 2
    # the EKF starts at the surveyed take-off point, where the physics puts the airframe
    user = dict(parse_override(t) for t in args.overrides)
    overrides.update(takeoff_overrides(profile, world, user,
                                       survey_error=not getattr(args, "ideal", False)))
    profile = load_profile(path, overrides)
    sup = _supervisor_class()(profile, run_dir=args.run_dir, duration_s=args.timeout,
                              show_status=not args.no_status)
    t0 = time.monotonic()
    rc = sup.run()
    wall = time.monotonic() - t0
    run_dir = sup.run_dir
    assert run_dir is not None
    # the world's ground truth beside the recording, where `adit reconstruct RUN` looks for it
    # (evaluation only: the inspection measures against the design)
    world.export(run_dir / TRUTH_DIR, mesh_formats=("ply",))
    flight, error = None, None
    try:
        flight = evaluate_run(run_dir, world)
    except Exception as exc:  # noqa: BLE001 - report what we can
        print(f"adit mission: cannot evaluate the recording in {run_dir}: {exc}", file=sys.stderr)
        error = str(exc)
    last = sup.last_status
    summary = MissionSummary(
        flight=flight, error=error, run_dir=str(run_dir), wall_time_s=round(wall, 2),
        supervisor_exit=rc, mission_phase=last.phase if last else None,
        mission_reason=last.reason if last else "no mission status seen",
        mission_distance_m=last.distance_m if last else 0.0,
        world_length_m=round(float(world.length), 3),
        target_length_m=last.target_length_m if last else None, sim_failure=sup.sim_failure,
        real_time_factor=(round(flight.flight_time_s / wall, 3)
                          if flight is not None and wall > 0 else None))
    write_json(summary, run_dir / "summary.json")
    print(f"\nmission summary ({world.name}, {run_dir}):")
    print(format_summary(summary))
    print(f"  wall_time_s  {wall:.1f}\n  summary      {run_dir / 'summary.json'}")
    return 0 if summary.landed else 1
