"""Postures from foot positions: inverse kinematics of the feet (damped Gauss-Newton on Pinocchio's frame
Jacobians) and the torques of a motion ``S^T tau + Jc^T f = M a + h`` (least squares). Used for the standing crouch of a
model (:mod:`pdircol.model.robot`) and the initial guess (:mod:`pdircol.ocp.guess`)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .coordinates import to_pinocchio
from .projected import constraint_jacobian

IK_ITERATIONS = 30
IK_DAMPING = 1e-6
IK_POSTURE_WEIGHT = 1e-3


def inverse_kinematics(robot, base_s: np.ndarray, targets: np.ndarray, q_joints0: np.ndarray) -> np.ndarray:
    """Joint angles putting the feet at ``targets (nfeet, 3)`` for a fixed base pose (damped least squares)."""
    q = to_pinocchio(np.concatenate([base_s, q_joints0]))
    nu = robot.nu
    for _ in range(IK_ITERATIONS):
        err = (targets - robot.foot_positions(q)).ravel()
        if np.max(np.abs(err)) < 1e-6:
            break
        J = constraint_jacobian(robot, q, [True] * robot.nfeet)[:, 6:]
        post = IK_POSTURE_WEIGHT * (robot.q_stand[7:] - q[7:])
        H = J.T @ J + (IK_DAMPING + IK_POSTURE_WEIGHT) * np.eye(nu)
        dq = np.linalg.solve(H, J.T @ err + IK_POSTURE_WEIGHT * post)
        q[7:] = np.clip(q[7:] + dq, robot.q_lower, robot.q_upper)
    return q[7:]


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
