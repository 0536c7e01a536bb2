"""The lower legs against the terrain: their points and derivatives, and a plan whose shank would cut a box's edge."""

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from pdircol.model.coordinates import base_rates, from_pinocchio, to_pinocchio
from pdircol.model.dynamics import LegKinematics
from pdircol.model.feet import LOWER_LEG_POINTS, foot_radius, lower_leg_points

ROOT = Path(__file__).resolve().parents[1]


def test_lower_leg_points_run_from_the_knee_to_the_foot_and_their_derivatives_are_exact(hyq):
    q = pin.randomConfiguration(hyq.model, -np.ones(hyq.model.nq), np.ones(hyq.model.nq))
    q[:3] = [0.1, -0.2, 0.6]
    kin = LegKinematics(hyq)
    P = kin.evaluate(q[None], False)[0][0]  # (nfeet, points, 3)
    data = hyq.model.createData()
    pin.framesForwardKinematics(hyq.model, data, q)
    for j, (jid, pts) in enumerate(lower_leg_points(hyq)):
        knee, foot = data.oMi[jid].translation, data.oMf[hyq.foot_ids[j]].translation
        assert len(pts) == LOWER_LEG_POINTS
        np.testing.assert_allclose(P[j, 0], knee, atol=1e-12)  # the first point is the knee, the rest towards the foot
        s = np.arange(LOWER_LEG_POINTS) / LOWER_LEG_POINTS
        np.testing.assert_allclose(P[j], knee + s[:, None] * (foot - knee), atol=1e-12)
    # derivatives in optimizer coordinates against central differences
    s0 = from_pinocchio(q)
    p, J = kin.evaluate(q[None], True, Kinv=base_rates(s0[None, 3:6])[3])
    np.testing.assert_allclose(p[0], P, atol=1e-12)
    eps = 1e-7
    for c in range(hyq.nv):
        d = np.zeros(hyq.nv)
        d[c] = eps
        hi = kin.evaluate(to_pinocchio(s0 + d)[None], False)[0][0]
        lo = kin.evaluate(to_pinocchio(s0 - d)[None], False)[0][0]
        np.testing.assert_allclose(J[0, ..., c], (hi - lo) / (2 * eps), atol=1e-7)


@pytest.mark.slow
def test_a_shank_that_cuts_the_beam_is_lifted_over_it(tmp_path):
    """The trot over the 6 cm beam: its first plan swings the right front shank 1.5 cm into the beam's far edge;
    the next round keeps the lower legs above the terrain (the feet's clearance field, widened by the foot's
    radius), and the final plan clears it at every 250 Hz sample, still accurate."""
    from pdircol import rundir
    from pdircol.ocp.task import load_task
    from pdircol.planner import plan

    p = plan(load_task(ROOT / "tasks" / "trot_over_beam.toml"), out=tmp_path / "beam", progress=False)
    rep = rundir.read_report(tmp_path / "beam")
    legs = [r["leg_clearance_min_m"] for r in rep["refinement"]]
    assert legs[0] < -0.01 and legs[-1] >= 0.0
    assert rep["converged"] and rep["accurate"] and rep["checks"]["leg_clearance_min_m"] >= 0.0
    assert p.task.guard_legs and "leg_clearance" in p.transcription.constraint_structure().names
    assert foot_radius(p.robot) == pytest.approx(0.02175)
