"""Minimal tasks as a user writes them (robot, contacts, goal, torque/friction limits; nothing tuned): does every
plan come out accurate, fast, and executable in MuJoCo?

python bench/minimal_bench.py                                   # bench/minimal_tasks/*.toml, plan only
python bench/minimal_bench.py --track --json bench/minimal_bench.json --md bench/minimal_bench.md
python bench/minimal_bench.py bench/minimal_tasks/hyq_trot_*.toml --track

Per task: status (accurate within the default tolerance?), refinement rounds, knots, total IPOPT iterations and
solve time over all rounds, the worst interval's rollout error, and with ``--track`` the MuJoCo run under the
whole-body controller (fell?, final base error). The summary line gives the acceptance numbers of the accuracy
issue: share accurate, median and worst solve time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from pdircol.ocp.task import load_task
from pdircol.planner import plan
from pdircol.sim.simulation import TrackOptions
from pdircol.tracking import track

ROOT = Path(__file__).resolve().parents[1]
TRACK_ERROR_LIMIT_M = 0.05  # acceptance: final base error in MuJoCo


def run(path: Path, runs: Path, do_track: bool) -> dict:
    task = load_task(path)
    out = runs / task.name
    t0 = time.perf_counter()
    res = plan(task, out=out, progress=False)
    wall = time.perf_counter() - t0
    rep = res.report
    c = rep["checks"]
    flights = [d for d, m in zip(rep["phase_durations_s"], task.contacts, strict=True) if not any(m)]
    row = {
        "task": task.name, "robot": task.robot, "phases": task.n_phases, "status": rep["status"],
        "accurate": rep["accurate"], "rounds": len(rep["refinement"]), "knots": rep["nodes"],
        "iterations": rep["iterations"], "solve_s": rep["solve_time_s"], "build_s": rep["build_time_s"],
        "wall_s": wall, "motion_s": rep["motion_time_s"], "min_phase_s": min(rep["phase_durations_s"]),
        "flight_s": min(flights) if flights else None,
        "rollout_position_mm": 1e3 * c["rollout_position_error_max_m"],
        "rollout_velocity_m_s": c["rollout_velocity_error_max_m_s"],
        "rollout_joint_velocity_rad_s": c["rollout_joint_velocity_error_max_rad_s"],
        "final_xyz": rep["final_base"]["xyz"], "final_yaw_deg": rep["final_base"]["rpy_deg"][2],
        "refinement": [{k: r[k] for k in ("round", "knots", "iterations", "solve_time_s", "max_error_ratio")}
                       for r in rep["refinement"]],
    }  # fmt: skip
    if do_track and rep["converged"]:
        m = track(out, TrackOptions(), progress=False, plot=False)
        row.update(tracked_fell=m["fell"], tracked_err_final_m=m["base_pos_err_final_m"],
                   tracked_rot_err_final_deg=m["base_rot_err_final_deg"],
                   tracked_slip_m=m["foot_slip_max_m"])  # fmt: skip
    return row


def tracked_ok(row) -> bool | None:
    if "tracked_fell" not in row:
        return None
    return (not row["tracked_fell"]) and row["tracked_err_final_m"] <= TRACK_ERROR_LIMIT_M


def summary(rows) -> dict:
    t = np.array([r["solve_s"] for r in rows])
    tracked = [tracked_ok(r) for r in rows if tracked_ok(r) is not None]
    return {
        "tasks": len(rows),
        "accurate": sum(bool(r["accurate"]) for r in rows),
        "accurate_share": float(np.mean([bool(r["accurate"]) for r in rows])),
        "solve_s_median": float(np.median(t)), "solve_s_max": float(t.max()),
        "iterations_median": float(np.median([r["iterations"] for r in rows])),
        "rounds_median": float(np.median([r["rounds"] for r in rows])),
        "tracked": len(tracked), "tracked_ok": int(sum(tracked)),
    }  # fmt: skip


def markdown(rows, s) -> str:
    head = ["task", "status", "rounds", "knots", "iterations", "solve s", "motion s", "shortest phase s",
            "rollout mm / m/s / rad/s", "MuJoCo track"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        ok = tracked_ok(r)
        trk = "-" if ok is None else (f"{'ok' if ok else 'FAILED'}, {100 * r['tracked_err_final_m']:.1f} cm"
                                      + (" (fell)" if r.get("tracked_fell") else ""))  # fmt: skip
        cells = [r["task"], r["status"], r["rounds"], r["knots"], r["iterations"], f"{r['solve_s']:.2f}",
                 f"{r['motion_s']:.2f}", f"{r['min_phase_s']:.2f}",
                 f"{r['rollout_position_mm']:.2f} / {r['rollout_velocity_m_s']:.3f} / "
                 f"{r['rollout_joint_velocity_rad_s']:.2f}", trk]  # fmt: skip
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    lines.append("")
    text = (f"{s['accurate']}/{s['tasks']} accurate (exit 0); solve time median {s['solve_s_median']:.2f} s, "
            f"worst {s['solve_s_max']:.2f} s; median {s['iterations_median']:.0f} iterations in "
            f"{s['rounds_median']:.0f} rounds")  # fmt: skip
    if s["tracked"]:
        text += (f"; {s['tracked_ok']}/{s['tracked']} track in MuJoCo without falling, final base error <= "
                 f"{100 * TRACK_ERROR_LIMIT_M:.0f} cm")  # fmt: skip
    lines.append(text)
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tasks", nargs="*", help="task files (default: bench/minimal_tasks/*.toml)")
    ap.add_argument("--track", action="store_true", help="also execute every plan in MuJoCo")
    ap.add_argument("--json", help="write rows and summary as JSON")
    ap.add_argument("--md", help="write the markdown table")
    ap.add_argument("--runs", help="keep the run directories here (default: a temporary directory)")
    args = ap.parse_args()
    paths = [Path(p) for p in args.tasks] or sorted((ROOT / "bench" / "minimal_tasks").glob("*.toml"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(args.runs) if args.runs else Path(tmp)
        for path in paths:
            row = run(path, runs, args.track)
            rows.append(row)
            ok = tracked_ok(row)
            line = (f"{row['task']:22s} {row['status']:17s} rounds {row['rounds']} knots {row['knots']:3d} "
                    f"it {row['iterations']:4d} solve {row['solve_s']:6.2f} s  rollout "
                    f"{row['rollout_position_mm']:5.2f} mm {row['rollout_velocity_m_s']:.3f} m/s "
                    f"{row['rollout_joint_velocity_rad_s']:.2f} rad/s")  # fmt: skip
            if ok is not None:
                line += f"  track {'ok' if ok else 'FAILED'} {100 * row['tracked_err_final_m']:.1f} cm"
            print(line, flush=True)
    s = summary(rows)
    write_results(rows, s, markdown(rows, s), args.md, args.json)


def write_results(rows, s: dict, md: str, md_path: str | None, json_path: str | None) -> None:
    """Print the markdown's summary line; write the table to ``md_path`` and ``{meta, summary, rows}`` to
    ``json_path`` (each if given). Shared by the bench scripts that plan and track task files."""
    print(md.splitlines()[-1])
    if md_path:
        Path(md_path).write_text(md)
    if json_path:
        meta = {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count()}
        Path(json_path).write_text(json.dumps({"meta": meta, "summary": s, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
