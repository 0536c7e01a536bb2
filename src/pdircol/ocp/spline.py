"""The collocation's cubic Hermite spline (paper eq. 4, section VI.A): the state between two knots matches ``x`` and
``f(x, u)`` at both ends. Used to sample a plan (:mod:`pdircol.trajectory`), to place new knots when a mesh is
refined (:mod:`pdircol.ocp.mesh`) and for the quadrature error estimate (:mod:`pdircol.accuracy`)."""

from __future__ import annotations


def hermite(x_l, f_l, x_r, f_r, h, s, slope: bool = False):
    """The cubic Hermite spline of the collocation (matches ``x`` and ``f`` at both knots) at the fraction ``s`` of
    intervals of length ``h`` (arrays broadcast); with ``slope`` also its time derivative."""
    s2, s3 = s * s, s * s * s
    x = (2 * s3 - 3 * s2 + 1) * x_l + (s3 - 2 * s2 + s) * h * f_l + (3 * s2 - 2 * s3) * x_r + (s3 - s2) * h * f_r
    if not slope:
        return x
    dx = (6 * s2 - 6 * s) * (x_l - x_r) / h + (3 * s2 - 4 * s + 1) * f_l + (3 * s2 - 2 * s) * f_r
    return x, dx
