"""The simulator's stepping core: PyBullet physics in ticks, lockstep gates, truth messages.

Pure and bus-free (no clock, no sockets): :class:`sim.nodes.physics.PhysicsNode` drives it.

Time is counted in **ticks** of ``1 / tick_hz`` (the flight-controller coupling rate); each tick
is ``physics_hz / tick_hz`` physics substeps. Tick ``k`` is at ``t_k = boot + k * tick_ns``:

1. the core's state is the truth at ``t_k`` (:meth:`PhysicsCore.truth`, ``step = k``);
2. the flight controller answers it with ``MotorCommand(t_k, step=k)``;
3. :meth:`PhysicsCore.advance` holds those motor commands over the substeps to ``t_{k+1}``.

:class:`LockstepGate` keeps slow sensors deterministic: for a topic with period ``P`` the sim may
not advance beyond ``t + P`` until a message stamped ``>= t`` has arrived on it (stamps are the
``t_ns`` of the truth the sensor used). A gate added ``from_first`` holds only once its first
message has arrived: for a stream that starts mid-run and then never stops, such as the NUC
controller's commands (published from the first reference on), so the sim cannot run ahead of
the closed loop by more than ``P`` of sim time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from messages.sim import Contact, MotorCommand, SimMode, SimStatus, SimTruth
from messages.state import FrameTransform, PoseStamped
from sim import airframe as af
from sim.physics_pybullet import AirframeShape, ContactInfo, PybulletPhysics, floor_height
from sim.worlds.spec import WorldSpec, build_world
from sim.worlds.tunnel import Tunnel

WORLD_FRAME = "world"
BODY_FRAME = "base_link"


@dataclass(frozen=True)
class StartPose:
    """Where the airframe starts: station ``x_m`` along the tunnel's centreline (a bare
    mesh's is estimated from the mesh, so that is its entrance); ``y_m`` left of the
    centreline (0 = centred); ``z_m`` above the floor of the centre of mass's foot print
    (0 = resting on the floor); ``yaw_rad`` about +z from the centreline's heading at ``x_m``
    (0 = facing along the tunnel, whichever way a loaded mesh points)."""

    x_m: float = 2.0
    y_m: float = 0.0
    z_m: float = 0.0
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class WindParams:
    """Mean wind plus a deterministic gust (three incommensurate sinusoids with seeded
    directions and phases, ``gust_mps`` peak per component) [m/s, world]."""

    mean_w_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_mps: float = 0.0
    gust_period_s: float = 6.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.gust_mps < 0 or self.gust_period_s <= 0:
            raise ValueError("gust_mps must be >= 0 and gust_period_s > 0")


class Wind:
    """:class:`WindParams` as a function of sim time."""

    def __init__(self, params: WindParams) -> None:
        self.params = params
        rng = np.random.default_rng(params.seed)
        dirs = rng.normal(size=(3, 3))
        dirs[:, 2] *= 0.2  # gusts mostly horizontal in a tunnel
        self._dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        self._phases = rng.uniform(0.0, 2.0 * math.pi, size=3)
        self._omegas = 2.0 * math.pi / (params.gust_period_s * np.array([1.0, 0.53, 0.29]))
        self._mean = np.array(params.mean_w_mps, dtype=float)

    def at(self, t_s: float) -> np.ndarray:
        if self.params.gust_mps == 0.0:
            return self._mean
        g = np.sin(self._omegas * t_s + self._phases) / 3.0
        return self._mean + self.params.gust_mps * (g @ self._dirs)


@dataclass(frozen=True)
class LockstepTopic:
    """A sensor topic the sim waits for in lockstep: ``topic`` (name under the vehicle),
    ``period_s`` its period; ``message`` ``"module:Class"`` of its type (default: looked up in
    :data:`messages.topics.DEFAULT_TOPICS` by name); ``from_first``: the gate holds only after
    the topic's first message (see :class:`LockstepGate`); ``waived_realtime_factor``: while
    the gate is waived (its source died, see :meth:`LockstepGate.waive`) the sim steps at most
    at this real-time factor (0: at the configured pacing), so a process restart that takes
    seconds of wall time costs little sim time, and the sensors still flow to the restarted
    process."""

    topic: str
    period_s: float
    message: str = ""
    from_first: bool = False
    waived_realtime_factor: float = 0.0

    def __post_init__(self) -> None:
        if self.period_s <= 0:
            raise ValueError(f"lockstep topic {self.topic!r}: period_s must be positive")
        if self.waived_realtime_factor < 0:
            raise ValueError(f"lockstep topic {self.topic!r}: waived_realtime_factor must be "
                             ">= 0")


class LockstepGate:
    """Sensor gates: may the sim advance to ``t``? (see module doc)."""

    def __init__(self, t0_ns: int) -> None:
        self.t0_ns = t0_ns
        self.period_ns: dict[str, int] = {}
        self.last_ns: dict[str, int] = {}
        self._from_first: set[str] = set()
        self._waived: set[str] = set()

    def add(self, topic: str, period_s: float, from_first: bool = False) -> None:
        self.period_ns[topic] = round(period_s * 1e9)
        if from_first:
            self._from_first.add(topic)

    def observe(self, topic: str, stamp_ns: int) -> None:
        if topic in self.period_ns:
            self._waived.discard(topic)
            self.last_ns[topic] = max(self.last_ns.get(topic, stamp_ns), stamp_ns)

    def waive(self, topic: str) -> None:
        """Stop holding for ``topic`` until its next message (its source died or restarts):
        from that message on the gate holds again, as a ``from_first`` gate does."""
        if topic in self.period_ns:
            self.last_ns.pop(topic, None)
            self._waived.add(topic)

    def waived(self, topic: str) -> bool:
        """Whether ``topic``'s gate is waived (see :meth:`waive`) and has not heard it since."""
        return topic in self._waived

    def horizon_ns(self, topic: str) -> int:
        """The latest time the sim may reach before ``topic``'s next message (no limit for a
        ``from_first`` gate that has seen nothing yet)."""
        if topic not in self.last_ns and (topic in self._from_first or topic in self._waived):
            return 2**63 - 1
        return self.last_ns.get(topic, self.t0_ns) + self.period_ns[topic]

    def blocking(self, t_ns: int) -> list[str]:
        """Topics that forbid reaching ``t_ns`` now."""
        return [t for t in self.period_ns if t_ns > self.horizon_ns(t)]


@dataclass(frozen=True)
class PhysicsCoreConfig:
    world: WorldSpec = field(default_factory=WorldSpec)
    physics_hz: float = 500.0
    tick_hz: float = 250.0
    start: StartPose = field(default_factory=StartPose)
    wind: WindParams = field(default_factory=WindParams)
    airframe: af.AirframeParams = field(default_factory=af.AirframeParams)
    shape: AirframeShape = field(default_factory=AirframeShape)
    boot_t_ns: int = 0


class PhysicsCore:
    """PyBullet world + airframe stepped in ticks (see module doc)."""

    def __init__(self, cfg: PhysicsCoreConfig) -> None:
        ratio = cfg.physics_hz / cfg.tick_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"tick_hz {cfg.tick_hz} must divide physics_hz {cfg.physics_hz}")
        if abs(1e9 / cfg.physics_hz - round(1e9 / cfg.physics_hz)) > 1e-6:
            raise ValueError("physics_hz must give a whole number of nanoseconds per step")
        self.cfg = cfg
        self.substeps = round(ratio)
        self.dt_s = 1.0 / cfg.physics_hz
        self.dt_ns = round(1e9 / cfg.physics_hz)
        self.tick_ns = self.dt_ns * self.substeps
        self.step = 0
        self.t_ns = cfg.boot_t_ns
        self.wind = Wind(cfg.wind)
        self.tunnel = build_world(cfg.world)
        far = af.State(pos_w=np.array([0.0, 0.0, -1.0e4]))
        self.physics = PybulletPhysics(cfg.airframe, far, self.tunnel, shape=cfg.shape,
                                       wind_w=self.wind.at(0.0))
        self.start_pos_w = self._start_position(cfg.start)
        self.start_yaw_rad = start_heading_rad(self.tunnel, cfg.start)
        self.physics.reset(af.State(pos_w=self.start_pos_w,
                                    q_wb=af.quat_from_euler(0.0, 0.0, self.start_yaw_rad)))
        self._vel_prev_tick = self.physics.state.vel_w.copy()
        self._acc_tick = np.zeros(3)
        self._contact_tick = self.physics.touching
        self.gate = LockstepGate(self.t_ns)

    def _start_position(self, start: StartPose) -> np.ndarray:
        s = float(start.x_m)
        origin, rot = self.tunnel.centreline.frame(s)
        base = np.asarray(origin, dtype=float) + start.y_m * np.asarray(rot, dtype=float)[:, 1]
        axis_z = float(np.asarray(self.tunnel.axis_point(s), dtype=float)[2])
        top = np.array([base[0], base[1], max(axis_z, base[2]) + 0.5])
        z = floor_height(self.physics.client, top, depth_m=top[2] - base[2] + 20.0)
        if z is None:
            raise ValueError(f"no floor below the start pose {start}")
        hz = self.cfg.shape.half_extents[2]
        return np.array([base[0], base[1], z + hz + 1e-4 + start.z_m])

    # ------------------------------------------------------------------ stepping

    @property
    def t_next_ns(self) -> int:
        return self.t_ns + self.tick_ns

    def advance(self, command: MotorCommand | None) -> None:
        """One tick: hold ``command``'s motors (stopped when None or disarmed) over the
        substeps; then the truth is that of the next tick."""
        if command is not None and command.armed:
            motors = np.array(command.motors_norm, dtype=float)
        else:
            motors = np.full(4, math.nan)
        contact = False
        for i in range(self.substeps):
            t_s = (self.t_ns - self.cfg.boot_t_ns + i * self.dt_ns) * 1e-9
            self.physics.wind_w = self.wind.at(t_s)
            self.physics.step(motors, self.dt_s)
            contact = contact or self.physics.touching
        vel = self.physics.state.vel_w
        self._acc_tick = (vel - self._vel_prev_tick) / (self.tick_ns * 1e-9)
        self._vel_prev_tick = vel.copy()
        self._contact_tick = contact
        self.step += 1
        self.t_ns += self.tick_ns

    # ------------------------------------------------------------------ outputs

    def truth(self) -> SimTruth:
        """The true state at the current tick. ``acc_w_mps2`` / specific force are averaged
        over the last tick (what an integrating IMU reports); ``in_contact``: any contact
        during the last tick."""
        s = self.physics.state
        f_b = af.quat_to_rotmat(s.q_wb).T @ (self._acc_tick - af.G_W)
        return SimTruth(
            t_ns=self.t_ns, step=self.step, pos_w_m=_v3(s.pos_w), vel_w_mps=_v3(s.vel_w),
            acc_w_mps2=_v3(self._acc_tick), q_wb=_q(s.q_wb), omega_b_radps=_v3(s.omega_b),
            specific_force_b_mps2=_v3(f_b), in_contact=bool(self._contact_tick))

    def pose(self) -> PoseStamped:
        s = self.physics.state
        return PoseStamped(t_ns=self.t_ns, frame_id=WORLD_FRAME, pos_f_m=_v3(s.pos_w),
                           q_fb=_q(s.q_wb))

    def transform(self) -> FrameTransform:
        s = self.physics.state
        return FrameTransform(t_ns=self.t_ns, parent_frame_id=WORLD_FRAME,
                              child_frame_id=BODY_FRAME, translation_p_m=_v3(s.pos_w),
                              q_pc=_q(s.q_wb))

    def status(self, mode: SimMode, real_time_factor: float) -> SimStatus:
        last = self.physics.last_collision
        return SimStatus(t_ns=self.t_ns, mode=mode, world=self.cfg.world.name, step=self.step,
                         real_time_factor=float(real_time_factor),
                         collisions=self.physics.collisions,
                         last_collision=None if last is None else _contact(last))

    def close(self) -> None:
        self.physics.close()


def start_heading_rad(tunnel: Tunnel, start: StartPose) -> float:
    """The airframe's start yaw [rad, about world +z]: ``start.yaw_rad`` from the centreline's
    heading at station ``start.x_m``."""
    _, rot = tunnel.centreline.frame(float(start.x_m))
    t = np.asarray(rot, dtype=float)[:, 0]
    return float(math.atan2(t[1], t[0]) + start.yaw_rad)


def takeoff_point(tunnel: Tunnel, start: StartPose,
                  shape: AirframeShape | None = None) -> np.ndarray:
    """Where :class:`PhysicsCore` puts the airframe's centre of mass at rest for ``start``,
    ``(3,)`` [m, world], found on the world's mesh without PyBullet
    (:class:`sim.worlds.bare.MeshProbe`; the core finds the same floor with PyBullet's ray).
    This is the take-off point a survey of the pad would give: the simulator hands it to the
    onboard stack as the surveyed take-off point (never the truth stream)."""
    from sim.worlds.bare import MeshProbe

    s = float(start.x_m)
    origin, rot = tunnel.centreline.frame(s)
    base = np.asarray(origin, dtype=float) + start.y_m * np.asarray(rot, dtype=float)[:, 1]
    axis_z = float(np.asarray(tunnel.axis_point(s), dtype=float)[2])
    top = np.array([base[0], base[1], max(axis_z, base[2]) + 0.5])
    z = MeshProbe(tunnel.mesh, tunnel.centreline).below(top, s, depth_m=top[2] - base[2] + 20.0)
    if z is None:
        raise ValueError(f"no floor below the start pose {start}")
    hz = (shape or AirframeShape()).half_extents[2]
    return np.array([base[0], base[1], z + hz + 1e-4 + start.z_m])


def _v3(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _q(q: np.ndarray) -> tuple[float, float, float, float]:
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _contact(c: ContactInfo) -> Contact:
    return Contact(pos_w_m=c.pos_w, normal_w=c.normal_w, depth_m=c.depth_m, body=c.body)
