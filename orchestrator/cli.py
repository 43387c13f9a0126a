"""Command line: ``ga-walker`` / ``python -m orchestrator``.

Commands: ``run``, ``build``, ``validate``, ``plot``, ``export-ssp``, ``cache``, ``sweep``, ``gait``
(``--help`` on each).
Exit codes: 0 success; 1 a run that did not complete (an FMU failure or a
guard), or a build that failed; 2 bad input (configuration, FMU file, step
size, stop time, output folder), with nothing written; a run stopped by a
signal, its results written: 128 + the signal's number (SIGHUP 129, SIGINT
130, SIGTERM 143); a run stopped by ``--timeout``, its results written: 124
(the same when a hung FMU call had to be abandoned, see
:mod:`orchestrator.supervise`).  ``gait`` runs
``python -m plant_fmu gait ARGS...`` in a subprocess and returns its exit code
(0 converged, 1 no periodic gait found, 2 bad arguments).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import subprocess
import sys
from pathlib import Path

EXIT_OK, EXIT_RUN_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def _err(msg: str) -> None:
    print(f"ga-walker: error: {msg}", file=sys.stderr)


def _parse_value(text: str):
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _add_run_options(p) -> None:
    """The options of ``run`` (shared by ``walk``)."""
    p.add_argument("config", nargs="?",
                   help="system configuration (.toml or .ssp); default: the embedded default system")
    p.add_argument("--links", "-n", type=int,
                   help="without CONFIG: the project's scenario for N links, 2 <= N <= " + str(_max_links())
                        + " (the controller's design for N, "
                        "link lengths that keep the swing foot above the ground for N = 3, 5, the start "
                        "perturbation); N = 4 is the default scenario. Prints which scenario ran")
    p.add_argument("--out", "-o", default="results", help="output folder (default: ./results)")
    p.add_argument("--step", type=float, help="communication step size h [s] (overrides the configuration)")
    p.add_argument("--stop", type=float, help="stop time [s]")
    p.add_argument("--start", type=float, help="start time [s]")
    p.add_argument("--ordering", choices=["gauss-seidel", "jacobi"], help="signal exchange ordering")
    p.add_argument("--set", action="append", default=[], metavar="COMPONENT.VAR=VALUE",
                   help="set a parameter or start value, e.g. --set controller.theta=24 (repeatable)")
    p.add_argument("--inputs", action="append", default=[], metavar="FILE.toml",
                   help="add the [[inputs]] tables of FILE (time-varying signals on FMU inputs: pulse, step or "
                        "table; docs/orchestrator.md, \"Input signals\") after the configuration's own (repeatable)")
    p.add_argument("--push", action="append", default=[], metavar="START,DURATION,FORCE_X[,FORCE_Y]",
                   help="push the walker at the hip: a pulse of FORCE_X newtons (and FORCE_Y) on the plant's input "
                        "F_ext_x (F_ext_y) from START for DURATION seconds, applied on the communication points inside "
                        "[START, START + DURATION) (repeatable; the impulse is FORCE x DURATION when START and "
                        "DURATION are multiples of the step)")
    p.add_argument("--no-plots", action="store_true", help="write only results.csv and summary.json")
    p.add_argument("--no-gif", action="store_true", help="skip the animated GIF")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no summary table")
    p.add_argument("--timeout", type=float, metavar="SECONDS",
                   help="wall-clock limit of the run: past it the run stops at its next communication point "
                        "with its results written (exit 124); an FMU that hangs inside a call is abandoned 5 s "
                        "later, with what was recorded written")
    p.add_argument("--no-stream", action="store_true",
                   help="keep the results in memory and write results.csv at the end (default: written as the "
                        "run goes, flushed every 0.5 s, so that a killed run keeps its rows)")


def _files_text() -> tuple[str, str]:
    """The file lists of ``run --help`` and ``plot --help``, from :data:`orchestrator.api.RESULT_FILES`."""
    from .api import DATA_FILES
    from .plots import PLOT_FILES, WALKING_PLOT_FILES
    every = [p for p in PLOT_FILES if p not in WALKING_PLOT_FILES]
    pictures = ", ".join(every) + " (and for a walking plant " + ", ".join(WALKING_PLOT_FILES) + ")"
    data = ", ".join(f + " (wall time, real-time factor)" if f == "timing.json" else f for f in DATA_FILES)
    return data + ", " + pictures, pictures


RUN_FILES_TEXT, PLOT_FILES_TEXT = _files_text()


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ga-walker",
        description="Co-simulate the GA-embedding walking controller and the n-link plant FMUs "
                    "(or FMUs from other tools) with fmpy.",
        epilog="Exit codes: 0 success, 1 run stopped early or build failed, 2 bad input; a run stopped by a signal "
               "128 + its number (SIGHUP 129, SIGINT 130, SIGTERM 143), by --timeout 124, its results written.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    _add_run_parser(sub)
    _add_walk_parser(sub)
    _add_design_parser(sub)
    _add_build_parser(sub)
    _add_file_parsers(sub)
    _add_sweep_parser(sub)
    _add_env_parser(sub)
    _add_gait_parser(sub)
    return p


def _add_run_parser(sub) -> None:
    """The ``run`` command."""
    r = sub.add_parser("run", help="co-simulate a system (default: the 4-link default scenario)",
                       description="Co-simulate a system configuration (.toml, or an .ssp archive). Without "
                                   "CONFIG, runs the embedded default: the 4-link step of the default scenario "
                                   "(T = 0.5 s, h = 1 ms, Gauss-Seidel). Writes into --out: " + RUN_FILES_TEXT
                                   + ", as far as the recorded outputs allow; the files of a previous run there that "
                                   "this one does not write are removed (no other file). Exit 0 when the run "
                                   "reaches its stop time -- a one-step run also when its swing foot went under "
                                   "the ground (that plant has no ground contact; the summary and a warning say "
                                   "so) -- 1 when it stopped early, 2 for bad input (nothing written).")
    _add_run_options(r)


def _add_walk_parser(sub) -> None:
    """The ``walk`` command."""
    w = sub.add_parser("walk", help="walk K steps (a designed gait, or CONFIG's walker)",
                       description="Walk K heel strikes: run with the plant in walking mode and a stop after K impacts "
                                   "(a guard on the plant's steps output with outcome \"done\"). Without CONFIG: a "
                                   "designed gait (docs/gait_design.md) of the N-link walker (--links, even; default "
                                   "4) at --speed (default 0.8 m/s; 0.6 for N = 2), designed by `ga-walker "
                                   "design-gait` (for 4 links with --robust: a gait set over slopes, the slope "
                                   "measured at each heel strike) or taken from the shipped gaits and the cache. Takes "
                                   "every option of run; --stop is the longest the walk may take (default 3 K T: K the "
                                   "--steps, T the controller's step duration, its parameter T). Writes what run "
                                   "writes; summary.json has steps, speed, steady_speed, peak_torque, per_step, "
                                   "step_length, cost_of_transport, max_abs_eigenvalue (with the reason when it cannot "
                                   "be estimated). --push START,DURATION,FX[,FY] pushes the walker at the hip (pulses "
                                   "on the plant's inputs F_ext_x, F_ext_y). Exit 0 when the K steps were walked, 1 "
                                   "when the walker fell or the time ran out first, 2 for bad input (odd N).")
    _add_run_options(w)
    w.add_argument("--steps", type=int, default=10, help="heel strikes to walk (default 10)")
    w.add_argument("--speed", type=float, metavar="V",
                   help="without CONFIG: walk the gait designed for V m/s (designed now, or from the cache)")


def _add_design_parser(sub) -> None:
    """The ``design-gait`` command."""
    sub.add_parser("design-gait", add_help=False,
                   help="design a periodic, hybrid-invariant gait at a speed and slope (passes its arguments "
                        "to `python -m controller_fmu design-gait`; `ga-walker design-gait --help`)",
                   description=DESIGN_DESCRIPTION)


def _add_build_parser(sub) -> None:
    """The ``build`` command."""
    b = sub.add_parser("build", help="build the project's plant and controller FMUs for N links",
                       description="Build the project's FMUs (in a subprocess) into a folder, then validate them "
                                   "with fmpy.")
    b.add_argument("--links", "-n", type=int, default=4,
                   help=f"number of links N, 2 <= N <= {_max_links()} (default 4)")
    b.add_argument("--out", "-o", default="fmus", help="output folder (default: ./fmus)")
    b.add_argument("--only", choices=["plant", "controller"], help="build only this FMU")
    b.add_argument("--native", action="store_true",
                   help="the native C FMUs (plant_native_<N>links.fmu, controller_native_<N>links.fmu, compiled now "
                        "with the machine's C compiler; no Python at run time); the native controller has its default "
                        "parameters fixed at build (other parameters: python -m controller_fmu build --native "
                        "--config/--param)")


def _add_file_parsers(sub) -> None:
    """The ``validate, export-ssp, plot and cache`` commands."""
    v = sub.add_parser("validate", help="validate FMUs (fmpy) and check a configuration against them",
                       description="Check a system configuration against its FMUs' model descriptions and run "
                                   "fmpy.validation.validate_fmu on each FMU. Exit 2 on any problem.")
    v.add_argument("config", nargs="?", help="system configuration (.toml); default: the embedded default")
    v.add_argument("--fmu", action="append", default=[], help="also validate this FMU file (repeatable)")

    e = sub.add_parser("export-ssp", help="write the system as an SSP archive (libcosim loads it)",
                       description="Write the system as an .ssp archive: SystemStructure.ssd (components, "
                                   "parameter values including the plant start computed by the initialization "
                                   "sequence, connections, the fixed step as an OSP annotation) and the FMUs. "
                                   "libcosim runs it; `ga-walker run FILE.ssp` runs it like the original.")
    e.add_argument("config", nargs="?", help="system configuration (.toml or .ssp); default: the embedded default")
    e.add_argument("--out", "--output", "-o", dest="output", default="system.ssp",
                   help="destination .ssp file (default: ./system.ssp; --out like every other command, --output "
                        "also works)")
    e.add_argument("--step", type=float, help="communication step size h [s]")
    e.add_argument("--stop", type=float, help="stop time [s]")
    e.add_argument("--ordering", choices=["gauss-seidel", "jacobi"], help="signal exchange ordering")
    e.add_argument("--inputs", action="append", default=[], metavar="FILE.toml",
                   help="add the [[inputs]] tables of FILE (SSP cannot express them: kept in the ga-walker annotation "
                        "only, said on stderr)")

    pl = sub.add_parser("plot", help="draw the pictures from a results CSV",
                        description="Draw the pictures of `run` from a results CSV it wrote: " + PLOT_FILES_TEXT
                                    + ", as far as the recorded outputs allow (its summary.json, if next to it, "
                                    "gives the link lengths; otherwise they are measured from x[i], y[i]). The "
                                    "pictures of that list already in --out that this CSV does not give are removed; "
                                    "no other file is touched.")
    pl.add_argument("csv", help="results CSV")
    pl.add_argument("--out", "-o", help="output folder (default: the CSV's folder)")
    pl.add_argument("--no-gif", action="store_true", help="skip the animated GIF")

    c = sub.add_parser("cache", help="show or clear the cache (built FMUs, unpacked SSP archives)",
                       description="Show what the cache folder holds ($GA_WALKER_CACHE, default ~/.cache/ga-walker: "
                                   "fmus/ the project's FMUs built for N links, ssp/ unpacked SSP archives, designs/ "
                                   "the controller's designs), each cached FMU checked against its recorded size and "
                                   "SHA-256; `clear` removes it all (FMUs are rebuilt when next needed).")
    c.add_argument("action", nargs="?", choices=["show", "clear"], default="show",
                   help="show (default) or clear")


def _add_sweep_parser(sub) -> None:
    """The ``sweep`` command."""
    sw = sub.add_parser("sweep", help="run many co-simulations over parameter grids and random samples (Dask)",
                        description="Run a sweep file (TOML: a base system, grid and random axes over FMU "
                                    "parameters such as controller.theta or plant.m[2], simulation settings and the "
                                    "groups plant_mass_scale, perturbation_scale; see docs/sweeps.md). Every point "
                                    "is one co-simulation through the FMUs, on a local Dask cluster of worker "
                                    "processes (or --scheduler). Writes into --out: points.jsonl (each row as it "
                                    "comes), sweep.parquet and sweep.csv (one row per point: the axes, status, "
                                    "passed, message, the summary metrics, wall time), sweep.json (the settings) "
                                    "and sweep_pass.png, sweep_metric.png (heat maps of grids), sweep_hist.png, "
                                    "sweep_scatter.png (random axes). Exit 0 when every point ran (failed points "
                                    "are rows), 2 for a bad sweep file, 130 when interrupted (143 SIGTERM, 129 "
                                    "SIGHUP; the rows done are kept: --resume runs the others).")
    sw.add_argument("sweep", help="sweep file (.toml)")
    sw.add_argument("--out", "-o", default="sweep", help="output folder (default: ./sweep)")
    sw.add_argument("--workers", "-w", type=int,
                    help="worker processes of the local cluster (default: the machine's cores)")
    sw.add_argument("--scheduler", metavar="ADDRESS",
                    help="run on the existing Dask cluster at ADDRESS (tcp://host:8786) instead of a local one; "
                         "its workers need ga-walker installed")
    sw.add_argument("--resume", action="store_true",
                    help="keep the rows already in --out (of the same sweep file) and run only the missing points")
    sw.add_argument("--no-plots", action="store_true", help="write the table only")
    sw.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no summary line")
    sw.add_argument("--point-timeout", type=float, metavar="SECONDS",
                    help="wall-clock limit of one point: past it the point is a row with status -2 (timeout), its "
                         "worker is restarted and the sweep goes on (points then run one per worker at a time)")


def _add_env_parser(sub) -> None:
    """The ``env`` command."""
    en = sub.add_parser("env", help="print the LD_PRELOAD, PYTHONHOME, PYTHONPATH a native FMI host needs",
                        description="Print the environment a native (C/C++) FMI host (fmusim, fmuCheck, OMSimulator, "
                                    "libcosim's cosim) needs to run the pythonfmu FMUs with this Python: its shared "
                                    "libpython to preload, its prefix, its site-packages (numpy, scipy). Copy the "
                                    "lines into the tool's launcher. The native plant FMU needs none of it. Exit 1 if "
                                    "this Python cannot serve a native host (no shared libpython).")
    en.add_argument("--export", action="store_true", help="prefix each line with `export ` (for a shell script)")


def _add_gait_parser(sub) -> None:
    """The ``gait`` command."""
    # `gait` is dispatched by main() before argparse (every argument, --help included, goes to the plant
    # tool); this entry only lists it in `ga-walker --help`.
    sub.add_parser("gait", add_help=False,
                   help="find a periodic gait of a passive biped (passes its arguments to "
                        "`python -m plant_fmu gait`; `ga-walker gait --help` for its options)",
                   description=GAIT_DESCRIPTION)


DESIGN_DESCRIPTION = ("Design a walking gait of the GA embedding: runs `python -m controller_fmu design-gait ARGS...` "
                      "in a subprocess and returns its exit code: 0 a gait inside every limit, 1 the best gait breaks "
                      "a limit (named), 2 bad arguments. Writes DIR/gait.toml (`ga-walker walk DIR/gait.toml` walks "
                      "it) and DIR/design.json.")

GAIT_DESCRIPTION = ("Find a periodic gait of a passive biped and its stability: runs `python -m plant_fmu gait "
                    "ARGS...` in a subprocess (the orchestrator never imports the FMUs' packages) and returns "
                    "its exit code: 0 converged (stable or unstable), 1 no periodic gait found, 2 bad "
                    "arguments. All arguments, --help included, are passed through.")


def _progress_bar(quiet: bool):
    if quiet:
        return None, None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None, None
    state = {"bar": None, "last": 0}

    def update(k, total):
        if state["bar"] is None:
            # delay: the bar appears only for runs longer than about a second
            state["bar"] = tqdm(total=total, unit="step", delay=1.0, file=sys.stderr, leave=False,
                                desc="co-simulating")
        state["bar"].update(k - state["last"])
        state["last"] = k

    def close():
        if state["bar"] is not None:
            state["bar"].close()

    return update, close


def _picture_progress(quiet: bool):
    """``(update, close)`` of the drawing's progress line on stderr (``update`` as the ``progress`` of
    :func:`orchestrator.plots.make_plots`), shown when the drawing lasts over half a second."""
    if quiet:
        return None, lambda: None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None, lambda: None
    state = {"bar": None, "done": {}}

    def update(name, k, n, frame, frames):      # the pictures may be drawn two at a time: each has its share done
        if state["bar"] is None:
            state["bar"] = tqdm(total=n, delay=0.5, file=sys.stderr, leave=False, desc="drawing",
                                bar_format="{desc} {bar} {percentage:3.0f}% [{elapsed}]")
        bar = state["bar"]
        state["done"][name] = frame / max(frames, 1)
        bar.set_description_str(f"drawing {name} ({k}/{n})" + (f", frame {frame}/{frames}" if frames > 1 else ""),
                                refresh=False)
        bar.update(sum(state["done"].values()) - bar.n)

    def close():
        if state["bar"] is not None:
            state["bar"].close()

    return update, close


def _draw(draw, files: dict, quiet: bool) -> dict:
    """``files`` and the pictures ``draw(progress)`` writes, drawn with a progress line; a signal during the drawing
    raises :class:`orchestrator.plots.PicturesInterrupted` (a second signal is not waited for)."""
    from .supervise import Supervisor
    update, close = _picture_progress(quiet)
    with Supervisor(signals=True) as watch:      # SIGINT, SIGTERM, SIGHUP raise in the main thread from now on
        watch.run_ended()
        try:
            made = draw(update)
        finally:
            close()
    files = dict(files)
    skipped = files.pop("skipped", []) + made.pop("skipped", [])
    files.update(made)
    if skipped:
        files["skipped"] = skipped
    return files


def _exit_now(code: int) -> None:
    """End the process with ``code`` at once, its output flushed: a Ctrl-C must end a run within a second, and
    the interpreter's teardown after a co-simulation (its modules, the FMUs' libraries) takes about half of one."""
    import os
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _max_links() -> int:
    from .config import MAX_LINKS
    return MAX_LINKS


def _links_problem(n) -> str | None:
    """Why ``--links n`` is refused (N from 2 to :data:`orchestrator.config.MAX_LINKS`), or None."""
    from .config import MAX_LINKS, links_limit_text
    if n < 2:
        return f"--links must be >= 2, got {n}"
    if n > MAX_LINKS:
        return f"--links {n}: {links_limit_text()}"
    return None


def _cmd_run(args) -> int:
    from .api import check_output_dir, run_to_folder
    from .check import resolve_system
    from .config import load_config

    for name, val in (("--step", args.step), ("--stop", args.stop), ("--start", args.start)):
        if val is not None and not math.isfinite(val):
            _err(f"{name} must be a finite number, got {val}")
            return EXIT_BAD_INPUT
    if args.timeout is not None and not (math.isfinite(args.timeout) and args.timeout > 0):
        _err(f"--timeout must be a finite number of seconds > 0, got {args.timeout}")
        return EXIT_BAD_INPUT
    overrides = {}
    for item in args.set:
        key, eq, val = item.partition("=")
        if not eq or "." not in key:
            _err(f"--set {item!r}: expected COMPONENT.VARIABLE=VALUE")
            return EXIT_BAD_INPUT
        overrides[key.strip()] = _parse_value(val)
    walking = getattr(args, "steps", None) is not None                          # ga-walker walk
    if walking and args.config is not None and (args.links is not None or args.speed is not None):
        _err("give either CONFIG or --links/--speed, not both")
        return EXIT_BAD_INPUT
    if walking and args.config is None:
        n = 4 if args.links is None else args.links
        step = args.step if args.step is not None else 1e-3
        cfg = designed_gait_config(n, args.speed, step, quiet=args.quiet)
    elif args.links is not None:
        if args.config is not None:
            _err("give either CONFIG or --links, not both")
            return EXIT_BAD_INPUT
        bad = _links_problem(args.links)
        if bad:
            _err(bad)
            return EXIT_BAD_INPUT
        from .scenarios import scenario_config
        cfg = scenario_config(args.links)
    else:
        cfg = load_config(args.config)
    cfg = _overridden(cfg, args, parameters=overrides or None)
    cfg = _with_input_options(cfg, args)
    if getattr(args, "steps", None) is not None:           # ga-walker walk
        cfg = _walking(cfg, args.steps, explicit_stop=args.stop is not None)
    out = check_output_dir(args.out)
    system = resolve_system(cfg)
    # what runs, said once the input is known to be good (a bad input's error comes alone)
    if walking and args.config is None and not args.quiet:
        print(f"designed gait (no CONFIG): the {n}-link walker" + (f" at {args.speed:g} m/s" if args.speed else "")
              + ", the designed-gait law (law 3), flat ground (docs/gait_design.md)")
    elif not walking and args.config is None and not args.quiet:
        from .scenarios import links_scenario
        import textwrap
        n = args.links or 4
        print(textwrap.fill(f"scenario (--links {n}): {links_scenario(n).describe()}", 110, subsequent_indent="  "))
    for w in system.warnings:
        print(f"ga-walker: warning: {w}", file=sys.stderr)
    from .drawer import Drawer
    # the pictures are drawn in a process started now: it loads matplotlib while the co-simulation runs
    with Drawer() if not args.no_plots else contextlib.nullcontext() as drawer:
        update, close = _progress_bar(args.quiet)
        try:
            result, files = run_to_folder(system, out, plots=False, progress=update, stream=not args.no_stream,
                                          timeout=args.timeout, own_process=True)
        finally:
            if close:
                close()
        return _report_run(args, result, files, drawer, out)


def _report_run(args, result, files, drawer, out) -> int:
    """The run's summary (at once), then its pictures (``drawer``, None for none), then how it ended."""
    from .drawer import DrawingFailed
    from .plots import PicturesInterrupted
    from .results import format_summary, summarize
    from .scenarios import foot_warning
    from .supervise import exit_code
    from .results import run_foot_warning
    for warning in (foot_warning(result), run_foot_warning(result)):
        if warning:
            print(f"ga-walker: warning: {warning}", file=sys.stderr)
    if not args.quiet:
        summary = summarize(result)
        if result.status != 0:     # the reason is printed once, last, on stderr
            summary["message"] = f"stopped at t = {result.t_stop:.6g} s (the reason follows below)"
        print(format_summary(summary), flush=True)
    if drawer is not None and len(result.time):
        try:
            files = _draw(lambda progress: drawer.draw(result, out, gif=not args.no_gif, progress=progress), files,
                          args.quiet)
        except PicturesInterrupted as e:
            _err(f"{e.text()}; results.csv, summary.json and timing.json are written")
            _exit_now(e.exit_code)
        except DrawingFailed as e:
            _err(f"drawing the pictures failed: {e}; results.csv, summary.json and timing.json are written")
            return EXIT_RUN_FAILED
    if not args.quiet:
        for reason in files.get("skipped", []):
            print(f"ga-walker: note: skipped {reason}", file=sys.stderr)
        print("wrote: " + ", ".join(str(v) for k, v in files.items() if k != "skipped"))
    if result.status != 0:
        kept = (f"results up to t = {result.time[-1]:.6g} s written" if len(result.time)
                else "no communication point completed: no results.csv")
        print(f"ga-walker: run stopped at t = {result.t_stop:.6g} s: {result.message} ({kept})", file=sys.stderr)
        stopped_by = result.info.get("stopped_by")
        return exit_code(stopped_by) if stopped_by else EXIT_RUN_FAILED
    return EXIT_OK


#: the command-line options that override the configuration's [simulation] values
SIM_FLAGS = (("--step", "step_size"), ("--stop", "stop_time"), ("--start", "start_time"), ("--ordering", "ordering"))


def _overridden(cfg, args, parameters=None):
    """``cfg.with_overrides`` with the simulation options of ``args``; a refused value is reported under the option
    the user gave (``--step 0.0007 does not divide ...``), not under the configuration key it sets."""
    from .config import ConfigError
    given = {key: getattr(args, flag[2:], None) for flag, key in SIM_FLAGS}
    try:
        return cfg.with_overrides(parameters=parameters, **given)
    except ConfigError as e:
        problems = []
        for p in e.problems:
            for flag, key in SIM_FLAGS:
                if given[key] is not None:
                    p = p.replace(f"simulation.{key} = ", f"{flag} ").replace(f"simulation.{key}", flag)
            if given["step_size"] is not None:
                p = p.replace("or set stop_time = ", "or --stop ")
            problems.append(p)
        raise ConfigError(problems) from None


def _with_input_options(cfg, args):
    """``cfg`` with the signals of ``--inputs FILE`` and ``--push START,DURATION,FX[,FY]`` appended (in this order,
    after the configuration's own: where they drive the same input, the later one applies)."""
    from .config import ConfigError
    from .inputs import load_inputs_file, parse_inputs, push_inputs
    for path in getattr(args, "inputs", None) or []:
        cfg = cfg.with_inputs(load_inputs_file(path))
    pushes = getattr(args, "push", None) or []
    if pushes:
        plants = [cfg.initialization.plant] if cfg.initialization.plant else cfg.by_role("plant")
        if not plants:
            raise ConfigError(["--push needs a plant (initialization.plant or a component with role plant)"])
        specs, problems = [], []
        for i, text in enumerate(pushes, start=1):
            for spec in parse_inputs(push_inputs(text, plants[0], i), cfg.base_dir, problems):
                spec.where = f"--push {text}"
                specs.append(spec)
        if problems:
            raise ConfigError([f"--push: {p}" for p in problems])
        cfg = cfg.with_inputs(specs)
    return cfg


def _walking(cfg, steps: int, explicit_stop: bool):
    """The configuration of ``ga-walker walk``: the plant in walking mode, a guard that ends the run
    (outcome ``done``) once the plant's ``steps`` output reaches ``steps``, and (unless ``--stop`` was
    given) a stop time of 3 x steps x the controller's step duration T, on the step grid."""
    from .config import ConfigError, GuardSpec
    if isinstance(steps, bool) or steps < 1:
        raise ConfigError([f"--steps must be an integer >= 1, got {steps}"])
    plants = [cfg.initialization.plant] if cfg.initialization.plant else cfg.by_role("plant")
    if not plants:
        raise ConfigError(["walk needs a plant (initialization.plant or a component with role plant)"])
    plant = plants[0]
    comp = cfg.components[plant]
    if comp.builtin == "plant" and not comp.parameters.get("walking", False):
        cfg = cfg.with_overrides(parameters={f"{plant}.walking": True})
    cfg.guards.append(GuardSpec(variable=f"{plant}.steps", max=steps - 0.5, outcome="done",
                                description=f"{steps} heel strikes walked"))
    if not explicit_stop:
        sim = cfg.simulation
        T = 0.5
        for c in cfg.components.values():
            if c.role == "controller" or c.builtin == "controller":
                T = float(c.parameters.get("T", T))
        k = math.ceil(3.0 * steps * T / sim.step_size - 1e-9)
        cfg = cfg.with_overrides(stop_time=sim.start_time + k * sim.step_size)
    return cfg


def _cmd_build(args) -> int:
    from fmpy.validation import validate_fmu

    from .builtin import build_fmu
    bad = _links_problem(args.links)
    if bad:
        _err(bad)
        return EXIT_BAD_INPUT
    from .api import check_output_dir
    out = check_output_dir(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kinds = [args.only] if args.only else ["plant", "controller"]
    status = EXIT_OK
    for kind in kinds:
        native = args.native
        name = f"{kind}_native_{args.links}links.fmu" if native else f"{kind}_{args.links}links.fmu"
        path = build_fmu(kind, args.links, out / name, native=native)
        problems = validate_fmu(str(path))
        print(f"built {path}" + ("" if not problems else f" -- fmpy validation: {'; '.join(problems)}"))
        if problems:
            status = EXIT_RUN_FAILED
    return status


def _cmd_validate(args) -> int:
    from fmpy.validation import validate_fmu

    from .check import read_fmu, resolve_system
    from .config import ConfigError, load_config
    problems = []
    for f in args.fmu:
        try:
            md = read_fmu(Path(f), f"--fmu {f}")
        except ConfigError as e:
            problems.extend(e.problems)
            continue
        probs = validate_fmu(f)
        problems.extend(f"{f}: {p}" for p in probs)
        print(f"--fmu {f} ({md.modelName}, FMI {md.fmiVersion} co-simulation): "
              f"{'valid' if not probs else str(len(probs)) + ' problem(s)'}")
    try:
        system = resolve_system(load_config(args.config))
    except ConfigError as e:
        problems.extend(e.problems)
        system = None
    if system is not None:
        for name, comp in system.components.items():
            probs = validate_fmu(str(comp.path))
            problems.extend(f"{name} ({comp.path.name}): {p}" for p in probs)
            print(f"{name}: {comp.path} ({comp.model_description.modelName}, N = {comp.n_links}): "
                  f"{'valid' if not probs else str(len(probs)) + ' problem(s)'}")
        for w in system.warnings:
            print(f"ga-walker: warning: {w}", file=sys.stderr)
        print(f"configuration {system.config.source}: {len(system.connections)} connections, "
              f"evaluation order {' -> '.join(system.order)}, {system.config.simulation.ordering}")
    for p in problems:
        _err(p)
    return EXIT_BAD_INPUT if problems else EXIT_OK


def _cmd_export_ssp(args) -> int:
    from .api import export_ssp
    from .config import load_config
    for name, val in (("--step", args.step), ("--stop", args.stop)):
        if val is not None and not math.isfinite(val):
            _err(f"{name} must be a finite number, got {val}")
            return EXIT_BAD_INPUT
    args.start = None                                     # export-ssp has no --start
    cfg = _overridden(load_config(args.config), args)
    cfg = _with_input_options(cfg, args)
    wrote = export_ssp(cfg, args.output, warn=lambda note: print(f"ga-walker: note: {note}", file=sys.stderr))
    print(f"wrote {wrote}")
    return EXIT_OK


def _cmd_plot(args) -> int:
    from .plots import PicturesInterrupted, make_plots, remove_stale_pictures
    from .results import read_results
    csv = Path(args.csv)
    if not csv.is_file():
        _err(f"results file {str(csv)!r} does not exist")
        return EXIT_BAD_INPUT
    try:
        result = read_results(csv)
    except Exception as e:  # read_csv raises plain exceptions on malformed files
        _err(f"cannot read {str(csv)!r} as a results CSV: {e}")
        return EXIT_BAD_INPUT
    out = Path(args.out) if args.out else csv.parent
    from .api import check_output_dir
    check_output_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        made = _draw(lambda progress: make_plots(result, out, gif=not args.no_gif, progress=progress), {}, False)
    except PicturesInterrupted as e:
        remove_stale_pictures(out, keep=e.kept)
        _err(e.text())
        return e.exit_code
    remove_stale_pictures(out, keep=made)     # only the pictures: the CSV and the JSON files stay
    for reason in made.pop("skipped", []):
        print(f"ga-walker: note: skipped {reason}", file=sys.stderr)
    if not made:
        _err("nothing to plot in this file")
        return EXIT_BAD_INPUT
    print("wrote: " + ", ".join(str(v) for v in made.values()))
    return EXIT_OK


def _cmd_cache(args) -> int:
    from .builtin import check_entry
    from .cache import cache_root, clear, describe
    if args.action == "clear":
        try:
            count, freed = clear()
        except OSError as e:
            _err(f"cannot clear the cache folder {cache_root()}: {e}")
            return EXIT_RUN_FAILED
        print(f"removed {count} entr{'y' if count == 1 else 'ies'} ({freed / 1e6:.1f} MB) from {cache_root()}")
        return EXIT_OK
    print(describe(check_fmu=check_entry))
    return EXIT_OK


def _cmd_sweep(args) -> int:
    from .sweep import SweepInterrupted, run_sweep
    try:
        df = run_sweep(args.sweep, args.out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                       progress=not args.quiet, plots=not args.no_plots, point_timeout=args.point_timeout)
    except SweepInterrupted as e:
        _err(str(e))
        return e.exit_code
    if not args.quiet:
        counts = df["status"].value_counts()
        print(f"{len(df)} points: {int(df['passed'].sum())} passed, {int(counts.get(0, 0))} completed, "
              f"{int(counts.get(1, 0))} stopped by a guard, {int(counts.get(-1, 0))} failed, "
              f"{int(counts.get(-2, 0))} timed out; "
              f"wrote {Path(args.out) / 'sweep.parquet'}")
    return EXIT_OK


def _cmd_env(args) -> int:
    from .hostenv import HostEnvError, format_environment, host_environment
    try:
        print(format_environment(host_environment(), export=args.export))
    except HostEnvError as e:
        _err(str(e))
        return EXIT_RUN_FAILED
    return EXIT_OK


def _child(pkg_kind: str, cmd: list) -> int:
    """Run a package's command line in a child process (output streamed); its exit code."""
    from .builtin import _package_dir
    _package_dir(pkg_kind)     # BuildError if the package is not installed (located, not imported)
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        proc = subprocess.run([sys.executable, "-m", *cmd])
    except OSError as e:
        _err(f"cannot run {' '.join(cmd)}: {e}")
        return EXIT_RUN_FAILED
    rc = proc.returncode
    return 128 - rc if rc < 0 else rc


def _cmd_design_gait(argv) -> int:
    """``ga-walker design-gait ARGS...``: ``python -m controller_fmu design-gait ARGS...`` in a subprocess."""
    return _child("controller", ["controller_fmu", "design-gait", *argv])


def designed_gait_config(n: int, speed=None, step_size: float = 1e-3, quiet: bool = False):
    """The system of a designed gait for ``n`` links at ``speed`` (None: the default speed for n): the
    designer's ``gait.toml`` (from the shipped gaits or the cache when it has been designed before; else
    designed now, with its progress on stderr).  ConfigError (exit 2) for odd n or a bad speed."""
    from .cache import cache_folder
    from .config import ConfigError, load_config
    from .config import MAX_LINKS, links_limit_text
    if n > MAX_LINKS:
        raise ConfigError([f"--links {n}: {links_limit_text()}"])
    if n < 2 or n % 2:
        raise ConfigError([f"--links {n}: walking needs a walker with two legs of equal length, so an even number "
                           f"of links >= 2 (2: the compass gait with the hip actuated, 4: the knee walker, 6, ...); "
                           f"for another chain give a CONFIG"])
    if speed is not None and not (math.isfinite(speed) and speed > 0):
        raise ConfigError([f"--speed must be a finite number > 0 m/s, got {speed}"])
    tag = (f"walk-{n}links-" + ("default" if speed is None else f"{speed:.6g}ms") + f"-h{step_size:g}"
           + ("-robust" if n == 4 else ""))
    out = cache_folder("gaits") / tag
    cmd = ["controller_fmu", "design-gait", "--links", str(n), "--out", str(out), "--step", repr(step_size)]
    if n == 4:
        cmd.append("--robust")        # the shipped walker: retraction, bounded curvature, a gait set over slopes
    if speed is not None:
        cmd += ["--speed", repr(float(speed))]
    if quiet:
        cmd.append("--quiet")
    rc = _child("controller", cmd)
    if rc == 2:
        raise ConfigError([f"the gait for {n} links" + ("" if speed is None else f" at {speed:g} m/s")
                           + " cannot be designed (see above)"])
    toml = out / "gait.toml"
    if not toml.is_file():
        raise ConfigError([f"the gait designer wrote no {toml} (exit {rc}; see above)"])
    if rc != 0:
        print(f"ga-walker: warning: the designed gait breaks a limit (exit {rc}; {out / 'design.json'} says which)",
              file=sys.stderr)
    return load_config(toml)


def _cmd_gait(argv) -> int:
    """``ga-walker gait ARGS...``: ``python -m plant_fmu gait ARGS...`` in a subprocess (output streamed)."""
    from .builtin import _package_dir
    _package_dir("plant")      # BuildError if plant_fmu is not installed (located, not imported)
    cmd = [sys.executable, "-m", "plant_fmu", "gait", *argv]
    sys.stdout.flush()
    sys.stderr.flush()
    import os
    env = {**os.environ, "GA_WALKER_PROG": "ga-walker"}     # its usage line reads `ga-walker gait`
    try:
        proc = subprocess.run(cmd, env=env)  # inherits stdout/stderr: the child's output streams through
    except OSError as e:
        _err(f"cannot run {' '.join(cmd)}: {e}")
        return EXIT_RUN_FAILED
    rc = proc.returncode
    return 128 - rc if rc < 0 else rc        # killed by a signal: the shell's convention 128 + signal


def main(argv=None) -> int:
    """Entry point of ``ga-walker`` and ``python -m orchestrator``; returns the exit code."""
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    if argv[:1] == ["gait"]:
        # before argparse: its REMAINDER cannot pass an option (or --help) as the first argument
        return _guarded(_cmd_gait, argv[1:])
    if argv[:1] == ["design-gait"]:
        return _guarded(_cmd_design_gait, argv[1:])
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a usage error (2)
        return int(e.code or 0)
    if args.command is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    if args.command == "env":
        return _guarded(_cmd_env, args)
    handler = {"run": _cmd_run, "walk": _cmd_run, "build": _cmd_build, "validate": _cmd_validate, "plot": _cmd_plot,
               "export-ssp": _cmd_export_ssp, "cache": _cmd_cache, "sweep": _cmd_sweep}[args.command]
    return _guarded(handler, args)


def _guarded(handler, args) -> int:
    """Run a command: a bad configuration exits 2, a failed build 1, Ctrl-C 130 (messages on stderr)."""
    from .builtin import BuildError
    from .config import ConfigError
    from .supervise import RunInterrupted
    try:
        return handler(args)
    except ConfigError as e:
        for p in e.problems:
            _err(p)
        return EXIT_BAD_INPUT
    except BuildError as e:
        _err(str(e))
        return EXIT_RUN_FAILED
    except RunInterrupted as e:   # a signal after the run, while its files were written
        _err(f"{e.signame} received while the result files were written: results.csv, summary.json and "
             "timing.json are written, the pictures may be missing")
        return e.exit_code
    except KeyboardInterrupt:
        _err("interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())
