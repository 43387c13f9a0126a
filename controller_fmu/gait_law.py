"""The designed-gait law (controller FMU ``law = 3``): a :class:`~controller_fmu.gait.Gait` tracked as the GA's
path, with the hybrid zero dynamics' step-to-step speed control.

The gait's virtual constraints ``phi_j(q_ga)`` are the GA embedding's (Theorem 2); the curve ``(q1, q_ga)(s)``
is, in the coordinates of the partial linearization (53), the path ``xi3 = P(xi1)``.  The law drives the
output ``y = xi3 - P(xi1)`` to zero through the GA's virtual input (``y'' = w - P'' xi1'^2 - P' xi1''``):

    w = P'' xi1'^2 + P' xi1'' - kp_y y - kd_y y',    kp_y = pole^2, kd_y = 2 pole,

with ``xi1' = xi2 / dbar11`` and ``xi1'' = xi3 / dbar11 - xi2 dbar11' q_ga' / dbar11^2`` measured, and
Theorem 1's torque map (:class:`~controller_fmu.torque_map.TorqueMap`) realizes ``w`` and the constraints.
What is left is the gait's hybrid zero dynamics (:mod:`controller_fmu.gait`): the phase ``xi1`` runs at the
speed the momentum gives it.  A hybrid-invariant gait needs no post-impact blending: at its fixed point the
heel strike lands on the path (``blend_rate`` is available for a walker off its design).

**Speed control.**  The zero dynamics' step-to-step map of ``zeta = H^2/2`` has the slope ``delta^2``.  At
each step's start (the first output after a heel strike, and at the start time) the law measures the
angular momentum ``H = D[0, :] qd`` about the stance foot (which internal torques cannot change) and puts a
bump ``eps b(sigma)``, ``b = 64 sigma^3 (1 - sigma)^3`` (zero value, slope and curvature at both ends, so the
path's ends, the hybrid invariance and the torques at the heel strike are kept),
``sigma = (xi1 - xi1_0) / (xi1_T - xi1_0)``, on the path.  To first order the bump changes the ``zeta`` the step
ends with by ``eps Gamma``,

    Gamma(xi1) = int_xi1^xi1_T b (dbar11 + xi3 dbar11' / det J) dxi1,   det J = d(xi1, xi3)/d(q1, q_ga),

(the second term: at a given phase a higher ``xi3`` moves ``q_ga``, hence ``dbar11``), and ``eps`` is chosen
so that the step ends a fraction ``stride_gain`` of the way to the fixed point's ``zeta-*``.  The step map's
slope becomes about ``delta^2 (1 - stride_gain)``.

Beyond the path's ends (a heel strike late or early) ``P`` is continued by its second-order Taylor
polynomial; the constraints are polynomials of ``q_ga`` and extend by themselves.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from numpy.polynomial import chebyshev as C

from plant_fmu.mechanics import LinkChain
from plant_fmu.walking import Biped

from .bezier import bernstein_at, dot
from .controller import ControllerOutput, check_state, check_time, embedding
from .gait import Gait, GaitError, chebyshev_coefficients, chebyshev_grid, gait_profile
from .reference import DesignError, StepSpec
from .torque_map import TorqueMap, blend_trajectory

__all__ = ["GaitLaw", "OUTPUTS"]

#: the phase (fraction of the path) at which the speed control reads the angular momentum and sets its bump
STRIDE_PHASE = 0.0

#: past the gait's end the GA joint holds its end angle (else the path's Taylor polynomial continues it)
HOLD_END = True
#: ... braked to rest over this fraction of the step's phase
HOLD_END_SPAN = 0.15

#: the post-impact correction lasts at least this fraction of a step (a strike late in the correction's phase)
MIN_CORRECTION_SPAN = 0.2

#: the path tables' Chebyshev-Lobatto points: the first that fits the gait to SAMPLES_FIT (else the last)
SAMPLES = (201, 401)
SAMPLES_FIT = 1e-10

#: the law's outputs for the GA's remaining degree of freedom: the GA joint's path q_ga = H(xi1) (the GA's
#: collocated linearization; needs det B != 0) or the paper's xi3 = P(xi1) (needs det J != 0 too)
OUTPUTS = ("qga", "xi3")


class _Fit:
    """Chebyshev fits of several columns on ``[a, b]`` (the argument clamped), evaluated together."""

    def __init__(self, a: float, b: float, x, Y, degree: int):
        self.a, self.b = float(min(a, b)), float(max(a, b))
        self.mid, self.half = 0.5 * (self.a + self.b), 0.5 * (self.b - self.a)
        z = (np.asarray(x, dtype=float) - self.mid) / self.half
        Y = np.asarray(Y, dtype=float)
        self.coef = np.column_stack([C.chebfit(z, Y[:, i], degree) for i in range(Y.shape[1])])
        self.k = np.arange(self.coef.shape[0], dtype=float)

    def __call__(self, x: float) -> np.ndarray:
        z = (x - self.mid) / self.half
        z = 1.0 if z > 1.0 else (-1.0 if z < -1.0 else z)
        return np.cos(self.k * math.acos(z)) @ self.coef

    def many(self, x) -> np.ndarray:
        z = np.clip((np.asarray(x, dtype=float) - self.mid) / self.half, -1.0, 1.0)
        return C.chebval(z, self.coef).T

    def derivative_coef(self, col: int, m: int):
        return C.chebder(self.coef[:, col], m, scl=1.0 / self.half)


def _bump(sig: float):
    """``(b, b', b'')`` of ``b = 64 u^3``, ``u = sig (1 - sig)`` (0 outside [0, 1]): 1 at mid-step, its value, slope
    and curvature 0 at both ends (the bumped path joins the gait's ends with no jump of the acceleration, so of
    the torque)."""
    if sig <= 0.0 or sig >= 1.0:
        return 0.0, 0.0, 0.0
    u = sig * (1.0 - sig)
    up = 1.0 - 2.0 * sig
    return 64.0 * u * u * u, 192.0 * u * u * up, 384.0 * u * (up * up - u)


def _curve_point(gait: Gait, s: float):
    """``(q, q')`` of the gait at one phase ``s``, lists of floats: ``gait.curve([s])``'s first two rows, bitwise
    (the same Bernstein values and sums, :func:`~controller_fmu.bezier.bernstein_at`), without numpy's per-call
    cost on vectors of a few entries."""
    n, g = gait.n, gait.ga_joint - 1
    q, d1 = [0.0] * n, [0.0] * n
    B0, B1 = bernstein_at(len(gait.q1) - 1, s)
    q[0], d1[0] = dot(B0, gait.q1), dot(B1, gait.q1)
    if len(gait.qga) != len(gait.q1):
        B0, B1 = bernstein_at(len(gait.qga) - 1, s)
    q[g], d1[g] = dot(B0, gait.qga), dot(B1, gait.qga)
    dh = gait.hT - gait.h0
    u, u1 = (q[g] - gait.h0) / dh, d1[g] / dh
    basis = {}
    for j, a in gait.phi.items():
        M = len(a) - 1
        if M not in basis:
            basis[M] = bernstein_at(M, u)
        C0, C1 = basis[M]
        q[j - 1] = dot(C0, a)
        d1[j - 1] = dot(C1, a) * u1
    return q, d1


def _bump_many(x):
    """:func:`_bump`'s value on an array (0 outside [0, 1])."""
    u = np.clip(x, 0.0, 1.0) * (1.0 - np.clip(x, 0.0, 1.0))
    return 64.0 * u ** 3


class GaitLaw:
    """The designed-gait law for one chain (the controller's model) and gait.

    Parameters
    ----------
    chain : LinkChain
        The controller's model (a hip mass lumped into its link ``n/2``, as the plant does).
    gait : Gait
    kp, kd : float
        PD gains of the constraint joints [1/s^2], [1/s] (default 1600, 80).
    pole : float
        Double pole [1/s] of the path output ``y`` (default 20).
    blend_rate : float
        Post-impact blending of the path and swing-side constraint errors [1/s] (0: none, the default).
    contact : ContactBound, optional
        Keep the model's ground force in the friction cone by limiting ``w``.
    stride_gain : float
        Fraction of the way to the fixed point that each step's speed control aims for (0: off; default 0.8).
    samples : int or None
        Chebyshev-Lobatto points of the gait for the path tables (default None: 201, or 401 when 201 fit the gait
        worse than :data:`SAMPLES_FIT`; 201 fit most gaits to about 1e-12, and with 401 the tables' second
        derivatives at the ends carry more of the series' rounding).

    Raises
    ------
    DesignError
        The gait's phase ``xi1`` is not strictly monotone on this model, or the path tables cannot be fitted
        to 1e-6 (relative).
    """

    law_name = "designed-gait path law"

    def __init__(self, chain: LinkChain, gait: Gait, kp: float = 1600.0, kd: float = 80.0, pole: float = 20.0,
                 blend_rate: float = 0.0, contact=None, stride_gain: float = 0.8, samples: int = None,
                 output: str = "qga", hold: float = 0.0, correction: float = 0.0):
        if samples is None:
            for samples in SAMPLES[:-1]:
                try:
                    trial = GaitLaw(chain, gait, kp, kd, pole, blend_rate, contact, stride_gain, samples, output,
                                    hold, correction)
                except DesignError:
                    continue
                if trial.fit_error <= SAMPLES_FIT:
                    self.__dict__.update(trial.__dict__)
                    return
            samples = SAMPLES[-1]
        self._set_options(chain, gait, kp, kd, pole, blend_rate, contact, stride_gain, output, hold, correction)
        self._embed(chain, gait)
        # the hybrid zero dynamics on the model (its slope does not matter: gravity is vertical)
        self.model = Biped.from_chain(chain)
        prof = gait_profile(gait, self.model, samples=samples)
        self.profile = prof
        self.fixed_point = prof.exists
        along = self._along_the_gait(prof, output)
        self._path_tables(prof, along)
        self._fit_check(prof.s, along.xi3)
        # the h table of dbar11 and its derivative (measured q_ga)
        lo, hi = self.lin.domain
        hh = 0.5 * (lo + hi) - 0.5 * (hi - lo) * np.cos(np.pi * (np.arange(97) + 0.5) / 97)
        rows = np.array([self.fast.inertia_row(v) for v in hh])
        self._d11 = _Fit(lo, hi, hh, rows[:, [0, 2]], 80)
        self.T = float(prof.period) if prof.exists else 1.0
        self.zeta_minus = float(prof.zeta_minus) if prof.exists else math.nan
        self.zeta_plus = float(prof.zeta_plus) if prof.exists else math.nan
        self.xi3_scale = float(np.abs(along.xi3).max())
        # the bump's largest amplitude: a tenth of the output's range along the gait (the speed control corrects
        # a large error over a few steps rather than deforming the path)
        out_range = float(np.ptp(along.xi3)) if output == "xi3" else float(np.ptp(prof.q[:, self._g]))
        self.eps_max = 0.1 * out_range
        self.stride_sensitivity = float(along.gamma_rem[0])
        self.design_time = 0.0

    # ------------------------------------------------------------------ design steps
    def _set_options(self, chain, gait, kp, kd, pole, blend_rate, contact, stride_gain, output, hold,
                     correction) -> None:
        """The arguments checked (each named) and stored."""
        if not isinstance(chain, LinkChain):
            raise TypeError(f"chain must be a LinkChain, got {type(chain).__name__}")
        if not isinstance(gait, Gait):
            raise TypeError(f"gait must be a Gait, got {type(gait).__name__}")
        if gait.n != chain.n:
            raise GaitError(f"the gait is for {gait.n} links, the chain has {chain.n}")
        for name, v in (("kp", kp), ("kd", kd), ("pole", pole)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r} must be finite and > 0")
        if not (math.isfinite(blend_rate) and blend_rate >= 0):
            raise ValueError(f"blend_rate = {blend_rate!r} 1/s must be finite and >= 0 (0: no blending)")
        if not (math.isfinite(stride_gain) and 0.0 <= stride_gain <= 1.0):
            raise ValueError(f"stride_gain = {stride_gain!r} must be in [0, 1] (0: off, 1: dead-beat)")
        if not (math.isfinite(hold) and hold >= 0):
            raise ValueError(f"hold = {hold!r} s must be finite and >= 0 (0: no hold compensation)")
        self.hold = float(hold)
        if not (isinstance(correction, (int, float)) and math.isfinite(correction) and 0.0 <= correction <= 1.0):
            raise ValueError(f"correction = {correction!r} must be a phase fraction in [0, 1] (0: off)")
        self.correction = float(correction)
        self.hold_end = HOLD_END
        if output not in OUTPUTS:
            raise ValueError(f"output = {output!r} must be one of {OUTPUTS}")
        self.output = output
        self.chain, self.gait = chain, gait
        self.n = chain.n
        self.ga_joint = gait.ga_joint
        self.kp, self.kd = float(kp), float(kd)
        self.pole = float(pole)
        self.kp_y, self.kd_y = self.pole ** 2, 2.0 * self.pole
        self.blend_rate = float(blend_rate)
        self.stride_gain = float(stride_gain)
        self.contact = contact
        self._cone = None if contact is None else (float(contact.mu), float(contact.normal_min))

    def _embed(self, chain, gait) -> None:
        """The embedding on the range of q_ga the gait visits (with room for a walker off the gait) and the
        torque map."""
        h0, hT = gait.h0, gait.hT
        sg = np.linspace(0.0, 1.0, 201)
        u = gait.curve(sg)[3]
        ext = max(0.05, float(-u.min()) + 0.05, float(u.max() - 1.0) + 0.05)
        step = StepSpec(T=1.0, q1_0=gait.q1[0], q1_T=gait.q1[-1], qga_0=h0, qga_T=hT)
        self.coords, self.gam, self.lin = embedding(chain, gait.ga_joint, gait.constraints(), step,
                                                    ext * abs(hT - h0))
        self.fast = self.lin.fast
        self.tmap = TorqueMap(chain, self.coords, self.kp, self.kd)
        self._g = self.coords.g
        self._blend_mask = [True] + [int(j) + 1 > gait.ga_joint for j in self.coords.r]

    def _along_the_gait(self, prof, output: str) -> SimpleNamespace:
        """The phase ``xi1`` (strictly monotone), ``xi3``, ``dbar11`` along the profile's grid, the range of
        det J and the stride sensitivity: a bump ``eps b`` on the path at fixed ``xi1`` moves q_ga by ``eps b``
        (output "qga"), so xi3 by ``det J eps b`` and dbar11 by ``dbar11' eps b``; or xi3 by ``eps b`` (output
        "xi3"), so q_ga by ``eps b / det J``; ``gamma_rem`` its integral from xi1 to the end."""
        s, q, g, fast = prof.s, prof.q, self._g, self.fast
        xi1 = np.array([q[i, 0] + self.lin.F(q[i, g]) for i in range(s.size)])
        rate = np.diff(xi1)
        if not (np.all(rate > 0) or np.all(rate < 0)):
            i = int(np.argmin(np.abs(rate)))
            raise DesignError(f"gait law: the phase xi1 is not strictly monotone along the gait (it turns near "
                              f"s = {s[i]:.3g}): the path xi3 = P(xi1) does not exist on this model")
        self.x1_0, self.x1_T = float(xi1[0]), float(xi1[-1])
        self._sign = 1.0 if self.x1_T > self.x1_0 else -1.0
        self._dx = self.x1_T - self.x1_0
        xi3 = -np.array([fast.first_row(q[i, 0], q[i, g])[2] for i in range(s.size)])
        d11 = np.array([fast.d11_d12(q[i, g])[0] for i in range(s.size)])
        d11p = np.array([fast.inertia_row(q[i, g])[2] for i in range(s.size)])
        detJ = np.array([np.linalg.det(self.lin.jacobian(q[i, 0], q[i, g])) for i in range(s.size)])
        self.detJ_range = (float(detJ.min()), float(detJ.max()))
        if output == "xi3" and not (np.all(detJ > 0) or np.all(detJ < 0)):
            i = int(np.argmin(np.abs(detJ)))
            raise DesignError(f"gait law (output xi3): det J = det d(xi1, xi3)/d(q1, q_ga) changes sign along the "
                              f"gait (near s = {s[i]:.3g}): the GA joint cannot move xi3 there; use the output "
                              f"qga (the GA joint's path)")
        sig = (xi1 - self.x1_0) / self._dx
        bb = np.array([_bump(v)[0] for v in sig])
        _, Q, Dm = chebyshev_grid(s.size)
        if output == "xi3":
            wdens = (d11 + xi3 * d11p / detJ) * (Dm @ xi1)   # per unit s and unit bump
        else:
            wdens = (detJ * d11 + xi3 * d11p) * (Dm @ xi1)
        dens = bb * wdens
        self._stride_grid = (sig, wdens, Q[-1].copy())
        cum = Q @ dens
        return SimpleNamespace(xi1=xi1, xi3=xi3, gamma_rem=cum[-1] - cum, Dm=Dm)

    def _phases_at_nodes(self, xi1, s):
        """The Chebyshev points of ``xi1`` (``zc`` on [-1, 1], their mid and half range) and the gait's phase
        there, by Newton's method on ``xi1(s)``."""
        gait, g = self.gait, self._g
        Kx = s.size
        zc = -np.cos(np.pi * (np.arange(Kx) + 0.5) / Kx)
        mid, half = 0.5 * (self.x1_0 + self.x1_T), 0.5 * (max(self.x1_0, self.x1_T) - min(self.x1_0, self.x1_T))
        target = mid + half * zc
        sk = np.interp(target, xi1 if self._sign > 0 else xi1[::-1], s if self._sign > 0 else s[::-1])
        for _ in range(30):
            qq, d1, _, _ = gait.curve(sk)
            x1 = qq[:, 0] + np.array([self.lin.F(v) for v in qq[:, g]])
            dx1 = d1[:, 0] + np.array([self.lin.ratio(v) for v in qq[:, g]]) * d1[:, g]
            step_ = (x1 - target) / dx1
            sk = np.clip(sk - step_, 0.0, 1.0)
            if np.max(np.abs(step_)) < 1e-14:
                break
        return zc, mid, half, sk

    def _path_tables(self, prof, along: SimpleNamespace) -> None:
        """The tables in xi1 at its Chebyshev points (``self._tab``: P, H, s, zeta, Gamma, sdot and the torques'
        rates; ``self._Pd``: P', P'', H', H''): the gait's phase there, the rest interpolated from the
        profile's grid (polynomial interpolation on the Chebyshev-Lobatto points)."""
        from .linearization import cheb_coefficients
        s, n, g, xi1 = prof.s, self.n, self._g, along.xi1
        zc, mid, half, sk = self._phases_at_nodes(xi1, s)
        Kx = s.size
        qq = self.gait.curve(sk)[0]
        x3k = -np.array([self.fast.first_row(qq[i, 0], qq[i, g])[2] for i in range(Kx)])
        Cs = chebyshev_coefficients(s.size)
        Vk = C.chebvander(2.0 * sk - 1.0, s.size - 1)

        def interp(v):                  # the profile's interpolating polynomial at the xi1 nodes' phases
            return Vk @ (Cs @ v)

        zero = np.zeros(Kx)
        if prof.exists:                 # the gait's torques' rate per unit phase (the sample-and-hold compensation)
            dtau = (along.Dm @ prof.tau) / (along.Dm @ xi1)[:, None]
            dtau_k = np.column_stack([interp(dtau[:, i]) for i in range(n - 1)])
        else:
            dtau_k = np.zeros((Kx, n - 1))
        cols = np.column_stack([x3k, qq[:, g], sk, interp(prof.zeta) if prof.exists else zero,
                                interp(along.gamma_rem), interp(prof.sdot) if prof.exists else zero, dtau_k])
        deg = Kx - 1
        self._tab = _Fit.__new__(_Fit)
        self._tab.a, self._tab.b = mid - half, mid + half
        self._tab.mid, self._tab.half = mid, half
        coef = cheb_coefficients(zc, cols, deg)
        # keep the significant coefficients (the series converges; the tail is rounding)
        mag = np.abs(coef).max(axis=1)
        keep = int(np.nonzero(mag > 1e-15 * mag.max())[0].max()) + 1
        self._tab.coef = np.ascontiguousarray(coef[:max(keep, 8)])
        self._tab.k = np.arange(self._tab.coef.shape[0], dtype=float)
        dcols = []
        for col in (0, 1):
            dcols.append(np.append(self._tab.derivative_coef(col, 1), [0.0]))
            dcols.append(np.append(self._tab.derivative_coef(col, 2), [0.0, 0.0]))
        self._Pd = np.column_stack(dcols)            # P', P'', H', H

    def _fit_check(self, s, xi3) -> None:
        """The path table against the gait between the samples (``self.fit_error``); DesignError above 1e-6."""
        g = self._g
        sm = 0.5 * (s[1:] + s[:-1])
        qm = self.gait.curve(sm)[0]
        xm = np.array([qm[i, 0] + self.lin.F(qm[i, g]) for i in range(sm.size)])
        x3m = -np.array([self.fast.first_row(qm[i, 0], qm[i, g])[2] for i in range(sm.size)])
        err = np.abs(self._tab.many(xm)[:, 0] - x3m).max() / max(1.0, np.abs(xi3).max())
        serr = np.abs(self._tab.many(xm)[:, 2] - sm).max()
        self.fit_error = float(max(err, serr))
        if not self.fit_error <= 1e-6:
            raise DesignError(f"gait law: the path P(xi1) is fitted to {self.fit_error:.3g} only (limit 1e-6): "
                              f"the gait is not smooth enough on this model")

    # ------------------------------------------------------------------ path
    def path(self, xi1: float):
        """``(P, P', P'', H, H', H'', s*, zeta*, Gamma, s'*)`` at the phase ``xi1``: the path ``xi3 = P(xi1)`` and
        the GA joint's ``q_ga = H(xi1)`` with their derivatives (continued by their Taylor polynomials outside the
        ends), the gait's phase ``s``, the fixed point's ``zeta``, the stride sensitivity from here on and the fixed
        point's phase rate."""
        tab = self._tab
        z = (xi1 - tab.mid) / tab.half
        zc = 1.0 if z > 1.0 else (-1.0 if z < -1.0 else z)
        cheb = np.cos(tab.k * math.acos(zc))            # the Chebyshev polynomials at xi1, as _Fit evaluates them
        v = cheb @ tab.coef                            # = self._tab(xi1)
        self._last_row = (xi1, v)
        d = cheb @ self._Pd
        P, P1, P2, H, H1, H2 = float(v[0]), float(d[0]), float(d[1]), float(v[1]), float(d[2]), float(d[3])
        if z != zc:
            e = xi1 - (self._tab.b if z > 1.0 else self._tab.a)
            if self.hold_end and (z > 1.0) == (self._sign > 0):
                # past the gait's end (a heel strike later than designed: the ground is lower) the GA joint is
                # braked to rest over HOLD_END_SPAN of the step's phase (its rate falls linearly to zero), then
                # holds: the legs stop spreading and the walker falls onto the swing foot
                E = HOLD_END_SPAN * self._dx
                r = min(e / E, 1.0)
                P, P1, P2 = P + P1 * E * (r - 0.5 * r * r), P1 * (1.0 - r), (-P1 / E if r < 1.0 else 0.0)
                H, H1, H2 = H + H1 * E * (r - 0.5 * r * r), H1 * (1.0 - r), (-H1 / E if r < 1.0 else 0.0)
            else:
                P, P1 = P + P1 * e + 0.5 * P2 * e * e, P1 + P2 * e
                H, H1 = H + H1 * e + 0.5 * H2 * e * e, H1 + H2 * e
        return P, P1, P2, H, H1, H2, float(v[2]), float(v[3]), float(v[4]), float(v[5])

    def _hold_correction(self, xi1: float, x1d: float):
        """``(hold / 2) d tau_gait / dt`` at the phase: the sample-and-hold compensation of the gait's torques
        (a torque held over ``[t, t + hold]`` equals the gait's mean over the interval to second order)."""
        v = self._row(xi1)
        c = 0.5 * self.hold * x1d
        return [c * x for x in v[6:].tolist()]

    def _row(self, xi1: float):
        """The path table's row at ``xi1`` (the last one kept: :meth:`path` and :meth:`_hold_correction` read
        the same phase in one evaluation of the law)."""
        last = self.__dict__.get("_last_row")
        if last is not None and last[0] == xi1:
            return last[1]
        v = self._tab(xi1)
        self._last_row = (xi1, v)
        return v

    def phase_of(self, q) -> float:
        """``xi1`` at the configuration ``q`` (on its manifold projection)."""
        return float(q[0]) + self.lin.F(float(q[self._g]))

    # ------------------------------------------------------------------ law
    def step_start(self, q, qd):
        """At a step's start (the first output after a heel strike, and at the start time): the step's state of
        the law, ``[eps, errors, sigma_s, correction]``: the speed control's bump (set later, at the phase
        :data:`STRIDE_PHASE`, by :meth:`_stride`), the post-impact errors to blend (:meth:`errors`) and the
        post-impact correction along the phase (:meth:`_correction_start`; None when ``correction`` is 0)."""
        errs = self.errors(q, qd)
        return [0.0, errs, None, self._correction_start(q, qd, errs)]

    def _correction_start(self, q, qd, errs):
        """The post-impact correction of the step starting at ``(q, qd)``: ``[sigma0, span, [(e0, d0) ...]]``
        (``d0`` the error's slope per unit ``u = (sigma - sigma0) / span``), or ``None`` when it is off."""
        if self.correction <= 0.0:
            return None
        g = self._g
        d11, d12 = self.fast.d11_d12(float(q[g]))[:2]
        x1d = (d11 * float(qd[0]) + d12 * float(qd[g])) / d11
        sig0 = (self.phase_of(q) - self.x1_0) / self._dx
        # the correction ends at the phase `correction`, or a fifth of a step after the strike if that is later
        span = max(self.correction - sig0, MIN_CORRECTION_SPAN)
        # the phase's rate: at least a quarter of the gait's mean (a walker nearly stalling keeps the slopes finite)
        rate = max(x1d / self._dx, 0.25 / self.T if self.T > 0 else 0.25)
        return [float(sig0), float(span), [(float(e), float(ed) / rate * span) for e, ed in errs]]

    def _correction(self, corr, xi1: float, x1d: float, x1dd: float):
        """``[(c, c', c'') ...]``: the correction of each error (the path output first) at the phase ``xi1``, its
        time derivatives (the phase's rate and acceleration ``x1d``, ``x1dd``)."""
        sig0, span, e = corr
        u = ((xi1 - self.x1_0) / self._dx - sig0) / span
        if u >= 1.0:
            return [(0.0, 0.0, 0.0)] * len(e)
        if u < 0.0:
            u = 0.0
        ud = x1d / (self._dx * span)
        udd = x1dd / (self._dx * span)
        u2, u3 = u * u, u * u * u
        # quintic Hermite: H0 (1 at 0), H1 (slope 1 at 0); value, slope and curvature 0 at u = 1
        h0 = 1.0 - 10.0 * u3 + 15.0 * u3 * u - 6.0 * u3 * u2
        h0u = -30.0 * u2 + 60.0 * u3 - 30.0 * u3 * u
        h0uu = -60.0 * u + 180.0 * u2 - 120.0 * u3
        h1 = u - 6.0 * u3 + 8.0 * u3 * u - 3.0 * u3 * u2
        h1u = 1.0 - 18.0 * u2 + 32.0 * u3 - 15.0 * u3 * u
        h1uu = -36.0 * u + 96.0 * u2 - 60.0 * u3
        out = []
        for e0, d0 in e:
            cu = e0 * h0u + d0 * h1u
            out.append((e0 * h0 + d0 * h1, cu * ud, (e0 * h0uu + d0 * h1uu) * ud * ud + cu * udd))
        return out

    def _stride(self, sig: float, xi1: float, q, qd) -> float:
        """The speed control's bump amplitude at the phase ``sig`` (the first sample past
        :data:`STRIDE_PHASE`): the knees have settled onto their constraints by then, so the rest of the step
        follows the zero dynamics from the measured angular momentum ``H = D[0, :] qd``."""
        if self.stride_gain <= 0 or not self.fixed_point:
            return 0.0
        D, _ = self.chain._mass_bias(q, qd)
        H = sum(a * b for a, b in zip(D[0], qd))
        zeta_here = self.path(xi1)[7]
        s_grid, w, wq = self._stride_grid
        x = (s_grid - sig) / (1.0 - sig)
        gam = float(wq @ (_bump_many(x) * w))
        if not abs(gam) > 1e-12 * self.xi3_scale * abs(self._dx):
            return 0.0
        rem = self.zeta_minus - zeta_here              # what the rest of the step adds at the fixed point
        eps = self.stride_gain * (self.zeta_minus - 0.5 * H * H - rem) / gam
        return max(-self.eps_max, min(self.eps_max, eps))

    def errors(self, q, qd):
        """``((y, y'), (rho_j, rhod_j) ...)``: the path error and the constraint errors at ``(q, qd)``."""
        g = self._g
        q1, h = float(q[0]), float(q[g])
        q1d, hd = float(qd[0]), float(qd[g])
        p, dp, _, d11, d12, G1, (g0, g1), _ = self.fast.all_terms_list(q1, h)
        xi1 = q1 + self.lin.F(h)
        P, P1, _, H, H1, _, _, _, _, _ = self.path(xi1)
        x1d = (d11 * q1d + d12 * hd) / d11
        if self.output == "xi3":
            y, yd = -G1 - P, -(g0 * q1d + g1 * hd) - P1 * x1d
        else:
            y, yd = h - H, hd - H1 * x1d
        out = [(y, yd)]
        for k, j in enumerate(self.coords.r):
            out.append((float(q[j]) - p[k], float(qd[j]) - dp[k] * hd))
        return out

    def _evaluate(self, t, q, qd, blend=None) -> ControllerOutput:
        """The law at the measured state (``t``, the time since the step's start, only times the blend;
        ``blend``: :meth:`step_start`'s ``(eps, errors)``)."""
        g = self._g
        q = q.tolist() if hasattr(q, "tolist") else list(q)
        qd = qd.tolist() if hasattr(qd, "tolist") else list(qd)
        q1, h = q[0], q[g]
        q1d, hd = qd[0], qd[g]
        p, dp, ddp, d11, d12, G1, (g0, g1), hess = self.fast.all_terms_list(q1, h)
        xi1 = q1 + self.lin.F(h)
        xi2 = d11 * q1d + d12 * hd
        xi3 = -G1
        xi4 = -(g0 * q1d + g1 * hd)
        P, P1, P2, H, H1, H2, s_, zeta_, _, sdot_ = self.path(xi1)
        dd11 = float(self._d11(h)[1])
        x1d = xi2 / d11
        x1dd = xi3 / d11 - xi2 * dd11 * hd / (d11 * d11)
        # the output: y = q_ga - H(xi1) (collocated) or y = xi3 - P(xi1) (the paper's linearization)
        if self.output == "xi3":
            y, yd, A1, A2 = xi3 - P, xi4 - P1 * x1d, P1, P2
        else:
            y, yd, A1, A2 = h - H, hd - H1 * x1d, H1, H2
        v0 = 0.0
        eps, errs, sig_s = (0.0, None, 1.0) if blend is None else blend[:3]
        corr = blend[3] if blend is not None and len(blend) > 3 else None
        if blend is not None and sig_s is None:
            sig = (xi1 - self.x1_0) / self._dx
            if sig >= STRIDE_PHASE:
                blend[0] = eps = self._stride(sig, xi1, q, qd)
                blend[2] = sig_s = sig
        if eps != 0.0 and sig_s is not None:
            sig = (xi1 - self.x1_0) / self._dx
            span = 1.0 - sig_s
            b0, b1, b2 = _bump((sig - sig_s) / span)
            inv = 1.0 / (self._dx * span)
            y -= eps * b0
            yd -= eps * b1 * inv * x1d
            v0 += eps * (b2 * inv * inv * x1d * x1d + b1 * inv * x1dd)
        kb = None
        if corr is not None:
            kb = self._correction(corr, xi1, x1d, x1dd)
            ya, yb, yc = kb.pop(0)
            y -= ya
            yd -= yb
            v0 += yc
        elif errs is not None and self.blend_rate > 0:
            lam = self.blend_rate
            kb = [blend_trajectory(e0, e0d, lam, t) if on else (0.0, 0.0, 0.0)
                  for on, (e0, e0d) in zip(self._blend_mask, errs)]
            ya, yb, yc = kb.pop(0)
            y -= ya
            yd -= yb
            v0 += yc
        v = v0 + A2 * x1d * x1d + A1 * x1dd - self.kp_y * y - self.kd_y * yd
        if self.output == "xi3":
            tau, w = self.tmap(q, qd, p, dp, ddp, (g0, g1), hess, v, blend=kb, cone=self._cone)
        else:
            tau, w = self.tmap(q, qd, p, dp, ddp, (g0, g1), hess, 0.0, blend=kb, cone=self._cone, qdd_ga=v)
        if self.hold > 0.0 and self.fixed_point:
            tau = [a + b for a, b in zip(tau, self._hold_correction(xi1, x1d))]
        x2s = -math.sqrt(max(2.0 * zeta_, 0.0)) if self.fixed_point else xi2
        e3, e4 = xi3 - P, xi4 - P1 * x1d
        e = np.array([0.0, xi2 - x2s, e3, e4])
        V = y * y + (yd / self.pole) ** 2
        q_ref, qd_ref = self._reference_at(s_, sdot_)
        return ControllerOutput(np.array(tau), e, np.array([xi1, xi2, xi3, xi4]), V, q_ref, qd_ref, w, "step")

    def _reference_at(self, s_: float, sdot=None):
        q, d1 = _curve_point(self.gait, min(1.0, max(0.0, s_)))
        r = self._tab_sdot(s_) if sdot is None else sdot
        return np.array(q), np.array([v * r for v in d1])

    def _tab_sdot(self, s_: float) -> float:
        if not self.fixed_point:
            return 0.0
        s, sd = self.profile.s, self.profile.sdot
        return float(np.interp(min(1.0, max(0.0, s_)), s, sd))

    def evaluate(self, t, q, qd) -> ControllerOutput:
        """The law for the measured state (validated like :meth:`GAController.evaluate`; ``t`` >= 0 the time since
        the step's start)."""
        return self._evaluate(check_time(t), *check_state(q, qd, self.n))

    def reference(self, t=None):
        """``(q_ref, qd_ref)`` before any state was measured: the gait's start at the fixed point's pace (``t`` is
        not used; the law's outputs give the reference at the measured phase).  The design holds no state of a
        run: one design serves every instance that shares it."""
        return self._reference_at(0.0)

    def report(self) -> dict:
        pr = self.profile
        return {"law": self.law_name, "pole": self.pole, "blend_rate": self.blend_rate,
                "stride_gain": self.stride_gain, "stride_sensitivity": self.stride_sensitivity,
                "fixed_point": self.fixed_point, "output": self.output, "detJ_range": self.detJ_range,
                "period": pr.period if pr.exists else None,
                "speed": pr.speed if pr.exists else None, "delta": pr.delta,
                "zeta_plus": self.zeta_plus, "xi1_start": self.x1_0, "xi1_end": self.x1_T,
                "fit_error": self.fit_error,
                "contact": None if self.contact is None else self.contact.__dict__.copy()}
