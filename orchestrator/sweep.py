"""Sweeps: many co-simulations of one system over parameter grids and random samples, on Dask.

A sweep file (TOML) names a base system (any configuration ``run`` accepts) and the axes::

    format = 1
    base = "system.toml"            # relative to the sweep file; omitted: the embedded default
    seed = 1                        # random axes: the same seed draws the same points
    samples = 20                    # random axes: draws (every grid point runs every draw)

    [set]                           # fixed for every point
    "simulation.stop_time" = 0.5

    [axes]                          # grids in file order (the first varies slowest)
    "simulation.step_size" = { values = [0.5e-3, 1e-3] }
    "controller.theta" = { linspace = [10, 30, 5] }            # start, stop, count
    plant_mass_scale = { values = [0.9, 1.0, 1.1] }
    "plant.m[2]" = { distribution = "uniform", low = 4.5, high = 5.5 }
    "plant.l[1]" = { distribution = "normal", mean = 0.5, std = 0.01 }

    [pass]                          # a point passes: it completed (status 0) and every bound holds
    max_abs_q_err_final = { max = 0.01 }

    [plots]                         # the heat maps' axes and metric (default: the first two grids)
    x = "simulation.step_size"
    y = "plant_mass_scale"
    metric = "max_abs_q_err_final"

An axis is a parameter or start value by its FMU name (``controller.theta``, ``plant.m[2]``),
a simulation setting (:data:`SIMULATION_AXES`), a named group (:data:`GROUPS`) or a field of an input
signal of the base, ``inputs.NAME.FIELD`` (the ``[[inputs]]`` table with ``name = "NAME"``; FIELD
``start``, ``duration``, ``value`` of a pulse, ``start``, ``value`` of a step; see
:mod:`orchestrator.inputs`). A bad sweep
file raises :class:`~orchestrator.config.ConfigError` naming the key, with the closest names.

Every point is one whole co-simulation through the FMUs (:class:`~orchestrator.master.Master`),
on Dask workers (processes: pythonfmu FMUs hold the interpreter lock); each worker process loads
the FMUs once (:class:`FMUPool`) and resets them between its points. Each point gives one row:
its axis values, ``status`` (0 completed, 1 guard, -1 failed, -2 past ``point_timeout``), ``message``, ``passed``, the
summary metrics (:data:`METRICS`), ``wall_time`` and ``worker``; a failed point is a row, never
a crash of the sweep. Rows are appended to ``points.jsonl`` in the output folder as they arrive,
so an interrupted sweep keeps them and ``resume=True`` runs only the missing points; at the end
``sweep.parquet`` (and the same table as ``sweep.csv``), ``sweep.json`` (the settings) and the
pictures of :mod:`orchestrator.sweep_plots` are written. Apart from ``wall_time`` and ``worker``,
a rerun gives the same table.
"""

from __future__ import annotations

import atexit
import copy
import hashlib
import itertools
import json
import math
import os
import shutil
import socket
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from .config import ORDERINGS, SystemConfig, load_config
from .tomlfile import read_toml_file
from .errors import ConfigError, suggest

__all__ = ["SweepSpec", "Axis", "load_sweep", "sweep", "run_sweep", "sweep_points", "run_point", "FMUPool",
           "SweepInterrupted", "METRICS", "GROUPS", "SIMULATION_AXES", "TABLE_FILE", "JOURNAL_FILE",
           "SETTINGS_FILE"]

FORMAT = 1
TABLE_FILE, CSV_FILE, JOURNAL_FILE, SETTINGS_FILE = "sweep.parquet", "sweep.csv", "points.jsonl", "sweep.json"
SIMULATION_AXES = ("simulation.step_size", "simulation.ordering", "simulation.stop_time")
GROUPS = {
    "plant_mass_scale": "scales every plant m[i] and J[i] together (the controller keeps its nominal model)",
    "perturbation_scale": "scales the start perturbation of [initialization.perturbation]",
}
#: the metrics of a row (from orchestrator.results.summarize, plus the peak torque)
METRICS = ("t_final", "V_ratio", "max_abs_q_err_final", "max_abs_q_err_run", "peak_torque", "min_foot_height",
           "min_grf_y", "max_friction_ratio", "contact_violation_share", "steps", "distance", "speed")
#: the status of a point that ran past the per-point limit (``point_timeout``)
STATUS_TIMEOUT = -2
#: columns that differ between reruns of the same sweep
TIMING_COLUMNS = ("wall_time", "worker")
_TOP_KEYS = ("format", "base", "seed", "samples", "set", "axes", "pass", "plots", "description")
_GRID_KEYS = ("values", "linspace", "logspace")
_RANDOM_KEYS = ("distribution", "low", "high", "mean", "std")
_DISTRIBUTIONS = ("uniform", "normal")
_PLOT_KEYS = ("x", "y", "metric")
_BOUND_KEYS = ("min", "max")


class SweepInterrupted(RuntimeError):
    """A sweep stopped by Ctrl-C (or a lost scheduler): the rows done so far are written."""

    def __init__(self, message: str, done: int, total: int, exit_code: int = 130):
        super().__init__(message)
        self.done, self.total = done, total
        #: the shell's 128 + the signal's number (SIGINT 130, SIGTERM 143, SIGHUP 129)
        self.exit_code = exit_code


@dataclass
class Axis:
    """One axis: ``values`` for a grid, or a ``distribution`` with its parameters."""

    name: str
    values: list | None = None
    distribution: str | None = None
    params: dict = field(default_factory=dict)

    @property
    def random(self) -> bool:
        return self.distribution is not None


@dataclass
class SweepSpec:
    """A parsed sweep file (see the module docstring)."""

    base: Any                        # a path, None (the embedded default) or a SystemConfig
    axes: list[Axis]
    fixed: dict = field(default_factory=dict)
    seed: int = 0
    samples: int = 1
    passes: dict = field(default_factory=dict)     # metric -> {"min": x, "max": y}
    plots: dict = field(default_factory=dict)
    source: str = "<mapping>"
    description: str = ""

    @property
    def grid(self) -> list[Axis]:
        return [a for a in self.axes if not a.random]

    @property
    def random(self) -> list[Axis]:
        return [a for a in self.axes if a.random]

    @property
    def n_points(self) -> int:
        return math.prod(len(a.values) for a in self.grid) * (self.samples if self.random else 1)

    def settings(self) -> dict:
        """The JSON of the sweep's settings (``sweep.json``; ``resume`` checks it is unchanged)."""
        base = self.base.source if isinstance(self.base, SystemConfig) else (str(self.base) if self.base else None)
        return {"format": FORMAT, "source": self.source, "base": base, "seed": self.seed, "samples": self.samples,
                "set": self.fixed, "pass": self.passes, "plots": self.plots, "description": self.description,
                "axes": [{"name": a.name, "values": a.values} if not a.random else
                         {"name": a.name, "distribution": a.distribution, **a.params} for a in self.axes],
                "n_points": self.n_points}


# -- the sweep file ------------------------------------------------------------------------------

def _num(value, where: str, problems: list):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        problems.append(f"{where} must be a finite number, got {value!r}")
        return None
    return value


def _axis(name: str, table, problems: list) -> Axis | None:
    where = f"axes.{name!r}" if not name.isidentifier() else f"axes.{name}"
    if isinstance(table, list):          # shorthand: "controller.theta" = [10, 20]
        table = {"values": table}
    if not isinstance(table, Mapping):
        problems.append(f"{where} must be a table (values = [...], linspace = [start, stop, count], or "
                        f"distribution = \"uniform\" | \"normal\" with its parameters), got {table!r}")
        return None
    allowed = _GRID_KEYS + _RANDOM_KEYS
    for key in table:
        if key not in allowed:
            problems.append(f"{where}: unknown key {key!r}{suggest(key, allowed)}; allowed: {', '.join(allowed)}")
    kinds = [k for k in (*_GRID_KEYS, "distribution") if k in table]
    if len(kinds) != 1:
        problems.append(f"{where}: give exactly one of values, linspace, logspace or distribution"
                        + (f" (got {', '.join(kinds)})" if kinds else ""))
        return None
    kind = kinds[0]
    if kind == "values":
        values = table["values"]
        if not isinstance(values, list) or not values:
            problems.append(f"{where}.values must be a non-empty array, got {values!r}")
            return None
        return Axis(name, values=list(values))
    if kind in ("linspace", "logspace"):
        spec = table[kind]
        if (not isinstance(spec, list) or len(spec) != 3 or isinstance(spec[2], bool)
                or not isinstance(spec[2], int) or spec[2] < 1):
            problems.append(f"{where}.{kind} must be [start, stop, count] with an integer count >= 1, got {spec!r}")
            return None
        a, b = _num(spec[0], f"{where}.{kind}[0]", problems), _num(spec[1], f"{where}.{kind}[1]", problems)
        if a is None or b is None:
            return None
        import numpy as np
        if kind == "logspace":
            if a <= 0 or b <= 0:
                problems.append(f"{where}.logspace: start and stop must be > 0 (the values themselves), got {spec!r}")
                return None
            values = np.geomspace(a, b, spec[2])
        else:
            values = np.linspace(a, b, spec[2])
        return Axis(name, values=[float(v) for v in values])
    dist = table["distribution"]
    if dist not in _DISTRIBUTIONS:
        problems.append(f"{where}.distribution = {dist!r} is not one of {', '.join(_DISTRIBUTIONS)}"
                        f"{suggest(str(dist), _DISTRIBUTIONS)}")
        return None
    need = ("low", "high") if dist == "uniform" else ("mean", "std")
    other = [k for k in _RANDOM_KEYS[1:] if k in table and k not in need]
    if other:
        problems.append(f"{where}: a {dist} distribution takes {' and '.join(need)}, not {', '.join(other)}")
    params = {}
    for key in need:
        if key not in table:
            problems.append(f"{where}: a {dist} distribution needs {key}")
            continue
        params[key] = _num(table[key], f"{where}.{key}", problems)
    if None in params.values() or len(params) < 2:
        return None
    if dist == "uniform" and not params["low"] < params["high"]:
        problems.append(f"{where}: low ({params['low']!r}) must be below high ({params['high']!r})")
    if dist == "normal" and not params["std"] > 0:
        problems.append(f"{where}: std must be > 0, got {params['std']!r}")
    return Axis(name, distribution=dist, params=params)


def load_sweep(source) -> SweepSpec:
    """Read a sweep file (a path to TOML, or the parsed mapping).

    The file's own consistency is checked here; the names against the FMUs by :func:`check_sweep`.

    Raises
    ------
    ConfigError
        Naming every bad key, with the closest names.
    """
    base_dir = Path.cwd()
    name = "<mapping>"
    if isinstance(source, SweepSpec):
        return source
    if not isinstance(source, Mapping):
        path = Path(source)
        name = str(path)
        data = read_toml_file(path, "sweep file")
        base_dir = path.resolve().parent
    else:
        data = source
    problems: list[str] = []
    for key in data:
        if key not in _TOP_KEYS:
            problems.append(f"{name}: unknown key {key!r}{suggest(key, _TOP_KEYS)}; allowed: {', '.join(_TOP_KEYS)}")
    if data.get("format", FORMAT) != FORMAT:
        problems.append(f"{name}: format = {data.get('format')!r} is not supported (sweep files are format {FORMAT})")
    base = _sweep_base(data.get("base"), base_dir, problems)
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        problems.append(f"seed must be an integer >= 0, got {seed!r}")
        seed = 0
    samples = data.get("samples", 1)
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        problems.append(f"samples must be an integer >= 1, got {samples!r}")
        samples = 1
    axes_t = data.get("axes", {})
    axes = _sweep_axes(axes_t, name, problems)
    axes_t = axes_t if isinstance(axes_t, Mapping) else {}
    if "samples" in data and not any(a.random for a in axes):
        problems.append("samples applies to random axes (distribution = ...), and no axis is random")
    fixed = data.get("set", {})
    if not isinstance(fixed, Mapping):
        problems.append("[set] must be a table of \"name\" = value")
        fixed = {}
    for key in fixed:
        if key in axes_t:
            problems.append(f"set.{key} is also an axis: give it in one place")
    passes = _sweep_passes(data.get("pass", {}), problems)
    plots = _sweep_plots(data.get("plots", {}), axes, problems)
    description = data.get("description", "")
    if not isinstance(description, str):
        problems.append("description must be a string")
        description = ""
    if problems:
        raise ConfigError(problems)
    return SweepSpec(base=base, axes=axes, fixed=dict(fixed), seed=seed, samples=samples, passes=passes,
                     plots=plots, source=name, description=description)


def _sweep_base(base, base_dir: Path, problems: list):
    """The sweep's base system: a :class:`SystemConfig`, a path (relative to the sweep file) or None."""
    if isinstance(base, SystemConfig) or base is None:
        return base
    if isinstance(base, str):
        p = Path(base).expanduser()
        return p if p.is_absolute() else base_dir / p
    problems.append(f"base must be the path of a system configuration, got {base!r}")
    return None


def _sweep_axes(axes_t, name: str, problems: list) -> list:
    """The ``[axes]`` table as :class:`Axis` objects (at least one)."""
    if not isinstance(axes_t, Mapping) or not axes_t:
        problems.append(f"{name}: [axes] is missing or empty: name at least one axis, e.g. "
                        "\"controller.theta\" = { values = [10, 20] }")
        return []
    axes = []
    for axis_name, table in axes_t.items():
        axis = _axis(str(axis_name), table, problems)
        if axis is not None:
            axes.append(axis)
    return axes


def _sweep_passes(passes, problems: list) -> dict:
    """The ``[pass]`` table: ``{metric: {"min": ..., "max": ...}}`` over known metrics."""
    if not isinstance(passes, Mapping):
        problems.append("[pass] must be a table of metric = { min = ..., max = ... }")
        return {}
    clean = {}
    for metric, bounds in passes.items():
        if metric not in METRICS:
            problems.append(f"pass: unknown metric {metric!r}{suggest(metric, METRICS)}; metrics: {', '.join(METRICS)}")
            continue
        if not isinstance(bounds, Mapping) or not bounds or any(k not in _BOUND_KEYS for k in bounds):
            problems.append(f"pass.{metric} must be a table with min and/or max, got {bounds!r}")
            continue
        clean[metric] = {k: _num(v, f"pass.{metric}.{k}", problems) for k, v in bounds.items()}
    return clean


def _sweep_plots(plots, axes: list, problems: list) -> dict:
    """The ``[plots]`` table (x and y among the grid axes, a known metric)."""
    if not isinstance(plots, Mapping):
        problems.append("[plots] must be a table (x, y, metric)")
        return {}
    grids = [a.name for a in axes if not a.random]
    for key, value in plots.items():
        if key not in _PLOT_KEYS:
            problems.append(f"plots: unknown key {key!r}{suggest(key, _PLOT_KEYS)}; allowed: {', '.join(_PLOT_KEYS)}")
        elif key == "metric" and value not in METRICS:
            problems.append(f"plots.metric: unknown metric {value!r}{suggest(str(value), METRICS)}")
        elif key in ("x", "y") and value not in grids:
            # the [plots] entry may be the right name and the axis the misspelt one: say which two differ
            close = suggest(str(value), grids).replace(" (did you mean ", "").rstrip("?)")
            hint = (f" ([axes] has {close}: one of the two names is misspelt)" if close else "")
            problems.append(f"plots.{key} = {value!r} is not a grid axis{hint}; grid axes: "
                            f"{', '.join(grids) or 'none'}")
    return dict(plots)


@dataclass
class _Plan:
    """What a worker needs besides a point's values: the base system and the plant's nominal masses."""

    base: SystemConfig
    plant: str | None
    masses: dict            # "plant.m[i]" / "plant.J[i]" -> the base value
    fixed: dict = field(default_factory=dict)     # the sweep's [set]


def check_sweep(spec: SweepSpec) -> _Plan:
    """Check the names and values of a sweep against its base system's FMUs (built if needed).

    Raises
    ------
    ConfigError
        An unknown axis or [set] name (with the closest names), a value of the wrong type, or a
        point whose simulation settings ``run`` would refuse (a step that does not divide the run).
    """
    from .check import resolve_system
    base = load_config(spec.base)
    system = resolve_system(base)
    problems: list[str] = []
    plant = base.initialization.plant
    names = dict(spec.fixed)
    for a in spec.axes:
        names[a.name] = a.values if not a.random else None
    for name, values in names.items():
        where = f"set.{name}" if name in spec.fixed else f"axes.{name}"
        vals = [values] if name in spec.fixed else values
        problems.extend(_name_problems(base, system, plant, name, values, vals, where))
    masses = _nominal_masses(system, plant)
    if not problems:             # every point's simulation settings, as `run` checks them
        problems.extend(_point_simulation_problems(spec, base))
    if problems:
        raise ConfigError(problems)
    return _Plan(base=base, plant=plant, masses=masses, fixed=dict(spec.fixed))


def _name_problems(base: SystemConfig, system, plant, name: str, values, vals, where: str) -> list:
    """The problems of one axis or ``[set]`` name and its values (``values`` None: a random axis)."""
    problems: list[str] = []
    if name in GROUPS:
        if name == "plant_mass_scale" and (plant is None or not system.n_links):
            problems.append(f"{where}: the base system has no plant with links to scale")
        for v in vals or []:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                problems.append(f"{where}: a scale must be a number > 0, got {v!r}")
        return problems
    if name.startswith("inputs.") and "inputs" not in system.components:
        return _input_axis_problems(base, system, name, vals, values is None, where)
    if name.startswith("simulation."):
        if name not in SIMULATION_AXES:
            problems.append(f"{where}: unknown simulation setting {name!r}{suggest(name, SIMULATION_AXES)}; "
                            f"sweepable: {', '.join(SIMULATION_AXES)}")
        elif name == "simulation.ordering":
            for v in vals or [None]:
                if v not in ORDERINGS:
                    problems.append(f"{where}: ordering {v!r} is not one of {', '.join(ORDERINGS)}"
                                    f"{suggest(str(v), ORDERINGS)}")
        return problems
    comp_name, _, var_name = name.partition(".")
    if comp_name not in system.components or not var_name:
        from .inputs import input_fields
        known = (list(system.components) + list(GROUPS) + list(SIMULATION_AXES)
                 + [f"inputs.{i.name}.{f}" for i in base.inputs if i.name for f in input_fields(i)])
        problems.append(f"{where}: unknown name {name!r}: expected component.variable with a component among "
                        f"{', '.join(system.components)}, a simulation setting or a group"
                        f"{suggest(name, known) or suggest(comp_name, known)}")
        return problems
    comp = system.components[comp_name]
    var = comp.find(var_name)
    settable = [v.name for v in comp.variables.values() if v.causality in ("parameter", "input")]
    if var is None or var.causality not in ("parameter", "input"):
        what = "unknown variable" if var is None else f"{var.causality} (not a parameter or input)"
        problems.append(f"{where}: {what} {name!r}"
                        f"{suggest(var_name, settable) or ' (no similar name in ' + comp.path.name + ')'}")
        return problems
    if values is None:          # random: real numbers
        if var.type != "Real":
            problems.append(f"{where}: a random axis draws real numbers; {name} is {var.type}")
        return problems
    for v in vals:
        problem = _type_problem(var, v)
        if problem:
            problems.append(f"{where}: {problem}")
    return problems


def _nominal_masses(system, plant) -> dict:
    """The plant's nominal ``m[i]`` and ``J[i]`` (its configured values, else its start values)."""
    masses = {}
    if plant is not None and system.n_links:
        comp = system.components[plant]
        overrides = {var.name: val for var, val in system.parameters[plant]}
        for base_name in ("m", "J"):
            for i in range(1, system.n_links + 1):
                var = comp.find(f"{base_name}[{i}]")
                if var is not None:
                    masses[f"{plant}.{base_name}[{i}]"] = float(overrides.get(var.name, var.start or 0.0))
    return masses


def _point_simulation_problems(spec: SweepSpec, base: SystemConfig) -> list:
    """Each distinct set of simulation settings among the points, checked as ``run`` checks them."""
    problems: list[str] = []
    seen = set()
    for values in sweep_points(spec):
        sim = _simulation_overrides({**spec.fixed, **values})
        key = tuple(sorted(sim.items()))
        if key in seen:
            continue
        seen.add(key)
        try:
            base.with_overrides(**sim)
        except ConfigError as e:
            where = ", ".join(f"{k} = {v!r}" for k, v in values.items() if k.startswith("simulation."))
            problems.extend(f"the point {where or 'of [set]'}: {p}" for p in e.problems)
    return problems


def _input_axis_problems(base: SystemConfig, system, name: str, vals, random: bool, where: str) -> list:
    """The problems of an axis (or [set] key) ``inputs.NAME.FIELD``: the base's [[inputs]] table named NAME, a field
    of its pulse or step, every value (a random axis: real numbers, for a Real input's value)."""
    from .check import _signal_value_ok
    from .inputs import set_input_field
    key = name[len("inputs."):]
    trial = copy.deepcopy(base.inputs)
    found = set_input_field(trial, key, 0.0, where)       # the name and the field
    if found:
        return found
    spec_name, _, fld = key.partition(".")
    spec = next(s for s in base.inputs if s.name == spec_name)
    resolved = next((ri for ri in system.inputs for sig in ri.signals if sig.spec.where == spec.where), None)
    vtype = resolved.variable.type if resolved is not None else "Real"
    problems = []
    if random:
        if fld == "value" and vtype != "Real":
            problems.append(f"{where}: a random axis draws real numbers; {spec.variable} is {vtype}")
        return problems
    for v in vals or []:
        got = set_input_field(copy.deepcopy(base.inputs), key, v, where)
        if got:
            problems.extend(got)
        elif fld == "value" and not _signal_value_ok(vtype, v):
            problems.append(f"{where}: type mismatch: {spec.variable} is {vtype}, got {type(v).__name__} {v!r}")
    return problems


def _type_problem(var, value) -> str | None:
    if var.type == "Real":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    elif var.type in ("Integer", "Enumeration"):
        ok = (isinstance(value, int) and not isinstance(value, bool)) or (isinstance(value, float)
                                                                          and value.is_integer())
    elif var.type == "Boolean":
        ok = isinstance(value, bool)
    else:
        ok = isinstance(value, str)
    return None if ok else f"{var.name} is {var.type}, got {type(value).__name__} {value!r}"


def sweep_points(spec: SweepSpec) -> list[dict]:
    """Every point's axis values, in point order: the grid's product (the first axis slowest) times the
    random draws (``samples`` of them, drawn from ``numpy.random.default_rng(seed)``, axis by axis)."""
    import numpy as np
    grids = spec.grid
    draws = [{}]
    if spec.random:
        rng = np.random.default_rng(spec.seed)
        columns = {}
        for a in spec.random:
            if a.distribution == "uniform":
                columns[a.name] = rng.uniform(a.params["low"], a.params["high"], spec.samples)
            else:
                columns[a.name] = rng.normal(a.params["mean"], a.params["std"], spec.samples)
        draws = [{name: float(col[k]) for name, col in columns.items()} for k in range(spec.samples)]
    points = []
    for combo in itertools.product(*[a.values for a in grids]):
        for d in draws:
            points.append({**dict(zip([a.name for a in grids], combo)), **d})
    return points


def _simulation_overrides(values: Mapping) -> dict:
    keys = {"simulation.step_size": "step_size", "simulation.ordering": "ordering",
            "simulation.stop_time": "stop_time"}
    return {keys[k]: (float(v) if k != "simulation.ordering" else v) for k, v in values.items() if k in keys}


def point_config(plan: _Plan, values: Mapping) -> SystemConfig:
    """The system of one point: the base with the sweep's [set] and the point's values and groups applied."""
    values = {**plan.fixed, **values}
    inputs = {k[len("inputs."):]: v for k, v in values.items()
              if k.startswith("inputs.") and "inputs" not in plan.base.components}
    params = {k: v for k, v in values.items() if k not in GROUPS and not k.startswith("simulation.")
              and k[len("inputs."):] not in inputs}
    mass = values.get("plant_mass_scale")
    if mass is not None:
        for name, nominal in plan.masses.items():
            params[name] = float(mass) * float(params.get(name, nominal))
    cfg = plan.base.with_overrides(parameters=params, inputs=inputs, **_simulation_overrides(values))
    scale = values.get("perturbation_scale")
    if scale is not None:
        cfg.initialization.perturbation = {k: float(scale) * v for k, v in cfg.initialization.perturbation.items()}
    return cfg


# -- a worker: the FMUs loaded once ---------------------------------------------------------------

#: attributes of orchestrator.master._Slave that live as long as the loaded FMU (the others are per run)
_LOADED = ("comp", "name", "md", "fmu", "_callbacks", "instantiated", "healthy", "messages")


class FMUPool:
    """The FMUs of one process, loaded (unpacked, the library opened) once and reused run after run.

    :meth:`load` and :meth:`release` are the pool protocol of :class:`orchestrator.master.Master`
    (``Master(system, fmus=pool)``). After a run, ``mode = "reset"`` calls ``fmi2Reset`` (the FMU is
    handed back instantiated, as after ``fmi2Instantiate``); ``mode = "reinstantiate"`` frees the
    instance and instantiates it again at the next run (the library stays loaded). An instance whose
    FMU call failed is always freed and instantiated anew; one that cannot even be freed is unloaded.
    """

    def __init__(self, mode: str = "reset"):
        if mode not in ("reset", "reinstantiate"):
            raise ValueError(f"mode must be 'reset' or 'reinstantiate', got {mode!r}")
        self.mode = mode
        self.folder = Path(tempfile.mkdtemp(prefix="ga-walker-pool-"))
        self.slaves: dict = {}
        self._fresh: dict = {}
        self.counts = {"loaded": 0, "reset": 0, "reinstantiated": 0, "unloaded": 0}

    def load(self, comp, workdir=None):  # noqa: ARG002 - the pool unpacks into its own folder
        from .master import _Slave
        key = (comp.name, str(comp.path))
        s = self.slaves.get(key)
        if s is None:
            s = _Slave(comp, self.folder / f"fmu{self.counts['loaded']}")
            self.counts["loaded"] += 1
            self._fresh[key] = copy.deepcopy({k: v for k, v in vars(s).items() if k not in _LOADED})
            self.slaves[key] = s
            return s
        for k, v in self._fresh[key].items():
            setattr(s, k, copy.deepcopy(v))
        s.comp, s.md, s.healthy = comp, comp.model_description, True
        s.messages.clear()
        return s

    def release(self, s) -> None:
        key = (s.comp.name, str(s.comp.path))
        if not s.instantiated:
            return
        if s.healthy and self.mode == "reset":
            try:
                s.fmu.reset()
                self.counts["reset"] += 1
                return
            except Exception:
                pass
        try:
            if s.healthy:
                try:
                    s.fmu.terminate()
                except Exception:
                    pass
            s.fmu.fmi2FreeInstance(s.fmu.component)
            s.instantiated = False
            self.counts["reinstantiated"] += 1
        except Exception:
            self.unload(key)

    def unload(self, key) -> None:
        s = self.slaves.pop(key, None)
        self._fresh.pop(key, None)
        if s is not None:
            s.free()
            self.counts["unloaded"] += 1

    def close(self) -> None:
        for key in list(self.slaves):
            self.unload(key)
        shutil.rmtree(self.folder, ignore_errors=True)


_POOL: FMUPool | None = None


def _pool(mode: str) -> FMUPool:
    global _POOL
    if _POOL is None or _POOL.mode != mode:
        if _POOL is not None:
            _POOL.close()
        _POOL = FMUPool(mode)
        atexit.register(_POOL.close)
    return _POOL


def _jsonable(x):
    if x is None or isinstance(x, (bool, int, str)):
        return x
    try:
        f = float(x)
    except (TypeError, ValueError):
        return str(x)
    return f if math.isfinite(f) else None


def result_row(result) -> dict:
    """``status``, ``message`` and :data:`METRICS` of one :class:`~orchestrator.results.SimulationResult`."""
    import numpy as np

    from .results import summarize
    summary = summarize(result)
    row = {"status": int(result.status), "message": str(result.message)}
    if summary.get("peak_torque") is None:       # (summarize gives it for a walking plant)
        taus = [np.asarray(v, dtype=float) for k, v in result.values.items() if k.startswith("tau[")]
        taus = [np.max(np.abs(a[np.isfinite(a)])) for a in taus if np.isfinite(a).any()]
        summary["peak_torque"] = float(max(taus)) if taus else None
    for key in METRICS:
        row[key] = _jsonable(summary.get(key))
    return row


def run_point(plan: _Plan, index: int, values: Mapping, pool: "str | FMUPool | None" = "reset") -> dict:
    """Run one point (in a worker); never raises: a failure is the row's status -1 and message.

    ``pool``: the :class:`FMUPool` mode of this process's pool (or a pool), or None to load the FMUs
    for this run alone.
    """
    from .check import resolve_system
    from .master import Master
    started = time.perf_counter()
    row: dict = {"point": int(index), **{k: _jsonable(v) for k, v in values.items()}}
    try:
        system = resolve_system(point_config(plan, values))
        fmus = pool if isinstance(pool, FMUPool) else _pool(pool) if pool else None
        result = Master(system, fmus=fmus).run()
        row.update(result_row(result))
    except ConfigError as e:
        row.update(status=-1, message=f"configuration: {'; '.join(e.problems)}")
    except Exception as e:  # a point never crashes the sweep
        row.update(status=-1, message=f"{type(e).__name__}: {e}")
    for key in METRICS:
        row.setdefault(key, None)
    row["wall_time"] = time.perf_counter() - started
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


# -- the client: the cluster, the journal, the table ---------------------------------------------

def _settings_hash(settings: dict) -> str:
    """The hash of what makes the points and their rows: the base, seed, samples, [set] and the axes (not
    the file's path, [pass] or [plots]: a changed criterion is recomputed on resume)."""
    keep = {k: settings.get(k) for k in ("format", "base", "seed", "samples", "set", "axes")}
    return hashlib.sha256(json.dumps(keep, sort_keys=True, default=str).encode()).hexdigest()[:16]


def read_journal(path: Path) -> dict:
    """``point -> row`` from ``points.jsonl`` (a torn last line, from a killed sweep, is skipped)."""
    rows = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError:
        return rows
    for line in lines:
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if isinstance(row, dict) and isinstance(row.get("point"), int):
            rows[row["point"]] = row
    return rows


class _Journal:
    def __init__(self, path: Path, append: bool):
        self.path = path
        if not append and path.exists():
            path.unlink()
        self.f = open(path, "a", encoding="utf-8")

    def write(self, row: dict) -> None:
        self.f.write(json.dumps(row, allow_nan=False, default=str) + "\n")
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def _passed(row: dict, passes: dict) -> bool:
    if row.get("status") != 0:
        return False
    for metric, bounds in passes.items():
        v = row.get(metric)
        if v is None or not isinstance(v, (int, float)):
            return False
        if "min" in bounds and v < bounds["min"] or "max" in bounds and v > bounds["max"]:
            return False
    return True


def make_table(spec: SweepSpec, rows: Mapping[int, dict]):
    """The sweep's table (a pandas DataFrame, one row per point in point order)."""
    import pandas as pd
    columns = (["point"] + [a.name for a in spec.axes] + ["status", "passed", "message"] + list(METRICS)
               + list(TIMING_COLUMNS))
    records = []
    for index in sorted(rows):
        row = dict(rows[index])
        row["passed"] = _passed(row, spec.passes)
        records.append({c: row.get(c) for c in columns})
    df = pd.DataFrame.from_records(records, columns=columns)
    for c in METRICS + ("wall_time",):
        df[c] = pd.to_numeric(df[c], errors="coerce").astype("float64")
    df["point"] = df["point"].astype("int64")
    df["status"] = df["status"].astype("int64")
    df["passed"] = df["passed"].astype(bool)
    return df


def write_table(df, out: Path) -> dict:
    """``sweep.parquet`` and ``sweep.csv`` in ``out`` (written beside, then renamed into place)."""
    files = {}
    for name, write in ((TABLE_FILE, lambda p: df.to_parquet(p, index=False)),
                        (CSV_FILE, lambda p: df.to_csv(p, index=False))):
        tmp = out / f".{name}.part"
        write(tmp)
        os.replace(tmp, out / name)
        files[name] = out / name
    return files


def _client(workers: int | None, scheduler: str | None):
    """A Dask client: of the cluster at ``scheduler``, or of a new local cluster of worker processes."""
    import logging

    from distributed import Client, LocalCluster
    if scheduler:
        try:
            return Client(scheduler, timeout="15s"), None
        except (OSError, TimeoutError, ValueError) as e:
            raise ConfigError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there: {e}") from None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _failure_row(index: int, values: Mapping, error: BaseException) -> dict:
    from distributed.scheduler import KilledWorker
    if isinstance(error, KilledWorker):
        message = ("the workers running this point died each time it was tried (KilledWorker): an FMU that "
                   "crashes the process")
    else:
        message = f"{type(error).__name__}: {error}"
    row = {"point": index, **{k: _jsonable(v) for k, v in values.items()}, "status": -1, "message": message}
    row.update({k: None for k in METRICS}, wall_time=None, worker=None)
    return row


def run_sweep(spec, out, *, workers: int | None = None, scheduler: str | None = None, resume: bool = False,
              progress: bool = True, pool: str = "reset", plots: bool = True, point_timeout: float | None = None):
    """Run a sweep into the folder ``out``; the engine of ``ga-walker sweep`` (see :func:`sweep`).

    Returns
    -------
    pandas.DataFrame
        The table (also written as ``sweep.parquet`` and ``sweep.csv``).

    Raises
    ------
    ConfigError
        A bad sweep file, an unknown name, a bad output folder, ``resume`` of another sweep.
    SweepInterrupted
        Ctrl-C: the rows done so far are in ``points.jsonl`` and the table.
    """
    from .api import check_output_dir
    spec = load_sweep(spec)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"workers must be an integer >= 1, got {workers!r}")
    if point_timeout is not None and (isinstance(point_timeout, bool) or not isinstance(point_timeout, (int, float))
                                      or not 0 < point_timeout < math.inf):
        raise ConfigError(f"point_timeout must be a finite number of seconds > 0, got {point_timeout!r}")
    out = check_output_dir(out)
    plan = check_sweep(spec)
    points = sweep_points(spec)
    settings = spec.settings()
    settings["hash"] = _settings_hash(settings)
    journal_path = out / JOURNAL_FILE
    done: dict = {}
    if resume:
        try:
            before = json.loads((out / SETTINGS_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            before = None
        if before is not None and before.get("hash") != settings["hash"]:
            raise ConfigError(f"--resume: the sweep in {str(out)!r} is not this one ({before.get('source')} with "
                              f"{before.get('n_points')} points, settings {before.get('hash')}; this file's "
                              f"{settings['hash']}): run without --resume, or into another folder")
        done = {i: r for i, r in read_journal(journal_path).items() if i < len(points)}
    out.mkdir(parents=True, exist_ok=True)
    (out / SETTINGS_FILE).write_text(json.dumps(settings, indent=2, default=str) + "\n", encoding="utf-8")
    todo = [i for i in range(len(points)) if i not in done]
    journal = _Journal(journal_path, append=resume)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(points), initial=len(done), unit="pt", desc="sweep", file=sys.stderr,
                   dynamic_ncols=True)
    interrupted = None
    try:
        if todo:
            interrupted = _run_points(plan, points, todo, done, journal, bar, workers, scheduler, pool,
                                      point_timeout)
    finally:
        journal.close()
        if bar is not None:
            bar.close()
    df = make_table(spec, done)
    write_table(df, out)
    if plots and not interrupted:
        from .sweep_plots import make_sweep_plots
        make_sweep_plots(df, spec, out)
    if interrupted:
        code = 143 if "SIGTERM" in interrupted else 129 if "SIGHUP" in interrupted else 130
        raise SweepInterrupted(f"{interrupted}: {len(done)} of {len(points)} points done, written to {out} "
                               "(--resume runs the others)", len(done), len(points), code)
    return df


def _timeout_row(index: int, values: Mapping, limit: float) -> dict:
    row = {"point": index, **{k: _jsonable(v) for k, v in values.items()}, "status": STATUS_TIMEOUT,
           "message": f"timeout: the point ran longer than the per-point limit of {limit:g} s (wall clock); its "
                      f"worker was restarted"}
    row.update({k: None for k in METRICS}, wall_time=float(limit), worker=None)
    return row


def _run_points(plan, points, todo, done, journal, bar, workers, scheduler, pool,
                point_timeout: float | None = None) -> str | None:
    """Submit the points to Dask and record each row as it comes; the reason of a stop, or None.

    With ``point_timeout``, at most one point per worker is in flight, so that a point's clock starts when
    it is submitted; a point past its limit is a row with status ``timeout`` (-2), its future is cancelled
    and the worker running it is restarted (a hung FMU cannot be interrupted inside its process)."""
    from distributed import as_completed, wait
    client, cluster = _client(workers, scheduler)
    token = hashlib.sha256(f"{time.time()} {os.getpid()}".encode()).hexdigest()[:8]
    futures = {}
    stopped = _stop_on_signals()

    def record(i, row):
        if i in done:
            return
        done[i] = row
        journal.write(row)
        if bar is not None:
            bar.update(1)

    def result_of(fut, i):
        try:
            return fut.result()
        except Exception as e:    # KilledWorker, a lost worker's error
            return _failure_row(i, points[i], e)

    try:
        remote_plan = client.scatter(plan, broadcast=True)

        def submit(i):
            fut = client.submit(run_point, remote_plan, i, points[i], pool, key=f"sweep-point-{i}-{token}",
                                pure=False)
            futures[fut] = i
            return fut

        if point_timeout is None:
            for i in todo:
                submit(i)
            for fut in as_completed(list(futures)):
                record(futures[fut], result_of(fut, futures[fut]))
                fut.release()
            return None
        queue = list(todo)
        width = max(1, len(client.scheduler_info().get("workers", {})) or (workers or 1))
        running = {}
        while queue or running:
            while queue and len(running) < width:
                running[submit(queue.pop(0))] = time.monotonic() + point_timeout
            try:
                finished, _ = wait(list(running), timeout=0.2, return_when="FIRST_COMPLETED")
            except TimeoutError:            # nothing finished within 0.2 s
                finished = ()
            for fut in finished:
                running.pop(fut)
                record(futures[fut], result_of(fut, futures[fut]))
                fut.release()
            now = time.monotonic()
            for fut, deadline in list(running.items()):
                if now < deadline or fut.done():
                    continue
                i = futures[fut]
                running.pop(fut)
                key = fut.key
                holders = [w for w, keys in client.processing().items() if key in keys]
                fut.cancel(force=True)
                record(i, _timeout_row(i, points[i], point_timeout))
                if holders:
                    client.restart_workers(holders)
        return None
    except KeyboardInterrupt:
        return stopped.get("why", "interrupted by the user (SIGINT)")
    finally:
        stopped["restore"]()
        try:
            client.cancel(list(futures), force=True)
        except Exception:
            pass
        client.close()
        if cluster is not None:
            cluster.close()


def _stop_on_signals() -> dict:
    """SIGTERM and SIGHUP stop the sweep as Ctrl-C does (the rows kept, the workers closed); in the main
    thread only. Returns ``{"why": ..., "restore": callable}`` (``why`` set when a signal came)."""
    import signal
    import threading
    state: dict = {"restore": lambda: None}
    if threading.current_thread() is not threading.main_thread():
        return state
    names = {signal.SIGTERM: "SIGTERM"}
    if hasattr(signal, "SIGHUP"):
        names[signal.SIGHUP] = "SIGHUP"

    def handler(signum, frame):  # noqa: ARG001
        state["why"] = f"stopped by {names[signum]}"
        raise KeyboardInterrupt

    before = {sig: signal.signal(sig, handler) for sig in names}
    state["restore"] = lambda: [signal.signal(sig, h) for sig, h in before.items()]
    return state


def sweep(spec, out=None, *, workers: int | None = None, scheduler: str | None = None, resume: bool = False,
          progress: bool = False, plots: bool = True, point_timeout: float | None = None):
    """Run a sweep and return its table; the Python twin of ``ga-walker sweep``.

    Parameters
    ----------
    spec : path, mapping or SweepSpec
        The sweep file (TOML), its parsed mapping or a :class:`SweepSpec` (see the module docstring).
    out : path, optional
        Folder for ``points.jsonl``, ``sweep.parquet``, ``sweep.csv``, ``sweep.json`` and the pictures
        (default: a temporary folder, removed afterwards; then ``resume`` is meaningless).
    workers : int, optional
        Worker processes of the local cluster (default: the machine's cores).
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``) instead of a local cluster; its
        workers need this project installed.
    resume : bool
        Keep the rows already in ``out`` and run only the missing points.
    progress : bool
        A progress bar on stderr.
    point_timeout : float, optional
        Wall-clock limit of one point [s]: a point past it is a row with status -2 (timeout), its worker
        is restarted (an FMU hung inside a call cannot be interrupted in its process) and the sweep goes
        on; points then run one per worker at a time.

    Returns
    -------
    pandas.DataFrame
        One row per point, in point order: ``point``, the axes, ``status`` (0 done, 1 stopped by a guard,
        -1 failed, -2 timeout), ``passed``, ``message``,
        :data:`METRICS`, ``wall_time``, ``worker``.
    """
    if out is not None:
        return run_sweep(spec, out, workers=workers, scheduler=scheduler, resume=resume, progress=progress,
                         plots=plots, point_timeout=point_timeout)
    with tempfile.TemporaryDirectory(prefix="ga-walker-sweep-") as tmp:
        return run_sweep(spec, tmp, workers=workers, scheduler=scheduler, progress=progress, plots=False,
                         point_timeout=point_timeout)


def run_points_here(spec, indices=None, pool: str | None = "reset") -> list[dict]:
    """Run points of a sweep one after the other in this process (no Dask; for measurements and tests)."""
    spec = load_sweep(spec)
    plan = check_sweep(spec)
    points = sweep_points(spec)
    return [run_point(plan, i, points[i], pool) for i in (range(len(points)) if indices is None else indices)]
