"""Test-session plumbing.

pythonfmu 0.7.0's binary can abort a process at exit once one of its FMUs has been loaded in it
(it deletes its interpreter-state object twice during teardown; measured and documented in
README_fmi.md).  The tests load most FMUs in subprocesses, but a few load them in the pytest
process itself (the orchestrator's in-process API tests).  So that such an abort after the
summary cannot turn a green run into a failed exit status, the session ends with ``os._exit``
and pytest's own exit status -- only when a project FMU was actually loaded in this process.
"""
import os
import sys

import pytest

_EXIT = {"status": None}


def pytest_sessionfinish(session, exitstatus):
    _EXIT["status"] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    loaded = any(name.startswith("_gaw_") for name in sys.modules)
    if loaded and _EXIT["status"] is not None:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT["status"])
