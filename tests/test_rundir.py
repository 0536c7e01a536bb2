"""The run directory's reader and writer: what it writes reads back, bad files are one clear error (exit 2)."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pdircol import rundir
from pdircol.errors import PdircolError

ROOT = Path(__file__).resolve().parents[1]


def test_plan_file_round_trip(jump_plan):
    plan, out = jump_plan
    f = rundir.read_plan(out)
    traj = plan.trajectory
    np.testing.assert_array_equal(f.knots["q"], traj.q)
    np.testing.assert_array_equal(f.dense["tau"], plan.dense["tau"])
    np.testing.assert_array_equal(f.mesh_dt[0], plan.mesh.dt_lo)
    assert tuple(f.mesh_swing_knots.tolist()) == plan.mesh.swing_knots
    assert f.feet == list(plan.robot.feet) and f.robot == plan.task.robot
    np.testing.assert_array_equal(f.load_robot().tau_limit, plan.robot.tau_limit)
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]  # renamed into place
    assert rundir.read_report(out)["status"] == plan.status


def _copy(out, tmp_path, **change):
    """A copy of the plan directory whose trajectory.npz has keys changed (None: removed)."""
    d = tmp_path / "run"
    shutil.copytree(out, d)
    with np.load(d / rundir.PLAN) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in change.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    rundir.write_npz(d / rundir.PLAN, arrays)
    return d


def test_bad_plan_files_name_the_file_and_the_problem(jump_plan, tmp_path):
    _, out = jump_plan
    d = _copy(out, tmp_path, q_dense=None)
    with pytest.raises(PdircolError, match="incomplete, no q_dense"):
        rundir.read_plan(d)
    with np.load(out / rundir.PLAN) as z:
        q = z["q"].copy()
    q[3, 0] = np.nan
    d2 = _copy(out, tmp_path / "nan", q=q)
    with pytest.raises(PdircolError, match="'q' contains NaN or inf"):
        rundir.read_plan(d2)
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / rundir.PLAN).write_bytes((out / rundir.PLAN).read_bytes()[:500])  # truncated
    with pytest.raises(PdircolError, match="not a readable npz file"):
        rundir.read_plan(tmp_path / "cut")


def test_cli_exits_2_on_a_corrupt_plan(tmp_path):
    (tmp_path / rundir.PLAN).write_bytes(b"not a zip file")
    proc = subprocess.run([sys.executable, "-m", "pdircol.cli", "plot", str(tmp_path)], capture_output=True,
                          text=True)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "not a readable npz file" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_new_plan_clears_what_an_older_one_left(jump_plan, tmp_path):
    plan, out = jump_plan
    d = tmp_path / "run"
    d.mkdir()
    (d / "track.json").write_text("{}")
    (d / "plots").mkdir()
    (d / "plots" / "forces.png").write_bytes(b"old")
    plan.save(d)
    assert not (d / "track.json").exists() and not (d / "plots").exists()
    assert (d / "trajectory.npz").is_file() and (d / "report.json").is_file()


def test_a_save_that_fails_changes_nothing_and_a_mixed_directory_is_detected(jump_plan, tmp_path, monkeypatch):
    plan, out = jump_plan
    d = tmp_path / "run"
    plan.save(d)
    (d / "track.json").write_text("{}")  # the older plan's track
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    assert rundir.read_plan(d).save_id == rundir.read_report(d)["save_id"]

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("pdircol.planner.write_json", disk_full)  # the report of the second save fails
    with pytest.raises(OSError):
        plan.save(d)
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before  # the new plan was staged, never renamed in
    # a save cut between its renames (a crash) leaves files of two saves: the readers say so
    plan.trajectory.save(d, plan.dense, robot_spec=plan.task.robot, mesh=plan.mesh, save_id="cut")
    with pytest.raises(PdircolError, match="from another save than trajectory.npz"):
        rundir.read_report(d)
    proc = subprocess.run([sys.executable, "-m", "pdircol.cli", "plot", str(d)], capture_output=True, text=True)
    assert proc.returncode == 2 and "plan again" in proc.stderr and "Traceback" not in proc.stderr
    # a track of an older plan is not drawn over a new one
    log = {"t": np.zeros(2), "q": np.zeros((2, plan.robot.nq)), "plan_save_id": np.array("another")}
    rundir.write_npz(d / rundir.TRACK_LOG, log)
    assert rundir.read_track(d, plan.robot.nq, rundir.read_plan(d).save_id) is None
    assert rundir.read_track(d, plan.robot.nq) is not None


def test_commands_refuse_an_unfinished_plan_unless_forced(jump_plan, tmp_path):
    _, out = jump_plan
    d = tmp_path / "run"
    shutil.copytree(out, d)
    shutil.rmtree(d / "plots", ignore_errors=True)  # other tests plot the shared plan
    report = rundir.read_report(d) | {"status": "Maximum_Iterations_Exceeded", "converged": False}
    rundir.write_json(d / rundir.REPORT, report)
    proc = subprocess.run([sys.executable, "-m", "pdircol.cli", "plot", str(d)], capture_output=True, text=True)
    assert proc.returncode == 2 and "this plan is 'Maximum_Iterations_Exceeded'" in proc.stderr
    assert "--force" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1 and not (d / "plots").exists()
    proc = subprocess.run([sys.executable, "-m", "pdircol.cli", "plot", str(d), "--force"], capture_output=True,
                          text=True)  # fmt: skip
    assert proc.returncode == 0 and "using it anyway" in proc.stderr and (d / "plots").is_dir()


@pytest.mark.parametrize("cmd, message", [
    (["track", "--hold", "1e9"], "--hold: at most 60 s"),
    (["track", "--mass-scale", "nan"], "--mass-scale: must be a positive number"),
    (["render", "--speed", "1e-6"], "--speed: must be in [0.05, 20]"),
    (["view", "--fps", "1e5"], "--fps: must be in (0, 120]"),
])  # fmt: skip
def test_unbounded_command_options_exit_2(jump_plan, cmd, message):
    _, out = jump_plan
    proc = subprocess.run([sys.executable, "-m", "pdircol.cli", cmd[0], str(out), *cmd[1:]], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr


def test_a_failed_solve_never_replaces_a_converged_plan(jump_plan, tmp_path):
    plan0, out = jump_plan
    d = tmp_path / "run"
    shutil.copytree(out, d)
    good = rundir.read_plan(d).save_id
    task = str(ROOT / "tasks" / "jump_forward.toml")
    cmd = [sys.executable, "-m", "pdircol.cli", "plan", task, "--out", str(d), "--quiet", "--max-iter", "3"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 1, proc.stderr
    assert f"the converged, accurate plan in {d} is kept, this one is in {d}.failed" in proc.stderr
    assert rundir.read_plan(d).save_id == good and rundir.read_report(d)["converged"]
    failed = rundir.read_report(tmp_path / "run.failed")
    assert failed["status"] == "Maximum_Iterations_Exceeded" and failed["save_id"] != good
    proc = subprocess.run(cmd + ["--force"], capture_output=True, text=True)  # the user's choice
    assert proc.returncode == 1 and rundir.read_report(d)["status"] == "Maximum_Iterations_Exceeded"
    # into a directory without a converged plan, the failed plan goes where it was asked to go
    e = tmp_path / "fresh"
    proc = subprocess.run(cmd[:6] + [str(e)] + cmd[7:], capture_output=True, text=True)
    assert proc.returncode == 1 and rundir.read_report(e)["status"] == "Maximum_Iterations_Exceeded"


def test_two_plans_saved_into_one_directory_at_once_are_not_mixed(tmp_path):
    import threading
    import time

    from pdircol.ocp.task import parse_task
    from pdircol.planner import plan

    d = tmp_path / "run"
    task = parse_task({"robot": {"model": "hyq", "feet": ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]},
                       "phases": {"contacts": ["1111"]}, "goal": {"z": [0.5, 0.6]}})  # fmt: skip
    released = []

    def hold():
        with rundir.locked(d):
            time.sleep(1.5)
            released.append(time.time())

    holder = threading.Thread(target=hold)
    holder.start()
    time.sleep(0.2)
    plan(task, out=d, progress=False)  # solves while the lock is held, then waits for it to save
    holder.join()
    assert (d / rundir.PLAN).stat().st_mtime >= released[0] - 1e-3
    # two processes planning into one directory: both finish, the directory holds one save
    cmd = [sys.executable, "-m", "pdircol.cli", "plan", str(ROOT / "tasks" / "jump_forward.toml"), "--out", str(d),
           "--quiet"]  # fmt: skip
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(2)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    assert rundir.read_plan(d).save_id == rundir.read_report(d)["save_id"]


@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_FSIZE write faults")
def test_a_real_write_fault_is_one_line_and_leaves_the_older_plan(jump_plan, tmp_path):
    """A file-size limit (the kernel refuses writes past 100 kB, as on a full disk): exit 2, one line naming the
    file, the converged plan and its track in --out byte for byte as they were, no temporary file left."""
    import resource
    import signal

    d = tmp_path / "run"
    shutil.copytree(jump_plan[1], d)
    (d / "track.json").write_text("{}")
    before = {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()}

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))

    cmd = [sys.executable, "-m", "pdircol.cli", "plan", str(ROOT / "tasks" / "jump_forward.toml"), "--out", str(d),
           "-q", "--force"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=limit, timeout=300)
    err = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(err) == 1 and "cannot write it (File too large)" in err[0], proc.stderr
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()} == before
