"""The pythonfmu walk's stepping loop against the FMI floor, measured side by side in one run.

Run: ``python benchmarks/bench_walk_speed.py [--steps S] [--repeat R] [--profile]`` (defaults: 5 heel strikes,
3 repetitions; about 5 minutes on a busy 2-core machine).

Prints, from one run on one machine, at h = 1 ms:

1. the FMI floor: the two trivial pythonfmu FMUs of :mod:`_floor_fmus` (the plant's and the controller's interface,
   no work), run by the orchestrator's master for the same number of steps K as the walk;
2. the walk of ``ga-walker walk --steps S`` (the shipped robust 4-link walker through the pythonfmu plant and
   controller FMUs, the same configuration: the designed gait, walking mode, the guard that ends the run at the
   S-th heel strike), K communication steps;
3. the same plant and controller code stepped in one process without FMI for the same K steps
   (:class:`plant_fmu.simulate.PlantModel` and :class:`controller_fmu.runtime.ControllerCore`, the calls the
   FMUs make), the controller's and the plant's time per step apart: what the walk's loop spends in the models;
   the rest of its loop is the FMI exchange; and, from one more floor run and walk, the time of each kind of FMI
   call the master makes (reading outputs, setting inputs, fmi2DoStep; a reading in the walk includes the
   controller's evaluation, a plant's fmi2DoStep its step).

For 1 and 2 the stepping loop is the master's (the exchange at t0 to the last point, ``wall_time_stepping``); the
figures are medians of R repetitions, each a floor run, a walk (in one child process) and part 3 (here), so that the
machine's load changes them alike; the ratio walk / floor is the figure of record.  The real-time factor of the
walk is its simulated time over its whole run (load, initialize, step, free) and over its loop.  The FMI parts run
in a child process that has not imported the project's FMU packages (pythonfmu FMUs share the host interpreter's
modules).  Machines are shared and noisy: compare ratios from the same run.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from _machine import child_json, machine_info

HERE = Path(__file__).resolve().parent
H = 1e-3

_FLOOR_TOML = """
format = 1
[simulation]
start_time = 0.0
stop_time = {stop!r}
step_size = {h!r}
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
[[guards]]
variable = "plant.y[2]"
min = 0.0
"""


def _walk_config(steps: int):
    """The configuration ``ga-walker walk --steps S`` runs (no CONFIG, 4 links, h = 1 ms)."""
    from orchestrator.cli import _walking, designed_gait_config
    return _walking(designed_gait_config(4, step_size=H, quiet=True), steps, False)


# ---------------------------------------------------------------------------- child: FMI runs
def _timed_calls(run, system) -> dict:
    """One more run of ``system`` with every FMI call of the master timed: ``{"component: call": [calls, s]}``
    (call: reading outputs, setting inputs, fmi2DoStep; the timing adds about a microsecond a call)."""
    from orchestrator import master

    acc: dict = {}
    plain = master._Slave.call

    def call(slave, what, t, fn, *args):
        t0 = time.perf_counter()
        try:
            return plain(slave, what, t, fn, *args)
        finally:
            entry = acc.setdefault(f"{slave.name}: {what.split(' from ')[0]}", [0, 0.0])
            entry[0] += 1
            entry[1] += time.perf_counter() - t0

    master._Slave.call = call
    try:
        run(system)
    finally:
        master._Slave.call = plain
    return acc


def _fmi_worker(steps: int, floor_dir: str, warm: bool, calls: bool = False) -> dict:
    """Parts 1 and 2, one run each (in a child process that does not import the project's FMU packages); with
    ``warm`` first one walk (it builds and caches the walker's FMUs if needed) and one floor run; with ``calls``
    then one more of each with the FMI calls timed (:func:`_timed_calls`)."""
    from orchestrator.check import resolve_system
    from orchestrator.config import load_config
    from orchestrator.master import Master

    walk = resolve_system(_walk_config(steps))
    assert "plant_fmu" not in sys.modules and "controller_fmu" not in sys.modules

    def run(system):
        res = Master(system).run()
        if res.status != 0:
            raise RuntimeError(f"run failed: {res.message}")
        return res.info["wall_time_stepping"], res.info["wall_time"], int(round((res.time[-1] - res.time[0]) / H)), res

    toml = Path(floor_dir) / "floor.toml"
    if warm or not toml.is_file():
        K = run(walk)[2]
        toml.write_text(_FLOOR_TOML.format(stop=K * H, h=H, plant=(Path(floor_dir) / "floor_plant.fmu").as_posix(),
                                           controller=(Path(floor_dir) / "floor_controller.fmu").as_posix()))
    floor = resolve_system(load_config(str(toml)))
    if warm:
        run(floor)
    f_loop, _, kf, _ = run(floor)
    w_loop, w_total, K, res = run(walk)
    if kf != K:
        raise RuntimeError(f"the floor ran {kf} steps, the walk {K}")
    out = {"floor_loop": f_loop, "walk_loop": w_loop, "walk_total": w_total, "K": K, "sim_time": K * H,
           "recorded": len(res.columns)}
    if calls:
        out["calls"] = {"floor": _timed_calls(run, floor), "walk": _timed_calls(run, walk)}
    return out


# ---------------------------------------------------------------------------- in process: the models' work
def _in_process(steps: int, K: int, run=None) -> dict:
    """Part 3: the walk's plant and controller calls for K steps in one process, wired as the master wires the
    FMUs (Gauss-Seidel: plant outputs -> controller inputs -> controller outputs -> plant torques, then both
    step); the controller's and the plant's time apart."""
    import numpy as np
    from controller_fmu.runtime import ControllerCore, DesignCache, default_parameters
    from plant_fmu.simulate import PlantModel

    cfg = _walk_config(steps)
    cp = default_parameters(4)
    cp.update(cfg.components["controller"].parameters)
    pp = cfg.components["plant"].parameters
    core = ControllerCore(cp, 4, 0.0, cache=DesignCache())
    q0, qd0 = (np.array(v, dtype=float) for v in core.reference())
    for name, d in cfg.initialization.perturbation.items():
        base, i = name.split("[")
        (q0 if base == "q" else qd0)[int(i.rstrip("]")) - 1] += d
    vec = [[pp[f"{k}[{i}]"] for i in range(1, 5)] for k in ("m", "l", "lc", "J")]
    plant = PlantModel.from_parameters(*vec, pp["g"], q0, qd0, walking=True, slope=pp.get("slope", 0.0),
                                       m_hip=pp.get("m_hip", 0.0), mu=pp.get("mu", 0.8))
    return (run or _replay)(core, plant, K)


def _replay(core, plant, K: int) -> dict:
    """K steps of the controller core and the plant model (part 3's loop)."""
    tc = tp = 0.0
    clock = time.perf_counter
    for k in range(K + 1):
        t = k * H
        t0 = clock()
        flat = plant.flat
        core.q[:] = flat[0:4]
        core.qd[:] = flat[4:8]
        core._out = None
        core.set_walk_inputs(plant.steps, flat[17])
        out = core.outputs()
        core.reference()
        if k < K:
            core.advance(t, H)
        t1 = clock()
        if k < K:
            plant.advance(t, H, out.tau, [0.0, 0.0])
        tc += t1 - t0
        tp += clock() - t1
    return {"controller": tc / K, "plant": tp / K, "heel_strikes": plant.steps}


# ---------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5, help="heel strikes of the walk (default 5)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions of floor and walk (median; default 3)")
    ap.add_argument("--profile", action="store_true",
                    help="then part 3 once more under cProfile: the largest functions' shares of the time")
    ap.add_argument("--fmi-worker", help=argparse.SUPPRESS)
    ap.add_argument("--warm", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--calls", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.steps < 1 or args.repeat < 1:
        ap.error("--steps and --repeat must be >= 1")
    if args.fmi_worker:
        print(json.dumps(_fmi_worker(args.steps, args.fmi_worker, args.warm, args.calls)))
        return 0

    print("machine:\n  " + machine_info(libraries=False, blas=False).replace("\n", "\n  "))
    sys.path.insert(0, str(HERE))
    from _floor_fmus import build_floor_fmus
    fmi, inp = [], []
    with tempfile.TemporaryDirectory() as floor_dir:
        build_floor_fmus(4, floor_dir)
        for r in range(args.repeat):        # alternate: floor and walk (child), the models in process (here)
            fmi.append(child_json(Path(__file__).resolve(), "--steps", args.steps, "--fmi-worker", floor_dir,
                                  *(["--warm"] if r == 0 else []), *(["--calls"] if r == args.repeat - 1 else [])))
            inp.append(_in_process(args.steps, fmi[-1]["K"]))
    K = fmi[0]["K"]
    if any(f["K"] != K for f in fmi):
        raise SystemExit(f"the walk's length changed between repetitions: {[f['K'] for f in fmi]}")
    med = {k: statistics.median(f[k] for f in fmi) for k in ("floor_loop", "walk_loop", "walk_total")}
    inp = {k: statistics.median(x[k] for x in inp) for k in ("controller", "plant")}
    floor, walk, total = med["floor_loop"] / K, med["walk_loop"] / K, med["walk_total"]
    sim = fmi[0]["sim_time"]
    print(f"walk: {args.steps} heel strikes, K = {K} steps of h = {H * 1e3:g} ms ({sim:.3f} s simulated, "
          f"{fmi[0]['recorded']} recorded variables); medians of {args.repeat} alternating repetitions")
    print()
    print(f"{'':64s} {'per step [us]':>14s}")
    print(f"{'1 FMI floor: two trivial pythonfmu FMUs, same master, same K':64s} {floor * 1e6:14.0f}")
    print(f"{'2 the pythonfmu walk (ga-walker walk), stepping loop':64s} {walk * 1e6:14.0f}")
    print(f"{'3 the same models in one process, no FMI: controller':64s} {inp['controller'] * 1e6:14.0f}")
    print(f"{'                                           plant':64s} {inp['plant'] * 1e6:14.0f}")
    rest = walk - inp["controller"] - inp["plant"]
    print(f"{'  the walk loop less the models (the FMI exchange, recording)':64s} {rest * 1e6:14.0f}")
    print()
    calls = fmi[-1]["calls"]
    print("the FMI calls of one more floor run and walk (the last repetition), per step [us] and calls per step:")
    for key in sorted(set(calls["floor"]) | set(calls["walk"])):
        f, w = calls["floor"].get(key, [0, 0.0]), calls["walk"].get(key, [0, 0.0])
        if max(f[0], w[0]) > K // 2:             # the loop's calls (not the initialization's)
            print(f"  {key:40s} floor {f[1] / K * 1e6:7.0f} ({f[0] / (K + 1):3.1f})   "
                  f"walk {w[1] / K * 1e6:7.0f} ({w[0] / (K + 1):3.1f})")
    print()
    print(f"ratio walk loop / FMI floor = {walk / floor:.2f}   (target <= 4)")
    print(f"real-time factor of the walk: {sim / total:.3f} (whole run, {total:.2f} s), "
          f"{sim / (walk * K):.3f} (stepping loop)")
    if args.profile:
        _profile(args.steps, K)
    return 0


def _profile(steps: int, K: int, top: int = 20) -> None:
    """Part 3's loop once more under cProfile: the functions with the most time of their own, as shares of the
    loop's (cProfile's overhead inflates many small calls more than a few large ones: shares, not times)."""
    import cProfile
    import pstats

    prof = cProfile.Profile()
    _in_process(steps, K, run=lambda core, plant, k: prof.runcall(_replay, core, plant, k))
    st = pstats.Stats(prof).stats
    total = sum(v[2] for v in st.values())
    rows = sorted(st.items(), key=lambda kv: -kv[1][2])[:top]
    print()
    print(f"profile of part 3 (cProfile, {K} steps): own time of the {top} largest, % of the whole")
    for (path, line, name), (_, ncalls, own, _, _) in rows:
        where = f"{Path(path).parent.name}/{Path(path).name}:{line}" if path.startswith("/") else path
        print(f"  {100 * own / total:5.1f} %  {ncalls / K:5.1f}/step  {name}  ({where})")


if __name__ == "__main__":
    sys.exit(main())
