"""ga-walker walk: run with a walking plant and a stop after K heel strikes (a guard with outcome "done")."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _walk(*args, timeout=900):
    return subprocess.run([sys.executable, "-m", "orchestrator", "walk", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_walk_stops_after_k_heel_strikes(tmp_path):
    """The passive compass gait walks; walk ends the run right after the third heel strike, exit 0."""
    out = tmp_path / "w"
    p = _walk(str(EXAMPLES / "passive_compass_gait.toml"), "--steps", "3", "--out", str(out), "--no-gif", "-q")
    assert p.returncode == 0, p.stderr
    d = json.loads((out / "summary.json").read_text())
    s = d["summary"]
    assert d["status"] == 0 and d["message"].startswith("3 heel strikes walked at t = ")
    assert s["steps"] == 3 and "steps_taken" not in s and "mean_speed" not in s   # one key each (issue 25)
    # three periods of the limit cycle (0.7345 s each), stopped at the first point after the third strike
    assert 3 * 0.7345 <= s["t_final"] < 3 * 0.7345 + 0.011
    assert s["speed"] == pytest.approx(0.73, abs=0.01)
    # the per-step figures: the limit cycle's period and step length (docs/walking.md), every step
    assert len(s["per_step"]) == 3
    for r in s["per_step"]:
        assert r["duration"] == pytest.approx(0.7345, abs=0.011) and r["length"] == pytest.approx(0.5359, abs=1e-3)
    assert s["step_length"] == pytest.approx(0.5359, abs=1e-3)
    assert s["cost_of_transport"] is None          # no controller: no joint torque recorded
    rows = (out / "results.csv").read_text().splitlines()
    assert rows[0].split(",").count('"steps"') == 1 and rows[-1].split(",")[0] == str(s["t_final"])


@pytest.mark.slow
def test_walk_reports_a_fall_with_exit_1_and_keeps_the_results(tmp_path):
    """The paper's step on the walking plant lands once and fails in its second step (docs/walking.md: its torques
    run away and the next heel strike would slip): exit 1, the results up to there written, steps = 1."""
    out = tmp_path / "d"
    p = _walk(str(EXAMPLES / "paper_step_walking.toml"), "--steps", "3", "--out", str(out), "--no-plots", "-q")
    assert p.returncode == 1
    assert "the walker fell" in p.stderr or "invalid impact" in p.stderr
    s = json.loads((out / "summary.json").read_text())["summary"]
    assert s["steps"] == 1 and s["peak_torque"] > 150


def test_walk_bad_input_exit_2(tmp_path):
    p = _walk("--steps", "0", "--out", str(tmp_path / "x"), "-q")
    assert p.returncode == 2 and "--steps must be an integer >= 1, got 0" in p.stderr
    cfg = tmp_path / "bad.toml"
    text = (EXAMPLES / "passive_compass_gait.toml").read_text()
    cfg.write_text(text + '\n[[guards]]\nvariable = "plant.steps"\nmax = 2\noutcome = "finish"\n')
    p = subprocess.run([sys.executable, "-m", "orchestrator", "run", str(cfg), "--out", str(tmp_path / "y"), "-q"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 2 and "guards[0].outcome = 'finish' must be one of 'stop', 'done'" in p.stderr
