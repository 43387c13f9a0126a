"""Cost of one forward-dynamics evaluation and of one 1 ms plant step for n = 2, 4, 10.

Run: python benchmarks/bench_mechanics.py
Prints medians over several repetitions (machines are shared and noisy: compare ratios).
"""
from __future__ import annotations

import platform
import statistics
import time

import numpy as np

from plant_fmu.integrate import step
from plant_fmu.mechanics import LinkChain


def median_time(fn, number, repeat=7):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - t0) / number)
    return statistics.median(times)


def main():
    print(f"machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()}")
    print(f"{'n':>3} {'forward dynamics [us]':>22} {'validated API [us]':>19} {'generated [us]':>15} "
          f"{'1 ms step [us]':>15}")
    base = None
    for n in (2, 4, 10):
        chain = LinkChain.default(n)
        rng = np.random.default_rng(0)
        q, qd, tau = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n - 1)
        fast = median_time(lambda: chain._forward_dynamics(q, qd, tau), 2000)
        public = median_time(lambda: chain.forward_dynamics(q, qd, tau), 2000)
        f = chain._state_derivative
        x, u = list(q) + list(qd), [0.0] + list(tau)
        gen = median_time(lambda: f(x, u), 5000)
        stp = median_time(lambda: step(chain, q, qd, tau, 1e-3), 200)
        print(f"{n:>3} {fast * 1e6:>22.1f} {public * 1e6:>19.1f} {gen * 1e6:>15.1f} {stp * 1e6:>15.1f}")
        if n == 4:
            base = (fast, gen, stp)
    print(f"ratio n=10 / n=4, forward dynamics (numpy): {fast / base[0]:.2f}")
    print(f"ratio n=10 / n=4, generated state derivative: {gen / base[1]:.2f}")
    print(f"ratio n=10 / n=4, 1 ms plant step: {stp / base[2]:.2f}")


if __name__ == "__main__":
    main()
