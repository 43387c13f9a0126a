"""The walking design (issue 12): the symmetric reference, the zero dynamics' gait against the closed loop,
the step-to-step map, and ga-walker walk through the FMUs against the library's loop."""
import csv
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from controller_fmu.periodic import biped_of, symmetry_error, zero_dynamics_gait
from controller_fmu.runtime import DesignCache, default_parameters, design_controller
from controller_fmu.scenarios import walking_parameters, walking_scenario
from controller_fmu.walk import closed_loop_step_map, find_closed_loop_gait, walk

ROOT = Path(__file__).resolve().parents[1]


def _params(**extra):
    p = default_parameters(4)
    p.update(walking_parameters())
    p.update(extra)
    return p


@pytest.fixture(scope="module")
def law():
    return design_controller(_params(), 4)


def test_the_embedded_walking_system_holds_the_librarys_numbers():
    cfg = tomllib.loads((ROOT / "examples" / "hand_tuned_walk.toml").read_text())
    got = cfg["components"]["controller"]["parameters"]
    want = walking_parameters()
    assert set(got) == set(want)
    for k, v in want.items():
        assert got[k] == pytest.approx(v, abs=1e-15), k
    assert cfg["components"]["plant"]["parameters"]["walking"] is True


def test_the_walking_reference_is_symmetric_lands_at_T_and_clears_the_ground(law):
    ctrl = law.ctrl
    # exactly: the end posture from the step's angles and the constraints, relabeled, is the start
    from plant_fmu.walking import relabel
    st, co = ctrl.step, ctrl.coords
    def posture(q1, h):
        return co.embed(q1, h, 0.0, 0.0)[0]
    qe, _ = relabel(posture(st.q1_T, st.qga_T), np.zeros(4), 2)
    assert np.max(np.abs(qe - posture(st.q1_0, st.qga_0))) < 1e-12
    assert symmetry_error(ctrl) < 1e-8             # through the run-time table's fit
    qT, _ = ctrl.reference(ctrl.T)
    assert abs(ctrl.chain.link_ends(qT)[1][-1]) < 1e-9          # swing foot on the ground at T
    q0, _ = ctrl.reference(0.0)
    assert abs(ctrl.chain.link_ends(q0)[1][-1]) < 1e-9          # both feet down at the start
    heights = [ctrl.chain.link_ends(ctrl.reference(t)[0])[1][-1] for t in np.linspace(0.02, 0.98, 97) * ctrl.T]
    assert min(heights) > 0.0                                   # it clears the ground on (0, T)
    assert walking_scenario().step == ctrl.step


def test_the_zero_dynamics_predict_the_gait_the_closed_loop_walks(law):
    """The path's zero dynamics (an analysis of the reference and one impact) predict the fixed point
    of the walking closed loop (plant, law, impacts, blending) and its rate of convergence; the
    step-to-step control (stride_gain) makes it converge faster.  The walks start at the reference's
    own pace (xi2(0) = -7.55 kg m2/s), far from the gait's."""
    zd = zero_dynamics_gait(law.ctrl)
    assert zd.exists and 0.0 < zd.delta < 1.0 and zd.gain > 0
    bp = biped_of(law.ctrl.chain)
    q0, qd0 = law.ctrl.reference(0.0)
    assert law.ctrl.ref.xi2_0 < 1.3 * zd.xi2_plus          # a start far from the gait
    H = {}
    for gain in (0.0, 0.8):
        r = walk(_params(stride_gain=gain), 4, bp, steps=12, h=1e-3, q0=q0, qd0=qd0, t_max=20.0)
        assert r.status == 0, r.message
        H[gain] = np.array([bp.angular_momentum(i.q_plus, i.qd_plus, (0.0, 0.0)) for _, i in r.impacts])
    for h in H.values():
        assert h[-1] == pytest.approx(zd.xi2_plus, rel=0.01)           # the predicted fixed point
    d0 = np.abs(np.diff(H[0.0]))
    use = [k for k in range(len(d0) - 1) if d0[k] > 0.05]              # above the grid's noise floor
    ratio = d0[[k + 1 for k in use]] / d0[use]
    assert len(use) >= 3 and np.all(np.abs(ratio - zd.eigenvalue) < 0.1), (ratio, zd.eigenvalue)
    e0, e1 = np.abs(H[0.0] - zd.xi2_plus), np.abs(H[0.8] - zd.xi2_plus)
    assert e1[5] < 0.5 * e0[5], (e0, e1)


@pytest.mark.slow
def test_step_map_fixed_point_and_eigenvalues(law):
    """The fixed point of the closed-loop step map and its eigenvalues; the Jacobian by central
    differences at two step sizes agrees; the gait is stable with max |lambda| <= 0.5."""
    p = _params()
    bp = biped_of(law.ctrl.chain)
    cache = DesignCache()
    r = walk(p, 4, bp, steps=15, h=1e-3, t_max=20.0, cache=cache)
    z0 = np.concatenate([r.impacts[-1][1].q_plus, r.impacts[-1][1].qd_plus])
    gait = find_closed_loop_gait(p, 4, bp, z0, tol=1e-8, max_iter=40, fd_step=1e-5, cache=cache)
    assert gait.residual < 1e-7, gait.message
    assert gait.stable and gait.max_abs_eigenvalue <= 0.5
    J2 = np.empty_like(gait.jacobian)
    s = 3e-6
    for j in range(8):
        e = np.zeros(8)
        e[j] = s
        J2[:, j] = (closed_loop_step_map(p, 4, bp, gait.z + e, cache=cache).z
                    - closed_loop_step_map(p, 4, bp, gait.z - e, cache=cache).z) / (2 * s)
    # the map is piecewise smooth (the controller samples on the grid k h; at 1e-4 an impact time can
    # cross a grid point; the q1 column is the most sensitive): at 1e-5 and 3e-6 the differences agree
    # to 5 % of the Jacobian's size, and the dominant eigenvalues to 0.03
    np.testing.assert_allclose(gait.jacobian, J2, atol=0.05 * np.max(np.abs(J2)))
    lam2 = np.max(np.abs(np.linalg.eigvals(J2)))
    assert abs(lam2 - gait.max_abs_eigenvalue) < 0.03, (lam2, gait.max_abs_eigenvalue)
    assert gait.length == pytest.approx(0.396, abs=2e-3)


def _read(path):
    rows = list(csv.DictReader(open(path)))
    q = np.array([[float(r[f"q[{i}]"]) for i in range(1, 5)] for r in rows])
    qd = np.array([[float(r[f"qd[{i}]"]) for i in range(1, 5)] for r in rows])
    return (np.array([float(r["time"]) for r in rows]), q, qd, np.array([float(r["steps"]) for r in rows]))


@pytest.mark.slow
def test_five_steps_through_the_fmus_equal_the_librarys_loop(tmp_path):
    """ga-walker walk --steps 5 (both FMUs in fmpy, a separate process) against controller_fmu.walk from
    the same start: the same numbers through five heel strikes."""
    out = tmp_path / "w"
    p = subprocess.run([sys.executable, "-m", "orchestrator", "walk", str(ROOT / "examples" / "hand_tuned_walk.toml"),
                        "--steps", "5", "--out", str(out), "--no-plots", "--quiet"], capture_output=True, text=True,
                       timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    t, q, qd, steps = _read(out / "results.csv")
    assert steps[-1] == 5
    r = walk(_params(), 4, biped_of(walking_scenario().chain()), steps=5, h=1e-3, q0=q[0], qd0=qd[0],
             t_max=float(t[-1]) + 1.0)
    assert r.status == 0 and len(r.impacts) == 5
    assert r.t.shape == t.shape
    np.testing.assert_allclose(r.q, q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.qd, qd, rtol=0, atol=1e-11)
    np.testing.assert_array_equal(r.steps, steps)
    # the summary's cost of transport: joint work over M g d, with the library's mass (12 kg) and the
    # library loop's torques and rates (the FMU run read the masses from the plant FMU)
    import json
    s = json.loads((out / "summary.json").read_text())["summary"]
    ok = np.isfinite(r.tau).all(axis=1)
    power = np.where(ok, np.sum(np.abs(np.nan_to_num(r.tau) * r.qd[:, 1:]), axis=1), 0.0)
    work = float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(r.t)))
    dist = float(np.sum([i.new_stance_foot[0] for _, i in r.impacts]))
    M = walking_scenario().chain().total_mass
    assert s["cost_of_transport"] == pytest.approx(work / (M * 9.81 * dist), rel=2e-3)
    assert len(s["per_step"]) == 5 and s["steps"] == 5


def test_the_time_indexed_lqr_walks_the_design_too():
    """The sampled-data LQR (time-indexed) on the same reference walks it too, at the reference's own
    pace (T = 0.45 s a step): 20 heel strikes, the post-impact angular momentum alternating around
    its own fixed point with a shrinking amplitude."""
    p = _params(law=1)
    bp = biped_of(walking_scenario().chain())
    r = walk(p, 4, bp, steps=20, h=1e-3, t_max=30.0)
    assert r.status == 0 and len(r.impacts) == 20, r.message
    H = np.array([bp.angular_momentum(i.q_plus, i.qd_plus, (0.0, 0.0)) for _, i in r.impacts])
    swing = np.abs(np.diff(H))
    assert swing[-1] < 0.5 * swing[1]
    assert np.mean(np.diff([t for t, _ in r.impacts])) == pytest.approx(0.46, abs=0.02)


@pytest.mark.parametrize("T", [0.45, 0.4, 0.5])
def test_the_papers_law_does_not_walk_where_the_lqr_does(T):
    """Theorem 3 on the walking step (and at T = 0.4, 0.5 s) fails within 0.1 s of the first heel strike
    (a fall or an impact that would slip), where the LQR walks on (docs/walking.md)."""
    bp = biped_of(walking_scenario().chain())
    r0 = walk(_params(law=0, T=T), 4, bp, steps=3, h=1e-3, t_max=3.0)
    assert r0.status == -1 and len(r0.impacts) == 1, r0.message
    assert "fell" in r0.message or "slip" in r0.message
    assert r0.t[-1] < r0.impacts[0][0] + 0.1
    r1 = walk(_params(law=1, T=T), 4, bp, steps=3, h=1e-3, t_max=3.0)
    assert r1.status == 0 and len(r1.impacts) == 3
