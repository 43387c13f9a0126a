"""The walking plant's library: heel-strike guard, impact map, relabeling, event location, falls, and the
passive compass gait's limit cycle (Goswami, Thuilot, Espiau 1996 parameters, as Drake's example).

Independent checks: the impact map against a momentum-balance formulation (the angular momentum of every
sub-chain about the joint that joins it to the rest is conserved, the whole walker's about the impact point),
written here from the link kinematics only; conservation laws; the same event located from two different
communication steps.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from plant_fmu.gait import find_periodic_gait, step_map
from plant_fmu.mechanics import LinkChain, ParameterError
from plant_fmu.walking import Biped, FallError, ImpactError, WalkState, relabel, walk_step

#: the classic passive compass gait (point-mass legs at 0.5 m from the foot, hip mass 10 kg)
GOSWAMI = dict(m=[5.0, 5.0], l=[1.0, 1.0], lc=[0.5, 0.5], J=[0.0, 0.0], m_hip=10.0, slope=0.0525)
#: a post-impact state near its limit cycle (found by simulating from a rough guess)
GOSWAMI_GUESS = ([0.2185, 2.5996], [-1.094, 0.7116])


def goswami():
    p = dict(GOSWAMI)
    return Biped(p.pop("m"), p.pop("l"), p.pop("lc"), p.pop("J"), **p)


def knee_walker(m_hip=0.0, slope=0.0):
    p = LinkChain.default(4).parameters()
    return Biped(p["m"], p["l"], p["lc"], p["J"], p["g"], m_hip=m_hip, slope=slope)


@pytest.fixture(scope="module")
def gait():
    g = find_periodic_gait(goswami(), *GOSWAMI_GUESS)
    assert g.converged, g.message
    return g


def _pre_impact(b: Biped, rng):
    """A pre-impact state: a step's worth of the passive compass gait, or for the knee walker a
    configuration with the swing foot on the ground in front, moving down."""
    n = b.n
    if n == 2:
        r = step_map(b, *GOSWAMI_GUESS)
        return r.impact.q_minus, r.impact.qd_minus
    # symmetric stance: stance shin/thigh straight at -0.25 rad, swing leg mirrored about the normal
    q = np.array([-0.25 - b.slope, -0.1, math.pi + 0.5, 0.1])
    # adjust the hip so that the swing foot is on the ground (1-D Newton on the foot height)
    for _ in range(50):
        d = b.heel_strike_guard(q, np.zeros(n))[0]
        e = 1e-7
        qq = q.copy()
        qq[2] += e
        q[2] -= d / ((b.heel_strike_guard(qq, np.zeros(n))[0] - d) / e)
    qd = np.array([-1.2, 0.3, 1.5, -0.4]) + 0.1 * rng.normal(size=n)
    return q, qd


def _sub_momentum(chain: LinkChain, q, qd, links, about, base=(0.0, 0.0)):
    """Angular momentum of the links ``links`` (0-based) of a chain pinned at ``base`` about ``about``,
    from the link kinematics (independent of plant_fmu.walking)."""
    th = np.cumsum(q)
    thd = np.cumsum(qd)
    p = np.array(base, dtype=float)
    v = np.zeros(2)
    H = 0.0
    for i in range(chain.n):
        u = np.array([-math.sin(th[i]), math.cos(th[i])])
        du = np.array([-math.cos(th[i]), -math.sin(th[i])]) * thd[i]
        c, vc = p + chain.lc[i] * u, v + chain.lc[i] * du
        if i in links:
            r = c - np.asarray(about, dtype=float)
            H += chain.m[i] * (r[0] * vc[1] - r[1] * vc[0]) + chain.J[i] * thd[i]
        p, v = p + chain.l[i] * u, v + chain.l[i] * du
    return H


def _joint_position(chain: LinkChain, q, j, base=(0.0, 0.0)):
    """Position of chain joint j (1-based; joint 1 is the base)."""
    if j == 1:
        return np.array(base, dtype=float)
    x, y = chain.link_ends(q)
    return np.array(base, dtype=float) + np.array([x[j - 2], y[j - 2]])


# ------------------------------------------------------------------ the impact map

@pytest.mark.parametrize("which", ["compass", "knee", "knee_hip_mass_slope"])
def test_impact_conserves_angular_momentum_and_stops_the_new_stance_foot(which):
    b = {"compass": goswami, "knee": knee_walker,
         "knee_hip_mass_slope": lambda: knee_walker(m_hip=3.0, slope=0.04)}[which]()
    q, qd = _pre_impact(b, np.random.default_rng(1))
    res = b.impact(q, qd)
    foot = res.new_stance_foot
    H_pre = b.angular_momentum(q, qd, about=foot)
    # after the impact the walker is the relabeled chain pinned at the new stance foot
    H_post = b.angular_momentum(res.q_plus, res.qd_plus, about=(0.0, 0.0))
    assert abs(H_post - H_pre) <= 1e-12 * max(1.0, abs(H_pre))
    # plastic, no slip: the new stance foot is at rest (old labels: base velocity + foot Jacobian rates)
    J = b._foot_jacobian(q)
    v_foot = res.trailing_foot_velocity + J @ res.qd_plus_old
    assert np.abs(v_foot).max() <= 1e-12 * max(1.0, np.abs(qd).max())
    assert res.energy_loss > 0 and res.impulse_normal > 0 and res.trailing_foot_velocity @ b.normal >= 0


@pytest.mark.parametrize("which", ["compass", "knee_hip_mass"])
def test_impact_map_equals_a_momentum_balance_formulation(which):
    """Post-impact rates from n angular-momentum balances (sub-chain j..n of the new chain about its joint j;
    the whole walker about the impact point), solved independently, equal the impact map's."""
    b = goswami() if which == "compass" else knee_walker(m_hip=2.5, slope=0.03)
    n = b.n
    q, qd = _pre_impact(b, np.random.default_rng(2))
    res = b.impact(q, qd)
    qp = res.q_plus
    foot = res.new_stance_foot                      # new base, relative to the old stance foot
    old, new = b.chain, b.chain                     # the same lumped parameters (symmetric legs)
    A = np.zeros((n, n))
    rhs = np.zeros(n)
    for j in range(1, n + 1):
        about = _joint_position(new, qp, j, base=foot)
        links_new = list(range(j - 1, n))
        links_old = [n - 1 - i for i in links_new]
        rhs[j - 1] = _sub_momentum(old, q, qd, links_old, about)
        for c in range(n):
            e = np.zeros(n)
            e[c] = 1.0
            A[j - 1, c] = _sub_momentum(new, qp, e, links_new, about, base=foot)
    qd_balance = np.linalg.solve(A, rhs)
    np.testing.assert_allclose(qd_balance, res.qd_plus, rtol=1e-10, atol=1e-12)


def test_relabeling_twice_is_the_identity():
    rng = np.random.default_rng(4)
    for n in (2, 4, 6):
        k = n // 2
        for _ in range(20):
            q = rng.uniform(-3, 3, n)
            q[k] = rng.uniform(0.1, 2 * math.pi)     # the hip, in its canonical range (0, 2 pi]
            qd = rng.normal(size=n)
            q1, qd1 = relabel(q, qd, k)
            q2, qd2 = relabel(q1, qd1, k)
            np.testing.assert_allclose(q2, q, rtol=0, atol=1e-14)
            np.testing.assert_allclose(qd2, qd, rtol=0, atol=1e-14)
            assert -math.pi < q1[0] <= math.pi and 0 < q1[k] <= 2 * math.pi


def test_relabeling_keeps_the_configuration():
    """The relabeled chain, pinned at the old swing foot, has its links where they were."""
    b = knee_walker()
    q = np.array([-0.2, -0.1, math.pi + 0.5, 0.1])
    qp, _ = relabel(q, np.zeros(4), 2)
    pts_old = np.vstack([[0.0, 0.0], b.points(q)])
    foot = pts_old[-1]
    pts_new = foot + np.vstack([[0.0, 0.0], b.points(qp)])
    np.testing.assert_allclose(pts_new[::-1], pts_old, atol=1e-14)


def test_invalid_impact_is_refused():
    b = goswami()
    q, qd = _pre_impact(b, np.random.default_rng(0))
    with pytest.raises(ImpactError, match="would slip"):
        Biped(*[GOSWAMI[k] for k in ("m", "l", "lc", "J")], m_hip=10.0, slope=0.0525, mu=0.05).impact(q, qd)
    # swing foot moving up at the "impact": the ground would have to pull
    with pytest.raises(ImpactError, match="pull|pushed into the ground"):
        b.impact(q, -qd)


# ------------------------------------------------------------------ events

def test_event_location_does_not_depend_on_the_communication_step():
    b = goswami()
    out = {}
    for h in (1e-3, 1e-2):
        st = WalkState(np.array(GOSWAMI_GUESS[0]), np.array(GOSWAMI_GUESS[1]))
        t, k = 0.0, 0
        while True:
            r = walk_step(b, st, [0.0], t, h)
            st = r.state
            k += 1
            t = k * h
            if r.impacts:
                te, res = r.impacts[0]
                out[h] = (te, res.q_plus, res.qd_plus, st.q, st.qd, t)
                break
    (ta, qa, qda, *_), (tb, qb, qdb, *_) = out[1e-3], out[1e-2]
    assert abs(ta - tb) <= 1e-10
    assert np.abs(qa - qb).max() <= 1e-9 and np.abs(qda - qdb).max() <= 1e-9


def test_no_impact_right_after_the_swap_and_scuffs_are_counted(gait):
    """Just after a heel strike both feet are on the ground: no second impact at t = 0+; the compass
    gait's swing foot passes below the ground at mid-swing: a scuff, counted, not an impact."""
    b = goswami()
    st = WalkState(gait.q.copy(), gait.qd.copy())
    d, dd, s = b.heel_strike_guard(st.q, st.qd)
    assert abs(d) <= 1e-12 and s < 0                 # the trailing foot on the ground, behind
    r = walk_step(b, st, [0.0], 0.0, 1e-3)
    assert r.impacts == []
    st, t, k, scuffs = r.state, 1e-3, 1, 0
    while st.steps == 0:
        r = walk_step(b, st, [0.0], t, 1e-3)
        scuffs += len(r.scuffs)
        st = r.state
        k += 1
        t = k * 1e-3
    assert st.steps == 1 and st.scuffs == scuffs >= 1
    assert abs(st.t_impact - gait.period) <= 1e-9


def test_a_fall_names_the_joint_and_the_time():
    b = goswami()
    st = WalkState(np.array([0.3, math.pi - 0.6]), np.array([0.5, 0.0]))   # falling backwards
    t = 0.0
    with pytest.raises(FallError, match=r"the hip \(chain joint 2\) reached the ground at t = "):
        for k in range(400):
            st = walk_step(b, st, [0.0], t, 1e-2).state
            t = (k + 1) * 1e-2


# ------------------------------------------------------------------ the passive compass gait

def test_passive_compass_gait_has_a_stable_limit_cycle(gait):
    assert gait.residual <= 1e-10
    assert gait.stable and np.abs(gait.eigenvalues).max() < 0.7
    assert 0.6 < gait.period < 0.9 and 0.4 < gait.step_length < 0.7
    # on the slope: the mechanical energy lost at each impact is what gravity gives over one step
    b = goswami()
    M = b.chain.total_mass
    drop = gait.step_length * math.sin(b.slope)      # the hip (and every point) drops this much per step
    assert gait.energy_loss == pytest.approx(M * b.chain.g * drop, rel=1e-6)


# ------------------------------------------------------------------ bad input

def test_bad_biped_parameters_are_named():
    p = LinkChain.default(4).parameters()
    m = list(p["m"])
    m[3] = 2.5
    with pytest.raises(ParameterError, match=r"symmetric legs: m\[1\] = 2.0 but m\[4\] = 2.5"):
        Biped(m, p["l"], p["lc"], p["J"])
    lc = list(p["lc"])
    lc[2] = 0.3
    with pytest.raises(ParameterError, match=r"lc\[2\] = 0.25 but l\[3\] - lc\[3\] = 0.2"):
        Biped(p["m"], p["l"], lc, p["J"])
    with pytest.raises(ParameterError, match=r"slope = 1.0 must be finite and in \(-pi/4, pi/4\)"):
        Biped(p["m"], p["l"], p["lc"], p["J"], slope=1.0)
    with pytest.raises(ParameterError, match="m_hip = -1.0 must be finite and >= 0 kg"):
        Biped(p["m"], p["l"], p["lc"], p["J"], m_hip=-1.0)
    with pytest.raises(ParameterError, match="even number of links"):
        Biped([1.0] * 3, [1.0] * 3, [0.5] * 3, [0.1] * 3)
