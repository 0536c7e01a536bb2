"""The robot's body against the terrain: its legs and trunk as points with a radius, what the planner keeps above
the terrain (beyond the paper, which guards the feet only) and what the plan's checks measure.

The parts are the collision primitives of ``robot.collision_model`` other than the foot spheres, the ones MuJoCo
collides with the terrain (:mod:`pdircol.sim.spec`): spheres (their centre, with their radius), capsules (points
along the axis, with their radius), cylinders (their rims, and the capsule inside them) and boxes (points on their
edges). Meshes are left out, as MuJoCo leaves them out. A lower leg without a primitive (its link's geometry a mesh,
as on Solo12) is a tube of the foot sphere's radius from the knee to the foot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .dynamics import _base_to_optimizer, _cross_columns
from .feet import foot_radius, foot_spheres
from .robot import Robot
from .terrain import FLAT

POINT_SPACING = 0.04  # m, at most between neighbouring points along an edge, a rim's generatrix or an axis
RIM_POINTS = 12  # vertices of the polygon around each of a cylinder's rims (out from the rim by 3.5 % of its radius)
LOWER_LEG_POINTS = 8  # points along each lower leg (from its joint, not the foot itself): 4.3 cm apart on HyQ


@dataclass(frozen=True)
class BodyPart:
    """A part of the robot as balls: centres ``points`` (n, 3) fixed in its ``joint``'s frame, ``radii`` (n,) (0 for
    the points on a box's edges and a cylinder's rims)."""

    name: str
    joint: int
    points: np.ndarray
    radii: np.ndarray


def _line(a, b, spacing: float = POINT_SPACING) -> np.ndarray:
    """Points from ``a`` to ``b`` (both included), at most ``spacing`` apart."""
    n = max(2, math.ceil(np.linalg.norm(np.subtract(b, a)) / spacing) + 1)
    s = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - s) * np.asarray(a, dtype=float) + s * np.asarray(b, dtype=float)


def shape_points(geometry) -> tuple[np.ndarray, np.ndarray] | None:
    """``(points (n, 3) in the geometry's frame, radii (n,))`` of a coal sphere, capsule, cylinder or box (None for
    other shapes; a cylinder and a capsule have their axis along z, a box its half sides ``halfSide``). Over a plane
    the lowest ball reaches as low as the shape: exactly for spheres, capsules and boxes (a vertex), for cylinders
    up to 3.5 % of the radius lower (the rims' polygons); along edges and axes the points are at most
    :data:`POINT_SPACING` apart, for a terrain's edges."""
    kind = type(geometry).__name__
    if kind == "Sphere":
        return np.zeros((1, 3)), np.array([float(geometry.radius)])
    if kind == "Capsule":
        h = float(geometry.halfLength)
        axis = _line((0, 0, -h), (0, 0, h))
        return axis, np.full(len(axis), float(geometry.radius))
    if kind == "Cylinder":  # its rims as polygons around them, and inside it the capsule of its radius
        r, h = float(geometry.radius), float(geometry.halfLength)
        a = 2 * np.pi * np.arange(RIM_POINTS) / RIM_POINTS
        rim = r / np.cos(np.pi / RIM_POINTS) * np.stack([np.cos(a), np.sin(a)], -1)
        rims = np.concatenate([np.c_[rim, np.full(RIM_POINTS, z)] for z in (-h, h)])
        axis = _line((0, 0, r - h), (0, 0, h - r)) if h > r else np.zeros((0, 3))
        return np.concatenate([rims, axis]), np.r_[np.zeros(len(rims)), np.full(len(axis), r)]
    if kind == "Box":
        hs = np.asarray(geometry.halfSide, dtype=float)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * hs
        edges = [_line(corners[i], corners[j]) for i in range(8) for j in range(i + 1, 8)
                 if np.count_nonzero(corners[i] != corners[j]) == 1]  # fmt: skip
        points = np.unique(np.round(np.concatenate(edges), 12), axis=0)
        return points, np.zeros(len(points))
    return None


PRIMITIVES = ("Sphere", "Capsule", "Cylinder", "Box")  # the coal shapes MuJoCo gets (meshes are left out)


def body_geometries(robot: Robot) -> list:
    """The objects of ``robot.collision_model`` that are primitives (:data:`PRIMITIVES`) on a moving joint, other
    than the foot spheres (:func:`pdircol.model.feet.foot_spheres`): what MuJoCo collides besides the feet
    (:mod:`pdircol.sim.spec`) and what :func:`body_parts` is made of."""
    if robot.collision_model is None:
        return []
    feet = {(jid, tuple(np.round(pl.translation, 9))) for jid, pl, _ in foot_spheres(robot, warn=False)}

    def is_foot(obj):
        return (type(obj.geometry).__name__ == "Sphere"
                and (obj.parentJoint, tuple(np.round(obj.placement.translation, 9))) in feet)  # fmt: skip

    return [obj for obj in robot.collision_model.geometryObjects
            if type(obj.geometry).__name__ in PRIMITIVES and obj.parentJoint != 0 and not is_foot(obj)]  # fmt: skip


def parts_named(robot: Robot, names) -> list[BodyPart]:
    """The robot's :func:`body_parts` named in ``names`` (a task's ``guarded_parts``), in their order."""
    return [p for p in body_parts(robot) if p.name in names]


def closest(clearance: dict[str, float]) -> tuple[str | None, float]:
    """``(part, clearance)`` of the part nearest the terrain in ``{part: clearance}`` (``(None, inf)`` if empty)."""
    if not clearance:
        return None, float("inf")
    name = min(clearance, key=clearance.get)
    return name, clearance[name]


def body_parts(robot: Robot) -> tuple[BodyPart, ...]:
    """The robot's parts other than its feet (module docstring): its collision primitives (named as in the
    collision model), then a tube for each lower leg without one (named ``"<foot> lower leg"``); once per robot.
    A part that is in the ground at the standing pose is taken as part of its foot and left out (said in
    ``robot.assumptions``)."""
    if getattr(robot, "_body_parts", None) is None:
        parts = []
        for obj in body_geometries(robot):
            local, radii = shape_points(obj.geometry)
            points = local @ obj.placement.rotation.T + obj.placement.translation
            parts.append(BodyPart(obj.name, int(obj.parentJoint), points, radii))
        s = np.arange(LOWER_LEG_POINTS) / LOWER_LEG_POINTS
        for name, fid in zip(robot.feet, robot.foot_ids, strict=True):
            frame = robot.model.frames[fid]
            if any(p.joint == frame.parentJoint for p in parts):
                continue
            points = s[:, None] * np.asarray(frame.placement.translation)[None, :]
            parts.append(BodyPart(f"{name} lower leg", int(frame.parentJoint), points,
                                  np.full(len(points), foot_radius(robot))))
        # a part in the ground while the robot stands (a foot modelled as a box or a capsule) belongs to its foot
        kin = BodyKinematics(robot, parts)
        standing = kin.clearance(kin.evaluate(robot.q_stand[None], False)[0], FLAT)
        in_ground = [p.name for p, c in zip(parts, standing, strict=True) if c < 0.0]
        if in_ground:
            robot.assumptions.append(f"collision geometry {', '.join(in_ground)} is in the ground where the robot "
                                     "stands: taken as part of its foot, not kept above the terrain")  # fmt: skip
        robot._body_parts = tuple(p for p in parts if p.name not in in_ground)
    return robot._body_parts


class BodyKinematics:
    """World positions of the points of some :class:`BodyPart` s and their derivatives in optimizer coordinates:
    ``p = o + R c`` of a point ``c`` fixed in its joint's frame ``(o, R)``, ``dp = J_lin - [p - o]x J_ang`` from the
    joint's world-aligned Jacobian."""

    def __init__(self, robot: Robot, parts):
        self.robot, self.data = robot, robot.model.createData()
        self.parts = tuple(parts)
        self.joints = np.unique([p.joint for p in self.parts]).astype(int)
        index = {j: i for i, j in enumerate(self.joints)}
        self.point_joint = np.concatenate([np.full(len(p.points), index[p.joint]) for p in self.parts]).astype(int)
        self.local = np.concatenate([p.points for p in self.parts])
        self.radius = np.concatenate([p.radii for p in self.parts])
        self.part_of = np.concatenate([np.full(len(p.points), i) for i, p in enumerate(self.parts)]).astype(int)

    def evaluate(self, Q: np.ndarray, derivatives: bool, Kinv=None):
        """``Q (n, nq)`` -> ``p (n, N, 3)`` of the N points; with ``derivatives`` also ``dp/ds (n, N, 3, nv)``
        (``Kinv``: the base's, :func:`~pdircol.model.coordinates.base_rates`)."""
        m, d = self.robot.model, self.data
        n, N, nj = len(Q), len(self.local), len(self.joints)
        R, o = np.empty((n, nj, 3, 3)), np.empty((n, nj, 3))
        Jj = np.empty((n, nj, 6, m.nv)) if derivatives else None
        for i in range(n):
            if derivatives:
                pin.computeJointJacobians(m, d, Q[i])
            else:
                pin.forwardKinematics(m, d, Q[i])
            for a, j in enumerate(self.joints):
                M = d.oMi[int(j)]
                R[i, a], o[i, a] = M.rotation, M.translation
                if derivatives:
                    Jj[i, a] = pin.getJointJacobian(m, d, int(j), pin.LOCAL_WORLD_ALIGNED)
        r = np.empty((n, N, 3))  # p - o
        for a in range(nj):
            sel = self.point_joint == a
            r[:, sel] = self.local[sel] @ R[:, a].transpose(0, 2, 1)
        p = r + o[:, self.point_joint]
        if not derivatives:
            return p, None
        Jp = Jj[:, self.point_joint]  # (n, N, 6, nv)
        J = Jp[:, :, :3] - _cross_columns(r, Jp[:, :, 3:])
        return p, _base_to_optimizer(J, Kinv[:, None])

    def point_clearance(self, P: np.ndarray, terrain) -> np.ndarray:
        """``(n, N)``: each point's clearance above the true ``terrain`` (negative: into it) at the positions
        ``P (n, N, 3)``: a point of radius ``rho`` against the terrain's boxes widened by ``rho``, whose heights are
        those of a standing foot sphere's centre (the ground itself one foot radius lower); inf over a gap."""
        out = np.empty(P.shape[:2])
        offset = foot_radius(self.robot) - self.radius  # (N,)
        for rho in np.unique(self.radius):
            sel = self.radius == rho
            h = terrain.inflated(float(rho)).height(P[:, sel, 0], P[:, sel, 1])
            out[:, sel] = np.where(np.isfinite(h), P[:, sel, 2] - h + offset[sel], np.inf)
        return out

    def clearance(self, P: np.ndarray, terrain) -> np.ndarray:
        """Each part's smallest :meth:`point_clearance` over the positions ``P (n, N, 3)``."""
        out = np.full(len(self.parts), np.inf)
        np.minimum.at(out, self.part_of, self.point_clearance(P, terrain).min(axis=0, initial=np.inf))
        return out
