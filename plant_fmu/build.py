"""Build the n-link plant FMU (``python -m plant_fmu build --links N --output FILE.fmu``).

:func:`build_plant_fmu` is the programmatic entry point used by the orchestrator and tests.
The interface (documented variable by variable in README_fmi.md) is given by
:func:`plant_variable_meta`; the model description is completed by :mod:`plant_fmu.fmubuild`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .contact import CONTACT_WARN, check_contact_mode
from .fmubuild import FmuBuildError, build_fmu
from .integrate import DEFAULT_MAX_SUBSTEP, DEFAULT_TOL
from .mechanics import ParameterError, ShapeError, default_parameters
from .simulate import PlantModel, default_start
from .terrain import MAX_SPREAD, check_terrain, parse_heights

__all__ = ["build_plant_fmu", "plant_start_values", "plant_variable_meta", "SLAVE_SOURCE",
           "FmuBuildError"]

#: the pythonfmu slave module bundled into the FMU
SLAVE_SOURCE = Path(__file__).with_name("fmu_slave.py")

_OVERRIDABLE = ("m", "l", "lc", "J", "g", "q_start", "qd_start", "max_substep", "tol", "walking", "slope",
                "m_hip", "mu", "contact_check", "terrain_spread", "terrain_seed", "terrain_heights")


def plant_start_values(n: int, **overrides) -> dict:
    """Start values of the plant FMU's parameters for n links.

    Defaults: :func:`plant_fmu.mechanics.default_parameters` (m, l, lc, J, g),
    :func:`plant_fmu.simulate.default_start` (q_start, qd_start) and
    the integrator defaults ``max_substep = plant_fmu.integrate.DEFAULT_MAX_SUBSTEP`` (1e-3 s) and
    ``tol = DEFAULT_TOL`` (1e-10).  ``overrides`` replace any of ``m, l, lc, J, q_start,
    qd_start`` (sequences of n floats), ``g``, ``max_substep``, ``tol``, ``slope``, ``m_hip``, ``mu``,
    ``terrain_spread`` (floats), ``walking`` (bool), ``contact_check``, ``terrain_seed`` (ints),
    ``terrain_heights`` (a string of numbers or a sequence of floats; stored as the string).  The result is
    validated (the error names the parameter, e.g. ``m[2]``).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ParameterError(f"number of links must be an integer >= 2, got {n!r}")
    n = int(n)
    unknown = sorted(set(overrides) - set(_OVERRIDABLE))
    if unknown:
        raise ParameterError(f"unknown plant parameters {unknown}; known: {list(_OVERRIDABLE)}")
    start = default_parameters(n)
    q0, qd0 = default_start(n)
    start.update(q_start=q0.tolist(), qd_start=qd0.tolist(), max_substep=DEFAULT_MAX_SUBSTEP,
                 tol=DEFAULT_TOL, walking=False, slope=0.0, m_hip=0.0, mu=0.8, contact_check=CONTACT_WARN,
                 terrain_spread=0.0, terrain_seed=0, terrain_heights="")
    for key, value in overrides.items():
        if key == "walking":
            start[key] = bool(value)
        elif key == "contact_check":
            start[key] = check_contact_mode(value)
        elif key == "terrain_seed":
            start[key] = check_terrain(seed=value)[1]
        elif key == "terrain_heights":
            start[key] = value if isinstance(value, str) else " ".join(repr(v) for v in parse_heights(value))
        elif key in ("g", "max_substep", "tol", "slope", "m_hip", "mu", "terrain_spread"):
            start[key] = float(value)
        else:
            arr = np.array(value, dtype=float).reshape(-1)
            if arr.size != n:
                raise ShapeError(f"{key} must have {n} entries (one per link), got {arr.size}")
            start[key] = arr.tolist()
    PlantModel.from_parameters(start["m"], start["l"], start["lc"], start["J"], start["g"],
                               start["q_start"], start["qd_start"], start["max_substep"], start["tol"],
                               walking=start["walking"], slope=start["slope"], m_hip=start["m_hip"],
                               mu=start["mu"], contact_check=start["contact_check"],
                               terrain_spread=start["terrain_spread"], terrain_seed=start["terrain_seed"],
                               terrain_heights=start["terrain_heights"])
    return start


def plant_variable_meta(n: int) -> dict:
    """``{name: (unit, description)}`` of every plant FMU variable for n links."""
    meta = {}
    for i in range(2, n + 1):
        meta[f"tau[{i}]"] = ("N.m", f"torque at joint {i} (on link {i} from link {i - 1}, "
                                    f"CCW positive), held over the communication step")
    hip = n // 2 + 1
    meta["F_ext_x"] = ("N", f"horizontal force on the hip (chain joint {hip}; world frame, x right), e.g. a push, "
                            f"held over the communication step like the torques")
    meta["F_ext_y"] = ("N", f"vertical force on the hip (chain joint {hip}; world frame, y up), held over the "
                            f"communication step")
    for i in range(1, n + 1):
        what = ("absolute angle of link 1 from the upward vertical (unactuated pivot), CCW"
                if i == 1 else f"angle of link {i} relative to link {i - 1}, CCW")
        meta[f"q[{i}]"] = ("rad", what)
        meta[f"qd[{i}]"] = ("rad/s", f"time derivative of q[{i}]")
        meta[f"x[{i}]"] = ("m", f"horizontal position of the distal end of link {i} (x right)")
        meta[f"y[{i}]"] = ("m", f"vertical position of the distal end of link {i} (y up)")
    meta["energy"] = ("J", "total mechanical energy (kinetic + potential, V = 0 at the pivot "
                           "height; walking: at y = 0 of the world frame)")
    meta["t_impact"] = ("s", "walking: time of the last heel strike (the start time before the first)")
    meta["stance_x"] = ("m", "walking: x of the stance foot in the world frame (0 when pinned)")
    meta["stance_y"] = ("m", "walking: y of the stance foot in the world frame (0 when pinned)")
    meta["impact_loss"] = ("J", "walking: kinetic energy lost at the last heel strike")
    meta["impact_friction_ratio"] = ("1", "walking: |tangential / normal| impulse of the last heel strike")
    meta["grf_x"] = ("N", "horizontal force of the ground on the stance foot (world frame, x right), mean over "
                          "the last communication step (momentum change / h - F_ext_x; heel-strike impulses "
                          "excluded)")
    meta["grf_y"] = ("N", "vertical force of the ground on the stance foot (world frame, y up), mean over the "
                          "last communication step (momentum change / h + M g - F_ext_y; heel-strike impulses "
                          "excluded)")
    meta["friction_ratio"] = ("1", "|tangential| / normal part of (grf_x, grf_y) (level ground when pinned: "
                                   "|grf_x| / grf_y; walking: along / normal to the slope); the friction "
                                   "coefficient the motion needs; negative: the ground would have to pull")
    for i in range(1, n + 1):
        meta[f"q_plus[{i}]"] = ("rad", f"walking: q[{i}] just after the last heel strike (the exact post-impact "
                                       f"state, relabeled; the start value before the first heel strike)")
    for i in range(1, n + 1):
        meta[f"qd_plus[{i}]"] = ("rad/s", f"walking: qd[{i}] just after the last heel strike (exact, relabeled; "
                                          f"the start value before the first heel strike)")
    meta["ground_height"] = ("m", "walking: height z_k of the stance foot's foothold k above the slope line through "
                                  "the start foot (vertical; 0 at the start and when pinned)")
    meta["ground_height_next"] = ("m", "walking: height z_(k+1) of the next foothold, the ground ahead of the stance "
                                       "foot (0 when pinned)")
    for i in range(1, n + 1):
        meta[f"m[{i}]"] = ("kg", f"mass of link {i} (> 0)")
        meta[f"l[{i}]"] = ("m", f"length of link {i} (> 0)")
        meta[f"lc[{i}]"] = ("m", f"distance of the centre of mass of link {i} from its proximal "
                                 f"joint (>= 0)")
        meta[f"J[{i}]"] = ("kg.m2", f"inertia of link {i} about its centre of mass (>= 0)")
    meta["g"] = ("m/s2", "gravitational acceleration (>= 0), acting along -y")
    for i in range(1, n + 1):
        meta[f"q_start[{i}]"] = ("rad", f"initial value of q[{i}]")
        meta[f"qd_start[{i}]"] = ("rad/s", f"initial value of qd[{i}]")
    meta["max_substep"] = ("s", "largest internal substep of the adaptive Dormand-Prince 5(4) "
                                "integration of one communication step (> 0)")
    meta["tol"] = ("1", "relative and absolute local error tolerance of every internal substep "
                        "(> 0)")
    meta["walking"] = (None, "walking mode: ground contact, heel strikes and the leg swap (n even, symmetric "
                             "legs); false: the chain pinned at the origin")
    meta["slope"] = ("rad", "walking: ground slope, positive = downhill in +x (in (-pi/4, pi/4))")
    meta["m_hip"] = ("kg", "point mass at the hip, chain joint n/2 + 1 (>= 0; n even)")
    meta["mu"] = ("1", "friction coefficient of the feet (> 0): the stance foot's contact check (see "
                       "contact_check) and, walking, the heel strike's (a heel strike needing more is refused)")
    meta["contact_check"] = (None, "stance foot contact check of every step's mean ground force: 0 = off, "
                                   "1 = warn (one warning per stance, default), 2 = error (the step fails); "
                                   "violated when grf normal <= 0 (lift-off) or friction_ratio > mu (slip)")
    meta["terrain_spread"] = ("m", f"walking: footholds after terrain_heights are at random heights uniform in "
                                   f"[-terrain_spread, +terrain_spread] (in [0, {MAX_SPREAD}]; 0: the flat slope)")
    meta["terrain_seed"] = (None, "walking: seed of the footholds' random heights (SplitMix64; the same seed gives "
                                  "the same ground)")
    meta["terrain_heights"] = (None, "walking: heights z_1, z_2, ... [m] of the footholds the heel strikes land on, "
                                     "above the slope line through the start foot, numbers separated by commas or "
                                     "whitespace (empty: none; after the list, terrain_spread's random heights)")
    meta["steps"] = (None, "walking: heel strikes so far (each swaps the legs)")
    meta["scuffs"] = (None, "walking: times the swing foot went below the ground without a heel strike")
    return meta


def _initial_dependencies(n: int) -> dict:
    deps = {}
    for i in range(1, n + 1):
        deps[f"q[{i}]"] = [f"q_start[{i}]"]
        deps[f"qd[{i}]"] = [f"qd_start[{i}]"]
        geo = [f"q_start[{k}]" for k in range(1, i + 1)] + [f"l[{k}]" for k in range(1, i + 1)]
        deps[f"x[{i}]"] = geo
        deps[f"y[{i}]"] = geo
    deps["energy"] = ([f"{p}[{k}]" for p in ("m", "lc", "J", "q_start", "qd_start")
                       for k in range(1, n + 1)]
                      + [f"l[{k}]" for k in range(1, n)] + ["g", "m_hip"])
    for name in _WALK_OUTPUTS:
        deps[name] = []           # walking: 0 (t_impact: the start time) until the first heel strike
    # at the start: the instantaneous ground force of the initial state with zero torques
    grf = ([f"{p}[{k}]" for p in ("m", "l", "lc", "J", "q_start", "qd_start") for k in range(1, n + 1)]
           + ["g", "m_hip"])
    deps["grf_x"] = list(grf)
    deps["grf_y"] = list(grf)
    deps["friction_ratio"] = grf + ["walking", "slope"]
    for i in range(1, n + 1):
        deps[f"q_plus[{i}]"] = [f"q_start[{i}]", "walking"]
        deps[f"qd_plus[{i}]"] = [f"qd_start[{i}]", "walking"]
    deps["ground_height"] = []                 # foothold 0 is at height 0
    deps["ground_height_next"] = ["walking", "terrain_spread", "terrain_seed", "terrain_heights"]
    return deps


#: outputs of walking mode (0 when the chain is pinned)
_WALK_OUTPUTS = ("t_impact", "stance_x", "stance_y", "impact_loss", "impact_friction_ratio", "steps", "scuffs")
#: the stance foot's ground reaction force (both modes; no direct feed-through: step means)
_CONTACT_OUTPUTS = ("grf_x", "grf_y", "friction_ratio")
#: the terrain under the walker (walking; 0 when pinned)
_GROUND_OUTPUTS = ("ground_height", "ground_height_next")


def build_plant_fmu(n: int, output, **param_overrides) -> Path:
    """Build the n-link plant FMU and return its path.

    Parameters
    ----------
    n : int
        Number of links (>= 2).
    output : str or Path
        Destination ``.fmu`` file (parent directories are created).
    **param_overrides
        New start values of parameters: ``m, l, lc, J, q_start, qd_start`` (n floats each),
        ``g``, ``max_substep``, ``tol``, ``walking``, ``slope``, ``m_hip``, ``mu``, ``contact_check``
        (0 off, 1 warn, 2 error), ``terrain_spread``, ``terrain_seed``, ``terrain_heights``.  See
        :func:`plant_start_values`.

    Returns
    -------
    Path

    Raises
    ------
    ParameterError, ShapeError
        Invalid n or parameter (named).
    FmuBuildError
        The FMU cannot be written or fails validation.

    Examples
    --------
    >>> build_plant_fmu(4, "build/plant4.fmu", q_start=[0.3, -0.1, 2.64, 0.1])  # doctest: +SKIP
    """
    start = plant_start_values(n, **param_overrides)
    n = int(n)
    meta = plant_variable_meta(n)
    outputs = [k for k in meta if k.split("[")[0] in ("q", "qd", "x", "y", "energy", "q_plus", "qd_plus")
               or k in _WALK_OUTPUTS or k in _CONTACT_OUTPUTS or k in _GROUND_OUTPUTS]
    return build_fmu(
        SLAVE_SOURCE, "PlantSlave", output,
        bundled_packages=("plant_fmu",),
        config={"kind": "plant", "n": n, "start": start},
        meta=meta,
        output_dependencies={o: [] for o in outputs},
        initial_unknown_dependencies=_initial_dependencies(n),
        model_name=f"ga_walker_plant_{n}link",
        description=(f"Planar {n}-link chain pinned at its stance foot, torques tau[2..{n}] at "
                     f"joints 2..{n} and a push F_ext at the hip (joint {n // 2 + 1}) held over each step, "
                     f"adaptive Dormand-Prince 5(4); walking mode (n even): heel strikes and the leg swap on a "
                     f"slope with uneven footholds (ga-walker)"),
        default_experiment={"startTime": 0.0, "stopTime": 1.0, "stepSize": 1e-3},
        extra_units={"N": {"kg": 1, "m": 1, "s": -2}},
    )
