"""Run a system with libcosim (Open Simulation Platform) through libcosimpy.

A second, independent master for our FMUs: libcosim loads the system's ``.ssp``
(written by :func:`orchestrator.api.export_ssp` when a TOML configuration is
given) and co-simulates it with its fixed-step algorithm; the recorded variables
come back as an :class:`orchestrator.results.SimulationResult`, the same object
``orchestrator.simulate`` returns, so results files, summaries and plots work alike.

What libcosim does (libcosim ``fixed_step_algorithm`` and ``slave_simulator``,
checked against our Jacobi mode to 1e-9 rad in ``tests/test_libcosim.py``)
    *Initialization*: every FMU gets ``fmi2SetupExperiment`` and
    ``fmi2EnterInitializationMode``; then, as many times as there are FMUs, every
    FMU's pending inputs and parameter values are set and its outputs read, and
    the connections are transferred; then ``fmi2ExitInitializationMode`` for every
    FMU, outputs read, connections transferred. libcosim knows nothing of our
    sequence (controller first, plant start = q_ref(t0) + perturbation): the
    export performs it and writes the resulting ``q_start``, ``qd_start`` into the
    plant's parameter set, so both masters start from the same state. After
    initialization the controller's inputs hold q(t0) and the plant's inputs hold
    tau(t0, q(t0)): the first step is consistent, like our k = 0 exchange.

    *Each step* (Jacobi): every FMU (in parallel worker threads) has its pending
    inputs set, does ``fmi2DoStep(t_k, h)`` and has its outputs read; then every
    connection is transferred. The controller's outputs are thus read after its
    step with the inputs of t_k: tau_k+1 = tau(t_k+1, q(t_k)), one step late --
    exactly our ``ordering = "jacobi"``. libcosim does not use the ModelStructure
    to order a direct-feedthrough FMU after its source (no Gauss-Seidel option in
    the fixed-step algorithm), so its results differ from our default Gauss-Seidel
    ordering by O(h).

    *Time* is integer nanoseconds: t_k = k * h_ns, passed to the FMU as
    ``t_k * 1e-9`` and ``h = t_k+1 - t_k`` in doubles (so h varies by a few ulps);
    ``h`` must be a whole number of nanoseconds.

Stops: an FMU step that fails (discard/error/fatal) stops libcosim's step; a
non-finite recorded output or a guard of the configuration stops the run here.
An FMU that fails during *initialization* would abort the process inside libcosim
(an uncaught exception in its worker thread), so the system is first initialized
once with our own master (:func:`_preflight`) and such a failure is reported
without starting libcosim.
Results keep every point up to the last good one; the message quotes libcosim's
error and the FMU's logged error.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time as _time
from ctypes import POINTER, c_double, c_int, c_int64, c_size_t, c_uint32
from pathlib import Path

import numpy as np

from .config import ConfigError, SystemConfig, load_config
from .results import SimulationResult

__all__ = ["run_libcosim", "libcosim_available", "LibcosimError", "main"]


class LibcosimError(RuntimeError):
    """libcosim could not load or start the system (not a failure during the run)."""


def libcosim_available() -> bool:
    """True when libcosimpy (and its bundled libcosimc) can be imported."""
    try:
        from libcosimpy._internal import libcosimc
        libcosimc()
    except Exception:
        return False
    return True


class _LogCapture:
    """Capture file descriptors 1 and 2 while a block runs (libcosim logs to stdout, FMUs via libcosim).

    The text is kept in :attr:`text` and, with ``echo``, copied to stderr afterwards.
    """

    def __init__(self, echo: bool = True):
        self.echo = echo
        self.text = ""

    def __enter__(self):
        sys.stdout.flush()
        sys.stderr.flush()
        self._file = tempfile.TemporaryFile(mode="w+b")
        self._saved = (os.dup(1), os.dup(2))
        os.dup2(self._file.fileno(), 1)
        os.dup2(self._file.fileno(), 2)
        return self

    def __exit__(self, *exc):
        _fflush()
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(self._saved[0], 1)
        os.dup2(self._saved[1], 2)
        for fd in self._saved:
            os.close(fd)
        self._file.seek(0)
        self.text += self._file.read().decode("utf-8", "replace")
        self._file.close()
        if self.echo and self.text:
            sys.stderr.write(self.text)
            sys.stderr.flush()
        return False

    def errors(self, n: int = 3) -> str:
        lines = [ln.split("]", 2)[-1].strip() if ln.startswith("[") else ln.strip()
                 for ln in self.text.splitlines() if "[error]" in ln or "[fatal]" in ln]
        return "; ".join(lines[-n:])


def _fflush():
    try:
        import ctypes
        ctypes.CDLL(None).fflush(None)
    except Exception:  # pragma: no cover
        pass


def _samples(observer_ptr, slave: int, vr: int, count: int, integer: bool = False):
    """(steps, values) of a time-series observer (libcosimpy 0.0.6 drops the step-0 sample)."""
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy._internal import libcosimc, wrap_function

    ctype = c_int if integer else c_double
    fn = wrap_function(lib=libcosimc(),
                       funcname="cosim_observer_slave_get_integer_samples" if integer
                       else "cosim_observer_slave_get_real_samples",
                       argtypes=[POINTER(CosimObserver), c_int, c_uint32, c_int64, c_size_t, ctype * count,
                                 c_int64 * count, c_int64 * count],
                       restype=c_int64)
    values, steps, times = (ctype * count)(), (c_int64 * count)(), (c_int64 * count)()
    got = fn(observer_ptr, slave, vr, 0, count, values, steps, times)
    if got < 0:
        return [], []
    return list(steps[:got]), list(values[:got])


def run_libcosim(system=None, *, step_size=None, stop_time=None, parameters=None, echo_log: bool = True,
                 log_level: str = "warning", progress=None) -> SimulationResult:
    """Co-simulate a system with libcosim's fixed-step (Jacobi) algorithm.

    Parameters
    ----------
    system : None, path (.ssp or .toml), mapping or SystemConfig
        An ``.ssp`` runs as it is; anything else is exported to a temporary ``.ssp``
        first (:func:`orchestrator.api.export_ssp`, which performs our
        initialization sequence). None: the embedded 4-link default scenario.
    step_size, stop_time : float, optional
        Overrides (h must be a whole number of nanoseconds).
    parameters : mapping, optional
        ``"component.variable" -> value`` start-value overrides (not for an ``.ssp``).
    echo_log : bool
        Copy libcosim's log (and the FMUs' messages) to stderr after the run.
    log_level : {"trace", "debug", "info", "warning", "error", "fatal"}
        libcosim's log level.
    progress : callable(k, K), optional

    Returns
    -------
    SimulationResult
        The configuration's recorded variables (by default every output, columns named
        as by our master) at t_k = t0 + k*h; ``status`` 0 done, 1 guard, -1 failure,
        with every point up to the last good one.

    Raises
    ------
    ConfigError
        A bad configuration (as ``ga-walker run`` reports it) or a step size that is not
        a whole number of nanoseconds.
    LibcosimError
        libcosimpy missing, or libcosim refusing to load the ``.ssp``.
    """
    from .check import resolve_system
    from .api import export_ssp

    if not libcosim_available():
        raise LibcosimError("libcosimpy is not installed (pip install libcosimpy)")
    lib = _Lib()
    tmpdir = None
    is_ssp = isinstance(system, (str, Path)) and Path(system).suffix.lower() == ".ssp"
    if is_ssp:
        if parameters:
            raise ConfigError("parameter overrides cannot be applied to an .ssp run by libcosim: export the "
                              "configuration with them instead")
        ssp = Path(system)
        cfg = load_config(ssp)
        if step_size is not None or stop_time is not None:
            cfg = cfg.with_overrides(step_size=step_size, stop_time=stop_time)
    else:
        cfg = load_config(system)
        _check_ns(step_size if step_size is not None else cfg.simulation.step_size)
        # libcosim's only algorithm is Jacobi: export the system for it (a sampled-data controller
        # then gets input_delay = 1, see orchestrator.check)
        cfg = cfg.with_overrides(step_size=step_size, stop_time=stop_time, parameters=parameters,
                                 ordering="jacobi")
        tmpdir = tempfile.TemporaryDirectory(prefix="ga-walker-libcosim-")
        ssp = export_ssp(cfg, Path(tmpdir.name) / "system.ssp")
        cfg = load_config(ssp)
    try:
        return _run(cfg, ssp, resolve_system, echo_log, log_level, progress, lib)
    finally:
        if tmpdir is not None:
            tmpdir.cleanup()


def _check_ns(h) -> int:
    """``h`` in integer nanoseconds (libcosim's clock), or ConfigError."""
    h_ns = round(h * 1e9)
    if h_ns < 1 or abs(h_ns - h * 1e9) > 1e-6 * max(1.0, h * 1e9):
        raise ConfigError(f"libcosim counts time in integer nanoseconds: step_size = {h!r} s is not a whole "
                          "number of nanoseconds")
    return h_ns


def _run(cfg: SystemConfig, ssp: Path, resolve_system, echo_log, log_level, progress, lib) -> SimulationResult:
    """Run the exported system ``ssp`` in libcosim (``lib``: its imported names, :class:`_Lib`)."""
    sys_ = resolve_system(cfg)
    sim = cfg.simulation
    t0, h, K = sim.start_time, sim.step_size, sim.n_steps
    h_ns = _check_ns(h)
    levels = {"trace": lib.LogLevel.TRACE, "debug": lib.LogLevel.DEBUG, "info": lib.LogLevel.INFO,
              "warning": lib.LogLevel.WARNING, "error": lib.LogLevel.ERROR, "fatal": lib.LogLevel.FATAL}
    if log_level not in levels:
        raise ConfigError(f"log_level must be one of {', '.join(levels)}, got {log_level!r}")
    lib.log_output_level(levels[log_level])

    pre = _preflight(cfg, resolve_system)
    if pre is not None:
        empty = np.empty(0)
        return SimulationResult(time=empty, values={col: empty.copy() for col, _, _ in sys_.record}, status=-1,
                                message=pre, t_stop=t0, columns={col: f"{c}.{v.name}" for col, c, v in sys_.record},
                                info={"master": "libcosim (not started)", "ssp": str(ssp)})
    info = {"master": "libcosim", "libcosimpy": _version(), "start_time": t0, "stop_time": sim.stop_time,
            "step_size": h, "n_steps": K, "ordering": "jacobi (libcosim fixed-step algorithm)",
            "n_links": sys_.n_links, "ssp": str(ssp), "warnings": list(sys_.warnings),
            "fmus": {n: str(c.path) for n, c in sys_.components.items()}}
    cap = _LogCapture(echo=False)
    wall0 = _time.perf_counter()
    ex, idx, vrs = _load_execution(ssp, h_ns, sys_, cap, echo_log, lib)
    series = lib.Observer.create_time_series(buffer_size=K + 2)
    last = lib.Observer.create_last_value()
    ex.add_observer(series)
    ex.add_observer(last)
    signalled = {(ri.component, ri.variable.name): ri for ri in sys_.inputs}
    rec = _start_series(series, sys_, idx, signalled, info, lib)
    check = _guard_check(sys_, rec, last, idx, t0, h)
    loop = _StepLoop(ex, series, rec, idx, sys_, check, progress, t0, h, K, lib)
    with cap:
        loop.run(_input_signals(ex, sys_, idx, t0, h))
    status, message = loop.status, loop.message
    if status == -1 and cap.errors():
        message += f"; log: {cap.errors()}"
    if echo_log and cap.text:
        sys.stderr.write(cap.text)
        sys.stderr.flush()
    if status == 0 and not loop.done:
        message = f"reached the stop time t = {t0 + K * h:.6g} s ({K} steps of h = {h:g} s, libcosim)"
    wall = _time.perf_counter() - wall0
    times, values, columns = _collect(series, rec, idx, sys_, signalled, loop.last_good + 1, t0, h, K)
    lengths = _link_lengths(last, sys_, idx, vrs)
    info["parameters"] = {"link_lengths": lengths} if lengths else {}
    info["wall_time"] = wall
    info["real_time_factor"] = (times[-1] - t0) / wall if len(times) and wall > 0 else None
    info["log"] = cap.text[-4000:]
    del ex
    return SimulationResult(time=times, values=values, status=status, message=message, t_stop=loop.t_stop,
                            columns=columns, info=info)


class _Lib:
    """The names of libcosimpy that a run uses, imported once (libcosimpy is an optional dependency)."""

    def __init__(self):
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
        from libcosimpy._internal import get_last_error_message
        self.VariableType, self.Execution, self.LogLevel = CosimVariableType, CosimExecution, CosimLogLevel
        self.log_output_level, self.Observer = log_output_level, CosimObserver
        self.last_error = get_last_error_message


def _load_execution(ssp: Path, h_ns: int, sys_, cap, echo_log, lib):
    """libcosim's execution of ``ssp``, its slaves' indices by name and their value references by name."""
    with cap:
        try:
            ex = lib.Execution.from_ssp_file(str(ssp), step_size=h_ns)
        except AssertionError:
            ex = None
        if ex is not None:
            idx = {s.name.decode(): s.index for s in ex.slave_infos()}
            vrs = {name: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for name, i in idx.items()}
    if ex is None:
        if echo_log and cap.text:
            sys.stderr.write(cap.text)
        raise LibcosimError(f"libcosim could not load {str(ssp)!r}: {lib.last_error()}"
                            + (f"; log: {cap.errors()}" if cap.errors() else ""))
    missing = [n for n in sys_.components if n not in idx]
    if missing:
        raise LibcosimError(f"libcosim loaded {str(ssp)!r} without the components {', '.join(missing)}")
    return ex, idx, vrs


def _start_series(series, sys_, idx, signalled, info, lib) -> list:
    """Start a time series for every recorded Real/Integer/Enumeration output: ``[(column, component, variable,
    integer?)]`` (the ``[[inputs]]`` signals are recorded as applied, as our master records them)."""
    rec = []
    for col, comp, var in sys_.record:
        if (comp, var.name) in signalled:
            continue
        if var.type in ("Real", "Integer", "Enumeration"):
            integer = var.type != "Real"
            series.start_time_series(idx[comp], var.valueReference,
                                     lib.VariableType.INTEGER if integer else lib.VariableType.REAL)
            rec.append((col, comp, var, integer))
        else:
            info["warnings"].append(f"{comp}.{var.name} ({var.type}) is not recorded by the libcosim run")
    return rec


def _guard_check(sys_, rec, last, idx, t0: float, h: float):
    """``check(k)``: None, or ``(status, message)`` for the values at t_k (status 0: a guard's "done", 1: a guard
    violated, -1: a non-finite output); every recorded Real and every guard variable read in one call per
    component and type."""
    checks: dict[str, list] = {}
    ichecks: dict[str, list] = {}
    for _col, comp, var, integer in rec:
        if not integer:
            checks.setdefault(comp, []).append(var)
    guard_pos = []
    for g, comp, var in sys_.guards:
        table = checks if var.type == "Real" else ichecks
        lst = table.setdefault(comp, [])
        if var not in lst:
            lst.append(var)
        guard_pos.append((g, comp, var, var.type == "Real", lst.index(var)))

    def check(k: int):
        t = t0 + k * h
        values = {}
        ivalues = {}
        for comp, vars_ in checks.items():
            vals = last.last_real_values(idx[comp], [v.valueReference for v in vars_])
            values[comp] = vals
            for v, x in zip(vars_, vals):
                if not math.isfinite(x):
                    return -1, f"non-finite output {comp}.{v.name} = {x} at t = {t:.6g} s"
        for comp, vars_ in ichecks.items():
            ivalues[comp] = last.last_integer_values(idx[comp], [v.valueReference for v in vars_])
        for g, comp, var, real, j in guard_pos:
            x = values[comp][j] if real else ivalues[comp][j]
            low, high = g.min is not None and x < g.min, g.max is not None and x > g.max
            if low or high:
                if g.outcome == "done":
                    return 0, f"{g.description or f'{comp}.{var.name} = {x:.6g}'} at t = {t:.6g} s"
                bound = f">= {g.min:g}" if low else f"<= {g.max:g}"
                label = f"{g.description} " if g.description else ""
                return 1, (f"guard {label}({comp}.{var.name} {bound}) violated at t = {t:.6g} s: "
                           f"{var.name} = {x:.6g}")
        return None
    return check


class _StepLoop:
    """libcosim's steps from t0 to the stop time, checked after each one; ``status``, ``message``, ``t_stop``,
    ``last_good`` (the last step index whose values are all good) and ``done`` (a guard of outcome "done")."""

    def __init__(self, ex, series, rec, idx, sys_, check, progress, t0, h, K, lib):
        self.ex, self.series, self.rec, self.idx, self.sys_ = ex, series, rec, idx, sys_
        self.check, self.progress, self.t0, self.h, self.K, self.lib = check, progress, t0, h, K, lib
        self.status, self.message, self.t_stop, self.last_good, self.done = 0, "", None, -1, False

    def run(self, apply_inputs) -> None:
        t0, h = self.t0, self.h
        try:
            for k in range(1, self.K + 1):
                apply_inputs(k - 1)      # the signals' values at t_k-1, held over the step to t_k
                if not self.ex.step(1):
                    err = self.lib.last_error()
                    self.status, self.t_stop = -1, t0 + (k - 1) * h
                    self.message = f"libcosim step from t = {self.t_stop:.6g} s failed: {err.strip()}"
                    return
                if k == 1 and not self._first_ok():
                    return
                res = self.check(k)
                if res is not None:
                    self.status, self.message = res
                    self.t_stop = t0 + k * h
                    self.last_good = k if self.status in (0, 1) else k - 1
                    self.done = self.status == 0
                    return
                self.last_good = k
                if self.progress is not None and (k % 50 == 0 or k == self.K):
                    self.progress(k, self.K)
        except KeyboardInterrupt:
            self.status, self.t_stop = -1, t0 + max(self.last_good, 0) * h
            self.message = f"interrupted by the user after t = {self.t_stop:.6g} s"

    def _first_ok(self) -> bool:
        """The values at t0 (after initialization, in the series after the first step) checked too."""
        first = _first_values(self.series, self.rec, self.idx)
        bad = _check_first(first, self.rec, self.sys_, self.t0)
        if bad is not None:
            self.status, self.message = bad
            self.t_stop = self.t0
            self.last_good = 0 if self.status == 1 else -1
            return False
        self.last_good = 0
        return True


def _collect(series, rec, idx, sys_, signalled, n: int, t0: float, h: float, K: int):
    """The times, the recorded columns' values over the ``n`` good points and the columns' names."""
    values = {}
    for col, comp, var, integer in rec:
        steps, vals = _samples(series.ptr(), idx[comp], var.valueReference, K + 2, integer)
        arr = np.full(max(n, 0), np.nan)
        for s, x in zip(steps, vals):
            if 0 <= s < n:
                arr[s] = x
        values[col] = arr
    times = t0 + np.arange(max(n, 0)) * h
    for col, comp, var in sys_.record:
        ri = signalled.get((comp, var.name))
        if ri is not None:
            values[col] = np.array([float(ri.value_at(k, t0 + k * h)) for k in range(max(n, 0))], dtype=float)
    columns = {col: f"{comp}.{var.name}" for col, comp, var in sys_.record
               if (comp, var.name) in signalled or any(col == r[0] for r in rec)}
    return times, {col: values[col] for col in columns}, columns


def _input_signals(ex, sys_, idx, t0: float, h: float):
    """``apply(k)``: give libcosim the ``[[inputs]]`` signals' values at t_k for its next step, through an override
    manipulator (libcosim's ``override_manipulator``: from the step it commences, the input takes the value in place
    of any other; a value is sent only when it changes). libcosim's initialization runs with the inputs' start
    values, as ours does; from t0 on the FMU's input holds the signal's value at t_k over [t_k, t_k+1), as under
    our master. Only a direct-feedthrough output differs: libcosim reads outputs after each step, before the next
    value is set, so an output that depends on the signal directly shows it one step late."""
    if not sys_.inputs:
        return lambda k: None
    from libcosimpy.CosimManipulator import CosimManipulator
    manip = CosimManipulator.create_override()
    ex.add_manipulator(manip)
    sent: dict = {}
    setters = {"Real": manip.slave_real_values, "Integer": manip.slave_integer_values,
               "Enumeration": manip.slave_integer_values, "Boolean": manip.slave_boolean_values}

    def apply(k: int) -> None:
        t = t0 + k * h
        for ri in sys_.inputs:
            value = ri.value_at(k, t)
            key = (ri.component, ri.variable.name)
            if key in sent and sent[key] == value:
                continue
            ok = setters[ri.variable.type](idx[ri.component], [ri.variable.valueReference], [value])
            if not ok:
                from libcosimpy._internal import get_last_error_message
                raise LibcosimError(f"libcosim refused the override of {ri.endpoint} = {value!r} at t = {t:.6g} s: "
                                    f"{get_last_error_message()}")
            sent[key] = value

    apply.manipulator = manip          # kept alive with the execution
    return apply


def _preflight(cfg: SystemConfig, resolve_system):
    """Initialize the system once with our own master (fmpy, one step); the failure message, or None.

    libcosim's fixed-step algorithm initializes the FMUs in worker threads and does not catch
    an FMU error there: a refused parameter or an infeasible design (``fmi2Fatal`` from
    ``fmi2ExitInitializationMode``, or a failing ``fmi2GetReal`` while the start values are
    propagated) ends in ``std::terminate`` and aborts the whole process (observed with
    libcosimpy 0.0.6). So the initialization is tried here first, where it fails cleanly.
    """
    from .master import Master

    sim = cfg.simulation
    one = cfg.with_overrides(stop_time=sim.start_time + sim.step_size)
    one.guards = []
    res = Master(resolve_system(one)).run()
    if res.status == -1 and res.message.startswith("initialization failed"):
        return (f"{res.message} (found by initializing the system with fmpy before starting libcosim, which "
                "aborts the process when an FMU fails during its initialization)")
    return None


def _first_values(series, rec, idx):
    out = {}
    for _col, comp, var, integer in rec:
        steps, vals = _samples(series.ptr(), idx[comp], var.valueReference, 2, integer)
        out[(comp, var.name)] = vals[0] if steps and steps[0] == 0 else float("nan")
    return out


def _check_first(first, rec, sys_, t0):
    for _col, comp, var, integer in rec:
        x = first[(comp, var.name)]
        if not integer and not math.isfinite(x):
            return -1, f"non-finite output {comp}.{var.name} = {x} at t = {t0:.6g} s"
    for g, comp, var in sys_.guards:
        x = first.get((comp, var.name))
        if x is None:
            continue
        if (g.min is not None and x < g.min) or (g.max is not None and x > g.max):
            label = f"{g.description} " if g.description else ""
            return 1, f"guard {label}({comp}.{var.name}) violated at t = {t0:.6g} s: {var.name} = {x:.6g}"
    return None


def _link_lengths(last, sys_, idx, vrs):
    found = sys_.link_length_vars()
    if found is None or found[0] not in idx:
        return None
    plant, lengths = found
    refs = [v.valueReference for v in lengths]
    try:
        return list(last.last_real_values(idx[plant], refs))
    except AssertionError:
        return None


def _version() -> str:
    try:
        import importlib.metadata
        return importlib.metadata.version("libcosimpy")
    except Exception:  # pragma: no cover
        return "unknown"


def main(argv=None) -> int:
    """``python -m orchestrator.libcosim_run [SYSTEM] [--out DIR] [--step H] [--stop T] [--no-plots]``."""
    import argparse

    from .api import check_output_dir, write_outputs
    from .results import format_summary, summarize

    p = argparse.ArgumentParser(prog="python -m orchestrator.libcosim_run",
                                description="Run a system (.ssp, .toml, or the embedded default) with libcosim's "
                                            "fixed-step algorithm and write the same result files as `run`.")
    p.add_argument("system", nargs="?", help=".ssp or .toml (default: the embedded default scenario)")
    p.add_argument("--out", "-o", default="results-libcosim", help="output folder")
    p.add_argument("--step", type=float, help="communication step h [s] (whole nanoseconds)")
    p.add_argument("--stop", type=float, help="stop time [s]")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--quiet", "-q", action="store_true")
    try:
        args = p.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    try:
        out = check_output_dir(args.out)
        result = run_libcosim(args.system, step_size=args.step, stop_time=args.stop, echo_log=not args.quiet,
                              log_level="error" if args.quiet else "warning")
    except ConfigError as e:
        for prob in e.problems:
            print(f"libcosim_run: error: {prob}", file=sys.stderr)
        return 2
    except LibcosimError as e:
        print(f"libcosim_run: error: {e}", file=sys.stderr)
        return 1
    files = write_outputs(result, out, plots=not args.no_plots, gif=not args.no_plots)
    if not args.quiet:
        print(format_summary(summarize(result)))
        print("wrote: " + ", ".join(str(v) for k, v in files.items() if k != "skipped"))
    if result.status != 0:
        print(f"libcosim_run: run stopped: {result.message}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
