"""Is the reference step periodic through the heel strike?  The mismatch at the impact and the design
that minimizes it.

A walking gait repeats when the state just after a heel strike (relabeled: the new stance leg first)
equals the reference's start.  For a symmetric step (the end posture, relabeled, is the start
posture) the angles match by construction (:func:`symmetry_error`), so what is left is the joint
*rates*: the ``n`` entries of ``qd+ - qd_ref(0)`` (:func:`impact_mismatch`), with ``qd+`` the
plastic impact (:meth:`plant_fmu.walking.Biped.impact`) of the reference's end state.

What the embedding imposes (docs/walking.md, "Periodic through the impact"):

* the pseudo-passive reference (``w_r = 0``) moves the centre of mass horizontally at a constant
  speed, so a periodic reference needs ``x_com'`` unchanged by the impact: a **vertical** heel-strike
  impulse (``Lambda_x = 0``);
* the angular momentum about the new stance foot is conserved through the impact, so
  ``xi2(0) = xi2(T) - L M y_com'(T)`` (``L`` the step length): the step must gain, between start and
  end, the momentum the impact takes away, which fixes where the centre of mass is at the start;
* the constraint joints' rates after the impact lie on the manifold only if the constraints' start
  slopes are ``phi_j'(h0) = qd_j+ / qd_ga+`` (:func:`consistent_start_slopes`, the hybrid-zero-dynamics
  condition on the constraints).

:func:`closest_periodic_step` searches the step's free numbers (by least squares, every trial a full
controller design) for the smallest mismatch; :func:`mismatch_map` tabulates the mismatch over a grid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Mapping, Sequence

import numpy as np

from plant_fmu.mechanics import LinkChain
from plant_fmu.walking import Biped, relabel

from .constraints import Poly63
from .controller import GAController
from .reference import DesignError, StepSpec, XiProfile

__all__ = ["ImpactMismatch", "impact_mismatch", "symmetry_error", "biped_of", "symmetric_step",
           "consistent_start_slopes", "mismatch_map", "closest_periodic_step", "PeriodicSearch",
           "symmetric_knee_step", "DEFAULT_NUMBERS", "PeriodicProfile", "periodic_profile",
           "ZeroDynamicsGait", "zero_dynamics_gait"]


def biped_of(chain: LinkChain, m_hip: float = 0.0, slope: float = 0.0, mu: float = 0.8) -> Biped:
    """The walking plant's model of a (symmetric) chain."""
    p = chain.parameters()
    return Biped(p["m"], p["l"], p["lc"], p["J"], p["g"], m_hip=m_hip, slope=slope, mu=mu)


def symmetric_step(T: float, q1_0: float, hip_half: float, n: int = 4) -> StepSpec:
    """The step whose end posture, relabeled, is its start posture, for constraint values that are
    antisymmetric between the legs (``k0`` of joint ``j`` = ``-k0`` of joint ``n + 2 - j``): hip
    ``pi - a -> pi + a`` and ``q1: q1_0 -> q1_0 - a`` (``a = hip_half``).  Then the relabeled end has
    ``q1' = theta_n(T) + pi = q1_0`` and the swing foot is at the height of the stance foot at T."""
    return StepSpec(T=T, q1_0=q1_0, q1_T=q1_0 - hip_half, qga_0=math.pi - hip_half,
                    qga_T=math.pi + hip_half)


def symmetry_error(ctrl: GAController) -> float:
    """``max |relabel(q_ref(T)) - q_ref(0)|`` [rad] (0 for a symmetric step)."""
    q0, _ = ctrl.reference(0.0)
    qT, qdT = ctrl.reference(ctrl.T)
    qr, _ = relabel(qT, qdT, ctrl.n // 2)
    return float(np.max(np.abs(qr - q0)))


@dataclass
class ImpactMismatch:
    """The reference's end state through the heel strike, against its start.

    Attributes
    ----------
    dq, dqd : ndarray (n,)
        ``q+ - q_ref(0)`` [rad] and ``qd+ - qd_ref(0)`` [rad/s].
    angular_momentum : (float, float)
        About the stance foot: after the impact (new foot) and at the reference's start [kg m^2/s].
    com_velocity_x : (float, float)
        Horizontal centre-of-mass velocity after the impact and at the start [m/s].
    impulse : ndarray (2,)
        The ground's impulse on the striking foot [N s] (world frame).
    manifold_rate_error : ndarray (n - 2,)
        ``qd_j+ - phi_j'(h0) qd_ga+`` of every constraint joint: how far the post-impact rates are
        off the constraint manifold [rad/s].
    step_length : float
        [m].
    """

    dq: np.ndarray
    dqd: np.ndarray
    angular_momentum: tuple
    com_velocity_x: tuple
    impulse: np.ndarray
    manifold_rate_error: np.ndarray
    step_length: float
    impact: object

    @property
    def rate_residual(self) -> float:
        """``max |qd+ - qd_ref(0)|`` [rad/s]: 0 on a periodic reference."""
        return float(np.max(np.abs(self.dqd)))


def _com_velocity_x(chain: LinkChain, q, qd) -> float:
    eps = 1e-6
    cp = chain.com_positions(np.asarray(q) + eps * np.asarray(qd))
    cm = chain.com_positions(np.asarray(q) - eps * np.asarray(qd))
    return float(chain.m @ (cp - cm)[:, 0] / (2 * eps) / chain.total_mass)


def impact_mismatch(ctrl: GAController, biped: Biped = None) -> ImpactMismatch:
    """The heel strike of the reference's end state, compared with the reference's start.

    Raises
    ------
    plant_fmu.walking.ImpactError
        If the impact itself is invalid (the ground would pull, the foot would slip).
    """
    biped = biped_of(ctrl.chain) if biped is None else biped
    q0, qd0 = ctrl.reference(0.0)
    qT, qdT = ctrl.reference(ctrl.T)
    imp = biped.impact(qT, qdT)
    co = ctrl.coords
    g = co.g
    dphi = co.cset(float(imp.q_plus[g]))[1]
    man = imp.qd_plus[co.r] - dphi * imp.qd_plus[g]
    H = (biped.angular_momentum(imp.q_plus, imp.qd_plus, (0.0, 0.0)),
         biped.angular_momentum(q0, qd0, (0.0, 0.0)))
    vx = (_com_velocity_x(biped.chain, imp.q_plus, imp.qd_plus), _com_velocity_x(biped.chain, q0, qd0))
    return ImpactMismatch(imp.q_plus - q0, imp.qd_plus - qd0, H, vx, np.array(imp.impulse),
                          np.asarray(man, dtype=float), float(imp.new_stance_foot[0]), imp)


def consistent_start_slopes(chain: LinkChain, ga_joint: int, constraints: Mapping[int, Poly63],
                            step: StepSpec, biped: Biped = None, iterations: int = 40,
                            tol: float = 1e-9, **controller_options):
    """Start slopes ``phi_j'(h0)`` that put the post-impact rates on the constraint manifold.

    The post-impact rates depend on the slopes (through the reference), so the condition
    ``phi_j'(h0) = qd_j+ / qd_ga+`` is solved by a damped fixed-point iteration (half steps).

    Returns
    -------
    constraints : dict joint -> Poly63 with the slopes set
    ctrl : GAController of the last design
    mismatch : ImpactMismatch there

    Raises
    ------
    DesignError
        A design along the way is infeasible, or the iteration does not settle (the message
        gives the last change).
    """
    biped = biped_of(chain) if biped is None else biped
    cons = {j: c for j, c in constraints.items()}
    change = math.inf
    for _ in range(iterations):
        ctrl = GAController(chain, ga_joint, cons, step, **controller_options)
        mm = impact_mismatch(ctrl, biped)
        co = ctrl.coords
        w = mm.impact.qd_plus
        if abs(w[co.g]) < 1e-9:
            raise DesignError("the GA joint does not move just after the impact: no start slopes "
                              "put the constraint joints on the manifold")
        new = {}
        change = 0.0
        for j in co.r:
            target = float(w[j] / w[co.g])
            c = cons[j + 1]
            change = max(change, abs(target - c.s0))
            new[j + 1] = replace(c, s0=0.5 * (c.s0 + target))
        if change < tol:
            return cons, ctrl, mm
        cons = new
    raise DesignError(f"the start slopes did not settle in {iterations} iterations (last change "
                      f"{change:.3g} rad/rad)")


def mismatch_map(chain: LinkChain, ga_joint: int, constraints: Mapping[int, Poly63],
                 T_values: Sequence[float], q1_values: Sequence[float], hip_half_values: Sequence[float],
                 biped: Biped = None, **controller_options) -> list:
    """The impact mismatch over a grid of symmetric steps (:func:`symmetric_step`).

    Returns a list of dicts ``{T, q1_0, hip_half, status, message, rate_residual, dqd,
    H_plus, H_start, vx_plus, vx_start, impulse, step_length}``; an infeasible design or an invalid
    impact is a row with ``status`` ``"design"`` / ``"impact"`` and its message, never an exception.
    """
    biped = biped_of(chain) if biped is None else biped
    rows = []
    for T in T_values:
        for q10 in q1_values:
            for a in hip_half_values:
                row = dict(T=float(T), q1_0=float(q10), hip_half=float(a))
                try:
                    ctrl = GAController(chain, ga_joint, constraints, symmetric_step(T, q10, a, chain.n),
                                   **controller_options)
                    mm = impact_mismatch(ctrl, biped)
                except (ValueError, ArithmeticError) as exc:
                    kind = "impact" if type(exc).__name__ == "ImpactError" else "design"
                    row.update(status=kind, message=str(exc))
                    rows.append(row)
                    continue
                row.update(status="ok", message="", rate_residual=mm.rate_residual,
                           dqd=mm.dqd.tolist(), H_plus=mm.angular_momentum[0],
                           H_start=mm.angular_momentum[1], vx_plus=mm.com_velocity_x[0],
                           vx_start=mm.com_velocity_x[1], impulse=mm.impulse.tolist(),
                           step_length=mm.step_length)
                rows.append(row)
    return rows


#: the default scenario's step as the numbers of :func:`symmetric_knee_step`
DEFAULT_NUMBERS = dict(T=0.5, q1_0=0.3, hip_half=0.5, k2=-0.1, b2=0.1, b4=0.2, s2=0.0, s4=0.0, e2=0.0,
                       e4=0.0)


def symmetric_knee_step(T, q1_0, hip_half, k2, b2, b4, s2=0.0, s4=0.0, e2=0.0, e4=0.0):
    """``(StepSpec, constraints)`` of a symmetric 4-link knee-walker step: hip ``pi -+ a``, stance knee
    ``Poly63(k2, b2, s0=s2, sT=e2)``, swing knee ``Poly63(-k2, b4, s0=s4, sT=e4)``."""
    step = symmetric_step(T, q1_0, hip_half, 4)
    return step, {2: Poly63(k2, b2, s0=s2, sT=e2), 4: Poly63(-k2, b4, s0=s4, sT=e4)}


@dataclass
class PeriodicSearch:
    """Outcome of :func:`closest_periodic_step`: the best design found and its mismatch."""

    x: np.ndarray
    names: tuple
    residual: np.ndarray
    step: StepSpec
    constraints: dict
    evaluations: int
    message: str

    @property
    def rate_residual(self) -> float:
        return float(np.max(np.abs(self.residual[:-1])))


def closest_periodic_step(chain: LinkChain, x0: Mapping[str, float], bounds: Mapping[str, tuple],
                          fixed: Mapping[str, float] = None, clearance: float = 0.005,
                          max_evaluations: int = 400, **controller_options) -> PeriodicSearch:
    """Least squares over the free numbers of a symmetric 4-link step for ``qd+ = qd_ref(0)``.

    The numbers (names): ``T``, ``q1_0``, ``hip_half`` (the step), ``k2`` (stance knee end value;
    the swing knee's is ``-k2``), ``b2``, ``b4`` (mid-step excursions), ``s2``, ``s4`` (start slopes),
    ``e2``, ``e4`` (end slopes).  ``x0`` gives the free ones and their start values, ``fixed`` the
    others (defaults: the default scenario's).  Every trial is a full :class:`GAController` design;
    an infeasible one costs a large residual.  A swing foot lower than ``clearance`` [m] on
    ``[0.05 T, 0.95 T]`` is penalized.  The residual is ``(qd+ - qd_ref(0), 10 x clearance
    shortfall)``.
    """
    from scipy.optimize import least_squares

    base = dict(DEFAULT_NUMBERS)
    base.update(fixed or {})
    names = tuple(x0)
    unknown = set(names) - set(base)
    if unknown:
        raise ValueError(f"unknown design numbers {sorted(unknown)}; known: {sorted(base)}")
    biped = biped_of(chain)
    n = chain.n
    if n != 4:
        raise ValueError(f"closest_periodic_step is written for the 4-link knee walker, got n = {n}")

    def build(x):
        d = dict(base)
        d.update(zip(names, (float(v) for v in x)))
        return symmetric_knee_step(**d)

    count = [0]

    def resid(x):
        count[0] += 1
        try:
            step, cons = build(x)
            ctrl = GAController(chain, 3, cons, step, **controller_options)
            mm = impact_mismatch(ctrl, biped)
            short = max(0.0, clearance - ctrl.report().foot_clearance)
        except (ValueError, ArithmeticError):
            return np.full(n + 1, 3.0)
        return np.concatenate([mm.dqd, [10.0 * short]])

    lo = [bounds[k][0] for k in names]
    hi = [bounds[k][1] for k in names]
    sol = least_squares(resid, np.array([x0[k] for k in names], dtype=float), bounds=(lo, hi),
                        diff_step=1e-6, xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=max_evaluations)
    step, cons = build(sol.x)
    return PeriodicSearch(sol.x, names, resid(sol.x), step, cons, count[0], sol.message)


# ------------------------------------------------------------------ the periodic walking step

@dataclass
class PeriodicProfile:
    """Outcome of :func:`periodic_profile`.

    Attributes
    ----------
    profile : XiProfile
        ``xi3_r(t) = xi3_0 + xi4_0 t + c2 t^2 + c3 t^3`` and ``xi2_r`` from ``xi2_0``: the reference's
        virtual input ``w_r = 2 c2 + 6 c3 t`` is linear in time.
    constraints : dict
        The constraints (as given).
    residual : ndarray (3,)
        ``(xi1(T) - xi1_T [rad], xi2+ - xi2(0) [kg m^2/s], xi4+ - xi4(0) [N m/s])``: the end condition,
        and the impact of the reference's end state against its start.
    dqd : ndarray (n,)
        ``qd+ - qd_ref(0)`` [rad/s]: the impact of the reference's end state against its start (the
        constraint joints' rates are not matched: docs/walking.md).
    evaluations : int
    message : str
    """

    profile: XiProfile
    constraints: dict
    residual: np.ndarray
    dqd: np.ndarray
    evaluations: int
    message: str

    @property
    def max_residual(self) -> float:
        return float(np.max(np.abs(self.residual)))


def periodic_profile(chain: LinkChain, ga_joint: int, constraints: Mapping[int, object],
                     step: StepSpec, biped: Biped = None, guess=None, rtol: float = 1e-12,
                     tol: float = 1e-9) -> PeriodicProfile:
    """The reference of a symmetric step that is periodic through the heel strike in the GA's ``xi``.

    With ``w_r = 0`` one number (``xi2(0)``) is free and the end condition takes it; the impact then
    leaves another angular momentum and another centre-of-mass speed than the step starts with.  A
    virtual input linear in time, ``w_r = 2 c2 + 6 c3 t``, adds what periodicity needs: the unknowns
    ``(xi2(0), xi4(0), c3)`` (``c2`` follows from ``xi3(T)``, the end posture's gravity torque) solve,
    by Powell's hybrid method (``scipy.optimize.root``), the three equations

    * ``xi1(T) = xi1_T``: the step ends at its end posture (``xi3(T)`` holds by construction);
    * ``xi2+ = xi2(0)``: the angular momentum about the new stance foot (on the constraint manifold)
      after the impact of the reference's end state is the reference's start;
    * ``xi4+ = xi4(0)``: likewise the rate of the gravity torque (``xi4 = -M g x_com'``).

    The step must be symmetric (:func:`symmetric_step` with antisymmetric constraint values): then
    the post-impact angles are the start angles.  The constraint joints' post-impact rates are left
    off the manifold (start slopes cannot match them here: docs/walking.md), so this reference is
    periodic for the GA's ``xi`` but not for the walker, whose real angular momentum the knees carry.

    Parameters
    ----------
    chain, ga_joint, constraints, step
        As for :class:`GAController`.
    biped : Biped, optional
        The impact model (default :func:`biped_of` ``(chain)``, flat ground).
    guess : sequence of 3 floats, optional
        ``(xi2(0), xi4(0), c3)``; default the pseudo-passive step's ``xi2(0)``, ``xi4`` and 0.

    Raises
    ------
    DesignError
        No periodic profile found (the message gives the residual reached).
    """
    from scipy.optimize import root

    from plant_fmu.walking import ImpactError

    from .controller import embedding
    from .reference import _rhs, design_reference, integrate_profile

    biped = biped_of(chain) if biped is None else biped
    co, _, lin = embedding(chain, ga_joint, constraints, step)
    g = co.g
    T = float(step.T)
    xi3_0 = -lin.fast.gravity1(step.q1_0, step.qga_0)[0]
    xi3_T = -lin.fast.gravity1(step.q1_T, step.qga_T)[0]
    xi1_T = step.q1_T + lin.F(step.qga_T)
    if guess is None:
        ref0 = design_reference(lin, step)
        guess = (ref0.xi2_0, ref0.xi4, 0.0)
    guess = np.asarray(guess, dtype=float)
    if guess.shape != (3,) or not np.all(np.isfinite(guess)):
        raise ValueError(f"guess must be 3 finite numbers (xi2(0), xi4(0), c3), got {guess!r}")
    scale = np.array([1.0, max(1.0, abs(guess[0])), max(1.0, abs(guess[1]))])
    count = [0]

    def profile(x):
        xi2_0, xi4_0, c3 = (float(v) for v in x)
        c2 = (xi3_T - xi3_0 - xi4_0 * T - c3 * T ** 3) / T ** 2
        return XiProfile(xi2_0, (xi3_0, xi4_0, c2, c3))

    def impact_of(x):
        prof = profile(x)
        sol = integrate_profile(lin, step, prof, rtol, dense=False)
        if sol.status != 0 or sol.t[-1] < T:
            raise DesignError(f"the reference became singular at t = {sol.t[-1]:.4g} s")
        y = sol.y[:, -1]
        d = _rhs(T, y, lin, prof)
        q, qd = co.embed(y[0], y[1], d[0], d[1])
        return y, biped.impact(q, qd), prof

    def resid(x):
        count[0] += 1
        try:
            y, imp, prof = impact_of(x)
        except (DesignError, ImpactError, ArithmeticError, ValueError):
            return np.full(3, 1e3)
        xp = lin.xi(imp.q_plus[0], imp.q_plus[g], imp.qd_plus[0], imp.qd_plus[g])
        return np.array([y[2] - xi1_T, xp[1] - prof.xi2_0, xp[3] - prof.xi4(0.0)]) / scale

    sol = root(resid, guess, method="hybr", tol=1e-14, options={"xtol": 1e-14, "maxfev": 400})
    r = resid(sol.x) * scale
    if not np.max(np.abs(r)) <= tol * max(1.0, float(np.max(np.abs(sol.x)))):
        raise DesignError(f"no periodic reference found for this step: the residual (xi1(T), xi2+, xi4+) "
                          f"reached {np.round(r, 6).tolist()} after {count[0]} integrations ({sol.message}); "
                          f"change T, the step angles or the constraints")
    y, imp, prof = impact_of(sol.x)
    d = _rhs(0.0, np.array([step.q1_0, step.qga_0, 0.0]), lin, prof)
    _, qd0 = co.embed(step.q1_0, step.qga_0, d[0], d[1])
    return PeriodicProfile(prof, dict(constraints), r, imp.qd_plus - qd0, count[0], str(sol.message))


# ------------------------------------------------------------------ the path's own gait

@dataclass
class ZeroDynamicsGait:
    """The gait a path-following law walks (:func:`zero_dynamics_gait`).

    Attributes
    ----------
    delta : float
        ``H+ / H-``: the fraction of the angular momentum about the stance foot that the heel strike
        at the path's end keeps (about the new stance foot; the knees' post-impact rates included).
    gain : float
        ``Delta V = (xi2(T)^2 - xi2(0)^2) / 2`` along the path [kg^2 m^4/s^2]: what a step adds to
        ``xi2^2 / 2``, the same for every speed.
    dip : float
        ``min (xi2(t)^2 - xi2(0)^2) / 2`` along the path (<= 0).
    xi2_plus : float
        The fixed point's post-impact angular momentum [kg m^2/s] (nan if there is none).
    margin : float
        ``xi2_plus^2 + 2 dip``: > 0 when the walker at the fixed point passes over its stance foot.
    eigenvalue : float
        ``delta^2``: the step-to-step map of ``xi2+^2 / 2`` is affine with this slope.
    """

    delta: float
    gain: float
    dip: float
    xi2_plus: float
    margin: float
    eigenvalue: float

    @property
    def exists(self) -> bool:
        return math.isfinite(self.xi2_plus) and self.margin > 0


def zero_dynamics_gait(ctrl: GAController, biped: Biped = None, samples: int = 401) -> ZeroDynamicsGait:
    """The periodic gait of the reference's path under a path-following law (the phase-indexed law).

    Along the path the angular momentum about the stance foot obeys ``d(xi2^2/2)/d xi1 = xi3 dbar11``,
    a function of the path alone, so a step changes ``xi2^2 / 2`` by the same ``Delta V`` at any
    speed; the heel strike then scales ``xi2`` by ``delta``.  The post-impact values repeat when
    ``xi2+^2 = delta^2 (xi2+^2 + 2 Delta V)``, i.e. ``xi2+^2 = 2 Delta V delta^2 / (1 - delta^2)``, and
    the map's slope is ``delta^2`` (the hybrid zero dynamics; Westervelt, Grizzle and Chevallereau,
    ch. 6).  An independent prediction of what the closed loop does (tests/test_walk_design.py)."""
    biped = biped_of(ctrl.chain) if biped is None else biped
    T = ctrl.T
    t = np.linspace(0.0, T, samples)
    x2 = np.array([ctrl.ref.xi2(v) for v in t])
    V = 0.5 * x2 ** 2 - 0.5 * x2[0] ** 2
    qT, qdT = ctrl.reference(T)
    imp = biped.impact(qT, qdT)
    Hp = biped.angular_momentum(imp.q_plus, imp.qd_plus, (0.0, 0.0))
    delta = float(Hp / x2[-1])
    gain = float(V[-1])
    dip = float(V.min())
    if 0.0 < delta < 1.0 and gain > 0.0:
        h2 = 2.0 * gain * delta ** 2 / (1.0 - delta ** 2)
        xs = math.copysign(math.sqrt(h2), x2[0])
        margin = h2 + 2.0 * dip
    else:
        xs, margin = math.nan, -math.inf
    return ZeroDynamicsGait(delta, gain, dip, xs, margin, delta ** 2)
