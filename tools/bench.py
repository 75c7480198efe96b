"""Measure the distributed runtime against the floor, side by side.

    .venv/bin/python tools/bench.py [--robots 4 16 32 64] [--duration 20] [--out results/bench]

For each fleet size: the floor (`tools/floor.py`: the same message pattern, no control work)
and one lockstep `formation run` are measured back to back, and the project's lockstep
frames/s is reported **as a ratio to that floor** (this machine is noisy: only ratios measured
side by side count). Then one realtime `formation run` of the same case: late frames, missing
commands, pose -> command latency percentiles, and the peak RSS of every process (sampled from
/proc twice a second); and the floor in realtime (`floor.py --realtime`, as many frames at 30 Hz):
what the bare message pattern itself achieves there. Each case is the default platoon-rectangle
with the paper's gains on the undirected ring (preset E for 4 robots, generator ring otherwise),
one robot displaced. Prints a markdown table and writes ``OUT/bench.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import floor  # noqa: E402

TEMPLATE = """
[experiment]
name = "bench-{mode}-{m}"
duration = {duration}
mode = "{mode}"
fleet = "bench{m}{mode}"
[topology]
{topology}
[trajectory]
robots = {m}
[[initial]]
robot = 1
offset = [-0.1, 0.05, 0.0]
"""


def _children(pid):
    """Every descendant pid of ``pid`` (from /proc)."""
    parent = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    parent[int(d)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        todo += kids
    return out


def _role(pid):
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().decode(errors="replace").split("\0")
    except OSError:
        return None
    if "formation.cli" not in argv:
        return None
    rest = argv[argv.index("formation.cli") + 1:]
    if not rest:
        return None
    if rest[0] == "agent" and "--id" in rest:
        return f"agent{rest[rest.index('--id') + 1]}"
    return rest[0]


def _rss_mb(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def run_case(cfg_path, out, sample_rss=False):
    """One `formation run`; returns (summary or None, peak RSS MB per role, stderr tail)."""
    p = subprocess.Popen([sys.executable, "-m", "formation.cli", "run", "--config", cfg_path, "--out", out],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak = {}
    stop = threading.Event()

    def sampler():
        while not stop.wait(0.5):
            for c in _children(p.pid):
                role, rss = _role(c), _rss_mb(c)
                if role and rss:
                    peak[role] = max(peak.get(role, 0.0), rss)

    th = threading.Thread(target=sampler, daemon=True)
    if sample_rss:
        th.start()
    _out, err = p.communicate()
    stop.set()
    if sample_rss:
        th.join()
    path = os.path.join(out, "summary.json")
    s = json.load(open(path)) if os.path.exists(path) else None
    return (s if p.returncode == 0 else None), peak, err.strip().splitlines()[-3:]


def _topology(m):
    return 'preset = "E"' if m == 4 else 'generator = "ring"'


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 16, 32, 64])
    ap.add_argument("--duration", type=float, default=20.0, help="s of experiment time per run")
    ap.add_argument("--floor-frames", type=int, default=600)
    ap.add_argument("--no-realtime", action="store_true")
    ap.add_argument("--out", default="results/bench")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    rows = []
    for m in args.robots:
        row = {"robots": m}
        topology = {"preset": "E"} if m == 4 else {"generator": "ring"}     # as _topology(m)
        fl = floor.measure(m, args.floor_frames, **topology)
        row["floor_frames_per_s"] = fl.get("frames_per_s")
        modes = ["lockstep"] + ([] if args.no_realtime else ["realtime"])
        for mode in modes:
            cfg = os.path.join(args.out, f"{mode}-{m}.toml")
            with open(cfg, "w") as f:
                f.write(TEMPLATE.format(mode=mode, m=m, duration=args.duration, topology=_topology(m)))
            s, peak, err = run_case(cfg, os.path.join(args.out, f"{mode}-{m}"), sample_rss=mode == "realtime")
            if s is None:
                print(f"{mode} m={m} failed: {' / '.join(err)}", file=sys.stderr)
                row[mode] = {"error": " / ".join(err)}
                continue
            lat = s["latency_ms"]["pose_to_command"] or {}
            row[mode] = {"frames": s["frames"], "frames_per_s": s["frames_per_s"], "P_total": s["P_total"],
                         "late_frames": s["tracker"].get("late_frames"),
                         "missing_cmds": s["tracker"].get("missing_cmds"),
                         "p50_ms": lat.get("p50"), "p99_ms": lat.get("p99"), "complete": s.get("complete")}
            if peak:
                agents = [v for k, v in peak.items() if k.startswith("agent")]
                row[mode]["rss_mb"] = {"agent_max": max(agents) if agents else None,
                                       **{k: v for k, v in peak.items() if not k.startswith("agent")}}
        if not args.no_realtime:
            frt = floor.measure(m, round(args.duration * 30), realtime=True, **topology)
            row["floor_realtime"] = {k: frt.get(k) for k in ("late_frames", "missing_cmds", "p50_ms", "p99_ms",
                                                            "error")}
        fps, fl_fps = row.get("lockstep", {}).get("frames_per_s"), row["floor_frames_per_s"]
        row["ratio"] = fps / fl_fps if fps and fl_fps else None
        rows.append(row)
        print(f"done m={m}", file=sys.stderr, flush=True)
    with open(os.path.join(args.out, "bench.json"), "w") as f:
        json.dump(rows, f, indent=1)
    print(table(rows))


def _f(x, fmt):
    return "-" if x is None else format(x, fmt)


def table(rows):
    lines = ["| robots | floor frames/s | lockstep frames/s | ratio | realtime late frames | missing cmds "
             "| pose→cmd p50 / p99 ms | floor realtime: late / missing / p50 / p99 ms "
             "| RSS MB (max agent / tracker / router / supervisor) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        lk, rt, frt = r.get("lockstep", {}), r.get("realtime", {}), r.get("floor_realtime") or {}
        rss = rt.get("rss_mb") or {}
        lines.append(
            f"| {r['robots']} | {_f(r['floor_frames_per_s'], '.0f')} | {_f(lk.get('frames_per_s'), '.0f')} "
            f"| {_f(r['ratio'], '.2f')} | {_f(rt.get('late_frames'), 'd')} | {_f(rt.get('missing_cmds'), 'd')} "
            f"| {_f(rt.get('p50_ms'), '.2f')} / {_f(rt.get('p99_ms'), '.2f')} "
            f"| {_f(frt.get('late_frames'), 'd')} / {_f(frt.get('missing_cmds'), 'd')} / "
            f"{_f(frt.get('p50_ms'), '.2f')} / {_f(frt.get('p99_ms'), '.2f')} "
            f"| {' / '.join(_f(rss.get(k), '.0f') for k in ('agent_max', 'tracker', 'router', 'supervisor'))} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
