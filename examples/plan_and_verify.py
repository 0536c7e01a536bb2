"""Plan the shipped forward jump, check it, and save it (as `pdircol plan tasks/jump_forward.toml` does)."""

import sys
import tempfile
from pathlib import Path

import pdircol

ROOT = Path(__file__).resolve().parents[1]

task = pdircol.load_task(ROOT / "tasks" / "jump_forward.toml")
plan = pdircol.plan(task, progress=False)
print(f"{plan.status}: {plan.report['iterations']} iterations in {len(plan.rounds)} rounds, "
      f"{len(plan.trajectory.t)} knots, motion {plan.trajectory.duration:.2f} s")
checks = pdircol.verify(plan)  # recomputed from the trajectory alone
print(f"accurate: {checks['accurate']}; worst interval {1e3 * checks['rollout_position_error_max_m']:.2f} mm, "
      f"eta {checks['eta_max_dense']:.1e}, friction-cone margin {checks['friction_cone_margin_min']:.3f} N")
out = plan.save(Path(tempfile.mkdtemp()) / "jump")
print("wrote", sorted(p.name for p in out.iterdir()))
sys.exit(0 if plan.ok and checks["accurate"] else 1)
