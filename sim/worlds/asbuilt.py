"""As-built deviation: the tunnel the simulator renders, ray-casts and collides with is not its
design. The design (centreline + design profiles, :class:`~domain.design.TunnelDesign`) stays
nominal and is all the onboard stack and the report get; this module makes the *built* lining
around it, deterministically from a seed.

Model (section frame of the design, see :mod:`domain.design`; ``n`` the outward normal of the
design section at a vertex, ``theta`` the vertex's polar angle about the design section centroid,
0 = left wall, 90 deg = crown, 180 deg = right wall, -90 deg = invert/floor):

``p_as_built(s) = p_design(s) + (dy(s), w(z) dz(s)) + w(z) (radial + oval + pockets + rough) n``

* **radial**: a smooth construction deviation, a random low-order field in ``s`` (wavelengths
  20-120 m) and around the perimeter (orders 0-3), standard deviation :attr:`radial_m`;
* **oval**: ovalisation / convergence, ``a(s) cos 2 (theta - theta0)``, ``a`` about
  :attr:`ovalisation_m` (varying +-30 % along the tunnel), ``theta0`` within +-15 deg of
  horizontal (the crown settles, the sidewalls push out);
* **axis drift**: the built section centre wanders from the design alignment by ``dy(s)``
  (lateral) and ``dz(s)`` (vertical), smooth (wavelengths 100-400 m), zero at the portal,
  ``max |.|`` = :attr:`axis_drift_m` over ``max(length, 200 m)``;
* **pockets**: local over-break (a cavity beyond the design line, ``depth > 0``) and
  under-break (rock or lining inside it, ``depth < 0``): raised-cosine dishes of diameter
  0.5-2 m and depth a few cm, drawn with :attr:`pocket_density_per_100m` on the lining (never on
  the floor), plus any injected anomalies (spalls = cavities, bulges = inward). An injected one
  is **flat-floored** (``shape = "flat"``): its full depth out to 80 % of its radius, a cosine
  edge over the outer 20 % (a spall breaks out a slab of concrete: a floor and a steep rim),
  so that its depth and diameter are what an inspector measures (the depth of the floor, the
  size across the rim);
* **deformation** (optional, :class:`Deformation`): a known convergence since the as-built
  survey, for change-between-flights tests: the springline chord changes by ``horizontal_m``
  and the crown moves radially by ``vertical_m`` (the floor stays: the crown-to-invert chord
  changes by ``vertical_m``); the field is ``(h/2) cos^2 theta + v max(sin theta, 0)^2`` along
  the normal, so it is smooth around the perimeter. It draws no random number: the same seed
  with and without it gives the same lining otherwise;
* **roughness**: independent per-vertex noise of :attr:`roughness_m` (mm) at the mesh's vertex
  spacing (finer texture than the mesh is the camera texture's, not geometry).

``w(z)`` is 0 on the floor and 1 from 0.5 m above it (smoothstep): the road or track bed is laid
to the design grade line after the lining is built (and a resting drone must not rock on
mesh-scale noise), so the floor keeps only the lateral drift (a sideways shift of a flat floor
leaves it flat at the design level).

Magnitudes (:class:`AsBuiltTolerances` defaults) are typical construction tolerances of concrete
linings, the order of magnitude that tunnel specifications allow; check the project's own
specification for a real tunnel:

* line and level of the built lining vs the design alignment: +-50 mm (the BTS/ICE
  *Specification for Tunnelling*, 3rd ed. 2010, and most TBM contracts allow +-50..75 mm);
* smooth lining deviation / thickness variation of cast or sprayed concrete: +-30 mm (EFNARC
  *European Specification for Sprayed Concrete* 1996 and the ÖBV *Sprayed Concrete* guideline
  give the sprayed-concrete surface regularity in tens of mm);
* ring ovalisation: up to D/200..D/150 in segmental linings (DAUB *Recommendations for the
  design, production and installation of segmental rings*, 2013; ITA WG2 *Guidelines for the
  design of segmental tunnel linings*, 2019): a 6 m ring deviates 20-40 mm from round;
* local over-break in drill-and-blast under the shotcrete: 5-30 cm (hence the pockets, sized
  down to a few cm in a lined tunnel); spalls of lining concrete 1-10 cm deep;
* surface roughness of formed or sprayed concrete: mm.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from domain.design import Centreline
from domain.profiles import polyline_cumulative_length

__all__ = [
    "ROCK_TOLERANCES",
    "AsBuilt",
    "AsBuiltTolerances",
    "Deformation",
    "Pocket",
    "apply_as_built",
    "write_as_built",
]


@dataclass(frozen=True)
class AsBuiltTolerances:
    """Magnitudes of the as-built deviation [m] (see the module docstring for sources)."""

    radial_m: float = 0.03
    """Standard deviation of the smooth radial deviation."""
    ovalisation_m: float = 0.025
    """Mean amplitude of the ``cos 2 theta`` ovalisation."""
    axis_drift_m: float = 0.05
    """Largest lateral / vertical offset of the built section centre from the design."""
    roughness_m: float = 0.002
    """Standard deviation of the per-vertex roughness."""
    pocket_density_per_100m: float = 6.0
    """Generated pockets per 100 m of tunnel (Poisson mean)."""
    pocket_depth_m: tuple[float, float] = (0.03, 0.12)
    """Range of the pockets' |depth|."""
    pocket_diameter_m: tuple[float, float] = (0.5, 2.0)
    """Range of the generated pockets' diameter (injected ones may be 0.3 m: a dish narrower
    than two vertex spacings is under-resolved by the mesh)."""
    overbreak_fraction: float = 0.6
    """Share of generated pockets that are over-break (cavities); the rest under-break."""


ROCK_TOLERANCES = AsBuiltTolerances(
    radial_m=0.06, ovalisation_m=0.04, axis_drift_m=0.08, roughness_m=0.02,
    pocket_density_per_100m=10.0, pocket_depth_m=(0.05, 0.25), pocket_diameter_m=(0.5, 2.0))
"""Drill-and-blast rock with thin shotcrete (mine drifts): 5-25 cm over-break."""


@dataclass(frozen=True)
class Deformation:
    """A known convergence of the lining since the as-built survey [m] (see the module
    docstring): ``horizontal_m`` the springline-to-springline chord change, ``vertical_m`` the
    crown's radial move (= the crown-to-invert chord change, the floor staying); negative
    closes."""

    horizontal_m: float = 0.0
    vertical_m: float = 0.0

    def offset(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """Outward normal offset [m] at polar angles ``theta`` [rad] (before the floor weight)."""
        return (0.5 * self.horizontal_m * np.cos(theta) ** 2
                + self.vertical_m * np.clip(np.sin(theta), 0.0, None) ** 2)


@dataclass(frozen=True)
class Pocket:
    """One local deviation: centred at ``station_m`` [m] and polar angle ``angle_deg`` [deg]
    (section frame about the design centroid: 0 left wall, 90 crown, 180 right wall), spanning
    ``angle_min_deg .. angle_max_deg`` around the perimeter; ``diameter_m`` [m] across; ``depth_m``
    [m] at its centre, + beyond the design line (over-break, spall), - inside it (under-break,
    bulge); ``kind`` one of ``overbreak``, ``underbreak``, ``spall``, ``bulge``; ``injected``
    when it came from the spec's list; ``centre_w_m`` the world point at its centre on the
    as-built surface; ``bore`` the tube it is on (``main``, or a branch's name)."""

    station_m: float
    angle_deg: float
    angle_min_deg: float
    angle_max_deg: float
    u: float
    diameter_m: float
    depth_m: float
    kind: str
    injected: bool = False
    centre_w_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    bore: str = "main"
    shape: str = "raised_cosine"


@dataclass
class AsBuilt:
    """The as-built record of one swept tube: ``stations (K,)`` [m] of its rings, ``sections
    (K, M, 2)`` [m] (the built sections in the *design* section frame), the lining's axis drift
    ``offset (K, 2)`` (dy, dz) [m] in the design section frame, the ``pockets``, the tolerances
    and seed. :meth:`centreline` is the built road-centre line: the design centreline moved
    sideways by ``dy`` (the floor is laid to the design level, so ``dz`` moves the lining only);
    :meth:`axis` the built sections' centroids in the world."""

    design_centreline: Centreline
    stations: NDArray[np.float64]
    sections: NDArray[np.float64]
    design_sections: NDArray[np.float64]
    offset: NDArray[np.float64]
    pockets: list[Pocket]
    tolerances: AsBuiltTolerances
    seed: int
    bore: str = "main"
    deviation: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0)))
    deformation: Deformation | None = None

    def centreline(self) -> Centreline:
        """The built road-centre reference line (design centreline + lateral/vertical drift)."""
        dy = np.column_stack([self.offset[:, 0], np.zeros(len(self.stations))])
        pts = self.design_centreline.section_to_world(self.stations, dy)
        return Centreline.from_points(pts, self.stations)

    def axis(self) -> NDArray[np.float64]:
        """World points ``(K, 3)`` of the built sections' area centroids."""
        c = np.array([_centroid(sec) for sec in self.sections])
        return self.design_centreline.section_to_world(self.stations, c)

    def stats(self) -> dict:
        """Summary statistics [m] of the deviation along the design normal (lining only)."""
        d = self.deviation
        return {
            "normal_deviation_rms_m": float(np.sqrt(np.mean(d ** 2))) if d.size else 0.0,
            "normal_deviation_max_abs_m": float(np.abs(d).max()) if d.size else 0.0,
            "axis_drift_max_m": float(np.abs(self.offset).max()),
            "n_pockets": len(self.pockets),
        }


def _smooth(rng: np.random.Generator, s: NDArray[np.float64], lam: tuple[float, float],
            n: int = 6) -> NDArray[np.float64]:
    """Smooth random function of ``s`` (random Fourier series), zero mean, unit max."""
    wl = rng.uniform(*lam, size=n)
    ph = rng.uniform(0.0, 2 * np.pi, size=n)
    a = rng.uniform(0.5, 1.0, size=n) * wl / wl.max()
    f = (a * np.sin(2 * np.pi * s[:, None] / wl + ph)).sum(axis=1)
    return f / max(float(np.abs(f).max()), 1e-12)


def _vertex_normals(sec: NDArray[np.float64]) -> NDArray[np.float64]:
    """Outward unit vertex normals ``(..., M, 2)`` of counter-clockwise sections."""
    def out(e):
        n = np.stack([e[..., 1], -e[..., 0]], axis=-1)
        return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    n = out(np.roll(sec, -1, axis=-2) - sec) + out(sec - np.roll(sec, 1, axis=-2))
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def _lining_weight(z: NDArray[np.float64]) -> NDArray[np.float64]:
    t = np.clip(z / 0.5, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def apply_as_built(
    centreline: Centreline,
    stations: NDArray[np.float64],
    sections: NDArray[np.float64],
    tolerances: AsBuiltTolerances,
    seed: int,
    *,
    injected: tuple = (),
    bore: str = "main",
    drift_length: float | None = None,
    deformation: Deformation | None = None,
) -> AsBuilt:
    """The built sections ``(K, M, 2)`` around design ``sections`` at ``stations (K,)`` on the
    design ``centreline`` (see the module docstring). ``injected``: anomalies with
    ``station_m, angle_deg, diameter_m, depth_m`` (a spall when ``depth_m > 0``, a bulge when
    ``< 0``); ``deformation``: a known convergence on top (:class:`Deformation`). Deterministic
    in ``seed`` (and ``bore``)."""
    tol = tolerances
    st = np.asarray(stations, dtype=np.float64)
    des = np.asarray(sections, dtype=np.float64)
    k, m = des.shape[:2]
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xA5B1, sum(map(ord, bore))])
    normal = _vertex_normals(des)
    cen = np.array([_centroid(sec) for sec in des])  # (K, 2)
    rel = des - cen[:, None, :]
    theta = np.arctan2(rel[..., 1], rel[..., 0])  # (K, M)
    w = _lining_weight(des[..., 1])
    # arc position of each vertex [m] and its perimeter fraction
    cum = np.stack([polyline_cumulative_length(sec) for sec in des])  # (K, M+1)
    per = cum[:, -1]
    arc = cum[:, :-1]
    # -- smooth radial field: orders 0..3 around, wavelengths 20..120 m along
    radial = np.zeros((k, m))
    for order in range(4):
        for _ in range(3):
            wl = rng.uniform(20.0, 120.0)
            ph_s, ph_t = rng.uniform(0.0, 2 * np.pi, size=2)
            amp = rng.uniform(0.5, 1.0) / (1.0 + order)
            radial += amp * np.cos(2 * np.pi * st[:, None] / wl + ph_s) * np.cos(
                order * theta + ph_t)
    sd = float(np.sqrt(np.mean((radial * w) ** 2)))
    radial *= tol.radial_m / max(sd, 1e-12)
    # -- ovalisation
    theta0 = np.deg2rad(rng.uniform(-15.0, 15.0))
    a_s = tol.ovalisation_m * (1.0 + 0.3 * _smooth(rng, st, (50.0, 200.0)))
    oval = a_s[:, None] * np.cos(2.0 * (theta - theta0))
    # -- axis drift, zero at the portal
    span = max(float(drift_length or (st[-1] - st[0])), 200.0)
    grid = np.linspace(0.0, span, 801)
    drift = np.zeros((k, 2))
    for j in range(2):
        g = _smooth(rng, grid, (100.0, 400.0))
        g = g - g[0]
        g *= tol.axis_drift_m / max(float(np.abs(g).max()), 1e-12)
        drift[:, j] = np.interp(st - st[0], grid, g)
    # -- pockets
    pockets: list[tuple[float, float, float, float, str, bool]] = []  # s, u, D, depth, kind, inj
    for a in injected:
        s_c = float(a.station_m)
        ring = int(np.clip(np.searchsorted(st, s_c), 0, k - 1))
        u_c = _angle_to_u(theta[ring], arc[ring] / per[ring], math.radians(a.angle_deg))
        pockets.append((s_c, u_c, float(a.diameter_m), float(a.depth_m),
                        "spall" if a.depth_m > 0 else "bulge", True))
    length = float(st[-1] - st[0])
    n_gen = int(rng.poisson(tol.pocket_density_per_100m * length / 100.0))
    lining_u = _lining_fractions(des[0], arc[0], per[0])
    p0 = float(per[0])
    for _ in range(n_gen):
        for _try in range(20):  # pockets do not overlap (each one scores as one anomaly)
            diam = float(rng.uniform(*tol.pocket_diameter_m))
            s_c = float(rng.uniform(st[0] + diam, st[-1] - diam)) if length > 2 * diam \
                else float(st[0] + length / 2)
            u_c = float(rng.choice(lining_u))
            depth = float(rng.uniform(*tol.pocket_depth_m))
            over = bool(rng.uniform() < tol.overbreak_fraction)
            if all(math.hypot(s_c - q[0], ((u_c - q[1] + 0.5) % 1.0 - 0.5) * p0)
                   > 0.5 * (diam + q[2]) for q in pockets):
                pockets.append((s_c, u_c, diam, depth if over else -depth,
                                "overbreak" if over else "underbreak", False))
                break
    dish = np.zeros((k, m))
    for s_c, u_c, diam, depth, _, inj in pockets:
        r = 0.5 * diam
        near = np.flatnonzero(np.abs(st - s_c) < r)
        if len(near) == 0:
            continue
        du = (arc[near] / per[near, None]) - u_c
        du = (du + 0.5) % 1.0 - 0.5
        rho = np.hypot(st[near, None] - s_c, du * per[near, None]) / r
        # injected: flat floor, cosine rim over the outer 20 %; generated: a raised-cosine dish
        x = np.clip((rho - 0.8) / 0.2, 0.0, 1.0) if inj else rho
        dish[near] += depth * np.where(rho < 1.0, 0.5 * (1.0 + np.cos(np.pi * x)), 0.0)
    rough = tol.roughness_m * rng.standard_normal((k, m))
    conv = np.zeros((k, m)) if deformation is None else deformation.offset(theta)
    dev = w * (radial + oval + dish + rough + conv)
    built = des + dev[..., None] * normal
    built[..., 0] += drift[:, 0:1]
    built[..., 1] += w * drift[:, 1:2]
    offset = drift
    out: list[Pocket] = []
    for s_c, u_c, diam, depth, kind, inj in pockets:
        ring = int(np.clip(np.searchsorted(st, s_c), 0, k - 1))
        fr = arc[ring] / per[ring]
        j = int(np.argmin(np.abs((fr - u_c + 0.5) % 1.0 - 0.5)))
        half_u = 0.5 * diam / per[ring]
        ang = [_u_to_angle(theta[ring], fr, u_c + d) for d in (-half_u, 0.0, half_u)]
        centre = centreline.section_to_world(s_c, built[ring, j])
        out.append(Pocket(round(s_c, 4), round(ang[1], 3), round(min(ang[0], ang[2]), 3),
                          round(max(ang[0], ang[2]), 3), round(u_c, 6), round(diam, 4),
                          round(depth, 4), kind, inj,
                          tuple(round(float(c), 4) for c in centre), bore,
                          "flat" if inj else "raised_cosine"))
    out.sort(key=lambda p: p.station_m)
    return AsBuilt(centreline, st, built, des, offset, out, tol, int(seed), bore,
                   deviation=(dev * w)[w > 0.99], deformation=deformation)


def _centroid(sec: NDArray[np.float64]) -> NDArray[np.float64]:
    y, z = sec[:, 0], sec[:, 1]
    y1, z1 = np.roll(y, -1), np.roll(z, -1)
    c = y * z1 - y1 * z
    a = 0.5 * c.sum()
    return np.array([((y + y1) * c).sum() / (6 * a), ((z + z1) * c).sum() / (6 * a)])


def _lining_fractions(sec: NDArray[np.float64], arc: NDArray[np.float64], per: float
                      ) -> NDArray[np.float64]:
    """Perimeter fractions of the vertices at least 0.8 m above the floor (pocket centres)."""
    fr = arc / per
    ok = sec[:, 1] >= 0.8
    return fr[ok] if ok.any() else fr


def _angle_to_u(theta: NDArray[np.float64], fr: NDArray[np.float64], ang: float) -> float:
    d = np.abs((theta - ang + np.pi) % (2 * np.pi) - np.pi)
    return float(fr[int(np.argmin(d))])


def _u_to_angle(theta: NDArray[np.float64], fr: NDArray[np.float64], u: float) -> float:
    u = u % 1.0
    order = np.argsort(fr)
    th = np.unwrap(theta[order])
    return float(np.degrees((np.interp(u, fr[order], th, period=None) + np.pi) % (2 * np.pi)
                            - np.pi))


def write_as_built(records: list[AsBuilt], directory: str | Path, name: str,
                   extra: dict | None = None) -> dict[str, Path]:
    """Write the as-built ground truth into ``directory`` (created); returns ``{kind: path}``:

    * ``<name>_as_built_centreline.csv``: ``bore, station_m, x, y, z, dy_m, dz_m, axis_x,
      axis_y, axis_z``: the built road-centre line (:meth:`AsBuilt.centreline`), the lining's
      drift from the design in the design section frame, and the built section centroid;
    * ``<name>_as_built_sections.json``: per bore, per ring ``station_m`` and the built section
      ``points`` ``[[y, z], ...]`` in the design section frame (same layout as the design
      profiles file);
    * ``<name>_anomalies.json`` and ``.csv``: every pocket / injected anomaly (:class:`Pocket`);
    * ``<name>_as_built.json``: the model, its tolerances, seed, deviation statistics, and
      ``extra`` (obstacles and other scene items).
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    p = out / f"{name}_as_built_centreline.csv"
    with p.open("w") as fh:
        fh.write("bore,station_m,x,y,z,dy_m,dz_m,axis_x,axis_y,axis_z\n")
        for r in records:
            pts, ax = r.centreline().points, r.axis()
            for s, q, o, a in zip(r.stations, pts, r.offset, ax, strict=True):
                fh.write(f"{r.bore},{s:.4f},{q[0]:.5f},{q[1]:.5f},{q[2]:.5f},{o[0]:.5f},"
                         f"{o[1]:.5f},{a[0]:.5f},{a[1]:.5f},{a[2]:.5f}\n")
    paths["as_built_centreline"] = p
    p = out / f"{name}_as_built_sections.json"
    p.write_text(json.dumps({
        "frame": "design section frame: y left, z up, origin at the design road centre [m]",
        "bores": [{"bore": r.bore, "sections": [
            {"station_m": round(float(s), 4), "points": np.round(sec, 5).tolist()}
            for s, sec in zip(r.stations, r.sections, strict=True)]} for r in records]}))
    paths["as_built_sections"] = p
    pockets = [asdict(pk) for r in records for pk in r.pockets]
    p = out / f"{name}_anomalies.json"
    p.write_text(json.dumps({
        "angle_convention": "deg about the design section centroid: 0 left wall, 90 crown, "
                            "180 right wall, -90 floor; a range across the right wall wraps "
                            "(angle_min_deg < -90 < 90 < angle_max_deg)",
        "depth_convention": "+ beyond the design line (over-break, spall), - inside (bulge)",
        "anomalies": pockets}, indent=1))
    paths["anomalies_json"] = p
    p = out / f"{name}_anomalies.csv"
    cols = ["bore", "station_m", "angle_deg", "angle_min_deg", "angle_max_deg", "diameter_m",
            "depth_m", "kind", "injected", "x", "y", "z"]
    with p.open("w") as fh:
        fh.write(",".join(cols) + "\n")
        for pk in pockets:
            x, y, z = pk["centre_w_m"]
            fh.write(",".join(str(v) for v in (
                pk["bore"], pk["station_m"], pk["angle_deg"], pk["angle_min_deg"],
                pk["angle_max_deg"], pk["diameter_m"], pk["depth_m"], pk["kind"],
                pk["injected"], x, y, z)) + "\n")
    paths["anomalies_csv"] = p
    p = out / f"{name}_as_built.json"
    p.write_text(json.dumps({
        "model": "sim.worlds.asbuilt",
        "seed": records[0].seed if records else None,
        "tolerances": asdict(records[0].tolerances) if records else None,
        "bores": {r.bore: r.stats() for r in records},
        "deformation": (asdict(records[0].deformation)
                        if records and records[0].deformation is not None else None),
        **(extra or {})}, indent=1))
    paths["as_built_summary"] = p
    return paths
