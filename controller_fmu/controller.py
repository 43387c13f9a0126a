"""The n-link walking controller of Theorem 1 built on the GA embedding.

Design (once, in :class:`GAController`'s constructor)
------------------------------------------------------
1. Bind the constraints to the step, build the coordinates (25), the GA (Theorem 2) and the
   linearizing map (53) with F precomputed on ``[min(h0,hT) - margin, max(h0,hT) + margin]``.
2. Design the pseudo-passive reference (55) (:func:`controller_fmu.reference.design_reference`).
3. Sample the reference at Chebyshev nodes of ``[0, T]``: ``q_ref``, ``qd_ref`` (constraint joints
   from ``phi``), ``xi1_r`` and ``mu1, mu2, mu3`` (57)-(59); fit Chebyshev series and differentiate
   them for ``mu1', mu2', mu3', mu3''``; form ``N`` and ``mutilde1`` (60)-(62) and ``M1``.
4. Check over ``[0, T]`` (docs/paper_notes.md §8-9): ``N`` keeps one sign away from zero, ``det B`` of (35)
   along the reference and ``det J``, ``J = d(xi1, xi3)/d(qbar1, qbar2)``, stay away from zero
   (each ``|x| >= check_rel_tol * max |x|`` and no sign change).  A violation raises
   :class:`DesignError` naming the condition, its value and the time.
5. Gains of Theorem 3 (:func:`controller_fmu.tracking.design_gains`).

Law (per call of :meth:`GAController.evaluate`, ``0 <= t <= T``)
-----------------------------------------------------------------
* ``(q, qd) -> (qbar, qbar_dot)`` by (25); ``xi`` by (53) on ``(qbar1, qbar2, qbar1_dot, qbar2_dot)``
  (i.e. with ``dbar11, dbar12, Gbar1`` evaluated on the manifold point ``q_j = phi_j(qbar2)``);
  ``e = xi - xi_r(t)``; ``w = K . (et1, e2, e3, e4)`` (Theorem 3).
* Constraint joints: ``taubar_j = -kp qbar_j - kd qbar_dot_j``.
* GA joint: ``taubar_2`` solves ``xi4' = w`` exactly for the n-link at the measured state: with the
  exact relation (34) ``qdd_bar = B^{-1}(taubar + A)`` and ``qdd_1`` from (29), ``xi4' =
  -qbar_dot^T Hess(Gbar1) qbar_dot - grad Gbar1 . (qdd_1, qdd_ga)`` is affine in ``taubar_2``.  On the
  manifold this coincides with ``w`` of (53) with the paper's GA second row (tested).
* Physical torques by (37): ``tau = Dred qdd_{2..n} + bred``.

After the step (``t > T``): the controller holds the end posture of the actuated joints with
Spong's collocated computed torque, ``qdd_j = -hold_kp (q_j - q_ref_j(T)) - hold_kd qd_j`` for
``j = 2..n``, ``tau = Dred qdd + bred`` (the pivot is free).  The reference outputs are frozen at
``t = T`` (``q_ref(T)``, ``qd_ref(T)``, ``xi_r(T)``); ``e``, ``xi``, ``V`` are still computed from
the measured state with ``mu3, N`` frozen at ``T``; ``w`` is reported as 0.
"""
from __future__ import annotations

import math
import time
from types import SimpleNamespace
from dataclasses import dataclass, field
from typing import Mapping, NamedTuple, Union

import numpy as np

from plant_fmu.mechanics import LinkChain

from .constraints import bind_constraints
from .coordinates import GACoordinates
from .ga import GeneralizedAcrobot
from .linearization import PartialLinearization
from .reference import (ChebTable, DesignError, StepSpec, XiProfile, design_reference,
                        reference_from_profile, _rhs)
from .torque_map import TorqueMap, blend_trajectory, cone_limit
from .tracking import TrackingGains, design_gains, mu_along, theta_bound

__all__ = ["ControllerOutput", "DesignReport", "GAController", "InputError", "blend_trajectory",
           "check_state", "check_time", "cone_limit", "embedding"]


class InputError(ValueError):
    """A run-time input of the controller is invalid (shape or non-finite); names the input."""


class ControllerOutput(NamedTuple):
    """Result of one controller evaluation.

    Attributes
    ----------
    tau : ndarray (n-1,)   torques of joints 2..n [N m]
    e : ndarray (4,)       xi - xi_r
    xi : ndarray (4,)      xi of (53) at the measured state
    V : float              Lyapunov function of Theorem 3
    q_ref, qd_ref : ndarray (n,)   reference state at t (frozen at T after the step)
    w : float              the virtual input of (54) (0 after the step)
    phase : str            "step" for t <= T, "hold" after
    """

    tau: np.ndarray
    e: np.ndarray
    xi: np.ndarray
    V: float
    q_ref: np.ndarray
    qd_ref: np.ndarray
    w: float
    phase: str


@dataclass
class DesignReport:
    """Design figures of a :class:`GAController` (see :meth:`GAController.report`)."""

    n: int
    ga_joint: int
    T: float
    xi2_0: float
    xi3_0: float
    xi4: float
    theta: float
    theta_bound: float
    M1: float
    khat: list
    K: list
    N_min_abs: float
    N_sign: float
    detB_min_abs: float
    detJ_min_abs: float
    foot_clearance: float
    reference_end_error: float
    fit_error: float
    decoupling_min_abs: float
    reference_evaluations: int
    design_time: float
    extras: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d.pop("extras")
        d.update(self.extras)
        return d

    def __str__(self) -> str:
        lines = [f"GA controller design: n = {self.n}, GA joint {self.ga_joint}, T = {self.T} s",
                 f"  xi2(0) = {self.xi2_0:.9g} kg m2/s, xi3(0) = {self.xi3_0:.6g} N m, "
                 f"xi4 = {self.xi4:.6g} N m/s",
                 f"  theta = {self.theta:g} (proof's bound {self.theta_bound:.4g}), M1 = {self.M1:.4g}",
                 f"  K_hat = {np.round(self.khat, 6).tolist()}, K = {np.array(self.K).tolist()}",
                 f"  min |N| = {self.N_min_abs:.4g} (sign {self.N_sign:+.0f}), min |det B| = "
                 f"{self.detB_min_abs:.4g}, min |det J| = {self.detJ_min_abs:.4g}",
                 f"  min |d xi4'/d taubar2| = {self.decoupling_min_abs:.4g}",
                 f"  swing-foot clearance on (0.05T, 0.95T): {self.foot_clearance:.4g} m",
                 f"  reference end error {self.reference_end_error:.3g} rad, fit error "
                 f"{self.fit_error:.3g}, {self.reference_evaluations} trajectory integrations, "
                 f"design {self.design_time * 1e3:.0f} ms"]
        return "\n".join(lines)


def _finite_positive(name, v):
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {v!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be finite and > 0, got {v!r}")
    return v


def check_time(t) -> float:
    """``t`` [s] since the step's start as a float >= 0 (``InputError`` naming it otherwise)."""
    try:
        t = float(t)
    except (TypeError, ValueError):
        raise InputError(f"t must be a number, got {t!r}") from None
    if not math.isfinite(t):
        raise InputError(f"t must be finite, got {t}")
    if t < -1e-9:
        raise InputError(f"t = {t} s is before the start of the step (t >= 0)")
    return max(t, 0.0)


def check_state(q, qd, n: int):
    """``[q, qd]`` as float arrays of shape (n,), finite (``InputError`` naming the entry otherwise)."""
    out = []
    for name, v in (("q", q), ("qd", qd)):
        a = np.asarray(v, dtype=float)
        if a.shape != (n,):
            raise InputError(f"{name} must have shape ({n},), got shape {a.shape}")
        bad = np.nonzero(~np.isfinite(a))[0]
        if bad.size:
            raise InputError(f"{name}[{bad[0] + 1}] = {a[bad[0]]} is not finite")
        out.append(a)
    return out


def embedding(chain: LinkChain, ga_joint: int, constraints: Mapping[int, object], step: StepSpec,
              domain_margin: float = None):
    """The GA embedding of the chain for a step: ``(coords, gam, lin)``, the coordinate change
    (25)/(37), the generalized Acrobot of Theorem 2 and the partial linearization (53), whose F has
    lower limit ``step.qga_0`` and is precomputed on ``[h0, hT]`` widened by ``domain_margin``
    (default ``0.25 |hT - h0|``) on each side."""
    h0, hT = float(step.qga_0), float(step.qga_T)
    cons = bind_constraints(dict(constraints), h0, hT)
    co = GACoordinates(chain, ga_joint, cons, probe=h0)
    gam = GeneralizedAcrobot(co)
    margin = 0.25 * abs(hT - h0) if domain_margin is None else float(domain_margin)
    lin = PartialLinearization(gam, h0, min(h0, hT) - margin, max(h0, hT) + margin)
    return co, gam, lin


class GAController:
    """The GA-embedding walking controller for one step (design object, built once).

    Parameters
    ----------
    chain : LinkChain
        The controller's internal model of the n-link.
    ga_joint : int
        Chain joint number (2..n) of the GA joint (the paper's "q2").
    constraints : mapping int -> constraint
        A virtual constraint for every other actuated joint (:class:`Poly63` without end angles
        is bound to the step's GA-joint angles; any callable ``h -> (phi, phi', phi'')`` or
        object with ``value/d1/d2`` is accepted).  Empty for n = 2.
    step : StepSpec
    poles : sequence of 4 negative reals
        Poles of ``A_hat`` (default all -1).
    theta : float or "bound"
        Gain scale of Theorem 3 (default 20).  ``"bound"`` uses ``1.01`` times the proof's bound
        (certified, but far too stiff for sampled control, docs/paper_notes.md §9b).
    kp, kd : float
        PD gains of the constraint coordinates (default 1600, 80).
    hold_kp, hold_kd : float, optional
        PD gains of the posture hold after the step (default ``kp``, ``kd``).
    nodes, degree : int
        Chebyshev sampling of the reference on ``[0, T]`` (default 192 nodes, degree 128; the run-time
        table's fit error is reported by :meth:`report`).
    check_rel_tol : float
        Design checks: a condition fails if it changes sign or its smallest magnitude on
        ``[0, T]`` is below ``check_rel_tol`` times its largest (default 1e-3).
    domain_margin : float
        Extra width [rad] on each side of ``[h0, hT]`` for the precomputed F (default
        ``0.25 |hT - h0|``).
    profile : XiProfile, optional
        The reference's ``xi2..xi4`` (and ``w_r``) given instead of designed: the periodic walking
        step (:func:`controller_fmu.periodic.periodic_profile`).  Default: the pseudo-passive step
        (55), ``w_r = 0``, with ``xi2(0)`` found by :func:`design_reference`.
    xi3_shape : sequence of float
        Coefficients of ``S(t)`` (ascending powers of t) in ``xi3_r(t) = xi3(0) + (xi3(T) - xi3(0)) t / T
        + t (T - t) S(t)`` of the designed reference (default: none, the pseudo-passive step);
        ``xi2(0)`` is found as for (55) (:func:`design_reference`).
    theorem3 : bool
        Check Theorem 3's conditions (its denominator N stays away from zero) and build its law
        (default).  False for a design used only under another outer law (the sampled-data LQR):
        N is then not checked, ``theta_bound`` and ``M1`` are nan, and Theorem 3's law is refused.

    Raises
    ------
    DesignError
        Infeasible step (no bracket, a violated condition); the message names the cause.
    ValueError
        Invalid parameters (subclasses name the parameter).

    Attributes
    ----------
    n, T, ga_joint : int, float, int
    chain : LinkChain
        The internal model.
    coords : GACoordinates
        The coordinate change (25)/(37) (``coords.to_bar``, ``coords.tau_from_bar``, ...).
    gam : GeneralizedAcrobot
        The GA of Theorem 2.
    lin : PartialLinearization
        The map (53) (``lin.xi``, ``lin.inverse``, ``lin.F``).
    ref : Reference
        The pseudo-passive step (``ref.xi2_0``, ``ref.sol`` dense solution).
    gains : TrackingGains
        ``khat``, ``S``, ``K``, ``theta``.
    theta, theta_bound, M1 : float
        Gain scale in use, the proof's bound and ``max |mutilde1|``.
    kp, kd, hold_kp, hold_kd : float
    design_time : float
        Wall time of the design [s].
    """

    def __init__(self, chain: LinkChain, ga_joint: int, constraints: Mapping[int, object],
                 step: StepSpec, poles=(-1.0, -1.0, -1.0, -1.0),
                 theta: Union[float, str] = 20.0, kp: float = 1600.0, kd: float = 80.0,
                 hold_kp: float = None, hold_kd: float = None, nodes: int = 192,
                 degree: int = 128, check_rel_tol: float = 1e-3, domain_margin: float = None,
                 profile: "XiProfile" = None, theorem3: bool = True, xi3_shape=()):
        t_start = time.perf_counter()
        self._check_arguments(chain, step, poles, theta, kp, kd, hold_kp, hold_kd, nodes, degree)
        self.chain = chain
        self.n = n = chain.n
        self.step = step
        self.T = T = float(step.T)
        self.coords, self.gam, self.lin = co, _, lin = embedding(chain, ga_joint, constraints, step,
                                                                 domain_margin)
        self.ga_joint = co.ga_joint
        if profile is None:
            self.ref = ref = design_reference(lin, step, xi3_shape=xi3_shape)
        else:
            if not isinstance(profile, XiProfile):
                raise TypeError(f"profile must be an XiProfile, got {type(profile).__name__}")
            self.ref = ref = reference_from_profile(lin, step, profile)
        tn = ChebTable.nodes(T, nodes)
        at = self._sample_reference(tn, degree)
        tg = np.linspace(0.0, T, 401)
        self._check_conditions(at, tn, tg, check_rel_tol, theorem3)
        # ---- run-time table: q_ref (n), qd_ref (n), xi1_r, mu3, N
        run_vals = np.column_stack([np.array(at.cols), at.mus[:, 2], at.Nn])
        self._table = ChebTable.fit(T, tn, run_vals, degree)
        # ---- gains
        self.theta_bound = theta_bound(poles, self.M1)
        if isinstance(theta, str):
            theta = max(1.0, 1.01 * self.theta_bound)
        self.gains: TrackingGains = design_gains(poles, theta)
        self.theta = self.gains.theta
        self._K = self.gains.K
        self._S = self.gains.S
        self._scale = self.gains.scale()
        # ---- end of step (frozen outputs) and design figures
        endv = self._table(T)
        self._q_ref_T = endv[:n].copy()
        self._qd_ref_T = endv[n:2 * n].copy()
        self._xi_r_T = np.array([endv[2 * n], ref.xi2(T), ref.xi3(T), ref.xi4_at(T)])
        self._end_mu3, self._end_N = endv[2 * n + 1], endv[2 * n + 2]
        tf = np.linspace(0.05 * T, 0.95 * T, 181)
        Sf = at.state_tab.many(tf)
        self._foot = float(min(chain.link_ends(Sf[i, :n])[1][-1] for i in range(tf.size)))
        fit_err = self._fit_error(tn, degree)
        S = at.state_tab.many(tg)
        dec = [abs(self._decoupling(S[i, :n], S[i, n:2 * n])) for i in range(0, tg.size, 20)]
        self._design = dict(
            N_min_abs=float(min(np.min(np.abs(at.Ng)), np.min(np.abs(at.Nn)))),
            N_sign=float(np.sign(at.Ng[0])),
            detB_min_abs=float(min(np.min(np.abs(at.detBg)), np.min(np.abs(at.detB)))),
            detJ_min_abs=float(min(np.min(np.abs(at.detJg)), np.min(np.abs(at.detJ)))),
            fit_error=float(fit_err), decoupling_min_abs=float(min(dec)))
        self.design_time = time.perf_counter() - t_start

    # ------------------------------------------------------------------ design steps
    def _check_arguments(self, chain, step, poles, theta, kp, kd, hold_kp, hold_kd, nodes, degree) -> None:
        """The arguments checked before the expensive design; the PD gains stored."""
        if not isinstance(chain, LinkChain):
            raise TypeError(f"chain must be a LinkChain, got {type(chain).__name__}")
        if not isinstance(step, StepSpec):
            raise TypeError(f"step must be a StepSpec, got {type(step).__name__}")
        self.kp = _finite_positive("kp", kp)
        self.kd = _finite_positive("kd", kd)
        self.hold_kp = self.kp if hold_kp is None else _finite_positive("hold_kp", hold_kp)
        self.hold_kd = self.kd if hold_kd is None else _finite_positive("hold_kd", hold_kd)
        if not (isinstance(nodes, int) and isinstance(degree, int) and 8 <= degree < nodes):
            raise ValueError(f"need integers 8 <= degree < nodes, got degree={degree!r}, "
                             f"nodes={nodes!r}")
        design_gains(poles, 1.0)        # validate the poles before the expensive design
        if isinstance(theta, str):
            if theta != "bound":
                raise ValueError(f"theta must be a number >= 1 or 'bound', got {theta!r}")
        else:
            design_gains(poles, theta)  # validates theta

    def _sample_reference(self, tn, degree: int) -> SimpleNamespace:
        """The reference sampled at the Chebyshev nodes ``tn``: the states and xi1 (``cols``), mu (``mus``),
        det B, det J; the fitted state and mu tables (``state_tab``, ``self._mu_tab`` and its derivatives) and
        N and mu-tilde at the nodes (``Nn``, ``mut``)."""
        lin, co, ref, T = self.lin, self.coords, self.ref, self.T
        Y = ref.sol(tn)                                  # (3, nodes): qbar1, qbar2, xi1
        cols, mus, detB, detJ = [], [], [], []
        for k, t in enumerate(tn):
            y = Y[:, k]
            d = _rhs(t, y, lin, ref.profile)
            q, qd = co.embed(y[0], y[1], d[0], d[1])
            cols.append(np.concatenate([q, qd, [y[2]]]))
            mus.append(mu_along(lin, y[0], y[1], ref.xi2(t)))
            detB.append(np.linalg.det(co.B_A(q, qd)[0]))
            detJ.append(np.linalg.det(lin.jacobian(y[0], y[1])))
        mus = np.array(mus)
        state_tab = ChebTable.fit(T, tn, np.array(cols), degree)
        mu_tab = ChebTable.fit(T, tn, mus, degree)
        d1 = mu_tab.derivative(1)
        d2 = mu_tab.derivative(2)
        M0, M1_, M2_ = mu_tab.many(tn), d1.many(tn), d2.many(tn)
        Nn = M0[:, 0] * M0[:, 2] - M1_[:, 2] + M0[:, 1]
        mut = M0[:, 0] - (M1_[:, 0] * M0[:, 2] + M0[:, 0] * M1_[:, 2] - M2_[:, 2] + M1_[:, 1]) / Nn
        self._mu_tab, self._mu_d1, self._mu_d2 = mu_tab, d1, d2
        return SimpleNamespace(cols=cols, mus=mus, detB=detB, detJ=detJ, state_tab=state_tab, Nn=Nn, mut=mut)

    def _check_conditions(self, at: SimpleNamespace, tn, tg, check_rel_tol: float, theorem3: bool) -> None:
        """The conditions of docs/paper_notes.md §8-9 on a fine grid ``tg`` (fits) and at the nodes (direct):
        det B of (35), det J and, for Theorem 3's law, its denominator N; ``self.M1`` (the bound of mu-tilde).
        Without Theorem 3 the error transform is not used: mu3 = 0 and N = 1 in ``at``."""
        n, co, lin = self.n, self.coords, self.lin
        mu_tab, d1, d2 = self._mu_tab, self._mu_d1, self._mu_d2
        G0, G1_, G2_ = mu_tab.many(tg), d1.many(tg), d2.many(tg)
        Ng = G0[:, 0] * G0[:, 2] - G1_[:, 2] + G0[:, 1]
        mutg = G0[:, 0] - (G1_[:, 0] * G0[:, 2] + G0[:, 0] * G1_[:, 2] - G2_[:, 2] + G1_[:, 1]) / Ng
        S = at.state_tab.many(tg)
        g = co.g
        at.detBg = np.array([np.linalg.det(co.B_A(S[i, :n], S[i, n:2 * n])[0]) for i in range(tg.size)])
        at.detJg = np.array([np.linalg.det(lin.jacobian(S[i, 0], S[i, g])) for i in range(tg.size)])
        order = np.argsort(np.concatenate([tg, tn]), kind="stable")
        t_all = np.concatenate([tg, tn])[order]
        self._check("det B(q_ref) of (35)", t_all, np.concatenate([at.detBg, at.detB])[order],
                    check_rel_tol)
        self._check("det J = det d(xi1, xi3)/d(qbar1, qbar2)", t_all,
                    np.concatenate([at.detJg, at.detJ])[order], check_rel_tol)
        self.theorem3 = bool(theorem3)
        if self.theorem3:
            self._check("Theorem 3 denominator N = mu1 mu3 - mu3' + mu2", t_all,
                        np.concatenate([Ng, at.Nn])[order], check_rel_tol)
            self.M1 = float(max(np.max(np.abs(mutg)), np.max(np.abs(at.mut))))
        else:
            # the law is not Theorem 3's: its error transform (e1 - mu3 e2) / N is not used (N may
            # vanish); e is its own coordinate (mu3 = 0, N = 1) for V
            self.M1 = math.nan
            at.mus = at.mus.copy()
            at.mus[:, 2] = 0.0
            at.Nn = np.ones_like(at.Nn)
            Ng = np.ones_like(Ng)
        at.Ng = Ng

    def _fit_error(self, tn, degree: int) -> float:
        """The run-time table's (and the mu fit's) largest error against direct evaluation between the nodes;
        :class:`DesignError` above 1e-7."""
        n, g, ref, lin = self.n, self.coords.g, self.ref, self.lin
        tm = 0.5 * (tn[1:] + tn[:-1])
        fit_err = 0.0
        for t in tm[::4]:
            y = ref.sol(t)
            v = self._table(t)
            fit_err = max(fit_err, abs(v[0] - y[0]), abs(v[g] - y[1]), abs(v[2 * n] - y[2]))
            if self.theorem3:
                fit_err = max(fit_err, float(np.max(np.abs(self._mu_tab(t) - mu_along(lin, y[0], y[1],
                                                                                       ref.xi2(t))))))
        if not fit_err <= 1e-7:
            raise DesignError(f"design check failed: the Chebyshev fit of the reference on [0, T] "
                              f"is off by {fit_err:.3g} (limit 1e-7) between its nodes; the "
                              f"reference is not smooth enough for degree {degree}: increase "
                              f"nodes/degree or change the step")
        return fit_err

    # ------------------------------------------------------------------ design helpers
    @staticmethod
    def _check(name, t, values, rel_tol):
        values = np.asarray(values)
        if not np.all(np.isfinite(values)):
            i = int(np.argmax(~np.isfinite(values)))
            raise DesignError(f"design check failed: {name} is not finite ({values[i]}) at "
                              f"t = {t[i]:.4g} s")
        s = np.sign(values)
        bad = np.nonzero(s != s[0])[0]
        if bad.size:
            i = int(bad[0])
            raise DesignError(f"design check failed: {name} changes sign on [0, T]: {values[0]:.4g} "
                              f"at t = 0, {values[i]:.4g} at t = {t[i]:.4g} s (it must stay away "
                              f"from zero); change the step or the constraints")
        mx = np.max(np.abs(values))
        i = int(np.argmin(np.abs(values)))
        if abs(values[i]) < rel_tol * mx:
            raise DesignError(f"design check failed: {name} comes close to zero: {values[i]:.4g} at "
                              f"t = {t[i]:.4g} s (below {rel_tol:g} x its largest magnitude "
                              f"{mx:.4g}); change the step or the constraints")

    def _decoupling(self, q, qd):
        """``d xi4' / d taubar2`` at the state (must not vanish)."""
        co, fast = self.coords, self.lin.fast
        Dred, bred, D, b = co.spong(q, qd)
        B, _ = co.B_A(q, qd, Dred, bred)
        e0 = np.zeros(self.n - 1)
        e0[0] = 1.0
        x1 = np.linalg.solve(B, e0)
        qa = np.empty(self.n - 1)
        qa[co.aperm] = x1
        qdd1 = -(D[0, 1:] @ qa) / D[0, 0]
        _, grad = fast.gravity1(q[0], q[co.g])
        return -grad[0] * qdd1 - grad[1] * qa[co.g - 1]

    # ------------------------------------------------------------------ public API
    def report(self) -> DesignReport:
        """Design figures: xi2(0), theta and the proof's bound, M1, min |N|, min |det B|,
        min |det J|, swing-foot clearance of the reference on (0.05T, 0.95T), ..."""
        d = self._design
        return DesignReport(
            n=self.n, ga_joint=self.ga_joint, T=self.T, xi2_0=self.ref.xi2_0,
            xi3_0=self.ref.xi3_0, xi4=self.ref.xi4, theta=self.theta,
            theta_bound=self.theta_bound, M1=self.M1, khat=self.gains.khat.tolist(),
            K=self.gains.K.tolist(), N_min_abs=d["N_min_abs"], N_sign=d["N_sign"],
            detB_min_abs=d["detB_min_abs"], detJ_min_abs=d["detJ_min_abs"],
            foot_clearance=self._foot, reference_end_error=self.ref.end_error,
            fit_error=d["fit_error"], decoupling_min_abs=d["decoupling_min_abs"],
            reference_evaluations=self.ref.evaluations, design_time=self.design_time)

    def reference(self, t: float):
        """``(q_ref (n,), qd_ref (n,))`` at ``t`` (frozen at ``T`` for ``t > T``)."""
        t = self._time(t)
        if t > self.T:
            return self._q_ref_T.copy(), self._qd_ref_T.copy()
        v = self._table(t)
        return v[:self.n].copy(), v[self.n:2 * self.n].copy()

    def xi_reference(self, t: float) -> np.ndarray:
        """``xi_r(t)`` (4,) from the run-time table (frozen at ``T`` for ``t > T``)."""
        t = self._time(t)
        if t > self.T:
            return self._xi_r_T.copy()
        x2, x3, x4, _ = self.ref.profile.values(t)
        return np.array([self._table(t)[2 * self.n], x2, x3, x4])

    def mu(self, t: float):
        """``(mu1, mu2, mu3, mu1', mu2', mu3', mu3'', N, mutilde1)`` at ``t`` in [0, T] (from the fits)."""
        a, b, c = self._mu_tab(t), self._mu_d1(t), self._mu_d2(t)
        N = a[0] * a[2] - b[2] + a[1]
        mut = a[0] - (b[0] * a[2] + a[0] * b[2] - c[2] + b[1]) / N
        return a[0], a[1], a[2], b[0], b[1], b[2], c[2], N, mut

    def xi(self, q, qd) -> np.ndarray:
        """``xi`` (4,) of (53) at the n-link state (on its manifold projection)."""
        q, qd = self._state(q, qd)
        return self.lin.xi(q[0], q[self.coords.g], qd[0], qd[self.coords.g])

    def _time(self, t):
        return check_time(t)

    def _state(self, q, qd):
        return check_state(q, qd, self.n)

    def evaluate(self, t: float, q, qd) -> ControllerOutput:
        """The control law at time ``t`` for the measured state (validated).

        Parameters
        ----------
        t : float
            Time since the start of the step [s] (>= 0).
        q, qd : array_like (n,)
            Measured joint angles [rad] and velocities [rad/s] (chain order).

        Raises
        ------
        InputError
            Wrong shape or non-finite input; the message names it (``q[3] = nan ...``).
        """
        t = self._time(t)
        q, qd = self._state(q, qd)
        return self._evaluate(t, q, qd)

    def _setup_fast(self):
        """Per-step constants of :meth:`_evaluate` (plain Python: no numpy per step)."""
        co = self.coords
        self._f_tmap = TorqueMap(self.chain, co, self.kp, self.kd)
        self._f_g = int(co.g)
        self._f_r = [int(j) for j in co.r]
        self._f_aperm = [int(j) for j in co.aperm]
        self._f_K = [float(v) for v in self._K]
        self._f_S = np.asarray(self._S, dtype=float).tolist()
        self._f_scale = [float(v) for v in self._scale]
        self._f_qrefT = self._q_ref_T.tolist()

    def _evaluate(self, t, q, qd, w=None, gains=None, blend=None, cone=None) -> ControllerOutput:
        """Fast path of :meth:`evaluate` (no validation), on plain floats.

        The outer law: ``w`` given (the virtual input of (54) to realize), or ``gains``, the linear
        law of :class:`controller_fmu.sampled.SampledLQR` as a table ``(K rows, kff, 1/h, N - 1)``:
        ``w = -K[k] . (e, rho, rhod) - kff[k]`` with ``rho_j = q_j - phi_j(q_ga)``,
        ``rhod_j = qd_j - phi_j' qd_ga`` and ``k`` the nearest grid index of ``t`` (inlined: no call per
        step), or neither (default): Theorem 3's ``w = K . (et1, e2, e3, e4)``.  Ignored in the posture
        hold (``t > T``).  A fifth entry ``(mu, f_min)`` of the table bounds the LQR's ``w``: the model's
        ground force on the stance foot at the measured state, affine in ``w``
        (:meth:`_ground_force_affine`), is kept in the cone ``F_y >= f_min``, ``|F_x| <= mu F_y``
        (:func:`cone_limit`); the output ``w`` is the one applied.

        The same law as :meth:`_evaluate_numpy` (the original vectorized formulation, kept as
        the reference); equal to it to rounding (``tests/test_fast_paths.py``: <= 1e-12
        relative).  The GA row of ``B`` is full and the constraint rows are ``(-phi'_j, e_j)``,
        so ``B X = A`` is solved in closed form (arrow matrix) instead of by LU.
        """
        try:
            tmap = self._f_tmap
        except AttributeError:
            self._setup_fast()
            tmap = self._f_tmap
        n = self.n
        g = self._f_g
        ref = self.ref
        q = q.tolist() if hasattr(q, "tolist") else list(q)
        qd = qd.tolist() if hasattr(qd, "tolist") else list(qd)
        hold = t > self.T
        if hold:
            q_ref, qd_ref = self._q_ref_T, self._qd_ref_T
            xr = self._xi_r_T.tolist()
            mu3, Nv = self._end_mu3, self._end_N
        else:
            v = self._table(t)
            q_ref, qd_ref = v[:n], v[n:2 * n]
            vl = v[2 * n:].tolist()
            x2, x3, x4, wr = ref.profile.values(t)
            xr = [vl[0], x2, x3, x4]
            mu3, Nv = vl[1], vl[2]
        h, hd = q[g], qd[g]
        q1, q1d = q[0], qd[0]
        p, dp, ddp, d11m, d12m, G1, (g0, g1), (H00, H01, H11) = self.lin.fast.all_terms_list(q1, h)
        xi = [q1 + self.lin.F(h), d11m * q1d + d12m * hd, -G1, -(g0 * q1d + g1 * hd)]
        e = [xi[0] - xr[0], xi[1] - xr[1], xi[2] - xr[2], xi[3] - xr[3]]
        et = [(e[0] - mu3 * e[1]) / Nv, e[1], e[2], e[3]]
        sc = self._f_scale
        eh = [sc[0] * et[0], sc[1] * et[1], sc[2] * et[2], sc[3] * et[3]]
        S = self._f_S
        V = 0.0
        for i in range(4):
            Si = S[i]
            V += eh[i] * (Si[0] * eh[0] + Si[1] * eh[1] + Si[2] * eh[2] + Si[3] * eh[3])

        red = tmap.reduced(q, qd)
        if hold:
            tau = tmap.hold(q, qd, self._f_qrefT, self.hold_kp, self.hold_kd)
            return ControllerOutput(np.array(tau), np.array(e), np.array(xi), V, q_ref.copy(),
                                    qd_ref.copy(), 0.0, "hold")
        if w is None and gains is not None:
            rows, kff, inv_h, last = gains[:4]
            cone = gains[4] if len(gains) > 4 else cone
            k = int(t * inv_h + 0.5)
            if k > last:
                k = last
            Kk = rows[k]
            w = -(kff[k] + Kk[0] * e[0] + Kk[1] * e[1] + Kk[2] * e[2] + Kk[3] * e[3])
            m2 = n - 2
            for k2, j in enumerate(self._f_r):
                w -= Kk[4 + k2] * (q[j] - p[k2]) + Kk[4 + m2 + k2] * (qd[j] - dp[k2] * hd)
        if w is None:
            if not self.theorem3:
                raise DesignError("this design skipped Theorem 3's checks (theorem3=False): its law "
                                  "is refused; use the sampled-data LQR")
            K = self._f_K
            w = wr + (K[0] * et[0] + K[1] * et[1] + K[2] * et[2] + K[3] * et[3])
        tau, w = tmap(q, qd, p, dp, ddp, (g0, g1), (H00, H01, H11), w, blend=blend, cone=cone, reduced=red)
        return ControllerOutput(np.array(tau), np.array(e), np.array(xi), V, q_ref.copy(),
                                qd_ref.copy(), w, "step")

    def _ground_force_affine(self, q, qd, qdd1_0, qa0, qdd1_1, qa1):
        """The model's ground force as ``f0 + taubar2 f1`` (:meth:`TorqueMap.ground_force_affine`)."""
        try:
            tmap = self._f_tmap
        except AttributeError:
            self._setup_fast()
            tmap = self._f_tmap
        return tmap.ground_force_affine(q, qd, qdd1_0, qa0, qdd1_1, qa1)

    def _evaluate_numpy(self, t, q, qd) -> ControllerOutput:
        """The vectorized formulation of the law (reference for :meth:`_evaluate`)."""
        n = self.n
        co = self.coords
        fast = self.lin.fast
        g = co.g
        ref = self.ref
        hold = t > self.T
        if hold:
            q_ref, qd_ref = self._q_ref_T, self._qd_ref_T
            xi_r = self._xi_r_T
            mu3, Nv = self._end_mu3, self._end_N
        else:
            v = self._table(t)
            q_ref, qd_ref = v[:n], v[n:2 * n]
            x2, x3, x4, wr = ref.profile.values(t)
            xi_r = np.array([v[2 * n], x2, x3, x4])
            mu3, Nv = v[2 * n + 1], v[2 * n + 2]
        h, hd = q[g], qd[g]
        q1, q1d = q[0], qd[0]
        p, dp, ddp, d11m, d12m, G1, grad, H = fast.all_terms(q1, h)
        xi = np.array([q1 + self.lin.F(h), d11m * q1d + d12m * hd, -G1,
                       -(grad[0] * q1d + grad[1] * hd)])
        e = xi - xi_r
        et = np.array([(e[0] - mu3 * e[1]) / Nv, e[1], e[2], e[3]])
        eh = self._scale * et
        V = float(eh @ self._S @ eh)

        # Spong's reduced model at the measured state
        D = self.chain._mass_matrix(q)
        b = self.chain._bias(q, qd)
        d11 = D[0, 0]
        D12 = D[0, 1:]
        Dred = D[1:, 1:] - np.outer(D12, D12) / d11
        bred = b[1:] - D12 * (b[0] / d11)
        if hold:
            qdd = -self.hold_kp * (q[1:] - q_ref[1:]) - self.hold_kd * qd[1:]
            return ControllerOutput(Dred @ qdd + bred, e, xi, V, q_ref.copy(), qd_ref.copy(),
                                    0.0, "hold")
        w = wr + float(self._K @ et)
        m = n - 1
        B = np.zeros((m, m))
        B[0] = Dred[g - 1, co.aperm]
        A = np.zeros((m, 2))
        A[0, 0] = -bred[g - 1]
        A[0, 1] = 1.0
        if m > 1:
            k = np.arange(1, m)
            B[k, 0] = -dp
            B[k, k] = 1.0
            qbr = q[co.r] - p
            qbdr = qd[co.r] - dp * hd
            A[1:, 0] = ddp * hd * hd - self.kp * qbr - self.kd * qbdr
        X = np.linalg.solve(B, A)            # columns: qdd_bar for taubar2 = 0, and per unit taubar2
        qa = np.empty((m, 2))
        qa[co.aperm] = X
        qdd1 = -(D12 @ qa + np.array([b[0], 0.0])) / d11
        c = -grad[0] * qdd1 - grad[1] * qa[g - 1]
        c0 = c[0] - (H[0, 0] * q1d * q1d + 2.0 * H[0, 1] * q1d * hd + H[1, 1] * hd * hd)
        tb2 = (w - c0) / c[1]
        qdd = qa[:, 0] + tb2 * qa[:, 1]
        tau = Dred @ qdd + bred
        return ControllerOutput(tau, e, xi, V, q_ref.copy(), qd_ref.copy(), w, "step")
