"""What a non-converged iterate violates (report.json ``violations``, one line of ``pdircol plan``)."""

import numpy as np

from pdircol.ocp.diagnosis import state_coordinates, violations, violations_line


def test_a_solution_violates_nothing_and_a_moved_knot_is_found_where_it_is(jump_plan):
    plan, _ = jump_plan
    tr, y = plan.transcription, plan.solve.y
    assert violations(tr, y) == []
    lay = tr.layout
    k = int(lay.phase_knots[1][2])  # a knot in the flight
    y2 = y.copy()
    y2[lay.s_cols[k][0]] += 0.05  # its base 5 cm forward: the defects on both sides of it break
    found = violations(tr, y2)
    defect = next(v for v in found if v["constraint"] == "defect")
    assert defect["phase"] == 1 and defect["knot"] in (k - 1, k)
    assert "base x" in defect["meaning"] and defect["unit"] == "m"
    # the largest row equals the largest violation of the family computed block by block
    worst = max(float(np.max(np.maximum(np.maximum(lo - g, g - hi), 0.0)))
                for name, g, lo, hi, _ in tr.constraint_blocks(y2, False) if name == "defect")  # fmt: skip
    assert np.isclose(defect["violation"], worst, rtol=1e-12)
    assert 0.04 < worst < 0.06
    line = violations_line(found, plan.robot.weight)
    assert line.startswith(found[0]["constraint"] + " by ") and "phase 1" in line


def test_forces_rank_in_units_of_the_weight(jump_plan):
    plan, _ = jump_plan
    tr = plan.transcription
    y = tr.initial_guess()
    found = violations(tr, y)
    assert found, "the guess violates the dynamics"
    w = plan.robot.weight
    scaled = [v["violation"] / (w if v["unit"] in ("N", "N s") else 1.0) for v in found]
    assert scaled == sorted(scaled, reverse=True)
    assert len(state_coordinates(plan.robot)) == 2 * plan.robot.nv


def test_a_stopped_solve_reports_the_violation_of_the_iterate_it_keeps():
    """IPOPT stopped by its iteration limit: the plan keeps the most feasible iterate, and the report's
    ``constraint_violation`` and ``violations`` are both of that iterate."""
    from pathlib import Path

    from pdircol.ocp.task import load_task
    from pdircol.planner import plan

    task = load_task(Path(__file__).resolve().parents[1] / "tasks" / "jump_forward.toml")
    p = plan(task, options={"max_iter": 8}, progress=False)
    assert not p.converged
    found = p.report["violations"]
    assert found and np.isclose(max(v["violation"] for v in found), p.report["constraint_violation"], rtol=1e-9)
    assert np.isclose(p.solve.constraint_violation, max(v["violation"] for v in violations(p.transcription,
                                                                                             p.solve.y)))  # fmt: skip


def test_a_nan_row_is_named_as_such(jump_plan):
    plan, _ = jump_plan
    tr, y = plan.transcription, plan.solve.y.copy()
    y[tr.layout.s_cols[3][0]] = np.nan  # a stance knot's base x
    found = violations(tr, y)
    assert found[0]["nan"] and found[0]["violation"] == np.inf
    assert violations_line(found[:1], plan.robot.weight).startswith(f"{found[0]['constraint']} by NaN (")
