"""The native pair (native plant + native controller FMUs) against the pythonfmu pair on a 20-step walk.

Run: ``python benchmarks/bench_native_controller.py [--steps K] [--repeat R] [--no-master]`` (defaults: 20 heel
strikes, 3 repetitions; about 4 minutes on a busy 2-core machine, most of it the pythonfmu pair).

The walk is ``ga-walker walk``'s: the shipped robust 4-link walker (law 3 with its gait set), its plant in walking
mode, h = 1 ms, Gauss-Seidel, the walk's start perturbation, until the plant counts K heel strikes.  The native
controller is built from the walk's ``gait.toml`` (``python -m controller_fmu build --native --config``), the
pythonfmu controller gets the same parameters at initialization.  Prints, from one run on one machine:

1. **The stepping loop in a C host** (``benchmarks/walk_host.c``, compiled here: ``dlopen`` of both FMUs, the
   initialization sequence of the orchestrator, then per step ``fmi2SetReal``/``fmi2SetInteger`` of q, qd,
   t_impact, steps into the controller, ``fmi2GetReal`` of tau, ``fmi2SetReal`` into the plant, both
   ``fmi2DoStep``, ``fmi2GetReal``/``fmi2GetInteger`` of the plant's outputs): the loop's wall time for each pair
   (median of R, interleaved) and its CPU time (the host process's), per step, the ratio pythonfmu / native and
   the native pair's real-time factor (simulated time / loop time), both in wall and in CPU time (on a machine
   shared with other jobs the wall time is the longer).  The pythonfmu pair runs with the environment of ``ga-walker env``; the native
   pair with none.  The largest difference of the two pairs' q over the run, and the strikes walked.
2. **The orchestrator's master** (``ga-walker walk``, fmpy; unless ``--no-master``): ``wall_time_stepping`` of
   ``timing.json`` for each pair, the ratio and the real-time factor.  Its loop is Python, so it measures the
   master's per-step cost as much as the FMUs'.

Nothing is asserted (tests/test_native_controller.py tests the equality).  Machines are shared and noisy: compare
ratios from the same run.
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

from _machine import machine_info  # noqa: E402

H = 1e-3


def build(tmp: Path, walk_toml: Path) -> dict:
    from orchestrator.builtin import builtin_fmu
    out = {"py_plant": builtin_fmu("plant", 4), "py_controller": builtin_fmu("controller", 4),
           "plant": tmp / "plant_native.fmu", "controller": tmp / "controller_native.fmu"}
    for cmd in (["plant_fmu", "build", "--links", "4", "--native", "--output", out["plant"]],
                ["controller_fmu", "build", "--native", "--links", "4", "--output", out["controller"],
                 "--config", walk_toml]):
        subprocess.run([sys.executable, "-m", *map(str, cmd)], check=True, capture_output=True, cwd=ROOT)
    return out


def compile_host(tmp: Path) -> Path:
    cc = shutil.which("gcc") or shutil.which("cc")
    exe = tmp / "walk_host"
    subprocess.run([cc, "-O2", "-I", str(ROOT / "plant_fmu" / "native" / "fmi2"), str(HERE / "walk_host.c"), "-o",
                    str(exe), "-ldl"], check=True)
    return exe


def _md(path: Path, tmp: Path, tag: str):
    from fmpy import read_model_description
    d = tmp / tag
    with zipfile.ZipFile(path) as zf:
        zf.extractall(d)
    md = read_model_description(str(path))
    return d, md, {v.name: v for v in md.modelVariables}


def plan(tmp: Path, plant: Path, ctrl: Path, cfg: dict, strikes: int, tag: str) -> Path:
    """The host's plan for one pair (see walk_host.c)."""
    n = 4
    cdir, cmd, cv = _md(ctrl, tmp, f"{tag}_c")
    pdir, pmd, pv = _md(plant, tmp, f"{tag}_p")
    cp = dict(cfg["components"]["controller"]["parameters"], sample_period=H, input_delay=0)
    pp = cfg["components"]["plant"]["parameters"]
    pert = cfg["initialization"].get("perturbation", {})

    def triples(params, vars_):
        rows = [f"{vars_[k].type[0]} {vars_[k].valueReference} {float(v)!r}" for k, v in params.items()]
        return [str(len(rows))] + rows
    names = lambda pre, vs: [str(vs[f"{b}[{i}]"].valueReference) for b in pre for i in range(1, n + 1)]
    lines = [str(cdir), cmd.coSimulation.modelIdentifier, cmd.guid, str(pdir), pmd.coSimulation.modelIdentifier,
             pmd.guid, f"{n} {H!r} {strikes} 40000"]
    lines += triples(cp, cv)
    lines += [" ".join(names(("q_ref", "qd_ref"), cv)),
              " ".join(repr(float(pert.get(f"{b}[{i}]", 0.0))) for b in ("q", "qd") for i in range(1, n + 1)),
              " ".join(names(("q_start", "qd_start"), pv)),
              " ".join(names(("q", "qd"), cv) + [str(cv["t_impact"].valueReference)]), str(cv["steps"].valueReference),
              " ".join(str(cv[f"tau[{i}]"].valueReference) for i in range(2, n + 1)),
              " ".join(names(("q", "qd"), pv) + [str(pv["t_impact"].valueReference)]), str(pv["steps"].valueReference),
              " ".join(str(pv[f"tau[{i}]"].valueReference) for i in range(2, n + 1))]
    lines += triples(pp, pv)
    path = tmp / f"{tag}.plan"
    path.write_text("\n".join(lines) + "\n")
    return path


def host_run(exe: Path, plan_path: Path, out: Path, env: dict) -> tuple:
    p = subprocess.run([str(exe), str(plan_path), str(out)], capture_output=True, text=True, env=env, timeout=1800)
    if p.returncode != 0:
        raise RuntimeError(f"walk_host failed (exit {p.returncode}): {p.stderr[-2000:]}")
    dt, steps, strikes, cpu = p.stdout.split()
    return float(dt), int(steps), int(strikes), float(cpu), np.fromfile(out).reshape(-1, 4)


def master_runs(tmp: Path, walk_toml: Path, fmus: dict, strikes: int) -> dict:
    text = walk_toml.read_text()
    for kind in ("plant", "controller"):
        text, k = re.subn(rf'\[components\.{kind}\]\nbuiltin = "{kind}"\nlinks = 4',
                          f'[components.{kind}]\nfmu = "{fmus[kind]}"\nrole = "{kind}"', text)
        assert k == 1, kind
    native = tmp / "walk_native.toml"
    native.write_text(text)
    out = {}
    for kind, cfg in (("pythonfmu", walk_toml), ("native", native)):
        d = tmp / f"master_{kind}"
        p = subprocess.run([sys.executable, "-m", "orchestrator", "walk", str(cfg), "--steps", str(strikes), "--out",
                            str(d), "-q", "--no-plots", "--no-gif"], capture_output=True, text=True, cwd=tmp)
        if p.returncode != 0:
            raise RuntimeError(f"ga-walker walk ({kind}) failed: {p.stderr[-2000:]}")
        t = json.loads((d / "timing.json").read_text())
        s = json.loads((d / "summary.json").read_text())
        out[kind] = (t["wall_time_stepping"], s["summary"].get("steps"), s.get("t_stop"))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20, help="heel strikes to walk (default 20)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions of the C-host loops (default 3)")
    ap.add_argument("--no-master", action="store_true", help="skip part 2 (ga-walker walk)")
    args = ap.parse_args(argv)
    print(machine_info())
    import tomllib
    from orchestrator.cli import designed_gait_config
    from orchestrator.hostenv import host_environment
    import os
    walk_toml = Path(designed_gait_config(4, quiet=True).source)
    cfg = tomllib.loads(walk_toml.read_text())
    with tempfile.TemporaryDirectory(prefix="gaw_bench_native_ctrl_") as tmp:
        tmp = Path(tmp)
        fmus = build(tmp, walk_toml)
        exe = compile_host(tmp)
        plans = {"pythonfmu": plan(tmp, fmus["py_plant"], fmus["py_controller"], cfg, args.steps, "py"),
                 "native": plan(tmp, fmus["plant"], fmus["controller"], cfg, args.steps, "nat")}
        envs = {"pythonfmu": dict(os.environ, **host_environment()),
                "native": {"PATH": "/usr/bin:/bin"}}
        times = {"pythonfmu": [], "native": []}
        cpus = {"pythonfmu": [], "native": []}
        res = {}
        for r in range(args.repeat):             # interleaved: a change of the machine's load hits both
            for kind in ("pythonfmu", "native"):
                dt, steps, strikes, cpu, q = host_run(exe, plans[kind], tmp / f"{kind}.bin", envs[kind])
                times[kind].append(dt)
                cpus[kind].append(cpu)
                res[kind] = (steps, strikes, q)
        (kp, sp, qp), (kn, sn, qn) = res["pythonfmu"], res["native"]
        sim = kn * H
        tp, tn = statistics.median(times["pythonfmu"]), statistics.median(times["native"])
        cp, cn = statistics.median(cpus["pythonfmu"]), statistics.median(cpus["native"])
        dq = float(np.max(np.abs(qp - qn))) if qp.shape == qn.shape else float("nan")
        print(f"\n{args.steps}-step walk (robust 4-link walker, law 3 with its gait set), h = {H:g} s, Gauss-Seidel")
        print(f"1. stepping loop in a C host (benchmarks/walk_host.c), median of {args.repeat}, wall (CPU):")
        print(f"   pythonfmu pair: {tp:.3f} s ({cp:.3f} s) for {kp} steps, {1e6 * tp / kp:.1f} us/step, {sp} strikes")
        print(f"   native pair:    {tn:.4f} s ({cn:.4f} s) for {kn} steps, {1e6 * tn / kn:.2f} us/step, {sn} strikes")
        print(f"   ratio pythonfmu / native: {tp / tn:.0f}x wall ({cp / cn:.0f}x CPU); native real-time factor: "
              f"{sim / tn:.0f}x wall ({sim / cn:.0f}x CPU), {sim:.3f} s simulated")
        print(f"   max |q_native - q_pythonfmu| over the run: {dq:.2e} rad")
        print(f"   all runs, wall [s]: pythonfmu {[round(t, 3) for t in times['pythonfmu']]}, "
              f"native {[round(t, 4) for t in times['native']]}")
        if not args.no_master:
            m = master_runs(tmp, walk_toml, fmus, args.steps)
            (mp, stp, _), (mn, stn, _) = m["pythonfmu"], m["native"]
            print("2. ga-walker walk (the orchestrator's master, fmpy), wall_time_stepping:")
            print(f"   pythonfmu pair {mp:.2f} s, native pair {mn:.2f} s: ratio {mp / mn:.1f}x; native real-time "
                  f"factor {sim / mn:.1f}x; strikes {stp}, {stn}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
