"""Walking in the world, the plant's side: a push at the hip (inputs F_ext_x, F_ext_y) and uneven footholds
(parameters terrain_spread, terrain_seed, terrain_heights; outputs ground_height, ground_height_next).

The push against independent derivations: the generalized force J_hip^T F against the finite-difference virtual
work of F at the hip, computed here from the conventions (link i along (-sin theta_i, cos theta_i), the hip at
the distal end of link n // 2); through the FMU (built, then run by fmpy in a fresh interpreter, as users do) the
energy balance of a pinned chain with zero torque, dE = F . (p_hip(t + h) - p_hip(t)) over every step (the work
of a force held constant over the step, exact), for n = 3 (odd: the hip is joint 2) and n = 4; the same balance
walking, through heel strikes (dE = F . dp_hip - impact_loss); the ground force output against the momentum
computed here from the state outputs, grf = dp/h + (0, M g) - F.

The terrain: SplitMix64 against its published test vectors, the heights reproducible for a seed, the given list
honoured, a heel strike on a raised and on a lowered foothold at the foothold's height (the stance foot's vertical
height above the slope line equals z_k to 1e-9 after every strike), spread 0 and a list of zeros give the
defaults' run bit for bit (any seed), bad values refused at initialization with the parameter and its bound
named, the FMU state with the terrain saved and restored bitwise.  The native C plant against the Python plant
with a push and terrain: tests/test_native_plant.py.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from fmu_driver import COMMON_PRELUDE, run_script
from plant_fmu.build import build_plant_fmu
from plant_fmu.mechanics import LinkChain, ParameterError
from plant_fmu.terrain import MAX_SPREAD, Terrain, check_terrain, parse_heights, splitmix64, uniform

SLOPE = 0.0525
COMPASS = {"walking": True, "slope": SLOPE, "m_hip": 10.0, "m[1]": 5.0, "m[2]": 5.0, "l[1]": 1.0,
           "l[2]": 1.0, "lc[1]": 0.5, "lc[2]": 0.5, "J[1]": 0.0, "J[2]": 0.0,
           "q_start[1]": 0.21877461798032186, "q_start[2]": 2.599043417629149,
           "qd_start[1]": -1.0928668105801007, "qd_start[2]": 0.7167322170493268}
M_COMPASS = 20.0


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    d = tmp_path_factory.mktemp("push")
    return {n: build_plant_fmu(n, d / f"plant{n}.fmu") for n in (2, 3, 4)}


# ------------------------------------------------------------------------------------------ the push: library

def _hip(chain, q):
    """The hip from the conventions: sum over links a < n // 2 of l_a (-sin theta_a, cos theta_a)."""
    th = np.cumsum(q)
    k = chain.n // 2
    return np.array([-(chain.l[:k] * np.sin(th[:k])).sum(), (chain.l[:k] * np.cos(th[:k])).sum()])


@pytest.mark.parametrize("n", [2, 3, 4, 7])
def test_generalized_force_of_the_push_is_its_virtual_work(n):
    """J_hip^T F against central differences of F . p_hip(q); the generated state derivative with the push
    against the matrix form D^{-1} (B tau + J^T F - C qd - G), and a zero push taking the push-free code."""
    rng = np.random.default_rng(100 + n)
    chain = LinkChain(rng.uniform(0.5, 5, n), rng.uniform(0.2, 1, n), rng.uniform(0.0, 0.2, n),
                      rng.uniform(0, 0.2, n), g=9.81)
    assert chain.hip_link == n // 2
    for _ in range(5):
        q, qd = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3, 3, n)
        tau, F = rng.uniform(-20, 20, n - 1), rng.uniform(-50, 50, 2)
        np.testing.assert_allclose(chain.hip_position(q), _hip(chain, q), atol=1e-14)
        eps = 1e-6
        virtual = np.array([(F @ _hip(chain, q + eps * e) - F @ _hip(chain, q - eps * e)) / (2 * eps)
                            for e in np.eye(n)])
        gen = chain.hip_jacobian(q).T @ F
        np.testing.assert_allclose(gen, virtual, rtol=0, atol=1e-7 * np.abs(F).max())
        assert np.all(gen[n // 2:] == 0.0)              # joints beyond the hip: no lever on the hip
        B = chain.input_matrix()
        ref = np.linalg.solve(chain.mass_matrix(q), B @ tau + virtual - chain.bias(q, qd))
        out = np.array(chain._state_derivative_push(list(q) + list(qd), [0.0, *tau, *F]))
        np.testing.assert_array_equal(out[:n], qd)
        np.testing.assert_allclose(out[n:], ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())
        np.testing.assert_allclose(chain.forward_dynamics(q, qd, tau, F), out[n:], rtol=1e-10,
                                   atol=1e-10 * np.abs(ref).max())
    from plant_fmu.integrate import push_inputs
    f0, _, u0 = push_inputs(chain, tau, (0.0, -0.0))
    assert f0 is chain._state_derivative and len(u0) == n


# ------------------------------------------------------------------------------------------ the push: FMU

PUSH_DRIVER = COMMON_PRELUDE + r'''
def hip(p):
    k = p.n // 2
    return p.get([f"x[{k}]", f"y[{k}]"])

def push_run(path, params, F, steps, h, start_push=0, end_push=10**9):
    p = Inst(path, "plant", params=params)
    names = p.names("q", "qd") + ["energy", "grf_x", "grf_y", "impact_loss"]
    rows, status = [[0.0, 0.0] + hip(p) + p.get(names) + [0]], None
    for k in range(steps):
        f = F if start_push <= k < end_push else (0.0, 0.0)
        p.set({"F_ext_x": f[0], "F_ext_y": f[1]})
        try:
            p.do_step(h)
        except Exception as e:
            status = str(e)
            break
        rows.append(list(f) + hip(p) + p.get(names) + list(p.fmu.getInteger([p.vr["steps"]])))
    return {"rows": rows, "status": status, "msgs": [m for m in p.msgs if m[0] >= 2]}
'''


def _momentum(m, l, lc, q, qd):
    """M v_com from the conventions, link by link (independent of plant_fmu.contact)."""
    th, thd = np.cumsum(q), np.cumsum(qd)
    p, v_joint = np.zeros(2), np.zeros(2)
    for i in range(len(m)):
        d = np.array([-np.cos(th[i]), -np.sin(th[i])]) * thd[i]
        p += m[i] * (v_joint + lc[i] * d)
        v_joint = v_joint + l[i] * d
    return p


@pytest.mark.parametrize("n", [3, 4])
def test_pinned_push_energy_balance_and_ground_force(plants, tmp_path, n):
    """Zero torque, a constant push for 0.3 s then none: every step's energy change equals the push's work
    F . (p_hip(t + h) - p_hip(t)) (n = 3: the hip is chain joint 2, n = 4: joint 3); the ground force output is
    dp/h + (0, M g) - F with the momentum from q, qd; without the push the energy is conserved."""
    F = (14.0, -6.0)
    res = run_script(PUSH_DRIVER, f"""
        done(push_run({str(plants[n])!r}, {{"contact_check": 0}}, {F!r}, 500, 1e-3, 0, 300))
    """, tmp_path, 600)
    assert res["status"] is None, res
    a = np.array(res["rows"])
    f, hip, q, qd = a[:, 0:2], a[:, 2:4], a[:, 4:4 + n], a[:, 4 + n:4 + 2 * n]
    E, grf = a[:, 4 + 2 * n], a[:, 5 + 2 * n:7 + 2 * n]
    dE = np.diff(E)
    work = np.einsum("ij,ij->i", f[1:], np.diff(hip, axis=0))
    assert np.abs(work[:300]).max() > 1e-3 and np.abs(work[:300]).sum() > 0.5   # the push does work
    np.testing.assert_allclose(dE, work, rtol=0, atol=1e-9)
    assert np.all(work[300:] == 0.0) and np.abs(E[300:] - E[300]).max() < 1e-8
    ch = LinkChain.default(n)
    # the push acts at the hip: the same force at the tip (or the first joint) would not balance the energy
    for k in (1, n):
        th = np.cumsum(q, axis=1)
        pk = np.stack([-(ch.l[:k] * np.sin(th[:, :k])).sum(1), (ch.l[:k] * np.cos(th[:, :k])).sum(1)], axis=1)
        if k != n // 2:
            assert np.abs(dE - np.einsum("ij,ij->i", f[1:], np.diff(pk, axis=0))).max() > 1e-5
    m, l, lc = ch.m, ch.l, ch.lc
    pm = np.array([_momentum(m, l, lc, q[k], qd[k]) for k in range(len(a))])
    expect = np.diff(pm, axis=0) / 1e-3 + np.array([0.0, m.sum() * 9.81]) - f[1:]
    np.testing.assert_allclose(grf[1:], expect, rtol=0, atol=1e-8 * m.sum() * 9.81)


def test_walking_push_energy_balance_through_heel_strikes(plants, tmp_path):
    """The passive compass gait pushed forward at the hip (6 N for 1.5 s, 10 ms steps, heel strikes inside
    steps): every step's energy change is the push's work on the hip's world path minus the kinetic energy the
    heel strike took (the hip is the same point after the leg swap: the balance holds across strikes)."""
    res = run_script(PUSH_DRIVER, f"""
        done(push_run({str(plants[2])!r}, {COMPASS!r}, (6.0, 0.0), 250, 0.01, 20, 170))
    """, tmp_path, 600)
    a = np.array(res["rows"])
    steps = a[:, -1]
    assert steps[170] - steps[20] >= 2, steps                     # heel strikes while pushed
    f, hip, E, loss = a[:, 0:2], a[:, 2:4], a[:, 8], a[:, 11]
    struck = np.diff(steps) > 0
    assert not np.any(np.diff(steps) > 1)
    work = np.einsum("ij,ij->i", f[1:], np.diff(hip, axis=0))
    expect = work - np.where(struck, loss[1:], 0.0)
    np.testing.assert_allclose(np.diff(E), expect, rtol=0, atol=1e-7)
    assert work[20:170].sum() > 1.0                               # it pushed the walker along


# ------------------------------------------------------------------------------------------ the terrain: library

def test_splitmix64_is_the_published_generator_and_the_heights_are_reproducible():
    # Vigna's splitmix64.c seeded with 1234567: its first outputs
    g = 0x9E3779B97F4A7C15
    assert [splitmix64(1234567 + k * g) for k in (1, 2, 3)] == \
        [6457827717110365317, 3203168211198807973, 9817491932198370423]
    t = Terrain(0.05, 7, "0.01, -0.02")
    z = [t.height(k) for k in range(-1, 40)]
    assert z[:4] == [0.0, 0.0, 0.01, -0.02]
    assert z == [Terrain(0.05, 7, [0.01, -0.02]).height(k) for k in range(-1, 40)]
    rand = z[4:]
    assert all(-0.05 <= v < 0.05 for v in rand) and len(set(rand)) == len(rand)
    assert rand[0] == 0.05 * (2.0 * uniform(7, 3) - 1.0)                  # foothold 3: the 3rd number
    assert [Terrain(0.05, 8).height(k) for k in range(3, 40)] != rand
    assert np.mean(rand) == pytest.approx(0.0, abs=0.02) and np.std(rand) == pytest.approx(0.05 / 3 ** 0.5, rel=0.35)
    flat = Terrain(0.0, 12345, "0 0.0 -0")
    assert flat.flat and all(flat.height(k) == 0.0 for k in range(-1, 20))
    assert all(math.copysign(1.0, flat.height(k)) == 1.0 for k in range(4, 20))   # +0.0 after the list
    assert Terrain().flat and not Terrain(0.0, 0, "0.001").flat and not Terrain(0.001).flat
    assert parse_heights(" 0.1,-2e-3 ,, .5\n3.\t+4 ") == [0.1, -0.002, 0.5, 3.0, 4.0] and parse_heights(" , ") == []
    assert Terrain(0.01, -5).height(1) == 0.01 * (2.0 * uniform(-5, 1) - 1.0)   # any integer seed (mod 2^64)


@pytest.mark.parametrize("kw,words", [
    ({"spread": 0.2}, f"terrain_spread = 0.2 m must be finite and in [0, {MAX_SPREAD}] m"),
    ({"spread": -0.01}, "terrain_spread = -0.01 m must be finite and in [0, 0.1] m"),
    ({"spread": math.nan}, "terrain_spread = nan m must be finite"),
    ({"seed": 1.5}, "terrain_seed = 1.5 must be an integer"),
    ({"heights": "0.01 x"}, "terrain_heights: entry 2 'x' is not a number"),
    ({"heights": "0x10"}, "terrain_heights: entry 1 '0x10' is not a number"),
    ({"heights": "0.1, 1e999"}, "terrain_heights: entry 2 = inf m must be finite"),
])
def test_bad_terrain_parameters_are_named(kw, words):
    with pytest.raises(ParameterError) as e:
        check_terrain(**kw)
    assert words in str(e.value)


# ------------------------------------------------------------------------------------------ the terrain: FMU

WALK_DRIVER = COMMON_PRELUDE + r'''
def walk(path, params, steps, h=0.01, name="w"):
    p = Inst(path, name, params=params)
    names = p.names("q", "qd") + ["stance_x", "stance_y", "ground_height", "ground_height_next", "t_impact"]
    rows, status = [p.get(names) + [0, 0]], None
    for k in range(steps):
        try:
            p.do_step(h)
        except Exception as e:
            status = str(e)
            break
        rows.append(p.get(names) + list(p.fmu.getInteger([p.vr["steps"], p.vr["scuffs"]])))
    return {"rows": rows, "status": status, "errors": [m[2] for m in p.msgs if m[0] >= 3]}
'''


def _strikes(rows):
    """(steps, stance_x, stance_y, ground_height, ground_height_next) after every heel strike."""
    a = np.array(rows)
    k = np.nonzero(np.diff(a[:, -2]) > 0)[0] + 1
    return a[k][:, [-2, 4, 5, 6, 7]]


@pytest.mark.parametrize("heights", ["0.01", "-0.015, 0.004"])
def test_a_heel_strike_lands_at_the_footholds_height(plants, tmp_path, heights):
    """The compass gait on a raised (+1 cm) or lowered (-1.5 cm) first foothold: after every heel strike the new
    stance foot's vertical height above the slope line through the start foot (stance_y + stance_x tan(slope))
    is z_k to 1e-9, the swing foot's rise over the step z_{k+1} - z_k; ground_height is z_k exactly and
    ground_height_next z_{k+1}; the given list is honoured, then the ground is flat (spread 0)."""
    z = [0.0] + parse_heights(heights)
    zk = lambda k: z[k] if k < len(z) else 0.0
    res = run_script(WALK_DRIVER, f"""
        done(walk({str(plants[2])!r}, {dict(COMPASS, terrain_heights=heights)!r}, 400))
    """, tmp_path, 600)
    a = np.array(res["rows"])
    assert a[0, 6] == 0.0 and a[0, 7] == zk(1)                   # before the first strike: foothold 0, next 1
    s = _strikes(res["rows"])
    assert len(s) >= 2, res
    up = s[:, 2] + s[:, 1] * math.tan(SLOPE)
    prev = np.concatenate([[0.0], up[:-1]])
    for (k, sx, sy, g, gn), h_, dh in zip(s, up, up - prev):
        k = int(k)
        assert g == zk(k) and gn == zk(k + 1)
        assert abs(h_ - zk(k)) < 1e-9 and abs(dh - (zk(k) - zk(k - 1))) < 1e-9
    flat = run_script(WALK_DRIVER, f"""
        done(walk({str(plants[2])!r}, {COMPASS!r}, 150))
    """, tmp_path, 600)
    f = _strikes(flat["rows"])
    assert abs(f[0, 2] + f[0, 1] * math.tan(SLOPE)) < 1e-12           # flat: on the slope line
    # the descending swing foot meets a raised foothold earlier, a lowered one later than the flat ground
    t1, t1_flat = _first_strike_time(res["rows"]), _first_strike_time(flat["rows"])
    assert (t1 < t1_flat) if z[1] > 0 else (t1 > t1_flat)


def _first_strike_time(rows):
    a = np.array(rows)
    return float(a[np.nonzero(a[:, -2] >= 1)[0][0], 8])


def test_seeded_terrain_is_reproducible_and_zero_terrain_is_the_flat_run(plants, tmp_path):
    """The same seed and spread give the same run twice (footholds and trajectory); another seed other footholds;
    the heights after the list are the library's SplitMix64 ones; spread 0 with any seed and a list of zeros
    give the defaults' run bit for bit."""
    rough = dict(COMPASS, terrain_spread=0.004, terrain_seed=2024, terrain_heights="0.002")
    other = dict(rough, terrain_seed=2025)
    zero = dict(COMPASS, terrain_spread=0.0, terrain_seed=99, terrain_heights="0, 0.0 -0")
    res = run_script(WALK_DRIVER, f"""
        out = {{}}
        for key, params in (("a", {rough!r}), ("b", {rough!r}), ("c", {other!r}), ("flat", {COMPASS!r}),
                            ("zero", {zero!r})):
            out[key] = walk({str(plants[2])!r}, params, 600, name=key)
        done(out)
    """, tmp_path, 600)
    assert res["a"] == res["b"]
    assert res["zero"]["rows"] == res["flat"]["rows"] and res["flat"]["status"] is None
    assert _strikes(res["flat"]["rows"])[-1, 0] >= 7
    t = Terrain(0.004, 2024, "0.002")
    for key, tr in (("a", t), ("c", Terrain(0.004, 2025, "0.002"))):
        s = _strikes(res[key]["rows"])
        assert len(s) >= 2
        for k, *_, g, gn in s:
            assert g == tr.height(int(k)) and gn == tr.height(int(k) + 1)
    za = [t.height(k) for k in range(2, 12)]
    assert za != [Terrain(0.004, 2025).height(k) for k in range(2, 12)]
    assert res["a"]["rows"] != res["c"]["rows"]


@pytest.mark.parametrize("extra,words", [
    ({"terrain_spread": 0.25}, "terrain_spread = 0.25 m must be finite and in [0, 0.1] m"),
    ({"terrain_spread": -0.001}, "terrain_spread = -0.001 m must be finite and in [0, 0.1] m"),
    ({"terrain_heights": "0.01; 0.02"}, "terrain_heights: entry 1 '0.01;' is not a number"),
    ({"terrain_heights": "1e400"}, "terrain_heights: entry 1 = inf m must be finite"),
])
def test_bad_terrain_parameters_are_refused_at_initialization(plants, tmp_path, extra, words):
    res = run_script(WALK_DRIVER, f"""
        p = Inst({str(plants[2])!r}, "p", start=False)
        try:
            p.init({dict(COMPASS, **extra)!r})
            status = "ok"
        except Exception as e:
            status = "refused"
        done([status, [m[2] for m in p.msgs]])
    """, tmp_path, 600)
    status, msgs = res
    assert status == "refused"
    assert any(words in m and "invalid parameter at initialization" in m for m in msgs), msgs


def test_state_with_terrain_and_push_is_saved_and_restored_bitwise(plants, tmp_path):
    """getFMUstate / serialize mid-run with a given list, a seeded spread and a push held; the rest of the run from
    the restored state (also deserialized into a fresh instance with the default parameters) is the original's."""
    params = dict(COMPASS, terrain_spread=0.003, terrain_seed=5, terrain_heights="0.004 -0.002")
    res = run_script(WALK_DRIVER, f"""
        p = Inst({str(plants[2])!r}, "p", params={params!r})
        names = p.names("q", "qd") + ["ground_height", "ground_height_next", "stance_y"]
        def run(inst, k):
            rows = []
            for _ in range(k):
                inst.set({{"F_ext_x": 3.0, "F_ext_y": -1.0}})
                inst.do_step(0.01)
                rows.append(inst.get(names) + list(inst.fmu.getInteger([inst.vr["steps"]])))
            return rows
        run(p, 80)
        state = p.fmu.getFMUstate()
        blob = p.fmu.serializeFMUstate(state)
        t = p.t
        rest = run(p, 120)
        p.fmu.setFMUstate(state); p.t = t
        again = run(p, 120)
        r = Inst({str(plants[2])!r}, "r")
        r.fmu.setFMUstate(r.fmu.deSerializeFMUstate(blob)); r.t = t
        restored = run(r, 120)
        heights = r.fmu.getString([r.vr["terrain_heights"]])
        done([rest == again, rest == restored, rest[-1][-1], [h.decode() if isinstance(h, bytes) else h for h in heights]])
    """, tmp_path, 600)
    assert res[0] and res[1] and res[2] >= 2, res
    assert res[3] == ["0.004 -0.002"]


def test_fmus_with_terrain_start_values_validate(tmp_path):
    """Built with a terrain (a String start value, a seed, a spread) the FMU passes fmpy's validation and starts
    with those values; ground_height_next at the start is z_1."""
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu
    path = build_plant_fmu(2, tmp_path / "rough.fmu", walking=True, terrain_spread=0.02, terrain_seed=-3,
                           terrain_heights=[0.01, -0.005])
    assert validate_fmu(str(path)) == []
    start = {v.name: v.start for v in read_model_description(str(path)).modelVariables}
    assert start["terrain_heights"] == "0.01 -0.005" and start["terrain_seed"] == "-3"
    assert float(start["terrain_spread"]) == 0.02
    with pytest.raises(ParameterError, match="terrain_spread = 0.5 m must be finite and in"):
        build_plant_fmu(2, tmp_path / "bad.fmu", terrain_spread=0.5)
