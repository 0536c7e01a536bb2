"""Re-planning from a previous plan (the model-predictive case): the goal moved by 1, 2 and 5 cm, or the start moved
by as much, solved cold, warm from the previous solution vector, and warm from it and IPOPT's multipliers.

python bench/replan_bench.py                        # jump_forward and trot, table on stdout
python bench/replan_bench.py --json bench/replan_bench.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
from pathlib import Path

import pdircol

ROOT = Path(__file__).resolve().parents[1]
SHIFTS = (0.01, 0.02, 0.05)


def _moved(task, what: str, d: float):
    if what == "goal":
        lo, hi = task.goal["x"]
        return dataclasses.replace(task, goal={**task.goal, "x": (lo + d, hi + d if hi != float("inf") else hi)})
    x, y, yaw = task.start
    return dataclasses.replace(task, start=(x + d, y, yaw), goal={**task.goal, "x": (task.goal["x"][0] + d,
                                                                                      task.goal["x"][1])})


def run(name: str) -> list[dict]:
    task = pdircol.load_task(ROOT / "tasks" / f"{name}.toml")
    base = pdircol.plan(task, progress=False)
    vector_only = dataclasses.replace(base, solve=dataclasses.replace(base.solve, multipliers=None))
    rows = []
    for what in ("goal", "start"):
        for d in SHIFTS:
            t = _moved(task, what, d)
            row = {"task": name, "moved": what, "by_m": d}
            for label, start in (("cold", None), ("warm", vector_only), ("warm+multipliers", base)):
                p = pdircol.plan(t, warm_start=start, progress=False)
                row[label] = {"status": p.status, "iterations": p.report["iterations"],
                              "solve_s": p.report["solve_time_s"], "rounds": len(p.rounds)}  # fmt: skip
            rows.append(row)
            print(_line(row), flush=True)
    return rows


def _cell(c: dict) -> str:
    ok = "" if c["status"] == "Solve_Succeeded" else f" {c['status']}"
    return f"{c['iterations']} it, {c['solve_s']:.2f} s{ok}"


def _line(r: dict) -> str:
    return (f"| {r['task']} | {r['moved']} +{100 * r['by_m']:.0f} cm | {_cell(r['cold'])} | {_cell(r['warm'])} | "
            f"{_cell(r['warm+multipliers'])} |")  # fmt: skip


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tasks", nargs="*", default=["jump_forward", "trot"])
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args()
    print("| task | moved | cold | warm (solution vector) | warm (vector + IPOPT multipliers) |")
    print("|---|---|---|---|---|")
    rows = [r for name in args.tasks for r in run(name)]
    if args.json:
        meta = {"python": platform.python_version(), "machine": platform.machine()}
        Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
