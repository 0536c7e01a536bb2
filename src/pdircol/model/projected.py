"""Projected (constraint-consistent) dynamics of Aghili (2005), as used by Pardo et al. (RSS 2017).

Reference implementation of the paper's equations in plain numpy (numbers refer to the paper):

* (5)  ``M qdd + h = S^T tau + Jc^T lambda``              rigid-body dynamics with contact forces
* (8)  ``Jc qdd + Jdot_c qd = 0``                          constraints in acceleration form
* (10) ``P M qdd = P (S^T tau - h)``                       projected inverse dynamics
* (12) ``(I - P) qdd = C qd``, ``C = dP/dt``               constrained component of the acceleration
* (13) ``qdd = Mc^-1 (P S^T tau - P h + Cc qd)``           with ``Cc = M C``
* (14) ``Mc = M + P M - (P M)^T``                          constraint inertia matrix
* (19) ``M (v+ - v-) = Jc^T Lambda``                       impact impulse
* (22) ``Mc v+ = P M v-``                                  projected impact dynamics
* (24) ``lambda = R^-1 Sc Q^T (M qdd + h - S^T tau)``      contact forces (Righetti et al.)

Conventions: Pinocchio's (``q`` nq, ``v`` nv, base twist in the base frame); contacts are the stance feet of
``mask`` (one bool per entry of ``r.feet``, in that order), each giving the 3 linear rows of its
LOCAL_WORLD_ALIGNED frame Jacobian. Forces are world-aligned and act on the robot (``+z``: the ground pushes
up). These equations hold on the constraint manifold ``Jc qd = 0``; nothing here enforces it.

The NLP uses Pinocchio's ``constraintDynamics`` / ``impulseDynamics`` for speed; this module is the readable
reference (and gives the controller ``P`` and ``M``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

if TYPE_CHECKING:
    from .robot import Robot

RCOND = 1e-10
"""Singular values below ``RCOND * s_max`` count as zero (rank-deficient ``Jc``, e.g. coincident contacts)."""

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _stance_ids(r: Robot, mask) -> list[int]:
    mask = tuple(bool(b) for b in mask)
    if len(mask) != r.nfeet:
        raise ValueError(f"contact mask {mask} has {len(mask)} entries, the robot has {r.nfeet} feet")
    return [fid for fid, on in zip(r.foot_ids, mask, strict=True) if on]


def selection_matrix(r: Robot) -> np.ndarray:
    """Joint selection ``S = [0_{nu x 6}  I_nu]`` of eq. 5."""
    return np.hstack([np.zeros((r.nu, 6)), np.eye(r.nu)])


def constraint_jacobian(r: Robot, q: np.ndarray, mask) -> np.ndarray:
    """``Jc`` of eq. 7, shape (3k, nv): stacked linear world-aligned Jacobians of the stance feet."""
    ids = _stance_ids(r, mask)
    pin.computeJointJacobians(r.model, r.data, q)
    pin.updateFramePlacements(r.model, r.data)
    rows = [pin.getFrameJacobian(r.model, r.data, f, _LWA)[:3] for f in ids]
    return np.vstack(rows) if rows else np.zeros((0, r.nv))


def constraint_jacobian_rate(r: Robot, q: np.ndarray, v: np.ndarray, mask) -> np.ndarray:
    """``Jdot_c = dJc/dt`` along velocity ``v``, shape (3k, nv) (Pinocchio's Jacobian time variation).

    For LOCAL_WORLD_ALIGNED frames Pinocchio's ``dJ`` is the true time derivative of the world-aligned
    Jacobian, so its linear rows satisfy ``Jdot_c v = ``:func:`constraint_drift` for any ``v`` (no
    ``w x v_point`` correction: that term separates the *spatial* from the classical acceleration).
    """
    ids = _stance_ids(r, mask)
    pin.computeJointJacobiansTimeVariation(r.model, r.data, q, v)
    pin.updateFramePlacements(r.model, r.data)
    rows = [pin.getFrameJacobianTimeVariation(r.model, r.data, f, _LWA)[:3] for f in ids]
    return np.vstack(rows) if rows else np.zeros((0, r.nv))


def eta(r: Robot, q: np.ndarray, v: np.ndarray, qdd: np.ndarray, mask) -> float:
    """The acceleration-constraint violation ``max |Jc qdd + Jdot_c qd|`` of the stance feet (paper Fig. 7);
    0 without stance feet."""
    if not any(mask):
        return 0.0
    return float(np.max(np.abs(constraint_jacobian(r, q, mask) @ qdd + constraint_drift(r, q, v, mask))))


def constraint_drift(r: Robot, q: np.ndarray, v: np.ndarray, mask) -> np.ndarray:
    """``Jdot_c qd`` of eq. 8, shape (3k,): classical acceleration of the stance feet at ``qdd = 0``."""
    ids = _stance_ids(r, mask)
    pin.forwardKinematics(r.model, r.data, q, v, np.zeros(r.nv))
    pin.updateFramePlacements(r.model, r.data)
    acc = [pin.getFrameClassicalAcceleration(r.model, r.data, f, _LWA).linear for f in ids]
    return np.concatenate(acc) if acc else np.zeros(0)


def _svd_pinv(J: np.ndarray, rcond: float) -> tuple[np.ndarray, np.ndarray]:
    """``(pinv(J), V1)`` from a thin SVD, ``V1`` an orthonormal basis of the row space of ``J``."""
    if J.shape[0] == 0:
        return np.zeros((J.shape[1], 0)), np.zeros((J.shape[1], 0))
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    rank = int(np.sum(s > rcond * s[0])) if s.size and s[0] > 0 else 0
    U1, s1, V1 = U[:, :rank], s[:rank], Vt[:rank].T
    return (V1 / s1) @ U1.T, V1


def projector(Jc: np.ndarray, rcond: float = RCOND) -> np.ndarray:
    """Orthogonal projector onto ``N(Jc)`` (Sec. III.C): ``P = I - pinv(Jc) Jc = I - V1 V1^T``.

    Computed from the SVD so it stays exact when ``Jc`` is rank-deficient: ``P = P^T = P^2``, ``Jc P = 0``,
    ``rank P = nv - rank Jc``. An empty ``Jc`` (flight) gives the identity.
    """
    _, V1 = _svd_pinv(Jc, rcond)
    return np.eye(Jc.shape[1]) - V1 @ V1.T


def projector_rate(Jc: np.ndarray, Jdot: np.ndarray, rcond: float = RCOND) -> np.ndarray:
    """``C = dP/dt`` of eq. 12, from ``Jc`` and ``Jdot = dJc/dt`` (:func:`constraint_jacobian_rate`).

    ``dP/dt = -(d pinv(J)/dt J + pinv(J) Jdot)``; inserting the derivative of the pseudo-inverse
    (Golub & Pereyra 1973, valid while ``rank J`` is constant)
    ``d J+ = -J+ dJ J+ + J+ J+^T dJ^T (I - J J+) + (I - J+ J) dJ^T J+^T J+`` this simplifies to the symmetric
    ``C = -(J+ Jdot P + P Jdot^T J+^T)``. On the manifold (``P qd = qd``, so ``J+^T qd = 0``)
    ``C qd = -J+ Jdot qd``: eq. 12 makes ``(I - P) qdd`` the minimum-norm solution of eq. 8.
    """
    Jp, V1 = _svd_pinv(Jc, rcond)
    P = np.eye(Jc.shape[1]) - V1 @ V1.T
    A = Jp @ Jdot @ P
    return -(A + A.T)


@dataclass
class ProjectedTerms:
    """Terms of the projected dynamics (eqs. 5, 13, 14) at one state and contact mode."""

    M: np.ndarray  # (nv, nv) joint-space inertia
    h: np.ndarray  # (nv,)  Coriolis, centrifugal and gravity forces, rnea(q, v, 0)
    S: np.ndarray  # (nu, nv) selection matrix
    Jc: np.ndarray  # (3k, nv) constraint Jacobian
    P: np.ndarray  # (nv, nv) projector onto N(Jc)
    C: np.ndarray  # (nv, nv) dP/dt
    Mc: np.ndarray  # (nv, nv) constraint inertia matrix, eq. 14
    Cc: np.ndarray  # (nv, nv) M C
    qdd: np.ndarray  # (nv,) constraint-consistent acceleration, eq. 13


def mass_matrix(r: Robot, q: np.ndarray) -> np.ndarray:
    """``M(q)`` from ``pin.crba`` (which fills the upper triangle), symmetrised."""
    return symmetric_from_upper(pin.crba(r.model, r.data, q))


def symmetric_from_upper(M: np.ndarray) -> np.ndarray:
    """The symmetric matrix with ``M``'s upper triangle (Pinocchio's ``crba`` and ABA's ``Minv`` fill only that
    one): a copy with the lower triangle written from the upper, the values bit for bit those of ``triu(M) +
    triu(M, 1).T`` (HyQ's 18 x 18, once per flight point of the NLP's Jacobian: 12 us against 46 us)."""
    lower, upper = _lower_triangle(M.shape[0])
    out = M.copy()
    out[lower] = M[upper]
    return out


@functools.cache
def _lower_triangle(n: int) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """The strictly lower triangle's indices of an ``n x n`` matrix and the mirrored upper ones."""
    i, j = np.tril_indices(n, -1)
    return (i, j), (j, i)


def constraint_inertia(M: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``Mc = M + P M - (P M)^T`` (eq. 14); invertible for any projector ``P`` (Aghili 2005)."""
    PM = P @ M
    return M + PM - PM.T


def projected_dynamics(
    r: Robot, q: np.ndarray, v: np.ndarray, tau: np.ndarray, mask, rcond: float = RCOND
) -> ProjectedTerms:
    """Constraint-consistent forward dynamics, eq. 13: ``qdd = Mc^-1 (P S^T tau - P h + Cc qd)``.

    Valid on the constraint manifold ``Jc v = 0``; there ``Jc qdd + Jdot_c v = 0`` (eq. 8) holds exactly.
    """
    M = mass_matrix(r, q)
    h = pin.rnea(r.model, r.data, q, v, np.zeros(r.nv))
    S = selection_matrix(r)
    Jc = constraint_jacobian(r, q, mask)
    P = projector(Jc, rcond)
    C = projector_rate(Jc, constraint_jacobian_rate(r, q, v, mask), rcond)
    Mc = constraint_inertia(M, P)
    Cc = M @ C
    qdd = projected_acceleration(M, h, S, tau, P, C, v)
    return ProjectedTerms(M=M, h=h, S=S, Jc=Jc, P=P, C=C, Mc=Mc, Cc=Cc, qdd=qdd)


def projected_acceleration(
    M: np.ndarray, h: np.ndarray, S: np.ndarray, tau: np.ndarray, P: np.ndarray, C: np.ndarray, v: np.ndarray
) -> np.ndarray:
    """Eq. 13 from its terms: ``qdd = Mc^-1 (P S^T tau - P h + M C v)``, ``Mc`` from eq. 14.

    Derivation: ``Mc qdd = P M qdd + M (I - P) qdd``; the first part is eq. 10, the second ``M`` times eq. 12.
    """
    return np.linalg.solve(constraint_inertia(M, P), P @ (S.T @ tau - h) + M @ (C @ v))


def forces_from_residual(Jc: np.ndarray, b: np.ndarray, rcond: float = RCOND) -> np.ndarray:
    """Solve ``Jc^T lambda = b`` as in eq. 24: QR of ``Jc^T = Q [R; 0]``, ``lambda = R^-1 Sc Q^T b``.

    If ``Jc`` is rank-deficient (``|R_ii| <= rcond max|R_jj|``) the forces are not unique; then the
    minimum-norm least-squares solution is returned (``pinv(Jc^T) b``, via SVD). Returns shape (3k,).
    """
    k = Jc.shape[0]
    if k == 0:
        return np.zeros(0)
    Q, R = np.linalg.qr(Jc.T, mode="reduced")  # Q (nv, k) = the first k columns of Q, i.e. Q Sc^T
    d = np.abs(np.diag(R))
    if d.min() <= rcond * d.max():
        Jp, _ = _svd_pinv(Jc, rcond)
        return Jp.T @ b
    return np.linalg.solve(R, Q.T @ b)  # R is upper triangular; a generic solve keeps this numpy-only


def contact_forces(
    r: Robot, q: np.ndarray, v: np.ndarray, tau: np.ndarray, qdd: np.ndarray, mask, rcond: float = RCOND
) -> np.ndarray:
    """Contact forces of eq. 24, shape (k, 3), world-aligned, acting on the robot.

    ``lambda = R^-1 Sc Q^T (M qdd + h - S^T tau)`` so that ``M qdd + h = S^T tau + Jc^T lambda`` (eq. 5, 9);
    rank-deficient ``Jc``: minimum-norm forces (see :func:`forces_from_residual`).
    """
    M = mass_matrix(r, q)
    h = pin.rnea(r.model, r.data, q, v, np.zeros(r.nv))
    Jc = constraint_jacobian(r, q, mask)
    b = M @ qdd + h - selection_matrix(r).T @ tau
    return forces_from_residual(Jc, b, rcond).reshape(-1, 3)


def impact_map(r: Robot, q: np.ndarray, v_minus: np.ndarray, mask, rcond: float = RCOND) -> np.ndarray:
    """Post-impact velocity, eq. 22: solve ``Mc v+ = P M v-`` with ``P``, ``Mc`` of the *new* contact set.

    Perfectly inelastic impact; ``Jc v+ = 0`` and ``P M (v+ - v-) = 0`` (eq. 21).
    """
    M = mass_matrix(r, q)
    P = projector(constraint_jacobian(r, q, mask), rcond)
    return np.linalg.solve(constraint_inertia(M, P), P @ M @ v_minus)


def impact_impulse(
    r: Robot, q: np.ndarray, v_minus: np.ndarray, v_plus: np.ndarray, mask, rcond: float = RCOND
) -> np.ndarray:
    """Contact impulses ``Lambda`` of eq. 19, shape (k, 3): least squares of ``Jc^T Lambda = M (v+ - v-)``.

    Same solver (and minimum-norm choice for a rank-deficient ``Jc``) as :func:`contact_forces`.
    """
    M = mass_matrix(r, q)
    Jc = constraint_jacobian(r, q, mask)
    return forces_from_residual(Jc, M @ (v_plus - v_minus), rcond).reshape(-1, 3)
