"""Issue 3, items 7-8: design checks and the n-link law of Theorem 1 (GAController)."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller_fmu import GAController, InputError, Poly63, StepSpec
from controller_fmu.closed_loop import perturbed_initial_state, simulate
from controller_fmu.reference import DesignError
from controller_fmu.scenarios import default_scenario, scenario


@pytest.fixture(scope="module")
def ctrl(default_ctrl):
    return default_ctrl


def _near_reference_state(ctrl, t, rng, size=0.01):
    q, qd = ctrl.reference(t)
    return q + rng.normal(scale=size, size=ctrl.n), qd + rng.normal(scale=10 * size, size=ctrl.n)


def test_report_design_figures(ctrl):
    r = ctrl.report()
    assert r.n == 4 and r.ga_joint == 3 and r.theta == 20.0
    assert r.N_min_abs > 0.05 and r.detB_min_abs > 0.5 and r.detJ_min_abs > 1.0
    assert r.theta_bound > 100          # ERRATA 9b: the proof's bound is in the hundreds
    assert r.M1 == pytest.approx(r.theta_bound / ctrl.gains.s_row)
    assert r.reference_end_error < 1e-8 and r.fit_error < 1e-9
    assert r.decoupling_min_abs > 1.0
    assert "xi2(0)" in str(r) and "min |det B|" in str(r)
    assert set(r.as_dict()) >= {"xi2_0", "theta_bound", "M1", "N_min_abs", "detB_min_abs",
                                "detJ_min_abs", "foot_clearance"}


def test_design_refused_when_N_changes_sign():
    """A too-fast step: N = mu1 mu3 - mu3' + mu2 crosses zero; the message names the condition,
    its value and the time."""
    with pytest.raises(DesignError, match=r"Theorem 3 denominator N .* changes sign .* at t = "):
        default_scenario().with_(step=StepSpec(0.05, 0.3, -0.2, math.pi - 0.5,
                                               math.pi + 0.5)).controller()


@pytest.mark.parametrize("rel_tol,match", [
    (0.52, r"det B\(q_ref\) of \(35\) comes close to zero: 0\.9\d* at t = "),
    (0.45, r"det J = det d\(xi1, xi3\)/d\(qbar1, qbar2\) comes close to zero: -7\.1\d* at t = "),
    (0.30, r"Theorem 3 denominator N .* comes close to zero: 0\.10\d* at t = "),
])
def test_design_checks_end_to_end(rel_tol, match):
    """On the default step min|x|/max|x| is 0.51 for det B, 0.42 for det J and 0.195 for N;
    raising check_rel_tol above each ratio makes that check (checked in this order) refuse."""
    with pytest.raises(DesignError, match=match):
        default_scenario().controller(check_rel_tol=rel_tol)


@pytest.mark.parametrize("values,match", [
    ([1.0, 0.5, -0.1, 1.0], "changes sign"),
    ([1.0, 0.5, 1e-6, 1.0], "comes close to zero: 1e-06 at t = 0.6667"),
    ([1.0, np.nan, 1.0, 1.0], "not finite"),
])
def test_design_check_messages(values, match):
    with pytest.raises(DesignError, match=match) as ei:
        GAController._check("det B(q_ref) of (35)", np.linspace(0, 1, 4), np.array(values), 1e-3)
    assert "det B" in str(ei.value)
    GAController._check("ok", np.linspace(0, 1, 4), np.array([-1.0, -0.5, -0.2, -1.0]), 1e-3)


def test_xi4_dot_equals_w_exactly_off_the_manifold(ctrl):
    """At states off the manifold, integrate the plant with the controller's torque held: the
    central difference of xi4 (measured state, (53)) equals w, and the constraint coordinates
    get taubar_j = -kp qbar_j - kd qbar_dot_j, taubar2 = tau_ga (checked with (25)-(26))."""
    rng = np.random.default_rng(7)
    co = ctrl.coords
    for t in (0.05, 0.2, 0.4):
        q, qd = _near_reference_state(ctrl, t, rng)
        out = ctrl.evaluate(t, q, qd)
        assert out.phase == "step"

        def f(s, x):
            return np.concatenate([x[4:], ctrl.chain.forward_dynamics(x[:4], x[4:], out.tau)])
        dt = 1e-6      # w changes fast (K1 = 1.6e5): truncation dt^2/6 |w''| must stay small
        xs = []
        for sign in (1, -1):
            sol = solve_ivp(f, (0, sign * dt), np.concatenate([q, qd]), method="DOP853",
                            rtol=1e-13, atol=1e-14)
            xs.append(sol.y[:, -1])
        xi4p = ctrl.xi(xs[0][:4], xs[0][4:])[3]
        xi4m = ctrl.xi(xs[1][:4], xs[1][4:])[3]
        assert (xi4p - xi4m) / (2 * dt) == pytest.approx(out.w, abs=1e-7 * (1 + abs(out.w)))  # measured <= 1.1e-8
        qb, qbd = co.to_bar(q, qd)
        tb = co.tau_to_bar(q, qd, out.tau)
        np.testing.assert_allclose(tb[1:], -ctrl.kp * qb[2:] - ctrl.kd * qbd[2:], atol=1e-8)
        # physical torques are (37) of the barred inputs
        np.testing.assert_allclose(co.tau_from_bar(q, qd, tb), out.tau, atol=1e-9)


def test_on_the_manifold_the_law_is_the_paper_GA_route(ctrl):
    """On the manifold, w of (53) with the paper's GA second row and input taubar2 = tau_ga
    equals the law's w (so the exact n-link relation and the GA route coincide there)."""
    rng = np.random.default_rng(3)
    g = ctrl.coords.g
    for t in (0.0, 0.15, 0.3, 0.45):
        qr, qdr = ctrl.reference(t)
        qb = np.array([qr[0] + rng.normal(scale=0.01), qr[g] + rng.normal(scale=0.01)])
        qbd = np.array([qdr[0], qdr[g]]) + rng.normal(scale=0.1, size=2)
        q, qd = ctrl.coords.embed(qb[0], qb[1], qbd[0], qbd[1])
        out = ctrl.evaluate(t, q, qd)
        w_ga = ctrl.lin.w_paper(qb, qbd, out.tau[g - 1])
        assert w_ga == pytest.approx(out.w, rel=1e-8, abs=1e-6)


def test_zero_error_on_the_reference(ctrl):
    for t in np.linspace(0, ctrl.T, 6):
        q, qd = ctrl.reference(t)
        out = ctrl.evaluate(t, q, qd)
        assert np.max(np.abs(out.e)) < 1e-8 and out.V < 1e-16
        np.testing.assert_allclose(out.q_ref, q)
        np.testing.assert_allclose(out.xi, ctrl.xi_reference(t), atol=1e-8)


def test_hold_after_the_step(ctrl):
    """t > T: posture hold of the actuated joints (qdd_j = -kp (q_j - q_ref_j(T)) - kd qd_j
    exactly), reference outputs frozen at T; in closed loop the actuated joints settle."""
    rng = np.random.default_rng(11)
    qT, qdT = ctrl.reference(ctrl.T)
    q, qd = _near_reference_state(ctrl, ctrl.T, rng)
    out = ctrl.evaluate(ctrl.T + 0.1, q, qd)
    assert out.phase == "hold" and out.w == 0.0
    np.testing.assert_array_equal(out.q_ref, qT)
    np.testing.assert_array_equal(out.qd_ref, qdT)
    np.testing.assert_array_equal(ctrl.reference(ctrl.T + 5.0)[0], qT)
    qdd = ctrl.chain.forward_dynamics(q, qd, out.tau)
    np.testing.assert_allclose(qdd[1:], -ctrl.hold_kp * (q[1:] - qT[1:]) - ctrl.hold_kd * qd[1:],
                               atol=1e-8)
    q0, qd0 = perturbed_initial_state(ctrl, dq1=0.005, dq_ga=-0.005, dq_constraints=0.005)
    res = simulate(ctrl, ctrl.chain, q0, qd0, ctrl.T + 0.3, h=1e-3)
    assert res.success
    k = res.at(ctrl.T + 0.3)
    assert np.max(np.abs(res.q[k, 1:] - qT[1:])) < 1e-3
    assert np.max(np.abs(res.qd[k, 1:])) < 1e-2


def test_input_validation(ctrl):
    q, qd = ctrl.reference(0.1)
    bad = q.copy()
    bad[1] = np.nan
    with pytest.raises(InputError, match=r"q\[2\] = nan is not finite"):
        ctrl.evaluate(0.1, bad, qd)
    with pytest.raises(InputError, match=r"qd\[4\]"):
        ctrl.evaluate(0.1, q, np.array([0, 0, 0, np.inf]))
    with pytest.raises(InputError, match=r"shape \(4,\)"):
        ctrl.evaluate(0.1, q[:3], qd)
    with pytest.raises(InputError, match="t must be finite"):
        ctrl.evaluate(float("nan"), q, qd)
    with pytest.raises(InputError, match="before the start"):
        ctrl.evaluate(-1.0, q, qd)
    assert issubclass(InputError, ValueError)
    with pytest.raises(ValueError, match="kp"):
        default_scenario().controller(kp=-1.0)
    with pytest.raises(ValueError, match="theta"):
        default_scenario().controller(theta="huge")


@pytest.mark.parametrize("n", [2, 3, 5])
def test_law_identities_other_n(n):
    """The same identities for n = 2, 3, 5: zero error on the reference and the barred inputs."""
    c = scenario(n).controller()
    rng = np.random.default_rng(n)
    q, qd = _near_reference_state(c, 0.2, rng)
    out = c.evaluate(0.2, q, qd)
    tb = c.coords.tau_to_bar(q, qd, out.tau)
    qb, qbd = c.coords.to_bar(q, qd)
    np.testing.assert_allclose(tb[1:], -c.kp * qb[2:] - c.kd * qbd[2:], atol=1e-8)
    qr, qdr = c.reference(0.3)
    assert np.max(np.abs(c.evaluate(0.3, qr, qdr).e)) < 1e-8


def test_custom_constraint_protocols_accepted():
    """Any smooth constraint (callable or value/d1/d2 object) works: a FunctionConstraint equal
    to the Poly63 gives the same design."""
    h0, hT = math.pi - 0.5, math.pi + 0.5
    p = Poly63(0.1, 0.2, h0, hT)

    class Obj:
        def value(self, h): return p(h)[0]
        def d1(self, h): return p(h)[1]
        def d2(self, h): return p(h)[2]
    sc = default_scenario()
    c1 = sc.with_(constraints={2: Poly63(-0.1, 0.1), 4: Obj()}).controller()
    c2 = sc.with_(constraints={2: Poly63(-0.1, 0.1), 4: (lambda h: p(h))}).controller()
    base = sc.controller()
    assert c1.ref.xi2_0 == pytest.approx(base.ref.xi2_0, abs=1e-9)
    assert c2.ref.xi2_0 == pytest.approx(base.ref.xi2_0, abs=1e-9)


def test_library_does_not_import_pythonfmu():
    import subprocess
    import sys
    code = ("import sys, controller_fmu; from controller_fmu import scenarios, closed_loop; "
            "assert 'pythonfmu' not in sys.modules, 'pythonfmu imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
