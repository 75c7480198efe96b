"""The floor: the lockstep message pattern of `formation` with no control work at all.

    .venv/bin/python tools/floor.py --robots 4 [--frames 600] [--preset E | --generator ring] [--json]

Router, tracker, one agent per robot and a listening supervisor, each its own OS process, on
the same Zenoh keys with payloads of the same sizes as the real system (sizes taken from
:mod:`formation.wire`). Per frame k: the tracker puts every robot's pose and the truth; agent i
puts its error at once, and its command once it holds its own pose and the error of every robot
it receives from (the topology's in-neighbours, as in the real system); the tracker starts frame
k+1 when every command of frame k is in. There is no decoding, validation, control, recording
or main-thread hand-off: all work happens in Zenoh's callbacks, so this is what Python over
Zenoh allows for the pattern on this machine. `tools/bench.py` reports the project's lockstep
frames/s as a ratio to this floor, measured in the same run.

With ``--realtime [--rate HZ]`` the tracker publishes each frame on the wall clock instead of
waiting, and each agent puts its command at once on its pose (as the project's realtime agents
do, from the newest neighbour errors held): the tracker reports late frames (published more than
a frame period after their time), missing commands (a robot's command of frame k not in when frame
k + 1 starts) and the pose -> command latency percentiles, what `formation run` reports in
realtime. Every run also reports the CPU time of each role per frame (from /proc, over the frames
only: from the tracker's first frame to its last).

The frame number travels in the first 4 bytes of each payload; the rest is padding. With
``--wire`` every payload is instead a real message of :mod:`formation.wire` (fixed numbers), and
every role decodes and checks each message it receives with the project's own decoders
(``decode_pose``, ``decode_exchange``, ``decode_cmd_on``, ``decode_truth``) and encodes what it
sends with its encoders: the per-message work the wire contract makes unavoidable, still with no
control, body step or recording. ``--work`` adds the project's own pure work on top of that: each
agent runs its :class:`agents.robot.RobotBrain` (sensing, event trigger, coupled law, compensator),
the tracker its :class:`tracker.lab.Lab` (camera, perturbations, body step; the truth of a frame
goes out with its commands, as in the tracker), and the supervisor its
:class:`supervisor.recorder.Recorder`: the project without its process shell (the run protocol,
counters, re-sends, liveliness checks, the main threads). The ladder floor -> ``--wire`` ->
``--work`` -> project tells how much of the gap is the wire format, how much the control and
recording work, and how much the shell (``tools/cpu_split.py --ladder``).
Prints ``frames/s`` (or one JSON object with ``--json``). Every wait is bounded.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

FLEET = "floor"
START_TIMEOUT = 30.0      # s for every process to be up
RUN_TIMEOUT = 300.0       # s for the whole run


def _sizes(m, k=1000):
    """Payload sizes (bytes) of pose, error, cmd and truth messages at frame k, from the wire module."""
    import numpy as np
    from formation import wire
    run, ts = "0123abcd", time.time()
    pose = len(wire.encode_pose(run, k, 1, (0.1, 0.2, 0.3), True, ts))
    error = len(wire.encode_error(run, k, 1, (0.1, 0.2, 0.3, 0.4), ts))
    cmd = len(wire.encode_cmd(run, k, 1, 0.1, 0.2, (0.1, 0.2, 0.3), (0.1, 0.2, 0.3, 0.4), ts))
    q = np.full((m, 3), 0.1)
    truth = len(wire.encode_truth(run, k, q, q, np.ones(m, bool), ts, np.full((m, 2), 0.1), np.ones(m, bool)))
    return {"pose": pose, "error": error, "cmd": cmd, "truth": truth}


def _in_neighbours(m, preset, generator):
    from formation import topology
    A = topology.preset(preset, m) if preset else topology.generate(generator, m)
    return [topology.in_neighbours(A, i) for i in range(m)]


def _session(endpoint, mode="client"):
    """A session on ``endpoint``: the router listens there, a client connects. A ``"peer"`` (``--p2p``
    agents) connects to the router too, listens on a port of its own and learns the other peers from
    the router's gossip, so messages between peers take direct links."""
    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    key = "listen/endpoints" if mode == "router" else "connect/endpoints"
    conf.insert_json5(key, json.dumps([endpoint]))
    if mode == "peer":
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
        conf.insert_json5("scouting/gossip/enabled", "true")
        conf.insert_json5("scouting/gossip/autoconnect", json.dumps({"peer": ["router", "peer"]}))
    return zenoh.open(conf)


_DIRECT = False


def _cb(fn):
    """The callback as given (zenoh-python runs it on a Python thread of its own per subscriber, the
    default), or with ``--direct`` on Zenoh's network thread (``indirect=False``)."""
    import zenoh
    return zenoh.handlers.Callback(fn, indirect=False) if _DIRECT else fn


def _payload(k, size):
    return k.to_bytes(4, "little") + bytes(size - 4)


def _frame(sample) -> int:
    return int.from_bytes(sample.payload.to_bytes()[:4], "little")


WIRE_RUN = "0123abcd"     # the run id of ``--wire`` messages


def _scenario(a):
    """``--work``: the scenario of the run `tools/cpu_split.py` measures (one robot displaced), with
    enough frames for ``a.frames``."""
    from formation import config, scenario
    topology = f'preset = "{a.preset}"' if a.preset else f'generator = "{a.generator}"'
    text = (f'[experiment]\nduration = {a.frames / 30 + 1:.3f}\nmode = "{"realtime" if a.realtime else "lockstep"}"\n'
            f'[topology]\n{topology}\n[trajectory]\nrobots = {a.robots}\n'
            f'[[initial]]\nrobot = 1\noffset = [-0.1, 0.05, 0.0]\n')
    return scenario.build(config.resolve(config.parse_text(text, "floor")))


# ---------------------------------------------------------------- roles (each its own process)
def role_router(a):
    s = _session(a.endpoint, "router")
    _wait_end(s)


def _wait_end(s, extra=()):
    done = threading.Event()
    sub = s.declare_subscriber(f"{FLEET}/end", lambda _s: done.set())
    done.wait(RUN_TIMEOUT)
    for e in (sub, *extra):
        e.undeclare()
    s.close()


def role_agent(a):
    i = a.id
    nbrs = _in_neighbours(a.robots, a.preset, a.generator)[i]
    sz = _sizes(a.robots)
    s = _session(a.endpoint, "peer" if a.p2p else "client")
    err_pub = s.declare_publisher(f"formation/{FLEET}/robot/{i + 1}/error")
    cmd_pub = s.declare_publisher(f"formation/{FLEET}/robot/{i + 1}/cmd")
    lock = threading.Lock()
    state = {"pose": -1, "next": 0}
    got = {}                                  # frame -> neighbours' errors in

    me = i + 1
    if a.wire:
        from formation import wire
    if a.work:
        from agents.robot import RobotBrain
        brain = RobotBrain(_scenario(a), i, a.realtime)

        def emit(outputs):
            ts = time.time()
            for out in outputs:
                if out[0] == "error":
                    err_pub.put(wire.encode_error(WIRE_RUN, out[1], me, out[2], ts))
                elif out[0] == "hold":
                    err_pub.put(wire.encode_hold(WIRE_RUN, out[1], me))
                else:
                    _, k, v, omega, p, x = out
                    cmd_pub.put(wire.encode_cmd(WIRE_RUN, k, me, v, omega, p, x, ts))

        def on_pose_work(sample):
            k, p, ok, _ts = wire.decode_pose(sample.payload.to_bytes(), WIRE_RUN, me, a.frames)
            with lock:
                emit(brain.on_pose(k, p, ok)[0])

        def on_error_work(sample, j):
            payload = sample.payload.to_bytes()
            k, x, _ts = wire.decode_exchange(payload, WIRE_RUN, j + 1, a.frames)
            with lock:
                emit(brain.on_error(j, k, x, len(payload))[0])

        s_pose = [s.declare_subscriber(f"formation/{FLEET}/robot/{i + 1}/pose", _cb(on_pose_work))]
        s_err = [s.declare_subscriber(f"formation/{FLEET}/robot/{j + 1}/error",
                                      _cb(lambda smp, j=j: on_error_work(smp, j))) for j in nbrs]
        token = s.liveliness().declare_token(f"formation/{FLEET}/alive/agent/{i + 1}")
        _wait_end(s, (*s_pose, *s_err, token, err_pub, cmd_pub))
        return
    if a.wire:
        xi, pose = (0.1, 0.2, 0.3, 0.4), (0.1, 0.2, 0.3)
        pose_frame = lambda smp: wire.decode_pose(smp.payload.to_bytes(), WIRE_RUN, me, a.frames)[0]  # noqa: E731
        err_frame = lambda smp, j: wire.decode_exchange(smp.payload.to_bytes(), WIRE_RUN, j + 1, a.frames)[0]  # noqa: E731
        error_msg = lambda k: wire.encode_error(WIRE_RUN, k, me, xi, time.time())  # noqa: E731
        cmd_msg = lambda k: wire.encode_cmd(WIRE_RUN, k, me, 0.1, 0.2, pose, xi, time.time())  # noqa: E731
    else:
        pose_frame, err_frame = _frame, (lambda smp, _j: _frame(smp))
        error_msg = (lambda k: _payload(k, sz["error"]))  # noqa: E731
        cmd_msg = (lambda k: _payload(k, sz["cmd"]))  # noqa: E731

    def try_cmd():
        k = state["next"]
        if state["pose"] == k and len(got.get(k, ())) == len(nbrs):
            got.pop(k, None)
            state["next"] = k + 1
            cmd_pub.put(cmd_msg(k))

    def on_pose(sample):
        k = pose_frame(sample)
        err_pub.put(error_msg(k))
        if a.realtime:                         # realtime: the command at once, from what is held
            cmd_pub.put(cmd_msg(k))
            return
        with lock:
            state["pose"] = k
            try_cmd()

    def on_error(sample, j):
        k = err_frame(sample, j)
        if a.realtime:
            return
        with lock:
            got.setdefault(k, set()).add(j)
            try_cmd()

    subs = [s.declare_subscriber(f"formation/{FLEET}/robot/{i + 1}/pose", _cb(on_pose))]
    subs += [s.declare_subscriber(f"formation/{FLEET}/robot/{j + 1}/error", _cb(lambda smp, j=j: on_error(smp, j)))
             for j in nbrs]
    token = s.liveliness().declare_token(f"formation/{FLEET}/alive/agent/{i + 1}")
    _wait_end(s, (*subs, token, err_pub, cmd_pub))


def role_supervisor(a):
    s = _session(a.endpoint)
    n = [0]
    m, frames = a.robots, a.frames
    if a.wire:
        from formation import wire
    if a.work:
        from supervisor.recorder import Recorder
        rec, lock = Recorder(_scenario(a)), threading.Lock()

        def on_truth(smp):
            k, q, z, ok, _ts, c, ca = wire.decode_truth(smp.payload.to_bytes(), WIRE_RUN, m, frames)
            with lock:
                rec.on_truth(k, q, z, ok, c, ca)

        def on_cmd(smp):
            i, k, v, w, p, x, _ts = wire.decode_cmd_on(str(smp.key_expr), smp.payload.to_bytes(), WIRE_RUN, m, frames)
            with lock:
                rec.on_cmd(i, k, v, w, p, x)
    elif a.wire:
        on_truth = lambda smp: wire.decode_truth(smp.payload.to_bytes(), WIRE_RUN, m, frames)  # noqa: E731
        on_cmd = lambda smp: wire.decode_cmd_on(str(smp.key_expr), smp.payload.to_bytes(), WIRE_RUN, m,  # noqa: E731
                                                frames)
    else:
        on_truth, on_cmd = (lambda _s: n.__setitem__(0, n[0] + 1)), (lambda _s: None)
    subs = [s.declare_subscriber(f"formation/{FLEET}/truth", _cb(on_truth)),
            s.declare_subscriber(f"formation/{FLEET}/robot/*/cmd", _cb(on_cmd))]
    token = s.liveliness().declare_token(f"formation/{FLEET}/alive/supervisor/0")
    _wait_end(s, (*subs, token))


def role_tracker(a):
    m, frames = a.robots, a.frames
    sz = _sizes(m)
    s = _session(a.endpoint)
    pubs = [s.declare_publisher(f"formation/{FLEET}/robot/{i + 1}/pose") for i in range(m)]
    truth = s.declare_publisher(f"formation/{FLEET}/truth")
    alive = set()
    up = threading.Event()

    def on_alive(sample):
        alive.add(str(sample.key_expr))
        if len(alive) == m + 1:
            up.set()

    watch = s.liveliness().declare_subscriber(f"formation/{FLEET}/alive/**", on_alive, history=True)
    if not up.wait(START_TIMEOUT):
        print(json.dumps({"error": f"only {len(alive)} of {m + 1} processes came up"}), flush=True)
        s.put(f"{FLEET}/end", b"")
        watch.undeclare()
        s.close()
        return
    time.sleep(0.3)                           # let every subscription reach the router
    lock = threading.Lock()
    state = {"k": 0, "n": 0}
    finished = threading.Event()

    if a.wire:
        import numpy as np
        from formation import wire
        c = np.full((m, 2), 0.1)
    if a.work:
        from tracker.lab import Lab
        lab = Lab(_scenario(a))
        v, w, have = np.zeros(m), np.zeros(m), np.zeros(m, bool)
        frame, work_lock = [None], threading.Lock()

        def publish(k):
            ts = time.time()
            frame[0] = f = lab.frame(k)
            zl, okl = f[1].tolist(), f[2].tolist()
            for i in range(m):
                pubs[i].put(wire.encode_pose(WIRE_RUN, k, i + 1, zl[i], okl[i], ts))

        def cmd_frame(smp):
            """Take the command; the m-th of frame k sends the truth of k and steps the bodies."""
            i, k, vi, wi, _p, _x, _ts = wire.decode_cmd_on(str(smp.key_expr), smp.payload.to_bytes(),
                                                           WIRE_RUN, m, frames)
            with work_lock:
                if k != state["k"] or have[i]:
                    return -1
                have[i], v[i], w[i] = True, vi, wi
                if have.all():
                    c[:, 0], c[:, 1] = v, w
                    truth.put(wire.encode_truth(WIRE_RUN, k, *frame[0], time.time(), c, have))
                    lab.step(v, w)
                    have[:] = False
            return k
    elif a.wire:
        q, ok = np.full((m, 3), 0.1), np.ones(m, bool)
        cmd_frame = lambda smp: wire.decode_cmd_on(str(smp.key_expr), smp.payload.to_bytes(), WIRE_RUN, m,  # noqa: E731
                                                   frames)[1]

        def publish(k):
            ts = time.time()
            for i in range(m):
                pubs[i].put(wire.encode_pose(WIRE_RUN, k, i + 1, (0.1, 0.2, 0.3), True, ts))
            truth.put(wire.encode_truth(WIRE_RUN, k, q, q, ok, ts, c, ok))
    else:
        cmd_frame = _frame

        def publish(k):
            for i in range(m):
                pubs[i].put(_payload(k, sz["pose"]))
            truth.put(_payload(k, sz["truth"]))

    def on_cmd(sample):
        k = cmd_frame(sample)
        with lock:
            if k != state["k"]:
                return
            state["n"] += 1
            if state["n"] < m:
                return
            state["k"], state["n"] = k + 1, 0
        if k + 1 == frames:
            finished.set()
        else:
            publish(k + 1)

    def lockstep():
        """Frame k + 1 as soon as every command of frame k is in (:func:`on_cmd`)."""
        sub = s.declare_subscriber(f"formation/{FLEET}/robot/*/cmd", _cb(on_cmd))
        print(json.dumps({"event": "start"}), flush=True)
        t0 = time.perf_counter()
        publish(0)
        ok = finished.wait(RUN_TIMEOUT)
        wall = time.perf_counter() - t0
        print(json.dumps({"event": "end"}), flush=True)
        return sub, {"robots": m, "frames": state["k"] if not ok else frames, "wall_s": wall,
                     "frames_per_s": frames / wall if ok else None,
                     "error": None if ok else f"stalled at frame {state['k']}"}

    def realtime():
        """Frames on the wall clock; every command counted against its frame's publication time."""
        t_pub, got, lat = [0.0] * frames, [0] * frames, []

        def on_cmd_rt(sample):
            now = time.perf_counter()
            k = cmd_frame(sample)
            with lock:
                if 0 <= k < frames:
                    got[k] += 1
                    lat.append(1000.0 * (now - t_pub[k]))

        sub = s.declare_subscriber(f"formation/{FLEET}/robot/*/cmd", _cb(on_cmd_rt))
        print(json.dumps({"event": "start"}), flush=True)
        dt = 1.0 / a.rate
        t0 = time.perf_counter() + dt
        late = missing = 0
        for k in range(frames + 1):
            wait = t0 + k * dt - time.perf_counter()
            if wait > 0:
                finished.wait(wait)            # never set: a bounded sleep
            with lock:
                if k > 0:
                    missing += m - got[k - 1]
                if k == frames:
                    break
                if time.perf_counter() - (t0 + k * dt) > dt:
                    late += 1
                t_pub[k] = time.perf_counter()
            publish(k)
        wall = time.perf_counter() - t0
        print(json.dumps({"event": "end"}), flush=True)
        with lock:                             # a late command may still be counted
            ordered = sorted(lat)
        pct = (lambda q: ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else None)
        return sub, {"robots": m, "frames": frames, "wall_s": wall, "frames_per_s": None, "realtime": True,
                     "rate_hz": a.rate, "late_frames": late, "missing_cmds": missing,
                     "p50_ms": pct(0.50), "p99_ms": pct(0.99), "error": None}

    sub, result = realtime() if a.realtime else lockstep()
    if a.work and result["error"] is None:
        result["q_last"] = lab.q.tolist()     # the bodies after the last frame's step (checked by the tests)
    print(json.dumps(result), flush=True)
    s.put(f"{FLEET}/end", b"")
    time.sleep(0.2)
    for e in (sub, watch, truth, *pubs):
        e.undeclare()
    s.close()


# ---------------------------------------------------------------- the launcher
def _free_port():
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        return sk.getsockname()[1]


TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid) -> float:
    """User + system CPU seconds of process ``pid`` so far (from /proc); 0.0 once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / TICK


def cpu_per_frame(before, after, frames) -> dict:
    """CPU ms per frame of each role from two ``{name: cpu s}`` snapshots; agents as their mean and max."""
    used = {n: 1000.0 * (after[n] - before[n]) / frames for n in before}
    agents = [v for n, v in used.items() if n.startswith("agent")]
    out = {n: v for n, v in used.items() if not n.startswith("agent")}
    out.update(agent_mean=sum(agents) / len(agents) if agents else None, agent_max=max(agents, default=None),
               total=sum(used.values()))
    return out


def measure(robots, frames=600, preset=None, generator="ring", direct=False, realtime=False, rate=30.0,
            p2p=False, wire=False, work=False) -> dict:
    """Run the floor once; returns ``{"robots", "frames", "wall_s", "frames_per_s", "cpu_ms_per_frame",
    "error"}`` (and with ``realtime`` the late frames, missing commands and latency percentiles).

    ``direct``: every callback on Zenoh's network thread (``indirect=False``) instead of the
    per-subscriber Python thread zenoh-python uses by default. ``cpu_ms_per_frame``: each role's
    CPU per frame over the frames only (:func:`cpu_per_frame`). ``wire``: real :mod:`formation.wire`
    messages, encoded and decoded by every role; ``work``: the project's pure work on them too (see the
    module's docstring)."""
    if preset is None and generator is None:
        generator = "ring"
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    base = [sys.executable, os.path.abspath(__file__), "role", "--endpoint", endpoint, "--robots", str(robots),
            "--frames", str(frames)] + (["--preset", preset] if preset else ["--generator", generator]) + (
            ["--direct"] if direct else []) + (["--realtime", "--rate", str(rate)] if realtime else []) + (
            ["--p2p"] if p2p else []) + (["--wire"] if wire else []) + (
            ["--work"] if work else [])
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    procs = [subprocess.Popen(base + ["--name", "router"], env=env, stdin=subprocess.DEVNULL)]
    t_end = time.monotonic() + START_TIMEOUT
    port = int(endpoint.rsplit(":", 1)[1])
    while time.monotonic() < t_end:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            break
        except OSError:
            time.sleep(0.05)
    names = ["router"]
    try:
        procs += [subprocess.Popen(base + ["--name", "agent", "--id", str(i)], env=env, stdin=subprocess.DEVNULL)
                  for i in range(robots)]
        procs.append(subprocess.Popen(base + ["--name", "supervisor"], env=env, stdin=subprocess.DEVNULL))
        tracker = subprocess.Popen(base + ["--name", "tracker"], env=env, stdin=subprocess.DEVNULL,
                                   stdout=subprocess.PIPE, text=True)
        procs.append(tracker)
        names += [f"agent{i + 1}" for i in range(robots)] + ["supervisor", "tracker"]
        snaps, result = {}, None
        killer = threading.Timer(START_TIMEOUT + RUN_TIMEOUT + 10, tracker.kill)   # bounds the reads below
        killer.start()
        try:
            for line in tracker.stdout:
                if not line.startswith("{"):
                    continue
                msg = json.loads(line)
                if msg.get("event") in ("start", "end"):
                    snaps[msg["event"]] = {n: cpu_seconds(p.pid) for n, p in zip(names, procs)}
                else:
                    result = msg
        finally:
            killer.cancel()
            tracker.wait()
        if result is None:
            return {"robots": robots, "error": "the floor tracker printed nothing"}
        if result.get("error") is None and len(snaps) == 2:
            result["cpu_ms_per_frame"] = cpu_per_frame(snaps["start"], snaps["end"], result["frames"])
        return result
    finally:
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd")
    r = sub.add_parser("role")
    r.add_argument("--name", required=True, choices=["router", "tracker", "agent", "supervisor"])
    r.add_argument("--id", type=int, default=0)
    for p in (ap, r):
        p.add_argument("--robots", type=int, default=4)
        p.add_argument("--frames", type=int, default=600)
        g = p.add_mutually_exclusive_group()
        g.add_argument("--preset", default=None, help="topology preset A..F (4 robots)")
        g.add_argument("--generator", default=None, help="topology generator (default ring)")
    r.add_argument("--endpoint", required=True)
    for p in (ap, r):
        p.add_argument("--direct", action="store_true",
                       help="callbacks on Zenoh's network thread (indirect=False), not zenoh-python's own thread")
        p.add_argument("--realtime", action="store_true", help="frames on the wall clock (see above)")
        p.add_argument("--p2p", action="store_true",
                       help="agents as Zenoh peers with direct links between them (the router for discovery, "
                            "the tracker and the supervisor)")
        p.add_argument("--rate", type=float, default=30.0, help="realtime frame rate, Hz")
        p.add_argument("--wire", action="store_true",
                       help="real formation.wire messages, encoded and decoded (checked) by every role")
        p.add_argument("--work", action="store_true",
                       help="--wire plus the project's pure work: RobotBrain, Lab, Recorder (see above)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    a.wire = a.wire or a.work
    if a.work and a.realtime:
        ap.error("--work is lockstep only (realtime bodies move on the wall clock: the tracker's own loop)")
    if a.cmd == "role":
        global _DIRECT
        _DIRECT = a.direct
        if a.preset is None and a.generator is None:
            a.generator = "ring"
        {"router": role_router, "tracker": role_tracker, "agent": role_agent,
         "supervisor": role_supervisor}[a.name](a)
        return 0
    res = measure(a.robots, a.frames, a.preset, a.generator, a.direct, a.realtime, a.rate, a.p2p, a.wire, a.work)
    if a.json:
        print(json.dumps(res))
    elif res.get("error"):
        print(f"floor: error: {res['error']}", file=sys.stderr)
    else:
        cpu = res.get("cpu_ms_per_frame") or {}
        split = ", ".join(f"{n} {cpu[n]:.2f}" for n in ("router", "tracker", "agent_mean", "supervisor", "total")
                          if cpu.get(n) is not None)
        if a.realtime:
            print(f"floor: {a.robots} robots, {res['frames']} frames at {a.rate:g} Hz: {res['late_frames']} late "
                  f"frames, {res['missing_cmds']} missing commands, pose->command p50 {res['p50_ms']:.2f} / "
                  f"p99 {res['p99_ms']:.2f} ms")
        else:
            print(f"floor: {a.robots} robots, {res['frames']} frames in {res['wall_s']:.2f} s: "
                  f"{res['frames_per_s']:.0f} frames/s")
        print(f"floor: CPU ms per frame: {split}")
    return 1 if res.get("error") else 0


if __name__ == "__main__":
    sys.exit(main())
