"""Every cache of ga-walker, below one folder: ``$GA_WALKER_CACHE`` (default ``~/.cache/ga-walker``).

Sub-folders
    ``fmus/``
        the project's FMUs built for N links (:mod:`orchestrator.builtin`): one entry folder per
        build, ``<kind>_<N>links-<source hash>/``, holding the FMU ``<kind>_<N>links.fmu`` (the name
        ``ga-walker build`` gives it) and ``entry.json`` (its size
        and SHA-256, checked before every use);
    ``ssp/``
        SSP archives unpacked for ``ga-walker run FILE.ssp`` (:mod:`orchestrator.ssp`): one
        folder per archive content (the first 16 hex digits of its SHA-256).
    ``designs/``
        the controller FMU's designs for parameters other than its built defaults, written by the
        FMU itself (``controller_fmu/design_cache.py``, which finds this folder by the same rule):
        one file per design, checked against its recorded SHA-256 before use.

Entries are published whole: made in a temporary folder beside them (``.tmp-*``), then renamed
into place (``os.replace``, atomic on one file system), so that a concurrent run sees an entry
complete or not at all; a damaged entry is first renamed aside, then deleted. :func:`describe`
and :func:`clear` are ``ga-walker cache`` and ``ga-walker cache clear``: clearing removes the
sub-folders above (and leftovers of interrupted builds), never anything else of the folder, so
``GA_WALKER_CACHE`` may name a folder that holds other files.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Callable

__all__ = ["cache_root", "cache_folder", "make_temp", "publish", "discard", "prune", "read_entry", "describe",
           "clear", "SUBFOLDERS", "ENTRY_FILE"]

#: the sub-folders of the cache, what each holds
SUBFOLDERS = {"fmus": "the project's FMUs, built for N links", "ssp": "SSP archives unpacked for `run FILE.ssp`",
              "designs": "the controller FMU's designs (controller_fmu.design_cache), one file each",
              "gaits": "designed gaits (ga-walker design-gait): gait-<key>.json per request, walk-* folders"}
#: the record beside a cached FMU: its size and SHA-256
ENTRY_FILE = "entry.json"
_TMP = ".tmp-"


def cache_root() -> Path:
    """The one cache folder: ``$GA_WALKER_CACHE``, or ``~/.cache/ga-walker``."""
    env = os.environ.get("GA_WALKER_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "ga-walker"


def cache_folder(name: str) -> Path:
    """The sub-folder ``name`` (one of :data:`SUBFOLDERS`) of the cache (not created)."""
    if name not in SUBFOLDERS:
        raise ValueError(f"unknown cache sub-folder {name!r}; expected one of {', '.join(SUBFOLDERS)}")
    return cache_root() / name


def make_temp(folder: Path, what: str) -> Path:
    """A new temporary folder in ``folder`` (created with its parents) to build an entry in.

    Raises
    ------
    OSError
        When the cache folder cannot be created or written.
    """
    folder.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f"{_TMP}{what}-", dir=folder))


def discard(path: Path) -> None:
    """Remove an entry: rename it aside first (atomic), so that no reader sees it half deleted."""
    try:
        trash = Path(tempfile.mkdtemp(prefix=f"{_TMP}trash-", dir=path.parent))
        path.replace(trash / "old")
    except OSError:
        return
    shutil.rmtree(trash, ignore_errors=True)


def publish(tmp: Path, target: Path, is_valid: Callable[[Path], bool]) -> Path:
    """Rename the complete folder ``tmp`` to ``target``; return ``target``.

    When ``target`` exists already, a valid one (a concurrent run published it first) is kept
    and ``tmp`` deleted; a damaged one is moved aside and replaced.
    """
    try:
        try:
            tmp.replace(target)                # fails when target is a non-empty folder
            return target
        except OSError:
            if target.exists() and is_valid(target):
                return target
        discard(target)
        tmp.replace(target)
        return target
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def prune(folder: Path, prefix: str, keep: int) -> None:
    """Delete all but the ``keep`` newest entries of ``folder`` whose names start with ``prefix``."""
    try:
        entries = sorted((p for p in folder.glob(prefix + "*") if not p.name.startswith(_TMP)),
                         key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return
    for old in entries[keep:]:
        if old.is_dir():
            discard(old)
        else:
            try:
                old.unlink()
            except OSError:
                pass


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def _human(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"  # pragma: no cover


def describe(check_fmu: Callable[[Path], str | None] | None = None) -> str:
    """What the cache holds, as ``ga-walker cache`` prints it.

    Parameters
    ----------
    check_fmu : callable(entry folder) -> None or str, optional
        Tells whether a cached FMU entry is intact (None) or what is wrong with it.
    """
    root = cache_root()
    where = ("$GA_WALKER_CACHE" if os.environ.get("GA_WALKER_CACHE") else "the default; set GA_WALKER_CACHE "
             "to move it")
    lines = [f"cache folder: {root} ({where})"]
    total = 0
    for name, what in SUBFOLDERS.items():
        folder = root / name
        items = sorted(p for p in folder.iterdir() if not p.name.startswith(_TMP)) if folder.is_dir() else []
        size = sum(_size(p) for p in items)
        total += size
        lines.append(f"{name}/: {what}: {len(items)} entr{'y' if len(items) == 1 else 'ies'}, {_human(size)}")
        for p in items:
            stamp = time.strftime("%Y-%m-%d %H:%M", time.localtime(p.stat().st_mtime))
            state = ""
            if name == "fmus":
                if not p.is_dir():
                    state = "unused (a build of an earlier layout)"
                elif check_fmu is not None:
                    problem = check_fmu(p)
                    state = "ok" if problem is None else f"damaged: {problem} (rebuilt when next used)"
            lines.append(f"  {p.name:<40} {_human(_size(p)):>9}  {stamp}  {state}".rstrip())
        leftovers = [p for p in folder.iterdir() if p.name.startswith(_TMP)] if folder.is_dir() else []
        if leftovers:
            size = _human(sum(map(_size, leftovers)))
            lines.append(f"  ({len(leftovers)} leftover(s) of interrupted builds: {size})")
    lines.append(f"total {_human(total)}; `ga-walker cache clear` empties it (FMUs are rebuilt when next needed)")
    return "\n".join(lines)


def clear() -> tuple[int, int]:
    """Remove every entry of the cache's sub-folders; return (entries removed, bytes freed).

    Raises
    ------
    OSError
        When an entry cannot be removed (no permission).
    """
    root = cache_root()
    count = freed = 0
    for name in SUBFOLDERS:
        folder = root / name
        if not folder.is_dir():
            continue
        for p in list(folder.iterdir()):
            freed += _size(p)
            count += not p.name.startswith(_TMP)
            if p.is_dir():
                shutil.rmtree(p)
            else:
                p.unlink()
        folder.rmdir()
    return count, freed


def read_entry(entry: Path) -> dict:
    """The ``entry.json`` of a cache entry ({} when missing or unreadable)."""
    try:
        data = json.loads((entry / ENTRY_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}
