"""The controller across heel strikes: the symmetric step, the impact mismatch against physics, and
the library's multi-step loop against the two FMUs co-simulated by ``ga-walker run``."""
import csv
import subprocess
import sys

import numpy as np
import pytest

from controller_fmu.periodic import biped_of, impact_mismatch, symmetric_step, symmetry_error
from controller_fmu.runtime import DesignCache, default_parameters
from controller_fmu.scenarios import scenario
from controller_fmu.walk import closed_loop_step_map, walk
from plant_fmu.mechanics import LinkChain


@pytest.fixture(scope="module")
def default_ctrl():
    return scenario(4).controller()


def test_default_step_is_symmetric_and_its_swing_foot_lands_at_T(default_ctrl):
    ctrl = default_ctrl
    assert symmetry_error(ctrl) < 1e-9
    qT, _ = ctrl.reference(ctrl.T)
    x, y = ctrl.chain.link_ends(qT)
    assert abs(y[-1]) < 1e-9                      # the swing foot is on the ground at T
    # the rule behind it: a step that does not follow symmetric_step is not symmetric
    st = symmetric_step(0.5, 0.3, 0.5)
    assert (st.q1_T, st.qga_0, st.qga_T) == pytest.approx((-0.2, np.pi - 0.5, np.pi + 0.5))
    off = scenario(4).with_(step=st.__class__(T=0.5, q1_0=0.3, q1_T=-0.25, qga_0=st.qga_0,
                                              qga_T=st.qga_T)).controller()
    assert symmetry_error(off) > 0.04


def test_impact_mismatch_obeys_the_impact_laws(default_ctrl):
    """Angular momentum about the striking foot is conserved and the centre of mass's momentum changes
    by the impulse: computed here from the link kinematics, independently of the impact solver."""
    ctrl = default_ctrl
    bp = biped_of(ctrl.chain)
    mm = impact_mismatch(ctrl, bp)
    qT, qdT = ctrl.reference(ctrl.T)
    foot = np.array(ctrl.chain.link_ends(qT))[:, -1]
    H_before = bp.angular_momentum(qT, qdT, foot)
    assert mm.angular_momentum[0] == pytest.approx(H_before, rel=1e-10)
    M = ctrl.chain.total_mass
    eps = 1e-6
    c = lambda q, v: ctrl.chain.m @ (ctrl.chain.com_positions(q + eps * v) - ctrl.chain.com_positions(q - eps * v))[:, 0] / (2 * eps * M)
    vx_before = c(qT, qdT)
    assert M * (mm.com_velocity_x[0] - vx_before) == pytest.approx(mm.impulse[0], rel=1e-6)
    # the reference moves the centre of mass at a constant horizontal speed (xi4 constant)
    assert vx_before == pytest.approx(mm.com_velocity_x[1], rel=1e-9)
    # the measured mismatch of the default step (docs/walking.md): momentum and speed are lost
    assert mm.angular_momentum == pytest.approx((-7.0786, -9.9777), abs=1e-3)
    assert mm.rate_residual == pytest.approx(3.1355, abs=1e-3)


def _run_fmus(tmp_path, stop):
    out = tmp_path / "fmu"
    cmd = [sys.executable, "-m", "orchestrator", "run", "--set", "plant.walking=true", "--stop", str(stop),
           "--out", str(out), "--no-plots", "--quiet"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    rows = list(csv.DictReader(open(out / "results.csv")))
    t = np.array([float(r["time"]) for r in rows])
    q = np.array([[float(r[f"q[{i}]"]) for i in range(1, 5)] for r in rows])
    qd = np.array([[float(r[f"qd[{i}]"]) for i in range(1, 5)] for r in rows])
    steps = np.array([float(r["steps"]) for r in rows])
    return t, q, qd, steps


@pytest.mark.slow
def test_library_walk_equals_the_fmus_through_a_heel_strike(tmp_path):
    """The default system with the plant in walking mode, through both FMUs (a separate process),
    against controller_fmu.walk: the same numbers before and after the controller restarts its step."""
    t, q, qd, steps = _run_fmus(tmp_path, 0.6)
    assert steps[-1] == 1 and steps[0] == 0          # one heel strike (at 0.50 s) in the run
    bp = biped_of(LinkChain.default(4))
    r = walk(default_parameters(4), 4, bp, steps=5, h=1e-3, q0=q[0], qd0=qd[0], t_max=0.6)
    assert r.status == 1 and len(r.impacts) == 1
    assert r.t.shape == t.shape
    np.testing.assert_allclose(r.q, q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.qd, qd, rtol=0, atol=1e-11)
    np.testing.assert_array_equal(r.steps, steps)


def test_walk_reports_the_fall_of_the_default_step():
    """The default step is not periodic through the impact: the walker falls 0.14 s into its second
    step; the walk says so instead of raising."""
    bp = biped_of(LinkChain.default(4))
    r = walk(default_parameters(4), 4, bp, steps=3, h=1e-3)
    assert r.status == -1 and "fell" in r.message and len(r.impacts) == 1
    assert 0.5 < r.step_times[0] < 0.501


@pytest.mark.slow
def test_closed_loop_step_map_derivative_is_consistent():
    """From the reference's start the closed-loop step lands; its derivative along a perturbation of
    qd[1] by central differences at two step sizes agrees (the map is smooth there)."""
    p = default_parameters(4)
    bp = biped_of(LinkChain.default(4))
    cache = DesignCache()
    ctrl = cache.get(p, 4)
    q0, qd0 = ctrl.reference(0.0)
    z0 = np.concatenate([q0, qd0])
    base = closed_loop_step_map(p, 4, bp, z0, cache=cache)
    assert 0.5 < base.period < 0.501 and base.length == pytest.approx(0.4942, abs=1e-3)
    e = np.zeros(8)
    e[4] = 1.0
    d = []
    for s in (1e-4, 1e-5):
        zp = closed_loop_step_map(p, 4, bp, z0 + s * e, cache=cache).z
        zm = closed_loop_step_map(p, 4, bp, z0 - s * e, cache=cache).z
        d.append((zp - zm) / (2 * s))
    np.testing.assert_allclose(d[0], d[1], rtol=1e-3, atol=1e-4)
