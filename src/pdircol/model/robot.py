"""Robot model: a floating-base Pinocchio model, its contact points and its limits.

A robot is loaded by example-robot-data name (``hyq``) or from a URDF path with a free-flyer root joint.
Contact points are named frames (HyQ: ``lf_foot rf_foot lh_foot rh_foot``, the foot-sphere centres).
The world is placed so that the ground is ``z = 0`` for the contact frames at the standing configuration.

Conventions (Pinocchio): ``q = [x y z qx qy qz qw joints]``, ``v = [v w joints]`` with the base twist in
the base frame, joints in the model's order.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from ..errors import TaskError


@dataclass
class ContactSet:
    """Pinocchio constraint objects for one subset of the feet (point contacts, world-aligned forces)."""

    mask: tuple[bool, ...]
    frame_ids: list[int]
    models: pin.StdVec_RigidConstraintModel
    datas: pin.StdVec_RigidConstraintData
    data: pin.Data  # a Data of its own: initConstraintDynamics sizes it for this subset

    @property
    def k(self) -> int:
        """Number of scalar constraints (3 per stance foot)."""
        return 3 * len(self.frame_ids)


@dataclass
class Robot:
    """A floating-base robot with named contact frames.

    Attributes are read-only by convention; build one with :func:`load_robot`.
    """

    name: str
    model: pin.Model
    feet: list[str]
    foot_ids: list[int]
    q_stand: np.ndarray
    tau_limit: np.ndarray
    q_lower: np.ndarray
    q_upper: np.ndarray
    v_limit: np.ndarray
    urdf_path: str | None = None
    collision_model: pin.GeometryModel | None = None
    # (URDF path, package directories) of the visual meshes, loaded on first use of :attr:`visual_model` (only the
    # simulator's pictures, the video and the viewer need them; Go1's take 2 s to load, its whole plan 1 s)
    visual_source: tuple | None = field(default=None, repr=False)
    prox: pin.ProximalSettings = field(default_factory=lambda: pin.ProximalSettings(1e-12, 1e-12, 0, 1))
    assumptions: list = field(default_factory=list)  # what load_robot assumed about the model, one line each
    _contact_sets: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        self.data = self.model.createData()
        self._visual_model = None
        self._visual_tried = False

    @property
    def visual_model(self) -> pin.GeometryModel | None:
        """The visual geometry (meshes), loaded on first use; None if the URDF's meshes cannot be loaded."""
        if not self._visual_tried and self.visual_source is not None:
            self._visual_tried = True
            urdf, dirs = self.visual_source
            try:
                self._visual_model = pin.buildGeomFromUrdf(self.model, urdf, pin.VISUAL, package_dirs=list(dirs))
            except Exception:  # missing or unreadable meshes: no visuals
                pass
        return self._visual_model

    # sizes -----------------------------------------------------------------------------------------
    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def nv(self) -> int:
        return self.model.nv

    @property
    def nu(self) -> int:
        return self.model.nv - 6

    @property
    def nfeet(self) -> int:
        return len(self.feet)

    @property
    def joint_names(self) -> list[str]:
        return [self.model.names[i] for i in range(2, self.model.njoints)]

    @property
    def mass(self) -> float:
        return float(pin.computeTotalMass(self.model))

    @property
    def gravity(self) -> float:
        return float(np.linalg.norm(self.model.gravity.linear))

    @property
    def weight(self) -> float:
        """``m g`` (N), the robot's weight: the scale of its contact forces."""
        return self.mass * self.gravity

    def leg_dofs(self, foot: int) -> list[int]:
        """Indices in ``v`` (and in the optimizer's ``s``) of the joints of ``foot``'s leg, from the hip."""
        return [int(self.model.joints[j].idx_v) for j in _leg_chains(self)[foot]]

    def hip_joints(self) -> list[int]:
        """For every foot, the first joint of its leg (the joint on the path to the root whose parent is the
        floating base)."""
        return [chain[0] for chain in _leg_chains(self)]

    @property
    def leg_height(self) -> float:
        """Mean height of the hips above the feet at the standing configuration (m): the length scale of the
        task defaults (:mod:`pdircol.ocp.defaults`)."""
        d = self.model.createData()
        pin.framesForwardKinematics(self.model, d, self.q_stand)
        return float(np.mean([d.oMi[h].translation[2] - d.oMf[f].translation[2]
                              for h, f in zip(self.hip_joints(), self.foot_ids, strict=True)]))  # fmt: skip

    @functools.cached_property
    def reach(self) -> float:
        """An upper bound on how far a foot can be from the base origin (m): the sum of the lengths of its leg's
        links (joint placements, then the foot frame), the longest leg; by the triangle inequality no posture puts
        a foot farther."""
        m = self.model
        out = 0.0
        for chain, fid in zip(_leg_chains(self), self.foot_ids, strict=True):
            links = [np.linalg.norm(m.jointPlacements[j].translation) for j in chain]
            out = max(out, float(sum(links) + np.linalg.norm(m.frames[fid].placement.translation)))
        return out

    # contacts --------------------------------------------------------------------------------------
    def contact_set(self, mask) -> ContactSet:
        """Constraint models of the stance feet in ``mask`` (one bool per foot), cached."""
        mask = tuple(bool(b) for b in mask)
        if len(mask) != self.nfeet:
            raise ValueError(f"contact mask {mask} has {len(mask)} entries, the robot has {self.nfeet} feet")
        cs = self._contact_sets.get(mask)
        if cs is None:
            models = pin.StdVec_RigidConstraintModel()
            ids = [fid for fid, on in zip(self.foot_ids, mask, strict=True) if on]
            for fid in ids:
                fr = self.model.frames[fid]
                models.append(
                    pin.RigidConstraintModel(
                        pin.ContactType.CONTACT_3D,
                        self.model,
                        fr.parentJoint,
                        fr.placement,
                        pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
                    )
                )
            datas = pin.StdVec_RigidConstraintData()
            for cm in models:
                datas.append(cm.createData())
            data = self.model.createData()
            pin.initConstraintDynamics(self.model, data, models, datas)
            cs = ContactSet(mask, ids, models, datas, data)
            self._contact_sets[mask] = cs
        return cs

    # kinematics helpers ------------------------------------------------------------------------------
    def foot_positions(self, q: np.ndarray) -> np.ndarray:
        """World positions of all contact frames, shape (nfeet, 3)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array([self.data.oMf[f].translation for f in self.foot_ids])

    def foot_jacobians(self, q: np.ndarray) -> np.ndarray:
        """Linear world-aligned Jacobians of all contact frames, shape (nfeet, 3, nv)."""
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return np.array(
            [pin.getFrameJacobian(self.model, self.data, f, pin.LOCAL_WORLD_ALIGNED)[:3] for f in self.foot_ids]
        )

    def foot_velocities(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """World-aligned linear velocities of all contact frames, shape (nfeet, 3)."""
        pin.forwardKinematics(self.model, self.data, q, v)
        pin.updateFramePlacements(self.model, self.data)
        return np.array(
            [pin.getFrameVelocity(self.model, self.data, f, pin.LOCAL_WORLD_ALIGNED).linear for f in self.foot_ids]
        )

    def standing_torque(self) -> np.ndarray:
        """Joint torques holding the standing configuration with all feet down (least-norm forces)."""
        return self.holding_torque(self.q_stand)

    def holding_torque(self, q: np.ndarray, mask=None) -> np.ndarray:
        """Joint torques holding ``q`` at rest on the feet of ``mask`` (default: all), least-norm contact forces."""
        g = pin.computeGeneralizedGravity(self.model, self.data, q)
        J = self.foot_jacobians(q)
        if mask is not None:
            J = J[np.asarray(mask, dtype=bool)]
        J = J.reshape(-1, self.nv)
        # g = S^T tau + J^T lam: the base rows fix lam (least norm), the joint rows then give tau.
        lam = np.linalg.lstsq(J[:, :6].T, g[:6], rcond=None)[0]
        return g[6:] - J[:, 6:].T @ lam


def _frames_like(model: pin.Model, word: str) -> list[str]:
    return [f.name for f in model.frames if word in f.name]


def default_feet(model: pin.Model, q: np.ndarray, spec: str) -> list[str]:
    """A quadruped's four foot frames when a task does not name them: the body frames whose names contain "foot"
    (any case), ordered front left, front right, hind left, hind right by where they are at ``q`` in the base's
    frame (the order of the contact strings)."""
    names = [f.name for f in model.frames if f.type == pin.FrameType.BODY and "foot" in f.name.lower()]
    if len(names) != 4:
        found = f"frames like feet: {', '.join(names)}" if names else "no frame named like a foot"
        raise TaskError("robot.feet", f"'{spec}' does not have four frames named like feet ({found}); give the contact "
                        "frame names")  # fmt: skip
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    p = np.array([data.oMf[model.getFrameId(n)].translation for n in names])
    front, left = p[:, 0] > np.median(p[:, 0]), p[:, 1] > np.median(p[:, 1])
    order = sorted(range(4), key=lambda i: (not front[i], not left[i]))
    if len({(bool(front[i]), bool(left[i])) for i in order}) != 4:
        raise TaskError("robot.feet", f"cannot tell the front/hind and left/right feet of '{spec}' apart "
                        f"({', '.join(names)}); give the contact frame names in that order")  # fmt: skip
    return [names[i] for i in order]


def load_robot(
    spec: str,
    feet: list[str] | None,
    standing: list[float] | None = None,
    torque_limit: float | list[float] | None = None,
) -> Robot:
    """Load a robot by example-robot-data name or URDF path (free-flyer base added).

    ``feet``: the contact frames (None or empty: :func:`default_feet`, said in ``assumptions``).
    ``standing`` overrides the joint part of the standing configuration (model's joint order).
    ``torque_limit`` overrides the model's effort limits (one number or one per joint).
    """
    model, collision_model, visual_source, urdf_path, q_ref = _load_model(spec)
    if q_ref is None:
        q_ref = pin.neutral(model)
    inferred = not feet
    if inferred:
        feet = default_feet(model, q_ref, spec)
    foot_ids = _foot_frames(model, feet, spec)
    nu = model.nv - 6
    q_stand = q_ref.copy()
    if standing is not None:
        standing = np.asarray(standing, dtype=float)
        if standing.shape != (nu,):
            raise TaskError("robot.standing", f"needs {nu} joint angles (model order), got {standing.size}")
        q_stand[7:] = standing
    q_stand = _level(model, foot_ids, q_stand)
    tau_limit = None
    if torque_limit is not None:
        given = np.asarray(torque_limit, dtype=float)
        if given.ndim and given.size != nu:
            raise TaskError("limits.torque", f"needs one number or {nu} (one per joint, in the model's order), "
                            f"got {given.size}")  # fmt: skip
        tau_limit = np.broadcast_to(given, (nu,)).copy()
        if np.any(~np.isfinite(tau_limit)) or np.any(tau_limit <= 0):
            raise TaskError("limits.torque", "torque limits must be finite and positive")
    q_lower = np.array(model.lowerPositionLimit[7:], dtype=float)
    q_upper = np.array(model.upperPositionLimit[7:], dtype=float)
    bad = ~(np.isfinite(q_lower) & np.isfinite(q_upper) & (q_lower < q_upper))
    q_lower[bad], q_upper[bad] = -np.pi, np.pi
    v_limit = np.array(model.velocityLimit[6:], dtype=float)
    v_limit[~np.isfinite(v_limit) | (v_limit <= 0)] = 100.0
    robot = Robot(
        name=spec,
        model=model,
        feet=list(feet),
        foot_ids=foot_ids,
        q_stand=q_stand,
        tau_limit=np.array(model.effortLimit[6:], dtype=float) if tau_limit is None else tau_limit,
        q_lower=q_lower,
        q_upper=q_upper,
        v_limit=v_limit,
        urdf_path=urdf_path,
        collision_model=collision_model,
        visual_source=visual_source,
    )
    if inferred:
        robot.assumptions.append(f"robot.feet not given: the model's feet {', '.join(feet)} (front left, front right, "
                                 "hind left, hind right: the order of the contact strings)")  # fmt: skip
    if standing is None:
        _assume_standing(robot)
    if tau_limit is None:
        _assume_torque_limits(robot)
    return robot


def _load_model(spec: str):
    """Pinocchio model (free-flyer base), collision model, where the visual meshes are (URDF path, package
    directories), URDF path and the reference posture (if the model comes with one) of an example-robot-data name or
    a URDF path."""
    collision_model = visual_source = None
    urdf_path = None
    q_ref = None
    if spec.endswith(".urdf") or os.path.sep in spec:
        if not os.path.isfile(spec):
            raise TaskError("robot.model", f"no URDF file at '{spec}'; give an example-robot-data name or a path")
        urdf_path = os.path.abspath(spec)
        try:
            model = pin.buildModelFromUrdf(urdf_path, pin.JointModelFreeFlyer())
        except Exception as exc:  # pinocchio raises plain RuntimeError/ValueError
            raise TaskError("robot.model", f"cannot parse URDF '{spec}': {str(exc).splitlines()[0]}") from None
        mesh_dir = os.path.dirname(os.path.dirname(urdf_path))
        try:
            collision_model = pin.buildGeomFromUrdf(model, urdf_path, pin.COLLISION, package_dirs=[mesh_dir])
            visual_source = (urdf_path, (mesh_dir,))
        except Exception:
            collision_model = None
    else:
        import example_robot_data as erd

        if spec not in erd.ROBOTS:
            known = ", ".join(sorted(erd.ROBOTS))
            raise TaskError("robot.model", f"unknown robot '{spec}'; use a .urdf path or one of: {known}")
        model, collision_model, visual_source, urdf_path, q_ref = _load_erd(erd, spec)
    if model.nq < 7 or model.joints[1].shortname() != "JointModelFreeFlyer":
        raise TaskError("robot.model", f"'{spec}' has no free-flyer base joint; pdircol plans floating-base robots")
    if any(model.joints[i].nv != 1 for i in range(2, model.njoints)):
        raise TaskError(
            "robot.model", f"'{spec}' has multi-DoF joints besides the base; only 1-DoF joints are supported"
        )
    return model, collision_model, visual_source, urdf_path, q_ref


def _load_erd(erd, spec: str):
    """An example-robot-data robot as its loader builds it, but without the visual meshes, which
    ``example_robot_data.load`` always reads (Go1's: 2.0 s, ANYmal's 1.2 s, A1's 0.6 s; the model, collision
    geometry and reference posture take milliseconds). The loader's own recipe (model path, free-flyer URDF model,
    the SRDF's reference posture by its ``readParamsFromSrdf``) for a plain ``RobotLoader`` with a URDF; any other
    loader (its own ``__init__``, an SDF) through ``example_robot_data.load``. A test checks both ways agree."""
    from os.path import join

    from example_robot_data.utils import RobotLoader, getModelPath, readParamsFromSrdf

    cls = erd.ROBOTS[spec]
    plain = (issubclass(cls, RobotLoader) and cls.urdf_filename and cls.free_flyer
             and all("__init__" not in c.__dict__ for c in cls.__mro__ if c is not RobotLoader and c is not object))
    if not plain:
        w = erd.load(spec)
        return w.model, w.collision_model, None, getattr(w, "urdf", None), np.array(w.q0, dtype=float)
    rel = join(cls.path, cls.urdf_subpath, cls.urdf_filename)
    root = getModelPath(rel)
    urdf = join(root, rel)
    dirs = (join(root, "../.."),)
    model = pin.buildModelFromUrdf(urdf, pin.JointModelFreeFlyer())
    collision_model = pin.buildGeomFromUrdf(model, urdf, pin.COLLISION, package_dirs=list(dirs))
    if cls.srdf_filename:
        srdf = join(root, cls.path, cls.srdf_subpath, cls.srdf_filename)
        q0 = readParamsFromSrdf(model, srdf, False, cls.has_rotor_parameters, cls.ref_posture)
    else:
        q0 = pin.neutral(model)
    return model, collision_model, (urdf, dirs), urdf, np.array(q0, dtype=float)


def _foot_frames(model, feet: list[str], spec: str) -> list[int]:
    foot_ids = []
    for i, name in enumerate(feet):
        if not model.existFrame(name):
            hint = ", ".join(_frames_like(model, "foot") or _frames_like(model, "FOOT") or [])
            raise TaskError(
                f"robot.feet[{i}]", f"no frame '{name}' in '{spec}'" + (f"; frames like it: {hint}" if hint else "")
            )
        foot_ids.append(model.getFrameId(name))
    if len(set(feet)) != len(feet):
        raise TaskError("robot.feet", "a foot frame is listed twice")
    return foot_ids


def _level(model, foot_ids, q: np.ndarray) -> np.ndarray:
    """``q`` with the base upright over the origin and lowered so that the feet are at ``z = 0``."""
    q = q.copy()
    q[3:7] = [0, 0, 0, 1]
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    z = np.array([data.oMf[f].translation[2] for f in foot_ids])
    if np.ptp(z) > 0.02:
        raise TaskError(
            "robot.standing",
            f"feet are not level at the standing configuration (heights differ by {np.ptp(z):.3f} m)",
        )
    q[2] -= z.mean()
    q[:2] = 0.0
    return q


# A standing pose is reasonable when every leg is bent (the smallest singular value of its foot Jacobian is at least
# STRAIGHT_LEG of the hip height: HyQ, ANYmal, Go1, A1, Solo12, B1, Go2 stand at 0.27-0.54, their straight neutral
# poses at 0-0.06) and its foot is below its hip (horizontal offset < hip height: 0.2-0.4 for those).
STRAIGHT_LEG = 0.15
CROUCH = 0.7  # crouched standing: hips at this fraction of the stretched leg above the feet (those robots: 0.6-0.75)
# Torque limits are implausible above TORQUE_IMPLAUSIBLE m g h per joint; then ASSUMED_TORQUE m g h is used (the
# effort limits of HyQ, ANYmal, Go1 and A1 are 0.30, 0.56, 0.73-1.09 and 1.01 m g h; solo12's URDF says 189).
TORQUE_IMPLAUSIBLE = 10.0
ASSUMED_TORQUE = 0.7


def _leg_chains(robot: Robot) -> list[list[int]]:
    """Joint ids of every leg, from the hip to the foot."""
    m = robot.model
    chains = []
    for fid in robot.foot_ids:
        j, chain = m.frames[fid].parentJoint, []
        while j > 1:
            chain.append(j)
            j = m.parents[j]
        chains.append(chain[::-1])
    return chains


def _stands_reasonably(robot: Robot) -> bool:
    m, d = robot.model, robot.model.createData()
    pin.computeJointJacobians(m, d, robot.q_stand)
    pin.framesForwardKinematics(m, d, robot.q_stand)
    for fid, chain in zip(robot.foot_ids, _leg_chains(robot), strict=True):
        hip, foot = d.oMi[chain[0]].translation, d.oMf[fid].translation
        dz, dxy = hip[2] - foot[2], float(np.linalg.norm(hip[:2] - foot[:2]))
        cols = [m.joints[j].idx_v for j in chain]
        J = pin.getFrameJacobian(m, d, fid, pin.LOCAL_WORLD_ALIGNED)[:3, cols]
        if dz <= 0 or dxy > dz or np.linalg.svd(J, compute_uv=False).min() < STRAIGHT_LEG * dz:
            return False
    return True


def _assume_standing(robot: Robot) -> None:
    """If the model's standing pose is not a reasonable stance (straight legs, e.g. ``pin.neutral`` of a URDF, or
    feet not below the hips), crouch by inverse kinematics: each foot below its hip, keeping its lateral offset, the
    hips :data:`CROUCH` of the stretched leg above the feet. Says so in ``robot.assumptions``."""
    if _stands_reasonably(robot):
        return
    from .coordinates import from_pinocchio
    from .posture import inverse_kinematics

    m, d = robot.model, robot.model.createData()
    pin.framesForwardKinematics(m, d, robot.q_stand)
    chains = _leg_chains(robot)
    targets = []
    for fid, chain in zip(robot.foot_ids, chains, strict=True):
        pts = [d.oMi[j].translation for j in chain] + [d.oMf[fid].translation]
        reach = sum(float(np.linalg.norm(b - a)) for a, b in zip(pts[:-1], pts[1:], strict=True))
        hip, foot = pts[0], pts[-1]
        targets.append([hip[0], foot[1], hip[2] - CROUCH * reach])
    targets = np.array(targets)
    base = from_pinocchio(robot.q_stand)[:6]
    best = None
    for sign in (1.0, -1.0):  # bend the knees either way; keep the pose that reaches the targets within limits
        q0 = robot.q_stand[7:].copy()
        for chain in chains:
            if len(chain) >= 2:
                q0[m.joints[chain[-1]].idx_q - 7] += 0.8 * sign
                q0[m.joints[chain[-2]].idx_q - 7] -= 0.4 * sign
        q0 = np.clip(q0, robot.q_lower, robot.q_upper)
        qj = inverse_kinematics(robot, base, targets, q0)
        q = robot.q_stand.copy()
        q[7:] = qj
        pin.framesForwardKinematics(m, d, q)
        err = max(float(np.linalg.norm(d.oMf[f].translation - t)) for f, t in zip(robot.foot_ids, targets,
                                                                                   strict=True))  # fmt: skip
        if best is None or err < best[0] - 1e-6:
            best = (err, q)
    q = _level(m, robot.foot_ids, best[1])
    robot.q_stand = q
    robot.assumptions.append(
        f"robot.standing: the model's standing pose has straight legs or feet not under the hips; assumed a crouch "
        f"with the hips {robot.leg_height:.3f} m above the feet (set robot.standing to choose one)"
    )


def _assume_torque_limits(robot: Robot) -> None:
    """Without ``limits.torque``: the model's effort limits, unless missing or far above what the robot's weight
    and legs need (:data:`TORQUE_IMPLAUSIBLE` m g h); then :data:`ASSUMED_TORQUE` m g h, said in
    ``robot.assumptions``."""
    need = robot.weight * robot.leg_height
    tau = robot.tau_limit
    if np.all(np.isfinite(tau)) and np.all(tau > 0) and tau.max() <= TORQUE_IMPLAUSIBLE * need:
        return
    was = "none" if not np.all(np.isfinite(tau) & (tau > 0)) else f"up to {tau.max():.0f} Nm"
    robot.tau_limit = np.full(robot.nu, ASSUMED_TORQUE * need)
    robot.assumptions.append(
        f"limits.torque: the model's effort limits ({was}) are implausible for {robot.mass:.1f} kg on "
        f"{robot.leg_height:.2f} m legs; assumed {robot.tau_limit[0]:.1f} Nm per joint (set limits.torque)"
    )
