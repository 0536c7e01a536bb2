"""``pdircol track DIR``: execute ``DIR/trajectory.npz`` in MuJoCo, write ``track.json``, ``track.npz``,
``track.png``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .controller import PlanReference
from .errors import PdircolError
from .robot import load_robot
from .simulation import TrackOptions, save_log, simulate
from .trajectory import write_json


def robot_of_plan(npz_path):
    """The robot a ``trajectory.npz`` was planned for (name/URDF, feet, torque limits as planned)."""
    z = np.load(npz_path)
    spec = str(z["robot"])
    feet = [str(f) for f in z["feet"]]
    tau_limit = z["tau_limit"] if "tau_limit" in z.files else None
    return load_robot(spec, feet, torque_limit=tau_limit), tau_limit


def track(run_dir, opts: TrackOptions, progress: bool = True, plot: bool = True) -> dict:
    """Simulate the plan in ``run_dir`` under the controller; returns the ``track.json`` dictionary."""
    d = Path(run_dir)
    npz = d / "trajectory.npz" if d.is_dir() else d
    if not npz.is_file():
        raise PdircolError(f"DIR: no trajectory.npz in '{run_dir}'; run 'pdircol plan TASK --out {run_dir}' first")
    d = npz.parent
    robot, tau_limit = robot_of_plan(npz)
    ref = PlanReference.from_npz(npz)
    log, metrics = simulate(robot, ref, opts, tau_limit=tau_limit, progress=progress)
    metrics["plan"] = str(npz)
    metrics["plan_duration_s"] = ref.duration
    write_json(d / "track.json", metrics)
    save_log(d / "track.npz", log)
    if plot:
        from .plots import plot_tracking

        fb = "feedback linearization + joint PD" if opts.feedback else "feed-forward + joint PD (no feedback)"
        title = f"{d.name}: {fb}; mass x{opts.mass_scale:g}, friction {opts.friction:g}"
        if opts.push:
            title += f", push {opts.push.force:g} N {opts.push.axis} {opts.push.duration_ms:g} ms"
        plot_tracking(log, robot, d / "track.png", title=title)
    return metrics
