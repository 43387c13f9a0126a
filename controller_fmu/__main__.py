"""Command line: ``python -m controller_fmu build --links N --output FILE.fmu``, ``python -m controller_fmu build
--native ...`` (the native C FMU, :mod:`controller_fmu.native_cli`) and ``python -m controller_fmu design-gait ...``
(:mod:`controller_fmu.gait_cli`).

Exit status 0 on success (the FMU path is printed), 2 for bad arguments (argparse), 1 when the
FMU cannot be built (N < 2, invalid parameter, infeasible design, unwritable output); the
reason goes to stderr.
"""
from __future__ import annotations

import sys

from plant_fmu._cli import build_command


def _load():
    from plant_fmu.fmubuild import FmuBuildError
    from plant_fmu.mechanics import ParameterError, ShapeError

    from .build import build_controller_fmu
    from .reference import DesignError
    return build_controller_fmu, (FmuBuildError, ParameterError, ShapeError, DesignError)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["design-gait"]:
        from .gait_cli import main as design_gait_main
        return design_gait_main(argv[1:])
    if argv[:1] == ["build"] and "--native" in argv[1:]:
        from .native_cli import main as native_main
        return native_main(argv[1:])
    return build_command(argv, prog="python -m controller_fmu",
                         what="the GA-embedding controller FMU",
                         links_help="number of links, N >= 2 (defaults: controller_fmu.scenarios)",
                         load=_load, load_native=_load)


if __name__ == "__main__":
    sys.exit(main())
