"""Uneven ground (an elevation map): the smooth surface, its parsing, the MuJoCo height field, a plan over it."""

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from pdircol.errors import TaskError
from pdircol.model.coordinates import to_pinocchio
from pdircol.model.terrain import EDGE_MARGIN, ELEVATION_TRUST, Elevation, Terrain
from pdircol.ocp.footholds import RELINEARIZE_TOLERANCE, start_pose
from pdircol.ocp.task import load_task, parse_task
from pdircol.ocp.terrain_table import parse_terrain

ROOT = Path(__file__).resolve().parents[1]


def _bumps(x, y):
    return 0.04 + 0.03 * np.sin(3.0 * x + 0.5) * np.cos(2.0 * y)


def _map(dx=0.05):
    x, y = np.arange(-1.0, 2.0 + 1e-9, dx), np.arange(-1.0, 1.0 + 1e-9, dx)
    return x, y, _bumps(x[:, None], y[None, :])


def _elevation():
    x, y, z = _map()
    return Elevation(float(x[0]), float(y[0]), 0.05, 0.05, z)


def test_the_surface_passes_through_the_samples_with_exact_slopes_and_is_c1():
    e = _elevation()
    x, y, z = _map()
    X, Y = np.meshgrid(x, y, indexing="ij")
    np.testing.assert_allclose(e.height(X, Y), z, atol=1e-15)
    p = np.random.default_rng(0).uniform([-0.9, -0.9], [1.9, 0.9], (500, 2))
    h, gx, gy = e.height_and_gradient(p[:, 0], p[:, 1])
    assert np.max(np.abs(h - _bumps(p[:, 0], p[:, 1]))) < 1e-4  # a cubic through 5 cm samples of 3 cm bumps
    d = 1e-6
    np.testing.assert_allclose(gx, (e.height(p[:, 0] + d, p[:, 1]) - e.height(p[:, 0] - d, p[:, 1])) / (2 * d),
                               atol=1e-8)  # fmt: skip
    np.testing.assert_allclose(gy, (e.height(p[:, 0], p[:, 1] + d) - e.height(p[:, 0], p[:, 1] - d)) / (2 * d),
                               atol=1e-8)  # fmt: skip
    # across a cell edge the slope is continuous (C1), not only the height
    for edge in (0.35, 0.4, 1.0):
        left, right = (e.height_and_gradient(edge + s, 0.13)[1] for s in (-1e-10, 1e-10))
        assert abs(left - right) < 1e-8
    # beyond the grid each line keeps its edge height: level across, no slope
    h_out, gx_out, _ = e.height_and_gradient(5.0, 0.3)
    assert h_out == pytest.approx(float(e.height(2.0, 0.3)), abs=1e-15) and gx_out == 0.0


def test_uneven_ground_is_the_ground_its_normals_footholds_and_clearance():
    e = _elevation()
    t = Terrain(elevation=e)
    assert not t.flat and t.tilted and t.top_max == pytest.approx(float(e.z.max()))
    px, py = 0.37, -0.21
    h, gx, gy = (float(a) for a in e.height_and_gradient(px, py))
    assert float(t.height(px, py)) == h and t.surface(px, py) == -1
    n = t.surface_frame(px, py)[:, 2]
    np.testing.assert_allclose(n, np.array([-gx, -gy, 1.0]) / math.sqrt(1 + gx * gx + gy * gy), atol=1e-15)
    # the foothold region: the tangent plane at the point, within ELEVATION_TRUST of it
    r = t.region(px, py)
    assert r.surface == -1 and r.height_at(px, py) == pytest.approx(h, abs=1e-15)
    assert (r.slope, r.slope_y) == (gx, gy)
    assert r.x == (px - ELEVATION_TRUST, px + ELEVATION_TRUST) and r.y == (py - ELEVATION_TRUST, py + ELEVATION_TRUST)
    # off the point the plane leaves the surface by about curvature d^2 / 2 (here up to 0.3 mm at 1 cm)
    assert abs(r.height_at(px + 0.01, py) - float(t.height(px + 0.01, py))) < 5e-4
    # the swing feet's clearance field is the surface itself on open uneven ground, with its gradient
    ch, cx, cy = t.clearance_height(np.array([px]), np.array([py]))
    assert (float(ch[0]), float(cx[0]), float(cy[0])) == pytest.approx((h, gx, gy), abs=1e-15)
    # the plan file keeps the grid itself
    back = Terrain.from_dict(t.as_dict())
    assert back.elevation is not None and float(back.height(px, py)) == h


def _write_map(path, **arrays):
    np.savez(path, **arrays)
    return str(path)


def test_bad_elevation_maps_name_the_field(tmp_path):
    x, y, z = _map()
    cases = {
        "uneven": dict(x=np.r_[x[:-1], x[-1] + 0.01], y=y, z=z),
        "negative": dict(x=x, y=y, z=z - 1.0),
        "shape": dict(x=x, y=y, z=z[:-1]),
        "inf": dict(x=x, y=y, z=np.where(z > 0.06, np.inf, z)),
        "all NaN": dict(x=x, y=y, z=np.full(z.shape, np.nan)),
        "too many holes": dict(x=x, y=y, z=np.where((np.arange(len(x))[:, None] % 2 == 0)
                                                    & (np.arange(len(y))[None, :] % 4 == 0), np.nan, z)),
        "missing": dict(x=x, z=z),
    }
    for name, arrays in cases.items():
        f = _write_map(tmp_path / f"{name}.npz", **arrays)
        with pytest.raises(TaskError) as e:
            parse_terrain({"elevation": f})
        assert e.value.field == "terrain.elevation", name
    f = _write_map(tmp_path / "ok.npz", x=x, y=y, z=z)
    (tmp_path / "junk.npz").write_text("not a zip")
    for table, field in [({"elevation": str(tmp_path / "junk.npz")}, "terrain.elevation"),
                         ({"elevation": str(tmp_path / "none.npz")}, "terrain.elevation"),
                         ({"elevation": 3}, "terrain.elevation"),
                         ({"elevation": f, "ground": False}, "terrain.elevation"),
                         ({"elevation": f, "boxes": [{"x": [0.3, 0.6], "y": [-1, 1], "height": 0.05}]},
                          "terrain.boxes[0]")]:  # fmt: skip
        with pytest.raises(TaskError) as e:
            parse_terrain(table)
        assert e.value.field == field, table
    # gaps cut uneven ground as they cut flat ground: no surface (and no foothold) there
    t = parse_terrain({"elevation": f, "gaps": [{"x": [0.3, 0.5]}]})
    assert float(t.height(0.4, 0.0)) == -np.inf and t.surface(0.4, 0.0) is None
    assert float(t.height(0.2, 0.0)) == pytest.approx(_bumps(0.2, 0.0), abs=1e-4)
    r = t.region(0.2, 0.0)  # the tangent-plane square, kept EDGE_MARGIN from the gap
    assert r.x[1] == pytest.approx(0.3 - EDGE_MARGIN) and r.x[0] == pytest.approx(0.2 - ELEVATION_TRUST)
    # a box above the map stands on it
    t = parse_terrain({"elevation": f, "boxes": [{"x": [0.3, 0.6], "y": [-1, 1], "height": 0.1}]})
    assert float(t.height(0.45, 0.0)) == 0.1 and float(t.height(0.2, 0.0)) == pytest.approx(_bumps(0.2, 0.0), abs=1e-4)


def test_nan_heights_are_holes_cut_out_of_the_ground(tmp_path, hyq):
    """An elevation map's NaN heights (a perception map's holes) are gaps: each NaN vertex's cell, merged into
    rectangles; the smooth surface there is filled from the neighbours (the swing feet's clearance); MuJoCo has a
    trench there and its flat tiles do not multiply with the holes."""
    from pdircol.model.terrain import GAP_DEPTH
    from pdircol.ocp.terrain_table import MAX_ELEVATION_HOLES, _merged
    from pdircol.sim.mujoco_model import build_sim_model

    mask = np.zeros((7, 6), dtype=bool)
    mask[1:3, 1:4] = True  # a 2 x 3 block
    mask[5, 0] = mask[5, 5] = True  # two single cells
    rects = _merged(mask, np.zeros(mask.shape))  # the height maps' merging, cells i0 <= i < i1
    assert sorted(rects) == [(1, 3, 1, 4), (5, 6, 0, 1), (5, 6, 5, 6)]
    cover = np.zeros_like(mask)
    for a, b, c, d in rects:
        cover[a:b, c:d] = True
    assert np.array_equal(cover, mask)
    x, y, z = _map()
    holed = z.copy()
    holed[24:28, 18:21] = np.nan  # x 0.20..0.35, y -0.10..0.00: one hole of 4 x 3 vertices
    t = parse_terrain({"elevation": _write_map(tmp_path / "holed.npz", x=x, y=y, z=holed)})
    (gap,) = t.gaps
    assert gap.x == pytest.approx((0.175, 0.375)) and gap.y == pytest.approx((-0.125, 0.025))
    assert t.surface(0.3, -0.05) is None and float(t.height(0.3, -0.05)) == -np.inf
    assert float(t.height(0.5, 0.3)) == pytest.approx(_bumps(0.5, 0.3), abs=1e-4)  # untouched away from it
    filled = t.elevation.z[24:28, 18:21]
    assert np.all(np.isfinite(filled)) and z[23:29, 17:22].min() - 1e-12 <= filled.min() <= filled.max() <= (
        z[23:29, 17:22].max() + 1e-12)
    assert MAX_ELEVATION_HOLES >= 8
    sim = build_sim_model(hyq, terrain=t, visuals=False)
    m, d = sim.model, mujoco.MjData(sim.model)
    mujoco.mj_forward(m, d)
    assert len(sim.terrain_geoms) <= 9  # the height field and a ring of 8 tiles around it
    gid = np.array([-1], dtype=np.int32)
    dist = mujoco.mj_ray(m, d, np.array([0.3, -0.05, 2.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, gid)
    assert 2.0 - dist - sim.floor_height < float(t.elevation.z.min()) - GAP_DEPTH + 0.01


def test_the_simulator_height_field_is_the_planners_surface(hyq):
    from pdircol.sim.mujoco_model import build_sim_model

    t = Terrain(elevation=_elevation())
    sim = build_sim_model(hyq, terrain=t)
    m = sim.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    field = [g for g in sim.terrain_geoms if m.geom(g).name == "terrain_elevation"]
    assert len(field) == 1
    gid = np.array([-1], dtype=np.int32)
    errors = []
    for x, y in np.random.default_rng(1).uniform([-0.9, -0.9], [1.9, 0.9], (200, 2)):
        dist = mujoco.mj_ray(m, d, np.array([x, y, 2.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, gid)
        if gid[0] == field[0]:  # (not a ray that hit the robot standing at the origin)
            errors.append(2.0 - dist - sim.floor_height - float(t.height(x, y)))
    assert len(errors) > 150 and np.max(np.abs(errors)) < 1e-4


def test_a_gap_in_uneven_ground_is_a_trench_in_the_simulator(hyq):
    """MuJoCo's height field has no holes: where a gap is, its samples lie GAP_DEPTH below the map's lowest (the
    ground's tiles around it end there too), so a foot over the gap finds nothing to stand on; elsewhere the field
    is the planner's surface, within one sample step of the gap's edges."""
    from pdircol.model.terrain import GAP_DEPTH, Gap
    from pdircol.sim.mujoco_model import build_sim_model
    from pdircol.sim.spec import HFIELD_STEP

    t = Terrain(gaps=(Gap((0.6, 0.8), (-np.inf, np.inf)),), elevation=_elevation())
    sim = build_sim_model(hyq, terrain=t, visuals=False)
    m, d = sim.model, mujoco.MjData(sim.model)
    mujoco.mj_forward(m, d)
    gid = np.array([-1], dtype=np.int32)
    lowest = float(t.elevation.z.min())

    def ground_at(x, y):
        dist = mujoco.mj_ray(m, d, np.array([x, y, 2.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, gid)
        return 2.0 - dist - sim.floor_height

    for y in (-0.5, 0.0, 0.7):
        assert ground_at(0.7, y) == pytest.approx(lowest - GAP_DEPTH, abs=1e-4)  # the trench's floor
        for x in (0.6 - HFIELD_STEP, 0.8 + HFIELD_STEP, 0.3, 1.2):
            assert ground_at(x, y) == pytest.approx(float(t.height(x, y)), abs=1e-4), (x, y)
    xs, ys, z = t.ground_samples(pad=0.0, step=0.02, max_samples=20_000)  # the viewer's surface: the same trench
    X, Y = np.meshgrid(xs, ys)
    hole = t.gaps[0].contains(X, Y)
    assert hole.any() and np.all(z[hole] == float(z[~hole].min()) - GAP_DEPTH)
    np.testing.assert_allclose(z[~hole], t.elevation.height(X[~hole], Y[~hole]), atol=1e-12)


def test_the_start_stands_on_uneven_ground_with_each_leg_reaching_it(tmp_path, hyq):
    x, y, z = _map()
    f = _write_map(tmp_path / "bumps.npz", x=x, y=y, z=z)
    task = parse_task({"name": "t", "robot": {"model": "hyq", "feet": ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]},
                       "phases": {"contacts": ["1111", "0000", "1111"]}, "goal": {"x": [0.2, math.inf]},
                       "limits": {"torque": 120.0}, "terrain": {"elevation": f}})  # fmt: skip
    s = start_pose(task, hyq)
    P = hyq.foot_positions(to_pinocchio(s))
    heights = task.terrain.height(P[:, 0], P[:, 1])
    assert np.ptp(heights) > 0.01  # the feet stand at different heights (not one plane through them)
    np.testing.assert_allclose(P[:, 2], heights, atol=1e-5)
    over_gap = parse_task({"name": "t", "robot": {"model": "hyq", "feet": ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]},
                           "phases": {"contacts": ["1111", "0000", "1111"]}, "goal": {"x": [0.2, math.inf]},
                           "limits": {"torque": 120.0}, "terrain": {"elevation": f, "gaps": [{"x": [0.3, 0.45]}]}})
    with pytest.raises(TaskError, match="lf_foot is over a gap") as e:  # the front feet stand at x = 0.37
        start_pose(over_gap, hyq)
    assert e.value.field == "terrain"


def _planned_on_uneven_ground(out, name):
    """Plan the shipped task ``name`` into ``out``: converged, accurate, every stance foot on the surface (1 mm),
    none below it (0.2 mm at the 250 Hz samples). Returns the plan and its report."""
    from pdircol import rundir
    from pdircol.planner import plan

    p = plan(load_task(ROOT / "tasks" / f"{name}.toml"), out=out, progress=False)
    rep = rundir.read_report(out)
    c = rep["checks"]
    assert rep["converged"] and rep["accurate"]
    assert c["foot_on_surface_error_max_m"] <= 1e-3 and c["penetration_max_dense"] <= 2e-4
    return p, rep


@pytest.mark.slow
def test_trot_over_hills_lands_on_the_curved_ground_and_tracks(tmp_path):
    from pdircol.planner import plan
    from pdircol.tracking import track

    p, rep = _planned_on_uneven_ground(tmp_path / "hills", "trot_over_hills")
    c = rep["checks"]
    off = [r["foothold_off_surface_m"] for r in rep["refinement"]]
    # the kept round's feet are on the planes where they landed (whether the first round's land off them, and a
    # round re-takes the planes, depends on the solver's path; the re-taking is tested on its own below)
    assert off[-1] <= RELINEARIZE_TOLERANCE
    assert c["friction_cone_margin_min"] >= 0.0  # about the true normals at the footholds
    traj = p.trajectory
    P = traj.robot.foot_positions(traj.q[0])
    np.testing.assert_allclose(P[:, 2], traj.terrain.height(P[:, 0], P[:, 1]), atol=1e-5)
    # a re-plan from its own plan keeps its footholds' planes (in memory, and from its files): at once
    task = load_task(ROOT / "tasks" / "trot_over_hills.toml")
    assert plan(task, warm_start=p, progress=False).solve.iterations <= 2
    again = plan(task, warm_start=str(tmp_path / "hills" / "trajectory.npz"), progress=False)
    assert again.solve.iterations <= 2 and again.task.footholds == p.task.footholds
    m = track(tmp_path / "hills", progress=False, plot=False)  # MuJoCo on the same ground (a height field)
    assert not m["fell"] and m["base_pos_err_final_m"] <= 0.05
    from pdircol.viz.viewer import write_viewer

    assert '"group":"terrain"' in write_viewer(tmp_path / "hills", fps=10).read_text()


@pytest.mark.slow
def test_jump_over_a_gap_in_uneven_ground_lands_beyond_it_and_tracks(tmp_path):
    from pdircol.tracking import track

    p, _ = _planned_on_uneven_ground(tmp_path / "gap", "jump_over_gap_in_hills")
    traj = p.trajectory
    (gap,) = traj.terrain.gaps
    P = np.array([traj.robot.foot_positions(q) for q in traj.q])  # (K, feet, 3)
    stance = traj.contact
    assert np.all((P[..., 0][stance] < gap.x[0] - 0.05) | (P[..., 0][stance] > gap.x[1] + 0.05))  # never in it
    assert np.all(P[-1, :, 0] > gap.x[1])  # all four feet end beyond it, on the curved ground
    np.testing.assert_allclose(P[-1, :, 2], traj.terrain.height(P[-1, :, 0], P[-1, :, 1]), atol=1e-3)
    m = track(tmp_path / "gap", progress=False, plot=False)  # MuJoCo: the gap is a trench in the height field
    assert not m["fell"] and m["base_pos_err_final_m"] <= 0.05


def test_relinearized_footholds_take_the_plane_where_the_feet_landed_in_ever_smaller_squares(tmp_path):
    from pdircol.ocp.footholds import MIN_ELEVATION_TRUST, relinearized
    from pdircol.planner import build

    x, y = np.arange(-1.0, 2.0 + 1e-9, 0.05), np.arange(-1.0, 1.0 + 1e-9, 0.05)
    f = _write_map(tmp_path / "waves.npz", x=x, y=y, z=0.04 * (1 + np.sin(8 * x[:, None])) + 0 * y[None, :])
    task = parse_task({"name": "t", "robot": {"model": "hyq", "feet": ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]},
                       "phases": {"contacts": ["1111", "0000", "1111"]}, "goal": {"x": [0.2, math.inf]},
                       "limits": {"torque": 120.0}, "terrain": {"elevation": f}})  # fmt: skip
    robot, tr = build(task)
    holds = tr.task.footholds
    landing = [k for k in holds if k[1] > 0]
    assert landing and all(holds[k].trust == ELEVATION_TRUST for k in landing)
    S = tr.split(tr.initial_guess())[0].copy()
    S[:, 0] += 0.03  # every foot lands 3 cm ahead of where its plane was taken
    again, off = relinearized(task.terrain, holds, tr.layout, robot, S)
    assert off > RELINEARIZE_TOLERANCE
    for k in landing:
        r = again[k]
        p = robot.foot_positions(to_pinocchio(S[tr.layout.phase_knots[k[1] - 1][-1]]))[k[0]]
        assert r.trust == ELEVATION_TRUST / 2 and (r.x_ref, r.y_ref) == pytest.approx((p[0], p[1]), abs=1e-12)
        assert r.height_at(p[0], p[1]) == pytest.approx(float(task.terrain.height(p[0], p[1])), abs=1e-12)
    for _ in range(8):  # halved on every re-take, down to the narrowest square
        S[:, 0] += 0.01
        again, _ = relinearized(task.terrain, again, tr.layout, robot, S)
    assert all(again[k].trust == MIN_ELEVATION_TRUST for k in landing)
    # a warm start (tolerance 0) re-takes every landing and keeps its square
    kept, _ = relinearized(task.terrain, again, tr.layout, robot, S, tolerance=0.0)
    assert all(kept[k].trust == MIN_ELEVATION_TRUST for k in landing)
