"""Score the anomaly list against the anomalies a simulated world was built with (evaluation
only: the detector never sees them).

The truth is the world's export (:func:`sim.worlds.asbuilt.write_as_built`, read here from the
file, never from the simulator): ``<name>_anomalies.json`` lists every pocket of the as-built
lining, injected (spalls, bulges: flat-floored) or generated (over-/under-break: raised-cosine
dishes), with its station [m], polar angle [deg] about the design centroid (0 left wall, 90
crown, 180 right wall, -90 floor), diameter [m] and depth [m] (+ beyond the design line).

**Matching** (:func:`score_anomalies`): the detected pockets (spall, over-break pocket,
under-break pocket; not the tolerance zones nor the station findings) and the true features
are paired one to one, nearest centres first, when the true centre lies inside the detection's
station and perimeter range widened by ``tol_m`` and the two have the same sign.

**Figures**, for the features at least ``min_depth_m`` deep (|depth|):

* precision: detections that deep matched to *any* true feature (a shallower true feature found
  is not a false alarm) over all detections that deep;
* recall: true features that deep matched over all true features that deep;
* depth error: detected depth minus true depth (the floor of a flat-floored feature, the centre
  of a dish) [m];
* size error: the detection's length and width against the true size at half depth (what the
  detector measures: 0.9 of the diameter for a flat-floored feature with its cosine rim over
  the outer 20 %, half the diameter for a raised-cosine dish), the larger of the two [m];
* centre error: distance between the detection box's centre and the true centre on the
  unrolled lining [m].
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from domain.errors import MalformedWorldFileError, check_readable
from services.inspection.analysis.anomalies import Anomaly, AnomalyKind
from services.inspection.analysis.geometry import DesignSection

__all__ = ["AnomalyScore", "MatchedAnomaly", "TrueAnomaly", "find_truth_anomalies",
           "read_true_anomalies", "score_anomalies"]

POCKET_KINDS = (AnomalyKind.SPALL, AnomalyKind.OVERBREAK_POCKET, AnomalyKind.UNDERBREAK_POCKET)
HALF_DEPTH_SIZE = {"flat": 0.9, "raised_cosine": 0.5}
"""Size at half depth over the diameter, per true shape (see the module docstring)."""


@dataclass(frozen=True)
class TrueAnomaly:
    """One feature of the simulated as-built lining (see the module docstring)."""

    station_m: float
    angle_deg: float
    diameter_m: float
    depth_m: float
    kind: str
    injected: bool = False
    shape: str = "raised_cosine"

    @property
    def half_depth_size_m(self) -> float:
        return HALF_DEPTH_SIZE.get(self.shape, 0.5) * self.diameter_m


def read_true_anomalies(path: str | Path, bore: str = "main") -> list[TrueAnomaly]:
    """The features of ``bore`` in a world export's ``<name>_anomalies.json``."""
    path = check_readable(path)
    try:
        rows = json.loads(path.read_text(encoding="utf-8"))["anomalies"]
        return [TrueAnomaly(float(r["station_m"]), float(r["angle_deg"]),
                            float(r["diameter_m"]), float(r["depth_m"]), str(r["kind"]),
                            bool(r.get("injected", False)),
                            str(r.get("shape", "flat" if r.get("injected") else
                                      "raised_cosine")))
                for r in rows if r.get("bore", "main") == bore]
    except (KeyError, TypeError, ValueError) as exc:
        raise MalformedWorldFileError(path, f"not an anomaly list: {exc}") from exc


def find_truth_anomalies(truth_dir: str | Path | None) -> Path | None:
    """``<name>_anomalies.json`` in a ground-truth folder, or ``None``."""
    if truth_dir is None or not Path(truth_dir).is_dir():
        return None
    found = sorted(Path(truth_dir).glob("*_anomalies.json"))
    return found[0] if len(found) == 1 else None


@dataclass(frozen=True)
class MatchedAnomaly:
    detected: Anomaly
    truth: TrueAnomaly
    depth_error_m: float
    size_error_m: float
    centre_error_m: float


@dataclass(frozen=True)
class AnomalyScore:
    """The figures of the module docstring; ``None`` where there is nothing to count."""

    min_depth_m: float
    n_true: int
    n_detected: int
    precision: float | None
    recall: float | None
    matched: tuple[MatchedAnomaly, ...]
    missed: tuple[TrueAnomaly, ...]
    false_alarms: tuple[Anomaly, ...]

    def _stat(self, key: str) -> dict | None:
        v = np.abs([getattr(m, key) for m in self.matched
                    if abs(m.truth.depth_m) >= self.min_depth_m])
        if not len(v):
            return None
        return {"median": round(float(np.median(v)), 5),
                "p95": round(float(np.percentile(v, 95)), 5), "max": round(float(v.max()), 5)}

    def to_dict(self) -> dict:
        return {
            "min_depth_m": self.min_depth_m, "n_true": self.n_true,
            "n_detected": self.n_detected,
            "precision": None if self.precision is None else round(self.precision, 4),
            "recall": None if self.recall is None else round(self.recall, 4),
            "abs_depth_error_m": self._stat("depth_error_m"),
            "abs_size_error_m": self._stat("size_error_m"),
            "centre_error_m": self._stat("centre_error_m"),
            "matched": [{"station_m": m.truth.station_m, "angle_deg": m.truth.angle_deg,
                         "true_depth_m": m.truth.depth_m,
                         "detected_depth_m": round(m.detected.depth_m, 4),
                         "true_diameter_m": m.truth.diameter_m,
                         "detected_length_m": round(m.detected.length_m, 3),
                         "detected_width_m": round(m.detected.width_m, 3),
                         "kind": m.detected.kind.value, "true_kind": m.truth.kind}
                        for m in self.matched],
            "missed": [t.__dict__ for t in self.missed],
            "false_alarms": [a.to_dict() for a in self.false_alarms],
        }


def score_anomalies(found: Sequence[Anomaly], truth: Sequence[TrueAnomaly],
                    design: DesignSection, *, min_depth_m: float = 0.020,
                    tol_m: float = 0.10,
                    s_range: tuple[float, float] | None = None) -> AnomalyScore:
    """Pair ``found`` with ``truth`` on the lining of ``design`` (its perimeter positions) and
    score them (see the module docstring). ``s_range``: only the true features whose centre lies
    in this station range count (the stretch analysed)."""
    per = design.perimeter
    if s_range is not None:
        truth = [t for t in truth if s_range[0] <= t.station_m <= s_range[1]]
    dets = [a for a in found if a.kind in POCKET_KINDS]
    t_arc = [float(design.arc(np.deg2rad(t.angle_deg % 360.0))) for t in truth]
    cands = []
    for i, a in enumerate(dets):
        c_s = 0.5 * (a.station_start_m + a.station_end_m)
        c_arc = (a.arc_start_m + 0.5 * a.width_m) % per
        for j, t in enumerate(truth):
            if np.sign(a.depth_m) != np.sign(t.depth_m):
                continue
            in_s = a.station_start_m - tol_m <= t.station_m <= a.station_end_m + tol_m
            da = (t_arc[j] - a.arc_start_m) % per
            in_arc = da <= a.width_m + tol_m or da >= per - tol_m
            if in_s and in_arc:
                d_arc = (t_arc[j] - c_arc + 0.5 * per) % per - 0.5 * per
                cands.append((float(np.hypot(t.station_m - c_s, d_arc)), i, j))
    used_d, used_t, pairs = set(), set(), []
    for dist, i, j in sorted(cands):
        if i in used_d or j in used_t:
            continue
        used_d.add(i)
        used_t.add(j)
        a, t = dets[i], truth[j]
        size = t.half_depth_size_m
        pairs.append(MatchedAnomaly(a, t, a.depth_m - t.depth_m,
                                    max(abs(a.length_m - size), abs(a.width_m - size)), dist))
    deep_d = [i for i, a in enumerate(dets) if abs(a.depth_m) >= min_depth_m]
    deep_t = [j for j, t in enumerate(truth) if abs(t.depth_m) >= min_depth_m]
    tp_d = sum(i in used_d for i in deep_d)
    tp_t = sum(j in used_t for j in deep_t)
    return AnomalyScore(
        min_depth_m, len(deep_t), len(deep_d),
        tp_d / len(deep_d) if deep_d else None, tp_t / len(deep_t) if deep_t else None,
        tuple(pairs), tuple(truth[j] for j in deep_t if j not in used_t),
        tuple(dets[i] for i in deep_d if i not in used_d))
