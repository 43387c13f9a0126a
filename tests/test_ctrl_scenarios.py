"""The scenarios' closed-loop numbers (issue 3, "default scenario"), in-process, no FMI.

Limits from the issue (not targets).  Measured when this test was written (plant = the
controller's own model, plant_fmu.integrate.step with its defaults for sample-and-hold -- the
same figures with the earlier fixed RK4 and the later adaptive Dormand-Prince step --, DOP853
rtol 1e-10 for the continuous loop):

==========================  =============  ===========  ==============
n = 4 (default)             V(T)/V(0)      max|q-q_ref|  max|tau| [N m]
==========================  =============  ===========  ==============
h = 1 ms, theta 20, 1x      3.8e-3         0.021 rad    951
h = 0.25 ms, theta 24, 2x   1.6e-6         2.0e-3 rad   3790
continuous, theta 20, 1x    2.8e-3         0.015 rad    951
continuous, theta 24, 2x    4.0e-7         2.4e-4 rad   3790
==========================  =============  ===========  ==============

Other n (h = 1 ms / 0.25 ms, theta 20 / 24): n = 2: V ratio 5.2e-3 / 1.07e-4, error 6.4e-3 /
2.0e-3 rad; n = 3: 3.9e-4 / 5.1e-6, 2.2e-5 / 9.7e-5 rad; n = 5: 5.3e-3 / 2.2e-4, 4.0e-3 /
1.3e-3 rad.  For n = 2 and n = 5 the strict regime reaches ~1e-4 and ~2e-4, not 1e-4 (the
continuous loop gives the same for n = 2, so it is the GA error dynamics, theta = 24 being far
below the proof's bound, not the sampling); those runs are held to 1e-3 here.

Not claimed (measured, for the record): the sampled default loop is not robust far beyond the
issue's regime -- at h = 1 ms it diverges from 4x the default perturbation, with a plant whose
masses are 5 % larger than the model's, and at h = 2 ms (the continuous loop survives 4x and the
5 % mismatch, the latter with 0.14 rad error at T).  The weak part is t ~ 0.35-0.45 s where
mutilde1 peaks at +25.6 (> theta = 20) and N falls to 0.13.
"""
import numpy as np
import pytest

from controller_fmu.closed_loop import simulate
from controller_fmu.scenarios import default_scenario, scenario


def _run(sc, theta, scale, h):
    ctrl = sc.controller(theta=theta)
    q0, qd0 = sc.initial_state(ctrl, scale)
    res = simulate(ctrl, sc.chain(), q0, qd0, ctrl.T, h=h)
    assert res.success, res.message
    assert res.t[-1] == pytest.approx(ctrl.T)
    k = res.at(ctrl.T)
    ratio = res.V[k] / res.V[0]
    err = np.max(np.abs(res.q[k] - res.q_ref[k]))
    return ratio, err, res


def test_default_scenario_definition():
    sc = default_scenario()
    assert sc.n == 4 and sc.ga_joint == 3 and sc.theta == 20 and sc.kp == 1600 and sc.kd == 80
    assert sc.step.T == 0.5 and sc.step.q1_0 == 0.3 and sc.step.q1_T == -0.2
    assert sc.constraints[2].k0 == -0.1 and sc.constraints[2].b == 0.1
    assert sc.constraints[4].k0 == 0.1 and sc.constraints[4].b == 0.2
    ctrl = sc.controller()
    q0, qd0 = sc.initial_state(ctrl)
    qr, qdr = ctrl.reference(0.0)
    np.testing.assert_allclose(q0 - qr, [0.005, 0.005, -0.005, 0.005], atol=1e-15)
    np.testing.assert_array_equal(qd0, qdr)


@pytest.mark.parametrize("h", [1e-3, None], ids=["sample-and-hold 1ms", "continuous"])
def test_default_tracking(h):
    ratio, err, res = _run(default_scenario(), 20.0, 1.0, h)
    assert ratio <= 1e-2
    assert err <= 0.03


@pytest.mark.parametrize("h", [2.5e-4, None], ids=["sample-and-hold 0.25ms", "continuous"])
def test_default_exponential_regime(h):
    ratio, err, res = _run(default_scenario(), 24.0, 2.0, h)
    assert ratio <= 1e-4
    assert err <= 5e-3


@pytest.mark.parametrize("n", [2, 3, 5])
def test_other_n_track(n):
    sc = scenario(n)
    ratio, err, _ = _run(sc, 20.0, 1.0, 1e-3)
    assert ratio <= 1e-2 and err <= 0.03
    ratio, err, _ = _run(sc, 24.0, 2.0, 2.5e-4)
    assert ratio <= 1e-3 and err <= 5e-3


def test_other_n_continuous():
    for n in (2, 3, 5):
        ratio, err, _ = _run(scenario(n), 20.0, 1.0, None)
        assert ratio <= 1e-2 and err <= 0.03, n


def test_flat_parameters_round_trip():
    from controller_fmu.scenarios import controller_from_parameters, flat_parameters
    sc = default_scenario()
    p = flat_parameters(sc)
    assert p["k0"] == [0.0, -0.1, 0.0, 0.1] and p["b"] == [0.0, 0.1, 0.0, 0.2]
    c = controller_from_parameters(**p)
    assert c.ref.xi2_0 == pytest.approx(sc.controller().ref.xi2_0, abs=1e-12)
    with pytest.raises(ValueError, match="k0"):
        controller_from_parameters(**{**p, "k0": [0.0, 0.1]})
    with pytest.raises(ValueError, match="m\\[2\\]"):
        controller_from_parameters(**{**p, "m": [2.0, -4.0, 4.0, 2.0]})
