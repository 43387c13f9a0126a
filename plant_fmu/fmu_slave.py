"""pythonfmu slave of the n-link plant FMU (thin wrapper; built by :mod:`plant_fmu.build`).

The wrapper registers the FMI variables, reads its build configuration (n, defaults) from
``resources/fmu_config.json`` and makes one library call per communication step
(:meth:`plant_fmu.simulate.PlantModel.advance`).  It is bundled under a unique module name
by :mod:`plant_fmu.fmubuild`, so its imports of ``plant_fmu`` resolve to the FMU's own copy.
"""
import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from plant_fmu.fmu_runtime import STATUS_ERROR, STATUS_WARNING, MasterLog, guard_fatal, install_exit_guard, read_config
from plant_fmu.mechanics import ParameterError, ShapeError
from plant_fmu.simulate import PlantModel, PlantStepError

_VECTOR_PARAMETERS = ("m", "l", "lc", "J", "q_start", "qd_start")


@guard_fatal  # pythonfmu 0.7.0 releases the slave twice after an exception
class PlantSlave(Fmi2Slave):
    author = "ga-walker"
    description = ("Planar n-link chain pinned at its stance foot (torques at joints 2..n, a push at the hip); "
                   "walking mode: heel strikes and the leg swap on a slope with uneven footholds")

    #: Real outputs after energy, in PlantModel.flat order (walking mode; 0 when pinned), then the
    #: stance foot's ground reaction force (both modes)
    _WALK_OUTPUTS = ("t_impact", "stance_x", "stance_y", "impact_loss", "impact_friction_ratio")
    _CONTACT_OUTPUTS = ("grf_x", "grf_y", "friction_ratio")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = read_config(kwargs["resources"])
        self.build_id = cfg["build_id"]
        self.n = n = int(cfg["n"])
        start = cfg["start"]
        self._par = {k: np.array(start[k], dtype=float) for k in _VECTOR_PARAMETERS}
        self._scalar = {k: float(start[k]) for k in ("g", "max_substep", "tol", "slope", "m_hip", "mu")}
        self._walking = bool(start["walking"])
        self._contact_check = int(start.get("contact_check", 1))
        self._terrain_spread = float(start.get("terrain_spread", 0.0))
        self._terrain_seed = int(start.get("terrain_seed", 0))
        self._terrain_heights = str(start.get("terrain_heights", ""))
        self._tau = np.zeros(n - 1)
        self._fext = [0.0, 0.0]
        self._model = None
        self._initialized = False
        self._start_time = 0.0
        self._master = MasterLog(self.instance_name, kwargs.get("logger"))
        install_exit_guard()  # pythonfmu 0.7.0 tears its interpreter state down twice at exit

        for i in range(2, n + 1):
            self.register_variable(Real(
                f"tau[{i}]", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                getter=lambda i=i: self._tau[i - 2], setter=lambda v, i=i: self._set_tau(i, v)))
        for k, name in enumerate(("F_ext_x", "F_ext_y")):
            self.register_variable(Real(
                name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                getter=lambda k=k: self._fext[k], setter=lambda v, k=k: self._set_fext(k, v)))
        # value reference of each torque input -> its slot in _tau (set_real's fast path)
        self._tau_slot = {vr: int(v.name[4:-1]) - 2 for vr, v in self.vars.items() if v.name.startswith("tau[")}
        for name in ("q", "qd", "x", "y"):
            for i in range(1, n + 1):
                self.register_variable(Real(
                    f"{name}[{i}]", causality=Fmi2Causality.output,
                    variability=Fmi2Variability.continuous,
                    getter=lambda name=name, i=i: getattr(self._current(), name)[i - 1]))
        self.register_variable(Real("energy", causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous,
                                    getter=lambda: self._current().energy))
        for k, name in enumerate(self._WALK_OUTPUTS + self._CONTACT_OUTPUTS):
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        variability=Fmi2Variability.continuous,
                                        getter=lambda k=k: self._current().flat[4 * n + 1 + k]))
        base = 4 * n + 1 + len(self._WALK_OUTPUTS + self._CONTACT_OUTPUTS)
        for k, name in enumerate(("q_plus", "qd_plus")):
            for i in range(1, n + 1):
                self.register_variable(Real(
                    f"{name}[{i}]", causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                    getter=lambda j=base + k * n + i - 1: self._current().flat[j]))
        for k, name in enumerate(("ground_height", "ground_height_next")):
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        getter=lambda j=base + 2 * n + k: self._current().flat[j]))
        # value reference of each output -> its slot in PlantModel.flat (same order as registered)
        outputs = [v for v in self.vars.values() if v.causality == Fmi2Causality.output]
        self._slot = {v.value_reference: k for k, v in enumerate(outputs)}
        for name in ("m", "l", "lc", "J"):
            self._register_vector_parameter(name)
        self.register_variable(Real("g", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed,
                                    getter=lambda: self._scalar["g"],
                                    setter=lambda v: self._set_scalar("g", v)))
        self._register_vector_parameter("q_start")
        self._register_vector_parameter("qd_start")
        for name in ("max_substep", "tol"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed,
                                        getter=lambda name=name: self._scalar[name],
                                        setter=lambda v, name=name: self._set_scalar(name, v)))
        self.register_variable(Boolean("walking", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed,
                                       getter=lambda: self._walking, setter=self._set_walking))
        for name in ("slope", "m_hip", "mu"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed,
                                        getter=lambda name=name: self._scalar[name],
                                        setter=lambda v, name=name: self._set_scalar(name, v)))
        self.register_variable(Integer("contact_check", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed,
                                       getter=lambda: self._contact_check, setter=self._set_contact_check))
        self.register_variable(Real("terrain_spread", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed, getter=lambda: self._terrain_spread,
                                    setter=lambda v: self._set_terrain("terrain_spread", float(v))))
        self.register_variable(Integer("terrain_seed", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed, getter=lambda: self._terrain_seed,
                                       setter=lambda v: self._set_terrain("terrain_seed", int(v))))
        self.register_variable(String("terrain_heights", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed, getter=lambda: self._terrain_heights,
                                      setter=lambda v: self._set_terrain("terrain_heights", str(v))))
        for name in ("steps", "scuffs"):
            self.register_variable(Integer(name, causality=Fmi2Causality.output,
                                           variability=Fmi2Variability.discrete,
                                           getter=lambda name=name: int(getattr(self._current(), name))))
        self.log(f"plant FMU n = {n}, build {self.build_id}, code {__file__}", Fmi2Status.ok)

    # ------------------------------------------------------------------ registration helpers
    def _register_vector_parameter(self, name):
        for i in range(1, self.n + 1):
            self.register_variable(Real(
                f"{name}[{i}]", causality=Fmi2Causality.parameter,
                variability=Fmi2Variability.fixed,
                getter=lambda i=i: self._par[name][i - 1],
                setter=lambda v, i=i: self._set_par(name, i, v)))

    def _refuse_after_init(self, what):
        if self._initialized:
            msg = f"parameter {what} is fixed: it cannot be set after initialization"
            self._error(msg)
            raise ValueError(msg)

    def _set_par(self, name, i, v):
        self._refuse_after_init(f"{name}[{i}]")
        self._par[name][i - 1] = v
        self._model = None

    def _set_scalar(self, name, v):
        self._refuse_after_init(name)
        self._scalar[name] = float(v)
        self._model = None

    def _set_walking(self, v):
        self._refuse_after_init("walking")
        self._walking = bool(v)
        self._model = None

    def _set_contact_check(self, v):
        self._refuse_after_init("contact_check")
        self._contact_check = int(v)
        self._model = None

    def _set_terrain(self, name, v):
        self._refuse_after_init(name)
        setattr(self, "_" + name, v)
        self._model = None

    def _set_tau(self, i, v):
        self._tau[i - 2] = v

    def _set_fext(self, k, v):
        self._fext[k] = float(v)

    def _error(self, msg):
        """Error messages reach the master even with logging off (see fmu_runtime)."""
        if not self._master.send(STATUS_ERROR, "logStatusError", msg):
            self._master.stderr(STATUS_ERROR, msg)

    def _warn(self, msg):
        """Contact warnings reach the master even with logging off, like errors (status fmi2Warning)."""
        if not self._master.send(STATUS_WARNING, "logStatusWarning", msg):
            self._master.stderr(STATUS_WARNING, msg)

    def _build_model(self):
        p, s = self._par, self._scalar
        return PlantModel.from_parameters(p["m"], p["l"], p["lc"], p["J"], s["g"], p["q_start"],
                                          p["qd_start"], s["max_substep"], s["tol"],
                                          self._start_time, walking=self._walking, slope=s["slope"],
                                          m_hip=s["m_hip"], mu=s["mu"], contact_check=self._contact_check,
                                          terrain_spread=self._terrain_spread, terrain_seed=self._terrain_seed,
                                          terrain_heights=self._terrain_heights)

    def _current(self):
        if self._model is None:
            try:
                self._model = self._build_model()
            except (ParameterError, ShapeError):
                return _NanOutputs(self.n)  # invalid parameters: refused at exitInitialization
        return self._model

    # ------------------------------------------------------------------ FMI calls
    def get_real(self, vrs):
        """Outputs straight from the model's flat list; other variables by their getters."""
        flat = self._current().flat
        slot = self._slot
        try:
            return [flat[slot[vr]] for vr in vrs]
        except KeyError:
            return super().get_real(vrs)

    def set_real(self, vrs, values):
        """The torques straight into their slots (as their setters put them); anything else by its setter, in
        order."""
        slot, tau = self._tau_slot, self._tau
        for vr, v in zip(vrs, values):
            k = slot.get(vr)
            if k is None:
                super().set_real([vr], [v])
            else:
                tau[k] = v

    def setup_experiment(self, start_time, *args, **kwargs):
        if self._initialized:  # FMI allows it only before initialization: ignore
            self._error("fmi2SetupExperiment after initialization is ignored")
            return
        self._start_time = float(start_time)
        self._model = None

    def exit_initialization_mode(self):
        try:
            self._model = self._build_model()
        except (ParameterError, ShapeError) as exc:
            msg = f"invalid parameter at initialization: {exc}"
            self._error(msg)
            raise ValueError(msg) from None
        self._initialized = True

    def do_step(self, current_time, step_size):
        if not self._initialized:
            self._error(f"doStep at t = {current_time!r} s before initialization")
            return False
        try:
            self._model.advance(current_time, step_size, self._tau, self._fext)
        except PlantStepError as exc:
            self._error(str(exc))
            return False
        for kind, t, what in self._model.events:
            if kind == "contact":
                self._warn(f"{what} (contact_check = 1: warn; reported once per stance)")
            elif kind == "impact":
                self.log(f"heel strike {self._model.steps} at t = {t:.12g} s: energy lost {what.energy_loss:.6g} J, "
                         f"impulse {what.impulse_normal:.6g} N.s normal, friction ratio {what.friction_ratio:.4g}",
                         Fmi2Status.ok, "logEvents")
            else:
                self.log(f"scuff at t = {t:.12g} s: the swing foot went below the ground "
                         f"{what['s']:+.4g} m along the slope from the stance foot (not a heel strike)",
                         Fmi2Status.warning, "logEvents")
        return True

    # ------------------------------------------------------------------ FMU state
    def _get_fmu_state(self):
        return {
            "model": None if self._model is None else self._model.get_state(),
            "tau": self._tau.tolist(),
            "fext": list(self._fext),
            "terrain": [self._terrain_spread, self._terrain_seed, self._terrain_heights],
            "par": {k: v.tolist() for k, v in self._par.items()},
            "scalar": dict(self._scalar),
            "walking": self._walking,
            "contact_check": self._contact_check,
            "initialized": self._initialized,
            "start_time": self._start_time,
        }

    def _set_fmu_state(self, state):
        self._tau = np.array(state["tau"], dtype=float)
        self._fext = [float(v) for v in state.get("fext", (0.0, 0.0))]
        spread, seed, heights = state.get("terrain", (0.0, 0, ""))
        self._terrain_spread, self._terrain_seed, self._terrain_heights = float(spread), int(seed), str(heights)
        self._par = {k: np.array(v, dtype=float) for k, v in state["par"].items()}
        self._scalar = dict(state["scalar"])
        self._walking = bool(state.get("walking", False))
        self._contact_check = int(state.get("contact_check", 1))
        self._initialized = bool(state["initialized"])
        self._start_time = float(state["start_time"])
        self._model = None if state["model"] is None else PlantModel.from_state(state["model"])


class _NanOutputs:
    """Outputs shown while the parameters are invalid (before initialization fails)."""

    def __init__(self, n):
        self.q = self.qd = self.x = self.y = np.full(n, np.nan)
        self.energy = float("nan")
        self.flat = [float("nan")] * (6 * n + 11)
        self.steps = self.scuffs = 0
