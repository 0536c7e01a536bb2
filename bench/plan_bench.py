"""Benchmark the planner on the shipped tasks: build and solve time, iterations, problem size, eta.

python bench/plan_bench.py                 # the planner issue's tasks: jump_forward and trot
python bench/plan_bench.py tasks/*.toml    # every shipped task
python bench/plan_bench.py tasks/trot.toml --json bench/results.json --repeat 3
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

from pdircol.ocp.task import load_task
from pdircol.planner import plan

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tasks", nargs="*", help="task files (default: tasks/jump_forward.toml tasks/trot.toml)")
    ap.add_argument("--json", help="write the rows as JSON to this file")
    ap.add_argument("--repeat", type=int, default=1, help="solves per task; the table shows the fastest")
    args = ap.parse_args()
    paths = [Path(p) for p in args.tasks] or [ROOT / "tasks" / "jump_forward.toml", ROOT / "tasks" / "trot.toml"]
    rows = []
    cols = ["task", "nodes", "phases", "variables", "constraints", "build_s", "solve_s", "iterations",
            "ms_per_iter", "eval_share", "max_eta", "converged"]  # fmt: skip
    print(" | ".join(f"{c:>11}" for c in cols))
    for path in paths:
        task = load_task(path)
        best = None
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            res = plan(task, progress=False)
            wall = time.perf_counter() - t0
            if best is None or res.solve.solve_time_s < best[0].solve.solve_time_s:
                best = (res, wall)
        res, wall = best
        s, c = res.solve, res.report["checks"]
        row = {
            "task": task.name, "nodes": res.report["nodes"], "phases": task.n_phases, "variables": s.n_variables,
            "constraints": s.n_constraints, "build_s": s.build_time_s, "solve_s": s.solve_time_s,
            "iterations": s.iterations, "ms_per_iter": 1e3 * s.solve_time_s / max(s.iterations, 1),
            "eval_share": s.timing["evaluation_s"] / s.solve_time_s,
            "max_eta": max(c["eta_max_nodes"], c["eta_max_dense"]), "converged": s.converged,
            "status": s.status, "wall_s": wall, "motion_time_s": res.report["motion_time_s"],
            "rollout_position_error_max_m": c["rollout_position_error_max_m"],
            "rollout_velocity_error_max_m_s": c["rollout_velocity_error_max_m_s"],
        }  # fmt: skip
        rows.append(row)
        cells = []
        for k in cols:
            v = row[k]
            cells.append(f"{v:>11.3g}" if isinstance(v, float) else f"{v!s:>11}")
        print(" | ".join(cells), flush=True)
    if args.json:
        meta = {
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cpus": __import__("os").cpu_count(),
        }
        Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
