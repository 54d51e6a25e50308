"""A tunnel from a bare mesh (no design files): UWB anchors on its own walls, the start pose
on its floor at its entrance, the exact distance to its surface, and design files that do or
do not fit a mesh (issue 10, "any tunnel from files")."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from domain.errors import MalformedWorldFileError
from domain.world import WorldKind, WorldSpec
from sim.nodes.uwb import UwbNodeConfig, survey_table
from sim.sensors.uwb import AnchorLayout, anchors_along_tunnel
from sim.worlds.bare import MeshProbe, closest_distance
from sim.worlds.spec import build_world
from sim.worlds.tunnel import load_tunnel
from tests.harness.bare_mesh import ORIGIN_W_M, egg_bore, egg_centreline, egg_section


@pytest.fixture(scope="module")
def egg(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return egg_bore(tmp_path_factory.mktemp("egg"), "ply")


def test_a_bare_mesh_axis_is_its_sections_area_centroid(egg: Path) -> None:
    from domain.profiles import Profile

    tunnel = load_tunnel(egg)
    truth = egg_centreline()
    s = np.linspace(1.0, 59.0, 30)
    axis = truth.section_to_world(s, np.broadcast_to(Profile(egg_section()).centroid, (30, 2)))
    _, yz = tunnel.centreline.world_to_section(axis)
    assert np.abs(yz).max() < 0.01  # the slices' surface centroids were 0.36 m off
    assert tunnel.length == pytest.approx(60.8, abs=0.5)  # entrance to exit
    assert tunnel.axis_point(0.0)[0] == pytest.approx(ORIGIN_W_M[0], abs=0.5)


def test_a_bare_mesh_export_labels_its_centreline_an_estimate(egg: Path, tmp_path: Path) -> None:
    import json

    from sim.worlds.tunnel import ESTIMATED_AXIS_SOURCE

    paths = load_tunnel(egg).export(tmp_path, mesh_formats=("ply",))
    assert "profiles" not in paths  # no design to export
    assert json.loads(paths["centreline_json"].read_text())["source"] == ESTIMATED_AXIS_SOURCE


def test_anchors_on_a_bare_mesh_stand_on_its_walls(egg: Path) -> None:
    # the regression: "tunnel 'egg_bore' has no design profile to place anchors on"
    tunnel = load_tunnel(egg)
    assert tunnel.profiles is None
    probe = MeshProbe(tunnel.mesh, tunnel.centreline)
    for height, first in ((2.5, 1), (5.5, -1)):
        anchors = anchors_along_tunnel(tunnel, AnchorLayout(height_m=height, first_side=first))
        assert len(anchors) == 3  # stations 10, 30, 50 of the ~60 m bore
        pos = np.array([a.position_w_m for a in anchors])
        # on the mesh's surface (the lining itself), not in the air or behind it
        assert np.all(closest_distance(tunnel.mesh, pos) < 0.01)
        for k, a in enumerate(anchors):
            assert a.side == (first if k % 2 == 0 else -first)
            assert np.sign(a.yz_m[0]) == a.side
            # the floor is level across the section: look down 2 m in from the wall
            _, r = tunnel.centreline.frame(a.station_m)
            floor = probe.below(a.position_w_m - 2.0 * a.side * r[:, 1], a.station_m)
            assert floor is not None
            assert a.position_w_m[2] - floor == pytest.approx(height, abs=0.02)


def test_uwb_node_config_of_a_bare_mesh_world_surveys_its_anchors(egg: Path) -> None:
    cfg = UwbNodeConfig(world=WorldSpec(kind=WorldKind.FILE, mesh_path=str(egg)),
                        extra_layouts=(AnchorLayout(height_m=5.5, first_side=-1),))
    table = survey_table(cfg)
    assert [a for a, _ in table] == ["A000", "A001", "A002", "B000", "B001", "B002"]
    assert all(all(math.isfinite(c) for c in p) for _, p in table)


def test_an_anchor_row_above_the_crown_names_the_tunnel_and_the_height(egg: Path) -> None:
    with pytest.raises(ValueError, match=r"egg_bore.*8 m above the floor.*no wall"):
        anchors_along_tunnel(load_tunnel(egg), AnchorLayout(height_m=8.0))


def test_the_physics_starts_on_the_bare_mesh_floor_at_its_entrance(egg: Path) -> None:
    from sim.physics_core import (
        PhysicsCore,
        PhysicsCoreConfig,
        StartPose,
        start_heading_rad,
        takeoff_point,
    )

    core = PhysicsCore(PhysicsCoreConfig(world=WorldSpec(kind=WorldKind.FILE,
                                                         mesh_path=str(egg))))
    p = core.start_pos_w
    # at the entrance (2 m in along the estimated centreline), on the floor, centred
    assert p[0] - ORIGIN_W_M[0] == pytest.approx(2.0, abs=0.6)
    assert p[1] == pytest.approx(ORIGIN_W_M[1], abs=0.3)
    hz = core.cfg.shape.half_extents[2]
    assert p[2] - hz == pytest.approx(ORIGIN_W_M[2] + 0.01 * (p[0] - ORIGIN_W_M[0]), abs=0.02)
    assert np.linalg.norm(p - np.array([2.0, 0.0, 0.0])) > 3.0  # not the profile's (2, 0, 0)
    # facing along the bore (straight for its first 10 m), not a fixed world yaw
    assert abs(core.start_yaw_rad) < 0.1
    assert core.start_yaw_rad == start_heading_rad(core.tunnel, StartPose())
    # the take-off point found on the mesh without PyBullet is the physics' start
    assert np.allclose(takeoff_point(core.tunnel, StartPose(), core.cfg.shape), p, atol=1e-3)


def test_closest_distance_is_the_distance_to_the_surface() -> None:
    tunnel = build_world(WorldSpec(kind=WorldKind.HIGHWAY, length_m=60.0, as_built=False))
    rng = np.random.default_rng(3)
    s = rng.uniform(5.0, 55.0, 200)
    yz = np.column_stack([rng.uniform(-5.0, 5.0, 200), rng.uniform(0.5, 6.0, 200)])
    prof = tunnel.profile_at(0.0)
    inside = prof.contains(yz)
    pts = tunnel.centreline.section_to_world(s[inside], yz[inside])
    want = prof.signed_distance(yz[inside])
    got = closest_distance(tunnel.mesh, pts)
    # straight design sweep: the 3D distance to the mesh is the 2D distance to the profile
    assert np.max(np.abs(got - want)) < 2e-3
    # not the distance to the nearest vertex (rings are 2 m apart)
    from scipy.spatial import cKDTree

    vert, _ = cKDTree(tunnel.mesh.vertices).query(pts)
    assert np.max(vert - got) > 0.3


@pytest.fixture(scope="module")
def rail_and_box(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("designs")
    for kind in (WorldKind.RAIL, WorldKind.BOX):
        build_world(WorldSpec(kind=kind, length_m=60.0)).export(out / kind.value,
                                                                mesh_formats=("ply",))
    return out


def test_a_mesh_with_its_own_design_files_loads(rail_and_box: Path) -> None:
    d = rail_and_box / "rail"
    tunnel = load_tunnel(d / "rail.ply", d / "rail_profiles.json", d / "rail_centreline.csv")
    assert tunnel.profiles is not None
    assert tunnel.profile_at(10.0).area == pytest.approx(28.0, rel=0.01)


def test_a_design_that_does_not_fit_the_mesh_names_the_file_and_the_misfit(
        rail_and_box: Path) -> None:
    d = rail_and_box
    box_profile = d / "box" / "box_profiles.json"
    with pytest.raises(MalformedWorldFileError) as err:
        load_tunnel(d / "rail" / "rail.ply", box_profile, d / "rail" / "rail_centreline.csv")
    assert err.value.path == box_profile
    msg = str(err.value)
    assert "does not fit the mesh" in msg and "rail.ply" in msg
    assert "median" in msg and "p95" in msg and "tolerance" in msg


def test_a_centreline_that_leaves_the_mesh_is_refused(rail_and_box: Path,
                                                      tmp_path: Path) -> None:
    d = rail_and_box / "rail"
    cl = tmp_path / "off_centreline.csv"
    # 12 m to the left of the bore, outside its 5.5 m width
    cl.write_text("".join(f"{x:.1f},12.0,0.0\n" for x in np.arange(0.0, 61.0, 5.0)))
    with pytest.raises(MalformedWorldFileError, match="leaves the mesh") as err:
        load_tunnel(d / "rail.ply", None, cl)
    assert err.value.path == cl
