"""``python -m controller_fmu build --native``: the native (C) controller FMU with its design parameters fixed at
build (:mod:`controller_fmu.nativebuild`).

``python -m controller_fmu build --native --links N --output FILE.fmu [--config SYSTEM.toml] [--param NAME=VALUE ...]``

``--config``: the parameters of the controller component of a system configuration (``builtin = "controller"``,
its ``[components.<name>.parameters]``; the file a ``ga-walker design-gait`` writes, ``gait.toml``); ``--param``
(repeatable, after ``--config``'s): one FMU parameter, ``law=3``, ``"m[2]=4.5"``, ``theta_from_proof=true``.
Exit status 0 on success (the FMU path printed), 2 for bad arguments, 1 when the FMU cannot be built (an invalid
or unknown parameter, an infeasible design, a law the native build does not have, no C compiler, an unwritable
output); the reason goes to stderr.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m controller_fmu build",
        description="Build the native C controller FMU (compiled now with the machine's C compiler: $CC, gcc or cc; "
                    "no Python at run time). The design (references, gain tables, paths) is done now, so every "
                    "parameter is fixed at the value given here: the FMU refuses another value when it is set. "
                    "Laws 1 (sampled-data LQR) and 3 (designed gaits, with a gait set); no "
                    "observer (measurement = 0). See docs/fmi_controller.md.")
    p.add_argument("--native", action="store_true", required=True, help="the native C build (this command)")
    p.add_argument("--links", "-n", type=int, required=True, metavar="N", help="number of links, N >= 2")
    p.add_argument("--output", "-o", required=True, metavar="FILE.fmu", help="destination FMU file (must end in .fmu)")
    p.add_argument("--config", metavar="SYSTEM.toml",
                   help="take the controller's parameters from this system configuration's controller component "
                        "(e.g. the gait.toml of ga-walker design-gait)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="one controller parameter by its FMU name (repeatable; after --config's)")
    return p


def config_parameters(path) -> dict:
    """The parameters of the controller component of the system configuration at ``path`` (ValueError naming the
    file and what is wrong)."""
    from orchestrator.config import load_config
    from orchestrator.errors import ConfigError
    try:
        cfg = load_config(Path(path))
    except ConfigError as exc:
        raise ValueError(f"--config {path}: {exc}") from None
    comps = [c for c in cfg.components.values() if c.role == "controller" or c.builtin == "controller"]
    if len(comps) != 1:
        raise ValueError(f"--config {path}: expected one controller component, found {len(comps)}")
    return dict(comps[0].parameters or {})


def parse_param(text: str, kinds: dict):
    """``(name, value)`` of ``NAME=VALUE`` typed by the parameter's kind (ValueError naming the problem)."""
    name, sep, value = text.partition("=")
    name, value = name.strip(), value.strip()
    if not sep or not name or not value:
        raise ValueError(f"--param {text!r}: expected NAME=VALUE")
    kind = kinds.get(name)
    if kind is None:
        raise ValueError(f"--param {text!r}: {name!r} is not a controller parameter (FMU names, e.g. 'm[2]', 'law')")
    try:
        if kind == "Boolean":
            low = value.lower()
            if low not in ("true", "false", "1", "0"):
                raise ValueError
            return name, low in ("true", "1")
        if kind == "Integer":
            return name, int(value)
        return name, float(value)
    except ValueError:
        article = "an" if kind == "Integer" else "a"
        raise ValueError(f"--param {text!r}: {name} is {article} {kind}, got {value!r}") from None


def main(argv) -> int:
    """Run the command (``argv`` after ``build``); returns the exit status."""
    args = _parser().parse_args(argv)
    if args.links < 2:
        print(f"error: --links must be >= 2 (a chain needs a pivot and an actuated joint), got {args.links}",
              file=sys.stderr)
        return 1
    if not args.output.endswith(".fmu"):
        print(f"error: --output must name a .fmu file, got {args.output!r}", file=sys.stderr)
        return 1
    from plant_fmu.fmubuild import FmuBuildError
    from plant_fmu.mechanics import ParameterError, ShapeError

    from .nativebuild import build_native_controller_fmu
    from .reference import DesignError
    from .runtime import parameter_kinds
    try:
        params = config_parameters(args.config) if args.config else {}
        kinds = parameter_kinds(args.links)
        for text in args.param:
            name, value = parse_param(text, kinds)
            params[name] = value
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    command = "python -m controller_fmu build " + " ".join(shlex.quote(a) for a in argv)
    try:
        path = build_native_controller_fmu(args.links, args.output, command=command, **params)
    except (FmuBuildError, ParameterError, ShapeError, DesignError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(path)
    return 0
