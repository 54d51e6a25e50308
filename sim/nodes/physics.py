"""``sim.physics``: the simulator's physics process. It owns simulated time.

Each tick (``1 / tick_hz``, ``physics_hz / tick_hz`` PyBullet substeps) it publishes
``ClockTick(t)`` and ``SimTruth(t)``; every ``tick_hz / pose_hz`` ticks the ground-truth pose
(``foxglove.PoseInFrame``) and the ``world -> base_link`` transform; every
``tick_hz / status_hz`` ticks a :class:`~messages.sim.SimStatus`. The stepping itself is
:class:`sim.physics_core.PhysicsCore`; this shell only decides *when* to step.

Stepping runs on the service executor and never blocks it (the heartbeat keeps going while the
sim waits for an absent flight controller: it is waiting, not hung):

* ``lockstep`` / ``fast``: event-driven. Tick ``k`` advances when the ``MotorCommand`` with
  ``step = k`` has arrived (handler of the motors topic) and every lockstep sensor gate allows
  ``t_{k+1}``; ``lockstep`` then also waits (a one-shot wall timer) until wall time has caught up
  with ``t_{k+1} / realtime_factor``, ``fast`` does not. While waiting, a wall watchdog
  republishes the current tick every ``resend_s`` (a flight controller or sensor that started
  late, or lost a sample, picks it up; duplicates are answered with the same command) and after
  ``lockstep_timeout_s`` logs what it is waiting for and counts ``lockstep_timeouts``. It never
  advances without the flight controller's command; a **sensor gate** that has held for
  ``lockstep_timeout_s`` (its source died: a killed navigator, bridge or EKF being restarted) is
  waived: the sim keeps stepping without it and reports the gap (``lockstep_gaps`` and
  ``lockstep_gaps.<topic>``, a warning, and another when the topic returns, with the gap in sim
  time), and the gate holds again from the topic's next message. So a restart never deadlocks
  the sim, and what the stack does without the topic (the FCU's offboard-loss failsafe, the
  mission's hold) is what flies. While a gate with a ``waived_realtime_factor`` is waived, the
  sim is paced at (at most) that factor, in ``fast`` mode too: a cold process start of seconds
  of wall time then costs only a fraction of that in sim time, as a fast restart would.
* ``realtime``: a wall timer at ``tick_hz`` steps as many ticks as wall time asks for (slipping
  rather than bursting when it falls more than ``max_lag_s`` behind), each with the latest
  ``MotorCommand`` received (stopped motors before the first).

The real-time factor in the status is sim time over wall time since the previous status.
"""

from __future__ import annotations

import importlib
import math
import time
from dataclasses import dataclass, field
from typing import Any

from domain.vehicle import VehicleSpec
from messages import codec as _codec
from messages.common import ServiceState
from messages.sim import MotorCommand, SimMode
from messages.system import ClockTick
from messages.topics import (
    CLOCK,
    DEFAULT_TOPICS,
    GROUND_TRUTH_POSE,
    SIM_MOTORS,
    SIM_STATUS,
    SIM_TRUTH,
    TRANSFORMS,
)
from services.runtime.bus import RawSample
from services.runtime.clock import ClockSource
from services.runtime.service import Service
from sim.airframe import AirframeErrors
from sim.physics_core import (
    LockstepTopic,
    PhysicsCore,
    PhysicsCoreConfig,
    StartPose,
    WindParams,
)
from sim.worlds.spec import WorldSpec, check_simulable


@dataclass(frozen=True)
class PhysicsNodeConfig:
    world: WorldSpec = field(default_factory=lambda: WorldSpec(length_m=200.0))
    mode: SimMode = SimMode.LOCKSTEP
    physics_hz: float = 500.0
    tick_hz: float = 250.0
    """Flight-controller coupling rate: one SimTruth / MotorCommand exchange per tick."""
    start: StartPose = field(default_factory=StartPose)
    wind: WindParams = field(default_factory=WindParams)
    pose_hz: float = 50.0
    """Rate of the ground-truth pose and the world -> base_link transform [Hz of sim time]."""
    status_hz: float = 10.0
    realtime_factor: float = 1.0
    """Pacing target of ``realtime`` and ``lockstep`` (sim seconds per wall second)."""
    max_lag_s: float = 0.1
    """Behind wall time by more than this, the pacing slips instead of catching up."""
    lockstep_timeout_s: float = 2.0
    """Waiting this long (wall) for a command or sensor is logged and counted."""
    resend_s: float = 0.2
    """While waiting, republish the current tick this often (wall) [s]."""
    lockstep_topics: tuple[LockstepTopic, ...] = ()
    vehicle: VehicleSpec = field(default_factory=VehicleSpec)
    """The profile's ``[vehicle]``: its ``airframe`` (the T650 class: mass, inertia, thrust,
    motor lag, drag; SI units) is the model; what flies is it with ``errors``."""
    errors: AirframeErrors = field(default_factory=AirframeErrors)
    """The airframe's mismatch against the model (:class:`sim.airframe.AirframeErrors`: +4 %
    mass, -3 % thrust coefficient), on by default; ``--ideal`` turns it off."""
    end_on_collision: bool = True
    """A collision with the tunnel ends the flight as a failure: time stops there (the
    status keeps reporting it) so nothing flies on through a wall."""

    def __post_init__(self) -> None:
        if self.tick_hz <= 0 or self.physics_hz <= 0 or self.realtime_factor <= 0:
            raise ValueError("rates and realtime_factor must be positive")
        if self.pose_hz <= 0 or self.status_hz <= 0:
            raise ValueError("pose_hz and status_hz must be positive")
        if self.lockstep_timeout_s <= 0 or self.resend_s <= 0:
            raise ValueError("lockstep_timeout_s and resend_s must be positive")
        check_simulable(self.world)


def _message_type(spec: LockstepTopic) -> type:
    if spec.message:
        module, _, attr = spec.message.partition(":")
        return getattr(importlib.import_module(module), attr)
    for topic in DEFAULT_TOPICS.values():
        if topic.name == spec.topic:
            return topic.message_type
    raise ValueError(f"lockstep topic {spec.topic!r}: not a default topic; give its message "
                     "type as message = 'module:Class'")


class PhysicsNode(Service[PhysicsNodeConfig]):
    """The physics process (see module doc)."""

    Config = PhysicsNodeConfig
    inputs = {"motors": SIM_MOTORS}
    outputs = {"clock": CLOCK, "truth": SIM_TRUTH, "pose": GROUND_TRUTH_POSE,
               "tf": TRANSFORMS, "status": SIM_STATUS}

    def setup(self) -> None:
        cfg = self.config
        self.core = PhysicsCore(PhysicsCoreConfig(
            world=cfg.world, physics_hz=cfg.physics_hz, tick_hz=cfg.tick_hz, start=cfg.start,
            wind=cfg.wind, airframe=cfg.errors.apply(cfg.vehicle.airframe)))
        self.ended = False
        core = self.core
        self._pose_every = max(1, round(cfg.tick_hz / cfg.pose_hz))
        self._status_every = max(1, round(cfg.tick_hz / cfg.status_hz))
        self._pub = {role: self.publisher(role) for role in self.outputs}
        self._command: MotorCommand | None = None
        """lockstep/fast: the command for the current step; realtime: the latest."""
        self._pace_timer: Any = None
        self._waiting: str = ""
        self._wait_since = time.monotonic()
        self._last_pub_wall = time.monotonic()
        self._last_timeout_log = 0.0
        self._pace_rtf = cfg.realtime_factor
        self._gaps: dict[str, int] = {}
        """Waived gates -> the sim time [ns] they were waived at."""
        self._anchor_wall = time.monotonic()
        self._anchor_ns = core.t_ns
        self._rtf_wall = time.monotonic()
        self._rtf_ns = core.t_ns
        self.real_time_factor = 0.0
        self.subscribe("motors", self._on_motors, depth=10000)
        for spec in cfg.lockstep_topics:
            self._add_gate(spec)
        self._publish_tick()
        if cfg.mode is SimMode.REALTIME:
            self.timer(1.0 / cfg.tick_hz, self._realtime_tick, clock=ClockSource.WALL,
                       name="realtime")
        else:
            self.timer(min(0.05, cfg.resend_s), self._watchdog, clock=ClockSource.WALL,
                       name="lockstep-watchdog")
            self._pump()  # waiting for the first command
        self.log.info(f"{cfg.world.name} world, {cfg.mode.value} mode, start at "
                      f"{tuple(round(float(x), 3) for x in core.start_pos_w)}")

    def teardown(self) -> None:
        self.core.close()

    # ------------------------------------------------------------------ inputs

    def _add_gate(self, spec: LockstepTopic) -> None:
        codec = _codec.codec_for(_message_type(spec))
        self.core.gate.add(spec.topic, spec.period_s, spec.from_first)

        def on_sample(sample: RawSample) -> None:
            try:
                stamp = int(codec.decode(sample.payload).t_ns)
            except Exception:  # noqa: BLE001 - a bad sample must not stop the sim
                self.counters[f"decode_errors.lockstep.{spec.topic}"] += 1
                return
            gate = self.core.gate
            if gate.waived(spec.topic):
                since = self._gaps.pop(spec.topic, self.core.t_ns)
                self.log.warning(f"{spec.topic} is back after a gap of "
                                 f"{(self.core.t_ns - since) * 1e-9:.3f} s (sim): gated again")
            gate.observe(spec.topic, stamp)
            self._pump()

        self.subscribe_raw(f"lockstep.{spec.topic}", self.bus.key(spec.topic), on_sample)

    def _on_motors(self, cmd: MotorCommand) -> None:
        if self.config.mode is SimMode.REALTIME:
            if self._command is None or cmd.step >= self._command.step:
                self._command = cmd
            return
        if cmd.step != self.core.step:
            self.counters["stale_commands" if cmd.step < self.core.step else
                          "future_commands"] += 1
            return
        self._command = cmd
        self._pump()

    # ------------------------------------------------------------------ stepping

    def _advance(self, command: MotorCommand | None) -> None:
        if self.ended:
            return
        self.core.advance(command)
        self.counters["ticks"] += 1
        self._publish_tick()
        if self.config.end_on_collision and self.core.physics.collisions:
            self.ended = True
            c = self.core.physics.last_collision
            self._pub["status"].publish(self.core.status(self.config.mode, 0.0))
            self.set_state(ServiceState.FAILED,
                           f"collision with the tunnel at t = {self.core.t_ns * 1e-9:.3f} s"
                           f"{'' if c is None else f' ({c})'}: the flight ends here")

    def _publish_tick(self) -> None:
        core = self.core
        self._pub["clock"].publish(ClockTick(t_ns=core.t_ns))
        self._pub["truth"].publish(core.truth())
        if core.step % self._pose_every == 0:
            self._pub["pose"].publish(core.pose())
            self._pub["tf"].publish(core.transform())
        if core.step % self._status_every == 0 and core.step > 0:
            now = time.monotonic()
            if now > self._rtf_wall:
                self.real_time_factor = (core.t_ns - self._rtf_ns) * 1e-9 / (now - self._rtf_wall)
            self._rtf_wall, self._rtf_ns = now, core.t_ns
            self._pub["status"].publish(core.status(self.config.mode, self.real_time_factor))
        self._last_pub_wall = time.monotonic()

    def _set_waiting(self, what: str) -> None:
        if what != self._waiting:
            self._waiting = what
            self._wait_since = time.monotonic()

    def _pump(self) -> None:
        """lockstep/fast: advance while everything the next tick needs is there."""
        if self.config.mode is SimMode.REALTIME:
            return
        core = self.core
        while not self.ended:
            if self._command is None or self._command.step != core.step:
                self._set_waiting("motor command")
                return
            blocked = core.gate.blocking(core.t_next_ns)
            if blocked:
                self._set_waiting("sensor " + ", ".join(blocked))
                return
            if (self.config.mode is SimMode.LOCKSTEP or self._waived_rtf() > 0) and (
                    not self._paced()):
                return
            cmd, self._command = self._command, None
            self._set_waiting("")
            self._advance(cmd)

    def _waived_rtf(self) -> float:
        """The lowest ``waived_realtime_factor`` of the waived gates (0: none applies)."""
        rates = [spec.waived_realtime_factor for spec in self.config.lockstep_topics
                 if spec.waived_realtime_factor > 0 and self.core.gate.waived(spec.topic)]
        return min(rates) if rates else 0.0

    def _paced(self) -> bool:
        """lockstep: is wall time at the next tick yet? Else arm a one-shot timer."""
        if self._pace_timer is not None:
            return False
        waived = self._waived_rtf()
        rtf = self.config.realtime_factor if self.config.mode is SimMode.LOCKSTEP else math.inf
        rtf = min(rtf, waived) if waived > 0 else rtf
        now = time.monotonic()
        if rtf != self._pace_rtf:  # the pace changed: re-anchor here
            self._pace_rtf = rtf
            self._anchor_wall, self._anchor_ns = now, self.core.t_ns
        due = self._anchor_wall + (self.core.t_next_ns - self._anchor_ns) * 1e-9 / rtf
        if now - due > self.config.max_lag_s:  # fell behind: slip, do not burst
            self._anchor_wall, self._anchor_ns = now, self.core.t_next_ns
            return True
        if due <= now + 5e-4:  # within half a millisecond: not worth a timer
            return True
        self._pace_timer = self.timer(due - now, self._on_pace, clock=ClockSource.WALL,
                                      name="pace")
        return False

    def _on_pace(self, _t_ns: int) -> None:
        if self._pace_timer is not None:
            self._pace_timer.cancel()
            self._pace_timer = None
        self._pump()

    def _realtime_tick(self, _t_ns: int) -> None:
        cfg = self.config
        now = time.monotonic()
        target_ns = self._anchor_ns + (now - self._anchor_wall) * 1e9 * cfg.realtime_factor
        if target_ns - self.core.t_ns > cfg.max_lag_s * 1e9:
            self.counters["slips"] += 1
            self._anchor_wall = now - (self.core.t_ns - self._anchor_ns) * 1e-9 \
                / cfg.realtime_factor
            target_ns = self.core.t_ns + self.core.tick_ns
        while self.core.t_next_ns <= target_ns and not self.ended:
            self._advance(self._command)

    def _watchdog(self, _t_ns: int) -> None:
        if not self._waiting:
            return
        now = time.monotonic()
        if now - self._last_pub_wall >= self.config.resend_s:
            self.counters["resent_ticks"] += 1
            self._pub["clock"].publish(ClockTick(t_ns=self.core.t_ns))
            self._pub["truth"].publish(self.core.truth())
            self._last_pub_wall = now
        waited = now - self._wait_since
        timeout = self.config.lockstep_timeout_s
        if waited >= timeout and now - self._last_timeout_log >= timeout:
            self._last_timeout_log = now
            self.counters["lockstep_timeouts"] += 1
            self.log.warning(f"step {self.core.step} (t = {self.core.t_ns * 1e-9:.3f} s): "
                             f"waiting {waited:.1f} s for {self._waiting}")
        if waited >= timeout and self._waiting.startswith("sensor"):
            self._waive(waited)

    def _waive(self, waited: float) -> None:
        """Step on without the sensor gates that have held too long (see module doc)."""
        core = self.core
        for topic in core.gate.blocking(core.t_next_ns):
            core.gate.waive(topic)
            self._gaps[topic] = core.t_ns
            self.counters["lockstep_gaps"] += 1
            self.counters[f"lockstep_gaps.{topic}"] += 1
            self.log.warning(f"step {core.step} (t = {core.t_ns * 1e-9:.3f} s): no {topic} for "
                             f"{waited:.1f} s (wall): stepping on without it until it returns")
        self._set_waiting("")
        self._pump()

    @property
    def waiting_for(self) -> str:
        """What the sim waits for ("" when it is stepping)."""
        return self._waiting

