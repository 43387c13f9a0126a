"""Time-varying input signals of a system configuration: the ``[[inputs]]`` tables.

::

    [[inputs]]
    name = "push"                                   # optional; a sweep axis names it: "inputs.push.start"
    variable = "plant.F_ext_x"                      # an input of a component (its own or a canonical name)
    pulse = { start = 3.0, duration = 0.1, value = 30.0 }
    # or: step = { start = 3.0, value = 30.0 }
    # or: table = "pushes.csv"                      # columns time and value; relative to the configuration file
    # or: table = [[0.0, 0.0], [1.0, 5.0]]          # the rows inline
    # column = "F_ext_x"                            # with a CSV of several columns: the one to read

Semantics (docs/orchestrator.md, "Input signals"): the master sets the signal's value at every communication point
t_k = t0 + k*h before anything is read or stepped there, and the FMU holds it over [t_k, t_k+1) (a zero-order
hold). A pulse is active at the points with start <= t_k < start + duration, a step at the points with
t_k >= start; a boundary within :data:`GRID_TOL` steps of a communication point counts as on it. Where no signal of
a variable is active, the input holds its *base* value: the value ``[components.X.parameters]`` gives it, else its
start value in the model description (0 without one). A table is active everywhere: linear between rows for a
continuous Real input (a discrete Real, an Integer or a Boolean input holds the last row at or before t_k), the
first row's value before it, the last row's after it, and at a time given twice (a jump) the value after the jump:
fmpy's input convention in co-simulation (``fmpy.simulation.Input.apply(t, after_event=True)`` before each
``doStep``). Several tables on one variable: at t_k the last one declared among those active there applies.

This module imports no other layer of the orchestrator than its errors: the configuration
(:mod:`orchestrator.config`) parses the tables with :func:`parse_inputs`, the check
(:mod:`orchestrator.check`) resolves the variables, the master samples :func:`Signal.value_at`.
"""

from __future__ import annotations

import bisect
import copy
import csv
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from .errors import ConfigError, suggest
from .tomlfile import read_toml_file

__all__ = ["InputSpec", "parse_inputs", "load_inputs_file", "set_input_field", "input_fields", "Signal",
           "KINDS", "GRID_TOL", "input_to_mapping", "push_inputs"]

KINDS = ("pulse", "step", "table")
_KEYS = ("name", "variable", "pulse", "step", "table", "column")
_FIELDS = {"pulse": ("start", "duration", "value"), "step": ("start", "value")}
#: a pulse's or step's boundary within GRID_TOL steps of a communication point counts as on it
GRID_TOL = 1e-6
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")


@dataclass
class InputSpec:
    """One ``[[inputs]]`` table, parsed (the file's own consistency; the variable is checked against the FMU by
    :mod:`orchestrator.check`).

    Attributes
    ----------
    variable : str
        ``component.variable``.
    kind : {"pulse", "step", "table"}
    start, duration : float or None
        The pulse's window [start, start + duration), the step's start [s].
    value : number or bool or None
        The pulse's or step's value.
    rows : list of (float, value) or None
        The table's rows (time non-decreasing).
    table : str or None
        Where the rows came from: the CSV path as written in the file, or None for inline rows.
    column : str or None
        The CSV column read.
    name : str or None
        The name sweep axes use (``inputs.NAME.FIELD``).
    where : str
        ``inputs[i]`` (0-based, in declaration order), for messages.
    """

    variable: str
    kind: str
    start: float | None = None
    duration: float | None = None
    value: Any = None
    rows: list | None = None
    table: str | None = None
    column: str | None = None
    name: str | None = None
    where: str = "inputs"

    @property
    def label(self) -> str:
        """``inputs[0] (push)``: where it is, for messages."""
        return f"{self.where} ({self.name})" if self.name else self.where

    def describe(self) -> str:
        """The signal in words: ``a pulse of 30 from 3 s for 0.1 s``."""
        if self.kind == "pulse":
            return f"a pulse of {self.value!r} from {self.start:g} s for {self.duration:g} s"
        if self.kind == "step":
            return f"a step to {self.value!r} at {self.start:g} s"
        return f"a table of {len(self.rows)} rows" + (f" ({self.table})" if self.table else "")


def _num(value, where: str, problems: list, kinds=(int, float)) -> float | None:
    if isinstance(value, bool) or not isinstance(value, kinds) or not math.isfinite(value):
        problems.append(f"{where} must be a finite number, got {value!r}")
        return None
    return float(value)


def _value(value, where: str, problems: list):
    """A signal value: a finite number or a boolean (the check against the variable's type comes later)."""
    if isinstance(value, bool):
        return value
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        problems.append(f"{where} must be a finite number (or true/false for a Boolean input), got {value!r}")
        return None
    return value


def _check_keys(table: Mapping, allowed, where: str, problems: list) -> None:
    for key in table:
        if key not in allowed:
            problems.append(f"{where}: unknown key {key!r}{suggest(str(key), allowed)}; allowed: {', '.join(allowed)}")


def _read_csv(path: Path, shown: str, column: str | None, where: str, problems: list) -> list | None:
    """The rows (time, value) of a CSV table: a header naming ``time`` and the value column, then numbers."""
    if not path.exists():
        problems.append(f"{where}.table: the file {shown!r} does not exist ({str(path)!r})")
        return None
    if path.is_dir():
        problems.append(f"{where}.table: {shown!r} is a folder, not a CSV file")
        return None
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        problems.append(f"{where}.table: cannot read {shown!r}: {e}")
        return None
    lines = [(n, row) for n, row in enumerate(csv.reader(text.splitlines()), start=1)
             if row and any(c.strip() for c in row) and not row[0].lstrip().startswith("#")]
    if not lines:
        problems.append(f"{where}.table: {shown!r} is empty: it needs a header (time,value) and at least one row")
        return None
    n0, header = lines[0]
    header = [h.strip().strip('"') for h in header]
    if header[0].lower() != "time":
        problems.append(f"{where}.table: {shown!r} line {n0}: the first column must be named time, got "
                        f"{header[0]!r} (a header row time,value comes first)")
        return None
    others = header[1:]
    if column is None:
        if len(others) == 1:
            col = 1
        elif "value" in others:
            col = 1 + others.index("value")
        else:
            problems.append(f"{where}.table: {shown!r} has the columns {', '.join(others) or 'none'} besides time: "
                            f"name the one to read with column = \"...\"" if others else
                            f"{where}.table: {shown!r} has no value column besides time")
            return None
    elif column in others:
        col = 1 + others.index(column)
    else:
        problems.append(f"{where}.column: {shown!r} has no column {column!r}{suggest(column, others)}; its columns: "
                        f"{', '.join(header)}")
        return None
    rows, line_numbers = [], []
    for n, row in lines[1:]:
        if len(row) != len(header):
            problems.append(f"{where}.table: {shown!r} line {n}: {len(row)} fields, the header has {len(header)}")
            return None
        pair = []
        for j in (0, col):
            text_ = row[j].strip()
            try:
                x = float(text_)
            except ValueError:
                x = None
            if x is None or not math.isfinite(x):
                problems.append(f"{where}.table: {shown!r} line {n}, column {header[j]!r}: {text_!r} is not a "
                                f"finite number")
                return None
            pair.append(x)
        rows.append(tuple(pair))
        line_numbers.append(n)
    if not rows:
        problems.append(f"{where}.table: {shown!r} has a header but no rows")
        return None
    return rows, line_numbers


def _check_rows(rows, where: str, shown: str, problems: list, lines=None) -> bool:
    def at(i):
        return f"{shown} line {lines[i]}" if lines else f"row {i}"
    for i in range(1, len(rows)):
        if rows[i][0] < rows[i - 1][0]:
            problems.append(f"{where}.table: {at(i)}: the time column decreases ({rows[i][0]!r} after "
                            f"{rows[i - 1][0]!r}); times must not decrease (a time given twice is a jump)")
            return False
        if i >= 2 and rows[i][0] == rows[i - 1][0] == rows[i - 2][0]:
            problems.append(f"{where}.table: {at(i)}: the time {rows[i][0]!r} is given three times; a jump "
                            "is one time given twice (the value before it, then after it)")
            return False
    return True


def _parse_one(t, i: int, base_dir: Path, problems: list) -> InputSpec | None:
    """One ``[[inputs]]`` table as an :class:`InputSpec`, or None with its problems noted."""
    where = f"inputs[{i}]"
    if not isinstance(t, Mapping):
        problems.append(f"{where} must be a table ([[inputs]] with variable = \"component.input\" and one of "
                        f"pulse, step or table), got {t!r}")
        return None
    n0 = len(problems)
    _check_keys(t, _KEYS, where, problems)
    kinds = [k for k in KINDS if k in t]
    if len(kinds) != 1:
        problems.append(f"{where}: give exactly one of pulse = {{ start, duration, value }}, step = {{ start, value }}"
                        f" or table = \"file.csv\"" + (f" (got {', '.join(kinds)})" if kinds else ""))
    var = t.get("variable")
    if var is None:
        problems.append(f"{where}: missing variable = \"component.input\"")
    elif not isinstance(var, str) or "." not in var or var.startswith(".") or var.endswith("."):
        problems.append(f"{where}.variable must be \"component.input\", got {var!r}")
    name = t.get("name")
    if name is not None and (not isinstance(name, str) or not _NAME.match(name)):
        problems.append(f"{where}.name must be a word (letters, digits, _ and -, no dots), got {name!r}")
    if len(problems) > n0 and len(kinds) != 1:
        return None
    kind = kinds[0] if kinds else None
    spec = InputSpec(variable=str(var), kind=kind or "pulse", name=name, where=where)
    if "column" in t and kind != "table":
        problems.append(f"{where}: column applies to a CSV table only")
    if kind in _FIELDS:
        if not _parse_fields(spec, kind, t[kind], where, problems):
            return None
    elif kind == "table":
        _parse_table(spec, t, base_dir, where, problems)
    return spec if len(problems) == n0 else None


def _parse_fields(spec: InputSpec, kind: str, body, where: str, problems: list) -> bool:
    """A pulse's or a step's fields into ``spec``; False if ``body`` is not a table."""
    if not isinstance(body, Mapping):
        problems.append(f"{where}.{kind} must be a table {{ {', '.join(f'{f} = ...' for f in _FIELDS[kind])} }}, "
                        f"got {body!r}")
        return False
    _check_keys(body, _FIELDS[kind], f"{where}.{kind}", problems)
    for f in _FIELDS[kind]:
        if f not in body:
            problems.append(f"{where}.{kind}: missing {f}")
            continue
        if f == "value":
            spec.value = _value(body[f], f"{where}.{kind}.value", problems)
        else:
            setattr(spec, f, _num(body[f], f"{where}.{kind}.{f}", problems))
    if spec.duration is not None and spec.duration < 0:
        problems.append(f"{where}.pulse.duration must be >= 0, got {spec.duration!r}")
    return True


def _parse_table(spec: InputSpec, t: Mapping, base_dir: Path, where: str, problems: list) -> None:
    """A table signal's rows into ``spec``: from a CSV file (a path, relative to ``base_dir``, and its
    ``column``) or inline ``[time, value]`` rows."""
    body = t["table"]
    column = t.get("column")
    if column is not None and not isinstance(column, str):
        problems.append(f"{where}.column must be a string, got {column!r}")
        column = None
    if isinstance(body, str):
        p = Path(body).expanduser()
        path = p if p.is_absolute() else base_dir / p
        got = _read_csv(path, body, column, where, problems)
        rows, lines = got if got is not None else (None, None)
        spec.table, spec.column = body, column
        shown = repr(body)
    elif isinstance(body, list):
        if column is not None:
            problems.append(f"{where}: column applies to a CSV table, not to inline rows")
        rows = _inline_rows(body, where, problems)
        shown, lines = "", None
    else:
        problems.append(f"{where}.table must be the path of a CSV file (columns time and value) or an array of "
                        f"rows [time, value], got {body!r}")
        rows, shown, lines = None, "", None
    if rows is not None and _check_rows(rows, where, shown, problems, lines):
        spec.rows = rows


def _inline_rows(body: list, where: str, problems: list):
    """Inline ``[time, value]`` rows as ``[(time, value)]``, or None with the problem noted."""
    rows = []
    for j, row in enumerate(body):
        if not isinstance(row, list) or len(row) != 2:
            problems.append(f"{where}.table[{j}] must be a row [time, value], got {row!r}")
            return None
        tt = _num(row[0], f"{where}.table[{j}][0] (the time)", problems)
        vv = _value(row[1], f"{where}.table[{j}][1] (the value)", problems)
        if tt is None or vv is None:
            return None
        rows.append((tt, vv))
    if not rows:
        problems.append(f"{where}.table is empty: give at least one row [time, value]")
        return None
    return rows


def parse_inputs(data, base_dir: Path, problems: list) -> list[InputSpec]:
    """The ``[[inputs]]`` array of a configuration (``data``), every problem appended to ``problems``."""
    if not isinstance(data, list):
        problems.append("inputs must be an array of tables ([[inputs]] with variable = \"component.input\" and "
                        "one of pulse, step or table)")
        return []
    specs = [_parse_one(t, i, base_dir, problems) for i, t in enumerate(data)]
    specs = [s for s in specs if s is not None]
    seen: dict = {}
    for s in specs:
        if s.name is None:
            continue
        if s.name in seen:
            problems.append(f"{s.where}: name = {s.name!r} is already the name of {seen[s.name]}; names must differ")
        seen[s.name] = s.where
    return specs


def load_inputs_file(path) -> list[InputSpec]:
    """The ``[[inputs]]`` tables of a TOML file that holds only them (``ga-walker run/walk --inputs FILE``);
    relative CSV paths are relative to the file's folder. Messages name them ``FILE: inputs[i]``."""
    path = Path(path)
    shown = str(path)
    data = read_toml_file(path, "--inputs: the file")
    problems: list[str] = []
    for key in data:
        if key not in ("inputs", "format"):
            problems.append(f"{shown}: unknown key {key!r}{suggest(key, ('inputs',))}; an inputs file holds "
                            f"[[inputs]] tables only")
    specs = parse_inputs(data.get("inputs", []), path.resolve().parent, problems)
    if "inputs" not in data and not problems:
        problems.append(f"{shown}: no [[inputs]] table")
    for s in specs:
        s.where = f"{shown}: {s.where}"
    if problems:
        raise ConfigError([f"--inputs {shown}: {p}" for p in problems])
    return specs


def push_inputs(text: str, plant: str, index: int) -> list[dict]:
    """The ``[[inputs]]`` mappings of ``--push START,DURATION,FX[,FY]``: pulses on ``plant``'s ``F_ext_x``
    (and ``F_ext_y``), named ``push{index}`` (``push{index}_y``)."""
    parts = [p.strip() for p in text.split(",")]
    nums = []
    for p in parts:
        try:
            x = float(p)
        except ValueError:
            x = None
        if x is None or not math.isfinite(x):
            nums = None
            break
        nums.append(x)
    if nums is None or len(nums) not in (3, 4):
        raise ConfigError(f"--push {text!r}: expected START,DURATION,FORCE_X[,FORCE_Y] (seconds, seconds, newtons), "
                          "e.g. --push 3.0,0.1,30")
    out = [{"name": f"push{index}", "variable": f"{plant}.F_ext_x",
            "pulse": {"start": nums[0], "duration": nums[1], "value": nums[2]}}]
    if len(nums) == 4:
        out.append({"name": f"push{index}_y", "variable": f"{plant}.F_ext_y",
                    "pulse": {"start": nums[0], "duration": nums[1], "value": nums[3]}})
    return out


def input_fields(spec: InputSpec) -> tuple:
    """The fields of ``spec`` a sweep may set (``inputs.NAME.FIELD``)."""
    return _FIELDS.get(spec.kind, ())


def set_input_field(specs: list[InputSpec], key: str, value, where: str) -> list[str]:
    """Set ``NAME.FIELD`` (the part of a sweep axis after ``inputs.``) on the named spec, in place; the problems
    (an unknown name or field, a bad value), empty when it was set."""
    name, dot, fld = key.partition(".")
    named = {s.name: s for s in specs if s.name}
    if not dot or not fld:
        return [f"{where}: {('inputs.' + key)!r} is not inputs.NAME.FIELD (e.g. inputs.push.start, where an "
                f"[[inputs]] table has name = \"push\")"]
    if name not in named:
        have = ", ".join(named) or "none (give the [[inputs]] table a name = \"...\")"
        return [f"{where}: no [[inputs]] table is named {name!r}{suggest(name, named)}; named ones: {have}"]
    spec = named[name]
    fields = input_fields(spec)
    if fld not in fields:
        if spec.kind == "table":
            return [f"{where}: inputs.{name} is a table: its rows cannot be an axis (a pulse's or step's start, "
                    f"duration and value can)"]
        return [f"{where}: a {spec.kind} has no field {fld!r}{suggest(fld, fields)}; its fields: {', '.join(fields)}"]
    problems: list[str] = []
    if fld == "value":
        v = _value(value, where, problems)
    else:
        v = _num(value, where, problems)
        if v is not None and fld == "duration" and v < 0:
            problems.append(f"{where}: a pulse's duration must be >= 0, got {value!r}")
    if not problems:
        setattr(spec, fld, v)
    return problems


def input_to_mapping(spec: InputSpec) -> dict:
    """The ``[[inputs]]`` table of ``spec`` (a CSV table as its rows inline, so that it needs no file)."""
    t: dict = {"variable": spec.variable}
    if spec.name:
        t["name"] = spec.name
    if spec.kind == "table":
        t["table"] = [[r[0], r[1]] for r in spec.rows]
    else:
        t[spec.kind] = {f: getattr(spec, f) for f in _FIELDS[spec.kind]}
    return t


@dataclass
class Signal:
    """A resolved input signal on the master's grid t_k = t0 + k*h.

    ``continuous``: a continuous Real input (a table is interpolated linearly); ``cast`` turns a value into the
    variable's type (float, int or bool).
    """

    spec: InputSpec
    t0: float
    h: float
    continuous: bool = True
    cast: Any = float
    _k_on: int | None = field(default=None, repr=False)
    _k_off: int | None = field(default=None, repr=False)
    _times: list | None = field(default=None, repr=False)

    def __post_init__(self):
        s = self.spec
        if s.kind in ("pulse", "step"):
            self._k_on = self.first_point_at_or_after(s.start)
            if s.kind == "pulse":
                self._k_off = self.first_point_at_or_after(s.start + s.duration)
        else:
            self._times = [r[0] for r in s.rows]

    def first_point_at_or_after(self, t: float) -> int:
        """The index k of the first communication point t_k >= t (t within GRID_TOL h of a point is on it)."""
        return math.ceil((t - self.t0) / self.h - GRID_TOL)

    def steps(self) -> tuple[int, int | None]:
        """``(k_on, k_off)``: a pulse is active at k_on <= k < k_off, a step from k_on on (k_off None)."""
        return self._k_on, self._k_off

    def active(self, k: int) -> bool:
        if self.spec.kind == "pulse":
            return self._k_on <= k < self._k_off
        if self.spec.kind == "step":
            return k >= self._k_on
        return True

    def value_at(self, k: int, t: float):
        """The signal's value at t_k (only meaningful where :meth:`active`)."""
        s = self.spec
        if s.kind != "table":
            return self.cast(s.value)
        rows, times = s.rows, self._times
        j = bisect.bisect_right(times, t + GRID_TOL * self.h) - 1   # the last row at or before t_k (after a jump)
        if j < 0:
            return self.cast(rows[0][1])
        if j == len(rows) - 1 or not self.continuous:
            return self.cast(rows[j][1])
        (ta, va), (tb, vb) = rows[j], rows[j + 1]
        if ta >= t - GRID_TOL * self.h:
            return self.cast(va)
        w0 = (tb - t) / (tb - ta)                  # fmpy's interpolation, term for term
        return self.cast(w0 * va + (1 - w0) * vb)


def copy_inputs(specs: list[InputSpec]) -> list[InputSpec]:
    return copy.deepcopy(specs)
