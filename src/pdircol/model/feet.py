"""The robot's feet as spheres: the planner's contact points are their centres, the simulator collides them, and
terrain that a foot in the air must clear is widened by their radius."""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin

from .robot import Robot

DEFAULT_FOOT_RADIUS = 0.02  # m, a foot without a collision sphere in the model


def foot_spheres(robot: Robot, warn: bool = True) -> list[tuple[int, pin.SE3, float]]:
    """(parent joint, placement in the joint frame, radius) of each foot's contact sphere.

    The sphere of ``robot.collision_model`` on the foot frame's parent joint whose centre is nearest to the
    foot frame (HyQ: centred on it); a sphere of radius ``DEFAULT_FOOT_RADIUS`` at the frame otherwise.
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
            best = (0.0, pin.SE3(np.eye(3), frame.placement.translation.copy()), DEFAULT_FOOT_RADIUS)
        out.append((frame.parentJoint, best[1], best[2]))
    if missing and warn:
        warnings.warn(
            f"no collision sphere at the foot frames {', '.join(missing)} of '{robot.name}'; simulating each as "
            f"a sphere of radius {DEFAULT_FOOT_RADIUS} m centred on the frame",
            stacklevel=3,
        )
    return out


def foot_radius(robot: Robot) -> float:
    """The largest foot sphere's radius (m): the planner's contact points are the sphere centres, so terrain that a
    foot in the air must clear is widened by it (:meth:`pdircol.model.terrain.Terrain.inflated`)."""
    if getattr(robot, "_foot_radius", None) is None:  # once per robot: a walk over its collision geometry
        robot._foot_radius = max(r for _, _, r in foot_spheres(robot, warn=False))
    return robot._foot_radius
