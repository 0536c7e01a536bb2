"""Accuracy by construction: the per-interval error estimate against an independent integration, the refinement
loop on a deliberately coarse task, and the honest ``inaccurate`` status when the rounds run out."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pdircol.accuracy import Tolerance, quadrature_errors, rollout_errors
from pdircol.model import projected
from pdircol.model.coordinates import base_rates, from_pinocchio, to_pinocchio
from pdircol.ocp.task import load_task
from pdircol.planner import plan

ROOT = Path(__file__).resolve().parents[1]


def reference_miss(traj, k, substeps=200):
    """Independent of :func:`rollout_errors`: RK4 in the optimizer's coordinates ``[p, rpy, joints]`` (not on the
    manifold) on the paper's eq. 13 as written in :mod:`pdircol.model.projected` (not Pinocchio's
    constraintDynamics)."""
    r = traj.robot
    nv = r.nv
    mask = traj.contacts[traj.phase[k]]
    h = (traj.t[k + 1] - traj.t[k]) / substeps

    def f(x, s):
        q, v = to_pinocchio(x[:nv]), x[nv:]
        tau = (1 - s) * traj.tau[k] + s * traj.tau[k + 1]
        tau_full = np.concatenate([np.zeros(6), tau])
        if any(mask):
            qdd = projected.projected_dynamics(r, q, v, tau, mask).qdd
        else:
            import pinocchio as pin

            qdd = pin.aba(r.model, r.data, q, v, tau_full)
        rate = base_rates(x[None, 3:6], v[None, :6])[0][0]
        return np.concatenate([rate, v[6:], qdd])

    x = np.concatenate([from_pinocchio(traj.q[k]), traj.v[k]])
    for i in range(substeps):
        s = i / substeps
        k1 = f(x, s)
        k2 = f(x + 0.5 * h * k1, s + 0.5 / substeps)
        k3 = f(x + 0.5 * h * k2, s + 0.5 / substeps)
        k4 = f(x + h * k3, s + 1.0 / substeps)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    q, v = to_pinocchio(x[:nv]), x[nv:]
    qp, vp = traj.q[k + 1], traj.v[k + 1]
    pe = max(np.linalg.norm(r.foot_positions(q) - r.foot_positions(qp), axis=1).max(), np.linalg.norm(q[:3] - qp[:3]))
    return pe, np.abs(v[6:] - vp[6:]).max()


@pytest.fixture(scope="module")
def coarse_jump():
    """The shipped jump on a deliberately coarse first mesh, solved without refinement: cm-level errors."""
    task = dataclasses.replace(load_task(ROOT / "tasks" / "jump_forward.toml"), knots=[4, 3, 4],
                               accuracy=Tolerance(max_rounds=0))  # fmt: skip
    return plan(task, progress=False)


def test_error_estimate_agrees_with_an_independent_rk4_rollout(coarse_jump):
    traj = coarse_jump.trajectory
    est = rollout_errors(traj)
    assert est.position.max() > 5e-3  # coarse: the estimate has something to find
    for i, k in enumerate(est.knot):
        pe, je = reference_miss(traj, k)
        assert est.position[i] == pytest.approx(pe, rel=0.02, abs=2e-6), k
        assert est.joint_velocity[i] == pytest.approx(je, rel=0.02, abs=2e-4), k


def test_quadrature_estimate_ranks_intervals_like_the_rollout(coarse_jump):
    tol = Tolerance()
    a = rollout_errors(coarse_jump.trajectory).ratio(tol)
    b = quadrature_errors(coarse_jump.trajectory).ratio(tol)
    assert np.argmax(a) == np.argmax(b)
    rank = np.corrcoef(np.argsort(np.argsort(a)), np.argsort(np.argsort(b)))[0, 1]  # Spearman's
    assert rank >= 0.8  # the README's claim: the cheaper estimate ranks the intervals alike (not: its scale)


def test_coarse_task_refines_to_the_tolerance(coarse_jump):
    """The same coarse task with refinement: split rounds until every interval is within the default tolerance."""
    task = dataclasses.replace(coarse_jump.task, accuracy=Tolerance())
    res = plan(task, progress=False)
    rounds = res.report["refinement"]
    assert coarse_jump.report["status"] == "inaccurate" and rounds[0]["max_error_ratio"] > 1
    assert len(rounds) >= 2 and rounds[-1]["max_error_ratio"] <= 1.0 and rounds[-1]["knots"] > rounds[0]["knots"]
    assert res.report["status"] == "Solve_Succeeded" and res.accurate
    assert res.report["iterations"] == sum(r["iterations"] for r in rounds)
    assert res.report["solve_time_s"] == pytest.approx(sum(r["solve_time_s"] for r in rounds))
    # the final plan's own rollout (an independent recomputation) meets the tolerance everywhere
    e = rollout_errors(res.trajectory).worst()
    tol = Tolerance()
    assert e["position_m"] <= tol.position and e["linear_velocity_m_s"] <= tol.velocity
    assert e["joint_velocity_rad_s"] <= tol.joint_velocity
    assert res.report["checks"]["rollout_position_error_max_m"] == pytest.approx(e["position_m"])


def test_unmet_tolerance_ends_inaccurate_with_exit_1(tmp_path):
    text = (ROOT / "tasks" / "jump_forward.toml").read_text().replace(
        'contacts = ["1111", "0000", "1111"]', 'contacts = ["1111", "0000", "1111"]\nnodes = [4, 3, 4]'
    ) + "\n[accuracy]\nmax_rounds = 0\n"
    path = tmp_path / "coarse.toml"
    path.write_text(text)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "pdircol.cli", "plan", str(path), "--out", str(out), "-q"],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    line = proc.stdout.strip().splitlines()[-1]
    assert line.startswith("inaccurate:") and "rollout" in line and "over the tolerance" in line
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "inaccurate" and rep["converged"] and rep["accurate"] is False
    assert rep["solver_status"] == "Solve_Succeeded" and len(rep["refinement"]) == 1
    assert rep["checks"]["rollout_position_error_max_m"] > rep["accuracy"]["position_m"]
    assert (out / "trajectory.npz").is_file()
