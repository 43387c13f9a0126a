"""Pictures of a run, drawn from FMU outputs and parameters only.

* :func:`plot_errors` -- the paper's Fig. 3: 1000 e1, 100 e2, 10 e3, e4 against time.
* :func:`plot_stick_figures` -- the paper's Fig. 4: the robot every 0.08 s, actual
  (from the plant's outputs x[i], y[i]) solid, reference (from the controller's
  q_ref[i] and the plant's link lengths l[i]) dashed.
* :func:`animate_step` -- an animated GIF of the step.

The reference figure needs link-end positions for q_ref: they come from plain
planar forward kinematics in :func:`chain_points` (link i points along
(-sin theta_i, cos theta_i), theta_i = q_1 + ... + q_i), with the link lengths
read from the plant FMU (or, failing that, measured from its x, y outputs at
t0). The project's mechanics are never imported.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["chain_points", "plot_errors", "plot_stick_figures", "animate_step", "make_plots", "link_lengths"]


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


def link_lengths(result) -> np.ndarray | None:
    """The plant's l[i] (from the run's info), else measured from x[i], y[i] at the first point."""
    n = _n_links(result)
    ll = result.info.get("parameters", {}).get("link_lengths") if result.info else None
    if ll is not None and len(ll) == n:
        return np.asarray(ll, dtype=float)
    if n and all(f"x[{i}]" in result.values and f"y[{i}]" in result.values for i in range(1, n + 1)):
        xs = np.array([0.0] + [result.values[f"x[{i}]"][0] for i in range(1, n + 1)])
        ys = np.array([0.0] + [result.values[f"y[{i}]"][0] for i in range(1, n + 1)])
        return np.hypot(np.diff(xs), np.diff(ys))
    return None


def _actual_points(result, k: int, lengths):
    n = _n_links(result)
    v = result.values
    if all(f"x[{i}]" in v and f"y[{i}]" in v for i in range(1, n + 1)):
        xs = np.array([0.0] + [v[f"x[{i}]"][k] for i in range(1, n + 1)])
        ys = np.array([0.0] + [v[f"y[{i}]"][k] for i in range(1, n + 1)])
        return xs, ys
    if lengths is not None and all(f"q[{i}]" in v for i in range(1, n + 1)):
        return chain_points([v[f"q[{i}]"][k] for i in range(1, n + 1)], lengths)
    return None


def _reference_points(result, k: int, lengths):
    n = _n_links(result)
    v = result.values
    if lengths is None or not all(f"q_ref[{i}]" in v for i in range(1, n + 1)):
        return None
    return chain_points([v[f"q_ref[{i}]"][k] for i in range(1, n + 1)], lengths)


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
    for i in range(1, n + 1):
        if f"x[{i}]" in result.values:
            xs += [float(np.min(result.values[f"x[{i}]"])), float(np.max(result.values[f"x[{i}]"]))]
            ys += [float(np.min(result.values[f"y[{i}]"])), float(np.max(result.values[f"y[{i}]"]))]
    pad = 0.1 * reach
    return (min(xs) - pad, max(xs) + pad), (min(min(ys), 0.0) - pad, max(ys) + pad)


def plot_stick_figures(result, path, every: float = 0.08) -> Path | None:
    """Fig. 4: stick figures every ``every`` seconds, actual solid, reference dashed."""
    lengths = link_lengths(result)
    if _n_links(result) == 0 or _actual_points(result, 0, lengths) is None:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 5), dpi=100)
    idx = _frame_indices(result.time, every)
    cmap = plt.get_cmap("viridis")
    for j, k in enumerate(idx):
        color = cmap(j / max(1, len(idx) - 1))
        xa, ya = _actual_points(result, k, lengths)
        ax.plot(xa, ya, "-o", color=color, lw=2, ms=3, label=f"t = {result.time[k]:.2f} s")
        ref = _reference_points(result, k, lengths)
        if ref is not None:
            ax.plot(ref[0], ref[1], "--", color=color, lw=1)
    xl, yl = _limits(result, lengths)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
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
    n_frames = min(max_frames, len(t))
    idx = np.unique(np.linspace(0, len(t) - 1, n_frames).round().astype(int))
    fig, ax = plt.subplots(figsize=(5, 4), dpi=80)
    xl, yl = _limits(result, lengths)
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    ax.set_aspect("equal")
    ax.axhline(0.0, color="k", lw=0.8)
    (act,) = ax.plot([], [], "-o", lw=2, color="C0", label="actual")
    (ref,) = ax.plot([], [], "--", lw=1, color="C1", label="reference")
    label = ax.text(0.02, 0.95, "", transform=ax.transAxes)
    ax.legend(loc="upper right", fontsize=8)

    def update(k):
        xa, ya = _actual_points(result, k, lengths)
        act.set_data(xa, ya)
        r = _reference_points(result, k, lengths)
        if r is not None:
            ref.set_data(r[0], r[1])
        label.set_text(f"t = {t[k]:.3f} s")
        return act, ref, label

    anim = FuncAnimation(fig, update, frames=list(idx), blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return Path(path)


def make_plots(result, out_dir, gif: bool = True) -> dict:
    """Write fig3_errors.png, fig4_stick_figures.png and step.gif (what the recorded data allow).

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
    p = plot_stick_figures(result, out_dir / "fig4_stick_figures.png")
    if p:
        written["fig4_stick_figures.png"] = p
    else:
        skipped.append("fig4_stick_figures.png: no x[i], y[i] (or q[i] with l[i]) recorded")
    if gif:
        p = animate_step(result, out_dir / "step.gif")
        if p:
            written["step.gif"] = p
        else:
            skipped.append("step.gif: no x[i], y[i] (or q[i] with l[i]) recorded")
    if skipped:
        written["skipped"] = skipped
    return written
