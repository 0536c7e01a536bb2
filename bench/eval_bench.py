"""Benchmark the NLP evaluation (constraint values and sparse Jacobian) on the shipped tasks.

Times the solver callbacks of :class:`pdircol.solvers.ipopt._Problem` at a slightly perturbed initial guess:
``g`` = ``constraints(z)``, ``jac`` = ``jacobian(z)`` at a fresh ``z``, and ``g+jac`` = both at the same ``z``
(what IPOPT asks for at an accepted iterate). Light: a few dozen evaluations per task, one process.

Checks (column ``check``): the Jacobian does not depend on the evaluation history (same ``z`` after another
``z``: bitwise equal), ``Transcription.constraint_blocks`` (the block-by-block reference view) assembles to the
solver's values and Jacobian, and with ``--check`` both equal a snapshot to ``RTOL`` per constraint group.

python bench/eval_bench.py                                  # all tasks/*.toml
python bench/eval_bench.py tasks/trot.toml --json bench/eval.json --repeat 50
python bench/eval_bench.py --save-ref /tmp/eval_ref.npz     # snapshot values/Jacobian (e.g. before a change)
python bench/eval_bench.py --check /tmp/eval_ref.npz        # compare to a snapshot (exit 1 if different)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from pdircol.ocp.task import load_task
from pdircol.planner import build
from pdircol.solvers.ipopt import _Problem

ROOT = Path(__file__).resolve().parents[1]
RTOL = 1e-12  # allowed difference to a snapshot, relative to the largest value of each constraint group


def sample_point(tr) -> np.ndarray:
    """A reproducible point near the initial guess (free variables perturbed by 1e-3)."""
    rng = np.random.default_rng(1)
    free = tr.lb < tr.ub
    return tr.initial_guess() + 1e-3 * rng.standard_normal(tr.n) * free


def median_ms(fn, z0, repeat):
    """Median wall time of ``fn(z)`` in ms over ``repeat`` calls, each at a new ``z`` (defeats caching)."""
    times = []
    for i in range(repeat):
        z = z0 * (1.0 + 1e-10 * (i + 1))
        t = time.perf_counter()
        fn(z)
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def snapshot(cb, z) -> dict:
    """Everything the solver sees: structure, bounds, names, values and Jacobian at ``z``."""
    return {"rows": cb.rows, "cols": cb.cols, "cl": cb.cl, "cu": cb.cu, "names": np.array(cb.names),
            "g": np.asarray(cb.constraints(z)).copy(), "jac": np.asarray(cb.jacobian(z)).copy()}  # fmt: skip


def compare(ref: dict, new: dict) -> tuple[bool, str]:
    """Exact structure/bounds/names; values and Jacobian to ``RTOL`` per constraint group."""
    for key in ("rows", "cols", "names"):
        if ref[key].shape != new[key].shape or not np.array_equal(ref[key], new[key]):
            return False, f"{key} differ"
    for key in ("cl", "cu"):
        if not np.array_equal(ref[key], new[key]):
            return False, f"{key} differ"
    names = ref["names"]
    worst = 0.0
    for key, row_of in (("g", np.arange(len(names))), ("jac", ref["rows"])):
        for name in np.unique(names):
            sel = names[row_of] == name
            a, b = ref[key][sel], new[key][sel]
            if not len(a):
                continue
            err = np.abs(a - b).max() / max(np.abs(a).max(), 1e-300)
            worst = max(worst, err)
            if err > RTOL:
                return False, f"{key} of {name}: relative difference {err:.2e}"
    return True, f"max relative difference {worst:.1e}"


def self_checks(tr, cb, z) -> list[str]:
    """Problems found: history dependence of the Jacobian, reference blocks != solver callbacks."""
    problems = []
    first = np.array(cb.jacobian(z))
    cb.jacobian(z * (1.0 + 1e-6))
    if not np.array_equal(first, cb.jacobian(z)):
        rows = np.unique(np.array(cb.names)[cb.rows[first != cb.jacobian(z)]])
        problems.append(f"Jacobian depends on the evaluation history ({', '.join(rows)})")
    blocks = tr.constraint_blocks(z * cb.scale, True)
    g = np.concatenate([b[1] for b in blocks])
    jac = np.concatenate([J.ravel() for b in blocks for _, J in b[4]]) * cb.col_scale
    if not (np.array_equal(g, cb.constraints(z)) and np.array_equal(jac, cb.jacobian(z))):
        problems.append("constraint_blocks differs from the solver callbacks")
    return problems


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tasks", nargs="*", help="task files (default: tasks/*.toml)")
    ap.add_argument("--json", help="write the rows as JSON to this file")
    ap.add_argument("--repeat", type=int, default=30, help="evaluations per measurement (median is shown)")
    ap.add_argument("--save-ref", help="write values and Jacobian at the test point to this .npz")
    ap.add_argument("--check", help="compare values and Jacobian at the test point with this .npz")
    args = ap.parse_args()
    paths = [Path(p) for p in args.tasks] or sorted((ROOT / "tasks").glob("*.toml"))
    ref = dict(np.load(args.check)) if args.check else None
    saved, rows, ok = {}, [], True
    cols = ["task", "knots", "constraints", "nnz", "g_ms", "jac_ms", "g+jac_ms", "check"]
    width = max([12] + [len(p.stem) for p in paths])
    print(" | ".join(f"{c:>{width if c == 'task' else 11}}" for c in cols))
    for path in paths:
        task = load_task(path)
        _, tr = build(task)
        y = sample_point(tr)
        cb = _Problem(tr, y, progress=False)
        z = y / cb.scale
        snap = snapshot(cb, z)
        problems = self_checks(tr, cb, z)
        if args.save_ref:
            saved.update({f"{task.name}/{k}": v for k, v in snap.items()})
        if ref is not None:
            part = {k.split("/", 1)[1]: v for k, v in ref.items() if k.startswith(task.name + "/")}
            good, msg = compare(part, snap) if part else (True, "not in the snapshot")
            print(f"# {task.name}: snapshot: {msg}", file=sys.stderr)
            if not good:
                problems.append(f"snapshot: {msg}")
        for msg in problems:
            if not msg.startswith("snapshot"):
                print(f"# {task.name}: {msg}", file=sys.stderr)
        ok &= not problems
        check = "FAIL" if problems else "ok"

        def both(zz, cb=cb):
            cb.constraints(zz)
            cb.jacobian(zz)

        row = {
            "task": task.name, "knots": tr.layout.n_knots, "constraints": cb.m, "nnz": len(cb.rows),
            "g_ms": median_ms(cb.constraints, z, args.repeat), "jac_ms": median_ms(cb.jacobian, z, args.repeat),
            "g+jac_ms": median_ms(both, z, args.repeat), "check": check,
        }  # fmt: skip
        rows.append(row)
        cells = [f"{row[k]:>11.3f}" if isinstance(row[k], float) else f"{row[k]!s:>{width if k == 'task' else 11}}"
                 for k in cols]  # fmt: skip
        print(" | ".join(cells), flush=True)
    if args.save_ref:
        np.savez(args.save_ref, **saved)
    if args.json:
        meta = {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
                "repeat": args.repeat}  # fmt: skip
        Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    if not ok:
        sys.exit(1)


if __name__ == "__main__":
    main()
