"""The paper's figures and tables, numbered as in the paper, from a run's own data (issue 16).

:func:`paper_section` draws them into ``figures/paper/`` and returns the report items (the
kinds :mod:`services.inspection.report` renders: ``h2``, ``p``, ``t``, ``img``) that
``report.md`` / ``report.html`` append as the section "The paper's figures and tables". Each
figure says what it shows and from which data; a figure that cannot be made (no data in the
run, or nothing a simulation can show: photographs of the real drone and tunnel) is listed with
the reason, never left out silently.

What each one is (the paper's numbering):

* **Table 1**: the camera's video specification (the paper's GoPro Hero 10 and D435i, and the
  run's camera: resolution, the frame rate measured from the frames' stamps, field of view).
* **Fig. 5**: the navigator's graph, top view: its nodes (the recorded ``nav/graph``
  snapshots), the sequence of waypoints ``(C_x, C_y)`` and the flown track, LiDAR arrows from
  one pose to the wall nodes of its section.
* **Fig. 6**: the cross-section sectors of one graph snapshot mid-flight: the section's nodes
  (``|x - C_x| <= 1 m``) split by the UAV's position into L_y / H_y (left of / right of) and
  L_z / H_z (below / above), their means and Eq. 1's ``C_y``, ``C_z``.
* **Fig. 8**: camera position of each registered image and the sparse scene.
* **Fig. 9**: the image pair with the most tie points, its matches drawn blue (validated by
  Eqs. 3-4 at 95 %) or red (invalidated).
* **Fig. 13**: the confidence model: sparse points coloured by how many of their images lie
  within the 95 % interval (Eqs. 3-4) of a validated point (0: not validated).
* **Fig. 14**: camera locations and image overlap: the dense surface coloured by the number of
  registered images whose frame it falls in (in front, within 30 m; no occlusion test, the
  tunnel's inside being in view of a camera on its axis).
* **Fig. 15**: the reconstructed model in its own colours (dense surface), a perspective view.
* **Fig. 19**: a video frame of the run's camera (the paper's (b), the D435i).
* **Fig. 20**: the model in isometric, front and side views.
* **Fig. 21**: the confidence map: sparse points coloured by Table 2's class, and the histogram.
* **Table 2**: the classes' shares here beside the paper's.
* **Fig. 22**: design vs measured cross-section (the report's ``sections`` figure).
* **Fig. 23**: tie-point statistic: validated (blue) / invalidated (orange) tie points at the
  paper's distances (50 / 100 / 200 m) and the RMS reprojection error per image (Eq. 5)
  against its number of tie points.

Matplotlib on the Agg backend. The pycolmap model is read through plain attributes
(:func:`model_arrays`), the recording through :mod:`services.runtime.recorder.reader`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "TABLE1_PAPER",
    "FlightGraph",
    "ModelArrays",
    "PaperFigureInputs",
    "SectorSplit",
    "flight_graph",
    "model_arrays",
    "overlap_counts",
    "paper_section",
    "sectors",
]

TABLE1_PAPER = (("GoPro Hero 10", "8MP (3840x2160 pixels)", "30", "~118 x 69 (Wide; not stated)"),
                ("Realsense D435i", "1MP (1280x720 pixels)", "10", "87 x 58 (sec. 3.2)"))
"""Table 1 as published (camera, video resolution, frame rate [fps]) with the FoV the paper
states for the D435i."""

SUBDIR = "figures/paper"

NOT_REPRODUCIBLE: tuple[tuple[str, str], ...] = (
    ("Fig. 1", "photographs of tunnel collapses (Sasago, Hanekleiv): nothing a run produces"),
    ("Fig. 2", "the methodology's flowchart: the same blocks are this report's sections "
               "(flight and data, image selection, SfM, model)"),
    ("Figs. 3-4", "the T650 drone's model and photographs of its sensors: the simulated airframe "
                  "and sensors are described in the README (The simulator)"),
    ("Fig. 7", "the navigation and control architecture: ARCHITECTURE.md and deploy/*.toml "
               "(navigator -> tracker -> MPC -> flight controller) are adit's"),
    ("Figs. 10-12", "Gazebo and RViz views of the simulation: adit's equivalent is the live "
                    "or recorded Foxglove 3D view (adit view, the run's .mcap), an interactive "
                    "viewer, not rendered into this static report"),
    ("Figs. 16-18", "photographs of the real drone's lighting, the tunnel's location and the "
                    "flight: no real hardware here"),
    ("Fig. 19 (a)", "a GoPro Hero 10 frame: the simulated camera does not render 3840 x 2160 "
                    "(see Table 1 below and deploy/paper.toml)"),
)
"""The paper's figures a simulated run cannot reproduce, and why."""


# ------------------------------------------------------------------------------ data


@dataclass(frozen=True)
class ModelArrays:
    """The sparse model as arrays: ``xyz (P, 3)`` [m, world], ``rgb (P, 3)`` uint8,
    ``track (P,)`` (images seeing the point), ``gsd_m (P,)`` [m/px] (nearest registered camera's
    depth / fx; NaN when none sees it in front), ``point_ids (P,)``; ``centres (M, 3)`` and
    ``r_w_opt (M, 3, 3)`` of the registered images, ``names (M,)`` in flight order."""

    xyz: NDArray[np.float64]
    rgb: NDArray[np.uint8]
    track: NDArray[np.int64]
    gsd_m: NDArray[np.float64]
    point_ids: NDArray[np.int64]
    centres: NDArray[np.float64]
    r_w_opt: NDArray[np.float64]
    names: tuple[str, ...]


def model_arrays(rec: Any, fx_px: float, order: Sequence[str] = ()) -> ModelArrays:
    """:class:`ModelArrays` of a pycolmap reconstruction (``order``: image names in flight
    order; default: by name)."""
    by_name: dict[str, tuple[NDArray, NDArray]] = {}
    for iid in rec.reg_image_ids():
        img = rec.image(iid)
        cfw = img.cam_from_world
        pose = cfw() if callable(cfw) else cfw
        r_cw = np.asarray(pose.rotation.matrix(), dtype=np.float64)
        by_name[img.name] = (np.asarray(img.projection_center(), dtype=np.float64), r_cw.T)
    names = tuple(n for n in order if n in by_name) or tuple(sorted(by_name))
    c = np.array([by_name[n][0] for n in names]).reshape(-1, 3)
    r = np.array([by_name[n][1] for n in names]).reshape(-1, 3, 3)
    pts = list(rec.points3D.items())
    xyz = np.array([p.xyz for _, p in pts], dtype=np.float64).reshape(-1, 3)
    rgb = np.array([p.color for _, p in pts], dtype=np.uint8).reshape(-1, 3)
    track = np.array([len(p.track.elements) for _, p in pts], dtype=np.int64)
    ids = np.array([int(k) for k, _ in pts], dtype=np.int64)
    gsd = np.full(len(xyz), np.nan)
    if len(c) and len(xyz):
        depth = np.einsum("pmk,mk->pm", xyz[:, None, :] - c[None], r[:, :, 2])  # optical z
        depth = np.where(depth > 0, depth, np.inf).min(axis=1)
        gsd = np.where(np.isfinite(depth), depth / fx_px, np.nan)
    return ModelArrays(xyz, rgb, track, gsd, ids, c, r, names)


def overlap_counts(points_w: NDArray[np.float64], centres_w: NDArray[np.float64],
                   r_w_opt: NDArray[np.float64], fx: float, fy: float, cx: float, cy: float,
                   width: int, height: int, max_range_m: float = 30.0) -> NDArray[np.int64]:
    """Fig. 14's overlap: per point ``(N, 3)`` the number of cameras (centres ``(M, 3)``,
    optical -> world rotations ``(M, 3, 3)``, one pinhole ``fx, fy, cx, cy`` [px] of
    ``width x height``) that image it: in front, within ``max_range_m``, inside the frame.
    No occlusion test."""
    p = np.asarray(points_w, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(p), dtype=np.int64)
    for c, r in zip(np.asarray(centres_w).reshape(-1, 3), np.asarray(r_w_opt).reshape(-1, 3, 3),
                    strict=True):
        q = (p - c) @ r  # world -> optical: R^T (p - c)
        z = q[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = fx * q[:, 0] / z + cx
            v = fy * q[:, 1] / z + cy
        out += ((z > 0) & (z <= max_range_m) & (u >= 0) & (u < width) & (v >= 0)
                & (v < height))
    return out


@dataclass(frozen=True)
class FlightGraph:
    """What the navigator recorded: graph snapshots ``(t_ns, nodes (K, 3))`` [m, world], the
    waypoints ``(t_ns, C (3,))`` and the estimate's track ``(t_ns, P (3,), yaw)``."""

    graphs: list[tuple[int, NDArray[np.float64]]] = field(default_factory=list)
    waypoints: list[tuple[int, NDArray[np.float64]]] = field(default_factory=list)
    track: list[tuple[int, NDArray[np.float64]]] = field(default_factory=list)


def flight_graph(run_path: str | Path, max_graphs: int = 120) -> FlightGraph:
    """Read ``nav/graph``, ``nav/waypoint`` and ``state/estimate`` from a run's recording
    (every ``max_graphs``-th part of the graph snapshots is kept, evenly)."""
    from messages import codec
    from messages.navigation import NavGraph, Waypoint
    from messages.state import StateEstimate
    from services.runtime.recorder.reader import open_recording

    g = FlightGraph()
    graphs_raw: list[tuple[str, bytes]] = []
    with open_recording(run_path) as rec:
        for m in rec.messages():
            k = m.key
            if k.endswith("/nav/graph"):
                graphs_raw.append((k, bytes(m.payload)))
            elif k.endswith("/nav/waypoint"):
                try:
                    w = codec.decode(Waypoint, m.payload)
                except Exception:  # noqa: BLE001 - a bad sample is skipped, counted by the reader
                    continue
                g.waypoints.append((w.t_ns, np.asarray(w.c_w_m, dtype=np.float64)))
            elif k.endswith("/state/estimate"):
                try:
                    e = codec.decode(StateEstimate, m.payload)
                except Exception:  # noqa: BLE001
                    continue
                g.track.append((e.t_ns, np.asarray(e.pos_w_m, dtype=np.float64)))
    step = max(1, math.ceil(len(graphs_raw) / max_graphs))
    for _, payload in graphs_raw[::step]:
        try:
            ng = codec.decode(NavGraph, payload)
        except Exception:  # noqa: BLE001
            continue
        nodes = np.array([n.pos_w_m for n in ng.nodes], dtype=np.float64).reshape(-1, 3)
        g.graphs.append((ng.t_ns, nodes))
    return g


@dataclass(frozen=True)
class SectorSplit:
    """Fig. 6 for one section: the nodes ``(K, 3)``, the UAV position ``p (3,)``, the masks of
    L_y (y < P_y), H_y, L_z (z < P_z), H_z, and Eq. 1: ``c_y``, ``c_z`` (NaN where a side is
    empty)."""

    nodes: NDArray[np.float64]
    p: NDArray[np.float64]
    l_y: NDArray[np.bool_]
    h_y: NDArray[np.bool_]
    l_z: NDArray[np.bool_]
    h_z: NDArray[np.bool_]
    c_y: float
    c_z: float


def sectors(nodes_w: NDArray[np.float64], p_w: NDArray[np.float64], c_x: float,
            half_width_m: float = 1.0) -> SectorSplit:
    """The paper's sectors (Fig. 6, Algorithm 1 lines 4-7) of the nodes within
    ``half_width_m`` of ``c_x`` along x, split at the UAV position ``p_w``, and Eq. 1's
    ``C_{y|z} = (mu(L) + mu(H)) / 2``."""
    n = np.asarray(nodes_w, dtype=np.float64).reshape(-1, 3)
    n = n[np.abs(n[:, 0] - c_x) <= half_width_m]
    p = np.asarray(p_w, dtype=np.float64).reshape(3)
    l_y, h_y = n[:, 1] < p[1], n[:, 1] > p[1]
    l_z, h_z = n[:, 2] < p[2], n[:, 2] > p[2]

    def eq1(lo: NDArray[np.bool_], hi: NDArray[np.bool_], k: int) -> float:
        if not lo.any() or not hi.any():
            return math.nan
        return 0.5 * (float(n[lo, k].mean()) + float(n[hi, k].mean()))

    return SectorSplit(n, p, l_y, h_y, l_z, h_z, eq1(l_y, h_y, 1), eq1(l_z, h_z, 2))


def _at(series: list[tuple[int, NDArray[np.float64]]], t_ns: int) -> NDArray[np.float64] | None:
    if not series:
        return None
    ts = np.array([t for t, _ in series])
    i = int(np.clip(np.searchsorted(ts, t_ns), 0, len(ts) - 1))
    if i > 0 and abs(ts[i - 1] - t_ns) < abs(ts[i] - t_ns):
        i -= 1
    return series[i][1]


# ------------------------------------------------------------------------------ inputs


@dataclass(frozen=True)
class PaperFigureInputs:
    """Everything the paper's figures draw. ``model``: the sparse model's arrays; ``ci_within``
    (point id -> images within the 95 % interval, 0 when not validated) and ``validated_ids``
    from Eqs. 3-4; ``paper``: the :class:`~services.inspection.paper.PaperQuality`;
    ``pair_matches``: Fig. 9's ``(xy_a (K, 2), xy_b (K, 2), validated (K,))`` or None;
    ``pair_images``: the two images' paths; ``dense_xyz (N, 3)`` / ``dense_rgb (N, 3)``;
    ``intrinsics``: ``(fx, fy, cx, cy, width, height)`` [px]; ``frame_t_ns``: every frame's
    stamp (for the frame rate); ``hfov_deg``; ``frame_jpeg``: one frame for Fig. 19;
    ``graph``: :class:`FlightGraph` or None; ``per_image``: name -> (RMS [px], tie points);
    ``sections_figure``: the report's design-vs-measured figure (relative path) or None;
    ``section_half_width_m``: the navigator's L/H section (the paper profile's 1 m)."""

    model: ModelArrays
    ci_within: Mapping[int, int]
    paper: Any
    pair_matches: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]] | None
    pair_images: tuple[Path, Path] | None
    dense_xyz: NDArray[np.float64]
    dense_rgb: NDArray[np.uint8] | None
    intrinsics: tuple[float, float, float, float, int, int]
    frame_t_ns: Sequence[int]
    hfov_deg: float | None
    frame_jpeg: bytes | None
    graph: FlightGraph | None
    per_image: Mapping[str, tuple[float, int]]
    sections_figure: str | None = None
    section_half_width_m: float = 1.0


def pair_matches(database_path: str | Path, rec: Any, image_a: str, image_b: str,
                 validated_ids: set[int]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]] | None:
    """Fig. 9's matches of one pair from a COLMAP database: keypoint coordinates in both images
    [px] and whether each match is one validated 3D point in both (as
    :func:`services.inspection.paper.pair_ties` counts them)."""
    import pycolmap

    with pycolmap.Database.open(str(database_path)) as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        if image_a not in ids or image_b not in ids:
            return None
        a, b = ids[image_a], ids[image_b]
        m = np.asarray(db.read_matches(a, b), dtype=np.int64).reshape(-1, 2)
        ka = np.asarray(db.read_keypoints(a), dtype=np.float64)[:, :2]
        kb = np.asarray(db.read_keypoints(b), dtype=np.float64)[:, :2]
    by_name = {rec.image(i).name: i for i in rec.reg_image_ids()}

    def p3d(name: str) -> NDArray[np.int64]:
        iid = by_name.get(name)
        if iid is None:
            return np.full(max(len(ka), len(kb)), -1, dtype=np.int64)
        return np.array([p.point3D_id if p.has_point3D() else -1
                         for p in rec.image(iid).points2D], dtype=np.int64)

    pa, pb = p3d(image_a), p3d(image_b)
    if not len(m):
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=bool)
    ia, ib = pa[m[:, 0]], pb[m[:, 1]]
    ok = (ia == ib) & (ia >= 0) & np.isin(ia, np.array(sorted(validated_ids), dtype=np.int64))
    return ka[m[:, 0]], kb[m[:, 1]], ok


# ------------------------------------------------------------------------------ figures


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _sub(a: NDArray, n: int, seed: int = 0) -> NDArray[np.int64]:
    """At most ``n`` indices of ``a``, evenly drawn (fixed seed: the figures do not change
    between runs of the same data)."""
    if len(a) <= n:
        return np.arange(len(a))
    return np.sort(np.random.default_rng(seed).choice(len(a), n, replace=False))


def _fig5(g: FlightGraph, path: Path) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(11, 4.2))
    allnodes = np.vstack([n for _, n in g.graphs]) if g.graphs else np.zeros((0, 3))
    # as the paper's sketch (a "bidirectional example, the Z-axis is not considered"): the nodes
    # within 0.75 m of the flight's height, i.e. the walls' left and right sectors
    z0 = float(np.median([p[2] for _, p in g.track])) if g.track else 3.5
    band = allnodes[np.abs(allnodes[:, 2] - z0) <= 0.75]
    k = _sub(band, 60000)
    ax.scatter(band[k, 0], band[k, 1], s=2, c="0.55",
               label=f"graph nodes at the flight's height ({z0:.1f} +- 0.75 m), all snapshots")
    if g.waypoints:
        w = np.array([c for _, c in g.waypoints])
        ax.plot(w[:, 0], w[:, 1], ".-", c="tab:red", ms=3, lw=0.8,
                label="sequence of nodes (C_x, C_y)")
    if g.track:
        tr = np.array([p for _, p in g.track])
        ax.plot(tr[:, 0], tr[:, 1], c="tab:blue", lw=1.0, label="UAV (estimate)")
    if g.graphs and g.track:  # the LiDAR's arrows to the walls from one pose mid-flight
        t, nodes = g.graphs[len(g.graphs) // 2]
        p = _at(g.track, t)
        if p is not None and len(nodes):
            near = nodes[(np.abs(nodes[:, 0] - p[0]) < 6.0) & (np.abs(nodes[:, 2] - z0) <= 0.75)]
            walls = near[np.abs(near[:, 1] - p[1]) > 3.0]
            for q in walls[_sub(walls, 14, 1)]:
                ax.annotate("", xy=(q[0], q[1]), xytext=(p[0], p[1]),
                            arrowprops={"arrowstyle": "->", "color": "tab:green", "lw": 0.8})
            ax.plot([], [], c="tab:green", label="LiDAR to the walls (one pose)")
    ax.set_xlabel("x along the tunnel [m]")
    ax.set_ylabel("y (left) [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title("Fig. 5: top view, the navigator's graph and the sequence of nodes")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return (f"{len(g.graphs)} recorded graph snapshots ({len(allnodes)} node positions, "
            f"{len(band)} at the flight's height), "
            f"{len(g.waypoints)} waypoints, the estimate's track (nav/graph, nav/waypoint, "
            "state/estimate of the recording).")


def _pick_section(g: FlightGraph, half: float) -> tuple[SectorSplit, NDArray, float] | None:
    """A snapshot mid-flight with nodes in every sector at its waypoint's C_x."""
    order = sorted(range(len(g.graphs)), key=lambda i: abs(i - len(g.graphs) / 2))
    for i in order:
        t, nodes = g.graphs[i]
        p, c = _at(g.track, t), _at(g.waypoints, t)
        if p is None or c is None or not len(nodes):
            continue
        s = sectors(nodes, p, float(c[0]), half)
        if all(m.sum() >= 3 for m in (s.l_y, s.h_y, s.l_z, s.h_z)):
            return s, c, t / 1e9
    return None


def _fig6(g: FlightGraph, half: float, path: Path) -> str | None:
    pick = _pick_section(g, half)
    if pick is None:
        return None
    s, c, t_s = pick
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 5))
    n, p = s.nodes, s.p
    quad = [("top-left: H_z and L_y", s.h_z & s.l_y, "tab:purple"),
            ("top-right: H_z and H_y", s.h_z & s.h_y, "tab:orange"),
            ("bottom-right: L_z and H_y", s.l_z & s.h_y, "tab:green"),
            ("bottom-left: L_z and L_y", s.l_z & s.l_y, "tab:blue")]
    for label, m, col in quad:
        ax.scatter(n[m, 1], n[m, 2], s=6, c=col, label=f"{label} ({int(m.sum())})")
    ax.axvline(p[1], c="k", lw=0.6)
    ax.axhline(p[2], c="k", lw=0.6)
    ax.plot(p[1], p[2], "k^", ms=9, label="UAV (P_y, P_z)")
    for m, k, col in ((s.l_y, 1, "tab:blue"), (s.h_y, 1, "tab:orange")):
        ax.axvline(float(n[m, k].mean()), c=col, ls=":", lw=1)
    for m, k, col in ((s.l_z, 2, "tab:green"), (s.h_z, 2, "tab:purple")):
        ax.axhline(float(n[m, k].mean()), c=col, ls=":", lw=1)
    ax.plot(s.c_y, s.c_z, "r*", ms=14, label=f"Eq. 1: C = ({s.c_y:.2f}, {s.c_z:.2f}) m")
    ax.plot(c[1], c[2], "rx", ms=9, label=f"the navigator's C ({c[1]:.2f}, {c[2]:.2f}) m")
    # y grows to the right, as in the paper's sketch (its H_y sectors are the right ones): the
    # section seen from ahead of the UAV, looking back along -x
    ax.set_xlabel("y (world, + to the vehicle's left) [m]")
    ax.set_ylabel("z (up) [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.set_title(f"Fig. 6: sectors at C_x = {c[0]:.1f} m (t = {t_s:.1f} s), nodes within "
                 f"{half:g} m\ndotted: the sectors' means", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return (f"{len(n)} graph nodes of the section at C_x = {c[0]:.1f} m; Eq. 1 from them gives "
            f"C_y = {s.c_y:.3f}, C_z = {s.c_z:.3f} m; the navigator published "
            f"({c[1]:.3f}, {c[2]:.3f}) m (its own snapshot of the graph, up to a scan apart).")


def _scatter3d(ax: Any, xyz: NDArray, colors: Any, s: float = 0.5, **kw: Any) -> Any:
    # the few outliers beyond the 0.5-99.5 percentile box are not drawn (they set the limits
    # of an equal-axes view otherwise)
    lo, hi = np.nanpercentile(xyz, 0.5, axis=0), np.nanpercentile(xyz, 99.5, axis=0)
    keep = np.all((xyz >= lo) & (xyz <= hi), axis=1)
    c = colors[keep] if isinstance(colors, np.ndarray) and len(colors) == len(xyz) else colors
    return ax.scatter(xyz[keep, 0], xyz[keep, 1], xyz[keep, 2], c=c, s=s, depthshade=False,
                      **kw)


def _roof_cut(xyz: NDArray, centres: NDArray) -> tuple[NDArray[np.bool_], float]:
    """The points below 1.5 m above the cameras' median height (the roof cut away, so that a
    view from above shows the floor, the walls and the camera track inside) and that height."""
    z0 = float(np.median(centres[:, 2])) if len(centres) else float(np.median(xyz[:, 2]))
    cut = z0 + 1.5
    return xyz[:, 2] <= cut, cut


def _equal3d(ax: Any, xyz: NDArray, centres: NDArray | None = None) -> None:
    """Axis limits from the points' 0.5-99.5 percentiles (and the cameras), one scale on all
    three axes (the box's aspect follows the extents: a tunnel stays long and thin)."""
    pts = xyz if centres is None or not len(centres) else np.vstack([xyz, centres])
    lo, hi = np.nanpercentile(pts, 0.5, axis=0), np.nanpercentile(pts, 99.5, axis=0)
    if centres is not None and len(centres):
        lo, hi = np.minimum(lo, centres.min(axis=0)), np.maximum(hi, centres.max(axis=0))
    span = np.maximum(hi - lo, 1e-3)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(span / span.max()), zoom=1.1)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")


def _fig8(m: ModelArrays, path: Path) -> str:
    plt = _plt()
    fig = plt.figure(figsize=(10, 5))
    ax = fig.add_subplot(projection="3d", computed_zorder=False)
    low, cut = _roof_cut(m.xyz, m.centres)
    k = _sub(m.xyz, 30000)
    k = k[low[k]]
    _scatter3d(ax, m.xyz[k], m.rgb[k] / 255.0, s=0.6)
    ax.scatter(m.centres[:, 0], m.centres[:, 1], m.centres[:, 2], c="tab:blue", s=12,
               marker="s", label="camera position per image")
    fwd = m.r_w_opt[:, :, 2] * 1.5
    ax.quiver(m.centres[:, 0], m.centres[:, 1], m.centres[:, 2], fwd[:, 0], fwd[:, 1],
              fwd[:, 2], color="tab:blue", lw=0.6)
    _equal3d(ax, m.xyz[k], m.centres)
    ax.view_init(elev=25, azim=-60)
    ax.legend(fontsize=7)
    ax.set_title("Fig. 8: camera position of each image and the sparse scene (SfM)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return (f"{len(m.names)} registered images, {len(m.xyz)} sparse points in their own "
            f"colours (the roof above z = {cut:.1f} m cut away to show the cameras).")


def _fig9(inp: PaperFigureInputs, path: Path) -> str | None:
    import cv2

    if inp.pair_matches is None or inp.pair_images is None:
        return None
    a, b = (cv2.imread(str(p), cv2.IMREAD_COLOR) for p in inp.pair_images)
    if a is None or b is None:
        return None
    xa, xb, ok = inp.pair_matches
    plt = _plt()
    fig, ax = plt.subplots(figsize=(12, 3.8))
    w = a.shape[1]
    ax.imshow(np.hstack([a, b])[:, :, ::-1])
    # at most 300 lines drawn (the paper's pair had 282), in proportion, counted in full
    keep = np.zeros(len(ok), dtype=bool)
    keep[_sub(ok, 300, 2)] = True
    for sel, col in ((~ok & keep, "tab:red"), (ok & keep, "tab:blue")):
        for p, q in zip(xa[sel], xb[sel], strict=True):
            ax.plot([p[0], q[0] + w], [p[1], q[1]], c=col, lw=0.5, alpha=0.8)
    ax.set_axis_off()
    na, nb = (p.name for p in inp.pair_images)
    ax.set_title(f"Fig. 9: {na} and {nb}: {len(ok)} homologous points, {int(ok.sum())} "
                 f"validated (blue), {int((~ok).sum())} invalidated (red)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    p = inp.paper
    drawn = f" ({int(keep.sum())} drawn)" if keep.sum() < len(ok) else ""
    return (f"The pair with the most tie points{drawn}; validated: one 3D point in both "
            f"images whose 95 % variation (Eqs. 3-4) is within the operator threshold "
            f"{1000 * p.threshold_m:g} mm (the paper's example: 282 points, 138 validated).")


def _fig13(inp: PaperFigureInputs, path: Path) -> str:
    plt = _plt()
    m = inp.model
    within = np.array([inp.ci_within.get(int(i), 0) for i in m.point_ids], dtype=np.float64)
    fig = plt.figure(figsize=(10, 5))
    ax = fig.add_subplot(projection="3d", computed_zorder=False)
    low, cut = _roof_cut(m.xyz, m.centres)
    k = _sub(m.xyz, 30000)
    k = k[low[k]]
    sc = _scatter3d(ax, m.xyz[k], within[k], s=0.8, cmap="RdYlBu", vmin=0,
                    vmax=max(3.0, float(np.percentile(within, 99)) if len(within) else 3.0))
    fig.colorbar(sc, ax=ax, shrink=0.6, label="images within the 95 % interval")
    _equal3d(ax, m.xyz[k], m.centres)
    ax.view_init(elev=25, azim=-60)
    ax.set_title(f"Fig. 13: the confidence model (sparse points below z = {cut:.1f} m; red: "
                 "not validated)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    v = int((within > 0).sum())
    return (f"{len(within)} sparse points, {v} validated ({100 * v / max(1, len(within)):.0f} "
            "%); colour: the number of images whose sample lies within the threshold of the "
            "mean (the paper's model had ~55,000 vertices, continuous classification).")


def _fig14(inp: PaperFigureInputs, path: Path) -> str | None:
    m = inp.model
    pts = inp.dense_xyz if len(inp.dense_xyz) else m.xyz
    if not len(pts) or not len(m.centres):
        return None
    fx, fy, cx, cy, w, h = inp.intrinsics
    low, cut = _roof_cut(pts, m.centres)
    k = _sub(pts, 60000)
    k = k[low[k]]
    cnt = overlap_counts(pts[k], m.centres, m.r_w_opt, fx, fy, cx, cy, int(w), int(h))
    plt = _plt()
    fig = plt.figure(figsize=(10, 5))
    ax = fig.add_subplot(projection="3d", computed_zorder=False)
    sc = _scatter3d(ax, pts[k], np.minimum(cnt, 10), s=0.6, cmap="RdYlBu", vmin=1, vmax=10)
    ax.scatter(m.centres[:, 0], m.centres[:, 1], m.centres[:, 2], c="k", s=8, marker="s",
               label="camera locations")
    fig.colorbar(sc, ax=ax, shrink=0.6, label="overlapping images (10: > 9)")
    _equal3d(ax, pts[k], m.centres)
    ax.view_init(elev=25, azim=-60)
    ax.legend(fontsize=7)
    ax.set_title(f"Fig. 14: camera locations and image overlap (roof above z = {cut:.1f} m "
                 "cut away)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    seen = cnt[cnt > 0]
    med = float(np.median(seen)) if len(seen) else math.nan
    return (f"{'dense' if len(inp.dense_xyz) else 'sparse'} surface, {len(k)} points drawn; "
            f"median {med:.0f} images per point, {100 * float((cnt > 9).mean()):.0f} % of "
            "points in more than nine (frame test, no occlusion).")


def _model_rgb(inp: PaperFigureInputs) -> tuple[NDArray, NDArray, str]:
    if len(inp.dense_xyz) and inp.dense_rgb is not None and len(inp.dense_rgb) == len(
            inp.dense_xyz):
        return inp.dense_xyz, inp.dense_rgb, "dense"
    return inp.model.xyz, inp.model.rgb, "sparse"


def _fig15(inp: PaperFigureInputs, path: Path) -> str:
    xyz, rgb, surf = _model_rgb(inp)
    plt = _plt()
    fig = plt.figure(figsize=(10, 5.5))
    ax = fig.add_subplot(projection="3d", computed_zorder=False)
    k = _sub(xyz, 80000)
    _scatter3d(ax, xyz[k], rgb[k] / 255.0, s=0.6)
    _equal3d(ax, xyz[k])
    ax.view_init(elev=12, azim=-20)
    ax.set_title(f"Fig. 15: the reconstructed tunnel in its own colours ({surf} surface)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return f"{len(xyz)} {surf} points ({len(k)} drawn)."


def _fig19(inp: PaperFigureInputs, path: Path) -> str | None:
    import cv2

    if not inp.frame_jpeg:
        return None
    img = cv2.imdecode(np.frombuffer(inp.frame_jpeg, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 8 * img.shape[0] / img.shape[1] + 0.4))
    ax.imshow(img[:, :, ::-1])
    ax.set_axis_off()
    ax.set_title(f"Fig. 19 (b): a frame of the run's camera ({img.shape[1]} x {img.shape[0]})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return "A frame mid-flight, as recorded (before undistortion)."


def _fig20(inp: PaperFigureInputs, path: Path) -> str:
    xyz, rgb, surf = _model_rgb(inp)
    plt = _plt()
    fig = plt.figure(figsize=(13, 4.5))
    k = _sub(xyz, 60000)
    views = (("(a) isometric", 30, -55), ("(b) front (along +x)", 0, -180),
             ("(c) side (from the left)", 0, -90))
    for i, (title, elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, 3, i + 1, projection="3d", computed_zorder=False)
        _scatter3d(ax, xyz[k], rgb[k] / 255.0, s=0.5)
        _equal3d(ax, xyz[k])
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(title, fontsize=9)
    fig.suptitle(f"Fig. 20: the reconstructed tunnel ({surf} surface)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return f"{surf} surface, {len(k)} points drawn in each view."


_T2_COLOURS = {"red": "tab:red", "yellow": "gold", "green": "tab:green", "blue": "tab:blue"}


def _fig21(inp: PaperFigureInputs, path: Path) -> str:
    from services.inspection.paper import TABLE2, table2_class_index

    m = inp.model
    cls = table2_class_index(m.gsd_m * 100.0)
    cols = np.array([_T2_COLOURS[c] for c, _, _ in TABLE2] + ["0.7"])
    plt = _plt()
    fig = plt.figure(figsize=(13, 4.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d", computed_zorder=False)
    low, cut = _roof_cut(m.xyz, m.centres)
    k = _sub(m.xyz, 30000)
    k = k[low[k]]
    _scatter3d(ax, m.xyz[k], cols[cls[k]], s=0.8)
    _equal3d(ax, m.xyz[k], m.centres)
    ax.view_init(elev=25, azim=-60)
    ax.set_title(f"confidence map (Table 2's classes by GSD), below z = {cut:.1f} m",
                 fontsize=9)
    ax2 = fig.add_subplot(1, 2, 2)
    rows = inp.paper.table2
    x = np.arange(len(rows))
    ax2.bar(x - 0.2, [r.percentage for r in rows], 0.4, color=[_T2_COLOURS[r.colour] for r in rows],
            label="this run (sparse points)")
    ax2.bar(x + 0.2, [r.published_percentage for r in rows], 0.4, color="none", edgecolor="k",
            label="the paper (pixels)")
    ax2.set_xticks(x, [f"{r.colour}\n{r.level}\n{r.gsd_cm:g} cm" for r in rows])
    ax2.set_ylabel("%")
    ax2.legend(fontsize=8)
    ax2.set_title("histogram", fontsize=9)
    fig.suptitle("Fig. 21: confidence map of the photogrammetry model")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return ("Sparse points coloured by Table 2's class (the GSD nearest on a log scale; grey: "
            "no camera sees the point in front); the paper's map is of the GoPro model's pixels.")


def _fig23(inp: PaperFigureInputs, path: Path) -> str:
    plt = _plt()
    bins = inp.paper.tie_points
    fig, ax = plt.subplots(1, 2, figsize=(12, 4))
    labels = [f"<= {b.distance_hi_m:g} m" if b.distance_lo_m == 0 else
              (f"> {b.distance_lo_m:g} m" if math.isinf(b.distance_hi_m) else
               f"{b.distance_lo_m:g}-{b.distance_hi_m:g} m") for b in bins]
    x = np.arange(len(bins))
    ax[0].bar(x - 0.2, [b.validated for b in bins], 0.4, color="tab:blue", label="validated")
    ax[0].bar(x + 0.2, [b.invalidated for b in bins], 0.4, color="tab:orange",
              label="invalidated")
    for i, b in enumerate(bins):
        ax[0].annotate(f"{100 * b.share_of_tie_points:.0f} %", (i, max(b.validated,
                       b.invalidated)), ha="center", va="bottom", fontsize=8)
    ax[0].set_xticks(x, labels)
    ax[0].set_xlabel("distance between the pair's cameras")
    ax[0].set_ylabel("tie points")
    ax[0].legend()
    ax[0].set_title("tie points by image-pair distance (the paper's bins)", fontsize=9)
    pi = [v for v in inp.per_image.values() if math.isfinite(v[0])]
    if pi:
        a = np.array(pi, dtype=np.float64)
        ax[1].scatter(a[:, 1], a[:, 0], s=8)
    ax[1].axvline(100, c="0.5", ls=":", lw=0.8)
    ax[1].axvline(40, c="0.5", ls=":", lw=0.8)
    ax[1].set_xlabel("tie points in the image")
    ax[1].set_ylabel("RMS reprojection error (Eq. 5) [px]")
    ax[1].set_title("per image (the paper: < 1 px above 100, > 2 px below 40)", fontsize=9)
    fig.suptitle("Fig. 23: tie point statistic")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return "Sparse model; validation by Eqs. 3-4 at 95 % (threshold as in Fig. 9)."


def _table1(inp: PaperFigureInputs) -> tuple[str, Any]:
    fx, _, _, _, w, h = inp.intrinsics
    t = np.sort(np.asarray(inp.frame_t_ns, dtype=np.float64))
    fps = 1e9 / float(np.median(np.diff(t))) if len(t) > 1 else math.nan
    hfov = inp.hfov_deg if inp.hfov_deg is not None else math.degrees(2 * math.atan(w / 2 / fx))
    vfov = math.degrees(2 * math.atan(h / 2 / fx))
    rows = [[*r] for r in TABLE1_PAPER]
    rows.append(["this run (simulated camera)", f"{w * h / 1e6:.1f}MP ({w}x{h} pixels)",
                 f"{fps:.1f}", f"{hfov:.1f} x {vfov:.1f}"])
    return ("t", (["camera", "video resolution", "frame rate (fps)", "FoV h x v [deg]"], rows))


def _table2(inp: PaperFigureInputs) -> tuple[str, Any]:
    return ("t", (["colour", "confidence level", "estimated GSD (cm)", "points here",
                   "share here (%)", "the paper's pixels (%)", "GSD median here (cm)"],
                  [[r.colour, r.level, f"{r.gsd_cm:g}", r.count, f"{r.percentage:.2f}",
                    f"{r.published_percentage:.2f}",
                    "n/a" if r.gsd_median_cm is None else f"{r.gsd_median_cm:.2f}"]
                   for r in inp.paper.table2]))


# ------------------------------------------------------------------------------ the section


def paper_section(inp: PaperFigureInputs, out_dir: str | Path) -> list[tuple[str, Any]]:
    """Draw the paper's figures under ``out_dir/figures/paper/`` and return the report items
    (module docstring). A figure whose drawing fails is listed with the error, not dropped."""
    out = Path(out_dir)
    (out / SUBDIR).mkdir(parents=True, exist_ok=True)
    items: list[tuple[str, Any]] = [("h2", "The paper's figures and tables (numbered as in the "
                                           "paper, from this run's data)")]
    missing: list[list[str]] = []

    def fig(label: str, key: str, fn: Any, *args: Any, why_none: str = "") -> None:
        rel = f"{SUBDIR}/{key}.png"
        try:
            note = fn(*args, out / rel)
        except Exception as exc:  # noqa: BLE001 - one figure must not lose the others
            missing.append([label, f"could not be drawn: {type(exc).__name__}: {exc}"])
            return
        if note is None:
            missing.append([label, why_none])
            return
        items.append(("img", (f"{label}. {note}", rel)))

    items.append(("p", "**Table 1**: video specification of the cameras (the paper's two, and "
                       "the camera of this run)."))
    items.append(_table1(inp))
    g = inp.graph
    if g is not None and g.graphs:
        fig("Fig. 5", "fig05_graph_top", _fig5, g)
        fig("Fig. 6", "fig06_sectors", _fig6, g, inp.section_half_width_m,
            why_none="no recorded graph snapshot has nodes in all four sectors at its C_x")
    else:
        why = ("the recording has no nav/graph (the navigator's graph is not recorded, or the "
               "run has no navigator)")
        missing += [["Fig. 5", why], ["Fig. 6", why]]
    fig("Fig. 8", "fig08_cameras_sparse", _fig8, inp.model)
    fig("Fig. 9", "fig09_matches", _fig9, inp,
        why_none="no matched pair of registered images (or their images) to draw")
    fig("Fig. 13", "fig13_confidence_model", _fig13, inp)
    fig("Fig. 14", "fig14_overlap", _fig14, inp, why_none="no surface or no registered camera")
    fig("Fig. 15", "fig15_model", _fig15, inp)
    fig("Fig. 19", "fig19_frame", _fig19, inp, why_none="no frame in the run")
    fig("Fig. 20", "fig20_model_views", _fig20, inp)
    fig("Fig. 21", "fig21_confidence_map", _fig21, inp)
    items.append(("p", "**Table 2**: summary of the qualitative evaluation (this run's sparse "
                       "points by class, beside the paper's pixel percentages)."))
    items.append(_table2(inp))
    if inp.sections_figure:
        items.append(("img", ("Fig. 22. Design (grey in the paper) vs the measured cross-"
                              "section, dense surface (the report's sections figure).",
                              inp.sections_figure)))
    else:
        missing.append(["Fig. 22", "no cross-section figure in this report"])
    fig("Fig. 23", "fig23_tie_points", _fig23, inp)
    missing += [[a, b] for a, b in NOT_REPRODUCIBLE]
    items.append(("p", "Figures not reproduced here, and why:"))
    items.append(("t", (["figure", "why not"], missing)))
    return items


# ------------------------------------------------------------------------------ from a run


def _navigator_half_width(config: Mapping[str, Any] | None) -> float:
    """The paper profile's ``paper_section_half_width_m`` from the run's config, else 1 m."""
    try:
        core = config["services"]["navigator"]["params"]["core"]  # type: ignore[index]
        return float(core.get("paper_section_half_width_m", 1.0))
    except (KeyError, TypeError, ValueError, AttributeError):
        return 1.0


def figure_inputs(run: Any, res: Any, k: Any, paper_q: Any, dense: Any) -> PaperFigureInputs:
    """:class:`PaperFigureInputs` from :func:`services.inspection.pipeline.run_pipeline`'s
    state: the run (``RunData``), the SfM result, the pinhole intrinsics the SfM used (the
    images are undistorted onto it), the :class:`~services.inspection.paper.PaperQuality` and
    the dense cloud. Eqs. 3-4 are evaluated again here for the per-point counts (what
    ``paper_quality`` keeps is their summary)."""
    from services.inspection.paper import (
        PaperQualityParams,
        tie_point_samples,
        validate_tie_points,
    )

    rec = res.reconstruction
    params = PaperQualityParams(threshold_m=paper_q.threshold_m, confidence=paper_q.confidence)
    cis = validate_tie_points(tie_point_samples(rec), params)
    ok = {i for i, c in cis.items() if c.validated}
    within = {i: c.n_within for i, c in cis.items()}
    model = model_arrays(rec, float(k.fx), order=tuple(res.registered))
    pair = paper_q.fig9_pair
    matches = images = None
    if pair is not None:
        matches = pair_matches(res.database_path, rec, pair.image_a, pair.image_b, ok)
        images = (Path(res.image_dir) / pair.image_a, Path(res.image_dir) / pair.image_b)
    try:
        graph: FlightGraph | None = flight_graph(run.path)
    except Exception:  # noqa: BLE001 - Figs. 5-6 then say the graph could not be read
        graph = None
    frames = run.frames
    colors = getattr(dense, "colors", None)
    return PaperFigureInputs(
        model=model, ci_within=within, paper=paper_q, pair_matches=matches, pair_images=images,
        dense_xyz=np.asarray(dense.points, dtype=np.float64).reshape(-1, 3),
        dense_rgb=None if colors is None else np.asarray(colors, dtype=np.uint8),
        intrinsics=(float(k.fx), float(k.fy), float(k.cx), float(k.cy), int(k.width),
                    int(k.height)),
        frame_t_ns=[f.t_ns for f in frames], hfov_deg=None,
        frame_jpeg=frames[len(frames) // 2].data if frames else None, graph=graph,
        per_image={n: (float(s.rms_reprojection_px), int(s.n_tie_points))
                   for n, s in res.per_image.items()},
        sections_figure="figures/sections.png",
        section_half_width_m=_navigator_half_width(run.config))
