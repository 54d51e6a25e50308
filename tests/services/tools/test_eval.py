"""``adit eval``: the matrix, the goals, the table writer (no flights here; tests/bench flies)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from domain.world import FAMILY_KINDS, WorldKind
from services.tools import eval as ev
from services.tools.cli import build_parser
from services.tools.mission_cli import DEFAULT_PROFILE, mission_overrides


def test_matrix_covers_the_issue():
    """>= 7 worlds x 3 seeds: the built-ins and every family, with curves to 300 m, an
    S-curve, grades to +-4 %, the lay-by, obstacles and junctions; seed 0 not among them."""
    cells = ev.plan()
    assert len(ev.MATRIX) >= 7 and len(cells) == 3 * len(ev.MATRIX)
    kinds = {w.kind for w in ev.MATRIX}
    assert FAMILY_KINDS | {WorldKind.HIGHWAY, WorldKind.MINE} <= kinds
    assert min(abs(w.curve_radius_m) for w in ev.MATRIX if w.curve_radius_m) <= 300.0
    assert any(w.s_curve for w in ev.MATRIX)
    assert {max(w.grade for w in ev.MATRIX), min(w.grade for w in ev.MATRIX)} == {0.04, -0.04}
    assert 0 not in ev.DEFAULT_SEEDS and len(ev.DEFAULT_SEEDS) == 3
    assert len({w.name for w in ev.MATRIX}) == len(ev.MATRIX)
    rail = ev.world_named("rail")
    assert rail.clearance_goal_m == 0.8
    assert {w.name for w in ev.MATRIX if w.speed_goal_mps == 2.0} == {"mine", "mine_junction"}
    with pytest.raises(ValueError, match="no world 'moon'"):
        ev.plan(["moon"])


@pytest.mark.parametrize("world", ev.MATRIX, ids=lambda w: w.name)
def test_each_cell_is_the_profile_with_only_its_world(world: ev.EvalWorld):
    """The frozen parameters: a cell's mission changes the [world], the mission length and the
    instance, and no service parameter beyond what `adit mission` derives from the world for
    every world alike."""
    argv = ["mission", *world.mission_args(2, 60.0), "--instance", "4"]
    ov = mission_overrides(build_parser().parse_args(argv), DEFAULT_PROFILE)
    assert ov["world.kind"] == world.kind.value and ov["world.seed"] == 2
    assert ov["deploy.instance"] == 4
    assert ov.get("world.curve_radius_m", 0.0) == world.curve_radius_m
    assert ov.get("world.grade", 0.0) == world.grade
    assert ov.get("world.s_curve", False) is world.s_curve
    assert "--set" not in world.mission_args(2, 60.0) or world.s_curve
    tuned = [k for k in ov if k.startswith("services.") and not k.endswith(
        ("core.length_m", "mission_length_m", "axis.enabled", "extra_layouts"))]
    assert tuned == [], tuned


def _flight(world: str, seed: int, **kw) -> ev.EvalFlight:
    summary = {"landed": True, "collisions": 0, "distance_m": 60.2, "mean_speed_mps": 3.2,
               "centring_rms_m": 0.05, "centring_max_m": 0.2, "min_clearance_m": 2.0,
               "ekf_rmse_m": 0.04, "flight_time_s": 40.0, "final_phase": "landed",
               "final_reason": "done", "target_length_m": 60.0, "mission_distance_m": 60.1}
    summary.update(kw)
    return ev.flight_from_summary(ev.world_named(world), seed, 1, summary, 123.4, "/r")


def test_goals():
    assert _flight("highway", 1).goals_missed == ()
    assert _flight("highway", 1, mean_speed_mps=2.5).goals_missed == ("speed",)
    assert _flight("mine", 1, mean_speed_mps=2.5).goals_missed == ()
    assert _flight("rail", 1, min_clearance_m=0.85).goals_missed == ()
    assert _flight("box", 1, min_clearance_m=0.85).goals_missed == ("clearance",)
    f = _flight("box", 1, collisions=2, centring_rms_m=0.11, ekf_rmse_m=None)
    assert f.goals_missed == ("collisions", "centring", "ekf")
    short = _flight("metro", 1, mission_distance_m=20.0, final_reason="emergency land")
    assert not short.completed and short.goals_missed[0] == "completion"
    none = ev.flight_from_summary(ev.world_named("twin"), 3, 2, None, 5.0, "/r", "crashed")
    assert not none.completed and none.collisions is None and math.isnan(none.ekf_rmse_m)
    assert none.reason == "crashed" and "collisions" in none.goals_missed
    hit = _flight("rail", 1, landed=False, collisions=1, final_reason="following",
                  sim_failure="physics: collision with the tunnel")
    assert hit.reason == "sim: physics: collision with the tunnel; mission: following"


def test_table_files_and_summary_rows(tmp_path: Path):
    flights = [_flight("mine", 2, mean_speed_mps=2.0), _flight("highway", 1),
               _flight("highway", 2, mean_speed_mps=4.0, centring_rms_m=None),
               ev.flight_from_summary(ev.world_named("rail"), 1, 1, None, 9.0, "/r", "boom")]
    paths = ev.write_table(flights, tmp_path, header="what was flown")
    md = paths["md"].read_text()
    assert md.startswith("what was flown\n")
    assert "3/4 completed" in md and "| **median** |" in md and "| **p95** |" in md
    lines = [ln for ln in md.splitlines() if ln.startswith("| ")]
    assert [ln.split(" | ")[0] for ln in lines[1:5]] == ["| highway", "| highway", "| mine",
                                                         "| rail"]  # matrix order
    assert "boom" in md and "completion, collisions" in md
    long = _flight("box", 2, landed=False, final_reason="x" * 500)
    md = ev.write_table([long], tmp_path / "long")["md"].read_text()
    assert "x" * (ev.MD_REASON_CHARS - 3) + "..." in md and "x" * ev.MD_REASON_CHARS not in md

    rows = list(csv.reader(paths["csv"].open()))
    assert tuple(rows[0]) == ev.COLUMNS and len(rows) == 1 + 4 + 4
    med = dict(zip(rows[0], rows[5], strict=True))
    assert med["world"] == "median" and float(med["mean_speed_mps"]) == 3.2
    stats = ev.summary_rows(flights)
    assert stats["max"]["mean_speed_mps"] == 4.0 and stats["min"]["mean_speed_mps"] == 2.0
    assert stats["p95"]["mean_speed_mps"] == pytest.approx(3.92)
    assert stats["median"]["centring_rms_m"] == 0.05  # the NaNs left out

    data = json.loads(paths["json"].read_text())
    assert data["completed"] == 3 and data["flown"] == 4
    assert data["goals"]["worlds"]["rail"]["min_clearance_m"] == 0.8


def test_flights_read_back_from_an_eval_folder(tmp_path: Path):
    from services.runtime.results import write_json

    fs = [_flight("box", 3, ekf_rmse_m=None), _flight("twin", 1, collisions=1)]
    (tmp_path / "flights").mkdir()
    for f in fs:
        write_json(f, tmp_path / "flights" / f"{f.key}.json")
    back = sorted(ev.read_flights(tmp_path), key=lambda f: f.world)
    assert [f.key for f in back] == ["box-s3", "twin-s1"]
    assert math.isnan(back[0].ekf_rmse_m) and back[0].goals_missed == ("ekf",)
    assert back[1] == fs[1]


def test_command_options():
    args = build_parser().parse_args(["eval", "--worlds", "rail,box", "--seeds", "1",
                                      "--jobs", "2", "--table-only", "--out", "x"])
    assert (args.worlds, args.seeds, args.jobs, args.length) == ("rail,box", "1", 2,
                                                                ev.DEFAULT_LENGTH_M)
    with pytest.raises(ValueError, match=r"instances 39\.\.40"):
        ev.run_matrix(ev.plan(["box"], [1]), "/nonexistent", jobs=2, first_instance=39)
