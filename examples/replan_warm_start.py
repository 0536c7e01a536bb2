"""Re-plan from a previous plan in memory: the same task again (no work left), then the goal moved by 2 cm."""

import dataclasses
from pathlib import Path

import pdircol

ROOT = Path(__file__).resolve().parents[1]

task = pdircol.load_task(ROOT / "tasks" / "jump_forward.toml")
first = pdircol.plan(task, progress=False)
again = pdircol.plan(task, warm_start=first, progress=False)
moved = dataclasses.replace(task, goal={**task.goal, "x": (0.22, float("inf"))})
further = pdircol.plan(moved, warm_start=first, progress=False)
for name, p in (("cold", first), ("same task, warm", again), ("goal +2 cm, warm", further)):
    print(f"{name:18s} {p.status:16s} {p.report['iterations']:4d} iterations, {p.report['solve_time_s']:.2f} s, "
          f"final x = {p.trajectory.q[-1, 0]:.3f} m")
raise SystemExit(0 if all(p.ok for p in (first, again, further)) else 1)
