"""The constraint families of the NLP, one module each (paper section IV); :func:`paper_constraints` is the
formulation every task gets, in the order of the block-by-block view."""

from __future__ import annotations

from .base import ConstraintSet
from .boundaries import (
    ImpactVelocity,
    ImpulseBound,
    ImpulseFriction,
    LandingGuard,
    LiftoffForce,
    PositionContinuity,
    TouchdownSpeed,
)
from .contact import BodyClearance, FrictionCone, Penetration, StanceDrift, StanceSpeed, SwingHeight
from .dynamics import CollocationDefects
from .goal import FinalEquilibrium
from .limits import MidpointJointVelocity
from .terrain import FootholdRegions
from .timing import PhaseDuration, TotalTime, UniformSteps


def paper_constraints() -> list[ConstraintSet]:
    """Every built-in family (each returns no rows where the task leaves it off)."""
    return [
        CollocationDefects(), PositionContinuity(), ImpactVelocity(), ImpulseBound(), LandingGuard(),
        LiftoffForce(), TouchdownSpeed(), FrictionCone(), Penetration(), StanceDrift(), StanceSpeed(),
        SwingHeight(), TotalTime(), UniformSteps(), PhaseDuration(), FinalEquilibrium(), FootholdRegions(),
        MidpointJointVelocity(), ImpulseFriction(), BodyClearance(),
    ]  # fmt: skip


__all__ = [
    "BodyClearance", "CollocationDefects", "ConstraintSet", "FinalEquilibrium", "FootholdRegions", "FrictionCone",
    "ImpactVelocity", "ImpulseBound", "ImpulseFriction", "LandingGuard", "LiftoffForce", "MidpointJointVelocity",
    "Penetration", "PhaseDuration", "PositionContinuity", "StanceDrift", "StanceSpeed", "SwingHeight", "TotalTime",
    "TouchdownSpeed", "UniformSteps", "paper_constraints",
]  # fmt: skip
