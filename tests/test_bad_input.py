"""Bad input campaign: every kind of bad input gets a clear message naming the problem.

For each kind (``B01`` ... below; the table with outcomes is in docs/bad_input.md):

* the message names the problem (asserted substring: the variable, parameter, file or
  condition, with its value or time where there is one);
* no crash of the host: the driver runs in a subprocess, frees every instance after the
  failure, runs the garbage collector, reports and exits normally (a crash, also one at exit, shows as a
  non-zero return code -- pythonfmu 0.7.0 used to crash the host here, see
  ``plant_fmu.fmu_runtime.guard_fatal``); the CLI exits with its documented code (2 bad input,
  1 run stopped) and never with a Python traceback;
* no hang: every subprocess has a time limit (``timeout=`` below);
* for a run: the results up to the failure are kept (results.csv holds every point up to the
  last good one), and nothing is written for input refused before the run.

FMU-level cases drive the built FMUs with fmpy in a fresh interpreter that has not imported
the project; configuration cases go through ``python -m orchestrator``.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from orchestrator.builtin import builder_available

PY = sys.executable
HERE = Path(__file__).resolve().parent
DOC = HERE.parent / "docs" / "bad_input.md"  # the campaign's table
pytestmark = pytest.mark.skipif(not (builder_available("plant") and builder_available("controller")),
                                reason="the builtin FMU builders do not exist yet")

TIMEOUT = 300  # s: generous, a hang is what it catches (a run below takes 1-20 s)


@pytest.fixture(scope="module")
def fmus(builtin_fmus):
    return {"plant": builtin_fmus["plant", 4], "controller": builtin_fmus["controller", 4],
            "plant3": builtin_fmus["plant", 3]}


# --------------------------------------------------------------------------------------- FMU driver

DRIVER = textwrap.dedent(r'''
    import gc, json, sys
    nan, inf = float("nan"), float("inf")   # for repr()-ed values in the case bodies
    from fmpy import read_model_description, extract, calloc, free
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE,
                           fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE)
    OUT = {"events": [], "messages": []}

    def _log(env, name, status, cat, msg):
        OUT["messages"].append(msg.decode("utf-8", "replace"))

    CB = fmi2CallbackFunctions()
    CB.logger = fmi2CallbackLoggerTYPE(_log)
    CB.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    CB.freeMemory = fmi2CallbackFreeMemoryTYPE(free)

    class Inst:
        def __init__(self, path, name):
            self.md = read_model_description(path)
            self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
            self.types = {v.name: v.type for v in self.md.modelVariables}
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=extract(path),
                                 modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
            self.fmu.instantiate(callbacks=CB, loggingOn=False)
            self.fmu.setupExperiment(startTime=0.0)

        def set(self, values):
            for k, v in values.items():
                if self.types[k] == "Integer":
                    self.fmu.setInteger([self.vr[k]], [int(v)])
                elif self.types[k] == "Boolean":
                    self.fmu.setBoolean([self.vr[k]], [bool(v)])
                else:
                    self.fmu.setReal([self.vr[k]], [float(v)])

        def get(self, names):
            return self.fmu.getReal([self.vr[k] for k in names])

        def init(self):
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()

    def attempt(what, fn, *args):
        try:
            r = fn(*args)
            OUT["events"].append([what, "ok", None])
            return r
        except Exception as e:
            OUT["events"].append([what, "failed", str(e)])
            return None

    def finish(*insts):
        for i in insts:
            try:
                i.fmu.freeInstance()
            except Exception as e:
                OUT["events"].append(["freeInstance", "failed", str(e)])
        gc.collect(); gc.collect()
        print("RESULT " + json.dumps(OUT), flush=True)
''')


def drive(body: str, tmp_path: Path, timeout=TIMEOUT) -> dict:
    """Run DRIVER + body in a fresh interpreter; assert it exited normally; return its record."""
    script = tmp_path / "drive.py"
    script.write_text(DRIVER + textwrap.dedent(body), encoding="utf-8")
    proc = subprocess.run([PY, str(script)], capture_output=True, text=True, timeout=timeout, cwd=tmp_path)
    assert proc.returncode == 0, f"host process died (code {proc.returncode}):\n{proc.stderr[-3000:]}"
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    res = json.loads(line[7:])
    res["stderr"] = proc.stderr
    return res


def failed(res, what):
    ev = [e for e in res["events"] if e[0] == what]
    assert ev, res["events"]
    assert ev[-1][1] == "failed", f"{what} did not fail: {res['events']}"
    return ev[-1][2]


def said(res, *needles):
    text = "\n".join(res["messages"]) + "\n" + res["stderr"]
    for n in needles:
        assert n in text, f"{n!r} not in the FMU's messages:\n{text[-3000:]}"


def plant_step_case(fmus, tmp_path, tau, steps_before=2):
    return drive(f"""
        p = Inst({fmus['plant']!r}, "plant")
        p.init()
        t = 0.0
        for k in range({steps_before}):
            p.fmu.doStep(t, 1e-3); t += 1e-3
        before = p.get(["q[1]", "q[2]"])
        p.set({{"tau[2]": {tau[0]!r}, "tau[3]": {tau[1]!r}, "tau[4]": {tau[2]!r}}})
        attempt("doStep", p.fmu.doStep, t, 1e-3)
        OUT["kept"] = p.get(["q[1]", "q[2]"]) == before
        finish(p)
    """, tmp_path)


# ---------------------------------------------------------------- torques and states (plant FMU)

def test_B01_nan_torque(fmus, tmp_path):
    res = plant_step_case(fmus, tmp_path, [0.0, float("nan"), 0.0])
    assert "discard" in failed(res, "doStep")
    said(res, "input tau[3] = nan N.m is not finite at t = 0.002 s")
    assert res["kept"]                                  # the state stays at t


def test_B02_infinite_torque(fmus, tmp_path):
    res = plant_step_case(fmus, tmp_path, [float("-inf"), 0.0, 0.0])
    failed(res, "doStep")
    said(res, "input tau[2] = -inf N.m is not finite")
    assert res["kept"]


def test_B03_huge_torque(fmus, tmp_path):
    res = plant_step_case(fmus, tmp_path, [1e300, -1e300, 1e300])
    failed(res, "doStep")
    said(res, "diverged or became non-finite integrating from t = 0.002 s")
    assert res["kept"]


def _plant_params_case(fmus, tmp_path, params):
    return drive(f"""
        p = Inst({fmus['plant']!r}, "plant")
        p.set({params!r})
        attempt("init", p.init)
        finish(p)
    """, tmp_path)


def test_B04_nonfinite_start_state(fmus, tmp_path):
    res = _plant_params_case(fmus, tmp_path, {"q_start[2]": float("nan")})
    assert "fatal" in failed(res, "init")
    said(res, "invalid parameter at initialization", "q_start[2]")


def test_B05_huge_start_velocity(fmus, tmp_path):
    res = drive(f"""
        p = Inst({fmus['plant']!r}, "plant")
        p.set({{"qd_start[4]": 1e200}})
        attempt("init", p.init)
        attempt("doStep", p.fmu.doStep, 0.0, 1e-3)
        finish(p)
    """, tmp_path)
    ok_init = [e for e in res["events"] if e[0] == "init"][0][1] == "ok"
    if ok_init:   # finite, so accepted; the first step cannot integrate it
        failed(res, "doStep")
        said(res, "non-finite integrating from t = 0.0 s")
    else:
        said(res, "qd_start[4]")


@pytest.mark.parametrize("params,words", [
    ({"m[2]": 0.0}, "m[2] = 0.0 kg (mass of link 2) must be > 0"),
    ({"m[1]": -1.0}, "m[1] = -1.0 kg"),
    ({"l[3]": 0.0}, "l[3] = 0.0 m"),
    ({"l[1]": -0.5}, "l[1] = -0.5 m"),
    ({"J[2]": -0.1}, "J[2] = -0.1"),
    ({"lc[1]": float("nan")}, "lc[1] = nan"),
], ids=["B06_zero_mass", "B07_negative_mass", "B08_zero_length", "B09_negative_length",
        "B10_negative_inertia", "B11_nan_com"])
def test_B06_B11_invalid_link_parameters(fmus, tmp_path, params, words):
    res = _plant_params_case(fmus, tmp_path, params)
    assert "fatal" in failed(res, "init")
    said(res, "invalid parameter at initialization", words)


# ------------------------------------------------------------------------ controller FMU inputs

def _controller_input_case(fmus, tmp_path, name, value):
    return drive(f"""
        c = Inst({fmus['controller']!r}, "controller")
        c.init()
        c.fmu.doStep(0.0, 1e-3)
        c.set({{{name!r}: {value!r}}})
        attempt("getReal", c.get, ["tau[2]", "tau[3]", "tau[4]"])
        attempt("doStep", c.fmu.doStep, 1e-3, 1e-3)
        finish(c)
    """, tmp_path)


def test_B12_nonfinite_controller_input(fmus, tmp_path):
    res = _controller_input_case(fmus, tmp_path, "q[2]", float("nan"))
    failed(res, "getReal")
    failed(res, "doStep")
    said(res, "input q[2] = nan is not finite at t = 0.001 s")


def test_B13_huge_controller_input(fmus, tmp_path):
    res = _controller_input_case(fmus, tmp_path, "qd[3]", 1e300)
    failed(res, "getReal")
    said(res, "are not finite at t = 0.001 s")


# ---------------------------------------------------------------------- controller design

@pytest.mark.parametrize("params,words", [
    ({"ga_joint": 7}, "ga_joint = 7 must be an actuated chain joint in 2..4"),
    ({"ga_joint": 1}, "ga_joint = 1 must be an actuated chain joint in 2..4"),
    ({"T": 3.0}, "no initial angular momentum xi2(0) brackets the end condition"),
    ({"T": 0.3, "law": 0}, "Theorem 3 denominator N = mu1 mu3 - mu3' + mu2 changes sign on [0, T]"),
    ({"k0[2]": 1.0}, "became singular (det d(xi1,xi3)/dqbar = 0)"),
    ({"theta": 0.5}, "theta = 0.5 must be >= 1"),
    ({"pole[2]": 1.0}, "pole[2] = 1.0 1/s must be < 0"),
    ({"lqr_w": -5.0}, "invalid parameter at initialization: parameter lqr_w = -5.0 N.m/s2 must be > 0"),
    ({"lqr_angle[2]": float("nan")}, "parameter lqr_angle[2] = nan rad must be finite"),
    ({"tau_max[3]": -10.0}, "parameter tau_max[3] = -10.0 N.m must be >= 0 (0: no limit)"),
    ({"input_delay": 2}, "parameter input_delay = 2 must be 0 or 1"),
    ({"kp": 1e12}, "sampled-data LQR design failed: the feedback gains are not finite"),
], ids=["B14_ga_joint_out_of_range", "B15_ga_joint_unactuated", "B16_infeasible_step_no_bracket",
        "B17_theorem3_condition_fails", "B18_regularity_condition_fails", "B19_theta_below_1",
        "B20_unstable_pole", "B44_negative_lqr_weight", "B45_nan_lqr_weight", "B46_negative_torque_limit",
        "B47_input_delay_2", "B48_lqr_design_not_finite"])
def test_B14_B20_B44_B48_controller_design_refused(fmus, tmp_path, params, words):
    res = drive(f"""
        c = Inst({fmus['controller']!r}, "controller")
        c.set({params!r})
        attempt("init", c.init)
        finish(c)
    """, tmp_path)
    assert "fatal" in failed(res, "init")
    said(res, words)


# ------------------------------------------------------------------------------ N below 2

@pytest.mark.parametrize("module", ["plant_fmu", "controller_fmu"])
def test_B21_links_below_two_build(tmp_path, module):
    out = tmp_path / "x.fmu"
    p = subprocess.run([PY, "-m", module, "build", "--links", "1", "--output", str(out)],
                       capture_output=True, text=True, timeout=TIMEOUT)
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert "--links must be >= 2" in p.stderr and not out.exists()


# ------------------------------------------------------------------------- configurations

def cli(*args, timeout=TIMEOUT):
    p = subprocess.run([PY, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                       timeout=timeout)
    assert p.returncode >= 0, f"the CLI crashed (signal {-p.returncode}):\n{p.stderr[-3000:]}"
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    return p


def refused(tmp_path, config_text, *needles, args=()):
    """A configuration refused before anything runs: exit 2, the message, no output folder."""
    cfg = tmp_path / "sys.toml"
    cfg.write_text(textwrap.dedent(config_text), encoding="utf-8")
    out = tmp_path / "out"
    p = cli("run", cfg, "--out", out, "--no-plots", *args)
    assert p.returncode == 2, p.stderr
    for n in needles:
        assert n in p.stderr, f"{n!r} not in:\n{p.stderr}"
    assert not out.exists()
    return p


PAIR = """
[simulation]
stop_time = 0.01
[components.controller]
{ctrl}
[components.plant]
{plant}
"""


def test_B22_links_below_two_config(tmp_path):
    refused(tmp_path, PAIR.format(ctrl='builtin = "controller"\nlinks = 1', plant='builtin = "plant"\nlinks = 4'),
            "builtin components need links = N, an integer >= 2, got 1")


def test_B23_plant_and_controller_with_different_n(tmp_path, fmus):
    refused(tmp_path, PAIR.format(ctrl=f'fmu = "{fmus["controller"]}"', plant=f'fmu = "{fmus["plant3"]}"'),
            "plant and controller have a different number of links", "N = 3", "N = 4")


def _fmu_file_case(tmp_path, fmus, make, *needles):
    bad = tmp_path / "bad.fmu"
    make(bad)
    refused(tmp_path, PAIR.format(ctrl='builtin = "controller"\nlinks = 4', plant=f'fmu = "{bad}"'), *needles)


def test_B24_missing_fmu(tmp_path, fmus):
    _fmu_file_case(tmp_path, fmus, lambda p: None, "bad.fmu", "does not exist")


def test_B25_empty_fmu(tmp_path, fmus):
    _fmu_file_case(tmp_path, fmus, lambda p: p.write_bytes(b""), "is empty, not an FMU")


def test_B26_truncated_fmu(tmp_path, fmus):
    data = Path(fmus["plant"]).read_bytes()
    _fmu_file_case(tmp_path, fmus, lambda p: p.write_bytes(data[: len(data) // 2]), "bad.fmu", "not")


def test_B27_non_fmu_files(tmp_path, fmus):
    _fmu_file_case(tmp_path, fmus, lambda p: p.write_text("not an archive\n"), "is not an FMU (not a zip archive)")

    def zip_without_md(p):
        with zipfile.ZipFile(p, "w") as zf:
            zf.writestr("readme.txt", "hello")
    _fmu_file_case(tmp_path, fmus, zip_without_md, "no modelDescription.xml in the archive")


def test_B28_model_exchange_only_fmu(tmp_path, fmus):
    """The plant FMU with its CoSimulation element replaced by ModelExchange."""
    def me_only(p):
        with zipfile.ZipFile(fmus["plant"]) as src, zipfile.ZipFile(p, "w") as dst:
            for item in src.infolist():
                data = src.read(item.filename)
                if item.filename == "modelDescription.xml":
                    text = data.decode("utf-8")
                    assert "<CoSimulation" in text
                    text = text.replace("<CoSimulation", "<ModelExchange", 1)
                    data = text.encode("utf-8")
                dst.writestr(item, data)
    _fmu_file_case(tmp_path, fmus, me_only, "has no co-simulation interface (model exchange only)")


def test_B29_unknown_variable(tmp_path):
    refused(tmp_path, PAIR.format(ctrl='builtin = "controller"\nlinks = 4\n[components.controller.parameters]\n'
                                       'thetta = 22.0', plant='builtin = "plant"\nlinks = 4'),
            "unknown variable controller.thetta", "did you mean 'theta'")


def test_B30_causality_mismatch(tmp_path):
    text = PAIR.format(ctrl='builtin = "controller"\nlinks = 4', plant='builtin = "plant"\nlinks = 4')
    refused(tmp_path, text + '[[connections]]\nfrom = "controller.q[1]"\nto = "plant.tau[2]"\n',
            "causality mismatch: controller.q[1] is input, a connection starts at an output")
    refused(tmp_path, text.replace('links = 4\n[components.plant]', 'links = 4\n[components.controller.parameters]\n'
                                   '"tau[2]" = 1.0\n[components.plant]', 1),
            "causality mismatch: controller.tau[2] is output")


def test_B31_type_mismatch(tmp_path):
    refused(tmp_path, PAIR.format(ctrl='builtin = "controller"\nlinks = 4\n[components.controller.parameters]\n'
                                       'kp = "stiff"', plant='builtin = "plant"\nlinks = 4'),
            "type mismatch: kp is Real, got str 'stiff'")


def test_B32_malformed_configuration(tmp_path):
    refused(tmp_path, "[simulation\nstop_time = 0.5\n", "is not valid TOML")
    refused(tmp_path, "[simulation]\nstop_tim = 0.5\n[components.plant]\nbuiltin = \"plant\"\nlinks = 4\n",
            "unknown key 'stop_tim'", "did you mean 'stop_time'")


@pytest.mark.parametrize("args,words", [
    (["--step", "0"], "--step must be a finite number > 0, got 0.0"),          # named as given (issue 25)
    (["--step=-1e-3"], "--step must be a finite number > 0, got -0.001"),
    (["--step", "nan"], "--step must be a finite number, got nan"),
    (["--stop=-0.1"], "--stop (-0.1) must be after start_time (0.0)"),
], ids=["B33_step_zero", "B34_step_negative", "B35_step_nan", "B36_stop_before_start"])
def test_B33_B36_bad_steps_and_times(tmp_path, args, words):
    out = tmp_path / "out"
    p = cli("run", "--out", out, "--no-plots", *args)
    assert p.returncode == 2 and words in p.stderr, p.stderr
    assert not out.exists()


def test_B37_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    p = cli("run", "--out", blocker / "results", "--no-plots")
    assert p.returncode == 2 and f"{str(blocker)!r} is a file, not a folder" in p.stderr, p.stderr
    assert "write permission" not in p.stderr
    p = cli("run", "--out", blocker, "--no-plots")
    assert p.returncode == 2 and "exists and is not a folder" in p.stderr, p.stderr
    if os.geteuid() != 0:  # root ignores permission bits
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        try:
            p = cli("run", "--out", ro / "results", "--no-plots")
            assert p.returncode == 2 and "not writable" in p.stderr
        finally:
            ro.chmod(0o755)


# ------------------------------------------------------------------ failures during a run

def test_B38_divergence_during_a_run_keeps_the_results(tmp_path):
    """The paper's Theorem 3 law without delay compensation is unstable under Jacobi at h = 1 ms: the
    plant refuses the step at 0.388 s."""
    out = tmp_path / "out"
    p = cli("run", "--ordering", "jacobi", "--set", "controller.law=0", "--set", "controller.input_delay=0",
            "--out", out, "--no-plots", "-q")
    assert p.returncode == 1, p.stderr
    assert "run stopped at t = 0.388 s" in p.stderr and "plant: fmi2DoStep failed" in p.stderr
    assert "diverged or became non-finite integrating from t = 0.388 s" in p.stderr
    from fmpy.util import read_csv
    r = read_csv(str(out / "results.csv"))
    assert len(r) == 389 and r["time"][-1] == pytest.approx(0.388, abs=1e-12)   # every good point kept
    assert all(math.isfinite(x) for x in r["q[1]"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == -1 and summary["t_stop"] == pytest.approx(0.388)


def test_B39_infeasible_design_in_a_run(tmp_path):
    out = tmp_path / "out"
    p = cli("run", "--set", "controller.T=3.0", "--out", out, "--no-plots", "-q")
    assert p.returncode == 1
    assert "initialization failed: controller: fmi2ExitInitializationMode failed" in p.stderr
    assert "no initial angular momentum xi2(0) brackets" in p.stderr and "Change the step" in p.stderr


def test_B40_refused_plant_parameter_in_a_run_does_not_crash(tmp_path):
    """The case that crashed the host (pythonfmu double release): run it several times."""
    for k in range(3):
        p = cli("run", "--set", "plant.m[2]=0", "--out", tmp_path / f"o{k}", "--no-plots", "-q")
        assert p.returncode == 1, (p.returncode, p.stderr[-2000:])
        assert "m[2] = 0.0 kg (mass of link 2) must be > 0" in p.stderr


# ------------------------------------------------------------------------------ SSP files

def test_B41_bad_ssp_files(tmp_path, fmus):
    good = tmp_path / "good.ssp"
    p = cli("export-ssp", "--output", good)
    assert p.returncode == 0, p.stderr
    data = good.read_bytes()
    cases = {"truncated.ssp": data[: len(data) // 3], "text.ssp": b"hello", "empty.ssp": b""}
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
    with zipfile.ZipFile(tmp_path / "nossd.ssp", "w") as zf:
        zf.writestr("resources/x.txt", "x")
    with zipfile.ZipFile(tmp_path / "badxml.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", "<ssd:SystemStructureDescription")
    for name in ("truncated.ssp", "text.ssp", "empty.ssp", "nossd.ssp", "badxml.ssp", "missing.ssp"):
        p = cli("run", tmp_path / name, "--out", tmp_path / "out", "--no-plots")
        assert p.returncode == 2, (name, p.stderr)
        assert name in p.stderr or "SystemStructure.ssd" in p.stderr, (name, p.stderr)
        assert not (tmp_path / "out").exists()


def test_B42_libcosim_step_not_whole_nanoseconds(tmp_path):
    pytest.importorskip("libcosimpy")
    p = subprocess.run([PY, "-m", "orchestrator.libcosim_run", "--step", "3.3e-10", "--stop", "1e-8", "--out",
                        str(tmp_path / "o"), "--no-plots", "-q"], capture_output=True, text=True, timeout=TIMEOUT)
    assert p.returncode == 2 and "not a whole number of nanoseconds" in p.stderr, p.stderr[-2000:]


def test_B43_libcosim_with_a_refused_parameter_does_not_abort(tmp_path):
    """libcosim aborts the process when an FMU fails during its initialization (an uncaught exception in
    its worker thread); run_libcosim initializes once with fmpy first and reports the failure instead."""
    pytest.importorskip("libcosimpy")
    code = ("from orchestrator.libcosim_run import run_libcosim\n"
            "r = run_libcosim(None, parameters={'plant.m[2]': 0.0}, stop_time=0.01, echo_log=False)\n"
            "print('STATUS', r.status, len(r.time)); print(r.message, flush=True)\n")
    p = subprocess.run([PY, "-c", code], capture_output=True, text=True, timeout=TIMEOUT)
    assert p.returncode == 0, (p.returncode, p.stderr[-2000:])
    assert "STATUS -1 0" in p.stdout
    assert "m[2] = 0.0 kg (mass of link 2) must be > 0" in p.stdout and "before starting libcosim" in p.stdout


# ------------------------------------------------------------------------- the table in docs

def test_campaign_has_25_kinds_and_the_table_lists_them():
    import re
    src = Path(__file__).read_text(encoding="utf-8")
    kinds = set(re.findall(r"B(\d\d)_[a-z]", src))
    assert len(kinds) >= 25, sorted(kinds)
    table = DOC.read_text(encoding="utf-8")
    missing = [k for k in sorted(kinds) if f"| B{k} " not in table]
    assert not missing, f"docs/bad_input.md lacks rows for {missing}"
