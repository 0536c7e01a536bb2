"""The two error estimates of pdircol.accuracy side by side: the rollout (integrate the constrained dynamics from
each knot to the next) and Betts' quadrature of the collocation residual. Cost per call and agreement.

python bench/accuracy_bench.py                       # a jump, a trot, a walk of the minimal tasks
python bench/accuracy_bench.py bench/minimal_tasks/*.toml --json bench/accuracy_bench.json

Each task is solved on its first mesh only (no refinement: its errors span the range refinement sees); then both
estimates are computed for every interval. Agreement: the share of intervals both put on the same side of the
tolerance, and the rank correlation of their error ratios.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from pdircol.accuracy import Tolerance, quadrature_errors, rollout_errors
from pdircol.ocp.task import load_task
from pdircol.planner import plan

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ["hyq_jump_forward", "hyq_trot_forward", "hyq_walk_forward", "go1_jump", "anymal_trot"]


def _ranks(a):
    r = np.empty(len(a))
    r[np.argsort(a)] = np.arange(len(a))
    return r


def timed(fn, traj, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(traj)
        best = min(best, time.perf_counter() - t0)
    return out, best


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tasks", nargs="*", help="task files (default: five of bench/minimal_tasks)")
    ap.add_argument("--json", help="write the rows as JSON")
    args = ap.parse_args()
    paths = [Path(p) for p in args.tasks] or [ROOT / "bench" / "minimal_tasks" / f"{n}.toml" for n in DEFAULT]
    rows = []
    print(f"{'task':22s} {'intervals':>9s} {'rollout ms':>10s} {'quadrature ms':>13s} {'same side':>9s} "
          f"{'rank corr':>9s} {'worst ratio rollout / quadrature':>33s}")  # fmt: skip
    for path in paths:
        task = dataclasses.replace(load_task(path), accuracy=Tolerance(max_rounds=0))
        res = plan(task, progress=False)
        traj, tol = res.trajectory, res.task.accuracy
        roll, t_roll = timed(rollout_errors, traj)
        quad, t_quad = timed(quadrature_errors, traj)
        a, b = roll.ratio(tol), quad.ratio(tol)
        same = float(np.mean((a > 1) == (b > 1)))
        corr = float(np.corrcoef(_ranks(a), _ranks(b))[0, 1])
        row = {"task": task.name, "intervals": len(a), "rollout_ms": 1e3 * t_roll, "quadrature_ms": 1e3 * t_quad,
               "same_side": same, "rank_correlation": corr, "worst_ratio_rollout": float(a.max()),
               "worst_ratio_quadrature": float(b.max()), "over_rollout": int((a > 1).sum()),
               "over_quadrature": int((b > 1).sum())}  # fmt: skip
        rows.append(row)
        print(f"{task.name:22s} {len(a):9d} {row['rollout_ms']:10.1f} {row['quadrature_ms']:13.1f} {same:9.2f} "
              f"{corr:9.2f} {a.max():16.2f} / {b.max():.2f}", flush=True)  # fmt: skip
    print(f"mean: rollout {np.mean([r['rollout_ms'] for r in rows]):.1f} ms, quadrature "
          f"{np.mean([r['quadrature_ms'] for r in rows]):.1f} ms per plan; same side of the tolerance "
          f"{np.mean([r['same_side'] for r in rows]):.2f}, rank correlation "
          f"{np.mean([r['rank_correlation'] for r in rows]):.2f}")  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
