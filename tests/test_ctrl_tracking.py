"""Issue 3, item 6: Theorem 3 -- mu's (57)-(59), their derivatives, (60)-(62), gains, S, theta bound."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller_fmu.scenarios import default_scenario
from controller_fmu.tracking import design_gains, mu_along, theta_bound


@pytest.fixture(scope="module")
def ctrl(default_ctrl):
    return default_ctrl


def test_gains_pole_placement_and_lyapunov():
    g = design_gains((-1, -1, -1, -1), 20.0)
    np.testing.assert_allclose(g.khat, [-1, -4, -6, -4], atol=1e-9)   # (s + 1)^4
    np.testing.assert_allclose(g.K, [-1 * 20 ** 4, -4 * 20 ** 3, -6 * 20 ** 2, -4 * 20], rtol=1e-9)
    g2 = design_gains((-1, -2, -3, -4), 1.0)
    Ahat = np.diag(np.ones(3), 1)
    Ahat[3] = g2.khat
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(Ahat).real), [-4, -3, -2, -1], atol=1e-9)
    for gg in (g, g2):
        A = np.diag(np.ones(3), 1)
        A[3] = gg.khat
        np.testing.assert_allclose(gg.S @ A + A.T @ gg.S, -np.eye(4), atol=1e-9)
        assert np.all(np.linalg.eigvalsh(gg.S) > 0)
        S = gg.S
        assert gg.s_row == pytest.approx(2 * abs(S[0, 0]) + sum(abs(S[0, i]) for i in (1, 2, 3)))
    # the closed form equals python-control's Ackermann (repeated and distinct poles)
    for poles in ((-1, -1, -1, -1), (-1, -2, -3, -4), (-0.5, -0.5, -3, -7)):
        np.testing.assert_allclose(design_gains(poles, 3.0).khat,
                                   design_gains(poles, 3.0, method="control").khat,
                                   rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="poles"):
        design_gains((-1, -1, 0, -1))
    with pytest.raises(ValueError, match="theta"):
        design_gains((-1, -1, -1, -1), 0.5)


def test_mu_closed_form_vs_inverse_map_differences(ctrl):
    """(57)-(59) through J^{-1} equal central differences of 1/dbar11(phi2(xi1, xi3)) with phi2
    computed by the warm-started Newton inverse map."""
    lin, ref = ctrl.lin, ctrl.ref
    e = 1e-6
    for t in np.linspace(0.0, ctrl.T, 7):
        q1, h, _ = ref.sol(t)
        xi1, xi3 = ref.sol(t)[2], ref.xi3(t)
        mu1, mu2, mu3 = mu_along(lin, q1, h, ref.xi2(t))

        def inv_d11(a, b):
            s = lin.inverse(a, b, (q1, h))
            return 1.0 / lin.fast.d11_d12(s[1])[0]
        assert mu2 == pytest.approx(inv_d11(xi1, xi3), rel=1e-10)
        fd1 = ref.xi2(t) * (inv_d11(xi1 + e, xi3) - inv_d11(xi1 - e, xi3)) / (2 * e)
        fd3 = ref.xi2(t) * (inv_d11(xi1, xi3 + e) - inv_d11(xi1, xi3 - e)) / (2 * e)
        assert mu1 == pytest.approx(fd1, abs=1e-6)
        assert mu3 == pytest.approx(fd3, abs=1e-8)


def test_mu_derivatives_from_chebyshev_vs_finite_differences(ctrl):
    """mu1', mu2', mu3', mu3'' of the fitted series against central differences of the direct
    (57)-(59) along the dense reference.  FD errors: dt^2 |mu'''|/6 and 1e-12/dt^2 noise;
    tolerances are relative to the magnitude of each derivative over the step."""
    lin, ref = ctrl.lin, ctrl.ref

    def mu(t):
        q1, h, _ = ref.sol(t)
        return np.array(mu_along(lin, q1, h, ref.xi2(t)))

    ts = np.linspace(0.02, ctrl.T - 0.02, 13)
    d1 = np.array([ctrl.mu(t)[3:6] for t in ts])
    d2 = np.array([ctrl.mu(t)[6] for t in ts])
    dt = 1e-5      # measured agreement ~1e-8 relative (FD-limited)
    fd1 = np.array([(mu(t + dt) - mu(t - dt)) / (2 * dt) for t in ts])
    dt2 = 1e-4     # measured agreement ~6e-7 relative
    fd2 = np.array([(mu(t + dt2)[2] - 2 * mu(t)[2] + mu(t - dt2)[2]) / dt2 ** 2 for t in ts])
    for k in range(3):
        scale = np.max(np.abs(fd1[:, k]))
        assert np.max(np.abs(d1[:, k] - fd1[:, k])) < 1e-6 * scale, k
    assert np.max(np.abs(d2 - fd2)) < 1e-5 * np.max(np.abs(fd2))
    # values of the fit equal the direct ones at off-node times
    for t in ts:
        np.testing.assert_allclose(ctrl.mu(t)[:3], mu(t), atol=1e-9)


def test_61_62_on_the_linear_time_varying_system(ctrl):
    """Integrate the linear part of (56) with the Theorem 3 feedback; a separately integrated
    z' = mutilde1 z + e2 (61) with z(0) = et1(0) stays equal to et1 = (e1 - mu3 e2)/N (60)."""
    K = ctrl.gains.K

    def rhs(t, x):
        mu1, mu2, mu3, _, _, _, _, N, mut = ctrl.mu(t)
        e = x[:4]
        et = np.array([(e[0] - mu3 * e[1]) / N, e[1], e[2], e[3]])
        w = K @ et
        return [mu1 * e[0] + mu2 * e[1] + mu3 * e[2], e[2], e[3], w, mut * x[4] + e[1]]

    e0 = np.array([1e-3, -2e-3, 5e-3, 1e-2])
    mu0 = ctrl.mu(0.0)
    z0 = (e0[0] - mu0[2] * e0[1]) / mu0[7]
    sol = solve_ivp(rhs, (0, ctrl.T), [*e0, z0], method="DOP853", rtol=1e-11, atol=1e-14,
                    dense_output=True)
    assert sol.status == 0
    for t in np.linspace(0, ctrl.T, 21):
        x = sol.sol(t)
        m = ctrl.mu(t)
        et1 = (x[0] - m[2] * x[1]) / m[7]
        assert x[4] == pytest.approx(et1, abs=1e-8 * abs(z0) + 1e-12)


def test_theta_bound_makes_V_decrease(ctrl):
    """With theta above the proof's bound (theta='bound' = 1.01 x bound), V(ehat) of the
    Theorem 3 error system (61) is strictly decreasing; the bound is M1 (2|s11|+|s12|+|s13|+|s14|)."""
    c = default_scenario().controller(theta="bound")
    assert c.theta == pytest.approx(1.01 * c.theta_bound)
    assert c.theta_bound == pytest.approx(theta_bound(c.gains.poles, c.M1))
    assert c.theta_bound == pytest.approx(c.M1 * design_gains(c.gains.poles, 1.0).s_row)
    g = c.gains

    def rhs(t, et):
        m = c.mu(t)
        return [m[8] * et[0] + et[1], et[2], et[3], g.K @ et]

    sol = solve_ivp(rhs, (0, 0.05), [1e-3, 1e-2, 0.0, 0.0], method="Radau", rtol=1e-10,
                    atol=1e-30, dense_output=True)
    V = np.array([g.lyapunov(sol.sol(t)) for t in np.linspace(0, 0.05, 200)])
    assert np.all(np.diff(V) < 0)
    assert V[-1] < 1e-6 * V[0]
