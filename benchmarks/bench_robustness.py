"""Robustness grid through the FMUs: step size x ordering x plant model error, both outer laws.

Run: ``python benchmarks/bench_robustness.py [--quick] [--links 2 3 5 10] [--csv FILE]``

Every row is one co-simulation of the project's controller and plant FMUs by the orchestrator
(``orchestrator.simulate``, in this process; the libcosim rows in a child process), T = 0.5 s.
The controller keeps its nominal model; the plant FMU's ``m[i]`` and ``J[i]`` are changed:

* ``x0.9`` / ``x1.1``: every ``m[i]`` and ``J[i]`` scaled by 0.9 / 1.1;
* ``rand``: independent per-link factors uniform in [0.9, 1.1] for ``m[i]`` and for ``J[i]``
  (``numpy.random.default_rng(--seed)``, 2n draws: first the n mass factors, then the n inertia
  factors; the factors are printed);
* ``nominal``: the plant as the controller models it.

The orchestrator sets the controller's ``sample_period`` to the step size and ``input_delay`` to
1 under ``jacobi`` (0 under ``gauss-seidel``); the law is the FMU parameter ``law`` (1 = the
sampled-data LQR, the default; 0 = the paper's Theorem 3 law).

Groups (targets printed in the header; each row is marked pass / FAIL against its group's):

1. 4-link default system, twice the default perturbation (every entry of the default system's
   ``[initialization.perturbation]`` doubled), h in {1, 2, 5} ms x {gauss-seidel, jacobi} x
   {x0.9, x1.1, rand}, for law 1 and law 0 side by side;
2. 4-link, four times the default perturbation, h = 1 ms, both orderings, nominal and x1.1,
   both laws;
3. libcosim (``orchestrator.libcosim_run.run_libcosim``, its fixed-step Jacobi algorithm) on the
   default system (default perturbation) at h = 1 ms, both laws, if libcosimpy is importable;
4. the grid of 1 for n in ``--links`` (default 2, 3, 5, 10) with the project's N-link system
   (``orchestrator.builtin_config(N)``: the FMUs' defaults; ``ga-walker run --links N`` runs the
   scenarios of ``orchestrator.scenarios`` instead, with their perturbation), law 1.  Those
   systems have no ``[initialization.perturbation]`` (they start on the reference), so they run
   as they are unless ``--nlink-perturbation S`` adds S times the scenarios' perturbation pattern
   (+5 mrad on q[1] and every constraint joint, -5 mrad on the GA joint).

Every row also reports the stance foot's ground force (the plant's ``grf_y``, ``friction_ratio``: least
vertical force, largest friction ratio; issue 17, not targets here).  ``--set COMPONENT.VAR=VALUE`` adds a
parameter to every row (``--set controller.lqr_mu=0``: the LQR without its contact bound).

The FMUs are built (or taken from the orchestrator's cache) once at the start and copied to a
temporary folder, so every row runs the same build even if the sources change during the run.
Nothing is asserted: the figures are printed (the machine is shared; wall times are noisy).
"""
from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import machine_info

H_LIST = (1e-3, 2e-3, 5e-3)
ORDERINGS = ("gauss-seidel", "jacobi")
ERRORS = ("x0.9", "x1.1", "rand")
T_STOP = 0.5

TARGETS = {
    "4-link 2x": {"err": 5e-3, "tau": 100.0,
                  "text": "no divergence, max |q - q_ref| at T <= 5e-3 rad, peak |tau| <= 100 N.m"},
    "4-link 4x": {"err": 15e-3, "tau": 160.0,
                  "text": "no divergence, max |q - q_ref| at T <= 15e-3 rad, peak |tau| <= 160 N.m"},
    "libcosim": {"err": 5e-3, "tau": None, "text": "no divergence, max |q - q_ref| at T <= 5e-3 rad"},
    "n-link": {"err": None, "tau": None, "text": "no divergence (figures reported)"},
}


# ---------------------------------------------------------------------------- systems
class Systems:
    """The project's N-link systems with a snapshot of their FMUs (one build for the whole run)."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.fmus: dict = {}
        self.nominal: dict = {}

    def fmu(self, kind: str, n: int) -> Path:
        from orchestrator.builtin import builtin_fmu
        key = (kind, n)
        if key not in self.fmus:
            src = builtin_fmu(kind, n)
            dst = self.folder / src.name
            shutil.copy2(src, dst)
            self.fmus[key] = dst
        return self.fmus[key]

    def config(self, n: int, pert_scale: float = 1.0, nlink_pert: float = 0.0):
        """``builtin_config(n)`` with the FMUs pointing at the snapshot and the perturbation scaled."""
        from orchestrator.config import builtin_config
        cfg = copy.deepcopy(builtin_config(n, stop_time=T_STOP))
        for name, spec in cfg.components.items():
            if spec.builtin is not None:
                spec.fmu = self.fmu(spec.builtin, n)
                spec.builtin = None
        pert = dict(cfg.initialization.perturbation)
        if pert:
            pert = {k: pert_scale * v for k, v in pert.items()}
        elif nlink_pert:
            ga = int(float(self.start_values("controller", n)["ga_joint"]))
            pert = {f"q[{i}]": nlink_pert * (-0.005 if i == ga else 0.005) for i in range(1, n + 1)}
        cfg.initialization.perturbation = pert
        return cfg

    def start_values(self, kind: str, n: int) -> dict:
        from fmpy import read_model_description
        key = (kind, n)
        if key not in self.nominal:
            md = read_model_description(str(self.fmu(kind, n)))
            self.nominal[key] = {v.name: v.start for v in md.modelVariables if v.causality == "parameter"}
        return self.nominal[key]

    def plant_parameters(self, n: int, error: str, seed: int) -> dict:
        """``plant.m[i]``, ``plant.J[i]`` overrides for a model error label."""
        if error == "nominal":
            return {}
        start = self.start_values("plant", n)
        m = [float(start[f"m[{i}]"]) for i in range(1, n + 1)]
        J = [float(start[f"J[{i}]"]) for i in range(1, n + 1)]
        fm, fJ = error_factors(n, error, seed)
        out = {f"plant.m[{i}]": m[i - 1] * fm[i - 1] for i in range(1, n + 1)}
        out.update({f"plant.J[{i}]": J[i - 1] * fJ[i - 1] for i in range(1, n + 1)})
        return out


def error_factors(n: int, error: str, seed: int):
    """(mass factors, inertia factors) of a model error label."""
    if error == "nominal":
        return [1.0] * n, [1.0] * n
    if error.startswith("x"):
        f = float(error[1:])
        return [f] * n, [f] * n
    import numpy as np
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.9, 1.1, size=2 * n)
    return f[:n].tolist(), f[n:].tolist()


# ---------------------------------------------------------------------------- one row
def _metrics(res, n: int) -> dict:
    """status, max |q - q_ref| at T, peak |tau|, saturation from a SimulationResult."""
    import numpy as np
    out = {"status": "ok" if res.status == 0 else ("guard" if res.status == 1 else "failed"),
           "message": " ".join(str(res.message).split()), "t_end": float(res.time[-1]) if len(res.time) else None,
           "err_T": None, "err_run": None, "tau_peak": None, "saturated": None, "foot_min": None,
           "grf_min": None, "ratio_max": None}
    t = np.asarray(res.time)
    if len(t):
        taus = [np.asarray(res[f"tau[{j}]"], float) for j in range(2, n + 1) if f"tau[{j}]" in res]
        if taus:
            out["tau_peak"] = float(np.nanmax(np.abs(np.array(taus))))
        if all(f"q[{i}]" in res and f"q_ref[{i}]" in res for i in range(1, n + 1)):
            err = np.array([np.asarray(res[f"q[{i}]"]) - np.asarray(res[f"q_ref[{i}]"]) for i in range(1, n + 1)])
            out["err_run"] = float(np.nanmax(np.abs(err)))
            k = int(np.argmin(np.abs(t - T_STOP)))
            if abs(t[k] - T_STOP) < 1e-9:
                out["err_T"] = float(np.max(np.abs(err[:, k])))
        if "saturated" in res:
            out["saturated"] = int(np.nanmax(res["saturated"]))
        try:
            from orchestrator.results import summarize
            s = summarize(res)
            out["foot_min"] = s.get("min_foot_height")
            out["grf_min"], out["ratio_max"] = s.get("min_grf_y"), s.get("max_friction_ratio")
        except Exception:  # a summary that cannot be made leaves the columns empty
            pass
    return out


def run_row(systems: Systems, n: int, h: float, ordering: str, error: str, law: int, pert_scale: float,
            seed: int, nlink_pert: float = 0.0, extra: dict = None) -> dict:
    import orchestrator
    cfg = systems.config(n, pert_scale, nlink_pert)
    params = {"controller.law": law, **(extra or {})}
    params.update(systems.plant_parameters(n, error, seed))
    t0 = time.perf_counter()
    try:
        res = orchestrator.simulate(cfg, step_size=h, stop_time=T_STOP, ordering=ordering, parameters=params,
                                    plots=False)
        m = _metrics(res, n)
    except Exception as e:  # a ConfigError or anything the orchestrator raises: report it as a row
        m = {"status": "error", "message": f"{type(e).__name__}: {' '.join(str(e).split())}", "t_end": None,
             "err_T": None, "err_run": None, "tau_peak": None, "saturated": None}
    m["wall"] = time.perf_counter() - t0
    m.update(n=n, h=h, ordering=ordering, error=error, law=law, master="orchestrator",
             pert=pert_scale if n == 4 else nlink_pert)
    return m


_LIBCOSIM_CHILD = r"""
import json, sys, time
sys.path.insert(0, {here!r})
from bench_robustness import Systems, _metrics, T_STOP
from pathlib import Path
from orchestrator.libcosim_run import run_libcosim, libcosim_available
if not libcosim_available():
    print(json.dumps({{"unavailable": True}}), flush=True)
    sys.exit(0)
systems = Systems(Path({folder!r}))
systems.fmus = {{tuple(json.loads(k)): Path(v) for k, v in json.loads({fmus!r}).items()}}
out = []
for law in {laws!r}:
    cfg = systems.config(4, 1.0)
    t0 = time.perf_counter()
    try:
        res = run_libcosim(cfg, step_size={h!r}, stop_time=T_STOP, parameters={{"controller.law": law, **{extra!r}}},
                           echo_log=False)
        m = _metrics(res, 4)
    except Exception as e:
        m = {{"status": "error", "message": type(e).__name__ + ": " + " ".join(str(e).split()), "t_end": None,
             "err_T": None, "err_run": None, "tau_peak": None, "saturated": None}}
    m["wall"] = time.perf_counter() - t0
    m.update(n=4, h={h!r}, ordering="jacobi", error="nominal", law=law, master="libcosim", pert=1.0)
    out.append(m)
print(json.dumps(out), flush=True)
"""


def run_libcosim_rows(systems: Systems, h: float, laws, extra: dict = None) -> list:
    """The libcosim rows, in a child process (libcosim aborts the process on some FMU failures)."""
    try:
        import libcosimpy  # noqa: F401
    except ImportError:
        return []
    systems.fmu("plant", 4)
    systems.fmu("controller", 4)
    fmus = json.dumps({json.dumps(list(k)): str(v) for k, v in systems.fmus.items() if k[1] == 4})
    code = _LIBCOSIM_CHILD.format(here=str(Path(__file__).resolve().parent), folder=str(systems.folder),
                                  fmus=fmus, laws=list(laws), h=h, extra=dict(extra or {}))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=1800)
    lines = [ln for ln in proc.stdout.strip().splitlines() if ln.startswith(("[", "{"))]
    if proc.returncode != 0 or not lines:
        tail = " ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:])
        return [{"status": "error", "message": f"libcosim child exited with {proc.returncode}: {tail}",
                 "t_end": None, "err_T": None, "err_run": None, "tau_peak": None, "saturated": None,
                 "wall": time.perf_counter() - t0, "n": 4, "h": h, "ordering": "jacobi", "error": "nominal",
                 "law": law, "master": "libcosim", "pert": 1.0} for law in laws]
    data = json.loads(lines[-1])
    if isinstance(data, dict) and data.get("unavailable"):
        return []
    return data


# ---------------------------------------------------------------------------- table
def judge(row: dict, group: str) -> str:
    tg = TARGETS[group]
    if row["status"] != "ok":
        return "FAIL"
    if row["err_T"] is None or not math.isfinite(row["err_T"]):
        return "FAIL"
    ok = True
    if tg["err"] is not None and not row["err_T"] <= tg["err"]:
        ok = False
    if tg["tau"] is not None and not (row["tau_peak"] is not None and row["tau_peak"] <= tg["tau"]):
        ok = False
    return "pass" if ok else "FAIL"


def _f(x, fmt):
    return "-" if x is None else fmt.format(x)


HEADER = (f"{'group':<10s} {'master':<12s} {'n':>2s} {'h[ms]':>5s} {'ordering':<12s} {'model':<7s} {'law':>3s} "
          f"{'status':<10s} {'|q-q_ref|@T':>11s} {'run max':>8s} {'max|tau|':>9s} {'foot':>6s} {'grf_y':>7s} "
          f"{'ratio':>6s} {'wall[s]':>7s}  target")


def fmt_row(row: dict) -> str:
    status = row["status"]
    if status != "ok" and row.get("t_end") is not None:
        status = f"{status}@{row['t_end']:.3g}"
    return (f"{row['group']:<10s} {row['master']:<12s} {row['n']:>2d} {row['h'] * 1e3:>5g} {row['ordering']:<12s} "
            f"{row['error']:<7s} {row['law']:>3d} {status:<10s} {_f(row['err_T'], '{:11.2e}'):>11s} "
            f"{_f(row['err_run'], '{:8.3f}'):>8s} "
            f"{_tau(row['tau_peak'])} {_f(row.get('foot_min'), '{:+.3f}'):>6s} {_grf(row.get('grf_min'))} "
            f"{_ratio(row.get('ratio_max'))} {row['wall']:7.2f}  {row['verdict']}")


def _grf(x):
    return f"{'-':>7s}" if x is None else (f"{x:7.1f}" if abs(x) < 1e5 else f"{x:7.0e}")


def _ratio(x):
    return f"{'-':>6s}" if x is None else (f"{x:6.2f}" if abs(x) < 1e3 else f"{x:6.0e}")


def _tau(x):
    if x is None:
        return f"{'-':>9s}"
    return f"{x:9.1f}" if abs(x) < 1e5 else f"{x:9.1e}"


def _machine() -> str:
    return machine_info(libraries=False)


# ---------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the 4-link grid (group 1) with law 1")
    ap.add_argument("--links", type=int, nargs="*", default=[2, 3, 5, 10],
                    help="n for the N-link grids (default 2 3 5 10; give none to skip)")
    ap.add_argument("--laws", type=int, nargs="+", default=[1, 0], choices=[0, 1],
                    help="laws for the 4-link groups (default 1 0)")
    ap.add_argument("--no-4link", action="store_true", help="skip group 1 (the 4-link grid)")
    ap.add_argument("--no-4x", action="store_true", help="skip group 2 (4x perturbation)")
    ap.add_argument("--no-libcosim", action="store_true", help="skip group 3 (libcosim)")
    ap.add_argument("--seed", type=int, default=12345, help="seed of the random model error (default 12345)")
    ap.add_argument("--nlink-perturbation", type=float, default=0.0, metavar="S",
                    help="N-link systems (n != 4): add S x the scenarios' perturbation pattern (default 0: "
                         "run them as they are, on the reference)")
    ap.add_argument("--blas-threads", type=int, help="set OPENBLAS_NUM_THREADS / OMP_NUM_THREADS / "
                    "MKL_NUM_THREADS before numpy is imported (default: leave the environment alone)")
    ap.add_argument("--csv", help="write every row (with the full messages) to this CSV file")
    ap.add_argument("--set", action="append", default=[], metavar="COMPONENT.VAR=VALUE",
                    help="an extra parameter for every row, e.g. --set controller.lqr_mu=0 (the LQR without its "
                         "contact bound); repeatable")
    args = ap.parse_args(argv)
    extra = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep or "." not in name:
            ap.error(f"--set {item!r}: expected COMPONENT.VAR=VALUE")
        extra[name.strip()] = float(value)
    if args.blas_threads is not None:
        for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[k] = str(args.blas_threads)
    if args.quick:
        args.laws, args.links, args.no_4x, args.no_libcosim = [1], [], True, True

    print("machine:\n  " + _machine().replace("\n", "\n  "))
    print(f"command: python benchmarks/bench_robustness.py {' '.join(argv if argv is not None else sys.argv[1:])}")
    print("targets:")
    for g, tg in TARGETS.items():
        print(f"  {g:<10s} {tg['text']}")
    tmp = tempfile.TemporaryDirectory(prefix="bench-robustness-")
    systems = Systems(Path(tmp.name))
    t_build = time.perf_counter()
    for attempt in range(4):
        # the sources may change while the FMUs are built: snapshot again until every FMU of a kind
        # is of one source version (the hash at the end of the cached name)
        systems.fmus.clear()
        systems.nominal.clear()
        try:
            for n in sorted({4, *args.links}):
                systems.fmu("plant", n)
                systems.fmu("controller", n)
        except Exception as e:  # BuildError: the project's FMUs cannot be built from the current sources
            print(f"error: cannot build the FMUs: {type(e).__name__}: {e}")
            tmp.cleanup()
            return 1
        versions = {kind: {p.stem.rsplit("-", 1)[-1] for (k, _), p in systems.fmus.items() if k == kind}
                    for kind in ("plant", "controller")}
        if all(len(v) == 1 for v in versions.values()):
            break
        print(f"warning: the FMU sources changed during the snapshot ({versions}); snapshot again")
    print(f"FMUs (built or taken from the cache in {time.perf_counter() - t_build:.1f} s, then copied): "
          + ", ".join(p.name for p in systems.fmus.values()))
    base4 = systems.config(4, 1.0).initialization.perturbation
    print(f"4-link default perturbation: {base4}; group 1 uses 2x, group 2 4x, libcosim 1x")
    for n in sorted({4, *args.links}):
        fm, fJ = error_factors(n, "rand", args.seed)
        print(f"rand factors n = {n:2d} (seed {args.seed}): m " + " ".join(f"{f:.3f}" for f in fm)
              + " | J " + " ".join(f"{f:.3f}" for f in fJ))
    for n in args.links:
        if n == 4:
            continue
        p = systems.config(n, 2.0, args.nlink_perturbation).initialization.perturbation
        print(f"{n}-link system: " + (f"perturbation {p}" if p else
                                        "no [initialization.perturbation] (starts on the reference)"))
    print()
    print("columns: |q-q_ref|@T = max over joints at t = 0.5 s [rad]; run max = max over joints and the whole "
          "run [rad]; max|tau| = peak |tau[j]| over the run [N.m]; "
          "foot = lowest swing foot y[N] on (0.05 T, 0.95 T) [m] (the summary's min_foot_height; "
          "not a target); grf_y = least vertical ground force on the stance foot [N], ratio = largest friction "
          "ratio |grf_x|/grf_y (the plant's means over each step; not targets: docs/contact.md); "
          "wall = the whole simulate() call [s] (load, design, stepping)")
    if extra:
        print(f"every row also sets {extra}")
    print(HEADER)
    sys.stdout.flush()

    rows = []

    def emit(row, group):
        row["group"] = group
        row["verdict"] = judge(row, group)
        rows.append(row)
        print(fmt_row(row), flush=True)

    t_all = time.perf_counter()
    for h in ([] if args.no_4link else H_LIST):
        for ordering in ORDERINGS:
            for error in ERRORS:
                for law in args.laws:
                    emit(run_row(systems, 4, h, ordering, error, law, 2.0, args.seed, extra=extra), "4-link 2x")
    if not args.no_4x:
        for ordering in ORDERINGS:
            for error in ("nominal", "x1.1"):
                for law in args.laws:
                    emit(run_row(systems, 4, 1e-3, ordering, error, law, 4.0, args.seed, extra=extra), "4-link 4x")
    if not args.no_libcosim:
        lc = run_libcosim_rows(systems, 1e-3, args.laws, extra)
        if not lc:
            print("libcosim: libcosimpy is not importable; skipped")
        for row in lc:
            emit(row, "libcosim")
    for n in args.links:
        if n == 4:
            continue
        for h in H_LIST:
            for ordering in ORDERINGS:
                for error in ERRORS:
                    emit(run_row(systems, n, h, ordering, error, 1, 2.0, args.seed, args.nlink_perturbation,
                                 extra), "n-link")
    total = time.perf_counter() - t_all

    print()
    print(f"{len(rows)} runs in {total:.0f} s")
    print("summary (pass / runs; worst |q - q_ref| at T of the completed runs; worst peak |tau|):")
    keys = []
    for r in rows:
        k = (r["group"], r["master"], r["n"], r["law"])
        if k not in keys:
            keys.append(k)
    for k in keys:
        sel = [r for r in rows if (r["group"], r["master"], r["n"], r["law"]) == k]
        npass = sum(r["verdict"] == "pass" for r in sel)
        errs = [r["err_T"] for r in sel if r["err_T"] is not None]
        taus = [r["tau_peak"] for r in sel if r["tau_peak"] is not None]
        stopped = sum(r["status"] != "ok" for r in sel)
        walls = sorted(r["wall"] for r in sel)
        print(f"  {k[0]:<10s} {k[1]:<12s} n = {k[2]:2d} law {k[3]}: {npass:2d}/{len(sel):2d} pass, "
              f"{stopped:2d} stopped, worst err@T {_f(max(errs) if errs else None, '{:.2e}')} rad, "
              f"worst peak |tau| {_tau(max(taus) if taus else None).strip()} N.m, "
              f"median wall {walls[len(walls) // 2]:.2f} s")
    stops = [r for r in rows if r["status"] != "ok"]
    if stops:
        print()
        print("messages of the runs that stopped:")
        for r in stops:
            msg = r["message"]
            if len(msg) > 400:
                msg = msg[:400] + " ..."
            print(f"  [{r['group']}, {r['master']}, n = {r['n']}, h = {r['h'] * 1e3:g} ms, {r['ordering']}, "
                  f"{r['error']}, law {r['law']}] {r['status']}: {msg}")
    if args.csv:
        fields = ["group", "master", "n", "h", "ordering", "error", "law", "pert", "status", "t_end", "err_T",
                  "err_run", "tau_peak", "saturated", "foot_min", "grf_min", "ratio_max", "wall", "verdict", "message"]
        with open(args.csv, "w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow(r)
        print(f"\nwrote {args.csv}")
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
