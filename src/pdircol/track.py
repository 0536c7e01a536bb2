"""``pdircol track DIR``: execute ``DIR/trajectory.npz`` in MuJoCo, write ``track.json``, ``track.npz``,
``track.png``."""

from __future__ import annotations

from .controller import PlanReference
from .simulation import TrackOptions, save_log, simulate
from .trajectory import plan_file, robot_of_plan, write_json


def track(run_dir, opts: TrackOptions, progress: bool = True, plot: bool = True) -> dict:
    """Simulate the plan in ``run_dir`` under the controller; returns the ``track.json`` dictionary."""
    npz = plan_file(run_dir)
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
