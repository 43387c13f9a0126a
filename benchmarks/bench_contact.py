"""Is the step physically possible? The stance foot's ground reaction force for both tracking laws.

Run: ``python benchmarks/bench_contact.py [--step 1e-3] [--scale 2] [--out DIR]``

Issue 17's targets, measured through the FMUs (the orchestrator's default 4-link system, the
project's controller and plant FMUs, Gauss-Seidel, T = 0.5 s) from ``--scale`` times the default
perturbation (every entry of ``[initialization.perturbation]`` scaled):

* the default law (the sampled-data LQR, ``controller.law = 1``, with its contact bound
  ``lqr_mu = 0.55``): ``grf_y > 0`` and friction ratio ``<= 0.6`` over the whole step;
* the same LQR without the bound (``controller.lqr_mu = 0``) and the paper's Theorem 3 law
  (``controller.law = 0``), reported side by side (not targets).

The plant's ``grf_x``, ``grf_y`` and ``friction_ratio`` are the mean ground force over each
communication step (momentum change / h + M g); the figures come from
``orchestrator.results.contact_metrics`` (the first recorded point, before any step, left out).
The plant runs with ``contact_check = 1`` (warn), so a violating law still runs to the end.
The bounded LQR with the plant's masses and inertias x0.9 and x1.1 (the bound uses the controller's
model) closes the table, also not a target.  With ``--out DIR`` the results and pictures of the runs are
written to ``DIR/law1``, ``DIR/law1_unbounded``, ``DIR/law0``, ``DIR/law1_plant0.9``, ``DIR/law1_plant1.1``.
Nothing is asserted: the figures are printed.
"""
from __future__ import annotations

import argparse
import copy
import sys

TARGET_RATIO = 0.6


def run(law: int, h: float, scale: float, out=None, extra=None):
    import numpy as np
    import orchestrator
    from orchestrator.config import builtin_config
    from orchestrator.results import contact_metrics

    cfg = copy.deepcopy(builtin_config(4, stop_time=0.5))
    cfg.initialization.perturbation = {k: scale * v for k, v in cfg.initialization.perturbation.items()}
    res = orchestrator.simulate(cfg, step_size=h, stop_time=0.5, ordering="gauss-seidel",
                                parameters={"controller.law": law, "plant.contact_check": 1, **(extra or {})},
                                out=out, plots=out is not None, gif=False)
    m = contact_metrics(res)
    fx, fy = np.asarray(res["grf_x"]), np.asarray(res["grf_y"])
    t = np.asarray(res.time)
    k = int(np.argmin(fy[1:])) + 1
    taus = np.array([np.asarray(res[f"tau[{j}]"]) for j in range(2, 5)])
    err = max(abs(float(res[f"q[{i}]"][-1]) - float(res[f"q_ref[{i}]"][-1])) for i in range(1, 5))
    return {"law": law, "bounded": law == 1 and (extra or {}).get("controller.lqr_mu", 1.0) != 0.0,
            "nominal": not extra, "status": res.status, "message": res.message,
            "t_end": float(t[-1]), "err_T": err,
            "first_step": (float(fx[1]), float(fy[1])), "min_grf_y": m["min_grf_y"], "t_min_grf_y": float(t[k]),
            "max_friction_ratio": m["max_friction_ratio"], "share": m["contact_violation_share"],
            "mu": m["contact_mu"], "tau_peak": float(np.max(np.abs(taus))),
            "max_grf_y": float(np.max(fy[1:])), "max_abs_grf_x": float(np.max(np.abs(fx[1:])))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=1e-3, help="communication step h [s] (default 1e-3)")
    ap.add_argument("--scale", type=float, default=2.0, help="times the default perturbation (default 2)")
    ap.add_argument("--out", default=None, help="write results and pictures of both runs here")
    args = ap.parse_args(argv)
    from plant_fmu.mechanics import default_parameters
    chain = default_parameters(4)

    def plant_scaled(f):
        d = {f"plant.m[{i}]": chain["m"][i - 1] * f for i in range(1, 5)}
        d.update({f"plant.J[{i}]": chain["J"][i - 1] * f for i in range(1, 5)})
        return d

    rows = []
    for law, extra, name in ((1, None, "law1"), (1, {"controller.lqr_mu": 0.0}, "law1_unbounded"), (0, None, "law0"),
                             (1, plant_scaled(0.9), "law1_plant0.9"), (1, plant_scaled(1.1), "law1_plant1.1")):
        out = None if args.out is None else f"{args.out}/{name}"
        rows.append(run(law, args.step, args.scale, out, extra))
        rows[-1]["name"] = name
    print(f"4-link default system, {args.scale:g} x the default perturbation, h = {args.step:g} s, Gauss-Seidel, "
          f"through the FMUs; grf = mean over each step")
    print(f"target (law 1): grf_y > 0 and friction ratio <= {TARGET_RATIO} over the whole step")
    head = (f"{'law':<26} {'status':<10} {'min grf_y [N]':>14} {'at t [s]':>9} {'max ratio':>10} "
            f"{'violated':>9} {'max|grf_x|':>11} {'max grf_y':>10} {'grf on [0,h] (x, y) [N]':>26} "
            f"{'peak|tau|':>10} {'err@T':>8}  target")
    print(head)
    print("-" * len(head))
    for r in rows:
        name = {"law1": "1 LQR (default, bounded)", "law1_unbounded": "1 LQR, lqr_mu = 0", "law0": "0 paper's Theorem 3",
                "law1_plant0.9": "1 LQR, plant m, J x0.9", "law1_plant1.1": "1 LQR, plant m, J x1.1"}[r["name"]]
        status = {0: "completed", 1: "guard", -1: "failed"}.get(r["status"], r["status"])
        ratio = "n/a" if r["max_friction_ratio"] is None else f"{r['max_friction_ratio']:.4f}"
        ok = r["status"] == 0 and r["min_grf_y"] > 0 and r["share"] == 0 and (
            r["max_friction_ratio"] is not None and r["max_friction_ratio"] <= TARGET_RATIO)
        verdict = ("pass" if ok else "FAIL") if r["bounded"] and r["nominal"] else ("(report)" if not ok else "(met)")
        fs = f"({r['first_step'][0]:+.1f}, {r['first_step'][1]:+.1f})"
        print(f"{name:<26} {status:<10} {r['min_grf_y']:>+14.2f} {r['t_min_grf_y']:>9.3f} {ratio:>10} "
              f"{100 * r['share']:>8.2f}% {r['max_abs_grf_x']:>11.1f} {r['max_grf_y']:>10.1f} {fs:>26} "
              f"{r['tau_peak']:>10.1f} {r['err_T'] * 1e3:>6.2f}mr  {verdict}")
    print(f"(violated: share of the step's time in lift-off or slip at mu = {rows[0]['mu']:g}; max ratio over "
          f"the steps where the ground pushes; err@T = max |q - q_ref| at T in mrad; M g = 117.72 N)")
    for r in rows:
        if r["status"] != 0:
            print(f"law {r['law']}: {r['message']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
