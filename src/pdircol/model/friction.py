"""The friction cone of a point contact (paper eq. 25): the one owner of the friction coefficient's default, of the
cone's smoothing and of its formulas (the NLP's smoothed constraint; the checks' and plots' margin and usage).

Forces ``f = [fx, fy, fz]`` are world-aligned and act on the robot (``fz > 0``: the ground pushes up).
"""

from __future__ import annotations

import numpy as np

DEFAULT_FRICTION = 0.4  # paper VI: "we typically use mu = 0.4"
CONE_EPS = 1e-3  # N: the NLP's cone is sqrt(fx^2 + fy^2 + eps^2) - mu fz <= 0 (differentiable at f_xy = 0)
IMPULSE_EPS = 1e-3  # N s: the impulses' cone, through the origin (:func:`impulse_cone`)


def min_normal_force(mu: float) -> float:
    """The smallest normal force the smoothed cone admits, ``eps / mu`` (N): a bound on ``fz`` below it (e.g. a
    lift-off force) contradicts the cone."""
    return CONE_EPS / mu


def smoothed_cone(f: np.ndarray, mu) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 25, smoothed, for forces ``f (..., 3)`` and coefficients ``mu`` (a number, or one per force: shape
    ``f.shape[:-1]`` or broadcastable to it): the constraint values ``(...)`` (<= 0 inside) and their gradients
    with respect to each force ``(..., 3)``."""
    return _cone(f, mu, CONE_EPS, 0.0)


def impulse_cone(f: np.ndarray, mu) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 25 for the impulses ``f (..., 3)`` of an impact (eq. 19), smoothed through the origin:
    ``sqrt(fx^2 + fy^2 + eps^2) - eps - mu fz <= 0`` (``eps`` = :data:`IMPULSE_EPS`). Values and gradients as
    :func:`smoothed_cone`.

    Unlike the forces' cone it admits a zero impulse (a foot that touches down at zero speed, a standing foot the
    impact does not load); the price is at most ``eps`` of tangential impulse beyond the exact cone. Measured on 8
    shipped tasks (trot, walk, jumps, pronk, bound, Go1 and ANYmal trots), iterations in all: 409 with this, 1302 with
    the forces' cone (its ``fz >= eps / mu`` and curvature ``1 / eps`` at zero impulse), 621 with the linear
    pyramid inside the cone (degenerate at its apex), 352 without the constraint; eps 1e-2 / 1e-4: 441 / 597.
    """
    return _cone(f, mu, IMPULSE_EPS, IMPULSE_EPS)


def _cone(f, mu, eps, shift):
    nrm = np.sqrt(f[..., 0] ** 2 + f[..., 1] ** 2 + eps**2)
    grad = np.empty_like(f)
    grad[..., 0] = f[..., 0] / nrm
    grad[..., 1] = f[..., 1] / nrm
    grad[..., 2] = -mu
    return nrm - shift - mu * f[..., 2], grad


def margin(f: np.ndarray, mu) -> np.ndarray:
    """``mu fz - |f_xy|`` (N), >= 0 inside the (exact) cone."""
    return mu * f[..., 2] - np.hypot(f[..., 0], f[..., 1])


def usage(f: np.ndarray, mu: float) -> np.ndarray:
    """``|f_xy| / (mu fz)``: 0 for a vertical force, 1 on the cone (NaN where ``fz <= 0``)."""
    fz = f[..., 2]
    return np.where(fz > 1e-6, np.hypot(f[..., 0], f[..., 1]) / (mu * np.maximum(fz, 1e-9)), np.nan)
