"""Foot-placement feedback for plan execution (beyond the paper's controller): the capture-point step adjustment
(Raibert 1986; Pratt et al. 2006) on top of the whole-body controller.

Why: on two diagonal point feet (a trot) the base's lean about the line between them is not actuated, so a tracker
that keeps the planned footholds cannot stop a lean that has begun (measured: Go1 trotting up three 3 cm stairs, an
accurate plan, falls at 1.4 s whatever the base or joint gains). A swing foot therefore lands
``delta = sqrt(h / g) (v_xy - v*_xy)`` (world frame, the base's horizontal velocity error, ``h`` the standing
height) away from its planned foothold: where the base's capture point has moved. The offset is reached along the
swing (smoothstep in the swing's time), kept through the following stance (the foot stays where it landed), and
re-aimed in the next swing. Each leg's joint references follow by one damped least-squares step of its foot
Jacobian at the reference state; the planned torques and contact sets are unchanged.
"""

from __future__ import annotations

import numpy as np

from ..model.coordinates import base_rotation
from ..model.robot import Robot

MAX_OFFSET_FRACTION = 0.25  # the offset is at most this fraction of the standing height (m)
DAMPING = 1e-4  # m^2, of the legs' least-squares step


class FootPlacement:
    """Joint-reference offsets that move the swing feet to the capture point; :meth:`update` at the control rate,
    :meth:`apply` to every reference sample (250 Hz and 1 kHz)."""

    def __init__(self, robot: Robot, t: np.ndarray, contact: np.ndarray):
        self.robot = robot
        feet = robot.foot_positions(robot.q_stand)
        self.height = float(robot.q_stand[2] - feet[:, 2].mean())
        self.gain = float(np.sqrt(self.height / robot.gravity))
        self.max_offset = MAX_OFFSET_FRACTION * self.height
        J = robot.foot_jacobians(robot.q_stand)
        self.leg_cols = [np.flatnonzero(np.any(np.abs(J[j][:, 6:]) > 1e-9, axis=0)) + 6 for j in range(robot.nfeet)]
        self.swings = [self._runs(np.asarray(t, dtype=float), ~np.asarray(contact, dtype=bool)[:, j])
                       for j in range(robot.nfeet)]  # fmt: skip
        self.offset = np.zeros((robot.nfeet, 2))
        self.at_liftoff = np.zeros((robot.nfeet, 2))
        self.was_swinging = np.zeros(robot.nfeet, dtype=bool)
        self.dq = np.zeros(robot.nu)

    @staticmethod
    def _runs(t, swing) -> list[tuple[float, float]]:
        out, k = [], 0
        while k < len(swing):
            if swing[k]:
                e = k
                while e + 1 < len(swing) and swing[e + 1]:
                    e += 1
                out.append((float(t[max(k - 1, 0)]), float(t[min(e + 1, len(t) - 1)])))
                k = e + 1
            else:
                k += 1
        return out

    def _progress(self, j: int, t: float) -> float | None:
        for a, b in self.swings[j]:
            if a <= t <= b:
                s = (t - a) / max(b - a, 1e-9)
                return s * s * (3 - 2 * s)
        return None

    def update(self, t: float, q, v, ref) -> None:
        """New offsets from the measured base velocity ``v`` (Pinocchio's, base frame) against the reference's."""
        q_ref, v_ref, _, contact = ref
        dv = (base_rotation(q) @ v[:3] - base_rotation(q_ref) @ v_ref[:3])[:2]
        target = self.gain * dv
        n = np.linalg.norm(target)
        if n > self.max_offset:
            target *= self.max_offset / n
        r = self.robot
        J = r.foot_jacobians(q_ref)
        dq = np.zeros(r.nv)
        for j in range(r.nfeet):
            s = self._progress(j, t) if not contact[j] else None
            if s is not None:
                if not self.was_swinging[j]:
                    self.at_liftoff[j] = self.offset[j]
                self.offset[j] = self.at_liftoff[j] + s * (target - self.at_liftoff[j])
            self.was_swinging[j] = s is not None
            if not np.any(self.offset[j]):
                continue
            cols = self.leg_cols[j]
            A = J[j][:, cols]
            d = np.array([self.offset[j, 0], self.offset[j, 1], 0.0])
            dq[cols] = A.T @ np.linalg.solve(A @ A.T + DAMPING * np.eye(3), d)
        self.dq = dq[6:]

    def apply(self, ref):
        """``ref`` with the legs' joint references moved by the current offsets (within the joint limits)."""
        q_ref, v_ref, u, contact = ref
        if not np.any(self.dq):
            return ref
        q = q_ref.copy()
        q[7:] = np.clip(q[7:] + self.dq, self.robot.q_lower, self.robot.q_upper)
        return q, v_ref, u, contact

