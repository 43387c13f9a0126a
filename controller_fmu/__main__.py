"""Command line: ``python -m controller_fmu build --links N --output FILE.fmu``.

Exit status 0 on success (the FMU path is printed), 2 for bad arguments (argparse), 1 when the
FMU cannot be built (N < 2, invalid parameter, infeasible design, unwritable output); the
reason goes to stderr.
"""
from __future__ import annotations

import argparse
import sys


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m controller_fmu",
                                description="Build the GA-embedding controller FMU (FMI 2.0 CS).")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    b = sub.add_parser("build", help="build the controller FMU",
                       description="Build the n-link controller FMU (see README_fmi.md).")
    b.add_argument("--links", "-n", type=int, required=True, metavar="N",
                   help="number of links, N >= 2 (defaults: controller_fmu.scenarios)")
    b.add_argument("--output", "-o", required=True, metavar="FILE.fmu",
                   help="destination FMU file (must end in .fmu)")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.links < 2:
        print(f"error: --links must be >= 2 (a chain needs a pivot and an actuated joint), "
              f"got {args.links}", file=sys.stderr)
        return 1
    if not args.output.endswith(".fmu"):
        print(f"error: --output must name a .fmu file, got {args.output!r}", file=sys.stderr)
        return 1
    from plant_fmu.fmubuild import FmuBuildError
    from plant_fmu.mechanics import ParameterError, ShapeError

    from .build import build_controller_fmu
    from .reference import DesignError
    try:
        path = build_controller_fmu(args.links, args.output)
    except (FmuBuildError, ParameterError, ShapeError, DesignError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
