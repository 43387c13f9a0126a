"""Designed 4-link gaits from 0.4 to 1.2 m/s: the cost of transport and the peak torque against the speed
(docs/gait_design.md, "Speed"; the picture docs/gait_speed.png).

    python benchmarks/gait_speed_sweep.py [--speeds 0.4,0.5,...] [--out docs/gait_speed.png] [--no-cache]

Each speed is designed by :func:`controller_fmu.gait_design.design_gait` (the cache serves the ones designed
before); the figures are the design's (its fine-grid profile, the hybrid zero dynamics at the fixed point).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--speeds", default="0.4,0.5,0.6,0.7,0.8,0.9,1.0,1.1,1.2")
    ap.add_argument("--out", default=str(ROOT / "docs" / "gait_speed.png"))
    ap.add_argument("--json", default=None, help="also write the table here")
    ap.add_argument("--no-cache", action="store_true")
    args = ap.parse_args(argv)
    from controller_fmu.gait_design import design_gait

    rows = []
    for v in [float(x) for x in args.speeds.split(",")]:
        t = time.perf_counter()
        d = design_gait(n=4, speed=v, cache=not args.no_cache)
        f = d.figures
        row = {"speed": v, "status": d.status, "message": d.message, "design_time": d.elapsed,
               "cost_of_transport": f.get("cost_of_transport"), "peak_torque": f.get("peak_torque"),
               "step_period": f.get("step_period"), "step_length": f.get("step_length"),
               "binding": d.binding, "violations": d.violations}
        rows.append(row)
        print(f"{v:4.2f} m/s: status {d.status}, CoT {row['cost_of_transport'] and round(row['cost_of_transport'], 4)}, "
              f"peak {row['peak_torque'] and round(row['peak_torque'], 1)} N m, step {row['step_length'] and round(row['step_length'], 3)} m "
              f"in {row['step_period'] and round(row['step_period'], 3)} s, binding {', '.join(d.binding)}"
              f"{'; ' + '; '.join(d.violations.values()) if d.violations else ''} "
              f"({time.perf_counter() - t:.1f} s)", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ok = [r for r in rows if r["cost_of_transport"] is not None]
    v = [r["speed"] for r in ok]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    good = [r["status"] == 0 for r in ok]
    for ax, key, label in ((a1, "cost_of_transport", "cost of transport (joint work / M g d)"),
                           (a2, "peak_torque", "peak torque [N m]")):
        y = [r[key] for r in ok]
        ax.plot(v, y, "-", color="0.6", zorder=1)
        ax.scatter([a for a, g in zip(v, good) if g], [b for b, g in zip(y, good) if g], color="C0", zorder=2,
                   label="every limit met")
        bad = [(a, b) for a, b, g in zip(v, y, good) if not g]
        if bad:
            ax.scatter(*zip(*bad), color="C3", marker="x", zorder=2, label="best point, a limit broken")
        ax.set_xlabel("speed [m/s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    a2.axhline(60.0, color="C3", lw=1, ls="--", label="tau_max 60 N m")
    a2.axhline(54.0, color="C1", lw=1, ls=":", label="design limit 0.9 tau_max")
    a1.legend(loc="upper left", fontsize=8)
    a2.legend(loc="lower right", fontsize=8)
    fig.suptitle("Designed 4-link gaits on flat ground (clearance 2 cm, mu 0.6, the default walker)")
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
