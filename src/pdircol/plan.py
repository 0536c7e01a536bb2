"""Plan a task end to end: build the NLP, solve it, check the motion, write report.json and trajectory files."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .coordinates import from_pinocchio
from .robot import Robot, load_robot
from .solver import SolveResult, solve
from .task import Task
from .trajectory import Trajectory, write_json
from .transcription import Transcription

# Start near the solution: a small barrier parameter, the start kept (almost) where it is, and bound multipliers
# mu / slack instead of 1 (which would need large constraint multipliers to balance). Measured on jump_forward
# from its own trajectory.npz: 1 iteration (95 with monotone mu, 399 with IPOPT's defaults; cold: 43).
WARM_START_OPTIONS = {"mu_init": 1e-8, "bound_push": 1e-9, "bound_frac": 1e-9, "bound_mult_init_method": "mu-based"}


@dataclass
class PlanResult:
    task: Task
    robot: Robot
    transcription: Transcription
    solve: SolveResult
    trajectory: Trajectory
    report: dict


def build(task: Task) -> tuple[Robot, Transcription]:
    robot = load_robot(task.robot, task.feet, standing=task.standing, torque_limit=task.torque)
    return robot, Transcription(task, robot)


def solver_options(task: Task, overrides: dict | None = None) -> dict:
    """IPOPT options: defaults, then the task's ``[solver]`` table, then ``overrides`` (CLI)."""
    opts = {}
    s = task.solver
    if "tol" in s:
        opts["tol"] = float(s["tol"])
    if "max_iter" in s:
        opts["max_iter"] = int(s["max_iter"])
    if "hessian_approximation" in s:
        opts["hessian_approximation"] = s["hessian_approximation"]
    opts.update(s.get("ipopt", {}))
    opts.update(overrides or {})
    return opts


def warm_start(tr: Transcription, path) -> np.ndarray:
    """Initial guess from a previous ``trajectory.npz`` of the same robot: its knots resampled in time onto
    this problem's knots (per phase, so switching knots stay switching knots)."""
    z = np.load(path)
    t_old, q_old, v_old, tau_old, ph_old = z["t"], z["q"], z["v"], z["tau"], z["phase"].astype(int)
    if q_old.shape[1] != tr.robot.nq:
        raise ValueError(f"warm start '{path}' is for a robot with nq={q_old.shape[1]}, not {tr.robot.nq}")
    y = tr.initial_guess()
    S, V, U, DT = tr.split(y.copy())
    n_old = int(ph_old.max()) + 1
    same_phases = n_old == tr.task.n_phases
    s_old = np.array([from_pinocchio(q) for q in q_old])
    for p, ks in enumerate(tr.phase_knots):
        if same_phases:
            sel = np.flatnonzero(ph_old == p)
            t0, t1 = t_old[sel[0]], t_old[sel[-1]]
        else:
            sel = np.arange(len(t_old))
            t0, t1 = t_old[0] + (t_old[-1] - t_old[0]) * np.array([p, p + 1]) / tr.task.n_phases
        tt = np.linspace(t0, t1, len(ks))
        for k, tk in zip(ks, tt, strict=True):
            i = int(np.clip(np.searchsorted(t_old[sel], tk), 1, len(sel) - 1))
            a, b = sel[i - 1], sel[i]
            w = 0.0 if t_old[b] == t_old[a] else (tk - t_old[a]) / (t_old[b] - t_old[a])
            S[k] = (1 - w) * s_old[a] + w * s_old[b]
            V[k] = (1 - w) * v_old[a] + w * v_old[b]
            U[k] = (1 - w) * tau_old[a] + w * tau_old[b]
        dur = max(t1 - t0, 1e-3)
        DT[tr.phase_intervals[p]] = dur / max(len(ks) - 1, 1)
    y = np.concatenate([np.concatenate([S, V, U], axis=1).ravel(), DT])
    return np.clip(y, tr.lb, tr.ub)


def make_report(task: Task, res: SolveResult, traj: Trajectory, checks: dict, extra: dict | None = None) -> dict:
    r = traj.robot
    qf = traj.q[-1]
    rpy = pin.rpy.matrixToRpy(pin.Quaternion(qf[3:7]).normalized().toRotationMatrix())
    p0 = r.foot_positions(traj.q[0])
    pf = r.foot_positions(qf)
    report = {
        "task": task.name,
        "status": res.status,
        "converged": res.converged,
        "iterations": res.iterations,
        "solve_time_s": res.solve_time_s,
        "build_time_s": res.build_time_s,
        "objective": res.objective,
        "n_variables": res.n_variables,
        "n_constraints": res.n_constraints,
        "constraint_violation": res.constraint_violation,
        "motion_time_s": traj.duration,
        "phase_durations_s": traj.phase_durations(),
        "contacts": ["".join("1" if b else "0" for b in m) for m in task.contacts],
        "nodes": task.n_nodes,
        "knots_per_phase": task.knots,
        "final_base": {"xyz": qf[:3].tolist(), "rpy_deg": [math.degrees(a) for a in rpy]},
        "feet_displacement_m": {f: (pf[j] - p0[j]).tolist() for j, f in enumerate(r.feet)},
        "max_base_speed_m_s": float(np.max(np.linalg.norm(traj.v[:, :3], axis=1))),
        "checks": checks,
        "timing": res.timing,
    }
    report.update(extra or {})
    return report


def plan(task: Task, out: str | Path | None = None, warm: str | None = None, options: dict | None = None,
         progress: bool = True) -> PlanResult:  # fmt: skip
    """Solve ``task`` and, with ``out``, write ``report.json``, ``trajectory.npz`` and ``trajectory.csv``."""
    t0 = time.perf_counter()
    robot, tr = build(task)
    y0 = warm_start(tr, warm) if warm else None
    opts = solver_options(task, options)
    if warm:
        opts = WARM_START_OPTIONS | opts
    res = solve(tr, y0=y0, options=opts, progress=progress, build_start=t0)
    traj = Trajectory.from_solution(tr, res.y)
    dense = traj.sample()
    checks = traj.checks(task.friction, dense)
    roll = traj.rollout_errors()
    checks["rollout_position_error_max_m"] = roll["position_m"]
    checks["rollout_velocity_error_max_m_s"] = roll["linear_velocity_m_s"]
    checks["rollout_joint_velocity_error_max_rad_s"] = roll["joint_velocity_rad_s"]
    report = make_report(task, res, traj, checks, {"robot": task.robot, "warm_start": warm, "friction": task.friction})
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        traj.save(out, dense, robot_spec=task.robot)
        write_json(out / "report.json", report)
    return PlanResult(task, robot, tr, res, traj, report)
