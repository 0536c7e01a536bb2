from pathlib import Path

import pytest

from pdircol.model.robot import load_robot

HYQ_FEET = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]


@pytest.fixture(scope="session")
def hyq():
    return load_robot("hyq", HYQ_FEET, torque_limit=120.0)


ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def jump_plan(tmp_path_factory):
    """The shipped forward jump, solved once per test session: ``(Plan, output directory)``."""
    from pdircol.ocp.task import load_task
    from pdircol.planner import plan

    out = tmp_path_factory.mktemp("jump")
    return plan(load_task(ROOT / "tasks" / "jump_forward.toml"), out=out, progress=False), out
