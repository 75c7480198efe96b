"""An attacker on the ROS 2 side of a secured fleet: forged Twists and poses from identities that are not the bridge.

    python tests/ros2_forger.py ENDPOINT KEYS NAMES DOMAIN ROBOTS SECONDS [--fleet F] [--twists-only]

For each identity of NAMES (comma-separated, from the keys folder KEYS) it opens its own session
(mutual TLS: the router lets it in, its certificate is valid) and, every :data:`PERIOD` for SECONDS, puts on
every robot i of 1..ROBOTS:

* on ``/robot<i>/cmd_vel`` a Twist with the marker values :data:`MARK` (no agent ever commands
  them) and a well-formed rmw_zenoh attachment, and a Twist with a 5-byte attachment (a stand-in
  drops and counts that as ``bad_attachment``);
* on ``/robot<i>/pose`` a well-formed PoseStamped stamped now at (9, 9) (a pose the bridge would
  forward), a malformed one and one without an attachment (the bridge would count both);
* with ``--fleet``, junk on the fleet's ``robot/<i>/pose`` and ``run`` keys (agents would count it).

Robot i's own pose topic is left alone by ``ros2-robot-<i>``: publishing it is that identity's job
(its localization), so nothing there is a forgery. Its Twists on its own ``cmd_vel`` are.

``--twists-only``: only the marked Twists (the control case, run as ``bridge``); ``--mark-v V``: the
marked Twist's linear.x (default 12.25), to tell two forgers apart at a robot. Prints one JSON
line: per identity, whether its session reached a router and how many puts it made.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import zenoh

from formation import node, ros2_wire, wire

MARK = (12.25, -6.5)          # (v m/s, omega rad/s): far outside anything an agent commands
PERIOD = 0.05                 # s between rounds (a flood would measure the machine, not the access control)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("endpoint")
    ap.add_argument("keys")
    ap.add_argument("names")
    ap.add_argument("domain", type=int)
    ap.add_argument("robots", type=int)
    ap.add_argument("seconds", type=float)
    ap.add_argument("--fleet", default=None)
    ap.add_argument("--twists-only", action="store_true")
    ap.add_argument("--mark-v", type=float, default=MARK[0], help="the marked Twist's linear.x (tells forgers apart)")
    args = ap.parse_args(argv)
    names = [n for n in args.names.split(",") if n]
    sessions = [node.open_session(connect=[args.endpoint], keys=args.keys, name=n) for n in names]
    enc = zenoh.Encoding(ros2_wire.ENCODING)
    report = {n: {"connected": False, "puts": 0} for n in names}
    try:
        t_wait = time.monotonic() + 10
        while time.monotonic() < t_wait and not all(list(s.info.routers_zid()) for s in sessions):
            time.sleep(0.05)
        for n, s in zip(names, sessions):
            report[n]["connected"] = bool(list(s.info.routers_zid()))
        marked = ros2_wire.encode_twist(args.mark_v, MARK[1])
        gid = ros2_wire.gid_of("forger")
        seq = 0
        t_end = time.monotonic() + args.seconds
        while time.monotonic() < t_end:
            seq += 1
            now = time.time()
            att = ros2_wire.attachment(seq, time.time_ns(), gid)
            for n, s in zip(names, sessions):
                puts = []
                for i in range(1, args.robots + 1):
                    cmd = ros2_wire.topic_key(args.domain, f"/robot{i}/cmd_vel", ros2_wire.TWIST)
                    puts.append((cmd, marked, att))
                    if args.twists_only or n == f"ros2-robot-{i}":
                        continue
                    pose = ros2_wire.topic_key(args.domain, f"/robot{i}/pose", ros2_wire.POSE_STAMPED)
                    puts += [(cmd, marked, b"short"),
                             (pose, ros2_wire.encode_pose_stamped(now, 9.0, 9.0, 0.0), att),
                             (pose, b"\x00\x01\x00\x00garbage", att),
                             (pose, ros2_wire.encode_pose_stamped(now, 9.0, 9.0, 0.0), None)]
                    if args.fleet:
                        puts += [(wire.pose_key(args.fleet, i), b"\xc1junk", None),
                                 (wire.run_key(args.fleet), b"\xc1junk", None)]
                for key, payload, a in puts:
                    s.put(key, payload, encoding=enc, attachment=a)
                report[n]["puts"] += len(puts)
            time.sleep(PERIOD)
    finally:
        for s in sessions:
            s.close()
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
