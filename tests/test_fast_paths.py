"""The per-step fast paths agree with the vectorized formulations they replace.

The plain-float paths (generated ``D(q)``, ``b(q, qd)``; the manifold terms; the controller law
with the closed-form arrow solve) round differently from the numpy versions.  Tolerances:
model terms 1e-13 relative (a few ulps of sums of ~n^2 terms); controller outputs 1e-11
relative to max(1, |value|): the law multiplies the error by gains up to K4 theta ~ 1.6e5
(theta = 20), so ulp-level differences in xi become ~1e-12 in tau.
"""
import numpy as np
import pytest

from controller_fmu.scenarios import generic_scenario, scenario
from plant_fmu.mechanics import LinkChain


@pytest.mark.parametrize("n", [2, 3, 4, 7, 10])
def test_generated_mass_bias_equals_mechanics(n):
    ch = LinkChain.default(n)
    rng = np.random.default_rng(n)
    for _ in range(30):
        q, qd = rng.normal(size=n) * 2, rng.normal(size=n) * 3
        D, b = ch._mass_bias(q.tolist(), qd.tolist())
        D0, b0 = ch._mass_matrix(q), ch._bias(q, qd)
        assert np.allclose(D, D0, rtol=0, atol=1e-13 * np.abs(D0).max())
        assert np.allclose(b, b0, rtol=0, atol=1e-13 * max(1.0, np.abs(b0).max()))
        assert np.array_equal(np.array(D), np.array(D).T)


@pytest.fixture(scope="module", params=[2, 3, 4, 5, 8])
def ctrl(request):
    n = request.param
    sc = scenario(n) if n <= 5 else generic_scenario(n)
    return sc.controller()


def test_manifold_terms_list_equal_vectorized(ctrl):
    fast = ctrl.lin.fast
    rng = np.random.default_rng(1)
    for _ in range(30):
        q1, h = rng.uniform(-0.4, 0.4), rng.uniform(np.pi - 0.6, np.pi + 0.6)
        a = fast.all_terms(q1, h)
        b = fast.all_terms_list(q1, h)
        for x, y in zip(a[:3], b[:3]):
            assert np.array_equal(x, y)
        got = [b[3], b[4], b[5], *b[6], b[7][0], b[7][1], b[7][2]]
        want = [a[3], a[4], a[5], *a[6], a[7][0, 0], a[7][0, 1], a[7][1, 1]]
        assert a[7][0, 1] == a[7][1, 0]
        scale = max(1.0, np.abs(want).max())
        assert np.allclose(got, want, rtol=0, atol=1e-13 * scale)


def test_controller_fast_law_equals_vectorized(ctrl):
    rng = np.random.default_rng(2)
    n = ctrl.n
    phases = set()
    for _ in range(60):
        t = rng.uniform(0.0, 1.2 * ctrl.T)
        q0, qd0 = ctrl.reference(t)
        q = q0 + rng.normal(size=n) * 0.05
        qd = qd0 + rng.normal(size=n) * 0.2
        a, b = ctrl._evaluate(t, q, qd), ctrl._evaluate_numpy(t, q, qd)
        assert a.phase == b.phase
        phases.add(a.phase)
        for f in ("tau", "e", "xi", "V", "q_ref", "qd_ref", "w"):
            x, y = np.atleast_1d(getattr(a, f)), np.atleast_1d(getattr(b, f))
            assert x.shape == y.shape
            assert np.allclose(x, y, rtol=0, atol=1e-11 * max(1.0, np.abs(y).max())), f
    assert phases == {"step", "hold"}


@pytest.mark.parametrize("n", [2, 4, 7, 10])
def test_generated_link_ends_and_energy_equal_numpy_formulas(n):
    ch = LinkChain.default(n)
    rng = np.random.default_rng(10 + n)
    for _ in range(30):
        q, qd = rng.normal(size=n) * 2, rng.normal(size=n) * 3
        th = np.cumsum(q)
        x, y = ch.link_ends(q)
        assert np.allclose(x, np.cumsum(-ch.l * np.sin(th)), rtol=0, atol=1e-14 * ch.l.sum())
        assert np.allclose(y, np.cumsum(ch.l * np.cos(th)), rtol=0, atol=1e-14 * ch.l.sum())
        e_ref = ch.kinetic_energy(q, qd) + ch.potential_energy(q)
        scale = ch.kinetic_energy(q, qd) + abs(ch.potential_energy(q)) + 1.0
        assert abs(ch.energy(q, qd) - e_ref) <= 1e-13 * scale


def _dp5_numpy(chain, q, qd, tau, h, max_substep=1e-3, tol=1e-10):
    """The original vectorized DP5(4) loop of plant_fmu.integrate (reference)."""
    from plant_fmu.integrate import _A, _E
    A = [np.array(r) for r in _A]
    Erow = np.array(_E)
    n = chain.n
    f = chain._state_derivative
    u = [0.0] + [float(v) for v in tau]
    x = np.concatenate([q, qd])
    K = np.empty((7, 2 * n))
    t, dt = 0.0, min(h, max_substep)
    K[0] = f(x.tolist(), u)
    while t < h:
        last = t + dt >= h * (1 - 1e-12)
        if last:
            dt = h - t
        for i in range(1, 7):
            xi = x + dt * (A[i] @ K[:i])
            K[i] = f(xi.tolist(), u)
        err = dt * (Erow @ K)
        enorm = float(np.sqrt(np.mean((err / (tol + tol * np.maximum(np.abs(x), np.abs(xi)))) ** 2)))
        if enorm <= 1.0:
            t = h if last else t + dt
            x = xi
            K[0] = K[6]
            if not last:
                dt = min(max_substep, dt * (5.0 if enorm == 0.0 else min(5.0, 0.9 * enorm ** -0.2)))
        else:
            dt = dt * max(0.2, 0.9 * enorm ** -0.2)
    return x[:n], x[n:]


@pytest.mark.parametrize("n", [2, 4, 7])
def test_generated_dp5_step_equals_vectorized_loop(n):
    """Same substeps and same state to rounding (1e-13 of the state's size) as the numpy loop."""
    from plant_fmu.integrate import step
    ch = LinkChain.default(n)
    rng = np.random.default_rng(20 + n)
    for k in range(20):
        q, qd, tau = rng.normal(size=n), rng.normal(size=n) * 3, rng.normal(size=n - 1) * 20
        h = (1e-3, 1e-2, 5e-2)[k % 3]
        a = np.concatenate(step(ch, q, qd, tau, h, max_substep=h))
        b = np.concatenate(_dp5_numpy(ch, q, qd, tau, h, max_substep=h))
        assert np.allclose(a, b, rtol=0, atol=1e-13 * max(1.0, np.abs(b).max()))


def test_constraint_lists_identical_to_vectorized(ctrl):
    """The plain-float Poly63 family gives exactly the vectorized formula's values."""
    cs = ctrl.coords.cset
    for h in np.linspace(np.pi - 0.8, np.pi + 0.8, 41):
        got = cs(h)
        for x, y in zip(got, cs.lists(h)):
            assert np.array_equal(x, np.array(y, dtype=float).reshape(np.shape(x)))
        if cs._poly:
            u, v, c = h - cs._h0, h - cs._hT, cs._c
            want = (c * (u * u * v * v) + cs._k0, 2.0 * c * (u * v * (u + v)),
                    2.0 * c * (u * u + 4.0 * u * v + v * v))
            for x, y in zip(got, want):
                assert np.array_equal(x, y)


def test_psi_identical_to_vectorized_cumsum(ctrl):
    f = ctrl.lin.fast
    for h in np.linspace(np.pi - 0.8, np.pi + 0.8, 41):
        p, dp, ddp = f.cset(h)
        z = np.zeros((3, f.n))
        z[0, f.g_idx], z[1, f.g_idx] = h, 1.0
        z[0, f.r_idx], z[1, f.r_idx], z[2, f.r_idx] = p, dp, ddp
        np.cumsum(z, axis=1, out=z)
        for x, y in zip(z, f._psi(h)):
            assert np.array_equal(x, y)


def test_first_row_plain_floats_equal_vectorized(ctrl):
    fast = ctrl.lin.fast
    rng = np.random.default_rng(3)
    for _ in range(30):
        q1, h = rng.uniform(-0.4, 0.4), rng.uniform(np.pi - 0.6, np.pi + 0.6)
        a, b = fast.first_row(q1, h), fast.first_row_numpy(q1, h)
        got = [a[0], a[1], a[2], *a[3]]
        want = [b[0], b[1], b[2], *b[3]]
        assert np.allclose(got, want, rtol=0, atol=1e-13 * max(1.0, np.abs(want).max()))
