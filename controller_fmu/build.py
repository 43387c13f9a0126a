"""Build the controller FMU (``python -m controller_fmu build --links N --output FILE.fmu``).

:func:`build_controller_fmu` is the programmatic entry point.  The interface (documented in
README_fmi.md, section "Controller FMU") is given by :func:`controller_variable_meta`; the
model description is completed by :mod:`plant_fmu.fmubuild`.  The FMU bundles
``controller_fmu`` and ``plant_fmu`` (the controller uses ``plant_fmu.mechanics``).

The default design is run once at build time: it checks that the (possibly overridden)
defaults are feasible, and gives the start values of the inputs, ``q(0) = q_ref(0)``,
``qd(0) = qd_ref(0)``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from plant_fmu.fmubuild import FmuBuildError, build_fmu
from plant_fmu.mechanics import ParameterError

from .design_cache import RESOURCE_FILE, code_version, design_key, dumps as dump_design
from .runtime import GAIT_COEFFS, GAIT_SET_MAX, default_parameters, design_controller, parameter_kinds

__all__ = ["build_controller_fmu", "controller_start_values", "controller_variable_meta",
           "SLAVE_SOURCE", "FmuBuildError"]

#: the pythonfmu slave module bundled into the FMU
SLAVE_SOURCE = Path(__file__).with_name("fmu_slave.py")

EXTRA_UNITS = {"kg.m2/s": {"kg": 1, "m": 2, "s": -1}, "N.m/s": {"kg": 1, "m": 2, "s": -3},
               "N.m/s2": {"kg": 1, "m": 2, "s": -4}, "N": {"kg": 1, "m": 1, "s": -2}}
# the reference shape's coefficients xi3_shape[k] (units N.m/s^(k+1))
EXTRA_UNITS.update({f"N.m/s{k}": {"kg": 1, "m": 2, "s": -2 - k} for k in range(3, 12)})

_XI_UNITS = ("rad", "kg.m2/s", "N.m", "N.m/s")
_XI_WHAT = ("xi1 = q1 + F(q_ga) of (53) (a pivot angle)",
            "xi2 = dbar11 q1' + dbar12 q_ga' of (53) (angular momentum about the pivot)",
            "xi3 = -Gbar1 of (53) (minus the gravity torque about the pivot)",
            "xi4 = time derivative of xi3 along the GA")


def controller_start_values(n: int, **overrides) -> dict:
    """Flat parameter start values (FMU names) of the n-link controller FMU.

    Defaults: :func:`controller_fmu.runtime.default_parameters` (the scenario of
    :func:`controller_fmu.scenarios.scenario`).  ``overrides`` are either FMU names given as a
    dict (``**{"m[2]": 4.5}``) or grouped keywords: ``m, l, lc, J`` (n floats), ``k0, b,
    slope_start, slope_end`` (n - 1 floats, joints 2..n), ``pole`` (4 floats), or scalars ``g, ga_joint, T, q1_start,
    q1_end, qga_start, qga_end, theta, theta_from_proof, kp, kd, hold_kp, hold_kd``.

    Raises
    ------
    ParameterError
        No default design for ``n``, an unknown parameter or a wrong number of entries.
    """
    p = default_parameters(n)
    n = int(n)
    kinds = parameter_kinds(n)
    groups = {"m": range(1, n + 1), "l": range(1, n + 1), "lc": range(1, n + 1),
              "J": range(1, n + 1), "k0": range(2, n + 1), "b": range(2, n + 1),
              "slope_start": range(2, n + 1), "slope_end": range(2, n + 1), "pole": range(1, 5)}
    for key, value in overrides.items():
        if key in kinds:
            p[key] = value
        elif key in groups:
            idx = groups[key]
            arr = np.array(value, dtype=float).reshape(-1)
            if arr.size != len(idx):
                raise ParameterError(f"{key} must have {len(idx)} entries ({key}[{idx[0]}].."
                                     f"{key}[{idx[-1]}]), got {arr.size}")
            for i, v in zip(idx, arr):
                p[f"{key}[{i}]"] = float(v)
        else:
            raise ParameterError(f"unknown controller parameter {key!r}; known: "
                                 f"{sorted(set(groups) | {k for k in kinds if '[' not in k})} "
                                 f"or an FMU name such as 'm[2]'")
    for key, kind in kinds.items():
        if kind == "Real":
            p[key] = float(p[key])
        elif kind == "Integer":
            if isinstance(p[key], bool) or float(p[key]) != int(p[key]):
                raise ParameterError(f"parameter {key} must be an integer, got {p[key]!r}")
            p[key] = int(p[key])
        else:
            p[key] = bool(p[key])
    return p


def controller_variable_meta(n: int) -> dict:
    """``{name: (unit, description)}`` of every controller FMU variable for n links."""
    meta = {}
    for i in range(1, n + 1):
        what = ("measured absolute angle of link 1 from the upward vertical (pivot), CCW"
                if i == 1 else f"measured angle of link {i} relative to link {i - 1}, CCW")
        meta[f"q[{i}]"] = ("rad", what)
    for i in range(1, n + 1):
        meta[f"qd[{i}]"] = ("rad/s", f"measured time derivative of q[{i}]")
    for i in range(2, n + 1):
        meta[f"tau[{i}]"] = ("N.m", f"torque command for joint {i} at the current time for the "
                                    f"current inputs (direct feed-through)")
    for k in range(1, 5):
        meta[f"e[{k}]"] = (_XI_UNITS[k - 1], f"tracking error xi[{k}] - xi_r[{k}](t)")
    for k in range(1, 5):
        meta[f"xi[{k}]"] = (_XI_UNITS[k - 1], f"{_XI_WHAT[k - 1]} at the measured state")
    meta["V"] = ("1", "Lyapunov function V = e_hat' S e_hat of Theorem 3 (scaled error; "
                      "dimensionless by convention)")
    for i in range(1, n + 1):
        meta[f"q_ref[{i}]"] = ("rad", f"reference q[{i}] of the designed step at the current "
                                      f"time (frozen at T after the step)")
    for i in range(1, n + 1):
        meta[f"qd_ref[{i}]"] = ("rad/s", f"reference qd[{i}] at the current time (frozen at T)")
    for i in range(1, n + 1):
        meta[f"m[{i}]"] = ("kg", f"controller model: mass of link {i} (> 0)")
    for i in range(1, n + 1):
        meta[f"l[{i}]"] = ("m", f"controller model: length of link {i} (> 0)")
    for i in range(1, n + 1):
        meta[f"lc[{i}]"] = ("m", f"controller model: distance of the centre of mass of link {i} "
                                 f"from its proximal joint (>= 0)")
    for i in range(1, n + 1):
        meta[f"J[{i}]"] = ("kg.m2", f"controller model: inertia of link {i} about its centre of "
                                    f"mass (>= 0)")
    meta["g"] = ("m/s2", "controller model: gravitational acceleration (>= 0)")
    meta["ga_joint"] = (None, f"chain joint (2..{n}) used as the GA joint (the paper's q2); "
                              f"every other actuated joint follows a virtual constraint")
    meta["T"] = ("s", "step duration (> 0); after T the controller holds the end posture")
    meta["q1_start"] = ("rad", "pivot angle q[1] at the start of the step")
    meta["q1_end"] = ("rad", "pivot angle q[1] at the end of the step")
    meta["qga_start"] = ("rad", "GA-joint angle at the start of the step")
    meta["qga_end"] = ("rad", "GA-joint angle at the end of the step (differs from qga_start)")
    for j in range(2, n + 1):
        meta[f"k0[{j}]"] = ("rad", f"virtual constraint (63) of joint {j}: value at both ends of "
                                   f"the step (ignored for the GA joint)")
    for j in range(2, n + 1):
        meta[f"b[{j}]"] = ("rad", f"virtual constraint (63) of joint {j}: excursion at mid-step "
                                  f"(ignored for the GA joint)")
    for j in range(2, n + 1):
        meta[f"slope_start[{j}]"] = ("1", f"virtual constraint of joint {j}: slope "
                                                f"d phi/d q_ga at the start of the step (0: the "
                                                f"paper's (63); ignored for the GA joint)")
    for j in range(2, n + 1):
        meta[f"slope_end[{j}]"] = ("1", f"virtual constraint of joint {j}: slope "
                                              f"d phi/d q_ga at the end of the step (0: the "
                                              f"paper's (63); ignored for the GA joint)")
    for k in range(1, 5):
        meta[f"pole[{k}]"] = ("1/s", f"pole {k} of A_hat (real, < 0) for K_hat (Theorem 3)")
    meta["theta"] = ("1", "gain scale theta of Theorem 3 (>= 1), K = (K1 th^4, K2 th^3, K3 th^2, "
                          "K4 th); ignored when theta_from_proof")
    meta["theta_from_proof"] = (None, "use 1.01 x the proof's theta bound instead of theta "
                                      "(certified, very stiff)")
    meta["kp"] = ("1/s2", "PD gain kp of the constraint coordinates (> 0)")
    meta["kd"] = ("1/s", "PD gain kd of the constraint coordinates (> 0)")
    meta["hold_kp"] = ("1/s2", "PD gain of the posture hold after the step (> 0)")
    meta["hold_kd"] = ("1/s", "damping gain of the posture hold after the step (> 0)")
    meta["law"] = (None, "outer tracking law: 1 = sampled-data LQR designed for sample_period (default), "
                         "0 = the paper's Theorem 3 (w = K et, continuous-time design), 2 = the phase-indexed path "
                         "law (walking: the reference as a path in xi1)")
    meta["sample_period"] = ("s", "sample period the LQR is designed for: set it to the master's "
                                  "communication step (> 0, <= T)")
    meta["input_delay"] = (None, "0: the torque is applied at once (Gauss-Seidel); 1: one communication "
                                 "step late (Jacobi): the law runs on its one-step prediction and the "
                                 "outputs after the first step do not depend on the inputs")
    for i in range(1, n + 1):
        meta[f"lqr_angle[{i}]"] = ("rad", f"LQR weight scale of the q[{i}] error (Bryson: weight "
                                          f"1/scale^2; > 0)")
    for i in range(1, n + 1):
        meta[f"lqr_rate[{i}]"] = ("rad/s", f"LQR weight scale of the qd[{i}] error (> 0)")
    meta["lqr_w"] = ("N.m/s2", "LQR weight scale of the virtual input w = xi4' (> 0)")
    meta["lqr_terminal"] = ("1", "LQR terminal weight: the error at T counts lqr_terminal times the mean "
                                 "error along the step (>= 0)")
    for j in range(2, n + 1):
        meta[f"tau_max[{j}]"] = ("N.m", f"limit of |tau[{j}]| (saturation; 0 = no limit)")
    meta["lqr_mu"] = ("1", "LQR contact bound: friction ratio |F_x|/F_y the law keeps the controller model's "
                           "ground force on the stance foot within (level ground), by limiting w; 0 = no bound "
                           "(default 0.55; law 1 only)")
    meta["lqr_normal_min"] = ("N", "LQR contact bound: least vertical ground force on the stance foot (>= 0; "
                                   "default 10)")
    for k in range(1, 11):
        meta[f"xi3_shape[{k}]"] = (f"N.m/s{k + 1}", f"reference shape: coefficient of t^{k - 1} in S(t), xi3_r(t) = "
                                   f"xi3(0) + (xi3(T) - xi3(0)) t/T + t (T - t) S(t) (all 0: the paper's "
                                   f"pseudo-passive step, w_r = 0)")
    meta["phase_pole"] = ("1/s", "phase-indexed law (law 2): double pole of the path error y = xi3 - P(xi1) "
                                 "(> 0; default 20)")
    meta["blend_rate"] = ("1/s", "phase-indexed law (law 2): after a heel strike the path and constraint errors "
                                 "are steered to zero along a critically damped decay at this rate from their "
                                 "post-impact values, not at once (>= 0; 0: off; default 10)")
    meta["stride_gain"] = ("1", "phase-indexed law (law 2): step-to-step speed control; at each heel strike a bump "
                               "on the path moves the post-impact xi2^2/2 this fraction of the way to the zero "
                               "dynamics' fixed point (0: off, 1: dead-beat; default 0.8)")
    meta["correction_phase"] = ("1", "designed gait (law 3): after a heel strike off the gait (a slope or ground the "
                                     "law was not designed for, a push, a model error) the path and constraint "
                                     "errors are corrected to zero along the phase, by a quintic that matches their "
                                     "post-impact values and rates and ends at this fraction of the step (0: off, "
                                     "the default; a designed gait's gait.toml sets 0.5)")
    K = GAIT_COEFFS
    for k in range(1, K + 1):
        meta[f"gait_q1[{k}]"] = ("rad", f"designed gait (law 3): Bezier coefficient {k} of {K} of the pivot "
                                        f"angle q1(s) along the step's phase s in [0, 1] (first: the start, last: the "
                                        f"end)")
    for k in range(1, K + 1):
        meta[f"gait_qga[{k}]"] = ("rad", f"designed gait (law 3): Bezier coefficient {k} of {K} of the GA "
                                         f"joint's angle q_ga(s) (first: h0 at the start, last: hT at the end)")
    for j in range(2, n + 1):
        for k in range(1, K + 1):
            meta[f"gait_phi[{j},{k}]"] = ("rad", f"designed gait (law 3): Bezier coefficient {k} of {K} of the virtual "
                                                 f"constraint q[{j}] = phi_{j}(u), u = (q_ga - h0)/(hT - h0) "
                                                 f"(unused for the GA joint)")
    meta["gait_slope"] = ("rad", "designed gait (law 3): the ground slope the gait gait_* is designed for (+ downhill; "
                                 "default 0); with a gait set the law runs, in each step, the gait designed nearest "
                                 "to the slope measured at the step's start")
    meta["gait_set"] = (None, f"designed gait (law 3): number of further gaits gait_set_*[m, ...], m = 1..gait_set (0 "
                              f"to {GAIT_SET_MAX}; default 0: one gait). At each heel strike the law measures the "
                              f"ground's slope from its posture (the chord between the feet) and runs the gait "
                              f"designed nearest to it")
    for m in range(1, GAIT_SET_MAX + 1):
        meta[f"gait_set_slope[{m}]"] = ("rad", f"gait set (law 3): the slope gait {m} of the set is designed for (+ "
                                              f"downhill; used when gait_set >= {m})")
        for k in range(1, K + 1):
            meta[f"gait_set_q1[{m},{k}]"] = ("rad", f"gait set (law 3): gait {m}'s gait_q1[{k}]")
        for k in range(1, K + 1):
            meta[f"gait_set_qga[{m},{k}]"] = ("rad", f"gait set (law 3): gait {m}'s gait_qga[{k}]")
        for j in range(2, n + 1):
            for k in range(1, K + 1):
                meta[f"gait_set_phi[{m},{j},{k}]"] = ("rad", f"gait set (law 3): gait {m}'s gait_phi[{j},{k}]")
    meta["saturated"] = (None, "number of joints whose torque is clipped to tau_max at the current output")
    meta["steps"] = (None, "walking: the plant's heel strikes so far; when it grows the controller restarts its "
                           "step at t_impact (unconnected: one step, as without walking)")
    meta["t_impact"] = ("s", "walking: time of the plant's last heel strike")
    # measurement = 1: the sensor's angles, the observer (controller_fmu.observer, docs/sensor.md)
    for i in range(1, n + 1):
        meta[f"q_meas[{i}]"] = ("rad", f"measurement = 1: the sensor's measured angle q_meas[{i}] (quantized, noisy, "
                                       f"meas_delay points late); unused with measurement = 0")
    meta["measurement"] = (None, "0 (default): the law runs on the exact inputs q, qd; 1: on the measured angles "
                                 "q_meas alone, the rates estimated by the observer (q, qd unused)")
    meta["meas_delay"] = (None, "measurement = 1: the measurements' delay in communication points (the sensor's "
                                "delay; default 0)")
    meta["observer"] = (None, "measurement = 1: 0 (default) Kalman filter with the model's prediction, 1 alpha-beta "
                              "filter (a filtered differentiator, no model)")
    meta["obs_meas_std"] = ("rad", "measurement = 1: the observer's measurement noise std (default 4.5e-4: 4096 "
                                   "counts' quantization, 4.4e-4, and 1e-4 of noise)")
    meta["obs_accel_std"] = ("rad/s2", "measurement = 1: the observer's process noise, the std of the model's "
                                       "acceleration error (default 2)")
    return meta


def build_controller_fmu(n: int, output, **overrides) -> Path:
    """Build the n-link controller FMU and return its path.

    Parameters
    ----------
    n : int
        Number of links, >= 2 (defaults: ``scenario(n)`` for 2..5, ``generic_scenario(n)`` beyond).
    output : str or Path
        Destination ``.fmu`` file (parent directories are created).
    **overrides
        New parameter start values (see :func:`controller_start_values`).

    Returns
    -------
    Path

    Raises
    ------
    ParameterError
        Invalid n or parameter (named).
    DesignError
        The design of the given start values is infeasible (the message names the cause).
    FmuBuildError
        The FMU cannot be written or fails validation.
    """
    params = controller_start_values(n, **overrides)
    n = int(n)
    ctrl = design_controller(params, n)
    q0, qd0 = ctrl.reference(0.0)
    meta = controller_variable_meta(n)
    inputs = [f"q[{i}]" for i in range(1, n + 1)] + [f"qd[{i}]" for i in range(1, n + 1)]
    refs = [f"{w}[{i}]" for w in ("q_ref", "qd_ref") for i in range(1, n + 1)]
    outputs = ([f"tau[{i}]" for i in range(2, n + 1)] + [f"{w}[{k}]" for w in ("e", "xi")
                                                          for k in range(1, 5)] + ["V"] + refs
               + ["saturated"])
    pars = list(parameter_kinds(n))
    walk = ["steps", "t_impact"] + [f"q_meas[{i}]" for i in range(1, n + 1)]   # and the measured angles
    pars = pars + ["measurement", "meas_delay", "observer", "obs_meas_std", "obs_accel_std"]
    code = code_version()    # keys the design cache (controller_fmu.design_cache); the defaults' design ships
    return build_fmu(
        SLAVE_SOURCE, "ControllerSlave", output,
        bundled_packages=("controller_fmu", "plant_fmu"),
        config={"kind": "controller", "n": n, "parameters": params,
                "input_start": {"q": [float(v) for v in q0], "qd": [float(v) for v in qd0]},
                "design_code": code},
        resource_files={RESOURCE_FILE: dump_design(ctrl, design_key(params, n, code))},
        meta=meta,
        # walking: a heel strike (inputs steps, t_impact) restarts the step, so every output depends on them
        output_dependencies={o: (walk if o in refs else inputs + walk) for o in outputs},
        initial_unknown_dependencies={o: (pars + walk if o in refs else inputs + walk + pars) for o in outputs},
        model_name=f"ga_walker_controller_{n}link",
        description=(f"GA-embedding walking controller for a planar {n}-link chain: "
                     f"pseudo-passive step designed at initialization, Theorem 1/3 feedback, "
                     f"direct feed-through q, qd -> tau (ga-walker)"),
        default_experiment={"startTime": 0.0, "stopTime": float(params["T"]), "stepSize": 1e-3},
        extra_units=EXTRA_UNITS,
    )
