"""Plan a task end to end: build the NLP, solve it, refine the mesh until the plan is accurate, check the motion,
write report.json and the trajectory files.

Accuracy by construction (:mod:`pdircol.accuracy`, :mod:`pdircol.ocp.mesh`): after every solve the local error of each
interval is measured by integrating the true constrained dynamics with the plan's torques; the intervals over the
task's tolerance are split, the solution is carried over as the warm start and the NLP is solved again, until every
interval is within tolerance or ``accuracy.max_rounds`` refinement rounds are spent. A plan that still misses the
tolerance ends with status ``inaccurate`` (exit code 1).
"""

from __future__ import annotations

import dataclasses
import math
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import interrupts
from .accuracy import IntervalErrors, rollout_errors
from .errors import TaskError
from .model.coordinates import base_rpy, from_pinocchio
from .model.robot import Robot, load_robot
from .ocp.defaults import limits_used, resolve
from .ocp.diagnosis import violations
from .ocp.footholds import footholds_from_report, footholds_report, relinearized, start_pose
from .ocp.mesh import Mesh
from .ocp.task import Task
from .ocp.transcription import Transcription
from .refinement import interval_ratios, solve_accurately, split_near_tolerance
from .rundir import (
    REPORT,
    clear_derived,
    failed_dir,
    holds_good_plan,
    interrupted_dir,
    locked,
    new_save_id,
    one_save,
    plan_file,
    read_plan,
    read_report,
    write_json,
)
from .solvers.ipopt import DEFAULT_OPTIONS, SolveResult, feasible_point
from .trajectory import Trajectory

# Start near the solution: a small barrier parameter, the start kept (almost) where it is, and bound multipliers
# mu / slack instead of 1 (which would need large constraint multipliers to balance). Measured on jump_forward
# from its own trajectory.npz: 1 iteration (95 with monotone mu, 399 with IPOPT's defaults; cold: 43).
WARM_START_OPTIONS = {"mu_init": 1e-8, "bound_push": 1e-9, "bound_frac": 1e-9, "bound_mult_init_method": "mu-based"}
# Wall-clock limit of a plan, all refinement rounds together ([solver] max_time, --max-time): the slowest shipped task
# takes 40 s, the paper's trot took 535 s with SNOPT; an unreachable goal fails on the iteration limit in ~20 s.
DEFAULT_MAX_TIME_S = 600.0
INACCURATE = "inaccurate"


@dataclass
class Plan:
    """A solved task: the effective task (defaults filled in), the robot, the NLP of the final mesh, the solver's
    result (iterations and times are totals over all refinement rounds), the trajectory, the per-interval errors
    and the report (what ``report.json`` holds)."""

    task: Task
    robot: Robot
    transcription: Transcription  # of the final mesh
    solve: SolveResult
    trajectory: Trajectory
    report: dict
    errors: IntervalErrors | None = None  # local error of every interval of the final plan
    rounds: list | None = None  # report.json "refinement"
    dense: dict | None = field(default=None, repr=False)  # the trajectory's 250 Hz samples (Trajectory.sample)
    saved_to: Path | None = None  # where plan(out=...) wrote it: out, or beside it (interrupted_dir, failed_dir)

    @property
    def status(self) -> str:
        """IPOPT's status (``Solve_Succeeded``, ...), or ``inaccurate`` when converged but over the tolerance."""
        return self.report["status"]

    @property
    def converged(self) -> bool:
        return bool(self.report["converged"])

    @property
    def accurate(self) -> bool:
        return bool(self.report.get("accurate"))

    @property
    def ok(self) -> bool:
        """Converged and accurate: what ``pdircol plan`` exits 0 for."""
        return self.converged and self.accurate

    @property
    def interrupted(self) -> int | None:
        """The signal (SIGINT, SIGTERM) that stopped the solve, or None."""
        return self.solve.interrupted

    @property
    def mesh(self) -> Mesh:
        return self.transcription.mesh

    def save(self, out) -> Path:
        """Write ``report.json``, ``trajectory.npz`` and ``trajectory.csv`` into the directory ``out``."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        sid = new_save_id()  # the report and the plan of this save name each other
        with one_save():  # all three or none (a failed write leaves the directory as it was)
            self.trajectory.save(out, self.dense, robot_spec=self.task.robot, mesh=self.mesh, save_id=sid)
            write_json(out / REPORT, self.report | {"save_id": sid})
        clear_derived(out)  # an older plan's track, plots and video no longer match
        return out


def build(task: Task, mesh: Mesh | None = None, constraints=(), costs=()) -> tuple[Robot, Transcription]:
    """Load the robot, derive the task's open options from it and build the NLP (on ``mesh`` if given)."""
    robot = task_robot(task)
    return robot, Transcription(resolve(with_feet(task, robot), robot), robot, mesh, constraints, costs)


def task_robot(task: Task) -> Robot:
    """The task's robot (:func:`pdircol.model.robot.load_robot`), its feet the model's when the task names none."""
    return load_robot(task.robot, task.feet or None, standing=task.standing, torque_limit=task.torque)


def same_robot(done: Task, task: Task) -> bool:
    """Whether ``task`` loads the robot a plan of ``done`` was made with (the same model, standing pose and torque
    limits, and the same feet or none named): a re-plan from that :class:`Plan` in memory then takes its robot
    instead of loading the model again (50 ms of HyQ's 170 ms for a re-plan that needs no iteration)."""
    return (task.robot == done.robot and task.standing == done.standing and task.torque == done.torque
            and (not task.feet or list(task.feet) == list(done.feet)))  # fmt: skip


def with_feet(task: Task, robot: Robot) -> Task:
    """``task`` with the robot's feet when the task left them out (the contact strings have four characters)."""
    if not task.feet:
        task = dataclasses.replace(task, feet=list(robot.feet))
    return task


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


def start_from(task: Task, robot: Robot, start) -> tuple[Mesh | None, np.ndarray, bool]:
    """Initial guess from a previous plan of the same robot: a :class:`Plan` (in memory) or its ``trajectory.npz``.
    Returns ``(mesh, y, replan)``; ``replan``: the start is a plan of the task's contact sequence on its own mesh
    (a re-plan: zero multipliers, the first split of :func:`pdircol.refinement.split_near_tolerance`).

    A :class:`Plan` of the same contact sequence gives its own mesh and solution vector exactly.

    With the same phases, the plan's own mesh (knots per phase, and the step bounds if the file has them) and its
    knots exactly, so a re-solve of the same task starts at its solution. Otherwise the old knots are resampled in
    time onto the task's first mesh (per phase, so switching knots stay switching knots).
    """
    task = resolve(task, robot)
    if isinstance(start, Plan):
        if start.robot.nq == robot.nq and list(start.task.contacts) == list(task.contacts):
            y = start.solve.y.copy()
            _follow_start(y[: sum(start.mesh.knots) * (2 * robot.nv + robot.nu)], task, robot, start.task.terrain)
            return start.mesh, y, True
        # another contact sequence: a guess
        z = {"t": start.trajectory.t, "q": start.trajectory.q, "v": start.trajectory.v, "tau": start.trajectory.tau,
             "phase": start.trajectory.phase}  # fmt: skip
        path, files, terrain = "the given plan", (), start.task.terrain
    else:
        f = read_plan(start)
        path, terrain = f.path, f.terrain
        z = dict(f.knots)
        if f.mesh_dt is not None:
            z["mesh_dt_lo"], z["mesh_dt_hi"] = f.mesh_dt
        if f.mesh_swing_knots is not None:
            z["mesh_swing_knots"] = f.mesh_swing_knots
        files = tuple(z)
    t_old, q_old, v_old, tau_old, ph_old = z["t"], z["q"], z["v"], z["tau"], np.asarray(z["phase"]).astype(int)
    if q_old.shape[1] != robot.nq:
        raise ValueError(f"warm start {path} is for a robot with nq={q_old.shape[1]}, not {robot.nq}")
    s_old = np.array([from_pinocchio(q) for q in q_old])
    n_old = int(ph_old.max()) + 1
    if n_old == task.n_phases:
        knots = tuple(int(np.sum(ph_old == p)) for p in range(n_old))
        dt = np.concatenate([np.diff(t_old[ph_old == p]) for p in range(n_old)])
        if "mesh_dt_lo" in files and len(z["mesh_dt_lo"]) == len(dt):
            lo, hi = np.array(z["mesh_dt_lo"], dtype=float), np.array(z["mesh_dt_hi"], dtype=float)
        else:
            first = Mesh.from_task(dataclasses.replace(task, knots=list(knots)))
            lo, hi = first.dt_lo, first.dt_hi
        swing = None  # the plan's swing-height knots if it has them and they fit
        if "mesh_swing_knots" in files and len(z["mesh_swing_knots"]) == n_old:
            swing = tuple(int(i) for i in z["mesh_swing_knots"])
            swing = swing if all(0 <= i < k for i, k in zip(swing, knots, strict=True)) else None
        mesh = Mesh(knots, np.minimum(lo, dt), np.maximum(hi, dt), swing)
        y = np.concatenate([np.concatenate([s_old, v_old, tau_old], axis=1).ravel(), dt])
        # keep the unwrapped yaw continuous (from_pinocchio wraps into (-pi, pi])
        S = y[: len(t_old) * (2 * robot.nv + robot.nu)].reshape(len(t_old), -1)
        S[:, 5] = np.unwrap(S[:, 5])
        _follow_start(S.ravel(), task, robot, terrain)
        replan = "contact" in z and all(  # a file's knots carry their contact masks
            list(np.asarray(z["contact"][np.argmax(ph_old == p)], dtype=bool)) == list(m)
            for p, m in enumerate(task.contacts))  # fmt: skip
        return mesh, y, replan
    tr = Transcription(task, robot)
    y = tr.initial_guess()
    S, V, U, DT = tr.split(y.copy())
    for p, ks in enumerate(tr.layout.phase_knots):
        sel = np.arange(len(t_old))
        t0, t1 = t_old[0] + (t_old[-1] - t_old[0]) * np.array([p, p + 1]) / task.n_phases
        tt = np.linspace(t0, t1, len(ks))
        for k, tk in zip(ks, tt, strict=True):
            i = int(np.clip(np.searchsorted(t_old[sel], tk), 1, len(sel) - 1))
            a, b = sel[i - 1], sel[i]
            w = 0.0 if t_old[b] == t_old[a] else (tk - t_old[a]) / (t_old[b] - t_old[a])
            S[k] = (1 - w) * s_old[a] + w * s_old[b]
            V[k] = (1 - w) * v_old[a] + w * v_old[b]
            U[k] = (1 - w) * tau_old[a] + w * tau_old[b]
        DT[tr.layout.phase_intervals[p]] = max(t1 - t0, 1e-3) / max(len(ks) - 1, 1)
    y = np.concatenate([np.concatenate([S, V, U], axis=1).ravel(), DT])
    return None, np.clip(y, tr.lb, tr.ub), False


def make_report(task: Task, res: SolveResult, traj: Trajectory, checks: dict, extra: dict | None = None) -> dict:
    r = traj.robot
    qf = traj.q[-1]
    rpy = base_rpy(qf)
    p0 = r.foot_positions(traj.q[0])
    pf = r.foot_positions(qf)
    report = {
        "task": task.name,
        "status": res.status,
        "solver_status": res.status,
        "termination": res.termination,
        "converged": res.converged,
        "accurate": None,
        "iterations": res.iterations,
        "solve_time_s": res.solve_time_s,
        "build_time_s": res.build_time_s,
        "objective": res.objective,
        "n_variables": res.n_variables,
        "n_constraints": res.n_constraints,
        "constraint_violation": res.constraint_violation,
        "motion_time_s": traj.duration,
        "phase_durations_s": traj.phase_durations(),
        "contacts": contact_strings(task.contacts),
        "nodes": int(len(traj.t) - (len(task.contacts) - 1)),
        "knots_per_phase": [int(np.sum(traj.phase == p)) for p in range(len(task.contacts))],
        "final_base": {"xyz": qf[:3].tolist(), "rpy_deg": [math.degrees(a) for a in rpy]},
        "feet_displacement_m": {f: (pf[j] - p0[j]).tolist() for j, f in enumerate(r.feet)},
        "max_base_speed_m_s": float(np.max(np.linalg.norm(traj.v[:, :3], axis=1))),
        "checks": checks,
        "timing": res.timing,
    }
    report.update(extra or {})
    return report


def plan(task: Task, out: str | Path | None = None, warm_start: Plan | str | Path | None = None,
         options: dict | None = None, progress: bool = True, constraints=(), costs=(), force: bool = False,
         max_time: float | None = None) -> Plan:  # fmt: skip
    """Solve ``task`` to its accuracy tolerance (refining the mesh as needed) and return the :class:`Plan`; with
    ``out`` also write ``report.json``, ``trajectory.npz`` and ``trajectory.csv`` there. A plan that is not
    converged and accurate never replaces one that is (unless ``force``): it goes beside ``out``
    (:func:`pdircol.rundir.failed_dir`); an interrupted solve's best iterate always goes to
    :func:`pdircol.rundir.interrupted_dir`.

    ``warm_start``: a previous :class:`Plan` or the path of its ``trajectory.npz``.
    ``options``: IPOPT options over the task's ``[solver]``. ``max_time``: seconds for all rounds together (default
    the task's ``solver.max_time``, else :data:`DEFAULT_MAX_TIME_S`); past it the solve stops with IPOPT's
    ``Maximum_WallTime_Exceeded`` or, between rounds, the plan stays as refined so far.
    ``progress``: IPOPT's iterations and one line per refinement round on stderr. ``constraints`` / ``costs``: a
    user's constraint sets and cost terms (:mod:`pdircol.ocp.custom`, or subclasses of
    :class:`~pdircol.ocp.constraints.ConstraintSet` and :class:`~pdircol.ocp.costs.CostTerm`), added to the task's
    on every mesh.
    """
    start = warm_start
    if start is None and task.guess.get("trajectory"):  # the task file's [guess] trajectory
        start = task.guess["trajectory"]
        if not Path(start).exists():
            raise TaskError("guess.trajectory", f"no plan at '{start}'; run 'pdircol plan' for it first")
        start = str(plan_file(start))
    t0 = time.perf_counter()
    robot = start.robot if isinstance(start, Plan) and same_robot(start.task, task) else task_robot(task)
    if progress:
        for line in robot.assumptions:
            print(f"pdircol: note: {line}", file=sys.stderr)
    task = resolve(with_feet(task, robot), robot)
    mesh, y0, replan = start_from(task, robot, start) if start is not None else (None, None, False)
    tr = Transcription(task, robot, mesh, constraints, costs)
    if y0 is not None and task.terrain.elevation is not None:
        tr = tr.with_task(footholds=_warm_footholds(tr, start, y0))
    task = tr.task  # with the footholds on terrain
    if progress:
        for line in tr.bounds.notes:
            print(f"pdircol: note: {line}", file=sys.stderr)
    opts = solver_options(task, options)
    first = WARM_START_OPTIONS | opts if start is not None else opts
    presplit, tol = 0, float(opts.get("constr_viol_tol", DEFAULT_OPTIONS["constr_viol_tol"]))
    if replan and feasible_point(tr, y0, tol) is None:  # the goal, the start or a limit moved
        own = (isinstance(start, Plan) and tr.mesh is start.mesh and robot is start.robot
               and np.array_equal(y0, start.solve.y))  # its knots unmoved: the rollout errors are the plan's own
        tr, y0, presplit = split_near_tolerance(tr, y0, errors=start.errors if own else None)
    # a Plan of the same problem size on the same mesh: its IPOPT multipliers too (the re-plan case)
    m = tr.constraint_structure().m
    same = isinstance(start, Plan) and tr.mesh is start.mesh and start.solve.n_constraints == m
    mult = start.solve.multipliers if same else None
    if mult is None and replan:
        mult = zero_cost_multipliers(tr)
    limit = max_time if max_time is not None else float(task.solver.get("max_time", DEFAULT_MAX_TIME_S))
    tr, res, errors, rounds = solve_accurately(task, robot, tr, y0, opts, first, progress, build_start=t0,
                                               multipliers=mult, deadline=t0 + limit, presplit=presplit)  # fmt: skip
    task = tr.task  # the last round's: footholds re-taken on uneven ground, legs guarded (pdircol.refinement)
    traj = Trajectory.from_solution(tr, res.y)
    dense = traj.sample()
    if errors is None:  # an interrupted first solve: its iterate is kept as it is, unchecked (it is not a plan to
        checks = {"interrupted": True} | dict.fromkeys(ROLLOUT_CHECKS)  # use; the checks took 0.2 s of the exit)
        accurate = False
    else:
        checks = verify_trajectory(traj, task.friction, dense, errors)
        accurate = bool(interval_ratios(task, traj, errors).max(initial=0.0) <= 1.0)
    extra = {"robot": task.robot, "warm_start": None if isinstance(start, Plan) or start is None else str(start),
             "friction": task.friction, "final_joints": task.final_joints, "refinement": rounds,
             "accuracy": task.accuracy.as_dict(),
             "limits_used": limits_used(task, robot),
             "assumptions": list(robot.assumptions) + tr.bounds.notes}  # fmt: skip
    if not task.terrain.flat:
        extra["terrain"] = task.terrain.as_dict()
        extra["footholds"] = footholds_report(task, robot.feet)
    report = make_report(task, res, traj, checks, extra)
    report["accurate"] = accurate if res.converged else False
    if not res.converged:  # what IPOPT left violated, and where (the CLI prints the worst)
        report["violations"] = violations(tr, res.y)
    if res.converged and not accurate:
        report["status"] = INACCURATE
    result = Plan(task, robot, tr, res, traj, report, errors, rounds, dense)
    if res.interrupted is not None:
        report["interrupted"] = signal.Signals(res.interrupted).name
    if interrupts.pending is not None and res.interrupted is None:  # a Ctrl-C after the last solve, its
        raise KeyboardInterrupt  # KeyboardInterrupt lost (pdircol.interrupts): nothing is written
    if out is not None:
        with locked(out):  # another plan saved into out at the same time waits (the check and the write are one)
            if res.interrupted is not None:  # never replaces what is in out: its best iterate goes beside it
                target = interrupted_dir(out)
            elif not result.ok and not force and holds_good_plan(out):
                target = failed_dir(out)
            else:
                target = Path(out)
            result.saved_to = result.save(target)
    return result


def zero_cost_multipliers(tr: Transcription) -> dict | None:
    """Zero multipliers for a warm start from the previous plan of the task's contact sequence (from its file, or in
    memory on another mesh) when the task has no cost; None with a cost. A zero-cost problem's multipliers are zero
    at each of its solutions (:func:`pdircol.solvers.ipopt.kkt_point_of_zero_cost`), and such a start is a solution
    of this task or of one near it (goal, start or limits moved): what a plan in memory carries after its feasible
    stop.

    Measured: IPOPT's own multipliers at a plan of a zero-cost task are of the order of its last barrier (largest
    1.4e-6 on jump_forward); started without any, at ``mu / slack``, the bound multipliers left anymal_jump re-solved
    from its own trajectory.npz 4e-4 dual infeasible, and IPOPT took 18 iterations to Solved_To_Acceptable_Level.
    Until stop 32 only a start that met every constraint got them: jump_forward re-planned from its trajectory.npz
    to a goal moved by 1 / 2 / 5 cm took 23 / 24 / 25 iterations, against 9 / 12 / 13 from the plan in memory."""
    if tr.cost_terms:
        return None
    return {"g": np.zeros(tr.constraint_structure().m), "x_L": np.zeros(tr.n), "x_U": np.zeros(tr.n)}


def contact_strings(contacts) -> list[str]:
    """Contact masks as report.json writes them (``"1001"``: feet in the model's order, 1 in contact)."""
    return ["".join("1" if b else "0" for b in m) for m in contacts]


def _warm_footholds(tr: Transcription, start, y0) -> dict:
    """On uneven ground, the footholds of a warm start: the previous plan's own (the tangent planes its refinement
    rounds re-took) when it has the same contacts and terrain, else the planes where its feet land."""
    task = tr.task
    if isinstance(start, Plan):
        same = start.task.terrain.as_dict() == task.terrain.as_dict()
        own = start.task.footholds if same and list(start.task.contacts) == list(task.contacts) else None
    else:
        rep = read_report(Path(start).parent) or {}
        same = rep.get("terrain") == task.terrain.as_dict() and rep.get("contacts") == contact_strings(task.contacts)
        own = footholds_from_report(rep["footholds"], tr.robot.feet) if same and rep.get("footholds") else None
    if own is not None and set(own) == set(task.footholds):
        return own
    return relinearized(task.terrain, task.footholds, tr.layout, tr.robot, tr.split(y0)[0], tolerance=0.0)[0]


def _follow_start(W, task: Task, robot: Robot, old_terrain) -> None:
    """Move a previous plan's knots ``W`` (flattened ``[s, v, tau]`` rows, in place) rigidly in the plane with its
    start: on flat ground without terrain the dynamics, contacts and constraints are invariant to a horizontal
    translation and a turn about z (base velocities are in the base frame), so the moved plan is a plan from the
    new start, exactly (the re-plan case of a shifted start). Nothing moves when the plan or the task has terrain,
    or when the starts agree."""
    if not (task.terrain.flat and old_terrain.flat):
        return
    nw = 2 * robot.nv + robot.nu
    S = W.reshape(-1, nw)
    new = start_pose(task, robot)
    d_yaw = new[5] - S[0, 5]
    if np.array_equal(S[0, :2], new[:2]) and d_yaw == 0.0:
        return
    c, s = math.cos(d_yaw), math.sin(d_yaw)
    rel = S[:, :2] - S[0, :2]
    S[:, 0] = new[0] + c * rel[:, 0] - s * rel[:, 1]
    S[:, 1] = new[1] + s * rel[:, 0] + c * rel[:, 1]
    S[:, 5] += d_yaw


def verify_trajectory(traj: Trajectory, mu: float, dense: dict | None = None,
                      errors: IntervalErrors | None = None) -> dict:  # fmt: skip
    """The physical checks of a trajectory (report.json ``checks``): eta, stance drift and speed, friction-cone
    margin, penetration, torques, and the worst interval's rollout error."""
    checks = traj.checks(mu, dense)
    worst = (rollout_errors(traj) if errors is None else errors).worst()
    values = (worst["position_m"], worst["linear_velocity_m_s"], worst["joint_velocity_rad_s"])
    return checks | dict(zip(ROLLOUT_CHECKS, values, strict=True))


ROLLOUT_CHECKS = ("rollout_position_error_max_m", "rollout_velocity_error_max_m_s",
                  "rollout_joint_velocity_error_max_rad_s")  # fmt: skip


def verify(plan: Plan) -> dict:
    """Check a plan again, from its trajectory alone: :func:`verify_trajectory` with the task's friction, plus
    ``accurate`` (every interval's rollout error within the task's tolerance)."""
    errors = rollout_errors(plan.trajectory)
    checks = verify_trajectory(plan.trajectory, plan.task.friction, errors=errors)
    checks["accurate"] = bool(errors.ratio(plan.task.accuracy).max(initial=0.0) <= 1.0)
    return checks
