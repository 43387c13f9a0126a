"""The coordinate change (25)-(26) of the n-link and its inverse (37)-(38).

Orderings
---------
Physical quantities use the chain order: ``q = (q_1, ..., q_n)``, ``tau = (tau_2, ..., tau_n)``.
Barred quantities use the paper's order, with the GA joint (chain joint ``ga``, the paper's "q2")
second and the constraint joints ``r = {2..n} \\ {ga}`` after it in increasing order:

    qbar   = (qbar_1, qbar_2, qbar_r...)      qbar_1 = q_1, qbar_2 = q_ga,
                                              qbar_j = q_j - phi_j(q_ga)                 (25)
    qbar_d = (qd_1, qd_ga, qd_j - phi_j' qd_ga ...)
    taubar = (taubar_2, taubar_r...)          taubar_2 = tau_ga,
                                              taubar_j = qdd_j - phi_j' qdd_ga - phi_j'' qd_ga^2

with ``qdd`` from the forward dynamics (26).  The inverse (37)-(38) uses Spong's reduced
matrices (32)-(33) (docs/paper_notes.md §6: the D, C, G of (31), (37) are the reduced ones)

    Dred = D2 - D12^T D12 / d11,    bred = Cred qd + Gred = b_{2..n} - D12^T b_1 / d11,

(``b = C qd + G``), the matrix B(q) of (35) and the vector A(q, qd) of (36), both in the barred
order (row/column 0 belongs to the GA joint):

    B qdd_bar = taubar + A,   qdd_bar = (qdd_ga, qdd_r...),   tau = Dred qdd_{2..n} + bred.  (34), (37)

Row 0 of B is the GA joint's row of Dred (columns permuted to the barred order); the row of
constraint joint j is ``-phi_j'`` in column 0 and 1 in its own column.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from plant_fmu.mechanics import LinkChain, ShapeError

from .constraints import ConstraintError, ConstraintSet

__all__ = ["GACoordinates"]


class GACoordinates:
    """Coordinates of the GA embedding for one chain, GA joint and set of constraints.

    Parameters
    ----------
    chain : LinkChain
        The n-link model (the controller's internal model).
    ga_joint : int
        Chain joint number (1-based, 2..n) of the GA joint.
    constraints : mapping int -> constraint
        One constraint for every joint in ``{2..n} \\ {ga_joint}`` (any shape accepted by
        :func:`controller_fmu.constraints.as_constraint`; :class:`Poly63` must be bound).
    probe : float, optional
        GA angle at which the constraints are probed for finiteness (default 0).

    Raises
    ------
    ConstraintError
        If the GA joint is out of range or the constraint joints are not exactly the others.
    """

    def __init__(self, chain: LinkChain, ga_joint: int, constraints: Mapping[int, object],
                 probe: float = 0.0):
        if not isinstance(chain, LinkChain):
            raise TypeError(f"chain must be a LinkChain, got {type(chain).__name__}")
        n = chain.n
        if isinstance(ga_joint, bool) or not isinstance(ga_joint, (int, np.integer)) \
                or not 2 <= ga_joint <= n:
            raise ConstraintError(f"ga_joint must be an integer in 2..{n}, got {ga_joint!r}")
        ga_joint = int(ga_joint)
        expected = [j for j in range(2, n + 1) if j != ga_joint]
        given = sorted(int(j) for j in constraints)
        if given != expected:
            raise ConstraintError(
                f"constraints must be given for exactly the joints {expected} (all actuated joints "
                f"except the GA joint {ga_joint}), got joints {given}")
        self.chain = chain
        self.n = n
        self.ga_joint = ga_joint
        self.constraint_joints = tuple(expected)
        self.cset = ConstraintSet(expected, [constraints[j] for j in expected], probe)
        self.g = ga_joint - 1                                   # 0-based chain index of the GA joint
        self.r = np.array([j - 1 for j in expected], dtype=int)  # 0-based chain indices of constraints
        self.perm = np.array([0, self.g, *self.r], dtype=int)    # barred order -> chain index
        self.aperm = self.perm[1:] - 1                           # barred order -> index in 2..n vector
        self.nr = n - 2

    # ------------------------------------------------------------------ constraints
    def phi(self, h: float):
        """``(phi, dphi, ddphi)`` of the constraint joints at GA angle ``h``, each ``(n-2,)``."""
        return self.cset(h)

    def embed(self, qbar1: float, qbar2: float, qbar1_dot: float = 0.0, qbar2_dot: float = 0.0):
        """The n-link state on the constraint manifold ``qbar_r = 0, qbar_dot_r = 0``.

        Returns ``(q, qd)``, each ``(n,)``.
        """
        p, dp, _ = self.cset(qbar2)
        q = np.empty(self.n)
        qd = np.empty(self.n)
        q[0], q[self.g] = qbar1, qbar2
        qd[0], qd[self.g] = qbar1_dot, qbar2_dot
        q[self.r] = p
        qd[self.r] = dp * qbar2_dot
        return q, qd

    def constraint_jacobian(self, h: float):
        """``Jphi = dq/d(qbar1, qbar2)`` on the manifold, shape (n, 2), and its derivative with
        respect to ``qbar2`` (shape (n, 2): ``phi''`` in the constraint rows of column 1)."""
        _, dp, ddp = self.cset(h)
        Jp = np.zeros((self.n, 2))
        Jp[0, 0] = 1.0
        Jp[self.g, 1] = 1.0
        Jp[self.r, 1] = dp
        dJ = np.zeros((self.n, 2))
        dJ[self.r, 1] = ddp
        return Jp, dJ

    # ------------------------------------------------------------------ (25), (38)
    def _chk(self, name, v, size):
        a = np.asarray(v, dtype=float)
        if a.shape != (size,):
            raise ShapeError(f"{name} must have shape ({size},), got shape {a.shape}")
        return a

    def to_bar(self, q, qd):
        """State part of (25): ``(q, qd) -> (qbar, qbar_dot)`` (barred order, each ``(n,)``)."""
        q = self._chk("q", q, self.n)
        qd = self._chk("qd", qd, self.n)
        p, dp, _ = self.cset(q[self.g])
        qb = q[self.perm].copy()
        qbd = qd[self.perm].copy()
        qb[2:] -= p
        qbd[2:] -= dp * qd[self.g]
        return qb, qbd

    def from_bar(self, qbar, qbar_dot):
        """State part of the inverse (38): ``(qbar, qbar_dot) -> (q, qd)`` (chain order)."""
        qbar = self._chk("qbar", qbar, self.n)
        qbar_dot = self._chk("qbar_dot", qbar_dot, self.n)
        p, dp, _ = self.cset(qbar[1])
        q = np.empty(self.n)
        qd = np.empty(self.n)
        q[self.perm] = qbar
        qd[self.perm] = qbar_dot
        q[self.r] += p
        qd[self.r] += dp * qbar_dot[1]
        return q, qd

    def tau_to_bar(self, q, qd, tau):
        """Input part of (25)-(26): ``tau (n-1,) -> taubar (n-1,)`` (barred order)."""
        q = self._chk("q", q, self.n)
        qd = self._chk("qd", qd, self.n)
        tau = self._chk("tau", tau, self.n - 1)
        qdd = self.chain._forward_dynamics(q, qd, tau)
        _, dp, ddp = self.cset(q[self.g])
        tb = np.empty(self.n - 1)
        tb[0] = tau[self.g - 1]
        tb[1:] = qdd[self.r] - dp * qdd[self.g] - ddp * qd[self.g] ** 2
        return tb

    # ------------------------------------------------------------------ (32)-(37)
    def spong(self, q, qd):
        """Spong's reduced model (31)-(33): ``(Dred, bred, D, b)`` with ``tau = Dred qdd_{2..n} + bred``.

        ``D`` and ``b = C qd + G`` of the full model are returned for reuse.
        """
        D = self.chain._mass_matrix(q)
        b = self.chain._bias(q, qd)
        d11 = D[0, 0]
        D12 = D[0, 1:]
        Dred = D[1:, 1:] - np.outer(D12, D12) / d11
        bred = b[1:] - D12 * (b[0] / d11)
        return Dred, bred, D, b

    def B_A(self, q, qd, Dred=None, bred=None):
        """B(q) of (35) and A(q, qd) of (36) in the barred order, shapes (n-1, n-1), (n-1,)."""
        if Dred is None:
            Dred, bred, _, _ = self.spong(q, qd)
        _, dp, ddp = self.cset(q[self.g])
        m = self.n - 1
        B = np.zeros((m, m))
        B[0] = Dred[self.g - 1, self.aperm]
        k = np.arange(1, m)
        B[k, 0] = -dp
        B[k, k] = 1.0
        A = np.empty(m)
        A[0] = -bred[self.g - 1]
        A[1:] = ddp * qd[self.g] ** 2
        return B, A

    def B(self, q):
        """B(q) of (35) (barred order, shape (n-1, n-1))."""
        q = self._chk("q", q, self.n)
        return self.B_A(q, np.zeros(self.n))[0]

    def det_B(self, q) -> float:
        """det B(q).  By the structure of (35) it equals ``Dred_gg + sum_j Dred_gj phi_j'``."""
        return float(np.linalg.det(self.B(q)))

    def tau_from_bar(self, q, qd, taubar):
        """Input part of the inverse (37): ``taubar (n-1,) -> tau (n-1,)`` at the state ``(q, qd)``."""
        q = self._chk("q", q, self.n)
        qd = self._chk("qd", qd, self.n)
        taubar = self._chk("taubar", taubar, self.n - 1)
        Dred, bred, _, _ = self.spong(q, qd)
        B, A = self.B_A(q, qd, Dred, bred)
        x = np.linalg.solve(B, taubar + A)       # (qdd_ga, qdd_r...)
        qdd = np.empty(self.n - 1)
        qdd[self.aperm] = x
        return Dred @ qdd + bred

    def forward(self, q, qd, tau):
        """The full change (25)-(26): ``(q, qd, tau) -> (qbar, qbar_dot, taubar)``."""
        qb, qbd = self.to_bar(q, qd)
        return qb, qbd, self.tau_to_bar(q, qd, tau)

    def inverse(self, qbar, qbar_dot, taubar):
        """The full inverse (37)-(38): ``(qbar, qbar_dot, taubar) -> (q, qd, tau)``."""
        q, qd = self.from_bar(qbar, qbar_dot)
        return q, qd, self.tau_from_bar(q, qd, taubar)
