"""ga-walker sweep (orchestrator.sweep): the sweep file, the points, the Dask runs, stopping and resuming.

The sweeps run as users run them: `ga-walker sweep` in a subprocess (a local Dask cluster of worker
processes), compared with `ga-walker run` of the same points; the pool's reset is checked in this
process through the orchestrator's normal path (the FMUs loaded by fmpy). The runs are cut short
(stop times of 0.05 to 0.3 s): what is compared is the same for any length.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator.config import ConfigError
from orchestrator.sweep import METRICS, TIMING_COLUMNS, load_sweep, run_points_here, sweep_points

TIMEOUT = 900


def ga_walker(*args, **kw):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          timeout=TIMEOUT, **kw)


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def journal_rows(out: Path) -> list:
    path = out / "points.jsonl"
    if not path.exists():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            pass          # a line being written
    return rows


def wait_for(condition, timeout=TIMEOUT, what="the condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def same_row(a: dict, b: dict) -> None:
    for key in set(a) | set(b):
        if key not in TIMING_COLUMNS:
            assert a.get(key) == b.get(key), (key, a.get(key), b.get(key))


# -- the sweep file -----------------------------------------------------------------------------

def test_random_sampling_is_reproducible_from_the_seed():
    spec = {"seed": 7, "samples": 5, "axes": {
        "plant.m[2]": {"distribution": "uniform", "low": 4.5, "high": 5.5},
        "plant.l[1]": {"distribution": "normal", "mean": 0.5, "std": 0.01},
        "simulation.ordering": {"values": ["gauss-seidel", "jacobi"]}}}
    first, again = sweep_points(load_sweep(spec)), sweep_points(load_sweep(spec))
    assert first == again and len(first) == 10
    other = sweep_points(load_sweep({**spec, "seed": 8}))
    assert [p["plant.m[2]"] for p in other] != [p["plant.m[2]"] for p in first]
    draws = [p["plant.m[2]"] for p in first[:5]]
    assert all(4.5 <= m < 5.5 for m in draws) and len(set(draws)) == 5
    # every grid point runs the same draws; the first axis varies slowest
    assert [p["simulation.ordering"] for p in first] == ["gauss-seidel"] * 5 + ["jacobi"] * 5
    assert [p["plant.m[2]"] for p in first[5:]] == draws


def test_grids_linspace_and_order():
    spec = load_sweep({"axes": {"controller.kd": {"linspace": [10, 30, 3]}, "plant_mass_scale": [0.9, 1.1]}})
    assert sweep_points(spec) == [{"controller.kd": a, "plant_mass_scale": b}
                                  for a in (10.0, 20.0, 30.0) for b in (0.9, 1.1)]


@pytest.mark.parametrize("data, words", [
    ({"axis": {"controller.kd": [1]}}, ["unknown key 'axis'", "'axes'"]),
    ({"axes": {"controller.kd": {"valeus": [1]}}}, ["unknown key 'valeus'", "'values'"]),
    ({"axes": {"plant.m[2]": {"distribution": "gauss", "mean": 1, "std": 1}}}, ["'gauss'", "normal"]),
    ({"axes": {"plant.m[2]": {"distribution": "uniform", "low": 2, "high": 1}}}, ["low", "below high"]),
    ({"axes": {"controller.kd": [1]}, "pass": {"max_q_err": {"max": 1}}}, ["max_q_err", "'max_abs_q_err_run'"]),
    ({"axes": {"controller.kd": [1]}, "samples": 3}, ["samples applies to random axes"]),
])
def test_bad_sweep_files_name_the_key(data, words):
    with pytest.raises(ConfigError) as e:
        load_sweep(data)
    for w in words:
        assert w in str(e.value)


def test_a_misspelt_axis_with_a_right_plots_entry_is_not_suggested_as_the_fix():
    """Issue 25, item 8: [axes] "controller.thetta", [plots] x = "controller.theta" (right): the message says the
    two differ, and does not tell the user to write the typo into [plots]."""
    with pytest.raises(ConfigError) as e:
        load_sweep({"axes": {"controller.thetta": [20, 24], "plant_mass_scale": [0.9, 1.1]},
                    "plots": {"x": "controller.theta", "y": "plant_mass_scale"}})
    text = str(e.value)
    assert "plots.x = 'controller.theta' is not a grid axis ([axes] has 'controller.thetta': one of the two names " \
           "is misspelt)" in text
    assert "did you mean 'controller.thetta'" not in text


def test_bad_axis_name_exits_2_with_the_closest_names(tmp_path):
    sweep = write(tmp_path / "bad.toml", """
[axes]
"controller.thetta" = { values = [20, 24] }
"plant.mm[2]" = { values = [4.5] }
"simulation.step" = { values = [1e-3] }
plant_mas_scale = { values = [1.0] }
""")
    proc = ga_walker("sweep", sweep, "--out", tmp_path / "out", "--quiet")
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr
    assert "controller.thetta" in err and "'theta'" in err
    assert "plant.mm[2]" in err and "'m[2]'" in err
    assert "simulation.step" in err and "'simulation.step_size'" in err
    assert "plant_mas_scale" in err and "'plant_mass_scale'" in err
    assert not (tmp_path / "out" / "sweep.parquet").exists()


def test_a_step_that_does_not_divide_the_run_exits_2(tmp_path):
    sweep = write(tmp_path / "bad.toml", '[axes]\n"simulation.step_size" = { values = [1e-3, 3e-3] }\n')
    proc = ga_walker("sweep", sweep, "--out", tmp_path / "out", "--quiet")
    assert proc.returncode == 2
    assert "simulation.step_size = 0.003" in proc.stderr and "does not divide" in proc.stderr


# -- the points --------------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["reset", "reinstantiate"])
def test_pooled_fmus_give_the_rows_of_fresh_ones(mode):
    """A point run after another on the same loaded FMUs (reset or re-instantiated) gives the row of a
    run on freshly loaded ones; a failing point is a row, and the next point after it is right too."""
    spec = {"set": {"simulation.stop_time": 0.05},
            "axes": {"controller.theta": {"values": [20.0, 0.5]}, "perturbation_scale": {"values": [1, 4]}}}
    fresh = run_points_here(spec, [0, 1], pool=None)
    pooled = run_points_here(spec, [1, 2, 0, 3, 1], pool=mode)
    same_row(pooled[2], fresh[0])
    same_row(pooled[0], fresh[1])
    same_row(pooled[4], fresh[1])
    for failed in pooled[1], pooled[3]:          # theta = 0.5 < 1: the controller refuses it
        assert failed["status"] == -1 and "theta" in failed["message"]
    assert fresh[0]["status"] == 0 and fresh[0]["max_abs_q_err_run"] > 0


@pytest.mark.slow
def test_a_grid_on_two_workers_equals_the_points_run_one_by_one(tmp_path):
    sweep = write(tmp_path / "grid.toml", """
[set]
"simulation.stop_time" = 0.1
[axes]
"simulation.step_size" = { values = [1e-3, 2e-3] }
"plant.m[2]" = { values = [4.5, 5.5] }
""")
    proc = ga_walker("sweep", sweep, "--out", tmp_path / "out", "--workers", 2, "--no-plots")
    assert proc.returncode == 0, proc.stderr
    import pandas as pd
    table = pd.read_parquet(tmp_path / "out" / "sweep.parquet")
    assert list(table["point"]) == [0, 1, 2, 3]
    for row in table.to_dict("records"):
        out = tmp_path / f"run{row['point']}"
        run = ga_walker("run", "--quiet", "--no-plots", "--stop", 0.1, "--step", row["simulation.step_size"],
                        "--set", f"plant.m[2]={row['plant.m[2]']!r}", "--out", out)
        assert run.returncode == 0, run.stderr
        summary = json.loads((out / "summary.json").read_text())
        assert row["status"] == summary["status"] == 0 and row["message"] == summary["message"]
        for key in METRICS:
            if key in summary["summary"]:
                expected = summary["summary"][key]
                got = row[key]
                assert (expected is None and pd.isna(got)) or got == expected, (key, got, expected)
        import numpy as np
        import csv
        with open(out / "results.csv") as f:
            reader = csv.DictReader(f)
            taus = [abs(float(r[k])) for r in reader for k in r if k.startswith("tau[")]
        assert row["peak_torque"] == max(taus)
        assert np.isfinite(row["wall_time"]) and row["worker"]
    assert len(set(table["max_abs_q_err_final"])) == 4        # the axes matter: the comparison can fail


def _start_sweep(tmp_path, points=8, stop=0.3, extra=()):
    sweep = write(tmp_path / "s.toml", f"""
[set]
"simulation.stop_time" = {stop}
[axes]
perturbation_scale = {{ linspace = [1, 2, {points // 2}] }}
plant_mass_scale = {{ values = [0.95, 1.05] }}
""")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator", "sweep", str(sweep), "--out", str(out),
                             "--workers", "2", "--no-plots", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return sweep, out, proc


@pytest.mark.slow
def test_a_killed_worker_loses_no_point(tmp_path):
    sweep, out, proc = _start_sweep(tmp_path)
    try:
        first = wait_for(lambda: journal_rows(out), what="the first row")[0]
        victim = int(first["worker"].rsplit(":", 1)[1])
        os.kill(victim, signal.SIGKILL)           # the worker that ran the first point, now on another
        rows_at_kill = len(journal_rows(out))
        _, err = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    if rows_at_kill == 8:
        pytest.skip("the sweep had ended when the worker was killed")
    rows = journal_rows(out)
    assert sorted(r["point"] for r in rows) == list(range(8))         # each point once
    assert all(r["status"] == 0 for r in rows), [r["message"] for r in rows]
    import pandas as pd
    assert list(pd.read_parquet(out / "sweep.parquet")["point"]) == list(range(8))


@pytest.mark.slow
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_sweep_keeps_its_rows_and_resumes(tmp_path, sig, code):
    sweep, out, proc = _start_sweep(tmp_path, points=8, stop=0.5)
    try:
        wait_for(lambda: journal_rows(out), what="the first row")
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
    kept = journal_rows(out)
    if proc.returncode == 0:      # the sweep was faster than the signal: nothing to resume
        pytest.skip("the sweep ended before the signal reached it")
    assert proc.returncode == code, err
    assert "--resume" in err and 1 <= len(kept) < 8
    import pandas as pd
    partial = pd.read_parquet(out / "sweep.parquet")
    assert sorted(partial["point"]) == sorted(r["point"] for r in kept)
    # another sweep file is not resumed into this folder
    other = write(tmp_path / "other.toml", sweep.read_text().replace("0.95", "0.9"))
    refused = ga_walker("sweep", other, "--out", out, "--resume", "--quiet")
    assert refused.returncode == 2 and "is not this one" in refused.stderr
    resumed = ga_walker("sweep", sweep, "--out", out, "--workers", 2, "--resume", "--no-plots", "--quiet")
    assert resumed.returncode == 0, resumed.stderr
    rows = journal_rows(out)
    assert sorted(r["point"] for r in rows) == list(range(8))
    assert rows[:len(kept)] == kept                        # the kept rows were not run again
    assert list(pd.read_parquet(out / "sweep.parquet")["point"]) == list(range(8))


@pytest.mark.slow
def test_the_same_seed_gives_the_same_table(tmp_path):
    import orchestrator
    spec = {"seed": 3, "samples": 2, "set": {"simulation.stop_time": 0.05},
            "axes": {"plant.m[2]": {"distribution": "normal", "mean": 5.0, "std": 0.2}}}
    a = orchestrator.sweep(spec, tmp_path / "a", workers=1)
    b = orchestrator.sweep(spec, tmp_path / "b", workers=1)
    cols = [c for c in a.columns if c not in TIMING_COLUMNS]
    assert a[cols].equals(b[cols]) and len(a) == 2
    assert (tmp_path / "a" / "sweep_hist.png").is_file() and (tmp_path / "a" / "sweep_scatter.png").is_file()


@pytest.mark.slow
def test_a_sweep_on_an_existing_scheduler_gives_the_local_table(tmp_path):
    from distributed import LocalCluster
    import pandas as pd
    sweep = write(tmp_path / "s.toml", '[set]\n"simulation.stop_time" = 0.05\n[axes]\nperturbation_scale = [1, 3]\n')
    local = ga_walker("sweep", sweep, "--out", tmp_path / "local", "--workers", 1, "--no-plots", "--quiet")
    assert local.returncode == 0, local.stderr
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        remote = ga_walker("sweep", sweep, "--out", tmp_path / "remote", "--scheduler", cluster.scheduler_address,
                           "--no-plots", "--quiet")
    assert remote.returncode == 0, remote.stderr
    a, b = (pd.read_parquet(tmp_path / d / "sweep.parquet") for d in ("local", "remote"))
    cols = [c for c in a.columns if c not in TIMING_COLUMNS]
    assert a[cols].equals(b[cols]) and len(a) == 2 and (a["status"] == 0).all()


@pytest.mark.slow
def test_an_unreachable_scheduler_exits_2(tmp_path):
    sweep = write(tmp_path / "s.toml", '[set]\n"simulation.stop_time" = 0.05\n[axes]\nperturbation_scale = [1]\n')
    proc = ga_walker("sweep", sweep, "--out", tmp_path / "out", "--scheduler", "tcp://127.0.0.1:9", "--quiet")
    assert proc.returncode == 2 and "cannot reach a Dask scheduler" in proc.stderr, proc.stderr


@pytest.mark.slow
def test_the_quick_example_runs(tmp_path):
    example = Path(__file__).resolve().parents[1] / "examples" / "sweep_quick.toml"
    proc = ga_walker("sweep", example, "--out", tmp_path / "out", "--workers", 2)
    assert proc.returncode == 0, proc.stderr
    assert "4 points:" in proc.stdout
    for name in ("sweep.parquet", "sweep.csv", "sweep.json", "points.jsonl", "sweep_pass.png", "sweep_metric.png"):
        assert (tmp_path / "out" / name).is_file(), name


def test_the_robustness_example_is_the_issue_s_grid():
    from orchestrator.sweep import check_sweep
    example = Path(__file__).resolve().parents[1] / "examples" / "sweep_robustness.toml"
    spec = load_sweep(example)
    check_sweep(spec)                          # every name and point accepted by the FMUs
    axes = {a.name: a.values for a in spec.axes}
    assert axes["simulation.step_size"] == [0.25e-3, 0.5e-3, 1e-3, 2e-3, 5e-3]
    assert axes["plant_mass_scale"] == [0.9, 0.95, 1.0, 1.05, 1.1]
    assert axes["perturbation_scale"] == [1, 2, 4]
    assert sorted(axes["simulation.ordering"]) == ["gauss-seidel", "jacobi"]
    assert sorted(axes["controller.law"]) == [0, 1]
    assert spec.n_points == len(sweep_points(spec)) == 300


def test_heat_map_labels_read_on_their_cells_and_metrics_have_units(tmp_path, monkeypatch):
    """Issue 25, item 1: the metric heat map's cell labels are white on dark cells and black on light ones, and the
    colour bar names the metric's unit."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    from orchestrator import sweep_plots
    assert set(sweep_plots.METRIC_UNITS) == set(METRICS)
    spec = load_sweep({"axes": {"controller.kd": [10, 20, 30], "plant_mass_scale": [0.9, 1.1]},
                       "plots": {"metric": "max_abs_q_err_final"}})
    rows = [{"controller.kd": kd, "plant_mass_scale": m, "status": 0, "passed": True,
             "max_abs_q_err_final": 1e-3 * kd * m} for kd in (10, 20, 30) for m in (0.9, 1.1)]
    figures = []
    monkeypatch.setattr(plt, "close", lambda fig=None: figures.append(fig))
    files = sweep_plots.make_sweep_plots(pd.DataFrame(rows), spec, tmp_path)
    assert {"sweep_pass.png", "sweep_metric.png"} <= set(files)
    fig = figures[1]                                   # the metric map (pass first, then metric)
    labels = {t.get_text(): t.get_color() for t in fig.axes[0].texts}
    assert labels["0.009"] == "white" and labels["0.033"] == "black"      # viridis: dark low, light high
    assert any("max_abs_q_err_final [rad]" in a.get_ylabel() for a in fig.axes)
