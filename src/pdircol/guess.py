"""Default initial guess: a kinematically consistent, quasi-static sketch of the motion.

The base pose moves from standing to a point of the goal set along a smooth step (zero velocity at both ends).
Every foot gets footholds spread evenly between its standing position and its position under the final base
pose; it stays on its foothold while in stance and travels between footholds in swing, lifted by a sine arc.
The joints follow from inverse kinematics of the feet (damped Gauss-Newton on Pinocchio's frame Jacobians),
velocities from finite differences of the knots (Pinocchio's ``difference``, so they live in the same tangent
space as ``v``), torques from a quasi-static balance ``S^T tau + Jc^T f = g(q)`` (least squares).

Starting where the stance feet do not slide makes IPOPT's job the dynamics alone: on the shipped jump this
cut the iterations and removed their sensitivity to numerical noise (measured in ``bench/plan_bench.py``).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .coordinates import from_pinocchio, to_pinocchio

IK_ITERATIONS = 30
IK_DAMPING = 1e-6
IK_POSTURE_WEIGHT = 1e-3
DEFAULT_SWING_HEIGHT = 0.05
GRAVITY = 9.81


def knot_times(tr, dts: np.ndarray) -> np.ndarray:
    """Time of every knot for interval steps ``dts`` (the two knots of a boundary share their time)."""
    kt = np.zeros(tr.K)
    times = np.concatenate([[0.0], np.cumsum(dts)])
    for i, (k, _) in enumerate(tr.intervals):
        kt[k + 1] = times[i + 1]
    for b in tr.boundaries:
        kt[b.k_plus] = kt[b.k_minus]
    return kt


def _smoothstep(a):
    a = np.clip(a, 0.0, 1.0)
    return a * a * (3 - 2 * a)


def base_path(tr, kt: np.ndarray) -> np.ndarray:
    """Base part of ``s`` (K, 6): smooth step from standing to the goal target."""
    s0, s1 = tr.s_stand[:6], tr.goal_target[:6]
    a = _smoothstep(kt / kt[-1])[:, None]
    base = s0 + a * (s1 - s0)
    # Vertical motion consistent with flight phases: ballistic arcs in the air, and in the stance phases
    # around them a cubic Hermite z(t) (same height at both ends) that leaves with the take-off speed
    # g T/2 and arrives with the landing speed: the robot crouches, pushes and absorbs the landing.
    phases = list(zip(tr.phase_knots, tr.task.contacts, strict=True))
    vz = [0.5 * GRAVITY * (kt[ks[-1]] - kt[ks[0]]) if not any(m) else 0.0 for ks, m in phases]
    for p, (ks, mask) in enumerate(phases):
        t0, t1 = kt[ks[0]], kt[ks[-1]]
        if t1 <= t0:
            continue
        if not any(mask):  # flight: z += g/2 (t - t0)(t1 - t)
            base[ks, 2] += 0.5 * GRAVITY * (kt[ks] - t0) * (t1 - kt[ks])
            continue
        v_in = -vz[p - 1] if p > 0 else 0.0
        v_out = vz[p + 1] if p + 1 < len(phases) else 0.0
        if v_in == 0.0 and v_out == 0.0:
            continue
        s = (kt[ks] - t0) / (t1 - t0)
        h10, h11 = s**3 - 2 * s**2 + s, s**3 - s**2  # Hermite bases of the end tangents
        base[ks, 2] += (t1 - t0) * (v_in * h10 + v_out * h11)
    return base


def _runs(flags: np.ndarray, value: bool) -> list[tuple[int, int]]:
    """Maximal runs ``(first, last)`` of ``flags == value``."""
    runs, k = [], 0
    while k < len(flags):
        if flags[k] == value:
            e = k
            while e + 1 < len(flags) and flags[e + 1] == value:
                e += 1
            runs.append((k, e))
            k = e + 1
        else:
            k += 1
    return runs


def foot_targets(tr, base: np.ndarray, kt: np.ndarray, height: float) -> np.ndarray:
    """Target position (K, nfeet, 3) of every foot: footholds in stance, arcs in swing."""
    r, t = tr.robot, tr.task
    p0 = r.foot_positions(r.q_stand)  # (nfeet, 3), z = 0
    pf = r.foot_positions(to_pinocchio(np.concatenate([base[-1], tr.s_stand[6:]])))
    pf[:, 2] = 0.0
    contact = np.array([t.contacts[p] for p in tr.knot_phase])  # (K, nfeet)
    out = np.empty((tr.K, r.nfeet, 3))
    for j in range(r.nfeet):
        stance = _runs(contact[:, j], True)
        # anchors: start and end positions, and one foothold per stance run, evenly spread between them
        n = len(stance) + (not contact[0, j]) + (not contact[-1, j])
        spread = [p0[j] + (i / (n - 1) if n > 1 else 0.0) * (pf[j] - p0[j]) for i in range(n)]
        holds = spread[1:] if not contact[0, j] else spread
        for (a, e), h in zip(stance, holds, strict=False):
            out[a : e + 1, j] = h
        for a, e in _runs(contact[:, j], False):
            h0 = out[a - 1, j] if a > 0 else p0[j]
            h1 = out[e + 1, j] if e + 1 < tr.K else pf[j]
            t0, t1 = kt[max(a - 1, 0)], kt[min(e + 1, tr.K - 1)]
            s = np.clip((kt[a : e + 1] - t0) / max(t1 - t0, 1e-9), 0.0, 1.0)
            out[a : e + 1, j] = h0 + _smoothstep(s)[:, None] * (h1 - h0)
            out[a : e + 1, j, 2] = h0[2] + height * np.sin(np.pi * s)
    return out


def follow_feet(tr, base: np.ndarray, targets: np.ndarray, kt: np.ndarray) -> None:
    """Move the base's x, y and yaw with the feet (in place): the base covers the fraction of its way that the
    feet have covered of theirs, so it advances while feet swing and waits while all stand; in a flight phase
    it moves at constant speed (no horizontal force in the air)."""
    p0, pf = targets[0], targets[-1]
    d = (pf - p0)[:, :2]
    moving = np.linalg.norm(d, axis=1) > 1e-6
    if not np.any(moving):
        return
    prog = np.einsum("kjc,jc->kj", targets[:, moving, :2] - p0[moving, :2], d[moving]) / np.sum(d[moving] ** 2, 1)
    a = np.clip(prog.mean(axis=1), 0.0, 1.0)
    phases = list(zip(tr.phase_knots, tr.task.contacts, strict=True))
    rate = np.zeros(len(phases))  # d a / dt in each flight phase
    for p, (ks, mask) in enumerate(phases):
        t0, t1 = kt[ks[0]], kt[ks[-1]]
        if not any(mask) and t1 > t0:
            rate[p] = (a[ks[-1]] - a[ks[0]]) / (t1 - t0)
            a[ks] = a[ks[0]] + (kt[ks] - t0) * rate[p]
    # around a flight, the stance phases wind up and absorb: leave/arrive with the flight's speed (Hermite)
    for p, (ks, mask) in enumerate(phases):
        t0, t1 = kt[ks[0]], kt[ks[-1]]
        if any(mask) and t1 > t0:
            v_in = rate[p - 1] if p > 0 else 0.0
            v_out = rate[p + 1] if p + 1 < len(phases) else 0.0
            s = (kt[ks] - t0) / (t1 - t0)
            a[ks] += (t1 - t0) * (v_in * (s**3 - 2 * s**2 + s) + v_out * (s**3 - s**2))
    for i in (0, 1, 5):
        base[:, i] = tr.s_stand[i] + a * (tr.goal_target[i] - tr.s_stand[i])


def inverse_kinematics(robot, base_s: np.ndarray, targets: np.ndarray, q_joints0: np.ndarray) -> np.ndarray:
    """Joint angles putting the feet at ``targets (nfeet, 3)`` for a fixed base pose (damped least squares)."""
    model, data = robot.model, robot.data
    q = to_pinocchio(np.concatenate([base_s, q_joints0]))
    nu = robot.nu
    for _ in range(IK_ITERATIONS):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        err = np.concatenate([targets[j] - data.oMf[f].translation for j, f in enumerate(robot.foot_ids)])
        if np.max(np.abs(err)) < 1e-6:
            break
        J = np.vstack(
            [pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED)[:3, 6:] for f in robot.foot_ids]
        )
        post = IK_POSTURE_WEIGHT * (robot.q_stand[7:] - q[7:])
        H = J.T @ J + (IK_DAMPING + IK_POSTURE_WEIGHT) * np.eye(nu)
        dq = np.linalg.solve(H, J.T @ err + IK_POSTURE_WEIGHT * post)
        q[7:] = np.clip(q[7:] + dq, robot.q_lower, robot.q_upper)
    return q[7:]


def quasi_static_torque(robot, q: np.ndarray, mask) -> np.ndarray:
    """Least-squares ``tau`` with ``S^T tau + Jc^T f = g(q)`` for the stance feet of ``mask``."""
    g = pin.computeGeneralizedGravity(robot.model, robot.data, q)
    if not any(mask):
        return g[6:].copy()
    pin.computeJointJacobians(robot.model, robot.data, q)
    pin.updateFramePlacements(robot.model, robot.data)
    Jc = np.vstack(
        [
            pin.getFrameJacobian(robot.model, robot.data, f, pin.LOCAL_WORLD_ALIGNED)[:3]
            for f, m in zip(robot.foot_ids, mask, strict=True)
            if m
        ]
    )
    S_T = np.vstack([np.zeros((6, robot.nu)), np.eye(robot.nu)])
    A = np.hstack([S_T, Jc.T])
    x = np.linalg.lstsq(A, g, rcond=None)[0]
    return x[: robot.nu]


def kinematic_guess(tr, dts: np.ndarray) -> np.ndarray:
    """The initial guess ``y`` for a transcription ``tr`` with interval steps ``dts``."""
    r, t = tr.robot, tr.task
    kt = knot_times(tr, dts)
    base = base_path(tr, kt)
    height = t.swing_height if t.swing_height > 0 else DEFAULT_SWING_HEIGHT
    targets = foot_targets(tr, base, kt, height)
    follow_feet(tr, base, targets, kt)
    S = np.empty((tr.K, tr.nv))
    qj = tr.s_stand[6:].copy()
    for k in range(tr.K):
        qj = inverse_kinematics(r, base[k], targets[k], qj)
        S[k, :6], S[k, 6:] = base[k], qj
    S[0] = tr.s_stand
    Q = [to_pinocchio(s) for s in S]
    V = np.zeros((tr.K, tr.nv))
    for k in range(1, tr.K - 1):
        # neighbours at other times (a boundary's two knots share a time and a configuration)
        a = k - 1 if kt[k - 1] < kt[k] else max(k - 2, 0)
        b = k + 1 if kt[k + 1] > kt[k] else min(k + 2, tr.K - 1)
        if kt[b] > kt[a]:
            V[k] = pin.difference(r.model, Q[a], Q[b]) / (kt[b] - kt[a])
    U = np.empty((tr.K, tr.nu))
    lim = 0.95 * r.tau_limit
    for k in range(tr.K):
        U[k] = np.clip(quasi_static_torque(r, Q[k], t.contacts[tr.knot_phase[k]]), -lim, lim)
    S = np.array([from_pinocchio(q) for q in Q])
    S[:, 3:6] = base[:, 3:6]  # keep the unwrapped yaw of the path
    return np.concatenate([np.concatenate([S, V, U], axis=1).ravel(), dts])
