"""A minimal ctypes binding of IPOPT's C interface (``IpStdCInterface.h``, IPOPT 3.14), a drop-in for the part of
``cyipopt.Problem`` that :mod:`pdircol.solvers.ipopt` uses.

Why: cyipopt copies every callback result into IPOPT's buffers with an element-by-element Python loop, which for
the ~10^5 Jacobian nonzeros of our NLPs costs as much as computing the Jacobian. Here every copy is one numpy
assignment (a memcpy) into a view of IPOPT's buffer.

It uses the very ``libipopt`` that cyipopt loads (the one cyipopt-wheels ships in ``cyipopt_wheels.libs``), so the
algorithm and its numbers are the same as through cyipopt. Without a ``hessian`` callback the Hessian of the
Lagrangian is approximated by IPOPT (``hessian_approximation=limited-memory``, set by default as cyipopt does).

:func:`problem_class` chooses the backend: this binding when the library is found, else ``cyipopt.Problem``;
the environment variable ``PDIRCOL_IPOPT=cyipopt`` forces cyipopt, ``PDIRCOL_IPOPT_LIB=PATH`` names the library.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.util
import itertools
import numbers
import os
import re
import sys
import weakref
from ctypes import CFUNCTYPE, POINTER, byref, c_bool, c_char_p, c_double, c_int, c_void_p
from pathlib import Path

import numpy as np

# cyipopt itself is imported only when it is used (PDIRCOL_IPOPT=cyipopt, no libipopt found): its package imports
# scipy.optimize when scipy is installed, 0.45 s of every CLI start (and a Ctrl-C in that import waited for it).
__all__ = ["Problem", "available", "find_library", "problem_class"]


def _evaluation_error(e: BaseException) -> bool:
    """Whether ``e`` is cyipopt's ``CyIpoptEvaluationError`` (only code that imported cyipopt can raise one)."""
    mod = sys.modules.get("cyipopt.exceptions")
    return mod is not None and isinstance(e, getattr(mod, "CyIpoptEvaluationError", ()))

INF = 1e19

# IpTypes.h / IpStdCInterface.h (3.14): ipindex = int (IPOPT built without IPOPT_INT64), ipnumber = double,
# and every Bool of the C interface is C99 ``bool`` since 3.14.0 (``typedef bool Bool``), i.e. ctypes.c_bool.
_ipindex = c_int
_ipnumber = c_double
_pnum = POINTER(_ipnumber)
_pidx = POINTER(_ipindex)

_EVAL_F = CFUNCTYPE(c_bool, _ipindex, _pnum, c_bool, _pnum, c_void_p)
_EVAL_GRAD_F = CFUNCTYPE(c_bool, _ipindex, _pnum, c_bool, _pnum, c_void_p)
_EVAL_G = CFUNCTYPE(c_bool, _ipindex, _pnum, c_bool, _ipindex, _pnum, c_void_p)
_EVAL_JAC_G = CFUNCTYPE(c_bool, _ipindex, _pnum, c_bool, _ipindex, _ipindex, _pidx, _pidx, _pnum, c_void_p)
_EVAL_H = CFUNCTYPE(c_bool, _ipindex, _pnum, c_bool, _ipnumber, _ipindex, _pnum, c_bool, _ipindex, _pidx, _pidx,
                    _pnum, c_void_p)  # fmt: skip
_INTERMEDIATE = CFUNCTYPE(c_bool, _ipindex, _ipindex, *([_ipnumber] * 8), _ipindex, c_void_p)

STATUS_MESSAGES = {
    0: b"Algorithm terminated successfully at a locally optimal point, satisfying the convergence tolerances "
    b"(can be specified by options).",
    1: b'Algorithm stopped at a point that was converged, not to "desired" tolerances, but to "acceptable" '
    b"tolerances (see the acceptable-... options).",
    2: b"Algorithm converged to a point of local infeasibility. Problem may be infeasible.",
    3: b"Algorithm proceeds with very little progress.",
    4: b"It seems that the iterates diverge.",
    5: b"The user call-back function intermediate_callback (see Section 3.3.4 in the documentation) returned "
    b"false, i.e., the user code requested a premature termination of the optimization.",
    6: b"Feasible point for square problem found.",
    -1: b"Maximum number of iterations exceeded (can be specified by an option).",
    -2: b"Restoration phase failed, algorithm doesn't know how to proceed.",
    -3: b"An unrecoverable error occurred while Ipopt tried to compute the search direction.",
    -4: b"Maximum CPU time exceeded.",
    -5: b"Maximum wallclock time exceeded.",
    -10: b"Problem has too few degrees of freedom.",
    -11: b"Invalid problem definition.",
    -12: b"Invalid option encountered.",
    -13: b"Algorithm received an invalid number (such as NaN or Inf) from the NLP; see also option "
    b"check_derivatives_for_naninf.",
    -100: b"Some uncaught Ipopt exception encountered.",
    -101: b"Unknown Exception caught in Ipopt.",
    -102: b"Not enough memory.",
    -199: b"An unknown internal error occurred.",
}


def find_library() -> str | None:
    """Path of the ``libipopt`` shared library that cyipopt uses, or None.

    ``$PDIRCOL_IPOPT_LIB`` if set; else the one cyipopt-wheels ships next to the ``cyipopt`` package
    (``site-packages/cyipopt_wheels.libs/libipopt-<hash>.so.3.14.x``); else (Linux) the ``libipopt`` that
    cyipopt's extension module has already mapped into this process (a cyipopt built against a system IPOPT)."""
    env = os.environ.get("PDIRCOL_IPOPT_LIB")
    if env:
        return env
    spec = importlib.util.find_spec("cyipopt")  # where the package is, without importing it
    if spec is None or spec.origin is None:
        return None
    libs = Path(spec.origin).resolve().parent.parent / "cyipopt_wheels.libs"
    hits = sorted(libs.glob("libipopt*.so*"))
    if hits:
        _preload(sorted(libs.glob("*.so*")))
        return str(hits[-1])
    import cyipopt  # noqa: F401 - a cyipopt built against a system IPOPT: its extension module maps libipopt

    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return None
    for line in maps.splitlines():
        path = line.split(maxsplit=5)[-1] if line.count(" ") >= 5 else ""
        if re.search(r"/libipopt[^/]*\.so", path):
            return path
    return None


def _preload(paths: list[Path]) -> None:
    """dlopen the shared libraries that cyipopt-wheels bundles (MUMPS, OpenBLAS, gfortran, quadmath) globally, each
    after those it needs (auditwheel gives them no RPATH: libipopt alone does not load): the ones that fail to load
    are retried until a pass loads none."""
    todo = list(paths)
    while todo:
        left = []
        for p in todo:
            try:
                ctypes.CDLL(str(p), mode=ctypes.RTLD_GLOBAL)
            except OSError:
                left.append(p)
        if len(left) == len(todo):
            return  # _library() then reports the failure (None)
        todo = left


@functools.cache
def _library() -> ctypes.CDLL | None:
    path = find_library()
    if path is None:
        return None
    try:
        try:
            lib = ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
        except OSError:  # e.g. $PDIRCOL_IPOPT_LIB naming a bundled libipopt: cyipopt's import loads what it needs
            import cyipopt  # noqa: F401

            lib = ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
        f = lib.CreateIpoptProblem
        f.restype = c_void_p
        f.argtypes = [_ipindex, _pnum, _pnum, _ipindex, _pnum, _pnum, _ipindex, _ipindex, _ipindex,
                      _EVAL_F, _EVAL_G, _EVAL_GRAD_F, _EVAL_JAC_G, _EVAL_H]  # fmt: skip
        lib.FreeIpoptProblem.restype = None
        lib.FreeIpoptProblem.argtypes = [c_void_p]
        lib.AddIpoptStrOption.restype = c_bool
        lib.AddIpoptStrOption.argtypes = [c_void_p, c_char_p, c_char_p]
        lib.AddIpoptNumOption.restype = c_bool
        lib.AddIpoptNumOption.argtypes = [c_void_p, c_char_p, _ipnumber]
        lib.AddIpoptIntOption.restype = c_bool
        lib.AddIpoptIntOption.argtypes = [c_void_p, c_char_p, _ipindex]
        lib.SetIntermediateCallback.restype = c_bool
        lib.SetIntermediateCallback.argtypes = [c_void_p, _INTERMEDIATE]
        lib.IpoptSolve.restype = c_int  # enum ApplicationReturnStatus
        lib.IpoptSolve.argtypes = [c_void_p, _pnum, _pnum, _pnum, _pnum, _pnum, _pnum, c_void_p]
        lib.GetIpoptCurrentIterate.restype = c_bool
        lib.GetIpoptCurrentIterate.argtypes = [c_void_p, c_bool, _ipindex, _pnum, _pnum, _pnum, _ipindex, _pnum,
                                               _pnum]  # fmt: skip
        lib.GetIpoptCurrentViolations.restype = c_bool
        lib.GetIpoptCurrentViolations.argtypes = [c_void_p, c_bool, _ipindex, _pnum, _pnum, _pnum, _pnum, _pnum,
                                                  _ipindex, _pnum, _pnum]  # fmt: skip
    except (OSError, AttributeError):  # not loadable, or not IPOPT >= 3.14's C interface
        return None
    return lib


def available() -> bool:
    """Whether the IPOPT library was found and loads."""
    return _library() is not None


def problem_class():
    """The ``Problem`` class to use: this binding, or ``cyipopt.Problem`` if ``$PDIRCOL_IPOPT`` is ``cyipopt`` or
    the library is not found."""
    if os.environ.get("PDIRCOL_IPOPT", "").strip().lower() == "cyipopt" or not available():
        import cyipopt

        return cyipopt.Problem
    return Problem


# ---------------------------------------------------------------------------------------------------------------
# Callbacks. One C function pointer of each kind for the whole process; ``user_data`` is the key of the solving
# Problem in ``_SOLVING`` (no reference cycle between a Problem and its callbacks, nothing freed while IPOPT holds it).

_SOLVING: dict[int, Problem] = {}
_KEYS = itertools.count(1)


def _view(ptr, k: int) -> np.ndarray:
    """IPOPT's buffer of ``k`` numbers as a writable numpy array (no copy)."""
    return np.ctypeslib.as_array(ptr, shape=(k,))


def _put(ptr, k: int, values, what: str) -> None:
    if k == 0:
        return
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size != k:
        raise ValueError(f"{what} returned {v.size} values, IPOPT expects {k}")
    _view(ptr, k)[:] = v


def _guarded(fn):
    """Run ``fn(problem, *args)`` for the Problem being solved; an exception is kept (and re-raised by
    :meth:`Problem.solve`) and IPOPT is told the evaluation failed. ``CyIpoptEvaluationError`` only reports the
    failure to IPOPT (which then cuts the step), as in cyipopt."""

    def cb(*args):
        p = _SOLVING.get(args[-1])
        if p is None or p._exception is not None:
            return False
        try:
            return bool(fn(p, *args[:-1]))
        except BaseException as e:  # noqa: B036 - KeyboardInterrupt too: stop IPOPT cleanly, re-raise after
            if not _evaluation_error(e):
                p._exception = e
            return False

    return cb


def _eval_f(p, n, x, new_x, obj_value):
    obj_value[0] = float(p._objective(_view(x, n).copy()))
    return True


def _eval_grad_f(p, n, x, new_x, grad_f):
    _put(grad_f, n, p._gradient(_view(x, n).copy()), "gradient")
    return True


def _eval_g(p, n, x, new_x, m, g):
    if m > 0:
        _put(g, m, p._constraints(_view(x, n).copy()), "constraints")
    return True


def _eval_jac_g(p, n, x, new_x, m, nele_jac, iRow, jCol, values):
    if nele_jac == 0:
        return True
    if not values:  # structure query
        rows, cols = p._structure()
        if rows.size != nele_jac or cols.size != nele_jac:
            raise ValueError(f"jacobianstructure returned {rows.size} rows, {cols.size} columns, IPOPT expects "
                             f"{nele_jac}")  # fmt: skip
        if rows.size and (rows.min() < 0 or rows.max() >= m or cols.min() < 0 or cols.max() >= n):
            raise ValueError("jacobianstructure: index out of range")
        np.ctypeslib.as_array(iRow, shape=(nele_jac,))[:] = rows
        np.ctypeslib.as_array(jCol, shape=(nele_jac,))[:] = cols
        return True
    _put(values, nele_jac, p._jacobian(_view(x, n).copy()), "jacobian")
    return True


def _eval_h(p, n, x, new_x, obj_factor, m, lam, new_lambda, nele_hess, iRow, jCol, values):
    if p._hessian is None or nele_hess == 0:
        return p._hessian is not None
    if not values:  # structure query: the lower triangle
        rows, cols = p._hessian_structure
        np.ctypeslib.as_array(iRow, shape=(nele_hess,))[:] = rows
        np.ctypeslib.as_array(jCol, shape=(nele_hess,))[:] = cols
        return True
    mult = _view(lam, m).copy() if m > 0 else np.zeros(0)
    _put(values, nele_hess, p._hessian(_view(x, n).copy(), mult, float(obj_factor)), "hessian")
    return True


def _intermediate(p, alg_mod, iter_count, obj_value, inf_pr, inf_du, barrier, d_norm, regularization_size, alpha_du,
                  alpha_pr, ls_trials):  # fmt: skip
    if p._intermediate is None:
        return True
    r = p._intermediate(alg_mod, iter_count, obj_value, inf_pr, inf_du, barrier, d_norm, regularization_size,
                        alpha_du, alpha_pr, ls_trials)  # fmt: skip
    return True if r is None else r


_CB_F = _EVAL_F(_guarded(_eval_f))
_CB_GRAD_F = _EVAL_GRAD_F(_guarded(_eval_grad_f))
_CB_G = _EVAL_G(_guarded(_eval_g))
_CB_JAC_G = _EVAL_JAC_G(_guarded(_eval_jac_g))
_CB_H = _EVAL_H(_guarded(_eval_h))
_CB_INTERMEDIATE = _INTERMEDIATE(_guarded(_intermediate))


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_pnum)


class Problem:
    """``cyipopt.Problem``: ``problem_obj`` has ``objective(x)``, ``gradient(x)``, ``constraints(x)``,
    ``jacobian(x)`` (nonzero values), ``jacobianstructure()`` (rows, cols; dense if absent), optionally
    ``hessian(x, lagrange, obj_factor)`` with ``hessianstructure()`` (the lower triangle's rows, cols) and
    ``intermediate(alg_mod, iter_count, obj_value, inf_pr, inf_du, barrier, d_norm, regularization_size, alpha_du,
    alpha_pr, ls_trials)`` (return False to stop)."""

    def __init__(self, n, m, problem_obj=None, lb=None, ub=None, cl=None, cu=None):
        lib = _library()
        if lib is None:
            raise RuntimeError("IPOPT shared library not found (see pdircol.solvers.ipopt_c.find_library)")
        self._lib = lib
        n, m = int(n), int(m)
        if n <= 0 or m < 0:
            raise ValueError("n must be positive and m non-negative")
        obj = self if problem_obj is None else problem_obj
        self._objective = getattr(obj, "objective", None)
        self._gradient = getattr(obj, "gradient", None)
        self._constraints = getattr(obj, "constraints", None)
        self._jacobian = getattr(obj, "jacobian", None)
        self._intermediate = getattr(obj, "intermediate", None)
        self._hessian = getattr(obj, "hessian", None)
        if self._objective is None or self._gradient is None:
            raise ValueError('Both the "objective" and "gradient" callbacks must be defined.')
        if m > 0 and (self._constraints is None or self._jacobian is None):
            raise ValueError('Both the "constraints" and "jacobian" callbacks must be defined.')
        js = getattr(obj, "jacobianstructure", None)
        if js is not None:
            rows, cols = js()
            rows = np.ascontiguousarray(rows, dtype=np.int32).reshape(-1)
            cols = np.ascontiguousarray(cols, dtype=np.int32).reshape(-1)
        else:
            rows, cols = (a.astype(np.int32).reshape(-1) for a in np.unravel_index(np.arange(m * n), (m, n)))
        self._rows, self._cols = rows, cols
        self.n, self.m = n, m
        self._hessian_structure = (np.zeros(0, np.int32),) * 2
        if self._hessian is not None:
            hr, hc = obj.hessianstructure()
            hr = np.ascontiguousarray(hr, dtype=np.int32).reshape(-1)
            hc = np.ascontiguousarray(hc, dtype=np.int32).reshape(-1)
            if hr.size != hc.size or (hr.size and (hr.min() < 0 or hr.max() >= n or np.any(hc > hr) or hc.min() < 0)):
                raise ValueError("hessianstructure: rows and columns of the lower triangle, in range")
            self._hessian_structure = (hr, hc)

        def bounds(lo, hi, k, what):
            lo = np.full(k, -INF) if lo is None else np.array(lo, dtype=np.float64).reshape(-1)
            hi = np.full(k, INF) if hi is None else np.array(hi, dtype=np.float64).reshape(-1)
            if lo.size != k or hi.size != k:
                raise ValueError(f"{what} bounds must have length {k}")
            return lo, hi

        lb, ub = bounds(lb, ub, n, "variable")
        if m > 0 and cl is None and cu is None:
            raise ValueError("Neither cl nor cu defined. At least one should be defined.")
        cl, cu = bounds(cl, cu, m, "constraint")
        handle = lib.CreateIpoptProblem(n, _ptr(lb), _ptr(ub), m, _ptr(cl), _ptr(cu), int(rows.size),
                                        int(self._hessian_structure[0].size), 0,
                                        _CB_F, _CB_G, _CB_GRAD_F, _CB_JAC_G, _CB_H)  # fmt: skip
        if not handle:
            raise RuntimeError("Failed to create NLP problem. Make sure inputs are okay!")
        self._nlp = c_void_p(handle)
        self._finalizer = weakref.finalize(self, lib.FreeIpoptProblem, self._nlp)
        lib.SetIntermediateCallback(self._nlp, _CB_INTERMEDIATE)
        self._exception: BaseException | None = None
        self._in_solve = False  # IPOPT <= 3.14.11 crashes in GetIpoptCurrentIterate outside IpoptSolve
        if self._hessian is None:
            self.add_option("hessian_approximation", "limited-memory")

    def _structure(self):
        return self._rows, self._cols

    def close(self):
        """Free IPOPT's problem (also done when the object is garbage collected)."""
        self._finalizer()

    def add_option(self, keyword, val):
        """Set an IPOPT option: a ``str`` value for string options, an ``int`` for integer options (retried as
        a number if IPOPT declares the option a Number), a ``float`` for numbers."""
        key = keyword.encode() if isinstance(keyword, str) else bytes(keyword)
        if key == b"hessian_approximation" and self._hessian is None and val not in ("limited-memory",
                                                                                     b"limited-memory"):
            raise ValueError("hessian_approximation=exact needs a hessian callback")
        lib = self._lib
        if isinstance(val, str | bytes):
            ok = lib.AddIpoptStrOption(self._nlp, key, val.encode() if isinstance(val, str) else val)
        elif isinstance(val, bool | np.bool_):
            raise TypeError("Invalid option type")
        elif isinstance(val, numbers.Integral):
            ok = lib.AddIpoptIntOption(self._nlp, key, int(val)) or lib.AddIpoptNumOption(self._nlp, key, float(val))
        elif isinstance(val, numbers.Real):
            ok = lib.AddIpoptNumOption(self._nlp, key, float(val))
        else:
            raise TypeError("Invalid option type")
        if not ok:
            raise TypeError(f"Error while assigning an option: {keyword}={val!r}")

    def solve(self, x, lagrange=(), zl=(), zu=()):
        """Solve from ``x``: ``(x, info)`` with info keys ``x, g, obj_val, mult_g, mult_x_L, mult_x_U, status,
        status_msg`` as cyipopt. An exception raised in a callback is re-raised here."""
        n, m = self.n, self.m
        xs = np.array(x, dtype=np.float64).reshape(-1)
        if xs.size != n:
            raise ValueError("Wrong length of x0.")

        def start(v, k, what):
            v = np.array(v, dtype=np.float64).reshape(-1)
            if v.size == 0:
                return np.zeros(k)
            if v.size != k:
                raise ValueError(f"Wrong length of {what}.")
            return v

        mult_g, mult_x_L, mult_x_U = start(lagrange, m, "lagrange"), start(zl, n, "zl"), start(zu, n, "zu")
        g = np.zeros(m)
        obj_val = c_double(0.0)
        key = next(_KEYS)
        _SOLVING[key] = self
        self._exception = None
        self._in_solve = True
        try:
            status = self._lib.IpoptSolve(self._nlp, _ptr(xs), _ptr(g), byref(obj_val), _ptr(mult_g),
                                          _ptr(mult_x_L), _ptr(mult_x_U), c_void_p(key))  # fmt: skip
        finally:
            self._in_solve = False
            del _SOLVING[key]
        if self._exception is not None:
            e, self._exception = self._exception, None
            raise e
        info = {"x": xs, "g": g, "obj_val": obj_val.value, "mult_g": mult_g, "mult_x_L": mult_x_L,
                "mult_x_U": mult_x_U, "status": int(status),
                "status_msg": STATUS_MESSAGES.get(int(status), b"Unknown status")}  # fmt: skip
        return xs, info

    def get_current_iterate(self, scaled=False) -> dict | None:
        """The current iterate ``{"x", "mult_x_L", "mult_x_U", "g", "mult_g"}``, from inside ``intermediate``
        (None elsewhere during the solve)."""
        if not self._in_solve:
            raise RuntimeError("get_current_iterate can only be called during a call to solve, e.g. in an "
                               "intermediate callback.")  # fmt: skip
        n, m = self.n, self.m
        x, zl, zu, g, lam = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(m), np.zeros(m)
        if not self._lib.GetIpoptCurrentIterate(self._nlp, bool(scaled), n, _ptr(x), _ptr(zl), _ptr(zu), m,
                                                _ptr(g), _ptr(lam)):  # fmt: skip
            return None
        return {"x": x, "mult_x_L": zl, "mult_x_U": zu, "g": g, "mult_g": lam}

    def get_current_violations(self, scaled=False) -> dict | None:
        """The current violations as cyipopt's ``get_current_violations``, from inside ``intermediate``."""
        if not self._in_solve:
            raise RuntimeError("get_current_violations can only be called during a call to solve, e.g. in an "
                               "intermediate callback.")  # fmt: skip
        n, m = self.n, self.m
        a = {k: np.zeros(n) for k in ("x_L_violation", "x_U_violation", "compl_x_L", "compl_x_U", "grad_lag_x")}
        b = {k: np.zeros(m) for k in ("g_violation", "compl_g")}
        ok = self._lib.GetIpoptCurrentViolations(self._nlp, bool(scaled), n, *(_ptr(v) for v in a.values()), m,
                                                 *(_ptr(v) for v in b.values()))  # fmt: skip
        return {**a, **b} if ok else None
