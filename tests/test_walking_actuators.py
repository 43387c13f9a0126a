"""Through a heel strike inside a communication step the held torques stay with the physical actuators (the
plant relabels them with the state), and the plant latches the exact post-impact state (q_plus, qd_plus)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from plant_fmu.mechanics import LinkChain
from plant_fmu.simulate import PlantModel
from plant_fmu.walking import Biped, WalkState, relabel_torques, walk_step


def _biped():
    p = LinkChain.default(4).parameters()
    return Biped(p["m"], p["l"], p["lc"], p["J"], p["g"])


def _pre_strike_state(b):
    """A state about 20 ms before a heel strike: the passive knee walker from a step's start (zero torque)."""
    q = np.array([0.1, 0.2, math.pi - 0.45, -0.25])
    from controller_fmu.gait import ground_pivot_angle
    q[0] = ground_pivot_angle(b, q[1:])
    from plant_fmu.walking import relabel
    q, _ = relabel(q, np.zeros(4), 2)            # the end posture: the front foot on the ground
    qd = np.array([-1.0, -0.3, 1.2, 0.4])
    # back off along the motion for 20 ms (the passive chain integrated backwards in time)
    st = WalkState(q.copy(), -qd.copy())
    r = walk_step(b, st, np.zeros(3), 0.0, 0.02)
    return r.state.q, -r.state.qd


def test_relabeled_torques_are_the_same_motors_seen_from_the_other_side():
    u = [0.0, 1.5, -2.0, 7.0]
    assert relabel_torques(u) == [0.0, -7.0, 2.0, -1.5]
    assert relabel_torques(relabel_torques(u)) == u


def test_the_torque_after_a_heel_strike_inside_a_step_acts_on_the_physical_actuators():
    """One communication step over a heel strike equals the two pieces stepped separately: up to the strike with
    tau, then from the strike with the relabeled tau (the motor at the old stance knee now drives the new swing
    knee, the other way round)."""
    b = _biped()
    q0, qd0 = _pre_strike_state(b)
    tau = np.array([3.0, -4.0, 1.0])
    whole = walk_step(b, WalkState(q0.copy(), qd0.copy()), tau, 0.0, 0.05)
    assert len(whole.impacts) == 1
    te, imp = whole.impacts[0]
    first = walk_step(b, WalkState(q0.copy(), qd0.copy()), tau, 0.0, te - 1e-12)
    assert not first.impacts
    assert np.max(np.abs(first.state.q - imp.q_minus)) < 1e-9
    after = WalkState(imp.q_plus.copy(), imp.qd_plus.copy())
    rest = walk_step(b, after, np.array(relabel_torques([0.0, *tau])[1:]), te, 0.05 - te)
    assert np.max(np.abs(rest.state.q - whole.state.q)) < 1e-9
    assert np.max(np.abs(rest.state.qd - whole.state.qd)) < 1e-7
    # with the old labels' torque the result differs measurably (the bug the relabeling removes)
    wrong = walk_step(b, WalkState(imp.q_plus.copy(), imp.qd_plus.copy()), tau, te, 0.05 - te)
    assert np.max(np.abs(wrong.state.qd - whole.state.qd)) > 1e-3


def test_the_plant_latches_the_exact_post_impact_state():
    b = _biped()
    q0, qd0 = _pre_strike_state(b)
    m = PlantModel(None, q0, qd0, walking=b)
    n = 4
    flat0 = m.flat
    qp, qdp = slice(4 * n + 9, 5 * n + 9), slice(5 * n + 9, 6 * n + 9)   # q_plus, qd_plus (then the ground outputs)
    assert flat0[qp] == list(q0) and flat0[qdp] == list(qd0)     # before a heel strike: the start
    m.advance(0.0, 0.05, [0.0, 0.0, 0.0])
    (kind, te, imp), = [e for e in m.events if e[0] == "impact"]
    assert m.flat[qp] == imp.q_plus.tolist() and m.flat[qdp] == imp.qd_plus.tolist()
    s = m.get_state()
    back = PlantModel.from_state(s)
    assert back.flat == m.flat
