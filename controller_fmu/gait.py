"""Designed gaits of the GA embedding: the configuration as a curve, its hybrid zero dynamics, and what
a body needs from it (torques, ground force, clearance, knees).

The gait
--------
A gait (:class:`Gait`) is one step of an ``n = 2k``-link walker as a curve of the phase ``s`` in
``[0, 1]``, in the GA embedding's terms:

* the GA joint (the hip, chain joint ``k + 1``) and the pivot ``q1`` are Bezier polynomials of ``s``,
  ``q_ga = Q(s)``, ``q1 = R(s)`` (:mod:`controller_fmu.bezier`);
* every other actuated joint follows its virtual constraint ``q_j = phi_j(q_ga)``, a Bezier polynomial in
  the normalized GA angle ``u = (q_ga - h0) / (hT - h0)``, ``h0 = Q(0)``, ``hT = Q(1)``.

The curve ``(q1, q_ga)(s)`` is the GA's path: in the coordinates of the partial linearization (53) it is
``xi3 = P(xi1)`` (:mod:`controller_fmu.gait_law` tracks it).  The GA joint need not move monotonically
(it may overshoot ``hT`` or dip below ``h0``; the constraints are polynomials, evaluated a little outside
``[0, 1]``); what must be monotone is the phase ``xi1`` (the angular momentum keeps its sign).

Hybrid zero dynamics
--------------------
On the curve ``q(s)`` with ``qd = q'(s) sd`` the angular momentum about the stance foot is
``H = m(s) sd``, ``m = D[0, :] q'(s)`` (on the constraint manifold ``H`` is the GA's ``xi2``), and
``dH/dt = -G_1(q)`` whatever the torques (the pivot is unactuated).  So ``zeta = H^2 / 2`` obeys

    d zeta / ds = -G_1(q(s)) m(s),        zeta(s) = zeta+ + Delta V(s),

the same change ``Delta V(1)`` over a step at every speed (``d(xi2^2/2)/d xi1 = xi3 dbar11`` of the path,
in the GA's coordinates).  The heel strike at ``q(1)`` is linear in the rates (:meth:`plant_fmu.walking.
Biped.impact_map`): ``H+ = delta H-``.  The step-to-step map of ``zeta+`` is affine with slope
``delta^2``; its fixed point is

    zeta-* = Delta V(1) / (1 - delta^2),     zeta+* = delta^2 zeta-*

(Westervelt, Grizzle and Chevallereau, *Feedback Control of Dynamic Bipedal Robot Locomotion*, ch. 6:
the hybrid zero dynamics; here in the GA's coordinates).  The gait is **hybrid invariant** when the
impact maps the end of the curve onto its start: the posture by symmetry (the end posture relabeled is
the start posture) and the rates by the start tangent: ``Delta q'(1)`` parallel to ``q'(0)``.  Then a
walker on the gait stays on it through the heel strike (no post-impact error, no transient).

Everything else follows on the curve: the time ``dt = ds / sd``, the accelerations ``qdd = q' sdd +
q'' sd^2`` (``sdd`` from the unactuated equation), the torques of the inverse dynamics, the ground
force ``M a_com + M g``, the swing foot's height, the knees' offset from their leg's hip-foot line, the
joint work.  :func:`gait_profile` evaluates them on a Chebyshev grid of ``s`` (spectral integration:
the profile of a smooth gait converges exponentially in the grid size; 61 points agree with 401 to
1e-9 in the period).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from types import SimpleNamespace
from typing import Dict, Mapping, Optional

import numpy as np
from numpy.polynomial import chebyshev as _C

from plant_fmu.walking import Biped, relabel

from .bezier import BezierConstraint, bernstein, bernstein_grid, elevate

__all__ = ["GAIT_DEGREE", "Gait", "GaitError", "GaitProfile", "gait_profile", "chebyshev_grid",
           "chebyshev_coefficients",
           "hybrid_invariance_error", "symmetric_posture", "ground_pivot_angle"]

#: degree of the Bezier polynomials of a gait in the controller FMU's parameters (8 coefficients each)
GAIT_DEGREE = 7


class GaitError(ValueError):
    """A gait is malformed (coefficients, joints, symmetry); the message names the part."""


def _coefs(name, a):
    try:
        arr = np.asarray(a, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise GaitError(f"{name} must be a sequence of numbers, got {a!r}") from None
    if arr.size < 2:
        raise GaitError(f"{name} needs at least 2 Bezier coefficients, got {arr.size}")
    bad = np.nonzero(~np.isfinite(arr))[0]
    if bad.size:
        raise GaitError(f"{name}[{bad[0] + 1}] = {arr[bad[0]]} is not finite")
    return arr


@dataclass(frozen=True)
class Gait:
    """One step of a walking gait (see the module docstring).

    Parameters
    ----------
    q1 : sequence of float
        Bezier coefficients [rad] of the pivot angle ``q1(s)``.
    qga : sequence of float
        Bezier coefficients [rad] of the GA joint's angle ``q_ga(s)`` (first: ``h0``, last: ``hT``).
    phi : mapping joint -> sequence of float
        For every actuated joint but the GA joint (chain numbers, 1-based), the Bezier coefficients [rad]
        of ``phi_j(u)``, ``u = (q_ga - h0) / (hT - h0)``.
    ga_joint : int
        Chain joint number of the GA joint (2..n).
    """

    q1: tuple
    qga: tuple
    phi: Mapping[int, tuple]
    ga_joint: int

    def __post_init__(self):
        q1 = _coefs("q1", self.q1)
        qga = _coefs("qga", self.qga)
        if not isinstance(self.ga_joint, (int, np.integer)) or isinstance(self.ga_joint, bool):
            raise GaitError(f"ga_joint must be an integer, got {self.ga_joint!r}")
        phi = {}
        for j, a in dict(self.phi).items():
            phi[int(j)] = tuple(_coefs(f"phi[{j}]", a).tolist())
        n = len(phi) + 2
        expected = [j for j in range(2, n + 1) if j != self.ga_joint]
        if sorted(phi) != expected:
            raise GaitError(f"phi must give a constraint for exactly the joints {expected} (every actuated "
                            f"joint but the GA joint {self.ga_joint} of an {n}-link), got {sorted(phi)}")
        if qga[0] == qga[-1]:
            raise GaitError(f"qga: the GA joint must move, but its first and last coefficients are both "
                            f"{float(qga[0])!r} rad")
        object.__setattr__(self, "q1", tuple(q1.tolist()))
        object.__setattr__(self, "qga", tuple(qga.tolist()))
        object.__setattr__(self, "phi", dict(sorted(phi.items())))
        object.__setattr__(self, "ga_joint", int(self.ga_joint))

    # ------------------------------------------------------------------ structure
    @property
    def n(self) -> int:
        return len(self.phi) + 2

    @property
    def h0(self) -> float:
        return self.qga[0]

    @property
    def hT(self) -> float:
        return self.qga[-1]

    def constraints(self) -> Dict[int, BezierConstraint]:
        """The virtual constraints ``{joint: BezierConstraint}`` of the GA embedding."""
        return {j: BezierConstraint(a, self.h0, self.hT) for j, a in self.phi.items()}

    def curve(self, s, grid: int = None, tangent: bool = False):
        """``(q, q', q'', u)`` at the phases ``s`` (array): the configuration (len(s), n) and its first and
        second derivatives with respect to ``s``, and the normalized GA angle ``u(s)``.  ``grid = K``: ``s``
        is the K-point Chebyshev-Lobatto grid of :func:`chebyshev_grid` (its basis is cached).  With
        ``tangent=True`` a fifth array (len(s), n): ``dq/dq_ga`` on the constraint manifold at fixed ``q1``
        (0 for ``q1``, 1 for the GA joint, ``phi_j'`` for the constraint joints)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        n, g = self.n, self.ga_joint - 1
        basis = (lambda M: bernstein_grid(M, grid)) if grid else (lambda M: bernstein(M, s))
        B0, B1, B2 = basis(len(self.q1) - 1)
        q = np.zeros((s.size, n))
        d1 = np.zeros_like(q)
        d2 = np.zeros_like(q)
        a = np.array(self.q1)
        q[:, 0], d1[:, 0], d2[:, 0] = B0 @ a, B1 @ a, B2 @ a
        if len(self.qga) != len(self.q1):
            B0, B1, B2 = basis(len(self.qga) - 1)
        a = np.array(self.qga)
        q[:, g], d1[:, g], d2[:, g] = B0 @ a, B1 @ a, B2 @ a
        dh = self.hT - self.h0
        u, u1, u2 = (q[:, g] - self.h0) / dh, d1[:, g] / dh, d2[:, g] / dh
        tg = np.zeros_like(q)
        tg[:, g] = 1.0
        for j, a in self.phi.items():
            C0, C1, C2 = bernstein(len(a) - 1, u)
            a = np.array(a)
            p, dp, ddp = C0 @ a, C1 @ a, C2 @ a
            q[:, j - 1] = p
            d1[:, j - 1] = dp * u1
            d2[:, j - 1] = ddp * u1 * u1 + dp * u2
            tg[:, j - 1] = dp / dh
        if tangent:
            return q, d1, d2, u, tg
        return q, d1, d2, u

    def posture(self, s: float) -> np.ndarray:
        """The configuration (n,) at the phase ``s``."""
        return self.curve([s])[0][0]

    def elevated(self, degree: int = GAIT_DEGREE) -> "Gait":
        """The same gait with every polynomial at ``degree`` (exact)."""
        return Gait(tuple(elevate(self.q1, degree)), tuple(elevate(self.qga, degree)),
                    {j: tuple(elevate(a, degree)) for j, a in self.phi.items()}, self.ga_joint)

    # ------------------------------------------------------------------ serialization
    def to_dict(self) -> dict:
        return {"ga_joint": self.ga_joint, "q1": list(self.q1), "qga": list(self.qga),
                "phi": {str(j): list(a) for j, a in self.phi.items()}}

    @classmethod
    def from_dict(cls, d: Mapping) -> "Gait":
        try:
            return cls(d["q1"], d["qga"], {int(j): a for j, a in d["phi"].items()}, int(d["ga_joint"]))
        except KeyError as exc:
            raise GaitError(f"a gait needs the keys ga_joint, q1, qga, phi; {exc} is missing") from None

    def to_parameters(self, member: int = None) -> dict:
        """The controller FMU's parameters of this gait (``gait_q1[k]``, ``gait_qga[k]``, ``gait_phi[j,k]``,
        k = 1..8, elevated to :data:`GAIT_DEGREE`); ``member = m``: as the gait set's member ``m``
        (``gait_set_q1[m,k]``, ``gait_set_qga[m,k]``, ``gait_set_phi[m,j,k]``)."""
        g = self.elevated(GAIT_DEGREE)
        pre, mi = ("gait_", "") if member is None else ("gait_set_", f"{int(member)},")
        p = {}
        for k, v in enumerate(g.q1, 1):
            p[f"{pre}q1[{mi}{k}]"] = float(v)
        for k, v in enumerate(g.qga, 1):
            p[f"{pre}qga[{mi}{k}]"] = float(v)
        for j, a in g.phi.items():
            for k, v in enumerate(a, 1):
                p[f"{pre}phi[{mi}{j},{k}]"] = float(v)
        return p

    @classmethod
    def from_parameters(cls, p: Mapping, n: int, ga_joint: int, member: int = None) -> "Gait":
        """The gait of the controller FMU's parameters (see :meth:`to_parameters`)."""
        K = GAIT_DEGREE + 1
        pre, mi = ("gait_", "") if member is None else ("gait_set_", f"{int(member)},")
        q1 = [p[f"{pre}q1[{mi}{k}]"] for k in range(1, K + 1)]
        qga = [p[f"{pre}qga[{mi}{k}]"] for k in range(1, K + 1)]
        phi = {j: [p[f"{pre}phi[{mi}{j},{k}]"] for k in range(1, K + 1)]
               for j in range(2, n + 1) if j != ga_joint}
        return cls(q1, qga, phi, ga_joint)


# ---------------------------------------------------------------------------------- postures

def ground_pivot_angle(biped: Biped, q_rest) -> float:
    """The pivot angle ``q1`` that puts the swing foot on the ground behind the stance foot for the
    relative angles ``q_rest`` (joints 2..n): both feet on the ground (the posture of a heel strike)."""
    q = np.concatenate([[0.0], np.asarray(q_rest, dtype=float)])
    th = np.cumsum(q)
    l = biped.chain.l
    px, py = -(l * np.sin(th)).sum(), (l * np.cos(th)).sum()
    target = math.atan2(-biped.tangent[1], -biped.tangent[0])
    q1 = target - math.atan2(py, px)
    return (q1 + math.pi) % (2.0 * math.pi) - math.pi


def symmetric_posture(biped: Biped, hip_half: float, joints: Mapping[int, float]):
    """``(q_start, q_end)``: the start posture with the hip at ``pi - hip_half``, the other actuated joints
    at ``joints`` (chain number -> angle [rad]) and both feet on the ground, and the end posture whose
    relabeling is the start (:func:`plant_fmu.walking.relabel` is an involution)."""
    n, k = biped.n, biped.k
    q0 = np.zeros(n)
    q0[k] = math.pi - float(hip_half)
    for j, v in joints.items():
        q0[j - 1] = float(v)
    q0[0] = ground_pivot_angle(biped, q0[1:])
    qT, _ = relabel(q0, np.zeros(n), k)
    return q0, qT


# ---------------------------------------------------------------------------------- the grid

@lru_cache(maxsize=16)
def chebyshev_grid(K: int):
    """``(s, Q, D)``: the K Chebyshev-Lobatto points of ``[0, 1]`` (from 0 to 1), the matrix of the
    cumulative integral from 0 (``Q @ f`` = ``int_0^s f``) and of the derivative (``D @ f`` = ``f'``) of the
    interpolating polynomial (read-only arrays)."""
    x = -np.cos(np.pi * np.arange(K) / (K - 1))
    C = chebyshev_coefficients(K)                   # values at x -> Chebyshev coefficients
    eye = np.eye(K)
    Q = 0.5 * (_C.chebvander(x, K) @ _C.chebint(eye, lbnd=-1.0)) @ C
    D = 2.0 * (_C.chebvander(x, K - 2) @ _C.chebder(eye)) @ C
    s = 0.5 * (x + 1.0)
    s[0], s[-1] = 0.0, 1.0
    for a in (s, Q, D):
        a.setflags(write=False)
    return s, Q, D


@lru_cache(maxsize=16)
def chebyshev_coefficients(K: int) -> np.ndarray:
    """The (K, K) matrix that takes values at the K Chebyshev-Lobatto points of [-1, 1] (increasing) to the
    coefficients of their interpolating Chebyshev series (the discrete cosine transform of type I)."""
    j = np.arange(K)
    theta = np.pi * j / (K - 1)
    # T_k(x_j) with x_j = -cos(theta_j) = cos(pi - theta_j)
    T = np.cos(np.outer(j, np.pi - theta))          # T[k, j]
    w = np.ones(K)
    w[0] = w[-1] = 0.5
    C = (2.0 / (K - 1)) * T * w[None, :]
    C[0] *= 0.5
    C[-1] *= 0.5
    C.setflags(write=False)
    return C


# ---------------------------------------------------------------------------------- the profile

@dataclass
class GaitProfile:
    """A gait at one post-impact angular momentum (the fixed point unless another was asked for).

    Arrays are over the grid ``s`` (K,); angles in rad, rates in rad/s, torques in N m, forces in N,
    lengths in m, times in s; momenta in kg m^2/s and ``zeta = H^2 / 2`` in kg^2 m^4 / s^2.

    Attributes
    ----------
    status : int
        0: the profile exists; 1: no fixed point (``message`` says why; the arrays are those at
        ``zeta_plus`` clipped to keep them finite).
    delta : float
        Fraction of the angular momentum about the new stance foot that the heel strike keeps.
    gain : float
        ``Delta V(1)``: what a step adds to ``zeta``.
    zeta_plus, zeta_minus : float
        ``zeta`` just after and just before the heel strike.
    eigenvalue : float
        ``delta^2``, the slope of the step-to-step map of ``zeta+`` (the zero dynamics' eigenvalue).
    margin : float
        ``min zeta / zeta_plus`` over the step (the slowest point; ``>= 0.25`` means ``min |H| >= 0.5 |H+|``).
    periodicity : float
        ``(delta^2 (zeta_plus + gain) - zeta_plus) / zeta_plus``: 0 at the fixed point.
    period, step_length, step_dx, speed : float
        Step duration, the distance between the feet at the strike, its horizontal part, ``step_dx / period``.
    work, cost_of_transport : float
        ``sum_j int |tau_j qd_j| dt`` [J] over a step and ``work / (M g step_length)``.
    impulse : ndarray (2,)
        The ground's impulse on the striking foot [N s] (world frame).
    """

    status: int
    message: str
    s: np.ndarray
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    grf: np.ndarray
    grf_normal: np.ndarray
    grf_tangential: np.ndarray
    foot_height: np.ndarray
    foot_velocity: np.ndarray
    knee_offset: np.ndarray
    joint_heights: np.ndarray
    zeta: np.ndarray
    momentum: np.ndarray
    m: np.ndarray
    sdot: np.ndarray
    delta: float
    gain: float
    zeta_plus: float
    zeta_minus: float
    eigenvalue: float
    margin: float
    periodicity: float
    period: float
    step_length: float
    step_dx: float
    speed: float
    work: float
    cost_of_transport: float
    impulse: np.ndarray
    impulse_normal: float
    impulse_tangential: float
    post_impact_direction: np.ndarray
    extras: dict = field(default_factory=dict)

    @property
    def exists(self) -> bool:
        return self.status == 0


def gait_profile(gait: Gait, biped: Biped, zeta_plus: Optional[float] = None, samples: int = 61,
                 impact=None) -> GaitProfile:
    """The gait's hybrid zero dynamics and everything a body needs along it (see the module docstring).

    Parameters
    ----------
    gait : Gait
    biped : plant_fmu.walking.Biped
        The walker (its chain, hip mass lumped, and its ground slope).
    zeta_plus : float, optional
        The post-impact ``zeta = H+^2 / 2`` to evaluate at (default: the fixed point's; a designer passes its
        own variable and constrains the periodicity).
    samples : int
        Chebyshev-Lobatto points of ``s`` (default 61).
    impact : tuple, optional
        ``biped.impact_map(q(1))`` when the caller has it already.
    """
    n = gait.n
    if biped.n != n:
        raise GaitError(f"the gait has {n} links, the walker {biped.n}")
    ch = biped.chain
    s, Q, _ = chebyshev_grid(int(samples))
    K = s.size
    q, sig, sig2, u, tg = gait.curve(s, grid=K, tangent=True)
    mf = _manifold_terms(ch, q, sig, tg, gait.ga_joint)
    Mth, m, G1 = mf.Mth, mf.m, mf.G1
    dV = -(Q @ (G1 * m))                           # zeta(s) - zeta+
    # the heel strike at the end of the curve
    Delta, Lam, _ = biped.impact_map(q[-1]) if impact is None else impact
    v = Delta @ sig[-1]                            # qd+ per unit sd-
    Hp_unit = float(Mth[0].sum(axis=0) @ np.cumsum(v))
    delta = Hp_unit / m[-1]
    gain = float(dV[-1])
    zeta_plus, status, message = _fixed_point(zeta_plus, delta, gain)
    zeta_raw = zeta_plus + dV
    if status == 0 and np.min(zeta_raw) <= 0.0:
        i = int(np.argmin(zeta_raw))
        status, message = 1, (f"the walker does not pass over its stance foot: H^2/2 would reach "
                              f"{zeta_raw[i]:.3g} at s = {s[i]:.3g}")
    if status == 0 and np.any(m >= 0.0):
        i = int(np.argmax(m))
        status, message = 1, (f"the phase is not monotone: the momentum per unit phase rate m(s) = "
                              f"{m[i]:.3g} >= 0 at s = {s[i]:.3g}")
    grav, M, l = ch.g, ch.total_mass, ch.l
    mscale = M * float(l[:biped.k].sum()) ** 2
    ms = np.minimum(m, -0.01 * mscale)             # m < 0 on a forward step (kept so by the designer)
    zeta = np.maximum(zeta_raw, 0.05 * zeta_plus)
    H = -np.sqrt(2.0 * zeta)
    sd = H / ms
    t = Q @ (1.0 / sd)
    T = float(t[-1])
    dyn = _along_the_gait(ch, mf, sig, sig2, sd, ms)
    geo = _gait_geometry(biped, mf, dyn.thd)
    qd = sig * sd[:, None]
    qdd = sig * dyn.sdd[:, None] + sig2 * (sd ** 2)[:, None]
    tau = dyn.tau
    power = np.abs(tau * qd[:, 1:]).sum(axis=1)
    work = float(Q[-1] @ (power / sd))
    step = geo.foot[-1]
    step_length = float(np.hypot(step[0], step[1]))
    lam = Lam @ sig[-1] * (H[-1] / m[-1] if status == 0 else 1.0)
    nrm, tan = biped.normal, biped.tangent
    ln, lt = float(lam @ nrm), float(lam @ tan)
    periodicity = (delta ** 2 * (zeta_plus + gain) - zeta_plus) / zeta_plus
    F = dyn.F
    return GaitProfile(
        status=status, message=message, s=s, t=t, q=q, qd=qd, qdd=qdd, tau=tau, grf=F, grf_normal=F @ nrm,
        grf_tangential=F @ tan, foot_height=geo.foot @ nrm, foot_velocity=geo.fvel @ nrm, knee_offset=geo.offs,
        joint_heights=geo.pts[:, 1:n] @ nrm, zeta=zeta_raw, momentum=H, m=m, sdot=sd, delta=float(delta),
        gain=gain, zeta_plus=zeta_plus, zeta_minus=zeta_plus + gain, eigenvalue=float(delta ** 2),
        margin=float(np.min(zeta_raw) / zeta_plus), periodicity=float(periodicity), period=T,
        step_length=step_length, step_dx=float(step[0]), speed=float(step[0]) / T, work=work,
        cost_of_transport=work / (M * grav * step_length), impulse=lam, impulse_normal=ln,
        impulse_tangential=lt, post_impact_direction=v,
        extras={"u": u, "sigma": sig, "sigma2": sig2, "G1": G1, "points": geo.pts, "detJ": mf.detJ,
                "detB": mf.detB})


def _manifold_terms(ch, q, sig, tg, ga_joint: int) -> SimpleNamespace:
    """The chain's terms along the curve ``q(s)`` (K points): absolute angles ``th`` and their phase
    derivatives, the mass matrix in absolute angles ``Mth`` and its ``SP`` (sine) part, the gravity gradient
    ``grav_a``, ``G1`` (about the stance foot), ``m`` (``H = m sd``), and the GA's regularity along the gait
    (docs/paper_notes.md §9): ``detJ = det d(xi1, xi3)/d(q1, q_ga)`` and ``det B`` of (35)."""
    n = q.shape[1]
    P, sv, J = ch._d.P, ch._d.s, ch.J
    grav = ch.g
    th = np.cumsum(q, axis=1)
    ths = np.cumsum(sig, axis=1)
    diff = th[:, :, None] - th[:, None, :]
    Mth = P[None] * np.cos(diff)
    idx = np.arange(n)
    Mth[:, idx, idx] += J
    SP = P[None] * np.sin(diff)
    sn, cs = np.sin(th), np.cos(th)
    grav_a = -grav * sv[None] * sn                 # dV/dtheta_a
    G1 = grav_a.sum(axis=1)
    m = (Mth @ ths[:, :, None]).sum(axis=(1, 2))           # H = m sd
    tth = np.cumsum(tg, axis=1)                    # d theta / d q_ga on the manifold
    colM = Mth.sum(axis=1)                         # (K, n): sum_a M_ab
    d11 = colM.sum(axis=1)
    d12 = (colM * tth).sum(axis=1)
    gc = -grav * sv[None] * cs
    dG1_dq1 = gc.sum(axis=1)
    dG1_dh = (gc * tth).sum(axis=1)
    detJ = -dG1_dh + d12 / d11 * dG1_dq1
    X = np.cumsum(Mth[:, ::-1, :], axis=1)[:, ::-1, :]
    Dfull = np.cumsum(X[:, :, ::-1], axis=2)[:, :, ::-1]
    D12 = Dfull[:, 0, 1:]
    Dred = Dfull[:, 1:, 1:] - D12[:, :, None] * D12[:, None, :] / Dfull[:, 0, 0][:, None, None]
    gi = ga_joint - 2                              # row of the GA joint in Dred
    detB = (Dred[:, gi, :] * tg[:, 1:]).sum(axis=1)    # Dred_gg + sum_j Dred_gj phi_j' (structure of (35))
    return SimpleNamespace(th=th, ths=ths, Mth=Mth, SP=SP, sn=sn, cs=cs, grav_a=grav_a, G1=G1, m=m,
                           detJ=detJ, detB=detB)


def _fixed_point(zeta_plus, delta: float, gain: float):
    """``(zeta_plus, status, message)``: the given post-impact ``zeta``, or the fixed point's
    ``delta^2 gain / (1 - delta^2)`` where one exists (status 1 and ``zeta_plus = 1`` where not)."""
    if zeta_plus is not None:
        return float(zeta_plus), 0, "ok"
    if 0.0 < delta < 1.0 and gain > 0.0:
        return float(delta ** 2 * gain / (1.0 - delta ** 2)), 0, "ok"
    why = (f"the heel strike keeps {delta:.3g} of the angular momentum (needs 0 < delta < 1)"
           if not 0.0 < delta < 1.0 else f"a step adds {gain:.3g} to H^2/2 (needs > 0)")
    return 1.0, 1, f"no periodic gait: {why}"


def _along_the_gait(ch, mf: SimpleNamespace, sig, sig2, sd, ms) -> SimpleNamespace:
    """The motion's second derivatives and the forces along the gait: ``sdd`` from the unactuated row
    (``m sdd + (sum_ab M_ab ths2_b + SP_ab ths_b^2) sd^2 + G1 = 0``), the absolute rates ``thd``, the joint
    torques ``tau`` and the stance foot's ground force ``F``."""
    Mth, SP, ths, sn, cs, sv = mf.Mth, mf.SP, mf.ths, mf.sn, mf.cs, ch._d.s
    ths2 = np.cumsum(sig2, axis=1)
    B0 = ((Mth @ ths2[:, :, None]).sum(axis=(1, 2)) + (SP @ (ths ** 2)[:, :, None]).sum(axis=(1, 2))) * sd ** 2 \
        + mf.G1
    sdd = -B0 / ms
    thd = ths * sd[:, None]
    thdd = ths * sdd[:, None] + ths2 * (sd ** 2)[:, None]
    c = (Mth @ thdd[:, :, None])[:, :, 0] + (SP @ (thd ** 2)[:, :, None])[:, :, 0] + mf.grav_a
    gen = np.cumsum(c[:, ::-1], axis=1)[:, ::-1]   # generalized forces (column 0 ~ 0)
    Fx = (sv * (-cs * thdd + sn * thd ** 2)).sum(axis=1)
    Fy = (sv * (-sn * thdd - cs * thd ** 2)).sum(axis=1) + ch.total_mass * ch.g
    return SimpleNamespace(sdd=sdd, thd=thd, tau=gen[:, 1:], F=np.stack([Fx, Fy], axis=1))


def _gait_geometry(biped: Biped, mf: SimpleNamespace, thd) -> SimpleNamespace:
    """The joints' positions ``pts`` (joints 1..n+1, the stance foot at the origin), the swing foot and its
    velocity, and each knee's offset from its leg's hip-foot line (``offs``, > 0 in front)."""
    l, sn, cs = biped.chain.l, mf.sn, mf.cs
    K, n = sn.shape
    X = np.cumsum(-l * sn, axis=1)
    Y = np.cumsum(l * cs, axis=1)
    pts = np.concatenate([np.zeros((K, 1, 2)), np.stack([X, Y], axis=2)], axis=1)   # joints 1..n+1
    foot = pts[:, n]
    fvel = np.stack([(-l * cs * thd).sum(axis=1), (-l * sn * thd).sum(axis=1)], axis=1)
    k = biped.k
    offs = []
    for foot_i, inner in ((0, range(1, k)), (n, range(k + 1, n))):
        d = pts[:, k] - pts[:, foot_i]
        dn = np.linalg.norm(d, axis=1)
        for i in inner:
            r = pts[:, i] - pts[:, foot_i]
            offs.append((r[:, 0] * d[:, 1] - r[:, 1] * d[:, 0]) / dn)
    offs = np.array(offs).T if offs else np.zeros((K, 0))
    return SimpleNamespace(pts=pts, foot=foot, fvel=fvel, offs=offs)


def hybrid_invariance_error(gait: Gait, biped: Biped) -> dict:
    """How far the heel strike at the gait's end lands from the gait's start: ``{"angle": max |q+ - q(0)|
    [rad], "rate": max |qd+ - q'(0) sd+| [rad/s]}`` per unit pre-impact phase rate, ``sd+`` the projection of
    ``qd+`` on the start tangent (both vanish, to rounding, for a hybrid-invariant gait)."""
    q, sig, _, _ = gait.curve([0.0, 1.0])
    qp, _ = relabel(q[1], np.zeros(gait.n), biped.k)
    Delta, _, _ = biped.impact_map(q[1])
    v = Delta @ sig[1]
    t0 = sig[0]
    sdp = float(v @ t0 / (t0 @ t0))
    dq = qp - q[0]
    dq[0] = (dq[0] + math.pi) % (2.0 * math.pi) - math.pi
    return {"angle": float(np.max(np.abs(dq))), "rate": float(np.max(np.abs(v - t0 * sdp))),
            "rate_scale": float(np.max(np.abs(v)))}
