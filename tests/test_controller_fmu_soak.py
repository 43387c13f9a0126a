"""Soak (issue 5, "Faults and load"): 100 s of simulated time at h = 1 ms, the controller FMU
driving the plant FMU through fmpy in a fresh process, the step done after 0.5 s and the
controller holding its end-of-step posture for the remaining 99.5 s.

What is measured: the resident set size of the driver process (``VmRSS`` of
``/proc/self/status``) after 1 s, 10 s and 100 s of simulated time.  Bound (generous, so that
allocator noise cannot fail it, while a leak of even 100 bytes per step -- 10 MB over the run --
would): growth from 10 s to 100 s below 8 MB.  The posture hold is checked too: the actuated
joints stay within 1e-3 rad of ``q_ref(T)`` (the pivot is free, so the held chain rotates
about it like a rigid pendulum).  The run takes ~1.5 min on one core.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller_fmu.build import build_controller_fmu
from plant_fmu.build import build_plant_fmu

from test_controller_fmu import default_perturbation, run_driver


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/status"),
                    reason="needs /proc/self/status (Linux) for the memory measurement")
@pytest.mark.slow
def test_soak_100s_hold_memory_does_not_grow(tmp_path):
    c = build_controller_fmu(4, tmp_path / "c4.fmu")
    p = build_plant_fmu(4, tmp_path / "p4.fmu")
    res = run_driver(f"""
        def rss_kb():
            for line in open("/proc/self/status"):
                if line.startswith("VmRSS"):
                    return int(line.split()[1])
        c = Inst({str(c)!r}, "c")
        p = start_plant_from_reference(c, {str(p)!r}, {default_perturbation(4)!r})
        marks = []
        done_steps = 0
        for target in (1000, 10000, 100000):
            loop(c, p, target - done_steps - 1, record=False)
            c.do_step(1e-3); p.do_step(1e-3)
            done_steps = target
            marks.append([c.t, rss_kb()])
        x = p.get(p.names("q", "qd"))
        c.set(dict(zip(p.names("q", "qd"), x)))
        done([marks, x, ctrl_outputs(c)])
    """, tmp_path, timeout=1800)
    marks, x, out = res
    (t1, r1), (t10, r10), (t100, r100) = marks
    print(f"soak: VmRSS {r1} kB at t = {t1:.3f} s, {r10} kB at {t10:.3f} s, {r100} kB at "
          f"{t100:.3f} s (growth 10 s -> 100 s: {r100 - r10} kB)")
    assert abs(t100 - 100.0) < 1e-6
    assert r100 - r10 < 8 * 1024
    assert all(math.isfinite(v) for v in x + out)
    n = 4
    q_ref = np.array(out[-2 * n:-n])
    assert np.max(np.abs(np.array(x[1:n]) - q_ref[1:])) < 1e-3
