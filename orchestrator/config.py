"""System configuration of a co-simulation: components, connections, step, initialization.

A configuration is a small TOML file (format 1, documented in
docs/orchestrator.md, "System configuration"), an SSP archive (read into the same mapping
by :mod:`orchestrator.ssp`) or the equivalent mapping. Parsing checks the
file's own consistency (types, keys, step sizes, times); the check against the
FMUs' model descriptions is done by :mod:`orchestrator.check`, one layer up.

The configuration never refers to the project's Python packages: a component
is an FMU file, or ``builtin = "plant" | "controller"`` with ``links = N``,
meaning the project's own FMU, built in a subprocess and cached
(:mod:`orchestrator.builtin`).
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from .errors import ConfigError, suggest as _suggest
from .inputs import InputSpec, parse_inputs, set_input_field
from .names import NameMap, expand_endpoint
from .ssp import read_ssp

__all__ = [
    "MAX_LINKS",
    "links_limit_text",
    "ConfigError",
    "ComponentSpec",
    "ConnectionSpec",
    "GuardSpec",
    "InitializationSpec",
    "InputSpec",
    "SimulationSpec",
    "SystemConfig",
    "NameMap",
    "load_config",
    "default_config",
    "builtin_config",
    "expand_endpoint",
    "ORDERINGS",
]

#: the largest N of the project's FMUs: the plant FMU compiles generated straight-line code for its chain at
#: initialization, whose nested expressions grow with N past what Python's compiler accepts (a RecursionError at
#: N = 77 on CPython 3.11, measured; the margin covers the deeper call stack inside an FMU host); ``run --links N``,
#: ``build --links N`` and a configuration's ``links = N`` are refused above it before anything runs
MAX_LINKS = 60


def links_limit_text() -> str:
    """Why N is refused above :data:`MAX_LINKS`."""
    return (f"the project's FMUs take N from 2 to {MAX_LINKS} links (the plant's generated code for a longer chain "
            f"is too deeply nested for Python's compiler)")


ORDERINGS = ("gauss-seidel", "jacobi")
BUILTIN_KINDS = ("plant", "controller", "sensor")   # sensor: sensor_fmu, between plant and controller
ROLES = ("plant", "controller", "sensor", "other")


def _check_keys(table: Mapping, allowed, where: str, problems: list) -> None:
    for key in table:
        if key not in allowed:
            problems.append(f"{where}: unknown key {key!r}{_suggest(key, allowed)}; allowed: {', '.join(allowed)}")


@dataclass
class ComponentSpec:
    """One FMU of the system.

    Attributes
    ----------
    name : str
        Instance name, used in connections (``plant.q[1]``).
    fmu : Path or None
        Path of the FMU file (absolute, or relative to the configuration file).
    builtin : {"plant", "controller"} or None
        The project's own FMU instead of a file (then ``links`` is required).
    links : int or None
        Number of links N of a builtin component.
    role : {"plant", "controller", "other"}
        What the initialization sequence and the summary take it for.
    parameters : dict
        Start values set after instantiation (parameters, inputs), by name.
    names : dict
        Canonical name -> this FMU's name (see :class:`NameMap`).
    """

    name: str
    fmu: Path | None = None
    builtin: str | None = None
    links: int | None = None
    role: str = "other"
    parameters: dict = field(default_factory=dict)
    names: dict = field(default_factory=dict)

    @property
    def name_map(self) -> NameMap:
        return NameMap(self.names)


@dataclass
class ConnectionSpec:
    """``from`` (an output) drives ``to`` (an input); endpoints ``component.variable``.

    An endpoint may hold one index range, ``q[1..4]`` or ``angle_{1..4}``, which
    expands to one connection per index (both ends must expand alike).
    """

    source: str
    target: str


@dataclass
class GuardSpec:
    """Stop the run when ``variable`` (``component.name``) leaves [min, max].

    ``outcome``: ``"stop"`` (default: the run stops with status 1, a guard event) or ``"done"``
    (the run has reached its goal: status 0, e.g. ``plant.steps`` past K heel strikes for
    ``ga-walker walk``)."""

    variable: str
    min: float | None = None
    max: float | None = None
    description: str = ""
    outcome: str = "stop"


@dataclass
class InitializationSpec:
    """The initialization sequence.

    Attributes
    ----------
    reference : str or None
        Component initialized first whose ``q_ref[i]``, ``qd_ref[i]`` (canonical
        names, mapped through its ``names``) at t0 give the plant's start. None:
        the plant starts from its own ``q_start[i]``, ``qd_start[i]`` values.
    plant : str or None
        Component whose ``q_start[i]``, ``qd_start[i]`` are set.
    perturbation : dict
        Canonical ``q[i]`` / ``qd[i]`` -> offset added to the plant's start.
    """

    reference: str | None = None
    plant: str | None = None
    perturbation: dict = field(default_factory=dict)


@dataclass
class SimulationSpec:
    """Communication grid and ordering: t_k = start_time + k * step_size."""

    start_time: float = 0.0
    stop_time: float = 0.5
    step_size: float = 1e-3
    ordering: str = "gauss-seidel"
    order: list | None = None
    record_every: int = 1

    @property
    def n_steps(self) -> int:
        """Number of communication steps K = (stop_time - start_time) / step_size, a whole number
        (a step that does not divide the run is refused: :func:`dividing_steps`)."""
        return max(1, round((self.stop_time - self.start_time) / self.step_size))


@dataclass
class SystemConfig:
    """A whole system: components (in declaration order), connections, guards, recording."""

    components: dict[str, ComponentSpec]
    simulation: SimulationSpec = field(default_factory=SimulationSpec)
    connections: list[ConnectionSpec] | None = None
    initialization: InitializationSpec = field(default_factory=InitializationSpec)
    guards: list[GuardSpec] = field(default_factory=list)
    record: list[str] | None = None
    base_dir: Path = field(default_factory=Path.cwd)
    source: str = "<mapping>"
    #: the ``[[inputs]]`` signals, in declaration order (:mod:`orchestrator.inputs`)
    inputs: list[InputSpec] = field(default_factory=list)

    def with_overrides(self, step_size=None, stop_time=None, start_time=None, ordering=None,
                       parameters: Mapping[str, Any] | None = None,
                       inputs: Mapping[str, Any] | None = None) -> "SystemConfig":
        """A copy with the given simulation settings replaced, checked like the file's own.

        ``parameters`` maps ``component.variable`` to a value; ``inputs`` maps ``NAME.FIELD`` (an
        ``[[inputs]]`` table's name and a field of its pulse or step, e.g. ``push.start``) to a value.
        """
        new = copy.deepcopy(self)
        sim = new.simulation
        if step_size is not None:
            sim.step_size = step_size
        if stop_time is not None:
            sim.stop_time = stop_time
        if start_time is not None:
            sim.start_time = start_time
        if ordering is not None:
            sim.ordering = ordering
        problems: list[str] = []
        for key, value in (parameters or {}).items():
            comp, _, var = key.partition(".")
            if comp not in new.components or not var:
                problems.append(f"parameter override {key!r}: expected component.variable with a component among "
                                f"{', '.join(new.components)}{_suggest(comp, new.components)}")
                continue
            new.components[comp].parameters[var] = value
        for key, value in (inputs or {}).items():
            problems.extend(set_input_field(new.inputs, key, value, f"inputs.{key}"))
        _check_simulation(sim, problems)
        if problems:
            raise ConfigError(problems)
        return new

    def with_inputs(self, specs) -> "SystemConfig":
        """A copy with the ``[[inputs]]`` signals ``specs`` (InputSpecs) appended after its own (so that, where
        they drive the same variable, they win); their names must differ from the ones it has."""
        new = copy.deepcopy(self)
        problems: list[str] = []
        names = {s.name: s.where for s in new.inputs if s.name}
        for s in specs:
            if s.name and s.name in names:
                problems.append(f"{s.where}: name = {s.name!r} is already the name of {names[s.name]}; "
                                "names must differ")
            names.setdefault(s.name, s.where)
        if problems:
            raise ConfigError(problems)
        new.inputs.extend(copy.deepcopy(list(specs)))
        return new

    def by_role(self, role: str) -> list[str]:
        return [name for name, c in self.components.items() if c.role == role]


def _number(value, where: str, problems: list) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        problems.append(f"{where} must be a number, got {value!r}")
        return None
    return float(value)


#: a step divides the run when |K h - (stop_time - start_time)| <= DIVIDES_RTOL * (stop_time - start_time)
DIVIDES_RTOL = 1e-9


def _steps_in(span: float, h: float) -> int | None:
    """K when ``h`` divides ``span`` into K >= 1 steps (to :data:`DIVIDES_RTOL`), else None."""
    ratio = span / h
    k = round(ratio)
    return k if k >= 1 and abs(ratio - k) <= DIVIDES_RTOL * ratio else None


def _shortest(x: float, ok) -> str:
    """The shortest decimal text of ``x`` whose value still satisfies ``ok``."""
    for digits in range(1, 18):
        text = f"{x:.{digits}g}"
        if ok(float(text)):
            return text
    return repr(x)


def dividing_steps(span: float, h: float) -> list[float]:
    """Step sizes near ``h`` that divide a run of ``span`` seconds: the nearest below and above.

    Round values first (two significant digits, a decade either side of ``h``); when none
    divides, ``span / K`` for the step counts K around ``span / h``. With ``h`` longer than the
    run, the two longest steps that divide it.
    """
    e = math.floor(math.log10(h))
    round_ones = sorted(c for c in {float(f"{m}e{k}") for k in range(e - 2, e + 1) for m in range(10, 100)}
                        if c <= span * (1 + DIVIDES_RTOL) and _steps_in(span, c))
    below, above = [c for c in round_ones if c < h], [c for c in round_ones if c > h]
    if below or above:
        return below[-1:] + above[:1] if above else below[-2:][::-1]
    ratio = span / h
    counts = sorted({max(1, math.floor(ratio)), max(1, math.ceil(ratio))}, reverse=True)
    return [float(_shortest(span / k, lambda c, k=k: _steps_in(span, c) == k)) for k in counts]


def _step_problem(sim: SimulationSpec) -> str | None:
    """The refusal of a step that does not divide the run (or exceeds it), with the steps that would."""
    t0, t1, h = sim.start_time, sim.stop_time, sim.step_size
    span = t1 - t0
    if _steps_in(span, h):
        return None
    run = f"the {span:g} s run" + (f" (from {t0:g} to {t1:g} s)" if t0 else "")
    what = f"exceeds {run}" if h > span * (1 + DIVIDES_RTOL) else f"does not divide {run}"
    steps = [_shortest(c, lambda x: _steps_in(span, x)) for c in dividing_steps(span, h)]
    k = max(1, math.ceil(span / h - DIVIDES_RTOL * span / h))
    stop = _shortest(t0 + k * h, lambda x: _steps_in(x - t0, h) == k)
    return (f"simulation.step_size = {h:g} {what}; use {' or '.join(steps)}, or set stop_time = {stop} "
            "(the run ends exactly at stop_time)")


def _check_simulation(sim: SimulationSpec, problems: list) -> None:
    n0 = len(problems)
    h = sim.step_size
    if not isinstance(h, (int, float)) or isinstance(h, bool) or not math.isfinite(h) or h <= 0:
        problems.append(f"simulation.step_size must be a finite number > 0, got {h!r}")
    for key in ("start_time", "stop_time"):
        v = getattr(sim, key)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            problems.append(f"simulation.{key} must be a finite number, got {v!r}")
    if len(problems) == n0 and sim.stop_time <= sim.start_time:
        problems.append(f"simulation.stop_time ({sim.stop_time!r}) must be after start_time ({sim.start_time!r})")
    if len(problems) == n0 and (sim.stop_time - sim.start_time) / h > 1e8:
        problems.append(f"simulation: {(sim.stop_time - sim.start_time) / h:.3g} communication steps is too many "
                        "(more than 1e8); increase step_size")
    if len(problems) == n0:
        problem = _step_problem(sim)
        if problem:
            problems.append(problem)
    if sim.ordering not in ORDERINGS:
        problems.append(f"simulation.ordering must be one of {', '.join(ORDERINGS)}, got {sim.ordering!r}"
                        f"{_suggest(str(sim.ordering), ORDERINGS)}")
    if not isinstance(sim.record_every, int) or isinstance(sim.record_every, bool) or sim.record_every < 1:
        problems.append(f"simulation.record_every must be an integer >= 1, got {sim.record_every!r}")


_TOP_KEYS = ("format", "simulation", "components", "connections", "initialization", "guards", "record", "inputs")
_SIM_KEYS = ("start_time", "stop_time", "step_size", "ordering", "order", "record_every")
_COMP_KEYS = ("fmu", "builtin", "links", "role", "parameters", "names")
_INIT_KEYS = ("reference", "plant", "perturbation")
_GUARD_KEYS = ("variable", "min", "max", "description", "outcome")
_GUARD_OUTCOMES = ("stop", "done")


def config_from_mapping(data: Mapping, base_dir: Path | None = None, source: str = "<mapping>") -> SystemConfig:
    """Build a :class:`SystemConfig` from the parsed TOML mapping (format 1).

    Parameters
    ----------
    data : Mapping
        The parsed TOML document.
    base_dir : Path, optional
        The folder that relative FMU and table paths are read from (default: the working directory).
    source : str
        What to call the document in messages (its file name).

    Raises
    ------
    ConfigError
        Listing every problem found (unknown keys with suggestions, wrong types,
        bad step size or times, unknown component names).
    """
    problems: list[str] = []
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: a configuration is a table, got {type(data).__name__}")
    _check_keys(data, _TOP_KEYS, source, problems)
    fmt = data.get("format", 1)
    if fmt != 1:
        problems.append(f"{source}: format = {fmt!r} is not supported (this orchestrator reads format 1)")
    sim = _simulation_from(data.get("simulation", {}), problems)
    components = _components_from(data.get("components"), base_dir, source, problems)
    _check_order(sim, components, problems)
    connections = _connections_from(data["connections"], problems) if "connections" in data else None
    init = _initialization_from(data.get("initialization", {}), components, problems)
    guards = _guards_from(data.get("guards", []), problems)
    record = _record_from(data.get("record"), problems)
    inputs = parse_inputs(data["inputs"], base_dir, problems) if "inputs" in data else []
    for spec in inputs:
        comp = spec.variable.partition(".")[0]
        if components and comp not in components:
            problems.append(f"{spec.where}.variable: unknown component {comp!r}{_suggest(comp, components)} in "
                            f"{spec.variable!r}; components: {', '.join(components)}")
    if problems:
        raise ConfigError(problems)
    return SystemConfig(components=components, simulation=sim, connections=connections,
                        initialization=init, guards=guards, record=record, base_dir=base_dir, source=source,
                        inputs=inputs)


def _simulation_from(sim_t, problems: list) -> SimulationSpec:
    """The ``[simulation]`` table checked (times, step, ordering, order, record_every)."""
    sim = SimulationSpec()
    if not isinstance(sim_t, Mapping):
        problems.append("[simulation] must be a table")
        sim_t = {}
    _check_keys(sim_t, _SIM_KEYS, "[simulation]", problems)
    for key in ("start_time", "stop_time", "step_size"):
        if key in sim_t:
            v = _number(sim_t[key], f"simulation.{key}", problems)
            if v is not None:
                setattr(sim, key, v)
    if "ordering" in sim_t:
        sim.ordering = str(sim_t["ordering"]).lower()
    if "order" in sim_t:
        sim.order = list(sim_t["order"])
    if "record_every" in sim_t:
        sim.record_every = sim_t["record_every"]
    _check_simulation(sim, problems)
    return sim


def _components_from(comps_t, base_dir: Path, source: str, problems: list) -> dict:
    """The ``[components.NAME]`` tables checked, and at most one component per role."""
    components: dict[str, ComponentSpec] = {}
    if not isinstance(comps_t, Mapping) or not comps_t:
        problems.append(f"{source}: [components] is missing or empty: name at least one FMU "
                        "([components.plant] with fmu = \"...\" or builtin = \"plant\")")
        comps_t = {}
    for name, ct in comps_t.items():
        spec = _component_from(name, ct, base_dir, problems)
        if spec is not None:
            components[name] = spec
    for role in ("plant", "controller", "sensor"):
        having = [n for n, c in components.items() if c.role == role]
        if len(having) > 1:
            problems.append(f"{source}: more than one component has role {role!r}: {', '.join(having)}")
    return components


def _component_from(name: str, ct, base_dir: Path, problems: list) -> ComponentSpec | None:
    """One ``[components.NAME]`` table as a :class:`ComponentSpec` (None if it is not a table)."""
    where = f"[components.{name}]"
    if not isinstance(ct, Mapping):
        problems.append(f"{where} must be a table")
        return None
    if "." in name:
        problems.append(f"{where}: a component name must not contain '.'")
    _check_keys(ct, _COMP_KEYS, where, problems)
    spec = ComponentSpec(name=name)
    has_fmu, has_builtin = "fmu" in ct, "builtin" in ct
    if has_fmu == has_builtin:
        problems.append(f"{where}: give exactly one of fmu = \"path.fmu\" or builtin = \"plant\"|\"controller\"")
    if has_fmu:
        p = Path(str(ct["fmu"])).expanduser()
        spec.fmu = p if p.is_absolute() else (base_dir / p)
    if has_builtin:
        _builtin_from(spec, ct, where, problems)
    elif "links" in ct:
        problems.append(f"{where}: links applies to builtin components only (an FMU file has its own N)")
    role = ct.get("role", spec.builtin if spec.builtin in BUILTIN_KINDS else None)
    if role is None:
        role = name if name in ("plant", "controller", "sensor") else "other"
    if role not in ROLES:
        problems.append(f"{where}: role = {role!r} is not one of {', '.join(ROLES)}{_suggest(str(role), ROLES)}")
    spec.role = role
    params = ct.get("parameters", {})
    if not isinstance(params, Mapping):
        problems.append(f"{where}.parameters must be a table")
        params = {}
    for k, v in params.items():
        if not isinstance(v, (bool, int, float, str)):
            problems.append(f"{where}.parameters: {k!r} = {v!r} is not a number, boolean or string")
    spec.parameters = dict(params)
    names = ct.get("names", {})
    if not isinstance(names, Mapping) or not all(isinstance(v, str) for v in names.values()):
        problems.append(f"{where}.names must be a table of strings (canonical name = \"its name\")")
        names = {}
    spec.names = dict(names)
    try:
        NameMap(spec.names)
    except ConfigError as e:
        problems.extend(f"{where}.{p}" for p in e.problems)
    return spec


def _builtin_from(spec: ComponentSpec, ct: Mapping, where: str, problems: list) -> None:
    """A builtin component's kind and its ``links`` (an integer from 2 to the limit)."""
    kind = ct["builtin"]
    if kind not in BUILTIN_KINDS:
        problems.append(f"{where}: builtin = {kind!r} is not one of {', '.join(BUILTIN_KINDS)}"
                        f"{_suggest(str(kind), BUILTIN_KINDS)}")
    spec.builtin = kind
    links = ct.get("links")
    if isinstance(links, bool) or not isinstance(links, int) or links < 2:
        problems.append(f"{where}: builtin components need links = N, an integer >= 2, got {links!r}")
    elif links > MAX_LINKS:
        problems.append(f"{where}: links = {links}: {links_limit_text()}")
    spec.links = links


def _check_order(sim: SimulationSpec, components: dict, problems: list) -> None:
    """``simulation.order``, where given, lists every component once."""
    if sim.order is None:
        return
    for n in sim.order:
        if n not in components:
            problems.append(f"simulation.order: unknown component {n!r}{_suggest(str(n), components)}")
    if sorted(sim.order) != sorted(components):
        problems.append(f"simulation.order must list every component once: {', '.join(components)}")


def _connections_from(conns, problems: list) -> list:
    """The ``[[connections]]`` tables (each exactly ``from`` and ``to``)."""
    connections = []
    if not isinstance(conns, list):
        problems.append("connections must be an array of tables ([[connections]] with from = ..., to = ...)")
        conns = []
    for i, ct in enumerate(conns):
        where = f"connections[{i}]"
        if not isinstance(ct, Mapping) or set(ct) != {"from", "to"}:
            problems.append(f"{where}: needs exactly the keys from and to, got {ct!r}")
            continue
        connections.append(ConnectionSpec(str(ct["from"]), str(ct["to"])))
    return connections


def _initialization_from(init_t, components: dict, problems: list) -> InitializationSpec:
    """The ``[initialization]`` table: the plant and the reference (by default the components with those roles;
    ``"none"``: no reference start) and the perturbation ``q[i]``/``qd[i]`` offsets."""
    init = InitializationSpec()
    if not isinstance(init_t, Mapping):
        problems.append("[initialization] must be a table")
        init_t = {}
    _check_keys(init_t, _INIT_KEYS, "[initialization]", problems)
    plants = [n for n, c in components.items() if c.role == "plant"]
    ctrls = [n for n, c in components.items() if c.role == "controller"]
    init.plant = init_t.get("plant", plants[0] if plants else None) or None
    init.reference = init_t.get("reference", ctrls[0] if ctrls else None) or None
    if init.reference in ("none", "None"):
        init.reference = None
    for key in ("plant", "reference"):
        v = getattr(init, key)
        if v is not None and v not in components:
            problems.append(f"initialization.{key}: unknown component {v!r}{_suggest(str(v), components)}")
    pert = init_t.get("perturbation", {})
    if not isinstance(pert, Mapping):
        problems.append("initialization.perturbation must be a table of \"q[i]\" = offset")
        pert = {}
    for k, v in pert.items():
        if not re.match(r"^(q|qd)\[\d+\]$", k):
            problems.append(f"initialization.perturbation: key {k!r} is not q[i] or qd[i]")
        val = _number(v, f"initialization.perturbation.{k}", problems)
        if val is not None and not math.isfinite(val):
            problems.append(f"initialization.perturbation.{k} must be finite, got {v!r}")
    if pert and init.plant is None:
        problems.append("initialization.perturbation needs a plant (initialization.plant or a component with "
                        "role plant)")
    init.perturbation = {k: float(v) for k, v in pert.items() if isinstance(v, (int, float))}
    return init


def _guards_from(guards_t, problems: list) -> list:
    """The ``[[guards]]`` tables (a variable, min and/or max, an outcome)."""
    guards = []
    if not isinstance(guards_t, list):
        problems.append("guards must be an array of tables ([[guards]] with variable, min and/or max)")
        guards_t = []
    for i, gt in enumerate(guards_t):
        where = f"guards[{i}]"
        if not isinstance(gt, Mapping) or "variable" not in gt:
            problems.append(f"{where}: needs variable = \"component.name\" and min and/or max")
            continue
        _check_keys(gt, _GUARD_KEYS, where, problems)
        g = GuardSpec(variable=str(gt["variable"]), description=str(gt.get("description", "")))
        outcome = gt.get("outcome", "stop")
        if outcome not in _GUARD_OUTCOMES:
            problems.append(f"{where}.outcome = {outcome!r} must be one of {', '.join(map(repr, _GUARD_OUTCOMES))} "
                            f"(stop: the run stops as a guard event; done: the run has reached its goal)")
        else:
            g.outcome = outcome
        for key in ("min", "max"):
            if key in gt:
                setattr(g, key, _number(gt[key], f"{where}.{key}", problems))
        if g.min is None and g.max is None:
            problems.append(f"{where}: give min and/or max")
        guards.append(g)
    return guards


def _record_from(record, problems: list):
    """The ``record`` list of ``component.pattern`` strings (``[record] variables = [...]`` or a bare list;
    None: the default)."""
    if record is None:
        return None
    if isinstance(record, Mapping):
        _check_keys(record, ("variables",), "[record]", problems)
        record = record.get("variables")
    if not isinstance(record, list) or not all(isinstance(r, str) for r in record):
        problems.append("record.variables must be an array of \"component.pattern\" strings")
        return None
    return record


def default_config() -> SystemConfig:
    """The embedded default: the 4-link default scenario (``orchestrator/default_system.toml``)."""
    text = resources.files("orchestrator").joinpath("default_system.toml").read_text(encoding="utf-8")
    return config_from_mapping(tomllib.loads(text), base_dir=Path.cwd(), source="<embedded default system>")


def builtin_config(links: int = 4, stop_time: float = 0.5, step_size: float = 1e-3) -> SystemConfig:
    """The project's controller driving the project's plant for ``links`` links.

    For ``links == 4`` this is the default scenario; for other N it uses the
    builtin FMUs' defaults, no perturbation, and a guard on the hip ``y[N//2] >= 0``.
    """
    if links == 4:
        cfg = default_config()
        return cfg.with_overrides(step_size=step_size, stop_time=stop_time)
    data = {
        "simulation": {"stop_time": stop_time, "step_size": step_size},
        "components": {"controller": {"builtin": "controller", "links": links},
                       "plant": {"builtin": "plant", "links": links}},
        "guards": [{"variable": f"plant.y[{max(1, links // 2)}]", "min": 0.0, "description": "hip above the ground"}],
    }
    return config_from_mapping(data, source=f"<builtin {links}-link system>")


def load_config(source=None) -> SystemConfig:
    """Read a configuration.

    Parameters
    ----------
    source : None, str, Path, mapping or SystemConfig
        None: the embedded default system. A path: a TOML file (``.toml``; relative
        FMU paths in it are relative to the file's folder) or an SSP archive
        (``.ssp``). A mapping: the parsed TOML content. A SystemConfig is returned
        unchanged.

    Raises
    ------
    ConfigError
        When the file is missing, unreadable, not TOML, or inconsistent.
    """
    if source is None:
        return default_config()
    if isinstance(source, SystemConfig):
        return source
    if isinstance(source, Mapping):
        return config_from_mapping(source)
    path = Path(source)
    if not path.exists():
        raise ConfigError(f"configuration file {str(path)!r} does not exist")
    if path.is_dir():
        raise ConfigError(f"configuration {str(path)!r} is a folder, not a file")
    if path.suffix.lower() == ".ssp":
        data, folder = read_ssp(path)
        return config_from_mapping(data, base_dir=folder, source=str(path))
    if path.suffix.lower() == ".fmu":
        raise ConfigError(f"{str(path)!r} is an FMU, not a system configuration: write a .toml that names it "
                          "(see `ga-walker run --help`)")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read configuration {str(path)!r}: {e}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"configuration {str(path)!r} is not valid TOML: {e}") from None
    return config_from_mapping(data, base_dir=path.resolve().parent, source=str(path))
