"""The controller FMU, built and run through fmpy in subprocesses that have not imported the
project (pythonfmu FMUs share the host interpreter's ``sys.modules``).

Tolerances: the FMU runs the bundled copy of the same library code on the same floats, so its
outputs are compared with the library's for exact equality where the time arguments are the
same floats (feed-through test) and to 1e-9 rad in the closed loop (the FMU's time is
``t_k + h`` accumulated by the master, the library's ``k h``: they differ in the last bit,
which moves the reference by ~1e-16).  The closed-loop limits V(T) <= 1e-2 V(0) and
|q - q_ref| <= 0.03 rad are issue 3's.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest

from fmu_driver import COMMON_PRELUDE, run_script

from controller_fmu.observer import MEASUREMENT_PARAMETERS
from controller_fmu.build import (build_controller_fmu, controller_start_values,
                                  controller_variable_meta)
from controller_fmu.closed_loop import simulate
from controller_fmu.runtime import default_parameters, design_controller, parameter_kinds
from controller_fmu.scenarios import SCENARIO_LINKS, generic_scenario
from controller_fmu.scenarios import scenario as _scenario
from plant_fmu.build import build_plant_fmu
from plant_fmu.fmubuild import build_id_of
from plant_fmu.mechanics import LinkChain

# --------------------------------------------------------------------------- subprocess driver
PRELUDE = COMMON_PRELUDE + textwrap.dedent(r'''
    CTRL_OUT = ("tau", "e", "xi", "V", "q_ref", "qd_ref")

    def ctrl_outputs(c):
        return c.get(c.names(*CTRL_OUT))

    def start_plant_from_reference(c, plant_path, dq, name="p", extra=None):
        n = c.n
        qr = c.get(c.names("q_ref")); qdr = c.get(c.names("qd_ref"))
        params = {f"q_start[{i}]": qr[i - 1] + dq[i - 1] for i in range(1, n + 1)}
        params.update({f"qd_start[{i}]": qdr[i - 1] for i in range(1, n + 1)})
        params.update(extra or {})
        return Inst(plant_path, name, params=params)

    def loop(c, p, steps, h=1e-3, record=True):
        """Gauss-Seidel: plant q, qd at t_k -> controller; tau -> plant; doStep both."""
        n = c.n
        states = p.names("q", "qd")
        rows = []
        for k in range(steps + 1):
            x = p.get(states)
            c.set(dict(zip(states, x)))
            out = ctrl_outputs(c)
            if record:
                rows.append([c.t] + x + out)
            if k == steps:
                break
            tau = out[:n - 1]
            p.set({f"tau[{i}]": tau[i - 2] for i in range(2, n + 1)})
            c.do_step(h)
            p.do_step(h)
        return rows
''')


def run_driver(body: str, tmp_path, timeout=600):
    """Run PRELUDE + body in a fresh interpreter; return the JSON passed to done()."""
    return run_script(PRELUDE, body, tmp_path, timeout)


def scenario(n):
    """The controller FMU's default design for n links (as controller_fmu.runtime.default_parameters)."""
    return _scenario(n) if n in SCENARIO_LINKS else generic_scenario(n)


def default_perturbation(n):
    """Issue 3's perturbation: dq1 = +0.005, GA joint -0.005, every constraint joint +0.005."""
    sc = scenario(n)
    d = [sc.dq_constraints] * n
    d[0] = sc.dq1
    d[sc.ga_joint - 1] = sc.dq_ga
    return d


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("cfmus")
    out = {n: build_controller_fmu(n, d / f"ctrl{n}.fmu") for n in (2, 3, 4, 5, 10)}
    out.update({("plant", n): build_plant_fmu(n, d / f"plant{n}.fmu") for n in (2, 3, 4, 5, 10)})
    return out


def _md(path):
    with zipfile.ZipFile(path) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


#: the measurement parameters' defaults (issue 27)
MEASURED_START = {k: v for k, (_, v) in MEASUREMENT_PARAMETERS.items()}


def _flat(rows):
    return np.array(rows, dtype=float)


# --------------------------------------------------------------------------- model description
@pytest.mark.parametrize("n", [2, 3, 4, 5, 10])
def test_model_description_complete_and_valid(n, fmus):
    from fmpy.validation import validate_fmu
    path = fmus[n]
    assert validate_fmu(str(path)) == []
    root = _md(path)
    svs = root.find("ModelVariables").findall("ScalarVariable")
    names = [sv.get("name") for sv in svs]
    inputs = [f"{v}[{i}]" for v in ("q", "qd") for i in range(1, n + 1)]
    outputs = ([f"tau[{i}]" for i in range(2, n + 1)] + [f"{v}[{k}]" for v in ("e", "xi")
                                                         for k in range(1, 5)]
               + ["V"] + [f"{v}[{i}]" for v in ("q_ref", "qd_ref") for i in range(1, n + 1)])
    params = list(parameter_kinds(n))
    measured = [f"q_meas[{i}]" for i in range(1, n + 1)] + ["measurement", "meas_delay", "observer", "obs_meas_std",
                                                            "obs_accel_std"]        # issue 27, appended last
    assert names == inputs + outputs + ["saturated"] + params + ["steps", "t_impact"] + measured
    outputs = outputs + ["saturated"]             # Integer: clipped joints (depends on the inputs)
    assert "ga_joint" in params and "k0[2]" in params and "k0[1]" not in params
    meta = controller_variable_meta(n)
    units = {u.get("name"): u for u in root.find("UnitDefinitions")}
    caus = {sv.get("name"): sv.get("causality") for sv in svs}
    for sv in svs:
        name = sv.get("name")
        typ = sv[0]
        assert sv.get("description") == meta[name][1]
        if typ.tag == "Real":
            assert typ.get("unit") == meta[name][0] and typ.get("unit") in units, name
    # the units of xi of (53): rad, kg m2/s (angular momentum), N m, N m/s
    want = {"e[1]": "rad", "e[2]": "kg.m2/s", "e[3]": "N.m", "e[4]": "N.m/s",
            "xi[2]": "kg.m2/s", "tau[2]": "N.m", "V": "1", "q_ref[1]": "rad",
            "qd_ref[1]": "rad/s", "pole[1]": "1/s", "kp": "1/s2", "kd": "1/s", "T": "s",
            "k0[2]": "rad", "m[1]": "kg", "J[1]": "kg.m2"}
    real = {sv.get("name"): sv[0] for sv in svs}
    for k, u in want.items():
        assert real[k].get("unit") == u, k
    assert {b.tag: dict(b.attrib) for b in units["kg.m2/s"]} == {
        "BaseUnit": {"kg": "1", "m": "2", "s": "-1"}}
    assert {b.tag: dict(b.attrib) for b in units["N.m/s"]} == {
        "BaseUnit": {"kg": "1", "m": "2", "s": "-3"}}
    assert real["ga_joint"].tag == "Integer" and real["theta_from_proof"].tag == "Boolean"
    assert all(caus[k] == "input" for k in inputs)
    assert all(caus[k] == "output" for k in outputs)
    assert all(caus[k] == "parameter" for k in params)
    # parameter start values: the scenario's (exact)
    start = controller_start_values(n)
    sc = scenario(n)
    for sv in svs:
        name = sv.get("name")
        if caus[name] == "parameter":
            assert sv.get("variability") == "fixed"
            s = sv[0].get("start")
            v = {"true": True, "false": False}.get(s, s)
            assert (float(v) if sv[0].tag == "Real" else
                    (int(v) if sv[0].tag == "Integer" else v)) == start.get(name, MEASURED_START.get(name)), name
    assert start["ga_joint"] == sc.ga_joint and start["T"] == sc.step.T
    # input start values: the reference at t = 0
    ctrl = sc.controller()
    q0, qd0 = ctrl.reference(0.0)
    assert [float(real[f"q[{i}]"].get("start")) for i in range(1, n + 1)] == q0.tolist()
    assert [float(real[f"qd[{i}]"].get("start")) for i in range(1, n + 1)] == qd0.tolist()
    # direct feed-through: tau, e, xi, V on every input; q_ref, qd_ref on none
    idx = {nm: str(i + 1) for i, nm in enumerate(names)}
    ms = root.find("ModelStructure")
    deps = {names[int(u.get("index")) - 1]: u.get("dependencies")
            for u in ms.find("Outputs").findall("Unknown")}
    assert list(deps) == outputs
    walk = " ".join(idx[k] for k in ("steps", "t_impact"))   # a heel strike restarts the step
    walk += " " + " ".join(idx[f"q_meas[{i}]"] for i in range(1, n + 1))      # measurement = 1 reads these
    all_inputs = " ".join(idx[k] for k in inputs) + " " + walk
    for o in outputs:
        assert deps[o] == (walk if o.startswith(("q_ref", "qd_ref")) else all_inputs), o
    assert "sample_period" in params and "lqr_w" in params and f"tau_max[{n}]" in params
    init = {names[int(u.get("index")) - 1]: u.get("dependencies").split()
            for u in ms.find("InitialUnknowns").findall("Unknown")}
    assert list(init) == outputs
    assert set(init["tau[2]"]) == {idx[k] for k in inputs + params + ["steps", "t_impact"] + measured}
    assert set(init["q_ref[1]"]) == {idx[k] for k in params + ["steps", "t_impact"] + measured}
    cs = root.find("CoSimulation")
    assert cs.get("canGetAndSetFMUstate") == "true" and cs.get("canSerializeFMUstate") == "true"
    assert cs.get("modelIdentifier") == "ControllerSlave"


# --------------------------------------------------------------------------- feed-through
def test_feedthrough_outputs_at_t_k_for_the_inputs_set_at_t_k(fmus, tmp_path):
    """After setting q, qd at t_k the outputs equal GAController.evaluate(t_k, q, qd), before any
    doStep; doStep(t_k, h) moves the time to t_k + h for the same inputs; q_ref/qd_ref are
    readable right after initialization and depend on the time only."""
    n, h = 4, 0.004
    sc = scenario(n)
    ctrl = design_controller(default_parameters(n), n)   # the FMU's default law (sampled-data LQR)
    q0, qd0 = sc.initial_state(ctrl)
    q1 = q0 + np.array([0.01, -0.02, 0.03, -0.01])
    qd1 = qd0 + np.array([0.1, 0.2, -0.1, 0.3])
    res = run_driver(f"""
        c = Inst({str(fmus[n])!r}, "c")
        S = c.names("q", "qd")
        ref0 = c.get(c.names("q_ref", "qd_ref"))
        c.set(dict(zip(S, {(q0.tolist() + qd0.tolist())!r})))
        a = ctrl_outputs(c); a2 = ctrl_outputs(c)           # t = 0, cached
        c.set(dict(zip(S, {(q1.tolist() + qd1.tolist())!r})))
        b = ctrl_outputs(c)                                  # t = 0, new inputs, no doStep
        c.do_step({h!r})
        d = ctrl_outputs(c)                                  # t = h, same inputs
        c.do_step(0.6)                                       # into the hold phase (T = 0.5)
        e = ctrl_outputs(c)
        done([ref0, a, a2, b, d, e, c.t])
    """, tmp_path)
    ref0, a, a2, b, d, e, t_end = res

    def lib(t, q, qd):
        o = ctrl.evaluate(t, q, qd)
        return o.tau.tolist() + o.e.tolist() + o.xi.tolist() + [o.V] + o.q_ref.tolist() + \
            o.qd_ref.tolist()

    r0 = ctrl.reference(0.0)
    assert ref0 == r0[0].tolist() + r0[1].tolist()
    assert a == a2 == lib(0.0, q0, qd0)
    assert b == lib(0.0, q1, qd1)
    assert d == lib(h, q1, qd1)
    assert e == lib(t_end, q1, qd1)
    assert a != b and b != d and d != e          # each change is visible in the outputs
    # the hold phase freezes the reference at T
    rT = ctrl.reference(sc.step.T)
    assert e[-2 * n:] == rT[0].tolist() + rT[1].tolist()


def test_parameters_set_at_initialization_are_the_design(fmus, tmp_path):
    """Model mismatch and design parameters set on the FMU give the library's design with the
    same values (built here directly with GAController, not through the runtime mapping)."""
    from controller_fmu import GAController, Poly63, StepSpec
    n = 4
    params = {"m[1]": 2.3, "lc[3]": 0.27, "g": 9.7, "theta": 24.0, "kp": 1200.0, "kd": 70.0,
              "k0[2]": -0.12, "b[4]": 0.18, "pole[2]": -1.5, "q1_end": -0.21, "T": 0.52,
              "hold_kp": 900.0, "hold_kd": 50.0, "k0[3]": 123.0,   # k0[3]: GA joint, ignored
              "law": 0}                                           # the paper's Theorem 3
    sc = scenario(n)
    chain_p = LinkChain.default(n).parameters()
    chain_p["m"][0], chain_p["lc"][2], chain_p["g"] = 2.3, 0.27, 9.7
    ctrl = GAController(LinkChain(**chain_p), 3, {2: Poly63(-0.12, 0.1), 4: Poly63(0.1, 0.18)},
                        StepSpec(0.52, 0.3, -0.21, math.pi - 0.5, math.pi + 0.5),
                        poles=(-1, -1.5, -1, -1), theta=24.0, kp=1200.0, kd=70.0,
                        hold_kp=900.0, hold_kd=50.0)
    q, qd = sc.initial_state(ctrl)
    res = run_driver(f"""
        c = Inst({str(fmus[n])!r}, "c", params={params!r})
        c.set(dict(zip(c.names("q", "qd"), {(q.tolist() + qd.tolist())!r})))
        a = ctrl_outputs(c)
        c.do_step(0.7)
        b = ctrl_outputs(c)
        done([a, b])
    """, tmp_path)
    for got, t in zip(res, (0.0, 0.7)):
        o = ctrl.evaluate(t, q, qd)
        assert got == o.tau.tolist() + o.e.tolist() + o.xi.tolist() + [o.V] + \
            o.q_ref.tolist() + o.qd_ref.tolist()


# --------------------------------------------------------------------------- closed loop
@pytest.mark.parametrize("n", [4, 2, 3, 5, 10])
def test_controller_fmu_drives_plant_fmu(n, fmus, tmp_path):
    """Plain fmpy Gauss-Seidel loop at h = 1 ms from q_ref(0) + the default perturbation:
    the FMU pair (default law: the sampled-data LQR) equals the library's sample-and-hold loop to
    1e-9 rad, and the step ends within 5 mrad of the reference (n = 2..5; 0.03 rad for the
    10-link)."""
    h = 1e-3
    sc = scenario(n)
    T = sc.step.T
    steps = int(round(T / h))
    dq = default_perturbation(n)
    res = run_driver(f"""
        c = Inst({str(fmus[n])!r}, "c")
        p = start_plant_from_reference(c, {str(fmus[('plant', n)])!r}, {dq!r})
        done(loop(c, p, {steps}))
    """, tmp_path)
    rows = _flat(res)
    t, q, qd = rows[:, 0], rows[:, 1:n + 1], rows[:, n + 1:2 * n + 1]
    o = 2 * n + 1
    V = rows[:, o + n - 1 + 8]
    q_ref = rows[:, o + n + 8: o + 2 * n + 8]
    assert np.allclose(t, np.arange(steps + 1) * h, atol=1e-12)

    ctrl = design_controller(default_parameters(n), n)   # the FMU's default law (sampled-data LQR)
    q0, qd0 = sc.initial_state(ctrl)
    assert np.array_equal(q[0], q0) and np.array_equal(qd[0], qd0)
    lib = simulate(ctrl, sc.chain(), q0, qd0, T, h=h)
    assert lib.success and lib.q.shape == q.shape
    dev_q = float(np.max(np.abs(q - lib.q)))
    dev_tau = float(np.max(np.abs(rows[:, o:o + n - 1] - lib.tau)))
    dev_V = float(np.max(np.abs(V - lib.V)))
    err_T = np.abs(q[-1] - q_ref[-1])
    print(f"n = {n}: V(0) = {V[0]:.6g}, V(T) = {V[-1]:.6g}, ratio {V[-1] / V[0]:.4g}; "
          f"|q - q_ref|(T) = {np.round(err_T, 5).tolist()} rad; FMU vs library: "
          f"q {dev_q:.2e} rad, tau {dev_tau:.2e} N.m, V {dev_V:.2e}")
    assert dev_q <= 1e-9
    assert dev_tau <= 1e-6 * max(1.0, float(np.max(np.abs(lib.tau))))
    # the default law (sampled-data LQR) ends the step on the reference: issue 10's 5 mrad at T
    # (issue 3's limit for the paper's law was 0.03 rad, with V(T) <= 1e-2 V(0))
    assert np.all(err_T <= (5e-3 if n <= 5 else 0.03)), err_T


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("params, words", [
    ({"ga_joint": 7}, ["ga_joint = 7", "2..4"]),
    ({"ga_joint": 1}, ["ga_joint = 1"]),
    ({"m[2]": -1.0}, ["m[2] = -1.0 kg", "> 0"]),
    ({"l[1]": float("nan")}, ["l[1] = nan"]),
    ({"pole[3]": 0.5}, ["pole[3] = 0.5"]),
    ({"theta": 0.5}, ["theta = 0.5"]),
    ({"kd": -1.0}, ["kd = -1.0"]),
    ({"T": 0.0}, ["T = 0.0 s", "> 0"]),
    ({"qga_start": 1.0, "qga_end": 1.0}, ["qga_start and qga_end must differ"]),
    ({"T": 1e-3, "law": 0}, ["infeasible controller design", "Theorem 3 denominator"]),   # the LQR does not need N
    ({"qga_start": math.pi + 0.5, "qga_end": math.pi - 0.5, "law": 0}, ["infeasible controller design"]),
    ({"T": 5.0}, ["infeasible controller design", "brackets the end condition"]),
])
def test_bad_parameters_refused_at_initialization(fmus, tmp_path, params, words):
    res = run_driver(f"""
        c = Inst({str(fmus[4])!r}, "c", logging=False, start=False)
        c.fmu.setupExperiment(startTime=0.0)
        c.fmu.enterInitializationMode()
        c.set({params!r})
        try:
            c.fmu.exitInitializationMode()
            status = "ok"
        except FMICallException as e:
            status = str(e)
        done([status, c.msgs])
    """, tmp_path)
    status, msgs = res
    assert "fmi2ExitInitializationMode failed" in status
    errors = [m[2] for m in msgs if m[0] >= 3]
    assert errors, "the message must reach the master with logging off"
    assert all(w in errors[0] for w in words), errors


def test_nonfinite_input_fails_step_and_get_with_a_message(fmus, tmp_path):
    res = run_driver(f"""
        c = Inst({str(fmus[4])!r}, "c", logging=False)
        c.do_step(0.123)
        c.set({{"qd[3]": float("nan")}})
        ref = c.get(c.names("q_ref"))               # no input dependency: still readable
        try:
            c.do_step(0.01)
            step = "ok"
        except FMICallException as e:
            step = str(e)
        t_after = c.t
        try:
            c.get(["tau[2]"])
            get = "ok"
        except FMICallException as e:
            get = str(e)
        done([step, get, c.msgs, ref])
    """, tmp_path)
    step, get, msgs, ref = res
    assert "fmi2DoStep failed" in step
    assert "fmi2GetReal failed" in get
    errors = [m[2] for m in msgs if m[0] >= 2]
    assert len(errors) >= 2
    assert "qd[3] = nan" in errors[0] and "t = 0.123 s" in errors[0] and "refused" in errors[0]
    assert "qd[3] = nan" in errors[1] and "t = 0.123 s" in errors[1]
    assert all(math.isfinite(v) for v in ref)


def test_parameter_change_after_initialization_refused(fmus, tmp_path):
    res = run_driver(f"""
        c = Inst({str(fmus[2])!r}, "c")
        try:
            c.set({{"theta": 30.0}})
            status = "ok"
        except FMICallException as e:
            status = str(e)
        done([status, c.msgs])
    """, tmp_path)
    status, msgs = res
    assert "failed" in status
    assert any("theta is fixed" in m[2] for m in msgs)


# --------------------------------------------------------------------------- state, reset
def test_fmu_state_save_restore_is_bitwise(fmus, tmp_path):
    """Save controller and plant at t = 0.2 s, run to 0.6 s (into the hold), restore, rerun:
    bitwise identical; the serialized controller state restored into a fresh instance too."""
    dq = default_perturbation(4)
    res = run_driver(f"""
        c = Inst({str(fmus[4])!r}, "c")
        p = start_plant_from_reference(c, {str(fmus[('plant', 4)])!r}, {dq!r})
        loop(c, p, 199, record=False)
        c.do_step(1e-3); p.do_step(1e-3)
        t_saved = c.t
        sc, sp = c.fmu.getFMUstate(), p.fmu.getFMUstate()
        ser_c, ser_p = c.fmu.serializeFMUstate(sc), p.fmu.serializeFMUstate(sp)
        first = loop(c, p, 400)
        c.fmu.setFMUstate(sc); p.fmu.setFMUstate(sp); c.t = p.t = t_saved
        second = loop(c, p, 400)
        c2 = Inst({str(fmus[4])!r}, "c2"); p2 = Inst({str(fmus[('plant', 4)])!r}, "p2")
        s3, s4 = c2.fmu.deSerializeFMUstate(ser_c), p2.fmu.deSerializeFMUstate(ser_p)
        c2.fmu.setFMUstate(s3); p2.fmu.setFMUstate(s4); c2.t = p2.t = t_saved
        third = loop(c2, p2, 400)
        done([first, second, third, t_saved])
    """, tmp_path)
    first, second, third, t_saved = res
    assert abs(t_saved - 0.2) < 1e-12
    assert first == second == third
    assert first[0] != first[-1]


def test_reset_then_rerun_is_identical(fmus, tmp_path):
    dq = default_perturbation(4)
    res = run_driver(f"""
        c = Inst({str(fmus[4])!r}, "c", params={{"theta": 22.0}})
        p = start_plant_from_reference(c, {str(fmus[('plant', 4)])!r}, {dq!r})
        first = loop(c, p, 120)
        c.fmu.reset(); p.fmu.reset()
        theta = c.get(["theta"])
        c.init({{"theta": 22.0}}); p.init(dict(zip(p.names("q_start", "qd_start"),
                                             [r[i] for r in [first[0]] for i in range(1, 9)])))
        second = loop(c, p, 120)
        done([first, second, theta])
    """, tmp_path)
    first, second, theta = res
    assert first == second
    assert theta == [20.0]          # reset restores the defaults


# --------------------------------------------------------------------------- isolation
def test_two_loops_of_different_n_in_one_process(fmus, tmp_path):
    """Controller + plant for n = 4 and for n = 2 (and a second n = 4 controller instance)
    stepped alternately in one process == each loop alone: every FMU runs its own code."""
    ids = {build_id_of(fmus[k]) for k in (2, 4, ("plant", 2), ("plant", 4))}
    assert len(ids) == 4
    d4, d2 = default_perturbation(4), default_perturbation(2)
    body = f"""
        c4 = Inst({str(fmus[4])!r}, "c4")
        p4 = start_plant_from_reference(c4, {str(fmus[('plant', 4)])!r}, {d4!r}, "p4")
        c2 = Inst({str(fmus[2])!r}, "c2")
        p2 = start_plant_from_reference(c2, {str(fmus[('plant', 2)])!r}, {d2!r}, "p2")
        c4b = Inst({str(fmus[4])!r}, "c4b", params={{"theta": 15.0}})
    """
    together = run_driver(body + """
        r4, r2, rb = [], [], []
        for k in range(150):
            r4 += loop(c4, p4, 0); c4.do_step(1e-3); p4.set(dict(zip(p4.names("tau"),
                                                                   r4[-1][9:12]))); p4.do_step(1e-3)
            r2 += loop(c2, p2, 0); c2.do_step(1e-3); p2.set(dict(zip(p2.names("tau"),
                                                                   r2[-1][5:6]))); p2.do_step(1e-3)
            c4b.set(dict(zip(c4b.names("q", "qd"), r4[-1][1:9]))); rb.append(ctrl_outputs(c4b))
            c4b.do_step(1e-3)
        done([r4, r2, rb])
    """, tmp_path)
    alone4 = run_driver(body.split("c2 =")[0] + "done(loop(c4, p4, 149))", tmp_path)
    alone2 = run_driver(f"""
        c2 = Inst({str(fmus[2])!r}, "c2")
        p2 = start_plant_from_reference(c2, {str(fmus[('plant', 2)])!r}, {d2!r}, "p2")
        done(loop(c2, p2, 149))
    """, tmp_path)
    assert together[0] == alone4
    assert together[1] == alone2
    assert together[2] != [r[9:] for r in together[0]]   # the theta = 15 instance differs


def test_fmu_ignores_the_hosts_controller_fmu(fmus, tmp_path):
    """A host that imported (and sabotaged) its own controller_fmu does not change the FMU."""
    dq = default_perturbation(4)
    body = textwrap.dedent(f"""
        c = Inst({str(fmus[4])!r}, "c", logging=True)
        p = start_plant_from_reference(c, {str(fmus[('plant', 4)])!r}, {dq!r})
        out = loop(c, p, 50)
    """)
    clean = run_driver(body + "done(out)\n", tmp_path)
    sabotage = textwrap.dedent("""
        import controller_fmu.controller, controller_fmu.runtime
        def sabotage(*args, **kwargs):
            raise RuntimeError("host controller_fmu used by the FMU")
        controller_fmu.controller.GAController.evaluate = sabotage
        controller_fmu.controller.GAController._evaluate = sabotage
        controller_fmu.runtime.ControllerCore.outputs = sabotage
    """)
    res = run_driver(sabotage + body + textwrap.dedent("""
        import controller_fmu
        done([out, [m[2] for m in c.msgs], controller_fmu.__file__], allow_host=True)
    """), tmp_path)
    out, msgs, host_file = res
    assert out == clean
    info = [m for m in msgs if m.startswith("controller FMU")]
    assert info and build_id_of(fmus[4]) in info[0] and "/resources/" in info[0]
    assert "/resources/" not in host_file


# --------------------------------------------------------------------------- CLI
def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "controller_fmu", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_cli_builds_a_valid_fmu(tmp_path):
    from fmpy.validation import validate_fmu
    out = tmp_path / "sub" / "ctrl3.fmu"
    proc = _cli("build", "--links", "3", "--output", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert out.is_file() and validate_fmu(str(out)) == []
    assert proc.stdout.strip() == str(out)


@pytest.mark.parametrize("args, code, words", [
    (["build", "--links", "1", "--output", "x.fmu"], 1, "--links must be >= 2"),
    (["build", "--links", "abc", "--output", "x.fmu"], 2, "invalid int value"),
    (["build", "--output", "x.fmu"], 2, "--links"),
    (["build", "--links", "3"], 2, "--output"),
    (["build", "--links", "3", "--output", "x.zip"], 1, ".fmu"),
    ([], 2, "COMMAND"),
])
def test_cli_bad_arguments(tmp_path, args, code, words):
    proc = _cli(*args, cwd=tmp_path)
    assert proc.returncode == code
    assert words in proc.stderr
    assert not (tmp_path / "x.fmu").exists()


def test_cli_unwritable_output(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    proc = _cli("build", "--links", "2", "--output", str(blocker / "c.fmu"), cwd=tmp_path)
    assert proc.returncode == 1
    assert "cannot write the FMU" in proc.stderr


def test_controller_fmus_from_different_code_versions_run_their_own_code(tmp_path):
    """A controller FMU built from a modified copy of controller_fmu (torques doubled in the
    core) next to one built from this checkout, in one process: each runs its own code."""
    import shutil
    from pathlib import Path
    repo = Path(__file__).resolve().parents[1]
    alt = tmp_path / "alt"
    shutil.copytree(repo / "controller_fmu", alt / "controller_fmu",
                    ignore=shutil.ignore_patterns("__pycache__"))
    rt = alt / "controller_fmu" / "runtime.py"
    text = rt.read_text()
    marker = "            self._out = out\n"
    assert text.count(marker) == 1
    rt.write_text(text.replace(marker, "            out = out._replace(tau=2.0 * out.tau)  "
                                       "# ALTERED COPY\n" + marker))
    alt_fmu = tmp_path / "alt4.fmu"
    proc = subprocess.run(
        [sys.executable, "-c",
         "import sys, controller_fmu; from controller_fmu.build import build_controller_fmu; "
         "assert controller_fmu.__file__.startswith(sys.argv[1]), controller_fmu.__file__; "
         "build_controller_fmu(4, sys.argv[2])", str(alt), str(alt_fmu)],
        cwd=alt, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    cur_fmu = build_controller_fmu(4, tmp_path / "cur4.fmu")
    assert build_id_of(alt_fmu) != build_id_of(cur_fmu)
    sc = scenario(4)
    ctrl = design_controller(default_parameters(4), 4)
    q, qd = sc.initial_state(ctrl)
    res = run_driver(f"""
        a = Inst({str(alt_fmu)!r}, "alt"); c = Inst({str(cur_fmu)!r}, "cur")
        ra, rc = [], []
        for k in range(20):
            for f, r in ((a, ra), (c, rc)):
                f.set(dict(zip(f.names("q", "qd"), {(q.tolist() + qd.tolist())!r})))
                r.append(f.get(f.names("tau")))
                f.do_step(0.01)
        done([ra, rc])
    """, tmp_path)
    ra, rc = res
    assert np.array_equal(np.array(ra), 2.0 * np.array(rc))
    assert rc[0] == ctrl.evaluate(0.0, q, qd).tau.tolist()


def test_fmu_state_carries_parameters_inputs_and_time(fmus, tmp_path):
    """A serialized state of an instance with non-default parameters, restored into a fresh
    default instance, brings the design, the inputs and the time with it."""
    params = {"theta": 24.0, "m[1]": 2.2, "k0[4]": 0.12}
    res = run_driver(f"""
        a = Inst({str(fmus[4])!r}, "a", params={params!r})
        a.do_step(0.05); a.do_step(0.05)
        a.set({{"q[1]": 0.29, "qd[2]": 0.4}})
        want = [ctrl_outputs(a), a.get(a.names("q", "qd", "theta", "m", "k0"))]
        ser = a.fmu.serializeFMUstate(a.fmu.getFMUstate())
        b = Inst({str(fmus[4])!r}, "b")
        before = ctrl_outputs(b)
        b.fmu.setFMUstate(b.fmu.deSerializeFMUstate(ser))
        got = [ctrl_outputs(b), b.get(b.names("q", "qd", "theta", "m", "k0"))]
        a.do_step(0.05); b.fmu.doStep(currentCommunicationPoint=0.1, communicationStepSize=0.05)
        done([want, got, before, ctrl_outputs(a), ctrl_outputs(b)])
    """, tmp_path)
    want, got, before, a_next, b_next = res
    assert got == want
    assert before != want[0]
    assert a_next == b_next and a_next != want[0]
    # q[1..4], qd[1..4], theta, m[1..4], k0[2..4]
    assert want[1][0] == 0.29 and want[1][5] == 0.4
    assert want[1][8] == 24.0 and want[1][9] == 2.2 and want[1][-1] == 0.12


def test_integer_and_boolean_parameters(fmus, tmp_path):
    """ga_joint (Integer) and theta_from_proof (Boolean) set through fmpy reach the design:
    compared with GAController built directly (ga_joint = 2 with joints 3, 4 constrained;
    theta = the proof's bound)."""
    from controller_fmu import GAController, Poly63
    sc = scenario(4)
    chain = sc.chain()
    a = GAController(chain, 2, {3: Poly63(math.pi, 0.0), 4: Poly63(0.1, 0.2)}, sc.step)
    b = sc.controller(theta="bound")
    q, qd = sc.initial_state(b)
    res = run_driver(f"""
        out = []
        for name, params in (("a", {{"ga_joint": 2, "k0[3]": math.pi, "b[3]": 0.0, "law": 0}}),
                             ("b", {{"theta_from_proof": True, "law": 0}})):
            c = Inst({str(fmus[4])!r}, name, params=params)
            c.set(dict(zip(c.names("q", "qd"), {(q.tolist() + qd.tolist())!r})))
            out.append([ctrl_outputs(c), c.fmu.getInteger([c.vr["ga_joint"]]),
                        c.fmu.getBoolean([c.vr["theta_from_proof"]])])
        done(out)
    """, tmp_path)
    (oa, ga_a, pa), (ob, ga_b, pb) = res
    assert ga_a == [2] and pa == [False] and ga_b == [3] and pb == [True]
    for got, ctrl in ((oa, a), (ob, b)):
        o = ctrl.evaluate(0.0, q, qd)
        assert got == o.tau.tolist() + o.e.tolist() + o.xi.tolist() + [o.V] + \
            o.q_ref.tolist() + o.qd_ref.tolist()
    assert b.theta > 300


def test_sampled_lqr_parameters_through_fmpy(fmus, tmp_path):
    """Through fmpy with logging off: a master step that differs from sample_period gives exactly one
    warning naming both values (and the run goes on); tau_max clips the torque and `saturated` counts the
    clipped joints; the outputs equal the library's design for the same parameters."""
    from controller_fmu.runtime import ControllerCore
    n = 4
    sc = scenario(n)
    q, qd = sc.initial_state(design_controller(default_parameters(n), n), 2.0)
    res = run_driver(f"""
        c = Inst({str(fmus[n])!r}, "c", params={{"tau_max[3]": 5.0, "sample_period": 1e-3}})
        c.set(dict(zip(c.names("q", "qd"), {(q.tolist() + qd.tolist())!r})))
        tau0 = c.get(c.names("tau")); sat0 = c.fmu.getInteger([c.vr["saturated"]])
        for k in range(3):
            c.do_step(2e-3)
        tau3 = c.get(c.names("tau")); sat3 = c.fmu.getInteger([c.vr["saturated"]])
        done([tau0, sat0, tau3, sat3, c.msgs, c.t])
    """, tmp_path)
    tau0, sat0, tau3, sat3, msgs, t = res
    core = ControllerCore(dict(default_parameters(n), **{"tau_max[3]": 5.0}), n, q=q, qd=qd)
    assert tau0 == core.outputs().tau.tolist() and sat0 == [core.saturated] == [1]
    assert abs(tau0[1]) == 5.0
    warnings = [m for m in msgs if m[0] == 1]
    assert len(warnings) == 1, msgs
    assert "communication step h = 0.002 s differs from the parameter sample_period = 0.001 s" in warnings[0][2]
    assert t == pytest.approx(6e-3) and all(math.isfinite(v) for v in tau3) and sat3[0] in (0, 1)
