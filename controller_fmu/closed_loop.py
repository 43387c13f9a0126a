"""The library's own closed-loop simulations of a :class:`GAController` and an n-link plant.

* Sample-and-hold (``h`` given): at ``t_k = k h`` the controller is evaluated on the plant state
  and the torque is held over ``[t_k, t_k + h]`` while :func:`plant_fmu.integrate.step` advances
  the plant (the co-simulation case, without FMI).
* Continuous time (``h=None``): ``solve_ivp`` (DOP853) with the controller inside the right-hand
  side, integrated separately on ``[0, T]`` and ``[T, t_end]`` because the law switches to the
  posture hold at ``T``.

The plant model may differ from the controller's internal model (model-mismatch studies).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Optional

import numpy as np
from scipy.integrate import solve_ivp

from plant_fmu.integrate import DEFAULT_MAX_SUBSTEP, IntegrationError, step
from plant_fmu.mechanics import LinkChain

from .controller import GAController

__all__ = ["SimulationResult", "simulate", "perturbed_initial_state"]


@dataclass
class SimulationResult:
    """Closed-loop trajectory (arrays sampled at ``t``; row k belongs to ``t[k]``).

    Attributes
    ----------
    status : int
        0 success, -1 failure (as ``solve_ivp``).
    message : str
    t : ndarray (K,)
    q, qd : ndarray (K, n)
    tau : ndarray (K, n-1)      torque applied from ``t[k]`` (sample-and-hold) / at ``t[k]``
    e, xi : ndarray (K, 4)
    V : ndarray (K,)
    q_ref, qd_ref : ndarray (K, n)
    """

    status: int
    message: str
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    e: np.ndarray
    xi: np.ndarray
    V: np.ndarray
    q_ref: np.ndarray
    qd_ref: np.ndarray

    @property
    def success(self) -> bool:
        return self.status == 0

    def at(self, t: float) -> int:
        """Index of the sample nearest to ``t``."""
        return int(np.argmin(np.abs(self.t - t)))


def perturbed_initial_state(ctrl: GAController, dq: Optional[Mapping[int, float]] = None, *,
                            dq1: float = 0.0, dq_ga: float = 0.0, dq_constraints: float = 0.0,
                            dqd: Optional[Mapping[int, float]] = None, scale: float = 1.0):
    """The reference's initial state plus a perturbation.

    Parameters
    ----------
    ctrl : GAController
    dq : mapping joint (1-based) -> rad, optional
        Per-joint angle perturbations (added after the grouped ones below).
    dq1, dq_ga, dq_constraints : float
        Perturbation of the pivot, of the GA joint and of every constraint joint [rad].
    dqd : mapping joint -> rad/s, optional
        Per-joint velocity perturbations.
    scale : float
        Factor applied to every perturbation.

    Returns
    -------
    q0, qd0 : ndarray (n,)
    """
    q0, qd0 = ctrl.reference(0.0)
    d = np.zeros(ctrl.n)
    d[0] += dq1
    d[ctrl.coords.g] += dq_ga
    d[ctrl.coords.r] += dq_constraints
    for j, v in (dq or {}).items():
        if not 1 <= int(j) <= ctrl.n:
            raise ValueError(f"dq: joint {j} is not in 1..{ctrl.n}")
        d[int(j) - 1] += v
    dv = np.zeros(ctrl.n)
    for j, v in (dqd or {}).items():
        if not 1 <= int(j) <= ctrl.n:
            raise ValueError(f"dqd: joint {j} is not in 1..{ctrl.n}")
        dv[int(j) - 1] += v
    return q0 + scale * d, qd0 + scale * dv


def _pack(t, qs, qds, outs, status, message):
    return SimulationResult(
        status=status, message=message, t=np.asarray(t), q=np.array(qs), qd=np.array(qds),
        tau=np.array([o.tau for o in outs]), e=np.array([o.e for o in outs]),
        xi=np.array([o.xi for o in outs]), V=np.array([o.V for o in outs]),
        q_ref=np.array([o.q_ref for o in outs]), qd_ref=np.array([o.qd_ref for o in outs]))


def simulate(ctrl: GAController, plant_chain: LinkChain, q0, qd0, t_end: float,
             h: Optional[float] = None, *, max_substep: float = DEFAULT_MAX_SUBSTEP,
             rtol: float = 1e-10, atol: float = 1e-12, output_dt: float = 1e-3,
             input_delay: int = 0) -> SimulationResult:
    """Simulate the closed loop from ``(q0, qd0)`` at ``t = 0`` to ``t_end``.

    Parameters
    ----------
    ctrl : GAController or SampledLQR
        The law (any object with ``n``, ``T``, ``evaluate`` and ``_evaluate``).
    plant_chain : LinkChain
        The plant (same n as the controller).
    q0, qd0 : array_like (n,)
    t_end : float
        Final time [s] (> 0); may exceed the step duration (the controller then holds).
    h : float or None
        Sample-and-hold period [s]; ``None`` for the continuous-time loop.
    max_substep : float
        Largest RK4 substep of :func:`plant_fmu.integrate.step` (sample-and-hold).
    rtol, atol : float
        Tolerances of ``solve_ivp`` (continuous time).
    output_dt : float
        Output spacing of the continuous-time loop [s] (the step end T is always included).
    input_delay : {0, 1}
        Sample-and-hold only.  1 models a Jacobi master: the torque held over ``[t_k, t_k+1]``
        is the controller's output at ``t_k`` computed from the state at ``t_{k-1}`` (``k >= 1``;
        at ``t_0`` from the state at ``t_0``).  A law with delay compensation
        (:class:`controller_fmu.sampled.SampledLQR` with ``input_delay=1``) evaluates itself on
        its own one-step prediction from that state and the torque it applied; any other law (the
        Theorem 3 law) sees the old state as it is.

    Returns
    -------
    SimulationResult
        ``status = -1`` with a message if the plant state becomes non-finite or the
        integration fails; the arrays then end at the last good sample.
    """
    if h is None and input_delay:
        raise ValueError("input_delay needs a sample period h (the continuous-time loop has no delay)")
    if plant_chain.n != ctrl.n:
        raise ValueError(f"plant has n = {plant_chain.n} links, controller n = {ctrl.n}")
    if not (math.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end must be finite and > 0, got {t_end!r}")
    q = np.asarray(q0, dtype=float).copy()
    qd = np.asarray(qd0, dtype=float).copy()
    ctrl.evaluate(0.0, q, qd)      # validates the initial state (names a bad entry)
    if h is not None:
        if not (math.isfinite(h) and h > 0):
            raise ValueError(f"h must be finite and > 0, got {h!r}")
        if input_delay not in (0, 1) or isinstance(input_delay, bool):
            raise ValueError(f"input_delay must be 0 or 1, got {input_delay!r}")
        return _sampled_loop(ctrl, plant_chain, q, qd, t_end, h, max_substep, input_delay)
    return _continuous_loop(ctrl, plant_chain, q, qd, t_end, rtol, atol, output_dt)


def _sampled_loop(ctrl, plant_chain: LinkChain, q, qd, t_end: float, h: float, max_substep: float,
                  input_delay: int) -> SimulationResult:
    """The sample-and-hold loop (see :func:`simulate`): the law at ``t_k = k h``, the torque held to
    ``t_k+1`` (computed from the state at ``t_k-1`` with ``input_delay = 1``)."""
    compensate = input_delay == 1 and getattr(ctrl, "input_delay", 0) == 1
    K = int(round(t_end / h))
    ts, qs, qds, outs = [], [], [], []
    prev = None
    for k in range(K + 1):
        t = k * h
        if input_delay and prev is not None:
            qp, qdp, tau_p = prev
            if compensate:
                qp, qdp = ctrl.predict(t - h, qp, qdp, tau_p)
            out = ctrl._evaluate(t, qp, qdp)
        else:
            out = ctrl._evaluate(t, q, qd)
        prev = (q, qd, out.tau)
        ts.append(t)
        qs.append(q)
        qds.append(qd)
        outs.append(out)
        if k == K:
            break
        try:
            q, qd = step(plant_chain, q, qd, out.tau, h, max_substep)
        except IntegrationError as exc:
            return _pack(ts, qs, qds, outs, -1, f"plant integration failed at t = {t:.6g} s: {exc}")
    return _pack(ts, qs, qds, outs, 0, "sample-and-hold loop reached t_end")


def _continuous_loop(ctrl, plant_chain: LinkChain, q, qd, t_end: float, rtol: float, atol: float,
                     output_dt: float) -> SimulationResult:
    """The continuous-time loop (see :func:`simulate`): ``solve_ivp`` (DOP853) on ``[0, T]`` and after ``T``
    (the law changes there), sampled every ``output_dt``."""
    n = ctrl.n
    fd = plant_chain._forward_dynamics

    def rhs(t, x):
        qq, vv = x[:n], x[n:]
        return np.concatenate([vv, fd(qq, vv, ctrl._evaluate(t, qq, vv).tau)])

    T = ctrl.T
    segments = [(0.0, min(T, t_end))]
    if t_end > T:
        segments.append((T, t_end))
    ts, xs = [], []
    x = np.concatenate([q, qd])
    status, message = 0, "continuous-time loop reached t_end"
    for a, b in segments:
        m = max(2, int(round((b - a) / output_dt)) + 1)
        grid = np.linspace(a, b, m)
        sol = solve_ivp(rhs, (a, b), x, method="DOP853", rtol=rtol, atol=atol, t_eval=grid)
        if ts:
            sol_t, sol_y = sol.t[1:], sol.y[:, 1:]
        else:
            sol_t, sol_y = sol.t, sol.y
        ts.extend(sol_t.tolist())
        xs.extend(sol_y.T.tolist())
        if sol.status != 0 or not np.all(np.isfinite(sol.y)):
            status, message = -1, f"solve_ivp failed on [{a:.6g}, {b:.6g}] s: {sol.message}"
            break
        x = sol.y[:, -1]
    xs = np.array(xs)
    outs = [ctrl._evaluate(t, xx[:n], xx[n:]) for t, xx in zip(ts, xs)]
    return _pack(ts, xs[:, :n], xs[:, n:], outs, status, message)
