"""A persistent cache of the controller's design, so that a run's initialization does not redesign.

The design of :func:`controller_fmu.runtime.design_controller` (the reference by bisection, its
checks, the gains; for the sampled-data LQR 500 matrix exponentials) is deterministic: the same
parameters and the same code give the same controller bit for bit. :class:`PersistentDesignCache`
keeps designs in three places, looked up in this order:

1. memory, per process (module level: it survives ``fmi2Reset`` and serves every instance of the
   same build; designs are immutable);
2. the FMU's ``resources/default_design.pkl``: the design of the parameter values the FMU was
   built with, written by :mod:`controller_fmu.build`;
3. the cache folder ``designs/`` below ga-walker's one cache folder (``$GA_WALKER_CACHE``, default
   ``~/.cache/ga-walker``, the folder of :mod:`orchestrator.cache`), one file per design; a miss
   designs and stores the result there (written to a temporary file, then renamed into place).

Key
    SHA-256 of: the code version (a hash of the ``controller_fmu`` and ``plant_fmu`` sources,
    computed when the FMU is built and read from its ``fmu_config.json``), the Python, numpy
    and scipy versions of the process, the number of links and every parameter of
    :func:`~controller_fmu.runtime.parameter_kinds` (exact values). A changed parameter, a
    changed source file or another numpy misses.

File
    ``GAW-DESIGN 1`` + a JSON header line (the key, the payload's size and SHA-256) + the
    payload, a pickle of the :class:`~controller_fmu.GAController`,
    :class:`~controller_fmu.sampled.SampledLQR`, :class:`~controller_fmu.phase.PhaseLaw`,
    :class:`~controller_fmu.gait_law.GaitLaw` or :class:`~controller_fmu.gait_set.GaitSet`. The generated functions a
    :class:`~plant_fmu.mechanics.LinkChain` caches lazily are left out (they are regenerated on
    first use). A file is used only when its header names the key asked for, its payload has the
    recorded size and SHA-256, and the unpickled object is a design of this code: the unpickler
    resolves only this project's classes (under the bundled copy's names) and the few numpy, scipy
    and standard-library names a design holds, so a forged file calls no function; anything else
    is a corrupt file, ignored with a warning and replaced.

``GA_WALKER_DESIGN_CACHE=0`` (or ``off``) turns the resources and folder look-ups off (every
initialization designs; for measurements).
"""
from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import json
import os
import pickle
import re
import sys
import tempfile
import types
from collections import OrderedDict
from pathlib import Path
from typing import Callable, Mapping, Optional

__all__ = ["PersistentDesignCache", "code_version", "design_key", "dumps", "loads", "cache_folder",
           "RESOURCE_FILE", "CorruptDesign"]

MAGIC = b"GAW-DESIGN 1\n"
RESOURCE_FILE = "default_design.pkl"
SUBFOLDER = "designs"
ENV_SWITCH = "GA_WALKER_DESIGN_CACHE"
#: designs kept in memory per process
MEMORY_SIZE = 8

_MEMORY: "OrderedDict[str, object]" = OrderedDict()

#: this module's package prefix: '' here, '_gaw_<hash>_' in an FMU's bundled copy
_PREFIX = __name__[: -len("controller_fmu.design_cache")]
_OWN = re.compile(r"^(?:_gaw_[0-9a-f]+_)?(controller_fmu|plant_fmu)(\..*)?$")
#: module (or ``prefix.``) -> the names a design's pickle may hold (None: any class of it)
_FOREIGN = {
    "numpy": {"dtype", "ndarray"},
    "numpy._core.multiarray": {"scalar", "_reconstruct"}, "numpy.core.multiarray": {"scalar", "_reconstruct"},
    "numpy._core.numeric": {"_frombuffer"}, "numpy.core.numeric": {"_frombuffer"},
    "numpy.polynomial.": None,
    "scipy.integrate._ivp.": None,
    "collections": {"OrderedDict"},
    "builtins": {"set", "frozenset", "complex", "slice", "range", "bytearray"},
}


class CorruptDesign(ValueError):
    """A design cache file that is not what it claims to be."""


def enabled() -> bool:
    return os.environ.get(ENV_SWITCH, "1").strip().lower() not in ("0", "off", "no", "false")


def cache_folder() -> Path:
    """``designs/`` of the ga-walker cache folder (the rule of :func:`orchestrator.cache.cache_root`)."""
    env = os.environ.get("GA_WALKER_CACHE")
    root = Path(env).expanduser() if env else Path.home() / ".cache" / "ga-walker"
    return root / SUBFOLDER


def code_version() -> str:
    """SHA-256 (16 hex digits) of the ``controller_fmu`` and ``plant_fmu`` sources (``*.py``), as
    installed: computed by the builder and stored in the FMU (a bundled copy's sources differ)."""
    h = hashlib.sha256()
    for pkg in ("controller_fmu", "plant_fmu"):
        spec = importlib.util.find_spec(pkg)
        root = Path(list(spec.submodule_search_locations)[0])
        for f in sorted(root.rglob("*.py")):
            rel = f.relative_to(root)
            if "__pycache__" in rel.parts or (rel.parts and rel.parts[0] == "tests"):
                continue
            h.update(f"\n--{pkg}/{rel.as_posix()}\n".encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _versions() -> str:
    import numpy
    import scipy
    return f"python {sys.version}; numpy {numpy.__version__}; scipy {scipy.__version__}"


def design_key(params: Mapping, n: int, code: str) -> str:
    """The cache key of a design (see the module docstring)."""
    body = json.dumps({"code": code, "versions": _versions(), "n": int(n),
                       "params": {k: params[k] for k in sorted(params)}}, sort_keys=True)
    return hashlib.sha256(body.encode()).hexdigest()


def _rebuild(cls, state):
    obj = cls.__new__(cls)
    obj.__dict__.update(state)
    return obj


class _Pickler(pickle.Pickler):
    """Leaves out generated functions cached in an object's attributes (lazy: None is rebuilt)."""

    def reducer_override(self, obj):
        d = getattr(obj, "__dict__", None)
        if (isinstance(d, dict) and not isinstance(obj, (type, types.ModuleType, types.FunctionType))
                and any(isinstance(v, types.FunctionType) for v in d.values())):
            state = {k: (None if isinstance(v, types.FunctionType) else v) for k, v in d.items()}
            return _rebuild, (type(obj), state)
        return NotImplemented


class _Unpickler(pickle.Unpickler):
    """Resolves this project's classes (under this copy's names) and the few names of numpy, scipy and
    the standard library that a design holds (:data:`_FOREIGN`); refuses every other name, so that no
    function of a forged file is called."""

    def find_class(self, module, name):
        own = _OWN.match(module)
        if own:
            obj = super().find_class(_PREFIX + own.group(1) + (own.group(2) or ""), name)
            if isinstance(obj, type) or obj is _rebuild:
                return obj
        elif _foreign_ok(module, name):
            obj = super().find_class(module, name)
            if isinstance(obj, type) or name in _FOREIGN.get(module, ()):
                return obj
        raise CorruptDesign(f"it names {module}.{name}, which no design contains")


def _foreign_ok(module: str, name: str) -> bool:
    for prefix, names in _FOREIGN.items():
        if module == prefix or (prefix.endswith(".") and module.startswith(prefix)):
            return names is None or name in names
    return False


def dumps(design, key: str) -> bytes:
    """The bytes of a cache file holding ``design`` under ``key``."""
    buf = io.BytesIO()
    _Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump(design)
    payload = buf.getvalue()
    header = json.dumps({"key": key, "size": len(payload), "sha256": hashlib.sha256(payload).hexdigest()})
    return MAGIC + header.encode() + b"\n" + payload


def loads(data: bytes, key: str):
    """The design in the bytes of a cache file; :class:`CorruptDesign` (saying why) unless it is the
    intact design stored under ``key``."""
    from .runtime import GAController, GaitLaw, GaitSet, PhaseLaw, SampledLQR
    if not data.startswith(MAGIC):
        raise CorruptDesign("it does not start as a design cache file")
    line_end = data.find(b"\n", len(MAGIC))
    try:
        header = json.loads(data[len(MAGIC):line_end].decode())
        if not isinstance(header, dict):
            raise ValueError("not a table")
    except (ValueError, UnicodeDecodeError) as e:
        raise CorruptDesign(f"its header is unreadable ({e})") from None
    if header.get("key") != key:
        raise CorruptDesign("its header names another design")
    payload = data[line_end + 1:] if line_end >= 0 else b""
    if len(payload) != header.get("size"):
        raise CorruptDesign(f"it holds {len(payload)} bytes of design, {header.get('size')} recorded (truncated?)")
    if hashlib.sha256(payload).hexdigest() != header.get("sha256"):
        raise CorruptDesign("the SHA-256 of its design differs from the one recorded")
    try:
        design = _Unpickler(io.BytesIO(payload)).load()
    except CorruptDesign:
        raise
    except Exception as e:
        raise CorruptDesign(f"its design cannot be read ({type(e).__name__}: {e})") from None
    if type(design) not in (GAController, SampledLQR, PhaseLaw, GaitLaw, GaitSet):
        raise CorruptDesign(f"it holds a {type(design).__name__}, not a controller design")
    return design


class PersistentDesignCache:
    """``parameters -> design`` from memory, the FMU's resources, the cache folder, else designed.

    A drop-in for :class:`controller_fmu.runtime.DesignCache` (``get(params, n)``).

    Parameters
    ----------
    resources : path or None
        The FMU's resources folder (holding :data:`RESOURCE_FILE`).
    code : str or None
        The code version the FMU was built from (``fmu_config.json``'s ``design_code``); None: only
        the memory cache (no file is trusted without it).
    warn : callable(str), optional
        Receives the warning of a corrupt cache file (default: stderr).
    """

    def __init__(self, resources=None, code: Optional[str] = None, warn: Optional[Callable[[str], None]] = None):
        self.resources = Path(resources) if resources else None
        self.code = code
        self.warn = warn or (lambda msg: print(f"ga-walker: warning: {msg}", file=sys.stderr, flush=True))
        #: where the last design came from: "memory", "resources", "folder" or "designed"
        self.last_source: Optional[str] = None

    def get(self, params: Mapping, n: int):
        from .runtime import design_controller, params_key
        mem_key = f"{self.code} {int(n)} {params_key(params)}"
        if mem_key in _MEMORY:
            _MEMORY.move_to_end(mem_key)
            self.last_source = "memory"
            return _MEMORY[mem_key]
        design, key = None, None
        use_files = self.code is not None and enabled()
        if use_files:
            key = design_key(params, n, self.code)
            design = self._from_files(key)
        if design is None:
            design = design_controller(params, n)
            self.last_source = "designed"
            if use_files:
                self._store(design, key)
        _MEMORY[mem_key] = design
        while len(_MEMORY) > MEMORY_SIZE:
            _MEMORY.popitem(last=False)
        return design

    def _from_files(self, key: str):
        candidates = []
        if self.resources is not None:
            candidates.append(("resources", self.resources / RESOURCE_FILE, False))
        candidates.append(("folder", cache_folder() / f"{key[:32]}.pkl", True))
        for source, path, report in candidates:
            try:
                data = path.read_bytes()
            except OSError:
                continue
            try:
                design = loads(data, key)
            except CorruptDesign as e:
                if report or "another design" not in str(e):   # the FMU's default design of other parameters
                    self.warn(f"ignoring the corrupt controller design cache file {path}: {e}; designing anew")
                continue
            self.last_source = source
            return design
        return None

    def _store(self, design, key: str) -> None:
        """Write the design's file into the cache folder (a temporary file renamed into place); a cache
        that cannot be written is no error (the next run designs again)."""
        folder, tmp = cache_folder(), None
        try:
            data = dumps(design, key)
            folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".tmp-design-", dir=folder)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            mask = os.umask(0o022)
            os.umask(mask)
            os.chmod(tmp, 0o666 & ~mask)          # a new file's mode (mkstemp's is 0600)
            os.replace(tmp, folder / f"{key[:32]}.pkl")
            tmp = None
        except (OSError, pickle.PicklingError, TypeError, AttributeError):
            pass
        finally:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
