"""Theorem 3: the tracking feedback of the error dynamics (56).

Along the reference, with ``phi2(xi1, xi3) = qbar2`` the local inverse of (53),

    mu1 = xi2r d/dxi1 [1/dbar11(phi2)],   mu2 = 1/dbar11(phi2),   mu3 = xi2r d/dxi3 [1/dbar11(phi2)]
                                                                                  (57)-(59)

where ``d qbar2 / d(xi1, xi3)`` is the second row of ``J^{-1}``, ``J = d(xi1, xi3)/d(qbar1, qbar2)``
(:func:`mu_along`).  With ``N = mu1 mu3 - mu3' + mu2`` (docs/paper_notes.md §8: it must keep one sign away
from zero on ``[0, T]``),

    et1 = (e1 - mu3 e2) / N                                                        (60)
    et1' = mutilde1 et1 + e2,  mutilde1 = mu1 - (mu1' mu3 + mu1 mu3' - mu3'' + mu2') / N   (61), (62)

(``d/dt (N et1) = e1' - mu3' e2 - mu3 e3`` gives ``et1' = (mu1 - N'/N) et1 + e2``, which is (62)).
``K_hat`` places the poles of ``A_hat`` (companion form, last row ``K_hat``).  For this pair
(a chain of four integrators) Ackermann's formula reduces to the characteristic polynomial:
``K_hat = -(a0, a1, a2, a3)`` with ``prod (s - p_i) = s^4 + a3 s^3 + a2 s^2 + a1 s + a0``, exact
for repeated poles too.  That closed form is the default because importing python-control costs
seconds (it would be paid by every FMU instantiation); ``method="control"`` uses
``control.acker`` (``A_hat = A0 - B K``, so ``K_hat = -K``, docs/paper_notes.md §8), and the tests check
that the two agree.  ``S`` solves
``S A_hat + A_hat^T S = -I``; the proof's bound is ``theta > M1 (2|s11| + |s12| + |s13| + |s14|)``,
``M1 = max |mutilde1|``.  The feedback is ``w = K . (et1, e2, e3, e4)``,
``K = (K_hat1 theta^4, K_hat2 theta^3, K_hat3 theta^2, K_hat4 theta)``, and the Lyapunov function
``V = ehat^T S ehat``, ``ehat = (et1, e2/theta, e3/theta^2, e4/theta^3)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

__all__ = ["mu_along", "TrackingGains", "design_gains", "theta_bound"]


def mu_along(lin, qbar1, qbar2, xi2r):
    """``(mu1, mu2, mu3)`` of (57)-(59) at a reference point ``(qbar1, qbar2)`` with momentum
    ``xi2r`` (closed form through ``J^{-1}``)."""
    d11, d12, d11p, _ = lin.fast.inertia_row(qbar2)
    _, grad = lin.fast.gravity1(qbar1, qbar2)
    det = -grad[1] + d12 / d11 * grad[0]
    dinv = -d11p / (d11 * d11)               # d(1/dbar11)/dqbar2
    return xi2r * dinv * grad[0] / det, 1.0 / d11, xi2r * dinv / det


def _companion(khat):
    A = np.diag(np.ones(3), 1)
    A[3] = khat
    return A


@dataclass(frozen=True)
class TrackingGains:
    """The Theorem 3 gains for one theta.

    Attributes
    ----------
    poles : tuple of float
    khat : ndarray (4,)
        Last row of ``A_hat`` (``K_hat``).
    S : ndarray (4, 4)
        Solution of ``S A_hat + A_hat^T S = -I``.
    theta : float
    K : ndarray (4,)
        ``(K_hat1 theta^4, K_hat2 theta^3, K_hat3 theta^2, K_hat4 theta)``.
    s_row : float
        ``2|s11| + |s12| + |s13| + |s14|`` (the bound is ``M1 * s_row``).
    """

    poles: tuple
    khat: np.ndarray
    S: np.ndarray
    theta: float
    K: np.ndarray
    s_row: float

    def scale(self):
        """``(1, 1/theta, 1/theta^2, 1/theta^3)``: ``ehat = scale * (et1, e2, e3, e4)``."""
        return self.theta ** -np.arange(4.0)

    def feedback(self, et):
        """``w = K . et`` for ``et = (et1, e2, e3, e4)``."""
        return float(self.K @ et)

    def lyapunov(self, et):
        """``V = ehat^T S ehat``."""
        eh = self.scale() * np.asarray(et, dtype=float)
        return float(eh @ self.S @ eh)


def design_gains(poles=(-1.0, -1.0, -1.0, -1.0), theta: float = 20.0,
                 method: str = "poly") -> TrackingGains:
    """``K_hat`` (pole placement), ``S`` (Lyapunov) and ``K`` for ``theta``.

    Parameters
    ----------
    poles : sequence of 4 real numbers < 0 (repeated poles allowed)
    theta : float >= 1
    method : {"poly", "control"}
        Closed-form characteristic polynomial (default) or ``control.acker``.

    Raises
    ------
    ValueError
        If the poles are not four negative real numbers or theta < 1.
    """
    p = np.asarray(poles, dtype=float).reshape(-1)
    if p.shape != (4,) or not np.all(np.isfinite(p)) or np.any(p >= 0):
        raise ValueError(f"poles must be four finite negative real numbers, got {poles!r}")
    if not (np.isfinite(theta) and theta >= 1.0):
        raise ValueError(f"theta must be a finite number >= 1, got {theta!r}")
    if method == "poly":
        khat = -np.real(np.poly(p))[1:][::-1]
    elif method == "control":
        import control   # slow import, only on request
        A0 = np.diag(np.ones(3), 1)
        B = np.zeros((4, 1))
        B[3, 0] = 1.0
        khat = -np.asarray(control.acker(A0, B, p), dtype=float).reshape(-1)
    else:
        raise ValueError(f"method must be 'poly' or 'control', got {method!r}")
    Ahat = _companion(khat)
    S = solve_continuous_lyapunov(Ahat.T, -np.eye(4))
    S = 0.5 * (S + S.T)
    s_row = 2 * abs(S[0, 0]) + abs(S[0, 1]) + abs(S[0, 2]) + abs(S[0, 3])
    K = khat * float(theta) ** np.array([4.0, 3.0, 2.0, 1.0])
    return TrackingGains(tuple(p.tolist()), khat, S, float(theta), K, float(s_row))


def theta_bound(poles, M1: float) -> float:
    """The proof's ``M1 (2|s11| + |s12| + |s13| + |s14|)`` for the given poles."""
    return float(M1) * design_gains(poles, 1.0).s_row
