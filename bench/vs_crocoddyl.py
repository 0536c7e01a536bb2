"""pdircol and Crocoddyl side by side on HyQ: a 0.2 m forward jump and a trot, solved alternately in one run.

python bench/vs_crocoddyl.py                       # 3 repetitions, markdown table
python bench/vs_crocoddyl.py --repeat 5 --json bench/vs_crocoddyl.json

Needs the optional extra: ``pip install -e ".[bench]"`` (crocoddyl 3.2.1, which needs pin 4.0.0).

Crocoddyl's problems are its own ``SimpleQuadrupedalGaitProblem`` (crocoddyl.utils.quadruped: contact dynamics with
Baumgarte stabilisation, friction cones as a penalty cost, fixed timing, Euler steps of 10 ms), with the friction
coefficient set to ours (0.4); the jump is solved by BoxFDDP with the torque box +-120 Nm, the trot by FDDP, as in
Crocoddyl's examples. pdircol solves ``tasks/jump_forward.toml`` and ``tasks/trot.toml`` cold (all refinement rounds).

Both solutions are checked the same way, at every knot with feet on the ground, with pdircol's robot model (the
same example-robot-data HyQ): the largest ``|tau| / 120``; the friction-cone margin ``mu f_z - |f_xy|`` (mu = 0.4)
of the contact forces that explain the motion (``M a + h = S^T tau + Jc^T f``, least squares, ``a`` the solution's
own acceleration); the contact acceleration residual ``|Jc a + Jdot v|`` (0 for rigid contacts); how far a stance
foot slides; the height of a landing foot at touchdown; the cone margin ``mu L_z - |L_xy|`` of the impulses of every
touchdown (eq. 19 from the solution's velocities before and after it, least squares; N s).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from pdircol.model.projected import constraint_jacobian, constraint_jacobian_rate, contact_forces, impact_impulse
from pdircol.model.robot import load_robot
from pdircol.ocp.task import load_task
from pdircol.planner import plan

ROOT = Path(__file__).resolve().parents[1]
FEET = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]
MU, TAU = 0.4, 120.0
DT = 1e-2  # Crocoddyl's step (its examples' value)
CASES = {  # pdircol task, Crocoddyl problem (its examples' parameters, the jump forward instead of sideways)
    "jump 0.2 m": ("jump_forward", "BoxFDDP",
                   lambda g, x0: g.createJumpingProblem(x0, 0.15, [0.2, 0.0, 0.0], DT, 10, 20)),
    "trot": ("trot", "FDDP", lambda g, x0: g.createTrottingProblem(x0, 0.15, 0.1, DT, 25, 2)),
}


def impulse_margin(r, impacts) -> float:
    """The smallest ``mu L_z - |L_xy|`` over the impulses of ``impacts``: ``(q, v-, v+, mask after)`` each."""
    out = np.inf
    for q, vm, vp, mask in impacts:
        lam = impact_impulse(r, q, vm, vp, mask)
        out = min(out, float(np.min(MU * lam[:, 2] - np.hypot(lam[:, 0], lam[:, 1]))))
    return out


def check(r, Q, V, U, A, masks) -> dict:
    """The common checks of a solution: knots ``Q, V, U, A`` (accelerations) and contact ``masks`` per knot."""
    margin, resid, slide, td, anchor = np.inf, 0.0, 0.0, 0.0, {}
    for k, mask in enumerate(masks):
        P = r.foot_positions(Q[k])
        for j in range(len(FEET)):
            if not mask[j]:
                anchor.pop(j, None)
                continue
            if j not in anchor:  # a touchdown (or the start)
                anchor[j] = P[j].copy()
                if k > 0:
                    td = max(td, abs(float(P[j, 2])))
            slide = max(slide, float(np.linalg.norm(P[j, :2] - anchor[j][:2])))
        if any(mask):
            f = contact_forces(r, Q[k], V[k], U[k], A[k], mask)
            margin = min(margin, float(np.min(MU * f[:, 2] - np.hypot(f[:, 0], f[:, 1]))))
            Jc = constraint_jacobian(r, Q[k], mask)
            resid = max(resid, float(np.abs(Jc @ A[k] + constraint_jacobian_rate(r, Q[k], V[k], mask) @ V[k]).max()))
    return {"torque_ratio_max": float(np.abs(U).max() / TAU), "cone_margin_min_N": margin,
            "contact_acc_residual_max": resid, "stance_slide_max_m": slide, "touchdown_height_max_m": td}  # fmt: skip


def run_crocoddyl(r, name, solver_name, make) -> dict:
    import crocoddyl
    from crocoddyl.utils.quadruped import SimpleQuadrupedalGaitProblem

    t0 = time.perf_counter()
    gait = SimpleQuadrupedalGaitProblem(r.model.copy(), *FEET)
    gait.mu = MU
    gait.rmodel.referenceConfigurations["standing"] = r.q_stand.copy()
    x0 = np.concatenate([r.q_stand, np.zeros(r.nv)])
    gait.rmodel.defaultState = x0
    problem = make(gait, x0)
    if solver_name == "BoxFDDP":
        for m in problem.runningModels:
            if m.nu == r.nu:  # not the impulse models of the touchdowns
                m.u_lb, m.u_ub = -TAU * np.ones(r.nu), TAU * np.ones(r.nu)
    solver = getattr(crocoddyl, f"Solver{solver_name}")(problem)
    xs = [x0] * (problem.T + 1)
    us = problem.quasiStatic([x0] * problem.T)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    converged = solver.solve(xs, us, 200, False)
    solve_s = time.perf_counter() - t0
    X = np.array(solver.xs)
    Q, V, U, A, masks, impacts = [], [], [], [], [], []
    for i, m in enumerate(problem.runningModels):
        if m.nu != r.nu:  # a touchdown's impulse model: no time passes, no torque
            active = set(m.impulses.active_set)
            after = tuple(f"{f}_impulse" in active for f in FEET)
            impacts.append((X[i, : r.nq], X[i, r.nq :], X[i + 1, r.nq :], after))
            continue
        Q.append(X[i, : r.nq])
        V.append(X[i, r.nq :])
        U.append(np.asarray(solver.us[i]))
        A.append((X[i + 1, r.nq :] - X[i, r.nq :]) / DT)  # semi-implicit Euler: v+ = v + a dt
        active = set(m.differential.contacts.active_set)
        masks.append(tuple(f"{f}_contact" in active for f in FEET))
    Q, V, U, A = map(np.array, (Q, V, U, A))
    return {"tool": f"Crocoddyl {solver_name}", "converged": bool(converged), "iterations": int(solver.iter),
            "solve_s": solve_s, "build_s": build, "final_x": float(X[-1, 0]),
            "impulse_margin_min_Ns": impulse_margin(r, impacts), **check(r, Q, V, U, A, masks)}  # fmt: skip


def run_pdircol(r, task_name) -> dict:
    task = load_task(ROOT / "tasks" / f"{task_name}.toml")
    p = plan(task, progress=False)
    tr = p.trajectory
    S, F, _ = tr.knot_rates()
    masks = [tr.contacts[ph] for ph in tr.phase]
    out = check(r, tr.q, tr.v, tr.tau, F[:, r.nv :], masks)
    impacts = [(tr.q[k + 1], tr.v[k], tr.v[k + 1], tr.contacts[tr.phase[k + 1]]) for k in tr.landings()]
    out["impulse_margin_min_Ns"] = impulse_margin(r, impacts)
    return {"tool": "pdircol (IPOPT)", "converged": p.ok, "iterations": p.report["iterations"],
            "solve_s": p.report["solve_time_s"], "build_s": p.report.get("build_time_s", 0.0),
            "final_x": float(tr.q[-1, 0]), **out}  # fmt: skip


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3, help="solves of each problem by each tool (alternating)")
    ap.add_argument("--json", help="write every solve and the medians here")
    args = ap.parse_args()
    r = load_robot("hyq", FEET, torque_limit=TAU)
    runs = []
    for case, (task_name, solver_name, make) in CASES.items():
        for i in range(args.repeat):
            for tool in ("pdircol", "crocoddyl"):
                row = run_pdircol(r, task_name) if tool == "pdircol" else run_crocoddyl(r, case, solver_name, make)
                row |= {"case": case, "repeat": i}
                runs.append(row)
                print(f"{case:10s} {row['tool']:18s} {row['iterations']:4d} it {row['solve_s']:6.2f} s", flush=True)
    keys = ("converged", "iterations", "final_x", "torque_ratio_max", "cone_margin_min_N", "contact_acc_residual_max",
            "stance_slide_max_m", "touchdown_height_max_m", "impulse_margin_min_Ns")  # fmt: skip
    table = ["| problem | tool | solve s (median) | iterations | final x m | max tau / 120 Nm | cone margin min N "
             "| contact acc. residual m/s^2 | stance foot slide mm | touchdown height mm "
             "| impulse cone margin min N s |",
             "|---" * 11 + "|"]
    summary = []
    for case in CASES:
        for tool in sorted({row["tool"] for row in runs if row["case"] == case}, reverse=True):
            rows = [row for row in runs if row["case"] == case and row["tool"] == tool]
            med = statistics.median(row["solve_s"] for row in rows)
            last = rows[-1]
            summary.append({"case": case, "tool": tool, "solve_s_median": med} | {k: last[k] for k in keys})
            table.append(f"| {case} | {tool} | {med:.3f} | {last['iterations']} | {last['final_x']:.3f} | "
                         f"{last['torque_ratio_max']:.2f} | {last['cone_margin_min_N']:.1f} | "
                         f"{last['contact_acc_residual_max']:.2g} | {1e3 * last['stance_slide_max_m']:.2f} | "
                         f"{1e3 * last['touchdown_height_max_m']:.2f} | "
                         f"{last['impulse_margin_min_Ns']:.2f} |")  # fmt: skip
    print("\n".join(table))
    if args.json:
        meta = {"python": platform.python_version(), "pinocchio": pin.__version__, "repeat": args.repeat}
        Path(args.json).write_text(json.dumps({"meta": meta, "summary": summary, "runs": runs}, indent=2) + "\n")


if __name__ == "__main__":
    main()
