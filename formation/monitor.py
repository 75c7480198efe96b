"""``formation monitor``: a passive, live table of every key of a fleet (``ros2 topic hz/bw`` for all at once).

It subscribes to ``formation/<fleet>/**`` and to the liveliness tokens, and publishes nothing. With
``--keys`` it speaks mutual TLS as identity ``monitor``, which a secured router lets subscribe, query
``config`` and watch liveliness, and nothing else (:func:`formation.security.permissions`).
Over a sliding window of W seconds of wall clock (``--window``, default 2 s) it reports, per key,
per robot and per link:

* messages/s ``= n / W`` and payload B/s ``= sum(len(payload)) / W`` of the n samples that
  arrived in the window; a key first heard less than W ago (a run that just started, a
  monitor that just subscribed) is measured over its own samples instead,
  ``(n - 1) / (t_last - t_first)``;
* latency ``now - ts`` (ms) of each data message (pose, error, cmd, truth carry ``ts``, the
  sender's wall clock), as p50 and p99 over the window; across hosts this needs synchronised
  clocks, as every latency figure of the project does;
* who is alive (``alive/<role>/<id>`` tokens), and when each robot was last heard from.

A robot's row sums its keys ``robot/<i>/*``; its latency is that of the messages it sends
(``error``, ``cmd``). A link ``j->i`` (from the running config's topology, asked once per run
of the supervisor's ``config`` queryable) is what j publishes on ``robot/<j>/error``: every
receiver gets each of these messages from the router, as this monitor does, so its rate and
bytes are the link's wire delivery, and its latency is the monitor's view of the same two hops
(sender -> router -> subscriber). Emulated loss (``[communication] loss``) drops messages
inside the receiver, after the wire, so the run's summary counts fewer.

``--once`` prints one snapshot after one window and exits (``--json``: one JSON document, for
scripts; exit 1 when nothing was heard, or no router answered within 10 s); otherwise the
table is redrawn every ``--interval`` seconds until Ctrl-C (``--json``: one document per line).
The callbacks only enqueue ``(key, arrival time, payload)``; the main thread does the rest.
"""
from __future__ import annotations

import json
import math
import struct
import sys
import time
from collections import deque

import msgpack
import numpy as np

from . import node, wire

DATA_KEYS = ("pose", "error", "cmd")
ONCE_CONNECT_TIMEOUT = 10.0    # s: --once gives up on an unreachable router (the live table retries forever)
SAMPLES_MAX = 500_000          # per key, whatever the window (a bound on memory)


def _percentiles(lat):
    if not lat:
        return None
    p50, p99 = np.percentile(np.asarray(lat, dtype=float), [50, 99])
    return {"p50": float(p50), "p99": float(p99), "n": len(lat)}


_TS_TAIL = b"\xa2ts\xcb"          # msgpack: the key "ts" then a float64; the encoders put ts last
_F64 = struct.Struct(">d")


def sender_ts(rel_key, payload):
    """The sender's ``ts`` (s) of a data message, or None (control messages, garbage).

    Fast path: the last 11 bytes of every data message of :mod:`formation.wire`; anything else is
    decoded in full.
    """
    if not (rel_key == "truth" or rel_key.rsplit("/", 1)[-1] in DATA_KEYS):
        return None
    if len(payload) > 11 and payload[-11:-8] == _TS_TAIL:
        ts = _F64.unpack_from(payload, len(payload) - 8)[0]
        return ts if math.isfinite(ts) else None
    try:
        obj = msgpack.unpackb(payload, raw=False)
    except Exception:
        return None
    ts = obj.get("ts") if isinstance(obj, dict) else None
    return float(ts) if (type(ts) is float or type(ts) is int) and math.isfinite(ts) else None


class Meter:
    """Samples per key over a sliding window, and what is alive; pure, fed by the shell."""

    def __init__(self, fleet, window=2.0):
        self.fleet = fleet
        self.prefix = wire.root(fleet) + "/"
        self.window = float(window)
        self.samples = {}              # rel key -> deque of (t_arrival, nbytes, latency_ms or None)
        self.first = {}                # rel key -> t_arrival of its first sample
        self.alive = set()             # "role id"
        self.last_seen = {}            # robot id -> t_arrival
        self.edges = []                # [(sender, receiver)] 1-based, of the current run
        self.run = None
        self.total = 0

    def add(self, key, t, payload):
        rel = key[len(self.prefix):] if key.startswith(self.prefix) else key
        ts = sender_ts(rel, payload)
        lat = None if ts is None else 1000.0 * (t - ts)
        q = self.samples.get(rel)
        if q is None:
            q = self.samples[rel] = deque(maxlen=SAMPLES_MAX)
            self.first[rel] = t
        q.append((t, len(payload), lat))
        self.total += 1
        robot = wire.robot_of_key(key)
        if robot > 0:
            self.last_seen[robot] = t
        return rel

    def liveliness(self, key, present):
        who = " ".join(key.split("/")[-2:])
        (self.alive.add if present else self.alive.discard)(who)

    def _window(self, rel, now):
        q = self.samples.get(rel, ())
        t0 = now - self.window
        while q and q[0][0] < t0:
            q.popleft()
        return list(q)

    def _rate(self, rel, items, now):
        """``(msgs/s, B/s)`` of one key's samples in the window."""
        n = len(items)
        if not n:
            return 0.0, 0.0
        nbytes = sum(b for _, b, _ in items)
        if now - self.first[rel] >= self.window or n < 2 or items[-1][0] <= items[0][0]:
            return n / self.window, nbytes / self.window
        span = items[-1][0] - items[0][0]
        return (n - 1) / span, nbytes * (n - 1) / n / span

    def _row(self, per_key, rels, now, latency_from=None):
        """Rates summed over keys ``rels``, latency over ``latency_from`` (default the same keys)."""
        rates = [self._rate(r, per_key.get(r, []), now) for r in rels]
        lat = [x for r in (rels if latency_from is None else latency_from) for _, _, x in per_key.get(r, [])
               if x is not None]
        return {"msgs_per_s": sum(a for a, _ in rates), "bytes_per_s": sum(b for _, b in rates),
                "latency_ms": _percentiles(lat)}

    def snapshot(self, now=None) -> dict:
        now = time.time() if now is None else now
        per_key = {rel: self._window(rel, now) for rel in sorted(self.samples)}
        keys = [{"key": rel, **self._row(per_key, [rel], now)} for rel, items in per_key.items() if items]
        robots = sorted({r for r in (wire.robot_of_key(self.prefix + k) for k in per_key) if r > 0}
                        | {int(a.split()[1]) for a in self.alive if a.startswith("agent ") and a.split()[1].isdigit()})
        rows = []
        for r in robots:
            mine = [rel for rel in per_key if rel.startswith(f"robot/{r}/")]
            row = self._row(per_key, mine, now, latency_from=[f"robot/{r}/error", f"robot/{r}/cmd"])
            seen = self.last_seen.get(r)
            rows.append({"robot": r, **row, "alive": f"agent {r}" in self.alive,
                         "last_seen_s": None if seen is None else round(now - seen, 3)})
        links = [{"link": f"{j}->{i}", **self._row(per_key, [f"robot/{j}/error"], now)} for j, i in self.edges]
        return {"fleet": self.fleet, "run": self.run, "window_s": self.window, "time": now,
                "messages_seen": self.total, "alive": sorted(self.alive), "keys": keys, "robots": rows,
                "links": links}


def _lat(p):
    return "      -       -" if not p else f"{p['p50']:7.2f} {p['p99']:7.2f}"


def format_table(snap) -> str:
    """The snapshot as text: keys, robots, links, who is alive."""
    out = [f"fleet {snap['fleet']!r}  run {snap['run'] or '-'}  window {snap['window_s']:g} s  "
           f"alive: {', '.join(snap['alive']) or 'nobody'}"]
    head = f"{'':24} {'msg/s':>9} {'B/s':>11} {'p50 ms':>7} {'p99 ms':>7}"
    out.append(head.replace(" " * 24, f"{'key':24}", 1))
    for k in snap["keys"]:
        out.append(f"{k['key']:24} {k['msgs_per_s']:9.1f} {k['bytes_per_s']:11.0f} {_lat(k['latency_ms'])}")
    if snap["robots"]:
        out.append(head.replace(" " * 24, f"{'robot':24}", 1) + "  alive  last seen")
        for r in snap["robots"]:
            seen = "-" if r["last_seen_s"] is None else f"{r['last_seen_s']:.1f} s ago"
            out.append(f"{r['robot']:<24} {r['msgs_per_s']:9.1f} {r['bytes_per_s']:11.0f} {_lat(r['latency_ms'])}"
                       f"  {'yes' if r['alive'] else 'NO':5}  {seen}")
    if snap["links"]:
        out.append(head.replace(" " * 24, f"{'link (error exchange)':24}", 1))
        for e in snap["links"]:
            out.append(f"{e['link']:24} {e['msgs_per_s']:9.1f} {e['bytes_per_s']:11.0f} {_lat(e['latency_ms'])}")
    return "\n".join(out)


def _current_run(session, fleet, meter):
    """Ask the supervisor's config queryable for the run and its topology (once per run)."""
    from .scenario import build
    from .topology import edges
    for reply in session.get(wire.config_key(fleet), timeout=1.0):
        if reply.ok is None:
            continue
        try:
            found = wire.decode_config_reply(reply.ok.payload.to_bytes())
            if found is not None:
                from .config import from_wire
                sc = build(from_wire(found[1]))
                meter.run = found[0]
                meter.edges = [tuple(int(x) for x in e.split("->")) for e in edges(sc.A)]
                return
        except Exception:          # a bad answer leaves the links unknown, the rest still works
            continue


def _open(args):
    keys = getattr(args, "keys", None)
    name = "monitor" if keys else None
    if not args.once:
        return node.open_session(connect=args.connect, keys=keys, name=name)
    import zenoh
    conf = node.config("client", args.connect, keys=keys, name=name)
    conf.insert_json5("connect/timeout_ms", str(int(ONCE_CONNECT_TIMEOUT * 1000)))
    try:
        return zenoh.open(conf)
    except zenoh.ZError:
        return None


def main(args):
    meter = Meter(args.fleet, args.window)
    session = _open(args)
    if session is None:
        print(f"formation monitor: error: no router at {', '.join(args.connect)} within {ONCE_CONNECT_TIMEOUT:g} s",
              file=sys.stderr)
        return 1
    inbox = node.Inbox()
    put = inbox.q.put
    subs = []
    try:
        subs.append(session.declare_subscriber(
            f"{wire.root(args.fleet)}/**", lambda s: put(("data", str(s.key_expr), time.time(), s.payload.to_bytes()))))
        subs.append(inbox.watch_liveliness(session, f"{wire.root(args.fleet)}/alive/**", "alive"))
        if not args.once:
            inbox.on_signals()
        _current_run(session, args.fleet, meter)
        # --once: the window opens with the first message (a new subscription takes a moment to be
        # routed), or after one window of silence
        t_next = time.monotonic() + (args.window if args.once else args.interval)
        first = args.once
        need_run = False
        while True:
            ev = inbox.get(max(0.0, min(0.2, t_next - time.monotonic())))
            if ev is not None:
                if ev[0] == "signal":
                    return 0
                if ev[0] == "alive":
                    meter.liveliness(ev[1], ev[2])
                else:
                    if first:
                        first = False
                        t_next = time.monotonic() + args.window
                    if meter.add(ev[1], ev[2], ev[3]) == "run":
                        need_run = True
                if time.monotonic() < t_next:
                    continue
            if need_run:
                need_run = False
                _current_run(session, args.fleet, meter)
            if time.monotonic() < t_next:
                continue
            snap = meter.snapshot()
            if args.once:
                try:
                    print(json.dumps(snap) if args.json else format_table(snap), flush=True)
                except BrokenPipeError:         # `| head`
                    return 0
                if not snap["messages_seen"] and not snap["alive"]:
                    print(f"formation monitor: nothing heard on fleet {args.fleet!r} within {args.window:g} s",
                          file=sys.stderr)
                    return 1
                return 0
            try:
                if args.json:
                    print(json.dumps(snap), flush=True)
                else:
                    clear = "\x1b[H\x1b[2J" if sys.stdout.isatty() else ""
                    print(clear + format_table(snap) + ("" if clear else "\n"), flush=True)
            except BrokenPipeError:
                return 0
            t_next += args.interval
    finally:
        node.close_quietly(*subs)
        session.close()
