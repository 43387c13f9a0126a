"""What streaming results.csv costs: the default run with the results streamed, and without.

Run: ``python benchmarks/bench_streaming.py [--repeat R] [--quick]``

Three ways to run a system and write its results.csv (no pictures), the median of ``R``
repetitions each, interleaved (the order rotates every repetition, so that a change of the
machine's load hits all three alike):

``bare``
    ``Master(system).run()``, then :func:`orchestrator.api.write_outputs`: the rows kept in memory
    and written at the end, no supervisor thread (the run before issue 16);
``off``
    :func:`orchestrator.api.run_to_folder` with ``stream=False`` (``ga-walker run --no-stream``):
    the supervisor thread, the CSV written at the end;
``on``
    :func:`orchestrator.api.run_to_folder` (``ga-walker run``): the supervisor flushes the new rows
    to results.csv every 0.5 s of wall time while the run goes, the last ones at its end.

For each: the whole call (load and initialize the FMUs, step, free, write the files) and the
stepping loop alone (from the exchange at t0 to the last point), in wall time and in the CPU time
of the process (every thread: the supervisor's flushes count), and the overhead of ``on`` over
``bare`` in %. On a loaded machine the CPU times are the steadier figures. Two systems: the default scenario (h = 1 ms, 500 steps, about 0.3 s of stepping: the
issue's budget is 5 % of this run), and a long run (h = 0.1 ms, 5000 steps, the paper's law so
that the controller's design does not depend on h), in which the rows are flushed many times
while the run goes. The runs happen in a child process that never imports the FMUs' packages.

Machines are shared and noisy: compare the three of the same run.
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

CASES = {
    "default scenario (h = 1 ms, 500 steps)": {},
    "long run (h = 0.1 ms, 5000 steps, law 0)": {"step_size": 1e-4, "parameters": {"controller.law": 0}},
}
MODES = ("bare", "off", "on")
#: wall time of the whole call and of the stepping loop, CPU time of the same
KINDS = ("wall", "wall_stepping", "cpu", "cpu_stepping")


def _worker(repeat: int, folder: str) -> dict:
    """All runs (a child process that has not imported the project's FMU packages)."""
    assert "plant_fmu" not in sys.modules and "controller_fmu" not in sys.modules
    from orchestrator.api import run_to_folder, write_outputs
    from orchestrator.check import resolve_system
    from orchestrator.config import default_config
    from orchestrator.master import Master

    out: dict = {}
    for label, overrides in CASES.items():
        system = resolve_system(default_config().with_overrides(**overrides))
        figures = {m: {k: [] for k in KINDS} for m in MODES}
        for r in range(repeat + 1):                      # repetition 0 warms the caches up, not counted
            order = MODES[r % 3:] + MODES[:r % 3]
            for mode in order:
                target = Path(folder) / mode
                marks = {}

                def progress(k, K):
                    if k in (0, K):
                        marks[k] = (time.perf_counter(), time.process_time())

                t0, c0 = time.perf_counter(), time.process_time()
                if mode == "bare":
                    res = Master(system).run(progress=progress)
                    write_outputs(res, target, plots=False)
                else:
                    res, _ = run_to_folder(system, target, plots=False, stream=mode == "on", progress=progress)
                t1, c1 = time.perf_counter(), time.process_time()
                if res.status != 0:
                    raise RuntimeError(f"{label}, {mode}: {res.message}")
                if r:
                    (a, ca), (b, cb) = marks[0], marks[max(marks)]
                    for kind, value in zip(KINDS, (t1 - t0, b - a, c1 - c0, cb - ca)):
                        figures[mode][kind].append(value)
        same = len({(Path(folder) / m / "results.csv").read_bytes() for m in MODES}) == 1
        out[label] = {"figures": figures, "identical": same, "rows": len(res.time)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7, help="repetitions per figure (median)")
    ap.add_argument("--quick", action="store_true", help="smoke run: one repetition")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    repeat = 1 if args.quick else args.repeat
    if args.worker:
        print(json.dumps(_worker(repeat, args.worker)))
        return 0
    print("machine:\n  " + machine_info(libraries=False, blas=False).replace("\n", "\n  "))
    print(f"median of {repeat} repetitions (after one warm-up), modes interleaved")
    with tempfile.TemporaryDirectory(prefix="bench-streaming-") as folder:
        data = child_json(Path(__file__).resolve(), "--repeat", repeat, "--worker", folder)
    for label, d in data.items():
        med = {m: {k: statistics.median(v) for k, v in d["figures"][m].items()} for m in MODES}
        print(f"\n{label}: {d['rows']} rows; results.csv identical in the three modes: {d['identical']}")
        print(f"  {'mode':<6} {'wall, whole [s]':>16} {'wall, stepping [s]':>19} {'CPU, whole [s]':>15} "
              f"{'CPU, stepping [s]':>18}")
        for m in MODES:
            print(f"  {m:<6} " + " ".join(f"{med[m][k]:>{w}.3f}" for k, w in zip(KINDS, (16, 19, 15, 18))))
        print("  streaming overhead (on over bare): " + ", ".join(
            f"{k.replace('_', ' ')} {100 * (med['on'][k] - med['bare'][k]) / med['bare'][k]:+.1f} %" for k in KINDS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
