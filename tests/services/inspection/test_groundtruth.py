"""Cloud-to-mesh ground-truth comparison (services.inspection.groundtruth)."""

from __future__ import annotations

import numpy as np
import pytest

from domain.meshio import TriangleMesh
from services.inspection.groundtruth import (
    MeshDistance,
    closest_point_on_triangles,
    compare_to_mesh,
    fscore,
    profile_distance,
    sample_mesh_surface,
    section_of_mesh,
    true_section_areas,
)
from sim.worlds.tunnel import highway_tunnel


@pytest.fixture(scope="module")
def tunnel():
    return highway_tunnel(50.0)


def _brute(points, tri):
    out = []
    for x in points:
        cp = closest_point_on_triangles(x, tri[:, 0], tri[:, 1], tri[:, 2])
        out.append(np.linalg.norm(cp - x, axis=1).min())
    return np.array(out)


def test_closest_point_regions_and_sampling_bound():
    rng = np.random.default_rng(0)
    a, b, c = rng.normal(size=(3, 400, 3))
    p = rng.normal(size=(400, 3)) * 2
    cp = closest_point_on_triangles(p, a, b, c)
    d = np.linalg.norm(cp - p, axis=1)
    # dense barycentric samples can only be farther
    u, v = np.meshgrid(np.linspace(0, 1, 61), np.linspace(0, 1, 61))
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    s = a[:, None] + u[None, :, None] * (b - a)[:, None] + v[None, :, None] * (c - a)[:, None]
    ds = np.linalg.norm(s - p[:, None], axis=2).min(axis=1)
    assert np.all(d <= ds + 1e-12)
    assert np.all(ds - d < 0.05 * (1 + np.linalg.norm(b - a, axis=1)))
    # exact cases: above the interior, beyond a vertex, beside an edge
    tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    q = np.array([[0.2, 0.2, 0.5], [2.0, -1.0, 0.0], [0.5, -1.0, 0.0], [1.0, 1.0, 0.0]])
    got = closest_point_on_triangles(q, *tri)
    np.testing.assert_allclose(got, [[0.2, 0.2, 0], [1, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0]])
    # a degenerate (collinear) triangle falls back to its edges
    deg = closest_point_on_triangles([0.5, 1.0, 0.0], [0, 0, 0], [1, 0, 0], [2, 0, 0])
    np.testing.assert_allclose(deg, [0.5, 0.0, 0.0])


def test_mesh_distance_is_exact(tunnel):
    m = tunnel.mesh
    rng = np.random.default_rng(1)
    q = sample_mesh_surface(m, 300, seed=2) + rng.normal(0, 0.3, (300, 3))
    q = np.vstack([q, [[25.0, 0.0, 3.0], [25.0, 30.0, 3.0], [-5.0, 0.0, 3.0]]])
    md = MeshDistance(m)
    d, f, cp = md.query(q)
    ref = _brute(q, m.vertices[m.faces])
    np.testing.assert_allclose(d, ref, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(cp - q, axis=1), d, atol=1e-9)
    tri = m.vertices[m.faces[f]]
    own = np.linalg.norm(closest_point_on_triangles(q, tri[:, 0], tri[:, 1], tri[:, 2]) - q, axis=1)
    np.testing.assert_allclose(own, d, atol=1e-9)  # face index is the true nearest face
    # the few-candidate start still certifies exactly
    np.testing.assert_allclose(md.distance(q, k=2), ref, atol=1e-9)


def test_signed_and_profile_distance(tunnel):
    cl = tunnel.centreline
    yz = np.array([[0.0, 7.1], [0.0, 6.9], [5.9, 1.0], [-6.05, 1.0], [0.0, -0.02]])
    pts = cl.section_to_world(np.full(len(yz), 20.3), yz)
    sd = MeshDistance(tunnel.mesh).signed_distance(pts)
    np.testing.assert_allclose(sd, [-0.1, 0.1, 0.1, -0.05, -0.02], atol=2e-3)  # + inside
    pd = profile_distance(pts, tunnel)
    np.testing.assert_allclose(pd, -sd, atol=2e-3)  # + outside = overbreak


def test_metrics_with_known_offset(tunnel):
    m = tunnel.mesh
    gt = sample_mesh_surface(m, 20_000, seed=3)
    md = MeshDistance(m)
    _, f, _ = md.query(gt)
    cloud = gt + 0.03 * m.face_normals()[f]  # 3 cm off the surface, inside
    r = compare_to_mesh(cloud, m, gt_points=gt)
    assert r.taus_m == (0.02, 0.05, 0.10)
    # (a few points pushed off one face near the floor/wall corner come closer to the other)
    np.testing.assert_allclose(r.accuracy, [0.0, 1.0, 1.0], atol=0.01)
    np.testing.assert_allclose(r.completeness, [0.0, 1.0, 1.0], atol=0.01)
    np.testing.assert_allclose(r.fscore, [0.0, 1.0, 1.0], atol=0.02)
    assert r.distance_stats["median"] == pytest.approx(0.03, abs=1e-6)
    assert r.distance_stats["p95"] == pytest.approx(0.03, abs=1e-3)
    d = r.to_dict()
    assert d["thresholds"]["5cm"]["fscore"] == 1.0


def test_metrics_noise_and_missing_half(tunnel):
    m = tunnel.mesh
    rng = np.random.default_rng(4)
    surf = sample_mesh_surface(m, 100_000, seed=5)
    _, f, _ = MeshDistance(m).query(surf)
    noisy = surf + rng.normal(0, 0.02, len(surf))[:, None] * m.face_normals()[f]
    half = noisy[surf[:, 0] < 25.0]
    outliers = np.column_stack(
        [rng.uniform(0, 25, 500), rng.uniform(-3, 3, 500), rng.uniform(1.5, 4.5, 500)]
    )  # ~2-4 m inside: far from GT
    cloud = np.vstack([half, outliers])
    r = compare_to_mesh(cloud, m, n_gt_samples=20_000, seed=6)
    frac_in = len(half) / len(cloud)
    # accuracy: normal noise sigma 2 cm -> 68.3 % / 98.8 % / 100 % of the surface points
    np.testing.assert_allclose(r.accuracy, np.array([0.683, 0.988, 1.0]) * frac_in, atol=0.015)
    assert r.fscore[2] == pytest.approx(fscore(r.accuracy[2], r.completeness[2]))
    assert r.distance_stats["median"] == pytest.approx(0.0135, abs=0.002)
    # restricting the GT to the surveyed faces restores completeness
    faces = np.flatnonzero(m.face_centroids()[:, 0] < 25.0)
    r2 = compare_to_mesh(cloud, m, gt_faces=faces, n_gt_samples=20_000)
    assert r2.completeness[2] > 0.75  # ~60 points/m²: ~12 cm spacing limits it at 10 cm
    # ... and over the whole tunnel only half of it is measured
    np.testing.assert_allclose(r.completeness, 0.5 * r2.completeness, atol=0.02)


def test_fscore_and_errors():
    assert fscore(0.0, 0.0) == 0.0
    assert fscore(1.0, 0.5) == pytest.approx(2 / 3)
    with pytest.raises(ValueError):
        MeshDistance(TriangleMesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int64)))
    empty = compare_to_mesh(np.zeros((0, 3)), highway_tunnel(50.0).mesh, n_gt_samples=100)
    assert empty.n_points == 0 and np.all(empty.completeness == 0)


def test_true_section_area_of_the_as_built_mesh() -> None:
    """The as-built mesh cut in the design's section planes: at a ring station the cut is the
    ring's built section (exported by the world), between rings it lies between them; the
    design sweep gives the design area; a curved, graded alignment too."""
    from domain.profiles import DESIGN_AREA_M2, polygon_area
    from domain.world import WorldKind, WorldSpec
    from sim.worlds.spec import build_world

    world = build_world(WorldSpec(kind=WorldKind.HIGHWAY, length_m=60.0, seed=3))
    ab = world.as_built[0]
    for s, sec in list(zip(ab.stations, ab.sections, strict=True))[10:14]:
        a = true_section_areas(world.mesh, world.centreline, [s], n_planes=1)[0]
        assert a == pytest.approx(polygon_area(sec), abs=1e-6)
    areas = true_section_areas(world.mesh, world.centreline, np.arange(5.0, 56.0, 5.0))
    dev = 100 * (areas / DESIGN_AREA_M2 - 1)
    assert np.all(np.abs(dev) < 5.0) and np.ptp(dev) > 0.2  # as built: not the design
    loops = section_of_mesh(world.mesh, world.centreline, 20.0)
    assert len(loops) == 1 and loops[0].shape[1] == 2
    design = highway_tunnel(60.0, curve_radius=150.0, curve_start=10.0, grade=0.03)
    a = true_section_areas(design.mesh, design.centreline, [5.0, 30.0, 50.0])
    np.testing.assert_allclose(a, DESIGN_AREA_M2, atol=0.01)
    # beyond the mesh there is nothing to cut
    assert np.isnan(true_section_areas(design.mesh, design.centreline, [200.0])[0])
