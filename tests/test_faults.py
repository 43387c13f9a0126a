"""Faults and load: FMU state, reset, several instances and versions in one process, a soak,
deterministic reruns.

The closed loop is the plain Gauss-Seidel loop of the default scenario (controller first:
q_ref(0) + perturbation -> plant start; then at each t_k: plant outputs -> controller inputs ->
tau -> plant; both step), written against fmpy in a fresh interpreter that has not imported the
project. "Identical" means bitwise: lists of Python floats compared with ``==``.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from orchestrator.builtin import builder_available

PY = sys.executable
REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not (builder_available("plant") and builder_available("controller")),
                                reason="the builtin FMU builders do not exist yet")


@pytest.fixture(scope="module")
def fmus(builtin_fmus):
    return {"plant": builtin_fmus["plant", 4], "controller": builtin_fmus["controller", 4]}


LOOP = textwrap.dedent(r'''
    import gc, json, sys
    import fmpy
    from fmpy.fmi2 import FMU2Slave
    PERT = [0.005, 0.005, -0.005, 0.005]
    H = 1e-3

    class FMU:
        def __init__(self, path, name):
            self.md = fmpy.read_model_description(path)
            self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
            self.f = FMU2Slave(guid=self.md.guid, unzipDirectory=fmpy.extract(path),
                               modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
            self.f.instantiate()
        def refs(self, names):
            return [self.vr[n] for n in names]

    Q = [f"q[{i}]" for i in range(1, 5)] + [f"qd[{i}]" for i in range(1, 5)]
    REF = [f"q_ref[{i}]" for i in range(1, 5)] + [f"qd_ref[{i}]" for i in range(1, 5)]
    START = [f"q_start[{i}]" for i in range(1, 5)] + [f"qd_start[{i}]" for i in range(1, 5)]
    TAU = [f"tau[{i}]" for i in range(2, 5)]

    class Loop:
        """Controller + plant, initialized by the orchestrator's sequence."""
        def __init__(self, cpath, ppath, name="", scale=1.0, cparams=None):
            self.c, self.p = FMU(cpath, "controller" + name), FMU(ppath, "plant" + name)
            self.scale, self.cparams = scale, dict(cparams or {})
            self.start()
        def start(self):
            c, p = self.c, self.p
            c.f.setupExperiment(startTime=0.0); p.f.setupExperiment(startTime=0.0)
            for k, v in self.cparams.items():
                c.f.setReal([c.vr[k]], [v])
            c.f.enterInitializationMode(); c.f.exitInitializationMode()
            x0 = c.f.getReal(c.refs(REF))
            x0 = [x + self.scale * d for x, d in zip(x0, PERT + [0.0] * 4)]
            p.f.setReal(p.refs(START), x0)
            p.f.enterInitializationMode(); p.f.exitInitializationMode()
            self.k = 0
            self._q, self._cq, self._tau, self._ptau = p.refs(Q), c.refs(Q), c.refs(TAU), p.refs(TAU)
        def step(self):
            """One communication step from t_k; returns q, qd at t_k and tau(t_k)."""
            c, p = self.c, self.p
            x = p.f.getReal(self._q)
            c.f.setReal(self._cq, x)
            tau = c.f.getReal(self._tau)
            p.f.setReal(self._ptau, tau)
            t = self.k * H
            p.f.doStep(t, H); c.f.doStep(t, H)
            self.k += 1
            return x + tau
        def run(self, n):
            return [self.step() for _ in range(n)]
        def state(self):
            return self.c.f.getFMUstate(), self.p.f.getFMUstate(), self.k
        def restore(self, st):
            self.c.f.setFMUstate(st[0]); self.p.f.setFMUstate(st[1]); self.k = st[2]
        def free(self):
            for x in (self.c, self.p):
                x.f.terminate(); x.f.freeInstance()

    def rss_kb():
        for line in open("/proc/self/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1])

    def done(obj):
        gc.collect()
        print("RESULT " + json.dumps(obj), flush=True)
''')


def drive(body: str, tmp_path: Path, timeout=900):
    script = tmp_path / "loop.py"
    script.write_text(LOOP + textwrap.dedent(body), encoding="utf-8")
    proc = subprocess.run([PY, str(script)], capture_output=True, text=True, timeout=timeout, cwd=tmp_path)
    assert proc.returncode == 0, f"exit {proc.returncode}:\n{proc.stderr[-3000:]}"
    return json.loads([ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")][-1][7:])


def test_state_save_restore_is_bitwise_for_both_fmus(fmus, tmp_path):
    """Save both FMUs at t = 0.2 s, run to 0.3 s, restore, rerun: identical (also via serialization)."""
    res = drive(f"""
        L = Loop({fmus['controller']!r}, {fmus['plant']!r})
        L.run(200)
        st = L.state()
        first = L.run(100)
        L.restore(st)
        again = L.run(100)
        # serialized: bytes -> a new state object -> restore
        sc = L.c.f.deSerializeFMUstate(L.c.f.serializeFMUstate(st[0]))
        sp = L.p.f.deSerializeFMUstate(L.p.f.serializeFMUstate(st[1]))
        L.restore((sc, sp, 200))
        third = L.run(100)
        # restoring a state saved in the middle of the step does not depend on what ran since
        L.restore(st)
        fourth = L.run(100)
        L.free()
        done([first, again, third, fourth])
    """, tmp_path)
    first, again, third, fourth = res
    assert len(first) == 100 and first[0] != first[-1]
    assert again == first and third == first and fourth == first


def test_reset_then_rerun_is_identical(fmus, tmp_path):
    res = drive(f"""
        L = Loop({fmus['controller']!r}, {fmus['plant']!r}, cparams={{"theta": 22.0}})
        first = L.run(150)
        L.c.f.reset(); L.p.f.reset()
        L.start()
        again = L.run(150)
        L.free()
        done([first, again])
    """, tmp_path)
    assert res[0] == res[1]
    assert res[0][0][:4] != res[0][-1][:4]


def test_two_instances_of_each_fmu_in_one_process(fmus, tmp_path):
    """Two closed loops (perturbation x1 and x2), stepped alternately in one process, each equal to
    the same loop alone in its own process."""
    alone = [drive(f"""
        L = Loop({fmus['controller']!r}, {fmus['plant']!r}, scale={s})
        done(L.run(120))
    """, tmp_path) for s in (1.0, 2.0)]
    both = drive(f"""
        A = Loop({fmus['controller']!r}, {fmus['plant']!r}, name="_a", scale=1.0)
        B = Loop({fmus['controller']!r}, {fmus['plant']!r}, name="_b", scale=2.0)
        ra, rb = [], []
        for k in range(120):
            ra.append(A.step()); rb.append(B.step())
        A.free(); B.free()
        done([ra, rb])
    """, tmp_path)
    assert both[0] == alone[0] and both[1] == alone[1]
    assert alone[0] != alone[1]


def test_controller_fmus_from_different_versions_run_their_own_code(fmus, tmp_path):
    """A controller FMU built from a modified copy of the code (torque doubled) next to the current one."""
    alt = tmp_path / "alt"
    for pkg in ("controller_fmu", "plant_fmu"):
        shutil.copytree(REPO / pkg, alt / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    rt = alt / "controller_fmu" / "runtime.py"
    text = rt.read_text()
    marker = "            self._out = out\n"          # ControllerCore.outputs caches the law's result
    assert text.count(marker) == 1, "controller_fmu/runtime.py changed: update the marker of this test"
    rt.write_text(text.replace(marker, "            out = out._replace(tau=2.0 * out.tau)  # ALTERED\n" + marker))
    alt_fmu = tmp_path / "alt_controller4.fmu"
    proc = subprocess.run(
        [PY, "-c", "import sys, controller_fmu; from controller_fmu.build import build_controller_fmu; "
                   "assert controller_fmu.__file__.startswith(sys.argv[1]), controller_fmu.__file__; "
                   "build_controller_fmu(4, sys.argv[2])", str(alt), str(alt_fmu)],
        cwd=alt, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    res = drive(f"""
        cur, alt = FMU({fmus['controller']!r}, "cur"), FMU({str(alt_fmu)!r}, "alt")
        out = []
        for x in (cur, alt):
            x.f.setupExperiment(startTime=0.0); x.f.enterInitializationMode(); x.f.exitInitializationMode()
        x0 = cur.f.getReal(cur.refs(REF))
        x0 = [v + d for v, d in zip(x0, PERT + [0.0] * 4)]
        for k in range(5):
            for x in (cur, alt):
                x.f.setReal(x.refs(Q), x0)
            out.append([cur.f.getReal(cur.refs(TAU)), alt.f.getReal(alt.refs(TAU))])
            cur.f.doStep(k * H, H); alt.f.doStep(k * H, H)
        mods = sorted(m for m in sys.modules if m.startswith("_gaw_") and m.endswith("controller_fmu.runtime"))
        for x in (cur, alt):
            x.f.terminate(); x.f.freeInstance()
        done({{"tau": out, "modules": mods}})
    """, tmp_path)
    for tau_cur, tau_alt in res["tau"]:
        assert tau_alt == [2.0 * v for v in tau_cur] and tau_cur != tau_alt
    assert len(res["modules"]) == 2          # two bundled copies of the runtime, one per build


@pytest.mark.slow
def test_soak_100s_holding_posture_memory_does_not_grow(fmus, tmp_path):
    """100 s at h = 1 ms (100 000 steps), the controller holding its end-of-step posture after
    T = 0.5 s, no ground guard (the held robot swings around the pivot). Resident memory is
    sampled at 10 s (after warm-up), 55 s and 100 s; generous bound: < 16 MB growth."""
    res = drive(f"""
        L = Loop({fmus['controller']!r}, {fmus['plant']!r})
        rss, last = {{}}, None
        for k in range(1, 100001):
            last = L.step()
            if k in (1000, 10000, 55000, 100000):
                gc.collect(); rss[k] = rss_kb()
        qT = L.c.f.getReal(L.c.refs(REF))
        done({{"rss": rss, "last": last, "q_ref_T": qT, "k": L.k}})
    """, tmp_path, timeout=1800)
    rss = {int(k): v for k, v in res["rss"].items()}
    print(f"soak RSS [kB]: 1 s {rss[1000]}, 10 s {rss[10000]}, 55 s {rss[55000]}, 100 s {rss[100000]}; "
          f"growth 10 s -> 100 s = {rss[100000] - rss[10000]} kB")
    assert res["k"] == 100000
    assert rss[100000] - rss[10000] < 16 * 1024
    last, qT = res["last"], res["q_ref_T"]
    assert all(abs(v) < 1e6 for v in last)                 # finite, bounded
    # the actuated joints are held at the end-of-step posture (q_ref frozen at T)
    for i in (1, 2, 3):
        assert abs(last[i] - qT[i]) < 0.05, (i, last[i], qT[i])


def _cli_run(args, out):
    p = subprocess.run([PY, "-m", "orchestrator", "run", *args, "--out", str(out), "--no-plots", "-q"],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    return (out / "results.csv").read_bytes()


def test_reruns_are_deterministic(tmp_path):
    """Two runs of the default scenario write identical results.csv files (17 significant digits)."""
    a = _cli_run([], tmp_path / "a")
    b = _cli_run([], tmp_path / "b")
    assert a == b and len(a) > 100000


def test_libcosim_reruns_are_deterministic(tmp_path):
    """libcosim steps the FMUs in worker threads; two runs still write identical files."""
    pytest.importorskip("libcosimpy")
    outs = []
    for name in ("a", "b"):
        p = subprocess.run([PY, "-m", "orchestrator.libcosim_run", "--step", "5e-4", "--stop", "0.2", "--out",
                            str(tmp_path / name), "--no-plots", "-q"], capture_output=True, text=True, timeout=900)
        assert p.returncode == 0, p.stderr[-3000:]
        outs.append((tmp_path / name / "results.csv").read_bytes())
    assert outs[0] == outs[1]
