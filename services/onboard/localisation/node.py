"""``localisation``: the UWB/IMU EKF on the bus (a thin shell over :mod:`.core`).

Inputs: ``imu`` (:data:`~messages.topics.IMU`, the simulated IMU; on the vehicle remap it to
:data:`~messages.topics.FCU_IMU`), ``attitude`` (:data:`~messages.topics.FCU_ATTITUDE`, the
flight controller's attitude, an input of the filter, not a state) and ``ranges``
(:data:`~messages.topics.UWB_RANGES`). Output: ``estimate``
(:data:`~messages.topics.STATE_ESTIMATE`) at the IMU rate (every sample, or decimated to
``output_rate_hz``), its ``health`` the core's.

* **Attitude is required.** An IMU sample before any FCU attitude, or with the last attitude
  older than ``attitude_max_age_s`` (by the stamps), is not used (counters
  ``imu_without_attitude`` / ``imu_attitude_stale``) and the service is DEGRADED: better no
  estimate (downstream sees it stop) than one integrated with a guessed attitude.
* **Initialisation** (``init_mode``): ``given_pose`` (default) initialises at the first usable
  IMU sample at ``initial_pos_w_m`` with ``initial_pos_std_m``, at rest
  (``initial_vel_std_mps``) -- the mission starts on the
  tunnel floor at a surveyed take-off point; ``multilateration`` initialises from the first
  range set that multilaterates, with ``initial_pos_w_m`` as the guess (its height breaks the
  mirror ambiguity of anchors at one height). ``align_fcu_yaw``: the FCU heading at
  initialisation is taken to be ``initial_yaw_rad`` and that yaw offset is applied to every
  FCU attitude (for an FCU whose heading is not in the tunnel frame); off by default (the
  simulated FCU reports attitude in the world frame).
* **Time order.** Range sets stamped ahead of the filter are held until the IMU stream reaches
  their stamp (at most ``max_pending_range_sets``, oldest dropped: ``range_sets_dropped``), so
  an early range set never makes the filter drop IMU samples as out of order; late ones are
  fused at once (the core drops those older than its ``max_range_age_s``).
* **Surveyed anchors** (``anchors``, optional ``[[id, [x, y, z]], ...]``): when given, each
  range's anchor position is replaced by the surveyed one and ranges to unknown anchors are
  dropped (``ranges_unknown_anchor``); otherwise the position each range carries is used.
* **Axis offsets** (``axis``, off by default): each navigator
  :class:`~messages.navigation.AxisOffset` (the body's place in the measured cross-section) is
  turned into the body's offset from the *design* axis along the section's left/up unit vectors
  at the estimate's station, moved from the scan time to the filter time by the filter's own
  motion, and fused by the core (an :class:`~services.onboard.localisation.core.AxisOffsetEvent`,
  2-dof gate). UWB anchors at
  one height leave the height nearly unobservable; the section makes it (and the lateral
  offset) a direct measurement. Counters ``axis_offsets_fused`` / ``_gated`` / ``_stale`` /
  ``_invalid`` / ``_before_init``.
* **Crash-only** (``checkpoint``): the node keeps its latest state (position, velocity, bias,
  their covariances, the FCU yaw offset) in ``<run dir>/<service>.state.json``, rewritten
  atomically every ``checkpoint_period_s`` of filter time. A restarted node (the supervisor's
  ``on-failure``) finds it and, at its first usable IMU sample, initialises from it instead of
  the given pose: the position carried over the gap at the checkpoint's velocity, its
  covariance grown by the gap (``resume_accel_std_mps2``), then the sensors correct it. A
  checkpoint older than ``resume_max_age_s`` (or from the future: another run) is ignored.
  The file, not the bus, keeps it: Zenoh pub/sub has no late-joiner history and nothing else
  on the vehicle holds the estimate's covariance (counters ``resumed``, ``checkpoints``).
* **Non-finite guard**: the core rejects implausible IMU samples and ranges (``imu_implausible``,
  ``ranges_implausible``) and resets on a non-finite state (``nonfinite_resets``; the health is
  then LOST until fixes shrink the opened covariance, logged).
* Service state mirrors the estimate health: HEALTHY -> RUNNING, DEGRADED -> DEGRADED,
  LOST -> FAILED; DEGRADED while not yet initialised.

Counters: the core's :class:`~services.onboard.localisation.core.LocalisationStats` under their own
names (``ranges_accepted``, ``ranges_gated``, ``imu_out_of_order``, ...), plus ``published``
and the ones above.
"""

from __future__ import annotations

import bisect
import contextlib
import dataclasses
import enum
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from domain.design import TunnelDesign
from domain.frames import wrap_pi
from domain.world import WorldSpec, design_for
from messages.common import EstimateHealth, ServiceState
from messages.control import AttitudeState
from messages.navigation import AxisOffset
from messages.rotation import quat_mul, yaw_of_quat
from messages.sensors import ImuSample, UwbRangeSet
from messages.topics import FCU_ATTITUDE, IMU, NAV_AXIS_OFFSET, STATE_ESTIMATE, UWB_RANGES
from services.onboard.localisation.core import (
    AttitudeEvent,
    AxisOffsetEvent,
    ImuEvent,
    InitialiseEvent,
    LocalisationCore,
    LocalisationParams,
    LocalisationStats,
    LocalisationStatus,
    MultilaterationEvent,
    RangesEvent,
)
from services.onboard.localisation.heading import HeadingCore, HeadingParams, HeadingVerdict
from services.runtime.service import Service

__all__ = ["AxisFusionConfig", "InitMode", "LocalisationNode", "LocalisationNodeConfig"]

_STATS = tuple(f.name for f in dataclasses.fields(LocalisationStats))
_SERVICE_STATE = {EstimateHealth.HEALTHY: ServiceState.RUNNING,
                  EstimateHealth.DEGRADED: ServiceState.DEGRADED,
                  EstimateHealth.LOST: ServiceState.FAILED}


class InitMode(enum.StrEnum):
    GIVEN_POSE = "given_pose"
    MULTILATERATION = "multilateration"


def _default_ekf() -> LocalisationParams:
    return LocalisationParams()


@dataclass(frozen=True)
class AxisFusionConfig:
    """Fusing the navigator's axis offsets (``axis_offset``) against the tunnel's design axis.

    * ``enabled``: subscribe and fuse (off: the input is not even subscribed). The offsets are
      measured from the design axis (centreline + centroid of the design profile) of the
      profile's ``[world]`` (:func:`domain.world.design_for`: the built-in highway design, or
      for a real tunnel ``kind = "file"`` with its design centreline and profile files); a
      world without a design (the mine drift, a bare mesh) cannot have it enabled;
    * ``design_std_m`` [m]: as-built vs design tolerance, added in quadrature to each offset's
      own 1-sigma;
    * ``max_age_s`` [s]: an offset whose scan is older than this (filter time) is dropped;
    * ``observe_heading``: each offset's measured axis direction against the design's is a
      heading fix (:mod:`~services.onboard.localisation.heading`): the FCU's yaw drifts with no
      magnetometer underground, and the estimate flies on the FCU attitude rotated by the
      observed offset; ``heading``: that filter's tuning (sub-table ``[...axis.heading]``).
    """

    enabled: bool = False
    design_std_m: float = 0.03
    max_age_s: float = 0.5
    observe_heading: bool = True
    heading: HeadingParams = field(default_factory=HeadingParams)

    def __post_init__(self) -> None:
        if self.design_std_m < 0 or self.max_age_s <= 0:
            raise ValueError("need design_std_m >= 0 and max_age_s > 0")


@dataclass(frozen=True)
class LocalisationNodeConfig:
    """``localisation`` parameters.

    * ``core``: the filter (:class:`~services.onboard.localisation.core.LocalisationParams`; TOML
      sub-table ``[services.<name>.params.core]``);
    * ``init_mode``, ``initial_pos_w_m`` [m], ``initial_yaw_rad`` [rad],
      ``initial_pos_std_m`` [m], ``initial_vel_std_mps`` [m/s] (given pose: at rest
      on the pad), ``align_fcu_yaw``: see the module docstring;
    * ``output_rate_hz`` [Hz]: 0 publishes every IMU sample, else at most about this rate;
    * ``attitude_max_age_s`` [s]; ``imu_queue_depth`` (deep: 250 Hz must never drop);
      ``max_pending_range_sets``; ``anchors``: optional survey; ``frame_id`` of the output;
    * ``axis``: the LiDAR axis-offset fusion (:class:`AxisFusionConfig`, sub-table
      ``[services.<name>.params.axis]``);
    * ``world``: the profile's ``[world]`` (the tunnel whose design the axis fusion uses; set
      by the profile, not here).
    """

    core: LocalisationParams = field(default_factory=_default_ekf)
    init_mode: InitMode = InitMode.GIVEN_POSE
    initial_pos_w_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_yaw_rad: float = 0.0
    initial_pos_std_m: float = 0.2
    initial_vel_std_mps: float = 0.1
    align_fcu_yaw: bool = False
    output_rate_hz: float = 0.0
    attitude_max_age_s: float = 0.5
    imu_queue_depth: int = 500
    max_pending_range_sets: int = 20
    anchors: tuple[tuple[str, tuple[float, float, float]], ...] = ()
    frame_id: str = "world"
    axis: AxisFusionConfig = field(default_factory=AxisFusionConfig)
    world: WorldSpec = field(default_factory=WorldSpec)
    checkpoint: bool = True
    """Keep the latest state in the run folder and resume from it after a restart."""
    checkpoint_period_s: float = 0.1
    resume_max_age_s: float = 30.0
    resume_accel_std_mps2: float = 2.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "init_mode", InitMode(self.init_mode))  # a plain str too
        if min(self.checkpoint_period_s, self.resume_max_age_s,
               self.resume_accel_std_mps2) <= 0:
            raise ValueError("checkpoint_period_s, resume_max_age_s and resume_accel_std_mps2 "
                             "must be positive")
        if self.axis.enabled and not self.world.has_design:
            raise ValueError(f"axis fusion needs a tunnel design, and the {self.world.kind} "
                             "world has none (give design files, or disable axis)")
        if self.output_rate_hz < 0:
            raise ValueError("output_rate_hz must be >= 0 (0: every IMU sample)")
        if min(self.initial_pos_std_m, self.initial_vel_std_mps, self.attitude_max_age_s) <= 0:
            raise ValueError("initial_pos_std_m, initial_vel_std_mps and attitude_max_age_s "
                             "must be positive")
        if self.imu_queue_depth < 10 or self.max_pending_range_sets < 1:
            raise ValueError("need imu_queue_depth >= 10 and max_pending_range_sets >= 1")
        ids = [a[0] for a in self.anchors]
        if len(set(ids)) != len(ids):
            raise ValueError("anchors: duplicate anchor id")



class LocalisationNode(Service[LocalisationNodeConfig]):
    """UWB/IMU EKF fed from the bus (see the module docstring)."""

    Config = LocalisationNodeConfig
    inputs = {"imu": IMU, "attitude": FCU_ATTITUDE, "ranges": UWB_RANGES,
              "axis_offset": NAV_AXIS_OFFSET}
    outputs = {"estimate": STATE_ESTIMATE}

    def setup(self) -> None:
        cfg = self.config
        self.core = LocalisationCore(cfg.core)
        self._survey = {aid: tuple(float(c) for c in pos) for aid, pos in cfg.anchors}
        self._attitude: AttitudeState | None = None
        self._yaw_offset: tuple[float, float, float, float] | None = None
        self._pending: list[tuple[int, int, UwbRangeSet]] = []  # (t_ns, seq, set), sorted
        self._seq = 0
        self._period_ns = round(1e9 / cfg.output_rate_hz) if cfg.output_rate_hz > 0 else 0
        self._next_pub_ns: int | None = None
        self._pub = self.publisher("estimate")
        self.subscribe("imu", self._on_imu, depth=cfg.imu_queue_depth)
        self.subscribe("attitude", self._on_attitude, depth=200)
        self.subscribe("ranges", self._on_ranges, depth=50)
        self._design: TunnelDesign | None = None
        self._heading: HeadingCore | None = None
        if cfg.axis.enabled:
            self._design = design_for(cfg.world)
            self.subscribe("axis_offset", self._on_axis_offset, depth=20)
            if cfg.axis.observe_heading:
                self._heading = HeadingCore(cfg.axis.heading)
        self._ckpt_path: Path | None = None
        self._ckpt_next_ns: int | None = None
        self._resume: dict[str, Any] | None = None
        if cfg.checkpoint and self.ctx.run_dir is not None:
            self._ckpt_path = Path(self.ctx.run_dir) / f"{self.name}.state.json"
            self._resume = _read_checkpoint(self._ckpt_path)
            if self._resume is not None:
                self.log.info(f"found a checkpoint at t = {self._resume['t_ns'] * 1e-9:.3f} s: "
                              "resuming from it at the first IMU sample")
        self.set_state(ServiceState.DEGRADED, "waiting for initialisation")

    # ------------------------------------------------------------------ crash-only

    def _try_resume(self, t_ns: int) -> bool:
        """Initialise from the checkpoint (see the module docstring); False: none usable."""
        ck, self._resume = self._resume, None
        if ck is None:
            return False
        gap_s = (t_ns - int(ck["t_ns"])) * 1e-9
        if not 0.0 <= gap_s <= self.config.resume_max_age_s:
            self.log.warning(f"checkpoint {gap_s:.3f} s from the first IMU sample: ignored")
            return False
        pos = np.asarray(ck["pos_w_m"], float)
        vel = np.asarray(ck["vel_w_mps"], float)
        acc = self.config.resume_accel_std_mps2
        grow = (0.5 * acc * gap_s * gap_s) ** 2
        cov = np.asarray(ck["pos_cov_w_m2"], float).reshape(3, 3) + np.eye(3) * grow
        vel_std = math.sqrt(max(float(np.max(np.diag(
            np.asarray(ck["vel_cov_w_m2ps2"], float).reshape(3, 3)))), 0.0)) + acc * gap_s
        if ck.get("heading") is not None and self._heading is not None:
            self._heading.x = np.asarray(ck["heading"], dtype=float).reshape(2)
        if ck.get("yaw_offset") is not None:
            self._yaw_offset = tuple(float(v) for v in ck["yaw_offset"])  # type: ignore[assignment]
            if self._attitude is not None:
                self.core.step(AttitudeEvent(self._q_world(self._attitude)))
        self.core.step(InitialiseEvent(t_ns, pos + vel * gap_s, cov, vel, vel_std,
                                       ck["accel_bias_b_mps2"]))
        self.counters["resumed"] += 1
        self.log.warning(f"resumed from the checkpoint of t = {int(ck['t_ns']) * 1e-9:.3f} s "
                         f"(gap {gap_s:.3f} s) at {np.round(pos + vel * gap_s, 3).tolist()}")
        return True

    def _checkpoint(self, st: Any) -> None:
        if self._ckpt_path is None:
            return
        if self._ckpt_next_ns is not None and st.t_ns < self._ckpt_next_ns:
            return
        self._ckpt_next_ns = st.t_ns + round(self.config.checkpoint_period_s * 1e9)
        data = {"t_ns": int(st.t_ns), "pos_w_m": st.pos_w_m.tolist(),
                "vel_w_mps": st.vel_w_mps.tolist(),
                "accel_bias_b_mps2": st.accel_bias_b_mps2.tolist(),
                "pos_cov_w_m2": st.pos_cov_w_m2.reshape(9).tolist(),
                "vel_cov_w_m2ps2": st.vel_cov_w_m2ps2.reshape(9).tolist(),
                "yaw_offset": None if self._yaw_offset is None else list(self._yaw_offset),
                "heading": None if self._heading is None else [float(v) for v in
                                                                self._heading.x]}
        tmp = self._ckpt_path.with_suffix(".tmp")
        try:
            tmp.write_text(json.dumps(data))
            os.replace(tmp, self._ckpt_path)  # atomic: a kill leaves the old or the new one
            self.counters["checkpoints"] += 1
        except OSError as exc:
            self.counters["checkpoint_errors"] += 1
            self.last_error = f"checkpoint: {exc}"

    # ------------------------------------------------------------------ inputs

    def _q_world(self, att: AttitudeState) -> tuple[float, ...]:
        """The FCU attitude in the world: the initial alignment (``align_fcu_yaw``), then the
        observed heading offset at the attitude's time (``axis.observe_heading``)."""
        q: tuple[float, ...] = att.q_wb
        if self._yaw_offset is not None:
            q = tuple(float(v) for v in quat_mul(self._yaw_offset, q))
        if self._heading is not None:
            d = self._heading.remember(att.t_ns)
            q = tuple(float(v) for v in quat_mul(
                (0.0, 0.0, math.sin(0.5 * d), math.cos(0.5 * d)), q))
        return q

    def _on_attitude(self, msg: AttitudeState) -> None:
        self._attitude = msg
        self.core.step(AttitudeEvent(self._q_world(msg)))

    def _attitude_ok(self, t_ns: int) -> bool:
        att = self._attitude
        if att is None:
            self.counters["imu_without_attitude"] += 1
            self.set_state(ServiceState.DEGRADED, "no FCU attitude yet")
            return False
        if abs(t_ns - att.t_ns) > self.config.attitude_max_age_s * 1e9:
            self.counters["imu_attitude_stale"] += 1
            self.set_state(ServiceState.DEGRADED, "FCU attitude stale")
            return False
        return True

    def _align_yaw(self) -> None:
        cfg = self.config
        if not cfg.align_fcu_yaw or self._attitude is None:
            return
        d = cfg.initial_yaw_rad - yaw_of_quat(self._attitude.q_wb)
        self._yaw_offset = (0.0, 0.0, math.sin(0.5 * d), math.cos(0.5 * d))
        self.core.step(AttitudeEvent(self._q_world(self._attitude)))

    def _on_imu(self, msg: ImuSample) -> None:
        if not self._attitude_ok(msg.t_ns):
            return
        core = self.core
        if not core.initialised and self._try_resume(msg.t_ns):
            pass
        elif not core.initialised:
            if self.config.init_mode is InitMode.GIVEN_POSE:
                self._align_yaw()
                std = self.config.initial_pos_std_m
                core.step(InitialiseEvent(
                    msg.t_ns, self.config.initial_pos_w_m,
                    [[std * std, 0, 0], [0, std * std, 0], [0, 0, std * std]],
                    vel_std_mps=self.config.initial_vel_std_mps))
                self.log.info(f"initialised at the given pose {self.config.initial_pos_w_m}")
            else:
                core.step(ImuEvent(msg))  # keeps the specific force for the first step
                self.counters["waiting_for_init"] += 1
                self._sync_stats()
                return
        self._apply_pending(msg.t_ns, inclusive=False)
        out = core.step(ImuEvent(msg))
        self._apply_pending(msg.t_ns, inclusive=True)
        self._sync_stats()
        st = out.state
        if out.status is LocalisationStatus.RESET:
            self.log.warning(f"non-finite state at t = {msg.t_ns * 1e-9:.3f} s: reset to the "
                             f"last finite one ({self.core.stats.nonfinite_resets} so far)")
        if out.status is not LocalisationStatus.UPDATED or st is None:
            return  # dropped (out of order, implausible) or reset
        if self._period_ns:
            if self._next_pub_ns is not None and msg.t_ns < self._next_pub_ns:
                return
            nxt = (msg.t_ns if self._next_pub_ns is None else self._next_pub_ns) + self._period_ns
            self._next_pub_ns = nxt if nxt > msg.t_ns else msg.t_ns + self._period_ns
        self._pub.publish(st.to_message(self.config.frame_id))
        self.counters["published"] += 1
        self._checkpoint(st)
        self._mirror_health(st.health)

    def _on_ranges(self, msg: UwbRangeSet) -> None:
        msg = self._surveyed(msg)
        core = self.core
        if not core.initialised:
            if self.config.init_mode is InitMode.MULTILATERATION and self._attitude is not None:
                self._align_yaw()
                init = core.step(MultilaterationEvent(msg, self.config.initial_pos_w_m))
                if init.status is LocalisationStatus.INITIALISED:
                    self.log.info(f"initialised by multilateration at {core.state().pos_w_m}")
                else:
                    self.counters["init_failed"] += 1
            else:
                self.counters["ranges_before_init"] += 1
            self._sync_stats()
            return
        t0 = core.t_ns
        if t0 is not None and msg.t_ns <= t0:
            self._fuse(msg)
            return
        bisect.insort(self._pending, (msg.t_ns, self._seq, msg))
        self._seq += 1
        while len(self._pending) > self.config.max_pending_range_sets:
            self._pending.pop(0)
            self.counters["range_sets_dropped"] += 1

    def _on_axis_offset(self, msg: AxisOffset) -> None:
        core, design, cfg = self.core, self._design, self.config.axis
        assert design is not None
        if not core.initialised or core.t_ns is None:
            self.counters["axis_offsets_before_init"] += 1
            return
        if core.t_ns - msg.t_ns > round(cfg.max_age_s * 1e9):
            self.counters["axis_offsets_stale"] += 1
            return
        vals = (msg.offset_left_m, msg.offset_up_m, msg.std_left_m, msg.std_up_m,
                msg.heading_rad, *msg.pos_w_m)
        if not all(math.isfinite(v) for v in vals) or min(msg.std_left_m, msg.std_up_m) <= 0:
            self.counters["axis_offsets_invalid"] += 1
            return
        p_now = np.asarray(core.state().pos_w_m, dtype=np.float64)
        # body - section centre at the scan (level frame -> world), carried to now by the
        # filter's own motion since the scan (the scan is up to a few tenths of a second old)
        psi = msg.heading_rad
        d_w = (msg.offset_left_m * np.array([-math.sin(psi), math.cos(psi), 0.0])
               + msg.offset_up_m * np.array([0.0, 0.0, 1.0])
               + p_now - np.asarray(msg.pos_w_m, dtype=np.float64))
        s, _ = design.world_to_section(p_now[None, :])
        axis_point, left_w, up_w = design.section_basis(float(s[0]))
        var = np.array([msg.std_left_m, msg.std_up_m]) ** 2 + cfg.design_std_m ** 2
        fix = core.step(AxisOffsetEvent(core.t_ns, (float(left_w @ d_w), float(up_w @ d_w)),
                                         np.diag(var), axis_point, left_w, up_w))
        ok = fix.status is LocalisationStatus.UPDATED
        self.counters["axis_offsets_fused" if ok else "axis_offsets_gated"] += 1
        if self._heading is not None and msg.std_axis_yaw_rad > 0.0:
            self._observe_heading(msg, design)
        self._sync_stats()

    def _observe_heading(self, msg: AxisOffset, design: TunnelDesign) -> None:
        """The measured axis direction against the design's at the fit's station: the offset
        the scan's attitude should have had (see :mod:`.heading`); the attitude is re-applied
        with the corrected offset."""
        heading = self._heading
        assert heading is not None
        if not math.isfinite(msg.axis_yaw_rad) or not math.isfinite(msg.axis_yaw_ahead_m):
            self.counters["heading_invalid"] += 1
            return
        psi = msg.heading_rad
        p_fix = np.asarray(msg.pos_w_m, dtype=np.float64) + msg.axis_yaw_ahead_m * np.array(
            [math.cos(psi), math.sin(psi), 0.0])
        s, _ = design.world_to_section(p_fix[None, :])
        _, left_w, up_w = design.section_basis(float(s[0]))
        t_w = np.cross(left_w, up_w)  # the design axis' direction (x = y cross z)
        psi_design = math.atan2(float(t_w[1]), float(t_w[0]))
        used = heading.offset_at(msg.t_ns)
        z = used - wrap_pi(msg.axis_yaw_rad - psi_design)
        verdict = heading.update(msg.t_ns, z, msg.std_axis_yaw_rad)
        self.counters[f"heading_{verdict.value}"] += 1
        if verdict is HeadingVerdict.RESET:
            self.log.warning(f"heading offset re-opened at {math.degrees(z):.2f} deg after "
                             f"{heading.p.reset_after} gated fixes")
        if verdict in (HeadingVerdict.FUSED, HeadingVerdict.RESET) and self._attitude is not None:
            self.core.step(AttitudeEvent(self._q_world(self._attitude)))
        self.counters["heading_offset_mdeg"] = round(math.degrees(heading.offset()) * 1000)

    def _surveyed(self, msg: UwbRangeSet) -> UwbRangeSet:
        if not self._survey:
            return msg
        out = []
        for r in msg.ranges:
            pos = self._survey.get(r.anchor_id)
            if pos is None:
                self.counters["ranges_unknown_anchor"] += 1
                continue
            out.append(dataclasses.replace(r, anchor_pos_w_m=pos))
        return dataclasses.replace(msg, ranges=tuple(out))

    def _apply_pending(self, t_ns: int, *, inclusive: bool) -> None:
        while self._pending and (self._pending[0][0] < t_ns or
                                 (inclusive and self._pending[0][0] == t_ns)):
            self._fuse(self._pending.pop(0)[2])

    def _fuse(self, msg: UwbRangeSet) -> None:
        verdicts = self.core.step(RangesEvent(msg)).verdicts
        if any(v.reason == "init" for v in verdicts):
            self.log.warning("re-initialised from multilateration (persistent rejection)")
        self._sync_stats()

    # ------------------------------------------------------------------ outputs

    def _sync_stats(self) -> None:
        stats, counters = self.core.stats, self.counters
        for name in _STATS:
            counters[name] = getattr(stats, name)

    def _mirror_health(self, health: EstimateHealth) -> None:
        state = _SERVICE_STATE[health]
        reason = "" if health is EstimateHealth.HEALTHY else f"estimate {health.value}"
        self.set_state(state, reason)


def _read_checkpoint(path: Path) -> dict[str, Any] | None:
    """The checkpoint at ``path``, or None (absent, unreadable or not finite)."""
    with contextlib.suppress(FileNotFoundError):
        try:
            data = json.loads(path.read_text())
            vals = [data["t_ns"], *data["pos_w_m"], *data["vel_w_mps"],
                    *data["accel_bias_b_mps2"], *data["pos_cov_w_m2"], *data["vel_cov_w_m2ps2"]]
            if all(math.isfinite(float(v)) for v in vals) and len(vals) == 1 + 9 + 18:
                return data  # type: ignore[no-any-return]
        except (OSError, ValueError, KeyError, TypeError):
            pass
    return None
