"""``formation perturb``: pick a robot up and put it down elsewhere, during a live run.

It asks the supervisor's ``config`` queryable for the current run, sends the
perturbation on ``perturb`` and waits for the tracker's acknowledgement on
``stats/tracker/0``. The tracker applies it at the first frame with
``t_k >= t`` (``--at``, experiment seconds; by default the next frame), and
the run's ``summary.json`` lists it under ``tracker.perturbations_applied``.
In lockstep this makes the run depend on timing, so it is meant for realtime
experiments; planned perturbations belong in the config.
"""
from __future__ import annotations

import sys
import time
import uuid

from formation import node, wire

ACK_TIMEOUT = 5.0


def current_run(session, fleet):
    """``(run id, cfg)`` served by the supervisor, or None."""
    for reply in session.get(wire.config_key(fleet), timeout=2.0):
        if reply.ok is None:
            continue
        try:
            found = wire.decode_config_reply(reply.ok.payload.to_bytes())
        except wire.Reject:
            continue
        if found is not None:
            return found
    return None


def describe(item) -> str:
    """``robot 2 moved by [0.0, 0.1, 0.0] at the first frame with t >= 7 s`` (or ``at the next frame``)."""
    what = f"moved by {item['offset']}" if "offset" in item else f"put at {item['pose']}"
    when = (f"at the first frame with t >= {item['t']:g} s (the next one if that time has passed)"
            if item["t"] > 0 else "at the next frame")
    return f"robot {item['robot']} {what} {when}"


def main(args):
    item = {"t": float(args.at), "robot": args.robot}
    item["offset" if args.offset is not None else "pose"] = list(args.offset if args.offset is not None else args.pose)
    session = node.open_session(connect=args.connect, keys=getattr(args, "keys", None), name="supervisor")
    inbox = node.Inbox()
    sub = None
    try:
        found = current_run(session, args.fleet)
        if found is None:
            print(f"formation perturb: error: no run in progress on fleet {args.fleet!r}", file=sys.stderr)
            return 1
        run, _cfg = found
        sub = inbox.subscribe(session, wire.stats_key(args.fleet, "tracker", 0), "stats", cap=wire.STATS_MAX,
                              decode=lambda k, b: wire.decode_stats(b, k))
        seq = uuid.uuid4().hex[:6]
        payload = wire.encode_perturb(run, seq, [item])
        t_end = time.monotonic() + ACK_TIMEOUT
        t_send = 0.0
        while time.monotonic() < t_end:
            if time.monotonic() >= t_send:
                session.put(wire.perturb_key(args.fleet), payload)
                t_send = time.monotonic() + 0.5
            ev = inbox.get(0.1)
            if ev is None:
                continue
            msg = ev[2]
            if msg["op"] not in ("perturb-ack", "perturb-error") or msg.get("seq") != seq:
                continue
            if msg.get("op") == "perturb-ack":
                print(f"formation perturb: run {run}: {describe(item)}")
                return 0
            print(f"formation perturb: error: the tracker refused it: {msg.get('why')}", file=sys.stderr)
            return 1
        print(f"formation perturb: error: no answer from the tracker within {ACK_TIMEOUT:g} s", file=sys.stderr)
        return 1
    finally:
        node.close_quietly(sub)
        session.close()
