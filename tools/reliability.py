"""Reliability drills against a live fleet: hostile messages, a flood, restarts (see README "Reliability").

    python tools/reliability.py inject ENDPOINT FLEET SECONDS [--flood-kb 900]
        During a run: every single message that used to kill or silence a process (perturb at
        t=1e308, perturb with seq=[1], a prepare with a new run id and a perturbation at t=1e308,
        a tracker "done" with lat_cmd_ms="oops", a stats message with role=[1], a liveliness token
        alive/agent/<superscript two>, a pose of robot 1 with frame 2^62), then junk payloads of
        --flood-kb kB on robot/1/pose for SECONDS. Prints a JSON line of what it sent.

    python tools/reliability.py fuzzcost [--pairs 3] [--out DIR]
        Its own fleet; PAIRS times the realtime run without, then with the hostile messages and the
        fuzz. One JSON line per run: frames without a command, commands the tracker got after their
        frame, the tracker's late frames, CPU seconds of each process during the run, robot 2's pose delivery through the
        router (delay from the tracker's stamp, largest burst), RSS.

    python tools/reliability.py measure [--out DIR]
        Starts its own router, tracker, 4 agents and supervisors on a free loopback port and measures:
        the hostile lockstep run against `formation reference` (bit-identical? rejected counts, RSS of
        every process), the same realtime run without and then with the hostile messages (frames
        without a command in each: what the fuzz costs beyond the machine's load), agent 3 killed and
        restarted in realtime (resume time), the router killed and restarted in lockstep
        (bit-identical?) and in realtime (truth frames missing, resume time), two supervisors on one
        fleet, the tracker killed and restarted between the two runs of a sweep. Prints one JSON
        document.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgpack

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from formation import launch, node, wire  # noqa: E402

#: the drills' lockstep timeout (s): a router restart (kill, 1 s, a new router process) must fit in it
#: even on a loaded 2-core machine, where starting the router alone can take a few seconds
LIVE_ENV = {"FORMATION_LOCKSTEP_TIMEOUT": "15"}


def current_run(session, fleet, wait=10.0):
    t_end = time.monotonic() + wait
    while time.monotonic() < t_end:
        for reply in session.get(wire.config_key(fleet), timeout=0.5):
            if reply.ok is not None:
                found = wire.decode_config_reply(reply.ok.payload.to_bytes())
                if found:
                    return found
        time.sleep(0.05)
    return None


def inject(endpoint, fleet, seconds, flood_kb=900):
    """The single hostile messages, then the flood; returns counts of what was sent."""
    session = node.open_session(connect=[endpoint])
    sent = {}
    token = None
    try:
        found = current_run(session, fleet)
        if found is None:
            raise SystemExit("reliability inject: no run in progress")
        run, cfg = found
        pk = wire.perturb_key(fleet)

        def put(key, payload, what):
            session.put(key, payload)
            sent[what] = sent.get(what, 0) + 1

        put(pk, msgpack.packb({"r": run, "op": "perturb", "seq": "x1",
                               "list": [{"t": 1e308, "robot": 1, "offset": [0.0, 0.1, 0.0]}]}), "perturb t=1e308")
        put(pk, msgpack.packb({"r": run, "op": "perturb", "seq": [1],
                               "list": [{"t": 0.0, "robot": 1, "offset": [0.0, 0.1, 0.0]}]}), "perturb seq=[1]")
        bad = json.loads(json.dumps(cfg))
        bad["perturbation"] = [{"t": 1e308, "robot": 1, "offset": [0.0, 0.1, 0.0], "pose": None}]
        put(wire.run_key(fleet), msgpack.packb({"r": "feedf00d", "op": "prepare", "cfg": bad}),
            "prepare new run, perturbation t=1e308")
        put(wire.stats_key(fleet, "tracker", 0), msgpack.packb({"r": run, "op": "done", "role": "tracker", "id": 0,
                                                                "lat_cmd_ms": "oops"}), "done lat_cmd_ms=oops")
        put(wire.stats_key(fleet, "agent", 1), msgpack.packb({"r": run, "op": "stats", "role": [1], "id": 1}),
            "stats role=[1]")
        token = session.liveliness().declare_token(f"{wire.root(fleet)}/alive/agent/\u00b2")
        sent["liveliness alive/agent/\u00b2"] = 1
        put(wire.pose_key(fleet, 1), wire.encode_pose(run, 2 ** 62, 1, (0.0, 0.0, 0.0), True, time.time()),
            "pose k=2^62")
        junk = os.urandom(flood_kb * 1024)
        pub = session.declare_publisher(wire.pose_key(fleet, 1), congestion_control=node.zenoh.CongestionControl.DROP)
        t_end = time.monotonic() + seconds
        n = 0
        while time.monotonic() < t_end:
            pub.put(junk)
            n += 1
            time.sleep(0.002)
        pub.undeclare()
        sent[f"flood {flood_kb} kB on robot/1/pose"] = n
    finally:
        node.close_quietly(token)
        session.close()
    return sent


# ---------------------------------------------------------------- measure
def _cmd(*argv):
    return [sys.executable, "-m", "formation.cli", *map(str, argv)]


def rss_mb(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class Fleet:
    """Router, tracker and agents on a free loopback port (for the measurements and the tests)."""

    def __init__(self, tmp: Path, agents: int, fleet: str, env=None):
        self.env = {**os.environ, **(env or {})}
        self.port = launch.free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.fleet = fleet
        self.logs = tmp / f"logs-{fleet}"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs = {}
        self.spawn_router()
        self.spawn("tracker", "tracker", "--connect", self.endpoint, "--fleet", fleet)
        for i in range(1, agents + 1):
            self.spawn_agent(i)

    def spawn(self, name, *argv):
        log = open(self.logs / f"{name}.log", "ab")
        self.procs[name] = subprocess.Popen(_cmd(*argv), stdout=log, stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL, cwd=ROOT, env=self.env)
        log.close()
        return self.procs[name]

    def spawn_router(self):
        p = self.spawn("router", "router", "--listen", self.endpoint)
        launch.wait_port(self.port, 10, p)

    def spawn_agent(self, i):
        return self.spawn(f"agent{i}", "agent", "--id", i, "--connect", self.endpoint, "--fleet", self.fleet)

    def kill(self, name):
        self.procs[name].send_signal(signal.SIGKILL)
        self.procs[name].wait(10)

    def supervisor(self, config, out, wait=30):
        return subprocess.Popen(_cmd("supervisor", "--config", config, "--out", out, "--connect", self.endpoint,
                                     "--wait", wait), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                cwd=ROOT, env=self.env)

    def rss(self):
        return {name: rss_mb(p.pid) for name, p in self.procs.items() if p.poll() is None}

    def stop(self):
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        t_end = time.monotonic() + 15
        for p in self.procs.values():
            try:
                p.wait(max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def config_text(fleet, duration, realtime=False):
    return (f'[experiment]\nname = "rel"\nduration = {duration}\nfleet = "{fleet}"\n'
            + ('mode = "realtime"\n' if realtime else "")
            + '[topology]\npreset = "F"\n[[initial]]\nrobot = 2\noffset = [-0.1, 0.05, 0.0]\n')


def summary(out):
    with open(Path(out) / "summary.json") as f:
        return json.load(f)


def reference(cfg, out):
    subprocess.run(_cmd("reference", "--config", cfg, "--out", out, "--no-figures"), check=True,
                   capture_output=True, cwd=ROOT, timeout=120)
    return summary(out)


def same(a, b):
    return all(a[k] == b[k] for k in ("P_ind", "P_form", "P_total")) and a["per_robot"] == b["per_robot"]


def wait_frames(sup_out_fleet_session, fleet, n_frames, timeout):
    """Wait until the live run has recorded n frames (via the truth key), bounded."""
    session, got = sup_out_fleet_session, []
    sub = session.declare_subscriber(wire.truth_key(fleet), lambda s: got.append(1))
    t_end = time.monotonic() + timeout
    try:
        while len(got) < n_frames and time.monotonic() < t_end:
            time.sleep(0.02)
    finally:
        sub.undeclare()
    return len(got) >= n_frames


def drill_hostile(fleet, tmp, realtime=False, hostile=True):
    """The single messages, the far-future pose, the flood and tests/chaos.py's fuzz during one run.

    ``hostile=False``: the same run without any of them (on the same fleet, so under the same machine
    load), to tell what the fuzz costs from what the load alone costs."""
    name = ("hostile" if hostile else "clean") + ("-rt" if realtime else "")
    cfg = tmp / f"{name}.toml"
    cfg.write_text(config_text(fleet.fleet, 10.0, realtime=realtime))
    sup = fleet.supervisor(cfg, tmp / name)
    inj, fuzz_out = None, "0"
    if hostile:
        chaos = subprocess.Popen([sys.executable, str(ROOT / "tests" / "chaos.py"), fleet.endpoint, fleet.fleet, "6",
                                  "4"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        inj = subprocess.run([sys.executable, str(Path(__file__)), "inject", fleet.endpoint, fleet.fleet, "4"],
                             capture_output=True, text=True, cwd=ROOT, timeout=60)
        fuzz_out, _ = chaos.communicate(timeout=60)
    out, err = sup.communicate(timeout=120)
    got = summary(tmp / name)
    ref = reference(tmp / f"{name}.toml", tmp / f"{name}-ref") if not realtime else None
    sent = None if inj is None else json.loads(inj.stdout.strip().splitlines()[-1]) if inj.returncode == 0 \
        else inj.stderr
    return {"sent": sent, "fuzz_messages": int(fuzz_out.strip() or 0), "missing_frames": got["missing_frames"],
            "supervisor_exit": sup.returncode, "bit_identical": same(got, ref) if ref else None,
            "rejected_messages": got["rejected_messages"], "rejected_by_reason": got["rejected_by_reason"],
            "rejected_by_process": got["rejected_by_process"], "tracker": got["tracker"],
            "late_commands": got["reliability"]["late_commands"], "load": os.getloadavg(),
            "alive": {n: p.poll() is None for n, p in fleet.procs.items()}, "rss_mb": fleet.rss(),
            "complete": got["complete"], "degraded": got["degraded"]}


def drill_agent_restart(fleet, tmp):
    cfg = tmp / "rejoin.toml"
    cfg.write_text(config_text(fleet.fleet, 8.0, realtime=True))
    sup = fleet.supervisor(cfg, tmp / "rejoin")
    session = node.open_session(connect=[fleet.endpoint])
    try:
        current_run(session, fleet.fleet)
        wait_frames(session, fleet.fleet, 60, 30)
    finally:
        session.close()
    fleet.kill("agent3")
    time.sleep(1.0)
    t_spawn = time.time()
    fleet.spawn_agent(3)
    sup.communicate(timeout=60)
    s = summary(tmp / "rejoin")
    resumed = [e for e in s["events"] if "robot 3 commands resumed" in e["event"]]
    return {"events": [e["event"] for e in s["events"]],
            "resume_s": resumed[0]["epoch_s"] - t_spawn if resumed else None,
            "missing_frames": s["missing_frames"], "error": s["error"], "summary": s}


def drill_router_restart(fleet, tmp, realtime, outage=1.0, duration=None):
    """The router killed 2 s into a run (60 frames) and started again ``outage`` s later.

    ``duration``: the run's length (default 8 s realtime, 20 s lockstep); a realtime run shorter than
    2 s + ``outage`` ends while no router is there."""
    name = ("router-rt" if realtime else "router-ls") + ("" if duration is None else f"-{duration:g}s")
    cfg = tmp / f"{name}.toml"
    if duration is None:
        duration = 8.0 if realtime else 20.0
    cfg.write_text(config_text(fleet.fleet, duration, realtime=realtime))
    sup = fleet.supervisor(cfg, tmp / name)
    session = node.open_session(connect=[fleet.endpoint])
    try:
        current_run(session, fleet.fleet)
        wait_frames(session, fleet.fleet, 60, 30)
    finally:
        session.close()
    t_kill = time.time()
    fleet.kill("router")
    time.sleep(outage)
    fleet.spawn_router()               # returns once the new router accepts connections
    t_back = time.time()
    out, err = sup.communicate(timeout=120)
    s = summary(tmp / name)
    res = {"supervisor_exit": sup.returncode, "error": s["error"], "events": [e["event"] for e in s["events"]],
           "reliability": s.get("reliability"), "summary": s, "outage_s": t_back - t_kill}
    if realtime:
        res["truth_frames_missing"] = sum(1 for e in s["degraded"] if "truth missing" in e)
        back = [e["epoch_s"] for e in s["events"] if "tracker 0 rejoined" in e["event"]]
        res["reconnect_s"] = back[0] - t_back if back else None
        resumed = [e["epoch_s"] for e in s["events"] if "commands resumed at frame" in e["event"]]
        res["resume_s"] = max(resumed) - t_back if len(resumed) == s["robots"] else None
    else:
        res["bit_identical"] = same(s, reference(cfg, tmp / f"{name}-ref")) if s["error"] is None else False
    return res


def sweep_text(fleet, duration, realtime=False):
    """A sweep of two runs (topologies F then A) on the drills' fleet."""
    return config_text(fleet, duration, realtime) + '[sweep]\ntopologies = ["F", "A"]\n'


def drill_tracker_restart_in_sweep(fleet, tmp, gap=1.0, timeout=120):
    """A sweep of two lockstep runs; the tracker SIGKILLed once the first run's record is written (the
    supervisor then draws its figures and moves on to the second run) and started again ``gap`` s later.

    Returns both runs' summaries against the reference runner's, the trackers' pids and what the second
    run's summary says (processes, events, complete)."""
    cfg = tmp / "sweep-restart.toml"
    cfg.write_text(sweep_text(fleet.fleet, 2.0))
    out = tmp / "sweep-restart"
    sup = fleet.supervisor(cfg, out, wait=60)
    first, second = out / "runs" / "F", out / "runs" / "A"
    old_pid = fleet.procs["tracker"].pid
    t_end = time.monotonic() + timeout
    while not (first / "record.npz").exists() and time.monotonic() < t_end and sup.poll() is None:
        time.sleep(0.01)
    killed_before_second = not (second / "record.npz").exists() and (first / "record.npz").exists()
    fleet.kill("tracker")
    time.sleep(gap)
    new_pid = fleet.spawn("tracker", "tracker", "--connect", fleet.endpoint, "--fleet", fleet.fleet).pid
    o, e = sup.communicate(timeout=timeout)
    ref = tmp / "sweep-restart-ref"
    subprocess.run(_cmd("sweep", "--config", cfg, "--out", ref, "--runner", "reference", "--no-figures",
                        "--no-run-figures"), check=True, capture_output=True, cwd=ROOT, timeout=120)
    runs = {}
    for name in ("F", "A"):
        got = summary(out / "runs" / name)
        trackers = [p["pid"] for p in got["processes"] if p["role"] == "tracker"]
        runs[name] = {"error": got["error"], "complete": got["complete"], "degraded": got["degraded"],
                      "events": [ev["event"] for ev in got["events"]], "tracker_pid": trackers[0] if trackers else None,
                      "agent_pids": sorted(p["pid"] for p in got["processes"] if p["role"] == "agent"),
                      "bit_identical": same(got, summary(ref / "runs" / name))}
    return {"supervisor_exit": sup.returncode, "stderr": e.strip().splitlines()[-3:], "old_tracker": old_pid,
            "new_tracker": new_pid, "killed_before_second": killed_before_second, "runs": runs}


def drill_two_supervisors(fleet, tmp):
    cfg = tmp / "two.toml"
    cfg.write_text(config_text(fleet.fleet, 6.0))
    first = fleet.supervisor(cfg, tmp / "two-a")
    session = node.open_session(connect=[fleet.endpoint])
    try:
        current_run(session, fleet.fleet)
    finally:
        session.close()
    second = fleet.supervisor(cfg, tmp / "two-b")
    o2, e2 = second.communicate(timeout=60)
    first.communicate(timeout=120)
    got = summary(tmp / "two-a")
    return {"second_exit": second.returncode, "second_stderr": e2.strip().splitlines()[-1:],
            "first_bit_identical": same(got, reference(cfg, tmp / "two-ref"))}


def drill_supervisor_killed(tmp):
    """A supervisor SIGKILLed in a long lockstep run: the next supervisor gets the fleet (default timeouts)."""
    fleet = Fleet(tmp, 4, f"relk{os.getpid()}")
    try:
        long, short = tmp / "killed.toml", tmp / "after.toml"
        long.write_text(config_text(fleet.fleet, 600.0))
        short.write_text(config_text(fleet.fleet, 2.0))
        first = fleet.supervisor(long, tmp / "killed")
        session = node.open_session(connect=[fleet.endpoint])
        try:
            current_run(session, fleet.fleet)
            wait_frames(session, fleet.fleet, 30, 30)
        finally:
            session.close()
        first.send_signal(signal.SIGKILL)
        first.communicate(timeout=10)
        t_kill = time.monotonic()
        second = fleet.supervisor(short, tmp / "after")
        out, err = second.communicate(timeout=120)
        got = summary(tmp / "after")
        return {"second_exit": second.returncode, "fleet_free_after_s": time.monotonic() - t_kill,
                "second_error": got["error"], "bit_identical": same(got, reference(short, tmp / "after-ref")),
                "alive": {n: p.poll() is None for n, p in fleet.procs.items()}}
    finally:
        fleet.stop()


def cpu_s(pid):
    """User + system CPU seconds of a process so far (None once it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


class PoseWatch:
    """Delivery of robot 2's real poses through the router, seen by one more client: per frame the
    delay from the tracker's stamp to arrival, and the largest burst (poses arriving within 5 ms)."""

    def __init__(self, endpoint, fleet):
        self.session = node.open_session(connect=[endpoint])
        self.got = {}
        self.run = None

        def on_sample(sample):
            t = time.time()
            if len(sample.payload) > wire.DATA_MAX or self.run is None:
                return
            try:
                k, _p, _ok, ts = wire.decode_pose(sample.payload.to_bytes(), self.run, 2, 1 << 30)
            except wire.Reject:
                return
            if ts is not None and ts > 1e9:                 # the tracker's stamp (the fuzz's junk has 0.0)
                self.got.setdefault(k, (ts, t))
        self.sub = self.session.declare_subscriber(wire.pose_key(fleet, 2), on_sample)

    def figures(self):
        if not self.got:
            return None
        delay = sorted(1000.0 * (t - ts) for ts, t in self.got.values())
        arrivals = sorted(t for _ts, t in self.got.values())
        burst = best = 1
        for a, b in zip(arrivals, arrivals[1:]):
            burst = burst + 1 if b - a < 0.005 else 1
            best = max(best, burst)
        return {"poses": len(delay), "delay_ms_p50": round(delay[len(delay) // 2], 1),
                "delay_ms_max": round(delay[-1], 1), "largest_burst": best}

    def close(self):
        node.close_quietly(self.sub)
        self.session.close()


def fuzz_cost(out_dir, pairs=3):
    """``pairs`` times: the realtime run without, then with the hostile messages, on one fleet. Per run:
    frames without a command, commands the tracker got after their frame, its late frames, CPU seconds of each process
    during the run, and robot 2's pose delivery (:class:`PoseWatch`)."""
    tmp = Path(out_dir or tempfile.mkdtemp(prefix="formation-fuzzcost-"))
    tmp.mkdir(parents=True, exist_ok=True)
    fleet = Fleet(tmp, 4, f"relf{os.getpid()}", env=LIVE_ENV)
    rows = []
    try:
        for n in range(pairs):
            for hostile in (False, True):
                sub = tmp / f"{n}-{'hostile' if hostile else 'clean'}"
                sub.mkdir()
                cpu0 = {name: cpu_s(p.pid) for name, p in fleet.procs.items()}
                watch = PoseWatch(fleet.endpoint, fleet.fleet)

                def follow(w=watch):
                    found = current_run(w.session, fleet.fleet, wait=30)
                    w.run = found[0] if found else None
                th = threading.Thread(target=follow, daemon=True)
                th.start()
                r = drill_hostile(fleet, sub, realtime=True, hostile=hostile)
                th.join(1)
                delivery = watch.figures()
                watch.close()
                cpu1 = {name: cpu_s(p.pid) for name, p in fleet.procs.items()}
                rows.append({"run": sub.name, "load": round(r["load"][0], 1),
                             "missing_frames": sum(r["missing_frames"].values()),
                             "missing_by_robot": r["missing_frames"], "late_commands": r["late_commands"],
                             "late_frames": r["tracker"].get("late_frames"), "rejected": r["rejected_messages"],
                             "cpu_s": {k: round(cpu1[k] - cpu0[k], 2) for k in cpu0
                                       if cpu0[k] is not None and cpu1.get(k) is not None},
                             "pose_delivery": delivery, "rss_mb": {k: round(v) for k, v in r["rss_mb"].items()}})
    finally:
        fleet.stop()
    return rows


def measure(out_dir):
    tmp = Path(out_dir or tempfile.mkdtemp(prefix="formation-rel-"))
    tmp.mkdir(parents=True, exist_ok=True)
    fleet = Fleet(tmp, 4, f"rel{os.getpid()}", env=LIVE_ENV)
    try:
        res = {"hostile": drill_hostile(fleet, tmp),
               "clean_realtime": drill_hostile(fleet, tmp, realtime=True, hostile=False),
               "hostile_realtime": drill_hostile(fleet, tmp, realtime=True),
               "agent_restart": drill_agent_restart(fleet, tmp),
               "router_restart_lockstep": drill_router_restart(fleet, tmp, realtime=False),
               "router_restart_realtime": drill_router_restart(fleet, tmp, realtime=True),
               "two_supervisors": drill_two_supervisors(fleet, tmp),
               "tracker_restart_in_sweep": drill_tracker_restart_in_sweep(fleet, tmp)}
        res["rss_mb_end"] = fleet.rss()
    finally:
        fleet.stop()
    res["supervisor_killed"] = drill_supervisor_killed(tmp)
    for drill in res.values():
        if isinstance(drill, dict):
            drill.pop("summary", None)
    return res


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    i = sub.add_parser("inject")
    i.add_argument("endpoint")
    i.add_argument("fleet")
    i.add_argument("seconds", type=float)
    i.add_argument("--flood-kb", type=int, default=900)
    m = sub.add_parser("measure")
    m.add_argument("--out")
    f = sub.add_parser("fuzzcost")
    f.add_argument("--pairs", type=int, default=3)
    f.add_argument("--out")
    a = p.parse_args()
    if a.cmd == "inject":
        print(json.dumps(inject(a.endpoint, a.fleet, a.seconds, a.flood_kb)))
    elif a.cmd == "fuzzcost":
        for row in fuzz_cost(a.out, a.pairs):
            print(json.dumps(row), flush=True)
    else:
        print(json.dumps(measure(a.out), indent=1, default=str))


if __name__ == "__main__":
    main()
