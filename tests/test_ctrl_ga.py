"""Issue 3, item 3: the GA of Theorem 2 by (41)-(43), (48) and by the reduced Lagrangian (52)."""
import math

import numpy as np
import pytest

from controller_fmu.constraints import Poly63
from controller_fmu.coordinates import GACoordinates
from controller_fmu.ga import GeneralizedAcrobot
from plant_fmu.mechanics import LinkChain

H0, HT = math.pi - 0.5, math.pi + 0.5


def _ga(n=4, ga=3, seed=0):
    rng = np.random.default_rng(seed)
    if n == 4 and ga == 3:
        cons = {2: Poly63(-0.1, 0.1, H0, HT), 4: Poly63(0.1, 0.2, H0, HT)}
    else:
        cons = {j: Poly63(rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), H0, HT)
                for j in range(2, n + 1) if j != ga}
    return GeneralizedAcrobot(GACoordinates(LinkChain.default(n), ga, cons)), rng


def _random_ga_state(rng):
    return np.array([rng.uniform(-0.5, 0.5), rng.uniform(H0 - 0.1, HT + 0.1)]), rng.normal(size=2)


@pytest.mark.parametrize("n,ga", [(4, 3), (4, 2), (4, 4), (5, 3), (3, 2), (2, 2)])
def test_first_rows_agree_1e10(n, ga):
    """ERRATA item 7: paper's and Lagrangian GA agree in the first row (D, C, G) to 1e-10."""
    model, rng = _ga(n, ga)
    for _ in range(25):
        qb, qbd = _random_ga_state(rng)
        Dp, Cp, Gp = model.paper_matrices(qb, qbd)
        DL, CL, GL = model.lagrangian_matrices(qb, qbd)
        np.testing.assert_allclose(Dp[0], DL[0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(Cp[0], CL[0], rtol=0, atol=1e-10)
        assert abs(Gp[0] - GL[0]) < 1e-10
        # the fast closed forms used by the controller
        d11, d12 = model.fast.d11_d12(qb[1])
        assert abs(d11 - DL[0, 0]) < 1e-10 and abs(d12 - DL[0, 1]) < 1e-10
        assert abs(model.fast.gravity1(qb[0], qb[1])[0] - GL[0]) < 1e-10


def test_second_rows_differ():
    """The second rows are different equations (inputs tau_ga vs tau_ga + sum phi' tau_j)."""
    model, rng = _ga()
    worst = 0.0
    for _ in range(10):
        qb, qbd = _random_ga_state(rng)
        Dp, _, Gp = model.paper_matrices(qb, qbd)
        DL, _, GL = model.lagrangian_matrices(qb, qbd)
        worst = max(worst, np.max(np.abs(Dp[1] - DL[1])), abs(Gp[1] - GL[1]))
        np.testing.assert_allclose(DL, DL.T, atol=1e-14)     # the Lagrangian one is an inertia matrix
    assert worst > 1e-2


def test_lagrangian_ga_derivatives_by_finite_differences():
    """G_L = dV_L/dqbar and the Christoffel C_L: D_L' - 2 C_L skew, C_L qd vs. d/dt(D_L qd)-dK/dqbar."""
    model, rng = _ga()
    e = 1e-6
    for _ in range(5):
        qb, qbd = _random_ga_state(rng)
        DL, CL, GL = model.lagrangian_matrices(qb, qbd)
        grad = [(model.lagrangian_potential(qb + e * np.eye(2)[k])
                 - model.lagrangian_potential(qb - e * np.eye(2)[k])) / (2 * e) for k in range(2)]
        np.testing.assert_allclose(GL, grad, atol=1e-7)
        Dp_ = model.lagrangian_matrices(qb + [0, e], qbd)[0]
        Dm_ = model.lagrangian_matrices(qb - [0, e], qbd)[0]
        dDL = (Dp_ - Dm_) / (2 * e)
        Ddot = dDL * qbd[1]
        S = Ddot - 2 * CL
        np.testing.assert_allclose(S, -S.T, atol=1e-7)
        # Euler-Lagrange: C_L qd = Ddot qd - 0.5 [qd^T dD/dqbar_k qd]_k
        rhs = Ddot @ qbd - 0.5 * np.array([0.0, qbd @ dDL @ qbd])
        np.testing.assert_allclose(CL @ qbd, rhs, atol=1e-7)


@pytest.mark.parametrize("n,ga", [(4, 3), (5, 2)])
def test_embedding_reproduces_nlink_dynamics_on_the_manifold(n, ga):
    """Theorem 2: on the manifold with taubar_r = 0, the n-link's (qdd_1, qdd_ga) from the plant's
    forward dynamics equal the paper GA's acceleration with input taubar2 = tau_ga; the same
    motion satisfies the Lagrangian GA with input tau_ga + sum_j phi_j' tau_j (second row)."""
    model, rng = _ga(n, ga, seed=5)
    co = model.coords
    for _ in range(10):
        qb, qbd = _random_ga_state(rng)
        tb = np.zeros(n - 1)
        tb[0] = rng.normal(scale=10)
        q, qd = co.embed(qb[0], qb[1], qbd[0], qbd[1])
        tau = co.tau_from_bar(q, qd, tb)
        qdd = co.chain.forward_dynamics(q, qd, tau)
        acc = np.array([qdd[0], qdd[ga - 1]])
        np.testing.assert_allclose(model.paper_acceleration(qb, qbd, tb[0]), acc, atol=1e-9)
        DL, CL, GL = model.lagrangian_matrices(qb, qbd)
        _, dp, _ = co.phi(qb[1])
        u_L = tau[ga - 2] + dp @ tau[co.r - 1]
        np.testing.assert_allclose(DL @ acc + CL @ qbd + GL, [0.0, u_L], atol=1e-9)
        # and the constraint coordinates stay on the manifold: qbar_r'' = taubar_r = 0
        np.testing.assert_allclose(co.tau_to_bar(q, qd, tau)[1:], 0.0, atol=1e-9)


def test_gravity1_is_m_g_xcom_and_fast_derivatives():
    model, rng = _ga()
    f = model.fast
    e = 1e-6
    for _ in range(5):
        qb, _ = _random_ga_state(rng)
        G1, grad, H = f.gravity1(qb[0], qb[1], hessian=True)
        q, _ = model.coords.embed(qb[0], qb[1])
        ch = model.chain
        assert G1 == pytest.approx(ch.total_mass * ch.g * ch.center_of_mass(q)[0], abs=1e-12)
        for k in range(2):
            dk = np.eye(2)[k] * e
            gp = f.gravity1(*(qb + dk), hessian=True)
            gm = f.gravity1(*(qb - dk), hessian=True)
            assert (gp[0] - gm[0]) / (2 * e) == pytest.approx(grad[k], abs=1e-7)
            np.testing.assert_allclose((gp[1] - gm[1]) / (2 * e), H[k], atol=1e-7)
        d11, d12, d11p, d12p = f.inertia_row(qb[1])
        a, b = f.inertia_row(qb[1] + e), f.inertia_row(qb[1] - e)
        assert (a[0] - b[0]) / (2 * e) == pytest.approx(d11p, abs=1e-7)
        assert (a[1] - b[1]) / (2 * e) == pytest.approx(d12p, abs=1e-7)


def test_all_terms_matches_the_separate_functions():
    model, rng = _ga(5, 3)
    f = model.fast
    for _ in range(5):
        qb, _ = _random_ga_state(rng)
        p, dp, ddp, d11, d12, G1, grad, H = f.all_terms(qb[0], qb[1])
        np.testing.assert_allclose(np.concatenate([p, dp, ddp]),
                                   np.concatenate(model.coords.phi(qb[1])), atol=1e-15)
        assert (d11, d12) == pytest.approx(f.d11_d12(qb[1]), abs=1e-13)
        G1b, gradb, Hb = f.gravity1(qb[0], qb[1], hessian=True)
        assert G1 == pytest.approx(G1b, abs=1e-12)
        np.testing.assert_allclose(grad, gradb, atol=1e-12)
        np.testing.assert_allclose(H, Hb, atol=1e-12)
