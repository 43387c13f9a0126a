"""The library side of the plant FMU: PlantModel (one integrate.step per communication step),
its checks and state snapshot, and the in-process loop simulate_plant.  No FMI here."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from plant_fmu.integrate import step
from plant_fmu.mechanics import LinkChain, ParameterError
from plant_fmu.simulate import PlantModel, PlantStepError, default_start, simulate_plant


def test_default_start():
    q, qd = default_start(4)
    assert q.tolist() == [0.3, -0.1, math.pi - 0.5, 0.1] and qd.tolist() == [0.0] * 4
    q2, _ = default_start(2)
    assert q2.tolist() == [0.3, math.pi - 0.6]
    # the 4-link default stands: the swing foot (end of link 4) is near the ground, hip high
    chain = LinkChain.default(4)
    x, y = chain.link_ends(q)
    assert y[1] > 0.9 and abs(y[3]) < 0.1
    q5, _ = default_start(5)
    assert q5.tolist() == [0.3, 0, 0, 0, 0]


def test_advance_is_one_integrate_step_and_outputs_follow():
    chain = LinkChain.default(3)
    q0, qd0 = np.array([0.1, 0.2, -0.3]), np.array([0.5, 0.0, -0.2])
    model = PlantModel(chain, q0, qd0)
    model.advance(0.0, 0.004, [1.0, -2.0])
    q, qd = step(chain, q0, qd0, [1.0, -2.0], 0.004)
    assert np.array_equal(model.q, q) and np.array_equal(model.qd, qd)
    x, y = chain.link_ends(q)
    assert np.array_equal(model.x, x) and np.array_equal(model.y, y)
    assert model.energy == chain.energy(q, qd)
    assert model.time == 0.004


@pytest.mark.parametrize("tau, words", [([float("nan"), 0.0], "tau[2]"),
                                        ([0.0, float("-inf")], "tau[3]"),
                                        ([0.0], "2 entries")])
def test_advance_refuses_bad_torque_and_keeps_state(tau, words):
    model = PlantModel(LinkChain.default(3), [0.1, 0.2, 0.3], [0.0, 0.0, 0.0])
    before = model.get_state()
    with pytest.raises(PlantStepError) as info:
        model.advance(0.25, 0.001, tau)
    assert words in str(info.value)
    if "tau[" in words:
        assert "t = 0.25 s" in str(info.value)
    assert model.get_state() == before


def test_advance_refuses_diverging_state_and_bad_h():
    model = PlantModel(LinkChain.default(2), [0.1, 0.2], [0.0, 0.0])
    before = model.get_state()
    with pytest.raises(PlantStepError, match=r"q\[1\.\.2\], qd\[1\.\.2\].*t = 0.5 s"):
        model.advance(0.5, 0.001, [1e250])
    with pytest.raises(PlantStepError, match="step size"):
        model.advance(0.5, 0.0, [0.0])
    assert model.get_state() == before


@pytest.mark.parametrize("kw, words", [(dict(m=[1.0, -1.0]), "m[2]"),
                                       (dict(J=[float("nan"), 1.0]), "J[1]"),
                                       (dict(q_start=[0.0, float("nan")]), "q_start[2]"),
                                       (dict(qd_start=[float("inf"), 0.0]), "qd_start[1]"),
                                       (dict(max_substep=-1.0), "max_substep"),
                                       (dict(tol=float("nan")), "tol"),
                                       (dict(g=-9.81), "g")])
def test_from_parameters_names_the_bad_parameter(kw, words):
    args = dict(m=[1.0, 1.0], l=[1.0, 1.0], lc=[0.5, 0.5], J=[0.1, 0.1], g=9.81,
                q_start=[0.0, 0.0], qd_start=[0.0, 0.0])
    args.update(kw)
    with pytest.raises(ParameterError) as info:
        PlantModel.from_parameters(**args)
    assert words in str(info.value)


def test_state_snapshot_round_trips_exactly_through_json():
    model = PlantModel(LinkChain([1.3, 2.1], [0.7, 0.9], [0.3, 0.41], [0.05, 0.07], 9.7),
                       [0.1, 2.9], [0.3, -0.1], max_substep=3e-4, tol=1e-9)
    for k in range(7):
        model.advance(k * 0.01, 0.01, [math.sin(k)])
    snap = json.loads(json.dumps(model.get_state()))
    copy = PlantModel.from_state(snap)
    for attr in ("q", "qd", "x", "y"):
        assert np.array_equal(getattr(copy, attr), getattr(model, attr))
    assert copy.energy == model.energy and copy.time == model.time
    model.advance(0.07, 0.01, [0.4])
    copy.advance(0.07, 0.01, [0.4])
    assert np.array_equal(copy.q, model.q) and np.array_equal(copy.qd, model.qd)


def test_simulate_plant_constant_and_callable_torque_agree():
    chain = LinkChain.default(4)
    q0, qd0 = default_start(4)
    a = simulate_plant(chain, q0, qd0, [1.0, 0.5, -0.5], 1e-3, 50)
    b = simulate_plant(chain, q0, qd0, lambda t, q, qd: [1.0, 0.5, -0.5], 1e-3, 50)
    for key in ("q", "qd", "x", "y", "energy"):
        assert np.array_equal(a[key], b[key])
    assert a["t"][-1] == pytest.approx(0.05, abs=1e-15)
    # energy balance: dE/dt = tau . qd_actuated, integrated by the trapezoid rule
    power = (a["qd"][:, 1:] @ np.array([1.0, 0.5, -0.5]))
    work = np.trapezoid(power, a["t"])
    assert a["energy"][-1] - a["energy"][0] == pytest.approx(work, rel=1e-4, abs=1e-6)
