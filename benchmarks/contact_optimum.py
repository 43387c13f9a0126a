"""How close is the default law to the best motion a floor allows? The LQR's own cost under the friction cone.

Run: ``python benchmarks/contact_optimum.py [--scale 2 4] [--mu 0.55 0.8] [--iters 25]``

For the default 4-link step (h = 1 ms, T = 0.5 s, the controller's model as the plant, Gauss-Seidel
sample and hold) from ``--scale`` times the default perturbation, two motions are compared:

* **the default law**: the sampled-data LQR with its contact bound at friction ratio ``mu``
  (``controller_fmu.sampled.ContactBound(mu)``; the library loop equals the FMUs);
* **the constrained optimum**: the same cost the LQR minimizes (``sum_k (h/T)(dx' Q dx + r w^2) +
  dx_N' Q_N dx_N``, the default weights; ``--terminal`` weighs the end more) minimized over the virtual
  input sequence ``w_0..w_{N-1}``
  of the same torque map on the nonlinear sampled model (``plant_fmu.integrate.step``), subject to
  the same cone at every grid point (``F_y >= normal_min``, ``|F_x| <= mu F_y``, the force at the
  start of each period): sequential quadratic programming, each step the problem linearized along
  the current motion (``controller_fmu.sampled.inner_linearization``, ``plant_linearization``, the
  zero-order hold by ``expm``; the force by ``plant_fmu.contact.ground_force_derivatives``), the
  quadratic program solved by a primal-dual interior point method whose Newton steps are Riccati
  recursions, the new motion rolled out on the nonlinear model with the QP's feedback around the
  QP's plan, a backtracking line search on cost + 10 x the largest cone violation [N] (times
  ``--terminal / 300`` with ``--terminal``).

The optimum starts from the default law's motion and only accepts improvements, so it is a local
optimum (at least as good as the law): it bounds from above what the cone costs in tracking
for this structure (the constraint joints by their PD, the GA joint's ``w`` free).  Nothing is
asserted; the figures are printed (mean forces over each period as the plant reports them).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np
from scipy.linalg import expm


# ---------------------------------------------------------------------------- the QP
def _lq_backward(A, B, H, HN):
    """Riccati matrices of ``min sum 1/2 y'H y + 1/2 x_N' HN x_N``, ``x+ = A x + B w`` (one input)."""
    N, nx, _ = B.shape
    P = HN.copy()
    K = np.empty((N, 1, nx))
    L = np.empty((N, 1, nx))
    Si = np.empty((N, 1, 1))
    for k in range(N - 1, -1, -1):
        Ak, Bk, Hk = A[k], B[k], H[k]
        PB = P @ Bk
        S = Hk[nx:, nx:] + Bk.T @ PB
        Lk = Hk[:nx, nx:].T + PB.T @ Ak
        Sik = np.linalg.inv(S)
        Kk = Sik @ Lk
        P = Hk[:nx, :nx] + Ak.T @ P @ Ak - Lk.T @ Kk
        P = 0.5 * (P + P.T)
        K[k], L[k], Si[k] = Kk, Lk, Sik
    return K, L, Si


def _lq_solve(A, B, K, L, Si, g, gN):
    """The Newton step ``dy`` (N, nx+1) and ``dx_N`` for stage gradients ``g`` and terminal ``gN``."""
    N, nx, _ = B.shape
    p = gN.copy()
    kf = np.empty((N, 1))
    for k in range(N - 1, -1, -1):
        kf[k] = Si[k] @ (g[k, nx:] + B[k].T @ p)
        p = g[k, :nx] + A[k].T @ p - L[k].T @ kf[k]
    dx = np.zeros(nx)
    dy = np.empty((N, nx + 1))
    for k in range(N):
        dw = -K[k] @ dx - kf[k]
        dy[k, :nx], dy[k, nx:] = dx, dw
        dx = A[k] @ dx + B[k] @ dw
    return dy, dx


def solve_qp(A, B, c, H, HN, G, g0, y0, tol=1e-7, maxit=80):
    """``min sum_k 1/2 y_k' H_k y_k + 1/2 x_N' HN x_N`` over ``y_k = (x_k, w_k)`` with
    ``x_{k+1} = A_k x_k + B_k w_k + c_k`` and ``G_k y_k + g0_k <= 0``, from the dynamically feasible
    ``y0`` (its ``x_0`` is kept): Mehrotra's predictor-corrector, Newton steps by Riccati.
    Returns ``(y, x_N, feedback gains K (N, 1, nx), iterations)``."""
    N, nx, _ = B.shape
    y = y0.copy()
    xN = A[-1] @ y[-1, :nx] + B[-1] @ y[-1, nx:] + c[-1]
    s = np.maximum(-(np.einsum("kij,kj->ki", G, y) + g0), 1.0)
    lam = np.ones_like(s)

    def step_to_boundary(v, dv):
        neg = dv < 0
        return min(1.0, float(np.min(-v[neg] / dv[neg]))) if neg.any() else 1.0

    K = None
    for it in range(maxit):
        r_p = np.einsum("kij,kj->ki", G, y) + g0 + s
        mu = float(np.mean(lam * s))
        if mu < tol and np.max(np.abs(r_p)) < 1e-7:
            break
        grad, gN = np.einsum("kij,kj->ki", H, y), HN @ xN
        K, L, Si = _lq_backward(A, B, H + np.einsum("kci,kc,kcj->kij", G, lam / s, G), HN)

        def newton(r_c):
            g = grad + np.einsum("kci,kc->ki", G, lam + (lam * r_p - r_c) / s)
            dy, dxN = _lq_solve(A, B, K, L, Si, g, gN)
            ds = -r_p - np.einsum("kij,kj->ki", G, dy)
            return dy, dxN, ds, (-r_c - lam * ds) / s

        dy, dxN, ds, dl = newton(lam * s)
        a = min(step_to_boundary(s, ds), step_to_boundary(lam, dl))
        sigma = (float(np.mean((s + a * ds) * (lam + a * dl))) / mu) ** 3
        dy, dxN, ds, dl = newton(lam * s + ds * dl - sigma * mu)
        a = 0.99 * min(step_to_boundary(s, ds), step_to_boundary(lam, dl))
        y, xN, s, lam = y + a * dy, xN + a * dxN, s + a * ds, lam + a * dl
    return y, xN, K, it


# ---------------------------------------------------------------------------- the nonlinear problem
class Problem:
    def __init__(self, lqr, mu: float, normal_min: float, weights=None):
        self.lqr, self.ctrl = lqr, lqr.ctrl
        self.n, self.N, self.tg, self.Xr = lqr.n, lqr.N, lqr.t_grid, lqr.x_ref
        self.mu, self.fmin = mu, normal_min
        Q, r, QN = (weights or lqr.weights).matrices(self.n)
        self.a = np.diff(self.tg) / lqr.T
        self.Q, self.r, self.QN = Q, r, QN
        nx = 2 * self.n
        H = np.zeros((self.N, nx + 1, nx + 1))
        H[:, :nx, :nx] = 2.0 * self.a[:, None, None] * Q
        H[:, nx, nx] = 2.0 * self.a * r
        self.H, self.HN = H, 2.0 * QN

    def cost(self, X, W):
        d = X - self.Xr
        N = self.N
        return float(np.sum(self.a * np.einsum("ki,ij,kj->k", d[:N], self.Q, d[:N])) + np.sum(self.a * self.r * W ** 2)
                     + d[N] @ self.QN @ d[N])

    def violation(self, F):
        return float(max(0.0, np.max(self.fmin - F[:, 1]), np.max(np.abs(F[:, 0]) - self.mu * F[:, 1])))

    def rollout(self, x0, Xp, Wp, K):
        """The nonlinear sampled loop with ``w_k = Wp_k - K_k (x_k - Xp_k)``: (X, W, F at t_k)."""
        from plant_fmu.contact import ground_force
        from plant_fmu.integrate import step
        ctrl, n, N = self.ctrl, self.n, self.N
        X, W, F = np.empty((N + 1, 2 * n)), np.empty(N), np.empty((N, 2))
        X[0] = x0
        for k in range(N):
            W[k] = Wp[k] - K[k] @ (X[k] - Xp[k])
            tau = ctrl._evaluate(self.tg[k], X[k, :n], X[k, n:], w=float(W[k])).tau
            F[k] = ground_force(ctrl.chain, X[k, :n], X[k, n:], tau)
            q1, qd1 = step(ctrl.chain, X[k, :n], X[k, n:], tau, self.tg[k + 1] - self.tg[k])
            X[k + 1, :n], X[k + 1, n:] = q1, qd1
            if not np.all(np.isfinite(X[k + 1])) or np.abs(X[k + 1]).max() > 1e3:
                return None
        return X, W, F

    def linearize(self, X, W):
        """One-sample maps ``(A, B)`` of the torque map with ``w`` and the plant (held torque, the
        plant linearized at the period's start) and the force ``F + C dx + D dw`` at ``t_k``."""
        from controller_fmu.sampled import inner_linearization, plant_linearization
        from plant_fmu.contact import ground_force_derivatives
        ctrl, n, N = self.ctrl, self.n, self.N
        Ac, Bc = np.empty((N, 2 * n, 2 * n)), np.empty((N, 2 * n, n - 1))
        Kx, Kw = np.empty((N, n - 1, 2 * n)), np.empty((N, n - 1))
        C, D, F = np.empty((N, 2, 2 * n)), np.empty((N, 2)), np.empty((N, 2))
        for k in range(N):
            q, qd = X[k, :n], X[k, n:]
            _, qdd, dx, dw, pl = inner_linearization(ctrl, self.tg[k], q, qd, float(W[k]))
            Ac[k], Bc[k] = plant_linearization(*pl)
            Kx[k], Kw[k] = dx, dw
            Fk, Fq, Fqd, Fqdd = ground_force_derivatives(ctrl.chain, q, qd, qdd)
            F[k] = Fk
            C[k] = np.hstack([Fq, Fqd]) + Fqdd @ (Ac[k][n:] + Bc[k][n:] @ dx)
            D[k] = Fqdd @ (Bc[k][n:] @ dw)
        hk = np.diff(self.tg)
        big = np.zeros((N, 3 * n - 1, 3 * n - 1))
        big[:, :2 * n, :2 * n] = hk[:, None, None] * Ac
        big[:, :2 * n, 2 * n:] = hk[:, None, None] * Bc
        E = expm(big)
        Phi, Gam = E[:, :2 * n, :2 * n], E[:, :2 * n, 2 * n:]
        A = Phi + Gam @ Kx
        B = np.einsum("kij,kj->ki", Gam, Kw)[:, :, None]
        return A, B, C, D, F

    def optimize(self, x0, X, W, iters=25, penalty=10.0, log=None):
        N, nx, mu, fmin = self.N, 2 * self.n, self.mu, self.fmin
        res = self.rollout(x0, X, W, np.zeros((N, nx)))
        X, W, F = res
        merit = self.cost(X, W) + penalty * self.violation(F)
        for it in range(iters):
            A, B, C, D, F0 = self.linearize(X, W)
            dX = X - self.Xr
            c = dX[1:] - np.einsum("kij,kj->ki", A, dX[:N]) - B[:, :, 0] * W[:, None]
            Cx = np.concatenate([C, D[:, :, None]], axis=2)
            G = np.stack([-Cx[:, 1], Cx[:, 0] - mu * Cx[:, 1], -Cx[:, 0] - mu * Cx[:, 1]], axis=1)
            gb = np.stack([fmin - F0[:, 1], F0[:, 0] - mu * F0[:, 1], -F0[:, 0] - mu * F0[:, 1]], axis=1)
            yb = np.concatenate([dX[:N], W[:, None]], axis=1)
            y, xN, K, qp_it = solve_qp(A, B, c, self.H, self.HN, G, gb - np.einsum("kij,kj->ki", G, yb), yb)
            Xs = np.vstack([y[:, :nx], xN[None]]) + self.Xr
            Ws = y[:, nx]
            alpha, accepted = 1.0, None
            while alpha > 1e-3:
                cand = self.rollout(x0, X + alpha * (Xs - X), W + alpha * (Ws - W), K[:, 0, :])
                if cand is not None:
                    m = self.cost(cand[0], cand[1]) + penalty * self.violation(cand[2])
                    if m < merit - 1e-9 * abs(merit):
                        accepted = (cand, m)
                        break
                alpha *= 0.5
            if accepted is None:
                break
            (X, W, F), merit = accepted
            if log:
                log(f"    SQP {it + 1}: step {alpha:.3g}, cost {self.cost(X, W):.5g}, largest cone violation "
                    f"{self.violation(F):.3g} N, |q - q_ref| at T {self.err_T(X) * 1e3:.2f} mrad ({qp_it} QP iterations)")
        return X, W, F

    def err_T(self, X):
        return float(np.max(np.abs(X[self.N, :self.n] - self.Xr[self.N, :self.n])))


def mean_figures(chain, X, h):
    from plant_fmu.contact import mean_ground_force
    n = chain.n
    F = np.array([mean_ground_force(chain, X[k, :n], X[k, n:], X[k + 1, :n], X[k + 1, n:], h)
                  for k in range(len(X) - 1)])
    return float(F[:, 1].min()), float(np.max(np.abs(F[:, 0]) / F[:, 1])) if F[:, 1].min() > 0 else float("inf")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, nargs="+", default=[2.0, 4.0], help="times the default perturbation")
    ap.add_argument("--mu", type=float, nargs="+", default=[0.55, 0.8], help="friction ratios of the cone")
    ap.add_argument("--iters", type=int, default=25, help="SQP iterations at most (default 25)")
    ap.add_argument("--terminal", type=float, default=None,
                    help="terminal weight factor of the optimum's cost only (default: the law's, 300); a large "
                         "one asks for the least error at T the cone allows")
    args = ap.parse_args(argv)
    from controller_fmu.closed_loop import simulate
    from controller_fmu.runtime import default_parameters, design_controller
    from controller_fmu.sampled import ContactBound, SampledLQR
    base = design_controller(default_parameters(4), 4)
    h, ctrl = base.h, base.ctrl
    pert = np.array([0.005, 0.005, -0.005, 0.005])
    print(f"default 4-link step, h = {h:g} s, the model as the plant; cost = the LQR's (weights {base.weights})"
          + ("" if args.terminal is None else f"; the optimum's terminal factor {args.terminal:g}"))
    rows = []
    for scale in args.scale:
        for mu in args.mu:
            t0 = time.perf_counter()
            law = SampledLQR(ctrl, h, base.weights, contact=ContactBound(mu=mu, normal_min=base.contact.normal_min))
            weights = None if args.terminal is None else dataclasses.replace(base.weights, terminal=args.terminal)
            prob = Problem(law, mu, law.contact.normal_min, weights)
            q0, qd0 = ctrl.reference(0.0)
            q0 = q0 + scale * pert
            r = simulate(law, ctrl.chain, q0, qd0, ctrl.T, h)
            X = np.hstack([r.q, r.qd])[:prob.N + 1]
            W = np.array([o for o in _ws(law, prob, X)])
            print(f"{scale:g} x perturbation, cone mu = {mu:g}:", flush=True)
            law_fig = (prob.cost(X, W), prob.err_T(X), *mean_figures(ctrl.chain, X, h))
            # the penalty on the cone violation grows with the cost's scale (the terminal factor)
            penalty = 10.0 * (1.0 if args.terminal is None else max(1.0, args.terminal / base.weights.terminal))
            Xo, Wo, Fo = prob.optimize(X[0], X, W, args.iters, penalty, log=lambda s: print(s, flush=True))
            opt_fig = (prob.cost(Xo, Wo), prob.err_T(Xo), *mean_figures(ctrl.chain, Xo, h))
            rows.append((scale, mu, law_fig, opt_fig, float(np.max(np.abs(Xo[:, :4] - prob.Xr[:, :4]))),
                         time.perf_counter() - t0))
    print()
    print(f"{'pert':>5} {'mu':>5}  {'law: cost':>10} {'err@T [mrad]':>12} {'min grf_y':>9} {'max ratio':>9}  "
          f"{'optimum: cost':>13} {'err@T [mrad]':>12} {'min grf_y':>9} {'max ratio':>9} {'run max [rad]':>13} {'time [s]':>8}")
    for scale, mu, lf, of, runmax, wall in rows:
        print(f"{scale:>4g}x {mu:>5g}  {lf[0]:>10.4g} {lf[1] * 1e3:>12.2f} {lf[2]:>9.1f} {lf[3]:>9.3f}  "
              f"{of[0]:>13.4g} {of[1] * 1e3:>12.2f} {of[2]:>9.1f} {of[3]:>9.3f} {runmax:>13.3f} {wall:>8.0f}")
    print("(grf: mean over each period, as the plant FMU reports it; the cone is imposed at the start of each period)")
    return 0


def _ws(law, prob, X):
    n = prob.n
    for k in range(prob.N):
        yield law._evaluate(prob.tg[k], X[k, :n], X[k, n:]).w


if __name__ == "__main__":
    sys.exit(main())
