"""Reading a TOML file given on the command line, with errors that name it."""
from __future__ import annotations

from pathlib import Path

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from .errors import ConfigError

__all__ = ["read_toml_file"]


def read_toml_file(path, what: str) -> dict:
    """The TOML document at ``path`` as a dict, or :class:`ConfigError` naming ``what`` and the path (missing, a
    folder, unreadable, invalid TOML)."""
    path = Path(path)
    shown = str(path)
    if not path.is_file():
        raise ConfigError(f"{what} {shown!r} does not exist" if not path.exists()
                          else f"{what} {shown!r} is not a file")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read {what} {shown!r}: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{what} {shown!r} is not valid TOML: {e}") from None
