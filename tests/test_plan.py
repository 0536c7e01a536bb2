"""End to end: the shipped forward jump solves and its plan is physically consistent and executable."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pdircol.accuracy import rollout_errors
from pdircol.planner import plan, verify
from pdircol.solvers.ipopt import _Problem

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def jump(jump_plan):
    return jump_plan


def test_jump_converges_and_is_constraint_consistent(jump):
    res, out = jump
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "Solve_Succeeded" and rep["converged"]
    c = rep["checks"]
    assert c["eta_max_nodes"] <= 1e-8 and c["eta_max_dense"] <= 1e-8
    assert c["stance_foot_drift_max"] <= 1e-3
    assert c["stance_foot_speed_max"] <= 5e-3
    assert c["friction_cone_margin_min"] >= 0.0
    assert c["penetration_max"] <= 1e-4 + 1e-9
    assert c["torque_abs_max"] <= 120.0 + 1e-6
    # a real jump: the flight lasts >= 0.1 s, every foot lands >= 0.2 m ahead, the body ends at rest on the goal
    assert rep["phase_durations_s"][1] >= 0.1 - 1e-6
    for d in rep["feet_displacement_m"].values():
        assert d[0] >= 0.2 - 2e-3 and abs(d[1]) < 5e-3
    assert rep["final_base"]["xyz"][0] >= 0.2 - 1e-6
    assert abs(rep["final_base"]["rpy_deg"][2]) < 1e-3
    # at rest: the base velocity is fixed to 0; the joints' follows from the still stance feet
    v_end = np.load(out / "trajectory.npz")["v"][-1]
    assert np.all(v_end[:6] == 0) and np.abs(v_end[6:]).max() < 1e-2


def test_final_velocities_are_not_fixed_twice(jump):
    """The stance constraints already hold ``Jc v`` at zero at the last knot (the impact sets it, the projected
    dynamics keep it): fixing the joints' velocities too (12 against the 6 ``Jc v = 0`` leaves) made nearly
    dependent equality rows. At the jump's solution the active constraints' smallest singular value (scaled, of a
    largest ~100) was 4e-5; it must stay well away from that."""
    res, _ = jump
    tr, y = res.transcription, res.solve.y
    st = tr.constraint_structure()
    eq = st.lo == st.hi
    scale = _Problem(tr, y, False).scale  # IPOPT's variables
    z, lb, ub = y / scale, tr.lb / scale, tr.ub / scale
    free_cols = ~((np.abs(z - lb) < 1e-7) | (np.abs(z - ub) < 1e-7))  # variables on their bounds: out
    J = np.zeros((st.m, tr.n))
    J[st.rows, st.cols] = tr.constraint_jacobian(y) * scale[st.cols]
    s = np.linalg.svd(J[eq][:, free_cols], compute_uv=False)
    assert s[-1] > 1e-5 * s[0]  # 4e-5 of 113 with the joints' velocities fixed, 6e-3 of 118 now


def test_jump_is_executable_by_the_constrained_dynamics(jump):
    """Integrating Pinocchio's constrained dynamics with the plan's torques reaches every next knot."""
    res, _ = jump
    err = rollout_errors(res.trajectory, substeps=20).worst()
    assert err["position_m"] <= 5e-3
    assert err["linear_velocity_m_s"] <= 0.05


def test_a_lifting_foot_leaves_unloaded(jump):
    """At the last knot before a foot lifts (the jump's take-off: all four) its force is vertical and at most
    ``limits.liftoff_force`` (section VI.A.1; the ``liftoff_tangential`` rows pin the tangential part)."""
    res, _ = jump
    traj = res.trajectory
    _, _, lam = traj.knot_rates()
    lifted = 0
    for k in np.flatnonzero(np.diff(traj.phase) == 1):
        old, new = (np.asarray(traj.contacts[traj.phase[i]], dtype=bool) for i in (k, k + 1))
        f = lam[k]  # the old phase's stance feet, in order
        for j in np.flatnonzero(old & ~new):
            fj = f[np.flatnonzero(old).tolist().index(j)]
            assert np.hypot(fj[0], fj[1]) <= 1e-6  # N
            assert 0.0 < fj[2] <= res.task.liftoff_force + 1e-6
            lifted += 1
    assert lifted == 4


def test_trajectory_file_follows_the_interface(jump):
    res, out = jump
    z = np.load(out / "trajectory.npz")
    r = res.robot
    n = len(z["t"])
    assert z["q"].shape == (n, r.nq) and z["v"].shape == (n, r.nv) and z["tau"].shape == (n, r.nu)
    assert z["contact"].shape == (n, 4) and z["contact"].dtype == bool
    np.testing.assert_allclose(np.linalg.norm(z["q"][:, 3:7], axis=1), 1.0, atol=1e-12)
    # a switch: two knots with the same time, old contact set then new one
    sw = np.flatnonzero(np.diff(z["t"]) == 0)
    assert len(sw) == 2
    for k in sw:
        assert z["phase"][k + 1] == z["phase"][k] + 1
        np.testing.assert_allclose(z["q"][k], z["q"][k + 1], atol=1e-9)
    # 250 Hz dense samples; forces only on stance feet
    assert np.allclose(np.diff(z["t_dense"])[:-1], 1 / 250)
    f = z["forces_dense"]
    assert np.all(f[~z["contact_dense"]] == 0) and np.all(f[z["contact_dense"]][:, 2] > 0)
    assert (out / "trajectory.csv").read_text().startswith("t,q_x")


def test_goal_equilibrium_ends_without_acceleration(jump, tmp_path):
    """``goal.equilibrium = true``: the last knot is a static equilibrium (without it the trot ends at rest but
    accelerating, e.g. 2.2 m/s^2 up): base acceleration 0, so the forces carry exactly the weight."""
    res, _ = jump
    task = dataclasses.replace(res.task, equilibrium=True)
    eq = plan(task, out=tmp_path, progress=False)
    assert eq.solve.converged
    _, F, lam = eq.trajectory.knot_rates()
    nv = eq.robot.nv
    assert np.abs(F[-1, nv : nv + 6]).max() < 1e-6
    weight = eq.robot.mass * np.linalg.norm(eq.robot.model.gravity.linear)
    np.testing.assert_allclose(lam[-1][:, 2].sum(), weight, rtol=1e-3)
    # without the option the shipped jump ends at rest but accelerating
    _, F0, _ = res.trajectory.knot_rates()
    assert np.abs(F0[-1, nv : nv + 6]).max() > 1e-2


def test_warm_start_from_own_solution_is_fast(jump, tmp_path):
    """From its own trajectory.npz (no multipliers in the file) a plan is re-solved at once: the start meets every
    constraint of the zero-cost task, so IPOPT starts from zero multipliers at a KKT point."""
    res, out = jump
    again = plan(res.task, out=tmp_path, warm_start=str(out / "trajectory.npz"), progress=False)
    assert again.solve.converged and again.solve.iterations == 0
    np.testing.assert_allclose(again.trajectory.q, res.trajectory.q, atol=1e-12)


def test_zero_multipliers_for_a_warm_start_of_a_zero_cost_task(jump):
    """A zero-cost task's multipliers are zero at each of its solutions: a warm start on the previous plan's phases
    gets zeros of the NLP's sizes, whether it solves the task (the same goal) or a task near it (the goal moved, which
    until stop 32 got none and took 24 iterations from the file against 12 from memory); with a cost, none."""
    from pdircol.planner import build, zero_cost_multipliers
    from pdircol.solvers.ipopt import feasible_point

    res, _ = jump
    tr = res.transcription
    m = zero_cost_multipliers(tr)
    assert m is not None and not any(np.any(v) for v in m.values())
    assert len(m["g"]) == tr.constraint_structure().m and len(m["x_L"]) == tr.n and len(m["x_U"]) == tr.n
    assert feasible_point(tr, res.solve.y, 1e-8) is not None
    goal = {**res.task.goal, "x": (res.trajectory.q[-1, 0] + 0.01, np.inf)}  # the goal moved past the plan
    _, moved = build(dataclasses.replace(res.task, goal=goal), res.mesh)
    assert feasible_point(moved, res.solve.y, 1e-8) is None  # a re-plan: the start does not solve it
    m = zero_cost_multipliers(moved)
    assert m is not None and not any(np.any(v) for v in m.values())
    _, costly = build(dataclasses.replace(res.task, cost={"torque": 1e-6}), res.mesh)
    assert zero_cost_multipliers(costly) is None


def test_a_warm_start_is_a_replan_only_from_a_plan_of_the_same_contacts(jump):
    """Zero multipliers and the first split are for the previous plan of the task's contact sequence (from memory
    or from its file); a plan of other contacts with as many phases is only a guess."""
    from pdircol.planner import start_from

    res, out = jump
    f = out / "trajectory.npz"
    assert start_from(res.task, res.robot, res)[2] and start_from(res.task, res.robot, f)[2]
    other = dataclasses.replace(res.task, contacts=[(True,) * 4, (False,) * 4, (True, True, False, True)])
    assert not start_from(other, res.robot, res)[2] and not start_from(other, res.robot, f)[2]
    longer = dataclasses.replace(res.task, contacts=list(res.task.contacts) + [(True,) * 4], knots=None)
    assert not start_from(longer, res.robot, f)[2]


def test_a_replan_starts_from_its_file_as_from_memory(jump, tmp_path):
    """The goal moved by 2 cm, re-planned from the plan in memory and from its trajectory.npz: the same start (the
    same mesh, knots and zero multipliers), hence the same iterations and the same plan; both solve the new task
    accurately."""
    res, out = jump
    goal = {**res.task.goal, "x": (res.task.goal["x"][0] + 0.02, np.inf)}
    moved = dataclasses.replace(res.task, goal=goal)
    memory = plan(moved, warm_start=res, progress=False)
    files = plan(moved, warm_start=str(out / "trajectory.npz"), progress=False)
    assert memory.ok and files.ok
    assert memory.report["iterations"] == files.report["iterations"]
    assert [r["knots"] for r in memory.rounds] == [r["knots"] for r in files.rounds]
    np.testing.assert_allclose(files.trajectory.q, memory.trajectory.q, atol=1e-6)
    assert memory.trajectory.q[-1, 0] >= 0.22 - 1e-6


def test_a_replan_in_memory_takes_the_plans_robot_when_the_task_loads_the_same(jump):
    """The same model, standing pose, torque limits and feet (or none named): the re-plan takes the previous plan's
    :class:`Robot` instead of loading the model again; other torque limits or feet load their own."""
    from pdircol.planner import same_robot

    res, _ = jump
    again = plan(res.task, warm_start=res, progress=False)
    assert again.robot is res.robot and again.solve.iterations == 0
    assert same_robot(res.task, dataclasses.replace(res.task, feet=[]))
    assert not same_robot(res.task, dataclasses.replace(res.task, torque=100.0))
    assert not same_robot(res.task, dataclasses.replace(res.task, feet=list(res.task.feet)[::-1]))
    assert not same_robot(res.task, dataclasses.replace(res.task, robot="anymal"))
    weaker = plan(dataclasses.replace(res.task, torque=119.0), warm_start=res, progress=False)
    assert weaker.robot is not res.robot and np.all(weaker.robot.tau_limit == 119.0)


def test_a_replan_first_splits_the_intervals_near_the_tolerance(jump):
    """A re-plan whose start does not solve its task first splits the intervals whose error at the start is above
    ``REPLAN_SPLIT_MARGIN`` of the tolerance (the plan moves and they would end past it); the same goal splits
    nothing and takes 0 iterations."""
    from pdircol.refinement import REPLAN_SPLIT_MARGIN, interval_ratios, split_near_tolerance

    res, _ = jump
    ratio = interval_ratios(res.task, res.trajectory, res.errors)
    assert ratio.max() <= 1.0
    tr, y, n = split_near_tolerance(res.transcription, res.solve.y, margin=1.0)  # accurate: nothing to split
    assert n == 0 and tr is res.transcription and y is res.solve.y
    tr, y, n = split_near_tolerance(res.transcription, res.solve.y)
    near = int(np.sum(ratio > REPLAN_SPLIT_MARGIN))
    assert near >= 1 and n == near and tr.layout.n_intervals == res.transcription.layout.n_intervals + near
    assert len(y) == tr.n
    # from the plan's own rollout errors (what a re-plan from memory passes): the same split, without a rollout
    tr_own, y_own, n_own = split_near_tolerance(res.transcription, res.solve.y, errors=res.errors)
    assert n_own == n and tr_own.mesh.knots == tr.mesh.knots and np.array_equal(y_own, y)
    # the old knots are kept: every knot of the plan is a knot of the split start
    S_old, S_new = res.transcription.split(res.solve.y)[0], tr.split(y)[0]
    assert all(np.min(np.abs(S_new - s).max(axis=1)) == 0.0 for s in S_old)
    goal = {**res.task.goal, "x": (res.task.goal["x"][0] + 0.02, np.inf)}
    moved = plan(dataclasses.replace(res.task, goal=goal), warm_start=res, progress=False)
    assert moved.ok and moved.rounds[0]["split"] == near
    assert moved.rounds[0]["knots"] == res.mesh.n_instants + near
    same = plan(res.task, warm_start=res, progress=False)
    assert same.ok and same.rounds[0]["split"] == 0 and same.solve.iterations == 0
    assert same.rounds[0]["knots"] == res.mesh.n_instants


def test_a_zero_cost_solve_stops_at_a_kkt_point_with_zero_multipliers(jump):
    """Without a cost the first iterate that meets every bound and constraint (to constr_viol_tol) is a KKT point with
    zero multipliers: the solve stops there, earlier than IPOPT's own test, at a point as feasible. With a cost, or
    with ``stop_when_feasible = false``, IPOPT's own test decides. (The comparison is on trot_t1's first round, 13
    against 15 iterations: on the jump both now stop at the same iterate, 17, since the lift-off's tangential rows
    took the cone's apex out of its take-off.)"""
    from pdircol.ocp.task import load_task
    from pdircol.planner import build, solver_options
    from pdircol.solvers.ipopt import solve

    res, _ = jump
    assert res.report["termination"] == "feasible" and all(r["termination"] == "feasible" for r in res.rounds)
    trot = load_task(ROOT / "tasks" / "trot_t1.toml")
    _, tr = build(trot)  # its first round's NLP, solved from the default guess
    y0 = tr.initial_guess()
    early = solve(tr, y0=y0, options=solver_options(trot), progress=False)
    assert early.termination == "feasible" and early.status == "Solve_Succeeded" and early.converged
    assert early.constraint_violation <= 1e-8
    assert tr.constraint_structure().violation(tr.constraint_values(early.y)) <= 1e-8
    assert np.all(early.y >= tr.lb) and np.all(early.y <= tr.ub)
    assert not any(np.any(v) for v in early.multipliers.values())
    task = dataclasses.replace(trot, solver={**trot.solver, "stop_when_feasible": False})
    _, tr_full = build(task)
    full = solve(tr_full, y0=y0, options=solver_options(task), progress=False)
    assert full.termination == "tolerance" and full.status == "Solve_Succeeded"
    assert full.iterations > early.iterations
    assert full.constraint_violation <= 1e-8
    _, costly = build(dataclasses.replace(trot, cost={"torque": 1e-6}))
    assert _Problem(costly, y0, progress=False, feasible_tol=1e-8).feasible_tol is None


def test_a_plan_moved_with_its_start_is_a_plan(jump):
    """Flat ground: a re-plan from a start 3 cm ahead and turned 5 deg (goal moved alike, y free) starts from the
    previous plan moved rigidly with its start, which solves it exactly (0 iterations), and agrees with it."""
    res, _ = jump
    goal = {**res.task.goal, "x": (0.2 + 0.03 * np.cos(np.radians(5.0)) - 1e-3, np.inf), "yaw_deg": (5.0, 5.0)}
    goal.pop("y")
    moved = dataclasses.replace(res.task, start=(0.03, 0.0, 5.0), goal=goal)
    again = plan(moved, warm_start=res, progress=False)
    assert again.ok and again.solve.iterations == 0
    c, s = np.cos(np.radians(5.0)), np.sin(np.radians(5.0))
    xy = res.trajectory.q[-1, :2]
    np.testing.assert_allclose(again.trajectory.q[-1, :2], [0.03 + c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]],
                               atol=1e-9)  # fmt: skip
    np.testing.assert_allclose(again.trajectory.q[:, 7:], res.trajectory.q[:, 7:], atol=1e-12)


def test_cli_plan_prints_progress(tmp_path):
    task = ROOT / "tasks" / "jump_forward.toml"
    proc = subprocess.run(
        [sys.executable, "-m", "pdircol.cli", "plan", str(task), "--out", str(tmp_path), "--max-iter", "5"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert "inf_pr" in proc.stderr and proc.stderr.count("\n") > 5
    assert proc.returncode == 1 and (tmp_path / "report.json").is_file()
    # not converged: what is still violated, worst first, in the report and in one line
    found = json.loads((tmp_path / "report.json").read_text())["violations"]
    assert found and {"constraint", "violation", "unit", "phase", "time_s"} <= set(found[0])
    assert f"pdircol: still violated: {found[0]['constraint']} by " in proc.stderr


def test_checks_report_plans_that_break_them(jump):
    """Negative controls: each check flags a plan changed to break it, and the rollout sees wrong torques."""
    res, _ = jump
    traj = res.trajectory
    ok = traj.checks(0.4)
    assert ok["friction_cone_margin_min"] >= 0 and ok["penetration_max"] < 1e-4 and ok["torque_limit_ratio_max"] <= 1
    assert traj.checks(0.01)["friction_cone_margin_min"] < -1.0  # the same forces in a narrower cone
    low = dataclasses.replace(traj, q=traj.q.copy())
    low.q[:, 2] -= 0.01  # the whole motion 1 cm lower: the feet go 1 cm into the ground
    assert low.checks(0.4)["penetration_max"] == pytest.approx(0.01, abs=1e-4)
    slid = dataclasses.replace(traj, q=traj.q.copy())
    slid.q[3, 0] += 0.005  # a stance knot's base 5 mm ahead: its stance feet leave their touchdown points
    assert slid.checks(0.4)["stance_foot_drift_max"] > 4e-3
    strong = dataclasses.replace(traj, tau=2.0 * traj.tau)
    assert strong.checks(0.4)["torque_limit_ratio_max"] > 1.0
    # joint speeds within HyQ's 12 rad/s at knots and midpoints (MidpointJointVelocity), so at 250 Hz up to the
    # spline's small overshoot between them; faster than the limit breaks it
    assert ok["joint_velocity_limit_ratio_max"] <= 1.02
    # the landing's impulses in the friction cone (ImpulseFriction), up to the cone's smoothing; a narrower one not
    from pdircol.model.friction import IMPULSE_EPS

    assert ok["impulse_cone_margin_min"] >= -IMPULSE_EPS
    assert traj.checks(0.05)["impulse_cone_margin_min"] < -0.05
    from pdircol.ocp.transcription import Transcription

    off = Transcription(dataclasses.replace(res.task, impulse_friction=False), res.robot).constraint_structure().names
    assert "impulse_friction" not in off and "impulse_friction" in res.transcription.constraint_structure().names
    fast = dataclasses.replace(traj, v=2.0 / ok["joint_velocity_limit_ratio_max"] * traj.v)  # twice the limit
    assert fast.checks(0.4)["joint_velocity_limit_ratio_max"] > 1.2
    plan = dataclasses.replace(res, trajectory=dataclasses.replace(traj, tau=1.05 * traj.tau))
    v = verify(plan)  # 5 % more torque than planned: the robot no longer reaches the next knots
    assert not v["accurate"] and v["rollout_position_error_max_m"] > res.task.accuracy.position


@pytest.mark.slow
def test_sigint_stops_a_solve_cleanly_and_keeps_the_older_plan(tmp_path):
    """Ctrl-C at 20 random moments of the largest shipped plan (149 knots: the build, IPOPT's initialization, its
    iterations): exit 130 within a second every time, the earlier plan in --out untouched, the best iterate beside
    it (measured 0.06-0.63 s; before MUMPS skipped its MC64 matching and the interrupted iterate its rollout, up to
    1.1 s). A Ctrl-C 0.25 s after the start (modules still importing) once ended with exit -2 after printing
    'pdircol: interrupted' (CPython's own SIGINT exit, :func:`pdircol.cli.entry`); now 130 too."""
    import signal
    import time

    out = tmp_path / "run"
    out.mkdir()
    (out / "report.json").write_text('{"status": "an older, good plan"}')
    waits = []
    for delay in np.random.default_rng(0).uniform(0.2, 3.0, 20):
        p = subprocess.Popen([sys.executable, "-m", "pdircol.cli", "plan", str(ROOT / "tasks" / "walk_up_stairs.toml"),
                              "--out", str(out), "-q"], stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        time.sleep(delay)
        t0 = time.perf_counter()
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
        waits.append(time.perf_counter() - t0)
        assert waits[-1] < 1.0 and p.returncode == 130, (delay, waits[-1], err)
        assert "interrupted" in err and "Traceback" not in err
        assert (out / "report.json").read_text() == '{"status": "an older, good plan"}'
    stopped = json.loads((tmp_path / "run.interrupted" / "report.json").read_text())
    assert stopped["interrupted"] == "SIGINT" and not stopped["converged"]


def test_a_ctrl_c_during_the_imports_is_not_lost(tmp_path, monkeypatch):
    """A Ctrl-C while a command's modules import is held until they are imported, then raised (CPython can swallow
    a KeyboardInterrupt raised inside an import: once in 40 Ctrl-Cs the stairs plan then ran to its end)."""
    from pdircol import cli

    (tmp_path / "slow_module_for_ctrl_c.py").write_text(
        "import os, signal\nos.kill(os.getpid(), signal.SIGINT)\nDONE = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(KeyboardInterrupt):
        cli._import_deferring_ctrl_c("slow_module_for_ctrl_c")
    assert sys.modules["slow_module_for_ctrl_c"].DONE  # imported to its end, then interrupted
    cli._import_deferring_ctrl_c("json")  # nothing held: nothing raised


def test_a_lost_ctrl_c_still_stops_the_plan(tmp_path, monkeypatch):
    """A Ctrl-C whose KeyboardInterrupt CPython dropped (raised inside a weakref callback or ``__del__``) was recorded
    by the command line's handler: the next solve stops at its first iteration, and a plan is never saved after it."""
    import signal as signals

    from pdircol import interrupts
    from pdircol.ocp.task import load_task

    task = load_task(ROOT / "tasks" / "jump_forward.toml")
    monkeypatch.setattr(interrupts, "pending", signals.SIGINT)
    p = plan(task, out=tmp_path / "run", progress=False)
    assert p.interrupted == signals.SIGINT and p.solve.iterations == 0 and not (tmp_path / "run").exists()
    assert (tmp_path / "run.interrupted" / "report.json").is_file()  # the best iterate, beside --out as always


def test_max_time_bounds_the_whole_plan(tmp_path):
    import time

    from pdircol.errors import TaskError
    from pdircol.ocp.task import load_task, parse_task

    task = load_task(ROOT / "tasks" / "walk_up_stairs.toml")  # ~170 iterations, ~50 s
    t0 = time.perf_counter()
    p = plan(task, out=tmp_path / "run", progress=False, max_time=1.0)
    assert time.perf_counter() - t0 < 4.0  # the limit, the build and the checks
    assert p.status == "Maximum_WallTime_Exceeded" and not p.ok
    assert (tmp_path / "run" / "trajectory.npz").is_file()  # the best iterate is still written
    doc = {"robot": {"model": "hyq", "feet": ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]},
           "phases": {"contacts": ["1111"]}, "goal": {}, "solver": {"max_time": 0}}
    with pytest.raises(TaskError, match="solver.max_time"):
        parse_task(doc)
