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
