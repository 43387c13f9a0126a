"""The cache key of a builtin FMU covers every package bundled into it."""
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
