"""The native (C) controller FMU against the pythonfmu controller FMU, loaded as users load them.

The FMUs are built the way a user builds them (``python -m controller_fmu build --native`` in a subprocess, with
the walk's ``gait.toml`` as ``--config``); the runs are ``ga-walker run`` / ``ga-walker walk`` in subprocesses
(fmpy) with the FMUs given by path in the configuration, and fmpy drivers in fresh interpreters that never
imported the project (tests/fmu_driver.py).  The reference is always the pythonfmu pair (plant and controller),
which the rest of the suite checks against independent derivations.

Tolerance (issue 24): 1e-9 rad on q over the run.  The native controller does the pythonfmu controller's
floating-point operations in the same order where it can; numpy's dot products and LAPACK's solves round
differently, so the torques differ by ~1e-11 N m and the angles by ~1e-13 rad (measured, printed by the tests).
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.util import read_csv

from fmu_driver import COMMON_PRELUDE, fmusim_runs, run_fmpy, run_fmusim, run_script
from orchestrator.builtin import builtin_fmu

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                reason="no C compiler")

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
ATOL_RAD = 1e-9       # issue 24: native vs pythonfmu to 1e-9 rad over the run


def _cli(*args, timeout=900, cwd=ROOT, env=None):
    return subprocess.run([PY, *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=cwd, env=env)


def _build(out, *args):
    p = _cli("-m", "controller_fmu", "build", "--native", "--links", "4", "--output", out, *args)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == str(out)
    return out


def _walk_toml() -> Path:
    from orchestrator.cli import designed_gait_config
    return Path(designed_gait_config(4, quiet=True).source)


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("native_ctrl")
    p = _cli("-m", "plant_fmu", "build", "--links", "4", "--native", "--output", d / "plant.fmu")
    assert p.returncode == 0, p.stderr
    return {"plant": d / "plant.fmu", "default": _build(d / "default.fmu"),
            "walk": _build(d / "walk.fmu", "--config", _walk_toml()),
            "py_plant": builtin_fmu("plant", 4), "py_controller": builtin_fmu("controller", 4)}


def _swap(text: str, kind: str, fmu: Path) -> str:
    """The configuration with its builtin ``kind`` replaced by an FMU file."""
    out, n = re.subn(rf'\[components\.{kind}\]\nbuiltin = "{kind}"[^\n]*\nlinks = \d+',
                     f'[components.{kind}]\nfmu = "{fmu}"\nrole = "{kind}"', text)
    assert n == 1, kind
    return out


def _native_pair(src: Path, fmus, controller: Path, dest: Path) -> Path:
    dest.write_text(_swap(_swap(src.read_text(), "plant", fmus["plant"]), "controller", controller))
    return dest


def _max_dq(a, b, n=4):
    assert len(a) == len(b) > 100
    return max(float(np.max(np.abs(a[f"q[{i}]"] - b[f"q[{i}]"]))) for i in range(1, n + 1))


# ------------------------------------------------------------------------------------------ the archive

def test_model_description_is_the_pythonfmu_controllers_with_a_native_binary(fmus):
    a, b = read_model_description(str(fmus["py_controller"])), read_model_description(str(fmus["default"]))
    key = lambda v: (v.name, v.valueReference, v.type, v.causality, v.variability, v.initial, v.unit,
                     v.description, v.start)
    assert [key(v) for v in a.modelVariables] == [key(v) for v in b.modelVariables]
    dep = lambda us: [(u.variable.name, [d.name for d in u.dependencies]) for u in us]
    assert dep(a.outputs) == dep(b.outputs) and dep(a.initialUnknowns) == dep(b.initialUnknowns)
    assert a.modelName == b.modelName and a.guid != b.guid
    cs = b.coSimulation
    assert cs.modelIdentifier == "ControllerNative" and cs.needsExecutionTool is False
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    assert b.buildConfigurations[0].sourceFileSets[0].sourceFiles == ["controller_native.c"]
    # the walk's build carries the gait set's parameters as its start values
    w = {v.name: v.start for v in read_model_description(str(fmus["walk"])).modelVariables}
    assert w["law"] == "3" and w["gait_set"] == "4"


def test_validation_is_clean_and_the_binary_needs_libc_and_libm_only(fmus, tmp_path):
    from fmpy.validation import validate_fmu
    for kind in ("default", "walk"):
        assert validate_fmu(str(fmus[kind])) == [], kind
    with zipfile.ZipFile(fmus["walk"]) as zf:
        names = zf.namelist()
        zf.extractall(tmp_path)
    assert "binaries/linux64/ControllerNative.so" in names and not any(n.startswith("resources/") for n in names)
    for f in ("controller_native.c", "controller_config.h", "controller_design.h", "controller_gen.h",
              "fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h", "fmi2_LICENSE.txt"):
        assert f"sources/{f}" in names, f
    so = str(tmp_path / "binaries" / "linux64" / "ControllerNative.so")
    if not (shutil.which("readelf") and shutil.which("nm")):
        pytest.skip("binutils (readelf, nm) not installed")
    needed = re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]",
                        subprocess.run(["readelf", "-d", so], capture_output=True, text=True).stdout)
    assert sorted(needed) == ["libc.so.6", "libm.so.6"], needed
    undefined = subprocess.run(["nm", "-D", "--undefined-only", so], capture_output=True, text=True).stdout.split()
    assert not [s for s in undefined if s.startswith(("Py", "_Py"))]


# ------------------------------------------------------------------------------------------ the numbers

def test_default_run_equals_the_pythonfmu_pair(fmus, tmp_path):
    """`ga-walker run` (the default step, law 1, Gauss-Seidel): the native pair against the pythonfmu pair."""
    src = ROOT / "orchestrator" / "default_system.toml"
    cfg = _native_pair(src, fmus, fmus["default"], tmp_path / "native.toml")
    ref = _cli("-m", "orchestrator", "run", "--out", tmp_path / "py", "-q", "--no-plots", cwd=tmp_path)
    nat = _cli("-m", "orchestrator", "run", cfg, "--out", tmp_path / "c", "-q", "--no-plots", cwd=tmp_path)
    assert ref.returncode == 0 and nat.returncode == 0, (ref.stderr[-2000:], nat.stderr[-2000:])
    a, b = read_csv(str(tmp_path / "py" / "results.csv")), read_csv(str(tmp_path / "c" / "results.csv"))
    assert len(a) == len(b) == 501
    dq = _max_dq(a, b)
    dtau = max(float(np.max(np.abs(a[f"tau[{i}]"] - b[f"tau[{i}]"]))) for i in range(2, 5))
    print(f"default run, native vs pythonfmu pair: max |dq| = {dq:.3e} rad, max |dtau| = {dtau:.3e} N m")
    assert dq <= ATOL_RAD
    # the controller's other outputs follow (V, e, xi, the reference): the same law on the same state
    for c in a.dtype.names:
        if c.split("[")[0] in ("e", "xi", "V", "q_ref", "qd_ref"):
            np.testing.assert_allclose(b[c], a[c], rtol=0, atol=1e-8, err_msg=c)


def test_jacobi_run_with_the_delay_compensation_equals_the_pythonfmu_pair(fmus, tmp_path):
    """Under Jacobi the master sets input_delay = 1 (the torque one step late, the law on its one-step
    prediction): a native controller built with input_delay = 1 runs it like the pythonfmu one."""
    fmu = _build(tmp_path / "jacobi.fmu", "--param", "input_delay=1")
    cfg = _native_pair(ROOT / "orchestrator" / "default_system.toml", fmus, fmu, tmp_path / "native.toml")
    ref = _cli("-m", "orchestrator", "run", "--ordering", "jacobi", "--out", tmp_path / "py", "-q", "--no-plots",
               cwd=tmp_path)
    nat = _cli("-m", "orchestrator", "run", cfg, "--ordering", "jacobi", "--out", tmp_path / "c", "-q", "--no-plots",
               cwd=tmp_path)
    assert ref.returncode == 0 and nat.returncode == 0, (ref.stderr[-2000:], nat.stderr[-2000:])
    dq = _max_dq(read_csv(str(tmp_path / "py" / "results.csv")), read_csv(str(tmp_path / "c" / "results.csv")))
    print(f"default run under Jacobi, native vs pythonfmu pair: max |dq| = {dq:.3e} rad")
    assert dq <= ATOL_RAD


@pytest.mark.slow
def test_a_20_step_walk_equals_the_pythonfmu_pair(fmus, tmp_path):
    """`ga-walker walk --steps 20` of the robust walker (law 3, its gait set chosen at each strike): the native
    pair against the pythonfmu pair, 20 strikes each, q to 1e-9 rad at every communication point."""
    src = _walk_toml()
    cfg = _native_pair(src, fmus, fmus["walk"], tmp_path / "native.toml")
    args = ("--steps", "20", "-q", "--no-plots", "--no-gif")
    ref = _cli("-m", "orchestrator", "walk", src, "--out", tmp_path / "py", *args, cwd=tmp_path)
    nat = _cli("-m", "orchestrator", "walk", cfg, "--out", tmp_path / "c", *args, cwd=tmp_path)
    assert ref.returncode == 0 and nat.returncode == 0, (ref.stderr[-2000:], nat.stderr[-2000:])
    a, b = read_csv(str(tmp_path / "py" / "results.csv")), read_csv(str(tmp_path / "c" / "results.csv"))
    assert a["steps"][-1] == b["steps"][-1] == 20 and len(a) == len(b)
    dq = _max_dq(a, b)
    print(f"20-step walk, native vs pythonfmu pair: max |dq| = {dq:.3e} rad over {len(a)} points")
    assert dq <= ATOL_RAD
    for c in a.dtype.names:          # the law's other outputs and the gait's reference at the measured phase
        if c.split("[")[0] in ("e", "xi", "V", "q_ref", "qd_ref", "saturated"):
            np.testing.assert_allclose(b[c], a[c], rtol=0, atol=1e-8, err_msg=c)


def test_state_save_restore_and_serialization_replay_a_walk(fmus, tmp_path):
    """fmi2GetFMUstate at 1.5 s of the native pair's walk (past the first heel strikes, inside a step with its
    speed control and correction set), run on, restore (also from a serialized copy into a new instance): the
    same torques bit for bit."""
    res = run_script(COMMON_PRELUDE, f"""
        import tomllib
        cfg = tomllib.loads(open({str(_walk_toml())!r}).read())
        cp = cfg["components"]["controller"]["parameters"]
        pp = cfg["components"]["plant"]["parameters"]
        c = Inst({str(fmus["walk"])!r}, "c", params=cp)
        qr = c.get(c.names("q_ref", "qd_ref"))
        start = {{f"q_start[{{i}}]": qr[i - 1] for i in range(1, 5)}}
        start.update({{f"qd_start[{{i}}]": qr[i + 3] for i in range(1, 5)}})
        p = Inst({str(fmus["plant"])!r}, "p", params=dict(pp, **start))
        def step():
            x = p.get(p.names("q", "qd", "t_impact"))
            c.set(dict(zip(c.names("q", "qd", "t_impact"), x)))
            c.fmu.setInteger([c.vr["steps"]], p.fmu.getInteger([p.vr["steps"]]))
            tau = c.get(c.names("tau"))
            p.set(dict(zip(p.names("tau"), tau)))
            p.do_step(1e-3)
            c.do_step(1e-3)
            return tau
        for k in range(1500):
            step()
        strikes = p.fmu.getInteger([p.vr["steps"]])[0]
        sp, sc, t0 = p.fmu.getFMUstate(), c.fmu.getFMUstate(), c.t
        blob = c.fmu.serializeFMUstate(sc)
        first = [step() for k in range(400)]
        p.fmu.setFMUstate(sp); c.fmu.setFMUstate(sc); p.t = c.t = t0
        again = [step() for k in range(400)]
        c2 = Inst({str(fmus["walk"])!r}, "c2", params=cp)
        c2.fmu.setFMUstate(c2.fmu.deSerializeFMUstate(blob)); c2.t = t0
        p.fmu.setFMUstate(sp); p.t = t0
        c = c2
        third = [step() for k in range(400)]
        done({{"strikes": strikes, "same": first == again, "same_serialized": first == third,
               "end": p.fmu.getInteger([p.vr["steps"]])[0]}})
    """, tmp_path, 300)
    assert res["strikes"] >= 2 and res["end"] > res["strikes"]
    assert res["same"] and res["same_serialized"]


@pytest.mark.slow
@pytest.mark.parametrize("n, law", [(2, 3), (6, 1), (3, 1), (4, "sloped")])
def test_other_chains_give_the_pythonfmu_controllers_outputs(n, law, tmp_path):
    """N = 2 (no constraint joint; the compass walker's designed gait, law 3), 3 and 6 (law 1), and law 1 on the
    4-link walking design's constraints with end slopes (given by --param): the native controller and the pythonfmu
    controller built with the same parameters, fed the same inputs (the start reference, wobbled) for longer than a
    step (the posture hold of law 1), give the same outputs at every point to 1e-9."""
    from controller_fmu.build import build_controller_fmu
    args, params = [], {}
    if law == "sloped":
        from controller_fmu.scenarios import walking_parameters
        params = dict(walking_parameters(), law=1)
        assert params["slope_start[4]"] != 0
        args = [a for k, v in params.items() for a in ("--param", f"{k}={v!r}")]
        law = 1
    if law == 3:
        from orchestrator.cli import designed_gait_config
        src = Path(designed_gait_config(n, quiet=True).source)
        args = ["--config", src]
        import tomllib
        params = tomllib.loads(src.read_text())["components"]["controller"]["parameters"]
    nat = tmp_path / "native.fmu"
    p = _cli("-m", "controller_fmu", "build", "--native", "--links", n, "--output", nat, *args)
    assert p.returncode == 0, p.stderr
    py = build_controller_fmu(n, tmp_path / "python.fmu", **params)
    res = run_script(COMMON_PRELUDE, f"""
        n, out = {n}, []
        for path in ({str(nat)!r}, {str(py)!r}):
            c = Inst(path, "c", params={params!r})
            outs = [k for k, v in c.vr.items() if c.types[k] == "Real" and k.split("[")[0] in
                    ("tau", "e", "xi", "V", "q_ref", "qd_ref")]
            rows = []
            for k in range(800):
                ref = c.get(c.names("q_ref", "qd_ref")) if {law} == 1 or k == 0 else ref
                c.set(dict(zip(c.names("q", "qd"), [v + 0.003 * math.sin(0.02 * k + i) for i, v in enumerate(ref)])))
                rows.append(c.get(outs))
                c.do_step(1e-3)
            out.append(rows)
        done(out)
    """, tmp_path, 600)
    a, b = np.array(res[0]), np.array(res[1])
    print(f"N = {n}, law {law}: max |native - pythonfmu| over 800 points = {np.max(np.abs(a - b)):.3e}")
    assert a.shape == b.shape and np.max(np.abs(a - b)) <= 1e-9 * max(1.0, np.max(np.abs(b)))


# ------------------------------------------------------------------------------------------ fixed parameters

def test_a_changed_design_parameter_is_refused_with_the_build_command(fmus, tmp_path):
    res = run_script(COMMON_PRELUDE, f"""
        out = {{}}
        c = Inst({str(fmus["walk"])!r}, "c", start=False)
        f = c.fmu
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        T = f.getReal([c.vr["T"]])[0]
        law = f.getInteger([c.vr["law"]])[0]
        f.setReal([c.vr["T"]], [T])                 # the built value: accepted
        f.setInteger([c.vr["law"]], [law])
        for name, call, value in (("T", f.setReal, T + 0.01), ("law", f.setInteger, 1),
                                  ("measurement", f.setInteger, 1)):
            try:
                call([c.vr[name]], [value])
                out[name] = "accepted"
            except FMICallException as exc:
                out[name] = str(exc)
        f.exitInitializationMode()
        try:
            f.setReal([c.vr["T"]], [T])
            out["after"] = "accepted"
        except FMICallException as exc:
            out["after"] = str(exc)
        out["msgs"] = [m[2] for m in c.msgs]
        out["built"] = [T, law]
        done(out)
    """, tmp_path, 300)
    T, law = res["built"]
    assert law == 3
    for name in ("T", "law", "measurement", "after"):
        assert res[name].endswith("failed with status 3 (error)."), (name, res[name])   # fmi2Error
    msgs = res["msgs"]
    assert any(m.startswith(f"parameter T = {T + 0.01!r} is refused: this native controller FMU was built "
                            f"with T = {T!r}") and "python -m controller_fmu build --native --links 4 --param "
               f"T={T + 0.01!r}" in m and "--config" in m for m in msgs), msgs
    assert any(m.startswith("parameter law = 1 is refused") for m in msgs), msgs
    assert any(m.startswith("parameter measurement = 1 is refused") and "no observer" in m for m in msgs), msgs
    assert "parameter T is fixed: it cannot be set after initialization" in msgs


def test_the_orchestrator_refuses_a_changed_parameter_by_name(fmus, tmp_path):
    """A configuration that sets a design parameter to another value than the build's fails at initialization,
    the FMU's message naming the parameter and the build command."""
    cfg = _native_pair(ROOT / "orchestrator" / "default_system.toml", fmus, fmus["default"], tmp_path / "n.toml")
    p = _cli("-m", "orchestrator", "run", cfg, "--set", "controller.kp=1000", "--out", tmp_path / "r", "-q",
             "--no-plots", cwd=tmp_path)
    assert p.returncode != 0
    assert "parameter kp = 1000.0 is refused" in p.stderr and "python -m controller_fmu build --native" in p.stderr, \
        p.stderr[-3000:]


# ------------------------------------------------------------------------------------------ bad build options

@pytest.mark.parametrize("args, code, text", [
    (["--param", "law=0"], 1, "parameter law = 0 is not in the native controller build"),
    (["--param", "law=2"], 1, "parameter law = 2 is not in the native controller build"),
    (["--param", "bogus=1"], 2, "'bogus' is not a controller parameter"),
    (["--param", "law=x"], 2, "law is an Integer, got 'x'"),
    (["--param", "kp"], 2, "expected NAME=VALUE"),
    (["--param", "kp=-1"], 1, "parameter kp = -1.0 1/s2 must be > 0"),
    (["--config", "missing.toml"], 2, "--config missing.toml"),
])
def test_bad_build_options_are_refused_by_name(args, code, text, tmp_path):
    p = _cli("-m", "controller_fmu", "build", "--native", "--links", "4", "--output", tmp_path / "x.fmu", *args,
             cwd=tmp_path)
    assert p.returncode == code, (p.returncode, p.stderr)
    assert text in p.stderr, p.stderr
    assert not (tmp_path / "x.fmu").exists()


def test_ga_walker_build_native_builds_both(tmp_path):
    p = _cli("-m", "orchestrator", "build", "--native", "--links", "3", "--out", tmp_path, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["built", str(tmp_path / "plant_native_3links.fmu"), "built",
                                str(tmp_path / "controller_native_3links.fmu")]
    md = read_model_description(str(tmp_path / "controller_native_3links.fmu"))
    assert md.coSimulation.modelIdentifier == "ControllerNative" and md.modelName == "ga_walker_controller_3link"


# ------------------------------------------------------------------------------------------ other tools

def _tool(rel: str, exe: str):
    root = os.environ.get("FMI_TOOLS")
    if root and os.access(Path(root) / "install" / rel, os.X_OK):
        return str(Path(root) / "install" / rel)
    return shutil.which(exe)


OMSIMULATOR = _tool("oms/bin/OMSimulator", "OMSimulator")
FMUCHECK = _tool("fmuchk/fmuCheck.linux64", "fmuCheck.linux64")
FMUSIM = _tool("fmusim/fmusim", "fmusim")
_NOT_FOUND = "not found: set FMI_TOOLS to the folder it was built into or put it on PATH (docs/fmi_other_tools.md)"
#: the environment a native host gets: none of the Python ones (no LD_PRELOAD, PYTHONHOME, PYTHONPATH)
BARE_ENV = {"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/tmp")}


@pytest.mark.skipif(FMUCHECK is None, reason="fmuCheck " + _NOT_FOUND)
def test_fmucheck_passes_the_native_controller_with_no_environment(fmus, tmp_path):
    for kind in ("default", "walk"):
        p = subprocess.run([FMUCHECK, "-s", "0.5", "-h", "1e-3", "-o", str(tmp_path / f"{kind}.csv"), str(fmus[kind])],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path, env=BARE_ENV)
        log = p.stdout + p.stderr
        assert p.returncode == 0, log[-3000:]
        assert re.search(r"Checker reported:\s*0 Warning\(s\)\s*0 Error\(s\)", log), log[-3000:]
        assert "Simulation finished successfully at time 0.5" in log, log[-3000:]


@pytest.mark.skipif(FMUSIM is None, reason="fmusim " + _NOT_FOUND)
def test_fmusim_runs_the_native_controller_with_no_environment(fmus, tmp_path):
    """fmusim (Reference FMUs) started with PATH alone on the default and the walk's build, 20 runs of 0.1 s at
    1 ms each: every run exits 0 with only [OK] messages and the same results, the outputs at fmusim's points are
    fmpy's run of the same FMU to 1e-12 (relative to max(1, |x|)), and at t = 0 the inputs' start values are the
    reference (q_ref = q's start; law 1: e = 0). A refused parameter exits nonzero with the FMU's error in the log."""
    for kind in ("default", "walk"):
        work = tmp_path / kind
        work.mkdir()
        res, log = fmusim_runs(FMUSIM, fmus[kind], work, runs=20)
        assert "controller FMU n = 4, native build" in log[0], log
        start = {v.name: float(v.start) for v in read_model_description(str(fmus[kind])).modelVariables
                 if v.causality == "input" and v.name.startswith("q[")}
        assert max(abs(res[f"q_ref[{i}]"][0] - start[f"q[{i}]"]) for i in range(1, 5)) <= 1e-9
        if kind == "default":      # law 1: e = xi - xi_r(t); law 3's e[4] is the path error's rate at the phase
            assert max(abs(res[f"e[{i}]"][0]) for i in range(1, 5)) <= 1e-9
        ref = read_csv(str(run_fmpy(fmus[kind], work)))
        d = max(float(np.max(np.abs(res[n] - ref[n]) / np.maximum(1.0, np.abs(ref[n])))) for n in ref.dtype.names)
        print(f"fmusim, native controller ({kind}): 20 of 20 runs exit 0, only [OK] in the log; "
              f"vs fmpy: max |d|/max(1, |x|) = {d:.1e}")
        assert d <= 1e-12
    code, out, log, _ = run_fmusim(FMUSIM, fmus["default"], tmp_path, "--start-value", "m[1]", "-1", tag="refused")
    assert code != 0 and any(line.startswith("[Error] parameter m[1] = -1.0 is refused") for line in log), \
        (code, out, log)


def _read_oms_mat(path):
    from scipy.io import loadmat
    m = loadmat(str(path), chars_as_strings=False)
    names = ["".join(c).rstrip("\x00 ") for c in m["name"].T]
    info = m["dataInfo"]
    out = {}
    for j, name in enumerate(names):
        k, idx = int(info[0, j]), int(info[1, j])
        row = m[f"data_{k or 2}"][abs(idx) - 1]
        out[name] = -row if idx < 0 else row
    return out


@pytest.mark.skipif(OMSIMULATOR is None, reason="OMSimulator " + _NOT_FOUND)
def test_omsimulator_runs_the_native_pairs_ssp_with_no_environment(fmus, tmp_path):
    """The SSP of the native pair (`ga-walker export-ssp`, the default step) in OMSimulator's fixed-step master,
    started with no Python environment: q equal to our master's run with the pythonfmu pair to 1e-9 rad."""
    cfg = _native_pair(ROOT / "orchestrator" / "default_system.toml", fmus, fmus["default"], tmp_path / "n.toml")
    ssp = tmp_path / "native.ssp"
    for args in (["export-ssp", cfg, "--output", ssp], ["run", "--out", tmp_path / "ours", "--no-plots", "-q"]):
        p = _cli("-m", "orchestrator", *args, cwd=tmp_path)
        assert p.returncode == 0, p.stderr[-3000:]
    work = tmp_path / "oms"
    work.mkdir()
    p = subprocess.run([OMSIMULATOR, "--stopTime=0.5", str(ssp)], capture_output=True, text=True, timeout=600,
                       cwd=work, env=BARE_ENV)
    log = p.stdout + p.stderr
    assert p.returncode == 0, log[-3000:]
    assert not re.search(r"^(error|warning):", log, re.M), log[-3000:]
    res = _read_oms_mat(work / "ga_walker_system_res.mat")
    ours = read_csv(str(tmp_path / "ours" / "results.csv"))
    t = res["time"]
    rows = np.array([np.nonzero(np.abs(t - tk) <= 1e-12)[0][-1] for tk in ours["time"]])
    pre = "ga_walker_system.ga_walker_system."
    dq = max(float(np.max(np.abs(res[f"{pre}plant.q[{i}]"][rows] - ours[f"q[{i}]"]))) for i in range(1, 5))
    print(f"OMSimulator (native pair) vs ours (pythonfmu pair): max |dq| = {dq:.3e} rad")
    assert dq <= ATOL_RAD


try:
    import libcosimpy  # noqa: F401
    HAVE_LIBCOSIM = True
except ImportError:  # pragma: no cover
    HAVE_LIBCOSIM = False


@pytest.mark.skipif(not HAVE_LIBCOSIM, reason="libcosimpy not installed")
def test_libcosim_runs_the_native_pairs_ssp(fmus, tmp_path):
    """libcosim is a Jacobi master: the native controller built with input_delay = 1, the SSP exported for Jacobi,
    run by libcosim (a process with no Python environment variables): q equal to our master's Jacobi run of the
    pythonfmu pair to 1e-9 rad."""
    fmu = _build(tmp_path / "jacobi.fmu", "--param", "input_delay=1")
    cfg = _native_pair(ROOT / "orchestrator" / "default_system.toml", fmus, fmu, tmp_path / "n.toml")
    ssp = tmp_path / "native.ssp"
    for args in (["export-ssp", cfg, "--ordering", "jacobi", "--output", ssp],
                 ["run", "--ordering", "jacobi", "--out", tmp_path / "ours", "--no-plots", "-q"]):
        p = _cli("-m", "orchestrator", *args, cwd=tmp_path)
        assert p.returncode == 0, p.stderr[-3000:]
    env = dict(BARE_ENV, PATH=os.environ["PATH"])
    p = _cli("-m", "orchestrator.libcosim_run", ssp, "--out", tmp_path / "cosim", "--no-plots", "-q", cwd=tmp_path,
             env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    a, b = read_csv(str(tmp_path / "ours" / "results.csv")), read_csv(str(tmp_path / "cosim" / "results.csv"))
    dq = _max_dq(a, b)
    print(f"libcosim (native pair) vs ours (pythonfmu pair), Jacobi: max |dq| = {dq:.3e} rad")
    assert dq <= ATOL_RAD


@pytest.mark.slow
@pytest.mark.skipif(OMSIMULATOR is None or not HAVE_LIBCOSIM, reason="OMSimulator or libcosimpy missing")
def test_omsimulator_and_libcosim_walk_the_native_pairs_ssp(fmus, tmp_path):
    """The 20-step walk's SSP of the native pair: OMSimulator (Gauss-Seidel, no environment) and libcosim (Jacobi,
    the controller built with input_delay = 1) walk the 20 strikes in the time our master takes, q equal to our
    master's run of the same FMUs to 1e-9 rad (ours equal the pythonfmu pair's: test_a_20_step_walk_...)."""
    src = _walk_toml()
    jac = _build(tmp_path / "walk_jacobi.fmu", "--config", src, "--param", "input_delay=1")
    out = {}
    for tag, ctrl, order in (("gs", fmus["walk"], "gauss-seidel"), ("jacobi", jac, "jacobi")):
        cfg = _native_pair(src, fmus, ctrl, tmp_path / f"{tag}.toml")
        ssp = tmp_path / f"{tag}.ssp"
        for args in (["export-ssp", cfg, "--ordering", order, "--output", ssp],
                     ["walk", cfg, "--ordering", order, "--steps", "20", "--out", tmp_path / f"ours_{tag}", "-q",
                      "--no-plots", "--no-gif"]):
            p = _cli("-m", "orchestrator", *args, cwd=tmp_path)
            assert p.returncode == 0, p.stderr[-3000:]
        out[tag] = (ssp, read_csv(str(tmp_path / f"ours_{tag}" / "results.csv")))
    ssp, ours = out["gs"]
    stop = float(ours["time"][-1])
    work = tmp_path / "oms"
    work.mkdir()
    p = subprocess.run([OMSIMULATOR, f"--stopTime={stop!r}", str(ssp)], capture_output=True, text=True, timeout=900,
                       cwd=work, env=BARE_ENV)
    log = p.stdout + p.stderr
    assert p.returncode == 0 and not re.search(r"^(error|warning):", log, re.M), log[-3000:]
    res = _read_oms_mat(work / "ga_walker_system_res.mat")
    pre = "ga_walker_system.ga_walker_system."
    t = res["time"]
    rows = np.array([np.nonzero(np.abs(t - tk) <= 1e-9)[0][-1] for tk in ours["time"]])
    assert res[f"{pre}plant.steps"][-1] == 20
    dq = max(float(np.max(np.abs(res[f"{pre}plant.q[{i}]"][rows] - ours[f"q[{i}]"]))) for i in range(1, 5))
    ssp, ours = out["jacobi"]
    p = _cli("-m", "orchestrator.libcosim_run", ssp, "--out", tmp_path / "cosim", "--no-plots", "-q", "--stop",
             repr(float(ours["time"][-1])), cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    cos = read_csv(str(tmp_path / "cosim" / "results.csv"))
    k = min(len(cos), len(ours))
    assert cos["steps"][-1] == ours["steps"][-1] == 20 and abs(len(cos) - len(ours)) <= 1
    dj = max(float(np.max(np.abs(cos[f"q[{i}]"][:k] - ours[f"q[{i}]"][:k]))) for i in range(1, 5))
    print(f"20-step walk of the native pair: OMSimulator vs ours {dq:.3e} rad, libcosim vs ours (Jacobi) {dj:.3e} rad")
    assert dq <= ATOL_RAD and dj <= ATOL_RAD
