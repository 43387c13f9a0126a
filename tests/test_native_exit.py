"""Native (C) FMI hosts exit cleanly after running our FMUs (issue 14).

``tests/native/host.c`` is a minimal C co-simulation master (``dlopen``, the fmi2 calls, Gauss-Seidel at 1 ms,
``fmi2Terminate`` and ``fmi2FreeInstance`` of both instances, then ``return 0`` from ``main``); it needs
``LD_PRELOAD=libpython3.x.so``, ``PYTHONHOME`` and ``PYTHONPATH`` for the pythonfmu FMUs (README_fmi.md).
Before the fixes it ended with SIGSEGV / SIGABRT after its last FMI call: (A) pythonfmu 0.7.0's double teardown of
its global ``PyState`` (the plant: SIGABRT in 20 of 20 runs) and (B) scipy's ``_uarray`` extension freeing its
``BackendNotImplementedError`` type during the embedded ``Py_FinalizeEx`` (the controller: SIGSEGV in 20 of 20
runs with A fixed).  ``plant_fmu.fmu_runtime`` neutralizes both at exit; here the host runs 20 times over both
FMUs (two at a time: under load) and every run must exit with status 0 and print the same state.  A negative
control switches B off and sees the crash, so the test would catch a regression.  The native plant FMU needs no
Python: the host runs it with no preload and no Python paths.
"""
from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from fmpy import extract, read_model_description

from orchestrator.builtin import builtin_fmu

ROOT = Path(__file__).resolve().parents[1]
RUNS = 20

pytestmark = [pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not found"),
              pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux host")]


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    d = tmp_path_factory.mktemp("host")
    exe = d / "host"
    p = subprocess.run(["gcc", "-O1", "-Wall", f"-I{ROOT / 'plant_fmu' / 'native' / 'fmi2'}",
                        str(ROOT / "tests" / "native" / "host.c"), "-o", str(exe), "-ldl"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    native = d / "native4.fmu"
    p = subprocess.run([sys.executable, "-m", "plant_fmu", "build", "--links", "4", "--native", "--output", str(native)],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr
    return {"exe": exe, "dir": d, "controller": builtin_fmu("controller", 4), "plant": builtin_fmu("plant", 4),
            "native": native}


def _args(h, plant_key):
    """host.c's command line: both FMUs (extracted) and the 38 value references it exchanges."""
    mc, mp = read_model_description(str(h["controller"])), read_model_description(str(h[plant_key]))
    vc = {v.name: v.valueReference for v in mc.modelVariables}
    vp = {v.name: v.valueReference for v in mp.modelVariables}
    q = [f"{b}[{i}]" for b in ("q", "qd") for i in range(1, 5)]
    ref, start = [n.replace("[", "_ref[", 1) for n in q], [n.replace("[", "_start[", 1) for n in q]
    tau = [f"tau[{i}]" for i in range(2, 5)]
    vrs = [vc[n] for n in q + tau + ref] + [vp[n] for n in q + tau + start]
    cdir = extract(str(h["controller"]), str(h["dir"] / "controller"))
    pdir = extract(str(h[plant_key]), str(h["dir"] / plant_key))
    return [str(h["exe"]), cdir, mc.coSimulation.modelIdentifier, mc.guid, pdir, mp.coSimulation.modelIdentifier,
            mp.guid, "100"] + [str(v) for v in vrs]


def _env_lines():
    p = subprocess.run([sys.executable, "-m", "orchestrator", "env"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return dict(shlex.split(line)[0].split("=", 1) for line in p.stdout.splitlines())


def _python_env(**extra):
    """The environment `ga-walker env` prints (what README_fmi.md tells a native host to set), as given."""
    return dict(os.environ, **_env_lines(), GA_WALKER_EXIT_GUARD_REPORT="1", **extra)


def test_ga_walker_env_prints_the_three_lines():
    _needs_shared_libpython()
    env = _env_lines()
    assert list(env) == ["LD_PRELOAD", "PYTHONHOME", "PYTHONPATH"]
    assert os.path.isfile(env["LD_PRELOAD"]) and "libpython3" in os.path.basename(env["LD_PRELOAD"])
    assert os.path.isdir(os.path.join(env["PYTHONHOME"], "lib", f"python{sys.version_info[0]}.{sys.version_info[1]}"))
    numpy_dir = os.path.dirname(os.path.dirname(os.path.realpath(__import__("numpy").__file__)))
    assert numpy_dir in [os.path.realpath(d) for d in env["PYTHONPATH"].split(os.pathsep)]
    p = subprocess.run([sys.executable, "-m", "orchestrator", "env", "--export"], capture_output=True, text=True)
    assert p.returncode == 0 and all(line.startswith("export ") for line in p.stdout.splitlines())


def _runs(args, env, count):
    def one(_):
        p = subprocess.run(args, env=env, capture_output=True, text=True, timeout=600, cwd=args[0].rsplit("/", 1)[0])
        return p.returncode, p.stdout, p.stderr
    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(pool.map(one, range(count)))


def _needs_shared_libpython():
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        pytest.skip("this Python has no shared libpython to preload")


@pytest.mark.slow
def test_c_host_runs_both_pythonfmu_fmus_20_times_without_a_crash(host):
    _needs_shared_libpython()
    res = _runs(_args(host, "plant"), _python_env(), RUNS)
    codes = Counter(code for code, _, _ in res)
    assert codes == Counter({0: RUNS}), (codes, [e[-1500:] for c, _, e in res if c][:2])
    assert len({out for _, out, _ in res}) == 1 and len(res[0][1].split()) == 8     # the same state every time
    err = res[0][2]
    assert "freed both instances" in err
    assert "neutralized: " in err and "ControllerSlave.so" in err and "PlantSlave.so" in err       # cause A
    assert "uarray: kept BackendNotImplementedError" in err                                        # cause B


@pytest.mark.slow
def test_without_the_uarray_guard_the_controller_crashes_the_c_host(host):
    """Negative control: cause A neutralized, B not (GA_WALKER_EXIT_GUARD_UARRAY=0): the host crashes at exit
    after freeing the instances (measured: 20 of 20 runs), so the test above would see a regression."""
    _needs_shared_libpython()
    res = _runs(_args(host, "plant"), _python_env(GA_WALKER_EXIT_GUARD_UARRAY="0", HOST_ONLY="controller"), 6)
    assert all("freed both instances" in e for _, _, e in res)
    assert any(code < 0 for code, _, _ in res), [code for code, _, _ in res]


def test_c_host_runs_the_native_plant_without_python_and_never_crashes(host):
    """The native plant alone in the C host: no LD_PRELOAD, no PYTHONHOME, no PYTHONPATH; 20 runs, every one
    exits 0 with the same state as the pythonfmu plant's (100 steps of 1 ms, zero torque, from q_start)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "LD_PRELOAD"))}
    res = _runs(_args(host, "native"), dict(env, HOST_ONLY="plant"), RUNS)
    assert Counter(code for code, _, _ in res) == Counter({0: RUNS}), res[0][2][-1500:]
    assert len({out for _, out, _ in res}) == 1
    if sysconfig.get_config_var("Py_ENABLE_SHARED"):
        ref = _runs(_args(host, "plant"), _python_env(HOST_ONLY="plant"), 1)[0]
        assert ref[0] == 0 and ref[1] == res[0][1]          # bit for bit (%.17g)
