"""The designed-gait law (controller FMU law = 3): on its gait it is the gait's own feedforward, it walks the
designed gait at the designed pace, its heel strikes land on the gait (hybrid invariance through the closed
loop), the sample-and-hold compensation is what keeps them there at h = 1 ms, and the speed control contracts
the step-to-step map."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_fmu.gait import gait_profile
from controller_fmu.gait_law import GaitLaw
from controller_fmu.gait_library import default_gait, library_design
from controller_fmu.runtime import DesignCache, default_parameters, design_controller
from controller_fmu.walk import walk
from plant_fmu.mechanics import LinkChain
from plant_fmu.walking import Biped


def _biped(n=4):
    p = LinkChain.default(n).parameters()
    return Biped(p["m"], p["l"], p["lc"], p["J"], p["g"])


def _params(n=4, **extra):
    p = default_parameters(n)
    p.update(law=3, blend_rate=0.0, lqr_mu=0.0)
    p.update(extra)
    return p


@pytest.fixture(scope="module")
def cache():
    return DesignCache()


def test_the_fmu_defaults_hold_the_shipped_gait():
    p = default_parameters(4)
    g = default_gait(4)
    for k, v in g.to_parameters().items():
        assert p[k] == v


def test_on_its_gait_the_law_is_the_gaits_feedforward():
    chain = LinkChain.default(4)
    g = default_gait(4)
    law = GaitLaw(chain, g, hold=0.0, stride_gain=0.0)
    pr = gait_profile(g, Biped.from_chain(chain), samples=161)
    for i in range(3, pr.s.size - 3, 15):
        out = law.evaluate(0.1, pr.q[i], pr.qd[i])
        # the law's tables interpolate the gait in xi1, the profile in s: the two agree to 3e-8 N m at the median and
        # to 2e-6 of the torque where the path turns right after the strike (measured at 201 and 401 table points)
        assert np.max(np.abs(out.tau - pr.tau[i])) < 5e-6 * (1 + np.abs(pr.tau[i]).max())
        assert abs(out.e[2]) < 1e-8 and abs(out.e[1]) < 1e-8 * abs(out.xi[1])
        assert np.max(np.abs(out.q_ref - pr.q[i])) < 1e-8
        assert np.max(np.abs(out.qd_ref - pr.qd[i])) < 1e-6 * np.abs(pr.qd[i]).max()
    with pytest.raises(ValueError, match="output"):
        GaitLaw(chain, g, output="knees")


def _post_impact_errors(law, r):
    out = []
    for z in r.post_impact:
        n = law.n
        errs = law.errors(z[:n], z[n:])
        out.append((max(abs(a) for a, _ in errs[1:]), max(abs(b) for _, b in errs[1:]), abs(errs[0][0]), abs(errs[0][1])))
    return np.array(out)


def test_the_library_loop_walks_the_designed_gait(cache):
    d = library_design("links4_default")
    p = _params()
    law = design_controller(p, 4)
    r = walk(p, 4, _biped(), steps=6, h=1e-3, cache=cache)
    assert r.status == 0, r.message
    dur = np.diff(np.concatenate([[0.0], r.step_times]))
    assert dur == pytest.approx(d["step_period"], rel=2e-3)
    e = _post_impact_errors(law, r)
    # hybrid invariance through the closed loop: the constraint errors after every heel strike
    assert e[:, 0].max() < 1e-3 and e[:, 1].max() < 1e-2, e
    assert np.nanmax(np.abs(r.tau)) <= 60.0


def test_the_sample_and_hold_compensation_keeps_the_heel_strikes_on_the_gait(cache):
    """Without it the torque held over each 1 ms lags the gait's fast end, and the post-impact rates are off
    the constraints by several times more."""
    p = _params()
    law = design_controller(p, 4)
    on = _post_impact_errors(law, walk(p, 4, _biped(), steps=3, h=1e-3, cache=cache))
    p0 = _params(sample_period=1e-3)
    from controller_fmu.gait import Gait
    law0 = GaitLaw(law.chain, law.gait, hold=0.0)
    # the same law with hold = 0, run through the core by a tiny subclass of the cache
    class Fixed(DesignCache):
        def get(self, params, n):
            return law0
    off = _post_impact_errors(law0, walk(p0, 4, _biped(), steps=3, h=1e-3, cache=Fixed()))
    assert off[:, 1].max() > 3.0 * on[:, 1].max()


def _zeta_deviation(r, d):
    """|H+ - H+*| after every heel strike (the real angular momentum about the new stance foot)."""
    ch = LinkChain.default(4)
    H = np.array([ch.mass_matrix(z[:4])[0] @ z[4:] for z in r.post_impact])
    return np.abs(H - d["momentum_plus"])


def test_the_speed_control_contracts_the_step_to_step_map(cache):
    d = library_design("links4_default")
    q0 = np.array(d["start_posture"])
    qd0 = np.array(d["start_rates"]) * 0.97
    with_ = _zeta_deviation(walk(_params(), 4, _biped(), steps=5, h=1e-3, q0=q0, qd0=qd0, cache=cache), d)
    without = _zeta_deviation(walk(_params(stride_gain=0.0), 4, _biped(), steps=5, h=1e-3, q0=q0, qd0=qd0,
                                   cache=cache), d)
    lam_with = (with_[2] / with_[1])
    lam_without = (without[3] / without[2])
    # the zero dynamics alone contract by delta^2; the speed control by about delta^2 (1 - 0.8)
    assert lam_without == pytest.approx(d["zero_dynamics_eigenvalue"], abs=0.1)
    assert lam_with < 0.5 * lam_without
    assert with_[-1] < 0.01 * with_[0]
