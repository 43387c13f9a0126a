"""Theorem 1's torque map: the joint torques that realize the GA's virtual input ``w`` on the n-link.

Every outer law of the project (Theorem 3, the sampled-data LQR, the phase-indexed path law, the
designed-gait law) computes a virtual input ``w`` for the GA's ``xi4' = w`` of (54); this map turns it into
the torques ``tau_2..tau_n`` at the measured state:

* the constraint joints follow their virtual constraints by a computed-torque PD in the barred
  coordinates, ``taubar_j = phi_j'' qd_ga^2 - kp rho_j - kd rhod_j`` (``rho_j = q_j - phi_j(q_ga)``; after a
  heel strike a law may steer ``rho_j`` along a decaying trajectory instead, ``blend``);
* the GA joint's ``taubar_2`` solves ``xi4' = w`` exactly: with (34) ``qdd_bar = B^{-1}(taubar + A)`` and
  ``qdd_1`` from the unactuated row, ``xi4' = -qbar_dot^T Hess(Gbar1) qbar_dot - grad Gbar1 . (qdd_1, qdd_ga)``
  is affine in ``taubar_2``;
* optionally the stance foot's ground force (affine in ``taubar_2`` at the state) is kept in a friction cone
  (``cone = (mu, f_min)``, :func:`cone_limit`) by moving ``taubar_2``; the ``w`` applied is returned;
* the physical torques by (37): ``tau = Dred qdd_{2..n} + bred``.

The GA row of ``B`` is full and the constraint rows are ``(-phi_j', e_j)``, so ``B X = A`` is solved in
closed form (arrow matrix).  All on plain floats (no numpy per call).
"""
from __future__ import annotations

import math

__all__ = ["TorqueMap", "cone_limit", "blend_trajectory"]


def cone_limit(x: float, f0, f1, mu: float, f_min: float) -> float:
    """``x`` moved as little as possible so that the force ``F = f0 + x f1`` (``(F_x, F_y)`` [N],
    affine in the scalar ``x``) satisfies ``F_y >= f_min`` and ``|F_x| <= mu F_y`` (a floor that
    pushes with at least ``f_min`` and Coulomb friction ``mu``).  If no ``x`` satisfies all three,
    the ``x`` with the smallest largest violation [N]; if that is unbounded, ``x`` unchanged."""
    rows = ((f_min - f0[1], -f1[1]),
            (f0[0] - mu * f0[1], f1[0] - mu * f1[1]),
            (-f0[0] - mu * f0[1], -f1[0] - mu * f1[1]))        # a + b x <= 0
    lo, hi = -math.inf, math.inf
    feasible = True
    for a, b in rows:
        if b > 0.0:
            hi = min(hi, -a / b)
        elif b < 0.0:
            lo = max(lo, -a / b)
        elif a > 0.0:
            feasible = False
    if feasible and lo <= hi:
        return hi if x > hi else (lo if x < lo else x)
    best, arg = math.inf, x
    for i in range(3):
        for j in range(i + 1, 3):
            (ai, bi), (aj, bj) = rows[i], rows[j]
            if bi != bj:
                xc = (aj - ai) / (bi - bj)
                v = max(a + b * xc for a, b in rows)
                if v < best:
                    best, arg = v, xc
    return arg


def blend_trajectory(e0: float, e0d: float, lam: float, t: float):
    """``(e_d, e_d', e_d'')`` at ``t`` of ``e_d = (e0 + (e0d + lam e0) t) exp(-lam t)``: the critically
    damped decay from the error ``e0`` and its rate ``e0d`` (both matched at ``t = 0``) to zero."""
    b = e0d + lam * e0
    x = math.exp(-lam * t)
    return ((e0 + b * t) * x, (e0d - lam * b * t) * x, (-2.0 * lam * b + lam * lam * (e0 + b * t)) * x)


class TorqueMap:
    """The torque map of one chain and GA embedding.

    Parameters
    ----------
    chain : LinkChain
        The controller's model.
    coords : GACoordinates
        The embedding's coordinates (GA joint, constraint joints).
    kp, kd : float
        PD gains [1/s^2], [1/s] of the constraint joints.
    """

    def __init__(self, chain, coords, kp: float, kd: float):
        self.chain = chain
        self.n = chain.n
        self.kp, self.kd = float(kp), float(kd)
        self._g = int(coords.g)
        self._r = [int(j) for j in coords.r]
        self._aperm = [int(j) for j in coords.aperm]
        self._s = chain._d.s.tolist()
        self._mg = chain.total_mass * chain.g

    def reduced(self, q, qd):
        """Spong's reduced model at ``(q, qd)`` (lists): ``(Dred, bred, D12, d11, b0)`` with
        ``tau = Dred qdd_{2..n} + bred``."""
        D, b = self.chain._mass_bias(q, qd)      # generated code, cached by the chain
        D0 = D[0]
        d11 = D0[0]
        b0 = b[0]
        m = self.n - 1
        D12 = D0[1:]
        Dred = [[D[i + 1][j + 1] - D12[i] * D12[j] / d11 for j in range(m)] for i in range(m)]
        bred = [b[i + 1] - D12[i] * (b0 / d11) for i in range(m)]
        return Dred, bred, D12, d11, b0

    def hold(self, q, qd, q_target, kp, kd):
        """Spong's collocated computed torque holding the actuated joints at ``q_target`` (the pivot free)."""
        Dred, bred, _, _, _ = self.reduced(q, qd)
        m = self.n - 1
        qdd = [-kp * (q[i + 1] - q_target[i + 1]) - kd * qd[i + 1] for i in range(m)]
        return [sum(Dr[j] * qdd[j] for j in range(m)) + bred[i] for i, Dr in enumerate(Dred)]

    def __call__(self, q, qd, p, dp, ddp, grad, hess, w, blend=None, cone=None, reduced=None, qdd_ga=None):
        """``(tau (list of n-1), w applied)`` for the virtual input ``w`` at the state ``(q, qd)`` (lists).

        ``p, dp, ddp``: the constraints and their derivatives at ``q_ga`` (lists, constraint-joint order);
        ``grad = (dG1/dqbar1, dG1/dqbar2)``, ``hess = (H11, H12, H22)`` of ``Gbar1`` on the manifold;
        ``blend``: per constraint joint ``(e_d, e_d', e_d'')`` (the post-impact decay) or None;
        ``cone``: ``(mu, f_min)`` or None.  ``qdd_ga``: instead of ``w``, the GA joint's acceleration to
        realize (the GA's collocated linearization: ``qdd_ga`` is affine in ``taubar_2`` with the slope
        ``1 / det B``, which needs ``det B != 0`` only); ``w`` is then ignored and the one that results is
        returned.
        """
        n, g = self.n, self._g
        m = n - 1
        Dred, bred, D12, d11, b0 = self.reduced(q, qd) if reduced is None else reduced
        hd = qd[g]
        q1d = qd[0]
        g0, g1 = grad
        H00, H01, H11 = hess
        aperm = self._aperm
        rowB = Dred[g - 1]
        # B X = A with B[0] = Dred[g-1, aperm], B[k] = (-dp[k-1] at col 0, 1 at col k), k >= 1;
        # A[:, 0] = (-bred[g-1], ddp hd^2 - kp qbar_r - kd qbar_r'), A[:, 1] = (1, 0, ..., 0)
        kp, kd = self.kp, self.kd
        r = self._r
        den = rowB[aperm[0]]
        num = -bred[g - 1]
        Ak = []
        for k in range(1, m):
            bk = rowB[aperm[k]]
            dpk = dp[k - 1]
            j = r[k - 1]
            if blend is None:
                a_k = ddp[k - 1] * hd * hd - kp * (q[j] - p[k - 1]) - kd * (qd[j] - dpk * hd)
            else:
                # after a heel strike the constraint error is steered to zero along a decaying
                # trajectory from its post-impact value (blend_trajectory) instead of at once
                ed, edd, eddd = blend[k - 1]
                a_k = (ddp[k - 1] * hd * hd - kp * (q[j] - p[k - 1] - ed)
                       - kd * (qd[j] - dpk * hd - edd) + eddd)
            Ak.append(a_k)
            den += bk * dpk
            num -= bk * a_k
        x00 = num / den
        x01 = 1.0 / den
        qa0 = [0.0] * m
        qa1 = [0.0] * m
        qa0[aperm[0]] = x00
        qa1[aperm[0]] = x01
        for k in range(1, m):
            dpk = dp[k - 1]
            qa0[aperm[k]] = Ak[k - 1] + dpk * x00
            qa1[aperm[k]] = dpk * x01
        s0 = b0
        s1 = 0.0
        for i in range(m):
            s0 += D12[i] * qa0[i]
            s1 += D12[i] * qa1[i]
        qdd1_0 = -s0 / d11
        qdd1_1 = -s1 / d11
        c_0 = -g0 * qdd1_0 - g1 * qa0[g - 1]
        c_1 = -g0 * qdd1_1 - g1 * qa1[g - 1]
        c0 = c_0 - (H00 * q1d * q1d + 2.0 * H01 * q1d * hd + H11 * hd * hd)
        if qdd_ga is None:
            tb2 = (w - c0) / c_1
        else:
            tb2 = (qdd_ga - qa0[g - 1]) / qa1[g - 1]
            w = c0 + c_1 * tb2
        if cone is not None:
            # the ground force is affine in taubar2 at this state: keep it in the friction cone
            f0, f1 = self.ground_force_affine(q, qd, qdd1_0, qa0, qdd1_1, qa1)
            tb2c = cone_limit(tb2, f0, f1, cone[0], cone[1])
            if tb2c != tb2:
                tb2 = tb2c
                w = c0 + c_1 * tb2
        qdd = [qa0[i] + tb2 * qa1[i] for i in range(m)]
        tau = [sum(Dr[j] * qdd[j] for j in range(m)) + bred[i] for i, Dr in enumerate(Dred)]
        return tau, w

    def ground_force_affine(self, q, qd, qdd1_0, qa0, qdd1_1, qa1):
        """The model's ground force on the stance foot at ``(q, qd)`` as ``f0 + taubar2 f1`` (each
        ``(F_x, F_y)`` [N]) for the accelerations ``(qdd1_0 + taubar2 qdd1_1, qa0 + taubar2 qa1)``
        of the torque map: ``F = M a_com + (0, M g)`` (:func:`plant_fmu.contact.ground_force`), linear
        in the accelerations at a given state, so exact (plain floats)."""
        s, mg = self._s, self._mg
        th = thd = a0 = a1 = 0.0
        x0 = y0 = x1 = y1 = 0.0
        for i, sa in enumerate(s):
            th += q[i]
            thd += qd[i]
            if i == 0:
                a0 += qdd1_0
                a1 += qdd1_1
            else:
                a0 += qa0[i - 1]
                a1 += qa1[i - 1]
            c, sn = math.cos(th), math.sin(th)
            v2 = thd * thd
            x0 += sa * (sn * v2 - c * a0)
            y0 -= sa * (sn * a0 + c * v2)
            x1 -= sa * c * a1
            y1 -= sa * sn * a1
        return (x0, y0 + mg), (x1, y1)
