"""What a native (non-Python) FMI host needs to run the pythonfmu FMUs: ``ga-walker env``.

pythonfmu 0.7.0's binary leaves the Python C API unresolved (it links no libpython) and starts an interpreter
when the host has none, so a C/C++ host (fmusim, fmuCheck, OMSimulator, libcosim's ``cosim``, tests/native/host.c)
must be started with

* ``LD_PRELOAD`` = this interpreter's shared libpython (the C API for the binary's undefined symbols);
* ``PYTHONHOME`` = its prefix (``sys.base_prefix``: where the embedded interpreter finds the standard library);
* ``PYTHONPATH`` = the site-packages folders of this environment (numpy, and scipy for the controller).

:func:`host_environment` computes them for the running interpreter; ``ga-walker env`` prints them as lines to
paste into another tool's launcher.  The native plant FMU (``--native``) needs none of this.
"""
from __future__ import annotations

import importlib.util
import os
import shlex
import sys
import sysconfig

__all__ = ["HostEnvError", "host_environment", "format_environment"]


class HostEnvError(RuntimeError):
    """This interpreter cannot serve a native host (no shared libpython)."""


def _libpython() -> str:
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        raise HostEnvError(f"this Python ({sys.executable}) was built without --enable-shared: it has no libpython "
                           f"to preload, so a native host cannot run the pythonfmu FMUs with it (use a Python built "
                           f"with --enable-shared, e.g. pyenv with PYTHON_CONFIGURE_OPTS=--enable-shared, or the "
                           f"native plant FMU: ga-walker build --native)")
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    for name in (sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")):
        if name and os.path.isfile(os.path.join(libdir, name)):
            return os.path.join(libdir, name)
    raise HostEnvError(f"the shared libpython of {sys.executable} is not in {libdir!r}")


def _site_dirs() -> list:
    paths = sysconfig.get_paths()
    dirs = []
    found = [p for p in sys.path if p.rstrip(os.sep).endswith(("site-packages", "dist-packages"))]
    for d in [paths.get("purelib"), paths.get("platlib")] + found:
        if d and os.path.isdir(d) and os.path.realpath(d) not in [os.path.realpath(x) for x in dirs]:
            dirs.append(d)
    return dirs


def host_environment() -> dict:
    """``{"LD_PRELOAD": ..., "PYTHONHOME": ..., "PYTHONPATH": ...}`` for this interpreter.

    Raises
    ------
    HostEnvError
        No shared libpython, or numpy (or scipy) not in the environment's site-packages.
    """
    env = {"LD_PRELOAD": _libpython(), "PYTHONHOME": sys.base_prefix}
    dirs = _site_dirs()
    for mod in ("numpy", "scipy"):
        spec = importlib.util.find_spec(mod)
        origin = os.path.realpath(spec.origin) if spec is not None and spec.origin else ""
        if not any(origin.startswith(os.path.realpath(d) + os.sep) for d in dirs):
            raise HostEnvError(f"{mod} is not installed in a site-packages folder of {sys.executable} "
                               f"({', '.join(dirs) or 'none'}): the FMUs need it (pip install {mod})")
    env["PYTHONPATH"] = os.pathsep.join(dirs)
    return env


def format_environment(env: dict, export: bool = False) -> str:
    """The variables as shell lines (``NAME=value``, quoted where needed; ``export NAME=value``)."""
    return "\n".join(f"{'export ' if export else ''}{k}={shlex.quote(v)}" for k, v in env.items())
