"""Mission and safety manager core: a pure state machine (no bus, no clock, no logging).

Per tick the node hands :meth:`MissionCore.step` a :class:`MissionInputs` (the tick time, the
latest flight-controller status, the estimate and the ages of every input it watches, tilt,
control error, the navigator's latest waypoint, and the answers to earlier vehicle commands that
arrived since the last tick) and gets a :class:`MissionOutput`: at most one
:class:`~messages.control.VehicleCommand` to send to the flight controller (through the MAVLink
bridge's request/reply endpoint), the :class:`~messages.mission.TrackerCommand` to publish (only
when it changes, or every ``tracker_republish_s``) and the :class:`~messages.mission.MissionStatus`
(its ``phase`` is the output's status, :attr:`MissionOutput.phase`). The answer to a vehicle
command comes back as a :class:`CommandAnswer` in the next inputs' ``answers`` (the node posts the
bridge's reply, or an ``accepted=False`` "timeout" result when the bridge did not answer); each
is applied at its own ``t_ns``, before the tick.

Phases (``MissionPhase``)::

    PREFLIGHT  wait for the estimate (HEALTHY, fresh) and the FCU link (VehicleStatus fresh);
               then publish TrackerCommand TAKEOFF (the tracker starts a reference, the
               controller starts streaming attitude-rate setpoints, the bridge forwards them to
               the FCU); once setpoints flow (``setpoint_age_s`` fresh for ``stream_settle_s``)
               SET_MODE OFFBOARD, then ARM (PX4 accepts OFFBOARD only with a setpoint younger
               than COM_OF_LOSS_T, and ARM in OFFBOARD only then too).
    TAKEOFF    climb to the centre height (``takeoff_alt_m``; 0: the navigator's Cz, else
               ``fallback_alt_m``); reached when |z - target| <= ``takeoff_tol_m`` and
               |vz| <= ``takeoff_vz_tol_mps``.
    NAVIGATE   TrackerCommand FOLLOW until the distance flown >= ``length_m`` or the navigator
               holds (``Waypoint.hold``: end of tunnel / mission complete / obstacle) for
               ``nav_hold_land_s``.
    LAND       TrackerCommand LAND (the NUC descends along the axis); below ``handoff_alt_m``
               above the take-off point (or after ``land_timeout_s``) the FCU's AUTO.LAND
               takes the touch-down (its land detector cuts the motors); on the FCU's
               ON_GROUND, DISARM (the FCU also disarms by itself 2 s after landing).
    LANDED     disarmed on the ground (terminal).

Failsafes (MRS/PX4 style; every threshold is in :class:`MissionParams`), checked in flight:

* estimate older than ``estimate_stale_s`` (0.1 s, MRS), a stale reference
  (``reference_stale_s``) or stale LiDAR / navigator output (``lidar_stale_s``,
  ``waypoint_stale_s``) -> HOLD (TrackerCommand HOLD: brake and hover); back to the phase it
  interrupted once every input is fresh again for ``recover_s``.
* the estimate lost (older than ``estimate_lost_s`` or health LOST), the reference lost
  (``reference_lost_s``: the NUC cannot fly the vehicle), a HOLD lasting ``hold_timeout_s``
  (-> LAND), or more than ``max_holds`` HOLDs in one flight (-> LAND).
* tilt over ``max_tilt_rad`` (75 deg), control error |ref - est| over ``max_control_error_m``
  (1.5 m), or the navigator's tunnel centre (LiDAR) more than ``max_centre_offset_m`` below
  the vehicle (any phase but LAND) or above it (NAVIGATE) -- the estimate disagrees with
  the LiDAR, or the vehicle is near the crown -> EMERGENCY_LAND: the FCU's AUTO.LAND (its own
  descent, independent of the NUC stack). Estimate or reference lost also end in
  EMERGENCY_LAND (MRS "failsafe land").
* the FCU leaving OFFBOARD by itself (its offboard-loss failsafe: COM_OF_LOSS_T -> hold -> land)
  -> EMERGENCY_LAND (we follow what the FCU does and wait for the disarm).
* a disarm in the air -> ABORTED; preflight commands refused more than ``max_command_tries``
  times or no readiness within ``preflight_timeout_s`` -> ABORTED (nothing flew).

Escalation: HOLD -> LAND -> EMERGENCY_LAND (FCU land) -> disarm (by the FCU's land detector).

Crash-only (:meth:`MissionCore.snapshot` / :meth:`MissionCore.resumed`): the node persists the
core's snapshot (phase, distance, take-off point and target, the distance anchor, holds); a
restarted manager is built from it and, before anything else, waits for a fresh FCU status
(``fcu_link_stale_s``) and decides from the saved phase and the FCU's armed state and mode --
it NEVER starts a second flight:

* saved LANDED / ABORTED: stays there (the mission is over);
* saved PREFLIGHT, vehicle disarmed: preflight again (nothing flew); armed: refused (ABORTED:
  armed by someone else, or a crash between ARM and TAKEOFF -- the FCU's offboard-loss failsafe
  lands it);
* saved in flight, vehicle disarmed: LANDED;
* saved TAKEOFF / NAVIGATE / HOLD, armed in OFFBOARD: HOLD (brake and hover) resuming the saved
  phase once every input is fresh for ``recover_s`` (the ordinary failsafe path, so a crash
  counts as a hold);
* saved LAND: LAND; saved EMERGENCY_LAND, or the FCU out of OFFBOARD (its own failsafe took
  over): EMERGENCY_LAND, following the FCU to the disarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from domain.poses import forward_step
from messages.common import EstimateHealth, FlightMode, LandedState
from messages.control import CommandResult, VehicleCommand, VehicleCommandKind, VehicleStatus
from messages.mission import MissionPhase, MissionStatus, TrackerCommand, TrackerMode
from messages.navigation import Waypoint
from messages.state import StateEstimate

INF = math.inf

_FLYING = (MissionPhase.TAKEOFF, MissionPhase.NAVIGATE, MissionPhase.HOLD, MissionPhase.LAND,
           MissionPhase.EMERGENCY_LAND)
TERMINAL = (MissionPhase.LANDED, MissionPhase.ABORTED)


@dataclass(frozen=True)
class MissionParams:
    """Mission and failsafe parameters [m, s, rad, m/s]."""

    length_m: float = 200.0
    """Land after this horizontal distance flown from the take-off point [m]."""
    takeoff_alt_m: float = 0.0
    """Take-off height [m, world z]; 0: the navigator's Cz: climb toward ``fallback_alt_m``
    until the navigator sees the cross-section (a fresh waypoint without ``hold``), then
    retarget to its Cz (re-sent when it moves by more than ``retarget_m``)."""
    fallback_alt_m: float = 1.5
    """Where to climb before the navigator knows the tunnel's centre height [m]; low, so it is
    safe in a low mine drift too."""
    retarget_m: float = 0.3
    min_alt_m: float = 1.0
    """A navigator Cz below this is not trusted as the take-off height [m]."""
    max_alt_m: float = 8.0
    takeoff_tol_m: float = 0.2
    takeoff_vz_tol_mps: float = 0.3
    takeoff_timeout_s: float = 30.0
    max_speed_mps: float = 0.0
    """Speed cap sent to the tracker in FOLLOW (0: the tracker's own limit)."""
    nav_hold_land_s: float = 2.0
    """Land when the navigator holds (end of tunnel / mission complete) this long [s]."""
    land_timeout_s: float = 25.0
    """After this long in LAND, switch the FCU to AUTO.LAND [s]."""
    landed_alt_m: float = 0.3
    """Below this height above the take-off point with |vz| small, the vehicle is 'down' [m]."""
    handoff_alt_m: float = 0.7
    """In LAND, below this height above the take-off point the FCU's AUTO.LAND takes over the
    touch-down [m]."""
    # preflight
    preflight_timeout_s: float = 60.0
    stream_settle_s: float = 0.3
    """Setpoints must have flowed this long before OFFBOARD is requested [s]."""
    setpoint_stale_s: float = 0.2
    max_command_tries: int = 5
    command_retry_s: float = 0.5
    fcu_link_stale_s: float = 1.0
    status_grace_s: float = 1.0
    """After a command is accepted, the FCU status may lag this long (armed / mode checks
    wait) [s]."""
    # failsafes
    estimate_stale_s: float = 0.1
    """MRS: odometry older than 0.1 s -> hover (HOLD)."""
    estimate_lost_s: float = 0.5
    """Estimate older than this (or health LOST) -> emergency land by the FCU [s]."""
    reference_stale_s: float = 0.2
    reference_lost_s: float = 1.0
    lidar_stale_s: float = 0.5
    waypoint_stale_s: float = 1.0
    recover_s: float = 0.5
    hold_timeout_s: float = 10.0
    max_holds: int = 3
    max_tilt_rad: float = math.radians(75.0)
    max_control_error_m: float = 1.5
    max_centre_offset_m: float = 1.5
    """The navigator's tunnel centre (LiDAR, relative to the vehicle) may lie at most this far
    below the vehicle in any flight phase, and this far above it while navigating; beyond
    that the estimate disagrees with the LiDAR (or the vehicle is near the crown / the floor)
    for ``centre_offset_s`` -> emergency land [m]."""
    centre_offset_s: float = 0.5
    check_lidar: bool = True
    check_waypoint: bool = True
    tracker_republish_s: float = 1.0

    def __post_init__(self) -> None:
        if self.length_m <= 0:
            raise ValueError("length_m must be positive")
        if self.estimate_stale_s <= 0 or self.estimate_lost_s < self.estimate_stale_s:
            raise ValueError("need 0 < estimate_stale_s <= estimate_lost_s")
        if self.reference_lost_s < self.reference_stale_s:
            raise ValueError("need reference_stale_s <= reference_lost_s")


@dataclass(frozen=True)
class CommandAnswer:
    """The bridge's answer (or a timeout, ``accepted=False``) to the pending vehicle command,
    received at ``t_ns`` [ns, the mission clock]."""

    t_ns: int
    result: CommandResult


@dataclass(frozen=True)
class MissionInputs:
    """What the node knows at tick ``t_ns``. Ages are [s] on the same clock (``inf``: never
    received). ``answers``: the command answers received since the last tick, in order (applied
    before the tick, each at its own ``t_ns``)."""

    t_ns: int
    vehicle: VehicleStatus | None = None
    vehicle_age_s: float = INF
    estimate: StateEstimate | None = None
    estimate_age_s: float = INF
    reference_age_s: float = INF
    setpoint_age_s: float = INF
    """Age of the controller's last attitude-rate command (proof that setpoints flow)."""
    lidar_age_s: float = INF
    waypoint: Waypoint | None = None
    waypoint_age_s: float = INF
    tilt_rad: float | None = None
    control_error_m: float | None = None
    answers: tuple[CommandAnswer, ...] = ()


@dataclass(frozen=True)
class MissionOutput:
    """One tick: the vehicle command to send and the tracker command to publish (None: nothing
    this tick), the mission status (its ``phase``: where the mission stands) and the events."""

    vehicle_command: VehicleCommand | None
    tracker_command: TrackerCommand | None
    status: MissionStatus
    events: tuple[str, ...] = ()
    """Human-readable transitions this tick (the node logs them)."""

    @property
    def phase(self) -> MissionPhase:
        """The output's status enum: the mission phase after this tick."""
        return self.status.phase


@dataclass
class _Pending:
    kind: VehicleCommandKind
    mode: FlightMode
    sent_ns: int


@dataclass
class _Stats:
    holds: int = 0
    command_tries: dict[str, int] = field(default_factory=dict)


class MissionCore:
    """See the module docstring. One instance per flight."""

    def __init__(self, params: MissionParams | None = None) -> None:
        self.p = params or MissionParams()
        self.phase = MissionPhase.PREFLIGHT
        self.reason = "waiting for estimate and FCU link"
        self.distance_m = 0.0
        self.target_alt_m: float | None = None
        self.home_xyz: tuple[float, float, float] | None = None
        self.stats = _Stats()
        self._t_ns = 0
        self._phase_since_ns = 0
        self._step = "wait"  # PREFLIGHT sub-step: wait | stream | offboard | arm
        self._stream_since_ns: int | None = None
        self._pending: _Pending | None = None
        self._retry_at_ns = 0
        self._want: tuple[VehicleCommandKind, FlightMode] | None = None
        self._tracker: TrackerMode | None = None
        self._tracker_alt = 0.0
        self._tracker_sent_ns: int | None = None
        self._tracker_dirty = False
        self._anchor: tuple[float, float] | None = None
        self._resume: MissionPhase = MissionPhase.NAVIGATE
        self._fresh_since_ns: int | None = None
        self._nav_hold_since_ns: int | None = None
        self._events: list[str] = []
        self._started = False
        self._armed_seen = False
        self._grace_until_ns = 0
        self._fcu_landing = False
        self._offset_since_ns: int | None = None
        self._recover: dict[str, object] | None = None
        """A restarted manager's saved snapshot, until the FCU status decides (see doc)."""

    # ------------------------------------------------------------------ crash-only
    def snapshot(self) -> dict[str, object]:
        """What a restarted manager needs (JSON-serialisable; see :meth:`resumed`)."""
        if self._recover is not None:
            return dict(self._recover)  # not decided yet: keep what was saved
        return {"phase": self.phase.value, "reason": self.reason,
                "distance_m": self.distance_m, "target_alt_m": self.target_alt_m,
                "home_xyz": None if self.home_xyz is None else list(self.home_xyz),
                "anchor": None if self._anchor is None else list(self._anchor),
                "holds": self.stats.holds, "resume": self._resume.value,
                "fcu_landing": self._fcu_landing}

    @classmethod
    def resumed(cls, params: MissionParams | None, saved: dict[str, object]) -> MissionCore:
        """A manager restarted from ``saved`` (a :meth:`snapshot`); it recovers on its first
        tick with a fresh FCU status (see the module docstring)."""
        core = cls(params)
        phase = MissionPhase(str(saved["phase"]))
        core.phase = phase
        core.reason = f"restarted in {phase.value}: waiting for the FCU status"
        core.distance_m = float(saved.get("distance_m") or 0.0)  # type: ignore[arg-type]
        alt = saved.get("target_alt_m")
        core.target_alt_m = None if alt is None else float(alt)  # type: ignore[arg-type]
        home = saved.get("home_xyz")
        core.home_xyz = None if home is None else tuple(float(v) for v in home)  # type: ignore[assignment,union-attr]
        anchor = saved.get("anchor")
        core._anchor = None if anchor is None else (float(anchor[0]), float(anchor[1]))  # type: ignore[index]
        core.stats.holds = int(saved.get("holds") or 0)  # type: ignore[call-overload]
        core._resume = MissionPhase(str(saved.get("resume") or "navigate"))
        core._fcu_landing = bool(saved.get("fcu_landing"))
        core._recover = dict(saved)
        return core

    def _recovering(self, inp: MissionInputs) -> None:
        """Decide where a restarted manager stands (see the module docstring)."""
        p, t, v = self.p, inp.t_ns, inp.vehicle
        if v is None or inp.vehicle_age_s > p.fcu_link_stale_s:
            return  # keep waiting; nothing is commanded meanwhile
        saved = self.phase
        self._recover = None
        self._phase_since_ns = t
        self._events.append(f"restarted in {saved.value}: FCU armed={v.armed} "
                            f"mode={v.mode.value} landed={v.landed.value}")
        if saved in TERMINAL:
            self.reason = f"restarted after the mission ended ({saved.value}): staying there"
            self._set_tracker(TrackerMode.IDLE, 0.0)
            return
        if saved is MissionPhase.PREFLIGHT:
            if v.armed:
                self._enter(MissionPhase.ABORTED, t, "restarted in preflight with the vehicle "
                            "armed: refusing to start a flight")
                self._set_tracker(TrackerMode.IDLE, 0.0)
            else:
                self._enter(MissionPhase.PREFLIGHT, t, "restarted before take-off: preflight "
                            "again")
                self._phase_since_ns = t
            return
        if not v.armed:
            self._enter(MissionPhase.LANDED, t, f"restarted in {saved.value}: vehicle disarmed")
            self._set_tracker(TrackerMode.IDLE, 0.0)
            return
        self._armed_seen = True
        self._grace_until_ns = 0
        if v.mode not in (FlightMode.OFFBOARD, FlightMode.UNKNOWN) or (
                saved is MissionPhase.EMERGENCY_LAND):
            self._enter(MissionPhase.EMERGENCY_LAND, t, f"restarted in {saved.value} with the "
                        f"FCU in {v.mode.value}: following the FCU's landing")
            self._set_tracker(TrackerMode.LAND, 0.0)
            self._want = None
            return
        if saved is MissionPhase.LAND:
            self._enter(MissionPhase.LAND, t, "restarted in land: landing")
            self._set_tracker(TrackerMode.LAND, 0.0)
            return
        # TAKEOFF / NAVIGATE / HOLD: hover, then resume through the ordinary hold
        self.phase = MissionPhase.HOLD if saved is MissionPhase.HOLD else saved
        resume = self._resume if saved is MissionPhase.HOLD else saved
        self._enter_hold(t, f"restarted in {saved.value}: holding, then resuming "
                         f"{resume.value}")
        self._resume = resume

    # ------------------------------------------------------------------ public
    @property
    def done(self) -> bool:
        return self.phase in TERMINAL

    def step(self, inp: MissionInputs) -> MissionOutput:
        """One tick (see the module docstring)."""
        for answer in inp.answers:
            self._on_answer(answer.result, answer.t_ns)
        t = inp.t_ns
        self._t_ns = t
        if not self._started:
            self._started = True
            self._phase_since_ns = t
        if self._recover is not None:
            self._recovering(inp)
            out = MissionOutput(None, self._tracker_output(t), self.status(t),
                                tuple(self._events))
            self._events.clear()
            return out
        self._update_distance(inp)
        if self.phase is MissionPhase.PREFLIGHT:
            self._preflight(inp)
        elif self.phase not in TERMINAL:
            self._flight(inp)
        cmd = self._vehicle_command(t)
        out = MissionOutput(cmd, self._tracker_output(t), self.status(t), tuple(self._events))
        self._events.clear()
        return out

    def status(self, t_ns: int) -> MissionStatus:
        return MissionStatus(t_ns=t_ns, phase=self.phase, distance_m=round(self.distance_m, 3),
                             target_length_m=self.p.length_m, reason=self.reason)

    # ------------------------------------------------------------------ command answers
    def _on_answer(self, result: CommandResult, t_ns: int) -> None:
        """The bridge's answer (or a timeout, ``accepted=False``) to the pending command."""
        pend = self._pending
        if pend is None or result.kind is not pend.kind:
            return
        self._pending = None
        key = f"{pend.kind.value}:{pend.mode.value}"
        if result.accepted:
            self._events.append(f"{key} accepted")
            self._grace_until_ns = t_ns + round(self.p.status_grace_s * 1e9)
            if self._want == (pend.kind, pend.mode):
                self._want = None
            self.stats.command_tries.pop(key, None)
            if self.phase is MissionPhase.PREFLIGHT:
                if self._step == "offboard" and pend.kind is VehicleCommandKind.SET_MODE:
                    self._step = "arm"
                    self._want = (VehicleCommandKind.ARM, FlightMode.UNKNOWN)
                elif self._step == "arm" and pend.kind is VehicleCommandKind.ARM:
                    self._armed_seen = True
                    self._enter(MissionPhase.TAKEOFF, t_ns,
                                f"armed in offboard; climbing to {self.target_alt_m:.2f} m")
                    self._set_tracker(TrackerMode.TAKEOFF, self.target_alt_m or 0.0)
        else:
            tries = self.stats.command_tries.get(key, 0) + 1
            self.stats.command_tries[key] = tries
            self._events.append(f"{key} refused ({result.detail}); try {tries}")
            self._retry_at_ns = t_ns + round(self.p.command_retry_s * 1e9)
            if self.phase is MissionPhase.PREFLIGHT and tries >= self.p.max_command_tries:
                self._enter(MissionPhase.ABORTED, t_ns,
                            f"{key} refused {tries} times: {result.detail}")
                self._set_tracker(TrackerMode.IDLE, 0.0)
                self._want = None

    # ------------------------------------------------------------------ phases
    def _age_since(self, since_ns: int | None) -> float:
        return INF if since_ns is None else (self._t_ns - since_ns) / 1e9

    def _in_phase_s(self) -> float:
        return (self._t_ns - self._phase_since_ns) / 1e9

    def _enter(self, phase: MissionPhase, t_ns: int, reason: str) -> None:
        if phase is not self.phase:
            self._events.append(f"{self.phase.value} -> {phase.value}: {reason}")
        self.phase = phase
        self.reason = reason
        self._phase_since_ns = t_ns

    def _estimate_ok(self, inp: MissionInputs) -> bool:
        e = inp.estimate
        return (e is not None and e.health is EstimateHealth.HEALTHY
                and inp.estimate_age_s <= self.p.estimate_stale_s)

    def _preflight(self, inp: MissionInputs) -> None:
        p, t = self.p, inp.t_ns
        if self._in_phase_s() > p.preflight_timeout_s:
            self._enter(MissionPhase.ABORTED, t, f"not ready after {p.preflight_timeout_s:g} s "
                        f"(step {self._step}: {self.reason})")
            self._set_tracker(TrackerMode.IDLE, 0.0)
            self._want = None
            return
        link = inp.vehicle is not None and inp.vehicle_age_s <= p.fcu_link_stale_s
        if self._step == "wait":
            if not link:
                self.reason = "waiting for the FCU link"
                return
            if not self._estimate_ok(inp):
                self.reason = "waiting for a healthy estimate"
                return
            if inp.vehicle is not None and inp.vehicle.armed:
                self.reason = "vehicle already armed: refusing to start"
                return
            if p.check_lidar and inp.lidar_age_s > p.lidar_stale_s:
                self.reason = "waiting for LiDAR"
                return
            e = inp.estimate
            assert e is not None
            self.home_xyz = tuple(float(v) for v in e.pos_w_m)  # type: ignore[assignment]
            self.target_alt_m = self._takeoff_target(inp)
            self._step = "stream"
            self._stream_since_ns = None
            self.reason = f"starting setpoint stream (takeoff to {self.target_alt_m:.2f} m)"
            self._set_tracker(TrackerMode.TAKEOFF, self.target_alt_m)
            return
        if not self._estimate_ok(inp):
            self.reason = f"estimate not healthy during preflight ({self._step})"
            return
        if self._step == "stream":
            if inp.setpoint_age_s <= p.setpoint_stale_s and inp.reference_age_s <= (
                    p.reference_stale_s):
                if self._stream_since_ns is None:
                    self._stream_since_ns = t
                if self._age_since(self._stream_since_ns) >= p.stream_settle_s:
                    self._step = "offboard"
                    self.reason = "setpoints flowing: requesting OFFBOARD"
                    self._want = (VehicleCommandKind.SET_MODE, FlightMode.OFFBOARD)
            else:
                self._stream_since_ns = None
                self.reason = "waiting for the controller's setpoints"
            return
        # offboard / arm: commands are driven by _want and the command answers (_on_answer)

    def _takeoff_target(self, inp: MissionInputs) -> float:
        p = self.p
        if p.takeoff_alt_m > 0:
            return p.takeoff_alt_m
        cz = self._navigator_cz(inp)
        return p.fallback_alt_m if cz is None else cz

    def _navigator_cz(self, inp: MissionInputs) -> float | None:
        p, wp = self.p, inp.waypoint
        if wp is None or wp.hold or inp.waypoint_age_s > p.waypoint_stale_s:
            return None
        cz = float(wp.c_w_m[2])
        return cz if p.min_alt_m <= cz <= p.max_alt_m else None

    def _flight(self, inp: MissionInputs) -> None:
        p, t = self.p, inp.t_ns
        v = inp.vehicle
        # -- the vehicle's own state first
        if v is not None and inp.vehicle_age_s <= p.fcu_link_stale_s and t >= self._grace_until_ns:
            if v.armed:
                self._armed_seen = True
            elif self._armed_seen:
                if self.phase in (MissionPhase.LAND, MissionPhase.EMERGENCY_LAND) or (
                        self._down(inp)):
                    self._enter(MissionPhase.LANDED, t,
                                "disarmed on the ground" + (
                                    f" after {self.phase.value}" if self.phase is not (
                                        MissionPhase.LAND) else ""))
                else:
                    self._enter(MissionPhase.ABORTED, t, "disarmed in the air")
                self._set_tracker(TrackerMode.IDLE, 0.0)
                self._want = None
                return
            if (v.armed and v.mode not in (FlightMode.OFFBOARD, FlightMode.UNKNOWN)
                    and self.phase is not MissionPhase.EMERGENCY_LAND and not self._fcu_landing
                    and self._pending is None and self._want is None):
                self._emergency(t, f"FCU left offboard (mode {v.mode.value})", fcu_land=False)
                return
        if self.phase is MissionPhase.EMERGENCY_LAND:
            if v is not None and v.armed and v.landed is LandedState.ON_GROUND and (
                    self._in_phase_s() > 1.0):
                self._request(VehicleCommandKind.DISARM, FlightMode.UNKNOWN)
            return
        # -- hard limits: emergency land by the FCU
        if inp.tilt_rad is not None and inp.tilt_rad > p.max_tilt_rad:
            self._emergency(t, f"tilt {math.degrees(inp.tilt_rad):.0f} deg > "
                            f"{math.degrees(p.max_tilt_rad):.0f} deg")
            return
        if (inp.control_error_m is not None and inp.control_error_m > p.max_control_error_m
                and inp.reference_age_s <= p.reference_stale_s):
            self._emergency(t, f"control error {inp.control_error_m:.2f} m > "
                            f"{p.max_control_error_m:g} m")
            return
        why = self._centre_offset(inp)
        if why:
            self._emergency(t, why)
            return
        e = inp.estimate
        if inp.estimate_age_s > p.estimate_lost_s or (
                e is not None and e.health is EstimateHealth.LOST):
            why = ("estimate lost" if e is not None and e.health is EstimateHealth.LOST
                   else f"no estimate for {inp.estimate_age_s:.2f} s")
            self._emergency(t, why)
            return
        if inp.reference_age_s > p.reference_lost_s and self._in_phase_s() > p.reference_lost_s:
            self._emergency(t, f"no reference for {inp.reference_age_s:.2f} s")
            return
        # -- soft failsafes: hover
        stale = self._stale(inp)
        if self.phase is MissionPhase.HOLD:
            self._hold(inp, stale)
            return
        if stale and self.phase in (MissionPhase.TAKEOFF, MissionPhase.NAVIGATE):
            self._enter_hold(t, stale)
            return
        if self.phase is MissionPhase.TAKEOFF:
            self._takeoff(inp)
        elif self.phase is MissionPhase.NAVIGATE:
            self._navigate(inp)
        elif self.phase is MissionPhase.LAND:
            self._land(inp)

    def _centre_offset(self, inp: MissionInputs) -> str:
        """LiDAR/estimate consistency: where the navigator puts the tunnel centre relative to
        the vehicle (fresh waypoints only)."""
        p, e, wp = self.p, inp.estimate, inp.waypoint
        bad = ""
        if (e is not None and wp is not None and inp.waypoint_age_s <= p.waypoint_stale_s
                and self.phase is not MissionPhase.LAND):
            dz = wp.c_w_m[2] - e.pos_w_m[2]
            if dz < -p.max_centre_offset_m:
                bad = f"tunnel centre {-dz:.1f} m below the vehicle (LiDAR vs estimate)"
            elif self.phase is MissionPhase.NAVIGATE and dz > p.max_centre_offset_m:
                bad = f"tunnel centre {dz:.1f} m above the vehicle (LiDAR vs estimate)"
        if not bad:
            self._offset_since_ns = None
            return ""
        if self._offset_since_ns is None:
            self._offset_since_ns = inp.t_ns
        return bad if self._age_since(self._offset_since_ns) >= p.centre_offset_s else ""

    def _stale(self, inp: MissionInputs) -> str:
        p = self.p
        if inp.estimate_age_s > p.estimate_stale_s:
            return f"estimate stale ({inp.estimate_age_s:.2f} s)"
        if inp.reference_age_s > p.reference_stale_s:
            return f"reference stale ({inp.reference_age_s:.2f} s)"
        if p.check_lidar and inp.lidar_age_s > p.lidar_stale_s:
            return f"LiDAR stale ({inp.lidar_age_s:.2f} s)"
        if (p.check_waypoint and self.phase in (MissionPhase.NAVIGATE, MissionPhase.HOLD)
                and inp.waypoint_age_s > p.waypoint_stale_s):
            return f"navigator stale ({inp.waypoint_age_s:.2f} s)"
        return ""

    def _enter_hold(self, t: int, why: str) -> None:
        self.stats.holds += 1
        self._resume = self.phase
        self._fresh_since_ns = None
        if self.stats.holds > self.p.max_holds:
            self._land_now(t, f"{why}: hold #{self.stats.holds} > {self.p.max_holds}")
            return
        self._enter(MissionPhase.HOLD, t, why)
        self._set_tracker(TrackerMode.HOLD, 0.0)

    def _hold(self, inp: MissionInputs, stale: str) -> None:
        t = inp.t_ns
        if stale:
            self._fresh_since_ns = None
            self.reason = stale
            if self._in_phase_s() > self.p.hold_timeout_s:
                self._land_now(t, f"hold for {self.p.hold_timeout_s:g} s: {stale}")
            return
        if self._fresh_since_ns is None:
            self._fresh_since_ns = t
        if self._age_since(self._fresh_since_ns) >= self.p.recover_s:
            resume = self._resume
            self._enter(resume, t, f"inputs back: resuming {resume.value}")
            if resume is MissionPhase.TAKEOFF:
                self._set_tracker(TrackerMode.TAKEOFF, self.target_alt_m or 0.0)
            else:
                self._set_tracker(TrackerMode.FOLLOW, 0.0)

    def _takeoff(self, inp: MissionInputs) -> None:
        p, t, e = self.p, inp.t_ns, inp.estimate
        if self._in_phase_s() > p.takeoff_timeout_s:
            self._land_now(t, f"take-off not done after {p.takeoff_timeout_s:g} s")
            return
        if e is None or self.target_alt_m is None:
            return
        cz = self._navigator_cz(inp) if p.takeoff_alt_m <= 0 else None
        if cz is not None and abs(cz - self.target_alt_m) > p.retarget_m:
            self._events.append(f"take-off retargeted {self.target_alt_m:.2f} -> {cz:.2f} m "
                                "(navigator Cz)")
            self.target_alt_m = cz
            self.reason = f"climbing to {cz:.2f} m (navigator Cz)"
            self._set_tracker(TrackerMode.TAKEOFF, cz)
            return
        if abs(e.pos_w_m[2] - self.target_alt_m) <= p.takeoff_tol_m and abs(
                e.vel_w_mps[2]) <= p.takeoff_vz_tol_mps:
            self._enter(MissionPhase.NAVIGATE, t, f"at {e.pos_w_m[2]:.2f} m: following the "
                        f"navigator for {p.length_m:g} m")
            self._anchor = (float(e.pos_w_m[0]), float(e.pos_w_m[1]))
            self._set_tracker(TrackerMode.FOLLOW, 0.0)

    def _navigate(self, inp: MissionInputs) -> None:
        p, t = self.p, inp.t_ns
        if self.distance_m >= p.length_m:
            self._land_now(t, f"mission length {p.length_m:g} m flown")
            return
        wp = inp.waypoint
        if wp is not None and wp.hold:
            if self._nav_hold_since_ns is None:
                self._nav_hold_since_ns = t
            if self._age_since(self._nav_hold_since_ns) >= p.nav_hold_land_s:
                self._land_now(t, f"navigator holding for {p.nav_hold_land_s:g} s (end of "
                               f"tunnel / mission complete) at {self.distance_m:.1f} m")
        else:
            self._nav_hold_since_ns = None

    def _land(self, inp: MissionInputs) -> None:
        p, v = self.p, inp.vehicle
        if v is not None and not v.armed:
            return  # disarmed: LANDED once the status grace is over
        if v is not None and v.landed is LandedState.ON_GROUND:
            self.reason = "on the ground: disarming"
            self._request(VehicleCommandKind.DISARM, FlightMode.UNKNOWN)
            return
        if not self._fcu_landing and (self._low(inp) or self._in_phase_s() > p.land_timeout_s):
            # the last part of the descent and the touch-down are the FCU's (its land detector
            # cuts the motors and disarms); the NUC's controller would fight the ground
            self._fcu_landing = True
            self.reason = (f"{'low' if self._low(inp) else 'landing slow'}: handing the "
                           "touch-down to the FCU (AUTO.LAND)")
            self._events.append(self.reason)
            self._pending = None
            self._want = (VehicleCommandKind.SET_MODE, FlightMode.LAND)
            return
        if self._fcu_landing and self._in_phase_s() > 2 * p.land_timeout_s:
            self._emergency(inp.t_ns, f"still not landed after {2 * p.land_timeout_s:g} s")

    def _low(self, inp: MissionInputs) -> bool:
        e = inp.estimate
        if e is None or self.home_xyz is None:
            return False
        return e.pos_w_m[2] - self.home_xyz[2] <= self.p.handoff_alt_m

    def _down(self, inp: MissionInputs) -> bool:
        e = inp.estimate
        if e is None or self.home_xyz is None:
            return False
        return (e.pos_w_m[2] - self.home_xyz[2] <= self.p.landed_alt_m
                and abs(e.vel_w_mps[2]) < 0.2)

    def _land_now(self, t: int, why: str) -> None:
        self._enter(MissionPhase.LAND, t, why)
        self._set_tracker(TrackerMode.LAND, 0.0)

    def _emergency(self, t: int, why: str, fcu_land: bool = True) -> None:
        self._enter(MissionPhase.EMERGENCY_LAND, t, why)
        self._set_tracker(TrackerMode.LAND, 0.0)
        self._pending = None
        self._want = (VehicleCommandKind.SET_MODE, FlightMode.LAND) if fcu_land else None

    # ------------------------------------------------------------------ outputs
    def _request(self, kind: VehicleCommandKind, mode: FlightMode) -> None:
        if self._pending is None and self._want is None:
            self._want = (kind, mode)

    def _vehicle_command(self, t: int) -> VehicleCommand | None:
        if self._want is None or self._pending is not None or t < self._retry_at_ns:
            return None
        kind, mode = self._want
        self._pending = _Pending(kind, mode, t)
        return VehicleCommand(t_ns=t, kind=kind, mode=mode)

    def _set_tracker(self, mode: TrackerMode, alt: float) -> None:
        if mode is not self._tracker or alt != self._tracker_alt:
            self._tracker_dirty = True
        self._tracker = mode
        self._tracker_alt = alt

    def _tracker_output(self, t: int) -> TrackerCommand | None:
        if self._tracker is None:
            return None
        due = self._tracker_sent_ns is None or (
            t - self._tracker_sent_ns >= self.p.tracker_republish_s * 1e9)
        if not (self._tracker_dirty or due):
            return None
        self._tracker_dirty = False
        self._tracker_sent_ns = t
        speed = self.p.max_speed_mps if self._tracker is TrackerMode.FOLLOW else 0.0
        return TrackerCommand(t_ns=t, mode=self._tracker, target_alt_m=self._tracker_alt,
                              max_speed_mps=speed)

    def _update_distance(self, inp: MissionInputs) -> None:
        """Forward distance flown since NAVIGATE began: the advance along the heading, in
        steps of >= 0.25 m, so estimate jitter and outliers do not add up
        (:func:`domain.poses.forward_step`)."""
        e = inp.estimate
        if e is None or self._anchor is None or inp.estimate_age_s > self.p.estimate_lost_s:
            return
        d = forward_step(self._anchor, e.pos_w_m, e.q_wb, 0.25)
        if d is not None:
            self.distance_m += d
            self._anchor = (float(e.pos_w_m[0]), float(e.pos_w_m[1]))
