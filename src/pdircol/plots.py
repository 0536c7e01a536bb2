"""Figures (matplotlib, PNG, no display needed)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _rpy_deg(Q: np.ndarray) -> np.ndarray:
    out = np.array([pin.rpy.matrixToRpy(pin.Quaternion(q[3:7]).normalized().toRotationMatrix()) for q in Q])
    return np.degrees(np.unwrap(out, axis=0))


def shade_phases(ax, t, contact, feet):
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


def plot_tracking(log, robot, path, title: str = "") -> None:
    """Planned vs executed base position and orientation (paper Fig. 4) and the feed-forward vs feedback
    torque split for two legs (paper Fig. 6)."""
    plt = _mpl()
    t = log.t
    fig, axes = plt.subplots(2, 2, figsize=(13, 8.5), constrained_layout=True)
    ax = axes[0, 0]
    for i, name in enumerate("xyz"):
        ax.plot(t, log.q_ref[:, i], f"C{i}--", lw=1.2, label=f"{name} plan")
        ax.plot(t, log.q[:, i], f"C{i}-", lw=1.5, label=f"{name} executed")
    shade_phases(ax, t, log.planned_contact, robot.feet)
    ax.set(xlabel="time [s]", ylabel="base position [m]", title="base position (plan dashed)")
    ax.legend(ncol=3, fontsize=8)
    ax = axes[0, 1]
    rr, re = _rpy_deg(log.q_ref), _rpy_deg(log.q)
    for i, name in enumerate(("roll", "pitch", "yaw")):
        ax.plot(t, rr[:, i], f"C{i}--", lw=1.2, label=f"{name} plan")
        ax.plot(t, re[:, i], f"C{i}-", lw=1.5, label=f"{name} executed")
    shade_phases(ax, t, log.planned_contact, robot.feet)
    ax.set(xlabel="time [s]", ylabel="base orientation [deg]", title="base orientation (plan dashed)")
    ax.legend(ncol=3, fontsize=8)
    names = robot.joint_names
    legs = _two_legs(robot)
    for col, (leg, idx) in enumerate(legs):
        ax = axes[1, col]
        for c, i in enumerate(idx):
            ax.plot(t, log.tau_ff[:, i], f"C{c}-", lw=1.5, label=f"{names[i]} feed-forward u*")
            ax.plot(t, log.tau_fb[:, i] + log.tau_pd[:, i], f"C{c}:", lw=1.5, label=f"{names[i]} feedback")
        shade_phases(ax, t, log.planned_contact, robot.feet)
        ax.set(xlabel="time [s]", ylabel="torque [Nm]", title=f"{leg}: feed-forward vs feedback (eq. 30 + joint PD)")
        ax.legend(ncol=2, fontsize=7)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _two_legs(robot):
    """A front and a hind leg (by joint-name prefix), falling back to the first two groups of three joints."""
    names = robot.joint_names
    groups = {}
    for i, n in enumerate(names):
        groups.setdefault(n.split("_")[0], []).append(i)
    keys = list(groups)
    front = next((k for k in keys if k.lower().startswith(("lf", "fl"))), keys[0])
    hind = next((k for k in keys if k.lower().startswith(("rh", "rr", "hr"))), keys[-1])
    return [(front, groups[front]), (hind, groups[hind])]
