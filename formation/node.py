"""The thin Zenoh shell shared by every process: session, inbox, signals, liveliness.

A process is a loop over events. Subscriber callbacks run on zenoh-python's
callback threads (one per subscriber) and check a message (size cap, then the
wire decoder) before anything else. The control plane is put on the
:class:`Inbox`, whose queues are all bounded; the main thread pops those events
and hands them to the role's pure logic. The data plane (poses, errors,
commands, truth) is handled at once on the callback's thread
(:meth:`Inbox.handle`), under the role's one state lock :attr:`Inbox.lock`,
which the main thread holds too while it handles an event: no hand-off to the
main thread and no extra thread wake-up per message (measured in README,
"Measured performance"). Sessions are always closed explicitly
(an unclosed session can hang the interpreter at exit), and no process forks
after opening one.
"""
from __future__ import annotations

import json
import os
import queue
import signal
import socket
import sys
import threading

import zenoh

from . import wire

_log_once = threading.Lock()
_log_done = False


RETRY_INIT_MS = 100
RETRY_MAX_MS = 400
ROUTER_CLOSE_TIMEOUT = 5.0   # s


def config(mode="peer", connect=(), listen=(), keys=None, name=None) -> zenoh.Config:
    """A Zenoh config with multicast scouting off and explicit endpoints.

    With ``keys`` (a folder from ``formation keys``) it speaks mutual TLS only, as identity
    ``name``, and a router enforces the access-control policy (:mod:`formation.security`).
    """
    if keys:
        from . import security
        connect, listen = security.tls_endpoints(connect), security.tls_endpoints(listen)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false" if mode != "router" else "true")
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    # no shared-memory transport: zenoh 1.x would map a 16 MB pool in every process (all of it resident
    # once used: 16 of an agent's 70 MB), for payloads over 3 kB, which the frame path never sends
    # (README, "Measured performance")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    if mode == "client":
        conf.insert_json5("connect/timeout_ms", "-1")
        # reconnect fast when the router comes back (the defaults back off to 4 s): try every
        # RETRY_INIT_MS, growing to at most RETRY_MAX_MS; measured in README "Reliability"
        conf.insert_json5("connect/retry", json.dumps({"period_init_ms": RETRY_INIT_MS, "period_max_ms": RETRY_MAX_MS,
                                                        "period_increase_factor": 1.5}))
    if mode == "router":
        from . import router_limits      # oversized junk on the fleet's keys stops at the router
        router_limits.apply(conf)
    if keys:
        security.apply(conf, keys, name, mode)
    return conf


def open_session(connect=(), listen=(), mode="client", keys=None, name=None) -> zenoh.Session:
    """Open a session; clients retry connecting until the router is reachable."""
    global _log_done
    with _log_once:
        if not _log_done:
            zenoh.init_log_from_env_or("error")
            _log_done = True
    return zenoh.open(config(mode, connect, listen, keys, name))


_TAKE = object()   # marks a queued event whose value is taken from its subscription's bounded queue

#: events one subscription may hold queued (a FIFO subscription beyond this drops and counts)
FIFO_BOUND = 4096
#: data-plane handlers run on Zenoh's network thread itself (zenoh-python ``indirect=False``) instead of
#: the Python thread zenoh-python keeps per subscriber
DIRECT = os.environ.get("FORMATION_DIRECT_CALLBACKS", "0") == "1"


def linked(session) -> bool:
    """Is ``session`` connected to any router or peer now? (False while its router is restarting.)"""
    info = session.info
    return bool(list(info.routers_zid()) or list(info.peers_zid()))


class Inbox:
    """The main loop's events and the role's state lock; every queue is bounded.

    Each subscription is one of two kinds:

    * queued (:meth:`subscribe`, the control plane): a FIFO of at most ``bound`` events for the main
      thread; beyond that a message is dropped and counted as ``"overflow"``;
    * handled (:meth:`handle`, the data plane: poses, errors, commands, truth): the role's handler
      runs at once on the callback's thread, under :attr:`lock`; nothing is queued by us.

    Payloads over the subscription's ``cap`` (bytes) are dropped unread (``"oversized"``). With a
    ``decode(key, bytes)`` the callback validates the message (raising :class:`wire.Reject`, counted
    by its reason), so junk never reaches a queue and a flood on one key cannot delay another's.
    Counts from the callbacks accumulate in :attr:`dropped` (see :meth:`take_dropped`).
    """

    def __init__(self):
        self.q = queue.SimpleQueue()
        self.dropped = {}
        self._lock = threading.Lock()
        #: the role's state lock: held by every :meth:`handle` handler and by the main thread while it
        #: handles an event (never while it undeclares a subscriber: zenoh may wait for its callback)
        self.lock = threading.Lock()

    def count(self, why):
        with self._lock:
            self.dropped[why] = self.dropped.get(why, 0) + 1

    def take_dropped(self) -> dict:
        """Reasons and counts of what the callbacks dropped since the last call (then reset)."""
        with self._lock:
            out, self.dropped = self.dropped, {}
        return out

    def get(self, timeout=None):
        """Next event ``(tag, key, value)``, or None after ``timeout`` seconds."""
        try:
            ev = self.q.get(timeout=timeout) if timeout is None or timeout > 0 else self.q.get_nowait()
        except queue.Empty:
            return None
        if len(ev) == 4 and ev[2] is _TAKE:   # (tag, key, _TAKE, take): the value is taken from its queue
            return ev[0], ev[1], ev[3]()
        return ev

    def subscribe(self, session, key, tag, cap=wire.MAX_PAYLOAD, decode=None, bound=FIFO_BOUND,
                  attachment=False):
        """Subscriber whose samples arrive as ``(tag, key, value)``.

        ``value`` is the payload bytes, or ``decode(key, bytes)`` when given. ``attachment``: the
        bytes are ``(payload, attachment or None)`` instead.
        """
        count = self.count
        reject = wire.Reject
        push = self._fifo(tag, bound)

        def on_sample(s):
            p = s.payload
            if len(p) > cap:
                count("oversized")
                return
            k = str(s.key_expr)
            value = p.to_bytes()
            if attachment:
                value = (value, None if s.attachment is None else s.attachment.to_bytes())
            if decode is not None:
                try:
                    value = decode(k, value)
                except Exception as r:      # noqa: BLE001 - nothing may raise out of a callback
                    count(str(r) if isinstance(r, reject) else f"decode {type(r).__name__}")
                    return
            push(k, value)
        return session.declare_subscriber(key, on_sample)

    def handle(self, session, key, handler, cap=wire.MAX_PAYLOAD, decode=None, keyed=False):
        """Subscriber whose samples are handled at once, on the callback's thread.

        The payload is checked as in :meth:`subscribe` (over ``cap`` bytes: ``"oversized"``;
        ``decode(key, bytes)`` raising :class:`wire.Reject`: counted by its reason), then
        ``handler(value)`` runs under :attr:`lock` (``handler(key, value)`` with ``keyed``). Anything a
        handler raises is counted as ``"handler <Exception>"``, never raised out of the callback.
        """
        count = self.count
        reject = wire.Reject
        lock = self.lock

        def on_sample(s):
            p = s.payload
            if len(p) > cap:
                count("oversized")
                return
            k = str(s.key_expr) if keyed or decode is not None else None
            try:
                value = p.to_bytes() if decode is None else decode(k, p.to_bytes())
            except Exception as r:          # noqa: BLE001 - nothing may raise out of a callback
                count(str(r) if isinstance(r, reject) else f"decode {type(r).__name__}")
                return
            try:
                with lock:
                    if keyed:
                        handler(k, value)
                    else:
                        handler(value)
            except Exception as exc:        # noqa: BLE001 - counted, the run goes on
                count(f"handler {type(exc).__name__}")
        if DIRECT:
            return session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False))
        return session.declare_subscriber(key, on_sample)

    def _fifo(self, tag, bound):
        """``push(key, value)`` onto the main queue, at most ``bound`` of this subscription's events
        waiting; beyond that an event is dropped and counted as ``"overflow"``."""
        put = self.q.put
        count = self.count
        n = [0]
        lock = threading.Lock()

        def take_one(value):
            def take():
                with lock:
                    n[0] -= 1
                return value
            return take

        def push(key, value):
            with lock:
                full = n[0] >= bound
                if not full:
                    n[0] += 1
            if full:
                count("overflow")
            else:
                put((tag, key, _TAKE, take_one(value)))
        return push

    def watch_liveliness(self, session, key, tag, bound=FIFO_BOUND):
        """Liveliness subscriber (with history): events ``(tag, key, True/False)``, at most ``bound`` queued."""
        alive = zenoh.SampleKind.PUT
        push = self._fifo(tag, bound)
        return session.liveliness().declare_subscriber(
            key, lambda s: push(str(s.key_expr), s.kind == alive), history=True)

    def on_signals(self):
        """SIGINT/SIGTERM become ``("signal", name, None)`` events."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda n, _f: self.q.put(("signal", signal.Signals(n).name, None)))


def publisher(session, key, block=True):
    cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
    # express=False (the default) lets Zenoh batch a burst of puts, such as the tracker's m poses of a
    # frame, into one write: measured 128-141 against 100 lockstep frames/s with 16 robots here.
    return session.declare_publisher(key, congestion_control=cc, express=False)


def identity(role, ident):
    return {"role": role, "id": ident, "pid": os.getpid(), "host": socket.gethostname()}


def close_quietly(*entities):
    for e in entities:
        if e is None:
            continue
        try:
            e.undeclare()
        except Exception:
            pass


def serve(connect, make, banner, keys=None, name=None):
    """Open a client session (as identity ``name`` with ``keys``), build a role on it, run its loop."""
    session = open_session(connect=connect, keys=keys, name=name)
    role = None
    try:
        role = make(session)
        print(banner, file=sys.stderr, flush=True)
        return role.loop()
    finally:
        if role is not None:
            role.close()
        session.close()


def run_router(listen, connect=(), keys=None):
    """Run a Zenoh router until SIGINT/SIGTERM (with ``keys``: mutual TLS and access control)."""
    session = open_session(connect=connect, listen=listen, mode="router", keys=keys, name="router")
    inbox = Inbox()
    inbox.on_signals()
    if keys:
        from . import security
        listen, connect = security.tls_endpoints(listen), security.tls_endpoints(connect)
    print(f"formation router: listening on {', '.join(listen)}"
          + (f", linked to {', '.join(connect)}" if connect else "")
          + (f", mutual TLS and access control from {keys}" if keys else ""), flush=True)
    try:
        while True:
            # never an unbounded wait: a signal delivered to one of Zenoh's threads only sets Python's
            # flag, which the main thread sees when its wait returns
            ev = inbox.get(0.5)
            if ev and ev[0] == "signal":
                break
    finally:
        # closing a router with clients still reconnecting can take long: bounded, then leave anyway
        closer = threading.Thread(target=session.close, daemon=True)
        closer.start()
        closer.join(ROUTER_CLOSE_TIMEOUT)
        if closer.is_alive():
            print(f"formation router: session did not close within {ROUTER_CLOSE_TIMEOUT:g} s; exiting",
                  file=sys.stderr, flush=True)
            sys.stdout.flush()
            os._exit(0)
    return 0
