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
  and its other primitives (shins, thighs, trunk; ``body_contacts``) as the colliding robot geoms, and the
  ``robot.visual_model`` shapes as non-colliding visuals (group 2),
  meshes exported once to binary STL in a cache directory. The physics never depends on the meshes; if they
  cannot be exported or compiled, the model is built without them (warning).

Coordinates. Pinocchio ``q = [p, quat(x y z w), joints]``, ``v = [v_B, w_B, qdot]`` (base twist in the base
frame). MuJoCo ``qpos = [p, quat(w x y z), joints]``, ``qvel = [pdot_W, w_B, qdot]``: the free joint's
linear velocity is in the world frame, its angular velocity in the body frame. Hence ``v = T(q) qvel`` with
``T = blkdiag(R^T, I3, I)`` (``R`` the base orientation), see :func:`velocity_map`. Joint order differs too
(MuJoCo keeps URDF order): ``qpos_adr``/``dof_adr`` map by joint name.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import mujoco
import numpy as np
import pinocchio as pin

from ..model import meshes
from ..model.coordinates import base_rotation
from ..model.robot import Robot
from ..model.terrain import FLAT, Terrain
from .spec import BODY_GEOM_PREFIX, build_spec

# The simulated feet/floor friction coefficient (a property of the simulated world, not the planner's cone mu): a
# rubber foot on a floor. `pdircol track --friction` changes it. A terrain surface with a friction of its own in the
# task keeps that one (pdircol.sim.spec).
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
    body_geoms: list[int] = field(default_factory=list)  # the robot's non-foot primitives (colliding: body_contacts)
    terrain_geoms: list[int] = field(default_factory=list)  # the floor (or its tiles), boxes and ramps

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


def build_sim_model(
    robot: Robot,
    friction: float = SIM_FRICTION,
    timestep: float = 0.001,
    mass_scale: float = 1.0,
    solref=(0.005, 1.0),
    cache_dir=None,
    terrain: Terrain = FLAT,
    visuals: bool = True,
    body_contacts: bool = True,
) -> SimModel:
    """Compile a MuJoCo model of ``robot`` on ``terrain`` (default a flat floor; see the module docstring for what
    is matched).

    ``friction`` is the feet/floor sliding friction coefficient, ``solref`` the contact (timeconst, dampratio),
    ``mass_scale`` multiplies every body mass and inertia (model-mismatch experiments). Visual meshes are
    exported to STL in ``cache_dir`` (default ``~/.cache/pdircol/mujoco/<robot-name>/``) the first time; without
    ``visuals`` (a simulation that is not drawn) there are none: they neither collide nor carry mass (the bodies'
    inertias are Pinocchio's), so the physics is the same. ``body_contacts``: the robot's collision primitives other
    than the feet (shins, thighs, trunk) collide with the terrain too; without, only the feet do, as in the plan.
    """
    directory = meshes.cache_dir(robot.name, cache_dir)
    try:
        spec, spheres, floor_z, _ = build_spec(robot, friction, timestep, mass_scale, solref, directory, visuals,
                                               terrain, body_contacts)  # fmt: skip
        mj_model = spec.compile()
    except Exception as exc:
        if "mesh" not in str(exc).lower() and "stl" not in str(exc).lower():
            raise
        warnings.warn(f"MuJoCo model of '{robot.name}' built without visual meshes: {exc}", stacklevel=2)
        spec, spheres, floor_z, _ = build_spec(robot, friction, timestep, mass_scale, solref, directory, False, terrain,
                                               body_contacts)  # fmt: skip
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
        body_geoms=[g for g in range(mj_model.ngeom) if (mj_model.geom(g).name or "").startswith(BODY_GEOM_PREFIX)],
        terrain_geoms=[g for g in range(mj_model.ngeom) if mj_model.geom_bodyid[g] == 0
                       and (mj_model.geom(g).name or "").startswith(("floor", "terrain_"))],
    )
