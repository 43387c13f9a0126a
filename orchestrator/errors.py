"""The error of every bad input: :class:`ConfigError` (``ga-walker`` exits 2 with its problems).

Below every other module of the orchestrator: the configuration readers (TOML in
:mod:`orchestrator.config`, SSP in :mod:`orchestrator.ssp`), the check against the FMUs and the
master all raise it.
"""

from __future__ import annotations

import difflib

__all__ = ["ConfigError", "suggest"]


class ConfigError(ValueError):
    """A configuration (or the FMUs it names) cannot be simulated.

    Parameters
    ----------
    problems : str or list of str
        One message per problem; ``str(error)`` joins them, one per line.
    """

    def __init__(self, problems):
        if isinstance(problems, str):
            problems = [problems]
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


def suggest(name: str, candidates, n: int = 3) -> str:
    """`` (did you mean 'a', 'b'?)`` or an empty string."""
    close = difflib.get_close_matches(name, list(candidates), n=n, cutoff=0.5)
    if not close:
        return ""
    return " (did you mean " + ", ".join(repr(c) for c in close) + "?)"
