"""Designed gaits walked through the two FMUs (ga-walker walk in a child process, both FMUs in fmpy): the default
walk (the shipped 4-link gait) against its design.json and the issue's targets, the FMUs against the library's
loop, --links 2 and 6, odd N refused."""
from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from controller_fmu.gait_cli import gait_system
from controller_fmu.gait_design import GaitDesign
from controller_fmu.gait_library import gait_set_of, library_design
from controller_fmu.runtime import default_parameters
from controller_fmu.walk import walk
from plant_fmu.walking import Biped


def _walk(*args, timeout=1200):
    return subprocess.run([sys.executable, "-m", "orchestrator", "walk", *args], capture_output=True, text=True,
                          timeout=timeout)


def _summary(out):
    return json.loads((out / "summary.json").read_text())["summary"]


def _check_targets(s, d, n, steps):
    """The issue's targets for one designed walk (docs/gait_design.md, "Targets")."""
    assert s["steps"] == steps
    assert s["steady_speed"] == pytest.approx(d["speed"], rel=0.03)
    assert s["steady_step_period"] == pytest.approx(d["step_period"], rel=0.03)
    assert s["peak_torque"] <= 60.0
    assert s["max_friction_ratio"] <= 0.6 and s["min_grf_y"] > 0.0
    assert s["max_knee_behind"] == 0.0
    assert d["max_abs_eigenvalue"] <= 0.5
    if s["max_abs_eigenvalue"] is not None:
        assert s["max_abs_eigenvalue"] == pytest.approx(d["max_abs_eigenvalue"], abs=0.1)
    else:
        assert "too few" in s["max_abs_eigenvalue_reason"]
    if n >= 4:
        assert s["scuffs"] == 0
        assert min(r["min_clearance"] for r in s["per_step"]) >= 0.02


@pytest.mark.slow
def test_the_default_walk_is_the_shipped_gait_and_meets_its_targets(tmp_path):
    out = tmp_path / "w"
    p = _walk("--steps", "20", "--out", str(out), "--no-plots")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "designed gait (no CONFIG): the 4-link walker" in p.stdout
    # the 4-link walk is the robust walker (design-gait --robust): its main gait runs on flat ground
    _check_targets(_summary(out), library_design("links4_robust"), 4, 20)
    head = (out / "results.csv").read_text().splitlines()[0]
    assert '"q_plus[1]"' in head and '"qd_plus[4]"' in head


@pytest.mark.slow
def test_the_fmus_walk_the_designed_gait_as_the_library_loop_does(tmp_path):
    """Three heel strikes through the FMUs against controller_fmu.walk from the same start: equal to 1e-8 rad."""
    out = tmp_path / "w"
    p = _walk("--steps", "3", "--out", str(out), "--no-plots", "--quiet")
    assert p.returncode == 0, p.stdout + p.stderr
    rows = list(csv.DictReader(open(out / "results.csv")))
    q = np.array([[float(r[f"q[{i}]"]) for i in range(1, 5)] for r in rows])
    qd = np.array([[float(r[f"qd[{i}]"]) for i in range(1, 5)] for r in rows])
    d = GaitDesign.from_summary(library_design("links4_robust"))
    sysd = gait_system(d, members=[GaitDesign.from_summary(m) for m in gait_set_of("links4_robust")])
    params = default_parameters(4)
    params.update(sysd["controller"])
    pl = sysd["plant"]
    b = Biped([pl[f"m[{i}]"] for i in range(1, 5)], [pl[f"l[{i}]"] for i in range(1, 5)],
              [pl[f"lc[{i}]"] for i in range(1, 5)], [pl[f"J[{i}]"] for i in range(1, 5)], pl["g"], mu=pl["mu"])
    r = walk(params, 4, b, steps=3, h=1e-3, q0=q[0], qd0=qd[0], t_max=float(rows[-1]["time"]) + 1.0)
    assert r.status == 0 and r.q.shape == q.shape
    # 1e-8 rad: the two processes may design the law with different BLAS thread counts (a Dask worker runs one), whose
    # last bits differ in the path tables' high-order derivatives: 6e-6 N m in the first torque, which the
    # post-impact correction carries to 1.07e-9 rad over three strikes (measured; with equal thread counts: 0.0)
    assert np.max(np.abs(r.q - q)) < 1e-8 and np.max(np.abs(r.qd - qd)) < 1e-7


@pytest.mark.slow
@pytest.mark.parametrize("n", [2, 6])
def test_walk_links_n_walks_the_shipped_gait(tmp_path, n):
    out = tmp_path / f"w{n}"
    p = _walk("--links", str(n), "--steps", "20", "--out", str(out), "--no-plots", "--quiet")
    assert p.returncode == 0, p.stdout + p.stderr
    _check_targets(_summary(out), library_design(f"links{n}_default"), n, 20)


def test_walk_refuses_odd_links_before_anything_runs(tmp_path):
    p = _walk("--links", "5", "--out", str(tmp_path / "w"), "--quiet", timeout=120)
    assert p.returncode == 2
    assert "even number of links" in p.stderr and not (tmp_path / "w").exists()
    p = _walk("--speed", "-1", "--out", str(tmp_path / "w"), "--quiet", timeout=120)
    assert p.returncode == 2 and "--speed must be a finite number > 0" in p.stderr
