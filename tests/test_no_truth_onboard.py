"""No truth onboard: no onboard service reads a simulator topic, in the code or in the wiring.

The simulator's truth (``sim/ground_truth/*``) and its internal topics (``sim/*``) feed the
sensor models and the evaluation only. Two checks: every profile in ``deploy/`` wires no onboard
service's input to a ``sim/`` topic (a remap could do that without touching code), and no
onboard module names a ``sim/`` topic constant or key string at all. The imports are checked
by the layer contract (``tests/test_architecture.py``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from messages import topics
from services.runtime.profile import load_profile

ROOT = Path(__file__).resolve().parents[1]
ONBOARD = ROOT / "services" / "onboard"
SIM_TOPIC_CONSTANTS = {name for name, t in topics.DEFAULT_TOPICS.items()
                       if t.name.startswith("sim/")}


def _is_onboard(cls: type) -> bool:
    return cls.__module__.startswith("services.onboard.")


def test_there_are_sim_topics_to_guard() -> None:
    # the check below is only meaningful while the truth topics exist under sim/
    assert {"SIM_TRUTH", "GROUND_TRUTH_POSE"} <= SIM_TOPIC_CONSTANTS


@pytest.mark.parametrize("profile_path", sorted((ROOT / "deploy").glob("*.toml")),
                         ids=lambda p: p.name)
def test_no_profile_wires_an_onboard_input_to_a_sim_topic(profile_path: Path) -> None:
    profile = load_profile(profile_path)
    onboard = [s for s in profile.services.values() if _is_onboard(s.service_class)]
    for spec in onboard:
        for role, topic in spec.service_class.inputs.items():
            name = spec.topics.get(role, topic.name)
            assert not name.startswith("sim/"), (
                f"{profile_path.name}: {spec.name}.{role} reads {name!r}, a simulator topic")


def test_every_onboard_profile_service_is_checked() -> None:
    profile = load_profile(ROOT / "deploy" / "mission.toml")
    kinds = {s.kind for s in profile.services.values() if _is_onboard(s.service_class)}
    assert {"navigator", "tracker", "controller", "localisation", "mavlink_bridge",
            "mission"} <= kinds


@pytest.mark.parametrize("module", sorted(ONBOARD.rglob("*.py")),
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_no_onboard_module_names_a_sim_topic(module: Path) -> None:
    tree = ast.parse(module.read_text(), filename=str(module))
    for node in ast.walk(tree):
        name = node.id if isinstance(node, ast.Name) else (
            node.attr if isinstance(node, ast.Attribute) else None)
        if isinstance(node, ast.alias):
            name = node.name
        assert name not in SIM_TOPIC_CONSTANTS, f"{module}:{node.lineno}: uses {name}"
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            assert not node.value.startswith("sim/"), (
                f"{module}:{node.lineno}: names the simulator key {node.value!r}")


@pytest.mark.parametrize("module", ["sim/nodes/fcu.py", "sim/fcu/sitl.py"])
def test_the_fcu_reports_its_own_attitude_estimate_not_the_truth(module: str) -> None:
    """What the SITL reports over MAVLink (ATTITUDE, ATTITUDE_QUATERNION, ODOMETRY) and flies on
    is the ``q_wb`` / ``omega_b`` / ``specific_force_b`` of its :class:`FcuSensors`: they must
    come from its IMU model and attitude estimator (sim.fcu.ahrs), never straight from the
    simulator's true state (issue 11). Every FcuSensors(...) in the SITL's modules passes names
    of the estimator's output there, not an attribute of a truth or physics state."""
    tree = ast.parse((ROOT / module).read_text())
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
             and getattr(n.func, "id", getattr(n.func, "attr", None)) == "FcuSensors"]
    assert calls, f"{module} builds no FcuSensors"
    att = [n for n in ast.walk(tree) if isinstance(n, ast.Assign)
           and [ast.unparse(t) for t in n.targets] == ["att"]]
    assert att and all(ast.unparse(a.value).startswith("self.imu.sample(") for a in att), (
        f"{module}: att must be the FcuImuModel's output (self.imu.sample(...))")
    for call in calls:
        kw = {k.arg: k.value for k in call.keywords}
        for field in ("q_wb", "omega_b", "specific_force_b"):
            value = kw.get(field)
            assert value is not None, f"{module}:{call.lineno}: FcuSensors without {field}"
            src = ast.unparse(value)
            assert isinstance(value, ast.Attribute) and isinstance(value.value, ast.Name), (
                f"{module}:{call.lineno}: FcuSensors({field}={src}) is not the estimator's")
            assert value.value.id == "att", (
                f"{module}:{call.lineno}: FcuSensors({field}={src}) is not taken from the "
                "attitude estimator's output (att = FcuImuModel.sample(...))")
