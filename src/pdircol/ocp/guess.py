"""Default initial guess: a kinematically consistent sketch of the motion, with the torques that explain it.

The base pose moves from standing to a point of the goal set along a smooth step (zero velocity at both ends).
Every foot gets footholds spread evenly between its standing position and its position under the final base
pose; it stays on its foothold while in stance and travels between footholds in swing, lifted by a sine arc.
The joints follow from inverse kinematics of the feet (damped Gauss-Newton on Pinocchio's frame Jacobians),
velocities and accelerations from finite differences of the knots (Pinocchio's ``difference``, so they live in the
same tangent space as ``v``), torques from the inverse dynamics ``S^T tau + Jc^T f = M a + h`` of that motion
(least squares over torques and contact forces).

Starting where the stance feet do not slide makes IPOPT's job the dynamics alone: on the shipped jump this
cut the iterations and removed their sensitivity to numerical noise (measured in ``bench/plan_bench.py``).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..errors import TaskError
from ..model.coordinates import from_pinocchio, to_pinocchio
from ..model.feet import foot_radius
from ..model.posture import inverse_kinematics, motion_torque, reaching_base
from ..model.robot import Robot
from ..model.terrain import EDGE_MARGIN, FLAT, Terrain
from .layout import Layout

DEFAULT_SWING_HEIGHT = 0.05
# x m g: a wind-up guess that violates a friction cone by more than this moves through the stance instead
WIND_UP_FRICTION_SLACK = 0.1
GRAVITY = 9.81
# m: a knot whose feet the legs miss by more than this at the sketched base gets the base moved (reaching_base)
REACH_TOLERANCE = 5e-3
REACH_SMOOTHING_S = 0.3  # s: how far before and after such a knot the base's move is spread (see _postures)


def _smoothstep(a):
    a = np.clip(a, 0.0, 1.0)
    return a * a * (3 - 2 * a)


def flight_time(robot: Robot, terrain: Terrain, s_start: np.ndarray, s_goal: np.ndarray, n_flights: int) -> float:
    """The guess's duration (s) of each of ``n_flights`` flights from ``s_start`` to ``s_goal`` (optimizer
    coordinates): the ballistic arc that covers its share ``d`` of the horizontal way at 45 deg,
    ``T0 = sqrt(2 d / g)``, at least the pendulum time ``sqrt(h / g)`` (a jump in place or a turn), with its apex
    ``g T0^2 / 8`` above the take-off, or that much above the landing when the ground under the feet rises by its
    share ``-drop``: ``sqrt(2 r / g) + sqrt(2 (r + drop) / g)``.

    It replaced a fixed 0.05 s per interval (0.35 s for every flight of every robot). Measured over the 51 shipped,
    minimal and user tasks with a flight from 3 starts each (``bench/start_sensitivity.py``, all 153 solves accurate
    either way): the medians summed 4228 -> 3510 iterations, the worst starts 4896 -> 4219, median solve times
    152 -> 125 s; fewer on 32, more on 19 (go1_jump 47 -> 24, hyq_turn_in_place_jump 202 -> 28, the leap onto a
    15 cm box 955 -> 686; laikago_jump 22 -> 61, a1_bound 53 -> 87, hop_down_from_box 100 -> 145)."""
    g = robot.gravity
    d = float(np.hypot(*(s_goal[:2] - s_start[:2]))) / n_flights
    drop = (_ground_under_feet(robot, terrain, s_start) - _ground_under_feet(robot, terrain, s_goal)) / n_flights
    t0 = max(np.sqrt(robot.leg_height / g), np.sqrt(2.0 * d / g))
    rise = g * t0**2 / 8 + max(0.0, -drop)
    return float(np.sqrt(2 * rise / g) + np.sqrt(2 * (rise + drop) / g))


def _ground_under_feet(robot: Robot, terrain: Terrain, s: np.ndarray) -> float:
    """Mean terrain height under the feet of the standing joints with the base at ``s``."""
    feet = robot.foot_positions(to_pinocchio(np.concatenate([s[:6], from_pinocchio(robot.q_stand)[6:]])))
    return float(np.mean(terrain.height(feet[:, 0], feet[:, 1])))


def base_path(layout: Layout, s_start: np.ndarray, s_goal: np.ndarray, kt: np.ndarray) -> np.ndarray:
    """Base part of ``s`` (K, 6): smooth step from standing to the goal target."""
    s0, s1 = s_start[:6], s_goal[:6]
    a = _smoothstep(kt / kt[-1])[:, None]
    base = s0 + a * (s1 - s0)
    # Vertical motion consistent with flight phases: ballistic arcs in the air, and in the stance phases
    # around them a cubic Hermite z(t) (same height at both ends) that leaves with the take-off speed
    # g T/2 and arrives with the landing speed: the robot crouches, pushes and absorbs the landing.
    phases = list(zip(layout.phase_knots, layout.contacts, strict=True))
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


def foot_targets(layout: Layout, robot: Robot, s_start: np.ndarray, base: np.ndarray, kt: np.ndarray,
                 height: float) -> np.ndarray:  # fmt: skip
    """Target position (K, nfeet, 3) of every foot: footholds in stance, arcs in swing."""
    r = robot
    stand = from_pinocchio(r.q_stand)
    if np.array_equal(s_start[[0, 1, 3, 4, 5]], stand[[0, 1, 3, 4, 5]]):  # at the origin, level: standing feet
        p0 = r.foot_positions(r.q_stand)
        p0[:, 2] += s_start[2] - r.q_stand[2]  # the start's surface (0 on the ground)
    else:
        p0 = r.foot_positions(to_pinocchio(s_start))
    pf = r.foot_positions(to_pinocchio(np.concatenate([base[-1], s_start[6:]])))
    pf[:, 2] = 0.0
    contact = layout.contact  # (K, nfeet)
    out = np.empty((layout.n_knots, r.nfeet, 3))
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
            h1 = out[e + 1, j] if e + 1 < layout.n_knots else pf[j]
            t0, t1 = kt[max(a - 1, 0)], kt[min(e + 1, layout.n_knots - 1)]
            s = np.clip((kt[a : e + 1] - t0) / max(t1 - t0, 1e-9), 0.0, 1.0)
            out[a : e + 1, j] = h0 + _smoothstep(s)[:, None] * (h1 - h0)
            out[a : e + 1, j, 2] = h0[2] + height * np.sin(np.pi * s)
    return out


def onto_terrain(layout: Layout, targets: np.ndarray, kt: np.ndarray, height: float, terrain: Terrain, feet=None,
                 swept: Terrain | None = None):  # fmt: skip
    """Move the footholds of ``targets`` (in place) onto the terrain's surfaces (the nearest point of a foothold
    region, at its height) and lift the swing arcs over what lies between (the clearance field).

    Returns the footholds ``{(foot, first phase of the stance): (x, y)}`` and the support height ``(K, nfeet)``
    (the surface a foot stands on, or interpolated between the two it travels between).
    """
    contact = layout.contact
    K, nfeet = contact.shape
    holds, support = {}, np.zeros((K, nfeet))
    for j in range(nfeet):
        for a, e in _runs(contact[:, j], True):
            x, y = (targets[a, j, :2] if a > 0 else targets[0, j, :2])
            if a > 0:
                x0, y0 = float(x), float(y)
                x, y = terrain.nearest_foothold(x0, y0)
                if e == K - 1 and np.hypot(x - x0, y - y0) > 2 * EDGE_MARGIN:  # the goal puts the foot there
                    name = feet[j] if feet else f"foot {j}"
                    raise TaskError("goal", f"no surface under {name} at the goal (x={x0:.2f}, y={y0:.2f}): the final "
                                    "feet stand where the goal puts the base; move the goal or the terrain")
            z = float(terrain.height(x, y))
            targets[a : e + 1, j] = (x, y, z if np.isfinite(z) else 0.0)
            support[a : e + 1, j] = targets[a, j, 2]
            holds[(j, int(layout.knot_phase[a]))] = (float(x), float(y))
        for a, e in _runs(contact[:, j], False):
            h0 = targets[a - 1, j].copy() if a > 0 else targets[a, j].copy()
            h1 = targets[e + 1, j].copy() if e + 1 < K else targets[e, j].copy()
            t0, t1 = kt[max(a - 1, 0)], kt[min(e + 1, K - 1)]
            s = np.clip((kt[a : e + 1] - t0) / max(t1 - t0, 1e-9), 0.0, 1.0)
            fine = np.linspace(0.0, 1.0, 41)
            path = h0 + _smoothstep(fine)[:, None] * (h1 - h0)
            clear = (swept or terrain).clearance_height(path[:, 0], path[:, 1])[0] - path[:, 2]
            bump = height + max(0.0, float(np.max(clear[1:-1] / np.maximum(np.sin(np.pi * fine[1:-1]), 0.2))))
            targets[a : e + 1, j] = h0 + _smoothstep(s)[:, None] * (h1 - h0)
            targets[a : e + 1, j, 2] += bump * np.sin(np.pi * s)
            support[a : e + 1, j] = h0[2] + _smoothstep(s) * (h1[2] - h0[2])
    return holds, support


def follow_feet(layout: Layout, s_start: np.ndarray, s_goal: np.ndarray, base: np.ndarray, targets: np.ndarray,
                kt: np.ndarray, through_stance: bool = False) -> None:  # fmt: skip
    """Move the base's x, y and yaw with the feet (in place): the base covers the fraction of its way that the
    feet have covered of theirs, so it advances while feet swing and waits while all stand; in a flight phase
    it moves at constant speed (no horizontal force in the air). Around a flight the stance phases wind up and
    absorb in place (:func:`wind_up_progress`), or with ``through_stance`` the base keeps moving through them
    (:func:`through_stance_progress`)."""
    p0, pf = targets[0], targets[-1]
    d = (pf - p0)[:, :2]
    moving = np.linalg.norm(d, axis=1) > 1e-6
    if not np.any(moving):
        return
    prog = np.einsum("kjc,jc->kj", targets[:, moving, :2] - p0[moving, :2], d[moving]) / np.sum(d[moving] ** 2, 1)
    a = np.clip(prog.mean(axis=1), 0.0, 1.0)
    a = (through_stance_progress if through_stance else wind_up_progress)(layout, a, kt)
    for i in (0, 1, 5):
        base[:, i] = s_start[i] + a * (s_goal[i] - s_start[i])


def _flight_rates(layout: Layout, a: np.ndarray, kt: np.ndarray):
    """Per phase: its duration, whether it is a flight, and the rate ``d a / dt`` of the feet's progress in it
    (0 outside flights)."""
    phases = list(zip(layout.phase_knots, layout.contacts, strict=True))
    T = np.array([kt[ks[-1]] - kt[ks[0]] for ks, _ in phases])
    flight = np.array([not any(m) for _, m in phases]) & (T > 0)
    da = np.array([a[ks[-1]] - a[ks[0]] for ks, _ in phases])
    return phases, T, flight, np.where(flight, da / np.where(T > 0, T, 1.0), 0.0), da


def wind_up_progress(layout: Layout, a: np.ndarray, kt: np.ndarray) -> np.ndarray:
    """The feet's progress ``a (K,)``, at constant rate in every flight, and in the stance phases around it a cubic
    Hermite that leaves (arrives) with the flight's rate and the same progress at both ends: the base winds up
    (back, then forward) and absorbs in place."""
    phases, T, flight, rate, _ = _flight_rates(layout, a, kt)
    out = a.copy()
    for p, (ks, _) in enumerate(phases):
        if flight[p]:
            out[ks] = a[ks[0]] + (kt[ks] - kt[ks[0]]) * rate[p]
    for p, (ks, _) in enumerate(phases):
        if not flight[p] and T[p] > 0:
            v_in = rate[p - 1] if p > 0 else 0.0
            v_out = rate[p + 1] if p + 1 < len(phases) else 0.0
            s = (kt[ks] - kt[ks[0]]) / T[p]
            out[ks] += T[p] * (v_in * (s**3 - 2 * s**2 + s) + v_out * (s**3 - s**2))
    return out


def through_stance_progress(layout: Layout, a: np.ndarray, kt: np.ndarray) -> np.ndarray:
    """The feet's progress ``a (K,)`` reshaped so that the base keeps moving through the stance phases next to a
    flight: constant speed in the air, and in such a stance a constant acceleration from the speed it arrives with
    to the one it leaves with (a take-off leans forward over the feet, a landing puts them ahead). The flights'
    shares of the way are the feet's, all scaled by one factor so that the total is unchanged; phases away from
    flights keep the feet's progress. ``a`` unchanged when no flight moves the base."""
    phases, T, flight, rate, da = _flight_rates(layout, a, kt)
    n = len(phases)
    v_in = np.array([rate[p - 1] if p > 0 and flight[p - 1] else 0.0 for p in range(n)])
    v_out = np.array([rate[p + 1] if p + 1 < n and flight[p + 1] else 0.0 for p in range(n)])
    near = ~flight & (T > 0) & ((v_in != 0) | (v_out != 0))
    flex = float(np.sum(rate[flight] * T[flight]) + np.sum(0.5 * (v_in + v_out)[near] * T[near]))
    rest = float(a[-1] - a[0] - np.sum(da[~flight & ~near]))  # the share of the flights and the stances by them
    if flex <= 1e-9 or rest <= 0:
        return a
    c = rest / flex
    out, start = a.copy(), a[0]
    for p, (ks, _) in enumerate(phases):
        t = kt[ks] - kt[ks[0]]
        if flight[p]:
            out[ks] = start + c * rate[p] * t
        elif near[p]:
            out[ks] = start + c * (v_in[p] * t + 0.5 * (v_out[p] - v_in[p]) * t**2 / T[p])
        else:
            out[ks] = start + a[ks] - a[ks[0]]
        start = out[ks[-1]]
    return out


def _ik_pass(layout: Layout, robot: Robot, base: np.ndarray, targets: np.ndarray, joints0: np.ndarray):
    """Joints ``(K, nu)`` of every knot by IK of the feet at the base ``base (K, 6)`` (each from the previous knot's),
    and ``{knot: base}`` where a stance foot was out of reach: there the base :func:`reaching_base` found (the joints
    are those with it)."""
    qj, joints, moved = joints0.copy(), np.empty((layout.n_knots, robot.nu)), {}
    for k in range(layout.n_knots):
        q_prev = qj
        qj = inverse_kinematics(robot, base[k], targets[k], q_prev)
        stance = layout.contact[k]
        if k and stance.any() and _miss(robot, base[k], qj, targets[k], stance) > REACH_TOLERANCE:
            moved[k], qj = reaching_base(robot, base[k], targets[k], q_prev, stance)
        joints[k] = qj
    return joints, moved


def _postures(layout: Layout, robot: Robot, base: np.ndarray, targets: np.ndarray, kt: np.ndarray,
              joints0: np.ndarray) -> np.ndarray:  # fmt: skip
    """The joints of every knot (IK of the feet targets), moving the sketched ``base (K, 6)`` in place where the
    legs do not reach a stance foot from it: each such knot's move (:func:`reaching_base`) is spread over
    :data:`REACH_SMOOTHING_S` before and after it (a hat in time; the largest where two overlap), so the base path
    stays smooth, then the IK runs again (a knot still out of reach takes its own move). Unchanged where every
    stance foot is within reach (a straight walk or trot on flat ground).

    A turn in place with one step per foot asks the most: HyQ walking a quarter turn in one cycle, the sketch's base
    turns with the feet's mean progress, so the first foot to step lands 67.5 deg ahead of the base and out of
    reach; median of 3 starts 577 -> 124 iterations (41 -> 10 s). Without the spreading, 557."""
    joints, moved = _ik_pass(layout, robot, base, targets, joints0)
    if not moved:
        return joints
    delta = np.zeros_like(base)
    for c, b in moved.items():
        hat = np.clip(1.0 - np.abs(kt - kt[c]) / REACH_SMOOTHING_S, 0.0, None)[:, None] * (b - base[c])
        delta = np.where(np.abs(hat) > np.abs(delta), hat, delta)
    delta[0] = 0.0  # the start is given
    base += delta
    joints, moved = _ik_pass(layout, robot, base, targets, joints0)
    for k, b in moved.items():
        base[k] = b
    return joints


def _miss(robot: Robot, base_s, joints, targets, feet) -> float:
    """How far (m) the worst of the ``feet`` (a mask) of the posture ``(base_s, joints)`` is from its target."""
    p = robot.foot_positions(to_pinocchio(np.concatenate([base_s, joints])))
    return float(np.abs(targets - p)[feet].max())


def _neighbours(kt: np.ndarray, k: int) -> tuple[int, int]:
    """The knots before and after knot ``k`` at other times (a boundary's two knots share a time)."""
    a = k - 1 if kt[k - 1] < kt[k] else max(k - 2, 0)
    b = k + 1 if kt[k + 1] > kt[k] else min(k + 2, len(kt) - 1)
    return a, b


def sketch(layout: Layout, robot: Robot, s_goal: np.ndarray, swing_height: float, dts: np.ndarray,
           terrain: Terrain = FLAT, s_start: np.ndarray | None = None,
           through_stance: bool = False) -> tuple[np.ndarray, dict]:  # fmt: skip
    """The initial guess ``y`` on ``layout`` with interval steps ``dts``, from ``s_start`` (default standing at the
    origin on the ground) to the goal pose ``s_goal`` (optimizer coordinates), swing feet lifted by ``swing_height``
    (a default if 0); on ``terrain`` the footholds on its surfaces and the base raised with the feet
    (:func:`onto_terrain`); ``through_stance``: see :func:`follow_feet`. Returns ``(y, footholds)``, the footholds
    ``{(foot, first phase): (x, y)}`` (empty on flat ground)."""
    r = robot
    s_stand = from_pinocchio(robot.q_stand) if s_start is None else s_start
    kt = layout.knot_times(dts)
    base = base_path(layout, s_stand, s_goal, kt)
    height = swing_height if swing_height > 0 else DEFAULT_SWING_HEIGHT
    targets = foot_targets(layout, robot, s_stand, base, kt, height)
    follow_feet(layout, s_stand, s_goal, base, targets, kt, through_stance)
    holds = {}
    if not terrain.flat:
        holds, support = onto_terrain(layout, targets, kt, height, terrain, robot.feet,
                                      terrain.inflated(foot_radius(robot)))  # fmt: skip
        # the base path starts at the start's height, on the surface the robot starts on: add what the support rises
        base[:, 2] += support.mean(axis=1) - support[0].mean()
    S = np.empty((layout.n_knots, layout.nv))
    S[:, 6:] = _postures(layout, r, base, targets, kt, s_stand[6:])
    S[:, :6] = base
    S[0] = s_stand
    Q = [to_pinocchio(s) for s in S]
    V = np.zeros((layout.n_knots, layout.nv))
    inner = [(k, *_neighbours(kt, k)) for k in range(1, layout.n_knots - 1)]
    inner = [(k, a, b) for k, a, b in inner if kt[b] > kt[a]]
    for k, a, b in inner:
        V[k] = pin.difference(r.model, Q[a], Q[b]) / (kt[b] - kt[a])
    # accelerations by the same differences: the torques (with least-squares contact forces) explain the sketched
    # motion, not only gravity. The defects' sum at the start about halves on jumps and walks; over the 24 shipped
    # and 26 minimal tasks (with the refinement's error-based growth bound, ocp.mesh.growth) mean iterations
    # 152 -> 128 and 84 -> 67, all accurate.
    A = np.zeros((layout.n_knots, layout.nv))
    for k, a, b in inner:
        A[k] = (V[b] - V[a]) / (kt[b] - kt[a])
    U = np.empty((layout.n_knots, layout.nu))
    lim = 0.95 * r.tau_limit
    for k in range(layout.n_knots):
        U[k] = np.clip(motion_torque(r, Q[k], layout.contact[k], V[k], A[k]), -lim, lim)
    S = np.array([from_pinocchio(q) for q in Q])
    S[:, 3:6] = base[:, 3:6]  # keep the unwrapped yaw of the path
    return np.concatenate([np.concatenate([S, V, U], axis=1).ravel(), dts]), holds
