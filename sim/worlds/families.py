"""Simulated worlds of the tunnel families (designs: :mod:`domain.families`), built **as built**
(:mod:`sim.worlds.asbuilt`) around their design, with the scene items inspectors meet.

Every world is a :class:`~sim.worlds.tunnel.Tunnel` whose ``design`` is exactly
:func:`domain.world.design_for` of its spec (nominal) and whose ``mesh`` is the built lining
plus scene items, all wound so that face normals point into the air space (the tunnel's faces
inward, an obstacle's outward):

* the lining: rings every :data:`RING_SPACING_M` along the design centreline, each design
  profile edge split to at most :data:`PERIMETER_SPACING_M` (so 0.5-2 m pockets are resolved);
* ``rail``: the overhead contact wire (a :data:`WIRE_SIZE_M` square conductor, about a 100-150
  mm² contact wire) at :data:`~domain.families.CATENARY_HEIGHT_M` above the rails, zig-zagging
  +-0.2 m over 25 m spans;
* ``box``: a parked van (5.0 x 2.0 x 2.2 m) on the right lane at 40 % of the length, and a
  hanging ventilation duct (1.0 m wide, 0.6 m deep, 0.3 m under the roof, 20 m long) on the left
  at 60 %;
* ``twin``: the second bore :data:`~domain.families.TWIN_SPACING_M` to the right and a 3.5 m x
  3.5 m arched cross passage between them at mid-length;
* ``mine_junction``: a side drift branching 60 deg to the left at mid-length, a quarter of the
  length long (at most 40 m); it and the main drift end blind (a capped face).

Junctions are made by removing each tube's faces that lie more than :data:`CLIP_MARGIN_M`
inside the other tube's design section, so the two surfaces overlap a little at the seam and no
ray leaks between them. Texture segments follow the ring stations; scene items and junction
worlds are textured as triangle soups (cylindrical ``u``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from domain.design import Centreline, ProfileTable, TunnelDesign, station_grid, sweep_mesh
from domain.families import (
    CATENARY_HEIGHT_M,
    CATENARY_SPAN_M,
    CATENARY_STAGGER_M,
    TWIN_SPACING_M,
    mine_drift_profile,
)
from domain.meshio import TriangleMesh
from domain.profiles import arched_profile
from domain.world import WorldKind, WorldSpec, design_for
from sim.worlds.asbuilt import (
    ROCK_TOLERANCES,
    AsBuilt,
    AsBuiltTolerances,
    Deformation,
    apply_as_built,
)
from sim.worlds.tunnel import Segment, Tunnel, _check_length, _segment_rings

__all__ = [
    "CLIP_MARGIN_M",
    "PERIMETER_SPACING_M",
    "RING_SPACING_M",
    "WIRE_SIZE_M",
    "as_built_world",
]

RING_SPACING_M = 0.5
"""Ring spacing of an as-built lining [m] (the design centreline's sample spacing)."""
PERIMETER_SPACING_M = 0.3
"""Largest vertex spacing around an as-built section [m]."""
WIRE_SIZE_M = 0.015
"""Side of the contact wire's square section [m]."""
CLIP_MARGIN_M = 0.15
"""How far inside another tube a face must lie to be cut away at a junction [m]."""


# ------------------------------------------------------------------------------ sections


def refined_sections(table: ProfileTable, stations: NDArray[np.float64], spacing: float
                     ) -> NDArray[np.float64]:
    """Design sections ``(K, M', 2)`` at ``stations``: every edge of the table's common vertex
    layout split into the same number of pieces at every station (at most ``spacing`` [m]
    long in the widest profile), so the shape and the area are the design's exactly."""
    profs = table.profiles
    if len({len(p) for p in profs}) != 1:
        raise ValueError("as-built sections need design profiles with one vertex layout")
    edge = np.max([np.linalg.norm(np.roll(p.points, -1, 0) - p.points, axis=1) for p in profs],
                  axis=0)
    n = np.maximum(1, np.ceil(edge / spacing - 1e-9).astype(int))
    idx = np.repeat(np.arange(len(n)), n)
    frac = np.concatenate([np.arange(k) / k for k in n])
    out = []
    for s in stations:
        p = table.at(float(s)).points
        q = np.roll(p, -1, axis=0)
        out.append(p[idx] + frac[:, None] * (q[idx] - p[idx]))
    return np.stack(out)


def _tube(design: TunnelDesign, tol: AsBuiltTolerances | None, seed: int, injected: tuple,
          bore: str, s_end: float | None = None, deformation: Deformation | None = None
          ) -> tuple[NDArray[np.float64], NDArray[np.float64], AsBuilt | None]:
    cl = design.centreline
    end = cl.end if s_end is None else s_end
    stations = cl.start + station_grid(end - cl.start, RING_SPACING_M)
    des = refined_sections(design.profiles, stations, PERIMETER_SPACING_M)
    if tol is None:
        return stations, des, None
    rec = apply_as_built(cl, stations, des, tol, seed, injected=injected, bore=bore,
                         deformation=deformation)
    return stations, rec.sections, rec


# ------------------------------------------------------------------------------ scene items


def _orient(verts: NDArray[np.float64], faces: NDArray[np.int64], toward: NDArray[np.float64],
            away: bool) -> NDArray[np.int64]:
    """Flip faces so their normals point toward (``away=False``) / away from points."""
    a, b, c = (verts[faces[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    d = np.einsum("ij,ij->i", n, (a + b + c) / 3.0 - toward)
    flip = (d < 0) if away else (d > 0)
    f = faces.copy()
    f[flip] = f[flip][:, [0, 2, 1]]
    return f


def box_mesh(centre: NDArray[np.float64], axes: NDArray[np.float64],
             half: tuple[float, float, float]) -> TriangleMesh:
    """A closed box ``(8 vertices, 12 faces)``, centre [m, world], ``axes (3, 3)`` columns its
    local x, y, z, ``half`` extents [m]; normals point out of the box."""
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                       float) * np.asarray(half)
    verts = centre + corners @ axes.T
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([t for q in quads for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))])
    return TriangleMesh(verts, _orient(verts, faces, centre, away=True))


def wire_mesh(cl: Centreline, stations: NDArray[np.float64], yz: NDArray[np.float64],
              size: float) -> TriangleMesh:
    """A thin square conductor along ``yz (K, 2)`` [m, section frame] at ``stations``; closed
    at both ends; normals point out of the wire."""
    h = size / 2.0
    square = np.array([[h, -h], [h, h], [-h, h], [-h, -h]])
    sec = yz[:, None, :] + square[None, :, :]
    mesh, _ = sweep_mesh(cl, stations, sec)
    axis = cl.section_to_world(stations, yz)
    verts = mesh.vertices
    k = len(stations)
    faces = mesh.faces
    caps = np.array([[0, 1, 2], [0, 2, 3]])
    ends = [caps, caps + (k - 1) * 5]
    faces = np.vstack([faces, *ends])
    ring = np.repeat(np.arange(k), 5)
    centre_of_face = axis[ring[faces[:, 0]]]
    return TriangleMesh(verts, _orient(verts, faces, centre_of_face, away=True))


def _cap(verts_ring: NDArray[np.float64], inside: NDArray[np.float64]) -> TriangleMesh:
    """A fan closing one ring ``(M, 3)`` (a blind end), normals toward ``inside``."""
    c = verts_ring.mean(axis=0)
    v = np.vstack([verts_ring, c])
    m = len(verts_ring)
    f = np.array([[m, j, (j + 1) % m] for j in range(m)])
    return TriangleMesh(v, _orient(v, f, inside, away=False))


def _merge(meshes: list[TriangleMesh]) -> tuple[TriangleMesh, list[tuple[int, int]]]:
    verts, faces, ranges, nv, nf = [], [], [], 0, 0
    for m in meshes:
        verts.append(m.vertices)
        faces.append(m.faces + nv)
        ranges.append((nf, nf + m.n_faces))
        nv += m.n_vertices
        nf += m.n_faces
    return TriangleMesh(np.vstack(verts), np.vstack(faces)), ranges


# ------------------------------------------------------------------------------ junctions


def _inside(points: NDArray[np.float64], design: TunnelDesign, s0: float, s1: float,
            margin: float) -> NDArray[np.bool_]:
    s, yz = design.centreline.world_to_section(points)
    ok = (s > s0) & (s < s1)
    out = np.zeros(len(points), dtype=bool)
    idx = np.flatnonzero(ok)
    if len(design.profiles) == 1:  # a constant section: one vectorised test
        out[idx] = design.profiles.profiles[0].signed_distance(yz[idx]) > margin
        return out
    for i in idx:
        out[i] = design.profile_at(float(s[i])).signed_distance(yz[i:i + 1])[0] > margin
    return out


def _clip(mesh: TriangleMesh, other: TunnelDesign, s0: float, s1: float,
          region: tuple[NDArray[np.float64], float]) -> TriangleMesh:
    """``mesh`` without the faces lying wholly inside ``other`` (between its stations s0, s1);
    only vertices within ``region`` (centre, radius) are tested."""
    centre, radius = region
    v = mesh.vertices
    near = np.linalg.norm(v - centre, axis=1) < radius
    inside = np.zeros(len(v), dtype=bool)
    if near.any():
        inside[near] = _inside(v[near], other, s0, s1, CLIP_MARGIN_M)
    keep = ~inside[mesh.faces].all(axis=1)
    return TriangleMesh(v, mesh.faces[keep])


def _straight_branch(origin: NDArray[np.float64], heading: float, pitch: float, length: float,
                     table: ProfileTable, name: str) -> TunnelDesign:
    s = station_grid(length, RING_SPACING_M)
    return TunnelDesign(Centreline.from_heading_pitch(s, np.full_like(s, heading),
                                                      np.full_like(s, pitch), origin), table, name)


# ------------------------------------------------------------------------------ worlds


def _deformation(spec: WorldSpec) -> Deformation | None:
    """The known convergence of the drone's bore since the as-built survey (``convergence_m``:
    springline chord, crown; for change-between-flights evaluation), ``None`` when zero."""
    h, v = spec.convergence_m
    return Deformation(horizontal_m=h, vertical_m=v) if (h or v) else None


def _tolerances(spec: WorldSpec, rock: bool) -> AsBuiltTolerances | None:
    if not spec.as_built:
        return None
    tol = ROCK_TOLERANCES if rock else AsBuiltTolerances()
    if spec.anomaly_density_per_100m >= 0:
        from dataclasses import replace
        tol = replace(tol, pocket_density_per_100m=spec.anomaly_density_per_100m)
    return tol


def _ring_tunnel(name: str, design: TunnelDesign, stations, sections, extras: list[tuple],
                 records: list[AsBuilt], material: str, seed: int, meta: dict,
                 segment_length: float) -> Tunnel:
    lining, ring_u = sweep_mesh(design.centreline, stations, sections)
    mesh, ranges = _merge([lining, *[e[1] for e in extras]])
    m = sections.shape[1]
    segs = []
    for k0, k1 in _segment_rings(len(stations), RING_SPACING_M, segment_length):
        faces = np.arange(2 * m * k0, 2 * m * k1, dtype=np.int64)
        segs.append(Segment(len(segs), float(stations[k0]), float(stations[k1]), faces))
    obstacles = []
    for (label, part, s0, s1), (f0, f1) in zip(extras, ranges[1:], strict=True):
        segs.append(Segment(len(segs), s0, s1, np.arange(f0, f1, dtype=np.int64)))
        lo, hi = part.bounds()
        obstacles.append({"kind": label, "station_min_m": round(s0, 3),
                          "station_max_m": round(s1, 3),
                          "bounds_min_w_m": np.round(lo, 4).tolist(),
                          "bounds_max_w_m": np.round(hi, 4).tolist()})
    meta = {**meta, "obstacles": obstacles}
    return Tunnel(name, design, mesh, tuple(segs), material, seed, stations, m + 1, ring_u, meta,
                  as_built=tuple(records))


def _soup_tunnel(name: str, design: TunnelDesign, parts: list[tuple[str, TriangleMesh]],
                 records: list[AsBuilt], material: str, seed: int, meta: dict,
                 segment_length: float) -> Tunnel:
    from sim.worlds.tunnel import station_segments

    mesh, ranges = _merge([p[1] for p in parts])
    meta = {**meta, "parts": {label: list(r) for (label, _), r in zip(parts, ranges,
                                                                         strict=True)}}
    segs = station_segments(design.centreline, mesh, segment_length)
    return Tunnel(name, design, mesh, segs, material, seed, metadata=meta,
                  as_built=tuple(records))


def as_built_world(spec: WorldSpec, *, segment_length: float = 20.0) -> Tunnel:
    """The simulated world of a built-in ``spec`` (highway or a family), as built unless
    ``spec.as_built`` is false (then the lining is the design sweep at the same resolution)."""
    _check_length(spec.length_m)
    design = design_for(spec)
    assert design is not None
    kind = spec.kind
    rock = kind is WorldKind.MINE_JUNCTION
    tol = _tolerances(spec, rock)
    name = kind.value
    material = "rock" if rock else ("shotcrete" if kind is WorldKind.HORSESHOE else "concrete")
    meta = {"kind": name, "grade": spec.grade, "curve_radius_m": spec.curve_radius_m or None,
            "curve_start_m": spec.curve_start_m, "s_curve": spec.s_curve,
            "as_built": spec.as_built,
            "design_area_m2": [round(float(a), 4) for a in design.profiles.areas()]}
    cl, length = design.centreline, design.length
    seed = spec.seed
    if kind in (WorldKind.HIGHWAY, WorldKind.METRO, WorldKind.HORSESHOE, WorldKind.RAIL,
                WorldKind.BOX):
        stations, sections, rec = _tube(design, tol, seed, spec.anomalies, "main",
                                        deformation=_deformation(spec))
        extras: list[tuple] = []
        if kind is WorldKind.RAIL:
            st = station_grid(length, 1.0)
            ph = (st / CATENARY_SPAN_M) % 2.0
            stagger = CATENARY_STAGGER_M * np.where(ph < 1.0, 2 * ph - 1.0, 3.0 - 2 * ph)
            path = np.column_stack([stagger, np.full_like(st, CATENARY_HEIGHT_M)])
            extras.append(("catenary_wire", wire_mesh(cl, st, path, WIRE_SIZE_M), 0.0, length))
            meta["catenary_height_m"] = CATENARY_HEIGHT_M
        if kind is WorldKind.BOX:
            s_v = 0.4 * length
            o, r = cl.frame(s_v)
            centre = cl.section_to_world(s_v, np.array([-2.5, 1.1]))
            extras.append(("parked_vehicle", box_mesh(centre, r, (2.5, 1.0, 1.1)),
                           s_v - 2.5, s_v + 2.5))
            s_d = 0.6 * length
            d_len = min(20.0, 0.1 * length)
            o, r = cl.frame(s_d + d_len / 2)
            roof = float(design.profiles.profiles[0].points[:, 1].max())
            centre = cl.section_to_world(s_d + d_len / 2, np.array([2.0, roof - 0.3 - 0.3]))
            extras.append(("hanging_duct", box_mesh(centre, r, (d_len / 2, 0.5, 0.3)),
                           s_d, s_d + d_len))
        records = [rec] if rec is not None else []
        return _ring_tunnel(name, design, stations, sections, extras, records, material, seed,
                            meta, segment_length)
    # -- tunnels with a junction
    table = design.profiles
    parts: list[tuple[str, TriangleMesh]] = []
    records = []
    stations, sections, rec = _tube(design, tol, seed, spec.anomalies, "main",
                                    deformation=_deformation(spec))
    main = sweep_mesh(cl, stations, sections)[0]
    records += [rec] if rec is not None else []
    mid = 0.5 * length
    o, r = cl.frame(mid)
    heading = math.atan2(r[1, 0], r[0, 0])
    pitch = math.asin(float(np.clip(r[2, 0], -1.0, 1.0)))
    if kind is WorldKind.TWIN:
        offs = cl.section_to_world(cl.stations, np.column_stack(
            [np.full(len(cl.stations), -TWIN_SPACING_M), np.zeros(len(cl.stations))]))
        bore_b = TunnelDesign(Centreline.from_points(offs), table, "bore_b")
        st_b, sec_b, rec_b = _tube(bore_b, tol, seed, (), "bore_b")
        other = sweep_mesh(bore_b.centreline, st_b, sec_b)[0]
        records += [rec_b] if rec_b is not None else []
        passage = _straight_branch(o, heading - math.pi / 2, 0.0, TWIN_SPACING_M,
                                   ProfileTable.constant(arched_profile(
                                       3.5, 2.0, 1.5, n_road=8, n_wall=6, n_arch=24)),
                                   "cross_passage")
        st_p, sec_p, rec_p = _tube(passage, tol, seed, (), "cross_passage")
        pmesh = sweep_mesh(passage.centreline, st_p, sec_p)[0]
        records += [rec_p] if rec_p is not None else []
        region_a = (o, 12.0)
        region_b = (passage.centreline.point(TWIN_SPACING_M), 12.0)
        main = _clip(main, passage, 0.0, TWIN_SPACING_M, region_a)
        other = _clip(other, passage, 0.0, TWIN_SPACING_M, region_b)
        pmesh = _clip(pmesh, design, 0.0, length, region_a)
        pmesh = _clip(pmesh, bore_b, 0.0, bore_b.length, region_b)
        parts = [("bore_a", main), ("bore_b", other), ("cross_passage", pmesh)]
        meta["bore_b_offset_m"] = -TWIN_SPACING_M
        meta["cross_passage_station_m"] = mid
        return _soup_tunnel(name, design, parts, records, material, seed, meta, segment_length)
    # mine drift with a side drift and blind ends
    b_len = min(40.0, 0.25 * length)
    branch = _straight_branch(o, heading + math.radians(60.0), pitch, b_len,
                              ProfileTable.constant(mine_drift_profile()), "side_drift")
    st_b, sec_b, rec_b = _tube(branch, tol, seed, (), "side_drift")
    bmesh = sweep_mesh(branch.centreline, st_b, sec_b)[0]
    records += [rec_b] if rec_b is not None else []
    region = (o, 12.0)
    main = _clip(main, branch, 0.0, b_len, region)
    bmesh = _clip(bmesh, design, 0.0, length, region)
    m1 = sections.shape[1] + 1
    end_ring = main.vertices[-m1:-1]
    cap_main = _cap(end_ring, design.axis_point(length - 2.0))
    b_ring = bmesh.vertices[-(sec_b.shape[1] + 1):-1]
    cap_branch = _cap(b_ring, branch.axis_point(b_len - 2.0))
    parts = [("main_drift", main), ("side_drift", bmesh), ("dead_end", cap_main),
             ("side_dead_end", cap_branch)]
    meta["junction_station_m"] = mid
    meta["side_drift_length_m"] = b_len
    meta["side_drift_angle_deg"] = 60.0
    return _soup_tunnel(name, design, parts, records, material, seed, meta, segment_length)
