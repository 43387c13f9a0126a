"""``python -m controller_fmu design-gait``: design a gait and write ``gait.toml`` and ``design.json``.

``ga-walker design-gait`` runs this in a child process (the orchestrator talks to FMUs only).  Exit
status 0 when the gait meets every limit, 1 when the best gait found breaks one (both files are written,
``design.json`` names the limit and how close the design came), 2 for bad input (odd N, a speed or slope
out of range, an unknown ``--set`` name, an output that is not a folder); the reason goes to stderr.
"""
from __future__ import annotations

import argparse
import difflib
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Sequence

__all__ = ["main", "gait_system", "system_toml", "closed_loop_figures", "DEFAULT_SPEEDS"]

EXIT_OK, EXIT_LIMITS, EXIT_BAD_INPUT = 0, 1, 2

#: the speed [m/s] ``--speed`` defaults to (a natural walking pace of the default walker for N links)
DEFAULT_SPEEDS = {2: 0.6, 4: 0.8, 6: 0.8}

#: the start perturbation of a designed walk: this fraction of the gait's stance-pivot rate added (4 % slower; the
#: run then shows the step-to-step map's contraction)
START_PERTURBATION = -0.04

#: the speed control's gain of a designed walk: the step map contracts by about 0.25-0.3 per step (0.8 gives
#: 0.1-0.15, too fast for a run to show it above the sampling's scatter; docs/gait_design.md)
STRIDE_GAIN = 0.6
#: the designed-gait law corrects a post-impact state off the gait (untold ground, a push) along the phase, ending
#: at this fraction of the step (controller parameter correction_phase)
CORRECTION_PHASE = 0.5

#: ``--robust``: the options of the shipped 4-link walker (docs/walking_world.md): swing-leg retraction, a bounded
#: path curvature and a gait set over slopes (each option given explicitly wins)
ROBUST = {"touchdown_speed": 1.0, "path_curvature": 30.0, "momentum_margin": 0.25,
          "slopes": "-0.05,-0.025,0.0125,0.025"}
#: the gait set's members: a downhill gait is designed near the main gait (else the optimizer finds a straight stance
#: knee, and the step that switches to it peaks at 24000 N m, measured); an uphill one is not (near the main gait the
#: uphill gaits break their limits), and from this slope up it keeps at least UPHILL_MARGIN of its momentum: a walker
#: that arrives from the flat gait with less momentum than the gait's still climbs over its foot (at 0.25 it stalls
#: in the first uphill step, measured)
UPHILL_STEEP, UPHILL_MARGIN = -0.04, 0.45

_PLANT_VECTORS = ("m", "l", "lc", "J")
_PLANT_SCALARS = ("g", "m_hip")


def gait_system(design, step_size: float = 1e-3, members=()) -> dict:
    """``{"controller": {...}, "plant": {...}, "perturbation": {...}, "n": n}``: the FMU parameters that walk
    the designed gait (the controller's model: the plant's chain with its hip mass lumped in); ``members``: further
    designs of the same walker for other slopes, the controller's gait set (``gait_set``)."""
    from plant_fmu.mechanics import LinkChain
    from plant_fmu.walking import Biped

    req = design.request
    n = req.n
    pl = req.plant
    chain = Biped.lump_hip_mass(LinkChain(pl["m"], pl["l"], pl["lc"], pl["J"], pl["g"]), pl["m_hip"])
    ctrl = {"law": 3, "T": float(design.figures["step_period"]), "sample_period": float(step_size),
            "ga_joint": design.gait.ga_joint, "blend_rate": 0.0, "stride_gain": STRIDE_GAIN, "lqr_mu": 0.0,
            "correction_phase": CORRECTION_PHASE}
    cp = chain.parameters()
    for name in _PLANT_VECTORS:
        for i, v in enumerate(cp[name], 1):
            ctrl[f"{name}[{i}]"] = float(v)
    ctrl["g"] = float(cp["g"])
    ctrl.update(design.gait.to_parameters())
    members = list(members)
    if members:
        from .runtime import GAIT_SET_MAX
        if len(members) > GAIT_SET_MAX:
            raise ValueError(f"a gait set holds at most {GAIT_SET_MAX} further gaits, got {len(members)}")
        ctrl["gait_slope"] = float(req.slope)
        ctrl["gait_set"] = len(members)
        for m, d in enumerate(members, 1):
            if d.request.n != n or d.request.plant != pl or d.gait.ga_joint != design.gait.ga_joint:
                raise ValueError(f"gait set member {m} is for another walker than the main gait (links, plant or GA "
                                 f"joint differ)")
            ctrl[f"gait_set_slope[{m}]"] = float(d.request.slope)
            ctrl.update(d.gait.to_parameters(member=m))
    plant = {"walking": True, "slope": float(req.slope), "mu": max(0.8, float(req.mu))}
    for name in _PLANT_VECTORS:
        for i, v in enumerate(pl[name], 1):
            plant[f"{name}[{i}]"] = float(v)
    plant["g"] = float(pl["g"])
    plant["m_hip"] = float(pl["m_hip"])
    qd1 = float(design.figures["start_rates"][0])
    return {"n": n, "controller": ctrl, "plant": plant,
            "perturbation": {"qd[1]": START_PERTURBATION * qd1}, "step_size": float(step_size)}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def system_toml(design, step_size: float = 1e-3, members=()) -> str:
    """``gait.toml``: the system configuration that ``ga-walker walk`` walks (format 1); ``members``: the gait set's
    further designs (:func:`gait_system`)."""
    sysd = gait_system(design, step_size, members)
    req = design.request
    f = design.figures
    n = sysd["n"]
    lines = [
        f"# A designed gait of the GA embedding (ga-walker design-gait): n = {n}, {f['speed']:.4g} m/s, slope "
        f"{req.slope:g} rad.",
        f"# Step {f['step_length']:.4g} m in {f['step_period']:.4g} s, cost of transport {f['cost_of_transport']:.4g}, "
        f"peak torque {f['peak_torque']:.4g} N m; design.json has every figure.",
        f"# Walk it: ga-walker walk {'<this file>'} --steps 20",
        "format = 1", "",
        "[simulation]", "start_time = 0.0",
        f"stop_time = {_toml_value(math.ceil(30.0 * f['step_period'] / step_size) * step_size)}   # 10 steps x 3",
        f"step_size = {_toml_value(step_size)}", 'ordering = "gauss-seidel"', "",
        "[components.controller]", 'builtin = "controller"', f"links = {n}", "",
        "[components.controller.parameters]"]
    for k, v in sysd["controller"].items():
        lines.append(f'"{k}" = {_toml_value(v)}' if "[" in k else f"{k} = {_toml_value(v)}")
    lines += ["", "[components.plant]", 'builtin = "plant"', f"links = {n}", "", "[components.plant.parameters]"]
    for k, v in sysd["plant"].items():
        lines.append(f'"{k}" = {_toml_value(v)}' if "[" in k else f"{k} = {_toml_value(v)}")
    lines += ["", "[initialization]", 'reference = "controller"', 'plant = "plant"', "",
              "[initialization.perturbation]   # the walk starts off its gait: 4 % slower than the gait"]
    for k, v in sysd["perturbation"].items():
        lines.append(f'"{k}" = {_toml_value(v)}')
    hip = n // 2
    lines += ["", "[[guards]]", f'variable = "plant.y[{hip}]"', "min = 0.0", 'description = "hip above the ground"', ""]
    return "\n".join(lines)


def closed_loop_figures(design, step_size: float = 1e-3) -> dict:
    """The closed loop's step-to-step map at its fixed point (the library's Gauss-Seidel loop of the two FMUs'
    cores at ``step_size``): ``max_abs_eigenvalue``, the eigenvalues, the fixed point's period and length."""
    import numpy as np

    from plant_fmu.walking import Biped

    from .runtime import default_parameters
    from .walk import find_closed_loop_gait

    sysd = gait_system(design, step_size)
    n = sysd["n"]
    p = default_parameters(n)
    p.update(sysd["controller"])
    pl = sysd["plant"]
    biped = Biped([pl[f"m[{i}]"] for i in range(1, n + 1)], [pl[f"l[{i}]"] for i in range(1, n + 1)],
                  [pl[f"lc[{i}]"] for i in range(1, n + 1)], [pl[f"J[{i}]"] for i in range(1, n + 1)], pl["g"],
                  m_hip=pl["m_hip"], slope=pl["slope"], mu=pl["mu"])
    z0 = np.array(design.figures["start_posture"] + design.figures["start_rates"])
    gl = find_closed_loop_gait(p, n, biped, z0, h=step_size, tol=1e-10, max_iter=12, fd_step=1e-5)
    lam = gl.eigenvalues
    return {"max_abs_eigenvalue": gl.max_abs_eigenvalue,
            "closed_loop_eigenvalues": [[float(v.real), float(v.imag)] for v in lam[:6]],
            "closed_loop_period": gl.period, "closed_loop_step_length": gl.length,
            "closed_loop_peak_torque": gl.peak_torque, "closed_loop_fixed_point_residual": gl.residual,
            "closed_loop_speed": gl.length / gl.period,
            "closed_loop_fixed_point": [float(v) for v in gl.z]}


def _design_members(design, req, slopes, summary, say, cache: bool, out: Path):
    """The gait set's members: a gait for each slope (a downhill one near the main gait, a steep uphill one with a
    wider momentum margin: :data:`UPHILL_MARGIN`), each warm-started from its neighbour towards the main gait (a
    continuation outwards); written to ``out/slope_S.json``.  None (after saying
    why) when one cannot be designed."""
    from dataclasses import replace

    from .gait_design import design_gait

    near = {"q": summary["start_posture"], "qd": summary["start_rates"]}
    members = {}
    for sign in (-1.0, 1.0):
        prev = summary.get("design_vector")
        for s_ in sorted((v for v in slopes if v * sign > 0), key=abs):
            if s_ > 0:
                mreq = replace(req, slope=s_, near=near)
                say(f"gait set: the gait for the slope {s_:+g} rad (downhill), near the main gait ...")
            else:
                margin = max(req.momentum_margin, UPHILL_MARGIN) if s_ <= UPHILL_STEEP else req.momentum_margin
                mreq = replace(req, slope=s_, momentum_margin=margin)
                say(f"gait set: the gait for the slope {s_:+g} rad (uphill, momentum margin {margin:g}) ...")
            d = design_gait(mreq, progress=say, cache=cache, warm_start=[prev] if prev else None)
            sm = d.summary()
            _atomic_write(out / f"slope_{s_:+g}.json", json.dumps(sm, indent=1) + "\n")
            if d.gait is None or d.status != 0:
                _err(f"gait set: no gait for the slope {s_:+g} rad ({d.message}); "
                     f"{out / f'slope_{s_:+g}.json'} says which limit binds")
                return None
            members[s_] = d
            prev = sm.get("design_vector")
    return [members[v] for v in slopes]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m controller_fmu design-gait",
        description="Design a periodic, hybrid-invariant walking gait of the GA embedding for an N-link walker at a "
                    "commanded speed and slope, inside the body's limits, at the least cost of transport "
                    "(docs/gait_design.md). Writes DIR/gait.toml (ga-walker walk walks it) and DIR/design.json. "
                    "Cached by its inputs.")
    p.add_argument("--links", "-n", type=int, default=4, metavar="N", help="links, even (default 4)")
    p.add_argument("--speed", type=float, default=None, metavar="V",
                   help="commanded speed [m/s] (default: 0.6 for N = 2, else 0.8)")
    p.add_argument("--slope", type=float, default=0.0, metavar="RAD", help="ground slope [rad], + downhill (default 0)")
    p.add_argument("--landing", type=float, default=0.0, metavar="M",
                   help="landing window [m]: a heel strike up to this much higher than designed, in the last 30 %% "
                        "of the step, must be valid (robust to an untold uphill or a raised foothold; default 0: "
                        "none; the shipped 4-link gait: 0.025)")
    p.add_argument("--robust", action="store_true",
                   help="the shipped walker's options for walking in the world (the ground untold, pushes, a plant "
                        "that is not the model): --touchdown-speed 1.0 --path-curvature 30 "
                        "--slopes=-0.05,-0.025,0.0125,0.025 "
                        "(an option given explicitly wins); `ga-walker walk` walks it for 4 links")
    p.add_argument("--momentum-margin", type=float, default=None, metavar="F",
                   help="least H^2/2 along the step as a fraction of the post-impact one (default 0.25); more survives "
                        "a harder backward push in early stance (0.65: 3 N s at 10 %% of the step), at a cost")
    p.add_argument("--touchdown-speed", type=float, default=None, metavar="V",
                   help="largest speed [m/s] of the swing foot along the ground in the last 10 %% of the step (swing-"
                        "leg retraction: a heel strike on higher ground stays valid; default: no limit; 1.0 keeps "
                        "strikes up to 3 cm higher valid for the 4-link walker at 0.8 m/s)")
    p.add_argument("--path-curvature", type=float, default=None, metavar="C",
                   help="largest |H''| [rad per rad^2] of the GA joint's path q_ga = H(xi1) (default: no limit; the "
                        "least-work 4-link gait turns at 120 right after the strike): a bounded curvature keeps "
                        "the torques of a step entered off the gait's pace (a push, a gait switch) near the gait's")
    p.add_argument("--near", default=None, metavar="DESIGN.json",
                   help="keep the gait's post-impact joint angles and rates within 0.05 rad and 0.5 rad/s (per joint) "
                        "of this design's "
                        "(one family: a walker can switch between the two at a heel strike; a gait set over slopes)")
    p.add_argument("--slopes", default=None, metavar="S1,S2,...",
                   help="(write --slopes=-0.05,... for a list that starts with a minus) "
                        "also design the gait for these ground slopes [rad] (at most 4, each near this gait: one "
                        "family) and walk them as the controller's gait set: at each heel strike it measures the "
                        "ground's slope from its posture and walks the gait designed nearest to it (not told the "
                        "ground); written to DIR/slope_S.json and into DIR/gait.toml")
    p.add_argument("--with", dest="members", action="append", default=[], metavar="DESIGN.json",
                   help="a design of the same walker for another slope to add to the gait set (repeatable)")
    p.add_argument("--clearance", type=float, default=0.02, metavar="M",
                   help="swing-foot clearance [m] from 20 %% to 80 %% of the step (default 0.02; not for N = 2)")
    p.add_argument("--tau-max", type=float, default=60.0, metavar="NM", help="torque limit [N m] (default 60)")
    p.add_argument("--mu", type=float, default=0.6, metavar="MU", help="friction coefficient (default 0.6)")
    p.add_argument("--set", action="append", default=[], metavar="plant.VAR=VALUE",
                   help="a plant parameter the gait is designed for: plant.m[i], plant.l[i], plant.lc[i], "
                        "plant.J[i], plant.g, plant.m_hip (repeatable)")
    p.add_argument("--step", type=float, default=1e-3, metavar="H",
                   help="communication step [s] of the walk (the controller's sample period; default 1e-3)")
    p.add_argument("--out", "-o", default="gait", metavar="DIR", help="output folder (default ./gait)")
    p.add_argument("--from", dest="start_from", action="append", default=[], metavar="DESIGN.json",
                   help="also start the optimizer from this design (another speed or slope of the same walker: a "
                        "continuation; repeatable)")
    p.add_argument("--no-cache", action="store_true", help="design anew (do not read the cache)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress on stderr")
    return p


def _err(msg: str) -> None:
    print(f"design-gait: error: {msg}", file=sys.stderr)


def _plant_parameters(n: int, sets: Sequence[str]):
    from plant_fmu.mechanics import default_parameters
    plant = dict(default_parameters(n), m_hip=0.0)
    plant = {k: (list(v) if isinstance(v, list) else v) for k, v in plant.items()}
    names = [f"{k}[{i}]" for k in _PLANT_VECTORS for i in range(1, n + 1)] + list(_PLANT_SCALARS)
    for item in sets:
        key, eq, val = item.partition("=")
        key = key.strip()
        if not eq or not key.startswith("plant."):
            raise ValueError(f"--set {item!r}: expected plant.VAR=VALUE (e.g. plant.m_hip=2.0)")
        var = key[len("plant."):]
        if var not in names:
            hint = difflib.get_close_matches(var, names, n=3, cutoff=0.5)
            extra = f" (did you mean {', '.join(repr('plant.' + h) for h in hint)}?)" if hint else ""
            if var in ("slope", "mu"):
                extra = f" (use --{var})"
            raise ValueError(f"--set {item!r}: the plant has no design parameter {var!r}{extra}; it takes "
                             f"m[i], l[i], lc[i], J[i] (i = 1..{n}), g, m_hip")
        try:
            x = float(val)
        except ValueError:
            raise ValueError(f"--set {item!r}: {val!r} is not a number") from None
        if "[" in var:
            name, i = var[:-1].split("[")
            plant[name][int(i) - 1] = x
        else:
            plant[var] = x
    return plant


def _atomic_write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}-")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


class _BadInput(ValueError):
    """A command-line value refused (its message names the option)."""


def main(argv=None) -> int:
    """``design-gait``: design the gait the arguments ask for, write ``design.json`` and ``gait.toml``.

    Returns
    -------
    int
        ``EXIT_OK`` (a gait inside every limit), ``EXIT_LIMITS`` (the best gait breaks a limit, or the closed
        loop does not walk it) or ``EXIT_BAD_INPUT`` (a bad argument, named).
    """
    args = _parser().parse_args(argv)
    if args.robust:
        for k, v in ROBUST.items():
            if getattr(args, k) is None:
                setattr(args, k, v)
    if args.momentum_margin is None:
        args.momentum_margin = 0.25
    from .gait_design import design_gait

    try:
        req, out = _request_from(args)
        warm = _warm_starts(args)
        slopes = _set_slopes(args)
        given = _given_members(args, req, slopes)
    except _BadInput as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT
    say = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    design = design_gait(req, progress=say, cache=not args.no_cache, warm_start=warm)
    _closed_loop(design, args.step, say)
    out.mkdir(parents=True, exist_ok=True)
    summary = design.summary()
    _atomic_write(out / "design.json", json.dumps(summary, indent=1) + "\n")
    members = list(given)
    if slopes and design.gait is not None and design.status == 0:
        designed = _design_members(design, req, slopes, summary, say, not args.no_cache, out)
        if designed is None:
            return EXIT_LIMITS
        members += designed
    if design.gait is not None and design.status != 2:
        try:
            _atomic_write(out / "gait.toml", system_toml(design, args.step, members))
        except ValueError as exc:          # a --with design of another walker
            _err(str(exc))
            return EXIT_BAD_INPUT
    _report(design, out)
    if design.status == 0 and design.figures.get("max_abs_eigenvalue") is None:
        return EXIT_LIMITS
    return EXIT_OK if design.status == 0 else EXIT_LIMITS


def _request_from(args):
    """The :class:`GaitRequest` of the arguments and the output folder (:class:`_BadInput` names a bad one)."""
    from .gait_design import GaitDesignError, GaitRequest
    n = args.links
    if n < 2 or n % 2:
        raise _BadInput(f"--links {n}: a walker has two legs of equal length, so an even number of links >= 2 "
                        f"(2: the compass gait with the hip actuated, 4: the knee walker, 6, ...)")
    speed = DEFAULT_SPEEDS.get(n, 0.8) if args.speed is None else args.speed
    if not (math.isfinite(args.step) and 0 < args.step <= 0.01):
        raise _BadInput(f"--step {args.step!r} s must be in (0, 0.01]")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise _BadInput(f"--out {str(out)!r} is not a folder")
    near = None
    if args.near is not None:
        try:
            dn = json.loads(Path(args.near).read_text())
            near = {"q": dn["start_posture"], "qd": dn["start_rates"]}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise _BadInput(f"--near {args.near!r}: not a design.json with start_posture and start_rates "
                            f"({exc})") from None
    try:
        plant = _plant_parameters(n, args.set)
        req = GaitRequest(n=n, speed=speed, slope=args.slope, clearance=args.clearance, landing=args.landing,
                          momentum_margin=args.momentum_margin, touchdown_speed=args.touchdown_speed,
                          path_curvature=args.path_curvature, near=near, tau_max=args.tau_max, mu=args.mu,
                          plant=plant)
    except (GaitDesignError, ValueError) as exc:
        raise _BadInput(str(exc)) from None
    return req, out


def _warm_starts(args) -> list:
    """The design vectors of the ``--from`` designs."""
    warm = []
    for f in args.start_from:
        try:
            warm.append(json.loads(Path(f).read_text())["design_vector"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise _BadInput(f"--from {f!r}: not a design.json with a design_vector ({exc})") from None
    return warm


def _set_slopes(args) -> list:
    """The ``--slopes`` of the gait set (distinct, in [-0.2, 0.2] rad, not the gait's own)."""
    if args.slopes is None or args.slopes.strip().lower() in ("", "none"):
        return []
    try:
        slopes = [float(v) for v in args.slopes.split(",")]
    except ValueError:
        raise _BadInput(f"--slopes {args.slopes!r}: give slopes in rad separated by commas, e.g. "
                        f"-0.05,-0.025,0.025,0.05") from None
    bad = [v for v in slopes if not (math.isfinite(v) and abs(v) <= 0.2) or v == args.slope]
    if bad or len(set(slopes)) != len(slopes):
        raise _BadInput(f"--slopes {args.slopes!r}: each slope must be a number in [-0.2, 0.2] rad, distinct, and "
                        f"not the gait's own --slope {args.slope:g}")
    return slopes


def _given_members(args, req, slopes: list) -> list:
    """The ``--with`` designs: of this walker, of slopes not yet in the set, at most GAIT_SET_MAX in all."""
    from .gait_design import GaitDesign
    from .runtime import GAIT_SET_MAX
    given = []
    for f in args.members:
        try:
            given.append(GaitDesign.from_summary(json.loads(Path(f).read_text())))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise _BadInput(f"--with {f!r}: not a design.json of a gait ({type(exc).__name__}: {exc})") from None
    for f, d in zip(args.members, given):
        if d.request.n != req.n or d.request.plant != req.plant:
            raise _BadInput(f"--with {f!r}: a design of another walker ({d.request.n} links, plant "
                            f"{d.request.plant}) than this one ({req.n} links, plant {req.plant})")
        if d.request.slope == req.slope or d.request.slope in slopes:
            raise _BadInput(f"--with {f!r}: its slope {d.request.slope:g} rad is already in the set")
    if len(slopes) + len(given) > GAIT_SET_MAX:
        raise _BadInput(f"--slopes and --with: a gait set holds at most {GAIT_SET_MAX} further gaits, got "
                        f"{len(slopes) + len(given)}")
    return given


def _closed_loop(design, step: float, say) -> None:
    """The closed loop's step-to-step map at the gait's fixed point (library loop at ``step``) into the design's
    figures, and the design stored again (once per design: skipped where the figures have it)."""
    from .gait_design import store_design
    if design.gait is None or design.figures.get("max_abs_eigenvalue") is not None or design.status == 2:
        return
    say(f"gait design: the closed loop's step-to-step map at its fixed point (library loop, h = {step:g} s) ...")
    try:
        design.figures.update(closed_loop_figures(design, step))
        design.figures["closed_loop_step_size"] = step
    except (RuntimeError, ArithmeticError, ValueError) as exc:
        design.figures["max_abs_eigenvalue"] = None
        design.figures["closed_loop_error"] = str(exc)
        say(f"gait design: the closed loop does not walk the gait: {exc}")
    store_design(design)


def _report(design, out: Path) -> None:
    """The design's message, its figures and the files written, on stdout."""
    f = design.figures
    print(design.message)
    if f:
        lam = f.get("max_abs_eigenvalue")
        print(f"  speed {f['speed']:.4g} m/s, step {f['step_length']:.4g} m in {f['step_period']:.4g} s, cost of "
              f"transport {f['cost_of_transport']:.4g}, peak torque {f['peak_torque']:.4g} N m, friction ratio <= "
              f"{f['max_friction_ratio']:.3g}")
        print(f"  step map: max |lambda| = {'n/a' if lam is None else format(lam, '.3g')} (the zero dynamics' "
              f"delta^2 = {f['zero_dynamics_eigenvalue']:.3g}), hybrid invariance error "
              f"{f['hybrid_invariance_error']['angle']:.2g} rad, {f['hybrid_invariance_error']['rate']:.2g} rad/s")
    print(f"wrote: {out / 'design.json'}"
          + (f", {out / 'gait.toml'}" if design.gait is not None and design.status != 2 else ""))
