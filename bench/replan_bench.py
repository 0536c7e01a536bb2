"""Re-planning from a previous plan (the model-predictive case): the goal moved by 1, 2 and 5 cm, or the start moved
by as much, solved cold, warm from the previous plan in memory (its mesh, solution vector and IPOPT's multipliers),
and warm from its trajectory.npz (the CLI's ``--warm-start``).

python bench/replan_bench.py                        # jump_forward and trot, table on stdout
python bench/replan_bench.py --repeat 5 --json bench/replan_bench.json   # median times of 5
python bench/replan_bench.py --same-goal --json bench/replan_same_goal.json   # every shipped task, its own goal
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import statistics
import time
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


def run(name: str, repeat: int = 1) -> list[dict]:
    """Every cell ``repeat`` times in turn (cold, memory, file, cold, ...): the iterations of the first, the median
    times."""
    import tempfile

    task = pdircol.load_task(ROOT / "tasks" / f"{name}.toml")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = pdircol.plan(task, out=Path(tmp) / "plan", progress=False)
        for what in ("goal", "start"):
            for d in SHIFTS:
                t = _moved(task, what, d)
                row = {"task": name, "moved": what, "by_m": d}
                starts = {"cold": None, "from_memory": base, "from_files": Path(tmp) / "plan" / "trajectory.npz"}
                runs = {label: [] for label in starts}
                for _ in range(repeat):
                    for label, start in starts.items():
                        t0 = time.perf_counter()
                        p = pdircol.plan(t, warm_start=start, progress=False)
                        runs[label].append(_record(p) | {"wall_s": time.perf_counter() - t0})  # the whole call
                for label, recs in runs.items():
                    row[label] = recs[0] | {k: statistics.median(r[k] for r in recs) for k in ("solve_s", "wall_s")}
                rows.append(row)
                print(_line(row), flush=True)
    return rows


def _record(p) -> dict:
    return {"status": p.status, "iterations": p.report["iterations"], "solve_s": p.report["solve_time_s"],
            "rounds": len(p.rounds), "split_first": p.rounds[0]["split"]}


def _cell(c: dict) -> str:
    ok = "" if c["status"] == "Solve_Succeeded" else f" {c['status']}"
    wall = f" ({c['wall_s']:.2f} s in all)" if "wall_s" in c else ""
    return f"{c['iterations']} it, {c['solve_s']:.2f} s{wall}{ok}"


def _line(r: dict) -> str:
    return (f"| {r['task']} | {r['moved']} +{100 * r['by_m']:.0f} cm | {_cell(r['cold'])} | {_cell(r['from_memory'])} "
            f"| {_cell(r['from_files'])} |")  # fmt: skip


def same_goal(name: str) -> dict:
    """The task re-planned from its own plan (in memory and from its files): iterations and time of each."""
    import tempfile

    task = pdircol.load_task(ROOT / "tasks" / f"{name}.toml")
    with tempfile.TemporaryDirectory() as d:
        base = pdircol.plan(task, out=Path(d) / "plan", progress=False)
        memory = pdircol.plan(task, warm_start=base, progress=False)
        files = pdircol.plan(task, warm_start=Path(d) / "plan" / "trajectory.npz", progress=False)
    row = {"task": name, "cold": _record(base), "from_memory": _record(memory), "from_files": _record(files)}
    print(f"| {name} | {_cell(row['cold'])} | {_cell(row['from_memory'])} | {_cell(row['from_files'])} |", flush=True)
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tasks", nargs="*", default=None, help="task names (default: jump_forward and trot; with "
                    "--same-goal every shipped task)")  # fmt: skip
    ap.add_argument("--same-goal", action="store_true", help="re-plan each task from its own plan, goal unchanged")
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--repeat", type=int, default=1, help="solve every cell this many times (median times)")
    args = ap.parse_args()
    if args.same_goal:
        names = args.tasks or sorted(p.stem for p in (ROOT / "tasks").glob("*.toml"))
        print("| task | cold | warm from its plan in memory | warm from its trajectory.npz |")
        print("|---|---|---|---|")
        rows = [same_goal(name) for name in names]
    else:
        print("| task | moved | cold | warm from the plan in memory | warm from its trajectory.npz |")
        print("|---|---|---|---|---|")
        rows = [r for name in (args.tasks or ["jump_forward", "trot"]) for r in run(name, args.repeat)]
    if args.json:
        meta = {"python": platform.python_version(), "machine": platform.machine()}
        Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
