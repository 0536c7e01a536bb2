"""The ``[terrain]`` table of a task file -> :class:`~pdircol.model.terrain.Terrain`."""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np

from ..errors import TaskError
from ..model.terrain import FLAT, Box, Elevation, Gap, Terrain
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


MAX_HEIGHT_MAP_BLOCKS = 400  # blocks (after merging equal neighbours): every terrain query loops over them
MAX_HEIGHT_MAP_CELLS = 250_000  # cells of the grid, checked from the file's header before its arrays are read


def _npz_shapes(file: str) -> dict:
    """The shapes of the arrays of an npz file, from their headers (nothing is loaded)."""
    shapes = {}
    with zipfile.ZipFile(file) as zf:
        for name in zf.namelist():
            with zf.open(name) as f:
                version = np.lib.format.read_magic(f)
                header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                          else np.lib.format.read_array_header_2_0)(f)  # fmt: skip
                shapes[name.removesuffix(".npy")] = header[0]
    return shapes


def _merged(mask: np.ndarray, value: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Rectangles ``(i0, i1, j0, j1)`` (cells ``i0 <= i < i1``, ``j0 <= j < j1``) covering the cells of ``mask``,
    each of one ``value``: greedy, runs along y first, then grown along x."""
    todo = mask.copy()
    out = []
    nx, ny = mask.shape
    for i in range(nx):
        for j in range(ny):
            if not todo[i, j]:
                continue
            j1 = j + 1
            while j1 < ny and todo[i, j1] and value[i, j1] == value[i, j]:
                j1 += 1
            i1 = i + 1
            while i1 < nx and np.all(todo[i1, j:j1]) and np.all(value[i1, j:j1] == value[i, j]):
                i1 += 1
            todo[i:i1, j:j1] = False
            out.append((i, i1, j, j1))
    return out


MAX_ELEVATION_SAMPLES = 40_000  # vertices of an elevation grid (each query reads 16 of them; MuJoCo gets it finer)


def _read_grid(file: str, f: str, limit: int, what: str) -> dict:
    """Arrays ``x``, ``y``, ``z`` of an npz file (float), its size checked from the headers first."""
    try:
        shapes = _npz_shapes(file)
        n = int(np.prod(shapes.get("z", ())))
        if n > limit:
            raise TaskError(f, f"'{file}' has {n} {what}; at most {limit} (a coarser grid)")
        with np.load(file, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k], dtype=float) for k in ("x", "y", "z") if k in data}
    except FileNotFoundError:
        raise TaskError(f, f"no height map at '{file}' (a path relative to the task file)") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise TaskError(f, f"'{file}' is not a readable npz file ({str(exc).splitlines()[0][:80]})") from None
    return arrays


def height_map_blocks(file: str, f: str = "terrain.height_map") -> tuple[list[Box], list[Gap]]:
    """A grid of cells from an npz file: ``x`` (nx + 1) and ``y`` (ny + 1) cell edges (m, increasing) and ``z``
    (nx, ny) the height of each cell's top (m; 0: the ground, NaN: a hole). Each cell is a block at its height
    (piecewise constant terrain: steps, stepping stones, rubble), equal neighbours merged into one box; holes become
    gaps."""
    arrays = _read_grid(file, f, MAX_HEIGHT_MAP_CELLS, "cells")
    missing = [k for k in ("x", "y", "z") if k not in arrays]
    if missing:
        raise TaskError(f, f"'{file}' has no {', '.join(missing)}: give x (nx+1 cell edges), y (ny+1) and z (nx, ny)")
    x, y, z = arrays["x"], arrays["y"], arrays["z"]
    if x.ndim != 1 or y.ndim != 1 or z.shape != (len(x) - 1, len(y) - 1) or z.size == 0:
        raise TaskError(f, f"z has shape {z.shape}; with {len(x)} x and {len(y)} y edges it must be "
                        f"({len(x) - 1}, {len(y) - 1})")  # fmt: skip
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y)) and np.all(np.diff(x) > 0) and np.all(np.diff(y) > 0)):
        raise TaskError(f, "the cell edges x and y must be finite and increasing")
    if np.any(np.isinf(z)) or np.any(z[np.isfinite(z)] < 0):
        raise TaskError(f, "heights z must be >= 0 (m; NaN for a hole)")
    boxes = [Box((float(x[a]), float(x[b])), (float(y[c]), float(y[d])), float(z[a, c]))
             for a, b, c, d in _merged(np.isfinite(z) & (np.nan_to_num(z) > 0), z)]  # fmt: skip
    gaps = [Gap((float(x[a]), float(x[b])), (float(y[c]), float(y[d])))
            for a, b, c, d in _merged(np.isnan(z), np.zeros(z.shape))]  # fmt: skip
    if len(boxes) > MAX_HEIGHT_MAP_BLOCKS:
        raise TaskError(f, f"{len(boxes)} blocks after merging equal neighbours; at most {MAX_HEIGHT_MAP_BLOCKS} "
                        "(a coarser grid, or fewer distinct heights)")  # fmt: skip
    return boxes, gaps


MAX_ELEVATION_HOLES = 32  # rectangles of NaN heights in an elevation map (each a gap the simulator's ground is cut at)


def elevation_map(file: str, f: str = "terrain.elevation") -> tuple[Elevation, list[Gap]]:
    """Uneven ground from an npz file: ``x`` (nx) and ``y`` (ny) the vertices of a uniform grid (m, increasing by a
    constant step), ``z`` (nx, ny) the ground's height at each (m, >= 0; NaN where there is none, as a perception
    map has holes); a smooth surface through them (:class:`~pdircol.model.terrain.Elevation`) and the holes as gaps
    (each NaN vertex's cell; the surface there filled from its neighbours, for the swing clearance)."""
    arrays = _read_grid(file, f, MAX_ELEVATION_SAMPLES, "samples")
    missing = [k for k in ("x", "y", "z") if k not in arrays]
    if missing:
        raise TaskError(f, f"'{file}' has no {', '.join(missing)}: give x (nx vertices), y (ny) and z (nx, ny)")
    x, y, z = arrays["x"], arrays["y"], arrays["z"]
    if x.ndim != 1 or y.ndim != 1 or len(x) < 2 or len(y) < 2 or z.shape != (len(x), len(y)):
        raise TaskError(f, f"z has shape {z.shape}; with {len(x)} x and {len(y)} y vertices (at least 2 each) it "
                        f"must be ({len(x)}, {len(y)})")  # fmt: skip
    for name, a in (("x", x), ("y", y)):
        step = np.diff(a)
        if not (np.all(np.isfinite(a)) and np.all(step > 0) and np.ptp(step) <= 1e-9 * max(abs(step[0]), 1.0)):
            raise TaskError(f, f"the vertices {name} must be finite and evenly spaced, increasing")
    hole = np.isnan(z)
    if np.any(np.isinf(z)) or np.any(z[~hole] < 0) or hole.all():
        raise TaskError(f, "heights z must be >= 0 (m), NaN where there is no ground (a hole), not all NaN")
    dx, dy = float(x[1] - x[0]), float(y[1] - y[0])
    gaps = [Gap((float(x[a]) - dx / 2, float(x[b - 1]) + dx / 2), (float(y[c]) - dy / 2, float(y[d - 1]) + dy / 2))
            for a, b, c, d in _merged(hole, np.zeros(hole.shape))]  # fmt: skip
    if len(gaps) > MAX_ELEVATION_HOLES:
        raise TaskError(f, f"its NaN heights make {len(gaps)} separate holes, at most {MAX_ELEVATION_HOLES}: fill the "
                        "small ones (each hole is a gap the ground is cut at)")  # fmt: skip
    return Elevation(float(x[0]), float(y[0]), dx, dy, _filled(z, hole)), gaps


def _filled(z: np.ndarray, hole: np.ndarray) -> np.ndarray:
    """``z`` with its ``hole`` entries filled, front by front, with the mean of their known 4-neighbours."""
    z, todo = np.where(hole, 0.0, z), hole.copy()

    def neighbour_sum(a):
        s = np.zeros_like(a)
        s[1:] += a[:-1]
        s[:-1] += a[1:]
        s[:, 1:] += a[:, :-1]
        s[:, :-1] += a[:, 1:]
        return s

    while todo.any():
        known = (~todo).astype(float)
        n, total = neighbour_sum(known), neighbour_sum(z * known)
        ready = todo & (n > 0)
        z[ready] = total[ready] / n[ready]
        todo &= ~ready
    return z


def _map_file(table: dict, key: str, example: str, path: str | None) -> str:
    """The npz file ``table[key]`` names, relative to the task file at ``path``."""
    file = table[key]
    if not isinstance(file, str) or not file:
        raise TaskError(f"terrain.{key}", f'give the path of an npz grid, e.g. {key} = "{example}"')
    return str(Path(path).parent / file) if path and not Path(file).is_absolute() else file


def parse_terrain(table: dict, path: str | None = None) -> Terrain:
    """``[terrain]``: ``ground`` (bool), ``boxes`` (``x``, ``y``, ``height``), ``ramps`` (``x``, ``y``, ``z``: the
    top's height at both ends of ``along``, ``"x"`` (default) or ``"y"``), ``gaps`` (``x``, ``y``) and
    ``friction``, for the whole terrain and per box or ramp (the task's ``limits.friction`` where none is given).
    Boxes and ramps take ``yaw_deg``: turned about z through their centre (``x``, ``y`` and ``along`` are then in
    their own frame). ``height_map``: an npz grid of blocks (:func:`height_map_blocks`), its path relative to the
    task file at ``path``; ``elevation``: an npz grid of the ground's heights, a smooth surface through them
    (:func:`elevation_map`)."""
    if not table:
        return FLAT
    check_keys(table, ("ground", "boxes", "ramps", "gaps", "friction", "height_map", "elevation"), "terrain")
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
    map_gaps = []
    if "height_map" in table:
        cells, map_gaps = height_map_blocks(_map_file(table, "height_map", "stones.npz", path))
        boxes += cells
        names += [f"height_map block {i}" for i in range(len(cells))]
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
    elevation = None
    if "elevation" in table:
        elevation, holes = elevation_map(_map_file(table, "elevation", "hills.npz", path))
        map_gaps = map_gaps + holes
        if not ground:
            raise TaskError("terrain.elevation", "is the ground's shape; it needs ground = true")
        for name, b in zip(names, boxes, strict=True):
            n = max(2, int(np.ceil(max(b.x[1] - b.x[0], b.y[1] - b.y[0]) / (elevation.dx / 2))) + 1)
            ux, uy = np.meshgrid(np.linspace(*b.x, n), np.linspace(*b.y, n))
            px, py = b.world(ux, uy)
            under = float(np.max(elevation.height(px, py)))
            if under > float(np.min(b.top(px, py))) + 1e-9:
                raise TaskError(f"terrain.{name}", f"its top is below the elevation map under it (up to {under:.3f} m "
                                "there); raise it or lower the map")  # fmt: skip
    return Terrain(ground, tuple(boxes), tuple(gaps + map_gaps), _friction(table, "terrain"), elevation)
