"""The sensor FMU (issue 27): its library against analytic cases, and the built FMU through fmpy.

The FMU runs in a fresh interpreter that has not imported the project (tests/fmu_driver.py), as a user runs it.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from fmu_driver import COMMON_PRELUDE, run_script
from sensor_fmu.build import build_sensor_fmu
from sensor_fmu.sensor import Sensor, SensorParameterError, quantize, validate_parameters


def _run(sensor, qs, qds=None, steps=None):
    """Outputs at the points k = 0..K-1 for the inputs qs[k] (a master's loop: set, get, doStep)."""
    out = []
    for k, q in enumerate(qs):
        sensor.set_inputs(q, None if qds is None else qds[k], None if steps is None else steps[k])
        m, r, c = sensor.outputs()
        out.append((np.array(m), np.array(r), c))
        sensor.advance()
    return out


def test_quantization_error_within_half_a_count():
    rng = np.random.default_rng(1)
    for counts in (4096, 1024, 360, 7):
        q = rng.uniform(-4 * math.pi, 4 * math.pi, size=20000)
        err = quantize(q, np.full(q.size, counts)) - q
        assert np.max(np.abs(err)) <= math.pi / counts * (1 + 1e-12)
        # uniform on a count: the mean square is step^2 / 12
        step = 2 * math.pi / counts
        assert abs(np.mean(err ** 2) / (step ** 2 / 12) - 1) < 0.05
    assert np.array_equal(quantize(q, np.zeros(q.size)), q)      # counts = 0: off
    # on the grid exactly
    assert quantize([2 * math.pi / 4096 * 17], [4096])[0] == 2 * math.pi / 4096 * 17


def test_noise_statistics_and_reproducibility():
    n, K, std = 3, 20000, 1e-4
    p = {f"counts[{i}]": 0 for i in range(1, 4)}
    p.update({f"noise_std[{i}]": std * i for i in range(1, 4)}, seed=7)
    q = np.array([0.3, -1.0, 3.0])
    out = _run(Sensor(p, n, q), [q] * K)
    e = np.array([m for m, _, _ in out]) - q
    for i in range(n):
        s = std * (i + 1)
        assert abs(e[:, i].mean()) < 4 * s / math.sqrt(K)
        assert abs(e[:, i].std() / s - 1) < 0.03
    assert abs(np.corrcoef(e[:, 0], e[:, 1])[0, 1]) < 0.03          # independent joints
    assert abs(np.corrcoef(e[:-1, 0], e[1:, 0])[0, 1]) < 0.03        # white in time
    again = _run(Sensor(p, n, q), [q] * 50)
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(out[:50], again))   # the same seed: the same noise
    other = _run(Sensor({**p, "seed": 8}, n, q), [q] * 50)
    assert not np.array_equal(out[3][0], other[3][0])


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_delay_is_exact(delay):
    n, K = 2, 12
    qs = [np.array([0.01 * k, -0.02 * k]) for k in range(K)]
    qds = [np.array([k, -k], dtype=float) for k in range(K)]
    steps = [k // 5 for k in range(K)]
    p = {"counts[1]": 0, "counts[2]": 0, "delay": delay}
    out = _run(Sensor(p, n, qs[0], qds[0]), qs, qds, steps)
    for k, (m, r, c) in enumerate(out):
        j = max(k - delay, 0)
        assert np.array_equal(m, qs[j]) and np.array_equal(r, qds[j]) and c == steps[j]


def test_dropouts_hold_the_last_value():
    n, K = 2, 2000
    qs = [np.array([1e-3 * k, 2e-3 * k]) for k in range(K)]
    p = {"counts[1]": 0, "counts[2]": 0, "dropout": 0.3, "seed": 3, "delay": 1}
    out = _run(Sensor(p, n, qs[0]), qs)
    held = 0
    for k in range(1, K):
        m = out[k][0]
        if np.array_equal(m, out[k - 1][0]):
            held += 1
        else:
            assert np.array_equal(m, qs[k - 1])      # not dropped: the sample one point back
    assert abs(held / (K - 1) - 0.3) < 0.04


def test_state_round_trip_gives_the_same_outputs():
    p = {"noise_std[1]": 1e-3, "noise_std[2]": 1e-3, "delay": 2, "dropout": 0.2, "seed": 5}
    qs = [np.array([0.1 * k, 0.2]) for k in range(20)]
    s = Sensor(p, 2, qs[0])
    _run(s, qs[:10])
    copy = Sensor.from_state(s.get_state())
    a, b = _run(s, qs[10:]), _run(copy, qs[10:])
    assert all(np.array_equal(x[0], y[0]) for x, y in zip(a, b))


@pytest.mark.parametrize("bad, words", [
    ({"counts[2]": -1}, "counts[2] = -1 must be"),
    ({"counts[1]": 1.5}, "counts[1] must be an integer"),
    ({"noise_std[3]": -1e-4}, "noise_std[3]"),
    ({"noise_std[1]": float("nan")}, "noise_std[1]"),
    ({"delay": -1}, "delay = -1"),
    ({"dropout": 1.0}, "dropout = 1.0"),
    ({"seed": -2}, "seed = -2"),
    ({"gain": 2}, "unknown sensor parameters ['gain']"),
])
def test_bad_parameters_are_named(bad, words):
    with pytest.raises(SensorParameterError) as exc:
        validate_parameters(bad, 3)
    assert words in str(exc.value)


# ---------------------------------------------------------------------------------------------- the FMU

@pytest.fixture(scope="module")
def sensor_fmu(tmp_path_factory):
    return build_sensor_fmu(4, tmp_path_factory.mktemp("sensor") / "sensor.fmu")


def test_fmu_validates_without_messages(sensor_fmu):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(sensor_fmu)) == []


def test_fmu_through_fmpy_quantizes_delays_and_repeats(sensor_fmu, tmp_path):
    body = f'''
    import math
    def run(params, K=30, state_at=None):
        s = Inst({str(sensor_fmu)!r}, "sensor", params=params)
        qm = [s.vr[f"q_meas[{{i}}]"] for i in range(1, 5)]
        out, saved = [], None
        for k in range(K):
            q = [0.3 + 1e-4 * k, -0.1, math.pi + 2e-4 * k, 0.2 - 3e-4 * k]
            s.set({{**{{f"q[{{i}}]": q[i - 1] for i in range(1, 5)}}, "steps": k // 10}})
            out.append([list(s.fmu.getReal(qm)), s.fmu.getInteger([s.vr["contact"]])[0], q])
            if k == state_at:
                saved = s.fmu.getFMUstate()
            s.do_step(1e-3)
        again = None
        if saved is not None:
            s.fmu.setFMUstate(saved)
            s.t = state_at * 1e-3            # the state of point state_at, before its doStep
            again = []
            for k in range(state_at, K):
                q = out[k][2]
                s.set({{**{{f"q[{{i}}]": q[i - 1] for i in range(1, 5)}}, "steps": k // 10}})
                again.append(list(s.fmu.getReal(qm)))
                s.do_step(1e-3)
        return out, again
    quant, _ = run({{}})
    delayed, _ = run({{"delay": 2, "counts[3]": 0}})
    noisy, again = run({{"noise_std[1]": 1e-3, "seed": 11}}, state_at=14)
    noisy2, _ = run({{"noise_std[1]": 1e-3, "seed": 11}})
    done({{"quant": quant, "delayed": delayed, "noisy": noisy, "again": again, "noisy2": noisy2}})
    '''
    r = run_script(COMMON_PRELUDE, body, tmp_path, timeout=120)
    step = 2 * math.pi / 4096
    for m, c, q in r["quant"]:
        assert max(abs(a - b) for a, b in zip(m, q)) <= step / 2 * (1 + 1e-12)
        assert all(abs(v / step - round(v / step)) < 1e-9 for v in m)
    for k, (m, c, q) in enumerate(r["delayed"]):
        j = max(k - 2, 0)
        assert m[2] == r["delayed"][j][2][2]            # counts[3] = 0: the exact angle two points back
        assert c == j // 10
    assert [o[0] for o in r["noisy"]] == [o[0] for o in r["noisy2"]]      # deterministic for a seed
    assert r["again"] == [o[0] for o in r["noisy"][14:]]                  # and across get/set FMU state
    assert any(m[0] != r["quant"][k][0][0] for k, (m, _, _) in enumerate(r["noisy"]))


def test_fmu_refuses_a_bad_parameter_with_its_name(sensor_fmu, tmp_path):
    body = f'''
    s = Inst({str(sensor_fmu)!r}, "sensor", start=False)
    s.fmu.setupExperiment(startTime=0.0)
    s.fmu.enterInitializationMode()
    s.set({{"counts[2]": -5}})
    try:
        s.fmu.exitInitializationMode()
        ok = True
    except Exception:
        ok = False
    done({{"ok": ok, "msgs": s.msgs}})
    '''
    r = run_script(COMMON_PRELUDE, body, tmp_path, timeout=60)
    assert not r["ok"]
    assert any("counts[2] = -5 must be" in m[2] for m in r["msgs"])
