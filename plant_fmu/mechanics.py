"""Mechanics of a planar serial n-link chain pinned at the origin (any n >= 2).

Conventions (fixed for the whole project)
-----------------------------------------
* x right, y up.  ``theta_i = q_1 + ... + q_i`` is the absolute angle of link i from the
  upward vertical, counterclockwise positive; link i points along ``(-sin theta_i, cos theta_i)``.
* ``q_1`` is the unactuated pivot angle; ``q_i`` (i >= 2) is the angle of link i relative to
  link i-1, driven by the torque ``tau_i``.
* Link i has mass ``m_i`` [kg], length ``l_i`` [m], centre of mass at ``lc_i`` [m] from its
  proximal joint along the link, inertia ``J_i`` [kg m^2] about its centre of mass.

Derivation (done once, here, by hand; verified against sympy and the paper's Acrobot in tests)
--------------------------------------------------------------------------------------------
With ``u(theta) = (-sin theta, cos theta)`` the centre of mass of link k is
``p_k = sum_a r[k, a] u(theta_a)`` where ``r[k, a] = l_a`` for ``a < k``, ``lc_k`` for ``a = k``
and 0 for ``a > k``.  Because ``u'(a) . u'(b) = cos(theta_a - theta_b)`` the inertia matrix in
absolute angles is

    M(theta)[a, b] = P[a, b] cos(theta_a - theta_b) + delta_ab J_a,   P = r^T diag(m) r,

the Christoffel matrix in absolute angles is ``Cth[a, b] = P[a, b] sin(theta_a - theta_b) thd_b``
(zero diagonal), and the potential is ``V = g sum_a s_a cos theta_a`` with ``s = r^T m``.
The relative angles are ``theta = T q`` with T the lower-triangular matrix of ones, a linear
change of coordinates, so the joint-space quantities are exactly

    D(q) = T^T M T,   C(q, qd) = T^T Cth T,   G(q) = dV/dq = T^T dV/dtheta.

``D - 2C`` is skew-symmetric along motions (Christoffel form), ``D`` does not depend on
``q_1`` (only angle differences enter), and ``G = +dV/dq`` (docs/paper_notes.md §2).

All evaluations are O(n^2) numpy operations with no symbolic work per call.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = [
    "G_DEFAULT",
    "ParameterError",
    "ShapeError",
    "LinkChain",
    "default_parameters",
]

#: standard gravity used by the whole project [m/s^2]
G_DEFAULT = 9.81


class ParameterError(ValueError):
    """A physical parameter is invalid; the message names the parameter and the link."""


class ShapeError(ValueError):
    """An argument has the wrong shape; the message names the argument and both shapes."""


#: (name, unit, lower bound, bound is strict) for every per-link parameter
PARAMETER_SPECS = {
    "m": ("kg", 0.0, True, "mass"),
    "l": ("m", 0.0, True, "length"),
    "lc": ("m", 0.0, False, "distance of the centre of mass from the proximal joint"),
    "J": ("kg*m2", 0.0, False, "inertia about the centre of mass"),
}


def default_parameters(n: int) -> dict:
    """Default link parameters for an n-link chain.

    * n = 4: the knee walker as uniform rods -- stance shin, stance thigh, swing thigh,
      swing shin with m = (2, 4, 4, 2) kg, every l = 0.5 m, lc = 0.25 m, J = m l^2 / 12.
    * n = 2: the compass gait (the Acrobot): each leg is the 4-link's shin and thigh as one
      uniform rod, m = 6 kg, l = 1 m, lc = 0.5 m, J = m l^2 / 12 = 0.5 kg m^2.
    * any other n >= 3: identical uniform rods, m = 3 kg, l = 0.5 m, lc = 0.25 m, J = m l^2 / 12.

    Returns
    -------
    dict with keys ``m``, ``l``, ``lc``, ``J`` (lists of n floats) and ``g`` (float).
    """
    n = _check_n(n)
    if n == 4:
        m = [2.0, 4.0, 4.0, 2.0]
        l = [0.5] * 4
    elif n == 2:
        m = [6.0, 6.0]
        l = [1.0, 1.0]
    else:
        m = [3.0] * n
        l = [0.5] * n
    lc = [li / 2.0 for li in l]
    J = [mi * li * li / 12.0 for mi, li in zip(m, l)]
    return {"m": m, "l": l, "lc": lc, "J": J, "g": G_DEFAULT}


def _check_n(n) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise ParameterError(f"number of links n must be an integer >= 2, got {n!r}")
    if n < 2:
        raise ParameterError(f"number of links n must be >= 2, got {n}")
    return int(n)


def _as_vector(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},), got shape {arr.shape}")
    return arr


@dataclass(frozen=True)
class _Derived:
    P: np.ndarray  # (n, n) constant part of the absolute-angle inertia matrix
    s: np.ndarray  # (n,) first mass moments: V = g * sum_a s_a cos(theta_a)
    T: np.ndarray  # (n, n) lower-triangular ones, theta = T q


class LinkChain:
    """Planar n-link serial chain pinned at the origin.

    Parameters
    ----------
    m, l, lc, J : sequence of float, length n
        Mass [kg] (> 0), length [m] (> 0), centre-of-mass distance from the proximal joint [m]
        (>= 0) and inertia about the centre of mass [kg m^2] (>= 0) of every link.
    g : float, optional
        Gravitational acceleration [m/s^2] (>= 0), default 9.81.

    Raises
    ------
    ParameterError
        If a parameter is non-finite or violates its bound; the message names it and the link
        (1-based, as in the FMU variable names).

    Notes
    -----
    Public methods validate the shape of their arguments (``ShapeError``); the underscored
    twins (``_mass_matrix`` ...) skip validation for the hot path.
    """

    def __init__(self, m: Sequence[float], l: Sequence[float], lc: Sequence[float],
                 J: Sequence[float], g: float = G_DEFAULT):
        arrays = {}
        lengths = set()
        for name, value in (("m", m), ("l", l), ("lc", lc), ("J", J)):
            try:
                arr = np.array(value, dtype=float).reshape(-1)
            except (TypeError, ValueError) as exc:
                raise ParameterError(f"{name} must be a sequence of numbers, got {value!r}") from exc
            arrays[name] = arr
            lengths.add(arr.size)
        if len(lengths) != 1:
            sizes = ", ".join(f"{k}: {v.size}" for k, v in arrays.items())
            raise ShapeError(f"m, l, lc and J must have one entry per link, got lengths {sizes}")
        n = _check_n(lengths.pop())
        for name, arr in arrays.items():
            unit, bound, strict, what = PARAMETER_SPECS[name]
            for i, v in enumerate(arr, start=1):
                if not math.isfinite(v):
                    raise ParameterError(f"{name}[{i}] = {v} {unit} ({what} of link {i}) must be finite")
                if (strict and v <= bound) or (not strict and v < bound):
                    rel = ">" if strict else ">="
                    raise ParameterError(
                        f"{name}[{i}] = {v} {unit} ({what} of link {i}) must be {rel} {bound:g}")
        try:
            g = float(g)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"g must be a number in m/s2, got {g!r}") from exc
        if not math.isfinite(g) or g < 0:
            raise ParameterError(f"g = {g} m/s2 (gravitational acceleration) must be finite and >= 0")

        self.n = n
        self.m = arrays["m"]
        self.l = arrays["l"]
        self.lc = arrays["lc"]
        self.J = arrays["J"]
        self.g = g
        for arr in arrays.values():
            arr.setflags(write=False)

        r = np.zeros((n, n))
        for k in range(n):
            r[k, :k] = self.l[:k]
            r[k, k] = self.lc[k]
        # P = r^T diag(m) r and s = r^T m summed over k in increasing order with elementwise products (not
        # BLAS, whose kernels fuse and reorder differently on different CPUs): the same doubles on every
        # machine, and the same as the native plant FMU's C (plant_fmu/native/plant_native.c, derive_chain)
        P = np.zeros((n, n))
        s = np.zeros(n)
        for k in range(n):
            P += np.outer(r[k], self.m[k] * r[k])
            s += r[k] * self.m[k]
        T = np.tril(np.ones((n, n)))
        self._d = _Derived(P=P, s=s, T=T)
        self._idx = np.arange(n)
        self._xdot = None
        self._mb = None
        self._kin = None
        self._dp5 = None    # the integrator's generated substep (plant_fmu.integrate.dp5_substep)
        self._xdot_push = None
        self._dp5_push = None   # ... with a push at the hip (plant_fmu.integrate.dp5_substep(chain, push=True))

    @property
    def _mass_bias(self):
        """Generated ``mb(q, qd) -> (D rows, b)`` on plain sequences (see :mod:`plant_fmu._codegen`)."""
        if self._mb is None:
            from ._codegen import make_mass_bias
            self._mb = make_mass_bias(self._d.P.tolist(), self._d.s.tolist(), self.J.tolist(), self.g)
        return self._mb

    @property
    def _outputs(self):
        """Generated ``kin(q, qd) -> (x, y, E)`` on plain sequences: link ends and energy
        (see :func:`plant_fmu._codegen.outputs_source`); :meth:`link_ends` and :meth:`energy`
        use it, so the plant's outputs equal them exactly."""
        if self._kin is None:
            from ._codegen import make_outputs
            self._kin = make_outputs(self._d.P.tolist(), self._d.s.tolist(), self.J.tolist(), self.g,
                                     self.l.tolist())
        return self._kin

    @property
    def _state_derivative(self):
        """Generated ``f(x, u) -> [qd..., qdd...]`` on plain lists (see :mod:`plant_fmu._codegen`)."""
        if self._xdot is None:
            from ._codegen import make_state_derivative
            self._xdot = make_state_derivative(self._d.P.tolist(), self._d.s.tolist(), self.J.tolist(), self.g)
        return self._xdot

    @property
    def _state_derivative_push(self):
        """Generated ``f(x, u) -> [qd..., qdd...]`` with a push at the hip: ``u`` has n + 2 entries, the last two
        the world-frame force ``(F_x, F_y)`` at the hip (see :mod:`plant_fmu._codegen`, :meth:`hip_jacobian`)."""
        if self._xdot_push is None:
            from ._codegen import make_state_derivative
            self._xdot_push = make_state_derivative(self._d.P.tolist(), self._d.s.tolist(), self.J.tolist(), self.g,
                                                    push=self.l.tolist())
        return self._xdot_push

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def default(cls, n: int) -> "LinkChain":
        """The default chain for n links (see :func:`default_parameters`)."""
        return cls(**default_parameters(n))

    def parameters(self) -> dict:
        """The parameters as plain lists (``m``, ``l``, ``lc``, ``J``, ``g``)."""
        return {"m": self.m.tolist(), "l": self.l.tolist(), "lc": self.lc.tolist(),
                "J": self.J.tolist(), "g": self.g}

    def __repr__(self) -> str:
        p = self.parameters()
        return (f"LinkChain(m={p['m']}, l={p['l']}, lc={p['lc']}, J={p['J']}, g={p['g']})")

    @property
    def total_mass(self) -> float:
        return float(self.m.sum())

    # ------------------------------------------------------------------ validation
    def _vec(self, name, value) -> np.ndarray:
        return _as_vector(name, value, self.n)

    def _tau_vec(self, tau) -> np.ndarray:
        return _as_vector("tau", tau, self.n - 1)

    # ------------------------------------------------------------------ fast private path
    def _theta(self, q):
        return np.cumsum(q)

    def _mass_matrix(self, q):
        th = np.cumsum(q)
        d = th[:, None] - th[None, :]
        M = self._d.P * np.cos(d)
        M[self._idx, self._idx] += self.J
        # T^T M T: reverse cumulative sums over rows then columns
        X = np.cumsum(M[::-1], axis=0)[::-1]
        D = np.cumsum(X[:, ::-1], axis=1)[:, ::-1]
        return 0.5 * (D + D.T)  # exactly symmetric (the cumulative sums round differently)

    def _coriolis_matrix(self, q, qd):
        th = np.cumsum(q)
        thd = np.cumsum(qd)
        d = th[:, None] - th[None, :]
        Cth = self._d.P * np.sin(d) * thd[None, :]
        X = np.cumsum(Cth[::-1], axis=0)[::-1]
        return np.cumsum(X[:, ::-1], axis=1)[:, ::-1]

    def _gravity(self, q):
        th = np.cumsum(q)
        dV = -self.g * self._d.s * np.sin(th)
        return np.cumsum(dV[::-1])[::-1]

    def _bias(self, q, qd):
        th = np.cumsum(q)
        thd = np.cumsum(qd)
        d = th[:, None] - th[None, :]
        # Cth @ thd + dV/dtheta, then T^T
        c = (self._d.P * np.sin(d)) @ (thd * thd) - self.g * self._d.s * np.sin(th)
        return np.cumsum(c[::-1])[::-1]

    def _forward_dynamics(self, q, qd, tau, f_ext=None):
        u = np.empty(self.n)
        u[0] = 0.0
        u[1:] = tau
        if f_ext is not None:
            u = u + self._hip_jacobian(q).T @ np.asarray(f_ext, dtype=float)
        return np.linalg.solve(self._mass_matrix(q), u - self._bias(q, qd))

    @property
    def hip_link(self) -> int:
        """The link whose distal end is the hip, the point where a push acts: ``n // 2`` (1-based), i.e. chain
        joint ``n // 2 + 1`` (even n = 2k: the walker's hip, joint k + 1; odd n: joint (n - 1) / 2 + 1)."""
        return self.n // 2

    def _hip_jacobian(self, q):
        th = np.cumsum(q)
        k = self.n // 2
        Jh = np.zeros((2, self.n))
        # p_hip = sum_{a < k} l_a u(theta_a), d p / d theta_a = l_a (-cos, -sin); d theta_a / d q_j = 1 for a >= j
        dth = np.vstack([-self.l[:k] * np.cos(th[:k]), -self.l[:k] * np.sin(th[:k])])
        Jh[:, :k] = np.cumsum(dth[:, ::-1], axis=1)[:, ::-1]
        return Jh

    # ------------------------------------------------------------------ public, validated API
    def mass_matrix(self, q) -> np.ndarray:
        """Inertia matrix D(q), shape (n, n), symmetric positive definite, independent of q1."""
        return self._mass_matrix(self._vec("q", q))

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """Coriolis/centrifugal matrix C(q, qd) in the Christoffel form, shape (n, n).

        ``dD/dt - 2 C`` is skew-symmetric; ``C(q, qd) @ qd`` is the velocity-dependent force.
        """
        return self._coriolis_matrix(self._vec("q", q), self._vec("qd", qd))

    def gravity(self, q) -> np.ndarray:
        """Gravity vector G(q) = dV/dq, shape (n,)."""
        return self._gravity(self._vec("q", q))

    def bias(self, q, qd) -> np.ndarray:
        """Coriolis, centrifugal and gravity forces C(q, qd) qd + G(q), shape (n,)."""
        return self._bias(self._vec("q", q), self._vec("qd", qd))

    def input_matrix(self) -> np.ndarray:
        """Input matrix B of shape (n, n-1): generalized forces u = B tau, u_1 = 0."""
        B = np.zeros((self.n, self.n - 1))
        B[1:, :] = np.eye(self.n - 1)
        return B

    def forward_dynamics(self, q, qd, tau, f_ext=None) -> np.ndarray:
        """Joint accelerations qdd solving D qdd + C qd + G = B tau (+ J_hip(q)^T F_ext).

        Parameters
        ----------
        q, qd : array_like, shape (n,)
        tau : array_like, shape (n-1,)
            Torques on joints 2..n [N m].
        f_ext : array_like, shape (2,), optional
            A force [N] (world frame) at the hip (:attr:`hip_link`, :meth:`hip_jacobian`), e.g. a push.
        """
        q = self._vec("q", q)
        if f_ext is not None:
            f_ext = _as_vector("f_ext", f_ext, 2)
        return self._forward_dynamics(q, self._vec("qd", qd), self._tau_vec(tau), f_ext)

    def hip_position(self, q) -> np.ndarray:
        """The hip (the distal end of link :attr:`hip_link`) relative to the pivot, shape (2,) [m]."""
        x, y = self.link_ends(q)
        k = self.hip_link - 1
        return np.array([x[k], y[k]])

    def hip_jacobian(self, q) -> np.ndarray:
        """``d p_hip / d q``, shape (2, n): a force F at the hip does the generalized force ``J^T F``."""
        return self._hip_jacobian(self._vec("q", q))

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """Generalized forces D qdd + C qd + G, shape (n,) (the first entry is the pivot's)."""
        q, qd, qdd = self._vec("q", q), self._vec("qd", qd), self._vec("qdd", qdd)
        return self._mass_matrix(q) @ qdd + self._bias(q, qd)

    def kinetic_energy(self, q, qd) -> float:
        """Kinetic energy 0.5 qd^T D(q) qd [J]."""
        q, qd = self._vec("q", q), self._vec("qd", qd)
        return float(0.5 * qd @ self._mass_matrix(q) @ qd)

    def potential_energy(self, q) -> float:
        """Potential energy V(q) = g sum_k m_k y_k [J] (zero with every centre of mass at y = 0)."""
        q = self._vec("q", q)
        return float(self.g * self._d.s @ np.cos(np.cumsum(q)))

    def energy(self, q, qd) -> float:
        """Total mechanical energy K + V [J]."""
        q, qd = self._vec("q", q), self._vec("qd", qd)
        return self._outputs(q.tolist(), qd.tolist())[2]

    def _energy(self, q, qd):
        return 0.5 * qd @ self._mass_matrix(q) @ qd + self.g * self._d.s @ np.cos(np.cumsum(q))

    # ------------------------------------------------------------------ kinematics
    def link_ends(self, q):
        """Distal end of every link: ``(x, y)``, each of shape (n,) [m].

        ``x[-1], y[-1]`` is the end of link n (the swing foot of the knee walker).
        """
        ql = self._vec("q", q).tolist()
        x, y, _ = self._outputs(ql, ql)
        return np.array(x), np.array(y)

    def joint_positions(self, q) -> np.ndarray:
        """Positions of the pivot, every joint and the distal end of link n, shape (n+1, 2) [m]."""
        x, y = self.link_ends(q)
        return np.column_stack([np.concatenate([[0.0], x]), np.concatenate([[0.0], y])])

    def com_positions(self, q) -> np.ndarray:
        """Centre of mass of every link, shape (n, 2) [m]."""
        th = np.cumsum(self._vec("q", q))
        x, y = self.link_ends(q)
        x0 = np.concatenate([[0.0], x[:-1]])
        y0 = np.concatenate([[0.0], y[:-1]])
        return np.column_stack([x0 - self.lc * np.sin(th), y0 + self.lc * np.cos(th)])

    def center_of_mass(self, q) -> np.ndarray:
        """Centre of mass of the whole chain, shape (2,) [m]."""
        return self.m @ self.com_positions(q) / self.total_mass

    # ------------------------------------------------------------------ derivatives (for controllers)
    def mass_matrix_gradient(self, q) -> np.ndarray:
        """Partial derivatives of D: ``dD[k] = dD/dq_{k+1}``, shape (n, n, n).

        ``dD[0]`` is zero (kinetic symmetry in q1).
        """
        q = self._vec("q", q)
        n = self.n
        th = np.cumsum(q)
        d = th[:, None] - th[None, :]
        S = -self._d.P * np.sin(d)  # d M[a,b] / d(theta_a - theta_b)
        T = self._d.T
        out = np.zeros((n, n, n))
        # dM/dtheta_c: rows a = c contribute S[c, b], columns b = c contribute -S[a, c]
        dMth = np.zeros((n, n, n))
        for c in range(n):
            dMth[c, c, :] += S[c, :]
            dMth[c, :, c] -= S[:, c]
        for k in range(n):
            dM = dMth[k:].sum(axis=0)  # d theta_c / d q_k = 1 for c >= k
            out[k] = T.T @ dM @ T
        return out

    def inverse_dynamics_derivatives(self, q, qd, qdd):
        """Partial derivatives of the inverse dynamics ``u = D(q) qdd + C(q, qd) qd + G(q)``.

        Returns ``(du/dq, du/dqd)``, each of shape (n, n) (``qdd`` held fixed), exact (closed form).

        In absolute angles ``c_a = sum_b M_ab thdd_b + P_ab sin(th_a - th_b) thd_b^2 - g s_a sin th_a``
        (see the module docstring), so with ``SP = P sin(th_a - th_b)``, ``CP = P cos(th_a - th_b)``

            dc_a/dth_c = delta_ac (sum_b CP_ab thd_b^2 - SP_ab thdd_b - g s_a cos th_a)
                         + SP_ac thdd_c - CP_ac thd_c^2,
            dc_a/dthd_c = 2 SP_ac thd_c,

        and ``u = T^T c`` with ``th = T q``: ``du/dq = T^T (dc/dth) T``, likewise for ``qd``.
        The linearization of the forward dynamics follows as ``dqdd/dq = -D^{-1} du/dq``,
        ``dqdd/dqd = -D^{-1} du/dqd``, ``dqdd/dtau = D^{-1} B``.
        """
        q, qd, qdd = self._vec("q", q), self._vec("qd", qd), self._vec("qdd", qdd)
        return self._id_derivatives(q, qd, qdd)

    def _id_derivatives(self, q, qd, qdd):
        th = np.cumsum(q)
        thd = np.cumsum(qd)
        thdd = np.cumsum(qdd)
        d = th[:, None] - th[None, :]
        P = self._d.P
        SP = P * np.sin(d)
        CP = P * np.cos(d)
        w2 = thd * thd
        dth = SP * thdd[None, :] - CP * w2[None, :]
        dth[self._idx, self._idx] += CP @ w2 - SP @ thdd - self.g * self._d.s * np.cos(th)
        dthd = SP * (2.0 * thd)[None, :]
        # T^T X T: suffix sums over rows, then over columns
        def tt(X):
            X = np.cumsum(X[::-1], axis=0)[::-1]
            return np.cumsum(X[:, ::-1], axis=1)[:, ::-1]
        return tt(dth), tt(dthd)

    def gravity_jacobian(self, q) -> np.ndarray:
        """``dG/dq`` (the Hessian of V), shape (n, n), symmetric."""
        q = self._vec("q", q)
        th = np.cumsum(q)
        h = -self.g * self._d.s * np.cos(th)  # d2V/dtheta_a^2 (diagonal in theta)
        T = self._d.T
        return T.T @ (h[:, None] * T)

    def gravity_hessian(self, q) -> np.ndarray:
        """Second derivatives of G: ``H[i, j, k] = d^2 G_i / (dq_j dq_k)``, shape (n, n, n)."""
        q = self._vec("q", q)
        th = np.cumsum(q)
        t3 = self.g * self._d.s * np.sin(th)  # d3V/dtheta_a^3
        # H[i,j,k] = sum_{a >= max(i,j,k)} t3[a]
        tail = np.cumsum(t3[::-1])[::-1]
        i = self._idx
        mx = np.maximum(np.maximum(i[:, None, None], i[None, :, None]), i[None, None, :])
        return tail[mx]
