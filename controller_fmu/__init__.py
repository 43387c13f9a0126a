"""GA-embedding walking controller (library and FMU).

The library (no pythonfmu import) implements the paper's method for any n >= 2 and any GA joint:

* :mod:`.constraints` -- virtual constraints ``q_j = phi_j(q_ga)`` (:class:`Poly63`, (63)).
* :mod:`.coordinates` -- the coordinate change (25)-(26) and its inverse (37)-(38).
* :mod:`.ga` -- the generalized Acrobot of Theorem 2 (paper's (41)-(48) and Lagrangian (52)).
* :mod:`.linearization` -- the partial exact linearization (53)-(54) and its inverse map.
* :mod:`.reference` -- the pseudo-passive step (55) (:class:`StepSpec`, :func:`design_reference`).
* :mod:`.tracking` -- Theorem 3 (mu's, gains, Lyapunov function).
* :mod:`.controller` -- :class:`GAController`, the n-link law of Theorem 1.
* :mod:`.sampled` -- :class:`SampledLQR`, the sampled-data LQR outer law (the FMU's default).
* :mod:`.closed_loop` -- :func:`simulate` (sample-and-hold or continuous time).
* :mod:`.scenarios` -- the default 4-link scenario and scenarios for n = 2, 3, 5.
"""
from .closed_loop import SimulationResult, perturbed_initial_state, simulate
from .constraints import ConstraintError, FunctionConstraint, Poly63
from .controller import ControllerOutput, DesignReport, GAController, InputError
from .coordinates import GACoordinates
from .ga import GeneralizedAcrobot
from .linearization import InverseMapError, PartialLinearization
from .reference import DesignError, NoBracketError, StepSpec
from .sampled import LQRWeights, SampledLQR
from .scenarios import Scenario, default_scenario, scenario
from .tracking import TrackingGains, design_gains

__all__ = [
    "ConstraintError", "ControllerOutput", "DesignError", "DesignReport", "FunctionConstraint",
    "GACoordinates", "GAController", "GeneralizedAcrobot", "InputError", "InverseMapError", "LQRWeights",
    "NoBracketError", "PartialLinearization", "Poly63", "SampledLQR", "Scenario", "SimulationResult",
    "StepSpec", "TrackingGains", "default_scenario", "design_gains", "perturbed_initial_state",
    "scenario", "simulate",
]
