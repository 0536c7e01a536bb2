"""Where every decision variable lives (paper eq. 3, hybrid: section IV.B).

For every knot ``w = [s (nv), v (nv), tau (nu)]``, then one time step ``dt`` per interval. Each phase owns its
knots; a phase switch is a :class:`Boundary`: the last knot of the old phase (pre-switch state) and the first knot
of the new one (post-switch state) share the same time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import middle_knots


@dataclass(frozen=True)
class Boundary:
    """A phase switch: knots ``k_minus`` (pre-switch) and ``k_plus`` (post-switch), contact masks before/after."""

    k_minus: int
    k_plus: int
    old: tuple[bool, ...]
    new: tuple[bool, ...]

    @property
    def landing(self) -> list[int]:
        """Feet that touch down at this switch."""
        return [j for j, (a, b) in enumerate(zip(self.old, self.new, strict=True)) if b and not a]

    @property
    def lifting(self) -> list[int]:
        """Feet that lift off at this switch."""
        return [j for j, (a, b) in enumerate(zip(self.old, self.new, strict=True)) if a and not b]


class Layout:
    """Knots, intervals and phase switches of a contact sequence on a mesh, and the indices of their variables."""

    def __init__(self, contacts, knots_per_phase, nv: int, nu: int, swing_knots=None):
        """``swing_knots``: per phase, the index among its knots of its swing-height knot
        (:attr:`pdircol.ocp.mesh.Mesh.swing_knots`; None: :func:`pdircol.ocp.mesh.middle_knots`)."""
        self.contacts = [tuple(bool(b) for b in m) for m in contacts]
        self.nfeet = len(self.contacts[0])
        self.nv, self.nu, self.nx, self.nw = nv, nu, 2 * nv, 2 * nv + nu
        self.n_phases = len(self.contacts)
        phase_of_knot, self.phase_knots = [], []
        for p, n in enumerate(knots_per_phase):
            start = len(phase_of_knot)
            self.phase_knots.append(np.arange(start, start + n))
            phase_of_knot += [p] * n
        self.knot_phase = np.array(phase_of_knot, dtype=int)
        if swing_knots is None:
            swing_knots = middle_knots(knots_per_phase)
        self.swing_knot = [int(ks[i]) for ks, i in zip(self.phase_knots, swing_knots, strict=True)]  # knot indices
        self.n_knots = len(self.knot_phase)
        intervals = [(k, p) for p, ks in enumerate(self.phase_knots) for k in ks[:-1]]
        self.interval_left = np.array([k for k, _ in intervals], dtype=int)
        self.interval_phase = np.array([p for _, p in intervals], dtype=int)
        self.n_intervals = len(intervals)
        self.phase_intervals = [np.flatnonzero(self.interval_phase == p) for p in range(self.n_phases)]
        self.boundaries = [
            Boundary(int(self.phase_knots[p][-1]), int(self.phase_knots[p + 1][0]), self.contacts[p],
                     self.contacts[p + 1])
            for p in range(self.n_phases - 1)
        ]  # fmt: skip
        self.n = self.n_knots * self.nw + self.n_intervals  # number of decision variables
        # consecutive knots / intervals of each phase as slices
        self.knot_slices = [slice(ks[0], ks[-1] + 1) for ks in self.phase_knots]
        self.interval_slices = [slice(iv[0], iv[-1] + 1) if len(iv) else slice(0, 0) for iv in self.phase_intervals]
        self.contact = np.array([self.contacts[p] for p in self.knot_phase], dtype=bool)  # (n_knots, nfeet)
        # the columns of every knot's s, v, w and every interval's dt
        self.s_cols = np.arange(nv) + self.nw * np.arange(self.n_knots)[:, None]  # (n_knots, nv)
        self.v_cols = self.s_cols + nv
        self.w_cols = np.arange(self.nw) + self.nw * np.arange(self.n_knots)[:, None]
        self.dt_cols = self.n_knots * self.nw + np.arange(self.n_intervals)[:, None]  # (n_intervals, 1)
        self.touchdown = self._touchdown_knots()

    def s_idx(self, k) -> np.ndarray:
        return self.s_cols[k]

    def v_idx(self, k) -> np.ndarray:
        return self.v_cols[k]

    @property
    def dt_slice(self) -> slice:
        return slice(self.n_knots * self.nw, self.n)

    def split(self, y):
        """Views ``S, V (n_knots, nv)``, ``U (n_knots, nu)``, ``DT (n_intervals,)`` of ``y``."""
        W = y[: self.n_knots * self.nw].reshape(self.n_knots, self.nw)
        return W[:, : self.nv], W[:, self.nv : self.nx], W[:, self.nx :], y[self.n_knots * self.nw :]

    def pack(self, S, V, U, DT) -> np.ndarray:
        """The inverse of :meth:`split`."""
        return np.concatenate([np.concatenate([S, V, U], axis=1).ravel(), DT])

    def knot_times(self, dts: np.ndarray) -> np.ndarray:
        """Time of every knot for interval steps ``dts`` (the two knots of a boundary share their time)."""
        kt = np.zeros(self.n_knots)
        kt[self.interval_left + 1] = np.cumsum(dts)
        for b in self.boundaries:
            kt[b.k_plus] = kt[b.k_minus]
        return kt

    def _touchdown_knots(self) -> dict:
        """For every (knot, stance foot): the knot at which that foot touched down in this stance (the first knot,
        or the pre-switch knot of the switch it landed at: same ``q``)."""
        td = {}
        for k in range(self.n_knots):
            for j in np.flatnonzero(self.contact[k]):
                j = int(j)
                if k == 0:
                    td[(k, j)] = 0
                elif (k - 1, j) in td:
                    td[(k, j)] = td[(k - 1, j)]
                else:
                    td[(k, j)] = k - 1
        return td
