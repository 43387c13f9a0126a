"""Walking: a symmetric biped chain on a slope, heel-strike impacts and the leg swap.

A biped is a chain of ``n = 2k`` links pinned at its stance foot, symmetric about the hip (chain
joint ``k + 1``, the distal end of link ``k``): links ``1..k`` are the stance leg (foot to hip),
``k+1..n`` the swing leg (hip to foot).  Walking is a hybrid system: swing phases of the pinned
chain (:mod:`plant_fmu.mechanics`) joined by heel strikes, after which the legs swap roles.

Geometry and the ground
-----------------------
World frame: x right, y up; gravity ``-g`` along y.  The ground is the line through the stance
foot with slope ``gamma`` (``slope``, rad, positive = downhill in +x): unit normal
``n = (sin gamma, cos gamma)``, downhill tangent ``t = (cos gamma, -sin gamma)``.  A point ``p``
relative to the stance foot has the height ``d = p . n`` above the ground and the along-slope
position ``s = p . t``.

Heel strike (:meth:`Biped.heel_strike_guard`) -- the rule, explicitly
-------------------------------------------------------------------------
An impact happens when the swing foot's height ``d`` crosses zero **downward** (from ``d > 0``)
while the foot is **in front of the stance foot by more than** ``MIN_STEP_FRACTION`` (10 %) of the
leg length (``s > 0.1 L``).  This excludes the two well-known false events: right after an impact
both feet are on the ground (``d = 0``) but the new swing foot is *behind* (``s < 0``); and a
straight-legged walker's swing foot passes the stance foot at mid-swing (``s ~ 0``, the legs
coincide), where ``d`` touches zero.  Drake's compass gait uses the inter-leg angle for the same
purpose; for a compass gait the rule above is equivalent (``d = 0`` in front of the stance foot
only in the symmetric configuration).  The swing foot below the ground elsewhere is a **scuff**:
it is counted and reported, not taken as an impact (a compass gait scuffs at every mid-swing by
construction: its legs cannot shorten).

Uneven ground (:mod:`plant_fmu.terrain`)
----------------------------------------
``Biped(..., terrain=Terrain(spread, seed, heights))``: foothold k (the stance foot after k heel strikes) is at
the height ``z_k`` above the slope line through foothold 0.  During a step on foothold k the ground ahead of
the stance foot (``s > 0``) is at foothold k + 1's level, behind it (``s <= 0``) at foothold k - 1's level; the
guard's ``d``, the scuffs and the fall check measure to the level under the point
(``d = p . n - (z_{k+1} - z_k) cos gamma`` ahead), the rule ``s > 0.1 L`` stays.  The flat terrain (the
default) is the ground above, bit for bit.

A push (:func:`walk_step`'s ``f_ext``): a force held over the step at the hip (chain joint k + 1, the same
physical point before and after a leg swap), ``D qdd + C qd + G = B tau + J_hip(q)^T F``.

Impact (:meth:`Biped.impact`)
----------------------------
Rigid, perfectly plastic, no slip, instantaneous (Hurmuzlu--Marghitu; Westervelt, Grizzle,
Chevallereau, *Feedback Control of Dynamic Bipedal Robot Locomotion*, ch. 3): in the extended
coordinates ``q_e = (q, p)`` (``p`` the stance foot) with ``D_e = [[D, A^T], [A, M I]]``,
``A = M dr_com/dq``, and ``E = [df/dq, I]`` the Jacobian of the swing foot ``p + f(q)``,

    [[D_e, -E^T], [E, 0]] [qd_e+; Lambda] = [D_e qd_e-; 0],   qd_e- = (qd-, 0, 0),

``Lambda`` the impulse of the ground on the swing foot.  Valid only if the ground pushes
(``Lambda . n > 0``), does not have to hold the foot harder than friction allows
(``|Lambda . t| <= mu Lambda . n``) and the old stance foot leaves the ground (``pd+ . n >= 0``);
otherwise :class:`ImpactError`.

Relabeling (:func:`relabel`): the new chain is the old one reversed, ``theta'_j = theta_{n+1-j} + pi``,
so ``q'_1 = theta_n + pi``, ``q'_j = -q_{n+2-j}`` (j >= 2), likewise for the rates; the angles
are then wrapped into the canonical ranges: ``q_1`` and every relative angle in ``(-pi, pi]``
except the hip's (joint ``k + 1``) in ``(0, 2 pi]``.  Applied twice it is the identity.

Symmetric legs are required: ``m[i] = m[n+1-i]``, ``l[i] = l[n+1-i]``, ``J[i] = J[n+1-i]`` and,
because ``lc`` is measured from each link's proximal joint (the foot for the stance leg, the hip
for the swing leg), ``lc[i] = l[n+1-i] - lc[n+1-i]``.  The optional hip mass ``m_hip`` is a point
at the hip, lumped into link ``k`` of the current chain (exact for a rigid point mass; after the
swap it is lumped into the new link ``k``, the same point).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .contact import contact_violation
from .integrate import DEFAULT_MAX_SUBSTEP, DEFAULT_TOL, IntegrationError, dp5_drive, push_inputs
from .mechanics import LinkChain, ParameterError
from .terrain import Terrain

__all__ = ["Biped", "FallError", "ImpactError", "ImpactResult", "WalkState", "WalkStepResult",
           "relabel", "relabel_torques", "walk_step", "MIN_STEP_FRACTION"]

#: a heel strike needs the swing foot in front of the stance foot by this fraction of the leg length
MIN_STEP_FRACTION = 0.1
#: event times are located to this absolute tolerance [s]
EVENT_XTOL = 1e-13


class ImpactError(ArithmeticError):
    """An impact that the rigid plastic model cannot represent (the ground would pull, the foot would
    slip, or the trailing foot would be pushed into the ground)."""


class FallError(ArithmeticError):
    """A joint other than the feet reached the ground."""


def _wrap(v: float, lo: float) -> float:
    """``v`` wrapped into ``(lo, lo + 2 pi]``."""
    two_pi = 2.0 * math.pi
    w = lo + two_pi - ((lo + two_pi - v) % two_pi)
    return w


def relabel_torques(u):
    """The generalized forces ``u = (0, tau_2, ..., tau_n)`` (a list) of the physical actuators in the relabeled
    chain: new joint ``j`` is old joint ``n + 2 - j`` seen from the other side, so ``tau'_j = -tau_{n+2-j}``
    (the motor at a joint keeps its torque; in the new labels it acts the other way round)."""
    n = len(u)
    return [0.0] + [-u[n - i] for i in range(1, n)]


def relabel(q, qd, k: int):
    """The leg swap: ``(q', qd')`` of the reversed chain (see the module docstring).

    Parameters
    ----------
    q, qd : array_like (n,)
    k : int
        Links per leg (``n = 2k``); the hip is chain joint ``k + 1``.
    """
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    n = q.size
    th = np.cumsum(q)
    thd = np.cumsum(qd)
    qn = np.empty(n)
    qdn = np.empty(n)
    qn[0] = th[-1] + math.pi
    qdn[0] = thd[-1]
    qn[1:] = -q[:0:-1]
    qdn[1:] = -qd[:0:-1]
    for j in range(n):
        lo = 0.0 if j == k else -math.pi
        qn[j] = _wrap(qn[j], lo)
    return qn, qdn


@dataclass
class ImpactResult:
    """One heel strike.

    Attributes
    ----------
    q_minus, qd_minus : ndarray (n,)
        Pre-impact state (old labels).
    q_plus, qd_plus : ndarray (n,)
        Post-impact state of the relabeled chain (new stance leg first).
    qd_plus_old : ndarray (n,)
        Post-impact joint rates in the old labels.
    trailing_foot_velocity : ndarray (2,)
        Velocity of the old stance foot just after the impact (world frame) [m/s].
    impulse : ndarray (2,)
        Impulse of the ground on the new stance foot (world frame) [N s].
    impulse_normal, impulse_tangential : float
        Its components along the ground's normal and downhill tangent [N s].
    friction_ratio : float
        ``|impulse_tangential| / impulse_normal``.
    energy_loss : float
        Kinetic energy lost [J] (>= 0).
    new_stance_foot : ndarray (2,)
        Where the new stance foot is, relative to the old one (world frame) [m].
    """

    q_minus: np.ndarray
    qd_minus: np.ndarray
    q_plus: np.ndarray
    qd_plus: np.ndarray
    qd_plus_old: np.ndarray
    trailing_foot_velocity: np.ndarray
    impulse: np.ndarray
    impulse_normal: float
    impulse_tangential: float
    friction_ratio: float
    energy_loss: float
    new_stance_foot: np.ndarray


class Biped:
    """A symmetric biped chain on a slope (the walking plant's model).

    Parameters
    ----------
    m, l, lc, J : sequence of n floats
        Per-link parameters (as :class:`~plant_fmu.mechanics.LinkChain`), ``n`` even, symmetric legs.
    g : float
    m_hip : float
        Point mass at the hip [kg] (>= 0, default 0).
    slope : float
        Ground slope [rad] in (-pi/4, pi/4), positive = downhill in +x (default 0).
    mu : float
        Friction coefficient of the feet for the impact's validity check (> 0, default 0.8).
    terrain : Terrain, optional
        The foothold heights (:mod:`plant_fmu.terrain`; default: the flat slope).

    Raises
    ------
    ParameterError
        Odd n, asymmetric legs (naming the first mismatched pair), a slope out of range, a
        negative hip mass, a non-positive friction coefficient.
    """

    @staticmethod
    def check_extras(m_hip=0.0, slope=0.0, mu=0.8):
        """Validate the walking parameters (``ParameterError`` naming the parameter)."""
        for name, v, cond, what in (("m_hip", m_hip, lambda x: x >= 0, ">= 0 kg"),
                                    ("slope", slope, lambda x: -math.pi / 4 < x < math.pi / 4,
                                     "in (-pi/4, pi/4) rad"),
                                    ("mu", mu, lambda x: x > 0, "> 0")):
            try:
                x = float(v)
            except (TypeError, ValueError):
                raise ParameterError(f"{name} must be a number, got {v!r}") from None
            if not (math.isfinite(x) and cond(x)):
                raise ParameterError(f"{name} = {v!r} must be finite and {what}")

    @staticmethod
    def lump_hip_mass(chain: LinkChain, m_hip: float) -> LinkChain:
        """The chain with a point mass ``m_hip`` at the distal end of link n/2 (the hip), lumped into
        that link: mass, centre of mass and inertia of the rigid combination."""
        if m_hip <= 0:
            return chain
        ml, ll, lcl, Jl = (np.array(a, dtype=float) for a in (chain.m, chain.l, chain.lc, chain.J))
        i = chain.n // 2 - 1
        mt = ml[i] + m_hip
        c = (ml[i] * lcl[i] + m_hip * ll[i]) / mt
        Jl[i] = Jl[i] + ml[i] * (lcl[i] - c) ** 2 + m_hip * (ll[i] - c) ** 2
        ml[i], lcl[i] = mt, c
        return LinkChain(ml, ll, lcl, Jl, chain.g)

    def __init__(self, m, l, lc, J, g=9.81, m_hip: float = 0.0, slope: float = 0.0, mu: float = 0.8,
                 terrain: Optional[Terrain] = None):
        base = LinkChain(m, l, lc, J, g)           # validates every per-link parameter
        n = base.n
        if n % 2:
            raise ParameterError(f"a walking biped needs an even number of links (two legs), got n = {n}")
        self.n, self.k = n, n // 2
        self.check_extras(m_hip, slope, mu)
        self.m_hip, self.slope, self.mu = float(m_hip), float(slope), float(mu)
        self.terrain = self._check_terrain(terrain)
        self.base = base
        ml, ll, lcl, Jl = (np.asarray(a, dtype=float) for a in (base.m, base.l, base.lc, base.J))
        for i in range(self.k):
            j = n - 1 - i
            for name, a, b in (("m", float(ml[i]), float(ml[j])), ("l", float(ll[i]), float(ll[j])),
                               ("J", float(Jl[i]), float(Jl[j])), ("lc", float(lcl[i]), float(ll[j] - lcl[j]))):
                if abs(a - b) > 1e-12 * max(1.0, abs(a), abs(b)):
                    other = (f"l[{j + 1}] - lc[{j + 1}] = {b!r}" if name == "lc"
                             else f"{name}[{j + 1}] = {b!r}")
                    raise ParameterError(
                        f"walking needs symmetric legs: {name}[{i + 1}] = {a!r} but {other} (link {i + 1} "
                        f"of the stance leg and link {j + 1} of the swing leg must be the same body; lc is "
                        f"measured from each link's proximal joint, so lc[{i + 1}] = l[{j + 1}] - lc[{j + 1}])")
        # the hip mass lumped into link k (a rigid point at its distal end)
        self.chain = self.lump_hip_mass(base, self.m_hip)
        self.leg_length = float(ll[:self.k].sum())
        s, c = math.sin(self.slope), math.cos(self.slope)
        self.normal = np.array([s, c])
        self.tangent = np.array([c, -s])
        self._floats = (self.chain.l.tolist(), s, c)    # the guard's terms on plain floats (heel_strike_guard)

    @classmethod
    def from_chain(cls, chain: LinkChain, slope: float = 0.0, mu: float = 0.8) -> "Biped":
        """A biped around an existing chain (a controller's model, a hip mass already lumped in): the
        same impact, relabeling and geometry, without the symmetry check of the constructor (the chain
        is taken as the stance chain as it is)."""
        if not isinstance(chain, LinkChain):
            raise TypeError(f"chain must be a LinkChain, got {type(chain).__name__}")
        if chain.n % 2:
            raise ParameterError(f"a walking biped needs an even number of links (two legs), got n = {chain.n}")
        cls.check_extras(0.0, slope, mu)
        b = cls.__new__(cls)
        b.n, b.k = chain.n, chain.n // 2
        b.m_hip, b.slope, b.mu = 0.0, float(slope), float(mu)
        b.terrain = Terrain()
        b.base = b.chain = chain
        b.leg_length = float(np.asarray(chain.l)[:b.k].sum())
        s, c = math.sin(b.slope), math.cos(b.slope)
        b.normal = np.array([s, c])
        b.tangent = np.array([c, -s])
        return b

    @staticmethod
    def _check_terrain(terrain):
        if terrain is None:
            return Terrain()
        if not isinstance(terrain, Terrain):
            raise TypeError(f"terrain must be a plant_fmu.terrain.Terrain, got {type(terrain).__name__}")
        return terrain

    def ground_levels(self, steps: int):
        """``(ahead, behind)``: the normal offsets [m] of the ground ahead of and behind the stance foot
        on foothold ``steps`` from the slope line through that foot, ``(z_{k+1} - z_k) cos gamma`` and
        ``(z_{k-1} - z_k) cos gamma`` (both 0.0 on flat terrain)."""
        tr = self.terrain
        if tr.flat:
            return 0.0, 0.0
        zk = tr.height(steps)
        c = float(self.normal[1])
        return (tr.height(steps + 1) - zk) * c, (tr.height(steps - 1) - zk) * c

    # ------------------------------------------------------------------ geometry
    def parameters(self) -> dict:
        p = self.base.parameters()
        p.update(m_hip=self.m_hip, slope=self.slope, mu=self.mu)
        return p

    def points(self, q):
        """Link ends relative to the stance foot, shape (n, 2) (row n-1: the swing foot)."""
        x, y = self.chain.link_ends(q)
        return np.column_stack([x, y])

    def foot(self, q, qd):
        """Swing foot relative to the stance foot and its velocity: ``(p (2,), v (2,))``."""
        th = np.cumsum(np.asarray(q, dtype=float))
        thd = np.cumsum(np.asarray(qd, dtype=float))
        l = self.chain.l
        p = np.array([-(l * np.sin(th)).sum(), (l * np.cos(th)).sum()])
        v = np.array([-(l * np.cos(th) * thd).sum(), -(l * np.sin(th) * thd).sum()])
        return p, v

    def heel_strike_guard(self, q, qd):
        """``(d, d_dot, s)``: the swing foot's height above the ground, its rate, its along-slope
        position (relative to the stance foot) [m], [m/s], [m].

        Up to 7 links the sums run on plain floats in numpy's order (it adds fewer than 8 terms one after
        the other from the first), so the values are bitwise those of :meth:`foot`; from 8 links through
        :meth:`foot`."""
        l, sn, cn = self._floats
        if len(l) >= 8:
            p, v = self.foot(q, qd)
            return float(p @ self.normal), float(v @ self.normal), float(p @ self.tangent)
        th = thd = 0.0
        for i, (a, ad) in enumerate(zip(q, qd)):
            th, thd = (a, ad) if i == 0 else (th + a, thd + ad)
            s_, c_ = math.sin(th), math.cos(th)
            ls, lc = l[i] * s_, l[i] * c_
            vx, vy = lc * thd, ls * thd
            if i == 0:
                sx, sy, svx, svy = ls, lc, vx, vy
            else:
                sx, sy, svx, svy = sx + ls, sy + lc, svx + vx, svy + vy
        px, py, vx, vy = -sx, sy, -svx, -svy
        return px * sn + py * cn, vx * sn + vy * cn, px * cn + py * -sn

    def joint_heights(self, q):
        """Heights above the ground of the joints 2..n (link ends 1..n-1) [m], shape (n-1,)."""
        return self.points(q)[:-1] @ self.normal

    def _foot_jacobian(self, q):
        th = np.cumsum(np.asarray(q, dtype=float))
        l = self.chain.l
        # d p / d theta_a = l_a (-cos th_a, -sin th_a); theta = T q
        dth = np.vstack([-l * np.cos(th), -l * np.sin(th)])
        return np.cumsum(dth[:, ::-1], axis=1)[:, ::-1]      # columns: d/dq_j = sum_{a >= j}

    def _com_jacobian_times_mass(self, q):
        """``A = sum_i m_i d c_i / dq`` (2, n)."""
        ch = self.chain
        th = np.cumsum(np.asarray(q, dtype=float))
        # c_i = sum_{a < i} l_a u(th_a) + lc_i u(th_i); sum_i m_i c_i = sum_a s_a u(th_a), s = r^T m
        s = ch._d.s
        dth = np.vstack([-s * np.cos(th), -s * np.sin(th)])
        return np.cumsum(dth[:, ::-1], axis=1)[:, ::-1]

    def extended_mass_matrix(self, q):
        """``D_e`` (n+2, n+2) of the chain with a free base (the stance foot position)."""
        n = self.n
        D = self.chain._mass_matrix(np.asarray(q, dtype=float))
        A = self._com_jacobian_times_mass(q)
        M = float(self.chain.total_mass)
        De = np.zeros((n + 2, n + 2))
        De[:n, :n] = D
        De[:n, n:] = A.T
        De[n:, :n] = A
        De[n:, n:] = M * np.eye(2)
        return De

    def angular_momentum(self, q, qd, about, base_velocity=(0.0, 0.0)) -> float:
        """Angular momentum of the whole walker about the point ``about`` (relative to the stance
        foot) [kg m^2/s], the stance foot moving with ``base_velocity``."""
        ch = self.chain
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        th = np.cumsum(q)
        thd = np.cumsum(qd)
        c = ch.com_positions(q)
        l = ch.l
        # velocities of the CoMs: v_i = sum_{a < i} l_a u'(th_a) thd_a + lc_i u'(th_i) thd_i
        up = np.column_stack([-np.cos(th), -np.sin(th)])
        v = np.zeros((self.n, 2))
        acc = np.zeros(2)
        for i in range(self.n):
            v[i] = acc + ch.lc[i] * up[i] * thd[i]
            acc = acc + l[i] * up[i] * thd[i]
        v = v + np.asarray(base_velocity, dtype=float)
        r = c - np.asarray(about, dtype=float)
        return float(np.sum(ch.m * (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0])) + np.sum(ch.J * thd))

    # ------------------------------------------------------------------ the impact
    def _impact_system(self, q):
        """``(D_e, K)``: the extended mass matrix and the impact's KKT matrix ``[[D_e, -E^T], [E, 0]]`` at ``q``."""
        n = self.n
        De = self.extended_mass_matrix(q)
        E = np.hstack([self._foot_jacobian(q), np.eye(2)])
        K = np.zeros((n + 4, n + 4))
        K[:n + 2, :n + 2] = De
        K[:n + 2, n + 2:] = -E.T
        K[n + 2:, :n + 2] = E
        return De, K

    def impact_map(self, q):
        """The heel strike at the posture ``q`` as linear maps of the pre-impact rates ``qd-``.

        The impact (:meth:`impact`) is linear in the rates at a given posture.  Returns
        ``(Delta, Lam, V)``: ``qd+ = Delta qd-`` in the relabeled chain (n, n), the ground's impulse on
        the striking foot ``Lambda = Lam qd-`` (2, n) and the trailing foot's velocity just after the
        impact ``V qd-`` (2, n), world frame.  No validity check (that is :meth:`impact`'s); a gait
        designer evaluates the map for many postures and constrains the impulse itself.
        """
        n = self.n
        De, K = self._impact_system(np.asarray(q, dtype=float))
        rhs = np.zeros((n + 4, n))
        rhs[:n + 2, :] = De[:, :n]
        sol = np.linalg.solve(K, rhs)
        R = np.zeros((n, n))              # the relabeling of the rates: qd'_1 = sum qd, qd'_j = -qd_{n+2-j}
        R[0, :] = 1.0
        for j in range(1, n):
            R[j, n - j] = -1.0
        return R @ sol[:n], sol[n + 2:], sol[n:n + 2]

    def impact(self, q, qd) -> ImpactResult:
        """The heel strike at ``(q, qd)`` (pre-impact, stance foot at rest) and the leg swap.

        Raises
        ------
        ImpactError
            If the impact is not valid (see the module docstring).
        """
        n = self.n
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        De, K = self._impact_system(q)
        qde = np.concatenate([qd, [0.0, 0.0]])
        rhs = np.concatenate([De @ qde, [0.0, 0.0]])
        sol = np.linalg.solve(K, rhs)
        qde_p, Lam = sol[:n + 2], sol[n + 2:]
        ke_minus = 0.5 * qde @ De @ qde
        ke_plus = 0.5 * qde_p @ De @ qde_p
        Fn, Ft = float(Lam @ self.normal), float(Lam @ self.tangent)
        foot, _ = self.foot(q, qd)
        trailing = qde_p[n:]
        ratio = abs(Ft) / Fn if Fn > 0 else math.inf
        # the same Coulomb model as the stance foot's contact check (plant_fmu.contact)
        violation = contact_violation(Fn, Ft, self.mu)
        if violation == "lift-off":
            raise ImpactError(f"invalid impact: the ground would have to pull the swing foot down (normal "
                              f"impulse {Fn:.4g} N s <= 0)")
        if violation == "slip":
            raise ImpactError(f"invalid impact: the swing foot would slip (friction ratio |F_t/F_n| = "
                              f"{ratio:.4g} > mu = {self.mu:g}; impulse {Ft:.4g} N s along the ground, "
                              f"{Fn:.4g} N s normal)")
        vn = float(trailing @ self.normal)
        if vn < -1e-9 * max(1.0, float(np.abs(trailing).max())):
            raise ImpactError(f"invalid impact: the trailing foot would be pushed into the ground (its "
                              f"normal velocity after the impact would be {vn:.4g} m/s < 0)")
        qp, qdp = relabel(q, qde_p[:n], self.k)
        return ImpactResult(q, qd, qp, qdp, qde_p[:n], trailing, Lam, Fn, Ft, ratio,
                            float(ke_minus - ke_plus), foot)


# ---------------------------------------------------------------------------------- integration

@dataclass
class WalkState:
    """The walking plant's hybrid state (q, qd in the current stance chain's order)."""

    q: np.ndarray
    qd: np.ndarray
    stance: np.ndarray = field(default_factory=lambda: np.zeros(2))
    steps: int = 0
    t_impact: float = 0.0
    impact_loss: float = 0.0
    scuffs: int = 0
    friction_ratio: float = 0.0
    #: the last heel strike's exact post-impact state (relabeled chain); the start state before the first
    q_plus: Optional[np.ndarray] = None
    qd_plus: Optional[np.ndarray] = None

    def __post_init__(self):
        if self.q_plus is None:
            self.q_plus = np.array(self.q, dtype=float)
        if self.qd_plus is None:
            self.qd_plus = np.array(self.qd, dtype=float)


@dataclass
class WalkStepResult:
    """What happened in one communication step: the new state and the impacts and scuffs in it."""

    state: WalkState
    impacts: list
    scuffs: list


def walk_step(biped: Biped, state: WalkState, tau, t: float, h: float,
              max_substep: float = DEFAULT_MAX_SUBSTEP, tol: float = DEFAULT_TOL, f_ext=None) -> WalkStepResult:
    """Advance the walker by ``h`` from time ``t`` with the torques ``tau`` held (and ``f_ext``, a world-frame
    force [N] at the hip, held too: a push; None or zero: none).

    The same adaptive Dormand--Prince 5(4) substeps as :func:`plant_fmu.integrate.step`; after every
    accepted substep (at most ``max_substep`` long) the heel-strike guard and the joints' heights are
    checked (a dip below the ground and back within one substep is not seen); an event inside
    the substep is located by Brent's method on the substep's own length (to ``EVENT_XTOL``), the
    impact is applied there and the integration continues to ``t + h`` (several impacts per step are
    possible).  Heights are measured to the ground under the point (:attr:`Biped.terrain`, the rule of the
    module docstring: ahead of the stance foot foothold k + 1's level, behind it foothold k - 1's).

    Raises
    ------
    IntegrationError
        Non-finite state or a collapsing substep.
    ImpactError, FallError
        An invalid impact; a joint other than the feet reaching the ground (the message names the
        joint and the time).
    """
    chain = biped.chain
    n = chain.n
    f, sub, u = push_inputs(chain, tau, f_ext)
    x = state.q.tolist() + state.qd.tolist()
    # the new state shares the arrays of the old one until it replaces them (nothing here changes an array in place)
    st = WalkState(state.q, state.qd, state.stance, state.steps, state.t_impact, state.impact_loss, state.scuffs,
                   state.friction_ratio, state.q_plus, state.qd_plus)
    ev = _WalkEvents(biped, st, f, sub, t, tol, max_substep)
    x = dp5_drive(sub, x, f(x, u), u, h, max_substep, tol, ev)
    st.q = np.array(x[:n])
    st.qd = np.array(x[n:])
    return WalkStepResult(st, ev.impacts, ev.scuffs)


class _WalkEvents:
    """The walking step's guard and reset for :func:`plant_fmu.integrate.dp5_drive`: after every accepted
    substep the heel-strike guard and the joints' heights are checked; a heel strike inside the substep is
    located (Brent's method, to ``EVENT_XTOL``) and its impact applied there (the substeps go on from the
    post-impact state), a joint below the ground is a :class:`FallError`, a swing foot below the ground and
    back without a heel strike a scuff."""

    def __init__(self, biped: Biped, st: WalkState, f, sub, t: float, tol: float, max_substep: float):
        self.biped, self.st, self.f, self.sub, self.t, self.tol = biped, st, f, sub, t, tol
        self.max_substep = max_substep
        self.n = biped.chain.n
        self.impacts, self.scuffs = [], []
        self.min_step = MIN_STEP_FRACTION * biped.leg_length
        self.flat = biped.terrain.flat
        self.ahead, self.behind = biped.ground_levels(st.steps)
        self.kin = biped.chain._outputs
        self.sn, self.cn = float(biped.normal[0]), float(biped.normal[1])
        self.d_prev = self.guard(st.q.tolist() + st.qd.tolist())[0]
        self.below = self.d_prev < 0.0

    def guard(self, xx):
        """The heel-strike guard measured to the ground under the swing foot (flat: the slope line)."""
        n = self.n
        d, dd, s = self.biped.heel_strike_guard(xx[:n], xx[n:])
        if not self.flat:
            d = d - (self.ahead if s > 0.0 else self.behind)
        return d, dd, s

    def heights_of(self, qq):
        """The joints' heights above the ground under each (flat: the slope line)."""
        biped = self.biped
        if self.flat:
            return biped.joint_heights(qq)
        pts = biped.points(qq)[:-1]
        return pts @ biped.normal - np.where(pts @ biped.tangent > 0.0, self.ahead, self.behind)

    def falling(self, qq) -> bool:
        """Whether a joint is below the ground (flat: the slope line): plain floats decide when every joint is
        more than 1e-9 m above it (numpy's heights differ by rounding only), else :meth:`heights_of`."""
        if self.flat:
            xs, ys, _ = self.kin(qq, qq)
            sn, cn = self.sn, self.cn
            if min(a * sn + b * cn for a, b in zip(xs[:-1], ys[:-1])) > 1e-9:
                return False
        return bool(np.any(self.heights_of(qq) < 0.0))

    def __call__(self, tt: float, dt: float, x, k1, u, xi):
        if not all(math.isfinite(v) for v in xi):
            raise IntegrationError("the state became non-finite during the step")
        d1, dd1, s1 = self.guard(xi)
        if self.d_prev > 0.0 >= d1 and s1 > self.min_step and dd1 < 0.0:
            return self._impact(tt, dt, x, k1, u)
        if self.falling(xi[:self.n]):
            self._fall(tt, dt, x, k1, u, xi)
        if d1 < 0.0 and not self.below:
            self.below = True
            self.scuffs.append({"t": self.t + tt + dt, "s": s1, "d": d1})
            self.st.scuffs += 1
        elif d1 >= 0.0:
            self.below = False
        self.d_prev = d1
        return None

    def _state_at(self, tau_, x, k1, u):
        """The substep of length ``tau_`` from the state before the event."""
        return self.sub(x, k1, u, tau_, self.tol)[0]

    def _impact(self, tt, dt, x, k1, u):
        from scipy.optimize import brentq       # only when an event happens (keeps the FMU's start light)
        n, st = self.n, self.st

        def gfun(tau_):
            return self.guard(self._state_at(tau_, x, k1, u))[0]

        te = brentq(gfun, 0.0, dt, xtol=EVENT_XTOL, rtol=4 * np.finfo(float).eps, maxiter=200)
        xe = self._state_at(te, x, k1, u)
        res = self.biped.impact(xe[:n], xe[n:])
        self.impacts.append((self.t + tt + te, res))
        st.stance = st.stance + res.new_stance_foot
        st.steps += 1
        st.t_impact = self.t + tt + te
        st.impact_loss = res.energy_loss
        st.friction_ratio = res.friction_ratio
        st.q_plus, st.qd_plus = res.q_plus.copy(), res.qd_plus.copy()
        x = res.q_plus.tolist() + res.qd_plus.tolist()
        # the held torques stay with the physical actuators: relabeled with the state (tau'_j = -tau_{n+2-j});
        # a push stays at the hip (the same point, chain joint k + 1), in the world frame
        u = relabel_torques(u[:n]) + u[n:]
        self.ahead, self.behind = self.biped.ground_levels(st.steps)
        self.d_prev = self.guard(x)[0]
        self.below = False
        return tt + te, x, self.f(x, u), u, min(self.max_substep, max(dt - te, 1e-9))

    def _fall(self, tt, dt, x, k1, u, xi):
        """A fall: the first joint whose height crosses zero inside the substep, located and named."""
        from scipy.optimize import brentq
        j = int(np.argmin(self.heights_of(xi[:self.n])))

        def hfun(tau_):
            return float(self.heights_of(self._state_at(tau_, x, k1, u)[:self.n])[j])
        h0 = hfun(0.0)
        tf = brentq(hfun, 0.0, dt, xtol=EVENT_XTOL) if h0 > 0 else 0.0
        joint = j + 2
        what = f"the hip (chain joint {joint})" if joint == self.biped.k + 1 else f"chain joint {joint}"
        raise FallError(f"the walker fell: {what} reached the ground at t = {self.t + tt + tf:.10g} s")
