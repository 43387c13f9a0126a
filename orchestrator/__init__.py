"""Co-simulation master for the plant and controller FMUs (or FMUs from other tools).

The orchestrator talks to FMUs only (through fmpy): it imports neither the
plant's mechanics nor the controller's maths. Public API::

    from orchestrator import simulate, load_config
    result = simulate()                      # the embedded 4-link default scenario
    result = simulate("system.toml", out="results", step_size=5e-4)
    result.status, result.message, result.time, result["q[1]"]
    table = sweep("sweep.toml", out="sweep-out")   # many runs on Dask: a pandas DataFrame, one row a point
"""

from .config import ConfigError, SystemConfig, load_config, default_config, builtin_config
from .results import SimulationResult, read_results, summarize, format_summary
from .api import simulate, write_outputs
from .builtin import BuildError
from .sweep import load_sweep, sweep

__all__ = ["simulate", "load_config", "default_config", "builtin_config", "ConfigError", "BuildError",
           "SystemConfig", "SimulationResult", "read_results", "summarize", "format_summary", "write_outputs",
           "sweep", "load_sweep"]
