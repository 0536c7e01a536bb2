"""Fast phase dynamics with analytical derivatives, for the NLP.

For one contact set, ``f(x, u) = [K(s) v, qdd(s, v, tau)]`` (paper eq. 1, 13, 15-16) in optimizer coordinates
``x = [s, v]`` (see :mod:`pdircol.coordinates`). ``qdd`` and the contact forces ``lambda`` (eq. 24) are the
unique constraint-consistent acceleration and forces of the stance set: the projected dynamics eq. 13 and
the KKT system of Pinocchio's ``constraintDynamics`` give the same answer on the constraint manifold
(:mod:`pdircol.projected` is the explicit reference, and the tests compare the two to 1e-9). Pinocchio's
version comes with analytical derivatives (``computeConstraintDynamicsDerivatives``) at about 45 us per call for
HyQ, which is what makes the NLP fast; the impact map eq. 22 likewise uses ``impulseDynamics`` and
``computeImpulseDynamicsDerivatives``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .coordinates import base_rates, to_pinocchio
from .robot import Robot


@dataclass
class DynamicsBatch:
    """``f`` and its derivatives at ``n`` points (shapes with ``nx = 2 nv``, ``k`` = stance constraints)."""

    f: np.ndarray  # (n, nx)
    lam: np.ndarray  # (n, k)  world-aligned contact forces, 3 per stance foot
    A: np.ndarray | None = None  # (n, nx, nx)  df/dx
    B: np.ndarray | None = None  # (n, nx, nu)  df/du
    Lx: np.ndarray | None = None  # (n, k, nx)  dlambda/dx
    Lu: np.ndarray | None = None  # (n, k, nu)  dlambda/du


class PhaseDynamics:
    """State derivative of one contact mode (one phase of the hybrid system)."""

    def __init__(self, robot: Robot, mask):
        self.robot = robot
        self.mask = tuple(bool(b) for b in mask)
        self.cs = robot.contact_set(self.mask)
        self.k = self.cs.k
        self.tau_full = np.zeros(robot.nv)

    def _point(self, q, v, tau, derivatives):
        r, cs = self.robot, self.cs
        self.tau_full[6:] = tau
        if self.k == 0:
            a = pin.aba(r.model, cs.data, q, v, self.tau_full)
            if not derivatives:
                return a.copy(), np.zeros(0), None
            pin.computeABADerivatives(r.model, cs.data, q, v, self.tau_full)
            minv = cs.data.Minv
            minv = np.triu(minv) + np.triu(minv, 1).T
            return a.copy(), np.zeros(0), (cs.data.ddq_dq, cs.data.ddq_dv, minv, None, None, None)
        a = pin.constraintDynamics(r.model, cs.data, q, v, self.tau_full, cs.models, cs.datas, r.prox)
        lam = cs.data.lambda_c.copy()
        if not derivatives:
            return a.copy(), lam, None
        der = pin.computeConstraintDynamicsDerivatives(r.model, cs.data, cs.models, cs.datas, r.prox)
        return a.copy(), lam, der

    def evaluate(self, S: np.ndarray, V: np.ndarray, U: np.ndarray, derivatives: bool = True) -> DynamicsBatch:
        """``S, V (n, nv)``, ``U (n, nu)`` -> :class:`DynamicsBatch`."""
        n, nv = S.shape
        nu = nv - 6
        rate, d_rate, K, Kinv = base_rates(S[:, 3:6], V[:, :6])
        f = np.empty((n, 2 * nv))
        f[:, :6] = rate
        f[:, 6:nv] = V[:, 6:]
        lam = np.empty((n, self.k))
        if derivatives:
            A = np.zeros((n, 2 * nv, 2 * nv))
            B = np.zeros((n, 2 * nv, nu))
            Lx = np.zeros((n, self.k, 2 * nv))
            Lu = np.zeros((n, self.k, nu))
            A[:, :6, 3:6] = d_rate
            A[:, :6, nv : nv + 6] = K
            A[:, 6:nv, nv + 6 :] = np.eye(nu)
        for i in range(n):
            q = to_pinocchio(S[i])
            a, lam[i], der = self._point(q, V[i], U[i], derivatives)
            f[i, nv:] = a
            if derivatives:
                da_dq, da_dv, da_dtau = der[0], der[1], der[2]
                # Pinocchio differentiates w.r.t. its tangent space; d tangent / d s = diag(Kinv, I).
                A[i, nv:, :6] = da_dq[:, :6] @ Kinv[i]
                A[i, nv:, 6:nv] = da_dq[:, 6:]
                A[i, nv:, nv:] = da_dv
                B[i, nv:] = da_dtau[:, 6:]
                if self.k:
                    dl_dq, dl_dv, dl_dtau = der[3], der[4], der[5]
                    Lx[i, :, :6] = dl_dq[:, :6] @ Kinv[i]
                    Lx[i, :, 6:nv] = dl_dq[:, 6:]
                    Lx[i, :, nv:] = dl_dv
                    Lu[i] = dl_dtau[:, 6:]
        if not derivatives:
            return DynamicsBatch(f, lam)
        return DynamicsBatch(f, lam, A, B, Lx, Lu)


class ImpactMap:
    """Post-impact velocity ``v+ = Phi(q, v-)`` of the projected impact dynamics (eq. 20/22)."""

    def __init__(self, robot: Robot, mask):
        self.robot = robot
        self.cs = robot.contact_set(mask)

    def evaluate(self, s: np.ndarray, v_minus: np.ndarray, derivatives: bool = True):
        """Returns ``v+`` and, with derivatives, ``dv+/ds`` and ``dv+/dv-``."""
        r, cs = self.robot, self.cs
        q = to_pinocchio(s)
        vp = pin.impulseDynamics(r.model, cs.data, q, v_minus, cs.models, cs.datas, 0.0, r.prox).copy()
        if not derivatives:
            return vp, None, None
        pin.computeImpulseDynamicsDerivatives(r.model, cs.data, cs.models, cs.datas, 0.0, r.prox)
        _, _, _, Kinv = base_rates(s[None, 3:6], np.zeros((1, 6)))
        dq = cs.data.ddq_dq
        d_ds = np.empty_like(dq)
        d_ds[:, :6] = dq[:, :6] @ Kinv[0]
        d_ds[:, 6:] = dq[:, 6:]
        # Pinocchio stores d(v+ - v-)/dv- in data.ddq_dv (checked against finite differences in the tests).
        d_dv = cs.data.ddq_dv + np.eye(r.nv)
        return vp, d_ds, d_dv


def _skew(x):
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


class FootKinematics:
    """Positions and velocities of all contact frames, with derivatives in optimizer coordinates."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.data = robot.model.createData()

    def evaluate(self, S: np.ndarray, V: np.ndarray, derivatives: bool = True):
        """``S, V (n, nv)`` -> positions ``p (n, nfeet, 3)`` and world-aligned velocities ``vel``; with
        derivatives also ``dp/ds``, ``dvel/ds`` and ``dvel/dv`` (each ``(n, nfeet, 3, nv)``)."""
        r, d, m = self.robot, self.data, self.robot.model
        n, nf, nv = S.shape[0], r.nfeet, r.nv
        p = np.empty((n, nf, 3))
        vel = np.empty((n, nf, 3))
        if derivatives:
            P_s, W_s, W_v = (np.empty((n, nf, 3, nv)) for _ in range(3))
            _, _, _, Kinv = base_rates(S[:, 3:6], np.zeros((n, 6)))
        zero = np.zeros(nv)
        for i in range(n):
            q = to_pinocchio(S[i])
            if derivatives:
                pin.computeForwardKinematicsDerivatives(m, d, q, V[i], zero)
            else:
                pin.forwardKinematics(m, d, q, V[i])
            pin.updateFramePlacements(m, d)
            for j, fid in enumerate(r.foot_ids):
                p[i, j] = d.oMf[fid].translation
                vel[i, j] = pin.getFrameVelocity(m, d, fid, pin.LOCAL_WORLD_ALIGNED).linear
                if derivatives:
                    # getFrameVelocityDerivatives(LOCAL_WORLD_ALIGNED) differentiates the spatial velocity,
                    # not the world velocity of the point; rotate the LOCAL derivative instead:
                    # d(R v_l)/dq = R dv_l/dq - [R v_l]x J_angular (checked by finite differences in the tests).
                    dvl_dq, dvl_dv = pin.getFrameVelocityDerivatives(m, d, fid, pin.LOCAL)
                    Rf = d.oMf[fid].rotation
                    Jw = pin.getFrameJacobian(m, d, fid, pin.LOCAL_WORLD_ALIGNED)
                    dv_dq = Rf @ dvl_dq[:3] - _skew(vel[i, j]) @ Jw[3:]
                    Jf = Jw[:3]
                    for out, src in ((P_s, Jf), (W_s, dv_dq)):
                        out[i, j, :, :6] = src[:, :6] @ Kinv[i]
                        out[i, j, :, 6:] = src[:, 6:]
                    W_v[i, j] = Jf
        if not derivatives:
            return p, vel, None, None, None
        return p, vel, P_s, W_s, W_v
