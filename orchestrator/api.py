"""The Python API: :func:`simulate`, the writing of a run's files, the SSP export.

The top layer of the orchestrator: a configuration (:mod:`orchestrator.config`) is checked
against its FMUs (:mod:`orchestrator.check`), run by the master (:mod:`orchestrator.master`,
watched by :mod:`orchestrator.supervise`), and its outputs written here (the result object and
the CSV of :mod:`orchestrator.results`, the pictures of :mod:`orchestrator.plots`).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

from .check import resolve_system
from .config import ConfigError, load_config
from .master import FMUFailure, Master
from .plots import PLOT_FILES
from .results import TIMING_KEYS, CsvStream, SimulationResult, summarize, write_csv
from .ssp import check_destination, write_ssp
from .supervise import GRACE, Supervisor

__all__ = ["simulate", "run_to_folder", "check_output_dir", "write_outputs", "export_ssp", "RESULT_FILES", "DATA_FILES"]

#: the data files of a run
DATA_FILES = ("results.csv", "summary.json", "timing.json")
#: every file ``run`` and ``walk`` write into their folder (the pictures: :data:`orchestrator.plots.PLOT_FILES`,
#: kept in step with what :func:`orchestrator.plots.make_plots` writes by tests/test_plots.py, and with the docs by
#: tests/test_docs.py); a run removes
#: those of a previous run that it did not write, and no other file
RESULT_FILES = DATA_FILES + PLOT_FILES


def check_output_dir(out) -> Path:
    """Make sure ``out`` can be created and written; raise ConfigError otherwise (nothing left behind)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"output folder {str(out)!r} exists and is not a folder")
    probe_parent = out
    while not probe_parent.exists():
        probe_parent = probe_parent.parent
    if not probe_parent.is_dir():
        raise ConfigError(f"output folder {str(out)!r} cannot be made: {str(probe_parent)!r} is a file, not a folder")
    if not os.access(probe_parent, os.W_OK | os.X_OK):
        raise ConfigError(f"output folder {str(out)!r} is not writable (no write permission on "
                          f"{str(probe_parent)!r})")
    try:
        fd, probe = tempfile.mkstemp(prefix=".ga-walker-probe-", dir=probe_parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise ConfigError(f"output folder {str(out)!r} is not writable: {e}") from None
    return out


def remove_stale_outputs(out: Path, keep=()) -> None:
    """Delete a previous run's result files from ``out`` (but ``keep``): they must not pose as this run's."""
    for name in RESULT_FILES:
        if name not in keep and (out / name).is_file():
            (out / name).unlink()


def write_outputs(result: SimulationResult, out, plots: bool = True, gif: bool = True,
                  stream: CsvStream | None = None) -> dict:
    """Write results.csv, summary.json, timing.json and the pictures into ``out``.

    Each file is written in a temporary folder inside ``out`` and renamed into place
    (``os.replace``), so an interrupted write leaves no half-written file; the data files
    come first (results.csv, summary.json, timing.json), then the pictures. With ``stream``
    (the run's :class:`~orchestrator.results.CsvStream`), results.csv is the streamed file:
    it is flushed and closed instead of written again.
    Returns file name -> Path (and ``skipped`` -> reasons for missing pictures).
    """
    out = Path(out)
    check_output_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".ga-walker-out-", dir=out))
    files: dict = {}

    def publish():
        for f in sorted(tmp.iterdir()):
            os.replace(f, out / f.name)
            files[f.name] = out / f.name

    try:
        skipped = []
        if stream is not None:
            stream.close()
            if stream.rows:
                files["results.csv"] = stream.path
        elif len(result.time):
            write_csv(result, tmp / "results.csv")
        if not len(result.time):
            skipped.append("results.csv: no communication point completed")
        summary = summarize(result)
        timing = {k: summary.pop(k, None) for k in TIMING_KEYS}
        info = {k: v for k, v in result.info.items() if k not in TIMING_KEYS and k != "files"}
        meta = {"status": result.status, "message": result.message, "t_stop": result.t_stop,
                "summary": summary, "columns": result.columns, "info": info}
        # summary.json is deterministic (reruns give identical files); wall-clock numbers go to timing.json
        (tmp / "summary.json").write_text(json.dumps(meta, indent=2, default=str) + "\n", encoding="utf-8")
        (tmp / "timing.json").write_text(json.dumps(timing, indent=2) + "\n", encoding="utf-8")
        publish()
        if plots and len(result.time):
            from .plots import make_plots
            made = make_plots(result, tmp, gif=gif)
            skipped += made.pop("skipped", [])
            publish()
        remove_stale_outputs(out, keep=files)
        if skipped:
            files["skipped"] = skipped
        return files
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run_to_folder(system, out, *, plots: bool = True, gif: bool = True, progress=None, stream: bool = True,
                  timeout: float | None = None, own_process: bool = False, grace: float = GRACE):
    """Run a checked system and write its files into ``out``; the engine of ``ga-walker run``.

    Parameters
    ----------
    system : orchestrator.check.ResolvedSystem
    out : path
        Output folder (a previous run's result files in it are removed first).
    plots, gif : bool
        Draw the pictures (and the GIF).
    progress : callable(k, K), optional
    stream : bool
        Write results.csv while the run goes, flushed every 0.5 s of wall time (False: at the end).
    timeout : float, optional
        Wall-clock limit [s]: past it the run stops at its next communication point, its
        results kept (status 2, ``info["stopped_by"] == "timeout"``).
    own_process : bool
        The caller owns the process (the CLI): SIGINT, SIGTERM and SIGHUP stop the run like the
        timeout, and a run stuck in an FMU call ``grace`` seconds after a stop request is given
        up: what is recorded is written (results.csv, summary.json, timing.json) and the process
        exits with :func:`orchestrator.supervise.exit_code` of the reason.

    Returns
    -------
    result : SimulationResult
    files : dict
        As :func:`write_outputs` returns.

    Raises
    ------
    orchestrator.supervise.RunInterrupted
        A signal while the pictures were drawn (the data files are written).
    """
    out = check_output_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_outputs(out)
    sink = CsvStream(out / "results.csv") if stream else None
    master = Master(system)

    def abandon(reason, why):    # the supervisor's thread; the main thread is stuck in an FMU call
        result = master.partial_result(reason, why)
        write_outputs(result, out, plots=False, stream=sink)
        kept = f"results up to t = {result.time[-1]:.6g} s written" if len(result.time) else "no results"
        print(f"ga-walker: error: {result.message} ({kept} to {out})", file=sys.stderr, flush=True)

    with Supervisor(timeout=timeout, grace=grace, signals=own_process, flush=sink.flush if sink else None,
                    abandon=abandon if own_process else None) as watch:
        result = master.run(progress=progress, sink=sink, watch=watch)
        watch.run_ended()
        files = write_outputs(result, out, plots=plots, gif=gif, stream=sink)
    return result, files


def export_ssp(config, path, warn=None) -> Path:
    """Write the system as an SSP archive that libcosim (and ``ga-walker run``) can load.

    The configuration is checked; the plant's start of the initialization sequence is
    computed (:meth:`orchestrator.master.Master.plant_start`) and written into its parameter
    set (:func:`orchestrator.ssp.write_ssp`).

    Parameters
    ----------
    config : None, path, mapping or SystemConfig
        The system (None: the embedded default scenario).
    path : path
        Destination ``.ssp`` file (written to a temporary file, then moved into place).
    warn : callable(str), optional
        Told what the archive cannot hold (:func:`orchestrator.ssp.inputs_left_out`: the ``[[inputs]]``
        signals, which SSP 1.0 cannot express, left out of the SSD and kept in the ga-walker annotation);
        the export does not fail for them.

    Raises
    ------
    ConfigError
        For any configuration problem, a destination that is not ``.ssp`` or not writable, or a
        reference component that cannot be initialized.
    """
    from .ssp import inputs_left_out
    path = check_destination(path)
    system = resolve_system(load_config(config))
    if warn is not None:
        for note in inputs_left_out(system.config):
            warn(note)
    try:
        starts = Master(system).plant_start()
    except FMUFailure as e:
        raise ConfigError(f"export: initializing {system.config.initialization.reference} failed: {e}") from None
    return write_ssp(system, starts, path)


def simulate(config=None, *, step_size=None, stop_time=None, start_time=None, ordering=None, parameters=None,
             out=None, plots: bool = True, gif: bool = True, progress=None, timeout=None) -> SimulationResult:
    """Co-simulate a system; the Python twin of ``ga-walker run``.

    Parameters
    ----------
    config : None, path, mapping or SystemConfig
        The system (None: the embedded 4-link default scenario).
    step_size, stop_time, start_time, ordering : optional
        Override the configuration's ``[simulation]`` values.
    parameters : mapping, optional
        ``"component.variable" -> value`` overrides of start values.
    out : path, optional
        Folder for results.csv, summary.json and (if ``plots``) the pictures;
        checked for writability before anything runs.
    progress : callable(k, K), optional
        Progress callback.
    timeout : float, optional
        Wall-clock limit [s]: past it the run stops at its next communication point, with
        its results (status 2). An FMU hung inside a call is not given up in this process
        (``ga-walker run --timeout`` gives it up by ending its own process).

    Returns
    -------
    SimulationResult
        ``time``, named arrays (``result["q[1]"]``), ``status`` (0 done, 1 guard,
        2 stopped by the timeout or Ctrl-C, -1 failure), ``message``; results up to the
        last good point otherwise. With ``out``, results.csv is written as the run goes.

    Raises
    ------
    ConfigError
        Before anything runs, for any configuration problem (see
        :func:`orchestrator.check.resolve_system`), a bad step or stop time, or an
        unwritable ``out``.
    """
    cfg = load_config(config)
    if any(v is not None for v in (step_size, stop_time, start_time, ordering, parameters)):
        cfg = cfg.with_overrides(step_size=step_size, stop_time=stop_time, start_time=start_time,
                                 ordering=ordering, parameters=parameters)
    if out is not None:
        check_output_dir(out)
    if timeout is not None and not (isinstance(timeout, (int, float)) and 0 < timeout < float("inf")):
        raise ConfigError(f"timeout must be a finite number of seconds > 0, got {timeout!r}")
    system = resolve_system(cfg)
    if out is None and timeout is None:
        return Master(system).run(progress=progress)
    if out is None:
        with Supervisor(timeout=timeout) as watch:
            return Master(system).run(progress=progress, watch=watch)
    result, files = run_to_folder(system, out, plots=plots, gif=gif, progress=progress, timeout=timeout)
    result.info["files"] = {k: str(v) for k, v in files.items() if k != "skipped"}
    return result
