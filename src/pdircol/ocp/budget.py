"""What a mesh costs before it is built: the memory of a solve on it (a measured model), against the memory the
machine has. The first mesh of a task that would not fit is refused (exit 2) and refinement stops before a round
that would not fit, or that would pass :data:`pdircol.ocp.task.MAX_NODES` knots."""

from __future__ import annotations

from pathlib import Path

from ..errors import TaskError
from .mesh import Mesh
from .task import MAX_NODES, Task

# Measured (peak RSS of a solve, HyQ's trot on 35, 105, 305 and 605 knots: 188, 276, 507, 782 MB): a process with the
# models loaded, then the Jacobian, IPOPT's copies and MUMPS's factors grow with the Jacobian's nonzeros.
BASE_BYTES = 160e6
BYTES_PER_NONZERO = 185.0
# Nonzeros per interval over (nx + nu) (2 (nx + nu) + 1), the defect and joint-speed rows against both knots and the
# step: 1.07-1.17 on the trot (35-605 knots, more cone rows on finer meshes); 1.25 bounds it.
NONZERO_FACTOR = 1.25
MEMORY_SHARE = 0.8  # of the memory available when the check runs


def solve_memory(nx: int, nu: int, n_knots: int) -> float:
    """Bytes a solve on ``n_knots`` knots needs (estimate, from the state and torque sizes)."""
    nw = nx + nu
    return BASE_BYTES + BYTES_PER_NONZERO * NONZERO_FACTOR * nw * (2 * nw + 1) * max(n_knots - 1, 1)


def available_memory() -> float | None:
    """Bytes of memory available now (Linux ``MemAvailable``), or None where that is unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return None


def mesh_too_large(mesh: Mesh, nx: int, nu: int) -> str | None:
    """Why ``mesh`` cannot be solved here (more than :data:`MAX_NODES` nodes, or more memory than
    :data:`MEMORY_SHARE` of what is available), else None."""
    if mesh.n_instants > MAX_NODES:
        return f"{mesh.n_instants} nodes, more than the maximum of {MAX_NODES}"
    knots = sum(mesh.knots)
    need, have = solve_memory(nx, nu, knots), available_memory()
    if have is not None and need > MEMORY_SHARE * have:
        return f"{mesh.n_instants} nodes needing about {need / 1e9:.1f} GB, and {have / 1e9:.1f} GB are available"
    return None


def check_first_mesh(task: Task, nx: int, nu: int) -> None:
    """Refuse a task whose first mesh cannot be solved here (:func:`mesh_too_large`), naming ``phases.nodes``."""
    why = mesh_too_large(Mesh.from_task(task), nx, nu)
    if why is not None:
        raise TaskError("phases.nodes", f"{why}; use fewer nodes (refinement adds knots where accuracy needs them)")
