"""Contact: friction cones (eq. 24-25) on the forces recovered from state and torque, no ground penetration
(eq. 26; the legs and trunk too, where a plan put them into it), stance feet at their touchdown point and still,
swing feet lifted."""

from __future__ import annotations

import numpy as np

from ...model.collision import BodyKinematics, parts_named
from ...model.feet import foot_radius
from ...model.friction import smoothed_cone
from ...model.terrain import slope_frame
from ..footholds import foothold_of, knot_surfaces, neighbour_heights, stance_friction
from ..sparse import Group, Order, int_columns
from .base import ConstraintSet


def above_plane(ev, k, j, slope, slope_y):
    """``z - slope x - slope_y y`` of feet ``j`` at knots ``k``, ``(n, 1)``: the height over a surface
    ``z = offset + slope x + slope_y y`` is this minus ``offset``."""
    p = ev.pK[k, j]
    return (p[:, 2] - slope * p[:, 0] - slope_y * p[:, 1])[:, None]


def above_plane_jacobian(ev, k, j, slope, slope_y):
    """The derivative of :func:`above_plane` w.r.t. the knots' ``s``, ``(n, 1, nv)``."""
    J = ev.JK[k, j]
    return (J[:, 2] - slope[:, None] * J[:, 0] - slope_y[:, None] * J[:, 1])[:, None, :]


def stance_points(layout):
    """``drift``: (knot, foot, touchdown knot) of every stance foot after its touchdown; ``speed``: (knot, foot)
    of those whose velocity is not already zero by the impact map (post-impact knots: ``Jc v+ = 0`` exactly)."""
    drift, speed = [], []
    for (k, j), ktd in layout.touchdown.items():
        if k == 0 or k == ktd:
            continue
        drift.append((k, j, ktd))
        if not any(b.k_plus == k and j in b.landing for b in layout.boundaries):
            speed.append((k, j))
    return drift, speed


class FrictionCone(ConstraintSet):
    """eq. 25, smoothed (:func:`pdircol.model.friction.smoothed_cone`), for every stance foot at every knot and interval
    midpoint (the midpoint forces through ``x_c``, ``u_c``: the Hermite-Simpson chain rule)."""

    name = "friction"

    def groups(self, layout, task, robot):
        nx = layout.nx
        kl = layout.interval_left
        frames = surface_frames(layout, task)  # per phase: (nst, 3, 3) transposed surface frames, or None
        mu = stance_friction(layout, task)  # per phase: (nst,) the coefficient of each stance foot's surface

        def rows(lam, p):
            f = lam.reshape(lam.shape[0], -1, 3)
            if frames[p] is not None:  # the forces in the surface frame: the cone about the normal
                f = np.einsum("fij,nfj->nfi", frames[p], f)
            return smoothed_cone(f, mu[p])[0]

        def gradient(lam, dlam, p):
            """Cone rows' derivatives ``(n, nst, c)`` from ``dlam (n, 3 nst, c)``, the forces' derivatives."""
            f = lam.reshape(lam.shape[0], -1, 3)
            if frames[p] is not None:
                f = np.einsum("fij,nfj->nfi", frames[p], f)
            grad = smoothed_cone(f, mu[p])[1]
            if frames[p] is not None:
                grad = np.einsum("nfi,fij->nfj", grad, frames[p])
            n, nst = grad.shape[:2]
            return np.einsum("nfi,nfic->nfc", grad, dlam.reshape(n, nst, 3, -1))

        def midpoint_jacobian(ev, p):
            """The midpoint cones of phase ``p`` w.r.t. ``w_l``, ``w_r`` and ``dt``."""
            memo = ev.memo.setdefault("cone_mid_jac", {})
            if p not in memo:
                sl = layout.interval_slices[p]
                G = gradient(ev.lamC[p], ev.LC[p], p)  # w.r.t. [x_c, u_c]
                Gx, half_Gu = G[..., :nx], 0.5 * G[..., nx:]
                d_l = Gx @ ev.dcl[sl]
                d_l[..., nx:] += half_Gu
                d_r = Gx @ ev.dcr[sl]
                d_r[..., nx:] += half_Gu
                d_dt = np.einsum("nfi,ni->nf", Gx, ev.dcdt[sl])[..., None]
                memo[p] = (d_l, d_r, d_dt)
            return memo[p]

        out = []
        for p, ks in enumerate(layout.phase_knots):
            nst = sum(layout.contacts[p])
            if not nst:
                continue
            out.append(Group("friction_knot", [(Order.FRICTION_KNOT, k) for k in ks], nst, -np.inf, 0.0,
                             lambda ev, p=p: rows(ev.lamK[p], p),
                             [(layout.w_cols[ks], lambda ev, p=p: gradient(ev.lamK[p], ev.LK[p], p))]))  # fmt: skip
            iv = layout.phase_intervals[p]
            out.append(Group("friction_mid", [(Order.FRICTION_MIDPOINT, m) for m in iv], nst, -np.inf, 0.0,
                             lambda ev, p=p: rows(ev.lamC[p], p),
                             [(layout.w_cols[kl[iv]], lambda ev, p=p: midpoint_jacobian(ev, p)[0]),
                              (layout.w_cols[kl[iv] + 1], lambda ev, p=p: midpoint_jacobian(ev, p)[1]),
                              (layout.dt_cols[iv], lambda ev, p=p: midpoint_jacobian(ev, p)[2])]))  # fmt: skip
        return out


def surface_frames(layout, task) -> list:
    """Per phase: the transposed frames ``(nst, 3, 3)`` of the surfaces its stance feet stand on, or None when they
    are all level (world z: the flat-ground formulation exactly)."""
    out = [None] * layout.n_phases
    if task.footholds is None:
        return out
    for p, mask in enumerate(layout.contacts):
        regions = [foothold_of(task.footholds, j, p) for j in np.flatnonzero(mask)]
        if any(r.slope or r.slope_y for r in regions):
            frames = slope_frame(np.array([r.slope for r in regions]), np.array([r.slope_y for r in regions]))
            out[p] = np.swapaxes(frames, 1, 2)
    return out


class Penetration(ConstraintSet):
    """eq. 26: every foot at every knot but the fixed first one is above the ground (``z >= -tolerance``).

    On terrain: a foot in stance (or landing) is above its surface; a foot in the air above the terrain's smooth
    clearance field (:meth:`pdircol.model.terrain.Terrain.clearance_height`, rows named ``clearance``).
    """

    name = "penetration"

    def groups(self, layout, task, robot):
        K, tol = layout.n_knots, task.penetration_tolerance
        if task.footholds is None:
            return [Group("penetration", [(Order.PENETRATION, k) for k in range(1, K)], layout.nfeet, -tol, np.inf,
                          lambda ev: ev.pK[1:, :, 2], [(layout.s_cols[1:], lambda ev: ev.JK[1:, :, 2, :])])]
        offset, slope, slope_y = knot_surfaces(layout, task.footholds)
        kk, jj = np.meshgrid(np.arange(1, K), np.arange(layout.nfeet), indexing="ij")
        kk, jj = kk.ravel(), jj.ravel()
        on = np.isfinite(offset[kk, jj])
        sk, sj, ak, aj = kk[on], jj[on], kk[~on], jj[~on]
        sl, sly = slope[sk, sj], slope_y[sk, sj]
        swept = task.terrain.inflated(foot_radius(robot))  # the foot spheres' centres clear the boxes' sides
        knots = _Clearance(swept, "clearance", lambda ev: ev.pK[ak, aj], lambda ev: ev.JK[ak, aj])
        return [*self._midpoints(layout, swept, task.penetration_tolerance),
                Group("penetration", [(Order.PENETRATION, int(k), int(j)) for k, j in zip(sk, sj, strict=True)], 1,
                      (offset[sk, sj] - tol)[:, None], np.inf, lambda ev: above_plane(ev, sk, sj, sl, sly),
                      [(layout.s_cols[sk], lambda ev: above_plane_jacobian(ev, sk, sj, sl, sly))]),
                Group("clearance", [(Order.PENETRATION, int(k), int(j)) for k, j in zip(ak, aj, strict=True)], 1,
                      -tol, np.inf, lambda ev: knots.value(ev)[:, None],
                      [(layout.s_cols[ak], lambda ev: knots.row(ev)[:, None, :])])]  # fmt: skip

    def _midpoints(self, layout, terrain, tol):
        """Feet in the air at the interval midpoints (through ``x_c``: the Hermite-Simpson chain rule)."""
        nv = layout.nv
        pairs = [(int(m), j) for m in range(layout.n_intervals) for j in range(layout.nfeet)
                 if not layout.contacts[layout.interval_phase[m]][j]]  # fmt: skip
        if not pairs:
            return []
        mm, jj = np.array([m for m, _ in pairs]), np.array([j for _, j in pairs])
        kl = layout.interval_left[mm]
        mid = _Clearance(terrain, "clearance_mid", lambda ev: ev.pC[mm, jj], lambda ev: ev.JC[mm, jj])
        row = mid.row  # d (z - h) / d s_c, (n, nv)

        def d_left(ev):
            return np.einsum("ni,nic->nc", row(ev), ev.dcl[mm, :nv])[:, None]

        def d_right(ev):
            return np.einsum("ni,nic->nc", row(ev), ev.dcr[mm, :nv])[:, None]

        def d_step(ev):
            return np.einsum("ni,ni->n", row(ev), ev.dcdt[mm, :nv])[:, None, None]

        return [Group("clearance_mid", [(Order.PENETRATION, -1, m, j) for m, j in pairs], 1,
                      -tol, np.inf, lambda ev: mid.value(ev)[:, None],
                      [(layout.w_cols[kl], d_left), (layout.w_cols[kl + 1], d_right), (layout.dt_cols[mm], d_step)])]


class _Clearance:
    """``z - h(x, y)`` of feet above the terrain's clearance field and its derivative ``dz - h_x dx - h_y dy``
    w.r.t. the coordinates of their Jacobian, from ``points(ev) (n, 3)`` and ``jacobian(ev) (n, 3, c)``."""

    def __init__(self, terrain, key: str, points, jacobian):
        self.terrain, self.key, self.points, self.jacobian = terrain, key, points, jacobian

    def _field(self, ev):
        memo = ev.memo.get(self.key)
        if memo is None:
            p = self.points(ev)
            memo = ev.memo[self.key] = self.terrain.clearance_height(p[:, 0], p[:, 1])
        return memo

    def value(self, ev):
        return self.points(ev)[:, 2] - self._field(ev)[0]

    def row(self, ev):
        _, hx, hy = self._field(ev)
        J = self.jacobian(ev)
        return J[:, 2] - hx[:, None] * J[:, 0] - hy[:, None] * J[:, 1]


class BodyClearance(ConstraintSet):
    """The guarded parts of the body (:mod:`pdircol.model.collision`: legs, trunk, as balls) stay above the
    terrain's clearance field at every knot, as the feet in the air do (eq. 26 for the body, beyond the paper: a
    swinging shank would otherwise cut through a box's edge, as the shipped trot over the beam's did by 1.5 cm, and a
    bounding A1's calves into flat ground by 13 mm). A ball of radius ``rho`` against the
    terrain widened by ``rho``, whose heights are a standing foot sphere's centre's: ``z - h_rho(x, y) + r_foot -
    rho >= -tol``. Only the parts a plan's earlier round put into the terrain (``task.guarded_parts``, set by
    :mod:`pdircol.refinement`): from the start, the lower legs' rows alone cost the stairs trot its iteration
    limit. Between the knots the refinement splits the intervals a guarded part dips in
    (:func:`pdircol.accuracy.body_penetration`); measured and not kept instead: the same rows at the interval
    midpoints (A1's bound 288 iterations, 50 s; with the splits 193, 14 s)."""

    name = "body_clearance"

    def groups(self, layout, task, robot):
        if not task.guarded_parts:
            return []
        kin = BodyKinematics(robot, parts_named(robot, task.guarded_parts))
        offset = foot_radius(robot) - kin.radius
        out = []
        for rho in np.unique(kin.radius):
            swept = task.terrain.inflated(float(rho))
            points = np.flatnonzero(kin.radius == rho)
            kk, ii = (a.ravel() for a in np.meshgrid(np.arange(1, layout.n_knots), points, indexing="ij"))
            knots = _Clearance(swept, f"body_clearance_{rho:g}", lambda ev, kk=kk, ii=ii: ev.bodyK[kk, ii],
                               lambda ev, kk=kk, ii=ii: ev.JbodyK[kk, ii])  # fmt: skip
            out.append(Group("body_clearance", [(Order.BODY_CLEARANCE, int(k), int(i)) for k, i in
                                                zip(kk, ii, strict=True)], 1,
                             -task.penetration_tolerance - offset[ii, None], np.inf,
                             lambda ev, c=knots: c.value(ev)[:, None],
                             [(layout.s_cols[kk], lambda ev, c=knots: c.row(ev)[:, None, :])]))  # fmt: skip
        return out


class StanceDrift(ConstraintSet):
    """Stance feet stay within ``limits.stance_drift`` of their touchdown point: a bound on the collocation drift
    (the dynamics keep the foot still only at knots and midpoints), inactive when it is small. Per-axis boxes of
    half-width limit / sqrt(3), so the Euclidean norm stays within the limit."""

    name = "stance_drift"

    def groups(self, layout, task, robot):
        drift, _ = stance_points(layout)
        box = task.stance_drift / np.sqrt(3.0)
        out = []
        for moving in (True, False):  # touchdown at a later knot, or at the fixed first one (no derivative)
            sel = [(k, j, ktd) for k, j, ktd in drift if (ktd > 0) == moving]
            dk, dj, dtd = int_columns(sel, 3)
            parts = [(layout.s_cols[dk], lambda ev, dk=dk, dj=dj: ev.JK[dk, dj])]
            if moving:
                parts.append((layout.s_cols[dtd], lambda ev, dtd=dtd, dj=dj: -ev.JK[dtd, dj]))
            out.append(Group("stance_drift", [(Order.STANCE, k, j, 0) for k, j, _ in sel], 3, -box, box,
                             lambda ev, dk=dk, dj=dj, dtd=dtd: ev.pK[dk, dj] - ev.pK[dtd, dj], parts))  # fmt: skip
        return out


class StanceSpeed(ConstraintSet):
    """Stance feet are (nearly) still at the knots: speed within ``limits.stance_speed`` (per-axis boxes of
    limit / sqrt(3))."""

    name = "stance_speed"

    def velocity_points(self, layout, task, robot):
        return tuple(int_columns(stance_points(layout)[1], 2))

    def groups(self, layout, task, robot):
        speed = stance_points(layout)[1]
        sk, sj = int_columns(speed, 2)
        box = task.stance_speed / np.sqrt(3.0)
        return [Group("stance_speed", [(Order.STANCE, k, j, 1) for k, j in speed], 3, -box, box,
                      lambda ev: ev.velK[sk, sj],
                      [(layout.s_cols[sk], lambda ev: ev.WsK[sk, sj]),
                       (layout.v_cols[sk], lambda ev: ev.WvK[sk, sj])])]  # fmt: skip


class SwingHeight(ConstraintSet):
    """Swing feet are at least ``limits.swing_height`` above the ground at the middle knot of each phase they
    swing in (``layout.swing_knot``: on a refined mesh the first mesh's middle knot, carried over)."""

    name = "swing_height"

    def groups(self, layout, task, robot):
        if task.swing_height <= 0:
            return []
        swing = [(p, k, j) for p, k in enumerate(layout.swing_knot) for j in range(layout.nfeet)
                 if not layout.contacts[p][j] and k > 0]  # fmt: skip
        wp, wk, wj = int_columns(swing, 3)
        lo = task.swing_height
        if task.footholds is not None:  # above the higher of the surfaces it leaves and lands on
            lo = lo + np.array([neighbour_heights(layout, task.footholds, p, j) for p, j in zip(wp, wj, strict=True)])
            lo = lo.reshape(-1, 1)
        return [Group("swing_height", [(Order.SWING, p, j) for p, _, j in swing], 1, lo, np.inf,
                      lambda ev: ev.pK[wk, wj, 2][:, None],
                      [(layout.s_cols[wk], lambda ev: ev.JK[wk, wj, 2][:, None])])]  # fmt: skip
