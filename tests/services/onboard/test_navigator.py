"""The navigator's pure core: Algorithm 1 on synthetic scans with known answers, frames, curves,
the graph (merge, prune), bad-scan hold, junctions, end of tunnel / mission, forward clearance,
our polygon-centroid mode against the mean-of-means, and a ray-cast LiDAR scan."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from domain.frames import wrap_pi
from domain.profiles import highway_profile
from messages.sensors import LidarScan
from services.onboard.navigator.core import (
    CentringMode,
    LocalPoints,
    NavigatorCore,
    NavigatorInput,
    NavigatorParams,
    NavStatus,
    SensorMount,
    SlabCentres,
    VehiclePose,
    axis_offset,
    forward_clearance,
    mean_of_means,
    polygon_centroid_by_angle,
    quat_to_matrix,
)
from sim.worlds.tunnel import highway_tunnel

MM = CentringMode.MEAN_OF_MEANS
POLY = CentringMode.POLYGON_CENTROID
PROFILE = highway_profile()
YZ = PROFILE.resampled(0.05).points  # boundary samples, uniform in arc length
CENTROID = PROFILE.centroid  # the tunnel axis (section centroid) in the section frame


# ------------------------------------------------------------------------------ helpers


def quat_from_euler(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> tuple:
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def straight_points_w(x0: float, x1: float, dx: float = 0.1, yz: np.ndarray = YZ) -> np.ndarray:
    """World points of a straight tunnel along +x: the profile samples repeated every ``dx``."""
    xs = np.arange(x0, x1, dx)
    return np.column_stack(
        [np.repeat(xs, len(yz)), np.tile(yz[:, 0], len(xs)), np.tile(yz[:, 1], len(xs))]
    )


def to_sensor(pts_w: np.ndarray, pose: VehiclePose, mount: SensorMount | None = None):
    """World points -> sensor-frame float32 scan ``(N, 3)``."""
    mount = mount or SensorMount()
    r_wb = quat_to_matrix(pose.q_wb)
    r_bs = quat_to_matrix(mount.q_bs)
    p_b = (pts_w - np.asarray(pose.pos_w_m)) @ r_wb  # R_wb^T (p - pos)
    p_s = (p_b - np.asarray(mount.t_bs_m)) @ r_bs
    return p_s.astype(np.float32)


def step(nav: NavigatorCore, pts_w: np.ndarray, pose: VehiclePose, t_ns: int = 0):
    return nav.step(NavigatorInput(t_ns, to_sensor(pts_w, pose, nav.mount), pose))


# ------------------------------------------------------------------------------ Algorithm 1


@pytest.mark.parametrize("dy, dz", [(1.5, -0.8), (-2.5, 0.5), (3.0, 1.2), (0.0, 0.0)])
def test_algorithm1_matches_hand_computed_mean_of_means(dy, dz):
    px = 50.0
    pyz = CENTROID + np.array([dy, dz])
    pose = VehiclePose((px, pyz[0], pyz[1]))
    nav = NavigatorCore(NavigatorParams(centring=MM))
    out = step(nav, straight_points_w(px - 6, px + 20), pose)
    assert out.status is NavStatus.OK and out.fresh and not out.waypoint.hold
    # Eq. 1 by hand on the same section samples.
    y, z = YZ[:, 0], YZ[:, 1]
    cy = 0.5 * (y[y < pyz[0]].mean() + y[y > pyz[0]].mean())
    cz = 0.5 * (z[z < pyz[1]].mean() + z[z > pyz[1]].mean())
    cx_w, cy_w, cz_w = out.waypoint.c_w_m
    assert cx_w == pytest.approx(px + 2.0, abs=1e-9)  # C_x = P_x + 2
    assert cy_w == pytest.approx(cy, abs=1e-4)
    assert cz_w == pytest.approx(cz, abs=1e-4)
    assert np.allclose(mean_of_means(YZ, pyz), [cy, cz])
    # Eq. 2 and the heading back toward the centre line.
    assert out.waypoint.heading_rad == pytest.approx(math.atan2(cy - pyz[0], 2.0), abs=1e-4)
    if dy != 0:
        assert np.sign(out.waypoint.heading_rad) == np.sign(CENTROID[0] - pyz[0])
        assert abs(cy - CENTROID[0]) < abs(dy)  # the step moves toward the axis
    assert out.heading_change_rad == pytest.approx(out.waypoint.heading_rad)


def test_rolled_pitched_drone_and_offset_mount_give_the_same_waypoint():
    pyz = CENTROID + np.array([1.53, -0.77])
    pts = straight_points_w(44, 70)
    level = step(NavigatorCore(NavigatorParams(centring=MM)), pts, VehiclePose((50.0, *pyz)))
    mount = SensorMount((0.1, -0.05, 0.15), quat_from_euler(0.02, -0.3, 0.5))
    for centring in (MM, POLY):
        ref = step(NavigatorCore(NavigatorParams(centring=centring)), pts,
                   VehiclePose((50.0, *pyz)))
        tilted = VehiclePose((50.0, *pyz), quat_from_euler(roll=0.25, pitch=-0.15))
        out = step(NavigatorCore(NavigatorParams(centring=centring), mount), pts, tilted)
        assert np.allclose(out.waypoint.c_w_m, ref.waypoint.c_w_m, atol=2e-3)
        assert out.waypoint.heading_rad == pytest.approx(ref.waypoint.heading_rad, abs=1e-3)
    assert level.status is NavStatus.OK


def test_points_on_a_slab_edge_go_to_the_same_slab_whatever_their_last_bits():
    """The cause of the tilt test's 2.3 mm. ``straight_points_w`` puts a ring every 0.1 m, so with
    the drone at x = 50 m whole rings lie on slab edges (x_k +- 0.5 m) and on the window's
    edges. rint decided the slab of such a point from the last bits of its rotated float32 x:
    the level drone put each edge ring in one slab (an exact half rounds to even), the rolled
    drone's rotation rounded the points of a ring either way, split it between two slabs by
    where on the section they are, and moved the density-weighted Eq. 1 centre. Nudging every
    x by up to 1e-5 m (float32 rounding is ~1e-6 m here) now leaves every slab's points alone."""
    pose = VehiclePose((50.0, *(CENTROID + np.array([1.53, -0.77]))))
    scan = to_sensor(straight_points_w(44, 70), pose)  # level, no mount: local = sensor frame
    x = scan[:, 0]
    on_edge = (np.abs(np.abs(x - np.rint(x)) - 0.5) < 1e-6) & (np.abs(x - 5.0) < 7.6)
    assert on_edge.sum() == 16 * len(YZ)  # x = -2.5 (the window's edge), -1.5, ..., 12.5
    rng = np.random.default_rng(7)
    for centring in (MM, POLY):
        nav = NavigatorCore(NavigatorParams(centring=centring))
        ref = nav.step(NavigatorInput(0, scan, pose))
        # an edge ring goes to the even-numbered slab: 11 rings there, 9 in the odd ones
        assert set(ref.slabs.counts[::2]) == {11 * len(YZ)}
        assert set(ref.slabs.counts[1::2]) == {9 * len(YZ)}
        for _ in range(3):
            nudged = scan.copy()
            nudged[:, 0] += rng.uniform(-1e-5, 1e-5, len(scan)).astype(np.float32)
            nav = NavigatorCore(NavigatorParams(centring=centring))
            out = nav.step(NavigatorInput(0, nudged, pose))
            assert np.array_equal(out.slabs.counts, ref.slabs.counts)
            assert np.array_equal(out.slabs.y_m, ref.slabs.y_m, equal_nan=True)
            assert np.array_equal(out.slabs.z_m, ref.slabs.z_m, equal_nan=True)
            assert out.waypoint.c_w_m == ref.waypoint.c_w_m


def test_tunnel_along_another_direction_rotates_the_answer():
    """The same tunnel and drone rotated by 120 deg about z: the waypoint rotates with them."""
    psi = math.radians(120.0)
    rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0],
                   [0, 0, 1]])
    pyz = CENTROID + np.array([1.53, -0.77])  # off the sample grid: no point level with the drone
    p0 = np.array([50.0, *pyz])
    pts = straight_points_w(44, 70)
    for centring in (MM, POLY):
        ref = step(NavigatorCore(NavigatorParams(centring=centring)), pts, VehiclePose(tuple(p0)))
        pose = VehiclePose(tuple(rz @ p0), quat_from_euler(yaw=psi))
        out = step(NavigatorCore(NavigatorParams(centring=centring)), pts @ rz.T, pose)
        assert np.allclose(out.waypoint.c_w_m, rz @ np.array(ref.waypoint.c_w_m), atol=2e-3)
        assert wrap_pi(out.waypoint.heading_rad - psi) == pytest.approx(
            ref.waypoint.heading_rad, abs=1e-3)


def test_yawed_drone_on_the_axis_turns_back_to_the_tunnel_direction():
    pyz = CENTROID
    pts = straight_points_w(40, 75)
    for yaw in (math.radians(15), math.radians(-25)):
        out = step(NavigatorCore(), pts, VehiclePose((50.0, *pyz), quat_from_euler(yaw=yaw)))
        assert out.status is NavStatus.OK
        # The waypoint is on the axis (the chain), 2 m ahead along the heading ...
        assert out.waypoint.c_w_m[1] == pytest.approx(CENTROID[0], abs=0.05)
        assert out.waypoint.c_w_m[2] == pytest.approx(CENTROID[1], abs=0.05)
        # ... so Eq. 2 turns the heading back to the tunnel direction (x).
        assert abs(out.waypoint.heading_rad) < 0.05
        assert out.heading_change_rad == pytest.approx(-yaw, abs=0.05)


def test_curved_tunnel_waypoint_follows_the_axis():
    radius = 60.0
    tun = highway_tunnel(200.0, curve_radius=radius, curve_start=20.0, ring_spacing=1.0)
    s0 = 80.0
    st = np.arange(s0 - 6, s0 + 20, 0.1)
    yz = np.broadcast_to(YZ, (len(st), *YZ.shape))
    pts = tun.centreline.section_to_world(np.repeat(st, len(YZ)), yz.reshape(-1, 2))
    heading = float(np.interp(s0, tun.centreline.stations, tun.centreline.headings))
    axis0 = tun.axis_point(s0)
    errs = {}
    for centring in (MM, POLY):
        pose = VehiclePose(tuple(axis0), quat_from_euler(yaw=heading))
        out = step(NavigatorCore(NavigatorParams(centring=centring)), pts, pose)
        assert out.status is NavStatus.OK
        c = np.array(out.waypoint.c_w_m)
        assert np.linalg.norm(c[:2] - axis0[:2]) == pytest.approx(2.0, abs=0.05)
        _, yz_c = tun.centreline.world_to_section(c[None])
        errs[centring] = float(np.linalg.norm(yz_c[0] - CENTROID))
        # Heading toward the next centre (Eq. 2): the chord direction, left of the tangent.
        expect = math.atan2(c[1] - axis0[1], c[0] - axis0[0])
        assert out.waypoint.heading_rad == pytest.approx(expect, abs=1e-9)
        assert 0.0 < wrap_pi(out.waypoint.heading_rad - heading) < 0.05
    assert errs[POLY] < 0.05
    assert errs[MM] < 0.3  # on the axis, Algorithm 1 is only mildly biased


# ------------------------------------------------------------------------------ graph


def test_reobserved_nodes_merge_and_counts_grow():
    pose = VehiclePose((50.0, *CENTROID))
    pts = straight_points_w(44, 70)
    nav = NavigatorCore()
    step(nav, pts, pose, 1)
    ids1, _, cnt1 = nav.node_array()
    assert len(ids1) == int(nav.params.n_slabs)
    step(nav, pts, VehiclePose((50.0, *CENTROID)), 2)  # the same scan again: all merge
    ids2, _, cnt2 = nav.node_array()
    assert np.array_equal(ids2, ids1) and np.array_equal(cnt2, 2 * cnt1)
    step(nav, pts, VehiclePose((50.3, *CENTROID)), 3)  # 0.3 m on: within the merge radius
    ids3, _, cnt3 = nav.node_array()
    assert np.array_equal(ids3, ids1) and np.all(cnt3 > cnt2)
    step(nav, pts, VehiclePose((51.0, *CENTROID)), 4)  # 1 m on: one new slab at the far end
    ids2, pos2, cnt2 = nav.node_array()
    assert np.array_equal(ids2[: len(ids1)], ids1)
    assert len(ids2) == len(ids1) + 1
    assert np.all(cnt2[1 : len(ids1)] > cnt3[1:])
    assert np.allclose(pos2[:, 1:], CENTROID, atol=0.05)
    g = nav.graph(2)
    assert g.active_id in set(ids2.tolist())
    assert len(g.edges) >= len(ids2) - 1
    for e in g.edges:
        assert 0 < e.length_m <= nav.params.max_edge_length_m


def test_stale_node_in_view_is_pruned():
    pose = VehiclePose((50.0, *CENTROID))
    full = straight_points_w(44, 70)
    nav = NavigatorCore(NavigatorParams(prune_age_scans=3))
    step(nav, full, pose, 0)
    _, pos0, _ = nav.node_array()
    assert np.any(np.isclose(pos0[:, 0], 56.0))
    # The slabs at x = 55..57 go unseen (occluded / dropped) while in view.
    gap = full[(full[:, 0] < 54.5) | (full[:, 0] > 57.5)]
    for t in range(1, 3):
        step(nav, gap, pose, t)
        assert np.any(np.isclose(nav.node_array()[1][:, 0], 56.0))
    step(nav, gap, pose, 3)
    _, pos, _ = nav.node_array()
    assert not np.any(np.abs(pos[:, 0] - 56.0) < 1.1)
    assert np.any(np.isclose(pos[:, 0], 58.0))  # the others stay


def test_inconsistent_nodes_are_pruned():
    nav = NavigatorCore()
    pts = straight_points_w(44, 70)
    step(nav, pts, VehiclePose((50.0, *CENTROID)), 0)
    # The estimate jumps 4 m sideways: the old chain is now far from what is seen.
    shifted = pts + np.array([0.0, 4.0, 0.0])
    step(nav, shifted, VehiclePose((50.0, CENTROID[0], CENTROID[1])), 1)
    _, pos, _ = nav.node_array()
    assert np.allclose(pos[:, 1], CENTROID[0] + 4.0, atol=0.1)


# ------------------------------------------------------------------------------ hold / stop


def test_bad_scans_hold_the_last_good_waypoint_and_graph():
    pose = VehiclePose((50.0, *(CENTROID + np.array([1.0, 0.3]))))
    nav = NavigatorCore()
    first = nav.step(NavigatorInput(0, np.full((100, 4), np.nan, np.float32), pose))
    assert first.status is NavStatus.BAD_SCAN and first.waypoint.hold
    assert first.waypoint.c_w_m == pose.pos_w_m  # nothing good yet: hold where we are
    good = step(nav, straight_points_w(44, 70), pose, 1)
    assert good.status is NavStatus.OK
    n_nodes = nav.n_nodes
    rng = np.random.default_rng(0)
    bad_scans = {
        "empty": np.empty((0, 4), np.float32),
        "nan": np.full((131072, 4), np.nan, np.float32),
        "few": to_sensor(rng.choice(straight_points_w(44, 70), 50), pose),
        "degenerate": to_sensor(np.array([[52.0, 5.0, 1.0]] * 500), pose),
    }
    for i, (name, scan) in enumerate(bad_scans.items()):
        out = nav.step(NavigatorInput(2 + i, scan, pose))
        assert out.status is NavStatus.BAD_SCAN, name
        assert out.reason and not out.fresh
        assert out.waypoint.hold
        assert out.waypoint.c_w_m == good.waypoint.c_w_m
        assert out.waypoint.heading_rad == good.waypoint.heading_rad
        assert out.waypoint.seq > good.waypoint.seq
        assert nav.n_nodes == n_nodes
    again = step(nav, straight_points_w(44, 70), pose, 9)
    assert again.status is NavStatus.OK and not again.waypoint.hold


def test_end_of_tunnel_holds():
    pose = VehiclePose((50.0, *CENTROID))
    nav = NavigatorCore()
    assert step(nav, straight_points_w(40, 70), pose).status is NavStatus.OK
    # Open portal 2 m ahead: nothing returns beyond it.
    out = step(nav, straight_points_w(40, 52), pose)
    assert out.status is NavStatus.END_OF_TUNNEL and out.waypoint.hold
    # A wall (dead end) 2.5 m ahead.
    wall = np.array([[52.5, y, z] for y in np.arange(-6, 6, 0.1) for z in np.arange(0, 7, 0.1)
                     if PROFILE.contains([[y, z]])[0]])
    out = step(NavigatorCore(), np.vstack([straight_points_w(40, 52.5), wall]), pose)
    assert out.status is NavStatus.END_OF_TUNNEL and out.waypoint.hold
    assert out.clearance.clearance_m == pytest.approx(2.5, abs=0.01)
    assert "wall" in out.reason


def test_mission_length_shortens_the_lookahead_then_holds():
    nav = NavigatorCore(mission_length_m=5.0)
    pts = straight_points_w(-10, 40)
    out = step(nav, pts, VehiclePose((0.0, *CENTROID)))
    assert out.status is NavStatus.OK and out.waypoint.c_w_m[0] == pytest.approx(2.0)
    out = step(nav, pts, VehiclePose((4.0, *CENTROID)))  # 1 m left
    assert out.status is NavStatus.OK and out.waypoint.c_w_m[0] == pytest.approx(5.0)
    out = step(nav, pts, VehiclePose((5.1, *CENTROID)))
    assert out.status is NavStatus.MISSION_COMPLETE and out.waypoint.hold
    assert out.waypoint.c_w_m[0] == pytest.approx(5.0)


def test_forward_clearance_stops_for_an_obstacle():
    p = NavigatorParams()
    box = np.array([[3.0, y, z] for y in np.arange(-0.4, 0.41, 0.05)
                    for z in np.arange(-0.4, 0.41, 0.05)])
    lp = LocalPoints.from_xyz(box)
    fast = forward_clearance(lp, 3.0, p)  # stop distance 9/4 + 0.9 = 3.15 m, + 1 m margin
    assert fast.clearance_m == pytest.approx(3.0, abs=1e-5)
    assert fast.stopping_distance_m == pytest.approx(3.15)
    assert fast.stop and fast.speed_scale < 1.0
    slow = forward_clearance(lp, 0.5, p)
    assert not slow.stop and slow.speed_scale == pytest.approx(math.sqrt(2 * 2 * 2.0) / 3.0)
    aside = LocalPoints.from_xyz(box + np.array([0.0, 2.0, 0.0]))  # outside the corridor
    assert forward_clearance(aside, 3.0, p).clearance_m == math.inf
    # Through the navigator: a box 3 m ahead in the tunnel at 3 m/s -> hold.
    pose = VehiclePose((50.0, *CENTROID), vel_w_mps=(3.0, 0.0, 0.0))
    obstacle = box + np.array([50.0, CENTROID[0], CENTROID[1]])
    out = step(NavigatorCore(), np.vstack([straight_points_w(40, 70), obstacle]), pose)
    assert out.status is NavStatus.OBSTACLE and out.fresh  # the tunnel goes on past the box
    assert out.clearance.stop and out.waypoint.hold
    assert out.clearance.clearance_m == pytest.approx(3.0, abs=1e-4)
    # Hovering (v = 0) the box still blocks the 2 m waypoint (+ 1 m margin): hold.
    still = VehiclePose((50.0, *CENTROID))
    out = step(NavigatorCore(), np.vstack([straight_points_w(40, 70), obstacle]), still)
    assert not out.clearance.stop and out.status is NavStatus.OBSTACLE and out.waypoint.hold
    # The box 8 m ahead, hovering: fly on, at reduced speed allowed.
    far_box = obstacle + np.array([5.0, 0.0, 0.0])
    far = step(NavigatorCore(), np.vstack([straight_points_w(40, 70), far_box]), still)
    assert far.status is NavStatus.OK and not far.waypoint.hold
    assert far.clearance.speed_scale == pytest.approx(1.0)


# ------------------------------------------------------------------------------ junction


def y_junction_points(split_x: float = 58.0) -> np.ndarray:
    """A rectangular drift (z in [-3, 3], y in [-7, 7]) that splits at ``split_x`` around a
    pillar (y in [-3.5, -1.5]) into a left branch (centre y = 2.75) and a right one (-5.25).
    Points hidden behind the pillar from x = 50 are left out."""
    step_ = 0.1
    xs = np.arange(40.0, 75.0, step_)
    ys = np.arange(-7.0, 7.0 + 1e-9, step_)
    zs = np.arange(-3.0, 3.0 + 1e-9, step_)
    pts = []
    for x in xs:
        pillar = x >= split_x
        free_y = ys[~((ys > -3.5) & (ys < -1.5))] if pillar else ys
        for z in (-3.0, 3.0):  # floor and roof
            pts.append(np.column_stack([np.full(len(free_y), x), free_y, np.full(len(free_y), z)]))
        walls = [-7.0, 7.0] + ([-3.5, -1.5] if pillar else [])
        for y in walls:
            pts.append(np.column_stack([np.full(len(zs), x), np.full(len(zs), y), zs]))
    front = ys[(ys >= -3.5) & (ys <= -1.5)]
    g_y, g_z = np.meshgrid(front, zs)
    pts.append(np.column_stack([np.full(g_y.size, split_x), g_y.ravel(), g_z.ravel()]))
    pts = np.vstack(pts)
    dx = pts[:, 0] - 50.0
    with np.errstate(divide="ignore", invalid="ignore"):
        y_at = pts[:, 1] * (split_x - 50.0) / dx
    hidden = (pts[:, 0] > split_x + 1e-6) & (y_at > -3.5) & (y_at < -1.5)
    return pts[~hidden]


@pytest.mark.parametrize("centring", [MM, POLY])
@pytest.mark.parametrize("dy", [0.0, -2.0])
def test_junction_picks_the_branch_closest_to_the_centre(centring, dy):
    pts = y_junction_points()
    nav = NavigatorCore(NavigatorParams(centring=centring, min_slab_coverage=0.6))
    out = step(nav, pts, VehiclePose((50.0, dy, 0.0)))
    assert out.status is NavStatus.OK
    assert out.n_branches == 2
    sc = out.slabs
    beyond = sc.valid & (sc.x_m >= 9.5)
    assert beyond.any()
    # Left branch (centre 2.75, 2.75 m from the drift centre) rather than the right one (5.25 m
    # away) or the rock in between.
    if centring is POLY:
        assert np.allclose(sc.y_m[beyond] + dy, 2.75, atol=0.05)
    else:  # Eq. 1 is biased toward the pillar side but stays in the left branch
        assert np.all((sc.y_m[beyond] + dy > 0.5) & (sc.y_m[beyond] + dy < 4.0))
    before = sc.valid & (sc.x_m >= 0) & (sc.x_m <= 6)
    assert np.allclose(sc.y_m[before] + dy, 0.0, atol=1.2 if centring is MM else 0.05)
    # The other branch is in the graph as candidate nodes (its centre seen past the pillar:
    # the visible part of its free space, y in [-7, -3.5]).
    _, pos, _ = nav.node_array()
    assert np.any((pos[:, 1] < -4.0) & (pos[:, 1] > -7.0) & (pos[:, 0] > 58.0))


# ------------------------------------------------------------------------------ modes compared


def test_polygon_centroid_beats_mean_of_means_on_the_highway_profile():
    offsets = [(dy, dz) for dy in (-4.0, -2.5, -1.0, 0.0, 1.0, 2.5, 4.0)
               for dz in (-1.5, -0.5, 0.5, 1.5)]
    pts = straight_points_w(44, 70)
    errs = {MM: [], POLY: []}
    print("\n  offset (dy, dz) [m]   Alg.1 mean-of-means err [m]   polygon centroid err [m]")
    for dy, dz in offsets:
        pose = VehiclePose((50.0, *(CENTROID + np.array([dy, dz]))))
        row = []
        for centring in (MM, POLY):
            out = step(NavigatorCore(NavigatorParams(centring=centring)), pts, pose)
            e = float(np.linalg.norm(np.array(out.waypoint.c_w_m[1:]) - CENTROID))
            errs[centring].append(e)
            row.append(e)
        print(f"  ({dy:+.1f}, {dz:+.1f})            {row[0]:8.3f}                      "
              f"{row[1]:8.3f}")
    mm, poly = np.array(errs[MM]), np.array(errs[POLY])
    print(f"  mean error: Alg.1 {mm.mean():.3f} m, polygon {poly.mean():.3f} m; "
          f"max: {mm.max():.3f} m vs {poly.max():.3f} m")
    assert poly.mean() < 0.2 * mm.mean()
    assert poly.max() < 0.05
    assert np.all(poly <= mm + 1e-9)
    # The one-section functions agree with the navigator.
    assert np.allclose(polygon_centroid_by_angle(YZ, CENTROID + np.array([2.5, 0.5])), CENTROID,
                       atol=0.05)


# ------------------------------------------------------------------------------ ray-cast LiDAR


@pytest.fixture(scope="module")
def highway_lidar():
    pb = pytest.importorskip("pybullet")
    from sim.pybullet_world import connect_direct, load_tunnel_into_pybullet
    from sim.sensors.lidar import Lidar, LidarConfig

    tun = highway_tunnel(200.0)
    cid = connect_direct()
    load_tunnel_into_pybullet(tun, cid, textures=False)
    lidar = Lidar(cid, LidarConfig().with_resolution(32, 512), seed=3)
    yield tun, lidar
    pb.disconnect(cid)


def test_raycast_lidar_scan_centre_error_is_small(highway_lidar):
    tun, lidar = highway_lidar
    s0 = 100.0
    axis = tun.axis_point(s0)
    print("\n  ray-cast 32x512, highway: offset -> centre error [m] (Alg.1 | polygon)")
    worst = {MM: 0.0, POLY: 0.0}
    for dy, dz, yaw in [(0.0, 0.0, 0.0), (1.5, -0.8, 0.0), (-2.0, 0.5, 0.1), (2.5, 1.0, -0.15)]:
        pos = axis + np.array([0.0, dy, dz])
        q = quat_from_euler(roll=0.05, pitch=-0.03, yaw=yaw)
        scan = lidar.scan(pos, q)  # sensor at the body origin, identity mount
        pose = VehiclePose(tuple(pos), q)
        msg = LidarScan(t_ns=0, frame_id="lidar", xyzi=scan)  # the message works as input too
        assert (NavigatorCore().step(NavigatorInput.from_scan(msg, pose)).waypoint
                == NavigatorCore().step(NavigatorInput(0, scan, pose)).waypoint)
        row = []
        for centring in (MM, POLY):
            nav = NavigatorCore(NavigatorParams(centring=centring))
            out = nav.step(NavigatorInput(0, scan, pose))
            assert out.status is NavStatus.OK, out.reason
            c = np.array(out.waypoint.c_w_m)
            _, yz = tun.centreline.world_to_section(c[None])
            e = float(np.linalg.norm(yz[0] - CENTROID))
            worst[centring] = max(worst[centring], e)
            row.append(e)
        print(f"  ({dy:+.1f}, {dz:+.1f}, yaw {yaw:+.2f})   {row[0]:.3f} | {row[1]:.3f}")
    assert worst[POLY] < 0.1
    assert worst[POLY] < worst[MM]


def test_raycast_lidar_iterated_centring_fixed_point(highway_lidar):
    """Fly Algorithm 1's loop in the cross-section (move to (C_y, C_z), rescan): where each mode
    settles, against the true axis."""
    tun, lidar = highway_lidar
    axis = tun.axis_point(100.0)
    bias = {}
    for centring in (MM, POLY):
        pos = axis + np.array([0.0, 2.5, 1.0])
        for _ in range(10):
            out = NavigatorCore(NavigatorParams(centring=centring)).step(NavigatorInput(
                0, lidar.scan(pos, (0, 0, 0, 1)), VehiclePose(tuple(pos))))
            pos = np.array([pos[0], *out.waypoint.c_w_m[1:]])
        bias[centring] = pos[1:] - axis[1:]
    print(f"\n  settled offset from the axis (y, z) [m]: Alg.1 {np.round(bias[MM], 3)}, "
          f"polygon {np.round(bias[POLY], 3)}")
    assert np.linalg.norm(bias[POLY]) < 0.03
    assert np.linalg.norm(bias[POLY]) < np.linalg.norm(bias[MM])


def test_pose_from_state_estimate():
    from messages.common import EstimateHealth
    from messages.state import StateEstimate

    st = StateEstimate(1, "world", (1.0, 2.0, 3.0), (0.5, 0.0, 0.0), (0.0, 0.0, 0.1, 0.995),
                       (0.0, 0.0, 0.0), (0.0,) * 9, (0.0,) * 9, EstimateHealth.HEALTHY)
    pose = VehiclePose.from_state(st)
    assert pose.pos_w_m == (1.0, 2.0, 3.0) and pose.q_wb == (0.0, 0.0, 0.1, 0.995)
    assert pose.vel_w_mps == (0.5, 0.0, 0.0)


@pytest.mark.parametrize("centring", [MM, POLY])
def test_raycast_axis_offset_measures_the_place_in_the_section(highway_lidar, centring):
    """The offset for the EKF comes from polygon centroids in either centring mode: within 5 cm
    of the true offset from the axis with this sparse 32-channel scan (the slabs next to the
    vehicle are outside the field of view, so the fit is extrapolated from 4-8 m ahead; 64
    channels: ~1 cm)."""
    tun, lidar = highway_lidar
    axis = tun.axis_point(100.0)
    for dy, dz, yaw in [(0.0, 0.0, 0.0), (1.5, -0.8, 0.05), (-2.0, 0.5, -0.1)]:
        pos = axis + np.array([0.0, dy, dz])
        q = quat_from_euler(roll=0.03, pitch=-0.05, yaw=yaw)
        nav = NavigatorCore(NavigatorParams(centring=centring))
        out = nav.step(NavigatorInput(0, lidar.scan(pos, q), VehiclePose(tuple(pos), q)))
        assert out.axis_offset is not None
        left, up, s_left, s_up = out.axis_offset
        # along the level frame's left axis, yawed by `yaw` from the section's
        assert left == pytest.approx(dy / math.cos(yaw), abs=0.05)
        assert up == pytest.approx(dz, abs=0.05)
        assert 0.02 <= s_left < 0.1 and 0.02 <= s_up < 0.1


def test_raycast_axis_direction_is_a_heading_fix(highway_lidar):
    """The axis' direction in the level frame is minus the vehicle's yaw from the tunnel (the
    straight highway runs along world x): the heading observation the localisation fuses when
    the FCU's yaw drifts (issue 11). Within 0.3 deg on this sparse scan, with a 1-sigma that
    says so."""
    tun, lidar = highway_lidar
    axis = tun.axis_point(100.0)
    for dy, yaw in [(0.0, 0.0), (1.0, 0.05), (-1.5, -0.1)]:
        pos = axis + np.array([0.0, dy, 0.2])
        q = quat_from_euler(roll=0.02, pitch=-0.03, yaw=yaw)
        out = NavigatorCore(NavigatorParams(centring=POLY)).step(
            NavigatorInput(0, lidar.scan(pos, q), VehiclePose(tuple(pos), q)))
        assert out.axis_direction is not None
        rel, std, x_at = out.axis_direction
        assert rel == pytest.approx(-yaw, abs=math.radians(0.3))
        assert 0.0 < std < math.radians(0.5) and 0.0 < x_at < 8.0


def test_axis_offset_needs_enough_slabs():
    sc = SlabCentres(np.arange(-2.0, 13.0), *(np.full(15, np.nan),) * 2, np.zeros(15, bool),
                     np.full(15, 100), np.zeros(15), ((),) * 15, np.full(15, np.nan),
                     np.full(15, np.nan))
    assert axis_offset(sc, NavigatorParams()) is None
    y = np.full(15, np.nan)
    y[5:7] = 0.3  # two valid slabs in the window: too few
    assert axis_offset(replace(sc, poly_y_m=y, poly_z_m=y), NavigatorParams()) is None
    y[5:9] = 0.3
    left, up, *_ = axis_offset(replace(sc, poly_y_m=y, poly_z_m=-y), NavigatorParams())
    assert (left, up) == pytest.approx((-0.3, 0.3))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fast_angle_bins_are_the_reference_bins(dtype):
    """The polynomial arctangent with its re-check near bin edges gives every point the bin
    np.arctan2 gives: random directions, directions on and a hair off every edge and axis, at
    tiny to huge ranges, zeros, signed zeros, denormals and infinities."""
    from services.onboard.navigator.core import _angle_bins, _angle_bins_exact, _Scratch

    rng = np.random.default_rng(3)
    th = np.arange(73) * (2 * np.pi / 72) - np.pi
    th = np.concatenate([th + d for d in (0.0, 1e-7, -1e-7, 1e-5, -1e-5, 2e-3, -2e-3)])
    ys, zs = [rng.normal(size=200_000)], [rng.normal(size=200_000)]
    for r in (1e-30, 1e-3, 1.0, 7.3, 1e6):
        ys.append(r * np.cos(th))
        zs.append(r * np.sin(th))
    special = np.array([0.0, -0.0, 1.0, -1.0, 1e-45, -1e-45, np.inf, -np.inf])
    gy, gz = np.meshgrid(special, special)
    y = np.concatenate([*ys, gy.ravel()]).astype(dtype)
    z = np.concatenate([*zs, gz.ravel()]).astype(dtype)
    for n_bins in (72, 36, 7):
        with np.errstate(all="ignore"):
            ref = _angle_bins_exact(y, z, n_bins)
            fast = _angle_bins(y, z, n_bins, _Scratch())
        assert ref.min() >= 0 and ref.max() == n_bins - 1
        np.testing.assert_array_equal(fast, ref)
