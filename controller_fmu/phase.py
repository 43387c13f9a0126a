"""The phase-indexed outer law: the reference as a path, not a clock (walking across impacts).

The time-indexed laws (Theorem 3, the sampled-data LQR) want the walker at the reference's posture at
the reference's time.  After a heel strike that is out of reach: the impact changes the angular
momentum about the new stance foot, and only gravity changes it during the step (``xi2' = xi3``), so a
momentum error can be corrected only by moving the centre of mass, slowly and within the friction cone
(docs/walking.md).  This law keeps the GA embedding and its torque map (Theorem 1 realizes
``xi4' = w`` exactly; the constraint joints follow ``phi_j(q_ga)`` by their PD) and replaces the clock
by the phase ``xi1``, which is monotone along a step (``xi1' = xi2 / dbar11 != 0``):

* after a heel strike the path error and the swing-side constraint joints' errors are steered to zero
  along a critically damped decay from their post-impact values (``blend_rate``), not at once: the
  impact sets the knees moving at 1-3 rad/s against the constraints, and correcting that at once
  costs 460 N m of hip torque (157 N m with the blend, 70-130 N m with the contact bound too); the
  stance-side joints are corrected at once (they carry the walker);
* the phase ``tau(xi1)`` inverts the reference's ``xi1_r(t)`` (Newton's method on its Chebyshev
  table, from the last phase);
* the reference becomes the path ``xi3 = P(xi1) = xi3_r(tau(xi1))`` in the plane of the
  configuration (``(xi1, xi3) <-> (q1, q_ga)``), and the output ``y = xi3 - P(xi1)`` is driven to zero:
  ``y'' = w - P'' xi1'^2 - P' xi1''``, so

      w = P'' xi1'^2 + P' xi1'' - kp_y y - kd_y y',    y' = xi4 - P' xi1',

  with ``P' = xi4_r / xi1_r'``, ``P'' = (w_r xi1_r' - xi4_r xi1_r'') / xi1_r'^3`` at ``tau`` and the
  measured ``xi1' = xi2 / dbar11(q_ga)``, ``xi1'' = xi3 / dbar11 - xi2 dbar11' q_ga' / dbar11^2``.

What is left is the zero dynamics of the path, ``(xi1, xi2)``: the angular momentum evolves by
``d(xi2^2 / 2) / d xi1 = xi3 dbar11`` along it, whatever the timing.  Through the heel strike the
momentum is scaled by the impact, so the step-to-step map of ``xi2^2`` is affine with slope
``delta^2`` (``delta`` the fraction of angular momentum the impact keeps): the gait is the fixed point
of that map, and it attracts when ``delta < 1`` (the hybrid zero dynamics of Westervelt, Grizzle and
Chevallereau, ch. 6, here in the GA's coordinates).  The reference's timing only sets where on the path
the posture is; a walker that is slower or faster than the reference takes longer or shorter steps in
time, not in space.

Beyond the path's end (``xi1`` past ``xi1_r(T)`` with no heel strike) the controller holds the end
posture, as the time-indexed laws do after ``T``.
"""
from __future__ import annotations

import math

import numpy as np

from .controller import ControllerOutput, GAController, blend_trajectory
from .reference import ChebTable, DesignError
from .sampled import _positive

__all__ = ["PhaseLaw"]


class PhaseLaw:
    """The phase-indexed outer law around a :class:`GAController` design.

    Parameters
    ----------
    ctrl : GAController
        The design (its reference is used as a path; ``xi1_r`` must be strictly monotone on
        ``[0, T]``).
    contact : ContactBound, optional
        Keep the model's ground force on the stance foot in the friction cone by limiting ``w``, as
        the sampled-data LQR does (:class:`controller_fmu.sampled.ContactBound`; None: no bound).
    pole : float
        Double pole ``-pole`` [1/s] of the output ``y = xi3 - P(xi1)``: ``kp_y = pole^2``,
        ``kd_y = 2 pole`` (default 20 1/s: slower than the constraint joints' PD, 40 1/s).

    Raises
    ------
    DesignError
        ``xi1_r`` is not strictly monotone on ``[0, T]`` (the phase would not be unique).
    """

    law_name = "phase-indexed path law"

    def __init__(self, ctrl: GAController, pole: float = 20.0, blend_rate: float = 0.0, contact=None,
                 stride_gain: float = 0.0):
        if not isinstance(ctrl, GAController):
            raise TypeError(f"ctrl must be a GAController, got {type(ctrl).__name__}")
        self.ctrl = ctrl
        self.pole = _positive("pole", pole, "1/s")
        self.kp_y, self.kd_y = self.pole ** 2, 2.0 * self.pole
        # blended after a heel strike: the path error and the swing-side constraint joints (chain
        # joints past the GA joint); the stance-side joints carry the walker and are corrected at
        # once (blended, the stance knee sags and the swing foot dips 13 mm below the ground)
        self._blend_mask = [True] + [int(j) + 1 > ctrl.coords.ga_joint for j in ctrl.coords.r]
        self.contact = contact
        self._cone = None if contact is None else (float(contact.mu), float(contact.normal_min))
        self.blend_rate = float(blend_rate)
        if not (math.isfinite(self.blend_rate) and self.blend_rate >= 0):
            raise ValueError(f"blend_rate = {blend_rate!r} 1/s must be finite and >= 0 (0: no blending)")
        self.n, self.T = ctrl.n, ctrl.T
        T = ctrl.T
        tn = ChebTable.nodes(T, 160)
        x1 = np.array([ctrl._table(t)[2 * ctrl.n] for t in tn])
        self._x1 = ChebTable.fit(T, tn, x1[:, None], 120)
        self._x1d = self._x1.derivative(1)
        self._x1dd = self._x1.derivative(2)
        tg = np.linspace(0.0, T, 801)
        rate = self._x1d.many(tg)[:, 0]
        if not (np.all(rate > 0) or np.all(rate < 0)):
            i = int(np.argmin(np.abs(rate)))
            raise DesignError(f"phase law: xi1_r is not strictly monotone on [0, T] (its rate is "
                              f"{rate[i]:.3g} at t = {tg[i]:.4g} s): the phase would not be unique")
        self._sign = 1.0 if rate[0] > 0 else -1.0
        self.x1_0, self.x1_T = float(self._x1(0.0)[0]), float(self._x1(T)[0])
        # step-to-step control of the speed: a bump eps sin(pi tau / T) on the path changes what a step
        # adds to xi2^2 / 2 by eps * Gamma (first order); eps is set at each heel strike from the
        # measured post-impact angular momentum, towards the zero dynamics' fixed point
        self.stride_gain = float(stride_gain)
        if not (math.isfinite(self.stride_gain) and 0.0 <= self.stride_gain <= 1.0):
            raise ValueError(f"stride_gain = {stride_gain!r} must be in [0, 1] (0: off, 1: dead-beat)")
        tq = np.linspace(0.0, T, 801)
        dens = []
        for tt in tq:
            y = ctrl.ref.sol(tt)
            d11 = ctrl.lin.fast.d11_d12(float(y[1]))[0]
            dens.append(math.sin(math.pi * tt / T) * d11 * self._x1d(tt)[0])
        self.stride_sensitivity = float(np.trapezoid(dens, tq))
        from .periodic import zero_dynamics_gait
        try:
            zd = zero_dynamics_gait(ctrl)
            self.zero_dynamics = zd
            self.zeta_target = 0.5 * zd.xi2_plus ** 2 if zd.exists else math.nan
        except (ArithmeticError, ValueError):
            self.zero_dynamics = None
            self.zeta_target = math.nan
        self._tau = 0.0
        self.design_time = 0.0

    # ------------------------------------------------------------------ phase
    def phase(self, xi1: float, guess: float = None) -> float:
        """``tau`` in ``[0, T]`` with ``xi1_r(tau) = xi1`` (clamped at the ends); Newton's method from
        ``guess`` (default: linear in ``xi1`` between the ends)."""
        T = self.T
        if self._sign * (xi1 - self.x1_0) <= 0.0:
            return 0.0
        if self._sign * (xi1 - self.x1_T) >= 0.0:
            return T
        # from the linear guess, not from the last phase: the result does not depend on the history
        # of calls (an FMU and the library loop evaluate the law equally often, but need not)
        tau = T * (xi1 - self.x1_0) / (self.x1_T - self.x1_0) if guess is None else guess
        for _ in range(30):
            r = self._x1(tau)[0] - xi1
            d = self._x1d(tau)[0]
            step = r / d
            tau = min(T, max(0.0, tau - step))
            if abs(step) < 1e-13 * max(1.0, T):
                break
        return tau

    # ------------------------------------------------------------------ law
    def step_start(self, q, qd):
        """At a heel strike (the first output of a step): ``(eps, errors)``, the path bump of the
        step-to-step control (0 when off or without a fixed point) and the post-impact errors to blend
        (:meth:`errors`)."""
        eps = 0.0
        if self.stride_gain > 0 and math.isfinite(self.zeta_target) and self.stride_sensitivity != 0:
            D = self.ctrl.chain._mass_matrix(np.asarray(q, dtype=float))
            H = float(D[0] @ np.asarray(qd, dtype=float))         # angular momentum about the foot
            eps = -self.stride_gain * (0.5 * H * H - self.zeta_target) / self.stride_sensitivity
            lim = 0.05 * abs(self.ctrl.ref.xi3(0.0))   # bounded: large early errors are corrected over a few steps
            eps = max(-lim, min(lim, eps))
        return eps, self.errors(q, qd)

    def errors(self, q, qd):
        """The errors the law steers to zero at ``(q, qd)``: ``((y, y'), (rho_j, rhod_j) ...)``, the path
        error and the constraint joints' errors (for the blend after a heel strike)."""
        ctrl = self.ctrl
        fast = ctrl.lin.fast
        g = ctrl.coords.g
        q1, h = float(q[0]), float(q[g])
        q1d, hd = float(qd[0]), float(qd[g])
        p, dp, _, d11, d12, G1, (g0, g1), _ = fast.all_terms_list(q1, h)
        xi1 = q1 + ctrl.lin.F(h)
        tau = self.phase(xi1)
        x4r = ctrl.ref.profile.xi4(tau)
        P1 = x4r / self._x1d(tau)[0]
        y = -G1 - ctrl.ref.profile.xi3(tau)
        yd = -(g0 * q1d + g1 * hd) - P1 * (d11 * q1d + d12 * hd) / d11
        out = [(y, yd)]
        for k, j in enumerate(ctrl.coords.r):
            out.append((float(q[j]) - p[k], float(qd[j]) - dp[k] * hd))
        return out

    def _evaluate(self, t, q, qd, blend=None) -> ControllerOutput:
        """The law for the measured state (the phase comes from the state; ``t``, the time since the
        step's start, only times the blend).  ``blend``: the post-impact errors of :meth:`errors`, steered
        to zero along :func:`controller_fmu.controller.blend_trajectory` at ``blend_rate``."""
        ctrl = self.ctrl
        fast = ctrl.lin.fast
        g = ctrl.coords.g
        q1, h = float(q[0]), float(q[g])
        q1d, hd = float(qd[0]), float(qd[g])
        p, dp, ddp, d11, d12, G1, (g0, g1), (H00, H01, H11) = fast.all_terms_list(q1, h)
        xi1 = q1 + ctrl.lin.F(h)
        xi2 = d11 * q1d + d12 * hd
        xi3 = -G1
        xi4 = -(g0 * q1d + g1 * hd)
        if self._sign * (xi1 - self.x1_T) >= 0.0:
            return ctrl._evaluate(self.T + 1.0, q, qd)          # past the path's end: hold
        tau = self.phase(xi1)
        self._tau = tau
        x2r, x3r, x4r, wr = ctrl.ref.profile.values(tau)
        r1 = self._x1d(tau)[0]
        r2 = self._x1dd(tau)[0]
        P1 = x4r / r1
        P2 = (wr * r1 - x4r * r2) / (r1 * r1 * r1)
        eps = 1e-6
        dd11 = (fast.d11_d12(h + eps)[0] - fast.d11_d12(h - eps)[0]) / (2.0 * eps)
        x1d = xi2 / d11
        x1dd = xi3 / d11 - xi2 * dd11 * hd / (d11 * d11)
        y = xi3 - x3r
        yd = xi4 - P1 * x1d
        kb = None
        w0 = 0.0
        eps, errs = (0.0, None) if blend is None else blend
        if eps != 0.0:
            # the path bump eps sin(pi tau / T), tau the phase: y is measured from the bumped path
            T = self.T
            a = math.pi / T
            s_, c_ = math.sin(a * tau), math.cos(a * tau)
            taud = x1d / r1
            taudd = (x1dd - r2 * taud * taud) / r1
            y -= eps * s_
            yd -= eps * a * c_ * taud
            w0 += eps * (-a * a * s_ * taud * taud + a * c_ * taudd)
        if errs is not None and self.blend_rate > 0:
            lam = self.blend_rate
            kb = [blend_trajectory(e0, e0d, lam, t) if on else (0.0, 0.0, 0.0)
                  for on, (e0, e0d) in zip(self._blend_mask, errs)]
            yd_, ydd_, yddd_ = kb.pop(0)
            y -= yd_
            yd -= ydd_
            w0 += yddd_
        w = w0 + P2 * x1d * x1d + P1 * x1dd - self.kp_y * y - self.kd_y * yd
        out = ctrl._evaluate(tau, q, qd, w=w, blend=kb, cone=self._cone)
        # the reference's rates at the gait's pace (the zero dynamics' fixed point, :meth:`pace`)
        return out._replace(qd_ref=out.qd_ref * self.pace(tau))

    def evaluate(self, t, q, qd) -> ControllerOutput:
        """The law for the measured state (validated like :meth:`GAController.evaluate`)."""
        t = self.ctrl._time(t)
        q, qd = self.ctrl._state(q, qd)
        return self._evaluate(t, q, qd)

    def pace(self, tau: float) -> float:
        """The gait's pace against the reference's at the phase ``tau``: ``xi2`` of the zero dynamics'
        fixed point over the reference's ``xi2_r(tau)`` (1 when there is no fixed point).  Along the path
        ``xi2^2 / 2`` changes by the same amount at any speed, so the gait's ``xi2`` at ``tau`` is
        ``sqrt(xi2+^2 + xi2_r(tau)^2 - xi2_r(0)^2)``."""
        zd = self.zero_dynamics
        if zd is None or not zd.exists:
            return 1.0
        x0, x = self.ctrl.ref.xi2(0.0), self.ctrl.ref.xi2(tau)
        v = zd.xi2_plus ** 2 + x * x - x0 * x0
        return math.sqrt(max(v, 0.0)) / abs(x)

    def reference(self, t):
        """``(q_ref, qd_ref)`` at the last phase (``t`` is not used once the law has run), the rates at
        the gait's own pace (:meth:`pace`): where the walker starts, it starts on its periodic gait."""
        q, qd = self.ctrl.reference(self._tau)
        return q, qd * self.pace(self._tau)

    def report(self) -> dict:
        return {"law": self.law_name, "pole": self.pole, "blend_rate": self.blend_rate,
                "stride_gain": self.stride_gain, "stride_sensitivity": self.stride_sensitivity,
                "zeta_target": self.zeta_target,
                "contact": None if self.contact is None else self.contact.__dict__.copy(),
                "xi1_start": self.x1_0, "xi1_end": self.x1_T}

    def __getattr__(self, name):
        if name in ("ctrl", "__setstate__"):
            raise AttributeError(name)
        return getattr(self.ctrl, name)
