"""A run directory, and the one reader and writer of its files.

``DIR/report.json`` (the plan's report), ``DIR/trajectory.npz`` and ``DIR/trajectory.csv`` (the plan),
``DIR/track.json`` and ``DIR/track.npz`` (a MuJoCo run of it). Every file is written to a temporary name and
renamed into place, so a reader never sees half a file; the files of one save (:func:`one_save`) are renamed
together once all are written, so a failed write changes nothing. The files of one save share a ``save_id``
(:func:`new_save_id`): a save cut between its renames leaves a report, a plan or a track of different saves, and
the readers say so instead of mixing them. Every reader checks that what it needs is there and finite, and a
bad file is one line naming it and what is wrong (:class:`~pdircol.errors.PdircolError`, exit 2).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import PdircolError
from .model.terrain import FLAT, Terrain

PLAN = "trajectory.npz"
PLAN_CSV = "trajectory.csv"
REPORT = "report.json"
TRACK_LOG = "track.npz"
TRACK_REPORT = "track.json"

# Derived from a plan by track, plot, render and view: removed when a new plan is written into the directory
DERIVED = (TRACK_REPORT, TRACK_LOG, "track.png", "motion.mp4", "motion.gif", "motion.html", "motion_frame.png", "plots")
KNOTS = ("t", "q", "v", "tau", "contact", "phase")
DENSE = ("t", "q", "v", "a", "tau", "contact", "forces")  # stored as <key>_dense, as Trajectory.sample() names them


@dataclass
class PlanFile:
    """The contents of a ``trajectory.npz``: the robot it was planned for, the knots, the 250 Hz samples and the
    mesh's time-step bounds (``None`` in files written before they were stored)."""

    path: Path
    robot: str  # example-robot-data name or URDF path
    feet: list[str]
    tau_limit: np.ndarray | None  # the torque limits the plan was made with (None: the model's)
    knots: dict  # KNOTS -> arrays
    dense: dict  # DENSE -> arrays
    mesh_dt: tuple[np.ndarray, np.ndarray] | None
    terrain: Terrain = FLAT  # what the plan stands on (files written before it was stored: flat ground)
    save_id: str | None = None  # the save it belongs to (None in files written before it was stored)
    mesh_swing_knots: np.ndarray | None = None  # Mesh.swing_knots (None in files written before it was stored)

    @property
    def directory(self) -> Path:
        return self.path.parent

    def load_robot(self):
        """The :class:`~pdircol.model.robot.Robot` of the plan, with the torque limits the plan was made with."""
        from .model.robot import load_robot

        return load_robot(self.robot, self.feet, torque_limit=self.tau_limit)


def new_save_id() -> str:
    """A fresh id for the files of one save (plan: trajectory.npz and report.json; track: track.npz and
    track.json, which also name the plan's)."""
    return uuid.uuid4().hex


def _npz_save_id(path: Path) -> str | None:
    """The ``save_id`` stored in an npz file, reading only that entry (None when it has none)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return str(z["save_id"]) if "save_id" in z.files else None
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return None


def plan_file(run_dir) -> Path:
    """``run_dir/trajectory.npz`` (or ``run_dir`` itself if it is that file); a clear error when missing."""
    d = Path(run_dir)
    npz = d if d.is_file() else d / PLAN
    if not npz.is_file():
        raise PdircolError(f"DIR: no {PLAN} in '{run_dir}'; run 'pdircol plan TASK --out {run_dir}' first")
    return npz


def _load_npz(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise PdircolError(f"{path}: not a readable npz file ({str(exc).splitlines()[0] if str(exc) else exc!r}); "
                           "plan or track again") from None  # fmt: skip


def _need(z: dict, keys, path: Path, finite=()) -> None:
    missing = [k for k in keys if k not in z]
    if missing:
        raise PdircolError(f"{path}: incomplete, no {', '.join(missing)}; plan or track again")
    for k in finite:
        if not np.all(np.isfinite(np.asarray(z[k], dtype=float))):
            raise PdircolError(f"{path}: '{k}' contains NaN or inf; this plan cannot be used, plan again")


def read_plan(run_dir) -> PlanFile:
    """The plan of a run directory (or a ``trajectory.npz`` path)."""
    path = plan_file(run_dir)
    z = _load_npz(path)
    dense_keys = [f"{k}_dense" for k in DENSE]
    _need(z, ("robot", "feet", *KNOTS, *dense_keys), path,
          finite=("t", "q", "v", "tau", "t_dense", "q_dense", "v_dense", "tau_dense"))  # fmt: skip
    q, qd = z["q"], z["q_dense"]
    if q.ndim != 2 or qd.ndim != 2 or q.shape[1] != qd.shape[1] or len(z["t"]) != len(q) or len(z["t_dense"]) < 2:
        raise PdircolError(f"{path}: inconsistent array shapes (q {q.shape}, q_dense {qd.shape}); plan again")
    mesh = (z["mesh_dt_lo"], z["mesh_dt_hi"]) if "mesh_dt_lo" in z and "mesh_dt_hi" in z else None
    terrain = FLAT
    if "terrain" in z:
        try:
            terrain = Terrain.from_dict(json.loads(str(z["terrain"])))
        except (ValueError, KeyError, TypeError) as exc:
            raise PdircolError(f"{path}: 'terrain' is not a terrain description ({exc}); plan again") from None
    return PlanFile(
        path=path, robot=str(z["robot"]), feet=[str(f) for f in z["feet"]],
        tau_limit=z["tau_limit"] if "tau_limit" in z else None,
        knots={k: z[k] for k in KNOTS}, dense={k: z[f"{k}_dense"] for k in DENSE}, mesh_dt=mesh, terrain=terrain,
        save_id=str(z["save_id"]) if "save_id" in z else None,
        mesh_swing_knots=z["mesh_swing_knots"] if "mesh_swing_knots" in z else None,
    )  # fmt: skip


def read_track(run_dir, nq: int | None = None, plan_save_id: str | None = None) -> dict | None:
    """``DIR/track.npz`` as a dictionary of arrays, or None when there is none, or it is for another robot, or
    (given the plan's ``plan_save_id``) it tracked another plan."""
    path = Path(run_dir) / TRACK_LOG
    if not path.is_file():
        return None
    z = _load_npz(path)
    _need(z, ("t", "q"), path)
    if z["q"].ndim != 2 or (nq is not None and z["q"].shape[1] != nq):
        return None
    if plan_save_id is not None and "plan_save_id" in z and str(z["plan_save_id"]) != plan_save_id:
        return None
    return z


def read_report(run_dir) -> dict | None:
    """``DIR/report.json``, or None when there is none."""
    path = Path(run_dir) / REPORT
    if not path.is_file():
        return None
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise PdircolError(f"{path}: not valid JSON ({exc}); plan again") from None
    npz = Path(run_dir) / PLAN
    sid = report.get("save_id") if isinstance(report, dict) else None
    if sid is not None and npz.is_file() and _npz_save_id(npz) not in (None, sid):
        raise PdircolError(f"{path}: from another save than {PLAN} (a save was interrupted between the two); "
                           "plan again")  # fmt: skip
    return report


_staged: list | None = None  # inside one_save(): the (temporary, final) paths written so far


def _atomic(path: Path, write) -> None:
    """``write(file)`` into a temporary file beside ``path``, then rename it into place (inside :func:`one_save`:
    at its end, with the save's other files). A failed write (disk full) is one line naming the file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
        if _staged is not None:
            _staged.append((tmp, path))
            tmp = None
        else:
            os.replace(tmp, path)
    except OSError as exc:
        raise PdircolError(f"{path}: cannot write it ({exc.strerror or exc}); free space there or choose another "
                           "output directory (nothing there was changed)") from None  # fmt: skip
    finally:
        if tmp is not None and tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def one_save():
    """The files written inside go to temporary names and are renamed into place together at the end, so a write
    that fails (disk full, a file too large) leaves every file of the directory as it was."""
    global _staged
    outer, _staged = _staged, []
    try:
        yield
        for tmp, path in _staged:
            os.replace(tmp, path)
    finally:
        for tmp, _ in _staged:
            if tmp.exists():
                tmp.unlink()
        _staged = outer


@contextlib.contextmanager
def locked(directory):
    """Hold an exclusive lock on the run directory ``directory`` (and its ``.failed`` / ``.interrupted``
    siblings) while a save decides where to write and writes: two plans saved into one directory at once are
    written one after the other, never mixed. The lock file ``.<name>.lock`` lives beside the directory."""
    d = Path(directory)
    d.parent.mkdir(parents=True, exist_ok=True)
    with open(d.parent / f".{d.name}.lock", "a+b") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def clear_derived(directory) -> list[str]:
    """Remove what an older plan's track, plots, video and viewer left in ``directory`` (it no longer matches);
    returns the names removed."""
    import shutil

    d, gone = Path(directory), []
    for name in DERIVED:
        p = d / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
        else:
            continue
        gone.append(name)
    return gone


def write_text(path, text: str) -> None:
    _atomic(path, lambda f: f.write(text.encode("utf-8")))


def write_json(path, obj) -> None:
    def default(o):
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        raise TypeError(type(o))

    write_text(path, json.dumps(obj, indent=2, default=default, allow_nan=True) + "\n")


def write_npz(path, arrays: dict) -> None:
    _atomic(path, lambda f: np.savez(f, **arrays))


def write_plan(directory, robot, knots: dict, dense: dict, robot_spec: str, mesh=None, terrain: Terrain = FLAT,
               save_id: str | None = None) -> None:  # fmt: skip
    """``trajectory.npz`` (knots, dense samples, the robot, the time-step bounds of ``mesh`` so that a warm
    start re-solves on the same mesh, and ``save_id``) and ``trajectory.csv`` (the dense samples as a table)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    arrays = {"robot": np.array(robot_spec), "feet": np.array(robot.feet), "tau_limit": robot.tau_limit}
    arrays |= {k: knots[k] for k in KNOTS} | {f"{k}_dense": dense[k] for k in DENSE}
    if mesh is not None:
        arrays |= {"mesh_dt_lo": mesh.dt_lo, "mesh_dt_hi": mesh.dt_hi}
        arrays["mesh_swing_knots"] = np.array(mesh.swing_knots, dtype=int)
    arrays["terrain"] = np.array(json.dumps(terrain.as_dict()))  # the keys of the task file's [terrain]
    if save_id is not None:
        arrays["save_id"] = np.array(save_id)
    write_npz(d / PLAN, arrays)
    header = (
        ["t"]
        + [f"q_{n}" for n in ["x", "y", "z", "qx", "qy", "qz", "qw"] + robot.joint_names]
        + [f"v_{n}" for n in ["vx", "vy", "vz", "wx", "wy", "wz"] + robot.joint_names]
        + [f"tau_{n}" for n in robot.joint_names]
        + [f"contact_{f}" for f in robot.feet]
        + [f"f{a}_{f}" for f in robot.feet for a in "xyz"]
    )
    table = np.column_stack(
        [dense["t"], dense["q"], dense["v"], dense["tau"], dense["contact"].astype(float),
         dense["forces"].reshape(len(dense["t"]), -1)]
    )  # fmt: skip
    _atomic(d / PLAN_CSV, lambda f: np.savetxt(f, table, delimiter=",", header=",".join(header), comments="",
                                               fmt="%.9g"))  # fmt: skip


def interrupted_dir(out) -> Path:
    """Where the best iterate of an interrupted solve is written: ``<out>.interrupted`` beside ``out``."""
    out = Path(out)
    return out.with_name(out.name + ".interrupted")


def failed_dir(out) -> Path:
    """Where a plan that is not converged and accurate goes when ``out`` holds one that is: ``<out>.failed``."""
    out = Path(out)
    return out.with_name(out.name + ".failed")


def finished(report: dict) -> bool:
    """Whether a plan's ``report.json`` is that of a converged, accurate plan (reports written before accuracy
    was recorded count as accurate)."""
    return bool(report.get("converged") and report.get("accurate", True) and not report.get("interrupted"))


def holds_good_plan(out) -> bool:
    """Whether the directory ``out`` holds a converged, accurate plan (its report and trajectory of one save)."""
    out = Path(out)
    if not (out / REPORT).is_file() or not (out / PLAN).is_file():
        return False
    try:
        return finished(read_report(out) or {})
    except PdircolError:  # unreadable, or a report of another save than the trajectory: nothing worth keeping
        return False
