"""Issue 3, item 5: the pseudo-passive reference (55) of the default step."""
import math

import numpy as np
import pytest

from controller_fmu.reference import DesignError, NoBracketError, StepSpec
from controller_fmu.scenarios import default_scenario


@pytest.fixture(scope="module")
def ctrl(default_ctrl):
    return default_ctrl


def test_end_conditions_1e8(ctrl):
    """The reference meets q1(T), q_ga(T) to 1e-8 rad (measured: ~4e-13)."""
    st = ctrl.step
    q0, _ = ctrl.reference(0.0)
    qT, _ = ctrl.reference(st.T)
    assert abs(q0[0] - st.q1_0) < 1e-8 and abs(q0[2] - st.qga_0) < 1e-8
    assert abs(qT[0] - st.q1_T) < 1e-8 and abs(qT[2] - st.qga_T) < 1e-8
    assert ctrl.ref.end_error < 1e-8
    # constraint joints start and end at k0
    for q in (q0, qT):
        assert q[1] == pytest.approx(-0.1, abs=1e-8) and q[3] == pytest.approx(0.1, abs=1e-8)


def test_xi3_linear_xi4_constant_and_55(ctrl):
    """xi evaluated by (53) on q_ref(t), qd_ref(t): xi3 is linear in t, xi4 is constant, xi2 is
    the quadratic of (55), and xi1' = xi2 / dbar11 (checked by central differences)."""
    ref = ctrl.ref
    T = ctrl.T
    ts = np.linspace(0.0, T, 41)
    X = np.array([ctrl.xi(*ctrl.reference(t)) for t in ts])
    xi3_lin = X[0, 2] + (X[-1, 2] - X[0, 2]) * ts / T
    assert np.max(np.abs(X[:, 2] - xi3_lin)) < 1e-8
    assert np.max(np.abs(X[:, 3] - ref.xi4)) < 1e-8
    assert ref.xi4 == pytest.approx((X[-1, 2] - X[0, 2]) / T, rel=1e-10)
    assert np.max(np.abs(X[:, 1] - ref.xi2(ts))) < 1e-8
    assert np.max(np.abs(X[:, 0] - np.array([ctrl.xi_reference(t)[0] for t in ts]))) < 1e-9
    dt = 1e-5
    for t in ts[1:-1:5]:
        d = (ctrl.xi_reference(t + dt)[0] - ctrl.xi_reference(t - dt)[0]) / (2 * dt)
        q, _ = ctrl.reference(t)
        d11 = ctrl.lin.fast.d11_d12(q[2])[0]
        assert d == pytest.approx(ref.xi2(t) / d11, abs=1e-6)


def test_reference_velocity_is_the_derivative_of_the_position(ctrl):
    dt = 1e-5
    for t in np.linspace(0.01, 0.49, 9):
        qp, _ = ctrl.reference(t + dt)
        qm, _ = ctrl.reference(t - dt)
        _, qd = ctrl.reference(t)
        np.testing.assert_allclose((qp - qm) / (2 * dt), qd, atol=1e-6)


def test_swing_foot_above_ground(ctrl):
    """Swing foot (end of link n) of the reference above the ground on (0.05T, 0.95T)
    (measured minimum clearance ~9 mm)."""
    T = ctrl.T
    ys = [ctrl.chain.link_ends(ctrl.reference(t)[0])[1][-1] for t in np.linspace(0.05 * T, 0.95 * T, 200)]
    assert min(ys) > 0.0
    assert ctrl.report().foot_clearance == pytest.approx(min(ys), abs=1e-4)


def test_no_bracket_error_names_the_remedy():
    sc = default_scenario()
    with pytest.raises(NoBracketError, match="Change the step: its duration T") as ei:
        sc.with_(step=StepSpec(3.0, 0.3, -0.2, math.pi - 0.5, math.pi + 0.5)).controller()
    assert isinstance(ei.value, ValueError)
    with pytest.raises(NoBracketError, match="constraint excursions b"):
        sc.with_(step=StepSpec(0.5, 0.3, 0.29, math.pi - 0.5, math.pi + 0.5)).controller()


def test_stepspec_validation():
    with pytest.raises(DesignError, match="T"):
        StepSpec(0.0, 0.3, -0.2, 2.6, 3.6)
    with pytest.raises(DesignError, match="q1_T"):
        StepSpec(0.5, 0.3, float("nan"), 2.6, 3.6)
    with pytest.raises(DesignError, match="differ"):
        StepSpec(0.5, 0.3, -0.2, 2.6, 2.6)
