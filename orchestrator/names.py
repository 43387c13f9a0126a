"""Names in a configuration: a component's own names for the canonical ones, and endpoints.

:class:`NameMap` maps the orchestrator's canonical names (``q[3]``) to an FMU's own names
(``angle_3``); :func:`split_endpoint` and :func:`expand_endpoint` read ``component.variable``
endpoints with one index range (``plant.q[1..4]``).
"""

from __future__ import annotations

import re
from typing import Mapping

from .errors import ConfigError

__all__ = ["NameMap", "split_endpoint", "expand_endpoint"]


class NameMap:
    """Map the orchestrator's canonical names (``q[3]``) to a component's own names.

    Entries of the ``names`` table are either exact (``"q[1]" = "angle_1"``)
    or patterns with ``{i}`` standing for an integer index on both sides
    (``"q[{i}]" = "angle_{i}"``). Exact entries win over patterns.

    Parameters
    ----------
    names : mapping of str to str
        Canonical name (or pattern) -> the component's variable name (or pattern).
    """

    def __init__(self, names: Mapping[str, str] | None = None):
        self.exact: dict[str, str] = {}
        self.patterns: list[tuple[re.Pattern, str, re.Pattern, str]] = []
        for key, value in (names or {}).items():
            if "{i}" in key:
                if "{i}" not in value:
                    raise ConfigError(f"names: pattern {key!r} maps to {value!r}, which lacks '{{i}}'")
                self.patterns.append((self._regex(key), value, self._regex(value), key))
            else:
                self.exact[key] = value
        self.reverse_exact = {v: k for k, v in self.exact.items()}

    @staticmethod
    def _regex(pattern: str) -> re.Pattern:
        parts = pattern.split("{i}")
        return re.compile("^" + r"(\d+)".join(re.escape(p) for p in parts) + "$")

    def to_actual(self, canonical: str) -> str:
        """The component's name for ``canonical`` (``canonical`` itself if unmapped)."""
        if canonical in self.exact:
            return self.exact[canonical]
        for regex, value, _, _ in self.patterns:
            m = regex.match(canonical)
            if m:
                return value.replace("{i}", m.group(1))
        return canonical

    def to_canonical(self, actual: str) -> str | None:
        """The canonical name of the component's variable ``actual``, or None if unmapped."""
        if actual in self.reverse_exact:
            return self.reverse_exact[actual]
        for _, _, regex, key in self.patterns:
            m = regex.match(actual)
            if m:
                return key.replace("{i}", m.group(1))
        return None

    def __bool__(self):
        return bool(self.exact or self.patterns)


_RANGE = re.compile(r"(\[|\{)(\d+)\.\.(\d+)(\]|\})")


def split_endpoint(endpoint: str, where: str) -> tuple[str, str]:
    """``"plant.q[1]"`` -> ``("plant", "q[1]")``; the component is what precedes the first dot."""
    comp, dot, var = str(endpoint).partition(".")
    if not dot or not comp or not var:
        raise ConfigError(f"{where}: {endpoint!r} is not of the form component.variable")
    return comp, var


def expand_endpoint(endpoint: str, where: str = "connection") -> list[tuple[str, str]]:
    """Expand one index range: ``plant.q[1..3]`` -> ``[(plant, q[1]), (plant, q[2]), (plant, q[3])]``.

    ``x_{1..2}`` expands to ``x_1``, ``x_2`` (braces dropped).
    """
    comp, var = split_endpoint(endpoint, where)
    m = _RANGE.search(var)
    if not m:
        return [(comp, var)]
    if _RANGE.search(var, m.end()):
        raise ConfigError(f"{where}: {endpoint!r} has more than one index range")
    a, b = int(m.group(2)), int(m.group(3))
    if b < a:
        raise ConfigError(f"{where}: empty index range {a}..{b} in {endpoint!r}")
    keep = m.group(1) == "["
    out = []
    for i in range(a, b + 1):
        idx = f"[{i}]" if keep else str(i)
        out.append((comp, var[:m.start()] + idx + var[m.end():]))
    return out
