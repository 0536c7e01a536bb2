"""How much the solve depends on round-off: iterations and solve time (all refinement rounds included) from the
default initial guess and from copies of it perturbed by a relative 1e-9 (IPOPT's L-BFGS path is sensitive to
round-off).

python bench/start_sensitivity.py                       # jump_forward and trot, 5 starts each
python bench/start_sensitivity.py tasks/walk.toml --starts 3 --json bench/start_sensitivity.json
python bench/start_sensitivity.py --starts 6 --scale 1e-2   # starts farther from the guess
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pdircol.ocp.task import load_task
from pdircol.planner import build, solver_options
from pdircol.refinement import solve_accurately

ROOT = Path(__file__).resolve().parents[1]


def starts(y0, lb, ub, n, scale=1e-9):
    """The guess itself, then ``n - 1`` copies perturbed by a relative ``scale`` (seeds 1, 2, ...)."""
    yield y0
    for seed in range(1, n):
        noise = np.random.default_rng(seed).standard_normal(y0.size)
        yield np.clip(y0 * (1 + scale * noise), lb, ub)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tasks", nargs="*", help="task files (default: tasks/jump_forward.toml tasks/trot.toml)")
    ap.add_argument("--starts", type=int, default=5, help="number of starts per task (the first unperturbed)")
    ap.add_argument("--scale", type=float, default=1e-9, help="relative size of the perturbations")
    ap.add_argument("--json", help="write the rows as JSON to this file")
    args = ap.parse_args()
    paths = [Path(p) for p in args.tasks] or [ROOT / "tasks" / "jump_forward.toml", ROOT / "tasks" / "trot.toml"]
    rows = []
    print(f"{'task':>16} | {'iterations':>28} | {'median':>6} | {'solve s (median)':>16} | {'max s':>6} | accurate")
    for path in paths:
        robot, tr = build(load_task(path))
        task, opts = tr.task, solver_options(tr.task)
        y0 = tr.initial_guess()
        its, times, ok, rounds = [], [], [], []
        for y in starts(y0, tr.lb, tr.ub, args.starts, args.scale):
            tr_end, r, errors, recs = solve_accurately(task, robot, tr, y, opts, opts, progress=False)
            its.append(r.iterations)
            times.append(r.solve_time_s)
            ok.append(bool(r.converged and errors.ratio(task.accuracy).max(initial=0.0) <= 1.0))
            rounds.append(len(recs))
        row = {"task": task.name, "scale": args.scale, "iterations": its, "solve_s": times, "accurate": ok,
               "rounds": rounds, "median_iterations": float(np.median(its)),
               "median_solve_s": float(np.median(times))}  # fmt: skip
        rows.append(row)
        print(f"{task.name:>16} | {' '.join(map(str, its)):>28} | {row['median_iterations']:6.0f} | "
              f"{row['median_solve_s']:16.2f} | {max(times):6.2f} | {sum(ok)}/{len(ok)}", flush=True)  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
