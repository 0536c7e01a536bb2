"""Re-plan from a previous plan, in memory and from its trajectory.npz (what `pdircol plan --warm-start` reads): the
same task again (no work left), then the goal moved by 2 cm (the same start either way, so the same iterations)."""

import dataclasses
import tempfile
from pathlib import Path

import pdircol

ROOT = Path(__file__).resolve().parents[1]

task = pdircol.load_task(ROOT / "tasks" / "jump_forward.toml")
with tempfile.TemporaryDirectory() as out:
    first = pdircol.plan(task, out=out, progress=False)
    again = pdircol.plan(task, warm_start=first, progress=False)
    moved = dataclasses.replace(task, goal={**task.goal, "x": (0.22, float("inf"))})
    further = pdircol.plan(moved, warm_start=first, progress=False)
    from_file = pdircol.plan(moved, warm_start=Path(out) / "trajectory.npz", progress=False)
plans = (("cold", first), ("same task, warm", again), ("goal +2 cm, warm", further), ("goal +2 cm, file", from_file))
for name, p in plans:
    print(f"{name:18s} {p.status:16s} {p.report['iterations']:4d} iterations, {p.report['solve_time_s']:.2f} s, "
          f"final x = {p.trajectory.q[-1, 0]:.3f} m")
raise SystemExit(0 if all(p.ok for _, p in plans) else 1)
