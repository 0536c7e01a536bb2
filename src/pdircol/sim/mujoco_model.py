"""A MuJoCo model built at run time from a pdircol :class:`~pdircol.model.robot.Robot` (no hand-written XML per robot).

The kinematic tree (bodies, joint axes, joint limits) is read from the robot's URDF with ``mujoco.MjSpec``;
everything that must agree with the Pinocchio model the planner uses is then overwritten from Pinocchio:

* **Inertias.** Each MuJoCo body carrying a Pinocchio joint gets exactly that joint's Pinocchio inertia (mass,
  COM, full rotational inertia about the COM, in the joint frame). Pinocchio has already merged the inertias of
  the links attached by fixed joints (HyQ: ``base_link`` + ``trunk`` + ``trunk_imu``, ``lowerleg`` + ``foot``),
  so those welded MuJoCo bodies are made massless. This also removes HyQ's dummy ``1e-6`` inertias (all six
  entries ``1e-6``: singular, rejected by MuJoCo's compiler) without any balancing/bounding: mass, COM and
  inertia are Pinocchio's to round-off. ``inertiafromgeom`` is off, so geoms add no mass.
* **Joints.** The URDF's damping / friction are imported by MuJoCo; Pinocchio has none, so damping,
  frictionloss and armature are zeroed. Joint limits are kept (as constraints, inactive inside the range).
* **Root.** A free joint at the origin of the URDF root link (= Pinocchio's base frame; ``alignfree`` off, so
  MuJoCo does not move it to the inertial frame).
* **Geometry.** The URDF's own geoms are dropped before parsing (MuJoCo cannot read ``.dae`` and does not know
  ``package://``). Instead, the geoms Pinocchio loaded are added: the foot spheres of ``robot.collision_model``
  as the only colliding robot geoms, and the ``robot.visual_model`` shapes as non-colliding visuals (group 2),
  meshes exported once to binary STL in a cache directory. The physics never depends on the meshes; if they
  cannot be exported or compiled, the model is built without them (warning).

Coordinates. Pinocchio ``q = [p, quat(x y z w), joints]``, ``v = [v_B, w_B, qdot]`` (base twist in the base
frame). MuJoCo ``qpos = [p, quat(w x y z), joints]``, ``qvel = [pdot_W, w_B, qdot]``: the free joint's
linear velocity is in the world frame, its angular velocity in the body frame. Hence ``v = T(q) qvel`` with
``T = blkdiag(R^T, I3, I)`` (``R`` the base orientation), see :func:`velocity_map`. Joint order differs too
(MuJoCo keeps URDF order): ``qpos_adr``/``dof_adr`` map by joint name.
"""

from __future__ import annotations

import os
import re
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from ..model import meshes
from ..model.coordinates import base_rotation
from ..model.robot import Robot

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
# Fallback foot sphere (a robot whose collision model has no sphere at a foot frame).
_DEFAULT_FOOT_RADIUS = 0.02
# The simulated feet/floor friction coefficient (a property of the simulated world, not the planner's cone mu): a
# rubber foot on a floor. `pdircol track --friction` changes it.
SIM_FRICTION = 1.0


@dataclass
class SimModel:
    """A compiled MuJoCo model of a :class:`Robot` and the maps between the two state conventions."""

    model: mujoco.MjModel
    robot: Robot
    qpos_adr: np.ndarray  # (nu,) MuJoCo qpos address of each actuated joint, in Pinocchio's joint order
    dof_adr: np.ndarray  # (nu,) MuJoCo qvel address of each actuated joint, Pinocchio order
    act_of_joint: np.ndarray  # (nu,) actuator index for each Pinocchio joint
    foot_geoms: list[int]  # MuJoCo geom id of each foot's contact geom, order of robot.feet
    floor_geom: int = -1
    floor_height: float = 0.0  # z of the floor plane (HyQ: minus the foot-sphere radius)
    foot_radius: np.ndarray | None = None  # (nfeet,) radius of each foot sphere
    root_qpos_adr: int = 0
    root_dof_adr: int = 0

    # state conversion ----------------------------------------------------------------------------------
    def to_mujoco(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio ``(q, v)`` -> MuJoCo ``(qpos, qvel)``."""
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        qpos = np.zeros(self.model.nq)
        qvel = np.zeros(self.model.nv)
        a, b = self.root_qpos_adr, self.root_dof_adr
        quat = q[3:7] / np.linalg.norm(q[3:7])
        qpos[a : a + 3] = q[:3]
        qpos[a + 3 : a + 7] = [quat[3], quat[0], quat[1], quat[2]]
        qpos[self.qpos_adr] = q[7:]
        R = pin.Quaternion(quat).toRotationMatrix()
        qvel[b : b + 3] = R @ v[:3]
        qvel[b + 3 : b + 6] = v[3:6]
        qvel[self.dof_adr] = v[6:]
        return qpos, qvel

    def from_mujoco(self, qpos, qvel) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo ``(qpos, qvel)`` -> Pinocchio ``(q, v)``."""
        qpos = np.asarray(qpos, dtype=float)
        qvel = np.asarray(qvel, dtype=float)
        a, b = self.root_qpos_adr, self.root_dof_adr
        w, x, y, z = qpos[a + 3 : a + 7]
        quat = np.array([x, y, z, w]) / np.linalg.norm([x, y, z, w])
        q = np.concatenate([qpos[a : a + 3], quat, qpos[self.qpos_adr]])
        R = pin.Quaternion(quat).toRotationMatrix()
        v = np.concatenate([R.T @ qvel[b : b + 3], qvel[b + 3 : b + 6], qvel[self.dof_adr]])
        return q, v

    def velocity_map(self, q) -> np.ndarray:
        """``T(q)`` (nv x nv, Pinocchio-indexed rows, MuJoCo-indexed columns) with ``v_pin = T qvel``.

        Kinetic energy and power are invariant, so ``M_mj = T^T M_pin T`` and generalized forces map as
        ``qfrc = T^T tau_pin``. Accelerations pick up a velocity term, ``a_pin = T qacc + Tdot qvel`` with
        ``Tdot qvel = [-w_B x v_B, 0, 0]`` (from ``d/dt R^T = -[w_B]x R^T``); hence MuJoCo's bias
        ``qfrc_bias = T^T rnea(q, v, a0)`` with ``a0 = [-w_B x v_B, 0, 0]`` (the Pinocchio acceleration of
        ``qacc = 0``), not ``T^T rnea(q, v, 0)``.
        """
        q = np.asarray(q, dtype=float)
        nv = self.model.nv
        T = np.zeros((nv, nv))
        b = self.root_dof_adr
        R = base_rotation(q)
        T[0:3, b : b + 3] = R.T
        T[3:6, b + 3 : b + 6] = np.eye(3)
        T[6 + np.arange(len(self.dof_adr)), self.dof_adr] = 1.0
        return T

    # data helpers --------------------------------------------------------------------------------------
    def set_state(self, data: mujoco.MjData, q, v) -> None:
        """Write the Pinocchio state ``(q, v)`` into ``data`` and run ``mj_forward``."""
        data.qpos[:], data.qvel[:] = self.to_mujoco(q, v)
        mujoco.mj_forward(self.model, data)

    def get_state(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """The Pinocchio state ``(q, v)`` of ``data``."""
        return self.from_mujoco(data.qpos, data.qvel)

    def saturate(self, tau) -> np.ndarray:
        """Joint torques (Pinocchio order) as the actuators apply them: clipped to their control range, which
        :func:`build_sim_model` sets from ``robot.tau_limit``."""
        lo, hi = self.model.actuator_ctrlrange[self.act_of_joint].T
        return np.clip(np.asarray(tau, dtype=float), lo, hi)

    def apply_torque(self, data: mujoco.MjData, tau) -> None:
        """Joint torques in Pinocchio's joint order -> ``data.ctrl`` (clamped by MuJoCo to ``±tau_limit``)."""
        data.ctrl[self.act_of_joint] = np.asarray(tau, dtype=float)


# --------------------------------------------------------------------------------------------------------
# model construction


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


def _foot_spheres(robot: Robot) -> list[tuple[int, pin.SE3, float]]:
    """(parent joint, placement in the joint frame, radius) of each foot's contact sphere.

    The sphere of ``robot.collision_model`` on the foot frame's parent joint whose centre is nearest to the
    foot frame (HyQ: centred on it); a sphere of radius ``_DEFAULT_FOOT_RADIUS`` at the frame otherwise.
    """
    model = robot.model
    out, missing = [], []
    for name, fid in zip(robot.feet, robot.foot_ids, strict=True):
        frame = model.frames[fid]
        best = None
        if robot.collision_model is not None:
            for obj in robot.collision_model.geometryObjects:
                if obj.parentJoint != frame.parentJoint or type(obj.geometry).__name__ != "Sphere":
                    continue
                r = float(obj.geometry.radius)
                d = np.linalg.norm(obj.placement.translation - frame.placement.translation)
                if d <= r + 0.01 and (best is None or d < best[0]):
                    best = (d, obj.placement, r)
        if best is None:
            missing.append(name)
            best = (0.0, pin.SE3(np.eye(3), frame.placement.translation.copy()), _DEFAULT_FOOT_RADIUS)
        out.append((frame.parentJoint, best[1], best[2]))
    if missing:
        warnings.warn(
            f"no collision sphere at the foot frames {', '.join(missing)} of '{robot.name}'; simulating each as "
            f"a sphere of radius {_DEFAULT_FOOT_RADIUS} m centred on the frame",
            stacklevel=3,
        )
    return out


def _add_visuals(spec: mujoco.MjSpec, bodies: dict, robot: Robot, directory: str) -> int:
    """Non-colliding visual geoms (group 2) from ``robot.visual_model``; returns the number of meshes."""
    assets: dict[str, str] = {}  # STL path -> mesh asset name (one asset per file)
    skipped = []
    for obj in robot.visual_model.geometryObjects:
        body = bodies.get(obj.parentJoint)
        if body is None:
            continue
        g = obj.geometry
        kind = type(g).__name__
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
        if kind == "Sphere":
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[g.radius, 0, 0], **kw)
        elif kind == "Box":
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=np.asarray(g.halfSide, dtype=float), **kw)
        elif kind == "Cylinder":
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[g.radius, g.halfLength, 0], **kw)
        elif kind == "Capsule":
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[g.radius, g.halfLength, 0], **kw)
        else:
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


def _build_spec(robot, friction, timestep, mass_scale, solref, directory, visuals: bool):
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
    # Foot contact spheres: the only robot geoms that collide (with the floor only).
    contact = dict(
        condim=3,
        friction=np.array([friction, 0.005, 0.0001]),
        solref=np.asarray(solref, dtype=float),
        solimp=np.asarray(_SOLIMP, dtype=float),
        mass=0.0,
        density=0.0,
    )
    spheres = _foot_spheres(robot)
    for name, (jid, placement, radius) in zip(robot.feet, spheres, strict=True):
        pos, quat = _se3_pos_quat(placement)
        bodies[jid].add_geom(name=f"{name}_contact", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], pos=pos,
                             quat=quat, contype=1, conaffinity=0, group=0, rgba=np.array([0.1, 0.1, 0.1, 1.0]),
                             **contact)  # fmt: skip
    # Floor: the planner's ground is z = 0 for the foot frames at q_stand. The sphere touches the ground with
    # its lowest point, so the plane is put through the lowest points of the foot spheres at q_stand, i.e.
    # z = -radius for HyQ (sphere centres = foot frames at z = 0).
    pdata = robot.model.createData()
    pin.forwardKinematics(robot.model, pdata, robot.q_stand)
    floor_z = float(np.mean([(pdata.oMi[jid] * placement).translation[2] - r for jid, placement, r in spheres]))
    _add_floor(spec, floor_z, contact)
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


def _add_floor(spec, floor_z: float, contact: dict) -> None:
    """The ground plane at ``floor_z`` with the feet's contact parameters, and the looks (checker, sky, sun)."""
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
    spec.worldbody.add_geom(
        name="floor",
        material="floor_grid",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0, 0, 0.05],
        pos=[0, 0, floor_z],
        contype=0,
        conaffinity=1,
        margin=_FLOOR_MARGIN,
        rgba=np.array([0.8, 0.8, 0.8, 1.0]),
        **contact,
    )


def build_sim_model(
    robot: Robot,
    friction: float = SIM_FRICTION,
    timestep: float = 0.001,
    mass_scale: float = 1.0,
    solref=(0.005, 1.0),
    cache_dir=None,
) -> SimModel:
    """Compile a MuJoCo model of ``robot`` on a flat floor (see the module docstring for what is matched).

    ``friction`` is the feet/floor sliding friction coefficient, ``solref`` the contact (timeconst, dampratio),
    ``mass_scale`` multiplies every body mass and inertia (model-mismatch experiments). Visual meshes are
    exported to STL in ``cache_dir`` (default ``~/.cache/pdircol/mujoco/<robot-name>/``) the first time.
    """
    directory = meshes.cache_dir(robot.name, cache_dir)
    try:
        spec, spheres, floor_z, _ = _build_spec(robot, friction, timestep, mass_scale, solref, directory, True)
        mj_model = spec.compile()
    except Exception as exc:
        if "mesh" not in str(exc).lower() and "stl" not in str(exc).lower():
            raise
        warnings.warn(f"MuJoCo model of '{robot.name}' built without visual meshes: {exc}", stacklevel=2)
        spec, spheres, floor_z, _ = _build_spec(robot, friction, timestep, mass_scale, solref, directory, False)
        mj_model = spec.compile()

    names = robot.joint_names
    jids = [mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
    acts = [mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{n}_motor") for n in names]
    root = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, "root_joint")
    feet = [mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, f"{n}_contact") for n in robot.feet]
    if mj_model.nv != robot.nv or mj_model.nq != robot.nq or min(jids + acts + feet) < 0:
        raise RuntimeError(f"MuJoCo model of '{robot.name}' does not match the Pinocchio model")
    return SimModel(
        model=mj_model,
        robot=robot,
        qpos_adr=np.array([mj_model.jnt_qposadr[j] for j in jids], dtype=int),
        dof_adr=np.array([mj_model.jnt_dofadr[j] for j in jids], dtype=int),
        act_of_joint=np.array(acts, dtype=int),
        foot_geoms=feet,
        floor_geom=mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, "floor"),
        floor_height=floor_z,
        foot_radius=np.array([r for _, _, r in spheres]),
        root_qpos_adr=int(mj_model.jnt_qposadr[root]),
        root_dof_adr=int(mj_model.jnt_dofadr[root]),
    )
