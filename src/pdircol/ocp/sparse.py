"""The constraint rows of the NLP as batched groups, and their assembly into one sparse Jacobian.

A :class:`Group` is ``nb`` blocks of ``r`` rows with one name, bounds and the same parts: each part is the
variables ``cols (nb, c)`` the rows depend on and the dense derivatives ``(nb, r, c)``, a function of the
:class:`~pdircol.ocp.evaluation.Evaluation` or a constant. One numpy expression evaluates all blocks of a group
(all knots, intervals or feet at once); the layout of rows and nonzeros is computed once (static sparsity).

Every block has a sortable key; the keys put the blocks in the order of the block-by-block formulation (defects,
boundaries, friction at knots, at midpoints, penetration, stance, swing, times, goal, then user constraints),
which fixes the rows and the order of the Jacobian's nonzeros.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np


class Order(IntEnum):
    """First element of every block key: the section of the formulation a block belongs to."""

    DEFECT = 1
    BOUNDARY = 2
    FRICTION_KNOT = 3
    FRICTION_MIDPOINT = 4
    PENETRATION = 5
    STANCE = 6
    SWING = 7
    TOTAL_TIME = 8
    UNIFORM_STEPS = 9
    PHASE_DURATION = 10
    GOAL = 11
    FOOTHOLD = 12
    STATE_LIMIT = 13
    IMPULSE_CONE = 14
    BODY_CLEARANCE = 15
    LIFTOFF_TANGENTIAL = 16  # after the rows that came before it (as the impulse cones), see LiftoffForce
    USER = 20


class BoundaryItem(IntEnum):
    """Third element of a boundary block's key ``(BOUNDARY, boundary, item[, foot])``."""

    POSITION = 0
    VELOCITY = 1  # impact map or velocity continuity
    IMPULSE = 2
    GUARD = 3
    LIFTOFF = 4
    TOUCHDOWN_SPEED = 5
    GUARD_APPROACH = 6


@dataclass
class ConstraintStructure:
    """Static description of the constraints: the Jacobian's nonzeros ``(rows[i], cols[i])``, bounds, names."""

    rows: np.ndarray  # (nnz,)
    cols: np.ndarray  # (nnz,)
    lo: np.ndarray  # (m,)
    hi: np.ndarray  # (m,)
    names: list  # (m,) group name of every row

    @property
    def m(self) -> int:
        return len(self.lo)

    def excess(self, g: np.ndarray) -> np.ndarray:
        """How far every row of ``g`` lies outside its bounds: 0 within them, ``inf`` for a NaN row."""
        g = np.asarray(g, dtype=float)
        return np.where(np.isnan(g), np.inf, np.maximum(np.maximum(self.lo - g, g - self.hi), 0.0))

    def violation(self, g: np.ndarray) -> float:
        """The largest :meth:`excess` (0 with no rows)."""
        return float(np.max(self.excess(g), initial=0.0))

    @property
    def nnz(self) -> int:
        return len(self.rows)


@dataclass
class Part:
    """One part of every block of a group: the variables ``cols (nb, c)`` the rows depend on, and the dense
    derivatives ``(nb, r, c)``, either ``value(ev)`` or a constant array (written once)."""

    cols: np.ndarray
    value: Callable | np.ndarray
    index: np.ndarray | None = None  # (nb, r, c) positions in the Jacobian's value vector
    target: np.ndarray | None = None  # the same positions as a view of the value buffer (consecutive blocks)
    buf: np.ndarray | None = field(default=None, repr=False)

    def write(self, values):
        if self.target is not None:
            self.target[...] = values
        else:
            self.buf[self.index] = values


@dataclass
class Group:
    """``nb`` constraint blocks of ``r`` rows each: ``lo <= value(ev) <= hi`` with derivative ``parts``."""

    name: str
    keys: list
    r: int
    lo: np.ndarray  # (nb, r), broadcast from what is given
    hi: np.ndarray
    value: Callable  # ev -> (nb, r)
    parts: list  # of Part, or of (cols, value) pairs
    rows: np.ndarray | None = None  # (nb, r) rows in g
    row_slice: slice | None = None  # the same rows as a slice (consecutive blocks)

    def __post_init__(self):
        self.keys = list(self.keys)
        shape = (self.nb, self.r)
        self.lo = np.broadcast_to(np.asarray(self.lo, dtype=float), shape)
        self.hi = np.broadcast_to(np.asarray(self.hi, dtype=float), shape)
        self.parts = [p if isinstance(p, Part) else Part(*p) for p in self.parts]
        if not self.nb:  # an empty group (e.g. no phase switch in a one-phase task): laid out as nothing
            for part in self.parts:
                part.cols = np.zeros((0, 0), dtype=int)
            return
        for part in self.parts:
            part.cols = np.asarray(part.cols, dtype=int).reshape(self.nb, -1)
            if not callable(part.value):
                part.value = np.broadcast_to(np.asarray(part.value, dtype=float), self.part_shape(part))

    @property
    def nb(self) -> int:
        return len(self.keys)

    @property
    def width(self) -> int:
        return sum(p.cols.shape[1] for p in self.parts)

    def part_shape(self, part) -> tuple:
        return (self.nb, self.r, part.cols.shape[1])

    def place(self, row_start, nnz_start, buf) -> np.ndarray:
        """Layout, given the first row and Jacobian position of every block; returns the rows ``(nb, r)``."""
        nb, r, width = self.nb, self.r, self.width
        self.rows = row_start[:, None] + np.arange(r)
        consecutive = nb == 1 or (np.all(np.diff(row_start) == r) and np.all(np.diff(nnz_start) == r * width))
        if consecutive:
            self.row_slice = slice(row_start[0], row_start[0] + nb * r)
            block = buf[nnz_start[0] : nnz_start[0] + nb * r * width].reshape(nb, r * width)
        off = 0
        for part in self.parts:
            c = part.cols.shape[1]
            part.index = nnz_start[:, None, None] + r * off + np.arange(r * c).reshape(r, c)
            part.buf = buf
            if consecutive:
                part.target = block[:, r * off : r * (off + c)].reshape(nb, r, c)
            off += c
        return self.rows

    def write_values(self, g, values):
        if self.row_slice is not None:
            g[self.row_slice].reshape(self.nb, self.r)[...] = values
        else:
            g[self.rows] = values


def int_columns(rows, n):
    """``n`` int arrays from a list of ``n``-tuples of ints (empty arrays for an empty list)."""
    return [np.array([row[i] for row in rows], dtype=int) for i in range(n)]


class Assembly:
    """Groups laid out in key order into constraint rows and Jacobian nonzeros; evaluates them into flat arrays."""

    def __init__(self, groups: list[Group]):
        self.groups = [grp for grp in groups if grp.nb]
        order = sorted((key, gi, b) for gi, grp in enumerate(self.groups) for b, key in enumerate(grp.keys))
        keys = [o[0] for o in order]
        if len(set(keys)) != len(keys):
            dup = sorted({k for k in keys if keys.count(k) > 1})[:3]
            raise ValueError(f"two constraint blocks with the same key: {dup}")
        self.block_order = [(self.groups[gi], b) for _, gi, b in order]
        row_start = [np.empty(grp.nb, dtype=int) for grp in self.groups]
        nnz_start = [np.empty(grp.nb, dtype=int) for grp in self.groups]
        r0 = j0 = 0
        for _, gi, b in order:
            grp = self.groups[gi]
            row_start[gi][b], nnz_start[gi][b] = r0, j0
            r0 += grp.r
            j0 += grp.r * grp.width
        rows, cols = np.empty(j0, dtype=int), np.empty(j0, dtype=int)
        lo, hi, names = np.empty(r0), np.empty(r0), np.empty(r0, dtype=object)
        self.jacobian_values = np.zeros(j0)
        for gi, grp in enumerate(self.groups):
            grow = grp.place(row_start[gi], nnz_start[gi], self.jacobian_values)
            lo[grow], hi[grow], names[grow] = grp.lo, grp.hi, grp.name
            for part in grp.parts:
                rows[part.index] = grow[:, :, None]
                cols[part.index] = part.cols[:, None, :]
                if not callable(part.value):
                    part.write(part.value)
        self.structure = ConstraintStructure(rows, cols, lo, hi, names.tolist())

    def values(self, ev) -> np.ndarray:
        g = np.empty(self.structure.m)
        for grp in self.groups:
            grp.write_values(g, grp.value(ev))
        return g

    def jacobian(self, ev) -> np.ndarray:
        """The nonzeros (a read-only view of an internal buffer, overwritten by the next call)."""
        for grp in self.groups:
            for part in grp.parts:
                if callable(part.value):
                    part.write(part.value(ev))
        out = self.jacobian_values.view()
        out.flags.writeable = False
        return out

    def blocks(self, ev, derivatives: bool) -> list:
        """Block by block: ``(name, g, lo, hi, [(cols, dense_jac), ...])`` in row order (a reference view)."""
        values = {id(grp): np.broadcast_to(grp.value(ev), (grp.nb, grp.r)) for grp in self.groups}
        parts = {}
        if derivatives:
            for grp in self.groups:
                parts[id(grp)] = [np.broadcast_to(p.value(ev) if callable(p.value) else p.value, grp.part_shape(p))
                                  for p in grp.parts]  # fmt: skip
        out = []
        for grp, b in self.block_order:
            jac = [(p.cols[b], parts[id(grp)][i][b]) for i, p in enumerate(grp.parts)] if derivatives else []
            out.append((grp.name, np.asarray(values[id(grp)][b], dtype=float), grp.lo[b], grp.hi[b], jac))
        return out
