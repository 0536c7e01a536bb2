"""The initial guess around flight phases (issue #14): the stance phases next to a flight wind up in place, or the
base moves through them (``pdircol.ocp.guess.through_stance_progress``); the default takes the second only where the
wind-up guess leaves a friction cone by more than ``WIND_UP_FRICTION_SLACK`` m g. This solves every task with both
guesses in the same run (all refinement rounds) and prints the wind-up's cone violation, the iterations and solve
time of each, and which one the default picks.

python bench/flight_guess.py                                        # every shipped, minimal and user task with a flight
python bench/flight_guess.py tasks/jump_forward_05.toml tasks/hop_onto_box.toml --json out.json
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np

from pdircol.ocp.guess import WIND_UP_FRICTION_SLACK
from pdircol.ocp.task import load_task
from pdircol.planner import build, solver_options
from pdircol.refinement import solve_accurately

ROOT = Path(__file__).resolve().parents[1]


def has_flight(path: Path) -> bool:
    return any(not any(m) for m in load_task(path).contacts)


def solve_from(task, robot, tr, y0) -> dict:
    opts = solver_options(task)
    _, r, errors, recs = solve_accurately(task, robot, tr, y0, opts, opts, progress=False)
    return {"iterations": r.iterations, "solve_s": r.solve_time_s, "rounds": len(recs),
            "accurate": bool(r.converged and errors.ratio(task.accuracy).max(initial=0.0) <= 1.0)}  # fmt: skip


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tasks", nargs="*", help="task files (default: every tasks/, bench/minimal_tasks/ and "
                    "bench/user_tasks/ file with a flight phase)")  # fmt: skip
    ap.add_argument("--json", help="write the rows as JSON to this file")
    args = ap.parse_args()
    paths = [Path(p) for p in args.tasks] or [
        p for d in ("tasks", "bench/minimal_tasks", "bench/user_tasks") for p in sorted((ROOT / d).glob("*.toml"))
        if has_flight(p)]  # fmt: skip
    rows = []
    print(f"{'task':>24} | {'wind-up cone violation m g':>26} | {'wind-up it / s':>14} | {'through it / s':>14} | "
          "default")
    for path in paths:
        robot, tr = build(load_task(path))
        task, mg = tr.task, robot.mass * robot.gravity
        wind_up = np.clip(tr._sketch()[0], tr.lb, tr.ub)
        through = np.clip(tr._sketch(through_stance=True)[0], tr.lb, tr.ub)
        violation = tr.cone_violation(wind_up) / mg
        row = {"task": task.name, "wind_up_violation_mg": violation,
               "default": "through" if violation > WIND_UP_FRICTION_SLACK else "wind-up",
               "wind_up": solve_from(task, robot, tr, wind_up), "through": solve_from(task, robot, tr, through)}
        rows.append(row)
        w, t = row["wind_up"], row["through"]
        print(f"{task.name:>24} | {violation:26.3f} | {w['iterations']:5d} / {w['solve_s']:6.2f} | "
              f"{t['iterations']:5d} / {t['solve_s']:6.2f} | {row['default']}", flush=True)  # fmt: skip
    chosen = [r[r["default"].replace("-", "_")] for r in rows]
    for name, runs in (("wind-up", [r["wind_up"] for r in rows]), ("through", [r["through"] for r in rows]),
                       ("default", chosen)):  # fmt: skip
        print(f"{name:>8}: mean iterations {np.mean([x['iterations'] for x in runs]):.1f}, solve time in all "
              f"{sum(x['solve_s'] for x in runs):.1f} s, accurate {sum(x['accurate'] for x in runs)}/{len(runs)}")
    if args.json:
        meta = {"machine": platform.processor() or platform.machine(), "python": platform.python_version(),
                "slack_mg": WIND_UP_FRICTION_SLACK}  # fmt: skip
        Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
