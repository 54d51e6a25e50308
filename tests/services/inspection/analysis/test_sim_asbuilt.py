"""The analysis scored against the simulator's own as-built model (issue 14), on clouds drawn
from it (:mod:`.simbuilt`): the anomaly list against the injected spalls and bulges (precision
and recall >= 0.9 for features >= 20 mm deep, depth error <= 5 mm), and a known 10 mm
convergence between two "flights" (<= 3 mm error). The truth reaches the scorer only through
the world's export files; the analysis gets the cloud and the design."""

from __future__ import annotations

import json

import numpy as np
import pytest

from domain.profiles import Profile, ray_hits
from domain.world import InjectedAnomaly
from services.inspection.analysis.analyse import analyse_cloud, compare_clouds
from services.inspection.analysis.compare import CHORDS
from services.inspection.analysis.scoring import read_true_anomalies, score_anomalies
from sim.worlds.asbuilt import Deformation
from tests.services.inspection.analysis.simbuilt import built_tunnel, write_truth
from tests.services.inspection.analysis.synth import clutter

LENGTH = 12.0


def _injected(seed: int) -> tuple[InjectedAnomaly, ...]:
    """Ten spalls and bulges, 22-60 mm deep, 0.3-0.8 m across, on the lining (not the floor),
    one every metre."""
    rng = np.random.default_rng(seed)
    return tuple(InjectedAnomaly(station_m=1.2 + 1.0 * k + rng.uniform(-0.1, 0.1),
                                 angle_deg=float(rng.uniform(-20.0, 200.0)),
                                 diameter_m=float(rng.uniform(0.3, 0.8)),
                                 depth_m=float(rng.choice([-1.0, 1.0])
                                               * rng.uniform(0.022, 0.060)))
                 for k in range(10))


@pytest.mark.parametrize("kind,seed", [("metro", 5), ("rail", 8)])
def test_injected_spalls_and_bulges_scored(kind, seed, tmp_path):
    t = built_tunnel(kind, LENGTH, seed=seed, injected=_injected(seed))
    files = write_truth(t, tmp_path, kind)
    truth = read_true_anomalies(files["anomalies_json"])
    assert len(truth) == 10 and all(x.injected and x.shape == "flat" for x in truth)
    prof = t.design.profiles.at(0.0)
    pts = np.vstack([t.sample(2000.0, 0.002, seed + 1),
                     clutter(prof, LENGTH, seed=seed + 2, rails=kind == "rail",
                             stray_behind=3000)])
    an = analyse_cloud(pts, t.design, axis=t.design.centreline)
    sc = score_anomalies(an.anomalies, truth, an.design(0.5 * LENGTH), s_range=an.s_range)
    d = sc.to_dict()
    print(f"{kind} seed {seed}: P {d['precision']}, R {d['recall']}, |depth err| "
          f"{d['abs_depth_error_m']}, |size err| {d['abs_size_error_m']}, noise "
          f"{1000 * an.detection.sigma_m:.2f} mm")
    assert sc.n_true == 10
    assert sc.precision >= 0.9 and sc.recall >= 0.9, (d["missed"], d["false_alarms"])
    assert d["abs_depth_error_m"]["max"] <= 0.005
    assert d["abs_size_error_m"]["max"] <= 0.12
    assert d["centre_error_m"]["max"] <= 0.15


def _truth_chords(t, station: float) -> dict[str, float]:
    """Chords of the built section at ``station`` along the analysis' chord angles (about the
    design centroid), from the as-built record (evaluation only)."""
    rec = t.record
    k = int(np.argmin(np.abs(rec.stations - station)))
    built = Profile(rec.sections[k])
    c = t.design.profiles.at(station).centroid
    out = {}
    for name, (a0, a1) in CHORDS.items():
        r, _ = ray_hits(built, c, np.deg2rad([a0, a1]))
        out[name] = float(r.sum())
    return out


def test_known_convergence_between_two_flights():
    """Flight B sees the same as-built lining after a 10 mm convergence (the springline chord
    and the crown each close by 10 mm), in a frame off by a few cm and 0.2 deg."""
    seed = 4
    a = built_tunnel("metro", 20.0, seed=seed)
    b = built_tunnel("metro", 20.0, seed=seed,
                     deformation=Deformation(horizontal_m=-0.010, vertical_m=-0.010))
    prof = a.design.profiles.at(0.0)
    pa = np.vstack([a.sample(500.0, 0.003, 1), clutter(prof, 20.0, seed=2)])
    pb = np.vstack([b.sample(500.0, 0.003, 3), clutter(prof, 20.0, seed=4)])
    yaw = np.deg2rad(0.2)
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    about = np.array([10.0, 0.0, 2.5])
    pb_off = (pb - about) @ rot.T + about + np.array([0.04, -0.03, 0.02])
    cmp, _ = compare_clouds(pa, pb_off, a.design, axis=a.design.centreline)
    errs = {k: [] for k in CHORDS}
    for c in cmp.changes:
        ta, tb = _truth_chords(a, c.station_m), _truth_chords(b, c.station_m)
        for k in CHORDS:
            got = c.convergence_m[k]
            assert got is not None, (c.station_m, k)
            errs[k].append(got - (tb[k] - ta[k]))
    true_h = _truth_chords(b, 10.0)["springline"] - _truth_chords(a, 10.0)["springline"]
    true_v = _truth_chords(b, 10.0)["crown_invert"] - _truth_chords(a, 10.0)["crown_invert"]
    print({k: f"max |err| {1000 * np.max(np.abs(v)):.2f} mm" for k, v in errs.items()},
          f"true springline {1000 * true_h:.2f} mm, crown-invert {1000 * true_v:.2f} mm")
    assert true_h == pytest.approx(-0.010, abs=0.002)  # the deformation is what it says
    assert true_v == pytest.approx(-0.010, abs=0.002)
    for k, v in errs.items():
        assert np.max(np.abs(v)) <= 0.003, k


def test_a_world_with_convergence_is_the_same_lining_moved(tmp_path):
    """``[world] convergence_m`` (the second flight's world): the same as-built lining, its
    springline chord and crown moved by the given amounts, nothing else."""
    from domain.world import WorldSpec
    from services.runtime.config import build_config
    from sim.worlds.spec import build_world

    spec_a = WorldSpec(kind="metro", length_m=60.0, seed=6)
    spec_b = build_config(WorldSpec, {"kind": "metro", "length_m": 60.0, "seed": 6,
                                      "convergence_m": [-0.010, -0.006]})  # as a profile has it
    assert spec_b.convergence_m == (-0.010, -0.006)
    a, b = build_world(spec_a), build_world(spec_b)
    ra, rb = a.as_built[0], b.as_built[0]
    assert [p.station_m for p in ra.pockets] == [p.station_m for p in rb.pockets]
    k = len(ra.stations) // 2
    c = a.design.profiles.at(float(ra.stations[k])).centroid
    pa, pb = Profile(ra.sections[k]), Profile(rb.sections[k])
    ch = {}
    for name, ang in (("springline", (0.0, 180.0)), ("crown_invert", (90.0, 270.0))):
        ch[name] = float(ray_hits(pb, c, np.deg2rad(ang))[0].sum()
                         - ray_hits(pa, c, np.deg2rad(ang))[0].sum())
    assert ch["springline"] == pytest.approx(-0.010, abs=0.0015)
    assert ch["crown_invert"] == pytest.approx(-0.006, abs=0.0015)
    files = b.export(tmp_path, mesh_formats=("ply",))
    summary = json.loads(files["as_built_summary"].read_text())
    assert summary["deformation"] == {"horizontal_m": -0.010, "vertical_m": -0.006}
