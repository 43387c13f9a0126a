"""Unit checks of orchestrator pieces: the builtin FMU cache key, the run summary."""
import pytest
import shutil

from orchestrator import builtin


def test_controller_key_follows_the_bundled_mechanics(tmp_path, monkeypatch):
    for kind, pkg in builtin.PACKAGES.items():
        shutil.copytree(builtin._package_dir(kind), tmp_path / pkg,
                        ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(builtin, "_package_dir", lambda kind: tmp_path / builtin.PACKAGES[kind])
    before = {k: builtin.source_hash(k) for k in ("plant", "controller")}
    (tmp_path / "plant_fmu" / "mechanics.py").write_text(
        (tmp_path / "plant_fmu" / "mechanics.py").read_text() + "\n# changed\n")
    after = {k: builtin.source_hash(k) for k in ("plant", "controller")}
    assert after["plant"] != before["plant"]
    assert after["controller"] != before["controller"]  # the controller FMU bundles plant_fmu too
    (tmp_path / "controller_fmu" / "ga.py").write_text(
        (tmp_path / "controller_fmu" / "ga.py").read_text() + "\n# changed\n")
    assert builtin.source_hash("plant") == after["plant"]
    assert builtin.source_hash("controller") != after["controller"]


def test_summary_v_ratio_only_off_the_reference():
    """V(end)/V(0) is reported when the run starts off the reference, n/a when V(0) is rounding."""
    import numpy as np

    from orchestrator.results import SimulationResult, format_summary, summarize

    t = np.linspace(0.0, 0.5, 6)
    off = SimulationResult(time=t, values={"V": np.array([1e-2, 5e-3, 1e-3, 5e-4, 2e-4, 4e-5])})
    s = summarize(off)
    assert s["V0"] == 1e-2 and s["V_ratio"] == 4e-3
    on = SimulationResult(time=t, values={"V": np.array([1e-25, 1e-9, 1e-8, 1e-7, 1e-7, 1e-6])})
    s = summarize(on)
    assert s["V_ratio"] is None and s["V0"] == 1e-25
    assert "n/a (the run starts on the reference)" in format_summary(s)


def test_summary_counts_the_runs_own_swing_foot_under_the_ground():
    """Issue 25, item 4: the run's y[N] over the whole run, t0 included, not only the reference's on (0.05T, 0.95T)."""
    import numpy as np

    from orchestrator.results import SimulationResult, format_summary, run_foot_warning, summarize

    t = np.arange(0.0, 0.101, 0.01)                      # 11 points, h = 10 ms
    y = np.full(len(t), 0.2)
    y[[0, 1]] = [-3e-3, -1e-3]                           # under the ground at t0 (a start perturbation)
    y[7] = -0.0087                                       # and once more later
    s = summarize(SimulationResult(time=t, values={"q[1]": 0 * t, "q[2]": 0 * t, "y[2]": y}))
    assert s["min_foot_height_run"] == -0.0087 and s["foot_below_ground_from"] == 0.0
    assert s["foot_below_ground_time"] == pytest.approx(0.03)
    assert "30 ms in all from t = 0 s, lowest -8.7 mm" in format_summary(s)
    assert "the run's swing foot y[2] goes below the ground" in run_foot_warning(
        SimulationResult(time=t, values={"q[1]": 0 * t, "q[2]": 0 * t, "y[2]": y}))
    clear = summarize(SimulationResult(time=t, values={"q[1]": 0 * t, "q[2]": 0 * t, "y[2]": 0 * t + 0.1}))
    assert clear["foot_below_ground_time"] == 0.0 and clear["foot_below_ground_from"] is None
    assert "never (lowest +100.0 mm)" in format_summary(clear)
    assert run_foot_warning(SimulationResult(time=t, values={"q[1]": 0 * t, "q[2]": 0 * t, "y[2]": 0 * t})) is None


def test_summary_of_a_phase_indexed_walk_says_what_is_not_tracked():
    """Issue 25, item 1: laws 2 and 3 track the path error e[3] and the constraints, not e[2] or V; the summary
    table says so instead of printing e[2], e[4] and V(end)/V(0) as if they were tracking errors."""
    import numpy as np

    from orchestrator.results import SimulationResult, format_summary, summarize

    t = np.linspace(0.0, 1.0, 11)
    values = {"e[1]": 0 * t, "e[2]": 0 * t + 4.0, "e[3]": 0 * t, "e[4]": 0 * t + 80.0, "V": 1 + t,
              "stance_x": np.where(t > 0.5, 0.4, 0.0), "stance_y": 0 * t, "steps": (t > 0.5).astype(float)}
    s = summarize(SimulationResult(time=t, values=values))
    assert s["phase_indexed"] is True
    text = format_summary(s)
    assert "final e[2] (not tracked)" in text and "final e[3] (the path error)" in text
    assert "V(end) / V(0) (not tracked)" in text
    values["e[1]"] = 1e-3 * t                              # a law that tracks e1..e4
    text = format_summary(summarize(SimulationResult(time=t, values=values)))
    assert "not tracked" not in text and "final e[2]  " in text
