"""The project's own FMUs, built in a subprocess and cached.

The orchestrator never imports ``plant_fmu`` or ``controller_fmu``: a pythonfmu
FMU runs inside the host interpreter and shares its ``sys.modules``, so the
host must not have loaded another copy of the FMU's code. The builders run as
``python -m plant_fmu build --links N --output FILE`` (likewise
``controller_fmu``) in a child process; the FMU is cached in ``fmus/`` of the
cache folder (``$GA_WALKER_CACHE``, default ``~/.cache/ga-walker``; see
:mod:`orchestrator.cache`) under a key made of the kind, N and a hash of the
package's source files, the Python and pythonfmu versions.

A cache entry is a folder holding the FMU and ``entry.json`` with its size and
SHA-256. Both are checked before every use; a damaged entry (a truncated copy,
a full disk, an entry without its record) is rebuilt, with a warning naming the
cache folder. A build goes to a temporary folder in the cache and is renamed
into place whole, so concurrent runs never see a half-written entry.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import json
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path

from .cache import ENTRY_FILE, cache_folder, make_temp, prune, publish, read_entry

__all__ = ["BuildError", "CacheWarning", "builtin_fmu", "build_fmu", "cache_dir", "check_entry", "source_hash",
           "builder_available"]

PACKAGES = {"plant": "plant_fmu", "controller": "controller_fmu", "sensor": "sensor_fmu"}
#: packages bundled into each kind's FMU (all of them key the cache: the controller bundles the mechanics)
BUNDLED = {"plant": ("plant",), "controller": ("controller", "plant"), "sensor": ("sensor", "plant")}


class BuildError(RuntimeError):
    """A builtin FMU could not be built (builder missing or failed)."""


class CacheWarning(UserWarning):
    """A cached FMU was damaged and is rebuilt."""


def cache_dir() -> Path:
    """Folder of the cached FMUs: ``fmus/`` of the cache folder (:func:`orchestrator.cache.cache_root`)."""
    return cache_folder("fmus")


def _package_dir(kind: str) -> Path:
    if kind not in PACKAGES:
        raise BuildError(f"unknown builtin kind {kind!r}; expected one of {', '.join(PACKAGES)}")
    # find_spec of a top-level package locates it without executing it.
    spec = importlib.util.find_spec(PACKAGES[kind])
    if spec is None or not spec.submodule_search_locations:
        raise BuildError(f"the package {PACKAGES[kind]!r} is not installed in {sys.executable}")
    return Path(list(spec.submodule_search_locations)[0])


def builder_available(kind: str) -> bool:
    """True when ``<package>/build.py`` exists (the builder of that FMU has landed)."""
    try:
        return (_package_dir(kind) / "build.py").is_file()
    except BuildError:
        return False


def source_hash(kind: str) -> str:
    """SHA-256 (16 hex digits) of the bundled packages' files, Python and pythonfmu versions."""
    h = hashlib.sha256()
    for part in BUNDLED[kind] if kind in BUNDLED else (kind,):
        root = _package_dir(part)
        h.update(PACKAGES[part].encode())
        for path in sorted(root.rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix not in (".pyc", ".fmu"):
                h.update(str(path.relative_to(root)).encode())
                h.update(path.read_bytes())
    h.update(sys.version.encode())
    try:
        h.update(importlib.metadata.version("pythonfmu").encode())
    except importlib.metadata.PackageNotFoundError:
        pass
    return h.hexdigest()[:16]


def build_fmu(kind: str, links: int, output: Path, timeout: float = 600.0, native: bool = False) -> Path:
    """Build the project's ``kind`` FMU for ``links`` links into ``output`` (a subprocess); ``native``: its native C
    build (``python -m plant_fmu build --native``, ``python -m controller_fmu build --native``: compiled with the
    machine's C compiler; the controller's with its default parameters fixed at build)."""
    if not builder_available(kind):
        raise BuildError(f"the builtin {kind} FMU cannot be built: {PACKAGES[kind]}/build.py does not exist yet "
                         f"(use fmu = \"path.fmu\" for the {kind} component instead)")
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", PACKAGES[kind], "build", "--links", str(int(links)), "--output", str(output)]
    if native:
        if kind not in ("plant", "controller"):
            raise BuildError(f"only the plant and the controller FMUs have a native build, not the {kind}")
        cmd.append("--native")
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise BuildError(f"building the {kind} FMU for {links} links timed out after {timeout:.0f} s") from None
    if proc.returncode != 0 or not output.is_file():
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-15:]
        raise BuildError(f"building the {kind} FMU for {links} links failed (exit {proc.returncode}): "
                         f"{' '.join(cmd)}\n" + "\n".join(tail))
    return output


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_entry(entry: Path) -> str | None:
    """None when the cached FMU in the entry folder ``entry`` is intact, else what is wrong with it."""
    record = read_entry(entry)
    name = record.get("file")
    if not isinstance(name, str) or not isinstance(record.get("size"), int) or "sha256" not in record:
        return f"no readable {ENTRY_FILE} beside the FMU (a half-written entry)"
    fmu = entry / name
    if not fmu.is_file():
        return f"{name} is missing"
    size = fmu.stat().st_size
    if size != record["size"]:
        return f"{name} has {size} bytes, {record['size']} recorded"
    if _sha256(fmu) != record["sha256"]:
        return f"the SHA-256 of {name} differs from the one recorded"
    return None


def builtin_fmu(kind: str, links: int, warn=None) -> Path:
    """Path of the cached builtin FMU, checked; built first when missing or damaged, which is said on stderr
    (``ga-walker: building the plant FMU for N = 4 (first use: none in the cache for this source; ...) ...``, then
    ``ga-walker: built the plant FMU for N = 4 in 1.4 s``).

    Parameters
    ----------
    kind : {"plant", "controller"}
    links : int
    warn : callable(str), optional
        Receives the warning of a damaged entry that is rebuilt (default: ``warnings.warn``
        with :class:`CacheWarning`).

    Raises
    ------
    BuildError
        When the FMU cannot be built or the cache folder cannot be written.
    """
    stem = f"{kind}_{int(links)}links"          # the file name `ga-walker build` writes, too
    folder = cache_dir()
    digest = source_hash(kind)
    entry = folder / f"{stem}-{digest}"
    name = f"{stem}.fmu"
    if entry.exists():
        problem = check_entry(entry)
        if problem is None:
            return entry / name
        message = (f"the cached {kind} FMU for {links} links is damaged ({problem}): rebuilding it in the cache "
                   f"folder {folder} (`ga-walker cache` shows the cache, `ga-walker cache clear` empties it)")
        if warn is None:
            warnings.warn(message, CacheWarning, stacklevel=2)
        else:
            warn(message)
    try:
        tmp = make_temp(folder, f"build-{stem}")
    except OSError as e:
        raise BuildError(f"cannot write the FMU cache folder {str(folder)!r}: {e} (set GA_WALKER_CACHE to "
                         "another folder)") from None
    first = not entry.exists()
    started = time.monotonic()
    why = "first use: none in the cache for this source" if first else "the cached one is damaged"
    _say(f"building the {kind} FMU for N = {int(links)} ({why}; kept in the cache for the next runs) ...")
    try:
        fmu = build_fmu(kind, links, tmp / name)
        record = {"file": name, "size": fmu.stat().st_size, "sha256": _sha256(fmu), "kind": kind,
                  "links": int(links), "source_hash": digest}
        (tmp / ENTRY_FILE).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    try:
        publish(tmp, entry, lambda e: check_entry(e) is None)
    except OSError as e:
        raise BuildError(f"cannot write the FMU cache folder {str(folder)!r}: {e}") from None
    prune(folder, f"{stem}-", keep=KEEP_VERSIONS)
    _say(f"built the {kind} FMU for N = {int(links)} in {time.monotonic() - started:.1f} s")
    return entry / name


def _say(text: str) -> None:
    """A line about a build on stderr (the user waits for it), at once."""
    print(f"ga-walker: {text}", file=sys.stderr, flush=True)


#: cached builds kept per kind and N (older source versions are deleted, newest first kept)
KEEP_VERSIONS = 4
