"""The plant FMU in walking mode, run through fmpy in fresh interpreters (as users do).

The passive compass gait (Goswami, Thuilot, Espiau 1996) walks downhill through the FMU alone with
zero torque; its heel strikes come at the library's fixed-point period; the FMU equals the library's
PlantModel loop bit for bit; events do not depend on the communication step; the walking state is
saved and restored bitwise; bad walking parameters and a fall are refused with clear messages.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from fmu_driver import COMMON_PRELUDE, run_script
from plant_fmu.build import build_plant_fmu
from plant_fmu.gait import find_periodic_gait
from plant_fmu.simulate import PlantModel
from plant_fmu.walking import Biped

COMPASS = {"walking": True, "slope": 0.0525, "m_hip": 10.0, "m[1]": 5.0, "m[2]": 5.0, "l[1]": 1.0,
           "l[2]": 1.0, "lc[1]": 0.5, "lc[2]": 0.5, "J[1]": 0.0, "J[2]": 0.0}
GUESS = ([0.2185, 2.5996], [-1.094, 0.7116])

DRIVER = COMMON_PRELUDE + r'''
def walk(inst, h, steps):
    rows = []
    names = inst.names("q", "qd", "x", "y") + ["energy", "t_impact", "stance_x", "stance_y", "impact_loss"]
    for k in range(steps + 1):
        rows.append([inst.t] + inst.get(names) + list(inst.fmu.getInteger([inst.vr["steps"], inst.vr["scuffs"]])))
        if k < steps:
            inst.do_step(h)
    return rows
'''


@pytest.fixture(scope="module")
def plant2(tmp_path_factory):
    return build_plant_fmu(2, tmp_path_factory.mktemp("walk") / "plant2.fmu")


@pytest.fixture(scope="module")
def gait():
    b = Biped([5.0, 5.0], [1.0, 1.0], [0.5, 0.5], [0.0, 0.0], m_hip=10.0, slope=0.0525)
    g = find_periodic_gait(b, *GUESS)
    assert g.converged and g.stable
    return g


def _params(q, qd, **extra):
    p = dict(COMPASS)
    for i in (1, 2):
        p[f"q_start[{i}]"], p[f"qd_start[{i}]"] = float(q[i - 1]), float(qd[i - 1])
    p.update(extra)
    return p


def test_passive_compass_gait_walks_through_the_fmu(plant2, gait, tmp_path):
    """From the fixed point, 8 heel strikes in 6 s at multiples of the library's period; every
    communication point equals the library's PlantModel loop bit for bit; the walker moves downhill."""
    h, steps = 0.01, 600
    res = run_script(DRIVER, f"""
        p = Inst({str(plant2)!r}, "p", params={_params(gait.q, gait.qd)!r})
        done(walk(p, {h!r}, {steps}))
    """, tmp_path, 600)
    rows = np.array(res)
    n_steps = rows[:, -2]
    assert n_steps[-1] == 8 and np.all(np.diff(n_steps) >= 0)
    first = np.nonzero(np.diff(n_steps))[0] + 1
    t_imp = rows[first, 1 + 8 + 1]                 # t_impact just after each heel strike
    np.testing.assert_allclose(t_imp, gait.period * np.arange(1, 9), rtol=0, atol=1e-9)
    # the stance foot moves down the slope by one step length per step
    sx, sy = rows[-1, 11], rows[-1, 12]
    assert sx == pytest.approx(8 * gait.step_length * math.cos(0.0525), rel=1e-6)
    assert sy == pytest.approx(-8 * gait.step_length * math.sin(0.0525), rel=1e-6)
    # the library's loop, the same arithmetic
    m = PlantModel.from_parameters([5.0, 5.0], [1.0, 1.0], [0.5, 0.5], [0.0, 0.0], 9.81, gait.q, gait.qd,
                                   walking=True, slope=0.0525, m_hip=10.0)
    lib = [m.flat[:4 * 2 + 1 + 4]]
    t = 0.0
    for k in range(steps):
        m.advance(t, h, [0.0])
        t += h                                      # the driver's clock (fmu_driver.Inst.do_step)
        lib.append(m.flat[:4 * 2 + 1 + 4])
    np.testing.assert_array_equal(rows[:, 1:1 + 13], np.array(lib))


def test_events_do_not_depend_on_the_communication_step(plant2, gait, tmp_path):
    res = run_script(DRIVER, f"""
        out = []
        for h, k in ((1e-3, 2000), (1e-2, 200)):
            p = Inst({str(plant2)!r}, f"p{{k}}", params={_params(gait.q, gait.qd)!r})
            out.append(walk(p, h, k)[-1])
        done(out)
    """, tmp_path, 600)
    a, b = np.array(res[0]), np.array(res[1])
    assert a[0] == pytest.approx(2.0) and b[0] == pytest.approx(2.0)
    assert a[-2] == b[-2] == 2                          # two heel strikes in 2 s
    assert abs(a[10] - b[10]) <= 1e-10                  # t_impact
    assert np.abs(a[1:5] - b[1:5]).max() <= 1e-9        # q, qd at t = 2 s


def test_walking_state_is_saved_and_restored_bitwise(plant2, gait, tmp_path):
    res = run_script(DRIVER, f"""
        p = Inst({str(plant2)!r}, "p", params={_params(gait.q, gait.qd)!r})
        walk(p, 0.01, 150)                              # two heel strikes
        s = p.fmu.getFMUstate()
        ser = p.fmu.serializeFMUstate(s)
        t0 = p.t
        a = walk(p, 0.01, 100)
        p.fmu.setFMUstate(s); p.t = t0
        b = walk(p, 0.01, 100)
        q = Inst({str(plant2)!r}, "q")                  # a fresh default (pinned) instance
        st = q.fmu.deSerializeFMUstate(ser)
        q.fmu.setFMUstate(st); q.t = t0
        c = walk(q, 0.01, 100)
        done([a, b, c])
    """, tmp_path, 600)
    a, b, c = res
    assert a == b == c
    assert a[0][-2] == 2 and a[-1][-2] >= 3


@pytest.mark.parametrize("extra,words", [
    ({"m[2]": 6.0}, "walking needs symmetric legs: m[1] = 5.0 but m[2] = 6.0"),
    ({"slope": 1.0}, "slope = 1.0 must be finite and in (-pi/4, pi/4) rad"),
    ({"m_hip": -1.0}, "m_hip = -1.0 must be finite and >= 0 kg"),
    ({"mu": 0.0}, "mu = 0.0 must be finite and > 0"),
])
def test_bad_walking_parameters_are_refused_at_initialization(plant2, gait, tmp_path, extra, words):
    res = run_script(DRIVER, f"""
        p = Inst({str(plant2)!r}, "p", start=False)
        try:
            p.init({_params(gait.q, gait.qd, **extra)!r})
            status = "ok"
        except Exception as e:
            status = str(e)
        done([status, p.msgs])
    """, tmp_path, 600)
    status, msgs = res
    assert status != "ok"
    assert any(words in m[2] and "invalid parameter at initialization" in m[2] for m in msgs), msgs


def test_a_fall_fails_the_step_and_keeps_the_state(plant2, tmp_path):
    res = run_script(DRIVER, f"""
        p = Inst({str(plant2)!r}, "p", params={_params([0.3, math.pi - 0.6], [0.5, 0.0])!r})
        last, status = None, None
        for k in range(400):
            last = p.get(p.names("q", "qd")) + [p.t]
            try:
                p.do_step(0.01)
            except Exception as e:
                status = str(e)
                break
        after = p.get(p.names("q", "qd"))
        done([status, last, after, p.msgs])
    """, tmp_path, 600)
    status, last, after, msgs = res
    assert status is not None and "discard" in status.lower(), status
    assert after == last[:-1]                           # the state of the last good step
    text = " ".join(m[2] for m in msgs)
    assert "the walker fell: the hip (chain joint 2) reached the ground at t = " in text
    assert "step refused, state kept" in text


def test_pinned_mode_is_the_default_and_ignores_the_walking_outputs(plant2, tmp_path):
    res = run_script(DRIVER, """
        p = Inst(%r, "p")
        done([walk(p, 0.01, 20)[-1], p.fmu.getBoolean([p.vr["walking"]])])
    """ % str(plant2), tmp_path, 600)
    last, walking = res
    assert walking == [False]
    assert last[-2:] == [0, 0] and last[10:14] == [0.0, 0.0, 0.0, 0.0]
