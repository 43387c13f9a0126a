"""The generic FMU builder (plant_fmu.fmubuild) and FMUs built from different code versions.

FMUs run in fmpy subprocesses that have not imported the project (see test_plant_fmu.py).
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile

import pytest

from plant_fmu.build import build_plant_fmu
from plant_fmu.fmubuild import FmuBuildError, build_fmu, build_id_of, rewrite_imports

from test_plant_fmu import run_driver

REPO = __import__("pathlib").Path(__file__).resolve().parents[1]


def test_rewrite_imports_renames_code_names_only():
    src = textwrap.dedent('''
        import plant_fmu
        import plant_fmu.mechanics as mech
        from plant_fmu import LinkChain
        from plant_fmu.simulate import PlantModel  # plant_fmu in a comment
        from .mechanics import x
        y = plant_fmu.integrate.step
        s = "plant_fmu stays in strings"
        plant_fmu_other = 1
    ''')
    out = rewrite_imports(src, {"plant_fmu": "_gaw_x_plant_fmu"})
    assert "import _gaw_x_plant_fmu\n" in out
    assert "import _gaw_x_plant_fmu.mechanics as mech" in out
    assert "from _gaw_x_plant_fmu import LinkChain" in out
    assert "from _gaw_x_plant_fmu.simulate import PlantModel  # plant_fmu in a comment" in out
    assert "from .mechanics import x" in out
    assert "y = _gaw_x_plant_fmu.integrate.step" in out
    assert '"plant_fmu stays in strings"' in out
    assert "plant_fmu_other = 1" in out


GAIN_SLAVE = textwrap.dedent('''
    """A feed-through test slave: y = k * u, plus the mass of a bundled LinkChain."""
    from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

    from plant_fmu.mechanics import LinkChain
    from plant_fmu.fmu_runtime import read_config


    class Gain(Fmi2Slave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.k = float(read_config(kwargs["resources"])["k"])
            self.u = 0.0
            self.chain = LinkChain.default(2)
            self.register_variable(Real("u", causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous))
            self.register_variable(Real("y", causality=Fmi2Causality.output,
                                        variability=Fmi2Variability.continuous,
                                        getter=lambda: self.k * self.u))
            self.register_variable(Real("mass", causality=Fmi2Causality.output,
                                        variability=Fmi2Variability.continuous,
                                        getter=lambda: self.chain.total_mass))
            self.register_variable(Real("k", causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed,
                                        getter=lambda: self.k,
                                        setter=lambda v: setattr(self, "k", v)))

        def do_step(self, t, h):
            return True
''')

GAIN_META = {"u": ("N.m", "input"), "y": ("N.m", "k u"), "mass": ("kg", "chain mass"),
             "k": ("1", "gain")}


def _build_gain(tmp_path, **kw):
    src = tmp_path / "gain_slave.py"
    src.write_text(kw.pop("source", GAIN_SLAVE))
    args = dict(bundled_packages=("plant_fmu",), config={"k": 3.0}, meta=GAIN_META,
                output_dependencies={"y": ["u"], "mass": []},
                initial_unknown_dependencies={"y": ["u", "k"], "mass": []})
    args.update(kw)
    return build_fmu(src, "Gain", tmp_path / "gain.fmu", **args)


def test_feedthrough_fmu_declares_and_has_direct_dependency(tmp_path):
    """What the controller FMU needs: outputs depending directly on inputs, validated."""
    path = _build_gain(tmp_path)
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    names = [sv.get("name") for sv in root.find("ModelVariables")]
    outs = root.find("ModelStructure/Outputs").findall("Unknown")
    deps = {names[int(u.get("index")) - 1]: u.get("dependencies") for u in outs}
    assert deps == {"y": str(names.index("u") + 1), "mass": ""}
    init = root.find("ModelStructure/InitialUnknowns").findall("Unknown")
    ideps = {names[int(u.get("index")) - 1]: u.get("dependencies") for u in init}
    assert ideps["y"] == f"{names.index('u') + 1} {names.index('k') + 1}"
    res = run_driver(f"""
        from fmpy import read_model_description, extract
        from fmpy.fmi2 import FMU2Slave
        from fmpy.validation import validate_fmu
        p = {str(path)!r}
        md = read_model_description(p)
        vr = {{v.name: v.valueReference for v in md.modelVariables}}
        f = FMU2Slave(guid=md.guid, unzipDirectory=extract(p), modelIdentifier="Gain",
                      instanceName="g")
        f.instantiate(); f.setupExperiment(startTime=0); f.enterInitializationMode()
        f.exitInitializationMode()
        f.setReal([vr["u"]], [2.0])
        y0 = f.getReal([vr["y"], vr["mass"]])   # before any doStep: value for the new input
        done([validate_fmu(p), y0])
    """, tmp_path)
    assert res == [[], [6.0, 12.0]]


@pytest.mark.parametrize("change, words", [
    (dict(meta={k: v for k, v in GAIN_META.items() if k != "k"}), "'k'"),
    (dict(meta=dict(GAIN_META, k=("furlong", "gain"))), "furlong"),
    (dict(meta=dict(GAIN_META, k=("1", ""))), "description"),
    (dict(output_dependencies={"y": ["k"], "mass": []}), "must be inputs"),
    (dict(output_dependencies={"y": ["u"]}), "'mass'"),
    (dict(initial_unknown_dependencies={"y": ["y"], "mass": []}), "inputs or parameters"),
    (dict(source=GAIN_SLAVE.replace("class Gain(Fmi2Slave):", "class Gain(  Base):")),
     "Fmi2Slave"),
    (dict(bundled_packages=("no_such_package_xyz",)), "no_such_package_xyz"),
])
def test_build_fmu_refuses_incomplete_descriptions(tmp_path, change, words):
    with pytest.raises(FmuBuildError) as info:
        _build_gain(tmp_path, **change)
    assert words in str(info.value)
    assert not (tmp_path / "gain.fmu").exists()


def test_build_hash_depends_on_code_and_config(tmp_path):
    for sub in "abc":
        (tmp_path / sub).mkdir()
    a = _build_gain(tmp_path / "a")
    b = _build_gain(tmp_path / "b")
    c = _build_gain(tmp_path / "c", config={"k": 4.0})
    assert build_id_of(a) == build_id_of(b) != build_id_of(c)
    from fmpy import read_model_description
    guids = [read_model_description(str(p)).guid for p in (a, b, c)]
    assert guids[0] == guids[1] != guids[2]


def test_fmus_from_different_code_versions_run_their_own_code(tmp_path):
    """An FMU built from a modified copy of plant_fmu (torque doubled inside the step) and one
    built from this checkout, in one process: each runs its own bundled code."""
    alt = tmp_path / "alt"
    shutil.copytree(REPO / "plant_fmu", alt / "plant_fmu",
                    ignore=shutil.ignore_patterns("__pycache__"))
    sim = alt / "plant_fmu" / "simulate.py"
    text = sim.read_text()
    marker = "        n = self.n\n        tau = np.array(tau, dtype=float).reshape(-1)\n"
    assert marker in text
    sim.write_text(text.replace(marker, marker + "        tau = 2.0 * tau  # ALTERED COPY\n"))
    alt_fmu = tmp_path / "alt4.fmu"
    proc = subprocess.run(
        [sys.executable, "-c",
         "import sys, plant_fmu; from plant_fmu.build import build_plant_fmu; "
         "assert plant_fmu.__file__.startswith(sys.argv[1]), plant_fmu.__file__; "
         "build_plant_fmu(4, sys.argv[2])", str(alt), str(alt_fmu)],
        cwd=alt, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    cur_fmu = build_plant_fmu(4, tmp_path / "cur4.fmu")
    assert build_id_of(alt_fmu) != build_id_of(cur_fmu)
    res = run_driver(f"""
        a = Inst({str(alt_fmu)!r}, "alt"); c = Inst({str(cur_fmu)!r}, "cur")
        d = Inst({str(cur_fmu)!r}, "cur_double")
        ra, rc, rd = [], [], []
        for k in range(60):
            tau = tau_profile(k, 4)
            a.step(tau, 1e-3); ra.append(a.outputs())
            c.step(tau, 1e-3); rc.append(c.outputs())
            d.step([2.0 * v for v in tau], 1e-3); rd.append(d.outputs())
        done([ra, rc, rd])
    """, tmp_path)
    ra, rc, rd = res
    assert ra == rd          # the altered code doubles the torque, exactly
    assert ra != rc
    alone = run_driver(f"done(run(Inst({str(cur_fmu)!r}, 'cur'), 60)[1:])", tmp_path)
    assert rc == alone


def test_build_plant_fmu_overrides_and_errors(tmp_path):
    from plant_fmu.mechanics import ParameterError, ShapeError
    p = build_plant_fmu(3, tmp_path / "p3.fmu", m=[1.0, 2.0, 3.0], g=0.0, tol=1e-9)
    with zipfile.ZipFile(p) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    start = {sv.get("name"): sv.find("Real").get("start") for sv in root.find("ModelVariables")
             if sv.find("Real") is not None}
    assert start["m[3]"] == "3.0" and start["g"] == "0.0" and start["tol"] == "1e-09"
    with pytest.raises(ParameterError, match=r"m\[2\]"):
        build_plant_fmu(3, tmp_path / "bad.fmu", m=[1.0, -2.0, 3.0])
    with pytest.raises(ShapeError, match="q_start"):
        build_plant_fmu(3, tmp_path / "bad.fmu", q_start=[0.0, 0.0])
    with pytest.raises(ParameterError, match="unknown plant parameters"):
        build_plant_fmu(3, tmp_path / "bad.fmu", mass=[1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match=">= 2"):
        build_plant_fmu(1, tmp_path / "bad.fmu")
    assert not (tmp_path / "bad.fmu").exists()
