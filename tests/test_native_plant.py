"""The native (C) plant FMU against the pythonfmu plant FMU (issue 14), loaded as users load them.

The native FMU is built the way a user builds it (``python -m plant_fmu build --native`` in a subprocess);
both FMUs run through fmpy in fresh interpreters that never imported the project (tests/fmu_driver.py), and
through ``ga-walker run`` with the plant swapped in the configuration.  The reference is always the
pythonfmu plant, which tests/test_plant_fmu*.py check against independent derivations (DOP853 integrals,
energy conservation, Newton--Euler forces).

Tolerances: pinned, the C code performs the Python plant's floating-point operations in the same order with
the same libm, so the outputs agree **bit for bit** (asserted for the angles; the one exception is the ground
force at the start time, computed by LAPACK in numpy and by the generated Cholesky factorization here:
~1e-14 N).  Walking, the impact's linear solve and a few numpy sums and dot products round differently
(~1 ulp at each heel strike), and the limit cycle is stable, so the trajectories agree to ~1e-13 rad over
20 steps; the requirement (issue 14) is 1e-12 rad.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.util import read_csv

from fmu_driver import COMMON_PRELUDE, fmusim_runs, run_fmpy, run_fmusim, run_script
from orchestrator.builtin import builtin_fmu

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                reason="no C compiler")

ROOT = Path(__file__).resolve().parents[1]
ATOL_RAD = 1e-12      # issue 14: the native plant equals the pythonfmu plant to 1e-12 rad


def _build_native(n, out):
    p = subprocess.run([sys.executable, "-m", "plant_fmu", "build", "--links", str(n), "--native", "--output",
                        str(out)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == str(out)
    return out


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("native")
    return {"c4": _build_native(4, d / "native4.fmu"), "c2": _build_native(2, d / "native2.fmu"),
            "py4": builtin_fmu("plant", 4), "py2": builtin_fmu("plant", 2)}


# ------------------------------------------------------------------------------------------ the archive

def test_model_description_is_the_python_plants_with_a_native_binary(fmus):
    for n in (2, 4):
        a, b = read_model_description(str(fmus[f"py{n}"])), read_model_description(str(fmus[f"c{n}"]))
        key = lambda v: (v.name, v.valueReference, v.type, v.causality, v.variability, v.initial, v.unit,
                         v.description, v.start)
        assert [key(v) for v in a.modelVariables] == [key(v) for v in b.modelVariables]
        dep = lambda us: [(u.variable.name, [d.name for d in u.dependencies]) for u in us]
        assert dep(a.outputs) == dep(b.outputs) and dep(a.initialUnknowns) == dep(b.initialUnknowns)
        assert [(u.name, u.baseUnit.kg, u.baseUnit.m, u.baseUnit.s, u.baseUnit.rad) for u in a.unitDefinitions] == \
               [(u.name, u.baseUnit.kg, u.baseUnit.m, u.baseUnit.s, u.baseUnit.rad) for u in b.unitDefinitions]
        assert (a.defaultExperiment.stopTime, a.defaultExperiment.stepSize) == \
               (b.defaultExperiment.stopTime, b.defaultExperiment.stepSize)
        assert a.modelName == b.modelName and a.guid != b.guid
        cs = b.coSimulation
        assert cs.modelIdentifier == "PlantNative" and cs.needsExecutionTool is False
        assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate and cs.canHandleVariableCommunicationStepSize
        assert b.buildConfigurations[0].sourceFileSets[0].sourceFiles == ["plant_native.c"]


def test_validation_is_clean_and_the_binary_needs_no_python(fmus, tmp_path):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmus["c4"])) == []
    with zipfile.ZipFile(fmus["c4"]) as zf:
        names = zf.namelist()
        zf.extractall(tmp_path)
    assert "binaries/linux64/PlantNative.so" in names and not any(n.startswith("resources/") for n in names)
    for f in ("plant_native.c", "plant_config.h", "plant_gen.h", "fmi2Functions.h", "fmi2FunctionTypes.h",
              "fmi2TypesPlatform.h", "fmi2_LICENSE.txt"):
        assert f"sources/{f}" in names, f
    so = str(tmp_path / "binaries" / "linux64" / "PlantNative.so")
    if not (shutil.which("readelf") and shutil.which("nm")):
        pytest.skip("binutils (readelf, nm) not installed")
    needed = subprocess.run(["readelf", "-d", so], capture_output=True, text=True).stdout
    assert "python" not in needed.lower() and "libm.so" in needed
    undefined = subprocess.run(["nm", "-D", "--undefined-only", so], capture_output=True, text=True).stdout.split()
    assert not [s for s in undefined if s.startswith(("Py", "_Py"))]


def test_no_c_compiler_is_a_clear_error(tmp_path):
    empty = tmp_path / "bin"
    empty.mkdir()
    env = dict(os.environ, PATH=str(empty), CC="")
    p = subprocess.run([sys.executable, "-m", "plant_fmu", "build", "--links", "2", "--native", "--output",
                        str(tmp_path / "x.fmu")], capture_output=True, text=True, env=env, timeout=300, cwd=ROOT)
    assert p.returncode == 1
    assert "no C compiler found" in p.stderr and "apt-get install gcc" in p.stderr, p.stderr
    assert not (tmp_path / "x.fmu").exists()


def test_the_source_fmu_compiles_with_plain_flags_and_runs_alike(fmus, tmp_path):
    """A tool on another platform compiles sources/ (the SourceFiles of the model description) with its own
    flags: plain `gcc -shared -fPIC -O2` on the listed file gives a binary that runs bit for bit alike."""
    cc = shutil.which("gcc") or shutil.which("cc")
    d = tmp_path / "src"
    with zipfile.ZipFile(fmus["c4"]) as zf:
        zf.extractall(d)
    so = d / "binaries" / "linux64" / "PlantNative.so"
    so.unlink()
    p = subprocess.run([cc, "-shared", "-fPIC", "-O2", "-I", str(d / "sources"), str(d / "sources" / "plant_native.c"),
                        "-o", str(so), "-lm"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    rebuilt = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as zf:
        for f in sorted(d.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(d).as_posix())
    res = run_script(COMMON_PRELUDE, f"""
        out = []
        for path in ({str(fmus["c4"])!r}, {str(rebuilt)!r}):
            p = Inst(path, "p")
            rows = []
            for k in range(200):
                p.set({{"tau[2]": math.sin(k * 0.05), "tau[3]": 2.0, "tau[4]": -1.0}})
                p.do_step(1e-3)
                rows.append(p.get(p.names("q", "qd", "energy")))
            out.append(rows)
        done(out)
    """, tmp_path, 300)
    assert res[0] == res[1]


# ------------------------------------------------------------------------------------------ the numbers

COMPARE = COMMON_PRELUDE + r'''
def run_both(paths, params, steps, h_of_k, tau_of_k, n):
    outs = []
    for path in paths:
        p = Inst(path, "plant", params=params)
        names = p.names("q", "qd", "x", "y", "energy", "grf_x", "grf_y", "friction_ratio")
        rows, status = [p.get(names)], None
        for k in range(steps):
            p.set({f"tau[{i}]": v for i, v in zip(range(2, n + 1), tau_of_k(k))})
            try:
                p.do_step(h_of_k(k))
            except Exception as e:
                status = str(e)
                break
            rows.append(p.get(names))
        outs.append({"rows": rows, "status": status, "msgs": p.msgs, "names": names})
    return outs
'''


def test_pinned_with_other_parameters_and_variable_steps(fmus, tmp_path):
    """Non-dyadic parameters (rounded products everywhere), random torques, variable step sizes, 400 steps: the
    same numbers as the pythonfmu plant (angles bit for bit), the same contact warning text."""
    rng = np.random.default_rng(14)
    params = {}
    for i in range(1, 5):
        params.update({f"m[{i}]": float(rng.uniform(1, 5)), f"l[{i}]": float(rng.uniform(0.3, 0.7)),
                       f"J[{i}]": float(rng.uniform(0.01, 0.1)), f"q_start[{i}]": float(rng.uniform(-0.5, 0.5)),
                       f"qd_start[{i}]": float(rng.uniform(-1, 1))})
        params[f"lc[{i}]"] = params[f"l[{i}]"] * float(rng.uniform(0.2, 0.8))
    params.update({"g": 9.81, "tol": 1e-9, "max_substep": 2.5e-3, "mu": 0.3})
    taus = rng.uniform(-8, 8, (400, 3)).tolist()
    hs = rng.uniform(2e-4, 6e-3, 400).tolist()
    res = run_script(COMPARE, f"""
        taus, hs = {taus!r}, {hs!r}
        done(run_both([{str(fmus["py4"])!r}, {str(fmus["c4"])!r}], {params!r}, 400, lambda k: hs[k],
                      lambda k: taus[k], 4))
    """, tmp_path, 600)
    py, c = res
    assert py["status"] is None and c["status"] is None, (py["status"], c["status"])
    a, b = np.array(py["rows"]), np.array(c["rows"])
    assert a.shape == b.shape == (401, 4 * 4 + 4)
    np.testing.assert_array_equal(a[:, :8], b[:, :8])                 # q, qd bit for bit
    np.testing.assert_allclose(b[1:], a[1:], rtol=0, atol=1e-12)      # link ends, energy, mean ground force
    np.testing.assert_allclose(b[0], a[0], rtol=1e-13, atol=1e-12)    # the start: LAPACK vs Cholesky
    warn = lambda r: [m[2] for m in r["msgs"] if m[0] == 1]
    assert warn(py) and warn(py) == warn(c)                           # the slip warning, the same text


def test_refusals_give_the_python_plants_messages(fmus, tmp_path):
    res = run_script(COMMON_PRELUDE, f"""
        out = []
        for path in ({str(fmus["py4"])!r}, {str(fmus["c4"])!r}):
            p = Inst(path, "plant", start=False)
            p.fmu.setupExperiment(startTime=0.0)
            p.fmu.enterInitializationMode()
            p.set({{"m[2]": -1.0}})
            try:
                p.fmu.exitInitializationMode(); init = "ok"
            except Exception as e:
                init = "refused"
            q = Inst(path, "q")
            q.do_step(0.005)
            q.set({{"tau[3]": nan}})
            try:
                q.do_step(1e-3); step = "ok"
            except Exception as e:
                step = "refused"
            q.set({{"tau[3]": 0.0}})
            q.do_step(1e-3)                       # usable after the refusal, the state kept
            try:
                q.set({{"m[1]": 3.0}}); fixed = "ok"
            except Exception:
                fixed = "refused"
            out.append([init, step, fixed, q.get(q.names("q")), [m[2] for m in p.msgs + q.msgs if m[0] >= 3]])
        done(out)
    """, tmp_path, 300)
    py, c = res
    assert py[:2] == c[:2] == ["refused", "refused"] and c[2] == "refused"
    assert py[3] == c[3]
    for text in ("invalid parameter at initialization: m[2] = -1.0 kg (mass of link 2) must be > 0",
                 "input tau[3] = nan N.m is not finite at t = 0.005 s; step refused, state kept",
                 "parameter m[1] is fixed: it cannot be set after initialization"):
        assert text in py[4] and text in c[4], (text, py[4], c[4])


def test_walking_state_save_restore_and_a_fall(fmus, tmp_path):
    """Walking (the passive compass gait near its limit cycle): heel strikes at the same times as the pythonfmu
    plant; get/set and serialize/deserialize of the FMU state reproduce the rest of the run bit for bit;
    a fall is refused with the Python plant's message, the state kept."""
    compass = {"walking": True, "slope": 0.0525, "m_hip": 10.0, "m[1]": 5.0, "m[2]": 5.0, "l[1]": 1.0,
               "l[2]": 1.0, "lc[1]": 0.5, "lc[2]": 0.5, "J[1]": 0.0, "J[2]": 0.0,
               "q_start[1]": 0.21877461798032186, "q_start[2]": 2.599043417629149,
               "qd_start[1]": -1.0928668105801007, "qd_start[2]": 0.7167322170493268}
    fall = dict(compass, **{"q_start[1]": 0.3, "q_start[2]": math.pi - 0.6, "qd_start[1]": 0.5,
                            "qd_start[2]": 0.0})
    res = run_script(COMMON_PRELUDE, f"""
        from fmpy.fmi2 import FMU2Slave
        out = {{}}
        for key, path in (("py", {str(fmus["py2"])!r}), ("c", {str(fmus["c2"])!r})):
            p = Inst(path, "walker", params={compass!r})
            def run(k):
                rows = []
                for _ in range(k):
                    p.do_step(0.01)
                    rows.append(p.get(p.names("q", "qd", "x", "y") + ["energy", "t_impact"])
                                + list(p.fmu.getInteger([p.vr["steps"], p.vr["scuffs"]])))
                return rows
            first = run(150)
            state = p.fmu.getFMUstate()
            blob = p.fmu.serializeFMUstate(state)
            t_save = p.t
            rest = run(150)
            p.fmu.setFMUstate(state); p.t = t_save
            again = run(150)
            r = Inst(path, "restored", params={compass!r})
            r.fmu.setFMUstate(r.fmu.deSerializeFMUstate(blob)); r.t = t_save
            p, keep = r, p
            restored = run(150)
            p = keep
            f = Inst(path, "faller", params={fall!r})
            status = None
            for k in range(400):
                last = f.get(f.names("q", "qd"))
                try:
                    f.do_step(0.01)
                except Exception as e:
                    status = "refused"; break
            out[key] = {{"rows": first + rest, "again": again == rest, "restored": restored == rest,
                        "fall": [status, last == f.get(f.names("q", "qd")),
                                 [m[2] for m in f.msgs if m[0] >= 3]]}}
        done(out)
    """, tmp_path, 600)
    py, c = res["py"], res["c"]
    assert c["again"] and c["restored"] and py["again"] and py["restored"]
    a, b = np.array(py["rows"]), np.array(c["rows"])
    assert a[-1, -2] == b[-1, -2] >= 3                              # the same heel strikes (3 s: 4 steps)
    np.testing.assert_array_equal(a[:, -2:], b[:, -2:])             # steps, scuffs at every point
    np.testing.assert_allclose(b[:, :4], a[:, :4], rtol=0, atol=ATOL_RAD)   # q, qd
    np.testing.assert_allclose(b[:, 4:], a[:, 4:], rtol=0, atol=1e-11)     # x, y, energy, t_impact
    assert py["fall"][0] == c["fall"][0] == "refused" and c["fall"][1]
    msg = lambda r: [m.split(" at t = ")[0] for m in r["fall"][2]]
    assert msg(py) == msg(c) == ["the walker fell: the hip (chain joint 2) reached the ground"]


def test_held_torques_through_a_heel_strike_and_the_post_impact_state_match(fmus, tmp_path):
    """The compass gait with a hip torque held over 10 ms steps, so that heel strikes fall inside steps: the
    native plant relabels the held torque with the state as the Python plant does (tau'_2 = -tau_2), and latches
    the same exact post-impact state q_plus, qd_plus."""
    compass = {"walking": True, "slope": 0.0525, "m_hip": 10.0, "m[1]": 5.0, "m[2]": 5.0, "l[1]": 1.0,
               "l[2]": 1.0, "lc[1]": 0.5, "lc[2]": 0.5, "J[1]": 0.0, "J[2]": 0.0,
               "q_start[1]": 0.21877461798032186, "q_start[2]": 2.599043417629149,
               "qd_start[1]": -1.0928668105801007, "qd_start[2]": 0.7167322170493268}
    res = run_script(COMMON_PRELUDE, f"""
        out = {{}}
        for key, path in (("py", {str(fmus["py2"])!r}), ("c", {str(fmus["c2"])!r})):
            p = Inst(path, "walker", params={compass!r})
            rows = []
            for k in range(200):
                p.set({{"tau[2]": 0.8}})
                p.do_step(0.01)
                rows.append(p.get(p.names("q", "qd", "q_plus", "qd_plus"))
                            + [p.get(["t_impact"])[0]] + list(p.fmu.getInteger([p.vr["steps"]])))
            out[key] = rows
        done(out)
    """, tmp_path, 600)
    a, b = np.array(res["py"]), np.array(res["c"])
    assert a[-1, -1] == b[-1, -1] >= 2
    np.testing.assert_array_equal(a[:, -1], b[:, -1])
    np.testing.assert_allclose(b[:, :8], a[:, :8], rtol=0, atol=ATOL_RAD)      # q, qd, q_plus, qd_plus
    np.testing.assert_allclose(b[:, 8], a[:, 8], rtol=0, atol=1e-11)           # t_impact
    # q_plus is the state after the heel strike, not the sampled state at the next point
    k = int(np.nonzero(np.diff(a[:, -1]) > 0)[0][0]) + 1
    assert np.max(np.abs(a[k, 4:6] - a[k, 0:2])) > 1e-4


def test_a_push_and_terrain_match_the_python_plant(fmus, tmp_path):
    """The push at the hip (F_ext_x, F_ext_y) and the terrain (terrain_heights, terrain_spread, terrain_seed), native
    against pythonfmu. Pinned, random torques and pushes over variable steps: q, qd bit for bit (the same generated
    code with the push). Walking, the compass gait on a given list and then seeded random footholds, pushed across
    heel strikes: the same heel strikes, the footholds' heights bit for bit (the same SplitMix64), the state to
    1e-12 rad; a bad terrain parameter refused with the same message."""
    rng = np.random.default_rng(41)
    taus = rng.uniform(-5, 5, (300, 3)).tolist()
    pushes = [(float(fx), float(fy)) if k % 3 else (0.0, 0.0)
              for k, (fx, fy) in enumerate(rng.uniform(-40, 40, (300, 2)))]
    hs = rng.uniform(3e-4, 4e-3, 300).tolist()
    compass = {"walking": True, "slope": 0.0525, "m_hip": 10.0, "m[1]": 5.0, "m[2]": 5.0, "l[1]": 1.0,
               "l[2]": 1.0, "lc[1]": 0.5, "lc[2]": 0.5, "J[1]": 0.0, "J[2]": 0.0,
               "q_start[1]": 0.21877461798032186, "q_start[2]": 2.599043417629149,
               "qd_start[1]": -1.0928668105801007, "qd_start[2]": 0.7167322170493268,
               "terrain_heights": "0.003, -0.002", "terrain_spread": 0.002, "terrain_seed": 77}
    res = run_script(COMMON_PRELUDE, f"""
        taus, pushes, hs = {taus!r}, {pushes!r}, {hs!r}
        out = {{}}
        for key, n, path in (("py4", 4, {str(fmus["py4"])!r}), ("c4", 4, {str(fmus["c4"])!r})):
            p = Inst(path, "pinned", params={{"contact_check": 0}})
            rows = []
            for k in range(300):
                p.set({{"tau[2]": taus[k][0], "tau[3]": taus[k][1], "tau[4]": taus[k][2],
                       "F_ext_x": pushes[k][0], "F_ext_y": pushes[k][1]}})
                p.do_step(hs[k])
                rows.append(p.get(p.names("q", "qd", "grf_x", "grf_y", "energy")))
            out[key] = rows
        for key, path in (("py2", {str(fmus["py2"])!r}), ("c2", {str(fmus["c2"])!r})):
            p = Inst(path, "walker", params={compass!r})
            rows, status = [], None
            for k in range(250):
                p.set({{"F_ext_x": 4.0 if 60 <= k < 90 else 0.0, "F_ext_y": -2.0 if 60 <= k < 90 else 0.0}})
                try:
                    p.do_step(0.01)
                except Exception:
                    status = [m[2] for m in p.msgs if m[0] >= 3]
                    break
                rows.append(p.get(p.names("q", "qd") + ["stance_x", "stance_y", "t_impact", "grf_x", "grf_y",
                                                        "ground_height", "ground_height_next"])
                            + list(p.fmu.getInteger([p.vr["steps"], p.vr["scuffs"]])))
            out[key] = {{"rows": rows, "status": status}}
            b = Inst(path, "bad", start=False)
            try:
                b.init(dict({compass!r}, terrain_heights="0.01 0.02x"))
            except Exception:
                pass
            out[key]["refused"] = [m[2] for m in b.msgs if m[0] >= 3]
        done(out)
    """, tmp_path, 600)
    a, b = np.array(res["py4"]), np.array(res["c4"])
    np.testing.assert_array_equal(a[:, :8], b[:, :8])                  # q, qd bit for bit with pushes
    np.testing.assert_allclose(b[:, 8:], a[:, 8:], rtol=0, atol=1e-9)   # grf (incl. the push), energy
    py, c = res["py2"], res["c2"]
    assert py["status"] == c["status"]
    a, b = np.array(py["rows"]), np.array(c["rows"])
    assert a.shape == b.shape and a[-1, -2] == b[-1, -2] >= 3, (a.shape, b.shape)
    np.testing.assert_array_equal(a[:, -2:], b[:, -2:])                 # steps, scuffs
    np.testing.assert_array_equal(a[:, 9:11], b[:, 9:11])               # ground_height(_next): the same doubles
    assert len(set(a[:, 9].tolist())) >= 3                              # the list and the random footholds met
    np.testing.assert_allclose(b[:, :4], a[:, :4], rtol=0, atol=ATOL_RAD)
    np.testing.assert_allclose(b[:, 4:9], a[:, 4:9], rtol=0, atol=1e-10)
    assert py["refused"] == c["refused"] and \
        "invalid parameter at initialization: terrain_heights: entry 2 '0.02x' is not a number" in c["refused"][0]


# ------------------------------------------------------------------------------------------ in the orchestrator

def _run(args, cwd):
    p = subprocess.run([sys.executable, "-m", "orchestrator", "run", *map(str, args), "-q", "--no-plots"],
                       capture_output=True, text=True, timeout=900, cwd=cwd)
    return p


def _swap_plant(config_text: str, fmu: Path) -> str:
    """The configuration with its builtin plant replaced by an FMU file (the README's swap recipe)."""
    import re
    out, n = re.subn(r'\[components\.plant\]\nbuiltin = "plant"\nlinks = \d+',
                     f'[components.plant]\nfmu = "{fmu}"\nrole = "plant"', config_text)
    assert n == 1
    return out


@pytest.mark.slow
@pytest.mark.parametrize("case", ["default", "passive_walking"])
def test_orchestrator_runs_the_system_with_the_native_plant_swapped_in(case, fmus, tmp_path):
    """`ga-walker run` (the default scenario: the controller FMU driving the plant; and
    examples/passive_compass_gait.toml) with the plant's FMU path swapped for the native plant: the same
    results.csv as with the pythonfmu plant, to 1e-12 rad (the default run: the angles bit for bit)."""
    if case == "default":
        src, n = ROOT / "orchestrator" / "default_system.toml", 4
    else:
        src, n = ROOT / "examples" / "passive_compass_gait.toml", 2
    cfg = tmp_path / "native.toml"
    cfg.write_text(_swap_plant(src.read_text(), fmus[f"c{n}"]))
    ref = _run([src, "--out", tmp_path / "py"], tmp_path)
    nat = _run([cfg, "--out", tmp_path / "c"], tmp_path)
    assert ref.returncode == 0 and nat.returncode == 0, (ref.stderr[-2000:], nat.stderr[-2000:])
    a, b = read_csv(str(tmp_path / "py" / "results.csv")), read_csv(str(tmp_path / "c" / "results.csv"))
    assert a.dtype.names == b.dtype.names and len(a) == len(b) > 100
    angles = [c for c in a.dtype.names if c.split("[")[0] in ("q", "qd")]
    assert len(angles) == 2 * n
    worst = max(float(np.max(np.abs(a[c] - b[c]))) for c in angles)
    assert worst <= ATOL_RAD, worst
    if case == "default":
        assert worst == 0.0
        for c in a.dtype.names:          # the controller's outputs too: it saw the same plant
            np.testing.assert_allclose(b[c], a[c], rtol=0, atol=1e-9 if c.startswith(("grf", "friction")) else 0)
    else:
        assert a["steps"][-1] == b["steps"][-1] == 20
    sa = json.loads((tmp_path / "py" / "summary.json").read_text())
    sb = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert sa["status"] == sb["status"] == 0


def test_ga_walker_build_native(tmp_path):
    """`ga-walker build --native` writes the native plant (odd N too) next to the pythonfmu controller."""
    p = subprocess.run([sys.executable, "-m", "orchestrator", "build", "--native", "--only", "plant", "--links", "3",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    fmu = tmp_path / "plant_native_3links.fmu"
    assert p.stdout.strip() == f"built {fmu}"
    md = read_model_description(str(fmu))
    assert md.coSimulation.modelIdentifier == "PlantNative" and md.modelName == "ga_walker_plant_3link"


# ------------------------------------------------------------------------------------------ fmusim

def _tool(rel: str, exe: str):
    """A native FMI tool: ``$FMI_TOOLS/install/<rel>`` if FMI_TOOLS is set and it exists, else ``exe`` on PATH."""
    root = os.environ.get("FMI_TOOLS")
    if root and os.access(Path(root) / "install" / rel, os.X_OK):
        return str(Path(root) / "install" / rel)
    return shutil.which(exe)


FMUSIM = _tool("fmusim/fmusim", "fmusim")


_NOT_FOUND = ("not found: set FMI_TOOLS to the folder it was built into ($FMI_TOOLS/install/fmusim/fmusim) or put it "
              "on PATH (docs/fmi_other_tools.md)")


@pytest.mark.skipif(FMUSIM is None, reason="fmusim " + _NOT_FOUND)
def test_fmusim_runs_the_native_plant_with_no_environment(fmus, tmp_path):
    """fmusim (Reference FMUs) started with PATH alone, 20 runs of 0.1 s at 1 ms: every run exits 0 with only [OK]
    messages and the same results, which are fmpy's run of the same FMU to 1e-12 (relative to max(1, |x|)). The
    inputs at their start values (zero torque, no push) on the pinned chain: it starts at q_start, qd_start, its
    energy stays constant (a passive chain) and no impact happens. A refused parameter exits nonzero with the
    FMU's error in the log."""
    fmu = fmus["c4"]
    md = read_model_description(str(fmu))
    start = {v.name: float(v.start) for v in md.modelVariables if v.start is not None and v.type == "Real"}
    walking = next(v for v in md.modelVariables if v.name == "walking")
    assert str(walking.start).lower() in ("false", "0")    # pinned by default: no ground, no impact
    res, log = fmusim_runs(FMUSIM, fmu, tmp_path, runs=20)
    assert "plant FMU n = 4, native build" in log[0], log
    for i in range(1, 5):
        assert res[f"q[{i}]"][0] == start[f"q_start[{i}]"] and res[f"qd[{i}]"][0] == start[f"qd_start[{i}]"]
    assert float(np.ptp(res["q[1]"])) > 1e-2          # it moves: the falling chain, not a frozen state
    drift = float(np.max(np.abs(res["energy"] - res["energy"][0])))
    assert drift <= 1e-9 * res["energy"][0] and not res["steps"].any()
    ref = read_csv(str(run_fmpy(fmu, tmp_path)))
    d = max(float(np.max(np.abs(res[n] - ref[n]) / np.maximum(1.0, np.abs(ref[n])))) for n in ref.dtype.names)
    print(f"fmusim, native plant: 20 of 20 runs exit 0, only [OK] in the log; energy drift {drift:.1e} J; "
          f"vs fmpy: max |d|/max(1, |x|) = {d:.1e}")
    assert d <= 1e-12
    code, out, log, _ = run_fmusim(FMUSIM, fmu, tmp_path, "--start-value", "m[1]", "-1", tag="refused")
    assert code != 0 and "[Error] invalid parameter at initialization: m[1] = -1.0 kg" in "\n".join(log), \
        (code, out, log)
