"""What ``ga-walker run --links N`` runs: the library's scenario for N, built from FMU parameters.

The orchestrator talks to FMUs only (it never imports ``controller_fmu``), so the scenarios of
:mod:`controller_fmu.scenarios` are repeated here as the data a configuration needs: which
joint is the GA joint (the hip), the start perturbation, and for n = 3 and n = 5 the link
parameters that make the step a walking step. The controller FMU's own defaults for N are the
library's scenario (``scenario(n)`` for n = 2..5, ``generic_scenario(n)`` beyond), so its
constraints, step and gains are used as they are; ``tests/test_links_scenarios.py`` checks
this table against the library.

=====  ===============================  =========  ==========================================
N      scenario                         GA joint   chain (m [kg], l [m]; uniform rods)
=====  ===============================  =========  ==========================================
2      Acrobot (compass gait)           2          the FMUs' default: two 6 kg, 1 m legs
3      3-link, swing knee               2          stance leg 6 kg, 1 m (the compass gait's
                                                   leg); swing thigh 4 kg, 0.5 m; swing shin
                                                   2 kg, **0.45 m**
4      default 4-link knee walker       3          the FMUs' default (the paper's Example 2)
5      5-link, knees and swing ankle    3          the 4-link's, its swing shin split into a
                                                   1.6 kg, 0.4 m shin and a 0.4 kg, 0.1 m foot
6, 7   N-link (generic pattern)         3          the FMUs' default (3 kg, 0.5 m rods)
>= 8   N-link segmented compass gait    N//2 + 1   the FMUs' default (3 kg, 0.5 m rods)
=====  ===============================  =========  ==========================================

Every rod has ``lc = l/2`` and ``J = m l^2/12``. Why n = 3 and n = 5 differ from the library's
scenario chains (identical 3 kg, 0.5 m rods): there the swing leg is longer than the stance
leg, and the reference's swing foot passes 0.50 m (n = 3) and 0.49 m (n = 5) below the ground.
With the chains above the reference's swing foot clears the ground on (0.05T, 0.95T) by 39 mm
(n = 3) and 10.6 mm (n = 5); the 4-link's clears it by 9.3 mm, the compass gait's touches it at
T/2 (both legs vertical). The generic and segmented scenarios keep uniform rods; for N = 6, 7
and odd N >= 9 the swing leg is the longer one and :func:`reference_foot_clearance` finds the
foot below the ground (the command warns).

Every scenario starts the plant at the reference plus the library's perturbation: +5 mrad on
q[1] and on every constraint joint, -5 mrad on the GA joint (n = 2: q[1] and q[2] only), and
stops when the hip (the distal end of link GA - 1) goes below the ground.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import SystemConfig, config_from_mapping, default_config

__all__ = ["LinksScenario", "links_scenario", "scenario_config", "reference_foot_clearance",
           "foot_warning", "DQ_PIVOT", "DQ_GA", "DQ_CONSTRAINTS"]

#: the library's perturbation [rad] (``controller_fmu.scenarios.Scenario`` defaults)
DQ_PIVOT, DQ_GA, DQ_CONSTRAINTS = 0.005, -0.005, 0.005


def _rods(m, l) -> dict:
    return {"m": list(m), "l": list(l), "lc": [x / 2.0 for x in l], "J": [a * b * b / 12.0 for a, b in zip(m, l)]}


@dataclass(frozen=True)
class LinksScenario:
    """One row of the table above."""

    n: int
    name: str
    ga_joint: int
    chain: dict | None = None       # m, l, lc, J lists (None: the FMUs' defaults)
    chain_text: str = "the FMUs' default chain"

    @property
    def perturbation(self) -> dict:
        """``"q[i]" -> rad`` added to the reference's start (the library's pattern)."""
        out = {"q[1]": DQ_PIVOT}
        for i in range(2, self.n + 1):
            dq = DQ_GA if i == self.ga_joint else (DQ_CONSTRAINTS if self.n > 2 else 0.0)
            if dq:
                out[f"q[{i}]"] = dq
        return out

    @property
    def hip(self) -> int:
        """Index i of the plant output y[i] at the hip (the distal end of link GA - 1)."""
        return self.ga_joint - 1

    def describe(self) -> str:
        pert = ", ".join(f"{k} {1e3 * v:+g}" for k, v in self.perturbation.items())
        return (f"{self.name}: the constraints, step and gains of controller_fmu.scenarios for N = {self.n} "
                f"(the controller FMU's defaults); GA joint {self.ga_joint}; {self.chain_text}; "
                f"start: the reference plus {pert} mrad")


_TABLE = {
    2: LinksScenario(2, "Acrobot (compass gait)", 2, None, "the FMUs' default chain: two 6 kg, 1 m legs"),
    3: LinksScenario(3, "3-link, swing knee", 2, _rods((6.0, 4.0, 2.0), (1.0, 0.5, 0.45)),
                     "stance leg 6 kg, 1 m; swing thigh 4 kg, 0.5 m; swing shin 2 kg, 0.45 m (uniform rods, "
                     "set on both FMUs so that the swing foot clears the ground)"),
    4: LinksScenario(4, "default 4-link knee walker", 3, None,
                     "the FMUs' default chain (the paper's Example 2: 2, 4, 4, 2 kg, 0.5 m rods)"),
    5: LinksScenario(5, "5-link, knees and swing ankle", 3, _rods((2.0, 4.0, 4.0, 1.6, 0.4), (0.5, 0.5, 0.5, 0.4, 0.1)),
                     "the 4-link's rods with the swing shin split into a 1.6 kg, 0.4 m shin and a 0.4 kg, 0.1 m "
                     "foot (uniform rods, set on both FMUs so that the swing foot clears the ground)"),
}


def links_scenario(n: int) -> LinksScenario:
    """The scenario ``--links n`` runs (n >= 2; see the module docstring)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise ValueError(f"--links must be an integer >= 2, got {n!r}")
    if n in _TABLE:
        return _TABLE[n]
    if n >= 8:
        return LinksScenario(n, f"{n}-link segmented compass gait", n // 2 + 1, None,
                             "the FMUs' default chain (3 kg, 0.5 m rods)")
    return LinksScenario(n, f"{n}-link (generic pattern)", 3, None, "the FMUs' default chain (3 kg, 0.5 m rods)")


def scenario_config(n: int, stop_time: float = 0.5, step_size: float = 1e-3) -> SystemConfig:
    """The system ``ga-walker run --links n`` runs: the project's controller and plant FMUs for n
    links, the scenario's chain on both, its perturbation, a guard on the hip (n = 4: the
    embedded default system)."""
    sc = links_scenario(n)
    if n == 4:
        return default_config().with_overrides(step_size=step_size, stop_time=stop_time)
    params = {}
    if sc.chain is not None:
        params = {f"{k}[{i}]": float(v) for k in ("m", "l", "lc", "J") for i, v in enumerate(sc.chain[k], 1)}
    data = {
        "simulation": {"stop_time": stop_time, "step_size": step_size},
        "components": {"controller": {"builtin": "controller", "links": n, "parameters": dict(params)},
                       "plant": {"builtin": "plant", "links": n, "parameters": dict(params)}},
        "initialization": {"reference": "controller", "plant": "plant", "perturbation": sc.perturbation},
        "guards": [{"variable": f"plant.y[{sc.hip}]", "min": 0.0, "description": "hip above the ground"}],
    }
    return config_from_mapping(data, source=f"<--links {n}: {sc.name}>")


def reference_foot_clearance(result, window=(0.05, 0.95)):
    """``(height [m], t [s])`` of the reference's lowest swing foot (the end of link N) on
    ``(t0 + 0.05 T, t0 + 0.95 T)``, T the run's length (the window of the summary's actual foot),
    from the recorded ``q_ref[i]`` and the plant's link lengths; None when there is no reference,
    no link lengths, or the run walks (its reference restarts at every step)."""
    from .plots import chain_points, is_walking, link_lengths

    v = result.values
    t = np.asarray(result.time, dtype=float)
    n = 0
    while f"q_ref[{n + 1}]" in v:
        n += 1
    if n < 2 or len(t) < 2 or is_walking(result):
        return None
    lengths = link_lengths(result)
    if lengths is None or len(lengths) != n:
        return None
    span = t[-1] - t[0]
    mask = (t > t[0] + window[0] * span) & (t < t[0] + window[1] * span)
    if not mask.any():
        return None
    idx = np.nonzero(mask)[0]
    q = np.array([v[f"q_ref[{i}]"] for i in range(1, n + 1)], dtype=float)
    heights = np.array([chain_points(q[:, k], lengths)[1][-1] for k in idx])
    j = int(np.argmin(heights))
    return float(heights[j]), float(t[idx[j]])


def foot_warning(result, tol: float = 1e-6) -> str | None:
    """The warning text when the reference's swing foot goes more than ``tol`` m below the ground."""
    low = reference_foot_clearance(result)
    if low is None or low[0] >= -tol:
        return None
    return (f"the reference's swing foot goes below the ground: {low[0]:+.4f} m at t = {low[1]:.3g} s "
            "(lowest on 0.05T..0.95T). The plant has no ground contact in a one-step run, so the run goes on, "
            "but this is not a walking step: shorten the swing leg (the FMUs' l[i]) or bend its knee more "
            "(the controller's b[i])")
