"""Step-to-step (Poincaré) analysis of a walking biped: the map on the post-impact state, its fixed
point (a periodic gait) and the eigenvalues of its linearization (stability).

The section is "just after a heel strike": ``z = (q+, qd+)`` in the relabeled chain (new stance leg
first).  :func:`step_map` integrates the walker from ``z`` with :func:`plant_fmu.walking.walk_step`
(zero torque, or a torque law ``tau(t, q, qd)``) until the next heel strike and returns the next
post-impact state.  :func:`find_periodic_gait` solves ``P(z) = z`` by Newton's method with a
central finite-difference Jacobian of ``P`` (step ``eps``; the map is smooth away from the events,
which are located to 1e-13 s), reports the residual, the step's period, length (along the slope)
and speed, and the eigenvalues of ``dP/dz`` at the fixed point: the gait is stable when all
``|lambda| < 1``.  ``dP/dz`` has eigenvalues at 0 for the directions that the impact removes (the
post-impact states form a lower-dimensional set); they are reported too.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from .walking import Biped, WalkState, walk_step

__all__ = ["GaitResult", "StepMapResult", "find_periodic_gait", "step_map"]


@dataclass
class StepMapResult:
    """One step: the next post-impact state, the step's duration [s] and displacement [m]."""

    q: np.ndarray
    qd: np.ndarray
    period: float
    displacement: np.ndarray
    impact: object


def step_map(biped: Biped, q, qd, tau: Optional[Callable] = None, h: float = 0.01,
             t_max: float = 5.0) -> StepMapResult:
    """Integrate one step from the post-impact state ``(q, qd)`` to the next heel strike.

    Parameters
    ----------
    tau : callable ``tau(t, q, qd) -> (n-1,)`` or None
        Torques, held over each interval of length ``h`` (None: passive, zero torque).
    h : float
        Interval of the torque hold [s] (the integration itself is adaptive; with zero torque the
        result does not depend on ``h``).
    t_max : float
        Give up (``RuntimeError``) if no heel strike happens within ``t_max`` seconds.
    """
    n = biped.n
    st = WalkState(np.asarray(q, dtype=float).copy(), np.asarray(qd, dtype=float).copy())
    t = 0.0
    k = 0
    zero = np.zeros(n - 1)
    while t < t_max:
        u = zero if tau is None else np.asarray(tau(t, st.q, st.qd), dtype=float)
        r = walk_step(biped, st, u, t, h)
        if r.impacts:
            te, res = r.impacts[0]
            return StepMapResult(res.q_plus, res.qd_plus, te, res.new_stance_foot, res)
        st = r.state
        k += 1
        t = k * h
    raise RuntimeError(f"no heel strike within t_max = {t_max} s: the walker does not complete a step")


@dataclass
class GaitResult:
    """A periodic gait (fixed point of the step map) and its stability.

    Attributes
    ----------
    converged : bool
    message : str
    q, qd : ndarray (n,)
        The post-impact state of the periodic gait.
    residual : float
        ``max |P(z) - z|`` at the returned point.
    iterations : int
        Newton steps taken.
    period : float
        Step duration [s].
    step_length : float
        Step length along the slope [m].
    speed : float
        ``step_length / period`` [m/s].
    eigenvalues : ndarray
        Of ``dP/dz`` at the fixed point (sorted by decreasing magnitude).
    stable : bool
        All ``|lambda| < 1``.
    energy_loss : float
        Kinetic energy lost at each impact [J].
    """

    converged: bool
    message: str
    q: np.ndarray
    qd: np.ndarray
    residual: float
    iterations: int
    period: float = math.nan
    step_length: float = math.nan
    speed: float = math.nan
    eigenvalues: np.ndarray = field(default_factory=lambda: np.zeros(0))
    stable: bool = False
    energy_loss: float = math.nan

    def as_dict(self) -> dict:
        """JSON-able (non-finite numbers as None)."""
        ev = np.asarray(self.eigenvalues)
        fin = lambda x: float(x) if math.isfinite(x) else None  # noqa: E731
        return {"converged": self.converged, "message": self.message, "q": self.q.tolist(),
                "qd": self.qd.tolist(), "residual": fin(self.residual), "iterations": self.iterations,
                "period": fin(self.period), "step_length": fin(self.step_length), "speed": fin(self.speed),
                "eigenvalues": [[float(v.real), float(v.imag)] for v in ev],
                "eigenvalue_magnitudes": np.abs(ev).tolist(), "stable": self.stable,
                "energy_loss": fin(self.energy_loss)}


def find_periodic_gait(biped: Biped, q, qd, tau: Optional[Callable] = None, tol: float = 1e-10,
                       max_iter: int = 30, eps: float = 1e-6, h: float = 0.01) -> GaitResult:
    """Newton's method on ``P(z) - z`` from the guess ``(q, qd)`` (a post-impact state)."""
    n = biped.n
    z = np.concatenate([np.asarray(q, dtype=float), np.asarray(qd, dtype=float)])

    def P(zz):
        r = step_map(biped, zz[:n], zz[n:], tau, h)
        return np.concatenate([r.q, r.qd]), r

    def jac(zz):
        J = np.empty((2 * n, 2 * n))
        for i in range(2 * n):
            d = np.zeros(2 * n)
            d[i] = eps
            J[:, i] = (P(zz + d)[0] - P(zz - d)[0]) / (2 * eps)
        return J

    res = math.inf
    steps = 0
    converged = False
    try:
        while True:
            pz, r = P(z)
            F = pz - z
            res = float(np.max(np.abs(F)))
            if res <= tol:
                converged = True
                msg = f"converged in {steps} Newton steps"
                break
            if steps >= max_iter:
                msg = f"no convergence in {max_iter} Newton steps (residual {res:.3g})"
                break
            J = jac(z) - np.eye(2 * n)
            dz = np.linalg.lstsq(J, -F, rcond=None)[0]
            # damping: never move further than 0.2 in any coordinate per iteration
            scale = min(1.0, 0.2 / max(1e-300, float(np.max(np.abs(dz)))))
            z = z + scale * dz
            steps += 1
        if not converged:
            return GaitResult(False, msg, z[:n], z[n:], res, steps)
        ev = np.linalg.eigvals(jac(z))
    except Exception as exc:   # the walker fell, an invalid impact, no heel strike
        return GaitResult(False, f"step map failed: {type(exc).__name__}: {exc}", z[:n], z[n:], res, steps)
    ev = ev[np.argsort(-np.abs(ev))]
    length = float(r.displacement @ biped.tangent)
    return GaitResult(True, msg, z[:n], z[n:], res, steps, r.period, length, length / r.period, ev,
                      bool(np.all(np.abs(ev) < 1.0)), r.impact.energy_loss)
