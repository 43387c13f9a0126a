"""The gait designer: requests it refuses (named), a design from scratch through the command line (its files, the
limits it meets, the cache), and a request it cannot meet (the binding limit named, how close it got)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from controller_fmu.gait import Gait, gait_profile, hybrid_invariance_error
from controller_fmu.gait_design import GaitDesignError, GaitRequest, speed_range
from plant_fmu.mechanics import default_parameters
from plant_fmu.walking import Biped


@pytest.mark.parametrize("kw, words", [
    ({"n": 3}, "even number of links"),
    ({"n": 4, "speed": 3.0}, "speed = 3.0 m/s is out of range"),
    ({"n": 4, "speed": float("nan")}, "speed = nan m/s is out of range"),
    ({"n": 4, "slope": 0.5}, "slope = 0.5 rad is out of range"),
    ({"n": 4, "mu": 0.0}, "mu = 0.0 is out of range"),
    ({"n": 4, "tau_max": -1.0}, "tau_max = -1.0 N m is out of range"),
    ({"n": 4, "clearance": 1.0}, "clearance = 1.0 m is out of range"),
    ({"n": 4, "plant": dict(default_parameters(4), m=[2.0, 4.0, 4.0, 3.0])}, "symmetric legs"),
    ({"n": 4, "plant": dict(default_parameters(6))}, "plant has 6 links"),
    ({"n": 4, "output": "q9"}, "output = 'q9'"),
])
def test_bad_requests_are_refused_naming_the_argument(kw, words):
    with pytest.raises(GaitDesignError) as info:
        GaitRequest(**kw)
    assert words in str(info.value)


def test_the_speed_range_is_walking():
    lo, hi = speed_range(1.0)
    assert lo == pytest.approx(0.313, abs=1e-3) and hi == pytest.approx(1.566, abs=1e-3)


def _cli(*args, env=None, timeout=600):
    return subprocess.run([sys.executable, "-m", "orchestrator", "design-gait", *args], capture_output=True,
                          text=True, timeout=timeout, env=env)


@pytest.mark.parametrize("args, words", [
    (["--links", "5"], "even number of links"),
    (["--speed", "9"], "out of range"),
    (["--set", "plant.mhip=2"], "did you mean 'plant.m_hip'"),
    (["--set", "plant.slope=0.1"], "use --slope"),
    (["--set", "m[2]=1"], "expected plant.VAR=VALUE"),
    (["--slopes=-0.05,x"], "--slopes '-0.05,x'"),
    (["--slopes", "0.3"], "in [-0.2, 0.2] rad"),
    (["--slopes", "0"], "not the gait's own --slope"),
    (["--slopes=-0.05,-0.05"], "distinct"),
    (["--slopes=-0.04,-0.03,-0.02,-0.01,0.01"], "at most 4 further gaits"),
    (["--with", "no-such-design.json"], "--with 'no-such-design.json'"),
    (["--near", "no-such-design.json"], "--near 'no-such-design.json'"),
    (["--path-curvature", "-1"], "path_curvature"),
])
def test_the_command_refuses_bad_input_with_exit_2(tmp_path, args, words):
    p = _cli(*args, "--out", str(tmp_path / "g"))
    assert p.returncode == 2, p.stdout + p.stderr
    assert words in p.stderr
    assert not (tmp_path / "g").exists()          # nothing written


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    """A compass gait (N = 2, the hip actuated) designed from scratch, with its own cache folder."""
    root = tmp_path_factory.mktemp("design")
    env = dict(os.environ, GA_WALKER_CACHE=str(root / "cache"))
    t = time.perf_counter()
    p = _cli("--links", "2", "--speed", "0.55", "--out", str(root / "g"), env=env)
    return root, env, p, time.perf_counter() - t


@pytest.mark.slow
def test_a_design_from_scratch_meets_its_limits(designed):
    root, env, p, wall = designed
    assert p.returncode == 0, p.stdout + p.stderr
    assert "start 1" in p.stderr                   # progress on stderr
    d = json.loads((root / "g" / "design.json").read_text())
    for key in ("speed", "step_period", "step_length", "cost_of_transport", "max_abs_eigenvalue", "margin",
                "min_clearance", "peak_torque", "max_friction_ratio", "hybrid_invariance_error"):
        assert key in d, key
    assert d["status"] == 0 and d["speed"] == pytest.approx(0.55, rel=1e-6)
    assert d["hybrid_invariance_error"]["angle"] < 1e-10 and d["hybrid_invariance_error"]["rate"] < 1e-8
    assert d["peak_torque"] <= 60.0 and d["max_friction_ratio"] <= 0.6 and d["margin"] >= 0.25
    assert 0.0 < d["max_abs_eigenvalue"] < 0.5 and d["design_time"] < 120.0
    # an independent evaluation of the designed gait agrees with the file
    g = Gait.from_dict(d["gait"])
    pl = d["request"]["plant"]
    pr = gait_profile(g, Biped(pl["m"], pl["l"], pl["lc"], pl["J"], pl["g"]), samples=201)
    assert pr.speed == pytest.approx(d["speed"], rel=1e-7) and pr.period == pytest.approx(d["step_period"], rel=1e-7)
    # gait.toml is a system configuration with the law and the gait
    cfg = tomllib.loads((root / "g" / "gait.toml").read_text())
    cp = cfg["components"]["controller"]["parameters"]
    assert cp["law"] == 3 and cp["gait_qga[8]"] == pytest.approx(g.elevated(7).qga[7], abs=1e-15)
    assert cfg["components"]["plant"]["parameters"]["walking"] is True


@pytest.mark.slow
def test_the_same_request_again_comes_from_the_cache(designed):
    root, env, p, wall = designed
    t = time.perf_counter()
    q = _cli("--links", "2", "--speed", "0.55", "--out", str(root / "g2"), env=env)
    assert q.returncode == 0, q.stderr
    assert time.perf_counter() - t < 10.0 and "from the cache" in q.stderr
    assert (root / "g2" / "design.json").read_text() == (root / "g" / "design.json").read_text()


@pytest.mark.slow
def test_a_request_out_of_reach_names_the_binding_limit(tmp_path):
    env = dict(os.environ, GA_WALKER_CACHE=str(tmp_path / "cache"))
    p = _cli("--links", "2", "--speed", "0.55", "--tau-max", "8", "--out", str(tmp_path / "g"), env=env)
    assert p.returncode == 1, p.stdout + p.stderr
    d = json.loads((tmp_path / "g" / "design.json").read_text())
    assert d["status"] in (1, 2)
    text = json.dumps(d["violations"])
    assert "torque" in text and "torque" in p.stdout          # the binding limit is named


def test_robust_writes_the_shipped_walker_and_its_gait_set(tmp_path):
    """--robust is the shipped walker's recipe: the main gait and its four slope gaits come from the shipped files (no
    design), gait.toml carries them as the controller's gait set, each also written as slope_S.json."""
    import tomllib
    from controller_fmu.gait_library import gait_set_of, library_design
    p = _cli("--robust", "--out", str(tmp_path / "r"))
    assert p.returncode == 0, p.stdout + p.stderr
    assert "the shipped gait 'links4_robust'" in p.stderr and "SLSQP" not in p.stderr
    cfg = tomllib.loads((tmp_path / "r" / "gait.toml").read_text())
    c = cfg["components"]["controller"]["parameters"]
    members = gait_set_of("links4_robust")
    assert c["gait_set"] == len(members) == 4 and c["gait_slope"] == 0.0
    for m, d in enumerate(members, 1):
        assert c[f"gait_set_slope[{m}]"] == d["request"]["slope"]
        assert c[f"gait_set_qga[{m},1]"] == pytest.approx(d["gait"]["qga"][0], abs=1e-12)
        written = json.loads((tmp_path / "r" / f"slope_{d['request']['slope']:+g}.json").read_text())
        assert written["gait"] == d["gait"]
    assert json.loads((tmp_path / "r" / "design.json").read_text())["gait"] == library_design("links4_robust")["gait"]
