"""Uneven ground from a grid of heights, as a perception elevation map gives it: HyQ trots over a smooth dune
(heights at the vertices of a 5 cm grid, written to an npz file; the ground is a C1 surface through them). Each
landing foot stands on the surface's tangent plane, re-taken where it landed until within 0.2 mm of the true
surface; the plan is executed in MuJoCo on a height field of the same surface."""

import tempfile
from pathlib import Path

import numpy as np

import pdircol

x, y = np.arange(-1.0, 2.0 + 1e-9, 0.05), np.arange(-1.0, 1.0 + 1e-9, 0.05)  # grid vertices (m), evenly spaced
X, Y = np.meshgrid(x, y, indexing="ij")
z = 0.05 * np.exp(-((X - 0.5) ** 2) / 0.1) * (1 + 0.3 * np.cos(3 * Y))  # the ground's height at each (m, >= 0)
with tempfile.TemporaryDirectory() as tmp:
    grid = Path(tmp) / "dune.npz"
    np.savez(grid, x=x, y=y, z=z)
    task = pdircol.parse_task({
        "name": "over_a_dune",
        "robot": {"model": "hyq", "feet": ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]},
        "phases": {"contacts": ["1111", "1001", "0110", "1001", "0110", "1111"]},
        "goal": {"x": [0.5, float("inf")], "y": 0.0, "yaw_deg": 0.0, "joints": "free"},
        "limits": {"torque": 120.0, "friction": 0.5},
        "terrain": {"elevation": str(grid)},
    })
plan = pdircol.plan(task, progress=False)
c = plan.report["checks"]
off = [r["foothold_off_surface_m"] for r in plan.report["refinement"]]
print(f"{plan.status}: {plan.report['iterations']} iterations in {len(off)} rounds; landing feet off the true "
      f"surface by {', '.join(f'{1e3 * o:.2f}' for o in off)} mm after each; stance feet within "
      f"{1e3 * c['foot_on_surface_error_max_m']:.2f} mm of it, legs and trunk {1e3 * c['body_clearance_min_m']:.0f} mm "
      "above it")
m = pdircol.track(plan, progress=False)
print(f"MuJoCo: fell {m['fell']}, final base error {100 * m['base_pos_err_final_m']:.1f} cm")
raise SystemExit(0 if plan.ok and not m["fell"] and c["foot_on_surface_error_max_m"] <= 1e-3 else 1)
