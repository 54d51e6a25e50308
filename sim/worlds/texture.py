"""Non-repeating procedural textures for tunnel segments (concrete, shotcrete, rock).

Every texture segment gets its own image, generated from ``(seed, segment index)`` and the
segment's station range, so nothing repeats along the tunnel axis (a tile repeated every few
metres makes frames a tile apart identical and breaks SfM, see the field notes).

Texture space: ``u`` in [0, 1] is the perimeter fraction of the section (0 and 1 = the seam at
the road/floor centre, increasing counter-clockwise in the section's (y, z) plane), ``v`` in
[0, 1] is ``(s - s0) / (s1 - s0)`` along the segment. Images are ``(H, W, 3)`` uint8 RGB with
``W = perimeter * px_per_m`` columns (column ``c`` <-> ``u = (c + 0.5) / W``) and
``H = (s1 - s0) * px_per_m`` rows (row ``r`` <-> ``v = (r + 0.5) / H``, i.e. row 0 = ``s0``).

The base noise is a multi-octave *value noise* on a lattice addressed by global coordinates
(station in metres, perimeter cell) and hashed with the seed: adjacent segments join without a
seam and no two stations share values. Around the perimeter the lattice wraps (the section is
closed). On top: stains (low-frequency blotches, streaks running down the walls), joints
(concrete: construction joints at jittered ~12 m spacing; rock: fractures and veins), rock bolt
plates (shotcrete) and spray-paint survey marks, drawn from a per-segment generator seeded by
``(seed, segment index)``. A floor band (``floor_fraction`` of the perimeter around ``u = 0``)
gets a darker road/muck surface with wheel tracks.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import threading
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

MATERIALS = ("concrete", "shotcrete", "rock")
TEXTURE_VERSION = 2
"""Bumped whenever the generator changes, so cached PNGs are regenerated."""

__all__ = [
    "MATERIALS",
    "TEXTURE_VERSION",
    "cylindrical_uv",
    "fbm",
    "segment_texture",
    "swept_uv",
    "texture_png",
    "value_noise",
]

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)
_P1 = np.uint64(0xD6E8FEB86659FD93)


def _mix(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """splitmix64 finaliser (wrapping uint64 arithmetic)."""
    x = (x ^ (x >> np.uint64(30))) * _M2
    x = (x ^ (x >> np.uint64(27))) * _M3
    return x ^ (x >> np.uint64(31))


def _key(*parts: int) -> np.uint64:
    h = np.uint64(0x2545F4914F6CDD1D)
    with np.errstate(over="ignore"):
        for p in parts:
            h = _mix(np.asarray(h ^ (np.uint64(p & 0xFFFFFFFFFFFFFFFF) * _M1)))[()]
    return np.uint64(h)


def _hash01(i: NDArray[np.int64], j: NDArray[np.int64], key: np.uint64) -> NDArray[np.float64]:
    """Uniform [0, 1) value per integer lattice point (i, j) for a given key."""
    with np.errstate(over="ignore"):
        x = i.astype(np.uint64) * _M1 ^ j.astype(np.uint64) * _P1 ^ key
        x = _mix(x)
    return (x >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


def _fade(t: NDArray[np.float64]) -> NDArray[np.float64]:
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def value_noise(
    s: NDArray[np.float64], u: NDArray[np.float64], cell_s: float, n_u: int, key: np.uint64
) -> NDArray[np.float32]:
    """Smooth lattice value noise ``(len(s), len(u))`` float32 in [0, 1].

    ``s``: row coordinates, station [m]; ``u``: column coordinates, perimeter fraction [0, 1);
    lattice spacing ``cell_s`` [m] along the axis and ``n_u`` cells around (wrapping). Quintic
    fade; separable interpolation (cost ~ rows x cols).
    """
    n_u = max(1, int(n_u))
    gs = s / cell_s
    j0 = np.floor(gs).astype(np.int64)
    ws = _fade(gs - j0)
    gu = np.asarray(u) * n_u
    i0 = np.floor(gu).astype(np.int64)
    wu = _fade(gu - i0)
    i0 %= n_u
    i1 = (i0 + 1) % n_u
    jmin = int(j0.min())
    rows = np.arange(jmin, int(j0.max()) + 2, dtype=np.int64)
    lattice = _hash01(np.arange(n_u, dtype=np.int64)[None, :], rows[:, None], key)
    lattice = lattice.astype(np.float32)
    wu = wu.astype(np.float32)
    ws = ws.astype(np.float32)[:, None]
    along_u = lattice[:, i0] * (1.0 - wu) + lattice[:, i1] * wu  # (rows, W)
    r0 = j0 - jmin
    return along_u[r0] * (1.0 - ws) + along_u[r0 + 1] * ws


def fbm(
    s: NDArray[np.float64],
    u: NDArray[np.float64],
    perimeter: float,
    key: np.uint64,
    *,
    cell: float = 4.0,
    min_cell: float = 0.06,
    gain: float = 0.55,
    aspect: float = 1.0,
) -> NDArray[np.float32]:
    """Multi-octave value noise (fractional Brownian motion) ``(len(s), len(u))``, ~[0, 1].

    Octave cells halve from ``cell`` [m] down to ``min_cell`` [m]; amplitudes scale by ``gain``.
    ``aspect`` > 1 stretches features around the perimeter (cells ``aspect`` times longer in
    ``u`` than along the axis), < 1 along the axis. float32, normalised to mean 0.5, std 0.15.
    """
    total = np.zeros((len(s), len(u)), np.float32)
    amp, norm, c, octave = 1.0, 0.0, cell, 0
    while c >= min_cell * 0.999:
        n_u = max(1, round(perimeter / (c * aspect)))
        total += amp * value_noise(s, u, c, n_u, _key(int(key), octave))
        norm += amp
        amp *= gain
        c *= 0.5
        octave += 1
    out = total * np.float32(1.0 / max(norm, 1e-12))
    sd = float(out.std())
    return np.float32(0.5) + (out - np.float32(out.mean())) * np.float32(
        0.15 / sd if sd > 1e-9 else 0.0
    )


def _rgb(r: float, g: float, b: float) -> NDArray[np.float32]:
    return np.array([r, g, b], np.float32)


def _smooth(x: NDArray, lo: float, hi: float) -> NDArray:
    t = np.clip((x - lo) * (1.0 / (hi - lo)), 0.0, 1.0).astype(x.dtype, copy=False)
    return t * t * (3 - 2 * t)


_PAINT = np.array(
    [
        [1.00, 0.45, 0.05],
        [0.95, 0.10, 0.10],
        [1.00, 0.85, 0.05],
        [0.10, 0.35, 0.95],
        [0.20, 0.85, 0.25],
        [0.95, 0.95, 0.95],
    ]
)


def _draw_marks(
    img: NDArray[np.float32], rng: np.random.Generator, ppm: float, floor_cols: NDArray[np.bool_]
) -> None:
    """Spray-paint survey marks (crosses, circles, arrows, lines, dots) in place."""
    h, w = img.shape[:2]
    n = int(rng.poisson(2.5)) + 1
    wall_cols = np.flatnonzero(~floor_cols) if (~floor_cols).any() else np.arange(w)
    margin = int(0.4 * ppm)
    if h <= 2 * margin + 2:
        return
    for _ in range(n):
        colour = np.asarray(_PAINT[rng.integers(len(_PAINT))], np.float32)
        size = int(rng.uniform(0.12, 0.35) * ppm)
        th = max(1, int(rng.uniform(0.02, 0.045) * ppm))
        cx = int(rng.choice(wall_cols))
        cy = int(rng.integers(margin, h - margin))
        kind = int(rng.integers(5))
        r = 8 * size + 4 * th + 2  # region of interest around the mark
        x0, x1, y0, y1 = max(0, cx - r), min(w, cx + r), max(0, cy - r), min(h, cy + r)
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cx, cy = cx - x0, cy - y0
        if kind == 0:  # cross
            cv2.line(mask, (cx - size, cy - size), (cx + size, cy + size), 255, th, cv2.LINE_AA)
            cv2.line(mask, (cx - size, cy + size), (cx + size, cy - size), 255, th, cv2.LINE_AA)
        elif kind == 1:  # circle
            cv2.circle(mask, (cx, cy), size, 255, th, cv2.LINE_AA)
        elif kind == 2:  # arrow
            ang = rng.uniform(0, 2 * np.pi)
            tip = (int(cx + 2 * size * np.cos(ang)), int(cy + 2 * size * np.sin(ang)))
            cv2.arrowedLine(mask, (cx, cy), tip, 255, th, cv2.LINE_AA, tipLength=0.35)
        elif kind == 3:  # dashed line
            ang = rng.uniform(0, np.pi)
            step = np.array([np.cos(ang), np.sin(ang)])
            for k in range(int(rng.integers(2, 5))):
                a = np.array([cx, cy]) + k * 1.5 * size * step
                b = a + size * step
                cv2.line(mask, tuple(a.astype(int)), tuple(b.astype(int)), 255, th, cv2.LINE_AA)
        else:  # dot cluster
            for _k in range(int(rng.integers(3, 9))):
                p = (int(cx + rng.normal(0, size)), int(cy + rng.normal(0, size)))
                cv2.circle(mask, p, max(1, th), 255, -1, cv2.LINE_AA)
        alpha = (mask.astype(np.float32) * np.float32(rng.uniform(0.6, 0.95) / 255.0))[..., None]
        roi = img[y0:y1, x0:x1]
        roi[:] = roi * (1 - alpha) + colour * alpha


def _random_walk_lines(
    mask: NDArray[np.uint8], rng: np.random.Generator, n: int, ppm: float, width_m: float
) -> None:
    h, w = mask.shape
    for _ in range(n):
        p = np.array([rng.uniform(0, w), rng.uniform(0, h)])
        ang = rng.uniform(0, 2 * np.pi)
        pts = [p.copy()]
        for _k in range(int(rng.integers(6, 20))):
            ang += rng.normal(0, 0.35)
            p = p + rng.uniform(0.1, 0.4) * ppm * np.array([np.cos(ang), np.sin(ang)])
            pts.append(p.copy())
        th = max(1, round(width_m * ppm * rng.uniform(0.5, 1.5)))
        cv2.polylines(mask, [np.asarray(pts, np.int32)], False, 255, th, cv2.LINE_AA)


def segment_texture(
    seed: int,
    segment_index: int,
    s0: float,
    s1: float,
    perimeter: float,
    *,
    material: str = "concrete",
    px_per_m: float = 32.0,
    floor_fraction: float = 0.0,
    max_side: int = 4096,
) -> NDArray[np.uint8]:
    """Texture ``(H, W, 3)`` uint8 RGB for the segment covering stations ``[s0, s1]`` [m] of a
    tunnel with (nominal) section ``perimeter`` [m]; see the module docstring for the layout.

    Deterministic in all arguments; different ``(seed, segment_index)`` give unrelated images.
    ``px_per_m`` sets the resolution (capped so no side exceeds ``max_side`` pixels).
    """
    if material not in MATERIALS:
        raise ValueError(f"unknown material {material!r}, want one of {MATERIALS}")
    if s1 <= s0 or perimeter <= 0 or px_per_m <= 0:
        raise ValueError(f"bad segment geometry s0={s0}, s1={s1}, perimeter={perimeter}")
    ppm = min(px_per_m, max_side / perimeter, max_side / (s1 - s0))
    w = max(8, round(perimeter * ppm))
    h = max(8, round((s1 - s0) * ppm))
    s = s0 + (np.arange(h) + 0.5) * (s1 - s0) / h
    u = (np.arange(w) + 0.5) / w
    mat_id = MATERIALS.index(material)
    k = int(_key(seed, mat_id))
    rng = np.random.default_rng([seed & 0xFFFFFFFF, segment_index, mat_id, TEXTURE_VERSION])

    def noise(tag: int, floor: float = 0.0, **kw) -> NDArray[np.float32]:
        # ``floor``: smallest feature [m] of this layer (fine detail comes from ``grain``).
        out = fbm(s, u, perimeter, _key(k, tag), min_cell=max(2.0 / ppm, floor), **kw)
        return out.astype(np.float32)

    tone = noise(1, cell=6.0, gain=0.45, floor=0.2)
    grain = noise(2, cell=0.5, gain=0.7)
    if material == "concrete":
        g = 0.64 + 0.45 * (tone - 0.5) + 0.35 * (grain - 0.5)
        pores = value_noise(s, u, 2.5 / ppm, int(perimeter * ppm / 2.5), _key(k, 3))
        pores = pores.astype(np.float32)
        g -= 0.18 * _smooth(pores, 0.9, 0.98)
        tint = np.array([1.0, 0.98, 0.94], np.float32)
    elif material == "shotcrete":
        bumps = noise(4, cell=0.8, gain=0.6, floor=0.1)
        g = 0.56 + 0.35 * (tone - 0.5) + 0.7 * (bumps - 0.5) + 0.3 * (grain - 0.5)
        tint = np.array([1.0, 0.96, 0.88], np.float32)
    else:
        rough = noise(5, cell=2.0, gain=0.65, floor=3.0 / ppm)
        g = 0.42 + 0.5 * (tone - 0.5) + 0.9 * (rough - 0.5) + 0.3 * (grain - 0.5)
        tint = np.array([1.0, 0.95, 0.90], np.float32)
    img = (g[..., None] * tint[None, None, :]).astype(np.float32)
    if material == "rock":  # rusty / grey mineral variation
        rust = _smooth(noise(6, cell=3.0, gain=0.5, floor=0.2), 0.5, 0.75)[..., None]
        img = img * (1 - 0.45 * rust) + (g[..., None] * _rgb(1.05, 0.78, 0.55)) * 0.45 * rust
    # Stains: low-frequency blotches and streaks running around the perimeter (down the walls).
    blot = _smooth(noise(7, cell=3.0, gain=0.5, floor=0.2), 0.55, 0.8)
    streak = _smooth(noise(8, cell=0.4, aspect=6.0, floor=0.1), 0.5, 0.8)
    stain = np.clip(0.55 * blot + 0.35 * streak * blot, 0, 1)[..., None]
    img = img * (1 - 0.45 * stain) + 0.45 * stain * _rgb(0.22, 0.2, 0.16)
    # Floor band: darker road / muck with wheel tracks running along the axis.
    floor_cols = np.zeros(w, bool)
    if floor_fraction > 0:
        du = np.minimum(u, 1 - u)
        fw = 1 - _smooth(du, 0.5 * floor_fraction - 0.01, 0.5 * floor_fraction + 0.01)
        floor_cols = fw > 0.5
        tracks = noise(9, cell=0.25, aspect=0.05, floor=0.03)
        fg = 0.3 + 0.3 * (noise(10, cell=2.0, gain=0.6, floor=0.1) - 0.5) + 0.25 * (tracks - 0.5)
        ftint = _rgb(1.0, 1.0, 1.0) if material == "concrete" else _rgb(1.0, 0.9, 0.75)
        fw = fw.astype(np.float32)[None, :, None]
        img = img * (1 - fw) + (fg[..., None] * ftint) * fw
    # Joints / fractures / bolts.
    lines = np.zeros((h, w), np.uint8)
    if material == "concrete":  # construction joints at jittered ~12 m spacing (global)
        jkey = _key(k, 11)
        for jj in range(int(s0 // 12.0) - 1, int(s1 // 12.0) + 2):
            sj = 12.0 * jj + 3.0 * (_hash01(np.array([jj]), np.array([7]), jkey)[0] - 0.5)
            r = (sj - s0) / (s1 - s0) * h
            if -4 <= r < h + 4:  # wavy, chipped line: never two alike
                wob = value_noise(
                    np.array([sj]), u, 0.5, max(1, round(perimeter / 0.4)), _key(int(jkey), jj)
                )[0]
                dark = value_noise(
                    np.array([sj]), u, 0.5, max(1, round(perimeter / 0.3)), _key(int(jkey), jj, 1)
                )[0]
                rows = np.round(r + (wob - 0.5) * 0.12 * ppm).astype(int)
                half = max(1, round(0.012 * ppm))
                for dr in range(-half, half + 1):
                    rr = rows + dr
                    ok = (rr >= 0) & (rr < h)
                    val = (255 * np.clip(1.6 * dark[ok] - 0.2, 0, 1)).astype(np.uint8)
                    lines[rr[ok], np.flatnonzero(ok)] = np.maximum(
                        lines[rr[ok], np.flatnonzero(ok)], val
                    )
        lines[:, floor_cols] = 0  # joints in the lining, not across the road
    else:
        _random_walk_lines(lines, rng, int(rng.integers(4, 12)), ppm, 0.015)
    img *= 1 - (lines.astype(np.float32) * np.float32(0.55 / 255.0))[..., None]
    if material == "rock":  # light quartz veins
        veins = np.zeros((h, w), np.uint8)
        _random_walk_lines(veins, rng, int(rng.integers(1, 5)), ppm, 0.02)
        va = (veins.astype(np.float32) * np.float32(0.6 / 255.0))[..., None]
        img = img * (1 - va) + va * np.float32(0.85)
    if material == "shotcrete":  # rock-bolt plates, ~1.5 m pattern with jitter
        n_b = int(rng.poisson((s1 - s0) * perimeter / 2.2))
        for _ in range(n_b):
            cx, cy = int(rng.integers(w)), int(rng.integers(h))
            if floor_cols[cx]:
                continue
            half = max(2, int(0.07 * ppm))
            cv2.rectangle(img, (cx - half, cy - half), (cx + half, cy + half), (0.25,) * 3, -1)
            cv2.circle(img, (cx, cy), max(1, half // 3), (0.6,) * 3, -1)
    _draw_marks(img, rng, ppm, floor_cols)
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def texture_png(
    cache_dir: str | Path | None,
    seed: int,
    segment_index: int,
    s0: float,
    s1: float,
    perimeter: float,
    *,
    material: str = "concrete",
    px_per_m: float = 32.0,
    floor_fraction: float = 0.0,
    flip_rows: bool = False,
) -> Path:
    """PNG of :func:`segment_texture` in ``cache_dir`` (default: ``$TMPDIR/adit-textures``),
    generated only when not cached; returns its path. ``flip_rows`` stores the image upside
    down (for renderers whose ``v`` runs bottom-up). Written atomically (safe across processes).
    """
    default = Path(tempfile.gettempdir()) / "adit-textures"
    root = Path(cache_dir) if cache_dir is not None else default
    root.mkdir(parents=True, exist_ok=True)
    tag = (
        f"{TEXTURE_VERSION}|{seed}|{segment_index}|{s0:.6f}|{s1:.6f}|{perimeter:.6f}|"
        f"{material}|{px_per_m:.4f}|{floor_fraction:.6f}|{flip_rows}"
    )
    digest = hashlib.sha1(tag.encode()).hexdigest()[:16]
    path = root / f"{material}_s{seed}_seg{segment_index:04d}_{digest}.png"
    if path.exists():
        return path
    img = segment_texture(
        seed,
        segment_index,
        s0,
        s1,
        perimeter,
        material=material,
        px_per_m=px_per_m,
        floor_fraction=floor_fraction,
    )
    if flip_rows:
        img = img[::-1]
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{threading.get_ident()}.png")
    if not cv2.imwrite(str(tmp), np.ascontiguousarray(img[..., ::-1])):
        raise OSError(f"{tmp}: cv2.imwrite failed")
    os.replace(tmp, path)
    return path


# ------------------------------------------------------------------------------ UV mapping


def swept_uv(
    ring_u: NDArray[np.float64], ring_stations: NDArray[np.float64], s0: float, s1: float
) -> NDArray[np.float64]:
    """Texture coordinates ``(K * M1, 2)`` for the rings of a swept mesh segment.

    ``ring_u (K, M1)``: perimeter fraction of each ring vertex (seam vertex duplicated with
    ``u = 1``); ``ring_stations (K,)`` [m]; ``v = (s - s0) / (s1 - s0)``.
    """
    m1 = ring_u.shape[1]
    v = np.repeat((np.asarray(ring_stations, np.float64) - s0) / (s1 - s0), m1)
    return np.column_stack([ring_u.ravel(), np.clip(v, 0.0, 1.0)])


def cylindrical_uv(
    yz: NDArray[np.float64],
    centre: NDArray[np.float64],
    s: NDArray[np.float64],
    s0: float,
    s1: float,
) -> NDArray[np.float64]:
    """Cylindrical texture coordinates ``(3F, 2)`` for triangle-soup corners (3 per face, in
    order): ``u`` = angle about the section ``centre (3F, 2)`` [m] from straight down, counter-
    clockwise, over 2 pi (faces straddling the seam get ``u > 1``: renderers wrap);
    ``v = (s - s0) / (s1 - s0)``. ``yz (3F, 2)`` and ``s (3F,)`` are the section coordinates."""
    d = np.asarray(yz) - np.asarray(centre)
    u = ((np.arctan2(d[:, 0], -d[:, 1]) / (2 * np.pi)) % 1.0).reshape(-1, 3)
    span = u.max(axis=1) - u.min(axis=1)
    u = np.where((span > 0.5)[:, None] & (u < 0.5), u + 1.0, u).ravel()
    v = np.clip((np.asarray(s) - s0) / max(s1 - s0, 1e-9), 0.0, 1.0)
    return np.column_stack([u, v])
