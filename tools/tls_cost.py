"""The cost of mutual TLS and access control: lockstep frames/s and wire bytes, plain TCP vs --secure.

    .venv/bin/python tools/tls_cost.py [--robots 4 8] [--duration 20] [--repeat 5]
    sudo .venv/bin/python tools/tls_cost.py --wire      # also the wire bytes, in network namespaces

Frames/s: `formation run` and `formation run --secure` of the benchmark config of tools/bench.py
(ring E, one robot displaced), lockstep, alternating plain and secure runs so that both see the
same machine load; median [min..max] over the repeats. Every pair must give the same P_total
bit for bit. Wire bytes (needs root): tools/netns_report.py's measurement (every role in its own
network namespace, interface byte counters), plain and --secure alternately, topologies A and B.
Prints markdown tables.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench  # noqa: E402


def _spread(vals, fmt="{:.0f}"):
    return f"{fmt.format(statistics.median(vals))} [{fmt.format(min(vals))}..{fmt.format(max(vals))}]"


def frames_per_s(robots, duration, repeat, workdir):
    rows = []
    for m in robots:
        cfg = os.path.join(workdir, f"lockstep-{m}.toml")
        with open(cfg, "w") as f:
            f.write(bench.TEMPLATE.format(mode="lockstep", m=m, duration=duration, preset="E"))
        fps = {False: [], True: []}
        for n in range(repeat):
            p_total = {}
            for secure in (False, True):
                out = os.path.join(workdir, f"m{m}-{'tls' if secure else 'tcp'}-{n}")
                argv = [sys.executable, "-m", "formation.cli", "run", "--config", cfg, "--out", out]
                p = subprocess.run(argv + (["--secure"] if secure else []), capture_output=True, text=True)
                if p.returncode != 0:
                    raise SystemExit(f"tls_cost: run m={m} secure={secure} failed:\n{p.stderr[-2000:]}")
                s = json.load(open(os.path.join(out, "summary.json")))
                fps[secure].append(s["frames_per_s"])
                p_total[secure] = s["P_total"]
            if p_total[False] != p_total[True]:
                raise SystemExit(f"tls_cost: m={m}: P_total {p_total[False]!r} (tcp) != {p_total[True]!r} (tls)")
            print(f"m={m} repeat {n + 1}: {fps[False][-1]:.0f} / {fps[True][-1]:.0f} frames/s", file=sys.stderr)
        cost = [100.0 * (1.0 - b / a) for a, b in zip(fps[False], fps[True])]
        rows.append(f"| {m} | {int(duration * 30)} | {_spread(fps[False])} | {_spread(fps[True])} "
                    f"| {_spread(cost, '{:+.0f}')} % |")
    return ["| robots | frames | plain TCP frames/s | mutual TLS + ACL frames/s | slower by (paired) |",
            "|---|---|---|---|---|", *rows]


def wire_bytes(duration, repeat, workdir):
    import netns_lab
    import netns_report
    why = netns_lab.unavailable_reason()
    if why:
        return [f"(wire bytes not measured: {why})"]
    got = {False: [], True: []}
    for n in range(repeat):
        for secure in (False, True):
            r = netns_report.measure(("A", "B"), duration, Path(workdir) / f"netns-{n}-{int(secure)}",
                                     log=lambda s: print(s, file=sys.stderr, flush=True), secure=secure)
            got[secure].append(r["topologies"])
    rows = ["| per second of experiment time | plain TCP | mutual TLS + ACL | TLS adds |", "|---|---:|---:|---:|"]
    for topo in ("A", "B"):
        for label, f in (("all links together", lambda e: e["wire"]["total_tx_bytes_per_s"]),
                         ("per robot (agent host tx + rx)", lambda e: e["wire"]["agent_mean_bytes_per_s"])):
            a = [f(t[topo]) for t in got[False]]
            b = [f(t[topo]) for t in got[True]]
            ma, mb = statistics.median(a), statistics.median(b)
            rows.append(f"| {topo}: {label} | {ma:,.0f} B/s | {mb:,.0f} B/s | {100.0 * (mb / ma - 1.0):+.1f} % |")
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[4, 8])
    ap.add_argument("--duration", type=float, default=20.0, help="s of experiment time of each frames/s run")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--wire", action="store_true", help="also the wire bytes in network namespaces (root)")
    ap.add_argument("--wire-duration", type=float, default=10.0)
    ap.add_argument("--wire-repeat", type=int, default=3)
    args = ap.parse_args()
    workdir = tempfile.mkdtemp(prefix="tls-cost-")
    print("\n".join(frames_per_s(args.robots, args.duration, args.repeat, workdir)))
    if args.wire:
        print()
        print("\n".join(wire_bytes(args.wire_duration, args.wire_repeat, workdir)))
    print(f"\n(outputs in {workdir})", file=sys.stderr)


if __name__ == "__main__":
    main()
