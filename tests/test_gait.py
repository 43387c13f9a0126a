"""Designed gaits: the Bezier curves, the hybrid zero dynamics of a gait against independent models, and the
hybrid invariance the designer builds in.

Independent checks: the Bernstein basis against de Casteljau and finite differences; the profile's torques
against the chain's own inverse dynamics and its ground force against plant_fmu.contact; the heel strike at the
gait's end against the plant's impact (plant_fmu.walking.Biped.impact, its own derivation); the whole step
against a simulation of the walking plant (walk_step) tracking the designed trajectory by computed torque.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_fmu.bezier import BezierConstraint, bernstein, bezier, elevate
from controller_fmu.gait import Gait, GaitError, gait_profile, hybrid_invariance_error
from controller_fmu.gait_library import default_gait, library_design, library_gaits
from plant_fmu.contact import ground_force
from plant_fmu.mechanics import LinkChain
from plant_fmu.walking import Biped, WalkState, relabel, walk_step


def biped(n=4, slope=0.0):
    p = LinkChain.default(n).parameters()
    return Biped(p["m"], p["l"], p["lc"], p["J"], p["g"], slope=slope)


@pytest.fixture(scope="module")
def gait4():
    g = default_gait(4)
    assert g is not None, "the shipped 4-link gait is missing (controller_fmu/gaits/links4_default.json)"
    return g


@pytest.fixture(scope="module")
def prof4(gait4):
    return gait_profile(gait4, biped(4), samples=161)


# ------------------------------------------------------------------------------------------ Bezier

def test_bernstein_basis_matches_de_casteljau_and_finite_differences():
    rng = np.random.default_rng(1)
    a = rng.normal(size=7)
    u = np.array([-0.2, 0.0, 0.13, 0.5, 0.91, 1.0, 1.15])
    B = bernstein(6, u, derivatives=3)
    for i, x in enumerate(u):
        dc = bezier(a, x)
        for d in range(4):
            assert B[d][i] @ a == pytest.approx(dc[d], rel=1e-12, abs=1e-12)
        e = 1e-5
        fd1 = (bezier(a, x + e)[0] - bezier(a, x - e)[0]) / (2 * e)
        assert dc[1] == pytest.approx(fd1, rel=1e-8, abs=1e-8)
    # the ends: values and slopes from the first and last two coefficients
    assert bezier(a, 0.0)[0] == pytest.approx(a[0], abs=1e-15) and bezier(a, 1.0)[0] == pytest.approx(a[-1], abs=1e-15)
    assert bezier(a, 0.0)[1] == pytest.approx(6 * (a[1] - a[0]), rel=1e-13)
    assert bezier(a, 1.0)[1] == pytest.approx(6 * (a[6] - a[5]), rel=1e-13)


def test_degree_elevation_is_exact_and_the_constraint_form_agrees():
    a = np.array([0.3, -0.1, 0.4, 0.2, -0.5])
    e = elevate(a, 7)
    u = np.linspace(-0.1, 1.1, 23)
    B4, B7 = bernstein(4, u), bernstein(7, u)
    for d in range(3):
        assert np.max(np.abs(B4[d] @ a - B7[d] @ e)) < 1e-13
    with pytest.raises(ValueError, match="cannot lower"):
        elevate(a, 3)
    c = BezierConstraint(a, 2.7, 3.5)
    for x in u:
        h = 2.7 + 0.8 * x
        v = c(h)
        ref = bezier(a, x)
        assert v[0] == pytest.approx(ref[0], abs=1e-13)
        assert v[1] == pytest.approx(ref[1] / 0.8, rel=1e-11, abs=1e-12)
        assert v[2] == pytest.approx(ref[2] / 0.64, rel=1e-10, abs=1e-11)
        assert c.d3(h) == pytest.approx(ref[3] / 0.512, rel=1e-9, abs=1e-10)


def test_a_malformed_gait_is_refused_naming_the_part():
    with pytest.raises(GaitError, match="exactly the joints"):
        Gait([0.1, 0.0], [2.8, 3.5], {2: [0.1, 0.2], 5: [0.0, 0.1]}, 3)
    with pytest.raises(GaitError, match="qga"):
        Gait([0.1, 0.0], [2.8, 2.8], {2: [0.1, 0.2], 4: [0.0, 0.1]}, 3)
    with pytest.raises(GaitError, match=r"phi\[4\]\[2\] = nan"):
        Gait([0.1, 0.0], [2.8, 3.5], {2: [0.1, 0.2], 4: [0.0, float("nan")]}, 3)


def test_parameters_round_trip_at_the_fmu_degree(gait4):
    p = gait4.to_parameters()
    assert len(p) == 8 * 2 + 8 * 2
    back = Gait.from_parameters(dict(p, **{f"gait_phi[3,{k}]": 0.0 for k in range(1, 9)}), 4, 3)
    s = np.linspace(0.0, 1.0, 31)
    for a, b in zip(gait4.curve(s), back.curve(s)):
        assert np.max(np.abs(a - b)) < 1e-12


# ------------------------------------------------------------------------------------------ the profile

def test_the_profile_obeys_the_chains_own_dynamics(gait4, prof4):
    pr, ch = prof4, biped(4).chain
    assert pr.exists
    for i in range(0, pr.s.size, 10):
        u = ch.inverse_dynamics(pr.q[i], pr.qd[i], pr.qdd[i])
        # the pivot is unactuated: its generalized force vanishes along the zero dynamics
        assert abs(u[0]) < 1e-9 * (1 + np.abs(u).max())
        assert np.max(np.abs(u[1:] - pr.tau[i])) < 1e-9 * (1 + np.abs(u).max())
        F = ground_force(ch, pr.q[i], pr.qd[i], pr.tau[i])
        assert np.max(np.abs(F - pr.grf[i])) < 1e-7 * (1 + np.abs(F).max())
    # the fixed point of the step-to-step map of zeta = H^2 / 2
    assert pr.zeta_plus == pytest.approx(pr.delta ** 2 * (pr.zeta_plus + pr.gain), rel=1e-12)
    # H = D[0, :] qd along the gait: the real angular momentum about the stance foot
    for i in (0, 40, 120, pr.s.size - 1):
        H = ch.mass_matrix(pr.q[i])[0] @ pr.qd[i]
        assert H == pytest.approx(pr.momentum[i], rel=1e-10)


def test_the_profile_converges_with_the_grid(gait4, prof4):
    coarse = gait_profile(gait4, biped(4), samples=61)
    assert coarse.period == pytest.approx(prof4.period, rel=1e-9)
    # |tau qd| has kinks where a joint reverses: the work converges algebraically (61 points: 1e-3)
    assert coarse.cost_of_transport == pytest.approx(prof4.cost_of_transport, rel=2e-3)


def test_the_heel_strike_maps_the_gaits_end_onto_its_start(gait4, prof4):
    """Hybrid invariance, through the plant's own impact (Biped.impact): posture by symmetry, rates by the start
    tangent, to rounding."""
    b = biped(4)
    res = b.impact(prof4.q[-1], prof4.qd[-1])
    assert np.max(np.abs(res.q_plus - prof4.q[0])) < 1e-12
    assert np.max(np.abs(res.qd_plus - prof4.qd[0])) < 1e-10 * np.abs(prof4.qd[0]).max()
    err = hybrid_invariance_error(gait4, b)
    assert err["angle"] < 1e-12 and err["rate"] < 1e-10 * err["rate_scale"]


def test_the_designed_step_is_walked_by_the_plant(gait4, prof4):
    """The whole step through the walking plant (walk_step, adaptive DP5 with the impact located by Brent's
    method), tracking the designed trajectory by computed torque at 0.2 ms: the heel strike comes at the
    designed period and lands on the designed start."""
    from scipy.interpolate import CubicSpline
    b = biped(4)
    dense = gait_profile(gait4, b, samples=401)
    t = dense.t
    qs, qds, taus = CubicSpline(t, dense.q), CubicSpline(t, dense.qd), CubicSpline(t, dense.tau)
    st = WalkState(dense.q[0].copy(), dense.qd[0].copy())
    h, tt = 2e-4, 0.0
    kp, kd = 300.0 ** 2, 600.0
    while tt < 1.5 * dense.period:
        tr = min(tt + 0.5 * h, t[-1])
        D = b.chain.mass_matrix(st.q)
        e, ed = st.q - qs(tr), st.qd - qds(tr)
        tau = taus(tr) + D[1:, 1:] @ (-kp * e[1:] - kd * ed[1:])
        r = walk_step(b, st, tau, tt, h)
        st, tt = r.state, tt + h
        if r.impacts:
            te, res = r.impacts[0]
            assert te == pytest.approx(dense.period, rel=2e-4)
            # to the tracking's accuracy (a broken hybrid invariance is off by 0.1 and more)
            assert np.max(np.abs(res.q_plus - dense.q[0])) < 1e-3
            assert np.max(np.abs(res.qd_plus - dense.qd[0])) < 3e-2
            break
    else:
        pytest.fail("no heel strike")


def test_the_shipped_gaits_are_what_their_files_say():
    """Every shipped gait, evaluated anew: periodic at its speed, hybrid invariant, inside its limits."""
    lib = library_gaits()
    assert {"links2_default", "links4_default", "links6_default"} <= set(lib)
    for name, d in lib.items():
        g = Gait.from_dict(d["gait"])
        req = d["request"]
        p = req["plant"]
        b = Biped(p["m"], p["l"], p["lc"], p["J"], p["g"], m_hip=p["m_hip"], slope=req["slope"], mu=req["mu"])
        pr = gait_profile(g, b, samples=161)
        assert pr.exists, name
        assert pr.speed == pytest.approx(req["speed"], rel=2e-2), name
        assert pr.period == pytest.approx(d["step_period"], rel=1e-6), name
        assert pr.cost_of_transport == pytest.approx(d["cost_of_transport"], rel=1e-6), name
        assert np.max(np.abs(pr.tau)) <= req["tau_max"], name
        ratio = np.abs(pr.grf_tangential) / pr.grf_normal
        assert ratio.max() <= req["mu"] + 1e-6 and pr.grf_normal.min() > 0, name
        assert pr.margin >= req.get("momentum_margin", 0.25) - 1e-6, name
        near = req.get("near")
        if near:                # a gait set's member: the post-impact joints and rates near the main gait's
            tq, tqd = near["tolerance"]
            assert np.all(np.abs(pr.q[0][1:] - near["q"][1:]) <= tq + 1e-6), name
            assert np.all(np.abs(pr.qd[0] - near["qd"]) <= tqd + 1e-6), name
        err = hybrid_invariance_error(g, b)
        assert err["angle"] < 1e-10 and err["rate"] < 1e-9 * err["rate_scale"], name
        if g.n >= 4:
            tf = pr.t / pr.period
            mid = (tf >= 0.2) & (tf <= 0.8)
            assert pr.foot_height[mid].min() >= req["clearance"] - 1e-6, name
            assert pr.foot_height[1:-1].min() > 0, name
            assert pr.knee_offset.min() >= 0, name
        assert d["status"] == 0 and d["max_abs_eigenvalue"] is not None and d["max_abs_eigenvalue"] <= 0.5, name
        assert library_design(name) is d
