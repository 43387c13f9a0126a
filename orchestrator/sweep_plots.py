"""The pictures of a sweep (:mod:`orchestrator.sweep`): heat maps of grids, histograms and scatters of draws.

``sweep_pass.png``
    per grid cell of two grid axes (x, y: the sweep file's ``[plots]`` or its first two grid axes
    with more than one value), whether the point passed: green passed, orange completed but outside
    a ``[pass]`` bound, red stopped by a guard or failed; with random axes too, the share of draws
    that passed. One panel per combination of the other grid axes.
``sweep_metric.png``
    the same cells coloured by the metric (``[plots] metric``, default ``max_abs_q_err_final``; log
    scale for a positive metric), the median over draws; failed points blank.
``sweep_hist.png``, ``sweep_scatter.png``
    with random axes: the metric's histogram (passed and not), and the metric against each random axis.
"""

from __future__ import annotations

import itertools
import math
import textwrap
from pathlib import Path

__all__ = ["make_sweep_plots", "heatmap_axes", "PLOT_FILES"]

PLOT_FILES = ("sweep_pass.png", "sweep_metric.png", "sweep_hist.png", "sweep_scatter.png")
DEFAULT_METRIC = "max_abs_q_err_final"


#: the unit of each metric of :data:`orchestrator.sweep.METRICS` (the heat map's colour bar names it)
METRIC_UNITS = {"t_final": "s", "V_ratio": "V(end) / V(0), 1", "max_abs_q_err_final": "rad",
                "max_abs_q_err_run": "rad", "peak_torque": "N m", "min_foot_height": "m", "min_grf_y": "N",
                "max_friction_ratio": "|F_t| / F_n, 1", "contact_violation_share": "share of the time, 1",
                "steps": "heel strikes", "distance": "m", "speed": "m/s"}


def metric_label(metric: str) -> str:
    """``max_abs_q_err_final [rad]``: a metric with its unit."""
    unit = METRIC_UNITS.get(metric)
    return f"{metric} [{unit}]" if unit else metric


def _text_colour(image, value) -> str:
    """Black or white, whichever reads on the cell's colour (by its luminance)."""
    r, g, b, _ = image.cmap(image.norm(value))
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


def _label(value) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def heatmap_axes(spec) -> tuple:
    """``(x, y, facets)``: the heat maps' axis names and the other grid axes with more than one value."""
    grids = [a for a in spec.grid if len(a.values) > 1]
    names = [a.name for a in grids]
    x, y = spec.plots.get("x"), spec.plots.get("y")
    rest = [n for n in names if n not in (x, y)]
    if x is None:
        x = rest.pop(0) if rest else None
    if y is None:
        y = rest.pop(0) if rest else None
    return x, y, rest


def _cells(df, x, y):
    """``(x values, y values, {(xi, yi): sub-frame})`` in the axes' own order."""
    xs = list(dict.fromkeys(df[x])) if x else [None]
    ys = list(dict.fromkeys(df[y])) if y else [None]
    cells = {}
    for (i, xv), (j, yv) in itertools.product(enumerate(xs), enumerate(ys)):
        sel = df
        if x:
            sel = sel[sel[x] == xv]
        if y:
            sel = sel[sel[y] == yv]
        cells[(i, j)] = sel
    return xs, ys, cells


def _panels(df, spec, facets):
    values = [list(dict.fromkeys(df[f])) for f in facets]
    for combo in itertools.product(*values) if facets else [()]:
        sel = df
        for f, v in zip(facets, combo):
            sel = sel[sel[f] == v]
        title = ", ".join(f"{_short(f)} = {_label(v)}" for f, v in zip(facets, combo))
        yield title, sel


def _short(name: str) -> str:
    """An axis name without its ``simulation.`` / ``controller.`` prefix (for panel titles)."""
    return name.split(".", 1)[1] if name.startswith(("simulation.", "controller.")) else name


def _grid_shape(n: int, facets, df) -> tuple:
    """Rows and columns of the panels: the last facet's values across (it varies fastest)."""
    if len(facets) >= 2:
        cols = len(dict.fromkeys(df[facets[-1]]))
        return math.ceil(n / cols), cols
    cols = min(n, 4)
    return math.ceil(n / cols), cols


def make_sweep_plots(df, spec, out) -> dict:
    """Draw the pictures that the sweep's axes allow into ``out``; return file name -> Path."""
    import matplotlib
    matplotlib.use("Agg")

    out = Path(out)
    metric = spec.plots.get("metric", DEFAULT_METRIC)
    files = {}
    if not len(df):
        return files
    x, y, facets = heatmap_axes(spec)
    if x is not None:
        files.update(_heat_maps(df, spec, out, metric, x, y, facets))
    if spec.random:
        files.update(_random_plots(df, spec, out, metric))
    return files


def _heat_maps(df, spec, out: Path, metric: str, x: str, y, facets) -> dict:
    """``sweep_pass.png`` and ``sweep_metric.png``: one heat map of the grid axes x, y per facet."""
    import matplotlib.pyplot as plt
    import numpy as np

    files = {}
    panels = list(_panels(df, spec, facets))
    rows, cols = _grid_shape(len(panels), facets, df)
    vals = df[metric].to_numpy(dtype=float)
    positive = vals[np.isfinite(vals)]
    log = len(positive) and (positive > 0).all()
    vmin, vmax = (positive.min(), positive.max()) if len(positive) else (0.0, 1.0)
    for kind in ("pass", "metric"):
        fig, axs = plt.subplots(rows, cols, figsize=(3.4 * cols + 1.4, 2.6 * rows + 0.8), squeeze=False,
                                constrained_layout=True)
        image = None
        for ax, (title, sel) in zip(axs.flat, panels):
            image = _heat_panel(ax, kind, sel, x, y, metric, (vmin, vmax, log))
            ax.set_title(title, fontsize=8)
        for ax in list(axs.flat)[len(panels):]:
            ax.axis("off")
        if kind == "pass":
            bar = fig.colorbar(image, ax=axs, ticks=[1 / 3, 1, 5 / 3], shrink=0.6)
            bar.ax.set_yticklabels(["guard or failed", "outside a bound", "passed"], fontsize=7)
            fig.suptitle(textwrap.fill(f"pass / fail: {_criterion(spec)}", 60 + 30 * (cols - 1)), fontsize=9)
        else:
            fig.colorbar(image, ax=axs, shrink=0.6).set_label(metric_label(metric), fontsize=8)
            fig.suptitle(f"{metric_label(metric)} (median of the completed and guard-stopped points)", fontsize=9)
        name = f"sweep_{kind}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files[name] = out / name
    return files


def _heat_panel(ax, kind: str, sel, x: str, y, metric: str, scale):
    """One panel: the pass map (green passed, orange outside a bound, red guard or failed; the share where a
    cell holds several points) or the metric's median per cell; returns the image for the colour bar."""
    import numpy as np
    from matplotlib.colors import ListedColormap, LogNorm

    vmin, vmax, log = scale
    xs, ys, cells = _cells(sel, x, y)
    grid = np.full((len(ys), len(xs)), np.nan)
    for (i, j), cell in cells.items():
        if not len(cell):
            continue
        if kind == "pass":
            share = float(cell["passed"].mean())
            completed = float((cell["status"] == 0).mean())
            grid[j, i] = 2.0 if share == 1 else (1.0 if completed == 1 and share == 0 else
                                                  (0.0 if completed == 0 else share * 2))
            if len(cell) > 1:
                ax.text(i, j, f"{share:.0%}", ha="center", va="center", fontsize=7)
        else:
            ok = cell[cell["status"] >= 0][metric].to_numpy(dtype=float)
            ok = ok[np.isfinite(ok)]
            if len(ok):
                grid[j, i] = float(np.median(ok))
    if kind == "pass":
        image = ax.imshow(grid, origin="lower", aspect="auto", vmin=0, vmax=2,
                          cmap=ListedColormap(["#d62728", "#ff7f0e", "#2ca02c"]))
    else:
        norm = LogNorm(vmin=vmin, vmax=vmax) if log and vmin > 0 else None
        image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", norm=norm,
                          **({} if norm else {"vmin": vmin, "vmax": vmax}))
        for (j, i), val in np.ndenumerate(grid):       # the labels in a colour that reads on the cell
            if np.isfinite(val):
                ax.text(i, j, f"{val:.2g}", ha="center", va="center", fontsize=6,
                        color=_text_colour(image, val))
    ax.set_xticks(range(len(xs)), [_label(v) for v in xs], fontsize=7, rotation=45 if len(xs) > 6 else 0)
    ax.set_yticks(range(len(ys)), [_label(v) for v in ys], fontsize=7)
    ax.set_xlabel(x, fontsize=8)
    ax.set_ylabel(y or "", fontsize=8)
    return image


def _random_plots(df, spec, out: Path, metric: str) -> dict:
    """``sweep_hist.png`` (the metric, passed and not) and ``sweep_scatter.png`` (the metric against each
    random axis) of a sweep with random axes."""
    import matplotlib.pyplot as plt
    import numpy as np

    vals = df[metric].to_numpy(dtype=float)
    passed = df["passed"].to_numpy(dtype=bool)
    fig, ax = plt.subplots(figsize=(5.5, 3.6), constrained_layout=True)
    finite = np.isfinite(vals)
    if finite.any():
        data = [vals[finite & passed], vals[finite & ~passed]]
        ax.hist(data, bins=30, stacked=True, color=["#2ca02c", "#d62728"], label=["passed", "not passed"])
        ax.legend(fontsize=8)
    ax.set_xlabel(metric_label(metric))
    ax.set_ylabel("points")
    ax.set_title(f"{len(df)} points, {int(passed.sum())} passed", fontsize=9)
    fig.savefig(out / "sweep_hist.png", dpi=110)
    plt.close(fig)
    axes = spec.random
    fig, axs = plt.subplots(1, len(axes), figsize=(3.6 * len(axes) + 0.4, 3.4), squeeze=False,
                            constrained_layout=True)
    for ax, a in zip(axs.flat, axes):
        xv = df[a.name].to_numpy(dtype=float)
        ax.scatter(xv[passed], vals[passed], s=10, color="#2ca02c", label="passed")
        ax.scatter(xv[~passed], vals[~passed], s=10, color="#d62728", marker="x", label="not passed")
        ax.set_xlabel(a.name, fontsize=8)
        ax.set_ylabel(metric_label(metric), fontsize=8)
        if finite.any() and (vals[finite] > 0).all():
            ax.set_yscale("log")
    axs.flat[0].legend(fontsize=7)
    fig.savefig(out / "sweep_scatter.png", dpi=110)
    plt.close(fig)
    return {"sweep_hist.png": out / "sweep_hist.png", "sweep_scatter.png": out / "sweep_scatter.png"}


def _criterion(spec) -> str:
    parts = ["completed (no guard, no failure)"]
    for metric, bounds in spec.passes.items():
        if "min" in bounds:
            parts.append(f"{metric} >= {bounds['min']:g}")
        if "max" in bounds:
            parts.append(f"{metric} <= {bounds['max']:g}")
    return " and ".join(parts)
