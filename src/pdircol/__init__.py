"""pdircol: hybrid direct collocation in the constraint-consistent subspace for legged robots."""

__version__ = "0.1.0"
