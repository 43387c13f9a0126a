"""The controller's state estimate from measured angles alone (``measurement = 1``).

A sensor (``sensor_fmu``) gives the angles ``q_meas`` quantized, noisy and ``delay`` communication points late,
and no rates.  :class:`AngleObserver` estimates ``(q, qd)`` at the current time for the control law:

* **the estimate of the measurement's time.**  A Kalman filter per joint with the error model of a double
  integrator (the model's acceleration error as white noise of std ``accel_std`` [rad/s^2], the measurement's
  as white noise of std ``meas_std`` [rad]); its steady-state gain (the discrete Riccati equation) corrects the
  prediction with the measurement: ``q += K0 (y - q)``, ``qd += K1 (y - q)``;
* **the prediction** between points: ``kind = 0`` (default) the controller's own model, the chain's forward
  dynamics with the torques it applied, integrated by the plant's own integrator; ``kind = 1`` none, ``q += h qd``,
  ``qd`` kept -- the alpha-beta filter, a filtered differentiator that needs no model (docs/sensor.md measures
  both);
* **the delay**: the corrected estimate (of ``delay`` points back) is predicted over the last ``delay`` steps with
  the torques applied over them to the current time;
* **a heel strike** (the plant's ``t_impact``) inside a predicted step: the prediction runs to the strike, applies
  the impact map of the model (:meth:`plant_fmu.walking.Biped.impact_map`, the leg swap included) and goes on with
  the torques relabeled as the plant relabels them; the measurements of the new stance leg then correct a state
  in the same coordinates.

Per point the FMU calls :meth:`estimate` (after the measurements are set; cheap to repeat: cached) and, at
doStep, :meth:`commit` with the torque applied over the step.
"""
from __future__ import annotations

import math
from typing import Mapping, Optional

import numpy as np
from scipy.linalg import solve_discrete_are

from plant_fmu.integrate import step as plant_step
from plant_fmu.mechanics import LinkChain
from plant_fmu.walking import Biped, relabel, relabel_torques

from .controller import InputError

__all__ = ["AngleObserver", "kalman_gain", "OBSERVER_KINDS"]

#: values of the controller parameter ``observer``
OBSERVER_KINDS = {0: "model-based Kalman filter", 1: "alpha-beta filter (filtered differentiator, no model)"}


def kalman_gain(h: float, meas_std: float, accel_std: float):
    """``(K0, K1)``: the steady-state Kalman gain (filtered, 'current' form) of a double integrator sampled at
    ``h`` with white acceleration noise of std ``accel_std`` and position noise of std ``meas_std``."""
    F = np.array([[1.0, h], [0.0, 1.0]])
    G = np.array([[0.5 * h * h], [h]])
    H = np.array([[1.0, 0.0]])
    Q = accel_std ** 2 * (G @ G.T) + 1e-30 * np.eye(2)
    R = np.array([[meas_std ** 2]])
    P = solve_discrete_are(F.T, H.T, Q, R)          # the predicted covariance
    K = P @ H.T / (H @ P @ H.T + R).item()
    return float(K[0, 0]), float(K[1, 0])


class AngleObserver:
    """Estimate ``(q, qd)`` from delayed angle measurements (see the module docstring).

    Parameters
    ----------
    chain : LinkChain
        The controller's model.
    h : float
        Communication step [s] the gain is designed for (and the step of the points before the start).
    delay : int
        The measurements' delay in communication points (the sensor's ``delay``).
    q0, qd0 : array_like (n,)
        Start estimate: ``q0`` until the first measurement, ``qd0`` the start rates (the reference's).
    kind : int
        0 model-based prediction (default), 1 none (alpha-beta filter).
    meas_std, accel_std : float
        The filter's noise model [rad], [rad/s^2].
    """

    def __init__(self, chain: LinkChain, h: float, delay: int, q0, qd0, kind: int = 0,
                 meas_std: float = 4.5e-4, accel_std: float = 2.0):
        self.chain = chain
        self.n = chain.n
        self.h = float(h)
        self.delay = int(delay)
        self.kind = int(kind)
        self.meas_std, self.accel_std = float(meas_std), float(accel_std)
        self.K0, self.K1 = kalman_gain(self.h, self.meas_std, self.accel_std)
        self.biped = Biped.from_chain(chain) if chain.n % 2 == 0 else None
        self.y = np.array(q0, dtype=float)
        self.qd0 = np.array(qd0, dtype=float)
        self.base = None                         # corrected estimate at the previous point's measurement time
        self.queue: list = [None] * self.delay   # steps from the base on: (t, h, tau) or None (before the start)
        self.strikes: list = []                  # heel-strike times the base has not passed
        self._cache = None
        self._pending = None

    # ------------------------------------------------------------------ inputs
    def set_measurement(self, i: int, value: float) -> None:
        """``q_meas[i]`` (1-based)."""
        self.y[i - 1] = float(value)
        self._cache = None

    def impact(self, t_impact: float) -> None:
        """A heel strike of the plant at ``t_impact`` (the predictions across it apply the impact map)."""
        if t_impact not in self.strikes:
            self.strikes.append(float(t_impact))
            self.strikes.sort()
            self._cache = None

    # ------------------------------------------------------------------ the filter
    def _flow(self, q, qd, tau, dt):
        """The model over dt with tau held: the plant's own integrator (plant_fmu.integrate.step, the same
        arithmetic as the plant FMU); kind 1: q + dt qd."""
        if dt <= 0.0:
            return q, qd
        if self.kind == 1:
            return q + dt * qd, qd
        return plant_step(self.chain, q, qd, tau, dt)

    def _strike(self, q, qd):
        """The model's heel strike at (q, qd): the leg swap and the impact map of the rates."""
        if self.biped is None:
            return q, qd
        delta = self.biped.impact_map(q)[0]
        qp, _ = relabel(q, qd, self.biped.k)
        return qp, delta @ qd

    def _predict(self, q, qd, step):
        """The estimate over one queued step (None: before the start, unchanged)."""
        if step is None:
            return q, qd
        t, h, tau = step
        tau = np.asarray(tau, dtype=float)
        t_end = t + h
        for ts in self.strikes:
            if t < ts <= t_end + 1e-12:
                q, qd = self._flow(q, qd, tau, ts - t)
                q, qd = self._strike(q, qd)
                tau = np.asarray(relabel_torques([0.0] + tau.tolist())[1:], dtype=float)
                t = ts
        return self._flow(q, qd, tau, t_end - t)

    def estimate(self):
        """``(q, qd)`` at the current time from the current measurements."""
        if self._cache is None:
            for i, v in enumerate(self.y.tolist(), 1):
                if not math.isfinite(v):
                    raise InputError(f"input q_meas[{i}] = {v} is not finite (measurement = 1)")
            try:
                self._estimate()
            except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
                raise InputError(f"measurement = 1: the observer's prediction failed ({type(exc).__name__}: "
                                 f"{exc}) for the measured angles q_meas = {self.y.tolist()}") from None
        return self._cache

    def _estimate(self):
        """The filter from the base (see estimate)."""
        with np.errstate(all="ignore"):
            if self.base is None:                    # the first point: the measured angles, the start rates
                corrected = (self.y.copy(), self.qd0.copy())
                rest = self.queue
            else:
                q, qd = self._predict(*self.base, self.queue[0])
                r = self.y - q
                corrected = (q + self.K0 * r, qd + self.K1 * r)
                rest = self.queue[1:]
            q, qd = corrected
            for step in rest:
                q, qd = self._predict(q, qd, step)
        self._pending = corrected
        self._cache = (q, qd)

    def commit(self, t: float, h: float, tau) -> None:
        """doStep(t, h) with ``tau`` held over it: the corrected estimate of this point becomes the base."""
        self.estimate()
        started = self.base is not None
        self.base = self._pending
        if started:
            step = self.queue.pop(0)
            if step is not None:                    # strikes the base has passed are done with
                self.strikes = [ts for ts in self.strikes if ts > step[0] + step[1] + 1e-12]
        self.queue.append((float(t), float(h), [float(v) for v in tau]))
        self._cache = None

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        return {"y": self.y.tolist(), "qd0": self.qd0.tolist(),
                "base": None if self.base is None else [self.base[0].tolist(), self.base[1].tolist()],
                "queue": [None if q is None else [q[0], q[1], list(q[2])] for q in self.queue],     # copies
                "strikes": list(self.strikes)}

    def set_state(self, state: Mapping) -> None:
        self.y = np.array(state["y"], dtype=float)
        self.qd0 = np.array(state["qd0"], dtype=float)
        b = state["base"]
        self.base = None if b is None else (np.array(b[0], dtype=float), np.array(b[1], dtype=float))
        self.queue = [None if s is None else (float(s[0]), float(s[1]), [float(v) for v in s[2]])
                      for s in state["queue"]]
        self.strikes = [float(v) for v in state["strikes"]]
        self._cache = None


#: the controller FMU's measurement parameters (registered by the slave beside the design's), their kinds and defaults
MEASUREMENT_PARAMETERS = {"measurement": ("Integer", 0), "meas_delay": ("Integer", 0), "observer": ("Integer", 0),
                          "obs_meas_std": ("Real", 4.5e-4), "obs_accel_std": ("Real", 2.0)}


def check_measurement_parameters(p: Mapping) -> dict:
    """The measurement parameters checked (``ParameterError`` naming the parameter and the problem)."""
    from plant_fmu.mechanics import ParameterError
    out = {}
    for name, (kind, default) in MEASUREMENT_PARAMETERS.items():
        v = p.get(name, default)
        if kind == "Integer":
            if isinstance(v, bool) or not float(v).is_integer():
                raise ParameterError(f"parameter {name} must be an integer, got {v!r}")
            out[name] = int(v)
        else:
            try:
                out[name] = float(v)
            except (TypeError, ValueError):
                raise ParameterError(f"parameter {name} must be a number, got {v!r}") from None
            if not (math.isfinite(out[name]) and out[name] > 0):
                raise ParameterError(f"parameter {name} = {v!r} must be finite and > 0")
    if out["measurement"] not in (0, 1):
        raise ParameterError(f"parameter measurement = {out['measurement']} must be 0 (the exact state q, qd) or 1 "
                             f"(the measured angles q_meas only, the rates estimated)")
    if not 0 <= out["meas_delay"] <= 1000:
        raise ParameterError(f"parameter meas_delay = {out['meas_delay']} must be in 0..1000 communication points")
    if out["observer"] not in OBSERVER_KINDS:
        raise ParameterError(f"parameter observer = {out['observer']} must be one of "
                             + ", ".join(f"{k} ({v})" for k, v in OBSERVER_KINDS.items()))
    return out


def make_observer(law, p: Mapping, h: float, q0, qd0) -> Optional[AngleObserver]:
    """The observer of checked measurement parameters ``p`` for the designed ``law`` (None for measurement = 0)."""
    if p["measurement"] == 0:
        return None
    chain = law.chain if hasattr(law, "chain") else law.ctrl.chain
    return AngleObserver(chain, h, p["meas_delay"], q0, qd0, kind=p["observer"], meas_std=p["obs_meas_std"],
                         accel_std=p["obs_accel_std"])
