"""Uneven ground for the walking plant: foothold heights, given and seeded random.

The model
---------
The footholds are numbered in the order the walker uses them: the start stance foot stands on foothold 0, the
first heel strike lands on foothold 1, the k-th on foothold k.  Foothold ``k`` is at the height ``z_k`` above
the slope line through foothold 0 (a **vertical** offset, on top of ``slope``; the ground stays parallel to the
slope):

* ``z_0 = 0``;
* ``z_k = heights[k - 1]`` for ``k = 1 .. len(heights)`` (the plant's String parameter ``terrain_heights``);
* after the list, ``z_k = spread * (2 u_k - 1)``, uniform in ``[-spread, +spread)``, where ``u_k`` is the k-th
  output of a SplitMix64 generator seeded with ``seed`` (Steele, Lea, Flood 2014; the state after k increments
  of the golden-ratio constant, mixed, its top 53 bits times 2^-53).  Integer arithmetic and two exact or
  correctly rounded float operations: the native C plant (``plant_fmu/native/plant_native.c``, ``terrain_z``)
  gets the same heights bit for bit.  ``spread = 0`` gives ``z_k = 0.0`` exactly;
* ``z_{-1} = 0`` (behind the start foot the ground is at foothold 0's level).

``spread = 0`` and an empty list are the flat slope of the plant before terrain existed, bit for bit
(:attr:`Terrain.flat`).

Where the ground is (the rule, explicitly): during a step whose stance foot is on foothold ``k`` (``k`` heel
strikes so far), the ground **ahead** of the stance foot (a point's along-slope position from the stance foot
``s > 0``) is at foothold ``k + 1``'s level, the ground **behind** it (``s <= 0``) at foothold ``k - 1``'s level.
The swing foot's heel-strike guard, the scuff count and the fall check of the other joints all measure heights
to the level under the point by this rule (:func:`plant_fmu.walking.walk_step`); the impact itself is unchanged
(the ground's normal is the slope's).  Every height is measured from the stance foot, which stands on its own
foothold's level: a point's height above the level of foothold j is ``p . n - (z_j - z_k) cos(slope)``
(``p`` relative to the stance foot, ``n`` the slope's normal).
"""
from __future__ import annotations

import math
import re
from typing import Sequence, Union

from .mechanics import ParameterError

__all__ = ["MAX_SPREAD", "Terrain", "check_terrain", "parse_heights", "splitmix64", "uniform"]

#: the largest ``terrain_spread`` [m] accepted (a random step of +-10 cm is already rough ground)
MAX_SPREAD = 0.1

_MASK = 0xFFFFFFFFFFFFFFFF
_GOLDEN = 0x9E3779B97F4A7C15
#: one number: optional sign, digits with an optional decimal point (or a point and digits), optional exponent
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)
_SEPARATORS = re.compile(r"[\s,]+", re.ASCII)


def splitmix64(state: int) -> int:
    """SplitMix64's output for the generator state ``state`` (already incremented): the mix function."""
    z = state & _MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return z ^ (z >> 31)


def uniform(seed: int, k: int) -> float:
    """The k-th (k >= 1) number of SplitMix64 seeded with ``seed`` (taken modulo 2^64), in [0, 1)."""
    return (splitmix64((seed + k * _GOLDEN) & _MASK) >> 11) * 2.0 ** -53


def parse_heights(text) -> list:
    """``terrain_heights`` as a list of floats [m]: numbers separated by commas and/or whitespace (an empty or
    blank string: no heights).  A sequence of numbers is taken as it is.  ParameterError naming the parameter
    for anything else or a non-finite number."""
    if isinstance(text, str):
        tokens = [t for t in _SEPARATORS.split(text) if t]
        out = []
        for i, tok in enumerate(tokens, start=1):
            if not _NUMBER.fullmatch(tok):
                raise ParameterError(f"terrain_heights: entry {i} '{tok}' is not a number (give the foothold heights "
                                     f"in m, separated by commas or whitespace, e.g. \"0.02, -0.01, 0.03\")")
            out.append(float(tok))
    else:
        try:
            out = [float(v) for v in text]
        except (TypeError, ValueError):
            raise ParameterError(f"terrain_heights must be a string of numbers or a sequence of numbers, got "
                                 f"{text!r}") from None
    for i, v in enumerate(out, start=1):
        if not math.isfinite(v):
            raise ParameterError(f"terrain_heights: entry {i} = {v!r} m must be finite")
    return out


def check_terrain(spread=0.0, seed=0, heights="") -> tuple:
    """Validate the terrain parameters; ``(spread, seed, heights list)``.  ParameterError naming the parameter
    and its bound: ``terrain_spread`` finite in [0, MAX_SPREAD] m, ``terrain_seed`` an integer,
    ``terrain_heights`` numbers (:func:`parse_heights`)."""
    try:
        x = float(spread)
    except (TypeError, ValueError):
        raise ParameterError(f"terrain_spread must be a number, got {spread!r}") from None
    if not (math.isfinite(x) and 0.0 <= x <= MAX_SPREAD):
        raise ParameterError(f"terrain_spread = {spread!r} m must be finite and in [0, {MAX_SPREAD}] m "
                             f"(the footholds' random heights are uniform in [-terrain_spread, +terrain_spread])")
    if isinstance(seed, bool) or not isinstance(seed, int):
        try:
            fs = float(seed)
        except (TypeError, ValueError):
            raise ParameterError(f"terrain_seed must be an integer, got {seed!r}") from None
        if not (math.isfinite(fs) and fs == int(fs)):
            raise ParameterError(f"terrain_seed = {seed!r} must be an integer")
        seed = int(fs)
    return x + 0.0, int(seed), parse_heights(heights)


class Terrain:
    """Foothold heights (see the module docstring).

    Parameters
    ----------
    spread : float
        ``terrain_spread`` [m], in [0, 0.1].
    seed : int
        ``terrain_seed``.
    heights : str or sequence of float
        ``terrain_heights`` [m]: z_1, z_2, ... (then the random ones).
    """

    def __init__(self, spread: float = 0.0, seed: int = 0, heights: Union[str, Sequence[float]] = ""):
        self.spread, self.seed, self.heights = check_terrain(spread, seed, heights)
        self.heights = tuple(self.heights)

    @property
    def flat(self) -> bool:
        """No terrain: every ``z_k`` is 0 (the flat slope, bit for bit)."""
        return self.spread == 0.0 and not any(self.heights)

    def height(self, k: int) -> float:
        """``z_k`` [m], the height of foothold k above the slope line through foothold 0 (k < 0: 0)."""
        if k <= 0:
            return 0.0
        if k <= len(self.heights):
            return self.heights[k - 1]
        if self.spread == 0.0:
            return 0.0
        return self.spread * (2.0 * uniform(self.seed, k) - 1.0)

    def parameters(self) -> dict:
        """``terrain_spread``, ``terrain_seed``, ``terrain_heights`` (the list), JSON-able."""
        return {"terrain_spread": self.spread, "terrain_seed": self.seed, "terrain_heights": list(self.heights)}

    def __repr__(self) -> str:
        return f"Terrain(spread={self.spread!r}, seed={self.seed!r}, heights={list(self.heights)!r})"
