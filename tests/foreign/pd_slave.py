"""A plain PD posture-holding controller as a pythonfmu slave (test stand-in; no project code).

Built by ``tests/foreign/build_foreign.py`` with the project's generic builder
(``plant_fmu.fmubuild.build_fmu``), which renames this module uniquely per
build and completes the model description. The class line below is rewritten
per build (``PDController`` -> a unique model identifier).

Two variable namings (``names`` in the build configuration):

* ``"foreign"`` -- unlike the project's: inputs ``phi_i``, ``omega_i``,
  outputs ``u_i`` (i >= 2), parameters ``gain_p``, ``gain_d``, ``setpoint_i``;
* ``"ours"`` -- the project's controller interface (a stand-in until the real
  controller FMU exists): inputs ``q[i]``, ``qd[i]``; outputs ``tau[i]``,
  ``e[1..4]``, ``xi[1..4]``, ``V``, ``q_ref[i]``, ``qd_ref[i]``; parameters
  ``kp``, ``kd``, ``q_target[i]``. The "reference" is the constant posture
  q_target (qd_ref = 0), e[j] = q[j] - q_ref[j] (0 for j > N), xi[j] = q[j],
  V = sum of e[j]^2.

Law (direct feedthrough): u_i = -kp (q_i - target_i) - kd qd_i for i = 2..N.
"""
import json
import math
from pathlib import Path

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class PDController(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = json.loads((Path(str(kwargs["resources"])) / "fmu_config.json").read_text())
        n = self.n = int(cfg["n"])
        ours = cfg["names"] == "ours"
        self.kp, self.kd = float(cfg.get("kp", 100.0)), float(cfg.get("kd", 20.0))
        self.q = [0.0] * (n + 1)
        self.qd = [0.0] * (n + 1)
        self.target = [0.0] + [float(x) for x in cfg.get("target", [0.0] * n)]
        P, I, O = Fmi2Causality.parameter, Fmi2Causality.input, Fmi2Causality.output
        tun = Fmi2Variability.tunable

        def reg(name, causality, getter, setter=None, variability=None):
            self.register_variable(Real(name, causality=causality, variability=variability,
                                        getter=getter, setter=setter))

        qn, qdn = ("q[{}]", "qd[{}]") if ours else ("phi_{}", "omega_{}")
        un = "tau[{}]" if ours else "u_{}"
        for i in range(1, n + 1):
            reg(qn.format(i), I, self._get(self.q, i), self._set(self.q, i))
        for i in range(1, n + 1):
            reg(qdn.format(i), I, self._get(self.qd, i), self._set(self.qd, i))
        for i in range(2, n + 1):
            reg(un.format(i), O, (lambda i=i: self.torque(i)))
        if ours:
            for j in range(1, 5):
                reg(f"e[{j}]", O, (lambda j=j: self.error(j)))
            for j in range(1, 5):
                reg(f"xi[{j}]", O, (lambda j=j: self.q[j] if j <= n else 0.0))
            reg("V", O, lambda: sum(self.error(j) ** 2 for j in range(1, 5)))
            for i in range(1, n + 1):
                reg(f"q_ref[{i}]", O, self._get(self.target, i))
            for i in range(1, n + 1):
                reg(f"qd_ref[{i}]", O, lambda: 0.0)
        pn = ("kp", "kd") if ours else ("gain_p", "gain_d")
        reg(pn[0], P, lambda: self.kp, self._setattr("kp"), tun)
        reg(pn[1], P, lambda: self.kd, self._setattr("kd"), tun)
        tn = "q_target[{}]" if ours else "setpoint_{}"
        for i in range(1 if ours else 2, n + 1):
            reg(tn.format(i), P, self._get(self.target, i), self._set(self.target, i), tun)

    @staticmethod
    def _get(arr, i):
        return lambda: arr[i]

    @staticmethod
    def _set(arr, i):
        def setter(v):
            arr[i] = float(v)
        return setter

    def _setattr(self, name):
        def setter(v):
            setattr(self, name, float(v))
        return setter

    def torque(self, i):
        return -self.kp * (self.q[i] - self.target[i]) - self.kd * self.qd[i]

    def error(self, j):
        return self.q[j] - self.target[j] if j <= self.n else 0.0

    def do_step(self, current_time, step_size):
        return all(math.isfinite(x) for x in self.q + self.qd)
