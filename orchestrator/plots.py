"""Pictures of a run, drawn from FMU outputs and parameters only.

* :func:`plot_errors` -- the paper's Fig. 3: 1000 e1, 100 e2, 10 e3, e4 against time.
* :func:`plot_ground_force` -- beside Fig. 3: the ground reaction force at the stance foot (the plant's
  ``grf_x``, ``grf_y``, ``friction_ratio``: means over each communication step) against time, in the
  force plane with the friction cone, and the friction ratio against ``mu``.
* :func:`plot_stick_figures` -- the paper's Fig. 4: the robot every 0.08 s, actual
  (from the plant's outputs x[i], y[i]) solid, reference (from the controller's
  q_ref[i] and the plant's link lengths l[i]) dashed.
* :func:`animate_step` -- an animated GIF of the step.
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

from pathlib import Path

import numpy as np

__all__ = ["chain_points", "plot_errors", "plot_ground_force", "plot_stick_figures", "animate_step", "plot_limit_cycle", "make_plots",
           "link_lengths", "is_walking"]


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


def plot_errors(result, path) -> Path | None:
    """Fig. 3: 1000 e1, 100 e2, 10 e3, e4 against time (None if e[1..4] were not recorded)."""
    if not all(f"e[{i}]" in result.values for i in range(1, 5)):
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    for i, scale in zip(range(1, 5), (1000, 100, 10, 1)):
        label = f"{scale} e{i}" if scale != 1 else f"e{i}"
        ax.plot(result.time, scale * result.values[f"e[{i}]"], label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tracking error (scaled)")
    ax.set_title("Tracking errors e = xi - xi_ref (paper Fig. 3)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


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
    ax.set_title("Ground reaction force (step means)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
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
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def _frame_indices(t: np.ndarray, every: float) -> list[int]:
    if len(t) == 0:
        return []
    marks = np.arange(t[0], t[-1] + 1e-12, every)
    idx = sorted({int(np.argmin(np.abs(t - m))) for m in marks})
    return idx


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


def plot_stick_figures(result, path, every: float = 0.08) -> Path | None:
    """Fig. 4: stick figures every ``every`` seconds, actual solid, reference dashed (a walking run:
    every ``T_run / 60`` s at most 60 figures, along the ground line)."""
    lengths = link_lengths(result)
    if _n_links(result) == 0 or _actual_points(result, 0, lengths) is None:
        return None
    plt = _plt()
    walking = is_walking(result)
    t = result.time
    if walking:
        every = max(every, float(t[-1] - t[0]) / 60.0)
    xl, yl = _limits(result, lengths)
    wide = (xl[1] - xl[0]) / max(1e-9, yl[1] - yl[0])
    fig, ax = plt.subplots(figsize=(min(16, max(7, 2.2 * wide)), 5) if walking else (7, 5), dpi=100)
    idx = _frame_indices(t, every)
    cmap = plt.get_cmap("viridis")
    for j, k in enumerate(idx):
        color = cmap(j / max(1, len(idx) - 1))
        xa, ya = _actual_points(result, k, lengths)
        label = f"t = {t[k]:.2f} s" if (not walking or j in (0, len(idx) - 1)) else None
        ax.plot(xa, ya, "-o", color=color, lw=2 if not walking else 1.2, ms=3 if not walking else 2, label=label)
        ref = _reference_points(result, k, lengths)
        if ref is not None:
            ax.plot(ref[0], ref[1], "--", color=color, lw=1)
    _draw_ground(ax, result, xl)
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if walking:
        steps = int(np.max(result.values["steps"])) if "steps" in result.values else None
        ax.set_title(f"The walker every {every:.2g} s" + (f", {steps} steps" if steps is not None else "")
                     + " (solid: actual" + (", dashed: reference)" if _reference_points(result, 0, lengths)
                                            is not None else ")"))
    else:
        ax.set_title(f"Stick figures every {every:g} s (solid: actual, dashed: reference)")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def animate_step(result, path, fps: int = 25, max_frames: int = 80) -> Path | None:
    """An animated GIF of the run (PillowWriter), actual solid, reference dashed."""
    lengths = link_lengths(result)
    if _n_links(result) == 0 or _actual_points(result, 0, lengths) is None:
        return None
    plt = _plt()
    from matplotlib.animation import FuncAnimation, PillowWriter

    t = result.time
    walking = is_walking(result)
    if walking:
        max_frames = max(max_frames, min(150, int(round(float(t[-1] - t[0]) * fps))))
    n_frames = min(max_frames, len(t))
    idx = np.unique(np.linspace(0, len(t) - 1, n_frames).round().astype(int))
    fig, ax = plt.subplots(figsize=(5, 4), dpi=80)
    xl, yl = _limits(result, lengths)
    reach = float(np.sum(lengths)) if lengths is not None else 2.0
    if walking:                      # follow the walker: a window of 3 reaches around its stance foot
        half = 1.5 * reach
        xl_all = xl
        xl = (-half, half)
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    ax.set_aspect("equal")
    (ground,) = ax.plot([], [], color="k", lw=0.8)
    if not walking:
        ground.set_data(list(xl), [0.0, 0.0])
    (act,) = ax.plot([], [], "-o", lw=2, color="C0", label="actual")
    (ref,) = ax.plot([], [], "--", lw=1, color="C1", label="reference")
    label = ax.text(0.02, 0.95, "", transform=ax.transAxes)
    ax.legend(loc="upper right", fontsize=8)

    x0g, y0g, slope = _ground(result)

    def update(k):
        xa, ya = _actual_points(result, k, lengths)
        act.set_data(xa, ya)
        r = _reference_points(result, k, lengths)
        if r is not None:
            ref.set_data(r[0], r[1])
        if walking:
            cx = float(xa[0])
            lo, hi = cx - half, cx + half
            ax.set_xlim(lo, hi)
            ax.set_ylim(float(ya[0]) - 0.3 * reach, float(ya[0]) + 1.3 * reach)
            ground.set_data([lo, hi], [y0g - (lo - x0g) * np.tan(slope), y0g - (hi - x0g) * np.tan(slope)])
            steps = f", step {int(result.values['steps'][k])}" if "steps" in result.values else ""
            label.set_text(f"t = {t[k]:.2f} s{steps} (real time x{1.0:g})")
        else:
            label.set_text(f"t = {t[k]:.3f} s")
        return act, ref, label, ground

    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    anim = FuncAnimation(fig, update, frames=list(idx), blit=False)
    if walking:                     # frames equally spaced in time: play back in real time
        fps = max(1, int(round((len(idx) - 1) / max(1e-9, float(t[idx[-1]] - t[idx[0]])))))
    anim.save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return Path(path)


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
    cmap = plt.get_cmap("viridis")
    for j, sidx in enumerate(segs):
        ax.plot(q[sidx], qd[sidx], color=cmap(j / max(1, len(segs) - 1)), lw=1.2)
    ax.plot(q[jumps], qd[jumps], "k.", ms=4, label="just after a heel strike")
    ax.set_xlabel("stance leg angle q[1] [rad]")
    ax.set_ylabel("stance leg rate qd[1] [rad/s]")
    ax.set_title(f"Limit cycle: {len(jumps)} heel strikes (colour: step number)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def make_plots(result, out_dir, gif: bool = True) -> dict:
    """Write fig3_errors.png, fig3_ground_force.png, fig4_stick_figures.png and step.gif (what the
    recorded data allow).

    Returns
    -------
    dict
        File name -> Path for what was written, and ``skipped`` -> reasons.
    """
    out_dir = Path(out_dir)
    written, skipped = {}, []
    if len(result.time) < 2:
        return {"skipped": ["fewer than two recorded points: nothing to plot"]}
    p = plot_errors(result, out_dir / "fig3_errors.png")
    if p:
        written["fig3_errors.png"] = p
    else:
        skipped.append("fig3_errors.png: e[1]..e[4] not recorded")
    p = plot_ground_force(result, out_dir / "fig3_ground_force.png")
    if p:
        written["fig3_ground_force.png"] = p
    p = plot_stick_figures(result, out_dir / "fig4_stick_figures.png")
    if p:
        written["fig4_stick_figures.png"] = p
    else:
        skipped.append("fig4_stick_figures.png: no x[i], y[i] (or q[i] with l[i]) recorded")
    if is_walking(result):
        p = plot_limit_cycle(result, out_dir / "fig_limit_cycle.png")
        if p:
            written["fig_limit_cycle.png"] = p
    if gif:
        p = animate_step(result, out_dir / "step.gif")
        if p:
            written["step.gif"] = p
        else:
            skipped.append("step.gif: no x[i], y[i] (or q[i] with l[i]) recorded")
    if skipped:
        written["skipped"] = skipped
    return written
