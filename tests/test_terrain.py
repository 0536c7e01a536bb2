"""Terrain: the model (heights, footholds, clearance field), the NLP's terrain constraints against finite
differences, bad terrain input, flat ground unchanged, and a plan over a gap checked against the true terrain."""

import dataclasses
import functools
import hashlib
import re
from pathlib import Path

import numpy as np
import pytest
from test_transcription import _fd_check

from pdircol.accuracy import terrain_penetration
from pdircol.errors import TaskError
from pdircol.model.coordinates import to_pinocchio
from pdircol.model.terrain import EDGE_MARGIN, SMOOTH_SHIFT, Box, Gap, Terrain
from pdircol.ocp.task import load_task, parse_task
from pdircol.planner import build

ROOT = Path(__file__).resolve().parents[1]
FEET = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]


def test_heights_regions_and_footholds():
    t = Terrain(boxes=(Box((0.3, 0.6), (-1.0, 1.0), 0.1), Box((0.6, 0.9), (-1.0, 1.0), 0.2)),
                gaps=(Gap((1.2, 1.5), (-np.inf, np.inf)),))  # fmt: skip
    np.testing.assert_array_equal(t.height([0.0, 0.4, 0.75, 1.3, 2.0], 0.0), [0.0, 0.1, 0.2, -np.inf, 0.0])
    assert t.surface(0.4, 0.0) == 0 and t.surface(0.0, 0.0) == -1 and t.surface(1.3, 0.0) is None
    r = t.region(0.45, 0.2)
    assert r.surface == 0 and r.x == (0.3 + EDGE_MARGIN, 0.6 - EDGE_MARGIN) and r.height == 0.1
    g = t.region(1.0, 0.0)  # ground between the stairs and the gap: bounded by both
    assert g.surface == -1 and g.x == (0.9 + EDGE_MARGIN, 1.2 - EDGE_MARGIN)
    assert t.region(1.3, 0.0) is None
    x, y = t.nearest_foothold(1.25, 0.0)  # in the gap: the nearest foothold beside it
    assert x == pytest.approx(1.2 - EDGE_MARGIN) and y == 0.0


def test_clearance_field_covers_the_terrain_and_has_its_gradient():
    t = Terrain(boxes=(Box((0.3, 0.6), (-0.2, 0.2), 0.15), Box((0.6, 0.8), (-0.2, 0.2), 0.05)))
    x, y = np.meshgrid(np.linspace(0.0, 1.0, 201), np.linspace(-0.4, 0.4, 81))
    h, hx, hy = t.clearance_height(x, y)
    true = t.height(x, y)
    assert np.all(h >= true - 1e-4 * 0.15)  # covers every box (indicator >= 0.9998 on it)
    open_ground = (x < 0.3 - 2 * SMOOTH_SHIFT) | (x > 0.8 + 2 * SMOOTH_SHIFT)
    assert np.abs(h[open_ground]).max() < 1e-5  # (nearly) 0 away from the boxes
    eps = 1e-7
    px, py = np.array([0.29, 0.31, 0.605, 0.45]), np.array([0.0, 0.19, -0.21, 0.2])
    _, gx, gy = t.clearance_height(px, py)
    fx = (t.clearance_height(px + eps, py)[0] - t.clearance_height(px - eps, py)[0]) / (2 * eps)
    fy = (t.clearance_height(px, py + eps)[0] - t.clearance_height(px, py - eps)[0]) / (2 * eps)
    np.testing.assert_allclose(gx, fx, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(gy, fy, rtol=1e-5, atol=1e-6)


def test_ramps_heights_normals_and_clearance():
    t = parse_task(_doc(ramps=[{"x": [0.5, 1.5], "y": [-1, 1], "z": [0.0, 0.2]}])).terrain
    (r,) = t.boxes
    assert r.rise == 0.2 and r.slope == pytest.approx(0.2)
    np.testing.assert_allclose(t.height([0.4, 0.5, 1.0, 1.5], 0.0), [0.0, 0.0, 0.1, 0.2])
    R = t.surface_frame([0.0, 1.0], 0.0)
    np.testing.assert_allclose(R[0, :, 2], [0, 0, 1])
    np.testing.assert_allclose(R[1, :, 2], np.array([-0.2, 0, 1]) / np.hypot(0.2, 1))
    np.testing.assert_allclose(R[1].T @ R[1], np.eye(3), atol=1e-15)
    reg = t.region(1.0, 0.0)
    assert reg.slope == pytest.approx(0.2) and reg.height_at(1.2) == pytest.approx(0.14)
    x = np.linspace(0.0, 2.0, 401)
    assert np.all(t.clearance_height(x, np.zeros_like(x))[0] >= t.height(x, 0.0) - 1e-4 * 0.2)
    assert Terrain.from_dict(t.as_dict()) == t
    with pytest.raises(TaskError, match="heights of the top at both ends"):
        parse_task(_doc(ramps=[{"x": [0.5, 1.5], "y": [-1, 1], "z": 0.2}]))


def test_ramp_constraints_match_finite_differences():
    """The cones about the ramp's normal, the slanted guard and stance planes."""
    doc = _doc(ramps=[{"x": [0.5, 2.0], "y": [-1.0, 1.0], "z": [0.0, 0.26]}])
    tr, _ = _fd_check(parse_task(doc), {"friction_knot", "friction_mid", "guard", "penetration", "foothold",
                                        "impulse_friction"})
    assert any(r.slope for r in tr.task.footholds.values())


def test_ramps_along_y():
    """A ramp rising along y (a side slope): heights, normals, regions, clearance, the file round trip, and the
    constraints on its plane (cones about its normal, guard, stance) against finite differences, the robot
    starting on it rolled with it."""
    t = parse_task(_doc(ramps=[{"x": [-1.5, 2.5], "y": [-1.0, 1.0], "z": [0.0, 0.4], "along": "y"}])).terrain
    (r,) = t.boxes
    assert r.axis == 1 and r.slope == pytest.approx(0.2) and r.gradient == (0.0, pytest.approx(0.2))
    np.testing.assert_allclose(t.height(0.3, [-1.0, 0.0, 1.0]), [0.0, 0.2, 0.4])
    np.testing.assert_allclose(t.surface_frame(0.3, 0.0)[:, 2], np.array([0, -0.2, 1]) / np.hypot(0.2, 1))
    reg = t.region(0.3, 0.1)
    assert reg.slope == 0.0 and reg.slope_y == pytest.approx(0.2)
    assert reg.height_at(5.0, 0.5) == pytest.approx(0.3) and reg.offset == pytest.approx(0.2)
    y = np.linspace(-1.2, 1.2, 241)
    assert np.all(t.clearance_height(np.full_like(y, 0.3), y)[0] >= t.height(0.3, y) - 1e-4 * 0.4)
    assert Terrain.from_dict(t.as_dict()) == t and t.as_dict()["ramps"][0]["along"] == "y"
    with pytest.raises(TaskError, match="rises along") as e:
        parse_task(_doc(ramps=[{"x": [0, 1], "y": [-1, 1], "z": [0, 0.2], "along": "z"}]))
    assert e.value.field == "terrain.ramps[0].along"
    doc = _doc(ramps=[{"x": [-1.5, 2.5], "y": [-1.0, 1.0], "z": [0.0, 0.4], "along": "y"}])
    tr, _ = _fd_check(parse_task(doc), {"friction_knot", "friction_mid", "guard", "penetration", "foothold",
                                        "impulse_friction", "liftoff_tangential"})
    assert all(rg.slope_y == pytest.approx(0.2) for rg in tr.task.footholds.values())


def _doc(**terrain):
    return {"name": "t", "robot": {"model": "hyq", "feet": FEET},
            "phases": {"contacts": ["1111", "1001", "0000", "1111"], "nodes": 8},
            "goal": {"x": [0.3, float("inf")]}, "limits": {"torque": 120.0}, "terrain": terrain}  # fmt: skip


def test_terrain_constraints_match_finite_differences():
    doc = _doc(boxes=[{"x": [0.55, 0.7], "y": [-1.0, 1.0], "height": 0.05}])
    task = parse_task(doc)
    tr, _ = _fd_check(task, {"clearance", "clearance_mid", "guard", "guard_approach", "foothold", "penetration"})
    assert tr.task.footholds is not None


@pytest.mark.parametrize("terrain, field, message", [
    ({"boxes": [{"x": [0.3, 0.6], "y": [-1, 1], "height": 0.1}, {"x": [0.5, 0.9], "y": [-1, 1], "height": 0.2}]},
     "terrain.boxes[1]", "overlaps boxes[0]"),
    ({"boxes": [{"x": [0.3], "y": [-1, 1], "height": 0.1}]}, "terrain.boxes[0].x", "expected [lo, hi]"),
    ({"boxes": [{"x": [0.3, 0.6], "y": [-1, 1]}]}, "terrain.boxes[0].height", "give the height"),
    ({"boxes": {"x": [0.3, 0.6]}}, "terrain.boxes", "give a list of tables"),
    ({"stairs": []}, "terrain.stairs", "unknown key"),
    ({"gaps": [{"x": [0.6, 0.2]}]}, "terrain.gaps[0].x", "must be below"),
])  # fmt: skip
def test_bad_terrain_input_names_the_field(terrain, field, message):
    with pytest.raises(TaskError, match=re.escape(message)) as exc:
        parse_task(_doc(**terrain))
    assert exc.value.field == field


@pytest.mark.parametrize("terrain, message", [
    ({"gaps": [{"x": [0.3, 0.45]}]}, "lf_foot .* has no surface under it"),  # a front foot over the gap
    ({"boxes": [{"x": [0.3, 0.5], "y": [-1, 1], "height": 0.1}]}, "surfaces of different heights"),
    ({"gaps": [{"x": [0.45, 5.0]}]}, "no surface under lf_foot at the goal"),  # nothing to land on ahead
])  # fmt: skip
def test_start_over_a_gap_and_a_goal_without_ground_are_rejected(terrain, message):
    with pytest.raises(TaskError, match=message):
        build(parse_task(_doc(**terrain)))


def test_in_foothold_region_agrees_with_the_regions():
    """The vectorised test of :meth:`Terrain.in_foothold_region` against :meth:`Terrain.region` point by point."""
    t = Terrain(boxes=(Box((0.3, 0.6), (-1.0, 1.0), 0.1), Box((0.6, 0.9), (-0.5, 0.5), 0.2, 0.05)),
                gaps=(Gap((1.2, 1.5), (-np.inf, np.inf)),))  # fmt: skip
    rng = np.random.default_rng(3)
    px, py = rng.uniform(-0.2, 1.8, 2000), rng.uniform(-1.2, 1.2, 2000)
    ok = t.in_foothold_region(px, py)
    for x, y, k in zip(px, py, ok, strict=True):
        r = t.region(float(x), float(y))
        inside = r is not None and r.x[0] <= x <= r.x[1] and r.y[0] <= y <= r.y[1]
        assert k == inside, (x, y)
    assert 0.2 < ok.mean() < 0.9


def _walk(gap_x, goal_x):
    return parse_task({"name": "w", "robot": {"model": "hyq", "feet": FEET},
                       "phases": {"contacts": ["1111", "1110", "1111", "1011", "1111", "1101", "1111", "0111", "1111"]},
                       "goal": {"x": goal_x, "y": 0.0, "yaw_deg": 0.0}, "limits": {"torque": 120.0, "friction": 0.5},
                       "terrain": {"gaps": [{"x": gap_x}]}})  # fmt: skip


def test_the_goal_moves_where_its_final_feet_have_a_surface():
    """The final joints are the standing ones, so the final feet move rigidly with the base. A walk to x >= 0.15
    before a gap at x = 0.57 would put the front feet at x = 0.52, inside the gap's edge margin: the guess's goal moves
    on (to where the front feet stand beyond the gap), instead of a problem IPOPT took its 1000 iterations (88 s) to
    fail on; an equality goal there is a one-line error."""
    robot, tr = build(_walk([0.57, 0.75], [0.15, float("inf")]))
    target = tr.bounds.goal_target
    feet = robot.foot_positions(to_pinocchio(target))
    assert np.all(tr.task.terrain.in_foothold_region(feet[:, 0], feet[:, 1]))
    assert feet[:2, 0].min() >= 0.75 + EDGE_MARGIN - 1e-9 and target[0] == pytest.approx(0.445, abs=0.006)
    assert target[1] == 0.0 and "the guess's goal is at x=0.44" in tr.bounds.notes[0]
    _, tr = build(_walk([0.70, 0.75], [0.15, float("inf")]))  # room before the gap: the goal stays where it was
    assert tr.bounds.notes == [] and tr.bounds.goal_target[0] == pytest.approx(0.15)
    with pytest.raises(TaskError, match=r"no surface under lf_foot at the goal .* nor with the base anywhere") as e:
        build(_walk([0.57, 0.75], 0.15))
    assert e.value.field == "goal"


def test_flat_ground_is_bit_for_bit_what_it_was():
    """The NLP of two shipped flat tasks against values stored before terrain existed (the initial guess's torques
    changed since, on purpose: from a quasi-static balance to the inverse dynamics of the sketched motion; the
    midpoint joint-velocity limits, the impulses' cones and the lift-off's tangential forces came later, as the last
    rows: the stored rows are the ones before them). Bit for bit up to the last bits of round-off that numpy's own
    builds move (2.4.6 moved some guess entries by 4e-15): every value agrees to 1e-12."""
    ref = np.load(ROOT / "tests" / "data" / "flat_reference.npz")
    same = functools.partial(np.testing.assert_allclose, rtol=1e-12, atol=1e-12)
    for name in ("jump_forward", "trot"):
        task = load_task(ROOT / "tasks" / f"{name}.toml")
        # the stored guess's flight of 0.05 s steps (now ocp.guess.flight_time unless [guess] dt is given)
        _, tr = build(dataclasses.replace(task, guess={"dt": 0.05}))
        y0, lay = tr.initial_guess(), tr.layout
        torque = np.zeros(len(y0), dtype=bool)
        torque[lay.w_cols[:, lay.nx :].ravel()] = True
        same(y0[~torque], ref[f"{name}_y0"][~torque])
        y0 = ref[f"{name}_y0"]
        free = tr.lb < tr.ub
        free[lay.v_idx(lay.n_knots - 1)] = np.arange(lay.nv) < 6  # the stored point's: its final joint speeds were
        y = y0 + 1e-3 * np.random.default_rng(0).standard_normal(len(y0)) * free  # fixed (now the base's is)
        st = tr.constraint_structure()
        m = len(ref[f"{name}_lo"])
        later = {"joint_velocity_mid", "impulse_friction", "liftoff_tangential"}
        assert set(st.names[m:]) == later and not later & set(st.names[:m])
        nnz = int(np.sum(st.rows < m))
        assert np.all(st.rows[:nnz] < m)  # the new rows' nonzeros come last too
        rows, cols = st.rows[:nnz], st.cols[:nnz]
        digest = hashlib.sha1(rows.astype(np.int64).tobytes() + cols.astype(np.int64).tobytes()).hexdigest()
        assert digest == str(ref[f"{name}_structure_sha1"])
        same(st.lo[:m], ref[f"{name}_lo"])
        same(st.hi[:m], ref[f"{name}_hi"])
        same(tr.constraint_values(y)[:m], ref[f"{name}_g"])
        J = tr.constraint_jacobian(y)[:nnz]
        same([np.linalg.norm(J), np.abs(J).sum(), np.abs(J).max()], ref[f"{name}_jacobian_norms"])


@pytest.mark.slow
def test_jump_over_the_gap_lands_beyond_it_and_stays_on_the_terrain(tmp_path):
    from pdircol import rundir
    from pdircol.planner import plan

    p = plan(load_task(ROOT / "tasks" / "jump_over_gap.toml"), out=tmp_path, progress=False)
    assert p.ok
    c = p.report["checks"]
    assert c["foot_on_surface_error_max_m"] <= 1e-3
    assert c["penetration_max"] <= 2e-4 and c["penetration_max_dense"] <= 2e-4
    assert c["swing_clearance_min_m"] >= -2e-4
    feet = p.robot.foot_positions(p.trajectory.q[-1])
    gap = p.task.terrain.gaps[0]
    assert np.all(feet[:, 0] >= gap.x[1] + EDGE_MARGIN - 1e-3)  # all four feet beyond the gap and its margin
    assert rundir.read_plan(tmp_path).terrain == p.task.terrain  # kept in trajectory.npz
    assert [f["surface"] for f in p.report["footholds"]] == [-1] * 8 and p.report["terrain"]["gaps"]
    # between the collocation points too; a negative control: a box put where the feet flew afterwards
    assert terrain_penetration(p.trajectory).max() <= 2e-4
    in_the_way = dataclasses.replace(p.trajectory, terrain=Terrain(boxes=(Box((-0.3, 0.3), (-1.0, 1.0), 0.3),)))
    assert terrain_penetration(in_the_way).max() > 0.05
    from pdircol.tracking import track
    from pdircol.viz.viewer import write_viewer

    m = track(tmp_path, progress=False, plot=False)  # MuJoCo with the ground tiled around the gap
    assert not m["fell"] and m["base_pos_err_final_m"] <= 0.05
    assert '"group":"terrain"' in write_viewer(tmp_path, fps=10).read_text()


def test_start_pose_moves_the_robot_and_stands_it_on_the_surface_under_it():
    doc = _doc(boxes=[{"x": [1.0, 3.0], "y": [-2.0, 2.0], "height": 0.1}])
    doc["start"] = {"x": 2.0, "y": -0.5, "yaw_deg": 90.0}
    robot, tr = build(parse_task(doc))
    lay = tr.layout
    s0 = tr.lb[lay.s_idx(0)]
    np.testing.assert_array_equal(s0, tr.ub[lay.s_idx(0)])
    assert s0[0] == 2.0 and s0[1] == -0.5 and s0[5] == pytest.approx(np.pi / 2)
    assert s0[2] == pytest.approx(robot.q_stand[2] + 0.1)  # on the box
    S = tr.split(tr.initial_guess())[0]
    from pdircol.model.coordinates import to_pinocchio

    feet = robot.foot_positions(to_pinocchio(S[0]))
    np.testing.assert_allclose(feet[:, 2], 0.1, atol=1e-9)
    with pytest.raises(TaskError, match="start.yaw_deg"):
        parse_task({**doc, "start": {"yaw_deg": "north"}})


@pytest.mark.parametrize("along", ["x", "y"])
def test_start_on_a_ramp_stands_tilted_with_it_and_the_guess_keeps_its_height(along):
    """On a ramp the standing pose tilts with the plane (joints unchanged, base over the requested x, y, yaw
    kept): every foot on the ramp; the guess's base stays at standing height over its feet (not raised twice)."""
    import pinocchio as pin

    rise = 3.0 * np.tan(np.radians(12.0))
    doc = _doc(ramps=[{"x": [-1.5, 1.5], "y": [-1.5, 1.5], "z": [0.0, rise], "along": along}])
    doc["start"] = {"x": 0.1, "y": 0.2, "yaw_deg": 30.0}
    robot, tr = build(parse_task(doc))
    s0 = tr.lb[tr.layout.s_idx(0)]
    q0 = to_pinocchio(s0)
    feet = robot.foot_positions(q0)
    terrain = tr.task.terrain
    np.testing.assert_allclose(feet[:, 2], terrain.height(feet[:, 0], feet[:, 1]), atol=1e-9)
    assert s0[0] == pytest.approx(0.1) and s0[1] == pytest.approx(0.2)
    np.testing.assert_array_equal(s0[6:], robot.q_stand[7:])
    normal = pin.Quaternion(q0[3:7]).toRotationMatrix()[:, 2]
    np.testing.assert_allclose(normal, terrain.surface_frame(0.1, 0.2)[:, 2], atol=1e-12)  # base z = the normal
    heading = pin.Quaternion(q0[3:7]).toRotationMatrix()[:, 0]
    assert np.degrees(np.arctan2(heading[1], heading[0])) == pytest.approx(30.0, abs=1e-9)
    # the guess with 0.05 s steps, its flight 0.1 s (ocp.guess.flight_time's arc would rise 0.05 m above the start)
    _, tr = build(dataclasses.replace(parse_task(doc), guess={"dt": 0.05}))
    S = tr.split(tr.initial_guess())[0]
    lifted = S[:, 2] - terrain.height(S[:, 0], S[:, 1])
    assert np.all(np.abs(lifted - lifted[0]) < 0.05)  # no knot raised by the ramp's height again (0.17 here)


@pytest.mark.parametrize("ramp, message", [
    ({"x": [0.0, 1.5], "z": [0.0, 0.3]}, "surfaces of different heights or slopes"),  # front feet on it only
    ({"x": [-1.0, 0.43], "z": [0.0, 0.25]}, "[lr]f_foot .* off its plane"),  # tilted, the front feet pass its top
])  # fmt: skip
def test_a_start_across_a_ramps_edge_is_rejected(ramp, message):
    with pytest.raises(TaskError, match=message) as exc:
        build(parse_task(_doc(ramps=[{"y": [-1.0, 1.0], **ramp}])))
    assert exc.value.field == "terrain"


@pytest.mark.slow
def test_a_trot_from_a_ramp_is_accurate_and_stays_on_it():
    doc = _doc(ramps=[{"x": [-1.0, 2.0], "y": [-1.0, 1.0], "z": [0.0, 0.529]}])  # 10 deg
    doc["phases"] = {"contacts": ["1111", "1001", "0110", "1001", "0110", "1111"]}
    doc["goal"] = {"x": [0.3, np.inf], "y": 0.0, "yaw_deg": 0.0}
    from pdircol.planner import plan

    p = plan(parse_task(doc), progress=False)
    assert p.ok
    c = p.report["checks"]
    assert c["foot_on_surface_error_max_m"] <= 1e-3
    assert c["penetration_max"] <= 2e-4 and c["penetration_max_dense"] <= 2e-4


def test_a_trot_along_a_side_slope_is_accurate_stays_on_it_and_tracks():
    """tasks/trot_side_slope: a ramp rising along y (10 deg); the robot starts rolled with it, plans accurately with
    its feet on the plane, its cones about the normal, and tracks on the same prism in MuJoCo."""
    import pinocchio as pin

    from pdircol.planner import plan
    from pdircol.tracking import track

    p = plan(load_task(ROOT / "tasks" / "trot_side_slope.toml"), progress=False)
    assert p.ok
    c = p.report["checks"]
    assert c["foot_on_surface_error_max_m"] <= 1e-3 and c["friction_cone_margin_min"] >= -1e-6
    assert c["penetration_max_dense"] <= 2e-4
    roll = pin.rpy.matrixToRpy(pin.Quaternion(p.trajectory.q[0, 3:7]).toRotationMatrix())[0]
    assert np.degrees(roll) == pytest.approx(np.degrees(np.arctan(0.53 / 3.0)), abs=1e-6)  # base z on the normal
    m = track(p, progress=False, plot=False)
    assert not m["fell"] and m["base_pos_err_final_m"] < 0.02


def test_friction_per_surface_reaches_the_cones_the_checks_and_the_simulator():
    import mujoco

    from pdircol.model.friction import smoothed_cone
    from pdircol.ocp.footholds import stance_friction
    from pdircol.sim.mujoco_model import build_sim_model

    doc = _doc(boxes=[{"x": [0.55, 1.5], "y": [-1.0, 1.0], "height": 0.05, "friction": 0.2}], friction=0.6)
    task = parse_task(doc)
    t = task.terrain
    assert t.friction_of(0, 0.4) == 0.2 and t.friction_of(-1, 0.4) == 0.6 and t.min_friction(0.4) == 0.2
    assert Terrain.from_dict(t.as_dict()) == t
    robot, tr = build(task)
    lay, fp = tr.layout, tr.task.footholds
    mu = stance_friction(lay, tr.task)
    for p, mask in enumerate(lay.contacts):  # each stance foot's coefficient is that of its assigned surface
        expect = [0.2 if fp[max((r for r in fp if r[0] == j and r[1] <= p), key=lambda r: r[1])].surface == 0
                  else 0.6 for j in np.flatnonzero(mask)]  # fmt: skip
        np.testing.assert_array_equal(mu[p], expect)
    assert 0.2 in np.concatenate(mu) and 0.6 in np.concatenate(mu)  # the landing feet stand on the box
    ev = tr.evaluator.evaluate(tr.initial_guess(), False)
    rows = dict((name, g) for name, g, *_ in tr.constraint_blocks(tr.initial_guess(), False))
    p = len(lay.contacts) - 1
    f = ev.lamK[p].reshape(len(ev.lamK[p]), -1, 3)
    np.testing.assert_allclose(rows["friction_knot"], smoothed_cone(f[-1], mu[p])[0])  # the last knot's block
    sim = build_sim_model(robot, terrain=t)  # the box's top with its own coefficient, the ground with the terrain's
    box = sim.model.geom("terrain_box_0")
    assert box.friction[0] == pytest.approx(0.2) and box.priority[0] == 1
    assert sim.model.geom("floor").friction[0] == pytest.approx(0.6)
    with pytest.raises(TaskError, match=re.escape("terrain.boxes[0].friction")):
        parse_task(_doc(boxes=[{"x": [0.55, 1.5], "y": [-1, 1], "height": 0.05, "friction": -1}]))
    assert mujoco  # the simulator is importable here


def test_turned_boxes_and_ramps_heights_normals_regions_and_clearance():
    """A ramp turned 30 deg about its centre: heights along its own axis, the gradient turned with it, the normal,
    its foothold region in its own frame, the ground's region beside it, the nearest foothold, the clearance field
    (covers it, gradient against finite differences), the file round trip; yaw 0 is the axis-aligned box."""
    yaw = np.radians(30.0)
    t = parse_task(_doc(ramps=[{"x": [0.4, 1.0], "y": [-0.5, 0.5], "z": [0.0, 0.15], "yaw_deg": 30.0}])).terrain
    (b,) = t.boxes
    assert b.yaw == pytest.approx(yaw) and b.centre == (0.7, 0.0)
    axis = np.array([np.cos(yaw), np.sin(yaw)])
    d = np.array([-0.29, 0.0, 0.25, 0.29, 0.31])
    P = np.array(b.centre) + d[:, None] * axis  # along the ramp's own x through its centre
    np.testing.assert_allclose(t.height(P[:, 0], P[:, 1]), [0.0025, 0.075, 0.1375, 0.1475, 0.0])  # 0.31: off it
    np.testing.assert_allclose(b.gradient, 0.25 * axis)  # the slope 0.15 / 0.6, uphill along the turned x
    n = t.surface_frame(*b.centre)[:, 2]
    np.testing.assert_allclose(n, np.array([-0.25 * axis[0], -0.25 * axis[1], 1.0]) / np.hypot(0.25, 1.0))
    r = t.region(*b.centre)
    assert r.surface == 0 and r.yaw == pytest.approx(yaw) and r.x == (0.4 + EDGE_MARGIN, 1.0 - EDGE_MARGIN)
    for p in P[:4]:  # the region's plane is the true top
        assert r.height_at(*p) == pytest.approx(float(t.height(*p)))
    g = t.region(0.0, 0.0)  # the ground before the ramp: bounded in the ramp's frame by its near edge
    assert g.surface == -1 and g.yaw == pytest.approx(yaw) and g.x[1] == pytest.approx(0.4 - EDGE_MARGIN)
    x, y = t.nearest_foothold(*(np.array(b.centre) - 0.28 * axis))  # just inside the low edge: into the margin
    ux, _ = b.local(x, y)
    assert ux == pytest.approx(0.4 + EDGE_MARGIN) and t.in_foothold_region(x, y)
    xs, ys = np.meshgrid(np.linspace(0.0, 1.4, 141), np.linspace(-0.7, 0.7, 141))
    h, hx, hy = t.clearance_height(xs, ys)
    assert np.all(h >= np.maximum(t.height(xs, ys), 0.0) - 1e-4 * 0.15)
    eps, px, py = 1e-7, np.array([0.69, 0.45, 0.9, 0.7]), np.array([-0.58, 0.3, 0.1, 0.0])
    _, gx, gy = t.clearance_height(px, py)
    fx = (t.clearance_height(px + eps, py)[0] - t.clearance_height(px - eps, py)[0]) / (2 * eps)
    fy = (t.clearance_height(px, py + eps)[0] - t.clearance_height(px, py - eps)[0]) / (2 * eps)
    np.testing.assert_allclose(gx, fx, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(gy, fy, rtol=1e-5, atol=1e-6)
    assert Terrain.from_dict(t.as_dict()) == t and t.as_dict()["ramps"][0]["yaw_deg"] == pytest.approx(30.0)
    level = Box((0.4, 1.0), (-0.5, 0.5), 0.1, yaw=0.0)
    assert level.local(0.3, 0.2) == (0.3, 0.2) and level.gradient == (0.0, 0.0)


def test_turned_box_constraints_match_finite_differences():
    """The foothold rows in a turned box's frame (landing on it), guards, clearance and stance on it."""
    doc = _doc(boxes=[{"x": [0.55, 1.8], "y": [-0.6, 0.6], "height": 0.05, "yaw_deg": 25.0}])
    tr, _ = _fd_check(parse_task(doc), {"foothold", "guard", "guard_approach", "clearance", "clearance_mid",
                                        "penetration"})
    assert any(r.yaw and r.surface == 0 for r in tr.task.footholds.values())


@pytest.mark.parametrize("boxes, ok", [
    # axis-aligned bounding rectangles overlap, the turned boxes do not
    ([{"x": [0.0, 1.0], "y": [-0.1, 0.1], "yaw_deg": 45}, {"x": [0.75, 1.0], "y": [0.6, 0.8]}], True),
    # they do
    ([{"x": [0.0, 1.0], "y": [-0.1, 0.1], "yaw_deg": 45}, {"x": [0.55, 0.75], "y": [0.0, 0.2]}], False),
])  # fmt: skip
def test_overlap_of_turned_boxes_is_what_they_cover(boxes, ok):
    boxes = [dict(e, height=0.05 * (i + 1)) for i, e in enumerate(boxes)]
    doc = _doc(boxes=boxes)
    doc["phases"]["contacts"] = ["1111"]
    doc["start"] = {"x": -3.0}
    if ok:
        assert len(parse_task(doc).terrain.boxes) == 2
    else:
        with pytest.raises(TaskError, match="overlaps boxes"):
            parse_task(doc)


def test_a_bad_yaw_names_its_field():
    for bad, message in ((float("inf"), "finite angle"), (float("nan"), "expected a number"), ("30", "a number")):
        with pytest.raises(TaskError, match=message) as e:
            parse_task(_doc(boxes=[{"x": [0.5, 1.0], "y": [-1, 1], "height": 0.1, "yaw_deg": bad}]))
        assert e.value.field == "terrain.boxes[0].yaw_deg"


def test_turned_boxes_in_the_simulator_are_the_planners():
    """MuJoCo's turned box and ramp: rays from above hit them at the planner's heights (the floor's offset under the
    foot spheres aside)."""
    import mujoco

    from pdircol.model.robot import load_robot
    from pdircol.sim.mujoco_model import build_sim_model

    t = parse_task(_doc(boxes=[{"x": [1.5, 2.0], "y": [-0.3, 0.3], "height": 0.1, "yaw_deg": 35.0}],
                        ramps=[{"x": [2.5, 3.5], "y": [-0.5, 0.5], "z": [0.0, 0.2], "yaw_deg": -20.0}])).terrain
    sim = build_sim_model(load_robot("hyq", FEET), terrain=t)
    m, d = sim.model, mujoco.MjData(sim.model)
    mujoco.mj_forward(m, d)
    rng = np.random.default_rng(3)
    pts = np.concatenate([rng.uniform([1.4, -0.5], [2.1, 0.5], (60, 2)), rng.uniform([2.3, -0.8], [3.7, 0.8], (60, 2))])
    geomid = np.zeros(1, dtype=np.int32)
    robot_body = m.geom_bodyid
    for x, y in pts:
        h = float(t.height(x, y))
        if not np.isfinite(h):
            continue
        dist = mujoco.mj_ray(m, d, np.array([x, y, 2.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
        assert robot_body[geomid[0]] == 0  # a world geom: terrain or floor
        assert 2.0 - dist - sim.floor_height == pytest.approx(h, abs=1e-6), (x, y)


def test_a_trot_onto_a_turned_platform_is_accurate_stays_on_it_and_tracks():
    """tasks/trot_onto_turned_platform: the platform's edge at 30 deg to the path; the front feet land on it inside
    its margin in its own frame, the hind feet before its edge, and the plan tracks on the same turned box."""
    from pdircol.planner import plan
    from pdircol.tracking import track

    p = plan(load_task(ROOT / "tasks" / "trot_onto_turned_platform.toml"), progress=False)
    assert p.ok
    c = p.report["checks"]
    assert c["foot_on_surface_error_max_m"] <= 1e-3 and c["penetration_max_dense"] <= 2e-4
    (b,) = p.task.terrain.boxes
    on_it = [r for r in p.task.footholds.values() if r.surface == 0]
    assert len(on_it) >= 2 and all(r.yaw == pytest.approx(np.radians(30.0)) for r in on_it)
    P = p.trajectory.robot.foot_positions(p.trajectory.q[-1])
    ux, uy = b.local(P[:2, 0], P[:2, 1])  # the front feet at the end: on the platform, the margin kept
    assert np.all(ux >= b.x[0] + EDGE_MARGIN - 1e-3) and np.all(np.abs(P[:2, 2] - b.height) < 1e-3)
    m = track(p, progress=False, plot=False)
    assert not m["fell"] and m["base_pos_err_final_m"] < 0.02


def _standing_feet(x=0.0, y=0.0):
    from pdircol.model.robot import load_robot

    robot = load_robot("hyq", FEET, torque_limit=120.0)
    q = robot.q_stand.copy()
    q[0], q[1] = x, y
    return robot.foot_positions(q)


def test_placement_error_of_the_rigid_final_feet():
    """The final feet keep the standing joints: on one plane, or two feet on a ramp and two on the ground with the
    pair across the ramp's slope (a pitched base), they fit (0); three on the ground and one on a 5 cm box, or the
    front pair on a ramp turned against the fixed heading, do not (more than the tolerance)."""
    from pdircol.ocp.footholds import PLACEMENT_TOLERANCE, placement_error

    here = np.zeros((1, 2))
    feet = _standing_feet()
    assert placement_error(Terrain(), feet, here)[0] < 1e-12
    ramp = Terrain(boxes=(Box((0.2, 2.0), (-1.0, 1.0), 0.0, 0.2),))
    assert placement_error(ramp, feet, here)[0] < 1e-9  # front on the ramp, hind on the ground: pitched
    step = Terrain(boxes=(Box((0.3, 1.0), (-1.0, 0.0), 0.05),))  # under the right front foot only
    assert placement_error(step, feet, here)[0] > 5 * PLACEMENT_TOLERANCE
    turned = Terrain(boxes=(Box((0.2, 2.2), (-1.0, 1.0), 0.0, 0.2, yaw=np.radians(-20.0)),))
    P = feet[:, :2]
    assert np.all(turned.boxes[0].contains(P[:2, 0], P[:2, 1])) and not np.any(turned.boxes[0].contains(P[2:, 0],
                                                                                                       P[2:, 1]))
    assert placement_error(turned, feet, here)[0] > PLACEMENT_TOLERANCE
    gap = Terrain(gaps=(Gap((0.3, 0.5), (-np.inf, np.inf)),))
    assert placement_error(gap, feet, here)[0] == np.inf


def test_the_goal_moves_where_the_rigid_final_feet_can_stand():
    """A trot to x >= 0.4 that would end with three feet on the ground and the right front one on a 5 deg ramp
    turned -20 deg (or the front pair on it): the guess's goal moves on to where all four fit; with the ramp out of
    reach of the search, a one-line error naming the goal (instead of 1000 iterations, 47 s, infeasible)."""
    doc = {"name": "t", "robot": {"model": "hyq", "feet": FEET},
           "phases": {"contacts": ["1111", "1001", "0110", "1001", "0110", "1111"]},
           "goal": {"x": [0.4, float("inf")], "y": 0.0, "yaw_deg": 0.0}, "limits": {"torque": 120.0},
           "terrain": {"ramps": [{"x": [0.8, 2.8], "y": [-0.8, 0.8], "z": [0.0, 0.175], "yaw_deg": -20}]}}  # fmt: skip
    from pdircol.ocp.footholds import PLACEMENT_TOLERANCE, placement_error

    robot, tr = build(parse_task(doc))
    target = tr.bounds.goal_target
    assert target[0] > 1.0 and "cannot put all final feet" in tr.bounds.notes[0]
    level = target.copy()
    level[3:5] = 0.0
    assert placement_error(tr.task.terrain, robot.foot_positions(to_pinocchio(level)), np.zeros((1, 2)))[0] <= \
        PLACEMENT_TOLERANCE  # fmt: skip
    doc["goal"]["x"] = [0.4, 0.6]
    with pytest.raises(TaskError, match="keep the standing pose's joints") as e:
        build(parse_task(doc))
    assert e.value.field == "goal"


def test_the_viewer_draws_a_turned_box_and_ramp_where_they_are():
    """The viewer's unit cube placed for a turned box has its top corners at the box's corners; a turned ramp's
    prism its vertices at the ramp's corners and heights."""
    from pdircol.model import meshes
    from pdircol.viz.viewer import _terrain_blocks

    t = parse_task(_doc(boxes=[{"x": [1.5, 2.0], "y": [-0.3, 0.3], "height": 0.1, "yaw_deg": 35.0}],
                        ramps=[{"x": [2.5, 3.5], "y": [-0.5, 0.5], "z": [0.0, 0.2], "yaw_deg": -20.0}])).terrain
    box, ramp = t.boxes
    (placement, _), = _terrain_blocks(t)
    R, p = placement[:9].reshape(3, 3).T, placement[9:]
    unit = np.array([[-0.5, -0.5, 0.5], [0.5, -0.5, 0.5], [0.5, 0.5, 0.5], [-0.5, 0.5, 0.5]])  # the cube's top
    np.testing.assert_allclose((unit @ R.T + p)[:, :2], box.corners(), atol=1e-12)
    np.testing.assert_allclose((unit @ R.T + p)[:, 2], box.height, atol=1e-12)
    v, _ = meshes.prism(ramp.x, ramp.y, 0.0, ramp.height, ramp.height + ramp.rise, ramp.axis, ramp.yaw)
    np.testing.assert_allclose(v[4:, :2], ramp.corners(), atol=1e-12)
    np.testing.assert_allclose(v[4:, 2], ramp.top(v[4:, 0], v[4:, 1]), atol=1e-12)


def _height_map(tmp_path, name="map.npz", **arrays):
    np.savez(tmp_path / name, **arrays)
    return tmp_path / name


def _map_task(tmp_path, file="map.npz"):
    path = tmp_path / "t.toml"
    path.write_text('name = "t"\n[robot]\nmodel = "hyq"\nfeet = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]\n'
                    '[phases]\ncontacts = ["1111", "1001", "0110", "1111"]\n[goal]\nx = [0.3, inf]\n'
                    f'[limits]\ntorque = 120.0\n[terrain]\nheight_map = "{file}"\n')  # fmt: skip
    return load_task(path)


def test_a_height_map_is_blocks_with_equal_neighbours_merged_and_holes_as_gaps(tmp_path):
    """A grid of cells (x, y edges; z heights, 0 the ground, NaN a hole), its path relative to the task file: each
    cell a block at its height, equal neighbours one box, holes gaps; heights and surfaces are the cells'; the
    resolved terrain (what trajectory.npz keeps) has the boxes, not the file."""
    x, y = np.array([0.5, 0.8, 1.1, 1.4]), np.array([-0.6, 0.0, 0.6])
    z = np.array([[0.05, 0.05], [0.1, 0.0], [np.nan, 0.1]])
    _height_map(tmp_path, x=x, y=y, z=z)
    t = _map_task(tmp_path).terrain
    assert [(b.x, b.y, b.height) for b in t.boxes] == [((0.5, 0.8), (-0.6, 0.6), 0.05), ((0.8, 1.1), (-0.6, 0.0), 0.1),
                                                       ((1.1, 1.4), (0.0, 0.6), 0.1)]  # fmt: skip
    assert [(g.x, g.y) for g in t.gaps] == [((1.1, 1.4), (-0.6, 0.0))]
    cx, cy = np.meshgrid((x[:-1] + x[1:]) / 2, (y[:-1] + y[1:]) / 2, indexing="ij")
    np.testing.assert_array_equal(t.height(cx, cy), np.where(np.isnan(z), -np.inf, z))
    assert t.height(2.0, 0.0) == 0.0 and Terrain.from_dict(t.as_dict()) == t and "height_map" not in t.as_dict()


@pytest.mark.parametrize("arrays, message", [
    (None, "no height map at"),
    ({"x": [0.0, 1.0], "y": [0.0, 1.0]}, "has no z"),
    ({"x": [0.0, 1.0], "y": [0.0, 1.0], "z": [[0.1, 0.2]]}, "must be (1, 1)"),
    ({"x": [0.0, 1.0, 0.5], "y": [0.0, 1.0], "z": [[0.1], [0.2]]}, "finite and increasing"),
    ({"x": [0.0, 1.0], "y": [0.0, 1.0], "z": [[-0.1]]}, "must be >= 0"),
    ({"x": np.arange(22.0), "y": np.arange(22.0), "z": np.arange(441.0).reshape(21, 21) / 1e3}, "at most 400"),
    ("corrupt", "not a readable npz"),
    ({"x": np.arange(601.0), "y": np.arange(601.0), "z": np.zeros((600, 600))}, "at most 250000"),  # from the header
])  # fmt: skip
def test_bad_height_maps_name_the_field(tmp_path, arrays, message):
    if arrays == "corrupt":
        (tmp_path / "map.npz").write_bytes(b"PK\x03\x04 not a zip")
    elif arrays is not None:
        _height_map(tmp_path, **{k: np.asarray(v, dtype=float) for k, v in arrays.items()})
    with pytest.raises(TaskError, match=re.escape(message)) as e:
        _map_task(tmp_path)
    assert e.value.field == "terrain.height_map"


def test_the_trot_over_blocks_from_a_height_map_is_accurate_on_its_cells_and_tracks():
    """tasks/trot_over_blocks: the front feet land on cells of 3, 5 and 6 cm (tasks/maps/blocks.npz), each on its
    cell's height, and the plan tracks on the same blocks in MuJoCo."""
    from pdircol.planner import plan
    from pdircol.tracking import track

    p = plan(load_task(ROOT / "tasks" / "trot_over_blocks.toml"), progress=False)
    assert p.ok
    c = p.report["checks"]
    assert c["foot_on_surface_error_max_m"] <= 1e-3 and c["penetration_max_dense"] <= 2e-4
    heights = {round(r.height, 3) for r in p.task.footholds.values() if r.surface >= 0}
    assert len(heights) >= 2  # on blocks of different heights
    m = track(p, progress=False, plot=False)
    assert not m["fell"] and m["base_pos_err_final_m"] < 0.02


def test_free_final_joints_let_the_feet_end_on_surfaces_of_different_heights():
    """[goal] joints = "free": the final posture is any at rest. The trot whose goal (x in [0.4, 0.6]) ends with the
    right front foot on a ramp turned -20 deg and the others on the ground, refused with the standing joints, plans
    accurately and tracks; its final joints are not the standing ones."""
    from pdircol.planner import plan
    from pdircol.tracking import track

    doc = {"name": "t", "robot": {"model": "hyq", "feet": FEET},
           "phases": {"contacts": ["1111", "1001", "0110", "1001", "0110", "1111"]},
           "goal": {"x": [0.4, 0.6], "y": 0.0, "yaw_deg": 0.0, "joints": "free"}, "limits": {"torque": 120.0},
           "terrain": {"ramps": [{"x": [0.8, 2.8], "y": [-0.8, 0.8], "z": [0.0, 0.175], "yaw_deg": -20}]}}  # fmt: skip
    task = parse_task(doc)
    assert task.final_joints == "free"
    _, tr = build(task)
    sf = tr.layout.s_cols[-1]
    assert np.all(tr.lb[sf[6:]] < tr.ub[sf[6:]])  # the final joints are free
    p = plan(task, progress=False)
    assert p.ok
    z = p.trajectory.robot.foot_positions(p.trajectory.q[-1])[:, 2]
    assert z[1] > 0.01 and np.all(np.abs(z[[0, 2, 3]]) < 2e-3)  # RF on the ramp, the others on the ground
    assert np.abs(p.trajectory.q[-1, 7:] - p.trajectory.robot.q_stand[7:]).max() > 0.01
    m = track(p, progress=False, plot=False)
    assert not m["fell"] and m["base_pos_err_final_m"] < 0.02
    with pytest.raises(TaskError, match="standing") as e:
        parse_task({**doc, "goal": {**doc["goal"], "joints": "bent"}})
    assert e.value.field == "goal.joints"
