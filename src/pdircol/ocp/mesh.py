"""The time grid of the collocation and its refinement.

A mesh is the number of knots of every phase and bounds on the time step of every interval; the steps themselves
are decision variables (eq. 3, paper IV.D.1), so the optimizer still finds the phase durations and switching
times. :meth:`Mesh.from_task` is the first mesh of a task. :func:`refine` splits every interval whose local error
(:mod:`pdircol.accuracy`) exceeds the tolerance into pieces and carries the solution over to the new mesh as a warm
start: the collocation's Hermite spline sampled at the new knots, torques linear, as in Betts, *Practical Methods
for Optimal Control*, sec. 4.7.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .spline import hermite

# Halving an interval divided its local error by about 2^2.5 on the minimal tasks (Hermite-Simpson is 4th order for
# a fixed trajectory, but the optimizer re-plans the motion on the finer mesh); split so that the predicted error
# lands at TARGET_RATIO of the tolerance, in at most MAX_PIECES pieces per round. Measured over 41 tasks: target
# 0.5 gives mean 2.45 s of solve time over all rounds, 0.7 (fewer pieces, more rounds) 2.74 s.
ERROR_ORDER = 2.5
TARGET_RATIO = 0.5
MAX_PIECES = 4
# In the next round every interval may grow to this factor over its step (a split interval's pieces: over their
# share of the parent's; an accurate interval no more than keeps its predicted error within the tolerance,
# :func:`growth`), and the pieces shrink to half of it below the task's minimum step. Without the bound the
# optimizer (the steps are free, the cost often zero) lengthens intervals that were accurate, or undoes a split:
# trot_over_beam from another start went 0.028 -> 0.051 -> 0.208 m/s over three rounds and ended inaccurate (with
# the bound: accurate in 3 rounds). With the 25 % bound alone trot_onto_platform still ended inaccurate from the
# inverse-dynamics guess (a 0.8-of-tolerance interval grown by 25 % is predicted at 1.4); with the error-based bound
# it is accurate in 3 rounds.
PIECE_STEP_SLACK = 1.25


@dataclass(frozen=True)
class Mesh:
    """Knots per phase (both ends; a boundary knot belongs to both phases), per-interval time-step bounds, and per
    phase the knot at which its swing feet are held at ``limits.swing_height``."""

    knots: tuple[int, ...]
    dt_lo: np.ndarray  # (n_intervals,)
    dt_hi: np.ndarray
    # per phase, the index among its knots of its swing-height knot (not given: :func:`middle_knots`). Refinement
    # carries the knot over (:func:`refine`): the middle of an unevenly split phase is another knot, where the
    # carried-over plan's swing foot may be lower (jump_forward's flight split 4 / 1 x 5 / 3: 19 mm under the bound).
    swing_knots: tuple[int, ...] | None = None

    def __post_init__(self):
        if self.swing_knots is None:
            object.__setattr__(self, "swing_knots", middle_knots(self.knots))

    @property
    def n_intervals(self) -> int:
        return sum(k - 1 for k in self.knots)

    @property
    def n_instants(self) -> int:
        """Distinct time instants (the paper's N): knots minus the duplicated boundary knots."""
        return sum(self.knots) - (len(self.knots) - 1)

    @classmethod
    def from_task(cls, task) -> Mesh:
        """The first mesh: ``limits.dt`` everywhere, ``swing_dt`` in phases with a foot in the air and ``switch_dt``
        on their first and last step."""
        knots = tuple(int(k) for k in task.knots)
        lo, hi = [], []
        for p, n in enumerate(knots):
            swing = not all(task.contacts[p])
            for i in range(n - 1):
                a, b = task.dt
                if swing and task.swing_dt is not None:
                    a, b = max(a, task.swing_dt[0]), min(b, task.swing_dt[1])
                if swing and task.switch_dt is not None and i in (0, n - 2):
                    a, b = max(a, task.switch_dt[0]), min(b, task.switch_dt[1])
                lo.append(a)
                hi.append(b)
        return cls(knots, np.array(lo, dtype=float), np.array(hi, dtype=float))


def middle_knots(knots) -> tuple[int, ...]:
    """Per phase of ``knots`` knots, the index of its middle knot: the first mesh's swing-height knots."""
    return tuple(int(k) // 2 for k in knots)


def pieces(ratio: np.ndarray, phase_intervals, uniform: bool) -> np.ndarray:
    """Pieces to split each interval into, from its error ratio (error / tolerance): 1 where it is within tolerance.
    With ``uniform`` time steps a phase is split evenly (every interval into the most pieces any of them needs)."""
    n = np.ones(len(ratio), dtype=int)
    bad = ratio > 1.0
    n[bad] = [min(MAX_PIECES, max(2, math.ceil((r / TARGET_RATIO) ** (1.0 / ERROR_ORDER)))) for r in ratio[bad]]
    if uniform:
        for iv in phase_intervals:
            if len(iv):
                n[iv] = n[iv].max()
    return n


def growth(ratio: float) -> float:
    """How much an interval that is within tolerance (error / tolerance ``ratio <= 1``) may lengthen in the next
    round: at most :data:`PIECE_STEP_SLACK`, and no more than keeps its predicted error (``~ h^ERROR_ORDER``)
    within the tolerance."""
    return float(min(PIECE_STEP_SLACK, max(1.0, (1.0 / max(ratio, 1e-12)) ** (1.0 / ERROR_ORDER))))


def refine(mesh: Mesh, lay, y: np.ndarray, F: np.ndarray, ratio: np.ndarray, uniform_dt: bool = False
           ) -> tuple[Mesh, np.ndarray]:  # fmt: skip
    """Split the intervals of ``mesh`` (variables laid out by ``lay``, a :class:`~pdircol.ocp.layout.Layout`) with
    ``ratio > 1`` and move the solution ``y`` (state rates ``F (K, nx)`` at its knots) onto the new mesh.

    Returns the new mesh and the warm start on it: old knots unchanged, new knots on the Hermite spline of their
    interval (the state the collocation itself assumes there), torques interpolated linearly, each piece's step the
    parent's share.
    """
    n = pieces(ratio, lay.phase_intervals, uniform_dt)
    S, V, U, DT = lay.split(y)
    X = np.concatenate([S, V], axis=1)
    W, dts, lo, hi, knots, swing = [], [], [], [], [], []
    for p, ks in enumerate(lay.phase_knots):
        swing.append(int(n[lay.phase_intervals[p][: mesh.swing_knots[p]]].sum()))  # the same knot, renumbered
        W.append(np.concatenate([X[ks[0]], U[ks[0]]]))
        for m in lay.phase_intervals[p]:
            kl, h, c = lay.interval_left[m], DT[m], n[m]
            for i in range(1, c + 1):
                s = i / c
                x = X[kl + 1] if i == c else hermite(X[kl], F[kl], X[kl + 1], F[kl + 1], h, s)
                W.append(np.concatenate([x, (1 - s) * U[kl] + s * U[kl + 1]]))
            dts += [h / c] * c
            if c == 1:
                lo.append(mesh.dt_lo[m])
                hi.append(min(mesh.dt_hi[m], max(growth(ratio[m]) * h, mesh.dt_lo[m])))
            else:
                a = min(mesh.dt_lo[m], 0.5 * h / c)
                lo += [a] * c
                hi += [max(PIECE_STEP_SLACK * h / c, a)] * c
        knots.append(int(n[lay.phase_intervals[p]].sum()) + 1)
    new = Mesh(tuple(knots), np.array(lo), np.array(hi), tuple(swing))
    y_new = np.concatenate([np.asarray(W).ravel(), dts])
    return new, y_new
