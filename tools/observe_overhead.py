"""Does watching a run disturb it? Runs with and without `formation monitor` (and `--foxglove`).

    .venv/bin/python tools/observe_overhead.py [--config experiments/paper-1.toml] [--repeat 3]

One router, tracker and agents (per-role commands, on loopback) serve every run. For each
repeat it runs the config in lockstep and in realtime, each once with nothing attached, once
with a `formation monitor` subscribed to the whole fleet all along, and once with the
supervisor serving `--foxglove` to a client subscribed to every channel (websockets). It checks
that every lockstep result is bit-identical to `formation reference`, and prints, as medians
over the repeats, lockstep frames/s and the realtime pose->command and error-delivery
latencies (p50 / p99). It also times `formation reference` with and without `--mcap`.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from formation import config as config_mod  # noqa: E402
from formation import launch  # noqa: E402


def toml_for(cfg_path, fleet, mode, duration=None):
    raw = config_mod.read_raw(cfg_path)
    raw.setdefault("experiment", {}).update(fleet=fleet, mode=mode)
    if duration is not None:
        raw["experiment"]["duration"] = duration
    lines = []
    for table, body in raw.items():
        if isinstance(body, list):
            for item in body:
                lines.append(f"[[{table}]]")
                lines += [f"{k} = {json.dumps(v)}" for k, v in item.items()]
        else:
            lines.append(f"[{table}]")
            lines += [f"{k} = {json.dumps(v)}" for k, v in body.items()]
    return "\n".join(lines) + "\n"


def foxglove_client(port, stop):
    """Subscribe to every channel of the live view until ``stop`` is set; returns messages received."""
    import websockets

    async def run():
        n = 0
        t_end = time.monotonic() + 60
        ws = None
        while ws is None and not stop.is_set() and time.monotonic() < t_end:
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                              max_size=None, open_timeout=2)
            except OSError:
                await asyncio.sleep(0.1)
        if ws is None:
            return 0
        sub = 1
        while not stop.is_set():
            try:
                raw = await asyncio.wait_for(ws.recv(), 0.2)
            except asyncio.TimeoutError:
                continue
            except websockets.ConnectionClosed:
                break
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("op") == "advertise":
                    subs = [{"id": sub + n_, "channelId": c["id"]} for n_, c in enumerate(msg["channels"])]
                    sub += len(subs)
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            else:
                n += 1
        await ws.close()
        return n
    return asyncio.run(run())


def one_run(system, cfg, out, watcher):
    extra, mon, stop, result, th = [], None, threading.Event(), {}, None
    if watcher == "monitor":
        mon = subprocess.Popen(launch.formation_argv("monitor", "--connect", system.endpoint, "--fleet", system.fleet,
                                             "--json"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        time.sleep(1.0)
    elif watcher == "foxglove":
        port = launch.free_port()
        extra = ["--foxglove", f"127.0.0.1:{port}"]
        th = threading.Thread(target=lambda: result.update(n=foxglove_client(port, stop)), daemon=True)
        th.start()
    p = subprocess.run(launch.formation_argv("supervisor", "--config", cfg, "--out", out, "--connect", system.endpoint,
                                     "--wait", "30", *extra), capture_output=True, text=True, timeout=600, cwd=ROOT)
    if mon is not None:
        mon.send_signal(signal.SIGINT)
        mon.wait(20)
    if th is not None:
        stop.set()
        th.join(20)
    if p.returncode != 0:
        raise SystemExit(f"run failed ({watcher}): {p.stderr}")
    with open(os.path.join(out, "summary.json")) as f:
        s = json.load(f)
    s["_watched_messages"] = result.get("n")
    return s


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "experiments" / "paper-1.toml"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=None, help="experiment seconds (default: the config's)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="observe-"))
    fleet = f"overhead{os.getpid()}"
    cfgs = {}
    for mode in ("lockstep", "realtime"):
        cfgs[mode] = tmp / f"{mode}.toml"
        cfgs[mode].write_text(toml_for(args.config, fleet, mode, args.duration))
    m = config_mod.load(cfgs["lockstep"])["trajectory"]["robots"]
    ref = subprocess.run(launch.formation_argv("reference", "--config", cfgs["lockstep"], "--out", tmp / "ref",
                                       "--no-figures"), capture_output=True, text=True, cwd=ROOT, check=True)
    del ref
    with open(tmp / "ref" / "summary.json") as f:
        reference = json.load(f)
    t0 = time.perf_counter()
    subprocess.run(launch.formation_argv("reference", "--config", cfgs["lockstep"], "--out", tmp / "ref2", "--no-figures"),
                   capture_output=True, cwd=ROOT, check=True)
    t_plain = time.perf_counter() - t0
    t0 = time.perf_counter()
    subprocess.run(launch.formation_argv("reference", "--config", cfgs["lockstep"], "--out", tmp / "ref3", "--no-figures",
                                 "--mcap"), capture_output=True, cwd=ROOT, check=True)
    t_mcap = time.perf_counter() - t0
    system = launch.LocalFleet(tmp / f"logs-{fleet}", m, fleet, cwd=ROOT)
    rows = {}
    try:
        for r in range(args.repeat):
            for mode in ("lockstep", "realtime"):
                for watcher in ("none", "monitor", "foxglove"):
                    s = one_run(system, cfgs[mode], tmp / f"{mode}-{watcher}-{r}", watcher)
                    if mode == "lockstep":
                        same = all(s[k] == reference[k] for k in ("P_ind", "P_form", "P_total"))
                        if not same:
                            raise SystemExit(f"lockstep with {watcher} differs from the reference")
                    rows.setdefault((mode, watcher), []).append(s)
                    print(f"repeat {r + 1}: {mode} with {watcher} done", file=sys.stderr, flush=True)
    finally:
        system.stop()
    med = statistics.median
    print(f"config {args.config}, {m} robots, {reference['frames']} frames, median of {args.repeat}; "
          "lockstep results bit-identical to formation reference in every run")
    print("| watcher | lockstep frames/s | realtime pose→cmd p50 / p99 ms | realtime error delivery p50 / p99 ms |")
    print("|---|---:|---:|---:|")
    for watcher in ("none", "monitor", "foxglove"):
        lk, rt = rows[("lockstep", watcher)], rows[("realtime", watcher)]
        pc = [s["latency_ms"]["pose_to_command"] for s in rt]
        ed = [s["latency_ms"]["error_delivery"] for s in rt]
        print(f"| {watcher} | {med(s['frames_per_s'] for s in lk):.0f} "
              f"| {med(p['p50'] for p in pc):.2f} / {med(p['p99'] for p in pc):.2f} "
              f"| {med(p['p50'] for p in ed):.2f} / {med(p['p99'] for p in ed):.2f} |")
    print(f"formation reference: {t_plain:.2f} s, with --mcap {t_mcap:.2f} s "
          f"(run.mcap {os.path.getsize(tmp / 'ref3' / 'run.mcap') / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
