"""References with a virtual input w_r != 0 (XiProfile), the periodic walking profile and the laws on them."""
import math

import numpy as np
import pytest

from controller_fmu.closed_loop import simulate
from controller_fmu.controller import GAController, embedding
from controller_fmu.periodic import biped_of, periodic_profile, symmetry_error
from controller_fmu.reference import (DesignError, XiProfile, design_reference, reference_from_profile)
from controller_fmu.sampled import SampledLQR
from controller_fmu.scenarios import default_scenario

SC = default_scenario()


@pytest.fixture(scope="module")
def periodic():
    return periodic_profile(SC.chain(), SC.ga_joint, SC.constraints, SC.step)


def test_profile_polynomials_are_the_integral_and_derivatives_of_xi3():
    p = XiProfile(-9.0, (30.0, -120.0, 50.0, -60.0))
    t = np.linspace(0.0, 0.5, 11)
    e = 1e-6
    for tt in t[1:-1]:
        x2, x3, x4, w = p.values(tt)
        assert (p.xi2(tt + e) - p.xi2(tt - e)) / (2 * e) == pytest.approx(x3, rel=1e-8)
        assert (p.xi3(tt + e) - p.xi3(tt - e)) / (2 * e) == pytest.approx(x4, rel=1e-8)
        assert (p.xi4(tt + e) - p.xi4(tt - e)) / (2 * e) == pytest.approx(w, rel=1e-7)
    assert p.xi2(0.0) == -9.0 and not p.passive
    assert XiProfile(-9.0, (30.0, -120.0)).passive
    with pytest.raises(DesignError, match="finite"):
        XiProfile(math.nan, (1.0,))


def test_the_pseudo_passive_profile_given_reproduces_the_designed_reference():
    co, _, lin = embedding(SC.chain(), SC.ga_joint, SC.constraints, SC.step)
    ref = design_reference(lin, SC.step)
    again = reference_from_profile(lin, SC.step, ref.profile)
    t = np.linspace(0.0, SC.step.T, 7)
    assert np.max(np.abs(again.sol(t) - ref.sol(t))) < 1e-12
    assert again.end_error < 1e-8


def test_a_profile_that_misses_the_end_posture_is_refused():
    co, _, lin = embedding(SC.chain(), SC.ga_joint, SC.constraints, SC.step)
    ref = design_reference(lin, SC.step)
    p = ref.profile
    off = XiProfile(p.xi2_0 + 0.3, p.c3)
    with pytest.raises(DesignError, match="rad away from"):
        reference_from_profile(lin, SC.step, off)
    with pytest.raises(DesignError, match="xi3\\(0\\)"):
        reference_from_profile(lin, SC.step, XiProfile(p.xi2_0, (p.c3[0] + 1.0, p.c3[1])))


def test_the_reference_of_a_profile_has_the_profiles_xi_along_it(periodic):
    """The integrated reference, mapped by the coordinate change (53), has the profile's xi2..xi4:
    the reference is a solution of (54) with w = w_r."""
    ctrl = GAController(SC.chain(), SC.ga_joint, periodic.constraints, SC.step,
                        profile=periodic.profile, theorem3=False)
    g = ctrl.coords.g
    for t in np.linspace(0.0, SC.step.T, 9):
        q, qd = ctrl.reference(t)
        xi = ctrl.lin.xi(q[0], q[g], qd[0], qd[g])
        x2, x3, x4, _ = periodic.profile.values(t)
        assert xi[1:] == pytest.approx([x2, x3, x4], abs=1e-7)
        assert ctrl.xi_reference(t) == pytest.approx(xi, abs=1e-7)


def test_the_periodic_profile_is_symmetric_and_repeats_xi2_xi4_through_the_impact(periodic):
    """The relabeled end equals the start to 1e-9 rad; the impact of the reference's end state gives
    back the start's xi2 and xi4 (the residual of the root finder, recomputed here independently)."""
    assert periodic.max_residual < 1e-9
    assert not periodic.profile.passive
    ctrl = GAController(SC.chain(), SC.ga_joint, periodic.constraints, SC.step,
                        profile=periodic.profile, theorem3=False)
    assert symmetry_error(ctrl) < 1e-9
    qT, qdT = ctrl.reference(SC.step.T)
    imp = biped_of(SC.chain()).impact(qT, qdT)
    g = ctrl.coords.g
    xp = ctrl.lin.xi(imp.q_plus[0], imp.q_plus[g], imp.qd_plus[0], imp.qd_plus[g])
    x0 = ctrl.xi_reference(0.0)
    assert xp[1] == pytest.approx(x0[1], abs=1e-8)       # xi2: angular momentum (on the manifold)
    assert xp[3] == pytest.approx(x0[3], abs=1e-7)       # xi4
    q0, qd0 = ctrl.reference(0.0)
    assert imp.q_plus == pytest.approx(q0, abs=1e-9)
    assert imp.qd_plus[[0, 2]] == pytest.approx(qd0[[0, 2]], abs=1e-8)   # q1 and hip rates
    # the pseudo-passive step of the same postures is not periodic: xi2+ misses by ~2.7 kg m2/s
    c0 = GAController(SC.chain(), SC.ga_joint, SC.constraints, SC.step)
    q0T, qd0T = c0.reference(SC.step.T)
    imp0 = biped_of(SC.chain()).impact(q0T, qd0T)
    xp0 = c0.lin.xi(imp0.q_plus[0], imp0.q_plus[g], imp0.qd_plus[0], imp0.qd_plus[g])
    assert abs(xp0[1] - c0.xi_reference(0.0)[1]) > 0.1


@pytest.mark.parametrize("law", ["theorem3", "lqr"])
def test_both_laws_track_a_reference_with_w_r(periodic, law):
    """From a perturbed start both time-indexed laws end the w_r step near its end posture; without
    the feedforward w_r (the LQR designed as if w_r = 0) it ends farther off."""
    ctrl = GAController(SC.chain(), SC.ga_joint, periodic.constraints, SC.step,
                        profile=periodic.profile, theorem3=(law == "theorem3"))
    q0, qd0 = ctrl.reference(0.0)
    q0 = q0 + np.array([0.0, 0.01, -0.01, 0.01])
    law_obj = ctrl if law == "theorem3" else SampledLQR(ctrl, 1e-3)
    r = simulate(law_obj, SC.chain(), q0, qd0, SC.step.T, h=1e-3)
    qT, _ = ctrl.reference(SC.step.T)
    err = float(np.max(np.abs(r.q[-1] - qT)))
    if law == "theorem3":
        # Theorem 3 (theta = 20) ends ~2e-2 rad off from this start on the pseudo-passive step too
        c0 = GAController(SC.chain(), SC.ga_joint, SC.constraints, SC.step)
        a0, b0 = c0.reference(0.0)
        r0 = simulate(c0, SC.chain(), a0 + (q0 - ctrl.reference(0.0)[0]), b0, SC.step.T, h=1e-3)
        err0 = float(np.max(np.abs(r0.q[-1] - c0.reference(SC.step.T)[0])))
        assert r.status == 0 and err < 1.2 * err0 and err < 0.03, (r.message, err, err0)
        return
    assert r.status == 0 and err < 5e-3, (r.message, err)


def test_the_lqr_realizes_w_r_as_feedforward(periodic):
    """From the reference's start the LQR follows the w_r step to 2e-4 rad all along; with the
    feedforward w_r taken out of its table (as if designed for w_r = 0) the error grows > 10x."""
    ctrl = GAController(SC.chain(), SC.ga_joint, periodic.constraints, SC.step,
                        profile=periodic.profile, theorem3=False)
    q0, qd0 = ctrl.reference(0.0)
    errs = []
    for keep in (True, False):
        law = SampledLQR(ctrl, 1e-3)
        if not keep:
            wr = np.array([ctrl.ref.w(float(t)) for t in law.t_grid[:-1]])
            g = list(law._gains)
            g[1] = (law.kff + wr).tolist()
            law._gains = tuple(g)
        r = simulate(law, SC.chain(), q0, qd0, SC.step.T, h=1e-3)
        assert r.status == 0, r.message
        errs.append(max(float(np.max(np.abs(q - ctrl.reference(t)[0]))) for t, q in zip(r.t, r.q)))
    assert errs[0] < 2e-4 and errs[1] > 10 * errs[0], errs


def test_theorem3_law_is_refused_on_a_design_without_its_checks(periodic):
    ctrl = GAController(SC.chain(), SC.ga_joint, periodic.constraints, SC.step,
                        profile=periodic.profile, theorem3=False)
    q0, qd0 = ctrl.reference(0.0)
    with pytest.raises(DesignError, match="Theorem 3"):
        ctrl.evaluate(0.0, q0, qd0)
    SampledLQR(ctrl, 1e-3).evaluate(0.0, q0, qd0)       # the LQR runs on it


def test_xi3_shape_keeps_the_end_values_and_is_what_the_fmu_parameters_give():
    """xi3_r(t) = xi3(0) + (xi3(T) - xi3(0)) t/T + t (T - t) S(t): the shape moves the middle of the
    step, not its ends; the controller's xi3_shape[k] parameters design that reference (xi2(0) found
    again), and all zeros are the pseudo-passive step."""
    from controller_fmu.reference import shape_coefficients
    from controller_fmu.runtime import default_parameters, design_controller
    T, a, b, S = 0.5, 30.0, -28.0, (40.0, -90.0)
    c = shape_coefficients(a, b, T, S)
    p = XiProfile(-9.0, c)
    for t in np.linspace(0.0, T, 6):
        assert p.xi3(t) == pytest.approx(a + (b - a) * t / T + t * (T - t) * (S[0] + S[1] * t), abs=1e-12)
    assert shape_coefficients(a, b, T, (0.0, 0.0)) == shape_coefficients(a, b, T) == [a, (b - a) / T]
    params = default_parameters(4)
    base = design_controller(params, 4)
    params["xi3_shape[1]"] = 20.0
    shaped = design_controller(params, 4)
    for t in (0.0, SC.step.T):
        assert shaped.ctrl.ref.xi3(t) == pytest.approx(base.ctrl.ref.xi3(t), abs=1e-9)
    mid = 0.5 * SC.step.T
    assert shaped.ctrl.ref.xi3(mid) - base.ctrl.ref.xi3(mid) == pytest.approx(20.0 * mid * mid, abs=1e-9)
    assert shaped.ctrl.ref.end_error < 1e-8 and shaped.ctrl.ref.xi2_0 != base.ctrl.ref.xi2_0
    assert base.ctrl.ref.passive and not shaped.ctrl.ref.passive
