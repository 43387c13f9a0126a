"""The run's estimate of the step-to-step map's dominant eigenvalue (orchestrator.results.step_map_estimate):
right on a known linear map with noise, and None with a reason where the run cannot tell (never a ratio of
noise); the knee check of a walking run (orchestrator.results._knee_offsets) on postures drawn by hand."""
from __future__ import annotations

import numpy as np
import pytest

from orchestrator.results import _knee_offsets, step_map_estimate


def _sequence(lam, k=20, noise=1e-6, seed=0, dim=8):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=dim)
    z_star = rng.normal(size=dim)
    return np.array([z_star + 0.05 * lam ** i * v + noise * rng.normal(size=dim) for i in range(k)])


@pytest.mark.parametrize("lam", [0.2, 0.36, 0.6, -0.4])
def test_a_contracting_map_is_estimated(lam):
    est = step_map_estimate(_sequence(lam))
    assert est["max_abs_eigenvalue"] == pytest.approx(abs(lam), abs=0.02)
    assert est["eigenvalue_pairs"] >= 2 and est["scatter_floor"] < 2e-4   # a slow decay raises the floor: conservative


def test_noise_alone_gives_no_estimate_and_says_why():
    rng = np.random.default_rng(3)
    est = step_map_estimate(1e-3 * rng.normal(size=(20, 8)))
    assert est["max_abs_eigenvalue"] is None
    assert "scatter" in est["max_abs_eigenvalue_reason"] and "too few" in est["max_abs_eigenvalue_reason"]


def test_too_few_steps_give_no_estimate():
    est = step_map_estimate(_sequence(0.3, k=4))
    assert est["max_abs_eigenvalue"] is None and "too few" in est["max_abs_eigenvalue_reason"]


def test_knee_offsets_see_a_knee_behind_its_legs_line():
    # a 4-link: stance foot (0, 0), stance knee, hip (0, 1), swing knee, swing foot (0.3, 0)
    def offsets(stance_knee_x, swing_knee_x):
        X = np.array([[stance_knee_x, 0.0, swing_knee_x, 0.3]])
        Y = np.array([[0.5, 1.0, 0.5, 0.0]])
        return _knee_offsets(X, Y, 4)[0]
    ahead = offsets(0.05, 0.2)            # both knees in front of their hip-foot lines (+x)
    assert ahead[0] == pytest.approx(0.05, rel=1e-12) and ahead[1] > 0
    behind = offsets(-0.02, 0.1)          # stance knee 2 cm behind; the swing line runs from (0, 1) to (0.3, 0)
    assert behind[0] == pytest.approx(-0.02, rel=1e-12)
    assert behind[1] < 0                  # (0.1, 0.5) is behind the line x = 0.15 at y = 0.5
