"""Phase switches (paper section IV.B): continuity, the projected impact (eq. 22) and the friction cone of its
impulses (eq. 19, 25), guards (eq. 18), lift-off force (section VI.A.1), impulse bound (section VII.2) and the landing
feet's touchdown speed."""

from __future__ import annotations

import math

import numpy as np

from ...model.friction import impulse_cone
from ..footholds import stance_friction
from ..sparse import BoundaryItem, Group, Order, int_columns
from .base import ConstraintSet
from .contact import above_plane, above_plane_jacobian, surface_frames


def _switch_knots(layout):
    """Pre- and post-switch knots of every boundary."""
    return int_columns([(b.k_minus, b.k_plus) for b in layout.boundaries], 2)


def landing_boundaries(layout) -> list[int]:
    return [bi for bi, b in enumerate(layout.boundaries) if b.landing]


def landing_feet(layout) -> list[tuple[int, int]]:
    """``(boundary, foot)`` of every foot that lands."""
    return [(bi, j) for bi in landing_boundaries(layout) for j in layout.boundaries[bi].landing]


def landing_points(layout):
    """``(guards, knots, feet)``: every landing ``(boundary, foot)`` with its pre-impact knot and foot index."""
    km, _ = _switch_knots(layout)
    guards = landing_feet(layout)
    return guards, km[[bi for bi, _ in guards]], np.array([j for _, j in guards], dtype=int)


def _key(bi, item, *foot):
    return (Order.BOUNDARY, bi, item, *foot)


class PositionContinuity(ConstraintSet):
    """``q`` is continuous across every switch."""

    name = "q_continuity"

    def groups(self, layout, task, robot):
        km, kp = _switch_knots(layout)
        eye = np.eye(layout.nv)
        s = layout.s_cols
        return [Group("q_continuity", [_key(bi, BoundaryItem.POSITION) for bi in range(len(km))], layout.nv, 0.0, 0.0,
                      lambda ev: ev.S[kp] - ev.S[km], [(s[km], -eye), (s[kp], eye)])]  # fmt: skip


class ImpactVelocity(ConstraintSet):
    """The projected impact (eq. 22) where feet land: ``v+`` is the post-impact velocity of ``v-``
    (:class:`~pdircol.model.dynamics.ImpactMap`); elsewhere the velocity is continuous (lift-off)."""

    name = "impact"

    def groups(self, layout, task, robot):
        km, kp = _switch_knots(layout)
        eye = np.eye(layout.nv)
        s, v = layout.s_cols, layout.v_cols
        li = landing_boundaries(layout)
        kml, kpl = km[li], kp[li]
        impact = Group("impact", [_key(bi, BoundaryItem.VELOCITY) for bi in li], layout.nv, 0.0, 0.0,
                       lambda ev: ev.V[kpl] - np.array([ev.impacts[bi][0] for bi in li]),
                       [(s[kml], lambda ev: -np.array([ev.impact_derivatives[bi][1] for bi in li])),
                        (v[kml], lambda ev: -np.array([ev.impact_derivatives[bi][2] for bi in li])),
                        (v[kpl], eye)])  # fmt: skip
        ci = [bi for bi, b in enumerate(layout.boundaries) if not b.landing]
        kmc, kpc = km[ci], kp[ci]
        continuity = Group("v_continuity", [_key(bi, BoundaryItem.VELOCITY) for bi in ci], layout.nv, 0.0, 0.0,
                           lambda ev: ev.V[kpc] - ev.V[kmc], [(v[kmc], -eye), (v[kpc], eye)])  # fmt: skip
        return [impact, continuity]


class ImpulseFriction(ConstraintSet):
    """The impact's impulses (eq. 19) in the friction cone (eq. 25 about each surface's normal, smoothed through the
    origin: :func:`pdircol.model.friction.impulse_cone`): at every landing each foot of the new contact set is pushed,
    not pulled, and sideways by at most ``mu`` times its normal impulse. ``Lambda(q, v-)`` and its derivatives are
    Pinocchio's impulse dynamics (the pre-impact knot's ``s`` and ``v``). ``limits.impulse_friction = false``: off
    (the paper's formulation).

    Why: eq. 22 stops every foot of the new set, whatever impulse that takes, and the cones of eq. 24-25 hold only
    the forces between impacts. Measured on the shipped plans without it: landing impulses 0.6-0.97 times their
    normal impulse sideways (mu 0.4) on the jumps and hops, and a pulling one (-0.19 N s) on a jump_forward hind foot.
    """

    name = "impulse_friction"

    def groups(self, layout, task, robot):
        if not task.impulse_friction:
            return []
        frames = surface_frames(layout, task)  # per phase: (nst, 3, 3) transposed surface frames, or None
        mu = stance_friction(layout, task)
        s, v = layout.s_cols, layout.v_cols
        out = []
        for bi in landing_boundaries(layout):
            b = layout.boundaries[bi]
            p = int(layout.knot_phase[b.k_plus])
            R = np.broadcast_to(np.eye(3), (sum(b.new), 3, 3)) if frames[p] is None else frames[p]

            def impulses(ev, bi=bi, R=R):  # in the surface frames, (nst, 3)
                return np.einsum("fij,fj->fi", R, ev.impacts[bi][3].reshape(-1, 3))

            def gradient(ev, which, bi=bi, R=R, p=p, impulses=impulses):
                grad = np.einsum("fi,fij->fj", impulse_cone(impulses(ev), mu[p])[1], R)
                return np.einsum("fj,fjc->fc", grad, ev.impact_derivatives[bi][which].reshape(len(R), 3, -1))[None]

            out.append(Group("impulse_friction", [(Order.IMPULSE_CONE, bi)], len(R), -np.inf, 0.0,
                             lambda ev, p=p, f=impulses: impulse_cone(f(ev), mu[p])[0][None],
                             [(s[b.k_minus][None], lambda ev, g=gradient: g(ev, 4)),
                              (v[b.k_minus][None], lambda ev, g=gradient: g(ev, 5))]))  # fmt: skip
        return out


class ImpulseBound(ConstraintSet):
    """``|v+ - v-| <= limits.impulse_bound`` at every landing (section VII.2), when the task sets it."""

    name = "impulse_bound"

    def groups(self, layout, task, robot):
        if task.impulse_bound is None:
            return []
        km, kp = _switch_knots(layout)
        li = landing_boundaries(layout)
        kml, kpl = km[li], kp[li]
        d, eye, v = task.impulse_bound, np.eye(layout.nv), layout.v_cols
        return [Group("impulse_bound", [_key(bi, BoundaryItem.IMPULSE) for bi in li], layout.nv, -d, d,
                      lambda ev: ev.V[kpl] - ev.V[kml], [(v[kml], -eye), (v[kpl], eye)])]  # fmt: skip


class LandingGuard(ConstraintSet):
    """Guard (eq. 18): a landing foot is on the ground at the switch (``z <= limits.guard_tolerance``; the
    penetration bound keeps it above).

    On terrain, on its assigned surface, and approaching it (vertical velocity <= 0 at the pre-impact knot, the
    guard crossed from above; rows ``guard_approach``): a foot that arrived rising would have dipped below the
    surface just before, between the collocation points.
    """

    name = "guard"

    def velocity_points(self, layout, task, robot):
        if task.footholds is None:
            return super().velocity_points(layout, task, robot)
        return landing_points(layout)[1:]

    def groups(self, layout, task, robot):
        guards, gk, gj = landing_points(layout)
        keys = [_key(bi, BoundaryItem.GUARD, j) for bi, j in guards]
        if task.footholds is None:
            return [Group("guard", keys, 1, -np.inf, task.guard_tolerance, lambda ev: ev.pK[gk, gj, 2][:, None],
                          [(layout.s_cols[gk], lambda ev: ev.JK[gk, gj, 2][:, None])])]  # fmt: skip
        # on terrain: on the plane z = offset + slope x + slope_y y of the surface the foot lands on, approaching it
        regions = [task.footholds[(j, bi + 1)] for bi, j in guards]
        off = np.array([r.offset for r in regions]).reshape(-1, 1)
        sl, sly = np.array([r.slope for r in regions]), np.array([r.slope_y for r in regions])
        approach = [_key(bi, BoundaryItem.GUARD_APPROACH, j) for bi, j in guards]
        return [Group("guard", keys, 1, -np.inf, task.guard_tolerance + off,
                      lambda ev: above_plane(ev, gk, gj, sl, sly),
                      [(layout.s_cols[gk], lambda ev: above_plane_jacobian(ev, gk, gj, sl, sly))]),
                Group("guard_approach", approach, 1, -np.inf, 0.0, lambda ev: ev.velK[gk, gj, 2][:, None],
                      [(layout.s_cols[gk], lambda ev: ev.WsK[gk, gj, 2][:, None]),
                       (layout.v_cols[gk], lambda ev: ev.WvK[gk, gj, 2][:, None])])]  # fmt: skip


class TouchdownSpeed(ConstraintSet):
    """A landing foot arrives nearly vertically: its horizontal speed just before impact is within
    ``limits.touchdown_speed`` (no sliding at impact)."""

    name = "touchdown_speed"

    def velocity_points(self, layout, task, robot):
        if not math.isfinite(task.touchdown_speed):
            return super().velocity_points(layout, task, robot)
        return landing_points(layout)[1:]

    def groups(self, layout, task, robot):
        if not math.isfinite(task.touchdown_speed):
            return []
        guards, gk, gj = landing_points(layout)
        vt = task.touchdown_speed
        return [Group("touchdown_speed", [_key(bi, BoundaryItem.TOUCHDOWN_SPEED, j) for bi, j in guards], 2, -vt, vt,
                      lambda ev: ev.velK[gk, gj, :2],
                      [(layout.s_cols[gk], lambda ev: ev.WsK[gk, gj, :2]),
                       (layout.v_cols[gk], lambda ev: ev.WvK[gk, gj, :2])])]  # fmt: skip


class LiftoffForce(ConstraintSet):
    """A lifting foot unloads before it leaves (section VI.A.1): at the last knot before lift-off its vertical contact
    force is at most ``limits.liftoff_force`` (rows ``liftoff_force``) and the two components of its force tangential
    to its surface are zero (rows ``liftoff_tangential``; on level ground ``fx = fy = 0``).

    The tangential rows take next to nothing from a plan: under ``liftoff_force`` (0.085 N on HyQ) the cone already
    held that force below ``mu`` times it (0.034 N). What they remove is the smoothed cone's apex at that knot: its row
    ``sqrt(ft^2 + eps^2) - mu fn`` bends with curvature ``1 / eps`` (eps = 1 mN) in the tangential force there, so its
    linearization fails for any step that changes ``ft`` by more than a millinewton. With ``ft`` pinned by rows
    linear in the forces the cone row is constant along the rows' null space. Measured over the 34 shipped and 26
    minimal tasks (one start each, all accurate either way): 2274 -> 1534 iterations, fewer on 53, more on 7 (README).
    """

    name = "liftoff_force"

    def groups(self, layout, task, robot):
        if not math.isfinite(task.liftoff_force):
            return []
        km, _ = _switch_knots(layout)
        lift = []  # (boundary = its old phase, foot, index of the foot among the old phase's stance feet)
        for bi, b in enumerate(layout.boundaries):
            stance = [j for j in range(layout.nfeet) if b.old[j]]
            lift += [(bi, j, stance.index(j)) for j in b.lifting]
        if not lift:
            return []
        cols = layout.w_cols[km[[bi for bi, _, _ in lift]]]
        frames = surface_frames(layout, task)  # per phase: the stance feet's transposed surface frames, or None
        # per lifting foot: its force's rows in lambda, and the (2, 3) map from them to its tangential components
        forces = [slice(3 * i, 3 * i + 3) for _, _, i in lift]
        tangent = np.array([np.eye(3)[:2] if frames[bi] is None else frames[bi][i][:2] for bi, _, i in lift])

        def tangential(lam):  # lam[n]: the old phase's forces (or their derivatives) at its last knot
            return np.array([tangent[n] @ lam[n][forces[n]] for n in range(len(lift))])

        return [Group("liftoff_force", [_key(bi, BoundaryItem.LIFTOFF, j) for bi, j, _ in lift], 1, -np.inf,
                      task.liftoff_force, lambda ev: np.array([[ev.lamK[bi][-1, 3 * i + 2]] for bi, _, i in lift]),
                      [(cols, lambda ev: np.array([ev.LK[bi][-1, 3 * i + 2][None] for bi, _, i in lift]))]),
                Group("liftoff_tangential", [(Order.LIFTOFF_TANGENTIAL, bi, j) for bi, j, _ in lift], 2,
                      0.0, 0.0, lambda ev: tangential([ev.lamK[bi][-1] for bi, _, _ in lift]),
                      [(cols, lambda ev: tangential([ev.LK[bi][-1] for bi, _, _ in lift]))])]  # fmt: skip
