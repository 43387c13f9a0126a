"""The small things a newcomer trips over (issue 15, item 6): ``bench_cosim.py --quick``, ``run --help``,
``validate --fmu``, ``export-ssp --out`` and the archive's file mode, README_fmi's FMU paths, and a refused
parameter's message shown once without pythonfmu's ``Fatal py exception`` noise.

Commands that load FMUs run in subprocesses (as users run them); ``--help`` runs in process.
"""
from __future__ import annotations

import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator.builtin import builder_available
from orchestrator.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
needs_builders = pytest.mark.skipif(not (builder_available("plant") and builder_available("controller")),
                                    reason="the project's FMU builders are not installed")


def cli(*args, timeout=1800):
    return subprocess.run([PY, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_bench_cosim_advertises_and_accepts_quick():
    p = subprocess.run([PY, str(ROOT / "benchmarks" / "bench_cosim.py"), "--help"], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0 and "--quick" in p.stdout, p.stdout + p.stderr


@pytest.mark.slow
def test_bench_cosim_quick_runs():
    """The smoke run the docstring advertises (1.5 min on a busy 2-core machine)."""
    p = subprocess.run([PY, str(ROOT / "benchmarks" / "bench_cosim.py"), "--quick"], capture_output=True,
                       text=True, timeout=1800)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "median of 1 repetitions" in p.stdout and "skipped (--quick)" in p.stdout
    assert "ratio 2/1 (stepping loop)" in p.stdout


def test_run_help_names_ssp_and_every_output(capsys):
    assert cli_main(["run", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert ".ssp" in text
    for name in ("results.csv", "summary.json", "timing.json", "fig3_errors.png", "fig3_ground_force.png",
                 "fig4_stick_figures.png", "step.gif"):
        assert name in text, name
    # the exit status says what 0 means for a foot under the ground (issue 25, item 4)
    assert "a one-step run also when its swing foot went under the ground" in text


@needs_builders
def test_validate_fmu_prints_a_result_for_that_file(tmp_path):
    assert cli("build", "--links", "2", "--only", "plant", "--out", tmp_path).returncode == 0
    good = tmp_path / "plant_2links.fmu"          # the name README_fmi's examples use (fmus/ by default)
    p = cli("validate", "--fmu", good)
    assert p.returncode == 0, p.stderr
    assert f"--fmu {good} (ga_walker_plant_2link, FMI 2.0 co-simulation): valid" in p.stdout


@needs_builders
@pytest.mark.parametrize("flag", ["--out", "--output", "-o"])
def test_export_ssp_takes_out_and_writes_a_normal_file_mode(tmp_path, flag):
    dest = tmp_path / "w.ssp"
    p = cli("export-ssp", flag, dest)
    assert p.returncode == 0, p.stderr
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(dest.stat().st_mode) == 0o666 & ~umask      # 0644 at the usual umask 022, not 0600


def test_readme_fmi_uses_the_paths_ga_walker_build_writes():
    """``ga-walker build --links N`` writes fmus/plant_<N>links.fmu and fmus/controller_<N>links.fmu
    (``--native``: fmus/plant_native_<N>links.fmu, fmus/controller_native_<N>links.fmu); README_fmi's and its pages' (docs/fmi_*.md) examples use those
    paths."""
    text = "".join(p.read_text(encoding="utf-8") for p in [ROOT / "README_fmi.md", *(ROOT / "docs").glob("fmi_*.md")])
    project_fmus = re.findall(r"[\w./-]*(?:plant|ctrl|controller)\w*\.fmu\b", text)
    built = [f for f in project_fmus if "/" in f and not f.startswith(("tests/", "other_tool"))]
    assert built, "no FMU path in README_fmi.md"
    for f in built:      # the names `ga-walker build` writes (test_validate_fmu_... builds one of them)
        assert re.fullmatch(r"fmus/(plant|plant_native|controller|controller_native)_\d+links\.fmu", f), f


@needs_builders
@pytest.mark.parametrize("quiet", [False, True])
def test_refused_parameter_message_once_and_clean(tmp_path, quiet):
    args = ["run", "--set", "plant.m[2]=0", "--out", tmp_path / "o", "--no-plots"] + (["-q"] if quiet else [])
    p = cli(*args)
    assert p.returncode == 1
    both = p.stdout + p.stderr
    assert both.count("m[2] = 0.0 kg (mass of link 2) must be > 0") == 1, both
    assert "Fatal py exception" not in both and "PyObject_CallMethod" not in both, both
    assert "fmi2ExitInitializationMode failed with status 4 (fatal) at t = 0 s" in p.stderr
    assert "(fmi2ExitInitializationMode at t" not in both


# ------------------------------------------------------------------------------ issue 25, items 3 and 8

@pytest.mark.parametrize("args, words", [
    (["run", "--links", "61"], "--links 61: the project's FMUs take N from 2 to 60 links"),
    (["run", "--links", "100"], "--links 100: the project's FMUs take N from 2 to 60 links"),
    (["walk", "--links", "100"], "--links 100: the project's FMUs take N from 2 to 60 links"),
    (["build", "--links", "61"], "--links 61: the project's FMUs take N from 2 to 60 links"),
    (["walk", "--links", "3"], "--links 3: walking needs a walker with two legs of equal length"),
    (["run", "--links", "1"], "--links must be >= 2, got 1"),
])
def test_links_out_of_range_is_refused_up_front(tmp_path, args, words):
    """Exit 2 with the reason, before anything is built or run (well under the seconds a build takes), nothing
    written, and no scenario line before the error."""
    import time
    t0 = time.monotonic()
    p = cli(*args, "--out", tmp_path / "o")
    assert p.returncode == 2 and words in p.stderr, p.stderr
    assert p.stdout == "" and not (tmp_path / "o").exists()
    assert time.monotonic() - t0 < 20


def test_a_configuration_with_too_many_links_is_refused(tmp_path):
    cfg = tmp_path / "big.toml"
    cfg.write_text('[components.plant]\nbuiltin = "plant"\nlinks = 80\n[initialization]\nreference = "none"\n')
    p = cli("run", cfg, "--out", tmp_path / "o")
    assert p.returncode == 2 and "links = 80: the project's FMUs take N from 2 to 60 links" in p.stderr, p.stderr
    assert not (tmp_path / "o").exists()


def test_bad_input_error_comes_alone_without_the_scenario_line(tmp_path):
    p = cli("run", "--links", "3", "--step", "0.0007", "--out", tmp_path / "o")
    assert p.returncode == 2 and p.stdout == "", p.stdout
    assert "ga-walker: error: --step 0.0007 does not divide the 0.5 s run" in p.stderr
    assert "simulation.step_size" not in p.stderr


def test_gait_help_names_ga_walker():
    p = cli("gait", "--help")
    assert p.returncode == 0 and p.stdout.startswith("usage: ga-walker gait"), p.stdout[:200]


def test_every_command_that_writes_has_a_default_out(capsys):
    from orchestrator.cli import _parser
    parser = _parser()
    assert parser.parse_args(["run"]).out == "results" and parser.parse_args(["walk"]).out == "results"
    assert parser.parse_args(["export-ssp"]).output == "system.ssp"
    assert parser.parse_args(["sweep", "s.toml"]).out == "sweep"
    assert cli_main(["walk", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "3 K T: K the --steps, T the controller's step duration" in text
