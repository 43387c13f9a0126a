"""Sweep throughput and the whole run: what a sweep point costs, and the controller's initialization.

Run: ``python benchmarks/bench_sweep.py [--points N] [--repeat R]``

Prints, from one run on one machine:

1. one worker's points per second for the default scenario (h = 1 ms, T = 0.5 s; the points differ in
   the start perturbation, so the controller's design is the same), the FMUs kept loaded and reset
   between points (``fmi2Reset``), freed and re-instantiated (the library kept loaded), or loaded
   and unpacked anew for every point (what ``ga-walker run`` does, without its process start-up);
   interleaved point by point, the first point (loading, imports) left out; then the two calls alone, per FMU
   (fmi2Reset against fmi2FreeInstance + fmi2Instantiate, each followed by the initialization);
2. the scaling from 1 to 2 workers: a local Dask cluster (worker processes) runs ``4 N`` points after
   one warm-up point per worker; points per second of the whole batch;
3. the controller FMU's initialization (``fmi2SetupExperiment`` to ``fmi2ExitInitializationMode``, the
   design included; ``fmi2Instantiate``, with the FMU's imports, apart) on a design cache hit (the FMU's resources, the cache folder, memory after
   ``fmi2Reset``) and on a miss (``GA_WALKER_DESIGN_CACHE=0``), through fmpy in a fresh interpreter;
4. the whole default run against the FMI floor's whole run (``bench_cosim.py``'s "2/1 whole run",
   its child process, median of ``R``).

Parts 1, 3 and 4 run in child processes that have not imported the project's packages (pythonfmu FMUs
share the host interpreter's modules). Machines are shared and noisy: compare figures of one run.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import machine_info

HERE = Path(__file__).resolve().parent


def _sweep_file(folder: Path, points: int) -> Path:
    path = folder / "bench.toml"
    path.write_text(f'[axes]\nperturbation_scale = {{ linspace = [0.5, 1.5, {points}] }}\n', encoding="utf-8")
    return path


# ---------------------------------------------------------------------------- part 1 (child)
def _pool_worker(sweep: str, points: int) -> dict:
    """The three ways to get the FMUs, interleaved point by point (the machine's load hits them alike)."""
    assert "plant_fmu" not in sys.modules and "controller_fmu" not in sys.modules
    from orchestrator.sweep import FMUPool, check_sweep, load_sweep, run_point, sweep_points
    spec = load_sweep(sweep)
    plan = check_sweep(spec)
    values = sweep_points(spec)
    modes = {"reset": FMUPool("reset"), "reinstantiate": FMUPool("reinstantiate"), "None": None}
    spent = dict.fromkeys(modes, 0.0)
    for i in range(points):
        order = list(modes)[i % 3:] + list(modes)[:i % 3]
        for mode in order:
            t0 = time.perf_counter()
            row = run_point(plan, i, values[i], modes[mode])
            if i:                                    # the first point loads the FMUs (and imports)
                spent[mode] += time.perf_counter() - t0
            assert row["status"] == 0, row["message"]
    return {mode: {"points_per_s": (points - 1) / t, "per_point_s": t / (points - 1)} for mode, t in spent.items()}


_RESET_CHILD = r'''
import json, sys, time, statistics
assert "plant_fmu" not in sys.modules and "controller_fmu" not in sys.modules
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
out = {}
for path in sys.argv[2:]:
    md = read_model_description(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="x")
    fmu.instantiate()
    def init():
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
    init()
    reset, again = [], []
    for _ in range(int(sys.argv[1])):
        t = time.perf_counter(); fmu.reset(); init(); reset.append(time.perf_counter() - t)
        t = time.perf_counter(); fmu.fmi2FreeInstance(fmu.component); fmu.instantiate(); init()
        again.append(time.perf_counter() - t)
    out[md.modelName] = [statistics.median(reset), statistics.median(again)]
    fmu.terminate()
    fmu.freeInstance()
print(json.dumps(out))
'''


def _reset_costs(repeat: int) -> dict:
    """Per FMU: median of fmi2Reset + initialization against fmi2FreeInstance + fmi2Instantiate + initialization."""
    from orchestrator.builtin import builtin_fmu
    paths = [str(builtin_fmu(kind, 4)) for kind in ("plant", "controller")]
    proc = subprocess.run([sys.executable, "-c", _RESET_CHILD, str(repeat), *paths], capture_output=True, text=True,
                          timeout=900)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr)
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------- part 2
def _scaling(sweep: Path, points: int) -> dict:
    from distributed import Client, LocalCluster, wait

    from orchestrator.sweep import check_sweep, load_sweep, run_point, sweep_points
    spec = load_sweep(sweep)
    plan = check_sweep(spec)
    values = sweep_points(spec)
    out = {}
    for n in (1, 2):
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
                Client(cluster) as client:
            remote = client.scatter(plan, broadcast=True)
            workers = list(client.scheduler_info()["workers"])
            warm = [client.submit(run_point, remote, 0, values[0], "reset", workers=[w], pure=False,
                                  allow_other_workers=False) for w in workers]
            wait(warm)
            t0 = time.perf_counter()
            futs = [client.submit(run_point, remote, i % len(values), values[i % len(values)], "reset", pure=False)
                    for i in range(points)]
            rows = client.gather(futs)
            elapsed = time.perf_counter() - t0
            assert all(r["status"] == 0 for r in rows)
            out[n] = points / elapsed
    return out


# ---------------------------------------------------------------------------- part 3 (child)
_INIT_CHILD = r'''
import json, os, sys, time
assert "plant_fmu" not in sys.modules and "controller_fmu" not in sys.modules
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
path, theta, repeat = sys.argv[1], sys.argv[2], int(sys.argv[3])
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
unzip = extract(path)
fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName="controller")
times = []
for k in range(repeat):
    t0 = time.perf_counter()
    if k == 0:
        fmu.instantiate()
    else:
        fmu.reset()
    t1 = time.perf_counter()
    fmu.setupExperiment(startTime=0.0)
    if theta != "default":
        fmu.setReal([vr["theta"]], [float(theta)])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    times.append([t1 - t0, time.perf_counter() - t1])
fmu.terminate()
fmu.freeInstance()
print(json.dumps(times))
'''


def _init_times(repeat: int) -> dict:
    from orchestrator.builtin import builtin_fmu
    fmu = str(builtin_fmu("controller", 4))
    theta = f"{20 + (time.time_ns() % 10**6) * 1e-7:.7f}"       # a value no cache has seen
    cases = [("resources hit (the built defaults)", "default", {}),
             ("miss: designed (GA_WALKER_DESIGN_CACHE=0)", "default", {"GA_WALKER_DESIGN_CACHE": "0"}),
             ("miss: other parameters, designed and stored", theta, {}),
             ("cache folder hit (the same parameters again)", theta, {})]
    out = {}
    for what, th, env in cases:
        proc = subprocess.run([sys.executable, "-c", _INIT_CHILD, fmu, th, str(repeat)], capture_output=True,
                              text=True, env={**os.environ, **env}, timeout=900)
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr)
        times = json.loads(proc.stdout.strip().splitlines()[-1])
        out[what] = {"instantiate": times[0][0], "first": times[0][1],
                     "reset": statistics.median(t[0] for t in times[1:]),
                     "after_reset": statistics.median(t[1] for t in times[1:])}
    return out


# ---------------------------------------------------------------------------- part 4
def _whole_run(repeat: int) -> dict:
    sys.path.insert(0, str(HERE))
    from _floor_fmus import build_floor_fmus
    with tempfile.TemporaryDirectory() as floor_dir:
        build_floor_fmus(4, floor_dir)
        proc = subprocess.run([sys.executable, str(HERE / "bench_cosim.py"), "--repeat", str(repeat),
                               "--fmi-worker", floor_dir], capture_output=True, text=True, timeout=1800)
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr)
        fmi = json.loads(proc.stdout.strip().splitlines()[-1])
    return {k: statistics.median(fmi[k]) for k in ("floor_total", "floor_loop", "cosim_total", "cosim_loop")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=12, help="points per measurement (default 12)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions of the whole-run comparison (default 3)")
    ap.add_argument("--pool-worker", nargs=2, metavar=("SWEEP", "POINTS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.pool_worker:
        print(json.dumps(_pool_worker(args.pool_worker[0], int(args.pool_worker[1]))))
        return 0
    print("machine:\n  " + machine_info().replace("\n", "\n  "))
    with tempfile.TemporaryDirectory() as tmp:
        sweep = _sweep_file(Path(tmp), args.points)
        proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--pool-worker", str(sweep),
                               str(args.points)], capture_output=True, text=True, timeout=1800)
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            return 1
        pool = json.loads(proc.stdout.strip().splitlines()[-1])
        print(f"\n1. one worker, the default scenario (h = 1 ms, 0.5 s), {args.points - 1} points after the first:")
        for mode, label in (("reset", "FMUs kept loaded, fmi2Reset between points"),
                            ("reinstantiate", "FMUs kept loaded, freed and re-instantiated"),
                            ("None", "FMUs unpacked and loaded for every point (as `run`)")):
            r = pool[mode]
            print(f"   {label:52s} {r['points_per_s']:6.2f} points/s/worker ({r['per_point_s'] * 1e3:6.0f} ms a point)")
        print(f"   reset / re-instantiate: {pool['reset']['points_per_s'] / pool['reinstantiate']['points_per_s']:.2f}x "
              "(the difference is below the points' noise; the calls themselves:)")
        for name, (reset, again) in _reset_costs(15).items():
            print(f"   {name:30s} fmi2Reset + initialization {reset * 1e3:6.2f} ms, fmi2FreeInstance + "
                  f"fmi2Instantiate + initialization {again * 1e3:6.2f} ms (median of 15)")
        scaling = _scaling(sweep, 4 * args.points)
        print(f"\n2. local Dask cluster, {4 * args.points} points after one warm-up point per worker:")
        print(f"   1 worker  {scaling[1]:6.2f} points/s")
        print(f"   2 workers {scaling[2]:6.2f} points/s   scaling 1 -> 2 workers: {scaling[2] / scaling[1]:.2f}x "
              "(>= 1.7 expected on 2 idle cores)")
    init = _init_times(4)
    print("\n3. controller FMU initialization (fmi2SetupExperiment .. fmi2ExitInitializationMode, the design "
          "included;\n   then the median of 3 more after fmi2Reset, a memory hit):")
    for what, t in init.items():
        print(f"   {what:46s} {t['first'] * 1e3:8.1f} ms   after fmi2Reset {t['after_reset'] * 1e3:6.1f} ms")
    first = next(iter(init.values()))
    print(f"   (fmi2Instantiate, the FMU's imports included: {first['instantiate'] * 1e3:.0f} ms; fmi2Reset: "
          f"{first['reset'] * 1e3:.1f} ms)")
    whole = _whole_run(args.repeat)
    print(f"\n4. whole run (median of {args.repeat}): FMI floor {whole['floor_total']:.3f} s, default scenario "
          f"{whole['cosim_total']:.3f} s: ratio 2/1 (whole run) = {whole['cosim_total'] / whole['floor_total']:.2f} "
          f"(target <= 3); stepping loops {whole['floor_loop']:.3f} s and {whole['cosim_loop']:.3f} s "
          f"(2/1 = {whole['cosim_loop'] / whole['floor_loop']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
