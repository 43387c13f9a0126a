"""Library-side core of the controller FMU (the pythonfmu wrapper makes one call per get/step).

The controller FMU (:mod:`controller_fmu.fmu_slave`, built by :mod:`controller_fmu.build`) keeps
its parameters as a flat dict keyed by the FMU variable names (``"m[2]"``, ``"ga_joint"``,
``"k0[4]"``, ...).  This module turns that dict into a :class:`~controller_fmu.GAController`
(:func:`design_controller`, once, at ``fmi2ExitInitializationMode``) and holds what changes
between communication points in :class:`ControllerCore`: the time, the inputs ``q``, ``qd``
and a cache of the outputs.

Timing (FMI 2.0 direct feed-through)
------------------------------------
The controller's own time is ``t = time - t0`` (``t0`` the experiment's start time: the step
starts when the simulation starts).  Outputs are evaluated lazily: the first get after an
input or the time changed evaluates :meth:`GAController.evaluate` at the current time for the
current inputs; later gets return the cached values.  :meth:`ControllerCore.advance` (doStep)
only moves the time to ``t_k + h``.  ``q_ref``, ``qd_ref`` depend on the time only
(:meth:`ControllerCore.reference`), so they can be read with no valid inputs.

State
-----
:meth:`ControllerCore.get_state` is a JSON-able snapshot (parameters, ``t0``, time, inputs);
:meth:`ControllerCore.from_state` rebuilds it.  The designed controller is immutable after
construction, so it is shared through a :class:`DesignCache` keyed by the parameters (a
fresh process redesigns it: the design is deterministic, so the rebuilt controller is the same
bit for bit).
"""
from __future__ import annotations

import json
import math
from collections import OrderedDict
from typing import Mapping, Optional

import numpy as np

from plant_fmu.mechanics import LinkChain, ParameterError

from .constraints import Poly63
from .controller import ControllerOutput, GAController, InputError
from .gait import GAIT_DEGREE, Gait
from .gait_law import GaitLaw
from .gait_set import GaitSet
from .gait_library import default_gait_parameters
from .phase import PhaseLaw
from .reference import DesignError, StepSpec
from .sampled import ContactBound, LQRWeights, SampledLQR
from .scenarios import SCENARIO_LINKS, generic_scenario, scenario

__all__ = ["ControllerCore", "ControllerStepError", "DesignCache", "DesignError",
           "InputError", "LAWS", "LAW_GAIT", "LAW_LQR", "LAW_PHASE", "LAW_THEOREM3", "GAIT_COEFFS", "ParameterError",
           "T_SNAP",
           "contact_bound", "default_parameters", "design_controller", "lqr_weights", "parameter_kinds",
           "validate_parameters"]

_LINK_VECTORS = ("m", "l", "lc", "J")
_STEP = ("T", "q1_start", "q1_end", "qga_start", "qga_end")
_GAINS = ("theta", "kp", "kd", "hold_kp", "hold_kd")
#: per-joint constraint parameters: Poly63's k0, b and its end slopes s0, sT
_CONSTRAINT = ("k0", "b", "slope_start", "slope_end")
_CONSTRAINT_ATTR = dict(zip(_CONSTRAINT, ("k0", "b", "s0", "sT")))


#: times within this distance [s] of the step duration T are taken as T (see local_time)
T_SNAP = 1e-9


class ControllerStepError(ArithmeticError):
    """The controller cannot produce finite outputs (or advance) for the current inputs/time."""


def parameter_kinds(n: int) -> "OrderedDict[str, str]":
    """``{FMU parameter name: "Real" | "Integer" | "Boolean"}`` in registration order.

    ``m[i], l[i], lc[i], J[i]`` (i = 1..n), ``g``, ``ga_joint``, ``T``, ``q1_start``,
    ``q1_end``, ``qga_start``, ``qga_end``, ``k0[j], b[j], slope_start[j], slope_end[j]``
    (j = 2..n), ``pole[1..4]``,
    ``theta``, ``theta_from_proof``, ``kp``, ``kd``, ``hold_kp``, ``hold_kd``, ``law``,
    ``sample_period``, ``input_delay``, ``lqr_angle[i]``, ``lqr_rate[i]`` (i = 1..n), ``lqr_w``,
    ``lqr_terminal``, ``tau_max[j]`` (j = 2..n), ``lqr_mu``, ``lqr_normal_min``, ``xi3_shape[k]`` (k = 1..10),
    ``phase_pole``, ``blend_rate``, ``stride_gain``.
    """
    kinds = OrderedDict()
    for name in _LINK_VECTORS:
        for i in range(1, n + 1):
            kinds[f"{name}[{i}]"] = "Real"
    kinds["g"] = "Real"
    kinds["ga_joint"] = "Integer"
    for name in _STEP:
        kinds[name] = "Real"
    for name in _CONSTRAINT:
        for j in range(2, n + 1):
            kinds[f"{name}[{j}]"] = "Real"
    for k in range(1, 5):
        kinds[f"pole[{k}]"] = "Real"
    kinds["theta"] = "Real"
    kinds["theta_from_proof"] = "Boolean"
    for name in ("kp", "kd", "hold_kp", "hold_kd"):
        kinds[name] = "Real"
    kinds["law"] = "Integer"
    kinds["sample_period"] = "Real"
    kinds["input_delay"] = "Integer"
    for name in ("lqr_angle", "lqr_rate"):
        for i in range(1, n + 1):
            kinds[f"{name}[{i}]"] = "Real"
    kinds["lqr_w"] = "Real"
    kinds["lqr_terminal"] = "Real"
    for j in range(2, n + 1):
        kinds[f"tau_max[{j}]"] = "Real"
    kinds["lqr_mu"] = "Real"
    kinds["lqr_normal_min"] = "Real"
    for k in range(1, N_SHAPE + 1):
        kinds[f"xi3_shape[{k}]"] = "Real"
    kinds["phase_pole"] = "Real"
    kinds["blend_rate"] = "Real"
    kinds["stride_gain"] = "Real"
    for name in ("gait_q1", "gait_qga"):
        for k in range(1, GAIT_COEFFS + 1):
            kinds[f"{name}[{k}]"] = "Real"
    for j in range(2, n + 1):
        for k in range(1, GAIT_COEFFS + 1):
            kinds[f"gait_phi[{j},{k}]"] = "Real"
    kinds["correction_phase"] = "Real"
    # the gait set (law 3): further gaits for other ground slopes, chosen at each heel strike (gait_set.py)
    kinds["gait_slope"] = "Real"
    kinds["gait_set"] = "Integer"
    for m in range(1, GAIT_SET_MAX + 1):
        kinds[f"gait_set_slope[{m}]"] = "Real"
        for name in ("gait_set_q1", "gait_set_qga"):
            for k in range(1, GAIT_COEFFS + 1):
                kinds[f"{name}[{m},{k}]"] = "Real"
        for j in range(2, n + 1):
            for k in range(1, GAIT_COEFFS + 1):
                kinds[f"gait_set_phi[{m},{j},{k}]"] = "Real"
    return kinds


#: number of ``xi3_shape[k]`` coefficients (the reference's xi3 beyond the pseudo-passive line)
N_SHAPE = 10

#: values of the ``law`` parameter
LAW_THEOREM3, LAW_LQR, LAW_PHASE, LAW_GAIT = 0, 1, 2, 3
LAWS = {LAW_THEOREM3: "Theorem 3 (the paper's continuous-time law)", LAW_LQR: "sampled-data LQR",
        LAW_PHASE: "phase-indexed path law", LAW_GAIT: "designed-gait law (hybrid zero dynamics)"}
#: Bezier coefficients per curve of a designed gait (``gait_q1[k]``, ``gait_qga[k]``, ``gait_phi[j,k]``)
GAIT_COEFFS = GAIT_DEGREE + 1
#: largest number of further gaits in a gait set (``gait_set``)
GAIT_SET_MAX = 4


def default_parameters(n: int) -> dict:
    """Default parameter values of the n-link controller FMU: the scenario of
    :func:`controller_fmu.scenarios.scenario` for n = 2..5 (``n = 4``: the default scenario),
    :func:`controller_fmu.scenarios.generic_scenario` for n >= 6.

    The chain is the scenario's (the plant's default chain), ``hold_kp = kp``,
    ``hold_kd = kd``, ``theta_from_proof = False``.  The GA joint's own ``k0``, ``b`` entries
    are unused and default to 0.

    Raises
    ------
    ParameterError
        ``n`` is not an integer >= 2.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ParameterError(f"number of links must be an integer >= 2, got {n!r}")
    n = int(n)
    sc = scenario(n) if n in SCENARIO_LINKS else generic_scenario(n)
    chain = sc.chain().parameters()
    p = {}
    for name in _LINK_VECTORS:
        for i, v in enumerate(chain[name], 1):
            p[f"{name}[{i}]"] = float(v)
    p["g"] = float(chain["g"])
    p["ga_joint"] = int(sc.ga_joint)
    st = sc.step
    p.update(T=float(st.T), q1_start=float(st.q1_0), q1_end=float(st.q1_T),
             qga_start=float(st.qga_0), qga_end=float(st.qga_T))
    for name in _CONSTRAINT:
        for j in range(2, n + 1):
            c = sc.constraints.get(j)
            p[f"{name}[{j}]"] = float(getattr(c, _CONSTRAINT_ATTR[name])) if c is not None else 0.0
    for k, v in enumerate(sc.poles, 1):
        p[f"pole[{k}]"] = float(v)
    p["theta"] = float(sc.theta)
    p["theta_from_proof"] = False
    p.update(kp=float(sc.kp), kd=float(sc.kd), hold_kp=float(sc.kp), hold_kd=float(sc.kd))
    w = LQRWeights()
    p.update(law=LAW_LQR, sample_period=1e-3, input_delay=0)
    for name, v in (("lqr_angle", w.angle), ("lqr_rate", w.rate)):
        for i in range(1, n + 1):
            p[f"{name}[{i}]"] = float(v)
    p.update(lqr_w=float(w.w_scale), lqr_terminal=float(w.terminal))
    for j in range(2, n + 1):
        p[f"tau_max[{j}]"] = 0.0
    cb = ContactBound()
    p.update(lqr_mu=float(cb.mu), lqr_normal_min=float(cb.normal_min))
    for k in range(1, N_SHAPE + 1):
        p[f"xi3_shape[{k}]"] = 0.0
    p["phase_pole"] = 20.0
    p["blend_rate"] = 10.0
    p["stride_gain"] = 0.8
    p.update(default_gait_parameters(n))
    p["correction_phase"] = 0.0
    p["gait_slope"] = 0.0
    p["gait_set"] = 0
    for m in range(1, GAIT_SET_MAX + 1):
        p[f"gait_set_slope[{m}]"] = 0.0
        p.update({k.replace("gait_", "gait_set_").replace("[", f"[{m},"): 0.0
                  for k in default_gait_parameters(n)})
    assert list(p) == list(parameter_kinds(n))
    return p


def _real(p, name, unit, positive=False, nonzero=False):
    v = p[name]
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ParameterError(f"parameter {name} must be a number, got {v!r}") from None
    if not math.isfinite(v):
        raise ParameterError(f"parameter {name} = {v} {unit} must be finite")
    if positive and not v > 0:
        raise ParameterError(f"parameter {name} = {v} {unit} must be > 0")
    return v


def validate_parameters(params: Mapping, n: int) -> dict:
    """Check a flat parameter dict of the n-link controller; return a normalized copy.

    Raises
    ------
    ParameterError
        A missing, unknown or invalid parameter; the message names it (``m[2] = -1.0 kg ...``,
        ``ga_joint = 7 must be ...``).
    """
    kinds = parameter_kinds(n)
    missing = [k for k in kinds if k not in params]
    if missing:
        raise ParameterError(f"controller parameters missing: {missing}")
    unknown = sorted(set(params) - set(kinds))
    if unknown:
        raise ParameterError(f"unknown controller parameters {unknown}")
    p = {}
    for name, kind in kinds.items():
        v = params[name]
        if kind == "Integer":
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) and not (
                    isinstance(v, float) and v.is_integer()):
                raise ParameterError(f"parameter {name} must be an integer, got {v!r}")
            p[name] = int(v)
        elif kind == "Boolean":
            p[name] = bool(v)
        else:
            p[name] = v
    ga = p["ga_joint"]
    if not 2 <= ga <= n:
        raise ParameterError(f"parameter ga_joint = {ga} must be an actuated chain joint in "
                             f"2..{n} (the paper's 'q2'; the default is the hip)")
    for name, unit in zip(_LINK_VECTORS, ("kg", "m", "m", "kg.m2")):
        for i in range(1, n + 1):
            p[f"{name}[{i}]"] = _real(p, f"{name}[{i}]", unit)
    LinkChain(*[[p[f"{name}[{i}]"] for i in range(1, n + 1)] for name in _LINK_VECTORS],
              _real(p, "g", "m/s2"))           # names m[i], ... and g
    p["g"] = float(p["g"])
    p["T"] = _real(p, "T", "s", positive=True)
    for name in _STEP[1:]:
        p[name] = _real(p, name, "rad")
    if p["qga_start"] == p["qga_end"]:
        raise ParameterError(f"parameters qga_start and qga_end must differ (both "
                             f"{p['qga_start']} rad): the GA joint must move during the step")
    for j in range(2, n + 1):
        for name in _CONSTRAINT:
            p[f"{name}[{j}]"] = _real(p, f"{name}[{j}]", "rad" if name in ("k0", "b") else "")
    for k in range(1, 5):
        v = _real(p, f"pole[{k}]", "1/s")
        if not v < 0:
            raise ParameterError(f"parameter pole[{k}] = {v} 1/s must be < 0 (a stable real pole "
                                 f"of A_hat)")
        p[f"pole[{k}]"] = v
    p["theta"] = _real(p, "theta", "")
    if not p["theta_from_proof"] and p["theta"] < 1.0:
        raise ParameterError(f"parameter theta = {p['theta']} must be >= 1 (Theorem 3)")
    for name, unit in (("kp", "1/s2"), ("kd", "1/s"), ("hold_kp", "1/s2"), ("hold_kd", "1/s")):
        p[name] = _real(p, name, unit, positive=True)
    if p["law"] not in LAWS:
        raise ParameterError(f"parameter law = {p['law']} must be one of "
                             + ", ".join(f"{k} ({v})" for k, v in LAWS.items()))
    p["sample_period"] = _real(p, "sample_period", "s", positive=True)
    if p["sample_period"] > p["T"]:
        raise ParameterError(f"parameter sample_period = {p['sample_period']} s must not exceed the step "
                             f"duration T = {p['T']} s")
    if p["input_delay"] not in (0, 1):
        raise ParameterError(f"parameter input_delay = {p['input_delay']} must be 0 or 1 (communication "
                             f"steps; 1 for a Jacobi master)")
    for name, unit in (("lqr_angle", "rad"), ("lqr_rate", "rad/s")):
        for i in range(1, n + 1):
            p[f"{name}[{i}]"] = _real(p, f"{name}[{i}]", unit, positive=True)
    p["lqr_w"] = _real(p, "lqr_w", "N.m/s2", positive=True)
    p["lqr_terminal"] = _real(p, "lqr_terminal", "")
    if p["lqr_terminal"] < 0:
        raise ParameterError(f"parameter lqr_terminal = {p['lqr_terminal']} must be >= 0")
    for j in range(2, n + 1):
        v = _real(p, f"tau_max[{j}]", "N.m")
        if v < 0:
            raise ParameterError(f"parameter tau_max[{j}] = {v} N.m must be >= 0 (0: no limit)")
        p[f"tau_max[{j}]"] = v
    p["lqr_mu"] = _real(p, "lqr_mu", "")
    if p["lqr_mu"] < 0:
        raise ParameterError(f"parameter lqr_mu = {p['lqr_mu']} must be >= 0 (0: no contact bound)")
    p["phase_pole"] = _real(p, "phase_pole", "1/s", positive=True)
    p["blend_rate"] = _real(p, "blend_rate", "1/s")
    if p["blend_rate"] < 0:
        raise ParameterError(f"parameter blend_rate = {p['blend_rate']} 1/s must be >= 0 (0: no blending)")
    p["stride_gain"] = _real(p, "stride_gain", "")
    if not 0.0 <= p["stride_gain"] <= 1.0:
        raise ParameterError(f"parameter stride_gain = {p['stride_gain']} must be in [0, 1] (0: off, 1: dead-beat)")
    p["correction_phase"] = _real(p, "correction_phase", "")
    if not 0.0 <= p["correction_phase"] <= 1.0:
        raise ParameterError(f"parameter correction_phase = {p['correction_phase']} must be a fraction of the step "
                             f"in [0, 1] (0: off)")
    for k in range(1, N_SHAPE + 1):
        p[f"xi3_shape[{k}]"] = _real(p, f"xi3_shape[{k}]", f"N.m/s{k + 1}")
    p["lqr_normal_min"] = _real(p, "lqr_normal_min", "N")
    if p["lqr_normal_min"] < 0:
        raise ParameterError(f"parameter lqr_normal_min = {p['lqr_normal_min']} N must be >= 0")
    for name in kinds:
        if name.startswith("gait_") and kinds[name] == "Real":
            p[name] = _real(p, name, "rad")
    _check_gait_set(p)
    if p["law"] == LAW_GAIT:
        if n % 2:
            raise ParameterError(f"parameter law = 3 (designed gait) needs a walker: an even number of links, "
                                 f"got n = {n}")
        if p["gait_qga[1]"] == p[f"gait_qga[{GAIT_COEFFS}]"]:
            raise ParameterError(f"parameter law = 3 needs a gait: gait_qga[1] = gait_qga[{GAIT_COEFFS}] = "
                                 f"{p['gait_qga[1]']} rad (the GA joint does not move); design one with "
                                 f"`ga-walker design-gait --links {n}` and use its gait.toml")
    return p


def _check_gait_set(p: dict) -> None:
    """The gait set's count, and its slopes (|slope| <= 0.2 rad, distinct, the main gait's too)."""
    m = p["gait_set"]
    if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or not 0 <= m <= GAIT_SET_MAX:
        raise ParameterError(f"parameter gait_set = {m!r} must be an integer in [0, {GAIT_SET_MAX}] (the number of "
                             f"further gaits gait_set_*[m, ...], m = 1..gait_set)")
    slopes = [("gait_slope", p["gait_slope"])] + [(f"gait_set_slope[{i}]", p[f"gait_set_slope[{i}]"])
                                                  for i in range(1, m + 1)]
    for name, v in slopes:
        if abs(v) > 0.2:
            raise ParameterError(f"parameter {name} = {v} rad is out of range: a gait is designed for |slope| <= 0.2")
    for i, (name, v) in enumerate(slopes):
        for other, w in slopes[:i]:
            if v == w:
                raise ParameterError(f"parameter {name} = {v} rad repeats {other}: each gait of the set is for "
                                     f"another slope")
    if p["law"] == LAW_GAIT:
        for i in range(1, m + 1):
            if p[f"gait_set_qga[{i},1]"] == p[f"gait_set_qga[{i},{GAIT_COEFFS}]"]:
                raise ParameterError(f"parameter gait_set = {m}: member {i} has no gait (gait_set_qga[{i},1] = "
                                     f"gait_set_qga[{i},{GAIT_COEFFS}]: the GA joint does not move)")


def lqr_weights(p: Mapping, n: int) -> LQRWeights:
    """The :class:`~controller_fmu.sampled.LQRWeights` of a validated parameter dict."""
    return LQRWeights(angle=[p[f"lqr_angle[{i}]"] for i in range(1, n + 1)],
                      rate=[p[f"lqr_rate[{i}]"] for i in range(1, n + 1)],
                      w_scale=p["lqr_w"], terminal=p["lqr_terminal"])


def contact_bound(p: Mapping):
    """The :class:`~controller_fmu.sampled.ContactBound` of a validated parameter dict (``None`` for
    ``lqr_mu = 0``)."""
    if p["lqr_mu"] == 0:
        return None
    return ContactBound(mu=p["lqr_mu"], normal_min=p["lqr_normal_min"])


def design_controller(params: Mapping, n: int):
    """Design the law described by a flat parameter dict (see :func:`parameter_kinds`): the
    :class:`GAController` (``law = 0``, Theorem 3) or a :class:`~controller_fmu.sampled.SampledLQR`
    around it (``law = 1``, designed for ``sample_period`` and ``input_delay``); the GA joint's
    constraint entries are ignored.  Both have ``reference``, ``evaluate``, ``_evaluate``,
    ``T``, ``n``.

    Raises
    ------
    ParameterError
        Invalid parameter (named).
    DesignError
        Infeasible design (no bracket of the end condition, a violated condition); the message
        names the cause.
    """
    p = validate_parameters(params, n)
    chain = LinkChain(*[[p[f"{name}[{i}]"] for i in range(1, n + 1)] for name in _LINK_VECTORS],
                      p["g"])
    ga = p["ga_joint"]
    cons = {j: Poly63(k0=p[f"k0[{j}]"], b=p[f"b[{j}]"], s0=p[f"slope_start[{j}]"],
                      sT=p[f"slope_end[{j}]"]) for j in range(2, n + 1) if j != ga}
    step = StepSpec(T=p["T"], q1_0=p["q1_start"], q1_T=p["q1_end"], qga_0=p["qga_start"],
                    qga_T=p["qga_end"])
    poles = tuple(p[f"pole[{k}]"] for k in range(1, 5))
    theta = "bound" if p["theta_from_proof"] else p["theta"]
    shape = [p[f"xi3_shape[{k}]"] for k in range(1, N_SHAPE + 1)]
    if p["law"] == LAW_GAIT:
        try:
            gaits = [Gait.from_parameters(p, n, ga)] + [Gait.from_parameters(p, n, ga, member=m)
                                                         for m in range(1, p["gait_set"] + 1)]
            laws = [GaitLaw(chain, gait, kp=p["kp"], kd=p["kd"], pole=p["phase_pole"], blend_rate=p["blend_rate"],
                            contact=contact_bound(p), stride_gain=p["stride_gain"], hold=p["sample_period"],
                            correction=p["correction_phase"]) for gait in gaits]
            if len(laws) == 1:
                return laws[0]
            return GaitSet(laws, [p["gait_slope"]] + [p[f"gait_set_slope[{m}]"] for m in range(1, p["gait_set"] + 1)])
        except (DesignError, ParameterError):
            raise
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise DesignError(f"designed gait (law = 3): {type(exc).__name__}: {exc}") from exc
    try:
        kw = dict(poles=poles, theta=theta, kp=p["kp"], kd=p["kd"], hold_kp=p["hold_kp"],
                  hold_kd=p["hold_kd"], xi3_shape=shape)
        if p["law"] == LAW_PHASE:
            ctrl = GAController(chain, ga, cons, step, theorem3=False, **kw)
        elif p["law"] == LAW_LQR:
            # Theorem 3's error transform gives the output V where its conditions hold; the LQR does
            # not need them (a step whose Theorem 3 denominator vanishes is designed without it)
            try:
                ctrl = GAController(chain, ga, cons, step, **kw)
            except DesignError as exc:
                if "Theorem 3 denominator" not in str(exc):
                    raise
                ctrl = GAController(chain, ga, cons, step, theorem3=False, **kw)
        else:
            ctrl = GAController(chain, ga, cons, step, **kw)
        if p["law"] == LAW_THEOREM3:
            return ctrl
        if p["law"] == LAW_PHASE:
            return PhaseLaw(ctrl, p["phase_pole"], p["blend_rate"], contact_bound(p), p["stride_gain"])
        return SampledLQR(ctrl, p["sample_period"], lqr_weights(p, n), input_delay=p["input_delay"],
                          contact=contact_bound(p))
    except DesignError:
        raise
    except ParameterError:
        raise
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        # anything else the design trips over is an infeasible design for these parameters
        raise DesignError(f"{type(exc).__name__}: {exc}") from exc


def params_key(params: Mapping) -> str:
    """A canonical string of a parameter dict (exact floats), used as the cache key."""
    return json.dumps({k: params[k] for k in sorted(params)}, sort_keys=True)


class DesignCache:
    """A small per-instance cache ``parameters -> GAController`` (designs are immutable).

    Parameters
    ----------
    size : int
        Designs kept (least recently used dropped first).
    """

    def __init__(self, size: int = 4):
        self.size = int(size)
        self._d: "OrderedDict[str, GAController]" = OrderedDict()

    def get(self, params: Mapping, n: int) -> GAController:
        key = params_key(params)
        if key in self._d:
            self._d.move_to_end(key)
            return self._d[key]
        ctrl = design_controller(params, n)
        self._d[key] = ctrl
        while len(self._d) > self.size:
            self._d.popitem(last=False)
        return ctrl


def _check_inputs(q, qd, t):
    if all(map(math.isfinite, q.tolist())) and all(map(math.isfinite, qd.tolist())):
        return                                  # the common case, without a Python loop
    for name, arr in (("q", q), ("qd", qd)):
        for i, v in enumerate(arr, 1):
            if not math.isfinite(v):
                raise InputError(f"input {name}[{i}] = {v} is not finite at t = {t!r} s")


class ControllerCore:
    """The controller FMU between communication points.

    Parameters
    ----------
    params : mapping
        Flat parameter dict (FMU names, see :func:`parameter_kinds`).
    n : int
    t0 : float
        Experiment start time [s] (the step starts here).
    q, qd : array_like (n,), optional
        Initial inputs (default: the reference at ``t0``).
    cache : DesignCache, optional
        Where to get the design from (a new one if omitted).

    Raises
    ------
    ParameterError, DesignError
        From :func:`design_controller`.
    """

    def __init__(self, params: Mapping, n: int, t0: float = 0.0, q=None, qd=None,
                 cache: Optional[DesignCache] = None):
        self.n = int(n)
        self.params = dict(params)
        self.cache = cache if cache is not None else DesignCache()
        self.controller = self.cache.get(self.params, self.n)
        self._T = self.controller.T          # the step duration (a gait set forwards it from its main law)
        p = self.params
        self.law = int(p.get("law", LAW_THEOREM3))
        self.sample_period = float(p.get("sample_period", 0.0))
        self.input_delay = int(p.get("input_delay", 0))
        lim = [float(p.get(f"tau_max[{j}]", 0.0)) for j in range(2, self.n + 1)]
        self._tau_max = lim if any(v > 0 for v in lim) else None
        self.t0 = float(t0)
        self.time = self.t0
        # walking: the plant's heel strikes restart the step (inputs steps, t_impact; see set_walk_inputs)
        self.step_start = self.t0
        self.step_count = 0
        self._steps_in, self._t_impact_in = 0, self.t0
        # phase-indexed law: the post-impact errors it blends out (taken at the first output of a step)
        self._blend = None
        self._blend_pending = False
        self._uses_blend = self.law in (LAW_PHASE, LAW_GAIT)
        # the designed-gait law sets its speed control at the start too (a start is a step's start)
        self._blend_pending = self.law == LAW_GAIT
        self._fresh_start = True          # no doStep yet
        r = self.controller.reference(0.0)
        self.q = np.array(r[0] if q is None else q, dtype=float)
        self.qd = np.array(r[1] if qd is None else qd, dtype=float)
        self._out: Optional[ControllerOutput] = None
        self._ref = None
        #: number of joints whose torque was clipped to tau_max at the current output
        self.saturated = 0
        # input_delay = 1: the output computed at the last doStep for the new time (after the
        # first doStep the outputs do not depend on the inputs)
        self._held: Optional[ControllerOutput] = None
        self._warned_period = False
        #: warnings for the FMU to log (the slave empties it)
        self.warnings: list = []
        #: measurement = 1: a controller_fmu.observer.AngleObserver that gives q, qd (None: the inputs q, qd)
        self.observer = None

    # ------------------------------------------------------------------ inputs and time
    def set_input(self, name: str, i: int, value: float) -> None:
        """Set ``q[i]`` or ``qd[i]`` (1-based); invalidates the cached outputs.  Before the first doStep of the
        start step the designed-gait law's step state is taken again from the new inputs (a master may read the
        outputs during initialization, before it sets the plant's start)."""
        arr = self.q if name == "q" else self.qd
        arr[i - 1] = value
        self._out = None
        if self._fresh_start and self.law == LAW_GAIT:
            self._blend, self._blend_pending = None, True

    def set_inputs(self, items) -> None:
        """:meth:`set_input` for several inputs at once: ``items`` of ``(k, value)``, ``k`` = 0..n-1 for ``q[k + 1]``,
        n..2n-1 for ``qd[k - n + 1]`` (nothing happens for no items)."""
        n, done = self.n, False
        for k, v in items:
            if k < n:
                self.q[k] = v
            else:
                self.qd[k - n] = v
            done = True
        if done:
            self._out = None
            if self._fresh_start and self.law == LAW_GAIT:
                self._blend, self._blend_pending = None, True

    def set_walk_inputs(self, steps=None, t_impact=None) -> None:
        """The plant's heel-strike count and the time of its last heel strike (the FMU inputs
        ``steps``, ``t_impact``).  When ``steps`` grows, the controller restarts its step at
        ``t_impact``: local time ``time - t_impact``, the reference from its start, errors from the
        post-impact state (applied lazily, so the two inputs may be set in either order)."""
        if t_impact is not None:
            self._t_impact_in = float(t_impact)
        if steps is not None:
            self._steps_in = int(steps)
        self._out = None

    def restart_step(self) -> None:
        """Treat the current time as a heel strike: the step restarts here (local time 0) and the
        phase-indexed law takes its post-impact errors from the next inputs (as after an impact)."""
        self.step_start = self.time
        self._blend = None
        self._blend_pending = self._uses_blend
        self._held = None
        self._out = None
        self._ref = None

    def _sync_walk(self) -> None:
        if self._steps_in > self.step_count:
            self.step_count = self._steps_in
            if not math.isfinite(self._t_impact_in):
                raise InputError(f"input t_impact = {self._t_impact_in} is not finite at a heel strike")
            self.step_start = self._t_impact_in
            if self.observer is not None:
                self.observer.impact(self.step_start)
            self._blend = None
            self._blend_pending = self._uses_blend
            self._held = None          # a prediction across the impact is void: start from the inputs
            self._out = None
            self._ref = None

    def local_time(self) -> float:
        """The controller's time in the current step ``t = time - t0`` [s] (walking: ``time -
        t_impact`` of the last heel strike).

        A time within :data:`T_SNAP` (1e-9 s) of the step duration ``T`` is taken as ``T``
        exactly: a master that accumulates ``t += h`` reaches ``T`` with a rounding error of a
        few ulps, and the law switches from the step to the posture hold at ``t > T``.
        """
        self._sync_walk()
        return self._snap(self.time - self.step_start)

    def _snap(self, t: float) -> float:
        if abs(t - self._T) <= T_SNAP:
            return self._T
        return t

    def _limit(self, out: ControllerOutput) -> ControllerOutput:
        """Clip the torques to ``tau_max[j]`` (where > 0); count the clipped joints."""
        if self._tau_max is None:
            self.saturated = 0
            return out
        tau = out.tau.tolist()
        count = 0
        for i, lim in enumerate(self._tau_max):
            if lim > 0 and abs(tau[i]) > lim:
                tau[i] = math.copysign(lim, tau[i])
                count += 1
        self.saturated = count
        return out._replace(tau=np.array(tau)) if count else out

    def _check_finite(self, out: ControllerOutput, t_abs: float) -> None:
        finite = (all(map(math.isfinite, out.tau.tolist()))
                  and all(map(math.isfinite, out.e.tolist()))
                  and all(map(math.isfinite, out.xi.tolist())) and math.isfinite(out.V))
        if finite:
            return
        bad = [f"tau[{i}]" for i, v in enumerate(out.tau, 2) if not math.isfinite(v)]
        bad += [f"{k}[{i}]" for k in ("e", "xi") for i, v in
                enumerate(getattr(out, k), 1) if not math.isfinite(v)]
        if not math.isfinite(out.V):
            bad.append("V")
        raise ControllerStepError(
            f"outputs {', '.join(bad)} are not finite at t = {t_abs!r} s for the "
            f"inputs q = {self.q.tolist()}, qd = {self.qd.tolist()}")

    def advance(self, t: float, h: float) -> None:
        """doStep(t, h): move the controller's time to ``t + h`` (the inputs stay).

        Raises
        ------
        ControllerStepError
            Non-finite or non-positive ``h``, non-finite ``t`` or a ``t`` before the start.
        InputError
            A non-finite input (named, with the time); the time is kept.
        """
        if not (math.isfinite(h) and h > 0):
            raise ControllerStepError(f"communication step size h = {h!r} s at t = {t!r} s must "
                                      f"be finite and > 0")
        if not math.isfinite(t) or t < self.t0 - 1e-9:
            raise ControllerStepError(f"doStep at t = {t!r} s: the time must be finite and not "
                                      f"before the start time {self.t0!r} s")
        applied_obs = None
        if self.observer is not None:       # measurement = 1: the torque held over the step, the estimate at t
            applied_obs = self.outputs()
            self.q, self.qd = self.observer.estimate()
        _check_inputs(self.q, self.qd, t)
        self._sync_walk()
        if (self.law == LAW_LQR and not self._warned_period
                and abs(h - self.sample_period) > 1e-9 * self.sample_period):
            self._warned_period = True
            self.warnings.append(
                f"communication step h = {h!r} s differs from the parameter sample_period = "
                f"{self.sample_period!r} s that the sampled-data LQR was designed for; running on "
                f"(set sample_period to the master's step)")
        held = None
        if self.input_delay == 1:
            # the torque applied over [t, t + h] is the output at t (at the start time: for the
            # current inputs; later: the held output, which does not depend on them); the output
            # at t + h is the law on the model's one-step prediction from the current inputs
            applied = self.outputs()
            tl = self.local_time()
            ctrl = self.controller
            try:
                with np.errstate(all="ignore"):
                    if self.law == LAW_LQR:
                        qp, qdp = ctrl.predict(tl, self.q, self.qd, applied.tau)
                    else:
                        qp, qdp = taylor_predict(ctrl.chain, self.q, self.qd, applied.tau, h)
                    t_next = self._snap(t + h - self.step_start)
                    if self._uses_blend:
                        held = self._limit(ctrl._evaluate(t_next, qp, qdp, blend=self._blend))
                    else:
                        held = self._limit(ctrl._evaluate(t_next, qp, qdp))
            except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
                raise ControllerStepError(
                    f"the delay-compensated law failed ({type(exc).__name__}: {exc}) at t = {t + h!r} s "
                    f"for the inputs q = {self.q.tolist()}, qd = {self.qd.tolist()}") from None
            self._check_finite(held, t + h)
        if applied_obs is not None:
            self.observer.commit(t, h, applied_obs.tau)
        self.time = t + h
        self._out = None
        self._ref = None
        self._held = held
        self._fresh_start = False

    # ------------------------------------------------------------------ outputs
    def outputs(self) -> ControllerOutput:
        """The outputs at the current time for the current inputs (cached until either changes).

        Raises
        ------
        InputError
            A non-finite input: ``input qd[3] = nan is not finite at t = 0.123 s``.
        ControllerStepError
            The law gives a non-finite output (e.g. for a huge input).
        """
        self._sync_walk()
        if self._out is None and self._held is not None:
            self._out = self._held                      # input_delay = 1: no feed-through
        if self._out is None:
            if self.observer is not None:               # measurement = 1: the estimate from the measured angles
                self.q, self.qd = self.observer.estimate()
            _check_inputs(self.q, self.qd, self.time)
            t = self.local_time()
            try:
                with np.errstate(all="ignore"):      # a non-finite result is reported below
                    if 0.0 <= t < math.inf and self.q.shape == self.qd.shape == (self.n,):
                        # q, qd: float arrays of shape (n,), checked finite above, t checked
                        # here: the validation of evaluate() would repeat this
                        if self._uses_blend:
                            if self._blend_pending:
                                self._blend = self.controller.step_start(self.q, self.qd)
                                self._blend_pending = False
                            out = self.controller._evaluate(t, self.q, self.qd, blend=self._blend)
                        else:
                            out = self.controller._evaluate(t, self.q, self.qd)
                    else:
                        out = self.controller.evaluate(t, self.q, self.qd)
            except InputError:
                raise
            except (ArithmeticError, ValueError) as exc:
                # the per-step law runs on plain floats: overflow to inf then sin(inf), or a
                # zero pivot, raise instead of producing nan
                raise ControllerStepError(
                    f"the control law failed ({type(exc).__name__}: {exc}) at t = {self.time!r} s "
                    f"for the inputs q = {self.q.tolist()}, qd = {self.qd.tolist()}") from None
            self._check_finite(out, self.time)
            out = self._limit(out)
            self._out = out
        return self._out

    def reference(self):
        """``(q_ref, qd_ref)`` at the current time, independent of the inputs: the time-indexed laws' reference; the
        path laws' (2, 3) at the last evaluated phase, before any evaluation the step's start (the gait's start
        posture at its fixed point's pace, what an initialization sequence starts the plant from)."""
        if self._ref is None:
            if self._out is not None and not (self._fresh_start and self.law == LAW_GAIT):
                self._ref = (self._out.q_ref.copy(), self._out.qd_ref.copy())     # the same table row
            else:
                # the designed gait before the first doStep: its start (the inputs may still be the FMU's start
                # values of another design; an initialization sequence starts the plant from this)
                self._ref = self.controller.reference(self.local_time())
        return self._ref

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """JSON-able snapshot: parameters, ``n``, ``t0``, time, inputs (exact floats) and, with
        ``input_delay = 1``, the held output."""
        return {"params": dict(self.params), "n": self.n, "t0": self.t0, "time": self.time,
                "q": [float(v) for v in self.q], "qd": [float(v) for v in self.qd],
                "held": _out_to_json(self._held),
                "warned_period": self._warned_period,
                "walk": [self.step_start, self.step_count, self._steps_in, self._t_impact_in],
                "blend": [self._blend_pending, self._blend], "fresh": self._fresh_start}

    @classmethod
    def from_state(cls, state: Mapping, cache: Optional[DesignCache] = None) -> "ControllerCore":
        """Rebuild from :meth:`get_state` (the design from ``cache`` or redesigned)."""
        core = cls(state["params"], state["n"], state["t0"], state["q"], state["qd"], cache)
        core.time = float(state["time"])
        core._fresh_start = bool(state.get("fresh", core.time == core.t0))
        core._held = _out_from_json(state.get("held"))
        core._warned_period = bool(state.get("warned_period", False))
        if "walk" in state:
            a, b, c, d = state["walk"]
            core.step_start, core.step_count, core._steps_in, core._t_impact_in = float(a), int(b), int(c), float(d)
        if "blend" in state:
            pend, bl = state["blend"]
            core._blend_pending = bool(pend)
            if bl is None:
                core._blend = None
            elif len(bl) > 2:        # the designed-gait law's step state [eps, errors, sigma_s, correction]
                core._blend = [float(bl[0]), [tuple(float(v) for v in e) for e in bl[1]],
                               None if bl[2] is None else float(bl[2])]
                if len(bl) > 3:
                    c = bl[3]
                    core._blend.append(None if c is None else
                                       [float(c[0]), float(c[1]), [tuple(float(v) for v in e) for e in c[2]]])
                if len(bl) > 4:      # a gait set's member of the step
                    core._blend.append(None if bl[4] is None else int(bl[4]))
            else:
                core._blend = (float(bl[0]), [tuple(float(v) for v in e) for e in bl[1]])
        if core._held is not None:
            core._limit(core._held)
        return core


def taylor_predict(chain: LinkChain, q, qd, tau, h: float):
    """``(q, qd)`` one period ``h`` ahead with ``tau`` held: second-order Taylor step with the
    model's accelerations (the Theorem 3 law's delay compensation)."""
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    qdd = chain._forward_dynamics(q, qd, np.asarray(tau, dtype=float))
    return q + h * qd + 0.5 * h * h * qdd, qd + h * qdd


def _out_to_json(out):
    if out is None:
        return None
    return {"tau": out.tau.tolist(), "e": out.e.tolist(), "xi": out.xi.tolist(), "V": float(out.V),
            "q_ref": np.asarray(out.q_ref).tolist(), "qd_ref": np.asarray(out.qd_ref).tolist(),
            "w": float(out.w), "phase": out.phase}


def _out_from_json(d):
    if d is None:
        return None
    return ControllerOutput(np.array(d["tau"]), np.array(d["e"]), np.array(d["xi"]), float(d["V"]),
                            np.array(d["q_ref"]), np.array(d["qd_ref"]), float(d["w"]), d["phase"])
