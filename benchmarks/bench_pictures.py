"""What the pictures cost a ``ga-walker run``: the whole command with its pictures against ``--no-plots``.

Run: ``python benchmarks/bench_pictures.py [--repeat R] [--links N]``

In one run, with the FMUs already cached (a first ``run --no-plots`` builds them if needed):

* ``R`` repetitions (default 3) of ``ga-walker run --no-plots`` and ``ga-walker run`` of the same scenario (the
  paper's single step, or ``--links N``'s), interleaved (the order swaps every repetition), each into a fresh
  folder: the wall time of the whole command, the time until its summary is printed (the summary's ``status``
  line read from its stdout), and the CPU time of the command and its children (the drawing process included);
  a repetition in which an FMU was rebuilt (``ga-walker: building`` on stderr: another source version) is
  measured again;
* the medians and their ratio, ``run / run --no-plots`` (the target: <= 2), and the ratio of each pair;
* where the drawing time goes: in a child process, the import of matplotlib and each picture of
  :func:`orchestrator.plots.make_plots` drawn from the run's results.csv, in order, one after the other.

Machines are shared and noisy: the ratio of the same run is the figure; the load average is printed.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import machine_info

PY = sys.executable
#: in a child process: how long matplotlib's import and each picture take, from a results CSV
BREAKDOWN = r"""
import json, sys, time
t0 = time.perf_counter()
from orchestrator.results import read_results
from orchestrator import plots
result = read_results(sys.argv[1])
t1 = time.perf_counter()
plots._plt()
t2 = time.perf_counter()
marks = []
plots.make_plots(result, sys.argv[2], progress=lambda name, k, n, frame, frames: frame == 0 and marks.append(
    (name, time.perf_counter())))
end = time.perf_counter()
times = {name: (marks[i + 1][1] if i + 1 < len(marks) else end) - t for i, (name, t) in enumerate(marks)}
print(json.dumps({"read the CSV": t1 - t0, "import matplotlib": t2 - t1, **times}))
"""


def _command(plots: bool, out: Path, links: int | None) -> list:
    cmd = [PY, "-m", "orchestrator", "run", "--out", str(out)]
    if links is not None:
        cmd += ["--links", str(links)]
    return cmd + ([] if plots else ["--no-plots"])


def _timed(cmd: list) -> dict:
    """Wall time of ``cmd``, the time until its summary's status line, CPU of it and its children."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    summary_at = None
    out_lines = []
    for line in proc.stdout:
        out_lines.append(line)
        if summary_at is None and line.startswith("status "):
            summary_at = time.monotonic() - start
    stderr = proc.stderr.read()
    proc.wait()
    wall = time.monotonic() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {proc.returncode}:\n{stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall": wall, "summary": summary_at, "cpu": cpu, "rebuilt": "ga-walker: building" in stderr}


def _measure(plots: bool, folder: Path, links, tag: str) -> dict:
    for attempt in range(5):
        got = _timed(_command(plots, folder / f"{tag}-{attempt}", links))
        if not got["rebuilt"]:
            return got
        print(f"  ({tag}: an FMU was rebuilt, measured again)", flush=True)
    raise SystemExit("an FMU was rebuilt in five attempts in a row: its sources keep changing")


def _breakdown(csv: Path, folder: Path) -> dict:
    out = folder / "breakdown"
    out.mkdir()
    proc = subprocess.run([PY, "-c", BREAKDOWN, str(csv), str(out)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr[-2000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="repetitions of each command (default 3)")
    ap.add_argument("--links", type=int, help="the scenario of run --links N (default: the paper's step)")
    args = ap.parse_args(argv)
    print(machine_info(libraries=False, blas=False))
    scenario = f"ga-walker run --links {args.links}" if args.links else "ga-walker run (the paper's single step)"
    print(f"scenario: {scenario}; {args.repeat} repetitions, interleaved\n", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench-pictures-") as tmp:
        folder = Path(tmp)
        warm = _timed(_command(False, folder / "warm-up", args.links))
        if warm["rebuilt"]:
            print(f"(the warm-up built the FMUs: {warm['wall']:.1f} s)")
        samples = {"no-plots": [], "plots": []}
        for k in range(args.repeat):
            order = ("no-plots", "plots") if k % 2 == 0 else ("plots", "no-plots")
            for mode in order:
                samples[mode].append(_measure(mode == "plots", folder, args.links, f"{mode}-{k}"))
            pair = samples["plots"][-1]["wall"] / samples["no-plots"][-1]["wall"]
            print(f"repetition {k + 1}: run --no-plots {samples['no-plots'][-1]['wall']:.2f} s, run "
                  f"{samples['plots'][-1]['wall']:.2f} s, ratio {pair:.2f}", flush=True)
        print()
        print(f"{'median of ' + str(args.repeat):<28} {'whole command':>14} {'to the summary':>15} {'CPU':>8}")
        med = {}
        for mode, label in (("no-plots", "ga-walker run --no-plots"), ("plots", "ga-walker run")):
            med[mode] = {key: statistics.median(s[key] for s in samples[mode]) for key in ("wall", "summary", "cpu")}
            print(f"{label:<28} {med[mode]['wall']:>12.2f} s {med[mode]['summary']:>13.2f} s "
                  f"{med[mode]['cpu']:>6.2f} s")
        ratio = med["plots"]["wall"] / med["no-plots"]["wall"]
        pairs = [p["wall"] / n["wall"] for p, n in zip(samples["plots"], samples["no-plots"])]
        print(f"\nratio run / run --no-plots (medians, whole command): {ratio:.2f}   (target <= 2: "
              f"{'met' if ratio <= 2 else 'missed'}); each pair: {', '.join(f'{r:.2f}' for r in pairs)}")
        csv = folder / "plots-0-0" / "results.csv"
        if not csv.is_file():
            csv = next(folder.glob("plots-*/results.csv"))
        parts = _breakdown(csv, folder)
        print("\nwhere the drawing time goes (one child process, in order, from the run's results.csv):")
        for name, sec in parts.items():
            print(f"  {name:<26} {sec:6.2f} s")
        print(f"  {'pictures in all':<26} {sum(v for k, v in parts.items() if k.endswith(('.png', '.gif'))):6.2f} s")
    try:
        print(f"\nload average {os.getloadavg()[0]:.2f} at the end")
    except OSError:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
