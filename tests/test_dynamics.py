"""The NLP's dynamics against the explicit projected dynamics (eq. 13, 22, 24) and finite differences."""

import itertools

import numpy as np
import pinocchio as pin
import pytest

from pdircol.model import projected
from pdircol.model.coordinates import base_rates, from_pinocchio, to_pinocchio
from pdircol.model.dynamics import FootKinematics, ImpactMap, PhaseDynamics


def _state(r, rng, mask):
    q = pin.integrate(r.model, r.q_stand, 0.15 * rng.standard_normal(r.nv))
    v = rng.standard_normal(r.nv)
    if any(mask):
        Jc = projected.constraint_jacobian(r, q, mask)
        v = projected.projector(Jc) @ v  # on the constraint manifold
    return from_pinocchio(q), v, 30 * rng.standard_normal(r.nu)


def test_coordinates_roundtrip_and_rates():
    rng = np.random.default_rng(0)
    rpy = rng.uniform(-1, 1, (5, 3))
    vb = rng.standard_normal((5, 6))
    rate, d_rate, K, Kinv = base_rates(rpy, vb)
    for i in range(5):
        s = np.r_[rng.standard_normal(3), rpy[i], np.zeros(2)]
        assert np.allclose(from_pinocchio(to_pinocchio(s)), s, atol=1e-12)
        np.testing.assert_allclose(K[i] @ Kinv[i], np.eye(6), atol=1e-12)
        np.testing.assert_allclose(K[i, 3:, 3:], pin.rpy.computeRpyJacobianInverse(rpy[i], pin.LOCAL), atol=1e-12)
        for c in range(3):
            e = np.zeros((1, 3))
            e[0, c] = 1e-6
            rp, *_ = base_rates(rpy[i : i + 1] + e, vb[i : i + 1])
            rm, *_ = base_rates(rpy[i : i + 1] - e, vb[i : i + 1])
            np.testing.assert_allclose((rp[0] - rm[0]) / 2e-6, d_rate[i, :, c], atol=1e-7)


@pytest.mark.parametrize("mask", list(itertools.product([False, True], repeat=4)))
def test_phase_dynamics_matches_projected_dynamics(hyq, mask):
    """qdd of the NLP = eq. 13; forces = eq. 24; rate of s = eq. 16; relative 1e-9."""
    rng = np.random.default_rng(sum(mask))
    dyn = PhaseDynamics(hyq, mask)
    for _ in range(2):
        s, v, tau = _state(hyq, rng, mask)
        ev = dyn.evaluate(s[None], v[None], tau[None], derivatives=False)
        q = to_pinocchio(s)
        ref = projected.projected_dynamics(hyq, q, v, tau, mask)
        a = ev.f[0, hyq.nv :]
        assert np.abs(a - ref.qdd).max() <= 1e-9 * max(1.0, np.abs(ref.qdd).max())
        if any(mask):
            lam = projected.contact_forces(hyq, q, v, tau, ref.qdd, mask).ravel()
            assert np.abs(ev.lam[0] - lam).max() <= 1e-9 * max(1.0, np.abs(lam).max())
        vq = pin.integrate(hyq.model, q, 1e-7 * v)
        np.testing.assert_allclose(ev.f[0, :6], (from_pinocchio(vq) - s)[:6] / 1e-7, atol=1e-5)


@pytest.mark.parametrize("mask", [(True,) * 4, (True, False, False, True), (False,) * 4])
def test_phase_dynamics_derivatives_finite_differences(hyq, mask):
    rng = np.random.default_rng(3)
    dyn = PhaseDynamics(hyq, mask)
    s, v, tau = _state(hyq, rng, mask)
    x = np.r_[s, v]
    ev = dyn.evaluate(s[None], v[None], tau[None])
    nv = hyq.nv

    def f(x, u):
        e = dyn.evaluate(x[None, :nv], x[None, nv:], u[None], derivatives=False)
        return np.r_[e.f[0], e.lam[0]]

    eps = 1e-6
    Jx = np.array([(f(x + eps * e, tau) - f(x - eps * e, tau)) / (2 * eps) for e in np.eye(2 * nv)]).T
    Ju = np.array([(f(x, tau + eps * e) - f(x, tau - eps * e)) / (2 * eps) for e in np.eye(hyq.nu)]).T
    an_x = np.r_[ev.A[0], ev.Lx[0]]
    an_u = np.r_[ev.B[0], ev.Lu[0]]
    assert np.abs(an_x - Jx).max() <= 1e-6 * max(1.0, np.abs(Jx).max())
    assert np.abs(an_u - Ju).max() <= 1e-6 * max(1.0, np.abs(Ju).max())


def test_impact_map_matches_eq22_and_fd(hyq):
    rng = np.random.default_rng(4)
    mask = (True, False, True, True)
    imp = ImpactMap(hyq, mask)
    s = from_pinocchio(pin.integrate(hyq.model, hyq.q_stand, 0.1 * rng.standard_normal(hyq.nv)))
    vm = rng.standard_normal(hyq.nv)
    vp, d_ds, d_dv, lam, dlam_ds, dlam_dv = imp.evaluate(s, vm)
    ref = projected.impact_map(hyq, to_pinocchio(s), vm, mask)
    assert np.abs(vp - ref).max() <= 1e-9 * np.abs(ref).max()
    # the impulses against eq. 19 solved independently (least squares of Jc^T Lambda = M (v+ - v-))
    lam_ref = projected.impact_impulse(hyq, to_pinocchio(s), vm, ref, mask).ravel()
    assert np.abs(lam - lam_ref).max() <= 1e-9 * np.abs(lam_ref).max()
    eps = 1e-6

    def fd(out):  # central differences of evaluate()[out] w.r.t. s and v-
        d_s = [imp.evaluate(s + eps * e, vm, False)[out] - imp.evaluate(s - eps * e, vm, False)[out] for e in I]
        d_v = [imp.evaluate(s, vm + eps * e, False)[out] - imp.evaluate(s, vm - eps * e, False)[out] for e in I]
        return np.array(d_s).T / (2 * eps), np.array(d_v).T / (2 * eps)

    I = np.eye(hyq.nv)
    for out, (an_s, an_v) in ((0, (d_ds, d_dv)), (3, (dlam_ds, dlam_dv))):  # v+ and the impulses
        fd_s, fd_v = fd(out)
        assert np.abs(an_s - fd_s).max() <= 1e-6 * max(1.0, np.abs(fd_s).max())
        assert np.abs(an_v - fd_v).max() <= 1e-6 * max(1.0, np.abs(fd_v).max())


def test_impulse_cone_admits_zero_and_leaves_the_exact_cone_by_at_most_eps():
    from pdircol.model.friction import IMPULSE_EPS, impulse_cone, margin

    rng = np.random.default_rng(0)
    f = rng.standard_normal((2000, 3)) * np.array([0.01, 0.01, 0.02]) + np.array([0.0, 0.0, 0.005])
    g, grad = impulse_cone(f, 0.4)
    assert impulse_cone(np.zeros(3), 0.4)[0] == 0.0  # a touchdown at zero speed is allowed
    inside = g <= 0
    assert inside.any() and (~inside).any()
    assert np.all(margin(f[inside], 0.4) >= -IMPULSE_EPS)  # at most eps beyond the exact cone
    assert np.all(margin(f[~inside], 0.4) < IMPULSE_EPS)
    assert np.all(g[f[:, 2] < 0] > 0)  # a pulling impulse is outside
    eps = 1e-8
    fd = np.stack([(impulse_cone(f + eps * e, 0.4)[0] - impulse_cone(f - eps * e, 0.4)[0]) / (2 * eps)
                   for e in np.eye(3)], axis=1)  # fmt: skip
    np.testing.assert_allclose(grad, fd, atol=1e-5)


def test_foot_kinematics_derivatives(hyq):
    rng = np.random.default_rng(5)
    kin = FootKinematics(hyq)
    s = from_pinocchio(pin.integrate(hyq.model, hyq.q_stand, 0.2 * rng.standard_normal(hyq.nv)))
    v = rng.standard_normal(hyq.nv)
    p, vel, Ps, Ws, Wv = kin.evaluate(s[None], v[None])
    np.testing.assert_allclose(p[0], hyq.foot_positions(to_pinocchio(s)), atol=1e-12)
    np.testing.assert_allclose(vel[0], hyq.foot_velocities(to_pinocchio(s), v), atol=1e-12)
    eps = 1e-6

    def pv(s, v):
        a, b, *_ = kin.evaluate(s[None], v[None], derivatives=False)
        return np.r_[a.ravel(), b.ravel()]

    fd = np.array([(pv(s + eps * e, v) - pv(s - eps * e, v)) / (2 * eps) for e in np.eye(hyq.nv)]).T
    n = 3 * hyq.nfeet
    np.testing.assert_allclose(Ps[0].reshape(n, -1), fd[:n], atol=1e-7)
    np.testing.assert_allclose(Ws[0].reshape(n, -1), fd[n:], atol=1e-6)
