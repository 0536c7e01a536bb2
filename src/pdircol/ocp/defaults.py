"""Task defaults derived from the robot and the contact sequence.

A task file needs only ``[robot]``, ``[phases] contacts``, ``[goal]`` and the physical limits; every option it leaves
out that shapes the motion gets a value from the robot's size and weight, so that the same task means the same
motion on HyQ (87 kg, hips 0.58 m above the feet) and on Go1 (13 kg, 0.25 m). The scales are the leg height ``h``
(hips above the feet when standing, :attr:`Robot.leg_height`), the pendulum time ``T = sqrt(h / g)`` and the
weight ``m g``:

=================== ============================== =========== =========================================================
option              default                        HyQ         why
=================== ============================== =========== =========================================================
phase_duration      [0.5 T, inf]                   0.12 s      a step takes a meaningful time (no 20 ms phases)
flight_duration     [2 sqrt(2 0.03 h / g), inf]    0.12 s      a real flight: the base rises >= 3 % of h ballistically
swing_height        0.08 h                         0.046 m     swing feet are lifted at mid-swing (no scuffing)
touchdown_speed     0.15 sqrt(g h)                 0.36 m/s    landing feet arrive nearly vertically (no sliding)
liftoff_force       1e-4 m g (>= 2 eps / mu)       0.085 N     a foot is unloaded before it lifts (paper VI.A.1)
                                                               (and its tangential force is 0 there)
nodes               stance 4, swing 5, flight 7    (intervals) a start only: mesh refinement adds what accuracy needs
=================== ============================== =========== =========================================================

Every option given in the task overrides its default; ``report.json`` lists the values used (``limits_used``).
``limits.touchdown_speed = inf`` and ``limits.liftoff_force = inf`` switch those constraints off, as
``swing_height = 0`` and ``phase_duration = [0, inf]`` do.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..model.friction import DEFAULT_FRICTION, min_normal_force
from ..model.robot import Robot
from .budget import check_first_mesh
from .prechecks import check_contact_rank, check_final_pose, check_friction_reach, check_planted_feet, check_reach
from .task import Task, check_feasibility

PHASE_DURATION_T = 0.5  # x T
FLIGHT_APEX_H = 0.03  # x h: the ballistic rise of the base in the shortest flight
SWING_HEIGHT_H = 0.08  # x h
TOUCHDOWN_SPEED = 0.15  # x sqrt(g h)
LIFTOFF_FORCE_WEIGHT = 1e-4  # x m g
LIFTOFF_FORCE_CONE = 2.0  # x the smallest normal force of the smoothed cone (friction.min_normal_force)
INTERVALS = {"stance": 4, "swing": 5, "flight": 7}  # first mesh, per phase kind

DERIVED = ("phase_duration", "flight_duration", "swing_height", "touchdown_speed", "liftoff_force", "knots")


def phase_kind(mask) -> str:
    """``stance`` (every foot down), ``flight`` (none) or ``swing`` (some)."""
    return "stance" if all(mask) else "flight" if not any(mask) else "swing"


def derived_values(robot: Robot, contacts, mu: float = DEFAULT_FRICTION) -> dict:
    """The default of every option of :data:`DERIVED` for ``robot``, the contact sequence and the friction
    coefficient ``mu``."""
    h, g = robot.leg_height, robot.gravity
    T = math.sqrt(h / g)
    return {
        "phase_duration": (PHASE_DURATION_T * T, math.inf),
        "flight_duration": (2.0 * math.sqrt(2.0 * FLIGHT_APEX_H * h / g), math.inf),
        "swing_height": SWING_HEIGHT_H * h,
        "touchdown_speed": TOUCHDOWN_SPEED * math.sqrt(g * h),
        "liftoff_force": max(LIFTOFF_FORCE_CONE * min_normal_force(mu), LIFTOFF_FORCE_WEIGHT * robot.mass * g),
        "knots": [INTERVALS[phase_kind(m)] + 1 for m in contacts],
    }


def resolve(task: Task, robot: Robot) -> Task:
    """The task with every option it leaves open set from :func:`derived_values`, and checked for feasibility
    (:class:`~pdircol.errors.TaskError` naming the field)."""
    values = derived_values(robot, task.contacts, task.terrain.min_friction(task.friction))
    filled = {k: v for k, v in values.items() if getattr(task, k) is None}
    out = dataclasses.replace(task, **filled, derived=tuple(sorted(filled)))
    # a derived minimum duration yields to the task's own mesh (nodes and steps given): at most 90 % of the
    # longest the shortest phase can last
    longest = _longest_phases(out)
    for key, kinds in (("phase_duration", ("stance", "swing", "flight")), ("flight_duration", ("flight",))):
        reach = [d for d, m in zip(longest, out.contacts, strict=True) if phase_kind(m) in kinds]
        if key in filled and reach and filled[key][0] > 0.9 * min(reach):
            out = dataclasses.replace(out, **{key: (0.9 * min(reach), filled[key][1])})
    check_feasibility(out)
    check_contact_rank(out, robot)
    check_reach(out, robot)
    check_planted_feet(out, robot)
    check_final_pose(out, robot)
    check_friction_reach(out, robot)
    check_first_mesh(out, 2 * robot.nv, robot.nu)
    return out


def _longest_phases(task: Task) -> list[float]:
    """The longest each phase of the first mesh can last (s)."""
    from .mesh import Mesh

    mesh = Mesh.from_task(task)
    ends = np.cumsum([0] + [k - 1 for k in mesh.knots])
    return [float(mesh.dt_hi[a:b].sum()) for a, b in zip(ends[:-1], ends[1:], strict=True)]


def limits_used(task: Task, robot: Robot) -> dict:
    """The effective value of every limit (report.json ``limits_used``); ``derived`` names those not in the file."""
    tau = robot.tau_limit
    return {
        "torque": float(tau[0]) if (tau == tau[0]).all() else tau.tolist(),
        "friction": task.friction,
        "dt": list(task.dt),
        "swing_dt": list(task.swing_dt) if task.swing_dt else None,
        "switch_dt": list(task.switch_dt) if task.switch_dt else None,
        "total_time": list(task.total_time),
        "phase_duration": list(task.phase_duration),
        "flight_duration": list(task.flight_duration),
        "swing_height": task.swing_height,
        "touchdown_speed": task.touchdown_speed,
        "liftoff_force": task.liftoff_force,
        "impulse_bound": task.impulse_bound,
        "impulse_friction": task.impulse_friction,
        "guard_tolerance": task.guard_tolerance,
        "penetration_tolerance": task.penetration_tolerance,
        "stance_drift": task.stance_drift,
        "stance_speed": task.stance_speed,
        "base_velocity": task.base_velocity,
        "knots": list(task.knots),  # the first mesh; report.json "knots_per_phase" has the final one
        "accuracy": task.accuracy.as_dict(),
        "derived": list(task.derived),
    }
