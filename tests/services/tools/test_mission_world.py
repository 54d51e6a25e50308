"""``adit mission``'s world options: a bare mesh (no design), a mesh with its design files,
built-in worlds with ``--curve-radius`` / ``--grade`` / ``--seed``, and the EKF's initial pose
at the surveyed take-off point where the physics starts the drone (issue 10)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from domain.world import WorldKind, WorldSpec
from services.runtime.profile import load_profile
from services.tools.mission_cli import DEFAULT_PROFILE, add_args, mission_overrides, world_of
from services.tools.world_args import TAKEOFF_SURVEY_STD_M, takeoff_overrides
from sim.worlds.spec import build_world
from tests.harness.bare_mesh import egg_bore


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_args(p)
    return p.parse_args(list(argv))


@pytest.fixture(scope="module")
def egg(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return egg_bore(tmp_path_factory.mktemp("egg"), "obj")


def test_a_bare_mesh_flies_with_no_design_onboard(egg: Path) -> None:
    out = mission_overrides(_args("--world", str(egg)), DEFAULT_PROFILE)
    assert out["world.kind"] == "file" and out["world.mesh_path"] == str(egg.resolve())
    assert "world.profile_path" not in out and "world.centreline_path" not in out
    assert out["services.localisation.params.axis.enabled"] is False  # no design axis
    profile = load_profile(DEFAULT_PROFILE, out)
    assert not profile.world.has_design


def test_the_ekf_starts_where_the_physics_puts_the_drone(egg: Path) -> None:
    # the regression: the EKF at the profile's fixed (2, 0, 0), the drone 3 m away
    from sim.physics_core import PhysicsCore, PhysicsCoreConfig

    args = _args("--world", str(egg))
    out = mission_overrides(args, DEFAULT_PROFILE)
    profile = load_profile(DEFAULT_PROFILE, out)
    tunnel = world_of(profile)
    phys = profile.services["physics"].config
    true_start = PhysicsCore(PhysicsCoreConfig(world=profile.world, start=phys.start)).start_pos_w
    assert np.linalg.norm(true_start - np.array([2.0, 0.0, 0.0])) > 3.0
    exact = takeoff_overrides(profile, tunnel, {}, survey_error=False)
    key = "services.localisation.params.initial_pos_w_m"
    assert np.allclose(exact[key], true_start, atol=1e-3)
    surveyed = takeoff_overrides(profile, tunnel, {})
    err = np.asarray(surveyed[key]) - true_start
    assert 0 < np.linalg.norm(err) < 4 * TAKEOFF_SURVEY_STD_M * np.sqrt(3)
    loc = load_profile(DEFAULT_PROFILE, {**out, **surveyed}).services["localisation"].config
    assert np.allclose(loc.initial_pos_w_m, surveyed[key])
    # a user's own take-off survey wins
    assert key not in takeoff_overrides(profile, tunnel, {key: [0.0, 0.0, 0.0]})


def test_a_mesh_with_design_files_gives_the_onboard_its_design(tmp_path: Path) -> None:
    files = build_world(WorldSpec(kind=WorldKind.METRO, length_m=60.0)).export(
        tmp_path, mesh_formats=("ply",))
    out = mission_overrides(_args("--world", str(files["ply"]), "--design",
                                  str(files["profiles"]), "--centreline",
                                  str(files["centreline_csv"])), DEFAULT_PROFILE)
    assert out["world.profile_path"] == str(files["profiles"].resolve())
    assert out["world.centreline_path"] == str(files["centreline_csv"].resolve())
    # the design axis is there, but its fusion is off outside the highway for now
    assert out["services.localisation.params.axis.enabled"] is False
    profile = load_profile(DEFAULT_PROFILE, out)
    assert profile.world.has_design
    assert world_of(profile).profiles is not None


def test_built_in_worlds_take_curve_grade_and_seed() -> None:
    out = mission_overrides(_args("--world", "horseshoe", "--length", "80", "--curve-radius",
                                  "-400", "--grade", "0.03", "--seed", "7"), DEFAULT_PROFILE)
    world = load_profile(DEFAULT_PROFILE, out).world
    assert (world.kind, world.length_m, world.curve_radius_m, world.grade, world.seed) == (
        WorldKind.HORSESHOE, 90.0, -400.0, 0.03, 7)
    out = mission_overrides(_args("--world", "highway"), DEFAULT_PROFILE)
    assert not any(k in out for k in ("world.curve_radius_m", "world.grade", "world.seed"))


@pytest.mark.parametrize("argv, says", [
    (("--world", "highway", "--design", "p.json"), "--design / --centreline are for a mesh"),
    (("--world", "EGG", "--grade", "0.02"), "--grade is for a built-in world"),
    (("--world", "EGG", "--design", "nowhere.json"), "--design 'nowhere.json': no such file"),
    (("--world", "no_such_tunnel.obj"), "not a built-in world"),
])
def test_bad_world_options_are_named(egg: Path, argv: tuple[str, ...], says: str) -> None:
    argv = tuple(str(egg) if a == "EGG" else a for a in argv)
    with pytest.raises(SystemExit, match=says):
        mission_overrides(_args(*argv), DEFAULT_PROFILE)


def test_a_design_that_does_not_fit_is_refused_before_anything_starts(tmp_path: Path,
                                                                      capsys) -> None:
    from services.tools.mission_cli import mission

    metro = build_world(WorldSpec(kind=WorldKind.METRO, length_m=60.0)).export(
        tmp_path / "metro", mesh_formats=("ply",))
    box = build_world(WorldSpec(kind=WorldKind.BOX, length_m=60.0)).export(
        tmp_path / "box", mesh_formats=("ply",))
    rc = mission(_args("--world", str(metro["ply"]), "--design", str(box["profiles"]),
                       "--centreline", str(metro["centreline_csv"]), "--run-dir",
                       str(tmp_path / "run")))
    assert rc == 2
    err = capsys.readouterr().err
    assert str(box["profiles"].resolve()) in err and "does not fit the mesh" in err
    assert "median" in err
    assert not (tmp_path / "run").exists()  # nothing was launched


@pytest.mark.parametrize("kind, height", [("metro", 4.2), ("mine_junction", 3.6),
                                          ("box", 5.5)])
def test_the_second_anchor_row_stands_under_the_roof(kind: str, height: float) -> None:
    # the 5.5 m row was over a 6 m metro bore's roof: "z = 5.5 m does not cross the profile"
    from sim.nodes.uwb import place_anchors

    out = mission_overrides(_args("--world", kind, "--length", "50"), DEFAULT_PROFILE)
    uwb = load_profile(DEFAULT_PROFILE, out).services["uwb"].config
    assert [lay.height_m for lay in uwb.extra_layouts] == [height]
    world = load_profile(DEFAULT_PROFILE, out).world
    assert len(place_anchors(build_world(world), uwb.layout, uwb.extra_layouts)) == 6
    # the supervisor hands the overrides to every process as TOML (no null in it)
    from services.runtime.supervisor.runner import override_args

    assert override_args(out)
