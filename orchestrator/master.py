"""The co-simulation master: fixed-step co-simulation over fmpy's ``FMU2Slave`` (FMI 2.0) and
``FMU3Slave`` (FMI 3.0, scalar Float64/Int32/Boolean/String variables).

Time grid
    t_k = t0 + k*h for k = 0..K, K = ceil((t_stop - t0)/h); t_k is computed
    from k, never accumulated.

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
    with ``status`` and ``message`` as in ``scipy.integrate.solve_ivp``.
"""

from __future__ import annotations

import math
import re
import shutil
import tempfile
import time as _time
from collections import deque
from pathlib import Path

import numpy as np

from .check import ResolvedSystem, resolve_system
from .config import SystemConfig, load_config
from .results import SimulationResult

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

    def read(self, t: float):
        """Read every listed output; raise FMUFailure on a non-finite Real."""
        if self.reads["Real"]:
            vals = self.call("reading outputs", t, self.fmu.getReal, self.reads["Real"])
            for j, x in ([] if all(map(math.isfinite, vals)) else enumerate(vals)):
                if not math.isfinite(x):
                    raise FMUFailure(f"non-finite output {self.name}.{self.read_names['Real'][j]} = {x} "
                                     f"at t = {t:.6g} s", t)
            self.values["Real"] = vals
        if self.reads["Integer"]:
            self.values["Integer"] = self.call("reading outputs", t, self.fmu.getInteger, self.reads["Integer"])
        if self.reads["Boolean"]:
            self.values["Boolean"] = [float(b) for b in
                                      self.call("reading outputs", t, self.fmu.getBoolean, self.reads["Boolean"])]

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


class Master:
    """Fixed-step master for a checked system.

    Parameters
    ----------
    system : ResolvedSystem or SystemConfig or path or None
        What to run; anything but a ResolvedSystem is loaded and checked first
        (raising :class:`~orchestrator.config.ConfigError`).
    """

    def __init__(self, system):
        if not isinstance(system, ResolvedSystem):
            system = resolve_system(load_config(system))
        self.system = system
        self.config: SystemConfig = system.config

    def run(self, progress=None) -> SimulationResult:
        """Run the co-simulation.

        Parameters
        ----------
        progress : callable(k, K) or None
            Called every few steps with the step index and the number of steps.

        Returns
        -------
        SimulationResult
            Never raises for failures inside the run: they end up in ``status``
            and ``message``.
        """
        sys_ = self.system
        sim = self.config.simulation
        t0, h, K = sim.start_time, sim.step_size, sim.n_steps
        jacobi = sim.ordering == "jacobi"
        workdir = Path(tempfile.mkdtemp(prefix="ga-walker-run-"))
        slaves: dict[str, _Slave] = {}
        times: list[float] = []
        table = None
        n_rec = 0
        status, message, t_stop = 0, "", None
        info = {"start_time": t0, "stop_time": sim.stop_time, "step_size": h, "n_steps": K,
                "ordering": sim.ordering, "order": list(sys_.order), "n_links": sys_.n_links,
                "warnings": list(sys_.warnings), "fmus": {n: str(c.path) for n, c in sys_.components.items()}}
        wall0 = _time.perf_counter()
        try:
            for name in sys_.order:
                slaves[name] = _Slave(sys_.components[name], workdir)
            # What is read at every t_k: connection sources, recorded variables, guards.
            conn_plan = []  # (src slave, (type, idx), dst slave, dst var)
            for c in sys_.connections:
                pos = slaves[c.source].add_read(c.source_var)
                conn_plan.append((slaves[c.source], pos, slaves[c.target], c.target_var))
            rec_plan = [(slaves[comp].add_read(var), slaves[comp]) for _, comp, var in sys_.record]
            guard_plan = [(g, slaves[comp], slaves[comp].add_read(var), var) for g, comp, var in sys_.guards]
            by_target: dict[str, list] = {n: [] for n in slaves}
            for entry in conn_plan:
                by_target[entry[2].name].append(entry)
            rank = {n: i for i, n in enumerate(sys_.order)}

            self._initialize(slaves, t0)
            info["parameters"] = self._read_parameters(slaves)

            plans: dict = {}  # (target, only_before, only_after) -> [(type, vrs, sources)], built once

            def plan_of(target: str, only_before: bool, only_after: bool):
                groups: dict[str, tuple[list, list]] = {}
                for src, (typ, idx), dst, var in by_target[target]:
                    earlier = rank[src.name] < rank[target]
                    if (only_before and not earlier) or (only_after and earlier):
                        continue
                    vt = "Integer" if var.type == "Enumeration" else var.type
                    g = groups.setdefault(vt, ([], []))
                    g[0].append(var.valueReference)
                    g[1].append((src.values, typ, idx))
                return [(vt, vrs, srcs) for vt, (vrs, srcs) in groups.items()]

            def set_inputs(target: str, only_before: bool, only_after: bool, t: float):
                key = (target, only_before, only_after)
                plan = plans.get(key)
                if plan is None:
                    plan = plans[key] = plan_of(target, only_before, only_after)
                dst = slaves[target]
                for vt, vrs, srcs in plan:
                    vals = [values[typ][idx] for values, typ, idx in srcs]
                    if vt == "Real":
                        dst.call("setting inputs", t, dst.fmu.setReal, vrs, vals)
                    elif vt == "Integer":
                        dst.call("setting inputs", t, dst.fmu.setInteger, vrs, [int(v) for v in vals])
                    else:
                        dst.call("setting inputs", t, dst.fmu.setBoolean, vrs, [bool(v) for v in vals])

            def exchange_gauss_seidel(t: float):
                for name in sys_.order:
                    set_inputs(name, True, False, t)
                    slaves[name].read(t)
                for name in sys_.order:
                    set_inputs(name, False, True, t)

            def exchange_jacobi(t: float):
                for name in sys_.order:
                    slaves[name].read(t)
                for name in sys_.order:
                    set_inputs(name, False, False, t)

            every = sim.record_every
            n_cols = len(rec_plan)
            table = np.empty((K // every + 2, n_cols), dtype=float)  # preallocated: no growth per step
            n_rec = 0
            for k in range(K + 1):
                t = t0 + k * h
                try:
                    if jacobi and k > 0:
                        exchange_jacobi(t)
                    else:
                        exchange_gauss_seidel(t)
                except FMUFailure as e:
                    status, message, t_stop = -1, str(e), e.t
                    break
                row = [s.values[typ][idx] for (typ, idx), s in rec_plan]
                fired = None
                for g, s, (typ, idx), var in guard_plan:
                    x = s.values[typ][idx]
                    if (g.min is not None and x < g.min) or (g.max is not None and x > g.max):
                        fired = (g, s, var, x)
                        break
                if fired is not None or k % every == 0 or k == K:
                    times.append(t)
                    table[n_rec] = row
                    n_rec += 1
                if fired is not None:
                    g, s, var, x = fired
                    bound = f">= {g.min:g}" if (g.min is not None and x < g.min) else f"<= {g.max:g}"
                    label = f"{g.description} " if g.description else ""
                    status, t_stop = 1, t
                    message = (f"guard {label}({s.name}.{var.name} {bound}) violated at t = {t:.6g} s: "
                               f"{var.name} = {x:.6g}")
                    break
                if progress is not None and (k % 50 == 0 or k == K):
                    progress(k, K)
                if k == K:
                    break
                try:
                    for name in sys_.order:
                        s = slaves[name]
                        s.call(f"fmi2DoStep from t = {t:.6g} s with h = {h:g} s", t, s.fmu.doStep, t, h)
                except FMUFailure as e:
                    status, message, t_stop = -1, str(e), e.t
                    break
            if status == 0:
                message = f"reached the stop time t = {t0 + K * h:.6g} s ({K} steps of h = {h:g} s)"
        except FMUFailure as e:  # during initialization
            status, message, t_stop = -1, f"initialization failed: {e}", e.t
        except KeyboardInterrupt:
            t_stop = times[-1] if times else sim.start_time
            status, message = -1, f"interrupted by the user after t = {t_stop:.6g} s"
        finally:
            for s in slaves.values():
                s.free()
            shutil.rmtree(workdir, ignore_errors=True)
        wall = _time.perf_counter() - wall0
        arr = table[:n_rec] if table is not None else np.empty((0, len(sys_.record)))
        values = {col: arr[:, j].copy() for j, (col, _, _) in enumerate(sys_.record)}
        info["wall_time"] = wall
        simulated = (times[-1] - t0) if times else 0.0
        info["real_time_factor"] = simulated / wall if wall > 0 else None
        columns = {col: f"{comp}.{var.name}" for col, comp, var in sys_.record}
        return SimulationResult(time=np.array(times, dtype=float), values=values, status=status, message=message,
                                t_stop=t_stop, columns=columns, info=info)

    # -- initialization ----------------------------------------------------------------------

    def _initialize(self, slaves: dict, t0: float):
        sys_ = self.system
        init = self.config.initialization
        stop = self.config.simulation.stop_time
        for name, s in slaves.items():
            try:
                s.fmu.instantiate(callbacks=s._callbacks, loggingOn=True)
            except Exception as e:
                raise FMUFailure(f"{name}: fmi2Instantiate failed: {e}; FMU log: {s.log_tail()}", t0) from None
            s.instantiated = True
            s.call("fmi2SetupExperiment", t0, s.fmu.setupExperiment, None, t0, None)
            for var, value in sys_.parameters[name]:
                s.set_value(var, value, t0)
        done = set()

        def initialize(name):
            s = slaves[name]
            s.call("fmi2EnterInitializationMode", t0, s.fmu.enterInitializationMode)
            s.call("fmi2ExitInitializationMode", t0, s.fmu.exitInitializationMode)
            done.add(name)

        plant = init.plant if sys_.start_vars is not None else None
        if plant is not None:
            starts = []
            if init.reference is not None and sys_.reference_vars is not None:
                ref = slaves[init.reference]
                initialize(init.reference)
                for qv, qdv in sys_.reference_vars:
                    q, qd = ref.call("reading the reference start", t0, ref.fmu.getReal,
                                     [qv.valueReference, qdv.valueReference])
                    starts.append([q, qd])
            else:
                overrides = {id(var): val for var, val in sys_.parameters[plant]}
                for pair in sys_.start_vars:
                    starts.append([float(overrides.get(id(v), v.start or 0.0)) if v is not None else 0.0
                                   for v in pair])
            for i, pair in enumerate(sys_.start_vars):
                for j, base in enumerate(("q", "qd")):
                    starts[i][j] += init.perturbation.get(f"{base}[{i + 1}]", 0.0)
                    if pair[j] is not None:
                        if not math.isfinite(starts[i][j]):
                            raise FMUFailure(f"initialization: the start {plant}.{pair[j].name} = {starts[i][j]} "
                                             "is not finite", t0)
                        slaves[plant].set_value(pair[j], starts[i][j], t0)
            initialize(plant)
        for name in sys_.order:
            if name not in done:
                initialize(name)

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
        mu = self.system.components[plant].find("mu")    # the friction coefficient of the contact check
        if mu is not None and mu.type == "Real" and mu.causality == "parameter":
            try:
                out["mu"] = float(s.fmu.getReal([mu.valueReference])[0])
            except Exception:
                pass
        return out


def run_system(config=None, progress=None) -> SimulationResult:
    """Load, check and run a system (see :class:`Master`)."""
    return Master(config).run(progress=progress)
