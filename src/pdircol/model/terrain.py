"""The ground the robot walks on: flat ground at z = 0 (the default) or uneven ground (an elevation map, a smooth
surface through a grid of heights), boxes standing on z = 0, ramps (boxes whose top rises linearly along x or y) and
gaps cut out of the ground. The one owner of the terrain's geometry for the planner, the checks, the simulator and the
viewer.

Heights are those of the foot frames (the planner's contact points): a box of ``height`` 0.15 puts a standing foot's
contact frame at z = 0.15, as the ground puts it at 0. The height at ``(x, y)`` is the highest surface there; in a
gap (and outside every box when ``ground = false``) there is no surface: no foothold, and no floor to hit.

Two views serve the NLP (paper eq. 18, 26, extended to terrain):

* footholds: a stance foot stands on one *assigned* surface, inside a convex region of it (its rectangle shrunk by
  :data:`EDGE_MARGIN`, or for the ground the side of every box and gap that the foot is on), at that surface's
  height: linear constraints. On uneven ground the surface is its tangent plane at the foothold (within
  :data:`ELEVATION_TRUST` of it), re-taken where the foot landed until it lies on the true surface (sequential
  linearization, :func:`pdircol.ocp.footholds.relinearized`);
* clearance: a foot in the air stays above :meth:`Terrain.clearance_height`, a smooth field that covers every box
  (the sum of smoothed box indicators times their heights: the true height on every box, up to ``SMOOTH_SHIFT``
  beyond an edge, exactly 0 on open ground), so that the derivatives IPOPT sees exist everywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

EDGE_MARGIN = 0.06  # m, a foothold keeps this far from the edges of its surface (boxes and gaps)
# m: where uneven ground has a gap, the simulator's height field (which has no holes) and the viewer's surface have a
# trench this far below the map's lowest point instead (deeper than a leg reaches down from the surface around it)
GAP_DEPTH = 1.0
SMOOTH_WIDTH = 0.003  # m, the edge width of the smoothed box indicator
SMOOTH_SHIFT = 10 * SMOOTH_WIDTH  # m, how far the smoothed box reaches beyond the true edge (indicator >= 0.99995)
# m: on uneven ground (an elevation map) a foothold stays this close to the point its surface's tangent plane is
# taken at (the plane is off the surface by about curvature r^2 / 2 there: 3 mm at r = 5 cm on 4 cm bumps 0.8 m
# apart); each refinement round re-takes the plane where the foot landed (pdircol.refinement)
ELEVATION_TRUST = 0.05


@dataclass(frozen=True)
class Box:
    """A block on the ground: ``x = [lo, hi]``, ``y = [lo, hi]`` (m) in its own frame, turned by ``yaw`` (rad, about
    z through its centre; 0: axis-aligned), top at ``height`` (m) at the low end of its ``axis`` (0: its x, 1: its
    y) rising by ``rise`` (m) to the high end (a ramp; 0 for a box); ``friction``: its top's coefficient (None: the
    terrain's)."""

    x: tuple[float, float]
    y: tuple[float, float]
    height: float
    rise: float = 0.0
    friction: float | None = None
    axis: int = 0  # the ramp rises along its x (0) or y (1)
    yaw: float = 0.0

    @property
    def centre(self) -> tuple[float, float]:
        return (self.x[0] + self.x[1]) / 2, (self.y[0] + self.y[1]) / 2

    def turn(self, vx, vy):
        """A vector ``(vx, vy)`` of the box's frame in the world's (unchanged when ``yaw`` is 0)."""
        if not self.yaw:
            return vx, vy
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return c * vx - s * vy, s * vx + c * vy

    def local(self, px, py):
        """World ``(px, py)`` in the box's frame (the coordinates its ``x``, ``y`` bounds are given in): the same
        numbers when ``yaw`` is 0."""
        return to_frame(px, py, self.yaw, self.centre)

    def world(self, ux, uy):
        """Box-frame ``(ux, uy)`` in the world (the inverse of :meth:`local`)."""
        return from_frame(ux, uy, self.yaw, self.centre)

    def corners(self) -> np.ndarray:
        """``(4, 2)`` world corners, counter-clockwise from the box frame's ``(x lo, y lo)``."""
        (x0, x1), (y0, y1) = self.x, self.y
        ux, uy = np.array([x0, x1, x1, x0]), np.array([y0, y0, y1, y1])
        return np.stack(self.world(ux, uy), axis=-1).astype(float)

    @property
    def span(self) -> tuple[float, float]:
        """The extent along the rising axis (box frame)."""
        return self.x if self.axis == 0 else self.y

    @property
    def slope(self) -> float:
        """The rise per metre along :attr:`axis`."""
        return self.rise / (self.span[1] - self.span[0])

    @property
    def gradient(self) -> tuple[float, float]:
        """``(dz/dx, dz/dy)`` of the top, in the world."""
        return self.turn(*((self.slope, 0.0) if self.axis == 0 else (0.0, self.slope)))

    def top(self, px, py=0.0):
        """The height of the top at world ``(px, py)``."""
        if not self.rise:
            return self.height
        ux, uy = self.local(px, py)
        c = np.asarray(ux if self.axis == 0 else uy, dtype=float)
        return self.height + self.slope * (c - self.span[0])

    @property
    def top_max(self) -> float:
        return self.height + max(self.rise, 0.0)

    def contains(self, px, py, margin: float = 0.0):
        ux, uy = self.local(px, py)
        return (ux >= self.x[0] - margin) & (ux <= self.x[1] + margin) & (uy >= self.y[0] - margin) & (
            uy <= self.y[1] + margin)  # fmt: skip

    def extent_in(self, yaw: float, centre: tuple[float, float]) -> tuple[tuple, tuple]:
        """``(x, y)`` bounds of the box in the frame turned by ``yaw`` about ``centre``: its own when the frame is
        its own, else those of its corners (its bounding rectangle there)."""
        if yaw == self.yaw:
            return self.x, self.y
        corners = self.corners()
        ux, uy = to_frame(corners[:, 0], corners[:, 1], yaw, centre)
        return (float(ux.min()), float(ux.max())), (float(uy.min()), float(uy.max()))


@dataclass(frozen=True)
class Gap:
    """A region without ground: ``x = [lo, hi]``, ``y = [lo, hi]`` (m, ``[-inf, inf]`` allowed)."""

    x: tuple[float, float]
    y: tuple[float, float]

    def contains(self, px, py, margin: float = 0.0):
        return (px >= self.x[0] - margin) & (px <= self.x[1] + margin) & (py >= self.y[0] - margin) & (
            py <= self.y[1] + margin)  # fmt: skip


def _catmull_rom(t):
    """Weights of the four samples ``i-1 .. i+2`` around ``t`` in ``[0, 1]`` between samples ``i`` and ``i+1``
    (Catmull-Rom cubic convolution: interpolating, C1), and their derivatives in ``t``; each ``(..., 4)``."""
    t2, t3 = t * t, t * t * t
    w = np.stack([-t + 2 * t2 - t3, 2 - 5 * t2 + 3 * t3, t + 4 * t2 - 3 * t3, t3 - t2], axis=-1) / 2
    dw = np.stack([-1 + 4 * t - 3 * t2, -10 * t + 9 * t2, 1 + 8 * t - 9 * t2, 3 * t2 - 2 * t], axis=-1) / 2
    return w, dw


@dataclass(frozen=True, eq=False)
class Elevation:
    """Uneven ground: heights ``z[i, j]`` (m, >= 0) at the vertices ``(x0 + i dx, y0 + j dy)`` of a uniform grid
    and a smooth (C1) surface through them, Catmull-Rom cubic convolution along x and y (interpolating: the surface
    passes through every sample; its slopes are central differences of the samples). Beyond the grid every line
    keeps its edge height. It is the ground's height; boxes stand on z = 0 as before, their tops above it (a box's
    top is the height where the box is: :func:`pdircol.ocp.terrain_table.parse_terrain` refuses one below it)."""

    x0: float
    y0: float
    dx: float
    dy: float
    z: np.ndarray  # (nx, ny)

    @property
    def x(self) -> tuple[float, float]:
        return self.x0, self.x0 + self.dx * (self.z.shape[0] - 1)

    @property
    def y(self) -> tuple[float, float]:
        return self.y0, self.y0 + self.dy * (self.z.shape[1] - 1)

    @property
    def top_max(self) -> float:
        return float(self.z.max())

    def _axis(self, p, p0, dp, n):
        u = (np.asarray(p, dtype=float) - p0) / dp
        inside = (u > 0) & (u < n - 1)  # beyond the grid (and on its edges) the height is constant across
        i = np.clip(np.floor(u), 0, n - 2).astype(int)
        t = np.clip(u - i, 0.0, 1.0)
        w, dw = _catmull_rom(t)
        idx = np.clip(i[..., None] + np.arange(-1, 3), 0, n - 1)  # edge samples repeated beyond the grid
        return idx, w, np.where(inside[..., None], dw / dp, 0.0)

    def height_and_gradient(self, px, py):
        """``(h, dh/dx, dh/dy)`` at each point."""
        px, py = np.broadcast_arrays(np.asarray(px, dtype=float), np.asarray(py, dtype=float))
        ix, wx, dwx = self._axis(px, self.x0, self.dx, self.z.shape[0])
        iy, wy, dwy = self._axis(py, self.y0, self.dy, self.z.shape[1])
        Z = self.z[ix[..., :, None], iy[..., None, :]]  # (..., 4, 4)
        h = np.einsum("...a,...ab,...b->...", wx, Z, wy)
        return h, np.einsum("...a,...ab,...b->...", dwx, Z, wy), np.einsum("...a,...ab,...b->...", wx, Z, dwy)

    def height(self, px, py) -> np.ndarray:
        return self.height_and_gradient(px, py)[0]

    def samples(self, pad: float, step: float, max_samples: int):
        """``(x, y, z)``: the surface sampled on a uniform grid of about ``step`` over the map's extent and ``pad``
        beyond (coarser if it would exceed ``max_samples`` points); ``z (ny, nx)``, row-major along y (MuJoCo's
        height fields and the viewer's mesh)."""
        (x0, x1), (y0, y1) = self.x, self.y
        x0, x1, y0, y1 = x0 - pad, x1 + pad, y0 - pad, y1 + pad
        step = max(step, math.sqrt((x1 - x0) * (y1 - y0) / max_samples))
        xs = np.linspace(x0, x1, int(math.ceil((x1 - x0) / step)) + 1)
        ys = np.linspace(y0, y1, int(math.ceil((y1 - y0) / step)) + 1)
        return xs, ys, self.height(xs[None, :], ys[:, None])

    def as_dict(self) -> dict:
        return {"x0": self.x0, "y0": self.y0, "dx": self.dx, "dy": self.dy, "z": self.z.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Elevation:
        return cls(float(d["x0"]), float(d["y0"]), float(d["dx"]), float(d["dy"]), np.asarray(d["z"], dtype=float))


@dataclass(frozen=True)
class Region:
    """Where a stance foot may stand: ``x``, ``y`` bounds (a rectangle, possibly unbounded, in the frame turned by
    ``yaw`` about ``centre``: a turned box's own frame; the world's when ``yaw`` is 0) and the surface's height there,
    ``height + slope (x - x_ref) + slope_y (y - y_ref)`` (world x, y). ``surface``: -1 for the ground, else the
    index of the box."""

    x: tuple[float, float]
    y: tuple[float, float]
    height: float
    surface: int
    slope: float = 0.0
    x_ref: float = 0.0
    slope_y: float = 0.0
    y_ref: float = 0.0
    yaw: float = 0.0
    centre: tuple[float, float] = (0.0, 0.0)
    trust: float = math.inf  # uneven ground: the half-width of the square about the plane's point (x_ref, y_ref)

    def height_at(self, px, py=0.0):
        return self.height + self.slope * (px - self.x_ref) + self.slope_y * (py - self.y_ref)

    def local(self, px, py):
        """World ``(px, py)`` in the region's frame (the numbers its bounds are given in)."""
        return to_frame(px, py, self.yaw, self.centre)

    def world(self, ux, uy):
        return from_frame(ux, uy, self.yaw, self.centre)

    @property
    def offset(self) -> float:
        """``height - slope x_ref - slope_y y_ref``: the surface is ``z = offset + slope x + slope_y y``."""
        return self.height - self.slope * self.x_ref - self.slope_y * self.y_ref

    @property
    def top_max(self) -> float:
        """The highest point of the region's surface."""
        if not (self.slope or self.slope_y):
            return self.height
        return float(max(self.height_at(*self.world(x, y)) for x in self.x for y in self.y
                         if np.isfinite(x) and np.isfinite(y)))  # fmt: skip


def to_frame(px, py, yaw: float, centre: tuple[float, float]):
    """World ``(px, py)`` in the frame turned by ``yaw`` about ``centre`` (unchanged for ``yaw`` 0)."""
    if not yaw:
        return px, py
    (cx, cy), c, s = centre, math.cos(yaw), math.sin(yaw)
    dx, dy = np.asarray(px, dtype=float) - cx, np.asarray(py, dtype=float) - cy
    return cx + c * dx + s * dy, cy - s * dx + c * dy


def from_frame(ux, uy, yaw: float, centre: tuple[float, float]):
    """The inverse of :func:`to_frame`."""
    if not yaw:
        return ux, uy
    (cx, cy), c, s = centre, math.cos(yaw), math.sin(yaw)
    dx, dy = np.asarray(ux, dtype=float) - cx, np.asarray(uy, dtype=float) - cy
    return cx + c * dx - s * dy, cy + s * dx + c * dy


@dataclass(frozen=True)
class Terrain:
    """``friction``: the coefficient of the ground and of every box without its own (None: the task's
    ``limits.friction``)."""

    ground: bool = True
    boxes: tuple[Box, ...] = field(default_factory=tuple)
    gaps: tuple[Gap, ...] = field(default_factory=tuple)
    friction: float | None = None
    elevation: Elevation | None = None  # uneven ground (a smooth height map); None: the ground is z = 0

    # friction -------------------------------------------------------------------------------------
    def friction_of(self, surface: int | None, default: float | None) -> float | None:
        """The friction coefficient of ``surface`` (a box's index, -1 the ground): the box's own, else the
        terrain's, else ``default`` (the task's ``limits.friction``)."""
        own = self.boxes[surface].friction if surface is not None and surface >= 0 else None
        return own if own is not None else self.friction if self.friction is not None else default

    def min_friction(self, default: float) -> float:
        """The smallest coefficient of any surface (what a bound on every contact must respect)."""
        return min([self.friction_of(-1, default)] + [self.friction_of(i, default) for i in range(len(self.boxes))])

    def friction_at(self, px, py, default: float) -> np.ndarray:
        """The friction coefficient of the surface under each point (``default`` where there is none)."""
        px, py = np.broadcast_arrays(np.asarray(px, dtype=float), np.asarray(py, dtype=float))
        if all(b.friction is None for b in self.boxes):  # one coefficient everywhere: no point lookups
            return np.full(px.shape, self.friction_of(-1, default))
        out = np.empty(px.shape)
        for idx in np.ndindex(px.shape):
            out[idx] = self.friction_of(self.surface(float(px[idx]), float(py[idx])), default)
        return out

    @property
    def top_max(self) -> float:
        """The highest top of any surface (m; 0 for the ground alone)."""
        return max([0.0] + [b.top_max for b in self.boxes]
                   + ([self.elevation.top_max] if self.elevation is not None else []))  # fmt: skip

    @property
    def flat(self) -> bool:
        """Flat ground everywhere (the planner then builds exactly its flat-ground problem)."""
        return self.ground and not self.boxes and not self.gaps and self.elevation is None

    @property
    def tilted(self) -> bool:
        """Some surface is not level (a ramp, or uneven ground): friction cones about its normals."""
        return self.elevation is not None or any(b.rise for b in self.boxes)

    def ground_samples(self, pad: float, step: float, max_samples: int):
        """The uneven ground as a height field for the simulator and the viewer: :meth:`Elevation.samples`, with
        the samples inside a gap :data:`GAP_DEPTH` below the lowest (a trench: the gap's walls lie within one
        ``step`` of its edges, where no foothold is)."""
        xs, ys, z = self.elevation.samples(pad=pad, step=step, max_samples=max_samples)
        if self.gaps:
            X, Y = np.meshgrid(xs, ys)
            hole = np.zeros(z.shape, dtype=bool)
            for g in self.gaps:
                hole |= g.contains(X, Y)
            z = np.where(hole, float(z.min()) - GAP_DEPTH, z)
        return xs, ys, z

    def ground_height(self, px, py):
        """The ground's height (0, or the elevation's) and its gradient: ``(h, dh/dx, dh/dy)``."""
        if self.elevation is None:
            z = np.zeros(np.broadcast_shapes(np.shape(px), np.shape(py)))
            return z, z, z
        return self.elevation.height_and_gradient(px, py)

    # the true terrain -----------------------------------------------------------------------------
    def surface(self, px: float, py: float) -> int | None:
        """The surface at ``(px, py)``: the index of the highest box there, -1 for the ground, None for none."""
        best, h = None, -math.inf
        for i, b in enumerate(self.boxes):
            if b.contains(px, py) and b.top(px, py) > h:
                best, h = i, float(b.top(px, py))
        if best is None and self.ground and not any(g.contains(px, py) for g in self.gaps):
            return -1
        return best

    def height(self, px, py) -> np.ndarray:
        """The height of the highest surface at each point (-inf where there is none)."""
        px, py = np.broadcast_arrays(np.asarray(px, dtype=float), np.asarray(py, dtype=float))
        h = self.ground_height(px, py)[0] if self.ground else np.full(px.shape, -np.inf)
        for g in self.gaps if self.ground else ():
            h = np.where(g.contains(px, py), -np.inf, h)
        if self.elevation is not None:  # a box's top where the box is (as surface() has it), even below the ground
            top = np.full(px.shape, -np.inf)
            for b in self.boxes:
                top = np.where(b.contains(px, py), np.maximum(top, b.top(px, py)), top)
            return np.where(np.isfinite(top), top, h)
        for b in self.boxes:
            h = np.where(b.contains(px, py), np.maximum(h, b.top(px, py)), h)
        return h

    def surface_height(self, surface: int, px: float = 0.0, py: float = 0.0) -> float:
        return float(self.ground_height(px, py)[0]) if surface == -1 else float(self.boxes[surface].top(px, py))

    def surface_gradient(self, surface: int | None, px: float = 0.0, py: float = 0.0) -> tuple[float, float]:
        """``(dz/dx, dz/dy)`` of ``surface`` at ``(px, py)`` (a box's index; -1 the ground, None no surface:
        level)."""
        if surface is not None and surface >= 0:
            return self.boxes[surface].gradient
        if surface == -1 and self.elevation is not None:
            _, gx, gy = self.elevation.height_and_gradient(px, py)
            return float(gx), float(gy)
        return 0.0, 0.0

    def surface_frame(self, px, py) -> np.ndarray:
        """``(..., 3, 3)`` rotations whose third column is the normal of the surface at each point (world z on the
        ground, boxes and gaps; tilted on ramps), the first the uphill tangent."""
        px, py = np.broadcast_arrays(np.asarray(px, dtype=float), np.asarray(py, dtype=float))
        _, sx, sy = (np.array(a, dtype=float) for a in self.ground_height(px, py))
        best = np.full(px.shape, -np.inf)
        for b in self.boxes:
            inside = b.contains(px, py) & (b.top(px, py) > best)
            sx = np.where(inside, b.gradient[0], sx)
            sy = np.where(inside, b.gradient[1], sy)
            best = np.where(inside, b.top(px, py), best)
        return slope_frame(sx, sy)

    # footholds ------------------------------------------------------------------------------------
    def region(self, px: float, py: float, margin: float = EDGE_MARGIN,
               trust: float = ELEVATION_TRUST) -> Region | None:  # fmt: skip
        """The foothold region of the surface at ``(px, py)``: a box's rectangle shrunk by ``margin`` (in its own
        frame), or for the ground the side of every box and gap the point is on (the one with the most room), kept
        ``margin`` away; on uneven ground within ``trust`` of the point, where its tangent plane is taken. None when
        there is no surface there.

        The ground's region is a rectangle in one frame: that of the nearest box when there are no gaps, else the
        world's; a box turned against that frame counts with its bounding rectangle there (a foothold keeps at least
        ``margin`` from the box, more near its corners)."""
        s = self.surface(px, py)
        if s is None:
            return None
        if s >= 0:
            b = self.boxes[s]
            sx, sy = b.gradient
            x_ref, y_ref = b.world(b.x[0], b.y[0])  # the top is `height` at the box frame's (x lo, y lo)
            return Region((b.x[0] + margin, b.x[1] - margin), (b.y[0] + margin, b.y[1] - margin), b.height, s,
                          sx, float(x_ref), sy, float(y_ref), b.yaw, b.centre)  # fmt: skip
        yaw, centre = self._ground_frame(px, py)
        ux, uy = to_frame(px, py, yaw, centre)
        x_lo, x_hi, y_lo, y_hi = -np.inf, np.inf, -np.inf, np.inf
        extents = [b.extent_in(yaw, centre) for b in self.boxes] + [(g.x, g.y) for g in self.gaps]
        for ox, oy in extents:
            sides = [  # (room on that side, the bound it sets)
                (ox[0] - ux, ("x_hi", ox[0] - margin)),
                (ux - ox[1], ("x_lo", ox[1] + margin)),
                (oy[0] - uy, ("y_hi", oy[0] - margin)),
                (uy - oy[1], ("y_lo", oy[1] + margin)),
            ]
            _, (which, value) = max(sides, key=lambda item: item[0])
            if which == "x_hi":
                x_hi = min(x_hi, value)
            elif which == "x_lo":
                x_lo = max(x_lo, value)
            elif which == "y_hi":
                y_hi = min(y_hi, value)
            else:
                y_lo = max(y_lo, value)
        if self.elevation is None:
            return Region((x_lo, x_hi), (y_lo, y_hi), 0.0, -1, yaw=yaw, centre=centre)
        # uneven ground: its tangent plane at the point, within ELEVATION_TRUST of it (re-linearized at the
        # foothold the solve found until the foot is on the true surface: pdircol.refinement)
        h, sx, sy = (float(a) for a in self.elevation.height_and_gradient(px, py))
        r = trust
        return Region((max(x_lo, ux - r), min(x_hi, ux + r)), (max(y_lo, uy - r), min(y_hi, uy + r)), h, -1, sx,
                      float(px), sy, float(py), yaw, centre, r)  # fmt: skip

    def _ground_frame(self, px: float, py: float) -> tuple[float, tuple[float, float]]:
        """``(yaw, centre)`` of the frame the ground's region at ``(px, py)`` is a rectangle in (:meth:`region`)."""
        if self.gaps or not any(b.yaw for b in self.boxes):
            return 0.0, (0.0, 0.0)

        def distance(b):
            ux, uy = b.local(px, py)
            return math.hypot(max(b.x[0] - ux, 0.0, ux - b.x[1]), max(b.y[0] - uy, 0.0, uy - b.y[1]))

        b = min(self.boxes, key=distance)
        return b.yaw, b.centre

    def in_foothold_region(self, px, py, margin: float = EDGE_MARGIN) -> np.ndarray:
        """Whether each point lies in a foothold region (:meth:`region`): on a box or ramp at least ``margin`` inside
        its edges, or on the ground at least ``margin`` away from every box and gap."""
        px, py = np.broadcast_arrays(np.asarray(px, dtype=float), np.asarray(py, dtype=float))
        ok = np.zeros(px.shape, dtype=bool)
        for b in self.boxes:
            ok |= b.contains(px, py, -margin)
        if self.ground:
            free = np.ones(px.shape, dtype=bool)
            for o in (*self.boxes, *self.gaps):
                free &= ~o.contains(px, py, margin)
            ok |= free
        return ok

    def nearest_foothold(self, px: float, py: float, margin: float = EDGE_MARGIN) -> tuple[float, float]:
        """The point nearest to ``(px, py)`` inside some foothold region (the point itself if it is in one)."""
        r = self.region(px, py, margin)
        if r is not None and not r.yaw and r.x[0] <= px <= r.x[1] and r.y[0] <= py <= r.y[1] and \
                self.surface(px, py) == r.surface:  # fmt: skip
            return px, py  # in its region: what the search below returns (a candidate at distance 0), at once
        candidates = []
        for x, y in [(px, py), *self._escape_points(px, py, margin)]:
            r = self.region(x, y, margin)
            if r is None or r.x[0] > r.x[1] or r.y[0] > r.y[1]:
                continue
            ux, uy = r.local(px, py)
            cx, cy = (float(c) for c in r.world(float(np.clip(ux, *r.x)), float(np.clip(uy, *r.y))))
            if self.surface(cx, cy) == r.surface:
                candidates.append((math.hypot(cx - px, cy - py), cx, cy))
        if not candidates:
            return px, py
        _, cx, cy = min(candidates)
        return cx, cy

    def _escape_points(self, px, py, margin):
        """Points just outside and inside every box and gap edge near ``(px, py)`` (candidates for a nearer
        foothold; a box's in its own frame)."""
        d = margin + 1e-3
        for o in (*self.boxes, *self.gaps):
            ux, uy = o.local(px, py) if isinstance(o, Box) else (px, py)
            for x, y in ((o.x[0] - d, uy), (o.x[1] + d, uy), (ux, o.y[0] - d), (ux, o.y[1] + d),
                         (o.x[0] + d, uy), (o.x[1] - d, uy), (ux, o.y[0] + d), (ux, o.y[1] - d)):  # fmt: skip
                if math.isfinite(x) and math.isfinite(y):
                    yield tuple(float(c) for c in o.world(x, y)) if isinstance(o, Box) else (x, y)

    # clearance ------------------------------------------------------------------------------------
    def clearance_height(self, px, py):
        """Smooth height field ``h >= height`` for feet in the air, and its gradient: ``(h, dh/dx, dh/dy)``.

        ``h = sum_i H_i b_i(x, y)`` with ``b_i`` the product of four logistic edges of box ``i``, shifted
        :data:`SMOOTH_SHIFT` outwards (so that ``b_i >= 0.9998`` on the box). Exact on open ground (0) and on an
        isolated box; where the smoothed edges of two boxes overlap (within ``SMOOTH_SHIFT`` of a shared edge) it
        is their sum: more clearance, never less. Gaps do not lower it: feet do not dip into gaps. Uneven ground adds
        its own (smooth) height.
        """
        px, py = np.asarray(px, dtype=float), np.asarray(py, dtype=float)
        w, sh = SMOOTH_WIDTH, SMOOTH_SHIFT
        terms, dterms_x, dterms_y = ([np.array(a, dtype=float)] for a in self.ground_height(px, py))
        for b in self.boxes:
            ux, uy = b.local(px, py)  # in the box's frame; the gradient turned back to the world's below
            ex = [_sigmoid((ux - b.x[0] + sh) / w), _sigmoid((b.x[1] + sh - ux) / w)]
            ey = [_sigmoid((uy - b.y[0] + sh) / w), _sigmoid((b.y[1] + sh - uy) / w)]
            ind = ex[0] * ex[1] * ey[0] * ey[1]
            dx = ey[0] * ey[1] * (ex[0] * (1 - ex[0]) * ex[1] - ex[0] * ex[1] * (1 - ex[1])) / w
            dy = ex[0] * ex[1] * (ey[0] * (1 - ey[0]) * ey[1] - ey[0] * ey[1] * (1 - ey[1])) / w
            # a ramp's top continues its plane over the smoothed edges, at least its lower end's height
            top = np.clip(b.top(px, py), min(b.height, b.height + b.rise), b.top_max) if b.rise else b.height
            c = ux if b.axis == 0 else uy
            dtop = np.where((c > b.span[0]) & (c < b.span[1]), b.slope, 0.0) if b.rise else 0.0
            gx = top * dx + (dtop * ind if b.axis == 0 else 0.0)
            gy = top * dy + (dtop * ind if b.axis == 1 else 0.0)
            gx, gy = b.turn(gx, gy)
            terms.append(top * ind)
            dterms_x.append(gx)
            dterms_y.append(gy)
        return sum(terms), sum(dterms_x), sum(dterms_y)

    def inflated(self, radius: float) -> Terrain:
        """The terrain a sphere's centre must stay above: every box widened by ``radius`` in x and y (its top and,
        on a ramp, its slope unchanged). A foot is a sphere around the planner's contact point: its centre may pass
        within ``radius`` of a box's side only above the box's top."""
        if self.flat or radius <= 0:
            return self
        boxes = []
        for b in self.boxes:
            x, y = (b.x[0] - radius, b.x[1] + radius), (b.y[0] - radius, b.y[1] + radius)
            if b.rise:  # the ramp's plane continued over the margin: its top at the widened low end, its rise
                span = x if b.axis == 0 else y
                boxes.append(Box(x, y, float(b.top(*b.world(x[0], y[0]))), b.slope * (span[1] - span[0]), b.friction,
                                 b.axis, b.yaw))  # fmt: skip
            else:
                boxes.append(Box(x, y, b.height, 0.0, b.friction, b.axis, b.yaw))
        return Terrain(self.ground, tuple(boxes), self.gaps, self.friction, self.elevation)

    # files ----------------------------------------------------------------------------------------
    def as_dict(self) -> dict:
        """The resolved description, with the keys of the task file's ``[terrain]`` table (``friction`` only where
        given)."""
        def mu(b):
            return {} if b.friction is None else {"friction": b.friction}

        def yaw(b):
            return {"yaw_deg": math.degrees(b.yaw)} if b.yaw else {}

        out = {"ground": self.ground,
               "boxes": [{"x": list(b.x), "y": list(b.y), "height": b.height} | yaw(b) | mu(b) for b in self.boxes
                         if not b.rise],
               "ramps": [{"x": list(b.x), "y": list(b.y), "z": [b.height, b.height + b.rise]}
                         | ({"along": "y"} if b.axis else {}) | yaw(b) | mu(b) for b in self.boxes if b.rise],
               "gaps": [{"x": list(g.x), "y": list(g.y)} for g in self.gaps]}  # fmt: skip
        if self.elevation is not None:  # the grid itself (the plan file does not depend on the map's file)
            out["elevation"] = self.elevation.as_dict()
        return out | mu(self)

    @classmethod
    def from_dict(cls, d: dict) -> Terrain:
        def mu(e):
            return None if e.get("friction") is None else float(e["friction"])

        def yaw(e):
            return math.radians(float(e.get("yaw_deg", 0.0)))

        boxes = [Box(tuple(b["x"]), tuple(b["y"]), float(b["height"]), 0.0, mu(b), 0, yaw(b))
                 for b in d.get("boxes", [])]  # fmt: skip
        boxes += [Box(tuple(r["x"]), tuple(r["y"]), float(r["z"][0]), float(r["z"][1] - r["z"][0]), mu(r),
                      1 if r.get("along", "x") == "y" else 0, yaw(r)) for r in d.get("ramps", [])]  # fmt: skip
        elevation = Elevation.from_dict(d["elevation"]) if d.get("elevation") else None
        return cls(bool(d.get("ground", True)), tuple(boxes),
                   tuple(Gap(tuple(g["x"]), tuple(g["y"])) for g in d.get("gaps", [])), mu(d), elevation)  # fmt: skip


FLAT = Terrain()


def slope_frame(slope, slope_y=0.0) -> np.ndarray:
    """Rotations ``(..., 3, 3)`` whose third column is the normal ``(-s_x, -s_y, 1)`` (normalized) of the plane
    ``z = s_x x + s_y y``, the first its tangent along x ``(1, 0, s_x)`` (normalized), the second their cross
    product (for ``s_y = 0``: the world y axis)."""
    sx, sy = np.broadcast_arrays(np.asarray(slope, dtype=float), np.asarray(slope_y, dtype=float))
    n = np.stack([-sx, -sy, np.ones(sx.shape)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    t = np.stack([np.ones(sx.shape), np.zeros(sx.shape), sx], axis=-1)
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    R = np.empty(sx.shape + (3, 3))
    R[..., 0], R[..., 2] = t, n
    R[..., 1] = np.cross(n, t)
    return R


def _sigmoid(z):
    return 0.5 * (1.0 + np.tanh(0.5 * z))
