"""Co-simulation speed: the FMI floor, our co-simulation, the same code without FMI, solve_ivp.

Run: ``python benchmarks/bench_cosim.py [--repeat R] [--quick]``

``--quick`` is a smoke run (1.5 min on a busy 2-core machine): one repetition, the cost per step for n = 4 only
(the n = 10 ratio is then n/a), no FMU build timing; its figures are single samples, not medians.

Prints, from one run on one machine, the median of ``R`` repetitions of

1. the FMI floor: two trivial pythonfmu FMUs with the plant's and the controller's interface
   (same variables, same wiring, same recorded variables, same guard), run by the
   orchestrator's master for 500 steps of h = 1 ms;
2. the default scenario co-simulated by the orchestrator (h = 1 ms, 0.5 s, no plots);
3. the same plant and controller code stepped in one process without FMI
   (:class:`plant_fmu.simulate.PlantModel` and :class:`controller_fmu.runtime.ControllerCore`,
   the calls the FMUs make, with the master's exchange and recording);
4. a monolithic closed loop with ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-8, atol 1e-8;
   the controller inside the right-hand side, the public validated APIs), and the final-state
   error of each against a tight reference of its own system (ours: sample-and-hold at 1 ms
   integrated at tol 1e-13; theirs: the continuous loop with DOP853 at rtol = atol = 1e-12);
5. the cost of one communication step (plant step + controller evaluation, in process) for
   n = 2, 3, 4, 6, 8, 10 (scenarios of :mod:`controller_fmu.scenarios`);
6. the time to build each FMU for n = 4 (``python -m ... build``, a fresh interpreter) and to
   design the controller (reference design, checks, gains) for n = 4.

For 1 and 2 the whole run (load, instantiate, initialize -- including the controller design
-- step, free) and the stepping loop alone (first exchange at t = 0 to the last point) are
reported; the ratios are printed for both.  The FMI parts run in a child process that has not
imported the project's packages (pythonfmu FMUs share the host interpreter's modules).

Machines are shared and noisy: compare ratios from the same run.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import child_json, machine_info

HERE = Path(__file__).resolve().parent
H = 1e-3
T_END = 0.5
PERTURBATION = {1: 0.005, 2: 0.005, 3: -0.005, 4: 0.005}   # the default scenario's, chain joints

_FLOOR_TOML = """
format = 1
[simulation]
start_time = 0.0
stop_time = {stop}
step_size = {h}
ordering = "gauss-seidel"
order = ["plant", "controller"]
[components.controller]
fmu = "{controller}"
role = "controller"
[components.plant]
fmu = "{plant}"
role = "plant"
[initialization]
reference = "controller"
plant = "plant"
[initialization.perturbation]
"q[1]" = 0.005
"q[2]" = 0.005
"q[3]" = -0.005
"q[4]" = 0.005
[[guards]]
variable = "plant.y[2]"
min = 0.0
"""


# ---------------------------------------------------------------------------- child: FMI runs
def _fmi_worker(repeat: int, floor_dir: str) -> dict:
    """Parts 1 and 2 (runs in a child process that does not import the project)."""
    assert "plant_fmu" not in sys.modules and "controller_fmu" not in sys.modules
    import orchestrator

    def timed(config):
        marks = {}

        def progress(k, K):
            if k == 0:
                marks["loop0"] = time.perf_counter()
            if k == K:
                marks["loop1"] = time.perf_counter()

        t0 = time.perf_counter()
        res = orchestrator.simulate(config, plots=False, progress=progress)
        t1 = time.perf_counter()
        if res.status != 0:
            raise RuntimeError(f"run failed: {res.message}")
        return t1 - t0, marks["loop1"] - marks["loop0"], res

    toml = Path(floor_dir) / "floor.toml"
    toml.write_text(_FLOOR_TOML.format(stop=T_END, h=H, plant=Path(floor_dir) / "floor_plant.fmu",
                                       controller=Path(floor_dir) / "floor_controller.fmu"))
    out = {"floor_total": [], "floor_loop": [], "cosim_total": [], "cosim_loop": []}
    timed(str(toml))                       # warm-up (file cache)
    res = timed(None)[2]                   # warm-up: builds/caches the project's FMUs if needed
    n_floor = n_ours = None
    for _ in range(repeat):
        a, b, r = timed(str(toml))
        out["floor_total"].append(a)
        out["floor_loop"].append(b)
        n_floor = len(r.columns)
        a, b, res = timed(None)
        out["cosim_total"].append(a)
        out["cosim_loop"].append(b)
        n_ours = len(res.columns)
    names = [f"q[{i}]" for i in range(1, 5)] + [f"qd[{i}]" for i in range(1, 5)]
    col = {c: res.columns[c] for c in res.columns}
    final = {}
    for nm in names:
        key = nm if nm in col and col[nm].startswith("plant.") else f"plant.{nm}"
        final[nm] = float(res[key][-1])
    out["final_state"] = final
    out["final_time"] = float(res.time[-1])
    out["recorded"] = {"floor": n_floor, "ours": n_ours}
    out["steps"] = len(res.time) - 1
    return out


# ---------------------------------------------------------------------------- in-process parts
def _median(fn, repeat):
    ts = []
    val = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        val = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), val


def _perturbed_start(q_ref, qd_ref):
    import numpy as np
    q = np.array(q_ref, dtype=float)
    for j, d in PERTURBATION.items():
        q[j - 1] += d
    return q, np.array(qd_ref, dtype=float)


def _in_process(repeat: int) -> dict:
    """Part 3: the FMUs' per-step calls (PlantModel, ControllerCore) in one process."""
    import numpy as np
    from plant_fmu.mechanics import LinkChain, default_parameters as plant_defaults
    from plant_fmu.simulate import PlantModel
    from controller_fmu.runtime import ControllerCore, DesignCache, default_parameters

    K = int(round(T_END / H))
    n = 4
    params = default_parameters(n)
    chain_p = plant_defaults(n)

    def run():
        t_start = time.perf_counter()
        core = ControllerCore(params, n, 0.0, cache=DesignCache())   # the design, at init
        q0, qd0 = _perturbed_start(*core.reference())
        plant = PlantModel(LinkChain(**chain_p), q0, qd0)
        table = np.empty((K + 1, 37))
        t_loop = time.perf_counter()
        for k in range(K + 1):
            t = k * H
            core.q[:] = plant.q                       # the master's setReal of q, qd
            core.qd[:] = plant.qd
            core._out = None
            out = core.outputs()
            q_ref, qd_ref = core.reference()
            row = table[k]
            row[0:4] = plant.q
            row[4:8] = plant.qd
            row[8:12] = plant.x
            row[12:16] = plant.y
            row[16] = plant.energy
            row[17:20] = out.tau
            row[20:24] = out.e
            row[24:28] = out.xi
            row[28] = out.V
            row[29:33] = q_ref
            row[33:37] = qd_ref
            if k == K:
                break
            core.advance(t, H)
            plant.advance(t, H, out.tau)
        t_end = time.perf_counter()
        return t_end - t_start, t_end - t_loop, plant.q.copy(), plant.qd.copy()

    totals, loops = [], []
    for _ in range(repeat):
        a, b, q, qd = run()
        totals.append(a)
        loops.append(b)
    return {"total": statistics.median(totals), "loop": statistics.median(loops),
            "final_q": q.tolist(), "final_qd": qd.tolist()}


def _references_and_ivp(repeat: int) -> dict:
    """Part 4: solve_ivp closed loop (timed) and the tight references of both systems."""
    import numpy as np
    from scipy.integrate import solve_ivp
    from plant_fmu.integrate import step
    from plant_fmu.mechanics import LinkChain, default_parameters as plant_defaults
    from controller_fmu.runtime import default_parameters, design_controller

    n = 4
    chain = LinkChain(**plant_defaults(n))
    params = default_parameters(n)
    ctrl = design_controller(params, n)
    q0, qd0 = _perturbed_start(*ctrl.reference(0.0))
    x0 = np.concatenate([q0, qd0])

    def make_rhs(c):               # the way a researcher writes it: public, validated APIs
        def rhs(t, x):
            q, qd = x[:n], x[n:]
            tau = c.evaluate(t, q, qd).tau
            return np.concatenate([qd, chain.forward_dynamics(q, qd, tau)])
        return rhs

    rhs = make_rhs(ctrl)

    def ivp():
        return solve_ivp(rhs, (0.0, T_END), x0, rtol=1e-8, atol=1e-8)

    def ivp_with_design():         # the whole script: design the controller, then integrate
        c = design_controller(params, n)
        return solve_ivp(make_rhs(c), (0.0, T_END), x0, rtol=1e-8, atol=1e-8)

    t_ivp, sol = _median(ivp, repeat)
    t_ivp_all, _ = _median(ivp_with_design, repeat)
    ref = solve_ivp(rhs, (0.0, T_END), x0, method="DOP853", rtol=1e-12, atol=1e-12)
    ivp_err = float(np.max(np.abs(sol.y[:, -1] - ref.y[:, -1])))

    # our system's tight reference: sample-and-hold at 1 ms, each hold integrated at tol 1e-13
    q, qd = q0.copy(), qd0.copy()
    K = int(round(T_END / H))
    for k in range(K):
        tau = ctrl._evaluate(k * H, q, qd).tau
        q, qd = step(chain, q, qd, tau, H, tol=1e-13)
    return {"ivp_time": t_ivp, "ivp_total": t_ivp_all, "ivp_nfev": int(sol.nfev), "ivp_steps": int(sol.t.size - 1),
            "ivp_error": ivp_err, "sh_reference": np.concatenate([q, qd]).tolist()}


def _scenario_for(n):
    from controller_fmu.scenarios import generic_scenario, scenario
    return scenario(n) if n <= 5 else generic_scenario(n)


def _cost_per_step(ns, repeat: int) -> dict:
    """Part 5: plant step + controller evaluation per communication step, in process."""
    from plant_fmu.simulate import PlantModel
    out = {}
    for n in ns:
        sc = _scenario_for(n)
        ctrl = sc.controller()
        q0, qd0 = sc.initial_state(ctrl)
        K = int(round(T_END / H))

        def run():
            plant = PlantModel(sc.chain(), q0, qd0)
            for k in range(K):
                o = ctrl.evaluate(k * H, plant.q, plant.qd)
                plant.advance(k * H, H, o.tau)
            return plant

        t, plant = _median(run, repeat)
        q_ref = ctrl.reference(T_END)[0]
        out[n] = {"per_step": t / K, "max_err_T": float(max(abs(plant.q - q_ref))),
                  "name": sc.name}
    return out


def _build_times(repeat: int, builds: bool = True) -> dict:
    """Part 6: FMU build times (fresh interpreter, as a user runs it; None without ``builds``) and
    the n = 4 design."""
    from controller_fmu.runtime import default_parameters, design_controller
    out = {"plant_fmu": None, "controller_fmu": None}
    with tempfile.TemporaryDirectory() as tmp:
        for pkg in ("plant_fmu", "controller_fmu") if builds else ():
            def build():
                subprocess.run([sys.executable, "-m", pkg, "build", "--links", "4", "--output",
                                str(Path(tmp) / f"{pkg}.fmu")], check=True, capture_output=True)
            out[pkg] = _median(build, max(1, min(repeat, 3)))[0]
    p = default_parameters(4)
    out["design"] = _median(lambda: design_controller(p, 4), repeat)[0]
    return out


# ---------------------------------------------------------------------------- main
def _machine() -> str:
    return machine_info(libraries=False, blas=False)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="repetitions per figure (median)")
    ap.add_argument("--links", type=int, nargs="*", default=[2, 3, 4, 6, 8, 10],
                    help="n for the cost per step")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: one repetition, cost per step for n = 4 only, no FMU build timing")
    ap.add_argument("--fmi-worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.quick:
        args.repeat, args.links = 1, [4]
    R = args.repeat
    if args.fmi_worker:
        print(json.dumps(_fmi_worker(R, args.fmi_worker)))
        return 0

    print("machine:\n  " + _machine().replace("\n", "\n  "))
    print(f"median of {R} repetitions; h = {H * 1e3:g} ms, {T_END} s ({int(T_END / H)} steps)")
    sys.path.insert(0, str(HERE))
    from _floor_fmus import build_floor_fmus
    with tempfile.TemporaryDirectory() as floor_dir:
        build_floor_fmus(4, floor_dir)
        fmi = child_json(Path(__file__).resolve(), "--repeat", R, "--fmi-worker", floor_dir)
    med = {k: statistics.median(fmi[k]) for k in ("floor_total", "floor_loop", "cosim_total",
                                                  "cosim_loop")}
    K = fmi["steps"]
    inp = _in_process(R)
    acc = _references_and_ivp(1 if args.quick else max(3, R // 2))
    import numpy as np
    ours_final = np.array([fmi["final_state"][f"q[{i}]"] for i in range(1, 5)]
                          + [fmi["final_state"][f"qd[{i}]"] for i in range(1, 5)])
    ours_err = float(np.max(np.abs(ours_final - np.array(acc["sh_reference"]))))
    inproc_vs_fmu = float(np.max(np.abs(np.array(inp["final_q"] + inp["final_qd"]) - ours_final)))
    cost = _cost_per_step(args.links, 1 if args.quick else max(3, R // 2))
    builds = _build_times(R, builds=not args.quick)

    us = 1e6 / K
    print()
    print(f"{'':58s} {'whole run [s]':>14s} {'loop [s]':>9s} {'per step [us]':>14s}")
    print(f"1 FMI floor: trivial FMUs, same signals ({fmi['recorded']['floor']} recorded)"
          f"{'':2s} {med['floor_total']:14.3f} {med['floor_loop']:9.3f} "
          f"{med['floor_loop'] * us:14.0f}")
    print(f"2 default scenario, orchestrator ({fmi['recorded']['ours']} recorded){'':11s}"
          f" {med['cosim_total']:14.3f} {med['cosim_loop']:9.3f} {med['cosim_loop'] * us:14.0f}")
    print(f"3 same code in one process, no FMI{'':24s} {inp['total']:14.3f} {inp['loop']:9.3f} "
          f"{inp['loop'] * us:14.0f}")
    print(f"4 solve_ivp RK45 rtol 1e-8, controller in the RHS{'':9s} {acc['ivp_total']:14.3f} "
          f"{acc['ivp_time']:9.3f} {'':14s}  ({acc['ivp_nfev']} RHS evaluations, "
          f"{acc['ivp_steps']} steps; whole = design + solve_ivp, loop = solve_ivp)")
    print()
    print(f"final-state error (max over q, qd) against its own tight reference:")
    print(f"  ours (co-simulation, sample-and-hold 1 ms, tol 1e-10 vs 1e-13): {ours_err:.2e}")
    print(f"  solve_ivp rtol 1e-8 (vs DOP853 rtol 1e-12):                     {acc['ivp_error']:.2e}")
    print(f"  in-process loop vs co-simulation final state (same arithmetic):  {inproc_vs_fmu:.1e}")
    print()
    print("5 cost per communication step in process (plant step + controller evaluation):")
    for n, c in cost.items():
        print(f"  n = {n:2d}: {c['per_step'] * 1e6:7.0f} us   ({c['name']}; "
              f"max |q - q_ref| at T = {c['max_err_T']:.2g} rad)")
    print()
    print("6 build and design times (n = 4):")
    def secs(x):
        return "skipped (--quick)" if x is None else f"{x:.2f} s"
    print(f"  plant FMU build (python -m plant_fmu build, fresh interpreter):           "
          f"{secs(builds['plant_fmu'])}")
    print(f"  controller FMU build (python -m controller_fmu build, fresh interpreter): "
          f"{secs(builds['controller_fmu'])}")
    print(f"  controller initialization (reference design, checks, gains):              "
          f"{builds['design']:.3f} s")
    print()
    r21t, r21l = med["cosim_total"] / med["floor_total"], med["cosim_loop"] / med["floor_loop"]
    r23t, r23l = med["cosim_total"] / inp["total"], med["cosim_loop"] / inp["loop"]
    r24t = med["cosim_total"] / acc["ivp_total"]
    r24l = med["cosim_loop"] / acc["ivp_time"]
    c10 = cost[10]["per_step"] / cost[4]["per_step"] if 10 in cost and 4 in cost else float("nan")
    print(f"ratio 2/1 (whole run) = {r21t:.2f}   (target <= 3)")
    print(f"ratio 2/1 (stepping loop) = {r21l:.2f}   (target <= 3)")
    print(f"ratio 2/3 (whole run) = {r23t:.2f}   (target <= 1.2)")
    print(f"ratio 2/3 (stepping loop) = {r23l:.2f}   (target <= 1.2)")
    print(f"ratio 2/4 (whole run) = {r24t:.2f}   (target <= 0.5; final-state error ours "
          f"{ours_err:.1e} vs solve_ivp {acc['ivp_error']:.1e})")
    print(f"ratio 2/4 (stepping loop vs solve_ivp alone) = {r24l:.2f}   (target <= 0.5)")
    print(f"ratio cost(n=10)/cost(n=4) = {'n/a (needs n = 4 and 10 in --links)' if c10 != c10 else f'{c10:.2f}'}"
          "   (target <= 6.25)")
    print(f"controller init n = 4 = {builds['design']:.3f} s   (target < 1 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
