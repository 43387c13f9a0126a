"""Fixed-step integration of the n-link over one communication step with the torque held.

The plant FMU and the library's own sample-and-hold simulations both call :func:`step`, so
the FMU and the in-process loop advance the state with the same arithmetic.

Method: the classical 4th-order Runge--Kutta scheme on ``x = (q, qd)`` with
``ceil(h / max_substep)`` equal substeps.  Its error is measured in ``tests/test_integrate.py``
against ``solve_ivp(DOP853, rtol=1e-13, atol=1e-14)``: with the default
``max_substep = 2.5e-4 s`` a 10 ms step of the default 4-link with constant torque agrees
to about 1e-12 rad, far inside the 1e-9 rad requirement, and energy drifts by < 1e-10
(relative) over 2 s without torque.
"""
from __future__ import annotations

import math

import numpy as np

from .mechanics import LinkChain

__all__ = ["DEFAULT_MAX_SUBSTEP", "IntegrationError", "step", "substeps_for"]

#: default largest internal step [s]
DEFAULT_MAX_SUBSTEP = 2.5e-4


class IntegrationError(ArithmeticError):
    """The state became non-finite during a step."""


def substeps_for(h: float, max_substep: float = DEFAULT_MAX_SUBSTEP) -> int:
    """Number of equal RK4 substeps used for a step of length h."""
    if not (h > 0 and math.isfinite(h)):
        raise ValueError(f"step size h must be finite and > 0, got {h!r} s")
    if not (max_substep > 0 and math.isfinite(max_substep)):
        raise ValueError(f"max_substep must be finite and > 0, got {max_substep!r} s")
    return max(1, int(math.ceil(h / max_substep - 1e-9)))


def step(chain: LinkChain, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, h: float,
         max_substep: float = DEFAULT_MAX_SUBSTEP):
    """Advance ``(q, qd)`` by ``h`` seconds with the torques ``tau`` (joints 2..n) held.

    Returns
    -------
    q, qd : ndarray
        New state (fresh arrays; the inputs are not modified).

    Raises
    ------
    IntegrationError
        If the state becomes non-finite.
    """
    nsub = substeps_for(h, max_substep)
    dt = h / nsub
    n = chain.n
    u = np.zeros(n)
    u[1:] = tau
    M = chain._mass_matrix
    b = chain._bias
    solve = np.linalg.solve
    q = np.array(q, dtype=float)
    qd = np.array(qd, dtype=float)
    half = 0.5 * dt
    for _ in range(nsub):
        a1 = solve(M(q), u - b(q, qd))
        q2 = q + half * qd
        v2 = qd + half * a1
        a2 = solve(M(q2), u - b(q2, v2))
        q3 = q + half * v2
        v3 = qd + half * a2
        a3 = solve(M(q3), u - b(q3, v3))
        q4 = q + dt * v3
        v4 = qd + dt * a3
        a4 = solve(M(q4), u - b(q4, v4))
        q = q + (dt / 6.0) * (qd + 2.0 * v2 + 2.0 * v3 + v4)
        qd = qd + (dt / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
        raise IntegrationError("the state became non-finite during the step")
    return q, qd
