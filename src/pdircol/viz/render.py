"""``pdircol render DIR``: an MP4 (and a GIF) of the plan, and of its MuJoCo track beside it if there is one.

The plan is replayed kinematically in the MuJoCo model of the robot (:mod:`pdircol.sim.mujoco_model`, visual
meshes), rendered offscreen (EGL, else OSMesa: no display or GPU needed), with the camera following the base and
the planned stance feet marked by red discs on the ground.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from ..errors import PdircolError

# Offscreen OpenGL must be chosen before MuJoCo is imported.
os.environ.setdefault("MUJOCO_GL", "egl")


def _renderer(model, height, width):
    import mujoco

    try:
        return mujoco.Renderer(model, height, width)
    except Exception as exc:  # no EGL/OSMesa in this process
        raise PdircolError(
            f"render: no offscreen OpenGL ({type(exc).__name__}: {str(exc).splitlines()[0]}); install EGL "
            "(Debian: libegl1) or OSMesa (libosmesa6) and set MUJOCO_GL=egl or MUJOCO_GL=osmesa"
        ) from None


def _sample(t_src, q_src, times):
    """Configurations at ``times`` (nearest earlier sample; the sources are at 250 Hz)."""
    return q_src[np.clip(np.searchsorted(t_src, times, side="right") - 1, 0, len(t_src) - 1)]


def _label(img, text):
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    ImageDraw.Draw(im).text((10, 8), text, fill=(20, 20, 20))
    return np.asarray(im)


def _add_contact_marks(scene, feet_pos, contact, radius):
    import mujoco

    for p, on in zip(feet_pos, contact, strict=True):
        if not on or scene.ngeom >= scene.maxgeom:
            continue
        mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_CYLINDER,
                            np.array([radius, 0.002, 0.0]), np.array([p[0], p[1], 0.001]),
                            np.eye(3).ravel(), np.array([0.9, 0.1, 0.1, 0.9], dtype=np.float32))  # fmt: skip
        scene.ngeom += 1


def render_motion(run_dir, fps: int = 30, size: tuple[int, int] = (640, 480), speed: float = 1.0,
                  gif: bool = True, progress: bool = True) -> list[Path]:  # fmt: skip
    """Write ``DIR/motion.mp4`` (and ``DIR/motion.gif``); returns the paths."""
    import imageio.v2 as imageio
    import mujoco

    from .. import rundir
    from ..sim.mujoco_model import build_sim_model

    plan = rundir.read_plan(run_dir)
    d = plan.directory
    if fps <= 0 or speed <= 0 or min(size) < 16:
        raise PdircolError("render: --fps and --speed must be > 0 and --size at least 16x16")
    robot = plan.load_robot()
    sim = build_sim_model(robot, terrain=plan.terrain)
    model = sim.model
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, size[0])
    model.vis.global_.offheight = max(model.vis.global_.offheight, size[1])
    model.vis.headlight.ambient[:] = 0.45
    model.vis.headlight.diffuse[:] = 0.55
    tracks = [("plan", plan.dense["t"], plan.dense["q"])]
    log = rundir.read_track(d, robot.nq, plan.save_id)
    if log is not None:
        tracks.append(("MuJoCo tracked", log["t"], log["q"]))
    T = max(trk[1][-1] for trk in tracks)
    times = np.arange(0.0, T + 1e-9, speed / fps)
    renderer = _renderer(model, size[1], size[0])
    data = mujoco.MjData(model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance = 4.5 * robot.q_stand[2]
    cam.azimuth, cam.elevation = 135.0, -18.0
    opt = mujoco.MjvOption()
    radius = 1.5 * float(np.max(sim.foot_radius)) if sim.foot_radius is not None else 0.03
    frames = []
    per_track = [_sample(t, q, times) for _, t, q in tracks]
    contact = plan.dense["contact"]
    for i, tt in enumerate(times):
        row = []
        for (label, _, _), qs in zip(tracks, per_track, strict=True):
            q = qs[i]
            qpos, _ = sim.to_mujoco(q, np.zeros(robot.nv))
            data.qpos[:] = qpos
            mujoco.mj_kinematics(model, data)
            cam.lookat[:] = [q[0], q[1], 0.6 * robot.q_stand[2]]
            renderer.update_scene(data, camera=cam, scene_option=opt)
            ci = min(int(np.searchsorted(plan.dense["t"], tt, side="right")) - 1, len(contact) - 1)
            _add_contact_marks(renderer.scene, robot.foot_positions(q), contact[max(ci, 0)], radius)
            row.append(_label(renderer.render().copy(), f"{label}   t = {tt:5.2f} s"))
        frames.append(np.concatenate(row, axis=1))
        if progress and (i % max(1, len(times) // 10) == 0 or i == len(times) - 1):
            print(f"rendering frame {i + 1}/{len(times)}", file=sys.stderr, flush=True)
    renderer.close()
    out = [d / "motion.mp4"]
    with imageio.get_writer(out[0], fps=fps, codec="libx264", quality=7, macro_block_size=1) as w:
        for f in frames:
            w.append_data(f)
    if gif:
        from PIL import Image

        step = max(1, round(fps / 15))
        small = [Image.fromarray(f).resize((f.shape[1] // 2, f.shape[0] // 2)) for f in frames[::step]]
        out.append(d / "motion.gif")
        small[0].save(out[1], save_all=True, append_images=small[1:], duration=int(1000 * step / fps), loop=0)
    mid = frames[len(frames) // 2]
    imageio.imwrite(d / "motion_frame.png", mid)
    out.append(d / "motion_frame.png")
    return out
