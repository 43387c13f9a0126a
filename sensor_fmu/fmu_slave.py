"""pythonfmu slave of the sensor FMU (thin wrapper; built by :mod:`sensor_fmu.build`).

It registers the FMI variables, reads its build configuration (n, parameter defaults) from
``resources/fmu_config.json`` and calls :class:`sensor_fmu.sensor.Sensor`: ``outputs`` at a get,
one ``advance`` per doStep.  Bundled under a unique module name by :mod:`plant_fmu.fmubuild`.
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

from plant_fmu.fmu_runtime import STATUS_ERROR, MasterLog, guard_fatal, install_exit_guard, read_config
from sensor_fmu.sensor import Sensor, SensorParameterError, parameter_kinds

_TYPES = {"Real": Real, "Integer": Integer}


@guard_fatal  # pythonfmu 0.7.0 releases the slave twice after an exception
class SensorSlave(Fmi2Slave):
    author = "ga-walker"
    description = "Joint encoders: quantization, Gaussian noise, a transport delay, dropouts, a contact switch"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = read_config(kwargs["resources"])
        self.build_id = cfg["build_id"]
        self.n = n = int(cfg["n"])
        self._params = dict(cfg["parameters"])
        self._q = [0.0] * n
        self._qd = [0.0] * n
        self._steps = 0
        self._core = None
        self._initialized = False
        self._master = MasterLog(self.instance_name, kwargs.get("logger"))
        install_exit_guard()  # pythonfmu 0.7.0 tears its interpreter state down twice at exit

        for name, arr in (("q", self._q), ("qd", self._qd)):
            for i in range(1, n + 1):
                self.register_variable(Real(
                    f"{name}[{i}]", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                    getter=lambda arr=arr, i=i: arr[i - 1],
                    setter=lambda v, arr=arr, i=i: self._set(arr, i, v)))
        self.register_variable(Integer("steps", causality=Fmi2Causality.input,
                                       variability=Fmi2Variability.discrete,
                                       getter=lambda: self._steps, setter=self._set_steps))
        for k, name in enumerate(("q_meas", "qd_meas")):
            for i in range(1, n + 1):
                self.register_variable(Real(
                    f"{name}[{i}]", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                    getter=lambda k=k, i=i: float(self._outputs()[k][i - 1])))
        self.register_variable(Integer("contact", causality=Fmi2Causality.output,
                                       variability=Fmi2Variability.discrete,
                                       getter=lambda: int(self._outputs()[2])))
        for name, kind in parameter_kinds(n).items():
            self.register_variable(_TYPES[kind](
                name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                getter=lambda name=name: self._params[name],
                setter=lambda v, name=name: self._set_param(name, v)))

    def _error(self, msg):
        if not self._master.send(STATUS_ERROR, "logStatusError", msg):
            self._master.stderr(STATUS_ERROR, msg)

    def _set(self, arr, i, v):
        arr[i - 1] = float(v)
        if self._core is not None:
            self._core.set_inputs(self._q, self._qd)

    def _set_steps(self, v):
        self._steps = int(v)
        if self._core is not None:
            self._core.set_inputs(steps=self._steps)

    def _set_param(self, name, v):
        if self._initialized:
            msg = f"parameter {name} is fixed: it cannot be set after initialization"
            self._error(msg)
            raise ValueError(msg)
        self._params[name] = v
        self._core = None

    def _make(self):
        try:
            return Sensor(self._params, self.n, self._q, self._qd, self._steps)
        except SensorParameterError as exc:
            msg = f"invalid sensor parameter: {exc}"
            self._error(msg)
            raise ValueError(msg) from None

    def _outputs(self):
        if self._core is None:
            self._core = self._make()
        return self._core.outputs()

    def exit_initialization_mode(self):
        self._core = self._make()
        self._initialized = True

    def do_step(self, current_time, step_size):
        if not self._initialized:
            self._error(f"doStep at t = {current_time!r} s before initialization")
            return False
        self._core.advance()
        return True

    def _get_fmu_state(self):
        return {"core": None if self._core is None else self._core.get_state(), "params": dict(self._params),
                "q": list(self._q), "qd": list(self._qd), "steps": self._steps, "init": self._initialized}

    def _set_fmu_state(self, state):
        self._params = dict(state["params"])
        self._q[:] = [float(v) for v in state["q"]]
        self._qd[:] = [float(v) for v in state["qd"]]
        self._steps = int(state["steps"])
        self._initialized = bool(state["init"])
        self._core = None if state["core"] is None else Sensor.from_state(state["core"])
