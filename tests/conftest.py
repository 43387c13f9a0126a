"""Fixtures shared by the test files.

* ``builtin_fmus`` (session): the project's FMUs as ``ga-walker`` builds and caches them, by ``(kind, links)``
  (``builtin_fmus["plant", 4]``), each built at most once per session.
* ``default_ctrl`` (session): the controller of the default scenario (the paper's Example 2 on the 4-link).
  Tests must not change it (it is shared).
"""
from __future__ import annotations

import os

import pytest


class _BuiltinFmus(dict):
    """``(kind, links) -> str`` path of the built-in FMU, built (or taken from the cache) on first use, and
    again if the cache has dropped it since (it keeps a few versions per FMU: another checkout's run can
    push this one's out)."""

    def __getitem__(self, key):
        path = dict.get(self, key)
        if path is None or not os.path.isfile(path):
            from orchestrator.builtin import builtin_fmu
            kind, links = key
            path = str(builtin_fmu(kind, links))
            dict.__setitem__(self, key, path)
        return path


@pytest.fixture(scope="session")
def builtin_fmus():
    return _BuiltinFmus()


@pytest.fixture(scope="session")
def default_ctrl():
    from controller_fmu.scenarios import default_scenario
    return default_scenario().controller()
