"""The instance number (``[deploy] instance``, ``--instance N``): every port of a profile + N."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from services.runtime.config import ConfigError
from services.runtime.instance import (
    MAX_INSTANCE,
    Port,
    config_ports,
    offset_config,
    offset_endpoint,
    offset_port,
)
from services.runtime.profile import load_profile
from services.tools.cli import build_parser
from services.tools.mission_cli import mission_overrides
from services.tools.sim_cli import sim_overrides
from tests.harness.net import profile_ports

ROOT = Path(__file__).resolve().parents[3]
PROFILES = sorted((ROOT / "deploy").glob("*.toml"))


def test_rule_adds_the_instance_and_keeps_zero():
    assert offset_port(14540, 0) == 14540
    assert offset_port(14540, 3) == 14543
    assert offset_port(0, 5) == 0  # any free port / no fixed peer stays so
    with pytest.raises(ValueError, match=r"instance must be 0\.\.39"):
        offset_port(14540, MAX_INSTANCE + 1)
    with pytest.raises(ValueError, match="not a port"):
        offset_port(65535, 1)


def test_zenoh_endpoints():
    assert offset_endpoint("tcp/127.0.0.1:7447", 2) == "tcp/127.0.0.1:7449"
    assert offset_endpoint("tcp/127.0.0.1:0", 2) == "tcp/127.0.0.1:0"
    assert offset_endpoint("tls/[::1]:7447#iface=lo", 1) == "tls/[::1]:7448#iface=lo"
    assert offset_endpoint("unixsock-stream/tmp/x.sock", 4) == "unixsock-stream/tmp/x.sock"


@dataclass(frozen=True)
class _Inner:
    port: Port = 100
    other: int = 7


@dataclass(frozen=True)
class _Outer:
    a: Port = 10
    b: Port = 0
    plain: int = 5000
    inner: _Inner = field(default_factory=_Inner)


def test_offset_walks_nested_port_fields_only():
    c = offset_config(_Outer(), 3)
    assert (c.a, c.b, c.plain, c.inner.port, c.inner.other) == (13, 0, 5000, 103, 7)
    assert offset_config(c, 0) is c
    assert config_ports(_Outer()) == [("a", 10), ("inner.port", 100)]


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.name)
def test_every_port_of_every_profile_moves_and_instances_never_share_one(path: Path):
    """Two instances of a profile share no port (nor bind one the other sends to); every
    fixed port moves by N and the ephemeral listen port stays ephemeral."""
    base = load_profile(path, check_files=False)
    ports0 = dict(profile_ports(base))
    seen: dict[int, tuple[int, str]] = {}
    for n in (0, 1, 2, MAX_INSTANCE):
        prof = load_profile(path, {"deploy.instance": n}, check_files=False)
        assert prof.deploy.instance == n
        ports = dict(profile_ports(prof))
        assert ports.keys() == ports0.keys()
        for key, p in ports.items():
            assert p == ports0[key] + n, key
            # the bridge binds what the FCU sends to: one port in two roles of one instance
            other = seen.get(p)
            assert other is None or other[0] == n, (key, p, other)
            seen[p] = (n, key)
        assert prof.bus.listen == base.bus.listen  # tcp/127.0.0.1:0: any free port


def test_mission_profile_ports_by_instance():
    prof = load_profile(ROOT / "deploy" / "mission.toml",
                        {"deploy.instance": 2, "services.foxglove.enabled": True})
    fcu, br = prof.services["fcu"].config, prof.services["mavlink_bridge"].config
    assert prof.bus.hub == "tcp/127.0.0.1:7449"
    assert (fcu.api_remote_port, fcu.api_bind_port) == (14542, 14582)
    assert (fcu.nuc_bind_port, fcu.nuc_remote_port) == (14282, 14032)
    assert (br.udp_bind_port, br.udp_remote_port) == (14032, 14282)  # the same link, crossed
    assert prof.services["foxglove"].config.port == 8767
    assert prof.to_dict()["deploy"] == {"instance": 2}
    assert prof.to_dict()["services"]["fcu"]["params"]["api_remote_port"] == 14542


def test_bad_instance_names_the_key(tmp_path: Path):
    with pytest.raises(ConfigError, match=r"deploy.instance: must be 0..39, got 40"):
        load_profile(ROOT / "deploy" / "mission.toml", {"deploy.instance": 40})
    p = tmp_path / "x.toml"
    p.write_text('[deploy]\ninstance = "one"\n')
    with pytest.raises(ConfigError, match=r"x.toml:2: deploy.instance: expected an integer"):
        load_profile(p)


def test_commands_take_instance():
    parser = build_parser()
    args = parser.parse_args(["mission", "--instance", "3", "--length", "20"])
    ov = mission_overrides(args, ROOT / "deploy" / "mission.toml")
    assert ov["deploy.instance"] == 3
    args = parser.parse_args(["sim", "-i", "4"])
    assert sim_overrides(args, ROOT / "deploy" / "sim.toml")["deploy.instance"] == 4
    assert parser.parse_args(["launch", "deploy/mission.toml", "--instance", "5"]).instance == 5
    assert parser.parse_args(["mission"]).instance is None  # the profile's


def test_run_dirs_of_instances_started_together(tmp_path: Path):
    from services.runtime.supervisor.runner import prepare_run_dir

    over = {"supervisor.run_root": str(tmp_path)}
    p0 = load_profile(ROOT / "deploy" / "chatter.toml", over)
    p1 = load_profile(ROOT / "deploy" / "chatter.toml", {**over, "deploy.instance": 1})
    a, b, c = (prepare_run_dir(p, now=0.0) for p in (p0, p0, p1))
    assert len({a, b, c}) == 3
    assert c.name.startswith("chatter-i1-")
