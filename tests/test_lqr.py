"""The time-varying LQR tracker (pdircol.control.lqr) against independent references: the linearized error dynamics
against finite differences of a finely integrated nonlinear flow (Pinocchio's constrained dynamics), the impact map
against finite differences of Pinocchio's impulse dynamics, the Riccati step on the double integrator (analytic
gains), the matrix exponential against an eigendecomposition; then tracking in MuJoCo."""

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from pdircol.control import lqr
from pdircol.control.controller import Gains, PlanReference, joint_pd_gains

ROOT = Path(__file__).resolve().parents[1]

STANCE, FLIGHT, DIAGONAL = (True,) * 4, (False,) * 4, (True, False, False, True)


def _state(hyq, seed=0, mask=FLIGHT):
    """A configuration near standing, a velocity that keeps the feet of ``mask`` in place, a torque near
    standing."""
    rng = np.random.default_rng(seed)
    q = hyq.q_stand.copy()
    q[7:] += 0.05 * rng.standard_normal(hyq.nu)
    v = 0.3 * rng.standard_normal(hyq.nv)
    if any(mask):
        J = np.vstack([hyq.foot_jacobians(q)[j] for j in range(4) if mask[j]])
        v -= np.linalg.pinv(J) @ (J @ v)
    return q, v, hyq.standing_torque() + 5.0 * rng.standard_normal(hyq.nu)


def _flow(hyq, q, v, tau, mask, pd_ref, kp, kd, dt, steps=400):
    """Nonlinear reference: the constrained dynamics integrated in ``steps`` small steps with ``tau`` plus the
    joint PD toward ``pd_ref = (q*, v*)``."""
    cs, h = hyq.contact_set(mask), dt / steps
    for _ in range(steps):
        t = np.concatenate([np.zeros(6), tau + kp * (pd_ref[0][7:] - q[7:]) + kd * (pd_ref[1][6:] - v[6:])])
        a = pin.constraintDynamics(hyq.model, cs.data, q, v, t, cs.models, cs.datas, hyq.prox) if cs.k else \
            pin.aba(hyq.model, cs.data, q, v, t)  # fmt: skip
        v = v + h * a
        q = pin.integrate(hyq.model, q, h * v)
    return q, v


@pytest.mark.parametrize("mask", [STANCE, DIAGONAL, FLIGHT])
def test_discrete_error_dynamics_match_the_nonlinear_flow(hyq, mask):
    """``dx+ = A dx + B du`` over a control period, the joint PD acting toward the reference, against the
    difference of two finely integrated nonlinear flows from a consistent error (in ``Z``). The model is
    linearized at the period's start, so what it misses of the change ``dx+ - dx`` is first order in the period:
    under 8 % at 4 ms (the swinging legs accelerate at ~100 rad/s^2 here), four times less at 1 ms (in stance
    0.05 % either way)."""
    q, v, tau = _state(hyq, 0, mask)
    kp, kd = joint_pd_gains(hyq, Gains())
    rng = np.random.default_rng(1)
    misses = []
    for dt in (0.004, 0.001):
        ref = PlanReference(np.array([0.0, dt]), np.array([q, q]), np.array([v, v]), np.array([tau, tau]),
                            np.array([mask, mask]))  # fmt: skip
        lin = lqr.LinearizedPlan(hyq, ref, kp, kd)
        Ac, Bc, _, _ = lin.continuous(q, v, tau, mask)
        A, B = lqr._discretize(Ac, Bc, lin.pd, dt)
        q1, v1 = _flow(hyq, q, v, tau, mask, (q, v), kp, kd, dt)
        Z = lin.samples[0].Z
        dx = 1e-5 * Z @ rng.standard_normal(Z.shape[1])
        du = 1e-3 * rng.standard_normal(hyq.nu)
        nv = hyq.nv
        q2, v2 = _flow(hyq, pin.integrate(hyq.model, q, dx[:nv]), v + dx[nv:], tau + du, mask, (q, v), kp, kd, dt)
        moved = np.concatenate([pin.difference(hyq.model, q1, q2), v2 - v1])
        misses.append(np.linalg.norm(moved - (A @ dx + B @ du)) / np.linalg.norm(moved - dx))
    assert misses[0] < 0.08 and misses[1] < max(0.4 * misses[0], 1e-3)  # 1e-3: round-off of the differences


def test_impact_map_matches_finite_differences(hyq):
    """``d v+ / d (q, v-)`` of the impact onto the diagonal pair against central differences of
    ``pin.impulseDynamics`` (the configuration perturbed on the manifold)."""
    q, v, _ = _state(hyq, 2)
    lin = lqr.LinearizedPlan.__new__(lqr.LinearizedPlan)
    lin.robot, lin.nx = hyq, 2 * hyq.nv
    M = lin.impact(q, v, DIAGONAL)
    cs = hyq.contact_set(DIAGONAL)

    def vplus(qq, vv):
        return pin.impulseDynamics(hyq.model, cs.data, qq, vv, cs.models, cs.datas, 0.0, hyq.prox).copy()

    nv, eps = hyq.nv, 1e-6
    fd = np.empty((nv, 2 * nv))
    for i in range(nv):
        e = np.zeros(nv)
        e[i] = eps
        fd[:, i] = (vplus(pin.integrate(hyq.model, q, e), v) - vplus(pin.integrate(hyq.model, q, -e), v)) / (2 * eps)
        fd[:, nv + i] = (vplus(q, v + e) - vplus(q, v - e)) / (2 * eps)
    np.testing.assert_allclose(M[nv:], fd, atol=1e-5 * np.abs(fd).max())
    np.testing.assert_array_equal(M[:nv], np.eye(2 * nv)[:nv])  # q is continuous


def test_basis_spans_the_errors_that_keep_the_stance_feet(hyq):
    """``Z`` is orthonormal, of dimension ``2 (nv - 3 k)``, and an error along it moves no stance foot (position and
    velocity, first order)."""
    q, v, _ = _state(hyq, 3, STANCE)
    lin = lqr.LinearizedPlan.__new__(lqr.LinearizedPlan)
    lin.robot, lin.nx = hyq, 2 * hyq.nv
    for mask, k in ((STANCE, 4), (DIAGONAL, 2), (FLIGHT, 0)):
        Z = lin.basis(q, v, mask)
        assert Z.shape == (2 * hyq.nv, 2 * (hyq.nv - 3 * k))
        np.testing.assert_allclose(Z.T @ Z, np.eye(Z.shape[1]), atol=1e-12)
        if k:
            dx = 1e-6 * Z[:, 0]
            q2 = pin.integrate(hyq.model, q, dx[: hyq.nv])
            feet = [f for f, on in zip(range(4), mask, strict=True) if on]
            moved = hyq.foot_positions(q2)[feet] - hyq.foot_positions(q)[feet]
            vel = hyq.foot_velocities(q2, v + dx[hyq.nv :])[feet] - hyq.foot_velocities(q, v)[feet]
            assert np.abs(moved).max() < 1e-10 and np.abs(vel).max() < 1e-10


def test_riccati_step_gives_the_double_integrators_gains():
    """``x'' = u`` with ``Q = diag(Kp^2, Kd^2 - 2 Kp)``, ``R = 1``: the stationary gain is ``(Kp, Kd)``
    (continuous-time LQR, here at 0.1 ms); a cross term ``N`` is the same problem with ``u = u' - R^-1 N^T x``."""
    kp, kd, dt = 400.0, 40.0, 1e-4
    A, B = np.array([[1.0, dt], [0.0, 1.0]]), np.array([[0.5 * dt * dt], [dt]])
    Q, R = np.diag([kp**2, kd**2 - 2 * kp]) * dt, np.array([[1.0]]) * dt
    P = Q.copy()
    for _ in range(200000):
        P, K = lqr._riccati_step(P, A, B, Q, R, np.zeros((2, 1)))
    np.testing.assert_allclose(K[0], [kp, kd], rtol=0.02)
    N = np.array([[3.0], [0.5]]) * dt
    Qn = Q + N @ np.linalg.solve(R, N.T)  # x^T Q x + u^T R u + 2 x^T N u = ... with u = u' - R^-1 N^T x
    An = A - B @ np.linalg.solve(R, N.T)
    P1, P2 = Qn.copy(), Qn.copy()
    for _ in range(20000):
        P1, K1 = lqr._riccati_step(P1, A, B, Qn, R, N)
        P2, K2 = lqr._riccati_step(P2, An, B, Q, R, np.zeros((2, 1)))
    np.testing.assert_allclose(K1, K2 + np.linalg.solve(R, N.T), rtol=1e-6)


def test_matrix_exponential_against_eigendecomposition():
    rng = np.random.default_rng(4)
    S = rng.standard_normal((12, 12))
    S = 3.0 * (S + S.T)
    w, V = np.linalg.eigh(S)
    np.testing.assert_allclose(lqr._expm(S), V @ np.diag(np.exp(w)) @ V.T, rtol=1e-10, atol=1e-10 * np.exp(w.max()))
    t = 2.5  # a rotation: exp([[0, t], [-t, 0]])
    np.testing.assert_allclose(lqr._expm(np.array([[0.0, t], [-t, 0.0]])),
                               [[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]], atol=1e-13)  # fmt: skip


def test_holding_torque_holds_the_posture_at_rest(hyq):
    """The hold's torque leaves the robot at rest on its feet: zero constrained acceleration (all four feet, and
    the standing pose's torque is the same)."""
    q = hyq.q_stand.copy()
    q[7:] += 0.03
    cs = hyq.contact_set(STANCE)
    tau = np.concatenate([np.zeros(6), hyq.holding_torque(q)])
    a = pin.constraintDynamics(hyq.model, cs.data, q, np.zeros(hyq.nv), tau, cs.models, cs.datas, hyq.prox)
    assert np.abs(a).max() < 1e-9
    np.testing.assert_allclose(hyq.holding_torque(hyq.q_stand, STANCE), hyq.standing_torque(), atol=1e-12)
    t = np.array([0.0, 0.004])  # a reference ending at q: held after its end with that torque, not its last sample
    ref = PlanReference(t, [q, q], np.zeros((2, hyq.nv)), np.zeros((2, hyq.nu)), [STANCE, STANCE]).held_by(hyq)
    np.testing.assert_array_equal(ref.at(0.5)[2], hyq.holding_torque(q, STANCE))
    np.testing.assert_array_equal(ref.at(0.002)[2], np.zeros(hyq.nu))


def test_lqr_tracks_the_shipped_jump(jump_plan):
    """The jump under the LQR lands and holds within 1 cm and 1 deg of the plan."""
    from pdircol.sim.simulation import TrackOptions
    from pdircol.tracking import track

    _, out = jump_plan
    m = track(str(out), TrackOptions(controller="lqr"), progress=False, plot=False)
    assert not m["fell"] and m["base_pos_err_final_m"] < 0.01 and m["base_rot_err_max_deg"] < 1.0
    assert m["options"]["controller"] == "lqr"


def test_lqr_holds_the_lean_of_a_trot_on_point_feet():
    """ANYmal's trot: on the diagonal pairs the paper's feedback cannot act on the lean about the line between the
    feet (its worst base rotation error 9 deg, measured); the LQR, which sees the couplings along the plan, keeps
    it under 2 deg and ends within 1 cm."""
    from pdircol.ocp.task import load_task
    from pdircol.planner import plan
    from pdircol.tracking import track

    p = plan(load_task(ROOT / "tasks" / "anymal_trot.toml"), progress=False)
    paper = track(p, progress=False, plot=False)
    m = track(p, progress=False, plot=False, controller="lqr")
    assert not m["fell"] and m["base_pos_err_final_m"] < 0.01
    assert m["base_rot_err_max_deg"] < 2.0 and m["base_rot_err_max_deg"] < paper["base_rot_err_max_deg"] / 3


def test_cli_tracks_under_the_lqr(jump_plan, capsys):
    """``pdircol track DIR --controller lqr``: exit 0, the gains' line, track.json says which controller ran."""
    import json

    from pdircol import cli

    _, out = jump_plan
    assert cli.main(["track", str(out), "--controller", "lqr", "--no-plot"]) == 0
    err = capsys.readouterr().err
    assert "LQR gains along the plan's" in err and "Traceback" not in err
    assert json.loads((out / "track.json").read_text())["options"]["controller"] == "lqr"
