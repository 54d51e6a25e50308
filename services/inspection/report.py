"""The inspection report: ``report.json``, ``report.md``, ``report.html`` and PNG figures.

:func:`write_report` takes the report dictionary built by :mod:`services.inspection.pipeline`
and the arrays for the figures, and writes (under the output folder):

* ``figures/trajectory.png``: camera path (top view) and the centring error along the tunnel
  (lateral offset from the centreline; from the recorded poses and from the SfM model);
* ``figures/sections.png``: cross-section overlays, design vs measured (dense surface; the
  paper's Fig. 22), a few stations;
* ``figures/confidence.png``: confidence-class histogram of the sparse tie points and their GSD;
* ``figures/tie_points.png``: validated vs invalidated tie points vs image-pair distance (the
  paper's Fig. 23) and the per-image RMS reprojection error (Eq. 5) / tie-point count;
* ``report.md`` and ``report.html`` with the same content (the HTML embeds the PNGs by relative
  path). Each figure and table says which surface it comes from (sparse / dense / LiDAR).

Matplotlib runs on the ``Agg`` backend (no display needed).
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["REQUIRED_KEYS", "write_json", "write_report"]

REQUIRED_KEYS = (
    "images_total", "images_selected", "overlap_min", "registered_images", "points_sparse",
    "reproj_rms_px_median", "design_area_m2", "stations", "area_error_pct_median",
    "c2m_median_m", "fscore_5cm",
)


def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items() if not str(k).startswith("_")}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating | float):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, Path):
        return str(v)
    return v


def write_json(report: dict, path: str | Path) -> Path:
    """``report.json`` (NaN/inf written as null)."""
    p = Path(path)
    p.write_text(json.dumps(_clean(report), indent=2) + "\n")
    return p


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fig_trajectory(figs: dict, path: Path) -> None:
    plt = _plt()
    c, cs = figs["centring"], figs["centring_sfm"]
    fig, ax = plt.subplots(2, 1, figsize=(9, 6))
    ax[0].plot(c["station_m"], c["height_m"], ".-", label="recorded poses")
    ax[0].plot(cs["station_m"], cs["height_m"], "o", mfc="none", label="SfM (registered)")
    ax[0].set_ylabel("height above road [m]")
    ax[0].set_title(f"Trajectory along the tunnel (reference: {c['ref']})")
    ax[0].legend()
    ax[1].plot(c["station_m"], np.asarray(c["lateral_m"]) * 100, ".-", label="recorded poses")
    ax[1].plot(cs["station_m"], np.asarray(cs["lateral_m"]) * 100, "o", mfc="none",
               label="SfM (registered)")
    ax[1].axhline(0, color="k", lw=0.5)
    ax[1].set_xlabel("station [m]")
    ax[1].set_ylabel("centring error (lateral) [cm]")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fig_sections(figs: dict, path: Path) -> None:
    plt = _plt()
    secs = [m for m in figs["sections"] if m.n_points > 0]
    n = max(1, min(4, len(secs)))
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 4), squeeze=False)
    pick = [secs[int(i)] for i in np.linspace(0, len(secs) - 1, n)] if secs else []
    for ax, m in zip(axes[0], pick, strict=False):
        th = np.deg2rad(m.angles_deg)
        design = np.column_stack([m.centre[0] + m.design_radius * np.cos(th),
                                  m.centre[1] + m.design_radius * np.sin(th)])
        ax.plot(*np.vstack([design, design[:1]]).T, "k-", lw=1, label="design")
        poly = np.vstack([m.polygon, m.polygon[:1]])
        ax.plot(*poly.T, "r-", lw=0.8, label="measured (dense)")
        meas = m.measured
        ax.plot(m.centre[0] + m.radius[meas] * np.cos(th[meas]),
                m.centre[1] + m.radius[meas] * np.sin(th[meas]), "r.", ms=2)
        ax.set_aspect("equal")
        ax.set_title(f"s = {m.station:.1f} m, area err {m.area_error_pct:+.1f} %\n"
                     f"coverage {m.coverage:.0%}", fontsize=9)
        ax.set_xlabel("y [m]")
    if not pick:
        axes[0][0].text(0.5, 0.5, "no cross-section (no world / design profile)",
                        ha="center", transform=axes[0][0].transAxes)
    else:
        axes[0][0].legend(fontsize=8)
    axes[0][0].set_ylabel("z [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fig_confidence(figs: dict, path: Path) -> None:
    from services.inspection.pipeline import CONFIDENCE_CLASSES

    plt = _plt()
    a = figs["confidence"]["_arrays"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    counts = [int((a["class"] == k).sum()) for k in range(len(CONFIDENCE_CLASSES))]
    ax[0].bar(CONFIDENCE_CLASSES, counts, color=["#d62728", "#ff7f0e", "#2ca02c", "#1f77b4"])
    ax[0].set_ylabel("sparse tie points")
    ax[0].set_title("Confidence classes (sparse surface)")
    g = a["gsd"][np.isfinite(a["gsd"])] * 1e3
    for k, name in enumerate(CONFIDENCE_CLASSES):
        gk = a["gsd"][(a["class"] == k) & np.isfinite(a["gsd"])] * 1e3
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


def _fig_ties(figs: dict, path: Path) -> None:
    plt = _plt()
    bins = figs["ties"]["bins"]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    if bins:
        mid = [(b["distance_lo_m"] + b["distance_hi_m"]) / 2 for b in bins]
        w = 0.4 * min(np.diff(mid)) if len(mid) > 1 else 0.2
        ax[0].bar(np.array(mid) - w / 2, [b["validated"] for b in bins], w, label="validated")
        ax[0].bar(np.array(mid) + w / 2, [b["invalidated"] for b in bins], w,
                  label="invalidated")
        ax[0].legend()
    ax[0].set_xlabel("distance between the pair's cameras [m]")
    ax[0].set_ylabel("tie points (matches)")
    ax[0].set_title("Tie points vs pair distance (sparse, Fig. 23)")
    names = figs["registered"]
    rms = [figs["per_image"][n].rms_reprojection_px for n in names]
    nt = [figs["per_image"][n].n_tie_points for n in names]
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


def _lines(report: dict, fig_files: dict[str, str]) -> list[tuple[str, Any]]:
    """Report content as a list of (kind, payload): ``h`` heading, ``p`` text, ``t`` table
    (header, rows), ``img`` (caption, path)."""
    r = report
    out: list[tuple[str, Any]] = [("h1", "adit inspection report")]
    run = r.get("run", {})
    out.append(("p", f"Run: `{run.get('run')}`. Camera poses from **{r.get('pose_source')}**"
                + (" — simulator ground truth, evaluation only (no estimate in the run)."
                   if r.get("pose_source_is_ground_truth") else ".")))
    out.append(("h2", "Images (selection)"))
    sel = r.get("selection", {})
    out.append(("t", (["figure", "value", "surface"], [
        ["images in the run", _fmt(r.get("images_total")), "-"],
        ["images selected", _fmt(r.get("images_selected")), "-"],
        ["threshold (pair overlap)", _fmt(r.get("selection_threshold")), "-"],
        ["images per 100 m", _fmt(r.get("images_per_100m")), "-"],
        ["overlap min / median", f"{_fmt(r.get('overlap_min'))} / "
                                 f"{_fmt(r.get('overlap_median'))}", "-"],
        ["selection method", _fmt(sel.get("method")), "-"],
    ])))
    out.append(("h2", "Sparse model (SfM)"))
    out.append(("t", (["figure", "value", "surface"], [
        ["registered images", _fmt(r.get("registered_images")), "sparse"],
        ["tie points (3D)", _fmt(r.get("points_sparse")), "sparse"],
        ["RMS reprojection error per image (Eq. 5), median [px]",
         _fmt(r.get("reproj_rms_px_median")), "sparse"],
        ["tie points per image, median", _fmt(r.get("tie_points_per_image_median")), "sparse"],
        ["camera centres to priors RMS [m]", _fmt(r.get("centre_rms_to_prior_m")), "sparse"],
        ["roll fix [deg]", _fmt(r.get("roll_fix_deg")), "sparse"],
    ])))
    conf = r.get("confidence", {})
    out.append(("p", f"Confidence rule: {conf.get('rule', 'n/a')}"))
    out.append(("t", (["class", "points", "fraction", "GSD median [mm/px]"], [
        [k, _fmt(v["count"]), _fmt(v["fraction"]), _fmt(v["gsd_median_mm"])]
        for k, v in conf.get("classes", {}).items()])))
    ties = r.get("tie_points_vs_distance", [])
    out.append(("p", "Tie points validated (verified inliers) vs invalidated (rejected raw "
                     "matches) per image-pair distance (sparse):"))
    out.append(("t", (["pair distance [m]", "pairs", "validated", "invalidated", "validated %"],
                      [[f"{b['distance_lo_m']:.2f}-{b['distance_hi_m']:.2f}", b["n_pairs"],
                        b["validated"], b["invalidated"],
                        f"{100 * b['validated_fraction']:.1f}"] for b in ties])))
    out.append(("h2", "Cross-sections (dense photogrammetric surface)"))
    out.append(("t", (["figure", "value", "surface"], [
        ["design area [m²]", _fmt(r.get("design_area_m2")), "design"],
        ["station spacing [m]", _fmt(r.get("station_spacing_m")), "-"],
        ["median |area error| [%]", _fmt(r.get("area_error_pct_median")), "dense"],
        ["median |area error| [%] (LiDAR)", _fmt(r.get("area_error_pct_median_lidar")),
         "LiDAR"],
    ])))
    out.append(("t", (["station [m]", "area [m²]", "area error [%]", "coverage",
                       "mean dev [m]", "in median"],
                      [[_fmt(s["station_m"]), _fmt(s["area_m2"]), _fmt(s["area_error_pct"]),
                        _fmt(s["coverage"]), _fmt(s.get("deviation_m", {}).get("mean")),
                        "yes" if s.get("used_in_median") else "no"]
                       for s in r.get("stations", [])])))
    out.append(("h2", "Against ground truth (simulation)"))
    gt_rows = []
    for label, key in (("dense", "groundtruth_dense"), ("sparse", "groundtruth_sparse")):
        g = r.get(key)
        if not g:
            continue
        c2m = g["cloud_to_mesh_m"]
        th = g["thresholds"]
        gt_rows.append([label, _fmt(c2m.get("median")), _fmt(c2m.get("p95")),
                        *[f"{_fmt(th[t]['accuracy'])} / {_fmt(th[t]['completeness'])} / "
                          f"{_fmt(th[t]['fscore'])}" for t in ("2cm", "5cm", "10cm")]])
    if gt_rows:
        out.append(("t", (["surface", "c2m median [m]", "c2m p95 [m]",
                           "acc / compl / F @2 cm", "@5 cm", "@10 cm"], gt_rows)))
    else:
        out.append(("p", "n/a (no world in the run's config)"))
    out.append(("h2", "Figures"))
    for key, (caption, _) in FIGURES.items():
        if key in fig_files:
            out.append(("img", (caption, fig_files[key])))
    ex = r.get("exports", {})
    out.append(("h2", "Exports"))
    out.append(("p", ", ".join(f"{k}: `{v}`" for k, v in ex.items() if v)))
    tm = r.get("timings_s", {})
    out.append(("p", "Timings [s]: " + ", ".join(f"{k} {v}" for k, v in tm.items()
                                                 if not isinstance(v, dict))))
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


def write_report(report: dict, figs: dict, out_dir: str | Path) -> dict[str, str]:
    """Figures, ``report.md``, ``report.html`` and ``report.json`` under ``out_dir``; returns
    the written paths (relative to ``out_dir``)."""
    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    fig_files: dict[str, str] = {}
    for key, (_, fn) in FIGURES.items():
        rel = f"figures/{key}.png"
        fn(figs, out / rel)
        fig_files[key] = rel
    files = {"report_json": "report.json", "report_md": "report.md",
             "report_html": "report.html", **{f"figure_{k}": v for k, v in fig_files.items()}}
    report = {**report, "files": files}
    items = _lines(report, fig_files)
    (out / "report.md").write_text(_markdown(items))
    (out / "report.html").write_text(_html(items))
    write_json(report, out / "report.json")
    return files
