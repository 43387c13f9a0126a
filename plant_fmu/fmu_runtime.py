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
Exit-time teardown of pythonfmu's binary (:func:`install_exit_guard`)
--------------------------------------------------------------------
pythonfmu 0.7.0's binary keeps its interpreter state in a global ``std::shared_ptr<PyState>``
(``pyState`` in ``PySlaveInstance.cpp``) and tears it down twice when the process exits: first
the global's static destructor (which releases the last reference and frees the control block),
then the library's ``__attribute__((destructor)) onLibraryUnload`` -> ``finalizePythonInterpreter``,
which assigns ``pyState = nullptr`` on the already destroyed object and so decrements a counter
inside the freed block (an invalid read and write, seen with valgrind; the libstdc++ destructor
leaves the stale pointers in place).  Whether that aborts the process (``corrupted double-linked
list``, ``free(): corrupted unsorted chunks``, SIGSEGV) depends on the state of the heap, so an
fmpy script that loaded our FMU and finished correctly fails at exit now and then.  The library
cannot be unloaded early (it has ``STB_GNU_UNIQUE`` symbols), so both teardowns always run at exit.

:func:`install_exit_guard` registers a Python ``atexit`` handler.  Python runs it during
``Py_FinalizeEx``, before the C library's exit handlers; it finds every mapped copy of the
**exact** pythonfmu binary (by the GNU build ID of the mapped image, see ``_KNOWN_BINARIES``), checks that the global
holds a ``make_shared`` control block (pointer = control block + 16; the block itself is not read: in a
native host another copy's block may already be freed), and zeroes the global's 16 bytes.  Both teardowns then see an
empty ``shared_ptr`` and do nothing; the PyState object (a finished thread handle and a mutex) is not
freed, which at process exit costs nothing.  Any other binary, or a layout that does not match,
is left untouched.  A native host that lets pythonfmu finalize the interpreter runs the handler
inside that finalization; zeroing the global is safe there too (the static destructor has
already loaded the control block's address).

In a native host a second fault remains (cause B): pythonfmu's worker thread runs ``Py_FinalizeEx``
from the static destructor, and scipy's bundled ``_uarray`` extension (imported by the controller through
scipy) releases its ``BackendNotImplementedError`` exception type during that finalization while scipy's Python
modules still hold it; the garbage collector then frees memory through the dead type (SIGSEGV, or glibc's heap
checks abort).  The same ``atexit`` handler takes one extra reference to that type first
(:func:`_keep_uarray_error_type`: only scipy's ``_uarray`` extension, only an exception type, only in an
interpreter embedded in a non-Python host, once per process), so it outlives the finalization.  Measured with
``tests/native/host.c`` (20 runs each): controller alone 20 SIGSEGV with neither fix, 20 with only A, 0 with both;
plant alone 20 SIGABRT with neither, 0 with A; both FMUs 19 with neither, 20 with A only, 0 with both
(``tests/test_native_exit.py``).
"""
from __future__ import annotations

import atexit
import ctypes
import json
import os
import struct
import sys
from pathlib import Path

__all__ = ["CONFIG_FILE", "read_config", "MasterLog", "guard_fatal", "install_exit_guard", "exit_guard_report",
           "STATUS_OK", "STATUS_WARNING", "STATUS_DISCARD", "STATUS_ERROR", "STATUS_FATAL"]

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


# --------------------------------------------------------------------------- exit teardown guard

#: pythonfmu binaries whose exit-time double teardown the guard knows how to neutralize:
#: GNU build ID of the linux64 ``libpythonfmu-export.so`` -> offset of the global
#: ``(anonymous namespace)::pyState`` from the load base (its ``.symtab`` entry
#: ``_ZN12_GLOBAL__N_17pyStateE``).  The build ID is read from the mapped image, not from the
#: file: fmpy's ``simulate_fmu`` deletes the extracted FMU (and so the library file) before exit.
_KNOWN_BINARIES = {
    "53b448516c9f69e2b55747662159547ecebf55e7": 0x45C60,  # pythonfmu 0.7.0 (PyPI wheel)
}

_EXIT_GUARD = {"installed": False, "report": []}


def _mapped_images():
    """``{path: (load base, end of its last mapping)}`` of the file-backed mappings of this process
    (the base is the lowest mapping at file offset 0; a deleted file keeps its `` (deleted)`` name)."""
    spans = {}
    with open("/proc/self/maps", encoding="utf-8", errors="replace") as fh:
        for line in fh:
            parts = line.rstrip("\n").split(None, 5)
            if len(parts) < 6 or not parts[5].startswith("/"):
                continue
            lo, hi = (int(a, 16) for a in parts[0].split("-"))
            base, end = spans.get(parts[5], (None, 0))
            if int(parts[2], 16) == 0 and "r" in parts[1] and (base is None or lo < base):
                base = lo
            spans[parts[5]] = (base, max(end, hi))
    return {p: v for p, v in spans.items() if v[0] is not None}


def _build_id(base: int, end: int):
    """The GNU build ID (hex) of the 64-bit little-endian ELF image mapped at ``base``, or None."""
    head = ctypes.string_at(base, 64)
    if head[:4] != b"\x7fELF" or head[4] != 2 or head[5] != 1:
        return None
    phoff, = struct.unpack_from("<Q", head, 32)
    phentsize, phnum = struct.unpack_from("<HH", head, 54)
    if phentsize != 56 or phnum > 64 or base + phoff + phnum * 56 > end:
        return None
    for k in range(phnum):
        ptype, _, _, vaddr, _, filesz = struct.unpack_from(
            "<IIQQQQ", ctypes.string_at(base + phoff + 56 * k, 40))
        if ptype != 4 or base + vaddr + filesz > end or filesz > 4096:   # PT_NOTE
            continue
        notes, pos = ctypes.string_at(base + vaddr, filesz), 0
        while pos + 12 <= len(notes):
            namesz, descsz, ntype = struct.unpack_from("<III", notes, pos)
            name_end = pos + 12 + ((namesz + 3) & ~3)
            if ntype == 3 and notes[pos + 12:pos + 12 + namesz] == b"GNU\x00":   # NT_GNU_BUILD_ID
                return notes[name_end:name_end + descsz].hex()
            pos = name_end + ((descsz + 3) & ~3)
    return None


def _neutralize_teardown():
    """The ``atexit`` handler: empty the global ``pyState`` of every known mapped binary."""
    report = _EXIT_GUARD["report"]
    try:
        for path, (base, end) in _mapped_images().items():
            if ".so" not in path:
                continue
            offset = _KNOWN_BINARIES.get(_build_id(base, end))
            if offset is None or base + offset + 16 > end:
                continue
            slot = base + offset
            words = (ctypes.c_uint64 * 2).from_address(slot)
            ptr, block = int(words[0]), int(words[1])
            if ptr == 0 and block == 0:
                report.append((path, "empty"))
                continue
            if block == 0 or ptr != block + 16:
                report.append((path, "layout not recognized; left alone"))
                continue
            ctypes.memset(slot, 0, 16)
            report.append((path, "neutralized"))
    except Exception as exc:  # pragma: no cover - never let the guard itself fail
        report.append(("", f"guard failed: {exc!r}"))
    try:
        _keep_uarray_error_type(report)
    except Exception as exc:  # pragma: no cover - never let the guard itself fail
        report.append(("", f"uarray guard failed: {exc!r}"))
    if os.environ.get("GA_WALKER_EXIT_GUARD_REPORT"):
        for path, what in report:
            print(f"ga-walker exit guard: {what}: {path}", file=sys.stderr, flush=True)


#: scipy's bundled uarray extension (``scipy/_lib/_uarray/_uarray*.so``) and the exception type it frees during
#: an embedded interpreter's ``Py_FinalizeEx`` while scipy's Python modules still reference it
_UARRAY_MODULE = "scipy._lib._uarray._uarray"
_UARRAY_TYPE = "BackendNotImplementedError"


def _embedded() -> bool:
    """True when this interpreter runs inside a program that is not a Python interpreter (a native FMI host in
    which pythonfmu's binary started Python): the process's executable is not ``sys.executable``."""
    try:
        exe = os.path.realpath("/proc/self/exe")
        return not (sys.executable and os.path.exists(sys.executable) and os.path.samefile(exe, sys.executable))
    except OSError:
        return False


def _keep_uarray_error_type(report) -> None:
    """Cause B of the native hosts' exit crashes: in an embedded interpreter, scipy's ``_uarray``
    extension releases its ``BackendNotImplementedError`` type while finalizing although modules still hold it,
    and the garbage collector later reads the freed type (SIGSEGV, heap corruption).  One extra reference,
    taken here (during ``Py_FinalizeEx``, before the modules are torn down), keeps the type alive to the end of
    the process.  Only when the module is scipy's ``_uarray`` extension, the type is an exception class, and the
    interpreter is embedded in a non-Python host; once per process (a marker on the module)."""
    mod = sys.modules.get(_UARRAY_MODULE)
    if mod is None:
        return                                   # scipy's uarray never imported (e.g. the plant alone)
    if os.environ.get("GA_WALKER_EXIT_GUARD_UARRAY", "1") == "0":
        report.append((str(getattr(mod, "__file__", "")), "uarray: switched off (GA_WALKER_EXIT_GUARD_UARRAY=0)"))
        return
    path = str(getattr(mod, "__file__", "") or "")
    parts = Path(path).parts
    typ = getattr(mod, _UARRAY_TYPE, None)
    if not (path.endswith(".so") and parts[-2:-1] == ("_uarray",) and "scipy" in parts
            and isinstance(typ, type) and issubclass(typ, Exception)):
        report.append((path, "uarray: not scipy's extension as known; left alone"))
        return
    if getattr(mod, "_gaw_kept_type", False):
        return                                   # another FMU's copy of this guard did it
    if not _embedded():
        report.append((path, "uarray: Python host; left alone"))
        return
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(typ))
    mod._gaw_kept_type = True
    report.append((path, f"uarray: kept {_UARRAY_TYPE}"))


def install_exit_guard() -> bool:
    """Register (once per bundled copy of this module) the handler that neutralizes pythonfmu
    0.7.0's second teardown at process exit (see the module docstring).

    Returns True if it was registered now. A no-op on platforms other than Linux; set the
    environment variable ``GA_WALKER_EXIT_GUARD=0`` to disable it, ``GA_WALKER_EXIT_GUARD_UARRAY=0`` to
    disable only its second part (:func:`_keep_uarray_error_type`), ``GA_WALKER_EXIT_GUARD_REPORT=1``
    to have it say on stderr what it did at exit.
    """
    if _EXIT_GUARD["installed"] or not sys.platform.startswith("linux"):
        return False
    if os.environ.get("GA_WALKER_EXIT_GUARD", "1") == "0":
        return False
    _EXIT_GUARD["installed"] = True
    atexit.register(_neutralize_teardown)
    return True


def exit_guard_report():
    """What the exit guard did so far in this process: a list of ``(path, what)``."""
    return list(_EXIT_GUARD["report"])
