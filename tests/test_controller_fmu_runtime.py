"""The controller FMU's library-side core (:mod:`controller_fmu.runtime`), in-process.

The defaults must be the scenarios' (compared with :mod:`controller_fmu.scenarios`, field by
field, and through the designed controller's outputs, exactly); the lazy output cache must
recompute exactly when an input or the time changes; the JSON state must round-trip bitwise.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from controller_fmu.build import controller_start_values
from controller_fmu.runtime import (T_SNAP, ControllerCore, ControllerStepError, DesignCache,
                                    DesignError, InputError, ParameterError, default_parameters,
                                    design_controller, parameter_kinds, validate_parameters)
from controller_fmu.sampled import ContactBound, LQRWeights, SampledLQR
from controller_fmu.scenarios import scenario


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_defaults_are_the_scenario(n):
    sc = scenario(n)
    p = default_parameters(n)
    assert list(p) == list(parameter_kinds(n))
    chain = sc.chain().parameters()
    for k in ("m", "l", "lc", "J"):
        assert [p[f"{k}[{i}]"] for i in range(1, n + 1)] == chain[k]
    assert p["g"] == chain["g"] and p["ga_joint"] == sc.ga_joint
    assert (p["T"], p["q1_start"], p["q1_end"], p["qga_start"], p["qga_end"]) == (
        sc.step.T, sc.step.q1_0, sc.step.q1_T, sc.step.qga_0, sc.step.qga_T)
    for j, c in sc.constraints.items():
        assert (p[f"k0[{j}]"], p[f"b[{j}]"]) == (c.k0, c.b)
    assert p[f"k0[{sc.ga_joint}]"] == 0.0 and p[f"b[{sc.ga_joint}]"] == 0.0
    assert tuple(p[f"pole[{k}]"] for k in range(1, 5)) == tuple(sc.poles)
    assert (p["theta"], p["kp"], p["kd"], p["hold_kp"], p["hold_kd"]) == (
        sc.theta, sc.kp, sc.kd, sc.kp, sc.kd)
    assert p["theta_from_proof"] is False
    # the default law: the sampled-data LQR for h = 1 ms, no delay, default weights, no limits
    assert (p["law"], p["sample_period"], p["input_delay"]) == (1, 1e-3, 0)
    w = LQRWeights()
    assert all(p[f"lqr_angle[{i}]"] == w.angle and p[f"lqr_rate[{i}]"] == w.rate for i in range(1, n + 1))
    assert (p["lqr_w"], p["lqr_terminal"]) == (w.w_scale, w.terminal)
    assert all(p[f"tau_max[{j}]"] == 0.0 for j in range(2, n + 1))
    # the contact bound of the LQR (issue 17): on, friction ratio 0.55, at least 10 N
    assert (p["lqr_mu"], p["lqr_normal_min"]) == (0.55, 10.0) == (ContactBound().mu, ContactBound().normal_min)
    assert design_controller(p, n).contact == ContactBound()
    assert design_controller(dict(p, lqr_mu=0.0), n).contact is None
    # the design from the flat parameters is the scenario's controller, output for output
    a, b = design_controller(p, n), SampledLQR(sc.controller(), 1e-3)
    q, qd = sc.initial_state(b)
    for t in (0.0, 0.17, sc.step.T, 0.8):
        oa, ob = a.evaluate(t, q, qd), b.evaluate(t, q, qd)
        assert np.array_equal(oa.tau, ob.tau) and oa.V == ob.V
    # law = 0: the scenario's Theorem 3 controller itself
    a, b = design_controller(dict(p, law=0), n), sc.controller()
    for t in (0.0, 0.17, sc.step.T, 0.8):
        oa, ob = a.evaluate(t, q, qd), b.evaluate(t, q, qd)
        assert np.array_equal(oa.tau, ob.tau) and oa.V == ob.V


def test_issue3_default_scenario_values():
    """The default 4-link scenario of issue 3, independently of scenarios.py."""
    p = default_parameters(4)
    assert p["ga_joint"] == 3
    assert (p["k0[2]"], p["b[2]"], p["k0[4]"], p["b[4]"]) == (-0.1, 0.1, 0.1, 0.2)
    assert (p["T"], p["q1_start"], p["q1_end"]) == (0.5, 0.3, -0.2)
    assert (p["qga_start"], p["qga_end"]) == (math.pi - 0.5, math.pi + 0.5)
    assert [p[f"pole[{k}]"] for k in range(1, 5)] == [-1.0] * 4
    assert (p["theta"], p["kp"], p["kd"]) == (20.0, 1600.0, 80.0)
    assert [p[f"m[{i}]"] for i in range(1, 5)] == [2.0, 4.0, 4.0, 2.0]
    assert all(p[f"J[{i}]"] == pytest.approx(p[f"m[{i}]"] * 0.25 / 12, rel=1e-15)
               for i in range(1, 5))


def test_no_default_design_below_two_links():
    with pytest.raises(ParameterError, match=">= 2"):
        default_parameters(1)


@pytest.mark.parametrize("n, ga", [(6, 3), (10, 6)])
def test_defaults_beyond_five_links_are_the_generic_scenario(n, ga):
    """N >= 6: generic_scenario(n) (n = 6, 7 the 5-link pattern, n >= 8 the segmented gait)."""
    from controller_fmu.scenarios import generic_scenario
    p = default_parameters(n)
    sc = generic_scenario(n)
    assert p["ga_joint"] == sc.ga_joint == ga
    assert p["kp"] == sc.kp and p["T"] == sc.step.T and p["qga_end"] == sc.step.qga_T
    assert all(p[f"b[{j}]"] == c.b for j, c in sc.constraints.items())


@pytest.mark.parametrize("change, exc, words", [
    ({"ga_joint": 7}, ParameterError, "ga_joint = 7 must be an actuated chain joint in 2..4"),
    ({"ga_joint": 2.5}, ParameterError, "ga_joint must be an integer"),
    ({"ga_joint": True}, ParameterError, "ga_joint must be an integer"),
    ({"m[2]": -1.0}, ParameterError, "m[2] = -1.0 kg"),
    ({"J[4]": float("nan")}, ParameterError, "J[4] = nan kg.m2"),
    ({"g": -9.81}, ParameterError, "g = -9.81"),
    ({"T": -0.5}, ParameterError, "T = -0.5 s must be > 0"),
    ({"q1_end": float("inf")}, ParameterError, "q1_end = inf rad must be finite"),
    ({"qga_end": math.pi - 0.5}, ParameterError, "qga_start and qga_end must differ"),
    ({"k0[2]": "x"}, ParameterError, "k0[2] must be a number"),
    ({"pole[4]": 0.0}, ParameterError, "pole[4] = 0.0 1/s must be < 0"),
    ({"theta": 0.9}, ParameterError, "theta = 0.9 must be >= 1"),
    ({"kp": 0.0}, ParameterError, "kp = 0.0 1/s2 must be > 0"),
    ({"hold_kd": float("nan")}, ParameterError, "hold_kd = nan 1/s must be finite"),
    ({"T": 1e-3, "law": 0}, DesignError, "Theorem 3 denominator"),      # the LQR does not need N
    ({"b[2]": 1.5}, DesignError, "reference end condition"),
    ({"stride_gain": 1.5}, ParameterError, "stride_gain = 1.5 must be in [0, 1]"),
    ({"blend_rate": -1.0}, ParameterError, "blend_rate = -1.0 1/s must be >= 0"),
    ({"phase_pole": 0.0}, ParameterError, "phase_pole = 0.0 1/s must be > 0"),
    ({"xi3_shape[3]": float("nan")}, ParameterError, "xi3_shape[3] = nan N.m/s4 must be finite"),
    ({"law": 4}, ParameterError, "3 (designed-gait law (hybrid zero dynamics))"),
    ({"law": 3, "gait_qga[8]": 2.7, "gait_qga[1]": 2.7}, ParameterError, "law = 3 needs a gait"),
    ({"gait_phi[2,3]": float("inf")}, ParameterError, "gait_phi[2,3] = inf rad must be finite"),
])
def test_invalid_parameters_are_named(change, exc, words):
    p = default_parameters(4)
    p.update(change)
    with pytest.raises(exc) as info:
        design_controller(p, 4)
    assert words in str(info.value)


def test_missing_and_unknown_parameters():
    p = default_parameters(3)
    del p["kd"]
    with pytest.raises(ParameterError, match="missing: \\['kd'\\]"):
        validate_parameters(p, 3)
    p = dict(default_parameters(3), zeta=1.0)
    with pytest.raises(ParameterError, match="unknown controller parameters \\['zeta'\\]"):
        validate_parameters(p, 3)


def test_ga_joint_entries_of_k0_b_are_ignored_and_others_are_used():
    p = default_parameters(4)
    base = design_controller(p, 4)
    q, qd = scenario(4).initial_state(base)
    ignored = design_controller(dict(p, **{"k0[3]": 5.0, "b[3]": -2.0}), 4)
    used = design_controller(dict(p, **{"b[4]": 0.25}), 4)
    assert np.array_equal(ignored.evaluate(0.1, q, qd).tau, base.evaluate(0.1, q, qd).tau)
    assert not np.array_equal(used.evaluate(0.1, q, qd).tau, base.evaluate(0.1, q, qd).tau)


def test_theta_from_proof_uses_the_bound():
    p = dict(default_parameters(2), theta_from_proof=True, theta=0.0)  # theta then ignored
    c = design_controller(p, 2)
    assert c.theta == pytest.approx(max(1.0, 1.01 * c.theta_bound), rel=1e-12)
    assert c.theta > 20.0


def test_start_values_overrides():
    p = controller_start_values(4, m=[1, 2, 3, 4], k0=[0.0, 0.5, -0.2], theta=24,
                                **{"kp": 1000, "pole[2]": -2})
    assert [p[f"m[{i}]"] for i in range(1, 5)] == [1.0, 2.0, 3.0, 4.0]
    assert (p["k0[2]"], p["k0[3]"], p["k0[4]"]) == (0.0, 0.5, -0.2)
    assert p["theta"] == 24.0 and p["kp"] == 1000.0 and p["pole[2]"] == -2.0
    assert isinstance(p["ga_joint"], int) and isinstance(p["theta"], float)
    with pytest.raises(ParameterError, match="k0 must have 3 entries"):
        controller_start_values(4, k0=[0.1, 0.2])
    with pytest.raises(ParameterError, match="unknown controller parameter 'zeta'"):
        controller_start_values(4, zeta=1)
    with pytest.raises(ParameterError, match="ga_joint must be an integer"):
        controller_start_values(4, ga_joint=2.5)


# --------------------------------------------------------------------------- the core
@pytest.fixture(scope="module")
def core4():
    return ControllerCore(default_parameters(4), 4)


def test_core_outputs_are_lazy_and_follow_inputs_and_time():
    sc = scenario(4)
    core = ControllerCore(default_parameters(4), 4, t0=2.0)
    ctrl = core.controller
    q0, qd0 = ctrl.reference(0.0)
    assert np.array_equal(core.q, q0) and np.array_equal(core.qd, qd0)   # start: reference
    q, qd = sc.initial_state(ctrl)
    for i in range(4):
        core.set_input("q", i + 1, q[i])
        core.set_input("qd", i + 1, qd[i])
    a = core.outputs()
    assert core.outputs() is a                                   # cached
    assert np.array_equal(a.tau, ctrl.evaluate(0.0, q, qd).tau)  # t = time - t0 = 0
    core.set_input("qd", 2, qd[1] + 0.1)
    b = core.outputs()
    assert b is not a and not np.array_equal(a.tau, b.tau)
    qd2 = qd.copy()
    qd2[1] += 0.1
    assert np.array_equal(b.tau, ctrl.evaluate(0.0, q, qd2).tau)
    core.advance(2.0, 0.01)
    assert core.time == 2.01 and core.local_time() == pytest.approx(0.01, abs=1e-15)
    c = core.outputs()
    assert np.array_equal(c.tau, ctrl.evaluate(core.local_time(), q, qd2).tau)
    r = core.reference()
    assert np.array_equal(r[0], ctrl.reference(core.local_time())[0])


def test_time_near_T_is_snapped_to_T(core4):
    core = ControllerCore(default_parameters(4), 4, cache=core4.cache)
    T = core.controller.T
    core.advance(0.0, T + 0.5 * T_SNAP)
    assert core.local_time() == T
    assert core.outputs().phase == "step"
    core.advance(0.0, T + 10 * T_SNAP)
    assert core.local_time() > T and core.outputs().phase == "hold"


def test_core_refuses_nonfinite_inputs_and_bad_steps(core4):
    core = ControllerCore(default_parameters(4), 4, cache=core4.cache)
    core.advance(0.0, 0.123)
    core.set_input("qd", 3, float("nan"))
    with pytest.raises(InputError, match=r"input qd\[3\] = nan is not finite at t = 0.123 s"):
        core.outputs()
    with pytest.raises(InputError, match=r"qd\[3\] = nan .* t = 0.123 s"):
        core.advance(0.123, 0.001)
    assert core.time == 0.123                                   # time kept
    assert np.all(np.isfinite(core.reference()[0]))            # reference still available
    core.set_input("qd", 3, 0.0)
    for h in (0.0, -1e-3, float("nan"), float("inf")):
        with pytest.raises(ControllerStepError, match="step size h"):
            core.advance(0.123, h)
    with pytest.raises(ControllerStepError, match="before the start time"):
        core.advance(-1.0, 0.001)


def test_core_huge_input_gives_a_named_error(core4):
    core = ControllerCore(default_parameters(4), 4, cache=core4.cache)
    core.set_input("qd", 1, 1e200)
    with pytest.raises(ControllerStepError, match="not finite at t = 0.0 s"):
        core.outputs()


def test_state_round_trip_through_json_is_bitwise(core4):
    core = ControllerCore(default_parameters(4), 4, cache=core4.cache)
    core.set_input("q", 2, 0.123456789)
    core.advance(0.0, 0.3)
    state = json.loads(json.dumps(core.get_state()))
    # a fresh cache: the design is rebuilt and must be the same bit for bit
    other = ControllerCore.from_state(state, DesignCache())
    assert other.controller is not core.controller
    assert other.time == core.time and np.array_equal(other.q, core.q)
    a, b = core.outputs(), other.outputs()
    assert np.array_equal(a.tau, b.tau) and np.array_equal(a.e, b.e) and a.V == b.V
    # the same cache: the design object is shared (immutable)
    assert ControllerCore.from_state(state, core.cache).controller is core.controller


def test_design_cache_reuses_and_evicts():
    cache = DesignCache(size=2)
    p = default_parameters(2)
    a = cache.get(p, 2)
    assert cache.get(dict(p), 2) is a
    b = cache.get(dict(p, theta=21.0), 2)
    c = cache.get(dict(p, theta=22.0), 2)
    assert b is not a and c is not b
    assert cache.get(dict(p, theta=22.0), 2) is c
    assert cache.get(p, 2) is not a            # evicted (least recently used)


def test_heel_strikes_restart_the_step():
    """Walking: when the input steps grows, the controller restarts its step at t_impact (local time
    time - t_impact, also for an impact between communication points); two impacts in a row restart it twice;
    with steps unchanged nothing happens."""
    p = default_parameters(4)
    core = ControllerCore(p, 4)
    sc = scenario(4)
    q, qd = sc.initial_state(core.controller)
    core.q[:], core.qd[:] = q, qd
    for k in range(300):
        core.advance(k * 1e-3, 1e-3)
    assert core.local_time() == pytest.approx(0.3)
    core.set_walk_inputs(t_impact=0.2874)          # t_impact alone does nothing
    assert core.local_time() == pytest.approx(0.3)
    core.set_walk_inputs(steps=1)
    out = core.outputs()
    assert core.local_time() == pytest.approx(0.3 - 0.2874, abs=1e-12) and core.step_count == 1
    fresh = design_controller(p, 4)
    ref = fresh.evaluate(0.3 - 0.2874, core.q, core.qd)
    np.testing.assert_allclose(out.tau, ref.tau, rtol=1e-12)
    np.testing.assert_allclose(core.reference()[0], fresh.reference(0.3 - 0.2874)[0], rtol=0, atol=1e-15)
    core.advance(0.3, 1e-3)
    core.set_walk_inputs(steps=2, t_impact=0.3005)  # a second impact right after
    assert core.local_time() == pytest.approx(0.301 - 0.3005, abs=1e-12) and core.step_count == 2
    state = core.get_state()
    back = ControllerCore.from_state(state)
    assert back.local_time() == core.local_time() and back.step_count == 2
    core.set_walk_inputs(steps=2, t_impact=0.9)     # no new impact: the step goes on
    assert core.local_time() == pytest.approx(0.301 - 0.3005, abs=1e-12)
