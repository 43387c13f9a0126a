"""The pictures of a run (issue 15, item 3): Fig. 3 with one panel per error and its unit, a
symmetric-log scale where values span decades and a marker where a run stopped; Fig. 4 with the end
posture, postures spread along the motion and limits fitted to them; the GIF's playback speed.

Everything here draws synthetic results in process (matplotlib's Agg backend; no FMU is loaded).
"""
from __future__ import annotations

import numpy as np
import pytest

from orchestrator import plots
from orchestrator.results import SimulationResult


def _result(t, e=None, q=None, lengths=(0.5, 0.5), status=0, t_stop=None, stop_time=None):
    values = {}
    if e is not None:
        values.update({f"e[{i}]": np.asarray(e[i - 1], dtype=float) for i in range(1, 5)})
    if q is not None:
        for i, qi in enumerate(q, 1):
            values[f"q[{i}]"] = values[f"q_ref[{i}]"] = np.asarray(qi, dtype=float)
        pts = [plots.chain_points([qi[k] for qi in q], lengths) for k in range(len(t))]
        for i in range(1, len(q) + 1):
            values[f"x[{i}]"] = np.array([p[0][i] for p in pts])
            values[f"y[{i}]"] = np.array([p[1][i] for p in pts])
    info = {"parameters": {"link_lengths": list(lengths)}, "stop_time": stop_time if stop_time else t[-1]}
    return SimulationResult(time=np.asarray(t, dtype=float), values=values, status=status, t_stop=t_stop,
                            info=info)


def _decaying(t):
    return [1e-3 * np.exp(-5 * t), 0.1 * np.cos(9 * t), 0.5 * np.sin(7 * t), 5 * np.exp(-t) * np.sin(20 * t)]


def test_units_are_the_controller_fmus():
    from controller_fmu.build import _XI_UNITS
    assert tuple(u.replace(".", " ").replace("m2", "m²") for u in _XI_UNITS) == plots.E_UNITS


def test_fig3_one_panel_per_error_with_its_unit_and_linear_scales():
    t = np.linspace(0, 0.5, 501)
    fig = plots.errors_figure(_result(t, e=_decaying(t)))
    axs = fig.axes
    assert len(axs) == 4
    assert [a.get_ylabel() for a in axs] == ["e1 [rad]", "e2 [kg m²/s]", "e3 [N m]", "e4 [N m/s]"]
    assert all(a.get_yscale() == "linear" for a in axs)
    assert not [ln for a in axs for ln in a.lines if ln.get_color() == "r"]      # no stop marker
    assert "Fig. 3" in fig._suptitle.get_text()


def test_fig3_diverged_run_symlog_and_stop_marker():
    """The paper's law under Jacobi diverges: e grows by ten decades in the last 20 ms (a time constant of
    about 1 ms, as in the real run) and the run stops at 0.388 s."""
    t = np.linspace(0, 0.388, 389)
    e = _decaying(t)
    e[1] = e[1] + 1e9 * np.exp((t - 0.388) / 0.001)          # spans ten decades
    fig = plots.errors_figure(_result(t, e=e, status=-1, t_stop=0.388, stop_time=0.5))
    axs = fig.axes
    assert axs[1].get_yscale() == "symlog" and axs[0].get_yscale() == "linear"
    lt = plots.symlog_threshold(e[1])
    assert np.percentile(np.abs(e[1]), 90) <= lt < 1.0       # the run before the divergence stays linear
    ticks = list(axs[1].get_yticks())                          # over ten decades: no +-lt labels crowding 0's
    assert 0.0 in ticks and lt not in ticks and -lt not in ticks and len(ticks) <= 11
    for a in axs:
        stops = [ln for ln in a.lines if list(ln.get_xdata()) == [0.388, 0.388]]
        assert len(stops) == 1 and stops[0].get_linestyle() == "--"
    assert axs[-1].get_xlim()[1] == pytest.approx(0.5)         # the planned end, so the early stop shows
    assert "stopped at t = 0.388 s" in fig._suptitle.get_text()


def _two_link_step(t):
    """A 2-link whose stance leg turns slowly mid-step (like the default step's)."""
    s = t / t[-1]
    q1 = 0.3 - 0.6 * (s + 0.5 * np.sin(2 * np.pi * s) / np.pi)   # rate 0 at s = 0.5
    q2 = np.pi - 0.6 + 1.2 * s
    return [q1, q2]


def test_fig4_end_posture_spread_postures_and_tight_limits():
    t = np.linspace(0, 0.5, 501)
    r = _result(t, q=_two_link_step(t), lengths=(1.0, 1.0))
    idx = plots.arc_length_indices(r, np.array([1.0, 1.0]), 8)
    assert idx[0] == 0 and idx[-1] == len(t) - 1 and len(idx) == 8
    # equal steps of the slowest joint's path: fewer postures in the middle of the step than at equal times
    mid = ((t[idx] > 0.16) & (t[idx] < 0.32)).sum()
    assert mid < ((np.linspace(0, 0.5, 8) > 0.16) & (np.linspace(0, 0.5, 8) < 0.32)).sum()
    fig = plots.stick_figure(r)
    ax = fig.axes[0]
    labels = ax.get_legend().get_texts()
    assert labels[-1].get_text() == "t = 0.500 s"              # the end posture is drawn
    xs = np.concatenate([ln.get_xdata() for ln in ax.lines])
    ys = np.concatenate([ln.get_ydata() for ln in ax.lines if len(ln.get_xdata()) == 3])
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    reach = 2.0
    robot = xs[np.abs(xs) < 10]                                # the ground line spans the axes
    assert x0 >= robot.min() - 0.05 * reach and x1 <= robot.max() + 0.05 * reach
    assert y1 <= ys.max() + 0.05 * reach and y0 >= min(0.0, ys.min()) - 0.05 * reach


def test_fig4_every_keeps_the_end_posture():
    t = np.linspace(0, 0.5, 501)
    fig = plots.stick_figure(_result(t, q=_two_link_step(t), lengths=(1.0, 1.0)), every=0.08)
    texts = [x.get_text() for x in fig.axes[0].get_legend().get_texts()]
    assert texts[0] == "t = 0.000 s" and texts[-2] == "t = 0.480 s" and texts[-1] == "t = 0.500 s"


@pytest.mark.parametrize("duration,speed,fps", [(0.5, 0.2, 25), (14.7, 1.0, 10), (3.0, 1.0, 25), (0.05, 0.02, 25)])
def test_playback_speed_and_frame_rate(duration, speed, fps):
    assert plots.playback(duration) == (speed, fps)
    assert 100 % fps == 0                                       # GIF delays are whole centiseconds


def test_speed_text():
    assert plots.speed_text(1.0) == "real time"
    assert plots.speed_text(0.2) == "1/5 of real time"


def test_gif_plays_at_the_stated_speed(tmp_path):
    """Frames equally spaced in simulated time, each shown 1/fps s: the motion plays at the stated speed."""
    from PIL import Image
    t = np.linspace(0, 0.5, 501)
    r = _result(t, q=_two_link_step(t), lengths=(1.0, 1.0))
    for speed, max_frames in ((None, 30), (1.0, 150)):
        got_speed, fps = plots.playback(0.5, speed, max_frames=max_frames)
        path = plots.animate_step(r, tmp_path / "s.gif", speed=speed, max_frames=max_frames)
        with Image.open(path) as im:
            delays = []
            for k in range(im.n_frames):
                im.seek(k)
                delays.append(im.info["duration"])
        assert set(delays) == {1000 // fps}
        # n frames at sim-time spacing speed/fps (the last one the end posture): n - 1 intervals span the run
        assert (len(delays) - 1) * got_speed / fps == pytest.approx(0.5, abs=got_speed / fps), (speed, len(delays))
    assert (got_speed, fps) == (1.0, 25)


def _walking_result(steps=4, period=0.5, h=1e-3, lengths=(1.0, 1.0)):
    """A synthetic walk of a 2-link compass: ``steps`` + 1 swings of :func:`_two_link_step`, the stance foot
    moving forward by a step length at each heel strike; the outputs a walking plant records (stance_x,
    stance_y, steps, x[i], y[i] in the world frame, qd[i], grf_x, grf_y, friction_ratio) and the controller's
    q_ref[i], e[1..4]."""
    ts = np.arange(0.0, (steps + 1) * period - h / 2, h)
    k = np.minimum((ts // period).astype(int), steps)
    local = ts - k * period
    s = local / period
    q1 = 0.3 - 0.6 * (s + 0.5 * np.sin(2 * np.pi * s) / np.pi)
    q2 = np.pi - 0.6 + 1.2 * s
    stance_x = 2 * lengths[0] * np.sin(0.3) * k
    values = {"q[1]": q1, "q[2]": q2, "q_ref[1]": q1 + 1e-4 * np.exp(-ts), "q_ref[2]": q2,
              "qd[1]": np.gradient(q1, ts), "qd[2]": np.gradient(q2, ts), "steps": k.astype(float),
              "stance_x": stance_x, "stance_y": np.zeros_like(ts), "grf_x": 5 * np.sin(9 * ts),
              "grf_y": 150 + 10 * np.cos(9 * ts)}
    values["friction_ratio"] = np.abs(values["grf_x"]) / values["grf_y"]
    values.update({f"e[{i}]": e for i, e in enumerate(_decaying(ts), 1)})
    pts = [plots.chain_points([q1[j], q2[j]], lengths) for j in range(len(ts))]
    for i in (1, 2):
        values[f"x[{i}]"] = np.array([p[0][i] for p in pts]) + stance_x
        values[f"y[{i}]"] = np.array([p[1][i] for p in pts])
    info = {"parameters": {"link_lengths": list(lengths)}, "stop_time": 3 * steps * period}
    return SimulationResult(time=ts, values=values, status=0, t_stop=None, info=info)


def test_make_plots_writes_exactly_the_listed_pictures(tmp_path):
    """PLOT_FILES (and so RESULT_FILES, the lists of run --help, plot --help, README and docs/orchestrator.md,
    tests/test_docs.py) is what make_plots writes: all of it for a walk, all but the walking pictures for a
    single step."""
    (tmp_path / "w").mkdir()
    made = plots.make_plots(_walking_result(), tmp_path / "w", gif=False)     # the GIF: the test below
    assert sorted(made) == sorted(set(plots.PLOT_FILES) - {"step.gif"})
    assert sorted(p.name for p in (tmp_path / "w").iterdir()) == sorted(made)
    t = np.linspace(0, 0.5, 501)
    step = _result(t, e=_decaying(t), q=_two_link_step(t), lengths=(1.0, 1.0))
    (tmp_path / "s").mkdir()
    made = plots.make_plots(step, tmp_path / "s", gif=False)
    assert sorted(made) == sorted(set(plots.PLOT_FILES) - set(plots.WALKING_PLOT_FILES) - {"step.gif",
                                                                                           "fig3_ground_force.png"})
    from orchestrator.api import DATA_FILES, RESULT_FILES
    assert RESULT_FILES == DATA_FILES + plots.PLOT_FILES


def test_remove_stale_pictures_touches_only_pictures(tmp_path):
    for name in (*plots.PLOT_FILES, "results.csv", "summary.json", "notes.txt"):
        (tmp_path / name).write_text("x")
    plots.remove_stale_pictures(tmp_path, keep={"fig3_errors.png": None})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig3_errors.png", "notes.txt", "results.csv",
                                                          "summary.json"]


# ---------------------------------------------------------------- issue 25, item 1: walking pictures one can read

def _phase_walk():
    r = _walking_result()
    r.values["e[1]"] = np.zeros_like(r.time)           # a phase-indexed law: e1 = 0 by construction
    r.info["stop_time"] = 13.5                         # the walk's cap, far after its last heel strike
    return r


def test_walk_stick_figure_one_step_large_with_the_walk_above_and_a_colour_bar():
    r = _walking_result()
    fig = plots.stick_figure(r)
    top, step, bar = fig.axes
    assert "heel strikes" in top.get_title() and bar.get_ylabel() == "time since the heel strike [s]"
    postures = [ln for ln in step.lines if ln.get_linestyle() == "-" and len(ln.get_xdata()) == 3]
    assert len(postures) == 8 and "8 postures of step 4" in step.get_title()
    # the step panel spans about one step (a leg's reach), not the walk
    assert step.get_xlim()[1] - step.get_xlim()[0] < 3.0 < top.get_xlim()[1] - top.get_xlim()[0]
    w, h = fig.get_size_inches() * fig.dpi
    assert w >= 900 and h >= 700


def test_phase_indexed_walk_errors_show_what_the_law_tracks_over_the_data():
    fig = plots.errors_figure(_phase_walk())
    assert [a.get_ylabel() for a in fig.axes] == ["e3 [N m]", "e4 [N m/s]", "q − q_ref [mrad]"]
    assert "path error" in fig.axes[0].get_title(loc="left")
    assert "constraint errors" in fig.axes[2].get_title(loc="left")
    assert "e2" in fig._suptitle.get_text() and "not tracked" in fig._suptitle.get_text()
    assert fig.axes[-1].get_xlim()[1] == pytest.approx(_phase_walk().time[-1])     # the data, not the cap
    # a walk under a law that tracks e1..e4 keeps the four panels, its axis over the data too
    fig = plots.errors_figure(_walking_result())
    assert len(fig.axes) == 4 and fig.axes[-1].get_xlim()[1] == pytest.approx(_walking_result().time[-1])


def test_step_coloured_walk_pictures_have_a_colour_bar_and_integer_strikes(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt
    figs = []
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    r = _walking_result()
    plots.plot_limit_cycle(r, tmp_path / "lc.png")
    plots.plot_step_errors(r, tmp_path / "pe.png")
    plots.plot_post_impact_error(r, tmp_path / "pi.png")
    for fig in figs[:2]:
        assert [a.get_ylabel() for a in fig.axes if a.get_ylabel() == "step number"], fig
    ticks = figs[2].axes[0].get_xticks()
    assert np.all(ticks == np.round(ticks))


@pytest.mark.slow
def test_walk_gif_follows_the_walker_in_a_tight_frame_in_real_time(tmp_path):
    """make_plots writes it as step.gif (PLOT_FILES); 640 x 586 px, WALK_GIF_FPS (10) frames/s in real time."""
    from PIL import Image
    r = _walking_result(steps=5)                       # 3 s: played in real time
    made = plots.make_plots(r, tmp_path)
    assert sorted(made) == sorted(plots.PLOT_FILES)
    path = made["step.gif"]
    with Image.open(path) as im:
        fps = plots.WALK_GIF_FPS
        assert im.size[0] >= 600 and im.size[1] >= 500 and im.info["duration"] == 1000 // fps
        assert im.n_frames == pytest.approx(fps * (r.time[-1] - r.time[0]) + 1, abs=1)      # real time
