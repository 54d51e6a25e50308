"""UWB two-way ranging to anchors on the tunnel walls (pure, seeded; no bus, no PyBullet).

Frames: world ``_w`` (x along the tunnel, y left, z up) [m]. Anchors are placed with
:func:`anchors_along_tunnel`: every ``spacing_m`` along the centreline, alternating left and
right wall, at ``height_m`` above the lowest point of the design profile, **on the wall
surface** (the outermost crossing of the profile polygon with the horizontal line at that
height, optionally moved ``inset_m`` inward), mapped to the world with
``tunnel.centreline.section_to_world``. A bare mesh (no design profile) has them on its own
walls, found by ray casting against the mesh from its estimated centreline.

Ranging model per anchor and cycle (:meth:`Uwb.measure_detailed`), true distance ``d``:

* anchors beyond ``max_range_m`` do not answer; others drop out with ``dropout_prob``;
* ``range = d + N(0, range_noise_std^2)``; with probability ``nlos_prob`` the path is NLOS and
  adds a positive bias ``U(nlos_bias_min_m, nlos_bias_max_m)``; with probability
  ``outlier_prob`` the range is replaced by ``d + U(outlier_min_m, outlier_max_m)``; ranges are
  clipped at 0;
* RSSI: log-distance path loss ``rssi_1m_dbm - 10 n log10(max(d, 0.1))`` minus
  ``nlos_loss_db`` on NLOS paths, plus ``N(0, rssi_std_db^2)`` [dBm].

Installation errors (:class:`UwbErrors`, drawn once per anchor by :func:`draw_anchor_errors`):

* **antenna-delay bias**: every range to an anchor carries that anchor's constant
  ``delay_bias_m`` (the residual of the tag's and the anchor's antenna-delay calibration; one
  ns of delay error is ~15 cm of two-way range);
* **survey error**: the position each range *reports* (``anchor_pos_w_m``, what the onboard EKF
  uses) is the **surveyed** one, the true position plus a fixed per-anchor offset; the range
  itself is measured to the true antenna.

The NLOS flag is random (the field-notes EKF study's model), not geometric. The same number of
random numbers is drawn per anchor and cycle whatever happens, so a sequence of cycles is
reproducible from the seed. :meth:`Uwb.measure` returns :class:`messages.sensors.UwbRange`
items (anchor id, anchor position, range, RSSI), ready for a
:class:`messages.sensors.UwbRangeSet`.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from messages.sensors import UwbRange, UwbRangeSet
from sim.worlds.tunnel import Tunnel

__all__ = [
    "Anchor",
    "AnchorLayout",
    "Uwb",
    "UwbConfig",
    "UwbErrors",
    "UwbRangeTruth",
    "anchors_along_tunnel",
    "draw_anchor_errors",
    "wall_point_at_height",
]


@dataclass(frozen=True)
class AnchorLayout:
    """Anchor placement: every ``spacing_m`` [m] from ``first_station_m`` [m] (default: half a
    spacing after the tunnel start) to the end, alternating walls starting ``first_side``
    (+1 left, -1 right), ``height_m`` [m] above the profile's lowest point, ``inset_m`` [m]
    off the wall surface toward the axis (0: on the surface)."""

    spacing_m: float = 20.0
    height_m: float = 2.5
    first_station_m: float | None = None
    first_side: int = 1
    inset_m: float = 0.0

    def __post_init__(self) -> None:
        if self.spacing_m <= 0 or self.height_m <= 0 or self.inset_m < 0:
            raise ValueError("need spacing_m > 0, height_m > 0 and inset_m >= 0")
        if self.first_side not in (1, -1):
            raise ValueError("first_side must be +1 (left) or -1 (right)")


@dataclass(frozen=True)
class Anchor:
    """An anchor: ``anchor_id``, ``position_w_m (3,)`` [m] (the true antenna, or for a surveyed
    anchor from :func:`draw_anchor_errors` the surveyed position), centreline ``station_m``
    [m], ``side`` (+1 left wall, -1 right wall) and section coordinates ``yz_m`` (y, z) [m] of
    the placement."""

    anchor_id: str
    position_w_m: NDArray[np.float64]
    station_m: float
    side: int
    yz_m: tuple[float, float]


def wall_point_at_height(profile_yz: ArrayLike, z_m: float, side: int) -> float:
    """Lateral coordinate ``y`` [m] where the horizontal line ``z = z_m`` crosses the closed
    polygon ``profile_yz (M, 2)`` on the ``side`` (+1: y > 0 / left, -1: right), the outermost
    crossing. Raises ``ValueError`` if the line misses that side."""
    pts = np.asarray(profile_yz, dtype=np.float64).reshape(-1, 2)
    q = np.roll(pts, -1, axis=0)
    z0, z1 = pts[:, 1], q[:, 1]
    cross = (np.minimum(z0, z1) <= z_m) & (np.maximum(z0, z1) >= z_m) & (z0 != z1)
    if not np.any(cross):
        raise ValueError(f"z = {z_m} m does not cross the profile")
    f = (z_m - z0[cross]) / (z1[cross] - z0[cross])
    y = pts[cross, 0] + f * (q[cross, 0] - pts[cross, 0])
    y = y[np.sign(y) == side] if side else y
    if len(y) == 0:
        raise ValueError(f"z = {z_m} m does not cross the profile on side {side}")
    return float(y.max() if side > 0 else y.min())


def anchors_along_tunnel(tunnel: Tunnel, layout: AnchorLayout | None = None) -> list[Anchor]:
    """Anchors on the walls of ``tunnel``, ids ``A000``, ``A001``, ... in station order.

    With design profiles the wall is the profile's; a **bare mesh** (no profile) has its
    anchors on its own walls: at each station the floor is the mesh straight below the
    (estimated) centreline along ``-U``, and the anchor is where the line at ``height_m`` above
    it meets the mesh along ``+-L`` (:class:`sim.worlds.bare.MeshProbe`; a height above the
    crown raises ``ValueError`` naming the station)."""
    lay = layout if layout is not None else AnchorLayout()
    cl = tunnel.centreline
    s0 = cl.start + (0.5 * lay.spacing_m if lay.first_station_m is None else lay.first_station_m)
    stations = np.arange(s0, cl.end + 1e-9, lay.spacing_m)
    probe = None
    if tunnel.profiles is None:
        from sim.worlds.bare import MeshProbe

        probe = MeshProbe(tunnel.mesh, cl)
    out = []
    for k, s in enumerate(stations):
        side = lay.first_side if k % 2 == 0 else -lay.first_side
        if probe is None:
            prof = tunnel.profile_at(float(s))
            z = float(prof.points[:, 1].min()) + lay.height_m
            y = wall_point_at_height(prof.points, z, side) - side * lay.inset_m
        else:
            try:
                z = probe.floor_z(float(s)) + lay.height_m
                y = probe.wall_y(float(s), z, side) - side * lay.inset_m
            except ValueError as exc:
                raise ValueError(f"tunnel {tunnel.name!r}: cannot place anchor {k} "
                                 f"({lay.height_m:g} m above the floor) on its mesh: "
                                 f"{exc}") from exc
        pos = cl.section_to_world(float(s), np.array([y, z]))
        out.append(Anchor(f"A{k:03d}", np.asarray(pos, dtype=np.float64), float(s), side, (y, z)))
    return out


@dataclass(frozen=True)
class UwbConfig:
    """Ranging parameters (defaults: the field-notes study, DW1000-class radios).

    * ``rate_hz`` ranging-cycle rate [Hz]; ``max_range_m`` [m]; ``max_anchors`` answering per
      cycle (nearest first; None: all in range);
    * ``range_noise_std`` [m]; ``nlos_prob`` and the NLOS bias ``U(nlos_bias_min_m,
      nlos_bias_max_m)`` [m]; ``outlier_prob`` and its offset ``U(outlier_min_m,
      outlier_max_m)`` [m]; ``dropout_prob``;
    * RSSI: ``rssi_1m_dbm`` at 1 m, path-loss exponent ``path_loss_exponent``, ``nlos_loss_db``
      [dB], ``rssi_std_db`` [dB].
    """

    rate_hz: float = 10.0
    max_range_m: float = 60.0
    max_anchors: int | None = None
    range_noise_std: float = 0.10
    nlos_prob: float = 0.15
    nlos_bias_min_m: float = 0.3
    nlos_bias_max_m: float = 1.5
    outlier_prob: float = 0.01
    outlier_min_m: float = -3.0
    outlier_max_m: float = 10.0
    dropout_prob: float = 0.05
    rssi_1m_dbm: float = -60.0
    path_loss_exponent: float = 2.0
    nlos_loss_db: float = 6.0
    rssi_std_db: float = 2.0

    def __post_init__(self) -> None:
        for name in ("nlos_prob", "outlier_prob", "dropout_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1]")
        if self.max_range_m <= 0 or self.rate_hz <= 0 or self.range_noise_std < 0:
            raise ValueError("need max_range_m > 0, rate_hz > 0, range_noise_std >= 0")
        if self.nlos_bias_min_m > self.nlos_bias_max_m or self.outlier_min_m > self.outlier_max_m:
            raise ValueError("bias / outlier ranges need min <= max")
        if self.max_anchors is not None and self.max_anchors < 1:
            raise ValueError("max_anchors must be >= 1 or None")


@dataclass(frozen=True)
class UwbErrors:
    """Installation errors of a UWB system, on by default (``enabled = False``: exact anchors).

    * ``antenna_delay_std_m`` [m]: std of the per-anchor constant range bias left by the
      antenna-delay calibration. DW1000/DW3000 radios ship with a nominal antenna delay; a
      unit-to-unit spread of a few ns (tens of cm of range) remains uncalibrated. Decawave's
      APS014 ("Antenna delay calibration of DW1000-based products and systems") calibrates it
      per unit, leaving a few cm: **0.03 m**, the calibrated level.
    * ``survey_std_m`` [m]: std, per world axis, of the surveyed anchor positions about the true
      antennas ("anchor positions known to a few cm", issue 11; a total-station survey of a
      bracket-mounted antenna whose phase centre is not marked): **0.03 m**.
    """

    enabled: bool = True
    antenna_delay_std_m: float = 0.03
    survey_std_m: float = 0.03

    def __post_init__(self) -> None:
        if self.antenna_delay_std_m < 0 or self.survey_std_m < 0:
            raise ValueError("need antenna_delay_std_m >= 0 and survey_std_m >= 0")


_ERRORS_STREAM = 0xA5C7
"""Tells the per-anchor installation-error streams from the per-cycle noise streams."""


def draw_anchor_errors(anchors: list[Anchor], errors: UwbErrors, seed: int
                       ) -> tuple[list[Anchor], NDArray[np.float64]]:
    """The surveyed anchors (same ids, positions moved by the survey error) and the per-anchor
    antenna-delay bias ``(A,)`` [m] of ``anchors`` (the true ones), drawn from ``seed``.

    Each anchor draws from its own generator keyed by the seed and a CRC of its id, so adding
    an anchor row does not move the others' errors. ``errors.enabled = False``: the anchors as
    they are and zero biases."""
    if not errors.enabled:
        return list(anchors), np.zeros(len(anchors))
    surveyed, bias = [], np.empty(len(anchors))
    for i, a in enumerate(anchors):
        g = np.random.default_rng([int(seed) & 0xFFFFFFFF, _ERRORS_STREAM,
                                   zlib.crc32(a.anchor_id.encode())])
        z = g.standard_normal(4)
        bias[i] = errors.antenna_delay_std_m * z[0]
        pos = np.asarray(a.position_w_m, dtype=np.float64) + errors.survey_std_m * z[1:]
        surveyed.append(replace(a, position_w_m=pos))
    return surveyed, bias


@dataclass(frozen=True)
class UwbRangeTruth:
    """One answered ranging with its ground truth: the :class:`UwbRange` fields
    (``anchor_pos_w_m``: the **surveyed** position the range reports) plus ``true_range_m`` [m]
    to the true antenna, ``nlos``, ``outlier``, the NLOS ``bias_m`` [m] and the anchor's
    antenna-delay ``delay_bias_m`` [m] added."""

    anchor_id: str
    anchor_pos_w_m: tuple[float, float, float]
    range_m: float
    rssi_dbm: float
    true_range_m: float
    nlos: bool
    outlier: bool
    bias_m: float
    delay_bias_m: float = 0.0

    def to_range(self) -> UwbRange:
        return UwbRange(self.anchor_id, self.anchor_pos_w_m, self.range_m, self.rssi_dbm)


class Uwb:
    """UWB tag ranging to fixed ``anchors`` (:class:`Anchor` list, the **true** antennas).
    ``seed`` or ``rng``: the noise generator; a cycle given its own ``rng`` draws from that
    instead. ``surveyed``: the anchors as surveyed (same ids and order; default: exact), whose
    positions the ranges report; ``delay_bias_m (A,)`` [m]: per-anchor antenna-delay bias added
    to every range (default 0). :func:`draw_anchor_errors` gives both."""

    def __init__(
        self,
        anchors: list[Anchor],
        config: UwbConfig | None = None,
        *,
        seed: int | None = 0,
        rng: np.random.Generator | None = None,
        surveyed: list[Anchor] | None = None,
        delay_bias_m: ArrayLike | None = None,
    ) -> None:
        if not anchors:
            raise ValueError("need at least one anchor")
        self.anchors = list(anchors)
        self.config = config if config is not None else UwbConfig()
        self.rng = rng if rng is not None else np.random.default_rng(seed)
        self._pos = np.array([a.position_w_m for a in self.anchors], dtype=np.float64)
        self.surveyed = list(anchors) if surveyed is None else list(surveyed)
        if [a.anchor_id for a in self.surveyed] != [a.anchor_id for a in self.anchors]:
            raise ValueError("surveyed anchors must have the true anchors' ids, in order")
        self._survey = np.array([a.position_w_m for a in self.surveyed], dtype=np.float64)
        n = len(self.anchors)
        self._delay = (np.zeros(n) if delay_bias_m is None
                       else np.asarray(delay_bias_m, dtype=np.float64).reshape(n))

    @property
    def anchor_positions_w_m(self) -> NDArray[np.float64]:
        """``(A, 3)`` true anchor positions [m, world] (a copy)."""
        return self._pos.copy()

    @property
    def surveyed_positions_w_m(self) -> NDArray[np.float64]:
        """``(A, 3)`` surveyed anchor positions [m, world], the ones the ranges report (a copy)."""
        return self._survey.copy()

    def measure_detailed(self, tag_pos_w_m: ArrayLike, rng: np.random.Generator | None = None
                         ) -> list[UwbRangeTruth]:
        """One ranging cycle from the tag at ``tag_pos_w_m (3,)`` [m, world]: the anchors that
        answered, nearest first, with ground truth. ``rng``: this cycle's noise stream
        (default: the sensor's own)."""
        cfg = self.config
        g = self.rng if rng is None else rng
        tag = np.asarray(tag_pos_w_m, dtype=np.float64).reshape(3)
        d = np.linalg.norm(self._pos - tag, axis=1)
        n = len(d)
        u = g.random((5, n))  # dropout, nlos, nlos bias, outlier, outlier offset
        z = g.standard_normal((2, n))  # range noise, rssi noise
        nlos = u[1] < cfg.nlos_prob
        bias = np.where(
            nlos, cfg.nlos_bias_min_m + (cfg.nlos_bias_max_m - cfg.nlos_bias_min_m) * u[2], 0.0
        )
        outlier = u[3] < cfg.outlier_prob
        off = cfg.outlier_min_m + (cfg.outlier_max_m - cfg.outlier_min_m) * u[4]
        r = np.where(outlier, d + off, d + bias + cfg.range_noise_std * z[0]) + self._delay
        r = np.maximum(r, 0.0)
        rssi = (
            cfg.rssi_1m_dbm
            - 10.0 * cfg.path_loss_exponent * np.log10(np.maximum(d, 0.1))
            - np.where(nlos, cfg.nlos_loss_db, 0.0)
            + cfg.rssi_std_db * z[1]
        )
        ok = (d <= cfg.max_range_m) & (u[0] >= cfg.dropout_prob)
        idx = np.flatnonzero(ok)
        idx = idx[np.argsort(d[idx], kind="stable")]
        if cfg.max_anchors is not None:
            idx = idx[: cfg.max_anchors]
        return [
            UwbRangeTruth(
                self.anchors[i].anchor_id,
                (float(self._survey[i, 0]), float(self._survey[i, 1]), float(self._survey[i, 2])),
                float(r[i]),
                float(rssi[i]),
                float(d[i]),
                bool(nlos[i]),
                bool(outlier[i]),
                float(bias[i]),
                float(self._delay[i]),
            )
            for i in idx
        ]

    def measure(self, tag_pos_w_m: ArrayLike, rng: np.random.Generator | None = None
                ) -> list[UwbRange]:
        """One ranging cycle: :class:`messages.sensors.UwbRange` per answering anchor."""
        return [m.to_range() for m in self.measure_detailed(tag_pos_w_m, rng)]

    def measure_message(
        self, tag_pos_w_m: ArrayLike, t_ns: int, tag_id: str = "tag0"
    ) -> UwbRangeSet:
        """One ranging cycle as a :class:`messages.sensors.UwbRangeSet`."""
        return UwbRangeSet(t_ns=t_ns, tag_id=tag_id, ranges=tuple(self.measure(tag_pos_w_m)))
