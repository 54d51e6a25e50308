"""The paper's figures and tables from a run's data (services.inspection.paper_report, issue
16): the sectors and Eq. 1 of Fig. 6 against a hand-computed section, Fig. 14's overlap count,
and every figure drawn (or its absence explained) from a synthetic model, without pycolmap."""

from __future__ import annotations

import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.inspection.paper import PairTies, PaperQuality, table2_classes, tie_point_statistics
from services.inspection.paper_report import (
    NOT_REPRODUCIBLE,
    FlightGraph,
    ModelArrays,
    PaperFigureInputs,
    overlap_counts,
    paper_section,
    sectors,
)

R_W_OPT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""A camera looking along world +x (optical z = world x, optical x = world -y, y = -z)."""


def test_sectors_split_the_section_at_the_uav_and_give_eq1() -> None:
    # a section at C_x = 10 of four nodes a side, one node outside the +-1 m slab
    nodes = np.array([[10.0, 6.0, 2.0], [10.5, 6.0, 4.0],     # left wall (y > P_y: H_y)
                      [9.5, -6.0, 2.0], [10.2, -6.0, 4.0],     # right wall (L_y)
                      [10.0, 0.0, 0.0], [10.0, 1.0, 0.0],      # road (L_z)
                      [10.0, 0.0, 7.0], [10.0, -1.0, 7.0],     # crown (H_z)
                      [12.0, 9.0, 9.0]])                       # outside the slab
    p = np.array([8.0, 0.5, 3.0])
    s = sectors(nodes, p, c_x=10.0, half_width_m=1.0)
    assert len(s.nodes) == 8
    # L_y: y < 0.5 -> right wall, (0,0,0), (0,0,7), (-1,0,7): mean y (-6-6+0+0-1)/5 = -2.6
    # H_y: y > 0.5 -> left wall and (1, 0): mean (6+6+1)/3 = 13/3; C_y = (-2.6 + 13/3) / 2
    assert s.c_y == pytest.approx((-2.6 + 13.0 / 3.0) / 2.0)
    # L_z: z < 3 -> 2, 2, 0, 0: mean 1; H_z: z > 3 -> 4, 4, 7, 7: mean 5.5; C_z = 3.25
    assert s.c_z == pytest.approx(3.25)
    assert int(s.l_y.sum()) == 5 and int(s.h_y.sum()) == 3
    assert int(s.l_z.sum()) == 4 and int(s.h_z.sum()) == 4
    empty = sectors(nodes[:2], np.array([8.0, 0.5, 1.0]), 10.0)  # none right of / below it
    assert math.isnan(empty.c_y) and math.isnan(empty.c_z)


def test_overlap_counts_the_cameras_that_image_a_point() -> None:
    cams = np.array([[0.0, 0.0, 3.0], [2.0, 0.0, 3.0], [4.0, 0.0, 3.0]])
    r = np.repeat(R_W_OPT[None], 3, axis=0)
    pts = np.array([[10.0, 0.0, 3.0],    # ahead of all three, on their axes
                    [3.0, 0.0, 3.0],     # behind the third camera
                    [10.0, 30.0, 3.0],   # far to the left: outside every frame (90 deg FoV)
                    [50.0, 0.0, 3.0]])   # beyond 30 m of the first two
    n = overlap_counts(pts, cams, r, fx=320.0, fy=320.0, cx=320.0, cy=180.0, width=640,
                       height=360)
    assert n.tolist() == [3, 2, 0, 0]


def _inputs(tmp_path: Path, graph: FlightGraph | None) -> PaperFigureInputs:
    rng = np.random.default_rng(3)
    # a tube of sparse points around the x axis at 3.5 m, cameras along it
    th = rng.uniform(0, 2 * np.pi, 3000)
    x = rng.uniform(0, 30, 3000)
    xyz = np.c_[x, 5 * np.cos(th), 3.5 + 3 * np.sin(th)]
    centres = np.c_[np.arange(0, 20, 2.0), np.zeros(10), np.full(10, 3.5)]
    model = ModelArrays(
        xyz=xyz, rgb=rng.integers(0, 255, (3000, 3)).astype(np.uint8),
        track=rng.integers(2, 8, 3000), gsd_m=rng.uniform(0.01, 0.09, 3000),
        point_ids=np.arange(3000), centres=centres, r_w_opt=np.repeat(R_W_OPT[None], 10, 0),
        names=tuple(f"f{i:03d}.jpg" for i in range(10)))
    pairs = [PairTies("f000.jpg", "f001.jpg", 2.0, 120, 40),
             PairTies("f000.jpg", "f009.jpg", 60.0, 10, 30)]
    pq = PaperQuality(threshold_m=0.02, confidence=0.95, z=1.96, n_points=3000,
                      n_validated=2000, validated_fraction=0.667, variation_median_m=0.01,
                      tie_points=tie_point_statistics(pairs), table2=table2_classes(model.gsd_m),
                      fig9_pair=pairs[0])
    img = (rng.uniform(0, 255, (180, 320, 3))).astype(np.uint8)
    for name in ("f000.jpg", "f001.jpg"):
        cv2.imwrite(str(tmp_path / name), img)
    _, jpeg = cv2.imencode(".jpg", img)
    xa = rng.uniform(0, 320, (160, 2))
    return PaperFigureInputs(
        model=model, ci_within={i: int(i % 4) for i in range(3000)}, paper=pq,
        pair_matches=(xa, xa + 3.0, np.arange(160) < 120),
        pair_images=(tmp_path / "f000.jpg", tmp_path / "f001.jpg"),
        dense_xyz=xyz, dense_rgb=model.rgb, intrinsics=(160.0, 160.0, 160.0, 90.0, 320, 180),
        frame_t_ns=[int(i * 1e8) for i in range(50)], hfov_deg=None, frame_jpeg=jpeg.tobytes(),
        graph=graph, per_image={n: (0.5 + i / 10, 100 - i) for i, n in enumerate(model.names)},
        sections_figure="figures/sections.png")


def _graph() -> FlightGraph:
    g = FlightGraph()
    for k in range(5):
        x0 = 2.0 + 4 * k
        xs = np.arange(x0, x0 + 10, 0.5)
        walls = [np.c_[xs, np.full_like(xs, s * 6.0), np.full_like(xs, z)]
                 for s in (-1, 1) for z in (1.0, 3.0, 5.0)]
        road_crown = [np.c_[xs, np.full_like(xs, y), np.full_like(xs, z)]
                      for y in (-2.0, 2.0) for z in (0.0, 7.0)]
        g.graphs.append((int(k * 2e9), np.vstack(walls + road_crown)))
        g.waypoints.append((int(k * 2e9), np.array([x0 + 2.0, 0.0, 3.5])))
        g.track.append((int(k * 2e9), np.array([x0, 0.1, 3.4])))
    return g


def test_every_figure_is_drawn_or_its_absence_explained(tmp_path: Path) -> None:
    items = paper_section(_inputs(tmp_path, _graph()), tmp_path)
    imgs = {re.match(r"Fig\. \d+", x[0]).group(0): x[1]  # type: ignore[union-attr]
            for k, x in items if k == "img"}
    labels = set(imgs)
    assert labels == {"Fig. 5", "Fig. 6", "Fig. 8", "Fig. 9", "Fig. 13", "Fig. 14", "Fig. 15",
                      "Fig. 19", "Fig. 20", "Fig. 21", "Fig. 22", "Fig. 23"}
    for rel in imgs.values():
        if rel != "figures/sections.png":  # the report's own figure
            assert (tmp_path / rel).stat().st_size > 5000, rel
    tables = [x for k, x in items if k == "t"]
    t1, t2, missing = tables
    assert t1[1][-1][1:3] == ["0.1MP (320x180 pixels)", "10.0"]  # measured frame rate
    assert t1[1][-1][3] == "90.0 x 58.7"
    assert [r[0] for r in t2[1]] == ["red", "yellow", "green", "blue"]
    assert [r[0] for r in missing[1]] == [a for a, _ in NOT_REPRODUCIBLE]
    fig6 = next(x[0] for k, x in items if k == "img" and x[0].startswith("Fig. 6"))
    # symmetric about y = 0; below P_z = 3.4 the walls' z 1, 3 and the road's 0 (mean 4/3),
    # above the walls' 5 and the crown's 7 (mean 6): C_z = (4/3 + 6) / 2 = 3.667
    assert "C_y = 0.000" in fig6 and "C_z = 3.667" in fig6


def test_without_a_graph_figs_5_and_6_say_why(tmp_path: Path) -> None:
    items = paper_section(_inputs(tmp_path, None), tmp_path)
    missing = [x for k, x in items if k == "t"][-1][1]
    why = {a: b for a, b in missing}
    assert "nav/graph" in why["Fig. 5"] and "nav/graph" in why["Fig. 6"]


def test_a_failing_figure_is_listed_with_its_error(tmp_path: Path) -> None:
    inp = _inputs(tmp_path, _graph())
    bad = PaperFigureInputs(**{**inp.__dict__, "pair_images": (tmp_path / "nope.jpg",
                                                               tmp_path / "nope2.jpg")})
    items = paper_section(bad, tmp_path)
    why = dict((a, b) for a, b in [x for k, x in items if k == "t"][-1][1])
    assert "no matched pair" in why["Fig. 9"]
