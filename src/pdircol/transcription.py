"""Hybrid Hermite-Simpson transcription of a multi-phase contact sequence (paper sections III-IV).

Decision variables ``y``: for every knot ``w = [s (nv), v (nv), tau (nu)]`` and for every interval its time
step ``dt`` (eq. 3). Each phase owns its knots; a phase switch is a *boundary*: the last knot of the old phase
(pre-switch state) and the first knot of the new one (post-switch state) share the same time. Constraints:

* Hermite-Simpson defects at every interval (eq. 4, compressed form):
  ``x_c = (x_l + x_r)/2 + dt/8 (f_l - f_r)``, ``u_c = (u_l + u_r)/2``,
  ``x_r - x_l - dt/6 (f_l + 4 f(x_c, u_c) + f_r) = 0`` with ``f`` the projected dynamics of the phase (eq. 13);
* at a boundary: ``q`` continuous, velocity continuous at lift-off, projected impact (eq. 22) when a foot lands,
  guard of a landing foot (eq. 18), optional lift-off force (section VI.A.1), impulse bound (section VII.2) and
  touchdown speed (horizontal velocity of a landing foot just before impact);
* friction cone (eq. 25) at every knot and interval midpoint for the stance feet; no ground penetration
  (eq. 26) for every foot; stance feet within ``stance_drift`` of their touchdown point and slower than
  ``stance_speed`` (bounds on the collocation drift, inactive when it is small);
* time step bounds per interval (:class:`~pdircol.mesh.Mesh`, refined by :mod:`pdircol.planner` until accurate),
  total time (eq. 23), phase-duration bounds; start at rest standing; final-phase goal
  (section IV.D.5): base pose from the task, joints at the standing configuration, at rest (joint velocities 0;
  with three or more stance feet the base velocity then follows from the stance constraints); optionally
  (``goal.equilibrium``) a static equilibrium: zero base acceleration at the final knot.

Evaluation (:meth:`Transcription.constraint_values`, :meth:`~Transcription.constraint_jacobian`): every
constraint group is a batch of same-shaped blocks evaluated by one numpy expression for all its blocks (all
knots, intervals or feet at once). Rows, Jacobian columns, bounds, names and where each group's nonzeros go are
computed once (:meth:`~Transcription.constraint_structure`), in the order of the block-by-block formulation
(:meth:`~Transcription.constraint_blocks`, kept as a reference view). The values at the last ``y`` are cached:
the Jacobian at the ``y`` of the last value evaluation only adds the derivative parts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .coordinates import base_rates, from_pinocchio, to_pinocchio_batch
from .defaults import DERIVED, resolve
from .dynamics import FootKinematics, ImpactMap, PhaseDynamics
from .friction import smoothed_cone
from .guess import kinematic_guess
from .mesh import Mesh
from .projected import constraint_jacobian
from .robot import Robot
from .task import Task

# Default cost weights are zero: the paper notes that "even no cost works", and with IPOPT's L-BFGS Hessian a
# regularising cost multiplies the iterations (measured: jump 53 -> >400 with 1e-3 |v|^2 + 1e-5 |tau|^2).
DEFAULT_COST = {"joint_velocity": 0.0, "torque": 0.0, "base_acceleration": 0.0, "torque_rate": 0.0}


@dataclass
class Boundary:
    k_minus: int
    k_plus: int
    old: tuple[bool, ...]
    new: tuple[bool, ...]

    @property
    def landing(self) -> list[int]:
        return [j for j, (a, b) in enumerate(zip(self.old, self.new, strict=True)) if b and not a]

    @property
    def lifting(self) -> list[int]:
        return [j for j, (a, b) in enumerate(zip(self.old, self.new, strict=True)) if a and not b]


@dataclass
class ConstraintStructure:
    """Static description of the constraints: the Jacobian's nonzeros ``(rows[i], cols[i])``, bounds, names."""

    rows: np.ndarray  # (nnz,)
    cols: np.ndarray  # (nnz,)
    lo: np.ndarray  # (m,)
    hi: np.ndarray  # (m,)
    names: list  # (m,) group name of every row

    @property
    def m(self) -> int:
        return len(self.lo)

    @property
    def nnz(self) -> int:
        return len(self.rows)


@dataclass
class _Part:
    """One part of every block of a group: the variables ``cols (nb, c)`` the rows depend on, and the dense
    derivatives ``(nb, r, c)``, either ``value(ev)`` or a constant array (written once)."""

    cols: np.ndarray
    value: Callable | np.ndarray
    index: np.ndarray | None = None  # (nb, r, c) positions in the Jacobian's value vector
    target: np.ndarray | None = None  # the same positions as a view of the value buffer (consecutive blocks)
    buf: np.ndarray | None = field(default=None, repr=False)

    def write(self, values):
        if self.target is not None:
            self.target[...] = values
        else:
            self.buf[self.index] = values


@dataclass
class _Group:
    """``nb`` constraint blocks of ``r`` rows each, with the same name and parts, evaluated by one numpy
    expression per call. ``keys`` (one per block, sortable) put the blocks in the order of the block-by-block
    formulation, which fixes the rows and the order of the Jacobian's nonzeros."""

    name: str
    keys: list
    r: int
    lo: np.ndarray  # (nb, r), broadcast from what is given
    hi: np.ndarray
    value: Callable  # ev -> (nb, r)
    parts: list
    rows: np.ndarray | None = None  # (nb, r) rows in g
    row_slice: slice | None = None  # the same rows as a slice (consecutive blocks)

    def __post_init__(self):
        shape = (self.nb, self.r)
        self.lo = np.broadcast_to(np.asarray(self.lo, dtype=float), shape)
        self.hi = np.broadcast_to(np.asarray(self.hi, dtype=float), shape)
        for part in self.parts:
            part.cols = np.asarray(part.cols, dtype=int).reshape(self.nb, -1)
            if not callable(part.value):
                part.value = np.broadcast_to(np.asarray(part.value, dtype=float), self.part_shape(part))

    @property
    def nb(self) -> int:
        return len(self.keys)

    @property
    def width(self) -> int:
        return sum(p.cols.shape[1] for p in self.parts)

    def part_shape(self, part) -> tuple:
        return (self.nb, self.r, part.cols.shape[1])

    def place(self, row_start, nnz_start, buf) -> np.ndarray:
        """Layout, given the first row and Jacobian position of every block; returns the rows ``(nb, r)``."""
        nb, r, width = self.nb, self.r, self.width
        self.rows = row_start[:, None] + np.arange(r)
        consecutive = nb == 1 or (np.all(np.diff(row_start) == r) and np.all(np.diff(nnz_start) == r * width))
        if consecutive:
            self.row_slice = slice(row_start[0], row_start[0] + nb * r)
            block = buf[nnz_start[0] : nnz_start[0] + nb * r * width].reshape(nb, r * width)
        off = 0
        for part in self.parts:
            c = part.cols.shape[1]
            part.index = nnz_start[:, None, None] + r * off + np.arange(r * c).reshape(r, c)
            part.buf = buf
            if consecutive:
                part.target = block[:, r * off : r * (off + c)].reshape(nb, r, c)
            off += c
        return self.rows

    def write_values(self, g, values):
        if self.row_slice is not None:
            g[self.row_slice].reshape(self.nb, self.r)[...] = values
        else:
            g[self.rows] = values


def _rows(arrays, sl):
    """The rows ``sl`` of each array of a tuple."""
    return tuple(a[sl] for a in arrays)


def _diagonal(D):
    """The diagonal ``D[:, i, i]`` of a stack ``D (n, r, c)`` (``r <= c``) as a writeable view ``(n, r)``."""
    n, r, c = D.shape
    assert D.flags.c_contiguous  # else reshape would copy
    return D.reshape(n, r * c)[:, : r * (c + 1) : c + 1]


def _int_columns(rows, n):
    """``n`` int arrays from a list of ``n``-tuples of ints (empty arrays for an empty list)."""
    return [np.array([row[i] for row in rows], dtype=int) for i in range(n)]


class Transcription:
    """The NLP of a task: sizes, bounds, sparsity, and values/derivatives of objective and constraints."""

    def __init__(self, task: Task, robot: Robot, mesh: Mesh | None = None):
        """``task`` with its open options set from the robot (:func:`pdircol.defaults.resolve`); ``mesh``: knots
        per phase and time-step bounds (default :meth:`Mesh.from_task`)."""
        task = resolve(task, robot) if any(getattr(task, k) is None for k in DERIVED) else task
        self.task, self.robot = task, robot
        self.mesh = Mesh.from_task(task) if mesh is None else mesh
        if len(self.mesh.knots) != task.n_phases:
            raise ValueError(f"mesh has {len(self.mesh.knots)} phases, the task {task.n_phases}")
        nv, nu = robot.nv, robot.nu
        self.nv, self.nu, self.nx, self.nw = nv, nu, 2 * nv, 2 * nv + nu
        # knots and intervals ---------------------------------------------------------------------
        self.knot_phase, self.phase_knots = [], []
        for p, n in enumerate(self.mesh.knots):
            start = len(self.knot_phase)
            self.phase_knots.append(np.arange(start, start + n))
            self.knot_phase += [p] * n
        self.knot_phase = np.array(self.knot_phase)
        self.K = len(self.knot_phase)
        self.intervals = []  # (left knot, phase)
        for p, ks in enumerate(self.phase_knots):
            self.intervals += [(k, p) for k in ks[:-1]]
        self.M = len(self.intervals)
        self.interval_left = np.array([k for k, _ in self.intervals])
        self.interval_phase = np.array([p for _, p in self.intervals])
        self.phase_intervals = [np.flatnonzero(self.interval_phase == p) for p in range(task.n_phases)]
        self.boundaries = [
            Boundary(self.phase_knots[p][-1], self.phase_knots[p + 1][0], task.contacts[p], task.contacts[p + 1])
            for p in range(task.n_phases - 1)
        ]
        self.n = self.K * self.nw + self.M
        # models ------------------------------------------------------------------------------------
        self.dyn = {m: PhaseDynamics(robot, m) for m in set(task.contacts)}
        self.impact = {b.new: ImpactMap(robot, b.new) for b in self.boundaries if b.landing}
        self.kin = FootKinematics(robot)
        self.s_stand = from_pinocchio(robot.q_stand)
        self.mu = task.friction
        self.touchdown = self._touchdown_knots()
        self._build_bounds()
        self._knot_slices = [slice(ks[0], ks[-1] + 1) for ks in self.phase_knots]  # consecutive per phase
        self._interval_slices = [slice(iv[0], iv[-1] + 1) if len(iv) else slice(0, 0) for iv in self.phase_intervals]
        self._cache_key = None
        self._cache = None
        self._build_constraints()

    def _dyn(self, p) -> PhaseDynamics:
        return self.dyn[self.task.contacts[p]]

    # layout -----------------------------------------------------------------------------------------
    def s_idx(self, k):
        return np.arange(k * self.nw, k * self.nw + self.nv)

    def v_idx(self, k):
        return np.arange(k * self.nw + self.nv, k * self.nw + self.nx)

    def state_rates(self, y) -> np.ndarray:
        """``f(x, u)`` at every knot ``(K, nx)`` (the slopes of the collocation spline), at ``y``."""
        return self._evaluate(y, False)["fK"].copy()

    def split(self, y):
        W = y[: self.K * self.nw].reshape(self.K, self.nw)
        return W[:, : self.nv], W[:, self.nv : self.nx], W[:, self.nx :], y[self.K * self.nw :]

    def _touchdown_knots(self):
        """For every (knot, stance foot): the knot at which that foot touched down in this stance."""
        td = {}
        for k in range(self.K):
            mask = self.task.contacts[self.knot_phase[k]]
            for j in range(self.robot.nfeet):
                if not mask[j]:
                    continue
                if k == 0:
                    td[(k, j)] = 0
                elif (k - 1, j) in td:
                    td[(k, j)] = td[(k - 1, j)]
                else:  # first knot of a phase the foot lands in: touchdown is the pre-switch knot (same q)
                    td[(k, j)] = k - 1
        return td

    # bounds -----------------------------------------------------------------------------------------
    def _build_bounds(self):
        t, r = self.task, self.robot
        lb_w = np.concatenate(
            [
                [-np.inf, -np.inf, 0.2 * self.s_stand[2], -1.3, -1.3, -2 * np.pi],
                r.q_lower,
                -t.base_velocity * np.ones(6),
                -r.v_limit,
                -r.tau_limit,
            ]
        )
        ub_w = np.concatenate(
            [
                [np.inf, np.inf, 3.0 * self.s_stand[2], 1.3, 1.3, 2 * np.pi],
                r.q_upper,
                t.base_velocity * np.ones(6),
                r.v_limit,
                r.tau_limit,
            ]
        )
        lb = np.tile(lb_w, self.K)
        ub = np.tile(ub_w, self.K)
        dt_lo, dt_hi = self.mesh.dt_lo, self.mesh.dt_hi
        lb = np.concatenate([lb, dt_lo])
        ub = np.concatenate([ub, dt_hi])
        # start: at rest, standing
        lb[self.s_idx(0)] = ub[self.s_idx(0)] = self.s_stand
        lb[self.v_idx(0)] = ub[self.v_idx(0)] = 0.0
        # final phase constraint: base pose from the goal, joints standing, at rest
        kf = self.K - 1
        sf, vf = self.s_idx(kf), self.v_idx(kf)
        lb[vf[6:]] = ub[vf[6:]] = 0.0
        if not self._stance_fixes_base(t.contacts[-1]):
            lb[vf[:6]] = ub[vf[:6]] = 0.0
        lb[sf[6:]] = ub[sf[6:]] = self.s_stand[6:]
        for i, key in enumerate(("x", "y", "z", "roll_deg", "pitch_deg", "yaw_deg")):
            if key in t.goal:
                lo, hi = t.goal[key]
                if i >= 3:
                    lo, hi = math.radians(lo), math.radians(hi)
                lb[sf[i]] = max(lb[sf[i]], lo)
                ub[sf[i]] = min(ub[sf[i]], hi)
        self.lb, self.ub = lb, ub
        self.goal_target = self._goal_target()

    def _stance_fixes_base(self, mask) -> bool:
        """True if the stance feet of ``mask`` (at the standing configuration) see every base velocity: the base
        columns of ``Jc`` have rank 6 (three or more feet not on one line).

        Then "at rest" at the final knot is imposed as joint velocities = 0 only: with the stance feet still
        (their speed bounds) the base velocity follows, ``|v_base| <= |J_base^+| |Jc v|``. Fixing all 18
        velocities as well would repeat 12 conditions that the stance constraints already impose up to the
        collocation error: nearly dependent equality constraints, whose multipliers grew to 6e5 and took IPOPT
        hundreds of iterations (measured on the jump: median 441 -> 43 iterations over 5 start perturbations).
        """
        if sum(mask) < 3:
            return False
        Jb = constraint_jacobian(self.robot, self.robot.q_stand, mask)[:, :6]
        return int(np.linalg.matrix_rank(Jb, tol=1e-6)) == 6

    def _goal_target(self):
        """The point of the goal set nearest to standing (the initial guess moves the base there)."""
        sf = self.s_idx(self.K - 1)
        return np.clip(self.s_stand, self.lb[sf], self.ub[sf])

    # initial guess ----------------------------------------------------------------------------------
    def initial_guess(self) -> np.ndarray:
        """Default start (:mod:`pdircol.guess`): feet on footholds, joints by IK, quasi-static torques."""
        t = self.task
        dt = float(t.guess.get("dt", 0.05))
        dts = np.clip(np.full(self.M, dt), self.lb[self.K * self.nw :], self.ub[self.K * self.nw :])
        for p, iv in enumerate(self.phase_intervals):
            lo = max(t.phase_duration[0], t.flight_duration[0] if not any(t.contacts[p]) else 0.0)
            if len(iv) and dts[iv].sum() < lo:
                dts[iv] = np.minimum(lo / len(iv) * 1.05, self.ub[self.K * self.nw + iv])
        return np.clip(kinematic_guess(self, dts), self.lb, self.ub)

    # evaluation -------------------------------------------------------------------------------------
    def _evaluate(self, y, derivatives):
        """Values (and with ``derivatives`` the derivative parts) at ``y``, cached for the last ``y``: a
        derivative request at the ``y`` of the last value evaluation only adds the derivatives."""
        key = y.tobytes()
        if self._cache_key != key:
            self._cache_key, self._cache = None, None
            self._cache = self._compute_values(np.array(y, dtype=float))
            self._cache_key = key
        ev = self._cache
        if derivatives and "D_l" not in ev:
            self._compute_derivatives(ev)
        return ev

    def _compute_values(self, y):
        """Dynamics at knots and midpoints, defects, feet and impacts at ``y`` (a private copy)."""
        nv, nx = self.nv, self.nx
        S, V, U, DT = self.split(y)
        X = np.concatenate([S, V], axis=1)
        base_K, qK = base_rates(S[:, 3:6], V[:, :6]), to_pinocchio_batch(S)
        fK = np.empty((self.K, nx))
        lamK = []  # per phase (n_p, 3 stance feet)
        for p, sl in enumerate(self._knot_slices):
            ev = self._dyn(p).evaluate(S[sl], V[sl], U[sl], False, base=_rows(base_K, sl), q=qK[sl])
            fK[sl] = ev.f
            lamK.append(ev.lam)
        kl = self.interval_left
        kr = kl + 1
        dt = DT[:, None]
        Xc = 0.5 * (X[kl] + X[kr]) + dt / 8 * (fK[kl] - fK[kr])
        Uc = 0.5 * (U[kl] + U[kr])
        base_C, qC = base_rates(Xc[:, 3:6], Xc[:, nv : nv + 6]), to_pinocchio_batch(Xc[:, :nv])
        fC = np.empty((self.M, nx))
        lamC = []
        for p, sl in enumerate(self._interval_slices):
            ev = self._dyn(p).evaluate(Xc[sl, :nv], Xc[sl, nv:], Uc[sl], False, base=_rows(base_C, sl), q=qC[sl])
            fC[sl] = ev.f
            lamC.append(ev.lam)
        defects = X[kr] - X[kl] - dt / 6 * (fK[kl] + 4 * fC + fK[kr])
        pK, velK, _, _, _ = self.kin.evaluate(S, V, False, q=qK)
        impacts = {}
        for bi, b in enumerate(self.boundaries):
            if b.landing:
                impacts[bi] = self.impact[b.new].evaluate(S[b.k_minus], V[b.k_minus], False, q=qK[b.k_minus])
        return dict(y=y, S=S, V=V, U=U, DT=DT, base_K=base_K, qK=qK, fK=fK, lamK=lamK, Xc=Xc, Uc=Uc, base_C=base_C,
                    qC=qC, fC=fC, lamC=lamC, defects=defects, pK=pK, velK=velK, impacts=impacts)  # fmt: skip

    def _compute_derivatives(self, ev):
        """Adds the derivatives to the values ``ev``: dynamics, feet, impacts, and the defects' chain rule."""
        nv, nx, nw = self.nv, self.nx, self.nw
        S, V, DT = ev["S"], ev["V"], ev["DT"]
        # the dynamics again, now with derivatives (same values); F = [df/dx df/du], L = [dlam/dx dlam/du]
        FK = np.empty((self.K, nx, nw))
        LK = []  # per phase
        for p, sl in enumerate(self._knot_slices):
            b = self._dyn(p).evaluate(S[sl], V[sl], ev["U"][sl], True, base=_rows(ev["base_K"], sl), q=ev["qK"][sl],
                                      F=FK[sl])  # fmt: skip
            LK.append(b.L)
        Xc, Uc = ev["Xc"], ev["Uc"]
        FC = np.empty((self.M, nx, nw))
        LC = []
        for p, sl in enumerate(self._interval_slices):
            b = self._dyn(p).evaluate(Xc[sl, :nv], Xc[sl, nv:], Uc[sl], True, base=_rows(ev["base_C"], sl),
                                      q=ev["qC"][sl], F=FC[sl])  # fmt: skip
            LC.append(b.L)
        Kinv, qK = ev["base_K"][3], ev["qK"]
        _, _, JK, WsK, WvK = self.kin.evaluate(S, V, True, velocity_derivatives=self._speed_mask, q=qK, Kinv=Kinv)
        impacts = {bi: self.impact[b.new].evaluate(S[b.k_minus], V[b.k_minus], True, Kinv=Kinv[b.k_minus],
                                                   q=qK[b.k_minus])
                   for bi, b in enumerate(self.boundaries) if b.landing}  # fmt: skip
        # Hermite-Simpson chain rule: x_c = (x_l + x_r)/2 + dt/8 (f_l - f_r), u_c = (u_l + u_r)/2; in place
        kl = self.interval_left
        kr = kl + 1
        fK, fC = ev["fK"], ev["fC"]
        h = DT[:, None, None] / 8
        FL, FR = FK[kl], FK[kr]
        dcl = FL * h  # d x_c / d w_l
        _diagonal(dcl)[...] += 0.5
        dcr = FR * -h
        _diagonal(dcr)[...] += 0.5
        dcdt = (fK[kl] - fK[kr]) / 8
        AC = FC[:, :, :nx]
        half_Bc = 0.5 * FC[:, :, nx:]  # d f_c / d u_l = d f_c / d u_r = B_c / 2
        D_l = AC @ dcl  # d f_c / d w_l, then d defect / d w_l = -I - dt/6 (f_l' + 4 f_c')
        D_l[:, :, nx:] += half_Bc
        D_l *= 4
        D_l += FL
        D_l *= -DT[:, None, None] / 6
        _diagonal(D_l)[...] -= 1.0
        D_r = AC @ dcr
        D_r[:, :, nx:] += half_Bc
        D_r *= 4
        D_r += FR
        D_r *= -DT[:, None, None] / 6
        _diagonal(D_r)[...] += 1.0
        dfc_dt = np.einsum("mij,mj->mi", AC, dcdt)
        D_dt = -(fK[kl] + 4 * fC + fK[kr]) / 6 - 4 * DT[:, None] / 6 * dfc_dt
        ev.update(FK=FK, LK=LK, FC=FC, LC=LC, JK=JK, WsK=WsK, WvK=WvK, impact_derivatives=impacts, dcl=dcl,
                  dcr=dcr, dcdt=dcdt, D_l=D_l, D_r=D_r, D_dt=D_dt)  # fmt: skip

    # constraints ------------------------------------------------------------------------------------
    def constraint_structure(self) -> ConstraintStructure:
        """Rows, columns, bounds and names of the constraints (static: computed once)."""
        return self._structure

    def constraint_values(self, y) -> np.ndarray:
        """All constraint values at ``y``, in the order of :meth:`constraint_structure`."""
        ev = self._evaluate(y, False)
        g = np.empty(self._structure.m)
        for grp in self._groups:
            grp.write_values(g, grp.value(ev))
        return g

    def constraint_jacobian(self, y) -> np.ndarray:
        """The Jacobian's nonzeros at ``y``, in the order of :meth:`constraint_structure` (a read-only view of
        an internal buffer, overwritten by the next call)."""
        ev = self._evaluate(y, True)
        buf = self._jac_values
        for grp in self._groups:
            for part in grp.parts:
                if callable(part.value):
                    part.write(part.value(ev))
        out = buf.view()
        out.flags.writeable = False
        return out

    def constraint_blocks(self, y, derivatives):
        """Reference view, block by block: ``(name, g, lo, hi, [(cols, dense_jac), ...])`` for every constraint
        block (``[]`` without derivatives), in the order of :meth:`constraint_structure`."""
        ev = self._evaluate(y, derivatives)
        values = {id(grp): np.broadcast_to(grp.value(ev), (grp.nb, grp.r)) for grp in self._groups}
        parts = {}
        if derivatives:
            for grp in self._groups:
                parts[id(grp)] = [np.broadcast_to(p.value(ev) if callable(p.value) else p.value, grp.part_shape(p))
                                  for p in grp.parts]  # fmt: skip
        blocks = []
        for grp, b in self._block_order:
            jac = [(p.cols[b], parts[id(grp)][i][b]) for i, p in enumerate(grp.parts)] if derivatives else []
            blocks.append((grp.name, np.asarray(values[id(grp)][b], dtype=float), grp.lo[b], grp.hi[b], jac))
        return blocks

    def _build_constraints(self):
        """The constraint groups and their static layout (rows, Jacobian positions, constant entries)."""
        self._groups = [grp for grp in self._constraint_groups() if grp.nb]
        order = sorted((key, gi, b) for gi, grp in enumerate(self._groups) for b, key in enumerate(grp.keys))
        keys = [o[0] for o in order]
        assert len(set(keys)) == len(keys), "two constraint blocks with the same key"
        self._block_order = [(self._groups[gi], b) for _, gi, b in order]
        row_start = [np.empty(grp.nb, dtype=int) for grp in self._groups]
        nnz_start = [np.empty(grp.nb, dtype=int) for grp in self._groups]
        r0 = j0 = 0
        for _, gi, b in order:
            grp = self._groups[gi]
            row_start[gi][b], nnz_start[gi][b] = r0, j0
            r0 += grp.r
            j0 += grp.r * grp.width
        rows, cols = np.empty(j0, dtype=int), np.empty(j0, dtype=int)
        lo, hi, names = np.empty(r0), np.empty(r0), np.empty(r0, dtype=object)
        self._jac_values = np.zeros(j0)
        for gi, grp in enumerate(self._groups):
            grow = grp.place(row_start[gi], nnz_start[gi], self._jac_values)
            lo[grow], hi[grow], names[grow] = grp.lo, grp.hi, grp.name
            for part in grp.parts:
                rows[part.index] = grow[:, :, None]
                cols[part.index] = part.cols[:, None, :]
                if not callable(part.value):
                    part.write(part.value)
        self._structure = ConstraintStructure(rows, cols, lo, hi, names.tolist())

    def _constraint_groups(self):
        """Every constraint as a :class:`_Group`; the keys order the blocks as the block-by-block formulation:
        defects, boundaries, friction at knots, at midpoints, penetration, stance, swing, times."""
        t, r = self.task, self.robot
        nv, nx, nw, K, M = self.nv, self.nx, self.nw, self.K, self.M
        inf = np.inf
        s_cols = np.arange(nv) + nw * np.arange(K)[:, None]  # (K, nv): s_idx of every knot
        v_cols = s_cols + nv
        w_cols = np.arange(nw) + nw * np.arange(K)[:, None]
        dt_cols = K * nw + np.arange(M)[:, None]  # (M, 1)
        eye = np.eye(nv)
        groups = []

        def add(name, keys, rows, lo, hi, value, parts):
            """``parts``: ``(cols (nb, c), ev -> (nb, rows, c) or a constant)`` per part."""
            groups.append(_Group(name, list(keys), rows, lo, hi, value, [_Part(c, v) for c, v in parts]))

        # 1. collocation defects (eq. 4)
        kl = self.interval_left
        add("defect", [(1, m) for m in range(M)], nx, 0.0, 0.0, lambda ev: ev["defects"],
            [(w_cols[kl], lambda ev: ev["D_l"]), (w_cols[kl + 1], lambda ev: ev["D_r"]),
             (dt_cols, lambda ev: ev["D_dt"][:, :, None])])  # fmt: skip
        # 2. boundaries: keys (2, boundary, item[, foot])
        bs = self.boundaries
        km, kp = _int_columns([(b.k_minus, b.k_plus) for b in bs], 2)
        add("q_continuity", [(2, bi, 0) for bi in range(len(bs))], nv, 0.0, 0.0,
            lambda ev: ev["S"][kp] - ev["S"][km], [(s_cols[km], -eye), (s_cols[kp], eye)])  # fmt: skip
        li = [bi for bi, b in enumerate(bs) if b.landing]
        kml, kpl = km[li], kp[li]
        add("impact", [(2, bi, 1) for bi in li], nv, 0.0, 0.0,
            lambda ev: ev["V"][kpl] - np.array([ev["impacts"][bi][0] for bi in li]),
            [(s_cols[kml], lambda ev: -np.array([ev["impact_derivatives"][bi][1] for bi in li])),
             (v_cols[kml], lambda ev: -np.array([ev["impact_derivatives"][bi][2] for bi in li])),
             (v_cols[kpl], eye)])  # fmt: skip
        if t.impulse_bound is not None:
            d = t.impulse_bound
            add("impulse_bound", [(2, bi, 2) for bi in li], nv, -d, d, lambda ev: ev["V"][kpl] - ev["V"][kml],
                [(v_cols[kml], -eye), (v_cols[kpl], eye)])  # fmt: skip
        guards = [(bi, j) for bi in li for j in bs[bi].landing]  # guard eq. 18
        gk, gj = km[[bi for bi, _ in guards]], np.array([j for _, j in guards], dtype=int)
        add("guard", [(2, bi, 3, j) for bi, j in guards], 1, -inf, t.guard_tolerance,
            lambda ev: ev["pK"][gk, gj, 2][:, None], [(s_cols[gk], lambda ev: ev["JK"][gk, gj, 2][:, None])])
        ci = [bi for bi, b in enumerate(bs) if not b.landing]
        kmc, kpc = km[ci], kp[ci]
        add("v_continuity", [(2, bi, 1) for bi in ci], nv, 0.0, 0.0, lambda ev: ev["V"][kpc] - ev["V"][kmc],
            [(v_cols[kmc], -eye), (v_cols[kpc], eye)])  # fmt: skip
        if math.isfinite(t.liftoff_force):
            lift = []  # (boundary = its old phase, foot, row of the foot's vertical force in lambda)
            for bi, b in enumerate(bs):
                stance = [j for j in range(r.nfeet) if b.old[j]]
                lift += [(bi, j, 3 * stance.index(j) + 2) for j in b.lifting]
            add("liftoff_force", [(2, bi, 4, j) for bi, j, _ in lift], 1, -inf, t.liftoff_force,
                lambda ev: np.array([[ev["lamK"][bi][-1, row]] for bi, _, row in lift]),
                [(w_cols[km[[bi for bi, _, _ in lift]]],
                  lambda ev: np.array([ev["LK"][bi][-1, row][None] for bi, _, row in lift]))])  # fmt: skip
        # 3.-4. friction cones at knots and interval midpoints (eq. 24-25), per phase (one stance set)
        for p, ks in enumerate(self.phase_knots):
            nst = sum(t.contacts[p])
            if not nst:
                continue
            add("friction_knot", [(3, k) for k in ks], nst, -inf, 0.0,
                lambda ev, p=p: self._cone(ev["lamK"][p])[0],
                [(w_cols[ks], lambda ev, p=p: self._cone_gradient(ev["lamK"][p], ev["LK"][p]))])
            iv = self.phase_intervals[p]
            add("friction_mid", [(4, m) for m in iv], nst, -inf, 0.0,
                lambda ev, p=p: self._cone(ev["lamC"][p])[0],
                [(w_cols[kl[iv]], lambda ev, p=p: self._cone_mid_jac(ev, p)[0]),
                 (w_cols[kl[iv] + 1], lambda ev, p=p: self._cone_mid_jac(ev, p)[1]),
                 (dt_cols[iv], lambda ev, p=p: self._cone_mid_jac(ev, p)[2])])  # fmt: skip
        # 5. ground penetration (eq. 26), every foot at every knot but the fixed first one
        add("penetration", [(5, k) for k in range(1, K)], r.nfeet, -t.penetration_tolerance, inf,
            lambda ev: ev["pK"][1:, :, 2], [(s_cols[1:], lambda ev: ev["JK"][1:, :, 2, :])])  # fmt: skip
        # 6. stance feet stay at their touchdown point and (nearly) still: bounds on the collocation drift
        drift, speed = [], []
        for (k, j), ktd in self.touchdown.items():
            if k == 0 or k == ktd:
                continue
            drift.append((k, j, ktd))
            if not any(b.k_plus == k and j in b.landing for b in bs):  # post-impact: Jc v+ = 0 holds exactly
                speed.append((k, j))
        # per-axis boxes of half-width limit / sqrt(3): the Euclidean norm then stays within the limit
        drift_box, speed_box = t.stance_drift / np.sqrt(3.0), t.stance_speed / np.sqrt(3.0)
        for moving in (True, False):  # touchdown at a later knot, or at the fixed first one (no derivative)
            sel = [(k, j, ktd) for k, j, ktd in drift if (ktd > 0) == moving]
            dk, dj, dtd = _int_columns(sel, 3)
            parts = [(s_cols[dk], lambda ev, dk=dk, dj=dj: ev["JK"][dk, dj])]
            if moving:
                parts.append((s_cols[dtd], lambda ev, dtd=dtd, dj=dj: -ev["JK"][dtd, dj]))
            add("stance_drift", [(6, k, j, 0) for k, j, _ in sel], 3, -drift_box, drift_box,
                lambda ev, dk=dk, dj=dj, dtd=dtd: ev["pK"][dk, dj] - ev["pK"][dtd, dj], parts)  # fmt: skip
        sk, sj = _int_columns(speed, 2)
        self._speed_mask = np.zeros((K, r.nfeet), dtype=bool)  # where FootKinematics needs d vel / ds
        self._speed_mask[sk, sj] = True
        if math.isfinite(t.touchdown_speed):  # a landing foot arrives nearly vertically: no sliding at impact
            self._speed_mask[gk, gj] = True
            vt = t.touchdown_speed
            add("touchdown_speed", [(2, bi, 5, j) for bi, j in guards], 2, -vt, vt,
                lambda ev: ev["velK"][gk, gj, :2],
                [(s_cols[gk], lambda ev: ev["WsK"][gk, gj, :2]), (v_cols[gk], lambda ev: ev["WvK"][gk, gj, :2])])
        add("stance_speed", [(6, k, j, 1) for k, j in speed], 3, -speed_box, speed_box,
            lambda ev: ev["velK"][sk, sj],
            [(s_cols[sk], lambda ev: ev["WsK"][sk, sj]), (v_cols[sk], lambda ev: ev["WvK"][sk, sj])])  # fmt: skip
        # 7. swing clearance at the middle knot of each swing phase
        if t.swing_height > 0:
            swing = [(p, ks[len(ks) // 2], j) for p, ks in enumerate(self.phase_knots) for j in range(r.nfeet)
                     if not t.contacts[p][j] and ks[len(ks) // 2] > 0]  # fmt: skip
            _, wk, wj = _int_columns(swing, 3)
            add("swing_height", [(7, p, j) for p, _, j in swing], 1, t.swing_height, inf,
                lambda ev: ev["pK"][wk, wj, 2][:, None], [(s_cols[wk], lambda ev: ev["JK"][wk, wj, 2][:, None])])
        # 8. times: total (eq. 23) and per phase
        add("total_time", [(8,)], 1, t.total_time[0], t.total_time[1], lambda ev: ev["DT"].sum(),
            [(dt_cols.T, 1.0)])  # fmt: skip
        if t.uniform_dt:  # equal time steps within a phase (the phase duration stays free)
            pairs = [(p, a, b) for p, iv in enumerate(self.phase_intervals)
                     for a, b in zip(iv[:-1], iv[1:], strict=True)]  # fmt: skip
            _, ua, ub = _int_columns(pairs, 3)
            add("uniform_dt", [(9, p, a) for p, a, _ in pairs], 1, 0.0, 0.0,
                lambda ev: (ev["DT"][ub] - ev["DT"][ua])[:, None],
                [(np.stack([dt_cols[ua, 0], dt_cols[ub, 0]], axis=1), np.array([-1.0, 1.0]))])  # fmt: skip
        for p, iv in enumerate(self.phase_intervals):
            lo, hi = t.phase_duration
            if not any(t.contacts[p]):
                lo, hi = max(lo, t.flight_duration[0]), min(hi, t.flight_duration[1])
            if lo > 0 or np.isfinite(hi):
                add("phase_duration", [(10, p)], 1, lo, hi, lambda ev, iv=iv: ev["DT"][iv].sum(),
                    [(dt_cols[iv].T, 1.0)])  # fmt: skip
        # 9. optional: the final state is a static equilibrium (at rest and not accelerating: the base's
        # acceleration is 0; with the stance feet fixed the joints' follows)
        if t.equilibrium:
            kf = K - 1
            add("final_equilibrium", [(11,)], 6, 0.0, 0.0, lambda ev: ev["fK"][kf:, nv : nv + 6],
                [(w_cols[kf:], lambda ev: ev["FK"][kf:, nv : nv + 6, :])])  # fmt: skip
        return groups

    def _cone(self, lam):
        """eq. 25, smoothed (:func:`pdircol.friction.smoothed_cone`), for ``lam (n, 3 nst)``: rows ``(n, nst)`` and
        their gradients w.r.t. each foot's force ``(n, nst, 3)``."""
        return smoothed_cone(lam.reshape(lam.shape[0], -1, 3), self.mu)

    def _cone_gradient(self, lam, dlam):
        """Cone rows' derivatives ``(n, nst, c)`` from ``dlam (n, 3 nst, c)``, the forces' derivatives."""
        _, grad = self._cone(lam)
        n, nst = grad.shape[:2]
        return np.einsum("nfi,nfic->nfc", grad, dlam.reshape(n, nst, 3, -1))

    def _cone_mid_jac(self, ev, p):
        """The midpoint cones of phase ``p`` w.r.t. ``w_l``, ``w_r`` and ``dt`` (through ``x_c``, ``u_c``)."""
        cache = ev.setdefault("cone_mid_jac", {})
        if p not in cache:
            nx, sl = self.nx, self._interval_slices[p]
            G = self._cone_gradient(ev["lamC"][p], ev["LC"][p])  # w.r.t. [x_c, u_c]
            Gx, half_Gu = G[..., :nx], 0.5 * G[..., nx:]
            d_l = Gx @ ev["dcl"][sl]
            d_l[..., nx:] += half_Gu
            d_r = Gx @ ev["dcr"][sl]
            d_r[..., nx:] += half_Gu
            d_dt = np.einsum("nfi,ni->nf", Gx, ev["dcdt"][sl])[..., None]
            cache[p] = (d_l, d_r, d_dt)
        return cache[p]

    # objective -------------------------------------------------------------------------------------
    def objective(self, y, derivatives):
        """Sum over knots of ``w_v |v_joints|^2 + w_tau |tau|^2 + w_a |qdd_base|^2``."""
        c = DEFAULT_COST | self.task.cost
        ev = self._evaluate(y, derivatives and c["base_acceleration"] > 0)
        S, V, U = ev["S"], ev["V"], ev["U"]
        ab = ev["fK"][:, self.nv : self.nv + 6]
        J = c["joint_velocity"] * np.sum(V[:, 6:] ** 2) + c["torque"] * np.sum(U**2)
        J += c["base_acceleration"] * np.sum(ab**2)
        dU = np.diff(U, axis=0) / self.robot.tau_limit  # torque change between knots, relative to the limit
        J += c["torque_rate"] * np.sum(dU**2)
        if not derivatives:
            return J
        grad = np.zeros(self.n)
        G = grad[: self.K * self.nw].reshape(self.K, self.nw)
        G[:, self.nv + 6 : self.nx] = 2 * c["joint_velocity"] * V[:, 6:]
        G[:, self.nx :] = 2 * c["torque"] * U
        if c["torque_rate"] > 0:
            gd = 2 * c["torque_rate"] * dU / self.robot.tau_limit
            G[1:, self.nx :] += gd
            G[:-1, self.nx :] -= gd
        if c["base_acceleration"] > 0:
            F = ev["FK"][:, self.nv : self.nv + 6]
            G += 2 * c["base_acceleration"] * np.einsum("ki,kij->kj", ab, F)
        del S
        return J, grad
