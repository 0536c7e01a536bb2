"""Accuracy of a plan: the local error of every collocation interval against the true constrained dynamics.

A plan is executable when its torques, applied to the rigid-body dynamics with the phase's contacts held
(Pinocchio's ``constraintDynamics``, the same model as eq. 13), carry the robot from any knot to the next one.
:func:`rollout_errors` integrates exactly that, interval by interval: from the left knot, with the plan's linearly
interpolated torques (as the Hermite-Simpson midpoint ``u_c = (u_l + u_r)/2`` assumes), RK4 on the configuration
manifold, and measures the miss at the right knot. That miss is the local error of the collocation spline, the
quantity mesh refinement drives below a tolerance (:mod:`pdircol.ocp.mesh`).

:func:`quadrature_errors` is the cheaper estimate of Betts (*Practical Methods for Optimal Control*, 2nd ed.,
sec. 4.7): the integral over the interval of the spline's residual ``x_s'(t) - f(x_s(t), u(t))`` by Simpson's rule
on the quarter points (the residual vanishes at both knots and, by the defect eq. 4, at the midpoint). Both return
the same physical quantities; ``bench/accuracy_bench.py`` compares their cost and how well they agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .model.coordinates import base_rotation, to_pinocchio

DEFAULT_POSITION = 2e-3  # m, base and feet
DEFAULT_VELOCITY = 0.03  # m/s, base and feet, linear
DEFAULT_JOINT_VELOCITY = 0.3  # rad/s
# refinement rounds after the first solve. A task accurate within 4 rounds is untouched by the two more; Go1's quarter
# turn walk (bench/user_tasks/go1_walk_turn90) drifted from 1 interval over tolerance (round 2) to 4 (round 4) and
# was accurate after round 5
DEFAULT_MAX_ROUNDS = 6
ROLLOUT_SUBSTEPS = 20
TERRAIN_SAMPLES = 8  # points per interval at which terrain_penetration looks for feet cutting into the terrain


@dataclass(frozen=True)
class Tolerance:
    """Accuracy a plan must reach at every interval (task table ``[accuracy]``), and how many refinement rounds
    may be spent on it."""

    position: float = DEFAULT_POSITION
    velocity: float = DEFAULT_VELOCITY
    joint_velocity: float = DEFAULT_JOINT_VELOCITY
    max_rounds: int = DEFAULT_MAX_ROUNDS

    def as_dict(self) -> dict:
        return {"position_m": self.position, "velocity_m_s": self.velocity,
                "joint_velocity_rad_s": self.joint_velocity, "max_rounds": self.max_rounds}  # fmt: skip


@dataclass
class IntervalErrors:
    """Local error of every interval (all arrays ``(M,)``, in the order of the plan's intervals)."""

    knot: np.ndarray  # left knot of the interval
    phase: np.ndarray
    dt: np.ndarray  # s
    position: np.ndarray  # m: max over the base and the feet
    velocity: np.ndarray  # m/s: max over the base and the feet, world-frame linear velocity
    joint_velocity: np.ndarray  # rad/s: max over the joints

    def ratio(self, tol: Tolerance) -> np.ndarray:
        """``max(error / tolerance)`` over the three measures, per interval: <= 1 is within tolerance."""
        if not len(self.knot):
            return np.zeros(0)
        return np.max(
            [self.position / tol.position, self.velocity / tol.velocity, self.joint_velocity / tol.joint_velocity],
            axis=0,
        )

    def worst(self) -> dict:
        def top(a):
            return float(a.max()) if len(a) else 0.0

        return {"position_m": top(self.position), "linear_velocity_m_s": top(self.velocity),
                "joint_velocity_rad_s": top(self.joint_velocity)}  # fmt: skip


def _intervals(traj) -> np.ndarray:
    """Left knots of the intervals (consecutive knots of one phase; a switch is not an interval)."""
    return np.array([k for k in range(len(traj.t) - 1) if traj.phase[k] == traj.phase[k + 1]], dtype=int)


def _base_world_velocity(q, v):
    return base_rotation(q) @ v[:3]


def _miss(robot, q, v, qp, vp):
    """Position (m), linear velocity (m/s) and joint velocity (rad/s) differences of ``(q, v)`` to ``(qp, vp)``."""
    pe = max(float(np.linalg.norm(robot.foot_positions(q) - robot.foot_positions(qp), axis=1).max()),
             float(np.linalg.norm(q[:3] - qp[:3])))  # fmt: skip
    ve = max(float(np.linalg.norm(robot.foot_velocities(q, v) - robot.foot_velocities(qp, vp), axis=1).max()),
             float(np.linalg.norm(_base_world_velocity(q, v) - _base_world_velocity(qp, vp))))  # fmt: skip
    return pe, ve, float(np.abs(v[6:] - vp[6:]).max())


def rollout_errors(traj, substeps: int = ROLLOUT_SUBSTEPS) -> IntervalErrors:
    """From each knot, integrate Pinocchio's constrained dynamics (RK4 on the manifold, ``substeps`` per interval)
    with the plan's linearly interpolated torques to the next knot, and compare with that knot."""
    r = traj.robot
    m = r.model
    left = _intervals(traj)
    out = np.zeros((len(left), 3))
    for row, k in enumerate(left):
        cs = r.contact_set(traj.contacts[traj.phase[k]])
        h = (traj.t[k + 1] - traj.t[k]) / substeps
        tau = np.zeros(m.nv)

        def acc(q, v, s, k=k, cs=cs, tau=tau):
            tau[6:] = (1 - s) * traj.tau[k] + s * traj.tau[k + 1]
            if cs.k == 0:
                return pin.aba(m, cs.data, q, v, tau).copy()
            return pin.constraintDynamics(m, cs.data, q, v, tau, cs.models, cs.datas, r.prox).copy()

        q, v = traj.q[k].copy(), traj.v[k].copy()
        ds = 1.0 / substeps
        for i in range(substeps):
            s0 = i * ds
            k1v, k1a = v, acc(q, v, s0)
            k2v = v + 0.5 * h * k1a
            k2a = acc(pin.integrate(m, q, 0.5 * h * k1v), k2v, s0 + 0.5 * ds)
            k3v = v + 0.5 * h * k2a
            k3a = acc(pin.integrate(m, q, 0.5 * h * k2v), k3v, s0 + 0.5 * ds)
            k4v = v + h * k3a
            k4a = acc(pin.integrate(m, q, h * k3v), k4v, s0 + ds)
            q = pin.integrate(m, q, h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v))
            v = v + h / 6 * (k1a + 2 * k2a + 2 * k3a + k4a)
        out[row] = _miss(r, q, v, traj.q[k + 1], traj.v[k + 1])
    return IntervalErrors(left, traj.phase[left], traj.t[left + 1] - traj.t[left], *out.T)


def terrain_penetration(traj, samples: int = TERRAIN_SAMPLES) -> np.ndarray:
    """``(M,)``: how deep any foot goes into the true (sharp-edged) terrain along each interval's collocation spline,
    at ``samples - 1`` points inside it (m, >= 0; 0 on flat ground). The constraints hold only at the knots and
    midpoints: a fast swing foot can cut a step's corner in between, and this finds where to refine."""
    from .ocp.spline import hermite

    left = _intervals(traj)
    out = np.zeros(len(left))
    if traj.terrain.flat or not len(left):
        return out
    from .model.feet import foot_radius

    r, nv = traj.robot, traj.robot.nv
    swept = traj.terrain.inflated(foot_radius(r))  # the foot spheres' centres, clear of the boxes' sides too
    S, F, _ = traj.knot_rates()
    X = np.concatenate([S, traj.v], axis=1)
    h = traj.t[left + 1] - traj.t[left]
    for i in range(1, samples):
        xs = hermite(X[left], F[left], X[left + 1], F[left + 1], h[:, None], i / samples)
        P = np.array([r.foot_positions(to_pinocchio(x[:nv])) for x in xs])  # (M, nfeet, 3)
        depth = swept.height(P[..., 0], P[..., 1]) - P[..., 2]
        out = np.maximum(out, np.where(np.isfinite(depth), depth, 0.0).max(axis=1))
    return np.maximum(out, 0.0)


def body_penetration(traj, parts, samples: int = TERRAIN_SAMPLES) -> np.ndarray:
    """``(M,)``: how deep any of the body ``parts`` (:mod:`pdircol.model.collision`) goes into the true terrain
    along each interval's collocation spline, at ``samples - 1`` points inside it (m, >= 0): the rows that keep a
    guarded part above the terrain hold at the knots only (:class:`pdircol.ocp.constraints.BodyClearance`)."""
    from .model.collision import BodyKinematics
    from .ocp.spline import hermite

    left = _intervals(traj)
    if not parts or not len(left):
        return np.zeros(len(left))
    kin, nv = BodyKinematics(traj.robot, parts), traj.robot.nv
    S, F, _ = traj.knot_rates()
    X = np.concatenate([S, traj.v], axis=1)
    h = traj.t[left + 1] - traj.t[left]
    xs = np.concatenate([hermite(X[left], F[left], X[left + 1], F[left + 1], h[:, None], i / samples)
                         for i in range(1, samples)])  # fmt: skip
    Q = np.array([to_pinocchio(x[:nv]) for x in xs])
    depth = -kin.point_clearance(kin.evaluate(Q, False)[0], traj.terrain).min(axis=1)  # (M (samples - 1),)
    return np.maximum(depth.reshape(samples - 1, len(left)).max(axis=0), 0.0)


def quadrature_errors(traj) -> IntervalErrors:
    """Betts' estimate: ``e = int |x_s' - f(x_s, u)| dt ~ h/3 (r(1/4) + r(3/4))`` per interval (Simpson on the
    quarter points, the residual ``r`` being 0 at both knots and at the midpoint), mapped to the same physical
    quantities as :func:`rollout_errors` through the left knot's foot Jacobians."""
    from .model.coordinates import base_rates
    from .ocp.spline import hermite

    r = traj.robot
    nv = r.nv
    S, F, _ = traj.knot_rates()
    X = np.concatenate([S, traj.v], axis=1)
    left = _intervals(traj)
    h = traj.t[left + 1] - traj.t[left]
    err = np.zeros((len(left), 2 * nv))
    for s in (0.25, 0.75):
        xs, dxs = hermite(X[left], F[left], X[left + 1], F[left + 1], h[:, None], s, slope=True)
        us = (1 - s) * traj.tau[left] + s * traj.tau[left + 1]
        f = np.empty_like(xs)
        for p in np.unique(traj.phase[left]):
            sel = np.flatnonzero(traj.phase[left] == p)
            f[sel] = traj._dyn(p).evaluate(xs[sel, :nv], xs[sel, nv:], us[sel], derivatives=False).f
        err += np.abs(dxs - f)
    err *= h[:, None] / 3
    Kinv = base_rates(S[left, 3:6])[3]
    out = np.zeros((len(left), 3))
    for row, k in enumerate(left):
        J = r.foot_jacobians(traj.q[k])  # (nfeet, 3, nv), Pinocchio tangent
        es, ev = err[row, :nv].copy(), err[row, nv:]
        base = float(np.linalg.norm(es[:3]))  # world position
        es[:6] = np.abs(Kinv[row]) @ es[:6]  # to Pinocchio's tangent (bounds the absolute values)
        R = base_rotation(traj.q[k])
        Ja = np.abs(J)
        out[row, 0] = max(base, float(np.linalg.norm(Ja @ es, axis=1).max()))
        out[row, 1] = max(float(np.linalg.norm(np.abs(R) @ ev[:3])), float(np.linalg.norm(Ja @ ev, axis=1).max()))
        out[row, 2] = float(ev[6:].max())
    return IntervalErrors(left, traj.phase[left], h, *out.T)
