"""Ground reaction force at the stance foot, Coulomb friction and lift-off.

The plant is pinned at its stance foot: the pin carries whatever force the motion needs.  This
module says which force that is and whether a real floor could supply it.

The force
---------
The only external forces on the chain are gravity, the ground's force ``F`` on the stance foot and a push
``F_ext`` at the hip (the plant's inputs ``F_ext_x``, ``F_ext_y``; zero unless a master sets them), so Newton's
second law for the whole chain gives, exactly,

    F = M a_com + (0, M g) - F_ext,        M = total mass (with the hip mass of a walker),

and with ``M c_com = sum_a s_a u(theta_a)`` (``s = r^T m``, :mod:`plant_fmu.mechanics`),
``u = (-sin, cos)``, the momentum ``p = M v_com = sum_a s_a u'(theta_a) thetad_a`` with
``u' = (-cos, -sin)``, and ``M a_com = sum_a s_a (u'(theta_a) thetadd_a - u(theta_a) thetad_a^2)``.

* :func:`ground_force` -- the instantaneous force at a state under given torques (the
  accelerations from the forward dynamics).
* :func:`mean_ground_force` -- the mean of the force over a communication step,
  ``(p(t + h) - p(t) - sum of impulses) / h + (0, M g) - F_ext`` (the push is held over the step): exact (the time
  integral of the force is the momentum change), a function of the states at both ends of the step only.  This is what
  the plant FMU outputs (``grf_x``, ``grf_y``; no direct feed-through, see docs/contact.md).  A
  heel strike inside the step is an impulse on the new stance foot: it is subtracted, so the mean
  is that of the regular (finite) force -- the old stance foot's before the impact, the new one's
  after it; the impulse itself is reported and checked by the impact (``impact_friction_ratio``).

Friction and lift-off
---------------------
With the ground's unit normal ``n`` and tangent ``t`` (level ground when pinned: ``n = (0, 1)``,
``t = (1, 0)``; walking: the slope's), ``F_n = F . n``, ``F_t = F . t``.  A rigid floor with
Coulomb friction coefficient ``mu`` holds the foot iff ``F_n > 0`` (it can only push) and
``|F_t| <= mu F_n``.  :func:`contact_violation` classifies; the impact's validity check of the
walking plant (:meth:`plant_fmu.walking.Biped.impact`) uses the same function on the impulse.
``friction_ratio = |F_t| / F_n`` is the friction coefficient the motion needs; it is negative when
the ground would have to pull (then no friction helps: look at ``F_n``).
"""
from __future__ import annotations

import math
import sys

import numpy as np

from .mechanics import ParameterError

__all__ = ["CONTACT_OFF", "CONTACT_WARN", "CONTACT_ERROR", "CONTACT_CHECK_NAMES", "check_contact_mode",
           "momentum", "ground_force", "ground_force_derivatives", "mean_ground_force", "friction_ratio",
           "contact_violation", "normal_tangent", "violation_message"]

#: ``contact_check`` values: no check, one warning per stance, fail the step
CONTACT_OFF, CONTACT_WARN, CONTACT_ERROR = 0, 1, 2
CONTACT_CHECK_NAMES = {CONTACT_OFF: "off", CONTACT_WARN: "warn", CONTACT_ERROR: "error"}

#: the friction ratio reported for F_n == 0 exactly with F_t != 0 (finite, so that masters accept it)
RATIO_AT_ZERO_NORMAL = sys.float_info.max


def check_contact_mode(value) -> int:
    """``contact_check`` as an int in {0, 1, 2}; ``ParameterError`` otherwise."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"contact_check must be 0 (off), 1 (warn) or 2 (error), got {value!r}") from None
    if v not in (0.0, 1.0, 2.0):
        raise ParameterError(f"contact_check = {value!r} must be 0 (off), 1 (warn) or 2 (error)")
    return int(v)


def momentum(chain, q, qd) -> np.ndarray:
    """Linear momentum ``M v_com`` (2,) [kg m/s] of the chain with its pivot at rest."""
    return np.array(_momentum(chain._d.s.tolist(), _floats(q), _floats(qd)))


def _floats(v):
    return v.tolist() if isinstance(v, np.ndarray) else [float(x) for x in v]


def _momentum(s, q, qd):
    """:func:`momentum` on plain floats (``s = chain._d.s`` as a list): the plant's per-step path."""
    th = thd = px = py = 0.0
    for sa, qa, qda in zip(s, q, qd):
        th += qa
        thd += qda
        w = sa * thd
        px -= w * math.cos(th)
        py -= w * math.sin(th)
    return px, py


def _mean_force(p0, p1, h, impulse, weight, fx=0.0, fy=0.0):
    """``(p1 - p0 - impulse) / h + (0, weight) - (fx, fy)`` on plain floats (``(fx, fy)``: the push held over the
    step; subtracting 0.0 is exact, so without a push this is the force as before)."""
    return ((p1[0] - p0[0] - impulse[0]) / h - fx, (p1[1] - p0[1] - impulse[1]) / h + weight - fy)


def ground_force(chain, q, qd, tau, f_ext=None) -> np.ndarray:
    """Instantaneous force (2,) [N] of the ground on the pinned foot at ``(q, qd)`` under the
    torques ``tau`` (joints 2..n): ``M a_com + (0, M g)``, the accelerations from the forward
    dynamics of ``chain`` (a :class:`~plant_fmu.mechanics.LinkChain`).  With a force ``f_ext`` (2,) [N] at the
    hip (a push, world frame): ``M a_com + (0, M g) - f_ext``, the accelerations with the push."""
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    if f_ext is None:
        return _force(chain, q, qd, chain._forward_dynamics(q, qd, np.asarray(tau, dtype=float)))[0]
    fe = np.asarray(f_ext, dtype=float)
    return _force(chain, q, qd, chain._forward_dynamics(q, qd, np.asarray(tau, dtype=float), fe))[0] - fe


def _force(chain, q, qd, qdd):
    """``(F, (thd, thdd, s, cos th, sin th))``: the force for given accelerations and the terms."""
    th, thd, thdd = np.cumsum(q), np.cumsum(qd), np.cumsum(qdd)
    s = chain._d.s
    c, sn = np.cos(th), np.sin(th)
    ax = (s * (-c * thdd + sn * thd * thd)).sum()
    ay = (s * (-sn * thdd - c * thd * thd)).sum()
    return np.array([ax, ay + chain.total_mass * chain.g]), (thd, thdd, s, c, sn)


def ground_force_derivatives(chain, q, qd, qdd):
    """The force of :func:`ground_force` as a function of the state and the accelerations,
    ``F(q, qd, qdd) = M a_com + (0, M g)`` (linear in ``qdd``), and its exact partial derivatives.

    Returns ``(F (2,), dF/dq (2, n), dF/dqd (2, n), dF/dqdd (2, n))``.  With the accelerations of
    the forward dynamics, ``dqdd/dq = -D^{-1} du/dq`` (:meth:`~plant_fmu.mechanics.LinkChain.
    inverse_dynamics_derivatives`), ``dqdd/dtau = D^{-1} B``, the chain rule gives the force's
    linearization in the state and the torques (a contact-aware design needs it).
    """
    F, (thd, thdd, s, c, sn) = _force(chain, np.asarray(q, dtype=float), np.asarray(qd, dtype=float),
                                      np.asarray(qdd, dtype=float))
    w2 = thd * thd
    T = chain._d.T                      # theta = T q (lower triangular ones)
    d_th = np.array([s * (sn * thdd + c * w2), s * (-c * thdd + sn * w2)])
    d_thd = np.array([2.0 * s * sn * thd, -2.0 * s * c * thd])
    d_thdd = np.array([-s * c, -s * sn])
    return F, d_th @ T, d_thd @ T, d_thdd @ T


def mean_ground_force(chain, q0, qd0, q1, qd1, h: float, impulse=(0.0, 0.0), f_ext=(0.0, 0.0)) -> np.ndarray:
    """Mean ground force (2,) [N] over a step of length ``h`` from ``(q0, qd0)`` to ``(q1, qd1)``
    (both with the stance foot at rest; in walking mode the end state may be in the relabeled
    chain after a heel strike), without the impulses ``impulse`` (their sum, world frame, N s) and the push
    ``f_ext`` (a force at the hip held over the step, world frame, N)."""
    sl = chain._d.s.tolist()
    imp = [float(v) for v in impulse]
    return np.array(_mean_force(_momentum(sl, _floats(q0), _floats(qd0)), _momentum(sl, _floats(q1), _floats(qd1)),
                                h, imp, chain.total_mass * chain.g, float(f_ext[0]), float(f_ext[1])))


def normal_tangent(slope: float = 0.0):
    """``(n, t)``: the ground's unit normal and downhill tangent for a slope [rad] (0: level)."""
    s, c = math.sin(slope), math.cos(slope)
    return np.array([s, c]), np.array([c, -s])


def friction_ratio(f_n: float, f_t: float) -> float:
    """``|F_t| / F_n`` (negative for ``F_n < 0``; finite for ``F_n = 0``)."""
    if f_n == 0.0:
        return 0.0 if f_t == 0.0 else RATIO_AT_ZERO_NORMAL
    return abs(f_t) / f_n


def contact_violation(f_n: float, f_t: float, mu: float):
    """``None`` if a floor with friction coefficient ``mu`` holds the force (or impulse) with
    normal part ``f_n`` and tangential part ``f_t``; ``"lift-off"`` if ``f_n <= 0``; ``"slip"`` if
    ``|f_t| > mu f_n``."""
    if not f_n > 0.0:
        return "lift-off"
    if abs(f_t) > mu * f_n:
        return "slip"
    return None


def violation_message(kind: str, t0: float, t1: float, force, f_n: float, f_t: float, mu: float,
                      walking: bool = False) -> str:
    """The warning / error text of a contact violation over the step ``[t0, t1]``."""
    fx, fy = float(force[0]), float(force[1])
    where = "the stance foot" if not walking else "the stance foot (walking)"
    comp = (f"grf_x = {fx:.6g} N, grf_y = {fy:.6g} N" if not walking else
            f"grf_x = {fx:.6g} N, grf_y = {fy:.6g} N; along the ground {f_t:.6g} N, normal {f_n:.6g} N")
    if kind == "lift-off":
        what = (f"lift-off at {where}: the ground would have to pull (normal force {f_n:.6g} N <= 0)")
    else:
        what = (f"slip at {where}: friction ratio |F_t|/F_n = {friction_ratio(f_n, f_t):.4g} > mu = {mu:g}")
    return f"{what} over the step t = {t0!r} .. {t1!r} s (mean ground reaction force {comp})"
