"""Which constraints an iterate violates, and where: what a user reads when IPOPT stops without a solution
(``report.json`` ``violations``, and one line of ``pdircol plan``)."""

from __future__ import annotations

import numpy as np

# what each family of rows (a Group's name) asks, and the unit of its rows ("": mixed, a state's)
MEANING = {
    "defect": ("the state follows the dynamics (collocation defect)", ""),
    "q_continuity": ("q is continuous at a switch", ""),
    "impact": ("the projected impact holds (eq. 22)", ""),
    "v_continuity": ("v is continuous at a switch", ""),
    "impulse_friction": ("an impact impulse is in its friction cone", "N s"),
    "impulse_bound": ("an impact impulse is within its bound", ""),
    "guard": ("a landing foot is on its surface", "m"),
    "guard_approach": ("a landing foot comes down", "m/s"),
    "touchdown_speed": ("a landing foot's tangential speed is within its bound", "m/s"),
    "liftoff_force": ("a lifting foot is unloaded", "N"),
    "liftoff_tangential": ("a lifting foot's force has no tangential part", "N"),
    "friction_knot": ("a contact force is in its friction cone at a knot", "N"),
    "friction_mid": ("a contact force is in its friction cone at a midpoint", "N"),
    "penetration": ("a foot is not below the terrain", "m"),
    "body_clearance": ("a leg or the trunk is not below the terrain", "m"),
    "clearance": ("a swing foot is above the terrain", "m"),
    "clearance_mid": ("a swing foot is above the terrain at a midpoint", "m"),
    "stance_drift": ("a stance foot stays where it landed", "m"),
    "stance_speed": ("a stance foot is still", "m/s"),
    "swing_height": ("a swing foot is lifted", "m"),
    "joint_velocity_mid": ("a joint speed is within its limit at a midpoint", "rad/s"),
    "foothold": ("a stance foot is in its foothold region", "m"),
    "final_equilibrium": ("the final state is in static equilibrium (base acceleration 0)", ""),
    "total_time": ("the total time is within its bounds", "s"),
    "uniform_dt": ("a phase's steps are equal", "s"),
    "phase_duration": ("a phase's duration is within its bounds", "s"),
}
# rows over the state, in blocks of (size x nv) rows starting at its (offset x nv)-th coordinate ([s, v])
STATE_ROWS = {"defect": (2, 0), "q_continuity": (1, 0), "impact": (1, 1), "v_continuity": (1, 1)}
FORCE_UNITS = ("N", "N s")  # ranked in units of the robot's weight (m g), every other row as it is

SHOWN = 1e-6  # violations at or below this are not listed


def state_coordinates(robot) -> list[str]:
    """Names of the optimizer's state ``[s, v]`` (:mod:`pdircol.model.coordinates`): base position and
    roll-pitch-yaw, joint positions, then the base twist in the base frame and the joint velocities (in m, rad,
    m/s, rad/s: revolute joints)."""
    joints = robot.joint_names
    return ([f"base {c}" for c in ("x", "y", "z", "roll", "pitch", "yaw")] + joints
            + [f"base {c} (base frame)" for c in ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")]
            + [f"{j} velocity" for j in joints])  # fmt: skip


def violations(tr, y, shown: float = SHOWN) -> list[dict]:
    """The worst violated row of every constraint family at ``y``: ``{constraint, meaning, unit, violation, nan, knot,
    phase, time_s}`` (``nan``: the row is NaN, its violation counted as infinite; ``knot``: the first knot the row
    depends on, None for rows on time steps only), the largest first (forces in units of the robot's weight, other
    rows as they are). Families whose rows all hold within ``shown`` are left out."""
    st, lay = tr.constraint_structure(), tr.layout
    g = np.asarray(tr.constraint_values(y), dtype=float)
    excess = st.excess(g)  # a NaN row is as violated as it gets
    nan = np.isnan(g)
    first = np.full(st.m, tr.n, dtype=int)
    np.minimum.at(first, np.asarray(st.rows, dtype=int), np.asarray(st.cols, dtype=int))
    n_w = lay.n_knots * lay.nw
    knot_of = np.where(first < n_w, first // lay.nw, -1)
    on_dt = (first >= n_w) & (first < tr.n)
    knot_of[on_dt] = lay.interval_left[first[on_dt] - n_w]
    times = lay.knot_times(tr.split(y)[3])
    names = np.asarray(st.names)
    coordinates = state_coordinates(tr.robot)
    out = []
    for name in dict.fromkeys(st.names):
        rows = np.flatnonzero(names == name)
        i = int(rows[np.argmax(excess[rows])])
        if not excess[i] > shown:
            continue
        k = int(knot_of[i]) if knot_of[i] >= 0 else None
        meaning, unit = MEANING.get(name, (name, ""))
        if name in STATE_ROWS:  # rows over the state: which coordinate
            size, offset = STATE_ROWS[name]
            c = offset * lay.nv + (i - rows[0]) % (size * lay.nv)
            meaning += f"; {coordinates[c]}"
            unit = ("m" if c % lay.nv < 3 else "rad") + ("/s" if c >= lay.nv else "")
        out.append({"constraint": name, "meaning": meaning, "unit": unit, "violation": float(excess[i]),
                    "nan": bool(nan[i]),
                    "knot": k, "phase": None if k is None else int(lay.knot_phase[k]),
                    "time_s": None if k is None else float(times[k])})  # fmt: skip
    weight = tr.robot.weight
    return sorted(out, key=lambda v: -v["violation"] / (weight if v["unit"] in FORCE_UNITS else 1.0))


def violations_line(found: list[dict], weight: float | None = None, at_most: int = 3) -> str:
    """One line naming the worst violated families, e.g. ``stance_drift by 0.628 m (a stance foot stays where it
    landed) at t = 1.21 s, phase 3``; forces also in units of ``weight`` (m g, N)."""
    parts = []
    for v in found[:at_most]:
        if v.get("nan"):
            amount = "NaN"
        else:
            amount = f"{v['violation']:.3g}" + (f" {v['unit']}" if v["unit"] else "")
        if weight and v["unit"] in FORCE_UNITS and not v.get("nan"):
            amount += f" ({v['violation'] / weight:.2g} m g" + (" s)" if v["unit"] == "N s" else ")")
        where = "" if v["knot"] is None else f" at t = {v['time_s']:.2f} s, phase {v['phase']}"
        parts.append(f"{v['constraint']} by {amount} ({v['meaning']}){where}")
    return "; ".join(parts)
