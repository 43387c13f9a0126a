"""Pictures that do not keep the user waiting, and the first use's build messages.

* ``ga-walker plot`` and ``run`` stop drawing within a second of a Ctrl-C (SIGINT), keep the pictures already
  written whole (no half-written file: each is written under a temporary name, then renamed), say which were
  kept and which not, and exit 130;
* ``run`` prints its summary as soon as the co-simulation ends, before any picture is drawn;
* the drawing process (:class:`orchestrator.drawer.Drawer`) writes what :func:`orchestrator.plots.make_plots`
  writes, with its progress;
* building an FMU on first use says so on stderr, with the time it took; a cached use says nothing.

The commands run in child processes, as users run them; the plot tests draw a synthetic walk (no FMU).
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator import plots
from orchestrator.results import SimulationResult, write_csv

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
PASSIVE = ROOT / "examples" / "passive_compass_gait.toml"
PATIENCE = 240.0
#: the longest a first SIGINT may take to end the drawing (the issue: "within a second")
STOP_WITHIN = 1.0


def _walk(steps=6, period=0.5, h=1e-3, lengths=(1.0, 1.0)) -> SimulationResult:
    """A synthetic 2-link walk: the stance foot steps forward at each of ``steps`` heel strikes; every column the
    walking pictures read."""
    ts = np.arange(0.0, (steps + 1) * period - h / 2, h)
    k = np.minimum((ts // period).astype(int), steps)
    s = (ts - k * period) / period
    q1 = 0.3 - 0.6 * (s + 0.5 * np.sin(2 * np.pi * s) / np.pi)
    q2 = np.pi - 0.6 + 1.2 * s
    stance_x = 2 * lengths[0] * np.sin(0.3) * k
    values = {"q[1]": q1, "q[2]": q2, "q_ref[1]": q1 + 1e-4 * np.exp(-ts), "q_ref[2]": q2,
              "qd[1]": np.gradient(q1, ts), "qd[2]": np.gradient(q2, ts), "steps": k.astype(float),
              "stance_x": stance_x, "stance_y": np.zeros_like(ts), "grf_x": 5 * np.sin(9 * ts),
              "grf_y": 150 + 10 * np.cos(9 * ts)}
    values["friction_ratio"] = np.abs(values["grf_x"]) / values["grf_y"]
    for i, e in enumerate((1e-3 * np.exp(-5 * ts), 0.1 * np.cos(9 * ts), 0.5 * np.sin(7 * ts), np.sin(20 * ts)), 1):
        values[f"e[{i}]"] = e
    theta1, theta2 = q1, q1 + q2
    x1, y1 = -lengths[0] * np.sin(theta1), lengths[0] * np.cos(theta1)
    values.update({"x[1]": x1 + stance_x, "y[1]": y1, "x[2]": x1 - lengths[1] * np.sin(theta2) + stance_x,
                   "y[2]": y1 + lengths[1] * np.cos(theta2)})
    info = {"parameters": {"link_lengths": list(lengths)}, "stop_time": 3 * steps * period}
    return SimulationResult(time=ts, values=values, status=0, t_stop=None, info=info)


@pytest.fixture
def walk_csv(tmp_path):
    """results.csv and summary.json of the synthetic walk in ``tmp_path/run``."""
    run = tmp_path / "run"
    run.mkdir()
    r = _walk()
    write_csv(r, run / "results.csv")
    (run / "summary.json").write_text(json.dumps({"status": 0, "message": "", "info": r.info}), encoding="utf-8")
    return run / "results.csv"


def _picture_is_whole(path: Path) -> None:
    """Open the picture and decode every frame (a truncated PNG or GIF raises)."""
    from PIL import Image
    with Image.open(path) as im:
        for k in range(getattr(im, "n_frames", 1)):
            im.seek(k)
            im.load()


def _stop_while_drawing(cmd, out: Path, after: str, patience: float = PATIENCE):
    """Start ``cmd``, send SIGINT once ``out/after`` exists; ``(process, seconds from the signal to the exit,
    stdout, stderr)``."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + patience
    while not (out / after).exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{after} never appeared"
        time.sleep(0.01)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    return proc, time.monotonic() - sent, stdout, stderr


def _kept_and_missing(stderr: str):
    m = re.search(r"SIGINT received while the pictures were drawn: kept \(complete\) (.*?); not written (.*?)(;|\n|$)",
                  stderr)
    assert m, stderr
    split = lambda text: [] if text == "none" else text.split(", ")        # noqa: E731
    return split(m.group(1)), split(m.group(2))


def _check_left_pictures(out: Path, kept, missing, everything) -> None:
    assert sorted(kept + missing) == sorted(everything)
    left = sorted(p.name for p in out.iterdir() if p.name in plots.PLOT_FILES)
    assert left == sorted(kept)
    for name in kept:
        _picture_is_whole(out / name)
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")], "a temporary file was left"


@pytest.mark.parametrize("after", ["fig3_errors.png", "fig_post_impact_error.png"])
def test_plot_stops_within_a_second_at_ctrl_c_and_keeps_whole_pictures(walk_csv, tmp_path, after):
    """After the first picture (a PNG is drawn next), after the last PNG (the GIF is being drawn)."""
    out = tmp_path / "pictures"
    proc, took, _, stderr = _stop_while_drawing([PY, "-m", "orchestrator", "plot", str(walk_csv), "--out", str(out)],
                                                out, after)
    assert proc.returncode == 130, stderr
    assert took < STOP_WITHIN, f"{took:.2f} s from SIGINT to the exit"
    print(f"SIGINT after {after}: exit {took:.3f} s later")
    kept, missing = _kept_and_missing(stderr)
    assert after in kept and "step.gif" in missing
    everything = [name for name, _, _ in plots.picture_plan(_walk(), gif=True)]
    _check_left_pictures(out, kept, missing, everything)
    assert "Traceback" not in stderr


def test_plot_shows_its_progress_and_writes_every_picture(walk_csv, tmp_path):
    out = tmp_path / "pictures"
    p = subprocess.run([PY, "-m", "orchestrator", "plot", str(walk_csv), "--out", str(out)], capture_output=True,
                       text=True, timeout=PATIENCE)
    assert p.returncode == 0, p.stderr
    assert "drawing step.gif" in p.stderr and "frame" in p.stderr, p.stderr         # the drawing lasts seconds
    assert sorted(x.name for x in out.iterdir()) == sorted(plots.PLOT_FILES)


def test_the_drawing_process_writes_what_make_plots_writes(tmp_path):
    from orchestrator.drawer import Drawer
    r = _walk(steps=3)
    seen = []
    out = tmp_path / "drawer"
    out.mkdir()
    with Drawer() as drawer:
        made = drawer.draw(r, out, gif=True, progress=lambda *a: seen.append(a))
    (tmp_path / "here").mkdir()
    here = plots.make_plots(r, tmp_path / "here", gif=False)
    names = [name for name, _, _ in plots.picture_plan(r, gif=True)]
    assert list(made) == list(here) + ["step.gif"] == names and all(made[n] == out / n for n in names)
    assert sorted(p.name for p in out.iterdir()) == sorted(names)        # the pickled result is removed
    for name in names:
        _picture_is_whole(out / name)
        if name != "step.gif":                  # the same picture: same size as the one drawn here
            from PIL import Image
            with Image.open(out / name) as a, Image.open(tmp_path / "here" / name) as b:
                assert a.size == b.size
    begun = sorted((a[:3] for a in seen if a[3] == 0), key=lambda a: a[1])      # two processes draw at once
    assert begun == [(n, k, len(names)) for k, n in enumerate(names, 1)]
    assert sorted(a[0] for a in seen if a[3] == a[4] == 1) == sorted(n for n in names if n.endswith(".png"))
    gif_frames = [a for a in seen if a[0] == "step.gif" and a[3] > 0]
    assert gif_frames[-1][3] == gif_frames[-1][4] == len(gif_frames)


def test_an_unused_drawing_process_ends_quietly():
    from orchestrator.drawer import Drawer
    drawer = Drawer()
    drawer.close()
    assert drawer._proc.returncode == 0


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache folder of the test's own (the user's cache is never touched)."""
    root = tmp_path / "cache"
    monkeypatch.setenv("GA_WALKER_CACHE", str(root))
    return root


def _cli(*args):
    started = time.monotonic()
    p = subprocess.run([PY, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True, timeout=PATIENCE,
                       env=dict(os.environ))
    return p, time.monotonic() - started


def test_a_first_use_says_it_builds_and_how_long_it_took_a_cached_use_says_nothing(tmp_path, cache):
    first, wall = _cli("run", PASSIVE, "--stop", "0.1", "--out", tmp_path / "a", "--no-plots", "-q")
    assert first.returncode == 0, first.stderr
    lines = first.stderr.splitlines()
    start = [ln for ln in lines if ln.startswith("ga-walker: building the plant FMU for N = 2 (first use")]
    done = [re.fullmatch(r"ga-walker: built the plant FMU for N = 2 in (\d+\.\d) s", ln) for ln in lines]
    done = [m for m in done if m]
    assert len(start) == 1 and len(done) == 1, first.stderr
    assert lines.index(start[0]) < lines.index(done[0].group(0))
    assert 0.0 < float(done[0].group(1)) <= wall
    second, _ = _cli("run", PASSIVE, "--stop", "0.1", "--out", tmp_path / "b", "--no-plots", "-q")
    assert second.returncode == 0, second.stderr
    assert "building" not in second.stderr and "built" not in second.stderr, second.stderr
    (fmu,) = (cache / "fmus").glob("plant_2links-*/plant_2links.fmu")
    fmu.write_bytes(fmu.read_bytes()[:1000])                           # a damaged entry is rebuilt: said so
    third, _ = _cli("run", PASSIVE, "--stop", "0.1", "--out", tmp_path / "c", "--no-plots", "-q")
    assert "ga-walker: building the plant FMU for N = 2 (the cached one is damaged" in third.stderr, third.stderr


def _passive_run(out: Path, *extra):
    return [PY, "-m", "orchestrator", "run", str(PASSIVE), "--stop", "2.0", "--out", str(out), *extra]


def test_run_prints_its_summary_before_it_draws(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(_passive_run(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:
            if line.startswith("status "):                 # a line of the summary table
                break
        pictures_then = sorted(p.name for p in out.iterdir() if p.name in plots.PLOT_FILES)
        data_then = sorted(p.name for p in out.iterdir() if p.name in ("results.csv", "summary.json"))
        rest, stderr = proc.communicate(timeout=PATIENCE)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    assert pictures_then == [] and data_then == ["results.csv", "summary.json"]
    assert "step.gif" in rest.splitlines()[-1]              # "wrote: ..." last, once the pictures are drawn
    assert (out / "step.gif").is_file()


def test_run_stops_its_drawing_within_a_second_at_ctrl_c(tmp_path):
    out = tmp_path / "out"
    proc, took, _, stderr = _stop_while_drawing(_passive_run(out), out, "fig3_ground_force.png")
    assert proc.returncode == 130, stderr
    assert took < STOP_WITHIN, f"{took:.2f} s from SIGINT to the exit"
    print(f"SIGINT to run after fig3_ground_force.png: exit {took:.3f} s later")
    kept, missing = _kept_and_missing(stderr)
    assert "results.csv, summary.json and timing.json are written" in stderr
    assert "fig3_ground_force.png" in kept and missing
    _check_left_pictures(out, kept, missing, kept + missing)
    assert {"results.csv", "summary.json", "timing.json"} <= {p.name for p in out.iterdir()}
    assert "Traceback" not in stderr


def test_a_drawing_process_that_fails_is_an_error_after_the_data_files(tmp_path):
    """A matplotlib that cannot be imported (a fake one first on the path): the run's data are written, the
    failure is said in one line and the exit code is 1."""
    fake = tmp_path / "fake"
    (fake / "matplotlib").mkdir(parents=True)
    (fake / "matplotlib" / "__init__.py").write_text("raise ImportError('no matplotlib in this test')\n")
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(fake), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run(_passive_run(out, "--stop", "0.2"), capture_output=True, text=True, timeout=PATIENCE, env=env)
    assert p.returncode == 1, p.stderr
    assert "ga-walker: error: drawing the pictures failed: the drawing process ended" in p.stderr, p.stderr
    assert "status " in p.stdout                              # the summary was printed before
    assert {"results.csv", "summary.json", "timing.json"} <= {x.name for x in out.iterdir()}
    assert not [x.name for x in out.iterdir() if x.name in plots.PLOT_FILES or x.name.startswith(".")]
