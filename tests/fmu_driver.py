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
