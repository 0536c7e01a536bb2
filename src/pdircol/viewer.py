"""``pdircol view DIR``: one self-contained HTML page (``DIR/motion.html``) that plays a plan in 3D.

Everything the page needs is embedded: the robot's visual meshes (decimated, in their geometry frames),
the world placement of every visual geometry object at every displayed frame (computed here with
Pinocchio), the contact flags and ground reaction forces of the plan and, when ``DIR/track.npz`` exists,
the MuJoCo-tracked motion as a second, semi-transparent robot. The page renders with a small WebGL2
program of its own (no library, no network access, no server).

Page URL options (for people and for the browser test): ``?t=SECONDS`` shows that time, paused;
``?slider=FRACTION`` moves the time slider to that fraction of its range (through its ``input`` event);
``?paused=1`` starts paused. ``window.pdircolSetTime(t)`` renders time ``t`` synchronously and
``window.pdircolReady`` becomes true after the first frame.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np
import pinocchio as pin

from .errors import PdircolError

DEFAULT_GREY = (0.7, 0.7, 0.69, 1.0)
TRACK_COLOR = (0.2, 0.4, 0.95, 0.35)
CONTACT_COLOR = (0.85, 0.1, 0.1, 1.0)
FORCE_COLOR = (0.95, 0.55, 0.1, 1.0)


# --------------------------------------------------------------------------------------------------------
# triangle meshes of the visual geometries (geometry frame)


def _lathe(r, z, n: int = 20):
    """Surface of revolution about z of the profile ``(r[i], z[i])``, top to bottom (zero-area faces dropped)."""
    r, z = np.asarray(r, dtype=float), np.asarray(z, dtype=float)
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    v = np.stack([r[:, None] * np.cos(a), r[:, None] * np.sin(a), np.repeat(z[:, None], n, 1)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(len(r) - 1), np.arange(n), indexing="ij")
    p, q = i * n + j, i * n + (j + 1) % n
    f = np.concatenate([np.stack([p, q, q + n], -1).reshape(-1, 3), np.stack([p, q + n, p + n], -1).reshape(-1, 3)])
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    return v, f[area > 1e-12 * max(float(np.abs(v).max()), 1e-9) ** 2]


def _sphere(radii, n_lat: int = 12):
    th = np.linspace(0.0, np.pi, n_lat + 1)
    v, f = _lathe(np.sin(th), np.cos(th))
    return v * np.asarray(radii, dtype=float), f


def _capsule(radius: float, half: float, n_lat: int = 12):
    th = np.linspace(0.0, np.pi / 2, n_lat // 2 + 1)
    r = np.concatenate([np.sin(th), np.sin(th[::-1])]) * radius
    z = np.concatenate([half + radius * np.cos(th), -half - radius * np.cos(th[::-1])])
    return _lathe(r, z)


def _cylinder(radius: float, half: float, n: int = 24, top_radius: float | None = None):
    top = radius if top_radius is None else top_radius
    return _lathe([0.0, top, radius, 0.0], [half, half, -half, -half], n)


def _box(half):
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * half
    f = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1)]
    f += [(2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    return v, np.array(f)


def _geometry_mesh(geom):
    """``(vertices (n, 3), triangles (m, 3))`` of a coal geometry in its own frame, or None if unsupported.

    BVH meshes come as Pinocchio loaded them: ``meshScale`` is already applied to their vertices.
    """
    kind = type(geom).__name__
    if hasattr(geom, "tri_indices") and hasattr(geom, "vertices"):
        if geom.num_tris == 0:
            return None
        v = np.asarray(geom.vertices(), dtype=float).reshape(-1, 3)
        f = np.array([[t[0], t[1], t[2]] for t in (geom.tri_indices(i) for i in range(geom.num_tris))])
        return v, f
    if kind == "Box":
        return _box(np.asarray(geom.halfSide, dtype=float))
    if kind == "Sphere":
        return _sphere(np.full(3, float(geom.radius)))
    if kind == "Ellipsoid":
        return _sphere(geom.radii)
    if kind == "Cylinder":
        return _cylinder(float(geom.radius), float(geom.halfLength))
    if kind == "Cone":
        return _cylinder(float(geom.radius), float(geom.halfLength), top_radius=0.0)
    if kind == "Capsule":
        return _capsule(float(geom.radius), float(geom.halfLength))
    if kind.startswith("Convex"):
        try:
            v = np.asarray(geom.points(), dtype=float).reshape(-1, 3)
            polys = geom.polygons()
            f = np.array([[p[0], p[1], p[2]] for p in (polys[i] for i in range(geom.num_polygons))])
            return v, f
        except Exception:  # an exotic convex type: no visual
            return None
    return None


def _compact(v, f):
    used, inverse = np.unique(f.reshape(-1), return_inverse=True)
    return v[used], inverse.reshape(-1, 3)


def _stick_model(model: pin.Model) -> pin.GeometryModel:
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


def write_viewer(run_dir, fps: float = 50, max_triangles: int = 60000) -> Path:
    """Write ``run_dir/motion.html`` (plan, and MuJoCo track if ``track.npz`` exists); return its path."""
    from .trajectory import plan_file, robot_of_plan

    npz = plan_file(run_dir)
    if not fps > 0:
        raise PdircolError(f"--fps: must be > 0, got {fps}")
    d = npz.parent
    plan = np.load(npz)
    robot = robot_of_plan(npz)
    model = robot.model
    t_plan = np.asarray(plan["t_dense"], dtype=float)
    q_plan = np.asarray(plan["q_dense"], dtype=float)
    contact = np.asarray(plan["contact_dense"], dtype=bool)
    forces = np.asarray(plan["forces_dense"], dtype=float) if "forces_dense" in plan.files else None

    track = None
    if (d / "track.npz").is_file():
        log = np.load(d / "track.npz")
        if "t" in log.files and "q" in log.files and log["q"].ndim == 2 and log["q"].shape[1] == model.nq:
            track = (np.asarray(log["t"], dtype=float), np.asarray(log["q"], dtype=float))

    duration = float(max(t_plan[-1], track[0][-1] if track is not None else 0.0))
    n_frames = max(int(np.ceil(duration * fps - 1e-9)) + 1, 2)
    times = np.linspace(0.0, duration, n_frames)

    # meshes, shared between geometry objects (and the two robot copies) -------------------------------
    vm = robot.visual_model
    if vm is None or vm.ngeoms == 0:
        vm = _stick_model(model)
    raw, mesh_of = {}, []
    for obj in vm.geometryObjects:
        geom = obj.geometry
        if hasattr(geom, "tri_indices"):
            key = (str(obj.meshPath), tuple(np.round(obj.meshScale, 9)), geom.num_vertices, geom.num_tris)
        else:
            key = ("geom", obj.name)
        if key not in raw:
            raw[key] = _geometry_mesh(geom)
        mesh_of.append(key if raw[key] is not None else None)
    uses = {}
    for key in mesh_of:
        if key is not None:
            uses[key] = uses.get(key, 0) + 1
    is_bvh = {k: k[0] != "geom" for k in uses}
    fixed = sum(len(raw[k][1]) * n for k, n in uses.items() if not is_bvh[k])
    decimable = sum(len(raw[k][1]) * n for k, n in uses.items() if is_bvh[k])
    budget = max(max_triangles - fixed, 0)
    ratio = min(1.0, budget / decimable) if decimable else 1.0

    meshes, mesh_index = [], {}

    def add_mesh(v, f):
        v, f = _compact(np.asarray(v, dtype=float), np.asarray(f, dtype=np.int64))
        meshes.append({"v": _b64(v, "<f4"), "f": _b64(f, "<u4"), "n": int(f.size)})
        return len(meshes) - 1

    n_tris = 0
    for key in uses:
        v, f = raw[key]
        if is_bvh[key] and ratio < 1.0:
            from .simulation_model import _decimate

            v, f = _decimate(v, f, max(int(len(f) * ratio), 12))
        if len(f):
            mesh_index[key] = add_mesh(v, f)
            n_tris += len(f) * uses[key]
    disc = add_mesh(*_cylinder(1.0, 1.0, 32))
    rod = add_mesh(*_cylinder(1.0, 1.0, 12))

    # instances and their per-frame placements ----------------------------------------------------------
    geoms = [(i, mesh_index[k]) for i, k in enumerate(mesh_of) if k is not None and k in mesh_index]
    instances = []
    for group, copy in (("plan", 0), ("track", 1)):
        if copy == 1 and track is None:
            continue
        for i, m in geoms:
            obj = vm.geometryObjects[i]
            if copy == 1:
                color = TRACK_COLOR
            elif obj.overrideMaterial:
                color = tuple(float(c) for c in obj.meshColor)
            else:
                color = DEFAULT_GREY
            instances.append({"mesh": m, "color": [round(c, 4) for c in color], "group": group})
    nfeet = len(robot.foot_ids)
    for _ in range(nfeet):
        instances.append({"mesh": disc, "color": list(CONTACT_COLOR), "group": "marks"})
    if forces is not None:
        for _ in range(nfeet):
            instances.append({"mesh": rod, "color": list(FORCE_COLOR), "group": "marks"})

    data, vdata = model.createData(), pin.GeometryData(vm)
    frames = np.zeros((n_frames, len(instances), 12), dtype=np.float32)
    base = np.zeros((n_frames, 3))
    copies = [_resample(model, t_plan, q_plan, times)]
    if track is not None:
        copies.append(_resample(model, track[0], track[1], times))
    near = _nearest(t_plan, times)
    weight = float(pin.computeTotalMass(model)) * 9.81
    leg = max(float(q_plan[0, 2]), 0.1)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for k in range(n_frames):
        col = 0
        for c, qs in enumerate(copies):
            q = qs[k]
            pin.forwardKinematics(model, data, q)
            pin.updateGeometryPlacements(model, data, vm, vdata)
            for i, _m in geoms:
                M = vdata.oMg[i]
                frames[k, col] = _affine(M.rotation, M.translation)
                col += 1
                if c == 0 and k == 0:
                    lo, hi = np.minimum(lo, M.translation), np.maximum(hi, M.translation)
            if c == 0:
                base[k] = q[:3]
                pin.updateFramePlacements(model, data)
                feet = [data.oMf[f].translation.copy() for f in robot.foot_ids]
        j = near[k]
        for n in range(nfeet):
            if contact[j, n]:
                frames[k, col] = _affine(np.diag([0.045, 0.045, 0.002]), feet[n] + [0, 0, 0.002])
            col += 1
        if forces is not None:  # forces only while the plan runs
            for n in range(nfeet):
                f = forces[j, n]
                mag = float(np.linalg.norm(f))
                if contact[j, n] and mag > 1e-6 and times[k] <= t_plan[-1] + 1e-9:
                    z = f / mag
                    length = mag / weight * leg
                    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
                    x /= np.linalg.norm(x)
                    R = np.c_[x, np.cross(z, x), z] @ np.diag([0.008, 0.008, length / 2])
                    frames[k, col] = _affine(R, feet[n] + z * length / 2)
                col += 1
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
        "meshes": meshes,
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
    out = d / "motion.html"
    tmp = out.with_suffix(".html.tmp")
    tmp.write_text(_PAGE.replace("__TITLE__", _html_escape(payload["title"])).replace("__DATA__", text))
    tmp.replace(out)
    return out


def _html_escape(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


_PAGE = r"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>pdircol: __TITLE__</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>
html,body{margin:0;height:100%;overflow:hidden;background:#eeeff1;font:13px system-ui,sans-serif;color:#222}
#view{position:absolute;left:0;top:0;width:100%;height:100%;display:block;cursor:grab}
#bar{position:absolute;left:0;right:0;bottom:0;display:flex;gap:10px;align-items:center;padding:6px 10px;
background:rgba(255,255,255,.85);border-top:1px solid #ccc}
#slider{flex:1;min-width:80px}#label{font-variant-numeric:tabular-nums;white-space:nowrap}label{white-space:nowrap}
#title{position:absolute;left:10px;top:8px;background:rgba(255,255,255,.7);padding:3px 6px;border-radius:3px}
#msg{position:absolute;left:10px;top:40px;color:#a00}
</style></head><body>
<canvas id="view"></canvas>
<div id="title">__TITLE__<br><span id="stance"></span></div><div id="msg"></div>
<div id="bar"><button id="play">Play</button><input type="range" id="slider" min="0" max="1" step="any" value="0">
<span id="label"></span><select id="speed"><option value="0.25">0.25x</option><option value="0.5">0.5x</option>
<option value="1" selected>1x</option></select>
<label><input type="checkbox" id="show-plan" checked> plan</label>
<label id="track-box"><input type="checkbox" id="show-track" checked> tracked (blue)</label>
<label><input type="checkbox" id="show-marks" checked> contacts &amp; forces</label></div>
<script type="application/json" id="pdircol-data">__DATA__</script>
<script>
"use strict";
(function () {
const D = JSON.parse(document.getElementById("pdircol-data").textContent);
const $ = (id) => document.getElementById(id);
function decode(s, T) {
  const bin = atob(s), u = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) u[i] = bin.charCodeAt(i);
  return new T(u.buffer);
}
const P = new URLSearchParams(location.search);
const canvas = $("view"), slider = $("slider"), label = $("label"), stance = $("stance"), playBtn = $("play");
const gl = canvas.getContext("webgl2", {antialias: true, preserveDrawingBuffer: true});
const N = D.n_frames, dur = D.duration, nInst = D.instances.length;
const frames = decode(D.frames, Float32Array), base = decode(D.base, Float32Array);
const contact = decode(D.contact, Uint8Array), nFeet = D.feet.length;
slider.max = String(dur);
if (!D.has_track) $("track-box").style.display = "none";
let t = 0, playing = false, speed = 1, last = null;
let az = -55 * Math.PI / 180, el = 18 * Math.PI / 180;
const fovy = 40 * Math.PI / 180;
let dist = D.radius / Math.sin(fovy / 2) * 1.25;
const show = {plan: true, track: true, marks: true};
for (const g in show) {  // ?plan=0, ?track=0, ?marks=0 hide a layer
  if (P.get(g) === "0") { show[g] = false; $("show-" + g).checked = false; }
}

function frameIndex(time) { return Math.max(0, Math.min(N - 1, Math.round(time / dur * (N - 1)))); }
function updateLabel(k) {
  const st = [];
  for (let f = 0; f < nFeet; f++) if (contact[k * nFeet + f]) st.push(D.feet[f]);
  label.textContent = t.toFixed(3) + " / " + dur.toFixed(3) + " s";
  stance.textContent = (t > D.plan_duration ? "plan ended; " : "") + "stance: " + (st.length ? st.join(" ") : "none");
}

if (!gl) {
  $("msg").textContent = "WebGL2 is not available in this browser.";
  window.pdircolSetTime = (x) => { t = x; };
  window.pdircolReady = true;
  return;
}
function shader(type, src) {
  const s = gl.createShader(type);
  gl.shaderSource(s, src); gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
  return s;
}
const prog = gl.createProgram();
gl.attachShader(prog, shader(gl.VERTEX_SHADER, `#version 300 es
uniform mat4 uProj, uView, uModel;
in vec3 aPos;
out vec3 vWorld;
void main() { vec4 w = uModel * vec4(aPos, 1.0); vWorld = w.xyz; gl_Position = uProj * uView * w; }`));
gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, `#version 300 es
precision highp float;
uniform vec4 uColor; uniform vec3 uLight; uniform float uLit;
in vec3 vWorld; out vec4 outColor;
void main() {
  vec3 n = normalize(cross(dFdx(vWorld), dFdy(vWorld)));  // flat normal, facing the camera
  float l = mix(1.0, 0.4 + 0.6 * max(dot(n, uLight), 0.0), uLit);
  outColor = vec4(uColor.rgb * l, uColor.a);
}`));
gl.bindAttribLocation(prog, 0, "aPos");
gl.linkProgram(prog);
if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
gl.useProgram(prog);
const U = {};
for (const n of ["uProj", "uView", "uModel", "uColor", "uLight", "uLit"]) U[n] = gl.getUniformLocation(prog, n);

function vao(pos, idx) {
  const a = gl.createVertexArray();
  gl.bindVertexArray(a);
  gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
  gl.bufferData(gl.ARRAY_BUFFER, pos, gl.STATIC_DRAW);
  gl.enableVertexAttribArray(0);
  gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);
  if (idx) {
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, gl.createBuffer());
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, idx, gl.STATIC_DRAW);
  }
  gl.bindVertexArray(null);
  return a;
}
const meshes = D.meshes.map((m) => ({vao: vao(decode(m.v, Float32Array), decode(m.f, Uint32Array)), n: m.n}));

// ground: a plane and a grid (0.25 m, darker every metre)
const [gx0, gx1, gy0, gy1] = D.ground;
const plane = vao(new Float32Array([gx0, gy0, 0, gx1, gy0, 0, gx1, gy1, 0, gx0, gy0, 0, gx1, gy1, 0, gx0, gy1, 0]));
const minor = [], major = [];
for (let i = Math.round(gx0 * 4); i <= Math.round(gx1 * 4); i++) {
  (i % 4 ? minor : major).push(i / 4, gy0, 0, i / 4, gy1, 0);
}
for (let i = Math.round(gy0 * 4); i <= Math.round(gy1 * 4); i++) {
  (i % 4 ? minor : major).push(gx0, i / 4, 0, gx1, i / 4, 0);
}
const gridMinor = vao(new Float32Array(minor)), gridMajor = vao(new Float32Array(major));
const I4 = new Float32Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]);

function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
function norm(a) { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; }
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function lookAt(eye, target) {
  const z = norm(sub(eye, target)), x = norm(cross([0, 0, 1], z)), y = cross(z, x);
  return {m: new Float32Array([x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
    -dot(x, eye), -dot(y, eye), -dot(z, eye), 1]), x: x, y: y, z: z};
}
function perspective(aspect, near, far) {
  const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
  return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0]);
}
const M = new Float32Array(16);
function setModel(k, i) {
  const o = (k * nInst + i) * 12;
  M[0] = frames[o]; M[1] = frames[o + 1]; M[2] = frames[o + 2]; M[3] = 0;
  M[4] = frames[o + 3]; M[5] = frames[o + 4]; M[6] = frames[o + 5]; M[7] = 0;
  M[8] = frames[o + 6]; M[9] = frames[o + 7]; M[10] = frames[o + 8]; M[11] = 0;
  M[12] = frames[o + 9]; M[13] = frames[o + 10]; M[14] = frames[o + 11]; M[15] = 1;
  gl.uniformMatrix4fv(U.uModel, false, M);
  return M[0] !== 0 || M[5] !== 0 || M[10] !== 0;  // all-zero placement: hidden (e.g. a foot in swing)
}
function drawInstances(k, group) {
  for (let i = 0; i < nInst; i++) {
    const inst = D.instances[i];
    if (inst.group !== group || !setModel(k, i)) continue;
    gl.uniform4fv(U.uColor, inst.color);
    gl.bindVertexArray(meshes[inst.mesh].vao);
    gl.drawElements(gl.TRIANGLES, meshes[inst.mesh].n, gl.UNSIGNED_INT, 0);
  }
}

function resize() {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(canvas.clientWidth * dpr)), h = Math.max(1, Math.round(canvas.clientHeight * dpr));
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
}
function render() {
  resize();
  const k = frameIndex(t);
  gl.viewport(0, 0, canvas.width, canvas.height);
  gl.clearColor(0.933, 0.937, 0.945, 1);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
  gl.enable(gl.DEPTH_TEST); gl.depthFunc(gl.LEQUAL); gl.depthMask(true); gl.disable(gl.BLEND);
  const target = [base[3 * k], base[3 * k + 1], D.target_z];
  const eye = [target[0] + dist * Math.cos(el) * Math.cos(az), target[1] + dist * Math.cos(el) * Math.sin(az),
    target[2] + dist * Math.sin(el)];
  const cam = lookAt(eye, target);
  gl.uniformMatrix4fv(U.uProj, false, perspective(canvas.width / canvas.height, dist * 0.02, dist * 60));
  gl.uniformMatrix4fv(U.uView, false, cam.m);
  // the light comes from above, over the viewer's left shoulder
  const lx = cam.z[0] * 0.8 - cam.x[0] * 0.3, ly = cam.z[1] * 0.8 - cam.x[1] * 0.3, lz = cam.z[2] * 0.8 + 0.5;
  gl.uniform3fv(U.uLight, norm([lx, ly, lz]));
  // ground
  gl.uniform1f(U.uLit, 0); gl.uniformMatrix4fv(U.uModel, false, I4);
  gl.enable(gl.POLYGON_OFFSET_FILL); gl.polygonOffset(2, 2);
  gl.uniform4fv(U.uColor, [0.86, 0.865, 0.875, 1]); gl.bindVertexArray(plane); gl.drawArrays(gl.TRIANGLES, 0, 6);
  gl.disable(gl.POLYGON_OFFSET_FILL);
  gl.uniform4fv(U.uColor, [0.76, 0.765, 0.78, 1]);
  gl.bindVertexArray(gridMinor); gl.drawArrays(gl.LINES, 0, minor.length / 3);
  gl.uniform4fv(U.uColor, [0.6, 0.61, 0.63, 1]);
  gl.bindVertexArray(gridMajor); gl.drawArrays(gl.LINES, 0, major.length / 3);
  // robots and markers
  gl.uniform1f(U.uLit, 1);
  if (show.plan) drawInstances(k, "plan");
  if (show.marks) drawInstances(k, "marks");
  if (D.has_track && show.track) {  // semi-transparent: depth pre-pass, then the nearest surface blended
    gl.colorMask(false, false, false, false); drawInstances(k, "track");
    gl.colorMask(true, true, true, true);
    gl.enable(gl.BLEND); gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA); gl.depthMask(false);
    drawInstances(k, "track");
    gl.depthMask(true); gl.disable(gl.BLEND);
  }
  gl.bindVertexArray(null);
  updateLabel(k);
}

function setTime(x) {
  t = Math.max(0, Math.min(dur, Number(x) || 0));
  slider.value = String(t);
  render();
}
function setPlaying(p) {
  playing = p; playBtn.textContent = p ? "Pause" : "Play"; last = null;
  if (p) { if (t >= dur) t = 0; requestAnimationFrame(tick); }
}
function tick(now) {
  if (!playing) return;
  if (last !== null) { t += (now - last) / 1000 * speed; if (t > dur) t = 0; }
  last = now;
  setTime(t);
  requestAnimationFrame(tick);
}

playBtn.addEventListener("click", () => setPlaying(!playing));
slider.addEventListener("input", () => { setTime(parseFloat(slider.value)); });
$("speed").addEventListener("change", (e) => { speed = parseFloat(e.target.value); });
for (const g of ["plan", "track", "marks"]) {
  $("show-" + g).addEventListener("change", (e) => { show[g] = e.target.checked; render(); });
}
let drag = null;
canvas.addEventListener("pointerdown", (e) => {
  drag = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId);
});
canvas.addEventListener("pointerup", () => { drag = null; });
canvas.addEventListener("pointermove", (e) => {
  if (!drag) return;
  az -= (e.clientX - drag[0]) * 0.008;
  el = Math.max(-1.45, Math.min(1.45, el + (e.clientY - drag[1]) * 0.008));
  drag = [e.clientX, e.clientY];
  if (!playing) render();
});
canvas.addEventListener("wheel", (e) => {
  e.preventDefault(); dist *= Math.exp(e.deltaY * 0.001); if (!playing) render();
}, {passive: false});
window.addEventListener("keydown", (e) => {
  if (e.key === " " && e.target === document.body) { e.preventDefault(); setPlaying(!playing); }
});
window.addEventListener("resize", () => { if (!playing) render(); });

window.pdircolSetTime = (x) => { setTime(x); };
setTime(P.has("t") ? parseFloat(P.get("t")) : 0);
if (P.has("slider")) {  // what a user does: move the slider, which fires "input"
  const f = parseFloat(P.get("slider"));
  slider.value = String(parseFloat(slider.min) + f * (parseFloat(slider.max) - parseFloat(slider.min)));
  slider.dispatchEvent(new Event("input"));
}
window.pdircolReady = true;
if (!(P.has("t") || P.has("slider") || P.get("paused") === "1")) setPlaying(true);
})();
</script></body></html>
"""
