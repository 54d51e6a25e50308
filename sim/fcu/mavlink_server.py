"""A PX4-SITL-like MAVLink 2 endpoint: a pure protocol/state core and a thin UDP shell.

:class:`FcuCore` is the flight controller's "commander + mavlink" part. It never reads a clock
and owns no socket: it is given decoded pymavlink messages (with the link they came in on) and
the time ``t_ns`` and returns the messages to send (:class:`Outgoing`). Each control tick,
:meth:`FcuCore.update` takes the IMU/attitude sample, runs the local-position estimator, the land
detector, failsafes and telemetry streams; :meth:`FcuCore.setpoint` and
:meth:`FcuCore.estimate` then feed :class:`sim.fcu.control.FlightController`.

What it does, like PX4 (see the field notes on what an unmodified MAVSDK client needs):

* HEARTBEAT from sysid 1 / component 1, MAV_AUTOPILOT_PX4, MAV_TYPE_QUADROTOR; base_mode has
  CUSTOM_MODE_ENABLED (+ SAFETY_ARMED when armed, + PX4's AUTO/GUIDED/STABILIZE flags for the
  autonomous modes); ``custom_mode = main << 16 | sub << 24`` (:class:`Px4Mode`). A heartbeat is
  also sent at once on any arming or mode change.
* COMMAND_LONG / COMMAND_INT answered with COMMAND_ACK addressed to the sender on its link:
  ARM_DISARM (400), DO_SET_MODE (176), NAV_TAKEOFF (22), NAV_LAND (21), REQUEST_MESSAGE (512:
  AUTOPILOT_VERSION, HOME_POSITION and every streamed message), REQUEST_AUTOPILOT_CAPABILITIES
  (520), SET/GET_MESSAGE_INTERVAL (511/510), GET_HOME_POSITION (410); UNSUPPORTED otherwise.
  Unused parameters may be NaN (MAVSDK sends NaN for them). DO_SET_MODE accepts OFFBOARD,
  AUTO.LOITER, AUTO.LAND and AUTO.TAKEOFF and denies the RC/mission modes it does not fly.
  TIMESYNC and PING requests are answered too.
* Offboard: SET_ATTITUDE_TARGET (body rates + thrust when type_mask bit 7 says "ignore
  attitude", else attitude + thrust) and SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED,
  LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED). Any setpoint is proof of life. Switching to
  OFFBOARD needs a setpoint younger than ``offboard_loss_s``; a position/velocity/acceleration
  setpoint also needs a valid local position. Without a setpoint for ``offboard_loss_s``
  (COM_OF_LOSS_T = 1.0 s) the vehicle leaves OFFBOARD: AUTO.LOITER (hold) for
  ``failsafe_hold_s``, then AUTO.LAND; straight to AUTO.LAND (descend) without local position.
* Failsafes fly the FCU's own estimate: when the aiding stops (the NUC link dropped with the
  setpoints) the estimate dead-reckons on the FCU's IMU for ``deadreckon_s``
  (EKF2_NOAID_TOUT); the failsafe hold brakes to a stop and holds on it, lands once the last
  aiding is ``failsafe_deadreckon_land_s`` old, and the landing holds its horizontal position
  on it while dead reckoning lasts (only then a level descent). Hold and land first brake to a
  stop (zero horizontal velocity), then hold where they stopped, as PX4's do (no flying back
  to where the vehicle was at the switch). An estimator reset (the aiding
  back, e.g. the link up again) moves the hold point with the estimate, as PX4 shifts its
  setpoints by the reset delta, so a jump of the estimate does not move the vehicle.
  Before COM_OF_LOSS_T ends OFFBOARD, a body-rate setpoint older than
  ``rate_setpoint_timeout_s`` is no longer flown: the vehicle levels and holds its vertical
  speed at zero (ArduPilot's guided attitude timeout levels it too); held for the whole second
  as PX4 does, the rate the NUC's MPC commanded at the drop kept pitching the vehicle (a 3 s
  link-drop flight reached 6.8 m/s from 3.3 m/s and lost 0.8 m of height before the hold).
* Local position (LOCAL_POSITION_NED) comes from the NUC: VISION_POSITION_ESTIMATE or ODOMETRY,
  fused with the IMU; it is invalid 0.5 s after the last one (position offboard then fails over
  to AUTO.LAND). ``local_position_source="truth"`` makes the SITL's truth the estimate. A baro
  height filter (when the sensors give one) keeps the vertical speed for descending/landing
  without the NUC.
* GNSS (when the sensors carry a receiver's output, :mod:`sim.fcu.gnss`): the first 3D fix
  sets the EKF origin (GPS_GLOBAL_ORIGIN, also from SET_GPS_GLOBAL_ORIGIN while unset), which
  is then kept; fixes are fused as a position aiding source beside the NUC's vision
  (:class:`~sim.fcu.estimator.LocalPositionEstimator`: GNSS preferred, the other tracked with
  its frame offset, a continuous hand-over when one falls silent, e.g. at a tunnel portal).
  SYS_STATUS reports the receiver (MAV_SYS_STATUS_SENSOR_GPS present, healthy with a fresh
  fix: MAVSDK's ``is_global_position_ok``); GLOBAL_POSITION_INT is origin + local position,
  so it continues without GNSS; HOME_POSITION carries latitude/longitude/altitude.
  [EKF2_GPS_CTRL], [EKF2_EV_CTRL] and [COM_ARM_WO_GPS] as in PX4.
* Streams per link (rates changeable with SET_MESSAGE_INTERVAL on that link): HEARTBEAT,
  SYS_STATUS, EXTENDED_SYS_STATE, ATTITUDE, ATTITUDE_QUATERNION, HIGHRES_IMU,
  LOCAL_POSITION_NED (only while valid), HOME_POSITION (once set), and on the API link
  GPS_RAW_INT, GLOBAL_POSITION_INT, GPS_GLOBAL_ORIGIN (only with a receiver / an origin);
  ODOMETRY (with the estimator's reset counter) on request.
* QGroundControl's basics: the parameter protocol over :mod:`sim.fcu.params` (PX4 names,
  REAL32/INT32, bytewise INT32 encoding; PARAM_REQUEST_LIST / _READ / PARAM_SET), the
  mission protocol's minimum (empty plans: MISSION_REQUEST_LIST -> MISSION_COUNT 0,
  MISSION_CLEAR_ALL -> MISSION_ACK; a non-empty upload is refused) and STATUSTEXT for arming,
  mode changes, failsafes, GNSS loss and aiding switches (chunked above 50 bytes).
* Auto-disarm 2 s after landing (COM_DISARM_LAND) and 10 s after arming without taking off
  (COM_DISARM_PRFLT); disarming in the air needs the force magic 21196.

Frames: everything inside is in the stack's world frame (x fwd, y left, z up) / body FLU;
MAVLink NED/FRD only appear at the message boundary, converted with :mod:`domain.frames`.

:class:`MavlinkUdpShell` binds one UDP socket per link (PX4 SITL style: the offboard-API link
sends to 127.0.0.1:14540 until someone talks to it, then answers the last sender), parses,
calls the core and sends what it returns.
"""

from __future__ import annotations

import enum
import logging
import math
import select
import socket
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from domain import frames
from sim.airframe import GRAVITY_MPS2, quat_from_euler, quat_to_euler, quat_to_rotmat
from sim.fcu import params as fcu_params
from sim.fcu.control import (
    AttitudeSetpoint,
    ControlParams,
    Estimate,
    IdleSetpoint,
    RateSetpoint,
    Setpoint,
    TrajectorySetpoint,
)
from sim.fcu.estimator import (
    AidSource,
    EstimatorParams,
    LandDetector,
    LandDetectorParams,
    LandedState,
    LocalPositionEstimator,
    VerticalFilter,
)
from sim.fcu.gnss import GeoPoint, GnssFix, geodetic_to_ned, ned_to_geodetic

MAV = mavlink
_log = logging.getLogger(__name__)
FORCE_MAGIC = 21196
"""param2 of ARM_DISARM that forces arming/disarming (PX4/MAVLink convention)."""

# Message ids used below
MSG_HEARTBEAT = MAV.MAVLINK_MSG_ID_HEARTBEAT
MSG_SYS_STATUS = MAV.MAVLINK_MSG_ID_SYS_STATUS
MSG_ATTITUDE = MAV.MAVLINK_MSG_ID_ATTITUDE
MSG_ATTITUDE_QUATERNION = MAV.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
MSG_LOCAL_POSITION_NED = MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_HIGHRES_IMU = MAV.MAVLINK_MSG_ID_HIGHRES_IMU
MSG_EXTENDED_SYS_STATE = MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
MSG_HOME_POSITION = MAV.MAVLINK_MSG_ID_HOME_POSITION
MSG_AUTOPILOT_VERSION = MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MSG_GPS_RAW_INT = MAV.MAVLINK_MSG_ID_GPS_RAW_INT
MSG_GLOBAL_POSITION_INT = MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_GPS_GLOBAL_ORIGIN = MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
MSG_ODOMETRY = MAV.MAVLINK_MSG_ID_ODOMETRY

# Deprecated NED-like frames PX4 still accepts in ODOMETRY (not in the current common.xml).
_MAV_FRAME_MOCAP_NED = 14
_MAV_FRAME_VISION_NED = 16
_MAV_FRAME_ESTIM_NED = 18
_LOCAL_FRAMES = {
    MAV.MAV_FRAME_LOCAL_NED,
    MAV.MAV_FRAME_LOCAL_FRD,
    _MAV_FRAME_MOCAP_NED,
    _MAV_FRAME_VISION_NED,
    _MAV_FRAME_ESTIM_NED,
}


class Px4Mode(enum.Enum):
    """PX4 flight modes as ``(main_mode, sub_mode)`` of ``px4_custom_mode``."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    AUTO_READY = (4, 1)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_MISSION = (4, 4)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)
    ACRO = (5, 0)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT ``custom_mode``: ``main << 16 | sub << 24``."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode | None:
        """Mode of a HEARTBEAT ``custom_mode`` (None if unknown)."""
        return cls.from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> Px4Mode | None:
        """Mode of DO_SET_MODE's param2/param3 (None if unknown; the sub-mode only matters
        for AUTO)."""
        if main != 4:
            sub = 0
        for m in cls:
            if m.value == (main, sub):
                return m
        return None

    @property
    def is_auto(self) -> bool:
        """Autonomous mode (AUTO.* or OFFBOARD)."""
        return self.value[0] in (4, 6)


MODE_NAMES = {
    Px4Mode.OFFBOARD: "Offboard",
    Px4Mode.AUTO_LOITER: "Hold",
    Px4Mode.AUTO_LAND: "Land",
    Px4Mode.AUTO_TAKEOFF: "Takeoff",
}
"""What PX4/QGC call the modes this SITL flies."""

SUPPORTED_MODES = frozenset(
    {Px4Mode.OFFBOARD, Px4Mode.AUTO_LOITER, Px4Mode.AUTO_LAND, Px4Mode.AUTO_TAKEOFF}
)
"""Modes this SITL flies; the others (RC modes, mission, RTL) are denied."""


@dataclass(frozen=True)
class LinkConfig:
    """One MAVLink link (one PX4 ``mavlink`` instance): its name and default stream rates."""

    name: str
    streams_hz: dict[int, float] = field(default_factory=dict)
    """Message id -> rate [Hz]. HEARTBEAT is always streamed (at ``FcuConfig.heartbeat_hz``)
    unless listed here with rate 0."""


API_STREAMS: dict[int, float] = {
    MSG_SYS_STATUS: 5.0,
    MSG_EXTENDED_SYS_STATE: 5.0,
    MSG_ATTITUDE: 20.0,
    MSG_ATTITUDE_QUATERNION: 50.0,
    MSG_HIGHRES_IMU: 50.0,
    MSG_LOCAL_POSITION_NED: 30.0,
    MSG_HOME_POSITION: 1.0,
    MSG_GPS_RAW_INT: 5.0,
    MSG_GLOBAL_POSITION_INT: 10.0,
    MSG_GPS_GLOBAL_ORIGIN: 0.5,
}
"""Default streams of the offboard-API link (PX4's "onboard"-like rates, trimmed). The GNSS /
global ones are only sent while they have something to say (a receiver, an origin)."""

NUC_STREAMS: dict[int, float] = {
    MSG_SYS_STATUS: 5.0,
    MSG_EXTENDED_SYS_STATE: 5.0,
    MSG_ATTITUDE_QUATERNION: 100.0,
    MSG_HIGHRES_IMU: 100.0,
    MSG_LOCAL_POSITION_NED: 50.0,
    MSG_HOME_POSITION: 1.0,
}
"""Default streams of the NUC bridge link (100 Hz like MRS's Pixhawk -> NUC streams)."""

STREAMABLE = frozenset(
    {
        MSG_HEARTBEAT,
        MSG_SYS_STATUS,
        MSG_EXTENDED_SYS_STATE,
        MSG_ATTITUDE,
        MSG_ATTITUDE_QUATERNION,
        MSG_HIGHRES_IMU,
        MSG_LOCAL_POSITION_NED,
        MSG_HOME_POSITION,
        MSG_GPS_RAW_INT,
        MSG_GLOBAL_POSITION_INT,
        MSG_GPS_GLOBAL_ORIGIN,
        MSG_ODOMETRY,
    }
)


BRAKED_MPS = 0.2
"""Horizontal speed below which a hold / land that braked takes its hold point [m/s]."""


@dataclass(frozen=True)
class FcuConfig:
    """Configuration of :class:`FcuCore` (PX4 parameter names in brackets)."""

    system_id: int = 1
    component_id: int = 1
    links: tuple[LinkConfig, ...] = (
        LinkConfig("api", dict(API_STREAMS)),
        LinkConfig("nuc", dict(NUC_STREAMS)),
    )
    heartbeat_hz: float = 1.0
    offboard_loss_s: float = 1.0
    """[COM_OF_LOSS_T] setpoint silence that ends OFFBOARD [s]."""
    failsafe_hold_s: float = 5.0
    """How long the offboard-loss failsafe holds before it lands [s]."""
    rate_setpoint_timeout_s: float = 0.2
    """A body-rate setpoint older than this is flown as level attitude holding the vertical
    speed at zero until the offboard-loss failsafe (<= 0: the last one is held, as PX4) [s]."""
    failsafe_deadreckon_land_s: float = 2.0
    """A hold flown on dead reckoning alone (no aiding) lands once the last aiding is this old
    [s]: braked to a stop by then (1 s after COM_OF_LOSS_T), with the rest of the estimator's
    ``deadreckon_s`` (5 s) left for the descent."""
    disarm_land_s: float = 2.0
    """[COM_DISARM_LAND] auto-disarm this long after landing; <= 0 disables [s]."""
    disarm_preflight_s: float = 10.0
    """[COM_DISARM_PRFLT] auto-disarm if not taken off this long after arming; <= 0 disables."""
    land_speed_mps: float = 0.7
    """[MPC_LAND_SPEED] descent speed in AUTO.LAND [m/s]."""
    takeoff_alt_m: float = 2.5
    """[MIS_TAKEOFF_ALT] climb of AUTO.TAKEOFF when NAV_TAKEOFF gives no altitude [m]."""
    descend_thrust_ratio: float = 0.92
    """Thrust (of hover) of the descend fallback without local position and without baro."""
    descend_vz_gain: float = 5.0
    """Vertical-speed gain of the descend fallback on the baro estimate [1/s]."""
    local_position_source: str = "nuc"
    """``"nuc"``: estimated from the aiding sources, the NUC's VISION_POSITION_ESTIMATE /
    ODOMETRY and a GNSS fix when the sensors carry one (as on the real drone);
    ``"truth"``: the simulator's truth (SITL convenience, needs truth in the sensors)."""
    gnss_ctrl: int = 7
    """[EKF2_GPS_CTRL] GNSS fusion bits: 1 horizontal position, 2 altitude, 4 velocity."""
    ev_ctrl: int = 15
    """[EKF2_EV_CTRL] external-vision fusion bits: 1 horizontal position, 2 vertical
    position, 4 velocity (8 yaw: not fused here, the attitude is the IMU's)."""
    arm_without_gnss: int = 1
    """[COM_ARM_WO_GPS] 1: arming allowed without a GNSS fix; 0: a configured receiver must
    have a 3D fix to arm."""
    gnss_timeout_s: float = 0.5
    """A GNSS fix older than this no longer counts (health, fusion) [s]."""
    initial_mode: Px4Mode = Px4Mode.AUTO_LOITER
    control: ControlParams = field(default_factory=ControlParams)
    """The control parameters (hover thrust, limits) the commander plans with."""
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    land_detector: LandDetectorParams = field(default_factory=LandDetectorParams)
    battery_voltage_v: float = 24.0
    flight_sw_version: tuple[int, int, int] = (1, 15, 0)
    uid: int = 0xAD17_0001


@dataclass(frozen=True)
class FcuSensors:
    """One sample of what the flight controller measures (world / body FLU, SI units).

    ``q_wb`` (x, y, z, w) is the attitude estimate (:mod:`sim.fcu.ahrs`'s), ``omega_b`` the
    bias-corrected gyro [rad/s],
    ``specific_force_b`` the accelerometer [m/s^2] (+g on z at rest). ``truth_*`` are only used
    with ``local_position_source="truth"``; ``baro_alt_m`` keeps a height/vertical-speed estimate
    without the NUC (descend and land detection).
    """

    q_wb: np.ndarray
    omega_b: np.ndarray
    specific_force_b: np.ndarray
    truth_pos_w: np.ndarray | None = None
    truth_vel_w: np.ndarray | None = None
    baro_alt_m: float | None = None
    """Barometric altitude above the boot reference [m, up]; None = no barometer."""
    gnss: GnssFix | None = None
    """A GNSS receiver output new at this tick (fix or no fix); None = none this tick."""


@dataclass(frozen=True)
class Outgoing:
    """A message to send: on ``link`` (a link name), or on every link when ``link`` is None."""

    msg: mavlink.MAVLink_message
    link: str | None = None


@dataclass
class _Stream:
    interval_ns: int
    next_ns: int


@dataclass
class _Command:
    """COMMAND_LONG and COMMAND_INT reduced to what the handlers need."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    src_system: int
    src_component: int
    link: str


def _iparam(x: float, default: int = 0) -> int:
    """Integer value of a command parameter; MAVSDK sends NaN for unused ones."""
    try:
        return round(float(x)) if math.isfinite(float(x)) else default
    except (TypeError, ValueError):
        return default


def _fparam(x: float, default: float = 0.0) -> float:
    """Float value of a command parameter; NaN -> ``default``."""
    try:
        return float(x) if math.isfinite(float(x)) else default
    except (TypeError, ValueError):
        return default


def _ack(cmd: _Command, result: int) -> Outgoing:
    return Outgoing(
        MAV.MAVLink_command_ack_message(
            cmd.command, result, 0, 0, cmd.src_system, cmd.src_component
        ),
        cmd.link,
    )


# --------------------------------------------------------------------------------------------
# Setpoint decoding (pure functions, unit-tested)
# --------------------------------------------------------------------------------------------


def attitude_target_to_setpoint(
    msg: mavlink.MAVLink_set_attitude_target_message, last_thrust: float = 0.0
) -> RateSetpoint | AttitudeSetpoint | None:
    """SET_ATTITUDE_TARGET (NED/FRD, MAVLink ``q = [w, x, y, z]``) -> a stack setpoint (FLU).

    type_mask bit 7 (128) ignores the attitude -> :class:`RateSetpoint`; otherwise an
    :class:`AttitudeSetpoint` with the (not ignored) body rates as feed-forward. Bit 6 (64)
    ignores thrust (the last thrust is kept). Ignored or non-finite rates count as 0. None for an
    unusable message (non-finite attitude or thrust).
    """
    mask = int(msg.type_mask)
    thrust = last_thrust if mask & MAV.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE else msg.thrust
    if not math.isfinite(thrust):
        return None
    thrust = min(max(float(thrust), 0.0), 1.0)
    rates_frd = [msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate]
    for bit, i in ((1, 0), (2, 1), (4, 2)):
        if mask & bit or not math.isfinite(rates_frd[i]):
            rates_frd[i] = 0.0
    rates_b = tuple(float(x) for x in frames.frd_to_flu(rates_frd))
    if mask & MAV.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
        return RateSetpoint(rates_b=rates_b, thrust_norm=thrust)  # type: ignore[arg-type]
    q_ned = frames.wxyz_to_xyzw(msg.q)
    n = float(np.linalg.norm(q_ned))
    if not math.isfinite(n) or n < 1e-6:
        return None
    q_wb = frames.quat_ned_frd_to_wb(q_ned / n)
    return AttitudeSetpoint(
        q_wb=tuple(float(x) for x in q_wb),  # type: ignore[arg-type]
        thrust_norm=thrust,
        rates_ff_b=rates_b,  # type: ignore[arg-type]
    )


def _masked(values: Sequence[float], mask: int, bits: Sequence[int]) -> np.ndarray:
    return np.array(
        [
            math.nan if (mask & b) or not math.isfinite(v) else float(v)
            for v, b in zip(values, bits, strict=True)
        ]
    )


def position_target_to_setpoint(
    msg: mavlink.MAVLink_set_position_target_local_ned_message,
    pos_w: np.ndarray | None,
    yaw_w: float,
) -> TrajectorySetpoint | None:
    """SET_POSITION_TARGET_LOCAL_NED -> :class:`TrajectorySetpoint` in the world frame.

    ``pos_w`` [m, world] and ``yaw_w`` [rad] are the current estimate, needed by the offset and
    body frames (an offset position without ``pos_w`` is dropped). Ignored (type_mask) and
    non-finite fields become NaN. Returns None for unsupported frames and force setpoints.
    """
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    if mask & MAV.POSITION_TARGET_TYPEMASK_FORCE_SET:
        return None
    if frame not in (
        MAV.MAV_FRAME_LOCAL_NED,
        MAV.MAV_FRAME_LOCAL_OFFSET_NED,
        MAV.MAV_FRAME_BODY_NED,
        MAV.MAV_FRAME_BODY_OFFSET_NED,
    ):
        return None
    pos = _masked((msg.x, msg.y, msg.z), mask, (1, 2, 4))
    vel = _masked((msg.vx, msg.vy, msg.vz), mask, (8, 16, 32))
    acc = _masked((msg.afx, msg.afy, msg.afz), mask, (64, 128, 256))
    yaw_ned_now = frames.yaw_flu_to_ned(yaw_w)
    if frame in (MAV.MAV_FRAME_BODY_NED, MAV.MAV_FRAME_BODY_OFFSET_NED):
        c, s = math.cos(yaw_ned_now), math.sin(yaw_ned_now)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        # NaN-safe rotation: rotate the horizontal pair only if both are given
        for v in (pos, vel, acc):
            if np.all(np.isfinite(v[:2])):
                v[:2] = rot[:2, :2] @ v[:2]
            else:
                v[:2] = math.nan
    if frame != MAV.MAV_FRAME_LOCAL_NED:
        if pos_w is None:
            pos[:] = math.nan
        else:
            pos = pos + frames.flu_to_ned(pos_w)
    yaw = math.nan
    yaw_rate = math.nan
    if not mask & MAV.POSITION_TARGET_TYPEMASK_YAW_IGNORE and math.isfinite(msg.yaw):
        yaw = frames.wrap_pi(frames.yaw_ned_to_flu(float(msg.yaw)))
    if not mask & MAV.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE and math.isfinite(msg.yaw_rate):
        yaw_rate = -float(msg.yaw_rate)
    return TrajectorySetpoint(
        pos_w=tuple(float(x) for x in frames.ned_to_flu(pos)),  # type: ignore[arg-type]
        vel_w=tuple(float(x) for x in frames.ned_to_flu(vel)),  # type: ignore[arg-type]
        acc_w=tuple(float(x) for x in frames.ned_to_flu(acc)),  # type: ignore[arg-type]
        yaw=yaw,
        yaw_rate=yaw_rate,
    )


# --------------------------------------------------------------------------------------------
# The core
# --------------------------------------------------------------------------------------------


class FcuCore:
    """Pure MAVLink protocol + commander state machine (see module doc). Not thread-safe."""

    def __init__(self, config: FcuConfig | None = None, t_ns: int = 0) -> None:
        self.cfg = config or FcuConfig()
        self.boot_ns = t_ns
        self.t_ns = t_ns
        self.armed = False
        self.mode: Px4Mode = self.cfg.initial_mode
        self.failsafe: str | None = None
        """Why a failsafe is active ("offboard_loss", "position_loss"), or None."""
        self.estimator = LocalPositionEstimator(self.cfg.estimator)
        self.land_detector = LandDetector(self.cfg.land_detector)
        self.baro = VerticalFilter()
        self.offboard_setpoint: RateSetpoint | AttitudeSetpoint | TrajectorySetpoint | None = None
        self.last_setpoint_ns: int | None = None
        self.home_w: np.ndarray | None = None
        self.home_yaw = 0.0
        self._hold_pos_w = np.zeros(3)
        self._hold_from_estimate = False
        """Whether ``_hold_pos_w`` was taken from a usable estimate (else it is recaptured as
        soon as there is one)."""
        self._hold_yaw = 0.0
        self._braking = False
        """Hold / land entered while moving: zero horizontal velocity until below
        ``BRAKED_MPS``, then the hold point is taken there."""
        self._mode_since_ns = t_ns
        self._armed_ns: int | None = None
        self._landed_since_ns: int | None = None
        self._takeoff_target_z: float | None = None
        self._last_thrust = 0.0
        self._sensors: FcuSensors | None = None
        self.vision_q_wb: np.ndarray | None = None
        """Last attitude the NUC reported (x, y, z, w; kept for diagnostics, not fused)."""
        self.origin: GeoPoint | None = None
        """The EKF origin (GPS_GLOBAL_ORIGIN): the geodetic point of the local frame's zero.
        Set once, from the first GNSS fix or SET_GPS_GLOBAL_ORIGIN, and kept (through the
        portal transition too)."""
        self.gnss_fix: GnssFix | None = None
        """The receiver's last output (None: no receiver has reported)."""
        self._gnss_was_ok = False
        self._primary: AidSource | None = None
        self._text_id = 0
        self._streams: dict[str, dict[int, _Stream]] = {}
        self._defaults: dict[str, dict[int, float]] = {}
        for link in self.cfg.links:
            rates = {MSG_HEARTBEAT: self.cfg.heartbeat_hz, **link.streams_hz}
            self._defaults[link.name] = rates
            self._streams[link.name] = {
                mid: _Stream(int(1e9 / hz), t_ns) for mid, hz in rates.items() if hz > 0.0
            }
        self.unhandled: dict[str, int] = {}
        """Count of received message types nobody handles (diagnostics)."""

    # ------------------------------------------------------------------ state queries

    @property
    def link_names(self) -> tuple[str, ...]:
        """Names of the configured links."""
        return tuple(link.name for link in self.cfg.links)

    @property
    def landed_state(self) -> LandedState:
        """MAV_LANDED_STATE as reported in EXTENDED_SYS_STATE."""
        if not self.armed or self.land_detector.landed:
            return LandedState.ON_GROUND
        if self.mode == Px4Mode.AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode == Px4Mode.AUTO_LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

    @property
    def landed(self) -> bool:
        """True while the land detector says ON_GROUND (always when disarmed)."""
        return not self.armed or self.land_detector.landed

    def local_position_valid(self, t_ns: int | None = None) -> bool:
        """True while the local position estimate is valid."""
        return self.estimator.valid(self.t_ns if t_ns is None else t_ns)

    def position_usable(self, t_ns: int | None = None) -> bool:
        """The local position is valid, or dead-reckoning (what the failsafes fly on)."""
        t = self.t_ns if t_ns is None else t_ns
        return self.local_position_valid(t) or self.estimator.dead_reckoning(t)

    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode of the current mode."""
        return self.mode.custom_mode

    def base_mode(self) -> int:
        """HEARTBEAT base_mode (PX4's flag set)."""
        bm = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            bm |= MAV.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode.is_auto:
            bm |= (
                MAV.MAV_MODE_FLAG_AUTO_ENABLED
                | MAV.MAV_MODE_FLAG_GUIDED_ENABLED
                | MAV.MAV_MODE_FLAG_STABILIZE_ENABLED
            )
        return bm

    def _yaw(self) -> float:
        if self._sensors is None:
            return 0.0
        return quat_to_euler(self._sensors.q_wb)[2]

    def estimate(self) -> Estimate:
        """The estimate the control loops fly on (world/FLU; dead-reckoned position and
        velocity too, for the failsafes' hold and land)."""
        s = self._sensors
        q = np.array([0.0, 0.0, 0.0, 1.0]) if s is None else s.q_wb
        w = np.zeros(3) if s is None else s.omega_b
        if self.position_usable():
            return Estimate(q, w, self.estimator.pos_w.copy(), self.estimator.vel_w.copy())
        return Estimate(q, w)

    def _descend(self, vz_sp: float | None = None) -> AttitudeSetpoint:
        """Level attitude, thrust from the baro vertical speed toward ``vz_sp`` [m/s] (default
        the descent at ``land_speed_mps``; without a baro a fixed fraction of hover to descend,
        hover to hold)."""
        hover = self.cfg.control.hover_thrust_norm
        if self.baro.valid:
            vz_sp = -self.cfg.land_speed_mps if vz_sp is None else vz_sp
            acc = self.cfg.descend_vz_gain * (vz_sp - self.baro.vz)
            thrust = hover * (1.0 + acc / GRAVITY_MPS2)
            thrust = min(max(thrust, self.cfg.control.thr_min), 1.5 * hover)
        else:  # no baro: a fixed fraction of hover to descend, hover to hold
            thrust = self.cfg.descend_thrust_ratio * hover if vz_sp is None or vz_sp < 0 else hover
        q = quat_from_euler(0.0, 0.0, self._yaw())
        return AttitudeSetpoint(
            q_wb=(float(q[0]), float(q[1]), float(q[2]), float(q[3])), thrust_norm=thrust
        )

    def setpoint(self) -> Setpoint | None:
        """What the control loops should fly now (None = motors stopped)."""
        if not self.armed:
            return None
        mode = self.mode
        landed = self.land_detector.landed
        if mode == Px4Mode.OFFBOARD and self.offboard_setpoint is not None:
            timeout = self.cfg.rate_setpoint_timeout_s
            if (isinstance(self.offboard_setpoint, RateSetpoint) and timeout > 0.0
                    and self.last_setpoint_ns is not None
                    and self.t_ns - self.last_setpoint_ns > timeout * 1e9):
                return self._descend(0.0)  # stale rates: level, hold the height
            return self.offboard_setpoint
        if mode == Px4Mode.AUTO_TAKEOFF and self._takeoff_target_z is not None:
            p = self._hold_pos_w
            return TrajectorySetpoint(
                pos_w=(float(p[0]), float(p[1]), self._takeoff_target_z), yaw=self._hold_yaw
            )
        if landed:
            return IdleSetpoint()
        if mode == Px4Mode.AUTO_LAND:
            if self.position_usable() and self._braking:
                return TrajectorySetpoint(vel_w=(0.0, 0.0, -self.cfg.land_speed_mps),
                                          yaw=self._hold_yaw)
            if self.position_usable():
                p = self._hold_pos_w
                return TrajectorySetpoint(
                    pos_w=(float(p[0]), float(p[1]), math.nan),
                    vel_w=(math.nan, math.nan, -self.cfg.land_speed_mps),
                    yaw=self._hold_yaw,
                )
            return self._descend()
        # AUTO_LOITER (and any other mode): hold position, or descend without one
        if self.position_usable() and self._braking:
            return TrajectorySetpoint(pos_w=(math.nan, math.nan, float(self._hold_pos_w[2])),
                                      vel_w=(0.0, 0.0, math.nan), yaw=self._hold_yaw)
        if self.position_usable():
            p = self._hold_pos_w
            return TrajectorySetpoint(
                pos_w=(float(p[0]), float(p[1]), float(p[2])), yaw=self._hold_yaw
            )
        return self._descend()

    # ------------------------------------------------------------------ inputs

    def handle(self, msg: mavlink.MAVLink_message, link: str, t_ns: int) -> list[Outgoing]:
        """Process one decoded message received on ``link`` at ``t_ns``; return the replies."""
        self.t_ns = max(self.t_ns, t_ns)
        mtype = msg.get_type()
        if mtype == "COMMAND_LONG":
            if not self._for_me(msg.target_system, msg.target_component):
                return []
            cmd = _Command(
                int(msg.command),
                (
                    msg.param1,
                    msg.param2,
                    msg.param3,
                    msg.param4,
                    msg.param5,
                    msg.param6,
                    msg.param7,
                ),
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                link,
            )
            return self._command(cmd, t_ns)
        if mtype == "COMMAND_INT":
            if not self._for_me(msg.target_system, msg.target_component):
                return []
            cmd = _Command(
                int(msg.command),
                (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z),
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                link,
            )
            return self._command(cmd, t_ns)
        if mtype == "SET_ATTITUDE_TARGET":
            if not self._for_me(msg.target_system, msg.target_component):
                return []
            self.last_setpoint_ns = t_ns
            last = getattr(self.offboard_setpoint, "thrust_norm", 0.0)
            sp = attitude_target_to_setpoint(msg, last)
            if sp is not None:
                self.offboard_setpoint = sp
            return []
        if mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if not self._for_me(msg.target_system, msg.target_component):
                return []
            self.last_setpoint_ns = t_ns
            pos = self.estimator.pos_w.copy() if self.local_position_valid(t_ns) else None
            sp = position_target_to_setpoint(msg, pos, self._yaw())
            if sp is not None:
                self.offboard_setpoint = sp
            return []
        if mtype == "VISION_POSITION_ESTIMATE":
            if self.cfg.local_position_source == "nuc" and self.cfg.ev_ctrl & 3:
                pos_w = self._ev_masked(frames.ned_to_flu([msg.x, msg.y, msg.z]))
                self._aid(t_ns, pos_w, None, AidSource.VISION)
                self.vision_q_wb = frames.quat_ned_frd_to_wb(
                    quat_from_euler(msg.roll, msg.pitch, msg.yaw)
                )
            return []
        if mtype == "ODOMETRY":
            if self.cfg.local_position_source == "nuc":
                self._odometry(msg, t_ns)
            return []
        if mtype.startswith("PARAM_"):
            return self._param_message(msg, mtype, link)
        if mtype.startswith("MISSION_"):
            return self._mission_message(msg, mtype, link)
        if mtype == "SET_GPS_GLOBAL_ORIGIN":
            if msg.target_system not in (0, self.cfg.system_id):
                return []
            if self.origin is None:
                # PX4: accepted while no GNSS has set one; the local frame's zero is there
                self.origin = GeoPoint(msg.latitude * 1e-7, msg.longitude * 1e-7,
                                       msg.altitude * 1e-3)
                return [Outgoing(self._gps_global_origin(), None)]
            return [self._text("Global origin already set", 4)]
        if mtype == "TIMESYNC":
            if msg.tc1 == 0:
                return [Outgoing(MAV.MAVLink_timesync_message(t_ns, msg.ts1), link)]
            return []
        if mtype == "PING":
            if msg.target_system == 0 and msg.target_component == 0:  # a request, not a reply
                reply = MAV.MAVLink_ping_message(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
                return [Outgoing(reply, link)]
            return []
        if mtype in ("HEARTBEAT", "BAD_DATA"):
            return []
        self.unhandled[mtype] = self.unhandled.get(mtype, 0) + 1
        return []

    # ------------------------------------------------------------------ parameters / missions

    def param_value(self, name: str) -> float | int:
        """Current value of a parameter (PX4 name, PX4 units)."""
        return fcu_params.get_value(self.cfg, fcu_params.BY_NAME[name])

    def set_param(self, name: str, value: float) -> None:
        """Set a parameter (PX4 name and units); ValueError names the parameter and bounds."""
        spec = fcu_params.BY_NAME.get(name)
        if spec is None:
            raise ValueError(f"unknown parameter {name!r}")
        self.cfg = fcu_params.with_value(self.cfg, spec, value)

    def _param_value_msg(self, spec: fcu_params.ParamSpec) -> mavlink.MAVLink_param_value_message:
        value = fcu_params.get_value(self.cfg, spec)
        return MAV.MAVLink_param_value_message(
            spec.name.encode(), fcu_params.encode(spec, value), spec.ptype,
            len(fcu_params.PARAMS), fcu_params.INDEX[spec.name])

    def _param_message(self, msg: mavlink.MAVLink_message, mtype: str, link: str
                       ) -> list[Outgoing]:
        """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (PX4 semantics: unknown names
        get no answer; a refused PARAM_SET is answered with the unchanged value)."""
        if mtype not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self.unhandled[mtype] = self.unhandled.get(mtype, 0) + 1
            return []
        if not self._for_me(msg.target_system, msg.target_component):
            return []
        if mtype == "PARAM_REQUEST_LIST":
            return [Outgoing(self._param_value_msg(sp), link) for sp in fcu_params.PARAMS]
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        if mtype == "PARAM_REQUEST_READ":
            if 0 <= msg.param_index < len(fcu_params.PARAMS):
                spec = fcu_params.PARAMS[msg.param_index]
            elif msg.param_index < 0 and name in fcu_params.BY_NAME:
                spec = fcu_params.BY_NAME[name]
            else:
                return []
            return [Outgoing(self._param_value_msg(spec), link)]
        spec = fcu_params.BY_NAME.get(name)
        if spec is None:
            return [Outgoing(self._text(f"Unknown parameter {name}", 4).msg, link)]
        out: list[Outgoing] = []
        why: str | None
        if msg.param_type != spec.ptype:
            why = f"{spec.name}: wrong type {msg.param_type} (is {spec.ptype})"
        else:
            value = fcu_params.decode(spec.ptype, msg.param_value)
            why = fcu_params.check_value(spec, value)
        if why is None:
            self.cfg = fcu_params.with_value(self.cfg, spec, value)
            # PX4 announces a changed value on every link
            return [Outgoing(self._param_value_msg(spec), None)]
        out.append(Outgoing(self._param_value_msg(spec), link))
        out.append(self._text(f"Param not set: {why}", 4))
        return out

    def _mission_message(self, msg: mavlink.MAVLink_message, mtype: str, link: str
                         ) -> list[Outgoing]:
        """The mission protocol's minimum: every plan (mission, fence, rally) is empty, can be
        cleared, and only an empty one can be uploaded (this SITL flies offboard, not
        missions)."""
        if mtype not in ("MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL", "MISSION_COUNT",
                         "MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self.unhandled[mtype] = self.unhandled.get(mtype, 0) + 1
            return []
        if not self._for_me(msg.target_system, msg.target_component):
            return []
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        mission_type = int(getattr(msg, "mission_type", 0))

        def ack(result: int) -> Outgoing:
            return Outgoing(MAV.MAVLink_mission_ack_message(src, comp, result, mission_type),
                            link)

        if mtype == "MISSION_REQUEST_LIST":
            return [Outgoing(MAV.MAVLink_mission_count_message(src, comp, 0, mission_type),
                             link)]
        if mtype == "MISSION_CLEAR_ALL":
            return [ack(MAV.MAV_MISSION_ACCEPTED)]
        if mtype == "MISSION_COUNT":
            if msg.count == 0:
                return [ack(MAV.MAV_MISSION_ACCEPTED)]
            return [ack(MAV.MAV_MISSION_UNSUPPORTED),
                    self._text("Mission upload refused: this vehicle flies offboard only", 4)]
        return [ack(MAV.MAV_MISSION_INVALID_SEQUENCE)]  # an item of an empty plan

    def _for_me(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.cfg.system_id) and target_component in (
            0,
            self.cfg.component_id,
        )

    def _odometry(self, msg: mavlink.MAVLink_odometry_message, t_ns: int) -> None:
        if int(msg.frame_id) not in _LOCAL_FRAMES:
            return
        pos_w = frames.ned_to_flu([msg.x, msg.y, msg.z])
        vel_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        vel_w: np.ndarray | None = None
        if np.all(np.isfinite(vel_ned)):
            child = int(msg.child_frame_id)
            if child == MAV.MAV_FRAME_BODY_FRD:
                q = frames.wxyz_to_xyzw(msg.q)
                if np.all(np.isfinite(q)) and np.linalg.norm(q) > 1e-6:
                    r_ned_frd = quat_to_rotmat(q / np.linalg.norm(q))
                    vel_w = frames.ned_to_flu(r_ned_frd @ vel_ned)
                elif self._sensors is not None:
                    vel_w = quat_to_rotmat(self._sensors.q_wb) @ frames.frd_to_flu(vel_ned)
            elif child in _LOCAL_FRAMES:
                vel_w = frames.ned_to_flu(vel_ned)
        if not self.cfg.ev_ctrl & 3:
            return
        if not self.cfg.ev_ctrl & 4:
            vel_w = None
        self._aid(t_ns, self._ev_masked(pos_w), vel_w, AidSource.VISION)

    def _aid(self, t_ns: int, pos_w: np.ndarray, vel_w: np.ndarray | None,
             source: AidSource) -> None:
        """Fuse one aiding measurement; on an estimator reset move the hold point (and the
        take-off target) by the reset's delta, as PX4 does with its setpoints, so the jump
        does not fly the vehicle anywhere."""
        est = self.estimator
        before, resets, usable = est.pos_w.copy(), est.reset_counter, self.position_usable(t_ns)
        est.update_position(t_ns, pos_w, vel_w, source)
        if est.reset_counter == resets or not (usable and self._hold_from_estimate):
            return
        delta = est.pos_w - before
        self._hold_pos_w = self._hold_pos_w + delta
        if self._takeoff_target_z is not None:
            self._takeoff_target_z += float(delta[2])

    def _ev_masked(self, pos_w: np.ndarray) -> np.ndarray:
        """EKF2_EV_CTRL without horizontal (bit 1) or vertical (bit 2) position: that part of
        the measurement is replaced by the estimate (no correction from it)."""
        pos = np.asarray(pos_w, dtype=float).copy()
        b = self.estimator.bias(AidSource.VISION)
        ref = self.estimator.pos_w + (np.zeros(3) if b is None else b)
        if not self.cfg.ev_ctrl & 1:
            pos[:2] = ref[:2]
        if not self.cfg.ev_ctrl & 2:
            pos[2] = ref[2]
        return pos

    def _on_gnss(self, t_ns: int, fix: GnssFix) -> list[Outgoing]:
        """A receiver output: origin, fusion, and the lost/regained notices."""
        out: list[Outgoing] = []
        self.gnss_fix = fix
        ok = fix.ok
        if ok != self._gnss_was_ok:
            out.append(self._text("GNSS fix regained" if ok else "GNSS fix lost", 6 if ok else 4))
        self._gnss_was_ok = ok
        if not ok or not self.cfg.gnss_ctrl & 1 or self.cfg.local_position_source != "nuc":
            return out
        if self.origin is None:
            # the first fix sets the origin so that the current local position is where the
            # fix says the vehicle is (local zero at the fix when there is no estimate yet)
            here = self.estimator.pos_w if self.local_position_valid(t_ns) else np.zeros(3)
            self.origin = ned_to_geodetic(fix.position, -frames.flu_to_ned(here))
            out.append(Outgoing(self._gps_global_origin(), None))
        pos_w = frames.ned_to_flu(geodetic_to_ned(self.origin, fix.position))
        if not self.cfg.gnss_ctrl & 2:
            b = self.estimator.bias(AidSource.GNSS)
            pos_w[2] = self.estimator.pos_w[2] + (0.0 if b is None else b[2])
        vel_w = frames.ned_to_flu(fix.vel_ned_mps) if self.cfg.gnss_ctrl & 4 else None
        self._aid(t_ns, pos_w, vel_w, AidSource.GNSS)
        return out

    def gnss_ok(self, t_ns: int | None = None) -> bool:
        """A fresh 3D fix."""
        t = self.t_ns if t_ns is None else t_ns
        f = self.gnss_fix
        return f is not None and f.ok and t - f.t_ns <= self.cfg.gnss_timeout_s * 1e9

    def global_position(self) -> GeoPoint | None:
        """The estimate as a geodetic point: origin + local position (None without both)."""
        if self.origin is None or not self.local_position_valid():
            return None
        return ned_to_geodetic(self.origin, frames.flu_to_ned(self.estimator.pos_w))

    # ------------------------------------------------------------------ commands

    def _command(self, cmd: _Command, t_ns: int) -> list[Outgoing]:
        c = cmd.command
        p = cmd.params
        if c == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = _iparam(p[0]) == 1
            return self._arm_disarm(cmd, t_ns, arm=arm, force=_iparam(p[1]) == FORCE_MAGIC)
        if c == MAV.MAV_CMD_DO_SET_MODE:
            if not _iparam(p[0]) & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return [_ack(cmd, MAV.MAV_RESULT_DENIED)]
            mode = Px4Mode.from_main_sub(_iparam(p[1]), _iparam(p[2]))
            if mode is None or mode not in SUPPORTED_MODES:
                return [_ack(cmd, MAV.MAV_RESULT_DENIED)]
            if mode == self.mode:
                return [_ack(cmd, MAV.MAV_RESULT_ACCEPTED)]
            reason = self._mode_refusal(mode, t_ns)
            if reason is not None:
                return [_ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED), self._text(reason, 4)]
            out = [_ack(cmd, MAV.MAV_RESULT_ACCEPTED)]
            out += self._set_mode(mode, t_ns)
            return out
        if c == MAV.MAV_CMD_NAV_TAKEOFF:
            if not self.armed or not self.land_detector.landed:
                return [_ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED)]
            if not self.local_position_valid(t_ns):
                return [
                    _ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED),
                    self._text("Takeoff denied: no local position", 4),
                ]
            out = [_ack(cmd, MAV.MAV_RESULT_ACCEPTED)]
            out += self._set_mode(Px4Mode.AUTO_TAKEOFF, t_ns)
            return out
        if c == MAV.MAV_CMD_NAV_LAND:
            out = [_ack(cmd, MAV.MAV_RESULT_ACCEPTED)]
            if self.mode != Px4Mode.AUTO_LAND:
                out += self._set_mode(Px4Mode.AUTO_LAND, t_ns)
            return out
        if c == MAV.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(cmd, _iparam(p[0]), t_ns)
        if c == MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request_message(cmd, MSG_AUTOPILOT_VERSION, t_ns)
        if c == MAV.MAV_CMD_GET_HOME_POSITION:
            return self._request_message(cmd, MSG_HOME_POSITION, t_ns)
        if c == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(cmd, _iparam(p[0]), _fparam(p[1]), t_ns)
        if c == MAV.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = _iparam(p[0])
            st = self._streams.get(cmd.link, {}).get(mid)
            interval_us = -1 if st is None else st.interval_ns // 1000
            if mid not in STREAMABLE:
                interval_us = 0
            return [
                _ack(cmd, MAV.MAV_RESULT_ACCEPTED),
                Outgoing(MAV.MAVLink_message_interval_message(mid, interval_us), cmd.link),
            ]
        return [_ack(cmd, MAV.MAV_RESULT_UNSUPPORTED)]

    def _arm_disarm(self, cmd: _Command, t_ns: int, arm: bool, force: bool) -> list[Outgoing]:
        if arm:
            if self.armed:
                return [_ack(cmd, MAV.MAV_RESULT_ACCEPTED)]
            if self.mode == Px4Mode.OFFBOARD and not self._offboard_ok(t_ns) and not force:
                return [
                    _ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED),
                    self._text("Arming denied: offboard setpoints missing", 4),
                ]
            refusal = self._arm_refusal(t_ns)
            if refusal is not None and not force:
                return [_ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED), self._text(refusal, 4)]
            self.armed = True
            self._armed_ns = t_ns
            self._landed_since_ns = None
            self.land_detector.state = LandedState.ON_GROUND
            self.land_detector.has_flown = False
            if self.local_position_valid(t_ns):
                self.home_w = self.estimator.pos_w.copy()
                self.home_yaw = self._yaw()
            self._capture_hold()
            return [_ack(cmd, MAV.MAV_RESULT_ACCEPTED), self._heartbeat(), self._text("Armed", 6)]
        if not self.armed:
            return [_ack(cmd, MAV.MAV_RESULT_ACCEPTED)]
        if not self.land_detector.landed and not force:
            return [
                _ack(cmd, MAV.MAV_RESULT_DENIED),
                self._text("Disarming denied: not landed", 4),
            ]
        out = [_ack(cmd, MAV.MAV_RESULT_ACCEPTED)]
        out += self._disarm("Disarmed")
        return out

    def _arm_refusal(self, t_ns: int) -> str | None:
        """Why a pre-arm check fails now (None: it passes)."""
        if not self.cfg.arm_without_gnss and self.gnss_fix is not None and not self.gnss_ok(t_ns):
            return "Arming denied: no GNSS fix"
        return None

    def _disarm(self, reason: str) -> list[Outgoing]:
        self.armed = False
        self._armed_ns = None
        self._landed_since_ns = None
        self.land_detector.state = LandedState.ON_GROUND
        # PX4 falls back to Hold after a landing / failsafe once disarmed
        if self.mode in (Px4Mode.AUTO_LAND, Px4Mode.AUTO_TAKEOFF):
            self.mode = Px4Mode.AUTO_LOITER
        self.failsafe = None
        return [self._heartbeat(), self._text(reason, 6)]

    def _offboard_ok(self, t_ns: int) -> bool:
        return (
            self.last_setpoint_ns is not None
            and self.offboard_setpoint is not None
            and (t_ns - self.last_setpoint_ns) <= self.cfg.offboard_loss_s * 1e9
        )

    def _mode_refusal(self, mode: Px4Mode, t_ns: int) -> str | None:
        """Why ``mode`` cannot be entered now (None: it can)."""
        if mode == Px4Mode.OFFBOARD:
            if not self._offboard_ok(t_ns):
                return "Switching to Offboard denied: no setpoints"
            if isinstance(self.offboard_setpoint, TrajectorySetpoint) and not (
                self.local_position_valid(t_ns)
            ):
                return "Switching to Offboard denied: no local position"
        if mode in (Px4Mode.AUTO_LOITER, Px4Mode.AUTO_TAKEOFF) and not self.local_position_valid(
            t_ns
        ):
            return f"Switching to {mode.name} denied: no local position"
        if mode == Px4Mode.AUTO_TAKEOFF and not (self.armed and self.land_detector.landed):
            return "Takeoff denied: not armed and landed"
        return None

    def _capture_hold(self) -> None:
        self._hold_from_estimate = self.position_usable()
        if self._hold_from_estimate:
            self._hold_pos_w = self.estimator.pos_w.copy()
        self._hold_yaw = self._yaw()

    def _set_mode(self, mode: Px4Mode, t_ns: int, failsafe: str | None = None) -> list[Outgoing]:
        self.mode = mode
        self._mode_since_ns = t_ns
        self.failsafe = failsafe
        self._capture_hold()
        self._braking = mode in (Px4Mode.AUTO_LOITER, Px4Mode.AUTO_LAND)
        if mode == Px4Mode.AUTO_TAKEOFF:
            self._takeoff_target_z = float(self.estimator.pos_w[2] + self.cfg.takeoff_alt_m)
        out = [self._heartbeat()]
        if failsafe is not None:
            out.append(self._text(f"Failsafe ({failsafe}): {mode.name}", 2))
        else:
            out.append(self._text(f"Flight mode: {MODE_NAMES.get(mode, mode.name)}", 6))
        return out

    def _request_message(self, cmd: _Command, mid: int, t_ns: int) -> list[Outgoing]:
        if mid == MSG_AUTOPILOT_VERSION:
            return [
                _ack(cmd, MAV.MAV_RESULT_ACCEPTED),
                Outgoing(self._autopilot_version(), cmd.link),
            ]
        if mid == MSG_HOME_POSITION:
            if self.home_w is None:
                return [_ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED)]
            return [_ack(cmd, MAV.MAV_RESULT_ACCEPTED), Outgoing(self._home_position(), cmd.link)]
        if mid in STREAMABLE:
            m = self._build(mid, t_ns)
            if m is None:
                return [_ack(cmd, MAV.MAV_RESULT_TEMPORARILY_REJECTED)]
            return [_ack(cmd, MAV.MAV_RESULT_ACCEPTED), Outgoing(m, cmd.link)]
        return [_ack(cmd, MAV.MAV_RESULT_UNSUPPORTED)]

    def _set_message_interval(
        self, cmd: _Command, mid: int, interval_us: float, t_ns: int
    ) -> list[Outgoing]:
        streams = self._streams.get(cmd.link)
        if streams is None or mid not in STREAMABLE:
            return [_ack(cmd, MAV.MAV_RESULT_DENIED)]
        if interval_us < 0:
            streams.pop(mid, None)
        else:
            if interval_us == 0:
                hz = self._defaults[cmd.link].get(mid, 0.0)
                if hz <= 0.0:
                    streams.pop(mid, None)
                    return [_ack(cmd, MAV.MAV_RESULT_ACCEPTED)]
                interval_ns = int(1e9 / hz)
            else:
                interval_ns = int(interval_us * 1000)
            streams[mid] = _Stream(max(interval_ns, 1_000_000), t_ns)
        return [_ack(cmd, MAV.MAV_RESULT_ACCEPTED)]

    # ------------------------------------------------------------------ periodic

    def update(
        self, t_ns: int, sensors: FcuSensors, thrust_norm_cmd: float | None = None
    ) -> list[Outgoing]:
        """One tick at ``t_ns``: estimator, land detector, failsafes, auto-disarm, streams.

        ``thrust_norm_cmd`` is the collective thrust the control loop commanded last tick.
        """
        self.t_ns = max(self.t_ns, t_ns)
        self._sensors = sensors
        if thrust_norm_cmd is not None:
            self._last_thrust = thrust_norm_cmd
        out: list[Outgoing] = []

        # estimation
        if self.cfg.local_position_source == "truth":
            if sensors.truth_pos_w is not None and sensors.truth_vel_w is not None:
                self.estimator.set_truth(t_ns, sensors.truth_pos_w, sensors.truth_vel_w)
        else:
            self.estimator.predict(t_ns, sensors.q_wb, sensors.specific_force_b)
        if sensors.gnss is not None:
            out += self._on_gnss(t_ns, sensors.gnss)
        if self.estimator.primary != self._primary:
            if self._primary is not None and self.estimator.primary is not None:
                out.append(self._text(
                    f"Position aiding: {self._primary.name} -> {self.estimator.primary.name}", 5))
            self._primary = self.estimator.primary
        acc_z = float((quat_to_rotmat(sensors.q_wb) @ sensors.specific_force_b)[2]) - GRAVITY_MPS2
        self.baro.update(t_ns, acc_z, sensors.baro_alt_m)
        pos_valid = self.local_position_valid(t_ns)
        if not self.position_usable(t_ns):
            self._hold_from_estimate = False
            self._braking = False
        elif self._braking and float(np.hypot(*self.estimator.vel_w[:2])) < BRAKED_MPS:
            self._hold_pos_w[:2] = self.estimator.pos_w[:2]  # stopped: hold here
            self._braking = False
        elif not self._hold_from_estimate and self.mode in (Px4Mode.AUTO_LOITER,
                                                            Px4Mode.AUTO_LAND):
            # an estimate again (the aiding back after dead reckoning ran out): hold here
            self._hold_pos_w = self.estimator.pos_w.copy()
            self._hold_from_estimate = True
        if pos_valid and self.home_w is None and not self.armed:
            self.home_w = self.estimator.pos_w.copy()  # PX4 sets home on the first valid fix
            self.home_yaw = self._yaw()
        vz: float | None = None
        if pos_valid:
            vz = float(self.estimator.vel_w[2])
        elif self.baro.valid:
            vz = self.baro.vz
        was_landed = self.land_detector.landed
        self.land_detector.update(
            t_ns,
            self.armed,
            self._last_thrust,
            self.cfg.control.hover_thrust_norm,
            sensors.omega_b,
            sensors.specific_force_b,
            vz,
        )
        if was_landed != self.land_detector.landed:
            self._landed_since_ns = t_ns if self.land_detector.landed else None
            if not self.land_detector.landed:
                out.append(self._text("Takeoff detected", 6))
            else:
                out.append(self._text("Landing detected", 6))

        if self.armed:
            out += self._mode_logic(t_ns, pos_valid)

        out += self._streams_due(t_ns)
        return out

    def _mode_logic(self, t_ns: int, pos_valid: bool) -> list[Outgoing]:
        out: list[Outgoing] = []
        cfg = self.cfg
        # offboard loss / position loss
        if self.mode == Px4Mode.OFFBOARD:
            if not self._offboard_ok(t_ns):
                # hold on the own estimate, dead-reckoned if the aiding went with the link
                target = Px4Mode.AUTO_LOITER if self.position_usable(t_ns) else Px4Mode.AUTO_LAND
                out += self._set_mode(target, t_ns, failsafe="offboard_loss")
            elif isinstance(self.offboard_setpoint, TrajectorySetpoint) and not pos_valid:
                out += self._set_mode(Px4Mode.AUTO_LAND, t_ns, failsafe="position_loss")
        elif (
            self.mode in (Px4Mode.AUTO_LOITER, Px4Mode.AUTO_TAKEOFF)
            and not pos_valid
            and not self.land_detector.landed
            and (
                self.mode == Px4Mode.AUTO_TAKEOFF
                or not self.position_usable(t_ns)
                or self.estimator.aided_age_s(t_ns) >= cfg.failsafe_deadreckon_land_s
            )
        ):
            # a hold on dead reckoning lands while the IMU-only estimate still holds
            out += self._set_mode(Px4Mode.AUTO_LAND, t_ns, failsafe="position_loss")
        if (
            self.mode == Px4Mode.AUTO_LOITER
            and self.failsafe == "offboard_loss"
            and t_ns - self._mode_since_ns >= cfg.failsafe_hold_s * 1e9
        ):
            out += self._set_mode(Px4Mode.AUTO_LAND, t_ns, failsafe="offboard_loss")
        if (
            self.mode == Px4Mode.AUTO_TAKEOFF
            and self._takeoff_target_z is not None
            and pos_valid
            and abs(float(self.estimator.pos_w[2]) - self._takeoff_target_z) < 0.15
        ):
            out += self._set_mode(Px4Mode.AUTO_LOITER, t_ns)
        # auto-disarm
        landed = self.land_detector.landed
        if (
            landed
            and self.land_detector.has_flown
            and cfg.disarm_land_s > 0.0
            and self._landed_since_ns is not None
            and t_ns - self._landed_since_ns >= cfg.disarm_land_s * 1e9
        ):
            out += self._disarm("Disarmed by land detector")
        elif (
            landed
            and not self.land_detector.has_flown
            and cfg.disarm_preflight_s > 0.0
            and self._armed_ns is not None
            and t_ns - self._armed_ns >= cfg.disarm_preflight_s * 1e9
        ):
            out += self._disarm("Disarmed: no takeoff")
        return out

    def _streams_due(self, t_ns: int) -> list[Outgoing]:
        out: list[Outgoing] = []
        for link, streams in self._streams.items():
            for mid, st in streams.items():
                if t_ns < st.next_ns:
                    continue
                st.next_ns += st.interval_ns
                if st.next_ns <= t_ns:  # fell behind: do not burst
                    st.next_ns = t_ns + st.interval_ns
                m = self._build(mid, t_ns)
                if m is not None:
                    out.append(Outgoing(m, link))
        return out

    # ------------------------------------------------------------------ message builders

    def _boot_ms(self, t_ns: int) -> int:
        return max(0, (t_ns - self.boot_ns) // 1_000_000) & 0xFFFFFFFF

    def _heartbeat(self) -> Outgoing:
        if self.failsafe is not None:
            status = MAV.MAV_STATE_CRITICAL
        elif self.armed:
            status = MAV.MAV_STATE_ACTIVE
        else:
            status = MAV.MAV_STATE_STANDBY
        msg = MAV.MAVLink_heartbeat_message(
            MAV.MAV_TYPE_QUADROTOR,
            MAV.MAV_AUTOPILOT_PX4,
            self.base_mode(),
            self.custom_mode(),
            status,
            3,
        )
        return Outgoing(msg, None)

    def _text(self, text: str, severity: int) -> Outgoing:
        """A STATUSTEXT on every link (one chunk; see :meth:`texts` for long ones)."""
        return self.texts(text, severity)[0]

    def texts(self, text: str, severity: int) -> list[Outgoing]:
        """STATUSTEXT chunks of ``text``: one message up to 50 bytes, else 50-byte chunks
        sharing a non-zero ``id`` with ``chunk_seq`` 0, 1, ... (MAVLink 2's long texts)."""
        raw = text.encode()
        if len(raw) <= 50:
            return [Outgoing(MAV.MAVLink_statustext_message(severity, raw, 0, 0), None)]
        self._text_id = self._text_id % 0xFFFF + 1
        return [
            Outgoing(MAV.MAVLink_statustext_message(severity, raw[i : i + 50], self._text_id,
                                                    i // 50), None)
            for i in range(0, len(raw), 50)
        ]

    def _autopilot_version(self) -> mavlink.MAVLink_autopilot_version_message:
        caps = (
            MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | MAV.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | MAV.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        )
        major, minor, patch = self.cfg.flight_sw_version
        sw = (
            (major << 24) | (minor << 16) | (patch << 8) | 255
        )  # 255: FIRMWARE_VERSION_TYPE_OFFICIAL
        return MAV.MAVLink_autopilot_version_message(
            caps, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.cfg.uid, [0] * 18
        )

    def _home_position(self) -> mavlink.MAVLink_home_position_message:
        h = np.zeros(3) if self.home_w is None else self.home_w
        n = frames.flu_to_ned(h)
        q = frames.xyzw_to_wxyz(frames.quat_wb_to_ned_frd(quat_from_euler(0.0, 0.0, self.home_yaw)))
        lat = lon = alt = 0
        if self.origin is not None:
            g = ned_to_geodetic(self.origin, n)
            lat, lon, alt = round(g.lat_deg * 1e7), round(g.lon_deg * 1e7), round(g.alt_m * 1e3)
        return MAV.MAVLink_home_position_message(
            lat, lon, alt, float(n[0]), float(n[1]), float(n[2]), q, 0.0, 0.0, 0.0,
            self.t_ns // 1000
        )

    def _gps_global_origin(self) -> mavlink.MAVLink_gps_global_origin_message:
        o = self.origin
        assert o is not None
        return MAV.MAVLink_gps_global_origin_message(
            round(o.lat_deg * 1e7), round(o.lon_deg * 1e7), round(o.alt_m * 1e3),
            self.t_ns // 1000)

    def _gps_raw_int(self, t_ns: int) -> mavlink.MAVLink_gps_raw_int_message | None:
        f = self.gnss_fix
        if f is None:
            return None
        if not f.ok:
            return MAV.MAVLink_gps_raw_int_message(
                f.t_ns // 1000, int(f.fix_type), 0, 0, 0, 65535, 65535, 65535, 65535,
                f.satellites)
        vn, ve, _vd = f.vel_ned_mps
        cog = (math.degrees(math.atan2(ve, vn)) + 360.0) % 360.0
        return MAV.MAVLink_gps_raw_int_message(
            f.t_ns // 1000, int(f.fix_type), round(f.position.lat_deg * 1e7),
            round(f.position.lon_deg * 1e7), round(f.position.alt_m * 1e3),
            min(round(f.eph_m * 100), 65534), min(round(f.epv_m * 100), 65534),
            min(round(math.hypot(vn, ve) * 100), 65534), round(cog * 100) % 36000,
            f.satellites)

    def _global_position_int(self, t_ns: int) -> mavlink.MAVLink_global_position_int_message | None:
        g = self.global_position()
        if g is None:
            return None
        n = frames.flu_to_ned(self.estimator.pos_w)
        v = frames.flu_to_ned(self.estimator.vel_w)
        home_d = 0.0 if self.home_w is None else float(frames.flu_to_ned(self.home_w)[2])
        hdg = (math.degrees(frames.yaw_flu_to_ned(self._yaw())) + 360.0) % 360.0
        return MAV.MAVLink_global_position_int_message(
            self._boot_ms(t_ns), round(g.lat_deg * 1e7), round(g.lon_deg * 1e7),
            round(g.alt_m * 1e3), round(-(float(n[2]) - home_d) * 1e3),
            *(int(np.clip(round(float(x) * 100), -32768, 32767)) for x in v),
            round(hdg * 100) % 36000)

    def _odometry_msg(self, t_ns: int) -> mavlink.MAVLink_odometry_message | None:
        if not self.local_position_valid(t_ns) or self._sensors is None:
            return None
        p = frames.flu_to_ned(self.estimator.pos_w)
        v = frames.flu_to_ned(self.estimator.vel_w)
        q = frames.xyzw_to_wxyz(frames.quat_wb_to_ned_frd(self._sensors.q_wb))
        w = frames.flu_to_frd(self._sensors.omega_b)
        nan_cov = [math.nan] + [0.0] * 20
        return MAV.MAVLink_odometry_message(
            t_ns // 1000, MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_LOCAL_NED,
            *(float(x) for x in p), [float(x) for x in q], *(float(x) for x in v),
            *(float(x) for x in w), nan_cov, nan_cov,
            self.estimator.reset_counter & 0xFF, MAV.MAV_ESTIMATOR_TYPE_NAIVE, 0)

    def _build(self, mid: int, t_ns: int) -> mavlink.MAVLink_message | None:
        s = self._sensors
        if mid == MSG_HEARTBEAT:
            return self._heartbeat().msg
        if mid == MSG_EXTENDED_SYS_STATE:
            return MAV.MAVLink_extended_sys_state_message(
                MAV.MAV_VTOL_STATE_UNDEFINED, int(self.landed_state)
            )
        if mid == MSG_SYS_STATUS:
            sensors = (
                MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO
                | MAV.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | MAV.MAV_SYS_STATUS_AHRS
            )
            present = enabled = health = sensors
            if self.local_position_valid(t_ns):
                present |= MAV.MAV_SYS_STATUS_SENSOR_VISION_POSITION
                enabled |= MAV.MAV_SYS_STATUS_SENSOR_VISION_POSITION
                health |= MAV.MAV_SYS_STATUS_SENSOR_VISION_POSITION
            if self.gnss_fix is not None:  # a receiver: present; healthy with a fresh 3D fix
                present |= MAV.MAV_SYS_STATUS_SENSOR_GPS
                if self.cfg.gnss_ctrl & 1:
                    enabled |= MAV.MAV_SYS_STATUS_SENSOR_GPS
                if self.gnss_ok(t_ns):
                    health |= MAV.MAV_SYS_STATUS_SENSOR_GPS
            # pre-arm checks (QGC's "Ready to fly", MAVSDK's is_armable)
            present |= MAV.MAV_SYS_STATUS_PREARM_CHECK
            enabled |= MAV.MAV_SYS_STATUS_PREARM_CHECK
            if self._arm_refusal(t_ns) is None:
                health |= MAV.MAV_SYS_STATUS_PREARM_CHECK
            return MAV.MAVLink_sys_status_message(
                present,
                enabled,
                health,
                100,
                int(self.cfg.battery_voltage_v * 1000),
                -1,
                100,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        if mid == MSG_HOME_POSITION:
            return None if self.home_w is None else self._home_position()
        if mid == MSG_GPS_GLOBAL_ORIGIN:
            return None if self.origin is None else self._gps_global_origin()
        if mid == MSG_GPS_RAW_INT:
            return self._gps_raw_int(t_ns)
        if mid == MSG_GLOBAL_POSITION_INT:
            return self._global_position_int(t_ns)
        if mid == MSG_ODOMETRY:
            return self._odometry_msg(t_ns)
        if s is None:
            return None
        q_ned = frames.quat_wb_to_ned_frd(s.q_wb)
        rates = frames.flu_to_frd(s.omega_b)
        if mid == MSG_ATTITUDE_QUATERNION:
            return MAV.MAVLink_attitude_quaternion_message(
                self._boot_ms(t_ns),
                *frames.xyzw_to_wxyz(q_ned),
                float(rates[0]),
                float(rates[1]),
                float(rates[2]),
                [0.0, 0.0, 0.0, 0.0],
            )
        if mid == MSG_ATTITUDE:
            roll, pitch, yaw = quat_to_euler(q_ned)
            return MAV.MAVLink_attitude_message(
                self._boot_ms(t_ns),
                roll,
                pitch,
                yaw,
                float(rates[0]),
                float(rates[1]),
                float(rates[2]),
            )
        if mid == MSG_HIGHRES_IMU:
            acc = frames.flu_to_frd(s.specific_force_b)
            fields = 0x3F | (1 << 12)  # accel, gyro, temperature
            alt = 0.0
            if s.baro_alt_m is not None and math.isfinite(s.baro_alt_m):
                alt = float(s.baro_alt_m)
                fields |= (1 << 9) | (1 << 11)  # abs pressure, pressure altitude
            pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588  # standard atmosphere
            return MAV.MAVLink_highres_imu_message(
                t_ns // 1000,
                float(acc[0]),
                float(acc[1]),
                float(acc[2]),
                float(rates[0]),
                float(rates[1]),
                float(rates[2]),
                0.0,
                0.0,
                0.0,
                pressure_hpa,
                0.0,
                alt,
                25.0,
                fields,
                0,
            )
        if mid == MSG_LOCAL_POSITION_NED:
            if not self.local_position_valid(t_ns):
                return None
            p = frames.flu_to_ned(self.estimator.pos_w)
            v = frames.flu_to_ned(self.estimator.vel_w)
            return MAV.MAVLink_local_position_ned_message(
                self._boot_ms(t_ns), *(float(x) for x in p), *(float(x) for x in v)
            )
        return None

    def stream_interval_ns(self, link: str, msg_id: int) -> int | None:
        """Current interval of a stream on a link [ns] (None = not streamed)."""
        st = self._streams.get(link, {}).get(msg_id)
        return None if st is None else st.interval_ns


# --------------------------------------------------------------------------------------------
# UDP shell
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class UdpLinkConfig:
    """Socket side of a link: where to bind and whom to talk to until someone talks to us."""

    name: str
    bind: tuple[str, int]
    """Local address; port 0 picks a free one."""
    remote: tuple[str, int] | None = None
    """Initial peer (PX4 SITL API link: 127.0.0.1:14540); replaced by the last sender."""


def px4_sitl_links(
    api_remote_port: int = 14540,
    api_bind_port: int = 14580,
    nuc_bind_port: int = 14280,
    nuc_remote_port: int | None = 14030,
    host: str = "127.0.0.1",
) -> tuple[UdpLinkConfig, UdpLinkConfig]:
    """PX4 SITL's port layout: the offboard-API link (local 14580 -> remote 14540) and the
    onboard (NUC bridge) link (local 14280 -> remote 14030)."""
    return (
        UdpLinkConfig("api", (host, api_bind_port), (host, api_remote_port)),
        UdpLinkConfig(
            "nuc",
            (host, nuc_bind_port),
            None if nuc_remote_port is None else (host, nuc_remote_port),
        ),
    )


class _UdpLink:
    def __init__(self, cfg: UdpLinkConfig, system_id: int, component_id: int) -> None:
        self.name = cfg.name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(cfg.bind)
        self.sock.setblocking(False)
        self.remote = cfg.remote
        self.mav = MAV.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.rx_packets = 0
        self.tx_packets = 0

    def send(self, msg: mavlink.MAVLink_message) -> None:
        if self.remote is None:
            return
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        try:
            self.sock.sendto(buf, self.remote)
            self.tx_packets += 1
        except OSError:
            pass  # nobody listening (ICMP unreachable) or transient: like UDP, just drop


class MavlinkUdpShell:
    """Sockets around a :class:`FcuCore`: receive -> core.handle -> send, and send what
    ``core.update`` returns. Non-blocking; call :meth:`poll` often (or :meth:`wait` first)."""

    def __init__(self, core: FcuCore, links: Iterable[UdpLinkConfig]) -> None:
        self.core = core
        self.links: dict[str, _UdpLink] = {}
        self.errors = 0
        """Messages whose handling raised (logged and dropped)."""
        self.last_error: BaseException | None = None
        try:
            for cfg in links:
                if cfg.name not in core.link_names:
                    raise ValueError(f"link {cfg.name!r} is not configured in the core")
                self.links[cfg.name] = _UdpLink(cfg, core.cfg.system_id, core.cfg.component_id)
        except BaseException:
            self.close()
            raise

    def port(self, link: str) -> int:
        """Local UDP port of ``link``."""
        return self.links[link].sock.getsockname()[1]

    def remote(self, link: str) -> tuple[str, int] | None:
        """Current peer of ``link``."""
        return self.links[link].remote

    def wait(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` for incoming data; True if some is ready."""
        if not self.links:
            return False
        socks = [lk.sock for lk in self.links.values()]
        ready, _, _ = select.select(socks, [], [], max(timeout_s, 0.0))
        return bool(ready)

    def poll(self, t_ns: int) -> int:
        """Read everything pending, hand it to the core at ``t_ns``, send the replies.

        Returns the number of messages received.
        """
        n = 0
        for link in self.links.values():
            while True:
                try:
                    data, addr = link.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                link.remote = (addr[0], addr[1])
                link.rx_packets += 1
                try:
                    msgs = link.mav.parse_buffer(data) or []
                except MAV.MAVError:
                    continue
                for msg in msgs:
                    n += 1
                    try:
                        replies = self.core.handle(msg, link.name, t_ns)
                    except Exception as exc:  # noqa: BLE001 - a bad message must not kill the endpoint
                        self.errors += 1
                        self.last_error = exc
                        _log.exception("error handling %s on %s", msg.get_type(), link.name)
                        continue
                    self.send(replies)
        return n

    def send(self, outgoing: Iterable[Outgoing]) -> None:
        """Send core output: to one link or to all."""
        for o in outgoing:
            if o.link is None:
                for link in self.links.values():
                    link.send(o.msg)
            else:
                link = self.links.get(o.link)
                if link is not None:
                    link.send(o.msg)

    def close(self) -> None:
        """Close the sockets."""
        for link in self.links.values():
            link.sock.close()
        self.links = {}
