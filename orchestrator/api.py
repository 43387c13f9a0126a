"""The Python API: :func:`simulate` and the writing of a run's files."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

from .check import resolve_system
from .config import ConfigError, load_config
from .master import Master
from .results import SimulationResult, summarize, write_csv

__all__ = ["simulate", "check_output_dir", "write_outputs", "RESULT_FILES"]

RESULT_FILES = ("results.csv", "summary.json", "timing.json", "fig3_errors.png", "fig3_ground_force.png",
                "fig4_stick_figures.png", "fig_limit_cycle.png", "step.gif")


def check_output_dir(out) -> Path:
    """Make sure ``out`` can be created and written; raise ConfigError otherwise (nothing left behind)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"output folder {str(out)!r} exists and is not a folder")
    probe_parent = out
    while not probe_parent.exists():
        probe_parent = probe_parent.parent
    if not probe_parent.is_dir() or not os.access(probe_parent, os.W_OK | os.X_OK):
        raise ConfigError(f"output folder {str(out)!r} is not writable (no write permission on "
                          f"{str(probe_parent)!r})")
    try:
        fd, probe = tempfile.mkstemp(prefix=".ga-walker-probe-", dir=probe_parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise ConfigError(f"output folder {str(out)!r} is not writable: {e}") from None
    return out


def write_outputs(result: SimulationResult, out, plots: bool = True, gif: bool = True) -> dict:
    """Write results.csv, summary.json, timing.json and the pictures into ``out``.

    Everything is written to a temporary folder next to ``out`` first and then
    moved in, so an interrupted write leaves no half-written file in ``out``.
    Returns file name -> Path (and ``skipped`` -> reasons for missing pictures).
    """
    out = Path(out)
    check_output_dir(out)
    parent = out if out.exists() else out.parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".ga-walker-out-", dir=parent))
    try:
        files: dict = {}
        skipped = []
        if len(result.time):
            write_csv(result, tmp / "results.csv")
        else:
            skipped.append("results.csv: no communication point completed")
        summary = summarize(result)
        timing_keys = ("wall_time", "real_time_factor")
        timing = {k: summary.pop(k, None) for k in timing_keys}
        info = {k: v for k, v in result.info.items() if k not in timing_keys and k != "files"}
        meta = {"status": result.status, "message": result.message, "t_stop": result.t_stop,
                "summary": summary, "columns": result.columns, "info": info}
        # summary.json is deterministic (reruns give identical files); wall-clock numbers go to timing.json
        (tmp / "summary.json").write_text(json.dumps(meta, indent=2, default=str) + "\n", encoding="utf-8")
        (tmp / "timing.json").write_text(json.dumps(timing, indent=2) + "\n", encoding="utf-8")
        if plots and len(result.time):
            from .plots import make_plots
            made = make_plots(result, tmp, gif=gif)
            skipped += made.pop("skipped", [])
        out.mkdir(parents=True, exist_ok=True)
        for f in sorted(tmp.iterdir()):
            os.replace(f, out / f.name)
            files[f.name] = out / f.name
        for name in RESULT_FILES:  # a previous run's pictures must not pose as this run's
            if name not in files and (out / name).is_file():
                (out / name).unlink()
        if skipped:
            files["skipped"] = skipped
        return files
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def simulate(config=None, *, step_size=None, stop_time=None, start_time=None, ordering=None, parameters=None,
             out=None, plots: bool = True, gif: bool = True, progress=None) -> SimulationResult:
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

    Returns
    -------
    SimulationResult
        ``time``, named arrays (``result["q[1]"]``), ``status`` (0 done, 1 guard,
        -1 failure), ``message``; results up to the last good point on failure.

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
    system = resolve_system(cfg)
    result = Master(system).run(progress=progress)
    if out is not None:
        result.info["files"] = {k: str(v) for k, v in write_outputs(result, out, plots=plots, gif=gif).items()
                                if k != "skipped"}
    return result
