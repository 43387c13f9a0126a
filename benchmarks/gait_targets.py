"""The targets of the designed gaits (docs/gait_design.md, "Targets"): each row designed with
``ga-walker design-gait`` (or taken from the shipped gaits and the cache) and walked 20 steps through the two
FMUs with ``ga-walker walk DIR/gait.toml --steps 20`` at h = 1 ms; the table of what was measured against
``design.json``.

    python benchmarks/gait_targets.py [--rows 4-0.8,...] [--out DIR] [--no-cache]

Prints one line per row and writes ``DIR/targets.json``.  Designing every row anew takes a few minutes
(``--no-cache``); the figures of record are in docs/gait_design.md.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROWS = {  # name: (links, speed, slope)
    "4-0.5": (4, 0.5, 0.0), "4-0.8": (4, 0.8, 0.0), "4-1.1": (4, 1.1, 0.0),
    "4-0.8-down": (4, 0.8, 0.05), "4-0.8-up": (4, 0.8, -0.05),
    "2-0.6": (2, 0.6, 0.0), "6-0.8": (6, 0.8, 0.0),
}


def run(cmd, log):
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    log.write(f"$ {' '.join(cmd)}\n{p.stdout}{p.stderr}\n")
    return p.returncode, time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", default=",".join(ROWS), help="comma-separated rows (default: all)")
    ap.add_argument("--out", default="gait_targets", help="output folder")
    ap.add_argument("--no-cache", action="store_true", help="design every row anew")
    ap.add_argument("--steps", type=int, default=20)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = {}
    with open(out / "log.txt", "w") as log:
        for name in args.rows.split(","):
            n, v, slope = ROWS[name]
            d = out / name
            cmd = [sys.executable, "-m", "orchestrator", "design-gait", "--links", str(n), "--speed", str(v),
                   "--slope", str(slope), "--out", str(d / "design")] + (["--no-cache"] if args.no_cache else [])
            rc_d, t_d = run(cmd, log)
            if not (d / "design" / "gait.toml").is_file():
                print(f"{name}: no gait (design-gait exit {rc_d}; see {out / 'log.txt'})")
                table[name] = {"design_exit": rc_d}
                continue
            des = json.loads((d / "design" / "design.json").read_text())
            rc_w, t_w = run([sys.executable, "-m", "orchestrator", "walk", str(d / "design" / "gait.toml"),
                             "--steps", str(args.steps), "--out", str(d / "walk"), "--no-gif", "--quiet"], log)
            s = json.loads((d / "walk" / "summary.json").read_text())["summary"]
            steps = s.get("per_step") or []
            clear = [r["min_clearance"] for r in steps if r.get("min_clearance") is not None]
            row = {
                "design_exit": rc_d, "design_time": des.get("design_time"), "walk_exit": rc_w,
                "steps": s.get("steps"), "speed_designed": des.get("speed"),
                "speed_walked": s.get("steady_speed"), "period_designed": des.get("step_period"),
                "period_walked": s.get("steady_step_period"), "lambda_step_map": des.get("max_abs_eigenvalue"),
                "lambda_run": s.get("max_abs_eigenvalue"), "cot_designed": des.get("cost_of_transport"),
                "cot_walked": s.get("steady_cost_of_transport"), "peak_torque": s.get("peak_torque"),
                "friction": s.get("max_friction_ratio"), "min_grf_y": s.get("min_grf_y"), "scuffs": s.get("scuffs"),
                "min_clearance": min(clear) if clear else None,
                "min_clearance_from_step5": min(clear[4:]) if len(clear) > 4 else None,
                "knee_behind": s.get("max_knee_behind"), "binding": des.get("binding"),
                "hybrid_invariance_error": des.get("hybrid_invariance_error"), "wall_walk": t_w,
            }
            table[name] = row
            sp = row["speed_walked"]
            print(f"{name:>11}: speed {sp if sp is None else round(sp, 4)} m/s (designed {row['speed_designed']:.4g}), "
                  f"period {row['period_walked'] and round(row['period_walked'], 4)} s ({row['period_designed']:.4g}), "
                  f"|lambda| run {row['lambda_run'] and round(row['lambda_run'], 3)} map "
                  f"{row['lambda_step_map'] and round(row['lambda_step_map'], 3)}, CoT {row['cot_walked'] and round(row['cot_walked'], 4)}, "
                  f"peak {row['peak_torque'] and round(row['peak_torque'], 1)} N m, friction {row['friction'] and round(row['friction'], 3)}, "
                  f"clearance {row['min_clearance'] and round(1e3 * row['min_clearance'], 1)} mm "
                  f"(from step 5 {row['min_clearance_from_step5'] and round(1e3 * row['min_clearance_from_step5'], 1)}), "
                  f"scuffs {row['scuffs']}, knee behind {row['knee_behind']}, steps {row['steps']}, design "
                  f"{row['design_time'] and round(row['design_time'], 1)} s", flush=True)
    (out / "targets.json").write_text(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
