"""The sampled-data LQR outer law: design time and per-step cost against the Theorem 3 law.

Run: ``python benchmarks/bench_lqr.py [--repeat R] [--calls-repeat C] [--no-blas-compare]``

Prints, from one run on one machine:

(a) design time (median of ``R`` repetitions, each on a freshly designed controller) for the
    default 4-link scenario and for ``generic_scenario(10)``, h = 1, 2, 5 ms, split into the
    GAController design (``scenario.controller()``: reference, checks, gains) and the LQR design
    on top (``SampledLQR(ctrl, h).design_time``: linearization along the grid, one ``expm`` per
    period, Riccati).  Targets: total <= 1 s (n = 4, h = 1 ms), <= 3 s (n = 10, h = 1 ms).
    The design leans on small dense LAPACK/BLAS calls (``scipy.linalg.expm`` of a
    (3n-1) x (3n-1) matrix per period), whose speed depends a lot on the BLAS thread count on a
    loaded 2-core machine; unless ``--no-blas-compare``, part (a) is repeated in a child process
    with ``OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=MKL_NUM_THREADS=1`` and both columns are printed.
(b) per-step cost of the law: ``ctrl._evaluate(t, q, qd)`` (Theorem 3) against
    ``SampledLQR(ctrl, 1e-3)._evaluate(t, q, qd)`` on the states of a perturbed closed-loop run
    (the LQR loop, sample-and-hold at 1 ms, twice the default perturbation, nominal plant):
    every state of the run is evaluated once per repetition, both laws alternately, ``C``
    repetitions; median microseconds per call and the ratio LQR / Theorem 3 measured in the
    same run.  Target: the LQR law's cost at or below today's ~35 us (ratio close to 1).  For the
    breakdown: the torque map with the virtual input given (no outer law), so that the difference
    to each law is the outer law's own cost.

``--busy-cores K`` keeps K cores busy during part (a) (K child processes spinning), to reproduce
what a loaded shared machine does to the design.  Nothing is asserted (the machine is shared): the
figures are printed.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _machine import machine_info

H_LIST = (1e-3, 2e-3, 5e-3)
BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _scenario(n: int):
    from controller_fmu.scenarios import default_scenario, generic_scenario
    return default_scenario() if n == 4 else generic_scenario(n)


# ---------------------------------------------------------------------------- (a) design time
def design_times(ns, repeat: int) -> dict:
    """{(n, h): {"ctrl": median s, "lqr": median s, "total": median s, "all": [...]}}."""
    from controller_fmu.sampled import SampledLQR
    out = {}
    for n in ns:
        sc = _scenario(n)
        sc.controller()                                  # warm-up (imports, code generation)
        for h in H_LIST:
            ctrl_t, lqr_t, tot = [], [], []
            for _ in range(repeat):
                t0 = time.perf_counter()
                ctrl = sc.controller()
                t1 = time.perf_counter()
                lqr = SampledLQR(ctrl, h)
                t2 = time.perf_counter()
                ctrl_t.append(t1 - t0)
                lqr_t.append(lqr.design_time)
                tot.append(t2 - t0)
            out[f"{n},{h}"] = {"ctrl": statistics.median(ctrl_t), "lqr": statistics.median(lqr_t),
                               "total": statistics.median(tot), "lqr_all": lqr_t, "periods": lqr.N,
                               "name": sc.name}
    return out


def _design_child(ns, repeat: int, threads: int) -> dict | None:
    env = dict(os.environ, **{k: str(threads) for k in BLAS_VARS})
    cmd = [sys.executable, str(Path(__file__).resolve()), "--design-worker", "--repeat", str(repeat),
           "--links", *map(str, ns)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600)
    if proc.returncode != 0:
        print(proc.stderr[-2000:], file=sys.stderr)
        return None
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------- (b) per-step cost
def per_step_cost(n: int, calls_repeat: int, h: float = 1e-3, scale: float = 2.0) -> dict:
    import numpy as np
    from controller_fmu.closed_loop import simulate
    from controller_fmu.sampled import SampledLQR

    sc = _scenario(n)
    ctrl = sc.controller()
    lqr = SampledLQR(ctrl, h)
    q0, qd0 = sc.initial_state(ctrl, scale=scale)
    run = simulate(lqr, sc.chain(), q0, qd0, ctrl.T, h=h)
    states = [(float(t), np.array(q), np.array(qd)) for t, q, qd in zip(run.t, run.q, run.qd) if t <= ctrl.T]
    err_T = float(np.max(np.abs(run.q[-1] - run.q_ref[-1])))
    # the two laws on the same states (plain calls, as the FMU's core makes them)
    f_t3, f_lqr = ctrl._evaluate, lqr._evaluate

    def sweep(f):
        t0 = time.perf_counter()
        for t, q, qd in states:
            f(t, q, qd)
        return (time.perf_counter() - t0) / len(states)

    sweep(f_t3)
    sweep(f_lqr)                                          # warm-up
    t3, lq, ratios = [], [], []
    for _ in range(calls_repeat):
        a = sweep(f_t3)
        b = sweep(f_lqr)
        t3.append(a)
        lq.append(b)
        ratios.append(b / a)
    # the torque map alone: the Theorem 1 map with the virtual input given (no outer law at all)
    def sweep_given():
        t0 = time.perf_counter()
        for t, q, qd in states:
            ctrl._evaluate(t, q, qd, 0.0)
        return (time.perf_counter() - t0) / len(states)

    given = statistics.median(sweep_given() for _ in range(max(3, calls_repeat // 3)))
    return {"n": n, "states": len(states), "t3": statistics.median(t3), "lqr": statistics.median(lq),
            "ratio_of_medians": statistics.median(lq) / statistics.median(t3),
            "median_ratio": statistics.median(ratios), "min_t3": min(t3), "min_lqr": min(lq),
            "given": given, "err_T": err_T, "run_status": run.message}


# ---------------------------------------------------------------------------- main
def _machine() -> str:
    return machine_info()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="repetitions of each design (median; default 5)")
    ap.add_argument("--calls-repeat", type=int, default=15,
                    help="sweeps over the run's states per law for the per-step cost (default 15)")
    ap.add_argument("--links", type=int, nargs="+", default=[4, 10], help="n for the design times (default 4 10)")
    ap.add_argument("--cost-links", type=int, nargs="+", default=[4, 10],
                    help="n for the per-step cost (default 4 10)")
    ap.add_argument("--busy-cores", type=int, default=0, metavar="K",
                    help="keep K cores busy (K child processes spinning in a Python loop) during part (a), "
                         "to reproduce a loaded machine (default 0)")
    ap.add_argument("--no-blas-compare", action="store_true",
                    help="skip the child process with single-threaded BLAS for part (a)")
    ap.add_argument("--blas-threads", type=int, help="set the BLAS thread variables before numpy is imported")
    ap.add_argument("--design-worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.blas_threads is not None:
        for k in BLAS_VARS:
            os.environ[k] = str(args.blas_threads)
    if args.design_worker:
        print(json.dumps(design_times(args.links, args.repeat)))
        return 0

    print("machine:\n  " + _machine().replace("\n", "\n  "))
    print(f"command: python benchmarks/bench_lqr.py {' '.join(argv if argv is not None else sys.argv[1:])}")
    print()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(max(0, args.busy_cores))]
    if hogs:
        time.sleep(0.5)
        print(f"part (a) with {len(hogs)} core(s) kept busy (child processes "
              f"{', '.join(str(h.pid) for h in hogs)} spinning)")
    try:
        here = design_times(args.links, args.repeat)
        single = None if args.no_blas_compare else _design_child(args.links, args.repeat, 1)
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    env_label = ",".join(f"{k}={os.environ[k]}" for k in BLAS_VARS if k in os.environ) or "BLAS default threads"
    print(f"(a) design time, median of {args.repeat} [s]   (this process: {env_label}"
          + ("; right: child process with 1 BLAS thread)" if single else ")"))
    hdr = f"  {'n':>2s} {'h[ms]':>5s} {'periods':>7s} {'controller':>10s} {'LQR':>7s} {'total':>7s}"
    if single:
        hdr += f"   | 1 thread: {'controller':>10s} {'LQR':>7s} {'total':>7s}"
    print(hdr + "   target")
    for key, d in here.items():
        n, h = key.split(",")
        n, h = int(n), float(h)
        line = f"  {n:>2d} {h * 1e3:>5g} {d['periods']:>7d} {d['ctrl']:10.3f} {d['lqr']:7.3f} {d['total']:7.3f}"
        if single:
            s = single[key]
            line += f"   |           {s['ctrl']:10.3f} {s['lqr']:7.3f} {s['total']:7.3f}"
        target = {4: 1.0, 10: 3.0}.get(n) if h == 1e-3 else None
        if target is not None:
            verdict = "pass" if d["total"] <= target else "FAIL"
            line += f"   <= {target:g} s: {verdict}"
            if single:
                line += f" (1 thread: {'pass' if single[key]['total'] <= target else 'FAIL'})"
        print(line)
    spread = {k: (min(d["lqr_all"]), max(d["lqr_all"])) for k, d in here.items()}
    print("  LQR design min..max over the repetitions [s]: "
          + ", ".join(f"n={k.split(',')[0]} h={float(k.split(',')[1]) * 1e3:g}ms {a:.3f}..{b:.3f}"
                      for k, (a, b) in spread.items()))
    print()
    for n in args.cost_links:
        c = per_step_cost(n, args.calls_repeat)
        print(f"(b) per-step cost, n = {n}: {c['states']} states of the LQR closed loop (h = 1 ms, 2x the "
              f"default perturbation; max |q - q_ref| at T = {c['err_T']:.2e} rad), {args.calls_repeat} sweeps "
              f"per law, alternating")
        print(f"  Theorem 3 law  ctrl._evaluate:                 median {c['t3'] * 1e6:6.1f} us/call "
              f"(min {c['min_t3'] * 1e6:.1f})")
        print(f"  sampled-data LQR  SampledLQR(ctrl, 1e-3)._evaluate: median {c['lqr'] * 1e6:6.1f} us/call "
              f"(min {c['min_lqr'] * 1e6:.1f})")
        print(f"  the torque map with w given (no outer law):         median {c['given'] * 1e6:6.1f} us/call")
        print(f"  ratio LQR / Theorem 3: {c['ratio_of_medians']:.2f} (of the medians), "
              f"{c['median_ratio']:.2f} (median of the per-sweep ratios)")
        if n == 4:
            tgt = 35.0
            print(f"  target (n = 4): LQR law <= ~{tgt:g} us/call, ratio ~1: "
                  f"{'pass' if c['lqr'] * 1e6 <= tgt else 'FAIL'} ({c['lqr'] * 1e6:.1f} us, ratio "
                  f"{c['ratio_of_medians']:.2f})")
        else:
            print(f"  (no absolute target for n = {n}; ratio {c['ratio_of_medians']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
