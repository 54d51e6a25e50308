"""Several stacks on one computer: the instance number and the port offset rule.

Every socket a profile opens is on a port written in the profile (or a ``Config`` default): the
Zenoh hub (``bus.hub``, default 7447) and any fixed ``bus.listen`` port, the SITL's MAVLink
links (``api_remote_port`` 14540, ``api_bind_port`` 14580, ``nuc_bind_port`` 14280,
``nuc_remote_port`` 14030), the MAVLink bridge's UDP ports (``udp_bind_port`` 14030,
``udp_remote_port`` 14280) and the Foxglove WebSocket (``port`` 8765). Two stacks with the same
ports collide ("cannot bind UDP 0.0.0.0:14030"), or worse, one's bridge talks to the other's
flight controller.

**The rule** (PX4 SITL's ``-i N``, which adds N to each of its MAVLink ports): a profile's ports
are instance 0's; instance ``N`` (``[deploy] instance = N``, ``--instance N``) adds ``N`` to

* every ``Config`` field typed :data:`Port` (in every service's parameters, nested tables too),
  except 0, which means "any free port" or "no fixed peer" and stays 0;
* the port of ``bus.hub`` and of every ``bus.listen`` endpoint that names a fixed port
  (``tcp/127.0.0.1:0`` stays ephemeral).

``bus.connect`` endpoints are someone else's (a ground station, another computer) and are
left as written, as is a MAVLink bridge ``endpoint`` string and the Ouster's ``lidar_port`` /
``imu_port`` (where a real sensor sends; there is only one sensor). The offset is applied once,
in :func:`services.runtime.profile.load_profile`, so no service sees an unresolved port and
``config.json`` records the ports the run used.

``N`` is 0..:data:`MAX_INSTANCE`: the closest two of the default ports (14540 and 14580) are 40
apart, so up to 40 instances never land one's port on another instance's other port.

Zenoh: with its own hub port and multicast scouting off (:mod:`services.runtime.bus`), an
instance's peers only ever link to peers they learnt of through their own hub (gossip), so two
instances never hear each other even with the same ``vehicle`` name.
"""

from __future__ import annotations

import dataclasses
import re
import typing
from dataclasses import dataclass
from typing import Annotated, Any, TypeVar

__all__ = ["INSTANCE_KEY", "MAX_INSTANCE", "InstancePort", "Port", "config_ports",
           "instance_overrides", "offset_config", "offset_endpoint", "offset_port"]

C = TypeVar("C")

MAX_INSTANCE = 39
"""The largest instance number (see the module docstring)."""
INSTANCE_KEY = "deploy.instance"
"""The profile key of the instance number (``--set deploy.instance=N``)."""


def instance_overrides(args: Any) -> dict[str, Any]:
    """``{"deploy.instance": N}`` for a command's ``--instance N`` (an ``argparse``
    namespace's ``instance``), ``{}`` without one."""
    n = getattr(args, "instance", None)
    return {} if n is None else {INSTANCE_KEY: int(n)}


@dataclass(frozen=True)
class InstancePort:
    """``Annotated`` metadata: the field is a port the instance number offsets."""


Port = Annotated[int, InstancePort()]
"""A port (int) that instance ``N`` moves to ``port + N`` (0 stays 0)."""


def offset_port(port: int, instance: int) -> int:
    """``port + instance``; 0 (any free port / no fixed peer) stays 0."""
    if not 0 <= instance <= MAX_INSTANCE:
        raise ValueError(f"instance must be 0..{MAX_INSTANCE}, got {instance}")
    if port == 0:
        return 0
    out = port + instance
    if not 0 < out <= 65535:
        raise ValueError(f"port {port} + instance {instance} = {out} is not a port (1..65535)")
    return out


_ENDPOINT = re.compile(r"^(?P<head>[a-z0-9]+/.*:)(?P<port>\d+)(?P<tail>[#?].*)?$")


def offset_endpoint(endpoint: str, instance: int) -> str:
    """A Zenoh endpoint (``proto/host:port[#config]``) with its port offset
    (:func:`offset_port`); one without a port (``unixsock-stream/...``) unchanged."""
    m = _ENDPOINT.match(endpoint)
    if m is None or endpoint.startswith(("unixsock", "vsock")):
        return endpoint
    port = offset_port(int(m["port"]), instance)
    return f"{m['head']}{port}{m['tail'] or ''}"


def _is_port(hint: Any) -> bool:
    return typing.get_origin(hint) is Annotated and any(
        isinstance(m, InstancePort) for m in hint.__metadata__)


def offset_config(config: C, instance: int) -> C:
    """A copy of the frozen ``Config`` dataclass tree ``config`` with every :data:`Port`
    field offset (:func:`offset_port`); the same object when nothing changes."""
    if instance == 0 or not dataclasses.is_dataclass(config) or isinstance(config, type):
        return config
    hints = typing.get_type_hints(type(config), include_extras=True)
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if _is_port(hints.get(f.name)) and isinstance(value, int):
            new = offset_port(value, instance)
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            new = offset_config(value, instance)
        else:
            continue
        if new is not value and new != value:
            changes[f.name] = new
    return dataclasses.replace(config, **changes) if changes else config


def config_ports(config: Any, prefix: str = "") -> list[tuple[str, int]]:
    """``(dotted field, port)`` of every non-zero :data:`Port` field of the ``Config``
    dataclass tree ``config`` (what a test checks is free before it starts a stack)."""
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        return []
    hints = typing.get_type_hints(type(config), include_extras=True)
    out: list[tuple[str, int]] = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        key = f"{prefix}{f.name}"
        if _is_port(hints.get(f.name)) and isinstance(value, int) and value:
            out.append((key, value))
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            out += config_ports(value, f"{key}.")
    return out
