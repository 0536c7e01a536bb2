"""A height map from a grid: HyQ trots across a strip of rubble, four blocks of random heights (2-6 cm) written to an
npz file (each cell is a block at its height), to the ground beyond it. The plan keeps every stance foot on its
surface and is executed in MuJoCo on the same blocks."""

import tempfile
from pathlib import Path

import numpy as np

import pdircol

rng = np.random.default_rng(7)
x, y = np.array([0.5, 0.85]), np.array([-0.9, -0.45, 0.0, 0.45, 0.9])  # cell edges (m)
z = np.round(rng.uniform(0.02, 0.06, (len(x) - 1, len(y) - 1)), 2)  # each cell's height (m); 0 is the ground
with tempfile.TemporaryDirectory() as tmp:
    grid = Path(tmp) / "blocks.npz"
    np.savez(grid, x=x, y=y, z=z)
    task = pdircol.parse_task({
        "name": "onto_blocks",
        "robot": {"model": "hyq", "feet": ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]},
        "phases": {"contacts": ["1111", "1001", "0110", "1001", "0110", "1111"]},
        "goal": {"x": [0.8, float("inf")], "y": 0.0, "yaw_deg": 0.0},
        "limits": {"torque": 120.0, "friction": 0.5},
        "terrain": {"height_map": str(grid)},
    })
plan = pdircol.plan(task, progress=False)
c = plan.report["checks"]
print(f"{plan.status}: {len(task.terrain.boxes)} blocks, {plan.report['iterations']} iterations; stance feet within "
      f"{1e3 * c['foot_on_surface_error_max_m']:.2f} mm of their surfaces")
for f in plan.report["footholds"]:
    where = "ground" if f["surface"] == -1 else f"block at {f['height']:.2f} m"
    print(f"  {f['foot']} from phase {f['first_phase']}: {where}")
m = pdircol.track(plan, progress=False)
print(f"MuJoCo: fell {m['fell']}, final base error {100 * m['base_pos_err_final_m']:.1f} cm")
raise SystemExit(0 if plan.ok and not m["fell"] else 1)
