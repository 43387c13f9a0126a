"""Partial exact linearization (53)-(54) of the GA and its inverse map.

With ``dbar11, dbar12`` the first row of the GA inertia matrix and ``Gbar1`` the first entry of the
GA gravity vector (both rows agree between the paper's and the Lagrangian GA, docs/paper_notes.md §7),
evaluated on the manifold at ``qbar = (qbar1, qbar2)``:

    xi1 = qbar1 + F(qbar2),     F(h) = int_{h0}^{h} dbar12(s) / dbar11(s) ds     (docs/paper_notes.md §4)
    xi2 = dbar11 qbar1_dot + dbar12 qbar2_dot        (angular momentum about the pivot)
    xi3 = -Gbar1(qbar)                                (= -M g x_com)
    xi4 = -grad Gbar1 . qbar_dot
    w   = xi4' = -qbar_dot^T Hess(Gbar1) qbar_dot - grad Gbar1 . qbar_ddot

so that (54) ``xi1' = xi2 / dbar11(qbar2), xi2' = xi3, xi3' = xi4, xi4' = w`` along the GA.  The
lower limit ``h0`` (start of the step) only shifts xi1 by a constant.

``F`` is precomputed once as the antiderivative of a Chebyshev interpolant of ``dbar12/dbar11`` on
a domain slightly wider than the step (:class:`PartialLinearization`).  Outside that domain it is
continued by Gauss-Legendre quadrature of the exact integrand from the nearest domain end, so it
stays correct, just slower (docs/paper_notes.md §9: the constraints must not be evaluated far outside).

The inverse map ``(xi1, xi3) -> (qbar1, qbar2)`` is local (a second pre-image lies near the start
of the default step): :meth:`PartialLinearization.inverse` is Newton's method from a warm start with
the Jacobian

    J = d(xi1, xi3)/d(qbar1, qbar2) = [[1, dbar12/dbar11], [-dGbar1/dqbar1, -dGbar1/dqbar2]].
"""
from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import chebyshev as C

from .ga import GeneralizedAcrobot

__all__ = ["InverseMapError", "PartialLinearization", "cheb_coefficients"]


class InverseMapError(ArithmeticError):
    """Newton's method for the inverse map (xi1, xi3) -> (qbar1, qbar2) did not converge."""


_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)


def cheb_coefficients(x: np.ndarray, values: np.ndarray, degree: int) -> np.ndarray:
    """Chebyshev coefficients (degree + 1, ...) from samples at the first-kind Chebyshev points
    ``x`` (any order) of ``[-1, 1]``: ``c_k = (2/K) sum_j f_j T_k(x_j)``, ``c_0`` halved."""
    K = x.size
    Tk = np.cos(np.arange(degree + 1)[:, None] * np.arccos(np.clip(x, -1.0, 1.0))[None, :])
    c = (2.0 / K) * (Tk @ values)
    c[0] *= 0.5
    return c


class PartialLinearization:
    """The transformation (53) of one GA, with F precomputed.

    Parameters
    ----------
    ga : GeneralizedAcrobot
    h0 : float
        Lower limit of the xi1 integral (the GA angle at the start of the step) [rad].
    h_lo, h_hi : float
        Domain of the Chebyshev interpolant of ``dbar12/dbar11`` (must contain ``h0``).
    degree : int, optional
        Degree of the interpolant (default 48; the test measures the error against adaptive
        quadrature: < 1e-13 on the default step).
    """

    def __init__(self, ga: GeneralizedAcrobot, h0: float, h_lo: float, h_hi: float,
                 degree: int = 48):
        if not (h_lo < h_hi and h_lo <= h0 <= h_hi):
            raise ValueError(f"need h_lo < h_hi and h0 in [h_lo, h_hi], got h0={h0}, "
                             f"domain [{h_lo}, {h_hi}]")
        self.ga = ga
        self.fast = ga.fast
        self.h0 = float(h0)
        self.domain = (float(h_lo), float(h_hi))
        nodes = np.cos(np.pi * (np.arange(degree + 1) + 0.5) / (degree + 1))
        hs = 0.5 * (h_lo + h_hi) + 0.5 * (h_hi - h_lo) * nodes
        vals = np.array([self.ratio(h) for h in hs])
        coef = cheb_coefficients(nodes, vals, degree)
        self._ratio_cheb = C.Chebyshev(coef, domain=[h_lo, h_hi])
        anti = self._ratio_cheb.integ(lbnd=self.h0)
        self._F = anti
        # fast evaluation: T_k(x) = cos(k arccos x) on [-1, 1]
        self._Fcoef = anti.coef
        self._Fk = np.arange(anti.coef.size)
        self._mid = 0.5 * (h_lo + h_hi)
        self._half = 0.5 * (h_hi - h_lo)

    # ------------------------------------------------------------------ scalar pieces
    def ratio(self, h: float) -> float:
        """The integrand ``dbar12(h) / dbar11(h)`` (exact)."""
        d11, d12 = self.fast.d11_d12(h)
        return d12 / d11

    def F(self, h: float) -> float:
        """``F(h) = int_{h0}^{h} dbar12/dbar11 ds``."""
        x = (h - self._mid) / self._half
        if -1.0 <= x <= 1.0:
            return float(self._Fcoef @ np.cos(self._Fk * math.acos(x)))
        end = self.domain[1] if x > 1.0 else self.domain[0]
        xe = 1.0 if x > 1.0 else -1.0
        base = float(self._Fcoef @ np.cos(self._Fk * math.acos(xe)))
        s = 0.5 * (end + h) + 0.5 * (h - end) * _GL_X
        return base + 0.5 * (h - end) * float(_GL_W @ np.array([self.ratio(v) for v in s]))

    def xi(self, qbar1, qbar2, qbar1_dot, qbar2_dot):
        """``xi (4,)`` of (53) at the GA state (on the manifold)."""
        d11, d12 = self.fast.d11_d12(qbar2)
        G1, grad = self.fast.gravity1(qbar1, qbar2)
        return np.array([qbar1 + self.F(qbar2),
                         d11 * qbar1_dot + d12 * qbar2_dot,
                         -G1,
                         -(grad[0] * qbar1_dot + grad[1] * qbar2_dot)])

    def jacobian(self, qbar1, qbar2):
        """``J = d(xi1, xi3)/d(qbar1, qbar2)`` (2, 2)."""
        d11, d12 = self.fast.d11_d12(qbar2)
        _, grad = self.fast.gravity1(qbar1, qbar2)
        return np.array([[1.0, d12 / d11], [-grad[0], -grad[1]]])

    def w_from_acceleration(self, qbar, qbar_dot, qbar_ddot) -> float:
        """``w = xi4'`` from the GA acceleration: ``-qd^T Hess qd - grad . qdd``."""
        _, grad, H = self.fast.gravity1(qbar[0], qbar[1], hessian=True)
        qd = np.asarray(qbar_dot, dtype=float)
        return float(-(qd @ H @ qd) - grad @ np.asarray(qbar_ddot, dtype=float))

    def w_paper(self, qbar, qbar_dot, taubar2) -> float:
        """``w`` of (53) with the paper's GA (second row input ``taubar2 = tau_ga``)."""
        return self.w_from_acceleration(qbar, qbar_dot,
                                        self.ga.paper_acceleration(qbar, qbar_dot, taubar2))

    def rhs54(self, xi, qbar2, w):
        """Right-hand side of (54): ``(xi2/dbar11(qbar2), xi3, xi4, w)``."""
        d11, _ = self.fast.d11_d12(qbar2)
        return np.array([xi[1] / d11, xi[2], xi[3], w])

    # ------------------------------------------------------------------ inverse map
    def inverse(self, xi1, xi3, guess, tol: float = 1e-13, maxiter: int = 30):
        """``(qbar1, qbar2)`` with ``xi1(qbar) = xi1``, ``xi3(qbar) = xi3``, by Newton from ``guess``.

        Use a warm start (the previous solution along a trajectory): the map is only locally
        invertible (docs/paper_notes.md §9).

        Raises
        ------
        InverseMapError
            If the Jacobian is singular or the iteration does not converge.
        """
        x = np.array(guess, dtype=float).reshape(2)
        for _ in range(maxiter):
            d11, d12 = self.fast.d11_d12(x[1])
            G1, grad = self.fast.gravity1(x[0], x[1])
            r = np.array([x[0] + self.F(x[1]) - xi1, -G1 - xi3])
            J = np.array([[1.0, d12 / d11], [-grad[0], -grad[1]]])
            det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
            if not math.isfinite(det) or abs(det) < 1e-14:
                raise InverseMapError(f"singular Jacobian d(xi1, xi3)/d(qbar1, qbar2) "
                                      f"(det = {det:.3g}) at qbar = {x.tolist()}")
            dx = np.linalg.solve(J, r)
            x -= dx
            if np.max(np.abs(dx)) < tol * max(1.0, np.max(np.abs(x))):
                return x
        raise InverseMapError(f"Newton did not converge in {maxiter} iterations for "
                              f"(xi1, xi3) = ({xi1}, {xi3}) from guess {list(guess)}")
