"""The PyBullet back-end of the SITL: hover on the FCU's own loops, a drop that lands and rests,
and a flight into the tunnel wall reported as one collision."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from sim import airframe as af
from sim.fcu.mavlink_server import FcuConfig, Px4Mode
from sim.fcu.sitl import Sitl, SitlConfig
from sim.physics_pybullet import AirframeShape, PybulletPhysics, floor_height
from sim.worlds.spec import WorldSpec, build_world

PARAMS = af.AirframeParams()
HZ = AirframeShape().half_extents[2]


@pytest.fixture(scope="module")
def tunnel():
    return build_world(WorldSpec(length_m=50.0))


def physics(tunnel, pos: tuple[float, float, float], **kw: object) -> PybulletPhysics:
    state = af.State(pos_w=np.array(pos, dtype=float))
    return PybulletPhysics(PARAMS, state, tunnel, **kw)  # type: ignore[arg-type]


def wire(msg: mav.MAVLink_message) -> mav.MAVLink_message:
    sender = mav.MAVLink(None, srcSystem=245, srcComponent=190)
    return mav.MAVLink(None).parse_buffer(msg.pack(sender))[0]


def cmd(sitl: Sitl, command: int, *params: float) -> int:
    p = list(params) + [math.nan] * (7 - len(params))
    out = sitl.handle(wire(mav.MAVLink_command_long_message(1, 1, command, 0, *p)))
    return next(o.msg.result for o in out if o.msg.get_type() == "COMMAND_ACK")


def test_floor_of_the_highway_tunnel_is_found(tunnel) -> None:
    with physics(tunnel, (2.0, 0.0, 3.0)) as ph:
        z = floor_height(ph.client, np.array([2.0, 0.0, 3.0]))
        assert z == pytest.approx(0.0, abs=0.05)


def test_dropped_from_half_a_metre_it_lands_and_rests(tunnel) -> None:
    with physics(tunnel, (2.0, 0.0, 0.5 + HZ)) as ph:
        for _ in range(1000):  # 2 s
            ph.step(np.full(4, math.nan), 0.002)
        s = ph.state
        assert s.pos_w[2] == pytest.approx(HZ, abs=0.01)
        assert np.linalg.norm(s.vel_w) < 1e-3
        assert np.linalg.norm(s.omega_b) < 1e-2
        assert s.pos_w[:2] == pytest.approx([2.0, 0.0], abs=0.01)
        assert ph.touching and all(c.floor for c in ph.contacts)
        assert ph.collisions == 0
        assert s.specific_force_b() == pytest.approx([0, 0, af.GRAVITY_MPS2], abs=0.05)


def test_flying_into_the_wall_is_one_collision(tunnel) -> None:
    # level, at 2 m, thrust = weight, drifting left at 3 m/s until it hits the tunnel side
    hover = af.hover_state(PARAMS, np.array([5.0, 0.0, 2.0]))
    state = af.State(hover.pos_w, np.array([0.0, 3.0, 0.0]), hover.q_wb, hover.omega_b,
                     hover.rpm)
    with PybulletPhysics(PARAMS, state, tunnel) as ph:
        u = np.full(4, af.hover_motor_cmd(PARAMS))
        hits = []
        for _ in range(1500):  # 3 s
            ph.step(u, 0.002)
            if ph.colliding:
                hits.append(ph.last_collision)
        assert ph.collisions >= 1
        first = hits[0]
        assert first is not None and not first.floor
        assert first.normal_w[1] < -0.5  # the left wall pushes back to the right
        assert first.body.startswith("tunnel/")
        assert first.pos_w[1] > 4.0


def test_hover_holds_altitude_within_a_centimetre_on_the_fcu_loops(tunnel) -> None:
    start = (2.0, 0.0, HZ)
    init = af.State(pos_w=np.array(start))
    with PybulletPhysics(PARAMS, init, tunnel) as ph:
        sitl = Sitl(SitlConfig(fcu=FcuConfig(local_position_source="truth", takeoff_alt_m=1.5),
                               network=False, initial_pos_w=start, record_every=5),
                    physics=ph)
        sitl.run_for(0.2)
        assert cmd(sitl, 400, 1) == mav.MAV_RESULT_ACCEPTED
        assert cmd(sitl, mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED
        for _ in range(100):
            sitl.run_for(0.1)
            if sitl.core.mode == Px4Mode.AUTO_LOITER:
                break
        assert sitl.core.mode == Px4Mode.AUTO_LOITER
        # AUTO.TAKEOFF hands over to the hold while still climbing; let the hold settle
        sitl.run_for(6.0)
        hold_z = sitl.core.setpoint().pos_w[2]
        n0 = len(sitl.trajectory)
        sitl.run_for(5.0)
        z = np.array([pos[2] for _, pos, _ in sitl.trajectory[n0:]])
        assert len(z) == 500
        assert hold_z == pytest.approx(HZ + 1.5, abs=0.2)  # takeoff ends ~15 cm short
        assert np.abs(z - hold_z).max() < 0.01, (hold_z, z.min(), z.max())
        assert ph.collisions == 0


@pytest.mark.parametrize("xy", [(28.0, 0.0), (28.0, 0.5), (30.0, -0.25), (13.7, 1.1)])
def test_a_gentle_touchdown_on_a_mesh_seam_is_not_a_collision(tunnel, xy) -> None:
    """Regression: contacts on triangle edges of the road came with sideways normals and a
    touchdown there was counted as a collision (which ends the flight)."""
    with physics(tunnel, (xy[0], xy[1], 0.15 + HZ)) as ph:
        for _ in range(500):  # 1 s
            ph.step(np.full(4, math.nan), 0.002)
        assert ph.touching
        assert ph.collisions == 0, ph.last_collision


def test_face_normal_check_tells_floor_from_wall(tunnel) -> None:
    """The fallback used when PyBullet reports a trimesh-edge contact normal sideways."""
    with physics(tunnel, (10.0, 0.0, 3.0)) as ph:
        assert ph._surface_faces_up(np.array([20.0, 0.3, 0.0]))  # on the road
        wall_y = max(y for y, z in tunnel.profile_at(20.0).points if 0.5 < z < 1.5)
        assert not ph._surface_faces_up(np.array([20.0, wall_y, 1.0]))  # on the side wall


def test_face_normal_check_looks_through_the_airframe(tunnel) -> None:
    """Regression: the vertical ray of the fallback starts above the contact point, where the
    resting airframe is; it must find the road under it, not the airframe's own box (a mine
    touchdown on a seam was counted as a collision)."""
    with physics(tunnel, (20.0, 0.3, HZ)) as ph:  # resting on the road
        for _ in range(50):
            ph.step(np.full(4, math.nan), 0.002)
        assert ph.touching
        assert ph._surface_faces_up(np.array([20.0, 0.3, 0.0]))
