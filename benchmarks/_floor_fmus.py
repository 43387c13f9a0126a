"""Two trivial pythonfmu FMUs with the plant's and the controller's interface (the FMI floor).

:func:`build_floor_fmus` writes ``floor_plant.fmu`` and ``floor_controller.fmu`` for n links:
the same variable names, causalities and counts as the project's FMUs (plant: inputs
``tau[2..n]``, outputs ``q, qd, x, y`` and ``energy``, parameters ``l, q_start, qd_start``;
controller: inputs ``q, qd``, outputs ``tau, e[1..4], xi[1..4], V, q_ref, qd_ref``), with
getters/setters of the same shape (one Python lambda per variable) and a ``do_step`` that does
no work.  Run through the orchestrator's master with the default system's wiring, they cost
what the FMI exchange itself costs.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

_PLANT = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

N = {n}


class FloorPlant(Fmi2Slave):
    description = "trivial plant: same interface as the n-link plant FMU, no dynamics"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        n = N
        self._tau = [0.0] * (n - 1)
        self._v = {{k: [0.0] * n for k in ("q", "qd", "x")}}
        self._v["y"] = [1.0] * n          # above the ground guard
        self._par = {{"l": [0.5] * n, "q_start": [0.0] * n, "qd_start": [0.0] * n}}
        self.energy = 0.0
        for i in range(2, n + 1):
            self.register_variable(Real(f"tau[{{i}}]", causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous,
                                        getter=lambda i=i: self._tau[i - 2],
                                        setter=lambda v, i=i: self._tau.__setitem__(i - 2, v)))
        for name in ("q", "qd", "x", "y"):
            for i in range(1, n + 1):
                self.register_variable(Real(f"{{name}}[{{i}}]", causality=Fmi2Causality.output,
                                            variability=Fmi2Variability.continuous,
                                            getter=lambda name=name, i=i: self._v[name][i - 1]))
        self.register_variable(Real("energy", causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous))
        for name in ("l", "q_start", "qd_start"):
            for i in range(1, n + 1):
                self.register_variable(Real(f"{{name}}[{{i}}]", causality=Fmi2Causality.parameter,
                                            variability=Fmi2Variability.fixed,
                                            getter=lambda name=name, i=i: self._par[name][i - 1],
                                            setter=lambda v, name=name, i=i:
                                            self._par[name].__setitem__(i - 1, v)))

    def exit_initialization_mode(self):
        self._v["q"] = list(self._par["q_start"])
        self._v["qd"] = list(self._par["qd_start"])

    def do_step(self, current_time, step_size):
        return True
'''

_CONTROLLER = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

N = {n}


class FloorController(Fmi2Slave):
    description = "trivial controller: same interface as the GA controller FMU, no law"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        n = N
        self._in = {{"q": [0.0] * n, "qd": [0.0] * n}}
        self._out = {{"tau": [0.0] * (n - 1), "e": [0.0] * 4, "xi": [0.0] * 4,
                     "q_ref": [0.1] * n, "qd_ref": [0.0] * n}}
        self.V = 0.0
        for name in ("q", "qd"):
            for i in range(1, n + 1):
                self.register_variable(Real(f"{{name}}[{{i}}]", causality=Fmi2Causality.input,
                                            variability=Fmi2Variability.continuous,
                                            getter=lambda name=name, i=i: self._in[name][i - 1],
                                            setter=lambda v, name=name, i=i:
                                            self._in[name].__setitem__(i - 1, v)))
        outs = [("tau", i, i - 2) for i in range(2, n + 1)]
        outs += [(w, k, k - 1) for w in ("e", "xi") for k in range(1, 5)]
        for name, i, j in outs:
            self.register_variable(Real(f"{{name}}[{{i}}]", causality=Fmi2Causality.output,
                                        variability=Fmi2Variability.continuous,
                                        getter=lambda name=name, j=j: self._out[name][j]))
        self.register_variable(Real("V", causality=Fmi2Causality.output,
                                    variability=Fmi2Variability.continuous))
        for name in ("q_ref", "qd_ref"):
            for i in range(1, n + 1):
                self.register_variable(Real(f"{{name}}[{{i}}]", causality=Fmi2Causality.output,
                                            variability=Fmi2Variability.continuous,
                                            getter=lambda name=name, i=i: self._out[name][i - 1]))

    def do_step(self, current_time, step_size):
        return True
'''


def build_floor_fmus(n: int, folder) -> tuple:
    """Build the two trivial FMUs for ``n`` links into ``folder``; return their paths."""
    from pythonfmu.builder import FmuBuilder

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, src in (("floor_plant", _PLANT), ("floor_controller", _CONTROLLER)):
            script = Path(tmp) / f"{name}.py"
            script.write_text(src.format(n=n), encoding="utf-8")
            out.append(FmuBuilder.build_FMU(script, dest=folder / f"{name}.fmu"))
    return tuple(Path(p) for p in out)
