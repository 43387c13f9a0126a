"""The default scenario end to end through the command line.

``python -m orchestrator run`` with no configuration builds (and caches) the project's
4-link plant and controller FMUs in subprocesses and co-simulates the default scenario
(T = 0.5 s, h = 1 ms, Gauss-Seidel, perturbation dq1 = +0.005, dq_hip = -0.005, knees +0.005).
Limits from the controller issue (sample-and-hold at h = 1 ms): V(T) <= 1e-2 V(0) and
|q - q_ref| <= 0.03 rad for every joint at T. These are limits, not targets: the measured
numbers are printed.

Skipped until ``controller_fmu/build.py`` exists (the real controller FMU).
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from orchestrator.builtin import builder_available

pytestmark = pytest.mark.skipif(
    not (builder_available("plant") and builder_available("controller")),
    reason="the builtin controller FMU does not exist yet (controller_fmu/build.py missing)")


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("default") / "results"
    proc = subprocess.run([sys.executable, "-m", "orchestrator", "run", "--out", str(out)],
                          capture_output=True, text=True, timeout=1800)
    return proc, out


def test_default_scenario_runs_and_writes_every_file(default_run):
    proc, out = default_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for name in ("results.csv", "summary.json", "fig3_errors.png", "fig4_stick_figures.png", "step.gif"):
        assert (out / name).stat().st_size > 1000, name
    assert "max |q - q_ref|" in proc.stdout and "real-time factor" in proc.stdout


def test_default_scenario_tracking_numbers(default_run):
    proc, out = default_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    from fmpy.util import read_csv
    r = read_csv(str(out / "results.csv"))
    assert r["time"][-1] == pytest.approx(0.5, abs=1e-12) and len(r) == 501
    v_ratio = r["V"][-1] / r["V"][0]
    q_err = np.array([r[f"q[{i}]"][-1] - r[f"q_ref[{i}]"][-1] for i in range(1, 5)])
    print(f"default scenario: V(T)/V(0) = {v_ratio:.3e}, q - q_ref at T = {q_err}")
    # the default law (sampled-data LQR): issue 10's 5 mrad at T (the paper's law: 0.021 rad)
    assert np.max(np.abs(q_err)) <= 5e-3
    assert max(np.max(np.abs(r[f"tau[{i}]"])) for i in range(2, 5)) <= 100.0
    # the plant started from the controller's reference plus the default perturbation
    pert = [0.005, 0.005, -0.005, 0.005]
    for i in range(4):
        assert r[f"q[{i + 1}]"][0] == pytest.approx(r[f"q_ref[{i + 1}]"][0] + pert[i], abs=1e-15)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["summary"]["V_ratio"] == pytest.approx(v_ratio)
    assert summary["summary"]["max_abs_q_err_final"] == pytest.approx(np.max(np.abs(q_err)))
    window = (r["time"] > 0.025) & (r["time"] < 0.475)
    assert summary["summary"]["min_foot_height"] == pytest.approx(np.min(r["y[4]"][window]))
    assert summary["summary"]["final_e"] == pytest.approx([r[f"e[{j}]"][-1] for j in range(1, 5)])
    # the plant's link lengths, read from the FMU for the reference stick figures
    assert summary["info"]["parameters"]["link_lengths"] == [0.5, 0.5, 0.5, 0.5]


def test_default_run_counts_its_own_swing_foot_under_the_ground_from_t0(default_run):
    """Issue 25, item 4: the start perturbation puts the default walker's swing foot 3.5 mm under the ground at
    t = 0 for 5 ms (5 points of 1 ms); the summary and a warning say so, the run completes (exit 0)."""
    proc, out = default_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    from fmpy.util import read_csv
    r = read_csv(str(out / "results.csv"))
    s = json.loads((out / "summary.json").read_text())["summary"]
    below = r["y[4]"] < -1e-6
    assert below[0] and s["foot_below_ground_from"] == 0.0
    assert s["foot_below_ground_time"] == pytest.approx(1e-3 * below.sum(), abs=1e-12)
    assert s["min_foot_height_run"] == pytest.approx(np.min(r["y[4]"])) and s["min_foot_height_run"] < -3e-3
    assert "swing foot below the ground (whole run)" in proc.stdout
    assert proc.stderr.count("warning: the run's swing foot y[4] goes below the ground") == 1
    print(f"default run: swing foot {s['min_foot_height_run'] * 1e3:+.2f} mm, below for "
          f"{s['foot_below_ground_time'] * 1e3:.3g} ms from t = 0")


def test_example_swaps_the_plant_for_an_fmu_given_by_path(default_run, tmp_path):
    """examples/plant_fmu_by_path.toml (issue 25, item 7) as its comment says: `ga-walker build --links 4 --only
    plant` into fmus/ beside examples/, then `run` it; the same results.csv as `ga-walker run`, byte for byte."""
    import shutil
    from pathlib import Path
    proc, out = default_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    root = Path(__file__).resolve().parents[1]
    (tmp_path / "examples").mkdir()
    shutil.copy(root / "examples" / "plant_fmu_by_path.toml", tmp_path / "examples")
    cli = [sys.executable, "-m", "orchestrator"]
    b = subprocess.run(cli + ["build", "--links", "4", "--only", "plant"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=1800)
    assert b.returncode == 0 and (tmp_path / "fmus" / "plant_4links.fmu").is_file(), b.stderr
    r = subprocess.run(cli + ["run", "examples/plant_fmu_by_path.toml", "--out", "o", "--no-plots"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["info"]["parameters"]["link_lengths"] == [0.5, 0.5, 0.5, 0.5]
    assert (tmp_path / "o" / "results.csv").read_bytes() == (out / "results.csv").read_bytes()


def test_validate_default_system():
    proc = subprocess.run([sys.executable, "-m", "orchestrator", "validate"], capture_output=True, text=True,
                          timeout=1800)
    assert proc.returncode == 0, proc.stderr
    assert "evaluation order plant -> controller" in proc.stdout and proc.stdout.count(": valid") == 2


def test_run_builtin_system_for_other_n(tmp_path):
    """``run --links 3``: the project's 3-link controller and plant, built, cached and co-simulated."""
    proc = subprocess.run([sys.executable, "-m", "orchestrator", "run", "--links", "3", "--stop", "0.05",
                           "--out", str(tmp_path / "o"), "--no-gif"], capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr
    from fmpy.util import read_csv
    r = read_csv(str(tmp_path / "o" / "results.csv"))
    assert "q[3]" in r.dtype.names and "q[4]" not in r.dtype.names and len(r) == 51
    assert (tmp_path / "o" / "fig4_stick_figures.png").stat().st_size > 1000
