"""The optimal control problem (paper sections III-IV), composed from small parts.

* :mod:`~pdircol.ocp.layout`: where every decision variable lives (knots, intervals, phase switches);
* :mod:`~pdircol.ocp.evaluation`: the dynamics, feet and impacts at one ``y`` and the Hermite-Simpson chain rule;
* :mod:`~pdircol.ocp.constraints`: one module per constraint family, each a :class:`ConstraintSet` that declares
  its rows, bounds, sparsity and batched values/Jacobian; :mod:`~pdircol.ocp.costs` likewise for the objective;
* :mod:`~pdircol.ocp.bounds`: variable bounds (state box, start, goal pose);
* :mod:`~pdircol.ocp.sparse`: the assembler of the constraint sets into one sparse Jacobian;
* :mod:`~pdircol.ocp.guess`: the default initial guess;
* :mod:`~pdircol.ocp.transcription`: composes them into the NLP IPOPT solves.
"""
