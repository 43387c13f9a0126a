"""``ga-walker run --links N`` runs the library's scenario for N with its perturbation and a chain
whose swing foot clears the ground, says which scenario ran, and warns when the reference's swing
foot goes below the ground (issue 15, item 1).

The table of :mod:`orchestrator.scenarios` is checked against :mod:`controller_fmu.scenarios` in
process (the library only: no FMU is loaded here); the runs go through the command line in a
subprocess, as users run them.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from orchestrator.builtin import builder_available
from orchestrator.scenarios import foot_warning, links_scenario, reference_foot_clearance

PY = sys.executable
needs_builders = pytest.mark.skipif(not (builder_available("plant") and builder_available("controller")),
                                    reason="the project's FMU builders are not installed")


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 7, 8, 9, 10])
def test_table_matches_the_library(n):
    """Name, GA joint and perturbation are the library's; the chain is the library's except for n = 3, 5."""
    from controller_fmu.scenarios import SCENARIO_LINKS, generic_scenario, scenario
    lib = scenario(n) if n in SCENARIO_LINKS else generic_scenario(n)
    ours = links_scenario(n)
    assert (ours.name, ours.ga_joint) == (lib.name, lib.ga_joint)
    expect = {"q[1]": lib.dq1, f"q[{lib.ga_joint}]": lib.dq_ga}
    expect.update({f"q[{j}]": lib.dq_constraints for j in lib.constraints if lib.dq_constraints})
    assert ours.perturbation == expect
    assert (ours.chain is None) == (n not in (3, 5))


@pytest.mark.parametrize("n", [3, 5])
def test_chains_of_3_and_5_lift_the_reference_foot_above_the_ground(n):
    """With the library's uniform rods the reference's swing foot is ~0.5 m under the ground; with the
    table's chain (the library's constraints and step) it clears the ground on (0.05T, 0.95T)."""
    from controller_fmu.scenarios import scenario
    lib = scenario(n)
    assert lib.controller().report().foot_clearance < -0.4
    ours = lib.with_(chain_parameters=dict(links_scenario(n).chain, g=9.81)).controller().report()
    assert ours.foot_clearance > 5e-3
    print(f"n = {n}: reference swing foot clearance {ours.foot_clearance * 1e3:.1f} mm")


def _run(*args, timeout=1800):
    return subprocess.run([PY, "-m", "orchestrator", "run", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@needs_builders
@pytest.mark.parametrize("n,lengths", [(3, [1.0, 0.5, 0.45]), (5, [0.5, 0.5, 0.5, 0.4, 0.1])])
def test_links_n_runs_the_scenario_with_the_foot_above_the_ground(tmp_path, n, lengths):
    out = tmp_path / "o"
    p = _run("--links", n, "--out", out, "--no-gif")
    assert p.returncode == 0, p.stderr[-3000:]
    assert f"scenario (--links {n}): {links_scenario(n).name}" in p.stdout
    assert "the reference's swing foot goes below the ground" not in p.stderr
    summary = json.loads((out / "summary.json").read_text())
    # the run's own foot (issue 25, item 4): under the ground only from the start perturbation at t = 0 (N = 5:
    # 3.6 mm for 5 ms), said once; above it on (0.05T, 0.95T)
    s = summary["summary"]
    if s["foot_below_ground_from"] is None:
        assert "the run's swing foot" not in p.stderr and s["foot_below_ground_time"] == 0.0
    else:
        assert s["foot_below_ground_from"] == 0.0 and s["foot_below_ground_time"] <= 0.01
        assert p.stderr.count(f"warning: the run's swing foot y[{n}] goes below the ground") == 1
    assert summary["info"]["parameters"]["link_lengths"] == pytest.approx(lengths, abs=1e-15)
    assert summary["summary"]["min_foot_height"] > 0.0           # the actual swing foot
    from fmpy.util import read_csv
    r = read_csv(str(out / "results.csv"))
    pert = links_scenario(n).perturbation
    for i in range(1, n + 1):                                    # started at the reference + the perturbation
        assert r[f"q[{i}]"][0] - r[f"q_ref[{i}]"][0] == pytest.approx(pert.get(f"q[{i}]", 0.0), abs=1e-15)
    assert summary["summary"]["max_abs_q_err_final"] < 5e-3      # and it tracks
    print(f"--links {n}: lowest swing foot {summary['summary']['min_foot_height']:+.4f} m, "
          f"max |q - q_ref| at T {summary['summary']['max_abs_q_err_final']:.2e} rad")


@needs_builders
def test_warning_when_the_reference_foot_goes_below_the_ground(tmp_path):
    """A 0.6 m swing shin on the 3-link (both FMUs): the reference's foot starts 0.13 m under the ground."""
    p = _run("--links", "3", "--set", "plant.l[3]=0.6", "--set", "controller.l[3]=0.6", "--stop", "0.1",
             "--out", tmp_path / "o", "--no-plots")
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stderr.count("warning: the reference's swing foot goes below the ground") == 1, p.stderr


class _Result:
    def __init__(self, t, q_ref, lengths):
        self.time = np.asarray(t)
        self.values = {f"q_ref[{i + 1}]": np.asarray(q) for i, q in enumerate(q_ref)}
        self.values.update({f"q[{i + 1}]": np.asarray(q) for i, q in enumerate(q_ref)})
        self.info = {"parameters": {"link_lengths": list(lengths)}}


def test_reference_foot_clearance_and_its_window():
    """A 2-link whose swing foot is lowest at t = 0.5 inside the window (0.05, 0.95) (-0.2 m) and lower
    still at t < 0.05, outside it (-0.62 m, the stance leg tilted by 1 rad): the window's minimum counts."""
    t = np.linspace(0.0, 1.0, 101)
    stance = np.where(t < 0.05, 1.0, 0.0)
    swing = np.pi - stance - 0.5 * np.abs(t - 0.5)      # absolute swing angle pi at t = 0.5: straight down
    r = _Result(t, [stance, swing], [1.0, 1.2])
    low, when = reference_foot_clearance(r)
    assert low == pytest.approx(-0.2, abs=1e-12) and when == pytest.approx(0.5)
    assert "-0.2000 m at t = 0.5 s" in foot_warning(r)
    assert foot_warning(_Result(t, [stance, swing], [1.0, 0.9])) is None        # 0.1 m above
    assert reference_foot_clearance(_Result(t, [stance], [1.0])) is None        # not a chain of two links
