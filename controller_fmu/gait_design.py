"""The gait designer: hybrid-invariant GA gaits at a commanded speed and slope, inside a body's limits.

:func:`design_gait` chooses the free numbers of a :class:`~controller_fmu.gait.Gait` (the start posture,
the Bezier coefficients of the GA joint's and the pivot's curves and of every virtual constraint, and the
post-impact angular momentum) with scipy's SLSQP so that

* the step is **periodic at the commanded speed**: the hybrid zero dynamics' fixed point
  (:func:`~controller_fmu.gait.gait_profile`) walks at ``speed`` (an equality) and the post-impact
  momentum is the fixed point's (an equality);
* it is **hybrid invariant by construction**: the end posture is the start posture relabeled (both feet on
  the ground on the slope), and the first two Bezier coefficients of every curve are set from the heel
  strike of the curve's end (:meth:`plant_fmu.walking.Biped.impact_map`), so the impact maps the end of
  the step onto its start exactly;
* it stays inside **a body's limits** on a Chebyshev grid of the step: knees in front of their leg's
  hip-foot line, the swing foot above the ground and clear of it by ``clearance`` from 20 % to 80 % of the
  step, the ground force inside the friction cone with a normal force of at least ``normal_min`` M g, the
  heel strike's impulse inside the cone, every torque within ``(1 - torque_margin) tau_max``, and the
  slowest point of the step keeping half of the post-impact momentum (``zeta >= 0.25 zeta+``);
* at the **least cost of transport** ``sum_j int |tau_j qd_j| dt / (M g d)`` (smoothed as
  ``sqrt(x^2 + eps^2)`` for the gradient; the reported figure is the exact one).

The result (:class:`GaitDesign`) is checked on a finer grid, and its figures are those of the fine grid.
Designs are cached by their request (a JSON file per request below the ga-walker cache folder, ``gaits/``).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import time
import warnings
from collections import OrderedDict
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Dict, Optional

import numpy as np

from plant_fmu.mechanics import ParameterError, default_parameters
from plant_fmu.walking import Biped

from .gait import (Gait, GaitError, GaitProfile, chebyshev_grid, gait_profile, hybrid_invariance_error,
                   symmetric_posture)

__all__ = ["GaitRequest", "GaitDesign", "GaitDesignError", "design_gait", "store_design", "speed_range",
           "SLOPE_LIMIT", "DESIGN_VERSION"]

#: bumped when the design problem changes (part of the cache key)
DESIGN_VERSION = 1
#: largest |slope| [rad] a gait is designed for
SLOPE_LIMIT = 0.2
#: the design keeps the swing foot this much [m] above the requested clearance (room for the speed control)
CLEARANCE_MARGIN = 2.5e-3


#: the touchdown speed limit covers the last 10 % of the step's phase
TOUCHDOWN_PHASE = 0.9

#: ``near``'s default tolerances: 0.05 rad on the joints, 0.5 rad/s on the rates
NEAR_TOLERANCE = (0.05, 0.5)

#: the landing window covers the last 30 % of the step's phase
LANDING_PHASE = 0.7


class GaitDesignError(ValueError):
    """A design request is invalid (the message names the argument and its range)."""


def speed_range(leg_length: float):
    """``(v_min, v_max)`` [m/s] a gait may be designed for: Froude numbers ``v^2 / (g L)`` from 0.01 to
    0.25 (walking; above about 0.25 a walker with straight-ish legs leaves the ground)."""
    return math.sqrt(0.01 * 9.81 * leg_length), math.sqrt(0.25 * 9.81 * leg_length)


@dataclass(frozen=True)
class GaitRequest:
    """What a gait is designed for.

    Parameters
    ----------
    n : int
        Links (even, >= 2).
    speed : float
        Commanded speed [m/s] (horizontal, at the fixed point).
    slope : float
        Ground slope [rad], positive downhill (``|slope| <= 0.2``).
    clearance : float
        Swing-foot clearance [m] from 20 % to 80 % of the step (not used for n = 2: straight legs scuff).
    tau_max : float
        Torque limit [N m] of every joint (the design keeps ``torque_margin`` of it for the feedback).
    mu : float
        Friction coefficient of the ground force's cone (and of the heel strike's impulse).
    plant : dict
        The walker: ``m, l, lc, J`` (lists of n), ``g``, ``m_hip`` (the plant FMU's parameters); default the
        plant's default chain for n.
    normal_min : float
        Least normal ground force as a fraction of ``M g`` (default 0.2).
    torque_margin : float
        Fraction of ``tau_max`` left for the feedback (default 0.1: the gait's torques stay within 0.9 tau_max).
    knee_margin : float
        Least distance [m] of a knee in front of its leg's hip-foot line (default 5 mm).
    torque_jump : float or None
        Largest change [N m] of a motor's torque across the heel strike (the relabeled end against the start;
        default 10): a sampled controller holds the end's torque for up to one communication step after the
        strike, and an actuator cannot jump; None: no limit.
    torque_rate : float or None
        Largest rate [N m/s] of a torque along the step (default 3000: 3 N m per millisecond, a motor's bandwidth;
        it also bounds the half-step compensation of a sampled controller to 1.5 N m at h = 1 ms); None: no limit.
    degree : int
        Degree of the Bezier polynomials (default 6; the FMU stores them at degree 7, exactly).
    landing : float
        Height [m] of the landing window (default 0: none).  Wherever the swing foot is lower than this in the
        last 30 % of the step's phase, a heel strike there (ground higher than designed: an uphill the controller
        was not told, a raised foothold) must be valid: the ground pushes with at least 5 % of the impulse along
        its normal, inside ``mu``'s cone, and the trailing foot leaves the ground.  A late strike (lower ground)
        is the law's: past the gait's end it holds the GA joint.
    momentum_margin : float
        Least ``zeta = H^2/2`` along the step as a fraction of the post-impact one (default 0.25: the slowest
        point keeps half the angular momentum).  A backward push in early stance takes ``r x P`` of the momentum
        (2.9 kg m^2/s for 3 N s at the knee walker's hip); the walker gets over its foot only if what is left
        exceeds what the climb to mid-stance costs.
    touchdown_speed : float or None
        Largest speed [m/s] of the swing foot along the ground in the last 10 % of the step's phase (default None:
        no limit).  The least-work gait swings the foot in at twice the walking speed, so a heel strike on higher
        ground (the foot still moving along it) needs an impulse outside the friction cone; a limit retracts the
        swing leg before touch-down.
    path_curvature : float or None
        Largest ``|H''|`` [rad per rad^2] of the GA joint's path ``q_ga = H(xi1)`` over the phase ``xi1`` (default
        None: no limit).  The law's feedforward is ``H'' xi1'^2``: a walker that enters the step faster than the
        gait's pace (a push, a gait switched in, lower ground) gets that acceleration times the square of the
        ratio, so a sharp turn of the path (the least-work gait's hip reverses right after the strike, ``H''``
        about 120) makes every off-design step's torque spike.
    near : dict or None
        ``{"q": start posture, "qd": start rates, "tolerance": [rad, rad/s]}`` (default None): the gait's
        post-impact joint angles ``q[2..n]`` and rates within the tolerances (per joint; default
        :data:`NEAR_TOLERANCE`) of another gait's (the pivot angle ``q1`` is free: a slope turns it), so that the
        two are members of one family between which a walker can switch at a heel strike (a gait set over slopes);
        without it the optimizer may find a gait of another family for another slope (a straight stance knee on a
        downhill), and the step that switches starts far from it.
    """

    n: int = 4
    speed: float = 0.8
    slope: float = 0.0
    clearance: float = 0.02
    tau_max: float = 60.0
    mu: float = 0.6
    plant: dict = field(default=None)
    normal_min: float = 0.2
    torque_margin: float = 0.1
    knee_margin: float = 0.005
    degree: int = 6
    output: str = "qga"
    torque_jump: Optional[float] = 10.0
    torque_rate: Optional[float] = 3000.0
    samples: int = 51
    check_samples: int = 161
    max_iterations: int = 400
    landing: float = 0.0
    momentum_margin: float = 0.25
    touchdown_speed: Optional[float] = None
    path_curvature: Optional[float] = None
    near: Optional[dict] = None

    def __post_init__(self):
        n = self.n
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise GaitDesignError(f"links must be an integer, got {n!r}")
        if n < 2 or n % 2:
            raise GaitDesignError(f"links = {n}: a walker has two legs of equal length, so an even number "
                                  f"of links >= 2 (2: the compass gait, 4: the knee walker, 6, ...)")
        plant = dict(default_parameters(int(n)), m_hip=0.0) if self.plant is None else dict(self.plant)
        plant.setdefault("m_hip", 0.0)
        plant.setdefault("g", 9.81)
        missing = [k for k in ("m", "l", "lc", "J") if k not in plant]
        if missing:
            raise GaitDesignError(f"plant parameters missing: {missing}")
        try:
            biped = Biped(plant["m"], plant["l"], plant["lc"], plant["J"], plant["g"], m_hip=plant["m_hip"],
                          slope=0.0, mu=max(float(self.mu), 1e-9) if _num(self.mu) else 0.8)
        except (ParameterError, ValueError) as exc:
            raise GaitDesignError(f"plant: {exc}") from None
        if biped.n != n:
            raise GaitDesignError(f"plant has {biped.n} links, the request {n}")
        clean = {k: (list(map(float, v)) if isinstance(v, (list, tuple, np.ndarray)) else float(v))
                 for k, v in plant.items()}
        object.__setattr__(self, "plant", clean)
        object.__setattr__(self, "n", int(n))
        for name, lo, hi, unit in (("slope", -SLOPE_LIMIT, SLOPE_LIMIT, "rad"),
                                   ("clearance", 0.0, 0.2, "m"), ("tau_max", 1e-3, 1e4, "N m"),
                                   ("mu", 0.05, 2.0, ""), ("normal_min", 0.0, 0.9, "(fraction of M g)"),
                                   ("torque_margin", 0.0, 0.5, ""), ("knee_margin", 0.0, 0.1, "m"),
                                   ("landing", 0.0, 0.1, "m"), ("momentum_margin", 0.0, 0.95, "")):
            v = getattr(self, name)
            if not _num(v) or not lo <= float(v) <= hi:
                raise GaitDesignError(f"{name} = {v!r}{' ' + unit if unit else ''} is out of range: it must be a "
                                      f"number in [{lo:g}, {hi:g}]")
            object.__setattr__(self, name, float(v))
        lo, hi = speed_range(biped.leg_length)
        if not _num(self.speed) or not lo <= float(self.speed) <= hi:
            raise GaitDesignError(
                f"speed = {self.speed!r} m/s is out of range for legs of {biped.leg_length:g} m: walking "
                f"speeds are {lo:.2f}-{hi:.2f} m/s (Froude number v^2/(g L) from 0.01 to 0.25)")
        object.__setattr__(self, "speed", float(self.speed))
        if self.torque_rate is not None:
            if not _num(self.torque_rate) or not 0.0 < float(self.torque_rate) <= 1e7:
                raise GaitDesignError(f"torque_rate = {self.torque_rate!r} N m/s must be a number in (0, 1e7] or None")
            object.__setattr__(self, "torque_rate", float(self.torque_rate))
        if self.torque_jump is not None:
            if not _num(self.torque_jump) or not 0.0 < float(self.torque_jump) <= 1e4:
                raise GaitDesignError(f"torque_jump = {self.torque_jump!r} N m must be a number in (0, 1e4] or None")
            object.__setattr__(self, "torque_jump", float(self.torque_jump))
        if self.touchdown_speed is not None:
            if not _num(self.touchdown_speed) or not 0.0 <= float(self.touchdown_speed) <= 10.0:
                raise GaitDesignError(f"touchdown_speed = {self.touchdown_speed!r} m/s must be a number in [0, 10] "
                                      f"or None")
            object.__setattr__(self, "touchdown_speed", float(self.touchdown_speed))
        if self.path_curvature is not None:
            if not _num(self.path_curvature) or not 0.0 < float(self.path_curvature) <= 1e4:
                raise GaitDesignError(f"path_curvature = {self.path_curvature!r} rad per rad^2 must be a number in "
                                      f"(0, 1e4] or None")
            object.__setattr__(self, "path_curvature", float(self.path_curvature))
        if self.near is not None:
            try:
                nq = [float(v) for v in self.near["q"]]
                nqd = [float(v) for v in self.near["qd"]]
                tol = [float(v) for v in self.near.get("tolerance", NEAR_TOLERANCE)]
            except (KeyError, TypeError, ValueError):
                raise GaitDesignError(f"near = {self.near!r} must be a dict with the keys q, qd (the other gait's "
                                      f"start posture and rates, {n} numbers each) and optionally tolerance "
                                      f"[rad, rad/s]") from None
            if len(nq) != n or len(nqd) != n or len(tol) != 2 or not all(
                    math.isfinite(v) for v in nq + nqd + tol) or not min(tol) > 0:
                raise GaitDesignError(f"near: q and qd need {n} finite numbers each, tolerance two numbers > 0; got "
                                      f"{len(nq)}, {len(nqd)} and {tol}")
            object.__setattr__(self, "near", {"q": nq, "qd": nqd, "tolerance": tol})
        if self.output not in ("qga", "xi3"):
            raise GaitDesignError(f"output = {self.output!r} must be 'qga' (the GA joint's path) or 'xi3' "
                                  f"(the paper's linearization)")
        for name, lo, hi in (("degree", 3, 7), ("samples", 21, 201), ("check_samples", 41, 801),
                             ("max_iterations", 1, 100000)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise GaitDesignError(f"{name} = {v!r} must be an integer in [{lo}, {hi}]")

    def biped(self) -> Biped:
        p = self.plant
        return Biped(p["m"], p["l"], p["lc"], p["J"], p["g"], m_hip=p["m_hip"], slope=self.slope, mu=self.mu)

    def key(self, code: bool = True) -> str:
        """The cache key: the request and (``code=True``) the designer's sources, so that a changed designer
        designs anew; the shipped gaits are matched by the request alone (``code=False``; their test checks
        them against the current code)."""
        req = asdict(self)
        for name in ("path_curvature", "near"):      # (added later: the keys of the requests without them are kept)
            if req[name] is None:
                del req[name]
        body = {"version": DESIGN_VERSION, "request": req}
        if code:
            body["code"] = _designer_code()
        return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()[:24]


def _designer_code() -> str:
    """SHA-256 (16 hex digits) of the sources that a design depends on."""
    global _CODE
    if _CODE is None:
        h = hashlib.sha256()
        here = Path(__file__).parent
        for name in ("bezier.py", "gait.py", "gait_design.py", "gait_law.py", "gait_cli.py", "torque_map.py",
                     "walk.py", "runtime.py", "../plant_fmu/walking.py", "../plant_fmu/mechanics.py"):
            try:
                h.update((here / name).read_bytes())
            except OSError:
                pass
        _CODE = h.hexdigest()[:16]
    return _CODE


_CODE = None


def _num(v) -> bool:
    return isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) and math.isfinite(v)


# ---------------------------------------------------------------------------------- the problem

class _Problem:
    """The design vector, its decoding into a gait, the constraints and the objective."""

    def __init__(self, req: GaitRequest, samples: int):
        self.req = req
        self.biped = req.biped()
        b = self.biped
        self.n, self.k = b.n, b.k
        self.ga = b.k + 1
        self.joints = [j for j in range(2, b.n + 1) if j != self.ga]
        self.M = req.degree
        self.K = samples
        self.s, self.Q, self.D = chebyshev_grid(samples)
        ch = b.chain
        self.L = b.leg_length
        self.W = ch.total_mass * ch.g
        self.mscale = ch.total_mass * self.L ** 2
        self.zscale = self.mscale          # H+ = zscale x[-1]: of order M L^2 x 1 rad/s
        self.tau_lim = (1.0 - req.torque_margin) * req.tau_max
        self.eps = 0.002 * self.W * self.L       # smoothing of |power| [W] (0.24 W for the knee walker)
        M = self.M
        self.nx = 1 + len(self.joints) + 1 + 2 * (M - 2) + len(self.joints) * (M - 2) + 1
        self._memo = OrderedDict()
        self.evaluations = 0
        #: the torque-rate limit is added in a second stage, from the first stage's solution (continuation)
        self.with_rate = False

    # ---- the design vector
    def decode(self, x) -> Gait:
        M, n = self.M, self.n
        x = np.asarray(x, dtype=float)
        i = 0
        a = x[i]
        i += 1
        joints = {}
        for j in self.joints:
            joints[j] = x[i]
            i += 1
        q0, qT = symmetric_posture(self.biped, a, joints)
        g = self.ga - 1
        h0, hT = q0[g], qT[g]
        dh = hT - h0
        lc0 = x[i]
        i += 1
        gam = np.zeros(M + 1)
        bet = np.zeros(M + 1)
        gam[M] = 1.0
        bet[0], bet[M] = q0[0], qT[0]
        gam[2:M] = x[i:i + M - 2]
        i += M - 2
        bet[2:M] = x[i:i + M - 2]
        i += M - 2
        alpha = {}
        for j in self.joints:
            al = np.zeros(M + 1)
            al[0], al[M] = q0[j - 1], qT[j - 1]
            al[2:M] = x[i:i + M - 2]
            i += M - 2
            alpha[j] = al
        # the end's direction (per unit phase rate) and its heel strike
        u1 = M * (gam[M] - gam[M - 1])
        sT = np.zeros(n)
        sT[0] = M * (bet[M] - bet[M - 1])
        sT[g] = dh * u1
        for j in self.joints:
            al = alpha[j]
            sT[j - 1] = M * (al[M] - al[M - 1]) * u1
        imp = self.biped.impact_map(qT)
        self._impact = imp
        v = imp[0] @ sT
        ud = v[g] / dh
        # hybrid invariance: the start's tangent is the post-impact rate
        for j in self.joints:
            alpha[j][1] = alpha[j][0] + (v[j - 1] / ud) / M
        c0 = math.exp(min(max(lc0, -5.0), 5.0)) * abs(qT[0] - q0[0]) / max(abs(v[0]), 1e-9)
        bet[1] = bet[0] + c0 * v[0] / M
        gam[1] = c0 * ud / M
        return Gait(tuple(bet), tuple(h0 + dh * gam), {j: tuple(a) for j, a in alpha.items()}, self.ga)

    def zeta(self, x) -> float:
        return 0.5 * (self.zscale * x[-1]) ** 2

    def evaluate(self, x):
        """``(gait, profile)`` of the design vector (remembered for the last few vectors: SLSQP asks for the
        objective, the inequalities and the equalities at the same points of its finite differences)."""
        key = np.asarray(x, dtype=float).tobytes()
        hit = self._memo.get(key)
        if hit is not None:
            self._memo.move_to_end(key)
            return hit
        self.evaluations += 1
        with np.errstate(all="ignore"):
            gait = self.decode(x)
            pr = gait_profile(gait, self.biped, zeta_plus=self.zeta(x), samples=self.K, impact=self._impact)
        self._memo[key] = (gait, pr)
        while len(self._memo) > 4 * self.nx + 8:
            self._memo.popitem(last=False)
        return gait, pr

    def bounds(self):
        M, nj = self.M, len(self.joints)
        return ([(0.08, 0.7)] + [(-1.2, 1.2)] * nj + [(-2.0, 2.0)] + [(-0.3, 1.3)] * (M - 2)
                + [(-1.2, 1.2)] * (M - 2) + [(-2.5, 2.5)] * (nj * (M - 2)) + [(0.05, 10.0)])

    # ---- objective and constraints
    def cost(self, x) -> float:
        _, pr = self.evaluate(x)
        pw = np.sqrt((pr.tau * pr.qd[:, 1:]) ** 2 + self.eps ** 2).sum(axis=1)
        work = self.Q[-1] @ (pw / pr.sdot)
        v = float(work / (self.W * pr.step_length))
        return v if math.isfinite(v) else 1e3

    def groups(self, x, fine: Optional[GaitProfile] = None) -> Dict[str, np.ndarray]:
        """Each limit as an array that is >= 0 where the limit holds (scaled to be of order 1)."""
        req = self.req
        gait, pr = self.evaluate(x) if fine is None else (None, fine)
        if gait is None:
            gait = self.evaluate(x)[0]
        out = {}
        d = pr.delta
        out["impact keeps momentum"] = np.array([0.98 - d, d - 0.2])
        out["step gains momentum"] = np.array([pr.gain / self.mscale * 10.0])
        # (0.01 above the request, with room for the grid)
        out["momentum margin"] = (pr.zeta - (req.momentum_margin + 0.01) * pr.zeta_plus) / pr.zeta_plus
        out["phase monotone"] = -pr.m / self.mscale - 0.02
        tf = pr.t / pr.period
        # the clearance from 19 % to 81 % of the step (the 20-80 % of the request with room for the grid), and a
        # quarter of it from 12 % to 88 %, rising linearly from the strikes (the trailing foot lifts off at once)
        ramp = np.maximum(np.clip((tf - 0.12) / 0.07, 0.0, 1.0) * np.clip((0.88 - tf) / 0.07, 0.0, 1.0),
                          0.25 * np.clip(tf / 0.12, 0.0, 1.0) * np.clip((1.0 - tf) / 0.12, 0.0, 1.0))
        if self.n >= 4:
            cl = max(req.clearance, 1e-3)
            # 2.5 mm above the request: a walk through the FMUs reproduces the design to about 0.1 mm, and its speed
            # control (the bump on the path) lowers the swing foot by up to 2 mm while it corrects a 4 % error
            out["clearance"] = (pr.foot_height[1:-1] - (req.clearance + CLEARANCE_MARGIN) * ramp[1:-1]) / cl
            out["knee"] = (pr.knee_offset - req.knee_margin).ravel() / 0.05
        out["lift-off"] = np.array([pr.foot_velocity[0] / 0.1])
        out["torque"] = (self.tau_lim - np.abs(pr.tau)).ravel() / req.tau_max
        if req.torque_rate is not None and self.with_rate:
            # the motors' bandwidth; it also bounds what a sampled controller's half-step compensation adds
            rate = (self.D @ pr.tau) * pr.sdot[:, None]
            out["torque rate"] = (req.torque_rate - np.abs(rate)).ravel() / req.torque_rate
        if req.torque_jump is not None:
            # the motors' torques just before and just after the heel strike (the relabeled end against the start):
            # a sampled controller applies the end's torque for up to one communication step after the strike
            end = pr.tau[-1]
            jump = pr.tau[0] + end[::-1]                 # tau'_j = -tau_{n+2-j}: start - relabeled end
            out["torque jump"] = (req.torque_jump - np.abs(jump)) / req.tau_max
        if req.landing > 0 and self.n >= 4:
            out["landing window"] = self._landing(pr)
        if req.touchdown_speed is not None:
            out["touchdown speed"] = self._touchdown(pr)
        if req.path_curvature is not None:
            out["path curvature"] = (req.path_curvature - np.abs(self._path_curvature(pr))) / req.path_curvature
        if req.near is not None:
            tq, tqd = req.near["tolerance"]
            # the joints (not the pivot angle q1, which a slope turns with the ground) and the rates
            out["near"] = np.concatenate([(tq - np.abs(pr.q[0][1:] - req.near["q"][1:])) / tq,
                                          (tqd - np.abs(pr.qd[0] - req.near["qd"])) / tqd])
        out["normal force"] = (pr.grf_normal - req.normal_min * self.W) / self.W
        # 2 % inside the cone on the grid: the check on the fine grid then holds (the sharpest force changes,
        # right after the heel strike, fall between the points of a coarse grid)
        out["friction"] = (0.98 * req.mu * pr.grf_normal - np.abs(pr.grf_tangential)) / self.W
        sc = abs(pr.impulse_normal) + abs(pr.impulse_tangential) + 1e-9
        out["impact impulse"] = np.array([pr.impulse_normal / sc,
                                          (req.mu * pr.impulse_normal - abs(pr.impulse_tangential)) / sc])
        slopes = [abs(len(a) - 1) * abs(a[1] - a[0]) for a in gait.phi.values()]
        if slopes:
            out["start slopes"] = (8.0 - np.array(slopes)) / 8.0
        u = pr.extras["u"]
        out["GA joint range"] = np.concatenate([u + 0.2, 1.2 - u])
        out["joints above ground"] = (pr.joint_heights.ravel() - 0.05) / self.L
        # the GA embedding's regularity: det B > 0 of (35) (the torque map), and for the paper's xi3 output
        # det J < 0 too (the GA joint moves xi3 at a fixed phase)
        reg = [pr.extras["detB"] / self.mscale - 0.005]
        if req.output == "xi3":
            reg.append(-pr.extras["detJ"] / self.W / self.L - 0.02)
        out["GA regularity"] = np.concatenate(reg)
        return out

    def _landing(self, pr) -> np.ndarray:
        """The landing window's limits at the grid's points in the last 30 % of the phase (>= 0 where they hold;
        a point higher than the window satisfies them by its height)."""
        req = self.req
        b = self.biped
        nrm, tng = b.normal, b.tangent
        out = []
        for i in np.nonzero(np.asarray(pr.s) >= LANDING_PHASE)[0][:-1]:
            slack = max(0.0, float(pr.foot_height[i]) - req.landing) / req.landing * 4.0
            _, Lam, V = b.impact_map(pr.q[i])
            lam = Lam @ pr.qd[i]
            ln, lt = float(lam @ nrm), float(lam @ tng)
            sc = abs(ln) + abs(lt) + 1e-9
            vn = float((V @ pr.qd[i]) @ nrm)
            out += [ln / sc - 0.05 + slack, (req.mu * ln - abs(lt)) / sc + slack, vn / 0.1 + slack]
        return np.array(out)

    def _touchdown(self, pr) -> np.ndarray:
        """The swing foot's speed along the ground in the last 10 % of the phase against ``touchdown_speed`` (>= 0
        where it holds)."""
        b = self.biped
        vmax = self.req.touchdown_speed
        out = []
        for i in np.nonzero(np.asarray(pr.s) >= TOUCHDOWN_PHASE)[0]:
            _, v = b.foot(pr.q[i], pr.qd[i])
            out.append((vmax - abs(float(v @ b.tangent))) / max(vmax, 0.1))
        return np.array(out)

    def _path_curvature(self, pr) -> np.ndarray:
        """``H''(xi1)`` of the GA joint's path on the grid: ``xi1' = D[0, :] q' / D[0, 0]`` (the GA's phase rate,
        ``H / dbar11``), ``H' = q_ga' / xi1'``, ``H'' = (H')' / xi1'`` (primes along the phase ``s``)."""
        ch = self.biped.chain
        qs = pr.qd / pr.sdot[:, None]
        x1s = np.empty(qs.shape[0])
        for i in range(qs.shape[0]):
            Dm = ch.mass_matrix(pr.q[i])
            x1s[i] = Dm[0] @ qs[i] / Dm[0, 0]
        H1 = qs[:, self.ga - 1] / x1s
        return (self.D @ H1) / x1s

    def inequalities(self, x) -> np.ndarray:
        v = np.concatenate(list(self.groups(x).values()))
        return np.where(np.isfinite(v), v, -1e3)

    def equalities(self, x) -> np.ndarray:
        _, pr = self.evaluate(x)
        v = np.array([(pr.speed - self.req.speed) / self.req.speed, pr.periodicity])
        return np.where(np.isfinite(v), v, 1e3)

    # ---- starts
    def starts(self, count: int = 3):
        """Initial guesses, the ``count`` least infeasible of a small family: hip openings, knee bends (the
        human way, the swing knees flexing at mid-step), the GA joint arriving at its end angle or overshooting
        it (swing-leg retraction), the curves linear between the ends and the constraints flat at the step's
        end (still knees at the heel strike: the post-impact rates, hence the start slopes, stay moderate)."""
        k, M = self.k, self.M
        L = self.L
        base_a = min(0.45, max(0.15, 0.28 * self.req.speed / math.sqrt(9.81 * L) / 0.32))
        nj = len(self.joints)
        i_gam = 1 + nj + 1
        cands = []
        for a_fac in (1.0, 1.3, 0.85):
            for bend, flex in ((0.1, 0.5), (0.05, 0.35), (0.15, 0.6)):
                for gm1 in (0.6, 1.2):
                    a = base_a * a_fac
                    joints = {}
                    for j in self.joints:
                        joints[j] = bend / max(1, k - 1) if j <= k else -2.0 * bend / max(1, k - 1)
                    x = [a] + [joints[j] for j in self.joints] + [0.0]
                    gam = np.arange(M + 1) / M
                    x += list(gam[2:M])
                    q0, qT = symmetric_posture(self.biped, a, joints)
                    bet = q0[0] + (qT[0] - q0[0]) * gam
                    x += list(bet[2:M])
                    for j in self.joints:
                        lin = q0[j - 1] + (qT[j - 1] - q0[j - 1]) * gam
                        if j > self.ga:
                            lin = lin - flex / max(1, k - 1) * np.sin(np.pi * gam)
                        lin[M - 1] = lin[M]
                        x += list(lin[2:M])
                    x.append(0.4)
                    x = np.array(x, dtype=float)
                    x[i_gam + M - 3] = gm1
                    try:
                        viol = -min(0.0, float(np.min(self.inequalities(x))))
                    except (ArithmeticError, ValueError, np.linalg.LinAlgError):
                        continue
                    cands.append((viol if math.isfinite(viol) else math.inf, len(cands), x))
        cands.sort(key=lambda c: (c[0], c[1]))
        return [c[2] for c in cands[:count]]


# ---------------------------------------------------------------------------------- the result

@dataclass
class GaitDesign:
    """A designed gait (like scipy's ``OptimizeResult``: ``status`` and ``message``).

    Attributes
    ----------
    status : int
        0: every limit met; 1: the best point found violates a limit (``binding`` names it, ``violations``
        says by how much); 2: the optimizer found no periodic gait at all.
    message : str
    request : GaitRequest
    gait : Gait or None
    figures : dict
        ``design.json``'s figures (see :meth:`summary`).
    binding : list of str
        The limits that are active at the design (within 1e-4 of their bound).
    violations : dict
        Limit -> the worst violation in the limit's own units (empty when ``status == 0``).
    """

    status: int
    message: str
    request: GaitRequest
    gait: Optional[Gait]
    figures: dict
    binding: list
    violations: dict
    elapsed: float = 0.0
    iterations: int = 0
    evaluations: int = 0
    cached: bool = False

    @property
    def success(self) -> bool:
        return self.status == 0

    def summary(self) -> dict:
        """The JSON-able summary (``design.json``)."""
        out = {"status": self.status, "message": self.message, "request": asdict(self.request)}
        out.update(self.figures)
        out.update(binding=self.binding, violations=self.violations, design_time=self.elapsed,
                   iterations=self.iterations, evaluations=self.evaluations,
                   gait=None if self.gait is None else self.gait.to_dict())
        return out

    @classmethod
    def from_summary(cls, d: dict, cached: bool = True) -> "GaitDesign":
        req = GaitRequest(**d["request"])
        skip = {"status", "message", "request", "binding", "violations", "design_time", "iterations",
                "evaluations", "gait"}
        figs = {k: v for k, v in d.items() if k not in skip}
        gait = None if d.get("gait") is None else Gait.from_dict(d["gait"])
        return cls(int(d["status"]), d["message"], req, gait, figs, list(d["binding"]), dict(d["violations"]),
                   float(d["design_time"]), int(d["iterations"]), int(d["evaluations"]), cached)


def _figures(prob: _Problem, gait: Gait, fine) -> dict:
    req = prob.req
    hi = hybrid_invariance_error(gait, prob.biped)
    sd = fine.sdot
    tf = fine.t / fine.period
    mid = (tf >= 0.2) & (tf <= 0.8)
    inner = slice(1, -1)
    ratio = np.abs(fine.grf_tangential) / np.maximum(fine.grf_normal, 1e-9)
    return {
        "speed": fine.speed, "step_period": fine.period, "step_length": fine.step_length,
        "step_dx": fine.step_dx, "cost_of_transport": fine.cost_of_transport, "work_per_step": fine.work,
        "max_abs_eigenvalue": None,            # the closed loop's (filled in by the caller that measures it)
        "zero_dynamics_eigenvalue": fine.eigenvalue, "delta": fine.delta,
        "margin": fine.margin, "min_momentum_ratio": math.sqrt(max(fine.margin, 0.0)),
        "momentum_plus": float(fine.momentum[0]), "momentum_minus": float(fine.momentum[-1]),
        "min_clearance": float(np.min(fine.foot_height[mid])) if prob.n >= 4 else None,
        "min_foot_height": float(np.min(fine.foot_height[inner])),
        "min_knee_offset": float(np.min(fine.knee_offset)) if fine.knee_offset.size else None,
        "peak_torque": float(np.max(np.abs(fine.tau))),
        "peak_torque_per_joint": np.max(np.abs(fine.tau), axis=0).tolist(),
        "max_friction_ratio": float(max(np.max(ratio), abs(fine.impulse_tangential) / max(fine.impulse_normal, 1e-12))),
        "min_normal_force": float(np.min(fine.grf_normal)),
        "impact_friction_ratio": abs(fine.impulse_tangential) / max(fine.impulse_normal, 1e-12),
        "hybrid_invariance_error": {"angle": hi["angle"], "rate": hi["rate"] * float(abs(sd[-1]))},
        "start_posture": fine.q[0].tolist(), "start_rates": fine.qd[0].tolist(),
        "slope": req.slope,
        "torque_jump": float(np.max(np.abs(fine.tau[0] + fine.tau[-1][::-1]))),
        "peak_torque_rate": float(np.max(np.abs((chebyshev_grid(fine.s.size)[2] @ fine.tau) * fine.sdot[:, None]))),
    }


def _violations(prob: _Problem, gait: Gait, fine) -> dict:
    """The limits the design breaks, in their own units."""
    req = prob.req
    out = {}
    tau = float(np.max(np.abs(fine.tau)))
    if tau > req.tau_max * (1 + 1e-6):
        out["torque"] = f"peak {tau:.1f} N m > tau_max {req.tau_max:g} N m"
    if prob.n >= 4:
        tf = fine.t / fine.period
        mid = (tf >= 0.2) & (tf <= 0.8)
        c = float(np.min(fine.foot_height[mid]))
        if c < req.clearance - 1e-4:
            out["clearance"] = (f"swing foot {c * 1e3:.1f} mm above the ground at its lowest from 20 % to 80 % of the "
                                f"step < {req.clearance * 1e3:g} mm")
        kn = float(np.min(fine.knee_offset))
        if kn < -1e-4:
            out["knee"] = f"a knee {-kn * 1e3:.1f} mm behind its leg's hip-foot line"
    lo = float(np.min(fine.foot_height[1:-1]))
    if prob.n >= 4 and lo < 0:
        out["ground"] = f"swing foot {-lo * 1e3:.1f} mm below the ground"
    fr = float(np.max(np.abs(fine.grf_tangential) / np.maximum(fine.grf_normal, 1e-9)))
    if fr > req.mu + 1e-4:
        out["friction"] = f"friction ratio {fr:.3f} > mu {req.mu:g}"
    fn = float(np.min(fine.grf_normal))
    if fn < req.normal_min * prob.W - 1e-3:
        out["normal force"] = f"normal force {fn:.1f} N < {req.normal_min:g} M g = {req.normal_min * prob.W:.1f} N"
    if fine.margin < req.momentum_margin - 1e-4:
        out["momentum margin"] = (f"the slowest point keeps {math.sqrt(max(fine.margin, 0)):.2f} of the "
                                  f"post-impact momentum < 0.5")
    if req.landing > 0 and prob.n >= 4:
        w = prob._landing(fine)
        if w.size and float(np.min(w)) < -1e-3:
            out["landing window"] = (f"a heel strike up to {req.landing * 1e3:g} mm higher than designed is not valid "
                                     f"everywhere in the last 30 % of the step "
                                     f"(worst scaled margin {float(np.min(w)):.2f})")
    if abs(fine.speed - req.speed) > 0.02 * req.speed:
        out["speed"] = f"speed {fine.speed:.3f} m/s against {req.speed:g} m/s"
    return out


def _worst_groups(prob: _Problem, x) -> str:
    """The limits the optimizer's last point breaks most, worst first (scaled violations, as the optimizer saw
    them): where a request is out of reach, the limit that binds."""
    g = prob.groups(x)
    bad = sorted(((float(np.min(v)), k) for k, v in g.items() if v.size and float(np.min(v)) < -1e-6))
    eq = prob.equalities(x)
    parts = [f"{k} (by {-v:.3g} of its scale)" for v, k in bad[:3]]
    if abs(eq[0]) > 1e-4:
        parts.append(f"speed {100 * eq[0]:+.1f} % off")
    if abs(eq[1]) > 1e-4:
        parts.append(f"periodicity {eq[1]:+.2g}")
    return "the best point breaks " + ", ".join(parts) if parts else ""


def _cache_dir() -> Path:
    env = os.environ.get("GA_WALKER_CACHE")
    root = Path(env).expanduser() if env else Path.home() / ".cache" / "ga-walker"
    return root / "gaits"


def _cache_enabled() -> bool:
    return os.environ.get("GA_WALKER_DESIGN_CACHE", "1").strip().lower() not in ("0", "off", "no", "false")


def design_gait(request: GaitRequest = None, progress: Callable[[str], None] = None, cache: bool = True,
                time_budget: float = 110.0, warm_start=None, **kwargs) -> GaitDesign:
    """Design a gait (see the module docstring).

    Parameters
    ----------
    request : GaitRequest, optional
        What to design for; or give its fields as keywords (``design_gait(n=4, speed=0.8)``).
    progress : callable(str), optional
        Called with a line of progress (the start, each improvement, the check).
    cache : bool
        Look the request up in (and store it into) the cache folder's ``gaits/`` (default True).
    time_budget : float
        Stop starting new initial guesses after this many seconds [s].
    warm_start : sequence, optional
        Design vectors (``design.json``'s ``design_vector``, of another speed or slope of the same walker) tried first:
        a continuation along speeds finds the neighbouring optimum where rough starts may not.

    Raises
    ------
    GaitDesignError
        An invalid request (names the argument).
    """
    req = request if request is not None else GaitRequest(**kwargs)
    if request is not None and kwargs:
        req = replace(req, **kwargs)
    say = progress or (lambda msg: None)
    if cache:
        found = _known_design(req, say)
        if found is not None:
            return found
    t0 = time.perf_counter()
    prob = _Problem(req, req.samples)
    say(f"gait design: n = {req.n}, speed {req.speed:g} m/s, slope {req.slope:g} rad, clearance "
        f"{req.clearance:g} m, tau_max {req.tau_max:g} N m, mu {req.mu:g}; {prob.nx} free numbers, SLSQP")
    x, iters = _search(prob, req, warm_start, time_budget, say, t0)
    d = _outcome(prob, req, x, t0, iters)
    say(f"gait design: failed ({d.message})" if d.status == 2 else f"gait design: {d.message} ({d.elapsed:.1f} s)")
    if cache and d.status != 2:
        store_design(d)
    return d


def _known_design(req: GaitRequest, say) -> Optional[GaitDesign]:
    """The design of ``req`` from the shipped gaits or the cache folder, or None."""
    from .gait_library import library_gaits
    for name, d in library_gaits().items():
        try:
            if GaitRequest(**d["request"]).key(code=False) == req.key(code=False):
                say(f"gait design: the shipped gait {name!r} (controller_fmu/gaits/{name}.json)")
                return GaitDesign.from_summary(d, cached=True)
        except (GaitDesignError, KeyError, TypeError):
            continue
    key = req.key()
    path = _cache_dir() / f"gait-{key}.json"
    if _cache_enabled() and path.is_file():
        try:
            d = json.loads(path.read_text())
            if d.get("key") == key:
                say(f"gait design: from the cache ({path})")
                return GaitDesign.from_summary(d["design"], cached=True)
        except (OSError, ValueError, KeyError, TypeError, GaitError):
            pass
    return None


def _solve(prob: "_Problem", req: GaitRequest, x0, label: str, say, t0: float):
    """One SLSQP run from ``x0``: ``(x, largest violation, cost, iterations)``; progress every 25 iterations."""
    from scipy.optimize import minimize
    count = [0]

    def cb(xk):
        count[0] += 1
        if count[0] % 25 == 0:
            viol = -min(0.0, float(np.min(prob.inequalities(xk))))
            eq = float(np.max(np.abs(prob.equalities(xk))))
            say(f"  {label}: iteration {count[0]}, cost of transport {prob.cost(xk):.4f}, "
                f"largest violation {max(viol, eq):.2e}")

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = minimize(prob.cost, x0, method="SLSQP", bounds=prob.bounds(), callback=cb,
                       constraints=[{"type": "ineq", "fun": prob.inequalities},
                                    {"type": "eq", "fun": prob.equalities}],
                       options=dict(maxiter=req.max_iterations, ftol=1e-10))
    x = res.x
    viol = max(-min(0.0, float(np.min(prob.inequalities(x)))), float(np.max(np.abs(prob.equalities(x)))))
    c = prob.cost(x)
    say(f"  {label}: {res.message.strip().rstrip('.').lower()} after {res.nit} iterations: cost of "
        f"transport {c:.4f}, largest violation {viol:.2e} ({time.perf_counter() - t0:.1f} s)")
    return x, viol, c, int(res.nit)


def _search(prob: "_Problem", req: GaitRequest, warm_start, time_budget: float, say, t0: float):
    """The best design vector over the starts (the warm starts first, within the time budget), then, with a
    torque-rate limit, from the two best first-stage solutions; ``(x, iterations)``."""
    stage1 = []
    extra = []
    iters = 0
    for v in (warm_start or []):
        v = np.asarray(v, dtype=float)
        if v.shape == (prob.nx,) and np.all(np.isfinite(v)):
            lo, hi = np.array(prob.bounds()).T
            extra.append(np.clip(v, lo, hi))
    for i, x0 in enumerate(extra + prob.starts(), 1):
        if i > 1 and time.perf_counter() - t0 > time_budget * 0.35:
            break
        x, viol, c, nit = _solve(prob, req, x0, f"start {i}", say, t0)
        iters += nit
        stage1.append((viol > 1e-6, c if viol <= 1e-6 else viol, x))
    stage1.sort(key=lambda r: r[:2])
    if req.torque_rate is None:
        return stage1[0][2], iters
    # the torque-rate limit from the best first-stage solutions (a narrow feasible set is found from inside
    # the good basin, not from a rough start)
    best = None
    prob.with_rate = True
    prob._memo.clear()
    for i, (_, _, x1) in enumerate(stage1[:2], 1):
        if i > 1 and time.perf_counter() - t0 > time_budget * 0.7:
            break
        x, viol, c, nit = _solve(prob, req, x1, f"with the torque-rate limit, from solution {i}", say, t0)
        iters += nit
        cand = (viol > 1e-6, c if viol <= 1e-6 else viol, x)
        if best is None or cand[:2] < best[:2]:
            best = cand
    return best[2], iters


def _outcome(prob: "_Problem", req: GaitRequest, x, t0: float, iters: int) -> GaitDesign:
    """The design of the vector ``x`` checked on the fine grid: status 0 (inside every limit), 1 (breaks some)
    or 2 (not periodic: what it breaks at its own post-impact momentum, and the closest limits); its time
    counted from ``t0``."""
    gait = prob.decode(x)
    fine = gait_profile(gait, prob.biped, samples=req.check_samples)
    elapsed = time.perf_counter() - t0
    if not fine.exists:
        at = gait_profile(gait, prob.biped, zeta_plus=prob.zeta(x), samples=req.check_samples)
        viol = {"periodic": fine.message}
        viol.update(_violations(prob, gait, at))
        worst = _worst_groups(prob, x)
        if worst:
            viol["closest"] = worst
        msg = "no periodic gait found inside the limits: " + "; ".join(f"{k}: {v}" for k, v in viol.items())
        return GaitDesign(2, msg, req, gait, {}, [], viol, elapsed, iters, prob.evaluations)
    figs = _figures(prob, gait, fine)
    figs["design_vector"] = [float(v) for v in x]
    viol = _violations(prob, gait, fine)
    groups = prob.groups(x)
    binding = sorted(k for k, v in groups.items() if v.size and float(np.min(v)) < 1e-4)
    if viol:
        status = 1
        msg = "the best gait found breaks " + "; ".join(f"{k}: {v}" for k, v in viol.items())
    else:
        status = 0
        msg = (f"gait found: {figs['speed']:.3f} m/s, step {figs['step_length']:.3f} m in "
               f"{figs['step_period']:.3f} s, cost of transport {figs['cost_of_transport']:.3f}, peak torque "
               f"{figs['peak_torque']:.1f} N m" + (f"; binding: {', '.join(binding)}" if binding else ""))
    return GaitDesign(status, msg, req, gait, figs, binding, viol, elapsed, iters, prob.evaluations)


def store_design(design: GaitDesign) -> Optional[Path]:
    """Write ``design`` into the cache folder (``gaits/gait-<key>.json``; atomic) unless the cache is off."""
    if not _cache_enabled():
        return None
    key = design.request.key()
    path = _cache_dir() / f"gait-{key}.json"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".gait-", suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump({"key": key, "design": design.summary()}, f, indent=1)
        os.replace(tmp, path)
        return path
    except OSError:
        return None
