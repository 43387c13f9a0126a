"""Plant -> sensor -> controller -> plant (issue 27): the standard wiring with a sensor, the one-step target on
measured angles alone, the sensed walk, and libcosim and OMSimulator running the exported three-FMU system like our
master (and fmuCheck on the sensor FMU).

OMSimulator and fmuCheck are native executables built from source (docs/fmi_other_tools.md); they are found under
``$FMI_TOOLS/install/oms/bin/OMSimulator`` and ``$FMI_TOOLS/install/fmuchk/fmuCheck.linux64`` or on PATH, and
their tests are skipped (saying so) without them.

The FMUs run in this process through the orchestrator (which imports no project package; the FMUs' code is
bundled under unique names) or in subprocesses (the CLI, libcosim).
"""
from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from orchestrator import load_config, simulate
from orchestrator.check import resolve_system
from orchestrator.config import default_config

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
#: the issue's sensor: 4096-count encoders (the default), 1e-4 rad of noise, one sample late, no rates
SENSOR = """
[components.sensor]
builtin = "sensor"
links = 4
[components.sensor.parameters]
delay = 1
seed = 1
"noise_std[1]" = 1e-4
"noise_std[2]" = 1e-4
"noise_std[3]" = 1e-4
"noise_std[4]" = 1e-4
"""


def _step_toml(tmp_path, sensed: bool, name: str) -> Path:
    """The default scenario's step with twice its perturbation, with or without the sensor."""
    text = (ROOT / "orchestrator" / "default_system.toml").read_text()
    text = re.sub(r'("q\[\d\]" = )(-?)0\.005', r"\g<1>\g<2>0.01", text)
    assert text.count("0.01") == 4
    if sensed:
        text = text.replace("[initialization]", SENSOR + "\n[initialization]")
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def _figures(r):
    s = r.summary()
    tau = max(float(np.max(np.abs(r[f"tau[{i}]"]))) for i in range(2, 5))
    return s["max_abs_q_err_final"], tau, s["min_grf_y"], s["max_friction_ratio"]


def test_the_default_system_is_unchanged_and_warns_of_no_measured_input():
    rs = resolve_system(default_config())
    assert not [w for w in rs.warnings if "q_meas" in w], rs.warnings
    given = {var.name for var, _ in rs.parameters["controller"]}
    assert "measurement" not in given and "meas_delay" not in given      # measurement = 0, its default
    assert not any(c.target_var.name.startswith("q_meas") for c in rs.connections)


def test_standard_wiring_through_a_sensor(tmp_path):
    for ordering, delay in (("gauss-seidel", 1), ("jacobi", 2)):
        cfg = load_config(_step_toml(tmp_path, True, "sensed"))
        cfg.simulation.ordering = ordering
        rs = resolve_system(cfg)
        pairs = {(c.source, c.source_var.name, c.target, c.target_var.name) for c in rs.connections}
        for i in range(1, 5):
            assert ("plant", f"q[{i}]", "sensor", f"q[{i}]") in pairs
            assert ("sensor", f"q_meas[{i}]", "controller", f"q_meas[{i}]") in pairs
            assert not any(t == "controller" and v in (f"q[{i}]", f"qd[{i}]") for _, _, t, v in pairs)
        assert ("plant", "tau[2]", "controller", "tau[2]") not in pairs
        assert ("controller", "tau[2]", "plant", "tau[2]") in pairs
        ctrl = {var.name: value for var, value in rs.parameters["controller"]}
        assert ctrl["measurement"] == 1 and ctrl["meas_delay"] == delay      # Jacobi: one step more
        assert not [w for w in rs.warnings if "not connected" in w and "F_ext" not in w], rs.warnings


def test_one_step_on_measured_angles_meets_the_targets(tmp_path):
    """2x the default perturbation, 4096 counts, 1e-4 rad noise, a one-sample delay, no rates: the error at T
    within 2x the exact-state run's, torque <= 100 N m, the ground force inside the cone (measured: 3.24e-3 rad
    against 3.31e-3 exact, 52.8 N m against 47.2, min grf_y 40.7 N, friction ratio 0.555)."""
    exact = simulate(_step_toml(tmp_path, False, "exact"), plots=False, gif=False)
    sensed = simulate(_step_toml(tmp_path, True, "sensed"), plots=False, gif=False)
    assert exact.status == 0 and sensed.status == 0, sensed.message
    e_exact, tau_exact, _, _ = _figures(exact)
    e, tau, grf, ratio = _figures(sensed)
    print(f"exact: {e_exact:.3e} rad, {tau_exact:.1f} N m; sensed: {e:.3e} rad, {tau:.1f} N m, "
          f"min grf_y {grf:.1f} N, friction ratio {ratio:.3f}")
    assert e <= 2 * e_exact and tau <= 100.0
    assert grf > 0 and ratio <= 0.8
    # the controller saw quantized, noisy, late angles (not the plant's)
    dq = np.abs(sensed["q_meas[3]"][1:] - sensed["q[3]"][:-1])
    assert 0 < dq.max() < np.pi / 4096 + 5e-4


@pytest.mark.slow
def test_the_sensed_walk_example_walks_20_steps(tmp_path):
    """examples/sensed_walk.toml: the shipped 4-link gait on 4096 counts, 1e-4 rad, one sample late, no rates
    (measured: 20 strikes, 0.800 m/s from step 5 on, peak 35.5 N m; about 90 s on the 2-core machine)."""
    p = subprocess.run([PY, "-m", "orchestrator", "walk", str(ROOT / "examples" / "sensed_walk.toml"), "--steps",
                        "20", "--out", str(tmp_path / "walk"), "--no-plots", "-q"],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    import json
    s = json.loads((tmp_path / "walk" / "summary.json").read_text())["summary"]
    assert s["steps"] == 20 and s["scuffs"] == 0
    assert abs(s["steady_speed"] - 0.8) < 0.02 and s["peak_torque"] <= 60.0


try:
    import libcosimpy  # noqa: F401
    HAVE_LIBCOSIM = True
except ImportError:  # pragma: no cover
    HAVE_LIBCOSIM = False


@pytest.mark.skipif(not HAVE_LIBCOSIM, reason="libcosimpy not installed")
def test_libcosim_runs_the_three_fmu_ssp_like_our_master(tmp_path):
    toml = _step_toml(tmp_path, True, "sensed")
    ssp = tmp_path / "sensed.ssp"
    runs = [["export-ssp", str(toml), "--ordering", "jacobi", "--output", str(ssp)],
            ["run", str(toml), "--ordering", "jacobi", "--out", str(tmp_path / "ours"), "--no-plots", "-q"]]
    for args in runs:
        p = subprocess.run([PY, "-m", "orchestrator", *args], capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-3000:]
    p = subprocess.run([PY, "-m", "orchestrator.libcosim_run", str(ssp), "--out", str(tmp_path / "cosim"),
                        "--no-plots", "-q"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    with zipfile.ZipFile(ssp) as zf:
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
        assert "resources/sensor.fmu" in zf.namelist()
    names = {c.get("name") for c in root.iter("{http://ssp-standard.org/SSP1/SystemStructureDescription}Component")}
    assert names == {"plant", "sensor", "controller"}
    from fmpy.util import read_csv
    a, b = read_csv(str(tmp_path / "ours" / "results.csv")), read_csv(str(tmp_path / "cosim" / "results.csv"))
    assert a.dtype.names == b.dtype.names and len(a) == len(b) == 501
    dq = max(float(np.max(np.abs(a[f"q[{i}]"] - b[f"q[{i}]"]))) for i in range(1, 5))
    dm = max(float(np.max(np.abs(a[f"q_meas[{i}]"] - b[f"q_meas[{i}]"]))) for i in range(1, 5))
    print(f"libcosim vs ours (three FMUs, Jacobi): max |dq| = {dq:.3e} rad, |dq_meas| = {dm:.3e} rad")
    assert dq <= 1e-9 and dm <= 1e-9


def _tool(rel: str, exe: str):
    """A native FMI tool: ``$FMI_TOOLS/install/<rel>`` if FMI_TOOLS is set and it exists, else ``exe`` on PATH."""
    root = os.environ.get("FMI_TOOLS")
    if root and os.access(Path(root) / "install" / rel, os.X_OK):
        return str(Path(root) / "install" / rel)
    return shutil.which(exe)


OMSIMULATOR = _tool("oms/bin/OMSimulator", "OMSimulator")
FMUCHECK = _tool("fmuchk/fmuCheck.linux64", "fmuCheck.linux64")
_NOT_FOUND = ("not found: set FMI_TOOLS to the folder it was built into ($FMI_TOOLS/install/{}) or put {} on PATH "
              "(the build: docs/fmi_other_tools.md)")


def _native_host_env():
    """The environment `ga-walker env` prints (the pythonfmu FMUs in a native host); skip if there is none."""
    from orchestrator.hostenv import HostEnvError, host_environment
    try:
        return dict(os.environ, **host_environment())
    except HostEnvError as exc:  # pragma: no cover
        pytest.skip(f"no environment for a native FMI host: {exc}")


def _read_oms_mat(path):
    """OMSimulator's result file (MATLAB v4, OpenModelica's layout): {variable name: values}, and the times."""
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


@pytest.mark.skipif(OMSIMULATOR is None, reason="OMSimulator " + _NOT_FOUND.format("oms/bin/OMSimulator", "OMSimulator"))
def test_omsimulator_runs_the_three_fmu_ssp_like_our_master(tmp_path):
    """OMSimulator's fixed-step master ("oms-ma") on the exported archive, unmodified (Gauss-Seidel, the
    controller's meas_delay = the sensor's delay): q[1..4] equal to our master's run at every communication point
    to 1e-9 rad, the measured angles identical (measured: 2.4e-13 rad, q_meas 0; 6-8 s for the run, as ours)."""
    env = _native_host_env()
    toml = _step_toml(tmp_path, True, "sensed")
    ssp = tmp_path / "sensed.ssp"
    for args in (["export-ssp", str(toml), "--output", str(ssp)],
                 ["run", str(toml), "--out", str(tmp_path / "ours"), "--no-plots", "-q"]):
        p = subprocess.run([PY, "-m", "orchestrator", *args], capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-3000:]
    work = tmp_path / "oms"
    work.mkdir()
    # OMSimulator's command line overrides the archive's stop time (default 1 s): give it
    p = subprocess.run([OMSIMULATOR, "--stopTime=0.5", str(ssp)], capture_output=True, text=True, timeout=600,
                       cwd=work, env=env)
    log = p.stdout + p.stderr
    assert p.returncode == 0, log[-3000:]
    assert not re.search(r"^(error|warning):", log, re.M), log[-3000:]
    res = _read_oms_mat(work / "ga_walker_system_res.mat")
    from fmpy.util import read_csv
    ours = read_csv(str(tmp_path / "ours" / "results.csv"))
    assert len(ours) == 501
    t = res["time"]
    # OMSimulator records every inner point twice (before and after the step's exchange): take the last row of
    # each communication point, where the exchange is done
    rows = np.array([np.nonzero(np.abs(t - tk) <= 1e-12)[0][-1] for tk in ours["time"]])
    pre = "ga_walker_system.ga_walker_system."
    dq = max(float(np.max(np.abs(res[f"{pre}plant.q[{i}]"][rows] - ours[f"q[{i}]"]))) for i in range(1, 5))
    dm = max(float(np.max(np.abs(res[f"{pre}sensor.q_meas[{i}]"][rows] - ours[f"q_meas[{i}]"]))) for i in range(1, 5))
    print(f"OMSimulator vs ours (three FMUs, Gauss-Seidel): max |dq| = {dq:.3e} rad, |dq_meas| = {dm:.3e} rad")
    assert dq <= 1e-9 and dm <= 1e-9


@pytest.mark.skipif(FMUCHECK is None, reason="fmuCheck " + _NOT_FOUND.format("fmuchk/fmuCheck.linux64", "fmuCheck.linux64"))
def test_fmucheck_passes_the_sensor_fmu(tmp_path):
    """The FMU Compliance Checker over 0.5 s at 1 ms: no warning, no error, exit status 0."""
    from orchestrator.builtin import builtin_fmu
    env = _native_host_env()
    p = subprocess.run([FMUCHECK, "-s", "0.5", "-h", "1e-3", "-o", str(tmp_path / "sensor.csv"),
                        str(builtin_fmu("sensor", 4))], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                       env=env)
    log = p.stdout + p.stderr
    assert p.returncode == 0, log[-3000:]
    assert re.search(r"Checker reported:\s*0 Warning\(s\)\s*0 Error\(s\)", log), log[-3000:]
    assert "Simulation finished successfully at time 0.5" in log, log[-3000:]


def test_a_bad_sensor_parameter_is_refused_with_its_name(tmp_path):
    r = simulate(_step_toml(tmp_path, True, "sensed"), parameters={"sensor.delay": -1}, plots=False, gif=False)
    assert r.status == -1
    assert "parameter delay = -1 must be in 0..1000" in r.message and "meas_delay" not in r.message, r.message


def test_a_sensor_for_another_n_is_refused_before_anything_runs(tmp_path):
    from orchestrator import ConfigError
    toml = _step_toml(tmp_path, True, "sensed")
    toml.write_text(toml.read_text().replace('builtin = "sensor"\nlinks = 4', 'builtin = "sensor"\nlinks = 3'))
    with pytest.raises(ConfigError) as exc:
        resolve_system(load_config(toml))
    assert "plant and sensor have a different number of links: plant has N = 4, sensor has N = 3" in str(exc.value)


def test_the_observer_state_is_saved_and_restored_with_the_controller_fmu(tmp_path):
    """fmi2GetFMUstate / fmi2SetFMUstate with measurement = 1 replay the same torques (the observer's estimate,
    its queue of applied torques and its strikes are part of the state); through fmpy in a clean subprocess."""
    from fmu_driver import COMMON_PRELUDE, run_script
    from orchestrator.builtin import builtin_fmu
    path = builtin_fmu("controller", 4)
    body = f'''
    import math
    c = Inst({str(path)!r}, "ctrl", params={{"measurement": 1, "meas_delay": 1}})
    qm = [f"q_meas[{{i}}]" for i in range(1, 5)]
    taus = [c.vr[f"tau[{{i}}]"] for i in range(2, 5)]
    q0 = [c.fmu.getReal([c.vr[f"q_ref[{{i}}]"]])[0] for i in range(1, 5)]
    def meas(k):
        return {{n: q0[i] + 1e-3 * math.sin(0.3 * k + i) for i, n in enumerate(qm)}}
    out, saved, again = [], None, []
    for k in range(30):
        if k == 15:
            saved = c.fmu.getFMUstate()
        c.set(meas(k))
        out.append(list(c.fmu.getReal(taus)))
        c.do_step(1e-3)
    c.fmu.setFMUstate(saved)
    c.t = 15e-3
    for k in range(15, 30):
        c.set(meas(k))
        again.append(list(c.fmu.getReal(taus)))
        c.do_step(1e-3)
    done({{"out": out[15:], "again": again, "first": out[0]}})
    '''
    r = run_script(COMMON_PRELUDE, body, tmp_path, timeout=120)
    assert r["again"] == r["out"]
    assert all(math.isfinite(v) for v in r["first"])
