"""An attacker for the security tests: forges cmd, pose, truth, run abort, prepare and perturb messages.

    python tests/forger.py ENDPOINT FLEET SECONDS [KEYS [NAME]]

With KEYS it connects with that folder's identity NAME (default agent-1), else over plain TCP. It
asks the supervisor's ``config`` queryable for the run id (an agent may), follows the run's frames
through the robots' error messages (an agent may subscribe to those) until they stop, and for each
publishes, with the right run id and frame: a command for robot 2 (v = 5 m/s), a pose for robot 3
0.5 m off, and a truth message; every 10th time also an abort, a prepare of a made-up run and a
perturbation of robot 1. Prints one JSON line: the run id, errors seen and messages forged.
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np

from formation import node, wire
from formation.supervisor.inject import current_run


def main(endpoint, fleet, seconds, keys=None, name="agent-1"):
    session = node.open_session(connect=[endpoint], keys=keys, name=name)
    inbox = node.Inbox()
    sub = None
    forged = errors = 0
    run = None
    try:
        t_end = time.monotonic() + seconds
        while run is None and time.monotonic() < t_end:
            found = current_run(session, fleet)
            run = found[0] if found else None
            if run is None:
                time.sleep(0.05)
        if run is None:
            print(json.dumps({"run": None, "errors_seen": 0, "forged": 0}))
            return 1
        m = 4
        sub = inbox.subscribe(session, f"{wire.root(fleet)}/robot/*/error", "error")
        put = session.put
        t_last = time.monotonic()
        while time.monotonic() < t_end:
            ev = inbox.get(0.1)
            if ev is None:
                if errors and time.monotonic() - t_last > 1.5:
                    break                   # the run is over
                continue
            t_last = time.monotonic()
            try:
                k = wire.decode_error(ev[2], run, wire.robot_of_key(ev[1]))[0]
            except wire.Reject:
                continue
            errors += 1
            ts = time.time()
            for kk in (k, k + 1):
                put(wire.cmd_key(fleet, 2), wire.encode_cmd(run, kk, 2, 5.0, 3.0, (0.0, 0.0, 0.0),
                                                            (9.0, 9.0, 9.0, 9.0), ts))
                put(wire.pose_key(fleet, 3), wire.encode_pose(run, kk, 3, (0.5, 0.5, 1.0), True, ts))
                q = np.full((m, 3), 0.5)
                put(wire.truth_key(fleet), wire.encode_truth(run, kk, q, q, [True] * m, ts,
                                                             np.full((m, 2), 5.0), [True] * m))
                forged += 3
            if errors % 10 == 1:
                put(wire.run_key(fleet), wire.pack({"r": run, "op": "abort", "why": "forged abort"}))
                put(wire.run_key(fleet), wire.pack({"r": "f0f0f0f0", "op": "prepare", "cfg": {}}))
                put(wire.perturb_key(fleet), wire.pack({"r": run, "op": "perturb", "seq": f"x{errors}",
                                                        "list": [{"t": 0.0, "robot": 1, "offset": [0.5, 0, 0]}]}))
                forged += 3
        print(json.dumps({"run": run, "errors_seen": errors, "forged": forged}))
        return 0
    finally:
        node.close_quietly(sub)
        session.close()


if __name__ == "__main__":
    a = sys.argv[1:]
    sys.exit(main(a[0], a[1], float(a[2]), *(a[3:5])))
