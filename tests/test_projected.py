"""Projected dynamics (eqs. 10-14, 19-22, 24) against Pinocchio's KKT contact dynamics, on HyQ.

Errors are relative: ``rel(a, b) = max|a - b| / max(max|b|, 1)`` (the floor of 1 in SI units keeps near-zero
references, e.g. a foot force of a few mN, from inflating the ratio). ``TOL = 1e-9`` is the agreement of
two double-precision solves of the same linear system with condition numbers up to ~1e5.
"""

import itertools

import numpy as np
import pinocchio as pin
import pytest

from pdircol.model import projected as pj
from pdircol.model.robot import load_robot

TOL = 1e-9
FEET = ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]
MASKS = list(itertools.product([False, True], repeat=4))
SEEDS = [0, 1, 2]


def rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    if b.size == 0:
        return 0.0
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1.0))


@pytest.fixture(scope="module")
def r():
    return load_robot("hyq", FEET, torque_limit=120.0)


def random_state(r, seed, mask):
    """q near standing, v on the constraint manifold of ``mask`` (Jc v = 0), tau of tens of Nm."""
    rng = np.random.default_rng(seed)
    q = pin.integrate(r.model, r.q_stand, 0.2 * rng.standard_normal(r.nv))
    Jc = pj.constraint_jacobian(r, q, mask)
    v = pj.projector(Jc) @ rng.standard_normal(r.nv)
    tau = 30.0 * rng.standard_normal(r.nu)
    v_minus = rng.standard_normal(r.nv)  # not on the manifold: for impacts
    return q, v, tau, v_minus


def kkt(r, q, v, tau, mask):
    """Pinocchio's constrained forward dynamics: (qdd, lambda (k, 3))."""
    tau_full = np.r_[np.zeros(6), tau]
    if not any(mask):
        return pin.aba(r.model, r.model.createData(), q, v, tau_full), np.zeros((0, 3))
    cs = r.contact_set(mask)
    a = pin.constraintDynamics(r.model, cs.data, q, v, tau_full, cs.models, cs.datas, r.prox)
    return a.copy(), cs.data.lambda_c.copy().reshape(-1, 3)


@pytest.mark.parametrize("mask", MASKS, ids=lambda m: "".join("x" if b else "." for b in m))
def test_qdd_and_forces_match_kkt(r, mask):
    for seed in SEEDS:
        q, v, tau, _ = random_state(r, seed, mask)
        t = pj.projected_dynamics(r, q, v, tau, mask)
        a_ref, lam_ref = kkt(r, q, v, tau, mask)
        assert rel(t.qdd, a_ref) < TOL
        lam = pj.contact_forces(r, q, v, tau, t.qdd, mask)
        assert lam.shape == (sum(mask), 3)
        assert rel(lam, lam_ref) < TOL
        # eq. 8 (eta): the accelerations are constraint-consistent.
        drift = pj.constraint_drift(r, q, v, mask)
        Ja = t.Jc @ t.qdd
        assert rel(Ja + drift, np.zeros_like(drift)) < TOL * max(np.abs(Ja).max(initial=1.0), 1.0)
        # eq. 5 with the forces of eq. 24.
        assert rel(t.M @ t.qdd + t.h, t.S.T @ tau + t.Jc.T @ lam.ravel()) < TOL


@pytest.mark.parametrize("mask", MASKS, ids=lambda m: "".join("x" if b else "." for b in m))
def test_impact_map_matches_pinocchio(r, mask):
    for seed in SEEDS:
        q, _, _, v_minus = random_state(r, seed, mask)
        v_plus = pj.impact_map(r, q, v_minus, mask)
        Jc = pj.constraint_jacobian(r, q, mask)
        assert rel(Jc @ v_plus, np.zeros(Jc.shape[0])) < TOL
        Lam = pj.impact_impulse(r, q, v_minus, v_plus, mask)
        if not any(mask):
            assert np.array_equal(v_plus, v_minus) or rel(v_plus, v_minus) < TOL
            continue
        cs = r.contact_set(mask)
        v_ref = pin.impulseDynamics(r.model, cs.data, q, v_minus, cs.models, cs.datas, 0.0, r.prox)
        assert rel(v_plus, v_ref) < TOL
        assert rel(Lam, cs.data.impulse_c.reshape(-1, 3)) < TOL


@pytest.mark.parametrize("mask", MASKS, ids=lambda m: "".join("x" if b else "." for b in m))
def test_projector_properties(r, mask):
    q, _, _, _ = random_state(r, 0, mask)
    Jc = pj.constraint_jacobian(r, q, mask)
    P = pj.projector(Jc)
    assert Jc.shape == (3 * sum(mask), r.nv)
    assert np.abs(P @ P - P).max() < TOL
    assert np.abs(P - P.T).max() < TOL
    assert np.abs(Jc @ P).max(initial=0.0) < TOL * max(np.abs(Jc).max(initial=1.0), 1.0)
    rank_J = np.linalg.matrix_rank(Jc) if Jc.size else 0
    assert np.linalg.matrix_rank(P) == r.nv - rank_J


def test_flight_is_unconstrained(r):
    """No stance feet: P = I, C = 0, Mc = M and eq. 13 reduces to qdd = M^-1 (S^T tau - h)."""
    mask = (False,) * 4
    for seed in SEEDS:
        q, v, tau, _ = random_state(r, seed, mask)
        t = pj.projected_dynamics(r, q, v, tau, mask)
        assert np.array_equal(t.P, np.eye(r.nv))
        assert np.array_equal(t.C, np.zeros((r.nv, r.nv)))
        assert np.array_equal(t.Mc, t.M)
        assert rel(t.qdd, np.linalg.solve(t.M, t.S.T @ tau - t.h)) < TOL
        assert pj.contact_forces(r, q, v, tau, t.qdd, mask).shape == (0, 3)


def test_rank_deficient_jacobian(r):
    """Duplicated contact rows (the same foot twice, or a repeated z row) change nothing physical.

    Rows of lf_foot (0-2) and rf_foot (3-5) are stacked by hand; each duplicated Jc is compared with the
    full-rank Jc of its distinct rows.
    """
    two = (True, True, False, False)
    q, v, tau, _ = random_state(r, 1, (False,) * 4)
    M, S = pj.mass_matrix(r, q), pj.selection_matrix(r)
    J = pj.constraint_jacobian(r, q, two)
    for pick in ([0, 1, 2, 0, 1, 2], [0, 1, 2, 3, 4, 5, 2], [0, 1, 2, 3, 4, 5, 0, 1, 2, 3, 4, 5]):
        base = sorted(set(pick))
        Jd, Jb = J[pick], J[base]
        assert np.linalg.matrix_rank(Jd) == len(base) < len(pick)
        P, Pb = pj.projector(Jd), pj.projector(Jb)
        assert np.abs(P @ P - P).max() < TOL and np.abs(P - P.T).max() < TOL and np.abs(Jd @ P).max() < TOL
        assert np.abs(P - Pb).max() < TOL
        # eq. 13 on the manifold of the distinct rows.
        vb = Pb @ v
        dJ = pj.constraint_jacobian_rate(r, q, vb, two)
        C, Cb = pj.projector_rate(Jd, dJ[pick]), pj.projector_rate(Jb, dJ[base])
        assert rel(C, Cb) < TOL
        h = pin.rnea(r.model, r.data, q, vb, np.zeros(r.nv))
        qdd = pj.projected_acceleration(M, h, S, tau, P, C, vb)
        qdd_b = pj.projected_acceleration(M, h, S, tau, Pb, Cb, vb)
        assert rel(qdd, qdd_b) < TOL
        assert rel(Jb @ qdd, -dJ[base] @ vb) < TOL  # eq. 8
        # Forces: minimum norm, i.e. a duplicated row's force is shared equally; the totals agree.
        b = M @ qdd + h - S.T @ tau
        lam, lam_b = pj.forces_from_residual(Jd, b), pj.forces_from_residual(Jb, b)
        assert rel(Jd.T @ lam, b) < TOL
        total = np.zeros(len(base))
        np.add.at(total, np.searchsorted(base, pick), lam)
        assert rel(total, lam_b) < TOL
        dup = [c for c in range(len(pick)) if pick.count(pick[c]) > 1]
        assert rel(lam[dup], np.asarray(lam_b)[np.searchsorted(base, np.asarray(pick)[dup])] / 2) < TOL
    # The full-rank pair against Pinocchio, as in the mask tests.
    vb = pj.projector(J) @ v
    t = pj.projected_dynamics(r, q, vb, tau, two)
    assert rel(t.qdd, kkt(r, q, vb, tau, two)[0]) < TOL


@pytest.mark.parametrize("on_manifold", [True, False])
def test_projector_rate_finite_difference(r, on_manifold):
    """C = dP/dt by a central difference along q(t) = integrate(q, v t).

    Step 1e-5: truncation ~ eps^2 |P'''| / 6 ~ 1e-10, round-off ~ 1e-16 / eps ~ 1e-11 (P is O(1));
    tolerance 1e-7 relative to max|C| leaves margin for large |v|. C is the true time derivative, so it
    holds off the manifold too.
    """
    eps = 1e-5
    for mask in [(True, False, False, False), (True, True, False, True), (True,) * 4]:
        q, v, _, v_minus = random_state(r, 2, mask)
        if not on_manifold:
            v = v_minus
        C = pj.projector_rate(pj.constraint_jacobian(r, q, mask), pj.constraint_jacobian_rate(r, q, v, mask))

        def P_at(t, q=q, v=v, mask=mask):
            return pj.projector(pj.constraint_jacobian(r, pin.integrate(r.model, q, v * t), mask))

        C_fd = (P_at(eps) - P_at(-eps)) / (2 * eps)
        assert np.abs(C - C_fd).max() < 1e-7 * max(np.abs(C).max(), 1.0)
        assert np.abs(C - C.T).max() < TOL


def test_drift_is_jacobian_rate_times_v(r):
    """Pinocchio LOCAL_WORLD_ALIGNED dJ: Jdot v is the classical acceleration, on or off the manifold."""
    mask = (True,) * 4
    q, v, _, v_minus = random_state(r, 0, mask)
    for vel in (v, v_minus):
        drift = pj.constraint_drift(r, q, vel, mask)
        assert rel(pj.constraint_jacobian_rate(r, q, vel, mask) @ vel, drift) < TOL


@pytest.mark.parametrize("mask", [(True, True, True, True), (True, False, False, True), (False,) * 4])
def test_motion_torque_explains_the_motion(r, mask):
    """The initial guess's torques (pdircol.model.posture.motion_torque): with contact forces they balance
    Pinocchio's RNEA of the motion, ``S^T tau + Jc^T f = M a + h``."""
    from pdircol.model.posture import motion_torque

    rng = np.random.default_rng(3)
    q = r.q_stand.copy()
    v, a = rng.standard_normal(r.nv), rng.standard_normal(r.nv)
    tau = motion_torque(r, q, mask, v, a)
    rhs = pin.rnea(r.model, r.data, q, v, a) - pj.selection_matrix(r).T @ tau
    if any(mask):
        Jc = pj.constraint_jacobian(r, q, mask)
        f = np.linalg.lstsq(Jc.T, rhs, rcond=None)[0]
        rhs = rhs - Jc.T @ f
    # four or two stance feet: 12 + 12 or 12 + 6 unknowns for 18 equations, the base rows need the forces; in flight
    # the base rows cannot be met by torques (the least-squares residual is the base's), the joint rows are exact
    np.testing.assert_allclose(rhs[6:], 0.0, atol=1e-9)
    if sum(mask) == 4:
        np.testing.assert_allclose(rhs, 0.0, atol=1e-9)
