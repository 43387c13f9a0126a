"""The generated state derivative equals the matrix formulation."""
import numpy as np
import pytest

from plant_fmu.mechanics import LinkChain


@pytest.mark.parametrize("n", [2, 3, 4, 7, 10])
def test_generated_equals_matrix_form(n):
    rng = np.random.default_rng(n)
    chain = LinkChain(rng.uniform(0.5, 5, n), rng.uniform(0.2, 1, n), rng.uniform(0.0, 0.2, n),
                      rng.uniform(0, 0.2, n), g=9.81)
    f = chain._state_derivative
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, n)
        qd = rng.uniform(-5, 5, n)
        tau = rng.uniform(-30, 30, n - 1)
        out = np.array(f(list(q) + list(qd), [0.0] + list(tau)))
        np.testing.assert_array_equal(out[:n], qd)
        ref = chain.forward_dynamics(q, qd, tau)
        np.testing.assert_allclose(out[n:], ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())


def test_zero_inertia_and_lc_still_positive_definite():
    chain = LinkChain([1, 1, 1], [1, 1, 1], [1, 1, 1], [0, 0, 0])  # point masses at the link ends
    out = chain._state_derivative([0.1, 0.2, 0.3, 0, 0, 0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(out[3:], chain.forward_dynamics([0.1, 0.2, 0.3], [0, 0, 0], [0, 0]), atol=1e-10)
