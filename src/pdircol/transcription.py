"""Hybrid Hermite-Simpson transcription of a multi-phase contact sequence (paper sections III-IV).

Decision variables ``y``: for every knot ``w = [s (nv), v (nv), tau (nu)]`` and for every interval its time
step ``dt`` (eq. 3). Each phase owns its knots; a phase switch is a *boundary*: the last knot of the old phase
(pre-switch state) and the first knot of the new one (post-switch state) share the same time. Constraints:

* Hermite-Simpson defects at every interval (eq. 4, compressed form):
  ``x_c = (x_l + x_r)/2 + dt/8 (f_l - f_r)``, ``u_c = (u_l + u_r)/2``,
  ``x_r - x_l - dt/6 (f_l + 4 f(x_c, u_c) + f_r) = 0`` with ``f`` the projected dynamics of the phase (eq. 13);
* at a boundary: ``q`` continuous, velocity continuous at lift-off, projected impact (eq. 22) when a foot lands,
  guard of a landing foot (eq. 18), optional lift-off force (section VI.A.1) and impulse bound (section VII.2);
* friction cone (eq. 25) at every knot and interval midpoint for the stance feet; no ground penetration
  (eq. 26) for every foot; stance feet within ``stance_drift`` of their touchdown point and slower than
  ``stance_speed`` (bounds on the collocation drift, inactive when it is small);
* time step bounds, total time (eq. 23), phase-duration bounds; start at rest standing; final-phase goal
  (section IV.D.5): base pose from the task, joints at the standing configuration, at rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .coordinates import from_pinocchio
from .dynamics import FootKinematics, ImpactMap, PhaseDynamics
from .guess import base_path, kinematic_guess, knot_times
from .robot import Robot
from .task import Task

# Default cost weights are zero: the paper notes that "even no cost works", and with IPOPT's L-BFGS Hessian a
# regularising cost multiplies the iterations (measured: jump 53 -> >400 with 1e-3 |v|^2 + 1e-5 |tau|^2).
DEFAULT_COST = {"joint_velocity": 0.0, "torque": 0.0, "base_acceleration": 0.0, "torque_rate": 0.0}
CONE_EPS = 1e-3  # smoothing of |f_xy| in the friction cone (N): sqrt(fx^2 + fy^2 + eps^2) - mu fz <= 0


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


class Transcription:
    """The NLP of a task: sizes, bounds, sparsity, and values/derivatives of objective and constraints."""

    def __init__(self, task: Task, robot: Robot):
        self.task, self.robot = task, robot
        nv, nu = robot.nv, robot.nu
        self.nv, self.nu, self.nx, self.nw = nv, nu, 2 * nv, 2 * nv + nu
        # knots and intervals ---------------------------------------------------------------------
        self.knot_phase, self.phase_knots = [], []
        for p, n in enumerate(task.knots):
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
        self._cache_key = None
        self._cache = None
        self._jac_structure = None

    # layout -----------------------------------------------------------------------------------------
    def s_idx(self, k):
        return np.arange(k * self.nw, k * self.nw + self.nv)

    def v_idx(self, k):
        return np.arange(k * self.nw + self.nv, k * self.nw + self.nx)

    def w_idx(self, k):
        return np.arange(k * self.nw, (k + 1) * self.nw)

    def dt_idx(self, i):
        return self.K * self.nw + i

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
        dt_lo, dt_hi = np.full(self.M, t.dt[0]), np.full(self.M, t.dt[1])
        if t.swing_dt is not None:  # finer steps while a leg swings: its light dynamics are fast
            for p, iv in enumerate(self.phase_intervals):
                if not all(t.contacts[p]):
                    dt_lo[iv] = max(t.dt[0], t.swing_dt[0])
                    dt_hi[iv] = min(t.dt[1], t.swing_dt[1])
        if t.switch_dt is not None:  # the legs' acceleration jumps at lift-off and landing: resolve it finely
            for p, iv in enumerate(self.phase_intervals):
                if not all(t.contacts[p]) and len(iv):
                    for i in {iv[0], iv[-1]}:
                        dt_lo[i] = max(dt_lo[i], t.switch_dt[0])
                        dt_hi[i] = min(dt_hi[i], t.switch_dt[1])
        lb = np.concatenate([lb, dt_lo])
        ub = np.concatenate([ub, dt_hi])
        # start: at rest, standing
        lb[self.s_idx(0)] = ub[self.s_idx(0)] = self.s_stand
        lb[self.v_idx(0)] = ub[self.v_idx(0)] = 0.0
        # final phase constraint: base pose from the goal, joints standing, at rest
        kf = self.K - 1
        sf, vf = self.s_idx(kf), self.v_idx(kf)
        lb[vf] = ub[vf] = 0.0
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

    def _goal_target(self):
        """The point of the goal set nearest to standing (the initial guess moves the base there)."""
        sf = self.s_idx(self.K - 1)
        return np.clip(self.s_stand, self.lb[sf], self.ub[sf])

    # initial guess ----------------------------------------------------------------------------------
    def initial_guess(self, kind: str = "kinematic") -> np.ndarray:
        """Default start (:mod:`pdircol.guess`): feet on footholds, joints by IK, quasi-static torques.

        ``kind="simple"`` is the older guess (base interpolated, joints standing), kept for comparison.
        """
        t = self.task
        dt = float(t.guess.get("dt", 0.05))
        dts = np.clip(np.full(self.M, dt), self.lb[self.K * self.nw :], self.ub[self.K * self.nw :])
        for p, iv in enumerate(self.phase_intervals):
            lo = max(t.phase_duration[0], t.flight_duration[0] if not any(t.contacts[p]) else 0.0)
            if len(iv) and dts[iv].sum() < lo:
                dts[iv] = np.minimum(lo / len(iv) * 1.05, self.ub[self.K * self.nw + iv])
        if kind == "kinematic":
            return np.clip(kinematic_guess(self, dts), self.lb, self.ub)
        kt = knot_times(self, dts)
        base = base_path(self, kt)
        tau0 = self.robot.standing_torque()
        tau0 = np.clip(tau0, -0.95 * self.robot.tau_limit, 0.95 * self.robot.tau_limit)
        y = np.zeros(self.n)
        S, V, U, DT = self.split(y)
        S[:] = self.s_stand
        S[:, :6] = base
        U[:] = tau0
        DT[:] = dts
        y = np.concatenate([np.concatenate([S, V, U], axis=1).ravel(), DT])
        return np.clip(y, self.lb, self.ub)

    # evaluation -------------------------------------------------------------------------------------
    def _evaluate(self, y, derivatives):
        key = (y.tobytes(), derivatives)
        if self._cache_key is not None and (
            self._cache_key == key or (not derivatives and self._cache_key == (key[0], True))
        ):
            return self._cache
        out = self._compute(y, derivatives)
        self._cache_key, self._cache = key, out
        return out

    def _compute(self, y, derivatives):
        nv, nx = self.nv, self.nx
        S, V, U, DT = self.split(y)
        X = np.concatenate([S, V], axis=1)
        K, M = self.K, self.M
        nf = self.robot.nfeet
        # dynamics at the knots, phase by phase
        fK = np.empty((K, nx))
        lamK = [None] * K
        if derivatives:
            AK = np.empty((K, nx, nx))
            BK = np.empty((K, nx, self.nu))
            LxK, LuK = [None] * K, [None] * K
        for p, ks in enumerate(self.phase_knots):
            ev = self.dyn[self.task.contacts[p]].evaluate(S[ks], V[ks], U[ks], derivatives)
            fK[ks] = ev.f
            for i, k in enumerate(ks):
                lamK[k] = ev.lam[i]
                if derivatives:
                    LxK[k], LuK[k] = ev.Lx[i], ev.Lu[i]
            if derivatives:
                AK[ks], BK[ks] = ev.A, ev.B
        # midpoints
        kl = self.interval_left
        kr = kl + 1
        dt = DT[:, None]
        Xc = 0.5 * (X[kl] + X[kr]) + dt / 8 * (fK[kl] - fK[kr])
        Uc = 0.5 * (U[kl] + U[kr])
        fC = np.empty((M, nx))
        lamC = [None] * M
        if derivatives:
            AC = np.empty((M, nx, nx))
            BC = np.empty((M, nx, self.nu))
            LxC, LuC = [None] * M, [None] * M
        for p, iv in enumerate(self.phase_intervals):
            if not len(iv):
                continue
            ev = self.dyn[self.task.contacts[p]].evaluate(Xc[iv, :nv], Xc[iv, nv:], Uc[iv], derivatives)
            fC[iv] = ev.f
            for i, m in enumerate(iv):
                lamC[m] = ev.lam[i]
                if derivatives:
                    LxC[m], LuC[m] = ev.Lx[i], ev.Lu[i]
            if derivatives:
                AC[iv], BC[iv] = ev.A, ev.B
        defects = X[kr] - X[kl] - dt / 6 * (fK[kl] + 4 * fC + fK[kr])
        pK, velK, JK, WsK, WvK = self.kin.evaluate(S, V, derivatives)
        if not derivatives:  # placeholders so that constraint_blocks can build (unused) Jacobian parts
            JK = WsK = WvK = np.zeros((K, nf, 3, nv))
        impacts = {}
        for bi, b in enumerate(self.boundaries):
            if b.landing:
                impacts[bi] = self.impact[b.new].evaluate(S[b.k_minus], V[b.k_minus], derivatives)
        out = dict(S=S, V=V, U=U, DT=DT, fK=fK, lamK=lamK, fC=fC, lamC=lamC, Xc=Xc, Uc=Uc,
                   defects=defects, pK=pK, JK=JK, velK=velK, WsK=WsK, WvK=WvK, impacts=impacts)  # fmt: skip
        if derivatives:
            I = np.eye(nx)
            FL = np.concatenate([AK[kl], BK[kl]], axis=2)
            FR = np.concatenate([AK[kr], BK[kr]], axis=2)
            dcl = np.concatenate([0.5 * I + dt[:, :, None] / 8 * AK[kl], dt[:, :, None] / 8 * BK[kl]], axis=2)
            dcr = np.concatenate([0.5 * I - dt[:, :, None] / 8 * AK[kr], -dt[:, :, None] / 8 * BK[kr]], axis=2)
            dcdt = (fK[kl] - fK[kr]) / 8
            half_Bc = np.concatenate([np.zeros((M, nx, nx)), 0.5 * BC], axis=2)  # d f_c / d u_l = B_c / 2
            dfc_l = AC @ dcl + half_Bc
            dfc_r = AC @ dcr + half_Bc
            dfc_dt = np.einsum("mij,mj->mi", AC, dcdt)
            Ix = np.concatenate([I, np.zeros((nx, self.nu))], axis=1)
            D_l = -Ix - dt[:, :, None] / 6 * (FL + 4 * dfc_l)
            D_r = Ix - dt[:, :, None] / 6 * (FR + 4 * dfc_r)
            D_dt = -(fK[kl] + 4 * fC + fK[kr]) / 6 - 4 * dt / 6 * dfc_dt
            out.update(AK=AK, BK=BK, LxK=LxK, LuK=LuK, LxC=LxC, LuC=LuC, dcl=dcl, dcr=dcr, dcdt=dcdt,
                       D_l=D_l, D_r=D_r, D_dt=D_dt)  # fmt: skip
        return out

    # constraints ------------------------------------------------------------------------------------
    def _cone(self, lam):
        """eq. 25, smoothed: rows per foot, and d row / d lambda (k/3, k)."""
        L = lam.reshape(-1, 3)
        nrm = np.sqrt(L[:, 0] ** 2 + L[:, 1] ** 2 + CONE_EPS**2)
        g = nrm - self.mu * L[:, 2]
        dg = np.zeros((len(L), lam.size))
        for j in range(len(L)):
            dg[j, 3 * j : 3 * j + 3] = [L[j, 0] / nrm[j], L[j, 1] / nrm[j], -self.mu]
        return g, dg

    def constraint_blocks(self, y, derivatives):
        """Yields ``(name, g, lo, hi, [(cols, dense_jac), ...])`` for every constraint group."""
        ev = self._evaluate(y, derivatives)
        t, r = self.task, self.robot
        nv, nx = self.nv, self.nx
        blocks = []

        def add(name, g, lo, hi, parts=()):
            g = np.atleast_1d(np.asarray(g, dtype=float))
            lo = np.broadcast_to(np.asarray(lo, dtype=float), g.shape)
            hi = np.broadcast_to(np.asarray(hi, dtype=float), g.shape)
            blocks.append((name, g, lo, hi, list(parts) if derivatives else []))

        # 1. collocation defects (eq. 4)
        for m, (k, _p) in enumerate(self.intervals):
            parts = []
            if derivatives:
                parts = [
                    (self.w_idx(k), ev["D_l"][m]),
                    (self.w_idx(k + 1), ev["D_r"][m]),
                    (np.array([self.dt_idx(m)]), ev["D_dt"][m][:, None]),
                ]
            add("defect", ev["defects"][m], 0.0, 0.0, parts)
        # 2. boundaries
        Inv = np.eye(nv)
        for bi, b in enumerate(self.boundaries):
            km, kp = b.k_minus, b.k_plus
            add("q_continuity", ev["S"][kp] - ev["S"][km], 0.0, 0.0,
                [(self.s_idx(km), -Inv), (self.s_idx(kp), Inv)])  # fmt: skip
            if b.landing:
                vp, d_ds, d_dv = ev["impacts"][bi]
                parts = [(self.s_idx(km), -d_ds), (self.v_idx(km), -d_dv), (self.v_idx(kp), Inv)] if derivatives else []
                add("impact", ev["V"][kp] - vp, 0.0, 0.0, parts)
                if t.impulse_bound is not None:
                    d = t.impulse_bound
                    add("impulse_bound", ev["V"][kp] - ev["V"][km], -d, d,
                        [(self.v_idx(km), -Inv), (self.v_idx(kp), Inv)])  # fmt: skip
                for j in b.landing:  # guard eq. 18
                    add("guard", ev["pK"][km, j, 2], -np.inf, t.guard_tolerance,
                        [(self.s_idx(km), ev["JK"][km, j, 2][None])])  # fmt: skip
            else:
                add("v_continuity", ev["V"][kp] - ev["V"][km], 0.0, 0.0,
                    [(self.v_idx(km), -Inv), (self.v_idx(kp), Inv)])  # fmt: skip
            if t.liftoff_force is not None and b.lifting:
                mask = b.old
                stance = [j for j in range(r.nfeet) if mask[j]]
                lam = ev["lamK"][km]
                for j in b.lifting:
                    row = 3 * stance.index(j) + 2
                    parts = []
                    if derivatives:
                        parts = [(self.w_idx(km), np.concatenate([ev["LxK"][km][row], ev["LuK"][km][row]])[None])]
                    add("liftoff_force", lam[row], -np.inf, t.liftoff_force, parts)
        # 3. friction cones at knots (eq. 24-25)
        for k in range(self.K):
            lam = ev["lamK"][k]
            if lam.size == 0:
                continue
            g, dg = self._cone(lam)
            parts = []
            if derivatives:
                parts = [(self.w_idx(k), dg @ np.concatenate([ev["LxK"][k], ev["LuK"][k]], axis=1))]
            add("friction_knot", g, -np.inf, 0.0, parts)
        # 4. friction cones at interval midpoints
        for m, (k, _p) in enumerate(self.intervals):
            lam = ev["lamC"][m]
            if lam.size == 0:
                continue
            g, dg = self._cone(lam)
            parts = []
            if derivatives:
                Lx, Lu = ev["LxC"][m], ev["LuC"][m]
                dl_l = Lx @ ev["dcl"][m] + np.concatenate([np.zeros((lam.size, nx)), 0.5 * Lu], axis=1)
                dl_r = Lx @ ev["dcr"][m] + np.concatenate([np.zeros((lam.size, nx)), 0.5 * Lu], axis=1)
                dl_dt = Lx @ ev["dcdt"][m]
                parts = [
                    (self.w_idx(k), dg @ dl_l),
                    (self.w_idx(k + 1), dg @ dl_r),
                    (np.array([self.dt_idx(m)]), (dg @ dl_dt)[:, None]),
                ]
            add("friction_mid", g, -np.inf, 0.0, parts)
        # 5. ground penetration (eq. 26), every foot at every knot but the fixed first one
        for k in range(1, self.K):
            add("penetration", ev["pK"][k, :, 2], -t.penetration_tolerance, np.inf,
                [(self.s_idx(k), ev["JK"][k, :, 2, :])])  # fmt: skip
        # 6. stance feet stay at their touchdown point and (nearly) still: bounds on the collocation drift
        for (k, j), ktd in self.touchdown.items():
            if k == 0 or k == ktd:
                continue
            dp = ev["pK"][k, j] - ev["pK"][ktd, j]
            parts = [(self.s_idx(k), ev["JK"][k, j])]
            if ktd > 0:
                parts.append((self.s_idx(ktd), -ev["JK"][ktd, j]))
            add("stance_drift", dp, -t.stance_drift, t.stance_drift, parts)
            if any(b.k_plus == k and j in b.landing for b in self.boundaries):
                continue  # post-impact knot: Jc v+ = 0 holds exactly through the impact map
            vel = ev["velK"][k, j]
            parts = []
            if derivatives:
                parts = [(self.s_idx(k), ev["WsK"][k, j]), (self.v_idx(k), ev["WvK"][k, j])]
            add("stance_speed", vel, -t.stance_speed, t.stance_speed, parts)
        # 7. swing clearance at the middle knot of each swing phase
        if t.swing_height > 0:
            for p, ks in enumerate(self.phase_knots):
                mid = ks[len(ks) // 2]
                for j in range(r.nfeet):
                    if not t.contacts[p][j] and mid > 0:
                        add("swing_height", ev["pK"][mid, j, 2], t.swing_height, np.inf,
                            [(self.s_idx(mid), ev["JK"][mid, j, 2][None])])  # fmt: skip
        # 8. times: total (eq. 23) and per phase
        add("total_time", ev["DT"].sum(), t.total_time[0], t.total_time[1],
            [(self.K * self.nw + np.arange(self.M), np.ones((1, self.M)))])  # fmt: skip
        if t.uniform_dt:  # equal time steps within a phase (the phase duration stays free)
            for iv in self.phase_intervals:
                for a, b in zip(iv[:-1], iv[1:], strict=True):
                    add("uniform_dt", ev["DT"][b] - ev["DT"][a], 0.0, 0.0,
                        [(self.K * self.nw + np.array([a, b]), np.array([[-1.0, 1.0]]))])  # fmt: skip
        for p, iv in enumerate(self.phase_intervals):
            lo, hi = t.phase_duration
            if not any(t.contacts[p]):
                lo, hi = max(lo, t.flight_duration[0]), min(hi, t.flight_duration[1])
            if lo > 0 or np.isfinite(hi):
                add("phase_duration", ev["DT"][iv].sum(), lo, hi,
                    [(self.K * self.nw + iv, np.ones((1, len(iv))))])  # fmt: skip
        return blocks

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
            F = np.concatenate([ev["AK"], ev["BK"]], axis=2)[:, self.nv : self.nv + 6]
            G += 2 * c["base_acceleration"] * np.einsum("ki,kij->kj", ab, F)
        del S
        return J, grad
