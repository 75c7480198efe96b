"""Subcommands of the distributed runtime, and their environment variables.

Every flag may also come from the environment (the flag wins)::

    --listen   FORMATION_LISTEN    router endpoints (comma-separated), default tcp/0.0.0.0:7447
    --connect  FORMATION_CONNECT   endpoints to connect to (comma-separated), default tcp/127.0.0.1:7447
    --fleet    FORMATION_FLEET     key namespace, default demo
    --id       FORMATION_ID        the agent's robot id (1-based)
    --config   FORMATION_CONFIG    the run (or sweep) configuration file
    --out      FORMATION_OUT       output folder
    --keys     FORMATION_KEYS      keys folder (``formation keys``): mutual TLS as this role's identity
"""
from __future__ import annotations

import argparse
import os
import re

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


_ENDPOINT = re.compile(r"^[A-Za-z0-9_-]+/\S+$")


def check_endpoints(args):
    """Every ``--listen``/``--connect`` endpoint is ``<protocol>/<address>`` (ConfigError otherwise)."""
    from .config import ConfigError
    for flag in ("listen", "connect"):
        for e in getattr(args, flag, None) or []:
            if not _ENDPOINT.match(e):
                raise ConfigError(f"--{flag}: {e!r} is not an endpoint: write <protocol>/<address>, "
                                  f"e.g. tcp/127.0.0.1:7447")


def _endpoints(text):
    return [e.strip() for e in text.split(",") if e.strip()]


def _env_list(name, default):
    v = os.environ.get(name)
    return _endpoints(v) if v else ([default] if default else [])


class _Endpoints(argparse.Action):
    """--connect/--listen may repeat, and each may hold a comma-separated list."""

    def __call__(self, parser, namespace, values, option_string=None):
        cur = getattr(namespace, self.dest)
        if cur is self.default:
            cur = []
        setattr(namespace, self.dest, cur + _endpoints(values))


def _connect(p, default=DEFAULT_CONNECT, help_text="Zenoh endpoint(s) of the router"):
    p.add_argument("--connect", action=_Endpoints, default=_env_list("FORMATION_CONNECT", default),
                   metavar="ENDPOINT", help=f"{help_text} [FORMATION_CONNECT]")


def _fleet(p):
    p.add_argument("--fleet", default=os.environ.get("FORMATION_FLEET", "demo"),
                   help="key namespace (formation/<fleet>/...) [FORMATION_FLEET, default demo]")


def _keys(p, who):
    p.add_argument("--keys", default=os.environ.get("FORMATION_KEYS") or None, metavar="DIR",
                   help=f"keys folder from `formation keys`: speak mutual TLS only, as {who} [FORMATION_KEYS]")


def _required(p, flag, env, type=str, help=""):
    """A flag that is required unless its environment variable is set (the flag wins)."""
    val = os.environ.get(env)
    p.add_argument(flag, type=type, default=val or None, required=val is None,   # argparse converts it
                   help=f"{help} [{env}]")


def _observe(p):
    """--mcap and --foxglove (formation.mcap_record, formation.live: imported only when given)."""
    p.add_argument("--mcap", action="store_true", help="also write run.mcap next to each run's record")
    p.add_argument("--foxglove", metavar="[HOST:]PORT", default=None,
                   help="serve the run live over the Foxglove WebSocket protocol (host default 127.0.0.1)")


def cmd_router(args):
    from . import node
    return node.run_router(args.listen, args.connect, keys=args.keys)


def cmd_tracker(args):
    from formation.tracker.process import main
    return main(args)


def cmd_agent(args):
    from formation.agents.process import main
    if args.id < 1:
        raise SystemExit("formation agent: error: --id must be >= 1")
    return main(args)


def cmd_supervisor(args):
    from formation.supervisor.process import main
    return main(args)


def cmd_perturb(args):
    from formation.supervisor.inject import main
    return main(args)


def cmd_bridge(args):
    from formation.bridge.process import main
    return main(args)


def cmd_monitor(args):
    from . import monitor
    if args.window <= 0 or args.interval <= 0:
        raise SystemExit("formation monitor: error: --window and --interval must be > 0")
    return monitor.main(args)


def cmd_run(args):
    from . import launch
    return launch.main(args)


def add_parsers(sub):
    r = sub.add_parser("router", help="a Zenoh router (multicast scouting off)")
    r.add_argument("--listen", action=_Endpoints, default=_env_list("FORMATION_LISTEN", DEFAULT_LISTEN),
                   metavar="ENDPOINT", help=f"endpoint(s) to listen on [FORMATION_LISTEN, default {DEFAULT_LISTEN}]")
    _connect(r, default=None, help_text="other routers to link to (several sites)")
    _keys(r, "`router`, enforcing the access-control rules of the folder")
    r.set_defaults(func=cmd_router)

    t = sub.add_parser("tracker", help="the lab: robot bodies and camera")
    _connect(t)
    _fleet(t)
    _keys(t, "`tracker`")
    t.set_defaults(func=cmd_tracker)

    a = sub.add_parser("agent", help="one robot: compensator and coupled law")
    _required(a, "--id", "FORMATION_ID", type=int, help="robot id, 1-based")
    _connect(a)
    _fleet(a)
    _keys(a, "`agent-<id>`")
    a.set_defaults(func=cmd_agent)

    s = sub.add_parser("supervisor", help="run an experiment (or a sweep) on the live system")
    _required(s, "--config", "FORMATION_CONFIG", help="run or sweep configuration (TOML)")
    _required(s, "--out", "FORMATION_OUT", help="output folder")
    _connect(s)
    s.add_argument("--fleet", default=os.environ.get("FORMATION_FLEET") or None,
                   help="key namespace; overrides [experiment] fleet of the config [FORMATION_FLEET]")
    _keys(s, "`supervisor`")
    s.add_argument("--wait", type=float, default=float(os.environ.get("FORMATION_WAIT_ALIVE", "60")),
                   help="seconds to wait for the tracker and agents to be alive [FORMATION_WAIT_ALIVE, default 60]")
    _observe(s)
    s.set_defaults(func=cmd_supervisor)

    q = sub.add_parser("perturb", help="move a robot during a live run (realtime experiments)")
    _connect(q)
    _fleet(q)
    _keys(q, "`supervisor` (only the supervisor may perturb)")
    q.add_argument("--robot", type=int, required=True, help="robot id, 1-based")
    where = q.add_mutually_exclusive_group(required=True)
    where.add_argument("--offset", type=float, nargs=3, metavar=("DX", "DY", "DTHETA"),
                       help="from its current pose (m, m, rad)")
    where.add_argument("--pose", type=float, nargs=3, metavar=("X", "Y", "THETA"), help="absolute pose")
    q.add_argument("--at", type=float, default=0.0,
                   help="experiment time (s) from which it applies; default 0 = the next frame")
    q.set_defaults(func=cmd_perturb)

    b = sub.add_parser("bridge", help="ROS 2 robots over rmw_zenoh in place of the simulated lab (arena.source = ros2)")
    _connect(b)
    _fleet(b)
    b.add_argument("--ros-domain", type=int, default=int(os.environ.get("FORMATION_ROS_DOMAIN", "0")),
                   help="ROS_DOMAIN_ID of the robots, 0..232 [FORMATION_ROS_DOMAIN, default 0]")
    b.add_argument("--distro", choices=["jazzy"], default="jazzy",
                   help="ROS 2 distribution whose rmw_zenoh wire format is spoken (jazzy: rmw_zenoh_cpp >= 0.2.4)")
    b.add_argument("--cmd-topic", default="/robot{i}/cmd_vel", help="geometry_msgs/msg/Twist topic per robot "
                   "({i} = robot id) [default /robot{i}/cmd_vel]")
    b.add_argument("--pose-topic", default="/robot{i}/pose", help="pose topic per robot [default /robot{i}/pose]")
    b.add_argument("--pose-type", choices=["pose", "odom"], default="pose",
                   help="pose: geometry_msgs/msg/PoseStamped, odom: nav_msgs/msg/Odometry [default pose]")
    _keys(b, "`bridge` (the ROS 2 robots then connect with `formation ros2-session` configs)")
    b.set_defaults(func=cmd_bridge)

    o = sub.add_parser("monitor", help="live rates, bytes, latency p50/p99 and liveness of every key (passive)")
    _connect(o)
    _fleet(o)
    o.add_argument("--once", action="store_true", help="print one snapshot after one window and exit")
    o.add_argument("--json", action="store_true", help="print JSON (one document per snapshot)")
    o.add_argument("--window", type=float, default=2.0, help="seconds of wall clock the rates cover (default 2)")
    o.add_argument("--interval", type=float, default=1.0, help="seconds between redraws (default 1)")
    _keys(o, "`monitor` (read-only: the router lets it subscribe, never put)")
    o.set_defaults(func=cmd_monitor)

    n = sub.add_parser("run", help="everything on this machine: router, tracker, agents, supervisor")
    _required(n, "--config", "FORMATION_CONFIG", help="run or sweep configuration (TOML)")
    _required(n, "--out", "FORMATION_OUT", help="output folder")
    n.add_argument("--secure", action="store_true",
                   help="throwaway keys for this run: every role over mutual TLS, the router enforcing access control")
    _observe(n)
    n.set_defaults(func=cmd_run)

    from . import security
    security.add_keys_parser(sub)
    security.add_ros2_session_parser(sub)
