"""Command line: ``pdircol plan TASK.toml --out DIR`` and ``pdircol track DIR``.

Exit codes: 0 success, 1 the solver did not converge (report and best iterate still written),
2 bad input (one line on stderr naming the field), 3 an unexpected internal error.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from . import interrupts
from .errors import PdircolError

EPILOG = """exit codes: 0 solved and accurate, 1 the solver did not converge or the plan misses the accuracy
tolerance after the last refinement round (status 'inaccurate'; report.json and the best iterate are still
written), 2 bad input (malformed task file, unknown robot or foot frame, inconsistent phases), 3 internal error.
"""


def _parser() -> argparse.ArgumentParser:
    """The command line (85 lines: a flat list of argparse declarations, one per option; splitting it would only
    scatter the table ``pdircol --help`` prints)."""
    p = argparse.ArgumentParser(
        prog="pdircol",
        description="Hybrid direct collocation in the constraint-consistent subspace for legged robots "
        "(Pardo et al., RSS 2017): plan whole-body motions from a contact sequence and a final body pose.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    pl = sub.add_parser(
        "plan",
        help="solve a task file and write DIR/report.json, DIR/trajectory.npz and DIR/trajectory.csv",
        description="Solve the multi-phase collocation NLP of TASK.toml with IPOPT and write the plan: "
        "report.json (status, timings, physical checks), trajectory.npz (knots and 250 Hz samples, "
        "Pinocchio conventions) and trajectory.csv (the 250 Hz samples).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    pl.add_argument("task", help="task file (TOML), e.g. tasks/trot.toml")
    pl.add_argument("--out", "-o", help="output directory (default: runs/<task name>)")
    pl.add_argument("--warm-start", metavar="NPZ", help="initial guess from a previous trajectory.npz")
    pl.add_argument("--quiet", "-q", action="store_true", help="no per-iteration solver output")
    pl.add_argument("--tol", type=float, help="IPOPT tolerance (overrides solver.tol)")
    pl.add_argument("--max-iter", type=int, help="IPOPT iteration limit (overrides solver.max_iter)")
    pl.add_argument("--max-time", type=float, metavar="S", help="wall-clock limit in seconds, all refinement rounds "
                    "together (overrides solver.max_time; default 600)")
    pl.add_argument("--ipopt", action="append", default=[], metavar="KEY=VALUE", help="any IPOPT option, repeatable")
    pl.add_argument("--plots", action="store_true", help="also write DIR/plots/*.png (as 'pdircol plot DIR')")
    pl.add_argument("--force", action="store_true", help="write the plan into --out even if it is not converged "
                    "and accurate and --out holds one that is (default: beside it, in OUT.failed)")

    def run_dir_command(name, **kw):
        """A sub-command working on a plan directory (``DIR`` with ``trajectory.npz``)."""
        c = sub.add_parser(name, **kw)
        c.add_argument("dir", help="a plan directory (with trajectory.npz), e.g. runs/trot")
        c.add_argument("--force", action="store_true", help="use a plan that is not converged and accurate")
        return c

    run_dir_command(
        "plot",
        help="figures of a plan (and its MuJoCo track, if any) into DIR/plots/*.png",
        description="Ground reaction forces (paper Fig. 3), base pose planned vs tracked (Fig. 4), foot positions "
        "(Fig. 5), joint torques with limits, acceleration-constraint violation eta (Fig. 7), stance-foot speed "
        "(Fig. 8) and friction-cone usage; phases shaded by contact set.",
    )

    vw = run_dir_command(
        "view",
        help="write DIR/motion.html: a self-contained page that plays the motion in 3D (and the track, if any)",
        description="Write DIR/motion.html, one self-contained HTML file (no server, no network access) that plays "
        "the plan in 3D with the robot's meshes, contact feet and ground reaction forces, and the MuJoCo-tracked "
        "motion as a semi-transparent copy when DIR/track.npz exists. Open it in any browser with WebGL2.",
    )
    vw.add_argument("--fps", type=float, default=50.0, help="frames per second stored in the page (default 50)")

    rd = run_dir_command(
        "render",
        help="video of the plan (and its MuJoCo track beside it, if any): DIR/motion.mp4 and DIR/motion.gif",
        description="Render the plan kinematically with the robot's meshes in MuJoCo, offscreen (EGL or OSMesa, "
        "no display needed), camera following the base, planned stance feet marked red; with DIR/track.npz the "
        "tracked simulation is rendered beside it. Real time by default.",
    )
    rd.add_argument("--fps", type=int, default=30, help="frames per second (default 30)")
    rd.add_argument("--size", default="640x480", metavar="WxH", help="frame size of one view (default 640x480)")
    rd.add_argument("--speed", type=float, default=1.0, help="playback speed, 0.25 = slow motion (default 1)")
    rd.add_argument("--no-gif", action="store_true", help="skip motion.gif")
    rd.add_argument("--quiet", "-q", action="store_true", help="no progress output")

    tr = run_dir_command(
        "track",
        help="execute DIR/trajectory.npz in MuJoCo under the whole-body controller; write DIR/track.json + .png",
        description="Simulate the plan in MuJoCo (model built from the robot's URDF) under the whole-body "
        "feedback-linearization controller (250 Hz, paper eq. 28-30; or --controller lqr) over a joint PD (1 kHz), "
        "then hold the final posture. Writes DIR/track.json (fell, base errors, foot slip, max torque, real-time "
        "factor, options), DIR/track.npz (the 250 Hz log) and DIR/track.png (plan vs executed base, torque split).",
        epilog=TRACK_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    tr.add_argument("--mass-scale", type=float, default=1.0, help="scale every mass and inertia in the simulator")
    tr.add_argument("--friction", type=float, default=None, help="simulator friction coefficient of the feet and "
                    "of the surfaces without one of their own in the task (default 1.0)")
    tr.add_argument("--push", metavar="F:AXIS:MS", help="push the base with F newtons along x|y|z for MS ms, "
                    "starting at the middle of the motion, e.g. 60:x:40")  # fmt: skip
    tr.add_argument("--noise", type=float, default=0.0, metavar="SIGMA",
                    help="state-estimate noise: base pose std SIGMA (m, rad), base velocity std 10*SIGMA")  # fmt: skip
    tr.add_argument("--no-feedback", action="store_true", help="feed-forward + joint PD only (the baseline)")
    tr.add_argument("--foot-placement", action="store_true", help="swing feet land at the capture point of the base's "
                    "velocity error (beyond the paper's controller; pdircol.control.footstep)")  # fmt: skip
    tr.add_argument("--controller", default="wbc", metavar="NAME",
                    help="wbc: the paper's feedback linearization (default); lqr: time-varying LQR along the plan in "
                    "the constraint-consistent subspace (beyond the paper; pdircol.control.lqr)")  # fmt: skip
    tr.add_argument("--feet-only-contacts", action="store_true", help="only the feet collide with the terrain, as in "
                    "the plan's model (default: shins, thighs and trunk too; their closest approach is measured "
                    "either way)")  # fmt: skip
    tr.add_argument("--hold", type=float, default=1.0, help="seconds of holding the final posture (default 1)")
    tr.add_argument("--seed", type=int, default=0, help="seed of the noise")
    tr.add_argument("--no-plot", action="store_true", help="skip track.png")
    tr.add_argument("--quiet", "-q", action="store_true", help="no progress output")
    return p


TRACK_EPILOG = """exit codes: 0 tracked without falling, 1 the robot fell or ended more than 5 cm or 10 deg off the
plan's final base pose (track.json is still written),
2 bad input (no plan in DIR, malformed option), 3 internal error.
"""


MAX_HOLD_S = 60.0  # track --hold
OFF_PLAN_M, OFF_PLAN_DEG = 0.05, 10.0  # track: ends this far from the plan's final base pose = not executed
MAX_FPS = 120  # render / view --fps
MIN_SPEED = 0.05  # render --speed in [0.05, 20]
MAX_SIZE = 4096  # render --size, pixels per side


def _ipopt_value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def _cmd_plan(args) -> int:
    from .ocp.task import load_task

    task = load_task(args.task)
    out = Path(args.out) if args.out else Path("runs") / task.name
    if args.warm_start and not Path(args.warm_start).is_file():
        raise _input_error("--warm-start", f"no file at '{args.warm_start}'")
    opts = {}
    if args.tol is not None:
        if not (math.isfinite(args.tol) and args.tol > 0):
            raise _input_error("--tol", f"must be a positive number, got {args.tol}")
        opts["tol"] = args.tol
    if args.max_iter is not None:
        if args.max_iter < 0:
            raise _input_error("--max-iter", f"must be >= 0, got {args.max_iter}")
        opts["max_iter"] = args.max_iter
    if args.max_time is not None and not (math.isfinite(args.max_time) and args.max_time > 0):
        raise _input_error("--max-time", f"must be a positive number of seconds, got {args.max_time}")
    created = not out.exists()
    _check_writable(out)
    try:
        return _plan_into(args, task, out, opts)
    except BaseException:
        if created and out.is_dir() and not any(out.iterdir()):  # refused or failed before writing: leave no trace
            out.rmdir()
        raise


def _plan_into(args, task, out: Path, opts: dict) -> int:
    from .planner import plan

    for kv in args.ipopt:
        if "=" not in kv:
            raise _input_error("--ipopt", f"'{kv}' must be KEY=VALUE, e.g. --ipopt mu_strategy=monotone")
        k, v = kv.split("=", 1)
        opts[k.strip()] = _ipopt_value(v.strip())
    if not args.quiet:
        nodes = f"{task.n_nodes} nodes" if task.n_nodes else "default nodes"
        print(f"pdircol: planning '{task.name}' ({task.n_phases} phases, {nodes}) -> {out}", file=sys.stderr)
    result = plan(task, out=out, warm_start=args.warm_start, options=opts, progress=not args.quiet, force=args.force,
                  max_time=args.max_time)  # fmt: skip
    rep = result.report
    if result.interrupted is not None:
        from .rundir import interrupted_dir

        print(f"pdircol: interrupted ({rep['interrupted']}) after {rep['iterations']} iterations; {out} is "
              f"untouched, the best iterate is in {interrupted_dir(out)}", file=sys.stderr)  # fmt: skip
        return 128 + int(result.interrupted)
    if result.saved_to is not None and result.saved_to != out:
        print(f"pdircol: this plan is '{rep['status']}': the converged, accurate plan in {out} is kept, this one is "
              f"in {result.saved_to} (--force replaces it)", file=sys.stderr)  # fmt: skip
        out = result.saved_to
    if args.plots:
        _write_plots(out)
    if args.quiet:  # the notes are worth a line even without progress output
        for line in rep.get("assumptions", []):
            print(f"pdircol: note: {line}", file=sys.stderr)
    if rep.get("violations"):
        from .ocp.diagnosis import violations_line

        print(f"pdircol: still violated: {violations_line(rep['violations'], result.robot.weight)}", file=sys.stderr)
    elif rep.get("violations") == []:  # not converged, yet every row holds
        from .ocp.diagnosis import SHOWN

        print(f"pdircol: the best iterate meets every constraint (within {SHOWN:g}); IPOPT stopped before it proved "
              "it optimal (a [cost] converges slowly with L-BFGS) and no refinement round followed", file=sys.stderr)
    body = rep["checks"].get("body_clearance_min_m")
    if body is not None and body < -result.task.penetration_tolerance:
        part = rep["checks"]["body_clearance_part"]
        why = ("between the knots, where it is kept above it" if part in result.task.guarded_parts else
               "the refinement rounds ran out before it was kept above it; [accuracy] max_rounds")  # fmt: skip
        print(f"pdircol: note: {part} cuts {-1e3 * body:.1f} mm into the terrain ({why})", file=sys.stderr)
    print(summary_line(rep, out))
    return 0 if rep["converged"] and rep["accurate"] else 1


def _check_writable(out: Path) -> None:
    """Fail before the solve, not after it, when the plan cannot be written to ``out``."""
    if out.exists() and not out.is_dir():
        raise _input_error("--out", f"'{out}' exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".pdircol-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise _input_error("--out", f"cannot write to '{out}': {exc.strerror or exc}") from None


def summary_line(rep: dict, out) -> str:
    """The one-line result of ``pdircol plan``: status, effort, the motion, and its worst rollout error."""
    c = rep["checks"]
    rounds = len(rep.get("refinement") or [1])
    tol = rep.get("accuracy", {})
    over = "" if rep.get("accurate") else " (over the tolerance " + (
        f"{tol.get('position_m', 0) * 1e3:.1f} mm / {tol.get('velocity_m_s', 0):.2f} m/s / "
        f"{tol.get('joint_velocity_rad_s', 0):.1f} rad/s)")  # fmt: skip
    return (
        f"{rep['status']}: {rep['iterations']} iterations in {rounds} round{'s' if rounds > 1 else ''}, solve "
        f"{rep['solve_time_s']:.2f} s (build {rep['build_time_s']:.2f} s); {rep['nodes']} knots, motion "
        f"{rep['motion_time_s']:.2f} s, final base x={rep['final_base']['xyz'][0]:.3f} "
        f"y={rep['final_base']['xyz'][1]:.3f} yaw={rep['final_base']['rpy_deg'][2]:.1f} deg; "
        f"rollout {c['rollout_position_error_max_m'] * 1e3:.2f} mm / {c['rollout_velocity_error_max_m_s']:.3f} m/s / "
        f"{c['rollout_joint_velocity_error_max_rad_s']:.2f} rad/s{over}; eta {c['eta_max_dense']:.1e} -> {out}"
    )


def _check_finished(run_dir, force: bool) -> None:
    """Refuse (exit 2) a plan that did not converge or is not accurate, unless ``force`` (then one line says so)."""
    from .rundir import finished, plan_file, read_report

    rep = read_report(plan_file(run_dir).parent) or {}
    if rep and not finished(rep):
        if not force:
            raise PdircolError(f"{run_dir}: this plan is '{rep.get('status')}' (not a converged, accurate plan); "
                               "plan it again, or add --force to use it anyway")  # fmt: skip
        print(f"pdircol: note: this plan is '{rep.get('status')}' (not a converged, accurate plan); using it anyway",
              file=sys.stderr)  # fmt: skip


def _write_plots(run_dir) -> list:
    from .viz.plots import write_plots

    paths = write_plots(run_dir)
    print(f"wrote {len(paths)} figures to {paths[0].parent}: " + ", ".join(p.name for p in paths))
    return paths


def _cmd_render(args) -> int:
    from .viz.render import render_motion  # first: it selects offscreen OpenGL before MuJoCo is imported

    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
    except ValueError:
        raise PdircolError(f"--size: expected WIDTHxHEIGHT, e.g. 640x480, got '{args.size}'") from None
    if not (math.isfinite(args.fps) and 0 < args.fps <= MAX_FPS):
        raise PdircolError(f"--fps: must be in (0, {MAX_FPS}], got {args.fps:g}")
    if not (math.isfinite(args.speed) and MIN_SPEED <= args.speed <= 1 / MIN_SPEED):
        raise PdircolError(f"--speed: must be in [{MIN_SPEED:g}, {1 / MIN_SPEED:g}], got {args.speed:g}")
    if not (16 <= w <= MAX_SIZE and 16 <= h <= MAX_SIZE):
        raise PdircolError(f"--size: each side in [16, {MAX_SIZE}], got {args.size}")
    paths = render_motion(args.dir, fps=args.fps, size=(w, h), speed=args.speed, gif=not args.no_gif,
                          progress=not args.quiet)  # fmt: skip
    print("wrote " + ", ".join(f"{p} ({p.stat().st_size / 1e6:.1f} MB)" for p in paths))
    return 0


def _cmd_track(args) -> int:
    from .sim.mujoco_model import SIM_FRICTION
    from .sim.simulation import CONTROLLERS, Push, TrackOptions
    from .tracking import track

    if args.friction is None:
        args.friction = SIM_FRICTION
    for name in ("mass_scale", "friction"):
        if not (math.isfinite(getattr(args, name)) and getattr(args, name) > 0):
            raise PdircolError(f"--{name.replace('_', '-')}: must be a positive number")
    if not (math.isfinite(args.noise) and math.isfinite(args.hold)) or args.noise < 0 or args.hold < 0:
        raise PdircolError("--noise and --hold must be numbers >= 0")
    if args.hold > MAX_HOLD_S:
        raise PdircolError(f"--hold: at most {MAX_HOLD_S:g} s of standing after the plan, got {args.hold:g}")
    if args.controller not in CONTROLLERS:
        raise PdircolError(f"--controller: one of {', '.join(CONTROLLERS)}, got '{args.controller}'")
    opts = TrackOptions(
        mass_scale=args.mass_scale, friction=args.friction, push=Push.parse(args.push) if args.push else None,
        noise=args.noise, feedback=not args.no_feedback, seed=args.seed, hold=args.hold,
        foot_placement=args.foot_placement, controller=args.controller, body_contacts=not args.feet_only_contacts,
    )  # fmt: skip
    m = track(args.dir, opts, progress=not args.quiet, plot=not args.no_plot)
    off = m["base_pos_err_final_m"] > OFF_PLAN_M or m["base_rot_err_final_deg"] > OFF_PLAN_DEG
    verdict = "tracked"
    if m["fell"]:
        verdict = "FELL"
    elif off:
        verdict = f"OFF THE PLAN (> {100 * OFF_PLAN_M:g} cm or {OFF_PLAN_DEG:g} deg)"
    print(
        f"{verdict}: base error final {m['base_pos_err_final_m'] * 100:.1f} cm / "
        f"{m['base_rot_err_final_deg']:.1f} deg (max {m['base_pos_err_max_m'] * 100:.1f} cm / "
        f"{m['base_rot_err_max_deg']:.1f} deg), foot slip {m['foot_slip_max_m'] * 1000:.1f} mm, "
        f"max |tau| {m['tau_abs_max']:.0f} Nm, real-time factor {m['realtime_factor']:.1f} -> {args.dir}/track.json"
    )
    if m["fell"]:
        others = [f"--controller {c}" for c in CONTROLLERS if c != args.controller]
        others += [] if args.foot_placement else ["--foot-placement"]
        print(f"pdircol: note: it fell at t = {m['simulated_time_s']:.2f} s (base rotation error up to "
              f"{m['base_rot_err_max_deg']:.0f} deg); {' or '.join(others)} may hold it (bench/controllers.md "
              "compares them)", file=sys.stderr)  # fmt: skip
    if not m["fell"] and not off and (m["base_pos_err_max_m"] > OFF_PLAN_M or m["base_rot_err_max_deg"] > OFF_PLAN_DEG):
        worst = (f"{m['base_rot_err_max_deg']:.1f} deg at t = {m['base_rot_err_max_t']:.2f} s"
                 if m["base_rot_err_max_deg"] > OFF_PLAN_DEG else
                 f"{100 * m['base_pos_err_max_m']:.1f} cm at t = {m['base_pos_err_max_t']:.2f} s")  # fmt: skip
        print(f"pdircol: note: it ends on the plan but was off it on the way ({worst}; more than {100 * OFF_PLAN_M:g} "
              f"cm or {OFF_PLAN_DEG:g} deg); --controller lqr or --foot-placement act against such leans",
              file=sys.stderr)  # fmt: skip
    closest = m.get("body_terrain_closest")
    if closest is not None and m["body_terrain_clearance_min_m"] < 0:
        depth = -1e3 * m["body_terrain_clearance_min_m"]
        how = (f"passed {depth:.1f} mm into the terrain" if args.feet_only_contacts else
               f"struck the terrain ({depth:.1f} mm deep)")  # fmt: skip
        print(f"pdircol: note: {closest['geom']} {how} at t = {closest['t']:.2f} s (a plan keeps the legs and "
              "trunk above the terrain at its knots; off the plan, they may still strike)", file=sys.stderr)
    return 1 if m["fell"] or off else 0


def _input_error(field, msg):
    from .errors import TaskError

    return TaskError(field, msg)


_python_show_warning = None  # warnings.showwarning as it was before main() installed _show_warning


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """pdircol's own warnings as one ``pdircol: warning:`` line (no source line); other packages' as Python shows
    them."""
    if f"{os.sep}pdircol{os.sep}" in str(filename):
        print(f"pdircol: warning: {message}", file=sys.stderr if file is None else file)
    else:
        _python_show_warning(message, category, filename, lineno, file, line)


def main(argv=None) -> int:
    import warnings

    global _python_show_warning
    if warnings.showwarning is not _show_warning:
        _python_show_warning, warnings.showwarning = warnings.showwarning, _show_warning
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    previous = interrupts.install()  # a Ctrl-C is recorded too, in case its KeyboardInterrupt is lost
    try:
        _import_deferring_ctrl_c(COMMAND_MODULES[args.command])
        if args.command == "plan":
            return _cmd_plan(args)
        _check_finished(args.dir, args.force)
        if args.command == "track":
            return _cmd_track(args)
        if args.command == "render":
            return _cmd_render(args)
        if args.command == "plot":
            _write_plots(args.dir)
            return 0
        if args.command == "view":
            from .viz.viewer import write_viewer

            if not (math.isfinite(args.fps) and 0 < args.fps <= MAX_FPS):
                raise PdircolError(f"--fps: must be in (0, {MAX_FPS}], got {args.fps:g}")
            path = write_viewer(args.dir, fps=args.fps)
            print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
            return 0
    except PdircolError as exc:
        print(f"pdircol: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        global _KEYBOARD_INTERRUPT
        _KEYBOARD_INTERRUPT = True
        print("pdircol: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: say so in one line, keep the traceback out of the user's way
        print(f"pdircol: internal error: {type(exc).__name__}: {exc} (set PDIRCOL_DEBUG=1 for a traceback)",
              file=sys.stderr)  # fmt: skip
        import os

        if os.environ.get("PDIRCOL_DEBUG"):
            raise
        return 3
    finally:
        interrupts.uninstall(previous)
    return 2


_KEYBOARD_INTERRUPT = False  # main() caught a Ctrl-C outside the solve (no plan written)

# The modules a command needs, imported first (render's first: it selects offscreen OpenGL before MuJoCo loads).
COMMAND_MODULES = {"plan": "pdircol.planner", "track": "pdircol.tracking", "render": "pdircol.viz.render",
                   "plot": "pdircol.viz.plots", "view": "pdircol.viz.viewer"}  # fmt: skip


def _import_deferring_ctrl_c(module: str) -> None:
    """Import ``module`` (Pinocchio, IPOPT, MuJoCo: ~1 s) with a Ctrl-C held until the import is done, then raised:
    a KeyboardInterrupt raised inside an import can be dropped by CPython (:mod:`pdircol.interrupts`)."""
    import importlib
    import signal

    held = []
    try:
        previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    except ValueError:  # not the main thread: nothing to defer
        importlib.import_module(module)
        return
    try:
        importlib.import_module(module)
    finally:
        signal.signal(signal.SIGINT, previous)
    if held:
        raise KeyboardInterrupt


def entry() -> None:
    """The console script: ``main()``'s exit code. After a Ctrl-C or SIGTERM (130, 143; what was saved is written and
    closed) the process ends at once: CPython would otherwise end it by SIGINT itself (-2) when the interrupt had
    escaped a ``PyRun_*`` call of an extension's initialization, even one caught later (measured: once in 50 Ctrl-Cs
    0.25 s after the start), and its teardown takes another 0.1 s."""
    code = main()
    if _KEYBOARD_INTERRUPT or code in (130, 143):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
