"""A task written in Python with only robot, contacts, goal and limits: every other option is derived from the
robot (here Unitree Go1) and listed in the plan's report."""

import pdircol

task = pdircol.parse_task({
    "name": "go1_trot_from_python",
    "robot": {"model": "go1", "feet": ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]},
    "phases": {"contacts": ["1111", "1001", "0110", "1001", "0110", "1111"]},
    "goal": {"x": [0.1, float("inf")], "y": 0.0, "yaw_deg": 0.0},
    "limits": {"friction": 0.4},
})
plan = pdircol.plan(task, progress=False)
used = plan.report["limits_used"]
print(f"{plan.status}, accurate: {plan.accurate}")
print("derived from the robot:", {k: used[k] for k in used["derived"]})
for r in plan.rounds:
    print(f"round {r['round']}: {r['knots']} knots, {r['iterations']} iterations, worst error "
          f"{r['max_error_ratio']:.2f} x tolerance")
raise SystemExit(0 if plan.ok else 1)
