"""Issue 3, items 1-2: virtual constraints and the coordinate change (25)-(26) / inverse (37)-(38)."""
import math

import numpy as np
import pytest

from controller_fmu.constraints import (ConstraintError, FunctionConstraint, Poly63,
                                        as_constraint, bind_constraints)
from controller_fmu.coordinates import GACoordinates
from plant_fmu.mechanics import LinkChain

H0, HT = math.pi - 0.5, math.pi + 0.5


def _coords(n, ga, rng):
    cons = {j: Poly63(k0=rng.uniform(-0.3, 0.3), b=rng.uniform(-0.3, 0.3), h0=H0, hT=HT)
            for j in range(2, n + 1) if j != ga}
    return GACoordinates(LinkChain.default(n), ga, cons)


def _state(n, rng):
    q = rng.uniform(-1, 1, n)
    q[1:] += 0.3
    return q, rng.normal(size=n), rng.normal(scale=5.0, size=n - 1)


def test_poly63_values_and_derivatives():
    c = Poly63(k0=-0.1, b=0.1, h0=H0, hT=HT)
    assert c(H0)[0] == pytest.approx(-0.1, abs=1e-15)
    assert c(HT)[0] == pytest.approx(-0.1, abs=1e-15)
    assert c(0.5 * (H0 + HT))[0] == pytest.approx(0.0, abs=1e-15)   # k0 + b
    assert c(H0)[1] == 0.0 and c(HT)[1] == 0.0
    for h in np.linspace(H0 - 0.2, HT + 0.2, 7):
        e = 1e-5   # central differences: truncation ~e^2 * phi''' ~ 1e-9
        assert (c(h + e)[0] - c(h - e)[0]) / (2 * e) == pytest.approx(c(h)[1], abs=1e-8)
        assert (c(h + e)[1] - c(h - e)[1]) / (2 * e) == pytest.approx(c(h)[2], abs=1e-8)


def test_constraint_protocols_and_errors():
    class Obj:
        def value(self, h): return math.sin(h)
        def d1(self, h): return math.cos(h)
        def d2(self, h): return -math.sin(h)
    f = FunctionConstraint(math.sin, math.cos, lambda h: -math.sin(h))
    assert as_constraint(Obj())(0.3) == f(0.3)
    assert as_constraint(lambda h: (h, 1.0, 0.0))(2.0) == (2.0, 1.0, 0.0)
    with pytest.raises(ConstraintError, match="not bound"):
        as_constraint(Poly63(0.1, 0.2))
    bound = bind_constraints({2: Poly63(0.1, 0.2)}, H0, HT)
    assert bound[2].h0 == H0 and bound[2].hT == HT
    with pytest.raises(ConstraintError, match="joints"):
        GACoordinates(LinkChain.default(4), 3, {2: f})
    with pytest.raises(ConstraintError, match="ga_joint"):
        GACoordinates(LinkChain.default(4), 1, {2: f, 3: f, 4: f})
    with pytest.raises(ConstraintError, match="joint 4"):
        GACoordinates(LinkChain.default(4), 3, {2: f, 4: lambda h: (float("nan"), 0.0, 0.0)})
    with pytest.raises(ValueError):
        Poly63(k0=float("inf"), b=0.1)


@pytest.mark.parametrize("n,ga", [(2, 2), (3, 2), (3, 3), (4, 2), (4, 3), (4, 4), (5, 3), (5, 5)])
def test_round_trip_1e12(n, ga):
    """(37)-(38) inverts (25)-(26) to 1e-12 (tau scaled by its size) at random states.

    The error of the solve with B grows like cond(B) * eps; random states where B is nearly
    singular (cond > 1e3, ERRATA item 9: det B can vanish) are redrawn, they are not test cases
    of the round trip but of the design check that refuses them."""
    rng = np.random.default_rng(n * 10 + ga)
    co = _coords(n, ga, rng)
    done = 0
    while done < 20:
        q, qd, tau = _state(n, rng)
        if np.linalg.cond(co.B(q)) > 1e3:
            continue
        done += 1
        qb, qbd, tb = co.forward(q, qd, tau)
        assert qb[1] == q[ga - 1] and tb[0] == tau[ga - 2]   # qbar2 = q_ga, taubar2 = tau_ga
        q2, qd2, tau2 = co.inverse(qb, qbd, tb)
        assert np.max(np.abs(q2 - q)) < 1e-12
        assert np.max(np.abs(qd2 - qd)) < 1e-12
        assert np.max(np.abs(tau2 - tau)) < 1e-12 * max(1.0, np.max(np.abs(tau)))


@pytest.mark.parametrize("n,ga", [(4, 3), (5, 2)])
def test_B_A_relation_against_forward_dynamics(n, ga):
    """(34): B qdd_bar = taubar + A with qdd from the plant's own forward dynamics, and the
    closed form det B = Dred_gg + sum_j Dred_gj phi_j'."""
    rng = np.random.default_rng(3)
    co = _coords(n, ga, rng)
    for _ in range(10):
        q, qd, tau = _state(n, rng)
        qdd = co.chain.forward_dynamics(q, qd, tau)
        tb = co.tau_to_bar(q, qd, tau)
        B, A = co.B_A(q, qd)
        np.testing.assert_allclose(B @ qdd[co.perm[1:]], tb + A, atol=1e-11)
        Dred = co.spong(q, qd)[0]
        _, dp, _ = co.phi(q[ga - 1])
        g = ga - 2
        assert co.det_B(q) == pytest.approx(Dred[g, g] + Dred[g, co.r - 1] @ dp, rel=1e-12)
        # Spong (31): tau = Dred qdd_{2..n} + bred
        Dred, bred, _, _ = co.spong(q, qd)
        np.testing.assert_allclose(Dred @ qdd[1:] + bred, tau, atol=1e-11)


def test_acrobot_has_no_constraints():
    co = GACoordinates(LinkChain.default(2), 2, {})
    q, qd = np.array([0.2, 3.0]), np.array([0.1, -0.4])
    qb, qbd, tb = co.forward(q, qd, [1.5])
    assert np.array_equal(qb, q) and np.array_equal(qbd, qd) and tb[0] == 1.5


def test_errata6_full_blocks_do_not_invert():
    """ERRATA item 6: (37) needs Spong's reduced Dred, bred; with the full blocks D2, C2 qd + G2
    the torques are wrong (the pivot row's coupling is lost)."""
    rng = np.random.default_rng(9)
    co = _coords(4, 3, rng)
    q, qd, tau = _state(4, rng)
    qdd = co.chain.forward_dynamics(q, qd, tau)
    D = co.chain.mass_matrix(q)
    b = co.chain.bias(q, qd)
    wrong = D[1:, 1:] @ qdd[1:] + b[1:]
    assert np.max(np.abs(wrong - tau)) > 1e-2
    Dred, bred, _, _ = co.spong(q, qd)
    np.testing.assert_allclose(Dred @ qdd[1:] + bred, tau, atol=1e-11)


def test_constraint_set_vectorized_path_equals_each_constraint():
    from controller_fmu.constraints import ConstraintSet
    cs = [Poly63(-0.1, 0.1, H0, HT), Poly63(0.1, 0.2, H0, HT), Poly63(0.0, -0.3, H0, HT)]
    s = ConstraintSet([2, 4, 5], cs, H0)
    assert s._poly
    mixed = ConstraintSet([2, 4, 5], [cs[0], cs[1], lambda h: cs[2](h)], H0)
    assert not mixed._poly
    for h in np.linspace(H0 - 0.1, HT + 0.1, 9):
        a, b = np.array(s(h)), np.array(mixed(h))
        np.testing.assert_allclose(a, b, rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(a, np.array([c(h) for c in cs]).T, rtol=1e-15, atol=1e-15)
