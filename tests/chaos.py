"""Publish garbage on every key of a fleet for a while (used by the runtime tests).

    python tests/chaos.py ENDPOINT FLEET SECONDS ROBOTS

Random bytes, non-maps, wrong types, NaN and inf, wrong run ids, negative and far
future frames, robot ids that do not exist, and payload/key robot mismatches.
It learns the current run id from the supervisor's config queryable, so the
messages with the right run id are caught by value checks, not by the run check.
Messages with the right run id, frame and robot and finite values would be
indistinguishable from real ones (that is for Zenoh access control), so none
are sent. Prints the number of messages published.
"""
import math
import os
import random
import sys
import time

import msgpack

from formation import node, wire


def variants(run, robot, k):
    nan, inf = math.nan, math.inf
    yield os.urandom(random.randint(0, 64))
    yield msgpack.packb([1, 2, 3])
    yield msgpack.packb("hello")
    yield b"\xc1\xc1\xc1"
    yield msgpack.packb({"r": run, "k": "seven", "i": robot, "p": "x", "x": None, "v": [], "w": {}})
    yield msgpack.packb({"r": run, "k": k, "i": robot, "p": [nan, 0.0, 0.0], "ok": True, "ts": 0.0,
                         "x": [0.0, nan, 0.0, 0.0], "v": nan, "w": 0.0, "q": [nan] * 12, "z": [0.0] * 12})
    yield msgpack.packb({"r": run, "k": k, "i": robot, "p": [inf, 0.0, 0.0], "ok": True, "ts": 0.0,
                         "x": [inf, 0.0, 0.0, 0.0], "v": 0.1, "w": inf})
    yield msgpack.packb({"r": "deadbeef", "k": k, "i": robot, "p": [0.0, 0.0, 0.0], "ok": True, "ts": 0.0,
                         "x": [0.1, 0.1, 0.0, 0.0], "v": 0.1, "w": 0.5, "q": [0.0] * 12, "z": [0.0] * 12,
                         "op": "start"})
    yield msgpack.packb({"r": run, "k": -3, "i": robot, "p": [0.0, 0.0, 0.0], "ok": True, "ts": 0.0,
                         "x": [0.1, 0.1, 0.0, 0.0], "v": 0.1, "w": 0.5})
    yield msgpack.packb({"r": run, "k": k + 10_000, "i": robot, "x": [0.1, 0.1, 0.0, 0.0], "ts": 0.0})
    yield msgpack.packb({"r": run, "k": k, "i": robot + 100, "p": [0.0, 0.0, 0.0], "ok": True, "ts": 0.0,
                         "x": [0.1, 0.1, 0.0, 0.0], "v": 0.1, "w": 0.5, "p3": 1})
    yield msgpack.packb({"r": run, "op": "prepare", "cfg": {"gains": "none"}})
    yield msgpack.packb({"r": run, "op": "perturb", "list": [{"t": "soon", "robot": 99}]})
    yield b"\x00" * 2000


def main():
    endpoint, fleet, seconds, robots = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
    session = node.open_session(connect=[endpoint])
    keys = []
    for i in list(range(1, robots + 1)) + [9]:
        keys += [(wire.pose_key(fleet, i), i), (wire.error_key(fleet, i), i), (wire.cmd_key(fleet, i), i)]
    keys += [(wire.truth_key(fleet), 0), (wire.run_key(fleet), 0), (wire.perturb_key(fleet), 0),
             (wire.stats_key(fleet, "agent", 1), 1), (wire.stats_key(fleet, "tracker", 0), 0)]
    pubs = [(session.declare_publisher(k), i) for k, i in keys]
    run, sent, k = "", 0, 0
    t_end = time.monotonic() + seconds
    try:
        while time.monotonic() < t_end:
            try:
                for reply in session.get(wire.config_key(fleet), timeout=0.5):
                    if reply.ok is not None:
                        run = wire.unpack(reply.ok.payload.to_bytes()).get("r") or run
            except Exception:
                pass
            for pub, robot in pubs:
                for payload in variants(run, robot, k):
                    pub.put(payload)
                    sent += 1
            k += 7
            time.sleep(0.05)
    finally:
        for pub, _ in pubs:
            pub.undeclare()
        session.close()
    print(sent)


if __name__ == "__main__":
    main()
