"""The accuracy loop of a plan (paper section IV, made accurate by construction): solve, measure every interval's
local error against the true constrained dynamics (:mod:`pdircol.accuracy`), split the intervals over the
tolerance (:func:`pdircol.ocp.mesh.refine`) and re-solve from the previous solution, until accurate, out of rounds
or out of time. On terrain the same rounds re-take the footholds' tangent planes on uneven ground where the feet
landed (:func:`pdircol.ocp.footholds.relinearized`), and on any ground, once a plan puts a part of the body (a
leg, the trunk: :mod:`pdircol.model.collision`) into the terrain, the rows that keep that part above it
(:class:`pdircol.ocp.constraints.BodyClearance`)."""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import numpy as np

from .accuracy import IntervalErrors, body_penetration, rollout_errors, terrain_penetration
from .model.collision import closest, parts_named
from .model.robot import Robot
from .ocp.budget import mesh_too_large
from .ocp.footholds import RELINEARIZE_TOLERANCE, relinearized
from .ocp.mesh import refine
from .ocp.task import Task
from .ocp.transcription import Transcription
from .solvers.ipopt import solve
from .trajectory import Trajectory

# A refinement round starts from a point that is off by the previous mesh's error; a barrier of 1e-4 lets IPOPT
# take full steps away from the bounds again. Measured over the 24 minimal tasks and the 17 shipped ones (total
# solve time of all rounds): mean 2.45 s, worst 9.4 s; with the planner's WARM_START_OPTIONS mean 2.92 s, worst
# 9.9 s; with IPOPT's defaults (bound push 1e-2) the plan drifts from the previous round and needs more rounds.
# Pushes of 1e-3 / 1e-5 (stop 30, 34 shipped and 26 minimal tasks): 2534 -> 3689 / 2542 iterations.
# The adaptive barrier never falls back to its monotone mode in a refinement round: there it had held mu at 1e-4.1
# for 130 iterations of steps cut to 1e-3..1e-2 by the fraction to the boundary (trot_up_stairs' round 1: 141
# iterations for a start 0.38 from feasible). Measured (stop 30, one start each, all accurate either way): the 34
# shipped and 26 minimal tasks 2534 -> 2274 iterations, 183 -> 150 s (fewer on 11, more on 2: pace 35 -> 36,
# trot_up_ramp 44 -> 45; trot_up_stairs 226 -> 120, walk_up_stairs 149 -> 114, hop_down_from_box 145 -> 71); the 80
# user tasks 4397 -> 4192 (fewer on 19, more on 7, at most +7: the leap 686 -> 693). Since stop 31 every solve runs
# so (solvers.ipopt.DEFAULT_OPTIONS).
REFINE_START_OPTIONS = {"mu_init": 1e-4, "bound_push": 1e-4, "bound_frac": 1e-4, "bound_mult_init_method": "mu-based"}


# A re-plan (a warm start on the previous plan's phases that does not solve the new task: its goal, start or limits
# moved) first splits the intervals whose error in the warm start is above this fraction of the tolerance. The new
# plan moves them, and those that end past the tolerance would cost a refinement round: jump_forward's goal moved by
# 2 cm was solved in 9 iterations on the old mesh, then an interval that had been at 0.94 of the tolerance ended at
# 1.32, and a second round (3 iterations, one more build and check) split it. Measured (stop 32) on the 14 flat
# shipped tasks with an x goal, moved by 1 and 2 cm, re-planned from their plans in memory: 185 iterations in all
# without, 182 with 0.5 (24 of 28 re-plans in <= 10 iterations, 22 without), 180 with 0.8 (23).
REPLAN_SPLIT_MARGIN = 0.5


def split_near_tolerance(tr: Transcription, y0: np.ndarray, margin: float = REPLAN_SPLIT_MARGIN,
                         errors: IntervalErrors | None = None) -> tuple[Transcription, np.ndarray, int]:  # fmt: skip
    """The re-plan's first mesh: ``tr`` with the intervals whose error at ``y0`` is above ``margin`` of the task's
    tolerance split (:func:`pdircol.ocp.mesh.refine`), the start moved onto it, and how many were split (0: ``tr``
    and ``y0`` unchanged, also when the split mesh would be over the size budget). ``errors``: the rollout errors
    at ``y0`` if known (a plan's own, when ``y0`` is its solution on its mesh; else they are measured)."""
    traj = Trajectory.from_solution(tr, y0)
    ratio = interval_ratios(tr.task, traj, rollout_errors(traj) if errors is None else errors) / margin
    n = int(np.sum(ratio > 1.0))
    if n == 0:
        return tr, y0, 0
    mesh, y = refine(tr.mesh, tr.layout, y0, tr.state_rates(y0), ratio, tr.task.uniform_dt)
    if mesh_too_large(mesh, tr.layout.nx, tr.layout.nu) is not None:
        return tr, y0, 0
    return tr.with_mesh(mesh), y, n


def interval_ratios(task: Task, traj: Trajectory, errors: IntervalErrors) -> np.ndarray:
    """Per interval, the error over its tolerance (<= 1: accurate): the rollout errors and how deep a foot (on
    terrain; tolerance ``2 limits.penetration_tolerance``, 0.2 mm) or a guarded body part (``penetration_tolerance``,
    the report's ``body_clearance_min_m`` check; at 0.2 mm A1's bound ended 0.17 mm into the ground at a 250 Hz
    sample) cuts into the terrain between the collocation points."""
    ratio = errors.ratio(task.accuracy)
    if not task.terrain.flat:
        ratio = np.maximum(ratio, terrain_penetration(traj) / (2 * task.penetration_tolerance))
    if task.guarded_parts:
        parts = parts_named(traj.robot, task.guarded_parts)
        ratio = np.maximum(ratio, body_penetration(traj, parts) / task.penetration_tolerance)
    return ratio


def _round_record(i, tr, res, errors, ratio, split) -> dict:
    worst = errors.worst() if errors is not None else None
    return {
        "round": i, "knots": tr.mesh.n_instants, "knots_per_phase": list(tr.mesh.knots),
        "intervals": tr.layout.n_intervals, "split": split, "status": res.status, "iterations": res.iterations,
        "termination": res.termination, "solve_time_s": res.solve_time_s,
        "build_time_s": res.build_time_s, "max_error": worst, "max_error_ratio": float(ratio.max(initial=0.0)),
        "intervals_over_tolerance": int(np.sum(ratio > 1.0)),
    }  # fmt: skip


def _round_line(rec) -> str:
    e = rec["max_error"]
    split = (f", {rec['split']} intervals split" if rec["round"] else
             f", {rec['split']} intervals of the warm start split first (near the tolerance)" if rec["split"] else "")
    return (f"pdircol: round {rec['round']}: {rec['knots']} knots{split}; {rec['status']}, {rec['iterations']} "
            f"iterations, {rec['solve_time_s']:.2f} s; worst interval {e['position_m'] * 1e3:.2f} mm / "
            f"{e['linear_velocity_m_s']:.3f} m/s / {e['joint_velocity_rad_s']:.2f} rad/s "
            f"({rec['intervals_over_tolerance']} over tolerance)")  # fmt: skip


def solve_accurately(task: Task, robot: Robot, tr: Transcription, y0, options: dict, first_options: dict,
                     progress: bool = True, build_start: float | None = None,
                     multipliers: dict | None = None, deadline: float = math.inf, presplit: int = 0):  # fmt: skip
    """Solve, measure every interval's error, refine and re-solve (warm) until accurate, out of rounds or past the
    ``deadline`` (a ``time.perf_counter()`` value: each solve gets IPOPT's ``max_wall_time`` up to it).

    Returns ``(transcription, result, errors, rounds)`` of the plan to keep: the last round, or the round before it
    when a refinement round did not converge (its record says so). ``result`` carries the totals of all rounds.
    ``errors`` is None when the first solve was interrupted (nothing measured: the best iterate is kept as it is).
    ``presplit``: how many intervals :func:`split_near_tolerance` split before the first solve (its round record).
    """
    tol = task.accuracy

    def until_deadline(opts):
        left = deadline - time.perf_counter()
        return opts | {"max_wall_time": max(left, 1e-3)} if math.isfinite(left) else opts

    res = solve(tr, y0=y0, options=until_deadline(first_options), progress=progress, build_start=build_start,
                multipliers=multipliers)  # fmt: skip
    rounds, spent = [], []  # spent: the SolveResult of every round, kept or not
    split = presplit
    while True:
        spent.append(res)
        if res.interrupted is not None:  # stop at once: no rollout of an iterate nobody asked for (Ctrl-C <= 1 s)
            rec = _round_record(len(rounds), tr, res, None, np.zeros(0), split)
            rounds.append(rec | {"max_error": None, "max_error_ratio": None, "intervals_over_tolerance": None})
            errors = None
            break
        traj = Trajectory.from_solution(tr, res.y)
        errors = rollout_errors(traj)
        ratio = interval_ratios(tr.task, traj, errors)
        footholds, off = (relinearized(task.terrain, tr.task.footholds, tr.layout, robot, tr.split(res.y)[0])
                          if res.converged and task.terrain.elevation is not None else (None, 0.0))  # fmt: skip
        relinearize = off > RELINEARIZE_TOLERANCE
        parts = traj.body_clearance(traj.sample()["q"]) if res.converged else {}
        struck = sorted(n for n, c in parts.items() if c < -task.penetration_tolerance
                        and n not in tr.task.guarded_parts)  # fmt: skip
        guard = bool(struck)
        nearest, clearance = closest(parts)
        rounds.append(_round_record(len(rounds), tr, res, errors, ratio, split)
                      | ({"foothold_off_surface_m": off} if task.terrain.elevation is not None else {})
                      | ({"body_clearance_min_m": clearance, "body_clearance_part": nearest}
                         if nearest is not None else {}))  # fmt: skip
        if progress:
            print(_round_line(rounds[-1]), file=sys.stderr, flush=True)
        accurate = ratio.max(initial=0.0) <= 1.0
        if not res.converged or (accurate and not relinearize and not guard) or len(rounds) > tol.max_rounds:
            break
        if time.perf_counter() >= deadline:
            if progress:
                print("pdircol: out of time (solver.max_time, --max-time): no more refinement rounds", file=sys.stderr,
                      flush=True)  # fmt: skip
            break
        t_build = time.perf_counter()
        if accurate:  # only the footholds' planes move (uneven ground) or body parts get rows: the same mesh
            mesh, y_next = tr.mesh, res.y
        else:
            mesh, y_next = refine(tr.mesh, tr.layout, res.y, tr.state_rates(res.y), ratio, task.uniform_dt)
        too_large = mesh_too_large(mesh, tr.layout.nx, tr.layout.nu)
        if too_large is not None:
            if progress:
                print(f"pdircol: no more refinement rounds: the next mesh would have {too_large}", file=sys.stderr,
                      flush=True)  # fmt: skip
            break
        split = int(np.sum(ratio > 1.0))
        changes = (({"footholds": footholds} if relinearize else {})
                   | ({"guarded_parts": tuple(tr.task.guarded_parts) + tuple(struck)} if guard else {}))
        tr_next = tr.with_task(mesh, **changes) if changes else tr.with_mesh(mesh)
        if progress and relinearize:
            print(f"pdircol: a landing foot is {off * 1e3:.2f} mm off the uneven ground: its tangent plane is "
                  "re-taken where it landed", file=sys.stderr, flush=True)  # fmt: skip
        if progress and guard:
            depth = -min(parts[n] for n in struck) * 1e3
            print(f"pdircol: {', '.join(struck)} {'cut' if len(struck) > 1 else 'cuts'} into the terrain (up to "
                  f"{depth:.1f} mm): kept above it from now on", file=sys.stderr, flush=True)  # fmt: skip
        res_next = solve(tr_next, y0=y_next, options=until_deadline(REFINE_START_OPTIONS | options),
                         progress=progress, build_start=t_build)  # fmt: skip
        if res_next.interrupted is not None:
            spent.append(res_next)
            res = dataclasses.replace(res, interrupted=res_next.interrupted)
            break
        if not res_next.converged:  # keep the converged (if inaccurate) plan of the round before
            spent.append(res_next)
            rec = _round_record(len(rounds), tr_next, res_next, errors, ratio, split)
            rec.update(max_error=None, max_error_ratio=None, intervals_over_tolerance=None, kept=False)
            rounds.append(rec)
            if progress:
                print(f"pdircol: round {rec['round']}: {res_next.status} after {res_next.iterations} iterations; "
                      f"keeping round {rec['round'] - 1}", file=sys.stderr, flush=True)  # fmt: skip
            break
        tr, res = tr_next, res_next
    timing = dict(res.timing, evaluation_s=sum(r.timing.get("evaluation_s", 0.0) for r in spent))
    total = dataclasses.replace(res, iterations=sum(r.iterations for r in spent),
                                solve_time_s=sum(r.solve_time_s for r in spent),
                                build_time_s=sum(r.build_time_s for r in spent), timing=timing)  # fmt: skip
    return tr, total, errors, rounds
