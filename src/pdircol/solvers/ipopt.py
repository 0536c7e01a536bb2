"""IPOPT on a :class:`~pdircol.ocp.transcription.Transcription`, through cyipopt (IPOPT 3.14 + MUMPS).

Exact sparse first derivatives; the Hessian of the Lagrangian is approximated by L-BFGS (Pinocchio has no
second derivatives of the constrained dynamics). Variables are scaled so that all are of order one.

A task without a cost is a feasibility problem (the paper's formulation): every point that meets the bounds and
constraints is a KKT point with zero multipliers (grad f = 0 = J' 0, complementarity 0), so such a solve stops at the
first iterate that meets them within ``constr_viol_tol`` (:attr:`SolveResult.termination` ``"feasible"``) instead of
running on until IPOPT's barrier multipliers have decayed below ``tol``. The trot was feasible (3.7e-10) at its 19th
of 31 iterations, and its violation rose again to 1e-3 in the tail while the dual infeasibility came down.
Measured over 17 shipped and 26 minimal tasks from 3 starts each (``bench/start_sensitivity.py``, all 129 solves
accurate either way): the medians summed 1666 -> 1447 iterations, the worst starts 1898 -> 1647; fewer on 42 of the
43, more on jump_forward_05 (41 -> 42). ``[solver] stop_when_feasible = false`` keeps IPOPT's own test.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .. import interrupts
from ..errors import PdircolError
from ..ocp.transcription import Transcription
from . import ipopt_c

DEFAULT_OPTIONS = {
    "tol": 1e-6,
    "constr_viol_tol": 1e-8,
    "acceptable_tol": 1e-4,
    "acceptable_constr_viol_tol": 1e-7,
    # Per solve (refinement round). Every shipped, minimal and terrain task converges in at most 452 iterations over
    # all its rounds; at 3000 a jump to an unreachable goal (x >= 5 m) took 44 s to report failure, at 1000 15 s.
    "max_iter": 1000,
    "hessian_approximation": "limited-memory",
    # Measured over 5 start perturbations (1e-9) on the trot: median 59 iterations / 2.3 s with these two,
    # 91 / 4.4 s with IPOPT's defaults (history 10, low-rank updates by extra back-solves); the jump is
    # neutral (median 330 vs 292, spread 76-795 either way).
    "limited_memory_max_history": 6,
    "limited_memory_aug_solver": "extended",
    # A floor on the curvature of L-BFGS's initial matrix (sigma I, sigma = s'y / s's, in the scaled variables, all of
    # order one; IPOPT's floor 1e-8): the steps in directions it has not seen yet stay short. Without it the trot's
    # steps grew to norm 100-190 in its 9th-17th iterations, cut back by 5-9 line-search trials each. Measured over
    # 53 shipped and minimal tasks from 3 starts each (bench/start_sensitivity.py; all 159 accurate each way): the
    # medians summed 2902 -> 2493 iterations, the worst starts 3726 -> 2865 (floor 3: 2604 / 3005); jump_forward
    # 39 40 41 -> 34 34 34, trot 30 30 30 (66 from a fourth) -> 31 31 31, jump_turn 94 -> 63, pace 94 -> 42,
    # trot_over_blocks 131 -> 50, a1_jump 117 -> 71; slower: trot_over_beam 54 -> 118, walk_over_rough 48 -> 118,
    # hyq_jump_back 37 -> 84, trot_t3 26 -> 54, a1_trot 29 -> 50.
    "limited_memory_init_val_min": 10.0,
    "mu_strategy": "adaptive",
    # The adaptive barrier never falls back to its monotone mode. There mu stays fixed until the barrier problem is
    # solved, and a zero-cost task's barrier problem is only the centering of a feasible point, which the feasible
    # stop does not need: go1_stairs (a user task) held mu at 10^-4.1 for 130 iterations of full steps, its violation
    # between 1e-3 and 1 (158 iterations; now 26). Stop 30 made it so in refinement rounds only; measured (stop 31,
    # one start each, all accurate either way, with the lift-off's tangential rows in both): the 34 shipped and 26
    # minimal tasks 1534 -> 1335 iterations, the 80 user tasks 3801 -> 3617 (see the README).
    "adaptive_mu_globalization": "never-monotone-mode",
    # The adaptive barrier rose to mu ~ 6 on far-from-feasible starts (the objective is zero) while the duals grew to
    # 1e9 and the steps shrank to 1e-4 for hundreds of iterations (jump_forward_05: 359). Capped at 1, measured over
    # the 24 shipped and 26 minimal tasks (all accurate either way): mean iterations 107.5 -> 99.1 and 67.3 -> 50.2,
    # the minimal set's worst solve 8.7 -> 4.8 s; the trot takes 27 iterations from each of 10 perturbed starts.
    # Caps of 3, 0.3 and 0.1: 91.8 / 61.7, 113.7 / 52.4, 118.7 / 56.2.
    "mu_max": 1.0,
    "linear_solver": "mumps",
    # MUMPS with AMD ordering (its default, 7, picks per matrix): 3-23 % less time per iteration (trot, jump, walk,
    # bound, stairs, box hop; same run, interleaved), and over the 24 shipped and 26 minimal tasks mean iterations
    # 116.4 -> 118.5 and 54.4 -> 53.8, solve time in all 90.9 -> 80.9 s and 47.1 -> 40.9 s (all accurate). Before the
    # impulses' cones it had cost iterations (shipped mean 99.1 -> 117.2).
    "mumps_pivot_order": 0,
    # No MC64 weighted matching in MUMPS's analysis (its default, 7, picks it for our KKT systems): the analysis of
    # the stairs walk's 149-knot system took 0.43 s of its 0.65 s before the first iteration, now 0.04 s (also what
    # a Ctrl-C there waits for). Measured over 128 shipped, minimal and user tasks (one start each, interleaved):
    # solve time in all 518 -> 467 s (shipped 166 -> 129 s, the stairs walk 62 -> 34 s; minimal 44.7 -> 44.5 s,
    # user 307 -> 293 s), mean iterations 78.3 -> 72.9 (fewer on 47, more on 41); 127 of 128 accurate (a user
    # quarter-turn walk of Go1 ended its fourth round 0.048 m/s over the 0.03 m/s tolerance; accurate after a fifth,
    # now allowed: accuracy.DEFAULT_MAX_ROUNDS).
    "mumps_permuting_scaling": 0,
    "print_level": 0,
    "sb": "yes",
}

# IPOPT 3.14's integer options (read off its `print_options_documentation`, doxygen mode, advanced options too);
# every other numeric option is a Number. IPOPT's C interface cannot be asked an option's type, and an `int` given
# for a Number (`--ipopt barrier_tol_factor=100`) made IPOPT print its whole documentation block of that option
# before the value was retried as a number.
INTEGER_OPTIONS = frozenset("""
accept_after_max_steps acceptable_iter adaptive_mu_kkterror_red_iters derivative_test_first_index file_print_level
filter_reset_trigger limited_memory_max_history limited_memory_max_skipping ma27_print_level ma57_block_size
ma57_node_amalgamation ma57_pivot_order ma57_print_level ma57_small_pivot_flag ma77_buffer_lpage ma77_buffer_npage
ma77_file_size ma77_maxstore ma77_nemin ma77_print_level ma86_nemin ma86_print_level ma97_nemin ma97_print_level
max_filter_resets max_iter max_refinement_steps max_resto_iter max_soc max_soft_resto_iters min_refinement_steps
mumps_mem_percent mumps_permuting_scaling mumps_pivot_order mumps_print_level mumps_scaling num_linear_variables
pardiso_iter_coarse_size pardiso_iter_max_levels pardiso_iter_max_row_fill pardiso_max_droptol_corrections
pardiso_max_iter pardiso_max_iterative_refinement_steps pardiso_msglvl print_frequency_iter print_level
quality_function_max_section_steps soc_method watchdog_shortened_iter_trigger watchdog_trial_iter_max
""".split())


def option_value(key: str, value):
    """``value`` in the type IPOPT declares for option ``key``: an integer option's whole number as ``int``, any
    other number as ``float`` (strings unchanged)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
        return value
    if key in INTEGER_OPTIONS and float(value).is_integer():
        return int(value)
    return value if key in INTEGER_OPTIONS else float(value)


STATUS = {
    0: "Solve_Succeeded",
    1: "Solved_To_Acceptable_Level",
    2: "Infeasible_Problem_Detected",
    3: "Search_Direction_Becomes_Too_Small",
    4: "Diverging_Iterates",
    5: "User_Requested_Stop",
    6: "Feasible_Point_Found",
    -1: "Maximum_Iterations_Exceeded",
    -2: "Restoration_Failed",
    -3: "Error_In_Step_Computation",
    -4: "Maximum_CpuTime_Exceeded",
    -5: "Maximum_WallTime_Exceeded",
    -10: "Not_Enough_Degrees_Of_Freedom",
    -11: "Invalid_Problem_Definition",
    -12: "Invalid_Option",
    -13: "Invalid_Number_Detected",
    -100: "Unrecoverable_Exception",
    -101: "NonIpopt_Exception_Thrown",
    -102: "Insufficient_Memory",
    -199: "Internal_Error",
}


@dataclass
class SolveResult:
    y: np.ndarray
    status: str
    status_code: int
    converged: bool
    iterations: int
    objective: float
    solve_time_s: float
    build_time_s: float
    n_variables: int
    n_constraints: int
    constraint_violation: float
    timing: dict = field(default_factory=dict)
    interrupted: int | None = None  # the signal (SIGINT, SIGTERM) that stopped the solve, if one did
    multipliers: dict | None = field(default=None, repr=False)  # IPOPT's at the end: g, x_L, x_U (scaled problem)
    # "tolerance": IPOPT's own convergence test (or its failure); "feasible": a zero-cost problem stopped at its first
    # iterate that meets every bound and constraint within constr_viol_tol, a KKT point with zero multipliers
    termination: str = "tolerance"


# Starting from a previous solution and its multipliers: keep the point and the multipliers where they are (IPOPT's
# warm-start pushes of 1e-3 would move both away from the bounds they are at), but start the inequality rows' slacks
# 1e-4 inside their bounds: at 1e-9 the fraction to the boundary cut IPOPT's first step to 1e-9 and sent it to its
# restoration phase (jump_forward's goal +2 cm: 7 of its 9 iterations). Measured (stop 31) on the 14 flat shipped
# tasks with an x goal, moved by 1 and 2 cm, re-planned from their plans: 330 iterations in all with 1e-9 (at most
# 27, 11 of 28 in <= 10), 187 with 1e-5, 185 with 1e-4 (at most 13, 22 of 28 in <= 10), 235 with 1e-3; the same goal
# still takes 0 on every one.
WARM_START_MULTIPLIER_OPTIONS = {
    "warm_start_init_point": "yes", "warm_start_bound_push": 1e-9, "warm_start_bound_frac": 1e-9,
    "warm_start_slack_bound_push": 1e-4, "warm_start_slack_bound_frac": 1e-4, "warm_start_mult_bound_push": 1e-9,
}  # fmt: skip


class Interrupts:
    """While active, SIGINT and SIGTERM only set :attr:`signal`; the solve's intermediate callback turns that into
    IPOPT's user stop at the next iteration. (A ``KeyboardInterrupt`` raised inside IPOPT's ctypes callback is
    printed and dropped by ctypes: IPOPT would go on and the run would end as if nothing had happened.)"""

    def __init__(self):
        self.signal = None
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handle)
        if interrupts.pending is not None:  # a Ctrl-C before this solve whose KeyboardInterrupt was lost: stop at once
            self.signal = interrupts.pending
        return self

    def _handle(self, signum, frame):
        self.signal = signum

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}
        return False


class _Problem:
    """cyipopt callbacks in scaled variables ``z = y / scale``."""

    def __init__(self, tr: Transcription, y0: np.ndarray, progress, interrupts: Interrupts | None = None,
                 feasible_tol: float | None = None):
        self.tr = tr
        self.interrupts = interrupts
        self.progress = progress
        n = tr.n
        scale = np.ones(n)
        lay = tr.layout
        W = scale[: lay.n_knots * lay.nw].reshape(lay.n_knots, lay.nw)
        W[:, lay.nx :] = np.maximum(tr.robot.tau_limit, 1.0) * 0.5
        scale[lay.dt_slice] = tr.task.dt[1]
        self.scale = scale
        st = tr.constraint_structure()  # static: only the values change between evaluations
        self.rows, self.cols, self.names = st.rows, st.cols, st.names
        self.col_scale = scale[self.cols]
        self.m = st.m
        self.cl, self.cu = st.lo, st.hi
        self._jac = np.empty(st.nnz)
        self.n_evals = {"f": 0, "g": 0, "jac": 0, "grad": 0}
        self.eval_time = 0.0
        self.best = (np.inf, np.inf, y0.copy())  # (violation, objective, y)
        self.iterations = 0
        self.last_y = y0.copy()
        self.structure = st
        self.feasible_tol = None if tr.cost_terms else feasible_tol
        self.feasible = None  # (y, g) where a zero-cost solve stopped at a feasible iterate (:func:`solve`)

    def objective(self, z):
        t = time.perf_counter()
        self.n_evals["f"] += 1
        J = self.tr.objective(z * self.scale, False)
        self.eval_time += time.perf_counter() - t
        return J

    def gradient(self, z):
        t = time.perf_counter()
        self.n_evals["grad"] += 1
        _, g = self.tr.objective(z * self.scale, True)
        self.eval_time += time.perf_counter() - t
        return g * self.scale

    def constraints(self, z):
        t = time.perf_counter()
        self.n_evals["g"] += 1
        g = self.tr.constraint_values(z * self.scale)
        self.eval_time += time.perf_counter() - t
        return g

    def jacobianstructure(self):
        return self.rows, self.cols

    def jacobian(self, z):
        """Nonzeros in the order of :meth:`jacobianstructure`, in an internal buffer overwritten by the next call
        (cyipopt copies it). At the ``z`` of the last :meth:`constraints` call only derivatives are added."""
        t = time.perf_counter()
        self.n_evals["jac"] += 1
        np.multiply(self.tr.constraint_jacobian(z * self.scale), self.col_scale, out=self._jac)
        self.eval_time += time.perf_counter() - t
        return self._jac

    def intermediate(self, alg_mod, iter_count, obj_value, inf_pr, inf_du, barrier, d_norm, regularization_size,
                     alpha_du, alpha_pr, ls_trials):  # fmt: skip
        self.iterations = iter_count
        if self.interrupts is not None and self.interrupts.signal is not None:
            return False  # IPOPT stops with User_Requested_Stop; the best iterate is kept
        try:
            it = self.problem.get_current_iterate(scaled=False)
            if it is not None and alg_mod == 0:
                y = np.asarray(it["x"]) * self.scale
                self.last_y = y
                key = (max(inf_pr, 1e-9), obj_value)
                if key < self.best[:2]:
                    self.best = (key[0], key[1], y.copy())
                if self.feasible_tol is not None:
                    self.feasible = kkt_point_of_zero_cost(self.tr, y, self.feasible_tol, np.asarray(it["g"]))
                if self.feasible is not None:
                    self._print_progress(iter_count, obj_value, inf_pr, inf_du, barrier, alpha_pr, alg_mod)
                    return False  # a KKT point with zero multipliers: solve() reports it as solved
        except Exception:  # older cyipopt: no iterate access; the final x is still returned
            pass
        self._print_progress(iter_count, obj_value, inf_pr, inf_du, barrier, alpha_pr, alg_mod)
        return True

    def _print_progress(self, iter_count, obj_value, inf_pr, inf_du, barrier, alpha_pr, alg_mod):
        if self.progress:
            if iter_count % 20 == 0:
                print(f"{'iter':>5} {'objective':>12} {'inf_pr':>9} {'inf_du':>9} {'lg(mu)':>6} {'alpha':>8}",
                      file=sys.stderr)  # fmt: skip
            lgmu = np.log10(barrier) if barrier > 0 else -np.inf  # IPOPT's barrier parameter (not friction)
            print(f"{iter_count:5d} {obj_value:12.5e} {inf_pr:9.2e} {inf_du:9.2e} {lgmu:6.1f} {alpha_pr:8.2e}"
                  f"{' r' if alg_mod else ''}", file=sys.stderr, flush=True)  # fmt: skip


def kkt_point_of_zero_cost(tr: Transcription, y: np.ndarray, tol: float, g: np.ndarray | None = None):
    """``(y', g(y'))`` (:func:`feasible_point`) when the task has no cost: a KKT point with zero multipliers. None
    otherwise. The test of the solve's feasible stop."""
    return None if tr.cost_terms else feasible_point(tr, y, tol, g)


def feasible_point(tr: Transcription, y: np.ndarray, tol: float, g: np.ndarray | None = None):
    """``(y', g(y'))`` with ``y'`` = ``y`` clipped onto the variable bounds (IPOPT relaxes them by
    ``bound_relax_factor``) when ``y'`` meets every constraint within ``tol``; None otherwise. ``g``: the constraint
    values at ``y`` if known (then evaluated again only if the clipping moved ``y``)."""
    st = tr.constraint_structure()
    if g is not None and st.violation(g) > tol:
        return None
    yc = np.clip(y, tr.lb, tr.ub)
    if g is None or not np.array_equal(yc, y):
        g = tr.constraint_values(yc)
    return (yc, g) if st.violation(g) <= tol else None


def solve(tr: Transcription, y0: np.ndarray | None = None, options: dict | None = None, progress: bool = True,
          build_start: float | None = None, multipliers: dict | None = None) -> SolveResult:  # fmt: skip
    """Solve the NLP from ``y0`` (default: the transcription's initial guess); with ``multipliers`` (a previous
    :attr:`SolveResult.multipliers` of an NLP of the same size) IPOPT starts from them too
    (``warm_start_init_point``)."""
    t_build = time.perf_counter() if build_start is None else build_start
    y0 = tr.initial_guess() if y0 is None else np.clip(y0, tr.lb, tr.ub)
    interrupts = Interrupts()
    opts = dict(DEFAULT_OPTIONS)
    opts.update(options or {})
    stop = tr.task.solver.get("stop_when_feasible", True)
    cb = _Problem(tr, y0, progress, interrupts, feasible_tol=float(opts["constr_viol_tol"]) if stop else None)
    # ipopt_c.Problem (memcpy copies of the callback results) unless PDIRCOL_IPOPT=cyipopt or no libipopt
    nlp = ipopt_c.problem_class()(n=tr.n, m=cb.m, problem_obj=cb, lb=tr.lb / cb.scale, ub=tr.ub / cb.scale,
                          cl=cb.cl, cu=cb.cu)  # fmt: skip
    cb.problem = nlp
    for k, v in opts.items():
        try:
            nlp.add_option(k, option_value(k, v))
        except (TypeError, ValueError) as exc:
            raise PdircolError(f"IPOPT option {k}={v!r}: rejected ({str(exc).splitlines()[0]}); give a known IPOPT "
                               "option with a value of its type and range (--ipopt, [solver] ipopt)") from None
    build_time = time.perf_counter() - t_build
    t0 = time.perf_counter()
    start = {}
    if multipliers is not None and len(multipliers["g"]) == cb.m and len(multipliers["x_L"]) == tr.n:
        for k, v in WARM_START_MULTIPLIER_OPTIONS.items():
            if k not in (options or {}):  # the caller's own warm-start options win
                nlp.add_option(k, v)
        start = {"lagrange": multipliers["g"], "zl": multipliers["x_L"], "zu": multipliers["x_U"]}
    with interrupts:
        z, info = nlp.solve(y0 / cb.scale, **start)
    solve_time = time.perf_counter() - t0
    y = np.asarray(z) * cb.scale
    code = int(info["status"])
    mult = {k: np.array(info[f"mult_{k}"], dtype=float) for k in ("g", "x_L", "x_U")}
    termination = "tolerance"
    if cb.feasible is not None and interrupts.signal is None:  # stopped at a KKT point of the zero-cost problem
        (y, info["g"]), code, termination = cb.feasible, 0, "feasible"
        mult = {k: np.zeros_like(v) for k, v in mult.items()}
    status = STATUS.get(code, str(code))
    if code == -12 and interrupts.signal is None:  # set without complaint, refused when IPOPT starts
        given = ", ".join(f"{k}={v!r}" for k, v in (options or {}).items()
                          if DEFAULT_OPTIONS.get(k) != v and k != "max_wall_time")  # (the planner's own)
        raise PdircolError(f"IPOPT options: IPOPT refused them when it started (Invalid_Option; of the options given: "
                           f"{given or 'none'}), e.g. a linear_solver this build lacks (it has mumps); change or "
                           "remove it (--ipopt, [solver] ipopt)")  # fmt: skip
    st = tr.constraint_structure()
    viol = st.violation(info["g"])
    converged = code in (0, 1)
    if not converged and np.isfinite(cb.best[0]) and cb.best[0] < viol:
        y = cb.best[2]  # the most feasible iterate: its own violation is the one to report
        viol = st.violation(tr.constraint_values(y))
    return SolveResult(
        y=y, status=status, status_code=code, converged=converged, iterations=cb.iterations,
        objective=float(info["obj_val"]), solve_time_s=solve_time, build_time_s=build_time,
        n_variables=tr.n, n_constraints=cb.m, constraint_violation=viol,
        timing={"evaluation_s": cb.eval_time, "evaluations": dict(cb.n_evals)}, interrupted=interrupts.signal,
        multipliers=mult, termination=termination,
    )  # fmt: skip
