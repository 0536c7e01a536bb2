"""Add your own constraints to a task: the forward jump with a level trunk and a longer front landing
(`pdircol.plan(task, constraints=[...])`; cost terms go in `costs=[...]` the same way)."""

import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

import pdircol

ROOT = Path(__file__).resolve().parents[1]


def pitch(q, v, tau):
    """The trunk's pitch angle (rad) from Pinocchio's configuration."""
    R = pin.Quaternion(q[3:7]).normalized().toRotationMatrix()
    return [pin.rpy.matrixToRpy(R)[1]]


task = pdircol.load_task(ROOT / "tasks" / "jump_forward.toml")
level = pdircol.KnotFunction("trunk_pitch", pitch, lo=-np.radians(4), hi=np.radians(4))  # every knot
landing = pdircol.FootPosition("lf_foot", lo=0.3, hi=np.inf, phase=-1, where="first", axes="x", relative=True)
plan = pdircol.plan(task, constraints=[level, landing], progress=False)

traj = plan.trajectory
pitches = np.degrees([pitch(q, None, None)[0] for q in traj.q])
k_land = int(np.flatnonzero(traj.phase == traj.phase.max())[0])
step = plan.robot.foot_positions(traj.q[k_land])[0, 0] - plan.robot.foot_positions(traj.q[0])[0, 0]
print(f"{plan.status}: {plan.report['iterations']} iterations, {len(traj.t)} knots; trunk pitch within "
      f"[{pitches.min():.2f}, {pitches.max():.2f}] deg, front-left foot lands {step:.3f} m ahead")
ok = plan.ok and np.all(np.abs(pitches) <= 4 + 1e-3) and step >= 0.3 - 1e-4
sys.exit(0 if ok else 1)
