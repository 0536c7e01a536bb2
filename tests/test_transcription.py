"""The NLP's sparse Jacobian against central finite differences on a small multi-phase problem."""

import dataclasses

import numpy as np

from pdircol.model.coordinates import from_pinocchio
from pdircol.model.projected import constraint_jacobian
from pdircol.ocp.bounds import velocities_left_to_stance
from pdircol.ocp.task import parse_task
from pdircol.planner import build
from pdircol.solvers.ipopt import _Problem

FEET = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]


def small_task(**limits):
    doc = {
        "name": "small",
        "robot": {"model": "hyq", "feet": FEET},
        "phases": {"contacts": ["1111", "1001", "0000", "1111"], "nodes": 8},
        "goal": {"x": [0.1, float("inf")], "yaw_deg": 5.0},
        "limits": {"torque": 120.0, "impulse_bound": 5.0, "liftoff_force": 0.01, "swing_height": 0.02, **limits},
        "cost": {"joint_velocity": 1e-3, "torque": 1e-5, "base_acceleration": 1e-4},
    }
    return parse_task(doc)


def _fd_check(task, required, constraints=(), costs=(), fd_tol=1e-6):
    """Every constraint group's Jacobian and the objective's gradient against central finite differences."""
    _, tr = build(task, constraints=constraints, costs=costs)
    rng = np.random.default_rng(0)
    free = tr.lb < tr.ub
    y = tr.initial_guess() + 0.01 * rng.standard_normal(tr.n) * free
    y[tr.layout.dt_slice] = 0.05
    cb = _Problem(tr, y, progress=False)
    z = y / cb.scale
    J = np.zeros((cb.m, tr.n))
    np.add.at(J, (cb.rows, cb.cols), cb.jacobian(z))
    eps = 1e-6
    fd = np.zeros_like(J)
    for i in np.flatnonzero(free):
        zp, zm = z.copy(), z.copy()
        zp[i] += eps
        zm[i] -= eps
        fd[:, i] = (cb.constraints(zp) - cb.constraints(zm)) / (2 * eps)
    names = np.array(cb.names)
    assert required <= set(cb.names), required - set(cb.names)
    for name in set(cb.names):
        rows = names == name
        scale = max(1.0, np.abs(fd[rows][:, free]).max())
        err = np.abs(J[rows][:, free] - fd[rows][:, free]).max()
        # the smoothed cone sqrt(fx^2 + fy^2 + eps^2) has curvature 1/eps near f_xy = 0: FD error ~1e-6 there
        tol = 1e-5 if name.startswith(("friction", "impulse_friction")) else fd_tol
        assert err <= tol * scale, f"{name}: {err:.2e} (scale {scale:.1e})"
    # nothing outside the declared sparsity structure
    mask = np.zeros_like(J, dtype=bool)
    mask[cb.rows, cb.cols] = True
    assert np.abs(fd[:, free][~mask[:, free]]).max() < 1e-8
    _, g = tr.objective(y, True)
    gfd = np.array([(tr.objective(y + eps * e, False) - tr.objective(y - eps * e, False)) / (2 * eps)
                    for e in np.eye(tr.n)[free]])  # fmt: skip
    np.testing.assert_allclose(g[free], gfd, atol=1e-7)
    return tr, y


def test_jacobian_and_gradient_match_finite_differences():
    _fd_check(dataclasses.replace(small_task(), equilibrium=True),
              {"defect", "impact", "guard", "friction_knot", "friction_mid", "liftoff_force", "liftoff_tangential",
               "stance_speed",
               "stance_drift", "penetration", "touchdown_speed", "phase_duration", "swing_height", "impulse_bound",
               "q_continuity", "v_continuity", "total_time", "final_equilibrium", "joint_velocity_mid",
               "impulse_friction"})  # fmt: skip


def test_uniform_steps_and_torque_rate_match_finite_differences():
    task = dataclasses.replace(small_task(), uniform_dt=True, cost={"torque_rate": 1e-2, "torque": 1e-5})
    _fd_check(task, {"uniform_dt", "defect", "phase_duration"})


def test_layout_boundaries_and_bounds():
    task = small_task()
    robot, tr = build(task)
    lay = tr.layout
    assert lay.n_knots == sum(task.knots) and task.n_nodes == 8
    assert lay.n_intervals == lay.n_knots - task.n_phases
    assert [b.landing for b in lay.boundaries] == [[], [], [0, 1, 2, 3]]
    assert [b.lifting for b in lay.boundaries] == [[1, 2], [0, 3], []]
    # start standing at rest, end at rest with joints standing and the goal's yaw
    np.testing.assert_array_equal(tr.lb[lay.s_idx(0)], tr.ub[lay.s_idx(0)])
    sf = lay.s_idx(lay.n_knots - 1)
    assert tr.lb[sf[0]] == 0.1 and np.isinf(tr.ub[sf[0]])
    assert np.isclose(tr.lb[sf[5]], np.radians(5.0)) and np.isclose(tr.ub[sf[5]], np.radians(5.0))
    np.testing.assert_array_equal(tr.lb[sf[6:]], robot.q_stand[7:])
    assert np.all(tr.lb[lay.n_knots * lay.nw :] == 0.005) and np.all(tr.ub[lay.n_knots * lay.nw :] == 0.1)
    # at rest at the end: the base velocity fixed to 0; the joint velocities are left to the four stance feet
    vf = lay.v_idx(lay.n_knots - 1)
    assert np.all(tr.lb[vf[:6]] == 0) and np.all(tr.ub[vf[:6]] == 0)
    assert np.all(np.isfinite(tr.ub[vf[6:]])) and np.all(tr.lb[vf[6:]] < tr.ub[vf[6:]])


def test_at_rest_leaves_to_the_stance_feet_what_they_fix():
    """The final knot fixes only the velocities the stance feet do not: the base and the legs in the air; a stance
    leg's joints follow from ``Jc v = 0`` (three joints per leg: the released columns make ``Jc`` square)."""
    robot, _ = build(small_task())
    legs = [robot.leg_dofs(j) for j in range(4)]
    for mask in [(1, 1, 1, 1), (0, 1, 1, 1), (1, 0, 0, 1), (1, 0, 0, 0), (0, 0, 0, 0)]:
        free = velocities_left_to_stance(robot, mask)
        expected = np.zeros(robot.nv, dtype=bool)
        for j in np.flatnonzero(mask):
            expected[legs[j]] = True
        np.testing.assert_array_equal(free, expected)
        Jc = constraint_jacobian(robot, robot.q_stand, mask)
        if len(Jc):  # with the fixed velocities at 0, Jc v = 0 leaves only v = 0
            assert np.linalg.matrix_rank(Jc[:, free]) == free.sum() == len(Jc)


def test_a_leg_whose_foot_ends_in_the_air_is_not_held_standing():
    """Final joints standing (paper IV.D.5) for the legs that stand; a leg lifted in the final phase (a three-legged
    walk) keeps its joints free, at rest: standing, its foot would hang at the ground's height."""
    doc = {"name": "three", "robot": {"model": "hyq", "feet": FEET},
           "phases": {"contacts": ["1111", "1110", "0110", "1110", "1010", "1110", "1100", "1110"]},
           "goal": {"x": [0.05, float("inf")]},
           "limits": {"torque": 120.0}}  # fmt: skip
    robot, tr = build(parse_task(doc))
    sf = tr.layout.s_idx(tr.layout.n_knots - 1)
    stand = from_pinocchio(robot.q_stand)
    lifted = robot.leg_dofs(3)  # rh_foot
    held = [i for j in range(3) for i in robot.leg_dofs(j)]
    np.testing.assert_array_equal(tr.lb[sf[held]], stand[held])
    np.testing.assert_array_equal(tr.ub[sf[held]], stand[held])
    assert np.all(tr.lb[sf[lifted]] < stand[lifted]) and np.all(tr.ub[sf[lifted]] > stand[lifted])
    vf = tr.layout.v_idx(tr.layout.n_knots - 1)
    fixed = np.ones(robot.nv, dtype=bool)
    fixed[held] = False  # the three stance legs' joints follow from their still feet
    assert np.all(tr.lb[vf[fixed]] == 0.0) and np.all(tr.ub[vf[fixed]] == 0.0)  # still at rest
    assert np.all(tr.lb[vf[held]] < 0.0) and np.all(tr.ub[vf[held]] > 0.0)


def test_constraint_excess_is_the_distance_outside_the_bounds():
    from pdircol.ocp.sparse import ConstraintStructure

    st = ConstraintStructure(np.zeros(0, int), np.zeros(0, int), np.array([0.0, -1.0, 2.0, -np.inf]),
                             np.array([0.0, 1.0, np.inf, 5.0]), ["a", "b", "c", "d"])  # fmt: skip
    np.testing.assert_array_equal(st.excess([0.5, -3.0, 1.5, 4.0]), [0.5, 2.0, 0.5, 0.0])
    assert st.violation([0.0, 0.0, 2.0, 5.0]) == 0.0
    assert st.violation([0.0, np.nan, 2.0, 5.0]) == np.inf  # a NaN row is as violated as it gets
