"""Command line: ``python -m sensor_fmu build --links N --output FILE.fmu``.

Exit status 0 on success (the FMU path is printed), 2 for bad arguments (argparse), 1 when the FMU cannot be
built (an invalid N, an unwritable output); the reason goes to stderr.
"""
from __future__ import annotations

import sys

from plant_fmu._cli import build_command


def _load():
    from plant_fmu.fmubuild import FmuBuildError

    from .build import build_sensor_fmu
    from .sensor import SensorParameterError
    return build_sensor_fmu, (FmuBuildError, SensorParameterError)


def main(argv=None) -> int:
    return build_command(argv, prog="python -m sensor_fmu", what="the joint-encoder sensor FMU",
                         links_help="number of joints (the plant's links), N >= 2", load=_load, gait=False)


if __name__ == "__main__":
    sys.exit(main())
