"""Watching a run from beside it: signals, a wall-clock limit, the streamed results, a stuck FMU.

A :class:`Supervisor` is a context manager around :meth:`orchestrator.master.Master.run`, passed
to it as ``watch``. While it is active, a thread of its own

* turns SIGINT, SIGTERM and SIGHUP (``signals=True``; the main thread only) into a stop request:
  the master stops at the next communication point, once that point is recorded, and frees the
  FMUs; the caller then writes the results (``status`` 2, ``info["stopped_by"]`` the signal);
* requests a stop likewise when the run is ``timeout`` seconds of wall time old (reason
  ``"timeout"``): the watchdog;
* calls ``flush`` every ``flush_every`` seconds (the :class:`~orchestrator.results.CsvStream` of
  ``results.csv``), whatever the main thread is doing;
* gives the run up when it has not stopped ``grace`` seconds after the request, or at a second
  signal: an FMU hung inside a call, which no signal interrupts (ctypes holds the main thread
  in the FMU's code). With ``abandon`` given it calls ``abandon(reason, why)`` (write what there
  is) and ends the process with :func:`exit_code` through ``os._exit`` (the hung FMU cannot be
  freed); without it, the request stands and the run goes on until the FMU returns.

The thread learns of a signal from :func:`signal.set_wakeup_fd`, which the interpreter's C-level
handler writes even while the main thread is inside an FMU call; the Python-level handler does
nothing while the run goes, and after :meth:`Supervisor.run_ended` (the master has returned)
raises :class:`RunInterrupted` in the main thread, which aborts the writing of what is left
(the pictures: the data files are written first).

Exit codes (:func:`exit_code`): 128 + the signal's number for a signal (SIGHUP 129, SIGINT
130, SIGTERM 143: the shell's convention for a process ended by that signal) and
:data:`EXIT_TIMEOUT` = 124 for the watchdog (as ``timeout(1)``), whether the run stopped at a
communication point or was abandoned.

A sweep can run one supervisor in each worker process: ``timeout`` is the point's limit, and a
point whose FMU hangs ends its worker with 124, which the sweep reads as that point's ``timeout``.
"""

from __future__ import annotations

import os
import select
import signal
import sys
import threading
import time

__all__ = ["Supervisor", "RunInterrupted", "exit_code", "EXIT_TIMEOUT", "GRACE", "FLUSH_EVERY", "SIGNALS"]

#: the signals a supervisor with ``signals=True`` handles
SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")
#: exit code of a run stopped by the watchdog (GNU ``timeout`` uses the same)
EXIT_TIMEOUT = 124
#: seconds a run has to reach the next communication point after a stop request before it is given up
GRACE = 5.0
#: seconds of wall time between two flushes of the streamed results
FLUSH_EVERY = 0.5


def exit_code(reason: str) -> int:
    """The process exit code of a run stopped for ``reason`` (a signal's name, or ``"timeout"``)."""
    if reason == "timeout":
        return EXIT_TIMEOUT
    return 128 + int(getattr(signal, reason))


class RunInterrupted(KeyboardInterrupt):
    """A signal arrived after the run, while its files were written (raised in the main thread).

    Parameters
    ----------
    signame : str
        ``"SIGINT"``, ``"SIGTERM"`` or ``"SIGHUP"``.
    """

    def __init__(self, signame: str):
        self.signame = signame
        super().__init__(f"{signame} received")

    @property
    def exit_code(self) -> int:
        return exit_code(self.signame)


class Supervisor:
    """Stop requests, the watchdog, periodic flushes and the abandonment of a stuck run.

    Parameters
    ----------
    timeout : float, optional
        Wall-clock limit [s] of the run, counted from entering the context; None: none.
    grace : float
        Seconds the run has after a stop request to reach a communication point.
    signals : bool
        Handle SIGINT, SIGTERM and SIGHUP (only in the main thread; ignored elsewhere).
    flush : callable(), optional
        Called every ``flush_every`` seconds from the supervisor's thread.
    flush_every : float
        Seconds between two flushes.
    abandon : callable(reason, why), optional
        Called from the supervisor's thread when the run is given up, just before
        ``os._exit(exit_code(reason))``; without it a stuck run is not given up.

    Attributes
    ----------
    reason : str or None
        Why the run must stop: ``"SIGINT"``, ``"SIGTERM"``, ``"SIGHUP"``, ``"timeout"``; None
        while it may go on. The master reads it at every communication point.
    why : str or None
        The same in words, for the result's message.
    """

    def __init__(self, *, timeout: float | None = None, grace: float = GRACE, signals: bool = False,
                 flush=None, flush_every: float = FLUSH_EVERY, abandon=None):
        self.timeout, self.grace, self.flush_every = timeout, grace, flush_every
        self.reason: str | None = None
        self.why: str | None = None
        self._signals = signals
        self._flush, self._abandon = flush, abandon
        self._requested_at = None
        self._running = True
        self._closing = False
        self._old_handlers: dict = {}
        self._old_wakeup = None
        self.flush_error: Exception | None = None

    # -- the context ----------------------------------------------------------------------------

    def __enter__(self) -> "Supervisor":
        self._started = time.monotonic()
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        os.set_blocking(self._w, False)
        if self._signals and threading.current_thread() is threading.main_thread():
            for name in SIGNALS:
                self._old_handlers[name] = signal.signal(getattr(signal, name), self._on_signal)
            self._old_wakeup = signal.set_wakeup_fd(self._w, warn_on_full_buffer=False)
        self._thread = threading.Thread(target=self._watch, name="ga-walker-supervisor", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> bool:
        self._closing = True
        try:
            os.write(self._w, b"\0")
        except OSError:
            pass
        self._thread.join()
        if self._old_handlers:
            signal.set_wakeup_fd(self._old_wakeup if self._old_wakeup is not None else -1)
            for name, handler in self._old_handlers.items():
                signal.signal(getattr(signal, name), handler)
            self._old_handlers = {}
        os.close(self._r)
        os.close(self._w)
        return False

    def run_ended(self) -> None:
        """The master has returned (the FMUs are freed): from now on a signal raises
        :class:`RunInterrupted` in the main thread, and nothing is given up."""
        self._running = False

    # -- requests -------------------------------------------------------------------------------

    def request_stop(self, reason: str, why: str) -> None:
        """Ask the run to stop at its next communication point (the first request stands)."""
        if self.reason is None:
            self.why = why
            self._requested_at = time.monotonic()
            self.reason = reason          # last: the master reads reason, then why

    def _on_signal(self, signum, frame):  # noqa: ARG002 - the Python-level handler, main thread
        if not self._running:
            raise RunInterrupted(signal.Signals(signum).name)

    def _on_wakeup(self, signum: int) -> None:
        """A signal, as the supervisor's thread learns it (even while an FMU holds the main thread)."""
        name = signal.Signals(signum).name
        if not self._running:
            return                        # the Python-level handler raises RunInterrupted
        if self.reason is not None:       # a second request: give the run up now
            self._give_up(name, f"{name} received after {self.why}")
        self.request_stop(name, f"{name} received")

    # -- the thread -------------------------------------------------------------------------------

    def _watch(self) -> None:
        now = time.monotonic()
        next_flush = now + self.flush_every if self._flush is not None else None
        deadline = self._started + self.timeout if self.timeout is not None else None
        while not self._closing:
            waits = []
            if next_flush is not None:
                waits.append(next_flush - now)
            if deadline is not None and self.reason is None:
                waits.append(deadline - now)
            if self.reason is not None and self._running and self._abandon is not None:
                waits.append(self._requested_at + self.grace - now)
            ready, _, _ = select.select([self._r], [], [], max(0.0, min(waits)) if waits else None)
            if ready:
                try:
                    data = os.read(self._r, 256)
                except BlockingIOError:
                    data = b""
                for signum in data:
                    if signum and not self._closing:
                        self._on_wakeup(signum)
            now = time.monotonic()
            if deadline is not None and now >= deadline and self.reason is None and self._running:
                self.request_stop("timeout", f"the wall-clock limit of {self.timeout:g} s (--timeout) was reached")
            if next_flush is not None and now >= next_flush:
                self._flush_now()
                next_flush = now + self.flush_every
            if (self.reason is not None and self._running and self._abandon is not None
                    and now >= self._requested_at + self.grace):
                self._give_up(self.reason, f"{self.why}, and no communication point was reached within "
                                           f"{self.grace:g} s")

    def _flush_now(self) -> None:
        if self.flush_error is not None:
            return
        try:
            self._flush()
        except Exception as e:  # a full disk: keep the run going, the final write reports it
            self.flush_error = e

    def _give_up(self, reason: str, why: str) -> None:
        if self._abandon is None:
            return
        try:
            self._abandon(reason, why)
        except BaseException as e:  # noqa: BLE001 - the process ends next whatever happened
            print(f"ga-walker: error: writing the results of the abandoned run failed: {e}", file=sys.stderr)
        finally:
            try:
                sys.stderr.flush()
                sys.stdout.flush()
            finally:
                os._exit(exit_code(reason))
