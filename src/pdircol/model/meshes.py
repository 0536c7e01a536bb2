"""Triangle meshes of a robot's geometry, shared by the simulator's STL export (:mod:`pdircol.sim.mujoco_model`) and
the 3D viewer (:mod:`pdircol.viz.viewer`): Pinocchio/coal shapes as triangles, a stick-figure fallback, decimation
and binary STL."""

from __future__ import annotations

import hashlib
import os
import re

import numpy as np
import pinocchio as pin

from .terrain import from_frame


def is_bvh(geom) -> bool:
    """A triangle mesh as Pinocchio loaded it (``meshScale`` already applied to the vertices)."""
    return hasattr(geom, "tri_indices") and hasattr(geom, "vertices")


def bvh_triangles(geom) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (n, 3), triangles (m, 3))`` of a BVH mesh."""
    v = np.asarray(geom.vertices(), dtype=float).reshape(-1, 3)
    f = np.array([[t[0], t[1], t[2]] for t in (geom.tri_indices(i) for i in range(geom.num_tris))], dtype=np.int64)
    return v, f.reshape(-1, 3)



def lathe(r, z, n: int = 20):
    """Surface of revolution about z of the profile ``(r[i], z[i])``, top to bottom (zero-area faces dropped)."""
    r, z = np.asarray(r, dtype=float), np.asarray(z, dtype=float)
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    v = np.stack([r[:, None] * np.cos(a), r[:, None] * np.sin(a), np.repeat(z[:, None], n, 1)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(len(r) - 1), np.arange(n), indexing="ij")
    p, q = i * n + j, i * n + (j + 1) % n
    f = np.concatenate([np.stack([p, q, q + n], -1).reshape(-1, 3), np.stack([p, q + n, p + n], -1).reshape(-1, 3)])
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    return v, f[area > 1e-12 * max(float(np.abs(v).max()), 1e-9) ** 2]


def sphere(radii, n_lat: int = 12):
    th = np.linspace(0.0, np.pi, n_lat + 1)
    v, f = lathe(np.sin(th), np.cos(th))
    return v * np.asarray(radii, dtype=float), f


def capsule(radius: float, half: float, n_lat: int = 12):
    th = np.linspace(0.0, np.pi / 2, n_lat // 2 + 1)
    r = np.concatenate([np.sin(th), np.sin(th[::-1])]) * radius
    z = np.concatenate([half + radius * np.cos(th), -half - radius * np.cos(th[::-1])])
    return lathe(r, z)


def cylinder(radius: float, half: float, n: int = 24, top_radius: float | None = None):
    top = radius if top_radius is None else top_radius
    return lathe([0.0, top, radius, 0.0], [half, half, -half, -half], n)


def box(half):
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * half
    f = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1)]
    f += [(2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    return v, np.array(f)


def geometry_mesh(geom):
    """``(vertices (n, 3), triangles (m, 3))`` of a coal geometry in its own frame, or None if unsupported.

    BVH meshes come as Pinocchio loaded them: ``meshScale`` is already applied to their vertices.
    """
    kind = type(geom).__name__
    if is_bvh(geom):
        return bvh_triangles(geom) if geom.num_tris else None
    if kind == "Box":
        return box(np.asarray(geom.halfSide, dtype=float))
    if kind == "Sphere":
        return sphere(np.full(3, float(geom.radius)))
    if kind == "Ellipsoid":
        return sphere(geom.radii)
    if kind == "Cylinder":
        return cylinder(float(geom.radius), float(geom.halfLength))
    if kind == "Cone":
        return cylinder(float(geom.radius), float(geom.halfLength), top_radius=0.0)
    if kind == "Capsule":
        return capsule(float(geom.radius), float(geom.halfLength))
    if kind.startswith("Convex"):
        try:
            v = np.asarray(geom.points(), dtype=float).reshape(-1, 3)
            polys = geom.polygons()
            f = np.array([[p[0], p[1], p[2]] for p in (polys[i] for i in range(geom.num_polygons))])
            return v, f
        except Exception:  # an exotic convex type: no visual
            return None
    return None


def prism(x, y, z_bottom: float, top_lo: float, top_hi: float, axis: int = 0, yaw: float = 0.0):
    """A box from ``z_bottom`` up to a top that rises linearly along x (``axis`` 0) or y (1) from ``top_lo`` to
    ``top_hi`` (a ramp), turned by ``yaw`` about z through its centre, ``(vertices, triangles)`` in world
    coordinates."""
    (x0, x1), (y0, y1) = x, y
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    tops = [top_hi if (cx == x1 if axis == 0 else cy == y1) else top_lo for cx, cy in corners]
    v = np.array([[cx, cy, z_bottom] for cx, cy in corners]
                 + [[cx, cy, t] for (cx, cy), t in zip(corners, tops, strict=True)], dtype=float)  # fmt: skip
    v[:, 0], v[:, 1] = from_frame(v[:, 0], v[:, 1], yaw, ((x0 + x1) / 2, (y0 + y1) / 2))
    f = [(0, 2, 1), (0, 3, 2), (4, 5, 6), (4, 6, 7), (0, 1, 5), (0, 5, 4), (1, 2, 6), (1, 6, 5), (2, 3, 7),
         (2, 7, 6), (3, 0, 4), (3, 4, 7)]  # fmt: skip
    return v, np.array(f)


TERRAIN_RGBA = (0.62, 0.55, 0.45, 1.0)  # boxes and ramps, in the simulator's frames and the viewer


def terrain_rgba(top: float, highest: float) -> tuple[float, float, float, float]:
    """The colour of a box or ramp whose top reaches ``top`` (m), on terrain whose highest top is ``highest``:
    :data:`TERRAIN_RGBA`, lighter the higher (up to 35 %), so that blocks of different heights stand apart."""
    f = 1.0 + 0.35 * (top / highest if highest > 0 else 0.0)
    return tuple(min(c * f, 1.0) for c in TERRAIN_RGBA[:3]) + (TERRAIN_RGBA[3],)


def height_surface(xs, ys, z):
    """Triangles ``(v, f)`` of a height field ``z (ny, nx)`` over the grid ``xs (nx)``, ``ys (ny)`` (two per cell,
    counter-clockwise seen from above)."""
    X, Y = np.meshgrid(xs, ys)
    v = np.stack([X.ravel(), Y.ravel(), np.asarray(z, dtype=float).ravel()], axis=1)
    nx = len(xs)
    i, j = np.meshgrid(np.arange(len(ys) - 1), np.arange(nx - 1), indexing="ij")
    a = (i * nx + j).ravel()
    b, c, d = a + 1, a + nx + 1, a + nx
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def compact(v, f):
    used, inverse = np.unique(f.reshape(-1), return_inverse=True)
    return v[used], inverse.reshape(-1, 3)


def stick_model(model: pin.Model) -> pin.GeometryModel:
    """Fallback visuals for a robot without visual geometry: a sphere per joint, a rod per link."""
    import coal

    gm = pin.GeometryModel()
    for j in range(1, model.njoints):
        gm.addGeometryObject(pin.GeometryObject(f"joint_{j}", j, pin.SE3.Identity(), coal.Sphere(0.02)))
        p = model.jointPlacements[j].translation
        parent, length = model.parents[j], float(np.linalg.norm(p))
        if parent > 0 and length > 1e-6:
            z = p / length
            x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
            x /= np.linalg.norm(x)
            R = np.c_[x, np.cross(z, x), z]
            gm.addGeometryObject(
                pin.GeometryObject(f"link_{j}", parent, pin.SE3(R, p / 2), coal.Cylinder(0.012, length / 2))
            )
    return gm



def write_stl(path: str, vertices: np.ndarray, triangles: np.ndarray) -> None:
    """Binary STL (written to a temporary file, then renamed: safe against concurrent builders)."""
    tri = vertices[triangles]  # (n, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)
    rec = np.zeros(len(tri), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["n"], rec["v"] = normal, tri
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "wb") as f:
        f.write(b"pdircol mesh export".ljust(80, b"\0"))
        f.write(np.uint32(len(tri)).tobytes())
        f.write(rec.tobytes())
    os.replace(tmp, path)


def decimate(vertices: np.ndarray, triangles: np.ndarray, max_tris: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering decimation to at most ``max_tris`` triangles (visual use only)."""
    lo, hi = vertices.min(0), vertices.max(0)
    cell = max(float(np.linalg.norm(hi - lo)), 1e-9) / 512
    while True:
        _, inverse, counts = np.unique(
            np.floor((vertices - lo) / cell).astype(np.int64), axis=0, return_inverse=True, return_counts=True
        )
        inverse = inverse.reshape(-1)
        tri = inverse[triangles]
        tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
        _, first = np.unique(np.sort(tri, axis=1), axis=0, return_index=True)
        tri = tri[np.sort(first)]
        if len(tri) <= max_tris:
            merged = np.zeros((len(counts), 3))
            np.add.at(merged, inverse, vertices)
            return merged / counts[:, None], tri
        cell *= 1.4


def cache_dir(robot_name: str, cache_dir=None) -> str:
    """Where the exported meshes of a robot are cached (``$XDG_CACHE_HOME/pdircol/mujoco/<robot>``)."""
    if cache_dir is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        name = os.path.splitext(os.path.basename(robot_name.rstrip("/\\")))[0] or "robot"
        cache_dir = os.path.join(base, "pdircol", "mujoco", re.sub(r"[^A-Za-z0-9_.-]", "_", name))
    return os.fspath(cache_dir)


def stl_file(obj: pin.GeometryObject, directory: str, max_faces: int) -> str | None:
    """STL file of the (already scaled) BVH mesh Pinocchio loaded for ``obj``, exported once and cached."""
    geom = obj.geometry
    if not is_bvh(geom):
        return None
    src = str(getattr(obj, "meshPath", "") or obj.name)
    scale = np.asarray(getattr(obj, "meshScale", np.ones(3)), dtype=float)
    key = f"{os.path.abspath(src)}|{scale.tolist()}|{geom.num_vertices}|{geom.num_tris}"
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", os.path.splitext(os.path.basename(src))[0])
    path = os.path.join(directory, f"{stem}_{hashlib.sha1(key.encode()).hexdigest()[:10]}.stl")
    if os.path.isfile(path) and os.path.getsize(path) >= 84 + 50:  # written atomically: complete if present
        return path
    if geom.num_tris == 0:
        return None
    vertices, triangles = bvh_triangles(geom)
    if len(triangles) > max_faces:  # MuJoCo's STL reader refuses larger files
        vertices, triangles = decimate(vertices, triangles, max_faces)
    os.makedirs(directory, exist_ok=True)
    write_stl(path, vertices, triangles)
    return path
