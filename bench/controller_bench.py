"""Executing plans under each controller: every task planned once, then tracked in MuJoCo under the paper's
whole-body controller, again with ``--foot-placement`` (capture-point steps, :mod:`pdircol.control.footstep`) and
under ``--controller lqr`` (time-varying LQR in the constraint-consistent subspace, :mod:`pdircol.control.lqr`).

python bench/controller_bench.py                                # the shipped tasks
python bench/controller_bench.py tasks/*.toml bench/minimal_tasks/*.toml bench/user_tasks/*.toml \
    --json bench/controllers.json --md bench/controllers.md

Per task and controller: fell?, the final and the worst base position and rotation errors. The summary counts the
tasks each tracks, and where each lowers or raises the worst rotation error against the paper's by more than a
degree (the lean of a trot on two diagonal point feet is not actuated, the paper's feedback does not see it).
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from minimal_bench import write_results  # bench/ is on the path when a bench script runs

from pdircol.ocp.task import load_task
from pdircol.planner import plan
from pdircol.tracking import track

ROOT = Path(__file__).resolve().parents[1]
KEYS = ("fell", "base_pos_err_final_m", "base_pos_err_max_m", "base_rot_err_final_deg", "base_rot_err_max_deg")
CONTROLLERS = {"paper": {}, "foot_placement": {"foot_placement": True}, "lqr": {"controller": "lqr"}}
TITLES = {"paper": "paper's controller", "foot_placement": "with foot placement", "lqr": "LQR"}
CHANGE_DEG = 1.0  # a worst rotation error that moves by less is counted as the same


def run(path: Path) -> dict:
    p = plan(load_task(path), progress=False)
    row = {"task": path.stem, "ok": p.ok}
    if p.ok:
        for name, options in CONTROLLERS.items():
            m = track(p, progress=False, plot=False, **options)
            row[name] = {k: m[k] for k in KEYS}
    return row


def _cell(m: dict) -> str:
    return (f"{'FELL, ' if m['fell'] else ''}{100 * m['base_pos_err_final_m']:.1f} cm / "
            f"{m['base_rot_err_final_deg']:.1f} deg (max {m['base_rot_err_max_deg']:.1f} deg)")  # fmt: skip


def summary(rows) -> dict:
    done = [r for r in rows if r["ok"]]
    out = {"tasks": len(rows), "planned": len(done)}
    for c in CONTROLLERS:
        out[f"tracked_{c}"] = sum(not r[c]["fell"] for r in done)
        final = [100 * r[c]["base_pos_err_final_m"] for r in done]
        worst = [r[c]["base_rot_err_max_deg"] for r in done]
        out[f"median_final_cm_{c}"] = statistics.median(final) if done else None
        out[f"median_worst_deg_{c}"] = statistics.median(worst) if done else None
        if c != "paper":
            delta = [r[c]["base_rot_err_max_deg"] - r["paper"]["base_rot_err_max_deg"] for r in done]
            out[f"worst_rotation_lower_{c}"] = sum(d < -CHANGE_DEG for d in delta)
            out[f"worst_rotation_higher_{c}"] = sum(d > CHANGE_DEG for d in delta)
    return out


def markdown(rows, s) -> str:
    lines = ["| task | " + " | ".join(TITLES[c] for c in CONTROLLERS) + " |", "|---|" + "---|" * len(CONTROLLERS)]
    for r in rows:
        cells = [_cell(r[c]) for c in CONTROLLERS] if r["ok"] else ["not planned"] * len(CONTROLLERS)
        lines.append(f"| {r['task']} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"{s['planned']}/{s['tasks']} planned. Without falling, median final base error, median worst "
                 "rotation error:")  # fmt: skip
    for c in CONTROLLERS:
        line = (f"- {TITLES[c]}: {s[f'tracked_{c}']} tracked, {s[f'median_final_cm_{c}']:.2f} cm, "
                f"{s[f'median_worst_deg_{c}']:.2f} deg")  # fmt: skip
        if c != "paper":
            line += (f"; worst rotation error lower than the paper's on {s[f'worst_rotation_lower_{c}']}, higher on "
                     f"{s[f'worst_rotation_higher_{c}']} (by more than {CHANGE_DEG:g} deg)")  # fmt: skip
        lines.append(line)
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
        cells = [_cell(row[c]) for c in CONTROLLERS] if row["ok"] else ["not planned"] * len(CONTROLLERS)
        print(f"{row['task']:30s} " + " | ".join(f"{c}: {x:42s}" for c, x in zip(CONTROLLERS, cells, strict=True)),
              flush=True)  # fmt: skip
    s = summary(rows)
    write_results(rows, s, markdown(rows, s), args.md, args.json)


if __name__ == "__main__":
    main()
