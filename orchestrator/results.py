"""Simulation results: the result object, the CSV file, the summary metrics.

The CSV follows the FMI cross-check format that ``fmpy.util.read_csv`` reads:
a header of quoted names (``"time","q[1]",...``) and one line per recorded
communication point, every value printed as Python's ``repr`` of the float (the
shortest text that reads back to the same float64, so the round trip is exact).

:class:`CsvStream` writes that file while the run goes: whole lines appended at
every flush (:class:`orchestrator.supervise.Supervisor` flushes every 0.5 s of
wall time), so a run killed at any moment leaves a CSV of every row up to the
last flush; :func:`read_results` drops a last line that a kill cut short. Its
bytes equal those :func:`write_csv` writes for the same result.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["SimulationResult", "CsvStream", "write_csv", "read_results", "summarize", "format_summary",
           "STATUS_TEXT", "STOPPED", "TIMING_KEYS", "contact_metrics", "DEFAULT_MU", "foot_below_ground", "foot_text",
           "run_foot_warning", "FOOT_KEYS", "FOOT_TOL"]

#: status of a run stopped on request (a signal, the watchdog) at a communication point
STOPPED = 2
STATUS_TEXT = {0: "completed", 1: "stopped by a guard", STOPPED: "stopped", -1: "failed"}
#: the wall-clock figures of a run (timing.json), kept out of summary.json so that reruns give identical files
TIMING_KEYS = ("wall_time", "wall_time_stepping", "real_time_factor")

#: the plant FMU's default friction coefficient (its parameter ``mu``), used when the run's info has none
DEFAULT_MU = 0.8


@dataclass
class SimulationResult:
    """Outcome of a co-simulation, in the manner of ``scipy.integrate.solve_ivp``.

    Attributes
    ----------
    time : ndarray, shape (K,)
        Recorded communication points t_k = t0 + k*h (up to the last good one).
    values : dict of str to ndarray, shape (K,)
        Recorded variables by column name (the canonical name such as ``q[1]``,
        or ``component.name`` when two components share it).
    status : int
        0: reached the stop time; 1: a guard stopped the run; 2: stopped on
        request (a signal or the watchdog; ``info["stopped_by"]`` says which:
        ``"SIGINT"``, ``"SIGTERM"``, ``"SIGHUP"``, ``"timeout"``); -1: a failure
        (an FMU returned error or discard, or an output was not finite).
    message : str
        Human-readable reason, with the time.
    t_stop : float or None
        Time of the guard event or failure (None on success).
    columns : dict of str to str
        Column name -> ``component.variable`` (the FMU's own name).
    info : dict
        Step size, ordering, number of links, link lengths (from the plant's
        ``l[i]`` parameters), warnings; ``wall_time`` (the whole run: loading and
        initializing the FMUs, stepping, freeing them), ``wall_time_stepping`` (the
        stepping loop alone: the exchange at t0 to the last point) and
        ``real_time_factor`` (simulated time over ``wall_time``).
    """

    time: np.ndarray
    values: dict
    status: int = 0
    message: str = ""
    t_stop: float | None = None
    columns: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """True when the run reached the stop time."""
        return self.status == 0

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "time":
            return self.time
        return self.values[name]

    def __contains__(self, name: str) -> bool:
        return name == "time" or name in self.values

    @property
    def names(self) -> list:
        return list(self.values)

    def to_structured(self) -> np.ndarray:
        """A structured array (``time`` then every column), the layout of ``fmpy.simulate_fmu``."""
        dtype = [("time", np.float64)] + [(n, np.float64) for n in self.values]
        out = np.empty(len(self.time), dtype=dtype)
        out["time"] = self.time
        for n, v in self.values.items():
            out[n] = v
        return out

    def summary(self) -> dict:
        """The summary metrics (see :func:`summarize`)."""
        return summarize(self)


def _csv_header(names) -> str:
    return ",".join(f'"{n}"' for n in ["time", *names]) + "\n"


def _csv_lines(times, rows) -> str:
    """Whole lines: ``repr`` of every float (``nan``, ``inf``, ``-inf`` as such), one line a point."""
    return "".join(",".join(map(repr, (float(t), *row))) + "\n" for t, row in zip(times, rows))


def write_csv(result: SimulationResult, path) -> Path:
    """Write ``time`` and every recorded column to ``path`` (readable by ``fmpy.util.read_csv``)."""
    path = Path(path)
    names = list(result.values)
    times = np.asarray(result.time, dtype=float).tolist()
    cols = [np.asarray(result.values[n], dtype=float) for n in names]
    rows = np.column_stack(cols).tolist() if cols else [[] for _ in times]
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(_csv_header(names))
        f.write(_csv_lines(times, rows))
    return path


class CsvStream:
    """``results.csv`` written while a run goes: the header and whole lines, appended at each flush.

    :meth:`attach` gives it the run's recorded points (anything with ``columns``, ``times``,
    ``table`` and ``n``, the number of complete rows: the master's recorder); :meth:`flush`,
    safe from any thread, appends the rows recorded since the last flush in one ``write``. The
    file is created at the first flush that has a row (a run that records nothing leaves no
    file), replacing an earlier one. A kill loses only the rows after the last flush; a kill
    inside that ``write`` can leave a last line without its newline, which :func:`read_results`
    drops.

    Parameters
    ----------
    path : path
        The CSV file.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.rows = 0                 # rows on disk
        self._source = None
        self._fd = None
        self._closed = False
        self._lock = threading.Lock()

    def attach(self, source) -> None:
        """Write the points of ``source`` (``columns``, ``times``, ``table``, ``n``)."""
        with self._lock:
            self._source = source

    def flush(self) -> int:
        """Append the rows recorded since the last flush; return how many."""
        with self._lock:
            src = self._source
            if src is None or self._closed:
                return 0
            n = src.n
            if n <= self.rows:
                return 0
            text = _csv_lines(src.times[self.rows:n], src.table[self.rows:n].tolist())
            if self._fd is None:
                self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
                text = _csv_header(src.columns) + text
            data = memoryview(text.encode("utf-8"))
            while data:
                data = data[os.write(self._fd, data):]
            written, self.rows = n - self.rows, n
            return written

    def close(self) -> None:
        """Flush, then close the file (later flushes do nothing)."""
        self.flush()
        with self._lock:
            self._closed = True
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None


def read_results(csv_path) -> SimulationResult:
    """Read a results CSV (with ``fmpy.util.read_csv``) and its ``summary.json`` if next to it.

    A last line without its newline (the run was killed while that line was written) is
    dropped: every line :class:`CsvStream` writes ends with one.
    """
    from fmpy.util import read_csv

    csv_path = Path(csv_path)
    with open(csv_path, "rb") as f:
        raw = f.read()
    if raw and not raw.endswith(b"\n") and b"\n" in raw:
        with tempfile.TemporaryDirectory(prefix="ga-walker-csv-") as tmp:
            whole = Path(tmp) / csv_path.name
            whole.write_bytes(raw[:raw.rindex(b"\n") + 1])
            data = read_csv(str(whole))
    else:
        data = read_csv(str(csv_path))
    names = [n for n in data.dtype.names if n != "time"]
    res = SimulationResult(time=np.asarray(data["time"], dtype=float),
                           values={n: np.asarray(data[n], dtype=float) for n in names})
    meta = csv_path.with_name("summary.json")
    if meta.is_file():
        try:
            m = json.loads(meta.read_text(encoding="utf-8"))
            res.info = m.get("info", {})
            res.status = m.get("status", 0)
            res.message = m.get("message", "")
            res.columns = m.get("columns", {})
        except (ValueError, OSError):
            pass
    return res


def _links(result: SimulationResult) -> int:
    n = 0
    while f"q[{n + 1}]" in result.values:
        n += 1
    return n


#: how far below the ground (y = 0 through the pinned stance foot) the swing foot may go before it counts [m]
FOOT_TOL = 1e-6
#: the keys of :func:`foot_below_ground`
FOOT_KEYS = ("min_foot_height_run", "foot_below_ground_time", "foot_below_ground_from")


def foot_below_ground(result, tol: float = FOOT_TOL) -> dict:
    """The run's own swing foot (the plant's y[N], the chain pinned at its stance foot on the ground y = 0) over
    the whole run, t0 included (the start perturbation can put it under the ground at once).

    Returns
    -------
    dict
        ``min_foot_height_run`` [m] (lowest y[N] over the run), ``foot_below_ground_time`` [s] (the recorded time
        with y[N] < -``tol``: each such point counts for the interval to the next one, the last point for the one
        before it; 0.0 when never) and ``foot_below_ground_from`` [s] (the first such point; None when never);
        all None without y[N] or for a walking run (the walking plant counts its scuffs).
    """
    out = dict.fromkeys(FOOT_KEYS)
    t, v = np.asarray(result.time, dtype=float), result.values
    n = _links(result)
    if not n or f"y[{n}]" not in v or len(t) == 0:
        return out
    y = np.asarray(v[f"y[{n}]"], dtype=float)
    below = y < -tol
    dt = np.diff(t)
    dt = np.append(dt, dt[-1]) if dt.size else np.zeros(1)
    out["min_foot_height_run"] = float(np.nanmin(y)) if np.isfinite(y).any() else None
    out["foot_below_ground_time"] = float(np.sum(dt[below]))
    out["foot_below_ground_from"] = float(t[np.argmax(below)]) if below.any() else None
    return out


def foot_text(summary: dict) -> str | None:
    """``never``, or how low the run's swing foot went and for how long (:func:`foot_below_ground`); None when
    not measured."""
    low, dur, first = (summary.get(k) for k in FOOT_KEYS)
    if low is None:
        return None
    if first is None:
        return f"never (lowest {1000 * low:+.1f} mm)"
    return f"{1000 * dur:.3g} ms in all from t = {first:.4g} s, lowest {1000 * low:+.1f} mm"


def run_foot_warning(result) -> str | None:
    """The warning text when the run's own swing foot went below the ground (:func:`foot_below_ground`)."""
    fb = foot_below_ground(result)
    if fb["foot_below_ground_from"] is None:
        return None
    return (f"the run's swing foot y[{_links(result)}] goes below the ground: {foot_text(fb)}. The plant has no "
            "ground contact in a one-step run, so the run goes on (and exits 0 when it reaches the stop time), but a "
            "walker's foot would have struck the ground there")


def summarize(result: SimulationResult, foot_window=(0.05, 0.95)) -> dict:
    """Summary metrics of a run; a metric is None when its variables were not recorded.

    Returns
    -------
    dict
        ``final_e`` (e[1..4] at the last point), ``V0`` (V at t0), ``V_ratio`` (V at the
        end over V at t0; None when the run starts on the reference, V(0) <= 1e-12 max V),
        ``max_abs_q_err_final`` and ``max_abs_q_err_run`` (max over joints of
        \\|q - q_ref\\| at the end, and over the whole run), ``q_err_final`` (per joint),
        ``min_foot_height`` (lowest y[N] on (t0 + 0.05 T, t0 + 0.95 T), T the
        planned duration), the run's swing foot under the ground over the whole run, t0 included
        (:func:`foot_below_ground`: ``min_foot_height_run``, ``foot_below_ground_time``,
        ``foot_below_ground_from``), ``t_final``, ``wall_time`` (the whole run: load, initialize,
        step, free), ``wall_time_stepping`` (the stepping loop alone), ``real_time_factor``
        (simulated time / ``wall_time``), ``status``, ``message``; with the plant's ``grf_y`` and
        ``friction_ratio`` recorded, the stance foot's contact figures of :func:`contact_metrics`
        (``min_grf_y``, ``max_friction_ratio``, ``contact_violation_share``, ``contact_mu``);
        for a walking plant ``steps`` (heel strikes), ``scuffs``, ``distance`` [m], ``speed`` [m/s] (the mean over
        the run) and ``peak_torque`` [N m].
    """
    t = result.time
    v = result.values
    out: dict = {"status": result.status, "message": result.message,
                 "t_final": float(t[-1]) if len(t) else None}
    es = [f"e[{i}]" for i in range(1, 5)]
    out["final_e"] = [float(v[e][-1]) for e in es] if len(t) and all(e in v for e in es) else None
    # V(end)/V(0) is meaningful only when the run starts off the reference (V(0) not rounding noise)
    if len(t) and "V" in v:
        V = np.asarray(v["V"], dtype=float)
        out["V0"] = float(V[0])
        scale = float(np.nanmax(np.abs(V))) if np.isfinite(V).any() else 0.0
        out["V_ratio"] = float(V[-1] / V[0]) if V[0] > 1e-12 * scale and V[0] != 0 else None
    else:
        out["V0"] = out["V_ratio"] = None
    n = _links(result)
    if n and len(t) and all(f"q_ref[{i}]" in v for i in range(1, n + 1)):
        err = np.array([v[f"q[{i}]"] - v[f"q_ref[{i}]"] for i in range(1, n + 1)])
        out["q_err_final"] = [float(x) for x in err[:, -1]]
        out["max_abs_q_err_final"] = float(np.max(np.abs(err[:, -1])))
        out["max_abs_q_err_run"] = float(np.max(np.abs(err)))
    else:
        out["q_err_final"] = out["max_abs_q_err_final"] = out["max_abs_q_err_run"] = None
    foot = f"y[{n}]" if n else None
    t0 = result.info.get("start_time", float(t[0]) if len(t) else 0.0)
    t1 = result.info.get("stop_time", float(t[-1]) if len(t) else 0.0)
    span = t1 - t0
    if foot and foot in v and len(t):
        mask = (t > t0 + foot_window[0] * span) & (t < t0 + foot_window[1] * span)
        out["min_foot_height"] = float(np.min(v[foot][mask])) if mask.any() else None
    else:
        out["min_foot_height"] = None
    out.update(foot_below_ground(result))
    # walking: heel strikes, distance and speed; the world-frame y[N] is no clearance then
    walking = len(t) and "stance_x" in v and "stance_y" in v and (
        ("steps" in v and np.max(v["steps"]) > 0) or np.ptp(v["stance_x"]) > 0)
    if walking:
        sx, sy = np.asarray(v["stance_x"], dtype=float), np.asarray(v["stance_y"], dtype=float)
        out.update(dict.fromkeys(FOOT_KEYS))        # the plant counts its scuffs instead
        out["min_foot_height"] = None
        out["steps"] = int(np.max(v["steps"])) if "steps" in v else None
        out["scuffs"] = int(np.max(v["scuffs"])) if "scuffs" in v else None
        out["distance"] = float(np.hypot(sx[-1] - sx[0], sy[-1] - sy[0]))
        span_t = float(t[-1] - t[0])
        out["speed"] = out["distance"] / span_t if span_t > 0 else None
        # the largest |tau| [N m] (one key per figure: steps and speed have no second name)
        taus = [np.asarray(v[k], dtype=float) for k in v if k.split(".")[-1].startswith("tau[")]
        taus = [a[np.isfinite(a)] for a in taus]
        out["peak_torque"] = (float(max(np.max(np.abs(a)) for a in taus if a.size)) if any(a.size for a in taus)
                              else None)
        out.update(walking_steps(result))
        # laws 2 and 3 index the reference by the measured phase: e[1] = 0 throughout, and e[2] (the angular
        # momentum against the gait's) and V are not what they track (their path error e[3] and the constraints)
        out["phase_indexed"] = bool("e[1]" in v and np.all(np.asarray(v["e[1]"], dtype=float) == 0.0))
    out.update(contact_metrics(result))
    for key in TIMING_KEYS:
        out[key] = result.info.get(key)
    return out


def walking_steps(result) -> dict:
    """Per-step figures of a walking run (from the recorded outputs, no model).

    Returns
    -------
    dict
        ``per_step``: one entry per step that ended in a heel strike, with ``start`` [s], ``duration`` [s],
        ``length`` [m] (how far the stance foot moved), ``end_error`` [rad] (``max |q - q_ref|`` at the last
        point before the heel strike; None without ``q_ref``), ``min_clearance`` [m] (the swing foot's lowest
        height above the ground -- the line through the stance foot with the plant's slope -- from 20 % to
        80 % of the step), ``min_height`` [m] (its lowest height over the whole step but the communication
        steps that hold a heel strike), ``knee_behind`` [m] (how far a knee, any interior joint of a leg,
        went behind the line from its leg's hip to its foot, 0 when never) and ``peak_torque`` [N m];
        ``step_length`` (mean) [m]; ``steady_speed`` [m/s], ``steady_step_period`` [s] and
        ``steady_cost_of_transport`` from the 4th heel strike on (steps 5 to the last; None with fewer than 6
        steps); ``max_knee_behind`` [m]; ``cost_of_transport`` (the positive
        and negative joint work ``sum |tau_j qd_j| dt`` over ``M g distance``; None without the plant's
        masses); the step-to-step map's dominant eigenvalue estimated from the run (:func:`step_map_estimate`:
        ``max_abs_eigenvalue``, None with ``max_abs_eigenvalue_reason`` when the run cannot estimate it);
        ``post_impact_error``: ``max |z_k - z_last|`` of the post-impact states (rad, rad/s) against the last one
        (the plant's exact ``q_plus``, ``qd_plus`` when recorded).
    """
    v = result.values
    t = np.asarray(result.time, dtype=float)
    n = _links(result)
    out = {"per_step": [], "step_length": None, "cost_of_transport": None, "max_abs_eigenvalue": None,
           "max_abs_eigenvalue_reason": "not a walking run", "post_impact_error": None, "steady_speed": None,
           "steady_step_period": None, "steady_cost_of_transport": None, "max_knee_behind": None}
    if not n or "steps" not in v or len(t) < 3 or any(f"qd[{i}]" not in v for i in range(1, n + 1)):
        return out
    steps = np.asarray(v["steps"], dtype=float)
    sx = np.asarray(v["stance_x"], dtype=float)
    sy = np.asarray(v["stance_y"], dtype=float)
    params = result.info.get("parameters", {}) or {}
    q = _joint_array(v, "q", n)
    qd = _joint_array(v, "qd", n)
    taus = {k.split(".")[-1]: np.asarray(v[k], dtype=float) for k in v if k.split(".")[-1].startswith("tau[")}
    jumps = np.nonzero(np.diff(steps) > 0)[0] + 1          # first point of each new step
    out["per_step"] = _step_rows(v, t, n, q, sx, sy, float(params.get("slope", 0.0) or 0.0), taus, jumps)
    if out["per_step"]:
        out["step_length"] = float(np.mean([r["length"] for r in out["per_step"]]))
        kb = [r["knee_behind"] for r in out["per_step"] if r["knee_behind"] is not None]
        out["max_knee_behind"] = float(max(kb)) if kb else None
    if len(jumps) >= 6:
        a, b = jumps[3], jumps[-1]        # from the 4th heel strike (the start of step 5) to the last
        out["steady_speed"] = float((sx[b] - sx[a]) / (t[b] - t[a])) if t[b] > t[a] else None
        out["steady_step_period"] = float(np.mean(np.diff(t[jumps[3:]])))
    out.update(_transport_costs(t, qd, sx, sy, taus, jumps, params.get("total_mass")))
    exact = all(f"q_plus[{i}]" in v and f"qd_plus[{i}]" in v for i in range(1, n + 1))
    if exact:
        z = np.hstack([_joint_array(v, "q_plus", n), _joint_array(v, "qd_plus", n)])[jumps]   # exact
    else:
        z = np.hstack([q[jumps], qd[jumps]]) if len(jumps) else np.zeros((0, 2 * n))
    out["post_impact_source"] = ("the plant's q_plus, qd_plus (exact)" if exact
                                 else "the sampled state after each heel strike")
    if len(z) >= 2:
        out["post_impact_error"] = [float(x) for x in np.max(np.abs(z - z[-1]), axis=1)]
    out.update(step_map_estimate(z))
    return out


def _joint_array(v: Mapping, base: str, n: int) -> np.ndarray:
    """The recorded ``base[1..n]`` columns as an array of shape (points, n)."""
    return np.array([np.asarray(v[f"{base}[{i}]"], dtype=float) for i in range(1, n + 1)]).T


def _step_rows(v: Mapping, t, n: int, q, sx, sy, slope: float, taus: dict, jumps) -> list:
    """One row per step that ended in a heel strike (see :func:`walking_steps`)."""
    nrm = np.array([math.sin(slope), math.cos(slope)])
    if all(f"x[{i}]" in v and f"y[{i}]" in v for i in range(1, n + 1)):
        X = _joint_array(v, "x", n) - sx[:, None]
        Y = _joint_array(v, "y", n) - sy[:, None]
        height = X[:, -1] * nrm[0] + Y[:, -1] * nrm[1]          # swing foot above the ground line
        knee = _knee_offsets(X, Y, n)
    else:
        height = knee = None
    has_ref = all(f"q_ref[{i}]" in v for i in range(1, n + 1))
    qr = _joint_array(v, "q_ref", n) if has_ref else None
    rows = []
    for a, b in zip(np.concatenate([[0], jumps])[:-1], jumps):
        seg = slice(a, b)
        dur = float(t[b] - t[a])
        row = {"start": float(t[a]), "duration": dur, "length": float(np.hypot(sx[b] - sx[a], sy[b] - sy[a])),
               "end_error": float(np.max(np.abs(q[b - 1] - qr[b - 1]))) if has_ref else None,
               "min_clearance": None, "min_height": None, "knee_behind": None, "peak_torque": None}
        if height is not None:
            tt = t[seg]
            mid = (tt >= t[a] + 0.2 * dur) & (tt <= t[a] + 0.8 * dur)
            if mid.any():
                row["min_clearance"] = float(np.min(height[seg][mid]))
            inner = slice(a + 1, b)                 # not the points of the steps that hold a heel strike
            if b - a > 2:
                row["min_height"] = float(np.min(height[inner]))
            row["knee_behind"] = float(max(0.0, -np.min(knee[seg]))) if knee is not None and knee.size else 0.0
        pk = [np.nanmax(np.abs(x[seg])) for x in taus.values() if np.isfinite(x[seg]).any()]
        row["peak_torque"] = float(max(pk)) if pk else None
        rows.append(row)
    return rows


def _transport_costs(t, qd, sx, sy, taus: dict, jumps, mass) -> dict:
    """``cost_of_transport`` over the run and ``steady_cost_of_transport`` from the 4th heel strike on: the joint
    work ``sum |tau_j qd_j| dt`` (trapezoids) over ``M g distance``; absent without the mass or the torques."""
    out = {}
    dist = float(np.hypot(sx[-1] - sx[0], sy[-1] - sy[0]))
    if not (mass and dist > 0 and taus):
        return out
    power = np.zeros(len(t))
    for k, x in taus.items():
        j = int(k[4:-1])
        power += np.abs(np.nan_to_num(x) * qd[:, j - 1])
    seg_work = 0.5 * (power[1:] + power[:-1]) * np.diff(t)
    out["cost_of_transport"] = float(np.sum(seg_work)) / (mass * 9.81 * dist)
    if len(jumps) >= 6:
        a, b = jumps[3], jumps[-1]
        d5 = float(np.hypot(sx[b] - sx[a], sy[b] - sy[a]))
        if d5 > 0:
            out["steady_cost_of_transport"] = float(np.sum(seg_work[a:b])) / (mass * 9.81 * d5)
    return out


def _knee_offsets(X, Y, n):
    """``(K, n - 2)``: how far every interior joint of a leg is in front of the line from the leg's hip to its
    foot (in the walking direction) [m]; joint positions relative to the stance foot (X, Y: link ends)."""
    k = n // 2
    K = X.shape[0]
    P = np.concatenate([np.zeros((K, 1, 2)), np.stack([X, Y], axis=2)], axis=1)   # joints 1..n+1
    cols = []
    for foot, inner in ((0, range(1, k)), (n, range(k + 1, n))):
        d = P[:, k] - P[:, foot]
        dn = np.linalg.norm(d, axis=1)
        for i in inner:
            r = P[:, i] - P[:, foot]
            cols.append((r[:, 0] * d[:, 1] - r[:, 1] * d[:, 0]) / np.where(dn > 0, dn, 1.0))
    return np.array(cols).T if cols else np.zeros((K, 0))


def step_map_estimate(z, floor_factor: float = 5.0, depth: float = 5e-3) -> dict:
    """The dominant eigenvalue of the step-to-step map from a run's post-impact states ``z`` (K, 2n).

    The differences ``d_k = z_{k+1} - z_k`` of successive post-impact states remove the unknown fixed point; near
    it they shrink geometrically, ``|d_{k+1}| = |lambda| |d_k|``.  The scatter floor is the median ``|d_k|``
    (max norm) over the last third of the run: a sampled loop scatters with the heel strike's phase on the
    communication grid, and a walk that has settled shows only that.  ``|lambda|`` is the exponential of the
    least-squares slope of ``log |d_k|`` over the first changes, as long as they shrink, stay above
    ``floor_factor`` times the floor and above ``depth`` times the first change (below about 1e-3 of a
    transient the heel strike's phase on the grid scatters the states as much as the map contracts them); at
    least three are needed.  Its sign is the majority sign of ``d_{k+1} . d_k`` there.  Otherwise the estimate is
    None and the reason says why (never a ratio of noise).

    Returns ``{"max_abs_eigenvalue", "max_abs_eigenvalue_reason", "eigenvalue_pairs", "scatter_floor"}``.
    """
    z = np.asarray(z, dtype=float)
    out = {"max_abs_eigenvalue": None, "max_abs_eigenvalue_reason": None, "eigenvalue_pairs": 0,
           "scatter_floor": None}
    if z.ndim != 2 or len(z) < 6 or not np.isfinite(z).all():
        out["max_abs_eigenvalue_reason"] = (f"too few post-impact states ({len(z)}; needs at least 6) to estimate "
                                            f"the step-to-step map")
        return out
    d = np.diff(z, axis=0)
    mag = np.max(np.abs(d), axis=1)
    tail = mag[-max(3, len(mag) // 3):]
    floor = float(np.median(tail))
    out["scatter_floor"] = floor
    win = []
    for k in range(len(mag)):
        if mag[k] < floor_factor * max(floor, 1e-15) or mag[k] < depth * mag[0] or (win and mag[k] >= mag[win[-1]]):
            break
        win.append(k)
    out["eigenvalue_pairs"] = max(0, len(win) - 1)
    if len(win) < 3:
        out["max_abs_eigenvalue_reason"] = (
            f"the post-impact changes fall from {mag[0]:.2g} to the scatter ({floor_factor:g} x the floor "
            f"{floor:.2g}, or {depth:g} x the first change) within {len(win)} steps: too few to estimate the "
            f"contraction (start the walk further from its gait)")
        return out
    slope = float(np.polyfit(np.arange(len(win), dtype=float), np.log(mag[win]), 1)[0])
    sgn = sum(1 if float(d[k + 1] @ d[k]) >= 0 else -1 for k in win[:-1])
    out["max_abs_eigenvalue"] = math.exp(slope)
    out["eigenvalue_sign"] = 1 if sgn >= 0 else -1
    out["max_abs_eigenvalue_reason"] = (f"geometric fit of the first {len(win)} post-impact changes, from "
                                        f"{mag[win[0]]:.2g} to {mag[win[-1]]:.2g} (scatter floor {floor:.2g})")
    return out


def _column(result, name):
    v = result.values
    if name in v:
        return np.asarray(v[name], dtype=float)
    hits = [k for k in v if k.endswith("." + name)]     # component.name when two components share it
    return np.asarray(v[hits[0]], dtype=float) if len(hits) == 1 else None


def contact_metrics(result, mu=None) -> dict:
    """The stance foot's contact figures from the plant outputs ``grf_y`` and ``friction_ratio``.

    Each recorded point after the first holds the **mean** ground force over the communication
    step that ends there (the plant FMU's definition); the first point (the start, before any
    step) is not a step and is left out.  A step violates the contact when the ground would have to
    pull (``friction_ratio < 0``: lift-off) or friction cannot hold (``friction_ratio > mu``: slip);
    ``friction_ratio`` is the plant's ``|F_t| / F_n`` along / normal to its ground, so the test holds
    on a slope too.

    Parameters
    ----------
    mu : float, optional
        Friction coefficient; default ``result.info["parameters"]["mu"]`` if the master recorded it,
        else :data:`DEFAULT_MU` (the plant FMU's default).

    Returns
    -------
    dict
        ``min_grf_y`` [N], ``max_friction_ratio`` (over the steps where the ground pushes; None if it
        never does), ``contact_violation_share`` (share of the recorded time, by the length of the
        intervals between recorded points), ``contact_mu`` (the mu used); all None when not recorded.
    """
    out = {"min_grf_y": None, "max_friction_ratio": None, "contact_violation_share": None, "contact_mu": None}
    t = np.asarray(result.time, dtype=float)
    fy, ratio = _column(result, "grf_y"), _column(result, "friction_ratio")
    if fy is None or ratio is None or len(t) < 2:
        return out
    if mu is None:
        mu = (result.info or {}).get("parameters", {}).get("mu", DEFAULT_MU)
    mu = float(mu)
    fy, ratio, dt = fy[1:], ratio[1:], np.diff(t)
    ok = np.isfinite(fy) & np.isfinite(ratio)
    if not ok.any():
        return out
    out["contact_mu"] = mu
    out["min_grf_y"] = float(np.min(fy[ok]))
    pushing = ok & (ratio >= 0)
    out["max_friction_ratio"] = float(np.max(ratio[pushing])) if pushing.any() else None
    bad = ok & ((ratio < 0) | (ratio > mu))
    total = float(np.sum(dt[ok]))
    out["contact_violation_share"] = float(np.sum(dt[bad]) / total) if total > 0 else None
    return out


def _num(x, fmt="{:.3e}") -> str:
    return "n/a" if x is None else fmt.format(x)


def format_summary(summary: dict) -> str:
    """A plain-text table of the summary metrics."""
    import textwrap
    msg = " ".join(str(summary["message"]).split())
    lines = textwrap.wrap(f"{STATUS_TEXT.get(summary['status'], summary['status'])}: {msg}", 80) or [""]
    if len(lines) > 6:
        lines = lines[:6] + ["..."]
    rows = [("status", lines[0])] + [("", ln) for ln in lines[1:]]
    rows.append(("final time [s]", _num(summary["t_final"], "{:.6g}")))
    fe = summary.get("final_e")
    phase = bool(summary.get("phase_indexed"))
    notes = (" (0 by construction)", " (not tracked)", " (the path error)", " (its rate)") if phase else ("",) * 4
    for i in range(4):
        rows.append((f"final e[{i + 1}]{notes[i]}", _num(fe[i] if fe else None, "{:+.3e}")))
    vnote = " (not tracked)" if phase else ""
    rows.append((f"V(0){vnote}", _num(summary.get("V0"))))
    ratio = summary.get("V_ratio")
    rows.append((f"V(end) / V(0){vnote}", _num(ratio) if ratio is not None or summary.get("V0") is None
                 else "n/a (the run starts on the reference)"))
    qe = summary.get("q_err_final")
    if qe:
        rows.append(("q - q_ref at end [rad]", " ".join(f"{x:+.2e}" for x in qe)))
    rows.append(("max |q - q_ref| at end [rad]", _num(summary.get("max_abs_q_err_final"))))
    rows.append(("max |q - q_ref| over run [rad]", _num(summary.get("max_abs_q_err_run"))))
    if "steps" in summary:
        rows.append(("heel strikes (steps walked)", str(summary.get("steps"))))
        rows.append(("scuffs (swing foot below the ground)", str(summary.get("scuffs"))))
        rows.append(("distance walked (stance feet) [m]", _num(summary.get("distance"), "{:.4g}")))
        rows.append(("mean speed [m/s]", _num(summary.get("speed"), "{:.4g}")))
        if summary.get("step_length") is not None:
            rows.append(("mean step length [m]", _num(summary.get("step_length"), "{:.4g}")))
        if summary.get("cost_of_transport") is not None:
            rows.append(("cost of transport (joint work / M g d)", _num(summary.get("cost_of_transport"), "{:.3g}")))
        if summary.get("peak_torque") is not None:
            rows.append(("peak torque [N m]", _num(summary.get("peak_torque"), "{:.4g}")))
        if summary.get("steady_speed") is not None:
            cot5 = summary.get("steady_cost_of_transport")
            rows.append(("from step 5 on: speed, step time, CoT", f"{summary['steady_speed']:.4g} m/s, "
                                                                  f"{summary['steady_step_period']:.4g} s"
                                                                  + ("" if cot5 is None else f", {cot5:.3g}")))
        if "max_abs_eigenvalue" in summary:
            lam = summary.get("max_abs_eigenvalue")
            rows.append(("step map |lambda| (from the run)", "n/a: " + str(summary.get("max_abs_eigenvalue_reason"))
                         if lam is None else f"{lam:.3g} (from {summary.get('eigenvalue_pairs') + 1} post-impact "
                                             f"changes above the scatter floor {summary.get('scatter_floor'):.2g})"))
        if summary.get("max_knee_behind") is not None:
            kb = summary["max_knee_behind"]
            rows.append(("knees behind their hip-foot line", "never" if kb == 0 else f"up to {1000 * kb:.1f} mm"))
        for k, r in enumerate(summary.get("per_step") or [], 1):
            ee = "" if r.get("end_error") is None else f", |q - q_ref| at the strike {r['end_error']:.2e} rad"
            cl = ("" if r.get("min_clearance") is None
                  else f", clearance (20-80 %) >= {1000 * r['min_clearance']:.1f} mm")
            lo = "" if r.get("min_height") is None else f", lowest {1000 * r['min_height']:+.1f} mm"
            rows.append((f"  step {k}", f"{r['duration']:.3f} s, {r['length']:.3f} m{ee}{cl}{lo}"))
    else:
        rows.append(("lowest swing foot (0.05T..0.95T) [m]", _num(summary.get("min_foot_height"), "{:+.4f}")))
        below = foot_text(summary)
        if below is not None:
            rows.append(("swing foot below the ground (whole run)", below))
    if summary.get("min_grf_y") is not None:
        rows.append(("min grf_y (stance foot, step means) [N]", _num(summary.get("min_grf_y"), "{:+.4g}")))
        rows.append(("max friction ratio |F_t|/F_n", _num(summary.get("max_friction_ratio"), "{:.4g}")))
        share = summary.get("contact_violation_share")
        rows.append((f"time in lift-off or slip (mu = {summary.get('contact_mu'):g})",
                     "n/a" if share is None else f"{100 * share:.3g} %"))
    wall = summary.get("wall_time")
    rows.append(("wall time, whole run [s]", _num(wall, "{:.2f}")
                 + (" (load and initialize the FMUs, step, free)" if wall is not None else "")))
    if summary.get("wall_time_stepping") is not None:
        rows.append(("wall time, stepping loop [s]", _num(summary.get("wall_time_stepping"), "{:.2f}")
                     + " (the exchange at t0 to the last point)"))
    rows.append(("real-time factor (sim / whole run)", _num(summary.get("real_time_factor"), "{:.3g}")))
    width = max(len(r[0]) for r in rows)
    line = "-" * (width + 3 + max(len(r[1]) for r in rows))
    return "\n".join([line] + [f"{k:<{width}} | {val}" for k, val in rows] + [line])
