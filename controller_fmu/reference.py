"""The reference step: the pseudo-passive step (55) and steps with a virtual input.

A reference is ``xi2..xi4`` in closed form (:class:`XiProfile`: ``xi3_r(t)`` a polynomial, ``xi2_r`` its
integral, ``w_r = xi3_r''``) and ``(qbar1, qbar2, xi1)`` integrated along it.  :func:`design_reference`
finds ``xi2(0)`` for a given ``xi3`` shape (:func:`shape_coefficients`; none: the paper's (55) below);
:func:`reference_from_profile` takes a whole profile designed elsewhere
(:func:`controller_fmu.periodic.periodic_profile`).

With ``w_r = 0`` (docs/paper_notes.md §5):

    xi4_r = (xi3(T) - xi3(0)) / T                       (constant)
    xi3_r(t) = xi3(0) + xi4_r t                         (linear: x_com moves at constant speed)
    xi2_r(t) = xi2(0) + xi3(0) t + xi4_r t^2 / 2
    xi1_r' = xi2_r / dbar11(qbar2)

and the one free number ``xi2(0)`` (the initial angular momentum) is found so that
``xi1_r(T) = xi1(q1(T), q_ga(T))``.  Instead of inverting ``(xi1, xi3) -> qbar`` pointwise,
``(qbar1, qbar2)`` itself is integrated,

    J(qbar) qbar_dot = (xi2_r(t) / dbar11(qbar2), xi4_r),

with ``solve_ivp`` (DOP853, rtol 1e-12), so that continuity selects the right pre-image
(docs/paper_notes.md §9).  ``xi2(0)`` is bracketed by a scan (an estimate from a constant-``dbar11``
model, then geometrically growing steps towards the root) and refined by ``scipy.optimize.brentq``.
If no sign change is found, :class:`NoBracketError` says so and what to change.

:class:`ChebTable` holds Chebyshev fits on ``[0, T]`` of many columns at once, for fast run-time
evaluation and exact differentiation of the series.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import chebyshev as C
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from .linearization import PartialLinearization, cheb_coefficients

__all__ = ["DesignError", "NoBracketError", "StepSpec", "ChebTable", "Reference", "XiProfile",
           "design_reference", "integrate_profile", "reference_from_profile", "shape_coefficients"]


class DesignError(ValueError):
    """The controller design is infeasible; the message names the condition, value and time."""


class NoBracketError(DesignError):
    """No initial angular momentum xi2(0) makes the pseudo-passive step end where it must."""


@dataclass(frozen=True)
class StepSpec:
    """One step: duration and the end angles of the pivot and the GA joint.

    Parameters
    ----------
    T : float
        Step duration [s] (> 0).
    q1_0, q1_T : float
        Pivot angle q1 at the start and at the end [rad].
    qga_0, qga_T : float
        GA-joint angle at the start and at the end [rad] (must differ).
    """

    T: float
    q1_0: float
    q1_T: float
    qga_0: float
    qga_T: float

    def __post_init__(self):
        for name in ("T", "q1_0", "q1_T", "qga_0", "qga_T"):
            v = getattr(self, name)
            try:
                ok = math.isfinite(float(v))
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise DesignError(f"StepSpec.{name} must be a finite number, got {v!r}")
        if self.T <= 0:
            raise DesignError(f"StepSpec.T = {self.T} s must be > 0")
        if self.qga_0 == self.qga_T:
            raise DesignError(f"StepSpec: qga_0 and qga_T must differ (both {self.qga_0} rad)")


class ChebTable:
    """Chebyshev fits of several columns on ``[0, T]``.

    Parameters
    ----------
    T : float
    coef : ndarray, shape (degree + 1, ncols)
    """

    def __init__(self, T: float, coef: np.ndarray):
        self.T = float(T)
        self.coef = np.ascontiguousarray(coef)
        self.k = np.arange(self.coef.shape[0], dtype=float)

    @staticmethod
    def nodes(T: float, count: int) -> np.ndarray:
        """Chebyshev points of the first kind mapped to ``[0, T]`` (increasing)."""
        x = -np.cos(np.pi * (np.arange(count) + 0.5) / count)
        return 0.5 * T * (x + 1.0)

    @classmethod
    def fit(cls, T: float, t_nodes: np.ndarray, values: np.ndarray, degree: int) -> "ChebTable":
        """Fit of ``values (len(t_nodes), ncols)`` sampled at the Chebyshev points
        :meth:`nodes` ``(T, len(t_nodes))``: the interpolant's coefficients by the discrete
        orthogonality of the Chebyshev polynomials (a cosine transform, no linear solve),
        truncated to ``degree`` (which is then also the discrete least-squares fit)."""
        coef = cheb_coefficients(2.0 * np.asarray(t_nodes, dtype=float) / T - 1.0,
                                 np.asarray(values, dtype=float), degree)
        return cls(T, coef)

    def derivative(self, m: int = 1) -> "ChebTable":
        """Table of the m-th time derivatives (the differentiated series)."""
        return ChebTable(self.T, C.chebder(self.coef, m, scl=2.0 / self.T))

    def __call__(self, t: float) -> np.ndarray:
        """All columns at scalar ``t`` (clamped to ``[0, T]``), shape (ncols,)."""
        x = 2.0 * t / self.T - 1.0
        x = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
        return np.cos(self.k * math.acos(x)) @ self.coef

    def many(self, t) -> np.ndarray:
        """All columns at the times ``t`` (array), shape (len(t), ncols)."""
        x = np.clip(2.0 * np.asarray(t, dtype=float) / self.T - 1.0, -1.0, 1.0)
        return C.chebval(x, self.coef).T if self.coef.ndim == 2 else C.chebval(x, self.coef)


class Reference:
    """A designed reference step (built by :func:`design_reference`, the pseudo-passive step, or
    :func:`reference_from_profile`).

    Attributes
    ----------
    step : StepSpec
    profile : XiProfile
        ``xi2..xi4`` and ``w_r`` in closed form.
    xi2_0, xi3_0, xi4 : float
        Initial angular momentum, initial xi3 and xi4 at the start (constant for the
        pseudo-passive step).
    passive : bool
        ``w_r = 0`` along the step.
    xi1_0, xi1_T : float
        xi1 at the start (0 by the lower limit of F plus q1(0)) and the target at T.
    sol : OdeSolution
        Dense solution of ``y = (qbar1, qbar2, xi1)`` on ``[0, T]``.
    end_error : float
        ``max(|qbar1(T) - q1(T)|, |qbar2(T) - q_ga(T)|)`` [rad].
    evaluations : int
        Number of trajectory integrations used by the design.
    """

    def __init__(self, lin, step, profile, xi1_0, xi1_T, sol, evaluations):
        self.lin = lin
        self.step = step
        self.T = step.T
        self.profile = profile
        self.xi2_0, self.xi3_0, self.xi4 = profile.xi2_0, profile.c3[0], profile.c4[0]
        self.passive = profile.passive
        self.xi1_0, self.xi1_T = xi1_0, xi1_T
        self.sol = sol
        self.evaluations = evaluations
        y = sol(self.T)
        self.end_error = max(abs(y[0] - step.q1_T), abs(y[1] - step.qga_T))

    def xi2(self, t):
        return self.profile.xi2(t)

    def xi3(self, t):
        return self.profile.xi3(t)

    def xi4_at(self, t):
        return self.profile.xi4(t)

    def w(self, t):
        """``w_r(t)`` [N m/s^2]."""
        return self.profile.w(t)

    def qbar(self, t):
        """``(qbar1, qbar2, qbar1_dot, qbar2_dot)`` of the reference at ``t`` (dense output)."""
        y = self.sol(t)
        d = _rhs(t, y, self.lin, self.profile)
        return y[0], y[1], d[0], d[1]

    def xi(self, t):
        """``xi_r(t)`` (4,): xi1 from the integrated state, xi2..xi4 analytic."""
        x2, x3, x4, _ = self.profile.values(t)
        return np.array([self.sol(t)[2], x2, x3, x4])


def _horner(c, t):
    v = 0.0
    for a in reversed(c):
        v = v * t + a
    return v


class XiProfile:
    """The reference's ``xi2..xi4`` and ``w_r`` in closed form: ``xi3_r(t)`` is a polynomial, ``xi2_r``
    its integral from ``xi2_0``, ``xi4_r = xi3_r'`` and ``w_r = xi4_r'``.

    Parameters
    ----------
    xi2_0 : float
        Initial angular momentum about the stance foot [kg m^2/s].
    xi3 : sequence of float
        Coefficients of ``xi3_r(t)`` in ascending powers of ``t`` [N m, N m/s, ...].  Two entries
        ``(xi3_0, xi4)`` are the pseudo-passive step (``w_r = 0``).
    """

    def __init__(self, xi2_0: float, xi3):
        c3 = [float(v) for v in xi3]
        if not c3 or not all(map(math.isfinite, c3 + [float(xi2_0)])):
            raise DesignError(f"XiProfile: xi2_0 = {xi2_0!r} and the xi3 coefficients {xi3!r} must be "
                              f"finite (at least one coefficient)")
        if len(c3) == 1:
            c3.append(0.0)
        self.xi2_0 = float(xi2_0)
        self.c3 = c3
        self.c2 = [self.xi2_0] + [a / (i + 1) for i, a in enumerate(c3)]
        self.c4 = [i * c3[i] for i in range(1, len(c3))]
        self.cw = [i * self.c4[i] for i in range(1, len(self.c4))] or [0.0]
        self.passive = all(v == 0.0 for v in self.cw)

    def xi2(self, t):
        return _horner(self.c2, t)

    def xi3(self, t):
        return _horner(self.c3, t)

    def xi4(self, t):
        return _horner(self.c4, t)

    def w(self, t):
        """``w_r(t) = xi4_r'(t)`` [N m/s^2] (0 for the pseudo-passive step)."""
        return _horner(self.cw, t)

    def values(self, t):
        """``(xi2, xi3, xi4, w)`` at ``t``."""
        return _horner(self.c2, t), _horner(self.c3, t), _horner(self.c4, t), _horner(self.cw, t)

    def to_dict(self) -> dict:
        return {"xi2_0": self.xi2_0, "xi3": list(self.c3)}


def _rhs(t, y, lin, prof):
    d11, d12, _, grad = lin.fast.first_row(y[0], y[1])
    f = d12 / d11
    det = -grad[1] + f * grad[0]
    x1d = _horner(prof.c2, t) / d11
    xi4 = _horner(prof.c4, t)
    return np.array([(-grad[1] * x1d - f * xi4) / det, (grad[0] * x1d + xi4) / det, x1d])


def _events(lin):
    fast = lin.fast
    h_lo, h_hi = lin.domain

    def det_event(t, y, *a):
        d11, d12, _, grad = fast.first_row(y[0], y[1])
        return -grad[1] + d12 / d11 * grad[0]
    det_event.terminal = True

    def dom_event(t, y, *a):
        return (y[1] - h_lo) * (h_hi - y[1])
    dom_event.terminal = True
    return det_event, dom_event


def integrate_profile(lin: PartialLinearization, step: StepSpec, prof: XiProfile,
                      rtol: float = 1e-12, dense: bool = True):
    """Integrate ``(qbar1, qbar2, xi1)`` of the reference with the given ``xi2..xi4`` profile from the
    step's start on ``[0, T]`` (``solve_ivp`` DOP853, ``rtol = atol``): the OdeResult (``status != 0``
    when it became singular or left the constraints' domain)."""
    y0 = np.array([step.q1_0, step.qga_0, step.q1_0 + lin.F(step.qga_0)])
    return solve_ivp(_rhs, (0.0, step.T), y0, method="DOP853", rtol=rtol, atol=rtol,
                     args=(lin, prof), events=_events(lin), dense_output=dense)


def reference_from_profile(lin: PartialLinearization, step: StepSpec, prof: XiProfile,
                           rtol: float = 1e-12, end_tol: float = 1e-8) -> "Reference":
    """The reference of a given ``xi`` profile (no search): for a profile designed elsewhere (the
    periodic walking step, :func:`controller_fmu.periodic.periodic_profile`).

    Raises
    ------
    DesignError
        The integration failed, or the step ends more than ``end_tol`` rad from its end angles.
    """
    xi3_0 = -lin.fast.gravity1(step.q1_0, step.qga_0)[0]
    if abs(prof.xi3(0.0) - xi3_0) > 1e-9 * max(1.0, abs(xi3_0)):
        raise DesignError(f"the profile's xi3(0) = {prof.xi3(0.0):.9g} N m is not the start posture's "
                          f"{xi3_0:.9g} N m")
    sol = integrate_profile(lin, step, prof, rtol)
    if sol.status != 0 or sol.t[-1] < step.T:
        raise DesignError(f"the reference of the given xi profile could not be integrated to T = "
                          f"{step.T} s ({sol.message}; it became singular or left the constraints' "
                          f"domain at t = {sol.t[-1]:.4g} s)")
    ref = Reference(lin, step, prof, step.q1_0 + lin.F(step.qga_0), step.q1_T + lin.F(step.qga_T),
                    sol.sol, 1)
    if not ref.end_error <= end_tol:
        raise DesignError(f"reference end condition: the given xi profile ends the step "
                          f"{ref.end_error:.3g} rad away from (q1(T), q_ga(T)) = ({step.q1_T}, "
                          f"{step.qga_T}) (limit {end_tol:g} rad)")
    return ref


def shape_coefficients(xi3_0: float, xi3_T: float, T: float, shape=()) -> list:
    """Power-series coefficients of ``xi3_r(t) = xi3_0 + (xi3_T - xi3_0) t / T + t (T - t) S(t)`` with
    ``S(t) = sum_k shape[k] t^k``: the end values stay those of the postures whatever the shape
    (``shape = ()``: the pseudo-passive step's linear ``xi3``, ``w_r = 0``)."""
    c = [float(xi3_0), (float(xi3_T) - float(xi3_0)) / T]
    shape = [float(v) for v in shape]
    while shape and shape[-1] == 0.0:
        shape.pop()
    if shape:
        c += [0.0] * (len(shape) + 1)
    for k, a in enumerate(shape):
        c[k + 1] += T * a
        c[k + 2] -= a
    return c


def design_reference(lin: PartialLinearization, step: StepSpec, rtol: float = 1e-12,
                     scan_rtol: float = 1e-9, max_scan: int = 40, xi3_shape=()) -> Reference:
    """Design the pseudo-passive step (55).

    Parameters
    ----------
    lin : PartialLinearization
        The GA's linearizing transformation (its F has lower limit ``step.qga_0``).
    step : StepSpec
    rtol : float
        Relative tolerance of the final integrations (absolute tolerance ``rtol`` as well).
    scan_rtol : float
        Tolerance of the integrations used while scanning for a bracket.
    max_scan : int
        Largest number of scan integrations.

    Returns
    -------
    Reference

    Raises
    ------
    NoBracketError
        If no sign change of the end condition is found.
    DesignError
        If the refined trajectory misses the end angles by more than 1e-8 rad.
    """
    T = step.T
    fast = lin.fast
    xi3_0 = -fast.gravity1(step.q1_0, step.qga_0)[0]
    xi3_T = -fast.gravity1(step.q1_T, step.qga_T)[0]
    xi4 = (xi3_T - xi3_0) / T
    c3 = shape_coefficients(xi3_0, xi3_T, T, xi3_shape)
    xi1_0 = step.q1_0 + lin.F(step.qga_0)
    xi1_T = step.q1_T + lin.F(step.qga_T)
    # estimate with dbar11 frozen at its mean: xi1(T) - xi1(0) ~ (p T + xi3_0 T^2/2 + xi4 T^3/6)/d11
    d11m = np.mean([fast.d11_d12(h)[0] for h in np.linspace(step.qga_0, step.qga_T, 5)])
    p0 = ((xi1_T - xi1_0) * d11m - xi3_0 * T * T / 2 - xi4 * T ** 3 / 6) / T
    scale = max(abs(p0), d11m * abs(step.q1_T - step.q1_0) / T, 1e-3)
    shot = _Shooting(lin, step, np.array([step.q1_0, step.qga_0, xi1_0]), c3, xi1_T, p0, scan_rtol)
    bracket = shot.bracket(scale, max_scan)
    p, sol = shot.refine(bracket, scale, rtol)
    if sol.status != 0:
        raise DesignError(f"the reference integration failed for xi2(0) = {p}: {sol.message}")
    ref = Reference(lin, step, XiProfile(p, c3), xi1_0, xi1_T, sol.sol, shot.count)
    if not ref.end_error <= 1e-8:
        raise DesignError(
            f"reference end condition: the step ends {ref.end_error:.3g} rad away from "
            f"(q1(T), q_ga(T)) = ({step.q1_T}, {step.qga_T}) (limit 1e-8 rad); another pre-image "
            f"of (xi1, xi3) was reached: change T or the end angles")
    return ref


class _Shooting:
    """The shooting problem of the pseudo-passive step: the initial momentum ``p = xi2(0)`` for which the
    integrated step ends at ``xi1(T)``; ``count`` integrations so far."""

    def __init__(self, lin, step, y0, c3, xi1_T: float, p0: float, scan_rtol: float):
        self.lin, self.step, self.y0, self.c3, self.xi1_T = lin, step, y0, c3, xi1_T
        self.p0, self.scan_rtol = p0, scan_rtol
        self.events = _events(lin)
        self.count = 0
        self.samples = {}

    def run(self, p, tol, dense=False):
        self.count += 1
        return solve_ivp(_rhs, (0.0, self.step.T), self.y0, method="DOP853", rtol=tol, atol=tol,
                         args=(self.lin, XiProfile(p, self.c3)), events=self.events, dense_output=dense)

    def resid(self, p, tol):
        s = self.run(p, tol)
        if s.status != 0 or s.t[-1] < self.step.T:
            return math.nan
        return s.y[2, -1] - self.xi1_T

    def sample(self, p):
        r = self.resid(p, self.scan_rtol)
        self.samples[p] = r
        return r

    def _found(self):
        """The sign change among the samples nearest the estimate, or None."""
        pts = sorted((p, r) for p, r in self.samples.items() if math.isfinite(r))
        best = None
        for (pa, ra), (pb, rb) in zip(pts[:-1], pts[1:]):
            if ra * rb <= 0:
                d = min(abs(pa - self.p0), abs(pb - self.p0))
                if best is None or d < best[0]:
                    best = (d, (pa, pb))
        return None if best is None else best[1]

    def bracket(self, scale: float, max_scan: int):
        """A bracket of the end condition: a secant guess from the estimate (usually within four
        integrations), then a symmetric scan with geometrically growing offsets (up to 20 x the momentum
        scale); :class:`NoBracketError` names what was tried."""
        p0 = self.p0
        delta = 0.05 * scale
        r0 = self.sample(p0)
        r1 = self.sample(p0 + delta)
        bracket = self._found()
        if bracket is None and math.isfinite(r0) and math.isfinite(r1) and r1 != r0:
            ps = p0 - r0 * delta / (r1 - r0)
            if abs(ps - p0) < 20 * scale:
                self.sample(ps - 0.01 * scale)
                self.sample(ps + 0.01 * scale)
                bracket = self._found()
        k = 0
        while bracket is None and self.count < max_scan:
            off = delta * 1.6 ** k
            if off > 20 * scale:
                break
            self.sample(p0 + off)
            self.sample(p0 - off)
            bracket = self._found()
            k += 1
        if bracket is None:
            raise self._no_bracket()
        return bracket

    def _no_bracket(self) -> "NoBracketError":
        tried = list(self.samples.items())
        fin = [(p, r) for p, r in tried if math.isfinite(r)]
        info = (f"end-condition residuals xi1(T) - target ranged over "
                f"[{min(r for _, r in fin):.3g}, {max(r for _, r in fin):.3g}]" if fin else
                "every trial trajectory became singular (det d(xi1,xi3)/dqbar = 0) or left the "
                "domain of the constraints")
        return NoBracketError(
            f"no initial angular momentum xi2(0) brackets the end condition xi1(T) = "
            f"{self.xi1_T:.6g} of the pseudo-passive step (tried xi2(0) in "
            f"[{min(p for p, _ in tried):.4g}, {max(p for p, _ in tried):.4g}] kg m2/s; {info}). "
            f"Change the step: its duration T, the end angles q1(0), q1(T), q_ga(0), q_ga(T), "
            f"or the constraint excursions b")

    def refine(self, bracket, scale: float, rtol: float):
        """``(p, dense solution)``: refined at the scan tolerance, then polished by a secant step at the final
        tolerance (the residual is smooth in ``p``); brentq at the final tolerance is the fallback."""
        a, b = bracket
        p = brentq(lambda v: self.resid(v, self.scan_rtol), a, b, xtol=1e-11 * scale, rtol=1e-14, maxiter=100)
        dp = 1e-7 * scale
        pa, pb = p, p + dp
        fa, fb = self.resid(pa, rtol), self.resid(pb, rtol)
        if math.isfinite(fa) and math.isfinite(fb) and fb != fa:
            p = pb - fb * (pb - pa) / (fb - fa)
            sol = self.run(p, rtol, dense=True)
            if sol.status == 0 and abs(sol.y[2, -1] - self.xi1_T) <= 1e-11:
                return p, sol
        fa, fb = self.resid(a, rtol), self.resid(b, rtol)
        if not (math.isfinite(fa) and math.isfinite(fb)) or fa * fb > 0:
            raise NoBracketError(f"the bracket [{a:.6g}, {b:.6g}] of xi2(0) was lost at tight "
                                 f"tolerance; change T or the end angles")
        p = brentq(lambda v: self.resid(v, rtol), a, b, xtol=1e-15 * max(1.0, abs(a)), rtol=1e-15,
                   maxiter=100)
        return p, self.run(p, rtol, dense=True)
