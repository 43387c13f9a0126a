"""Accuracy of the communication-step integrator against a tight-tolerance reference."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_fmu.integrate import IntegrationError, step
from plant_fmu.mechanics import LinkChain


def reference(chain, q, qd, tau, h):
    n = chain.n
    sol = solve_ivp(lambda t, x: np.concatenate([x[n:], chain.forward_dynamics(x[:n], x[n:], tau)]),
                    (0.0, h), np.concatenate([q, qd]), method="DOP853", rtol=1e-13, atol=1e-14)
    return sol.y[:n, -1], sol.y[n:, -1]


@pytest.mark.parametrize("n", [2, 4, 7])
def test_10ms_step_constant_torque_within_1e9(n):
    """Requirement: 10 ms with constant torque agrees with the reference to 1e-9 rad at defaults."""
    rng = np.random.default_rng(n)
    chain = LinkChain.default(n)
    for _ in range(3):
        q = rng.uniform(-1, 1, n)
        qd = rng.uniform(-3, 3, n)
        tau = rng.uniform(-20, 20, n - 1)
        q1, qd1 = step(chain, q, qd, tau, 0.01)
        qr, qdr = reference(chain, q, qd, tau, 0.01)
        assert np.abs(q1 - qr).max() <= 1e-9
        assert np.abs(qd1 - qdr).max() <= 1e-7


def test_tolerance_controls_error():
    """A loose tolerance gives a measurably larger error: the error control is live."""
    chain = LinkChain.default(4)
    q = np.array([0.3, -0.1, np.pi - 0.5, 0.1])
    qd = np.array([-1.0, 2.0, 3.0, -2.0])
    tau = np.array([10.0, -5.0, 3.0])
    qr, _ = reference(chain, q, qd, tau, 0.05)
    tight = np.abs(step(chain, q, qd, tau, 0.05, max_substep=0.05)[0] - qr).max()
    loose = np.abs(step(chain, q, qd, tau, 0.05, max_substep=0.05, tol=1e-4)[0] - qr).max()
    assert tight < 1e-10 < loose


def test_inputs_not_modified_and_deterministic():
    chain = LinkChain.default(3)
    q = np.array([0.1, 0.2, 0.3])
    qd = np.array([0.0, 1.0, -1.0])
    a = step(chain, q, qd, [1.0, 2.0], 1e-3)
    b = step(chain, q, qd, [1.0, 2.0], 1e-3)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.array_equal(q, [0.1, 0.2, 0.3])


@pytest.mark.parametrize("bad", [0.0, -1e-3, float("nan"), float("inf")])
def test_bad_step_size(bad):
    with pytest.raises(ValueError, match="step size h"):
        step(LinkChain.default(2), [0, 0], [0, 0], [0], bad)


def test_non_finite_state_raises():
    with pytest.raises(IntegrationError):
        step(LinkChain.default(2), [0, float("nan")], [0, 0], [0], 1e-3)
    with pytest.raises(IntegrationError):
        step(LinkChain.default(2), [0, 0], [0, 0], [float("inf")], 1e-3)
