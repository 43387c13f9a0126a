"""The periodic-gait command line: ``python -m plant_fmu gait`` and ``ga-walker gait`` (its pass-through).

The three Newton solves (the compass preset through both CLIs and the steeper slope) run once, in parallel,
in a module fixture; everything else is an argument error or a fall that exits within a fraction of a second.
"""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

PY = sys.executable
#: the passive compass gait of Goswami, Thuilot, Espiau (1996): the `compass` preset
COMPASS = dict(m=[5.0, 5.0], l=[1.0, 1.0], lc=[0.5, 0.5], J=[0.0, 0.0], g=9.81, m_hip=10.0, slope=0.0525, mu=0.8)
FALLING_GUESS = "0.3,2.6,0.5,0"


def _cmd(package, *args):
    return [PY, "-m", package, "gait", *map(str, args)]


def run(package, *args, cwd=None, timeout=120):
    return subprocess.run(_cmd(package, *args), capture_output=True, text=True, cwd=cwd, timeout=timeout)


def _strict_json(path: Path):
    def no_constant(name):
        raise ValueError(f"non-standard JSON constant {name} in {path}")
    return json.loads(path.read_text(), parse_constant=no_constant)


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """The Newton solves, started together: {name: (CompletedProcess-like, folder)}."""
    jobs = {
        "plant": ("plant_fmu", ["--json", "gait.json"]),
        "orchestrator": ("orchestrator", ["--json", "gait.json"]),
        "slope": ("plant_fmu", ["--slope", "0.06"]),
    }
    procs = {}
    for name, (pkg, args) in jobs.items():
        folder = tmp_path_factory.mktemp(name)
        procs[name] = (subprocess.Popen(_cmd(pkg, *args), cwd=folder, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True), folder)
    out = {}
    for name, (p, folder) in procs.items():
        stdout, stderr = p.communicate(timeout=120)
        out[name] = (subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr), folder)
    return out


def _state(stdout: str):
    """The fixed point's (q, qd) from the table."""
    q = re.search(r"q\+ +post-impact \[rad\] +(.*)", stdout).group(1).split()
    qd = re.search(r"qd\+ +post-impact \[rad/s\] +(.*)", stdout).group(1).split()
    return [float(v) for v in q], [float(v) for v in qd]


# ------------------------------------------------------------------ the compass preset

def test_compass_preset_converges_to_a_stable_gait(solved):
    proc, folder = solved["plant"]
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    out = proc.stdout
    assert "converged                    yes" in out
    assert "stable (all |lambda| < 1" in out and "unstable" not in out
    period = float(re.search(r"step period \[s\] +(\S+)", out).group(1))
    assert 0.6 < period < 0.9
    for label in ("residual", "Newton iterations", "step length [m]", "speed [m/s]", "energy lost per impact [J]",
                  "eigenvalues of dP/dz", "|lambda|"):
        assert label in out
    assert "wrote gait.json" in out

    data = _strict_json(folder / "gait.json")
    assert data["converged"] is True and data["stable"] is True
    assert 0.6 < data["period"] < 0.9 and data["period"] == pytest.approx(period, rel=1e-5)
    assert data["residual"] <= 1e-10
    assert len(data["q"]) == len(data["qd"]) == 2
    q, qd = _state(out)
    assert q == pytest.approx(data["q"], abs=1e-9) and qd == pytest.approx(data["qd"], abs=1e-9)
    # near the guess of the preset (the published gait)
    assert data["q"] == pytest.approx([0.2185, 2.5996], abs=5e-3)
    assert data["qd"] == pytest.approx([-1.094, 0.7116], abs=1e-2)
    # 2 n = 4 eigenvalues as [re, im] with their magnitudes, sorted by magnitude; one ~0 (the impact's)
    assert len(data["eigenvalues"]) == len(data["eigenvalue_magnitudes"]) == 4
    mags = [math.hypot(re_, im) for re_, im in data["eigenvalues"]]
    assert mags == pytest.approx(data["eigenvalue_magnitudes"], abs=1e-15)
    assert mags == sorted(mags, reverse=True) and max(mags) < 0.7 and min(mags) < 1e-6
    # the parameters of the biped, and the energy balance of a step on the slope
    assert data["parameters"] == COMPASS and data["n"] == 2 and data["preset"] == "compass"
    M = sum(COMPASS["m"]) + COMPASS["m_hip"]
    assert data["energy_loss"] == pytest.approx(M * 9.81 * data["step_length"] * math.sin(0.0525), rel=1e-6)
    # written atomically: nothing but the file itself in the folder
    assert sorted(p.name for p in folder.iterdir()) == ["gait.json"]


def test_another_slope_gives_another_fixed_point(solved):
    base, _ = solved["plant"]
    proc, _ = solved["slope"]
    assert proc.returncode == 0, proc.stderr
    assert "slope = 0.06 rad" in proc.stdout and "converged                    yes" in proc.stdout
    q0, qd0 = _state(base.stdout)
    q1, qd1 = _state(proc.stdout)
    assert max(abs(a - b) for a, b in zip(q0 + qd0, q1 + qd1)) > 1e-2


def test_ga_walker_gait_passes_through(solved):
    plant, pf = solved["plant"]
    orch, of = solved["orchestrator"]
    assert orch.returncode == plant.returncode == 0
    assert orch.stdout == plant.stdout and orch.stderr == plant.stderr
    assert _strict_json(of / "gait.json") == _strict_json(pf / "gait.json")


# ------------------------------------------------------------------ bad arguments: exit 2, nothing written

@pytest.mark.parametrize("args, words", [
    (["--m-hip", "-1"], "m_hip = -1.0 must be finite and >= 0 kg"),
    (["--m", "5,6"], "walking needs symmetric legs: m[1] = 5.0 but m[2] = 6.0"),
    (["--lc", "0.5,0.4"], "walking needs symmetric legs: lc[1] = 0.5 but l[2] - lc[2] = 0.6"),
    (["--slope", "1"], "slope = 1.0 must be finite and in (-pi/4, pi/4)"),
    (["--m", "5,-5"], "m[2] = -5.0 kg"),
    (["--m", "5,x"], "expected comma-separated numbers, got '5,x'"),
    (["--m", "1,1,1,1"], "--m has 4, --l has 2 (the compass preset)"),
    (["--m", "1,1,1", "--l", "1,1,1", "--lc", "0.5,0.5,0.5", "--J", "0,0,0", "--guess", "0,0,0,0,0,0"],
     "even number of links"),
    (["--m", "1,1,1,1", "--l", "1,1,1,1", "--lc", "0.5,0.5,0.5,0.5", "--J", "0,0,0,0"],
     "--guess is required for n = 4 links"),
    (["--guess", "0.2,2.6,-1"], "--guess needs 2 n = 4 numbers"),
    (["--tol", "0"], "--tol must be a finite number > 0"),
    (["--preset", "kneed"], "invalid choice: 'kneed'"),
    (["--json", "no/such/folder/g.json"], "does not exist"),
])
def test_bad_arguments_exit_2_without_a_traceback(tmp_path, args, words):
    extra = [] if "--json" in args else ["--json", "out.json"]      # and no JSON file may appear
    proc = run("plant_fmu", *args, *extra, cwd=tmp_path)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert words in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert list(tmp_path.iterdir()) == []


def test_bad_arguments_through_ga_walker(tmp_path):
    proc = run("orchestrator", "--m", "5,6", cwd=tmp_path)
    assert proc.returncode == 2 and "walking needs symmetric legs" in proc.stderr
    assert "Traceback" not in proc.stderr


# ------------------------------------------------------------------ no gait: exit 1

@pytest.mark.parametrize("package", ["plant_fmu", "orchestrator"])
def test_a_guess_that_falls_exits_1(tmp_path, package):
    proc = run(package, "--guess", FALLING_GUESS, "--json", "g.json", cwd=tmp_path)
    assert proc.returncode == 1, (proc.stdout, proc.stderr)
    assert "error: no periodic gait found from the guess" in proc.stderr
    assert "the walker fell: the hip (chain joint 2) reached the ground" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert "converged                    NO" in proc.stdout and "stable (" not in proc.stdout
    data = _strict_json(tmp_path / "g.json")          # NaN / inf written as null: standard JSON
    assert data["converged"] is False and data["stable"] is False and data["period"] is None
    assert "FallError" in data["message"] and data["eigenvalues"] == []


def test_a_four_link_biped_runs(tmp_path):
    """n = 4 with all parameters and a guess: the passive knee walker folds at the swing knee."""
    proc = run("plant_fmu", "--m", "2,1.5,1.5,2", "--l", "0.5,0.5,0.5,0.5", "--lc", "0.25,0.2,0.3,0.25",
               "--J", "0.05,0.04,0.04,0.05", "--guess", "0.2,0,2.7,0,-1,0,0.7,0", cwd=tmp_path)
    assert proc.returncode == 1 and "4-link biped" in proc.stdout
    assert "the walker fell" in proc.stderr and "Traceback" not in proc.stderr


def test_unwritable_json_exits_1_and_leaves_no_temporary_file(tmp_path, monkeypatch, capsys):
    import os

    from plant_fmu.__main__ import main

    def refuse(src, dst):
        raise PermissionError(13, "Permission denied", str(dst))

    monkeypatch.setattr(os, "replace", refuse)
    assert main(["gait", "--guess", FALLING_GUESS, "--json", str(tmp_path / "g.json")]) == 1
    assert "cannot write" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ help

def test_help():
    proc = subprocess.run([PY, "-m", "orchestrator", "gait", "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    for opt in ("--preset", "--m-hip", "--slope", "--guess", "--json", "--tol", "Exit codes"):
        assert opt in proc.stdout
    top = subprocess.run([PY, "-m", "orchestrator", "--help"], capture_output=True, text=True, timeout=60)
    assert top.returncode == 0 and "gait" in top.stdout and "python -m plant_fmu gait" in top.stdout
    plant = subprocess.run([PY, "-m", "plant_fmu", "--help"], capture_output=True, text=True, timeout=60)
    assert plant.returncode == 0 and "build" in plant.stdout and "gait" in plant.stdout
    # the controller's command line is unchanged: build only
    ctrl = subprocess.run([PY, "-m", "controller_fmu", "gait"], capture_output=True, text=True, timeout=60)
    assert ctrl.returncode == 2 and "invalid choice: 'gait'" in ctrl.stderr
