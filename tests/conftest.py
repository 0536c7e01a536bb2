import pytest

from pdircol.robot import load_robot

HYQ_FEET = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]


@pytest.fixture(scope="session")
def hyq():
    return load_robot("hyq", HYQ_FEET, torque_limit=120.0)
