"""Bezier polynomials: the curves of a designed gait and its virtual constraints.

A Bezier polynomial of degree ``M`` with coefficients ``a_0 .. a_M`` is

    B(u) = sum_k a_k C(M, k) u^k (1 - u)^(M - k),

so ``B(0) = a_0``, ``B(1) = a_M``, ``B'(0) = M (a_1 - a_0)``, ``B'(1) = M (a_M - a_{M-1})``: the end values
and end slopes are read off the first and last two coefficients, which is why hybrid zero dynamics
designs use them (Westervelt, Grizzle and Chevallereau, *Feedback Control of Dynamic Bipedal Robot
Locomotion*, ch. 6).  The polynomial is defined for every real ``u``; a gait evaluates it slightly
outside ``[0, 1]`` only (the GA joint may overshoot its end angles by a few percent).
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

__all__ = ["bernstein", "bernstein_at", "bernstein_grid", "bezier", "elevate", "BezierConstraint"]


@lru_cache(maxsize=64)
def bernstein_grid(M: int, K: int):
    """:func:`bernstein` on the K Chebyshev-Lobatto points of [0, 1] (cached, read-only)."""
    x = -np.cos(np.pi * np.arange(K) / (K - 1))
    s = 0.5 * (x + 1.0)
    s[0], s[-1] = 0.0, 1.0
    out = bernstein(M, s)
    for a in out:
        a.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _binomials(M: int):
    return tuple(float(math.comb(M, k)) for k in range(M + 1))


def bernstein(M: int, u, derivatives: int = 2):
    """The Bernstein basis of degree ``M`` at the points ``u`` and its derivatives.

    Returns a tuple of ``derivatives + 1`` arrays of shape ``(len(u), M + 1)``: ``B[d][i, k]`` is the
    ``d``-th derivative of the ``k``-th basis polynomial at ``u[i]``, so ``B[d] @ a`` is the ``d``-th
    derivative of the Bezier polynomial with coefficients ``a``.
    """
    u = np.atleast_1d(np.asarray(u, dtype=float))
    out = []
    for d in range(derivatives + 1):
        m = M - d
        B = np.zeros((u.size, M + 1))
        if m < 0:
            out.append(B)
            continue
        kk = np.arange(m + 1)
        base = np.asarray(_binomials(m)) * u[:, None] ** kk * (1.0 - u)[:, None] ** (m - kk)
        # d-th derivative: M!/(M-d)! sum_k base_k * (forward difference of order d of a)_k
        scale = float(math.perm(M, d))
        for i in range(d + 1):
            w = scale * (-1) ** (d - i) * math.comb(d, i)
            B[:, i:i + m + 1] += w * base
        out.append(B)
    return tuple(out)


def bernstein_at(M: int, u: float, derivatives: int = 1) -> tuple:
    """:func:`bernstein` at one point ``u`` as lists of floats: ``derivatives + 1`` lists of ``M + 1`` values,
    ``B[d][k]`` the ``d``-th derivative of the ``k``-th basis polynomial at ``u``.

    The same arithmetic in the same order as :func:`bernstein` (each basis value ``C(m, k) u^k (1 - u)^(m - k)``,
    the derivatives' weighted differences added in the same sequence), so the values are bitwise equal; for a
    per-sample hot path, where numpy's per-call overhead on vectors of a few entries dominates.
    """
    u = float(u)
    v = 1.0 - u
    pu = [u ** k for k in range(M + 1)]
    pv = [v ** k for k in range(M + 1)]
    if derivatives == 1 and M >= 1:       # the weights -M, M of the first difference, unrolled
        c0, c1 = _binomials(M), _binomials(M - 1)
        b1 = [c1[k] * pu[k] * pv[M - 1 - k] for k in range(M)]
        w = float(M)
        B1 = [0.0 + -w * b for b in b1]
        B1.append(0.0)
        for k in range(M):
            B1[k + 1] += w * b1[k]
        return [0.0 + c0[k] * pu[k] * pv[M - k] for k in range(M + 1)], B1
    out = []
    for d in range(derivatives + 1):
        m = M - d
        if m < 0:
            out.append([0.0] * (M + 1))
            continue
        c = _binomials(m)
        base = [c[k] * pu[k] * pv[m - k] for k in range(m + 1)]
        if d == 0:                       # the weight is 1.0: 0.0 + 1.0 * b
            out.append([0.0 + b for b in base])
            continue
        scale = float(math.perm(M, d))
        B = [0.0] * (M + 1)
        for i in range(d + 1):
            w = scale * (-1) ** (d - i) * math.comb(d, i)
            for k in range(m + 1):
                B[i + k] += w * base[k]
        out.append(B)
    return tuple(out)


def dot(b, a) -> float:
    """``sum_k b[k] a[k]`` of two float sequences, added from the first term on (as numpy adds a short
    basis row times coefficients)."""
    r = 0.0
    for x, y in zip(b, a):
        r += x * y
    return r


def bezier(a, u):
    """``(B(u), B'(u), B''(u), B'''(u))`` of the Bezier polynomial with coefficients ``a`` at a scalar ``u``
    (de Casteljau on the coefficient differences; plain floats)."""
    a = [float(v) for v in a]
    M = len(a) - 1
    out = []
    coef = a
    fac = 1.0
    for d in range(4):
        m = M - d
        if m < 0:
            out.append(0.0)
            continue
        b = list(coef)
        v = 1.0 - u
        for r in range(1, m + 1):
            for k in range(m + 1 - r):
                b[k] = v * b[k] + u * b[k + 1]
        out.append(fac * b[0])
        fac *= m
        coef = [coef[k + 1] - coef[k] for k in range(m)]
    return tuple(out)


def elevate(a, degree: int) -> np.ndarray:
    """The coefficients of the same polynomial at a higher ``degree`` (exact degree elevation)."""
    a = np.asarray(a, dtype=float)
    M = a.size - 1
    if degree < M:
        raise ValueError(f"cannot lower the degree of a Bezier polynomial from {M} to {degree}")
    while a.size - 1 < degree:
        m = a.size - 1
        b = np.empty(m + 2)
        b[0], b[-1] = a[0], a[-1]
        k = np.arange(1, m + 1)
        b[1:-1] = (k / (m + 1)) * a[k - 1] + (1.0 - k / (m + 1)) * a[k]
        a = b
    return a


class BezierConstraint:
    """A virtual constraint ``q_j = phi(q_ga)`` given as a Bezier polynomial in the normalized GA angle
    ``u = (q_ga - h0) / (hT - h0)``.

    It has the interface of :mod:`controller_fmu.constraints` (``value``, ``d1``, ``d2``, ``d3`` and the
    call ``c(h) -> (phi, phi', phi'')``, derivatives with respect to ``q_ga``).

    Parameters
    ----------
    alpha : sequence of float
        Coefficients [rad] (degree ``len(alpha) - 1 >= 1``).
    h0, hT : float
        GA-joint angles [rad] that ``u = 0`` and ``u = 1`` stand for (``h0 != hT``).
    """

    def __init__(self, alpha, h0: float, hT: float):
        a = np.asarray(alpha, dtype=float).reshape(-1)
        if a.size < 2 or not np.all(np.isfinite(a)):
            raise ValueError(f"BezierConstraint needs at least two finite coefficients, got {alpha!r}")
        if not (math.isfinite(h0) and math.isfinite(hT)) or h0 == hT:
            raise ValueError(f"BezierConstraint needs finite, different h0 and hT, got {h0!r}, {hT!r}")
        self.alpha = a
        self.h0, self.hT = float(h0), float(hT)
        self._inv = 1.0 / (self.hT - self.h0)
        self._a = a.tolist()
        M = a.size - 1
        # power-basis coefficients in u (Horner per call: cheaper than de Casteljau on the hot path)
        P = np.zeros(M + 1)
        c = _binomials(M)
        for k in range(M + 1):
            # C(M,k) u^k (1-u)^(M-k) = C(M,k) sum_i C(M-k,i) (-1)^i u^(k+i)
            for i in range(M - k + 1):
                P[k + i] += a[k] * c[k] * math.comb(M - k, i) * (-1) ** i
        self._p = P[::-1].tolist()                      # highest power first
        self._p1 = (np.polyder(P[::-1], 1) * self._inv).tolist() if M >= 1 else [0.0]
        self._p2 = (np.polyder(P[::-1], 2) * self._inv ** 2).tolist() if M >= 2 else [0.0]
        self._p3 = (np.polyder(P[::-1], 3) * self._inv ** 3).tolist() if M >= 3 else [0.0]

    bound = True

    @staticmethod
    def _horner(c, u):
        v = 0.0
        for x in c:
            v = v * u + x
        return v

    def __call__(self, h):
        u = (h - self.h0) * self._inv
        return self._horner(self._p, u), self._horner(self._p1, u), self._horner(self._p2, u)

    def value(self, h):
        return self(h)[0]

    def d1(self, h):
        return self(h)[1]

    def d2(self, h):
        return self(h)[2]

    def d3(self, h):
        return self._horner(self._p3, (h - self.h0) * self._inv)

    def __repr__(self):
        return f"BezierConstraint({self._a!r}, h0={self.h0!r}, hT={self.hT!r})"
