"""Footholds on terrain: every stance of every foot gets one surface, chosen once before the first solve.

A stance *run* is a maximal sequence of phases in which a foot is in contact, named by ``(foot, first phase)`` (so
that it is the same on every refined mesh). Its surface is the one under the initial guess's foothold
(:mod:`pdircol.ocp.guess` puts footholds on surfaces, away from edges), and its region the convex part of that
surface around it (:meth:`pdircol.model.terrain.Terrain.region`). Fixing the assignment makes every foothold
constraint linear (the choice of surface is combinatorial; TOWR and Deits & Tedrake face the same choice).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import TaskError
from ..model.coordinates import from_pinocchio, to_pinocchio
from ..model.terrain import Region, Terrain
from .layout import Layout


def stance_runs(contacts) -> list[tuple[int, int, int]]:
    """``(foot, first phase, last phase)`` of every maximal run of phases with the foot in contact."""
    runs = []
    nfeet = len(contacts[0])
    for j in range(nfeet):
        p = 0
        while p < len(contacts):
            if contacts[p][j]:
                e = p
                while e + 1 < len(contacts) and contacts[e + 1][j]:
                    e += 1
                runs.append((j, p, e))
                p = e + 1
            else:
                p += 1
    return runs


def start_pose(task, robot) -> np.ndarray:
    """The start in optimizer coordinates: the standing pose moved to ``task.start`` (x, y, yaw) and raised onto
    the surface under its feet (:func:`start_height`)."""
    s = from_pinocchio(robot.q_stand)
    moved = any(task.start)
    if moved:
        s[0] += task.start[0]
        s[1] += task.start[1]
        s[5] += math.radians(task.start[2])
    if not task.terrain.flat:
        h = start_height(task.terrain, robot, to_pinocchio(s) if moved else robot.q_stand)
        if h:
            s[2] += h
    return s


def start_height(terrain: Terrain, robot, q=None) -> float:
    """The height of the one surface the robot stands on at the start (configuration ``q``, default standing at the
    origin): every foot on a surface, all at the same height (else a :class:`TaskError`)."""
    P = robot.foot_positions(robot.q_stand if q is None else q)
    surfaces = [terrain.surface(float(x), float(y)) for x, y in P[:, :2]]
    for name, s, (x, y) in zip(robot.feet, surfaces, P[:, :2], strict=True):
        if s is None:
            raise TaskError("terrain", f"the robot starts standing, but {name} (x={x:.2f}, y={y:.2f}) has no surface "
                            "under it (a gap, or no ground there); move the terrain or [start]")  # fmt: skip
    heights = {round(terrain.surface_height(s, float(x)), 12) for s, (x, _) in zip(surfaces, P[:, :2], strict=True)}
    if len(heights) > 1:
        raise TaskError("terrain", "the robot starts standing with its feet on surfaces of different heights "
                        f"({', '.join(f'{h:g}' for h in sorted(heights))} m); start on one surface ([start])")
    return heights.pop()


def assign(terrain: Terrain, contacts, feet, holds: dict) -> dict:
    """The region of every stance run from the guess's footholds ``holds[(foot, first phase)] = (x, y)``; the
    first stance of every foot (the start) is where it stands (:func:`start_height`)."""
    out = {}
    for j, p0, _ in stance_runs(contacts):
        x, y = holds[(j, p0)]
        region = terrain.region(x, y)
        if p0 == 0:
            s = terrain.surface(x, y)
            h = terrain.surface_height(s, x) if s is not None else 0.0
            slope = terrain.boxes[s].slope if s is not None and s >= 0 else 0.0
            region = Region((x, x), (y, y), h, -1 if s is None else s, slope, x)
        if region is None or region.x[0] > region.x[1] or region.y[0] > region.y[1]:
            raise TaskError("terrain", f"no foothold for {feet[j]} near x={x:.2f}, y={y:.2f} in phase {p0} "
                            "(a gap, or a surface narrower than two edge margins); move the goal or the terrain")
        out[(j, p0)] = region
    return out


def run_of_knot(layout: Layout) -> dict:
    """``(knot, foot) -> (foot, first phase)`` for every knot at which a foot is on its surface: in stance, at the
    pre-impact knot of its landing and at the post-switch knot of its lift-off (same ``q`` as the knot before)."""
    first = {}
    for j, p0, p1 in stance_runs(layout.contacts):
        for p in range(p0, p1 + 1):
            for k in layout.phase_knots[p]:
                first[(int(k), j)] = (j, p0)
        if p0 > 0:
            first[(int(layout.phase_knots[p0 - 1][-1]), j)] = (j, p0)
        if p1 + 1 < layout.n_phases:
            first[(int(layout.phase_knots[p1 + 1][0]), j)] = (j, p0)
    return first


def knot_surfaces(layout: Layout, footholds: dict):
    """``(offset, slope)``, each ``(K, nfeet)``: the plane ``z = offset + slope x`` of the surface a foot stands on
    (or lands on, at a pre-impact knot, or leaves, at a post-switch knot); NaN where the foot is in the air."""
    offset = np.full((layout.n_knots, layout.nfeet), np.nan)
    slope = np.zeros((layout.n_knots, layout.nfeet))
    for (k, j), run in run_of_knot(layout).items():
        offset[k, j], slope[k, j] = footholds[run].offset, footholds[run].slope
    return offset, slope


def foothold_of(footholds: dict, j: int, p: int):
    """The foothold (a :class:`~pdircol.model.terrain.Region`) foot ``j`` stands on in phase ``p``: that of its
    stance run that began last at or before ``p``."""
    return footholds[max((r for r in footholds if r[0] == j and r[1] <= p), key=lambda r: r[1])]


def stance_friction(layout: Layout, task) -> list[np.ndarray]:
    """Per phase: the friction coefficient ``(nst,)`` of the surface under each stance foot (its assigned surface on
    terrain, the ground's on flat ground; :meth:`pdircol.model.terrain.Terrain.friction_of`)."""
    out = []
    for p, mask in enumerate(layout.contacts):
        feet = np.flatnonzero(mask)
        if task.footholds is None:
            out.append(np.full(len(feet), task.terrain.friction_of(-1, task.friction)))
            continue
        out.append(np.array([task.terrain.friction_of(foothold_of(task.footholds, j, p).surface, task.friction)
                             for j in feet]))  # fmt: skip
    return out


def neighbour_heights(layout: Layout, footholds: dict | None, p: int, j: int) -> float:
    """The higher of the surfaces foot ``j`` leaves before and lands on after swing phase ``p`` (0 on flat)."""
    if footholds is None:
        return 0.0
    runs = sorted(((p0, r) for (jj, p0), r in footholds.items() if jj == j), key=lambda item: item[0])
    prev = [r.top_max for p0, r in runs if p0 < p][-1:]
    nxt = [r.top_max for p0, r in runs if p0 > p][:1]
    hs = prev + nxt
    return max(hs) if hs else 0.0


def footholds_report(task, feet) -> list[dict]:
    """report.json ``footholds``: every stance run's foot, first phase, surface (-1 the ground), region, plane and
    friction coefficient."""
    return [{"foot": feet[j], "first_phase": p0, "surface": r.surface, "x": list(r.x), "y": list(r.y),
             "height": r.height, "slope": r.slope, "x_ref": r.x_ref,
             "friction": task.terrain.friction_of(r.surface, task.friction)}
            for (j, p0), r in sorted(task.footholds.items())]  # fmt: skip
