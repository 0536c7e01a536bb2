"""Plan execution: the whole-body controller (eq. 27-31) and tracking in MuJoCo."""

import json
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from pdircol import rundir
from pdircol.control.controller import Gains, PlanReference, WholeBodyController, base_error
from pdircol.model.projected import constraint_jacobian, mass_matrix, projector, selection_matrix
from pdircol.sim.simulation import Push, TrackOptions, simulate


def _standing_reference(robot, duration=1.0):
    t = np.arange(0.0, duration + 1e-9, 0.004)
    n = len(t)
    q = np.tile(robot.q_stand, (n, 1))
    return PlanReference(t, q, np.zeros((n, robot.nv)), np.tile(robot.standing_torque(), (n, 1)),
                         np.ones((n, robot.nfeet), dtype=bool))  # fmt: skip


def _random_state(robot, rng):
    q = pin.randomConfiguration(robot.model, -np.ones(robot.nq), np.ones(robot.nq))
    q[7:] = robot.q_stand[7:] + 0.2 * rng.standard_normal(robot.nu)
    return q, rng.standard_normal(robot.nv)


def test_no_feedback_at_the_reference(hyq):
    ref = _standing_reference(hyq)
    ctrl = WholeBodyController(hyq, ref)
    u, phi = ctrl.high_rate(0.3, hyq.q_stand, np.zeros(hyq.nv))
    np.testing.assert_allclose(phi, 0.0, atol=1e-9)
    np.testing.assert_allclose(u, hyq.standing_torque(), atol=1e-12)
    np.testing.assert_allclose(ctrl.joint_pd(0.3, hyq.q_stand, np.zeros(hyq.nv)), 0.0, atol=1e-12)


@pytest.mark.parametrize("mask", [(1, 1, 1, 1), (1, 0, 0, 1), (0, 1, 1, 0), (1, 1, 1, 0)])
def test_feedback_solves_the_projected_inverse_dynamics(hyq, mask):
    """eq. 29-30: P S^T phi = P M xi_fb whenever P M xi_fb lies in the range of P S^T (stance legs)."""
    rng = np.random.default_rng(3)
    ctrl = WholeBodyController(hyq, _standing_reference(hyq))
    for _ in range(3):
        q, v = _random_state(hyq, rng)
        q_ref, v_ref = _random_state(hyq, rng)
        phi = ctrl.feedback_torque(q, v, q_ref, v_ref, mask)
        P = projector(constraint_jacobian(hyq, q, mask))
        lhs = P @ selection_matrix(hyq).T @ phi
        rhs = P @ mass_matrix(hyq, q) @ ctrl.xi(q, v, q_ref, v_ref)
        PST = P @ selection_matrix(hyq).T
        if np.linalg.matrix_rank(PST, 1e-9) == np.linalg.matrix_rank(P, 1e-9):  # P M xi reachable
            np.testing.assert_allclose(lhs, rhs, atol=1e-8 * np.linalg.norm(rhs))
        else:  # least squares: the residual is orthogonal to the range of P S^T
            np.testing.assert_allclose(PST.T @ (lhs - rhs), 0.0, atol=1e-8 * np.linalg.norm(rhs))


def test_base_error_velocity_is_the_derivative_of_the_error(hyq):
    """de is d/dt e (first order) for a moving base and a moving reference."""
    rng = np.random.default_rng(0)
    q, v = _random_state(hyq, rng)
    q_ref, v_ref = _random_state(hyq, rng)
    q_ref[3:7] = pin.Quaternion(pin.exp3(0.05 * rng.standard_normal(3)) @
                                pin.Quaternion(q[3:7]).toRotationMatrix()).coeffs()  # fmt: skip
    h = 1e-6
    e0, de, _ = base_error(q, v, q_ref, v_ref)
    e1, _, _ = base_error(pin.integrate(hyq.model, q, h * v), v, pin.integrate(hyq.model, q_ref, h * v_ref), v_ref)
    np.testing.assert_allclose((e1 - e0)[:3] / h, de[:3], atol=1e-4)
    np.testing.assert_allclose((e1 - e0)[3:] / h, de[3:], atol=0.05 * np.linalg.norm(de[3:]))  # small-error map


def test_standing_plan_keeps_the_robot_still(hyq):
    ref = _standing_reference(hyq, 1.0)
    log, m = simulate(hyq, ref, TrackOptions(hold=0.5), progress=False)
    assert not m["fell"]
    assert m["base_pos_err_max_m"] < 2e-3
    assert m["base_rot_err_max_deg"] < 0.2
    assert m["foot_slip_max_m"] < 1e-3
    assert np.abs(log.v[-1]).max() < 0.02


def test_push_is_rejected_better_with_feedback(hyq):
    """Standing, pushed sideways: the feedback-linearization term reduces the error against --no-feedback."""
    ref = _standing_reference(hyq, 1.0)
    push = Push(300.0, "y", 100.0, start=0.2)
    runs = {}
    for fb in (True, False):
        _, m = simulate(hyq, ref, TrackOptions(hold=0.5, push=push, feedback=fb), progress=False)
        assert not m["fell"]
        runs[fb] = m
    assert runs[True]["base_pos_err_max_m"] < 0.5 * runs[False]["base_pos_err_max_m"]
    assert runs[True]["base_pos_err_final_m"] < 5e-3


def test_gains_dataclass_defaults_are_stable():
    g = Gains()
    assert g.kd_base_position ** 2 >= 4 * g.kp_base_position - 1e-9  # at least critically damped


def test_shipped_jump_tracks_in_mujoco(jump_plan, hyq):
    """The planner's jump, executed in MuJoCo: no fall, final base error <= 3 cm / 3 deg, slip <= 1 cm; with
    a 10% heavier robot and less grip the feedback still beats the feed-forward + PD baseline."""
    _, out = jump_plan
    ref = PlanReference.from_plan_file(rundir.read_plan(out))
    _, m = simulate(hyq, ref, TrackOptions(), progress=False)
    assert not m["fell"]
    assert m["base_pos_err_final_m"] <= 0.03 and m["base_rot_err_final_deg"] <= 3.0
    assert m["foot_slip_max_m"] <= 0.01
    off = {}
    for fb in (True, False):
        _, off[fb] = simulate(hyq, ref, TrackOptions(mass_scale=1.1, friction=0.7, feedback=fb),
                              progress=False)  # fmt: skip
    assert not off[True]["fell"]
    assert off[True]["base_pos_err_max_m"] < off[False]["base_pos_err_max_m"]


def test_track_cli_writes_the_report_and_plot(jump_plan):
    _, out = jump_plan
    r = subprocess.run([sys.executable, "-m", "pdircol.cli", "track", str(out), "--push", "100:x:40", "-q"],
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "track.json").read_text())
    for k in ("fell", "base_pos_err_final_m", "base_pos_err_max_m", "base_rot_err_final_deg", "base_rot_err_max_deg",
              "foot_slip_max_m", "tau_abs_max", "realtime_factor", "options"):  # fmt: skip
        assert k in m
    assert m["options"]["push"]["force"] == 100.0
    assert m["options"]["body_contacts"] is True  # shins collide with the ground too, by default
    for k in ("base_pos_err_max_t", "base_rot_err_max_t"):  # when the worst error was, within the run
        assert 0.0 <= m[k] <= m["simulated_time_s"]
    assert (out / "track.png").stat().st_size > 20_000
    fo = subprocess.run([sys.executable, "-m", "pdircol.cli", "track", str(out), "--feet-only-contacts", "-q",
                         "--no-plot"], capture_output=True, text=True)  # fmt: skip
    assert fo.returncode == 0, fo.stderr
    assert json.loads((out / "track.json").read_text())["options"]["body_contacts"] is False
    bad = subprocess.run([sys.executable, "-m", "pdircol.cli", "track", str(out), "--push", "x"],
                         capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "--push" in bad.stderr


def test_joint_pd_gains_are_capped_for_light_legs(hyq):
    """The 1 kHz joint PD is explicit: its damping must stay below 2 M_ii / dt. HyQ keeps its gains; Solo12's light
    legs (knee 0.0005 kg m^2) get gains scaled down to kd dt / M_ii = PD_DAMPING_CAP, kp in the same ratio."""
    from pdircol.control.controller import PD_DAMPING_CAP, PD_RATE_HZ, Gains, joint_pd_gains
    from pdircol.model.projected import mass_matrix
    from pdircol.model.robot import load_robot

    g = Gains()
    kp, kd = joint_pd_gains(hyq, g)
    assert np.all(kp == g.joint_kp) and np.all(kd == g.joint_kd)
    solo = load_robot("solo12", ["FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"])
    kp, kd = joint_pd_gains(solo, g)
    m = np.diag(mass_matrix(solo, solo.q_stand))[6:]
    assert np.all(kd / PD_RATE_HZ / m <= PD_DAMPING_CAP + 1e-12) and kd.min() < 1.0
    np.testing.assert_allclose(kp / kd, g.joint_kp / g.joint_kd)


def test_saturated_fraction_counts_only_commands_beyond_the_limit():
    """Negative torques within the limit are not saturation (track.json said 0.35 for a trot that never saturated)."""
    from pdircol.sim.simulation import TrackLog, track_metrics

    n, nu = 4, 2
    cmd = np.array([[-50.0, 30.0], [-119.0, 0.0], [-150.0, 10.0], [125.0, -20.0]])  # limit 120 Nm
    z = np.zeros((n, nu))
    q = np.tile(np.r_[0, 0, 0.5, 0, 0, 0, 1.0, 0, 0], (n, 1))
    log = TrackLog(t=np.arange(n) * 0.004, q=q, v=np.zeros((n, 8)), q_ref=q, tau_ff=cmd, tau_fb=z, tau_pd=z,
                   feet=np.zeros((n, 1, 3)), planned_contact=np.ones((n, 1), bool),
                   sim_contact=np.ones((n, 1), bool), slide=np.zeros((n, 1, 2)),
                   tau_applied=np.clip(cmd, -120.0, 120.0))  # fmt: skip
    m = track_metrics(log, fell=False)
    assert m["tau_saturated_fraction"] == pytest.approx(2 / 8)
    assert m["tau_abs_max"] == 120.0 and m["tau_commanded_abs_max"] == 150.0


def test_foot_placement_moves_the_swing_foot_to_the_capture_point(hyq):
    """A base moving 0.2 m/s faster sideways than planned: the swinging foot's reference lands sqrt(h/g) * 0.2 m
    aside (to first order of the legs' least-squares step), keeps that offset through its next stance, and the
    stance feet stay where they are; no velocity error, no change."""
    from pdircol.control.footstep import FootPlacement

    t = np.arange(126) * 0.004  # 250 Hz, 0.5 s
    contact = np.ones((t.size, 4), dtype=bool)
    contact[(t > 0.1) & (t < 0.4), 0] = False  # lf_foot swings from 0.1 to 0.4 s
    fp = FootPlacement(hyq, t, contact)
    q, v = hyq.q_stand.copy(), np.zeros(hyq.nv)
    ref = (hyq.q_stand.copy(), np.zeros(hyq.nv), np.zeros(hyq.nu), contact[50])
    fp.update(0.2, q, v, ref)
    assert fp.apply(ref)[0] is ref[0] and not np.any(fp.dq)  # on plan: the plan's references
    v[1] = 0.2  # base frame = world frame here (level, yaw 0)
    P0 = hyq.foot_positions(hyq.q_stand)
    for k in range(t.size - 1):
        fp.update(float(t[k]), q, v, (ref[0], ref[1], ref[2], contact[k]))
    shift = hyq.foot_positions(fp.apply(ref)[0]) - P0
    expected = np.sqrt(fp.height / hyq.gravity) * 0.2
    np.testing.assert_allclose(shift[0, :2], [0.0, expected], atol=0.1 * expected)
    np.testing.assert_allclose(shift[1:], 0.0, atol=1e-12)
    fp.update(0.5, q, v * 0, (ref[0], ref[1], ref[2], contact[-1]))  # stance again: the foot stays where it landed
    np.testing.assert_allclose(hyq.foot_positions(fp.apply(ref)[0])[0] - P0[0], shift[0], atol=1e-12)


def test_foot_placement_keeps_the_shipped_jump_tracking(jump_plan, hyq):
    """With foot placement the jump (all four feet re-aimed in the flight) still lands and holds within 2 cm."""
    from pdircol.tracking import track

    _, out = jump_plan
    m = track(str(out), TrackOptions(foot_placement=True), progress=False, plot=False)
    assert not m["fell"] and m["base_pos_err_final_m"] < 0.02 and m["base_rot_err_max_deg"] < 5
