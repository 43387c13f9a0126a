"""Virtual constraints q_j = phi_j(q_ga) of the GA embedding.

A constraint is anything that gives, at a scalar GA angle ``h``, the value and the first two
derivatives ``(phi(h), phi'(h), phi''(h))``.  Two shapes are accepted (see :func:`as_constraint`):

* a callable ``c(h) -> (phi, dphi, ddphi)``;
* an object with methods ``value(h)``, ``d1(h)``, ``d2(h)``.

The built-in family is the paper's (63),

    phi(h) = 16 b (h - h0)^2 (h - hT)^2 / (hT - h0)^4 + k0,

with ``phi(h0) = phi(hT) = k0`` and ``phi((h0 + hT)/2) = k0 + b`` (:class:`Poly63`), optionally with
prescribed end slopes ``phi'(h0) = s0``, ``phi'(hT) = sT`` (the quartic that also meets those; the paper's
polynomial has both slopes 0, which walking needs to change: see :mod:`controller_fmu.periodic`).  Its end angles
``h0, hT`` are normally those of the step; an unbound ``Poly63(k0, b)`` is bound to the step by
:func:`bind_constraints` (done by the controller).  docs/paper_notes.md §9: the quartic grows fast outside
``[h0, hT]``; the library never evaluates it far outside the step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Mapping, Optional, Protocol, Tuple, runtime_checkable

import numpy as np

__all__ = [
    "ConstraintError",
    "Constraint",
    "Poly63",
    "FunctionConstraint",
    "as_constraint",
    "bind_constraints",
    "ConstraintSet",
]


class ConstraintError(ValueError):
    """A virtual constraint is invalid (wrong type, unbound, non-finite, wrong joints)."""


@runtime_checkable
class Constraint(Protocol):
    """Protocol of a normalized virtual constraint: ``c(h) -> (phi, dphi, ddphi)``."""

    def __call__(self, h: float) -> Tuple[float, float, float]:  # pragma: no cover - protocol
        ...


@dataclass(frozen=True)
class Poly63:
    """The paper's constraint polynomial (63).

    Parameters
    ----------
    k0 : float
        Value of the constraint joint at both ends of the step [rad].
    b : float
        Excursion at mid-step [rad]: ``phi((h0 + hT)/2) = k0 + b``.
    h0, hT : float, optional
        GA-joint angles at the start and the end of the step [rad].  If omitted, the
        controller binds them to the step (:meth:`bind`).
    s0, sT : float, optional
        Slopes ``phi'(h0)``, ``phi'(hT)`` [rad/rad] (default 0: the paper's (63) exactly).  With
        slopes the constraint is the quartic

            phi(h) = k0 + c u^2 v^2 + u v (u + v) (sT u - s0 v) / (hT - h0)^3,
            u = h - h0,  v = h - hT,  c = 16 b / (hT - h0)^4,

        whose added term vanishes at both ends and at mid-step, so ``k0`` and ``b`` keep
        their meaning.  A nonzero start slope lets the joint rates of the reference at the
        start of a step match the rates a heel strike leaves (walking).
    """

    k0: float
    b: float
    h0: Optional[float] = None
    hT: Optional[float] = None
    s0: float = 0.0
    sT: float = 0.0

    def __post_init__(self):
        for name in ("k0", "b", "s0", "sT"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v)):
                raise ConstraintError(f"Poly63.{name} must be a finite number, got {v!r}")
        if (self.h0 is None) != (self.hT is None):
            raise ConstraintError("Poly63: give both h0 and hT or neither")
        if self.h0 is not None:
            if not (math.isfinite(self.h0) and math.isfinite(self.hT)):
                raise ConstraintError(f"Poly63: h0, hT must be finite, got {self.h0!r}, {self.hT!r}")
            if self.h0 == self.hT:
                raise ConstraintError(f"Poly63: h0 and hT must differ, both are {self.h0!r}")

    @property
    def bound(self) -> bool:
        """True once ``h0`` and ``hT`` are set."""
        return self.h0 is not None

    def bind(self, h0: float, hT: float) -> "Poly63":
        """Copy with the end angles set (an already bound constraint is returned unchanged)."""
        if self.bound:
            return self
        return replace(self, h0=float(h0), hT=float(hT))

    def _coef(self):
        if not self.bound:
            raise ConstraintError("Poly63 is not bound to a step: call bind(h0, hT) first")
        return 16.0 * self.b / (self.hT - self.h0) ** 4

    @property
    def sloped(self) -> bool:
        """True if an end slope is nonzero (the added term of the quartic is present)."""
        return self.s0 != 0.0 or self.sT != 0.0

    def _slope_coef(self):
        d3 = (self.hT - self.h0) ** 3
        return self.s0 / d3, self.sT / d3

    def __call__(self, h):
        c = self._coef()
        u = h - self.h0
        v = h - self.hT
        out = (c * u * u * v * v + self.k0,
               2.0 * c * u * v * (u + v),
               2.0 * c * (u * u + 4.0 * u * v + v * v))
        if not self.sloped:
            return out
        e = _slope_terms(u, v, *self._slope_coef())
        return out[0] + e[0], out[1] + e[1], out[2] + e[2]

    def value(self, h):
        return self(h)[0]

    def d1(self, h):
        return self(h)[1]

    def d2(self, h):
        return self(h)[2]

    def d3(self, h):
        """Third derivative ``12 c (2h - h0 - hT)`` plus the slope term's (used by the sampled-data
        design's linearization)."""
        c = self._coef()
        u, v = h - self.h0, h - self.hT
        out = 12.0 * c * (u + v)
        if self.sloped:
            out += _slope_terms(u, v, *self._slope_coef())[3]
        return out


def _slope_terms(u, v, A, B):
    """The slope part ``E = f g`` of a sloped :class:`Poly63` and its first three derivatives,
    ``f = u v (u + v)``, ``g = B u - A v`` (``A = s0 / D^3``, ``B = sT / D^3``; ``u' = v' = 1``)."""
    f = u * v * (u + v)
    f1 = u * u + 4.0 * u * v + v * v
    f2 = 6.0 * (u + v)
    g = B * u - A * v
    g1 = B - A
    return f * g, f1 * g + f * g1, f2 * g + 2.0 * f1 * g1, 12.0 * g + 3.0 * f2 * g1


class FunctionConstraint:
    """A constraint from three callables ``f, df, ddf`` (value, first and second derivative)."""

    def __init__(self, f: Callable[[float], float], df: Callable[[float], float],
                 ddf: Callable[[float], float]):
        for name, fn in (("f", f), ("df", df), ("ddf", ddf)):
            if not callable(fn):
                raise ConstraintError(f"FunctionConstraint: {name} must be callable, got {fn!r}")
        self.f, self.df, self.ddf = f, df, ddf

    def __call__(self, h):
        return self.f(h), self.df(h), self.ddf(h)


class _MethodConstraint:
    """An object with ``value/d1/d2`` as a constraint ``c(h) -> (phi, dphi, ddphi)``; a
    :class:`~controller_fmu.bezier.BezierConstraint` is called once (its ``value``, ``d1``, ``d2`` are the
    entries of its call: the same values, a third of the work)."""

    def __init__(self, obj):
        from .bezier import BezierConstraint
        self.obj = obj
        self._whole = type(obj) is BezierConstraint

    def __call__(self, h):
        if self._whole:
            return self.obj(h)
        return self.obj.value(h), self.obj.d1(h), self.obj.d2(h)


def as_constraint(obj, name: str = "constraint") -> Constraint:
    """Normalize ``obj`` to a callable ``c(h) -> (phi, dphi, ddphi)``.

    Accepts a :class:`Poly63` (must be bound), an object with ``value/d1/d2`` methods, or a
    callable returning a 3-tuple.  :class:`ConstraintSet` probes the result at the start of
    the step, where it must return three finite numbers.
    """
    if isinstance(obj, Poly63):
        if not obj.bound:
            raise ConstraintError(f"{name}: Poly63 is not bound to a step (h0, hT unset)")
        return obj
    if all(callable(getattr(obj, m, None)) for m in ("value", "d1", "d2")):
        return _MethodConstraint(obj)
    if callable(obj):
        return obj
    raise ConstraintError(
        f"{name}: expected a callable h -> (phi, dphi, ddphi) or an object with value/d1/d2, "
        f"got {type(obj).__name__}")


def bind_constraints(constraints: Mapping[int, object], h0: float, hT: float) -> dict:
    """Bind every unbound :class:`Poly63` (or any object with a ``bind(h0, hT)`` method and a
    false ``bound`` attribute) to the step's GA-joint end angles."""
    out = {}
    for j, c in constraints.items():
        if hasattr(c, "bind") and not getattr(c, "bound", True):
            c = c.bind(h0, hT)
        out[j] = c
    return out


class ConstraintSet:
    """The constraints of all constraint joints, evaluated together.

    Parameters
    ----------
    joints : sequence of int
        Chain joint numbers (1-based, increasing) of the constraint joints.
    constraints : sequence
        One constraint per joint (any accepted shape, see :func:`as_constraint`).
    probe : float
        A GA angle (the start of the step) at which every constraint must return three finite
        numbers; otherwise :class:`ConstraintError` names the joint.
    """

    def __init__(self, joints, constraints, probe: float):
        self.joints = tuple(int(j) for j in joints)
        self.funcs = tuple(as_constraint(c, f"constraint of joint {j}")
                           for j, c in zip(self.joints, constraints))
        self.size = len(self.funcs)
        self._out = np.empty((3, self.size))
        for j, fn in zip(self.joints, self.funcs):
            try:
                vals = fn(float(probe))
                vals = tuple(float(v) for v in vals)
            except Exception as exc:  # noqa: BLE001 - report any failure of user code
                raise ConstraintError(
                    f"constraint of joint {j} failed at q_ga = {probe}: {exc!r}; it must return "
                    f"(phi, dphi, ddphi)") from exc
            if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
                raise ConstraintError(
                    f"constraint of joint {j} must return three finite numbers (phi, dphi, ddphi) "
                    f"at q_ga = {probe}, got {vals!r}")
        # all of the paper's family: evaluate them together (vectorized fast path)
        self._poly = bool(self.funcs) and all(isinstance(f, Poly63) and not f.sloped
                                              for f in self.funcs)
        if self._poly:
            self._c = np.array([f._coef() for f in self.funcs])
            self._h0 = np.array([f.h0 for f in self.funcs])
            self._hT = np.array([f.hT for f in self.funcs])
            self._k0 = np.array([f.k0 for f in self.funcs])
            self._plist = list(zip(self._c.tolist(), self._h0.tolist(), self._hT.tolist(),
                                   self._k0.tolist()))

    def __call__(self, h: float):
        """``(phi, dphi, ddphi)``, each of shape ``(n_constraints,)`` (fresh arrays)."""
        if self._poly:
            # the same elementwise operations as the vectorized form (identical values), on
            # plain floats: for a handful of constraints numpy's per-call overhead dominates
            p, dp, ddp = self.lists(h)
            return np.array(p), np.array(dp), np.array(ddp)
        out = np.empty((3, self.size))
        for k, fn in enumerate(self.funcs):
            out[:, k] = fn(h)
        return out[0], out[1], out[2]

    def third(self, h: float) -> np.ndarray:
        """Third derivatives ``d3 phi / dh3`` of every constraint, shape ``(n_constraints,)``.

        Exact for :class:`Poly63` and for constraint objects with a ``d3(h)`` method; for the
        other shapes (which give only ``phi, phi', phi''``) a central difference of ``phi''``
        with step ``1e-4 (1 + |h|)`` rad (error about ``1e-8`` relative for smooth constraints).
        Only the sampled-data design's linearization uses it.
        """
        out = np.empty(self.size)
        for k, fn in enumerate(self.funcs):
            obj = fn.obj if isinstance(fn, _MethodConstraint) else fn
            if callable(getattr(obj, "d3", None)):
                out[k] = float(obj.d3(h))
            else:
                dh = 1e-4 * (1.0 + abs(h))
                out[k] = (float(fn(h + dh)[2]) - float(fn(h - dh)[2])) / (2.0 * dh)
        return out

    def lists(self, h: float):
        """:meth:`__call__` as three lists of floats (the per-step path: for the paper's family
        the same operations on plain floats, so the values are identical)."""
        if self._poly:
            p, dp, ddp = [], [], []
            for c, h0, hT, k0 in self._plist:
                u = h - h0
                v = h - hT
                p.append(c * (u * u * v * v) + k0)
                dp.append(2.0 * c * (u * v * (u + v)))
                ddp.append(2.0 * c * (u * u + 4.0 * u * v + v * v))
            return p, dp, ddp
        p, dp, ddp = [], [], []
        for fn in self.funcs:            # as __call__ fills its array, without it
            a, b, c = fn(h)
            p.append(float(a))
            dp.append(float(b))
            ddp.append(float(c))
        return p, dp, ddp
