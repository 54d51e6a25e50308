"""The supervisor's shell: processes, pipes, signals, the bus hub, the terminal.

:class:`Supervisor` owns one :class:`~services.runtime.supervisor.core.StackCore` and carries out
its
actions. Everything happens on the **main thread**: it spawns every child (Linux delivers a
child's parent-death signal when the parent *thread* that forked it exits, so a child spawned
from a worker thread would be killed when that thread ends), polls the children for exit, and
handles SIGINT/SIGTERM/SIGHUP. Other threads only hand events over a queue: Zenoh's callback
threads (liveliness tokens, heartbeats) and one reader thread per child, which copies the
child's stdout+stderr into ``<run_dir>/logs/<name>.log``.

Each child runs ``python -m services.tools.cli service NAME --profile <run_dir>/profile.toml
--run-dir <run_dir> [--set KEY=VALUE ...]`` in a new session (its own process group, so
signals go to the whole group and a terminal's Ctrl-C reaches only the supervisor), with
``ADIT_SUPERVISED=1`` and ``ADIT_SUPERVISOR_PID`` in its environment: ``services.runtime.daemon``
arms
a parent-death signal and also checks the parent pid, so no child outlives a SIGKILLed or
crashed supervisor. On a normal exit the supervisor SIGKILLs any group still alive.

``[supervisor] standby = true``: once the stack is settled (nothing starting or waiting to
restart), the supervisor starts one warm spare per restartable service, one a second: the same
command with ``ADIT_STANDBY=1``, which imports everything and loads the profile, then waits on
its stdin (:func:`services.runtime.daemon.wait_for_activation`). A restart writes a line to the
spare instead of starting Python (0.1-0.4 s kill-to-ready instead of seconds; a new spare
follows), and the stack's stop kills the spares.

One signal (Ctrl-C, ``kill``) stops the stack in reverse dependency order (SIGINT, then SIGTERM
after ``stop_grace_s``, then SIGKILL after as long again); a second signal, more than half a
second after the first, SIGKILLs every service at once.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import queue
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, TextIO

import services
from messages import codec as _codec
from messages.common import LogLevel
from messages.system import Heartbeat, LogLine
from messages.topics import ALIVE_PREFIX, HEALTH_PREFIX, alive_key, health_topic, log_topic
from services.runtime.bus import Bus, BusError, BusMode, HubRole, RawSample
from services.runtime.config import EXIT_CONFIG, ConfigError
from services.runtime.daemon import (
    CONFIG_ERROR_PREFIX,
    ENV_STANDBY,
    ENV_SUPERVISED,
    ENV_SUPERVISOR_PID,
)
from services.runtime.profile import Profile, RestartMode
from services.runtime.security import SUPERVISOR_IDENTITY, process_bus_config
from services.runtime.supervisor import core, status

ENV_RUN_DIR = "ADIT_RUN_DIR"
LOOP_PERIOD_S = 0.05
"""The longest the main loop waits for an event before it polls the children and ticks."""
STATUS_FILE_PERIOD_S = 0.25
STATUS_FILE = "status.json"
FORCE_DEBOUNCE_S = 0.5
"""A second signal within this time of the first is a double key press, not a second request."""
STANDBY_SPACING_S = 1.0
"""``[supervisor] standby``: at most one new standby is started per this many seconds (each
costs a Python start's CPU), and only while no service is starting or waiting to restart."""
STANDBY_MAX_FAILURES = 3
"""A service whose standbys exited on their own this many times gets no more standbys."""


def profile_name(profile: Profile) -> str:
    """The profile's ``[profile] name``, else its file name without ``.toml``."""
    name = profile.meta.name if profile.meta.name != "unnamed" else profile.path.stem
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name) or "profile"


def toml_value(value: Any) -> str:
    """A value as TOML text (for forwarding ``--set`` overrides to the children)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}"
                               for k, v in value.items()) + "}"
    raise TypeError(f"cannot write {value!r} as TOML")


def override_args(overrides: Mapping[str, Any]) -> list[str]:
    """``{"a.b": 3}`` -> ``["--set", "a.b=3"]``."""
    args: list[str] = []
    for key, value in overrides.items():
        args += ["--set", f"{key}={toml_value(value)}"]
    return args


def prepare_run_dir(profile: Profile, run_dir: str | Path | None = None,
                    now: float | None = None) -> Path:
    """Create the run folder (``logs/``, ``profile.toml``, ``config.json``); return its path.

    Default: ``<run_root>/<profile>-<UTC yyyymmdd-hhmmss>/`` (``<profile>-i<N>-<time>`` for
    instance N > 0; with ``-1``, ``-2``... if taken: the folder is claimed with an exclusive
    ``mkdir``, so two stacks started in the same second get one each).
    """
    if run_dir is None:
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(now))
        inst = f"-i{profile.deploy.instance}" if profile.deploy.instance else ""
        base = Path(profile.supervisor.run_root) / f"{profile_name(profile)}{inst}-{stamp}"
        base.parent.mkdir(parents=True, exist_ok=True)
        path, i = base, 1
        while True:
            try:
                path.mkdir()
                break
            except FileExistsError:
                path, i = base.with_name(f"{base.name}-{i}"), i + 1
    else:
        path = Path(run_dir)
    path = path.resolve()
    (path / "logs").mkdir(parents=True, exist_ok=True)
    (path / "profile.toml").write_text(profile.text)
    (path / "config.json").write_text(json.dumps(profile.to_dict(), indent=2, default=str) + "\n")
    return path


class _LogFile:
    """One service's log file, shared by successive reader threads and the supervisor's notes."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f: IO[bytes] | None = open(path, "ab", buffering=0)  # noqa: SIM115 - long-lived
        self._lock = threading.Lock()

    def write(self, data: bytes) -> None:
        with self._lock:
            if self._f is not None:
                self._f.write(data)

    def last_line_starting(self, prefix: str, tail_bytes: int = 65536) -> str:
        """The last line of the file that starts with ``prefix`` (searching its last
        ``tail_bytes``), or ""."""
        with self._lock:
            try:
                with open(self.path, "rb") as f:
                    f.seek(max(0, f.seek(0, os.SEEK_END) - tail_bytes))
                    tail = f.read().decode(errors="replace")
            except OSError:
                return ""
        for line in reversed(tail.splitlines()):
            if line.startswith(prefix):
                return line.strip()
        return ""

    def note(self, text: str) -> None:
        stamp = status.format_event(time.time(), "supervisor", None, text, utc=True)
        self.write(f"---- {stamp}\n".encode())

    def close(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.close()
                self._f = None


def _pump(stream: IO[bytes], sink: _LogFile) -> None:
    """Copy a child's output into its log file, line by line, until EOF."""
    try:
        for line in iter(stream.readline, b""):
            sink.write(line)
    except (OSError, ValueError):
        pass
    finally:
        with contextlib.suppress(OSError):
            stream.close()


@dataclass
class _Child:
    name: str
    proc: subprocess.Popen[bytes]
    pgid: int
    reader: threading.Thread


@dataclass
class _Health:
    heartbeat: Heartbeat
    t: float


class Supervisor:
    """Runs a profile's services as supervised processes; :meth:`run` returns the exit status.

    ``run_dir``: the run folder (default: a new one under ``[supervisor] run_root``).
    ``duration_s``: stop after this long. ``show_status``: draw the status table when ``out``
    is a terminal (otherwise every event is printed as a line).
    """

    def __init__(self, profile: Profile, *, run_dir: str | Path | None = None,
                 duration_s: float | None = None, show_status: bool = True,
                 out: TextIO | None = None) -> None:
        if profile.bus.mode is not BusMode.PEER:
            raise ConfigError(f"launch runs services as processes: it needs [bus] mode = "
                              f"\"peer\" (not {profile.bus.mode.value!r})", profile.path)
        if core.SUPERVISOR in profile.services:
            raise ConfigError(f"a service may not be called {core.SUPERVISOR!r}", profile.path)
        self.profile = profile
        self.core = core.StackCore.from_profile(profile)
        self.duration_s = duration_s
        self.out = out if out is not None else sys.stdout
        interval = profile.supervisor.status_interval_s
        self._table = bool(show_status and interval > 0 and _isatty(self.out))
        self._interval = interval
        self._requested_run_dir = run_dir
        self.run_dir: Path | None = None
        self.bus: Bus | None = None
        self._events: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        self._children: dict[str, _Child] = {}
        self._readers: list[threading.Thread] = []
        self._health: dict[str, _Health] = {}
        self._logs: dict[str, _LogFile] = {}
        self._log: TextIO | None = None
        self._log_pub: Any = None
        self._recent: deque[str] = deque(maxlen=6)
        self._drawn_lines = 0
        self._last_draw = -math.inf
        self._first_signal: float | None = None
        self._t0 = 0.0
        self._env: dict[str, str] = {}
        self._hb_codec = _codec.codec_for(Heartbeat)
        self._standbys: dict[str, _Child] = {}
        self._standby_failures: dict[str, int] = {}
        self._next_standby = 0.0
        self._hb_encoding = _codec.zenoh_encoding(self._hb_codec)

    # ------------------------------------------------------------------ public
    def command(self, name: str) -> list[str]:
        """The command line of service ``name``'s process."""
        assert self.run_dir is not None
        return [sys.executable, "-m", "services.tools.cli", "service", name,
                "--profile", str(self.run_dir / "profile.toml"), "--run-dir", str(self.run_dir),
                *override_args(self.profile.overrides)]

    def run(self) -> int:
        """Start everything, supervise until stopped, stop everything; return the exit status:
        0 after a clean stop (duration, signal, or every service exited cleanly), 1 when a
        service gave up (which stops the stack) or the bus hub could not be hosted."""
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("the supervisor must run on the main thread")
        self.run_dir = prepare_run_dir(self.profile, self._requested_run_dir)
        logs = self.run_dir / "logs"
        self._log = open(logs / "supervisor.log", "a", buffering=1)  # noqa: SIM115
        self._logs = {n: _LogFile(logs / f"{n}.log") for n in self.profile.services}
        self._env = self._child_env()
        handlers = {s: signal.signal(s, self._on_signal)
                    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
        try:
            try:
                self.bus = Bus(process_bus_config(self.profile, SUPERVISOR_IDENTITY,
                                                  HubRole.HOST))
            except (BusError, ConfigError) as exc:
                self._event(core.SUPERVISOR, LogLevel.ERROR, str(exc))
                return 1
            self._attach_bus(self.bus)
            self._event(core.SUPERVISOR, LogLevel.INFO,
                        f"pid {os.getpid()}: {self.profile.path} -> {self.run_dir} "
                        f"(hub {self.profile.bus.hub}, services "
                        f"{', '.join(self.profile.services)})")
            self._loop()
            failed = self.core.failed
            self._event(core.SUPERVISOR, LogLevel.ERROR if failed else LogLevel.INFO,
                        f"exit status {self.core.exit_code}"
                        + (f": gave up on {', '.join(failed)}" if failed else ""))
            return self.core.exit_code
        finally:
            self._kill_all()
            for s, h in handlers.items():
                signal.signal(s, h)
            if self.bus is not None:
                with contextlib.suppress(Exception):
                    self.bus.close()
            for reader in self._readers:
                reader.join(timeout=1.0)
            for log in self._logs.values():
                log.close()
            if self._log is not None:
                self._log.close()

    # ------------------------------------------------------------------ setup
    def _child_env(self) -> dict[str, str]:
        env = dict(os.environ)
        env[ENV_SUPERVISED] = "1"
        env[ENV_SUPERVISOR_PID] = str(os.getpid())
        env[ENV_RUN_DIR] = str(self.run_dir)
        env["PYTHONUNBUFFERED"] = "1"
        root = str(Path(services.__file__).resolve().parent.parent)
        paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
        if root not in paths:
            env["PYTHONPATH"] = os.pathsep.join([root, *paths])
        return env

    def _attach_bus(self, bus: Bus) -> None:
        names = list(self.profile.services)
        alive = {alive_key(bus.vehicle, n): n for n in names}
        health = {bus.key(health_topic(n).name): n for n in names}
        put = self._events.put

        def on_alive(key: str, is_alive: bool) -> None:  # Zenoh thread
            name = alive.get(key)
            if name is not None:
                put(("alive", name, is_alive, time.monotonic()))

        def on_health(sample: RawSample) -> None:  # Zenoh thread
            name = health.get(sample.key)
            if name is not None:
                put(("health", name, sample, time.monotonic()))

        self._log_pub = bus.publisher(log_topic(core.SUPERVISOR).name, LogLine)
        bus.watch_liveliness(bus.key_expr(f"{ALIVE_PREFIX}/*"), on_alive)
        bus.subscribe_raw(bus.key_expr(f"{HEALTH_PREFIX}/*"), on_health)

    def _on_signal(self, signum: int, _frame: object) -> None:
        # main thread, between bytecodes; SimpleQueue.put is reentrant
        self._events.put(("signal", signum, time.monotonic()))

    # ------------------------------------------------------------------ main loop
    def _loop(self) -> None:
        self._t0 = time.monotonic()
        stop_at = None if self.duration_s is None else self._t0 + self.duration_s
        next_file = self._t0
        while True:
            try:
                item = self._events.get(timeout=LOOP_PERIOD_S)
                while True:
                    self._handle(item)
                    item = self._events.get_nowait()
            except queue.Empty:
                pass
            now = time.monotonic()
            self._reap(now)
            if stop_at is not None and now >= stop_at and not self.core.stopping:
                self._apply(self.core.stop(now, f"duration {self.duration_s:g} s reached"))
            self._apply(self.core.tick(now))
            self._keep_standbys(now)
            if self.core.done:
                break
            if now >= next_file:
                self._write_status(now)
                next_file = now + STATUS_FILE_PERIOD_S
            if self._table and now - self._last_draw >= self._interval:
                self._draw(now)
        now = time.monotonic()
        self._write_status(now)
        if self._table:
            self._draw(now)
            self._table = False  # what follows (the exit status) is printed as lines

    def _handle(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        if kind == "health":
            _, name, sample, t = item
            self._on_heartbeat(name, sample, t)
        elif kind == "alive":
            _, name, is_alive, t = item
            self._apply(self.core.ready(name, t) if is_alive else self.core.lost(name, t))
        elif kind == "signal":
            _, signum, t = item
            what = signal.Signals(signum).name
            if self._first_signal is None:
                self._first_signal = t
                self._apply(self.core.stop(t, f"{what} received (again to kill everything)"))
            elif t - self._first_signal > FORCE_DEBOUNCE_S:
                self._apply(self.core.stop(t, f"{what} received again", force=True))

    def _on_heartbeat(self, name: str, sample: RawSample, t: float) -> None:
        if sample.encoding != self._hb_encoding:
            return
        try:
            hb = self._hb_codec.decode(sample.payload)
        except _codec.DecodeError:
            return
        child = self._children.get(name)
        if child is not None and hb.pid == child.proc.pid:
            self._health[name] = _Health(hb, t)
        self._apply(self.core.heartbeat(name, t, hb.pid))

    def _reap(self, now: float) -> None:
        for name, child in list(self._children.items()):
            code = child.proc.poll()
            if code is None:
                continue
            del self._children[name]
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(child.pgid, signal.SIGKILL)  # anything it left in its group
            detail = ""
            if code == EXIT_CONFIG:
                child.reader.join(timeout=1.0)  # the error line is the child's last output
                detail = self._logs[name].last_line_starting(CONFIG_ERROR_PREFIX)
                detail = detail.removeprefix(CONFIG_ERROR_PREFIX).removeprefix(f"{name}: ")
            self._logs[name].note(f"pid {child.proc.pid} {core.describe_exit(code)}")
            self._apply(self.core.exited(name, now, code, detail))

    # ------------------------------------------------------------------ actions
    def _apply(self, actions: Iterable[core.Action]) -> None:
        work = deque(actions)
        while work:
            action = work.popleft()
            if isinstance(action, core.Spawn):
                work.extend(self._spawn(action.name))
            elif isinstance(action, core.Signal):
                self._signal(action.name, action.sig)
            elif isinstance(action, core.Report):
                self._event(action.name, action.level, action.message, action.state)

    def _spawn(self, name: str) -> list[core.Action]:
        now = time.monotonic()
        standby = self._activate_standby(name)
        if standby is not None:
            self._children[name] = standby
            self._health.pop(name, None)
            return self.core.spawned(name, now, standby.proc.pid)
        cmd = self.command(name)
        log = self._logs[name]
        try:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, start_new_session=True,
                                    env=self._env, close_fds=True)
        except OSError as exc:
            return self.core.spawn_failed(name, now, str(exc))
        log.note(f"started pid {proc.pid}: {shlex.join(cmd)}")
        self._children[name] = self._child(name, proc, log)
        self._health.pop(name, None)
        return self.core.spawned(name, now, proc.pid)

    def _child(self, name: str, proc: subprocess.Popen[bytes], log: _LogFile) -> _Child:
        """``proc`` (a started service or its standby) with a thread pumping its output into
        ``log``; finished readers are dropped from the list the shutdown joins."""
        assert proc.stdout is not None
        reader = threading.Thread(target=_pump, args=(proc.stdout, log), name=f"log-{name}",
                                  daemon=True)
        reader.start()
        self._readers = [r for r in self._readers if r.is_alive()]
        self._readers.append(reader)
        return _Child(name, proc, proc.pid, reader)

    # ------------------------------------------------------------------ standbys
    def _keep_standbys(self, now: float) -> None:
        """``[supervisor] standby``: one warm spare per running restartable service (see
        :func:`services.runtime.daemon.wait_for_activation`), started once the stack is
        settled; all dropped when the stack stops."""
        for name, sb in list(self._standbys.items()):
            code = sb.proc.poll()
            if code is not None:
                del self._standbys[name]
                self._standby_failures[name] = self._standby_failures.get(name, 0) + 1
                self._logs[name].note(f"standby pid {sb.proc.pid} {core.describe_exit(code)}")
        if not self.profile.supervisor.standby:
            return
        if self.core.stopping:
            self._drop_standbys()
            return
        machines = self.core.machines.values()
        if now < self._next_standby or any(
                m.state in (core.State.PENDING, core.State.STARTING, core.State.BACKOFF)
                for m in machines):
            return
        for m in machines:
            if (m.state is core.State.RUNNING and m.name not in self._standbys
                    and m.restart.policy is not RestartMode.NEVER
                    and self._standby_failures.get(m.name, 0) < STANDBY_MAX_FAILURES):
                self._start_standby(m.name)
                self._next_standby = now + STANDBY_SPACING_S
                return

    def _start_standby(self, name: str) -> None:
        cmd = self.command(name)
        log = self._logs[name]
        try:
            proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, start_new_session=True,
                                    env={**self._env, ENV_STANDBY: "1"}, close_fds=True)
        except OSError as exc:
            self._standby_failures[name] = self._standby_failures.get(name, 0) + 1
            log.note(f"standby could not start: {exc}")
            return
        log.note(f"standby pid {proc.pid} started")
        self._standbys[name] = self._child(name, proc, log)

    def _activate_standby(self, name: str) -> _Child | None:
        """The standby of ``name``, told to go on (None: there is none, or it is gone)."""
        sb = self._standbys.pop(name, None)
        if sb is None:
            return None
        try:
            if sb.proc.poll() is not None:
                raise OSError("it exited")
            assert sb.proc.stdin is not None
            sb.proc.stdin.write(b"go\n")
            sb.proc.stdin.flush()
            sb.proc.stdin.close()
        except OSError as exc:
            self._logs[name].note(f"standby pid {sb.proc.pid} unusable ({exc}): a cold start")
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(sb.pgid, signal.SIGKILL)
            return None
        self._logs[name].note(f"standby pid {sb.proc.pid} activated")
        return sb

    def _drop_standbys(self) -> None:
        for sb in self._standbys.values():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(sb.pgid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                sb.proc.wait(timeout=5.0)
        self._standbys.clear()

    def _signal(self, name: str, sig: core.Sig) -> None:
        child = self._children.get(name)
        if child is None:
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(child.pgid, getattr(signal, sig.value))

    def _kill_all(self) -> None:
        """Last resort on the way out: SIGKILL every process group still there."""
        self._drop_standbys()
        for child in self._children.values():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(child.pgid, signal.SIGKILL)
        for child in self._children.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.proc.wait(timeout=5.0)
        self._children.clear()

    # ------------------------------------------------------------------ output
    def _event(self, name: str, level: LogLevel, message: str,
               state: core.State | None = None) -> None:
        t = time.time()
        st = None if state is None else state.value
        if self._log is not None:
            line = status.format_event(t, name, st, message, utc=True, level=level.name)
            with contextlib.suppress(OSError, ValueError):
                self._log.write(line + "\n")
        if self._log_pub is not None:
            text = message if name == core.SUPERVISOR else f"{name}: {message}"
            with contextlib.suppress(Exception):
                self._log_pub.publish(LogLine(t_ns=time.time_ns(), level=level, message=text,
                                              name=core.SUPERVISOR))
        line = status.format_event(t, name, st, message)
        if self._table:
            self._recent.append(line)
            self._last_draw = -math.inf  # redraw soon
        else:
            with contextlib.suppress(OSError, ValueError):
                print(line, file=self.out, flush=True)

    def rows(self, now: float) -> list[status.Row]:
        rows = []
        for name, m in self.core.machines.items():
            health = self._health.get(name)
            hb = health.heartbeat if health is not None else None
            note = ""
            if m.state is core.State.BACKOFF and m.restart_at is not None:
                note = f"restart in {max(0.0, m.restart_at - now):.1f}s"
            elif m.state in core.TERMINAL:
                note = m.reason
            elif hb is not None:
                note = "" if hb.state.value == "running" else hb.state.value
                if hb.last_error:
                    note = f"{note} {hb.last_error}".strip()
            rows.append(status.Row(name, m.state.value, m.pid, m.restarts, m.uptime(now),
                                   m.heartbeat_age(now), hb.counters if hb else None, note))
        return rows

    def _draw(self, now: float) -> None:
        self._last_draw = now
        width = shutil.get_terminal_size((120, 24)).columns
        head = (f"adit {profile_name(self.profile)}  {self.run_dir}  up "
                f"{status.format_duration(now - self._t0)}"
                + (f"  STOPPING: {self.core.stop_reason}" if self.core.stopping else ""))
        text = status.render_table(self.rows(now), title=head)
        lines = [ln[:width - 1] for ln in [*text.splitlines(), *self._recent]]
        with contextlib.suppress(OSError, ValueError):
            if self._drawn_lines:
                self.out.write(f"\x1b[{self._drawn_lines}F\x1b[J")
            self.out.write("\n".join(lines) + "\n")
            self.out.flush()
        self._drawn_lines = len(lines)

    def _write_status(self, now: float) -> None:
        assert self.run_dir is not None
        doc = {
            "supervisor_pid": os.getpid(),
            "profile": profile_name(self.profile),
            "run_dir": str(self.run_dir),
            "t_wall": time.time(),
            "uptime_s": now - self._t0,
            "stopping": self.core.stopping,
            "services": {},
        }
        for row in self.rows(now):
            health = self._health.get(row.name)
            doc["services"][row.name] = {
                "state": row.state, "pid": row.pid, "restarts": row.restarts,
                "uptime_s": row.uptime_s, "heartbeat_age_s": row.heartbeat_age_s,
                "service_state": health.heartbeat.state.value if health else None,
                "counters": dict(row.counters) if row.counters is not None else None,
                "note": row.note,
                "standby_pid": (self._standbys[row.name].proc.pid
                                if row.name in self._standbys else None),
            }
        path = self.run_dir / STATUS_FILE
        tmp = path.with_suffix(".json.tmp")
        with contextlib.suppress(OSError):
            tmp.write_text(json.dumps(doc, indent=1) + "\n")
            os.replace(tmp, path)


def _isatty(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False
