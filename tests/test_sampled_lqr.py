"""The sampled-data LQR outer law (controller_fmu.sampled): its linearizations, its Riccati recursion,
its robustness through the FMUs, and its parameters.

Independent checks: central finite differences of the nonlinear maps (the design uses closed-form
derivatives), python-control's ``dlqr`` (the recursion's fixed point), a brute-force least-squares
solution of a small finite-horizon problem (the affine term), and the library's closed loop against
the FMUs run by the orchestrator in subprocesses.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from controller_fmu.closed_loop import simulate
from controller_fmu.runtime import (ControllerCore, ParameterError, default_parameters, design_controller,
                                    validate_parameters)
from controller_fmu.reference import DesignError
from controller_fmu.sampled import (LQRWeights, SampledLQR, error_jacobian, inner_linearization,
                                    plant_linearization, riccati)
from controller_fmu.scenarios import scenario
from plant_fmu.integrate import step
from plant_fmu.mechanics import LinkChain

PY = sys.executable


@pytest.fixture(scope="module")
def ctrl4():
    return scenario(4).controller()


@pytest.fixture(scope="module")
def lqr4(ctrl4):
    return SampledLQR(ctrl4, 1e-3)


def _fd(f, x, eps=1e-6):
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((np.asarray(f(x + d)) - np.asarray(f(x - d))) / (2 * eps))
    return np.array(cols).T


# ------------------------------------------------------------------ linearizations (closed forms)

@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_inverse_dynamics_derivatives_match_finite_differences(n):
    rng = np.random.default_rng(n)
    ch = LinkChain(rng.uniform(1, 3, n), rng.uniform(0.3, 1, n), rng.uniform(0.1, 0.3, n), rng.uniform(0.01, 0.1, n))
    q, qd, qdd = rng.normal(size=(3, n))
    Jq, Jqd = ch.inverse_dynamics_derivatives(q, qd, qdd)
    Fq = _fd(lambda v: ch.inverse_dynamics(v, qd, qdd), q)
    Fqd = _fd(lambda v: ch.inverse_dynamics(q, v, qdd), qd)
    # central differences with eps = 1e-6: truncation ~1e-12, rounding ~1e-10 relative
    assert np.abs(Jq - Fq).max() <= 1e-8 * max(1.0, np.abs(Fq).max())
    assert np.abs(Jqd - Fqd).max() <= 1e-8 * max(1.0, np.abs(Fqd).max())


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_torque_map_and_its_derivatives_match_the_controller(n):
    """inner_linearization's tau equals the controller's own torque map for the given w; its
    d tau/d(q, qd) and d tau/dw equal central differences of that map; the plant's linearization
    equals differences of the forward dynamics."""
    sc = scenario(n)
    ctrl = sc.controller()
    rng = np.random.default_rng(10 + n)
    t = 0.21
    qr, qdr = ctrl.reference(t)
    q = qr + 0.01 * rng.normal(size=n)
    qd = qdr + 0.05 * rng.normal(size=n)
    w = 30.0
    tau, qdd, dx, dw, pl = inner_linearization(ctrl, t, q, qd, w)
    np.testing.assert_allclose(tau, ctrl._evaluate(t, q, qd, w).tau, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(qdd, ctrl.chain.forward_dynamics(q, qd, tau), rtol=1e-10, atol=1e-9)
    x = np.concatenate([q, qd])
    F = _fd(lambda v: ctrl._evaluate(t, v[:n], v[n:], w).tau, x)
    assert np.abs(F - dx).max() <= 1e-7 * max(1.0, np.abs(F).max())
    Fw = (ctrl._evaluate(t, q, qd, w + 1e-3).tau - ctrl._evaluate(t, q, qd, w - 1e-3).tau) / 2e-3
    np.testing.assert_allclose(dw, Fw, rtol=1e-8, atol=1e-12)        # tau is affine in w
    A, B = plant_linearization(*pl)
    Fa = _fd(lambda v: np.concatenate([v[n:], ctrl.chain.forward_dynamics(v[:n], v[n:], tau)]), x)
    assert np.abs(A - Fa).max() <= 1e-7 * np.abs(Fa).max()
    Fb = _fd(lambda u: np.concatenate([qd, ctrl.chain.forward_dynamics(q, qd, u)]), tau)
    assert np.abs(B - Fb).max() <= 1e-7 * np.abs(Fb).max()


def test_error_coordinates_jacobian(ctrl4):
    """P = dz/dx of z = (e, rho, rhod) against differences of the controller's own e, rho, rhod."""
    n = 4
    co = ctrl4.coords
    t = 0.3
    qr, qdr = ctrl4.reference(t)

    def z(x):
        q, qd = x[:n], x[n:]
        e = ctrl4._evaluate(t, q, qd, 0.0).e
        p, dp, _ = co.cset(q[co.g])
        return np.concatenate([e, q[co.r] - p, qd[co.r] - dp * qd[co.g]])

    x = np.concatenate([qr, qdr]) + 0.003
    F = _fd(z, x)
    assert np.abs(error_jacobian(ctrl4, x[:n], x[n:]) - F).max() <= 1e-7 * np.abs(F).max()


def test_one_sample_map_is_second_order_accurate(lqr4, ctrl4):
    """The K_k-closed loop of the linear model against the nonlinear one-sample map (the law, the torque map,
    one ZOH period of the model): the residual shrinks with the square of the error."""
    n = 4
    rng = np.random.default_rng(3)
    d0 = rng.normal(size=2 * n)
    for k in (0, 137, 320, 499):
        t, xr = lqr4.t_grid[k], lqr4.x_ref[k]
        res = []
        for eps in (4e-3, 1e-3, 2.5e-4):
            dx = eps * d0
            out = lqr4._evaluate(t, xr[:n] + dx[:n], xr[n:] + dx[n:])
            q1, qd1 = step(ctrl4.chain, xr[:n] + dx[:n], xr[n:] + dx[n:], out.tau, float(lqr4.t_grid[k + 1] - t))
            nonlin = np.concatenate([q1, qd1]) - lqr4.x_ref[k + 1]
            A_cl = lqr4.A_cl_model[k] - np.outer(lqr4.B_model[k], lqr4.K[k])
            lin = A_cl @ dx - lqr4.B_model[k] * lqr4.kff[k] + lqr4.c[k]
            res.append(np.abs(nonlin - lin).max())
        # quadratic: each quartering of the error divides the residual by ~16 (>= 10 allowed)
        assert res[0] / res[1] >= 10 and res[1] / res[2] >= 10, (k, res)
        assert res[2] <= 1e-5


def test_joint_space_and_error_coordinate_laws_agree_to_first_order(lqr4):
    n = 4
    k = 200
    t, xr = lqr4.t_grid[k], lqr4.x_ref[k]
    d = np.linspace(-1, 1, 2 * n)
    for eps in (1e-4, 1e-5):
        x = xr + eps * d
        w_z = lqr4._evaluate(t, x[:n], x[n:]).w
        w_x = lqr4.w_joint_space(t, x[:n], x[n:])
        dev = abs(w_z - w_x)
        assert dev <= 1e3 * eps ** 2 * np.abs(lqr4.K[k]).max() + 1e-9, (eps, dev)


# ------------------------------------------------------------------ the Riccati recursion

def test_riccati_converges_to_dlqr_on_a_time_invariant_system():
    """On x+ = A x + B w the recursion's fixed point (long horizon, start of the horizon) is the
    infinite-horizon discrete LQR of python-control."""
    control = pytest.importorskip("control")
    rng = np.random.default_rng(5)
    m = 4
    A = np.eye(m) + 0.05 * rng.normal(size=(m, m))
    B = rng.normal(size=m)
    Q = np.diag(rng.uniform(0.5, 2, m))
    r = 0.7
    N = 3000
    a = np.full(N, 0.3)            # a constant running weight scales Q and r alike: the same gains
    K, kff, P0 = riccati(np.repeat(A[None], N, 0), np.repeat(B[None], N, 0), np.zeros((N, m)), Q, r,
                         5 * Q, a)
    Kd, Sd, _ = control.dlqr(A, B[:, None], Q, r)
    np.testing.assert_allclose(K[0], np.asarray(Kd).ravel(), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(P0 / 0.3, Sd, rtol=1e-9)
    assert np.all(kff == 0.0)


def test_riccati_with_affine_term_is_the_least_squares_optimum():
    """A small time-varying problem with an affine term: the recursion's inputs from x0 equal the
    minimizer of the stacked quadratic cost."""
    rng = np.random.default_rng(8)
    m, N = 3, 12
    A = np.eye(m) + 0.2 * rng.normal(size=(N, m, m))
    B = rng.normal(size=(N, m))
    c = 0.1 * rng.normal(size=(N, m))
    Q = np.diag([1.0, 2.0, 0.5])
    QN = 7 * Q
    r = 0.3
    a = rng.uniform(0.5, 1.5, N)
    x0 = rng.normal(size=m)
    K, kff, _ = riccati(A, B, c, Q, r, QN, a)
    x, w_rec = x0.copy(), []
    for k in range(N):
        w = -K[k] @ x - kff[k]
        w_rec.append(w)
        x = A[k] @ x + B[k] * w + c[k]
    # x_k = F_k x0 + G_k w + g_k: stack and minimize the quadratic cost in w by least squares
    F, G, g = [np.eye(m)], [np.zeros((m, N))], [np.zeros(m)]
    for k in range(N):
        F.append(A[k] @ F[-1])
        Gk = A[k] @ G[-1]
        Gk[:, k] += B[k]
        G.append(Gk)
        g.append(A[k] @ g[-1] + c[k])
    rows, rhs = [], []
    for k in range(N + 1):
        W = np.sqrt(QN) if k == N else np.sqrt(a[k] * Q)
        rows.append(W @ G[k])
        rhs.append(-W @ (F[k] @ x0 + g[k]))
    rows.append(np.diag(np.sqrt(a * r)))
    rhs.append(np.zeros(N))
    w_ls = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    np.testing.assert_allclose(w_rec, w_ls, rtol=1e-9, atol=1e-11)


# ------------------------------------------------------------------ robustness (library loop)

@pytest.mark.parametrize("h,delay,scale", [(5e-3, 1, 1.1), (5e-3, 0, 0.9), (2e-3, 1, 0.9)])
def test_library_loop_tracks_with_model_error_sampling_and_delay(ctrl4, h, delay, scale):
    """Twice the default perturbation, a plant with every mass and inertia scaled, the master's delay:
    within issue 10's 5 mrad at T and 100 N.m (measured: <= 2.7 mrad, <= 86 N.m; margin to the targets)."""
    sc = scenario(4)
    law = SampledLQR(ctrl4, h, input_delay=delay)
    p = ctrl4.chain.parameters()
    plant = LinkChain(np.array(p["m"]) * scale, p["l"], p["lc"], np.array(p["J"]) * scale, p["g"])
    q0, qd0 = sc.initial_state(ctrl4, 2.0)
    r = simulate(law, plant, q0, qd0, 0.5, h, input_delay=delay)
    assert r.success, r.message
    err = np.abs(r.q[-1] - r.q_ref[-1]).max()
    assert err <= 5e-3 and np.abs(r.tau).max() <= 100.0, (err, np.abs(r.tau).max())


def test_paper_law_diverges_where_the_lqr_tracks(ctrl4):
    """The motivating measurement: with a plant 5 % heavier, the Theorem 3 law diverges at h = 1 ms."""
    sc = scenario(4)
    p = ctrl4.chain.parameters()
    plant = LinkChain(np.array(p["m"]) * 1.05, p["l"], p["lc"], np.array(p["J"]) * 1.05, p["g"])
    q0, qd0 = sc.initial_state(ctrl4)
    paper = simulate(ctrl4, plant, q0, qd0, 0.5, 1e-3)
    assert not paper.success or np.abs(paper.q[-1] - paper.q_ref[-1]).max() > 0.1
    lqr = simulate(SampledLQR(ctrl4, 1e-3), plant, q0, qd0, 0.5, 1e-3)
    assert lqr.success and np.abs(lqr.q[-1] - lqr.q_ref[-1]).max() <= 5e-3


def test_delay_compensation_predicts_the_model_far_from_the_reference(ctrl4):
    """The one-step prediction of the delay compensation is the model's own step (a second-order
    Taylor step): 0.3 rad off the reference at h = 5 ms it is within 1e-4 rad and 5e-2 rad/s of the
    model's integrated step, several times closer than the design's one-sample map (linear in the
    error), and from 4 x the default perturbation under Jacobi at 5 ms with the plant 10 % heavier --
    where the contact bound keeps the motion far from the reference -- the loop completes the step
    (it diverged with the one-sample map)."""
    law = SampledLQR(ctrl4, 5e-3, input_delay=1)
    rng = np.random.default_rng(5)
    for t in (0.0, 0.1, 0.3, 0.45):
        q, qd = law.reference(t)
        q, qd = q + rng.uniform(-0.3, 0.3, 4), qd + rng.uniform(-1.0, 1.0, 4)
        tau = law._evaluate(t, q, qd).tau
        qp, qdp = law.predict(t, q, qd, tau)
        exact = np.concatenate(step(ctrl4.chain, q, qd, tau, 5e-3))
        k = law.index(t)
        linear = (law.x_ref[k + 1] + law.Phi[k] @ (np.concatenate([q, qd]) - law.x_ref[k])
                  + law.Gamma[k] @ (tau - law.tau_ref[k]) + law.c[k])
        taylor_err = np.abs(np.concatenate([qp, qdp]) - exact)
        assert taylor_err[:4].max() <= 1e-4 and taylor_err[4:].max() <= 5e-2, (t, taylor_err)
        print(f"t = {t}: Taylor {taylor_err.max():.2e}, one-sample map {np.abs(linear - exact).max():.2e}")
        assert taylor_err.max() <= 0.25 * np.abs(linear - exact).max(), (t, taylor_err, linear - exact)
    sc = scenario(4)
    p = sc.chain().parameters()
    plant = LinkChain(np.array(p["m"]) * 1.1, p["l"], p["lc"], np.array(p["J"]) * 1.1, p["g"])
    q0, qd0 = law.reference(0.0)
    q0 = q0 + 4 * np.array([0.005, 0.005, -0.005, 0.005])
    r = simulate(law, plant, q0, qd0, 0.5, 5e-3, input_delay=1)
    assert r.status == 0 and r.t[-1] == pytest.approx(0.5)
    err = np.abs(r.q[-1] - r.q_ref[-1]).max()
    print(f"4 x, h = 5 ms, Jacobi, plant x1.1: {err * 1e3:.1f} mrad at T")
    assert err <= 0.06


def test_posture_hold_after_T_stays_put_with_model_error_and_delay(ctrl4):
    """After T the actuated joints hold the end posture (the pivot is free) under h = 5 ms, a Jacobi
    delay and a plant 10 % heavier."""
    sc = scenario(4)
    law = SampledLQR(ctrl4, 5e-3, input_delay=1)
    p = ctrl4.chain.parameters()
    plant = LinkChain(np.array(p["m"]) * 1.1, p["l"], p["lc"], np.array(p["J"]) * 1.1, p["g"])
    q0, qd0 = sc.initial_state(ctrl4, 2.0)
    r = simulate(law, plant, q0, qd0, 0.7, 5e-3, input_delay=1)
    assert r.success, r.message
    after = r.t > 0.55
    assert np.abs(r.q[after, 1:] - r.q_ref[after, 1:]).max() <= 5e-3
    assert np.abs(r.qd[r.t > 0.65, 1:]).max() <= 0.05


def test_design_is_refused_when_it_is_not_finite():
    sc = scenario(4)
    ctrl = sc.controller(kp=1e12)
    with pytest.raises(DesignError, match="sampled-data LQR design failed: .* not finite .*kp = 1e\\+12"):
        SampledLQR(ctrl, 1e-3)


def test_weights_validation_names_the_weight():
    with pytest.raises(ValueError, match=r"lqr angle weight scale\[2\] = -0.1 rad must be finite and > 0"):
        LQRWeights(angle=[0.05, -0.1, 0.05, 0.05])
    with pytest.raises(ValueError, match="lqr w weight scale = nan"):
        LQRWeights(w_scale=float("nan"))
    with pytest.raises(ValueError, match="lqr terminal weight factor = -1"):
        LQRWeights(terminal=-1)


# ------------------------------------------------------------------ parameters of the controller FMU

@pytest.mark.parametrize("name,value,message", [
    ("lqr_w", -5.0, "parameter lqr_w = -5.0 N.m/s2 must be > 0"),
    ("lqr_angle[3]", float("nan"), "parameter lqr_angle[3] = nan rad must be finite"),
    ("lqr_rate[1]", 0.0, "parameter lqr_rate[1] = 0.0 rad/s must be > 0"),
    ("lqr_terminal", -1.0, "parameter lqr_terminal = -1.0 must be >= 0"),
    ("tau_max[3]", -10.0, "parameter tau_max[3] = -10.0 N.m must be >= 0 (0: no limit)"),
    ("tau_max[2]", float("inf"), "parameter tau_max[2] = inf N.m must be finite"),
    ("sample_period", 0.0, "parameter sample_period = 0.0 s must be > 0"),
    ("sample_period", 0.7, "must not exceed the step duration T = 0.5 s"),
    ("input_delay", 2, "parameter input_delay = 2 must be 0 or 1"),
    ("law", 4, "parameter law = 4 must be one of 0 (Theorem 3"),
    ("lqr_mu", -0.1, "parameter lqr_mu = -0.1 must be >= 0 (0: no contact bound)"),
    ("lqr_mu", float("nan"), "parameter lqr_mu = nan  must be finite"),
    ("lqr_normal_min", -1.0, "parameter lqr_normal_min = -1.0 N must be >= 0"),
])
def test_bad_lqr_parameters_are_refused_by_name(name, value, message):
    p = default_parameters(4)
    p[name] = value
    with pytest.raises(ParameterError) as exc:
        validate_parameters(p, 4)
    assert message in str(exc.value)


def test_core_saturation_and_step_mismatch_warning():
    p = dict(default_parameters(4), **{"tau_max[3]": 5.0})
    sc = scenario(4)
    core = ControllerCore(p, 4)
    ctrl = core.controller
    q0, qd0 = sc.initial_state(ctrl, 2.0)
    core.q[:], core.qd[:] = q0, qd0
    out = core.outputs()
    free = ctrl.evaluate(0.0, q0, qd0).tau
    assert abs(free[1]) > 5.0 and out.tau[1] == math.copysign(5.0, free[1]) and core.saturated == 1
    np.testing.assert_array_equal(out.tau[[0, 2]], free[[0, 2]])
    core.advance(0.0, 1e-3)
    assert core.warnings == []
    core.advance(1e-3, 2e-3)
    assert len(core.warnings) == 1 and "h = 0.002 s differs from the parameter sample_period = 0.001 s" \
        in core.warnings[0]
    core.warnings.clear()
    core.advance(3e-3, 2e-3)
    assert core.warnings == []              # one warning, not one per step


def test_core_delay_mode_is_the_library_loop_with_delay():
    """input_delay = 1 in the FMU's core, driven like a Jacobi master (outputs read at t_k, then the new
    inputs set, then doStep), gives the library's delayed loop exactly."""
    p = dict(default_parameters(4), input_delay=1)
    sc = scenario(4)
    core = ControllerCore(p, 4)
    law = core.controller
    q, qd = sc.initial_state(law, 2.0)
    r = simulate(law, law.chain, q, qd, 0.1, 1e-3, input_delay=1)
    core.q[:], core.qd[:] = q, qd
    for k in range(100):
        tau = core.outputs().tau
        np.testing.assert_allclose(tau, r.tau[k], rtol=1e-12, atol=1e-12)
        q, qd = step(law.chain, q, qd, tau, 1e-3)
        core.advance(k * 1e-3, 1e-3)            # Jacobi: doStep with the inputs of t_k ...
        core.q[:], core.qd[:] = q, qd           # ... the new inputs arrive after the outputs are read
        core._out = None


# ------------------------------------------------------------------ through the FMUs (orchestrator)

def _run(args, tmp_path, name):
    out = tmp_path / name
    p = subprocess.run([PY, "-m", "orchestrator", "run", *args, "--out", str(out), "--no-plots", "-q"],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    from fmpy.util import read_csv
    return read_csv(str(out / "results.csv")), json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("h", [1e-3, 5e-3])
@pytest.mark.parametrize("scale", [0.9, 1.1])
def test_fmus_track_under_jacobi_with_model_error(h, scale, tmp_path):
    """A 2 x 2 corner of issue 10's grid through the FMUs: Jacobi ordering (the orchestrator sets
    input_delay = 1 and sample_period = h), plant masses and inertias scaled, twice the default
    perturbation: within 5 mrad at T and 100 N.m."""
    args = ["--ordering", "jacobi", "--step", repr(h)]
    for i in range(1, 5):
        args += ["--set", f"plant.m[{i}]={[2.0, 4.0, 4.0, 2.0][i - 1] * scale!r}",
                 "--set", f"plant.J[{i}]={[2.0, 4.0, 4.0, 2.0][i - 1] * 0.25 / 12 * scale!r}"]
    cfg = tmp_path / "pert2.toml"
    from orchestrator.ssp import config_to_mapping  # noqa: F401  (the configuration format is TOML)
    src = (__import__("pathlib").Path(__file__).resolve().parents[1] / "orchestrator" / "default_system.toml")
    text = src.read_text().replace('"q[1]" = 0.005', '"q[1]" = 0.010').replace('"q[2]" = 0.005', '"q[2]" = 0.010') \
        .replace('"q[3]" = -0.005', '"q[3]" = -0.010').replace('"q[4]" = 0.005', '"q[4]" = 0.010')
    assert text.count("0.010") == 4
    cfg.write_text(text)
    r, summary = _run([str(cfg)] + args, tmp_path, "out")
    assert summary["info"]["parameters"] is not None
    err = max(abs(r[f"q[{i}]"][-1] - r[f"q_ref[{i}]"][-1]) for i in range(1, 5))
    peak = max(np.max(np.abs(r[f"tau[{i}]"])) for i in range(2, 5))
    print(f"h = {h}, scale {scale}: max |q - q_ref| at T = {err:.3e} rad, peak |tau| = {peak:.1f} N.m")
    assert r["time"][-1] == pytest.approx(0.5, abs=1e-12)
    assert err <= 5e-3 and peak <= 100.0


def test_paper_example_configuration_reproduces_the_theorem3_numbers(tmp_path):
    """examples/paper_theorem3.toml (law = 0) through the FMUs is the library's Theorem 3 loop, with the
    numbers measured before the LQR became the default (docs/controller.md: V(T)/V(0) = 3.76e-3, 0.0207 rad)."""
    from pathlib import Path
    example = Path(__file__).resolve().parents[1] / "examples" / "paper_theorem3.toml"
    r, summary = _run([str(example)], tmp_path, "paper")
    sc = scenario(4)
    ctrl = sc.controller()
    q0, qd0 = sc.initial_state(ctrl)
    lib = simulate(ctrl, ctrl.chain, q0, qd0, 0.5, 1e-3)
    q = np.array([r[f"q[{i}]"] for i in range(1, 5)]).T
    assert q.shape == lib.q.shape and np.abs(q - lib.q).max() <= 1e-12
    assert summary["summary"]["V_ratio"] == pytest.approx(3.76e-3, rel=2e-3)
    assert summary["summary"]["max_abs_q_err_final"] == pytest.approx(0.0207, rel=2e-3)
