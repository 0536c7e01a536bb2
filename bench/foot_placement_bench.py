"""Executing plans with and without foot placement: each task planned once, then tracked in MuJoCo under the paper's
whole-body controller and again with ``--foot-placement`` (capture-point steps, :mod:`pdircol.control.footstep`).

python bench/foot_placement_bench.py                                # the shipped tasks
python bench/foot_placement_bench.py bench/user_tasks/*.toml --json bench/foot_placement.json --md out.md

Per task and controller: fell?, the final and the worst base position and rotation errors. The summary counts the
tasks each tracks and where foot placement lowers or raises the worst rotation error by more than a degree (the
lean of a trot on two diagonal point feet is not actuated, foot placement steps against it).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from minimal_bench import write_results  # bench/ is on the path when a bench script runs

from pdircol.ocp.task import load_task
from pdircol.planner import plan
from pdircol.tracking import track

ROOT = Path(__file__).resolve().parents[1]
KEYS = ("fell", "base_pos_err_final_m", "base_pos_err_max_m", "base_rot_err_final_deg", "base_rot_err_max_deg")
CONTROLLERS = {"paper": False, "foot_placement": True}
CHANGE_DEG = 1.0  # a worst rotation error that moves by less is counted as the same


def run(path: Path) -> dict:
    p = plan(load_task(path), progress=False)
    row = {"task": path.stem, "ok": p.ok}
    if p.ok:
        for name, fp in CONTROLLERS.items():
            m = track(p, progress=False, plot=False, foot_placement=fp)
            row[name] = {k: m[k] for k in KEYS}
    return row


def _cell(m: dict) -> str:
    return (f"{'FELL, ' if m['fell'] else ''}{100 * m['base_pos_err_final_m']:.1f} cm / "
            f"{m['base_rot_err_final_deg']:.1f} deg (max {m['base_rot_err_max_deg']:.1f} deg)")  # fmt: skip


def summary(rows) -> dict:
    done = [r for r in rows if r["ok"]]
    paper, fp = ([not r[c]["fell"] for r in done] for c in CONTROLLERS)
    delta = [r["foot_placement"]["base_rot_err_max_deg"] - r["paper"]["base_rot_err_max_deg"] for r in done]
    return {"tasks": len(rows), "planned": len(done), "tracked_paper": sum(paper), "tracked_foot_placement": sum(fp),
            "worst_rotation_lower": sum(d < -CHANGE_DEG for d in delta),
            "worst_rotation_higher": sum(d > CHANGE_DEG for d in delta)}  # fmt: skip


def markdown(rows, s) -> str:
    lines = ["| task | paper's controller | with foot placement |", "|---|---|---|"]
    for r in rows:
        if r["ok"]:
            lines.append(f"| {r['task']} | {_cell(r['paper'])} | {_cell(r['foot_placement'])} |")
        else:
            lines.append(f"| {r['task']} | not planned | not planned |")
    lines.append("")
    lines.append(f"{s['planned']}/{s['tasks']} planned; without falling: {s['tracked_paper']} under the paper's "
                 f"controller, {s['tracked_foot_placement']} with foot placement; its worst rotation error lower on "
                 f"{s['worst_rotation_lower']}, higher on {s['worst_rotation_higher']} (by more than {CHANGE_DEG:g} "
                 "deg)")  # fmt: skip
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tasks", nargs="*", help="task files (default: tasks/*.toml)")
    ap.add_argument("--json", help="write rows and summary as JSON")
    ap.add_argument("--md", help="write the markdown table")
    args = ap.parse_args()
    paths = [Path(p) for p in args.tasks] or sorted((ROOT / "tasks").glob("*.toml"))
    rows = []
    for path in paths:
        row = run(path)
        rows.append(row)
        cells = [_cell(row[c]) for c in CONTROLLERS] if row["ok"] else ["not planned"] * 2
        print(f"{row['task']:30s} paper: {cells[0]:42s} foot placement: {cells[1]}", flush=True)
    s = summary(rows)
    write_results(rows, s, markdown(rows, s), args.md, args.json)


if __name__ == "__main__":
    main()
