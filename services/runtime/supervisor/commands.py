"""``adit launch``, ``adit check`` and ``adit service`` (arguments defined in services.tools.cli).

* ``adit launch deploy/<profile>.toml [--duration S] [--run-dir DIR] [--no-status]
  [--set KEY=VALUE ...]``: validate the profile, then run every service as its own supervised
  process (:class:`services.runtime.supervisor.runner.Supervisor`). Exit status 0 after a clean stop
  (``--duration`` elapsed, Ctrl-C / SIGTERM, or every service exited cleanly); 1 when a service
  exhausted its restart policy ("gave up": that stops the whole stack) or the bus hub could not
  be hosted; 2 for a profile error (printed with file and line).
* ``adit check PROFILE...``: validate each profile and print its services in start order;
  exit 2 if any profile is invalid.
* ``adit service NAME --profile P``: run one service in this process (what the supervisor's
  children and the systemd units run); exit status 78 (EX_CONFIG) for a configuration error,
  which the supervisor does not retry.

``adit check`` and ``adit launch`` also check that every file a profile names exists (fields
typed :data:`~services.runtime.config.ExistingFile`: the world's mesh and design files, ...)
and, with ``[bus.tls]``, that the CA and every process's certificate and key are there.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from services.runtime.config import ConfigError, SourceText
from services.runtime.instance import instance_overrides
from services.runtime.profile import Profile, load_profile, parse_override


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    out = instance_overrides(args)
    out.update(parse_override(text) for text in getattr(args, "overrides", []) or [])
    return out


def launch(args: argparse.Namespace) -> int:
    from services.runtime.supervisor.runner import Supervisor

    profile = load_profile(args.profile, _overrides(args))
    check_bus_files(profile)
    supervisor = Supervisor(profile, run_dir=args.run_dir, duration_s=args.duration,
                            show_status=not args.no_status)
    return supervisor.run()


def check_bus_files(profile: Profile) -> None:
    """With ``[bus.tls]``: every process of the profile (its services and the supervisor) has
    its certificate and key in ``certs_dir``; a ConfigError names the first one missing."""
    from services.runtime.security import SUPERVISOR_IDENTITY

    tls = profile.bus.tls
    if not tls.enabled:
        return
    src = SourceText.from_text(profile.path, profile.text)
    for ident in (SUPERVISOR_IDENTITY, *profile.services):
        for f in tls.cert_files(ident):
            if not f.is_file():
                raise ConfigError(f"{ident}'s {'key' if f.suffix == '.key' else 'certificate'} "
                                  f"not found: {f} ({f.absolute()}); make it with adit keys "
                                  f"--out {tls.certs_dir} --profile {profile.path}",
                                  profile.path, src.line_of("bus.tls.certs_dir"),
                                  "bus.tls.certs_dir")


def describe_order(profile: Profile) -> list[str]:
    """One line per service, in start order: ``1. listener  (listener)  after talker``."""
    width = max((len(n) for n in profile.services), default=0)
    lines = []
    for i, (name, spec) in enumerate(profile.services.items(), start=1):
        after = f"  after {', '.join(spec.depends_on)}" if spec.depends_on else ""
        lines.append(f"  {i}. {name:<{width}}  ({spec.kind}, restart {spec.restart.policy.value})"
                     f"{after}")
    return lines


def check(args: argparse.Namespace) -> int:
    overrides = _overrides(args)
    status = 0
    for path in args.profile:
        try:
            profile = load_profile(path, overrides)
            check_bus_files(profile)
        except ConfigError as exc:
            print(f"adit check: {exc}", file=sys.stderr)
            status = 2
            continue
        print(f"{path}: ok, {len(profile.services)} service(s) in start order:")
        for line in describe_order(profile):
            print(line)
    return status


FULL_PROFILE_KINDS = frozenset({"recorder", "foxglove_bridge"})
"""Service kinds that read the whole profile (the recorder writes every service's resolved
configuration into each file): they load it whole."""


def lean_overrides(path: str | Path, name: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """``overrides`` plus ``services.<other>.enabled = false`` for every other service of the
    profile, so that loading it imports and validates service ``name``'s class only.

    A per-service daemon needs nothing of the others, and resolving every kind imports the
    whole stack (the simulator's pybullet and cv2, the EKF's scipy, the MPC's osqp): ~1.2 s of
    CPU at every start and restart on this machine, for a profile the supervisor (or
    ``adit check``) has already validated whole. Left as it is (the whole profile loads) when
    the TOML does not parse (the load names the error), when ``name`` is not one of its
    services, when the service's kind reads the whole profile (:data:`FULL_PROFILE_KINDS`),
    and when the bus's access control is on (its list is derived from every service's
    wiring)."""
    import tomllib

    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return overrides
    services = data.get("services")
    if not isinstance(services, dict) or not isinstance(services.get(name), dict):
        return overrides
    kind = overrides.get(f"services.{name}.kind", services[name].get("kind"))
    bus = data.get("bus") if isinstance(data.get("bus"), dict) else {}
    tls = bus.get("tls") if isinstance(bus.get("tls"), dict) else {}
    # TLS on (a root CA): the access-control list may be on too; not worth telling apart
    secured = bool(tls.get("root_ca")) or any(k.startswith("bus.") for k in overrides)
    if kind in FULL_PROFILE_KINDS or secured:
        return overrides
    return {**overrides, **{f"services.{other}.enabled": False for other in services
                            if other != name}}


def service(args: argparse.Namespace) -> int:
    """Exit status: see :mod:`services.runtime.daemon` (78 for a configuration error)."""
    from services.runtime.daemon import report_config_error, run_service

    overrides = _overrides(args)
    try:
        profile = load_profile(args.profile, lean_overrides(args.profile, args.name, overrides))
        profile.service(args.name)  # a ConfigError naming the known services
    except ConfigError as exc:
        return report_config_error(exc, args.name)
    return run_service(profile, args.name, run_dir=Path(args.run_dir) if args.run_dir else None,
                       grace_s=profile.supervisor.stop_grace_s)
