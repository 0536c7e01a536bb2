"""Optimizer coordinates of the floating base (paper section III.D, eq. 15-16).

Inside the NLP the configuration is ``s = [p (3), rpy (3), joints]`` (world position, roll-pitch-yaw with
``R = Rz(y) Ry(p) Rx(r)``, Pinocchio's convention), so ``len(s) == nv``. Velocities stay Pinocchio's
``v = [v_base w_base joints]`` in the base frame. The configuration rate is ``ds/dt = K(s) v`` with
``K = diag(R, E_local^-1, I)`` (eq. 16) and ``K^-1`` maps a change of ``s`` to Pinocchio's tangent space.

The Euler-rate map and its derivative are small closed-form expressions, evaluated with numpy for many points
at a time (:func:`base_rates`; the tests check them against Pinocchio and finite differences).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def to_pinocchio(s: np.ndarray) -> np.ndarray:
    """``[p rpy joints]`` -> Pinocchio ``q = [p quat(xyzw) joints]``."""
    quat = pin.Quaternion(pin.rpy.rpyToMatrix(s[3:6])).coeffs()
    return np.concatenate([s[:3], quat, s[6:]])


def to_pinocchio_batch(S: np.ndarray) -> np.ndarray:
    """:func:`to_pinocchio` for ``S (n, nv)`` at once -> ``(n, nv + 1)``.

    The quaternion ``qz(yaw) qy(pitch) qx(roll)`` from half angles: the same rotation as :func:`to_pinocchio`
    to round-off (its sign may differ, which no Pinocchio algorithm sees).
    """
    h = 0.5 * S[:, 3:6]
    c, s = np.cos(h), np.sin(h)
    cr, cp, cy = c.T
    sr, sp, sy = s.T
    Q = np.empty((S.shape[0], S.shape[1] + 1))
    Q[:, :3] = S[:, :3]
    Q[:, 3] = sr * cp * cy - cr * sp * sy
    Q[:, 4] = cr * sp * cy + sr * cp * sy
    Q[:, 5] = cr * cp * sy - sr * sp * cy
    Q[:, 6] = cr * cp * cy + sr * sp * sy
    Q[:, 7:] = S[:, 6:]
    return Q


def base_rotation(q: np.ndarray) -> np.ndarray:
    """The base orientation ``R`` (world from base) of a Pinocchio configuration (quaternion normalized)."""
    return pin.Quaternion(np.asarray(q[3:7], dtype=float)).normalized().toRotationMatrix()


def base_rpy(q: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (rad, ``R = Rz(y) Ry(p) Rx(r)``) of the base of a Pinocchio configuration."""
    return pin.rpy.matrixToRpy(base_rotation(q))


def from_pinocchio(q: np.ndarray) -> np.ndarray:
    """Pinocchio ``q`` -> ``[p rpy joints]`` (rpy in (-pi, pi])."""
    return np.concatenate([q[:3], base_rpy(q), q[7:]])


def base_rates(rpy: np.ndarray, v_base: np.ndarray | None = None):
    """Batch of eq. 16 for ``n`` points.

    ``rpy (n,3)``, ``v_base (n,6)`` -> ``rate (n,6)`` = d[p rpy]/dt, ``d_rate (n,6,3)`` = d rate / d rpy,
    ``K (n,6,6)`` = d rate / d v_base and ``Kinv (n,6,6)`` (maps d[p rpy] to Pinocchio's base tangent).
    Without ``v_base`` only ``K`` and ``Kinv`` are computed (``rate`` and ``d_rate`` are ``None``).

    With ``u = R v_lin``: ``dR/droll v = R (e_x x v)``, ``dR/dpitch v = (Rz e_y) x u``, ``dR/dyaw v = e_z x u``;
    the angular rows ``E^-1 w`` are differentiated term by term.
    """
    n = rpy.shape[0]
    c, s = np.cos(rpy), np.sin(rpy)
    cr, cp, cy = c.T
    sr, sp, sy = s.T
    R = np.empty((n, 3, 3))
    R[:, 0, 0] = cy * cp
    R[:, 0, 1] = cy * sp * sr - sy * cr
    R[:, 0, 2] = cy * sp * cr + sy * sr
    R[:, 1, 0] = sy * cp
    R[:, 1, 1] = sy * sp * sr + cy * cr
    R[:, 1, 2] = sy * sp * cr - cy * sr
    R[:, 2, 0] = -sp
    R[:, 2, 1] = cp * sr
    R[:, 2, 2] = cp * cr
    tp, ic = sp / cp, 1.0 / cp
    K = np.zeros((n, 6, 6))
    K[:, :3, :3] = R
    Einv = K[:, 3:, 3:]  # body angular velocity -> rpy rate (inverse of E_local)
    Einv[:, 0, 0] = 1.0
    Einv[:, 0, 1] = sr * tp
    Einv[:, 0, 2] = cr * tp
    Einv[:, 1, 1] = cr
    Einv[:, 1, 2] = -sr
    Einv[:, 2, 1] = sr * ic
    Einv[:, 2, 2] = cr * ic
    Kinv = np.zeros((n, 6, 6))
    Kinv[:, :3, :3] = R.transpose(0, 2, 1)
    E = Kinv[:, 3:, 3:]  # E_local: w_body = E d rpy/dt
    E[:, 0, 0] = 1.0
    E[:, 0, 2] = -sp
    E[:, 1, 1] = cr
    E[:, 1, 2] = sr * cp
    E[:, 2, 1] = -sr
    E[:, 2, 2] = cr * cp
    if v_base is None:
        return None, None, K, Kinv
    vl, w = v_base[:, :3], v_base[:, 3:6]
    rate = np.empty((n, 6))
    u = np.einsum("nij,nj->ni", R, vl)
    rate[:, :3] = u
    a = sr * w[:, 1] + cr * w[:, 2]  # E^-1 w = [w0 + tp a, cr w1 - sr w2, a / cp]
    b = cr * w[:, 1] - sr * w[:, 2]  # d a / d roll
    rate[:, 3] = w[:, 0] + tp * a
    rate[:, 4] = b
    rate[:, 5] = a * ic
    d_rate = np.zeros((n, 6, 3))
    ex_v = np.zeros((n, 3))
    ex_v[:, 1], ex_v[:, 2] = -vl[:, 2], vl[:, 1]
    d_rate[:, :3, 0] = np.einsum("nij,nj->ni", R, ex_v)
    d_rate[:, 0, 1] = cy * u[:, 2]
    d_rate[:, 1, 1] = sy * u[:, 2]
    d_rate[:, 2, 1] = -sy * u[:, 1] - cy * u[:, 0]
    d_rate[:, 0, 2] = -u[:, 1]
    d_rate[:, 1, 2] = u[:, 0]
    d_rate[:, 3, 0] = tp * b
    d_rate[:, 4, 0] = -a
    d_rate[:, 5, 0] = b * ic
    d_rate[:, 3, 1] = a * ic * ic
    d_rate[:, 5, 1] = a * sp * ic * ic
    return rate, d_rate, K, Kinv
