"""pdircol: hybrid direct collocation in the constraint-consistent subspace for legged robots.

The public API::

    import pdircol

    task = pdircol.load_task("tasks/jump_forward.toml")     # or pdircol.parse_task({...}) from a dictionary
    plan = pdircol.plan(task)                              # solve and refine until accurate -> pdircol.Plan
    plan.ok, plan.status, plan.trajectory.q                # arrays in memory (Pinocchio conventions)
    pdircol.verify(plan)                                   # the physical checks and the rollout errors again
    pdircol.track(plan, mass_scale=1.1)                    # MuJoCo under the whole-body controller
    plan.save("runs/jump")                                 # report.json, trajectory.npz, trajectory.csv
    pdircol.plan(task, warm_start=plan)                    # re-solve from a previous plan
    pdircol.plan(task, constraints=[pdircol.FootPosition("lf_foot", 0.3, np.inf, phase=2, where="first",
                 axes="x", relative=True)])                # a user's constraints and costs (pdircol.ocp.custom)
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = [
    "ConstraintSet", "CostTerm", "FootPosition", "KnotFunction", "KnotFunctionCost", "Plan", "Task", "Tolerance",
    "TrackOptions", "load_task", "parse_task", "plan", "track", "verify",
]  # fmt: skip


def __getattr__(name):  # lazy: importing pdircol does not load Pinocchio, IPOPT or MuJoCo
    if name in ("Plan", "plan", "verify"):
        from . import planner

        return getattr(planner, name)
    if name in ("Task", "load_task", "parse_task"):
        from .ocp import task

        return getattr(task, name)
    if name == "Tolerance":
        from .accuracy import Tolerance

        return Tolerance
    if name == "TrackOptions":
        from .sim.simulation import TrackOptions

        return TrackOptions
    if name in ("FootPosition", "KnotFunction", "KnotFunctionCost"):
        from .ocp import custom

        return getattr(custom, name)
    if name == "ConstraintSet":
        from .ocp.constraints import ConstraintSet

        return ConstraintSet
    if name == "CostTerm":
        from .ocp.costs import CostTerm

        return CostTerm
    if name == "track":
        from .tracking import track

        return track
    raise AttributeError(f"module 'pdircol' has no attribute {name!r}")
