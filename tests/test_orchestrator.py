"""The orchestrator: configuration checks, master semantics, failures, swap tests, results, plots.

FMUs used (built once per module, in subprocesses):

* ``foreign_chain`` -- a C plant compiled here with gcc against fmpy's FMI 2.0 headers
  (tests/foreign/foreign_plant.c): unit-inertia double integrators with exact integration,
  names angle_i, rate_i, torque_i, tip_x_i, tip_y_i (skipped cleanly without gcc);
* ``ForeignPD<N>`` -- a pythonfmu PD posture holder with names phi_i, omega_i, u_i;
* ``Standin<N>`` -- the same PD law with the project's controller interface (q_ref, e, V, ...),
  a stand-in for the real controller FMU.

The closed loop of the C plant and a PD controller is linear and integrated exactly, so the
co-simulation under each ordering has a closed-form recursion (computed here in numpy,
independently of the orchestrator): the orderings are checked against it to 1e-12 (only
floating-point rounding separates the two; the numbers are O(1)).

Simulations run in subprocesses (the CLI, or ``python -c`` with the API), as users run them;
configuration errors are checked in-process through ``orchestrator.cli.main`` (nothing is
simulated or loaded there, only model descriptions read).
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main as cli_main

HERE = Path(__file__).resolve().parent
FOREIGN = HERE / "foreign"
PY = sys.executable
HAVE_GCC = shutil.which("gcc") is not None
needs_gcc = pytest.mark.skipif(not HAVE_GCC, reason="gcc not found: the foreign C plant FMU cannot be compiled")

PLANT_NAMES = """
[components.plant.names]
"q[{i}]" = "angle_{i}"
"qd[{i}]" = "rate_{i}"
"tau[{i}]" = "torque_{i}"
"x[{i}]" = "tip_x_{i}"
"y[{i}]" = "tip_y_{i}"
"l[{i}]" = "length_{i}"
"q_start[{i}]" = "angle_{i}_init"
"qd_start[{i}]" = "rate_{i}_init"
"""

CTRL_NAMES = """
[components.controller.names]
"q[{i}]" = "phi_{i}"
"qd[{i}]" = "omega_{i}"
"tau[{i}]" = "u_{i}"
"""


def _build(args, out: Path) -> Path:
    proc = subprocess.run([PY, str(FOREIGN / "build_foreign.py"), *args, "--output", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("fmus")
    out = {}
    if HAVE_GCC:
        out["plant4"] = _build(["plant", "--links", "4"], d / "foreign_plant4.fmu")
        out["plant3"] = _build(["plant", "--links", "3"], d / "foreign_plant3.fmu")
        out["plant4_fmi3"] = _build(["plant", "--links", "4", "--fmi", "3"], d / "foreign_plant4_fmi3.fmu")
    out["pd4"] = _build(["controller", "--links", "4", "--names", "foreign"], d / "foreign_pd4.fmu")
    out["standin4"] = _build(["controller", "--links", "4", "--names", "ours", "--target", "[0.3, -0.1, 2.64, 0.1]"],
                             d / "standin4.fmu")
    return out


def write_config(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def foreign_pair_config(tmp_path, fmus, extra="", sim="", plant_params="", ctrl_params="", name="sys.toml"):
    """Foreign C plant + foreign PD controller, wired explicitly with their own names."""
    sim_lines = {"stop_time": "0.2", "step_size": "1e-3"}
    for line in sim.splitlines():
        key, _, val = line.partition("=")
        sim_lines[key.strip()] = val.strip()
    sim = "\n".join(f"{k} = {v}" for k, v in sim_lines.items())
    return write_config(tmp_path / name, f"""
[simulation]
{sim}
[components.plant]
fmu = "{fmus['plant4']}"
role = "plant"
[components.plant.parameters]
{plant_params}
{PLANT_NAMES}
[components.controller]
fmu = "{fmus['pd4']}"
role = "controller"
[components.controller.parameters]
{ctrl_params}
{CTRL_NAMES}
[initialization]
reference = "none"

[[connections]]
from = "plant.angle_{{1..4}}"
to = "controller.phi_{{1..4}}"
[[connections]]
from = "plant.rate_{{1..4}}"
to = "controller.omega_{{1..4}}"
[[connections]]
from = "controller.u_{{2..4}}"
to = "plant.torque_{{2..4}}"
{extra}
""")


def run_cli(*args, cwd=None, timeout=300):
    env = dict(os.environ)
    return subprocess.run([PY, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=env)


def read_csv(path):
    from fmpy.util import read_csv as fmpy_read_csv
    return fmpy_read_csv(str(path))


def pd_recursion(a0, r0, kp, kd, s, h, K, jacobi):
    """Closed-form sampled loop of a unit double integrator under u = -kp (a - s) - kd r.

    Gauss-Seidel: u_k = f(x_k). Jacobi: u_0 = f(x_0) (consistent start), u_k = f(x_{k-1}).
    Returns the angle at t_0..t_K.
    """
    a, r = float(a0), float(r0)
    prev = (a, r)
    out = [a]
    for k in range(K):
        sa, sr = prev if (jacobi and k > 0) else (a, r)
        u = -kp * (sa - s) - kd * sr
        prev = (a, r)
        a, r = a + (h * r + 0.5 * h * h * u), r + h * u
        out.append(a)
    return np.array(out)


# ----------------------------------------------------------------------------- the API, in-process checks

def test_default_config_is_the_default_scenario():
    from orchestrator import default_config
    cfg = default_config()
    assert cfg.simulation.stop_time == 0.5 and cfg.simulation.step_size == 1e-3
    assert cfg.simulation.ordering == "gauss-seidel"
    assert cfg.components["plant"].builtin == "plant" and cfg.components["plant"].links == 4
    assert cfg.components["controller"].builtin == "controller"
    assert cfg.initialization.reference == "controller" and cfg.initialization.plant == "plant"
    assert cfg.initialization.perturbation == {"q[1]": 0.005, "q[2]": 0.005, "q[3]": -0.005, "q[4]": 0.005}
    assert [(g.variable, g.min) for g in cfg.guards] == [("plant.y[2]", 0.0)]


def test_orchestrator_does_not_import_the_project_maths():
    code = ("import sys, orchestrator, orchestrator.cli, orchestrator.master, orchestrator.plots, "
            "orchestrator.check, orchestrator.api\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('plant_fmu', 'controller_fmu')]\n"
            "print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([PY, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_name_map_patterns_and_exact_entries():
    from orchestrator.config import NameMap
    m = NameMap({"q[{i}]": "angle_{i}", "q[1]": "ankle", "V": "lyap"})
    assert m.to_actual("q[3]") == "angle_3" and m.to_actual("q[1]") == "ankle"
    assert m.to_actual("V") == "lyap" and m.to_actual("e[1]") == "e[1]"
    assert m.to_canonical("angle_12") == "q[12]" and m.to_canonical("ankle") == "q[1]"
    assert m.to_canonical("other") is None


def test_endpoint_ranges_expand():
    from orchestrator.config import expand_endpoint
    assert expand_endpoint("plant.q[2..4]") == [("plant", "q[2]"), ("plant", "q[3]"), ("plant", "q[4]")]
    assert expand_endpoint("p.angle_{1..2}") == [("p", "angle_1"), ("p", "angle_2")]
    assert expand_endpoint("p.V") == [("p", "V")]


def test_csv_round_trip_through_fmpy(tmp_path):
    from orchestrator.results import SimulationResult, write_csv
    rng = np.random.default_rng(1)
    t = 0.1 + np.arange(7) * 1e-3
    vals = {"q[1]": rng.normal(size=7), "tau[2]": rng.normal(size=7) * 1e-300, "plant.V": rng.normal(size=7)}
    write_csv(SimulationResult(time=t, values=vals), tmp_path / "r.csv")
    back = read_csv(tmp_path / "r.csv")
    assert back.dtype.names == ("time", "q[1]", "tau[2]", "plant.V")
    assert np.array_equal(back["time"], t)  # 17 significant digits: exact round trip
    for k, v in vals.items():
        assert np.array_equal(back[k], v)


# ----------------------------------------------------------------------------- configuration errors (exit 2)

def _expect_error(capsys, argv, *needles, out_dir=None):
    code = cli_main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    for n in needles:
        assert n in err, f"{n!r} not in:\n{err}"
    if out_dir is not None:
        assert not Path(out_dir).exists(), "an output folder was created for a rejected run"
    return err


@needs_gcc
def test_missing_fmu_file(tmp_path, capsys, fmus):
    cfg = foreign_pair_config(tmp_path, {**fmus, "plant4": tmp_path / "nope.fmu"})
    _expect_error(capsys, ["run", cfg, "--out", tmp_path / "o"], "does not exist", "nope.fmu", out_dir=tmp_path / "o")


@needs_gcc
@pytest.mark.parametrize("kind", ["text", "empty", "truncated", "no-model-description"])
def test_not_an_fmu(tmp_path, capsys, fmus, kind):
    bad = tmp_path / "bad.fmu"
    if kind == "text":
        bad.write_text("this is not a zip archive\n")
        needle = "not an FMU"
    elif kind == "empty":
        bad.write_bytes(b"")
        needle = "empty"
    elif kind == "truncated":
        data = Path(fmus["plant4"]).read_bytes()
        bad.write_bytes(data[: len(data) // 2])
        needle = "not an FMU"
    else:
        with zipfile.ZipFile(bad, "w") as zf:
            zf.writestr("hello.txt", "hi")
        needle = "no modelDescription.xml"
    cfg = foreign_pair_config(tmp_path, {**fmus, "plant4": bad})
    _expect_error(capsys, ["run", cfg, "--out", tmp_path / "o"], needle, "[components.plant]",
                  out_dir=tmp_path / "o")


@needs_gcc
def test_model_exchange_only_fmu(tmp_path, capsys, fmus):
    me = tmp_path / "me.fmu"
    with zipfile.ZipFile(fmus["plant4"]) as zin, zipfile.ZipFile(me, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b"<CoSimulation ", b"<ModelExchange ").replace(
                    b' canHandleVariableCommunicationStepSize="true"', b"")
            zout.writestr(item, data)
    cfg = foreign_pair_config(tmp_path, {**fmus, "plant4": me})
    _expect_error(capsys, ["run", cfg, "--out", tmp_path / "o"], "no co-simulation interface",
                  out_dir=tmp_path / "o")


@needs_gcc
def test_unknown_variable_suggests_closest_names(tmp_path, capsys, fmus):
    cfg = foreign_pair_config(tmp_path, fmus, extra='[[guards]]\nvariable = "plant.tip_y_22"\nmin = 0.0\n')
    err = _expect_error(capsys, ["validate", cfg], "unknown variable plant.tip_y_22", "did you mean")
    assert "'tip_y_2'" in err
    # a mapped canonical name that maps to nothing says so
    cfg = foreign_pair_config(tmp_path, fmus, plant_params='"m[1]" = 2.0')
    _expect_error(capsys, ["validate", cfg], "unknown variable plant.m[1]")


@needs_gcc
def test_causality_mismatch(tmp_path, capsys, fmus):
    cfg = foreign_pair_config(tmp_path, fmus, extra='[[connections]]\nfrom = "controller.phi_1"\n'
                                                    'to = "plant.torque_2"\n')
    _expect_error(capsys, ["validate", cfg], "causality mismatch", "controller.phi_1 is input")
    cfg = foreign_pair_config(tmp_path, fmus, plant_params='"angle_1" = 0.1')
    _expect_error(capsys, ["validate", cfg], "causality mismatch", "plant.angle_1 is output")


@needs_gcc
def test_type_mismatch(tmp_path, capsys, fmus):
    cfg = foreign_pair_config(tmp_path, fmus, plant_params='"length_1" = "long"')
    _expect_error(capsys, ["validate", cfg], "type mismatch", "length_1 is Real")
    cfg = foreign_pair_config(tmp_path, fmus, plant_params='"length_1" = true')
    _expect_error(capsys, ["validate", cfg], "type mismatch", "boolean")


@needs_gcc
def test_unconnected_input_warns_but_runs(tmp_path, fmus):
    cfg = foreign_pair_config(tmp_path, fmus)
    text = cfg.read_text().replace('from = "controller.u_{2..4}"\nto = "plant.torque_{2..4}"',
                                   'from = "controller.u_{2..3}"\nto = "plant.torque_{2..3}"')
    cfg.write_text(text)
    proc = run_cli("run", cfg, "--out", tmp_path / "o", "--no-plots", "--stop", "0.01")
    assert proc.returncode == 0, proc.stderr
    assert "warning: input plant.torque_4 is not connected" in proc.stderr


@needs_gcc
def test_plant_and_controller_with_different_n(tmp_path, capsys, fmus):
    cfg = write_config(tmp_path / "n.toml", f"""
        [components.plant]
        fmu = "{fmus['plant3']}"
        role = "plant"
        {textwrap.indent(PLANT_NAMES, '        ').strip()}
        [components.controller]
        fmu = "{fmus['pd4']}"
        role = "controller"
        {textwrap.indent(CTRL_NAMES, '        ').strip()}
        [initialization]
        reference = "none"
        """)
    _expect_error(capsys, ["run", cfg, "--out", tmp_path / "o"], "different number of links", "N = 3", "N = 4",
                  out_dir=tmp_path / "o")


def test_malformed_and_inconsistent_configurations(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[simulation\nstop_time = 1\n")
    _expect_error(capsys, ["run", bad, "--out", tmp_path / "o"], "not valid TOML", out_dir=tmp_path / "o")
    bad.write_text('[simulation]\nstop_tme = 1.0\n[components.plant]\nfmu = "x.fmu"\n')
    _expect_error(capsys, ["validate", bad], "unknown key 'stop_tme'", "did you mean 'stop_time'")
    bad.write_text('[components.plant]\nfmu = "x.fmu"\nbuiltin = "plant"\n')
    _expect_error(capsys, ["validate", bad], "exactly one of fmu")
    bad.write_text('[simulation]\nordering = "jacoby"\n[components.plant]\nbuiltin = "plant"\nlinks = 1\n')
    err = _expect_error(capsys, ["validate", bad], "ordering must be one of", "links = N, an integer >= 2")
    assert "did you mean 'jacobi'" in err
    _expect_error(capsys, ["run", tmp_path / "missing.toml"], "does not exist")


@pytest.mark.parametrize("args,needle", [
    (["--step", "0"], "--step must be a finite number > 0"),
    (["--step=-1e-3"], "--step must be a finite number > 0"),
    (["--step", "nan"], "--step must be a finite number"),
    (["--stop=-0.1"], "must be after start_time"),
    (["--start", "1.0", "--stop", "0.5"], "must be after start_time"),
])
def test_bad_step_and_times(tmp_path, capsys, args, needle):
    # checked before any FMU is read or built: the embedded default system is fine here
    _expect_error(capsys, ["run", "--out", tmp_path / "o", *args], needle, out_dir=tmp_path / "o")


@needs_gcc
def test_unwritable_output_folder(tmp_path, capsys, fmus):
    cfg = foreign_pair_config(tmp_path, fmus)
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    _expect_error(capsys, ["run", cfg, "--out", blocker / "sub"], "output folder", "is a file, not a folder")
    _expect_error(capsys, ["run", cfg, "--out", blocker], "exists and is not a folder")


def test_cli_help_everywhere():
    for argv in ([], ["run"], ["build"], ["validate"], ["plot"]):
        proc = run_cli(*argv, "--help")
        assert proc.returncode == 0 and "usage:" in proc.stdout, (argv, proc.stderr)


def test_console_script_installed():
    exe = Path(PY).with_name("ga-walker")
    if not exe.exists():
        pytest.skip("ga-walker console script not installed in this environment")
    proc = subprocess.run([str(exe), "run", "--step", "0", "--out", "/tmp/never"], capture_output=True, text=True)
    assert proc.returncode == 2 and "--step must be a finite number > 0" in proc.stderr


# ----------------------------------------------------------------------------- master semantics

@needs_gcc
@pytest.mark.parametrize("ordering", ["gauss-seidel", "jacobi"])
def test_orderings_match_the_closed_form_recursion(tmp_path, fmus, ordering):
    """Gauss-Seidel applies u(q_k) over [t_k, t_k+1]; Jacobi applies u(q_k-1) (one step late).

    Plant joint i: a'' = u exactly integrated; PD u = -kp (a - s) - kd a'. Start a_2 = 0.2,
    rate_1 = 0.3 (joint 1 is free: a_1 = 0.3 t), setpoints s_3 = 0.1. t0 = 0.1, h = 2 ms.
    """
    kp, kd, h, t0, K = 100.0, 5.0, 2e-3, 0.1, 150
    cfg = foreign_pair_config(
        tmp_path, fmus, sim=f"start_time = {t0}\nstop_time = {t0 + K * h}\nstep_size = {h}\nordering = \"{ordering}\"",
        plant_params='"angle_2_init" = 0.2\n"rate_1_init" = 0.3',
        ctrl_params=f'gain_p = {kp}\ngain_d = {kd}\nsetpoint_3 = 0.1')
    proc = run_cli("run", cfg, "--out", tmp_path / "o", "--no-plots")
    assert proc.returncode == 0, proc.stderr
    r = read_csv(tmp_path / "o" / "results.csv")
    # t_k = t0 + k h, computed from k (never accumulated): equal bit for bit
    assert np.array_equal(r["time"], t0 + np.arange(K + 1) * h)
    jac = ordering == "jacobi"
    for i, (a0, s) in {2: (0.2, 0.0), 3: (0.0, 0.1), 4: (0.0, 0.0)}.items():
        ref = pd_recursion(a0, 0.0, kp, kd, s, h, K, jac)
        np.testing.assert_allclose(r[f"q[{i}]"], ref, rtol=0, atol=1e-12)
        other = pd_recursion(a0, 0.0, kp, kd, s, h, K, not jac)
        if i in (2, 3):  # the two orderings really differ (by far more than the tolerance)
            assert np.max(np.abs(r[f"q[{i}]"] - other)) > 1e-5
    np.testing.assert_allclose(r["q[1]"], 0.3 * (r["time"] - t0), rtol=0, atol=1e-12)
    # the controller's recorded output: GS u(t_k, q_k); Jacobi u(t_k, q_{k-1})
    a2 = r["q[2]"]
    u2 = -kp * a2 - kd * r["qd[2]"]
    if jac:
        np.testing.assert_allclose(r["tau[2]"][1:], u2[:-1], atol=1e-10)
    else:
        np.testing.assert_allclose(r["tau[2]"], u2, atol=1e-10)


@needs_gcc
def test_reruns_are_identical(tmp_path, fmus):
    cfg = foreign_pair_config(tmp_path, fmus, plant_params='"angle_2_init" = 0.2')
    for d in ("a", "b"):
        assert run_cli("run", cfg, "--out", tmp_path / d, "-q").returncode == 0
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert names == ["fig4_stick_figures.png", "results.csv", "step.gif", "summary.json", "timing.json"]
    for name in names:
        if name != "timing.json":  # wall time only
            assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


@needs_gcc
def test_guard_stops_and_keeps_results(tmp_path, fmus):
    """Joint 1 turns at 2 rad/s with the rest straight: the hip y[2] = (l1 + l2) cos(2 t) < 0 after pi/4 s."""
    cfg = foreign_pair_config(tmp_path, fmus, sim="stop_time = 2.0", plant_params='"rate_1_init" = 2.0',
                              extra='[[guards]]\nvariable = "plant.y[2]"\nmin = 0.0\ndescription = "hip above ground"\n')
    proc = run_cli("run", cfg, "--out", tmp_path / "o", "--no-gif")
    assert proc.returncode == 1, proc.stderr
    k = math.floor((math.pi / 2) / (2.0 * 1e-3)) + 1  # first k with 2 k h > pi/2
    t_event = k * 1e-3
    assert "hip above ground" in proc.stderr and f"t = {t_event:.6g} s" in proc.stderr
    r = read_csv(tmp_path / "o" / "results.csv")
    assert len(r) == k + 1 and r["time"][-1] == pytest.approx(t_event, abs=1e-12)
    assert r["y[2]"][-1] < 0 <= r["y[2]"][-2]
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["status"] == 1 and summary["t_stop"] == pytest.approx(t_event)
    assert (tmp_path / "o" / "fig4_stick_figures.png").stat().st_size > 1000


@needs_gcc
def test_fmu_error_stops_with_the_fmu_message(tmp_path, fmus):
    # PD on a 0.01 rad offset asks |u| = 1 N.m; the plant refuses more than 0.5 in fmi2DoStep
    cfg = foreign_pair_config(tmp_path, fmus, plant_params='"angle_2_init" = 0.01\ntorque_limit = 0.5')
    proc = run_cli("run", cfg, "--out", tmp_path / "o", "--no-plots")
    assert proc.returncode == 1
    assert "fmi2DoStep failed with status 3 (error)" in proc.stderr
    assert "torque_2 = -1 exceeds torque_limit = 0.5" in proc.stderr  # the FMU's own log message
    assert "t = 0 s" in proc.stderr
    r = read_csv(tmp_path / "o" / "results.csv")
    assert len(r) == 1 and r["time"][0] == 0.0  # t0 was good, nothing after it


@needs_gcc
def test_non_finite_output_stops(tmp_path, fmus):
    cfg = foreign_pair_config(tmp_path, fmus, plant_params="nan_after = 0.05")
    proc = run_cli("run", cfg, "--out", tmp_path / "o", "--no-plots")
    assert proc.returncode == 1
    assert "non-finite output plant.angle_1 = nan at t = 0.051 s" in proc.stderr
    r = read_csv(tmp_path / "o" / "results.csv")
    assert r["time"][-1] == pytest.approx(0.05, abs=1e-12) and np.all(np.isfinite(r["q[1]"]))


# ----------------------------------------------------------------------------- swap tests

@needs_gcc
def test_swap_foreign_c_plant(tmp_path, fmus):
    """Foreign C plant (other names, mapped) under a controller with the project's interface.

    Exercises the initialization sequence with name mapping: the controller is initialized
    first, its q_ref at t0 (its posture) plus the perturbation becomes the plant's start.
    """
    cfg = write_config(tmp_path / "swap1.toml", f"""
[simulation]
stop_time = 0.4
step_size = 1e-3
[components.controller]
fmu = "{fmus['standin4']}"
role = "controller"
[components.controller.parameters]
kp = 100.0
kd = 20.0
[components.plant]
fmu = "{fmus['plant4']}"
role = "plant"
{PLANT_NAMES}
[initialization]
reference = "controller"
[initialization.perturbation]
"q[2]" = 0.01
"q[3]" = -0.02
"qd[1]" = 0.1
[[guards]]
variable = "plant.y[2]"
min = 0.0
""")
    proc = run_cli("run", cfg, "--out", tmp_path / "o")
    assert proc.returncode == 0, proc.stderr
    r = read_csv(tmp_path / "o" / "results.csv")
    target = [0.3, -0.1, 2.64, 0.1]
    pert = [0.0, 0.01, -0.02, 0.0]
    for i in range(4):
        assert r[f"q[{i + 1}]"][0] == target[i] + pert[i]  # plant started at q_ref(0) + perturbation
        assert r[f"q_ref[{i + 1}]"][0] == target[i]
    assert r["qd[1]"][0] == 0.1
    for i in (2, 3, 4):  # the closed form of the loop, Gauss-Seidel
        ref = pd_recursion(target[i - 1] + pert[i - 1], 0.0, 100.0, 20.0, target[i - 1], 1e-3, 400, False)
        np.testing.assert_allclose(r[f"q[{i}]"], ref, rtol=0, atol=1e-12)
    for f in ("fig3_errors.png", "fig4_stick_figures.png", "step.gif"):
        assert (tmp_path / "o" / f).stat().st_size > 1000, f
    assert "max |q - q_ref|" in proc.stdout and "real-time factor" in proc.stdout


@needs_gcc
def test_swap_foreign_controller_through_the_api(tmp_path, fmus):
    """Foreign pythonfmu PD controller (phi_i, omega_i, u_i) mapped onto the standard wiring."""
    cfg = write_config(tmp_path / "swap2.toml", f"""
[simulation]
stop_time = 0.3
step_size = 1e-3
[components.plant]
fmu = "{fmus['plant4']}"
role = "plant"
[components.plant.parameters]
"angle_3_init" = 0.05
{PLANT_NAMES}
[components.controller]
fmu = "{fmus['pd4']}"
role = "controller"
[components.controller.parameters]
setpoint_2 = 0.1
{CTRL_NAMES}
[initialization]
reference = "none"
""")
    code = textwrap.dedent(f"""
        import json, sys
        from orchestrator import simulate
        r = simulate({str(cfg)!r}, out={str(tmp_path / 'o')!r}, gif=False)
        json.dump({{"status": r.status, "message": r.message, "names": r.names,
                   "q2": r["q[2]"].tolist(), "q3": r["q[3]"].tolist(), "t": r.time.tolist()}}, sys.stdout)
        """)
    proc = subprocess.run([PY, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["status"] == 0, out["message"]
    assert "tau[2]" in out["names"]  # the controller's u_2, recorded under its canonical name
    np.testing.assert_allclose(out["q2"], pd_recursion(0.0, 0.0, 100.0, 20.0, 0.1, 1e-3, 300, False), atol=1e-12)
    np.testing.assert_allclose(out["q3"], pd_recursion(0.05, 0.0, 100.0, 20.0, 0.0, 1e-3, 300, False), atol=1e-12)
    assert (tmp_path / "o" / "fig4_stick_figures.png").stat().st_size > 1000


def test_swap_foreign_controller_with_the_project_plant(tmp_path, fmus):
    """The foreign PD holds the relative joints of the project's plant FMU (builtin, built and cached)."""
    from orchestrator.builtin import builder_available
    if not builder_available("plant"):
        pytest.skip("plant_fmu/build.py not available")
    cfg = write_config(tmp_path / "swap3.toml", f"""
[simulation]
stop_time = 0.2
step_size = 1e-3
[components.plant]
builtin = "plant"
links = 4
[components.plant.parameters]
"q_start[1]" = 0.0
"q_start[2]" = 0.0
"q_start[3]" = 3.0
"q_start[4]" = 0.0
[components.controller]
fmu = "{fmus['pd4']}"
role = "controller"
[components.controller.parameters]
gain_p = 400.0
gain_d = 40.0
setpoint_3 = 3.0
{CTRL_NAMES}
[initialization]
reference = "none"
[initialization.perturbation]
"q[2]" = 0.02
""")
    code = textwrap.dedent(f"""
        import sys
        from orchestrator.cli import main
        code = main(["run", {str(cfg)!r}, "--out", {str(tmp_path / 'o')!r}, "--no-gif"])
        leaked = [m for m in sys.modules if m.split(".")[0] in ("plant_fmu", "controller_fmu")]
        print("LEAKED", leaked)
        sys.exit(code or (3 if leaked else 0))
        """)
    proc = subprocess.run([PY, "-c", code], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr  # ran, and the host never imported the project
    r = read_csv(tmp_path / "o" / "results.csv")
    assert r["q[2]"][0] == 0.02 and r["q[3]"][0] == 3.0
    # PD pulls the stance knee from 0.02 towards 0; the hip stays near its setpoint 3.0
    assert abs(r["q[2]"][-1]) < 0.01 and abs(r["q[3]"][-1] - 3.0) < 0.02
    assert (tmp_path / "o" / "fig4_stick_figures.png").stat().st_size > 1000


# ----------------------------------------------------------------------------- plots, validate, build

@needs_gcc
def test_plot_command_from_csv(tmp_path, fmus):
    cfg = foreign_pair_config(tmp_path, fmus, plant_params='"angle_2_init" = 0.2')
    assert run_cli("run", cfg, "--out", tmp_path / "o", "--no-plots", "-q").returncode == 0
    csv = tmp_path / "o" / "results.csv"
    shutil.copy(csv, tmp_path / "alone.csv")  # without summary.json: lengths measured from x, y
    for src, out in ((csv, tmp_path / "p1"), (tmp_path / "alone.csv", tmp_path / "p2")):
        proc = run_cli("plot", src, "--out", out)
        assert proc.returncode == 0, proc.stderr
        png = (out / "fig4_stick_figures.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 1000
        from PIL import Image
        with Image.open(out / "step.gif") as im:
            assert im.n_frames > 10
        assert "e[1]" in proc.stderr  # Fig. 3 skipped: the foreign PD has no e[1..4], and says so
    assert run_cli("plot", tmp_path / "missing.csv").returncode == 2


def test_chain_points_convention():
    from orchestrator.plots import chain_points
    x, y = chain_points([0.0, math.pi / 2], [1.0, 2.0])  # up, then a left turn: points to -x
    np.testing.assert_allclose(x, [0, 0, -2], atol=1e-15)
    np.testing.assert_allclose(y, [0, 1, 1], atol=1e-15)


@needs_gcc
def test_validate_command(tmp_path, fmus):
    cfg = foreign_pair_config(tmp_path, fmus)
    proc = run_cli("validate", cfg, "--fmu", fmus["standin4"])
    assert proc.returncode == 0, proc.stderr
    assert "plant:" in proc.stdout and "valid" in proc.stdout and "plant -> controller" in proc.stdout


def test_build_command(tmp_path):
    from orchestrator.builtin import builder_available
    if not builder_available("plant"):
        pytest.skip("plant_fmu/build.py not available")
    proc = run_cli("build", "--links", "3", "--only", "plant", "--out", tmp_path / "fmus")
    assert proc.returncode == 0, proc.stderr
    from fmpy import read_model_description
    md = read_model_description(str(tmp_path / "fmus" / "plant_3links.fmu"))
    assert {"q[3]", "tau[3]", "y[3]"} <= {v.name for v in md.modelVariables}
    assert run_cli("build", "--links", "1", "--out", tmp_path / "x").returncode == 2


# ----------------------------------------------------------------------------- SSP export / import, libcosim

LIBCOSIM_RUN = textwrap.dedent("""
    import json, sys
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimLogging import log_output_level, CosimLogLevel
    log_output_level(CosimLogLevel.ERROR)
    ssp, K, names = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3])
    ex = CosimExecution.from_ssp_file(ssp)
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    idx = {s.name.decode(): s.index for s in ex.slave_infos()}
    vr = {v.name.decode(): v.reference for v in ex.slave_variables(idx["plant"])}
    rows = []
    for k in range(K):
        ex.step(1)
        rows.append(obs.last_real_values(idx["plant"], [vr[n] for n in names]))
    json.dump(rows, sys.stdout)
""")


@needs_gcc
def test_export_ssp_runs_in_libcosim_like_our_jacobi_mode(tmp_path, fmus):
    """libcosim's fixed-step algorithm on the exported .ssp equals our Jacobi run (and `run x.ssp` our run)."""
    try:
        import libcosimpy  # noqa: F401
    except ImportError:
        pytest.skip("libcosimpy not installed")
    cfg = write_config(tmp_path / "sys.toml", f"""
[simulation]
stop_time = 0.25
step_size = 1e-3
ordering = "jacobi"
[components.controller]
fmu = "{fmus['standin4']}"
role = "controller"
[components.controller.parameters]
kp = 150.0
[components.plant]
fmu = "{fmus['plant4']}"
role = "plant"
{PLANT_NAMES}
[initialization.perturbation]
"q[2]" = 0.02
"q[3]" = -0.01
""")
    ssp = tmp_path / "sys.ssp"
    proc = run_cli("export-ssp", cfg, "--output", ssp)
    assert proc.returncode == 0, proc.stderr
    from fmpy.ssp.ssd import read_ssd
    assert {e.name for e in read_ssd(str(ssp), validate=True).system.elements} == {"plant", "controller"}
    for src, out in ((cfg, "o_toml"), (ssp, "o_ssp")):
        proc = run_cli("run", src, "--out", tmp_path / out, "--no-plots", "-q")
        assert proc.returncode == 0, proc.stderr
    ours = (tmp_path / "o_toml" / "results.csv").read_bytes()
    assert ours == (tmp_path / "o_ssp" / "results.csv").read_bytes()
    names = [f"angle_{i}" for i in range(1, 5)]
    proc = subprocess.run([PY, "-c", LIBCOSIM_RUN, str(ssp), "250", json.dumps(names)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    cosim = np.array(json.loads(proc.stdout))
    r = read_csv(tmp_path / "o_toml" / "results.csv")
    q = np.array([r[f"q[{i}]"] for i in range(1, 5)]).T
    assert q[0, 1] == -0.1 + 0.02  # the initialization sequence's start, exported as a parameter value
    np.testing.assert_allclose(q[1:], cosim, rtol=0, atol=1e-12)
    # and libcosim is not Gauss-Seidel: the orderings differ by far more than that
    proc = run_cli("run", cfg, "--out", tmp_path / "o_gs", "--no-plots", "-q", "--ordering", "gauss-seidel")
    g = read_csv(tmp_path / "o_gs" / "results.csv")
    assert np.max(np.abs(np.array([g[f"q[{i}]"] for i in range(1, 5)]).T[1:] - cosim)) > 1e-6


def test_export_ssp_rejects_bad_destination(tmp_path, capsys):
    _expect_error(capsys, ["export-ssp", "--output", tmp_path / "x.zip"], "must end in .ssp")


@needs_gcc
def test_set_overrides_and_progress_callback(tmp_path, fmus):
    """``--set`` reaches the FMU (the loop follows the recursion with the new gain); the API reports progress."""
    cfg = foreign_pair_config(tmp_path, fmus, plant_params='"angle_2_init" = 0.2')
    proc = run_cli("run", cfg, "--out", tmp_path / "o", "--no-plots", "-q", "--set", "controller.gain_p=50",
                   "--set", "controller.gain_d=2.5")
    assert proc.returncode == 0, proc.stderr
    r = read_csv(tmp_path / "o" / "results.csv")
    np.testing.assert_allclose(r["q[2]"], pd_recursion(0.2, 0.0, 50.0, 2.5, 0.0, 1e-3, 200, False), atol=1e-12)
    code = textwrap.dedent(f"""
        import json, sys
        from orchestrator import simulate
        calls = []
        r = simulate({str(cfg)!r}, stop_time=0.12, progress=lambda k, K: calls.append((k, K)))
        json.dump({{"calls": calls, "n": len(r.time), "status": r.status}}, sys.stdout)
        """)
    proc = subprocess.run([PY, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["status"] == 0 and out["n"] == 121
    assert out["calls"][-1] == [120, 120] and out["calls"][0] == [0, 120]
    assert cli_main(["run", str(cfg), "--set", "nodot=1"]) == 2
    assert cli_main(["run", str(cfg), "--set", "ghost.x=1", "--out", str(tmp_path / "never")]) == 2


def test_validate_rejects_a_bad_fmu_file(tmp_path, capsys):
    bad = tmp_path / "x.fmu"
    bad.write_text("nope")
    code = cli_main(["validate", "--fmu", str(bad), str(tmp_path / "missing.toml")])
    err = capsys.readouterr().err
    assert code == 2 and "not an FMU" in err and "does not exist" in err


@needs_gcc
def test_rerun_into_the_same_folder_removes_stale_pictures(tmp_path, fmus):
    cfg = foreign_pair_config(tmp_path, fmus)
    assert run_cli("run", cfg, "--out", tmp_path / "o", "-q", "--no-gif").returncode == 0
    assert (tmp_path / "o" / "fig4_stick_figures.png").is_file()
    (tmp_path / "o" / "notes.txt").write_text("mine")
    for name in ("fig3_errors_per_step.png", "fig_post_impact_error.png", "fig_limit_cycle.png"):
        (tmp_path / "o" / name).write_bytes(b"a walk's picture")    # `walk --out o` then `run --out o` (issue 25)
    assert run_cli("run", cfg, "--out", tmp_path / "o", "-q", "--no-plots").returncode == 0
    assert not (tmp_path / "o" / "fig4_stick_figures.png").exists()
    assert (tmp_path / "o" / "notes.txt").read_text() == "mine"  # only our own file names are touched
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["notes.txt", "results.csv", "summary.json",
                                                                  "timing.json"]
    # plot clears the pictures it owns and no other file
    (tmp_path / "o" / "step.gif").write_bytes(b"an old animation")
    p = run_cli("plot", tmp_path / "o" / "results.csv", "--no-gif")
    assert p.returncode == 0, p.stderr
    assert not (tmp_path / "o" / "step.gif").exists() and (tmp_path / "o" / "fig4_stick_figures.png").is_file()
    assert (tmp_path / "o" / "notes.txt").read_text() == "mine" and (tmp_path / "o" / "summary.json").is_file()


@needs_gcc
def test_record_every_and_record_list(tmp_path, fmus):
    cfg = foreign_pair_config(tmp_path, fmus, sim="stop_time = 0.105\nrecord_every = 10",
                              plant_params='"angle_2_init" = 0.2',
                              extra='[record]\nvariables = ["plant.angle_{1..2}", "controller.u_2"]\n')
    text = cfg.read_text().replace('variables = ["plant.angle_{1..2}", "controller.u_2"]',
                                   'variables = ["plant.angle_1", "plant.angle_2", "controller.u_2"]')
    cfg.write_text(text)
    proc = run_cli("run", cfg, "--out", tmp_path / "o", "--no-plots", "-q")
    assert proc.returncode == 0, proc.stderr
    r = read_csv(tmp_path / "o" / "results.csv")
    assert r.dtype.names == ("time", "q[1]", "q[2]", "tau[2]")
    # every 10th point, plus the last one (K = 105)
    np.testing.assert_array_equal(r["time"], np.array(list(range(0, 105, 10)) + [105]) * 1e-3)
    full = pd_recursion(0.2, 0.0, 100.0, 20.0, 0.0, 1e-3, 105, False)
    np.testing.assert_allclose(r["q[2]"], full[list(range(0, 105, 10)) + [105]], atol=1e-12)


def test_initialization_failure_is_reported_with_the_fmu_message(tmp_path, fmus):
    """The project's plant refuses m[1] < 0 at initialization: exit 1, the FMU's message, no results.csv."""
    from orchestrator.builtin import builder_available
    if not builder_available("plant"):
        pytest.skip("plant_fmu/build.py not available")
    cfg = write_config(tmp_path / "s.toml", f"""
[components.plant]
builtin = "plant"
links = 4
[components.controller]
fmu = "{fmus['pd4']}"
role = "controller"
{CTRL_NAMES}
[initialization]
reference = "none"
""")
    proc = run_cli("run", cfg, "--out", tmp_path / "o", "--set", "plant.m[1]=-1")
    assert proc.returncode == 1
    assert "initialization failed" in proc.stderr and "m[1]" in proc.stderr
    assert not (tmp_path / "o" / "results.csv").exists()
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["status"] == -1 and "m[1]" in summary["message"]


@needs_gcc
def test_fmi3_plant_runs_like_its_fmi2_twin(tmp_path, fmus):
    """The same C plant as an FMI 3.0 FMU (through fmpy's FMU3Slave), with the FMI 2.0 controller."""
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmus["plant4_fmi3"])) == []
    results = []
    for key in ("plant4", "plant4_fmi3"):
        cfg = write_config(tmp_path / f"{key}.toml", f"""
[simulation]
stop_time = 0.1
[components.controller]
fmu = "{fmus['standin4']}"
role = "controller"
[components.plant]
fmu = "{fmus[key]}"
role = "plant"
{PLANT_NAMES}
[initialization.perturbation]
"q[2]" = 0.01
""")
        proc = run_cli("run", cfg, "--out", tmp_path / key, "--no-plots", "-q")
        assert proc.returncode == 0, proc.stderr
        results.append((tmp_path / key / "results.csv").read_bytes())
    assert results[0] == results[1]
    r = read_csv(tmp_path / "plant4_fmi3" / "results.csv")
    np.testing.assert_allclose(r["q[2]"], pd_recursion(-0.09, 0.0, 100.0, 20.0, -0.1, 1e-3, 100, False), atol=1e-12)


@needs_gcc
def test_record_patterns(tmp_path, fmus, capsys):
    """``*`` and ``?`` are wildcards (on the FMU's or the canonical name); brackets are literal; ranges expand."""
    cfg = foreign_pair_config(tmp_path, fmus, extra='[record]\nvariables = ["plant.q[*]", "plant.tip_y_{2..3}", '
                                                    '"controller.u_?"]\n')
    proc = run_cli("run", cfg, "--out", tmp_path / "o", "--no-plots", "-q", "--stop", "0.01")
    assert proc.returncode == 0, proc.stderr
    names = read_csv(tmp_path / "o" / "results.csv").dtype.names
    assert names == ("time", "q[1]", "q[2]", "q[3]", "q[4]", "y[2]", "y[3]", "tau[2]", "tau[3]", "tau[4]")
    cfg = foreign_pair_config(tmp_path, fmus, extra='[record]\nvariables = ["plant.nothing*"]\n')
    _expect_error(capsys, ["validate", cfg], "plant.nothing* matches no variable")
