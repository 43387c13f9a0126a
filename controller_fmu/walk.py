"""The library's own walking loop: the controller FMU's core and the walking plant's core, stepped
together as a Gauss-Seidel master steps the two FMUs, over many heel strikes.

* :func:`walk` -- the fixed communication grid ``t_k = k h`` of a master: at ``t_k`` the
  controller (:class:`controller_fmu.runtime.ControllerCore`, what the controller FMU runs) reads
  the plant's ``q, qd, steps, t_impact`` and returns ``tau``; the plant
  (:class:`plant_fmu.simulate.PlantModel` in walking mode, what the plant FMU runs) steps over
  ``[t_k, t_k+1]`` with ``tau`` held, heel strikes located inside the step.  A walk through the
  two FMUs in fmpy gives the same numbers (tested).
* :func:`closed_loop_step_map` -- the step-to-step map of the closed loop on the post-impact state:
  from a post-impact state (the controller's step starting there, at a communication point) to
  the next post-impact state.  A master's grid is not aligned with the impacts, so a fixed-grid
  walk differs from iterating this map by the offset of each impact inside its communication step
  (at most ``h``); the map is what the gait analysis (:func:`find_closed_loop_gait`) needs: a
  function of the state alone.

Both take the controller as its flat FMU parameters (:func:`controller_fmu.runtime.default_parameters`
) and the plant as
:class:`plant_fmu.walking.Biped` parameters, so that what is analysed here is exactly what the FMUs
run.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Optional

import numpy as np

from plant_fmu.simulate import PlantModel, PlantStepError
from plant_fmu.walking import Biped

from .runtime import ControllerCore, ControllerStepError, DesignCache

__all__ = ["WalkResult", "walk", "StepMapResult", "closed_loop_step_map", "ClosedLoopGait",
           "find_closed_loop_gait", "plant_for"]


@dataclass
class WalkResult:
    """A multi-step walk (like :class:`scipy.integrate.OdeResult`: ``status`` and ``message``).

    Attributes
    ----------
    status : int
        0: the requested number of heel strikes happened; 1: ``t_max`` was reached first;
        -1: the plant or the controller failed (a fall, an invalid impact, a non-finite output).
    message : str
    t : ndarray (K,)
        Communication points [s].
    q, qd : ndarray (K, n)
        Plant state at them (the current stance chain).
    tau : ndarray (K, n-1)
        Torque applied over ``[t_k, t_k+1]`` [N m].
    steps : ndarray (K,) of int
        Heel strikes so far.
    stance_x : ndarray (K,)
        World x of the stance foot [m].
    impacts : list of (t, ImpactResult)
        Every heel strike with its time.
    """

    status: int
    message: str
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    steps: np.ndarray
    stance_x: np.ndarray
    impacts: list = field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.status == 0

    @property
    def post_impact(self) -> np.ndarray:
        """``(q+, qd+)`` after every heel strike, shape ``(steps, 2n)``."""
        return np.array([np.concatenate([r.q_plus, r.qd_plus]) for _, r in self.impacts])

    @property
    def step_times(self) -> np.ndarray:
        return np.array([te for te, _ in self.impacts])


def plant_for(biped: Biped, q0, qd0, t0: float = 0.0) -> PlantModel:
    """The walking plant core for ``biped`` from ``(q0, qd0)`` (the plant FMU's defaults otherwise)."""
    return PlantModel(None, q0, qd0, t0=t0, walking=biped)


def _exchange(core: ControllerCore, plant: PlantModel):
    for i, v in enumerate(plant.q.tolist(), 1):
        core.set_input("q", i, v)
    for i, v in enumerate(plant.qd.tolist(), 1):
        core.set_input("qd", i, v)
    core.set_walk_inputs(steps=plant.steps, t_impact=plant.walk.t_impact)
    return core.outputs().tau


def walk(params: Mapping, n: int, biped: Biped, steps: int = 10, h: float = 1e-3, q0=None,
         qd0=None, t_max: Optional[float] = None, cache: Optional[DesignCache] = None,
         post_impact: bool = False) -> WalkResult:
    """Walk ``steps`` heel strikes on the fixed grid ``t_k = k h`` (Gauss-Seidel exchange).

    Parameters
    ----------
    params : mapping
        The controller FMU's parameters (FMU names; ``sample_period`` should be ``h``).
    n : int
    biped : Biped
        The plant (it may differ from the controller's model).
    steps : int
        Heel strikes to walk (>= 1).
    h : float
        Communication step [s].
    q0, qd0 : array_like (n,), optional
        Start state (default: the controller's reference at t = 0).
    t_max : float, optional
        Give up after this time [s] (default ``steps * T * 3``).
    post_impact : bool
        Treat the start as just after a heel strike (the phase-indexed law then blends the start's
        errors out and sets its step-to-step control, as after every impact); default False, as the
        FMUs at their start time.
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0):
        raise ValueError(f"h must be finite and > 0, got {h!r}")
    core = ControllerCore(params, n, cache=cache)
    if post_impact:
        core.restart_step()
    if q0 is None or qd0 is None:
        r0, r1 = core.reference()
        q0 = r0 if q0 is None else q0
        qd0 = r1 if qd0 is None else qd0
    plant = plant_for(biped, q0, qd0)
    if t_max is None:
        t_max = 3.0 * steps * core.controller.T
    K = int(math.ceil(t_max / h - 1e-9))
    ts, qs, qds, taus, st, sx, impacts = [], [], [], [], [], [], []
    status, message = 1, f"t_max = {t_max:g} s reached after {{}} heel strikes"
    for k in range(K + 1):
        t = k * h
        ts.append(t)
        qs.append(plant.q.copy())
        qds.append(plant.qd.copy())
        st.append(plant.steps)
        sx.append(float(plant.walk.stance[0]))
        if plant.steps >= steps:
            taus.append(np.full(n - 1, np.nan))
            status, message = 0, f"{plant.steps} heel strikes in {t:.6g} s"
            break
        if k == K:
            taus.append(np.full(n - 1, np.nan))
            break
        try:
            tau = _exchange(core, plant)
            taus.append(np.array(tau, dtype=float))
            core.advance(t, h)
            plant.advance(t, h, tau)
        except (PlantStepError, ControllerStepError, ArithmeticError, ValueError) as exc:
            if len(taus) < len(ts):
                taus.append(np.full(n - 1, np.nan))
            status, message = -1, f"{type(exc).__name__} at t = {t:.6g} s after {plant.steps} heel strikes: {exc}"
            break
        impacts.extend((ti, r) for kind, ti, r in plant.events if kind == "impact")
    if status == 1:
        message = message.format(plant.steps)
    return WalkResult(status, message, np.array(ts), np.array(qs), np.array(qds), np.array(taus),
                      np.array(st), np.array(sx), impacts)


@dataclass
class StepMapResult:
    """One step of the closed loop: the next post-impact state ``z`` (2n), the step's duration
    [s], its length [m] (along x), the peak torque [N m] and the impact."""

    z: np.ndarray
    period: float
    length: float
    peak_torque: float
    impact: object


def closed_loop_step_map(params: Mapping, n: int, biped: Biped, z, h: float = 1e-3,
                         t_max: Optional[float] = None,
                         cache: Optional[DesignCache] = None) -> StepMapResult:
    """From the post-impact state ``z = (q+, qd+)`` to the next post-impact state.

    The controller's step starts at ``z`` on a communication point, as after a heel strike
    (``walk(post_impact=True)``); the loop runs on the grid
    ``k h`` until the first heel strike, whose post-impact state (relabeled) is returned.

    Raises
    ------
    RuntimeError
        No heel strike within ``t_max`` (default ``3 T``), or the plant or the controller failed
        (the message says which).
    """
    z = np.asarray(z, dtype=float)
    r = walk(params, n, biped, steps=1, h=h, q0=z[:n], qd0=z[n:],
             t_max=t_max, cache=cache, post_impact=True)
    if r.status != 0:
        raise RuntimeError(f"the closed-loop step from z did not end in a heel strike: {r.message}")
    te, imp = r.impacts[0]
    tau = r.tau[np.isfinite(r.tau).all(axis=1)]
    peak = float(np.abs(tau).max()) if tau.size else 0.0
    return StepMapResult(np.concatenate([imp.q_plus, imp.qd_plus]), float(te),
                         float(imp.new_stance_foot[0]), peak, imp)


@dataclass
class ClosedLoopGait:
    """The closed loop's periodic gait: fixed point ``z`` of the step map, its residual, the
    eigenvalues of the map's Jacobian there (by decreasing magnitude) and the step figures."""

    z: np.ndarray
    residual: float
    eigenvalues: np.ndarray
    jacobian: np.ndarray
    period: float
    length: float
    peak_torque: float
    iterations: int
    message: str

    @property
    def max_abs_eigenvalue(self) -> float:
        return float(np.max(np.abs(self.eigenvalues)))

    @property
    def stable(self) -> bool:
        return self.max_abs_eigenvalue < 1.0


def find_closed_loop_gait(params: Mapping, n: int, biped: Biped, z0, h: float = 1e-3,
                          tol: float = 1e-9, max_iter: int = 40, fd_step: float = 1e-6,
                          cache: Optional[DesignCache] = None) -> ClosedLoopGait:
    """Fixed point of :func:`closed_loop_step_map` and its eigenvalues.

    The closed loop contracts strongly (the tracking law brings every step close to the
    reference's end), so the fixed point is found by iterating the map from ``z0`` until the
    change is below ``tol``; the Jacobian is then a central finite difference of the map (step
    ``fd_step`` in every coordinate of the post-impact state).  Post-impact states all have both
    feet on the ground, so perturbations off that set vanish after one step (eigenvalues ~0).
    """
    cache = cache if cache is not None else DesignCache()
    z = np.asarray(z0, dtype=float).copy()
    res = math.inf
    it = 0
    while it < max_iter:
        it += 1
        r = closed_loop_step_map(params, n, biped, z, h, cache=cache)
        res = float(np.max(np.abs(r.z - z)))
        z = r.z
        if res < tol:
            break
    m = z.size
    Jm = np.empty((m, m))
    for j in range(m):
        e = np.zeros(m)
        e[j] = fd_step
        zp = closed_loop_step_map(params, n, biped, z + e, h, cache=cache).z
        zm = closed_loop_step_map(params, n, biped, z - e, h, cache=cache).z
        Jm[:, j] = (zp - zm) / (2 * fd_step)
    lam = np.linalg.eigvals(Jm)
    lam = lam[np.argsort(-np.abs(lam))]
    r = closed_loop_step_map(params, n, biped, z, h, cache=cache)
    msg = (f"fixed point after {it} steps of the map (last change {res:.3g})" if res < tol else
           f"the map did not settle within {max_iter} steps (last change {res:.3g})")
    return ClosedLoopGait(z, float(np.max(np.abs(r.z - z))), lam, Jm, r.period, r.length,
                          r.peak_torque, it, msg)
