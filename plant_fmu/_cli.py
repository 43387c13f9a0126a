"""The ``python -m <package> build --links N --output FILE.fmu`` command shared by both FMUs, and the
plant's ``python -m plant_fmu gait ...`` (periodic gaits of a passive biped, see docs/walking_gait.md).

``build``: exit status 0 on success (the FMU path is printed), 2 for bad arguments (argparse), 1 when
the FMU cannot be built (N < 2, an output that is not a .fmu, an invalid parameter, an infeasible
design, an unwritable output); the reason goes to stderr.

``gait``: exit status 0 when Newton's method converged (the gait may be stable or unstable: the table
says which), 1 when it did not converge or the step map failed (the walker fell, an invalid impact,
no heel strike) or the JSON file could not be written, 2 for bad arguments (argparse, invalid biped
parameters, a guess of the wrong length, a ``--json`` folder that does not exist); the reason goes
to stderr.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Callable, Optional, Sequence


def build_command(argv: Sequence[str] | None, *, prog: str, what: str, links_help: str,
                  load: Callable[[], tuple], gait: Optional[bool] = None,
                  load_native: Optional[Callable[[], tuple]] = None) -> int:
    """Parse ``argv`` and build one FMU (``build``), or find a periodic gait (``gait``).

    Parameters
    ----------
    prog, what, links_help : str
        Program name, what is built (for the help texts) and the help of ``--links``.
    load : callable
        Returns ``(build, errors)``: ``build(n, output) -> Path`` and the exception types that
        mean "cannot be built" (imported lazily, so ``--help`` stays fast).
    gait : bool or None
        Offer the ``gait`` command (:func:`gait_command`). None (default): only for the plant
        package, i.e. when ``load`` is defined in ``plant_fmu`` (``plant_fmu/__main__.py``).
    load_native : callable, optional
        Like ``load``, for ``build --native`` (offered only when given: the plant's C build).
    """
    if gait is None:
        # the package of ``load`` (run with -m, its module is "__main__" but __package__ is set)
        pkg = getattr(load, "__globals__", {}).get("__package__") or getattr(load, "__module__", "")
        gait = (pkg or "").split(".")[0] == "plant_fmu"
    p = argparse.ArgumentParser(prog=prog, description=f"Build {what} (FMI 2.0 CS)." + (
        " Find periodic gaits of a passive biped (gait)." if gait else ""))
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    b = sub.add_parser("build", help=f"build {what}", description=f"Build {what} (see README_fmi.md).")
    b.add_argument("--links", "-n", type=int, required=True, metavar="N", help=links_help)
    b.add_argument("--output", "-o", required=True, metavar="FILE.fmu",
                   help="destination FMU file (must end in .fmu)")
    if load_native is not None:
        b.add_argument("--native", action="store_true",
                       help="build the native C FMU (compiled now with the machine's C compiler: $CC, gcc or cc; "
                            "no Python at run time) instead of the pythonfmu one")
    if gait:
        _add_gait_parser(sub, prog)
    args = p.parse_args(argv)
    if args.command == "gait":
        return _run_gait(args)
    if args.links < 2:
        print(f"error: --links must be >= 2 (a chain needs a pivot and an actuated joint), "
              f"got {args.links}", file=sys.stderr)
        return 1
    if not args.output.endswith(".fmu"):
        print(f"error: --output must name a .fmu file, got {args.output!r}", file=sys.stderr)
        return 1
    build, errors = (load_native if getattr(args, "native", False) else load)()
    try:
        path = build(args.links, args.output)
    except errors as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(path)
    return 0


# ------------------------------------------------------------------------------------ gait

#: named parameter sets of ``gait --preset``: the biped, and a post-impact guess near its gait
PRESETS = {
    # the passive compass gait of Goswami, Thuilot, Espiau (1996), as in Drake's compass gait example
    "compass": dict(m=[5.0, 5.0], l=[1.0, 1.0], lc=[0.5, 0.5], J=[0.0, 0.0], g=9.81, m_hip=10.0,
                    slope=0.0525, mu=0.8, guess=[0.2185, 2.5996, -1.094, 0.7116]),
}
_LINK_PARAMS = ("m", "l", "lc", "J")
_SCALARS = (("g", "g"), ("m_hip", "m-hip"), ("slope", "slope"), ("mu", "mu"))


def _float_list(text: str) -> list:
    """``"1,2.5,3"`` -> ``[1.0, 2.5, 3.0]`` (argparse type: a ValueError is a usage error, exit 2)."""
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or any(t == "" for t in items):
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
    try:
        return [float(t) for t in items]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _add_gait_parser(sub, prog: str) -> None:
    c = PRESETS["compass"]
    g = sub.add_parser(
        "gait", help="find a periodic gait of a passive biped and its stability",
        description="Find a periodic gait of a passive symmetric biped on a slope: Newton's method on the "
                    "step-to-step map at the section just after a heel strike (plant_fmu.gait."
                    "find_periodic_gait), then the eigenvalues of its linearization (|lambda| < 1: stable). "
                    "The preset 'compass' (default) is the passive compass gait of Goswami, Thuilot, Espiau "
                    "(1996); every option below overrides it. For another number of links n (even: two "
                    "symmetric legs) give --m, --l, --lc, --J and --guess. See docs/walking_gait.md.",
        epilog="Exit codes: 0 converged (stable or unstable, the table says which), 1 Newton did not converge "
               "or the step map failed (the walker fell, an invalid impact, no heel strike) or the JSON file "
               "could not be written, 2 bad arguments or invalid biped parameters.")
    g.add_argument("--preset", choices=sorted(PRESETS), default="compass",
                   help="starting parameter set and guess (default: compass)")
    for name, unit, what in (("m", "kg", "link masses"), ("l", "m", "link lengths"),
                             ("lc", "m", "centre-of-mass distances from each link's proximal joint"),
                             ("J", "kg m^2", "link inertias about their centres of mass")):
        g.add_argument(f"--{name}", type=_float_list, metavar=f"{name.upper()}1,{name.upper()}2,...",
                       help=f"{what} [{unit}], stance foot to swing foot (compass: "
                            f"{','.join(f'{v:g}' for v in c[name])})")
    g.add_argument("--g", type=float, metavar="G", help=f"gravitational acceleration [m/s^2] (compass: {c['g']:g})")
    g.add_argument("--m-hip", type=float, metavar="KG", help=f"point mass at the hip [kg] (compass: {c['m_hip']:g})")
    g.add_argument("--slope", type=float, metavar="RAD",
                   help=f"ground slope [rad], positive = downhill (compass: {c['slope']:g})")
    g.add_argument("--mu", type=float, metavar="MU",
                   help=f"friction coefficient for the impact's validity check (compass: {c['mu']:g})")
    g.add_argument("--guess", type=_float_list, metavar="q1,..,qn,qd1,..,qdn",
                   help="post-impact state to start Newton from: n joint angles [rad] then n joint rates "
                        "[rad/s] (compass: " + ",".join(f"{v:g}" for v in c["guess"]) + ")")
    g.add_argument("--tol", type=float, default=1e-10,
                   help="converged when max |P(z) - z| <= TOL (default 1e-10)")
    g.add_argument("--max-iter", type=int, default=30, metavar="N",
                   help="at most N Newton iterations (default 30)")
    g.add_argument("--json", metavar="FILE",
                   help="also write the result (GaitResult.as_dict()) and the biped's parameters to FILE "
                        "(written atomically; also when Newton did not converge, with converged = false)")


def _gait_inputs(args) -> tuple:
    """``(params, q, qd)`` from the preset and the overrides; ``ValueError`` names what is wrong."""
    preset = PRESETS[args.preset]
    params = {k: list(preset[k]) for k in _LINK_PARAMS}
    given = {k for k in _LINK_PARAMS if getattr(args, k) is not None}
    for k in given:
        params[k] = getattr(args, k)
    for key, _ in _SCALARS:
        v = getattr(args, key)
        params[key] = preset[key] if v is None else v
    sizes = {k: len(params[k]) for k in _LINK_PARAMS}
    if len(set(sizes.values())) != 1:
        detail = ", ".join(f"--{k} has {n}" + ("" if k in given else f" (the {args.preset} preset)")
                           for k, n in sizes.items())
        raise ValueError(f"--m, --l, --lc and --J need one entry per link, got: {detail}; for a biped "
                         f"with another number of links than the {args.preset} preset "
                         f"({len(preset['m'])}) give all four and --guess")
    n = sizes["m"]
    guess = args.guess
    if guess is None:
        if n != len(preset["m"]):
            raise ValueError(f"--guess is required for n = {n} links (the {args.preset} preset's guess is "
                             f"for {len(preset['m'])} links): give q1,..,q{n},qd1,..,qd{n}")
        guess = preset["guess"]
    if len(guess) != 2 * n:
        raise ValueError(f"--guess needs 2 n = {2 * n} numbers (q1,..,q{n},qd1,..,qd{n}) for n = {n} "
                         f"links, got {len(guess)}")
    if not all(math.isfinite(v) for v in guess):
        raise ValueError(f"--guess must be finite numbers, got {','.join(f'{v:g}' for v in guess)}")
    return params, list(guess[:n]), list(guess[n:])


def _finite_or_none(obj):
    """JSON has no NaN/inf: replace them by null (recursively)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_none(v) for v in obj]
    return obj


def _write_json_atomic(path: Path, data: dict) -> None:
    """Write ``data`` to a temporary file in ``path``'s folder, then ``os.replace`` it onto ``path``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)            # mkstemp makes 0600; a plain file respects the umask
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(_finite_or_none(data), f, indent=2, allow_nan=False)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _fmt_list(values, fmt: str = "{:.10g}") -> str:
    return "  ".join(fmt.format(float(v)) for v in values)


def format_gait(result, biped) -> str:
    """The human-readable table of a :class:`plant_fmu.gait.GaitResult` (what ``gait`` prints)."""
    p = biped.parameters()
    rows = []
    head = (f"periodic gait of a {biped.n}-link biped: m = {_fmt_list(p['m'], '{:g}')} kg, "
            f"l = {_fmt_list(p['l'], '{:g}')} m, "
            f"lc = {_fmt_list(p['lc'], '{:g}')} m, J = {_fmt_list(p['J'], '{:g}')} kg m^2, g = {p['g']:g} m/s^2, "
            f"m_hip = {p['m_hip']:g} kg, slope = {p['slope']:g} rad, mu = {p['mu']:g}")

    def row(label, value):
        rows.append(f"  {label:<28} {value}")

    row("converged", ("yes" if result.converged else "NO") + f" ({result.message})")
    row("q+   post-impact [rad]", _fmt_list(result.q))
    row("qd+  post-impact [rad/s]", _fmt_list(result.qd))
    row("residual max|P(z) - z|", f"{result.residual:.3g}")
    row("Newton iterations", f"{result.iterations}")
    row("step period [s]", f"{result.period:.6g}")
    row("step length [m]", f"{result.step_length:.6g}")
    row("speed [m/s]", f"{result.speed:.6g}")
    row("energy lost per impact [J]", f"{result.energy_loss:.6g}")
    ev = list(result.eigenvalues)
    if ev:
        rows.append(f"  {'eigenvalues of dP/dz':<28} {'lambda':>26}   |lambda|")
        for v in ev:
            v = complex(v)
            text = f"{v.real:.6g}" + (f" {'+-'[v.imag < 0]} {abs(v.imag):.6g}i" if v.imag != 0 else "")
            rows.append(f"  {'':<28} {text:>26}   {abs(v):.6g}")
        big = max(abs(complex(v)) for v in ev)
        verdict = (f"stable (all |lambda| < 1, largest {big:.3g})" if result.stable
                   else f"unstable (largest |lambda| = {big:.3g} >= 1)")
    else:
        rows.append(f"  {'eigenvalues of dP/dz':<28} none (no fixed point)")
        verdict = "unknown (no fixed point)"
    if not result.converged:
        verdict = "not a periodic gait: Newton did not converge" + (
            "" if not ev else f" (at the last iterate: {verdict})")
    row("stability", verdict)
    return head + "\n" + "\n".join(rows)


def _run_gait(args) -> int:
    """The ``gait`` command (after argparse): returns the exit status."""
    from .mechanics import ParameterError, ShapeError

    def bad(msg: str) -> int:
        print(f"error: {msg}", file=sys.stderr)
        return 2

    if not (math.isfinite(args.tol) and args.tol > 0):
        return bad(f"--tol must be a finite number > 0, got {args.tol}")
    if args.max_iter < 1:
        return bad(f"--max-iter must be >= 1, got {args.max_iter}")
    json_path = None
    if args.json is not None:
        json_path = Path(args.json)
        if json_path.is_dir():
            return bad(f"--json {args.json!r} is a folder; give a file name")
        if not json_path.parent.is_dir():
            return bad(f"--json {args.json!r}: the folder {str(json_path.parent)!r} does not exist")
    try:
        params, q, qd = _gait_inputs(args)
    except ValueError as exc:
        return bad(str(exc))
    from .gait import find_periodic_gait
    from .walking import Biped
    try:
        biped = Biped(params["m"], params["l"], params["lc"], params["J"], params["g"],
                      m_hip=params["m_hip"], slope=params["slope"], mu=params["mu"])
    except (ParameterError, ShapeError) as exc:
        return bad(str(exc))
    try:
        result = find_periodic_gait(biped, q, qd, tol=args.tol, max_iter=args.max_iter)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:   # the library catches failures of the Newton loop, not of the final evaluations
        print(f"error: the step map failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    _print_out(format_gait(result, biped))
    status = 0
    if not result.converged:
        print(f"error: no periodic gait found from the guess: {result.message}", file=sys.stderr)
        status = 1
    if json_path is not None:
        data = result.as_dict()
        data["parameters"] = biped.parameters()
        data["n"] = biped.n
        data["guess"] = {"q": q, "qd": qd}
        data["tol"] = args.tol
        data["preset"] = args.preset
        try:
            _write_json_atomic(json_path, data)
        except OSError as exc:
            print(f"error: cannot write {str(json_path)!r}: {exc}", file=sys.stderr)
            return 1
        _print_out(f"wrote {json_path}")
    return status


def _print_out(text: str) -> None:
    """Print to stdout; a closed pipe (``... | head``) silences the rest instead of a traceback."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
