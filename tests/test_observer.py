"""The controller's observer (controller_fmu.observer, issue 27): analytic and model cases, and bad parameters."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_fmu.observer import AngleObserver, check_measurement_parameters, kalman_gain
from plant_fmu.integrate import step as plant_step
from plant_fmu.mechanics import LinkChain, ParameterError
from plant_fmu.walking import Biped, relabel
from sensor_fmu.sensor import quantize

H = 1e-3


def _run(obs, chain, q, qd, taus, delay, counts=0):
    """A sample-and-hold loop: the plant (its integrator) and the measurements `delay` points late."""
    meas, est, true = [], [], []
    for k, tau in enumerate(taus):
        meas.append(quantize(q, np.full(chain.n, counts)) if counts else q.copy())
        y = meas[max(k - delay, 0)]
        for i, v in enumerate(y, 1):
            obs.set_measurement(i, v)
        est.append(obs.estimate())
        true.append((q.copy(), qd.copy()))
        obs.commit(k * H, H, tau)
        q, qd = plant_step(chain, q, qd, np.asarray(tau), H)
    return est, true


def test_kalman_gain_of_the_double_integrator():
    k0, k1 = kalman_gain(H, 4.5e-4, 2.0)
    assert 0 < k0 < 1 and k1 > 0
    # more process noise: a faster filter
    j0, j1 = kalman_gain(H, 4.5e-4, 200.0)
    assert j0 > k0 and j1 > k1


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_model_prediction_recovers_the_rates_of_the_model_exactly(delay):
    """Plant = model, exact angles: the rates follow from the model to the integrator's accuracy, any delay."""
    chain = LinkChain.default(4)
    q0 = np.array([0.3, -0.1, math.pi - 0.5, 0.1])
    qd0 = np.array([-1.0, 0.5, 2.0, -0.3])
    taus = [np.array([2.0, -1.0, 0.5]) * math.sin(0.01 * k) for k in range(300)]
    obs = AngleObserver(chain, H, delay, q0, qd0)
    est, true = _run(obs, chain, q0, qd0, taus, delay)
    err_q = max(np.abs(e[0] - t[0]).max() for e, t in zip(est, true))
    err_qd = max(np.abs(e[1] - t[1]).max() for e, t in zip(est, true))
    assert err_q < 1e-9 and err_qd < 1e-7


def test_quantized_angles_give_rates_within_the_filter_noise():
    chain = LinkChain.default(4)
    q0 = np.array([0.3, -0.1, math.pi - 0.5, 0.1])
    qd0 = np.array([-1.0, 0.5, 2.0, -0.3])
    taus = [np.array([2.0, -1.0, 0.5])] * 400
    obs = AngleObserver(chain, H, 1, q0, qd0 + 0.05)         # a start rate 0.05 rad/s off
    est, true = _run(obs, chain, q0, qd0, taus, 1, counts=4096)
    late = range(200, 400)
    err_q = max(np.abs(est[k][0] - true[k][0]).max() for k in late)
    err_qd = max(np.abs(est[k][1] - true[k][1]).max() for k in late)
    assert err_q < math.pi / 4096 and err_qd < 0.05         # within half a count, the rate error decays
    # a finite difference of the quantized angles is far worse: a count per step is 1.5 rad/s
    assert 2 * math.pi / 4096 / H > 1.5


def test_alpha_beta_filter_tracks_a_ramp_without_a_model():
    chain = LinkChain.default(2)
    obs = AngleObserver(chain, H, 0, [0.0, 0.0], [0.0, 0.0], kind=1, accel_std=50.0)
    for k in range(2000):
        for i, v in enumerate([0.5 * k * H, -0.2 * k * H], 1):
            obs.set_measurement(i, v)
        q, qd = obs.estimate()
        obs.commit(k * H, H, [0.0])
    assert np.allclose(qd, [0.5, -0.2], atol=1e-6)


def test_a_heel_strike_inside_a_step_applies_the_impact_map():
    chain = LinkChain.default(4)
    biped = Biped.from_chain(chain)
    q = np.array([0.2, -0.05, math.pi - 0.4, 0.05])
    qd = np.array([-1.0, 0.2, 1.5, -0.1])
    obs = AngleObserver(chain, H, 1, q, qd)
    obs.estimate()
    obs.commit(0.0, H, [0.0, 0.0, 0.0])
    obs.impact(0.4e-3)                 # a strike inside the step being predicted
    for i, v in enumerate(q, 1):       # the measurement of t = 0 (one point late)
        obs.set_measurement(i, v)
    qe, qde = obs.estimate()
    qm, qdm = plant_step(chain, q, qd, np.zeros(3), 0.4e-3)
    qp, _ = relabel(qm, qdm, 2)
    qdp = biped.impact_map(qm)[0] @ qdm
    q1, qd1 = plant_step(chain, qp, qdp, np.zeros(3), 0.6e-3)
    assert np.allclose(qe, q1, atol=1e-8) and np.allclose(qde, qd1, atol=1e-6)


@pytest.mark.parametrize("bad, words", [
    ({"measurement": 2}, "measurement = 2 must be 0"),
    ({"meas_delay": -1}, "meas_delay = -1"),
    ({"observer": 5}, "observer = 5 must be one of"),
    ({"obs_meas_std": 0.0}, "obs_meas_std = 0.0 must be finite and > 0"),
    ({"obs_accel_std": float("inf")}, "obs_accel_std = inf"),
])
def test_bad_measurement_parameters_are_named(bad, words):
    with pytest.raises(ParameterError) as exc:
        check_measurement_parameters(bad)
    assert words in str(exc.value)
