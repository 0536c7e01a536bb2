"""Terrain from Python: HyQ trots onto a 5 cm platform; the plan is checked against the true terrain and executed in
MuJoCo on the same terrain."""

import pdircol

task = pdircol.parse_task({
    "name": "onto_a_platform",
    "robot": {"model": "hyq", "feet": ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]},
    "phases": {"contacts": ["1111", "1001", "0110", "1001", "0110", "1111"]},
    "goal": {"x": [0.6, float("inf")], "y": 0.0, "yaw_deg": 0.0},
    "limits": {"torque": 120.0, "friction": 0.4},
    "terrain": {"boxes": [{"x": [0.5, 3.0], "y": [-1.0, 1.0], "height": 0.05}]},
})
plan = pdircol.plan(task, progress=False)
c = plan.report["checks"]
print(f"{plan.status}: {plan.report['iterations']} iterations; stance feet within "
      f"{1e3 * c['foot_on_surface_error_max_m']:.2f} mm of their surfaces, deepest "
      f"{1e3 * c['penetration_max_dense']:.2f} mm into the terrain, lowest foot in the air "
      f"{1e3 * c['swing_clearance_min_m']:.2f} mm above it")
for f in plan.report["footholds"]:
    where = "ground" if f["surface"] == -1 else f"box {f['surface']} at {f['height']:.2f} m"
    print(f"  {f['foot']} from phase {f['first_phase']}: {where}")
m = pdircol.track(plan, progress=False)
print(f"MuJoCo: fell {m['fell']}, final base error {100 * m['base_pos_err_final_m']:.1f} cm")
raise SystemExit(0 if plan.ok and not m["fell"] and c["penetration_max_dense"] <= 2e-4 else 1)
