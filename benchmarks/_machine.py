"""What machine a benchmark ran on (printed at the top of every benchmark's output), and its child processes."""
from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def machine_info(libraries: bool = True, blas: bool = True) -> str:
    """CPU (lscpu), Python, optionally numpy/scipy versions and the BLAS thread settings, load average."""
    lines = []
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
        keep = ("Architecture", "CPU(s):", "Model name", "Thread(s) per core", "CPU max MHz")
        lines = [ln.strip() for ln in lscpu if ln.strip().startswith(keep)]
    except OSError:
        pass
    lines.append(f"python {platform.python_version()} ({platform.python_implementation()}), "
                 f"{platform.system()} {platform.release()}")
    if libraries:
        try:
            import numpy
            import scipy
            lines.append(f"numpy {numpy.__version__}, scipy {scipy.__version__}")
        except ImportError:
            pass
    if blas:
        env = {k: os.environ[k] for k in BLAS_VARS if k in os.environ}
        lines.append("BLAS threads: " + (", ".join(f"{k}={v}" for k, v in env.items()) or "not set (library default)"))
    try:
        lines.append(f"load average {os.getloadavg()[0]:.2f} at start")
    except OSError:
        pass
    return "\n".join(lines)


def child_json(*args) -> dict:
    """Run ``python ARGS`` in a fresh interpreter (one that has not imported the project's FMU packages) and
    return the JSON of the last line it prints; on failure print its stderr and exit 1."""
    proc = subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True)
    if proc.returncode != 0:
        print(proc.stderr, file=sys.stderr)
        raise SystemExit(1)
    return json.loads(proc.stdout.strip().splitlines()[-1])
