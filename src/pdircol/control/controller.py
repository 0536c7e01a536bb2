"""Plan execution: whole-body feedback linearization (paper section V, eq. 27-31) over a joint PD.

``tau = u* + phi + tau_pd`` with

* ``u*`` the planned torque (linear interpolation between the 250 Hz samples of the plan),
* ``phi = [P S^T]^+ P M xi_fb`` (eq. 30), ``xi_fb = Kd de + Kp e`` the whole-body PD acceleration and ``P``
  the projector of the *planned* contact set at that instant, evaluated at the measured state, so that
  ``P M (e'' + Kd e' + Kp e) = 0`` (eq. 31). Run at 250 Hz (zero-order hold in between);
* ``tau_pd = Kp_j (q*_j - q_j) + Kd_j (v*_j - v_j)``, the robot's joint position controller at 1 kHz (Fig. 2).

The base error is taken on SO(3) x R^3 in the world frame, ``e_p = p* - p``, ``e_R = log(R* R^T)``, with
``de = [R* v*_lin - R v_lin, R* w* - R w]`` (the derivative of ``e`` to first order), and rotated into the
base frame of Pinocchio's velocity ``v`` before it enters ``xi_fb``. The classes take ``q, v, t`` in Pinocchio
conventions and need no simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..model.coordinates import base_rotation
from ..model.projected import constraint_jacobian, mass_matrix, projector, selection_matrix
from ..model.robot import Robot

CONTROL_RATE_HZ = 250.0
PD_RATE_HZ = 1000.0


@dataclass
class Gains:
    """Feedback gains. ``kp/kd`` of ``xi_fb`` (1/s^2, 1/s) for base position, orientation and joints;
    ``joint_kp/joint_kd`` (Nm/rad, Nm s/rad) of the low-level joint PD."""

    kp_base_position: float = 400.0
    kd_base_position: float = 40.0
    kp_base_orientation: float = 400.0
    kd_base_orientation: float = 40.0
    kp_joint: float = 100.0
    kd_joint: float = 20.0
    joint_kp: float = 150.0
    joint_kd: float = 6.0


# The joint PD runs explicitly at PD_RATE_HZ: its damping is stable only while kd dt / M_ii < 2 for every joint's
# inertia M_ii. HyQ's knees (0.026 kg m^2) have 0.23 at kd = 6; Solo12's (0.0005 kg m^2) would have 12 and chatter
# (measured: the trot ends 11 cm off). Gains are capped per joint at kd dt / M_ii = PD_DAMPING_CAP, kp in the same
# ratio, which leaves HyQ, ANYmal and A1 as they are and Go1 within 5 %.
PD_DAMPING_CAP = 1.0


def joint_pd_gains(robot: Robot, gains: Gains) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint ``(kp, kd)`` of the joint PD: ``gains.joint_kp/kd``, capped by :data:`PD_DAMPING_CAP`."""
    M = mass_matrix(robot, robot.q_stand)
    cap = PD_DAMPING_CAP * np.diag(M)[6:] * PD_RATE_HZ
    scale = np.minimum(1.0, cap / gains.joint_kd)
    return gains.joint_kp * scale, gains.joint_kd * scale


class PlanReference:
    """The plan's dense samples (``trajectory.npz``), interpolated linearly in time; held after the end.

    ``hold_torque``: the torque commanded after the end, while the final posture is held (default: the plan's last
    sample; :meth:`held_by` sets the one that holds the final posture at rest, which the plan's last torque need
    not do: the jump's accelerates the base at 5 m/s^2)."""

    def __init__(self, t, q, v, tau, contact, hold_torque=None):
        self.t = np.asarray(t, dtype=float)
        self.q, self.v, self.tau = np.asarray(q), np.asarray(v), np.asarray(tau)
        self.contact = np.asarray(contact, dtype=bool)
        self.hold_torque = self.tau[-1] if hold_torque is None else np.asarray(hold_torque, dtype=float)

    @classmethod
    def from_plan_file(cls, plan) -> PlanReference:
        """From a :class:`pdircol.rundir.PlanFile` (``rundir.read_plan(DIR)``)."""
        z = plan.dense
        return cls(z["t"], z["q"], z["v"], z["tau"], z["contact"])

    def held_by(self, robot: Robot) -> PlanReference:
        """The same reference, held after the end with the joint torques that keep the final posture at rest on
        the final stance feet (:meth:`Robot.holding_torque`)."""
        hold = robot.holding_torque(self.q[-1], self.contact[-1]) if np.any(self.contact[-1]) else self.tau[-1]
        return PlanReference(self.t, self.q, self.v, self.tau, self.contact, hold)

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def at(self, t: float):
        """``(q*, v*, u*, contact)`` at time ``t``; the contact set is that of the sample at or before ``t``."""
        ts = self.t
        if t <= ts[0]:
            return self.q[0].copy(), self.v[0].copy(), self.tau[0].copy(), self.contact[0]
        if t >= ts[-1]:
            return self.q[-1].copy(), np.zeros_like(self.v[-1]), self.hold_torque.copy(), self.contact[-1]
        i = int(np.searchsorted(ts, t, side="right")) - 1
        h = ts[i + 1] - ts[i]
        a = 0.0 if h <= 0 else (t - ts[i]) / h
        q = (1 - a) * self.q[i] + a * self.q[i + 1]
        q[3:7] /= np.linalg.norm(q[3:7])
        v = (1 - a) * self.v[i] + a * self.v[i + 1]
        tau = (1 - a) * self.tau[i] + a * self.tau[i + 1]
        return q, v, tau, self.contact[i]


def base_error(q: np.ndarray, v: np.ndarray, q_ref: np.ndarray, v_ref: np.ndarray):
    """World-frame base errors ``e = [p* - p, log(R* R^T)]`` and ``de`` (6,), see the module docstring."""
    R, R_ref = base_rotation(q), base_rotation(q_ref)
    e = np.concatenate([q_ref[:3] - q[:3], pin.log3(R_ref @ R.T)])
    de = np.concatenate([R_ref @ v_ref[:3] - R @ v[:3], R_ref @ v_ref[3:6] - R @ v[3:6]])
    return e, de, R


class WholeBodyController:
    """Feed-forward plan torques plus projected inverse-dynamics feedback (eq. 28-30) and the joint PD."""

    LAW, FEEDBACK_TERM = "feedback linearization", "eq. 30"  # what plots and titles call it

    def __init__(self, robot: Robot, reference: PlanReference, gains: Gains | None = None, feedback: bool = True):
        self.robot, self.ref = robot, reference
        self.gains = gains or Gains()
        self.feedback = feedback
        self.S = selection_matrix(robot)
        self.joint_kp, self.joint_kd = joint_pd_gains(robot, self.gains)

    def xi(self, q, v, q_ref, v_ref) -> np.ndarray:
        """Whole-body feedback acceleration ``xi_fb = Kd de + Kp e`` in Pinocchio's velocity space."""
        g = self.gains
        e, de, R = base_error(q, v, q_ref, v_ref)
        xi = np.empty(self.robot.nv)
        xi[:3] = R.T @ (g.kp_base_position * e[:3] + g.kd_base_position * de[:3])
        xi[3:6] = R.T @ (g.kp_base_orientation * e[3:] + g.kd_base_orientation * de[3:])
        xi[6:] = g.kp_joint * (q_ref[7:] - q[7:]) + g.kd_joint * (v_ref[6:] - v[6:])
        return xi

    def feedback_torque(self, q, v, q_ref, v_ref, contact) -> np.ndarray:
        """``phi = [P S^T]^+ P M xi_fb`` (eq. 30) with ``P`` the projector of the planned contact set."""
        r = self.robot
        M = mass_matrix(r, q)
        P = projector(constraint_jacobian(r, q, contact)) if np.any(contact) else np.eye(r.nv)
        PST = P @ self.S.T
        # Directions of P S^T weaker than 1e-6 of the strongest are dropped: near-singular legs (a stretched
        # knee) would otherwise turn a small error into thousands of Nm.
        return np.linalg.pinv(PST, rcond=1e-6) @ (P @ M @ self.xi(q, v, q_ref, v_ref))

    def high_rate(self, t: float, q, v, ref=None):
        """The 250 Hz part: ``(u*, phi)`` at time ``t`` (``ref``: ``self.ref.at(t)`` if already known)."""
        q_ref, v_ref, u, contact = self.ref.at(t) if ref is None else ref
        phi = self.feedback_torque(q, v, q_ref, v_ref, contact) if self.feedback else np.zeros(self.robot.nu)
        return u, phi

    def joint_pd(self, t: float, q, v, ref=None) -> np.ndarray:
        """The 1 kHz joint position controller toward the planned joints."""
        q_ref, v_ref, _, _ = self.ref.at(t) if ref is None else ref
        return self.joint_kp * (q_ref[7:] - q[7:]) + self.joint_kd * (v_ref[6:] - v[6:])
