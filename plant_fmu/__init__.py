"""Planar n-link mechanics and the plant FMU.

The mechanics (:mod:`plant_fmu.mechanics`) is a plain numpy library; the FMU wrapper and builder
live in separate modules and are the only ones that touch pythonfmu.
"""
from .mechanics import G_DEFAULT, LinkChain, ParameterError, ShapeError, default_parameters

__all__ = ["G_DEFAULT", "LinkChain", "ParameterError", "ShapeError", "default_parameters"]
