"""Task specification: robot, contact sequence, final-phase goal, limits, cost and solver options (TOML).

Every problem with the file raises :class:`~pdircol.errors.TaskError` naming the TOML field and the fix.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..accuracy import Tolerance
from ..errors import TaskError
from ..model.friction import DEFAULT_FRICTION, min_normal_force
from ..model.terrain import FLAT, Terrain
from .fields import check_keys, flag, interval, num, table
from .terrain_table import parse_terrain

INF = math.inf
LIFTOFF_MARGIN = 1.5  # a lift-off force bound this far above the cone's smallest normal force
GOAL_KEYS = ("x", "y", "z", "roll_deg", "pitch_deg", "yaw_deg")
MAX_NODES = 2000  # phases.nodes: beyond this a solve takes hours and gigabytes
COST_TERMS = ("joint_velocity", "torque", "base_acceleration", "torque_rate")  # [cost] weights (pdircol.ocp.costs)


@dataclass
class Task:
    """A planning problem. Times in s, lengths in m, angles in deg (goal) or rad (internally)."""

    name: str
    robot: str
    feet: list[str]
    contacts: list[tuple[bool, ...]]
    knots: list[int] | None = None  # first mesh: knots per phase, both ends included (None: pdircol.ocp.defaults)
    goal: dict[str, tuple[float, float]] = field(default_factory=dict)
    equilibrium: bool = False  # end in static equilibrium: also zero base acceleration at the final knot
    final_joints: str = "standing"  # [goal] joints: "standing" (the paper's IV.D.5) or "free" (at rest, any posture)
    standing: list[float] | None = None
    torque: float | list[float] | None = None
    friction: float = DEFAULT_FRICTION
    dt: tuple[float, float] = (0.005, 0.1)
    swing_dt: tuple[float, float] | None = None  # time-step bounds in phases with a foot in the air
    touchdown_speed: float | None = None  # max horizontal speed of a landing foot just before impact (m/s); inf: off
    switch_dt: tuple[float, float] | None = None  # bounds on the first/last step of such phases (lift-off, landing)
    total_time: tuple[float, float] = (0.01, INF)
    # None: derived from the robot and the contact sequence (pdircol.ocp.defaults.resolve)
    phase_duration: tuple[float, float] | None = None
    flight_duration: tuple[float, float] | None = None
    guard_tolerance: float = 5e-4  # eq. 18
    penetration_tolerance: float = 1e-4  # eq. 26
    stance_drift: float = 1e-3  # max stance-foot displacement from its touchdown point (m)
    stance_speed: float = 5e-3  # max stance-foot speed at the knots (m/s)
    liftoff_force: float | None = None  # max vertical force of a foot about to lift (N), section VI.A.1; inf: off
    impulse_bound: float | None = None  # |qd+ - qd-| <= d per coordinate, section VII.2
    impulse_friction: bool = True  # the impacts' impulses in the friction cone (false: the paper's formulation)
    swing_height: float | None = None  # min foot height at the middle knot of each swing phase (m); 0: off
    uniform_dt: bool = False  # equal time steps within each phase
    base_velocity: float = 10.0  # bound on each base velocity coordinate (m/s, rad/s)
    cost: dict[str, float] = field(default_factory=dict)
    solver: dict = field(default_factory=dict)
    guess: dict = field(default_factory=dict)
    accuracy: Tolerance = field(default_factory=Tolerance)
    terrain: Terrain = FLAT  # [terrain]: boxes and gaps (pdircol.model.terrain); flat ground by default
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [start] x, y (m), yaw_deg: where the robot stands first
    footholds: dict | None = None  # on terrain: the region of every stance run (pdircol.ocp.footholds), resolved
    guarded_parts: tuple[str, ...] = ()  # the body parts kept above the terrain (pdircol.model.collision): those
    # that a plan's earlier refinement round put into it
    derived: tuple[str, ...] = ()  # the options set by pdircol.ocp.defaults, not by the task file
    path: str | None = None

    @property
    def n_phases(self) -> int:
        return len(self.contacts)

    @property
    def n_nodes(self) -> int | None:
        """Distinct time instants (the paper's N) of the first mesh: knots minus duplicated boundary knots."""
        return None if self.knots is None else sum(self.knots) - (self.n_phases - 1)


def distribute_knots(n_nodes: int, n_phases: int) -> list[int]:
    """Split ``n_nodes`` distinct time instants into knots per phase (each phase >= 1 interval)."""
    intervals = n_nodes - 1
    base, extra = divmod(intervals, n_phases)
    counts = [base] * n_phases
    # Extra intervals go to the middle phases first (the motion, not the standing ends).
    order = sorted(range(n_phases), key=lambda i: (abs(i - (n_phases - 1) / 2), i))
    for i in order[:extra]:
        counts[i] += 1
    return [c + 1 for c in counts]


def _times(value, fld: str) -> tuple[float, float]:
    lo, hi = interval(value, fld, allow_scalar=False)
    if lo < 0:
        raise TaskError(fld, "times must be non-negative")
    return lo, hi


def _step(value, fld: str) -> tuple[float, float]:
    lo, hi = _times(value, fld)
    if lo <= 0:
        raise TaskError(fld, "the minimum time step must be positive, e.g. [0.005, 0.1]")
    if not math.isfinite(hi):
        raise TaskError(fld, "the maximum time step must be finite, e.g. [0.005, 0.1]")
    return lo, hi


def _torque(value, fld: str) -> float | list[float]:
    return [num(x, fld, True) for x in value] if isinstance(value, list) else num(value, fld, True)


# The [limits] table: key -> reader (value, field name) -> the Task field's value; defaults are the Task's.
LIMITS = {
    "torque": _torque,  # Nm, one number or one per joint (model order); else the model's effort limits
    "friction": lambda v, f: num(v, f, True),
    "dt": _step,
    "swing_dt": _step,
    "switch_dt": _step,
    "total_time": _times,
    "phase_duration": _times,
    "flight_duration": _times,
    "guard_tolerance": lambda v, f: num(v, f, True),
    "penetration_tolerance": lambda v, f: num(v, f, True),
    "stance_drift": lambda v, f: num(v, f, True),
    "stance_speed": lambda v, f: num(v, f, True),
    "liftoff_force": lambda v, f: num(v, f, True),
    "impulse_bound": lambda v, f: num(v, f, True),
    "impulse_friction": flag,
    "touchdown_speed": lambda v, f: num(v, f, True),
    "swing_height": num,
    "base_velocity": lambda v, f: num(v, f, True),
}


def parse_task(doc: dict, path: str | None = None) -> Task:
    """Validate a task dictionary (as read from TOML) and build a :class:`Task`."""
    check_keys(doc, ("name", "robot", "phases", "goal", "limits", "accuracy", "cost", "solver", "guess", "terrain",
                      "start"), "task")  # fmt: skip
    name = doc.get("name", Path(path).stem if path else "task")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]{1,100}", name) or name in (".", ".."):
        raise TaskError("name", f"{name!r}: use 1-100 letters, digits, '_', '-' or '.' (it names runs/<name>)")
    model, feet, standing = _parse_robot(table(doc, "robot"), path)
    masks, knots, uniform = _parse_phases(table(doc, "phases"), len(feet) or None)
    goal, equilibrium, final_joints = _parse_goal(dict(table(doc, "goal")))
    limits = table(doc, "limits")
    check_keys(limits, tuple(LIMITS), "limits")
    kw = {k: LIMITS[k](v, f"limits.{k}") for k, v in limits.items()}
    task = Task(
        name=name, robot=model, feet=list(feet), contacts=masks, knots=knots, goal=goal, equilibrium=equilibrium,
        final_joints=final_joints,
        standing=standing, cost=_parse_cost(table(doc, "cost")), solver=_parse_solver(table(doc, "solver")),
        guess=_parse_guess(table(doc, "guess"), path), path=path, uniform_dt=uniform,
        terrain=parse_terrain(table(doc, "terrain"), path), start=_parse_start(table(doc, "start")),
        accuracy=_accuracy(table(doc, "accuracy")), **kw,
    )  # fmt: skip
    if all(getattr(task, k) is not None for k in ("knots", "phase_duration", "flight_duration", "liftoff_force")):
        check_feasibility(task)  # else once the defaults are known (pdircol.ocp.defaults.resolve)
    return task


def _parse_robot(robot: dict, path: str | None):
    """``[robot]``: model (example-robot-data name or URDF path, relative to the task file), feet, standing."""
    check_keys(robot, ("model", "feet", "standing"), "robot")
    model = robot.get("model")
    if not isinstance(model, str) or not model:
        raise TaskError("robot.model", "give an example-robot-data name (e.g. 'hyq') or a path to a .urdf")
    if path and (model.endswith(".urdf") or "/" in model) and not Path(model).is_absolute():
        model = str((Path(path).parent / model).resolve())
    feet = robot.get("feet", [])  # none: the model's four foot frames (pdircol.model.robot.default_feet)
    if not isinstance(feet, list) or ("feet" in robot and not feet) or not all(isinstance(f, str) for f in feet):
        raise TaskError("robot.feet", 'give the contact frame names, e.g. ["lf_foot", "rf_foot", ...], or leave it '
                        "out for a quadruped's four feet")  # fmt: skip
    standing = robot.get("standing")
    if standing is not None:
        if not isinstance(standing, list):
            raise TaskError("robot.standing", "give the joint angles of the standing configuration (rad)")
        standing = [num(x, "robot.standing") for x in standing]
    return model, feet, standing


def _parse_phases(phases: dict, nfeet: int | None):
    """``[phases]``: contact masks, knots per phase of the first mesh (or None), uniform steps (``nfeet`` None:
    ``robot.feet`` left out, four feet)."""
    nfeet = 4 if nfeet is None else nfeet
    check_keys(phases, ("contacts", "nodes", "uniform_dt"), "phases")
    contacts = phases.get("contacts")
    if not isinstance(contacts, list) or not contacts:
        raise TaskError("phases.contacts", 'give one contact string per phase, e.g. ["1111", "0000", "1111"]')
    masks = []
    for i, c in enumerate(contacts):
        if not isinstance(c, str) or len(c) != nfeet or set(c) - {"0", "1"}:
            raise TaskError(f"phases.contacts[{i}]", f"{c!r} must be {nfeet} characters of 0/1, one per foot in "
                            "robot.feet")  # fmt: skip
        masks.append(tuple(ch == "1" for ch in c))
    if not any(masks[0]):
        raise TaskError("phases.contacts[0]", "the motion starts standing: the first phase needs a foot on the ground")
    for i in range(1, len(masks)):
        if masks[i] == masks[i - 1]:
            raise TaskError(f"phases.contacts[{i}]", "is the same as the phase before; merge the two phases")
    nodes = phases.get("nodes")
    s = len(masks)
    total = sum(nodes) if isinstance(nodes, list) and all(isinstance(n, int) for n in nodes) else nodes
    if isinstance(total, int) and not isinstance(total, bool) and total > MAX_NODES:
        raise TaskError("phases.nodes", f"{total} nodes: at most {MAX_NODES} (the first mesh; refinement adds knots "
                        "where accuracy needs them)")  # fmt: skip
    if isinstance(nodes, int) and not isinstance(nodes, bool):
        if nodes < s + 1:
            raise TaskError("phases.nodes", f"{nodes} nodes cannot hold {s} phases; use at least {s + 1}")
        knots = distribute_knots(nodes, s)
    elif isinstance(nodes, list):
        if len(nodes) != s or not all(isinstance(n, int) and not isinstance(n, bool) for n in nodes):
            raise TaskError("phases.nodes", f"give one integer per phase ({s}), or a total")
        if min(nodes) < 2:
            raise TaskError("phases.nodes", "every phase needs at least 2 nodes (one interval)")
        knots = list(nodes)
    elif nodes is None:
        knots = None  # derived from the contact sequence (pdircol.ocp.defaults)
    else:
        raise TaskError("phases.nodes", "give the total number of nodes (integer) or one count per phase")
    return masks, knots, flag(phases.get("uniform_dt", False), "phases.uniform_dt")


def _parse_goal(goal_t: dict):
    """``[goal]``: base pose bounds (number = equality, ``[lo, hi]``), ``equilibrium`` and ``joints`` (the final
    joints: ``"standing"``, the default and the paper's section IV.D.5, or ``"free"``: any posture at rest)."""
    check_keys(goal_t, (*GOAL_KEYS, "equilibrium", "joints"), "goal")
    equilibrium = flag(goal_t.pop("equilibrium", False), "goal.equilibrium")
    joints = goal_t.pop("joints", "standing")
    if joints not in ("standing", "free"):
        raise TaskError("goal.joints", f'"standing" (the default: the final joints of the standing pose) or "free" '
                        f"(any final posture at rest), got {joints!r}")  # fmt: skip
    goal = {k: interval(v, f"goal.{k}") for k, v in goal_t.items()}
    for k in ("roll_deg", "pitch_deg"):
        if k in goal and max(abs(goal[k][0]), abs(goal[k][1])) >= 80 and not math.isinf(goal[k][1]):
            raise TaskError(f"goal.{k}", "must stay within +-80 deg (Euler-angle singularity)")
    if "z" in goal and goal["z"][1] <= 0:
        raise TaskError("goal.z", "the base must stay above the ground (z > 0)")
    return goal, equilibrium, joints


def _parse_start(start: dict) -> tuple[float, float, float]:
    """``[start]``: the standing pose's base ``x``, ``y`` (m) and ``yaw_deg`` (default the origin)."""
    check_keys(start, ("x", "y", "yaw_deg"), "start")
    out = tuple(num(start.get(k, 0.0), f"start.{k}") for k in ("x", "y", "yaw_deg"))
    for k, v in zip(("x", "y", "yaw_deg"), out, strict=True):
        if not math.isfinite(v):
            raise TaskError(f"start.{k}", "must be finite")
    return out


def _parse_cost(cost: dict) -> dict:
    check_keys(cost, COST_TERMS, "cost")
    cost = {k: num(v, f"cost.{k}") for k, v in cost.items()}
    for k, v in cost.items():
        if v < 0:
            raise TaskError(f"cost.{k}", "weights must be >= 0")
    return cost


def _parse_solver(solver: dict) -> dict:
    check_keys(solver, ("tol", "max_iter", "max_time", "hessian_approximation", "stop_when_feasible", "ipopt"),
               "solver")  # fmt: skip
    if not isinstance(solver.get("stop_when_feasible", True), bool):
        raise TaskError("solver.stop_when_feasible", "must be true or false")
    if "hessian_approximation" in solver and solver["hessian_approximation"] not in ("limited-memory",):
        raise TaskError(
            "solver.hessian_approximation",
            "only 'limited-memory' is available (no second derivatives of the constrained dynamics)",
        )
    max_iter = solver.get("max_iter", 1)
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
        raise TaskError("solver.max_iter", "must be a positive integer")
    if "tol" in solver:
        num(solver["tol"], "solver.tol", True)
    if "max_time" in solver:
        t = num(solver["max_time"], "solver.max_time", True)
        if not (math.isfinite(t) and t > 0):
            raise TaskError("solver.max_time", f"must be a positive number of seconds, got {t}")
    if "ipopt" in solver and not isinstance(solver["ipopt"], dict):
        raise TaskError("solver.ipopt", "must be a table of IPOPT options")
    return dict(solver)


def _parse_guess(guess: dict, path: str | None) -> dict:
    """``[guess]``: ``dt`` (the first step of every interval) and ``trajectory`` (a plan's ``trajectory.npz`` or run
    directory to start from, relative to the task file; ``--warm-start`` overrides it)."""
    check_keys(guess, ("dt", "trajectory"), "guess")
    out = dict(guess)
    if "dt" in guess:
        num(guess["dt"], "guess.dt", True)
    if "trajectory" in guess:
        t = guess["trajectory"]
        if not isinstance(t, str) or not t:
            raise TaskError("guess.trajectory", "give the path of a trajectory.npz (or its run directory)")
        p = Path(t)
        if path and not p.is_absolute():
            p = Path(path).parent / p
        out["trajectory"] = str(p)
    return out


def _accuracy(table: dict) -> Tolerance:
    """``[accuracy]``: tolerances of the per-interval rollout error and the number of refinement rounds."""
    check_keys(table, ("position", "velocity", "joint_velocity", "max_rounds"), "accuracy")
    kw = {k: num(table[k], f"accuracy.{k}", True) for k in ("position", "velocity", "joint_velocity") if k in table}
    if "max_rounds" in table:
        n = table["max_rounds"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise TaskError("accuracy.max_rounds", f"must be an integer >= 0 (refinement rounds), got {n!r}")
        kw["max_rounds"] = n
    return Tolerance(**kw)


def check_feasibility(task: Task):
    """Reject specifications that no trajectory can satisfy (before building the NLP)."""
    dmin, dmax = task.dt
    intervals = [k - 1 for k in task.knots]
    tmin_reach, tmax_reach = dmin * sum(intervals), dmax * sum(intervals)
    lo, hi = task.total_time
    if lo > tmax_reach or hi < tmin_reach:
        raise TaskError(
            "limits.total_time",
            f"[{lo}, {hi}] s cannot be met with {sum(intervals)} intervals of {dmin}-{dmax} s; "
            "change the bounds, limits.dt or phases.nodes",
        )
    plo, phi = task.phase_duration
    for i, n in enumerate(intervals):
        if plo > dmax * n:
            raise TaskError(
                "limits.phase_duration",
                f"phase {i} has {n} intervals of at most {dmax} s, shorter than {plo} s; add nodes",
            )
        if phi < dmin * n:
            raise TaskError("limits.phase_duration", f"phase {i} cannot be shorter than {dmin * n:.3f} s")
    mu = task.terrain.min_friction(task.friction)  # the slipperiest surface
    fmin = LIFTOFF_MARGIN * min_normal_force(mu)
    if task.liftoff_force < fmin:
        raise TaskError("limits.liftoff_force", f"must be >= {fmin:.4f} N: the smoothed friction cone needs "
                        f"f_z >= {min_normal_force(mu):.4f} N at mu = {mu}")  # fmt: skip


def load_task(path: str | Path) -> Task:
    """Read and validate a TOML task file."""
    path = Path(path)
    if not path.is_file():
        raise TaskError("task", f"no task file at '{path}'")
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise TaskError("task", f"'{path}' is not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise TaskError("task", f"'{path}' is not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
    return parse_task(doc, str(path))
