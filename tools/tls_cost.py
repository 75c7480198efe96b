"""The cost of mutual TLS and access control: lockstep frames/s and wire bytes, plain TCP vs --secure.

    .venv/bin/python tools/tls_cost.py [--robots 4 8] [--duration 20] [--repeat 5]
    sudo .venv/bin/python tools/tls_cost.py --wire      # also the wire bytes, in network namespaces

Frames/s: `formation run` and `formation run --secure` of the benchmark config of tools/bench.py
(ring E, one robot displaced), lockstep, alternating plain and secure runs so that both see the
same machine load; median [min..max] over the repeats. Every pair must give the same P_total
bit for bit. CPU: the same run on a router, tracker and agents started with the per-role
commands; the CPU seconds (user + sys, /proc/<pid>/stat, and the supervisor's rusage) that all
of them spend during the supervisor's run, per frame. CPU time depends far less on the load of
the machine than frames/s do. Wire bytes (needs root): tools/netns_report.py's measurement (every role in its own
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


def _cpu_s(pid):
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_run(m, duration, secure, workdir):
    """CPU s of every role during one lockstep supervisor run; -> (cpu s, frames)."""
    import resource
    import signal
    import time

    from formation import launch
    cfg = os.path.join(workdir, f"cpu-{m}.toml")
    with open(cfg, "w") as f:
        f.write(bench.TEMPLATE.format(mode="lockstep", m=m, duration=duration, preset="E"))
    port = launch.free_port()
    ep = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    keys = []
    if secure:
        kd = os.path.join(workdir, "keys")
        subprocess.run([sys.executable, "-m", "formation.cli", "keys", "--out", kd, "--robots", str(m)],
                       check=True, capture_output=True)
        keys = ["--keys", kd]
    cmd = [sys.executable, "-m", "formation.cli"]
    procs = []
    try:
        procs.append(subprocess.Popen(cmd + ["router", "--listen", ep, *keys], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        launch.wait_port(port, 20, procs[0])
        procs.append(subprocess.Popen(cmd + ["tracker", "--connect", ep, "--fleet", "bench", *keys],
                                      stderr=subprocess.DEVNULL))
        for i in range(1, m + 1):
            procs.append(subprocess.Popen(cmd + ["agent", "--id", str(i), "--connect", ep, "--fleet", "bench",
                                                 *keys], stderr=subprocess.DEVNULL))
        time.sleep(3.0)
        before = [_cpu_s(p.pid) for p in procs]
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        sup = subprocess.run(cmd + ["supervisor", "--config", cfg, "--out", os.path.join(workdir, f"cpu-{m}-{secure}"),
                                    "--connect", ep, "--wait", "60", *keys], capture_output=True, text=True)
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        after = [_cpu_s(p.pid) for p in procs]
        if sup.returncode != 0:
            raise SystemExit(f"tls_cost: cpu run m={m} secure={secure} failed:\n{sup.stderr[-2000:]}")
        roles = sum(a - b for a, b in zip(after, before))
        return roles + (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime), round(duration * 30)
    finally:
        for p in procs:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def cpu_per_frame(robots, duration, repeat, workdir):
    rows = ["| robots | frames | plain TCP CPU ms/frame | mutual TLS + ACL CPU ms/frame | TLS adds (paired) |",
            "|---|---|---|---|---|"]
    for m in robots:
        got = {False: [], True: []}
        for n in range(repeat):
            for secure in (False, True):
                cpu, frames = cpu_run(m, duration, secure, workdir)
                got[secure].append(1000.0 * cpu / frames)
            print(f"cpu m={m} repeat {n + 1}: {got[False][-1]:.2f} / {got[True][-1]:.2f} ms/frame", file=sys.stderr)
        cost = [100.0 * (b / a - 1.0) for a, b in zip(got[False], got[True])]
        rows.append(f"| {m} | {round(duration * 30)} | {_spread(got[False], '{:.2f}')} | {_spread(got[True], '{:.2f}')} "
                    f"| {_spread(cost, '{:+.0f}')} % |")
    return rows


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
    print()
    print("\n".join(cpu_per_frame(args.robots, args.duration, args.repeat, workdir)))
    if args.wire:
        print()
        print("\n".join(wire_bytes(args.wire_duration, args.wire_repeat, workdir)))
    print(f"\n(outputs in {workdir})", file=sys.stderr)


if __name__ == "__main__":
    main()
