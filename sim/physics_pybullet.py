"""PyBullet physics back-end of the SITL (implements :class:`sim.fcu.sitl.Physics`).

The airframe is one PyBullet body: a box of the T650's size (``span_m`` across, ``height_m``
tall), mass and principal inertia from :class:`~sim.airframe.AirframeParams`, linear and angular
damping 0 (PyBullet's default 0.04 would bias the airframe; all drag is explicit in
:func:`sim.airframe.aero_wrench`). Each :meth:`PybulletPhysics.step`:

1. the rotor speeds follow the motor commands (:func:`sim.airframe.motor_step`),
2. the rotor + drag wrench (:func:`sim.airframe.aero_wrench`, with the new speeds) is applied
   with ``applyExternalForce`` / ``applyExternalTorque`` in the world frame (gravity is
   PyBullet's, set to :data:`sim.airframe.G_W`),
3. ``stepSimulation`` advances ``dt``; the state is read back (``acc_w`` = velocity change over
   the step),
4. contacts are read with ``getContactPoints`` and classified.

Contacts: a contact point is a **floor** contact when the tunnel's surface there faces up
(contact normal, or on a triangle edge the face normal under the point, within
``floor_max_slope_deg`` of +z), it touches the underside of the airframe and the
airframe meets it slower than ``crash_speed_mps`` (take-off, landing, resting). Anything else (a
wall, the crown, a steep floor edge, the airframe's side or top, a hard impact) is a
**collision**. Collision *events* are counted: an event starts at the first colliding step and
ends after ``collision_gap_s`` without a colliding contact, so scraping along a wall is one event.

The tunnel comes from :func:`sim.pybullet_world.load_tunnel_into_pybullet` (no textures).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from sim import airframe as af
from sim.pybullet_world import PybulletTunnel, load_tunnel_into_pybullet
from sim.worlds.tunnel import Tunnel

__all__ = ["AirframeShape", "ContactInfo", "PybulletPhysics", "floor_height"]

_STATIC_FILTER = 2
"""Bullet's collision group of static (mass 0) bodies: the tunnel and the ground plane."""


@dataclass(frozen=True)
class AirframeShape:
    """Collision box of the airframe and the contact classification thresholds."""

    span_m: float = 0.65
    """Width and length of the collision box (rotor tip to rotor tip, ~T650) [m]."""
    height_m: float = 0.2
    """Height of the box; the centre of mass is its centre (landing gear included) [m]."""
    lateral_friction: float = 0.8
    restitution: float = 0.0
    floor_max_slope_deg: float = 30.0
    """A surface whose normal is within this of +z is floor."""
    crash_speed_mps: float = 4.0
    """Meeting the floor faster than this (normal speed) is a collision, not a landing."""
    collision_gap_s: float = 0.1
    """Contact-free time that ends a collision event [s]."""

    @property
    def half_extents(self) -> tuple[float, float, float]:
        return (0.5 * self.span_m, 0.5 * self.span_m, 0.5 * self.height_m)


@dataclass(frozen=True)
class ContactInfo:
    """One contact point of the airframe (world frame; ``normal_w`` points from the tunnel
    towards the airframe)."""

    pos_w: tuple[float, float, float]
    normal_w: tuple[float, float, float]
    depth_m: float
    """Penetration depth (>= 0) [m]."""
    body: str
    floor: bool


def floor_height(client: int, point_w: np.ndarray, depth_m: float = 50.0) -> float | None:
    """Height [m] of the first surface straight below ``point_w`` (None if there is none)."""
    start = np.asarray(point_w, dtype=float)
    end = start - np.array([0.0, 0.0, depth_m])
    hit = p.rayTest(start.tolist(), end.tolist(), physicsClientId=client)[0]
    return None if hit[0] < 0 else float(hit[3][2])


class PybulletPhysics:
    """The airframe in a PyBullet world (see module doc). Owns its ``DIRECT`` client."""

    def __init__(
        self,
        params: af.AirframeParams,
        state: af.State,
        tunnel: Tunnel | None = None,
        *,
        shape: AirframeShape | None = None,
        wind_w: np.ndarray | None = None,
        ground_plane_z: float | None = None,
    ) -> None:
        """``tunnel``: the static world (None: nothing but an optional ground plane at
        ``ground_plane_z``). ``state``: the initial state (its ``pos_w`` is the centre of mass)."""
        self.params = params
        self.shape = shape or AirframeShape()
        self.wind_w = np.zeros(3) if wind_w is None else np.asarray(wind_w, dtype=float)
        self.client = p.connect(p.DIRECT)
        if self.client < 0:
            raise RuntimeError("pybullet.connect(DIRECT) failed")
        cid = self.client
        p.setGravity(*af.G_W.tolist(), physicsClientId=cid)
        self._dt: float | None = None
        self._names: dict[int, str] = {}
        self.world: PybulletTunnel | None = None
        if tunnel is not None:
            self.world = load_tunnel_into_pybullet(tunnel, cid, textures=False)
            for i, bodies in enumerate(self.world.segment_body_ids):
                for b in bodies:
                    self._names[b] = f"tunnel/segment{i}"
        if ground_plane_z is not None:
            col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
            plane = p.createMultiBody(0.0, col, basePosition=[0.0, 0.0, ground_plane_z],
                                      physicsClientId=cid)
            self._names[plane] = "ground"
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(self.shape.half_extents),
                                     physicsClientId=cid)
        self.body = p.createMultiBody(
            baseMass=params.mass_kg, baseCollisionShapeIndex=col,
            basePosition=state.pos_w.tolist(), baseOrientation=state.q_wb.tolist(),
            physicsClientId=cid)
        p.changeDynamics(
            self.body, -1, linearDamping=0.0, angularDamping=0.0,
            localInertiaDiagonal=list(params.inertia_kgm2),
            lateralFriction=self.shape.lateral_friction, restitution=self.shape.restitution,
            physicsClientId=cid)
        self._state = state.copy()
        self.reset(state)
        self.contacts: list[ContactInfo] = []
        """Contact points after the last step."""
        self.touching = False
        """Whether the last step ended with the airframe touching anything."""
        self.colliding = False
        """Whether the last step had a collision (non-floor) contact."""
        self.collisions = 0
        """Distinct collision events so far."""
        self.last_collision: ContactInfo | None = None
        self._clear_s = math.inf  # time since the last colliding step
        self._cos_floor = math.cos(math.radians(self.shape.floor_max_slope_deg))

    def reset(self, state: af.State) -> None:
        """Put the airframe at ``state`` (pose, velocities, rotor speeds)."""
        cid = self.client
        p.resetBasePositionAndOrientation(self.body, state.pos_w.tolist(), state.q_wb.tolist(),
                                          physicsClientId=cid)
        r = af.quat_to_rotmat(state.q_wb)
        p.resetBaseVelocity(self.body, state.vel_w.tolist(), (r @ state.omega_b).tolist(),
                            physicsClientId=cid)
        self._state = state.copy()

    # ------------------------------------------------------------------ Physics protocol

    @property
    def state(self) -> af.State:
        return self._state

    def step(self, motor_cmds: np.ndarray, dt: float) -> af.State:
        cid = self.client
        if dt != self._dt:
            p.setTimeStep(dt, physicsClientId=cid)
            self._dt = dt
        prev = self._state
        rpm = af.motor_step(self.params, prev.rpm, motor_cmds, dt)
        w = af.aero_wrench(self.params, af.State(prev.pos_w, prev.vel_w, prev.q_wb,
                                                 prev.omega_b, rpm), self.wind_w)
        p.applyExternalForce(self.body, -1, w.force_w.tolist(), prev.pos_w.tolist(),
                             p.WORLD_FRAME, physicsClientId=cid)
        p.applyExternalTorque(self.body, -1, w.torque_w.tolist(), p.WORLD_FRAME,
                              physicsClientId=cid)
        p.stepSimulation(physicsClientId=cid)
        pos, quat = p.getBasePositionAndOrientation(self.body, physicsClientId=cid)
        vel, omega_w = p.getBaseVelocity(self.body, physicsClientId=cid)
        q = af.quat_normalize(np.array(quat, dtype=float))
        r = af.quat_to_rotmat(q)
        v = np.array(vel, dtype=float)
        self._state = af.State(
            pos_w=np.array(pos, dtype=float), vel_w=v, q_wb=q,
            omega_b=r.T @ np.array(omega_w, dtype=float), rpm=rpm, acc_w=(v - prev.vel_w) / dt)
        self._contacts(prev, r, dt)
        return self._state

    # ------------------------------------------------------------------ contacts

    def _contacts(self, prev: af.State, r: np.ndarray, dt: float) -> None:
        pts = p.getContactPoints(bodyA=self.body, physicsClientId=self.client)
        hz = self.shape.half_extents[2]
        pos = self._state.pos_w
        out: list[ContactInfo] = []
        colliding: ContactInfo | None = None
        for c in pts:
            other = c[2]
            pos_on_a = np.array(c[5], dtype=float)  # on the airframe
            # c[7] is the normal on B pointing towards A: from the world to the airframe.
            n = np.array(c[7], dtype=float)
            depth = max(0.0, -float(c[8]))
            local_z = float((r.T @ (pos_on_a - pos))[2])
            speed_in = -float(np.dot(prev.vel_w, n))  # approach speed along the normal
            underside = local_z <= -0.5 * hz and speed_in < self.shape.crash_speed_mps
            floor = underside and (n[2] >= self._cos_floor
                                   or self._surface_faces_up(np.array(c[6], dtype=float)))
            info = ContactInfo(tuple(float(x) for x in c[6]), tuple(float(x) for x in n),
                               depth, self._names.get(other, f"body{other}"), floor)
            out.append(info)
            if not floor and (colliding is None or info.depth_m > colliding.depth_m):
                colliding = info
        self.contacts = out
        self.touching = bool(out)
        self.colliding = colliding is not None
        if colliding is not None:
            if self._clear_s >= self.shape.collision_gap_s:
                self.collisions += 1
            self.last_collision = colliding
            self._clear_s = 0.0
        else:
            self._clear_s += dt

    def _surface_faces_up(self, point_w: np.ndarray) -> bool:
        """Whether the world surface right under a contact point is floor-like.

        PyBullet reports the normal of a trimesh contact on a triangle *edge* sideways (a
        touchdown exactly on a seam of the road looked like hitting a wall), so an underside
        contact whose normal is not upward is checked against the face normal found by a short
        vertical ray at that point."""
        # static bodies only (Bullet's StaticFilter group): the ray passes through the
        # airframe itself, which it would otherwise hit first when it starts inside it
        hit = p.rayTestBatch([(point_w[0], point_w[1], point_w[2] + 0.3)],
                             [(point_w[0], point_w[1], point_w[2] - 0.2)],
                             collisionFilterMask=_STATIC_FILTER,
                             physicsClientId=self.client)[0]
        if hit[0] < 0 or hit[0] == self.body:
            return False
        return float(hit[4][2]) >= self._cos_floor

    # ------------------------------------------------------------------ life cycle

    def close(self) -> None:
        """Disconnect the PyBullet client."""
        if self.client >= 0:
            p.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> PybulletPhysics:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
