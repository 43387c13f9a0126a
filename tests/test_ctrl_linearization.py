"""Issue 3, item 4: the partial exact linearization (53)-(54) and the inverse map."""
import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from controller_fmu.constraints import Poly63
from controller_fmu.coordinates import GACoordinates
from controller_fmu.ga import GeneralizedAcrobot
from controller_fmu.linearization import InverseMapError, PartialLinearization
from plant_fmu.mechanics import LinkChain

H0, HT = math.pi - 0.5, math.pi + 0.5


@pytest.fixture(scope="module")
def lin():
    cons = {2: Poly63(-0.1, 0.1, H0, HT), 4: Poly63(0.1, 0.2, H0, HT)}
    ga = GeneralizedAcrobot(GACoordinates(LinkChain.default(4), 3, cons, probe=H0))
    return PartialLinearization(ga, H0, H0 - 0.25, HT + 0.25)


def test_F_matches_adaptive_quadrature(lin):
    """F = int_{h0}^{h} dbar12/dbar11 (ERRATA item 4), inside the Chebyshev domain and beyond it
    (Gauss-Legendre continuation) to 1e-12."""
    for h in [H0, H0 - 0.2, 3.0, HT, HT + 0.25, HT + 0.4, H0 - 0.4]:
        exact = quad(lin.ratio, H0, h, epsabs=1e-14, epsrel=1e-13)[0]
        assert abs(lin.F(h) - exact) < 1e-12, h
    assert lin.F(H0) == pytest.approx(0.0, abs=1e-15)


def test_xi_components_physical_meaning(lin):
    """xi2 is the angular momentum about the pivot, xi3 = -M g x_com."""
    ga = lin.ga
    ch = ga.chain
    rng = np.random.default_rng(1)
    for _ in range(5):
        qb = np.array([rng.uniform(-0.3, 0.3), rng.uniform(H0, HT)])
        qbd = rng.normal(size=2)
        xi = lin.xi(qb[0], qb[1], qbd[0], qbd[1])
        q, qd = ga.coords.embed(qb[0], qb[1], qbd[0], qbd[1])
        # angular momentum about the pivot from link velocities: sum m (x vy - y vx) + J thetad
        e = 1e-7
        P = ch.com_positions(q)
        Vel = (ch.com_positions(q + e * qd) - ch.com_positions(q - e * qd)) / (2 * e)
        Lz = np.sum(ch.m * (P[:, 0] * Vel[:, 1] - P[:, 1] * Vel[:, 0])) + ch.J @ np.cumsum(qd)
        assert xi[1] == pytest.approx(Lz, abs=1e-6)
        assert xi[2] == pytest.approx(-ch.total_mass * ch.g * ch.center_of_mass(q)[0], abs=1e-11)


def test_jacobian_by_finite_differences(lin):
    e = 1e-6
    for q1, h in [(0.3, H0), (0.0, math.pi), (-0.2, HT)]:
        J = lin.jacobian(q1, h)
        for k, d in enumerate(np.eye(2) * e):
            xp = lin.xi(q1 + d[0], h + d[1], 0, 0)[[0, 2]]
            xm = lin.xi(q1 - d[0], h - d[1], 0, 0)[[0, 2]]
            np.testing.assert_allclose((xp - xm) / (2 * e), J[:, k], atol=2e-7)


def test_54_along_a_simulated_GA_trajectory(lin):
    """Simulate the paper's GA (23) with a smooth input taubar2(t); xi(t) from (53) along it,
    differentiated from the dense output, equals the right-hand side (54) with w of (53)."""
    ga = lin.ga

    def u(t):
        return 20.0 * math.sin(7.0 * t) - 30.0

    def rhs(t, x):
        return np.concatenate([x[2:], ga.paper_acceleration(x[:2], x[2:], u(t))])

    sol = solve_ivp(rhs, (0, 0.3), [0.3, H0, -1.5, 0.5], method="DOP853", rtol=1e-12,
                    atol=1e-12, dense_output=True)
    assert sol.status == 0

    def xi_at(t):
        x = sol.sol(t)
        return lin.xi(*x)

    dt = 1e-4    # central differences: truncation dt^2/6 |xi'''| ~ 1e-7 here
    worst = 0.0
    for t in np.linspace(0.02, 0.28, 9):
        x = sol.sol(t)
        fd = (xi_at(t + dt) - xi_at(t - dt)) / (2 * dt)
        w = lin.w_paper(x[:2], x[2:], u(t))
        pred = lin.rhs54(xi_at(t), x[1], w)
        worst = max(worst, np.max(np.abs(fd - pred) / (1 + np.abs(pred))))
    assert worst < 1e-6


def test_inverse_map_warm_start_and_second_preimage(lin):
    """Newton with a warm start recovers qbar to 1e-12; the map is only locally invertible:
    the default step's start (0.3, pi - 0.5) has a second pre-image near (0.172, 2.328)
    (ERRATA item 9), which a cold start close to it finds instead."""
    target = np.array([0.3, H0])
    xi = lin.xi(target[0], target[1], 0, 0)
    sol = lin.inverse(xi[0], xi[2], target + [0.01, -0.02])
    np.testing.assert_allclose(sol, target, atol=1e-12)
    other = lin.inverse(xi[0], xi[2], (0.17, 2.33))
    assert abs(other[1] - target[1]) > 0.25
    xo = lin.xi(other[0], other[1], 0, 0)
    assert abs(xo[0] - xi[0]) < 1e-12 and abs(xo[2] - xi[2]) < 1e-10
    # the two pre-images have Jacobians of opposite sign (a fold lies between them)
    assert np.linalg.det(lin.jacobian(*other)) * np.linalg.det(lin.jacobian(*target)) < 0
    with pytest.raises(InverseMapError):
        lin.inverse(xi[0], xi[2], (0.3, H0), maxiter=0)
