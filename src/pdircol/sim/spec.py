"""The MuJoCo model specification (``mujoco.MjSpec``) of a :class:`~pdircol.model.robot.Robot`: the URDF's tree
with Pinocchio's inertias, torque actuators, the foot contact spheres, the floor and the visual meshes (see
:mod:`pdircol.sim.mujoco_model` for why each is done the way it is)."""

from __future__ import annotations

import os
import re
import warnings
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pinocchio as pin

from ..model import meshes
from ..model.collision import body_geometries
from ..model.feet import foot_spheres
from ..model.robot import Robot
from ..model.terrain import FLAT, Terrain

# Contact parameters of the feet and the floor (identical on both, so MuJoCo's mixing rules do not matter).
# solimp d0 = 0.99 rather than MuJoCo's usual 0.9-0.95: at first touch (penetration 0) a soft contact only
# removes d0 of the feet's constraint-violating acceleration, and HyQ's light legs driven by the standing
# torques have free accelerations of ~2500 rad/s^2. The residual (1 - d0) kicks the robot off the standing
# equilibrium, which is open-loop unstable under constant torques (Pinocchio's pinned-feet linearisation has
# six real eigenvalues up to +5.7 1/s): with d0 = 0.95 the base drifts 6 mm in 1 s, with 0.99 about 1 mm.
_SOLIMP = (0.99, 0.999, 0.001, 0.5, 2.0)
# Floor margin: the foot spheres touch the floor at round-off distance (+-1e-14) at q_stand; a 1 um margin makes
# MuJoCo report all those contacts from the first step (with margin 0 only some are, and the others' legs
# accelerate freely for a step). It shifts the resting height by at most 1 um.
_FLOOR_MARGIN = 1e-6
# MuJoCo's STL reader refuses files with more faces (e.g. Go1's trunk has 351k): those meshes are decimated.
_MAX_STL_FACES = 200_000
# The ground with gaps: box tiles this deep, within this distance of the origin.
_TILE_DEPTH = 0.5
_GROUND_EXTENT = 50.0


def _urdf_without_geometry(urdf_path: str) -> str:
    """The URDF text with its visual/collision elements and any ``<mujoco>`` extension removed."""
    root = ET.parse(urdf_path).getroot()
    for parent in root.iter():
        for child in list(parent):
            if child.tag in ("visual", "collision", "mujoco"):
                parent.remove(child)
    # Compiler options must be given to the URDF parser itself; the rest is set on the spec below.
    ext = ET.SubElement(root, "mujoco")
    ET.SubElement(
        ext,
        "compiler",
        {"discardvisual": "false", "fusestatic": "false", "inertiafromgeom": "false", "angle": "radian"},
    )
    return ET.tostring(root, encoding="unicode")


def _set_inertia(body: mujoco.MjsBody, inertia: pin.Inertia | None, scale: float) -> None:
    body.explicitinertial = True
    if inertia is None or inertia.mass <= 0.0:
        body.mass = 0.0
        body.ipos = np.zeros(3)
        body.iquat = np.array([1.0, 0.0, 0.0, 0.0])
        body.inertia = np.zeros(3)
        body.fullinertia = np.array([np.nan, 0, 0, 0, 0, 0])
        return
    I = np.asarray(inertia.inertia, dtype=float) * scale
    body.mass = float(inertia.mass) * scale
    body.ipos = np.asarray(inertia.lever, dtype=float).copy()
    body.fullinertia = np.array([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


def _se3_pos_quat(M: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
    x, y, z, w = pin.Quaternion(M.rotation).coeffs()
    return np.array(M.translation, dtype=float), np.array([w, x, y, z])


def _add_primitive(body, g, **kw) -> bool:
    """A MuJoCo geom for the coal shape ``g`` if it is a sphere, box, cylinder or capsule (False for a mesh)."""
    kind = type(g).__name__
    if kind == "Sphere":
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[g.radius, 0, 0], **kw)
    elif kind == "Box":
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=np.asarray(g.halfSide, dtype=float), **kw)
    elif kind == "Cylinder":
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[g.radius, g.halfLength, 0], **kw)
    elif kind == "Capsule":
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[g.radius, g.halfLength, 0], **kw)
    else:
        return False
    return True


def _add_visuals(spec: mujoco.MjSpec, bodies: dict, robot: Robot, directory: str) -> int:
    """Non-colliding visual geoms (group 2) from ``robot.visual_model``; returns the number of meshes."""
    assets: dict[str, str] = {}  # STL path -> mesh asset name (one asset per file)
    skipped = []
    for obj in robot.visual_model.geometryObjects:
        body = bodies.get(obj.parentJoint)
        if body is None:
            continue
        g = obj.geometry
        pos, quat = _se3_pos_quat(obj.placement)
        kw = dict(
            name=f"visual/{obj.name}",
            pos=pos,
            quat=quat,
            contype=0,
            conaffinity=0,
            group=2,
            mass=0.0,
            density=0.0,
            rgba=np.asarray(obj.meshColor, dtype=float) if obj.meshColor is not None else np.array([0.6] * 3 + [1]),
        )
        if not _add_primitive(body, g, **kw):
            try:
                path = meshes.stl_file(obj, directory, _MAX_STL_FACES)
            except Exception as exc:  # any export failure only costs the visual
                skipped.append(f"{obj.name} ({exc})")
                continue
            if path is None:
                skipped.append(obj.name)
                continue
            mesh_name = assets.get(path)
            if mesh_name is None:
                mesh_name = assets[path] = os.path.splitext(os.path.basename(path))[0]
                spec.add_mesh(name=mesh_name, file=path)
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh_name, **kw)
    if skipped:
        warnings.warn(f"visual geometry not exported to MuJoCo: {', '.join(skipped)}", stacklevel=3)
    return len(assets)


BODY_GEOM_PREFIX = "body/"  # the robot's other collision primitives (legs, trunk)


def _add_body_geoms(bodies: dict, robot: Robot, contact: dict | None) -> None:
    """The primitives of ``robot.collision_model`` other than the foot spheres
    (:func:`pdircol.model.collision.body_geometries`, what the plan keeps out of the terrain too),
    as massless geoms (group 3, not drawn). With ``contact`` (the feet's contact parameters) they collide with the
    terrain as the feet do (not with each other): a shin that strikes a box's edge is stopped by it. Without, they
    collide with nothing, as in the plan's model, which has point feet only. Either way the simulation measures how
    close they come to the terrain (:mod:`pdircol.sim.simulation`). Meshes are left out."""
    kw = dict(contype=0, conaffinity=0, group=3, mass=0.0, density=0.0, rgba=np.array([0.0, 0.0, 0.0, 0.0]))
    if contact is not None:
        kw |= contact | {"contype": 1}
    for obj in body_geometries(robot):
        body, g = bodies.get(obj.parentJoint), obj.geometry
        if body is None:
            continue
        pos, quat = _se3_pos_quat(obj.placement)
        _add_primitive(body, g, name=f"{BODY_GEOM_PREFIX}{obj.name}", pos=pos, quat=quat, **kw)


def build_spec(robot, friction, timestep, mass_scale, solref, directory, visuals: bool, terrain: Terrain = FLAT,
               body_contacts: bool = True):
    if robot.urdf_path is None or not os.path.isfile(robot.urdf_path):
        raise ValueError(f"robot '{robot.name}' has no URDF file; cannot build a MuJoCo model")
    spec = mujoco.MjSpec.from_string(_urdf_without_geometry(robot.urdf_path))
    spec.modelname = re.sub(r"[^A-Za-z0-9_.-]", "_", robot.name)
    c = spec.compiler
    c.discardvisual = False
    c.fusestatic = False  # keep every URDF link as a named body
    c.alignfree = False  # the free joint stays at the root link origin (= Pinocchio's base frame)
    c.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    c.balanceinertia = False  # not needed: the inertias are Pinocchio's (physical) merged ones
    c.boundmass = 0.0
    c.boundinertia = 0.0

    bodies = _bodies_with_pinocchio_inertias(spec, robot, mass_scale)
    _add_actuators(spec, robot)
    # Foot contact spheres (and, with body_contacts, the other primitives) collide with the terrain only.
    contact = dict(
        condim=3,
        friction=np.array([friction, 0.005, 0.0001]),
        solref=np.asarray(solref, dtype=float),
        solimp=np.asarray(_SOLIMP, dtype=float),
        mass=0.0,
        density=0.0,
    )
    spheres = foot_spheres(robot)
    for name, (jid, placement, radius) in zip(robot.feet, spheres, strict=True):
        pos, quat = _se3_pos_quat(placement)
        bodies[jid].add_geom(name=f"{name}_contact", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], pos=pos,
                             quat=quat, contype=1, conaffinity=0, group=0, rgba=np.array([0.1, 0.1, 0.1, 1.0]),
                             **contact)  # fmt: skip
    _add_body_geoms(bodies, robot, contact if body_contacts else None)
    # Floor: the planner's ground is z = 0 for the foot frames at q_stand. The sphere touches the ground with
    # its lowest point, so the plane is put through the lowest points of the foot spheres at q_stand, i.e.
    # z = -radius for HyQ (sphere centres = foot frames at z = 0).
    pdata = robot.model.createData()
    pin.forwardKinematics(robot.model, pdata, robot.q_stand)
    floor_z = float(np.mean([(pdata.oMi[jid] * placement).translation[2] - r for jid, placement, r in spheres]))
    _add_floor(spec, floor_z, contact, terrain)
    nmesh = _add_visuals(spec, bodies, robot, directory) if visuals and robot.visual_model is not None else 0
    opt = spec.option
    opt.timestep = timestep
    opt.gravity = np.asarray(robot.model.gravity.linear, dtype=float)
    opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    # implicitfast: as cheap as Euler (one factorization per step, 4x cheaper than RK4) and stable with
    # velocity-dependent forces (damping, PD/velocity actuators a controller may add); RK4 gains nothing for
    # the contact constraints, which are solved the same way at each stage.
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    return spec, spheres, floor_z, nmesh


def _bodies_with_pinocchio_inertias(spec, robot: Robot, mass_scale: float) -> dict:
    """Pinocchio joint index -> the MuJoCo body that carries it; every body gets exactly Pinocchio's inertia
    (already merged over fixed links; welded bodies massless), joints lose what Pinocchio does not model, and
    the root gets a free joint."""
    model = robot.model
    root = spec.worldbody.first_body()
    if root is None:
        raise ValueError(f"the URDF of '{robot.name}' has no links")
    # Pinocchio joint index -> MuJoCo body that carries it.
    bodies = {1: root}
    for i in range(2, model.njoints):
        jname = model.names[i]
        joint = spec.joint(jname)
        if joint is None:
            raise ValueError(f"joint '{jname}' of the Pinocchio model is not in the MuJoCo model of '{robot.name}'")
        bodies[i] = joint.parent
    # Inertias: exactly Pinocchio's (already merged over fixed links); welded bodies massless.
    carried = {b.name: i for i, b in bodies.items()}
    if len(carried) != len(bodies):
        raise ValueError(f"the URDF of '{robot.name}' has two joints on one link")
    for body in spec.bodies:
        if body.name == "world":
            continue
        i = carried.get(body.name)
        _set_inertia(body, model.inertias[i] if i is not None else None, mass_scale)
    # Only the actuated joints are there from the URDF (all 1-DoF); zero what Pinocchio does not model.
    for joint in spec.joints:
        joint.damping = np.zeros_like(np.asarray(joint.damping, dtype=float))
        joint.frictionloss = 0.0
        joint.armature = 0.0
    root.add_freejoint(name="root_joint")
    return bodies


def _add_actuators(spec, robot: Robot) -> None:
    """Torque actuators, in Pinocchio's joint order, saturating at ``robot.tau_limit``."""
    for k, jname in enumerate(robot.joint_names):
        act = spec.add_actuator(name=f"{jname}_motor", target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.gear = np.array([1.0, 0, 0, 0, 0, 0])
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = np.array([-robot.tau_limit[k], robot.tau_limit[k]])


def _add_floor(spec, floor_z: float, contact: dict, terrain: Terrain = FLAT) -> None:
    """The ground at ``floor_z`` with the feet's contact parameters (a surface with a friction of its own in the
    task, or the terrain's ``friction``, uses that), and the looks (checker, sky, sun).

    Flat ground is a plane; with gaps it is tiles of thin boxes around them; ``terrain.boxes`` are boxes on it (a
    box of height ``H`` puts the foot frames at ``H``, as the planner has it: its top at ``floor_z + H``).
    """
    # Looks only (rendering): a checker floor, a light sky, a sun.
    tex, builtin = mujoco.mjtTexture, mujoco.mjtBuiltin
    spec.add_texture(name="floor_grid", type=tex.mjTEXTURE_2D, builtin=builtin.mjBUILTIN_CHECKER,
                     rgb1=[0.82, 0.84, 0.86], rgb2=[0.66, 0.69, 0.72], width=256, height=256)  # fmt: skip
    spec.add_texture(name="sky", type=tex.mjTEXTURE_SKYBOX, builtin=builtin.mjBUILTIN_GRADIENT,
                     rgb1=[0.95, 0.96, 0.98], rgb2=[0.72, 0.78, 0.86], width=256, height=256)  # fmt: skip
    grid = spec.add_material(name="floor_grid", texrepeat=[4, 4], texuniform=True)
    grid.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "floor_grid"
    spec.worldbody.add_light(name="sun", pos=[0, 0, 5], dir=[0.3, 0.3, -1], diffuse=[0.6, 0.6, 0.6],
                             type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, castshadow=False)  # fmt: skip
    base = dict(contype=0, conaffinity=1, margin=_FLOOR_MARGIN, **contact)

    def world(surface):
        """The geom parameters of a surface: the feet's, or its own friction where the task gives one (priority 1:
        MuJoCo then uses this geom's friction for its contacts, not the larger of the two)."""
        mu = terrain.friction_of(surface, None)
        if mu is None:
            return base
        return base | {"friction": np.array([mu, 0.005, 0.0001]), "priority": 1}

    if terrain.ground and not terrain.gaps:
        spec.worldbody.add_geom(name="floor", material="floor_grid", type=mujoco.mjtGeom.mjGEOM_PLANE,
                                size=[0, 0, 0.05], pos=[0, 0, floor_z], rgba=np.array([0.8, 0.8, 0.8, 1.0]),
                                **world(-1))  # fmt: skip
    elif terrain.ground:
        for i, (x, y) in enumerate(_ground_tiles(terrain)):
            spec.worldbody.add_geom(name="floor" if i == 0 else f"floor_{i}", material="floor_grid",
                                    type=mujoco.mjtGeom.mjGEOM_BOX,
                                    size=[(x[1] - x[0]) / 2, (y[1] - y[0]) / 2, _TILE_DEPTH / 2],
                                    pos=[(x[0] + x[1]) / 2, (y[0] + y[1]) / 2, floor_z - _TILE_DEPTH / 2],
                                    rgba=np.array([0.8, 0.8, 0.8, 1.0]), **world(-1))  # fmt: skip
    if terrain.elevation is not None:
        _add_elevation(spec, terrain, floor_z, world(-1))

    def colour(b):
        return meshes.terrain_rgba(b.top_max, terrain.top_max)

    for i, b in enumerate(terrain.boxes):
        if b.rise:  # a ramp: a convex prism whose top is the ramp's plane (reaching 1 cm below the floor)
            v, _ = meshes.prism(b.x, b.y, floor_z - 0.01, floor_z + b.height, floor_z + b.height + b.rise, b.axis,
                                b.yaw)  # fmt: skip
            spec.add_mesh(name=f"terrain_ramp_{i}", uservert=v.ravel().tolist())
            spec.worldbody.add_geom(name=f"terrain_box_{i}", type=mujoco.mjtGeom.mjGEOM_MESH,
                                    meshname=f"terrain_ramp_{i}", rgba=np.array(colour(b)),
                                    **world(i))  # fmt: skip
            continue
        spec.worldbody.add_geom(name=f"terrain_box_{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                size=[(b.x[1] - b.x[0]) / 2, (b.y[1] - b.y[0]) / 2, b.height / 2],
                                pos=[(b.x[0] + b.x[1]) / 2, (b.y[0] + b.y[1]) / 2, floor_z + b.height / 2],
                                quat=[np.cos(b.yaw / 2), 0.0, 0.0, np.sin(b.yaw / 2)],
                                rgba=np.array(colour(b)), **world(i))  # fmt: skip


HFIELD_STEP = 0.01  # m, the height field's grid: its triangles within 0.02 mm of the smooth surface (tests)
HFIELD_PAD = 1.0  # m beyond the map's grid, where the planner continues its edge heights
HFIELD_MAX_SAMPLES = 400_000  # (a coarser grid beyond that)


def _add_elevation(spec, terrain: Terrain, floor_z: float, params: dict) -> None:
    """Uneven ground as a MuJoCo height field sampled from the planner's smooth surface, on the floor, with a
    trench where a gap is (:meth:`~pdircol.model.terrain.Terrain.ground_samples`). MuJoCo scales the samples to
    [0, 1] itself: they are given so, and the geom placed at the lowest."""
    xs, ys, z = terrain.ground_samples(pad=HFIELD_PAD, step=HFIELD_STEP, max_samples=HFIELD_MAX_SAMPLES)
    lo, span = float(z.min()), max(float(np.ptp(z)), 1e-6)
    spec.add_hfield(name="terrain_elevation", size=[(xs[-1] - xs[0]) / 2, (ys[-1] - ys[0]) / 2, span, 0.05],
                    nrow=len(ys), ncol=len(xs), userdata=((z - lo) / span).ravel().tolist())  # fmt: skip
    spec.worldbody.add_geom(name="terrain_elevation", type=mujoco.mjtGeom.mjGEOM_HFIELD,
                            hfieldname="terrain_elevation", pos=[(xs[0] + xs[-1]) / 2, (ys[0] + ys[-1]) / 2,
                                                                 floor_z + lo],
                            rgba=np.array(meshes.terrain_rgba(0.0, 1.0)), **params)  # fmt: skip


def _ground_tiles(terrain: Terrain, extent: float = _GROUND_EXTENT):
    """Rectangles ``(x, y)`` covering the ground within ``extent`` of the origin except the gaps; on uneven ground
    also except the height field's rectangle (the gaps inside it are its trenches), so that the tiles do not grow
    with a map's holes."""
    holes = [(g.x, g.y) for g in terrain.gaps]
    if terrain.elevation is not None:
        (x0, x1), (y0, y1) = terrain.elevation.x, terrain.elevation.y
        field = ((x0 - HFIELD_PAD, x1 + HFIELD_PAD), (y0 - HFIELD_PAD, y1 + HFIELD_PAD))
        holes = [h for h in holes if not _within(h, field)] + [field]

    def edges(axis):
        cuts = {-extent, extent}
        for h in holes:
            cuts |= {float(np.clip(c, -extent, extent)) for c in h[axis]}
        return sorted(cuts)

    xs, ys = edges(0), edges(1)
    tiles = []
    for x0, x1 in zip(xs[:-1], xs[1:], strict=True):
        for y0, y1 in zip(ys[:-1], ys[1:], strict=True):
            centre = ((x0 + x1) / 2,) * 2, ((y0 + y1) / 2,) * 2
            if x1 > x0 and y1 > y0 and not any(_within(centre, h) for h in holes):
                tiles.append(((x0, x1), (y0, y1)))
    return tiles


def _within(a, b) -> bool:
    """Whether the rectangle ``a = (x, y)`` lies within the rectangle ``b`` (edges included)."""
    return all(b[k][0] <= a[k][0] and a[k][1] <= b[k][1] for k in (0, 1))
