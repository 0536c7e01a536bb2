"""Models whose limits or standing pose make no sense: detected, replaced by a plausible assumption, said in one
line (``robot.assumptions``)."""

import dataclasses
import os

import example_robot_data as erd
import numpy as np
import pinocchio as pin
import pytest

from pdircol.model.robot import ASSUMED_TORQUE, CROUCH, _leg_chains, _stands_reasonably, load_robot

HYQ_FEET = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]
SOLO_FEET = ["FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"]


def test_plausible_models_are_taken_as_they_are(hyq):
    r = load_robot("hyq", HYQ_FEET)
    assert r.assumptions == [] and np.all(r.tau_limit == 150.0)
    assert hyq.assumptions == [] and np.all(hyq.tau_limit == 120.0)  # limits.torque given


def test_implausible_torque_limits_are_replaced():
    r = load_robot("solo12", SOLO_FEET)
    assert np.all(r.model.effortLimit[6:] == 1000.0)  # what the URDF says for a 2.5 kg robot
    need = r.mass * r.gravity * r.leg_height
    np.testing.assert_allclose(r.tau_limit, ASSUMED_TORQUE * need)
    assert 2.0 < r.tau_limit[0] < 6.0  # Solo12's real motors give about 2.7 Nm
    assert len(r.assumptions) == 1 and r.assumptions[0].startswith("limits.torque:") and "1000" in r.assumptions[0]
    assert load_robot("solo12", SOLO_FEET, torque_limit=2.7).assumptions == []


@pytest.fixture(scope="module")
def hyq_urdf():
    path = os.path.realpath(erd.load("hyq").urdf)
    return path, load_robot(path, HYQ_FEET)


def test_straight_legged_urdf_gets_a_crouched_standing_pose(hyq_urdf):
    path, r = hyq_urdf
    assert not _stands_reasonably(dataclasses.replace(r, q_stand=pin.neutral(r.model)))  # straight legs
    assert _stands_reasonably(r)
    assert len(r.assumptions) == 1 and r.assumptions[0].startswith("robot.standing:")
    d = r.model.createData()
    pin.framesForwardKinematics(r.model, d, r.q_stand)
    for fid, chain in zip(r.foot_ids, _leg_chains(r), strict=True):
        foot, hip = d.oMf[fid].translation, d.oMi[chain[0]].translation
        assert abs(foot[2]) < 1e-6  # feet on the ground
        assert abs(foot[0] - hip[0]) < 1e-3  # below the hip
    assert r.leg_height == pytest.approx(CROUCH * 0.776, rel=0.02)  # HyQ's stretched leg: 0.776 m of segments
    assert np.all(r.q_stand[7:] >= r.q_lower) and np.all(r.q_stand[7:] <= r.q_upper)
    # an explicit standing pose is kept
    given = load_robot(path, HYQ_FEET, standing=load_robot("hyq", HYQ_FEET).q_stand[7:].tolist())
    assert given.assumptions == []


@pytest.mark.parametrize("name", ["go1", "anymal"])
def test_erd_robots_load_without_their_visual_meshes_as_example_robot_data_builds_them(name):
    """pdircol builds example-robot-data's plain loaders itself, visual meshes on first use (Go1's take 2 s, the
    rest milliseconds): the same model (sizes, inertias, limits, frames), reference posture and geometry."""
    from pdircol.model.robot import _load_erd

    model, collision, source, urdf, q0 = _load_erd(erd, name)
    w = erd.load(name)
    assert (model.nq, model.nv, model.njoints) == (w.model.nq, w.model.nv, w.model.njoints)
    for a, b in zip(model.inertias, w.model.inertias, strict=True):
        np.testing.assert_array_equal(a.toDynamicParameters(), b.toDynamicParameters())
    for attr in ("effortLimit", "velocityLimit"):
        np.testing.assert_array_equal(getattr(model, attr), getattr(w.model, attr))
    np.testing.assert_array_equal(model.lowerPositionLimit[7:], w.model.lowerPositionLimit[7:])
    assert [f.name for f in model.frames] == [f.name for f in w.model.frames]
    np.testing.assert_array_equal(q0, w.q0)
    assert urdf == w.urdf and len(collision.geometryObjects) == len(w.collision_model.geometryObjects)
    feet = {"go1": ["FL_foot", "FR_foot", "RL_foot", "RR_foot"], "anymal": ["LF_FOOT", "RF_FOOT", "LH_FOOT", "RH_FOOT"]}
    robot = load_robot(name, feet[name])
    assert robot._visual_model is None  # not loaded by planning
    assert len(robot.visual_model.geometryObjects) == len(w.visual_model.geometryObjects)


@pytest.mark.parametrize("name, feet", [("hyq", ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]),
                                        ("anymal", ["LF_FOOT", "RF_FOOT", "LH_FOOT", "RH_FOOT"]),
                                        ("solo12", ["FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"]),
                                        ("go1", ["FL_foot", "FR_foot", "RL_foot", "RR_foot"])])  # fmt: skip
def test_a_task_without_feet_gets_the_models_four_feet_in_the_contact_strings_order(name, feet, tmp_path):
    """``robot.feet`` left out: the model's four foot frames, front left, front right, hind left, hind right (what
    the shipped tasks list by hand), said in one note."""
    from pdircol.ocp.task import load_task
    from pdircol.planner import build

    path = tmp_path / "t.toml"
    path.write_text(f'[robot]\nmodel = "{name}"\n[phases]\ncontacts = ["1111", "0000", "1111"]\n'
                    "[goal]\nx = [0.1, inf]\n[limits]\nfriction = 0.6\n")  # fmt: skip
    task = load_task(path)
    assert task.feet == []
    robot, tr = build(task)
    assert robot.feet == feet and tr.task.feet == feet
    assert any(line.startswith("robot.feet not given") for line in robot.assumptions)


def test_feet_cannot_be_inferred_from_a_model_without_four_foot_frames(hyq_urdf):
    from pdircol.errors import TaskError
    from pdircol.model.robot import default_feet

    text = open(hyq_urdf[0]).read()
    for old, new, found in (("_foot", "_toe", "no frame named like a foot"), ("lf_foot", "lf_paw", "frames like feet")):
        model = pin.buildModelFromXML(text.replace(old, new), pin.JointModelFreeFlyer())
        with pytest.raises(TaskError, match=f"four frames named like feet \\({found}"):
            default_feet(model, pin.neutral(model), "hyq.urdf")
