"""The per-point limit of a sweep (issue 16's watchdog in sweeps): a point whose FMU hangs inside doStep is a
row with status -2 (timeout), its worker is replaced, and the sweep goes on with the other points."""
import textwrap

import pytest

from test_long_runs import sleeper, sleeper_config  # noqa: F401  (the Sleeper FMU fixture)


@pytest.mark.slow
def test_a_hung_point_times_out_and_the_sweep_goes_on(tmp_path, sleeper):  # noqa: F811
    from orchestrator.sweep import STATUS_TIMEOUT, sweep
    base = sleeper_config(tmp_path, sleeper, stop=0.5, step=0.01)
    spec = tmp_path / "hang.toml"
    spec.write_text(textwrap.dedent(f"""
        format = 1
        base = "{base}"
        [axes]
        "sleeper.hang_at" = {{ values = [-1.0, 0.2, -1.0, -1.0] }}
    """))
    df = sweep(spec, tmp_path / "out", workers=2, point_timeout=20.0)
    assert list(df["point"]) == [0, 1, 2, 3]                   # every point once
    st = dict(zip(df["point"], df["status"]))
    assert st[1] == STATUS_TIMEOUT == -2
    assert "timeout" in df.loc[df["point"] == 1, "message"].iloc[0]
    assert st[0] == st[2] == st[3] == 0                       # the others ran, one of them after the restart
    assert all(df.loc[df["point"] != 1, "t_final"] == 0.5)


def test_point_timeout_must_be_positive(tmp_path):
    from orchestrator.errors import ConfigError
    from orchestrator.sweep import run_sweep
    spec = tmp_path / "s.toml"
    spec.write_text('format = 1\n[axes]\n"controller.theta" = { values = [20] }\n')
    with pytest.raises(ConfigError, match="point_timeout must be a finite number of seconds > 0, got 0"):
        run_sweep(spec, tmp_path / "o", point_timeout=0)
