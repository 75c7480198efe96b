"""Measure the distributed runtime: lockstep frames/s and realtime latency for several fleet sizes.

    .venv/bin/python tools/bench.py [--robots 4 8 16] [--duration 20] [--out results/bench]

Each case is one `formation run` (router, tracker, one process per robot, supervisor on
this machine) on the default platoon-rectangle with the paper's gains; the topology is
the undirected ring (preset E). Prints a markdown table.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

TEMPLATE = """
[experiment]
name = "bench-{mode}-{m}"
duration = {duration}
mode = "{mode}"
fleet = "bench"
[topology]
preset = "{preset}"
[trajectory]
robots = {m}
[[initial]]
robot = 1
offset = [-0.1, 0.05, 0.0]
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 8, 16])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--preset", default="E")
    ap.add_argument("--out", default="results/bench")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    rows = []
    for m in args.robots:
        for mode in ("lockstep", "realtime"):
            cfg = os.path.join(args.out, f"{mode}-{m}.toml")
            with open(cfg, "w") as f:
                f.write(TEMPLATE.format(mode=mode, m=m, duration=args.duration, preset=args.preset))
            out = os.path.join(args.out, f"{mode}-{m}")
            t0 = time.monotonic()
            p = subprocess.run([sys.executable, "-m", "formation.cli", "run", "--config", cfg, "--out", out],
                               capture_output=True, text=True)
            total = time.monotonic() - t0
            if p.returncode != 0:
                print(f"{mode} m={m} failed:\n{p.stderr}", file=sys.stderr)
                continue
            s = json.load(open(os.path.join(out, "summary.json")))
            lat = s["latency_ms"]
            rows.append((m, mode, s["frames"], s["wall_time_s"], s["frames_per_s"], total,
                         lat["pose_to_command"], lat["error_delivery"], s["P_total"],
                         s["tracker"].get("late_frames"), s["tracker"].get("missing_cmds")))
            print(f"done {mode} m={m}", file=sys.stderr, flush=True)
    print("| robots | mode | frames | run wall s | frames/s | total s (start-up, outputs) "
          "| pose→cmd p50/p99 ms | error delivery p50/p99 ms | P_total | late frames | missing cmds |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for m, mode, l, wall, fps, total, pc, ed, pt, late, miss in rows:
        print(f"| {m} | {mode} | {l} | {wall:.2f} | {fps:.0f} | {total:.1f} | {pc['p50']:.2f} / {pc['p99']:.2f} "
              f"| {ed['p50']:.2f} / {ed['p99']:.2f} | {pt:.4f} | {late if late is not None else '-'} "
              f"| {miss if miss is not None else '-'} |")


if __name__ == "__main__":
    main()
