"""The project's own FMUs, built in a subprocess and cached.

The orchestrator never imports ``plant_fmu`` or ``controller_fmu``: a pythonfmu
FMU runs inside the host interpreter and shares its ``sys.modules``, so the
host must not have loaded another copy of the FMU's code. The builders run as
``python -m plant_fmu build --links N --output FILE`` (likewise
``controller_fmu``) in a child process; the FMU is cached under
``$GA_WALKER_CACHE`` (default ``~/.cache/ga-walker/fmus``) with a key made of
the kind, N and a hash of the package's source files, the Python and pythonfmu
versions.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["BuildError", "builtin_fmu", "build_fmu", "cache_dir", "source_hash", "builder_available"]

PACKAGES = {"plant": "plant_fmu", "controller": "controller_fmu"}
#: packages bundled into each kind's FMU (all of them key the cache: the controller bundles the mechanics)
BUNDLED = {"plant": ("plant",), "controller": ("controller", "plant")}


class BuildError(RuntimeError):
    """A builtin FMU could not be built (builder missing or failed)."""


def cache_dir() -> Path:
    """Folder of cached FMUs: ``$GA_WALKER_CACHE`` or ``~/.cache/ga-walker/fmus``."""
    env = os.environ.get("GA_WALKER_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "ga-walker" / "fmus"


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
    """Build the project's ``kind`` FMU for ``links`` links into ``output`` (a subprocess); ``native``: the
    plant's native C build (``python -m plant_fmu build --native``, compiled with the machine's C compiler)."""
    if not builder_available(kind):
        raise BuildError(f"the builtin {kind} FMU cannot be built: {PACKAGES[kind]}/build.py does not exist yet "
                         f"(use fmu = \"path.fmu\" for the {kind} component instead)")
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", PACKAGES[kind], "build", "--links", str(int(links)), "--output", str(output)]
    if native:
        if kind != "plant":
            raise BuildError(f"only the plant FMU has a native build, not the {kind}")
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


def builtin_fmu(kind: str, links: int) -> Path:
    """Path of the cached builtin FMU, building it first if needed.

    The build goes to a temporary file in the cache folder, then is moved into
    place atomically, so concurrent runs never see a half-written FMU.
    """
    key = f"{kind}-{int(links)}links-{source_hash(kind)}.fmu"
    folder = cache_dir()
    target = folder / key
    if target.is_file():
        return target
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmpdir = Path(tempfile.mkdtemp(prefix=f".build-{kind}-", dir=folder))
    except OSError as e:
        raise BuildError(f"cannot create the FMU cache folder {str(folder)!r}: {e} (set GA_WALKER_CACHE)") from None
    try:
        built = build_fmu(kind, links, tmpdir / key)
        os.replace(built, target)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    _prune(folder, f"{kind}-{int(links)}links-", keep=KEEP_VERSIONS)
    return target


#: cached builds kept per kind and N (older source versions are deleted, newest first kept)
KEEP_VERSIONS = 4


def _prune(folder: Path, prefix: str, keep: int) -> None:
    entries = sorted(folder.glob(prefix + "*.fmu"), key=lambda p: p.stat().st_mtime, reverse=True)
    for old in entries[keep:]:
        try:
            old.unlink()
        except OSError:
            pass
