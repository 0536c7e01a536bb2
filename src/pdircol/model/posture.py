"""Postures from foot positions: inverse kinematics of the feet (damped Gauss-Newton on Pinocchio's frame
Jacobians) and the torques of a motion ``S^T tau + Jc^T f = M a + h`` (least squares). Used for the standing crouch of a
model (:mod:`pdircol.model.robot`) and the initial guess (:mod:`pdircol.ocp.guess`)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .coordinates import from_pinocchio, to_pinocchio
from .projected import constraint_jacobian

IK_ITERATIONS = 30
IK_DAMPING = 1e-6
IK_POSTURE_WEIGHT = 1e-3
BASE_WEIGHT = 1e-4  # (1/m^2, 1/rad^2 against the feet's 1/m^2) how firmly reaching_base holds the base


def inverse_kinematics(robot, base_s: np.ndarray, targets: np.ndarray, q_joints0: np.ndarray) -> np.ndarray:
    """Joint angles putting the feet at ``targets (nfeet, 3)`` for a fixed base pose (damped least squares)."""
    q = to_pinocchio(np.concatenate([base_s, q_joints0]))
    nu = robot.nu
    for _ in range(IK_ITERATIONS):
        err = (targets - robot.foot_positions(q)).ravel()
        if np.max(np.abs(err)) < 1e-6:
            break
        J = constraint_jacobian(robot, q, [True] * robot.nfeet)[:, 6:]
        H = J.T @ J + (IK_DAMPING + IK_POSTURE_WEIGHT) * np.eye(nu)
        dq = np.linalg.solve(H, J.T @ err + _posture_pull(robot, q))
        q[7:] = np.clip(q[7:] + dq, robot.q_lower, robot.q_upper)
    return q[7:]


def _posture_pull(robot, q: np.ndarray) -> np.ndarray:
    """The posture term's share of a damped least-squares step: towards the standing joints."""
    return IK_POSTURE_WEIGHT * (IK_POSTURE_WEIGHT * (robot.q_stand[7:] - q[7:]))


def reaching_base(robot, base_s: np.ndarray, targets: np.ndarray, q_joints0: np.ndarray, feet=None,
                  base_weight: float = BASE_WEIGHT) -> tuple[np.ndarray, np.ndarray]:
    """``(base_s, joints)`` putting the ``feet`` (a mask, default all) at their ``targets (nfeet, 3)`` with the base
    free to move too, held near ``base_s`` (damped least squares: ``|targets - feet|^2 + base_weight |base -
    base_s|^2`` on the tangent space plus the posture term of :func:`inverse_kinematics`): the smallest move of the
    base that brings targets out of the legs' reach at a fixed base within it. The other feet follow their targets
    as far as they can from the moved base. The returned yaw is ``base_s``'s plus the move (not wrapped)."""
    feet = np.ones(robot.nfeet, dtype=bool) if feet is None else np.asarray(feet, dtype=bool)
    q_ref = to_pinocchio(np.concatenate([base_s, q_joints0]))
    q = q_ref.copy()
    nu = robot.nu
    W = np.diag(np.r_[np.full(6, base_weight), np.full(nu, IK_DAMPING + IK_POSTURE_WEIGHT)])
    for _ in range(IK_ITERATIONS):
        err = (targets - robot.foot_positions(q))[feet].ravel()
        if np.max(np.abs(err)) < 1e-6:
            break
        J = constraint_jacobian(robot, q, feet)
        pull = np.r_[base_weight * pin.difference(robot.model, q, q_ref)[:6], _posture_pull(robot, q)]
        dv = np.linalg.solve(J.T @ J + W, J.T @ err + pull)
        q = pin.integrate(robot.model, q, dv)
        q[7:] = np.clip(q[7:], robot.q_lower, robot.q_upper)
    s = from_pinocchio(q)
    s[5] = base_s[5] + np.angle(np.exp(1j * (s[5] - base_s[5])))  # the yaw next to the given one
    joints = s[6:] if feet.all() else inverse_kinematics(robot, s[:6], targets, s[6:])
    return s[:6], joints


def motion_torque(robot, q: np.ndarray, mask, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Least-squares ``tau`` with ``S^T tau + Jc^T f = M(q) a + h(q, v)`` (Pinocchio's RNEA) for the stance feet of
    ``mask`` and contact forces ``f`` (with ``v = a = 0`` the quasi-static balance against gravity)."""
    g = pin.rnea(robot.model, robot.data, q, v, a)
    if not any(mask):
        return g[6:].copy()
    Jc = constraint_jacobian(robot, q, mask)
    S_T = np.vstack([np.zeros((6, robot.nu)), np.eye(robot.nu)])
    A = np.hstack([S_T, Jc.T])
    x = np.linalg.lstsq(A, g, rcond=None)[0]
    return x[: robot.nu]
