"""Synthetic clouds of the *simulator's* as-built lining (:mod:`sim.worlds.asbuilt`), for scoring
the analysis against the simulator's own truth (issue 14) without flying.

The world mesh the simulator renders has rings every 0.5 m and vertices every 0.3 m round the
perimeter, too coarse for a 0.3 m spall; here the same as-built model is evaluated on a fine
grid (``spacing_m``, default 4 cm both ways) and points are drawn on it uniformly with Gaussian
noise, as a laser scan or a dense photogrammetric cloud would sample the built lining. The truth
goes through the world's own export files (:func:`sim.worlds.asbuilt.write_as_built`), which is
what the scorer reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from domain.design import TunnelDesign
from domain.world import InjectedAnomaly, WorldSpec, design_for
from sim.worlds.asbuilt import AsBuilt, AsBuiltTolerances, Deformation, apply_as_built
from sim.worlds.families import refined_sections


@dataclass(frozen=True, eq=False)
class BuiltTunnel:
    design: TunnelDesign
    record: AsBuilt
    spacing_m: float

    def sample(self, density_per_m2: float, noise_m: float, seed: int) -> NDArray[np.float64]:
        """World points ``(N, 3)`` on the built lining (bilinear on the fine grid)."""
        rng = np.random.default_rng(seed)
        st, sec = self.record.stations, self.record.sections
        k, m = sec.shape[:2]
        per = float(np.linalg.norm(np.roll(sec[0], -1, axis=0) - sec[0], axis=1).sum())
        n = int(density_per_m2 * per * (st[-1] - st[0]))
        r = rng.random(n) * (k - 1)
        v = rng.random(n) * m
        r0, v0 = np.floor(r).astype(int), np.floor(v).astype(int)
        fr, fv = (r - r0)[:, None], (v - v0)[:, None]
        r1, v1 = np.minimum(r0 + 1, k - 1), (v0 + 1) % m
        v0 = v0 % m
        yz = ((1 - fr) * ((1 - fv) * sec[r0, v0] + fv * sec[r0, v1])
              + fr * ((1 - fv) * sec[r1, v0] + fv * sec[r1, v1]))
        yz = yz + rng.normal(0.0, noise_m, yz.shape)
        s = st[0] + r / (k - 1) * (st[-1] - st[0])
        return self.design.centreline.section_to_world(s, yz)


def built_tunnel(kind: str, length_m: float, *, seed: int,
                 injected: tuple[InjectedAnomaly, ...] = (),
                 deformation: Deformation | None = None, pocket_density_per_100m: float = 0.0,
                 spacing_m: float = 0.04) -> BuiltTunnel:
    """A built-in world's design with its as-built lining (the default tolerances; generated
    pockets at ``pocket_density_per_100m``, none by default) on a fine grid."""
    design = design_for(WorldSpec(kind=kind, length_m=length_m))
    assert design is not None and design.profiles is not None
    n = round(length_m / spacing_m)
    stations = design.centreline.start + np.linspace(0.0, length_m, n + 1)
    des = refined_sections(design.profiles, stations, spacing_m)
    tol = AsBuiltTolerances(pocket_density_per_100m=pocket_density_per_100m)
    rec = apply_as_built(design.centreline, stations, des, tol, seed, injected=injected,
                         deformation=deformation)
    return BuiltTunnel(design, rec, spacing_m)


def write_truth(t: BuiltTunnel, directory: Path, name: str) -> dict[str, Path]:
    from sim.worlds.asbuilt import write_as_built

    return write_as_built([t.record], directory, name)
