"""The project's designed gaits, shipped with the package: the defaults of the designed-gait law.

``controller_fmu/gaits/*.json`` holds one :class:`~controller_fmu.gait_design.GaitDesign` summary per file
(``design.json`` of ``ga-walker design-gait``), each for the plant's default chain; ``links4_robust.json`` and its
gait set ``links4_robust_slope*.json`` are the walker of ``ga-walker walk`` (``design-gait --robust``).
:func:`library_gaits` lists them; :func:`default_gait` is the one for ``n`` links that the controller FMU's gait
parameters default to (``law = 3`` then walks it); ``tests/test_gait_library.py`` checks every file against a fresh
evaluation of its gait (periodic, hybrid invariant, inside its limits).
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Dict, List, Optional

from .gait import GAIT_DEGREE, Gait

__all__ = ["GAIT_FOLDER", "library_gaits", "default_gait", "default_gait_parameters", "library_design", "gait_set_of"]

GAIT_FOLDER = Path(__file__).with_name("gaits")


@lru_cache(maxsize=1)
def library_gaits() -> Dict[str, dict]:
    """``{name: design summary}`` of every shipped gait (file stem -> ``design.json`` content)."""
    out = {}
    if GAIT_FOLDER.is_dir():
        for f in sorted(GAIT_FOLDER.glob("*.json")):
            out[f.stem] = json.loads(f.read_text())
    return out


def library_design(name: str) -> dict:
    """The summary of the shipped gait ``name`` (``KeyError`` naming the available ones)."""
    lib = library_gaits()
    if name not in lib:
        raise KeyError(f"no shipped gait {name!r}; available: {sorted(lib)}")
    return lib[name]


def gait_set_of(name: str) -> List[dict]:
    """The shipped gait set of the shipped gait ``name``: the summaries ``<name>_slope<S>.json`` (its further gaits
    for other slopes, ``design-gait --slopes``), by slope; empty when it has none."""
    lib = library_gaits()
    out = [d for stem, d in lib.items() if stem.startswith(f"{name}_slope")]
    return sorted(out, key=lambda d: d["request"]["slope"])


def default_gait(n: int) -> Optional[Gait]:
    """The default designed gait for ``n`` links (``links<n>_default.json``), or None."""
    d = library_gaits().get(f"links{int(n)}_default")
    return None if d is None else Gait.from_dict(d["gait"])


def default_gait_parameters(n: int) -> dict:
    """The controller FMU's gait parameters of :func:`default_gait` (zeros when there is none: ``law = 3``
    then asks for a gait)."""
    K = GAIT_DEGREE + 1
    p = {f"gait_q1[{k}]": 0.0 for k in range(1, K + 1)}
    p.update({f"gait_qga[{k}]": 0.0 for k in range(1, K + 1)})
    p.update({f"gait_phi[{j},{k}]": 0.0 for j in range(2, int(n) + 1) for k in range(1, K + 1)})
    g = default_gait(n)
    if g is not None:
        p.update(g.to_parameters())
    return p
