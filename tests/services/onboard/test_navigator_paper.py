"""The navigator's paper method (``method = PAPER``): Algorithm 1 line by line, each step
against a case computed by hand from the paper's definitions -- the clustering into graph nodes,
the sectors and Eq. 1 on the nodes of the section at ``C_x``, ``C_x = P_x + 2``, the Eq. 2
heading and the ``C_r`` yaw change, the graph's merge and prune rules, the junction choice, and
the tunnel-length stop ``while P_x < T_l`` along x.

The synthetic tunnel is a box whose surface samples sit on the centres of the clustering cubes
(0.5 m), so every sample is its own cluster and the graph's nodes are the samples themselves:
the expected values are then plain set arithmetic on the samples."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from domain.frames import wrap_pi
from services.onboard.navigator.core import (
    NavigatorCore,
    NavigatorInput,
    NavigatorParams,
    NavMethod,
    NavStatus,
    SensorMount,
    VehiclePose,
    paper_branch_runs,
    paper_centre,
    paper_clusters,
    quat_to_matrix,
)

PAPER = NavigatorParams(method=NavMethod.PAPER)
V = PAPER.paper_cluster_voxel_m  # 0.5 m


def quat_yaw(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def box_points(x0: float, x1: float, half_w: float = 5.25, z_lo: float = -2.75,
               z_hi: float = 3.75, pillar: bool = False) -> np.ndarray:
    """World samples of a box tunnel on cube centres (``k * 0.5 + 0.25``): walls at
    ``y = +-half_w``, floor ``z_lo``, roof ``z_hi``; ``pillar`` adds a wall pair at
    ``y = +-0.25`` (a two-path section)."""
    xs = np.arange(x0, x1, V) + 0.25
    ys = np.arange(-half_w, half_w + 1e-9, V)
    zs = np.arange(z_lo, z_hi + 1e-9, V)
    walls = [(x, y, z) for x in xs for y in (-half_w, half_w) for z in zs]
    flats = [(x, y, z) for x in xs for y in ys for z in (z_lo, z_hi)]
    pill = [(x, y, z) for x in xs for y in (-0.25, 0.25) for z in zs] if pillar else []
    return np.unique(np.array(walls + flats + pill), axis=0)


def to_sensor(pts_w: np.ndarray, pose: VehiclePose) -> np.ndarray:
    r_wb = quat_to_matrix(pose.q_wb)
    return ((pts_w - np.asarray(pose.pos_w_m)) @ r_wb).astype(np.float32)


def step(nav: NavigatorCore, pts_w: np.ndarray, pose: VehiclePose, t_ns: int = 0):
    return nav.step(NavigatorInput(t_ns, to_sensor(pts_w, pose), pose))


def eq1_by_hand(nodes: np.ndarray, py: float, pz: float) -> tuple[float, float]:
    """Lines 4-7 and 10-11 written out: L = values below the vehicle, H = above, C = mean of
    the two means, per axis."""
    ly = [n[1] for n in nodes if n[1] < py]
    hy = [n[1] for n in nodes if n[1] > py]
    lz = [n[2] for n in nodes if n[2] < pz]
    hz = [n[2] for n in nodes if n[2] > pz]
    return (sum(ly) / len(ly) + sum(hy) / len(hy)) / 2, (sum(lz) / len(lz) + sum(hz) / len(hz)) / 2


def section(pts: np.ndarray, cx: float) -> np.ndarray:
    return pts[np.abs(pts[:, 0] - cx) <= PAPER.paper_section_half_width_m]


# ------------------------------------------------------------------------------ pure steps


def test_default_method_is_adits_own():
    assert NavigatorParams().method is NavMethod.ADIT


def test_clusters_are_cube_centroids_with_counts():
    pts = np.array([[0.1, 0.1, 0.1], [0.3, 0.2, 0.4], [0.6, 0.1, 0.1], [-0.1, 0.0, 0.0]])
    cen, cnt = paper_clusters(pts, 0.5)
    # cubes: [0,0.5)^3 holds two points, [0.5,1)x[0,0.5)^2 one, [-0.5,0)x[0,0.5)^2 one
    got = {tuple(np.round(c, 6)): int(n) for c, n in zip(cen, cnt, strict=True)}
    assert got == {(0.2, 0.15, 0.25): 2, (0.6, 0.1, 0.1): 1, (-0.1, 0.0, 0.0): 1}


def test_sectors_and_eq1_on_hand_nodes():
    # Fig. 6's four sectors around P = (0.5, 0): two nodes in each quadrant
    yz = [(-5, -2), (-5, 2), (5, -2), (5, 2), (-1, -3), (3, -3), (-1, 4), (3, 4)]
    c, n = paper_centre(yz, (0.5, 0.0))
    # L_y = {-5,-5,-1,-1}: -3; H_y = {5,5,3,3}: 4 -> C_y = 0.5
    # L_z = {-2,-2,-3,-3}: -2.5; H_z = {2,2,4,4}: 3 -> C_z = 0.25
    assert n == (4, 4, 4, 4)
    assert c == pytest.approx([0.5, 0.25])
    # a node exactly at the vehicle's coordinate is in neither set (strict inequalities)
    c2, n2 = paper_centre([*yz, (0.5, 0.0)], (0.5, 0.0))
    assert n2 == (4, 4, 4, 4) and c2 == pytest.approx([0.5, 0.25])
    # an empty sector: that axis is undefined (the navigator holds)
    c3, n3 = paper_centre([(1, -2), (2, 2)], (0.5, 0.0), min_nodes=1)
    assert n3 == (0, 2, 1, 1) and math.isnan(c3[0]) and c3[1] == pytest.approx(0.0)


def test_branch_runs_are_the_wide_gaps():
    assert paper_branch_runs([-6, -5.5, 5.5, 6], 1.5) == [(-5.5, 5.5)]
    assert paper_branch_runs([-6, -0.25, 0.25, 6], 1.5) == [(-6.0, -0.25), (0.25, 6.0)]
    assert paper_branch_runs([1.0], 1.5) == []


# ------------------------------------------------------------------------------ Algorithm 1


@pytest.mark.parametrize("py, pz, yaw", [(1.0, 0.5, 0.0), (-2.0, 1.6, 0.2), (3.0, -1.4, -0.3)])
def test_one_pass_of_algorithm1_by_hand(py, pz, yaw):
    px = 50.0
    pts = box_points(px - 2.5, px + 12.5)
    pose = VehiclePose((px, py, pz), quat_yaw(yaw))
    nav = NavigatorCore(PAPER)
    out = step(nav, pts, pose)
    assert out.status is NavStatus.OK and out.fresh and not out.waypoint.hold, out.reason
    cx, cy, cz = out.waypoint.c_w_m
    assert cx == pytest.approx(px + 2.0, abs=1e-9)  # line 9: C_x = P_x + 2 (world x)
    ey, ez = eq1_by_hand(section(pts, px + 2.0), py, pz)  # lines 4-7, 10-11 (Eq. 1)
    assert cy == pytest.approx(ey, abs=1e-5) and cz == pytest.approx(ez, abs=1e-5)
    heading = math.atan2(ey - py, 2.0)  # line 12 (Eq. 2)
    assert out.waypoint.heading_rad == pytest.approx(heading, abs=1e-5)
    assert out.heading_change_rad == pytest.approx(wrap_pi(heading - yaw), abs=1e-5)  # line 13
    # the graph: the samples in the analysis window are the structural nodes (the whole
    # section at C_x among them); the centre is a node, the active one
    _, s_pos, s_cnt = nav.structure_nodes()
    d = np.linalg.norm(s_pos[:, None, :] - pts[None, :, :], axis=2)
    assert (d.min(axis=1) < 1e-4).all() and (s_cnt == 1).all()
    assert (d.min(axis=0)[np.abs(pts[:, 0] - cx) <= 1.0] < 1e-4).all()
    if yaw == 0.0:
        assert len(s_pos) == len(pts)
    g = nav.graph(0)
    active = next(n for n in g.nodes if n.node_id == g.active_id)
    assert active.pos_w_m == pytest.approx((cx, cy, cz))


def test_eq1_iterated_moves_toward_the_centre():
    """Repeated passes (move to (C_y, C_z), rescan) settle on the box's mean-of-means fixed point
    near the middle: y = 0 by symmetry."""
    pts = box_points(40.0, 70.0)
    pos = np.array([50.0, 3.0, 1.5])
    for k in range(12):
        nav = NavigatorCore(PAPER)
        out = step(nav, pts, VehiclePose(tuple(pos)), k)
        pos = np.array([50.0, *out.waypoint.c_w_m[1:]])
    assert abs(pos[1]) < 0.05


def test_merge_moves_a_node_to_the_count_weighted_mean():
    px = 50.0
    pose = VehiclePose((px, 1.0, 0.5))
    pts = box_points(px - 2.5, px + 12.5)
    nav = NavigatorCore(PAPER)
    step(nav, pts, pose, 0)
    shifted = pts.copy()
    shifted[:, 1] += 0.1  # every sample 0.1 m to the left: within the merge radius of its node
    step(nav, shifted, pose, 1)
    _, s_pos, s_cnt = nav.structure_nodes()
    assert len(s_pos) == len(pts) and (s_cnt == 2).all()  # counts add, no new node
    order = np.lexsort(s_pos.T[::-1])
    ref = pts[np.lexsort(pts.T[::-1])]
    assert np.allclose(s_pos[order], ref + np.array([0.0, 0.05, 0.0]), atol=1e-5)  # (a + b) / 2


def test_prune_outdated_behind_and_inconsistent_in_view_but_not_the_blind_cone():
    p = PAPER
    pts = box_points(40.0, 80.0)
    worker = np.array([[56.25, 2.25, 0.25], [56.25, 2.25, 0.75]])  # in view, 6 m ahead
    nav = NavigatorCore(p)
    pose = VehiclePose((50.0, 0.0, 0.5))
    step(nav, np.vstack([pts, worker]), pose, 0)
    roof_above = np.array([50.25, 0.25, 3.75])  # elevation ~85 deg: in the blind cone

    def has(q: np.ndarray) -> bool:
        return bool((np.linalg.norm(nav.structure_nodes()[1] - q, axis=1) < 1e-4).any())

    assert has(worker[0]) and has(roof_above)
    # the worker is gone; the scans no longer see the roof above the vehicle either
    blind = np.abs(pts[:, 0] - 50.25) < 0.3
    for k in range(1, p.prune_age_scans):
        step(nav, pts[~blind], pose, k)
        assert has(worker[0])  # not yet: "gradually"
    step(nav, pts[~blind], pose, p.prune_age_scans)
    assert not has(worker[0])  # inconsistent: in view, not re-observed for prune_age_scans
    assert has(roof_above)  # not in view: kept
    # outdated: once the vehicle has moved on, nodes behind the window are dropped
    step(nav, pts, VehiclePose((60.0, 0.0, 0.5)), 99)
    x = nav.structure_nodes()[1][:, 0]
    assert x.min() >= 60.0 + p.slab_near_m - p.slab_half_width_m


def test_junction_takes_the_path_closest_to_the_centre():
    px = 50.0
    pts = box_points(px - 2.5, px + 12.5, half_w=5.75, pillar=True)
    sect = section(pts, px + 2.0)
    for py in (3.0, -3.0):  # in the left / right path: that path's nodes only
        out = step(NavigatorCore(PAPER), pts, VehiclePose((px, py, 0.5)))
        assert out.status is NavStatus.OK and out.n_branches == 2
        lo, hi = (0.25, 5.75) if py > 0 else (-5.75, -0.25)
        mine = sect[(sect[:, 1] >= lo - V) & (sect[:, 1] <= hi + V)]
        ey, ez = eq1_by_hand(mine, py, 0.5)
        assert out.waypoint.c_w_m[1:] == pytest.approx((ey, ez), abs=1e-5)
        assert lo < ey < hi
    # in front of the pillar, the last centre (left) picks the path; sectors on its middle
    nav = NavigatorCore(PAPER)
    first = step(nav, pts, VehiclePose((px, 3.0, 0.5)), 0)
    out = step(nav, pts, VehiclePose((px, -0.1, 0.5)), 1)
    mine = sect[(sect[:, 1] >= 0.25 - V) & (sect[:, 1] <= 5.75 + V)]
    ey, ez = eq1_by_hand(mine, 3.0, 0.5)  # the path's middle, (0.25 + 5.75) / 2
    assert first.waypoint.c_w_m[1] > 0.25
    assert out.waypoint.c_w_m[1:] == pytest.approx((ey, ez), abs=1e-5)


def test_tunnel_length_stop_is_along_x_not_the_path_flown():
    pts = box_points(80.0, 120.0)
    nav = NavigatorCore(PAPER, SensorMount(), mission_length_m=100.0)  # T_l = 100 m along x
    first = step(nav, pts, VehiclePose((95.0, 3.0, 0.5)), 0)
    # zig-zag across the section: 12 m of path, no progress along x
    for k, y in enumerate((-3.0, 3.0, -3.0), start=1):
        out = step(nav, pts, VehiclePose((95.0, y, 0.5)), k)
        assert out.status is NavStatus.OK
    assert nav.travelled_m == pytest.approx(0.0)  # no forward progress either
    out = step(nav, pts, VehiclePose((99.9, 0.0, 0.5)), 5)
    assert out.status is NavStatus.OK  # P_x < T_l: go on
    stop = step(nav, pts, VehiclePose((100.0, 0.0, 0.5)), 6)
    assert stop.status is NavStatus.MISSION_COMPLETE and stop.waypoint.hold
    assert stop.waypoint.c_w_m == out.waypoint.c_w_m  # the last goal, held
    assert first.status is NavStatus.OK


def test_bad_scan_and_empty_section_hold_the_last_waypoint():
    nav = NavigatorCore(PAPER)
    pose = VehiclePose((50.0, 0.0, 0.5))
    good = step(nav, box_points(47.5, 62.5), pose, 0)
    bad = nav.step(NavigatorInput(1, np.full((10, 3), np.nan, np.float32), pose))
    assert bad.status is NavStatus.BAD_SCAN and bad.waypoint.hold
    assert bad.waypoint.c_w_m == good.waypoint.c_w_m
    # nothing at C_x: a scan of a tunnel that ended 1 m ahead (a portal), fresh core
    out = step(NavigatorCore(PAPER), box_points(40.0, 50.5), pose, 2)
    assert out.status is NavStatus.BAD_SCAN and "Eq. 1" in out.reason


# ------------------------------------------------------------------------------ profile, CLI


def test_paper_profile_runs_the_paper_method_with_the_papers_camera():
    from services.runtime.profile import load_profile
    from services.tools.mission_cli import PAPER_PROFILE

    prof = load_profile(PAPER_PROFILE, {"services.camera.enabled": True})  # off by default
    nav = prof.service("navigator").config
    assert nav.core.method is NavMethod.PAPER
    assert nav.core.lookahead_m == 2.0  # C_x = P_x + 2
    assert nav.core.heading.value == "toward_waypoint"  # Eq. 2
    assert nav.mission_length_m == 200.0  # T_l
    cam = prof.service("camera").config
    assert (cam.width, cam.height, cam.rate_hz, cam.hfov_deg) == (1280, 720, 10.0, 87.0)


def test_adit_mission_method_paper_selects_the_paper_profile():
    from services.tools.cli import build_parser
    from services.tools.mission_cli import (
        DEFAULT_PROFILE,
        PAPER_PROFILE,
        mission_overrides,
        profile_path,
    )

    def args(*argv: str):
        return build_parser().parse_args(["mission", *argv])

    assert profile_path(args()) == DEFAULT_PROFILE
    assert profile_path(args("--method", "adit")) == DEFAULT_PROFILE
    a = args("--method", "paper", "--length", "30")
    assert profile_path(a) == PAPER_PROFILE
    ov = mission_overrides(a, profile_path(a))
    assert ov["services.navigator.params.mission_length_m"] == 30.0  # T_l along x
    assert ov["world.length_m"] == 50.0  # the shortest world the builders make
    assert profile_path(args("--method", "paper", "--profile", "x.toml")) == Path("x.toml")
