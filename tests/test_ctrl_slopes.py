"""Virtual constraints with end slopes (Poly63's s0, sT) and the controller parameters for them."""
import math

import numpy as np
import pytest
import sympy as sp

from controller_fmu.constraints import ConstraintError, ConstraintSet, Poly63
from controller_fmu.runtime import default_parameters, design_controller, validate_parameters

H0, HT = math.pi - 0.5, math.pi + 0.5


def _sympy_quartic(k0, b, s0, sT, h0, hT):
    """The quartic through phi(h0) = phi(hT) = k0, phi(mid) = k0 + b, phi'(h0) = s0,
    phi'(hT) = sT, solved from its five conditions (independent of the closed form)."""
    h = sp.Symbol("h")
    c = sp.symbols("c0:5")
    phi = sum(ci * h ** i for i, ci in enumerate(c))
    mid = (h0 + hT) / 2
    eqs = [phi.subs(h, h0) - k0, phi.subs(h, hT) - k0, phi.subs(h, mid) - (k0 + b),
           sp.diff(phi, h).subs(h, h0) - s0, sp.diff(phi, h).subs(h, hT) - sT]
    sol = sp.solve(eqs, c)
    return h, phi.subs(sol)


@pytest.mark.parametrize("s0, sT", [(-2.5, 0.7), (1.3, 0.0), (0.0, -0.9)])
def test_sloped_poly63_equals_the_quartic_of_its_five_conditions(s0, sT):
    k0, b = 0.1, 0.2
    c = Poly63(k0, b, H0, HT, s0=s0, sT=sT)
    h, phi = _sympy_quartic(sp.Rational(1, 10), sp.Rational(1, 5), sp.nsimplify(s0),
                            sp.nsimplify(sT), sp.Float(H0, 30), sp.Float(HT, 30))
    ders = [phi, sp.diff(phi, h), sp.diff(phi, h, 2), sp.diff(phi, h, 3)]
    for x in np.linspace(H0 - 0.1, HT + 0.1, 9):
        got = list(c(x)) + [c.d3(x)]
        want = [float(d.subs(h, x)) for d in ders]
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    # the end slopes and the meaning of k0, b are kept
    assert c(H0)[1] == pytest.approx(s0, abs=1e-12)
    assert c(HT)[1] == pytest.approx(sT, abs=1e-12)
    assert c(0.5 * (H0 + HT))[0] == pytest.approx(k0 + b, abs=1e-14)


def test_zero_slopes_are_the_paper_polynomial_bit_for_bit():
    a = Poly63(0.1, 0.2, H0, HT)
    z = Poly63(0.1, 0.2, H0, HT, s0=0.0, sT=0.0)
    for x in np.linspace(H0, HT, 7):
        assert a(x) == z(x) and a.d3(x) == z.d3(x)
    # and the constraint set keeps its vectorized fast path only for the unsloped family
    assert ConstraintSet([2], [a], H0)._poly
    assert not ConstraintSet([2], [Poly63(0.1, 0.2, H0, HT, s0=1.0)], H0)._poly


def test_bad_slope_is_refused_by_name():
    with pytest.raises(ConstraintError, match="s0"):
        Poly63(0.1, 0.2, s0=float("nan"))


def test_controller_parameters_slope_start_shape_the_reference():
    p = default_parameters(4)
    assert p["slope_start[4]"] == 0.0 and p["slope_end[2]"] == 0.0
    p["law"] = 0
    p["slope_start[4]"] = -1.5
    ctrl = design_controller(p, 4)
    q0, qd0 = ctrl.reference(0.0)
    # on the manifold q4' = phi4'(q_hip) q_hip' at the start of the step
    assert qd0[3] == pytest.approx(-1.5 * qd0[2], rel=1e-9, abs=1e-12)
    bad = dict(p)
    bad["slope_end[2]"] = float("inf")
    with pytest.raises(ValueError, match=r"slope_end\[2\]"):
        validate_parameters(bad, 4)
