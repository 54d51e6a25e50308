"""Flight evaluation: a run's recording + the world -> the flight summary (``summary.json``).

Reads the simulator's truth (``SIM_TRUTH``), the stack's estimate (``STATE_ESTIMATE``), the
simulator status (``SIM_STATUS``, collisions) and the mission status (``MISSION_STATUS``,
phases) from the recording and compares the true trajectory with the *true* tunnel axis (the
section centroid of the design profile, :meth:`sim.worlds.tunnel.Tunnel.axis_point`):

* ``centring_*``: per truth sample in NAVIGATE, the section offset ``(y, z)`` of the drone
  from the axis (``centreline.world_to_section`` minus the profile centroid at that station):
  lateral / vertical RMS and max, and the combined (Euclidean) RMS / max [m]. (Spelt as the code
  spells it, e.g. ``CentringMode``; ``summary.json`` also carries them under the old
  ``centering_*`` names for one release, see :class:`FlightSummary`.)
* ``min_clearance_m``: smallest distance from the truth position (the airframe's centre) to the
  simulated world's **as-built** mesh (the lining as built and any scene item in it, not the
  design) while flying the tunnel (NAVIGATE and HOLD; take-off and landing are next to the
  floor by definition), exact to the triangles (:func:`sim.worlds.bare.closest_distance`).
* ``ekf_rmse_m``: RMS of |estimate - truth| (truth interpolated at the estimate's time) over the
  flight.
* ``distance_m``: along the axis from the take-off station to the last airborne station;
  ``mean_speed_mps``: axis distance over the NAVIGATE phase / its duration; ``flight_time_s``:
  from take-off to the landing (or the last sample).
* ``collisions``: the simulator's count (the floor at take-off and landing is not one);
  ``landed``: the mission ended LANDED.

:func:`summarise` returns a frozen :class:`FlightSummary`; ``adit mission`` wraps it in a
:class:`MissionSummary` and writes that as ``summary.json``
(:func:`services.runtime.results.write_json`). Both document their keys.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from messages import codec as _codec
from messages.mission import MissionPhase, MissionStatus
from messages.sim import SimStatus, SimTruth
from messages.state import StateEstimate
from messages.topics import MISSION_STATUS, SIM_STATUS, SIM_TRUTH, STATE_ESTIMATE
from services.runtime.results import to_jsonable
from sim.worlds.tunnel import Tunnel

SUMMARY_SCHEMA_VERSION = 1
"""Version of the ``summary.json`` layout. It goes up when a key is removed or renamed or
changes its meaning or unit (new keys do not bump it). Schema 2 drops the ``centering_*``
aliases (:data:`CENTRING_ALIASES`)."""

SUMMARY_FIELDS = ("flight_time_s", "distance_m", "mean_speed_mps", "centring_rms_m",
                  "centring_max_m", "centring_lateral_rms_m", "centring_lateral_max_m",
                  "centring_vertical_rms_m", "centring_vertical_max_m", "min_clearance_m",
                  "collisions", "ekf_rmse_m", "landed")

CENTRING_ALIASES = {f"centering_{k}": f"centring_{k}" for k in (
    "rms_m", "max_m", "lateral_rms_m", "lateral_max_m", "vertical_rms_m", "vertical_max_m")}
"""Old ``summary.json`` key -> its new name. Written as well (same value) for one release;
gone in schema 2."""

_AIRBORNE = {MissionPhase.TAKEOFF, MissionPhase.NAVIGATE, MissionPhase.HOLD, MissionPhase.LAND,
             MissionPhase.EMERGENCY_LAND}


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else math.nan


def _max(a: np.ndarray) -> float:
    return float(np.max(a)) if a.size else math.nan


class _JsonKeys:
    """Read access by ``summary.json`` key (aliases included) for code written against the
    dict: ``s["centring_rms_m"]``, ``s.get("landed")``, ``"landed" in s``. Values as in the
    file except that a missing figure stays NaN here (the file says null)."""

    def json_fields(self) -> dict[str, Any]:
        raise NotImplementedError

    def __getitem__(self, key: str) -> Any:
        return self.json_fields()[key]

    def __contains__(self, key: object) -> bool:
        return key in self.json_fields()

    def get(self, key: str, default: Any = None) -> Any:
        return self.json_fields().get(key, default)


@dataclass(frozen=True)
class SampleCounts:
    """``summary.json`` ``samples``: decoded messages the summary is based on (``truth``: the
    kept SIM_TRUTH samples, ``estimate``: STATE_ESTIMATE, ``mission_status``)."""

    truth: int
    estimate: int
    mission_status: int


@dataclass(frozen=True)
class FlightSummary(_JsonKeys):
    """A flight against the simulator's truth (see the module docstring); NaN where there is no
    data (``null`` in the file). ``summary.json`` keys, in this order:

    ``schema_version`` (:data:`SUMMARY_SCHEMA_VERSION`); ``world`` (the world's name);
    ``final_phase`` (the last mission phase, ``"none"`` without a mission status);
    ``final_reason``; ``landed`` (the mission ended LANDED); ``flight_time_s`` [s] (take-off to
    landing or the last sample); ``distance_m`` [m] (along the axis, take-off to the last
    airborne station); ``navigate_time_s`` [s] and ``navigate_distance_m`` [m] (the NAVIGATE
    phase); ``mean_speed_mps`` [m/s]; ``centring_rms_m``, ``centring_max_m`` (Euclidean section
    offset from the axis, NAVIGATE), ``centring_lateral_rms_m``, ``centring_lateral_max_m``,
    ``centring_vertical_rms_m``, ``centring_vertical_max_m`` [m]; ``min_clearance_m`` [m];
    ``collisions``; ``ekf_rmse_m`` [m]; ``samples`` (:class:`SampleCounts`); then the aliases
    ``centering_*`` = ``centring_*`` (:data:`CENTRING_ALIASES`, one release, gone in schema 2).
    """

    world: str
    final_phase: MissionPhase | None
    final_reason: str
    flight_time_s: float
    distance_m: float
    navigate_time_s: float
    navigate_distance_m: float
    mean_speed_mps: float
    centring_rms_m: float
    centring_max_m: float
    centring_lateral_rms_m: float
    centring_lateral_max_m: float
    centring_vertical_rms_m: float
    centring_vertical_max_m: float
    min_clearance_m: float
    collisions: int
    ekf_rmse_m: float
    samples: SampleCounts

    @property
    def landed(self) -> bool:
        return self.final_phase is MissionPhase.LANDED

    def json_fields(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "schema_version": SUMMARY_SCHEMA_VERSION,
            "world": self.world,
            "final_phase": self.final_phase.value if self.final_phase else "none",
            "final_reason": self.final_reason,
            "landed": self.landed,
        }
        for name in ("flight_time_s", "distance_m", "navigate_time_s", "navigate_distance_m",
                     "mean_speed_mps", "centring_rms_m", "centring_max_m",
                     "centring_lateral_rms_m", "centring_lateral_max_m",
                     "centring_vertical_rms_m", "centring_vertical_max_m", "min_clearance_m",
                     "collisions", "ekf_rmse_m", "samples"):
            d[name] = getattr(self, name)
        d.update({old: d[new] for old, new in CENTRING_ALIASES.items()})
        return d


@dataclass(frozen=True)
class MissionSummary(_JsonKeys):
    """What ``adit mission`` writes as ``<run>/summary.json``: the :class:`FlightSummary`'s
    keys at the top level (``schema_version`` first; without a flight, when the recording
    could not be evaluated, only ``schema_version`` and ``landed: false``), then:

    ``error`` (why the recording could not be evaluated, else null); ``run_dir``;
    ``wall_time_s`` [s]; ``supervisor_exit`` (the supervisor's exit status);
    ``mission_phase``, ``mission_reason``, ``mission_distance_m`` [m] (the last mission status
    seen on the bus; ``"none"`` / 0 without one); ``world_length_m`` [m] (the simulated tunnel);
    ``target_length_m`` [m] (the mission's, null without a status); ``sim_failure`` (the
    physics' error when it failed, else ``""``); ``real_time_factor`` (flight time over wall
    time, null without a flight).
    """

    flight: FlightSummary | None
    error: str | None
    run_dir: str
    wall_time_s: float
    supervisor_exit: int
    mission_phase: MissionPhase | None
    mission_reason: str
    mission_distance_m: float
    world_length_m: float
    target_length_m: float | None
    sim_failure: str
    real_time_factor: float | None

    @property
    def landed(self) -> bool:
        return self.flight is not None and self.flight.landed

    def json_fields(self) -> dict[str, Any]:
        d = (self.flight.json_fields() if self.flight is not None
             else {"schema_version": SUMMARY_SCHEMA_VERSION, "landed": False})
        d.update(error=self.error, run_dir=self.run_dir, wall_time_s=self.wall_time_s,
                 supervisor_exit=self.supervisor_exit,
                 mission_phase=self.mission_phase.value if self.mission_phase else "none",
                 mission_reason=self.mission_reason, mission_distance_m=self.mission_distance_m,
                 world_length_m=self.world_length_m, target_length_m=self.target_length_m,
                 sim_failure=self.sim_failure, real_time_factor=self.real_time_factor)
        return d


class FlightData:
    """The decoded time series a summary needs (arrays in sim time [ns])."""

    def __init__(self) -> None:
        self.truth_t: list[int] = []
        self.truth_p: list[tuple[float, float, float]] = []
        self.est_t: list[int] = []
        self.est_p: list[tuple[float, float, float]] = []
        self.status: list[MissionStatus] = []
        self.sim_status: list[SimStatus] = []

    @classmethod
    def from_recording(cls, path: str | Path, truth_stride: int = 5) -> FlightData:
        """Read ``path`` (an .mcap file or a run folder). Every ``truth_stride``-th truth
        sample is kept (the physics publishes one per tick, 250 Hz)."""
        from services.runtime.recorder.reader import open_recording

        p = Path(path)
        if p.is_dir():
            files = sorted(p.glob("*.mcap"))
            if not files:
                raise FileNotFoundError(f"no .mcap recording in {p}")
            src: Any = [str(f) for f in files]
        else:
            src = p
        data = cls()
        decoders = {SIM_TRUTH.name: _codec.codec_for(SimTruth),
                    STATE_ESTIMATE.name: _codec.codec_for(StateEstimate),
                    MISSION_STATUS.name: _codec.codec_for(MissionStatus),
                    SIM_STATUS.name: _codec.codec_for(SimStatus)}
        suffixes = {f"/{name}": name for name in decoders}
        n_truth = 0
        rec = open_recording(src)
        try:
            for m in rec.messages():
                name = next((v for k, v in suffixes.items() if m.key.endswith(k)), None)
                if name is None:
                    continue
                if name == SIM_TRUTH.name:
                    n_truth += 1
                    if (n_truth - 1) % truth_stride:
                        continue
                try:
                    msg = decoders[name].decode(m.payload)
                except _codec.DecodeError:
                    continue
                data.add(msg)
        finally:
            rec.close()
        return data

    def add(self, msg: Any) -> None:
        if isinstance(msg, SimTruth):
            self.truth_t.append(msg.t_ns)
            self.truth_p.append(msg.pos_w_m)
        elif isinstance(msg, StateEstimate):
            self.est_t.append(msg.t_ns)
            self.est_p.append(msg.pos_w_m)
        elif isinstance(msg, MissionStatus):
            self.status.append(msg)
        elif isinstance(msg, SimStatus):
            self.sim_status.append(msg)

    def extend(self, msgs: Iterable[Any]) -> FlightData:
        for m in msgs:
            self.add(m)
        return self


def phase_intervals(status: list[MissionStatus],
                    end_ns: int) -> list[tuple[MissionPhase, int, int]]:
    """``(phase, start_ns, end_ns)`` runs of the mission phase, in time order."""
    out: list[tuple[MissionPhase, int, int]] = []
    for s in sorted(status, key=lambda s: s.t_ns):
        if out and out[-1][0] is s.phase:
            continue
        if out:
            out[-1] = (out[-1][0], out[-1][1], s.t_ns)
        out.append((s.phase, s.t_ns, end_ns))
    return out


def _mask(t: np.ndarray, runs: list[tuple[MissionPhase, int, int]],
          phases: set[MissionPhase]) -> np.ndarray:
    m = np.zeros(len(t), dtype=bool)
    for phase, a, b in runs:
        if phase in phases:
            m |= (t >= a) & (t < b)
    return m


def _clearance(world: Tunnel, p: np.ndarray) -> np.ndarray:
    """Distance [m] from each truth position ``(N, 3)`` to the world's **as-built** mesh (its
    lining and any scene items: a contact wire, a parked vehicle), exact to the surface."""
    from sim.worlds.bare import closest_distance

    return closest_distance(world.mesh, p)


def summarise(data: FlightData, world: Tunnel) -> FlightSummary:
    """The flight summary (see the module docstring); NaN where there is no data."""
    tt = np.asarray(data.truth_t, dtype=np.int64)
    tp = np.asarray(data.truth_p, dtype=np.float64).reshape(-1, 3)
    order = np.argsort(tt, kind="stable")
    tt, tp = tt[order], tp[order]
    end_ns = int(tt[-1]) if len(tt) else max((s.t_ns for s in data.status), default=0)
    runs = phase_intervals(data.status, end_ns)
    air = _mask(tt, runs, _AIRBORNE)
    nav = _mask(tt, runs, {MissionPhase.NAVIGATE})
    final = runs[-1][0] if runs else None
    takeoff = next((a for ph, a, _ in runs if ph is MissionPhase.TAKEOFF), None)
    landed_at = next((a for ph, a, _ in runs if ph in (MissionPhase.LANDED,
                                                       MissionPhase.ABORTED)), None)
    if takeoff is not None:
        flight_time_s = ((landed_at if landed_at is not None else end_ns) - takeoff) / 1e9
    else:
        flight_time_s = 0.0
    s_all, yz_all = (world.centreline.world_to_section(tp) if len(tp)
                     else (np.empty(0), np.empty((0, 2))))
    if world.profiles is not None and len(s_all):
        axis = world.profiles.centroid_at(s_all)
    else:
        axis = np.zeros_like(yz_all)
    off = yz_all - axis
    if air.any():
        sa = s_all[air]
        distance_m = float(sa[-1] - sa[0])
    else:
        distance_m = 0.0
    nav_runs = [(a, b) for ph, a, b in runs if ph is MissionPhase.NAVIGATE]
    if nav.any() and nav_runs:
        sn = s_all[nav]
        nav_time = sum(b - a for a, b in nav_runs) / 1e9
        nav_dist = float(sn[-1] - sn[0])
        speed = float((sn[-1] - sn[0]) / nav_time) if nav_time > 0 else math.nan
        o = off[nav]
        r = np.linalg.norm(o, axis=1)
        centring = (_rms(r), _max(r), _rms(o[:, 0]), _max(np.abs(o[:, 0])), _rms(o[:, 1]),
                    _max(np.abs(o[:, 1])))
    else:
        nav_time, nav_dist, speed = 0.0, 0.0, math.nan
        centring = (math.nan,) * 6
    cruise = _mask(tt, runs, {MissionPhase.NAVIGATE, MissionPhase.HOLD})
    clear = _clearance(world, tp[cruise]) if cruise.any() else np.empty(0)
    et = np.asarray(data.est_t, dtype=np.int64)
    ep = np.asarray(data.est_p, dtype=np.float64).reshape(-1, 3)
    ekf_rmse = math.nan
    if len(et) and len(tt) >= 2:
        inside = (et >= tt[0]) & (et <= tt[-1])
        if takeoff is not None:
            inside &= _mask(et, runs, _AIRBORNE)
        et, ep = et[inside], ep[inside]
        if len(et):
            ti = np.column_stack([np.interp(et, tt, tp[:, k]) for k in range(3)])
            ekf_rmse = _rms(np.linalg.norm(ep - ti, axis=1))
    return FlightSummary(
        world=world.name, final_phase=final,
        final_reason=data.status[-1].reason if data.status else "",
        flight_time_s=flight_time_s, distance_m=distance_m, navigate_time_s=nav_time,
        navigate_distance_m=nav_dist, mean_speed_mps=speed,
        centring_rms_m=centring[0], centring_max_m=centring[1],
        centring_lateral_rms_m=centring[2], centring_lateral_max_m=centring[3],
        centring_vertical_rms_m=centring[4], centring_vertical_max_m=centring[5],
        min_clearance_m=float(np.min(clear)) if clear.size else math.nan,
        collisions=int(max((s.collisions for s in data.sim_status), default=0)),
        ekf_rmse_m=ekf_rmse,
        samples=SampleCounts(len(tt), len(data.est_t), len(data.status)))


def evaluate_run(path: str | Path, world: Tunnel) -> FlightSummary:
    return summarise(FlightData.from_recording(path), world)


def format_summary(summary: FlightSummary | MissionSummary) -> str:
    """The summary as an aligned two-column table (the ``summary.json`` keys), and a line
    naming the old-spelling aliases the file carries too."""
    d = summary.json_fields()
    rows = []
    for k in (*SUMMARY_FIELDS, "navigate_distance_m", "navigate_time_s", "final_phase",
              "final_reason"):
        if k not in d:
            continue
        v = d[k]
        if isinstance(v, float):
            v = f"{v:.3f}"
        rows.append((k, str(v)))
    width = max(len(k) for k, _ in rows)
    lines = [f"  {k:<{width}}  {v}" for k, v in rows]
    if any(k in d for k in CENTRING_ALIASES):
        lines.append(f"  (summary.json also has {', '.join(CENTRING_ALIASES)}: the old "
                     f"spelling, until schema 2)")
    return "\n".join(lines)


def json_ready(obj: Any) -> Any:
    """JSON-ready data: a summary via its ``summary.json`` keys, NaN/inf -> None, recursively
    (strict JSON; :func:`services.runtime.results.to_jsonable`)."""
    return to_jsonable(obj)
