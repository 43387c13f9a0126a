"""Integration of the n-link over one communication step with the torque held.

The plant FMU and the library's own sample-and-hold simulations both call :func:`step`, so
the FMU and the in-process loop advance the state with the same arithmetic.

Method: the Dormand--Prince 5(4) embedded Runge--Kutta pair (local extrapolation: the 5th
order solution is propagated) with error control on ``x = (q, qd)``.  Every call starts
afresh from the substep ``min(h, max_substep)`` and carries nothing over to the next call,
so a step depends only on its inputs (which keeps FMU state save/restore exact).  The local
error of each accepted substep satisfies ``rms(err / (tol + tol * |x|)) <= 1``.

Measured in ``tests/test_integrate.py`` and ``tests/test_mechanics.py`` (default ``tol = 1e-10``):
a 10 ms step with constant torque agrees with ``solve_ivp(DOP853, rtol=1e-13)`` to ~1e-12 rad,
and the energy of a falling 2-, 4- or 7-link without torque drifts by < 1e-8 (relative)
over 2 s at h = 1 ms, including the 7-link whipping to ~120 rad/s.
"""
from __future__ import annotations

import math

import numpy as np

from .mechanics import LinkChain

__all__ = ["DEFAULT_MAX_SUBSTEP", "DEFAULT_TOL", "IntegrationError", "dp5_drive", "dp5_substep", "push_inputs", "step"]

#: default largest internal step [s]
DEFAULT_MAX_SUBSTEP = 1e-3
#: default relative and absolute local error tolerance of a substep [-]
DEFAULT_TOL = 1e-10
#: smallest substep before the step is declared failed [s]
MIN_SUBSTEP = 1e-12
#: most substeps in one call before the step is declared failed
MAX_SUBSTEPS = 100_000

# Dormand--Prince 5(4) tableau
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)
_A_ROWS = [np.array(row) for row in _A]
_E_ROW = np.array(_E)


def dp5_substep(chain: LinkChain, push: bool = False):
    """The chain's Dormand--Prince substep, generated with its state derivative inlined (see
    :func:`plant_fmu._codegen.dp5_substep_source`) at the first call and kept on the chain.

    ``push``: the variant with a force at the hip (its ``u`` has n + 2 entries, the last two ``F_x, F_y``)."""
    if push:
        sub = chain._dp5_push
        if sub is None:
            from ._codegen import make_dp5_substep
            d = chain._d
            sub = chain._dp5_push = make_dp5_substep(d.P.tolist(), d.s.tolist(), chain.J.tolist(), chain.g, _A, _E,
                                                     push=chain.l.tolist())
        return sub
    sub = chain._dp5
    if sub is None:
        from ._codegen import make_dp5_substep
        d = chain._d
        sub = chain._dp5 = make_dp5_substep(d.P.tolist(), d.s.tolist(), chain.J.tolist(), chain.g, _A, _E)
    return sub


def push_inputs(chain: LinkChain, tau, f_ext):
    """``(f, sub, u)``: the state derivative, the substep and the generalized-force list for torques ``tau``
    (joints 2..n) and a force ``f_ext = (F_x, F_y)`` at the hip (world frame, or None).  A zero force takes the
    push-free code (bit for bit the plant without a push); otherwise ``u = [0, tau..., F_x, F_y]``."""
    u = [0.0] + [float(v) for v in tau]
    if f_ext is not None:
        fx, fy = float(f_ext[0]), float(f_ext[1])
        if fx != 0.0 or fy != 0.0:
            return chain._state_derivative_push, dp5_substep(chain, push=True), u + [fx, fy]
    return chain._state_derivative, dp5_substep(chain), u


class IntegrationError(ArithmeticError):
    """The integration of a step failed (non-finite state or step size collapse)."""


def _check_positive(name, value):
    if not (isinstance(value, (int, float, np.floating)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")


def grow_substep(dt: float, enorm: float, max_substep: float) -> float:
    """The next substep after an accepted one with error norm ``enorm`` (<= 1): at most 5 times longer."""
    factor = 5.0 if enorm == 0.0 else min(5.0, 0.9 * enorm ** -0.2)
    return min(max_substep, dt * factor)


def shrink_substep(dt: float, enorm: float) -> float:
    """The retried substep after a rejected one (``enorm > 1``, possibly inf); IntegrationError below
    ``MIN_SUBSTEP``."""
    dt = dt * max(0.2, 0.9 * enorm ** -0.2) if math.isfinite(enorm) else dt * 0.2
    if dt < MIN_SUBSTEP:
        raise IntegrationError(f"substep fell below {MIN_SUBSTEP} s (state diverging?)")
    return dt


def dp5_drive(sub, x: list, k1: list, u: list, h: float, max_substep: float, tol: float, event=None) -> list:
    """The adaptive Dormand--Prince 5(4) substeps over ``[0, h]`` from the state ``x`` (plain floats).

    Parameters
    ----------
    sub : callable
        The generated substep ``sub(x, k1, u, dt, tol) -> (x_new, k7, error sum)`` (:func:`dp5_substep`):
        the six stages, the FSAL derivative and the error norm in one call, on plain floats (no numpy per
        stage: the vectors have 2n <= ~20 entries, where numpy's per-call overhead dominates).
    x, k1, u : list of float
        The state ``(q, qd)``, its derivative ``f(x, u)`` and the held inputs.
    h, max_substep, tol : float
        The step, the largest substep [s] and the local error tolerance (relative and absolute).
    event : callable, optional
        The guard and reset of a hybrid system: called after every accepted substep as
        ``event(tt, dt, x, k1, u, x_new)`` (the substep ``[tt, tt + dt]`` from ``x``); None accepts the substep,
        ``(tt, x, k1, u, dt)`` restarts from that state (an event located inside the substep and its reset
        map applied), an exception ends the step.

    Returns
    -------
    list of float
        The state at ``h``.

    Raises
    ------
    IntegrationError
        More than ``MAX_SUBSTEPS`` substeps.
    """
    inv_m = 1.0 / len(x)
    tt = 0.0
    dt = min(h, max_substep)
    count = 0
    while tt < h:
        count += 1
        if count > MAX_SUBSTEPS:
            raise IntegrationError(f"more than {MAX_SUBSTEPS} substeps in one step")
        last = tt + dt >= h * (1 - 1e-12)
        if last:
            dt = h - tt
        xi, k7, acc = sub(x, k1, u, dt, tol)
        enorm = math.sqrt(acc * inv_m)
        if not math.isfinite(enorm):
            enorm = math.inf
        if enorm > 1.0:
            dt = shrink_substep(dt, enorm)
            continue
        if event is not None:
            reset = event(tt, dt, x, k1, u, xi)
            if reset is not None:
                tt, x, k1, u, dt = reset
                continue
        x, k1 = xi, k7
        tt = h if last else tt + dt
        if not last:
            dt = grow_substep(dt, enorm, max_substep)
    return x


def step(chain: LinkChain, q, qd, tau, h: float, max_substep: float = DEFAULT_MAX_SUBSTEP,
         tol: float = DEFAULT_TOL, f_ext=None):
    """Advance ``(q, qd)`` by ``h`` seconds with the torques ``tau`` (joints 2..n) held.

    Parameters
    ----------
    chain : LinkChain
    q, qd : array_like, shape (n,)
    tau : array_like, shape (n-1,)
        Torques [N m] on joints 2..n, constant over the step.
    h : float
        Step length [s], > 0.
    max_substep : float, optional
        Largest internal step [s] (default 1e-3).
    tol : float, optional
        Relative and absolute local error tolerance of every substep (default 1e-10).
    f_ext : (float, float), optional
        A force [N] at the hip (chain joint ``n // 2 + 1``, world frame), held over the step like the torques:
        ``D qdd + C qd + G = B tau + J_hip(q)^T f_ext``.  None or zero: the plant without a push, bit for bit.

    Returns
    -------
    q, qd : ndarray
        New state (fresh arrays; the inputs are not modified).

    Raises
    ------
    ValueError
        For a non-positive or non-finite ``h``, ``max_substep`` or ``tol``.
    IntegrationError
        If the state becomes non-finite or the substep collapses.
    """
    if not (type(h) is float and type(max_substep) is float and type(tol) is float
            and 0.0 < h < math.inf and 0.0 < max_substep < math.inf and 0.0 < tol < math.inf):
        _check_positive("step size h", h)          # the slow path names the culprit
        _check_positive("max_substep", max_substep)
        _check_positive("tol", tol)
    n = chain.n
    f, sub, u = push_inputs(chain, tau, f_ext)
    x = (q.tolist() if type(q) is np.ndarray and q.dtype == np.float64 else [float(v) for v in q]) + \
        (qd.tolist() if type(qd) is np.ndarray and qd.dtype == np.float64 else [float(v) for v in qd])
    if len(x) != 2 * n:
        x = np.concatenate([np.asarray(q, dtype=float), np.asarray(qd, dtype=float)]).tolist()
    if not all(math.isfinite(v) for v in x):
        raise IntegrationError("the state is not finite at the start of the step")
    if not all(math.isfinite(v) for v in u):
        raise IntegrationError("the torque or the push is not finite")
    # Plain-float arithmetic (no numpy per stage: the vectors have 2n <= ~20 entries, where
    # numpy's per-call overhead dominates), generated per chain with the state derivative
    # inlined (plant_fmu._codegen.dp5_substep_source).  Zero tableau entries are skipped
    # (adding 0*k is exact for finite k).
    try:
        x = dp5_drive(sub, x, f(x, u), u, h, max_substep, tol)
    except (OverflowError, ValueError, ArithmeticError) as exc:
        if isinstance(exc, IntegrationError):
            raise
        raise IntegrationError(f"the integration failed: {exc}") from exc
    if not all(math.isfinite(v) for v in x):
        raise IntegrationError("the state became non-finite during the step")
    return np.array(x[:n]), np.array(x[n:])
