"""Figures (matplotlib, PNG, no display needed)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import friction
from ..model.coordinates import base_rpy


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rpy_deg(Q: np.ndarray) -> np.ndarray:
    out = np.array([base_rpy(q) for q in Q])
    return np.degrees(np.unwrap(out, axis=0))


def shade_phases(ax, t, contact):
    """Shade the time axis by planned contact set (one colour per distinct set), label it once."""
    keys = ["".join("1" if c else "0" for c in row) for row in contact]
    colours = {}
    start = 0
    for i in range(1, len(keys) + 1):
        if i == len(keys) or keys[i] != keys[start]:
            k = keys[start]
            if k not in colours:
                colours[k] = f"C{len(colours) % 10}"
            ax.axvspan(t[start], t[min(i, len(t) - 1)], color=colours[k], alpha=0.08, lw=0)
            start = i
    return colours


def plot_tracking(log, robot, path, title: str = "", feedback: str = "eq. 30") -> None:
    """Planned vs executed base position and orientation (paper Fig. 4) and the feed-forward vs feedback
    torque split for two legs (paper Fig. 6)."""
    plt = _mpl()
    t = log.t
    fig, axes = plt.subplots(2, 2, figsize=(13, 8.5), constrained_layout=True)
    ax = axes[0, 0]
    for i, name in enumerate("xyz"):
        ax.plot(t, log.q_ref[:, i], f"C{i}--", lw=1.2, label=f"{name} plan")
        ax.plot(t, log.q[:, i], f"C{i}-", lw=1.5, label=f"{name} executed")
    shade_phases(ax, t, log.planned_contact)
    ax.set(xlabel="time [s]", ylabel="base position [m]", title="base position (plan dashed)")
    ax.legend(ncol=3, fontsize=8)
    ax = axes[0, 1]
    rr, re = _rpy_deg(log.q_ref), _rpy_deg(log.q)
    for i, name in enumerate(("roll", "pitch", "yaw")):
        ax.plot(t, rr[:, i], f"C{i}--", lw=1.2, label=f"{name} plan")
        ax.plot(t, re[:, i], f"C{i}-", lw=1.5, label=f"{name} executed")
    shade_phases(ax, t, log.planned_contact)
    ax.set(xlabel="time [s]", ylabel="base orientation [deg]", title="base orientation (plan dashed)")
    ax.legend(ncol=3, fontsize=8)
    names = robot.joint_names
    legs = _two_legs(robot)
    for col, (leg, idx) in enumerate(legs):
        ax = axes[1, col]
        for c, i in enumerate(idx):
            ax.plot(t, log.tau_ff[:, i], f"C{c}-", lw=1.5, label=f"{names[i]} feed-forward u*")
            ax.plot(t, log.tau_fb[:, i] + log.tau_pd[:, i], f"C{c}:", lw=1.5, label=f"{names[i]} feedback")
        shade_phases(ax, t, log.planned_contact)
        ax.set(xlabel="time [s]", ylabel="torque [Nm]",
               title=f"{leg}: feed-forward vs feedback ({feedback} + joint PD)")  # fmt: skip
        ax.legend(ncol=2, fontsize=7)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _legs(robot) -> dict:
    """Joint indices per leg, grouped by joint-name prefix (``lf_haa_joint`` -> ``lf``)."""
    groups = {}
    for i, n in enumerate(robot.joint_names):
        groups.setdefault(n.split("_")[0], []).append(i)
    return groups


def _two_legs(robot):
    """A front and a hind leg (by joint-name prefix), falling back to the first and last group."""
    groups = _legs(robot)
    keys = list(groups)
    front = next((k for k in keys if k.lower().startswith(("lf", "fl"))), keys[0])
    hind = next((k for k in keys if k.lower().startswith(("rh", "rr", "hr"))), keys[-1])
    return [(front, groups[front]), (hind, groups[hind])]


# plan figures (pdircol plot) ---------------------------------------------------------------------------------
def _eta_dense(robot, dense: dict) -> np.ndarray:
    """|Jc qdd + Jdot_c qd| of the planned stance feet along the 250 Hz samples (paper Fig. 7)."""
    from ..model.projected import eta

    q, v, a, contact = dense["q"], dense["v"], dense["a"], dense["contact"]
    return np.array([eta(robot, q[i], v[i], a[i], contact[i]) for i in range(len(q))])


COLOUR_NAMES = ["blue", "orange", "green", "red", "purple", "brown", "pink", "grey", "olive", "cyan"]


def _finish(fig, ax_list, t, contact, path, title):
    colours = {}
    for ax in ax_list:
        colours = shade_phases(ax, t, contact)
        ax.grid(alpha=0.3)
    key = ", ".join(f"{k} {COLOUR_NAMES[int(c[1:])]}" for k, c in colours.items())
    fig.suptitle(f"{title}\nbackground: contact set ({key})", fontsize=10)
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)


@dataclass
class _PlanFigures:
    """What every plan figure reads: the 250 Hz samples of ``trajectory.npz`` and where the figures go."""

    plt: object
    z: object  # the rundir.PlanFile
    robot: object
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    contact: np.ndarray
    forces: np.ndarray
    feet: list
    outd: object
    name: str
    mu: float
    track_log: dict | None


def plot_plan(plan, robot, mu: float = friction.DEFAULT_FRICTION, track_log=None) -> list:
    """All plan figures of a :class:`pdircol.rundir.PlanFile` into ``DIR/plots``; returns the paths."""
    d = plan.directory
    z = plan.dense
    t, q, v, tau, contact = z["t"], z["q"], z["v"], z["tau"], z["contact"].astype(bool)
    outd = d / "plots"
    outd.mkdir(exist_ok=True)
    fig_data = _PlanFigures(_mpl(), plan, robot, t, q, v, tau, contact, z["forces"], list(robot.feet), outd,
                            d.name, mu, track_log)  # fmt: skip
    figures = (_plot_forces, _plot_base, _plot_feet, _plot_torques, _plot_constraints, _plot_friction, _plot_body)
    if not plan.terrain.flat:
        figures += (_plot_terrain,)
    return [draw(fig_data) for draw in figures]


def _plot_forces(fd: _PlanFigures):
    """Ground reaction forces (paper Fig. 3)."""
    plt, t, contact, forces, feet, outd, name = fd.plt, fd.t, fd.contact, fd.forces, fd.feet, fd.outd, fd.name
    fig, axes = plt.subplots(len(feet), 1, figsize=(10, 2.1 * len(feet)), sharex=True, constrained_layout=True)
    for j, ax in enumerate(np.atleast_1d(axes)):
        for c, lab in enumerate("xyz"):
            ax.plot(t, forces[:, j, c], f"C{c}", lw=1.4, label=f"f_{lab}")
        ax.set_ylabel(f"{feet[j]} [N]")
        ax.legend(ncol=3, fontsize=8, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    path = outd / "forces.png"
    _finish(fig, np.atleast_1d(axes), t, contact, path, f"{name}: ground reaction forces (world frame)")
    return path


def _plot_base(fd: _PlanFigures):
    """Base position and orientation (Fig. 4), planned vs tracked."""
    plt, t, q, contact, outd, name, track_log = fd.plt, fd.t, fd.q, fd.contact, fd.outd, fd.name, fd.track_log
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True, constrained_layout=True)
    rpy = _rpy_deg(q)
    for i, lab in enumerate("xyz"):
        axes[0].plot(t, q[:, i], f"C{i}", lw=1.5, label=f"{lab} plan")
    for i, lab in enumerate(("roll", "pitch", "yaw")):
        axes[1].plot(t, rpy[:, i], f"C{i}", lw=1.5, label=f"{lab} plan")
    if track_log is not None:
        tt, qt = track_log["t"], track_log["q"]
        rt = _rpy_deg(qt)
        for i in range(3):
            axes[0].plot(tt, qt[:, i], f"C{i}--", lw=1.2, label=f"{'xyz'[i]} tracked (MuJoCo)")
            axes[1].plot(tt, rt[:, i], f"C{i}--", lw=1.2, label=f"{('roll', 'pitch', 'yaw')[i]} tracked")
    axes[0].set_ylabel("base position [m]")
    axes[1].set_ylabel("base orientation [deg]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.legend(ncol=3, fontsize=8)
    path = outd / "base.png"
    _finish(fig, axes, t, contact, path, f"{name}: base pose" + (" (plan solid, tracked dashed)"
                                                                        if track_log is not None else ""))
    return path


def _plot_feet(fd: _PlanFigures):
    """Foot positions (Fig. 5)."""
    plt, robot, t, q, contact, feet, outd = fd.plt, fd.robot, fd.t, fd.q, fd.contact, fd.feet, fd.outd
    name = fd.name
    P = np.array([robot.foot_positions(qq) for qq in q])
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True, constrained_layout=True)
    for c, lab in enumerate("xyz"):
        for j, f in enumerate(feet):
            axes[c].plot(t, P[:, j, c], f"C{j}", lw=1.4, label=f)
        axes[c].set_ylabel(f"foot {lab} [m]")
    axes[0].legend(ncol=len(feet), fontsize=8)
    axes[-1].set_xlabel("time [s]")
    path = outd / "feet.png"
    _finish(fig, axes, t, contact, path, f"{name}: foot positions (contact frames)")
    return path


def _plot_torques(fd: _PlanFigures):
    """Joint torques with their limits."""
    plt, robot, t, tau, contact, outd, name = fd.plt, fd.robot, fd.t, fd.tau, fd.contact, fd.outd, fd.name
    names = robot.joint_names
    groups = _legs(robot)
    fig, axes = plt.subplots(len(groups), 1, figsize=(10, 2.1 * len(groups)), sharex=True, constrained_layout=True)
    for ax, (leg, idx) in zip(np.atleast_1d(axes), groups.items(), strict=True):
        for c, i in enumerate(idx):
            ax.plot(t, tau[:, i], f"C{c}", lw=1.4, label=names[i])
            ax.axhline(robot.tau_limit[i], color=f"C{c}", ls=":", lw=0.8)
            ax.axhline(-robot.tau_limit[i], color=f"C{c}", ls=":", lw=0.8)
        ax.set_ylabel(f"{leg} [Nm]")
        ax.legend(ncol=len(idx), fontsize=8, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    path = outd / "torques.png"
    _finish(fig, np.atleast_1d(axes), t, contact, path, f"{name}: joint torques (dotted: limits)")
    return path


def _plot_constraints(fd: _PlanFigures):
    """eta (Fig. 7) and the stance-foot speed (Fig. 8)."""
    plt, robot, t, q, v, contact, feet = fd.plt, fd.robot, fd.t, fd.q, fd.v, fd.contact, fd.feet
    outd, name, z = fd.outd, fd.name, fd.z
    eta = _eta_dense(robot, z.dense)
    vel = np.array([robot.foot_velocities(qq, vv) for qq, vv in zip(q, v, strict=True)])
    speed = np.linalg.norm(vel, axis=2)
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True, constrained_layout=True)
    axes[0].semilogy(t, np.maximum(eta, 1e-17), "k", lw=1.2)
    axes[0].set_ylabel("eta = |Jc qdd + dJc qd| [m/s^2]")
    axes[0].set_ylim(1e-17, 1e-6)
    for j, f in enumerate(feet):
        sp = np.where(contact[:, j], speed[:, j], np.nan)
        axes[1].plot(t, 1e3 * sp, f"C{j}", lw=1.4, label=f)
    axes[1].set_ylabel("stance-foot speed [mm/s]")
    axes[1].set_xlabel("time [s]")
    axes[1].legend(ncol=len(feet), fontsize=8)
    path = outd / "constraints.png"
    _finish(fig, axes, t, contact, path, f"{name}: acceleration-constraint violation (Fig. 7) and stance-foot "
                                              "speed (Fig. 8)")  # fmt: skip
    return path


def _plot_friction(fd: _PlanFigures):
    """Friction-cone usage of the stance feet."""
    plt, t, contact, forces, feet, outd, name = fd.plt, fd.t, fd.contact, fd.forces, fd.feet, fd.outd, fd.name
    mu = fd.mu
    fig, ax = plt.subplots(1, 1, figsize=(10, 3.5), constrained_layout=True)
    for j, f in enumerate(feet):
        use = np.where(contact[:, j], friction.usage(forces[:, j], mu), np.nan)
        ax.plot(t, use, f"C{j}", lw=1.4, label=f)
    ax.axhline(1.0, color="r", ls="--", lw=1, label="cone boundary")
    ax.set(xlabel="time [s]", ylabel=f"|f_xy| / (mu f_z), mu = {mu:g}", ylim=(0, 1.1))
    ax.legend(ncol=len(feet) + 1, fontsize=8)
    path = outd / "friction.png"
    _finish(fig, [ax], t, contact, path, f"{name}: friction-cone usage of the stance feet")
    return path


BODY_PARTS_SHOWN = 6  # body.png draws the parts that come closest to the terrain


def _plot_body(fd: _PlanFigures):
    """The clearance above the terrain of the body's parts that come closest to it (legs, trunk:
    :mod:`pdircol.model.collision`; what the plan keeps >= 0 once a part cut into the terrain)."""
    from ..model.collision import BodyKinematics, body_parts

    plt, robot, t, q, contact, outd, name = fd.plt, fd.robot, fd.t, fd.q, fd.contact, fd.outd, fd.name
    kin = BodyKinematics(robot, body_parts(robot))
    C = kin.point_clearance(kin.evaluate(q, False)[0], fd.z.terrain)  # (T, N)
    per_part = np.full((len(t), len(kin.parts)), np.inf)
    for i in range(len(kin.parts)):
        per_part[:, i] = C[:, kin.part_of == i].min(axis=1)
    closest = np.argsort(per_part.min(axis=0))[:BODY_PARTS_SHOWN]
    fig, ax = plt.subplots(1, 1, figsize=(10, 3.8), constrained_layout=True)
    for c, i in enumerate(closest):
        ax.plot(t, 1e3 * np.where(np.isfinite(per_part[:, i]), per_part[:, i], np.nan), f"C{c}", lw=1.4,
                label=kin.parts[i].name)  # fmt: skip
    ax.axhline(0.0, color="r", ls="--", lw=1, label="terrain")
    low = float(np.nanmin(np.where(np.isfinite(per_part[:, closest]), per_part[:, closest], np.nan)))
    ax.set(xlabel="time [s]", ylabel="clearance [mm]", ylim=(min(-2.0, 1e3 * low - 2.0), max(60.0, 1e3 * low + 20.0)))
    ax.legend(ncol=4, fontsize=8)
    path = outd / "body.png"
    _finish(fig, [ax], t, contact, path, f"{name}: the body's parts closest to the terrain (legs, trunk)")
    return path


def _plot_terrain(fd: _PlanFigures):
    """Foot heights against the terrain profile under them (side view, x-z), stance samples marked."""
    plt, robot, q, contact, feet, outd, name = fd.plt, fd.robot, fd.q, fd.contact, fd.feet, fd.outd, fd.name
    terrain = fd.z.terrain
    P = np.array([robot.foot_positions(qq) for qq in q])
    fig, axes = plt.subplots(len(feet), 1, figsize=(10, 1.9 * len(feet)), sharex=True, constrained_layout=True)
    xs = np.linspace(P[..., 0].min() - 0.2, P[..., 0].max() + 0.2, 800)
    for j, ax in enumerate(np.atleast_1d(axes)):
        h = terrain.height(xs, np.full_like(xs, P[:, j, 1].mean()))
        ax.fill_between(xs, np.where(np.isfinite(h), h, np.nan), -0.05, color="0.6", step="mid", label="terrain")
        ax.plot(P[:, j, 0], P[:, j, 2], f"C{j}", lw=1.3, label=f"{feet[j]} (plan)")
        ax.plot(P[contact[:, j], j, 0], P[contact[:, j], j, 2], "k.", ms=2, label="stance")
        ax.set_ylabel("z [m]")
        ax.set_ylim(-0.05, max(0.1, float(P[..., 2].max()) + 0.03))
        ax.legend(ncol=3, fontsize=8, loc="upper left")
    np.atleast_1d(axes)[-1].set_xlabel("x [m] (terrain along each foot's mean y)")
    fig.suptitle(f"{name}: foot heights over the terrain")
    path = outd / "terrain.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_plots(run_dir) -> list:
    """``pdircol plot DIR``: the plan figures, with the MuJoCo track when ``DIR/track.npz`` exists."""
    from .. import rundir

    plan = rundir.read_plan(run_dir)
    d = plan.directory
    robot = plan.load_robot()
    report = rundir.read_report(d) or {}
    mu = report.get("friction", friction.DEFAULT_FRICTION)  # the default for plans written before it was recorded
    return plot_plan(plan, robot, mu=mu, track_log=rundir.read_track(d, robot.nq, plan.save_id))
