"""Scenarios as data: the default 4-link step (the paper's Example 2) and steps for n = 2, 3, 5.

Every scenario uses the plant's default chain (:meth:`plant_fmu.mechanics.LinkChain.default`),
all four poles of ``A_hat`` at -1 and ``kp = 1600``, ``kd = 80``, and starts the plant from the
reference's initial state plus a perturbation of the angles (velocities unperturbed).

* ``n = 4`` (default): knee walker; GA joint 3 (hip); stance knee (joint 2)
  ``Poly63(k0=-0.1, b=0.1)``, swing knee (joint 4) ``Poly63(k0=+0.1, b=0.2)``;
  ``T = 0.5 s``, ``q1: 0.3 -> -0.2``, hip ``pi - 0.5 -> pi + 0.5``; ``theta = 20``; perturbation
  ``dq1 = +0.005, dq_hip = -0.005, dq_knees = +0.005`` rad.
* ``n = 2``: the Acrobot / compass gait (1 m legs, 6 kg); no constraints, GA joint 2;
  ``T = 0.5 s``, ``q1: 0.25 -> -0.25``, ``q2: pi - 0.5 -> pi + 0.5`` (a symmetric step);
  ``theta = 20``; perturbation ``dq1 = +0.005, dq2 = -0.005``.
* ``n = 3``: stance leg, swing thigh, swing shin (uniform 0.5 m, 3 kg rods); GA joint 2
  (hip); swing knee (joint 3) ``Poly63(k0=0.1, b=0.2)``; the step of the 4-link
  (``T = 0.5``, ``q1: 0.3 -> -0.2``, hip ``pi - 0.5 -> pi + 0.5``); ``theta = 20``; perturbation as
  the 4-link's.  (With the hip as GA joint of a stance-knee 3-link -- stance shin, stance thigh,
  swing leg -- det J nearly vanishes mid-step and no pseudo-passive step exists: the light
  swing leg hardly moves the centre of mass.)  The swing leg is longer than the stance leg, so
  this is a tracking test, not a walking gait: the swing foot goes below the ground.
* ``n = 5``: stance shin, stance thigh, swing thigh, swing shin, swing foot (uniform 0.5 m, 3 kg
  rods); GA joint 3 (hip); stance knee (2) ``Poly63(-0.1, 0.1)``, swing knee (4)
  ``Poly63(0.1, 0.2)``, swing ankle (5) ``Poly63(0.0, 0.1)``; the 4-link's step; ``theta = 20``;
  perturbation as the 4-link's (every constraint joint +0.005).

The measured figures of every scenario are in ``tests/test_ctrl_scenarios.py``.

For other n, :func:`generic_scenario` extends the 5-link pattern (every joint after the swing
knee ``Poly63(0.0, 0.1)``) for n = 6, 7 (sample-and-hold 1 ms: V(T)/V(0) = 1.5e-2 and 8.4e-3,
max |q - q_ref| = 4.5e-3 and 1.0e-2 rad).  That pattern is refused for n >= 8 (N changes sign:
the long swing tail outweighs the stance leg), so for n >= 8 it is the *segmented compass gait*
of :func:`segmented_scenario`: GA joint ``n // 2 + 1`` (two legs of about n/2 links each), every
other joint held straight (``Poly63(0, 0)``), a smaller step (``q1: 0.2 -> -0.2``, GA joint
``pi - 0.4 -> pi + 0.4``) and softer constraint gains ``kp = 400, kd = 40`` (``kp = 1600`` is
unstable under 1 ms sample-and-hold for these long chains).  Measured, sample-and-hold at 1 ms
from the default perturbation: n = 8: V(T)/V(0) = 1.3e-2, max |q - q_ref| = 1.8e-2 rad;
n = 10: 5.3e-3, 1.8e-2 rad; n = 12: 3.2e-2, 2.1e-2 rad.  These are starting points (used by
``benchmarks/bench_cosim.py`` for the cost per step), not validated gaits.

Flat parameters (for an FMU): :func:`flat_parameters` lists a scenario as scalars and
per-joint arrays, :func:`controller_from_parameters` builds the controller from them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Dict

from plant_fmu.mechanics import LinkChain

from .constraints import Poly63
from .controller import GAController
from .reference import StepSpec

__all__ = ["Scenario", "default_scenario", "scenario", "generic_scenario", "segmented_scenario",
           "SCENARIO_LINKS",
           "flat_parameters", "controller_from_parameters", "walking_scenario", "walking_parameters",
           "WALKING_STEP", "WALKING_CONSTRAINTS"]

#: link counts with a predefined scenario
SCENARIO_LINKS = (2, 3, 4, 5)


@dataclass(frozen=True)
class Scenario:
    """A complete controller design and initial perturbation.

    Attributes
    ----------
    name : str
    n : int
    ga_joint : int
    constraints : dict joint -> Poly63 (unbound: the controller binds them to the step)
    step : StepSpec
    poles : tuple
    theta : float
    kp, kd : float
    dq1, dq_ga, dq_constraints : float
        Initial perturbation [rad] of the pivot, the GA joint and every constraint joint.
    """

    name: str
    n: int
    ga_joint: int
    constraints: Dict[int, Poly63]
    step: StepSpec
    poles: tuple = (-1.0, -1.0, -1.0, -1.0)
    theta: float = 20.0
    kp: float = 1600.0
    kd: float = 80.0
    dq1: float = 0.005
    dq_ga: float = -0.005
    dq_constraints: float = 0.005
    chain_parameters: dict = field(default=None)

    def chain(self) -> LinkChain:
        """The scenario's chain (the plant's default chain unless parameters are given)."""
        if self.chain_parameters is not None:
            return LinkChain(**self.chain_parameters)
        return LinkChain.default(self.n)

    def with_(self, **changes) -> "Scenario":
        """A copy with some fields changed (e.g. ``theta=24``)."""
        return replace(self, **changes)

    def controller(self, chain: LinkChain = None, **overrides) -> GAController:
        """Design the controller (``overrides`` are passed to :class:`GAController`)."""
        kw = dict(poles=self.poles, theta=self.theta, kp=self.kp, kd=self.kd)
        kw.update(overrides)
        return GAController(chain if chain is not None else self.chain(), self.ga_joint,
                            dict(self.constraints), self.step, **kw)

    def initial_state(self, ctrl: GAController, scale: float = 1.0):
        """``(q0, qd0)``: the reference at t = 0 plus ``scale`` times the perturbation."""
        from .closed_loop import perturbed_initial_state
        return perturbed_initial_state(ctrl, dq1=self.dq1, dq_ga=self.dq_ga,
                                       dq_constraints=self.dq_constraints, scale=scale)


_STEP4 = StepSpec(T=0.5, q1_0=0.3, q1_T=-0.2, qga_0=math.pi - 0.5, qga_T=math.pi + 0.5)


def default_scenario() -> Scenario:
    """The default scenario (the paper's Example 2 on the default 4-link)."""
    return scenario(4)


def scenario(n: int) -> Scenario:
    """The predefined scenario for ``n`` links (2, 3, 4 or 5); see the module docstring."""
    if n == 4:
        return Scenario("default 4-link knee walker", 4, 3,
                        {2: Poly63(k0=-0.1, b=0.1), 4: Poly63(k0=0.1, b=0.2)}, _STEP4)
    if n == 2:
        return Scenario("Acrobot (compass gait)", 2, 2, {},
                        StepSpec(T=0.5, q1_0=0.25, q1_T=-0.25, qga_0=math.pi - 0.5,
                                 qga_T=math.pi + 0.5), dq_constraints=0.0)
    if n == 3:
        return Scenario("3-link, swing knee", 3, 2, {3: Poly63(k0=0.1, b=0.2)}, _STEP4)
    if n == 5:
        return generic_scenario(5)
    raise ValueError(f"no predefined scenario for n = {n}; available: {SCENARIO_LINKS} "
                     f"(generic_scenario(n) extends the pattern to n >= 5, unvalidated)")


def generic_scenario(n: int) -> Scenario:
    """A scenario for any ``n >= 5``.

    n = 5..7: the 5-link pattern: GA joint 3, stance knee ``Poly63(-0.1, 0.1)``, swing knee (4)
    ``Poly63(0.1, 0.2)``, every further joint ``Poly63(0.0, 0.1)``, the 4-link's step.
    n >= 8: :func:`segmented_scenario` (the 5-link pattern is infeasible there).
    Validated for n = 5 only (see the module docstring for the measured figures)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 5:
        raise ValueError(f"generic_scenario needs an integer n >= 5, got {n!r}")
    if n >= 8:
        return segmented_scenario(n)
    cons = {2: Poly63(k0=-0.1, b=0.1), 4: Poly63(k0=0.1, b=0.2)}
    for j in range(5, n + 1):
        cons[j] = Poly63(k0=0.0, b=0.1)
    name = "5-link, knees and swing ankle" if n == 5 else f"{n}-link (generic pattern)"
    return Scenario(name, n, 3, cons, _STEP4)


def segmented_scenario(n: int) -> Scenario:
    """The segmented compass gait for ``n >= 4`` links (used by :func:`generic_scenario` for
    n >= 8): the plant's default chain of identical rods, GA joint ``n // 2 + 1`` (stance leg of
    ``n // 2`` links, swing leg of the rest), every other actuated joint held straight
    (``Poly63(k0=0, b=0)``), step ``T = 0.5 s``, ``q1: 0.2 -> -0.2``, GA joint
    ``pi - 0.4 -> pi + 0.4``, ``theta = 20``, ``kp = 400``, ``kd = 40``; the default
    perturbation (every constraint joint +0.005 rad)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 4:
        raise ValueError(f"segmented_scenario needs an integer n >= 4, got {n!r}")
    ga = n // 2 + 1
    cons = {j: Poly63(k0=0.0, b=0.0) for j in range(2, n + 1) if j != ga}
    step = StepSpec(T=0.5, q1_0=0.2, q1_T=-0.2, qga_0=math.pi - 0.4, qga_T=math.pi + 0.4)
    return Scenario(f"{n}-link segmented compass gait", n, ga, cons, step, kp=400.0, kd=40.0)


def flat_parameters(sc: Scenario) -> dict:
    """The scenario as flat parameters: per-link ``m, l, lc, J`` (lists of n), ``g``,
    ``ga_joint``, ``T, q1_0, q1_T, qga_0, qga_T``, per-joint ``k0, b, s0, sT`` (lists of n
    indexed by joint - 1; entries of joint 1 and of the GA joint are unused and 0), ``poles``
    (4), ``theta, kp, kd``."""
    ch = sc.chain().parameters()
    per = {name: [0.0] * sc.n for name in ("k0", "b", "s0", "sT")}
    for j, c in sc.constraints.items():
        for name, arr in per.items():
            arr[j - 1] = float(getattr(c, name))
    st = sc.step
    return dict(m=ch["m"], l=ch["l"], lc=ch["lc"], J=ch["J"], g=ch["g"], ga_joint=sc.ga_joint,
                T=st.T, q1_0=st.q1_0, q1_T=st.q1_T, qga_0=st.qga_0, qga_T=st.qga_T,
                **per, poles=list(sc.poles), theta=sc.theta, kp=sc.kp, kd=sc.kd)


def controller_from_parameters(m, l, lc, J, g, ga_joint, T, q1_0, q1_T, qga_0, qga_T, k0, b,
                               poles, theta, kp, kd, s0=None, sT=None,
                               **controller_options) -> GAController:
    """Build a :class:`GAController` from flat parameters (see :func:`flat_parameters`).

    Every actuated joint other than the GA joint gets ``Poly63(k0[j-1], b[j-1], s0[j-1],
    sT[j-1])`` bound to the step (end slopes 0 where ``s0``, ``sT`` are not given).  Raises :class:`ValueError`
    subclasses naming the bad parameter (``ParameterError`` for the chain, ``DesignError`` for the step, ...).
    """
    chain = LinkChain(m, l, lc, J, g)
    n = chain.n
    if isinstance(ga_joint, float) and ga_joint.is_integer():
        ga_joint = int(ga_joint)
    s0 = [0.0] * n if s0 is None else s0
    sT = [0.0] * n if sT is None else sT
    for name, arr in (("k0", k0), ("b", b), ("s0", s0), ("sT", sT)):
        if len(arr) != n:
            raise ValueError(f"{name} must have one entry per joint ({n}), got {len(arr)}")
    cons = {j: Poly63(k0=float(k0[j - 1]), b=float(b[j - 1]), s0=float(s0[j - 1]),
                      sT=float(sT[j - 1]))
            for j in range(2, n + 1) if j != ga_joint}
    step = StepSpec(T=T, q1_0=q1_0, q1_T=q1_T, qga_0=qga_0, qga_T=qga_T)
    return GAController(chain, ga_joint, cons, step, poles=tuple(poles), theta=theta, kp=kp,
                        kd=kd, **controller_options)


#: The walking design of the default 4-link knee walker (docs/walking.md, "The walking
#: design"): a symmetric step with the knees bent the other way than the one-step scenario's
#: (stance knee +0.16 rad, straightening by 0.1 rad at mid-step; swing knee -0.16 rad), a swing knee
#: that starts flexing at once (slope 3 rad/rad: the swing foot clears the ground by 2.8 mm at its
#: lowest), flexes by 0.6 rad at mid-step and returns with
#: slope -0.5 rad/rad, hip pi - 0.4 -> pi + 0.4, q1 0.12 -> -0.28 (= (a - k)/2: both feet on the
#: ground at both ends; step length 0.396 m), T = 0.45 s, the pseudo-passive reference (w_r = 0),
#: tracked as a path by the phase-indexed law (law 2) with post-impact blending and the contact
#: bound.
WALKING_STEP = StepSpec(T=0.45, q1_0=0.12, q1_T=-0.28, qga_0=math.pi - 0.4, qga_T=math.pi + 0.4)
WALKING_CONSTRAINTS = {2: Poly63(k0=0.16, b=-0.1), 4: Poly63(k0=-0.16, b=0.6, s0=3.0, sT=-0.5)}


def walking_scenario() -> Scenario:
    """The walking design of the 4-link knee walker (:data:`WALKING_STEP`,
    :data:`WALKING_CONSTRAINTS`; the default chain, GA joint 3 (the hip), the default
    perturbation)."""
    return Scenario("4-link knee walker, walking design", 4, 3, dict(WALKING_CONSTRAINTS), WALKING_STEP)


def walking_parameters() -> dict:
    """The controller FMU parameters of the walking design that differ from the FMU's defaults
    (``law = 2``, the step, the constraints); ``examples/hand_tuned_walk.toml`` holds the same
    numbers (tested)."""
    st = WALKING_STEP
    p = {"law": 2, "T": st.T, "q1_start": st.q1_0, "q1_end": st.q1_T, "qga_start": st.qga_0,
         "qga_end": st.qga_T}
    for j, c in WALKING_CONSTRAINTS.items():
        p.update({f"k0[{j}]": c.k0, f"b[{j}]": c.b, f"slope_start[{j}]": c.s0, f"slope_end[{j}]": c.sT})
    return p
