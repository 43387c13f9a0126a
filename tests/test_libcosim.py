"""libcosim (Open Simulation Platform, via libcosimpy) runs our FMUs like our own master.

libcosim's fixed-step algorithm is Jacobi: every FMU has its inputs set, steps and has its
outputs read, then all connections are transferred; so the controller's torque reaches the
plant one step late, tau_k = tau(t_k, q(t_k-1)) -- our ``ordering = "jacobi"``. Its
initialization propagates the start values through the connections and ends with
exitInitializationMode, so the first step uses tau(t0, q(t0)), like our k = 0 exchange.
libcosim does not know our initialization sequence; the exported .ssp carries the plant start
computed by it (q_ref(t0) + perturbation).

Everything runs in subprocesses (CLI and ``python -m orchestrator.libcosim_run``) that never
import the project's FMU packages. Tolerance 1e-9 rad (the issue's): the two masters differ
only in how time is represented -- libcosim counts integer nanoseconds and passes
h = t_k+1 - t_k computed in doubles (e.g. 0.0010000000000000009 s), we pass h = 1e-3 and
t_k = k*h -- which moves results by ~1e-14 rad on a well-behaved trajectory.

With the default law (the sampled-data LQR, exported for Jacobi: input_delay = 1) libcosim runs the
default system at h = 1 ms and tracks; the paper's Theorem 3 law without the delay compensation
diverges there at t = 0.388 s in both masters (test_bad_input.py, B38).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from orchestrator.builtin import builder_available

PY = sys.executable
ROOT = Path(__file__).resolve().parents[1]

pytestmark = [
    pytest.mark.skipif(not (builder_available("plant") and builder_available("controller")),
                       reason="the builtin FMU builders do not exist yet"),
]
try:  # libcosimpy is a test dependency here; skip cleanly where it is missing
    import libcosimpy  # noqa: F401
    HAVE_LIBCOSIM = True
except ImportError:  # pragma: no cover
    HAVE_LIBCOSIM = False
needs_libcosim = pytest.mark.skipif(not HAVE_LIBCOSIM, reason="libcosimpy not installed")

PERT = {1: 0.005, 2: 0.005, 3: -0.005, 4: 0.005}  # the default scenario's perturbation


def run(args, timeout=900):
    proc = subprocess.run([PY, *map(str, args)], capture_output=True, text=True, timeout=timeout)
    return proc


def read_csv(path):
    from fmpy.util import read_csv as _read
    return _read(str(path))


def q_matrix(r, n=4, base="q"):
    return np.array([r[f"{base}[{i}]"] for i in range(1, n + 1)]).T


@pytest.fixture(scope="module")
def h1ms(tmp_path_factory):
    """The default scenario (h = 1 ms): export for Jacobi (the controller's input_delay = 1), our Jacobi
    run, libcosim's run of the .ssp."""
    d = tmp_path_factory.mktemp("h1ms")
    ssp = d / "default.ssp"
    p = run(["-m", "orchestrator", "export-ssp", "--ordering", "jacobi", "--output", ssp])
    assert p.returncode == 0, p.stderr
    ours = run(["-m", "orchestrator", "run", "--ordering", "jacobi", "--out", d / "ours", "--no-plots", "-q"])
    cosim = run(["-m", "orchestrator.libcosim_run", ssp, "--out", d / "cosim", "--no-plots", "-q"])
    return d, ssp, ours, cosim


@needs_libcosim
def test_default_scenario_h1ms_libcosim_equals_our_jacobi(h1ms):
    """libcosim (Jacobi only) runs the default system at h = 1 ms and tracks: the sampled-data LQR with its
    one-step delay compensation ends the step within 5 mrad of the reference (issue 10), and libcosim's run
    equals our Jacobi master's to 1e-9 rad."""
    d, ssp, ours, cosim = h1ms
    assert ours.returncode == 0 and cosim.returncode == 0, ours.stderr[-2000:] + cosim.stderr[-2000:]
    a, b = read_csv(d / "ours" / "results.csv"), read_csv(d / "cosim" / "results.csv")
    assert a.dtype.names == b.dtype.names
    assert len(a) == len(b) == 501
    np.testing.assert_allclose(a["time"], b["time"], rtol=0, atol=1e-15)
    dq = np.max(np.abs(q_matrix(a) - q_matrix(b)), axis=1)
    err_T = np.max(np.abs(q_matrix(b)[-1] - q_matrix(b, base="q_ref")[-1]))
    tau = max(np.max(np.abs(b[f"tau[{i}]"])) for i in range(2, 5))
    print(f"h = 1 ms: max |q_libcosim - q_ours| = {dq.max():.3e} rad; libcosim: max |q - q_ref| at T = "
          f"{err_T:.3e} rad, peak |tau| = {tau:.1f} N.m")
    assert dq[0] == 0.0                                 # the same start (exported initialization)
    assert np.all(dq <= 1e-9)
    assert err_T <= 5e-3 and tau <= 100.0


@needs_libcosim
def test_default_scenario_h05ms_libcosim_equals_our_jacobi_to_the_end(tmp_path):
    """Config -> .ssp on the fly -> libcosim, against `run --ordering jacobi`, the whole step."""
    ours = run(["-m", "orchestrator", "run", "--ordering", "jacobi", "--step", "5e-4", "--out",
                tmp_path / "ours", "--no-plots", "-q"])
    cosim = run(["-m", "orchestrator.libcosim_run", "--step", "5e-4", "--out", tmp_path / "cosim",
                 "--no-plots", "-q"])
    assert ours.returncode == 0, ours.stderr[-3000:]
    assert cosim.returncode == 0, cosim.stderr[-3000:]
    a, b = read_csv(tmp_path / "ours" / "results.csv"), read_csv(tmp_path / "cosim" / "results.csv")
    assert len(a) == len(b) == 1001 and a["time"][-1] == pytest.approx(0.5, abs=1e-15)
    dq = np.max(np.abs(q_matrix(a) - q_matrix(b)))
    dqd = np.max(np.abs(q_matrix(a, base="qd") - q_matrix(b, base="qd")))
    dtau = max(np.max(np.abs(a[f"tau[{i}]"] - b[f"tau[{i}]"])) for i in range(2, 5))
    print(f"h = 0.5 ms: max |dq| = {dq:.3e} rad, |dqd| = {dqd:.3e} rad/s, |dtau| = {dtau:.3e} N.m")
    assert dq <= 1e-9
    # every recorded output agrees, not only q
    for name in a.dtype.names:
        np.testing.assert_allclose(a[name], b[name], rtol=1e-9, atol=1e-9, err_msg=name)
    summary = json.loads((tmp_path / "cosim" / "summary.json").read_text())
    assert summary["info"]["master"] == "libcosim" and summary["status"] == 0


@needs_libcosim
def test_exported_plant_start_is_the_initialization_sequence(h1ms):
    """The .ssp's plant parameter set = controller q_ref(0) + perturbation, bit for bit."""
    d, ssp, ours, cosim = h1ms
    with zipfile.ZipFile(ssp) as zf:
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
    plant = [c for c in root.iter(f"{{{ns['ssd']}}}Component") if c.get("name") == "plant"][0]
    values = {p.get("name"): float(p[0].get("value")) for p in plant.iter(f"{{{ns['ssv']}}}Parameter")}
    a = read_csv(d / "ours" / "results.csv")
    b = read_csv(d / "cosim" / "results.csv")
    for i in range(1, 5):
        assert values[f"q_start[{i}]"] == a[f"q_ref[{i}]"][0] + PERT[i]
        assert values[f"qd_start[{i}]"] == a[f"qd_ref[{i}]"][0]
        assert b[f"q[{i}]"][0] == values[f"q_start[{i}]"]    # libcosim applied the parameter set


CONTROLLER_REPLAY = textwrap.dedent("""
    # fmpy only: replay libcosim's first step on the controller FMU alone
    import json, sys, fmpy
    from fmpy.fmi2 import FMU2Slave
    path, rec = sys.argv[1], json.loads(sys.argv[2])
    md = fmpy.read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    out = {}
    for delay in (1, 0):
        f = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"c{delay}")
        f.instantiate(); f.setupExperiment(startTime=0.0); f.enterInitializationMode()
        f.setInteger([vr["input_delay"]], [delay])
        f.exitInitializationMode()
        names = [f"q[{i}]" for i in range(1, 5)] + [f"qd[{i}]" for i in range(1, 5)]
        taus = [vr[f"tau[{i}]"] for i in range(2, 5)]
        f.setReal([vr[n] for n in names], rec["x0"])
        out[f"tau0_{delay}"] = f.getReal(taus)
        f.doStep(0.0, rec["h"])
        out[f"tau1_{delay}"] = f.getReal(taus)            # inputs still q(t0)
        f.setReal([vr[n] for n in names], rec["x1"])
        out[f"tau1_{delay}_after_set"] = f.getReal(taus)  # inputs q(t1): what Gauss-Seidel would see
        f.terminate(); f.freeInstance()
    print(json.dumps(out), flush=True)
""")


@needs_libcosim
def test_libcosim_ordering_is_jacobi_with_a_consistent_start(h1ms):
    """libcosim's tau at t0 is tau(t0, q(t0)); at t1 the controller (input_delay = 1, exported for Jacobi)
    gives the law on its one-step prediction from q(t0) and tau(t0): the replay through fmpy gives the same,
    the output no longer depends on the inputs set at t1, and it differs from the uncompensated tau(t1, q(t0))."""
    d, ssp, ours, cosim = h1ms
    b = read_csv(d / "cosim" / "results.csv")
    with zipfile.ZipFile(ssp) as zf:
        zf.extract("resources/controller.fmu", d)
    x = lambda k: [float(b[f"q[{i}]"][k]) for i in range(1, 5)] + [float(b[f"qd[{i}]"][k]) for i in range(1, 5)]
    p = run(["-c", CONTROLLER_REPLAY, d / "resources" / "controller.fmu",
             json.dumps({"x0": x(0), "x1": x(1), "h": 1e-3})], timeout=300)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    tau = lambda k: np.array([b[f"tau[{i}]"][k] for i in range(2, 5)])
    np.testing.assert_allclose(tau(0), out["tau0_1"], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(tau(0), out["tau0_0"], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(tau(1), out["tau1_1"], rtol=1e-12, atol=1e-9)
    assert out["tau1_1_after_set"] == out["tau1_1"]          # no feed-through after the first step
    # N.m: the compensation acts (0.05 N.m with the default weights, against 1e-9 for rounding)
    assert np.max(np.abs(tau(1) - np.array(out["tau1_0"]))) > 1e-3
    # without the delay the output feeds through: new inputs at t1 change it (0.05 N.m with the default weights)
    assert np.max(np.abs(np.array(out["tau1_0_after_set"]) - np.array(out["tau1_0"]))) > 1e-3


# ----------------------------------------------------------------------------- a native (C) host

NATIVE_DRIVER = textwrap.dedent("""
    import json, os, subprocess, sys, sysconfig
    import fmpy
    host, cpath, ppath, steps = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
    mc, mp = fmpy.read_model_description(cpath), fmpy.read_model_description(ppath)
    vc = {v.name: v.valueReference for v in mc.modelVariables}
    vp = {v.name: v.valueReference for v in mp.modelVariables}
    Q = [f"q[{i}]" for i in range(1, 5)] + [f"qd[{i}]" for i in range(1, 5)]
    REF = [n.replace("[", "_ref[", 1) for n in Q]
    START = [n.replace("[", "_start[", 1) for n in Q]
    TAU = [f"tau[{i}]" for i in range(2, 5)]
    vrs = [vc[n] for n in Q + TAU + REF] + [vp[n] for n in Q + TAU + START]
    args = [host, str(fmpy.extract(cpath)), mc.coSimulation.modelIdentifier, mc.guid,
            str(fmpy.extract(ppath)), mp.coSimulation.modelIdentifier, mp.guid, steps] + [str(v) for v in vrs]
    libpython = os.path.join(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY"))
    site = [p for p in sys.path if p.endswith("site-packages")]
    env = dict(os.environ, PYTHONHOME=sys.base_prefix, PYTHONPATH=os.pathsep.join(site), HOST_QUICK_EXIT="1")
    out = {}
    for name, extra in (("bare", {}), ("preloaded", {"LD_PRELOAD": libpython})):
        p = subprocess.run(args, capture_output=True, text=True, env=dict(env, **extra), timeout=600)
        out[name] = {"code": p.returncode, "stdout": p.stdout, "stderr": p.stderr[-2000:]}
    print(json.dumps(out))
""")


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not found")
def test_native_c_host_runs_both_fmus_with_libpython_preloaded(tmp_path, h1ms):
    """A C master (tests/native/host.c: dlopen, fmi2* calls, Gauss-Seidel at 1 ms) runs the default
    scenario's first 0.3 s: without libpython it cannot even load the binary; with
    LD_PRELOAD=libpython3.x.so, PYTHONHOME and PYTHONPATH (numpy, scipy) it gives exactly our numbers."""
    import sysconfig
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        pytest.skip("this Python has no shared libpython to preload")
    from fmpy.util import read_csv as _read
    import fmpy
    host = tmp_path / "host"
    inc = Path(fmpy.__file__).parent / "c-code"
    p = subprocess.run(["gcc", "-O1", "-Wall", f"-I{inc}", str(Path(__file__).parent / "native" / "host.c"),
                        "-o", str(host), "-ldl"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    d, ssp, _, _ = h1ms
    with zipfile.ZipFile(ssp) as zf:
        zf.extractall(d / "x")
    p = run(["-c", NATIVE_DRIVER, host, d / "x" / "resources" / "controller.fmu", d / "x" / "resources" / "plant.fmu",
             "300"], timeout=900)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["bare"]["code"] != 0 and "undefined symbol: _Py" in out["bare"]["stderr"]
    assert out["preloaded"]["code"] == 0, out["preloaded"]["stderr"]
    x = np.array([float(v) for v in out["preloaded"]["stdout"].split()])
    ours = run(["-m", "orchestrator", "run", "--stop", "0.3", "--out", tmp_path / "o", "--no-plots", "-q"])
    assert ours.returncode == 0, ours.stderr
    r = _read(str(tmp_path / "o" / "results.csv"))
    ref = np.array([r[f"q[{i}]"][-1] for i in range(1, 5)] + [r[f"qd[{i}]"][-1] for i in range(1, 5)])
    np.testing.assert_array_equal(x, ref)     # the same code on the same floats: bit for bit


GUARD_RUN = textwrap.dedent("""
    import json
    from orchestrator import simulate
    from orchestrator.libcosim_run import run_libcosim
    out = {}
    par = {"controller.theta": 60, "controller.law": 0}   # the paper's law, too stiff for the one-step delay: the hip falls in 3 ms
    for name, fn in (("ours", lambda: simulate(ordering="jacobi", parameters=par, plots=False)),
                     ("cosim", lambda: run_libcosim(None, parameters=par, echo_log=False))):
        r = fn()
        out[name] = {"status": r.status, "message": r.message, "t_stop": r.t_stop, "time": r.time.tolist(),
                     "y2": r["y[2]"].tolist()}
    print(json.dumps(out), flush=True)
""")


@needs_libcosim
def test_libcosim_run_stops_at_the_configured_guard_like_our_master(tmp_path):
    """A guard of the configuration (hip above the ground) stops the libcosim run at the same point."""
    p = run(["-c", GUARD_RUN])
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    a, b = out["ours"], out["cosim"]
    assert a["status"] == b["status"] == 1
    assert "guard hip above the ground" in b["message"] and "y[2]" in b["message"]
    assert a["t_stop"] == pytest.approx(b["t_stop"], abs=1e-15) and a["time"] == pytest.approx(b["time"], abs=1e-15)
    np.testing.assert_allclose(a["y2"], b["y2"], rtol=0, atol=1e-9)
    assert b["y2"][-1] < 0 <= min(b["y2"][:-1])   # the point where it fired is kept, every earlier one is good


@needs_libcosim
def test_the_default_walker_in_libcosim_equals_our_jacobi_walk(tmp_path):
    """libcosim as a peer master walks the default walker (the shipped gait, law 3) 10 heel strikes, equal to our
    Jacobi walk to 1e-9 rad (issue "Walking in the world"); the push input of the example is 0, so what export-ssp
    leaves out of the SSD changes nothing."""
    cfg = ROOT / "examples" / "walking_world.toml"
    ssp = tmp_path / "walk.ssp"
    p = run(["-m", "orchestrator", "export-ssp", cfg, "--ordering", "jacobi", "--stop", "7.0", "--output", ssp])
    assert p.returncode == 0, p.stderr
    ours = run(["-m", "orchestrator", "run", cfg, "--ordering", "jacobi", "--stop", "7.0", "--out", tmp_path / "ours",
                "--no-plots", "-q"])
    cosim = run(["-m", "orchestrator.libcosim_run", ssp, "--out", tmp_path / "cosim", "--no-plots", "-q"])
    assert ours.returncode == 0 and cosim.returncode == 0, ours.stderr[-2000:] + cosim.stderr[-2000:]
    a, b = read_csv(tmp_path / "ours" / "results.csv"), read_csv(tmp_path / "cosim" / "results.csv")
    assert len(a) == len(b) > 5000            # both end at the tenth heel strike (the example's done guard)
    np.testing.assert_allclose(a["time"], b["time"], rtol=0, atol=1e-12)
    dq = np.max(np.abs(q_matrix(a) - q_matrix(b)))
    print(f"walk: max |q_libcosim - q_ours| = {dq:.3e} rad, {int(b['steps'][-1])} heel strikes")
    assert dq <= 1e-9
    assert int(a["steps"][-1]) == int(b["steps"][-1]) >= 10
