"""Ouster-OS0-128-like spinning LiDAR, ray cast against the tunnel (pure: no bus, no clock).

Sensor frame: ``x`` forward, ``y`` left, ``z`` up (right-handed), origin at the optical centre.
Beam layout: ``channels`` rows with elevations evenly spaced from ``fov_up_deg`` (row 0, top)
to ``fov_down_deg`` (last row); ``columns`` azimuths ``az_j = -2 pi j / columns`` (column 0
looks along ``+x``, then clockwise seen from above, like the Ouster's spin). Scans are ``(N, 4)``
float32 ``x, y, z, intensity`` in the sensor frame [m, m, m, 0..1] with ``N = channels *
columns`` ordered row-major, so ``scan.reshape(channels, columns, 4)`` is the range image. A beam
without a return (nothing within range, closer than the minimum range, or dropped out) is a
row of NaN: the beam layout is kept.

Model: range ``r`` is the first hit of the beam (from the optical centre) + Gaussian noise
``range_noise_std``; a return is dropped with probability ``dropout_prob``, more at grazing
incidence. Intensity ``reflectivity * |cos(incidence)| * min(1, (intensity_ref_range / r)²)``
with a little multiplicative noise, clipped to [0, 1] (a stand-in for Ouster's signal channel).
All randomness comes from one seeded ``numpy.random.Generator``: same seed, same scans.

Systematic errors of one unit (:class:`LidarUnitErrors`, drawn once per unit from a seed by
:meth:`LidarUnitErrors.draw` with the magnitudes of :class:`LidarErrorModel`): a range bias
and a range scale error, ``r_meas = (1 + scale) r_true + bias + noise``, and per-beam elevation
and azimuth offsets: each beam is *cast* along its true direction (nominal + offsets) but the
point is *reported* along the nominal direction (the beam table the unit's firmware believes),
as a miscalibrated real sensor does.

Motion: a scan is cast either from one sensor pose (an instantaneous sweep) or from one pose
per **column** (``(columns, 3)`` positions and ``(columns, 4)`` orientations, e.g. from
:func:`interpolate_poses` at :meth:`LidarConfig.column_times_s`): each point is then reported in
the sensor frame *at its own column's time*, which is the motion distortion of a real spinning
LiDAR (a point cloud stamped at the sweep start, with per-point times, to be deskewed).

Ray casting is a :class:`~sim.raycast.RayCaster`: PyBullet (the reference) or Embree.

PyBullet 3.2.7 trap (field notes): ``rayTestBatch`` accepts at most
``MAX_RAY_INTERSECTION_BATCH_SIZE - 1 = 16383`` rays; exactly 16384 numpy rays silently return
an empty tuple and 16384 list rays silently drop the last. Rays are therefore cast in chunks of
at most :data:`MAX_RAYS_PER_BATCH` and every chunk's result length is checked
(:class:`RayBatchError` otherwise, also under ``python -O``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from operator import itemgetter

import numpy as np
import pybullet as p
from numpy.typing import ArrayLike, NDArray

from messages.rotation import quat_to_matrix
from sim.raycast import PybulletCaster, RayCaster, RayHits

MAX_RAYS_PER_BATCH = p.MAX_RAY_INTERSECTION_BATCH_SIZE - 1
"""Largest ``rayTestBatch`` that PyBullet 3.2.7 answers completely (16383)."""

__all__ = [
    "MAX_RAYS_PER_BATCH",
    "Lidar",
    "LidarConfig",
    "LidarErrorModel",
    "LidarReturns",
    "LidarUnitErrors",
    "RayBatchError",
    "RayHits",
    "beam_directions",
    "cast_rays",
    "chunk_bounds",
    "interpolate_poses",
    "quat_to_matrix",
]


# Fields of one rayTestBatch result: (objectUniqueId, linkIndex, hitFraction, hitPosition,
# hitNormal).
_ID, _FRACTION, _NORMAL = itemgetter(0), itemgetter(2), itemgetter(4)


class RayBatchError(AssertionError):
    """``rayTestBatch`` returned a different number of results than rays were sent."""


@dataclass(frozen=True)
class LidarConfig:
    """Sensor parameters (defaults: Ouster OS0-128, 1024 columns at 10 Hz).

    * ``channels`` (128, 64, 32 or any >= 2) x ``columns`` (512, 1024, 2048 or any >= 4),
      ``rate_hz`` spin rate [Hz];
    * ``fov_up_deg`` / ``fov_down_deg`` elevation of the top / bottom beam [deg];
    * ``min_range`` / ``max_range`` [m]: returns outside are dropped;
    * ``range_noise_std`` Gaussian range noise [m] (the OS0's +-1-3 cm);
    * ``dropout_prob`` random no-return probability; ``grazing_dropout_prob`` extra probability
      reached at 90 deg incidence, ramping up from 75 deg;
    * ``reflectivity`` [0, 1] of the lining, ``intensity_ref_range`` [m] beyond which intensity
      falls as 1/r², ``intensity_noise`` relative (multiplicative) intensity noise.
    """

    channels: int = 128
    columns: int = 1024
    rate_hz: float = 10.0
    fov_up_deg: float = 45.0
    fov_down_deg: float = -45.0
    min_range: float = 0.5
    max_range: float = 75.0
    range_noise_std: float = 0.02
    dropout_prob: float = 0.005
    grazing_dropout_prob: float = 0.3
    reflectivity: float = 0.6
    intensity_ref_range: float = 5.0
    intensity_noise: float = 0.03

    def __post_init__(self) -> None:
        if self.channels < 2 or self.columns < 4:
            raise ValueError(
                f"need channels >= 2 and columns >= 4, got {self.channels}, {self.columns}"
            )
        if not -90.0 <= self.fov_down_deg < self.fov_up_deg <= 90.0:
            raise ValueError("need -90 <= fov_down_deg < fov_up_deg <= 90")
        if not 0.0 <= self.min_range < self.max_range:
            raise ValueError("need 0 <= min_range < max_range")
        if self.range_noise_std < 0 or not 0.0 <= self.dropout_prob <= 1.0:
            raise ValueError("need range_noise_std >= 0 and 0 <= dropout_prob <= 1")
        if self.rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")

    @classmethod
    def os0_128(cls, **overrides) -> LidarConfig:
        """Ouster OS0-128 at 1024 x 10 Hz (the paper's sensor)."""
        return cls(**overrides)

    def with_resolution(self, channels: int, columns: int) -> LidarConfig:
        """Same sensor with another beam layout (e.g. 64 x 512, 32 x 512)."""
        return replace(self, channels=channels, columns=columns)

    def noiseless(self) -> LidarConfig:
        """Same sensor without range noise, dropouts or intensity noise."""
        return replace(
            self,
            range_noise_std=0.0,
            dropout_prob=0.0,
            grazing_dropout_prob=0.0,
            intensity_noise=0.0,
        )

    @property
    def n_rays(self) -> int:
        return self.channels * self.columns

    @property
    def scan_period_s(self) -> float:
        return 1.0 / self.rate_hz

    def elevations_rad(self) -> NDArray[np.float64]:
        """Beam elevations ``(channels,)`` [rad], row 0 the top."""
        return np.deg2rad(np.linspace(self.fov_up_deg, self.fov_down_deg, self.channels))

    def azimuths_rad(self) -> NDArray[np.float64]:
        """Column azimuths ``(columns,)`` [rad], ``-2 pi j / columns``."""
        return -2.0 * np.pi * np.arange(self.columns) / self.columns

    def column_times_s(self) -> NDArray[np.float64]:
        """Firing time of each column ``(columns,)`` [s] after the scan start."""
        return np.arange(self.columns) * (self.scan_period_s / self.columns)

    def column_offsets_ns(self) -> NDArray[np.int64]:
        """Firing time of each column ``(columns,)`` [integer ns after the scan start]."""
        return np.round(np.arange(self.columns) * (1e9 / self.rate_hz / self.columns)
                        ).astype(np.int64)

    def point_offsets_ns(self) -> NDArray[np.uint32]:
        """Per-point time ``(channels * columns,)`` uint32 [ns after the scan start], row-major
        like the scan (a LidarScan's ``t_offset_ns``)."""
        return np.tile(self.column_offsets_ns(), self.channels).astype("<u4")


@dataclass(frozen=True)
class LidarErrorModel:
    """Magnitudes (1 sigma) of a unit's systematic errors, drawn once per unit (defaults: the
    Ouster OS0-128, see ``deploy/mission.toml`` for the sources).

    ``range_bias_std_m`` [m]: per-unit range offset; ``range_scale_std``: per-unit relative
    range scale error [-]; ``beam_elevation_std_deg`` / ``beam_azimuth_std_deg`` [deg]: per-beam
    (per-channel) offsets between the true beam angles and the unit's beam table.
    """

    range_bias_std_m: float = 0.01
    range_scale_std: float = 2e-4
    beam_elevation_std_deg: float = 0.01
    beam_azimuth_std_deg: float = 0.01

    def __post_init__(self) -> None:
        if min(self.range_bias_std_m, self.range_scale_std, self.beam_elevation_std_deg,
               self.beam_azimuth_std_deg) < 0:
            raise ValueError("error magnitudes must be >= 0")


@dataclass(frozen=True)
class LidarUnitErrors:
    """One unit's systematic errors (see the module docstring): ``range_bias_m`` [m],
    ``range_scale`` [-], per-channel ``elevation_offsets_rad (channels,)`` and
    ``azimuth_offsets_rad (channels,)`` [rad] (true - nominal)."""

    range_bias_m: float
    range_scale: float
    elevation_offsets_rad: NDArray[np.float64]
    azimuth_offsets_rad: NDArray[np.float64]

    @classmethod
    def none(cls, channels: int) -> LidarUnitErrors:
        """A perfect unit."""
        return cls(0.0, 0.0, np.zeros(channels), np.zeros(channels))

    @classmethod
    def draw(cls, channels: int, model: LidarErrorModel, rng: np.random.Generator
             ) -> LidarUnitErrors:
        """Draw a unit's errors from ``rng`` (always 2 + 2 * channels normals, in a fixed
        order: the same seed gives the same unit whatever the magnitudes)."""
        z = rng.standard_normal(2 + 2 * channels)
        return cls(float(model.range_bias_std_m * z[0]), float(model.range_scale_std * z[1]),
                   np.deg2rad(model.beam_elevation_std_deg) * z[2:2 + channels],
                   np.deg2rad(model.beam_azimuth_std_deg) * z[2 + channels:])

    @property
    def is_perfect(self) -> bool:
        return (self.range_bias_m == 0.0 and self.range_scale == 0.0
                and not np.any(self.elevation_offsets_rad)
                and not np.any(self.azimuth_offsets_rad))


def beam_directions(config: LidarConfig, unit: LidarUnitErrors | None = None
                    ) -> NDArray[np.float64]:
    """Unit beam directions ``(channels * columns, 3)`` in the sensor frame, row-major: the
    nominal ones, or a ``unit``'s true ones (nominal + its per-channel angle offsets)."""
    el, az = np.meshgrid(config.elevations_rad(), config.azimuths_rad(), indexing="ij")
    if unit is not None:
        el = el + unit.elevation_offsets_rad[:, None]
        az = az + unit.azimuth_offsets_rad[:, None]
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    return np.ascontiguousarray(d.reshape(-1, 3))


def chunk_bounds(n: int, max_batch: int = MAX_RAYS_PER_BATCH) -> list[tuple[int, int]]:
    """Split ``n`` rays into ``ceil(n / max_batch)`` near-equal ``[start, stop)`` chunks, each
    at most ``max_batch`` (<= 16383) long — e.g. 131072 rays -> 9 chunks of 14563-14564."""
    if not 1 <= max_batch <= MAX_RAYS_PER_BATCH:
        raise ValueError(f"max_batch must be in 1..{MAX_RAYS_PER_BATCH}, got {max_batch}")
    if n <= 0:
        return []
    k = -(-n // max_batch)
    edges = np.linspace(0, n, k + 1).round().astype(int)
    return list(itertools.pairwise(edges.tolist()))


def cast_rays(
    client: int,
    origins: ArrayLike,
    ends: ArrayLike,
    *,
    max_batch: int = MAX_RAYS_PER_BATCH,
) -> RayHits:
    """Cast rays ``origins -> ends`` (``(N, 3)`` each, or a ``(3,)`` origin for all) [m, world]
    with ``p.rayTestBatch`` in chunks of at most ``max_batch`` numpy rays.

    Raises :class:`RayBatchError` when PyBullet answers a chunk with a different number of
    results than rays (the 16384 trap).
    """
    ends = np.ascontiguousarray(ends, dtype=np.float64).reshape(-1, 3)
    n = len(ends)
    org = np.asarray(origins, dtype=np.float64)
    origins = (
        np.ascontiguousarray(np.broadcast_to(org, (n, 3)))
        if org.ndim == 1
        else np.ascontiguousarray(org.reshape(-1, 3))
    )
    if len(origins) != n:
        raise ValueError(f"{len(origins)} ray origins for {n} ray ends")
    fractions = np.empty(n)
    ids = np.empty(n, dtype=np.int64)
    normals = np.empty((n, 3))
    for a, b in chunk_bounds(n, max_batch):
        res = p.rayTestBatch(origins[a:b], ends[a:b], physicsClientId=client)
        if len(res) != b - a:
            raise RayBatchError(
                f"rayTestBatch returned {len(res)} results for {b - a} rays (chunk {a}:{b})"
            )
        m = b - a
        ids[a:b] = np.fromiter(map(_ID, res), dtype=np.int64, count=m)
        fractions[a:b] = np.fromiter(map(_FRACTION, res), dtype=np.float64, count=m)
        normals[a:b] = np.fromiter(
            itertools.chain.from_iterable(map(_NORMAL, res)), dtype=np.float64, count=3 * m
        ).reshape(m, 3)
    return RayHits(fractions, ids, normals)


@dataclass(frozen=True)
class LidarReturns:
    """A scan with its by-products, all ``(N, ...)`` in beam order.

    ``xyzi (N, 4)`` float32 as :meth:`Lidar.scan`; ``ranges (N,)`` measured range [m] (bias,
    scale and noise included; NaN: no return); ``true_ranges (N,)`` noiseless first-hit range
    along the true beam [m] (NaN: nothing within ``max_range``); ``valid (N,)``;
    ``incidence_cos (N,)`` |cos| of the incidence angle; ``hit_ids (N,)`` what the beam hit
    (PyBullet body or Embree triangle; -1: nothing).
    """

    xyzi: NDArray[np.float32]
    ranges: NDArray[np.float64]
    true_ranges: NDArray[np.float64]
    valid: NDArray[np.bool_]
    incidence_cos: NDArray[np.float64]
    hit_ids: NDArray[np.int64]

    @property
    def body_ids(self) -> NDArray[np.int64]:
        """The hit ids under their PyBullet name."""
        return self.hit_ids


def interpolate_poses(t: ArrayLike, t_samples: ArrayLike, positions: ArrayLike,
                      quats_xyzw: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Poses at times ``t (K,)`` from samples at increasing times ``t_samples (M,)`` (M >= 2,
    any unit): linear in ``positions (M, 3)``, shortest-arc slerp in ``quats_xyzw (M, 4)``;
    clamped to the first / last sample outside them. Returns ``(K, 3)`` and ``(K, 4)``."""
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    ts = np.asarray(t_samples, dtype=np.float64).reshape(-1)
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(quats_xyzw, dtype=np.float64).reshape(-1, 4)
    if len(ts) < 2 or len(pos) != len(ts) or len(q) != len(ts):
        raise ValueError("need >= 2 samples with one position and one quaternion each")
    if np.any(np.diff(ts) <= 0):
        raise ValueError("sample times must increase")
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 2)
    a = np.clip((t - ts[i]) / (ts[i + 1] - ts[i]), 0.0, 1.0)
    p_out = pos[i] + a[:, None] * (pos[i + 1] - pos[i])
    q0, q1 = q[i], q[i + 1]
    d = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where(d[:, None] < 0.0, -q1, q1)  # q and -q: the same rotation, take the short way
    d = np.abs(d)
    th = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(th)
    near = s < 1e-6  # nearly identical: lerp is exact to ~1e-12 and avoids 0/0
    safe = np.where(near, 1.0, s)
    w0 = np.where(near, 1.0 - a, np.sin((1.0 - a) * th) / safe)
    w1 = np.where(near, a, np.sin(a * th) / safe)
    q_out = w0[:, None] * q0 + w1[:, None] * q1
    return p_out, q_out / np.linalg.norm(q_out, axis=1, keepdims=True)


class Lidar:
    """Ray-cast LiDAR.

    ``caster``: a :class:`~sim.raycast.RayCaster`, or a PyBullet client id (the reference
    :class:`~sim.raycast.PybulletCaster` on it); ``config``: :class:`LidarConfig`; ``seed`` or
    ``rng``: the noise generator (``rng`` wins; default ``seed=0``); ``unit``: this unit's
    systematic errors (default: a perfect unit). Each scan draws the same number of random
    numbers whatever it hits, so a sequence of scans is reproducible from the seed; a scan
    given its own ``rng`` (a sensor node's per-sample stream) draws from that instead.
    """

    def __init__(
        self,
        caster: RayCaster | int,
        config: LidarConfig | None = None,
        *,
        seed: int | None = 0,
        rng: np.random.Generator | None = None,
        unit: LidarUnitErrors | None = None,
    ) -> None:
        self.caster: RayCaster = PybulletCaster(caster) if isinstance(caster, int) else caster
        self.config = config if config is not None else LidarConfig()
        self.rng = rng if rng is not None else np.random.default_rng(seed)
        cfg = self.config
        self.unit = unit if unit is not None else LidarUnitErrors.none(cfg.channels)
        if len(self.unit.elevation_offsets_rad) != cfg.channels or len(
                self.unit.azimuth_offsets_rad) != cfg.channels:
            raise ValueError(f"unit errors for {len(self.unit.elevation_offsets_rad)} beams, "
                             f"the sensor has {cfg.channels}")
        self._dirs = beam_directions(cfg)
        """Nominal beam directions: the points are reported along these."""
        self._true_dirs = (self._dirs if self.unit.is_perfect
                           else beam_directions(cfg, self.unit))
        """The directions the beams really take (cast along these)."""

    @property
    def client(self) -> int | None:
        """The PyBullet client of a PyBullet-backed LiDAR (None for Embree)."""
        return getattr(self.caster, "client", None)

    @property
    def directions(self) -> NDArray[np.float64]:
        """Nominal unit beam directions ``(N, 3)`` in the sensor frame (read-only view)."""
        v = self._dirs.view()
        v.flags.writeable = False
        return v

    def scan(self, position: ArrayLike, orientation_xyzw: ArrayLike,
             rng: np.random.Generator | None = None) -> NDArray[np.float32]:
        """One sweep from the sensor pose in the world frame (sensor-to-world): one pose,
        ``position (3,)`` [m] and ``orientation_xyzw (4,)``, or one per column, ``(columns, 3)``
        and ``(columns, 4)`` (motion during the sweep). Returns ``(N, 4)`` float32 ``x, y, z,
        intensity`` in the **sensor** frame (of each point's column time); NaN rows for beams
        without a return. ``rng``: this scan's noise stream (default: the sensor's own)."""
        return self.scan_returns(position, orientation_xyzw, rng).xyzi

    def _rays(self, position: ArrayLike, orientation_xyzw: ArrayLike
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World ray origins ((3,) or (N, 3)) and unit directions (N, 3) of a sweep."""
        cfg = self.config
        pos = np.asarray(position, dtype=np.float64)
        q = np.asarray(orientation_xyzw, dtype=np.float64)
        if pos.ndim == 1 and q.ndim == 1:
            return pos.reshape(3), self._true_dirs @ quat_to_matrix(q).T
        c = cfg.columns
        pos = np.broadcast_to(pos.reshape(-1, 3), (c, 3)) if pos.size == 3 else pos
        q = np.broadcast_to(q.reshape(-1, 4), (c, 4)) if q.size == 4 else q
        if pos.shape != (c, 3) or q.shape != (c, 4):
            raise ValueError(f"a per-column sweep needs ({c}, 3) positions and ({c}, 4) "
                             f"orientations, got {pos.shape} and {q.shape}")
        rot = quat_to_matrix(q)  # (C, 3, 3)
        d = self._true_dirs.reshape(cfg.channels, c, 3)
        # per column c: d[:, c] @ rot[c].T, one world component at a time over (channels, C)
        # arrays with the column's row of rot broadcast (3x faster than the batched matmul of
        # 3 x 3 matrices, ~7x faster than the einsum; the directions agree to 1 ulp of float64
        # and the scans cast from them are the same float32 points)
        d0, d1, d2 = d[..., 0], d[..., 1], d[..., 2]
        dirs_w = np.empty((cfg.channels, c, 3))
        for i in range(3):
            dirs_w[..., i] = d0 * rot[:, i, 0] + d1 * rot[:, i, 1] + d2 * rot[:, i, 2]
        dirs_w = dirs_w.reshape(-1, 3)
        origins = np.broadcast_to(pos[None], (cfg.channels, c, 3)).reshape(-1, 3)
        return origins, dirs_w

    def scan_returns(self, position: ArrayLike, orientation_xyzw: ArrayLike,
                     rng: np.random.Generator | None = None) -> LidarReturns:
        """Like :meth:`scan`, with ranges, validity, incidence and hit ids."""
        cfg = self.config
        g = self.rng if rng is None else rng
        origins, dirs_w = self._rays(position, orientation_xyzw)
        hits = self.caster.cast(origins, dirs_w, cfg.max_range)
        n = len(dirs_w)
        # Random draws first, in a fixed order and amount (determinism).
        noise = g.standard_normal(n)
        drop_u = g.random(n)
        inten_noise = g.standard_normal(n)
        true_r = np.where(hits.hit, hits.fractions * cfg.max_range, np.nan)
        cos_inc = np.abs(np.einsum("ij,ij->i", hits.normals, dirs_w))
        graze = np.clip((np.cos(np.deg2rad(75.0)) - cos_inc) / np.cos(np.deg2rad(75.0)), 0, 1)
        p_drop = cfg.dropout_prob + cfg.grazing_dropout_prob * graze
        u = self.unit
        r = true_r * (1.0 + u.range_scale) + u.range_bias_m + cfg.range_noise_std * noise
        with np.errstate(invalid="ignore"):
            valid = hits.hit & (true_r >= cfg.min_range) & (r <= cfg.max_range) & (drop_u >= p_drop)
        r = np.where(valid, r, np.nan)
        falloff = np.minimum(1.0, (cfg.intensity_ref_range / np.where(valid, r, 1.0)) ** 2)
        inten = cfg.reflectivity * cos_inc * falloff * (1.0 + cfg.intensity_noise * inten_noise)
        inten = np.where(valid, np.clip(inten, 0.0, 1.0), np.nan)
        xyzi = np.empty((n, 4), dtype=np.float32)
        xyzi[:, :3] = self._dirs * r[:, None]  # reported along the nominal beam
        xyzi[:, 3] = inten
        return LidarReturns(
            xyzi, r, true_r, valid, np.where(hits.hit, cos_inc, np.nan), hits.hit_ids
        )


def _benchmark() -> None:  # pragma: no cover - manual tool: python -m sim.sensors.lidar
    import time

    from sim.pybullet_world import connect_direct, load_tunnel_into_pybullet
    from sim.worlds.tunnel import highway_tunnel, mine_drift

    for tunnel in (highway_tunnel(200.0), highway_tunnel(3000.0), mine_drift(0)):
        cid = connect_direct()
        load_tunnel_into_pybullet(tunnel, cid, textures=False)
        lidar = Lidar(cid)
        pos = tunnel.axis_point(100.0)
        lidar.scan(pos, [0, 0, 0, 1])
        times = []
        for _ in range(10):
            t0 = time.perf_counter()
            lidar.scan(pos, [0, 0, 0, 1])
            times.append(time.perf_counter() - t0)
        best, med = min(times), float(np.median(times))
        n = lidar.config.n_rays
        print(
            f"{tunnel.name:>10} {tunnel.length:6.0f} m {tunnel.mesh.n_faces:7d} faces: scan "
            f"{n} rays best {best * 1e3:.0f} ms, median {med * 1e3:.0f} ms "
            f"({n / best / 1e6:.2f} M rays/s best)"
        )
        p.disconnect(cid)


if __name__ == "__main__":  # pragma: no cover
    _benchmark()
