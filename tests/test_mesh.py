"""Mesh refinement: which intervals are split into how many pieces, and the warm start carried to the new mesh."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pdircol.ocp.mesh import ERROR_ORDER, MAX_PIECES, PIECE_STEP_SLACK, Mesh, growth, pieces, refine
from pdircol.ocp.spline import hermite
from pdircol.ocp.task import load_task
from pdircol.planner import build

ROOT = Path(__file__).resolve().parents[1]


def test_pieces_follow_the_error_ratio():
    iv = [np.arange(0, 3), np.arange(3, 5)]
    n = pieces(np.array([0.5, 1.0, 2.0, 40.0, 1e6]), iv, uniform=False)
    assert n.tolist()[:2] == [1, 1]  # within tolerance: untouched
    assert 2 <= n[2] < n[3] <= MAX_PIECES and n[4] == MAX_PIECES
    # uniform steps: every interval of a phase gets the most pieces any of them needs
    worst = pieces(np.array([3.0]), [np.arange(1)], uniform=False)[0]
    assert pieces(np.array([0.5, 0.5, 3.0, 0.1, 0.1]), iv, uniform=True).tolist() == [worst] * 3 + [1, 1]


def test_growth_keeps_the_predicted_error_within_the_tolerance():
    assert growth(0.0) == growth(0.01) == PIECE_STEP_SLACK  # far inside: the general bound
    assert growth(1.0) == 1.0  # at the tolerance: not longer
    for r in (0.7, 0.8, 0.95):  # predicted error ratio after growing: r g^ERROR_ORDER <= 1
        assert 1.0 < growth(r) < PIECE_STEP_SLACK and r * growth(r) ** ERROR_ORDER <= 1.0 + 1e-12


def test_mesh_from_task_applies_step_bounds_per_phase():
    task = dataclasses.replace(load_task(ROOT / "tasks" / "jump_forward.toml"), knots=[3, 4, 3], dt=(0.005, 0.1),
                               swing_dt=(0.005, 0.03), switch_dt=(0.005, 0.01))  # fmt: skip
    m = Mesh.from_task(task)
    assert m.knots == (3, 4, 3) and m.n_intervals == 7 and m.n_instants == 8
    assert m.dt_hi.tolist() == [0.1, 0.1, 0.01, 0.03, 0.01, 0.1, 0.1]


@pytest.fixture(scope="module")
def solved(jump_plan):
    res, _ = jump_plan
    return res


def test_refine_keeps_old_knots_and_puts_new_ones_on_the_spline(solved):
    tr, y = solved.transcription, solved.solve.y
    lay = tr.layout
    ratio = np.zeros(lay.n_intervals)
    split = [1, lay.phase_intervals[1][0], lay.phase_intervals[1][-1]]
    ratio[split] = [3.0, 30.0, 3.0]
    mesh, y2 = refine(tr.mesh, lay, y, tr.state_rates(y), ratio, tr.task.uniform_dt)
    n = pieces(ratio, lay.phase_intervals, tr.task.uniform_dt)
    assert mesh.n_intervals == lay.n_intervals + int((n - 1).sum())
    S, V, U, DT = tr.split(y)
    _, tr2 = build(tr.task, mesh)
    S2, V2, U2, DT2 = tr2.split(np.asarray(y2))
    assert np.isclose(DT2.sum(), DT.sum())
    X, X2, F = np.hstack([S, V]), np.hstack([S2, V2]), tr.state_rates(y)
    new = 0  # walk the old intervals: the first piece starts at the old left knot, the last ends at its right knot
    for m in range(lay.n_intervals):
        kl = lay.interval_left[m]
        k2 = tr2.layout.interval_left[new]
        np.testing.assert_array_equal(X2[k2], X[kl])
        for i in range(1, n[m]):
            s = i / n[m]
            np.testing.assert_allclose(X2[k2 + i], hermite(X[kl], F[kl], X[kl + 1], F[kl + 1], DT[m], s), atol=1e-12)
            np.testing.assert_allclose(U2[k2 + i], (1 - s) * U[kl] + s * U[kl + 1], atol=1e-12)
        np.testing.assert_array_equal(X2[k2 + n[m]], X[kl + 1])
        np.testing.assert_allclose(DT2[new : new + n[m]], DT[m] / n[m])
        if n[m] > 1:  # a piece may not grow back to the parent's step
            assert np.all(mesh.dt_hi[new : new + n[m]] < DT[m]) and np.all(mesh.dt_lo[new : new + n[m]] <= DT[m] / n[m])
        else:  # an accurate interval may grow only as far as its predicted error stays within the tolerance
            assert mesh.dt_hi[new] <= max(growth(ratio[m]) * DT[m], tr.mesh.dt_lo[m]) + 1e-15
        new += n[m]
    assert new == tr2.layout.n_intervals
    # each phase's swing-height knot is the same knot, renumbered (the flight's middle is another knot now)
    for p in range(lay.n_phases):
        np.testing.assert_array_equal(X2[tr2.layout.swing_knot[p]], X[lay.swing_knot[p]])
    assert tr2.layout.swing_knot[1] != tr2.layout.phase_knots[1][len(tr2.layout.phase_knots[1]) // 2]
    # the carried-over point is (nearly) feasible: only the split intervals' own error is left in the defects
    g = tr2.constraint_values(np.clip(y2, tr2.lb, tr2.ub))
    st = tr2.constraint_structure()
    viol = np.maximum(st.lo - g, g - st.hi).clip(0)
    names = np.array(st.names)
    assert viol[names != "defect"].max() < 1e-6
