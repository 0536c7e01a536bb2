"""Fast phase dynamics with analytical derivatives, for the NLP.

For one contact set, ``f(x, u) = [K(s) v, qdd(s, v, tau)]`` (paper eq. 1, 13, 15-16) in optimizer coordinates
``x = [s, v]`` (see :mod:`pdircol.model.coordinates`). ``qdd`` and the contact forces ``lambda`` (eq. 24) are the
unique constraint-consistent acceleration and forces of the stance set: the projected dynamics eq. 13 and
the KKT system of Pinocchio's ``constraintDynamics`` give the same answer on the constraint manifold
(:mod:`pdircol.model.projected` is the explicit reference, and the tests compare the two to 1e-9). Pinocchio's
version comes with analytical derivatives (``computeConstraintDynamicsDerivatives``) at about 25 us per call for
HyQ, which is what makes the NLP fast; the impact map eq. 22 likewise uses ``impulseDynamics`` and
``computeImpulseDynamicsDerivatives``.

The Python side is batched: per point only the Pinocchio calls and copies of their results; the change of
coordinates (quaternions, ``Kinv``) is applied to all points at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .coordinates import base_rates, to_pinocchio_batch
from .projected import symmetric_from_upper
from .robot import Robot


@dataclass
class DynamicsBatch:
    """``f`` and its derivatives at ``n`` points (shapes with ``nx = 2 nv``, ``k`` = stance constraints).

    With derivatives, ``F = [A B]`` and ``L = [Lx Lu]`` hold them side by side (``A``, ``B``, ``Lx``, ``Lu`` are
    views of these).
    """

    f: np.ndarray  # (n, nx)
    lam: np.ndarray  # (n, k)  world-aligned contact forces, 3 per stance foot
    A: np.ndarray | None = None  # (n, nx, nx)  df/dx
    B: np.ndarray | None = None  # (n, nx, nu)  df/du
    Lx: np.ndarray | None = None  # (n, k, nx)  dlambda/dx
    Lu: np.ndarray | None = None  # (n, k, nu)  dlambda/du
    F: np.ndarray | None = None  # (n, nx, nx + nu)  [A B]
    L: np.ndarray | None = None  # (n, k, nx + nu)  [Lx Lu]


class PhaseDynamics:
    """State derivative of one contact mode (one phase of the hybrid system)."""

    def __init__(self, robot: Robot, mask):
        self.robot = robot
        self.mask = tuple(bool(b) for b in mask)
        self.cs = robot.contact_set(self.mask)
        self.k = self.cs.k

    def evaluate(self, S: np.ndarray, V: np.ndarray, U: np.ndarray, derivatives: bool = True, base=None, q=None,
                 F=None, L=None) -> DynamicsBatch:  # fmt: skip
        """``S, V (n, nv)``, ``U (n, nu)`` -> :class:`DynamicsBatch`.

        If the caller has them already: ``base = base_rates(S[:, 3:6], V[:, :6])``, ``q = to_pinocchio_batch(S)``.
        ``F (n, nx, nx + nu)``, ``L (n, k, nx + nu)``: optional arrays for the derivatives (e.g. views of larger
        ones).
        """
        n, nv = S.shape
        r, cs, k = self.robot, self.cs, self.k
        base = base_rates(S[:, 3:6], V[:, :6]) if base is None else base
        Q = to_pinocchio_batch(S) if q is None else q
        tau = np.zeros((n, nv))
        tau[:, 6:] = U
        f = np.empty((n, 2 * nv))
        f[:, :6] = base[0]
        f[:, 6:nv] = V[:, 6:]
        acc = f[:, nv:]
        lam = np.empty((n, k))
        batch = DynamicsBatch(f, lam)
        if derivatives:
            self._allocate_derivatives(batch, base, F, L)
        # One Pinocchio workspace for all points. Per-point workspaces, to differentiate later without repeating
        # the forward dynamics, were measured no faster: the ~12 us a point saved are lost to cache misses on the
        # ~0.5 MB of Pinocchio data per point.
        data, datas = cs.data, cs.datas
        for i in range(n):
            if k:
                acc[i] = pin.constraintDynamics(r.model, data, Q[i], V[i], tau[i], cs.models, datas, r.prox)
                lam[i] = data.lambda_c
            else:
                acc[i] = pin.aba(r.model, data, Q[i], V[i], tau[i])
            if derivatives:
                self._point_derivatives(batch, i, Q[i], V[i], tau[i])
        if derivatives:
            # Pinocchio differentiates w.r.t. its tangent space; d tangent / d s = diag(Kinv, I).
            Kinv = base[3]
            batch.F[:, nv:, :6] = batch.F[:, nv:, :6] @ Kinv
            if k:
                batch.L[:, :, :6] = batch.L[:, :, :6] @ Kinv
        return batch

    def _allocate_derivatives(self, batch, base, F=None, L=None):
        """Derivative arrays with the rows that do not need Pinocchio: d(K v)/ds, K, d qdot_j / d v_j (the
        acceleration and force rows are all overwritten per point)."""
        n, nx = batch.f.shape
        nv, nu = nx // 2, nx // 2 - 6
        _, d_rate, K, _ = base
        F = np.empty((n, nx, nx + nu)) if F is None else F
        L = np.empty((n, self.k, nx + nu)) if L is None else L
        F[:, :nv] = 0.0
        F[:, :6, 3:6] = d_rate
        F[:, :6, nv : nv + 6] = K
        F[:, 6:nv, nv + 6 : nx] = np.eye(nu)
        batch.F, batch.L = F, L
        batch.A, batch.B = F[:, :, :nx], F[:, :, nx:]
        batch.Lx, batch.Lu = L[:, :, :nx], L[:, :, nx:]

    def _point_derivatives(self, batch, i, q, v, tau):
        """Pinocchio's derivatives at point ``i`` (just evaluated), in its tangent coordinates."""
        r, cs = self.robot, self.cs
        nv, nx = r.nv, 2 * r.nv
        Fi = batch.F[i, nv:]  # rows of the acceleration
        if self.k:
            der = pin.computeConstraintDynamicsDerivatives(r.model, cs.data, cs.models, cs.datas, r.prox)
            Fi[:, :nv], Fi[:, nv:nx], Fi[:, nx:] = der[0], der[1], der[2][:, 6:]
            Li = batch.L[i]
            Li[:, :nv], Li[:, nv:nx], Li[:, nx:] = der[3], der[4], der[5][:, 6:]
        else:
            data = cs.data
            pin.computeABADerivatives(r.model, data, q, v, tau)
            Fi[:, :nv], Fi[:, nv:nx] = data.ddq_dq, data.ddq_dv
            Fi[:, nx:] = symmetric_from_upper(data.Minv)[:, 6:]


class ImpactMap:
    """Post-impact velocity ``v+ = Phi(q, v-)`` of the projected impact dynamics (eq. 20/22)."""

    def __init__(self, robot: Robot, mask):
        self.robot = robot
        self.cs = robot.contact_set(mask)

    def evaluate(self, s: np.ndarray, v_minus: np.ndarray, derivatives: bool = True, Kinv=None, q=None):
        """Returns ``(v+, dv+/ds, dv+/dv-, Lambda, dLambda/ds, dLambda/dv-)``: the post-impact velocity and the
        contact impulses ``Lambda (3 k,)`` of eq. 19 (N s, world-aligned, the new contact set's feet in order), the
        derivatives None without ``derivatives``.

        If the caller has them already: the base's ``(6, 6)`` ``Kinv`` at ``s``
        (:func:`~pdircol.model.coordinates.base_rates`) and Pinocchio's configuration ``q``.
        """
        r, cs = self.robot, self.cs
        q = to_pinocchio_batch(s[None])[0] if q is None else q
        vp = pin.impulseDynamics(r.model, cs.data, q, v_minus, cs.models, cs.datas, 0.0, r.prox).copy()
        lam = cs.data.impulse_c.copy()
        if not derivatives:
            return vp, None, None, lam, None, None
        d_dq, d_dv = impulse_derivatives(r, cs)
        if Kinv is None:
            Kinv = base_rates(s[None, 3:6])[3][0]
        d_ds, dlam_ds = (_base_to_optimizer(d, Kinv) for d in (d_dq, cs.data.dlambda_dq))
        return vp, d_ds, d_dv, lam, dlam_ds, cs.data.dlambda_dv.copy()


def impulse_derivatives(r: Robot, cs) -> tuple[np.ndarray, np.ndarray]:
    """``(dv+/dq, dv+/dv-)`` in Pinocchio's tangent space of the impact just evaluated by ``pin.impulseDynamics`` on
    the contact set ``cs`` (its ``data`` then also holds ``dlambda_dq``, ``dlambda_dv``)."""
    # computeImpulseDynamicsDerivatives adds to data.dvc_dq instead of overwriting it (pin 4.0.0): without the
    # reset, each call would add the previous calls' dv+/dq to its own (measured, see bench/eval_bench.py).
    cs.data.dvc_dq[:] = 0.0
    pin.computeImpulseDynamicsDerivatives(r.model, cs.data, cs.models, cs.datas, 0.0, r.prox)
    # Pinocchio stores d(v+ - v-)/dv- in data.ddq_dv (checked against finite differences in the tests).
    return cs.data.ddq_dq, cs.data.ddq_dv + np.eye(r.nv)


def _base_to_optimizer(D: np.ndarray, Kinv: np.ndarray) -> np.ndarray:
    """Derivatives w.r.t. Pinocchio's tangent ``(..., nv)`` -> w.r.t. ``s``: the base's columns times ``Kinv``
    (``(6, 6)``, or a stack broadcasting against ``D``'s leading axes)."""
    out = np.empty_like(D)
    out[..., :6] = D[..., :6] @ Kinv
    out[..., 6:] = D[..., 6:]
    return out


def _cross_columns(a, M):
    """``[a]x M`` for stacks: ``a (..., 3)``, ``M (..., 3, c)`` (the cross product of ``a`` with each column)."""
    a0, a1, a2 = (a[..., i, None] for i in range(3))
    out = np.empty_like(M)
    out[..., 0, :] = a1 * M[..., 2, :] - a2 * M[..., 1, :]
    out[..., 1, :] = a2 * M[..., 0, :] - a0 * M[..., 2, :]
    out[..., 2, :] = a0 * M[..., 1, :] - a1 * M[..., 0, :]
    return out


class FootKinematics:
    """Positions and velocities of all contact frames, with derivatives in optimizer coordinates."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.data = robot.model.createData()

    def evaluate(self, S: np.ndarray, V: np.ndarray, derivatives: bool = True, velocity_derivatives=None,
                 q=None, Kinv=None):  # fmt: skip
        """``S, V (n, nv)`` -> positions ``p (n, nfeet, 3)`` and world-aligned velocities ``vel``; with
        derivatives also ``dp/ds``, ``dvel/ds`` and ``dvel/dv`` (each ``(n, nfeet, 3, nv)``).

        ``velocity_derivatives``: optional bool ``(n, nfeet)``, where ``dvel/ds`` is needed (the costly part);
        elsewhere it is NaN. If the caller has them already: ``q = to_pinocchio_batch(S)`` and the base's
        ``Kinv (n, 6, 6)`` (:func:`~pdircol.model.coordinates.base_rates`).
        """
        r, d, m = self.robot, self.data, self.robot.model
        n, nf, nv = S.shape[0], r.nfeet, r.nv
        Q = to_pinocchio_batch(S) if q is None else q
        p = np.empty((n, nf, 3))
        lwa = pin.LOCAL_WORLD_ALIGNED
        if not derivatives:
            vel = np.empty((n, nf, 3))
            for i in range(n):
                pin.forwardKinematics(m, d, Q[i], V[i])
                pin.updateFramePlacements(m, d)
                for j, fid in enumerate(r.foot_ids):
                    p[i, j] = d.oMf[fid].translation
                    vel[i, j] = pin.getFrameVelocity(m, d, fid, lwa).linear
            return p, vel, None, None, None
        need = np.ones((n, nf), dtype=bool) if velocity_derivatives is None else velocity_derivatives
        J = np.empty((n, nf, 6, nv))  # LOCAL_WORLD_ALIGNED frame Jacobians
        Rf = np.zeros((n, nf, 3, 3))  # frame rotations (where needed)
        dvl_dq = np.full((n, nf, 3, nv), np.nan)  # d (LOCAL linear velocity) / dq
        zero = np.zeros(nv)
        for i in range(n):
            pin.computeForwardKinematicsDerivatives(m, d, Q[i], V[i], zero)
            pin.updateFramePlacements(m, d)
            for j, fid in enumerate(r.foot_ids):
                oMf = d.oMf[fid]
                p[i, j] = oMf.translation
                J[i, j] = pin.getFrameJacobian(m, d, fid, lwa)
                if need[i, j]:
                    Rf[i, j] = oMf.rotation
                    dvl_dq[i, j] = pin.getFrameVelocityDerivatives(m, d, fid, pin.LOCAL)[0][:3]
        # getFrameVelocityDerivatives(LOCAL_WORLD_ALIGNED) differentiates the spatial velocity, not the world
        # velocity of the point; rotate the LOCAL derivative instead:
        # d(R v_l)/dq = R dv_l/dq - [R v_l]x J_angular (checked by finite differences in the tests).
        Jf = J[:, :, :3]
        vel = np.einsum("nfic,nc->nfi", Jf, V)  # = getFrameVelocity(LOCAL_WORLD_ALIGNED).linear
        dv_dq = Rf @ dvl_dq - _cross_columns(vel, J[:, :, 3:])
        Kinv = base_rates(S[:, 3:6])[3] if Kinv is None else Kinv
        P_s, W_s = (_base_to_optimizer(src, Kinv[:, None]) for src in (Jf, dv_dq))
        return p, vel, P_s, W_s, Jf

