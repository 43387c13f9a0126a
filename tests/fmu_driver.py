"""The FMU driver shared by the FMU test modules.

Test drivers run in a fresh interpreter that has not imported the project (pythonfmu FMUs share
the host's ``sys.modules``, so an already-imported copy could hide a bundling bug): a script is
``COMMON_PRELUDE`` + a module's own helpers + the test body, and reports with ``done(result)``,
which terminates and frees every instance first, as a correct master does.
"""
import json
import subprocess
import sys
import textwrap

import numpy as np

COMMON_PRELUDE = textwrap.dedent(r'''
    import json, math, sys
    nan, inf = float("nan"), float("inf")      # so that repr() of parameters can be pasted
    from fmpy import read_model_description, extract, calloc, free
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE,
                           fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE)

    INSTANCES = []   # freed by done(), as a correct master does before it exits

    class Inst:
        """One FMU instance with a logger callback that records every message."""
        def __init__(self, path, name, logging=False, params=None, start=True):
            INSTANCES.append(self)
            self.md = read_model_description(path)
            self.dir = extract(path)
            self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
            self.types = {v.name: v.type for v in self.md.modelVariables}
            self.n = sum(1 for k in self.vr if k.startswith("q["))
            self.msgs = []
            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(self._log)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            self.cb = cb
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier,
                                 instanceName=name)
            self.fmu.instantiate(callbacks=cb, loggingOn=logging)
            self.t = 0.0
            if start:
                self.init(params)

        def _log(self, env, name, status, cat, msg):
            self.msgs.append([int(status), (cat or b"").decode(), msg.decode()])

        def set(self, values):
            reals = [k for k in values if self.types[k] == "Real"]
            if reals:
                self.fmu.setReal([self.vr[k] for k in reals], [float(values[k]) for k in reals])
            for k, v in values.items():
                if self.types[k] == "Integer":
                    self.fmu.setInteger([self.vr[k]], [int(v)])
                elif self.types[k] == "Boolean":
                    self.fmu.setBoolean([self.vr[k]], [bool(v)])
                elif self.types[k] == "String":
                    self.fmu.setString([self.vr[k]], [str(v)])

        def get(self, names):
            return self.fmu.getReal([self.vr[k] for k in names])

        def init(self, params=None):
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
            if params:
                self.set(params)
            self.fmu.exitInitializationMode()
            self.t = 0.0

        def names(self, *groups):
            out = []
            for g in groups:
                out += [k for k in self.vr if k.startswith(g + "[")] if g not in self.vr else [g]
            return out

        def do_step(self, h):
            self.fmu.doStep(currentCommunicationPoint=self.t, communicationStepSize=h)
            self.t += h

    def done(result, allow_host=False):
        if not allow_host:
            host = [m for m in sys.modules if m.split(".")[0] in
                    ("plant_fmu", "controller_fmu", "orchestrator")]
            assert not host, f"the driver imported project packages: {host}"
        for inst in INSTANCES:
            for call in (inst.fmu.terminate, inst.fmu.freeInstance):
                try:
                    call()
                except Exception:
                    pass
        print("RESULT " + json.dumps(result))
''')


def run_script(prelude: str, body: str, tmp_path, timeout: float):
    """Run ``prelude + body`` in a fresh interpreter (cwd = tmp_path, so the repo is not on
    sys.path) and return the JSON passed to done()."""
    script = tmp_path / "driver.py"
    script.write_text(prelude + textwrap.dedent(body))
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, f"driver failed:\n{proc.stdout}\n{proc.stderr}"
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert lines, f"no result:\n{proc.stdout}\n{proc.stderr}"
    return json.loads(lines[-1][len("RESULT "):])


#: the environment of ``env -i PATH=/usr/bin:/bin``: none of the Python ones (LD_PRELOAD, PYTHONHOME, PYTHONPATH)
PATH_ONLY_ENV = {"PATH": "/usr/bin:/bin"}

_FMPY_RUN = (
    "import sys\n"
    "from fmpy import simulate_fmu\n"
    "from fmpy.util import write_csv\n"
    "r = simulate_fmu(sys.argv[1], stop_time=float(sys.argv[2]), output_interval=float(sys.argv[3]))\n"
    "write_csv(sys.argv[4], r)\n"
)


def run_fmusim(fmusim, fmu, workdir, *args, stop=0.1, h=1e-3, tag="run"):
    """Run ``fmu`` once in the Reference FMUs' ``fmusim`` as a co-simulation, started with ``PATH_ONLY_ENV``.

    Parameters
    ----------
    fmusim : str
        The fmusim executable.
    fmu : pathlib.Path
        The FMU.
    workdir : pathlib.Path
        The working directory; the results go to ``<tag>.csv`` and the log (FMU logging on) to ``<tag>.log``.
    *args : str
        More fmusim options (e.g. ``"--start-value", "m[1]", "2"``).
    stop, h : float
        Stop time and output interval [s] (the communication step).

    Returns
    -------
    tuple
        ``(exit code, stdout + stderr, the log file's lines, the results file)``.
    """
    csv, log = workdir / f"{tag}.csv", workdir / f"{tag}.log"
    p = subprocess.run([fmusim, "--interface-type", "cs", "--stop-time", repr(stop), "--output-interval", repr(h),
                        "--logging-on", "--log-file", str(log), "--output-file", str(csv), *args, str(fmu)],
                       capture_output=True, text=True, timeout=300, cwd=workdir, env=PATH_ONLY_ENV)
    return p.returncode, p.stdout + p.stderr, log.read_text().splitlines() if log.exists() else [], csv


def run_fmpy(fmu, workdir, stop=0.1, h=1e-3, tag="fmpy"):
    """Run ``fmu`` in ``fmpy.simulate_fmu`` (co-simulation, output every ``h`` up to ``stop``, inputs at their
    start values) in a fresh interpreter; return the results file ``<tag>.csv`` in ``workdir``."""
    csv = workdir / f"{tag}.csv"
    p = subprocess.run([sys.executable, "-c", _FMPY_RUN, str(fmu), repr(stop), repr(h), str(csv)],
                       capture_output=True, text=True, timeout=300, cwd=workdir)
    assert p.returncode == 0, p.stderr[-3000:]
    return csv


def fmusim_runs(fmusim, fmu, workdir, runs=20, stop=0.1, h=1e-3):
    """Run ``fmu`` ``runs`` times in fmusim (:func:`run_fmusim`) and check every run as a user would.

    Each run must exit 0, print nothing, log at least one message and only ``[OK]`` ones, and write a results file
    with ``time`` and the FMU's outputs (in the model description's order) at t_k = k h, k = 0..stop/h; every run's
    file must be the first one's, byte for byte.

    Returns
    -------
    tuple
        ``(the results as fmpy.util.read_csv gives them, the first run's log lines)``.
    """
    from fmpy import read_model_description
    from fmpy.util import read_csv
    outputs = [v.name for v in read_model_description(str(fmu)).modelVariables if v.causality == "output"]
    first = None
    for i in range(runs):
        code, out, log, csv = run_fmusim(fmusim, fmu, workdir, stop=stop, h=h, tag=f"run{i}")
        assert code == 0, (i, code, out[-2000:], log[-20:])
        assert out == "", (i, out[-2000:])
        assert log and all(line.startswith("[OK] ") for line in log), (i, log[-20:])
        if first is None:
            first, first_log = csv.read_bytes(), log
        assert csv.read_bytes() == first, f"run {i} wrote other results than run 0"
    res = read_csv(str(workdir / "run0.csv"))
    assert list(res.dtype.names) == ["time"] + outputs
    k = round(stop / h)
    assert len(res) == k + 1 and float(np.max(np.abs(res["time"] - h * np.arange(k + 1)))) <= 1e-15
    return res, first_log
