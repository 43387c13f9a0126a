"""The generalized Acrobot (GA) embedded in the n-link (Theorem 2).

Two independent constructions, both evaluated on the constraint manifold
``q = q(qbar) = (qbar1, qbar2 at the GA joint, phi_j(qbar2) at the constraint joints)``,
``qd = Jphi qbar_dot`` with ``Jphi = dq/dqbar`` (n x 2):

* the paper's (41)-(43), (48) (:meth:`GeneralizedAcrobot.paper_matrices`), with the
  blocks ``a = (1, ga)``, ``r`` of (39)-(40):

      Dbar = Da + [0, Dar phi'],   Cbar = Ca + [0, Car phi'] + [0, Dar phi'' qbar2_dot],
      Gbar = Ga

  (the bracket adds to the second column).  Its second row belongs to the equation whose input
  is ``taubar_2 = tau_ga`` (44); the matrix is not symmetric in general (docs/paper_notes.md §7).
* the reduced Lagrangian of Remark 2, (52) (:meth:`GeneralizedAcrobot.lagrangian_matrices`):

      D_L = Jphi^T D Jphi,   C_L = Christoffel matrix of D_L,   G_L = Jphi^T G = dV_L/dqbar.

  Its second row is the equation with input ``tau_ga + sum_j phi_j' tau_j``.

The two agree in the first row (``dbar11 = d11``, ``dbar12 = d_{1,ga} + sum_j d_{1j} phi_j'``,
the first rows of C and G), which is all that the partial linearization (53)-(62) uses, and
differ in the second row.  Never mix the two second rows.

:class:`ManifoldFunctions` is the fast path for the first row and the gravity term
``Gbar1(qbar) = G_1(q(qbar)) = M g x_com`` with its gradient and Hessian, in closed form from
the absolute angles ``theta_a = qbar1 + psi_a(qbar2)``:

    d11 = 1^T M 1,   d12 = 1^T M psi',   M_ab = P_ab cos(psi_a - psi_b) + delta_ab J_a,
    Gbar1 = -g sum_a s_a sin(qbar1 + psi_a)

(``P``, ``s`` as in :mod:`plant_fmu.mechanics`), with ``psi'``, ``psi''`` the cumulative sums of
``dq/dqbar2`` and ``d2q/dqbar2^2``.
"""
from __future__ import annotations

import math
from itertools import accumulate

import numpy as np

from .coordinates import GACoordinates

__all__ = ["GeneralizedAcrobot", "ManifoldFunctions"]


class ManifoldFunctions:
    """Fast first-row GA quantities on the constraint manifold (no validation).

    Parameters
    ----------
    coords : GACoordinates
    """

    def __init__(self, coords: GACoordinates):
        self.coords = coords
        ch = coords.chain
        self.P = ch._d.P
        self.s = ch._d.s
        self.Jd = ch.J
        self.grav = ch.g
        self.n = ch.n
        self.g_idx = coords.g
        self.r_idx = coords.r
        self.cset = coords.cset
        self._gs = self.grav * self.s
        self._g = int(self.g_idx)
        self._r = [int(j) for j in self.r_idx]
        self._Pl = self.P.tolist()
        self._Jl = np.asarray(self.Jd, dtype=float).tolist()
        self._gsl = self._gs.tolist()

    def _psi(self, h):
        # cumulative sums along the chain, left to right on plain floats (what np.cumsum
        # does along a row: identical values, less per-call overhead)
        p, dp, ddp = self.cset.lists(h)
        n = self.n
        rows = ([0.0] * n, [0.0] * n, [0.0] * n)
        rows[0][self._g] = h
        rows[1][self._g] = 1.0
        for k, j in enumerate(self._r):
            rows[0][j] = p[k]
            rows[1][j] = dp[k]
            rows[2][j] = ddp[k]
        return tuple(np.array(list(accumulate(row))) for row in rows)

    def inertia_row(self, h):
        """``(d11, d12, d11', d12')`` at ``qbar2 = h`` (primes: d/dqbar2)."""
        psi, dpsi, ddpsi = self._psi(h)
        diff = psi[:, None] - psi[None, :]
        Pc = self.P * np.cos(diff)
        M = Pc.copy()
        M[np.diag_indices(self.n)] += self.Jd
        dM = -self.P * np.sin(diff) * (dpsi[:, None] - dpsi[None, :])
        colM = M.sum(axis=0)
        coldM = dM.sum(axis=0)
        d11 = colM.sum()
        d12 = colM @ dpsi
        d11p = coldM.sum()
        d12p = coldM @ dpsi + colM @ ddpsi
        return d11, d12, d11p, d12p

    def first_row(self, q1, h):
        """``(d11, d12, Gbar1, grad Gbar1 (2,))`` at ``qbar = (q1, h)`` in one pass (on plain
        floats via :meth:`all_terms_list`; equal to :meth:`first_row_numpy` to rounding)."""
        _, _, _, d11, d12, G1, (g0, g1), _ = self.all_terms_list(q1, h)
        return d11, d12, G1, np.array([g0, g1])

    def first_row_numpy(self, q1, h):
        """The vectorized form of :meth:`first_row` (reference)."""
        psi, dpsi, _ = self._psi(h)
        colM = np.cos(psi[:, None] - psi[None, :]).__imul__(self.P).sum(axis=0) + self.Jd
        th = q1 + psi
        Cc = self._gs * np.cos(th)
        return (colM.sum(), colM @ dpsi, -(self._gs @ np.sin(th)),
                np.array([-Cc.sum(), -Cc @ dpsi]))

    def all_terms(self, q1, h):
        """Everything the control law needs at ``qbar = (q1, h)`` with one constraint evaluation:
        ``(phi, dphi, ddphi, d11, d12, Gbar1, grad (2,), Hess (2, 2))``."""
        p, dp, ddp = self.cset(h)
        z = np.zeros((3, self.n))
        z[0, self.g_idx] = h
        z[1, self.g_idx] = 1.0
        z[0, self.r_idx] = p
        z[1, self.r_idx] = dp
        z[2, self.r_idx] = ddp
        np.cumsum(z, axis=1, out=z)
        psi, dpsi, ddpsi = z
        colM = np.cos(psi[:, None] - psi[None, :]).__imul__(self.P).sum(axis=0) + self.Jd
        th = q1 + psi
        S = self._gs * np.sin(th)
        Cc = self._gs * np.cos(th)
        sS = S.sum()
        Sd = S @ dpsi
        Cd = Cc @ dpsi
        H = np.array([[sS, Sd], [Sd, S @ (dpsi * dpsi) - Cc @ ddpsi]])
        return (p, dp, ddp, colM.sum(), colM @ dpsi, -sS, np.array([-Cc.sum(), -Cd]), H)

    def all_terms_list(self, q1, h):
        """:meth:`all_terms` on plain floats (the controller's per-step path): the same
        quantities, ``cos(psi_a - psi_b)`` by the angle-difference identity; equal to
        :meth:`all_terms` to rounding.  Returns ``(phi, dphi, ddphi)`` as lists and
        ``d11, d12, Gbar1, (dG1/dqbar1, dG1/dqbar2), (H11, H12, H22)`` as floats."""
        p, dp, ddp = self.cset.lists(h)
        n = self.n
        psi = [0.0] * n
        dpsi = [0.0] * n
        ddpsi = [0.0] * n
        psi[self._g] = h
        dpsi[self._g] = 1.0
        for k, j in enumerate(self._r):
            psi[j] = p[k]
            dpsi[j] = dp[k]
            ddpsi[j] = ddp[k]
        a = b = c = 0.0
        for j in range(n):
            a += psi[j]
            b += dpsi[j]
            c += ddpsi[j]
            psi[j], dpsi[j], ddpsi[j] = a, b, c
        sp = [math.sin(v) for v in psi]
        cp = [math.cos(v) for v in psi]
        P, J, gs = self._Pl, self._Jl, self._gsl
        d11 = d12 = 0.0
        for bb in range(n):
            sb, cb = sp[bb], cp[bb]
            col = J[bb]
            Pb = P[bb]
            for aa in range(n):
                col += Pb[aa] * (cp[aa] * cb + sp[aa] * sb)
            d11 += col
            d12 += col * dpsi[bb]
        sS = Sd = Sdd = cS = Cd = Cdd = 0.0
        for j in range(n):
            th = q1 + psi[j]
            Sj = gs[j] * math.sin(th)
            Cj = gs[j] * math.cos(th)
            sS += Sj
            Sd += Sj * dpsi[j]
            Sdd += Sj * dpsi[j] * dpsi[j]
            cS += Cj
            Cd += Cj * dpsi[j]
            Cdd += Cj * ddpsi[j]
        return p, dp, ddp, d11, d12, -sS, (-cS, -Cd), (sS, Sd, Sdd - Cdd)

    def d11_d12(self, h):
        """``(d11, d12)`` at ``qbar2 = h``."""
        psi, dpsi, _ = self._psi(h)
        M = self.P * np.cos(psi[:, None] - psi[None, :])
        M[np.diag_indices(self.n)] += self.Jd
        colM = M.sum(axis=0)
        return colM.sum(), colM @ dpsi

    def gravity1(self, q1, h, hessian=False):
        """``Gbar1`` and its gradient (2,) w.r.t. ``(qbar1, qbar2)``; with ``hessian=True`` also
        the Hessian (2, 2)."""
        psi, dpsi, ddpsi = self._psi(h)
        th = q1 + psi
        gs = self.grav * self.s
        S = gs * np.sin(th)
        Cc = gs * np.cos(th)
        G1 = -S.sum()
        grad = np.array([-Cc.sum(), -Cc @ dpsi])
        if not hessian:
            return G1, grad
        H = np.empty((2, 2))
        H[0, 0] = S.sum()
        H[0, 1] = H[1, 0] = S @ dpsi
        H[1, 1] = S @ (dpsi * dpsi) - Cc @ ddpsi
        return G1, grad, H


class GeneralizedAcrobot:
    """The GA of Theorem 2 for given coordinates (validated, allocation-heavy reference
    implementation; the controller's hot path uses :class:`ManifoldFunctions`).

    Parameters
    ----------
    coords : GACoordinates
    """

    def __init__(self, coords: GACoordinates):
        self.coords = coords
        self.chain = coords.chain
        self.a = np.array([0, coords.g])
        self.r = coords.r
        self.fast = ManifoldFunctions(coords)

    def _manifold_state(self, qbar, qbar_dot):
        qbar = np.asarray(qbar, dtype=float).reshape(2)
        qbar_dot = np.asarray(qbar_dot, dtype=float).reshape(2)
        q, qd = self.coords.embed(qbar[0], qbar[1], qbar_dot[0], qbar_dot[1])
        return qbar, qbar_dot, q, qd

    def paper_matrices(self, qbar, qbar_dot):
        """``(Dbar, Cbar, Gbar)`` of (41)-(43), (48) at ``qbar = (qbar1, qbar2)``,
        ``qbar_dot`` (2,), on the manifold.  Shapes (2, 2), (2, 2), (2,)."""
        qbar, qbar_dot, q, qd = self._manifold_state(qbar, qbar_dot)
        _, dp, ddp = self.coords.phi(qbar[1])
        D = self.chain.mass_matrix(q)
        C = self.chain.coriolis_matrix(q, qd)
        G = self.chain.gravity(q)
        a, r = self.a, self.r
        Dbar = D[np.ix_(a, a)].copy()
        Cbar = C[np.ix_(a, a)].copy()
        Dar = D[np.ix_(a, r)]
        Car = C[np.ix_(a, r)]
        Dbar[:, 1] += Dar @ dp
        Cbar[:, 1] += Car @ dp + Dar @ ddp * qbar_dot[1]
        return Dbar, Cbar, G[a].copy()

    def lagrangian_matrices(self, qbar, qbar_dot):
        """``(D_L, C_L, G_L)`` of the reduced Lagrangian (52): ``D_L = Jphi^T D Jphi``,
        ``C_L`` its Christoffel matrix, ``G_L = Jphi^T G``.  Shapes (2, 2), (2, 2), (2,)."""
        qbar, qbar_dot, q, qd = self._manifold_state(qbar, qbar_dot)
        Jp, dJ = self.coords.constraint_jacobian(qbar[1])
        D = self.chain.mass_matrix(q)
        dD = self.chain.mass_matrix_gradient(q)        # dD[k] = dD/dq_k
        G = self.chain.gravity(q)
        DL = Jp.T @ D @ Jp
        dD_dh = np.tensordot(Jp[:, 1], dD, axes=1)     # dD/dqbar2 along the manifold
        dDL = [np.zeros((2, 2)), dJ.T @ D @ Jp + Jp.T @ dD_dh @ Jp + Jp.T @ D @ dJ]
        CL = np.zeros((2, 2))
        for k in range(2):
            for j in range(2):
                CL[k, j] = 0.5 * sum((dDL[i][k, j] + dDL[j][k, i] - dDL[k][i, j]) * qbar_dot[i]
                                     for i in range(2))
        return DL, CL, Jp.T @ G

    def lagrangian_potential(self, qbar):
        """``V_L(qbar) = V(q(qbar))`` [J]."""
        q, _ = self.coords.embed(qbar[0], qbar[1])
        return self.chain.potential_energy(q)

    def paper_acceleration(self, qbar, qbar_dot, taubar2):
        """``qbar_ddot`` of the GA (23) with the paper's matrices and input ``(0, taubar2)``."""
        Dbar, Cbar, Gbar = self.paper_matrices(qbar, qbar_dot)
        return np.linalg.solve(Dbar, np.array([0.0, taubar2]) - Cbar @ np.asarray(qbar_dot) - Gbar)
