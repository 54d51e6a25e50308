"""``adit eval``: fly a matrix of worlds x seeds with the profile's parameters frozen, and tabulate.

``adit eval [--worlds W,...] [--seeds 1,2,3] [--length M] [--jobs N] [--first-instance I]
[--timeout S] [--profile P] [--out DIR] [--skip-done] [--table-only]``

A benchmark, not a test: each cell is one ``adit mission`` (its own process tree, run folder and
``summary.json``) on one world of :data:`MATRIX` with one seed, flown with the profile exactly as
it is (``deploy/mission.toml`` by default): the command passes the world (kind, curve, grade,
S-curve, seed), the mission length and the instance number, and **no parameter** of any
service, so nothing is tuned per world. The seeds change each world's as-built deviation (and
the mine's shape), the sensors' error draws and the survey of the anchors and the take-off
point; the default seeds (1, 2, 3) are not seed 0, which the built-in worlds were developed on.

``--jobs N`` flies N missions at once, each on its own instance (``--first-instance`` + k:
every port + instance, :mod:`services.runtime.instance`), so they do not collide; on a small
machine keep 1 (the default): lockstep keeps each flight's result independent of load, but
its wall time is not. Mission length: :data:`DEFAULT_LENGTH_M` (60 m; each world is built 10 m
longer, so every family's feature at 40-60 % of the length is flown past), so the full matrix
(9 worlds x 3 seeds) takes about an hour of wall time on a free 2-core machine.

Output (``--out``, default ``recordings/eval-<UTC time>``): ``runs/<world>-s<seed>/`` (the
mission's run folder, with ``eval.log``: its output), ``flights/<world>-s<seed>.json`` (one
:class:`EvalFlight`), and the table of every flight in the folder (so a matrix flown in pieces,
e.g. one world per command with the same ``--out``, ends in one table): ``eval.md``,
``eval.csv``, ``eval.json``. Columns: completion, collisions, mean speed, centring RMS and max,
min clearance, EKF RMSE, wall time, and which of the issue's goals a flight misses
(:func:`goal_misses`); then median, p95, max (and min) rows over the flights. Exit status 0 when
every flight flown completed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from domain.world import WorldKind
from services.runtime.instance import MAX_INSTANCE
from services.runtime.results import to_jsonable, write_json

__all__ = ["CENTRING_RMS_GOAL_M", "DEFAULT_LENGTH_M", "DEFAULT_SEEDS", "EKF_RMSE_GOAL_M",
           "MATRIX", "EvalFlight", "EvalWorld", "flight_from_summary", "goal_misses",
           "plan", "summary_rows", "write_table"]

DEFAULT_LENGTH_M = 60.0
"""Mission length of every flight [m] (the world is built 10 m longer)."""
DEFAULT_SEEDS = (1, 2, 3)
"""Seeds flown per world (seed 0 is what the built-in worlds were developed on)."""
COMPLETION_FRACTION = 0.95
"""A flight completes when it lands having flown this share of the mission length."""
CENTRING_RMS_GOAL_M = 0.10
EKF_RMSE_GOAL_M = 0.10


@dataclass(frozen=True)
class EvalWorld:
    """One row group of the matrix: a built-in world with its alignment, and the issue's goals
    for it (``clearance_goal_m``: the least min clearance [m]; ``speed_goal_mps``: the least
    mean speed [m/s], 3 where the section is >= 25 m², 2 in mine drifts)."""

    name: str
    kind: WorldKind
    curve_radius_m: float = 0.0
    """Plan curve radius [m], + turns left, 0 straight (from the portal)."""
    grade: float = 0.0
    s_curve: bool = False
    clearance_goal_m: float = 1.0
    speed_goal_mps: float = 3.0
    what: str = ""
    """What the world exercises (for the table)."""

    def mission_args(self, seed: int, length_m: float) -> list[str]:
        """``adit mission`` arguments for this world: the world and the mission length only."""
        args = ["--world", self.kind.value, "--length", f"{length_m:g}", "--seed", str(seed)]
        if self.curve_radius_m:
            args += ["--curve-radius", f"{self.curve_radius_m:g}"]
        if self.grade:
            args += ["--grade", f"{self.grade:g}"]
        if self.s_curve:
            args += ["--set", "world.s_curve=true"]
        return args


MATRIX: tuple[EvalWorld, ...] = (
    EvalWorld("highway", WorldKind.HIGHWAY, what="70.7 m² arched road tunnel, straight"),
    EvalWorld("highway_curve", WorldKind.HIGHWAY, curve_radius_m=300.0, grade=0.04,
              what="R 300 m left, +4 % grade"),
    EvalWorld("mine", WorldKind.MINE, speed_goal_mps=2.0,
              what="irregular mine drift (shape from the seed)"),
    EvalWorld("metro", WorldKind.METRO, curve_radius_m=300.0, s_curve=True, grade=-0.03,
              what="6 m circular bore, S-curve R 300 m, -3 %"),
    EvalWorld("horseshoe", WorldKind.HORSESHOE, curve_radius_m=-500.0, grade=0.02,
              what="47.8 m² horseshoe, lay-by, R 500 m right, +2 %"),
    EvalWorld("rail", WorldKind.RAIL, curve_radius_m=400.0, grade=0.04, clearance_goal_m=0.8,
              what="28 m² single track, contact wire 5 m up, R 400 m, +4 %"),
    EvalWorld("box", WorldKind.BOX, what="10 x 5.5 m box, parked van, hanging duct"),
    EvalWorld("twin", WorldKind.TWIN, grade=-0.04, what="twin bores, cross passage, -4 %"),
    EvalWorld("mine_junction", WorldKind.MINE_JUNCTION, grade=0.02, speed_goal_mps=2.0,
              what="D-shaped drift, side drift junction, blind ends, +2 %"),
)
"""The evaluation's worlds: the built-in highway (straight; curved with a grade), the mine drift
and the six families with their curves, grades, lay-by, obstacles and junctions."""


def world_named(name: str) -> EvalWorld:
    for w in MATRIX:
        if w.name == name:
            return w
    raise ValueError(f"no world {name!r} in the matrix ({', '.join(w.name for w in MATRIX)})")


def plan(worlds: Iterable[str] | None = None, seeds: Iterable[int] = DEFAULT_SEEDS
         ) -> list[tuple[EvalWorld, int]]:
    """The (world, seed) cells to fly, world by world (``worlds``: names, default all)."""
    chosen = MATRIX if worlds is None else tuple(world_named(n) for n in worlds)
    return [(w, int(s)) for w in chosen for s in seeds]


@dataclass(frozen=True)
class EvalFlight:
    """One cell of the table. Figures from the mission's ``summary.json``
    (:class:`services.tools.evaluate.MissionSummary`; NaN where it has none); ``completed``:
    the mission ended LANDED having flown at least :data:`COMPLETION_FRACTION` of its length
    (a landing after an emergency land short of it is not a completion);
    ``wall_time_s``: the whole ``adit mission`` process (start-up included)."""

    world: str
    seed: int
    instance: int
    completed: bool
    collisions: int | None
    distance_m: float
    mean_speed_mps: float
    centring_rms_m: float
    centring_max_m: float
    min_clearance_m: float
    ekf_rmse_m: float
    flight_time_s: float
    wall_time_s: float
    final_phase: str
    reason: str
    run_dir: str
    goals_missed: tuple[str, ...] = ()

    @property
    def key(self) -> str:
        return f"{self.world}-s{self.seed}"


def _num(d: dict[str, Any], key: str) -> float:
    v = d.get(key)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def goal_misses(world: EvalWorld, f: EvalFlight) -> tuple[str, ...]:
    """The issue's goals ``f`` misses: completion, 0 collisions, min clearance >=
    ``world.clearance_goal_m``, centring RMS <= :data:`CENTRING_RMS_GOAL_M`, mean speed >=
    ``world.speed_goal_mps``, EKF RMSE <= :data:`EKF_RMSE_GOAL_M` (a missing figure misses)."""
    out = []
    if not f.completed:
        out.append("completion")
    if f.collisions != 0:
        out.append("collisions")
    checks = (("clearance", f.min_clearance_m, world.clearance_goal_m, 1),
              ("centring", f.centring_rms_m, CENTRING_RMS_GOAL_M, -1),
              ("speed", f.mean_speed_mps, world.speed_goal_mps, 1),
              ("ekf", f.ekf_rmse_m, EKF_RMSE_GOAL_M, -1))
    for name, value, goal, sign in checks:
        if not math.isfinite(value) or (value - goal) * sign < 0:
            out.append(name)
    return tuple(out)


def flight_from_summary(world: EvalWorld, seed: int, instance: int, summary: dict[str, Any]
                        | None, wall_time_s: float, run_dir: str, note: str = "") -> EvalFlight:
    """The table's cell from a mission's ``summary.json`` data (None: the mission wrote none;
    ``note`` says why)."""
    s = summary or {}
    coll = s.get("collisions")
    reason = s.get("final_reason") or s.get("mission_reason") or s.get("error") or note
    target, flown = s.get("target_length_m"), _num(s, "mission_distance_m")
    far_enough = not isinstance(target, int | float) or (
        math.isfinite(flown) and flown >= COMPLETION_FRACTION * float(target))
    if s.get("sim_failure"):  # what ended the flight, before the mission's last word
        reason = f"sim: {s['sim_failure']}" + (f"; mission: {reason}" if reason else "")
    f = EvalFlight(
        world=world.name, seed=seed, instance=instance,
        completed=bool(s.get("landed")) and far_enough,
        collisions=int(coll) if isinstance(coll, int) else None,
        distance_m=_num(s, "distance_m"), mean_speed_mps=_num(s, "mean_speed_mps"),
        centring_rms_m=_num(s, "centring_rms_m"), centring_max_m=_num(s, "centring_max_m"),
        min_clearance_m=_num(s, "min_clearance_m"), ekf_rmse_m=_num(s, "ekf_rmse_m"),
        flight_time_s=_num(s, "flight_time_s"), wall_time_s=round(float(wall_time_s), 1),
        final_phase=str(s.get("final_phase") or s.get("mission_phase") or "none"),
        reason=str(reason or ""), run_dir=run_dir)
    return dataclasses.replace(f, goals_missed=goal_misses(world, f))


# ------------------------------------------------------------------ the table

COLUMNS = ("world", "seed", "completed", "collisions", "mean_speed_mps", "centring_rms_m",
           "centring_max_m", "min_clearance_m", "ekf_rmse_m", "wall_time_s", "distance_m",
           "goals_missed", "reason")
"""The table's columns, in order (CSV header, markdown columns)."""
STAT_COLUMNS = ("mean_speed_mps", "centring_rms_m", "centring_max_m", "min_clearance_m",
                "ekf_rmse_m", "wall_time_s", "distance_m")
"""The figures the summary rows summarise."""


def summary_rows(flights: Sequence[EvalFlight]) -> dict[str, dict[str, float]]:
    """``{"median"|"p95"|"max"|"min": {column: value}}`` over the flights' finite figures
    (NaN where no flight has one); p95 by linear interpolation (numpy's default)."""
    out: dict[str, dict[str, float]] = {k: {} for k in ("median", "p95", "max", "min")}
    for col in STAT_COLUMNS:
        v = np.array([getattr(f, col) for f in flights], dtype=float)
        v = v[np.isfinite(v)]
        for name, fn in (("median", np.median), ("p95", lambda a: np.percentile(a, 95)),
                         ("max", np.max), ("min", np.min)):
            out[name][col] = round(float(fn(v)), 3) if v.size else math.nan
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}" if math.isfinite(v) else "-"
    if isinstance(v, tuple):
        return ", ".join(v) if v else "ok"
    return str(v)


MD_REASON_CHARS = 110
"""The markdown table's ``reason`` is cut to this many characters (the CSV and JSON have it
whole)."""


def _cells(f: EvalFlight) -> list[str]:
    cells = [_fmt(getattr(f, c)) for c in COLUMNS]
    if len(cells[-1]) > MD_REASON_CHARS:
        cells[-1] = cells[-1][:MD_REASON_CHARS - 3] + "..."
    return cells


def write_table(flights: Sequence[EvalFlight], out_dir: str | Path, *,
                header: str = "") -> dict[str, Path]:
    """Write ``eval.md``, ``eval.csv`` and ``eval.json`` of ``flights`` (in matrix order)
    into ``out_dir``; returns their paths. ``header``: a paragraph for the markdown above
    the table (what was flown, with which profile)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    order = {w.name: i for i, w in enumerate(MATRIX)}
    flights = sorted(flights, key=lambda f: (order.get(f.world, len(order)), f.world, f.seed))
    stats = summary_rows(flights)
    done = sum(f.completed for f in flights)
    met = sum(not f.goals_missed for f in flights)
    collided = sum(1 for f in flights if f.collisions != 0)

    md = io.StringIO()
    if header:
        md.write(header.rstrip() + "\n\n")
    md.write(f"{done}/{len(flights)} completed, {collided} with a collision (or none "
             f"counted), {met}/{len(flights)} meet every goal.\n\n")
    md.write("| " + " | ".join(COLUMNS) + " |\n")
    md.write("|" + "|".join("---" for _ in COLUMNS) + "|\n")
    for f in flights:
        md.write("| " + " | ".join(c.replace("|", "/") for c in _cells(f)) + " |\n")
    for name, row in stats.items():
        cells = [f"**{name}**", "", f"{done}/{len(flights)}" if name == "median" else "",
                 ""] + [_fmt(row[c]) for c in STAT_COLUMNS] + ["", ""]
        md.write("| " + " | ".join(cells) + " |\n")
    paths = {"md": out / "eval.md", "csv": out / "eval.csv", "json": out / "eval.json"}
    paths["md"].write_text(md.getvalue())

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(COLUMNS)
    for f in flights:
        row = to_jsonable(f)
        w.writerow(["" if row[c] is None else ";".join(row[c]) if isinstance(row[c], list)
                    else row[c] for c in COLUMNS])
    for name, srow in stats.items():
        w.writerow([name, "", "", ""] + ["" if not math.isfinite(srow[c]) else srow[c]
                                         for c in STAT_COLUMNS] + ["", ""])
    paths["csv"].write_text(buf.getvalue())
    write_json({"flights": list(flights), "summary": stats, "completed": done,
                "flown": len(flights), "meet_every_goal": met,
                "goals": {"centring_rms_m_max": CENTRING_RMS_GOAL_M,
                          "ekf_rmse_m_max": EKF_RMSE_GOAL_M,
                          "worlds": {wd.name: {"min_clearance_m": wd.clearance_goal_m,
                                               "mean_speed_mps": wd.speed_goal_mps,
                                               "what": wd.what} for wd in MATRIX}}},
               paths["json"])
    return paths


def read_flights(out_dir: str | Path) -> list[EvalFlight]:
    """Every ``flights/*.json`` in ``out_dir`` (an eval folder flown in pieces)."""
    fields = {f.name for f in dataclasses.fields(EvalFlight)}
    out = []
    for p in sorted((Path(out_dir) / "flights").glob("*.json")):
        d = {k: v for k, v in json.loads(p.read_text()).items() if k in fields}
        for f in dataclasses.fields(EvalFlight):  # null is a NaN figure (results.to_jsonable)
            if f.type == "float" and d.get(f.name) is None:
                d[f.name] = math.nan
        d["goals_missed"] = tuple(d.get("goals_missed") or ())
        out.append(EvalFlight(**d))
    return out


# ------------------------------------------------------------------ flying

_RUNNING: set[subprocess.Popen[str]] = set()
"""The missions in flight (stopped with the command: a killed eval leaves no stack behind)."""


def _stop(proc: subprocess.Popen[str], grace_s: float = 30.0) -> None:
    """SIGTERM (the mission's supervisor stops its stack), SIGKILL after ``grace_s``."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _fly(world: EvalWorld, seed: int, instance: int, out_dir: Path, length_m: float,
         timeout_s: float, profile: str | None) -> EvalFlight:
    run = out_dir / "runs" / f"{world.name}-s{seed}"
    if run.exists():  # a rerun: the mission writes a fresh folder
        import shutil

        shutil.rmtree(run)
    cmd = [sys.executable, "-m", "services.tools.cli", "mission",
           *world.mission_args(seed, length_m), "--instance", str(instance),
           "--run-dir", str(run), "--no-status", "--timeout", f"{timeout_s:g}"]
    if profile:
        cmd += ["--profile", profile]
    t0 = time.monotonic()
    note = ""
    run.parent.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    _RUNNING.add(proc)
    try:
        log = proc.communicate(timeout=timeout_s + 180)[0]
        if proc.returncode not in (0, 1):
            note = f"adit mission exit {proc.returncode}: " + (
                log.strip().splitlines() or [""])[-1][:200]
    except subprocess.TimeoutExpired:
        _stop(proc)
        log = proc.communicate()[0]
        note = f"adit mission did not end within {timeout_s + 180:.0f} s"
    finally:
        _RUNNING.discard(proc)
    wall = time.monotonic() - t0
    run.mkdir(parents=True, exist_ok=True)
    (run / "eval.log").write_text(" ".join(cmd) + "\n\n" + (log if isinstance(log, str)
                                                            else str(log)))
    summary_path = run / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else None
    if summary is None and not note:
        note = "no summary.json"
    return flight_from_summary(world, seed, instance, summary, wall, str(run), note)


def run_matrix(cells: Sequence[tuple[EvalWorld, int]], out_dir: str | Path, *, jobs: int = 1,
               first_instance: int = 1, length_m: float = DEFAULT_LENGTH_M,
               timeout_s: float = 900.0, profile: str | None = None,
               on_flight: Callable[[EvalFlight], None] | None = None) -> list[EvalFlight]:
    """Fly ``cells``, ``jobs`` at a time, job ``k`` on instance ``first_instance + k``; write
    each flight's record into ``out_dir/flights/`` as it ends; return them in order."""
    if jobs < 1 or first_instance + jobs - 1 > MAX_INSTANCE or first_instance < 0:
        raise ValueError(f"instances {first_instance}..{first_instance + jobs - 1} are not "
                         f"all in 0..{MAX_INSTANCE}")
    out = Path(out_dir)
    (out / "flights").mkdir(parents=True, exist_ok=True)
    free = list(range(first_instance, first_instance + jobs))
    import threading

    lock = threading.Lock()

    def one(cell: tuple[EvalWorld, int]) -> EvalFlight:
        with lock:
            inst = free.pop(0)
        try:
            f = _fly(cell[0], cell[1], inst, out, length_m, timeout_s, profile)
        finally:
            with lock:
                free.append(inst)
        write_json(f, out / "flights" / f"{f.key}.json")
        if on_flight is not None:
            on_flight(f)
        return f

    if jobs == 1:  # on this thread, so a signal here reaches the flight's wait
        return [one(c) for c in cells]
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(one, cells))


# ------------------------------------------------------------------ the command

def add_args(p: argparse.ArgumentParser) -> None:
    names = ", ".join(w.name for w in MATRIX)
    p.add_argument("--worlds", default=None, metavar="W,...",
                   help=f"worlds of the matrix to fly (default all: {names})")
    p.add_argument("--seeds", default=",".join(map(str, DEFAULT_SEEDS)), metavar="S,...",
                   help="seeds per world (default 1,2,3)")
    p.add_argument("--length", type=float, default=DEFAULT_LENGTH_M, metavar="M",
                   help=f"mission length of every flight [m] (default {DEFAULT_LENGTH_M:g})")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="missions flown at once, each on its own instance (default 1)")
    p.add_argument("--first-instance", type=int, default=1, metavar="I",
                   help="instance of the first job (default 1: instance 0 stays free for an "
                        "adit mission of your own)")
    p.add_argument("--timeout", type=float, default=900.0, metavar="S",
                   help="wall-time limit of each mission (default 900)")
    p.add_argument("--profile", default=None,
                   help="the profile evaluated, frozen (default deploy/mission.toml)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="eval folder (default recordings/eval-<UTC time>); flights already in "
                        "it stay in the table")
    p.add_argument("--skip-done", action="store_true",
                   help="do not fly a cell whose flight record is already in --out")
    p.add_argument("--table-only", action="store_true",
                   help="fly nothing: write the table of the flights in --out")


def _header(args: argparse.Namespace) -> str:
    from services.tools.mission_cli import DEFAULT_PROFILE

    prof = args.profile or str(DEFAULT_PROFILE.relative_to(DEFAULT_PROFILE.parents[1]))
    return (f"`adit eval`: profile `{prof}` with its parameters unchanged, mission length "
            f"{args.length:g} m, seeds as listed; goals: centring RMS <= "
            f"{CENTRING_RMS_GOAL_M} m, EKF RMSE <= {EKF_RMSE_GOAL_M} m, min clearance >= 0.8 m "
            "(rail) / 1 m, mean speed >= 3 m/s (>= 25 m²) / 2 m/s (mine drifts), completion, "
            "no collision.")


def eval_command(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else Path("recordings") / time.strftime(
        "eval-%Y%m%d-%H%M%S", time.gmtime())
    flown: list[EvalFlight] = []
    if not args.table_only:
        try:
            seeds = [int(s) for s in str(args.seeds).split(",") if s.strip()]
            cells = plan(args.worlds.split(",") if args.worlds else None, seeds)
        except ValueError as exc:
            print(f"adit eval: {exc}", file=sys.stderr)
            return 2
        if args.skip_done:
            done = {f.key for f in read_flights(out)}
            cells = [(w, s) for w, s in cells if f"{w.name}-s{s}" not in done]
        print(f"adit eval: {len(cells)} flight(s), {args.jobs} at a time -> {out}", flush=True)

        def report(f: EvalFlight) -> None:
            print(f"  {f.key:<20} {'completed' if f.completed else 'NOT completed':<14} "
                  f"speed {_fmt(f.mean_speed_mps)} m/s, centring rms {_fmt(f.centring_rms_m)}"
                  f" m, clearance {_fmt(f.min_clearance_m)} m, ekf {_fmt(f.ekf_rmse_m)} m, "
                  f"wall {f.wall_time_s:.0f} s; goals: {_fmt(f.goals_missed)}"
                  + ("" if f.completed else f" ({f.reason})"), flush=True)

        def on_term(signum: int, frame: Any) -> None:
            raise KeyboardInterrupt

        previous = signal.signal(signal.SIGTERM, on_term)
        try:
            flown = run_matrix(cells, out, jobs=args.jobs, first_instance=args.first_instance,
                               length_m=args.length, timeout_s=args.timeout,
                               profile=args.profile, on_flight=report)
        except ValueError as exc:
            print(f"adit eval: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:  # stop the missions in flight; the flown ones are kept
            for proc in list(_RUNNING):
                _stop(proc)
            print("adit eval: interrupted; the flights that ended are in the table",
                  file=sys.stderr)
            write_table(read_flights(out), out, header=_header(args))
            return 130
        finally:
            signal.signal(signal.SIGTERM, previous)
    flights = read_flights(out)
    paths = write_table(flights, out, header=_header(args))
    print(paths["md"].read_text())
    print(f"adit eval: table in {paths['md']}, {paths['csv']}, {paths['json']}")
    return 0 if all(f.completed for f in flown) else 1
