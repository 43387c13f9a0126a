"""The designed-gait law off its design (issue "Walking in the world"): the post-impact correction along the phase,
the GA joint held past the gait's end, and walks on ground the controller is not told, with a plant that is not its
model, pushed (the library's loop of the two FMUs' cores, the same numbers as the FMUs: tests/test_walk_loop.py)."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from controller_fmu.gait_cli import gait_system
from controller_fmu.gait_design import GaitDesign
from controller_fmu.gait_library import library_design
from controller_fmu.runtime import ParameterError, default_parameters, design_controller, validate_parameters

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def design():
    return library_design("links4_default")


@pytest.fixture(scope="module")
def law(design):
    sysd = gait_system(GaitDesign.from_summary(design))
    p = default_parameters(4)
    p.update(sysd["controller"])
    return design_controller(p, 4)


@pytest.fixture(scope="module")
def world():
    spec = importlib.util.spec_from_file_location("world_targets", ROOT / "benchmarks" / "world_targets.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _off_gait_state(law, design):
    """A post-impact state off the gait: the gait's start with every joint and rate moved."""
    q = np.array(design["start_posture"]) + np.array([0.03, -0.08, 0.1, 0.05])
    qd = np.array(design["start_rates"]) * 0.9 + np.array([0.0, 0.4, -0.3, 0.5])
    return q, qd


def test_the_correction_starts_at_the_post_impact_errors_and_their_rates(law, design):
    """At the step's start the corrected output and constraint errors are zero in value and rate: the law starts
    from where the heel strike left the walker (the errors' time rates from the chain rule, independently)."""
    assert law.correction == 0.5
    q, qd = _off_gait_state(law, design)
    state = law.step_start(q, qd)
    corr = state[3]
    errs = law.errors(q, qd)
    g = law._g
    d11, d12 = law.fast.d11_d12(float(q[g]))[:2]
    x1d = (d11 * qd[0] + d12 * qd[g]) / d11
    c = law._correction(corr, law.phase_of(q), x1d, 0.0)
    assert len(c) == len(errs) == 3
    for (e, ed), (cv, cd, _) in zip(errs, c):
        assert abs(e) > 1e-3                     # the state is off the gait
        assert cv == pytest.approx(e, abs=1e-12)
        assert cd == pytest.approx(ed, rel=1e-9, abs=1e-12)


def test_the_correction_ends_at_its_phase_with_zero_value_rate_and_curvature(law, design):
    q, qd = _off_gait_state(law, design)
    corr = law.step_start(q, qd)[3]
    sig0, span, _ = corr
    end = law.x1_0 + (sig0 + span) * law._dx
    for x in (end, end + 0.1 * law._dx):
        assert law._correction(corr, x, 1.3, 0.7) == [(0.0, 0.0, 0.0)] * 3
    # just before the end: value, rate and curvature of the quintic all vanish continuously (O(du^3), O(du^2), O(du))
    du = 1e-3
    x = law.x1_0 + (sig0 + span * (1 - du)) * law._dx
    for v, d, dd in law._correction(corr, x, 1.3, 0.0):
        assert abs(v) < 1e-6 and abs(d) < 1e-3 and abs(dd) < 1.0


def test_past_the_gaits_end_the_ga_joint_is_braked_to_rest(law):
    """Beyond the end (a late heel strike) the path's GA joint angle joins the gait's end with the same value and
    rate, its rate falls linearly to zero over HOLD_END_SPAN of the phase, then it holds."""
    from controller_fmu import gait_law
    end = law.x1_T
    inside = law.path(end)
    at = law.path(end + 1e-12 * law._dx)
    assert at[3] == pytest.approx(inside[3], abs=1e-8)
    assert at[4] == pytest.approx(inside[4], rel=1e-6)
    E = gait_law.HOLD_END_SPAN * law._dx
    half = law.path(end + 0.5 * E)
    assert half[4] == pytest.approx(0.5 * inside[4], rel=1e-9)
    after = law.path(end + 2.0 * E)
    assert after[4] == 0.0 and after[5] == 0.0
    assert after[3] == pytest.approx(inside[3] + inside[4] * E / 2.0, rel=1e-12)


def test_correction_phase_is_validated():
    p = default_parameters(4)
    for bad in (-0.1, 1.5, float("nan")):
        p["correction_phase"] = bad
        with pytest.raises(ParameterError, match="correction_phase"):
            validate_parameters(p, 4)


@pytest.mark.parametrize("case", [dict(slope=0.05), dict(slope=-0.02), dict(mass=(1.1, 0.9)),
                                  dict(push=(0.3, 30.0, 0.1))],
                         ids=["downhill 0.05 untold", "uphill 0.02 untold", "shins x1.1 thighs x0.9", "push 3 N s"])
def test_the_default_walker_walks_off_its_design(world, design, case):
    """Ten steps (a push: after the fifth heel strike), the torques inside 80 N m."""
    r = world.run_case(design, 10, **case)
    assert r["steps"] == 10, r["message"]
    assert r["peak_torque"] <= 80.0
    assert 0.6 < r["speed"] < 1.0


def test_without_the_hold_the_untold_downhill_falls(world, design, monkeypatch):
    """The hold past the gait's end is what walks the downhill: without it the legs keep spreading."""
    from controller_fmu import gait_law
    monkeypatch.setattr(gait_law, "HOLD_END", False)
    r = world.run_case(design, 10, slope=0.05)
    assert r["steps"] < 10


def test_the_designers_robustness_options_are_checked_and_part_of_the_request():
    """--landing and --momentum-margin: out of range is refused naming the field; a changed value is another
    request (another cache key), the defaults keep the shipped gaits' keys."""
    from controller_fmu.gait_design import GaitDesignError, GaitRequest
    for kw, name in ((dict(landing=0.5), "landing"), (dict(landing=-0.01), "landing"),
                     (dict(momentum_margin=1.2), "momentum_margin"), (dict(momentum_margin=float("nan")), "momentum_margin"),
                     (dict(touchdown_speed=-1.0), "touchdown_speed"), (dict(touchdown_speed="fast"), "touchdown_speed"),
                     (dict(path_curvature=0.0), "path_curvature"), (dict(path_curvature=float("inf")), "path_curvature")):
        with pytest.raises(GaitDesignError, match=name):
            GaitRequest(n=4, **kw)
    base = GaitRequest(n=4)
    assert GaitRequest(n=4, momentum_margin=0.65).key(code=False) != base.key(code=False)
    assert GaitRequest(n=4, landing=0.012).key(code=False) != base.key(code=False)
    assert GaitRequest(n=4, touchdown_speed=1.0).key(code=False) != base.key(code=False)
    assert GaitRequest(n=4, path_curvature=30.0).key(code=False) != base.key(code=False)
    d = library_design("links4_default")
    assert GaitRequest(**d["request"]).key(code=False) == base.key(code=False)


def test_the_touchdown_limit_holds_on_the_gait_it_designs():
    """The touchdown constraint measures the swing foot's speed along the ground from the gait's own states: on the
    shipped gait (no limit) it reads the 1.9-2.0 m/s of a least-work swing, independently of Biped.foot."""
    from controller_fmu.gait import gait_profile
    from controller_fmu.gait_design import GaitRequest, _Problem
    d = library_design("links4_default")
    des = GaitDesign.from_summary(d)
    req = GaitRequest(**dict(d["request"], touchdown_speed=1.0))
    prob = _Problem(req, req.samples)
    pr = gait_profile(des.gait, prob.biped, samples=51)
    g = prob._touchdown(pr)
    # independent: the foot's velocity by finite differences of its position along the gait
    s = np.asarray(pr.s)
    i = int(np.nonzero(s >= 0.9)[0][0])
    l = np.array(prob.biped.chain.l)
    def foot_x(q):
        return -(l * np.sin(np.cumsum(q))).sum()
    qa, qb = pr.q[i] - 1e-6 * pr.qd[i], pr.q[i] + 1e-6 * pr.qd[i]
    vx = (foot_x(qb) - foot_x(qa)) / 2e-6
    assert g[0] == pytest.approx((1.0 - abs(vx)) / 1.0, rel=1e-6)
    assert np.all(g < 0)          # the least-work gait breaks a 1 m/s limit everywhere there


def test_the_path_curvature_is_the_laws_own():
    """The designer's H''(xi1) (from the mass matrix's first row along the gait) is the curvature of the path that
    the law tracks (the derivative of its Chebyshev table in xi1, an independent construction): on the shipped gait
    both read a turn of about 120 right after the strike and agree to 2 % of it along the step."""
    from controller_fmu.gait import gait_profile
    from controller_fmu.gait_design import GaitRequest, _Problem
    from controller_fmu.gait_law import GaitLaw
    from controller_fmu.gait_library import default_gait
    from plant_fmu.mechanics import LinkChain, default_parameters
    d = library_design("links4_default")
    des = GaitDesign.from_summary(d)
    req = GaitRequest(**dict(d["request"], path_curvature=30.0))
    prob = _Problem(req, 101)
    pr = gait_profile(des.gait, prob.biped, samples=101)
    H2 = prob._path_curvature(pr)
    p = default_parameters(4)
    law = GaitLaw(LinkChain(p["m"], p["l"], p["lc"], p["J"], 9.81), default_gait(4))
    xi1 = np.array([pr.q[i, 0] + law.lin.F(pr.q[i, law._g]) for i in range(pr.s.size)])
    H2_law = np.array([law.path(x)[5] for x in xi1])
    early = pr.s < 0.15
    assert 100.0 < np.abs(H2_law[early]).max() < 140.0
    assert np.abs(H2[early]).max() == pytest.approx(np.abs(H2_law[early]).max(), rel=0.02)
    mid = (pr.s > 0.05) & (pr.s < 0.95)
    assert np.max(np.abs(H2[mid] - H2_law[mid])) <= 0.02 * np.abs(H2_law).max()


@pytest.fixture(scope="module")
def robust():
    from controller_fmu.gait_library import gait_set_of
    return library_design("links4_robust"), gait_set_of("links4_robust")


def test_the_robust_walker_ships_a_gait_set_over_slopes(robust):
    main, members = robust
    assert [m["request"]["slope"] for m in members] == [-0.05, -0.025, 0.0125, 0.025]
    for m in members:
        for k in ("n", "speed", "plant", "touchdown_speed", "path_curvature"):
            assert m["request"][k] == main["request"][k], k
    # the downhill gait is one family with the main gait (its post-impact state near the main gait's)
    assert members[2]["request"]["near"]["q"] == members[3]["request"]["near"]["q"] == main["start_posture"]


@pytest.mark.slow
def test_the_gait_set_walks_the_untold_uphill_that_its_main_gait_alone_cannot(world, robust):
    """A 0.05 rad uphill the controller is not told: the main gait alone stalls in its second step; with the set (the
    slope measured from the posture at each strike, the uphill gait run) it walks 10 strikes at the gait's speed."""
    main, members = robust
    alone = world.run_case(main, 10, slope=-0.05)
    assert alone["steps"] < 3, alone
    r = world.run_case(main, 10, slope=-0.05, members=members)
    assert r["steps"] == 10, r
    assert r["speed"] == pytest.approx(0.8, rel=0.05)
    assert r["min_normal"] > 0
