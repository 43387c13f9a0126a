"""The plant FMU, built and then run through fmpy in subprocesses that have not imported the
project (pythonfmu FMUs share the host interpreter's ``sys.modules``).

Tolerances: the FMU and the library loop run the same bundled code on the same floats, so
their trajectories are compared for exact equality (asserted <= 1e-12 to allow for nothing
but the representation); the integration accuracy test uses the issue's 1e-9 rad bound.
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
from scipy.integrate import solve_ivp

from plant_fmu.build import build_plant_fmu, plant_start_values, plant_variable_meta
from plant_fmu.fmubuild import build_id_of
from plant_fmu.mechanics import LinkChain, default_parameters
from plant_fmu.simulate import default_start, simulate_plant

# --------------------------------------------------------------------------- subprocess driver
PRELUDE = COMMON_PRELUDE + textwrap.dedent(r'''
    def outputs(inst):
        n = inst.n
        names = ([f"q[{i}]" for i in range(1, n + 1)] + [f"qd[{i}]" for i in range(1, n + 1)]
                 + [f"x[{i}]" for i in range(1, n + 1)] + [f"y[{i}]" for i in range(1, n + 1)]
                 + ["energy"])
        return inst.get(names)

    def step(inst, tau, h):
        inst.set({f"tau[{i}]": tau[i - 2] for i in range(2, inst.n + 1)})
        inst.do_step(h)

    Inst.outputs = outputs
    Inst.step = step

    def tau_profile(k, n):
        # a deterministic, varying torque for step k (joints 2..n)
        return [3.0 * math.sin(0.05 * k + j) for j in range(n - 1)]

    def run(inst, steps, h=1e-3, profile=tau_profile):
        out = [inst.outputs()]
        for k in range(steps):
            inst.step(profile(k, inst.n), h)
            out.append(inst.outputs())
        return out
''')


def run_driver(body: str, tmp_path, timeout=300):
    """Run PRELUDE + body in a fresh interpreter; return the JSON passed to done()."""
    return run_script(PRELUDE, body, tmp_path, timeout)


def tau_profile(k, n):
    return [3.0 * math.sin(0.05 * k + j) for j in range(n - 1)]


def library_run(n, steps, h=1e-3, **params):
    start = plant_start_values(n, **params)
    chain = LinkChain(start["m"], start["l"], start["lc"], start["J"], start["g"])
    res = simulate_plant(chain, start["q_start"], start["qd_start"],
                         lambda t, q, qd: tau_profile(int(round(t / h)), n), h, steps,
                         start["max_substep"], start["tol"])
    return np.hstack([res["q"], res["qd"], res["x"], res["y"], res["energy"][:, None]])


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("fmus")
    return {n: build_plant_fmu(n, d / f"plant{n}.fmu") for n in (2, 4)}


# --------------------------------------------------------------------------- model description
def _md(path):
    with zipfile.ZipFile(path) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


@pytest.mark.parametrize("n", [2, 3, 4, 7])
def test_model_description_complete_and_valid(n, tmp_path, fmus):
    from fmpy.validation import validate_fmu
    path = fmus[n] if n in fmus else build_plant_fmu(n, tmp_path / f"p{n}.fmu")
    assert validate_fmu(str(path)) == []
    root = _md(path)
    svs = root.find("ModelVariables").findall("ScalarVariable")
    names = [sv.get("name") for sv in svs]
    expected = ([f"tau[{i}]" for i in range(2, n + 1)] + ["F_ext_x", "F_ext_y"]
                + [f"{v}[{i}]" for v in ("q", "qd", "x", "y") for i in range(1, n + 1)]
                + ["energy", "t_impact", "stance_x", "stance_y", "impact_loss", "impact_friction_ratio",
                   "grf_x", "grf_y", "friction_ratio"]
                + [f"{v}[{i}]" for v in ("q_plus", "qd_plus") for i in range(1, n + 1)]
                + ["ground_height", "ground_height_next"]
                + [f"{v}[{i}]" for v in ("m", "l", "lc", "J") for i in range(1, n + 1)]
                + ["g"] + [f"{v}[{i}]" for v in ("q_start", "qd_start") for i in range(1, n + 1)]
                + ["max_substep", "tol", "walking", "slope", "m_hip", "mu", "contact_check",
                   "terrain_spread", "terrain_seed", "terrain_heights", "steps", "scuffs"])
    assert names == expected
    meta = plant_variable_meta(n)
    units = {u.get("name") for u in root.find("UnitDefinitions")}
    for sv in svs:
        real = sv.find("Real")
        assert sv.get("description"), sv.get("name")
        if real is None:                      # walking (Boolean), contact_check, terrain_seed, steps, scuffs
            assert sv.get("name") in ("walking", "contact_check", "terrain_seed", "terrain_heights", "steps", "scuffs")
            continue
        assert real.get("unit") == meta[sv.get("name")][0] and real.get("unit") in units
    caus = {sv.get("name"): sv.get("causality") for sv in svs}
    assert all(caus[f"tau[{i}]"] == "input" for i in range(2, n + 1))
    assert caus["F_ext_x"] == caus["F_ext_y"] == "input"
    start = plant_start_values(n)
    for sv in svs:
        name = sv.get("name")
        if caus[name] == "parameter":
            assert sv.get("variability") == "fixed"
            base, _, idx = name.partition("[")
            want = start[base][int(idx[:-1]) - 1] if idx else start[base]
            if name == "walking":
                assert sv.find("Boolean").get("start") == "false" and want is False
                continue
            if name == "contact_check":
                assert sv.find("Integer").get("start") == "1" and want == 1
                continue
            if name == "terrain_seed":
                assert sv.find("Integer").get("start") == "0" and want == 0
                continue
            if name == "terrain_heights":         # a String parameter: the list of foothold heights, empty
                assert sv.find("String").get("start") == "" and want == ""
                continue
            assert float(sv.find("Real").get("start")) == want, name
    # plant outputs never depend directly on inputs: dependencies="" on every output
    ms = root.find("ModelStructure")
    outs = ms.find("Outputs").findall("Unknown")
    assert len(outs) == 4 * n + 1 + 7 + 3 + 2 * n + 2      # ... q_plus[i], qd_plus[i], ground_height(_next)
    assert all(u.get("dependencies") == "" for u in outs)
    init = ms.find("InitialUnknowns").findall("Unknown")
    assert [u.get("index") for u in init] == [u.get("index") for u in outs]
    q1 = init[0]
    assert names[int(q1.get("dependencies")) - 1] == "q_start[1]"
    cs = root.find("CoSimulation")
    assert cs.get("canGetAndSetFMUstate") == "true" and cs.get("canSerializeFMUstate") == "true"


# --------------------------------------------------------------------------- against the library
def test_fmu_matches_library_integration(fmus, tmp_path):
    """300 steps of 1 ms with a varying torque: FMU outputs == library loop (same code)."""
    steps = 300
    res = run_driver(f"""
        a = Inst({str(fmus[4])!r}, "a")
        done(run(a, {steps}))
    """, tmp_path)
    fmu = np.array(res)
    lib = library_run(4, steps)
    assert fmu.shape == lib.shape
    assert np.max(np.abs(fmu - lib)) <= 1e-12
    # the motion is not trivial (a test of a frozen plant would pass the comparison too)
    assert np.ptp(fmu[:, 0]) > 0.05


def test_fmu_parameters_are_applied(fmus, tmp_path):
    """Parameters set during initialization change the dynamics exactly like the library's."""
    params = {"m": [5.0, 7.0], "l": [0.8, 1.1], "lc": [0.3, 0.6], "J": [0.2, 0.4], "g": 9.0,
              "q_start": [0.2, 2.9], "qd_start": [0.1, -0.3], "max_substep": 5e-4, "tol": 1e-9}
    flat = {}
    for k, v in params.items():
        if isinstance(v, list):
            flat.update({f"{k}[{i}]": x for i, x in enumerate(v, 1)})
        else:
            flat[k] = v
    res = run_driver(f"""
        a = Inst({str(fmus[2])!r}, "a", params={flat!r})
        done(run(a, 200))
    """, tmp_path)
    lib = library_run(2, 200, **params)
    assert np.max(np.abs(np.array(res) - lib)) <= 1e-12
    assert np.max(np.abs(np.array(res) - library_run(2, 200))) > 1e-3


def test_get_real_mixes_outputs_parameters_and_inputs(fmus, tmp_path):
    """getReal with outputs, parameters and inputs in one call returns each variable's value
    (the outputs come from the model's flat list, the rest from their getters)."""
    res = run_driver(f"""
        a = Inst({str(fmus[4])!r}, "a", params={{"m[2]": 4.5}})
        a.set({{"tau[3]": 1.25}})
        a.do_step(1e-3)
        names = ["energy", "m[2]", "q[4]", "tau[3]", "qd[1]", "y[4]", "g", "x[1]"]
        mixed = a.get(names)
        single = [a.get([k])[0] for k in names]
        done([mixed, single, a.outputs()])
    """, tmp_path)
    mixed, single, outs = res
    assert mixed == single
    assert mixed[1] == 4.5 and mixed[3] == 1.25 and mixed[6] == 9.81
    n = 4
    assert mixed[0] == outs[4 * n] and mixed[2] == outs[3] and mixed[4] == outs[n] and mixed[5] == outs[3 * n + 3]


def test_10ms_step_accuracy_against_dop853(fmus, tmp_path):
    """One 10 ms doStep with constant torque agrees with DOP853 (rtol 1e-13) to 1e-9 rad."""
    tau = [4.0, -2.0, 1.0]
    res = run_driver(f"""
        a = Inst({str(fmus[4])!r}, "a")
        a.step({tau!r}, 0.01)
        done(a.outputs())
    """, tmp_path)
    chain = LinkChain(**default_parameters(4))
    q0, qd0 = default_start(4)

    def f(t, x):
        return np.concatenate([x[4:], chain.forward_dynamics(x[:4], x[4:], tau)])

    ref = solve_ivp(f, (0.0, 0.01), np.concatenate([q0, qd0]), method="DOP853",
                    rtol=1e-13, atol=1e-14).y[:, -1]
    err_q = np.max(np.abs(np.array(res[:4]) - ref[:4]))
    err_qd = np.max(np.abs(np.array(res[4:8]) - ref[4:]))
    print(f"10 ms step: |q - ref| = {err_q:.2e} rad, |qd - ref| = {err_qd:.2e} rad/s")
    assert err_q <= 1e-9
    assert err_qd <= 1e-7


# --------------------------------------------------------------------------- isolation
def test_two_fmus_with_different_n_in_one_process(fmus, tmp_path):
    """N=2 and N=4 (and a second N=4 instance) stepped alternately == each alone."""
    p2, p4 = str(fmus[2]), str(fmus[4])
    assert build_id_of(p2) != build_id_of(p4)
    together = run_driver(f"""
        a = Inst({p2!r}, "a"); b = Inst({p4!r}, "b"); c = Inst({p4!r}, "c")
        ra, rb, rc = [a.outputs()], [b.outputs()], [c.outputs()]
        for k in range(150):
            a.step(tau_profile(k, 2), 1e-3); ra.append(a.outputs())
            b.step(tau_profile(k, 4), 1e-3); rb.append(b.outputs())
            c.step([-v for v in tau_profile(k, 4)], 1e-3); rc.append(c.outputs())
        done([ra, rb, rc])
    """, tmp_path)
    alone_a = run_driver(f"done(run(Inst({p2!r}, 'a'), 150))", tmp_path)
    alone_b = run_driver(f"done(run(Inst({p4!r}, 'b'), 150))", tmp_path)
    alone_c = run_driver(f"done(run(Inst({p4!r}, 'c'), 150, "
                         f"profile=lambda k, n: [-v for v in tau_profile(k, n)]))", tmp_path)
    assert together[0] == alone_a
    assert together[1] == alone_b
    assert together[2] == alone_c
    assert together[1] != together[2]


def test_fmu_ignores_the_hosts_plant_fmu(fmus, tmp_path):
    """A host that imported (and sabotaged) its own plant_fmu does not change the FMU."""
    p4 = str(fmus[4])
    clean = run_driver(f"done(run(Inst({p4!r}, 'a'), 50))", tmp_path)
    res = run_driver(f"""
        import plant_fmu.integrate, plant_fmu.simulate, plant_fmu.mechanics
        def sabotage(*args, **kwargs):
            raise RuntimeError("host plant_fmu used by the FMU")
        plant_fmu.integrate.step = sabotage
        plant_fmu.simulate.step = sabotage
        plant_fmu.simulate.PlantModel.advance = sabotage
        plant_fmu.mechanics.LinkChain._mass_matrix = sabotage
        a = Inst({p4!r}, "a", logging=True)
        out = run(a, 50)
        import plant_fmu
        done([out, [m[2] for m in a.msgs], plant_fmu.__file__], allow_host=True)
    """, tmp_path)
    out, msgs, host_file = res
    assert out == clean
    bid = build_id_of(p4)
    info = [m for m in msgs if m.startswith("plant FMU")]
    assert info and bid in info[0] and "/resources/" in info[0]
    assert "/resources/" not in host_file


# --------------------------------------------------------------------------- bad input
def test_nonfinite_torque_fails_the_step_with_a_message(fmus, tmp_path):
    res = run_driver(f"""
        from fmpy.fmi1 import FMICallException
        a = Inst({str(fmus[4])!r}, "a", logging=False)
        a.step([1.0, 0.0, 0.0], 0.005)
        before = a.outputs()
        a.set({{"tau[3]": float("nan")}})
        try:
            a.fmu.doStep(currentCommunicationPoint=a.t, communicationStepSize=0.005)
            status = "ok"
        except FMICallException as e:
            status = str(e)
        done([status, a.msgs, before, a.outputs()])
    """, tmp_path)
    status, msgs, before, after = res
    assert "fmi2DoStep failed" in status
    errors = [m for m in msgs if m[0] >= 2]
    assert errors, "the error message must reach the master with logging off"
    assert "tau[3]" in errors[0][2] and "t = 0.005 s" in errors[0][2]
    assert after == before  # the step was refused, the state kept


def test_diverging_state_fails_the_step_with_a_message(fmus, tmp_path):
    res = run_driver(f"""
        from fmpy.fmi1 import FMICallException
        a = Inst({str(fmus[4])!r}, "a", logging=False)
        a.step([0.0, 0.0, 0.0], 0.002)
        try:
            a.step([0.0, 1e200, 0.0], 0.002)
            status = "ok"
        except FMICallException as e:
            status = str(e)
        done([status, a.msgs, a.outputs()])
    """, tmp_path)
    status, msgs, after = res
    assert "fmi2DoStep failed" in status
    assert msgs and "q[1..4], qd[1..4]" in msgs[-1][2] and "t = 0.002 s" in msgs[-1][2]
    assert all(math.isfinite(v) for v in after)


@pytest.mark.parametrize("name, value", [("m[2]", -1.0), ("l[1]", float("nan")),
                                         ("J[4]", -0.1), ("g", float("inf")),
                                         ("q_start[3]", float("nan")), ("max_substep", 0.0),
                                         ("tol", -1.0)])
def test_invalid_parameter_refused_at_initialization(fmus, tmp_path, name, value):
    res = run_driver(f"""
        from fmpy.fmi1 import FMICallException
        a = Inst({str(fmus[4])!r}, "a", logging=False, start=False)
        a.fmu.setupExperiment(startTime=0.0)
        a.fmu.enterInitializationMode()
        a.set({{{name!r}: float({str(value)!r})}})
        try:
            a.fmu.exitInitializationMode()
            status = "ok"
        except FMICallException as e:
            status = str(e)
        done([status, a.msgs])
    """, tmp_path)
    status, msgs = res
    assert "fmi2ExitInitializationMode failed" in status
    assert any(name in m[2] for m in msgs), msgs


def test_error_message_delivered_once_with_logging_on(fmus, tmp_path):
    res = run_driver(f"""
        from fmpy.fmi1 import FMICallException
        a = Inst({str(fmus[2])!r}, "a", logging=True)
        try:
            a.step([float("inf")], 0.001)
        except FMICallException:
            pass
        done(a.msgs)
    """, tmp_path)
    errors = [m for m in res if "tau[2]" in m[2]]
    assert len(errors) == 1 and errors[0][0] == 3


# --------------------------------------------------------------------------- state, reset
def test_get_set_fmu_state_reproduces_bitwise(fmus, tmp_path):
    res = run_driver(f"""
        a = Inst({str(fmus[4])!r}, "a")
        run(a, 40)
        t_saved = a.t
        s = a.fmu.getFMUstate()
        ser = a.fmu.serializeFMUstate(s)
        first = run(a, 60, profile=lambda k, n: tau_profile(k + 40, n))
        a.fmu.setFMUstate(s); a.t = t_saved
        second = run(a, 60, profile=lambda k, n: tau_profile(k + 40, n))
        s2 = a.fmu.deSerializeFMUstate(ser)
        a.fmu.setFMUstate(s2); a.t = t_saved
        third = run(a, 60, profile=lambda k, n: tau_profile(k + 40, n))
        a.fmu.freeFMUstate(s); a.fmu.freeFMUstate(s2)
        b = Inst({str(fmus[4])!r}, "b")          # a fresh instance takes the serialized state
        s3 = b.fmu.deSerializeFMUstate(ser)
        b.fmu.setFMUstate(s3); b.t = t_saved
        fourth = run(b, 60, profile=lambda k, n: tau_profile(k + 40, n))
        done([first, second, third, fourth])
    """, tmp_path)
    first, second, third, fourth = res
    assert first == second == third == fourth
    assert first[0] != first[-1]


def test_fmu_state_restores_parameters_and_inputs(fmus, tmp_path):
    """The saved state includes the parameters (chain) and the held torque."""
    res = run_driver(f"""
        a = Inst({str(fmus[2])!r}, "a", params={{"m[1]": 9.0, "q_start[1]": 0.1}})
        a.step([2.0], 0.003)
        s = a.fmu.getFMUstate()
        held = a.get(["tau[2]", "m[1]"])
        ref = a.outputs()
        a.fmu.doStep(currentCommunicationPoint=a.t, communicationStepSize=0.003)  # tau held
        ref2 = a.outputs()
        a.set({{"tau[2]": -5.0}}); a.fmu.doStep(currentCommunicationPoint=a.t + 0.003,
                                                communicationStepSize=0.003)
        a.fmu.setFMUstate(s)
        got = [a.get(["tau[2]", "m[1]"]), a.outputs()]
        a.fmu.doStep(currentCommunicationPoint=0.003, communicationStepSize=0.003)
        done([held, ref, ref2, got, a.outputs()])
    """, tmp_path)
    held, ref, ref2, got, after = res
    assert got[0] == held == [2.0, 9.0]
    assert got[1] == ref
    assert after == ref2


def test_reset_then_rerun_is_identical(fmus, tmp_path):
    params = {"m[2]": 4.5, "qd_start[1]": 0.2}
    res = run_driver(f"""
        a = Inst({str(fmus[4])!r}, "a", params={params!r})
        first = run(a, 80)
        a.fmu.reset()
        defaults = a.get(["m[2]", "qd_start[1]"])
        a.init({params!r})
        second = run(a, 80)
        a.fmu.reset(); a.init()
        plain = run(a, 1)
        done([first, second, defaults, plain])
    """, tmp_path)
    first, second, defaults, plain = res
    assert first == second
    start = plant_start_values(4)
    assert defaults == [start["m"][1], start["qd_start"][0]]
    assert plain[0][:4] == start["q_start"]


# --------------------------------------------------------------------------- CLI
def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "plant_fmu", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_cli_builds_a_valid_fmu(tmp_path):
    from fmpy.validation import validate_fmu
    out = tmp_path / "sub" / "plant3.fmu"
    proc = _cli("build", "--links", "3", "--output", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert out.is_file() and validate_fmu(str(out)) == []


@pytest.mark.parametrize("args, code, words", [
    (["build", "--links", "1", "--output", "x.fmu"], 1, "--links must be >= 2"),
    (["build", "--links", "0", "--output", "x.fmu"], 1, "--links must be >= 2"),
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
    proc = _cli("build", "--links", "3", "--output", str(blocker / "p.fmu"), cwd=tmp_path)
    assert proc.returncode == 1
    assert "cannot write the FMU" in proc.stderr
