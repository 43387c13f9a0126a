"""A set of designed gaits over ground slopes, chosen at each heel strike by the slope the strike measures.

The controller is not told the ground.  What it knows at a step's start is its posture: right after a heel
strike both feet are on the ground, and the vector from the trailing foot (the old stance foot) to the stance
foot is a chord of the ground.  Its angle is the slope of the step just taken (positive downhill, the plant's
``slope`` convention):

    p = sum_i l_i (-sin theta_i, cos theta_i)       (the swing foot, from the stance foot),
    slope = atan2(p_y, -p_x).

On a uniform slope this is the slope itself (to the rounding of the joint angles).  :class:`GaitSet` holds one
:class:`~controller_fmu.gait_law.GaitLaw` per gait, each designed for a slope, and at every step's start runs
the one designed nearest to the measured slope for that step (the start time too: there the posture is the
main gait's, so the main gait runs).  The post-impact correction of each law starts from where the strike left
the walker, so the switch needs no other transition.

A family of gaits switches smoothly only if its members are alike (their start postures and rates close): the
designer's ``near`` limit (``ga-walker design-gait --near``) keeps one; a warm start alone did not
(docs/walking_world.md).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .gait_law import GaitLaw

__all__ = ["GaitSet", "ground_slope"]


def ground_slope(biped, q) -> float:
    """The slope [rad] of the chord from the swing foot to the stance foot (positive downhill) of the
    :class:`~plant_fmu.walking.Biped` ``biped`` at the joint angles ``q`` (its swing foot from :meth:`Biped.foot`)."""
    p, _ = biped.foot(q, np.zeros(len(q)))
    return math.atan2(float(p[1]), -float(p[0]))


class GaitSet:
    """Designed-gait laws for several ground slopes, the one nearest the measured slope run in each step.

    Parameters
    ----------
    laws : sequence of GaitLaw
        The laws (all on the same model chain); ``laws[0]`` is the main gait: it runs until a step's start
        measures another slope.
    slopes : sequence of float
        The slope [rad] each law's gait was designed for (positive downhill), distinct.

    Raises
    ------
    ValueError
        Lengths differ, a slope is not finite or repeats, or the laws are for different chains.
    TypeError
        A law is not a :class:`~controller_fmu.gait_law.GaitLaw`.
    """

    law_name = "designed gaits over ground slopes"

    def __init__(self, laws: Sequence[GaitLaw], slopes: Sequence[float]):
        laws = list(laws)
        slopes = [float(v) for v in slopes]
        if not laws:
            raise ValueError("laws: a gait set needs at least one law")
        if len(laws) != len(slopes):
            raise ValueError(f"laws ({len(laws)}) and slopes ({len(slopes)}) differ in length")
        for i, law in enumerate(laws):
            if not isinstance(law, GaitLaw):
                raise TypeError(f"laws[{i}] must be a GaitLaw, got {type(law).__name__}")
            if law.n != laws[0].n or law.ga_joint != laws[0].ga_joint:
                raise ValueError(f"laws[{i}] is for another chain (n = {law.n}, GA joint {law.ga_joint}) than "
                                 f"laws[0] (n = {laws[0].n}, GA joint {laws[0].ga_joint})")
        if not all(math.isfinite(v) for v in slopes):
            raise ValueError(f"slopes = {slopes} must be finite")
        if len(set(slopes)) != len(slopes):
            raise ValueError(f"slopes = {slopes} repeat a slope")
        self.laws = laws
        self.slopes = np.array(slopes)
        self.main = laws[0]

    # the main law's design (period, chain, reference, ...) stands for the set
    def __getattr__(self, name):
        if name.startswith("__") or name in ("laws", "main", "slopes"):
            raise AttributeError(name)
        return getattr(self.main, name)

    def ground_slope(self, q) -> float:
        """The slope [rad] measured by the posture ``q`` (:func:`ground_slope`)."""
        return ground_slope(self.main.model, q)

    def select(self, slope: float) -> int:
        """The index of the gait designed nearest to ``slope`` (the first of two equally near)."""
        return int(np.argmin(np.abs(self.slopes - float(slope))))

    def step_start(self, q, qd):
        """At a step's start: the chosen law's step state (:meth:`GaitLaw.step_start`) with the chosen index
        appended (the set keeps no state of its own: a saved and restored controller continues alike)."""
        i = self.select(self.ground_slope(q))
        state = self.laws[i].step_start(q, qd)
        state.append(i)
        return state

    def active(self, state) -> GaitLaw:
        """The law that a step state runs (the main law before any step start)."""
        if state is not None and len(state) > 4 and state[4] is not None:
            return self.laws[int(state[4])]
        return self.main

    def _evaluate(self, t, q, qd, blend=None):
        return self.active(blend)._evaluate(t, q, qd, blend=blend)

    def evaluate(self, t, q, qd):
        return self.main.evaluate(t, q, qd)

    def report(self) -> dict:
        r = self.main.report()
        r["law"] = self.law_name
        r["gait_slopes"] = [float(v) for v in self.slopes]
        return r
