"""Run-time helpers shared by the project's pythonfmu slaves (plant and controller FMUs).

Bundled into every FMU by :mod:`plant_fmu.fmubuild`; it does not import pythonfmu.

Error messages that reach the master even with logging off
----------------------------------------------------------
pythonfmu 0.7.0 queues ``Fmi2Slave.log`` messages and its binary forwards them to the master's
``fmi2CallbackLogger`` only while debug logging is on (``loggingOn`` of ``fmi2Instantiate`` or
``fmi2SetDebugLogging``); with logging off an error message is dropped and the master sees a
bare status.  :class:`MasterLog` delivers error and fatal messages **directly** through the
master's callback: pythonfmu passes the address of its C++ logger object as the ``logger``
keyword argument of the slave constructor; that object (``Fmi2Logger``) holds
``{vptr, bool debugLogging, std::string instanceName, std::vector categories,
const fmi2CallbackFunctions* f}``.  The layout is checked at instantiation (the debug flag is
0/1, the string equals the instance name, the callback pointers are non-null); if the check
fails (another pythonfmu build) the direct path is disabled and errors go to stderr instead.

Python exceptions and pythonfmu's binary (:func:`guard_fatal`)
-------------------------------------------------------------
A Python exception escaping an FMI call makes pythonfmu 0.7.0's binary return ``fmi2Fatal``;
its handler (``handle_py_exception``) then releases the slave instance, its class and its log
list (``cleanPyObject``) without forgetting them, and ``fmi2FreeInstance`` (or ``fmi2Reset``)
releases them a second time: a double ``Py_DECREF`` that corrupts the host interpreter's memory
and crashes it later, at random (seen as a segfault during garbage collection after a refused
parameter; found with valgrind).  :func:`guard_fatal` wraps the slave's FMI-facing methods so
that an escaping exception first takes one extra reference to each of the three objects,
balancing the binary's extra release: the instance is then freed exactly once.
"""
from __future__ import annotations

import ctypes
import json
import sys
from pathlib import Path

__all__ = ["CONFIG_FILE", "read_config", "MasterLog", "guard_fatal", "STATUS_OK", "STATUS_WARNING", "STATUS_DISCARD", "STATUS_ERROR",
           "STATUS_FATAL"]

STATUS_OK, STATUS_WARNING, STATUS_DISCARD, STATUS_ERROR, STATUS_FATAL = 0, 1, 2, 3, 4

#: name of the JSON build configuration inside an FMU's ``resources/``
CONFIG_FILE = "fmu_config.json"


def read_config(resources) -> dict:
    """Read the build configuration written by :func:`plant_fmu.fmubuild.build_fmu`.

    Parameters
    ----------
    resources : str or Path
        The ``resources`` keyword argument pythonfmu passes to the slave constructor.
    """
    with open(Path(str(resources)) / CONFIG_FILE, encoding="utf-8") as fh:
        return json.load(fh)


_LOGGER_T = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int,
                             ctypes.c_char_p, ctypes.c_char_p)


class _Callbacks(ctypes.Structure):
    _fields_ = [("logger", ctypes.c_void_p), ("allocateMemory", ctypes.c_void_p),
                ("freeMemory", ctypes.c_void_p), ("stepFinished", ctypes.c_void_p),
                ("componentEnvironment", ctypes.c_void_p)]


class MasterLog:
    """Deliver messages to the FMI master's logger callback regardless of the logging flag.

    Parameters
    ----------
    instance_name : str
    logger_address : int or None
        The ``logger`` keyword argument pythonfmu's binary passes to the slave constructor
        (absent at build time).
    """

    def __init__(self, instance_name: str, logger_address=None):
        self.instance_name = str(instance_name)
        self._fn = None
        self._env = None
        self._flag_addr = None
        if logger_address:
            try:
                self._attach(int(logger_address))
            except Exception:  # pragma: no cover - layout of another pythonfmu build
                self._fn = None

    def _attach(self, addr: int) -> None:
        words = (ctypes.c_uint64 * 10).from_address(addr)
        if words[1] & 0xFF not in (0, 1):
            return
        sptr, slen = words[2], words[3]
        if not sptr or slen != len(self.instance_name.encode()) or slen > 4096:
            return
        if ctypes.string_at(sptr, slen) != self.instance_name.encode():
            return
        cb_addr = words[9]
        if not cb_addr:
            return
        cb = _Callbacks.from_address(cb_addr)
        if not cb.logger:
            return
        self._fn = _LOGGER_T(cb.logger)
        self._env = cb.componentEnvironment
        self._flag_addr = addr + 8

    @property
    def direct(self) -> bool:
        """True when messages can be sent straight to the master's callback."""
        return self._fn is not None

    @property
    def logging_on(self) -> bool:
        """The binary's debug-logging flag (False if unknown)."""
        if self._flag_addr is None:
            return False
        return bool(ctypes.c_uint8.from_address(self._flag_addr).value)

    def send(self, status: int, category: str, message: str) -> bool:
        """Send one message to the master now; return False if that is impossible.

        ``%`` is escaped as ``%%`` because FMI loggers treat the message as a printf format.
        """
        if self._fn is None:
            return False
        self._fn(self._env, self.instance_name.encode(), int(status), category.encode(),
                 message.replace("%", "%%").encode("utf-8", "replace"))
        return True

    def stderr(self, status: int, message: str) -> None:
        """Write the message to stderr (fallback when no callback can be reached)."""
        names = {0: "ok", 1: "warning", 2: "discard", 3: "error", 4: "fatal"}
        print(f"[{self.instance_name}] {names.get(status, status)}: {message}", file=sys.stderr,
              flush=True)


#: the ``Fmi2Slave`` methods pythonfmu's binary calls on a slave instance
_FMI_METHODS = ("setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "do_step",
                "terminate", "get_real", "get_integer", "get_boolean", "get_string", "set_real",
                "set_integer", "set_boolean", "set_string", "_get_fmu_state", "_set_fmu_state")


def _pin_for_fatal(slave) -> None:
    """One extra reference to the slave, its class and its log list (released again by the binary)."""
    try:
        for obj in (slave, type(slave), getattr(slave, "log_queue", None)):
            if obj is not None:
                ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))
    except Exception:  # pragma: no cover - never let the guard itself fail
        pass


def _guarded(name, method):
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except BaseException:
            _pin_for_fatal(self)
            raise
    wrapper.__name__ = name
    wrapper.__qualname__ = getattr(method, "__qualname__", name)
    wrapper.__doc__ = method.__doc__
    return wrapper


def guard_fatal(cls):
    """Class decorator for a pythonfmu slave: survive pythonfmu 0.7.0's double release after a fatal error.

    Every FMI-facing method (``exit_initialization_mode``, ``do_step``, ``get_real``, ...) is
    wrapped: when it raises, one extra reference is taken to the instance, its class and its
    ``log_queue`` before the exception propagates to the binary (see the module docstring).
    Apply it as ``@guard_fatal`` directly above ``class X(Fmi2Slave):`` (the binary finds the
    class by that line; the decorator returns the same class object).
    """
    for name in _FMI_METHODS:
        method = getattr(cls, name, None)
        if method is not None and not getattr(method, "_gaw_guarded", False):
            wrapped = _guarded(name, method)
            wrapped._gaw_guarded = True
            setattr(cls, name, wrapped)
    return cls
