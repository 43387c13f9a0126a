"""Drawing a run's pictures in a process of its own, started before the run.

``ga-walker run`` and ``walk`` start a :class:`Drawer` before the co-simulation: the child process
(``python -m orchestrator.drawer``) loads matplotlib and warms its fonts while the co-simulation runs
in the parent, then waits. Once the run's data files are written and its summary printed, the parent
hands it the result (:meth:`Drawer.draw`), shows its progress and waits for it.

Given the job, the child forks: the fork draws :data:`SECOND` (the stick figures and the GIF), the child the
other pictures, at the same time (two cores; the fork has matplotlib loaded already).

The child runs in a session of its own: a Ctrl-C at the terminal reaches the parent only, which passes
one SIGINT on to the child's process group (the child and its fork); they stop at once, keep the
pictures already written (each is written under a temporary name and renamed whole:
:func:`orchestrator.plots.make_plots`) and say which, and :meth:`Drawer.draw` raises
:class:`orchestrator.plots.PicturesInterrupted`.

The protocol: the parent writes one JSON line on the child's stdin, ``{"result": PICKLE, "out": DIR,
"gif": BOOL}`` (the pickled :class:`~orchestrator.results.SimulationResult`), and closes it; the child
answers with JSON lines on its stdout: ``{"drawing": NAME, "k": K, "n": N, "frame": J, "frames": M}``
while it draws, then ``{"written": [...], "skipped": [...]}`` or ``{"interrupted": SIGNAL, "kept":
[...], "missing": [...]}``. An end of its stdin without a line (the run failed before its pictures)
ends the child quietly.
"""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["Drawer", "DrawingFailed", "main"]

#: seconds the child has to stop after the SIGINT passed on to it, before it is killed
STOP_WAIT = 5.0


class DrawingFailed(RuntimeError):
    """The drawing process ended without drawing the pictures (its traceback is on stderr)."""


class Drawer:
    """A drawing process started now, used later by :meth:`draw` (or ended unused by :meth:`close`)."""

    def __init__(self):
        self._proc = subprocess.Popen([sys.executable, "-m", "orchestrator.drawer"], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, text=True, start_new_session=True)

    def close(self) -> None:
        """End the process if :meth:`draw` did not (it exits at the end of its input)."""
        if self._proc.poll() is None:
            try:
                self._proc.stdin.close()
            except OSError:
                pass
            try:
                self._proc.wait(timeout=STOP_WAIT)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        if self._proc.stdout is not None:
            self._proc.stdout.close()

    def __enter__(self) -> "Drawer":
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def draw(self, result, out, gif: bool = True, progress=None) -> dict:
        """Draw the pictures of ``result`` into the folder ``out`` in the process; as
        :func:`orchestrator.plots.make_plots` (same arguments, same return value, same exception)."""
        from .plots import PicturesInterrupted
        out = Path(out)
        fd, name = tempfile.mkstemp(prefix=".ga-walker-result-", suffix=".pickle", dir=out)
        try:
            with os.fdopen(fd, "wb") as f:
                pickle.dump(result, f, protocol=pickle.HIGHEST_PROTOCOL)
            try:
                self._proc.stdin.write(json.dumps({"result": name, "out": str(out), "gif": bool(gif)}) + "\n")
                self._proc.stdin.close()
            except OSError:                     # the process ended before its job (it said why on stderr)
                raise DrawingFailed(f"the drawing process ended (exit code {self._proc.wait()}) before it was "
                                    "given the pictures to draw") from None
            try:
                answer = self._answers(progress)
            except KeyboardInterrupt as e:      # Ctrl-C (or RunInterrupted): pass it on, wait for the report
                signal.signal(signal.SIGINT, signal.SIG_IGN)
                os.killpg(self._proc.pid, signal.SIGINT)        # both drawing processes (their own group)
                answer = self._answers(None, timeout=STOP_WAIT)
                kept = answer.get("kept", [])
                if "written" in answer:
                    kept = answer["written"]
                missing = answer.get("missing", [])
                raise PicturesInterrupted(kept, missing, getattr(e, "signame", "SIGINT")) from None
        finally:
            Path(name).unlink(missing_ok=True)
        if "interrupted" in answer:          # the child was stopped by a signal of its own
            raise PicturesInterrupted(answer["kept"], answer["missing"], answer["interrupted"])
        made = {n: out / n for n in answer["written"]}
        if answer.get("skipped"):
            made["skipped"] = answer["skipped"]
        return made

    def _answers(self, progress, timeout: float | None = None) -> dict:
        """Read the child's lines up to its last (the report), passing progress lines on."""
        if timeout is not None:
            import threading
            timer = threading.Timer(timeout, self._proc.kill)
            timer.start()
        try:
            last: dict = {}
            for line in self._proc.stdout:
                try:
                    msg = json.loads(line)
                except ValueError:          # a line cut by the signal that interrupted its reading
                    continue
                if "drawing" in msg:
                    if progress is not None:
                        progress(msg["drawing"], msg["k"], msg["n"], msg["frame"], msg["frames"])
                else:
                    last = msg
            rc = self._proc.wait()
        finally:
            if timeout is not None:
                timer.cancel()
        if not last:
            raise DrawingFailed(f"the drawing process ended with exit code {rc} before its report")
        return last


def _warm_up() -> None:
    """Import what the pictures need and draw a text once (matplotlib's font cache and FreeType)."""
    from . import plots, results  # noqa: F401  (imported for the drawing to come)
    from PIL import Image  # noqa: F401
    plt = plots._plt()
    fig, ax = plt.subplots(figsize=(1, 1), dpi=20)
    ax.set_title("x")
    fig.canvas.draw()
    plt.close(fig)


#: the pictures the second drawing process (a fork of the first) draws; the first draws the others
SECOND = ("fig4_stick_figures.png", "step.gif")


def _say(msg: dict, fd: int = 1) -> None:
    """One JSON line, written by one ``write`` (two processes share the pipe: lines stay whole)."""
    os.write(fd, (json.dumps(msg) + "\n").encode())


def _draw_part(result, job, names, progress) -> dict:
    """``make_plots`` of ``names`` only; its report (``written``, ``skipped`` or ``interrupted``, ``kept``,
    ``missing``)."""
    from .plots import PicturesInterrupted, make_plots
    try:
        made = make_plots(result, Path(job["out"]), gif=job["gif"], progress=progress, only=names)
    except PicturesInterrupted as e:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        return {"interrupted": e.signame, "kept": e.kept, "missing": e.missing}
    return {"written": [n for n in made if n != "skipped"], "skipped": made.get("skipped", [])}


def _merged(plan: list, reports: list) -> dict:
    """One report of the two processes' reports, the pictures in the order of the plan."""
    order = {n: i for i, n in enumerate(plan)}
    done = sorted((n for r in reports for n in r.get("written", r.get("kept", []))), key=order.get)
    skipped = [x for r in reports for x in r.get("skipped", [])]
    signame = next((r["interrupted"] for r in reports if "interrupted" in r), None)
    if signame is None:
        return {"written": done, "skipped": skipped}
    missing = sorted((n for r in reports for n in r.get("missing", [])), key=order.get)
    return {"interrupted": signame, "kept": done, "missing": missing}


def _draw_in_two(result, job) -> dict:
    """The pictures drawn by this process and a fork of it (:data:`SECOND`), at the same time."""
    from .plots import picture_plan
    plan = [n for n, _, _ in picture_plan(result, job["gif"])]

    def progress(name, k, n, frame, frames):
        _say({"drawing": name, "k": plan.index(name) + 1, "n": len(plan), "frame": frame, "frames": frames})

    second = [n for n in plan if n in SECOND]
    first = [n for n in plan if n not in SECOND]
    if not second or not first:
        return _draw_part(result, job, plan, progress)
    r, w = os.pipe()
    sys.stdout.flush()
    pid = os.fork()
    if pid == 0:                                   # the second process: its report into the pipe, then out
        os.close(r)
        code = 0
        try:
            _say(_draw_part(result, job, second, progress), w)
        except BaseException:                      # noqa: B902 - nothing may run the first process's cleanup
            import traceback
            traceback.print_exc()
            code = 1
        os._exit(code)
    os.close(w)
    reports = [_draw_part(result, job, first, progress)]
    with os.fdopen(r, "r") as pipe:
        text = pipe.read()
    os.waitpid(pid, 0)
    if not text.strip():
        raise DrawingFailed("the second drawing process ended without its report")
    reports.append(json.loads(text))
    return _merged(plan, reports)


def main() -> int:
    """The child's side of the protocol (module docstring); its exit code: 0, or 128 + the signal's number."""
    early = []                                         # a SIGINT before the drawing starts: stop at its start
    signal.signal(signal.SIGINT, lambda signum, frame: early.append(signum))
    _warm_up()
    line = sys.stdin.readline()
    if not line.strip():
        return 0
    job = json.loads(line)
    with open(job["result"], "rb") as f:
        result = pickle.load(f)
    from .plots import picture_plan
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if early:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        _say({"interrupted": "SIGINT", "kept": [], "missing": [n for n, _, _ in picture_plan(result, job["gif"])]})
        return 130
    try:
        report = _draw_in_two(result, job)
    except KeyboardInterrupt:        # between the two processes' reports: what is on disk is what is whole
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        plan = [n for n, _, _ in picture_plan(result, job["gif"])]
        kept = [n for n in plan if (Path(job["out"]) / n).is_file()]
        report = {"interrupted": "SIGINT", "kept": kept, "missing": [n for n in plan if n not in kept]}
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _say(report)
    return 130 if "interrupted" in report else 0


if __name__ == "__main__":
    sys.exit(main())
