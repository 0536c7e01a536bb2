"""`pdircol plot`: every figure is written and has content."""

import subprocess
import sys

import matplotlib.image as mpimg
import numpy as np
import pytest

FIGURES = ["forces.png", "base.png", "feet.png", "torques.png", "constraints.png", "friction.png", "body.png"]


def test_plot_cli_writes_all_figures(jump_plan):
    _, out = jump_plan
    r = subprocess.run([sys.executable, "-m", "pdircol.cli", "plot", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for name in FIGURES:
        img = mpimg.imread(out / "plots" / name)
        assert img.shape[0] > 300 and img.shape[1] > 800
        assert np.std(img[..., :3]) > 0.05  # not blank: curves, shading, text


def test_plot_cli_reports_a_missing_plan(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pdircol.cli", "plot", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and "trajectory.npz" in r.stderr and "Traceback" not in r.stderr


def test_render_cli_writes_a_video(jump_plan):
    _, out = jump_plan
    r = subprocess.run([sys.executable, "-m", "pdircol.cli", "render", str(out), "--fps", "10", "--size", "160x120",
                        "-q"], capture_output=True, text=True)  # fmt: skip
    if r.returncode == 2 and "offscreen OpenGL" in r.stderr:
        pytest.skip("no EGL/OSMesa on this machine: apt-get install libegl1 libgl1-mesa-dri")
    assert r.returncode == 0, r.stderr
    import imageio.v2 as imageio

    frames = imageio.mimread(out / "motion.mp4")
    duration = np.load(out / "trajectory.npz")["t_dense"][-1]
    if (out / "track.npz").is_file():  # the track also holds the final posture after the plan
        duration = max(duration, np.load(out / "track.npz")["t"][-1])
    assert abs(len(frames) - 10 * duration) <= 2  # real time at 10 fps
    assert frames[0].shape[0] == 120 and frames[0].shape[1] in (160, 320)  # plan, and the track beside it
    assert np.std(frames[0]) > 10 and np.abs(frames[0].astype(float) - frames[len(frames) // 2]).mean() > 0.5
    assert (out / "motion.gif").stat().st_size > 10_000
    bad = subprocess.run([sys.executable, "-m", "pdircol.cli", "render", str(out), "--size", "big"],
                         capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and "--size" in bad.stderr
