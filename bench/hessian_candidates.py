"""Second-order information for IPOPT (issue #14, item 1), measured against each other on the same tasks and the same
first mesh: IPOPT's L-BFGS (pdircol's default), a partitioned quasi-Newton Hessian (one dense damped-BFGS or SR1
matrix per element, Griewank-Toint; elements = groups of constraint rows on one small set of variables, e.g. a
collocation interval's two knots and time step), and the exact Hessian of the Lagrangian by finite differences of
the exact Jacobian (columns grouped by a distance-2 colouring of the Hessian's sparsity; too slow to use, an upper
bound of what exact curvature buys).

python bench/hessian_candidates.py                                   # jump_forward and trot
python bench/hessian_candidates.py tasks/walk.toml --json out.json --fd-max-iter 40
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import platform
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from pdircol.ocp.task import load_task
from pdircol.planner import build, solver_options
from pdircol.solvers import ipopt

ROOT = Path(__file__).resolve().parents[1]


def elements_of(rows, cols, m):
    """Every constraint row joins the first (larger) element whose columns contain its own: the elements' sorted
    columns and each row's element."""
    order = np.lexsort((cols, rows))
    r, c = rows[order], cols[order]
    starts = np.searchsorted(r, np.arange(m + 1))
    patterns = {}
    for i in range(m):
        patterns.setdefault(tuple(c[starts[i] : starts[i + 1]]), []).append(i)
    element_cols, element_sets, by_col = [], [], {}
    row_element = np.full(m, -1, dtype=np.int64)
    for pat in sorted(patterns, key=len, reverse=True):
        if not pat:
            continue
        home = next((e for e in by_col.get(pat[0], ()) if element_sets[e].issuperset(pat)), None)
        if home is None:
            home = len(element_cols)
            element_cols.append(np.array(pat, dtype=np.int64))
            element_sets.append(set(pat))
            for j in pat:
                by_col.setdefault(j, []).append(home)
        row_element[patterns[pat]] = home
    return element_cols, row_element


class ElementHessian:
    """The lower triangle of a sum of dense element matrices, and the map of IPOPT's nonzeros onto them."""

    def __init__(self, rows, cols, n, m):
        self.element_cols, row_element = elements_of(np.asarray(rows, np.int64), np.asarray(cols, np.int64), m)
        sizes = np.array([len(c) for c in self.element_cols])
        self.offsets = np.concatenate([[0], np.cumsum(sizes)])
        self.flat_cols = np.concatenate(self.element_cols)
        el = row_element[rows]
        local = np.empty(len(rows), dtype=np.int64)
        for e, ec in enumerate(self.element_cols):
            sel = np.flatnonzero(el == e)
            local[sel] = np.searchsorted(ec, np.asarray(cols)[sel])
        self.nz_position = self.offsets[el] + local  # each Jacobian nonzero's place in the element gradients
        self.tri = [np.tril_indices(len(c)) for c in self.element_cols]
        gr = np.concatenate([c[i] for c, (i, _) in zip(self.element_cols, self.tri, strict=True)])
        gc = np.concatenate([c[j] for c, (_, j) in zip(self.element_cols, self.tri, strict=True)])
        uniq, self.h_index = np.unique(gr * n + gc, return_inverse=True)
        self.structure = (uniq // n, uniq % n)

    def values(self, mats):
        w = np.concatenate([B[i, j] for B, (i, j) in zip(mats, self.tri, strict=True)])
        return np.bincount(self.h_index, weights=w, minlength=self.structure[0].size)


def secant_update(B, s, y, kind):
    """One SR1 or Powell-damped BFGS update of ``B`` in place; False if skipped."""
    ss = s @ s
    if ss < 1e-24:
        return False
    Bs = B @ s
    if kind == "sr1":
        r = y - Bs
        d = r @ s
        if abs(d) <= 1e-8 * np.sqrt(ss * (r @ r)) or d == 0:
            return False
        B += np.outer(r, r) / d
        return True
    sBs, sy = s @ Bs, s @ y
    if sBs <= 0:
        return False
    if sy < 0.2 * sBs:
        th = 0.8 * sBs / (sBs - sy)
        y = th * y + (1 - th) * Bs
        sy = s @ y
    B += np.outer(y, y) / sy - np.outer(Bs, Bs) / sBs
    return True


class _WithHessian(ipopt._Problem):
    """pdircol's IPOPT callbacks plus a ``hessian`` callback of kind :attr:`kind`."""

    kind = "bfgs"

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        n = self.tr.n
        self.el = ElementHessian(self.rows, self.cols, n, self.m)
        self.B = [np.eye(len(c)) for c in self.el.element_cols]
        self._z = self._jac_prev = self._jac_z = None
        if self.kind == "exact-fd":  # distance-2 colouring of the (symmetric) Hessian pattern
            hr, hc = self.el.structure
            P = sp.coo_matrix((np.ones(hr.size), (hr, hc)), shape=(n, n)).tocsr()
            self.P = ((P + P.T) > 0).astype(float).tocsr()
            C = (self.P.T @ self.P).tocsr()
            self.color = np.full(n, -1)
            for j in range(n):
                used = set(self.color[C.indices[C.indptr[j] : C.indptr[j + 1]]])
                self.color[j] = next(c for c in range(n + 1) if c not in used)

    def jacobian(self, z):
        out = super().jacobian(z)
        self._jac_z = z.copy()
        return out

    def hessianstructure(self):
        return self.el.structure

    def _lagrangian_gradient(self, z, lam):
        jac = self.tr.constraint_jacobian(z * self.scale) * self.col_scale
        return np.bincount(self.cols, weights=jac * lam[self.rows], minlength=self.tr.n)

    def hessian(self, z, lam, obj_factor):  # the objective is zero in these tasks (no [cost])
        if self.kind == "exact-fd":
            n, eps = z.size, 1e-6
            g0, H = self._lagrangian_gradient(z, lam), np.zeros((n, n))
            for c in range(self.color.max() + 1):
                cols = np.flatnonzero(self.color == c)
                d = np.zeros(n)
                d[cols] = eps
                dg = (self._lagrangian_gradient(z + d, lam) - g0) / eps
                for j in cols:
                    rr = self.P.indices[self.P.indptr[j] : self.P.indptr[j + 1]]
                    H[rr, j] = dg[rr]
            H = 0.5 * (H + H.T)
            return H[self.el.structure]
        if self._jac_z is None or not np.array_equal(self._jac_z, z):
            self.jacobian(z)
        jac = self._jac.copy()
        if self._z is not None:
            s = (z - self._z)[self.el.flat_cols]
            y = np.bincount(self.el.nz_position, weights=(jac - self._jac_prev) * lam[self.rows],
                            minlength=self.el.offsets[-1])  # fmt: skip
            for e, B in enumerate(self.B):
                a, b = self.el.offsets[e], self.el.offsets[e + 1]
                secant_update(B, s[a:b], y[a:b], self.kind)
        self._z, self._jac_prev = z.copy(), jac
        return self.el.values(self.B)


def run(path: Path, kind: str, max_iter: int) -> dict:
    robot, tr = build(load_task(path))
    opts = solver_options(tr.task, {"max_iter": max_iter})
    original = ipopt._Problem
    if kind != "lbfgs":
        _WithHessian.kind = kind
        ipopt._Problem = _WithHessian
        opts["hessian_approximation"] = "exact"
    try:
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            r = ipopt.solve(tr, options=opts, progress=False)
        wall = time.perf_counter() - t0
    finally:
        ipopt._Problem = original
    return {"task": tr.task.name, "hessian": kind, "status": r.status, "iterations": r.iterations,
            "solve_s": r.solve_time_s, "ms_per_iteration": 1000 * r.solve_time_s / max(r.iterations, 1),
            "violation": r.constraint_violation, "wall_s": wall}  # fmt: skip



def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tasks", nargs="*", help="task files (default: tasks/jump_forward.toml tasks/trot.toml)")
    ap.add_argument("--max-iter", type=int, default=300)
    ap.add_argument("--fd-max-iter", type=int, default=60, help="iteration cap of the (slow) exact FD Hessian")
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args()
    paths = [Path(p) for p in args.tasks] or [ROOT / "tasks" / "jump_forward.toml", ROOT / "tasks" / "trot.toml"]
    print("| task | Hessian | status | iterations | solve s | ms / iteration | violation |")
    print("|---|---|---|---|---|---|---|")
    rows = []
    for path in paths:
        for kind in ("lbfgs", "bfgs", "sr1", "exact-fd"):
            row = run(path, kind, args.fd_max_iter if kind == "exact-fd" else args.max_iter)
            rows.append(row)
            print(f"| {row['task']} | {kind} | {row['status']} | {row['iterations']} | {row['solve_s']:.2f} | "
                  f"{row['ms_per_iteration']:.0f} | {row['violation']:.1e} |", flush=True)  # fmt: skip
    if args.json:
        meta = {"python": platform.python_version(), "machine": platform.machine()}
        Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
