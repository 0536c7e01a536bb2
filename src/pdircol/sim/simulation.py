"""Execute a plan in MuJoCo under the whole-body controller, and measure how well it is tracked.

The simulator shares no dynamics code with the planner: MuJoCo's soft contacts, its own integrator, and a
model built from the same URDF (:mod:`pdircol.sim.mujoco_model`). The plan is run from its initial state and
the final posture is then held for ``hold`` seconds. Physics and the joint PD run at 1 kHz, the
feedback-linearization loop at 250 Hz (paper Fig. 2).
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass, field

import mujoco
import numpy as np
import pinocchio as pin

from .. import rundir
from ..control.controller import CONTROL_RATE_HZ, PD_RATE_HZ, Gains, PlanReference, WholeBodyController
from ..control.footstep import FootPlacement
from ..control.lqr import LqrController
from ..errors import PdircolError
from ..model.coordinates import base_rotation
from ..model.robot import Robot
from ..model.terrain import FLAT, Terrain
from .mujoco_model import SIM_FRICTION, build_sim_model
from .spec import BODY_GEOM_PREFIX

AXES = {"x": 0, "y": 1, "z": 2}
CONTROLLERS = {"wbc": WholeBodyController, "lqr": LqrController}  # TrackOptions.controller


@dataclass
class Push:
    """A force on the base, ``force`` N along ``axis``, for ``duration_ms``, starting at ``start`` s."""

    force: float
    axis: str
    duration_ms: float
    start: float | None = None  # default: the middle of the motion

    @classmethod
    def parse(cls, text: str) -> Push:
        """``"F:axis:ms"``, e.g. ``"60:x:40"``."""
        try:
            f, axis, ms = text.split(":")
            push = cls(float(f), axis.strip().lower(), float(ms))
        except ValueError:
            raise PdircolError(f"--push: expected FORCE:AXIS:MS (e.g. 60:x:40), got '{text}'") from None
        if push.axis not in AXES or push.duration_ms <= 0:
            raise PdircolError(f"--push: axis must be x, y or z and the duration > 0 ms, got '{text}'")
        return push


@dataclass
class TrackOptions:
    mass_scale: float = 1.0  # every body's mass and inertia in the simulator (the controller keeps nominal)
    friction: float = SIM_FRICTION  # simulator friction coefficient (the plan's cones use the task's mu)
    push: Push | None = None
    noise: float = 0.0  # std of the base-pose estimate (m, rad); base-velocity estimate gets 10x (m/s, rad/s)
    feedback: bool = True  # False: feed-forward + joint PD only (the baseline)
    foot_placement: bool = False  # swing feet land at the capture point (pdircol.control.footstep)
    controller: str = "wbc"  # "wbc": the paper's feedback linearization; "lqr": pdircol.control.lqr
    seed: int = 0
    hold: float = 1.0  # s of holding the final posture after the plan
    body_contacts: bool = True  # shins, thighs, trunk collide with the terrain too (False: the feet only, as planned)
    gains: Gains = field(default_factory=Gains)


@dataclass
class TrackLog:
    t: np.ndarray  # (T,) 250 Hz samples
    q: np.ndarray  # (T, nq) executed (true) state
    v: np.ndarray
    q_ref: np.ndarray
    tau_ff: np.ndarray  # (T, nu) u*
    tau_fb: np.ndarray  # (T, nu) phi (eq. 30)
    tau_pd: np.ndarray  # (T, nu) joint PD
    feet: np.ndarray  # (T, nfeet, 3) foot-frame positions
    planned_contact: np.ndarray  # (T, nfeet)
    sim_contact: np.ndarray  # (T, nfeet) foot geom touching the floor
    slide: np.ndarray  # (T, nfeet, 2) sliding of the foot's material contact point since its stance began (m)
    tau_applied: np.ndarray | None = None  # (T, nu) what the actuators apply: the sum, saturated at the limits


def _tilt_deg(q) -> float:
    R = base_rotation(q)
    return float(np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0))))


def _rot_err_deg(q, q_ref) -> float:
    R, R_ref = base_rotation(q), base_rotation(q_ref)
    return float(np.degrees(np.linalg.norm(pin.log3(R_ref.T @ R))))


FALL_TILT_DEG = 45.0  # a base tilted more than this has fallen, unless the plan tilts it within FALL_TILT_MARGIN_DEG
FALL_TILT_MARGIN_DEG = 30.0  # (a Go1 bound that pitches 54 deg was "fallen" while 1.8 deg off its plan)


def _fallen(q, q_ref, terrain: Terrain, z_stand: float) -> bool:
    """The base below half its standing height over the terrain under it, or tilted more than 45 deg (more than
    30 deg beyond the plan's tilt where the plan itself tilts more than 15 deg)."""
    under = float(terrain.height(q[0], q[1])) if not terrain.flat else 0.0
    tilt_max = max(FALL_TILT_DEG, _tilt_deg(q_ref) + FALL_TILT_MARGIN_DEG)
    return q[2] - (under if np.isfinite(under) else 0.0) < 0.5 * z_stand or _tilt_deg(q) > tilt_max


def _estimate(q, v, noise: float, rng):
    """What a state estimator reports: the base's pose and twist with Gaussian errors (the joints are encoders)."""
    if noise <= 0:
        return q, v
    qm, vm = q.copy(), v.copy()
    qm[:3] += rng.normal(0, noise, 3)
    dR = pin.exp3(rng.normal(0, noise, 3))
    qm[3:7] = pin.Quaternion(base_rotation(q) @ dR).coeffs()
    vm[:6] += rng.normal(0, 10 * noise, 6)
    return qm, vm


class _SlideMeter:
    """Sliding at the contacts: velocity of each foot's material point at the bottom of its sphere
    (v_centre + w x (-r e_z)), integrated while the foot is planned in stance and touching. The sphere may roll
    (its centre, the planner's contact point, then moves without any sliding)."""

    def __init__(self, sim, h: float):
        self.sim, self.h = sim, h
        self.geoms = np.array(sim.foot_geoms)
        self.slide = np.zeros((len(sim.foot_geoms), 2))
        self.touching = np.zeros(len(sim.foot_geoms), dtype=bool)
        self._vel6 = np.zeros(6)

    def update(self, data, planned_contact) -> None:
        pair = np.concatenate([data.contact.geom1[: data.ncon], data.contact.geom2[: data.ncon]])
        self.touching[:] = np.isin(self.geoms, pair)
        vel6 = self._vel6
        for j, gid in enumerate(self.sim.foot_geoms):
            if self.touching[j] and planned_contact[j]:
                mujoco.mj_objectVelocity(self.sim.model, data, mujoco.mjtObj.mjOBJ_GEOM, gid, vel6, 0)
                rad = self.sim.foot_radius[j]  # w x (0, 0, -r) = (-r w_y, r w_x, 0)
                self.slide[j, 0] += self.h * (vel6[3] - rad * vel6[1])
                self.slide[j, 1] += self.h * (vel6[4] + rad * vel6[0])
            else:
                self.slide[j] = 0.0


class _BodyClearance:
    """The smallest distance between the robot's collision primitives other than its feet (legs, trunk) and the
    terrain's geoms over a run (negative: into the terrain; with body contacts, by a contact's depth). It says
    where a leg struck, or (feet-only contacts, as planned) would have struck, a box's edge or the ground."""

    RANGE = 0.05  # m: distances beyond are not resolved

    def __init__(self, sim):
        self.sim = sim
        self.pairs = [(g, h) for g in sim.body_geoms for h in sim.terrain_geoms]
        self.fromto = np.zeros(6)
        self.best = (self.RANGE, None, None)  # (distance, geom name, t)

    def update(self, data, t: float) -> None:
        m = self.sim.model
        for g, h in self.pairs:
            dist = mujoco.mj_geomDistance(m, data, g, h, self.RANGE, self.fromto)
            if dist < self.best[0]:
                self.best = (float(dist), m.geom(g).name.removeprefix(BODY_GEOM_PREFIX), t)

    def metrics(self) -> dict:
        """``body_terrain_clearance_min_m`` (capped at :attr:`RANGE`), and where and when (None if never within
        it)."""
        d, name, t = self.best
        return {"body_terrain_clearance_min_m": d, "body_terrain_closest": None if name is None else
                {"geom": name, "t": float(t)}}  # fmt: skip


def simulate(robot: Robot, ref: PlanReference, opts: TrackOptions, progress: bool = True, terrain: Terrain = FLAT):
    """Run the plan in MuJoCo; returns ``(TrackLog, metrics dict)``. The actuators saturate at
    ``robot.tau_limit`` (the simulator model's control range, :meth:`SimModel.saturate`)."""
    sim = build_sim_model(robot, friction=opts.friction, timestep=1.0 / PD_RATE_HZ, mass_scale=opts.mass_scale,
                          terrain=terrain, visuals=False,  # not drawn: the same physics, 2 s less on Go1
                          body_contacts=opts.body_contacts)  # fmt: skip
    model = sim.model
    data = mujoco.MjData(model)
    if opts.controller not in CONTROLLERS:
        raise PdircolError(f"controller: one of {', '.join(CONTROLLERS)}, got '{opts.controller}'")
    ref = ref.held_by(robot)  # the final posture held at rest after the plan
    t0 = time.perf_counter()
    if opts.feedback:
        ctrl = CONTROLLERS[opts.controller](robot, ref, opts.gains)
    else:  # without feedback every controller is the same baseline: feed-forward and the joint PD
        ctrl = WholeBodyController(robot, ref, opts.gains, feedback=False)
    if progress and isinstance(ctrl, LqrController):
        print(f"LQR gains along the plan's {len(ref.t)} samples in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr, flush=True)  # fmt: skip
    steps = FootPlacement(robot, ref.t, ref.contact) if opts.foot_placement else None
    rng = np.random.default_rng(opts.seed)
    q0 = ref.at(0.0)[0]
    sim.set_state(data, q0, np.zeros(robot.nv))
    T = ref.duration + opts.hold
    n_steps = int(round(T * PD_RATE_HZ))
    every = int(round(PD_RATE_HZ / CONTROL_RATE_HZ))
    root = int(model.jnt_bodyid[np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE)[0]])
    push = opts.push
    if push is not None:
        t_push = ref.duration / 2 if push.start is None else push.start
        push_window = (t_push, t_push + push.duration_ms / 1000.0)
    rows = {k: [] for k in ("t", "q", "v", "q_ref", "tau_ff", "tau_fb", "tau_pd", "tau", "feet", "pc", "sc",
                            "slide")}  # fmt: skip
    meter = _SlideMeter(sim, 1.0 / PD_RATE_HZ)
    clearance = _BodyClearance(sim)
    u = phi = np.zeros(robot.nu)
    z_stand = robot.q_stand[2]
    fell = False
    wall0 = time.perf_counter()
    next_report = 0.0
    for step in range(n_steps):
        t = step / PD_RATE_HZ
        q, v = sim.get_state(data)
        qm, vm = _estimate(q, v, opts.noise, rng)
        ref_t = ref.at(t)
        if steps is not None:
            if step % every == 0:
                steps.update(t, qm, vm, ref_t)
            ref_t = steps.apply(ref_t)
        if step % every == 0:
            u, phi = ctrl.high_rate(t, qm, vm, ref_t)
        pd = ctrl.joint_pd(t, qm, vm, ref_t)
        tau = sim.saturate(u + phi + pd)  # what the actuators apply
        sim.apply_torque(data, tau)
        data.xfrc_applied[:] = 0.0
        if push is not None and push_window[0] <= t < push_window[1]:
            data.xfrc_applied[root, AXES[push.axis]] = push.force
        contact = ref_t[3]
        meter.update(data, contact)
        if step % every == 0:
            q_ref = ref_t[0]
            rows["slide"].append(meter.slide.copy())
            rows["t"].append(t)
            rows["q"].append(q)
            rows["v"].append(v)
            rows["q_ref"].append(q_ref)
            rows["tau_ff"].append(u)
            rows["tau_fb"].append(phi)
            rows["tau_pd"].append(pd)
            rows["tau"].append(tau)
            rows["feet"].append(robot.foot_positions(q))
            rows["pc"].append(contact)
            rows["sc"].append(meter.touching.copy())
            clearance.update(data, t)
            fell = fell or _fallen(q, q_ref, terrain, z_stand)
        mujoco.mj_step(model, data)
        if not np.all(np.isfinite(data.qpos)):
            fell = True
            break
        if progress and t >= next_report:
            rtf = t / max(time.perf_counter() - wall0, 1e-9)
            print(f"simulated {t:5.2f} / {T:.2f} s  (real-time factor {rtf:5.1f})", file=sys.stderr, flush=True)
            next_report += 0.5
        if fell:
            break
    wall = time.perf_counter() - wall0
    log = TrackLog(
        t=np.array(rows["t"]), q=np.array(rows["q"]), v=np.array(rows["v"]), q_ref=np.array(rows["q_ref"]),
        tau_ff=np.array(rows["tau_ff"]), tau_fb=np.array(rows["tau_fb"]), tau_pd=np.array(rows["tau_pd"]),
        feet=np.array(rows["feet"]), planned_contact=np.array(rows["pc"]), sim_contact=np.array(rows["sc"]),
        slide=np.array(rows["slide"]), tau_applied=np.array(rows["tau"]),
    )  # fmt: skip
    sim_time = log.t[-1] + 1.0 / CONTROL_RATE_HZ if len(log.t) else 0.0
    metrics = track_metrics(log, fell)
    metrics.update(clearance.metrics())
    metrics["realtime_factor"] = float(sim_time / max(wall, 1e-9))
    metrics["wall_time_s"] = wall
    metrics["simulated_time_s"] = float(sim_time)
    opts_dict = asdict(opts)
    metrics["options"] = opts_dict
    return log, metrics


def foot_slip(log: TrackLog) -> float:
    """Max horizontal sliding of a stance foot's contact point within one stance (m)."""
    return float(np.linalg.norm(log.slide, axis=2).max()) if len(log.t) else 0.0


def foot_roll(log: TrackLog) -> float:
    """Max horizontal displacement of a foot *frame* while planned in stance and touching the floor (m):
    sliding plus rolling of the foot sphere (the planner keeps this point fixed)."""
    worst = 0.0
    for j in range(log.feet.shape[1]):
        anchor = None
        for i in range(len(log.t)):
            on = log.planned_contact[i, j] and log.sim_contact[i, j]
            if not on:
                anchor = None
                continue
            if anchor is None:
                anchor = log.feet[i, j, :2].copy()
            worst = max(worst, float(np.linalg.norm(log.feet[i, j, :2] - anchor)))
    return worst


def track_metrics(log: TrackLog, fell: bool) -> dict:
    """The numbers of ``track.json`` (``tau_abs_max``: applied, i.e. after saturation at the limits;
    ``tau_saturated_fraction``: the share of (sample, joint) pairs where the command exceeded the limit)."""
    pos_err = np.linalg.norm(log.q[:, :3] - log.q_ref[:, :3], axis=1)
    rot_err = np.array([_rot_err_deg(q, qr) for q, qr in zip(log.q, log.q_ref, strict=True)])
    commanded = log.tau_ff + log.tau_fb + log.tau_pd
    tau = commanded if log.tau_applied is None else log.tau_applied
    return {
        "fell": bool(fell),
        "base_pos_err_final_m": float(pos_err[-1]),
        "base_pos_err_max_m": float(pos_err.max()),
        "base_pos_err_max_t": float(log.t[int(np.argmax(pos_err))]),
        "base_rot_err_final_deg": float(rot_err[-1]),
        "base_rot_err_max_deg": float(rot_err.max()),
        "base_rot_err_max_t": float(log.t[int(np.argmax(rot_err))]),
        "foot_slip_max_m": foot_slip(log),
        "foot_frame_motion_max_m": foot_roll(log),
        "tau_abs_max": float(np.abs(tau).max()),
        "tau_commanded_abs_max": float(np.abs(commanded).max()),
        "tau_saturated_fraction": float(np.mean(np.abs(commanded) > np.abs(tau) + 1e-9)),
        "tau_feedback_abs_max": float(np.abs(log.tau_fb).max()),
        "tau_pd_abs_max": float(np.abs(log.tau_pd).max()),
    }


def save_log(path, log: TrackLog, extra: dict | None = None):
    """``track.npz``: the log's arrays, and ``extra`` (e.g. the ``plan_save_id`` of the plan it tracked)."""
    rundir.write_npz(path, asdict(log) | {k: np.array(v) for k, v in (extra or {}).items()})
