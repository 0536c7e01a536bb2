"""The ctypes binding of IPOPT's C interface (pdircol.solvers.ipopt_c) against the classic HS071 and against cyipopt."""

from pathlib import Path

import numpy as np
import pytest

from pdircol.solvers import ipopt_c

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(not ipopt_c.available(), reason="libipopt of cyipopt-wheels not found")


def test_an_evaluation_error_only_cuts_the_step():
    """cyipopt's ``CyIpoptEvaluationError`` from the objective at IPOPT's first trial point tells IPOPT that the
    evaluation failed (it cuts the step back) and is not re-raised: the solve still reaches the optimum."""
    from cyipopt.exceptions import CyIpoptEvaluationError

    class Fussy(HS071):
        calls = failed = 0

        def objective(self, x):
            Fussy.calls += 1
            if Fussy.calls == 2:
                Fussy.failed += 1
                raise CyIpoptEvaluationError("outside the model")
            return HS071.objective(self, x)

    _, nlp = hs071(Fussy())
    x, info = nlp.solve([1.0, 5.0, 5.0, 1.0])
    assert info["status"] == 0 and Fussy.failed > 0
    np.testing.assert_allclose(x, [1.0, 4.743, 3.8211, 1.3794], atol=1e-3)


class HS071:
    """min x1 x4 (x1 + x2 + x3) + x3  s.t.  x1 x2 x3 x4 >= 25,  sum x_i^2 = 40,  1 <= x <= 5."""

    def __init__(self):
        self.iterates = []
        self.nlp = None

    def objective(self, x):
        return x[0] * x[3] * np.sum(x[:3]) + x[2]

    def gradient(self, x):
        s = np.sum(x[:3])
        return np.array([x[0] * x[3] + x[3] * s, x[0] * x[3], x[0] * x[3] + 1.0, x[0] * s])

    def constraints(self, x):
        return np.array([np.prod(x), x @ x])

    def jacobianstructure(self):
        return np.array([0, 0, 0, 0, 1, 1, 1, 1]), np.array([0, 1, 2, 3, 0, 1, 2, 3])

    def jacobian(self, x):
        return np.concatenate([np.prod(x) / x, 2 * x])

    def intermediate(self, alg_mod, iter_count, *args):
        it = self.nlp.get_current_iterate(scaled=False)
        self.iterates.append(it["x"].copy())
        return True


def hs071(obj=None):
    obj = obj or HS071()
    nlp = ipopt_c.Problem(n=4, m=2, problem_obj=obj, lb=np.ones(4), ub=np.full(4, 5.0), cl=[25.0, 40.0],
                          cu=[2e19, 40.0])  # fmt: skip
    obj.nlp = nlp
    for k, v in {"tol": 1e-10, "print_level": 0, "sb": "yes", "hessian_approximation": "limited-memory"}.items():
        nlp.add_option(k, v)
    return obj, nlp


def test_hs071_solves_to_the_known_optimum():
    obj, nlp = hs071()
    x, info = nlp.solve([1.0, 5.0, 5.0, 1.0])
    assert info["status"] == 0
    np.testing.assert_allclose(info["obj_val"], 17.014017140224176, rtol=1e-6)
    np.testing.assert_allclose(x, [1.0, 4.742999643, 3.821149978, 1.379408293], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(info["g"], [25.0, 40.0], rtol=1e-6)
    assert info["x"] is x and info["mult_g"].shape == (2,) and info["mult_x_L"].shape == (4,)
    # the intermediate callback saw every iterate; the last one is the solution
    assert len(obj.iterates) >= 5
    np.testing.assert_allclose(obj.iterates[-1], x, rtol=1e-12)
    with pytest.raises(RuntimeError):  # only during a solve
        nlp.get_current_iterate()


class HS071Exact(HS071):
    """HS071 with the Hessian of its Lagrangian (lower triangle, row-major)."""

    def hessianstructure(self):
        return np.tril_indices(4)

    def hessian(self, x, lagrange, obj_factor):
        H = obj_factor * np.array([[2 * x[3], 0, 0, 0], [x[3], 0, 0, 0], [x[3], 0, 0, 0],
                                   [2 * x[0] + x[1] + x[2], x[0], x[0], 0]])  # fmt: skip
        P = np.array([[0, 0, 0, 0], [x[2] * x[3], 0, 0, 0], [x[1] * x[3], x[0] * x[3], 0, 0],
                      [x[1] * x[2], x[0] * x[2], x[0] * x[1], 0]])  # fmt: skip
        H = H + lagrange[0] * P + lagrange[1] * 2 * np.eye(4)
        return H[np.tril_indices(4)]


def test_exact_hessian_callback_matches_cyipopt():
    """With a ``hessian`` callback IPOPT runs its exact-Hessian Newton method: HS071 in IPOPT's documented 8
    iterations, every iterate the same as through cyipopt."""
    import cyipopt

    runs = []
    for cls in (ipopt_c.Problem, cyipopt.Problem):
        obj = HS071Exact()
        nlp = cls(n=4, m=2, problem_obj=obj, lb=np.ones(4), ub=np.full(4, 5.0), cl=[25.0, 40.0], cu=[2e19, 40.0])
        obj.nlp = nlp
        for k, v in {"tol": 1e-10, "print_level": 0, "sb": "yes"}.items():
            nlp.add_option(k, v)
        x, info = nlp.solve([1.0, 5.0, 5.0, 1.0])
        assert info["status"] == 0
        np.testing.assert_allclose(x, [1.0, 4.742999643, 3.821149978, 1.379408293], rtol=1e-6, atol=1e-6)
        runs.append(np.array(obj.iterates))
    assert len(runs[0]) == len(runs[1]) <= 10
    np.testing.assert_allclose(runs[0], runs[1], rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="hessian callback"):
        hs071()[1].add_option("hessian_approximation", "exact")


def test_options_dispatch():
    _, nlp = hs071()
    nlp.add_option("max_iter", 3)  # int option
    nlp.add_option("acceptable_tol", 1)  # an int for a Number option is retried as a float
    nlp.add_option(b"mu_strategy", b"adaptive")
    with pytest.raises(TypeError):
        nlp.add_option("no_such_option", 1.0)
    with pytest.raises(TypeError):
        nlp.add_option("max_iter", [3])
    _, info = nlp.solve([1.0, 5.0, 5.0, 1.0])
    assert info["status"] == -1  # Maximum_Iterations_Exceeded


class Boom(Exception):
    pass


@pytest.mark.parametrize("where", ["objective", "gradient", "constraints", "jacobian", "intermediate"])
def test_callback_exception_propagates(where):
    class Failing(HS071):
        calls = 0

    def fail(self, *args):
        Failing.calls += 1
        if Failing.calls >= 2:
            raise Boom(where)
        return getattr(HS071, where)(self, *args)

    setattr(Failing, where, fail)
    _, nlp = hs071(Failing())
    with pytest.raises(Boom, match=where):
        nlp.solve([1.0, 5.0, 5.0, 1.0])
    # the problem stays usable
    Failing.calls = -(10**9)
    x, info = nlp.solve([1.0, 5.0, 5.0, 1.0])
    assert info["status"] == 0


def test_trot_first_iterations_match_cyipopt(monkeypatch):
    """Same library, same algorithm: 5 iterations through either binding give the same numbers."""
    from pdircol.ocp.task import load_task
    from pdircol.planner import build, solver_options
    from pdircol.solvers.ipopt import solve

    task = load_task(ROOT / "tasks" / "trot.toml")
    _, tr = build(task)
    y0 = tr.initial_guess()
    res = {}
    for backend in ("cyipopt", "c"):
        monkeypatch.setenv("PDIRCOL_IPOPT", backend)
        res[backend] = solve(tr, y0=y0, options=solver_options(task, {"max_iter": 5}), progress=False)
    a, b = res["cyipopt"], res["c"]
    assert a.status_code == b.status_code == -1
    assert a.iterations == b.iterations == 5
    np.testing.assert_allclose(b.y, a.y, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(b.objective, a.objective, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(b.constraint_violation, a.constraint_violation, rtol=1e-8)
    assert a.timing["evaluations"] == b.timing["evaluations"]


def test_both_backends_stop_a_zero_cost_solve_at_the_same_feasible_iterate(monkeypatch, jump_plan):
    """The feasible stop (pdircol.solvers.ipopt) reads the iterate through either binding alike."""
    from pdircol.planner import solver_options
    from pdircol.solvers.ipopt import solve

    plan, _ = jump_plan
    tr = plan.transcription
    y0 = tr.initial_guess()
    res = {}
    for backend in ("cyipopt", "c"):
        monkeypatch.setenv("PDIRCOL_IPOPT", backend)
        res[backend] = solve(tr, y0=y0, options=solver_options(plan.task), progress=False)
    a, b = res["cyipopt"], res["c"]
    assert a.termination == b.termination == "feasible" and a.iterations == b.iterations
    np.testing.assert_allclose(b.y, a.y, rtol=1e-8, atol=1e-12)


def test_backend_selection(monkeypatch):
    import cyipopt

    monkeypatch.setenv("PDIRCOL_IPOPT", "cyipopt")
    assert ipopt_c.problem_class() is cyipopt.Problem
    monkeypatch.delenv("PDIRCOL_IPOPT")
    assert ipopt_c.problem_class() is ipopt_c.Problem


def test_option_values_take_ipopts_type_without_its_complaint(capfd):
    """An int for a Number option (as ``--ipopt barrier_tol_factor=100`` parses) goes to IPOPT as a float, a whole
    float for an integer option as an int: IPOPT prints nothing (it printed the option's documentation)."""
    from pdircol.solvers.ipopt import INTEGER_OPTIONS, option_value

    assert option_value("barrier_tol_factor", 100) == 100.0 and isinstance(option_value("barrier_tol_factor", 100),
                                                                          float)  # fmt: skip
    assert option_value("max_iter", 200.0) == 200 and isinstance(option_value("max_iter", 200.0), int)
    assert option_value("mu_strategy", "adaptive") == "adaptive"
    assert {"max_iter", "print_level", "limited_memory_max_history", "mumps_pivot_order"} <= INTEGER_OPTIONS
    assert not {"tol", "mu_max", "barrier_tol_factor", "bound_push"} & INTEGER_OPTIONS
    _, nlp = hs071()
    capfd.readouterr()
    for k, v in {"barrier_tol_factor": 100, "max_iter": 50.0, "mu_max": 1}.items():
        nlp.add_option(k, option_value(k, v))
    _, info = nlp.solve([1.0, 5.0, 5.0, 1.0])
    assert info["status"] == 0
    assert "Tried to set Option" not in capfd.readouterr().out
