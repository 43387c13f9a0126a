"""pythonfmu slave of the GA-embedding controller FMU (thin wrapper; built by
:mod:`controller_fmu.build`).

The wrapper registers the FMI variables, reads its build configuration (n, parameter defaults,
input start values) from ``resources/fmu_config.json`` and calls
:class:`controller_fmu.runtime.ControllerCore`: the design once at exitInitializationMode, one
lazy evaluation per get after the inputs or the time changed, one ``advance`` per doStep.
Bundled under a unique module name by :mod:`plant_fmu.fmubuild` (with ``controller_fmu`` and
``plant_fmu``), so its imports resolve to the FMU's own copies.
"""
import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

from controller_fmu.runtime import (ControllerCore, ControllerStepError,
                                    DesignError, InputError, ParameterError, parameter_kinds)
from controller_fmu.design_cache import PersistentDesignCache
from controller_fmu.observer import MEASUREMENT_PARAMETERS, check_measurement_parameters, make_observer
from plant_fmu.fmu_runtime import (STATUS_ERROR, STATUS_WARNING, MasterLog, guard_fatal, install_exit_guard,
                                   read_config)

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean}
_NAN = float("nan")


@guard_fatal  # pythonfmu 0.7.0 releases the slave twice after an exception
class ControllerSlave(Fmi2Slave):
    author = "ga-walker"
    description = "GA-embedding walking controller (Theorem 1 law, pseudo-passive step)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = read_config(kwargs["resources"])
        self.build_id = cfg["build_id"]
        self.n = n = int(cfg["n"])
        self._params = dict(cfg["parameters"])
        self._q = [float(v) for v in cfg["input_start"]["q"]]
        self._qd = [float(v) for v in cfg["input_start"]["qd"]]
        # the design from memory, the FMU's resources (the built defaults) or the cache folder
        self._cache = PersistentDesignCache(kwargs["resources"], cfg.get("design_code"), warn=self._cache_warning)
        self._core = None
        self._failed = False
        self._initialized = False
        self._start_time = 0.0
        self._master = MasterLog(self.instance_name, kwargs.get("logger"))
        install_exit_guard()  # pythonfmu 0.7.0 tears its interpreter state down twice at exit

        for name in ("q", "qd"):
            for i in range(1, n + 1):
                self.register_variable(Real(
                    f"{name}[{i}]", causality=Fmi2Causality.input,
                    variability=Fmi2Variability.continuous,
                    getter=lambda name=name, i=i: self._input(name, i),
                    setter=lambda v, name=name, i=i: self._set_input(name, i, v)))
        for i in range(2, n + 1):
            self._register_output(f"tau[{i}]", lambda i=i: self._out("tau", i - 2))
        for what in ("e", "xi"):
            for k in range(1, 5):
                self._register_output(f"{what}[{k}]", lambda what=what, k=k: self._out(what, k - 1))
        self._register_output("V", lambda: self._out("V", None))
        for what in (0, 1):
            for i in range(1, n + 1):
                self._register_output(f"{('q_ref', 'qd_ref')[what]}[{i}]",
                                      lambda what=what, i=i: self._ref(what, i - 1))
        self.register_variable(Integer("saturated", causality=Fmi2Causality.output,
                                       variability=Fmi2Variability.discrete, getter=self._saturated))
        for name, kind in parameter_kinds(n).items():
            self.register_variable(_TYPES[kind](
                name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                getter=lambda name=name: self._params[name],
                setter=lambda v, name=name: self._set_param(name, v)))
        # value reference -> slot: inputs in (q, qd) order, outputs in the order registered above
        reals = [v for v in self.vars.values() if isinstance(v, Real)]
        self._in_slot = {v.value_reference: k for k, v in
                         enumerate(v for v in reals if v.causality == Fmi2Causality.input)}
        self._out_slot = {v.value_reference: k for k, v in
                          enumerate(v for v in reals if v.causality == Fmi2Causality.output)}
        # walking: the plant's heel strikes (registered after the slot maps: not Real q/qd inputs)
        self._walk_in = {"steps": 0, "t_impact": 0.0}
        self.register_variable(Integer("steps", causality=Fmi2Causality.input,
                                       variability=Fmi2Variability.discrete,
                                       getter=lambda: self._walk_in["steps"],
                                       setter=lambda v: self._set_walk("steps", int(v))))
        self.register_variable(Real("t_impact", causality=Fmi2Causality.input,
                                    variability=Fmi2Variability.continuous,
                                    getter=lambda: self._walk_in["t_impact"],
                                    setter=lambda v: self._set_walk("t_impact", float(v))))
        self._t_impact_vr = next(vr for vr, v in self.vars.items() if v.name == "t_impact")
        # measurement = 1: the measured angles q_meas[i] and the observer's parameters (registered last)
        self._meas = {k: v for k, (_, v) in MEASUREMENT_PARAMETERS.items()}
        self._q_meas = list(self._q)
        for i in range(1, n + 1):
            self.register_variable(Real(
                f"q_meas[{i}]", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                getter=lambda i=i: self._q_meas[i - 1], setter=lambda v, i=i: self._set_meas(i, v)))
        for name, (kind, _) in MEASUREMENT_PARAMETERS.items():
            self.register_variable(_TYPES[kind](
                name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                getter=lambda name=name: self._meas[name],
                setter=lambda v, name=name: self._set_meas_param(name, v)))
        self._flat = self._flat_key = None
        self.log(f"controller FMU n = {n}, build {self.build_id}, code {__file__}", Fmi2Status.ok)

    # ------------------------------------------------------------------ helpers
    def _register_output(self, name, getter):
        self.register_variable(Real(name, causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous, getter=getter))

    def _saturated(self):
        self._out("tau", 0)             # evaluates (and clips) the outputs if needed
        return int(self._core.saturated) if self._core is not None else 0

    def _warning(self, msg):
        """Warnings reach the master even with logging off, like errors."""
        if not self._master.send(STATUS_WARNING, "logStatusWarning", msg):
            self._master.stderr(STATUS_WARNING, msg)

    def _cache_warning(self, msg):
        """A corrupt design cache file: to the master's log and to stderr, where a user sees it."""
        self._master.send(STATUS_WARNING, "logStatusWarning", msg)
        self._master.stderr(STATUS_WARNING, msg)

    def _error(self, msg):
        """Error messages reach the master even with logging off (see plant_fmu.fmu_runtime)."""
        if not self._master.send(STATUS_ERROR, "logStatusError", msg):
            self._master.stderr(STATUS_ERROR, msg)

    def _input(self, name, i):
        if self._core is not None:
            return float((self._core.q, self._core.qd)[name == "qd"][i - 1])
        return (self._q, self._qd)[name == "qd"][i - 1]

    def _set_input(self, name, i, v):
        (self._q, self._qd)[name == "qd"][i - 1] = float(v)
        if self._core is not None:
            self._core.set_input(name, i, float(v))

    def _set_walk(self, name, v):
        self._walk_in[name] = v
        if self._core is not None:
            self._core.set_walk_inputs(**{name: v})

    def _set_meas(self, i, v):
        self._q_meas[i - 1] = float(v)
        core = self._core
        if core is not None and core.observer is not None:
            core.observer.set_measurement(i, float(v))
            core.set_input("q", i, core.q[i - 1])   # as a new input: invalidates the outputs (the gait's start)

    def _set_meas_param(self, name, v):
        if self._initialized:
            msg = f"parameter {name} is fixed: it cannot be set after initialization"
            self._error(msg)
            raise ValueError(msg)
        self._meas[name] = v
        self._core = None

    def _set_param(self, name, v):
        if self._initialized:
            msg = f"parameter {name} is fixed: it cannot be set after initialization"
            self._error(msg)
            raise ValueError(msg)
        self._params[name] = v
        self._core = None
        self._failed = False

    def _make_core(self):
        core = ControllerCore(self._params, self.n, self._start_time, self._q, self._qd, self._cache)
        core.set_walk_inputs(self._walk_in["steps"], self._walk_in["t_impact"])
        meas = check_measurement_parameters(self._meas)
        if meas["measurement"]:
            # the start rates: the reference's at the start (no rate is measured)
            core.observer = make_observer(core.controller, meas, core.sample_period, self._q_meas,
                                          [float(v) for v in core.reference()[1]])
        return core

    def _current(self):
        """The core; before initialization it is designed on demand (None if infeasible)."""
        if self._core is None and not self._failed:
            try:
                self._core = self._make_core()
            except (ParameterError, DesignError):
                self._failed = True  # refused with a message at exitInitializationMode
        return self._core

    def _out(self, what, k):
        core = self._core
        if core is not None and core._out is not None:     # cached for the current inputs/time
            v = getattr(core._out, what)
            return v if k is None else v[k]
        core = self._current()
        if core is None:
            return _NAN
        try:
            out = core.outputs()
        except (InputError, ControllerStepError) as exc:
            self._error(str(exc))
            raise
        v = getattr(out, what)
        return v if k is None else v[k]

    def _ref(self, what, i):
        core = self._core
        if core is not None and core._ref is not None:     # cached for the current time
            return core._ref[what][i]
        core = self._current()
        return _NAN if core is None else core.reference()[what][i]

    # ------------------------------------------------------------------ vectorized get/set
    def get_real(self, vrs):
        """Outputs from one flat list of the cached evaluation; anything else (parameters,
        inputs, a failing evaluation with its message) through the variables' getters."""
        core = self._core
        if self._initialized and core is not None:
            try:
                out = core._out if core._out is not None else core.outputs()
                ref = core._ref if core._ref is not None else core.reference()
                if self._flat_key is None or self._flat_key[0] is not out or self._flat_key[1] is not ref:
                    self._flat = (out.tau.tolist() + out.e.tolist() + out.xi.tolist() + [float(out.V)]
                                  + np.asarray(ref[0], dtype=float).tolist()
                                  + np.asarray(ref[1], dtype=float).tolist())
                    self._flat_key = (out, ref)
                flat, slot = self._flat, self._out_slot
                return [flat[slot[vr]] for vr in vrs]
            except Exception:
                pass
        return super().get_real(vrs)

    def set_real(self, vrs, values):
        """Inputs straight into the core (invalidating its cached outputs); parameters by setter."""
        slot = self._in_slot
        try:
            idx = [slot[vr] for vr in vrs]
        except KeyError:
            return self._set_each(vrs, values)
        n, core = self.n, self._core
        for k, v in zip(idx, values):
            v = float(v)
            if k < n:
                self._q[k] = v
                if core is not None:
                    core.q[k] = v
            else:
                self._qd[k - n] = v
                if core is not None:
                    core.qd[k - n] = v
        if core is not None:
            core._out = None

    def _set_each(self, vrs, values):
        """A set with other variables than q, qd: q, qd and the walker's t_impact (independent of each other) at
        once, as their setters would set them one by one; any other mix every value through its variable's setter,
        in order, as pythonfmu's set_real calls them (q, qd straight to theirs)."""
        slot, n, core = self._in_slot, self.n, self._core
        t_vr = self._t_impact_vr
        if core is not None and all(vr in slot or vr == t_vr for vr in vrs):
            items = []
            for vr, v in zip(vrs, values):
                v = float(v)
                k = slot.get(vr)
                if k is None:
                    self._set_walk("t_impact", v)
                else:
                    (self._q, self._qd)[k >= n][k % n] = v
                    items.append((k, v))
            core.set_inputs(items)
            return
        for vr, v in zip(vrs, values):
            k = slot.get(vr)
            if k is None:
                super().set_real([vr], [v])
            elif k < n:
                self._set_input("q", k + 1, v)
            else:
                self._set_input("qd", k - n + 1, v)

    # ------------------------------------------------------------------ FMI calls
    def setup_experiment(self, start_time, *args, **kwargs):
        if self._initialized:
            self._error("fmi2SetupExperiment after initialization is ignored")
            return
        self._start_time = float(start_time)
        self._core = None
        self._failed = False

    def exit_initialization_mode(self):
        try:
            self._core = self._make_core()
        except ParameterError as exc:
            msg = f"invalid parameter at initialization: {exc}"
            self._error(msg)
            raise ValueError(msg) from None
        except DesignError as exc:
            msg = f"infeasible controller design at initialization: {exc}"
            self._error(msg)
            raise ValueError(msg) from None
        self._initialized = True

    def do_step(self, current_time, step_size):
        if not self._initialized:
            self._error(f"doStep at t = {current_time!r} s before initialization")
            return False
        try:
            self._core.advance(current_time, step_size)
        except (InputError, ControllerStepError) as exc:
            self._error(f"{exc}; step refused, time kept")
            return False
        while self._core.warnings:
            self._warning(self._core.warnings.pop(0))
        return True

    # ------------------------------------------------------------------ FMU state
    def _get_fmu_state(self):
        return {"core": None if self._core is None else self._core.get_state(),
                "params": dict(self._params), "q": list(self._q), "qd": list(self._qd),
                "walk_in": dict(self._walk_in),
                "meas": dict(self._meas), "q_meas": list(self._q_meas),
                "observer": None if self._core is None or self._core.observer is None
                else self._core.observer.get_state(),
                "initialized": self._initialized, "start_time": self._start_time,
                "failed": self._failed}

    def _set_fmu_state(self, state):
        self._params = dict(state["params"])
        self._q = [float(v) for v in state["q"]]
        self._qd = [float(v) for v in state["qd"]]
        self._walk_in = dict(state.get("walk_in", {"steps": 0, "t_impact": 0.0}))
        self._initialized = bool(state["initialized"])
        self._start_time = float(state["start_time"])
        self._failed = bool(state["failed"])
        self._meas = dict(state.get("meas", self._meas))
        self._q_meas = [float(v) for v in state.get("q_meas", self._q_meas)]
        self._core = (None if state["core"] is None
                      else ControllerCore.from_state(state["core"], self._cache))
        if self._core is not None and state.get("observer") is not None:
            self._core.observer = make_observer(self._core.controller, check_measurement_parameters(self._meas),
                                                self._core.sample_period, self._q_meas, self._qd)
            self._core.observer.set_state(state["observer"])
