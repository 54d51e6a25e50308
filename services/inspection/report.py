"""The inspection report: ``report.json``, ``report.md``, ``report.html`` and PNG figures.

:func:`write_report` takes the typed report built by :mod:`services.inspection.pipeline`
(:class:`~services.inspection.results.ReconstructionReport`, whose docstrings document the keys
of ``report.json``) and the figures' data (:class:`~services.inspection.results.FigureData`),
and writes (under the output folder):

* ``figures/trajectory.png``: camera path (top view) and the centring error along the tunnel
  (lateral offset from the centreline; from the recorded poses and from the SfM model);
* ``figures/sections.png``: cross-section overlays, design vs measured (dense surface; the
  paper's Fig. 22), a few stations;
* ``figures/confidence.png``: confidence-class histogram of the sparse tie points and their GSD;
* ``figures/tie_points.png``: validated vs invalidated tie points vs image-pair distance (the
  paper's Fig. 23) and the per-image RMS reprojection error (Eq. 5) / tie-point count;
* ``report.pdf`` (:mod:`services.inspection.analysis.pdf`, matplotlib's PdfPages);
* ``report.md`` and ``report.html`` with the same content (the HTML embeds the PNGs by relative
  path). Each figure and table says which surface it comes from (sparse / dense / LiDAR);
* ``report.json`` (:func:`services.runtime.results.write_json`: NaN as null).

Without ground truth (no ``truth/`` folder in the run and no ``--truth``) the report's
ground-truth section says so and its figures are null.

Matplotlib runs on the ``Agg`` backend (no display needed).
"""

from __future__ import annotations

import dataclasses
import html
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from services.inspection.results import FigureData, ReconstructionReport
from services.runtime.results import write_json

__all__ = ["REQUIRED_KEYS", "write_report"]

REQUIRED_KEYS = (
    "schema_version", "images_total", "images_selected", "overlap_min", "registered_images",
    "points_sparse", "reproj_rms_px_median", "design_area_m2", "stations",
    "area_error_pct_median", "area_error_pct_p95", "area_error_pct_max", "coverage_min",
    "area_vs_design_pct_median", "warnings", "scale", "c2m_median_m", "fscore_5cm",
)
"""Keys every ``report.json`` has (null where a figure could not be computed)."""


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fig_trajectory(figs: FigureData, path: Path) -> None:
    plt = _plt()
    c, cs = figs.centring, figs.centring_sfm
    fig, ax = plt.subplots(2, 1, figsize=(9, 6))
    ax[0].plot(c.station_m, c.height_m, ".-", label="recorded poses")
    ax[0].plot(cs.station_m, cs.height_m, "o", mfc="none", label="SfM (registered)")
    ax[0].set_ylabel("height above road [m]")
    ax[0].set_title(f"Trajectory along the tunnel (reference: {c.reference})")
    ax[0].legend()
    ax[1].plot(c.station_m, np.asarray(c.lateral_m) * 100, ".-", label="recorded poses")
    ax[1].plot(cs.station_m, np.asarray(cs.lateral_m) * 100, "o", mfc="none",
               label="SfM (registered)")
    ax[1].axhline(0, color="k", lw=0.5)
    ax[1].set_xlabel("station [m]")
    ax[1].set_ylabel("centring error (lateral) [cm]")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fig_sections(figs: FigureData, path: Path) -> None:
    plt = _plt()
    secs = [m for m in figs.sections if m.n_points > 0]
    n = max(1, min(4, len(secs)))
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 4), squeeze=False)
    pick = [secs[int(i)] for i in np.linspace(0, len(secs) - 1, n)] if secs else []
    for ax, m in zip(axes[0], pick, strict=False):
        th = np.deg2rad(m.angles_deg)
        design = np.column_stack([m.centre[0] + m.design_radius * np.cos(th),
                                  m.centre[1] + m.design_radius * np.sin(th)])
        ax.plot(*np.vstack([design, design[:1]]).T, "k-", lw=1, label="design")
        meas = m.measured
        # the measured lining, solid where measured, dotted across the gaps (interpolated
        # between measured ends, never the design's); each gap marked on the design line
        poly = np.vstack([m.polygon, m.polygon[:1]])
        if m.area_measured:  # the interpolated chords, only where the gaps passed the gate
            ax.plot(*poly.T, "r:", lw=0.8)
        solid = np.where(np.r_[meas, meas[:1]], poly.T, np.nan)
        ax.plot(*solid, "r-", lw=0.9, label="measured (dense)")
        ax.plot(m.centre[0] + m.radius[meas] * np.cos(th[meas]),
                m.centre[1] + m.radius[meas] * np.sin(th[meas]), "r.", ms=2)
        for k, g in enumerate(m.gaps):
            ext = np.mod(g.end_deg - g.start_deg, 360.0) or 360.0  # all round: 360
            a = np.deg2rad(np.linspace(g.start_deg, g.start_deg + ext, 60))
            rd = np.interp(np.mod(np.rad2deg(a), 360.0), m.angles_deg, m.design_radius,
                           period=360.0)
            ax.plot(m.centre[0] + 1.06 * rd * np.cos(a), m.centre[1] + 1.06 * rd * np.sin(a),
                    "-", color="orange", lw=3, label="gap (not measured)" if k == 0 else None)
        if m.area_measured:
            head = f"area vs design {m.area_vs_design_pct:+.2f} %"
        else:
            head = "not measured"
        ax.set_aspect("equal")
        ax.set_title(f"s = {m.station:.1f} m, {head}\n"
                     f"coverage {m.coverage:.0%}, crown {m.coverage_by_sector['crown']:.0%}",
                     fontsize=9)
        ax.set_xlabel("y [m]")
    if not pick:
        axes[0][0].text(0.5, 0.5, "no cross-section (no design profile)",
                        ha="center", transform=axes[0][0].transAxes)
    else:
        axes[0][0].legend(fontsize=8)
    axes[0][0].set_ylabel("z [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fig_confidence(figs: FigureData, path: Path) -> None:
    from services.inspection.pipeline import CONFIDENCE_CLASSES

    plt = _plt()
    a = figs.confidence
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    counts = [int((a.klass == k).sum()) for k in range(len(CONFIDENCE_CLASSES))]
    ax[0].bar(CONFIDENCE_CLASSES, counts, color=["#d62728", "#ff7f0e", "#2ca02c", "#1f77b4"])
    ax[0].set_ylabel("sparse tie points")
    ax[0].set_title("Confidence classes (sparse surface)")
    g = a.gsd[np.isfinite(a.gsd)] * 1e3
    for k, name in enumerate(CONFIDENCE_CLASSES):
        gk = a.gsd[(a.klass == k) & np.isfinite(a.gsd)] * 1e3
        if len(gk):
            ax[1].hist(gk, bins=np.linspace(0, max(1.0, float(g.max())), 30), alpha=0.6,
                       label=name)
    ax[1].set_xlabel("estimated GSD [mm/px]")
    ax[1].set_ylabel("points")
    ax[1].set_title("GSD per class (sparse)")
    if len(g):
        ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fig_ties(figs: FigureData, path: Path) -> None:
    plt = _plt()
    bins = figs.tie_bins
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    if bins:
        mid = [(b.distance_lo_m + b.distance_hi_m) / 2 for b in bins]
        w = 0.4 * min(np.diff(mid)) if len(mid) > 1 else 0.2
        ax[0].bar(np.array(mid) - w / 2, [b.validated for b in bins], w, label="validated")
        ax[0].bar(np.array(mid) + w / 2, [b.invalidated for b in bins], w,
                  label="invalidated")
        ax[0].legend()
    ax[0].set_xlabel("distance between the pair's cameras [m]")
    ax[0].set_ylabel("tie points (matches)")
    ax[0].set_title("Tie points vs pair distance (sparse, Fig. 23)")
    names = figs.registered
    rms = [figs.per_image[n].rms_reprojection_px for n in names]
    nt = [figs.per_image[n].n_tie_points for n in names]
    ax[1].plot(range(len(names)), rms, "o-", color="C0")
    ax[1].set_xlabel("registered image (flight order)")
    ax[1].set_ylabel("RMS reprojection error (Eq. 5) [px]", color="C0")
    ax2 = ax[1].twinx()
    ax2.plot(range(len(names)), nt, "s--", color="C1")
    ax2.set_ylabel("tie points", color="C1")
    ax[1].set_title("Per-image quality (sparse)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


FIGURES = {
    "trajectory": ("Trajectory and centring error (poses)", _fig_trajectory),
    "sections": ("Cross-sections, design vs measured (dense surface)", _fig_sections),
    "confidence": ("Confidence classes and GSD (sparse surface)", _fig_confidence),
    "tie_points": ("Tie-point statistics (sparse surface)", _fig_ties),
}


def _fmt(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _lines(r: ReconstructionReport, fig_files: dict[str, str],
           extra: Sequence[tuple[str, Any]] = ()) -> list[tuple[str, Any]]:
    """Report content as a list of (kind, payload): ``h`` heading, ``p`` text, ``t`` table
    (header, rows), ``img`` (caption, path); ``extra`` items go before the exports."""
    out: list[tuple[str, Any]] = [("h1", "adit inspection report")]
    out.append(("p", f"Run: `{r.run.run}`. Camera poses from **{r.pose_source.value}**"
                + (" — simulator ground truth, evaluation only (no estimate in the run)."
                   if r.pose_source_is_ground_truth else ".")))
    out.append(("h2", "Images (selection)"))
    out.append(("t", (["figure", "value", "surface"], [
        ["images in the run", _fmt(r.images_total), "-"],
        ["images selected", _fmt(r.images_selected), "-"],
        ["threshold (pair overlap)", _fmt(r.selection_threshold), "-"],
        ["images per 100 m", _fmt(r.images_per_100m), "-"],
        ["overlap min / median", f"{_fmt(r.overlap_min)} / {_fmt(r.overlap_median)}", "-"],
        ["selection method", _fmt(r.selection.method), "-"],
    ])))
    out.append(("h2", "Sparse model (SfM)"))
    out.append(("t", (["figure", "value", "surface"], [
        ["registered images", _fmt(r.registered_images), "sparse"],
        ["tie points (3D)", _fmt(r.points_sparse), "sparse"],
        ["RMS reprojection error per image (Eq. 5), median [px]",
         _fmt(r.reproj_rms_px_median), "sparse"],
        ["tie points per image, median", _fmt(r.tie_points_per_image_median), "sparse"],
        ["camera centres to priors RMS [m]", _fmt(r.centre_rms_to_prior_m), "sparse"],
        ["roll fix [deg]", _fmt(r.roll_fix_deg), "sparse"],
    ])))
    conf = r.confidence
    out.append(("p", f"Confidence rule: {conf.rule}"))
    out.append(("t", (["class", "points", "fraction", "GSD median [mm/px]"], [
        [k, _fmt(v.count), _fmt(v.fraction), _fmt(v.gsd_median_mm)]
        for k, v in conf.classes.items()])))
    out.append(("p", "Tie points validated (verified inliers) vs invalidated (rejected raw "
                     "matches) per image-pair distance (sparse):"))
    out.append(("t", (["pair distance [m]", "pairs", "validated", "invalidated", "validated %"],
                      [[f"{b.distance_lo_m:.2f}-{b.distance_hi_m:.2f}", b.n_pairs,
                        b.validated, b.invalidated, f"{100 * b.validated_fraction:.1f}"]
                       for b in r.tie_points_vs_distance])))
    out.extend(_sections_lines(r))
    out.append(("h2", "Against ground truth (simulation)"))
    gt_rows = []
    for label, g in (("dense", r.groundtruth_dense), ("sparse", r.groundtruth_sparse)):
        if g is None:
            continue
        c2m, th = g.cloud_to_mesh_m, g.thresholds
        gt_rows.append([label, _fmt(c2m.median), _fmt(c2m.p95),
                        *[f"{_fmt(th[t].accuracy)} / {_fmt(th[t].completeness)} / "
                          f"{_fmt(th[t].fscore)}" for t in ("2cm", "5cm", "10cm")]])
    if gt_rows:
        out.append(("p", f"Ground truth from `{r.groundtruth_source}` (evaluation only: the "
                         f"measurement above does not use it)."))
        out.append(("t", (["surface", "c2m median [m]", "c2m p95 [m]",
                           "acc / compl / F @2 cm", "@5 cm", "@10 cm"], gt_rows)))
    else:
        out.append(("p", "n/a: no ground truth for this run (no `truth/` folder in the run; "
                         "`adit reconstruct RUN --truth DIR` names one, e.g. from "
                         "`adit world --out DIR`)."))
    out.append(("h2", "Figures"))
    for key, (caption, _) in FIGURES.items():
        if key in fig_files:
            out.append(("img", (caption, fig_files[key])))
    out.extend(extra)  # e.g. the paper's figures (services.inspection.paper_report)
    ex = {k: v for k, v in dataclasses.asdict(r.exports).items() if v}
    out.append(("h2", "Exports"))
    out.append(("p", ", ".join(f"{k}: `{v}`" for k, v in ex.items())))
    out.append(("p", "Timings [s]: " + ", ".join(f"{k} {v}" for k, v in r.timings_s.items()
                                                 if not isinstance(v, dict))))
    return out


def _sections_lines(r: ReconstructionReport) -> list[tuple[str, Any]]:
    """The cross-sections part: warnings, scale, the finding (against the design), the
    accuracy against the true as-built (simulation only), the stations and their gaps."""
    out: list[tuple[str, Any]] = []
    if r.warnings:
        out.append(("h2", "Warnings"))
        out.extend(("p", f"**warning:** {w}") for w in r.warnings)
    out.append(("h2", "Cross-sections (dense photogrammetric surface)"))
    cfg = r.measurement_settings
    out.append(("p", f"Settings ({r.measurement_settings_source}): a station every "
                     f"{_fmt(cfg.get('station_spacing_m'))} m, slab {_fmt(cfg.get('slab_width_m'))}"
                     f" m; a station's area is given only when at least "
                     f"{_fmt(cfg.get('min_coverage'))} of the design perimeter is measured and "
                     f"no gap is longer than {_fmt(cfg.get('max_gap_m'))} m, otherwise it is "
                     "*not measured*. Unmeasured sectors are gaps (never filled with the "
                     "design)."))
    sc = r.scale
    out.append(("t", (["figure", "value", "surface"], [
        ["design area [m²]", _fmt(r.design_area_m2), "design"],
        ["stations counted (measured, flown stretch)", _fmt(r.stations_counted), "dense"],
        ["stations of the flown stretch not measured", _fmt(r.stations_not_measured), "dense"],
        ["stations of the flown stretch never whole in a camera's frame",
         _fmt(r.stations_never_in_full_view), "-"],
        ["perimeter coverage, min / median", f"{_fmt(r.coverage_min)} / "
                                             f"{_fmt(r.coverage_median)}", "dense"],
        ["coverage per sector, min", ", ".join(f"{k} {_fmt(v)}" for k, v in
                                               (r.coverage_by_sector_min or {}).items())
         or "n/a", "dense"],
        ["median |area vs design| [%] (the finding)", _fmt(r.area_vs_design_pct_median), "dense"],
        ["max |deviation from design| [m]", _fmt(r.deviation_vs_design_m_max_abs), "dense"],
        ["|area error| vs as-built truth, median / p95 / max [%]",
         f"{_fmt(r.area_error_pct_median)} / {_fmt(r.area_error_pct_p95)} / "
         f"{_fmt(r.area_error_pct_max)}", "dense (simulation)"],
        ["median |area error| vs truth [%], LiDAR", _fmt(r.area_error_pct_median_lidar),
         "LiDAR (simulation)"],
        ["metric scale from", _fmt(sc.source if sc else None), "-"],
        ["scale uncertainty [%] (area: x2)", _fmt(sc.sigma_pct if sc else None), "-"],
        ["LiDAR fit converged", _fmt(sc.converged if sc else None), "-"],
    ])))

    def gaps(s) -> str:
        return "; ".join(f"{g.start_deg:g}-{g.end_deg:g} deg ({g.length_m:.2f} m)"
                         for g in s.gaps) or "-"

    out.append(("t", (["station [m]", "measured", "area [m²]", "vs design [%]",
                       "error vs truth [%]", "coverage", "crown", "mean dev [m]", "gaps",
                       "counted"],
                      [[_fmt(s.station_m), "yes" if s.measured else "not measured",
                        _fmt(s.area_m2), _fmt(s.area_vs_design_pct), _fmt(s.area_error_pct),
                        _fmt(s.coverage), _fmt(s.coverage_by_sector.get("crown")),
                        _fmt(s.deviation_vs_design_m.get("mean")), gaps(s),
                        "yes" if s.counted else "no"]
                       for s in r.stations])))
    return out


def _markdown(items) -> str:
    md = []
    for kind, x in items:
        if kind == "h1":
            md.append(f"# {x}\n")
        elif kind == "h2":
            md.append(f"\n## {x}\n")
        elif kind == "p":
            md.append(f"{x}\n")
        elif kind == "t":
            head, rows = x
            md.append("| " + " | ".join(head) + " |")
            md.append("|" + "---|" * len(head))
            md.extend("| " + " | ".join(str(c) for c in row) + " |" for row in rows)
            md.append("")
        elif kind == "img":
            md.append(f"![{x[0]}]({x[1]})\n")
    return "\n".join(md) + "\n"


def _inline(s: str) -> str:
    import re

    s = html.escape(s)
    s = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", s)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", s)


def _html(items) -> str:
    h = ["<!doctype html><html><head><meta charset='utf-8'><title>adit inspection report"
         "</title><style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
         "table{border-collapse:collapse}td,th{border:1px solid #aaa;padding:2px 6px}"
         "</style></head><body>"]
    for kind, x in items:
        if kind in ("h1", "h2"):
            h.append(f"<{kind}>{html.escape(x)}</{kind}>")
        elif kind == "p":
            h.append(f"<p>{_inline(x)}</p>")
        elif kind == "t":
            head, rows = x
            h.append("<table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in head)
                     + "</tr>")
            h.extend("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row)
                     + "</tr>" for row in rows)
            h.append("</table>")
        elif kind == "img":
            h.append(f"<figure><img src='{html.escape(x[1])}' style='max-width:100%'>"
                     f"<figcaption>{html.escape(x[0])}</figcaption></figure>")
    h.append("</body></html>")
    return "\n".join(h) + "\n"


def write_report(report: ReconstructionReport, figs: FigureData,
                 out_dir: str | Path, extra: Sequence[tuple[str, Any]] = ()
                 ) -> ReconstructionReport:
    """Figures, ``report.md``, ``report.html`` and ``report.json`` under ``out_dir``; returns
    the report with its ``files`` (the written paths, relative to ``out_dir``). ``extra``:
    more report items (the kinds of ``_lines``), rendered before the exports."""
    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    fig_files: dict[str, str] = {}
    for key, (_, fn) in FIGURES.items():
        rel = f"figures/{key}.png"
        fn(figs, out / rel)
        fig_files[key] = rel
    files = {"report_json": "report.json", "report_md": "report.md",
             "report_html": "report.html", "report_pdf": "report.pdf",
             **{f"figure_{k}": v for k, v in fig_files.items()}}
    report = dataclasses.replace(report, files=files)
    items = _lines(report, fig_files, extra)
    (out / "report.md").write_text(_markdown(items))
    (out / "report.html").write_text(_html(items))
    from services.inspection.analysis.pdf import write_pdf  # the same items on A4 (issue 14)

    write_pdf(items, out, out / "report.pdf")
    write_json(report, out / "report.json")
    return report
