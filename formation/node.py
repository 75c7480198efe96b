"""The thin Zenoh shell shared by every process: session, inbox, signals, liveliness.

A process is a loop over events: subscriber callbacks (which run on Zenoh's
threads) do nothing but push ``(tag, key, payload_bytes)`` onto one
:class:`Inbox`; the main thread pops events and hands them to the role's pure
logic. Sessions are always closed explicitly (an unclosed session can hang the
interpreter at exit), and no process forks after opening one.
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

_log_once = threading.Lock()
_log_done = False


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
    if mode == "client":
        conf.insert_json5("connect/timeout_ms", "-1")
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


class Inbox:
    """One FIFO of events for the main loop; callbacks only enqueue."""

    def __init__(self):
        self.q = queue.SimpleQueue()

    def put(self, event):
        self.q.put(event)

    def get(self, timeout=None):
        """Next event, or None after ``timeout`` seconds."""
        try:
            return self.q.get(timeout=timeout) if timeout is None or timeout > 0 else self.q.get_nowait()
        except queue.Empty:
            return None

    def subscribe(self, session, key, tag):
        """Subscriber whose samples arrive as ``(tag, key, bytes)``."""
        put = self.q.put
        return session.declare_subscriber(
            key, lambda s: put((tag, str(s.key_expr), s.payload.to_bytes())))

    def watch_liveliness(self, session, key, tag):
        """Liveliness subscriber (with history): events ``(tag, key, True/False)``."""
        put = self.q.put
        alive = zenoh.SampleKind.PUT
        return session.liveliness().declare_subscriber(
            key, lambda s: put((tag, str(s.key_expr), s.kind == alive)), history=True)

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
            ev = inbox.get()
            if ev and ev[0] == "signal":
                break
    finally:
        session.close()
    return 0
