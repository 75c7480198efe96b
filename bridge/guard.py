"""The bridge's guard: zero Twists on every robot's cmd_vel when the bridge dies.

``formation bridge`` starts this process before it opens its own Zenoh session and writes one
line per robot to its standard input: the data key of that robot's ``cmd_vel``. When the pipe
closes, because the bridge exited or was killed (even by SIGKILL, which the bridge cannot catch),
the guard publishes a zero ``geometry_msgs/msg/Twist`` (with the rmw_zenoh attachment of its own
gid) on every key it was given, twice 50 ms apart, and exits. A real robot must not keep driving
on the last command.

    python -m formation.bridge.guard --connect tcp/127.0.0.1:7447 [--keys DIR] < keys

With ``--keys`` it speaks mutual TLS as identity ``bridge`` (the only one the router lets put a Twist).
"""
from __future__ import annotations

import argparse
import signal
import sys
import time

from formation import node, ros2_wire

REPEATS = 2
REPEAT_GAP = 0.05     # s


def zero_all(session, keys):
    import zenoh
    gid = ros2_wire.gid_of("formation_bridge_guard:" + str(session.info.zid()))
    enc = zenoh.Encoding(ros2_wire.ENCODING)
    pubs = [session.declare_publisher(k, encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK)
            for k in keys]
    for n in range(REPEATS):
        for p in pubs:
            p.put(ros2_wire.ZERO_TWIST, attachment=ros2_wire.attachment(n + 1, time.time_ns(), gid))
        if n + 1 < REPEATS:
            time.sleep(REPEAT_GAP)
    node.close_quietly(*pubs)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="formation.bridge.guard")
    ap.add_argument("--connect", required=True, help="comma-separated Zenoh endpoints")
    ap.add_argument("--keys", default=None, help="keys folder: mutual TLS as `bridge`")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)         # the bridge's Ctrl-C is the bridge's to handle
    signal.signal(signal.SIGTERM, lambda *_: sys.stdin.close())
    session = node.open_session(connect=[e for e in args.connect.split(",") if e], keys=args.keys,
                                name="bridge" if args.keys else None)
    keys = []
    try:
        for line in sys.stdin:                           # blocks until the bridge writes or goes away
            key = line.strip()
            if key and key not in keys and len(keys) < 100_000:
                keys.append(key)
    except (OSError, ValueError):
        pass
    try:
        if keys:
            zero_all(session, keys)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
