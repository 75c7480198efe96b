"""Identities, mutual TLS and the router's access-control policy (Zenoh's own mechanisms).

One certificate authority signs one key pair per identity; the certificate's
common name *is* the identity the router's access control sees::

    router  tracker  supervisor  bridge  monitor  agent-1 ... agent-M  ros2-robot-1 ... ros2-robot-M

``bridge`` is ``formation bridge`` (it stands in for the tracker on a ROS 2 fleet, and its guard
speaks as it too); ``monitor`` is ``formation monitor``, read-only (it may subscribe and ask the
config, never put); ``ros2-robot-<i>`` is the ROS 2 side of robot i (its rmw_zenoh nodes, in the
namespace ``/robot<i>``): see :func:`ros2_session` for the session config such a node needs.

A keys folder (made by ``formation keys --out DIR --robots M``) holds, all
readable only by their owner (0600, folder 0700)::

    ca.pem  ca.key                  the authority (ca.key only signs new identities)
    <name>.pem  <name>.key          each identity's certificate and private key (ECDSA P-256)
    access_control.json             the router's rules (Zenoh ``access_control``)

With ``--keys DIR`` a role speaks TLS only (``tls/HOST:PORT``; a ``tcp/`` endpoint
is turned into ``tls/``), presents its own certificate and checks the peer's
against the CA; the router demands a client certificate (``enable_mtls``) and
enforces the policy: default deny, and each identity may put, subscribe,
declare and query only the keys of :func:`permissions`, less those of
:func:`denials` (deny wins). Keys are matched as fleet-independent patterns
(``formation/*/...``), so one folder serves every fleet; the ROS 2 keys likewise
match any domain (``<domain>/...``, ``@ros2_lv/<domain>/...``). Clients check
that the router's certificate names the host they dial
(``verify_name_on_connect``): the router's certificate carries the names and
addresses of :data:`ROUTER_HOSTS` plus any ``--router-host``.

Nothing here is imported unless a role is given keys (the hot path stays as it is).
"""
from __future__ import annotations

import datetime
import ipaddress
import json
import os
import re

from .config import ConfigError

CA = "ca"
ROUTER, TRACKER, SUPERVISOR = "router", "tracker", "supervisor"
BRIDGE, MONITOR = "bridge", "monitor"
ROLES = (ROUTER, TRACKER, SUPERVISOR, BRIDGE, MONITOR)      # the identities every folder has
ACL_FILE = "access_control.json"
ROUTER_HOSTS = ("router", "localhost", "127.0.0.1", "::1")   # names/addresses in the router's certificate
VALID_DAYS = 825
_AGENT = re.compile(r"^agent-([1-9][0-9]*)\.pem$")
_ROS2_ROBOT = re.compile(r"^ros2-robot-([1-9][0-9]*)\.pem$")


class SecurityError(ConfigError):
    """Missing or unusable keys: reported as one line (``formation: error: ...``), never a traceback."""


def agent_name(i: int) -> str:
    return f"agent-{i}"


def ros2_robot_name(i: int) -> str:
    """The ROS 2 side of robot i (its rmw_zenoh nodes in namespace ``/robot<i>``)."""
    return f"ros2-robot-{i}"


def identities(robots: int) -> list[str]:
    return (list(ROLES) + [agent_name(i) for i in range(1, robots + 1)]
            + [ros2_robot_name(i) for i in range(1, robots + 1)])


# ---------------------------------------------------------------- the policy
#: Zenoh ACL message kinds.
MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
            "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")


#: the ROS 2 graph (liveliness tokens); a chunk starting with ``@`` is verbatim in Zenoh: ``**`` never
#: matches it, so it is named wherever it is allowed
ROS2_GRAPH = "@ros2_lv"
#: the namespace of robot i's ROS 2 side, as the bridge's default topic templates (``/robot{i}/...``)
ROS2_NAMESPACE = "robot{i}"


def _ros2_data(rtype) -> str:
    """Data keys of one ROS 2 message type on any topic of any domain: ``<domain>/<topic...>/<type>/<hash>``.

    The DDS type chunk (``geometry_msgs::msg::dds_::Twist_``) never occurs in a fleet key, so this
    pattern cannot reach ``formation/...``.
    """
    return f"*/**/{rtype.dds}/*"


def permissions(name: str) -> dict[str, list[str]]:
    """What an identity may send into the router: ACL message kind -> key patterns (any fleet).

    Everything else it sends is dropped by the router (default deny), and so is whatever
    :func:`denials` names even where this allows it. What reaches a client is bounded by what it
    may subscribe to, so outgoing traffic is not filtered again.
    """
    f = "formation/*"
    if name == TRACKER:
        # it serves the truth history (frames the supervisor missed) and watches the supervisors'
        # tokens. It may not put on run: when a run's supervisor is gone for good the tracker's abort
        # is dropped here, and the agents free themselves after their idle timeout instead.
        return {"put": [f"{f}/robot/*/pose", f"{f}/truth", f"{f}/stats/tracker/0"],
                "declare_subscriber": [f"{f}/run", f"{f}/perturb", f"{f}/robot/*/cmd"],
                "declare_queryable": [f"{f}/truth/history"], "reply": [f"{f}/truth/history"],
                "declare_liveliness_subscriber": [f"{f}/alive/supervisor/*"],
                "liveliness_query": [f"{f}/alive/supervisor/*"],
                "liveliness_token": [f"{f}/alive/tracker/0"]}
    if name == BRIDGE:
        # the tracker's part for poses and run control (no truth: there is none), and on the ROS 2
        # side: Twists out (any robot's cmd_vel), PoseStamped/Odometry in, the tokens of its node
        from . import ros2_wire as r
        return {"put": [f"{f}/robot/*/pose", f"{f}/stats/bridge/0", _ros2_data(r.TWIST)],
                "declare_subscriber": [f"{f}/run", f"{f}/robot/*/cmd",
                                       *(_ros2_data(t) for t in r.POSE_TYPES.values())],
                "liveliness_token": [f"{f}/alive/bridge/0",
                                     f"{ROS2_GRAPH}/*/*/*/*/*/%/%/formation_bridge/**"]}
    if name == MONITOR:                          # read-only: subscribe and ask, never put or declare
        return {"declare_subscriber": [f"{f}/**"], "query": [f"{f}/config"],
                "declare_liveliness_subscriber": [f"{f}/alive/**"], "liveliness_query": [f"{f}/alive/**"]}
    if name == SUPERVISOR:                       # also `formation perturb`, which is the supervisor's tool
        return {"put": [f"{f}/run", f"{f}/perturb"],
                "declare_queryable": [f"{f}/config"], "reply": [f"{f}/config"],
                "query": [f"{f}/config", f"{f}/truth/history"],
                "declare_subscriber": [f"{f}/stats/**", f"{f}/truth", f"{f}/robot/*/cmd"],
                "liveliness_token": [f"{f}/alive/supervisor/*"],       # one supervisor per fleet
                "declare_liveliness_subscriber": [f"{f}/alive/**"], "liveliness_query": [f"{f}/alive/**"]}
    m = re.fullmatch(r"agent-([1-9][0-9]*)", name)
    if m:
        i = m.group(1)
        return {"put": [f"{f}/robot/{i}/error", f"{f}/robot/{i}/cmd", f"{f}/stats/agent/{i}"],
                "liveliness_token": [f"{f}/alive/agent/{i}"],
                # its pose, the errors of the robots it receives from (the topology is per run, so any
                # robot's), the control plane; the resolved config also travels in the prepare message
                "declare_subscriber": [f"{f}/robot/{i}/pose", f"{f}/robot/*/error", f"{f}/run"],
                "query": [f"{f}/config"]}
    m = re.fullmatch(r"ros2-robot-([1-9][0-9]*)", name)
    if m:
        # robot i's rmw_zenoh nodes: their own namespace only (topics, services, graph tokens), any
        # domain; the graph of the domain may be read (that is how rmw_zenoh discovers)
        ns = ROS2_NAMESPACE.format(i=m.group(1))
        own = f"*/{ns}/**"
        return {"put": [own], "declare_subscriber": [own], "declare_queryable": [own], "reply": [own],
                "query": [own], "liveliness_token": [f"{ROS2_GRAPH}/*/*/*/*/*/*/%{ns}/**"],
                "declare_liveliness_subscriber": [f"{ROS2_GRAPH}/**"], "liveliness_query": [f"{ROS2_GRAPH}/**"]}
    if name == ROUTER:                           # another site's router relays everything
        return {kind: ["**", f"{ROS2_GRAPH}/**"] for kind in MESSAGES}
    raise SecurityError(f"unknown identity {name!r}")


def denials(name: str) -> dict[str, list[str]]:
    """What an identity may not send even where :func:`permissions` allows it (deny wins in Zenoh's ACL).

    Only the bridge drives: a robot's ROS 2 side may publish in its namespace, but no Twist (its
    own ``cmd_vel`` included), so a stolen robot identity cannot drive that robot either.
    """
    if re.fullmatch(r"ros2-robot-([1-9][0-9]*)", name):
        from . import ros2_wire as r
        return {"put": [_ros2_data(r.TWIST)]}
    return {}


def access_control(names) -> dict:
    """The router's Zenoh ``access_control`` section for these identities."""
    rules = [{"id": "deliver", "messages": list(MESSAGES), "flows": ["egress"], "permission": "allow",
              "key_exprs": ["**", f"{ROS2_GRAPH}/**"]}]
    subjects = [{"id": "anyone-with-a-certificate"}]
    policies = [{"id": "deliver", "rules": ["deliver"], "subjects": ["anyone-with-a-certificate"]}]
    for name in names:
        ids = []
        for permission, table in (("allow", permissions(name)), ("deny", denials(name))):
            for kind, keys in table.items():
                rid = f"{name}:{kind}" + (":deny" if permission == "deny" else "")
                rules.append({"id": rid, "messages": [kind], "flows": ["ingress"], "permission": permission,
                              "key_exprs": keys})
                ids.append(rid)
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": name, "rules": ids, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# ---------------------------------------------------------------- files
def _write_private(path, data: bytes):
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def cert_path(keys, name):
    return os.path.join(keys, f"{name}.pem")


def key_path(keys, name):
    return os.path.join(keys, f"{name}.key")


def agents_in(keys, pattern=_AGENT) -> list[int]:
    """Robot ids with an agent certificate (or another ``pattern``'s) in the keys folder, sorted."""
    return sorted(int(m.group(1)) for f in os.listdir(keys) if (m := pattern.match(f)))


def names_in(keys) -> list[str]:
    """Every identity with a certificate in the folder, in :func:`identities` order."""
    return (list(ROLES) + [agent_name(i) for i in agents_in(keys)]
            + [ros2_robot_name(i) for i in agents_in(keys, _ROS2_ROBOT)])


def _name_of(host: str):
    from cryptography import x509
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _issue(ca_cert, ca_key, name, hosts=(), now=None):
    """A certificate for ``name`` signed by the CA; -> (cert, key)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    now = now or datetime.datetime.now(datetime.timezone.utc)
    key = ec.generate_private_key(ec.SECP256R1())
    usage = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if name == ROUTER else [])
    b = (x509.CertificateBuilder()
         .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
         .issuer_name(ca_cert.subject).public_key(key.public_key())
         .serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(minutes=5))
         .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.KeyUsage(True, False, False, False, False, False, False, False, False), critical=True)
         .add_extension(x509.ExtendedKeyUsage(usage), critical=False))
    # only the router's certificate names hosts: no other identity can pass for the router
    b = b.add_extension(x509.SubjectAlternativeName([_name_of(h) for h in hosts] or [x509.DNSName(name)]),
                        critical=False)
    return b.sign(ca_key, hashes.SHA256()), key


def _new_ca(now):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "formation-ca")])
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True)
            .sign(key, hashes.SHA256()))
    return cert, key


def _router_hosts_of(cert) -> set[str]:
    from cryptography import x509
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return set()
    return {str(n.value) for n in san}


def make_keys(out, robots: int, force=False, router_hosts=()) -> dict:
    """Create (or complete) a keys folder; existing keys are kept unless ``force``.

    -> ``{"created": [names], "kept": [names]}``. The router's certificate is re-issued
    (same CA) when it does not name every requested router host.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    if robots < 1:
        raise SecurityError(f"--robots must be >= 1, got {robots}")
    pem = serialization.Encoding.PEM
    try:
        os.makedirs(out, mode=0o700, exist_ok=True)
        os.chmod(out, 0o700)
    except OSError as exc:
        raise SecurityError(f"cannot make the keys folder {out}: {exc.strerror}") from None
    now = datetime.datetime.now(datetime.timezone.utc)
    created, kept = [], []
    ca_files = (cert_path(out, CA), key_path(out, CA))
    if not force and all(os.path.exists(p) for p in ca_files):
        try:
            with open(ca_files[0], "rb") as f:
                ca_cert = x509.load_pem_x509_certificate(f.read())
            with open(ca_files[1], "rb") as f:
                ca_key = serialization.load_pem_private_key(f.read(), password=None)
        except (OSError, ValueError) as exc:
            raise SecurityError(f"{out}: unreadable CA ({exc}); use --force to make a new one") from None
        kept.append(CA)
    else:
        ca_cert, ca_key = _new_ca(now)
        _write_private(ca_files[1], ca_key.private_bytes(pem, serialization.PrivateFormat.PKCS8,
                                                         serialization.NoEncryption()))
        _write_private(ca_files[0], ca_cert.public_bytes(pem))
        created.append(CA)
        force = True                                  # a new CA invalidates every old certificate
    hosts = list(dict.fromkeys([*ROUTER_HOSTS, *router_hosts]))
    for name in identities(robots):
        files = (cert_path(out, name), key_path(out, name))
        if not force and all(os.path.exists(p) for p in files):
            if name != ROUTER:
                kept.append(name)
                continue
            with open(files[0], "rb") as f:
                have = _router_hosts_of(x509.load_pem_x509_certificate(f.read()))
            if {str(_name_of(h).value) for h in hosts} <= have:
                kept.append(name)
                continue
        cert, key = _issue(ca_cert, ca_key, name, hosts if name == ROUTER else (), now)
        _write_private(files[1], key.private_bytes(pem, serialization.PrivateFormat.PKCS8,
                                                   serialization.NoEncryption()))
        _write_private(files[0], cert.public_bytes(pem))
        created.append(name)
    _write_private(os.path.join(out, ACL_FILE), (json.dumps(access_control(names_in(out)), indent=1) + "\n").encode())
    return {"created": created, "kept": kept, "agents": len(agents_in(out)),
            "ros2_robots": len(agents_in(out, _ROS2_ROBOT))}


# ---------------------------------------------------------------- Zenoh config
def tls_endpoints(endpoints) -> list[str]:
    """``tcp/H:P`` -> ``tls/H:P``; ``tls/`` kept; any other protocol is refused."""
    out = []
    for e in endpoints:
        proto, sep, rest = e.partition("/")
        if not sep or proto not in ("tcp", "tls"):
            raise SecurityError(f"endpoint {e!r}: with --keys only tls/HOST:PORT (or tcp/, made tls/) is allowed")
        out.append(f"tls/{rest}")
    return out


def _need(path, what):
    if not os.path.isfile(path):
        raise SecurityError(f"{what}: {path} is missing (make it with `formation keys --out DIR --robots M`)")
    return path


def tls_section(keys, name) -> dict:
    """The ``transport/link/tls`` section for identity ``name`` (files checked to exist)."""
    ca = _need(cert_path(keys, CA), "the CA certificate")
    cert = _need(cert_path(keys, name), f"the certificate of {name}")
    key = _need(key_path(keys, name), f"the private key of {name}")
    return {"root_ca_certificate": ca, "enable_mtls": True, "verify_name_on_connect": True,
            "listen_certificate": cert, "listen_private_key": key,
            "connect_certificate": cert, "connect_private_key": key}


def router_acl(keys) -> dict:
    path = _need(os.path.join(keys, ACL_FILE), "the router's access-control rules")
    try:
        with open(path) as f:
            acl = json.load(f)
    except (OSError, ValueError) as exc:
        raise SecurityError(f"{path}: unreadable access-control rules ({exc})") from None
    if not isinstance(acl, dict) or acl.get("enabled") is not True:
        raise SecurityError(f"{path}: access control is not enabled")
    return acl


def apply(conf, keys, name, mode):
    """Make a Zenoh config speak mutual TLS as ``name`` (and enforce the policy on a router)."""
    conf.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    conf.insert_json5("transport/link/tls", json.dumps(tls_section(keys, name)))
    if mode == "router":
        conf.insert_json5("access_control", json.dumps(router_acl(keys)))
    return conf


# ---------------------------------------------------------------- the ROS 2 side
def ros2_session(keys, robot: int, connect, key_dir=None, router_listen=None) -> dict:
    """The Zenoh session config of robot ``robot``'s rmw_zenoh nodes behind a secured router.

    A ROS 2 node reads it from ``ZENOH_SESSION_CONFIG_URI`` (rmw_zenoh_cpp; in place of its
    ``DEFAULT_RMW_ZENOH_SESSION_CONFIG.json5``). What differs from rmw_zenoh's default, and why:

    * ``mode: "client"``: every sample goes through the router, where the access control is
      (rmw_zenoh's default ``peer`` nodes open direct links to each other, which no router sees);
    * ``connect``: the fleet router over ``tls/`` only (waiting for it, retrying up to every 1 s),
      no ``listen`` endpoint, scouting off;
    * ``transport/link/tls``: the CA, and the certificate and key of ``ros2-robot-<robot>``
      (mutual TLS, the router's name checked). ``key_dir``: where those three files are on the
      robot (default: the keys folder, absolute).

    With ``router_listen`` (endpoints, e.g. ``tcp/127.0.0.1:7447``) it is instead the config of a
    router *on the robot* (``rmw_zenohd``, ``ZENOH_ROUTER_CONFIG_URI``): its nodes stay rmw_zenoh's
    default peers on that router, which listens there (keep it to the robot: nothing checks who
    connects to it) and links to the fleet router as ``ros2-robot-<robot>``; gossip stays on so the
    robot's own peers find each other.
    """
    name = ros2_robot_name(robot)
    for path, what in ((cert_path(keys, CA), "the CA certificate"), (cert_path(keys, name), f"the certificate of {name}"),
                       (key_path(keys, name), f"the private key of {name}")):
        _need(path, what)
    where = os.path.abspath(keys) if key_dir is None else key_dir
    tls = {"root_ca_certificate": os.path.join(where, f"{CA}.pem"), "enable_mtls": True,
           "verify_name_on_connect": True,
           "connect_certificate": os.path.join(where, f"{name}.pem"),
           "connect_private_key": os.path.join(where, f"{name}.key")}
    if router_listen:
        local = list(router_listen)
        protocols = ["tls"] + sorted({e.partition("/")[0] for e in local} - {"tls"})
        return {"mode": "router",
                "connect": {"endpoints": tls_endpoints(connect), "timeout_ms": -1,
                            "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}},
                "listen": {"endpoints": local},
                "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
                "transport": {"link": {"protocols": protocols, "tls": tls}}}
    return {"mode": "client",
            # wait for the router (a robot may boot first), retrying as the fleet's roles do
            "connect": {"endpoints": tls_endpoints(connect), "timeout_ms": -1,
                        "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}},
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"protocols": ["tls"], "tls": tls}}}


def cmd_ros2_session(args) -> int:
    import sys
    try:
        conf = ros2_session(args.keys, args.robot, args.connect, args.key_dir, args.router_listen)
    except SecurityError as exc:
        print(f"formation ros2-session: error: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(conf, indent=2) + "\n"
    if args.out:
        _write_private(args.out, text.encode())
        var = "ZENOH_ROUTER_CONFIG_URI" if args.router_listen else "ZENOH_SESSION_CONFIG_URI"
        print(f"export RMW_IMPLEMENTATION=rmw_zenoh_cpp {var}={os.path.abspath(args.out)}")
    else:
        sys.stdout.write(text)
    return 0


def add_ros2_session_parser(sub):
    p = sub.add_parser("ros2-session", help="the rmw_zenoh session config of a ROS 2 robot behind a secured router")
    p.add_argument("--keys", required=True, metavar="DIR", help="keys folder from `formation keys`")
    p.add_argument("--robot", type=int, required=True, help="robot id (identity ros2-robot-<id>, namespace /robot<id>)")
    p.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                   help="the fleet router as the robot reaches it, tls/HOST:PORT (repeatable)")
    p.add_argument("--key-dir", default=None, metavar="PATH",
                   help="where ca.pem and the robot's .pem/.key are on the robot (default: the keys folder)")
    p.add_argument("--router-listen", action="append", default=None, metavar="ENDPOINT",
                   help="make the config of a router on the robot (rmw_zenohd, ZENOH_ROUTER_CONFIG_URI) listening "
                        "here for the robot's own nodes, e.g. tcp/127.0.0.1:7447, and linked to the fleet router")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="write the config here (0600; .json5) and print the environment to set; default stdout")
    p.set_defaults(func=cmd_ros2_session)
    return p


# ---------------------------------------------------------------- command line
def cmd_keys(args) -> int:
    import sys
    try:
        report = make_keys(args.out, args.robots, force=args.force, router_hosts=args.router_host or ())
    except SecurityError as exc:
        print(f"formation keys: error: {exc}", file=sys.stderr)
        return 2
    made = ", ".join(report["created"]) or "nothing"
    print(f"formation keys: {args.out}: created {made}; kept {len(report['kept'])}; "
          f"access control for router, tracker, supervisor, bridge, monitor, {report['agents']} agent(s) "
          f"and {report['ros2_robots']} ROS 2 robot(s)")
    return 0


def add_keys_parser(sub):
    p = sub.add_parser("keys", help="make a CA, one key pair per identity, and the router's access control")
    p.add_argument("--out", required=True, help="keys folder (made 0700; every file 0600)")
    p.add_argument("--robots", type=int, required=True, help="identities agent-1 .. agent-M")
    p.add_argument("--router-host", action="append", metavar="HOST",
                   help=f"a name or address clients dial the router by (repeatable); always: {', '.join(ROUTER_HOSTS)}")
    p.add_argument("--force", action="store_true", help="make everything anew, with a new CA")
    p.set_defaults(func=cmd_keys)
    return p
