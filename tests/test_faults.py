"""The fault and bad-input campaign: every case is one line naming the field, option or file, exit 2, no
traceback, before any solve, and the converged plan already in the output directory is left exactly as it was.

Task-file cases write a file and run ``pdircol plan FILE --out DIR``; option and file cases run the command on a
plan directory (or a corrupt / empty one). In-process (``pdircol.cli.main``), so the campaign costs seconds.
"""

import shutil
from pathlib import Path

import pytest

from pdircol import cli, rundir

BASE = """name = "j"
[robot]
model = "hyq"
feet = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]
[phases]
contacts = ["1111", "0000", "1111"]
[goal]
x = [0.2, inf]
[limits]
torque = 120.0
friction = 0.4
"""
FEET = 'feet = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]'
CONTACTS = 'contacts = ["1111", "0000", "1111"]'
TASK = Path(__file__).resolve().parents[1] / "tasks" / "jump_forward.toml"


def sub(old, new):
    assert old in BASE
    return BASE.replace(old, new)


TASK_CASES = [  # (task file text, what the one line names)
    (b"\xff\xfe\x00", "not UTF-8"),
    ("", "robot.model"),
    (sub(FEET, 'feet = "lf_foot"'), "robot.feet"),
    (sub('"rh_foot"]', '"lh_foot"]'), "listed twice"),
    (sub(FEET, FEET + "\nstanding = [0.1, 0.2]"), "robot.standing"),
    (sub('"0000"', '"00x0"'), "phases.contacts[1]"),
    (sub(CONTACTS, "contacts = []"), "phases.contacts"),
    (sub(CONTACTS, "contacts = [1111, 0, 1111]"), "phases.contacts[0]"),
    (sub(CONTACTS, CONTACTS + '\nnodes = "many"'), "phases.nodes"),
    (sub(CONTACTS, CONTACTS + "\nnodes = 100000"), "at most 2000"),
    (sub("x = [0.2, inf]", "x = [inf, inf]"), "goal.x"),
    (sub("x = [0.2, inf]", "x = [-inf, -inf]"), "goal.x"),
    (sub("x = [0.2, inf]", 'x = "far"'), "goal.x"),
    (sub("x = [0.2, inf]", "x = nan"), "goal.x"),
    (sub("x = [0.2, inf]", "yaw_deg = [1, 2, 3]"), "goal.yaw_deg"),
    (sub("x = [0.2, inf]", "z = [2.0, inf]"), "goal.z: z >= 2 m is out of reach"),  # HyQ's legs: 1.2 m at most
    (sub("x = [0.2, inf]", "x = [0.2, inf]\nz = 0.65"), "goal.z: the final joints are the standing ones, so with"),
    (sub(FEET, 'feet = ["FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"]').replace('"hyq"', '"solo8"'),
     "phases.contacts[0]: the 4 stance feet of this phase (FL_FOOT, FR_FOOT, HL_FOOT, HR_FOOT) give dependent"),
    (sub("x = [0.2, inf]", "x = [0.2, inf]\npitch_deg = 10"), "goal.pitch_deg: the final joints are the standing"),
    (sub(CONTACTS, 'contacts = ["1111", "0111", "1111"]').replace("x = [0.2, inf]", "x = [2.0, inf]"),
     "goal: out of reach of rf_foot: it is in stance in every phase"),  # it stays at x = 0.37 m
    (sub(CONTACTS, 'contacts = ["1111", "0111", "1111", "1011", "1111"]').replace("x = [0.2, inf]",
                                                                                 "x = [0.05, inf]"),
     "goal: lh_foot, rh_foot never lift (in stance in every phase) and the final joints are the standing ones"),
    (sub("friction = 0.4", "friction = 1e-6"), "limits.friction: the ground's friction (mu = 1e-06) can move"),
    (sub("torque = 120.0", "torque = -1.0"), "limits.torque"),
    (sub("torque = 120.0", "torque = [120.0, 120.0]"), "limits.torque: needs one number or 12"),
    (sub("torque = 120.0", "torque = true"), "limits.torque"),
    (sub("friction = 0.4", "friction = 0.0"), "limits.friction"),
    (sub("friction = 0.4", "friction = nan"), "limits.friction"),
    (sub("friction = 0.4", "friction = 0.4\nimpulse_friction = 1"), "limits.impulse_friction: must be true or false"),
    (BASE + "dt = [0.01, inf]\n", "limits.dt: the maximum time step must be finite"),
    (BASE + "dt = [0.1, 0.01]\n", "limits.dt"),
    (BASE + "speed_limit = 3\n", "limits.speed_limit"),
    (BASE + "[solver]\nmax_iter = true\n", "solver.max_iter"),
    (BASE + '[solver]\ntol = "small"\n', "solver.tol"),
    (BASE + "[solver]\nmax_time = 0\n", "solver.max_time"),
    (BASE + "[solver]\nstop_when_feasible = 1\n", "solver.stop_when_feasible"),
    (BASE + "[solver]\nipopt = 3\n", "solver.ipopt"),
    (BASE + '[solver]\nhessian_approximation = "exact"\n', "solver.hessian_approximation"),
    (BASE + "[solver.ipopt]\nno_such_option = 1\n", "IPOPT option no_such_option=1"),
    (BASE + "[cost]\ntorque = -1.0\n", "cost.torque"),
    (BASE + "[cost]\nbeauty = 1.0\n", "cost.beauty"),
    (BASE + "[extras]\na = 1\n", "task.extras"),
    (sub('name = "j"', 'name = "../../etc"'), "name"),
    (sub('name = "j"', f'name = "{"a" * 300}"'), "name"),
    (BASE + '[guess]\ntrajectory = "no/such/dir"\n', "guess.trajectory"),
    (BASE + "[guess]\ndt = -0.1\n", "guess.dt"),
    (BASE + "[terrain]\nboxes = 3\n", "terrain.boxes"),
    (BASE + "[terrain]\nboxes = [ { x = [0.5, 1.0], y = [-1, 1] } ]\n", "terrain.boxes[0].height"),
    (BASE + "[terrain]\nramps = [ { x = [0.5, 1.0], y = [-1, 1], z = [0.1] } ]\n", "terrain.ramps[0].z"),
    (BASE + "[terrain]\nfriction = -0.1\n", "terrain.friction"),
    (BASE + '[terrain]\nground = "yes"\n', "terrain.ground"),
    (BASE + "[terrain]\ngaps = [ { x = [-0.5, 0.5] } ]\n", "has no surface under it"),
    (BASE + '[terrain]\nheight_map = "no_such_map.npz"\n', "terrain.height_map"),
    (BASE + "[terrain]\nheight_map = 3\n", "terrain.height_map"),
    (BASE + '[terrain]\nelevation = "no_such_map.npz"\n', "terrain.elevation"),
    (BASE + "[terrain]\nelevation = 3\n", "terrain.elevation"),
    (BASE + "[terrain]\nboxes = [ { x = [0.5, 1.0], y = [-1, 1], height = 0.1, yaw_deg = inf } ]\n",
     "terrain.boxes[0].yaw_deg"),
    (BASE + '[start]\nx = "a"\n', "start.x"),
    (BASE + "[accuracy]\nmax_rounds = 1.5\n", "accuracy.max_rounds"),
    (BASE + "[accuracy]\nvelocity = -1\n", "accuracy.velocity"),
]  # fmt: skip

OPTION_CASES = [  # (argv with GOOD / CORRUPT / EMPTY / TASK / FILE placeholders, what the one line names)
    (["plan", "TASK", "--out", "GOOD", "-q", "--tol", "-1"], "--tol"),
    (["plan", "TASK", "--out", "GOOD", "-q", "--max-time", "nan"], "--max-time"),
    (["plan", "TASK", "--out", "GOOD", "-q", "--max-time", "0"], "--max-time"),
    (["plan", "TASK", "--out", "GOOD", "-q", "--ipopt", "tol"], "--ipopt"),
    (["plan", "TASK", "--out", "GOOD", "-q", "--ipopt", "tol=-1"], "IPOPT option tol=-1"),
    (["plan", "TASK", "--out", "GOOD", "-q", "--ipopt", "linear_solver=ma27"], "linear_solver='ma27'"),
    (["plan", "TASK", "--out", "FILE", "-q"], "--out"),
    (["plan", "TASK", "--out", "GOOD", "-q", "--warm-start", "EMPTY/nope.npz"], "--warm-start"),
    (["plan", "TASK", "--out", "GOOD", "-q", "--warm-start", "CORRUPT/trajectory.npz"], "not a readable npz file"),
    (["plan", "EMPTY/nope.toml", "--out", "GOOD", "-q"], "no task file"),
    (["track", "EMPTY"], "no trajectory.npz"),
    (["track", "CORRUPT"], "not a readable npz file"),
    (["track", "GOOD", "--hold", "1e9"], "--hold"),
    (["track", "GOOD", "--mass-scale", "nan"], "--mass-scale"),
    (["track", "GOOD", "--mass-scale", "-1"], "--mass-scale"),
    (["track", "GOOD", "--friction", "-1"], "--friction"),
    (["track", "GOOD", "--noise", "-1"], "--noise"),
    (["track", "GOOD", "--push", "lots"], "--push"),
    (["track", "GOOD", "--push", "100:w:50"], "--push"),
    (["track", "GOOD", "--controller", "mpc"], "--controller"),
    (["render", "GOOD", "--speed", "1e-6"], "--speed"),
    (["render", "GOOD", "--size", "big"], "--size"),
    (["render", "GOOD", "--size", "100000x100000"], "--size"),
    (["render", "GOOD", "--fps", "0"], "--fps"),
    (["render", "CORRUPT"], "not a readable npz file"),
    (["view", "GOOD", "--fps", "1e5"], "--fps"),
    (["view", "GOOD", "--fps", "nan"], "--fps"),
    (["view", "CORRUPT"], "not a readable npz file"),
    (["plot", "EMPTY"], "no trajectory.npz"),
    (["plot", "CORRUPT"], "not a readable npz file"),
]  # fmt: skip


@pytest.fixture(scope="module")
def dirs(jump_plan, tmp_path_factory):
    """A directory with a converged plan, a corrupt one, an empty one and a regular file."""
    root = tmp_path_factory.mktemp("faults")
    good = root / "good"
    shutil.copytree(jump_plan[1], good)
    shutil.rmtree(good / "plots", ignore_errors=True)
    corrupt, empty = root / "corrupt", root / "empty"
    corrupt.mkdir()
    empty.mkdir()
    (corrupt / rundir.PLAN).write_bytes(b"PK\x03\x04garbage")
    (root / "afile").write_text("x")
    return {"GOOD": good, "CORRUPT": corrupt, "EMPTY": empty, "FILE": root / "afile", "root": root}


def _snapshot(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


def _one_line_exit_2(argv, expect, capsys, good):
    before = _snapshot(good)
    capsys.readouterr()
    rc = cli.main([str(a) for a in argv])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(err) == 1 and expect in err[0], err
    assert "Traceback" not in err[0] and "internal error" not in err[0]
    assert _snapshot(good) == before  # the converged plan there is untouched


@pytest.mark.parametrize("text, expect", TASK_CASES, ids=range(len(TASK_CASES)))
def test_bad_task_file(text, expect, dirs, capsys, tmp_path):
    path = tmp_path / "task.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    _one_line_exit_2(["plan", path, "--out", dirs["GOOD"], "-q"], expect, capsys, dirs["GOOD"])


@pytest.mark.parametrize("argv, expect", OPTION_CASES, ids=[" ".join(a[:1] + a[2:]) for a, _ in OPTION_CASES])
def test_bad_option_or_file(argv, expect, dirs, capsys):
    argv = [str(TASK) if a == "TASK" else a for a in argv]
    for key in ("GOOD", "CORRUPT", "EMPTY", "FILE"):
        argv = [a.replace(key, str(dirs[key])) if a.startswith(key) else a for a in argv]
    _one_line_exit_2(argv, expect, capsys, dirs["GOOD"])


def test_a_first_mesh_beyond_the_memory_is_refused(dirs, capsys, tmp_path, monkeypatch):
    """The memory estimate (ocp.budget) runs before the NLP is built: a machine with 0.5 GB free refuses 1500 nodes."""
    from pdircol.ocp import budget

    assert budget.solve_memory(36, 12, 1500) > 1.3e9  # HyQ: 185 B per Jacobian nonzero, ~5.8k nonzeros per interval
    monkeypatch.setattr(budget, "available_memory", lambda: 0.5e9)
    path = tmp_path / "big.toml"
    path.write_text(sub(CONTACTS, CONTACTS + "\nnodes = 1500"))
    _one_line_exit_2(["plan", path, "--out", dirs["GOOD"], "-q"], "phases.nodes: 1500 nodes needing about", capsys,
                     dirs["GOOD"])  # fmt: skip


def test_refinement_stops_before_a_mesh_beyond_the_maximum(monkeypatch):
    """A refinement round that would pass MAX_NODES is not built: the plan ends inaccurate, its rounds so far kept."""
    import dataclasses

    from pdircol import load_task, plan
    from pdircol.ocp import budget

    monkeypatch.setattr(budget, "MAX_NODES", 10)
    task = dataclasses.replace(load_task(TASK), knots=[4, 3, 4])  # 9 nodes, cm-level errors
    p = plan(task, progress=False)
    assert p.status == "inaccurate" and len(p.report["refinement"]) == 1 and p.mesh.n_instants == 9


def test_a_refused_plan_leaves_no_output_directory(capsys, tmp_path):
    """Refused after the output check (a goal out of reach, found when the NLP is set up): the directory the
    command made for the plan is gone again."""
    path = tmp_path / "task.toml"
    path.write_text(sub("x = [0.2, inf]", "z = [2.0, inf]"))
    out = tmp_path / "runs" / "new"
    _one_line_exit_2(["plan", path, "--out", out, "-q"], "goal.z", capsys, tmp_path)
    assert not out.exists()
