"""The default initial guess around flight phases: the stance phases wind up in place unless that needs friction the
ground does not give; then the base moves through them at a speed that is continuous and piecewise linear."""

import dataclasses

import numpy as np

from pdircol.model.coordinates import from_pinocchio
from pdircol.ocp.guess import WIND_UP_FRICTION_SLACK, through_stance_progress, wind_up_progress
from pdircol.ocp.layout import Layout
from pdircol.ocp.task import parse_task
from pdircol.planner import build

FEET = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]


def _layout():
    return Layout([[int(c) for c in m] for m in ("1111", "0000", "1111")], (5, 8, 5), 18, 12)


def _progress(lay, dts):
    """A feet-like progress: 0 in the first stance, 0 -> 1 in the flight, 1 in the last."""
    kt = lay.knot_times(dts)
    ks = lay.phase_knots[1]
    a = np.zeros(lay.n_knots)
    a[ks] = (kt[ks] - kt[ks[0]]) / (kt[ks[-1]] - kt[ks[0]])
    a[lay.phase_knots[2]] = 1.0
    return a, kt


def test_through_stance_progress_has_continuous_speed_constant_accelerations_and_the_same_total():
    lay = _layout()
    dts = np.full(lay.n_intervals, 0.05)
    a, kt = _progress(lay, dts)
    b = through_stance_progress(lay, a, kt)
    (s0, fl, s2), T = lay.phase_knots, 0.2  # stance phases of 4 intervals of 0.05 s, a flight of 0.35 s
    assert b[0] == 0.0 and abs(b[-1] - 1.0) < 1e-12
    rate = np.diff(b[fl]) / np.diff(kt[fl])
    assert np.allclose(rate, rate[0])  # constant speed in the air
    # take-off: from rest, a constant acceleration to the flight's speed; the landing: back to rest
    assert abs(b[s0[-1]] - b[s0[0]] - 0.5 * rate[0] * T) < 1e-12
    assert abs(b[s2[-1]] - b[s2[0]] - 0.5 * rate[0] * T) < 1e-12
    assert np.allclose(np.diff(b[s0], 2), np.diff(b[s0], 2)[0]) and np.diff(b[s0], 2)[0] > 0
    # the flight's share of the way: 0.35 / (0.35 + 0.2 / 2 + 0.2 / 2)
    assert abs(b[fl[-1]] - b[fl[0]] - 0.35 / 0.55) < 1e-12
    # the wind-up keeps each stance's progress: back, then forward
    w = wind_up_progress(lay, a, kt)
    assert w[s0[-1]] == w[s0[0]] == 0.0 and w[s0].min() < 0.0
    # nothing moves in the air: both leave the progress alone
    still = np.zeros(lay.n_knots)
    assert np.array_equal(through_stance_progress(lay, still, kt), still)


def _jump(x):
    return parse_task({"name": "j", "robot": {"model": "hyq", "feet": FEET},
                       "phases": {"contacts": ["1111", "0000", "1111"]}, "goal": {"x": [x, float("inf")]},
                       "limits": {"torque": 120.0, "friction": 0.4}})  # fmt: skip


def test_a_long_jump_starts_moving_through_the_stance_where_winding_up_would_slip():
    robot, tr = build(_jump(0.5))
    mg = robot.mass * robot.gravity
    y = tr.initial_guess()
    wind_up = np.clip(tr._sketch()[0], tr.lb, tr.ub)
    assert tr.cone_violation(wind_up) > 2 * WIND_UP_FRICTION_SLACK * mg  # 0.29 m g beyond the cone
    assert tr.cone_violation(y) < 0.4 * tr.cone_violation(wind_up)  # 0.11 m g
    S = tr.split(y)[0]
    stance = tr.layout.phase_knots[0]
    assert np.all(np.diff(S[stance, 0]) >= -1e-9) and S[stance[-1], 0] > 0.05  # leaning forward at take-off
    # a short jump keeps the wind-up (within the cones): the guess is the wind-up sketch
    _, short = build(_jump(0.15))
    assert np.array_equal(short.initial_guess(), np.clip(short._sketch()[0], short.lb, short.ub))
    assert np.allclose(from_pinocchio(robot.q_stand)[6:], S[0, 6:])


def test_reaching_base_moves_the_base_only_as_far_as_the_stance_feet_need(hyq):
    from pdircol.model.coordinates import to_pinocchio
    from pdircol.model.posture import inverse_kinematics, reaching_base

    stand = from_pinocchio(hyq.q_stand)
    feet = hyq.foot_positions(hyq.q_stand)
    mask = np.array([True, True, True, False])
    targets = feet.copy()
    targets[0, 0] += 0.6  # the left front foot 60 cm ahead: beyond its leg at the standing base
    fixed = inverse_kinematics(hyq, stand[:6], targets, stand[6:])
    miss = np.abs(hyq.foot_positions(to_pinocchio(np.r_[stand[:6], fixed])) - targets)[mask].max()
    assert miss > 0.05
    base, joints = reaching_base(hyq, stand[:6], targets, stand[6:], mask)
    reached = hyq.foot_positions(to_pinocchio(np.r_[base, joints]))
    assert np.abs(reached - targets)[mask].max() < 2e-3
    assert 0.02 < base[0] - stand[0] < 0.6  # the base moved forward, less than the foot
    # feet within reach: the base stays (the pull towards the sketch wins once the feet are reached)
    base2, _ = reaching_base(hyq, stand[:6], feet, stand[6:], mask)
    assert np.abs(base2 - stand[:6]).max() < 1e-6


def test_a_quarter_turn_in_one_walk_cycle_keeps_every_stance_foot_within_reach():
    from pdircol.model.coordinates import to_pinocchio
    from pdircol.ocp.guess import REACH_TOLERANCE

    task = parse_task({"name": "t", "robot": {"model": "hyq", "feet": FEET},
                       "phases": {"contacts": ["1111", "1110", "1111", "1011", "1111", "1101", "1111", "0111",
                                               "1111"]},
                       "goal": {"x": 0.0, "y": 0.0, "yaw_deg": 90.0}, "limits": {"torque": 120.0, "friction": 0.4}})
    robot, tr = build(task)  # fmt: skip
    S = tr.split(tr.initial_guess())[0]
    lay = tr.layout
    P = np.array([robot.foot_positions(to_pinocchio(s)) for s in S])
    # every stance foot stays where it stood at the first knot of its stance, within the reach tolerance
    worst = 0.0
    for j in range(robot.nfeet):
        first = None
        for k in range(1, lay.n_knots):
            first = (first if first is not None else k) if lay.contact[k, j] else None
            if first is not None:
                worst = max(worst, float(np.abs(P[k, j] - P[first, j]).max()))
    assert worst < 2 * REACH_TOLERANCE
    yaw = np.degrees(S[:, 5])
    assert np.all(np.diff(yaw) > -2.0) and abs(yaw[-1] - 90.0) < 1e-6  # still a turn, smooth, to the goal


def test_the_guess_flies_each_flight_for_its_ballistic_arc():
    from pdircol.model.terrain import FLAT, Terrain
    from pdircol.ocp.guess import flight_time

    robot, tr = build(_jump(0.5))
    g, h = robot.gravity, robot.leg_height
    start = from_pinocchio(robot.q_stand)
    goal = start.copy()
    # in place (or turning): the pendulum time
    assert abs(flight_time(robot, FLAT, start, goal, 1) - np.sqrt(h / g)) < 1e-12
    # far: the 45 deg arc over the distance, split among the flights
    goal[0] = 1.0
    assert abs(flight_time(robot, FLAT, start, goal, 1) - np.sqrt(2.0 / g)) < 1e-12
    assert abs(flight_time(robot, FLAT, start, goal, 2) - np.sqrt(1.0 / g)) < 1e-12
    # onto a 0.15 m box under every final foot: the apex r = g T0^2 / 8 of the flat arc above the landing;
    # down from it: r above the take-off, then a fall of r + 0.15
    box = Terrain.from_dict({"boxes": [{"x": [0.5, 3.0], "y": [-1.0, 1.0], "height": 0.15}]})
    r = 2.0 / 8
    up, down = flight_time(robot, box, start, goal, 1), flight_time(robot, box, goal, start, 1)
    assert abs(up - down) < 1e-12 and abs(up - np.sqrt(2 * (r + 0.15) / g) - np.sqrt(2 * r / g)) < 1e-12
    # the guess's flight lasts it (the goal's target is x = 0.5); a task's [guess] dt keeps every step at its value
    lay = tr.layout
    assert abs(tr.initial_guess()[lay.dt_slice][lay.phase_intervals[1]].sum() - np.sqrt(1.0 / g)) < 1e-9
    _, tr2 = build(dataclasses.replace(_jump(0.5), guess={"dt": 0.05}))
    assert np.allclose(tr2.initial_guess()[lay.dt_slice][lay.phase_intervals[1]], 0.05)
