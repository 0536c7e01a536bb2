"""`pdircol plot`: every figure is written and has content."""

import subprocess
import sys

import matplotlib.image as mpimg
import numpy as np

FIGURES = ["forces.png", "base.png", "feet.png", "torques.png", "constraints.png", "friction.png"]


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
