"""Ground reaction force, friction and lift-off at the stance foot (issue 17).

The force of :mod:`plant_fmu.contact` at rest, against an independent Newton-Euler recursion over
the links, the step mean against the time integral of the instantaneous force, the controller's
pseudo-passive reference (zero horizontal force), the contact check in warn and error mode in the
library (pinned and walking) and through the FMU in fresh interpreters (as users load it), and the
orchestrator's summary and picture.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

from fmu_driver import COMMON_PRELUDE, run_script
from plant_fmu.build import build_plant_fmu
from plant_fmu.contact import (contact_violation, friction_ratio, ground_force, mean_ground_force,
                               momentum)
from plant_fmu.mechanics import LinkChain, ParameterError
from plant_fmu.simulate import PlantModel, PlantStepError, default_start


def _chain(n, rng=None):
    if rng is None:
        return LinkChain.default(n)
    m = rng.uniform(0.5, 5.0, n)
    l = rng.uniform(0.2, 1.0, n)
    lc = l * rng.uniform(0.0, 1.0, n)
    J = m * l ** 2 * rng.uniform(0.0, 0.2, n)
    return LinkChain(m, l, lc, J, g=rng.uniform(1.0, 12.0))


def newton_euler(chain, q, qd, tau):
    """Independent: link-by-link kinematics and a backward force/moment recursion.

    Returns the force of the ground on link 1 at the pivot and the joint torques it implies
    (the pivot's first: 0 for a consistent qdd)."""
    n = chain.n
    qdd = chain.forward_dynamics(q, qd, tau)
    th, thd, thdd = np.cumsum(q), np.cumsum(qd), np.cumsum(qdd)
    e = np.column_stack([-np.sin(th), np.cos(th)])          # along link i
    ep = np.column_stack([-np.cos(th), -np.sin(th)])        # d e / d theta
    joint, a_joint = np.zeros(2), np.zeros(2)
    pos_c, acc_c, prox, dist = [], [], [], []
    for i in range(n):
        def acc_at(r):
            return a_joint + r * (thdd[i] * ep[i] - thd[i] ** 2 * e[i])
        prox.append(joint.copy())
        pos_c.append(joint + chain.lc[i] * e[i])
        acc_c.append(acc_at(chain.lc[i]))
        a_joint = acc_at(chain.l[i])
        joint = joint + chain.l[i] * e[i]
        dist.append(joint.copy())
    cross = lambda a, b: a[0] * b[1] - a[1] * b[0]
    F_next, T_next = np.zeros(2), 0.0
    torques = np.zeros(n)
    for i in reversed(range(n)):
        F = chain.m[i] * acc_c[i] + chain.m[i] * np.array([0.0, chain.g]) + F_next
        # J thdd = T_i - T_{i+1} + (prox - c) x F + (dist - c) x (-F_next)
        T = (chain.J[i] * thdd[i] + T_next - cross(prox[i] - pos_c[i], F)
             + cross(dist[i] - pos_c[i], F_next))
        torques[i] = T
        F_next, T_next = F, T
    return F_next, torques


# --------------------------------------------------------------------------- the force
@pytest.mark.parametrize("n", [2, 3, 4, 7])
def test_force_at_rest_balanced_upright_with_gravity_compensation(n):
    """A bent chain with its centre of mass above the pivot, held by the gravity torques:
    grf = (0, M g), instantaneous and as the mean over a step of the plant model."""
    chain = LinkChain.default(n)
    rest = np.linspace(0.4, -0.3, n - 1)
    def x_com(q1):
        return chain.center_of_mass(np.concatenate([[q1], rest]))[0]
    q1 = brentq(x_com, -1.0, 1.0, xtol=1e-15)
    q = np.concatenate([[q1], rest])
    G = chain.gravity(q)
    assert abs(G[0]) < 1e-12 * chain.total_mass      # balanced: no moment about the pivot
    tau = G[1:]
    Mg = chain.total_mass * chain.g
    f = ground_force(chain, q, np.zeros(n), tau)
    assert abs(f[0]) < 1e-10 and f[1] == pytest.approx(Mg, rel=1e-13)
    m = PlantModel(chain, q, np.zeros(n))
    m.advance(0.0, 1e-3, tau)
    assert np.max(np.abs(m.qd)) < 1e-12
    assert abs(m.grf[0]) < 1e-8 and m.grf[1] == pytest.approx(Mg, rel=1e-10)
    assert m.flat[4 * m.n + 6:4 * m.n + 9] == [m.grf[0], m.grf[1], m.friction_ratio] and m.friction_ratio < 1e-9


@pytest.mark.parametrize("n", [2, 3, 4, 6])
def test_force_against_newton_euler_at_random_states_and_torques(n):
    rng = np.random.default_rng(17 + n)
    for _ in range(20):
        chain = _chain(n, rng)
        q = rng.uniform(-math.pi, math.pi, n)
        qd = rng.uniform(-4.0, 4.0, n)
        tau = rng.uniform(-60.0, 60.0, n - 1)
        f_ne, torques = newton_euler(chain, q, qd, tau)
        scale = max(1.0, float(np.abs(f_ne).max()))
        np.testing.assert_allclose(torques, np.concatenate([[0.0], tau]), rtol=0, atol=1e-9 * max(1, np.abs(tau).max()))
        np.testing.assert_allclose(ground_force(chain, q, qd, tau), f_ne, rtol=0, atol=1e-11 * scale)
        # the momentum is M v_com (numerical derivative of the centre of mass: the 4th-order central difference,
        # truncation ~ eps^4 |x^(5)| / 30 ~ 1e-11 at these rates; the 2nd-order one at eps = 1e-6 erred by 2e-9)
        eps = 1e-4
        c = lambda k: chain.center_of_mass(q + k * eps * qd)
        v = (c(-2) - 8 * c(-1) + 8 * c(1) - c(2)) / (12 * eps)
        np.testing.assert_allclose(momentum(chain, q, qd), chain.total_mass * v, rtol=1e-8, atol=1e-9)


def test_step_mean_is_the_time_integral_of_the_force():
    """The plant model's grf after a step = (1/h) integral of the instantaneous force along a tight
    DOP853 trajectory with the torque held."""
    chain = LinkChain.default(4)
    q0, qd0 = default_start(4)
    qd0 = np.array([0.4, -0.3, 0.8, 0.2])
    tau = np.array([20.0, 40.0, 5.0])
    h = 0.01
    m = PlantModel(chain, q0, qd0)
    m.advance(0.0, h, tau)
    sol = solve_ivp(lambda t, x: np.concatenate([x[4:], chain.forward_dynamics(x[:4], x[4:], tau)]),
                    (0, h), np.concatenate([q0, qd0]), method="DOP853", rtol=1e-13, atol=1e-13, dense_output=True)
    ref = [quad(lambda t, k=k: ground_force(chain, sol.sol(t)[:4], sol.sol(t)[4:], tau)[k], 0, h,
                epsabs=1e-12, epsrel=1e-13)[0] / h for k in (0, 1)]
    np.testing.assert_allclose(m.grf, ref, rtol=0, atol=1e-6)
    # the same by the library function on the two states
    np.testing.assert_array_equal(mean_ground_force(chain, q0, qd0, m.q, m.qd, h), m.grf)


def test_reference_has_zero_horizontal_force():
    """The pseudo-passive reference keeps the centre of mass's horizontal acceleration zero: the
    plant's dynamics along q_ref with the reference torque (the law with w = 0) give grf_x = 0."""
    from controller_fmu.scenarios import scenario
    sc = scenario(4)
    ctrl = sc.controller()
    chain = sc.chain()
    worst, fy = 0.0, []
    for t in np.linspace(0.0, ctrl.T, 51):
        q, qd = ctrl.reference(t)
        tau = ctrl._evaluate(t, q, qd, w=0.0).tau
        f = ground_force(chain, q, qd, tau)
        worst = max(worst, abs(float(f[0])))
        fy.append(float(f[1]))
    assert worst <= 1e-9, worst
    assert min(fy) > 0


def test_friction_ratio_and_violation_classes():
    assert friction_ratio(100.0, -30.0) == pytest.approx(0.3)
    assert friction_ratio(-100.0, 30.0) == pytest.approx(-0.3)           # negative: lift-off
    assert math.isfinite(friction_ratio(0.0, 1.0)) and friction_ratio(0.0, 0.0) == 0.0
    assert contact_violation(100.0, 79.0, 0.8) is None
    assert contact_violation(100.0, -81.0, 0.8) == "slip"
    assert contact_violation(0.0, 0.0, 0.8) == "lift-off"
    assert contact_violation(-1.0, 0.0, 0.8) == "lift-off"


# --------------------------------------------------------------------------- the check, library
def _model(**kw):
    q0, qd0 = default_start(4)
    return PlantModel(LinkChain.default(4), q0, qd0, **kw)


LIFT = [0.0, 100.0, 0.0]      # at the default start: grf_y ~ -120 N
CALM = [0.0, 0.0, 0.0]        # grf = (-25, 86) N, ratio 0.29


def test_liftoff_and_slip_in_warn_mode_report_once_per_stance():
    m = _model()                                      # contact_check = 1 (warn) is the default
    assert m.contact_check == 1
    m.advance(0.0, 1e-3, CALM)
    assert [e for e in m.events if e[0] == "contact"] == []
    m.advance(1e-3, 1e-3, LIFT)
    ev = [e for e in m.events if e[0] == "contact"]
    assert len(ev) == 1 and ev[0][1] == 1e-3
    assert "lift-off" in ev[0][2] and "t = 0.001 .. 0.002 s" in ev[0][2] and f"grf_y = {m.grf[1]:.6g} N" in ev[0][2]
    assert m.grf[1] < 0 and m.friction_ratio < 0
    m.advance(2e-3, 1e-3, LIFT)                     # the same stance: no second warning
    assert [e for e in m.events if e[0] == "contact"] == []
    s = _model(mu=0.1)
    s.advance(0.0, 1e-3, CALM)
    ev = [e for e in s.events if e[0] == "contact"]
    assert len(ev) == 1 and "slip" in ev[0][2] and "> mu = 0.1" in ev[0][2]
    assert 0.1 < s.friction_ratio == pytest.approx(abs(s.grf[0]) / s.grf[1])
    off = _model(mu=0.1, contact_check=0)
    off.advance(0.0, 1e-3, LIFT)
    assert off.events == [] and off.grf[1] < 0


def test_error_mode_refuses_the_step_and_keeps_the_state():
    m = _model(contact_check=2)
    m.advance(0.0, 1e-3, CALM)
    before = list(m.flat)
    with pytest.raises(PlantStepError, match=r"lift-off .* t = 0\.001 \.\. 0\.002 s .*step refused, state kept"):
        m.advance(1e-3, 1e-3, LIFT)
    assert m.flat == before and m.time == 1e-3
    s = _model(mu=0.1, contact_check=2)
    with pytest.raises(PlantStepError, match="slip"):
        s.advance(0.0, 1e-3, CALM)
    with pytest.raises(ParameterError, match="contact_check"):
        _model(contact_check=3)
    with pytest.raises(ParameterError, match="mu"):
        _model(mu=0.0)


def test_outputs_and_state_restore_of_the_force():
    m = _model()
    m.advance(0.0, 1e-3, LIFT)
    st = m.get_state()
    r = PlantModel.from_state(st)
    assert r.flat == m.flat and r.contact_warned == m.contact_warned == 0
    r.advance(1e-3, 1e-3, CALM)
    m.advance(1e-3, 1e-3, CALM)
    assert r.flat == m.flat


def test_walking_checks_every_stance_with_the_same_friction_model():
    """The passive compass gait needs friction ratio up to 0.269 in its stances and 0.246 at its
    heel strikes: with mu = 0.25 every stance warns once and the heel strikes pass; with mu = 0.24
    the first heel strike is refused by the same model."""
    from plant_fmu.gait import find_periodic_gait
    from plant_fmu.walking import Biped
    b = Biped([5.0, 5.0], [1.0, 1.0], [0.5, 0.5], [0.0, 0.0], m_hip=10.0, slope=0.0525)
    g = find_periodic_gait(b, [0.2185, 2.5996], [-1.094, 0.7116])
    args = ([5.0, 5.0], [1.0, 1.0], [0.5, 0.5], [0.0, 0.0], 9.81, g.q, g.qd)
    m = PlantModel.from_parameters(*args, walking=True, slope=0.0525, m_hip=10.0, mu=0.25)
    warned, ratios = [], []
    h = 0.01
    for k in range(300):
        m.advance(k * h, h, [0.0])
        ratios.append(m.friction_ratio)
        warned += [(m.steps, e[2]) for e in m.events if e[0] == "contact"]
    assert m.steps == 4
    stances = [s for s, _ in warned]
    assert stances == sorted(set(stances)) and len(stances) >= 4    # at most once per stance
    assert all("slip" in w and "normal" in w for _, w in warned)
    assert max(ratios) > 0.25 and min(ratios) >= 0
    # the tangent/normal are the slope's: ratio = |F.t| / F.n
    n_, t_ = b.normal, b.tangent
    assert m.friction_ratio == pytest.approx(abs(m.grf @ t_) / (m.grf @ n_), rel=1e-12)
    strict = PlantModel.from_parameters(*args, walking=True, slope=0.0525, m_hip=10.0, mu=0.24, contact_check=0)
    with pytest.raises(PlantStepError, match="would slip"):
        for k in range(300):
            strict.advance(k * h, h, [0.0])


def test_walking_step_mean_excludes_the_impulse():
    """Over a step with a heel strike the mean force is that of the regular force (momentum
    change minus the impulse), so it stays of the order of the weight."""
    from plant_fmu.gait import find_periodic_gait
    from plant_fmu.walking import Biped
    b = Biped([5.0, 5.0], [1.0, 1.0], [0.5, 0.5], [0.0, 0.0], m_hip=10.0, slope=0.0525)
    g = find_periodic_gait(b, [0.2185, 2.5996], [-1.094, 0.7116])
    m = PlantModel.from_parameters([5.0, 5.0], [1.0, 1.0], [0.5, 0.5], [0.0, 0.0], 9.81, g.q, g.qd,
                                   walking=True, slope=0.0525, m_hip=10.0)
    Mg = 20.0 * 9.81
    h = 0.01
    for k in range(100):
        q_prev, qd_prev = m.q, m.qd
        m.advance(k * h, h, [0.0])
        if m.steps:
            break
    imp = [e[2] for e in m.events if e[0] == "impact"]
    assert imp and 0.5 * Mg < m.grf[1] < 1.5 * Mg
    assert np.linalg.norm(imp[0].impulse) / h > 5 * Mg         # it would have dominated
    with_impulse = mean_ground_force(m.chain, q_prev, qd_prev, m.q, m.qd, h)
    np.testing.assert_allclose(with_impulse, m.grf + imp[0].impulse / h, rtol=1e-12, atol=1e-9)


# --------------------------------------------------------------------------- through the FMU
@pytest.fixture(scope="module")
def plant4(tmp_path_factory):
    return build_plant_fmu(4, tmp_path_factory.mktemp("grf") / "plant4.fmu")


DRIVER = COMMON_PRELUDE + r'''
NAMES = ["grf_x", "grf_y", "friction_ratio"]

def run(path, params, taus, h=1e-3, logging=False):
    p = Inst(path, "p", logging=logging, params=params)
    rows, status = [p.get(NAMES)], "ok"
    for tau in taus:
        p.set({"tau[2]": tau[0], "tau[3]": tau[1], "tau[4]": tau[2]})
        try:
            p.do_step(h)
        except FMICallException as e:
            status = str(e)
            break
        rows.append(p.get(NAMES))
    after = p.get(NAMES + p.names("q", "qd"))
    return [rows, status, p.msgs, after]
'''


def test_fmu_outputs_equal_the_library(plant4, tmp_path):
    taus = [[10.0 * math.sin(0.1 * k), 30.0, -5.0] for k in range(40)]
    res = run_script(DRIVER, f"""
        md = read_model_description({str(plant4)!r})
        var = {{v.name: v for v in md.modelVariables}}
        info = {{k: [var[k].unit, var[k].causality, var[k].type] for k in NAMES + ["mu", "contact_check"]}}
        info["start"] = [var["mu"].start, var["contact_check"].start]
        done([run({str(plant4)!r}, {{}}, {taus!r}), info])
    """, tmp_path, 300)
    (rows, status, msgs, _), info = res
    assert status == "ok"
    assert info["grf_x"] == ["N", "output", "Real"] and info["friction_ratio"] == ["1", "output", "Real"]
    assert info["contact_check"][1:] == ["parameter", "Integer"] and info["start"] == ["0.8", "1"]
    m = _model()
    lib = [m.flat[4 * m.n + 6:4 * m.n + 9]]
    for k, tau in enumerate(taus):
        m.advance(k * 1e-3, 1e-3, tau)
        m.time = (k + 1) * 1e-3
        lib.append(m.flat[4 * m.n + 6:4 * m.n + 9])
    assert rows == lib                                           # bit for bit


def test_fmu_warn_mode_logs_once_even_with_logging_off(plant4, tmp_path):
    res = run_script(DRIVER, f"""
        done(run({str(plant4)!r}, {{}}, [[0.0, 0.0, 0.0], {LIFT!r}, {LIFT!r}]))
    """, tmp_path, 300)
    rows, status, msgs, _ = res
    assert status == "ok" and rows[2][1] < 0 and rows[2][2] < 0
    warn = [m for m in msgs if "lift-off" in m[2]]
    assert len(warn) == 1 and warn[0][0] == 1, msgs          # fmi2Warning, once
    assert "t = 0.001 .. 0.002 s" in warn[0][2] and "grf_y = " in warn[0][2]


def test_fmu_error_mode_fails_the_step_with_the_message(plant4, tmp_path):
    res = run_script(DRIVER, f"""
        done(run({str(plant4)!r}, {{"contact_check": 2, "mu": 0.1}}, [[0.0, 0.0, 0.0]]))
    """, tmp_path, 300)
    rows, status, msgs, after = res
    assert "fmi2DoStep failed" in status and len(rows) == 1
    err = [m for m in msgs if m[0] >= 2]
    assert err and "slip" in err[0][2] and "> mu = 0.1" in err[0][2] and "state kept at t = 0.0 s" in err[0][2]
    q0, qd0 = default_start(4)
    assert after[3:] == q0.tolist() + qd0.tolist()               # the state kept


def test_fmu_refuses_a_bad_contact_check(plant4, tmp_path):
    res = run_script(DRIVER, f"""
        p = Inst({str(plant4)!r}, "p", start=False)
        p.fmu.setupExperiment(startTime=0.0)
        p.fmu.enterInitializationMode()
        p.set({{"contact_check": 5}})
        try:
            p.fmu.exitInitializationMode()
            status = "ok"
        except FMICallException as e:
            status = str(e)
        done([status, p.msgs])
    """, tmp_path, 300)
    status, msgs = res
    assert "fmi2ExitInitializationMode failed" in status
    assert any("contact_check = 5" in m[2] for m in msgs), msgs


# --------------------------------------------------------------------------- the orchestrator
def test_summary_and_picture_from_outputs_only(tmp_path):
    import subprocess
    import sys
    from orchestrator.plots import make_plots
    from orchestrator.results import SimulationResult, contact_metrics, format_summary, summarize
    t = np.linspace(0.0, 0.1, 101)
    fy = np.full(101, 100.0)
    fx = np.full(101, 10.0)
    fy[1:6] = -50.0                      # 5 steps of lift-off
    fx[10:13] = 90.0                     # 3 steps of slip at mu = 0.8
    ratio = np.abs(fx) / fy
    fy[0], ratio[0] = -1e3, -1.0         # the start point is not a step: ignored
    res = SimulationResult(time=t, values={"grf_x": fx, "grf_y": fy, "friction_ratio": ratio})
    m = contact_metrics(res)
    assert m["min_grf_y"] == -50.0 and m["max_friction_ratio"] == pytest.approx(0.9)
    assert m["contact_violation_share"] == pytest.approx(0.08) and m["contact_mu"] == 0.8
    assert contact_metrics(res, mu=1.0)["contact_violation_share"] == pytest.approx(0.05)
    s = summarize(res)
    text = format_summary(s)
    assert "min grf_y" in text and "max friction ratio" in text and "8 %" in text
    made = make_plots(res, tmp_path, gif=False)
    assert (tmp_path / "fig3_ground_force.png").stat().st_size > 1000 and "fig3_ground_force.png" in made
    # without the outputs: no contact figures, no picture
    bare = SimulationResult(time=t, values={"q[1]": t})
    assert summarize(bare)["min_grf_y"] is None and "min grf_y" not in format_summary(summarize(bare))
    # the orchestrator's results and plots never import the plant or controller packages
    code = ("import sys, orchestrator.results, orchestrator.plots; "
            "print([m for m in sys.modules if m.split('.')[0] in ('plant_fmu', 'controller_fmu')])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# --------------------------------------------------------------------------- the default law's contact bound
def test_cone_limit_moves_into_the_cone_or_to_the_least_violation():
    from controller_fmu.controller import cone_limit
    # F(x) = (10 - x, 50 + x / 2), mu = 0.5, F_y >= 10: the cone holds for -12 <= x <= 140 / 3
    f0, f1 = (10.0, 50.0), (-1.0, 0.5)
    assert cone_limit(3.0, f0, f1, 0.5, 10.0) == 3.0
    assert cone_limit(-100.0, f0, f1, 0.5, 10.0) == pytest.approx(-12.0, rel=1e-15)
    assert cone_limit(100.0, f0, f1, 0.5, 10.0) == pytest.approx(140.0 / 3.0, rel=1e-15)
    # no x satisfies all three (F_y >= 200 needs x >= 300, where |F_x| > mu F_y): the least largest violation
    x = cone_limit(0.0, f0, f1, 0.5, 200.0)
    grid = np.linspace(-1000.0, 1000.0, 200001)
    fx, fy = f0[0] + grid * f1[0], f0[1] + grid * f1[1]
    worst = np.maximum.reduce([200.0 - fy, fx - 0.5 * fy, -fx - 0.5 * fy])
    v = max(200.0 - (f0[1] + x * f1[1]), abs(f0[0] + x * f1[0]) - 0.5 * (f0[1] + x * f1[1]))
    assert v <= worst.min() + 1e-9 and v > 0


def _cone_interval(f0, f1, mu, f_min):
    """Independent: the x with F = f0 + x f1 in the cone, by brute force on a bracket (the test's own code)."""
    lo, hi = -1e7, 1e7
    for a, b in ((f_min - f0[1], -f1[1]), (f0[0] - mu * f0[1], f1[0] - mu * f1[1]),
                 (-f0[0] - mu * f0[1], -f1[0] - mu * f1[1])):
        if b > 0:
            hi = min(hi, -a / b)
        elif b < 0:
            lo = max(lo, -a / b)
        elif a > 0:
            return None
    return (lo, hi) if lo <= hi else None


def test_default_lqr_keeps_the_model_ground_force_in_its_cone():
    """The default law (sampled-data LQR with its contact bound) at states around the reference:
    the force of its torques (plant_fmu.contact.ground_force, the numpy forward dynamics) is the
    unbounded law's where that is in the cone (friction ratio 0.55, >= 10 N), and otherwise the
    force of the nearest w in the cone, found here from the torque map's forces at w = 0 and w = 1
    (affine in w at a state: checked) -- the same w to 1e-9."""
    from controller_fmu.runtime import default_parameters, design_controller
    on = design_controller(default_parameters(4), 4)
    off = design_controller(dict(default_parameters(4), lqr_mu=0.0), 4)
    assert on.contact is not None and off.contact is None
    mu, f_min = on.contact.mu, on.contact.normal_min
    ctrl, chain = on.ctrl, on.ctrl.chain
    rng = np.random.default_rng(17)
    counts = {"inside": 0, "bounded": 0}
    for i, t in enumerate(np.linspace(0.0, on.T, 41)):
        q, qd = on.reference(t)
        spread = (0.002, 0.02)[i % 2]
        q, qd = q + rng.normal(0.0, spread, 4), qd + rng.normal(0.0, 10 * spread, 4)
        a, b = on._evaluate(t, q, qd), off._evaluate(t, q, qd)
        force = [ground_force(chain, q, qd, ctrl._evaluate(t, q, qd, w=w).tau) for w in (0.0, 1.0, 2.0)]
        np.testing.assert_allclose(force[2] - 2 * force[1] + force[0], 0.0, atol=1e-9 * np.abs(force[0]).max())
        f0, f1 = force[0], force[1] - force[0]
        # the bounded law is the torque map with the w it reports
        np.testing.assert_allclose(ctrl._evaluate(t, q, qd, w=a.w).tau, a.tau, rtol=1e-12, atol=1e-9)
        iv = _cone_interval(f0, f1, mu, f_min)
        assert iv is not None, (t, f0, f1)
        fb = ground_force(chain, q, qd, b.tau)
        if fb[1] >= f_min and abs(fb[0]) <= mu * fb[1]:
            assert a.w == b.w and np.array_equal(a.tau, b.tau)
            counts["inside"] += 1
        else:
            expect = min(max(b.w, iv[0]), iv[1])
            assert a.w == pytest.approx(expect, rel=1e-9, abs=1e-9)
            fa = ground_force(chain, q, qd, a.tau)
            assert fa[1] >= f_min - 1e-6 and abs(fa[0]) <= mu * fa[1] + 1e-6
            counts["bounded"] += 1
    assert counts["inside"] >= 10 and counts["bounded"] >= 10, counts


def _pert_config(tmp_path, scale):
    """The default system with its [initialization.perturbation] scaled (written as a TOML file)."""
    import re
    from pathlib import Path
    src = Path(__file__).resolve().parents[1] / "orchestrator" / "default_system.toml"
    text, k = re.subn(r'^("q\[\d\]" = )(-?[0-9.]+)', lambda m: f"{m.group(1)}{scale * float(m.group(2))!r}",
                      src.read_text(), flags=re.M)
    assert k == 4
    cfg = tmp_path / f"pert{scale:g}.toml"
    cfg.write_text(text)
    return cfg


def test_default_law_stays_in_the_cone_from_twice_the_perturbation_through_the_fmus(tmp_path):
    """Issue 17's target through the FMUs (orchestrator in a subprocess, Gauss-Seidel, h = 1 ms):
    from twice the default perturbation the default law keeps grf_y > 0 and the friction ratio
    <= 0.6 over the whole step, with the plant's contact check in error mode (a lift-off or slip
    at mu = 0.8 would stop the run); without the bound (controller.lqr_mu = 0) the same run
    stops in its first step (the ground would have to pull)."""
    import json
    import subprocess
    import sys
    from fmpy.util import read_csv
    cfg = _pert_config(tmp_path, 2.0)
    base = [sys.executable, "-m", "orchestrator", "run", str(cfg), "--no-plots", "-q",
            "--set", "plant.contact_check=2"]
    p = subprocess.run(base + ["--out", str(tmp_path / "on")], capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    r = read_csv(str(tmp_path / "on" / "results.csv"))
    assert r["time"][-1] == pytest.approx(0.5, abs=1e-12)
    fy, ratio = r["grf_y"][1:], r["friction_ratio"][1:]
    print(f"bounded: min grf_y = {fy.min():.2f} N, max friction ratio = {ratio.max():.4f}")
    assert fy.min() > 0 and ratio.min() >= 0 and ratio.max() <= 0.6
    s = json.loads((tmp_path / "on" / "summary.json").read_text())["summary"]
    assert s["contact_violation_share"] == 0.0 and s["max_friction_ratio"] <= 0.6
    err = max(abs(r[f"q[{i}]"][-1] - r[f"q_ref[{i}]"][-1]) for i in range(1, 5))
    assert err <= 5e-3
    q = subprocess.run(base + ["--set", "controller.lqr_mu=0", "--out", str(tmp_path / "off")],
                       capture_output=True, text=True, timeout=900)
    assert q.returncode != 0
    text = q.stdout + q.stderr
    assert ("lift-off at the stance foot" in text or "slip at the stance foot" in text) and "t = 0.0 .. 0.001 s" in text


@pytest.mark.parametrize("n", [2, 4, 7])
def test_force_derivatives_against_finite_differences_of_ground_force(n):
    """ground_force_derivatives (the force in the state and the accelerations) composed with the
    forward dynamics' derivatives equals central differences of ground_force in q, qd and tau."""
    from plant_fmu.contact import ground_force_derivatives
    rng = np.random.default_rng(100 + n)
    chain = _chain(n, rng)
    for _ in range(3):
        q, qd, tau = rng.uniform(-1.5, 1.5, n), rng.uniform(-2, 2, n), rng.uniform(-20, 20, n - 1)
        qdd = chain.forward_dynamics(q, qd, tau)
        F, Fq, Fqd, Fqdd = ground_force_derivatives(chain, q, qd, qdd)
        np.testing.assert_allclose(F, ground_force(chain, q, qd, tau), rtol=1e-12, atol=1e-9)
        D = chain.mass_matrix(q)
        IDq, IDqd = chain.inverse_dynamics_derivatives(q, qd, qdd)
        S = np.vstack([np.zeros((1, n - 1)), np.eye(n - 1)])
        analytic = {"q": Fq - Fqdd @ np.linalg.solve(D, IDq), "qd": Fqd - Fqdd @ np.linalg.solve(D, IDqd),
                    "tau": Fqdd @ np.linalg.solve(D, S)}
        eps = 1e-6
        for name, x, size in (("q", q, n), ("qd", qd, n), ("tau", tau, n - 1)):
            fd = np.empty((2, size))
            for i in range(size):
                dx = np.zeros(size)
                dx[i] = eps
                args = {"q": q, "qd": qd, "tau": tau}
                args[name] = x + dx
                up = ground_force(chain, args["q"], args["qd"], args["tau"])
                args[name] = x - dx
                dn = ground_force(chain, args["q"], args["qd"], args["tau"])
                fd[:, i] = (up - dn) / (2 * eps)
            scale = max(1.0, np.abs(analytic[name]).max())
            np.testing.assert_allclose(analytic[name], fd, atol=1e-6 * scale, err_msg=name)
