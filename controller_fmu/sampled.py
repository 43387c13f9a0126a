"""The sampled-data LQR outer law: tracking that survives sampling, delay and model error.

The paper's Theorem 3 law is designed in continuous time with high gains and diverges under a zero-order
hold, a one-step input delay or a plant that is not the model.  This module keeps the rest of the
controller (the reference, the coordinate change (25), the Theorem 1 torque map realizing ``xi4' = w``, the
PD of the constraint coordinates) and replaces the outer law by a finite-horizon, discrete-time,
time-varying LQR designed for the loop a master runs:

* :func:`inner_linearization` -- the torque map's exact derivatives (implicit function theorem);
* :class:`SampledLQR` -- the zero-order-hold discretization on the grid ``t_k = min(k h, T)``, the
  affine Riccati recursion and the gains in the controller's error coordinates ``z``
  (:func:`error_jacobian`); the law ``w_k = w_r(t_k) - K_z[k] . z - kff_k``;
* :class:`LQRWeights` -- Bryson's-rule weights in joint-space units;
* :class:`ContactBound` -- ``w`` moved as little as possible into the friction cone of the model's
  ground force;
* :meth:`SampledLQR.predict` -- the one-step delay compensation (a second-order Taylor step).

The derivation, the choice of weights and the measured figures: ``docs/sampled_lqr.md``; the contact
bound and the alternatives to it: ``docs/contact.md``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from plant_fmu.integrate import step as plant_step

from .controller import ControllerOutput, GAController
from .reference import DesignError

__all__ = ["ContactBound", "LQRWeights", "SampledLQR", "error_jacobian", "inner_linearization",
           "plant_linearization", "riccati"]


def _positive(name, value, unit):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number in {unit}, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} = {value!r} {unit} must be finite and > 0")
    return v


@dataclass(frozen=True)
class LQRWeights:
    """Weights of the sampled-data LQR (Bryson's rule, joint-space units).

    Parameters
    ----------
    angle : float or sequence of n floats
        Joint-angle error [rad] that costs as much as ``w_scale`` of input (default 0.05).
    rate : float or sequence of n floats
        Joint-rate error [rad/s] (default 0.45).
    w_scale : float
        Virtual input ``w`` [N m/s^2] (default 200).
    terminal : float
        Factor of the terminal weight ``Q_N = terminal Q`` (>= 0, default 300).

    The defaults were chosen on the default 4-link step (twice the default perturbation; plant
    masses and inertias x0.9, x1.1 and two per-link random sets within +-10 %; h = 1, 2, 5 ms;
    Gauss-Seidel and Jacobi with the delay compensation; and 4 x the perturbation at 1 ms):
    errors along the step are cheap (0.05 rad), the end of the step dominates (``terminal =
    300``: the state at T, where the next step or the posture hold starts, is what walking
    needs).  Without a contact bound (0.05 rad, 1 rad/s, 100 N m/s^2, 300; chosen among seven
    sets) the worst case was 2.7 mrad at T and 87 N m, but the law needs the ground to pull.
    With the default :class:`ContactBound` the rate weight and the input scale were chosen again
    on the grid (rate 0.3-1.5 rad/s x w 80-250 N m/s^2, terminal 200-1000, angle 0.04-0.07 rad):
    a stiffer rate weight damps the excursion after the bounded start, which model error
    otherwise turns into an error at T; worst 4.3 mrad at T, 65 N m; 4 x perturbation 27-43 mrad
    (``benchmarks/bench_robustness.py`` prints the table through the FMUs; docs/contact.md: from 4 x no
    motion in the cone ends within 15 mrad).
    """

    angle: object = 0.05
    rate: object = 0.45
    w_scale: float = 200.0
    terminal: float = 300.0

    def __post_init__(self):
        for name, unit in (("angle", "rad"), ("rate", "rad/s")):
            v = getattr(self, name)
            vals = list(v) if np.ndim(v) else [v]
            for i, x in enumerate(vals, 1):
                _positive(f"lqr {name} weight scale" + (f"[{i}]" if np.ndim(v) else ""), x, unit)
        _positive("lqr w weight scale", self.w_scale, "N.m/s2")
        t = self.terminal
        if not (isinstance(t, (int, float, np.floating, np.integer)) and math.isfinite(t) and t >= 0):
            raise ValueError(f"lqr terminal weight factor = {t!r} must be finite and >= 0")

    def matrices(self, n: int):
        """``(Q (2n, 2n), r, Q_N)``."""
        sc = []
        for name in ("angle", "rate"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.ndim and v.shape != (n,):
                raise ValueError(f"lqr {name} weight scales must be one number or one per joint "
                                 f"(shape ({n},)), got shape {v.shape}")
            sc.append(np.broadcast_to(v, (n,)))
        qd = np.concatenate([sc[0] ** -2.0, sc[1] ** -2.0])
        Q = np.diag(qd)
        return Q, self.w_scale ** -2, float(self.terminal) * Q


@dataclass(frozen=True)
class ContactBound:
    """The friction cone the sampled-data LQR keeps the model's ground force in (see the module
    docstring).

    Parameters
    ----------
    mu : float
        Friction ratio ``|F_x| / F_y`` the law allows (default 0.55: a margin below 0.6 for the mean
        over a communication step, which the plant reports, against the value at its start, which the
        law bounds; ``docs/contact.md``); > 0.
    normal_min : float
        Least vertical force [N] (default 10 N, 8.5 % of the default walker's weight); >= 0.

    Level ground in the controller's frame (``F`` of :func:`plant_fmu.contact.ground_force`).
    """

    mu: float = 0.55
    normal_min: float = 10.0

    def __post_init__(self):
        _positive("contact bound friction ratio mu", self.mu, "")
        v = self.normal_min
        if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"contact bound normal_min = {v!r} N must be finite and >= 0")


def _third_gravity(fast, cset, co, q1, h):
    """Third derivatives ``(G_111, G_112, G_122, G_222)`` of ``Gbar1(q1, h)`` (1 = q1, 2 = h)."""
    n = fast.n
    p, dp, ddp = cset(h)
    d3 = cset.third(h)
    z = np.zeros((4, n))
    z[0, co.g] = h
    z[1, co.g] = 1.0
    z[0, co.r] = p
    z[1, co.r] = dp
    z[2, co.r] = ddp
    z[3, co.r] = d3
    psi, d1, d2, d3s = np.cumsum(z, axis=1)
    th = q1 + psi
    S = fast._gs * np.sin(th)
    C = fast._gs * np.cos(th)
    return (C.sum(), C @ d1, C @ (d1 * d1) + S @ d2,
            C @ (d1 * d1 * d1) + 3.0 * S @ (d1 * d2) - C @ d3s)


def inner_linearization(ctrl: GAController, t: float, q, qd, w: float = 0.0):
    """The Theorem 1 torque map of ``ctrl`` at ``(t, q, qd)`` for the virtual input ``w`` and its
    exact derivatives (see the module docstring, item 1).

    Returns
    -------
    tau : ndarray (n-1,)
    qdd : ndarray (n,)
        The model's accelerations under ``tau``.
    dtau_dx : ndarray (n-1, 2n)
        ``d tau / d (q, qd)``.
    dtau_dw : ndarray (n-1,)
    plant : tuple
        ``(D, du/dq, du/dqd)`` at ``(q, qd, qdd)`` (reused by :func:`plant_linearization`).
    """
    co, ch, fast = ctrl.coords, ctrl.chain, ctrl.lin.fast
    n = ctrl.n
    m = n - 1
    g, r = int(co.g), [int(j) for j in co.r]
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    q1, h, q1d, hd = q[0], q[g], qd[0], qd[g]
    p, dp, ddp, _, _, _, grad, H = fast.all_terms(q1, h)
    d3p = co.cset.third(h) if r else np.zeros(0)
    g0, g1 = grad
    D = ch._mass_matrix(q)
    b = ch._bias(q, qd)
    kp, kd = ctrl.kp, ctrl.kd
    ne = 2 * n - 1
    Mu = np.zeros((ne, n + m))
    e0 = np.zeros(ne)
    Mu[:n, :n] = D
    Mu[1:n, n:] = -np.eye(m)
    e0[:n] = b
    for k, j in enumerate(r):
        row = n + k
        Mu[row, j] = 1.0
        Mu[row, g] = -dp[k]
        e0[row] = -ddp[k] * hd * hd + kp * (q[j] - p[k]) + kd * (qd[j] - dp[k] * hd)
    row = ne - 1
    Mu[row, 0] = -g0
    Mu[row, g] = -g1
    e0[row] = -(H[0, 0] * q1d * q1d + 2.0 * H[0, 1] * q1d * hd + H[1, 1] * hd * hd) - w
    lu = np.linalg.solve(Mu, -e0)
    qdd, tau = lu[:n], lu[n:]

    IDq, IDqd = ch._id_derivatives(q, qd, qdd)
    Ex = np.zeros((ne, 2 * n + 1))
    Ex[:n, :n] = IDq
    Ex[:n, n:2 * n] = IDqd
    for k, j in enumerate(r):
        row = n + k
        Ex[row, j] += kp
        Ex[row, g] += -ddp[k] * qdd[g] - d3p[k] * hd * hd - kp * dp[k] - kd * ddp[k] * hd
        Ex[row, n + j] += kd
        Ex[row, n + g] += -2.0 * ddp[k] * hd - kd * dp[k]
    T111, T112, T122, T222 = _third_gravity(fast, co.cset, co, q1, h)
    row = ne - 1
    Ex[row, 0] = (-(T111 * q1d * q1d + 2.0 * T112 * q1d * hd + T122 * hd * hd)
                  - H[0, 0] * qdd[0] - H[0, 1] * qdd[g])
    Ex[row, g] = (-(T112 * q1d * q1d + 2.0 * T122 * q1d * hd + T222 * hd * hd)
                  - H[0, 1] * qdd[0] - H[1, 1] * qdd[g])
    Ex[row, n] = -2.0 * (H[0, 0] * q1d + H[0, 1] * hd)
    Ex[row, n + g] = -2.0 * (H[0, 1] * q1d + H[1, 1] * hd)
    Ex[row, 2 * n] = -1.0                                   # d/dw
    du = np.linalg.solve(Mu, -Ex)
    return tau, qdd, du[n:, :2 * n], du[n:, 2 * n], (D, IDq, IDqd)


def error_jacobian(ctrl: GAController, q, qd) -> np.ndarray:
    """``P = dz/dx`` (2n, 2n) of the controller's error coordinates
    ``z = (e1..e4, rho_j, rhod_j)`` with respect to ``x = (q, qd)`` (``e = xi(x) - xi_r(t)``, so
    ``P`` does not depend on ``t``); closed form from (53) and the constraints."""
    co, fast = ctrl.coords, ctrl.lin.fast
    n = ctrl.n
    g, r = int(co.g), [int(j) for j in co.r]
    q1, h, q1d, hd = q[0], q[g], qd[0], qd[g]
    p, dp, ddp, d11, d12, _, grad, H = fast.all_terms(q1, h)
    _, _, d11p, d12p = fast.inertia_row(h)
    P = np.zeros((2 * n, 2 * n))
    P[0, 0], P[0, g] = 1.0, d12 / d11                                   # xi1 = q1 + F(h)
    P[1, g], P[1, n], P[1, n + g] = d11p * q1d + d12p * hd, d11, d12    # xi2
    P[2, 0], P[2, g] = -grad[0], -grad[1]                               # xi3 = -Gbar1
    P[3, 0] = -(H[0, 0] * q1d + H[0, 1] * hd)                           # xi4
    P[3, g] = -(H[0, 1] * q1d + H[1, 1] * hd)
    P[3, n], P[3, n + g] = -grad[0], -grad[1]
    m = len(r)
    for k, j in enumerate(r):
        P[4 + k, j], P[4 + k, g] = 1.0, -dp[k]                          # rho_j
        P[4 + m + k, n + j], P[4 + m + k, n + g] = 1.0, -dp[k]          # rhod_j
        P[4 + m + k, g] = -ddp[k] * hd
    return P


def plant_linearization(D, IDq, IDqd):
    """``(A (2n, 2n), B (2n, n-1))`` of ``x' = (qd, D^{-1}(S tau - b))`` from the inverse
    dynamics' derivatives at the point."""
    n = D.shape[0]
    S = np.zeros((n, n - 1))
    S[1:] = np.eye(n - 1)
    X = np.linalg.solve(D, np.hstack([IDq, IDqd, S]))
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :] = -X[:, :2 * n]
    B = np.zeros((2 * n, n - 1))
    B[n:] = X[:, 2 * n:]
    return A, B


def riccati(A, B, c, Q, r, QN, a):
    """Finite-horizon LQR with an affine term, single input.

    Minimizes ``sum_k a_k (x_k^T Q x_k + r w_k^2) + x_N^T QN x_N`` subject to
    ``x_{k+1} = A_k x_k + B_k w_k + c_k`` (``k = 0..N-1``) by the backward recursion of the
    module docstring (item 4); the optimal input is ``w_k = -K_k x_k - kff_k``.

    Parameters
    ----------
    A : ndarray (N, m, m)
    B : ndarray (N, m)
    c : ndarray (N, m)
    Q, QN : ndarray (m, m)
    r : float
    a : ndarray (N,)
        Weights of the running cost per period (``h_k / T``).

    Returns
    -------
    K : ndarray (N, m)
    kff : ndarray (N,)
    P0 : ndarray (m, m)
        The cost-to-go matrix at ``k = 0``.
    """
    N, m = B.shape
    P = np.array(QN, dtype=float)
    p = np.zeros(m)
    K = np.empty((N, m))
    kff = np.empty(N)
    for k in range(N - 1, -1, -1):
        Ak, Bk, ak = A[k], B[k], a[k]
        PB = P @ Bk
        s = ak * r + Bk @ PB
        Kk = (PB @ Ak) / s
        gv = P @ c[k] + p
        kff[k] = (Bk @ gv) / s
        Acl = Ak - np.outer(Bk, Kk)
        P = ak * Q + Ak.T @ P @ Acl
        P = 0.5 * (P + P.T)
        p = Acl.T @ gv
        K[k] = Kk
    return K, kff, P


class SampledLQR:
    """The sampled-data LQR outer law around a designed :class:`GAController`.

    Parameters
    ----------
    ctrl : GAController
        The designed controller (reference, coordinates, torque map, posture hold).
    h : float
        Sample period [s] the law is designed for (the master's communication step), > 0.
    weights : LQRWeights, optional
    input_delay : {0, 1}
        1: the master applies the torque one period late (Jacobi); the law then runs on the
        one-step prediction (:meth:`predict`).
    contact : ContactBound or None
        The friction cone the law keeps the model's ground force in (default ``ContactBound()``);
        ``None``: no bound (the LQR's ``w`` as it is).

    Attributes
    ----------
    h, N : float, int
        Sample period and number of periods on ``[0, T]``.
    t_grid : ndarray (N+1,)
    K : ndarray (N, 2n)
        Feedback gains on ``dx = x - x_k^r``.
    Kz : ndarray (N, 2n)
        The same gains on the error coordinates ``z``: ``w_k = -Kz[k] . z - kff[k]``.
    kff : ndarray (N,)
    design_time : float
        Wall time of the design [s].
    """

    law_name = "sampled-data LQR"

    def __init__(self, ctrl: GAController, h: float, weights: LQRWeights = None,
                 input_delay: int = 0, contact: "ContactBound | None" = ContactBound()):
        t_start = time.perf_counter()
        if not isinstance(ctrl, GAController):
            raise TypeError(f"ctrl must be a GAController, got {type(ctrl).__name__}")
        self.h = h = _positive("sample period h", h, "s")
        if input_delay not in (0, 1) or isinstance(input_delay, bool):
            raise ValueError(f"input_delay must be 0 or 1 (communication steps), got {input_delay!r}")
        self.weights = weights = LQRWeights() if weights is None else weights
        if not isinstance(weights, LQRWeights):
            raise TypeError(f"weights must be an LQRWeights, got {type(weights).__name__}")
        if contact is not None and not isinstance(contact, ContactBound):
            raise TypeError(f"contact must be a ContactBound or None, got {type(contact).__name__}")
        self.contact = contact
        self.ctrl = ctrl
        self.n = n = ctrl.n
        self.T = T = ctrl.T
        self.input_delay = int(input_delay)
        self.N = N = max(1, int(math.ceil(T / h - 1e-9)))
        if N > 10 ** 6:
            raise ValueError(f"sample period h = {h} s gives {N} periods over T = {T} s (limit 1e6)")
        self.t_grid = tg = np.minimum(np.arange(N + 1) * h, T)
        # the reference's virtual input w_r(t_k) (0 for the pseudo-passive step): the design's
        # torque tau_k^r realizes it, and the LQR's w is the deviation from it
        wr = np.array([ctrl.ref.w(float(t)) for t in tg])
        X, Tn, A, B, Kx, Kw = self._linearize(tg, wr)
        Phi, Gam, c = self._discretize(tg, X, Tn, A, B)
        Ad = Phi + Gam @ Kx[:N]
        Bd = np.einsum("kij,kj->ki", Gam, Kw[:N])
        Q, r, QN = weights.matrices(n)
        with np.errstate(all="ignore"):
            K, kff, P = riccati(Ad, Bd, c, Q, r, QN, np.diff(tg) / T)
        for name, arr in (("the one-sample map is", Ad), ("the feedback gains are", K),
                          ("the feedforward is", kff)):
            if not np.all(np.isfinite(arr)):
                k = int(np.argmax(~np.isfinite(arr.reshape(arr.shape[0], -1)).any(axis=1)))
                raise DesignError(
                    f"sampled-data LQR design failed: {name} not finite at t = {tg[k]:.4g} s (h = {h} s); "
                    f"the model's inner loop is too stiff for this sample period (kp = {ctrl.kp:g}, "
                    f"kd = {ctrl.kd:g}: need kd h and kp h^2 well below 1) or the weights are extreme")
        # the law runs in the error coordinates z = (e, rho, rhod): K_z = K_x P^{-1}, the same
        # linear problem (dz = P dx) with the nonlinear coordinates of the GA embedding
        Kz = np.empty_like(K)
        for k in range(N):
            Pk = error_jacobian(ctrl, X[k, :n], X[k, n:])
            Kz[k] = np.linalg.solve(Pk.T, K[k])
        kff = kff - wr[:N]              # the law's w is the whole virtual input: w_r + the LQR's
        self.K, self.Kz, self.kff = K, Kz, kff
        self.x_ref, self.tau_ref = X, Tn
        self.Phi, self.Gamma, self.c = Phi, Gam, c
        self.A_cl_model, self.B_model = Ad, Bd      # one-sample map of the model's closed loop
        self.P0 = P
        #: the law as the table GAController._evaluate reads inline: (K_z rows, kff, 1/h, N - 1) and,
        #: with a contact bound, (mu, normal_min)
        self._gains = (Kz.tolist(), kff.tolist(), 1.0 / h, N - 1) + (
            () if contact is None else ((float(contact.mu), float(contact.normal_min)),))
        self.design_time = time.perf_counter() - t_start

    # ------------------------------------------------------------------ design steps
    def _linearize(self, tg, wr):
        """At each grid time: the reference state ``X``, the inner map's torque ``Tn`` and its derivatives
        ``Kx = dtau/dx``, ``Kw = dtau/dw``, and the plant's linearization ``A``, ``B``."""
        ctrl, n = self.ctrl, self.n
        m = n - 1
        M = tg.size
        X = np.empty((M, 2 * n))
        Tn = np.empty((M, m))
        A = np.empty((M, 2 * n, 2 * n))
        B = np.empty((M, 2 * n, m))
        Kx = np.empty((M, m, 2 * n))
        Kw = np.empty((M, m))
        for k, t in enumerate(tg):
            qr, qdr = ctrl.reference(t)
            tau, _, dx, dw, pl = inner_linearization(ctrl, t, qr, qdr, wr[k])
            X[k, :n], X[k, n:] = qr, qdr
            Tn[k] = tau
            A[k], B[k] = plant_linearization(*pl)
            Kx[k], Kw[k] = dx, dw
        return X, Tn, A, B, Kx, Kw

    def _discretize(self, tg, X, Tn, A, B):
        """The zero-order hold over each period: ``[Phi_k, Gamma_k] = expm([[Abar, Bbar], [0, 0]] h_k)`` (the
        means of the two ends) and the affine term ``c_k`` (the model integrated one period with the held
        torque, less the next reference state)."""
        n, N = self.n, self.N
        c = np.empty((N, 2 * n))
        hk = np.diff(tg)
        big = np.zeros((N, 3 * n - 1, 3 * n - 1))
        big[:, :2 * n, :2 * n] = 0.5 * hk[:, None, None] * (A[:N] + A[1:])
        big[:, :2 * n, 2 * n:] = 0.5 * hk[:, None, None] * (B[:N] + B[1:])
        # one stacked expm for all periods (the same values as one call per period; a loop of small
        # calls is slow when the BLAS thread pool competes with other work on the machine)
        E = expm(big)
        Phi, Gam = E[:, :2 * n, :2 * n].copy(), E[:, :2 * n, 2 * n:].copy()
        for k in range(N):
            q1, qd1 = plant_step(self.ctrl.chain, X[k, :n], X[k, n:], Tn[k], float(hk[k]))
            c[k, :n], c[k, n:] = q1 - X[k + 1, :n], qd1 - X[k + 1, n:]
        return Phi, Gam, c

    # ------------------------------------------------------------------ law
    def index(self, t: float) -> int:
        """Grid index of the period that ``t`` falls in (nearest grid point, clipped to 0..N-1)."""
        k = int(t * self._gains[2] + 0.5) if t > 0 else 0      # as the inlined law in GAController._evaluate
        return self.N - 1 if k >= self.N else k

    def w_joint_space(self, t: float, q, qd) -> float:
        """The same law written on ``dx = x - x_k^r`` (``-K[k] . dx - kff[k]``): equal to the
        law to first order in the error (tests compare the two)."""
        k = self.index(t)
        dx = np.concatenate([np.asarray(q, float), np.asarray(qd, float)]) - self.x_ref[k]
        return float(-self.K[k] @ dx - self.kff[k])

    def _evaluate(self, t, q, qd) -> ControllerOutput:
        """Fast path (no validation): ``w`` of the LQR, then the controller's torque map."""
        if t > self.T:
            return self.ctrl._evaluate(t, q, qd)
        return self.ctrl._evaluate(t, q, qd, gains=self._gains)

    def evaluate(self, t, q, qd) -> ControllerOutput:
        """The law at ``t`` for the measured state (validated like
        :meth:`GAController.evaluate`; raises :class:`~controller_fmu.controller.InputError`)."""
        t = self.ctrl._time(t)
        q, qd = self.ctrl._state(q, qd)
        return self._evaluate(t, q, qd)

    def predict(self, t: float, q, qd, tau):
        """The model's state one period after ``t`` from ``(q, qd)`` with ``tau`` held (the delay
        compensation): a second-order Taylor step with the model's accelerations, over the grid's
        period on ``[0, T)`` and ``h`` after ``T`` (why not the design's linear one-sample map:
        ``docs/sampled_lqr.md``, "Delay compensation")."""
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        h = self.h
        if t < self.T - 1e-9:
            k = self.index(t)
            h = float(self.t_grid[k + 1] - self.t_grid[k])
        qdd = self.ctrl.chain._forward_dynamics(q, qd, np.asarray(tau, dtype=float))
        return q + h * qd + 0.5 * h * h * qdd, qd + h * qdd

    def report(self) -> dict:
        """Design figures: sample period, periods, weights, design time, largest gains."""
        return {"law": self.law_name, "sample_period": self.h, "periods": self.N,
                "input_delay": self.input_delay, "weights": self.weights.__dict__.copy(),
                "contact": None if self.contact is None else self.contact.__dict__.copy(),
                "max_abs_K": float(np.max(np.abs(self.K))), "design_time": self.design_time}

    # delegation so that SampledLQR can stand where a GAController is expected
    def __getattr__(self, name):
        if name in ("ctrl", "__setstate__"):
            raise AttributeError(name)
        return getattr(self.ctrl, name)
