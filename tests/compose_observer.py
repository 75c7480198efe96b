"""A passive Zenoh client for the container fault tests: logs what crosses the router, with host time.

    python tests/compose_observer.py --connect tcp/127.0.0.1:PORT --fleet NAME --out events.jsonl [--keys DIR]

Runs in its own process (no test process opens a Zenoh session and then forks). One JSON line per
event, ``t`` = host ``time.time()`` at arrival:

* ``{"ev": "alive", "key": ..., "up": true|false}``   liveliness tokens ``formation/<fleet>/alive/**``
* ``{"ev": "truth", "k": k, "q": [x1, y1, th1, ...]}``  the tracker's true poses of frame k
* ``{"ev": "cmd", "i": i, "k": k}``                    robot i's command of frame k
* ``{"ev": "ready"}`` once its subscriptions are declared.

SIGTERM/SIGINT end it (the session is closed first).
"""
from __future__ import annotations

import argparse
import json
import queue
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import msgpack  # noqa: E402
import zenoh  # noqa: E402

from formation import node, wire  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--keys", default=None, help="keys folder: connect over mutual TLS as the supervisor identity")
    args = ap.parse_args()
    q = queue.SimpleQueue()
    stop = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: (stop.append(1), q.put(None)))
    extra = {"keys": args.keys, "name": "supervisor"} if args.keys else {}
    session = zenoh.open(node.config("client", connect=[args.connect], **extra))
    root = wire.root(args.fleet)
    alive = zenoh.SampleKind.PUT

    def on_data(s):
        q.put((time.time(), str(s.key_expr), s.payload.to_bytes()))

    ents = [session.liveliness().declare_subscriber(
                f"{root}/alive/**", lambda s: q.put((time.time(), "alive", (str(s.key_expr), s.kind == alive))),
                history=True),
            session.declare_subscriber(wire.truth_key(args.fleet), on_data),
            session.declare_subscriber(f"{root}/robot/*/cmd", on_data)]
    with open(args.out, "w", buffering=1) as f:
        f.write(json.dumps({"t": time.time(), "ev": "ready"}) + "\n")
        try:
            while not stop:
                item = q.get()
                if item is None:
                    break
                t, key, data = item
                if key == "alive":
                    rec = {"t": t, "ev": "alive", "key": data[0], "up": data[1]}
                else:
                    try:
                        obj = msgpack.unpackb(data, raw=False)
                    except Exception:
                        continue
                    if key.endswith("/truth"):
                        rec = {"t": t, "ev": "truth", "k": obj.get("k"), "q": obj.get("q")}
                    else:
                        rec = {"t": t, "ev": "cmd", "i": wire.robot_of_key(key), "k": obj.get("k")}
                f.write(json.dumps(rec) + "\n")
        finally:
            node.close_quietly(*ents)
            session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
