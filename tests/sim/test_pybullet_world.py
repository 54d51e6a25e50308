"""Loading tunnels into PyBullet: static textured segment bodies, inward faces render."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from sim.pybullet_world import (
    MAX_SHAPE_FACES,
    PybulletTunnel,
    connect_direct,
    load_tunnel_into_pybullet,
)
from sim.worlds.tunnel import Tunnel, highway_tunnel, load_tunnel, mine_drift


@pytest.fixture(scope="module")
def client() -> Iterator[int]:
    cid = connect_direct()
    yield cid
    p.disconnect(cid)


@pytest.fixture(scope="module")
def highway() -> Tunnel:
    return highway_tunnel(60.0, segment_length=20.0)


@pytest.fixture(scope="module")
def loaded(
    client: int, highway: Tunnel, tmp_path_factory: pytest.TempPathFactory
) -> PybulletTunnel:
    cache = tmp_path_factory.mktemp("tex")
    return load_tunnel_into_pybullet(highway, client, cache_dir=cache, px_per_m=16.0)


def _render(client: int, eye, target, size=(160, 120)) -> np.ndarray:
    view = p.computeViewMatrix(list(eye), list(target), [0, 0, 1])
    proj = p.computeProjectionMatrixFOV(70, size[0] / size[1], 0.05, 200)
    w, h, rgb, _, _ = p.getCameraImage(
        size[0], size[1], view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=client
    )
    return np.asarray(rgb, np.uint8).reshape(h, w, 4)[..., :3]


def test_one_textured_static_body_per_segment(
    client: int, highway: Tunnel, loaded: PybulletTunnel
) -> None:
    assert len(loaded.body_ids) == len(highway.segments) == 3
    assert len(set(loaded.body_ids)) == 3
    assert all(t >= 0 for t in loaded.texture_ids) and len(loaded.texture_ids) == 3
    assert all(Path(t).is_file() for t in loaded.texture_paths)
    for b in loaded.body_ids:
        assert p.getDynamicsInfo(b, -1, physicsClientId=client)[0] == 0.0  # static
        shape = p.getCollisionShapeData(b, -1, physicsClientId=client)[0]
        assert shape[2] == p.GEOM_MESH


def test_rays_hit_the_lining(client: int, loaded: PybulletTunnel) -> None:
    ends = [[30, 0, 10], [30, 10, 1], [30, -10, 1], [30, 0, -5], [10, 0, 3]]
    hits = p.rayTestBatch([[30, 0, 1]] * 4 + [[30, 0, 3]], ends, physicsClientId=client)
    assert [h[0] in loaded.body_ids for h in hits] == [True] * 4 + [False]
    z_crown = hits[0][3][2]
    assert z_crown == pytest.approx(7.0, abs=1e-4)
    assert hits[1][3][1] == pytest.approx(6.0, abs=1e-4)
    assert hits[2][3][1] == pytest.approx(-6.0, abs=1e-4)
    assert hits[3][3][2] == pytest.approx(0.0, abs=1e-4)
    assert hits[4][0] == -1  # along the axis: nothing in the way


def test_inside_view_is_not_blank(client: int, loaded: PybulletTunnel) -> None:
    """Inward faces: a camera inside sees the textured lining (an outward mesh would be culled
    and leave the clear colour)."""
    img = _render(client, (5.0, 0.0, 3.5), (15.0, 0.0, 3.2))
    background = np.all(img >= 250, axis=2).mean()
    assert background < 0.05, background
    assert img.std() > 10.0
    look_back = _render(client, (55.0, 0.0, 3.5), (45.0, 0.0, 3.5))
    assert np.all(look_back >= 250, axis=2).mean() < 0.05


def test_outward_mesh_renders_blank(highway: Tunnel, tmp_path: Path) -> None:
    """Documents the trap: the same tunnel wound outward shows (almost) only background."""
    import dataclasses

    flipped = dataclasses.replace(highway, mesh=highway.mesh.flipped())
    cid = connect_direct()
    try:
        load_tunnel_into_pybullet(flipped, cid, px_per_m=4.0, cache_dir=tmp_path)
        img = _render(cid, (5.0, 0.0, 3.5), (15.0, 0.0, 3.2))
        assert np.all(img >= 250, axis=2).mean() > 0.9
    finally:
        p.disconnect(cid)


def test_mine_loads_without_textures() -> None:
    cid = connect_direct()
    try:
        t = mine_drift(seed=3)
        res = load_tunnel_into_pybullet(t, cid, textures=False)
        assert len(res.body_ids) == len(t.segments) and not res.texture_ids
        o = t.axis_point(100.0)
        up = (o + np.array([0.0, 0.0, 20.0])).tolist()
        hit = p.rayTestBatch([o.tolist()], [up], physicsClientId=cid)[0]
        assert hit[0] in res.body_ids
        res.remove()
        assert p.getNumBodies(physicsClientId=cid) == 0
    finally:
        p.disconnect(cid)


def test_oversized_segment_is_split_into_several_bodies() -> None:
    """PyBullet refuses mesh shapes over 131072 vertices; one 1 km segment (96000 faces) must
    still load, as several bodies."""
    cid = connect_direct()
    try:
        t = highway_tunnel(1000.0, segment_length=1000.0)
        assert len(t.segments) == 1 and t.mesh.n_faces > MAX_SHAPE_FACES
        res = load_tunnel_into_pybullet(t, cid, textures=False)
        assert len(res.segment_body_ids) == 1
        assert len(res.body_ids) == -(-t.mesh.n_faces // MAX_SHAPE_FACES) == 3
        hits = p.rayTestBatch(
            [[x, 0.0, 1.0] for x in (10.0, 500.0, 990.0)],
            [[x, 0.0, 20.0] for x in (10.0, 500.0, 990.0)],
            physicsClientId=cid,
        )
        assert [h[0] for h in hits] == res.body_ids
        assert all(h[3][2] == pytest.approx(7.0, abs=1e-6) for h in hits)
    finally:
        p.disconnect(cid)


def test_tunnel_loaded_from_files_renders(tmp_path: Path) -> None:
    """A tunnel read back from OBJ + profiles + centreline (triangle soup, cylindrical UVs)."""
    paths = mine_drift(seed=5).export(tmp_path, mesh_formats=("obj",))
    t = load_tunnel(paths["obj"], paths["profiles"], paths["centreline_csv"], material="rock")
    cid = connect_direct()
    try:
        res = load_tunnel_into_pybullet(t, cid, px_per_m=8.0, cache_dir=tmp_path / "tex")
        assert len(res.texture_ids) == len(t.segments) == len(res.body_ids)
        eye, target = t.axis_point(60.0), t.axis_point(66.0)
        img = _render(cid, eye, target)
        assert np.all(img >= 250, axis=2).mean() < 0.05
        assert img.std() > 10.0
    finally:
        p.disconnect(cid)
