"""The MuJoCo model built from a Robot agrees with Pinocchio (inertia, dynamics, kinematics, actuation, contacts)."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from pdircol.sim.mujoco_model import SIM_FRICTION, build_sim_model

NSTATES = 5


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("mujoco_cache")


@pytest.fixture(scope="module")
def sim(hyq, cache):
    return build_sim_model(hyq, cache_dir=cache)


def _random_states(robot, n=NSTATES, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = robot.q_stand.copy()
        q[:3] = rng.uniform(-1, 1, 3)
        q[3:7] = pin.Quaternion(pin.exp3(rng.uniform(-np.pi, np.pi, 3))).coeffs()
        q[7:] = rng.uniform(robot.q_lower, robot.q_upper)
        v = rng.normal(size=robot.nv)
        out.append((q, v))
    return out


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def test_state_round_trip(sim, hyq):
    for q, v in _random_states(hyq):
        qpos, qvel = sim.to_mujoco(q, v)
        q2, v2 = sim.from_mujoco(qpos, qvel)
        np.testing.assert_allclose(q2, q, atol=1e-12)
        np.testing.assert_allclose(v2, v, atol=1e-12)
        np.testing.assert_allclose(sim.velocity_map(q) @ qvel, v, atol=1e-12)


def test_total_mass(sim, hyq, cache):
    m_pin = pin.computeTotalMass(hyq.model)
    assert sim.model.body_mass.sum() == pytest.approx(m_pin, rel=1e-9)
    scaled = build_sim_model(hyq, mass_scale=1.1, cache_dir=cache)
    assert scaled.model.body_mass.sum() == pytest.approx(1.1 * m_pin, rel=1e-9)
    np.testing.assert_allclose(scaled.model.body_inertia, 1.1 * sim.model.body_inertia, rtol=1e-12, atol=0)


def test_mesh_cache(sim, hyq, cache):
    files = sorted(cache.glob("*.stl"))
    assert sim.model.nmesh == len(files) == 4  # trunk, hip assembly, upper leg, lower leg
    stamps = [f.stat().st_mtime_ns for f in files]
    build_sim_model(hyq, cache_dir=cache)
    assert [f.stat().st_mtime_ns for f in files] == stamps  # not re-exported
    visual = [g for g in range(sim.model.ngeom) if sim.model.geom_group[g] == 2]
    assert len(visual) == len(hyq.visual_model.geometryObjects)


def test_dynamics_match_pinocchio(sim, hyq):
    """M, bias and the full inverse dynamics agree once mapped through v_pin = T qvel.

    M_mj = T^T M_pin T, qfrc_bias = T^T rnea(q, v, a0) with a0 = [-w x v_B, 0, 0] (the Pinocchio acceleration
    of qacc = 0: d/dt(R^T pdot_W) = R^T pddot_W - w x v_B), and M_mj qacc + qfrc_bias = T^T rnea(q, v, T qacc + a0).
    """
    m, d = sim.model, mujoco.MjData(sim.model)
    pdata = hyq.model.createData()
    rng = np.random.default_rng(1)
    errs = {"M": 0.0, "bias": 0.0, "rne": 0.0}
    for q, v in _random_states(hyq):
        sim.set_state(d, q, v)
        T = sim.velocity_map(q)
        M_mj = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M_mj)
        M_pin = pin.crba(hyq.model, pdata, q)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        errs["M"] = max(errs["M"], _rel(M_mj, T.T @ M_pin @ T))

        a0 = np.zeros(hyq.nv)
        a0[:3] = -np.cross(v[3:6], v[:3])
        bias_pin = T.T @ pin.rnea(hyq.model, pdata, q, v, a0)
        errs["bias"] = max(errs["bias"], _rel(d.qfrc_bias, bias_pin))

        qacc = rng.normal(size=m.nv)
        d.qacc[:] = qacc
        res = np.zeros(m.nv)
        mujoco.mj_rne(m, d, 1, res)
        tau_pin = T.T @ pin.rnea(hyq.model, pdata, q, v, T @ qacc + a0)
        errs["rne"] = max(errs["rne"], _rel(res, tau_pin))
    print(f"max relative errors: {errs}")
    assert errs["M"] < 1e-6
    assert errs["bias"] < 1e-6
    assert errs["rne"] < 1e-6


def test_bias_without_velocity_term_differs(sim, hyq):
    """Sanity check of the a0 term: rnea(q, v, 0) is NOT MuJoCo's bias when the base rotates and translates."""
    d = mujoco.MjData(sim.model)
    pdata = hyq.model.createData()
    q, v = _random_states(hyq, 1, seed=3)[0]
    sim.set_state(d, q, v)
    naive = sim.velocity_map(q).T @ pin.rnea(hyq.model, pdata, q, v, np.zeros(hyq.nv))
    assert _rel(d.qfrc_bias, naive) > 1e-3


def test_foot_positions(sim, hyq):
    d = mujoco.MjData(sim.model)
    for q, v in _random_states(hyq):
        sim.set_state(d, q, v)
        np.testing.assert_allclose(d.geom_xpos[sim.foot_geoms], hyq.foot_positions(q), atol=1e-9)
    # at the standing configuration the sphere bottoms touch the floor
    sim.set_state(d, hyq.q_stand, np.zeros(hyq.nv))
    np.testing.assert_allclose(d.geom_xpos[sim.foot_geoms][:, 2], 0.0, atol=1e-9)
    for g in sim.foot_geoms:
        dist = mujoco.mj_geomDistance(sim.model, d, g, sim.floor_geom, 0.1, None)
        assert abs(dist) < 1e-9
    assert sim.floor_height == pytest.approx(-0.02175)


def test_root_body_is_pinocchio_base_frame(sim, hyq):
    d = mujoco.MjData(sim.model)
    pdata = hyq.model.createData()
    root = sim.model.jnt_bodyid[mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_JOINT, "root_joint")]
    for q, v in _random_states(hyq, 2):
        sim.set_state(d, q, v)
        pin.forwardKinematics(hyq.model, pdata, q)
        np.testing.assert_allclose(d.xpos[root], pdata.oMi[1].translation, atol=1e-12)
        np.testing.assert_allclose(d.xmat[root].reshape(3, 3), pdata.oMi[1].rotation, atol=1e-12)


def test_visual_meshes_placed_like_pinocchio(sim, hyq):
    m, d = sim.model, mujoco.MjData(sim.model)
    q, v = _random_states(hyq, 1, seed=5)[0]
    sim.set_state(d, q, v)
    gdata = pin.GeometryData(hyq.visual_model)
    pin.updateGeometryPlacements(hyq.model, hyq.model.createData(), hyq.visual_model, gdata, q)
    for k, obj in enumerate(hyq.visual_model.geometryObjects):
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"visual/{obj.name}")
        assert g >= 0 and m.geom_contype[g] == m.geom_conaffinity[g] == 0
        if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            np.testing.assert_allclose(d.geom_xpos[g], gdata.oMg[k].translation, atol=1e-12)
            continue
        # MuJoCo re-centres meshes at their centroid: compare the world bounding boxes (STL is float32)
        mid = m.geom_dataid[g]
        vert = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        world_mj = vert @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        world_pin = np.asarray(obj.geometry.vertices()) @ gdata.oMg[k].rotation.T + gdata.oMg[k].translation
        np.testing.assert_allclose(world_mj.min(0), world_pin.min(0), atol=1e-6)
        np.testing.assert_allclose(world_mj.max(0), world_pin.max(0), atol=1e-6)


def test_no_meshes_fallback(hyq, tmp_path, monkeypatch):
    import pdircol.model.meshes

    def fail(*args):
        raise OSError("cannot export")

    monkeypatch.setattr(pdircol.model.meshes, "stl_file", fail)
    with pytest.warns(UserWarning, match="not exported"):
        sim = build_sim_model(hyq, cache_dir=tmp_path)
    assert sim.model.nmesh == 0
    assert sim.model.body_mass.sum() == pytest.approx(hyq.mass, rel=1e-12)


def test_feet_and_body_collide_with_the_terrain_only(sim, hyq, cache):
    m = sim.model
    colliding = {g for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g]}
    assert colliding == set(sim.foot_geoms) | set(sim.body_geoms) | {sim.floor_geom}
    robot = set(sim.foot_geoms) | set(sim.body_geoms)
    # the robot's geoms collide with the terrain (contype 1, conaffinity 1 of the floor), not with one another
    assert all(m.geom_contype[g] == 1 and m.geom_conaffinity[g] == 0 for g in robot)
    assert m.geom_contype[sim.floor_geom] == 0 and m.geom_conaffinity[sim.floor_geom] == 1
    for g in sim.body_geoms:
        assert m.geom_condim[g] == 3 and m.body_mass[m.geom_bodyid[g]] >= 0
        np.testing.assert_allclose(m.geom_friction[g], [SIM_FRICTION, 0.005, 0.0001])
    fo = build_sim_model(hyq, cache_dir=cache, visuals=False, body_contacts=False)
    assert {g for g in range(fo.model.ngeom) if fo.model.geom_contype[g] or fo.model.geom_conaffinity[g]} == (
        set(fo.foot_geoms) | {fo.floor_geom})
    for g in sim.foot_geoms:
        assert m.geom_condim[g] == 3
        np.testing.assert_allclose(m.geom_friction[g], [SIM_FRICTION, 0.005, 0.0001])
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    np.testing.assert_allclose(m.opt.gravity, [0, 0, -9.81])
    assert np.all(m.dof_damping == 0) and np.all(m.dof_frictionloss == 0) and np.all(m.dof_armature == 0)


def test_actuator_mapping(sim, hyq):
    m, d = sim.model, mujoco.MjData(sim.model)
    sim.set_state(d, hyq.q_stand, np.zeros(hyq.nv))
    for i in range(hyq.nu):
        tau = np.zeros(hyq.nu)
        tau[i] = 1.0
        sim.apply_torque(d, tau)
        mujoco.mj_forward(m, d)
        expected = np.zeros(m.nv)
        expected[sim.dof_adr[i]] = 1.0
        np.testing.assert_allclose(d.qfrc_actuator, expected, atol=1e-12)
        # and that dof is the Pinocchio joint of the same name
        jid = m.dof_jntid[sim.dof_adr[i]]
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, jid) == hyq.joint_names[i]
    np.testing.assert_allclose(m.actuator_ctrlrange[sim.act_of_joint], np.c_[-hyq.tau_limit, hyq.tau_limit])


def test_standing(sim, hyq):
    """Open-loop standing torques hold the robot for 1 s.

    The equilibrium is unstable under constant torques (the pinned-feet linearisation has real eigenvalues up to
    +5.7 1/s), so this mainly checks that the contacts take the load from the first step without a kick.
    """
    m, d = sim.model, mujoco.MjData(sim.model)
    sim.set_state(d, hyq.q_stand, np.zeros(hyq.nv))
    tau = hyq.standing_torque()
    drift = 0.0
    for _ in range(int(round(1.0 / m.opt.timestep))):
        sim.apply_torque(d, tau)
        mujoco.mj_step(m, d)
        q, _ = sim.get_state(d)
        drift = max(drift, np.linalg.norm(q[:3] - hyq.q_stand[:3]))
    q, v = sim.get_state(d)
    print(f"standing: max base drift {drift * 1e3:.3f} mm, final |v| {np.linalg.norm(v):.2e}, ncon {d.ncon}")
    assert drift < 5e-3
    assert d.ncon == 4


def test_the_legs_are_measured_against_the_terrain(hyq, cache):
    """The non-foot collision primitives (HyQ's lower-leg cylinders) are massless geoms; the run's body-terrain
    clearance is their distance to the terrain: clear of the ground when standing, negative for a box through the
    shin (measured with feet-only contacts, as in the plan's model, where nothing stops the shin)."""
    from pdircol.model.terrain import Box, Terrain
    from pdircol.sim.simulation import _BodyClearance

    sim = build_sim_model(hyq, cache_dir=cache, visuals=False, body_contacts=False)
    m = sim.model
    names = sorted(m.geom(g).name for g in sim.body_geoms)
    assert names == [f"body/{leg}_lowerleg_0" for leg in ("lf", "lh", "rf", "rh")]
    assert all(m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0 for g in sim.body_geoms)
    d = mujoco.MjData(m)
    sim.set_state(d, hyq.q_stand, np.zeros(hyq.nv))
    mujoco.mj_forward(m, d)
    c = _BodyClearance(sim)
    c.update(d, 0.0)
    assert 0.004 < c.metrics()["body_terrain_clearance_min_m"] < 0.02  # the shins' ends, just above the ground
    pin.framesForwardKinematics(hyq.model, hyq.data, hyq.q_stand)
    knee = hyq.data.oMi[hyq.model.getJointId("lf_kfe_joint")].translation
    foot = hyq.data.oMf[hyq.model.getFrameId("lf_foot")].translation
    mid = (knee + foot) / 2  # a thin 12 cm box through the middle of the left front shin
    box = Box((mid[0] - 0.01, mid[0] + 0.01), (mid[1] - 0.01, mid[1] + 0.01), float(mid[2]) + 0.02)
    sim = build_sim_model(hyq, cache_dir=cache, visuals=False, terrain=Terrain(boxes=(box,)), body_contacts=False)
    d = mujoco.MjData(sim.model)
    sim.set_state(d, hyq.q_stand, np.zeros(hyq.nv))
    mujoco.mj_forward(sim.model, d)
    c = _BodyClearance(sim)
    c.update(d, 0.25)
    out = c.metrics()
    assert out["body_terrain_clearance_min_m"] < -0.005
    assert out["body_terrain_closest"] == {"geom": "lf_lowerleg_0", "t": 0.25}
    # with body contacts (the default) the same shin is in contact with the box: MuJoCo pushes it out
    sim = build_sim_model(hyq, cache_dir=cache, visuals=False, terrain=Terrain(boxes=(box,)))
    d = mujoco.MjData(sim.model)
    sim.set_state(d, hyq.q_stand, np.zeros(hyq.nv))
    mujoco.mj_forward(sim.model, d)
    shin = sim.model.geom("body/lf_lowerleg_0").id
    hits = [c for c in d.contact[: d.ncon] if shin in (c.geom1, c.geom2)]
    assert len(hits) >= 1 and all(c.dist < -0.005 for c in hits)
    assert all({c.geom1, c.geom2} - {shin} <= set(sim.terrain_geoms) for c in hits)


def test_a_fall_is_a_tilt_beyond_what_the_plan_tilts(hyq):
    """45 deg of tilt is a fall on a level plan; on a plan that pitches 50 deg (a bounding Go1 pitched 54) it is a
    fall only 30 deg beyond it; half the standing height is a fall either way."""
    from pdircol.model.terrain import FLAT
    from pdircol.sim.simulation import _fallen

    def pitched(deg, z=None):
        q = hyq.q_stand.copy()
        q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(0.0, np.radians(deg), 0.0)).coeffs()
        q[2] = hyq.q_stand[2] if z is None else z
        return q

    z = hyq.q_stand[2]
    assert _fallen(pitched(50), pitched(0), FLAT, z) and not _fallen(pitched(40), pitched(0), FLAT, z)
    assert not _fallen(pitched(60), pitched(50), FLAT, z) and _fallen(pitched(85), pitched(50), FLAT, z)
    assert _fallen(pitched(0, 0.4 * z), pitched(0), FLAT, z)
