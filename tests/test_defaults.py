"""Task defaults derived from the robot and the contact sequence; explicit options override them."""

import json
import math
import tomllib

import pytest

from pdircol.model.robot import load_robot
from pdircol.ocp.defaults import FLIGHT_APEX_H, INTERVALS, derived_values, resolve
from pdircol.ocp.task import parse_task
from pdircol.ocp.transcription import Transcription

MINIMAL = """
name = "minimal"
[robot]
model = "hyq"
feet = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]
[phases]
contacts = ["1111", "1001", "0000", "1111"]
[goal]
x = [0.1, inf]
[limits]
torque = 120.0
friction = 0.4
"""


@pytest.fixture(scope="module")
def go1():
    return load_robot("go1", ["FL_foot", "FR_foot", "RL_foot", "RR_foot"])


def test_leg_height_is_hips_above_feet(hyq, go1):
    assert hyq.leg_height == pytest.approx(0.578, abs=2e-3)  # HyQ's hips stand 0.58 m above its feet
    assert go1.leg_height == pytest.approx(0.254, abs=2e-3)


def test_defaults_scale_with_the_robot(hyq, go1):
    a, b = derived_values(hyq, [(True,) * 4, (False,) * 4]), derived_values(go1, [(True,) * 4, (False,) * 4])
    ratio = hyq.leg_height / go1.leg_height
    assert a["phase_duration"][0] / b["phase_duration"][0] == pytest.approx(math.sqrt(ratio))
    assert a["swing_height"] / b["swing_height"] == pytest.approx(ratio)
    assert a["touchdown_speed"] / b["touchdown_speed"] == pytest.approx(math.sqrt(ratio))
    # the shortest flight is the ballistic one whose apex is FLIGHT_APEX_H of the leg height
    T = a["flight_duration"][0]
    assert 9.81 * T**2 / 8 == pytest.approx(FLIGHT_APEX_H * hyq.leg_height, rel=1e-3)
    assert a["liftoff_force"] == pytest.approx(1e-4 * hyq.mass * 9.81)
    assert a["knots"] == [INTERVALS["stance"] + 1, INTERVALS["flight"] + 1]


def test_minimal_task_gets_every_default_and_explicit_values_win(hyq):
    t = parse_task(tomllib.loads(MINIMAL))
    assert t.knots is None and t.swing_height is None
    r = resolve(t, hyq)
    assert r.knots == [5, 6, 8, 5]
    assert set(r.derived) == {"knots", "phase_duration", "flight_duration", "swing_height", "touchdown_speed",
                              "liftoff_force"}  # fmt: skip
    doc = tomllib.loads(MINIMAL + "swing_height = 0.02\ntouchdown_speed = inf\n")
    doc["phases"]["nodes"] = [4, 6, 9, 4]
    r2 = resolve(parse_task(doc), hyq)
    assert r2.swing_height == 0.02 and r2.knots == [4, 6, 9, 4] and "swing_height" not in r2.derived
    tr = Transcription(r2, hyq)
    names = set(tr.constraint_structure().names)
    assert "touchdown_speed" not in names and "swing_height" in names and "liftoff_force" in names


def test_derived_minimum_duration_yields_to_explicit_nodes(hyq):
    doc = tomllib.loads(MINIMAL)
    doc["phases"]["nodes"] = [2, 2, 6, 2]  # one interval of at most 0.1 s: shorter than 0.5 T = 0.12 s
    r = resolve(parse_task(doc), hyq)
    assert r.phase_duration[0] == pytest.approx(0.09)


def test_report_lists_the_limits_used(jump_plan):
    _, out = jump_plan
    rep = json.loads((out / "report.json").read_text())
    used = rep["limits_used"]
    assert used["torque"] == 120.0 and used["friction"] == 0.4
    assert {"knots", "swing_height", "touchdown_speed"} <= set(used["derived"])
    assert used["swing_height"] == pytest.approx(0.08 * 0.578, rel=1e-2)
    assert used["accuracy"]["position_m"] == 2e-3 and used["accuracy"]["max_rounds"] >= 1


def test_planted_feet_accept_a_goal_they_can_hold():
    """Feet in stance in every phase place the final base (standing joints): a front foot stepping in place, the
    base ending at the start, is accepted, yaw free or given; 5 cm ahead is refused (tests/test_faults.py)."""
    from pdircol.ocp.prechecks import check_planted_feet
    from pdircol.planner import build

    for goal in ({"x": [-0.005, 0.005], "y": 0.0, "yaw_deg": 0.0}, {"x": [-0.005, 0.005], "y": 0.0}):
        task = parse_task({"name": "p", "robot": {"model": "hyq", "feet": ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]},
                           "phases": {"contacts": ["1111", "0111", "1111"]}, "goal": goal,
                           "limits": {"torque": 120.0}})  # fmt: skip
        robot, tr = build(task)
        check_planted_feet(tr.task, robot)
