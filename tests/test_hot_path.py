"""The walk's per-step fast paths give bitwise the values of the vectorized code they stand for.

The pythonfmu walk evaluates, at every 1 ms step, the gait's reference posture, the virtual constraints and the
swing foot's guard on plain floats instead of numpy arrays of a few entries.  Each rewrite keeps numpy's
arithmetic and order of summation, so the results must be equal bit for bit (and the walk's results.csv with
them); these tests hold each against the numpy formulation it replaces, at random points.
"""
import math

import numpy as np
import pytest

from controller_fmu.bezier import BezierConstraint, bernstein, bernstein_at, dot
from controller_fmu.constraints import ConstraintSet, as_constraint
from controller_fmu.gait_law import _curve_point
from controller_fmu.gait_library import default_gait
from plant_fmu.walking import Biped


def _same(a, b) -> bool:
    """Equal values and equal signs of zero."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a, b) and np.array_equal(np.signbit(a), np.signbit(b))


@pytest.mark.parametrize("derivatives", [0, 1, 2])
def test_bernstein_at_equals_bernstein_bitwise(derivatives):
    rng = np.random.default_rng(derivatives)
    points = list(rng.uniform(-0.2, 1.2, 400)) + [0.0, 1.0, 0.5, -0.0]
    for M in range(1, 10):
        for u in points:
            want = bernstein(M, [u], derivatives)
            got = bernstein_at(M, u, derivatives)
            assert len(got) == derivatives + 1
            for d in range(derivatives + 1):
                assert _same(got[d], want[d][0]), (M, u, d)
            a = rng.normal(size=M + 1)
            for d in range(derivatives + 1):
                assert dot(got[d], a.tolist()) == (want[d] @ a)[0]


@pytest.mark.parametrize("n", [2, 4, 6])
def test_curve_point_equals_gait_curve_bitwise(n):
    gait = default_gait(n)
    assert gait is not None
    for s in list(np.random.default_rng(n).uniform(0.0, 1.0, 500)) + [0.0, 1.0]:
        q, d1, _, _ = gait.curve([s])
        got_q, got_d1 = _curve_point(gait, s)
        assert _same(got_q, q[0]) and _same(got_d1, d1[0]), s


def test_a_bezier_constraint_is_evaluated_once_with_the_same_values():
    c = BezierConstraint([0.3, -0.2, 0.5, 0.1, 0.4], 2.7, 3.5)
    wrapped = as_constraint(c)
    cset = ConstraintSet([2, 4], [c, BezierConstraint([-0.5, -0.6, -0.3], 2.7, 3.5)], probe=2.7)
    for h in np.random.default_rng(7).uniform(2.5, 3.7, 300):
        assert wrapped(h) == (c.value(h), c.d1(h), c.d2(h))
        lists = cset.lists(h)
        arrays = cset(h)
        for got, want in zip(lists, arrays):
            assert _same(got, want)


@pytest.mark.parametrize("n, slope", [(2, 0.0), (4, 0.0), (4, 0.05), (6, -0.03), (8, 0.02)])
def test_heel_strike_guard_equals_the_numpy_foot_bitwise(n, slope):
    l = [0.5] * n
    lc = [0.25] * n
    b = Biped([2.0] * n, l, lc, [0.04] * n, 9.81, slope=slope)
    rng = np.random.default_rng(n)
    for _ in range(2000):
        q, qd = rng.normal(size=n) * 2.0, rng.normal(size=n) * 3.0
        p, v = b.foot(q, qd)
        want = (float(p @ b.normal), float(v @ b.normal), float(p @ b.tangent))
        assert b.heel_strike_guard(q.tolist(), qd.tolist()) == want
        assert b.heel_strike_guard(q, qd) == want
        # and the guard is the swing foot's height over the slope line: the chain's link ends (generated code)
        x, y = b.chain.link_ends(q)
        assert math.isclose(want[0], x[-1] * math.sin(slope) + y[-1] * math.cos(slope), abs_tol=1e-12)
        assert math.isclose(want[2], x[-1] * math.cos(slope) - y[-1] * math.sin(slope), abs_tol=1e-12)


def test_prepared_fmi_calls_fall_back_to_the_fmus_own_getter_and_setter():
    from orchestrator.master import _prepared_get, _prepared_set

    class Fake:
        def __init__(self):
            self.v = {1: 0.5, 2: -1.0}

        def getReal(self, vrs):
            return [self.v[r] for r in vrs]

        def setReal(self, vrs, values):
            self.v.update(zip(vrs, values))

    f = Fake()
    vrs = [2, 1]
    get, put = _prepared_get(f, "Real", vrs), _prepared_set(f, "Real", vrs)
    vrs.append(3)                       # the prepared calls keep their own copy of the list
    assert get() == [-1.0, 0.5]
    put([4.0, 5.0])
    assert f.v == {1: 5.0, 2: 4.0}


def test_a_slaves_prepared_read_follows_its_read_list():
    """A pooled FMU instance runs another plan with a read list of the same length: the read follows the list."""
    from orchestrator.master import _Slave

    class Fake:
        def getReal(self, vrs):
            return [10.0 * r for r in vrs]

    s = object.__new__(_Slave)
    s.fmu, s.reads = Fake(), {"Real": [1, 2], "Integer": [], "Boolean": []}
    assert s._getter("Real")() == [10.0, 20.0]
    s.reads["Real"] = [3, 1]
    assert s._getter("Real")() == [30.0, 10.0]
    s.reads["Real"].append(2)
    assert s._getter("Real")() == [30.0, 10.0, 20.0]
    s.fmu = Fake()
    assert s._getter("Real")() == [30.0, 10.0, 20.0]
