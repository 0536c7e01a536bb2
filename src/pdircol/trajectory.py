"""Plans as trajectories: knots, the collocation spline sampled at 250 Hz, physical checks, files.

The state between two knots is the cubic Hermite spline of the collocation (paper section VI.A): it matches
``x`` and ``f(x, u)`` at both ends. Torques are interpolated linearly. Accelerations and contact forces along
the dense trajectory are evaluated through the phase dynamics (eq. 13, 24).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import rundir
from .model import friction, projected
from .model.coordinates import from_pinocchio, to_pinocchio
from .model.dynamics import PhaseDynamics
from .model.robot import Robot
from .model.terrain import FLAT, Terrain
from .ocp.spline import hermite

DENSE_RATE_HZ = 250.0


@dataclass
class Trajectory:
    """Knots in Pinocchio conventions. A phase switch is two consecutive knots with the same ``t``."""

    robot: Robot
    t: np.ndarray  # (N,)
    q: np.ndarray  # (N, nq)
    v: np.ndarray  # (N, nv)
    tau: np.ndarray  # (N, nu)
    contact: np.ndarray  # (N, nfeet) bool
    phase: np.ndarray  # (N,) int
    contacts: list  # contact mask per phase
    terrain: Terrain = FLAT  # what the feet stand on (pdircol.model.terrain)

    # construction ----------------------------------------------------------------------------------
    @classmethod
    def from_solution(cls, tr, y) -> Trajectory:
        S, V, U, DT = tr.split(y)
        lay = tr.layout
        t = lay.knot_times(DT)  # a post-switch knot keeps the switching time of the knot before it
        q = np.array([to_pinocchio(s) for s in S])
        return cls(tr.robot, t, q, V.copy(), U.copy(), lay.contact.copy(), lay.knot_phase.copy(), list(lay.contacts),
                   tr.task.terrain)  # fmt: skip

    @classmethod
    def load(cls, path, robot: Robot | None = None) -> Trajectory:
        """The knots of a run directory's ``trajectory.npz`` (:func:`pdircol.rundir.read_plan`); ``robot``
        defaults to the one the plan was made for."""
        f = rundir.read_plan(path)
        z = f.knots
        phase = np.asarray(z["phase"]).astype(int)
        contacts = []
        for p in range(int(phase.max()) + 1):
            contacts.append(tuple(bool(b) for b in z["contact"][np.flatnonzero(phase == p)[0]]))
        robot = f.load_robot() if robot is None else robot
        return cls(robot, z["t"], z["q"], z["v"], z["tau"], z["contact"].astype(bool), phase, contacts, f.terrain)

    # geometry of the knots --------------------------------------------------------------------------
    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def phase_durations(self) -> list[float]:
        return [float(np.ptp(self.t[self.phase == p])) for p in range(len(self.contacts))]

    def _dyn(self, p) -> PhaseDynamics:
        cache = self.__dict__.setdefault("_dyn_cache", {})
        mask = self.contacts[p]
        if mask not in cache:
            cache[mask] = PhaseDynamics(self.robot, mask)
        return cache[mask]

    def landings(self) -> list[int]:
        """The pre-impact knot ``k`` of every phase switch where a foot lands (``k + 1``: the post-impact knot, same
        ``t``, in the new contact set's phase)."""
        out = []
        for k in range(len(self.t) - 1):
            old, new = self.contacts[self.phase[k]], self.contacts[self.phase[k + 1]]
            if self.t[k + 1] == self.t[k] and any(b and not a for a, b in zip(old, new, strict=True)):
                out.append(k)
        return out

    def knot_rates(self):
        """``f(x, u)`` at every knot in optimizer coordinates, and contact forces (list of (k,3))."""
        S = np.array([from_pinocchio(q) for q in self.q])
        F = np.empty((len(self.t), 2 * self.robot.nv))
        lam = [None] * len(self.t)
        for p in range(len(self.contacts)):
            ks = np.flatnonzero(self.phase == p)
            ev = self._dyn(p).evaluate(S[ks], self.v[ks], self.tau[ks], derivatives=False)
            F[ks] = ev.f
            for i, k in enumerate(ks):
                lam[k] = ev.lam[i].reshape(-1, 3)
        return S, F, lam

    # dense sampling --------------------------------------------------------------------------------
    def sample(self, rate_hz: float = DENSE_RATE_HZ) -> dict:
        """Samples of the collocation spline at ``rate_hz`` (states Hermite, torques linear).

        Returns ``t, q, v, a, tau, contact, forces (T, nfeet, 3), phase``; a sample that falls on a switch
        belongs to the new phase.
        """
        S, F, _ = self.knot_rates()
        X = np.concatenate([S, self.v], axis=1)
        nv = self.robot.nv
        T = self.duration
        ts = np.arange(0.0, T + 1e-9, 1.0 / rate_hz)
        if ts[-1] < T - 1e-9:
            ts = np.append(ts, T)
        left = [k for k in range(len(self.t) - 1) if self.phase[k] == self.phase[k + 1]]
        left = np.array(left)
        starts = self.t[left]
        idx = np.clip(np.searchsorted(starts, ts, side="right") - 1, 0, len(left) - 1)
        kl = left[idx]
        kr = kl + 1
        h = self.t[kr] - self.t[kl]
        s = np.clip((ts - self.t[kl]) / h, 0.0, 1.0)[:, None]
        Xs = hermite(X[kl], F[kl], X[kr], F[kr], h[:, None], s)
        Us = (1 - s) * self.tau[kl] + s * self.tau[kr]
        phase = self.phase[kl]
        nf = self.robot.nfeet
        A = np.empty((len(ts), nv))
        forces = np.zeros((len(ts), nf, 3))
        for p in range(len(self.contacts)):
            sel = np.flatnonzero(phase == p)
            if not len(sel):
                continue
            ev = self._dyn(p).evaluate(Xs[sel, :nv], Xs[sel, nv:], Us[sel], derivatives=False)
            A[sel] = ev.f[:, nv:]
            stance = np.flatnonzero(self.contacts[p])
            if len(stance):
                forces[np.ix_(sel, stance)] = ev.lam.reshape(len(sel), len(stance), 3)
        q = np.array([to_pinocchio(x[:nv]) for x in Xs])
        contact = np.array([self.contacts[p] for p in phase], dtype=bool)
        return dict(t=ts, q=q, v=Xs[:, nv:], a=A, tau=Us, contact=contact, forces=forces, phase=phase)

    # checks -----------------------------------------------------------------------------------------
    def checks(self, mu: float, dense: dict | None = None) -> dict:
        """Physical consistency of the plan (report.json ``checks``)."""
        r = self.robot
        dense = self.sample() if dense is None else dense
        S, F, lam = self.knot_rates()
        nv = r.nv

        eta = projected.eta
        eta_nodes = max(eta(r, self.q[k], self.v[k], F[k, nv:], self.contacts[self.phase[k]])
                        for k in range(len(self.t)))  # fmt: skip
        eta_dense = max(
            eta(r, dense["q"][i], dense["v"][i], dense["a"][i], self.contacts[dense["phase"][i]])
            for i in range(len(dense["t"]))
        )
        speed, drift, margin = 0.0, 0.0, np.inf
        tilted = self.terrain.tilted  # cones about the surface normals (ramps, uneven ground)
        P_knots = np.array([r.foot_positions(q) for q in self.q])  # (N, nfeet, 3)
        P_dense = np.array([r.foot_positions(q) for q in dense["q"]])
        touchdown = {}
        for k in range(len(self.t)):
            mask = self.contacts[self.phase[k]]
            p = P_knots[k]
            vel = r.foot_velocities(self.q[k], self.v[k])
            stance = [j for j in range(r.nfeet) if mask[j]]
            for i, j in enumerate(stance):
                key = (j, self._stance_id(k, j))
                touchdown.setdefault(key, p[j].copy())
                drift = max(drift, float(np.linalg.norm(p[j] - touchdown[key])))
                speed = max(speed, float(np.linalg.norm(vel[j])))
                f = lam[k][i]
                if tilted:
                    f = self.terrain.surface_frame(p[j, 0], p[j, 1]).T @ f
                mu_j = float(self.terrain.friction_at(p[j, 0], p[j, 1], mu))  # of the surface it stands on
                margin = min(margin, float(friction.margin(f, mu_j)))
        stance_dense = dense["contact"]
        forces = dense["forces"]
        if tilted:
            frames = self.terrain.surface_frame(P_dense[..., 0], P_dense[..., 1])
            forces = np.einsum("nfji,nfj->nfi", frames, forces)
        m_dense = friction.margin(forces, self.terrain.friction_at(P_dense[..., 0], P_dense[..., 1], mu))
        if stance_dense.any():
            margin = min(margin, float(m_dense[stance_dense].min()))
        impulse = np.inf
        for k in self.landings():  # the impulses of eq. 19 from the plan's v- and v+
            new = self.contacts[self.phase[k + 1]]
            lam = projected.impact_impulse(r, self.q[k + 1], self.v[k], self.v[k + 1], new)
            for i, j in enumerate(np.flatnonzero(new)):
                p = P_knots[k + 1, j]
                f = self.terrain.surface_frame(p[0], p[1]).T @ lam[i] if tilted else lam[i]
                impulse = min(impulse, float(friction.margin(f, float(self.terrain.friction_at(p[0], p[1], mu)))))
        if self.terrain.flat:
            pen_knots, pen_dense = float(-P_knots[..., 2].min()), float(-P_dense[..., 2].min())
            terrain = {}
        else:
            pen_knots, pen_dense, terrain = self._terrain_checks(P_knots, P_dense, dense["contact"])
        from .model.collision import closest

        nearest, clearance = closest(self.body_clearance(dense["q"]))
        return terrain | {
            "body_clearance_min_m": clearance,
            "body_clearance_part": nearest,
            "eta_max_nodes": eta_nodes,
            "eta_max_dense": eta_dense,
            "stance_foot_speed_max": speed,
            "stance_foot_drift_max": drift,
            "friction_cone_margin_min": margin,
            "impulse_cone_margin_min": impulse,  # N s: mu Lambda_z - |Lambda_xy| of every impact (inf: none)
            "penetration_max": max(pen_knots, 0.0),
            "penetration_max_dense": max(pen_dense, 0.0),
            "torque_abs_max": float(np.abs(self.tau).max()),
            "torque_limit_ratio_max": float(np.max(np.abs(self.tau) / r.tau_limit)),
            "joint_velocity_limit_ratio_max": float(max(np.max(np.abs(self.v[:, 6:]) / r.v_limit),
                                                        np.max(np.abs(dense["v"][:, 6:]) / r.v_limit))),
        }

    def _terrain_checks(self, P_knots: np.ndarray, P_dense: np.ndarray, contact_dense: np.ndarray):
        """Feet (positions at the knots and samples) against the true terrain, sharp edges and all: penetration at
        the knots and at the samples, and the checks only terrain has (the stance feet's distance from the surface
        under them, inf over a gap; the smallest clearance of a foot in the air)."""
        from .model.feet import foot_radius

        r, T = self.robot, self.terrain
        swept = T.inflated(foot_radius(r))  # a foot sphere's centre against the boxes widened by its radius

        def gaps(P, contact):  # P (n, nfeet, 3)
            h = T.height(P[..., 0], P[..., 1])
            hs = swept.height(P[..., 0], P[..., 1])
            below = np.where(np.isfinite(hs), hs - P[..., 2], -np.inf)
            on = np.abs(P[..., 2] - h)[contact]
            air = (P[..., 2] - np.where(np.isfinite(hs), hs, 0.0))[~contact]
            return float(below.max()), (float(on.max()) if on.size else 0.0), (float(air.min()) if air.size else np.inf)

        pk, on_k, _ = gaps(P_knots, self.contact)
        pd, on_d, air_d = gaps(P_dense, contact_dense)
        return pk, pd, {"foot_on_surface_error_max_m": max(on_k, on_d), "swing_clearance_min_m": air_d}

    def body_clearance(self, Q) -> dict[str, float]:
        """Each body part's smallest clearance above the true terrain at the samples ``Q`` (m; negative: the part
        cuts into it), of the parts of :func:`pdircol.model.collision.body_parts` (legs, trunk) against the sharp
        terrain (:meth:`pdircol.model.collision.BodyKinematics.clearance`)."""
        from .model.collision import BodyKinematics, body_parts

        kin = BodyKinematics(self.robot, body_parts(self.robot))
        clear = kin.clearance(kin.evaluate(Q, False)[0], self.terrain)
        return {p.name: float(c) for p, c in zip(kin.parts, clear, strict=True)}

    def _stance_id(self, k, j):
        """Index of the stance interval of foot ``j`` that knot ``k`` is in (changes after each flight)."""
        n, prev = 0, True
        for p in range(self.phase[k] + 1):
            on = self.contacts[p][j]
            if on and not prev:
                n += 1
            prev = on
        return n

    # files ------------------------------------------------------------------------------------------
    def save(self, directory, dense: dict | None = None, robot_spec: str | None = None, mesh=None,
             save_id: str | None = None) -> dict:  # fmt: skip
        """Write ``trajectory.npz`` and ``trajectory.csv`` into ``directory`` (:func:`pdircol.rundir.write_plan`);
        returns the dense samples."""
        dense = self.sample() if dense is None else dense
        knots = {"t": self.t, "q": self.q, "v": self.v, "tau": self.tau, "contact": self.contact, "phase": self.phase}
        rundir.write_plan(directory, self.robot, knots, dense, robot_spec or self.robot.name, mesh, self.terrain,
                          save_id)
        return dense
