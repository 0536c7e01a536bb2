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
import pinocchio as pin

from ..errors import TaskError
from ..model.coordinates import from_pinocchio, to_pinocchio
from ..model.posture import inverse_kinematics
from ..model.terrain import EDGE_MARGIN, Region, Terrain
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
    """The start in optimizer coordinates: the standing pose moved to ``task.start`` (x, y, yaw) and put onto the
    surface under its feet (:func:`onto_plane` of :func:`plane_under`; a :class:`TaskError` if there is none)."""
    s = from_pinocchio(robot.q_stand)
    if any(task.start):
        s[0] += task.start[0]
        s[1] += task.start[1]
        s[5] += math.radians(task.start[2])
    if not task.terrain.flat:
        plane = plane_under(task.terrain, robot, s)
        if isinstance(plane, str) and task.terrain.elevation is not None:  # feet on different planes, or a gap
            return onto_uneven_ground(task.terrain, robot, s)
        if isinstance(plane, str):
            raise TaskError("terrain", f"the robot starts standing, but {plane}; move the terrain or [start]")
        s = onto_plane(task.terrain, robot, s, *plane)
    return s


def onto_uneven_ground(terrain: Terrain, robot, s: np.ndarray) -> np.ndarray:
    """The level standing pose ``s`` on uneven ground: the base raised and tilted with the plane that fits the
    surface under the feet best (least squares), each leg reaching down or up to the surface (inverse kinematics).
    A :class:`TaskError` if a leg cannot."""
    P = robot.foot_positions(to_pinocchio(s))
    h = terrain.height(P[:, 0], P[:, 1])
    if not np.all(np.isfinite(h)):  # a gap (or a hole of the map) under a foot
        j = int(np.argmin(np.isfinite(h)))
        raise TaskError("terrain", f"the robot starts standing on uneven ground, but {robot.feet[j]} is over a gap "
                        f"(x={P[j, 0]:.2f}, y={P[j, 1]:.2f}: no surface there); move [start] or the gap")
    (offset, slope, slope_y), *_ = np.linalg.lstsq(np.c_[np.ones(len(P)), P[:, :2]], h, rcond=None)
    out = onto_plane(terrain, robot, s, float(offset), float(slope), float(slope_y), check=False)
    joints = out[6:]
    for _ in range(3):  # the feet move sideways a little as they reach: their targets follow
        P = robot.foot_positions(to_pinocchio(np.concatenate([out[:6], joints])))
        targets = np.c_[P[:, :2], terrain.height(P[:, 0], P[:, 1])]
        joints = inverse_kinematics(robot, out[:6], targets, joints)
    out[6:] = joints
    miss = _foot_off_surface(terrain, robot, out, 1e-5)
    if miss is not None:
        j, (x, y, _), off = miss
        raise TaskError("terrain", f"the robot starts standing on uneven ground, but {robot.feet[j]} cannot reach "
                        f"it (x={x:.2f}, y={y:.2f}, {off * 1e3:.1f} mm off); move [start]")
    return out


def _foot_off_surface(terrain: Terrain, robot, s: np.ndarray, tol: float):
    """``(foot, position, distance)`` of the foot of pose ``s`` farthest from the terrain's height under it, if
    more than ``tol`` (a foot over no surface counts as infinitely far); None if every foot is within ``tol``."""
    P = robot.foot_positions(to_pinocchio(s))
    off = np.nan_to_num(np.abs(P[:, 2] - terrain.height(P[:, 0], P[:, 1])), nan=np.inf)
    j = int(np.argmax(off))
    return (j, P[j], float(off[j])) if off[j] >= tol else None


def surface_plane(terrain: Terrain, x: float, y: float) -> tuple[float, float, float] | None:
    """``(offset, slope_x, slope_y)`` of the surface's plane ``z = offset + slope_x x + slope_y y`` at ``(x, y)``
    (rounded, so that equal planes compare equal), None where there is no surface."""
    i = terrain.surface(float(x), float(y))
    if i is None:
        return None
    sx, sy = terrain.surface_gradient(i, float(x), float(y))
    h = terrain.surface_height(i, float(x), float(y))
    return round(h - sx * float(x) - sy * float(y), 12), round(sx, 12), round(sy, 12)


def plane_under(terrain: Terrain, robot, s: np.ndarray) -> tuple[float, float, float] | str:
    """``(offset, slope_x, slope_y)`` of the one plane ``z = offset + slope_x x + slope_y y`` under all feet of the
    level standing pose ``s`` (its feet on a surface: the ground, a box's top or one ramp), else why there is
    none."""
    P = robot.foot_positions(to_pinocchio(s))
    planes = set()
    for name, (x, y) in zip(robot.feet, P[:, :2], strict=True):
        plane = surface_plane(terrain, x, y)
        if plane is None:
            return f"{name} (x={x:.2f}, y={y:.2f}) has no surface under it (a gap, or no ground there)"
        planes.add(plane)
    if len(planes) > 1:
        return ("its feet are on surfaces of different heights or slopes "
                f"({', '.join(f'z = {o:g} + {a:g} x + {b:g} y' for o, a, b in sorted(planes))}), not on one")
    return planes.pop()


PLACEMENT_TOLERANCE = 1e-3  # m: a final foot this close to its surface may stand on it (the NLP keeps a stance
# foot between 0.1 mm below its surface, the penetration tolerance, and 1.1 mm above it, the guard's 0.5 mm and the
# stance drift's 0.6 mm: a fit that misses by more fails)


def placement_error(terrain: Terrain, feet: np.ndarray, origin: np.ndarray, iterations: int = 8) -> np.ndarray:
    """How far the final feet, standing joints and so a rigid set, stay from their surfaces at best: for each of the
    ``(N, 2)`` base positions ``origin`` the standing feet ``feet (n, 3)`` (world, the level goal pose at the
    origin of ``origin``) are moved there and raised and tilted (z, roll, pitch about the feet's centre; x, y and
    yaw kept) to fit the planes of the surfaces under them (Gauss-Newton, vectorized over the positions). Returns
    ``(N,)`` the largest remaining distance of a foot from its plane (inf where a foot has no surface)."""
    N = len(origin)
    xy = feet[None, :, :2] + origin[:, None, :]  # (N, n, 2)
    h = terrain.height(xy[..., 0], xy[..., 1])
    normal = terrain.surface_frame(xy[..., 0], xy[..., 1])[..., :, 2]  # (N, n, 3)
    point = np.concatenate([xy, np.where(np.isfinite(h), h, 0.0)[..., None]], axis=-1)
    d = np.einsum("Nni,Nni->Nn", normal, point)  # each foot's plane: normal . p = d
    rel = feet - feet.mean(axis=0)  # about the feet's centre
    centre = np.concatenate([origin, np.zeros((N, 1))], axis=1) + feet.mean(axis=0)

    def residual(u):  # u (N, 3): dz, roll, pitch
        cr, sr, cp, sp = np.cos(u[:, 1]), np.sin(u[:, 1]), np.cos(u[:, 2]), np.sin(u[:, 2])
        R = np.zeros((N, 3, 3))  # R_y(pitch) R_x(roll)
        R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cp, sp * sr, sp * cr
        R[:, 1, 1], R[:, 1, 2] = cr, -sr
        R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -sp, cp * sr, cp * cr
        p = centre[:, None, :] + np.einsum("Nij,nj->Nni", R, rel)
        p[..., 2] += u[:, :1]
        return np.einsum("Nni,Nni->Nn", normal, p) - d

    u = np.zeros((N, 3))
    for _ in range(iterations):
        r = residual(u)
        J = np.stack([(residual(u + e) - r) / 1e-7 for e in 1e-7 * np.eye(3)], axis=-1)  # (N, n, 3)
        JTJ = np.einsum("Nni,Nnj->Nij", J, J) + 1e-12 * np.eye(3)
        u = u - np.linalg.solve(JTJ, np.einsum("Nni,Nn->Ni", J, r)[..., None])[..., 0]
    err = np.abs(residual(u)).max(axis=1, initial=0.0)
    return np.where(np.all(np.isfinite(h), axis=1), err, np.inf)


def onto_plane(terrain: Terrain, robot, s: np.ndarray, offset: float, slope: float, slope_y: float = 0.0,
               check: bool = True):  # fmt: skip
    """The level standing pose ``s`` raised onto the plane ``z = offset + slope x + slope_y y`` and, on a ramp,
    tilted with it (joints unchanged, the base over the same x, y: its feet move along the plane, by
    ``h sin(angle)`` uphill). A :class:`TaskError` if a tilted foot leaves the plane's surface (the robot straddles
    a ramp's edge), unless not ``check``."""
    out = s.copy()
    if not (slope or slope_y):
        if offset:
            out[2] += offset
        return out
    c = robot.foot_positions(to_pinocchio(s)).mean(axis=0)
    yaw = pin.utils.rotate("z", s[5])
    n = yaw.T @ np.array([-slope, -slope_y, 1.0]) / math.sqrt(1.0 + slope**2 + slope_y**2)  # in the heading's frame
    rpy = np.array([-math.asin(n[1]), math.atan2(n[0], n[2]), s[5]])  # base z on the normal, heading kept
    turn = pin.rpy.rpyToMatrix(rpy) @ pin.rpy.rpyToMatrix(s[3:6]).T
    p = c + turn @ (s[:3] - c)  # about the feet's centre, then back over the requested x, y (along the plane)
    out[2] = p[2] + offset + slope * (c[0] + s[0] - p[0]) + slope_y * (c[1] + s[1] - p[1]) - c[2]
    out[3:6] = rpy
    miss = _foot_off_surface(terrain, robot, out, 1e-9) if check else None
    if miss is not None:
        j, (x, y, _), _ = miss
        raise TaskError("terrain", f"the robot starts standing on a ramp, but {robot.feet[j]} (x={x:.2f}, "
                        f"y={y:.2f}) is off its plane (across an edge); start wholly on one surface ([start])")
    return out


def goal_attitude(terrain: Terrain, robot, target: np.ndarray) -> np.ndarray:
    """The initial guess's goal pose ``target`` level, or tilted with the ramp if all its feet stand on one (the
    final joints are the standing ones, so the base takes the surface's slope); position and yaw unchanged."""
    out = target.copy()
    out[3:5] = 0.0
    plane = plane_under(terrain, robot, out)
    if not isinstance(plane, str) and (plane[1] or plane[2]):
        try:
            out[3:5] = onto_plane(terrain, robot, out, *plane)[3:5]
        except TaskError:  # straddling a ramp's edge: level
            pass
    return out


GOAL_SEARCH_RADIUS = 1.0  # m, how far within the goal's x, y the base may move to put its final feet on surfaces
GOAL_SEARCH_STEP = 0.005  # m


def goal_on_surfaces(terrain: Terrain, robot, target: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                     stance, rigid: bool = True) -> np.ndarray:  # fmt: skip
    """The goal pose ``target`` moved, within the goal's x, y bounds ``lo[:2], hi[:2]``, to the nearest position
    (5 mm grid, up to 1 m away) at which every final stance foot (``stance`` mask) is in a foothold region and all
    can stand on their surfaces at once (:func:`placement_error` within :data:`PLACEMENT_TOLERANCE`).

    The final joints are the standing ones, so the final feet move rigidly with the base: a final foothold moved
    off its nominal place (into a gap's or box's edge margin), or feet on planes a rigid standing pose cannot touch
    together (three on the ground and one on a ramp; with the yaw fixed, the front feet on a turned ramp and the
    hind ones on the ground) would leave no base position in the goal, and IPOPT would spend its iteration limit
    finding the problem infeasible. A :class:`TaskError` if no position has every foot in a region, or if the
    goal's yaw is fixed and none lets them stand (with a free yaw the nearest position with the feet in their
    regions is kept: another heading may fit). ``rigid`` False (``[goal] joints = "free"``): the feet in their
    regions suffice."""
    level = target.copy()
    level[3:5] = 0.0
    feet = robot.foot_positions(to_pinocchio(level))[np.asarray(stance, dtype=bool)]
    P = feet[:, :2]
    if not len(P):
        return target
    base = np.array([[0.0, 0.0]])
    if np.all(terrain.in_foothold_region(P[:, 0], P[:, 1])) and (not rigid or placement_error(terrain, feet, base)[0]
                                                                 <= PLACEMENT_TOLERANCE):  # fmt: skip
        return target
    n = round(GOAL_SEARCH_RADIUS / GOAL_SEARCH_STEP)
    r = GOAL_SEARCH_STEP * np.arange(-n, n + 1)  # with an exact 0 (an equality goal)
    dx, dy = (np.ravel(a) for a in np.meshgrid(r, r))
    keep = ((target[0] + dx >= lo[0]) & (target[0] + dx <= hi[0]) & (target[1] + dy >= lo[1])
            & (target[1] + dy <= hi[1]) & (dx * dx + dy * dy <= GOAL_SEARCH_RADIUS**2))  # fmt: skip
    dx, dy = dx[keep], dy[keep]
    ok = np.ones(dx.shape, dtype=bool)
    for x, y in P:
        ok &= terrain.in_foothold_region(x + dx, y + dy)
    names = [robot.feet[j] for j, m in enumerate(stance) if m]
    if not np.any(ok):
        j = int(np.argmin(terrain.in_foothold_region(P[:, 0], P[:, 1])))
        raise TaskError("goal", f"no surface under {names[j]} at the goal (x={P[j, 0]:.2f}, y={P[j, 1]:.2f}), nor "
                        f"with the base anywhere within {GOAL_SEARCH_RADIUS:g} m in the goal's x, y (a final foot "
                        f"needs a surface at least {EDGE_MARGIN * 100:.0f} cm from its edges); move the goal or the "
                        "terrain")  # fmt: skip
    cand = np.flatnonzero(ok)
    cand = cand[np.argsort(dx[cand] ** 2 + dy[cand] ** 2, kind="stable")]  # nearest first
    if not rigid:
        fits = np.ones(cand.shape, dtype=bool)
    else:
        fits = placement_error(terrain, feet, np.stack([dx[cand], dy[cand]], axis=1)) <= PLACEMENT_TOLERANCE
    if np.any(fits):
        i = cand[np.argmax(fits)]
    elif lo[5] == hi[5]:
        raise TaskError("goal", f"the final feet ({', '.join(names)}) keep the standing pose's joints, so they "
                        "stand only where one tilt of the base puts them all on their surfaces; no base position "
                        f"within {GOAL_SEARCH_RADIUS:g} m in the goal's x, y at its yaw does (e.g. one foot on a "
                        "ramp, the others on the ground); move the goal, free its yaw or its joints ([goal] joints = "
                        '"free"), or move the terrain')
    else:
        i = cand[0]
    out = target.copy()
    out[0] += dx[i]
    out[1] += dy[i]
    return out


def assign(terrain: Terrain, contacts, feet, holds: dict) -> dict:
    """The region of every stance run from the guess's footholds ``holds[(foot, first phase)] = (x, y)``; the
    first stance of every foot (the start) is where it stands (:func:`start_pose`)."""
    out = {}
    for j, p0, _ in stance_runs(contacts):
        x, y = holds[(j, p0)]
        region = terrain.region(x, y)
        if p0 == 0:
            s = terrain.surface(x, y)
            h = terrain.surface_height(s, x, y) if s is not None else 0.0
            sx, sy = terrain.surface_gradient(s, x, y)
            region = Region((x, x), (y, y), h, -1 if s is None else s, sx, x, sy, y)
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
    """``(offset, slope_x, slope_y)``, each ``(K, nfeet)``: the plane ``z = offset + slope_x x + slope_y y`` of the
    surface a foot stands on (or lands on, at a pre-impact knot, or leaves, at a post-switch knot); NaN offsets
    where the foot is in the air."""
    offset = np.full((layout.n_knots, layout.nfeet), np.nan)
    slope, slope_y = np.zeros((layout.n_knots, layout.nfeet)), np.zeros((layout.n_knots, layout.nfeet))
    for (k, j), run in run_of_knot(layout).items():
        r = footholds[run]
        offset[k, j], slope[k, j], slope_y[k, j] = r.offset, r.slope, r.slope_y
    return offset, slope, slope_y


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
    """report.json ``footholds``: every stance run's foot, first phase, surface (-1 the ground), region (in the frame
    turned by ``yaw_deg`` about ``centre`` where given), plane and friction coefficient."""
    return [{"foot": feet[j], "first_phase": p0, "surface": r.surface, "x": list(r.x), "y": list(r.y),
             "height": r.height, "slope": r.slope, "x_ref": r.x_ref, "slope_y": r.slope_y, "y_ref": r.y_ref,
             "friction": task.terrain.friction_of(r.surface, task.friction)}
            | ({"yaw_deg": math.degrees(r.yaw), "centre": list(r.centre)} if r.yaw else {})
            | ({"trust": r.trust} if math.isfinite(r.trust) else {})
            for (j, p0), r in sorted(task.footholds.items())]  # fmt: skip


def footholds_from_report(rows: list[dict], feet) -> dict:
    """The footholds of :func:`footholds_report`'s rows again (a warm start from a plan's files)."""
    out = {}
    for r in rows:
        turned = {"yaw": math.radians(r["yaw_deg"]), "centre": tuple(r["centre"])} if "yaw_deg" in r else {}
        turned |= {"trust": float(r["trust"])} if "trust" in r else {}
        out[(list(feet).index(r["foot"]), int(r["first_phase"]))] = Region(
            tuple(r["x"]), tuple(r["y"]), float(r["height"]), int(r["surface"]), float(r["slope"]), float(r["x_ref"]),
            float(r["slope_y"]), float(r["y_ref"]), **turned)  # fmt: skip
    return out


MIN_ELEVATION_TRUST = 0.004  # m: the narrowest square a re-taken foothold plane is given (0.2 mm off at 25 /m)
RELINEARIZE_TOLERANCE = 2e-4  # m: on uneven ground, a landing foot farther than this from the true surface (off its
# tangent plane's point) has its plane re-taken where it landed and the plan re-solved (pdircol.refinement)


def relinearized(terrain: Terrain, footholds: dict, layout: Layout, robot, S: np.ndarray,
                 tolerance: float = RELINEARIZE_TOLERANCE) -> tuple[dict, float]:  # fmt: skip
    """On uneven ground (:class:`~pdircol.model.terrain.Elevation`): the footholds with the region of every landing
    whose foot, at the knots ``S`` (optimizer coordinates), is more than ``tolerance`` off the true surface re-taken
    there (the tangent plane at the foot; sequential linearization of the foothold constraint; ``tolerance`` 0: every
    landing, as for a warm start from a previous plan). A re-taken plane's square is half as wide as the one before
    (down to :data:`MIN_ELEVATION_TRUST`): on ground that curves faster than 5 cm squares allow, the footholds settle
    instead of moving on. Returns ``(footholds, worst distance from the surface before)``."""
    out, worst = dict(footholds), 0.0
    if terrain.elevation is None:
        return out, worst
    for (j, p0), r in footholds.items():
        if p0 == 0 or r.surface != -1:  # the start is where the robot stands; boxes and ramps are planes
            continue
        x, y, z = robot.foot_positions(to_pinocchio(S[layout.phase_knots[p0 - 1][-1]]))[j]
        off = abs(float(terrain.height(x, y)) - float(r.height_at(x, y)))
        worst = max(worst, off)
        trust = r.trust if tolerance <= 0 else max(r.trust / 2, MIN_ELEVATION_TRUST)
        new = terrain.region(float(x), float(y), trust=trust) if off > tolerance or tolerance <= 0 else None
        if new is not None and new.surface == -1 and new.x[0] <= new.x[1] and new.y[0] <= new.y[1]:
            out[(j, p0)] = new
    return out, worst
