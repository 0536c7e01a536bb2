"""The models at one decision vector: dynamics at knots and midpoints, feet, impacts, and the Hermite-Simpson
defects with their chain rule (paper eq. 4, compressed form):

``x_c = (x_l + x_r)/2 + dt/8 (f_l - f_r)``, ``u_c = (u_l + u_r)/2``,
``defect = x_r - x_l - dt/6 (f_l + 4 f(x_c, u_c) + f_r)``, ``f`` the projected dynamics of the phase (eq. 13).

Everything is batched: one call of :class:`~pdircol.model.dynamics.PhaseDynamics` per phase for all its knots (or
midpoints), one of :class:`~pdircol.model.dynamics.FootKinematics` for all knots. The constraint sets and costs read the
:class:`Evaluation`; the :class:`Evaluator` caches the one of the last ``y`` and adds the derivatives on demand.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.collision import BodyKinematics
from ..model.coordinates import base_rates, to_pinocchio_batch
from ..model.dynamics import FootKinematics, ImpactMap, PhaseDynamics
from ..model.robot import Robot
from .layout import Layout


@dataclass
class Evaluation:
    """Values at one ``y`` (shapes: ``K`` knots, ``M`` intervals, ``nf`` feet); the derivative fields are ``None``
    until :meth:`Evaluator.evaluate` is asked for them. Per-phase lists hold one array per phase."""

    y: np.ndarray
    S: np.ndarray  # (K, nv) optimizer coordinates s (pdircol.model.coordinates)
    V: np.ndarray  # (K, nv) velocities (Pinocchio's v: base twist in the base frame, joints)
    U: np.ndarray  # (K, nu) joint torques
    DT: np.ndarray  # (M,) time steps
    base_K: tuple  # base_rates of the knots (Kinv last)
    qK: np.ndarray  # (K, nq) Pinocchio configurations
    fK: np.ndarray  # (K, nx) state rates f(x, u) at the knots
    lamK: list  # per phase (n_p, 3 nst) contact forces at the knots (world-aligned, eq. 24)
    Xc: np.ndarray  # (M, nx) interval midpoint states
    Uc: np.ndarray  # (M, nu) midpoint torques
    base_C: tuple
    qC: np.ndarray
    fC: np.ndarray  # (M, nx) state rates at the midpoints
    lamC: list  # per phase, midpoint contact forces
    defects: np.ndarray  # (M, nx)
    pK: np.ndarray  # (K, nf, 3) foot positions
    velK: np.ndarray  # (K, nf, 3) foot velocities
    impacts: dict  # boundary index -> ImpactMap values (v+, ...)
    pC: np.ndarray | None = None  # (M, nf, 3) foot positions at the interval midpoints (on terrain only)
    bodyK: np.ndarray | None = None  # (K, N, 3) the guarded body parts' points (pdircol.model.collision)
    # derivatives
    FK: np.ndarray | None = None  # (K, nx, nw) [df/dx df/du] at the knots
    LK: list | None = None  # per phase [dlam/dx dlam/du]
    FC: np.ndarray | None = None
    LC: list | None = None
    JK: np.ndarray | None = None  # (K, nf, 3, nv) d foot position / d s
    WsK: np.ndarray | None = None  # d foot velocity / d s (where requested)
    WvK: np.ndarray | None = None  # d foot velocity / d v
    impact_derivatives: dict | None = None
    dcl: np.ndarray | None = None  # (M, nx, nw) d x_c / d w_l
    dcr: np.ndarray | None = None  # d x_c / d w_r
    dcdt: np.ndarray | None = None  # (M, nx) d x_c / d dt
    D_l: np.ndarray | None = None  # (M, nx, nw) d defect / d w_l
    D_r: np.ndarray | None = None
    D_dt: np.ndarray | None = None  # (M, nx)
    JC: np.ndarray | None = None  # (M, nf, 3, nv) d midpoint foot position / d s_c (on terrain only)
    JbodyK: np.ndarray | None = None  # (K, N, 3, nv) d body point / d s
    memo: dict = field(default_factory=dict)  # shared intermediate results of the constraint sets at this y

    @property
    def has_derivatives(self) -> bool:
        return self.D_l is not None


def _rows(arrays, sl):
    """The rows ``sl`` of each array of a tuple."""
    return tuple(a[sl] for a in arrays)


def diagonal(D):
    """The diagonal ``D[:, i, i]`` of a stack ``D (n, r, c)`` (``r <= c``) as a writeable view ``(n, r)``."""
    n, r, c = D.shape
    assert D.flags.c_contiguous  # else reshape would copy
    return D.reshape(n, r * c)[:, : r * (c + 1) : c + 1]


class Evaluator:
    """The phase dynamics, impact maps and foot kinematics of a layout, evaluated at ``y`` with a one-entry cache."""

    def __init__(self, layout: Layout, robot: Robot):
        self.layout, self.robot = layout, robot
        self.dynamics = {m: PhaseDynamics(robot, m) for m in set(layout.contacts)}
        self.impact = {b.new: ImpactMap(robot, b.new) for b in layout.boundaries if b.landing}
        self.kinematics = FootKinematics(robot)
        # (knot, foot) where a constraint needs the foot velocity's derivative w.r.t. s (set by the transcription)
        self.velocity_derivatives = np.zeros((layout.n_knots, layout.nfeet), dtype=bool)
        self.midpoint_feet = False  # also the feet at the interval midpoints (clearance over terrain)
        self.body: BodyKinematics | None = None  # the guarded body parts' points at the knots
        self._key = None
        self._last = None

    def phase_dynamics(self, p) -> PhaseDynamics:
        return self.dynamics[self.layout.contacts[p]]

    def evaluate(self, y, derivatives: bool) -> Evaluation:
        """Values (and with ``derivatives`` the derivatives) at ``y``, cached for the last ``y``: a derivative
        request at the ``y`` of the last value evaluation only adds the derivatives."""
        key = y.tobytes()
        if self._key != key:
            self._key, self._last = None, None
            self._last = self._values(np.array(y, dtype=float))
            self._key = key
        ev = self._last
        if derivatives and not ev.has_derivatives:
            self._add_derivatives(ev)
        return ev

    def _values(self, y) -> Evaluation:
        lay = self.layout
        nv = lay.nv
        S, V, U, DT = lay.split(y)
        X = np.concatenate([S, V], axis=1)
        base_K, qK = base_rates(S[:, 3:6], V[:, :6]), to_pinocchio_batch(S)
        fK = np.empty((lay.n_knots, lay.nx))
        lamK = []
        for p, sl in enumerate(lay.knot_slices):
            b = self.phase_dynamics(p).evaluate(S[sl], V[sl], U[sl], False, base=_rows(base_K, sl), q=qK[sl])
            fK[sl] = b.f
            lamK.append(b.lam)
        kl = lay.interval_left
        kr = kl + 1
        dt = DT[:, None]
        Xc = 0.5 * (X[kl] + X[kr]) + dt / 8 * (fK[kl] - fK[kr])
        Uc = 0.5 * (U[kl] + U[kr])
        base_C, qC = base_rates(Xc[:, 3:6], Xc[:, nv : nv + 6]), to_pinocchio_batch(Xc[:, :nv])
        fC = np.empty((lay.n_intervals, lay.nx))
        lamC = []
        for p, sl in enumerate(lay.interval_slices):
            b = self.phase_dynamics(p).evaluate(Xc[sl, :nv], Xc[sl, nv:], Uc[sl], False, base=_rows(base_C, sl),
                                                q=qC[sl])  # fmt: skip
            fC[sl] = b.f
            lamC.append(b.lam)
        defects = X[kr] - X[kl] - dt / 6 * (fK[kl] + 4 * fC + fK[kr])
        pK, velK, _, _, _ = self.kinematics.evaluate(S, V, False, q=qK)
        impacts = {bi: self.impact[b.new].evaluate(S[b.k_minus], V[b.k_minus], False, q=qK[b.k_minus])
                   for bi, b in enumerate(lay.boundaries) if b.landing}  # fmt: skip
        ev = Evaluation(y, S, V, U, DT, base_K, qK, fK, lamK, Xc, Uc, base_C, qC, fC, lamC, defects, pK, velK,
                        impacts)  # fmt: skip
        if self.midpoint_feet:
            ev.pC = self.kinematics.evaluate(Xc[:, :nv], Xc[:, nv:], False, q=qC)[0]
        if self.body is not None:
            ev.bodyK = self.body.evaluate(qK, False)[0]
        return ev

    def _add_derivatives(self, ev: Evaluation) -> None:
        """The dynamics again with derivatives (same values), feet, impacts, and the defects' chain rule."""
        lay = self.layout
        nv, nx, nw = lay.nv, lay.nx, lay.nw
        S, V = ev.S, ev.V
        FK = np.empty((lay.n_knots, nx, nw))
        LK = []
        for p, sl in enumerate(lay.knot_slices):
            b = self.phase_dynamics(p).evaluate(S[sl], V[sl], ev.U[sl], True, base=_rows(ev.base_K, sl),
                                                q=ev.qK[sl], F=FK[sl])  # fmt: skip
            LK.append(b.L)
        Xc, Uc = ev.Xc, ev.Uc
        FC = np.empty((lay.n_intervals, nx, nw))
        LC = []
        for p, sl in enumerate(lay.interval_slices):
            b = self.phase_dynamics(p).evaluate(Xc[sl, :nv], Xc[sl, nv:], Uc[sl], True, base=_rows(ev.base_C, sl),
                                                q=ev.qC[sl], F=FC[sl])  # fmt: skip
            LC.append(b.L)
        Kinv, qK = ev.base_K[3], ev.qK
        _, _, JK, WsK, WvK = self.kinematics.evaluate(S, V, True, velocity_derivatives=self.velocity_derivatives,
                                                       q=qK, Kinv=Kinv)  # fmt: skip
        impacts = {bi: self.impact[b.new].evaluate(S[b.k_minus], V[b.k_minus], True, Kinv=Kinv[b.k_minus],
                                                   q=qK[b.k_minus])
                   for bi, b in enumerate(lay.boundaries) if b.landing}  # fmt: skip
        ev.FK, ev.LK, ev.FC, ev.LC, ev.JK, ev.WsK, ev.WvK, ev.impact_derivatives = FK, LK, FC, LC, JK, WsK, WvK, impacts
        self._chain_rule(ev)
        if self.midpoint_feet:
            none = np.zeros((lay.n_intervals, lay.nfeet), dtype=bool)
            ev.JC = self.kinematics.evaluate(Xc[:, :nv], Xc[:, nv:], True, velocity_derivatives=none, q=ev.qC,
                                             Kinv=ev.base_C[3])[2]  # fmt: skip
        if self.body is not None:
            ev.JbodyK = self.body.evaluate(qK, True, Kinv=Kinv)[1]

    def _chain_rule(self, ev: Evaluation) -> None:
        """Hermite-Simpson chain rule (in place): derivatives of ``x_c`` and of the defects w.r.t. ``w_l``,
        ``w_r`` and ``dt``."""
        nx = self.layout.nx
        kl = self.layout.interval_left
        kr = kl + 1
        DT, fK, fC, FK, FC = ev.DT, ev.fK, ev.fC, ev.FK, ev.FC
        h = DT[:, None, None] / 8
        FL, FR = FK[kl], FK[kr]
        dcl = FL * h  # d x_c / d w_l
        diagonal(dcl)[...] += 0.5
        dcr = FR * -h
        diagonal(dcr)[...] += 0.5
        dcdt = (fK[kl] - fK[kr]) / 8
        AC = FC[:, :, :nx]
        half_Bc = 0.5 * FC[:, :, nx:]  # d f_c / d u_l = d f_c / d u_r = B_c / 2
        D_l = AC @ dcl  # d f_c / d w_l, then d defect / d w_l = -I - dt/6 (f_l' + 4 f_c')
        D_l[:, :, nx:] += half_Bc
        D_l *= 4
        D_l += FL
        D_l *= -DT[:, None, None] / 6
        diagonal(D_l)[...] -= 1.0
        D_r = AC @ dcr
        D_r[:, :, nx:] += half_Bc
        D_r *= 4
        D_r += FR
        D_r *= -DT[:, None, None] / 6
        diagonal(D_r)[...] += 1.0
        dfc_dt = np.einsum("mij,mj->mi", AC, dcdt)
        D_dt = -(fK[kl] + 4 * fC + fK[kr]) / 6 - 4 * DT[:, None] / 6 * dfc_dt
        ev.dcl, ev.dcr, ev.dcdt, ev.D_l, ev.D_r, ev.D_dt = dcl, dcr, dcdt, D_l, D_r, D_dt
