"""The ``python -m <package> build --links N --output FILE.fmu`` command shared by both FMUs.

Exit status 0 on success (the FMU path is printed), 2 for bad arguments (argparse), 1 when the
FMU cannot be built (N < 2, an output that is not a .fmu, an invalid parameter, an infeasible
design, an unwritable output); the reason goes to stderr.
"""
from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence


def build_command(argv: Sequence[str] | None, *, prog: str, what: str, links_help: str,
                  load: Callable[[], tuple]) -> int:
    """Parse ``argv`` and build one FMU.

    Parameters
    ----------
    prog, what, links_help : str
        Program name, what is built (for the help texts) and the help of ``--links``.
    load : callable
        Returns ``(build, errors)``: ``build(n, output) -> Path`` and the exception types that
        mean "cannot be built" (imported lazily, so ``--help`` stays fast).
    """
    p = argparse.ArgumentParser(prog=prog, description=f"Build {what} (FMI 2.0 CS).")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    b = sub.add_parser("build", help=f"build {what}", description=f"Build {what} (see README_fmi.md).")
    b.add_argument("--links", "-n", type=int, required=True, metavar="N", help=links_help)
    b.add_argument("--output", "-o", required=True, metavar="FILE.fmu",
                   help="destination FMU file (must end in .fmu)")
    args = p.parse_args(argv)
    if args.links < 2:
        print(f"error: --links must be >= 2 (a chain needs a pivot and an actuated joint), "
              f"got {args.links}", file=sys.stderr)
        return 1
    if not args.output.endswith(".fmu"):
        print(f"error: --output must name a .fmu file, got {args.output!r}", file=sys.stderr)
        return 1
    build, errors = load()
    try:
        path = build(args.links, args.output)
    except errors as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(path)
    return 0
