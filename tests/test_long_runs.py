"""Long runs lose nothing (issue 16): streamed results, signals, the watchdog, a cache that heals,
an exact stop time.

Runs go through ``python -m orchestrator run`` in a subprocess, as users run them, and receive
real signals (``os.kill``); what they leave on disk is counted and parsed with fmpy's
``read_csv``. Two FMUs take part:

* the project's plant FMU alone, walking passively (``examples/passive_compass_gait.toml``), at a
  step short enough that the run lasts minutes: it is stopped long before its end;
* ``Sleeper``, a tiny pythonfmu FMU built here with the project's generic builder: its doStep
  sleeps ``step_sleep`` seconds, and from ``t >= hang_at`` it never returns (``time.sleep`` in a
  loop, which no signal ends): the hung FMU that only the watchdog can leave behind.

Waits poll the files (no fixed sleeps) with generous limits: the machine is shared and loaded.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
PASSIVE = ROOT / "examples" / "passive_compass_gait.toml"
#: generous wall-clock limit of anything a test waits for [s]
PATIENCE = 240.0

SLEEPER = '''
import time

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class Sleeper(Fmi2Slave):
    description = "test FMU: each doStep sleeps step_sleep s; from t >= hang_at (if >= 0) doStep never returns"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x = 0.0
        self.step_sleep = 0.0
        self.hang_at = -1.0
        self.register_variable(Real("x", causality=Fmi2Causality.output, variability=Fmi2Variability.continuous))
        for name in ("step_sleep", "hang_at"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))

    def do_step(self, current_time, step_size):
        if 0.0 <= self.hang_at <= current_time + 1e-12:
            while True:
                time.sleep(3600.0)
        if self.step_sleep > 0.0:
            time.sleep(self.step_sleep)
        self.x = current_time + step_size
        return True
'''


@pytest.fixture(scope="module")
def sleeper(tmp_path_factory):
    """The Sleeper FMU, built in a subprocess by plant_fmu.fmubuild (which validates it with fmpy)."""
    d = tmp_path_factory.mktemp("sleeper")
    (d / "sleeper_slave.py").write_text(SLEEPER)
    build = textwrap.dedent(f"""
        from plant_fmu.fmubuild import build_fmu
        meta = {{"x": ("s", "the time reached"), "step_sleep": ("s", "seconds each doStep sleeps"),
                 "hang_at": ("s", "doStep from this time on never returns (< 0: never)")}}
        build_fmu({str(d / "sleeper_slave.py")!r}, "Sleeper", {str(d / "sleeper.fmu")!r}, meta=meta,
                  output_dependencies={{"x": []}}, initial_unknown_dependencies={{"x": []}},
                  description="a doStep that sleeps or hangs (tests/test_long_runs.py)")
    """)
    proc = subprocess.run([PY, "-c", build], capture_output=True, text=True, timeout=300, cwd=d)
    assert proc.returncode == 0, proc.stderr
    fmu = d / "sleeper.fmu"
    check = subprocess.run([PY, "-c", f"from fmpy.validation import validate_fmu; print(validate_fmu({str(fmu)!r}))"],
                           capture_output=True, text=True, timeout=120, cwd=d)
    assert check.stdout.strip() == "[]", check.stdout + check.stderr
    return fmu


def sleeper_config(tmp_path, fmu, step_sleep=0.0, hang_at=-1.0, stop=1000.0, step=0.01) -> Path:
    path = tmp_path / "sleeper.toml"
    path.write_text(textwrap.dedent(f"""
        connections = []
        [simulation]
        stop_time = {stop!r}
        step_size = {step!r}
        [components.sleeper]
        fmu = "{fmu}"
        role = "other"
        [components.sleeper.parameters]
        step_sleep = {float(step_sleep)!r}
        hang_at = {float(hang_at)!r}
    """))
    return path


def start_run(tmp_path, *args, env=None) -> subprocess.Popen:
    """``python -m orchestrator run ARGS`` in the background (TMPDIR in tmp_path, to see what it leaves)."""
    tmpdir = tmp_path / "tmpdir"
    tmpdir.mkdir(exist_ok=True)
    env = dict(os.environ, TMPDIR=str(tmpdir), **(env or {}))
    return subprocess.Popen([PY, "-m", "orchestrator", "run", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)


def rows_on_disk(csv: Path) -> int:
    """Complete lines after the header (0 while the file does not exist)."""
    try:
        data = csv.read_bytes()
    except FileNotFoundError:
        return 0
    return max(0, data.count(b"\n") - 1)


def wait_for(condition, proc, what: str):
    """Poll ``condition()`` until it holds; fail if ``proc`` ends first or PATIENCE runs out."""
    t_end = time.monotonic() + PATIENCE
    while time.monotonic() < t_end:
        value = condition()
        if value:
            return value
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the run ended (exit {proc.returncode}) before {what}:\n{out}\n{err}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"no {what} within {PATIENCE:.0f} s")


def finish(proc) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=PATIENCE)
    return proc.returncode, out, err


def read_csv(path: Path):
    from fmpy.util import read_csv as fmpy_read_csv
    return fmpy_read_csv(str(path))


def assert_grid(times, h, t0=0.0):
    """Times are t0 + k h for k = 0, 1, ..., computed from k (bit for bit)."""
    assert np.array_equal(times, t0 + np.arange(len(times)) * h), times[:5]


# ------------------------------------------------------------------------------ signals, real FMU

@pytest.mark.parametrize("kill", ["SIGTERM", "SIGKILL"])
def test_a_signal_mid_run_keeps_every_streamed_row(tmp_path, kill):
    """The plant FMU walks at h = 1e-4 s (147000 steps: minutes). The signal comes once rows are on
    disk; the rows seen before it must still be there after it and parse (SIGTERM: the run stops at
    a communication point, frees its FMUs, writes summary.json and exits 143; SIGKILL: nothing
    runs after it, and the CSV streamed so far is complete up to its last flush)."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("{}")       # an earlier run's
    h = 1e-4
    proc = start_run(tmp_path, PASSIVE, "--step", h, "--out", out, "--no-plots", "-q")
    csv = out / "results.csv"
    seen = wait_for(lambda: rows_on_disk(csv) >= 200 and rows_on_disk(csv), proc, "200 rows on disk")
    more = wait_for(lambda: rows_on_disk(csv) > seen and rows_on_disk(csv), proc, "a second flush")
    assert more > seen                              # streamed: the file grows while the run goes
    os.kill(proc.pid, getattr(signal, kill))
    rc, _, err = finish(proc)
    data = read_csv(csv)
    assert len(data) >= more
    assert_grid(data["time"], h)
    assert np.all(np.isfinite(data["q[1]"]))
    if kill == "SIGKILL":
        assert rc == -signal.SIGKILL
        assert not (out / "summary.json").exists()  # no earlier run's summary poses as this one's
        return
    assert rc == 128 + signal.SIGTERM, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == 2 and summary["info"]["stopped_by"] == "SIGTERM", summary["message"]
    assert "SIGTERM received" in summary["message"] and "abandoned" not in summary["message"]
    assert summary["summary"]["t_final"] == data["time"][-1]
    assert csv.read_bytes().endswith(b"\n")
    assert not list((tmp_path / "tmpdir").glob("ga-walker-run-*")), "the run's FMU folder was not removed"
    assert "SIGTERM" in err


@pytest.mark.parametrize("name", ["SIGHUP", "SIGINT"])
def test_sighup_and_sigint_stop_the_run_like_sigterm(tmp_path, sleeper, name):
    out = tmp_path / "out"
    cfg = sleeper_config(tmp_path, sleeper, step_sleep=0.002)
    proc = start_run(tmp_path, cfg, "--out", out, "-q")
    wait_for(lambda: rows_on_disk(out / "results.csv") >= 20, proc, "20 rows on disk")
    os.kill(proc.pid, getattr(signal, name))
    rc, _, err = finish(proc)
    assert rc == 128 + getattr(signal, name), err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == 2 and summary["info"]["stopped_by"] == name
    data = read_csv(out / "results.csv")
    assert_grid(data["time"], 0.01)
    assert summary["summary"]["t_final"] == data["time"][-1]
    assert np.allclose(data["x"][1:], data["time"][1:], rtol=1e-12, atol=0)   # x(t_k) = t_k: whole steps


# ------------------------------------------------------------------------------ the watchdog

def test_the_watchdog_stops_a_slow_run_at_a_communication_point(tmp_path, sleeper):
    out = tmp_path / "out"
    cfg = sleeper_config(tmp_path, sleeper, step_sleep=0.005)
    proc = start_run(tmp_path, cfg, "--out", out, "--timeout", "2", "-q")
    rc, _, err = finish(proc)
    assert rc == 124, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == 2 and summary["info"]["stopped_by"] == "timeout"
    assert "wall-clock limit of 2 s" in summary["message"] and "abandoned" not in summary["message"]
    data = read_csv(out / "results.csv")
    assert len(data) >= 2 and data["time"][-1] == summary["summary"]["t_final"]
    assert "wall-clock limit" in err


@pytest.mark.parametrize("how", ["timeout", "SIGTERM"])
def test_a_hung_fmu_is_abandoned_with_its_results_written(tmp_path, sleeper, how):
    """doStep from t = 0.3 s never returns: the stop request cannot be met, so 5 s later the run is
    given up: the rows up to t = 0.3 s and summary.json are written, the process exits (124 for the
    watchdog, 143 for SIGTERM)."""
    out = tmp_path / "out"
    cfg = sleeper_config(tmp_path, sleeper, hang_at=0.3)
    args = ["--timeout", "3"] if how == "timeout" else []
    proc = start_run(tmp_path, cfg, "--out", out, "-q", *args)
    if how == "SIGTERM":
        wait_for(lambda: rows_on_disk(out / "results.csv") >= 31, proc, "the rows up to the hang")
        os.kill(proc.pid, signal.SIGTERM)
    rc, _, err = finish(proc)
    assert rc == (124 if how == "timeout" else 143), err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == 2 and summary["info"]["stopped_by"] == how
    assert "abandoned in sleeper's fmi2DoStep from t = 0.3 s" in summary["message"], summary["message"]
    data = read_csv(out / "results.csv")
    assert_grid(data["time"], 0.01)
    assert len(data) == 31 and summary["summary"]["t_final"] == data["time"][-1]
    assert not list((tmp_path / "tmpdir").glob("ga-walker-run-*")), "the run's FMU folder was not removed"
    assert "abandoned" in err


def test_a_second_signal_gives_a_hung_run_up_at_once(tmp_path, sleeper):
    out = tmp_path / "out"
    cfg = sleeper_config(tmp_path, sleeper, hang_at=0.1)
    proc = start_run(tmp_path, cfg, "--out", out, "-q")
    wait_for(lambda: rows_on_disk(out / "results.csv") >= 11, proc, "the rows up to the hang")
    os.kill(proc.pid, signal.SIGTERM)
    os.kill(proc.pid, signal.SIGINT)
    rc, _, err = finish(proc)
    summary = json.loads((out / "summary.json").read_text())
    # the second signal gives up (without waiting for the first one's grace); the kernel may deliver
    # the two in either order, and the exit code is the second one's
    assert "received after" in summary["message"] and "abandoned" in summary["message"], summary["message"]
    second = "SIGINT" if summary["message"].startswith("SIGINT received after") else "SIGTERM"
    assert rc == 128 + getattr(signal, second), err


def test_timeout_is_checked(tmp_path):
    for bad in ("0", "-1", "nan", "inf"):
        p = subprocess.run([PY, "-m", "orchestrator", "run", "--timeout", bad, "--out", tmp_path / "o"],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2 and "--timeout must be a finite number of seconds > 0" in p.stderr, p.stderr
        assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------------------ streaming on and off

def test_streaming_on_and_off_give_identical_files(tmp_path):
    runs = {}
    for mode in ("stream", "no-stream"):
        out = tmp_path / mode
        args = [PASSIVE, "--stop", "2.0", "--out", out, "--no-plots", "-q"] + (["--no-stream"] if mode != "stream" else [])
        p = subprocess.run([PY, "-m", "orchestrator", "run", *map(str, args)], capture_output=True, text=True,
                           timeout=PATIENCE, cwd=tmp_path)
        assert p.returncode == 0, p.stderr
        runs[mode] = out
    a, b = (runs[m] / "results.csv" for m in ("stream", "no-stream"))
    assert a.read_bytes() == b.read_bytes()
    assert len(read_csv(a)) == 201
    sa, sb = (json.loads((runs[m] / "summary.json").read_text()) for m in ("stream", "no-stream"))
    assert sa == sb
    timing = json.loads((runs["stream"] / "timing.json").read_text())
    assert set(timing) == {"wall_time", "wall_time_stepping", "real_time_factor"}
    assert 0 < timing["wall_time_stepping"] < timing["wall_time"]


def test_the_stream_writes_what_write_csv_writes(tmp_path):
    from orchestrator.results import CsvStream, SimulationResult, read_results, write_csv

    class Points:               # what the master's recorder offers the stream
        columns = ["a", "b", "n"]

    rng = np.random.default_rng(7)
    t = 0.1 + np.arange(9) * 1e-3
    cols = [rng.normal(size=9) * 1e-300, np.array([np.nan, np.inf, -np.inf, -0.0, 0.0, 5e300, 1 / 3, 2.0, 3.0]),
            np.arange(9, dtype=float)]
    pts = Points()
    pts.times, pts.table, pts.n = list(t), np.column_stack(cols), 0
    stream = CsvStream(tmp_path / "s.csv")
    stream.attach(pts)
    for n in (0, 1, 1, 4, 9):   # flushes of 0, 1, 0, 3 and 5 rows
        pts.n = n
        stream.flush()
    stream.close()
    write_csv(SimulationResult(time=t, values=dict(zip(Points.columns, cols))), tmp_path / "w.csv")
    assert (tmp_path / "s.csv").read_bytes() == (tmp_path / "w.csv").read_bytes()
    # a kill inside a write can cut the last line short: the project's reader drops it
    raw = (tmp_path / "s.csv").read_bytes()
    (tmp_path / "torn.csv").write_bytes(raw[:-7])
    r = read_results(tmp_path / "torn.csv")
    assert len(r.time) == 8 and np.array_equal(r["a"], cols[0][:8])


def test_no_rows_no_stream_file(tmp_path):
    from orchestrator.results import CsvStream

    class Points:
        columns, times, table, n = ["a"], [], np.empty((1, 1)), 0

    stream = CsvStream(tmp_path / "s.csv")
    stream.attach(Points())
    stream.close()
    assert stream.rows == 0 and not (tmp_path / "s.csv").exists()


# ------------------------------------------------------------------------------ the cache

@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache folder of the test's own (the user's cache is never touched)."""
    root = tmp_path / "cache"
    monkeypatch.setenv("GA_WALKER_CACHE", str(root))
    return root


def cli(*args, env=None, cwd=None, timeout=PATIENCE):
    return subprocess.run([PY, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ, **(env or {})), cwd=cwd)


def test_a_cached_fmu_is_recorded_beside_its_entry_and_checked(cache):
    import hashlib

    from fmpy.validation import validate_fmu
    from orchestrator.builtin import builtin_fmu, check_entry

    fmu = builtin_fmu("plant", 2)
    entry = fmu.parent
    assert entry.parent == cache / "fmus"
    record = json.loads((entry / "entry.json").read_text())
    assert record["size"] == fmu.stat().st_size
    assert record["sha256"] == hashlib.sha256(fmu.read_bytes()).hexdigest()
    assert check_entry(entry) is None and validate_fmu(str(fmu)) == []
    stamp = fmu.stat().st_mtime_ns
    assert builtin_fmu("plant", 2) == fmu and fmu.stat().st_mtime_ns == stamp      # used, not rebuilt


@pytest.mark.parametrize("damage", ["truncated", "same size, other bytes", "no entry.json", "no FMU"])
def test_a_damaged_entry_is_rebuilt_with_a_warning_naming_the_cache(cache, damage):
    from orchestrator.builtin import builtin_fmu, check_entry

    fmu = builtin_fmu("plant", 2)
    good = fmu.read_bytes()
    if damage == "truncated":              # a full disk, a killed copy
        fmu.write_bytes(good[:1000])
    elif damage == "same size, other bytes":
        fmu.write_bytes(good[:5000] + bytes([good[5000] ^ 0xFF]) + good[5001:])
    elif damage == "no entry.json":        # half-written by a tool that did not publish it whole
        (fmu.parent / "entry.json").unlink()
    else:
        fmu.unlink()
    assert check_entry(fmu.parent) is not None
    said = []
    again = builtin_fmu("plant", 2, warn=said.append)
    assert again == fmu and check_entry(fmu.parent) is None
    assert len(said) == 1 and "damaged" in said[0] and str(cache / "fmus") in said[0], said
    assert "ga-walker cache clear" in said[0]
    assert not [p for p in (cache / "fmus").iterdir() if p.name.startswith(".tmp-")]


def test_a_half_written_build_is_never_used(cache):
    """A build killed half-way leaves its temporary folder (a partial FMU, no record): it is not an
    entry; the next use builds the entry, `ga-walker cache` counts the leftover, `clear` removes it."""
    from orchestrator.builtin import builtin_fmu, check_entry

    left = cache / "fmus" / ".tmp-build-plant_2links-x1y2"
    left.mkdir(parents=True)
    (left / "plant_2links.fmu").write_bytes(b"PK\x03\x04 half an FMU")
    fmu = builtin_fmu("plant", 2)
    assert fmu.parent.name.startswith("plant_2links-") and check_entry(fmu.parent) is None
    assert fmu.name == "plant_2links.fmu"                  # the name `ga-walker build` writes (issue 25, item 8)
    shown = cli("cache")
    assert shown.returncode == 0 and "1 leftover(s) of interrupted builds" in shown.stdout, shown.stdout
    assert f"{fmu.parent.name}" in shown.stdout and " ok" in shown.stdout


def test_concurrent_builds_publish_one_whole_entry(cache):
    code = "from orchestrator.builtin import builtin_fmu; print(builtin_fmu('plant', 2))"
    procs = [subprocess.Popen([PY, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=PATIENCE) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    paths = {out.strip() for out, _ in outs}
    assert len(paths) == 1
    from orchestrator.builtin import check_entry
    assert check_entry(Path(paths.pop()).parent) is None
    assert [p.name.startswith("plant_2links-") for p in (cache / "fmus").iterdir()] == [True]


def test_ga_walker_cache_shows_and_clears_only_its_own(cache):
    from orchestrator.builtin import builtin_fmu

    fmu = builtin_fmu("plant", 2)
    (cache / "notes.txt").write_text("not the cache's")
    fmu.write_bytes(fmu.read_bytes()[:1000])
    shown = cli("cache")
    assert shown.returncode == 0, shown.stderr
    assert str(cache) in shown.stdout and "damaged" in shown.stdout and "1000 bytes" in shown.stdout, shown.stdout
    cleared = cli("cache", "clear")
    assert cleared.returncode == 0 and "removed 1 entry" in cleared.stdout, cleared.stdout + cleared.stderr
    assert sorted(p.name for p in cache.iterdir()) == ["notes.txt"]
    assert cli("cache", "clear").returncode == 0 and cli("cache", "bogus").returncode == 2


def test_a_run_heals_a_damaged_cache_and_says_so(tmp_path, cache):
    first = cli("run", PASSIVE, "--stop", "0.1", "--out", tmp_path / "a", "--no-plots", "-q")
    assert first.returncode == 0, first.stderr
    (fmu,) = (cache / "fmus").glob("plant_2links-*/plant_2links.fmu")
    fmu.write_bytes(fmu.read_bytes()[:1000])
    second = cli("run", PASSIVE, "--stop", "0.1", "--out", tmp_path / "b", "--no-plots", "-q")
    assert second.returncode == 0, second.stderr
    assert "warning: the cached plant FMU for 2 links is damaged" in second.stderr, second.stderr
    assert str(cache / "fmus") in second.stderr
    assert (tmp_path / "a" / "results.csv").read_bytes() == (tmp_path / "b" / "results.csv").read_bytes()


def test_an_ssp_is_unpacked_below_the_one_cache_folder(tmp_path, cache):
    ssp = tmp_path / "walker.ssp"
    p = cli("export-ssp", PASSIVE, "--output", ssp)
    assert p.returncode == 0, p.stderr
    from orchestrator.config import load_config
    cfg = load_config(ssp)
    assert cfg.components["plant"].parameters["walking"] is True
    (unpacked,) = (cache / "ssp").iterdir()
    assert (unpacked / "SystemStructure.ssd").is_file()
    assert sorted(p.name for p in cache.iterdir()) == ["fmus", "ssp"] and not (tmp_path / "ssp").exists()


# ------------------------------------------------------------------------------ the stop time

@pytest.mark.parametrize("args, message", [
    # an option's value is named as the option (issue 25, item 8)
    (["--step", "3e-4"], "--step 0.0003 does not divide the 0.5 s run; use 0.00025 or 0.0004, "
                         "or --stop 0.5001"),
    (["--step", "1.0"], "--step 1 exceeds the 0.5 s run; use 0.5 or 0.25, or --stop 1"),
    (["--stop", "0.5004"], "simulation.step_size = 0.001 does not divide the 0.5004 s run"),
    (["--start", "0.1", "--stop", "0.451", "--step", "2e-3"],
     "does not divide the 0.351 s run (from 0.1 to 0.451 s); use 0.0018 or 0.003, or --stop 0.452"),
])
def test_a_step_that_does_not_divide_the_run_is_refused(tmp_path, args, message):
    p = cli("run", *args, "--out", tmp_path / "o")
    assert p.returncode == 2 and message in p.stderr, p.stderr
    assert not (tmp_path / "o").exists()


def test_a_configuration_file_with_a_step_that_does_not_divide_is_refused(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(PASSIVE.read_text().replace("stop_time = 14.7", "stop_time = 14.705"))
    p = cli("run", cfg, "--out", tmp_path / "o")
    assert p.returncode == 2 and "simulation.step_size = 0.01 does not divide the 14.705 s run" in p.stderr
    assert "set stop_time = 14.71" in p.stderr


def test_suggested_steps_divide_the_run():
    from orchestrator.config import _steps_in, dividing_steps
    for span, h in [(0.5, 3e-4), (0.5, 1.0), (0.123456, 1e-3), (14.705, 1e-2), (0.35, 2e-3), (1.0, 0.3),
                    (2.0, 7e-5), (0.5, 0.49)]:
        steps = dividing_steps(span, h)
        assert 1 <= len(steps) <= 2 and all(_steps_in(span, c) for c in steps), (span, h, steps)
        if h < span:
            assert min(steps) < h < max(steps), (span, h, steps)


def test_the_shipped_configurations_keep_their_stop_times():
    from orchestrator.config import default_config, load_config
    systems = [p for p in sorted((ROOT / "examples").glob("*.toml")) if "[components" in p.read_text()]
    assert len(systems) >= 2
    for cfg in [default_config()] + [load_config(p) for p in systems]:
        sim = cfg.simulation
        assert sim.start_time + sim.n_steps * sim.step_size == pytest.approx(sim.stop_time, rel=1e-12, abs=0)
