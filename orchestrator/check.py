"""Check a configuration against the FMUs' model descriptions, before anything runs.

:func:`resolve_system` turns a :class:`~orchestrator.config.SystemConfig` into a
:class:`ResolvedSystem`: every FMU read (``fmpy.read_model_description``),
every name resolved to a value reference, the connections expanded and typed,
the initialization sequence's variables found, the evaluation order fixed.
All problems are collected and raised together as one
:class:`~orchestrator.config.ConfigError`; warnings (an input left unconnected)
are returned in :attr:`ResolvedSystem.warnings`.
"""

from __future__ import annotations

import math
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from .builtin import BuildError, builtin_fmu
from .config import ComponentSpec, SystemConfig
from .errors import ConfigError, suggest as _suggest
from .inputs import Signal
from .names import expand_endpoint, split_endpoint

__all__ = ["ResolvedComponent", "ResolvedConnection", "ResolvedInput", "ResolvedSystem", "resolve_system", "read_fmu"]

#: the plant's inputs of a push at the hip (N): left unconnected by the standard wiring without a warning, for
#: ``[[inputs]]`` signals (``ga-walker walk --push``) to drive
PUSH_INPUTS = ("F_ext_x", "F_ext_y")

_PY_TYPES = {"Real": (float, int), "Integer": (int,), "Enumeration": (int,), "Boolean": (bool,), "String": (str,)}


@dataclass
class ResolvedComponent:
    """A component with its FMU read: model description, variables by name, name map."""

    spec: ComponentSpec
    path: Path
    model_description: object
    variables: dict
    n_links: int | None = None
    feedthrough: bool = True

    @property
    def name(self) -> str:
        return self.spec.name

    def find(self, name: str):
        """The ModelVariable for ``name`` (the FMU's own name, else a mapped canonical name), or None."""
        if name in self.variables:
            return self.variables[name]
        actual = self.spec.name_map.to_actual(name)
        return self.variables.get(actual)

    def canonical(self, actual: str) -> str:
        """Canonical name of the FMU variable ``actual`` (itself when unmapped)."""
        c = self.spec.name_map.to_canonical(actual)
        return c if c is not None else actual


@dataclass
class ResolvedConnection:
    source: str
    source_var: object
    target: str
    target_var: object

    def __str__(self):
        return f"{self.source}.{self.source_var.name} -> {self.target}.{self.target_var.name}"


@dataclass
class ResolvedInput:
    """The input signals of one FMU input: the ``[[inputs]]`` tables on it (declaration order: the last active
    one applies), and its base value (where none is active)."""

    component: str
    variable: object                      # the ModelVariable
    signals: list                         # [orchestrator.inputs.Signal]
    base: object                          # the configured start value, else the model description's, else 0

    @property
    def endpoint(self) -> str:
        return f"{self.component}.{self.variable.name}"

    def value_at(self, k: int, t: float):
        """The value the master sets at t_k = t0 + k h."""
        for sig in reversed(self.signals):
            if sig.active(k):
                return sig.value_at(k, t)
        return self.base


@dataclass
class ResolvedSystem:
    """Everything the master needs, checked."""

    config: SystemConfig
    components: dict[str, ResolvedComponent]
    connections: list[ResolvedConnection]
    order: list[str]
    parameters: dict[str, list]            # component -> [(ModelVariable, value)]
    reference_vars: list | None = None     # [(q_ref[i] var, qd_ref[i] var)] on the reference component
    start_vars: list | None = None         # [(q_start[i] var, qd_start[i] var)] on the plant
    n_links: int | None = None
    guards: list = field(default_factory=list)   # [(GuardSpec, component, ModelVariable)]
    record: list = field(default_factory=list)   # [(column, component, ModelVariable)]
    warnings: list = field(default_factory=list)
    inputs: list = field(default_factory=list)   # [ResolvedInput], one per driven variable

    def driven_input(self, component: str, var) -> "ResolvedInput | None":
        """The ResolvedInput of ``component``'s variable ``var``, if [[inputs]] drive it."""
        for ri in self.inputs:
            if ri.component == component and ri.variable.name == var.name:
                return ri
        return None

    def link_length_vars(self):
        """``(plant component name, [l[1] ... l[N] variables])`` for drawing, or None when the
        plant has no Real ``l[i]`` parameters."""
        plant = self.config.initialization.plant
        if plant is None or not self.n_links or plant not in self.components:
            return None
        comp = self.components[plant]
        found = [comp.find(f"l[{i}]") for i in range(1, self.n_links + 1)]
        if any(v is None or v.type != "Real" for v in found):
            return None
        return plant, found


def read_fmu(path: Path, where: str):
    """Read an FMU's model description; raise ConfigError saying what is wrong with the file."""
    import fmpy
    from fmpy import read_model_description

    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{where}: FMU file {str(path)!r} does not exist")
    if path.is_dir():
        raise ConfigError(f"{where}: {str(path)!r} is a folder, not an FMU file")
    if path.stat().st_size == 0:
        raise ConfigError(f"{where}: {str(path)!r} is empty, not an FMU")
    if not zipfile.is_zipfile(path):
        raise ConfigError(f"{where}: {str(path)!r} is not an FMU (not a zip archive)")
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise ConfigError(f"{where}: {str(path)!r} is not a readable FMU (truncated or corrupt archive: {e})") from None
    if bad is not None:
        raise ConfigError(f"{where}: {str(path)!r} is corrupt (bad member {bad!r})")
    if "modelDescription.xml" not in names:
        raise ConfigError(f"{where}: {str(path)!r} is not an FMU (no modelDescription.xml in the archive)")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as e:  # fmpy raises plain exceptions for bad XML
        raise ConfigError(f"{where}: {str(path)!r} has an unreadable modelDescription.xml: {e}") from None
    if md.fmiVersion not in ("2.0", "3.0"):
        raise ConfigError(f"{where}: {str(path)!r} is an FMI {md.fmiVersion} FMU; this orchestrator runs FMI 2.0 "
                          "and 3.0 co-simulation FMUs")
    if md.coSimulation is None:
        raise ConfigError(f"{where}: {str(path)!r} has no co-simulation interface (model exchange only); "
                          "the orchestrator needs a co-simulation FMU")
    try:
        platforms = fmpy.supported_platforms(str(path))
    except Exception:  # pragma: no cover
        platforms = []
    if fmpy.platform not in platforms:
        raise ConfigError(f"{where}: {str(path)!r} has no binary for this platform ({fmpy.platform}); it has "
                          f"{', '.join(platforms) or 'none'}")
    if md.fmiVersion == "3.0":
        _normalize_fmi3(md)
    return md


#: FMI 3.0 scalar types the master exchanges, as their FMI 2.0 names
_FMI3_TYPES = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean", "String": "String"}


def _normalize_fmi3(md) -> None:
    """Give FMI 3.0 scalars the FMI 2.0 type names (Float64 -> Real, Int32 -> Integer).

    Arrays and other types (Float32, Int8..UInt64, Binary, Clock) keep their FMI 3.0 name
    and so can be neither connected nor recorded.
    """
    for v in md.modelVariables:
        if v.type in _FMI3_TYPES and not getattr(v, "dimensions", None):
            v.type = _FMI3_TYPES[v.type]


def _component_path(spec: ComponentSpec, warnings: list) -> Path:
    if spec.builtin is not None:
        try:
            return builtin_fmu(spec.builtin, spec.links, warn=warnings.append)
        except BuildError as e:
            raise ConfigError(f"[components.{spec.name}]: {e}") from None
    return Path(spec.fmu)


def _count_links(comp: ResolvedComponent, causality: str) -> int:
    n = 0
    while True:
        v = comp.find(f"q[{n + 1}]")
        if v is None or v.causality != causality:
            return n
        n += 1


def _has_feedthrough(md) -> bool:
    inputs = [v for v in md.modelVariables if v.causality == "input"]
    if not inputs:
        return False
    for unknown in md.outputs:
        if unknown.dependencies is None:  # not declared: may depend on everything
            return True
        if any(d.causality == "input" for d in unknown.dependencies):
            return True
    return False


def _unknown(comp: ResolvedComponent, name: str, where: str) -> str:
    mapped = comp.spec.name_map.to_actual(name)
    via = f" (mapped to {mapped!r} by [components.{comp.name}.names])" if mapped != name else ""
    return (f"{where}: unknown variable {comp.name}.{name}{via}{_suggest(mapped, comp.variables)}"
            f"{'' if _suggest(mapped, comp.variables) else ' (no similar name in ' + comp.path.name + ')'}")


def _check_value(var, value, where: str) -> str | None:
    kinds = _PY_TYPES.get(var.type, ())
    if isinstance(value, bool) and var.type != "Boolean":
        return f"{where}: type mismatch: {var.name} is {var.type}, got the boolean {value!r}"
    if not isinstance(value, kinds):
        return f"{where}: type mismatch: {var.name} is {var.type}, got {type(value).__name__} {value!r}"
    if var.type == "Real" and not math.isfinite(float(value)):
        return f"{where}: {var.name} = {value!r} is not finite"
    return None


def _grid_time(sim, k: int) -> float:
    return sim.start_time + k * sim.step_size


def _endpoint_component(endpoint: str, where: str, comps: dict, problems: list):
    """``(component name, variable name, component)`` of ``"component.variable"``, or None with the problem added
    (a malformed endpoint, an unknown component with the nearest names)."""
    try:
        comp_name, var_name = split_endpoint(endpoint, where)
    except ConfigError as e:
        problems.extend(e.problems)
        return None
    if comp_name not in comps:
        problems.append(f"{where}: unknown component {comp_name!r}{_suggest(comp_name, comps)}")
        return None
    return comp_name, var_name, comps[comp_name]


def _resolve_inputs(config: SystemConfig, comps: dict, driven: dict, problems: list, warnings: list) -> list:
    """The ``[[inputs]]`` signals, each on an input of its component that no connection drives, its values of the
    variable's type; grouped per variable. Warnings: a pulse that no communication point sees, or that starts or
    ends between points (then it is applied on the points inside its window: the impulse is the value times a
    whole number of steps), a pulse or step after the stop time."""
    sim = config.simulation
    by_var: dict = {}
    for spec in config.inputs:
        found = _signal_target(spec, comps, driven, problems)
        if found is None:
            continue
        comp_name, comp, var = found
        cast = {"Real": float, "Integer": int, "Enumeration": int, "Boolean": bool}[var.type]
        continuous = var.type == "Real" and var.variability not in ("discrete", "tunable")
        sig = Signal(spec, sim.start_time, sim.step_size, continuous=continuous, cast=cast)
        entry = by_var.setdefault((comp_name, var.name), (comp, var, []))
        if entry[2] and spec.kind == "table":
            problems.append(f"{spec.label}: a table drives {comp_name}.{var.name} at every time, so the [[inputs]] "
                            f"before it on that variable ({', '.join(s.spec.label for s in entry[2])}) would never "
                            f"apply: declare the table first (the pulses and steps after it replace it on their "
                            f"windows)")
            continue
        entry[2].append(sig)
        if spec.kind in ("pulse", "step"):
            _warn_off_grid(sim, sig, f"{spec.label}: {spec.describe()} on {comp_name}.{var.name}", warnings)
    out = []
    for (comp_name, vname), (comp, var, sigs) in by_var.items():
        _warn_overlaps(sigs, f"{comp_name}.{vname}", warnings)
        out.append(ResolvedInput(component=comp_name, variable=var, signals=sigs, base=_signal_base(comp, var)))
    return out


def _signal_target(spec, comps: dict, driven: dict, problems: list):
    """``(component name, component, variable)`` that one ``[[inputs]]`` signal drives, checked (an input no
    connection drives, a type a signal can drive, values of that type); None with the problem noted."""
    where = spec.label
    found = _endpoint_component(spec.variable, where, comps, problems)
    if found is None:
        return None
    comp_name, var_name, comp = found
    var = comp.find(var_name)
    if var is None:
        inputs = [v.name for v in comp.variables.values() if v.causality == "input"]
        near = _suggest(comp.spec.name_map.to_actual(var_name), inputs)
        problems.append(f"{where}: unknown variable {comp_name}.{var_name}"
                        + (near or f"; the inputs of {comp.path.name}: {', '.join(inputs) or 'none'}"))
        return None
    if var.causality != "input":
        problems.append(f"{where}: causality mismatch: {comp_name}.{var.name} is {var.causality}; [[inputs]] drive "
                        f"inputs (causality input) only")
        return None
    if var.type not in ("Real", "Integer", "Enumeration", "Boolean"):
        problems.append(f"{where}: type mismatch: {comp_name}.{var.name} is {var.type}; an input signal drives a "
                        f"Real, Integer or Boolean input")
        return None
    key = (comp_name, var.name)
    if key in driven:
        problems.append(f"{where}: {comp_name}.{var.name} is already driven by the connection from {driven[key]}; "
                        f"an input takes either a connection or [[inputs]] signals")
        return None
    values = [spec.value] if spec.kind != "table" else [r[1] for r in spec.rows]
    bad = next((x for x in values if not _signal_value_ok(var.type, x)), None)
    if bad is not None:
        need = {"Real": "a number", "Integer": "a whole number", "Enumeration": "a whole number",
                "Boolean": "true or false (in a CSV table 0 or 1)"}[var.type]
        problems.append(f"{where}: type mismatch: {comp_name}.{var.name} is {var.type}, its signal values must be "
                        f"{need}, got {bad!r}")
        return None
    return comp_name, comp, var


def _warn_off_grid(sim, sig, what: str, warnings: list) -> None:
    """A warning for a pulse or step outside the run, between two points, or starting or ending off the grid."""
    t0, h, K = sim.start_time, sim.step_size, sim.n_steps
    spec = sig.spec
    k_on, k_off = sig.steps()
    if k_on > K or (k_off is not None and k_off <= 0):
        warnings.append(f"{what} lies outside the run (t = {t0:g} to {_grid_time(sim, K):g} s): it never "
                        f"applies")
    elif spec.kind == "pulse" and k_off <= k_on:
        warnings.append(f"{what} falls between two communication points (h = {h:g} s): no step sees it, it "
                        f"is not applied")
    elif spec.kind == "pulse":
        on_grid = all(abs((x - t0) / h - round((x - t0) / h)) <= 1e-6
                      for x in (spec.start, spec.start + spec.duration))
        if not on_grid:
            n = k_off - k_on
            warnings.append(f"{what} starts or ends between communication points: it is applied at "
                            f"t = {_grid_time(sim, k_on):.6g} s to {_grid_time(sim, k_off - 1):.6g} s, held "
                            f"over {n} step{'s' * (n != 1)} of h = {h:g} s ({n * h:.6g} s in all, impulse "
                            f"{float(spec.value) * n * h:.6g} instead of "
                            f"{float(spec.value) * spec.duration:.6g})")
    elif spec.kind == "step" and abs((spec.start - t0) / h - round((spec.start - t0) / h)) > 1e-6:
        warnings.append(f"{what} starts between communication points: it applies from "
                        f"t = {_grid_time(sim, k_on):.6g} s on")


def _warn_overlaps(sigs: list, name: str, warnings: list) -> None:
    """A warning for each two pulses on one variable whose windows overlap (the later one applies)."""
    pulses = [s for s in sigs if s.spec.kind == "pulse"]
    for i, a in enumerate(pulses):
        for b in pulses[i + 1:]:
            (a0, a1), (b0, b1) = a.steps(), b.steps()
            if max(a0, b0) < min(a1, b1):
                warnings.append(f"{a.spec.label} and {b.spec.label} overlap on {name}: where both "
                                f"are active the later one, {b.spec.label}, applies (they do not add up)")


def _signal_base(comp: ResolvedComponent, var):
    """The value of a signalled input where no signal is active: the configured parameter value, else its start
    value, else 0, of the variable's type."""
    given = {comp.find(k).name: v for k, v in comp.spec.parameters.items() if comp.find(k) is not None}
    base = given.get(var.name, var.start if var.start is not None else 0)
    try:
        return {"Real": float, "Integer": int, "Enumeration": int, "Boolean": _to_bool}[var.type](base)
    except (TypeError, ValueError):
        return 0


def _signal_value_ok(vtype: str, x) -> bool:
    if vtype == "Boolean":
        return isinstance(x, bool) or (isinstance(x, (int, float)) and x in (0, 1))
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    if vtype in ("Integer", "Enumeration"):
        return float(x).is_integer() and abs(x) < 2 ** 31
    return math.isfinite(x)


def _to_bool(x) -> bool:
    if isinstance(x, str):
        return x.strip().lower() in ("true", "1")
    return bool(x)


def _topological_order(config: SystemConfig, comps: dict, conns: list, problems: list) -> list[str]:
    if config.simulation.order is not None:
        return list(config.simulation.order)
    names = list(comps)
    deps = {n: set() for n in names}  # n must come after deps[n]
    for c in conns:
        if comps[c.target].feedthrough and c.source != c.target:
            deps[c.target].add(c.source)
    order: list[str] = []
    remaining = list(names)
    while remaining:
        ready = [n for n in remaining if deps[n] <= set(order)]
        if not ready:
            problems.append("algebraic loop: the components " + ", ".join(remaining) + " feed each other through "
                            "direct feedthrough; set simulation.order explicitly to break it")
            return order + remaining
        order.append(ready[0])
        remaining.remove(ready[0])
    return order


def resolve_system(config: SystemConfig) -> ResolvedSystem:
    """Read every FMU and check the configuration against the model descriptions.

    Returns
    -------
    ResolvedSystem
        The components with their model descriptions, the connections, the parameters to set,
        the initialization variables, the guards, the recorded columns and the stepping order.

    Raises
    ------
    ConfigError
        Listing every problem: missing or non-FMU file, no co-simulation, unknown
        variable (with the closest names), causality or type mismatch, plant and
        controller with a different number of links, missing initialization
        variables, a doubly driven input, an algebraic loop.
    """
    problems: list[str] = []
    warnings: list[str] = []
    comps = _read_components(config, warnings)
    roles = _Roles(comps)
    n_links = _link_counts(comps, roles, problems)
    pairs = _connection_pairs(config, comps, roles, n_links, problems, warnings)
    conns, driven = _resolve_connections(pairs, comps, problems)
    resolved_inputs = _resolve_inputs(config, comps, driven, problems, warnings)
    _warn_unconnected(config, comps, driven, resolved_inputs, roles.sensor is not None, warnings)
    params = _resolve_parameters(comps, problems)
    _standard_parameters(config, comps, params)
    if config.connections is None and roles.sensor is not None and roles.ctrl is not None:
        _sensed_parameters(config, roles.ctrl, roles.sensor, params)
    resolved = ResolvedSystem(config=config, components=comps, connections=conns, order=[], parameters=params,
                              n_links=n_links, warnings=warnings, inputs=resolved_inputs)
    _resolve_initialization(resolved, problems)
    _resolve_guards(resolved, problems)
    resolved.record = _resolve_record(config, comps, resolved_inputs, problems)
    resolved.order = _topological_order(config, comps, conns, problems)
    if problems:
        raise ConfigError(problems)
    return resolved


def _read_components(config: SystemConfig, warnings: list) -> dict:
    """Every component's FMU read (its model description and variables); raise with every unreadable one."""
    problems: list[str] = []
    comps: dict[str, ResolvedComponent] = {}
    for name, spec in config.components.items():
        where = f"[components.{name}]"
        try:
            path = _component_path(spec, warnings)
            md = read_fmu(path, where)
        except ConfigError as e:
            problems.extend(e.problems)
            continue
        variables = {v.name: v for v in md.modelVariables}
        comps[name] = ResolvedComponent(spec=spec, path=path, model_description=md, variables=variables,
                                        feedthrough=_has_feedthrough(md))
    if problems:
        raise ConfigError(problems)
    return comps


class _Roles:
    """The first plant, controller and sensor among the components (None where there is none)."""

    def __init__(self, comps: dict):
        def first(role):
            return next((c for c in comps.values() if c.spec.role == role), None)
        self.plant, self.ctrl, self.sensor = first("plant"), first("controller"), first("sensor")


def _link_counts(comps: dict, roles: _Roles, problems: list):
    """Count each component's links (a plant's outputs q[i], a controller's or a sensor's inputs q[i]), check
    that they agree and return the system's N (the plant's, else the controller's; None if neither tells)."""
    for comp in comps.values():
        if comp.spec.role == "plant":
            comp.n_links = _count_links(comp, "output")
        elif comp.spec.role in ("controller", "sensor"):
            comp.n_links = _count_links(comp, "input")
    plant, ctrl, sensor = roles.plant, roles.ctrl, roles.sensor
    if (sensor is not None and plant is not None and sensor.n_links and plant.n_links
            and sensor.n_links != plant.n_links):
        problems.append(f"plant and sensor have a different number of links: {plant.name} has N = {plant.n_links}, "
                        f"{sensor.name} has N = {sensor.n_links} (inputs q[1]..q[{sensor.n_links}])")
    if plant is not None and ctrl is not None and plant.n_links and ctrl.n_links and plant.n_links != ctrl.n_links:
        problems.append(f"plant and controller have a different number of links: {plant.name} has N = "
                        f"{plant.n_links} (outputs q[1]..q[{plant.n_links}]), {ctrl.name} has N = {ctrl.n_links} "
                        f"(inputs q[1]..q[{ctrl.n_links}])")
    for c in (plant, ctrl):
        if c is not None and c.spec.links is not None and c.n_links and c.n_links != c.spec.links:
            problems.append(f"[components.{c.name}]: links = {c.spec.links} but the FMU has N = {c.n_links}")
    if plant is not None and plant.n_links:
        return plant.n_links
    if ctrl is not None and ctrl.n_links:
        return ctrl.n_links
    return None


def _connection_pairs(config: SystemConfig, comps: dict, roles: _Roles, n_links, problems: list,
                      warnings: list) -> list:
    """The connections as ``("comp.var", "comp.var")`` pairs: the configured ones expanded, or the standard
    wiring of a plant and a controller (and a sensor)."""
    if config.connections is not None:
        return _configured_pairs(config, problems)
    plant, ctrl, sensor = roles.plant, roles.ctrl, roles.sensor
    if plant is not None and ctrl is None and len(comps) == 1:
        warnings.append(f"no controller: {plant.name} runs alone, its inputs keep their start values"
                        + (" (but those [[inputs]] signals drive)" if config.inputs else ""))
        return []                # the plant alone (e.g. passive walking): its inputs keep their starts
    if plant is None or ctrl is None or (sensor is not None and len(comps) != 3):
        problems.append("no [[connections]] given and no plant/controller pair (and at most a sensor) for the "
                        "standard wiring: "
                        "add [[connections]] tables with from = \"a.y\", to = \"b.u\"")
        return []
    if sensor is not None:
        return _sensed_wiring(plant, sensor, ctrl, n_links or 0)
    n = n_links or 0
    pairs = [(f"{plant.name}.q[{i}]", f"{ctrl.name}.q[{i}]") for i in range(1, n + 1)]
    pairs += [(f"{plant.name}.qd[{i}]", f"{ctrl.name}.qd[{i}]") for i in range(1, n + 1)]
    pairs += [(f"{ctrl.name}.tau[{i}]", f"{plant.name}.tau[{i}]") for i in range(2, n + 1)]
    # walking: the plant's heel strikes restart the controller's step (when both FMUs have them)
    for name in ("steps", "t_impact"):
        pv, cv = plant.find(name), ctrl.find(name)         # through each one's names table
        if pv is not None and cv is not None and pv.causality == "output" and cv.causality == "input":
            pairs.append((f"{plant.name}.{name}", f"{ctrl.name}.{name}"))
    return pairs


def _configured_pairs(config: SystemConfig, problems: list) -> list:
    """The ``[[connections]]`` tables expanded (``q[1:4]`` ranges) into single-variable pairs."""
    pairs = []
    for i, cs in enumerate(config.connections):
        where = f"connections[{i}]"
        try:
            src, dst = expand_endpoint(cs.source, where), expand_endpoint(cs.target, where)
        except ConfigError as e:
            problems.extend(e.problems)
            continue
        if len(src) != len(dst):
            problems.append(f"{where}: {cs.source!r} expands to {len(src)} variables but {cs.target!r} "
                            f"to {len(dst)}")
            continue
        pairs += [(f"{a}.{b}", f"{c}.{d}") for (a, b), (c, d) in zip(src, dst)]
    return pairs


def _connection_end(comps: dict, endpoint: str, causality: str, where: str, problems: list):
    """``(component, variable)`` of one end of a connection, or None with the problem noted."""
    comp_name, var_name = split_endpoint(endpoint, where)
    if comp_name not in comps:
        problems.append(f"{where}: unknown component {comp_name!r}{_suggest(comp_name, comps)}")
        return None
    comp = comps[comp_name]
    var = comp.find(var_name)
    if var is None:
        problems.append(_unknown(comp, var_name, where))
        return None
    if var.causality != causality:
        problems.append(f"{where}: causality mismatch: {comp_name}.{var.name} is {var.causality}, "
                        "a connection " + ("starts at an output" if causality == "output"
                                           else "ends at an input"))
        return None
    return comp_name, var


def _resolve_connections(pairs: list, comps: dict, problems: list):
    """The pairs checked (ends exist, causality, type, each input driven once): the connections and the
    ``{(component, input): "source"}`` map of what drives each input."""
    conns: list[ResolvedConnection] = []
    driven: dict[tuple, str] = {}
    for src, dst in pairs:
        where = f"connection {src} -> {dst}"
        ends = [_connection_end(comps, src, "output", where, problems),
                _connection_end(comps, dst, "input", where, problems)]
        if None in ends:
            continue
        (sc, sv), (tc, tv) = ends
        if sv.type != tv.type:
            problems.append(f"{where}: type mismatch: {sc}.{sv.name} is {sv.type}, {tc}.{tv.name} is {tv.type}")
            continue
        key = (tc, tv.name)
        if key in driven:
            problems.append(f"{where}: {tc}.{tv.name} is already driven by {driven[key]}")
            continue
        driven[key] = f"{sc}.{sv.name}"
        conns.append(ResolvedConnection(sc, sv, tc, tv))
    return conns, driven


def _warn_unconnected(config: SystemConfig, comps: dict, driven: dict, resolved_inputs: list, with_sensor: bool,
                      warnings: list) -> None:
    """A warning for each input that neither a connection nor an ``[[inputs]]`` signal drives (but those the
    standard wiring leaves alone on purpose)."""
    signalled = {(ri.component, ri.variable.name) for ri in resolved_inputs}
    for comp in comps.values():
        for v in comp.variables.values():
            if v.causality != "input" or (comp.name, v.name) in driven or (comp.name, v.name) in signalled:
                continue
            if (config.connections is None and comp.spec.role == "plant"
                    and comp.canonical(v.name) in PUSH_INPUTS):
                continue       # the standard wiring leaves the push at the hip to [[inputs]] (0 without)
            if (config.connections is None and comp.spec.role == "controller"
                    and _unused_by_standard_wiring(comp.canonical(v.name) or v.name, with_sensor)):
                continue       # without a sensor the measured angles, with one the exact state
            warnings.append(f"input {comp.name}.{v.name} is not connected: it keeps its start value "
                            f"{v.start if v.start is not None else '(none)'}")


def _resolve_parameters(comps: dict, problems: list) -> dict:
    """Each component's ``parameters`` table checked against its variables: ``{name: [(variable, value)]}``."""
    params: dict[str, list] = {name: [] for name in comps}
    for name, comp in comps.items():
        for key, value in comp.spec.parameters.items():
            where = f"[components.{name}.parameters]"
            var = comp.find(key)
            if var is None:
                problems.append(_unknown(comp, key, where))
                continue
            if var.causality not in ("parameter", "input") or var.variability == "constant":
                problems.append(f"{where}: causality mismatch: {name}.{var.name} is {var.causality} "
                                f"({var.variability}); only parameters and inputs can be set")
                continue
            msg = _check_value(var, value, where)
            if msg:
                problems.append(msg)
                continue
            params[name].append((var, value))
    return params


def _standard_parameters(config: SystemConfig, comps: dict, params: dict) -> None:
    """The sampled-data controller is designed for the master's step and ordering: a controller with the
    parameters ``sample_period`` (Real) and ``input_delay`` (Integer) gets the step size and 1 under Jacobi
    ordering (the torque one step late), 0 otherwise, unless they are set explicitly."""
    for name, comp in comps.items():
        if comp.spec.role != "controller":
            continue
        given = {var.name for var, _ in params[name]}
        auto = (("sample_period", "Real", float(config.simulation.step_size)),
                ("input_delay", "Integer", 1 if config.simulation.ordering == "jacobi" else 0))
        for vname, vtype, value in auto:
            var = comp.variables.get(vname)
            if (var is not None and var.causality == "parameter" and var.type == vtype
                    and vname not in given):
                params[name].append((var, value))


def _resolve_initialization(resolved: ResolvedSystem, problems: list) -> None:
    """The initialization sequence's variables: the reference's ``q_ref``/``qd_ref`` and the plant's
    ``q_start``/``qd_start`` (into ``resolved.reference_vars`` and ``resolved.start_vars``)."""
    init, comps, n_links = resolved.config.initialization, resolved.components, resolved.n_links
    plant_c = comps.get(init.plant) if init.plant else None
    ref_c = comps.get(init.reference) if init.reference else None
    if ref_c is not None:
        if plant_c is None:
            problems.append("initialization.reference needs a plant to start (initialization.plant)")
        elif not n_links:
            problems.append(f"initialization: cannot tell the number of links of {plant_c.name} (no outputs "
                            "q[1], q[2], ...: map them in [components.NAME.names])")
        else:
            resolved.reference_vars = _reference_vars(ref_c, n_links, problems)
    if plant_c is not None and (ref_c is not None or init.perturbation):
        _start_vars(resolved, plant_c, ref_c, problems)


def _reference_vars(ref_c: ResolvedComponent, n_links: int, problems: list) -> list:
    """``[(q_ref[i], qd_ref[i])]`` of the reference component (None where missing, with the problem noted)."""
    refs = []
    for i in range(1, n_links + 1):
        pair = []
        for base in ("q_ref", "qd_ref"):
            v = ref_c.find(f"{base}[{i}]")
            if v is None:
                problems.append(_unknown(ref_c, f"{base}[{i}]", "initialization (reference start)")
                                + "; map it in [components.%s.names] or set initialization.reference = "
                                "\"none\" to start the plant from its own start values" % ref_c.name)
            elif v.type != "Real":
                problems.append(f"initialization: {ref_c.name}.{v.name} is {v.type}, expected Real")
            pair.append(v)
        refs.append(tuple(pair))
    return refs


def _start_vars(resolved: ResolvedSystem, plant_c: ResolvedComponent, ref_c, problems: list) -> None:
    """The plant's ``[(q_start[i], qd_start[i])]`` into ``resolved.start_vars``; the perturbation's indices
    checked; a warning for a start value set in parameters that the reference start overrides."""
    init = resolved.config.initialization
    n = resolved.n_links or 0
    starts = []
    for i in range(1, n + 1):
        pair = []
        for base in ("q_start", "qd_start"):
            v = plant_c.find(f"{base}[{i}]")
            needed = ref_c is not None or f"{base[:-6]}[{i}]" in init.perturbation
            if v is None:
                if needed:
                    problems.append(_unknown(plant_c, f"{base}[{i}]", "initialization (plant start)"))
            elif v.causality != "parameter" or v.type != "Real":
                problems.append(f"initialization: causality mismatch: {plant_c.name}.{v.name} is "
                                f"{v.causality} {v.type}; the plant's start must be a Real parameter")
                v = None
            pair.append(v)
        starts.append(tuple(pair))
    resolved.start_vars = starts
    for key in init.perturbation:
        idx = int(key[key.index("[") + 1:-1])
        if idx < 1 or idx > n:
            problems.append(f"initialization.perturbation: {key} is out of range: the plant has N = {n} links")
    if ref_c is not None:
        for var, _ in resolved.parameters[plant_c.name]:
            if any(var is v for pair in starts for v in pair):
                resolved.warnings.append(f"{plant_c.name}.{var.name} set in parameters is overridden by the "
                                         f"initialization sequence (reference start of {ref_c.name})")


def _resolve_guards(resolved: ResolvedSystem, problems: list) -> None:
    """Each ``[[guards]]`` variable found and of a numeric type (into ``resolved.guards``)."""
    comps = resolved.components
    for i, g in enumerate(resolved.config.guards):
        where = f"guards[{i}]"
        found = _endpoint_component(g.variable, where, comps, problems)
        if found is None:
            continue
        comp_name, var_name, _ = found
        var = comps[comp_name].find(var_name)
        if var is None:
            problems.append(_unknown(comps[comp_name], var_name, where))
            continue
        if var.type not in ("Real", "Integer"):
            problems.append(f"{where}: type mismatch: {comp_name}.{var.name} is {var.type}, a guard needs a Real "
                            f"or an Integer")
            continue
        resolved.guards.append((g, comp_name, var))


_RECORDABLE = ("Real", "Integer", "Boolean", "Enumeration")


def _record_hits(comps: dict, comp_name: str, var_pat: str, problems: list) -> list:
    """The variables of ``comp_name`` that one ``record`` pattern names (only ``*`` and ``?`` are wildcards:
    brackets are part of names such as q[1]; a bare ``*`` means the outputs)."""
    comp = comps[comp_name]
    if "*" in var_pat or "?" in var_pat:
        rx = re.compile("^" + re.escape(var_pat).replace(r"\*", ".*").replace(r"\?", ".") + "$")
        hits = [v for v in comp.variables.values() if rx.match(v.name) or rx.match(comp.canonical(v.name))]
        if var_pat == "*":
            hits = [v for v in hits if v.causality == "output"]
        if not hits:
            problems.append(f"record: {comp_name}.{var_pat} matches no variable")
        return hits
    v = comp.find(var_pat)
    if v is None:
        problems.append(_unknown(comp, var_pat, "record"))
        return []
    return [v]


def _resolve_record(config: SystemConfig, comps: dict, resolved_inputs: list, problems: list) -> list:
    """The recorded ``[(column, component, variable)]``: every output by default (then the applied input
    signals), a column named by the canonical name, prefixed with the component where two would clash."""
    picked = []
    patterns = config.record if config.record is not None else [f"{n}.*" for n in comps]
    seen: set = set()

    def pick(comp_name, v):
        key = (comp_name, v.name)
        if v.type in _RECORDABLE and key not in seen:
            seen.add(key)
            picked.append((comp_name, v))
    for pat in patterns:
        try:
            expanded = expand_endpoint(pat, "record")
        except ConfigError as e:
            problems.extend(e.problems)
            continue
        for comp_name, var_pat in expanded:
            if comp_name not in comps:
                problems.append(f"record: unknown component {comp_name!r}{_suggest(comp_name, comps)}")
                break
            for v in _record_hits(comps, comp_name, var_pat, problems):
                pick(comp_name, v)
    if config.record is None:      # by default the applied input signals too, after the outputs
        for ri in resolved_inputs:
            pick(ri.component, ri.variable)
    counts: dict[str, int] = {}
    for comp_name, v in picked:
        col = comps[comp_name].canonical(v.name)
        counts[col] = counts.get(col, 0) + 1
    record = []
    for comp_name, v in picked:
        col = comps[comp_name].canonical(v.name)
        record.append((f"{comp_name}.{col}" if counts[col] > 1 else col, comp_name, v))
    return record


# ------------------------------------------------------------------------------------------------ a sensor

_Q_MEAS = re.compile(r"^q_meas\[\d+\]$")
_EXACT = re.compile(r"^qd?\[\d+\]$")


def _unused_by_standard_wiring(name: str, with_sensor: bool) -> bool:
    """The controller's inputs the standard wiring leaves open on purpose: its measured angles ``q_meas[i]``
    without a sensor, its exact state ``q[i]``, ``qd[i]`` with one (it runs on the measurements then)."""
    return bool(_EXACT.match(name) if with_sensor else _Q_MEAS.match(name))


def _sensed_wiring(plant, sensor, ctrl, n: int) -> list:
    """The standard wiring with a sensor: plant ``q``, ``qd``, ``steps`` -> sensor; sensor ``q_meas`` ->
    controller ``q_meas``; plant ``steps``, ``t_impact`` -> controller (walking); controller ``tau`` -> plant."""
    pairs = [(f"{plant.name}.q[{i}]", f"{sensor.name}.q[{i}]") for i in range(1, n + 1)]
    pairs += [(f"{plant.name}.qd[{i}]", f"{sensor.name}.qd[{i}]") for i in range(1, n + 1)]
    pairs += [(f"{sensor.name}.q_meas[{i}]", f"{ctrl.name}.q_meas[{i}]") for i in range(1, n + 1)]
    pairs += [(f"{ctrl.name}.tau[{i}]", f"{plant.name}.tau[{i}]") for i in range(2, n + 1)]
    for src, dst, name in ((plant, sensor, "steps"), (plant, ctrl, "steps"), (plant, ctrl, "t_impact")):
        pv, cv = src.find(name), dst.find(name)
        if pv is not None and cv is not None and pv.causality == "output" and cv.causality == "input":
            pairs.append((f"{src.name}.{name}", f"{dst.name}.{name}"))
    return pairs


def _sensed_parameters(config, ctrl, sensor, params) -> None:
    """With the standard wiring through a sensor the controller runs on the measurements: ``measurement = 1``
    and ``meas_delay`` = the sensor's ``delay`` (its value in the configuration, else its start value; + 1 under
    Jacobi ordering, where the sensor's output reaches the controller a step later), unless the configuration
    sets them."""
    given = {var.name for var, _ in params[ctrl.name]}
    delay = next((value for var, value in params[sensor.name] if var.name == "delay"), None)
    if delay is None:
        var = sensor.variables.get("delay")
        delay = int(var.start) if var is not None and var.start is not None else 0
    try:
        ok = not isinstance(delay, bool) and float(delay).is_integer() and int(float(delay)) >= 0
    except (TypeError, ValueError):
        ok = False
    settings = [("measurement", 1)]
    if ok:          # a bad delay is the sensor's to refuse (with its own name), not passed on to the controller
        # Jacobi: the measurement reaches the controller one communication step later than it leaves the sensor
        settings.append(("meas_delay", int(float(delay)) + (1 if config.simulation.ordering == "jacobi" else 0)))
    for vname, value in settings:
        var = ctrl.variables.get(vname)
        if var is not None and var.causality == "parameter" and var.type == "Integer" and vname not in given:
            params[ctrl.name].append((var, value))
