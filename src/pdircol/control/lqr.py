"""Plan execution by time-varying LQR in the constraint-consistent subspace (beyond the paper's controller).

Why: the paper's feedback ``[P S^T]^+ P M xi_fb`` (eq. 30) asks for a base acceleration now and drops what the joints
cannot give at once. On two diagonal point feet (a trot) the lean about the line between them is such a direction:
no joint torque moves it directly, only through the motion it induces (the legs shift the mass, the trunk's reaction),
so the lean the plan did not have grows (measured: Go1 up three 3 cm stairs falls at 1.4 s). A Riccati recursion
along the plan sees those couplings and the coming contact switches (Mason et al., "Balancing and walking using full
dynamics LQR control with contact constraints", Humanoids 2016; Posa et al. 2016 for the hybrid case).

The error ``dx = [pin.difference(q*, q), v - v*]`` (2 nv, Pinocchio's tangent space) evolves, to first order, as

    d/dt dq = dv - ad(v*_base) dq_base,   d/dt dv = dqdd/dq dq + dqdd/dv dv + dqdd/dtau dtau

with the derivatives of the constrained dynamics of the planned contact set (Pinocchio's
``computeConstraintDynamicsDerivatives``, the same ``qdd`` as eq. 13), the joint PD part of the plant, held over
each 4 ms control period (:func:`_discretize`). In stance, an error that moves a stance foot (``Jc dq != 0``, or its
velocity) is not one the robot can have: the recursion runs in an orthonormal basis ``Z_k`` of the errors that keep
the stance feet (the subspace the paper's planner works in, of each phase's dimension), and a touchdown maps the
error through the linearized impact (eq. 22, Pinocchio's impulse dynamics). Costs per sample:

* ``Q = diag(Kp^2, Kd^2 - 2 Kp)`` per coordinate from :class:`~pdircol.control.controller.Gains`, so that on a unit
  double integrator the gains are the paper's ``Kp, Kd``; a stance leg's joints weigh almost nothing (they follow
  from the base and the foothold);
* a feedback torque costs the squared generalized acceleration it causes (:func:`effort_basis`; torques that only
  squeeze the ground are left out, as eq. 30's pseudo-inverse leaves them out);
* the change of the contact forces it causes (eq. 24), over the robot's mass (m/s^2 as well): feedback that would
  lift a stance foot is expensive (measured: HyQ's trot pushed sideways by 150 N for 100 ms ends 35 cm off the plan
  without it, 2.3 cm with it).

Executed: ``tau = u* - K_k dx + tau_pd`` at 250 Hz, ``tau_pd`` the same 1 kHz joint PD as the paper's controller;
after the plan, the infinite-horizon gain of the final state (linearized with the reference's ``hold_torque``).
Measured over the shipped, minimal and user tasks: README, section "Execute a plan in MuJoCo"
(``bench/controller_bench.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..model.dynamics import impulse_derivatives
from ..model.projected import constraint_jacobian, symmetric_from_upper
from ..model.robot import Robot
from .controller import CONTROL_RATE_HZ, Gains, PlanReference, WholeBodyController

HOLD_ITERATIONS = 4000  # Riccati steps toward the final state's infinite-horizon gain (16 s at 250 Hz)
EFFORT_RCOND = 1e-6  # torque directions accelerating less than this times the strongest count as internal forces
NULL_RCOND = 1e-9  # singular values of the stance constraints below this times the largest count as zero
STANCE_JOINT_WEIGHT = 1e-4  # of a free leg's joint weight (state_weight)
FORCE_WEIGHT = 1.0  # a contact force change of m N weighs as a generalized acceleration of 1 (m/s^2, rad/s^2)


def _symmetric(M):
    return 0.5 * (M + M.T)


def _riccati_step(P, A, B, Q, R, N):
    """One backward step of the discrete Riccati recursion with a cross term: ``(P_k, K_k)`` for the stage cost
    ``x^T Q x + u^T R u + 2 x^T N u`` and ``x+ = A x + B u``, ``u = -K x``."""
    G = B.T @ P @ A + N.T
    K = np.linalg.solve(R + B.T @ P @ B, G)
    return _symmetric(Q + A.T @ P @ A - G.T @ K), K


def _projection(Z: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``(Z^T Q Z)^-1 Z^T Q``: coordinates in ``Z`` of the point of its span nearest to an error, in the metric
    ``Q``."""
    ZQ = Z.T @ Q
    return np.linalg.solve(ZQ @ Z, ZQ)


@dataclass
class Sample:
    """One sample's discrete error dynamics ``dx+ = A dx + B du`` (over the control period that follows it), the
    basis ``Z`` of its consistent errors, the effort basis and weight ``(U, R)`` (:func:`effort_basis`) and the
    contact forces' derivatives ``(Lx, Lu)`` (``Lx`` with the joint PD closed)."""

    A: np.ndarray
    B: np.ndarray
    Z: np.ndarray
    U: np.ndarray
    R: np.ndarray
    Lx: np.ndarray
    Lu: np.ndarray


class LinearizedPlan:
    """The plan's samples linearized (:class:`Sample` each, in :attr:`samples`); touchdowns map through the
    impact."""

    def __init__(self, robot: Robot, ref: PlanReference, joint_kp: np.ndarray, joint_kd: np.ndarray):
        self.robot = robot
        nv, nu = robot.nv, robot.nu
        self.nx = 2 * nv
        n = len(ref.t)
        self.pd = np.zeros((nu, self.nx))  # tau_pd = -pd @ dx
        self.pd[:, 6:nv] = np.diag(joint_kp)
        self.pd[:, nv + 6 :] = np.diag(joint_kd)
        dts = np.diff(ref.t)
        self.samples = []
        for k in range(n):
            dt = float(dts[min(k, n - 2)]) if n > 1 else 1.0 / CONTROL_RATE_HZ
            s = self.sample(ref.q[k], ref.v[k], ref.tau[k], ref.contact[k], dt)
            if k + 1 < n and np.any(ref.contact[k + 1] & ~ref.contact[k]):  # a touchdown between k and k + 1
                imp = self.impact(ref.q[k + 1], ref.v[k], ref.contact[k + 1])
                s.A, s.B = imp @ s.A, imp @ s.B
            self.samples.append(s)

    def sample(self, q, v, tau, contact, dt: float) -> Sample:
        """The :class:`Sample` at state ``(q, v)``, torque ``tau`` and stance set ``contact``, over ``dt``."""
        Ac, Bc, Lx, Lu = self.continuous(q, v, tau, contact)
        A, B = _discretize(Ac, Bc, self.pd, dt)
        U, R = effort_basis(Bc[self.robot.nv :])
        return Sample(A, B, self.basis(q, v, contact), U, R, Lx - Lu @ self.pd, Lu)

    def continuous(self, q, v, tau, contact):
        """``(A_c, B_c, L_x, L_u)``: the open-loop error dynamics (module docstring) and the derivatives of the
        stance feet's contact forces (eq. 24; ``(0, nx)`` and ``(0, nu)`` in flight)."""
        r = self.robot
        nv, nx = r.nv, self.nx
        tau_full = np.concatenate([np.zeros(6), tau])
        cs = r.contact_set(contact)
        if cs.k:
            pin.constraintDynamics(r.model, cs.data, q, v, tau_full, cs.models, cs.datas, r.prox)
            der = pin.computeConstraintDynamicsDerivatives(r.model, cs.data, cs.models, cs.datas, r.prox)
            dq, dv, dtau = der[0], der[1], der[2][:, 6:]
            Lx, Lu = np.hstack([der[3], der[4]]), der[5][:, 6:].copy()
        else:
            pin.computeABADerivatives(r.model, cs.data, q, v, tau_full)
            dq, dv, dtau = cs.data.ddq_dq, cs.data.ddq_dv, symmetric_from_upper(cs.data.Minv)[:, 6:]
            Lx, Lu = np.zeros((0, nx)), np.zeros((0, r.nu))
        A = np.zeros((nx, nx))
        A[:nv, nv:] = np.eye(nv)
        A[:6, :6] = -pin.Motion(v[:6]).action  # the base's error is a right perturbation on SE(3)
        A[nv:, :nv], A[nv:, nv:] = dq, dv
        B = np.zeros((nx, r.nu))
        B[nv:] = dtau
        return A, B, Lx, Lu

    def impact(self, q, v_minus, contact):
        """``d dx+ / d dx-`` of the impact map (eq. 22) onto the stance set ``contact``."""
        r = self.robot
        nv = r.nv
        cs = r.contact_set(contact)
        pin.impulseDynamics(r.model, cs.data, q, v_minus, cs.models, cs.datas, 0.0, r.prox)
        M = np.eye(self.nx)
        M[nv:, :nv], M[nv:, nv:] = impulse_derivatives(r, cs)
        return M

    def basis(self, q, v, contact) -> np.ndarray:
        """Orthonormal ``Z (2 nv, r)`` spanning the errors that keep the stance feet in place."""
        r = self.robot
        if not np.any(contact):
            return np.eye(self.nx)
        nv = r.nv
        J = constraint_jacobian(r, q, contact)
        pin.computeForwardKinematicsDerivatives(r.model, r.data, q, v, np.zeros(nv))
        dvel = [pin.getFrameVelocityDerivatives(r.model, r.data, f, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[0][:3]
                for f, on in zip(r.foot_ids, contact, strict=True) if on]  # fmt: skip
        C = np.block([[J, np.zeros_like(J)], [np.vstack(dvel), J]])
        _, s, Vt = np.linalg.svd(C)
        rank = int(np.sum(s > NULL_RCOND * s[0]))
        return Vt[rank:].T.copy()


def _discretize(Ac, Bc, pd, dt):
    """The map over one control period ``dt`` with ``u`` held: ``exp([[Ac - Bc pd, Bc], [0, 0]] dt)``, the joint PD
    ``tau_pd = -pd dx`` taken as continuous. Modelled as explicit 1 kHz steps instead, as the simulator applies it,
    the PD alone is unstable on Solo12's two-foot stance (``h kd`` times the largest joint inverse inertia is 2.5 > 2)
    while the simulated robot is not; as a 4 ms Taylor step, unstable on Go1 (``kd / M_jj`` = 1000 1/s)."""
    n, m = Bc.shape
    G = np.zeros((n + m, n + m))
    G[:n, :n], G[:n, n:] = Ac - Bc @ pd, Bc
    E = _expm(G * dt)
    return E[:n, :n], E[:n, n:]


def _expm(G: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring (Taylor to 10th order after scaling to norm <= 1/2): numpy has
    none, and SciPy is not a dependency for this one call."""
    norm = np.linalg.norm(G, 1)
    squarings = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    X = G / 2.0**squarings
    E, term = np.eye(len(G)), np.eye(len(G))
    for i in range(1, 11):
        term = term @ X / i
        E = E + term
    for _ in range(squarings):
        E = E @ E
    return E


def effort_basis(dqdd_dtau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(U (nu, r), R (r, r))``: the torque directions that accelerate the robot (the row space of ``D =
    dqdd/dtau``; in stance the rest only squeezes the ground, and the paper's feedback has none of it either, eq. 30's
    pseudo-inverse) and their weight ``R = U^T D^T D U``: a feedback torque costs the squared generalized
    acceleration it causes."""
    _, s, Vt = np.linalg.svd(dqdd_dtau, full_matrices=False)
    U = Vt[s > EFFORT_RCOND * s[0]].T
    return U, np.diag(s[: U.shape[1]] ** 2)


def state_weight(robot: Robot, gains: Gains, contact) -> np.ndarray:
    """``Q (2 nv,)`` diagonal: the paper's PD gains read as LQR weights (module docstring). A stance leg's joints
    weigh :data:`STANCE_JOINT_WEIGHT` of a free leg's: with the foot on the ground they follow from the base's error
    and the foothold, and where the foot landed off the planned one, weighing them as well would keep the base off
    the plan by a compromise between the two."""
    nv = robot.nv
    kp = np.concatenate([np.full(3, gains.kp_base_position), np.full(3, gains.kp_base_orientation),
                         np.full(robot.nu, gains.kp_joint)])  # fmt: skip
    kd = np.concatenate([np.full(3, gains.kd_base_position), np.full(3, gains.kd_base_orientation),
                         np.full(robot.nu, gains.kd_joint)])  # fmt: skip
    Q = np.concatenate([kp**2, np.maximum(kd**2 - 2 * kp, 0.1 * kd**2)])
    for foot, down in enumerate(contact):
        if down:
            dofs = robot.leg_dofs(foot)
            Q[dofs] *= STANCE_JOINT_WEIGHT
            Q[[nv + i for i in dofs]] *= STANCE_JOINT_WEIGHT
    return Q


class LqrController(WholeBodyController):
    """Feed-forward plan torques, the time-varying LQR feedback (``high_rate``, 250 Hz) and the paper's controller's
    joint PD (``joint_pd``, 1 kHz)."""

    LAW, FEEDBACK_TERM = "time-varying LQR", "-K dx"

    def __init__(self, robot: Robot, reference: PlanReference, gains: Gains | None = None):
        super().__init__(robot, reference, gains)
        self.K = self._gains()

    def _gains(self) -> np.ndarray:
        """``K_k (n + 1, nu, 2 nv)`` along the samples, the last the final state's infinite-horizon gain.

        ``u = -U_k Kr_k z_k`` with ``z_k = Pi_k dx`` the consistent error nearest to ``dx`` in the metric of
        ``Q_k`` (``Pi_k = (Z^T Q Z)^-1 Z^T Q``: the base's error and the free legs' are kept, the stance legs'
        joints follow). The stage cost adds the change of the contact forces, ``|d lambda|^2 FORCE_WEIGHT / m^2``:
        feedback that would lift a stance foot off (or push it out of its cone) is expensive."""
        r, ref = self.robot, self.ref
        lin = LinearizedPlan(r, ref, self.joint_kp, self.joint_kd)
        n = len(ref.t)
        w = FORCE_WEIGHT / r.mass**2

        def stage(s: Sample, Q):
            """Reduced stage cost ``(Qz, Rw, N)`` of ``z^T Qz z + w^T Rw w + 2 z^T N w``."""
            LZ, LU = s.Lx @ s.Z, s.Lu @ s.U
            return s.Z.T @ Q @ s.Z + w * LZ.T @ LZ, s.R + w * LU.T @ LU, w * LZ.T @ LU

        # the held final posture: the plant at rest in the final state
        hold = lin.sample(ref.q[-1], np.zeros(r.nv), ref.hold_torque, ref.contact[-1], 1.0 / CONTROL_RATE_HZ)
        Qh = np.diag(state_weight(r, self.gains, ref.contact[-1]))
        Pi_h = _projection(hold.Z, Qh)
        Ar, Br = Pi_h @ hold.A @ hold.Z, Pi_h @ hold.B @ hold.U
        Qz, Rw, N = stage(hold, Qh)
        P = Qz.copy()
        for _ in range(HOLD_ITERATIONS):
            P_new, Kr = _riccati_step(P, Ar, Br, Qz, Rw, N)
            done = np.max(np.abs(P_new - P)) <= 1e-10 * np.max(np.abs(P_new))
            P = P_new
            if done:
                break
        K = np.empty((n + 1, r.nu, lin.nx))
        K[n] = hold.U @ Kr @ Pi_h
        Pi_next = Pi_h
        for k in range(n - 1, -1, -1):
            s = lin.samples[k]
            Q = np.diag(state_weight(r, self.gains, ref.contact[k]))
            Pi = _projection(s.Z, Q)
            # the next error is read as the controller will read it, through Pi: at a touchdown, a landing foot
            # off its planned foothold makes a new foothold, not an error of the base
            Ar, Br = Pi_next @ s.A @ s.Z, Pi_next @ s.B @ s.U
            P, Kr = _riccati_step(P, Ar, Br, *stage(s, Q))
            K[k] = s.U @ Kr @ Pi
            Pi_next = Pi
        return K

    def gain_at(self, t: float) -> np.ndarray:
        ts = self.ref.t
        if t >= ts[-1]:
            return self.K[-1]
        return self.K[max(int(np.searchsorted(ts, t, side="right")) - 1, 0)]

    def high_rate(self, t: float, q, v, ref=None):
        """The 250 Hz part: ``(u*, -K dx)`` at time ``t`` (``ref``: ``self.ref.at(t)`` if already known)."""
        q_ref, v_ref, u, _ = self.ref.at(t) if ref is None else ref
        dx = np.concatenate([pin.difference(self.robot.model, q_ref, q), v - v_ref])
        return u, -self.gain_at(t) @ dx
