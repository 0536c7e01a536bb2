"""Rigid-body model of the robot: the Pinocchio model and its limits, optimizer coordinates, the fast
(:mod:`~pdircol.model.dynamics`) and reference (:mod:`~pdircol.model.projected`) constrained dynamics, the friction
cone, postures and geometry meshes."""
