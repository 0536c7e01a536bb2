"""``pdircol view DIR``: one self-contained HTML page (``DIR/motion.html``) that plays a plan in 3D.

Everything the page needs is embedded: the robot's visual meshes (decimated, in their geometry frames),
the world placement of every visual geometry object at every displayed frame (computed here with
Pinocchio), the contact flags and ground reaction forces of the plan and, when ``DIR/track.npz`` exists,
the MuJoCo-tracked motion as a second, semi-transparent robot. The page (``pdircol/viz/web/player.html``: HTML, JS
and GLSL, with ``__TITLE__`` and ``__DATA__`` filled in here) renders with a small WebGL2 program of its own (no
library, no network access, no server).

Page URL options (for people and for the browser test): ``?t=SECONDS`` shows that time, paused;
``?slider=FRACTION`` moves the time slider to that fraction of its range (through its ``input`` event);
``?paused=1`` starts paused. ``window.pdircolSetTime(t)`` renders time ``t`` synchronously and
``window.pdircolReady`` becomes true after the first frame.
"""

from __future__ import annotations

import base64
import json
from importlib import resources
from pathlib import Path

import numpy as np
import pinocchio as pin

from .. import rundir
from ..errors import PdircolError
from ..model import meshes

DEFAULT_GREY = (0.7, 0.7, 0.69, 1.0)
TRACK_COLOR = (0.2, 0.4, 0.95, 0.35)
CONTACT_COLOR = (0.85, 0.1, 0.1, 1.0)
FORCE_COLOR = (0.95, 0.55, 0.1, 1.0)
GAP_COLOR = (0.25, 0.25, 0.27, 1.0)


# --------------------------------------------------------------------------------------------------------
# motion sampling


def _resample(model: pin.Model, t_src: np.ndarray, q_src: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Configurations at ``times`` (Lie-group interpolation between samples; held outside the range)."""
    out = np.empty((len(times), model.nq))
    n = len(t_src)
    for k, t in enumerate(times):
        i = int(np.clip(np.searchsorted(t_src, t, side="right") - 1, 0, max(n - 2, 0)))
        if n == 1:
            out[k] = q_src[0]
            continue
        w = float(np.clip((t - t_src[i]) / max(t_src[i + 1] - t_src[i], 1e-12), 0.0, 1.0))
        out[k] = pin.interpolate(model, q_src[i], q_src[i + 1], w)
    return out


def _nearest(t_src: np.ndarray, times: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(t_src, times), 1, len(t_src) - 1)
    return np.where(np.abs(times - t_src[i - 1]) <= np.abs(t_src[i] - times), i - 1, i)


def _affine(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """12 floats, column-major 3x4 ``[R | p]`` (what the page turns into a mat4)."""
    return np.concatenate([R.T.reshape(-1), p])


def _b64(a: np.ndarray, dtype) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


# --------------------------------------------------------------------------------------------------------
# the page


def _visual_meshes(vm: pin.GeometryModel, max_triangles: int):
    """The meshes of the visual geometry objects, shared between objects that use the same one, BVH meshes
    decimated so that all instances together stay near ``max_triangles``.

    Returns ``(mesh_list, geoms, n_triangles)``: the page's meshes and ``(geometry object, mesh index)`` pairs.
    """
    raw, mesh_of = {}, []
    for obj in vm.geometryObjects:
        geom = obj.geometry
        if meshes.is_bvh(geom):
            key = (str(obj.meshPath), tuple(np.round(obj.meshScale, 9)), geom.num_vertices, geom.num_tris)
        else:
            key = ("geom", obj.name)
        if key not in raw:
            raw[key] = meshes.geometry_mesh(geom)
        mesh_of.append(key if raw[key] is not None else None)
    uses = {}
    for key in mesh_of:
        if key is not None:
            uses[key] = uses.get(key, 0) + 1
    is_bvh = {k: k[0] != "geom" for k in uses}
    fixed = sum(len(raw[k][1]) * n for k, n in uses.items() if not is_bvh[k])
    decimable = sum(len(raw[k][1]) * n for k, n in uses.items() if is_bvh[k])
    ratio = min(1.0, max(max_triangles - fixed, 0) / decimable) if decimable else 1.0
    mesh_list, index, n_tris = [], {}, 0
    for key in uses:
        v, f = raw[key]
        if is_bvh[key] and ratio < 1.0:
            v, f = meshes.decimate(v, f, max(int(len(f) * ratio), 12))
        if len(f):
            index[key] = _add_mesh(mesh_list, v, f)
            n_tris += len(f) * uses[key]
    geoms = [(i, index[k]) for i, k in enumerate(mesh_of) if k is not None and k in index]
    return mesh_list, geoms, n_tris


def _add_mesh(mesh_list: list, v, f) -> int:
    v, f = meshes.compact(np.asarray(v, dtype=float), np.asarray(f, dtype=np.int64))
    mesh_list.append({"v": _b64(v, "<f4"), "f": _b64(f, "<u4"), "n": int(f.size)})
    return len(mesh_list) - 1


def _instances(vm, geoms, has_track: bool, nfeet: int, disc: int, rod: int | None) -> list[dict]:
    """Drawn objects: the plan's robot, the tracked robot (semi-transparent), contact discs, force rods."""
    out = []
    for group, copy in (("plan", 0), ("track", 1)):
        if copy == 1 and not has_track:
            continue
        for i, m in geoms:
            obj = vm.geometryObjects[i]
            if copy == 1:
                color = TRACK_COLOR
            elif obj.overrideMaterial:
                color = tuple(float(c) for c in obj.meshColor)
            else:
                color = DEFAULT_GREY
            out.append({"mesh": m, "color": [round(c, 4) for c in color], "group": group})
    out += [{"mesh": disc, "color": list(CONTACT_COLOR), "group": "marks"} for _ in range(nfeet)]
    if rod is not None:
        out += [{"mesh": rod, "color": list(FORCE_COLOR), "group": "marks"} for _ in range(nfeet)]
    return out


def _force_rod(f: np.ndarray, foot: np.ndarray, weight: float, leg: float) -> np.ndarray | None:
    """Placement of a rod along the force ``f`` at ``foot``, one leg height long per body weight."""
    mag = float(np.linalg.norm(f))
    if mag <= 1e-6:
        return None
    z = f / mag
    length = mag / weight * leg
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.c_[x, np.cross(z, x), z] @ np.diag([0.008, 0.008, length / 2])
    return _affine(R, foot + z * length / 2)


def _placements(robot, vm, geoms, copies, times, t_plan, contact, forces, n_instances):
    """Per frame: the placement of every instance ``(n_frames, n_instances, 12)``, the plan's base position, and
    the bounding box of the first frame's geometry."""
    model = robot.model
    n_frames, nfeet = len(times), len(robot.foot_ids)
    data, vdata = model.createData(), pin.GeometryData(vm)
    frames = np.zeros((n_frames, n_instances, 12), dtype=np.float32)
    base = np.zeros((n_frames, 3))
    near = _nearest(t_plan, times)
    weight = float(pin.computeTotalMass(model)) * 9.81
    leg = max(float(copies[0][0, 2]), 0.1)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for k in range(n_frames):
        col = 0
        for c, qs in enumerate(copies):
            pin.forwardKinematics(model, data, qs[k])
            pin.updateGeometryPlacements(model, data, vm, vdata)
            for i, _m in geoms:
                M = vdata.oMg[i]
                frames[k, col] = _affine(M.rotation, M.translation)
                col += 1
                if c == 0 and k == 0:
                    lo, hi = np.minimum(lo, M.translation), np.maximum(hi, M.translation)
            if c == 0:
                base[k] = qs[k][:3]
                pin.updateFramePlacements(model, data)
                feet = [data.oMf[f].translation.copy() for f in robot.foot_ids]
        j = near[k]
        for n in range(nfeet):
            if contact[j, n]:
                frames[k, col] = _affine(np.diag([0.045, 0.045, 0.002]), feet[n] + [0, 0, 0.002])
            col += 1
        if forces is not None:  # forces only while the plan runs
            for n in range(nfeet):
                rod = _force_rod(forces[j, n], feet[n], weight, leg) if contact[j, n] else None
                if rod is not None and times[k] <= t_plan[-1] + 1e-9:
                    frames[k, col] = rod
                col += 1
    return frames, base, near, (lo, hi)


def _terrain_blocks(terrain, extent: float = 20.0) -> list:
    """Static drawn blocks of the terrain: ``(placement of a unit cube, colour)`` for every box (from the ground,
    at z = 0 under the foot frames, to its height) and a dark sheet over every gap."""
    out = []
    for b in terrain.boxes:
        if b.rise:
            continue  # ramps: meshes of their own (_ramp_meshes)
        size = np.array([b.x[1] - b.x[0], b.y[1] - b.y[0], b.height])
        centre = np.array([(b.x[0] + b.x[1]) / 2, (b.y[0] + b.y[1]) / 2, b.height / 2])
        turn = pin.utils.rotate("z", b.yaw)
        out.append((_affine(turn @ np.diag(size), centre), meshes.terrain_rgba(b.top_max, terrain.top_max)))
    for g in terrain.gaps:
        x, y = np.clip(g.x, -extent, extent), np.clip(g.y, -extent, extent)
        size = np.array([x[1] - x[0], y[1] - y[0], 0.002])
        out.append((_affine(np.diag(size), np.array([(x[0] + x[1]) / 2, (y[0] + y[1]) / 2, 0.0015])), GAP_COLOR))
    return out


def write_viewer(run_dir, fps: float = 50, max_triangles: int = 60000) -> Path:
    """Write ``run_dir/motion.html`` (plan, and MuJoCo track if ``track.npz`` exists); return its path."""
    if not fps > 0:
        raise PdircolError(f"--fps: must be > 0, got {fps}")
    plan = rundir.read_plan(run_dir)
    d = plan.directory
    robot = plan.load_robot()
    model = robot.model
    t_plan = np.asarray(plan.dense["t"], dtype=float)
    q_plan = np.asarray(plan.dense["q"], dtype=float)
    contact = np.asarray(plan.dense["contact"], dtype=bool)
    forces = np.asarray(plan.dense["forces"], dtype=float)
    log = rundir.read_track(d, model.nq, plan.save_id)
    track = None if log is None else (np.asarray(log["t"], dtype=float), np.asarray(log["q"], dtype=float))
    duration = float(max(t_plan[-1], track[0][-1] if track is not None else 0.0))
    n_frames = max(int(np.ceil(duration * fps - 1e-9)) + 1, 2)
    times = np.linspace(0.0, duration, n_frames)

    vm = robot.visual_model
    if vm is None or vm.ngeoms == 0:
        vm = meshes.stick_model(model)
    mesh_list, geoms, n_tris = _visual_meshes(vm, max_triangles)
    disc = _add_mesh(mesh_list, *meshes.cylinder(1.0, 1.0, 32))
    rod = _add_mesh(mesh_list, *meshes.cylinder(1.0, 1.0, 12)) if forces is not None else None
    instances = _instances(vm, geoms, track is not None, len(robot.foot_ids), disc, rod)
    copies = [_resample(model, t_plan, q_plan, times)]
    if track is not None:
        copies.append(_resample(model, track[0], track[1], times))
    blocks = _terrain_blocks(plan.terrain)
    cube = _add_mesh(mesh_list, *meshes.box(np.full(3, 0.5))) if blocks else None
    n_robot = len(instances)
    instances += [{"mesh": cube, "color": list(color), "group": "terrain"} for _, color in blocks]
    for b in plan.terrain.boxes:  # ramps, in world coordinates (identity placement)
        if b.rise:
            ramp = meshes.prism(b.x, b.y, 0.0, b.height, b.height + b.rise, b.axis, b.yaw)
            colour = meshes.terrain_rgba(b.top_max, plan.terrain.top_max)
            instances.append({"mesh": _add_mesh(mesh_list, *ramp), "color": list(colour), "group": "terrain"})
            blocks.append((_affine(np.eye(3), np.zeros(3)), colour))
    if plan.terrain.elevation is not None:  # uneven ground: its surface (2 cm triangles at most 20000 vertices)
        xs, ys, z = plan.terrain.ground_samples(pad=0.0, step=0.02, max_samples=20_000)
        colour = meshes.terrain_rgba(0.0, 1.0)
        instances.append({"mesh": _add_mesh(mesh_list, *meshes.height_surface(xs, ys, z)), "color": list(colour),
                          "group": "terrain"})  # fmt: skip
        blocks.append((_affine(np.eye(3), np.zeros(3)), colour))
    frames, base, near, (lo, hi) = _placements(robot, vm, geoms, copies, times, t_plan, contact, forces,
                                               len(instances))  # fmt: skip
    for i, (placement, _) in enumerate(blocks):
        frames[:, n_robot + i] = placement
    if not np.all(np.isfinite(lo)):
        lo, hi = base[0] - 0.3, base[0] + 0.3
    radius = max(float(np.linalg.norm(hi - lo)) / 2 + 0.15, 0.3)
    bxy = base[:, :2]
    margin = max(2.0, 4 * radius)
    ground = [float(np.floor(bxy[:, 0].min() - margin)), float(np.ceil(bxy[:, 0].max() + margin)),
              float(np.floor(bxy[:, 1].min() - margin)), float(np.ceil(bxy[:, 1].max() + margin))]  # fmt: skip
    payload = {
        "title": f"{d.resolve().name} \u00b7 {robot.name}",
        "duration": duration,
        "plan_duration": float(t_plan[-1]),
        "fps": float(fps),
        "n_frames": n_frames,
        "times": _b64(times, "<f4"),
        "meshes": mesh_list,
        "instances": instances,
        "frames": _b64(frames, "<f4"),
        "base": _b64(base, "<f4"),
        "target_z": float((lo[2] + hi[2]) / 2),
        "radius": radius,
        "ground": ground,
        "feet": list(robot.feet),
        "contact": _b64(contact[near].astype(np.uint8), "u1"),
        "has_track": track is not None,
        "triangles": int(n_tris),
    }
    text = json.dumps(payload, separators=(",", ":")).replace("</", "<\\/")
    page = resources.files("pdircol.viz").joinpath("web", "player.html").read_text(encoding="utf-8")
    out = d / "motion.html"
    rundir.write_text(out, page.replace("__TITLE__", _html_escape(payload["title"])).replace("__DATA__", text))
    return out


def _html_escape(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
