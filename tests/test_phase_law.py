"""The phase-indexed path law (controller_fmu.phase): the phase, path tracking, momentum errors."""
import numpy as np
import pytest

from controller_fmu.closed_loop import simulate
from controller_fmu.controller import GAController
from controller_fmu.phase import PhaseLaw
from controller_fmu.reference import DesignError
from controller_fmu.sampled import SampledLQR
from controller_fmu.scenarios import default_scenario

SC = default_scenario()


@pytest.fixture(scope="module")
def ctrl():
    return GAController(SC.chain(), SC.ga_joint, SC.constraints, SC.step)


def test_the_phase_inverts_xi1_r_and_clamps_at_the_ends(ctrl):
    law = PhaseLaw(ctrl)
    for t in np.linspace(0.0, SC.step.T, 11):
        assert law.phase(ctrl.xi_reference(t)[0]) == pytest.approx(t, abs=1e-9)
    s = law._sign
    assert law.phase(law.x1_0 - s * 0.1) == 0.0
    assert law.phase(law.x1_T + s * 0.1) == SC.step.T


def test_on_the_reference_the_law_is_the_references_virtual_input(ctrl):
    """At a state on the reference the path error is zero and w equals w_r = 0 (the pseudo-passive
    step), so the torque equals the time-indexed laws' torque at zero error."""
    law = PhaseLaw(ctrl)
    for t in (0.05, 0.2, 0.4):
        q, qd = ctrl.reference(t)
        out = law.evaluate(t, q, qd)
        assert abs(out.w) < 1e-5
        ref = ctrl._evaluate(t, q, qd, w=0.0)
        assert out.tau == pytest.approx(ref.tau, abs=1e-6)


@pytest.mark.parametrize("dqd1", [-0.2, 0.2])
def test_a_momentum_error_is_absorbed_by_the_path_not_fought(ctrl, dqd1):
    """With the pivot rate off by -0.2 / +0.2 rad/s at the start (the walker arrives with more / less
    angular momentum), the phase law follows the path to its end posture at its own pace; the
    time-indexed LQR, which must be at the reference's posture at the reference's time, diverges or
    ends far off from the faster start."""
    q0, qd0 = ctrl.reference(0.0)
    qd0 = qd0 + np.array([dqd1, 0.0, 0.0, 0.0])
    law = PhaseLaw(ctrl)
    r = simulate(law, SC.chain(), q0, qd0, 1.5 * SC.step.T, h=1e-3)
    assert r.status == 0, r.message
    g = ctrl.coords.g
    # the path error y = xi3 - P(xi1) along the run
    ys = []
    for q, qd in zip(r.q, r.qd):
        xi = ctrl.lin.xi(q[0], q[g], qd[0], qd[g])
        if law._sign * (xi[0] - law.x1_T) >= 0:
            break
        tau = law.phase(xi[0])
        ys.append(abs(xi[2] - ctrl.ref.xi3(tau)))
    assert max(ys[50:]) < 0.05 * abs(ctrl.ref.xi3(0.0))
    # it reaches the end of the path (the end posture) within the run
    qT, _ = ctrl.reference(SC.step.T)
    reached = [k for k, q in enumerate(r.q) if abs(q[0] - qT[0]) < 5e-3 and abs(q[g] - qT[g]) < 5e-3]
    assert reached, "the end posture was not reached"
    if dqd1 < 0:
        lqr = SampledLQR(ctrl, 1e-3)
        rl = simulate(lqr, SC.chain(), q0, qd0, SC.step.T, h=1e-3)
        errl = float(np.max(np.abs(rl.q[-1] - qT))) if rl.status == 0 else np.inf
        assert errl > 0.05


def test_a_non_monotone_phase_is_refused(ctrl):
    law = PhaseLaw(ctrl)
    bad = object.__new__(GAController)
    bad.__dict__.update(ctrl.__dict__)
    from controller_fmu.reference import ChebTable
    tn = ChebTable.nodes(ctrl.T, 192)
    vals = np.array([ctrl._table(t) for t in tn])
    vals[:, 2 * ctrl.n] = np.cos(2 * np.pi * tn / ctrl.T)      # xi1_r goes back and forth
    bad._table = ChebTable.fit(ctrl.T, tn, vals, 128)
    with pytest.raises(DesignError, match="monotone"):
        PhaseLaw(bad)
    with pytest.raises(ValueError, match="pole"):
        PhaseLaw(ctrl, pole=-1.0)
    assert law.report()["law"] == "phase-indexed path law"
