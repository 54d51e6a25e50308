"""Tunnel worlds for the simulator: a domain design (:class:`~domain.design.TunnelDesign`:
centreline + design profiles) and the inward-facing swept or loaded mesh built from it.

Frames, stations and the section frame are the design's (see :mod:`domain.design`): world ``x``
along the tunnel axis, ``y`` left, ``z`` up; a profile point ``(y, z)`` at station ``s`` is
``P(s) + y L(s) + z U(s)``, profiles have their origin at the road centre on the centreline, and
the section centroid is the *axis* (:meth:`Tunnel.axis_point`).

The swept mesh (:func:`sweep_mesh`) is wound **inward**: every face normal points into the tube
(needed by PyBullet's renderer, whose camera is inside). Its vertices are arranged in rings of
``M + 1`` vertices (profile vertex 0 repeated as the texture seam). Simulated worlds are
[:data:`MIN_LENGTH_M`, :data:`MAX_LENGTH_M`] long (the mesh and its texture budget); designs
have no such limit.

The built-in parametric highway design lives in the domain (:func:`domain.design.highway_design`);
the mine drift's irregular rock is a simulator world only (:func:`mine_drift`: its per-ring
sections describe the as-built rock, not a design anyone surveyed).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from domain.design import (
    Centreline,
    ProfileTable,
    TunnelDesign,
    highway_design,
    read_centreline_file,
    read_profile_file,
    station_grid,
    sweep_mesh,
    write_design,
)
from domain.errors import MalformedWorldFileError
from domain.meshio import TriangleMesh, read_mesh, write_obj, write_ply
from domain.profiles import Profile, arched_profile_points
from sim.worlds.texture import cylindrical_uv, swept_uv

MIN_LENGTH_M = 50.0
"""Shortest tunnel accepted [m]."""
MAX_LENGTH_M = 3000.0
"""Longest tunnel accepted [m] (the paper's highway tunnel is ~3.0 km)."""
ESTIMATED_AXIS_SOURCE = ("estimated from the mesh by the simulator (sim.worlds.bare.mesh_axis: "
                         "cross-section area centroids): the as-built axis, NOT a design")
"""The ``"source"`` of an exported bare mesh's centreline JSON."""

__all__ = [
    "ESTIMATED_AXIS_SOURCE",
    "MAX_LENGTH_M",
    "MIN_LENGTH_M",
    "Centreline",
    "ProfileTable",
    "Segment",
    "Tunnel",
    "TunnelDesign",
    "estimate_centreline",
    "export_ground_truth",
    "highway_tunnel",
    "load_tunnel",
    "mine_drift",
    "read_centreline_file",
    "read_profile_file",
    "sweep_mesh",
]


# ------------------------------------------------------------------------------ tunnel


@dataclass(frozen=True)
class Segment:
    """A run of the tunnel mesh textured as one piece: stations ``[s0, s1]`` [m] and the
    indices ``faces (F_i,)`` of its triangles in :attr:`Tunnel.mesh`."""

    index: int
    s0: float
    s1: float
    faces: NDArray[np.int64]

    @property
    def length(self) -> float:
        return self.s1 - self.s0


@dataclass(eq=False)
class Tunnel:
    """A simulated tunnel world: its design (centreline + design profiles), the inward-wound
    mesh, texture segments.

    ``ring_stations``/``ring_size``/``ring_u`` are set for swept meshes (vertex ``j`` of ring
    ``k`` is ``k * ring_size + j``; ``ring_u (K, ring_size)`` is its perimeter fraction, the
    texture ``u``). ``material`` names the texture family (``concrete``, ``shotcrete``,
    ``rock``); ``seed`` is the default texture seed. Length is validated to
    [:data:`MIN_LENGTH_M`, :data:`MAX_LENGTH_M`] (the design itself has no limit).

    A swept mesh may carry scene items (a contact wire, a parked vehicle, a duct) after its
    ring faces, each in its own segment (``metadata["obstacles"]``). ``design`` is always the
    nominal design; the mesh is the **as built** surface when :attr:`as_built` is non-empty.
    """

    name: str
    design: TunnelDesign
    mesh: TriangleMesh
    segments: tuple[Segment, ...]
    material: str = "concrete"
    seed: int = 0
    ring_stations: NDArray[np.float64] | None = None
    ring_size: int | None = None
    ring_u: NDArray[np.float64] | None = None
    metadata: dict = field(default_factory=dict)
    as_built: tuple = ()
    """The as-built records (:class:`sim.worlds.asbuilt.AsBuilt`, one per swept tube) when the
    mesh deviates from the design; empty when the mesh is the design (or a loaded mesh)."""

    def __post_init__(self) -> None:
        length = self.design.length
        if not (MIN_LENGTH_M - 1e-6 <= length <= MAX_LENGTH_M + 1e-6):
            raise ValueError(
                f"tunnel length {length:.2f} m outside [{MIN_LENGTH_M}, {MAX_LENGTH_M}] m"
            )
        self.segments = tuple(self.segments)

    @property
    def centreline(self) -> Centreline:
        """The design's centreline."""
        return self.design.centreline

    @property
    def profiles(self) -> ProfileTable | None:
        """The design profiles (``None`` for a bare mesh)."""
        return self.design.profiles

    @property
    def length(self) -> float:
        """Centreline length [m]."""
        return self.design.length

    @property
    def is_swept(self) -> bool:
        return self.ring_stations is not None

    def profile_at(self, s: float) -> Profile | None:
        """Design profile at station ``s`` [m] (``None`` when the tunnel has none)."""
        return self.design.profile_at(s)

    def axis_point(self, s: ArrayLike) -> NDArray[np.float64]:
        """World point(s) ``(..., 3)`` of the section centroid at station(s) ``s`` — the
        geometric tunnel axis; equals the centreline when no design profile is known."""
        return self.design.axis_point(s)

    @property
    def texture_perimeter(self) -> float:
        """Nominal perimeter [m] for the texture's ``u`` scale: the mean design perimeter, or
        2 pi x the median vertex distance from the centreline without a design profile."""
        if self.profiles is not None:
            return float(np.mean([p.perimeter for p in self.profiles.profiles]))
        _, yz = self.centreline.world_to_section(
            self.mesh.vertices[:: max(1, self.mesh.n_vertices // 5000)]
        )
        return float(2 * np.pi * np.median(np.linalg.norm(yz - np.median(yz, axis=0), axis=1)))

    @property
    def floor_fraction(self) -> float:
        """Fraction of the perimeter, centred on ``u = 0``, that is floor (road) [0, 1]: the
        low, upward-facing edges of the first design profile (0 without one)."""
        if self.profiles is None:
            return 0.0
        prof = self.profiles.profiles[0]
        p = prof.points
        q = np.roll(p, -1, axis=0)
        low = np.maximum(p[:, 1], q[:, 1]) < p[:, 1].min() + 0.3
        floor = low & (prof.inward_normals()[:, 1] > 0.9)  # low edges facing up
        lengths = np.linalg.norm(q - p, axis=1)
        return float(lengths[floor].sum() / lengths.sum())

    def segment_mesh(self, index: int) -> TriangleMesh:
        """Mesh of segment ``index`` with local texture coordinates ``uv`` in ``[0, 1]``:
        ``u`` around the perimeter (0 at the floor seam), ``v = (s - s0) / (s1 - s0)``.

        Swept meshes keep shared vertices (seam duplicated per ring). Other meshes become a
        triangle soup with cylindrical ``u`` (seam-straddling faces get ``u > 1``; renderers
        wrap it).
        """
        seg = self.segments[index]
        if self.is_swept and seg.faces[0] < self.n_ring_faces:
            rs, m1 = self.ring_stations, self.ring_size
            m = m1 - 1
            k0 = int(seg.faces[0] // (2 * m))
            k1 = int(seg.faces[-1] // (2 * m)) + 1
            v0, v1 = k0 * m1, (k1 + 1) * m1
            verts = self.mesh.vertices[v0:v1]
            faces = self.mesh.faces[seg.faces] - v0
            uv = swept_uv(self.ring_u[k0 : k1 + 1], rs[k0 : k1 + 1], seg.s0, seg.s1)
            return TriangleMesh(verts, faces, uv)
        f = self.mesh.faces[seg.faces]
        verts = self.mesh.vertices[f.ravel()]
        s, yz = self.centreline.world_to_section(verts)
        c = self.profiles.centroid_at(s) if self.profiles is not None else np.zeros_like(yz)
        faces = np.arange(len(verts), dtype=np.int64).reshape(-1, 3)
        return TriangleMesh(verts, faces, cylindrical_uv(yz, c, s, seg.s0, seg.s1))

    @property
    def n_ring_faces(self) -> int:
        """Number of ring (lining) faces of a swept mesh; faces after them are scene items."""
        if not self.is_swept:
            return 0
        return 2 * (self.ring_size - 1) * (len(self.ring_stations) - 1)

    def export(self, directory: str | Path, **kw) -> dict[str, Path]:
        """Shortcut for :func:`export_ground_truth`."""
        return export_ground_truth(self, directory, **kw)


# ------------------------------------------------------------------------------ sweeping


def _segment_rings(n_rings: int, spacing: float, segment_length: float) -> list[tuple[int, int]]:
    per = max(1, round(segment_length / spacing))
    bounds = [*range(0, n_rings - 1, per), n_rings - 1]
    if len(bounds) > 2 and bounds[-1] - bounds[-2] < per / 2:
        bounds.pop(-2)  # merge a short tail into the previous segment
    return list(itertools.pairwise(bounds))


def _swept_tunnel(
    name: str,
    centreline: Centreline,
    stations: NDArray[np.float64],
    sections: NDArray[np.float64],
    profiles: ProfileTable,
    spacing: float,
    segment_length: float,
    material: str,
    seed: int,
    metadata: dict,
) -> Tunnel:
    mesh, ring_u = sweep_mesh(centreline, stations, sections)
    m = sections.shape[1]
    segs = []
    for i, (k0, k1) in enumerate(_segment_rings(len(stations), spacing, segment_length)):
        faces = np.arange(2 * m * k0, 2 * m * k1, dtype=np.int64)
        segs.append(Segment(i, float(stations[k0]), float(stations[k1]), faces))
    return Tunnel(
        name,
        TunnelDesign(centreline, profiles, name),
        mesh,
        tuple(segs),
        material,
        seed,
        stations,
        m + 1,
        ring_u,
        metadata,
    )


def _check_length(length: float) -> None:
    if not (MIN_LENGTH_M <= length <= MAX_LENGTH_M):
        raise ValueError(f"tunnel length {length} m outside [{MIN_LENGTH_M}, {MAX_LENGTH_M}] m")


# ------------------------------------------------------------------------------ highway


def highway_tunnel(
    length: float = 3000.0,
    *,
    profile: Profile | None = None,
    curve_radius: float | None = None,
    curve_start: float = 0.0,
    curve_end: float | None = None,
    grade: float = 0.0,
    ring_spacing: float = 2.0,
    segment_length: float = 20.0,
    name: str = "highway",
    material: str = "concrete",
    seed: int = 0,
) -> Tunnel:
    """Constant-section road tunnel (default: the 70.72 m² :func:`highway_profile`).

    ``length`` [m] in [50, 3000]. Alignment: straight, or with a constant-radius horizontal
    curve of signed ``curve_radius`` [m] (positive turns left, ``|R| >= 2 x width``) between
    stations ``curve_start`` and ``curve_end`` (default: the end) [m], and a constant ``grade``
    (rise over horizontal run, ``|grade| <= 0.15``). Rings every ``ring_spacing`` [m] (chord
    error ``spacing² / 8R``), texture segments of about ``segment_length`` [m].
    """
    _check_length(length)
    design = highway_design(length, profile=profile, curve_radius=curve_radius,
                            curve_start=curve_start, curve_end=curve_end, grade=grade,
                            ring_spacing=ring_spacing, name=name)
    prof = design.profiles.profiles[0]
    c1 = length if curve_end is None else float(curve_end)
    rings = station_grid(length, ring_spacing)
    cl = design.centreline
    sections = np.broadcast_to(prof.points, (len(rings), *prof.points.shape))
    meta = {
        "kind": "highway",
        "grade": grade,
        "curve_radius_m": curve_radius,
        "curve_start_m": curve_start if curve_radius else None,
        "curve_end_m": c1 if curve_radius else None,
        "design_area_m2": prof.area,
    }
    return _swept_tunnel(
        name,
        cl,
        rings,
        np.asarray(sections),
        design.profiles,
        rings[1] - rings[0],
        segment_length,
        material,
        seed,
        meta,
    )


# ------------------------------------------------------------------------------ mine drift


def _smooth_1d(
    rng: np.random.Generator, s: NDArray[np.float64], wavelengths: tuple[float, float], n: int = 8
) -> NDArray[np.float64]:
    """Smooth random function of ``s`` normalised to [-1, 1] (random Fourier series)."""
    lam = rng.uniform(*wavelengths, size=n)
    amp = lam / lam.max() * rng.uniform(0.5, 1.0, size=n)
    ph = rng.uniform(0, 2 * np.pi, size=n)
    f = (amp[None, :] * np.sin(2 * np.pi * s[:, None] / lam[None, :] + ph[None, :])).sum(axis=1)
    return f / max(np.abs(f).max(), 1e-12)


def _smoothstep(x: NDArray[np.float64]) -> NDArray[np.float64]:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def mine_drift(
    seed: int = 0,
    length: float = 250.0,
    *,
    ring_spacing: float = 0.5,
    segment_length: float = 10.0,
    width_range: tuple[float, float] = (4.0, 6.0),
    height_range: tuple[float, float] = (4.0, 5.0),
    roughness: float = 0.12,
    n_bends: int = 3,
    max_grade: float = 0.08,
    name: str = "mine_drift",
    material: str = "rock",
) -> Tunnel:
    """Irregular mine drift (after the paper's ~250 m Edgar mine excerpt), reproducible by seed.

    Nominal section: D-shaped (flat floor, walls to ~55 % of the height, semi-elliptical back)
    with width and height varying smoothly along the drift within ``width_range`` and
    ``height_range`` [m]. Rock walls: every section vertex is displaced along its normal by a
    smooth random field of ``roughness`` [m] standard deviation (a quarter of it on the floor),
    periodic around the section. Alignment: ``n_bends`` smooth bends of 20-50 deg over 20-40 m
    (radius >= ~15 m), alternating left/right, plus a slow wander, and smooth grade changes up
    to ``max_grade``. The per-ring (perturbed) sections are the design profiles. Length [m] in
    [50, 3000].
    """
    _check_length(length)
    rng = np.random.default_rng(seed)
    rings = station_grid(length, ring_spacing)
    fine = rings
    # Heading: bends + wander, zero at the entrance.
    psi = np.zeros_like(fine)
    zone = length / max(n_bends, 1)
    sign = rng.choice([-1.0, 1.0])
    for i in range(n_bends):
        lb = rng.uniform(20.0, 40.0)
        c = (
            rng.uniform(i * zone + lb / 2 + 10.0, (i + 1) * zone - lb / 2)
            if zone > lb + 10
            else (i + 0.5) * zone
        )
        ang = np.deg2rad(rng.uniform(20.0, 50.0)) * sign
        sign = -sign  # alternate: the drift winds but keeps heading roughly +x
        psi += ang * _smoothstep((fine - c) / lb + 0.5)
    psi += np.deg2rad(3.0) * _smooth_1d(rng, fine, (40.0, 120.0))
    psi -= psi[0]
    theta = np.arctan(max_grade) * _smooth_1d(rng, fine, (60.0, 200.0))
    theta *= _smoothstep(fine / 15.0)  # level at the portal
    cl = Centreline.from_heading_pitch(fine, psi, theta)
    # Section dimensions.
    w_mid, w_half = np.mean(width_range), 0.5 * np.ptp(width_range)
    h_mid, h_half = np.mean(height_range), 0.5 * np.ptp(height_range)
    width = w_mid + 0.9 * w_half * _smooth_1d(rng, rings, (15.0, 60.0))
    height = h_mid + 0.9 * h_half * _smooth_1d(rng, rings, (15.0, 60.0))
    wall_frac = 0.55 + 0.05 * _smooth_1d(rng, rings, (20.0, 80.0))
    n_road, n_wall, n_arch = 12, 6, 48
    base = np.stack(
        [
            arched_profile_points(
                w, f * h, (1 - f) * h, n_road=n_road, n_wall=n_wall, n_arch=n_arch
            )
            for w, h, f in zip(width, height, wall_frac, strict=True)
        ]
    )
    # Outward vertex normals of each base section (average of adjacent edge normals).
    e_next = np.roll(base, -1, axis=1) - base
    e_prev = base - np.roll(base, 1, axis=1)

    def _out(e: NDArray[np.float64]) -> NDArray[np.float64]:
        n = np.stack([e[..., 1], -e[..., 0]], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    normal = _out(e_next) + _out(e_prev)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    # Smooth random roughness field, periodic around the section.
    m = base.shape[1]
    u = np.arange(m) / m
    nw = 48
    lam = rng.uniform(1.5, 25.0, size=nw)
    mu = rng.integers(-10, 11, size=nw)
    amp = (lam / 25.0) ** 0.8 * rng.uniform(0.5, 1.0, size=nw)
    ph = rng.uniform(0, 2 * np.pi, size=nw)
    arg = 2 * np.pi * (rings[:, None, None] / lam + mu * u[None, :, None]) + ph
    delta = (amp * np.cos(arg)).sum(axis=2)
    delta *= roughness / max(delta.std(), 1e-12)
    floor_w = 0.25 + 0.75 * _smoothstep(base[..., 1] / 0.6)
    sections = base + (delta * floor_w)[..., None] * normal
    sections[:, :, 1] -= sections[:, :1, 1]  # road centre stays on the centreline (z = 0)
    profs = tuple(Profile(sec, "mine_drift") for sec in sections)
    table = ProfileTable(rings, profs)
    meta = {
        "kind": "mine_drift",
        "seed": seed,
        "roughness_m": roughness,
        "nominal_width_m": width.tolist(),
        "nominal_height_m": height.tolist(),
    }
    return _swept_tunnel(
        name, cl, rings, sections, table, rings[1] - rings[0], segment_length, material, seed, meta
    )


# ------------------------------------------------------------------------------ export


def export_ground_truth(
    tunnel: Tunnel,
    directory: str | Path,
    *,
    mesh_formats: Sequence[str] = ("obj", "ply"),
    ply_binary: bool = True,
) -> dict[str, Path]:
    """Write the tunnel's ground truth to ``directory``; returns ``{kind: path}``.

    * ``<name>.obj`` / ``<name>.ply``: the world-frame mesh [m] (inward winding).
    * ``<name>_profiles.json``: design profiles with stations (:meth:`ProfileTable.to_dict`).
    * ``<name>_centreline.csv``: ``station_m, x, y, z, heading_rad, pitch_rad, axis_x,
      axis_y, axis_z`` (``axis`` = section centroid) and ``<name>_centreline.json`` (same data).

    The profiles and centreline files are the **design** (what the onboard stack is given); the
    mesh is what the simulator renders. A bare mesh has no design: its centreline files are the
    simulator's estimate of the mesh's axis (:func:`sim.worlds.bare.mesh_axis`), and the JSON
    says so (``"source"``: :data:`ESTIMATED_AXIS_SOURCE`). When the tunnel is built with
    as-built deviation (:attr:`Tunnel.as_built`) the as-built truth is written beside them
    (:func:`sim.worlds.asbuilt.write_as_built`): ``<name>_as_built_centreline.csv``,
    ``<name>_as_built_sections.json``, ``<name>_anomalies.json`` / ``.csv`` and
    ``<name>_as_built.json`` (model, tolerances, statistics, scene obstacles).
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for fmt in mesh_formats:
        fmt = fmt.lower()
        if fmt == "obj":
            paths["obj"] = write_obj(tunnel.mesh, out / f"{tunnel.name}.obj")
        elif fmt == "ply":
            paths["ply"] = write_ply(tunnel.mesh, out / f"{tunnel.name}.ply", binary=ply_binary)
        else:
            raise ValueError(f"unknown mesh format {fmt!r}")
    paths.update(write_design(tunnel.design, out, tunnel.name))
    if tunnel.metadata.get("kind") == "loaded" and not tunnel.metadata.get("centreline_path"):
        # a bare mesh: the line is the simulator's estimate of the mesh's axis, say so in it
        import json

        p = paths["centreline_json"]
        d = json.loads(p.read_text())
        d["source"] = ESTIMATED_AXIS_SOURCE
        p.write_text(json.dumps(d))
    if tunnel.as_built:
        from sim.worlds.asbuilt import write_as_built

        extra = {"obstacles": tunnel.metadata.get("obstacles", []),
                 "metadata": {k: v for k, v in tunnel.metadata.items() if k != "obstacles"}}
        paths.update(write_as_built(list(tunnel.as_built), out, tunnel.name, extra))
    return paths


# ------------------------------------------------------------------------------ loading


def _segments_by_station(cl: Centreline, s: NDArray[np.float64], segment_length: float
                         ) -> tuple[Segment, ...]:
    n_seg = max(1, int(np.ceil(cl.length / segment_length - 1e-9)))
    edges = np.linspace(cl.start, cl.end, n_seg + 1)
    which = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, n_seg - 1)
    order = np.argsort(which, kind="stable")
    counts = np.bincount(which, minlength=n_seg)
    segs = []
    start = 0
    for i in range(n_seg):
        if counts[i]:
            faces = order[start : start + counts[i]].astype(np.int64)
            segs.append(Segment(len(segs), float(edges[i]), float(edges[i + 1]), faces))
        start += counts[i]
    return tuple(segs)


def station_segments(cl: Centreline, mesh: TriangleMesh, segment_length: float
                     ) -> tuple[Segment, ...]:
    """Texture segments of about ``segment_length`` [m] grouping ``mesh``'s faces by the
    station of their centroid on ``cl``."""
    s, _ = cl.world_to_section(mesh.face_centroids())
    return _segments_by_station(cl, s, segment_length)


def estimate_centreline(
    mesh: TriangleMesh, profiles: ProfileTable | None = None, spacing: float = 5.0
) -> Centreline:
    """Estimate a centreline for a mostly straight tunnel mesh.

    Slices area-weighted face centroids every ``spacing`` [m] along the main horizontal
    direction (PCA) and takes each slice's surface centroid; the ends extend to the mesh
    extremes. With a design profile the line is moved from the profile's boundary centroid to
    the road centre (the centreline convention); without one it stays at the surface centroid,
    which then serves as the axis.
    """
    c = mesh.face_centroids()
    w = mesh.face_areas()
    mean = np.average(c, axis=0, weights=w)
    xy = c[:, :2] - mean[:2]
    cov = (xy * w[:, None]).T @ xy
    _, evecs = np.linalg.eigh(cov)
    d = evecs[:, -1]
    if d[0] < 0:
        d = -d
    t = xy @ d
    tv = (mesh.vertices[:, :2] - mean[:2]) @ d
    lo, hi = tv.min(), tv.max()
    n = max(2, int(np.ceil((hi - lo) / spacing)))
    edges = np.linspace(lo, hi, n + 1)
    idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, n - 1)
    pts = []
    for i in range(n):
        sel = idx == i
        if w[sel].sum() > 0:
            pts.append(np.average(c[sel], axis=0, weights=w[sel]))
    pts = np.asarray(pts)
    if len(pts) < 2:
        raise ValueError("mesh too small to estimate a centreline")
    # Extend the ends to the mesh extremes along the main direction.
    d3 = np.array([d[0], d[1], 0.0])
    t_pts = (pts[:, :2] - mean[:2]) @ d
    first = pts[0] + (lo - t_pts[0]) * d3
    last = pts[-1] + (hi - t_pts[-1]) * d3
    pts = np.vstack([first, pts, last])
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
    cl = Centreline.from_points(pts[keep])
    if profiles is not None:
        cen = np.array([profiles.at(s).boundary_centroid for s in cl.stations])
        _, r = cl.frame(cl.stations)
        lowered = cl.points - cen[:, 0:1] * r[:, :, 1] - cen[:, 1:2] * r[:, :, 2]
        cl = Centreline.from_points(lowered)
    return cl


def load_tunnel(
    mesh_path: str | Path,
    profile_path: str | Path | None = None,
    centreline_path: str | Path | None = None,
    *,
    name: str | None = None,
    segment_length: float = 10.0,
    material: str = "concrete",
    seed: int = 0,
    fix_winding: bool = True,
    check_design: bool = True,
) -> Tunnel:
    """Load any tunnel from files: an OBJ/PLY triangle mesh [m, world frame], an optional design
    profile (:func:`read_profile_file`) and an optional centreline (:func:`read_centreline_file`;
    estimated from the mesh when absent, see :func:`estimate_centreline`; a bare mesh's, with
    no profile either, is then refined to its cross-sections' area centroids,
    :func:`sim.worlds.bare.mesh_axis`: the simulator's and the evaluation's axis of it).

    Faces are grouped into texture segments of ``segment_length`` [m] by the station of their
    centroid. With ``fix_winding`` the whole mesh is flipped when most faces point away from the
    axis (``metadata["winding_flipped"]``). Missing/malformed files raise
    :class:`~domain.errors.WorldFileError` subclasses naming the path; a length outside
    [50, 3000] m raises ``ValueError``.

    With ``check_design`` (the default) design files that do not fit the mesh are refused
    (:class:`~domain.errors.MalformedWorldFileError` naming the design file, the mesh and the
    misfit): a profile whose surface lies too far from the mesh's vertices
    (:func:`sim.worlds.bare.design_fit`, tolerances there), or a centreline that leaves the
    mesh (a ray from 0.5 m above it along ``+-L`` or ``+-U`` that meets no wall within
    100 m, checked every 5 m and 0.5 m in from its ends).
    """
    mesh_path = Path(mesh_path)
    mesh = read_mesh(mesh_path)
    profiles = read_profile_file(profile_path) if profile_path is not None else None
    if centreline_path is not None:
        cl = read_centreline_file(centreline_path)
    else:
        try:
            cl = estimate_centreline(mesh, profiles)
        except ValueError as exc:
            raise MalformedWorldFileError(
                mesh_path, f"cannot estimate a centreline: {exc}"
            ) from exc
        if profiles is None:
            # a bare mesh: its axis is its cross-sections' area centroids (what the
            # navigator centres on), not the slices' surface centroids
            from sim.worlds.bare import mesh_axis

            cl = mesh_axis(mesh, cl)
    centroids = mesh.face_centroids()
    s, _ = cl.world_to_section(centroids)
    meta: dict = {
        "kind": "loaded",
        "mesh_path": str(mesh_path),
        "profile_path": None if profile_path is None else str(profile_path),
        "centreline_path": None if centreline_path is None else str(centreline_path),
        "winding_flipped": False,
    }
    if fix_winding:
        axis = cl.point(s) if profiles is None else cl.section_to_world(s, profiles.centroid_at(s))
        inward = np.einsum("ij,ij->i", mesh.face_normals(), axis - centroids) > 0
        if inward.mean() < 0.5:
            mesh = mesh.flipped()
            meta["winding_flipped"] = True
    if check_design and (profile_path is not None or centreline_path is not None):
        _check_design_fits(mesh, cl, profiles, mesh_path, profile_path, centreline_path)
    segs = _segments_by_station(cl, s, segment_length)
    name = name or mesh_path.stem
    return Tunnel(name, TunnelDesign(cl, profiles, name), mesh, tuple(segs), material, seed,
                  metadata=meta)


def _check_design_fits(mesh: TriangleMesh, cl: Centreline, profiles: ProfileTable | None,
                       mesh_path: Path, profile_path: str | Path | None,
                       centreline_path: str | Path | None) -> None:
    """Refuse design files that do not fit ``mesh`` (see :func:`load_tunnel`)."""
    from sim.worlds.bare import MeshProbe, design_fit

    if centreline_path is not None:
        probe = MeshProbe(mesh, cl)
        # every 5 m, 0.5 m in from the ends (a ray in the end ring's own plane grazes it)
        for s in np.clip(np.arange(cl.start, cl.end + 5.0, 5.0), cl.start + 0.5, cl.end - 0.5):
            o, r = cl.frame(float(s))
            p = o + 0.5 * r[:, 2]
            for name, d in (("left", r[:, 1]), ("right", -r[:, 1]), ("up", r[:, 2]),
                            ("down", -r[:, 2])):
                if not np.isfinite(probe.cast(p, d, float(s))):
                    raise MalformedWorldFileError(
                        centreline_path, f"the centreline leaves the mesh {mesh_path} at "
                        f"station {s:.1f} m (world {np.round(o, 2).tolist()}): no wall "
                        f"{name} of it within 100 m")
    if profiles is not None:
        fit = design_fit(mesh, cl, profiles)
        if not fit.ok:
            what = profile_path if profile_path is not None else centreline_path
            raise MalformedWorldFileError(
                what, f"the design does not fit the mesh {mesh_path}: {fit.describe()}")
