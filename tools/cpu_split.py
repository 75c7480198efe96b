"""CPU time of each role per lockstep frame, the project beside the floor.

    .venv/bin/python tools/cpu_split.py [--robots 4] [--duration 60] [--no-floor] [--json]

Starts a router, the tracker and the agents with the per-role commands, runs one supervisor
(ring: preset E at 4 robots, the ring generator otherwise; one robot displaced) and reads each
process's CPU time (user + system, from /proc/<pid>/stat) at the supervisor's first and last
progress line (said every 2 s), so only frames count (not start-up, set-up or writing the record):
CPU ms per frame of every role. A run too short for two progress lines is measured whole, set-up
included, and says so (``window``). Then the same for `tools/floor.py` (the bare message pattern, over its frames).
Both are measured in the same minutes; on this shared 2-core machine only such pairs compare.

``--ladder`` adds the floor's two middle rungs (``floor.py --wire``: the real wire messages encoded
and checked by every role; ``--work``: the project's pure work on them as well, without its process
shell), so the gap splits into the wire format, the work and the shell. ``--repeat N`` runs the
whole set N times, interleaved, and the table gives each program's median frames/s and CPU.
"""
from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import floor  # noqa: E402
from formation.launch import LocalFleet  # noqa: E402

cpu_seconds = floor.cpu_seconds
PROGRESS = re.compile(r"frame (\d+)/(\d+)")
ROLES = ("router", "tracker", "agent_mean", "agent_max", "supervisor", "total")


def project(robots, duration, settle=2.0) -> dict:
    """One lockstep run of the project: ``{"frames_per_s", "cpu_ms_per_frame": {role: ms}}``."""
    tmp = Path(tempfile.mkdtemp(prefix="cpu-split-"))
    topology = 'preset = "E"' if robots == 4 else 'generator = "ring"'
    cfg = tmp / "run.toml"
    cfg.write_text(f'[experiment]\nduration = {duration}\nfleet = "cpu"\n[topology]\n{topology}\n'
                   f'[trajectory]\nrobots = {robots}\n[[initial]]\nrobot = 1\noffset = [-0.1, 0.05, 0.0]\n')
    system = LocalFleet(tmp / "logs", robots, "cpu")
    marks = []                               # (frame, {name: cpu s}, wall time) at each progress line
    try:
        threading.Event().wait(settle)       # every role up and subscribed
        sup = subprocess.Popen(system.supervisor_argv(cfg, tmp / "out"), stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
        procs = {**system.procs, "supervisor": sup}
        snap = (lambda: {n: cpu_seconds(p.pid) for n, p in procs.items()})
        start = snap()
        out = []
        reader = threading.Thread(target=lambda: out.append(sup.stdout.read()), daemon=True)
        reader.start()
        for line in sup.stderr:
            hit = PROGRESS.search(line)
            if hit:
                marks.append((int(hit.group(1)), snap(), time.perf_counter()))
        end = snap()                         # the supervisor has closed its output: the run is over
        sup.wait()
        reader.join(10)
    finally:
        system.stop()
        shutil.rmtree(tmp, ignore_errors=True)
    if sup.returncode != 0:
        return {"error": f"supervisor exit {sup.returncode}"}
    if len(marks) < 2:                       # a short or fast run (progress is said every 2 s): the whole run
        frames = round(duration * 30)
        return {"frames": frames, "frames_per_s": None, "window": "whole run (set-up included)",
                "cpu_ms_per_frame": floor.cpu_per_frame(start, end, frames), "error": None}
    (k0, a, t0), (k1, b, t1) = marks[0], marks[-1]
    return {"frames": k1 - k0, "frames_per_s": (k1 - k0) / (t1 - t0), "window": "frames",
            "cpu_ms_per_frame": floor.cpu_per_frame(a, b, k1 - k0), "error": None}


LADDER = (("floor", {}), ("floor --wire", {"wire": True}), ("floor --work", {"work": True}))


def median_row(results) -> dict:
    """The median frames/s of repeated runs, and each role's median CPU ms per frame."""
    ok = [r for r in results if not r.get("error")]
    if not ok:
        return results[0]
    mid = (lambda xs: sorted(xs)[len(xs) // 2])
    fps = [r["frames_per_s"] for r in ok if r.get("frames_per_s")]
    cpu = {role: mid([r["cpu_ms_per_frame"][role] for r in ok]) for role in ok[0]["cpu_ms_per_frame"]}
    return {"frames_per_s": mid(fps) if fps else None, "cpu_ms_per_frame": cpu, "runs": len(ok),
            "frames_per_s_all": fps, "error": None}


def table(rows) -> str:
    lines = ["| robots | program | frames/s | " + " | ".join(f"{r} ms" for r in ROLES) + " |",
             "|---:|---|---:|" + "---:|" * len(ROLES)]
    for m, name, res in rows:
        cpu = res.get("cpu_ms_per_frame") or {}
        cells = " | ".join("-" if cpu.get(r) is None else f"{cpu[r]:.2f}" for r in ROLES)
        fps = res.get("frames_per_s")
        lines.append(f"| {m} | {name} | {'-' if fps is None else f'{fps:.0f}'} | {cells} |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[4])
    ap.add_argument("--duration", type=float, default=60.0, help="s of experiment time (30 frames/s)")
    ap.add_argument("--floor-frames", type=int, default=2000)
    ap.add_argument("--no-floor", action="store_true")
    ap.add_argument("--ladder", action="store_true", help="also the floor with --wire and with --work")
    ap.add_argument("--repeat", type=int, default=1, help="run everything N times, interleaved; medians")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = []
    rungs = () if args.no_floor else LADDER if args.ladder else LADDER[:1]
    for m in args.robots:
        runs = {name: [] for name in ("formation", *(n for n, _ in rungs))}
        for rep in range(args.repeat):
            if args.repeat > 1:
                print(f"cpu_split: {m} robots, round {rep + 1}/{args.repeat}", file=sys.stderr, flush=True)
            runs["formation"].append(project(m, args.duration))
            for name, opts in rungs:
                runs[name].append(floor.measure(m, args.floor_frames, preset="E" if m == 4 else None,
                                                generator=None if m == 4 else "ring", **opts))
        rows += [(m, name, res[0] if args.repeat == 1 else median_row(res)) for name, res in runs.items()]
    if args.json:
        print(json.dumps([{"robots": m, "program": n, **r} for m, n, r in rows]))
    else:
        print(table(rows))
    return 1 if any(r.get("error") for _m, _n, r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
