"""Processes that load our FMUs exit cleanly (pythonfmu 0.7.0's exit-time double teardown).

pythonfmu 0.7.0's binary releases its global interpreter state twice at process exit (a static
destructor, then ``onLibraryUnload``); whether that aborts the process depends on the heap, so a
plain fmpy script crashed now and then *after* finishing correctly. The FMUs neutralize the second
teardown (``plant_fmu.fmu_runtime.install_exit_guard``). Checked here the way users meet it: a plain
fmpy script (``fmpy.simulate_fmu``) in fresh processes, and, deterministically, under valgrind: with
the guard no invalid access from the FMU's binary at exit; with the guard switched off
(``GA_WALKER_EXIT_GUARD=0``) valgrind does see the invalid read in ``finalizePythonInterpreter``, so
the check would catch a regression.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest

from orchestrator.builtin import builtin_fmu

PY = sys.executable
RUNS = 20

#: what a user writes: simulate the FMU with fmpy and print the last time
PLAIN_SCRIPT = (
    "import sys\n"
    "from fmpy import simulate_fmu\n"
    "r = simulate_fmu(sys.argv[1], stop_time=0.02, step_size=0.01, output_interval=0.01)\n"
    "print('ok', r['time'][-1], flush=True)\n"
)


@pytest.fixture(scope="module")
def fmu_paths():
    return {"plant": builtin_fmu("plant", 4), "controller": builtin_fmu("controller", 4)}


def _run(path, tmp, env_extra=None, prefix=()):
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run([*prefix, PY, "-c", PLAIN_SCRIPT, str(path)], capture_output=True, text=True,
                          timeout=600, cwd=tmp, env=env)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["plant", "controller"])
def test_plain_fmpy_script_exits_cleanly_every_time(kind, fmu_paths, tmp_path):
    """20 fresh processes per FMU (two at a time, so under load): every one exits with status 0 after
    printing its result, and the guard says it neutralized the binary's teardown."""
    with ThreadPoolExecutor(max_workers=2) as pool:
        procs = list(pool.map(lambda k: _run(fmu_paths[kind], tmp_path, {"GA_WALKER_EXIT_GUARD_REPORT": "1"}),
                              range(RUNS)))
    bad = [(p.returncode, p.stderr[-500:]) for p in procs if p.returncode != 0 or "ok 0.02" not in p.stdout]
    assert not bad, f"{len(bad)} of {RUNS} processes exited abnormally: {bad[:3]}"
    assert all("ga-walker exit guard: neutralized:" in p.stderr for p in procs), procs[0].stderr[-1000:]


#: the least a host does: load, initialize, one step, free (valgrind makes every instruction ~50x slower)
MINIMAL_SCRIPT = (
    "import sys\n"
    "from fmpy import read_model_description, extract\n"
    "from fmpy.fmi2 import FMU2Slave\n"
    "md = read_model_description(sys.argv[1])\n"
    "f = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]), "
    "modelIdentifier=md.coSimulation.modelIdentifier, instanceName='x')\n"
    "f.instantiate(); f.setupExperiment(startTime=0.0); f.enterInitializationMode(); f.exitInitializationMode()\n"
    "f.doStep(0.0, 0.02); f.terminate(); f.freeInstance()\n"
    "print('ok 0.02', flush=True)\n"
)


def _valgrind(path, tmp, guard):
    env = dict(os.environ, PYTHONMALLOC="malloc", GA_WALKER_EXIT_GUARD="1" if guard else "0")
    p = subprocess.run(["valgrind", "--error-limit=no", "--num-callers=8", "--undef-value-errors=no", PY, "-c",
                        MINIMAL_SCRIPT, str(path)], capture_output=True, text=True, timeout=900, cwd=tmp, env=env)
    assert p.returncode == 0 and "ok 0.02" in p.stdout, p.stderr[-3000:]
    # valgrind's error records start with "Invalid ..." and list the stack below it
    records = p.stderr.split("==\n")
    return [r for r in records if "Invalid" in r and "Slave.so" in r]


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None or not sys.platform.startswith("linux"),
                    reason="valgrind not installed")
def test_no_invalid_access_from_the_fmu_binary_at_exit_under_valgrind(fmu_paths, tmp_path):
    # the plant FMU with and without the guard (the controller FMU carries the same binary and guard; the
    # 20 fresh processes above run it)
    with ThreadPoolExecutor(max_workers=2) as pool:
        jobs = {(kind, guard): pool.submit(_valgrind, fmu_paths[kind], tmp_path, guard)
                for kind, guard in (("plant", True), ("plant", False))}
        res = {k: f.result() for k, f in jobs.items()}
    assert res[("plant", True)] == [], res
    # negative control: without the guard the double teardown is there to be seen
    unguarded = res[("plant", False)]
    assert unguarded and any("finalizePythonInterpreter" in r for r in unguarded), unguarded
