"""Walking with a foreign walking plant FMU: the native C plant (no Python inside) with every variable renamed
as another tool would name them, swapped in through the configuration's names table (issue 12)."""
import csv
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from controller_fmu.periodic import biped_of
from controller_fmu.runtime import default_parameters
from controller_fmu.scenarios import walking_parameters, walking_scenario
from controller_fmu.walk import walk

ROOT = Path(__file__).resolve().parents[1]
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not found: the native plant cannot be compiled")

#: canonical name (pattern) -> the foreign FMU's name
RENAME = {"q[{i}]": "angle_{i}", "qd[{i}]": "rate_{i}", "tau[{i}]": "torque_{i}", "q_start[{i}]": "angle0_{i}",
          "qd_start[{i}]": "rate0_{i}", "x[{i}]": "px_{i}", "y[{i}]": "py_{i}", "l[{i}]": "len_{i}",
          "m[{i}]": "mass_{i}", "steps": "strikes", "t_impact": "strike_time", "stance_x": "foot_x",
          "stance_y": "foot_y", "walking": "walk_mode", "scuffs": "toe_drags", "grf_x": "fx", "grf_y": "fy",
          "friction_ratio": "fratio"}


def _foreign_name(name: str) -> str:
    m = re.fullmatch(r"([a-z_]+)\[(\d+)\]", name)
    if m and f"{m.group(1)}[{{i}}]" in RENAME:
        return RENAME[f"{m.group(1)}[{{i}}]"].replace("{i}", m.group(2))
    return RENAME.get(name, name)


def _renamed_fmu(src: Path, dst: Path) -> None:
    """The same binary, its modelDescription's variable names replaced (value references unchanged)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode("utf-8")
                text = re.sub(r'(<ScalarVariable\s+name=")([^"]+)(")',
                              lambda m: m.group(1) + _foreign_name(m.group(2)) + m.group(3), text)
                data = text.encode("utf-8")
            zout.writestr(item, data)


@needs_gcc
@pytest.mark.slow
def test_a_foreign_walking_plant_walks_through_the_names_table(tmp_path):
    native = tmp_path / "native4.fmu"
    p = subprocess.run([sys.executable, "-m", "plant_fmu", "build", "--links", "4", "--native", "--output", str(native)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    foreign = tmp_path / "foreign_walker.fmu"
    _renamed_fmu(native, foreign)
    md = zipfile.ZipFile(foreign).read("modelDescription.xml").decode()
    assert 'name="angle_3"' in md and 'name="strikes"' in md and 'name="q[3]"' not in md
    ctrl = "\n".join(f'"{k}" = {v!r}'.replace("'", '"') if not isinstance(v, (int, float)) else f'"{k}" = {v!r}'
                     for k, v in walking_parameters().items())
    names = "\n".join(f'"{k}" = "{v}"' for k, v in RENAME.items())
    cfg = tmp_path / "foreign.toml"
    cfg.write_text(f"""format = 1
[simulation]
stop_time = 6.0
step_size = 1e-3
[components.controller]
builtin = "controller"
links = 4
[components.controller.parameters]
{ctrl}
[components.plant]
fmu = "{foreign.name}"
role = "plant"
[components.plant.parameters]
walk_mode = true
[components.plant.names]
{names}
[initialization]
reference = "controller"
plant = "plant"
""")
    out = tmp_path / "w"
    p = subprocess.run([sys.executable, "-m", "orchestrator", "walk", str(cfg), "--steps", "3", "--out", str(out),
                        "--no-plots", "--quiet"], capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    rows = list(csv.DictReader(open(out / "results.csv")))
    q = np.array([[float(r[f"q[{i}]"]) for i in range(1, 5)] for r in rows])      # canonical columns
    qd = np.array([[float(r[f"qd[{i}]"]) for i in range(1, 5)] for r in rows])
    steps = np.array([float(r["steps"]) for r in rows])
    assert steps[-1] == 3
    params = default_parameters(4)
    params.update(walking_parameters())
    r = walk(params, 4, biped_of(walking_scenario().chain()), steps=3, h=1e-3, q0=q[0], qd0=qd[0], t_max=6.0)
    assert r.status == 0 and r.t.size == len(rows)
    # the C plant equals the Python plant to integration rounding (docs/plant.md: 6.8e-14 rad over 20
    # passive heel strikes); through the closed loop and three impacts to 1e-9
    np.testing.assert_allclose(r.q, q, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(r.steps, steps)
