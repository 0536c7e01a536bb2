"""Execute a plan in MuJoCo under the whole-body controller: ``pdircol track DIR`` (writes ``track.json``,
``track.npz``, ``track.png``) and, from Python, :func:`track` on a :class:`~pdircol.planner.Plan` in memory."""

from __future__ import annotations

from pathlib import Path

from . import rundir
from .control.controller import PlanReference
from .sim.simulation import CONTROLLERS, TrackOptions, save_log, simulate


def track(source, opts: TrackOptions | None = None, progress: bool = True, plot: bool = True, **options) -> dict:
    """Simulate a plan under the controller and return the metrics (``track.json``'s dictionary).

    ``source``: a :class:`~pdircol.planner.Plan` (simulated from memory, nothing written) or a run directory with
    ``trajectory.npz`` (``track.json``, ``track.npz`` and, with ``plot``, ``track.png`` are written there).
    ``opts`` or keyword arguments: :class:`~pdircol.sim.simulation.TrackOptions` (``mass_scale``, ``friction``,
    ``push``, ``noise``, ``feedback``, ``foot_placement``, ``controller``, ``seed``, ``hold``, ``body_contacts``,
    ``gains``).
    """
    opts = opts or TrackOptions(**options)
    if not isinstance(source, str | Path):
        dense = source.dense if source.dense is not None else source.trajectory.sample()
        ref = PlanReference(dense["t"], dense["q"], dense["v"], dense["tau"], dense["contact"])
        _, metrics = simulate(source.robot, ref, opts, progress=progress, terrain=source.task.terrain)
        metrics["plan_duration_s"] = ref.duration
        return metrics
    plan = rundir.read_plan(source)
    d = plan.directory
    robot = plan.load_robot()  # with the torque limits the plan was made for
    ref = PlanReference.from_plan_file(plan)
    log, metrics = simulate(robot, ref, opts, progress=progress, terrain=plan.terrain)
    metrics["plan"] = str(plan.path)
    metrics["plan_duration_s"] = ref.duration
    ids = {"plan_save_id": plan.save_id} if plan.save_id else {}  # which plan this track is of
    with rundir.one_save():  # track.json and track.npz together, or neither
        rundir.write_json(d / rundir.TRACK_REPORT, metrics | ids)
        save_log(d / rundir.TRACK_LOG, log, ids)
    if plot:
        from .viz.plots import plot_tracking

        law = CONTROLLERS[opts.controller]
        fb = f"{law.LAW} + joint PD" if opts.feedback else "feed-forward + joint PD (no feedback)"
        title = f"{d.name}: {fb}; mass x{opts.mass_scale:g}, friction {opts.friction:g}"
        if opts.push:
            title += f", push {opts.push.force:g} N {opts.push.axis} {opts.push.duration_ms:g} ms"
        plot_tracking(log, robot, d / "track.png", title=title, feedback=law.FEEDBACK_TERM)
    return metrics
