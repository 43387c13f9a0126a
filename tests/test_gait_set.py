"""The gait set (controller_fmu.gait_set): the slope a posture measures, the choice of gait, its parameters and
its state."""
import math

import numpy as np
import pytest

from controller_fmu.gait import ground_pivot_angle
from controller_fmu.gait_set import GaitSet, ground_slope
from controller_fmu.runtime import (GAIT_SET_MAX, ControllerCore, ParameterError, default_parameters,
                                    validate_parameters)
from plant_fmu.mechanics import default_parameters as plant_defaults
from plant_fmu.walking import Biped


def _biped(slope):
    p = plant_defaults(4)
    return Biped(p["m"], p["l"], p["lc"], p["J"], 9.81, slope=slope)


@pytest.mark.parametrize("slope", [-0.05, -0.02, 0.0, 0.03, 0.1])
def test_a_posture_with_both_feet_on_the_ground_measures_its_slope(slope):
    """Both feet on the plant's ground of a slope (the plant's own tangent puts them there): the chord between them
    reads that slope, + downhill, to rounding."""
    b = _biped(slope)
    rest = [0.3, 2.7, -0.4]
    q = np.array([ground_pivot_angle(b, rest)] + rest)
    p, _ = b.foot(q, np.zeros(4))
    # independent: the swing foot lies on the ground line through the stance foot
    assert float(np.dot(p, b.normal)) == pytest.approx(0.0, abs=1e-12)
    assert ground_slope(b, q) == pytest.approx(slope, abs=1e-12)


def _gait_params(slopes):
    """A law = 3 parameter set whose main gait and members are the shipped gait (distinct slopes only label them)."""
    p = default_parameters(4)
    p.update(law=3, correction_phase=0.5, stride_gain=0.6, lqr_mu=0.0, blend_rate=0.0, sample_period=1e-3)
    main = {k: v for k, v in p.items() if k.startswith("gait_") and "[" in k and not k.startswith("gait_set")}
    p["gait_slope"] = slopes[0]
    p["gait_set"] = len(slopes) - 1
    for m, s in enumerate(slopes[1:], 1):
        p[f"gait_set_slope[{m}]"] = s
        for k, v in main.items():
            p[k.replace("gait_", "gait_set_").replace("[", f"[{m},")] = v
    return p


def test_the_set_runs_the_gait_nearest_the_measured_slope_and_keeps_it_in_the_step_state():
    p = _gait_params([0.0, -0.05, -0.025, 0.025])
    core = ControllerCore(p, 4)
    gs = core.controller
    assert isinstance(gs, GaitSet) and len(gs.laws) == 4
    assert [gs.select(v) for v in (0.0, -0.06, -0.03, -0.012, 0.011, 0.02, 0.3)] == [0, 1, 2, 0, 0, 3, 3]
    b = _biped(-0.03)
    rest = list(gs.main.gait.posture(0.0)[1:])
    q = np.array([ground_pivot_angle(b, rest)] + rest)
    state = gs.step_start(q, np.zeros(4))
    assert len(state) == 5 and state[4] == 2 and gs.active(state) is gs.laws[2]
    assert gs.active(None) is gs.main
    # the state survives a save and restore (the FMU's getFMUstate)
    core.q[:] = q
    core.outputs()
    st = core.get_state()
    back = ControllerCore.from_state(st)
    assert back._blend[4] == core._blend[4]
    assert back.outputs().tau.tolist() == core.outputs().tau.tolist()


def test_one_gait_is_the_plain_law():
    from controller_fmu.gait_law import GaitLaw
    assert isinstance(ControllerCore(_gait_params([0.0]), 4).controller, GaitLaw)


@pytest.mark.parametrize("change, name", [
    (dict(gait_set=GAIT_SET_MAX + 1), "gait_set"), (dict(gait_set=-1), "gait_set"), (dict(gait_set=1.5), "gait_set"),
    (dict(gait_slope=0.3), "gait_slope"), ({"gait_set_slope[1]": 0.0}, "gait_set_slope\\[1\\]"),
    ({"gait_set_slope[2]": float("nan")}, "gait_set_slope\\[2\\]"),
    ({"gait_set_qga[2,1]": 0.0, "gait_set_qga[2,8]": 0.0}, "member 2"),
])
def test_bad_gait_set_parameters_are_refused_naming_them(change, name):
    p = _gait_params([0.0, -0.05, 0.05])
    p.update(change)
    with pytest.raises(ParameterError, match=name):
        validate_parameters(p, 4)


def test_a_member_needs_a_gait_only_when_it_is_used():
    p = _gait_params([0.0, -0.05])
    p["gait_set_qga[2,1]"] = p["gait_set_qga[2,8]"] = 0.0      # member 2 unused (gait_set = 1)
    validate_parameters(p, 4)
    assert math.isfinite(ControllerCore(p, 4).outputs().tau[0])


def test_a_gait_set_goes_through_the_design_cache():
    """The FMU's design cache (a pickle, read back by a restricted unpickler that checks the design's type) keeps a gait
    set: the same gaits, the same torques."""
    from controller_fmu.design_cache import dumps, loads
    core = ControllerCore(_gait_params([0.0, -0.05]), 4)
    gs = core.controller
    back = loads(dumps(gs, "k" * 64), "k" * 64)
    assert isinstance(back, GaitSet) and list(back.slopes) == [0.0, -0.05]
    q = np.array(gs.main.gait.posture(0.3))
    qd = np.array([-1.0, 1.0, -1.0, 1.0])
    state = gs.step_start(q, qd)
    assert back._evaluate(0.1, q, qd, blend=list(state)).tau.tolist() == gs._evaluate(0.1, q, qd, blend=state).tau.tolist()
