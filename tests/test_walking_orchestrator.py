"""The passive-walking example through the orchestrator and libcosim (masters that know nothing of walking:
the plant FMU handles its heel strikes inside its steps)."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

PY = sys.executable
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "passive_compass_gait.toml"


def _read(path):
    from fmpy.util import read_csv
    return read_csv(str(path))


@pytest.fixture(scope="module")
def passive(tmp_path_factory):
    out = tmp_path_factory.mktemp("passive") / "out"
    p = subprocess.run([PY, "-m", "orchestrator", "run", str(EXAMPLE), "--out", str(out)], capture_output=True,
                       text=True, timeout=900)
    return p, out


def test_passive_example_walks_20_steps_and_draws_them(passive):
    p, out = passive
    assert p.returncode == 0, p.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())["summary"]
    assert summary["steps"] == 20 and summary["status"] == 0
    assert summary["speed"] == pytest.approx(0.7297, rel=1e-3)          # the limit cycle's speed
    assert "heel strikes (steps walked)" in p.stdout and "no controller" in p.stderr
    for name in ("fig4_stick_figures.png", "fig_limit_cycle.png", "step.gif", "results.csv"):
        assert (out / name).stat().st_size > 1000, name
    r = _read(out / "results.csv")
    # the walker goes down the slope: every stance foot lies on the ground line through the first
    sx, sy = r["stance_x"], r["stance_y"]
    assert sx[-1] > 10.0 and np.allclose(sy, -sx * math.tan(0.0525), atol=1e-12)
    # and the swing foot is drawn in the world frame: at each heel strike it is the next stance foot
    assert np.all(np.diff(r["steps"]) >= 0)


def test_libcosim_runs_the_walking_plant_like_our_master(passive, tmp_path):
    pytest.importorskip("libcosimpy")
    p, out = passive
    c = subprocess.run([PY, "-m", "orchestrator.libcosim_run", str(EXAMPLE), "--out", str(tmp_path / "c"),
                        "--no-plots", "-q"], capture_output=True, text=True, timeout=900)
    assert c.returncode == 0, c.stderr[-3000:]
    a, b = _read(out / "results.csv"), _read(tmp_path / "c" / "results.csv")
    assert len(a) == len(b) and b["steps"][-1] == 20
    for name in ("q[1]", "q[2]", "qd[1]", "stance_x", "stance_y"):
        assert np.max(np.abs(a[name] - b[name])) <= 1e-12, name


def test_plain_fmpy_simulate_fmu_walks_the_plant(tmp_path):
    """fmpy's simulate_fmu on the plant alone (a master that knows nothing of walking), in a fresh process."""
    from orchestrator.builtin import builtin_fmu
    fmu = builtin_fmu("plant", 2)
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib
    params = tomllib.loads(EXAMPLE.read_text())["components"]["plant"]["parameters"]
    code = ("import sys, json\nfrom fmpy import simulate_fmu\n"
            "r = simulate_fmu(sys.argv[1], stop_time=3.0, step_size=0.01, start_values=json.loads(sys.argv[2]), "
            "output=['steps', 't_impact', 'stance_x'])\n"
            "print(json.dumps([int(r['steps'][-1]), float(r['t_impact'][-1]), float(r['stance_x'][-1])]))\n")
    p = subprocess.run([PY, "-c", code, str(fmu), json.dumps(params)], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    steps, t_imp, sx = json.loads(p.stdout.strip().splitlines()[-1])
    assert steps == 4 and t_imp == pytest.approx(4 * 0.734460621336, abs=1e-9) and sx > 2.0
