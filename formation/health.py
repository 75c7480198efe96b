"""Container healthchecks: is this role alive *on Zenoh*, not just is a port open.

``python -m formation.health ROLE`` exits 0 when healthy and 1 (with one line on stderr) when not.
It reads the role's own settings from the environment the container runs with (``FORMATION_LISTEN``,
``FORMATION_CONNECT``, ``FORMATION_FLEET``, ``FORMATION_ID``, ``FORMATION_CONFIG``), opens a
short-lived Zenoh client session (bounded: ``--timeout`` seconds to connect and to get an answer) and
asks:

* ``router``: a client session to the router's own listen endpoint (its port on 127.0.0.1) completes
  the Zenoh handshake with a peer that says it is a router (``session.info.routers_zid()``).
* ``tracker`` / ``agent``: through the router, the role's liveliness token
  ``formation/<fleet>/alive/<role>/<id>`` answers a liveliness query. The token exists only while
  the role's process runs with an open session connected to the router, so a healthy answer means
  the process is up, on the fleet, and reachable through the router the others use.
* ``supervisor``: its configuration queryable ``formation/<fleet>/config`` (fleet from its config
  file) replies through the router.

With ``FORMATION_KEYS`` (a keys folder of ``formation keys``) the probe speaks mutual TLS like the
roles, as the ``supervisor`` identity: the router's access control lets only that identity make
liveliness and config queries.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from formation import node, wire


def _endpoints(var, default):
    v = os.environ.get(var)
    return [e.strip() for e in v.split(",") if e.strip()] if v else [default]


PROBE_IDENTITY = "supervisor"


def _client(connect, timeout):
    """A client session that gives up after ``timeout`` s (the roles' own sessions retry forever)."""
    import zenoh
    keys = os.environ.get("FORMATION_KEYS") or None
    conf = node.config("client", connect=connect, **({"keys": keys, "name": PROBE_IDENTITY} if keys else {}))
    conf.insert_json5("connect/timeout_ms", json.dumps(int(timeout * 1000)))
    conf.insert_json5("connect/exit_on_failure", "true")
    return zenoh.open(conf)


def _local(endpoint):
    """The router's listen endpoint as seen from inside its own container (0.0.0.0 -> 127.0.0.1)."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if host in ("0.0.0.0", "[::]", "::", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port}"


def _supervisor_fleet(path):
    from formation import config as config_mod
    raw = config_mod.read_raw(path)
    if "sweep" in raw:
        from formation import sweep
        return sweep.load_sweep(path)[0]["experiment"]["fleet"]
    return config_mod.resolve(raw)["experiment"]["fleet"]


def probe(role, timeout=3.0):
    """None when ``role`` is healthy, else the reason (one line)."""
    if role == "router":
        listen = _endpoints("FORMATION_LISTEN", "tcp/0.0.0.0:7447")
        s = _client([_local(listen[0])], timeout)
        try:
            return None if list(s.info.routers_zid()) else "the endpoint answered, but not as a Zenoh router"
        finally:
            s.close()
    connect = _endpoints("FORMATION_CONNECT", "tcp/127.0.0.1:7447")
    if role in ("tracker", "agent"):
        fleet = os.environ.get("FORMATION_FLEET", "demo")
        ident = 0 if role == "tracker" else int(os.environ["FORMATION_ID"])
        key = wire.alive_key(fleet, role, ident)
        s = _client(connect, timeout)
        try:
            replies = [r for r in s.liveliness().get(key, timeout=timeout) if r.ok is not None]
            return None if replies else f"no liveliness token {key} through {', '.join(connect)}"
        finally:
            s.close()
    if role == "supervisor":
        fleet = _supervisor_fleet(os.environ["FORMATION_CONFIG"])
        key = wire.config_key(fleet)
        s = _client(connect, timeout)
        try:
            replies = [r for r in s.get(key, timeout=timeout) if r.ok is not None]
            return None if replies else f"no reply from the supervisor's {key} through {', '.join(connect)}"
        finally:
            s.close()
    return f"unknown role {role!r}"


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m formation.health", description="container healthcheck")
    ap.add_argument("role", choices=("router", "tracker", "agent", "supervisor"))
    ap.add_argument("--timeout", type=float, default=3.0, help="seconds to connect and to get an answer")
    args = ap.parse_args(argv)
    try:
        why = probe(args.role, args.timeout)
    except Exception as exc:            # a failed connect or a bad setting: unhealthy, one line
        why = f"{type(exc).__name__}: {exc}".splitlines()[0]
    if why:
        print(f"formation health {args.role}: unhealthy: {why}", file=sys.stderr)
        return 1
    print(f"formation health {args.role}: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
