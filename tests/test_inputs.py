"""Input signals, the ``[[inputs]]`` tables (docs/orchestrator.md, "Input signals"): the parser and its errors, the
check against the FMUs, what the master applies when (pulse, step, table, several signals on one input, both
orderings), ``--inputs`` and ``--push``, sweep axes ``inputs.NAME.FIELD``, what ``export-ssp`` says and writes, the
libcosim runner.

FMUs (built once per module, in subprocesses):

* the foreign C chain (tests/foreign/foreign_plant.c, compiled with gcc against fmpy's headers): joint i is a unit
  double integrator, angle'' = torque, integrated exactly with the torque held over the step. So the zero-order
  hold of a signal reads back exactly: rate_2(t_k) = h * (the sum of the torque_2 values applied at t_0..t_k-1),
  and a pulse's impulse is rate_2 after it;
* the foreign PD controller (pythonfmu, direct feedthrough u_2 = -gain_p (phi_2 - setpoint_2) - gain_d omega_2): a
  signal on phi_2 read back by the output u_2 at the same communication point.

Runs go through ``python -m orchestrator`` (and the reference through fmpy's ``simulate_fmu``) in subprocesses that
never imported the project; configuration errors are checked in-process through ``orchestrator.cli.main`` (only
model descriptions are read there).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main as cli_main
from orchestrator.config import ConfigError, config_from_mapping
from orchestrator.inputs import InputSpec, Signal

HERE = Path(__file__).resolve().parent
PY = sys.executable
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not found: the C chain FMU cannot be built")
TIMEOUT = 600


def _build(args, out: Path) -> Path:
    proc = subprocess.run([PY, str(HERE / "foreign" / "build_foreign.py"), *args, "--output", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    if shutil.which("gcc") is None:
        pytest.skip("gcc not found")
    return _build(["plant", "--links", "2"], tmp_path_factory.mktemp("chain") / "chain2.fmu")


@pytest.fixture(scope="module")
def pd(tmp_path_factory):
    return _build(["controller", "--links", "2", "--names", "foreign"], tmp_path_factory.mktemp("pd") / "pd2.fmu")


def cli(*args, cwd=None):
    return subprocess.run([PY, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=TIMEOUT, cwd=cwd)


def read_csv(path):
    from fmpy.util import read_csv as fmpy_read_csv
    return fmpy_read_csv(str(path))


def chain_config(tmp_path: Path, chain: Path, inputs: str, h=1e-3, stop=0.06, ordering="gauss-seidel",
                 names="", name="sys.toml") -> Path:
    """The C chain alone (no controller), its inputs driven by ``inputs`` ([[inputs]] tables)."""
    path = tmp_path / name
    path.write_text(textwrap.dedent(f"""\
        [simulation]
        stop_time = {stop!r}
        step_size = {h!r}
        ordering = "{ordering}"
        [components.plant]
        fmu = "{chain}"
        role = "plant"
        [initialization]
        reference = "none"
        """) + names + "\n" + textwrap.dedent(inputs), encoding="utf-8")
    return path


def zoh(torque: np.ndarray, h: float):
    """angle_2, rate_2 at t_0..t_K of the exact double integrator with torque[k] held over [t_k, t_k+1)."""
    a, r = [0.0], [0.0]
    for u in torque[:-1]:
        a.append(a[-1] + h * r[-1] + 0.5 * h * h * u)
        r.append(r[-1] + h * u)
    return np.array(a), np.array(r)


def run_chain(tmp_path, chain, inputs, *args, **kw):
    cfg = chain_config(tmp_path, chain, inputs, **kw)
    proc = cli("run", cfg, "--out", tmp_path / "o", "--no-plots", "-q", *args)
    assert proc.returncode == 0, proc.stderr
    return read_csv(tmp_path / "o" / "results.csv"), proc.stderr


# ----------------------------------------------------------------------------- the grid arithmetic (no FMU)

def test_a_pulse_is_active_on_the_points_inside_its_window():
    """[start, start + duration) on the grid, boundaries within 1e-6 h of a point on it: 0.3 / 0.1 is
    2.9999999999999996 in floating point, yet the pulse from 0.3 s for 0.3 s is the three points 0.3, 0.4, 0.5."""
    def sig(kind, h=0.1, t0=0.0, **f):
        return Signal(InputSpec(variable="p.u", kind=kind, **f), t0, h)
    s = sig("pulse", start=0.3, duration=0.3, value=2.0)
    assert s.steps() == (3, 6) and [k for k in range(10) if s.active(k)] == [3, 4, 5]
    s = sig("pulse", start=0.25, duration=0.1, value=2.0)                   # between points: 0.3 only
    assert [k for k in range(10) if s.active(k)] == [3]
    s = sig("pulse", start=0.31, duration=0.05, value=2.0)                  # no point inside
    assert not any(s.active(k) for k in range(10))
    s = sig("pulse", start=1.0, duration=0.2, value=2.0, t0=0.7, h=0.1)     # counted from t0
    assert s.steps() == (3, 5)
    s = sig("step", start=0.3, value=1.0)
    assert [s.active(k) for k in (2, 3, 100)] == [False, True, True]
    # a table: linear between rows, the value after a jump at its time, the ends held (fmpy's convention)
    s = sig("table", h=1e-3, rows=[(0.01, 0.0), (0.02, 1.0), (0.02, -1.0), (0.04, 0.0)])
    at = {t: s.value_at(round(t / 1e-3), t) for t in (0.0, 0.01, 0.015, 0.02, 0.03, 0.04, 0.05)}
    assert at == pytest.approx({0.0: 0.0, 0.01: 0.0, 0.015: 0.5, 0.02: -1.0, 0.03: -0.5, 0.04: 0.0, 0.05: 0.0},
                               abs=1e-15)
    held = Signal(InputSpec(variable="p.n", kind="table", rows=[(0.0, 1.0), (0.02, 3.0)]), 0.0, 1e-3,
                  continuous=False, cast=int)
    assert [held.value_at(k, k * 1e-3) for k in (0, 19, 20, 30)] == [1, 1, 3, 3]


# ----------------------------------------------------------------------------- the parser's errors

def _parse(inputs, base_dir=None):
    config_from_mapping({"components": {"plant": {"fmu": "chain.fmu"}}, "inputs": inputs}, base_dir=base_dir)


PULSE = {"start": 0.1, "duration": 0.1, "value": 1.0}


@pytest.mark.parametrize("inputs, needles", [
    ([{"variable": "plant.u", "pluse": PULSE}], ["inputs[0]: unknown key 'pluse' (did you mean 'pulse'?)",
                                                 "give exactly one of pulse"]),
    ([{"variable": "plant.u", "pulse": {"start": 0.1, "value": 1.0}}], ["inputs[0].pulse: missing duration"]),
    ([{"variable": "plant.u", "pulse": {**PULSE, "strat": 1}}], ["unknown key 'strat' (did you mean 'start'?)"]),
    ([{"variable": "plant.u", "pulse": {**PULSE, "duration": -0.1}}],
     ["inputs[0].pulse.duration must be >= 0, got -0.1"]),
    ([{"variable": "plant.u", "pulse": PULSE, "step": {"start": 0, "value": 1}}],
     ["inputs[0]: give exactly one of pulse", "(got pulse, step)"]),
    ([{"variable": "plant.u"}], ["inputs[0]: give exactly one of pulse"]),
    ([{"pulse": PULSE}], ["inputs[0]: missing variable"]),
    ([{"variable": "u", "pulse": PULSE}], ["inputs[0].variable must be \"component.input\""]),
    ([{"variable": "plant.u", "step": {"start": 0.1, "value": "high"}}],
     ["inputs[0].step.value must be a finite number", "'high'"]),
    ([{"variable": "plant.u", "step": {"start": float("nan"), "value": 1}}],
     ["inputs[0].step.start must be a finite number"]),
    ([{"variable": "plant.u", "table": [[0, 1], [0.2, 2], [0.1, 3]]}],
     ["inputs[0].table: row 2: the time column decreases (0.1 after 0.2)"]),
    ([{"variable": "plant.u", "table": [[0, 1], [0.1, 2], [0.1, 3], [0.1, 4]]}], ["given three times"]),
    ([{"variable": "plant.u", "table": []}], ["inputs[0].table is empty"]),
    ([{"variable": "plant.u", "table": [[0, 1, 2]]}], ["inputs[0].table[0] must be a row [time, value]"]),
    ([{"variable": "plant.u", "table": 3}], ["inputs[0].table must be the path of a CSV file"]),
    ([{"variable": "plant.u", "pulse": PULSE, "column": "x"}], ["column applies to a CSV table only"]),
    ([{"name": "a.b", "variable": "plant.u", "pulse": PULSE}], ["inputs[0].name must be a word"]),
    ([{"name": "push", "variable": "plant.u", "pulse": PULSE}, {"name": "push", "variable": "plant.v", "pulse": PULSE}],
     ["inputs[1]: name = 'push' is already the name of inputs[0]"]),
    ([{"variable": "plnt.u", "pulse": PULSE}], ["inputs[0].variable: unknown component 'plnt' (did you mean 'plant'?)"]),
    ({"variable": "plant.u"}, ["inputs must be an array of tables"]),
])
def test_bad_inputs_tables_name_the_key(inputs, needles):
    with pytest.raises(ConfigError) as e:
        _parse(inputs)
    for n in needles:
        assert n in str(e.value), f"{n!r} not in {e.value}"


@pytest.mark.parametrize("csv, extra, needles", [
    (None, {}, ["inputs[0].table: the file 'pushes.csv' does not exist"]),
    ("time,value\n0,0\n0.1,abc\n", {}, ["'pushes.csv' line 3, column 'value': 'abc' is not a finite number"]),
    ("time,value\n0,0\n0.2,1\n0.1,2\n", {}, ["'pushes.csv' line 4: the time column decreases (0.1 after 0.2)"]),
    ("t,value\n0,0\n", {}, ["line 1: the first column must be named time"]),
    ("time,value\n", {}, ["has a header but no rows"]),
    ("", {}, ["is empty: it needs a header"]),
    ("time,a,b\n0,1,2\n", {}, ["has the columns a, b besides time: name the one to read with column"]),
    ("time,F_ext_x,F_ext_y\n0,1,2\n", {"column": "F_ext_z"}, ["has no column 'F_ext_z'", "did you mean"]),
    ("time,value\n0,0,1\n", {}, ["line 2: 3 fields, the header has 2"]),
    ("time,value\n0,inf\n", {}, ["'inf' is not a finite number"]),
])
def test_bad_csv_tables_name_the_file_and_line(tmp_path, csv, extra, needles):
    if csv is not None:
        (tmp_path / "pushes.csv").write_text(csv)
    with pytest.raises(ConfigError) as e:
        _parse([{"variable": "plant.u", "table": "pushes.csv", **extra}], base_dir=tmp_path)
    for n in needles:
        assert n in str(e.value), f"{n!r} not in {e.value}"


def test_a_csv_table_is_read_relative_to_the_configuration(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "pushes.csv").write_text("# the pushes\ntime,F_ext_x,F_ext_y\n0,1,2\n0.5,3,4\n0.5,5,6\n")
    (tmp_path / "sys.toml").write_text('[components.plant]\nfmu = "x.fmu"\n[[inputs]]\nvariable = "plant.F_ext_y"\n'
                                       'table = "sub/pushes.csv"\ncolumn = "F_ext_y"\n')
    from orchestrator.config import load_config
    cfg = load_config(tmp_path / "sys.toml")
    assert cfg.inputs[0].rows == [(0.0, 2.0), (0.5, 4.0), (0.5, 6.0)] and cfg.inputs[0].table == "sub/pushes.csv"


def _expect_exit_2(capsys, argv, *needles, out=None):
    code = cli_main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    for n in needles:
        assert n in err, f"{n!r} not in:\n{err}"
    if out is not None:
        assert not Path(out).exists(), "an output folder was created for a rejected run"
    return err


def test_the_cli_refuses_bad_inputs_with_exit_2_and_writes_nothing(tmp_path, capsys):
    cfg = tmp_path / "sys.toml"
    cfg.write_text('[components.plant]\nfmu = "x.fmu"\n[[inputs]]\nvariable = "plant.u"\n'
                   'pulse = { start = 1.0, duration = -0.5, value = 2.0 }\n')
    out = tmp_path / "o"
    _expect_exit_2(capsys, ["run", cfg, "--out", out], "inputs[0].pulse.duration must be >= 0, got -0.5", out=out)
    cfg.write_text('[components.plant]\nfmu = "x.fmu"\n')
    _expect_exit_2(capsys, ["run", cfg, "--out", out, "--inputs", tmp_path / "none.toml"],
                   "--inputs: ", "none.toml' does not exist", out=out)
    extra = tmp_path / "extra.toml"
    extra.write_text('[simulation]\nstop_time = 1\n[[inputs]]\nvariable = "plant.u"\nstep = { strt = 1, value = 2 }\n')
    _expect_exit_2(capsys, ["run", cfg, "--out", out, "--inputs", extra],
                   "unknown key 'simulation'", "an inputs file holds [[inputs]] tables only",
                   "inputs[0].step: unknown key 'strt' (did you mean 'start'?)", out=out)
    for bad in ("1,2", "a,0.1,3", "1,0.1,3,4,5", "1,nan,3"):
        _expect_exit_2(capsys, ["run", cfg, "--out", out, "--push", bad],
                       f"--push {bad!r}: expected START,DURATION,FORCE_X[,FORCE_Y]", out=out)
    _expect_exit_2(capsys, ["run", cfg, "--out", out, "--push", "1,-0.1,3"],
                   "--push: inputs[0].pulse.duration must be >= 0, got -0.1", out=out)


# ----------------------------------------------------------------------------- the check against the FMUs

@needs_gcc
@pytest.mark.parametrize("inputs, needles", [
    ('variable = "plant.torque_3"\nstep = { start = 0.01, value = 1.0 }',
     ["inputs[0]: unknown variable plant.torque_3 (did you mean 'torque_2'?)"]),
    ('variable = "plant.angle_1"\nstep = { start = 0.01, value = 1.0 }',
     ["inputs[0]: causality mismatch: plant.angle_1 is output; [[inputs]] drive inputs (causality input) only"]),
    ('variable = "plant.length_1"\nstep = { start = 0.01, value = 1.0 }', ["plant.length_1 is parameter"]),
    ('variable = "plant.torque_2"\nstep = { start = 0.01, value = true }',
     ["inputs[0]: type mismatch: plant.torque_2 is Real, its signal values must be a number, got True"]),
    ('variable = "plant.torque_2"\npulse = { start = 0.01, duration = 0.01, value = 1.0 }\n[[inputs]]\n'
     'variable = "plant.torque_2"\ntable = [[0.0, 1.0]]',
     ["inputs[1]: a table drives plant.torque_2 at every time, so the [[inputs]] before it on that variable "
      "(inputs[0]) would never apply"]),
])
def test_the_check_names_the_variable_and_what_is_wrong(tmp_path, capsys, chain, inputs, needles):
    cfg = chain_config(tmp_path, chain, "[[inputs]]\n" + inputs)
    _expect_exit_2(capsys, ["validate", cfg], *needles)


@needs_gcc
def test_an_input_driven_by_a_connection_takes_no_signal(tmp_path, capsys, chain, pd):
    cfg = tmp_path / "pair.toml"
    cfg.write_text(textwrap.dedent(f"""\
        [components.plant]
        fmu = "{chain}"
        role = "plant"
        [components.pd]
        fmu = "{pd}"
        [initialization]
        reference = "none"
        [[connections]]
        from = "pd.u_2"
        to = "plant.torque_2"
        [[inputs]]
        name = "push"
        variable = "plant.torque_2"
        pulse = {{ start = 0.01, duration = 0.01, value = 1.0 }}
        """))
    _expect_exit_2(capsys, ["validate", cfg], "inputs[0] (push): plant.torque_2 is already driven by the connection "
                                              "from pd.u_2; an input takes either a connection or [[inputs]] signals")


# ----------------------------------------------------------------------------- what the master applies

@needs_gcc
@pytest.mark.parametrize("ordering", ["gauss-seidel", "jacobi"])
def test_a_pulse_on_the_grid_is_held_over_its_steps_and_gives_value_times_duration(tmp_path, chain, ordering):
    """A pulse of 3 N m from 20 ms for 5 ms at h = 1 ms: the points t = 20..24 ms hold 3 (recorded as applied), every
    other point 0 (the input's start value); rate_2 after it is 3 x 5 ms exactly and the whole run is the exact
    zero-order hold of that torque, to rounding."""
    h = 1e-3
    r, err = run_chain(tmp_path, chain, """
        [[inputs]]
        name = "push"
        variable = "plant.torque_2"
        pulse = { start = 0.02, duration = 0.005, value = 3.0 }
        """, h=h, ordering=ordering)
    k = np.arange(len(r))
    expected = np.where((k >= 20) & (k < 25), 3.0, 0.0)
    assert np.array_equal(r["time"], k * h) and np.array_equal(r["torque_2"], expected)
    a, rate = zoh(expected, h)
    np.testing.assert_allclose(r["rate_2"], rate, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["angle_2"], a, rtol=0, atol=1e-12)
    assert r["rate_2"][-1] == pytest.approx(3.0 * 0.005, abs=1e-15)          # the impulse: value x duration
    assert "between communication points" not in err


@needs_gcc
def test_a_pulse_between_points_is_applied_on_the_points_inside_its_window(tmp_path, chain):
    """From 20.5 ms for 5.2 ms at h = 1 ms: the points 21..25 ms (five steps, 15 mN m s, not 3 x 5.2 ms), said as a
    warning; a pulse shorter than a step between two points is seen by none, also said."""
    r, err = run_chain(tmp_path, chain, """
        [[inputs]]
        variable = "plant.torque_2"
        pulse = { start = 0.0205, duration = 0.0052, value = 3.0 }
        [[inputs]]
        variable = "plant.torque_2"
        pulse = { start = 0.0401, duration = 0.0005, value = 100.0 }
        """)
    k = np.arange(len(r))
    assert np.array_equal(r["torque_2"], np.where((k >= 21) & (k < 26), 3.0, 0.0))
    assert r["rate_2"][-1] == pytest.approx(0.015, abs=1e-15)
    assert ("inputs[0]: a pulse of 3.0 from 0.0205 s for 0.0052 s on plant.torque_2 starts or ends between "
            "communication points: it is applied at t = 0.021 s to 0.025 s, held over 5 steps of h = 0.001 s "
            "(0.005 s in all, impulse 0.015 instead of 0.0156)") in err
    assert "inputs[1]: a pulse of 100.0 from 0.0401 s for 0.0005 s on plant.torque_2 falls between two " \
           "communication points (h = 0.001 s): no step sees it" in err


@needs_gcc
def test_steps_tables_and_the_last_active_signal(tmp_path, chain):
    """A table (linear, a jump at 30 ms: the value after it from that point on, the ends held), a pulse declared
    after it that replaces it on its window, a step that replaces both from its start; the input's base elsewhere
    is its configured start value."""
    h = 1e-3
    r, err = run_chain(tmp_path, chain, """
        [components.plant.parameters]
        torque_2 = 0.25
        [[inputs]]
        variable = "plant.torque_2"
        table = [[0.01, 0.0], [0.02, 1.0], [0.03, 1.0], [0.03, -1.0], [0.04, 0.0]]
        [[inputs]]
        variable = "plant.torque_2"
        pulse = { start = 0.015, duration = 0.002, value = 7.0 }
        [[inputs]]
        variable = "plant.torque_2"
        step = { start = 0.05, value = 2.0 }
        """, h=h)
    t = r["time"]
    table = np.interp(t, [0.01, 0.02, 0.03], [0.0, 1.0, 1.0])
    table = np.where(t >= 0.03 - 1e-12, np.interp(t, [0.03, 0.04], [-1.0, 0.0]), table)
    expected = np.where((t >= 0.015 - 1e-12) & (t < 0.017 - 1e-12), 7.0, table)
    expected = np.where(t >= 0.05 - 1e-12, 2.0, expected)
    np.testing.assert_allclose(r["torque_2"], expected, rtol=0, atol=1e-12)
    assert r["torque_2"][30] == -1.0 and r["torque_2"][16] == 7.0 and r["torque_2"][0] == 0.0
    a, rate = zoh(r["torque_2"], h)
    np.testing.assert_allclose(r["rate_2"], rate, rtol=0, atol=1e-12)
    # without the signals the input keeps its configured start value 0.25
    r0, _ = run_chain(tmp_path, chain, """
        [components.plant.parameters]
        torque_2 = 0.25
        [[inputs]]
        variable = "plant.torque_2"
        step = { start = 0.05, value = 2.0 }
        """, h=h)
    assert set(r0["torque_2"][:50]) == {0.25} and set(r0["torque_2"][50:]) == {2.0}


@needs_gcc
def test_a_table_follows_fmpys_input_convention(tmp_path, chain):
    """The same CSV table through our master and through fmpy.simulate_fmu(input=...) on the same FMU (output
    interval = h: fmpy sets the input at t_k before each doStep): the same trajectory to rounding, rows off the
    grid and the last value held after the table's end."""
    rows = [(0.0, 0.0), (0.0123, 1.7), (0.031, -0.4), (0.05, 2.0)]
    (tmp_path / "u.csv").write_text("time,value\n" + "".join(f"{t!r},{v!r}\n" for t, v in rows))
    r, _ = run_chain(tmp_path, chain, '[[inputs]]\nvariable = "plant.torque_2"\ntable = "u.csv"\n', h=1e-3, stop=0.06)
    script = textwrap.dedent(f"""
        import json, sys, numpy as np
        from fmpy import simulate_fmu
        u = np.array({rows!r}, dtype=[("time", float), ("torque_2", float)])
        res = simulate_fmu({str(chain)!r}, start_time=0.0, stop_time=0.06, output_interval=1e-3, input=u,
                           output=["angle_2", "rate_2"])
        bad = [m for m in sys.modules if m.split(".")[0] in ("orchestrator", "plant_fmu", "controller_fmu")]
        print(json.dumps({{"t": list(res["time"]), "a": list(res["angle_2"]), "r": list(res["rate_2"]), "bad": bad}}))
        """)
    proc = subprocess.run([PY, "-c", script], capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    ref = json.loads(proc.stdout.splitlines()[-1])
    assert ref["bad"] == [] and len(ref["t"]) == len(r) == 61
    np.testing.assert_allclose(r["time"], ref["t"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["rate_2"], ref["r"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["angle_2"], ref["a"], rtol=0, atol=1e-12)
    assert r["torque_2"][-1] == 2.0 and r["torque_2"][12] == pytest.approx(1.7 * 12 / 12.3, abs=1e-12)


@needs_gcc
@pytest.mark.parametrize("ordering", ["gauss-seidel", "jacobi"])
def test_a_feedthrough_output_sees_the_signal_at_its_own_point(tmp_path, pd, ordering):
    """A signal is set at t_k before anything is read there, under Jacobi too (it is no other FMU's output, so it
    has no one-step lag): the PD's u_2 = -gain_p phi_2 at t_k holds the step's value from its first point on."""
    cfg = tmp_path / "pd.toml"
    cfg.write_text(textwrap.dedent(f"""\
        connections = []
        [simulation]
        stop_time = 0.01
        step_size = 1e-3
        ordering = "{ordering}"
        [components.pd]
        fmu = "{pd}"
        [components.pd.parameters]
        gain_p = 100.0
        gain_d = 0.0
        [initialization]
        reference = "none"
        [[inputs]]
        variable = "pd.phi_2"
        step = {{ start = 0.004, value = 0.2 }}
        """))
    proc = cli("run", cfg, "--out", tmp_path / "o", "--no-plots", "-q")
    assert proc.returncode == 0, proc.stderr
    r = read_csv(tmp_path / "o" / "results.csv")
    expected = np.where(np.arange(11) >= 4, 0.2, 0.0)
    assert np.array_equal(r["phi_2"], expected)
    np.testing.assert_allclose(r["u_2"], -100.0 * expected, rtol=0, atol=1e-12)


@needs_gcc
def test_push_and_inputs_options_with_a_mapped_name(tmp_path, chain):
    """--push START,DURATION,FX is a pulse on the plant's F_ext_x (here mapped to the chain's torque_2 through its
    names table, recorded under the canonical name); --inputs FILE adds a file's tables, its CSV relative to it."""
    names = '[components.plant.names]\n"F_ext_x" = "torque_2"\n'
    cfg = chain_config(tmp_path, chain, "", names=names)
    (tmp_path / "more").mkdir()
    (tmp_path / "more" / "late.csv").write_text("time,value\n0.05,-4\n")
    (tmp_path / "more" / "late.toml").write_text('[[inputs]]\nvariable = "plant.F_ext_x"\ntable = "late.csv"\n')
    proc = cli("run", cfg, "--out", tmp_path / "o", "--no-plots", "-q", "--push", "0.02,0.005,3",
               "--push", "0.03,0.002,-1", "--inputs", tmp_path / "more" / "late.toml")
    assert proc.returncode == 0, proc.stderr
    r = read_csv(tmp_path / "o" / "results.csv")
    assert "torque_2" not in r.dtype.names
    # the table (declared before the pushes: --inputs first) is active everywhere; the pushes replace it
    k = np.arange(len(r))
    expected = np.where((k >= 20) & (k < 25), 3.0, np.where((k >= 30) & (k < 32), -1.0, -4.0))
    assert np.array_equal(r["F_ext_x"], expected)
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["columns"]["F_ext_x"] == "plant.torque_2"


# ----------------------------------------------------------------------------- sweeps

def _sweep_base(tmp_path, chain) -> Path:
    return chain_config(tmp_path, chain, """
        [[inputs]]
        name = "push"
        variable = "plant.torque_2"
        pulse = { start = 0.02, duration = 0.005, value = 3.0 }
        [[inputs]]
        name = "table"
        variable = "plant.torque_2"
        step = { start = 1.0, value = 0.0 }
        """, names='[components.plant.names]\n"tau[{i}]" = "torque_{i}"\n', name="base.toml")


@needs_gcc
@pytest.mark.parametrize("axes, needles", [
    ({"inputs.psh.start": [0.0]}, ["axes.inputs.psh.start: no [[inputs]] table is named 'psh' (did you mean 'push'?)"]),
    ({"inputs.push.strat": [0.0]}, ["axes.inputs.push.strat: a pulse has no field 'strat' (did you mean 'start'?)"]),
    ({"inputs.push.duration": [0.01, -1.0]}, ["axes.inputs.push.duration: a pulse's duration must be >= 0, got -1.0"]),
    ({"inputs.push.value": ["high"]}, ["axes.inputs.push.value must be a finite number", "'high'"]),
    ({"inputs.push": [1.0]}, ["'inputs.push' is not inputs.NAME.FIELD"]),
    ({"inputs.table.duration": [1.0]}, ["a step has no field 'duration'"]),
    ({"input.push.start": [0.0]}, ["unknown name 'input.push.start'", "did you mean 'inputs.push.start'"]),
])
def test_bad_input_axes_name_the_key(tmp_path, chain, axes, needles):
    from orchestrator.sweep import check_sweep, load_sweep
    base = _sweep_base(tmp_path, chain)
    with pytest.raises(ConfigError) as e:
        check_sweep(load_sweep({"base": str(base), "axes": axes}))
    for n in needles:
        assert n in str(e.value), f"{n!r} not in {e.value}"


@needs_gcc
def test_a_sweep_varies_a_pulse(tmp_path, chain):
    """ga-walker sweep over inputs.push.value x inputs.push.start (one start after the stop time: never applied),
    with [set] inputs.push.duration; each row's peak torque is the pulse it ran, and a point equals `run` with the
    same pulse in its configuration."""
    base = _sweep_base(tmp_path, chain)
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'base = "{base.name}"\n[set]\n"inputs.push.duration" = 0.002\n'
                     '[axes]\n"inputs.push.value" = [1.5, -2.0]\n"inputs.push.start" = [0.01, 0.5]\n')
    proc = cli("sweep", sweep, "--out", tmp_path / "out", "--workers", 1, "--no-plots", "-q")
    assert proc.returncode == 0, proc.stderr
    import pandas as pd
    table = pd.read_parquet(tmp_path / "out" / "sweep.parquet")
    assert list(table["inputs.push.value"]) == [1.5, 1.5, -2.0, -2.0]
    assert list(table["inputs.push.start"]) == [0.01, 0.5, 0.01, 0.5]
    assert (table["status"] == 0).all(), list(table["message"])
    assert list(table["peak_torque"]) == [1.5, 0.0, 2.0, 0.0]
    text = base.read_text().replace("start = 0.02, duration = 0.005, value = 3.0",
                                    "start = 0.01, duration = 0.002, value = -2.0")
    (tmp_path / "point2.toml").write_text(text)
    run = cli("run", tmp_path / "point2.toml", "--out", tmp_path / "p2", "--no-plots", "-q")
    assert run.returncode == 0, run.stderr
    r = read_csv(tmp_path / "p2" / "results.csv")
    assert np.count_nonzero(r["tau[2]"]) == 2 and table["peak_torque"][2] == np.max(np.abs(r["tau[2]"]))


# ----------------------------------------------------------------------------- SSP and libcosim

@needs_gcc
def test_export_ssp_says_what_it_leaves_out_and_the_archive_runs_alike(tmp_path, chain):
    """The SSD carries no trace of a signal (SSP 1.0 cannot express one: said on stderr, exit 0); the ga-walker
    annotation keeps it, a CSV table as its rows, so `run FILE.ssp` gives the results of `run FILE.toml`."""
    (tmp_path / "u.csv").write_text("time,value\n0,0\n0.03,1.0\n")
    cfg = chain_config(tmp_path, chain, """
        [[inputs]]
        variable = "plant.torque_2"
        table = "u.csv"
        [[inputs]]
        name = "push"
        variable = "plant.torque_2"
        pulse = { start = 0.02, duration = 0.005, value = 3.0 }
        """)
    proc = cli("export-ssp", cfg, "--out", tmp_path / "s.ssp")
    assert proc.returncode == 0, proc.stderr
    assert ("ga-walker: note: inputs[1] (push): the [[inputs]] pulse on plant.torque_2 (a pulse of 3.0 from 0.02 s "
            "for 0.005 s) is not expressible in SSP 1.0: left out of the SSD, so libcosim and OMSimulator run the "
            "archive without it") in proc.stderr
    assert "inputs[0]: the [[inputs]] table on plant.torque_2 (a table of 2 rows (u.csv))" in proc.stderr
    with zipfile.ZipFile(tmp_path / "s.ssp") as zf:
        ssd = zf.read("SystemStructure.ssd").decode()
    standard = ssd[:ssd.index("org.ga-walker.orchestrator")]
    assert "ssv:Parameter " not in standard and "pulse" not in standard
    assert 'Connector name="torque_2" kind="input"' in standard
    for src, out in ((cfg, "a"), (tmp_path / "s.ssp", "b")):
        p = cli("run", src, "--out", tmp_path / out, "--no-plots", "-q")
        assert p.returncode == 0, p.stderr
    assert (tmp_path / "a" / "results.csv").read_bytes() == (tmp_path / "b" / "results.csv").read_bytes()


def _libcosim():
    from orchestrator.libcosim_run import libcosim_available
    return libcosim_available()


@needs_gcc
@pytest.mark.skipif(not _libcosim(), reason="libcosimpy is not installed")
def test_the_libcosim_runner_applies_the_signals_like_our_master(tmp_path, chain):
    """libcosim's override manipulator, given the signal's value at t_k before its step from t_k: the trajectory of
    our master to rounding (libcosim's clock is integer nanoseconds), the column the values applied."""
    cfg = chain_config(tmp_path, chain, """
        [[inputs]]
        variable = "plant.torque_2"
        table = [[0.0, 0.0], [0.0123, 1.7], [0.031, -0.4]]
        [[inputs]]
        variable = "plant.torque_2"
        pulse = { start = 0.02, duration = 0.005, value = 3.0 }
        """, ordering="jacobi")
    ours = cli("run", cfg, "--out", tmp_path / "ours", "--no-plots", "-q")
    assert ours.returncode == 0, ours.stderr
    lc = subprocess.run([PY, "-m", "orchestrator.libcosim_run", str(cfg), "--out", str(tmp_path / "lc"), "--no-plots",
                         "-q"], capture_output=True, text=True, timeout=TIMEOUT)
    assert lc.returncode == 0, lc.stderr
    a, b = read_csv(tmp_path / "ours" / "results.csv"), read_csv(tmp_path / "lc" / "results.csv")
    assert a.dtype.names == b.dtype.names and len(a) == len(b) == 61
    assert np.array_equal(a["torque_2"], b["torque_2"])
    for name in ("rate_2", "angle_2"):
        np.testing.assert_allclose(b[name], a[name], rtol=0, atol=1e-12)
    assert a["rate_2"][-1] != 0.0


# ----------------------------------------------------------------------------- walking: a push at the hip

EXAMPLES = HERE.parent / "examples"


def _per_step(out: Path) -> list:
    return json.loads((out / "summary.json").read_text())["summary"]["per_step"]


def test_walk_push_on_the_passive_compass_gait(tmp_path):
    """ga-walker walk --push 0.3,0.1,5: the plant's F_ext_x holds 5 N on the ten points 0.30..0.39 s (h = 10 ms, an
    impulse of 0.5 N s) and nowhere else, recorded as applied; the walk goes on, its first step changed by it. The
    standard wiring leaves F_ext_x, F_ext_y unconnected without a warning."""
    runs = {}
    for tag, extra in (("push", ["--push", "0.3,0.1,5"]), ("none", [])):
        out = tmp_path / tag
        p = cli("walk", EXAMPLES / "passive_compass_gait.toml", "--steps", "2", "--out", out, "--no-plots", "-q", *extra)
        assert p.returncode == 0, p.stderr
        assert "F_ext" not in p.stderr
        runs[tag] = out
    r = read_csv(runs["push"] / "results.csv")
    on = np.nonzero(r["F_ext_x"])[0]
    np.testing.assert_allclose(r["time"][on], 0.3 + 0.01 * np.arange(10), rtol=0, atol=1e-12)
    assert set(r["F_ext_x"][on]) == {5.0}
    assert "F_ext_x" not in read_csv(runs["none"] / "results.csv").dtype.names     # recorded when driven
    pushed, free = _per_step(runs["push"]), _per_step(runs["none"])
    assert len(pushed) == len(free) == 2
    assert free[0]["length"] == pytest.approx(0.5359, abs=1e-3)                  # the limit cycle's step
    assert abs(pushed[0]["length"] - free[0]["length"]) > 1e-4                   # 0.46 mm longer, pushed


@pytest.mark.slow
def test_walk_push_on_a_designed_gait(tmp_path):
    """The designed 4-link gait (no CONFIG) takes a 20 N push for 0.1 s (2 N s) at 0.8 s and walks its four steps;
    --push with FORCE_Y drives F_ext_y too."""
    out = tmp_path / "w"
    p = cli("walk", "--steps", "4", "--push", "0.8,0.1,20,-5", "--out", out, "--no-plots", "-q")
    assert p.returncode == 0, p.stderr
    r = read_csv(out / "results.csv")
    for name, value in (("F_ext_x", 20.0), ("F_ext_y", -5.0)):
        on = np.nonzero(r[name])[0]
        assert len(on) == 100 and set(r[name][on]) == {value}
        assert r["time"][on[0]] == pytest.approx(0.8, abs=1e-12) and r["time"][on[-1]] == pytest.approx(0.899, abs=1e-12)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == 0 and summary["summary"]["steps"] == 4


@needs_gcc
def test_the_check_warns_of_signals_that_do_not_act_as_written(tmp_path, chain):
    """Overlapping pulses on one input (the later applies where both are active: no sum), a step after the stop
    time, a pulse before the start: warnings, the run still allowed."""
    from orchestrator.check import resolve_system
    from orchestrator.config import load_config
    cfg = chain_config(tmp_path, chain, """
        [[inputs]]
        name = "a"
        variable = "plant.torque_2"
        pulse = { start = 0.01, duration = 0.02, value = 1.0 }
        [[inputs]]
        name = "b"
        variable = "plant.torque_2"
        pulse = { start = 0.02, duration = 0.02, value = 2.0 }
        [[inputs]]
        variable = "plant.torque_2"
        step = { start = 0.07, value = 1.0 }
        [[inputs]]
        variable = "plant.torque_2"
        pulse = { start = -1.0, duration = 0.5, value = 1.0 }
        """, stop=0.06)
    system = resolve_system(load_config(cfg))
    text = "\n".join(system.warnings)
    assert ("inputs[0] (a) and inputs[1] (b) overlap on plant.torque_2: where both are active the later one, "
            "inputs[1] (b), applies (they do not add up)") in text
    assert "inputs[2]: a step to 1.0 at 0.07 s on plant.torque_2 lies outside the run (t = 0 to 0.06 s)" in text
    assert "inputs[3]: a pulse of 1.0 from -1 s for 0.5 s on plant.torque_2 lies outside the run" in text
    (ri,) = system.inputs
    assert [ri.value_at(k, k * 1e-3) for k in (5, 10, 19, 20, 39, 40, 70)] == [0.0, 1.0, 1.0, 2.0, 2.0, 0.0, 1.0]
    assert "not connected" not in text
