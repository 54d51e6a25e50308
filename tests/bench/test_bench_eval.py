"""``adit eval`` on a reduced matrix (issue 10), ``make bench``: three worlds of the matrix the
built-ins were not developed in (the narrow rail section with its contact wire, the box with its
parked van and duct, the mine junction), one seed each, 40 m missions, two at a time on two
instances, the profile frozen. Every flight must complete with no collision; the issue's goals
(clearance, centring, speed, EKF) are printed in the table and checked per flight separately
(``test_goals``), so a figure short of a goal does not hide whether the flights completed. The
full matrix (9 worlds x 3 seeds, 60 m) is ``adit eval``; its last table is in the README."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from services.tools import eval as ev
from services.tools.cli import main
from services.tools.mission_cli import DEFAULT_PROFILE
from tests.harness.net import free_instances

WORLDS = ("rail", "box", "mine_junction")
_flights: dict[str, ev.EvalFlight] = {}


@pytest.fixture(scope="module")
def eval_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("eval")
    first = next(n for n in range(1, 39)  # two adjacent free instances: jobs k on first + k
                 if free_instances(DEFAULT_PROFILE, 2, start=n) == [n, n + 1])
    rc = main(["eval", "--worlds", ",".join(WORLDS), "--seeds", "4", "--length", "40",
               "--jobs", "2", "--first-instance", str(first), "--timeout", "500",
               "--out", str(out)])
    print(f"adit eval exit {rc}", file=sys.stderr)
    _flights.update({f.world: f for f in ev.read_flights(out)})
    return out


@pytest.mark.timeout(1500)
def test_reduced_matrix_completes(eval_dir: Path) -> None:
    assert {"eval.md", "eval.csv", "eval.json"} <= {p.name for p in eval_dir.iterdir()}
    assert set(_flights) == set(WORLDS)
    for f in _flights.values():
        assert f.completed, (f.key, f.reason, f.run_dir)
        assert f.collisions == 0, (f.key, f.run_dir)


@pytest.mark.parametrize("world", WORLDS)
def test_goals(eval_dir: Path, world: str) -> None:
    f = _flights[world]
    assert f.goals_missed == (), (f.key, f.goals_missed, f)
