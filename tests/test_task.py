"""Task validation and the CLI's handling of bad input: one line naming the field, exit code 2."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from pdircol.errors import TaskError
from pdircol.ocp.task import distribute_knots, parse_task

ROOT = Path(__file__).resolve().parents[1]

BASE = """
name = "t"
[robot]
model = "hyq"
feet = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]
[phases]
contacts = ["1111", "0000", "1111"]
nodes = 12
[goal]
x = [0.2, inf]
"""


def run_cli(tmp_path, text, *extra):
    path = tmp_path / "task.toml"
    path.write_text(text)
    return subprocess.run(
        [sys.executable, "-m", "pdircol.cli", "plan", str(path), "--out", str(tmp_path / "out"), "-q", *extra],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_distribute_knots():
    # 25 intervals over 6 phases: 4 each, the extra one to a middle phase (the motion, not the standing ends)
    assert distribute_knots(26, 6) == [5, 5, 6, 5, 5, 5]
    assert distribute_knots(20, 3) == [7, 8, 7]


@pytest.mark.parametrize(
    ("text", "field"),
    [
        (BASE.replace("nodes = 12", "nodes = 12\n[[oops"), "task"),
        (BASE.replace('"hyq"', '"no_such_robot"'), "robot.model"),
        (BASE.replace('"rh_foot"', '"rh_toe"'), "robot.feet[3]"),
        (BASE.replace('"0000"', '"000"'), "phases.contacts[1]"),
        (BASE.replace("nodes = 12", "nodes = [4, 4]"), "phases.nodes"),
        (BASE.replace("nodes = 12", "nodes = 3"), "phases.nodes"),
        (BASE + "[limits]\ntotal_time = [10.0, 20.0]\n", "limits.total_time"),
        (BASE.replace("x = [0.2, inf]", "x = [0.5, 0.2]"), "goal.x"),
        (BASE.replace("x = [0.2, inf]", "speed = 3"), "goal.speed"),
        (BASE + "equilibrium = 1\n", "goal.equilibrium"),
        (BASE + "[accuracy]\nmax_rounds = -1\n", "accuracy.max_rounds"),
        (BASE + "[accuracy]\nposition = 0\n", "accuracy.position"),
        (BASE + "[accuracy]\nspeed = 1\n", "accuracy.speed"),
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path, text, field):
    proc = run_cli(tmp_path, text)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert field in lines[0] and "Traceback" not in proc.stderr


def test_parse_task_fields():
    import tomllib

    t = parse_task(tomllib.loads(BASE))
    assert t.n_phases == 3 and t.n_nodes == 12 and t.goal["x"] == (0.2, float("inf"))
    assert not t.equilibrium and parse_task(tomllib.loads(BASE + "equilibrium = true\n")).equilibrium
    assert t.contacts[1] == (False,) * 4
    with pytest.raises(TaskError, match="phases.contacts"):
        parse_task(tomllib.loads(BASE.replace('"0000", "1111"', '"1111", "1111"')))


def test_solver_failure_exit_1_and_files_written(tmp_path):
    proc = run_cli(tmp_path, BASE, "--max-iter", "3")
    assert proc.returncode == 1, proc.stderr
    import json

    rep = json.loads((tmp_path / "out" / "report.json").read_text())
    assert rep["status"] == "Maximum_Iterations_Exceeded" and rep["converged"] is False
    assert (tmp_path / "out" / "trajectory.npz").is_file()


def test_help_lists_commands():
    proc = subprocess.run([sys.executable, "-m", "pdircol.cli", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "plan" in proc.stdout


@pytest.mark.parametrize("extra, message", [
    (["--ipopt", "no_such_option=1"], "IPOPT option no_such_option=1: rejected"),
    (["--ipopt", "tol=abc"], "IPOPT option tol='abc': rejected"),
    (["--max-iter", "-1"], "--max-iter: must be >= 0"),
    (["--tol", "nan"], "--tol: must be a positive number"),
    (["--out", "/dev/null"], "--out: '/dev/null' exists and is not a directory"),
])  # fmt: skip
def test_bad_solver_options_and_outputs_exit_2_before_the_solve(tmp_path, extra, message):
    args = [sys.executable, "-m", "pdircol.cli", "plan", str(ROOT / "tasks" / "jump_forward.toml"), "-q"]
    if "--out" not in extra:
        args += ["--out", str(tmp_path / "out")]
    proc = subprocess.run(args + extra, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("name, nodes, message", [
    ("../../etc", None, "use 1-100 letters"),
    ("big", 1_000_000_000, "at most 2000"),
])  # fmt: skip
def test_task_names_and_node_counts_are_bounded(name, nodes, message):
    doc = {"name": name, "robot": {"model": "hyq", "feet": ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]},
           "phases": {"contacts": ["1111", "0000", "1111"], **({"nodes": nodes} if nodes else {})}}  # fmt: skip
    with pytest.raises(TaskError, match=re.escape(message)):
        parse_task(doc)


def test_a_single_phase_task_and_a_guess_from_a_file(jump_plan, tmp_path):
    from pdircol.planner import plan

    doc = {"name": "stand", "robot": {"model": "hyq", "feet": ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]},
           "phases": {"contacts": ["1111"]}, "goal": {"x": 0.0}}  # fmt: skip
    assert plan(parse_task(doc), progress=False).ok
    _, out = jump_plan  # [guess] trajectory: start from a plan on file (as --warm-start does)
    task = (ROOT / "tasks" / "jump_forward.toml").read_text() + f'\n[guess]\ntrajectory = "{out}"\n'
    (tmp_path / "t.toml").write_text(task)
    from pdircol.ocp.task import load_task

    p = plan(load_task(tmp_path / "t.toml"), progress=False)
    assert p.ok and p.report["warm_start"] == str(out / "trajectory.npz") and p.report["iterations"] <= 5
    (tmp_path / "u.toml").write_text(task.replace(str(out), str(tmp_path / "nowhere")))
    with pytest.raises(TaskError, match="guess.trajectory"):
        plan(load_task(tmp_path / "u.toml"), progress=False)
