"""The co-simulation master: fixed-step co-simulation over fmpy's ``FMU2Slave`` (FMI 2.0) and
``FMU3Slave`` (FMI 3.0, scalar Float64/Int32/Boolean/String variables).

Time grid
    t_k = t0 + k*h for k = 0..K, K = (t_stop - t0)/h, a whole number (the
    configuration refuses a step that does not divide the run, see
    :mod:`orchestrator.config`); t_k is computed from k, never accumulated.

Initialization sequence (the names are canonical and mapped through each
component's ``names`` table, so foreign FMUs take part)
    1. every FMU is instantiated, ``fmi2SetupExperiment(t0)``, its configured
       parameters and start values are set;
    2. the *reference* component (the controller) is initialized
       (enter/exit initialization mode) and its ``q_ref[i]``, ``qd_ref[i]`` at
       t0 are read;
    3. the plant's ``q_start[i]``, ``qd_start[i]`` are set to them plus the
       perturbation (``[initialization.perturbation]``); without a reference
       the plant's own start values plus the perturbation are used;
    4. the plant, then every other component, is initialized;
    5. the signals at t0 are propagated once in evaluation order (as a
       Gauss-Seidel exchange) so that every input is consistent at t0.

Input signals (``[[inputs]]``, :mod:`orchestrator.inputs`)
    at every t_k, first, each signal-driven input gets its signal's value at t_k
    (the last active signal's, else its base value) -- before any output is read
    or any connection's input set at t_k, under either ordering -- and holds it
    over [t_k, t_k+1). During initialization the input keeps its base value.

Gauss-Seidel (default), at every t_k
    components are visited in evaluation order (sources before the components
    whose outputs depend directly on them, from ModelStructure; for the walker:
    plant, then controller). For each: its inputs are set from outputs
    already read at t_k, then its outputs are read. Inputs whose source comes
    later in the order are set afterwards with their t_k values. Then every
    component steps from t_k to t_k+1. So the controller reads q(t_k), qd(t_k),
    returns tau(t_k, q(t_k)) by its direct feedthrough, and the plant steps
    over [t_k, t_k+1] with that tau held.

Jacobi (option), at every t_k with k >= 1
    every component's outputs are read first (their inputs still hold the
    values set at t_k-1), then every input is set from them, then every
    component steps. A feedthrough output thus reaches its target one step
    late: tau_k = tau(t_k, q(t_k-1)). At k = 0 the consistent initial exchange
    (step 5) is used. This is the scheme of libcosim's fixed-step algorithm
    (step all, then transfer all).

Stops
    an FMU call returning discard/error/fatal, a non-finite output, or a guard
    (an output leaving [min, max]) stops the run; the result holds every point
    up to the last good one (for a guard: including the point where it fired),
    with ``status`` and ``message`` as in ``scipy.integrate.solve_ivp``. A stop
    request (``watch`` of :meth:`Master.run`: a signal, the watchdog) stops it
    at the next communication point, once that point is recorded (status 2).

Structure
    :meth:`Master.run` loads the FMUs (:class:`_Slave`), plans what is read and
    set at every point (:class:`_Exchange`, :class:`_Recorder`, :class:`_Guards`),
    initializes (:meth:`Master._initialize`), steps (:meth:`Master._steps`) and
    frees; :class:`_Live` is the state of the run a watchdog reads.
"""

from __future__ import annotations

import math
import re
import shutil
import tempfile
import time as _time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .check import ResolvedSystem, resolve_system
from .config import SystemConfig, load_config
from .results import STOPPED, SimulationResult

__all__ = ["Master", "run_system", "FMUFailure"]

_STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]


class FMUFailure(RuntimeError):
    """An FMU call failed or produced a non-finite value during a run (internal)."""

    def __init__(self, message: str, t: float):
        super().__init__(message)
        self.t = t


#: instance name -> message buffer. fmpy's variadic-formatting logger proxy keeps a single
#: process-wide target, so every instance shares one callback that dispatches by instance name.
_LOG_SINKS: dict = {}
_CALLBACKS = None


def _shared_callbacks():
    global _CALLBACKS
    if _CALLBACKS is None:
        from ctypes import byref
        from fmpy.fmi1 import calloc, free
        from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2CallbackAllocateMemoryTYPE, \
            fmi2CallbackFreeMemoryTYPE

        def _log(env, instance, status, category, message):  # noqa: ARG001
            label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
            name = instance.decode("utf-8", "replace") if instance else ""
            sink = _LOG_SINKS.get(name)
            text = f"[{label}] {message.decode('utf-8', 'replace') if message else ''}"
            if sink is not None:
                sink.append(text)

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(_log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(cb))
        except Exception:  # pragma: no cover - formatting proxy unavailable
            pass
        _CALLBACKS = (cb, _log)
    return _CALLBACKS[0]


class _FMU3Adapter:
    """fmpy's FMU3Slave behind the FMU2Slave calls the master makes (FMI 3.0 co-simulation).

    ``setupExperiment`` keeps the start time for ``fmi3EnterInitializationMode``; Float64,
    Int32, Boolean and String values map to getReal/getInteger/...; ``fmi3DoStep`` asking to
    terminate, or returning early, is a failure of the step.
    """

    def __init__(self, md, unzip, name, sink):
        from fmpy.fmi3 import FMU3Slave
        self.fmu3 = FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                              instanceName=name, requireFunctions=False)
        self._sink = sink
        self._t0 = 0.0
        self._stop = None

    def _log(self, env, status, category, message):  # noqa: ARG002
        label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        self._sink.append(f"[{label}] {message.decode('utf-8', 'replace') if message else ''}")

    def instantiate(self, callbacks=None, loggingOn=False):  # noqa: ARG002
        self.fmu3.instantiate(loggingOn=loggingOn, logMessage=self._log)

    def setupExperiment(self, tolerance=None, startTime=0.0, stopTime=None):  # noqa: ARG002
        self._t0, self._stop = startTime, stopTime
        return 0

    def enterInitializationMode(self):
        return self.fmu3.enterInitializationMode(startTime=self._t0, stopTime=self._stop)

    def exitInitializationMode(self):
        return self.fmu3.exitInitializationMode()

    def getReal(self, vr):
        return self.fmu3.getFloat64(vr)

    def setReal(self, vr, values):
        return self.fmu3.setFloat64(vr, values)

    def getInteger(self, vr):
        return self.fmu3.getInt32(vr)

    def setInteger(self, vr, values):
        return self.fmu3.setInt32(vr, values)

    def getBoolean(self, vr):
        return self.fmu3.getBoolean(vr)

    def setBoolean(self, vr, values):
        return self.fmu3.setBoolean(vr, values)

    def setString(self, vr, values):
        return self.fmu3.setString(vr, values)

    def doStep(self, t, h):
        _event, terminate, early, last = self.fmu3.doStep(t, h)
        if terminate:
            raise RuntimeError(f"fmi3DoStep asked to terminate the simulation (last successful time {last:g} s)")
        if early:
            raise RuntimeError(f"fmi3DoStep returned early at t = {last:g} s")

    def terminate(self):
        return self.fmu3.terminate()

    def freeInstance(self):
        return self.fmu3.freeInstance()

    def freeLibrary(self):
        return self.fmu3.freeLibrary()


_PY_FATAL = re.compile(r"^\[fatal\] Fatal py exception encountered: .*?\b\w+\((['\"])(?P<text>.*)\1\)\s*$", re.S)


def _without_repeats(msgs: list) -> list:
    """Drop pythonfmu's ``[fatal] Fatal py exception encountered: [...] PyObject_CallMethod Error('text')``
    when ``text`` is already in an earlier message (the FMU's own ``[error]`` log of the same refusal)."""
    out = []
    for m in msgs:
        hit = _PY_FATAL.match(m)
        if hit and any(hit.group("text").replace("\\'", "'") in earlier for earlier in out):
            continue
        out.append(m)
    return out


def _prepared_get(fmu, kind: str, vrs: list):
    """``() -> list``: ``fmu.get<kind>(vrs)`` with its value-reference and value arrays made once (fmpy's FMI 2
    FMUs: the same fmi2Get<kind> call and status check); any other FMU object: its own getter."""
    from fmpy.fmi2 import _FMU2, fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference
    vrs = list(vrs)
    if not isinstance(fmu, _FMU2):
        getter = getattr(fmu, "get" + kind)
        return lambda: getter(vrs)
    n = len(vrs)
    vr = (fmi2ValueReference * n)(*vrs)
    value = ({"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}[kind] * n)()
    fn = getattr(fmu, "fmi2Get" + kind)

    def get():
        fn(fmu.component, vr, n, value)
        return list(value)
    return get


def _prepared_set(fmu, kind: str, vrs: list):
    """``(values) -> None``: ``fmu.set<kind>(vrs, values)`` with the value-reference array made once (fmpy's
    FMI 2 FMUs; any other FMU object: its own setter)."""
    from fmpy.fmi2 import _FMU2, fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference
    vrs = list(vrs)
    if not isinstance(fmu, _FMU2):
        setter = getattr(fmu, "set" + kind)
        return lambda values: setter(vrs, values)
    n = len(vrs)
    vr = (fmi2ValueReference * n)(*vrs)
    ctype = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}[kind] * n
    fn = getattr(fmu, "fmi2Set" + kind)

    def set_(values):
        fn(fmu.component, vr, n, ctype(*values))
    return set_


class _Slave:
    """One FMU instance with its own log buffer and per-type read/write lists."""

    def __init__(self, comp, workdir: Path):
        import fmpy
        from fmpy.fmi2 import FMU2Slave

        self.comp = comp
        self.name = comp.name
        md = comp.model_description
        self.md = md
        self.fmu = None
        self.messages: deque = deque(maxlen=200)
        try:
            unzip = fmpy.extract(str(comp.path), unzipdir=str(workdir / comp.name))
            if md.fmiVersion == "3.0":
                self.fmu = _FMU3Adapter(md, unzip, comp.name, self.messages)
            else:
                self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                                     modelIdentifier=md.coSimulation.modelIdentifier, instanceName=comp.name)
        except Exception as e:  # a corrupt archive, a binary that does not load
            raise FMUFailure(f"{comp.name}: cannot load the FMU {comp.path.name}: {e}", 0.0) from None
        self._callbacks = _shared_callbacks()
        _LOG_SINKS[comp.name] = self.messages
        self.instantiated = False
        self.healthy = True
        # read lists (Real only are checked for finiteness)
        self.reads: dict[str, list] = {"Real": [], "Integer": [], "Boolean": []}
        self.read_index: dict[int, tuple[str, int]] = {}
        self.values: dict[str, list] = {"Real": [], "Integer": [], "Boolean": []}
        self.read_names: dict[str, list] = {"Real": [], "Integer": [], "Boolean": []}

    def add_read(self, var) -> tuple[str, int]:
        t = "Integer" if var.type == "Enumeration" else var.type
        if (var.valueReference, t) in self.read_index:
            return self.read_index[(var.valueReference, t)]
        self.reads[t].append(var.valueReference)
        self.read_names[t].append(var.name)
        pos = (t, len(self.reads[t]) - 1)
        self.read_index[(var.valueReference, t)] = pos
        return pos

    def log_tail(self, n: int = 5) -> str:
        msgs = [m for m in self.messages if not m.startswith("[ok]")] or list(self.messages)
        return "; ".join(_without_repeats(msgs)[-n:])

    def call(self, what: str, t: float, fn, *args):
        try:
            return fn(*args)
        except Exception as e:  # fmpy raises FMICallException (status > warning) or Exception
            self.healthy = False
            log = self.log_tail()
            if str(e).startswith(what):          # fmpy's text names the call already
                where = f"{str(e).rstrip('.')} at t = {t:.6g} s"
            else:                                 # name the call, and the time unless the call has it
                where = f"{str(e).rstrip('.')} ({what}" + ("" if "t = " in what else f" at t = {t:.6g} s") + ")"
            raise FMUFailure(f"{self.name}: {where}" + (f"; FMU log: {log}" if log else ""), t) from None

    def set_value(self, var, value, t: float):
        vr = [var.valueReference]
        if var.type == "Real":
            self.call(f"setting {var.name}", t, self.fmu.setReal, vr, [float(value)])
        elif var.type in ("Integer", "Enumeration"):
            self.call(f"setting {var.name}", t, self.fmu.setInteger, vr, [int(value)])
        elif var.type == "Boolean":
            self.call(f"setting {var.name}", t, self.fmu.setBoolean, vr, [bool(value)])
        else:
            self.call(f"setting {var.name}", t, self.fmu.setString, vr, [str(value)])

    def _getter(self, kind: str):
        """The prepared read of the ``kind`` list (:func:`_prepared_get`), made again when the list or the FMU
        object changed (a pooled instance runs another plan)."""
        got = self.__dict__.setdefault("_getters", {}).get(kind)
        if got is None or got[0] != self.reads[kind] or got[1] is not self.fmu:
            got = (list(self.reads[kind]), self.fmu, _prepared_get(self.fmu, kind, self.reads[kind]))
            self._getters[kind] = got
        return got[2]

    def read(self, t: float):
        """Read every listed output; raise FMUFailure on a non-finite Real."""
        if self.reads["Real"]:
            vals = self.call("reading outputs", t, self._getter("Real"))
            for j, x in ([] if all(map(math.isfinite, vals)) else enumerate(vals)):
                if not math.isfinite(x):
                    raise FMUFailure(f"non-finite output {self.name}.{self.read_names['Real'][j]} = {x} "
                                     f"at t = {t:.6g} s", t)
            self.values["Real"] = vals
        if self.reads["Integer"]:
            self.values["Integer"] = self.call("reading outputs", t, self._getter("Integer"))
        if self.reads["Boolean"]:
            self.values["Boolean"] = [float(b) for b in self.call("reading outputs", t, self._getter("Boolean"))]

    def free(self):
        if self.instantiated:
            if self.healthy:
                try:
                    self.fmu.terminate()
                except Exception:
                    pass
            try:
                self.fmu.freeInstance()
            except Exception:
                pass
            self.instantiated = False
        elif getattr(self, "fmu", None) is not None:
            try:
                self.fmu.freeLibrary()  # loaded by the constructor, never instantiated
            except Exception:
                pass
        self.fmu = None
        if _LOG_SINKS.get(self.name) is self.messages:
            del _LOG_SINKS[self.name]


class _Exchange:
    """The signal exchange at a communication point, planned once per run.

    Every connection's source output joins its component's read list; each component's inputs
    are grouped by type (one set call per type) in three plans: the inputs whose source comes
    earlier in the evaluation order, the others, and all of them.
    """

    def __init__(self, system: ResolvedSystem, slaves: dict):
        self.slaves = [slaves[name] for name in system.order]
        rank = {name: i for i, name in enumerate(system.order)}
        by_target: dict = {name: [] for name in slaves}
        for c in system.connections:
            src = slaves[c.source]
            by_target[c.target].append((src, src.add_read(c.source_var), c.target_var))
        self.earlier, self.later, self.every = [], [], []
        for dst in self.slaves:
            conns = by_target[dst.name]
            self.earlier.append((dst, self._plan([c for c in conns if rank[c[0].name] < rank[dst.name]])))
            self.later.append((dst, self._plan([c for c in conns if rank[c[0].name] >= rank[dst.name]])))
            self.every.append((dst, self._plan(conns)))

    @staticmethod
    def _plan(conns: list) -> list:
        """``[(input type, value references, [(source values, type, index)])]``, one entry per type."""
        groups: dict = {}
        for src, (typ, idx), var in conns:
            vrs, sources = groups.setdefault("Integer" if var.type == "Enumeration" else var.type, ([], []))
            vrs.append(var.valueReference)
            sources.append((src.values, typ, idx))
        return [[vt, vrs, sources] for vt, (vrs, sources) in groups.items()]

    @staticmethod
    def _set(dst: _Slave, plan: list, t: float) -> None:
        for entry in plan:
            vt, vrs, sources = entry[:3]
            if len(entry) == 3 or entry[3][0] is not dst.fmu:     # the prepared set call (_prepared_set)
                entry[3:] = [(dst.fmu, _prepared_set(dst.fmu, vt, vrs))]
            put = entry[3][1]
            vals = [values[typ][idx] for values, typ, idx in sources]
            if vt == "Real":
                dst.call("setting inputs", t, put, vals)
            elif vt == "Integer":
                dst.call("setting inputs", t, put, [int(v) for v in vals])
            else:
                dst.call("setting inputs", t, put, [bool(v) for v in vals])

    def gauss_seidel(self, t: float) -> None:
        """In evaluation order: set the inputs driven by earlier components, read the outputs;
        then set the inputs driven by later ones (with their values at ``t``)."""
        for dst, plan in self.earlier:
            self._set(dst, plan, t)
            dst.read(t)
        for dst, plan in self.later:
            self._set(dst, plan, t)

    def jacobi(self, t: float) -> None:
        """Read every component's outputs, then set every input."""
        for s in self.slaves:
            s.read(t)
        for dst, plan in self.every:
            self._set(dst, plan, t)


class _Signals:
    """The ``[[inputs]]`` signals of a run: at every t_k their values are set on their FMUs (one set call per
    FMU and type), before anything is read there; :attr:`values` holds the values applied last, as floats, for
    the recorder (a signal-driven input is recorded as the value the master applied)."""

    def __init__(self, system: ResolvedSystem, slaves: dict):
        self.inputs = list(system.inputs)
        self.index = {(ri.component, ri.variable.name): j for j, ri in enumerate(self.inputs)}
        self.values: dict[str, list] = {"Real": [float(ri.base) for ri in self.inputs]}
        groups: dict = {}
        for j, ri in enumerate(self.inputs):
            t = "Integer" if ri.variable.type == "Enumeration" else ri.variable.type
            groups.setdefault((ri.component, t), []).append(j)
        self.plan = [(slaves[comp], t, [self.inputs[j].variable.valueReference for j in js], js)
                     for (comp, t), js in groups.items()]

    def apply(self, k: int, t: float) -> None:
        if not self.inputs:
            return
        now = [ri.value_at(k, t) for ri in self.inputs]
        self.values["Real"] = [float(v) for v in now]
        for s, typ, vrs, js in self.plan:
            vals = [now[j] for j in js]
            if typ == "Real":
                s.call("setting input signals", t, s.fmu.setReal, vrs, vals)
            elif typ == "Integer":
                s.call("setting input signals", t, s.fmu.setInteger, vrs, vals)
            else:
                s.call("setting input signals", t, s.fmu.setBoolean, vrs, vals)


class _Recorder:
    """The recorded communication points, in a table preallocated for the whole run.

    A point is recorded every ``record_every`` steps, at the last point and where a guard
    fires. ``n`` counts the complete rows: a :class:`~orchestrator.results.CsvStream` reads
    ``times[:n]`` and ``table[:n]`` from another thread while the run goes.
    """

    def __init__(self, system: ResolvedSystem, slaves: dict, n_steps: int, every: int, signals=None):
        self.columns = [col for col, _, _ in system.record]
        index = signals.index if signals is not None else {}
        self.plan = [(signals, "Real", index[(comp, var.name)]) if (comp, var.name) in index
                     else (slaves[comp], *slaves[comp].add_read(var)) for _, comp, var in system.record]
        self.table = np.empty((n_steps // every + 2, len(self.plan)), dtype=float)
        self.times: list = []
        self.n = 0

    def record(self, t: float) -> None:
        self.table[self.n] = [s.values[typ][idx] for s, typ, idx in self.plan]
        self.times.append(t)
        self.n += 1

    def values(self) -> dict:
        rows = self.table[:self.n]
        return {col: rows[:, j].copy() for j, col in enumerate(self.columns)}


class _Guards:
    """The configured guards: an output leaving [min, max] stops the run."""

    def __init__(self, system: ResolvedSystem, slaves: dict):
        self.plan = [(g, slaves[comp], slaves[comp].add_read(var), var) for g, comp, var in system.guards]

    def check(self, t: float) -> tuple[str, str] | None:
        """``(outcome, message)`` of the first guard violated at ``t``, or None; ``outcome`` is the
        guard's: ``"stop"`` (a guard event) or ``"done"`` (the run reached its goal)."""
        for g, s, (typ, idx), var in self.plan:
            x = s.values[typ][idx]
            low, high = g.min is not None and x < g.min, g.max is not None and x > g.max
            if low or high:
                if g.outcome == "done":
                    return "done", f"{g.description or f'{s.name}.{var.name} = {x:.6g}'} at t = {t:.6g} s"
                bound = f">= {g.min:g}" if low else f"<= {g.max:g}"
                label = f"{g.description} " if g.description else ""
                return "stop", (f"guard {label}({s.name}.{var.name} {bound}) violated at t = {t:.6g} s: "
                                f"{var.name} = {x:.6g}")
        return None


@dataclass
class _Outcome:
    """How a run ended: ``status`` and ``message`` of the result, ``stopped_by`` for a stop request."""

    status: int
    message: str
    t_stop: float | None = None
    stopped_by: str | None = None


class _Live:
    """The state of a run in progress, as a watchdog thread reads it (:meth:`Master.partial_result`)."""

    def __init__(self, info: dict, workdir: Path):
        self.info = info
        self.workdir = workdir                  # the FMUs unpacked for the run (removed at its end)
        self.started = _time.perf_counter()
        self.phase = "loading the FMUs"
        self.recorder: _Recorder | None = None
        self.t = None
        self.calling: _Slave | None = None     # the FMU inside fmi2DoStep, None while exchanging values

    def where(self) -> str:
        """Where the run is, in words: ``in plant's fmi2DoStep from t = 0.1 s``, ``while ...``."""
        if self.phase != "stepping":
            return f"while {self.phase}"
        if self.calling is not None:
            return f"in {self.calling.name}'s fmi2DoStep from t = {self.t:.6g} s"
        return f"while exchanging values at t = {self.t:.6g} s"


class Master:
    """Fixed-step master for a checked system.

    Parameters
    ----------
    system : ResolvedSystem or SystemConfig or path or None
        What to run; anything but a ResolvedSystem is loaded and checked first
        (raising :class:`~orchestrator.config.ConfigError`).
    """

    def __init__(self, system, fmus=None):
        if not isinstance(system, ResolvedSystem):
            system = resolve_system(load_config(system))
        self.system = system
        self.config: SystemConfig = system.config
        self.live: _Live | None = None
        #: where the FMUs come from: None loads (unpacks) them for every run and frees them at its end;
        #: a pool (``load(component, workdir) -> _Slave``, ``release(slave)``) keeps them loaded across
        #: runs and hands them back instantiated after fmi2Reset (:class:`orchestrator.sweep.FMUPool`)
        self.fmus = fmus

    def run(self, progress=None, *, sink=None, watch=None) -> SimulationResult:
        """Run the co-simulation: load the FMUs, initialize them, step, free them.

        Parameters
        ----------
        progress : callable(k, K) or None
            Called every 50 steps with the step index and the number of steps.
        sink : orchestrator.results.CsvStream, optional
            Attached to the recorded points, which it writes while the run goes; flushed at the
            end, before the FMUs are freed.
        watch : object with the attributes ``reason`` and ``why``, optional
            A stop request (:class:`orchestrator.supervise.Supervisor`): when ``watch.reason`` is
            not None at a communication point, the run stops there, once it is recorded.

        Returns
        -------
        SimulationResult
            Never raises for failures inside the run: they end up in ``status``
            and ``message``.
        """
        workdir = Path(tempfile.mkdtemp(prefix="ga-walker-run-"))
        live = self.live = _Live(self._info(), workdir)
        slaves: dict[str, _Slave] = {}
        sim = self.config.simulation
        try:
            for name in self.system.order:
                comp = self.system.components[name]
                slaves[name] = _Slave(comp, workdir) if self.fmus is None else self.fmus.load(comp, workdir)
            # the read lists, in this order: connection sources, recorded variables, guards
            exchange = _Exchange(self.system, slaves)
            signals = _Signals(self.system, slaves)
            live.recorder = _Recorder(self.system, slaves, sim.n_steps, sim.record_every, signals)
            guards = _Guards(self.system, slaves)
            if sink is not None:
                sink.attach(live.recorder)
            live.phase = "initializing the FMUs"
            self._initialize(slaves, sim.start_time)
            live.info["parameters"] = self._read_parameters(slaves)
            outcome = self._steps(exchange, guards, progress, watch, signals)
        except FMUFailure as e:  # loading or initialization
            outcome = _Outcome(-1, f"initialization failed: {e}", e.t)
        except KeyboardInterrupt:  # Ctrl-C without a supervisor
            outcome = self._stopped("SIGINT", "interrupted by the user (SIGINT)")
        finally:
            if sink is not None:
                sink.flush()
            live.phase = "freeing the FMUs"
            for s in slaves.values():
                if self.fmus is None:
                    s.free()
                else:
                    self.fmus.release(s)
            shutil.rmtree(workdir, ignore_errors=True)
        return self._result(outcome)

    def partial_result(self, reason: str, why: str) -> SimulationResult:
        """The result so far of the run in progress, which is stuck (for a watchdog thread).

        Used when a stop was requested (``reason``, ``why`` as for ``watch`` in :meth:`run`) and
        the run did not reach the next communication point in time: the recorded points are
        kept; the FMUs cannot be freed, their unpacked files are removed (a loaded library
        stays mapped).
        """
        if self.live is not None:
            shutil.rmtree(self.live.workdir, ignore_errors=True)
        where = self.live.where() if self.live is not None else "before the start"
        return self._result(self._stopped(reason, f"{why}; the run was abandoned {where}"))

    def plant_start(self) -> dict:
        """The plant's start of the initialization sequence: ``{(plant, variable name): value}``.

        Only the reference component is loaded, instantiated and initialized (to read its
        ``q_ref[i]``, ``qd_ref[i]`` at t0), then freed; without a reference the plant's own start
        values are used. The perturbation is added. For the SSP export, so that a master that
        knows nothing of the sequence (libcosim) starts from the same state.

        Raises
        ------
        FMUFailure
            When the reference cannot be loaded or initialized.
        """
        init = self.config.initialization
        if self.system.start_vars is None or init.plant is None:
            return {}
        if init.reference is None or self.system.reference_vars is None:
            return {(init.plant, var.name): value for var, value in self._plant_starts()}
        t0 = self.config.simulation.start_time
        workdir = Path(tempfile.mkdtemp(prefix="ga-walker-start-"))
        ref = None
        try:
            ref = _Slave(self.system.components[init.reference], workdir)
            self._instantiate(ref, t0)
            self._enter_and_exit_initialization(ref, t0)
            return {(init.plant, var.name): value for var, value in self._plant_starts(ref, t0)}
        finally:
            if ref is not None:
                ref.free()
            shutil.rmtree(workdir, ignore_errors=True)

    # -- the steps ------------------------------------------------------------------------

    def _steps(self, exchange: _Exchange, guards: _Guards, progress, watch,
               signals: _Signals | None = None) -> _Outcome:
        """Communication points k = 0..K: the input signals' values at t_k set, exchange at t_k, check the
        guards, record, then every FMU steps to t_k+1 (unless a stop was requested)."""
        sim = self.config.simulation
        t0, h, K, every = sim.start_time, sim.step_size, sim.n_steps, sim.record_every
        live, rec = self.live, self.live.recorder
        exchange_at = exchange.jacobi if sim.ordering == "jacobi" else exchange.gauss_seidel
        live.phase = "stepping"
        started = _time.perf_counter()
        try:
            for k in range(K + 1):
                t = live.t = t0 + k * h
                try:
                    if signals is not None:
                        signals.apply(k, t)         # before anything is read at t_k, in either ordering
                    if k == 0:
                        exchange.gauss_seidel(t)    # the consistent initial exchange, under Jacobi too
                    else:
                        exchange_at(t)
                except FMUFailure as e:
                    return _Outcome(-1, str(e), e.t)
                fired = guards.check(t)
                if fired is not None or k % every == 0 or k == K:
                    rec.record(t)
                if fired is not None:
                    outcome, why = fired
                    return _Outcome(0, why) if outcome == "done" else _Outcome(1, why, t)
                if progress is not None and (k % 50 == 0 or k == K):
                    progress(k, K)
                if k == K:
                    break
                if watch is not None and watch.reason is not None:
                    return self._stopped(watch.reason, watch.why)
                try:
                    for s in exchange.slaves:
                        live.calling = s
                        s.call(f"fmi2DoStep from t = {t:.6g} s with h = {h:g} s", t, s.fmu.doStep, t, h)
                    live.calling = None
                except FMUFailure as e:
                    return _Outcome(-1, str(e), e.t)
            return _Outcome(0, f"reached the stop time t = {t0 + K * h:.6g} s ({K} steps of h = {h:g} s)")
        finally:
            live.info["wall_time_stepping"] = _time.perf_counter() - started

    def _stopped(self, reason: str, why: str) -> _Outcome:
        rec = self.live.recorder if self.live is not None else None
        last = rec.times[-1] if rec is not None and rec.times else self.config.simulation.start_time
        return _Outcome(STOPPED, f"{why}: stopped after t = {last:.6g} s (the last good communication point)",
                        last, reason)

    def _info(self) -> dict:
        sys_, sim = self.system, self.config.simulation
        return {"start_time": sim.start_time, "stop_time": sim.stop_time, "step_size": sim.step_size,
                "n_steps": sim.n_steps, "ordering": sim.ordering, "order": list(sys_.order), "n_links": sys_.n_links,
                "warnings": list(sys_.warnings), "fmus": {n: str(c.path) for n, c in sys_.components.items()}}

    def _result(self, outcome: _Outcome) -> SimulationResult:
        live, t0 = self.live, self.config.simulation.start_time
        info = live.info
        rec = live.recorder
        times = np.array(rec.times if rec is not None else [], dtype=float)
        values = rec.values() if rec is not None else {col: np.empty(0) for col, _, _ in self.system.record}
        wall = _time.perf_counter() - live.started
        info["wall_time"] = wall
        info.setdefault("wall_time_stepping", None)
        info["real_time_factor"] = (times[-1] - t0 if len(times) else 0.0) / wall if wall > 0 else None
        if outcome.stopped_by is not None:
            info["stopped_by"] = outcome.stopped_by
        columns = {col: f"{comp}.{var.name}" for col, comp, var in self.system.record}
        return SimulationResult(time=times, values=values, status=outcome.status, message=outcome.message,
                                t_stop=outcome.t_stop, columns=columns, info=info)

    # -- initialization ----------------------------------------------------------------------

    def _initialize(self, slaves: dict, t0: float):
        """Steps 1 to 4 of the initialization sequence (see the module's docstring)."""
        sys_, init = self.system, self.config.initialization
        for s in slaves.values():
            self._instantiate(s, t0)
        done = set()
        if init.plant is not None and sys_.start_vars is not None:
            ref = None
            if init.reference is not None and sys_.reference_vars is not None:
                ref = slaves[init.reference]
                self._enter_and_exit_initialization(ref, t0)
                done.add(init.reference)
            for var, value in self._plant_starts(ref, t0):
                if not math.isfinite(value):
                    raise FMUFailure(f"initialization: the start {init.plant}.{var.name} = {value} is not finite", t0)
                slaves[init.plant].set_value(var, value, t0)
            self._enter_and_exit_initialization(slaves[init.plant], t0)
            done.add(init.plant)
        for name in sys_.order:
            if name not in done:
                self._enter_and_exit_initialization(slaves[name], t0)

    def _instantiate(self, s: _Slave, t0: float) -> None:
        """``fmi2Instantiate`` (not for a pooled instance, reset already), ``fmi2SetupExperiment(t0)``
        and the configured start values."""
        if not s.instantiated:
            try:
                s.fmu.instantiate(callbacks=s._callbacks, loggingOn=True)
            except Exception as e:
                raise FMUFailure(f"{s.name}: fmi2Instantiate failed: {e}; FMU log: {s.log_tail()}", t0) from None
            s.instantiated = True
        s.call("fmi2SetupExperiment", t0, s.fmu.setupExperiment, None, t0, None)
        for var, value in self.system.parameters[s.name]:
            s.set_value(var, value, t0)

    @staticmethod
    def _enter_and_exit_initialization(s: _Slave, t0: float) -> None:
        s.call("fmi2EnterInitializationMode", t0, s.fmu.enterInitializationMode)
        s.call("fmi2ExitInitializationMode", t0, s.fmu.exitInitializationMode)

    def _plant_starts(self, ref: _Slave | None = None, t0: float = 0.0) -> list:
        """``[(variable, value)]`` for the plant's ``q_start[i]``, ``qd_start[i]``: the initialized
        reference's ``q_ref[i]``, ``qd_ref[i]`` at t0 (or, without ``ref``, the plant's own start
        values), plus the perturbation."""
        sys_, init = self.system, self.config.initialization
        if ref is not None:
            starts = [ref.call("reading the reference start", t0, ref.fmu.getReal,
                               [qv.valueReference, qdv.valueReference]) for qv, qdv in sys_.reference_vars]
        else:
            overrides = {id(var): val for var, val in sys_.parameters[init.plant]}
            starts = [[float(overrides.get(id(v), v.start or 0.0)) if v is not None else 0.0 for v in pair]
                      for pair in sys_.start_vars]
        out = []
        for i, pair in enumerate(sys_.start_vars):
            for j, base in enumerate(("q", "qd")):
                if pair[j] is not None:
                    out.append((pair[j], starts[i][j] + init.perturbation.get(f"{base}[{i + 1}]", 0.0)))
        return out

    def _read_parameters(self, slaves: dict) -> dict:
        """Link lengths l[i] of the plant (for drawing), read from the FMU after initialization."""
        out: dict = {}
        found = self.system.link_length_vars()
        if found is None or found[0] not in slaves:
            return out
        plant, lengths = found
        s = slaves[plant]
        try:
            out["link_lengths"] = list(s.fmu.getReal([v.valueReference for v in lengths]))
        except Exception:
            pass
        comp = self.system.components[plant]
        masses = [comp.find(f"m[{i}]") for i in range(1, len(lengths) + 1)] + [comp.find("m_hip")]
        if all(m is not None and m.type == "Real" for m in masses[:-1]):
            try:          # the walker's mass, for the cost of transport
                vals = s.fmu.getReal([m.valueReference for m in masses if m is not None and m.type == "Real"])
                out["total_mass"] = float(sum(vals))
            except Exception:
                pass
        mu = self.system.components[plant].find("mu")    # the friction coefficient of the contact check
        if mu is not None and mu.type == "Real" and mu.causality == "parameter":
            try:
                out["mu"] = float(s.fmu.getReal([mu.valueReference])[0])
            except Exception:
                pass
        slope = self.system.components[plant].find("slope")   # the ground, for the swing foot's height
        if slope is not None and slope.type == "Real" and slope.causality == "parameter":
            try:
                out["slope"] = float(s.fmu.getReal([slope.valueReference])[0])
            except Exception:
                pass
        return out


def run_system(config=None, progress=None) -> SimulationResult:
    """Load, check and run a system (see :class:`Master`)."""
    return Master(config).run(progress=progress)
