"""The ``[terrain]`` table of a task file -> :class:`~pdircol.model.terrain.Terrain`."""

from __future__ import annotations

import math

from ..errors import TaskError
from ..model.terrain import FLAT, Box, Gap, Terrain
from .fields import bounds, check_keys, flag, num

INF = math.inf


def _entries(table: dict, key: str) -> list:
    value = table.get(key, [])
    if not isinstance(value, list) or not all(isinstance(e, dict) for e in value):
        raise TaskError(f"terrain.{key}", "give a list of tables, e.g. [ { x = [0.3, 0.6], y = [-1, 1], ... } ]")
    return value


def _friction(e: dict, f: str) -> float | None:
    if "friction" not in e:
        return None
    mu = num(e["friction"], f"{f}.friction", True)
    if not math.isfinite(mu):
        raise TaskError(f"{f}.friction", "must be a finite positive number, e.g. 0.4")
    return mu


def _yaw(e: dict, f: str) -> float:
    """``yaw_deg`` of a box or ramp (turned about z through its centre), in radians."""
    if "yaw_deg" not in e:
        return 0.0
    yaw = num(e["yaw_deg"], f"{f}.yaw_deg")
    if not math.isfinite(yaw):
        raise TaskError(f"{f}.yaw_deg", "must be a finite angle in degrees, e.g. 30")
    return math.radians(yaw)


def _overlap(a: Box, b: Box) -> bool:
    """Whether two (possibly turned) rectangles share interior points: separating axes of both."""
    ca, cb = a.corners(), b.corners()
    for corners in (ca, cb):
        for i in range(2):
            axis = corners[i + 1] - corners[i]
            pa, pb = ca @ axis, cb @ axis
            if pa.max() <= pb.min() + 1e-12 or pb.max() <= pa.min() + 1e-12:
                return False
    return True


def parse_terrain(table: dict) -> Terrain:
    """``[terrain]``: ``ground`` (bool), ``boxes`` (``x``, ``y``, ``height``), ``ramps`` (``x``, ``y``, ``z``: the
    top's height at both ends of ``along``, ``"x"`` (default) or ``"y"``), ``gaps`` (``x``, ``y``) and
    ``friction``, for the whole terrain and per box or ramp (the task's ``limits.friction`` where none is given).
    Boxes and ramps take ``yaw_deg``: turned about z through their centre (``x``, ``y`` and ``along`` are then in
    their own frame)."""
    if not table:
        return FLAT
    check_keys(table, ("ground", "boxes", "ramps", "gaps", "friction"), "terrain")
    ground = flag(table.get("ground", True), "terrain.ground")
    boxes = []
    for i, e in enumerate(_entries(table, "boxes")):
        f = f"terrain.boxes[{i}]"
        check_keys(e, ("x", "y", "height", "yaw_deg", "friction"), f)
        if "height" not in e:
            raise TaskError(f"{f}.height", "give the height of the box's top (m)")
        height = num(e["height"], f"{f}.height", True)
        if not math.isfinite(height):
            raise TaskError(f"{f}.height", "must be finite")
        boxes.append(Box(bounds(e.get("x"), f"{f}.x", True), bounds(e.get("y"), f"{f}.y", True), height, 0.0,
                         _friction(e, f), 0, _yaw(e, f)))  # fmt: skip
    names = [f"boxes[{i}]" for i in range(len(boxes))]
    for i, e in enumerate(_entries(table, "ramps")):
        f = f"terrain.ramps[{i}]"
        check_keys(e, ("x", "y", "z", "along", "yaw_deg", "friction"), f)
        along = e.get("along", "x")
        if along not in ("x", "y"):
            raise TaskError(f"{f}.along", 'the axis the ramp rises along: "x" (the default) or "y"')
        z = e.get("z")
        if not isinstance(z, list) or len(z) != 2:
            raise TaskError(f"{f}.z", f"give the heights of the top at both ends of {along}, e.g. z = [0.0, 0.18] (m)")
        z0, z1 = num(z[0], f"{f}.z"), num(z[1], f"{f}.z")
        if min(z0, z1) < 0 or max(z0, z1) <= 0 or not (math.isfinite(z0) and math.isfinite(z1)):
            raise TaskError(f"{f}.z", "heights must be finite, >= 0 and not both 0")
        boxes.append(Box(bounds(e.get("x"), f"{f}.x", True), bounds(e.get("y"), f"{f}.y", True), z0, z1 - z0,
                         _friction(e, f), 0 if along == "x" else 1, _yaw(e, f)))  # fmt: skip
        names.append(f"ramps[{i}]")
    for i, a in enumerate(boxes):
        for j, b in enumerate(boxes[:i]):
            if a.yaw or b.yaw:
                overlap = _overlap(a, b)
            else:
                overlap = a.x[0] < b.x[1] and b.x[0] < a.x[1] and a.y[0] < b.y[1] and b.y[0] < a.y[1]
            if overlap and (a.height != b.height or a.rise or b.rise):
                raise TaskError(f"terrain.{names[i]}", f"overlaps {names[j]} at another height; give boxes and "
                                "ramps that do not overlap (a staircase: one box per step)")  # fmt: skip
    gaps = []
    for i, e in enumerate(_entries(table, "gaps")):
        f = f"terrain.gaps[{i}]"
        check_keys(e, ("x", "y"), f)
        gaps.append(Gap(bounds(e.get("x"), f"{f}.x", False), bounds(e.get("y", [-INF, INF]), f"{f}.y", False)))
    return Terrain(ground, tuple(boxes), tuple(gaps), _friction(table, "terrain"))
