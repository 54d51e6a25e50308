"""A tunnel shape the simulator does not build in, as a bare mesh file (no design files).

:func:`egg_bore` writes an egg-shaped bore (a flat invert under an egg-shaped lining, narrower
at the crown) on a gently curving, gently climbing alignment whose entrance is *not* at the
world origin (so a stack that assumes ``(2, 0, 0)`` starts in the wrong place). Only the mesh
is written: what a surveyor's scan of a tunnel nobody modelled for us would give.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from domain.design import Centreline, station_grid, sweep_mesh
from domain.meshio import TriangleMesh, write_obj, write_ply

ORIGIN_W_M = (-3.0, 0.4, -0.3)
"""Where the egg bore's floor centre is at its entrance [m, world]."""


def egg_section(half_width_m: float = 4.3, height_m: float = 6.2, floor_cut_m: float = 2.0,
                n: int = 72) -> np.ndarray:
    """Counter-clockwise ``(M, 2)`` section (y, z) [m], ``z = 0`` the flat floor: an egg
    ``y = a cos t (1 - 0.12 sin t)``, ``z = b sin t`` about a centre ``floor_cut_m`` above the
    floor, cut by the floor."""
    zc = floor_cut_m  # the egg's centre height above the floor
    b = height_m - zc  # so the crown is height_m above the floor
    t0 = np.arcsin(-zc / b)  # where the egg meets the floor (t0 < 0: left wall, y > 0)
    t = np.linspace(t0, np.pi - t0, n)
    arch = np.column_stack([half_width_m * np.cos(t) * (1.0 - 0.12 * np.sin(t)),
                            zc + b * np.sin(t)])
    arch[[0, -1], 1] = 0.0
    # the floor back from the right wall's foot to the left wall's
    y_floor = np.linspace(arch[-1, 0], arch[0, 0], 9)[1:-1]
    pts = np.vstack([arch, np.column_stack([y_floor, np.zeros_like(y_floor)])])
    area = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    return pts if area > 0 else pts[::-1]


def egg_centreline(length_m: float = 60.0, curve_radius_m: float = 250.0,
                   grade: float = 0.01) -> Centreline:
    """The egg bore's floor-centre line (the truth; the test's, never the stack's)."""
    s = station_grid(length_m, 1.0)
    psi = np.where(s > 10.0, (s - 10.0) / curve_radius_m, 0.0)
    return Centreline.from_heading_pitch(s, psi, np.full_like(s, np.arctan(grade)),
                                         origin=ORIGIN_W_M)


def egg_bore_mesh(length_m: float = 60.0, curve_radius_m: float = 250.0,
                  grade: float = 0.01, ring_spacing_m: float = 0.5) -> TriangleMesh:
    """The egg bore's inward-wound mesh: straight for 10 m, then a plan curve of
    ``curve_radius_m`` [m] (left), climbing at ``grade``; entrance at :data:`ORIGIN_W_M`."""
    cl = egg_centreline(length_m, curve_radius_m, grade)
    rings = station_grid(length_m, ring_spacing_m)
    sec = egg_section()
    mesh, _ = sweep_mesh(cl, rings, np.broadcast_to(sec, (len(rings), *sec.shape)))
    return mesh


def egg_bore(directory: str | Path, fmt: str = "obj", **kw: float) -> Path:
    """Write :func:`egg_bore_mesh` as ``egg_bore.<fmt>`` (``obj`` or ``ply``) in ``directory``
    and return its path."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    mesh = egg_bore_mesh(**kw)
    if fmt == "ply":
        return write_ply(mesh, out / "egg_bore.ply")
    return write_obj(mesh, out / "egg_bore.obj")
