"""Plan the trot and execute it in MuJoCo under the whole-body controller, on a 10 % heavier robot with less
friction than planned for."""

from pathlib import Path

import pdircol

ROOT = Path(__file__).resolve().parents[1]

plan = pdircol.plan(pdircol.load_task(ROOT / "tasks" / "trot.toml"), progress=False)
for label, options in (("nominal", {}), ("mass x1.1, friction 0.7", {"mass_scale": 1.1, "friction": 0.7})):
    m = pdircol.track(plan, progress=False, **options)
    print(f"{label:24s} fell: {m['fell']}, final base error {100 * m['base_pos_err_final_m']:.1f} cm, "
          f"foot slip {1e3 * m['foot_slip_max_m']:.1f} mm")
    if m["fell"]:
        raise SystemExit(1)
