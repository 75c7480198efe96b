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

The frame number travels in the first 4 bytes of each payload; the rest is padding.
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
    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    key = "listen/endpoints" if mode == "router" else "connect/endpoints"
    conf.insert_json5(key, json.dumps([endpoint]))
    return zenoh.open(conf)


_DIRECT = False


def _cb(fn):
    """The callback as given (zenoh-python runs it on a Python thread of its own per subscriber, the
    default), or with ``--direct`` on Zenoh's network thread (``indirect=False``)."""
    import zenoh
    return zenoh.handlers.Callback(fn, indirect=False) if _DIRECT else fn


def _payload(k, size):
    return k.to_bytes(4, "little") + bytes(size - 4)


def _frame(payload) -> int:
    return int.from_bytes(payload.to_bytes()[:4], "little")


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
    s = _session(a.endpoint)
    err_pub = s.declare_publisher(f"formation/{FLEET}/robot/{i + 1}/error")
    cmd_pub = s.declare_publisher(f"formation/{FLEET}/robot/{i + 1}/cmd")
    lock = threading.Lock()
    state = {"pose": -1, "next": 0}
    got = {}                                  # frame -> neighbours' errors in

    def try_cmd():
        k = state["next"]
        if state["pose"] == k and len(got.get(k, ())) == len(nbrs):
            got.pop(k, None)
            state["next"] = k + 1
            cmd_pub.put(_payload(k, sz["cmd"]))

    def on_pose(sample):
        k = _frame(sample.payload)
        err_pub.put(_payload(k, sz["error"]))
        with lock:
            state["pose"] = k
            try_cmd()

    def on_error(sample):
        k = _frame(sample.payload)
        with lock:
            got.setdefault(k, set()).add(str(sample.key_expr))
            try_cmd()

    subs = [s.declare_subscriber(f"formation/{FLEET}/robot/{i + 1}/pose", _cb(on_pose))]
    subs += [s.declare_subscriber(f"formation/{FLEET}/robot/{j + 1}/error", _cb(on_error)) for j in nbrs]
    token = s.liveliness().declare_token(f"formation/{FLEET}/alive/agent/{i + 1}")
    _wait_end(s, (*subs, token, err_pub, cmd_pub))


def role_supervisor(a):
    s = _session(a.endpoint)
    n = [0]
    subs = [s.declare_subscriber(f"formation/{FLEET}/truth", _cb(lambda _s: n.__setitem__(0, n[0] + 1))),
            s.declare_subscriber(f"formation/{FLEET}/robot/*/cmd", _cb(lambda _s: None))]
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

    def publish(k):
        for i in range(m):
            pubs[i].put(_payload(k, sz["pose"]))
        truth.put(_payload(k, sz["truth"]))

    def on_cmd(sample):
        k = _frame(sample.payload)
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

    sub = s.declare_subscriber(f"formation/{FLEET}/robot/*/cmd", _cb(on_cmd))
    t0 = time.perf_counter()
    publish(0)
    ok = finished.wait(RUN_TIMEOUT)
    wall = time.perf_counter() - t0
    print(json.dumps({"robots": m, "frames": state["k"] if not ok else frames, "wall_s": wall,
                      "frames_per_s": frames / wall if ok else None,
                      "error": None if ok else f"stalled at frame {state['k']}"}), flush=True)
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


def measure(robots, frames=600, preset=None, generator="ring", direct=False) -> dict:
    """Run the floor once; returns ``{"robots", "frames", "wall_s", "frames_per_s", "error"}``.

    ``direct``: every callback on Zenoh's network thread (``indirect=False``) instead of the
    per-subscriber Python thread zenoh-python uses by default."""
    if preset is None and generator is None:
        generator = "ring"
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    base = [sys.executable, os.path.abspath(__file__), "role", "--endpoint", endpoint, "--robots", str(robots),
            "--frames", str(frames)] + (["--preset", preset] if preset else ["--generator", generator]) + (
            ["--direct"] if direct else [])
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
    try:
        procs += [subprocess.Popen(base + ["--name", "agent", "--id", str(i)], env=env, stdin=subprocess.DEVNULL)
                  for i in range(robots)]
        procs.append(subprocess.Popen(base + ["--name", "supervisor"], env=env, stdin=subprocess.DEVNULL))
        tracker = subprocess.Popen(base + ["--name", "tracker"], env=env, stdin=subprocess.DEVNULL,
                                   stdout=subprocess.PIPE, text=True)
        procs.append(tracker)
        out, _ = tracker.communicate(timeout=START_TIMEOUT + RUN_TIMEOUT + 10)
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        return json.loads(lines[-1]) if lines else {"robots": robots, "error": "the floor tracker printed nothing"}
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
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.cmd == "role":
        global _DIRECT
        _DIRECT = a.direct
        if a.preset is None and a.generator is None:
            a.generator = "ring"
        {"router": role_router, "tracker": role_tracker, "agent": role_agent,
         "supervisor": role_supervisor}[a.name](a)
        return 0
    res = measure(a.robots, a.frames, a.preset, a.generator, a.direct)
    if a.json:
        print(json.dumps(res))
    elif res.get("error"):
        print(f"floor: error: {res['error']}", file=sys.stderr)
    else:
        print(f"floor: {a.robots} robots, {res['frames']} frames in {res['wall_s']:.2f} s: "
              f"{res['frames_per_s']:.0f} frames/s")
    return 1 if res.get("error") else 0


if __name__ == "__main__":
    sys.exit(main())
