"""Optimizer coordinates of the floating base (paper section III.D, eq. 15-16).

Inside the NLP the configuration is ``s = [p (3), rpy (3), joints]`` (world position, roll-pitch-yaw with
``R = Rz(y) Ry(p) Rx(r)``, Pinocchio's convention), so ``len(s) == nv``. Velocities stay Pinocchio's
``v = [v_base w_base joints]`` in the base frame. The configuration rate is ``ds/dt = K(s) v`` with
``K = diag(R, E_local^-1, I)`` (eq. 16) and ``K^-1`` maps a change of ``s`` to Pinocchio's tangent space.

The Euler-rate map and its derivative are small symbolic expressions: CasADi builds them once, and they are
evaluated for many points at a time with ``Function.map``.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np
import pinocchio as pin


def to_pinocchio(s: np.ndarray) -> np.ndarray:
    """``[p rpy joints]`` -> Pinocchio ``q = [p quat(xyzw) joints]``."""
    quat = pin.Quaternion(pin.rpy.rpyToMatrix(s[3:6])).coeffs()
    return np.concatenate([s[:3], quat, s[6:]])


def from_pinocchio(q: np.ndarray) -> np.ndarray:
    """Pinocchio ``q`` -> ``[p rpy joints]`` (rpy in (-pi, pi])."""
    R = pin.Quaternion(np.asarray(q[3:7])).normalized().toRotationMatrix()
    return np.concatenate([q[:3], pin.rpy.matrixToRpy(R), q[7:]])


def _symbolic():
    rpy = ca.SX.sym("rpy", 3)
    vl = ca.SX.sym("vl", 3)
    w = ca.SX.sym("w", 3)
    r, p, y = rpy[0], rpy[1], rpy[2]
    cr, sr, cp, sp, cy, sy = ca.cos(r), ca.sin(r), ca.cos(p), ca.sin(p), ca.cos(y), ca.sin(y)
    Rz = ca.vertcat(ca.horzcat(cy, -sy, 0), ca.horzcat(sy, cy, 0), ca.horzcat(0, 0, 1))
    Ry = ca.vertcat(ca.horzcat(cp, 0, sp), ca.horzcat(0, 1, 0), ca.horzcat(-sp, 0, cp))
    Rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, cr, -sr), ca.horzcat(0, sr, cr))
    R = Rz @ Ry @ Rx
    # Body angular velocity -> rpy rate, the inverse of E_local (w_body = E_local(rpy) d rpy/dt).
    Einv = ca.vertcat(
        ca.horzcat(1, sr * sp / cp, cr * sp / cp),
        ca.horzcat(0, cr, -sr),
        ca.horzcat(0, sr / cp, cr / cp),
    )
    E = ca.vertcat(ca.horzcat(1, 0, -sp), ca.horzcat(0, cr, sr * cp), ca.horzcat(0, -sr, cr * cp))
    rate = ca.vertcat(R @ vl, Einv @ w)
    d_rate = ca.jacobian(rate, rpy)
    return ca.Function(
        "base_rate", [rpy, vl, w], [rate, d_rate, ca.reshape(R, 9, 1), ca.reshape(Einv, 9, 1), ca.reshape(E, 9, 1)]
    )


_BASE_RATE = _symbolic()


@lru_cache(maxsize=64)
def _mapped(n: int) -> ca.Function:
    return _BASE_RATE.map(n)


def base_rates(rpy: np.ndarray, v_base: np.ndarray):
    """Batch of eq. 16 for ``n`` points.

    ``rpy (n,3)``, ``v_base (n,6)`` -> ``rate (n,6)`` = d[p rpy]/dt, ``d_rate (n,6,3)`` = d rate / d rpy,
    ``K (n,6,6)`` = d rate / d v_base and ``Kinv (n,6,6)`` (maps d[p rpy] to Pinocchio's base tangent).
    """
    n = rpy.shape[0]
    out = _mapped(n)(rpy.T, v_base[:, :3].T, v_base[:, 3:].T)
    rate = np.asarray(out[0]).T
    d_rate = np.asarray(out[1]).reshape(6, 3, n, order="F").transpose(2, 0, 1)
    R = np.asarray(out[2]).T.reshape(n, 3, 3, order="F")
    Einv = np.asarray(out[3]).T.reshape(n, 3, 3, order="F")
    E = np.asarray(out[4]).T.reshape(n, 3, 3, order="F")
    K = np.zeros((n, 6, 6))
    K[:, :3, :3] = R
    K[:, 3:, 3:] = Einv
    Kinv = np.zeros((n, 6, 6))
    Kinv[:, :3, :3] = R.transpose(0, 2, 1)
    Kinv[:, 3:, 3:] = E
    return rate, d_rate, K, Kinv
