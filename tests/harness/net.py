"""Loopback ports for tests that run real (multi-process) Zenoh sessions or UDP links."""

from __future__ import annotations

import socket
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.runtime.instance import config_ports


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def profile_ports(profile: Any) -> list[tuple[str, int]]:
    """``(key, port)`` of every fixed port a loaded profile's stack binds or sends to: the bus
    hub and fixed listen ports, and every ``Port`` parameter of its services (instance offset
    applied: :mod:`services.runtime.instance`)."""
    out: list[tuple[str, int]] = []
    for key, eps in (("bus.hub", (profile.bus.hub,)), ("bus.listen", profile.bus.listen)):
        for ep in eps:
            port = ep.rsplit(":", 1)[-1].split("#", 1)[0].split("?", 1)[0]
            if port.isdigit() and int(port):
                out.append((key, int(port)))
    for name, spec in profile.services.items():
        out += [(f"services.{name}.params.{k}", p)
                for k, p in config_ports(spec.config)]
    return out


def port_is_free(port: int) -> bool:
    """Whether ``port`` can be bound right now, TCP and UDP, on every interface (the MAVLink
    bridge binds 0.0.0.0)."""
    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                return False
    return True


def free_instances(profile_path: str | Path, count: int, *, start: int = 1,
                   overrides: Mapping[str, Any] | None = None) -> list[int]:
    """``count`` instance numbers (from ``start``) whose every profile port is free now, so a
    test's stacks neither collide with each other nor with a run of instance 0 elsewhere."""
    from services.runtime.instance import INSTANCE_KEY, MAX_INSTANCE
    from services.runtime.profile import load_profile

    found: list[int] = []
    taken: set[int] = set()
    for n in range(start, MAX_INSTANCE + 1):
        prof = load_profile(profile_path, {**(overrides or {}), INSTANCE_KEY: n})
        ports = {p for _, p in profile_ports(prof)}
        if ports & taken or not all(port_is_free(p) for p in ports):
            continue
        found.append(n)
        taken |= ports
        if len(found) == count:
            return found
    raise RuntimeError(f"no {count} instances of {profile_path} with free ports")


@dataclass(frozen=True)
class IsolatedStack:
    """A mission stack's own hub, vehicle name and MAVLink ports (another flight may be running
    on this host): ``sets`` are the ``--set`` overrides for deploy/mission.toml."""

    hub: int
    vehicle: str
    nuc_bind_port: int
    nuc_remote_port: int
    sets: tuple[str, ...]


def isolated_mission_stack(prefix: str) -> IsolatedStack:
    """Fresh loopback ports for ``adit mission``'s hub and FCU <-> bridge links, the vehicle
    named ``prefix + hub port``, and a 120 s start-up deadline (a cold start of twelve
    processes on a loaded two-core machine can take over 30 s)."""
    hub, api_r, api_b, nuc_b, nuc_r = (free_port() for _ in range(5))
    vehicle = f"{prefix}{hub}"
    sets = ("supervisor.startup_deadline_s=120.0", f'bus.hub="tcp/127.0.0.1:{hub}"',
            f'bus.vehicle="{vehicle}"',
            f"services.fcu.params.api_remote_port={api_r}",
            f"services.fcu.params.api_bind_port={api_b}",
            f"services.fcu.params.nuc_bind_port={nuc_b}",
            f"services.fcu.params.nuc_remote_port={nuc_r}",
            'services.mavlink_bridge.params.udp_bind_host="127.0.0.1"',
            f"services.mavlink_bridge.params.udp_bind_port={nuc_r}",
            f"services.mavlink_bridge.params.udp_remote_port={nuc_b}")
    return IsolatedStack(hub, vehicle, nuc_b, nuc_r, sets)
