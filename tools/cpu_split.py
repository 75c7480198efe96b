"""CPU seconds used by each role during one lockstep run (from /proc/<pid>/stat).

    .venv/bin/python tools/cpu_split.py [--robots 4] [--duration 20]

Starts a router, the tracker and the agents with the per-role commands, runs one supervisor
(ring E, one robot displaced) and prints each process's CPU time over the run, per frame.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from formation.launch import LocalFleet  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="cpu-split-"))
    cfg = tmp / "run.toml"
    cfg.write_text(f'[experiment]\nduration = {args.duration}\nfleet = "cpu"\n[topology]\npreset = "E"\n'
                   f'[trajectory]\nrobots = {args.robots}\n[[initial]]\nrobot = 1\noffset = [-0.1, 0.05, 0.0]\n')
    system = LocalFleet(tmp / "logs", args.robots, "cpu")
    try:
        time.sleep(2.0)
        before = {name: cpu_seconds(p.pid) for name, p in system.procs.items()}
        sup = subprocess.Popen(system.supervisor_argv(cfg, tmp / "out"), stdout=subprocess.PIPE, text=True)
        out, _ = sup.communicate()
        after = {name: cpu_seconds(p.pid) for name, p in system.procs.items()}
    finally:
        system.stop()
        shutil.rmtree(tmp, ignore_errors=True)
    frames = round(args.duration * 30)
    print(next((line for line in out.splitlines() if line.startswith("wall")), ""))
    print(f"{'process':10s} {'cpu s':>7s} {'ms/frame':>9s}")
    for name in before:
        used = after[name] - before[name]
        print(f"{name:10s} {used:7.2f} {1000 * used / frames:9.2f}")


if __name__ == "__main__":
    main()
