"""Codec benchmarks against the message contract's budgets (run by ``make bench``:
``.venv/bin/pytest tests/bench -s``; the default test run ignores ``tests/bench``).

Budgets, median encode+decode on one core:

* a full 131072-point LidarScan (x, y, z, intensity float32, ``foxglove.PointCloud``): < 5 ms
* state-sized messages (StateEstimate, Reference, AttitudeRateThrust, ImuSample): < 50 us

Each call is timed on its own with ``time.perf_counter`` over many repeats after a warm-up;
the table printed at the end of the module gives median and p99 of encode, decode and the
round trip (encode then decode, timed as one call), which is what the budgets constrain.
"""

from __future__ import annotations

import gc
import math
import statistics
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from messages import (
    AttitudeRateThrust,
    EstimateHealth,
    ImuSample,
    LidarScan,
    Reference,
    StateEstimate,
    codec_for,
)

LIDAR_POINTS = 131_072
LIDAR_BUDGET_S = 5e-3
STATE_BUDGET_S = 50e-6
T0 = 1_712_345_678_901_234_567


def _lidar_scan() -> LidarScan:
    """A full sweep: 128 beams x 1024 columns, ~5 % no-return beams as NaN rows."""
    rng = np.random.default_rng(0)
    xyzi = np.empty((LIDAR_POINTS, 4), dtype="<f4")
    xyzi[:, :3] = rng.normal(0.0, 2.0, (LIDAR_POINTS, 3))
    xyzi[:, 3] = rng.uniform(0.0, 1.0, LIDAR_POINTS)
    xyzi[rng.random(LIDAR_POINTS) < 0.05, :3] = np.nan
    return LidarScan(t_ns=T0, frame_id="lidar", xyzi=xyzi)


def _state_estimate() -> StateEstimate:
    return StateEstimate(
        t_ns=T0, frame_id="world", pos_w_m=(4.125718, -0.2518331, 1.3759102),
        vel_w_mps=(0.8012, 0.0513, -0.0207), q_wb=(0.00871, -0.01233, 0.25882, 0.96581),
        omega_b_radps=(0.0107, -0.0213, 0.1502),
        pos_cov_w_m2=(0.0101, 0.0011, 0.0002, 0.0011, 0.0123, 0.0003, 0.0002, 0.0003, 0.0207),
        vel_cov_w_m2ps2=(0.0041, 0.0001, 0.0, 0.0001, 0.0042, 0.0, 0.0, 0.0, 0.0063),
        health=EstimateHealth.HEALTHY)


def _reference() -> Reference:
    return Reference(t_ns=T0, pos_w_m=(4.3127, -0.2034, 1.4012), vel_w_mps=(0.9013, 0.0021, 0.011),
                     acc_w_mps2=(0.1034, -0.0511, 0.0012), jerk_w_mps3=(0.0013, 0.0207, -0.0104),
                     heading_rad=-0.52311, heading_rate_radps=0.05017)


# (label, message factory, repeats, budget for the median round trip [s])
CASES: list[tuple[str, Callable[[], Any], int, float]] = [
    (f"LidarScan {LIDAR_POINTS} pts", _lidar_scan, 300, LIDAR_BUDGET_S),
    ("StateEstimate", _state_estimate, 20_000, STATE_BUDGET_S),
    ("Reference", _reference, 20_000, STATE_BUDGET_S),
    ("AttitudeRateThrust",
     lambda: AttitudeRateThrust(t_ns=T0, rates_b_radps=(0.1213, -0.0517, 0.3012),
                                thrust_norm=0.43751), 20_000, STATE_BUDGET_S),
    ("ImuSample",
     lambda: ImuSample(t_ns=T0, frame_id="imu", accel_b_mps2=(0.18312, -0.09207, 9.79315),
                       gyro_b_radps=(0.00213, -0.01344, 0.15021)), 20_000, STATE_BUDGET_S),
]


@dataclass
class Stats:
    median_s: float
    p99_s: float


@dataclass
class Row:
    label: str
    size: int
    encode: Stats
    decode: Stats
    round_trip: Stats
    budget_s: float


_ROWS: list[Row] = []


def _measure(fn: Callable[[], object], repeats: int) -> Stats:
    for _ in range(max(10, repeats // 20)):  # warm-up: caches, allocator, branch predictors
        fn()
    gc.collect()
    clock = time.perf_counter
    samples = []
    for _ in range(repeats):
        t = clock()
        fn()
        samples.append(clock() - t)
    samples.sort()
    p99 = samples[min(len(samples) - 1, math.ceil(0.99 * len(samples)) - 1)]
    return Stats(median_s=statistics.median(samples), p99_s=p99)


def _fmt(seconds: float) -> str:
    return f"{seconds * 1e3:8.3f} ms" if seconds >= 1e-3 else f"{seconds * 1e6:8.2f} us"


def _print_table(rows: list[Row]) -> None:
    head = (f"{'message':<24} {'bytes':>9}   {'encode med':>11} {'decode med':>11}   "
            f"{'enc+dec med':>11} {'enc+dec p99':>11}   {'budget':>11}  ok")
    print()
    print("codec benchmark (time.perf_counter, per call)")
    print(head)
    print("-" * len(head))
    for r in rows:
        ok = "yes" if r.round_trip.median_s < r.budget_s else "NO"
        print(f"{r.label:<24} {r.size:>9}   {_fmt(r.encode.median_s):>11} "
              f"{_fmt(r.decode.median_s):>11}   {_fmt(r.round_trip.median_s):>11} "
              f"{_fmt(r.round_trip.p99_s):>11}   {'< ' + _fmt(r.budget_s).strip():>11}  {ok}")


@pytest.fixture(scope="module", autouse=True)
def _report() -> Iterator[None]:
    yield
    if _ROWS:
        _print_table(_ROWS)


@pytest.mark.parametrize(("label", "factory", "repeats", "budget_s"), CASES,
                         ids=[c[0].split()[0] for c in CASES])
def test_bench_encode_decode(label: str, factory: Callable[[], Any], repeats: int,
                             budget_s: float) -> None:
    msg = factory()
    codec = codec_for(type(msg))
    data = codec.encode(msg)
    assert codec.decode(data) == msg  # benchmark a working round trip, not an error path

    encode = _measure(lambda: codec.encode(msg), repeats)
    decode = _measure(lambda: codec.decode(data), repeats)
    round_trip = _measure(lambda: codec.decode(codec.encode(msg)), repeats)
    _ROWS.append(Row(label, len(data), encode, decode, round_trip, budget_s))

    assert round_trip.median_s < budget_s, (
        f"{label}: median encode+decode {_fmt(round_trip.median_s).strip()} over the "
        f"{_fmt(budget_s).strip()} budget")
