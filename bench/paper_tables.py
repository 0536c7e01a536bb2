"""Solve the paper's motions, execute each in MuJoCo, and print Tables I and II beside the paper's numbers.

python bench/paper_tables.py                          # all motions, markdown to stdout
python bench/paper_tables.py --md bench/paper_tables.md --json bench/paper_tables.json --runs runs/paper
python bench/paper_tables.py walk trot                # a subset (task names in tasks/)
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from pdircol.ocp.task import load_task
from pdircol.planner import plan
from pdircol.sim.simulation import TrackOptions
from pdircol.tracking import track

ROOT = Path(__file__).resolve().parents[1]

# Pardo et al., RSS 2017, Table I (SNOPT) and Table II.
PAPER_TABLE_I = {
    "walk": {"nodes": 36, "phases": 9, "solve_s": 140.33, "iterations": "14/95590", "motion_s": 2.1},
    "trot": {"nodes": 26, "phases": 6, "solve_s": 535.16, "iterations": "296/233144", "motion_s": 2.0},
}
PAPER_TABLE_II = {
    "trot_t1": {"nodes": 22, "phases": 4, "x_min": 0.20, "v_max": 0.49, "motion_s": 1.22},
    "trot_t2": {"nodes": 22, "phases": 4, "x_min": 0.30, "v_max": 0.70, "motion_s": 1.372},
    "trot_t3": {"nodes": 26, "phases": 6, "x_min": 0.60, "v_max": 0.72, "motion_s": 2.0},
}
JUMPS = ["jump_forward", "jump_forward_04", "jump_forward_05", "jump_sideways", "jump_turn"]
BEYOND = ["pace", "bound", "pronk", "anymal_trot", "anymal_jump", "go1_trot", "go1_jump"]
TERRAIN = ["trot_onto_platform", "trot_over_beam", "jump_over_gap", "hop_onto_box", "hop_down_from_box",
           "trot_onto_ramp", "trot_up_stairs", "walk_up_stairs", "trot_up_ramp",
           "anymal_step", "trot_down_ramp", "trot_side_slope", "trot_onto_turned_platform",
           "trot_over_blocks", "trot_over_hills", "walk_over_rough", "jump_over_gap_in_hills"]
ALL = ["walk", "trot", "trot_t1", "trot_t2", "trot_t3", *JUMPS, *BEYOND, *TERRAIN]


def run(name: str, runs: Path) -> dict:
    task = load_task(ROOT / "tasks" / f"{name}.toml")
    out = runs / name
    t0 = time.perf_counter()
    res = plan(task, out=out, progress=False)
    wall = time.perf_counter() - t0
    rep, traj = res.report, res.trajectory
    dense = np.load(out / "trajectory.npz")
    vb = _base_world_speed(dense["q_dense"], dense["v_dense"])
    row = {
        "task": name, "nodes": rep["nodes"], "phases": task.n_phases, "contacts": ",".join(
            "".join("1" if c else "0" for c in m) for m in task.contacts),
        "status": rep["status"], "converged": rep["converged"], "iterations": rep["iterations"],
        "solve_s": rep["solve_time_s"], "build_s": rep["build_time_s"], "wall_s": wall,
        "motion_s": rep["motion_time_s"], "x_final": rep["final_base"]["xyz"][0],
        "y_final": rep["final_base"]["xyz"][1], "yaw_final_deg": rep["final_base"]["rpy_deg"][2],
        "v_max": float(vb.max()), "eta_max": max(rep["checks"]["eta_max_nodes"], rep["checks"]["eta_max_dense"]),
        "flight_s": float(sum(d for d, m in zip(rep["phase_durations_s"], task.contacts, strict=True)
                              if not any(m))),
        "feet_step_x_min": float(min(d[0] for d in rep["feet_displacement_m"].values())),
        "feet_step_x_max": float(max(d[0] for d in rep["feet_displacement_m"].values())),
        "yaw_turned_in_flight_deg": _yaw_in_flight(dense),
        "footprint_yaw_deg": _footprint_yaw(res.robot, dense["q"]),
        "robot": task.robot,
        "rollout_position_m": rep["checks"]["rollout_position_error_max_m"],
        "rollout_velocity_m_s": rep["checks"]["rollout_velocity_error_max_m_s"],
        "accurate": rep["accurate"],
    }  # fmt: skip
    c = rep["checks"]
    if "foot_on_surface_error_max_m" in c:
        row.update(terrain=_terrain_cell(task.terrain), on_surface_m=c["foot_on_surface_error_max_m"],
                   penetration_m=max(c["penetration_max"], c["penetration_max_dense"]),
                   clearance_m=c["swing_clearance_min_m"], body_clearance_m=c.get("body_clearance_min_m"))  # fmt: skip
    if rep["converged"]:
        m = track(out, TrackOptions(), progress=False, plot=True)
        row.update(
            tracked_fell=m["fell"],
            tracked_err_final_m=m["base_pos_err_final_m"],
            tracked_rot_err_final_deg=m["base_rot_err_final_deg"],
            tracked_slip_m=m["foot_slip_max_m"],
        )
    del traj
    return row


def _footprint_yaw(robot, q) -> float:
    """Rotation of the feet's footprint (first-to-last foot diagonal) from the first to the last knot (deg);
    the feet can only turn while off the ground."""
    a, b = (robot.foot_positions(qq) for qq in (q[0], q[-1]))
    d0, d1 = a[0, :2] - a[-1, :2], b[0, :2] - b[-1, :2]
    return float(np.degrees(np.arctan2(d0[0] * d1[1] - d0[1] * d1[0], d0 @ d1)))


def _yaw_in_flight(z) -> float:
    """Yaw change of the base while no foot touches the ground (deg), summed over flights."""
    import pinocchio as pin

    air = ~z["contact_dense"].any(axis=1)
    if not air.any():
        return 0.0
    yaw = np.unwrap([pin.rpy.matrixToRpy(pin.Quaternion(q[3:7]).toRotationMatrix())[2] for q in z["q_dense"]])
    edges = np.flatnonzero(np.diff(np.concatenate([[0], air.astype(int), [0]])))
    return float(np.degrees(sum(yaw[min(b, len(yaw) - 1)] - yaw[max(a - 1, 0)] for a, b in zip(edges[::2],
                                                                                               edges[1::2],
                                                                                               strict=True))))


def _base_world_speed(q, v):
    import pinocchio as pin

    return np.array([np.linalg.norm(pin.Quaternion(qq[3:7]).toRotationMatrix() @ vv[:3]) for qq, vv in zip(q, v,
                     strict=True)])  # fmt: skip


def _terrain_cell(terrain) -> str:
    def turned(b):
        return f", turned {np.degrees(b.yaw):.0f} deg" if b.yaw else ""

    level = [b for b in terrain.boxes if not b.rise]
    if len(level) > 3:  # a height map's blocks: in one phrase
        h, x = [b.height for b in level], [c for b in level for c in b.x]
        parts = [f"{len(level)} blocks {100 * min(h):.0f}-{100 * max(h):.0f} cm high over x={min(x):.2f}-{max(x):.2f}"]
    else:
        parts = [f"box {b.x[1] - b.x[0]:.2f} m long, {100 * b.height:.0f} cm high at x={b.x[0]:.2f}{turned(b)}"
                 for b in level]  # fmt: skip
    parts += [f"ramp of {np.degrees(np.arctan(b.slope)):.0f} deg from {'xy'[b.axis]}={b.span[0]:.2f}"
              + (" (a side slope)" if b.axis else "") + turned(b) for b in terrain.boxes if b.rise]
    parts += [f"gap {g.x[1] - g.x[0]:.2f} m at x={g.x[0]:.3f}" for g in terrain.gaps]
    if terrain.elevation is not None:
        e = terrain.elevation
        parts.append(f"uneven ground {100 * e.z.min():.0f}-{100 * e.z.max():.0f} cm high (elevation map, "
                     f"{100 * e.dx:.0f} cm grid)")
    return "; ".join(parts)


def _fmt_mm(x) -> str:
    return "-" if x is None else f"{1e3 * x:.1f}"


def _fmt(x, spec=".3g"):
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return format(x, spec)
    return str(x)


def _steps(r):
    lo, hi = (round(r[k], 3) + 0.0 for k in ("feet_step_x_min", "feet_step_x_max"))  # + 0.0: no "-0.000"
    return f"{lo:.3f}" if abs(hi - lo) < 5e-4 else f"{lo:.3f} to {hi:.3f}"


def _rollout_cell(r):
    """Executability: the plan's torques integrated from each knot, error at the next (planner issue: <= 5 mm,
    0.05 m/s)."""
    return f"{1e3 * r['rollout_position_m']:.2f} mm / {r['rollout_velocity_m_s']:.3f} m/s"


def _track_cell(r):
    if "tracked_fell" not in r:
        return "not run"
    return ("FELL" if r["tracked_fell"] else "ok") + f", {100 * r['tracked_err_final_m']:.1f} cm"


def _table(title: str, header: list[str], names, rows: dict, cells) -> list[str]:
    """A titled markdown table: one line per task of ``names`` that was run, ``cells(name, row)`` its cells."""
    out = ["", title, "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in [n, *cells(n, rows[n])]) + " |" for n in names if n in rows]
    return out


def markdown(rows: dict) -> str:
    t1 = _table(
        "**Table I** (paper: SNOPT on the authors' machine; ours: IPOPT on this 2-core machine)",
        ["motion", "nodes", "phases", "contact sequence", "solve s (paper)", "solve s (ours)", "iterations (paper)",
         "iterations (ours)", "motion s (paper)", "motion s (ours)", "feet step x m", "rollout pos / vel",
         "MuJoCo track"],
        PAPER_TABLE_I, rows,
        lambda n, r: [r["nodes"], r["phases"], r["contacts"], PAPER_TABLE_I[n]["solve_s"], _fmt(r["solve_s"]),
                      PAPER_TABLE_I[n]["iterations"], r["iterations"], PAPER_TABLE_I[n]["motion_s"],
                      _fmt(r["motion_s"]), _steps(r), _rollout_cell(r), _track_cell(r)],
    )  # fmt: skip
    t2 = _table(
        "**Table II** (trots)",
        ["trot", "nodes", "phases", "x_min m", "max base speed m/s (paper)", "(ours)", "motion s (paper)", "(ours)",
         "feet step x m", "solve s", "rollout pos / vel", "MuJoCo track"],
        PAPER_TABLE_II, rows,
        lambda n, r: [r["nodes"], r["phases"], f"{PAPER_TABLE_II[n]['x_min']:.2f}", PAPER_TABLE_II[n]["v_max"],
                      _fmt(r["v_max"]), PAPER_TABLE_II[n]["motion_s"], _fmt(r["motion_s"]), _steps(r),
                      _fmt(r["solve_s"]), _rollout_cell(r), _track_cell(r)],
    )  # fmt: skip
    t3 = _table(
        "**Jumps** (paper section VI.A.3; no timings in the paper)",
        ["jump", "final x, y m, yaw deg", "flight s", "base yaw in flight deg", "footprint turned deg", "solve s",
         "iterations", "converged", "rollout pos / vel", "MuJoCo track"],
        JUMPS, rows,
        lambda n, r: [f"{r['x_final']:.3f}, {r['y_final']:.3f}, {r['yaw_final_deg']:.1f}", _fmt(r["flight_s"]),
                      f"{r['yaw_turned_in_flight_deg']:.1f}", f"{r['footprint_yaw_deg']:.1f}", _fmt(r["solve_s"]),
                      r["iterations"], _fmt(r["converged"]), _rollout_cell(r), _track_cell(r)],
    )  # fmt: skip
    t4 = _table(
        "**Beyond the paper** (gaits and other robots; each robot with its own limits)",
        ["task", "robot", "nodes", "phases", "feet step x m", "solve s", "iterations", "converged", "rollout pos / vel",
         "MuJoCo track"],
        BEYOND, rows,
        lambda n, r: [r["robot"], r["nodes"], r["phases"], _steps(r), _fmt(r["solve_s"]), r["iterations"],
                      _fmt(r["converged"]), _rollout_cell(r), _track_cell(r)],
    )  # fmt: skip
    t5 = _table(
        "**Terrain** (each from the default guess; feet against the true terrain at knots and 250 Hz samples)",
        ["task", "terrain", "solve s", "iterations", "accurate", "stance foot off its surface mm",
         "penetration mm", "min clearance in the air mm", "legs' and trunk's min clearance mm", "rollout pos / vel",
         "MuJoCo track"],
        TERRAIN, rows,
        lambda n, r: [r["terrain"], _fmt(r["solve_s"]), r["iterations"], _fmt(r["accurate"]),
                      f"{1e3 * r['on_surface_m']:.2f}", f"{1e3 * r['penetration_m']:.2f}",
                      f"{1e3 * r['clearance_m']:.2f}", _fmt_mm(r.get("body_clearance_m")), _rollout_cell(r),
                      _track_cell(r)],
    )  # fmt: skip
    return "\n".join((t1 + t2 + t3 + t4 + t5)[1:]) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tasks", nargs="*", help=f"subset of {', '.join(ALL)}")
    ap.add_argument("--runs", default=str(ROOT / "runs" / "paper"), help="where plans and tracks are written")
    ap.add_argument("--md", help="write the markdown tables here")
    ap.add_argument("--json", help="write the rows as JSON here")
    args = ap.parse_args()
    names = args.tasks or ALL
    rows = {}
    for name in names:
        print(f"solving {name} ...", flush=True)
        rows[name] = run(name, Path(args.runs))
        r = rows[name]
        print(f"  {r['status']}, {r['iterations']} iterations, {r['solve_s']:.2f} s, motion {r['motion_s']:.2f} s, "
              f"track: {_track_cell(r)}", flush=True)  # fmt: skip
    md = markdown(rows)
    print(md)
    if args.md:
        Path(args.md).write_text(md)
    if args.json:
        meta = {"machine": platform.processor() or platform.machine(), "python": platform.python_version()}
        Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
