"""A designed gait off its design point (docs/gait_design.md, "Off the design point"): a plant that is not the
controller's model, slopes the controller is not told, pushes, other communication steps.

    python benchmarks/gait_robustness.py [--gait links4_default] [--steps 20]

Every case is the library's Gauss-Seidel loop of the two FMUs' cores (controller_fmu.walk: the same numbers as the
FMUs, tests/test_walk_loop.py), h = 1 ms unless said, from the gait's start 3 % slower (as `ga-walker walk`).  A
push is an impulse P [N s] on the hip at t_push (the stance foot held): ``qd += D(q)^-1 J_hip(q)^T P``.
Prints one line per case: steps walked, the steady speed and step time, peak torque, the swing foot's lowest
clearance from 20 % to 80 % of the steps, scuffs, and the reason a walk ended early.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass

import numpy as np


@dataclass
class Case:
    name: str
    mass: tuple = (1.0, 1.0)          # scale of (shins or outer links, thighs or inner links)
    slope: float = 0.0
    push: tuple = None                # (t, Px, Py)
    h: float = 1e-3


CASES = [
    Case("design point"),
    Case("all masses x0.9", mass=(0.9, 0.9)), Case("all masses x1.1", mass=(1.1, 1.1)),
    Case("shins x1.1, thighs x0.9", mass=(1.1, 0.9)), Case("shins x0.9, thighs x1.1", mass=(0.9, 1.1)),
    Case("slope +0.02 rad (downhill), not told", slope=0.02), Case("slope -0.02 rad (uphill), not told", slope=-0.02),
    Case("slope +0.05 rad, not told", slope=0.05), Case("slope -0.05 rad, not told", slope=-0.05),
    Case("push +2 N s forward at 3 s", push=(3.0, 2.0, 0.0)), Case("push -2 N s backward at 3 s", push=(3.0, -2.0, 0.0)),
    Case("push +5 N s forward at 3 s", push=(3.0, 5.0, 0.0)), Case("push -5 N s backward at 3 s", push=(3.0, -5.0, 0.0)),
    Case("push +10 N s forward at 3 s", push=(3.0, 10.0, 0.0)),
    Case("h = 2 ms", h=2e-3), Case("h = 5 ms", h=5e-3),
]


def hip_jacobian(chain, q):
    k = chain.n // 2
    th = np.cumsum(q)
    l = chain.l
    J = np.zeros((2, chain.n))
    for j in range(k):
        for a in range(j, k):
            J[0, j] += -l[a] * math.cos(th[a])
            J[1, j] += -l[a] * math.sin(th[a])
    return J


def run_case(design: dict, case: Case, steps: int):
    from controller_fmu.gait_cli import gait_system
    from controller_fmu.gait_design import GaitDesign
    from controller_fmu.runtime import ControllerCore, ControllerStepError, default_parameters
    from controller_fmu.walk import _exchange, plant_for
    from plant_fmu.simulate import PlantStepError
    from plant_fmu.walking import Biped

    des = GaitDesign.from_summary(design)
    sysd = gait_system(des, case.h)
    n = sysd["n"]
    p = default_parameters(n)
    p.update(sysd["controller"])
    pl = sysd["plant"]
    k = n // 2
    scale = [case.mass[0] if (i < k - 1 or i > k) or n == 2 else case.mass[1] for i in range(n)]
    if n == 2:
        scale = [case.mass[0]] * 2
    m = [pl[f"m[{i}]"] * scale[i - 1] for i in range(1, n + 1)]
    J = [pl[f"J[{i}]"] * scale[i - 1] for i in range(1, n + 1)]
    b = Biped(m, [pl[f"l[{i}]"] for i in range(1, n + 1)], [pl[f"lc[{i}]"] for i in range(1, n + 1)], J, pl["g"],
              slope=case.slope, mu=pl["mu"])
    core = ControllerCore(p, n)
    q0 = np.array(design["start_posture"])
    qd0 = np.array(design["start_rates"])
    qd0[0] *= 0.97
    plant = plant_for(b, q0, qd0)
    T = design["step_period"]
    K = int(math.ceil(3.0 * steps * T / case.h))
    h = case.h
    pushed = case.push is None
    peak, message = 0.0, f"{steps} heel strikes"
    sx, tt = [], []
    imp_t = []
    clear = []
    seg_min = math.inf
    nrm = b.normal
    for kk in range(K):
        t = kk * h
        if not pushed and t >= case.push[0]:
            D = b.chain.mass_matrix(plant.walk.q)
            dqd = np.linalg.solve(D, hip_jacobian(b.chain, plant.walk.q).T @ np.array(case.push[1:]))
            plant.walk.qd = plant.walk.qd + dqd
            plant._commit(plant.walk.q.copy(), plant.walk.qd.copy())
            core._out = None
            pushed = True
        if plant.steps >= steps:
            break
        try:
            tau = _exchange(core, plant)
            peak = max(peak, float(np.max(np.abs(tau))))
            before = plant.steps
            core.advance(t, h)
            plant.advance(t, h, tau)
        except (PlantStepError, ControllerStepError, ArithmeticError, ValueError) as exc:
            message = f"stopped at t = {t:.3g} s after {plant.steps} heel strikes: {str(exc)[:120]}"
            break
        foot = np.array([plant.x[-1] - plant.walk.stance[0], plant.y[-1] - plant.walk.stance[1]]) @ nrm
        if plant.steps > before:
            imp_t.append(plant.walk.t_impact)
            sx.append(float(plant.walk.stance[0]))
            clear.append(seg_min)
            seg_min = math.inf
        else:
            if imp_t or t > 0.0:
                start = imp_t[-1] if imp_t else 0.0
                frac = (t + h - start) / T
                if 0.2 <= frac <= 0.8:
                    seg_min = min(seg_min, float(foot))
    else:
        message = f"time out after {plant.steps} heel strikes"
    out = {"case": case.name, "steps": plant.steps, "peak_torque": peak, "scuffs": plant.scuffs, "message": message}
    if len(imp_t) >= 6:
        out["steady_speed"] = (sx[-1] - sx[3]) / (imp_t[-1] - imp_t[3])
        out["steady_period"] = float(np.mean(np.diff(imp_t[3:])))
    finite = [c for c in clear if math.isfinite(c)]
    out["min_clearance"] = min(finite) if finite else None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gait", default="links4_default", help="a shipped gait (controller_fmu/gaits) or a design.json")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--cases", help="comma-separated case numbers (default: all)")
    args = ap.parse_args(argv)
    from controller_fmu.gait_library import library_gaits
    lib = library_gaits()
    design = lib[args.gait] if args.gait in lib else json.load(open(args.gait))
    rows = []
    cases = CASES if not args.cases else [CASES[int(i)] for i in args.cases.split(",")]
    for c in cases:
        r = run_case(design, c, args.steps)
        rows.append(r)
        sp = r.get("steady_speed")
        cl = r.get("min_clearance")
        print(f"{c.name:>40}: {r['steps']:2d} steps, speed {sp and round(sp, 3)} m/s, step {r.get('steady_period') and round(r['steady_period'], 3)} s, "
              f"peak {r['peak_torque']:.1f} N m, clearance {cl and round(1e3 * cl, 1)} mm, scuffs {r['scuffs']}"
              f"{'' if r['steps'] >= args.steps else '; ' + r['message']}", flush=True)
    if args.json:
        json.dump(rows, open(args.json, "w"), indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
