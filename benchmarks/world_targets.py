"""The default walker in the world (issue "Walking in the world"): slopes the controller is not told, plant masses,
inertias and centres of mass that are not its model, pushes at the hip, rough ground, other communication steps.

    python benchmarks/world_targets.py [--steps 10] [--cases slope,mass,push,terrain,h] [--json rows.json]

Every case is the library's Gauss-Seidel loop of the two FMUs' cores (controller_fmu.walk: the same numbers as the
FMUs, tests/test_walk_loop.py) on the walker of `ga-walker walk` (the shipped links4_robust and its gait set, 0.8
m/s; `--gait` another, `--no-set` its main gait alone), started 4 % slow as `ga-walker walk` starts it; the
controller is the walk's (gait.toml's parameters) and is told nothing.  A push is the plant's own input ``F_ext_x``
(30 N for 0.1 s, 3 N s) at a fraction of the step after the fifth heel strike (14 strikes then).  Rough ground is the
plant's ``terrain_spread`` with a seed.  Prints one line per case: steps walked, the steady speed (from the third
heel strike), peak torque, the largest friction ratio (ground force and heel strikes), the lowest normal force and,
after a push, the steps until the speed is back within 5 % of the gait's.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np


def _walker(slope=0.0, mass=(1.0, 1.0), inertia=1.0, lc=1.0, terrain=None):
    from plant_fmu.terrain import Terrain
    from plant_fmu.walking import Biped
    m = np.array([2.0, 4.0, 4.0, 2.0]) * np.array([mass[0], mass[1], mass[1], mass[0]])
    l = np.array([0.5] * 4)
    J = m * l ** 2 / 12.0 * inertia
    # lc of the stance leg from the foot, of the swing leg from the hip: symmetric legs keep lc[i] = l - lc[n+1-i]
    c = 0.25 * lc
    lcv = np.array([c, c, 0.5 - c, 0.5 - c])
    tr = Terrain(*terrain) if terrain else None
    return Biped(m, l, lcv, J, 9.81, slope=slope, mu=0.8, terrain=tr)


def run_case(design, steps, h=1e-3, push=None, overrides=None, members=(), **walker):
    """One walk; ``push = (fraction of the step, F_x [N], duration [s])`` after the fifth heel strike; ``members``:
    design summaries of the controller's gait set (the main gait ``design``'s further gaits for other slopes)."""
    from controller_fmu.gait_cli import gait_system
    from controller_fmu.gait_design import GaitDesign
    from controller_fmu.runtime import ControllerCore, default_parameters
    from controller_fmu.walk import _exchange, plant_for

    des = GaitDesign.from_summary(design)
    sysd = gait_system(des, h, [GaitDesign.from_summary(m) for m in members])
    p = default_parameters(4)
    p.update(sysd["controller"])
    p.update(overrides or {})
    b = _walker(**walker)
    core = ControllerCore(p, 4)
    q0 = np.array(design["start_posture"])
    qd0 = np.array(design["start_rates"])
    qd0[0] *= 1.0 + sysd["perturbation"]["qd[1]"] / qd0[0]
    plant = plant_for(b, q0, qd0)
    T = design["step_period"]
    v_gait = design["speed"]
    K = int(math.ceil(3.0 * steps * T / h))
    peak = fr = 0.0
    fn_min = math.inf
    imp_t, sx = [], []
    msg = ""
    push_t = None
    for kk in range(K):
        t = kk * h
        if plant.steps >= steps:
            break
        if push is not None and push_t is None and plant.steps >= 5:
            push_t = plant.walk.t_impact + push[0] * T
        f = None
        if push_t is not None and push_t - 1e-9 <= t < push_t + push[2] - 1e-9:
            f = (push[1], 0.0)
        try:
            before = plant.steps
            tau = _exchange(core, plant)
            core.advance(t, h)
            plant.advance(t, h, tau, f)
        except Exception as exc:          # a fall, an invalid heel strike: the case's result
            msg = f"stopped at t = {t:.3g} s after {plant.steps} heel strikes: {str(exc)[:110]}"
            break
        peak = max(peak, float(np.max(np.abs(tau))))
        F = plant.grf
        # the continuous ground force (a communication step that holds a heel strike averages its impulse in)
        if plant.steps == before and imp_t and t + h - imp_t[-1] > 2 * h:
            nrm = b.normal
            fnv = float(np.dot(F, nrm))
            ftv = float(np.dot(F, b.tangent))
            fn_min = min(fn_min, fnv)
            if fnv > 0:
                fr = max(fr, abs(ftv) / fnv)
        if plant.steps > before:
            imp_t.append(plant.walk.t_impact)
            sx.append(float(plant.walk.stance[0]))
            fr = max(fr, plant.walk.friction_ratio)
    out = {"steps": plant.steps, "peak_torque": round(peak, 1), "friction": round(fr, 3),
           "min_normal": None if not math.isfinite(fn_min) else round(fn_min, 1), "message": msg or "ok"}
    if len(sx) >= 5:
        out["speed"] = round((sx[-1] - sx[2]) / (imp_t[-1] - imp_t[2]), 3)
    if push is not None and len(sx) > 6:
        v = np.diff(sx) / np.diff(imp_t)
        rec = None
        for i in range(5, v.size):
            if np.all(np.abs(v[i:] - v_gait) <= 0.05 * v_gait):
                rec = i - 5 + 1
                break
        out["recovered_after_steps"] = rec
    return out


CASES = {
    "slope": [dict(name=f"slope {s:+.2f} rad, not told", slope=s) for s in (-0.05, -0.04, -0.03, -0.02, -0.01, 0.01, 0.02,
                                                                              0.03, 0.04, 0.05)],
    "mass": [dict(name=f"masses x{a}/{b} (shins/thighs)", mass=(a, b)) for a, b in ((0.9, 0.9), (1.1, 1.1), (1.1, 0.9), (0.9, 1.1))]
            + [dict(name=f"inertias x{a}", inertia=a) for a in (0.9, 1.1)] + [dict(name=f"lc x{a}", lc=a) for a in (0.95, 1.05)],
    "push": [dict(name=f"push {F:+.0f} N x 0.1 s at {int(100 * f)} % of a step", push=(f, F, 0.1))
             for F in (30.0, -30.0) for f in (0.1, 0.3, 0.5, 0.7, 0.9)],
    "terrain": [dict(name=f"footholds within +-{1000 * s:g} mm, seed {k}", terrain=(s, k)) for s in (0.005, 0.01) for k in (1, 2, 3)],
    "h": [dict(name="h = 5 ms", h=5e-3), dict(name="h = 5 ms, slope +0.05", h=5e-3, slope=0.05),
          dict(name="h = 5 ms, slope -0.05", h=5e-3, slope=-0.05)],
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--cases", default=",".join(CASES), help=f"groups of cases, from {','.join(CASES)}")
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--gait", default="links4_robust",
                    help="a shipped gait (controller_fmu/gaits; default links4_robust, the walker of `ga-walker walk`, "
                         "with its gait set) or a design.json")
    ap.add_argument("--with", dest="members", action="append", default=[], metavar="DESIGN.json",
                    help="a further gait of the set (repeatable; default: the shipped gait's own set)")
    ap.add_argument("--no-set", action="store_true", help="the main gait alone (no gait set)")
    args = ap.parse_args(argv)
    from controller_fmu.gait_library import gait_set_of, library_gaits
    lib = library_gaits()
    design = lib[args.gait] if args.gait in lib else json.load(open(args.gait))
    members = [json.load(open(f)) for f in args.members] or (gait_set_of(args.gait) if args.gait in lib else [])
    if args.no_set:
        members = []
    rows = []
    for group in args.cases.split(","):
        if group not in CASES:
            ap.error(f"--cases: unknown group {group!r}; choose from {', '.join(CASES)}")
        for c in CASES[group]:
            c = dict(c)
            name = c.pop("name")
            # a push comes after the fifth strike: 14 strikes show whether the speed is back within 5 steps
            steps = 20 if group == "terrain" else (max(args.steps, 14) if group == "push" else args.steps)
            r = run_case(design, steps, members=members, **c)
            r["case"] = name
            rows.append(r)
            ok = r["steps"] >= steps
            extra = f", back within 5 % after {r['recovered_after_steps']} steps" if "recovered_after_steps" in r else ""
            print(f"{name:>42}: {'walks' if ok else 'FAILS'} {r['steps']:2d}/{steps}, speed {r.get('speed')} m/s, "
                  f"peak {r['peak_torque']} N m, friction {r['friction']}, min normal {r['min_normal']} N{extra}"
                  f"{'' if ok else '; ' + r['message']}", flush=True)
    if args.json:
        json.dump(rows, open(args.json, "w"), indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
