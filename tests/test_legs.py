"""The body against the terrain (pdircol.model.collision): its parts' points against coal's distances, their
derivatives, and plans whose legs would cut a box's edge or the flat ground."""

from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest

from pdircol.model.collision import LOWER_LEG_POINTS, BodyKinematics, body_parts
from pdircol.model.coordinates import base_rates, from_pinocchio, to_pinocchio
from pdircol.model.feet import foot_radius
from pdircol.model.robot import load_robot
from pdircol.model.terrain import FLAT

ROOT = Path(__file__).resolve().parents[1]
A1_FEET = ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]


def _random_configurations(robot, n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = pin.randomConfiguration(robot.model, -np.ones(robot.model.nq), np.ones(robot.model.nq))
        q[:3] = [0.1, -0.2, 0.3 if robot.mass < 30 else 0.6]
        q[3:7] = pin.Quaternion(pin.exp3(0.5 * rng.normal(size=3))).coeffs()
        yield q


@pytest.mark.parametrize("name, feet", [("a1", A1_FEET), ("hyq", ["lf_foot", "rf_foot", "lh_foot", "rh_foot"])])
def test_body_parts_clear_flat_ground_as_coal_measures_their_primitives(name, feet):
    """Each primitive's clearance above the ground (its points' balls against the plane one foot radius below the
    foot centres' z = 0) against coal's distance from the shape to that half-space: never more (a cylinder's rims
    are polygons around them), and less only by a cylinder's rim polygon (3.5 % of its radius, 1.6 mm on A1)."""
    robot = load_robot(name, feet)
    parts = body_parts(robot)
    kinds = {type(o.geometry).__name__ for o in robot.collision_model.geometryObjects if o.name in
             {p.name for p in parts}}  # fmt: skip
    assert kinds >= ({"Box", "Cylinder"} if name == "a1" else {"Cylinder"})
    assert not any(p.name.endswith("lower leg") for p in parts)  # every lower leg has a primitive of its own
    kin = BodyKinematics(robot, parts)
    gm = robot.collision_model
    gd, data = gm.createData(), robot.model.createData()
    ground = coal.Halfspace(np.array([0.0, 0.0, 1.0]), -foot_radius(robot))
    n_compared = 0
    for q in _random_configurations(robot, 10):
        clear = kin.clearance(kin.evaluate(q[None], False)[0], FLAT)
        pin.updateGeometryPlacements(robot.model, data, gm, gd, q)
        for part, c in zip(parts, clear, strict=True):
            gid = gm.getGeometryId(part.name)
            M = gd.oMg[gid]
            res = coal.DistanceResult()
            d = coal.distance(gm.geometryObjects[gid].geometry, coal.Transform3s(M.rotation, M.translation), ground,
                              coal.Transform3s(), coal.DistanceRequest(), res)  # fmt: skip
            if d <= 0:  # coal reports an overlap's depth only approximately: both say it is in the ground
                assert c <= 1e-9
                continue
            geom = gm.geometryObjects[gid].geometry
            slack = 0.0355 * geom.radius if type(geom).__name__ == "Cylinder" else 1e-9
            assert d - slack - 1e-9 <= c <= d + 1e-9, part.name
            n_compared += 1
    assert n_compared > 5 * len(parts)


def test_a_lower_leg_without_a_primitive_is_a_tube_from_the_knee_to_the_foot_and_derivatives_are_exact():
    solo = load_robot("solo12", ["FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"])
    parts = body_parts(solo)  # Solo12's collision geometry is meshes only
    assert [p.name for p in parts] == [f"{f} lower leg" for f in solo.feet]
    kin = BodyKinematics(solo, parts)
    q = next(_random_configurations(solo, 1, seed=3))
    P = kin.evaluate(q[None], False)[0][0]
    data = solo.model.createData()
    pin.framesForwardKinematics(solo.model, data, q)
    s = np.arange(LOWER_LEG_POINTS) / LOWER_LEG_POINTS
    for j, part in enumerate(parts):
        knee, foot = data.oMi[part.joint].translation, data.oMf[solo.foot_ids[j]].translation
        np.testing.assert_allclose(P[j * LOWER_LEG_POINTS:(j + 1) * LOWER_LEG_POINTS],
                                   knee + s[:, None] * (foot - knee), atol=1e-12)  # fmt: skip
        np.testing.assert_allclose(part.radii, foot_radius(solo))
    # derivatives in optimizer coordinates against central differences (A1: boxes and cylinders on every joint)
    a1 = load_robot("a1", A1_FEET)
    kin = BodyKinematics(a1, body_parts(a1))
    q = next(_random_configurations(a1, 1, seed=4))
    s0 = from_pinocchio(q)
    p, J = kin.evaluate(q[None], True, Kinv=base_rates(s0[None, 3:6])[3])
    np.testing.assert_allclose(p[0], kin.evaluate(q[None], False)[0][0], atol=1e-12)
    eps = 1e-7
    for c in range(a1.nv):
        d = np.zeros(a1.nv)
        d[c] = eps
        hi = kin.evaluate(to_pinocchio(s0 + d)[None], False)[0][0]
        lo = kin.evaluate(to_pinocchio(s0 - d)[None], False)[0][0]
        np.testing.assert_allclose(J[0, ..., c], (hi - lo) / (2 * eps), atol=1e-7)


@pytest.mark.slow
def test_a_shank_that_cuts_the_beam_is_lifted_over_it(tmp_path):
    """The trot over the 6 cm beam: the final plan keeps the body clear of the beam at every 250 Hz sample, still
    accurate; a round whose plan swung a shank into it (the first, on some solver paths: a front shank into the
    beam's far edge) is followed by one that keeps that shank above the terrain (A1's bound below always does)."""
    from pdircol import rundir
    from pdircol.ocp.task import load_task
    from pdircol.planner import plan

    p = plan(load_task(ROOT / "tasks" / "trot_over_beam.toml"), out=tmp_path / "beam", progress=False)
    rep = rundir.read_report(tmp_path / "beam")
    body = [r["body_clearance_min_m"] for r in rep["refinement"]]
    assert body[-1] >= -p.task.penetration_tolerance
    assert rep["converged"] and rep["accurate"] and rep["checks"]["body_clearance_min_m"] >= -1e-4
    if min(body) < -p.task.penetration_tolerance:  # a round cut the beam: the parts that did are guarded since
        assert p.task.guarded_parts and set(p.task.guarded_parts) <= {"lf_lowerleg_0", "rf_lowerleg_0"}
        assert "body_clearance" in p.transcription.constraint_structure().names


@pytest.mark.slow
def test_a_bounding_a1_keeps_its_calves_out_of_flat_ground(tmp_path):
    """A1 bounding from a deep crouch (thighs 1.35 rad, calves -2.7 rad, its hind calves near the ground): its first
    plan sweeps the hind legs 56 mm into the flat ground; the next round guards the parts that cut it, and the final
    plan keeps them above it at the knots and, where the refinement split the intervals a thigh dipped in, at every
    250 Hz sample (within the 0.1 mm tolerance). (The user task ``a1_bound``, from A1's own standing pose, was this
    test's case until its first plan stopped cutting the ground, 3.6 mm clear, with the lift-off's tangential rows.)"""
    from pdircol import rundir
    from pdircol.ocp.task import parse_task
    from pdircol.planner import plan

    doc = {"name": "a1_bound_crouched",
           "robot": {"model": "a1", "feet": ["FL_foot", "FR_foot", "RL_foot", "RR_foot"],
                     "standing": [0.0, 1.35, -2.7] * 4},
           "phases": {"contacts": ["1111", "0011", "0000", "1100", "1111"]},
           "goal": {"x": [0.1, float("inf")], "y": 0.0, "yaw_deg": 0.0}, "limits": {"friction": 0.5}}  # fmt: skip
    p = plan(parse_task(doc), out=tmp_path / "bound", progress=False)
    rep = rundir.read_report(tmp_path / "bound")
    assert rep["refinement"][0]["body_clearance_min_m"] < -0.01
    assert {"RL_calf_0", "RR_calf_0"} <= set(p.task.guarded_parts)
    assert rep["converged"] and rep["accurate"] and rep["checks"]["body_clearance_min_m"] >= -1e-4
    kin = BodyKinematics(p.robot, [b for b in body_parts(p.robot) if b.name in p.task.guarded_parts])
    knots = kin.clearance(kin.evaluate(p.trajectory.q, False)[0], FLAT)
    assert knots.min() >= -p.task.penetration_tolerance - 1e-6


def test_body_penetration_along_the_splines_agrees_with_the_dense_samples(jump_plan):
    """The jump's plan under a raised floor (a box over everything, its top 12 cm up, so the legs are in it): the
    deepest point per interval along the collocation spline (7 points inside each) agrees with the deepest over
    the 250 Hz samples of the same spline, to within what 4 ms of leg motion moves (and both find the legs in it)."""
    import dataclasses

    from pdircol.accuracy import _intervals, body_penetration
    from pdircol.model.terrain import Box, Terrain

    plan, _ = jump_plan
    raised = Terrain(boxes=(Box((-5.0, 5.0), (-5.0, 5.0), 0.12),))
    traj = dataclasses.replace(plan.trajectory, terrain=raised)
    parts = body_parts(plan.robot)
    per_interval = body_penetration(traj, parts)
    assert per_interval.shape == (len(_intervals(traj)),)
    kin = BodyKinematics(plan.robot, parts)
    dense = -kin.point_clearance(kin.evaluate(traj.sample()["q"], False)[0], raised).min()
    assert dense > 0.01 and per_interval.max() > 0.01
    assert per_interval.max() == pytest.approx(dense, abs=4e-3)


def test_a_part_in_the_ground_at_the_standing_pose_is_taken_as_part_of_its_foot():
    """A1 with a 5 x 5 x 6 cm box around its front left foot frame (a foot modelled as a box, not a sphere): the
    box reaches below the ground where the robot stands, so it is left out of the body parts, and said."""
    robot = load_robot("a1", A1_FEET)
    frame = robot.model.frames[robot.foot_ids[0]]
    box = pin.GeometryObject("FL_foot_box", frame.parentJoint, frame.placement, coal.Box(0.05, 0.05, 0.06))
    robot.collision_model.addGeometryObject(box)
    names = [p.name for p in body_parts(robot)]
    assert "FL_foot_box" not in names and "FL_calf_0" in names
    assert any("FL_foot_box" in line and "foot" in line for line in robot.assumptions)
