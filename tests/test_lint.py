"""The packages are clean under the project's linter: ruff, configured in pyproject.toml ([tool.ruff])."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _ruff(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--output-format", "concise", *args],
                          cwd=cwd, capture_output=True, text=True, timeout=300)


def test_the_packages_are_clean_under_ruff():
    proc = _ruff()
    assert proc.returncode == 0, f"ruff finds problems in the packages:\n{proc.stdout}{proc.stderr}"
    assert "All checks passed" in proc.stdout


def test_the_configuration_finds_what_it_is_set_to_find(tmp_path):
    """The same configuration flags an unused import, an undefined name and a long line (so the clean run
    above checked something)."""
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\n\ndef f():\n    return undefined_name + " + "1 + " * 30 + "1\n")
    proc = _ruff("--config", str(ROOT / "pyproject.toml"), str(bad), cwd=tmp_path)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    for code in ("F401", "F821", "E501"):
        assert code in proc.stdout, (code, proc.stdout)
