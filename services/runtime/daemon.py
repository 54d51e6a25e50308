"""Run one service of a profile as its own OS process (a per-service daemon).

``adit service NAME --profile deploy/x.toml`` and the supervisor both come here; systemd units
in ``deploy/systemd/`` call the same command.

**Exit status.** 0 after a clean stop, 1 after a failure (a crash: the supervisor's restart
policy applies), :data:`EXIT_CONFIG` (78, ``EX_CONFIG`` of sysexits.h) for a configuration
error: the profile does not load, or the service's setup rejects its configuration (a
:class:`~services.runtime.config.ConfigError`, a missing or malformed file, a ValueError raised
by setup). Restarting cannot fix those, so the supervisor does not retry them; the last line
this process writes to stderr then starts with :data:`CONFIG_ERROR_PREFIX` and names the file
and key. The process stops cleanly on SIGINT/SIGTERM
(finishing the current callback, running the service's teardown, closing the bus) and also when
its parent supervisor dies (Linux parent-death signal, plus a ``getppid`` check), so no service
outlives a crashed or SIGKILLed supervisor.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import queue
import signal
import sys
import threading
import time
from pathlib import Path

from messages.codec import DecodeError
from messages.system import LogLine
from messages.topics import log_topic
from services.runtime.bus import Bus, HubRole
from services.runtime.config import EXIT_CONFIG, ConfigError
from services.runtime.profile import Profile
from services.runtime.security import process_bus_config
from services.runtime.service import BusLogHandler, ServiceContext, make_clock

ENV_SUPERVISED = "ADIT_SUPERVISED"
"""Set by the supervisor: the service must die with it."""
ENV_STANDBY = "ADIT_STANDBY"
"""Set by the supervisor on a standby (a warm spare): load and import everything, then wait
for a line on stdin before opening the bus (EOF: exit 0 without starting)."""
ENV_SUPERVISOR_PID = "ADIT_SUPERVISOR_PID"
"""Set by the supervisor to its pid: the parent this service must die with. Compared with
``os.getppid()`` instead of the parent seen at start-up, which is already init (or a subreaper)
when the supervisor died before the service got this far."""

_PR_SET_PDEATHSIG = 1
EXIT_OK = 0
EXIT_FAILED = 1
CONFIG_ERROR_PREFIX = "adit: configuration error: "
"""Starts the stderr line that says which configuration error ended the process."""


def is_config_error(exc: BaseException) -> bool:
    """Whether ``exc``, raised while a service was set up, is its configuration's fault:
    a ConfigError, a missing file (FileNotFoundError, NotADirectoryError, IsADirectoryError;
    ``domain.errors.WorldFileNotFoundError`` is one), or a ValueError (a bad value, a malformed
    file: ``domain.errors.MalformedWorldFileError``), but not a bus message that failed to
    decode (a DecodeError is a ValueError too, and comes from a peer, not the profile), and not
    a missing ``/dev/...`` device (hardware that may still appear)."""
    if isinstance(exc, ConfigError):
        return True
    if isinstance(exc, FileNotFoundError | NotADirectoryError | IsADirectoryError):
        # a device node that is not there yet (a USB serial port still enumerating) is
        # hardware, not configuration: that one is retried
        return not str(getattr(exc, "filename", "") or "").startswith("/dev/")
    return isinstance(exc, ValueError) and not isinstance(exc, DecodeError)


def report_config_error(exc: BaseException, name: str | None = None) -> int:
    """Write the configuration error as the last stderr line; return :data:`EXIT_CONFIG`."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    who = f"{name}: " if name else ""
    print(f"{CONFIG_ERROR_PREFIX}{who}{text}", file=sys.stderr, flush=True)
    return EXIT_CONFIG


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """Ask Linux to send ``sig`` to this process when its parent dies (no-op elsewhere)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def configure_logging(name: str, level: int = logging.INFO) -> None:
    logging.basicConfig(
        level=level, stream=sys.stderr, force=True,
        format=f"%(asctime)s.%(msecs)03d %(levelname)-7s {name}: %(message)s",
        datefmt="%H:%M:%S",
    )


def _supervisor_pid() -> int:
    try:
        return int(os.environ[ENV_SUPERVISOR_PID])
    except (KeyError, ValueError):
        return os.getppid()


def wait_for_activation(name: str) -> bool:
    """A standby's wait: everything is imported and the profile loaded; block until the
    supervisor writes a line to stdin (True) or closes it (False). A restart then costs the
    bus session, the service's setup and its liveliness token, not a Python start and its
    imports (0.3-1.3 s of CPU per onboard service on this machine, seconds under load). The
    supervisor's death ends the wait through the parent-death signal (or the closed pipe)."""
    logging.getLogger(name).info("standby: loaded, waiting to be activated")
    try:
        line = sys.stdin.readline()
    except (OSError, ValueError):
        return False
    if not line:
        return False
    logging.getLogger(name).info("standby: activated")
    return True


def run_service(profile: Profile, name: str, run_dir: Path | None = None,
                hub_role: HubRole | None = None, grace_s: float = 5.0) -> int:
    """Run service ``name`` until a stop signal; returns the process exit status."""
    spec = profile.service(name)
    supervised = os.environ.get(ENV_SUPERVISED) == "1"
    parent = _supervisor_pid() if supervised else os.getppid()
    configure_logging(name)
    if supervised:
        die_with_parent(signal.SIGTERM)
        if os.getppid() != parent:  # it died before the parent-death signal was armed
            logging.getLogger(name).error("supervisor (pid %d) already gone: not starting", parent)
            return EXIT_FAILED
    if os.environ.get(ENV_STANDBY) == "1" and not wait_for_activation(name):
        return EXIT_OK
    role = hub_role or (HubRole.CONNECT if supervised else profile.bus.hub_role)
    try:
        bus = Bus(process_bus_config(profile, name, role))
    except ConfigError as exc:  # e.g. this service's certificate is missing
        return report_config_error(exc, name)
    try:
        service = spec.service_class(ServiceContext(
            name=name, config=spec.config, bus=bus, clock=make_clock(spec.clock),
            topics=spec.topics, run_dir=run_dir, profile=profile))
    except Exception as exc:
        with contextlib.suppress(Exception):
            bus.close()
        if is_config_error(exc):
            return report_config_error(exc, name)
        raise

    # everything else this process logs (the runtime, libraries) goes on the bus too; the
    # service's own logger has its own handler (installed by the executor)
    root_handler = BusLogHandler(bus.publisher(log_topic(name).name, LogLine), name,
                                 skip_prefix=f"adit.{name}")
    root_handler.setLevel(logging.INFO)
    logging.getLogger().addHandler(root_handler)

    signals: queue.SimpleQueue[int] = queue.SimpleQueue()

    def on_signal(signum: int, _frame: object) -> None:
        # Only a reentrant put here: handlers can run nested (a SIGKILLed multi-threaded
        # supervisor sends the parent-death signal once per exiting thread, as the child is
        # handed from thread to thread), so taking a lock here (Event.set) could deadlock on
        # a lock the interrupted code, or the interrupted handler, holds.
        signals.put(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    worker = threading.Thread(target=service._executor, name=f"svc-{name}", daemon=True)
    worker.start()
    deadline = None
    while not service.wait_stopped(0):
        why = None
        try:
            why = f"{signal.Signals(signals.get(timeout=0.1)).name} received"
        except queue.Empty:
            if supervised and os.getppid() != parent:
                why = "supervisor gone"
        if why is not None and deadline is None:
            logging.getLogger(name).info("%s: stopping", why)
            service.request_stop()
            deadline = time.monotonic() + grace_s
        if deadline is not None and time.monotonic() > deadline:
            logging.getLogger(name).error("did not stop within %.1f s: exiting", grace_s)
            os._exit(EXIT_FAILED)
    error = service.exit_error
    config_error = (error is not None and service.failed_in_setup
                    and is_config_error(error))
    logging.getLogger(name).info("stopped%s", " after a configuration error" if config_error
                                 else " after failure" if error is not None else "")
    logging.getLogger().removeHandler(root_handler)
    with contextlib.suppress(Exception):
        bus.close()
    if config_error:
        assert error is not None
        return report_config_error(error, name)
    return EXIT_FAILED if error is not None else EXIT_OK
