"""Deployment profiles (``deploy/*.toml``): which services run, their parameters, wiring and rates.

A profile is validated completely before anything starts: an unknown key, an unknown service
kind, a parameter of the wrong type, a topic remap for a role the service does not have, a
dependency on a service that is not in the profile, or a dependency cycle is reported as a
:class:`~services.config.ConfigError` naming the file and line.

Layout::

    [profile]     name, description
    [deploy]      instance: several stacks on one computer (services.runtime.instance)
    [bus]         mode, vehicle, hub, hub_role, listen, connect    (services.bus.BusConfig)
    [clock]       source = "wall" | "sim"
    [supervisor]  startup_deadline_s, heartbeat_timeout_s, stop_grace_s, ...
    [world]       the tunnel (domain.world.WorldSpec): kind, length_m, curve, design files, mesh
    [vehicle]     the vehicle (domain.vehicle.VehicleSpec): [vehicle.airframe],
                  [vehicle.lidar_mount], [vehicle.camera_mount] (t_bs_m, q_bs)
    [services.<name>]
    kind = "recorder"            # a registered kind, or "package.module:Class"
    depends_on = ["sim"]
    clock = "sim"                # optional, overrides [clock]
    restart = { policy = "on-failure", max_restarts = 5, window_s = 60.0 }
    [services.<name>.params]     # the service's Config dataclass
    [services.<name>.topics]     # role = "topic/name" remaps

A service with ``enabled = false`` is left out, and dependencies on it are dropped.

**Shared sections.** ``[world]`` and ``[vehicle]`` are written once per profile and handed to
every service that needs them: a service's ``Config`` that has a top-level field typed
:class:`~domain.world.WorldSpec` (by convention ``world``) or
:class:`~domain.vehicle.VehicleSpec` (``vehicle``) gets the profile's section there
(:data:`SHARED_SECTIONS`). Setting such a field under ``[services.<name>.params]`` is an error
(it would say the same thing twice); a section a service's ``Config`` rejects (e.g. a world the
simulator cannot build) is reported at the section's line.
"""

from __future__ import annotations

import dataclasses
import enum
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from domain.vehicle import VehicleSpec
from domain.world import WorldSpec
from services.runtime.bus import BusConfig, HubRole
from services.runtime.clock import ClockSource
from services.runtime.config import (
    ConfigError,
    KeyedValueError,
    SourceText,
    build_config,
    config_to_dict,
)
from services.runtime.instance import MAX_INSTANCE, offset_config, offset_endpoint
from services.runtime.registry import ServiceKindError, resolve_kind


class RestartMode(enum.StrEnum):
    NEVER = "never"
    ON_FAILURE = "on-failure"
    ALWAYS = "always"


@dataclass(frozen=True)
class RestartPolicy:
    """Restart a crashed service after ``backoff_initial_s``, doubling up to ``backoff_max_s``;
    give up after ``max_restarts`` restarts within ``window_s`` seconds."""

    policy: RestartMode = RestartMode.ON_FAILURE
    max_restarts: int = 5
    window_s: float = 60.0
    backoff_initial_s: float = 0.5
    backoff_max_s: float = 10.0

    def __post_init__(self) -> None:
        if self.max_restarts < 0 or self.window_s <= 0 or self.backoff_initial_s < 0:
            raise ValueError("restart limits must be non-negative (window positive)")
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError("backoff_max_s must be >= backoff_initial_s")


@dataclass(frozen=True)
class ProfileMeta:
    name: str = "unnamed"
    description: str = ""


@dataclass(frozen=True)
class DeployConfig:
    """``[deploy]``: where this stack sits among others on the same computer.

    ``instance`` (0..39, ``--instance N``, ``--set deploy.instance=N``): every port of the
    profile (the bus hub, fixed listen ports, every ``Port`` parameter: MAVLink, Foxglove) is
    instance 0's and moves by ``N`` (:mod:`services.runtime.instance` states the rule), so
    stacks with different instances run side by side."""

    instance: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.instance <= MAX_INSTANCE:
            raise KeyedValueError("instance", f"must be 0..{MAX_INSTANCE}, got {self.instance}")


@dataclass(frozen=True)
class ClockConfig:
    source: ClockSource = ClockSource.WALL


@dataclass(frozen=True)
class SupervisorConfig:
    """Timeouts of the supervisor [s]."""

    startup_deadline_s: float = 20.0
    """A started service must show its liveliness token within this time."""
    heartbeat_timeout_s: float = 3.0
    """A running service silent this long is hung: it is killed and restarted."""
    stop_grace_s: float = 5.0
    """After SIGINT, wait this long before SIGTERM; as long again before SIGKILL."""
    status_interval_s: float = 2.0
    """How often the terminal status table is redrawn (0: never)."""
    run_root: str = "recordings"
    """Run folders are created here: ``<run_root>/<profile>-<UTC time>/``."""
    standby: bool = False
    """Keep a warm spare process per restartable service (imports done, profile loaded,
    waiting): a restart activates it instead of starting Python (the restart-to-ready time
    drops from seconds to ~0.1-0.3 s), and a new spare starts once the stack is settled."""


@dataclass(frozen=True)
class _ServiceTable:
    kind: str
    depends_on: tuple[str, ...] = ()
    clock: ClockSource | None = None
    restart: RestartPolicy = RestartPolicy()
    startup_deadline_s: float | None = None
    enabled: bool = True
    params: Mapping[str, Any] = field(default_factory=dict)
    topics: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class ServiceSpec:
    """One service of a profile, validated: ``config`` is its typed, frozen parameter tree."""

    name: str
    kind: str
    service_class: type
    config: Any
    depends_on: tuple[str, ...]
    clock: ClockSource
    restart: RestartPolicy
    startup_deadline_s: float
    topics: Mapping[str, str]


@dataclass(frozen=True)
class Profile:
    path: Path
    meta: ProfileMeta
    bus: BusConfig
    clock: ClockConfig
    supervisor: SupervisorConfig
    services: Mapping[str, ServiceSpec]
    """In dependency order (a service comes after everything it depends on)."""
    text: str
    """The TOML text as loaded (with overrides applied in ``overrides``), for the recording."""
    overrides: Mapping[str, Any] = field(default_factory=dict)
    world: WorldSpec = field(default_factory=WorldSpec)
    """The ``[world]`` section: the tunnel (defaults when the profile has none)."""
    vehicle: VehicleSpec = field(default_factory=VehicleSpec)
    """The ``[vehicle]`` section: airframe and sensor mounts (defaults when absent)."""
    deploy: DeployConfig = field(default_factory=DeployConfig)
    """The ``[deploy]`` section: the instance number (its port offset is already applied to
    ``bus`` and every service's ``config``)."""

    def service(self, name: str) -> ServiceSpec:
        try:
            return self.services[name]
        except KeyError:
            raise ConfigError(f"no service {name!r} (profile has {', '.join(self.services)})",
                              self.path) from None

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration tree (defaults filled in), for recording."""
        return {
            "profile": config_to_dict(self.meta),
            "deploy": config_to_dict(self.deploy),
            "bus": config_to_dict(self.bus),
            "clock": config_to_dict(self.clock),
            "supervisor": config_to_dict(self.supervisor),
            "world": config_to_dict(self.world),
            "vehicle": config_to_dict(self.vehicle),
            "services": {
                n: {"kind": s.kind, "depends_on": list(s.depends_on), "clock": s.clock.value,
                    "restart": config_to_dict(s.restart),
                    "startup_deadline_s": s.startup_deadline_s,
                    "params": config_to_dict(s.config), "topics": dict(s.topics)}
                for n, s in self.services.items()
            },
        }


_TOP_KEYS = {"profile", "deploy", "bus", "clock", "supervisor", "world", "vehicle", "services"}

SHARED_SECTIONS: Mapping[type, str] = types.MappingProxyType(
    {WorldSpec: "world", VehicleSpec: "vehicle"})
"""Profile-level sections handed to services, by the type of the ``Config`` field that takes
them (see the module docstring)."""


def shared_fields(config_cls: type) -> dict[str, str]:
    """``{field name: section}`` of the top-level fields of ``config_cls`` (a ``Config``
    dataclass) that take a profile-level section."""
    if not dataclasses.is_dataclass(config_cls):
        return {}
    hints = typing.get_type_hints(config_cls)
    return {f.name: SHARED_SECTIONS[hints[f.name]] for f in dataclasses.fields(config_cls)
            if hints.get(f.name) in SHARED_SECTIONS}


def _set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = data
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"cannot set {dotted}: {p} is not a table")
    node[parts[-1]] = value


def _shared_key(message: str, sections: list[str], shared: Mapping[str, Any]) -> str:
    """The dotted key a service's complaint about a shared section is about: ``world.length_m``
    when the message starts with a field of ``[world]``, else the section itself."""
    first = re.split(r"[\s:]", message.strip(), maxsplit=1)[0]
    for sec in sections:
        names = {f.name for f in dataclasses.fields(shared[sec])}
        if first in names:
            return f"{sec}.{first}"
    return sections[0]


def parse_override(text: str) -> tuple[str, Any]:
    """``services.nav.params.speed_mps=3.5`` -> (key, 3.5); the value is parsed as TOML."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"override {text!r} is not KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare string
    return key.strip(), value


def load_profile(path: str | Path, overrides: Mapping[str, Any] | None = None, *,
                 check_files: bool = True) -> Profile:
    """Read and fully validate a profile; ``overrides`` maps dotted keys to values.

    ``check_files=False``: do not require the files the profile names (``ExistingFile``
    fields) to exist, e.g. to make the keys a profile's ``[bus.tls]`` will name."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError("profile file not found", path)
    text = path.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        line = getattr(exc, "lineno", None)  # Python >= 3.14; before, only in the message
        if line is None and (m := re.search(r"\(at line (\d+),", str(exc))):
            line = int(m.group(1))
        raise ConfigError(f"not valid TOML: {exc}", path, line) from None
    for key, value in (overrides or {}).items():
        _set_dotted(data, key, value)
    src = SourceText.from_text(path, text)

    for key in data:
        if key not in _TOP_KEYS:
            raise ConfigError(f"unknown section (known: {', '.join(sorted(_TOP_KEYS))})",
                              path, src.line_of(key), key)

    def section(name: str, cls: type) -> Any:
        table = data.get(name, {})
        if not isinstance(table, dict):
            raise ConfigError("expected a table", path, src.line_of(name), name)
        return build_config(cls, table, source=src, prefix=name, check_files=check_files)

    meta = section("profile", ProfileMeta)
    deploy = section("deploy", DeployConfig)
    instance = deploy.instance
    bus = section("bus", BusConfig)
    if instance:  # the one place ports move (services.runtime.instance)
        bus = dataclasses.replace(bus, hub=offset_endpoint(bus.hub, instance),
                                  listen=tuple(offset_endpoint(e, instance) for e in bus.listen))
    clock = section("clock", ClockConfig)
    sup = section("supervisor", SupervisorConfig)
    world = section("world", WorldSpec)
    vehicle = section("vehicle", VehicleSpec)
    shared = {"world": world, "vehicle": vehicle}
    if bus.hub_role is HubRole.HOST:
        raise ConfigError("hub_role 'host' is the supervisor's; services use auto/connect",
                          path, src.line_of("bus.hub_role"), "bus.hub_role")

    services_raw = data.get("services", {})
    if not isinstance(services_raw, dict):
        raise ConfigError("expected a table of services", path, src.line_of("services"),
                          "services")
    specs: dict[str, ServiceSpec] = {}
    disabled: set[str] = set()
    for name, table in services_raw.items():
        where = f"services.{name}"
        if not isinstance(table, dict):
            raise ConfigError("expected a table", path, src.line_of(where), where)
        st = build_config(_ServiceTable, table, source=src, prefix=where,
                          check_files=check_files)
        if not st.enabled:
            disabled.add(name)
            continue
        try:
            cls = resolve_kind(st.kind)
        except ServiceKindError as exc:
            raise ConfigError(str(exc), path, src.line_of(f"{where}.kind"),
                              f"{where}.kind") from None
        takes = shared_fields(cls.Config)
        for fname, sec in takes.items():
            if fname in st.params:
                key = f"{where}.params.{fname}"
                raise ConfigError(f"the {sec} is the profile's [{sec}] section, not a parameter "
                                  "of one service (write it there once)",
                                  path, src.line_of(key), key)
        config = build_config(cls.Config, dict(st.params), source=src, prefix=f"{where}.params",
                              check_files=check_files)
        if takes:
            try:
                config = dataclasses.replace(
                    config, **{fname: shared[sec] for fname, sec in takes.items()})
            except (ValueError, TypeError) as exc:
                key = _shared_key(str(exc), sorted(set(takes.values())), shared)
                raise ConfigError(f"{exc} (as {st.kind} {name!r} needs it)", path,
                                  src.line_of(key) if key.split(".")[0] in data else None,
                                  key) from None
        try:
            config = offset_config(config, instance)
        except ValueError as exc:
            raise ConfigError(str(exc), path, src.line_of("deploy.instance"),
                              "deploy.instance") from None
        roles = set(cls.inputs) | set(cls.outputs)
        for role in st.topics:
            if role not in roles:
                raise ConfigError(
                    f"{st.kind} has no topic role {role!r} (roles: {', '.join(sorted(roles))})",
                    path, src.line_of(f"{where}.topics.{role}"), f"{where}.topics.{role}")
        specs[name] = ServiceSpec(
            name=name, kind=st.kind, service_class=cls, config=config,
            depends_on=st.depends_on, clock=st.clock or clock.source, restart=st.restart,
            startup_deadline_s=st.startup_deadline_s or sup.startup_deadline_s,
            topics=types.MappingProxyType(dict(st.topics)),
        )

    for name, spec in list(specs.items()):
        if disabled & set(spec.depends_on):  # a disabled service is simply not waited for
            specs[name] = spec = dataclasses.replace(
                spec, depends_on=tuple(d for d in spec.depends_on if d not in disabled))
        for dep in spec.depends_on:
            if dep not in specs:
                key = f"services.{name}.depends_on"
                raise ConfigError(f"depends on {dep!r}, which is not a service of this profile",
                                  path, src.line_of(key), key)
    ordered = _dependency_order(specs, path, src)
    return Profile(path=path, meta=meta, bus=bus, clock=clock, supervisor=sup,
                   services=types.MappingProxyType({n: specs[n] for n in ordered}), text=text,
                   overrides=types.MappingProxyType(dict(overrides or {})), world=world,
                   vehicle=vehicle, deploy=deploy)


def _dependency_order(specs: Mapping[str, ServiceSpec], path: Path, src: SourceText) -> list[str]:
    order: list[str] = []
    state: dict[str, int] = {}  # 1 visiting, 2 done

    def visit(name: str, chain: list[str]) -> None:
        if state.get(name) == 2:
            return
        if state.get(name) == 1:
            cycle = " -> ".join([*chain[chain.index(name):], name])
            key = f"services.{name}.depends_on"
            raise ConfigError(f"dependency cycle {cycle}", path, src.line_of(key), key)
        state[name] = 1
        for dep in specs[name].depends_on:
            visit(dep, [*chain, name])
        state[name] = 2
        order.append(name)

    for name in specs:
        visit(name, [])
    return order


def replace_bus(profile: Profile, **changes: Any) -> Profile:
    """A copy of ``profile`` with bus settings changed (tests pick a free hub port)."""
    return dataclasses.replace(profile, bus=dataclasses.replace(profile.bus, **changes))
