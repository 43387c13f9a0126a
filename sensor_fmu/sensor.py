"""The sensor's model as plain functions and one class (no FMI here; :mod:`sensor_fmu.fmu_slave` wraps it).

Per communication point t_k (k = 0, 1, ...) the sensor takes the plant's exact ``q(t_k)``, ``qd(t_k)`` and
heel-strike count ``steps(t_k)`` and forms the sample

    m_k = quantize(q(t_k), counts) + noise_std * z_k          (angles, rad)
    r_k = qd(t_k) + rate_noise_std * z'_k                      (rates, rad/s; a tachometer, optional)
    c_k = steps(t_k)                                           (the contact switch: heel strikes counted)

with z_k, z'_k independent standard normal vectors drawn from a generator seeded by ``(seed, k)`` (so a
sample's noise depends on the seed and k only: reproducible, independent of how often outputs are read,
and unchanged by a get/set of the FMU state).  ``quantize`` rounds to the nearest of ``counts``
equally spaced angles per revolution (error <= half a count, pi / counts); ``counts = 0`` switches it off.

The outputs at t_k are the sample of ``delay`` points earlier, ``y_k = (m, r, c)_{k - delay}`` (before the
start: the first sample), except after a dropout: with probability ``dropout`` per point (k >= 1, drawn from
the same generator) the outputs hold their previous values ``y_k = y_{k-1}``.  With ``delay = 0`` the outputs
depend directly on the inputs.
"""
from __future__ import annotations

import math
from typing import Mapping, Optional

import numpy as np

__all__ = ["SensorParameterError", "DEFAULT_COUNTS", "default_parameters", "parameter_kinds",
           "validate_parameters", "quantize", "sample_noise", "Sensor"]

#: encoder counts per revolution per joint by default
DEFAULT_COUNTS = 4096
#: largest delay accepted [samples]
MAX_DELAY = 1000


class SensorParameterError(ValueError):
    """A sensor parameter is invalid; the message names it and says why."""


def parameter_kinds(n: int) -> dict:
    """``{FMU parameter name: "Real" | "Integer"}`` in registration order."""
    kinds = {}
    for i in range(1, n + 1):
        kinds[f"counts[{i}]"] = "Integer"
    for i in range(1, n + 1):
        kinds[f"noise_std[{i}]"] = "Real"
    for i in range(1, n + 1):
        kinds[f"rate_noise_std[{i}]"] = "Real"
    kinds["delay"] = "Integer"
    kinds["dropout"] = "Real"
    kinds["seed"] = "Integer"
    return kinds


def default_parameters(n: int) -> dict:
    """4096 counts per revolution on every joint, no noise, no delay, no dropouts, seed 0."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise SensorParameterError(f"number of joints must be an integer >= 1, got {n!r}")
    p = {}
    for i in range(1, n + 1):
        p[f"counts[{i}]"] = DEFAULT_COUNTS
    for i in range(1, n + 1):
        p[f"noise_std[{i}]"] = 0.0
    for i in range(1, n + 1):
        p[f"rate_noise_std[{i}]"] = 0.0
    p.update(delay=0, dropout=0.0, seed=0)
    return p


def _integer(name, v, lo, hi=None):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        if isinstance(v, (float, np.floating)) and math.isfinite(v) and float(v).is_integer():
            v = int(v)
        else:
            raise SensorParameterError(f"parameter {name} must be an integer, got {v!r}")
    v = int(v)
    if v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        raise SensorParameterError(f"parameter {name} = {v} must be {rng}")
    return v


def _real(name, v, lo=0.0, below=None, unit=""):
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise SensorParameterError(f"parameter {name} must be a number, got {v!r}") from None
    if not math.isfinite(v) or v < lo or (below is not None and v >= below):
        rng = f">= {lo:g}" if below is None else f"in [{lo:g}, {below:g})"
        raise SensorParameterError(f"parameter {name} = {v!r}{unit} must be finite and {rng}")
    return v


def validate_parameters(params: Mapping, n: int) -> dict:
    """The parameters checked and normalized (ints, floats); unknown or missing names are refused.

    Raises
    ------
    SensorParameterError
        Naming the parameter: ``parameter counts[2] = -1 must be >= 0``.
    """
    kinds = parameter_kinds(n)
    unknown = sorted(set(params) - set(kinds))
    if unknown:
        raise SensorParameterError(f"unknown sensor parameters {unknown}; known: {list(kinds)}")
    p = default_parameters(n)
    p.update(params)
    out = {}
    for i in range(1, n + 1):
        out[f"counts[{i}]"] = _integer(f"counts[{i}]", p[f"counts[{i}]"], 0, 2 ** 31 - 1)
    for name in ("noise_std", "rate_noise_std"):
        unit = " rad" if name == "noise_std" else " rad/s"
        for i in range(1, n + 1):
            out[f"{name}[{i}]"] = _real(f"{name}[{i}]", p[f"{name}[{i}]"], unit=unit)
    out["delay"] = _integer("delay", p["delay"], 0, MAX_DELAY)
    out["dropout"] = _real("dropout", p["dropout"], 0.0, 1.0)
    out["seed"] = _integer("seed", p["seed"], 0, 2 ** 63 - 1)
    return out


def quantize(q, counts):
    """``q`` rounded to the nearest multiple of ``2 pi / counts`` per entry (``counts = 0``: unchanged).

    The error is at most half a count, ``pi / counts`` rad.
    """
    q = np.asarray(q, dtype=float)
    c = np.asarray(counts, dtype=float)
    out = q.copy()
    on = c > 0
    if np.any(on):
        step = 2.0 * math.pi / c[on]
        out[on] = np.round(q[on] / step) * step
    return out


def sample_noise(seed: int, k: int, n: int):
    """``(z, z_rate, u)`` of sample ``k``: two standard normal vectors of n entries and a uniform in [0, 1)
    for the dropout, from a generator seeded by ``(seed, k)`` alone."""
    rng = np.random.default_rng([int(seed), int(k)])
    z = rng.standard_normal(2 * n)
    return z[:n], z[n:], float(rng.random())


class Sensor:
    """The sensor between communication points: :meth:`set_inputs` at t_k, :meth:`outputs` at t_k,
    :meth:`advance` at doStep(t_k, h) (the sample of t_k enters the delay line).

    Parameters
    ----------
    params : mapping
        FMU parameter names (:func:`parameter_kinds`); missing ones take their defaults.
    n : int
        Number of joints.
    q, qd : array_like (n,), optional
        The inputs' start values (zeros by default); ``steps`` likewise (0).
    """

    def __init__(self, params: Mapping, n: int, q=None, qd=None, steps: int = 0):
        self.n = int(n)
        self.params = validate_parameters(params, self.n)
        p = self.params
        self.counts = np.array([p[f"counts[{i}]"] for i in range(1, n + 1)], dtype=float)
        self.noise_std = np.array([p[f"noise_std[{i}]"] for i in range(1, n + 1)])
        self.rate_noise_std = np.array([p[f"rate_noise_std[{i}]"] for i in range(1, n + 1)])
        self.delay, self.dropout, self.seed = p["delay"], p["dropout"], p["seed"]
        self.q = np.zeros(n) if q is None else np.array(q, dtype=float)
        self.qd = np.zeros(n) if qd is None else np.array(qd, dtype=float)
        self.steps = int(steps)
        self.k = 0
        self.history: list = []           # the last `delay` committed samples (m, r, c), oldest first
        self.last: Optional[tuple] = None  # the outputs of the previous point
        self._out = None
        self._noise = None                 # (k, z, z_rate, u) of the current point

    # ------------------------------------------------------------------ per point
    def set_inputs(self, q=None, qd=None, steps=None) -> None:
        if q is not None:
            self.q = np.array(q, dtype=float)
        if qd is not None:
            self.qd = np.array(qd, dtype=float)
        if steps is not None:
            self.steps = int(steps)
        self._out = None

    def _draw(self):
        """The current point's noise (drawn once per point)."""
        if self._noise is None or self._noise[0] != self.k:
            self._noise = (self.k, *sample_noise(self.seed, self.k, self.n))
        return self._noise[1:]

    def _sample(self):
        """The sample (m, r, c) of the current point from the current inputs."""
        z, zr, _ = self._draw()
        m = quantize(self.q, self.counts) + self.noise_std * z
        r = self.qd + self.rate_noise_std * zr
        return m, r, self.steps

    def outputs(self):
        """``(q_meas, qd_meas, contact)`` at the current point (cached until an input or the point changes)."""
        if self._out is None:
            if self.k >= 1 and self.dropout > 0.0 and self._draw()[2] < self.dropout:
                out = self.last
            elif self.delay == 0:
                out = self._sample()
            elif len(self.history) >= self.delay:
                out = self.history[-self.delay]
            elif self.history:
                out = self.history[0]          # before the start: the first sample
            else:
                out = self._sample()
            self._out = out
        return self._out

    def advance(self) -> None:
        """doStep: the current point's sample enters the delay line; the next point starts."""
        out = self.outputs()
        if self.delay > 0:
            self.history.append(self._sample())
            if len(self.history) > self.delay:
                del self.history[0]
        self.last = out
        self.k += 1
        self._out = None

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        def enc(s):
            return None if s is None else [np.asarray(s[0]).tolist(), np.asarray(s[1]).tolist(), int(s[2])]
        return {"params": dict(self.params), "n": self.n, "q": self.q.tolist(), "qd": self.qd.tolist(),
                "steps": self.steps, "k": self.k, "history": [enc(s) for s in self.history],
                "last": enc(self.last)}

    @classmethod
    def from_state(cls, state: Mapping) -> "Sensor":
        def dec(s):
            return None if s is None else (np.array(s[0], dtype=float), np.array(s[1], dtype=float), int(s[2]))
        s = cls(state["params"], state["n"], state["q"], state["qd"], state["steps"])
        s.k = int(state["k"])
        s.history = [dec(v) for v in state["history"]]
        s.last = dec(state["last"])
        return s
