"""Procedural textures: deterministic, non-repeating along the axis, seamless, fast."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim.worlds.texture import MATERIALS, segment_texture, swept_uv, texture_png, value_noise
from sim.worlds.tunnel import highway_tunnel

PERIM = 33.24  # highway profile perimeter [m]
FLOOR = 0.361  # its road fraction
SEG = 10.0


def _tex(i: int, seed: int = 0, material: str = "concrete", px: float = 24.0) -> np.ndarray:
    return segment_texture(
        seed, i, i * SEG, (i + 1) * SEG, PERIM, material=material, px_per_m=px, floor_fraction=FLOOR
    )


def _gray(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)


def _highpass(g: np.ndarray) -> np.ndarray:
    return g - cv2.GaussianBlur(g, (0, 0), 4.0)


def _wall(a: np.ndarray) -> np.ndarray:
    w = a.shape[1]
    lo, hi = int(w * (FLOOR / 2 + 0.03)), int(w * (1 - FLOOR / 2 - 0.03))
    return a[:, lo:hi]


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


@pytest.fixture(scope="module")
def concrete_segments() -> list[np.ndarray]:
    return [_tex(i) for i in range(5)]


def test_deterministic_per_seed_and_segment(concrete_segments: list[np.ndarray]) -> None:
    assert np.array_equal(_tex(2), concrete_segments[2])
    assert not np.array_equal(_tex(2, seed=1), concrete_segments[2])
    img = concrete_segments[0]
    assert img.dtype == np.uint8 and img.shape == (round(SEG * 24), round(PERIM * 24), 3)


@pytest.mark.parametrize("material", MATERIALS)
def test_segments_are_decorrelated(material: str) -> None:
    imgs = [_gray(_tex(i, material=material)) for i in range(4)]
    for i in range(4):
        for j in range(i + 1, 4):
            hp = _ncc(_wall(_highpass(imgs[i])), _wall(_highpass(imgs[j])))
            raw = _ncc(_wall(imgs[i]), _wall(imgs[j]))
            assert abs(hp) < 0.1, (material, i, j, hp)
            assert abs(raw) < 0.5, (material, i, j, raw)
    assert _ncc(_wall(imgs[0]), _wall(imgs[0])) == pytest.approx(1.0)


def test_no_patch_repeats_anywhere_else(concrete_segments: list[np.ndarray]) -> None:
    """No 4 m x 4 m (96 x 96 px) wall patch of one segment reappears in another segment.

    A repeated tile would match at ~1.0; unrelated texture matches at ~0.1, patches crossing a
    construction joint (a line, similar by nature) at up to ~0.45.
    """
    hp = [_highpass(_gray(t)) for t in concrete_segments]
    w = hp[0].shape[1]
    best = []
    for r0 in (0, 72, 144):
        for c0 in np.linspace(w * 0.22, w * 0.66, 4).astype(int):
            patch = hp[1][r0 : r0 + 96, c0 : c0 + 96]
            assert cv2.matchTemplate(hp[1], patch, cv2.TM_CCOEFF_NORMED).max() > 0.999
            best += [
                cv2.matchTemplate(hp[k], patch, cv2.TM_CCOEFF_NORMED).max() for k in (0, 2, 3, 4)
            ]
    assert max(best) < 0.6, max(best)
    assert np.median(best) < 0.25, np.median(best)


def test_different_seeds_are_decorrelated() -> None:
    a, b = _gray(_tex(3, seed=0)), _gray(_tex(3, seed=1))
    assert abs(_ncc(_wall(_highpass(a)), _wall(_highpass(b)))) < 0.1


def test_segments_join_without_a_seam(concrete_segments: list[np.ndarray]) -> None:
    """The base noise is global: the last row of segment k continues into segment k + 1."""
    blur = [cv2.GaussianBlur(_gray(t), (0, 0), 3.0) for t in concrete_segments]
    join = [_ncc(_wall(blur[k][-3:]), _wall(blur[k + 1][:3])) for k in range(4)]
    apart = [_ncc(_wall(blur[k][-3:]), _wall(blur[(k + 2) % 5][:3])) for k in range(4)]
    assert min(join) > 0.7, join
    assert max(join) - 0.3 > max(apart) or min(join) > max(apart) + 0.3, (join, apart)


def test_value_noise_is_continuous_and_wraps() -> None:
    s = np.linspace(0, 10, 1000)
    u = np.linspace(0, 1, 500, endpoint=False)
    n = value_noise(s, u, 1.0, 12, np.uint64(5))
    assert n.min() >= 0.0 and n.max() <= 1.0
    assert np.abs(np.diff(n, axis=0)).max() < 0.05 and np.abs(np.diff(n, axis=1)).max() < 0.05
    wrap = value_noise(s, np.array([0.0, 1.0 - 1e-9]), 1.0, 12, np.uint64(5))
    assert np.abs(wrap[:, 0] - wrap[:, 1]).max() < 1e-4


def test_texture_is_fast() -> None:
    tun = highway_tunnel(200.0)
    seg = tun.segments[1]  # 20 m x 33 m at 32 px/m = 640 x 1064 px
    times = []
    for rep in range(3):
        t0 = time.perf_counter()
        segment_texture(
            rep, 1, seg.s0, seg.s1, tun.texture_perimeter, floor_fraction=tun.floor_fraction
        )
        times.append(time.perf_counter() - t0)
    assert min(times) < 0.5, times


def test_png_cache(tmp_path: Path) -> None:
    p1 = texture_png(tmp_path, 4, 2, 20.0, 30.0, PERIM, material="rock", px_per_m=16.0)
    m1 = p1.stat().st_mtime_ns
    p2 = texture_png(tmp_path, 4, 2, 20.0, 30.0, PERIM, material="rock", px_per_m=16.0)
    assert p1 == p2 and p2.stat().st_mtime_ns == m1
    back = cv2.imread(str(p1))[..., ::-1]
    ref = segment_texture(4, 2, 20.0, 30.0, PERIM, material="rock", px_per_m=16.0)
    assert np.array_equal(back, ref)
    p3 = texture_png(tmp_path, 4, 3, 30.0, 40.0, PERIM, material="rock", px_per_m=16.0)
    assert p3 != p1


def test_bad_arguments() -> None:
    with pytest.raises(ValueError):
        segment_texture(0, 0, 0.0, 10.0, PERIM, material="marble")
    with pytest.raises(ValueError):
        segment_texture(0, 0, 10.0, 10.0, PERIM)


def test_swept_uv() -> None:
    ring_u = np.tile(np.linspace(0, 1, 5), (3, 1))
    uv = swept_uv(ring_u, np.array([10.0, 15.0, 20.0]), 10.0, 20.0)
    assert uv.shape == (15, 2)
    assert np.allclose(uv[:, 1], np.repeat([0.0, 0.5, 1.0], 5))
