"""Gait report of the walking design (issue 12): what the targets ask, measured in one run.

    python benchmarks/walking_gait.py [--steps 20] [--h 1e-3]

Prints, for the 4-link knee walker's walking design (controller_fmu.scenarios.walking_parameters, the
phase-indexed law) on flat ground:

* the zero dynamics' prediction (controller_fmu.periodic.zero_dynamics_gait): the fraction delta of
  angular momentum the heel strike keeps, the gain per step, the fixed point xi2+ and the slope delta^2;
* a walk of --steps heel strikes (the library's loop, the same numbers as the two FMUs) from the
  reference's start plus the default perturbation: steps walked, mean speed, step length, peak torque,
  least vertical ground force and largest friction ratio of the model's stance-foot force, and the
  post-impact error to the fixed point step by step (its shrink over the first five steps);
* the fixed point of the closed-loop step map, its residual and eigenvalues (max |lambda|), with and
  without the step-to-step control;
* the same walk with the time-indexed sampled-data LQR on the same reference, from the reference's own
  pace (it walks too, at T a step).

Timings are not the point here; the figures are deterministic.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from controller_fmu.periodic import biped_of, zero_dynamics_gait
from controller_fmu.runtime import DesignCache, default_parameters, design_controller
from controller_fmu.scenarios import walking_parameters, walking_scenario
from controller_fmu.walk import find_closed_loop_gait, walk
from plant_fmu.contact import ground_force


def params(**extra):
    p = default_parameters(4)
    p.update(walking_parameters())
    p.update(extra)
    return p


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--h", type=float, default=1e-3)
    args = ap.parse_args(argv)
    sc = walking_scenario()
    chain = sc.chain()
    bp = biped_of(chain)
    law = design_controller(params(), 4)
    zd = zero_dynamics_gait(law.ctrl)
    print("zero dynamics of the path: delta = %.4f, gain = %.3f kg2 m4/s2, dip = %.3f, xi2+ = %.4f kg m2/s, "
          "margin = %.3f, slope delta^2 = %.4f" % (zd.delta, zd.gain, zd.dip, zd.xi2_plus, zd.margin, zd.eigenvalue))

    cache = DesignCache()
    q0, qd0 = law.reference(0.0)
    g = sc.ga_joint
    dq = np.full(4, sc.dq_constraints)
    dq[0], dq[g - 1] = sc.dq1, sc.dq_ga
    t0 = time.perf_counter()
    r = walk(params(), 4, bp, steps=args.steps, h=args.h, q0=q0 + dq, qd0=qd0, t_max=3.0 * args.steps, cache=cache)
    wall = time.perf_counter() - t0
    print(f"walk: {r.message} (status {r.status}, {wall:.1f} s wall)")
    ok = np.isfinite(r.tau).all(axis=1)
    F = np.array([ground_force(chain, r.q[k], r.qd[k], r.tau[k]) for k in np.nonzero(ok)[0]])
    L = [float(i.new_stance_foot[0]) for _, i in r.impacts]
    dist = float(np.sum(L))
    print(f"  steps {len(r.impacts)}, distance {dist:.3f} m, mean speed {dist / r.t[-1]:.3f} m/s, "
          f"step length {np.mean(L):.4f} m, peak torque {np.abs(r.tau[ok]).max():.1f} N m")
    print(f"  model stance-foot force: min F_y {F[:, 1].min():.1f} N, max |F_x|/F_y "
          f"{np.max(np.abs(F[:, 0]) / F[:, 1]):.3f}")
    z = np.array([np.concatenate([i.q_plus, i.qd_plus]) for _, i in r.impacts])

    gait = find_closed_loop_gait(params(), 4, bp, z[-1], h=args.h, tol=1e-8, max_iter=40, fd_step=1e-5,
                                 cache=cache)
    err = np.max(np.abs(z - gait.z), axis=1)
    print("  post-impact error to the fixed point, step by step:", " ".join(f"{e:.2e}" for e in err[:10]))
    if len(err) > 6:
        # the first step starts at the start time, not at an impact (no blend, no speed control): the
        # shrink counts from the second heel strike, the end of the first step that starts at an impact
        print(f"  shrink over five steps from the second heel strike (2 -> 7): {err[1] / err[6]:.1f}x")
    print(f"step map (stride_gain = 0.8): {gait.message}, residual {gait.residual:.2e}, period {gait.period:.4f} s, "
          f"length {gait.length:.4f} m, peak torque {gait.peak_torque:.1f} N m")
    print("  eigenvalues:", " ".join(f"{abs(v):.4f}" for v in gait.eigenvalues[:4]),
          f"-> max |lambda| = {gait.max_abs_eigenvalue:.4f} ({'stable' if gait.stable else 'unstable'})")
    g0 = find_closed_loop_gait(params(stride_gain=0.0), 4, bp, gait.z, h=args.h, tol=1e-8, max_iter=60,
                               fd_step=1e-5, cache=cache)
    print(f"step map without step-to-step control: max |lambda| = {g0.max_abs_eigenvalue:.4f} "
          f"(delta^2 = {zd.eigenvalue:.4f}), residual {g0.residual:.2e}")

    lq = design_controller(params(law=1), 4)
    a0, b0 = lq.reference(0.0)                  # the reference's own pace: the LQR is time-indexed
    rl = walk(params(law=1), 4, bp, steps=args.steps, h=args.h, q0=a0 + dq, qd0=b0, t_max=3.0 * args.steps,
              cache=cache)
    okl = np.isfinite(rl.tau).all(axis=1)
    Ll = [float(i.new_stance_foot[0]) for _, i in rl.impacts]
    Hl = [bp.angular_momentum(i.q_plus, i.qd_plus, (0.0, 0.0)) for _, i in rl.impacts]
    print(f"sampled-data LQR (time-indexed) on the same reference: {rl.message}; "
          f"mean speed {np.sum(Ll) / rl.t[-1]:.3f} m/s, peak torque {np.abs(rl.tau[okl]).max():.1f} N m; "
          f"post-impact xi2: " + " ".join(f"{h:.3f}" for h in Hl[:6]) + " ... " + " ".join(f"{h:.3f}" for h in Hl[-2:]))


if __name__ == "__main__":
    main()
