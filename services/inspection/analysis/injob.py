"""The inspection analysis inside adit's own inspection job (``adit reconstruct``, ``adit demo``).

:func:`analyse_job` runs :func:`~.analyse.analyse_cloud` on the job's final dense cloud (on the
LiDAR's scale when it was registered) against the run's **design** (its centreline is the
section frame: no centreline is estimated) and writes its files beside ``report.html``
(:func:`~.analyse.write_outputs`: ``analysis.json``, ``deviation_map.png`` / ``.npz`` /
``.csv``, ``anomalies.csv``, ``stations.csv``, ``sections.csv``, ``sections.dxf``,
``clearance.png``, ``cloud.las``, ``cloud.ply``). The envelope is the run's
(:func:`~.envelopes.run_envelope`). Gaps stay gaps: a cell or bin without lining points is
"not measured" in every file, never the design.

Evaluation only: with a ground-truth folder holding the world's ``<name>_anomalies.json`` the
anomaly list is scored against it (:mod:`.scoring`) into ``anomaly_score.json``. The analysis
itself never reads it.

:func:`report_items` gives the report's section (the ``(kind, payload)`` items of
:mod:`services.inspection.report`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from services.inspection.analysis.analyse import Analysis, analyse_cloud, write_outputs
from services.inspection.analysis.clearance import Envelope
from services.inspection.analysis.config import AnalysisConfig
from services.inspection.analysis.scoring import (
    AnomalyScore,
    find_truth_anomalies,
    read_true_anomalies,
    score_anomalies,
)

__all__ = ["JobAnalysis", "analyse_job", "analyse_run", "report_items"]


@dataclass(frozen=True, eq=False)
class JobAnalysis:
    """What :func:`analyse_job` did: the analysis (``None`` when it could not run, ``error``
    says why), the files written (relative to the output folder), the envelope's source in
    words and the anomaly score (simulation only)."""

    analysis: Analysis | None
    files: dict[str, str] = field(default_factory=dict)
    envelope_source: str = ""
    score: AnomalyScore | None = None
    error: str | None = None


def analyse_job(points_w: ArrayLike, design: Any, out_dir: str | Path, *,
                spacing_m: float = 5.0, envelope: Envelope | None = None,
                envelope_source: str = "", truth_dir: str | Path | None = None,
                cfg: AnalysisConfig | None = None) -> JobAnalysis:
    """Analyse the job's cloud against ``design`` (a run design: ``centreline`` +
    ``profiles``) and write the files into ``out_dir`` (see the module docstring). A cloud the
    analysis cannot use (too few points near the design) gives a :class:`JobAnalysis` with its
    ``error``, not an exception: the rest of the report stands."""
    out = Path(out_dir)
    pts = np.asarray(points_w, dtype=np.float64).reshape(-1, 3)
    try:
        an = analyse_cloud(pts, design.profiles, axis=design.centreline, spacing_m=spacing_m,
                           envelope=envelope, cfg=cfg)
    except ValueError as exc:
        return JobAnalysis(None, {}, envelope_source, None, f"analysis: {exc}")
    paths = write_outputs(an, pts, out)
    files = {k: str(Path(v).relative_to(out)) for k, v in paths.items()}
    score = None
    truth_file = find_truth_anomalies(truth_dir)
    if truth_file is not None:
        from services.runtime.results import write_json

        truth = read_true_anomalies(truth_file)
        mid = 0.5 * (an.s_range[0] + an.s_range[1])
        score = score_anomalies(an.anomalies, truth, an.design(mid), s_range=an.s_range)
        write_json({"truth": str(truth_file), **score.to_dict()}, out / "anomaly_score.json")
        files["anomaly_score_json"] = "anomaly_score.json"
    return JobAnalysis(an, files, envelope_source, score)


def analyse_run(world: dict | None, config: dict | None, design: Any, points_w: ArrayLike,
                out_dir: str | Path, *, spacing_m: float = 5.0, envelope: str | None = None,
                truth_dir: str | Path | None = None) -> JobAnalysis:
    """:func:`analyse_job` for a run: its world block and config pick the envelope
    (:func:`~.envelopes.run_envelope`, ``envelope`` overriding); a run without a design is not
    analysed (the result says why)."""
    from domain.errors import WorldFileError
    from services.inspection.analysis.envelopes import run_envelope

    if design is None:
        return JobAnalysis(None, {}, "", None, "the run has no design to measure against")
    try:
        env, source = run_envelope(world, config, envelope)
    except (KeyError, WorldFileError) as exc:
        env, source = None, f"none ({exc})"
    return analyse_job(points_w, design, out_dir, spacing_m=spacing_m, envelope=env,
                       envelope_source=source, truth_dir=truth_dir)


def _mm(v: float | None) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{1000 * v:.1f}"


def report_items(job: JobAnalysis) -> list[tuple[str, Any]]:
    """The report's section on the analysis (see :mod:`services.inspection.report`)."""
    out: list[tuple[str, Any]] = [("h2", "Deviation map, anomalies, clearance (dense surface)")]
    if job.analysis is None:
        out.append(("p", f"Not analysed: {job.error}."))
        return out
    an = job.analysis
    sm = an.summary()["summary"]
    out.append(("p", f"The dense cloud against the design in the design centreline's section "
                     f"frame, stations {an.s_range[0]:.1f}..{an.s_range[1]:.1f} m. Deviation "
                     f"map cells of {100 * an.dmap.cell_m:.1f} cm: "
                     f"{100 * an.dmap.coverage:.1f} % measured; the rest is **not measured** "
                     "(grey in the map, empty in the raster and CSV files), never the design. "
                     f"Cell noise (1.4826 MAD of the residual) "
                     f"{_mm(an.detection.sigma_m)} mm."))
    sig, need = an.detection.sigma_m, an.cfg.spall_min_depth_m / 3.0
    if np.isfinite(sig) and sig > need:
        out.append(("p", f"**warning:** the cloud's cell noise ({_mm(sig)} mm) is above a third "
                         f"of the {_mm(an.cfg.spall_min_depth_m)} mm spalling criterion "
                         f"({_mm(need)} mm): pockets shallower than ~{_mm(5 * sig)} mm cannot "
                         "be told from noise, and the anomaly list below holds noise."))
    out.append(("img", ("Deviation from the design, unrolled (grey: not measured; boxes: "
                        "anomalies)", job.files.get("deviation_map_png", ""))))
    rows = [[a.kind.value, f"{a.station_start_m:.2f}-{a.station_end_m:.2f}",
             f"{a.angle_start_deg:.0f}-{a.angle_end_deg:.0f}",
             "" if not np.isfinite(a.length_m) else f"{a.length_m:.2f}",
             "" if not np.isfinite(a.width_m) else f"{a.width_m:.2f}",
             f"{1000 * a.depth_m:+.1f}", f"{a.confidence:.2f}"] for a in an.anomalies]
    counts = ", ".join(f"{n} {k}" for k, n in sm["anomaly_counts"].items()) or "none"
    out.append(("p", f"Anomalies: {counts} (`anomalies.csv`; depth + outward, - inward; "
                     "station findings give ovalisation or axis offset as depth)."))
    if rows:
        out.append(("t", (["kind", "station [m]", "angle [deg]", "length [m]", "width [m]",
                           "depth [mm]", "confidence"], rows[:60])))
        if len(rows) > 60:
            out.append(("p", f"... and {len(rows) - 60} more in `anomalies.csv`."))
    c = an.summary()["clearance"]
    if c is None:
        out.append(("p", f"Clearance: not checked; envelope {job.envelope_source}."))
    else:
        mm = "n/a" if c["min_margin_m"] is None else f"{1000 * c['min_margin_m']:.0f} mm"
        out.append(("p", f"Clearance of **{c['envelope']['name']}** ({c['envelope']['kind']}, "
                         f"{job.envelope_source}): **{c['status']}**, minimum margin {mm} at "
                         f"station {c['min_margin_station_m']} m; {c['n_fail']} of "
                         f"{c['n_stations']} stations fail, {c['n_incomplete']} incomplete "
                         "(part of the envelope faces unmeasured lining)."))
        if "clearance_png" in job.files:
            out.append(("img", ("Clearance: the station with the least margin, and the margin "
                                "along the tunnel", job.files["clearance_png"])))
    if job.score is not None:
        d = job.score.to_dict()

        def st(key: str) -> str:
            v = d[key]
            return "n/a" if v is None else f"median {_mm(v['median'])} / max {_mm(v['max'])}"

        out.append(("p", f"Against the world's anomalies (simulation, evaluation only; the "
                         f"detector does not read them): {d['n_true']} true features >= "
                         f"{1000 * d['min_depth_m']:.0f} mm deep in the stretch, "
                         f"{d['n_detected']} detected; precision {d['precision']}, recall "
                         f"{d['recall']}; |depth error| [mm] {st('abs_depth_error_m')}; "
                         f"|size error| [mm] {st('abs_size_error_m')} (`anomaly_score.json`)."))
    out.append(("p", "Exports: " + ", ".join(f"`{v}`" for k, v in job.files.items()
                                               if not k.endswith("_png"))))
    return out
