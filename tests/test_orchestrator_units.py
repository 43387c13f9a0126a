"""Unit checks of orchestrator pieces: the builtin FMU cache key, the run summary."""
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
