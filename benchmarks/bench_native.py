"""The native (C) plant FMU against the pythonfmu plant FMU: speed, and the difference of their numbers.

Run: ``python benchmarks/bench_native.py [--repeat R]``

Prints, from one run on one machine (the ratios are measured in the same run; machines are shared and
noisy, so compare ratios, not absolute times):

1. **The plant alone through fmpy** (a child process that never imported the project, as a master runs it):
   the default 4-link plant, 500 communication steps of h = 1 ms, each with ``fmi2SetReal`` of the three
   torques (a fixed pseudo-random sequence), ``fmi2DoStep`` and ``fmi2GetReal`` of every output, as the
   orchestrator's master does; and the passive compass gait (walking mode, 2 links) for 14.7 s at
   h = 10 ms (20 heel strikes). The time of the stepping loop (median of R), per step, and the ratio.
2. **The whole default co-simulation**, ``ga-walker run`` (the controller FMU driving the plant, 0.5 s,
   h = 1 ms), with the builtin pythonfmu plant and with the native plant swapped in (the configuration's
   plant ``fmu = ...``): the run's wall time from ``timing.json`` (median of R), the ratio, and the plant's
   share of the run (the difference of the two, over the pythonfmu run).
3. The largest difference of the two plants' q, qd over each run.

Nothing is asserted (tests/test_native_plant.py tests the equality).
"""
from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

CHILD = textwrap.dedent(r'''
    import json, sys, time
    import numpy as np
    from fmpy import read_model_description, extract
    from fmpy.fmi2 import FMU2Slave
    paths, repeat = json.loads(sys.argv[1]), int(sys.argv[2])
    COMPASS = {"walking": True, "slope": 0.0525, "m_hip": 10.0, "m[1]": 5.0, "m[2]": 5.0, "l[1]": 1.0, "l[2]": 1.0,
               "lc[1]": 0.5, "lc[2]": 0.5, "J[1]": 0.0, "J[2]": 0.0, "q_start[1]": 0.21877461798032186,
               "q_start[2]": 2.599043417629149, "qd_start[1]": -1.0928668105801007, "qd_start[2]": 0.7167322170493268}

    def loop(path, n, steps, h, params, taus):
        md = read_model_description(path)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="plant")
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        for k, v in params.items():
            (f.setBoolean if k == "walking" else f.setReal)([vr[k]], [v])
        f.exitInitializationMode()
        tau_vr = [vr[f"tau[{i}]"] for i in range(2, n + 1)]
        out_vr = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        q_vr = [vr[f"{b}[{i}]"] for b in ("q", "qd") for i in range(1, n + 1)]
        qs, in_step = [], 0.0
        pc = time.perf_counter
        t0 = pc()
        for k in range(steps):
            f.setReal(tau_vr, taus[k])
            a = pc()
            f.doStep(k * h, h)
            in_step += pc() - a
            f.getReal(out_vr)
            qs.append(f.getReal(q_vr))
        dt = pc() - t0
        f.terminate(); f.freeInstance()
        return (dt, in_step), qs

    rng = np.random.default_rng(0)
    taus4 = rng.uniform(-3, 3, (500, 3)).tolist()
    taus2 = [[0.0]] * 1470
    out = {}
    for case, n, steps, h, params, taus in (("pinned4", 4, 500, 1e-3, {}, taus4),
                                            ("walking2", 2, 1470, 1e-2, COMPASS, taus2)):
        res = {}
        for kind in ("python", "native"):
            times, qs = [], None
            for r in range(repeat):
                dt, qs = loop(paths[f"{kind}{n}"], n, steps, h, params, taus)
                times.append(dt)
            res[kind] = {"times": times, "q": qs}
        d = float(np.max(np.abs(np.array(res["python"]["q"]) - np.array(res["native"]["q"]))))
        out[case] = {"steps": steps, "max_dq": d, **{f"{kind}_{what}": [t[j] for t in res[kind]["times"]]
                                                     for kind in ("python", "native")
                                                     for j, what in enumerate(("loop", "dostep"))}}
    print("RESULT " + json.dumps(out))
''')


def build(tmp: Path) -> dict:
    sys.path.insert(0, str(ROOT))
    from orchestrator.builtin import builtin_fmu
    paths = {"python4": str(builtin_fmu("plant", 4)), "python2": str(builtin_fmu("plant", 2))}
    for n in (4, 2):
        out = tmp / f"native{n}.fmu"
        subprocess.run([sys.executable, "-m", "plant_fmu", "build", "--links", str(n), "--native", "--output", str(out)],
                       check=True, capture_output=True, cwd=ROOT)
        paths[f"native{n}"] = str(out)
    return paths


def whole_runs(paths: dict, tmp: Path, repeat: int) -> dict:
    src = (ROOT / "orchestrator" / "default_system.toml").read_text()
    native_cfg = tmp / "native.toml"
    native_cfg.write_text(re.sub(r'\[components\.plant\]\nbuiltin = "plant"\nlinks = 4',
                                 f'[components.plant]\nfmu = "{paths["native4"]}"\nrole = "plant"', src))
    out = {"python": [], "native": []}
    for r in range(repeat):                     # interleaved, so that a change of the machine's load hits both
        for kind, args in (("python", []), ("native", [str(native_cfg)])):
            d = tmp / f"{kind}{r}"
            p = subprocess.run([sys.executable, "-m", "orchestrator", "run", *args, "--out", str(d), "-q", "--no-plots"],
                               capture_output=True, text=True, cwd=tmp)
            if p.returncode != 0:
                raise RuntimeError(f"ga-walker run {' '.join(args)} failed (exit {p.returncode}): {p.stderr[-2000:]}")
            out[kind].append(json.loads((d / "timing.json").read_text())["wall_time"])
    from fmpy.util import read_csv
    import numpy as np
    a, b = read_csv(str(tmp / "python0" / "results.csv")), read_csv(str(tmp / "native0" / "results.csv"))
    out["max_dq"] = max(float(np.max(np.abs(a[c] - b[c]))) for c in a.dtype.names if c.split("[")[0] in ("q", "qd"))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="repetitions, the median is reported (default 5)")
    args = ap.parse_args(argv)
    from _machine import machine_info
    print(machine_info(libraries=False, blas=False))
    with tempfile.TemporaryDirectory(prefix="bench_native_") as tmp:
        tmp = Path(tmp)
        paths = build(tmp)
        p = subprocess.run([sys.executable, "-c", CHILD, json.dumps(paths), str(args.repeat)], capture_output=True,
                           text=True, cwd=tmp)
        if p.returncode != 0:
            print(p.stderr, file=sys.stderr)
            return 1
        alone = json.loads([ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")][-1][7:])
        whole = whole_runs(paths, tmp, args.repeat)
    med = statistics.median
    print(f"\nmedian of {args.repeat}; the plant alone through fmpy, per communication step: fmi2DoStep alone, and "
          f"the master's whole loop (setReal tau, doStep, getReal of the outputs)")
    print(f"{'case':<38} {'':<8} {'pythonfmu':>11} {'native':>11} {'ratio':>7} {'max |dq|':>9}")
    for case, label in (("pinned4", "4-link pinned, 500 x 1 ms"), ("walking2", "compass gait, 1470 x 10 ms, 20 steps")):
        r = alone[case]
        for what in ("dostep", "loop"):
            a, b = med(r[f"python_{what}"]), med(r[f"native_{what}"])
            print(f"{label if what == 'dostep' else '':<38} {what:<8} {a * 1e6 / r['steps']:>8.1f} us "
                  f"{b * 1e6 / r['steps']:>8.2f} us {a / b:>6.1f}x {r['max_dq'] if what == 'dostep' else '':>9.2g}"
                  if what == "dostep" else
                  f"{'':<38} {what:<8} {a * 1e6 / r['steps']:>8.1f} us {b * 1e6 / r['steps']:>8.2f} us {a / b:>6.1f}x")
    a, b = med(whole["python"]), med(whole["native"])
    print(f"\nga-walker run (default scenario, 500 x 1 ms, the controller FMU and the plant), wall time (timing.json)")
    print(f"  pythonfmu plant {a:.3f} s, native plant {b:.3f} s (min {min(whole['python']):.3f}, "
          f"{min(whole['native']):.3f}): {a / b:.2f}x; max |dq| between the two runs {whole['max_dq']:.2g} rad")
    share = 500 * med(alone["pinned4"]["python_dostep"]) / alone["pinned4"]["steps"]
    print(f"  the pythonfmu plant's 500 doSteps take {share:.3f} s ({share / a:.0%} of the run): the run is the "
          f"controller's (its design at initialization and its evaluation) and the master's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
