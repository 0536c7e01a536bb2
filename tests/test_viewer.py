"""``pdircol view``: the self-contained motion page, checked in a real headless Chromium."""

import base64
import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from pdircol.cli import main
from pdircol.errors import PdircolError
from pdircol.viz.viewer import write_viewer

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",  # software WebGL (SwiftShader) without a GPU
    "--use-angle=swiftshader",
    "--window-size=800,600",
    "--virtual-time-budget=3000",
]


def _payload(html_path):
    text = html_path.read_text()
    m = re.search(r'<script type="application/json" id="pdircol-data">(.*?)</script>', text, re.S)
    return text, json.loads(m.group(1))


@pytest.fixture(scope="module")
def page(jump_plan, tmp_path_factory):
    """A copy of the jump plan (no track) with its ``motion.html``: ``(html path, plan duration)``."""
    _, out = jump_plan
    d = tmp_path_factory.mktemp("view")
    shutil.copy(out / "trajectory.npz", d / "trajectory.npz")
    html = write_viewer(d)
    return html, float(np.load(d / "trajectory.npz")["t_dense"][-1])


def test_page_is_self_contained(page):
    html, duration = page
    assert html.name == "motion.html" and html.is_file()
    size = html.stat().st_size
    assert 50_000 < size < 5_000_000, size
    text, data = _payload(html)
    assert "http://" not in text and "https://" not in text and "<script src" not in text  # nothing fetched
    assert 'id="slider"' in text and "preserveDrawingBuffer: true" in text
    assert data["duration"] == pytest.approx(duration) and not data["has_track"]
    n_inst = len(data["instances"])
    frames = np.frombuffer(base64.b64decode(data["frames"]), dtype="<f4")
    assert frames.size == data["n_frames"] * n_inst * 12
    assert data["n_frames"] >= duration * 50
    assert 0 < data["triangles"] <= 60000


def test_decimation_budget_and_track(jump_plan, tmp_path):
    _, out = jump_plan
    shutil.copy(out / "trajectory.npz", tmp_path / "trajectory.npz")
    z = np.load(tmp_path / "trajectory.npz")
    t, q = z["t_dense"], z["q_dense"].copy()
    q[:, 1] += 0.2  # the "tracked" robot: offset sideways and logged for longer
    np.savez(tmp_path / "track.npz", t=np.r_[t, t[-1] + 0.5], q=np.r_[q, q[-1:]])
    _, full = _payload(write_viewer(tmp_path, fps=30))
    _, small = _payload(write_viewer(tmp_path, fps=30, max_triangles=3000))
    assert small["triangles"] < full["triangles"] and small["triangles"] <= 4000  # primitives are not decimated
    assert full["has_track"] and full["duration"] == pytest.approx(t[-1] + 0.5)
    groups = [i["group"] for i in full["instances"]]
    assert groups.count("plan") == groups.count("track") > 0


def test_missing_plan_is_an_input_error(tmp_path, capsys):
    with pytest.raises(PdircolError):
        write_viewer(tmp_path)
    assert main(["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "trajectory.npz" in err


def test_cli_view(page, capsys):
    html, _ = page
    assert main(["view", str(html.parent), "--fps", "40"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and str(html) in out[0] and "MB" in out[0]


# --------------------------------------------------------------------------------------------------------
# in the browser


def _screenshot(html, query, tmp_path, name):
    png = tmp_path / f"{name}.png"
    cmd = [CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={png}",
           html.as_uri() + query]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert png.is_file(), f"no screenshot from {' '.join(cmd)}:\n{proc.stderr[-2000:]}"
    from matplotlib.image import imread

    img = imread(png)[..., :3].astype(float)
    return img[50:-50]  # the 3D view without the title box and the control bar


def _robot_mask(img):
    """Pixels darker than anything the ground, the grid and the background are drawn with."""
    return img.mean(axis=2) < 0.5


def test_browser_renders_and_slider_moves_robot(page, tmp_path):
    if CHROMIUM is None:
        pytest.skip("no Chromium installed: apt-get install chromium")
    html, duration = page
    a = _screenshot(html, "?t=0", tmp_path, "t0")
    # the middle frame, at its own time: half the duration can fall half-way between two frames (odd frame
    # count), where the rounding to a frame may go either way
    n = _payload(html)[1]["n_frames"]
    f = ((n - 1) // 2) / (n - 1)
    b = _screenshot(html, f"?t={f * duration!r}", tmp_path, "tmid")
    s = _screenshot(html, f"?slider={f!r}", tmp_path, "slider")

    # (1) t = 0 is not blank: shaded robot pixels and the red contact discs of the four stance feet
    assert a.std() > 0.05, "blank frame (is WebGL2 available? SwiftShader needs --enable-unsafe-swiftshader)"
    robot = _robot_mask(a)
    assert robot.mean() > 0.01, f"robot covers only {robot.mean():.2%} of the view"
    red = (a[..., 0] > 0.6) & (a[..., 1] < 0.3) & (a[..., 2] < 0.3)
    assert red.sum() > 50, "no contact markers drawn at t=0 (all four feet are in stance)"
    assert b.std() > 0.05 and _robot_mask(b).mean() > 0.01

    # (2) another time shows another pose
    region = robot | _robot_mask(b)
    diff = np.abs(a - b).max(axis=2)
    assert diff[region].mean() > 0.05 and (diff > 0.1).mean() > 0.005

    # (3) the slider (its own input event) shows what ?t= at the same time shows, and not t = 0
    assert np.abs(s - b).mean() < 2e-3, np.abs(s - b).mean()
    assert np.abs(s - a).max(axis=2)[region].mean() > 0.05
