"""A user's constraints and costs (pdircol.ocp.custom): derivatives against finite differences, knot selection,
their rows after the paper's, and the bounds they impose on a solved plan."""

import numpy as np
import pinocchio as pin
import pytest
from test_transcription import _fd_check, small_task

import pdircol
from pdircol.ocp.custom import select_knots
from pdircol.ocp.layout import Layout


def pitch(q, v, tau):
    R = pin.Quaternion(q[3:7]).normalized().toRotationMatrix()
    return [pin.rpy.matrixToRpy(R)[1]]


def base_height_and_knee_speed(q, v, tau):
    return np.concatenate([[q[2]], v[8::3], tau[:2] ** 2 / 100.0])


def base_height_and_knee_speed_jacobian(q, v, tau):
    """W.r.t. Pinocchio's tangent of q (base in the base frame), then v, then tau."""
    nv, nu = len(v), len(tau)
    J = np.zeros((7, 2 * nv + nu))
    R = pin.Quaternion(q[3:7]).normalized().toRotationMatrix()
    J[0, :3] = R[2]  # d z / d (local base translation)
    for i, c in enumerate(range(8, nv, 3)):
        J[1 + i, nv + c] = 1.0
    J[5, 2 * nv], J[6, 2 * nv + 1] = 2 * tau[0] / 100.0, 2 * tau[1] / 100.0
    return J


def test_select_knots():
    lay = Layout(["1111", "0000", "1111"], (4, 5, 3), 18, 12)
    assert select_knots(lay).tolist() == list(range(12))
    assert select_knots(lay, 1).tolist() == [4, 5, 6, 7, 8]
    assert select_knots(lay, -1, "first").tolist() == [9]
    assert select_knots(lay, 1, "middle").tolist() == [6]
    assert select_knots(lay, 0, "last").tolist() == [3]
    assert select_knots(lay, 1, 2).tolist() == [6]
    assert select_knots(lay, 1, "interior").tolist() == [5, 6, 7]  # not the switch instants 4 and 8
    with pytest.raises(ValueError, match="phase 3 out of range"):
        select_knots(lay, 3)
    with pytest.raises(ValueError, match="where='end'"):
        select_knots(lay, 0, "end")


def test_user_constraints_and_costs_match_finite_differences():
    cons = [pdircol.FootPosition("lf_foot", [0.1, -1.0], [1.0, 1.0], phase=-1, axes="xy", relative=True),
            pdircol.FootPosition(2, 0.0, 0.3, phase=2, where="middle", axes="z"),
            pdircol.KnotFunction("pitch", pitch, -0.1, 0.1),
            pdircol.KnotFunction("analytic", base_height_and_knee_speed, -np.inf, np.inf, phase=1,
                                 jacobian=base_height_and_knee_speed_jacobian)]  # fmt: skip
    costs = [pdircol.KnotFunctionCost("fd", base_height_and_knee_speed, 1e-2, phase=0),
             pdircol.KnotFunctionCost("exact", base_height_and_knee_speed, 1e-2, phase=-1,
                                      jacobian=base_height_and_knee_speed_jacobian)]  # fmt: skip
    tr, y = _fd_check(small_task(), {"foot_position_lf_foot", "foot_position_2", "pitch", "analytic"}, cons, costs,
                      fd_tol=1e-6)  # fmt: skip
    # the analytic Jacobian and the finite differences of the same function agree
    same = pdircol.KnotFunction("fd", base_height_and_knee_speed, -np.inf, np.inf, phase=1)
    ev = tr.evaluator.evaluate(y, True)
    ks = select_knots(tr.layout, 1)
    exact = cons[3]._f.jacobians(ev, ks, tr.layout)
    np.testing.assert_allclose(same._f.jacobians(ev, ks, tr.layout), exact, atol=1e-8)
    # user rows come after every row of the paper's formulation, and the bounds are relative to standing
    names = tr.constraint_structure().names
    first_user = names.index("foot_position_lf_foot")
    assert set(names[first_user:]) == {"foot_position_lf_foot", "foot_position_2", "pitch", "analytic"}
    st = tr.constraint_structure()
    x0 = tr.robot.foot_positions(tr.robot.q_stand)[0, 0]
    assert np.isclose(st.lo[first_user], x0 + 0.1)


def test_unknown_foot_is_named():
    with pytest.raises(ValueError, match="'lf' is not one of the task's feet"):
        _fd_check(small_task(), set(), [pdircol.FootPosition("lf", 0.0, 1.0)])
