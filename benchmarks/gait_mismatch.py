"""Is the default knee walker's step periodic through the heel strike?  The map of the mismatch
``qd+ - qd_ref(0)`` over symmetric steps, and the least-squares search for the closest periodic step.

    python benchmarks/gait_mismatch.py            # the map (36 designs) and two searches, ~5-15 min

Prints the figures quoted in docs/walking.md ("Periodic through the impact").
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from controller_fmu.controller import GAController
from controller_fmu.periodic import (DEFAULT_NUMBERS, closest_periodic_step, mismatch_map,
                                     symmetric_knee_step)
from controller_fmu.reference import DesignError
from controller_fmu.scenarios import scenario

from _machine import machine_info


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-search", action="store_true", help="only the map")
    args = ap.parse_args(argv)
    print(machine_info(libraries=False, blas=False))
    sc = scenario(4)
    ch = sc.chain()
    t0 = time.perf_counter()
    rows = mismatch_map(ch, 3, sc.constraints, (0.4, 0.5, 0.6, 0.7), (0.2, 0.25, 0.3), (0.4, 0.5, 0.6))
    print(f"\nmismatch map, default knees (k0 = -0.1 / +0.1, b = 0.1 / 0.2, zero slopes), "
          f"{len(rows)} designs in {time.perf_counter() - t0:.0f} s")
    print(f"{'T':>5} {'q1_0':>5} {'a':>5}  {'max|dqd|':>9} {'H+/H0':>6} {'vx+/vx0':>7} {'Lx/Ly':>6}  status")
    for r in rows:
        if r["status"] != "ok":
            print(f"{r['T']:5.2f} {r['q1_0']:5.2f} {r['hip_half']:5.2f}  {'':>9} {'':>6} {'':>7} {'':>6}  "
                  f"{r['status']}: {r['message'][:60]}")
            continue
        print(f"{r['T']:5.2f} {r['q1_0']:5.2f} {r['hip_half']:5.2f}  {r['rate_residual']:9.3f} "
              f"{r['H_plus'] / r['H_start']:6.3f} {r['vx_plus'] / r['vx_start']:7.3f} "
              f"{r['impulse'][0] / r['impulse'][1]:6.3f}  ok")
    if args.no_search:
        return 0
    bounds = dict(T=(0.3, 0.9), q1_0=(0.05, 0.45), hip_half=(0.2, 0.7), s2=(-5, 5), s4=(-5, 5),
                  b4=(0.0, 0.5), e4=(-8, 8))
    starts = [dict(T=0.5, q1_0=0.25, hip_half=0.5, s2=-0.425, s4=-1.647),
              dict(T=0.5, q1_0=0.22, hip_half=0.5, s2=-0.5, s4=-1.6, e4=0.0)]
    for x0 in starts:
        t0 = time.perf_counter()
        res = closest_periodic_step(ch, x0, {k: bounds[k] for k in x0}, clearance=0.0)
        x = dict(zip(res.names, np.round(res.x, 5)))
        print(f"\nsearch from {x0}: {res.evaluations} designs, {time.perf_counter() - t0:.0f} s")
        print(f"  best {x}")
        print(f"  qd+ - qd_ref(0) = {np.round(res.residual[:-1], 4).tolist()} rad/s "
              f"(max {res.rate_residual:.3g})")
        # how robust is that design? redesign it with its numbers rounded to 1e-5
        d = dict(DEFAULT_NUMBERS)
        d.update({k: float(v) for k, v in x.items()})
        try:
            step, cons = symmetric_knee_step(**d)
            GAController(ch, 3, cons, step)
            print("  the design with its numbers rounded to 1e-5 exists")
        except (DesignError, ValueError) as exc:
            print(f"  the design with its numbers rounded to 1e-5 fails: {str(exc)[:160]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
