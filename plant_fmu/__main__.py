"""Command line: ``python -m plant_fmu build --links N [--native] --output FILE.fmu`` and
``python -m plant_fmu gait [--preset compass] ...`` (a periodic gait of a passive biped and its
stability, docs/walking_gait.md).

Exit status 0 on success (the FMU path is printed), 2 for bad arguments (argparse), 1 when the
FMU cannot be built (invalid N or parameter, unwritable output); the reason goes to stderr.
"""
from __future__ import annotations

import os
import sys

from ._cli import build_command


def _load():
    from .build import build_plant_fmu
    from .fmubuild import FmuBuildError
    from .mechanics import ParameterError, ShapeError
    return build_plant_fmu, (FmuBuildError, ParameterError, ShapeError)


def _load_native():
    from .mechanics import ParameterError, ShapeError
    from .nativebuild import NativeBuildError, build_native_plant_fmu
    return build_native_plant_fmu, (NativeBuildError, ParameterError, ShapeError)


def main(argv=None) -> int:
    # `ga-walker gait` runs this in a child process and names itself in the usage lines (GA_WALKER_PROG)
    prog = os.environ.get("GA_WALKER_PROG") or "python -m plant_fmu"
    return build_command(argv, prog=prog, what="the planar n-link plant FMU",
                         links_help="number of links, N >= 2", load=_load, gait=True, load_native=_load_native)


if __name__ == "__main__":
    sys.exit(main())
