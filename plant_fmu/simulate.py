"""The plant as a stepped model (used by the plant FMU) and an in-process sample-and-hold loop.

:class:`PlantModel` holds everything the plant FMU needs between communication points -- the
chain, the time, ``q``, ``qd`` and the outputs derived from them -- checks its inputs, and
advances by exactly one call of :func:`plant_fmu.integrate.step` per communication step.
The FMU wrapper (:mod:`plant_fmu.fmu_slave`) only registers variables and calls
:meth:`PlantModel.advance`; :func:`simulate_plant` runs the same arithmetic in-process, so the
FMU and the library loop agree bit for bit.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence, Union

import numpy as np

from .contact import (CONTACT_ERROR, CONTACT_OFF, CONTACT_WARN, _mean_force, _momentum, check_contact_mode,
                      contact_violation, friction_ratio, ground_force, normal_tangent, violation_message)
from .integrate import DEFAULT_MAX_SUBSTEP, DEFAULT_TOL, IntegrationError, step
from .mechanics import LinkChain, ParameterError, default_parameters
from .terrain import Terrain
from .walking import Biped, FallError, ImpactError, WalkState, walk_step

__all__ = ["PlantModel", "PlantStepError", "default_start", "simulate_plant"]


class PlantStepError(ArithmeticError):
    """A communication step was refused (non-finite input or state); the state is unchanged."""


def default_start(n: int):
    """Default initial state ``(q_start, qd_start)`` of the plant FMU for n links.

    * n = 4: the start of the default walking scenario, ``q = (0.3, -0.1, pi - 0.5, 0.1)``
      (stance shin leaning 0.3 rad, stance knee -0.1, hip pi - 0.5, swing knee +0.1).
    * n = 2: the compass-gait stance ``q = (0.3, pi - 0.6)`` (both legs 0.3 rad from the
      vertical, the swing leg hanging down).
    * other n: the straight chain leaning 0.3 rad, ``q = (0.3, 0, ..., 0)``.

    Velocities are zero.
    """
    n = LinkChain.default(n).n  # validates n
    if n == 4:
        q = [0.3, -0.1, math.pi - 0.5, 0.1]
    elif n == 2:
        q = [0.3, math.pi - 0.6]
    else:
        q = [0.3] + [0.0] * (n - 1)
    return np.array(q, dtype=float), np.zeros(n)


def _finite_vector(name: str, value, n: int) -> np.ndarray:
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.size != n:
        raise ParameterError(f"{name} must have {n} entries, got {arr.size}")
    for i, v in enumerate(arr, start=1):
        if not math.isfinite(v):
            raise ParameterError(f"{name}[{i}] = {v} must be finite")
    return arr


def _positive(name, value, unit):
    try:
        value = float(value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a number, got {value!r}") from exc
    if not (math.isfinite(value) and value > 0):
        raise ParameterError(f"{name} = {value} {unit} must be finite and > 0")
    return value


def _floats(params: dict) -> dict:
    """A parameter dict with plain floats (lists for the per-link ones): JSON-able, exact."""
    return {k: (list(map(float, v)) if isinstance(v, (list, tuple, np.ndarray)) else float(v))
            for k, v in params.items()}


class PlantModel:
    """The n-link plant between communication points.

    Parameters
    ----------
    chain : LinkChain
    q0, qd0 : array_like, shape (n,)
        Initial state [rad], [rad/s]; must be finite (the message names ``q_start[i]`` /
        ``qd_start[i]``, the FMU parameters).
    max_substep : float
        Largest internal substep of :func:`plant_fmu.integrate.step` [s] (finite, > 0).
    tol : float
        Local error tolerance of :func:`plant_fmu.integrate.step` [-] (finite, > 0).
    t0 : float
        Initial time [s].

    walking : Biped or None
        Walking mode (:mod:`plant_fmu.walking`): the chain is ``walking.chain`` (the hip mass lumped
        in), heel strikes swap the legs, and the outputs are in the world frame.  ``None``: the
        pinned chain (default; bit for bit as before walking existed).
    mu : float
        Friction coefficient of the stance foot for the contact check (pinned mode; walking mode
        uses ``walking.mu``), > 0.
    contact_check : int
        0 off, 1 warn (default: one ``("contact", t, message)`` event per stance), 2 error (a step
        whose mean ground force lifts off or slips is refused with :class:`PlantStepError`, state
        kept).  See :mod:`plant_fmu.contact`.

    The force at the hip (a push, the FMU's ``F_ext_x``, ``F_ext_y``) is an argument of :meth:`advance`, held
    over the step like the torques; the terrain (walking) is ``walking.terrain`` (:mod:`plant_fmu.terrain`).

    Attributes
    ----------
    time, q, qd, x, y, energy
        Current time and state and the outputs derived from it (link ends [m], energy [J]); in
        walking mode ``x, y`` are in the world frame and ``energy`` counts the potential from
        ``y = 0`` of the world.
    steps, scuffs : int
        Heel strikes and scuffs so far (walking mode; 0 otherwise).
    t_impact, stance, impact_loss, impact_friction_ratio
        The last heel strike's time [s], the stance foot (world frame) [m], the kinetic energy lost
        [J] and ``|F_t / F_n|`` of its impulse.
    grf : ndarray (2,)
        The ground's force on the stance foot [N] (world frame), the mean over the last
        communication step (:func:`plant_fmu.contact.mean_ground_force`; impulses of heel strikes
        excluded, the step's push ``f_ext`` taken out: ``dp/h + (0, M g) - f_ext``); before the first step: the
        instantaneous force of the initial state with zero torques and no push.
    friction_ratio : float
        ``|F_t| / F_n`` of ``grf`` (tangential and normal to the ground; negative: lift-off).
    events : list
        What the last :meth:`advance` met: ``("impact", t, ImpactResult)``,
        ``("scuff", t, {"s": ..., "d": ...})`` and ``("contact", t, message)`` (for the FMU's log).
    flat : list of float
        The Real outputs as one plain list in FMU order: q[1..n], qd[1..n], x[1..n], y[1..n],
        energy, t_impact, stance_x, stance_y, impact_loss, impact_friction_ratio, grf_x, grf_y,
        friction_ratio, q_plus[1..n], qd_plus[1..n], ground_height, ground_height_next.
    ground_height, ground_height_next : float
        Walking: ``z_k`` and ``z_{k+1}`` [m] of the stance foot's foothold k and the next one
        (:mod:`plant_fmu.terrain`); 0 when pinned.
    """

    def __init__(self, chain: LinkChain, q0, qd0, max_substep: float = DEFAULT_MAX_SUBSTEP,
                 t0: float = 0.0, tol: float = DEFAULT_TOL, walking: "Biped" = None,
                 mu: float = 0.8, contact_check: int = CONTACT_WARN):
        self.walking = walking
        self.chain = chain if walking is None else walking.chain
        n = self.chain.n
        q0 = _finite_vector("q_start", q0, n)
        qd0 = _finite_vector("qd_start", qd0, n)
        self.max_substep = _positive("max_substep", max_substep, "s")
        self.tol = _positive("tol", tol, "(relative and absolute)")
        if walking is None:
            Biped.check_extras(mu=mu)
            self.mu = float(mu)
            self._normal, self._tangent = normal_tangent(0.0)
        else:
            self.mu = walking.mu
            self._normal, self._tangent = walking.normal, walking.tangent
        self.contact_check = check_contact_mode(contact_check)
        self.time = float(t0)
        self.walk = WalkState(q0, qd0, t_impact=float(t0)) if walking is not None else None
        self.events = []
        #: the stance (heel strikes so far) whose contact violation was already reported, or -1
        self.contact_warned = -1
        self._s = self.chain._d.s.tolist()
        self._weight = self.chain.total_mass * self.chain.g
        self._nl, self._tl = self._normal.tolist(), self._tangent.tolist()
        self._set_grf(ground_force(self.chain, q0, qd0, np.zeros(n - 1)))
        self._commit(q0, qd0)

    @classmethod
    def from_parameters(cls, m, l, lc, J, g, q_start, qd_start,
                        max_substep: float = DEFAULT_MAX_SUBSTEP, tol: float = DEFAULT_TOL,
                        t0: float = 0.0, walking: bool = False, slope: float = 0.0,
                        m_hip: float = 0.0, mu: float = 0.8, contact_check: int = CONTACT_WARN,
                        terrain_spread: float = 0.0, terrain_seed: int = 0, terrain_heights=""):
        """Validate every parameter (errors name it, e.g. ``m[2] = -1.0 kg ...``) and build.

        ``walking=True`` builds a :class:`~plant_fmu.walking.Biped` with ``slope`` [rad], ``m_hip``
        [kg], ``mu`` and the terrain (``terrain_spread`` [m] in [0, 0.1], ``terrain_seed``, ``terrain_heights``:
        a string of numbers [m] or a sequence; :mod:`plant_fmu.terrain`); with ``walking=False`` the slope and
        the terrain are not used (but checked), ``m_hip`` is lumped into the
        pinned chain's link n/2 too (n even) and ``mu`` is the stance foot's friction coefficient.
        ``contact_check``: 0 off, 1 warn, 2 error (:mod:`plant_fmu.contact`).
        """
        check_contact_mode(contact_check)
        terrain = Terrain(terrain_spread, terrain_seed, terrain_heights)
        if walking:
            return cls(None, q_start, qd_start, max_substep, t0, tol,
                       walking=Biped(m, l, lc, J, g, m_hip=m_hip, slope=slope, mu=mu, terrain=terrain),
                       contact_check=contact_check)
        chain = LinkChain(m, l, lc, J, g)
        Biped.check_extras(m_hip=m_hip, slope=slope, mu=mu)
        if float(m_hip) > 0:
            if chain.n % 2:
                raise ParameterError(f"m_hip = {m_hip!r} kg needs a hip: an even number of links, got "
                                     f"n = {chain.n}")
            chain = Biped.lump_hip_mass(chain, float(m_hip))
        return cls(chain, q_start, qd_start, max_substep, t0, tol, mu=mu, contact_check=contact_check)

    @property
    def n(self) -> int:
        return self.chain.n

    @property
    def steps(self) -> int:
        return 0 if self.walk is None else self.walk.steps

    @property
    def scuffs(self) -> int:
        return 0 if self.walk is None else self.walk.scuffs

    def _outputs(self, ql, qdl):
        x, y, e = self.chain._outputs(ql, qdl)   # = link_ends, energy
        w = self.walk
        if w is None:
            return x, y, e, [0.0, 0.0, 0.0, 0.0, 0.0], [0.0] * (2 * len(ql) + 2)
        sx, sy = float(w.stance[0]), float(w.stance[1])
        x = [v + sx for v in x]
        y = [v + sy for v in y]
        e = e + self._weight * sy                 # total mass x g, as the ground force's weight
        tr = self.walking.terrain
        return (x, y, e, [w.t_impact, sx, sy, w.impact_loss, w.friction_ratio],
                w.q_plus.tolist() + w.qd_plus.tolist() + [tr.height(w.steps), tr.height(w.steps + 1)])

    @property
    def ground_height(self) -> float:
        return self.flat[-2]

    @property
    def ground_height_next(self) -> float:
        return self.flat[-1]

    def _set_grf(self, force, f_n=None, f_t=None):
        self.grf = np.array(force, dtype=float)
        if f_n is None:
            f_n, f_t = float(self.grf @ self._normal), float(self.grf @ self._tangent)
        self.friction_ratio = friction_ratio(f_n, f_t)

    def _contact_outputs(self):
        return [float(self.grf[0]), float(self.grf[1]), self.friction_ratio]

    def _commit(self, q, qd):
        ql, qdl = q.tolist(), qd.tolist()
        self._mom = _momentum(self._s, ql, qdl)     # the start of the next step's mean force
        x, y, e, extra, plus = self._outputs(ql, qdl)
        self.q, self.qd, self.x, self.y, self.energy = q, qd, np.array(x), np.array(y), e
        self.flat = ql + qdl + list(x) + list(y) + [e] + extra + self._contact_outputs() + plus

    def advance(self, t: float, h: float, tau, f_ext=None) -> None:
        """Advance from ``t`` by ``h`` with the torques ``tau`` (joints 2..n) held, and the force
        ``f_ext = (F_x, F_y)`` [N] (world frame; None: zero) at the hip (chain joint ``n // 2 + 1``) held too.

        Raises
        ------
        PlantStepError
            For a non-finite or wrongly sized torque or push, a bad step size, or a step whose state or
            outputs are non-finite.  The message names the variable and the time; the state is
            left unchanged.
        """
        n = self.n
        tau = np.array(tau, dtype=float).reshape(-1)
        if tau.size != n - 1:
            raise PlantStepError(f"tau must have {n - 1} entries (joints 2..{n}), got {tau.size}")
        tl = tau.tolist()
        if not all(map(math.isfinite, tl)):
            for i, v in enumerate(tl, start=2):
                if not math.isfinite(v):
                    raise PlantStepError(f"input tau[{i}] = {v} N.m is not finite at t = {t!r} s; "
                                         f"step refused, state kept")
        if f_ext is None:
            fx = fy = 0.0
        else:
            fe = np.array(f_ext, dtype=float).reshape(-1)
            if fe.size != 2:
                raise PlantStepError(f"f_ext must have 2 entries (F_ext_x, F_ext_y), got {fe.size}")
            fx, fy = float(fe[0]), float(fe[1])
            for name, v in (("F_ext_x", fx), ("F_ext_y", fy)):
                if not math.isfinite(v):
                    raise PlantStepError(f"input {name} = {v} N is not finite at t = {t!r} s; "
                                         f"step refused, state kept")
        push = (fx, fy) if (fx != 0.0 or fy != 0.0) else None
        if not (math.isfinite(h) and h > 0):
            raise PlantStepError(f"communication step size h = {h!r} s at t = {t!r} s must be "
                                 f"finite and > 0")
        walk_new = None
        try:
            if self.walk is None:
                q, qd = step(self.chain, self.q, self.qd, tl, h, self.max_substep, self.tol, push)
            else:
                res = walk_step(self.walking, self.walk, tl, t, h, self.max_substep, self.tol, push)
                walk_new = res.state
                q, qd = walk_new.q, walk_new.qd
        except IntegrationError as exc:
            bad = self._nonfinite_names(getattr(exc, "q", None), getattr(exc, "qd", None))
            raise PlantStepError(
                f"state {bad} diverged or became non-finite integrating from t = {t!r} s over "
                f"h = {h!r} s (tau = {tau.tolist()} N.m; integrator: {exc}); "
                f"step refused, state kept at t = {t!r} s") from exc
        except (FallError, ImpactError) as exc:
            raise PlantStepError(f"{exc}; step refused, state kept at t = {t!r} s") from exc
        # the mean ground force over the step (heel-strike impulses excluded, the push taken out) and its check
        impulse = ((0.0, 0.0) if walk_new is None or not res.impacts
                   else sum((r.impulse for _, r in res.impacts), np.zeros(2)).tolist())
        ql, qdl = q.tolist(), qd.tolist()
        mom = _momentum(self._s, ql, qdl)
        grf = _mean_force(self._mom, mom, h, impulse, self._weight, fx, fy)   # = contact.mean_ground_force
        nl, tl = self._nl, self._tl
        f_n, f_t = grf[0] * nl[0] + grf[1] * nl[1], grf[0] * tl[0] + grf[1] * tl[1]
        stance = 0 if walk_new is None else walk_new.steps
        contact_event = None
        if self.contact_check != CONTACT_OFF and math.isfinite(grf[0]) and math.isfinite(grf[1]):
            kind = contact_violation(f_n, f_t, self.mu)
            if kind is not None:
                msg = violation_message(kind, t, t + h, grf, f_n, f_t, self.mu, walk_new is not None)
                if self.contact_check == CONTACT_ERROR:
                    raise PlantStepError(f"{msg} (contact_check = 2: error); step refused, state kept at "
                                         f"t = {t!r} s")
                if self.contact_warned != stance:
                    contact_event = ("contact", t, msg)
        old_walk = self.walk
        if walk_new is not None:
            self.walk = walk_new
        x, y, e, extra, plus = self._outputs(ql, qdl)
        if not math.isfinite(e):
            self.walk = old_walk
            raise PlantStepError(f"output energy = {e} J is not finite at t = {t + h!r} s; "
                                 f"step refused, state kept at t = {t!r} s")
        self.events = [] if walk_new is None else (
            [("impact", ti, r) for ti, r in res.impacts] + [("scuff", sc["t"], sc) for sc in res.scuffs])
        if contact_event is not None:
            self.events.append(contact_event)
            self.contact_warned = stance
        self._set_grf(grf, f_n, f_t)
        self._mom = mom
        self.q, self.qd, self.x, self.y, self.energy = q, qd, np.array(x), np.array(y), e
        self.flat = ql + qdl + list(x) + list(y) + [e] + extra + self._contact_outputs() + plus
        self.time = t + h

    def _nonfinite_names(self, q, qd) -> str:
        if q is None or qd is None:
            return f"(q[1..{self.n}], qd[1..{self.n}])"
        names = [f"q[{i}]" for i, v in enumerate(np.asarray(q), 1) if not math.isfinite(v)]
        names += [f"qd[{i}]" for i, v in enumerate(np.asarray(qd), 1) if not math.isfinite(v)]
        return ", ".join(names) or "(q, qd)"

    # ------------------------------------------------------------------ state save/restore
    def get_state(self) -> dict:
        """A JSON-able snapshot of everything that evolves or was set (exact floats)."""
        p = self.chain.parameters()
        out = {
            "time": self.time,
            "q": [float(v) for v in self.q],
            "qd": [float(v) for v in self.qd],
            "max_substep": self.max_substep,
            "tol": self.tol,
            "mu": self.mu,
            "contact_check": self.contact_check,
            "contact_warned": self.contact_warned,
            "grf": [float(v) for v in self.grf],
            "chain": _floats(p),
        }
        if self.walk is not None:
            w = self.walk
            bp = self.walking.parameters()
            out["walking"] = _floats(bp)
            out["terrain"] = self.walking.terrain.parameters()
            out["walk"] = {"stance": [float(v) for v in w.stance], "steps": int(w.steps),
                           "t_impact": float(w.t_impact), "impact_loss": float(w.impact_loss),
                           "scuffs": int(w.scuffs), "friction_ratio": float(w.friction_ratio),
                           "q_plus": [float(v) for v in w.q_plus], "qd_plus": [float(v) for v in w.qd_plus]}
        return out

    @classmethod
    def from_state(cls, state: dict) -> "PlantModel":
        """Rebuild a model from :meth:`get_state` (bitwise the same state and outputs)."""
        if "walking" in state:
            b = state["walking"]
            tr = state.get("terrain", {})
            biped = Biped(b["m"], b["l"], b["lc"], b["J"], b["g"], m_hip=b["m_hip"], slope=b["slope"],
                          mu=b["mu"], terrain=Terrain(tr.get("terrain_spread", 0.0), tr.get("terrain_seed", 0),
                                                      tr.get("terrain_heights", [])))
            model = cls(None, state["q"], state["qd"], state["max_substep"], state["time"], state["tol"],
                        walking=biped, contact_check=state.get("contact_check", CONTACT_WARN))
            w = state["walk"]
            model.walk = WalkState(np.array(state["q"], dtype=float), np.array(state["qd"], dtype=float),
                                   np.array(w["stance"], dtype=float), int(w["steps"]), float(w["t_impact"]),
                                   float(w["impact_loss"]), int(w["scuffs"]), float(w["friction_ratio"]),
                                   np.array(w.get("q_plus", state["q"]), dtype=float),
                                   np.array(w.get("qd_plus", state["qd"]), dtype=float))
        else:
            c = state["chain"]
            model = cls(LinkChain(c["m"], c["l"], c["lc"], c["J"], c["g"]), state["q"], state["qd"],
                        state["max_substep"], state["time"], state["tol"], mu=state.get("mu", 0.8),
                        contact_check=state.get("contact_check", CONTACT_WARN))
        if "grf" in state:
            model._set_grf(state["grf"])
            model.contact_warned = int(state["contact_warned"])
        model._commit(model.q, model.qd)
        return model


TauSpec = Union[Sequence[float], np.ndarray, Callable[[float, np.ndarray, np.ndarray], Sequence[float]]]


def simulate_plant(chain: LinkChain, q0, qd0, tau: TauSpec, h: float, steps: int,
                   max_substep: float = DEFAULT_MAX_SUBSTEP, tol: float = DEFAULT_TOL,
                   t0: float = 0.0) -> dict:
    """Sample-and-hold simulation of the plant in-process, exactly as the plant FMU steps.

    Parameters
    ----------
    chain : LinkChain
    q0, qd0 : array_like, shape (n,)
    tau : array_like of n-1 floats, or callable ``tau(t, q, qd)``
        Torques for joints 2..n, held over each step (a callable is evaluated at the start
        of every step, as a Gauss--Seidel master would).
    h : float
        Communication step [s].
    steps : int
        Number of steps.

    Returns
    -------
    dict
        ``t`` (steps+1,), ``q``, ``qd``, ``x``, ``y`` (steps+1, n), ``energy`` (steps+1,),
        ``tau`` (steps, n-1).
    """
    model = PlantModel(chain, q0, qd0, max_substep, t0, tol)
    n = chain.n
    out = {k: np.empty((steps + 1, n)) for k in ("q", "qd", "x", "y")}
    out["t"] = np.empty(steps + 1)
    out["energy"] = np.empty(steps + 1)
    out["tau"] = np.empty((steps, n - 1))

    def record(k):
        out["t"][k] = model.time
        out["q"][k], out["qd"][k], out["x"][k], out["y"][k] = model.q, model.qd, model.x, model.y
        out["energy"][k] = model.energy

    record(0)
    t = t0
    for k in range(steps):
        u = tau(t, model.q.copy(), model.qd.copy()) if callable(tau) else tau
        out["tau"][k] = u
        model.advance(t, h, u)
        t = t0 + (k + 1) * h
        model.time = t
        record(k + 1)
    return out


def default_plant(n: int) -> PlantModel:
    """The plant FMU's default model for n links (default parameters and start)."""
    q0, qd0 = default_start(n)
    return PlantModel(LinkChain(**default_parameters(n)), q0, qd0)
