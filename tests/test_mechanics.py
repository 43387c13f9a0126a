"""Checks of the n-link mechanics against independent derivations and conservation laws."""
from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from plant_fmu.integrate import step
from plant_fmu.mechanics import LinkChain, ParameterError, ShapeError, default_parameters


def random_chain(n, rng):
    m = rng.uniform(0.5, 5.0, n)
    l = rng.uniform(0.2, 1.2, n)
    lc = l * rng.uniform(0.1, 0.9, n)
    J = rng.uniform(0.0, 0.3, n)
    return LinkChain(m, l, lc, J, g=9.81)


# --------------------------------------------------------------------------- independent derivation
def sympy_model(chain: LinkChain):
    """D, C (Christoffel), G by a Lagrangian written from the link positions with sympy.

    Independent of the library: the positions of the centres of mass are written from the
    convention of DEVELOPERS.md, the kinetic energy is differentiated symbolically.
    """
    n = chain.n
    q = sp.symbols(f"q1:{n + 1}")
    qd = sp.symbols(f"qd1:{n + 1}")
    m, l, lc, J = (list(map(sp.Float, v)) for v in (chain.m, chain.l, chain.lc, chain.J))
    g = sp.Float(chain.g)
    th = [sum(q[: i + 1]) for i in range(n)]
    thd = [sum(qd[: i + 1]) for i in range(n)]
    x0 = y0 = sp.Integer(0)
    K = 0
    V = 0
    for i in range(n):
        xc = x0 - lc[i] * sp.sin(th[i])
        yc = y0 + lc[i] * sp.cos(th[i])
        vx = sum(sp.diff(xc, qq) * qqd for qq, qqd in zip(q, qd))
        vy = sum(sp.diff(yc, qq) * qqd for qq, qqd in zip(q, qd))
        K += sp.Rational(1, 2) * m[i] * (vx**2 + vy**2) + sp.Rational(1, 2) * J[i] * thd[i] ** 2
        V += m[i] * g * yc
        x0 = x0 - l[i] * sp.sin(th[i])
        y0 = y0 + l[i] * sp.cos(th[i])
    D = sp.Matrix(n, n, lambda i, j: sp.diff(K, qd[i], qd[j]))
    G = sp.Matrix([sp.diff(V, qq) for qq in q])
    C = sp.zeros(n, n)
    for k in range(n):
        for j in range(n):
            C[k, j] = sum(
                sp.Rational(1, 2) * (sp.diff(D[k, j], q[i]) + sp.diff(D[k, i], q[j]) - sp.diff(D[i, j], q[k])) * qd[i]
                for i in range(n))
    args = list(q) + list(qd)
    return (sp.lambdify(args, D, "numpy"), sp.lambdify(args, C, "numpy"), sp.lambdify(args, G, "numpy"),
            sp.lambdify(args, K + V, "numpy"))


@pytest.mark.parametrize("n", [2, 3, 4])
def test_against_sympy_lagrangian(n):
    rng = np.random.default_rng(100 + n)
    chain = random_chain(n, rng)
    fD, fC, fG, fE = sympy_model(chain)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, n)
        qd = rng.uniform(-3, 3, n)
        args = list(q) + list(qd)
        np.testing.assert_allclose(chain.mass_matrix(q), np.array(fD(*args), float), rtol=0, atol=1e-10)
        np.testing.assert_allclose(chain.coriolis_matrix(q, qd), np.array(fC(*args), float), rtol=0, atol=1e-10)
        np.testing.assert_allclose(chain.gravity(q), np.array(fG(*args), float).ravel(), rtol=0, atol=1e-10)
        assert chain.energy(q, qd) == pytest.approx(float(fE(*args)), abs=1e-10)


# --------------------------------------------------------------------------- the paper's Acrobot
def paper_acrobot(mass, length, lc, inertia, g, q, qd):
    """(16)-(19) of the paper with ERRATA items 1 (d22) and 2 (G = +grad V)."""
    t1 = mass * (lc**2 + length**2) + inertia
    t2 = mass * lc * length
    t3 = mass * length * (length - lc)
    t4 = mass * g * (length + lc)
    t5 = mass * g * (length - lc)
    c2 = math.cos(q[1])
    s2 = math.sin(q[1])
    D = np.array([[2 * (t1 - t2 + t3 * c2), t1 - 2 * t2 + t3 * c2],
                  [t1 - 2 * t2 + t3 * c2, t1 - 2 * t2]])
    C = np.array([[-2 * t3 * s2 * qd[1], -t3 * s2 * qd[1]],
                  [t3 * s2 * qd[0], 0.0]])
    G = np.array([-t4 * math.sin(q[0]) - t5 * math.sin(q[0] + q[1]), -t5 * math.sin(q[0] + q[1])])
    return D, C, G


def test_acrobot_closed_form():
    """The paper's Acrobot: two equal legs, lc measured from the foot on both legs.

    In our chain convention link 2 is the swing leg hanging from the hip, so its centre of mass
    is at l - lc from its proximal joint.  Only C qd is comparable: (17) is not the Christoffel
    form (ERRATA 3).
    """
    mass, length, lc, inertia, g = 3.0, 0.9, 0.35, 0.2, 9.81
    chain = LinkChain([mass, mass], [length, length], [lc, length - lc], [inertia, inertia], g)
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, 2)
        qd = rng.uniform(-4, 4, 2)
        D, C, G = paper_acrobot(mass, length, lc, inertia, g, q, qd)
        np.testing.assert_allclose(chain.mass_matrix(q), D, atol=1e-12)
        np.testing.assert_allclose(chain.coriolis_matrix(q, qd) @ qd, C @ qd, atol=1e-12)
        np.testing.assert_allclose(chain.gravity(q), G, atol=1e-12)


def test_printed_d22_is_wrong():
    """Documents ERRATA 1: with the printed d22 = theta1 the matrix disagrees with ours."""
    mass, length, lc, inertia = 3.0, 0.9, 0.35, 0.2
    chain = LinkChain([mass, mass], [length, length], [lc, length - lc], [inertia, inertia])
    t1 = mass * (lc**2 + length**2) + inertia
    assert abs(chain.mass_matrix([0.1, 0.2])[1, 1] - t1) > 1e-3


# --------------------------------------------------------------------------- structural properties
@pytest.mark.parametrize("n", [2, 4, 7, 10])
def test_mass_matrix_spd_and_cyclic(n):
    rng = np.random.default_rng(n)
    chain = random_chain(n, rng)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, n)
        D = chain.mass_matrix(q)
        assert np.array_equal(D, D.T)
        assert np.linalg.eigvalsh(D).min() > 0
        q2 = q.copy()
        q2[0] = rng.uniform(-10, 10)
        np.testing.assert_allclose(chain.mass_matrix(q2), D, rtol=0, atol=1e-13 * np.abs(D).max())


@pytest.mark.parametrize("n", [2, 4, 7])
def test_skew_symmetry(n):
    """D' - 2C is skew-symmetric, with D' from central finite differences of D along qd."""
    rng = np.random.default_rng(50 + n)
    chain = random_chain(n, rng)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, n)
        qd = rng.uniform(-3, 3, n)
        eps = 1e-6
        Ddot = (chain.mass_matrix(q + eps * qd) - chain.mass_matrix(q - eps * qd)) / (2 * eps)
        N = Ddot - 2 * chain.coriolis_matrix(q, qd)
        assert np.abs(N + N.T).max() < 1e-7
        dD = chain.mass_matrix_gradient(q)
        np.testing.assert_allclose(np.tensordot(qd, dD, axes=1), Ddot, atol=1e-7)


@pytest.mark.parametrize("n", [3, 5])
def test_gravity_derivatives(n):
    rng = np.random.default_rng(n)
    chain = random_chain(n, rng)
    q = rng.uniform(-np.pi, np.pi, n)
    eps = 1e-6
    Jg = chain.gravity_jacobian(q)
    H = chain.gravity_hessian(q)
    for k in range(n):
        dq = np.zeros(n)
        dq[k] = eps
        np.testing.assert_allclose((chain.gravity(q + dq) - chain.gravity(q - dq)) / (2 * eps), Jg[:, k], atol=1e-7)
        np.testing.assert_allclose(
            (chain.gravity_jacobian(q + dq) - chain.gravity_jacobian(q - dq)) / (2 * eps), H[:, :, k], atol=1e-7)
        assert (chain.potential_energy(q + dq) - chain.potential_energy(q - dq)) / (2 * eps) == pytest.approx(
            chain.gravity(q)[k], abs=1e-7)


def test_forward_inverse_dynamics_roundtrip():
    rng = np.random.default_rng(3)
    chain = random_chain(5, rng)
    q, qd = rng.normal(size=5), rng.normal(size=5)
    tau = rng.normal(size=4) * 10
    qdd = chain.forward_dynamics(q, qd, tau)
    u = chain.inverse_dynamics(q, qd, qdd)
    assert abs(u[0]) < 1e-10
    np.testing.assert_allclose(u[1:], tau, atol=1e-10)


# --------------------------------------------------------------------------- energy conservation
@pytest.mark.parametrize("n", [2, 4, 7])
def test_energy_conservation_zero_torque(n):
    """Zero torque: relative energy drift <= 1e-8 over 2 s with the default integrator, h = 1 ms.

    The start is near upright (potential energy dominant), so |E| is far from zero and the
    relative drift is meaningful; the chain falls and reaches speeds of several rad/s.
    """
    rng = np.random.default_rng(10 + n)
    chain = LinkChain.default(n)
    q = rng.uniform(-0.3, 0.3, n)
    qd = rng.uniform(-1, 1, n)
    e0 = chain.energy(q, qd)
    assert abs(e0) > 10.0
    tau = np.zeros(n - 1)
    worst = 0.0
    for _ in range(2000):
        q, qd = step(chain, q, qd, tau, 1e-3)
        worst = max(worst, abs(chain.energy(q, qd) - e0) / abs(e0))
    assert np.abs(qd).max() > 1.0  # it really moved
    assert worst <= 1e-8, worst


def test_energy_changes_by_the_work_of_the_torque():
    """With a constant torque, dE = integral of tau . qd_actuated (power balance)."""
    chain = LinkChain.default(4)
    q = np.array([0.3, -0.1, np.pi - 0.5, 0.1])
    qd = np.zeros(4)
    tau = np.array([1.0, -2.0, 0.5])
    e0 = chain.energy(q, qd)
    work = 0.0
    h = 1e-4
    for _ in range(1000):
        p0 = tau @ qd[1:]
        q, qd = step(chain, q, qd, tau, h, max_substep=h)
        work += 0.5 * h * (p0 + tau @ qd[1:])
    assert chain.energy(q, qd) - e0 == pytest.approx(work, rel=1e-5)


# --------------------------------------------------------------------------- kinematics
def test_kinematics_two_link():
    chain = LinkChain([1, 1], [0.7, 0.4], [0.3, 0.2], [0, 0])
    q = [0.3, 0.5]
    x, y = chain.link_ends(q)
    np.testing.assert_allclose(x, [-0.7 * math.sin(0.3), -0.7 * math.sin(0.3) - 0.4 * math.sin(0.8)])
    np.testing.assert_allclose(y, [0.7 * math.cos(0.3), 0.7 * math.cos(0.3) + 0.4 * math.cos(0.8)])
    P = chain.joint_positions(q)
    assert P.shape == (3, 2) and np.all(P[0] == 0)
    com = chain.com_positions(q)
    np.testing.assert_allclose(com[1], [x[0] - 0.2 * math.sin(0.8), y[0] + 0.2 * math.cos(0.8)])


def test_potential_energy_from_com():
    rng = np.random.default_rng(4)
    chain = random_chain(6, rng)
    q = rng.normal(size=6)
    assert chain.potential_energy(q) == pytest.approx(chain.g * chain.total_mass * chain.center_of_mass(q)[1])
    # G1 = M g x_com (rotating the whole chain about the pivot)
    assert chain.gravity(q)[0] == pytest.approx(chain.g * chain.total_mass * chain.center_of_mass(q)[0])


def test_default_walker_start_has_foot_on_ground():
    chain = LinkChain.default(4)
    x, y = chain.link_ends([0.3, -0.1, np.pi - 0.5, 0.1])
    assert abs(y[-1]) < 1e-12 and x[-1] < 0
    assert default_parameters(4)["m"] == [2.0, 4.0, 4.0, 2.0]
    np.testing.assert_allclose(chain.J, chain.m * 0.25 / 12)


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize("field,index,value,needle", [
    ("m", 2, 0.0, "m[3]"), ("m", 0, -1.0, "m[1]"), ("l", 1, 0.0, "l[2]"), ("J", 3, -0.1, "J[4]"),
    ("lc", 0, float("nan"), "lc[1]"), ("m", 1, float("inf"), "m[2]"),
])
def test_parameter_errors_name_parameter_and_link(field, index, value, needle):
    p = default_parameters(4)
    p[field][index] = value
    with pytest.raises(ParameterError) as err:
        LinkChain(**p)
    assert needle in str(err.value)
    assert f"link {index + 1}" in str(err.value)


def test_other_errors():
    with pytest.raises(ParameterError, match="n must be >= 2"):
        LinkChain([1.0], [1.0], [0.5], [0.1])
    with pytest.raises(ShapeError, match="lengths"):
        LinkChain([1.0, 1.0], [1.0], [0.5, 0.5], [0.1, 0.1])
    with pytest.raises(ParameterError, match="g"):
        LinkChain([1, 1], [1, 1], [0.5, 0.5], [0, 0], g=float("nan"))
    chain = LinkChain.default(3)
    with pytest.raises(ShapeError, match=r"q must have shape \(3,\), got shape \(2,\)"):
        chain.mass_matrix([0.0, 0.0])
    with pytest.raises(ShapeError, match="tau"):
        chain.forward_dynamics(np.zeros(3), np.zeros(3), np.zeros(3))
    assert isinstance(ParameterError("x"), ValueError)
