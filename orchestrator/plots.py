"""Pictures of a run, drawn from FMU outputs and parameters only.

* :func:`plot_errors` -- the paper's Fig. 3: the tracking errors e1..e4 against time, one panel each with
  its unit, a symmetric-log scale in a panel whose values span decades, a marker where a run stopped early.
* :func:`plot_ground_force` -- beside Fig. 3: the ground reaction force at the stance foot (the plant's
  ``grf_x``, ``grf_y``, ``friction_ratio``: means over each communication step) against time, in the
  force plane with the friction cone, and the friction ratio against ``mu``.
* :func:`plot_stick_figures` -- the paper's Fig. 4: the robot's postures equally spaced along the
  motion (the paper: every 0.08 s), the end posture included, actual (from the plant's outputs
  x[i], y[i]) solid, reference (from the controller's q_ref[i] and the plant's link lengths l[i])
  dashed, the limits fitted to the figures.
* :func:`animate_step` -- an animated GIF of the step, axes in metres, its playback speed stated on
  every frame (real time for runs of 2.5 s or more, a round slow motion for a single step).
* :func:`plot_limit_cycle` -- walking runs: the stance leg's angle q[1] against its rate qd[1]
  (a periodic gait is a closed curve, the heel strikes its jumps).

Walking runs (the plant records ``stance_x``, ``stance_y``: the stance foot in the world frame, and
``x[i], y[i]`` in the world frame) are drawn from the stance foot, along the ground line through the
stance feet; the GIF follows the walker.

The reference figure needs link-end positions for q_ref: they come from plain
planar forward kinematics in :func:`chain_points` (link i points along
(-sin theta_i, cos theta_i), theta_i = q_1 + ... + q_i), with the link lengths
read from the plant FMU (or, failing that, measured from its x, y outputs at
t0). The project's mechanics are never imported.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["chain_points", "plot_errors", "errors_figure", "stick_figure", "stopped_at", "symlog_threshold",
           "arc_length_indices", "playback", "speed_text", "plot_ground_force", "plot_stick_figures", "animate_step",
           "plot_limit_cycle", "make_plots", "link_lengths", "is_walking", "is_phase_indexed", "phase_errors_figure",
           "PLOT_FILES", "WALKING_PLOT_FILES", "remove_stale_pictures", "picture_plan", "PicturesInterrupted"]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _n_links(result) -> int:
    n = 0
    while f"q[{n + 1}]" in result.values:
        n += 1
    if n == 0:
        while f"x[{n + 1}]" in result.values:
            n += 1
    return n


def chain_points(q, lengths) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions of the chain pinned at the origin: arrays (N+1,) of x and y (origin first).

    Parameters
    ----------
    q : array_like, shape (N,)
        Relative joint angles (q_1 absolute from the upward vertical).
    lengths : array_like, shape (N,)
        Link lengths l_i.
    """
    q = np.asarray(q, dtype=float)
    lengths = np.asarray(lengths, dtype=float)
    if q.shape != lengths.shape:
        raise ValueError(f"chain_points: q has shape {q.shape} but lengths has shape {lengths.shape}")
    theta = np.cumsum(q)
    x = np.concatenate([[0.0], np.cumsum(-lengths * np.sin(theta))])
    y = np.concatenate([[0.0], np.cumsum(lengths * np.cos(theta))])
    return x, y


def is_walking(result) -> bool:
    """True when the run recorded a walking plant (the stance foot moved, or heel strikes happened)."""
    v = result.values
    if not ("stance_x" in v and "stance_y" in v) or len(result.time) == 0:
        return False
    steps = v.get("steps") if hasattr(v, "get") else (v["steps"] if "steps" in v else None)
    moved = np.ptp(v["stance_x"]) > 0 or np.ptp(v["stance_y"]) > 0
    return bool(moved or (steps is not None and np.max(steps) > 0))


def _base(result, k: int):
    v = result.values
    if "stance_x" in v and "stance_y" in v:
        return float(v["stance_x"][k]), float(v["stance_y"][k])
    return 0.0, 0.0


def _ground(result):
    """``(x0, y0, slope)`` of the ground line: through the stance feet of a walking run, else y = 0."""
    v = result.values
    if not is_walking(result):
        return 0.0, 0.0, 0.0
    sx, sy = np.asarray(v["stance_x"], dtype=float), np.asarray(v["stance_y"], dtype=float)
    if abs(sx[-1] - sx[0]) > 1e-9:
        return float(sx[0]), float(sy[0]), float(-np.arctan2(sy[-1] - sy[0], sx[-1] - sx[0]))
    return float(sx[0]), float(sy[0]), 0.0


def _draw_ground(ax, result, xl):
    x0, y0, slope = _ground(result)
    xs = np.array(xl)
    ax.plot(xs, y0 - (xs - x0) * np.tan(slope), color="k", lw=0.8)


def link_lengths(result) -> np.ndarray | None:
    """The plant's l[i] (from the run's info), else measured from x[i], y[i] at the first point."""
    n = _n_links(result)
    ll = result.info.get("parameters", {}).get("link_lengths") if result.info else None
    if ll is not None and len(ll) == n:
        return np.asarray(ll, dtype=float)
    if n and all(f"x[{i}]" in result.values and f"y[{i}]" in result.values for i in range(1, n + 1)):
        bx, by = _base(result, 0)
        xs = np.array([bx] + [result.values[f"x[{i}]"][0] for i in range(1, n + 1)])
        ys = np.array([by] + [result.values[f"y[{i}]"][0] for i in range(1, n + 1)])
        return np.hypot(np.diff(xs), np.diff(ys))
    return None


def _actual_points(result, k: int, lengths):
    n = _n_links(result)
    v = result.values
    bx, by = _base(result, k)
    if all(f"x[{i}]" in v and f"y[{i}]" in v for i in range(1, n + 1)):
        xs = np.array([bx] + [v[f"x[{i}]"][k] for i in range(1, n + 1)])
        ys = np.array([by] + [v[f"y[{i}]"][k] for i in range(1, n + 1)])
        return xs, ys
    if lengths is not None and all(f"q[{i}]" in v for i in range(1, n + 1)):
        xs, ys = chain_points([v[f"q[{i}]"][k] for i in range(1, n + 1)], lengths)
        return xs + bx, ys + by
    return None


def _reference_points(result, k: int, lengths):
    n = _n_links(result)
    v = result.values
    if lengths is None or not all(f"q_ref[{i}]" in v for i in range(1, n + 1)):
        return None
    bx, by = _base(result, k)
    xs, ys = chain_points([v[f"q_ref[{i}]"][k] for i in range(1, n + 1)], lengths)
    return xs + bx, ys + by


#: the units the controller FMU declares for e[1..4] (``controller_fmu/build.py``) and what each error is
E_UNITS = ("rad", "kg m²/s", "N m", "N m/s")
E_WHAT = ("e1 = ξ1 − ξ1ʳ: pivot angle + F(q_ga), eq. (53)", "e2 = ξ2 − ξ2ʳ: angular momentum about the pivot",
          "e3 = ξ3 − ξ3ʳ: ξ3 = −M g x_com", "e4 = ξ4 − ξ4ʳ: ξ4 = ξ3'")
#: a panel switches to a symmetric-log scale when max |e| exceeds this many times the 90th percentile of |e|
DECADES_RATIO = 1e3


def stopped_at(result) -> float | None:
    """The time a run stopped early (a guard or a failure), None when it reached its stop time."""
    if getattr(result, "status", 0) == 0 or len(result.time) == 0:
        return None
    t_stop = getattr(result, "t_stop", None)
    return float(t_stop) if t_stop is not None else float(result.time[-1])


def symlog_threshold(y) -> float | None:
    """The linear range of a symmetric-log axis for ``y`` when its values span decades (max |y| above
    :data:`DECADES_RATIO` times the 90th percentile of |y|, as when a run diverges at its end), else
    None. The range is that percentile rounded up to 1, 2 or 5 times a power of ten, so that the run
    before the divergence stays on the linear part of the axis."""
    a = np.abs(np.asarray(y, dtype=float))
    a = a[np.isfinite(a)]
    if a.size == 0 or a.max() == 0.0:
        return None
    p90 = float(np.percentile(a, 90))
    if p90 > 0.0 and a.max() <= DECADES_RATIO * p90:
        return None
    base = p90 if p90 > 0.0 else float(a[a > 0].min())
    k = np.floor(np.log10(base))
    return float(next(m for m in (1.0, 2.0, 5.0, 10.0) if m * 10.0 ** k >= base * (1 - 1e-12)) * 10.0 ** k)


def _symlog_ticks(ax, lt: float, y) -> None:
    """At most about four decades labelled on each side of a symmetric-log axis, and 0, +-lt."""
    top = float(np.nanmax(np.abs(y)))
    lo, hi = np.log10(lt), np.ceil(np.log10(max(top, lt)))
    step = max(1, int(np.ceil((hi - lo) / 4)))
    decades = [10.0 ** d for d in np.arange(np.ceil(lo) + step, hi + 1, step)]
    # +-lt sit one decade's height from 0 on the axis: over many decades their labels would touch 0's
    pos = ([lt] if hi - lo <= 4 else []) + decades
    ticks = sorted({0.0, *pos, *(-p for p in pos)})
    ax.set_yticks(ticks)
    ax.set_yticklabels(["0" if v == 0 else f"{v:.0e}".replace("e+0", "e").replace("e-0", "e-") if abs(v) >= 1e4
                        or abs(v) < 1e-2 else f"{v:g}" for v in ticks])
    ax.minorticks_off()


def plot_errors(result, path) -> Path | None:
    """Fig. 3 (:func:`errors_figure`) written to ``path`` (None if e[1..4] were not recorded)."""
    return _save(errors_figure(result), path)


def _save(fig, path, **kw) -> Path | None:
    """Write ``fig`` to ``path`` and close it: with ``savefig(**kw)`` when options are given, else as
    :func:`_write_png`."""
    if fig is None:
        return None
    plt = _plt()
    try:
        if kw:
            fig.savefig(path, **kw)
        else:
            _write_png(fig, path)
    finally:
        plt.close(fig)
    return Path(path)


def _write_png(fig, path) -> None:
    """``fig`` drawn once by Agg and its pixels written as a PNG at the figure's dpi (the image ``savefig`` writes,
    which draws the figure twice here)."""
    from PIL import Image
    fig.canvas.draw()
    Image.fromarray(np.asarray(fig.canvas.buffer_rgba())).save(path, format="PNG", dpi=(fig.dpi, fig.dpi))


def errors_figure(result):
    """Fig. 3: the tracking errors e1..e4 in the linearized coordinates against time, one panel each with
    its unit (the paper draws 1000 e1, 100 e2, 10 e3, e4 on one axis; here each error keeps its own scale),
    a symmetric-log scale in a panel whose values span decades, and a red line where a run stopped early
    (None if e[1..4] were not recorded)."""
    if not all(f"e[{i}]" in result.values for i in range(1, 5)):
        return None
    if is_phase_indexed(result):
        return phase_errors_figure(result)
    plt = _plt()
    t = np.asarray(result.time, dtype=float)
    t_stop = stopped_at(result)
    planned = (result.info or {}).get("stop_time")
    fig, axs = plt.subplots(4, 1, figsize=(7.5, 8.2), dpi=100, sharex=True)
    for i, ax in enumerate(axs, 1):
        e = np.asarray(result.values[f"e[{i}]"], dtype=float)
        ax.plot(t, e, color=f"C{i - 1}", lw=1.4)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"e{i} [{E_UNITS[i - 1]}]")
        lt = symlog_threshold(e)
        note = E_WHAT[i - 1]
        if lt is not None:
            ax.set_yscale("symlog", linthresh=lt)
            _symlog_ticks(ax, lt, e)
            note += f"   (symmetric log scale: linear within ±{lt:g} {E_UNITS[i - 1]})"
        ax.set_title(note, fontsize=8.5, loc="left", pad=3)
        ax.grid(True, alpha=0.3)
        if t_stop is not None:
            ax.axvline(t_stop, color="r", ls="--", lw=1.2)
            ax.plot([t[-1]], [e[-1]], "rx", ms=8, mew=2)
    title = "Tracking errors in the linearized coordinates, e = ξ − ξʳ (the paper's Fig. 3)"
    if t_stop is not None:
        why = "a guard" if result.status == 1 else "a failure"
        title += f"\nthe run stopped at t = {t_stop:.4g} s ({why}): red dashed line, × the last recorded value"
    _time_axis(axs[-1], t, t_stop, planned)
    axs[-1].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10.5, color="k" if t_stop is None else "darkred")
    fig.tight_layout(h_pad=0.6)
    return fig


def _time_axis(ax, t, t_stop, planned) -> None:
    """The time axis over the data; out to the planned stop time only when the run stopped early (the gap shows
    it), not when it ended on purpose before its cap (a walk's last heel strike)."""
    if not len(t):
        return
    end = float(t[-1])
    if t_stop is not None and planned is not None and planned > end:
        end = float(planned)
    if end > float(t[0]):
        ax.set_xlim(float(t[0]), end)


def is_phase_indexed(result) -> bool:
    """A walk under a phase-indexed law (the controller's laws 2 and 3): ``e[1]`` is 0 throughout (the reference
    is indexed by the measured phase) and ``e[2]`` is the angular momentum against the gait's, which these laws do
    not track; what they track is the path error ``e[3]`` (with its rate ``e[4]``) and the virtual constraints."""
    v = result.values
    if not is_walking(result) or "e[1]" not in v or len(result.time) < 2:
        return False
    return bool(np.all(np.asarray(v["e[1]"], dtype=float) == 0.0))


def phase_errors_figure(result):
    """Fig. 3 of a walk under a phase-indexed law (:func:`is_phase_indexed`): what the law tracks against time, one
    panel each with its unit -- the path error ``e[3]`` [N m] and its rate ``e[4]`` [N m/s], and the constraint
    errors ``q[j] - q_ref[j]`` of the actuated joints [mrad] -- with the heel strikes marked; ``e[2]`` is left out
    (results.csv has it)."""
    plt = _plt()
    v = result.values
    n = _n_links(result)
    t = np.asarray(result.time, dtype=float)
    t_stop = stopped_at(result)
    joints = [j for j in range(2, n + 1) if f"q[{j}]" in v and f"q_ref[{j}]" in v]
    panels = 3 if joints else 2
    fig, axs = plt.subplots(panels, 1, figsize=(8.0, 2.3 * panels + 1.0), dpi=100, sharex=True)
    steps = np.asarray(v["steps"]) if "steps" in v else np.zeros(len(t))
    strikes = t[np.nonzero(np.diff(steps) > 0)[0] + 1]
    for ax, key, unit, what in ((axs[0], "e[3]", "N m", "path error e3 = ξ3 − P(ξ1): the gravity torque against "
                                 "the gait's at this phase"),
                                (axs[1], "e[4]", "N m/s", "its rate e4")):
        e = np.asarray(v[key], dtype=float)
        ax.plot(t, e, lw=1.1, color="C2" if key == "e[3]" else "C3")
        ax.set_ylabel(f"{key.replace('[', '').replace(']', '')} [{unit}]")
        ax.set_title(what, fontsize=8.5, loc="left", pad=3)
    if joints:
        ax = axs[2]
        for j in joints:
            ax.plot(t, 1e3 * (np.asarray(v[f"q[{j}]"], dtype=float) - np.asarray(v[f"q_ref[{j}]"], dtype=float)),
                    lw=1.0, label=f"joint {j}")
        ax.set_ylabel("q − q_ref [mrad]")
        ax.set_title("constraint errors of the actuated joints, q[j] − q_ref[j] (q_ref at the measured phase)",
                     fontsize=8.5, loc="left", pad=3)
        ax.legend(fontsize=7, ncol=min(len(joints), 6), loc="upper right", framealpha=0.9)
    for ax in axs:
        ax.axhline(0.0, color="k", lw=0.6)
        for ts in strikes:
            ax.axvline(ts, color="0.6", lw=0.5, ls=":")
        ax.grid(True, alpha=0.3)
        if t_stop is not None:
            ax.axvline(t_stop, color="r", ls="--", lw=1.2)
    _time_axis(axs[-1], t, t_stop, (result.info or {}).get("stop_time"))
    axs[-1].set_xlabel("time [s]   (dotted: heel strikes)")
    title = (f"What the phase-indexed law tracks over {len(strikes)} heel strikes (the paper's Fig. 3 for a walk)\n"
             "e1 = 0 by construction; e2, the angular momentum against the gait's, is not tracked (results.csv)")
    if t_stop is not None:
        why = "a guard" if result.status == 1 else "a failure"
        title += f"\nthe run stopped at t = {t_stop:.4g} s ({why}): red dashed line"
    fig.suptitle(title, fontsize=10, color="k" if t_stop is None else "darkred")
    fig.tight_layout(h_pad=0.6)
    return fig


def plot_ground_force(result, path, mu=None) -> Path | None:
    """The stance foot's ground reaction force and the friction cone (None if grf_x, grf_y,
    friction_ratio were not recorded).

    Left: ``grf_x``, ``grf_y`` against time (each value the mean over the step that ends there,
    drawn as steps; the start point, before any step, is left out), steps in lift-off or slip shaded.
    Middle: the force plane ``(grf_x, grf_y)`` with the cone ``|grf_x| <= mu grf_y`` of level ground.
    Right: ``friction_ratio`` (``|F_t| / F_n`` along / normal to the plant's ground) against ``mu``.
    """
    from .results import contact_metrics, _column

    fx, fy, ratio = (_column(result, k) for k in ("grf_x", "grf_y", "friction_ratio"))
    if fx is None or fy is None or ratio is None or len(result.time) < 2:
        return None
    m = contact_metrics(result, mu)
    mu = m["contact_mu"] if m["contact_mu"] is not None else 0.8
    t = np.asarray(result.time, dtype=float)
    t, fx, fy, ratio = t[1:], fx[1:], fy[1:], ratio[1:]
    plt = _plt()
    fig, axs = plt.subplots(1, 3, figsize=(14, 4.2), dpi=100)
    ax = axs[0]
    ax.step(t, fx, where="pre", label="grf_x (horizontal)")
    ax.step(t, fy, where="pre", label="grf_y (vertical)")
    ax.step(t, mu * fy, where="pre", color="k", ls=":", lw=0.8, label=f"+-mu grf_y (mu = {mu:g})")
    ax.step(t, -mu * fy, where="pre", color="k", ls=":", lw=0.8)
    bad = (ratio < 0) | (ratio > mu)
    if bad.any():
        t_prev = np.concatenate([[float(result.time[0])], t[:-1]])
        for a, b in zip(t_prev[bad], t[bad]):
            ax.axvspan(a, b, color="red", alpha=0.15, lw=0)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("force of the ground on the stance foot [N]")
    ax.set_title("Ground reaction force\n(each value the mean over one communication step)", fontsize=10)
    ax.grid(True, alpha=0.3)
    top_f = float(np.nanmax(np.abs(np.concatenate([fx, fy])))) if len(fx) else 1.0
    ax.set_ylim(top=1.45 * top_f)           # room above the curves for the legend
    ax.legend(fontsize=7, loc="upper right", ncol=3, framealpha=0.9)
    ax = axs[1]
    sc = ax.scatter(fx, fy, c=t, s=4, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="time [s]")
    top = max(float(np.nanmax(fy)), 1.0) * 1.1
    lo = min(float(np.nanmin(fy)), 0.0)
    ys = np.array([0.0, top])
    ax.fill_betweenx(ys, -mu * ys, mu * ys, color="green", alpha=0.12, label=f"friction cone, mu = {mu:g}")
    ax.plot(-mu * ys, ys, "g-", lw=0.8)
    ax.plot(mu * ys, ys, "g-", lw=0.8)
    ax.axhline(0.0, color="k", lw=0.6)
    span = max(float(np.nanmax(np.abs(fx))), mu * top) * 1.1
    ax.set_xlim(-span, span)
    ax.set_ylim(lo - 0.05 * (top - lo), top)
    ax.set_xlabel("grf_x [N]")
    ax.set_ylabel("grf_y [N]")
    ax.set_title("In the force plane (level ground)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    ax = axs[2]
    ax.step(t, ratio, where="pre", color="C2", label="friction ratio |F_t| / F_n")
    ax.axhline(mu, color="r", ls="--", lw=1, label=f"mu = {mu:g} (slip above)")
    ax.axhline(0.0, color="k", lw=0.6)
    share = m["contact_violation_share"]
    ax.set_xlabel("time [s]")
    ax.set_ylabel("friction ratio [-] (< 0: lift-off)")
    ax.set_title("Friction needed" + (f": {100 * share:.3g} % of the time violated" if share is not None else ""))
    finite = ratio[np.isfinite(ratio) & (np.abs(ratio) < 1e6)]
    if finite.size:
        ax.set_ylim(min(-0.1, float(finite.min()) * 1.1), max(1.2 * mu, float(finite.max()) * 1.1))
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    _write_png(fig, path)
    plt.close(fig)
    return Path(path)


def _frame_indices(t: np.ndarray, every: float) -> list[int]:
    """Indices nearest to t0, t0 + every, ... and the last point (the end posture)."""
    if len(t) == 0:
        return []
    marks = np.arange(t[0], t[-1] + 1e-12, every)
    idx = {int(np.argmin(np.abs(t - m))) for m in marks}
    idx.add(len(t) - 1)
    return sorted(idx)


def _joint_paths(result, lengths) -> np.ndarray | None:
    """``(K, N + 1, 2)``: the actual robot's joints (base first) at every recorded point."""
    n, v, K = _n_links(result), result.values, len(result.time)
    if n == 0 or K == 0:
        return None
    if all(f"x[{i}]" in v and f"y[{i}]" in v for i in range(1, n + 1)):
        bx = np.asarray(v["stance_x"], dtype=float) if "stance_x" in v else np.zeros(K)
        by = np.asarray(v["stance_y"], dtype=float) if "stance_y" in v else np.zeros(K)
        xs = np.column_stack([bx] + [np.asarray(v[f"x[{i}]"], dtype=float) for i in range(1, n + 1)])
        ys = np.column_stack([by] + [np.asarray(v[f"y[{i}]"], dtype=float) for i in range(1, n + 1)])
        return np.stack([xs, ys], axis=-1)
    pts = [_actual_points(result, k, lengths) for k in range(K)]
    if pts[0] is None:
        return None
    return np.array([np.column_stack(p) for p in pts])


def arc_length_indices(result, lengths, count: int = 8) -> list[int]:
    """``count`` recorded points equally spaced along the motion, the first and the last included.

    The motion's length is the path length of the joint that moves least at each instant (the pivot,
    which does not move, left out): between consecutive postures every joint moves about the same
    distance, so postures stay apart where the stance leg turns slowly (mid-step of the default step:
    two postures in 0.16-0.32 s instead of three at equal times). When some joint stays put all the
    time, the sum over the joints is used instead. No step counts more than 5 times the median step,
    so that the flailing of a diverging run's last milliseconds does not take every posture."""
    K = len(result.time)
    if K == 0:
        return []
    P = _joint_paths(result, lengths)
    if P is None or K < 2:
        return sorted({0, K - 1})
    d = np.linalg.norm(np.diff(P, axis=0), axis=-1)[:, 1:]
    def path(m):
        m = np.where(np.isfinite(m), m, 0.0)
        return np.concatenate([[0.0], np.cumsum(np.minimum(m, 5.0 * np.median(m)))])

    s, total = path(d.min(axis=1)), path(d.sum(axis=1))
    if not np.isfinite(total[-1]) or total[-1] <= 0.0:
        return sorted({int(round(x)) for x in np.linspace(0, K - 1, count)})
    if s[-1] <= 1e-3 * total[-1]:
        s = total
    idx = np.searchsorted(s, np.linspace(0.0, s[-1], count), side="left").clip(0, K - 1)
    idx[0], idx[-1] = 0, K - 1
    return sorted({int(i) for i in idx})


def _limits(result, lengths):
    n = _n_links(result)
    reach = float(np.sum(lengths)) if lengths is not None else 2.0
    xs, ys = [0.0], [0.0]
    if "stance_x" in result.values:
        xs += [float(np.min(result.values["stance_x"])), float(np.max(result.values["stance_x"]))]
        ys += [float(np.min(result.values["stance_y"])), float(np.max(result.values["stance_y"]))]
    for i in range(1, n + 1):
        if f"x[{i}]" in result.values:
            xs += [float(np.min(result.values[f"x[{i}]"])), float(np.max(result.values[f"x[{i}]"]))]
            ys += [float(np.min(result.values[f"y[{i}]"])), float(np.max(result.values[f"y[{i}]"]))]
    pad = 0.1 * reach
    return (min(xs) - pad, max(xs) + pad), (min(min(ys), 0.0) - pad, max(ys) + pad)


def _tight_limits(drawn, reach: float, pad_share: float = 0.04):
    """Limits around the drawn point sets (and the ground line y = 0), padded by a share of the reach."""
    xs = np.concatenate([d[0] for d in drawn])
    ys = np.concatenate([d[1] for d in drawn] + [[0.0]])
    pad = pad_share * reach
    return (float(xs.min()) - pad, float(xs.max()) + pad), (float(ys.min()) - pad, float(ys.max()) + pad)


def plot_stick_figures(result, path, count: int = 8, every: float | None = None) -> Path | None:
    """Fig. 4 (:func:`stick_figure`) written to ``path`` with tight margins (None without x[i], y[i])."""
    return _save(stick_figure(result, count, every), path, bbox_inches="tight", pad_inches=0.08)


def stick_figure(result, count: int = 8, every: float | None = None):
    """Fig. 4: the robot's postures, actual solid, reference dashed, the end posture included.

    A single step: ``count`` postures equally spaced along the motion (:func:`arc_length_indices`), or
    every ``every`` seconds when given; the limits fit the drawn figures. A walking run: every
    ``max(0.08, T_run / 60)`` s along the ground line (at most about 60 figures)."""
    lengths = link_lengths(result)
    if _n_links(result) == 0 or _actual_points(result, 0, lengths) is None:
        return None
    walking = is_walking(result)
    if walking and every is None and "steps" in result.values:
        return walk_stick_figure(result, count)
    plt = _plt()
    t = result.time
    reach = float(np.sum(lengths)) if lengths is not None else 2.0
    if walking:
        every = max(every or 0.08, float(t[-1] - t[0]) / 60.0)
        idx = _frame_indices(t, every)
    elif every is not None:
        idx = _frame_indices(t, every)
    else:
        idx = arc_length_indices(result, lengths, count)
    frames = [(k, _actual_points(result, k, lengths), _reference_points(result, k, lengths)) for k in idx]
    has_ref = frames[0][2] is not None
    if walking:
        xl, yl = _limits(result, lengths)
    else:
        xl, yl = _tight_limits([a for _, a, _ in frames] + [r for _, _, r in frames if r is not None], reach)
    wide = (xl[1] - xl[0]) / max(1e-9, yl[1] - yl[0])
    size = (min(16, max(7, 2.2 * wide)), 5) if walking else (7.0, float(np.clip(7.0 / wide, 3.0, 9.0)) + 0.9)
    fig, ax = plt.subplots(figsize=size, dpi=100)
    cmap = plt.get_cmap("viridis")
    for j, (k, (xa, ya), ref) in enumerate(frames):
        color = cmap(j / max(1, len(frames) - 1))
        label = f"t = {t[k]:.3f} s" if (not walking or j in (0, len(frames) - 1)) else None
        if label and j == len(frames) - 1 and stopped_at(result) is not None:
            label += " (the run stopped)"
        ax.plot(xa, ya, "-o", color=color, lw=2 if not walking else 1.2, ms=3 if not walking else 2, label=label)
        if ref is not None:
            ax.plot(ref[0], ref[1], "--", color=color, lw=1)
    _draw_ground(ax, result, xl)
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    key = " (solid: actual" + (", dashed: reference)" if has_ref else ")")
    if walking:
        steps = int(np.max(result.values["steps"])) if "steps" in result.values else None
        ax.set_title(f"The walker every {every:.2g} s" + (f", {steps} steps" if steps is not None else "") + key)
        ax.legend(fontsize=7, loc="upper right")
    else:
        how = f"every {every:g} s and at the end" if every is not None else "equally spaced along the motion"
        ax.set_title(f"{len(frames)} postures {how}{key}", fontsize=10)
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.085), ncol=4, frameon=False)
    ax.grid(True, alpha=0.25)
    return fig


def _strikes(result) -> np.ndarray:
    """Indices of the first recorded point after each heel strike (the plant's ``steps`` output steps up)."""
    steps = np.asarray(result.values["steps"])
    return np.nonzero(np.diff(steps) > 0)[0] + 1


def walk_stick_figure(result, count: int = 8):
    """Fig. 4 of a walk: above, the whole walk small (the posture at every heel strike in grey, the hip's path, the
    stance feet numbered); below, one step large -- the last whole step, ``count`` postures equally spaced in time
    from its heel strike to the next one, actual solid, reference dashed, coloured by the time since the heel
    strike (the colour bar)."""
    plt = _plt()
    from matplotlib import cm, colors
    lengths = link_lengths(result)
    n = _n_links(result)
    t = np.asarray(result.time, dtype=float)
    v = result.values
    strikes = _strikes(result)
    reach = float(np.sum(lengths)) if lengths is not None else 2.0
    hip = n // 2
    if len(strikes) >= 2:
        a, b = int(strikes[-2]), int(strikes[-1]) - 1
        which = f"step {int(v['steps'][a]) + 1}, from its heel strike at t = {t[a]:.3f} s to the next"
    elif len(strikes) == 1:
        a, b = int(strikes[0]), len(t) - 1
        which = f"the step after the heel strike at t = {t[a]:.3f} s"
    else:
        a, b = 0, len(t) - 1
        which = "the whole run"
    idx = sorted({int(round(x)) for x in np.linspace(a, b, count)})
    fig = plt.figure(figsize=(10, 8.2), dpi=100)
    gs = fig.add_gridspec(2, 1, height_ratios=[1.0, 2.4], hspace=0.3)
    top, ax = fig.add_subplot(gs[0]), fig.add_subplot(gs[1])
    # the whole walk: faint postures at the heel strikes, the hip's path, the stance feet
    for k in [0, *strikes.tolist(), len(t) - 1]:
        xa, ya = _actual_points(result, k, lengths)
        top.plot(xa, ya, "-", color="0.65", lw=0.9)
    pts = np.array([_actual_points(result, k, lengths) for k in range(0, len(t), max(1, len(t) // 600))])
    top.plot(pts[:, 0, hip], pts[:, 1, hip], color="C0", lw=1.0, label="the hip's path")
    sx = np.asarray(v["stance_x"], dtype=float)[[0, *strikes.tolist()]]
    sy = np.asarray(v["stance_y"], dtype=float)[[0, *strikes.tolist()]]
    top.plot(sx, sy, "k^", ms=4, label="stance feet")
    span = [_actual_points(result, k, lengths)[0] for k in idx]
    top.axvspan(float(min(x.min() for x in span)), float(max(x.max() for x in span)), color="C1", alpha=0.15, lw=0,
                label="the step drawn below")
    xl, yl = _limits(result, lengths)
    _draw_ground(top, result, xl)
    top.set_xlim(*xl)
    top.set_ylim(yl[0], yl[1])
    top.set_aspect("equal")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.set_title(f"The walk: {len(strikes)} heel strikes in {t[-1] - t[0]:.2f} s (grey: the posture at each heel "
                  "strike)", fontsize=10)
    top.legend(fontsize=7, loc="upper left", ncol=3, framealpha=0.9)
    top.grid(True, alpha=0.25)
    # one step large, coloured by the time since its heel strike
    dur = max(float(t[b] - t[a]), 1e-9)
    norm = colors.Normalize(0.0, dur)
    cmap = plt.get_cmap("viridis")
    drawn = []
    for k in idx:
        c = cmap(norm(t[k] - t[a]))
        act = _actual_points(result, k, lengths)
        ax.plot(act[0], act[1], "-o", color=c, lw=2.2, ms=3.5)
        drawn.append(act)
        ref = _reference_points(result, k, lengths)
        if ref is not None:
            ax.plot(ref[0], ref[1], "--", color=c, lw=1.0)
            drawn.append(ref)
    (x0, x1), (y0, y1) = _tight_limits(drawn, reach, 0.06)
    _draw_ground(ax, result, (x0, x1))
    ax.set_xlim(x0, x1)
    ax.set_ylim(min(y0, -0.04 * reach), y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    has_ref = _reference_points(result, a, lengths) is not None
    ax.set_title(f"{len(idx)} postures of {which} ({dur:.3f} s)" + ("; solid: actual, dashed: reference"
                                                                   if has_ref else ""), fontsize=10)
    ax.grid(True, alpha=0.25)
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, pad=0.02, shrink=0.95,
                 label="time since the heel strike [s]")
    return fig


#: the most frames a walk's GIF takes (:data:`WALK_GIF_FPS` frames/s in real time up to 30 s of walking)
WALK_GIF_FRAMES = 300
#: the frame rate of a walk's GIF (real time)
WALK_GIF_FPS = 10


def _walker_height(result, lengths) -> float:
    """The walker's height above its stance foot: the highest joint over the run (the reach without x[i], y[i])."""
    n, v = _n_links(result), result.values
    if "stance_y" in v and all(f"y[{i}]" in v for i in range(1, n + 1)):
        sy = np.asarray(v["stance_y"], dtype=float)
        top = max(float(np.nanmax(np.asarray(v[f"y[{i}]"], dtype=float) - sy)) for i in range(1, n + 1))
        if np.isfinite(top) and top > 0:
            return top
    return float(np.sum(lengths)) if lengths is not None else 2.0


#: playback speeds the GIF picks from (slowest last) and frame rates whose delays are whole centiseconds
PLAYBACK_SPEEDS = (1.0, 0.5, 0.2, 0.1, 0.05, 0.02, 0.01)
GIF_FPS = (25, 20, 10, 5, 4, 2, 1)


def playback(duration: float, speed: float | None = None, min_seconds: float = 2.5, max_frames: int = 150,
             max_fps: int = GIF_FPS[0]):
    """``(speed, fps)`` of the GIF of a run lasting ``duration`` s: ``speed`` (1 = real time) as given or
    the fastest of :data:`PLAYBACK_SPEEDS` that plays at least ``min_seconds`` (a 0.5 s step: 1/5 of real
    time), and the highest of :data:`GIF_FPS` up to ``max_fps`` within ``max_frames``."""
    if speed is None:
        speed = next((v for v in PLAYBACK_SPEEDS if duration / v >= min_seconds), PLAYBACK_SPEEDS[-1])
    if not (speed > 0 and math.isfinite(speed)):
        raise ValueError(f"playback speed must be a finite number > 0, got {speed}")
    play = duration / speed
    fps = next((f for f in GIF_FPS if f <= max_fps and play * f + 1 <= max_frames), GIF_FPS[-1])
    return float(speed), int(fps)


def speed_text(speed: float) -> str:
    """``real time``, ``1/5 of real time`` or ``2x real time``."""
    if speed == 1.0:
        return "real time"
    if speed < 1.0:
        return f"1/{1.0 / speed:.3g} of real time"
    return f"{speed:g}x real time"


def animate_step(result, path, speed: float | None = None, max_frames: int = 150, progress=None) -> Path | None:
    """An animated GIF of the run, actual solid, reference dashed, axes in metres.

    Frames are equally spaced in simulated time and played at ``speed`` (1 = real time; None: real
    time when the run lasts 2.5 s or more, else the slow motion of :func:`playback`, 1/5 for a 0.5 s
    step), stated on every frame; the last frame is the end posture. A walk plays in real time at
    :data:`WALK_GIF_FPS` frames/s (fewer for walks longer than :data:`WALK_GIF_FRAMES` frames), the
    window following its hip. The figure is drawn once; each frame redraws only what moves (blitting:
    the chain and the time, and for a walk its axes and ground) and all frames share one
    colour table.

    Parameters
    ----------
    result : SimulationResult
    path : path
        The GIF written.
    speed : float, optional
        Playback speed (1 = real time).
    max_frames : int
        The most frames of a single step's GIF (a walk's: at least :data:`WALK_GIF_FRAMES`).
    progress : callable(k, n), optional
        Called after frame ``k`` of ``n`` (1-based) is drawn.

    Returns
    -------
    Path or None
        ``path``; None without x[i], y[i] (or q[i] with l[i]) recorded.
    """
    lengths = link_lengths(result)
    if _n_links(result) == 0 or _actual_points(result, 0, lengths) is None:
        return None
    t = np.asarray(result.time, dtype=float)
    walking = is_walking(result)
    duration = float(t[-1] - t[0])
    if walking:
        max_frames = max(max_frames, WALK_GIF_FRAMES)
    speed, fps = playback(duration, speed, max_frames=max_frames,
                          max_fps=WALK_GIF_FPS if walking else GIF_FPS[0])
    marks = t[0] + np.arange(int(np.floor(duration * fps / speed + 1e-9)) + 1) * (speed / fps)
    idx = [int(np.argmin(np.abs(t - m))) for m in marks]
    if idx[-1] != len(t) - 1:
        idx.append(len(t) - 1)
    title = f"playback: {speed_text(speed)}, {fps} frames/s"
    if speed != 1.0:
        title += f" ({duration:.3g} s of motion in {duration / speed:.3g} s)"
    fig, update, moving = _gif_scene(result, lengths, walking, title)
    try:
        frames = _blit_frames(fig, update, moving, idx, progress)
    finally:
        _plt().close(fig)
    _write_gif(frames, path, fps)
    return Path(path)


def _gif_scene(result, lengths, walking: bool, title: str):
    """The GIF's figure, ``update(k)`` that puts the moving artists at point ``k``, and the moving artists in the
    order they are drawn (a walk's axes first: its window follows the hip)."""
    plt = _plt()
    t = np.asarray(result.time, dtype=float)
    xl, yl = _limits(result, lengths)
    x0g, y0g, slope = _ground(result)
    if walking:                      # follow the walker: a tight window around its hip, its height H high
        height = _walker_height(result, lengths)
        half = 0.8 * height
        xl, yl = (-half, half), (-0.12 * height, 1.12 * height)
        hip = _n_links(result) // 2
    aspect = (yl[1] - yl[0]) / max(1e-9, xl[1] - xl[0])
    if walking:
        fig, ax = plt.subplots(figsize=(6.4, 6.4 * aspect + 0.9), dpi=100)
    else:
        fig, ax = plt.subplots(figsize=(5.0, float(np.clip(4.6 * aspect, 2.5, 6.0)) + 0.8), dpi=80)
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    ax.set_aspect("equal")
    (ground,) = ax.plot([], [], color="k", lw=0.8)
    if not walking:
        ground.set_data(list(xl), [0.0, 0.0])
    (act,) = ax.plot([], [], "-o", lw=2, color="C0", label="actual")
    (ref,) = ax.plot([], [], "--", lw=1, color="C1", label="reference")
    label = ax.text(0.02, 0.95, "", transform=ax.transAxes, fontsize=9)
    # the legend below the axes, where the chain (clipped to the axes) never covers it: drawn once
    ax.legend(loc="upper right", bbox_to_anchor=(1.0, -0.09), fontsize=8, ncol=2, frameon=False)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.tight_layout()
    moving = ([ax.xaxis] + ([ax.yaxis] if slope != 0.0 else []) + [ground] if walking else []) + [ref, act, label]

    def update(k):
        xa, ya = _actual_points(result, k, lengths)
        act.set_data(xa, ya)
        r = _reference_points(result, k, lengths)
        if r is not None:
            ref.set_data(r[0], r[1])
        if walking:
            cx = float(xa[hip])
            lo, hi = cx - half, cx + half
            ax.set_xlim(lo, hi)
            gy = y0g - (cx - x0g) * np.tan(slope)          # the ground under the hip
            ax.set_ylim(gy + yl[0], gy + yl[1])
            ground.set_data([lo, hi], [y0g - (lo - x0g) * np.tan(slope), y0g - (hi - x0g) * np.tan(slope)])
            steps = f", step {int(result.values['steps'][k])}" if "steps" in result.values else ""
            label.set_text(f"t = {t[k]:.2f} s{steps}")
        else:
            label.set_text(f"t = {t[k]:.3f} s")

    return fig, update, moving


def _blit_frames(fig, update, moving, idx, progress=None) -> list:
    """The frames at the points ``idx`` as palette images: the figure drawn once without the ``moving`` artists,
    then for each frame that background restored and only the moving artists drawn over it."""
    from PIL import Image
    for a in moving:
        a.set_animated(True)
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    frames, palette = [], None
    for j, k in enumerate(idx, 1):
        canvas.restore_region(background)
        update(k)
        for a in moving:
            fig.draw_artist(a)
        rgb = Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3].copy(), "RGB")
        if palette is None:            # one colour table for all frames: the first frame holds every colour
            palette = rgb.quantize(colors=255, method=Image.Quantize.MEDIANCUT)
        frames.append(rgb.quantize(palette=palette, dither=Image.Dither.NONE))
        if progress is not None:
            progress(j, len(idx))
    return frames


def _write_gif(frames, path, fps: int) -> None:
    """Write the palette images ``frames`` as a GIF looping forever, each shown 1/fps s."""
    frames[0].save(str(path), format="GIF", save_all=True, append_images=frames[1:], duration=int(1000 / fps),
                   loop=0)


def plot_limit_cycle(result, path) -> Path | None:
    """Walking runs: the stance leg's angle q[1] against its rate qd[1] (None if not walking)."""
    v = result.values
    if not is_walking(result) or not ("q[1]" in v and "qd[1]" in v):
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4.5), dpi=100)
    q, qd = np.asarray(v["q[1]"]), np.asarray(v["qd[1]"])
    steps = np.asarray(v["steps"]) if "steps" in v else np.zeros(len(q))
    jumps = np.nonzero(np.diff(steps))[0] + 1
    segs = np.split(np.arange(len(q)), jumps)
    cmap, norm = _step_colours(plt, len(segs))
    for j, sidx in enumerate(segs):
        ax.plot(q[sidx], qd[sidx], color=cmap(norm(j + 1)), lw=1.2)
    ax.plot(q[jumps], qd[jumps], "k.", ms=4, label="just after a heel strike")
    ax.set_xlabel("stance leg angle q[1] [rad]")
    ax.set_ylabel("stance leg rate qd[1] [rad/s]")
    ax.set_title(f"Limit cycle: {len(jumps)} heel strikes")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    _step_colourbar(fig, ax, cmap, norm, len(segs))
    fig.tight_layout()
    _write_png(fig, path)
    plt.close(fig)
    return Path(path)


def _step_colours(plt, count: int):
    """The colour map and norm of step numbers 1..count (one colour each, the colour bar's ticks on them)."""
    from matplotlib import colors
    cmap = plt.get_cmap("viridis", max(1, count))
    return cmap, colors.BoundaryNorm(np.arange(0.5, count + 1.5), cmap.N)


def _step_colourbar(fig, ax, cmap, norm, count: int) -> None:
    from matplotlib import cm
    from matplotlib.ticker import MaxNLocator
    bar = fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, pad=0.02, label="step number")
    bar.locator = MaxNLocator(integer=True, nbins=min(count, 10))
    bar.update_ticks()


def plot_step_errors(result, path) -> Path | None:
    """Walking runs: the tracking error of every step against the time since its heel strike, overlaid
    (the paper's Fig. 3 per step): ``max_i |q[i] - q_ref[i]|`` [rad] and the path error ``|e[3]|``
    [N m] (None if not walking or the columns are missing)."""
    v = result.values
    n = _n_links(result)
    if not is_walking(result) or not n or "steps" not in v or any(f"q_ref[{i}]" not in v for i in range(1, n + 1)):
        return None
    plt = _plt()
    t = np.asarray(result.time, dtype=float)
    err = np.max(np.abs(np.array([np.asarray(v[f"q[{i}]"]) - np.asarray(v[f"q_ref[{i}]"])
                                  for i in range(1, n + 1)])), axis=0)
    steps = np.asarray(v["steps"])
    jumps = np.nonzero(np.diff(steps))[0] + 1
    segs = np.split(np.arange(len(t)), jumps)
    cmap, norm = _step_colours(plt, len(segs))
    panels = 2 if "e[3]" in v else 1
    fig, axes = plt.subplots(panels, 1, figsize=(7.6, 2.6 * panels + 0.6), dpi=100, sharex=True, squeeze=False)
    for j, sidx in enumerate(segs):
        if len(sidx) < 2:
            continue
        tl = t[sidx] - t[sidx[0]]
        c = cmap(norm(j + 1))
        axes[0, 0].semilogy(tl, np.maximum(err[sidx], 1e-9), color=c, lw=1.0)
        if panels == 2:
            axes[1, 0].semilogy(tl, np.maximum(np.abs(np.asarray(v["e[3]"])[sidx]), 1e-9), color=c, lw=1.0)
    axes[0, 0].set_ylabel("max |q - q_ref| [rad]")
    if panels == 2:
        axes[1, 0].set_ylabel("|e[3]| [N m]")
    axes[-1, 0].set_xlabel("time since the heel strike [s]")
    axes[0, 0].set_title(f"Tracking error per step ({len(jumps)} heel strikes)")
    for ax in axes[:, 0]:
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    _step_colourbar(fig, list(axes[:, 0]), cmap, norm, len(segs))
    _write_png(fig, path)
    plt.close(fig)
    return Path(path)


def plot_post_impact_error(result, path) -> Path | None:
    """Walking runs: the post-impact state after every heel strike against the last one,
    ``max |z_k - z_last|`` of ``z = (q, qd)`` (rad, rad/s), on a log scale: how the walk settles onto its
    gait (None with fewer than three heel strikes)."""
    v = result.values
    n = _n_links(result)
    if not is_walking(result) or not n or "steps" not in v or any(f"qd[{i}]" not in v for i in range(1, n + 1)):
        return None
    steps = np.asarray(v["steps"])
    jumps = np.nonzero(np.diff(steps) > 0)[0] + 1
    if len(jumps) < 3:
        return None
    z = np.array([[np.asarray(v[f"{k}[{i}]"])[j] for k in ("q", "qd") for i in range(1, n + 1)] for j in jumps])
    err = np.max(np.abs(z[:-1] - z[-1]), axis=1)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=100)
    ax.semilogy(np.arange(1, len(err) + 1), np.maximum(err, 1e-12), "o-", ms=4)
    from matplotlib.ticker import MaxNLocator
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("heel strike k")
    ax.set_ylabel("max |z_k - z_last|  [rad, rad/s]")
    ax.set_title(f"Post-impact state against the last of {len(jumps)} heel strikes")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    _write_png(fig, path)
    plt.close(fig)
    return Path(path)


#: every picture :func:`make_plots` can write (the walking ones only for a walking run); ``run``, ``walk`` and
#: ``plot`` remove the ones of a previous run that this one did not draw
PLOT_FILES = ("fig3_errors.png", "fig3_errors_per_step.png", "fig3_ground_force.png", "fig4_stick_figures.png",
              "fig_limit_cycle.png", "fig_post_impact_error.png", "step.gif")
#: the pictures drawn for a walking run only
WALKING_PLOT_FILES = ("fig3_errors_per_step.png", "fig_limit_cycle.png", "fig_post_impact_error.png")


def remove_stale_pictures(out_dir, keep=()) -> None:
    """Delete the pictures of :data:`PLOT_FILES` in ``out_dir`` but ``keep`` (no other file is touched)."""
    for name in PLOT_FILES:
        path = Path(out_dir) / name
        if name not in keep and path.is_file():
            path.unlink()


class PicturesInterrupted(KeyboardInterrupt):
    """A signal stopped :func:`make_plots`: the pictures in ``kept`` are written whole, those in ``missing``
    are not written (no half-written file is left).

    Parameters
    ----------
    kept, missing : list of str
        File names of :data:`PLOT_FILES`.
    signame : str
        ``"SIGINT"``, ``"SIGTERM"`` or ``"SIGHUP"``.
    """

    def __init__(self, kept, missing, signame: str = "SIGINT"):
        self.kept, self.missing, self.signame = list(kept), list(missing), signame
        super().__init__(f"{signame} received while the pictures were drawn")

    @property
    def exit_code(self) -> int:
        """128 + the signal's number (SIGINT: 130)."""
        import signal
        return 128 + int(getattr(signal, self.signame))

    def text(self) -> str:
        """What was kept and what not, in words."""
        kept = ", ".join(self.kept) if self.kept else "none"
        missing = ", ".join(self.missing) if self.missing else "none"
        return f"{self.signame} received while the pictures were drawn: kept (complete) {kept}; not written {missing}"


def picture_plan(result, gif: bool = True) -> list:
    """The pictures :func:`make_plots` draws for ``result``, in order: ``(file name, draw, why)`` with
    ``draw(result, path)`` writing the picture (None when the data do not allow it) and ``why`` the reason
    given for a picture not drawn (None: left out silently)."""
    no_chain = "no x[i], y[i] (or q[i] with l[i]) recorded"
    plan = [("fig3_errors.png", plot_errors, "e[1]..e[4] not recorded"),
            ("fig3_ground_force.png", plot_ground_force, None),
            ("fig4_stick_figures.png", plot_stick_figures, no_chain)]
    if is_walking(result):
        plan += [("fig_limit_cycle.png", plot_limit_cycle, None), ("fig3_errors_per_step.png", plot_step_errors, None),
                 ("fig_post_impact_error.png", plot_post_impact_error, None)]
    if gif:
        plan.append(("step.gif", animate_step, no_chain))
    return plan


def _draw_whole(draw, result, path: Path, frames=None, done=None) -> Path | None:
    """``draw(result, tmp)`` into a temporary name beside ``path`` (same suffix), then renamed to ``path``
    (``os.replace``) and ``done(path)`` called, signals held back from the rename until ``done`` returns: ``path``
    is the whole picture or untouched, and told to ``done`` exactly when it was written, also when a signal stops
    the drawing."""
    import os
    import secrets
    import signal
    tmp = path.with_name(f".{path.stem}.part-{os.getpid()}-{secrets.token_hex(4)}{path.suffix}")
    try:
        made = draw(result, tmp, progress=frames) if frames is not None else draw(result, tmp)
        if made is None:
            return None
        held = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
        mask = getattr(signal, "pthread_sigmask", None)
        old = mask(signal.SIG_BLOCK, held) if mask else None
        try:
            os.replace(tmp, path)
            if done is not None:
                done(path)
        finally:
            if mask:
                mask(signal.SIG_SETMASK, old)
        return path
    finally:
        if tmp.exists():
            tmp.unlink()


def make_plots(result, out_dir, gif: bool = True, progress=None, only=None) -> dict:
    """Write the pictures of :data:`PLOT_FILES` that the recorded data allow: fig3_errors.png,
    fig3_ground_force.png, fig4_stick_figures.png, step.gif, and for a walking run fig_limit_cycle.png,
    fig3_errors_per_step.png, fig_post_impact_error.png (:func:`picture_plan`).

    Each picture is written to a temporary name and renamed into place once whole, one after the
    other: a signal during the drawing leaves the pictures before it complete and no partial file.

    Parameters
    ----------
    result : SimulationResult
    out_dir : path
        An existing folder.
    gif : bool
        Draw step.gif.
    progress : callable(name, k, n, frame, frames), optional
        Called as picture ``k`` of ``n`` (1-based), ``name``, is begun (``frame`` 0), after each frame of the
        GIF (``frame`` of ``frames``) and when a PNG is done (its one frame of one).
    only : collection of str, optional
        Draw only these of the pictures (the others of the plan are left to another process).

    Returns
    -------
    dict
        File name -> Path for what was written, and ``skipped`` -> reasons.

    Raises
    ------
    PicturesInterrupted
        A signal (KeyboardInterrupt or :class:`orchestrator.supervise.RunInterrupted`) during the drawing;
        it names the pictures kept and those not written.
    """
    out_dir = Path(out_dir)
    if len(result.time) < 2:
        return {"skipped": ["fewer than two recorded points: nothing to plot"]}
    plan = [job for job in picture_plan(result, gif) if only is None or job[0] in only]
    written, skipped = {}, []
    k = 0
    try:
        for k, (name, draw, why) in enumerate(plan, 1):
            frames = None
            if progress is not None:
                progress(name, k, len(plan), 0, 1)
                if name == "step.gif":
                    def frames(j, n, _k=k):
                        progress("step.gif", _k, len(plan), j, n)
            path = _draw_whole(draw, result, out_dir / name, frames, done=lambda p, _n=name: written.update({_n: p}))
            if path is None and why:
                skipped.append(f"{name}: {why}")
            if progress is not None and name != "step.gif":
                progress(name, k, len(plan), 1, 1)
    except KeyboardInterrupt as e:
        missing = [n for n, _, _ in plan[max(k - 1, 0):] if n not in written]
        raise PicturesInterrupted(list(written), missing, getattr(e, "signame", "SIGINT")) from None
    if skipped:
        written["skipped"] = skipped
    return written
