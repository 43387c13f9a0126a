"""The controller FMU's design cache (controller_fmu.design_cache), through `ga-walker run`.

Every run is a `ga-walker run` subprocess, so the FMUs are loaded as users load them. The runs use
a cache folder of their own (GA_WALKER_CACHE in a temporary folder, its fmus/ a link to the real
cache's, so the FMUs are not rebuilt): the designs/ folder the tests read and damage is theirs.
"""
import hashlib
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

STOP = "0.05"      # the design is the same for any stop time; a short run keeps the tests short


def _real_cache() -> Path:
    env = os.environ.get("GA_WALKER_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "ga-walker"


@pytest.fixture
def cache(tmp_path):
    root = tmp_path / "cache"
    root.mkdir()
    real = _real_cache() / "fmus"
    real.mkdir(parents=True, exist_ok=True)
    (root / "fmus").symlink_to(real, target_is_directory=True)
    return root


def run(cache: Path, out: Path, *args, design_cache=True):
    env = dict(os.environ, GA_WALKER_CACHE=str(cache))
    env.pop("GA_WALKER_DESIGN_CACHE", None)
    if not design_cache:
        env["GA_WALKER_DESIGN_CACHE"] = "0"
    proc = subprocess.run([sys.executable, "-m", "orchestrator", "run", "--quiet", "--no-plots", "--stop", STOP,
                           "--out", str(out), *args], capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr
    return (out / "results.csv").read_bytes(), proc.stderr


def designs(cache: Path) -> list:
    folder = cache / "designs"
    return sorted(folder.glob("*.pkl")) if folder.is_dir() else []


@pytest.mark.slow
def test_hit_and_miss_are_bit_identical(cache, tmp_path):
    # the defaults: the design shipped in the FMU's resources, against a design made at initialization
    shipped, err = run(cache, tmp_path / "a")
    assert "design cache" not in err
    assert designs(cache) == []                      # a hit in the resources writes nothing
    designed, _ = run(cache, tmp_path / "b", design_cache=False)
    assert shipped == designed
    # other parameters: a miss designs and stores, the next run reads the file
    miss, _ = run(cache, tmp_path / "c", "--set", "controller.theta=21")
    [stored] = designs(cache)
    before = stored.stat().st_mtime_ns
    hit, err = run(cache, tmp_path / "d", "--set", "controller.theta=21")
    assert hit == miss and "design cache" not in err
    assert stored.stat().st_mtime_ns == before       # read, not rewritten
    assert hit != shipped                            # theta matters: the comparison can fail


@pytest.mark.slow
def test_a_changed_parameter_misses(cache, tmp_path):
    run(cache, tmp_path / "a", "--set", "controller.theta=21")
    assert len(designs(cache)) == 1
    run(cache, tmp_path / "b", "--set", "controller.theta=21", "--set", "controller.kd=41")
    assert len(designs(cache)) == 2
    run(cache, tmp_path / "c", "--set", "controller.law=0", "--set", "controller.theta=21")
    assert len(designs(cache)) == 3
    # `ga-walker cache` lists them (and `cache clear` would remove them: they are below the one cache folder)
    shown = subprocess.run([sys.executable, "-m", "orchestrator", "cache"], capture_output=True, text=True,
                           env=dict(os.environ, GA_WALKER_CACHE=str(cache)), timeout=900)
    assert shown.returncode == 0 and "designs/: the controller FMU's designs" in shown.stdout
    assert "3 entries" in shown.stdout.split("designs/:")[1].splitlines()[0]


def _damage_and_rerun(cache, tmp_path, damage):
    good, _ = run(cache, tmp_path / "a", "--set", "controller.theta=21")
    [path] = designs(cache)
    path.write_bytes(damage(path.read_bytes()))
    again, err = run(cache, tmp_path / "b", "--set", "controller.theta=21")
    assert "ignoring the corrupt controller design cache file" in err and str(path) in err, err
    assert again == good
    # the file was replaced by a good one: the next run reads it without a word
    third, err = run(cache, tmp_path / "c", "--set", "controller.theta=21")
    assert third == good and "design cache" not in err
    return err


@pytest.mark.slow
def test_a_corrupt_file_is_ignored_with_a_warning(cache, tmp_path):
    def flip(data: bytes) -> bytes:
        data = bytearray(data)
        data[len(data) // 2] ^= 0x40
        return bytes(data)
    _damage_and_rerun(cache, tmp_path, flip)


@pytest.mark.slow
def test_a_truncated_file_is_ignored_with_a_warning(cache, tmp_path):
    _damage_and_rerun(cache, tmp_path, lambda data: data[: len(data) // 3])


class _Evil:
    def __reduce__(self):
        return (os.system, ("touch PWNED",))


@pytest.mark.slow
def test_a_consistent_file_with_foreign_code_is_not_trusted(cache, tmp_path):
    """A file whose header matches its payload (size, SHA-256) but whose pickle calls a function:
    refused by the unpickler, never run."""
    def forge(data: bytes) -> bytes:
        magic_end = data.index(b"\n") + 1
        header = json.loads(data[magic_end:data.index(b"\n", magic_end)])
        payload = pickle.dumps(_Evil())
        header.update(size=len(payload), sha256=hashlib.sha256(payload).hexdigest())
        return data[:magic_end] + json.dumps(header).encode() + b"\n" + payload
    _damage_and_rerun(cache, tmp_path, forge)
    assert not (tmp_path / "PWNED").exists() and not Path("PWNED").exists()
