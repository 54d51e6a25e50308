"""``--ideal`` on ``adit mission`` and ``adit sim``: every error model off, for regression."""

from __future__ import annotations

import dataclasses

from services.runtime.profile import load_profile
from services.tools.cli import build_parser
from services.tools.mission_cli import DEFAULT_PROFILE as MISSION_PROFILE
from services.tools.mission_cli import mission_overrides
from services.tools.sim_cli import DEFAULT_PROFILE as SIM_PROFILE
from services.tools.sim_cli import ideal_overrides, sim_overrides


def _with_errors(profile) -> list[str]:
    return [name for name, spec in profile.services.items()
            if any(f.name == "errors" for f in dataclasses.fields(spec.config))]


def test_errors_are_on_by_default_and_ideal_turns_every_one_off() -> None:
    args = build_parser().parse_args(["mission", "--camera"])
    prof = load_profile(MISSION_PROFILE, mission_overrides(args, MISSION_PROFILE))
    names = _with_errors(prof)
    assert {"uwb", "camera"} <= set(names)
    assert "fcu" in names  # the FCU's IMU and its own attitude estimate
    assert all(prof.services[n].config.errors.enabled for n in names)
    args = build_parser().parse_args(["mission", "--camera", "--ideal"])
    ov = mission_overrides(args, MISSION_PROFILE)
    ideal = load_profile(MISSION_PROFILE, ov)
    assert _with_errors(ideal) == names
    assert not any(ideal.services[n].config.errors.enabled for n in names)
    assert ideal.services["camera"].config.model().intrinsics.distortion.is_zero
    # a user override still wins
    args = build_parser().parse_args(["mission", "--ideal", "--set",
                                      "services.uwb.params.errors.enabled=true"])
    assert load_profile(MISSION_PROFILE, mission_overrides(args, MISSION_PROFILE)
                        ).services["uwb"].config.errors.enabled


def test_adit_sim_ideal() -> None:
    base = load_profile(SIM_PROFILE)
    assert {"uwb", "camera"} <= set(_with_errors(base))
    args = build_parser().parse_args(["sim", "--ideal"])
    ov = sim_overrides(args, SIM_PROFILE)
    assert ov.items() >= ideal_overrides(base).items()
    prof = load_profile(SIM_PROFILE, ov)
    assert not any(prof.services[n].config.errors.enabled for n in _with_errors(prof))
    plain = sim_overrides(build_parser().parse_args(["sim"]), SIM_PROFILE)
    assert not any(k.endswith("errors.enabled") for k in plain)
