"""A tiny multi-host lab on one Linux machine: one network namespace per host.

Used by ``tests/test_netns.py`` and ``tools/netns_report.py``. Needs root and
iproute2 (``ip netns``). Nothing touches the root namespace: a dedicated
*switch* namespace holds a bridge ``br0``; every host namespace gets one veth
``eth0`` (created directly inside it) whose peer sits in the switch namespace,
enslaved to the bridge. Addresses come from a private test subnet that only
exists inside these namespaces (default 10.77.0.0/24), IPv6 is disabled there
so no neighbour-discovery chatter lands in the byte counters.

Names: every namespace is ``fmt<pid>-<host>`` (the pid of the process that
made it), so several labs can coexist, and :func:`cleanup_stale` can remove
the leftovers of crashed runs (a ``fmt<pid>-`` whose pid is gone).

Usage::

    with Lab({"router": 1, "agent1": 11}) as lab:
        p = lab.spawn("router", [exe, "router", "--listen", f"tcp/{lab.ip('router')}:7447"], log=...)
        before = lab.counters()
        ...
        after = lab.counters()

Leaving the ``with`` block (normally, by an exception, by Ctrl-C, or at
interpreter exit through ``atexit``) kills every process group it started and
deletes every namespace it made.

Capped links: ``lab.cap(host, rate_bit=..., burst_bytes=..., latency_s=...)`` puts a token-bucket
filter (``tc qdisc ... tbf``) on both ends of the host's link: its own ``eth0`` (what it sends) and
its port on the bridge (what it receives), so each direction carries at most ``rate_bit`` bit/s
(the L2 frame bytes count), bursts of ``burst_bytes`` pass at line rate, and a packet that would
wait longer than ``latency_s`` in the queue is dropped. :meth:`Lab.qdisc_stats` reads the filters'
sent/dropped/overlimit counters. (``netem`` is not available on every kernel; ``tbf`` is checked by
:func:`tbf_unavailable_reason`.)

Run ``python tools/netns_lab.py zenoh {router,pub,sub} ...`` for the plain-Zenoh
probes the harness self-test uses (no project code involved).
"""
from __future__ import annotations

import atexit
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from formation.launch import Processes  # noqa: E402  (the project's one process launcher)

FAMILY = "fmt"                       # every namespace name starts with fmt<pid>-
_NAME_RE = re.compile(rf"^{FAMILY}(\d+)-")
IFACE = "eth0"                       # the host side of each veth, inside its namespace
COUNTERS = ("tx_bytes", "rx_bytes", "tx_packets", "rx_packets")


class LabError(RuntimeError):
    pass


def _ip(*args, check=True, timeout=10.0):
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=timeout)
    if check and r.returncode != 0:
        raise LabError(f"ip {' '.join(args)}: {r.stderr.strip() or r.returncode}")
    return r


def unavailable_reason():
    """Why a lab cannot be built here (None when it can)."""
    if not sys.platform.startswith("linux"):
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root (run as root, as CI does)"
    if shutil.which("ip") is None:
        return "iproute2's `ip` is not installed"
    probe = f"{FAMILY}{os.getpid()}-probe"
    try:
        r = _ip("netns", "add", probe, check=False)
        if r.returncode != 0:
            return f"`ip netns add` fails here: {r.stderr.strip()}"
        r = _ip("-n", probe, "link", "add", "p0", "type", "veth", "peer", "name", "p1", check=False)
        if r.returncode != 0:
            return f"veth pairs cannot be created here: {r.stderr.strip()}"
        r = _ip("-n", probe, "link", "add", "b0", "type", "bridge", check=False)
        if r.returncode != 0:
            return f"bridges cannot be created here: {r.stderr.strip()}"
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"`ip netns` is unavailable: {exc}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


def tbf_unavailable_reason():
    """Why ``tc qdisc ... tbf`` cannot cap a link here (None when it can); needs a working lab first."""
    if shutil.which("tc") is None:
        return "iproute2's `tc` is not installed"
    probe = f"{FAMILY}{os.getpid()}-tbfprobe"
    try:
        _ip("netns", "add", probe)
        _ip("-n", probe, "link", "add", "p0", "type", "veth", "peer", "name", "p1")
        _ip("-n", probe, "link", "set", "p0", "up")
        r = subprocess.run(["ip", "netns", "exec", probe, "tc", "qdisc", "replace", "dev", "p0", "root", "tbf",
                            "rate", "1mbit", "burst", "4kb", "latency", "50ms"],
                           capture_output=True, text=True, timeout=10)
        if r.returncode != 0:
            return f"the tbf qdisc is unavailable here: {r.stderr.strip()}"
    except (OSError, subprocess.TimeoutExpired, LabError) as exc:
        return f"cannot probe tbf: {exc}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


def list_namespaces():
    r = _ip("netns", "list", check=False)
    return [line.split()[0] for line in r.stdout.splitlines() if line.strip()]


def _pid_alive(pid):
    """True for a running process; a zombie (killed, not yet reaped) counts as gone."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _kill_pids_in(ns):
    r = _ip("netns", "pids", ns, check=False)
    pids = [int(p) for p in r.stdout.split() if p.isdigit()]
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 2.0
        while pids and time.monotonic() < deadline:
            pids = [p for p in pids if _pid_alive(p)]
            time.sleep(0.05)
        if not pids:
            return


def delete_namespace(ns):
    """Kill whatever still runs in ``ns`` (only ever one of ours), then delete it."""
    _kill_pids_in(ns)
    _ip("netns", "del", ns, check=False)


def cleanup_stale(family=FAMILY):
    """Delete namespaces ``<family><pid>-*`` left by runs whose process is gone. Returns their names."""
    gone = []
    pat = re.compile(rf"^{re.escape(family)}(\d+)-")
    for ns in list_namespaces():
        m = pat.match(ns)
        if m and not _pid_alive(int(m.group(1))):
            delete_namespace(ns)
            gone.append(ns)
    return gone


class Lab:
    """Hosts in their own network namespaces on one bridge in a switch namespace."""

    def __init__(self, hosts, subnet="10.77.0", prefix=None):
        """``hosts``: mapping host name -> last octet of its address in ``subnet``.0/24."""
        self.prefix = prefix or f"{FAMILY}{os.getpid()}-"
        if not _NAME_RE.match(self.prefix):
            raise LabError(f"prefix must look like {FAMILY}<pid>-, got {self.prefix!r}")
        self.subnet = subnet
        self.hosts = dict(hosts)
        octets = list(self.hosts.values())
        if len(set(octets)) != len(octets) or not all(1 <= o <= 254 for o in octets):
            raise LabError(f"host octets must be distinct, 1..254: {self.hosts}")
        self.switch = self.prefix + "sw"
        self.made = []            # namespaces created, in order
        self.processes = Processes()   # every command started in a host, each in its own process group
        self._closed = False

    # ------------------------------------------------------------ set-up
    def ns(self, host):
        return self.prefix + host

    def ip(self, host):
        return f"{self.subnet}.{self.hosts[host]}"

    def _add_ns(self, name):
        _ip("netns", "add", name)
        self.made.append(name)
        # no IPv6 (router solicitations, DAD) and loopback up
        self.exec_(name, ["sysctl", "-qw", "net.ipv6.conf.all.disable_ipv6=1"], check=False)
        self.exec_(name, ["sysctl", "-qw", "net.ipv6.conf.default.disable_ipv6=1"], check=False)
        _ip("-n", name, "link", "set", "lo", "up")

    def _on_signal(self, signum, _frame):
        # SIGTERM/SIGHUP while the lab is up: unwind like Ctrl-C, so close() runs
        raise KeyboardInterrupt(f"signal {signum}")

    def up(self):
        cleanup_stale()
        atexit.register(self.close)
        self._old_handlers = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGHUP):
                try:
                    self._old_handlers[sig] = signal.signal(sig, self._on_signal)
                except (ValueError, OSError):
                    pass
        try:
            self._add_ns(self.switch)
            _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.switch, "link", "set", "br0", "up")
            for n, (host, octet) in enumerate(self.hosts.items()):
                ns = self.ns(host)
                self._add_ns(ns)
                port = f"p{n}"
                _ip("link", "add", IFACE, "netns", ns, "type", "veth", "peer", "name", port, "netns", self.switch)
                _ip("-n", self.switch, "link", "set", port, "master", "br0")
                _ip("-n", self.switch, "link", "set", port, "up")
                _ip("-n", ns, "addr", "add", f"{self.subnet}.{octet}/24", "dev", IFACE)
                _ip("-n", ns, "link", "set", IFACE, "up")
            self._wait_links()
        except BaseException:
            self.close()
            raise
        return self

    def _wait_links(self, timeout=10.0):
        deadline = time.monotonic() + timeout
        for host in self.hosts:
            while True:
                r = _ip("-n", self.ns(host), "-o", "link", "show", IFACE, check=False)
                if "LOWER_UP" in r.stdout and ",UP" in r.stdout:
                    break
                if time.monotonic() > deadline:
                    raise LabError(f"{host}: {IFACE} did not come up: {r.stdout.strip()}")
                time.sleep(0.05)

    def __enter__(self):
        return self.up()

    def __exit__(self, *exc):
        self.close()
        return False

    # ------------------------------------------------------------ running
    def exec_(self, ns, argv, check=True, timeout=10.0):
        r = subprocess.run(["ip", "netns", "exec", ns, *argv], capture_output=True, text=True, timeout=timeout)
        if check and r.returncode != 0:
            raise LabError(f"[{ns}] {' '.join(argv)}: {r.stderr.strip() or r.returncode}")
        return r

    def spawn(self, host, argv, log, env=None):
        """Start ``argv`` inside ``host``'s namespace in a new process group; output to ``log``.

        ``ip netns exec`` execs the command, so the returned Popen's pid is the command's own pid.
        """
        full_env = dict(os.environ if env is None else env)
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        name = f"{host}#{len(self.processes.procs)}"
        proc = self.processes.spawn(name, ["ip", "netns", "exec", self.ns(host), *argv], log=log, env=full_env)
        self.wait_in_netns(proc, host)
        return proc

    def wait_in_netns(self, proc, host, timeout=10.0):
        """Wait until ``ip netns exec`` has moved ``proc`` into ``host``'s namespace (or it exited)."""
        want = self.netns_inode(host)
        deadline = time.monotonic() + timeout
        while proc.poll() is None:
            try:
                if self.pid_netns_inode(proc.pid) == want:
                    return True
            except FileNotFoundError:
                pass
            if time.monotonic() > deadline:
                raise LabError(f"{host}: pid {proc.pid} did not enter namespace {self.ns(host)}")
            time.sleep(0.005)
        return False

    def netns_inode(self, host):
        return os.stat(f"/run/netns/{self.ns(host)}").st_ino

    def pid_netns_inode(self, pid):
        return os.stat(f"/proc/{pid}/ns/net").st_ino

    def _port(self, host):
        """The bridge port (in the switch namespace) of ``host``'s link."""
        return f"p{list(self.hosts).index(host)}"

    def _link_ends(self, host):
        return ((self.ns(host), IFACE, "tx"), (self.switch, self._port(host), "rx"))

    def cap(self, host, rate_bit, burst_bytes=None, latency_s=0.05):
        """Cap ``host``'s link to ``rate_bit`` bit/s in each direction with a tbf qdisc (see the module doc).

        ``burst_bytes`` defaults to 5 ms at the rate, at least two full-size frames (3028 B).
        Replaces an earlier cap; :meth:`uncap` removes it.
        """
        if not rate_bit > 0:
            raise LabError(f"cap {host}: rate must be > 0 bit/s, got {rate_bit!r}")
        burst = int(burst_bytes if burst_bytes is not None else max(3028, rate_bit / 8 * 0.005))
        for ns, dev, _dir in self._link_ends(host):
            self.exec_(ns, ["tc", "qdisc", "replace", "dev", dev, "root", "tbf", "rate", f"{int(rate_bit)}bit",
                            "burst", str(burst), "latency", f"{latency_s * 1000.0:g}ms"])
        return {"rate_bit": int(rate_bit), "burst_bytes": burst, "latency_s": float(latency_s)}

    def uncap(self, host):
        """Remove the cap of ``host``'s link (back to the default qdisc)."""
        for ns, dev, _dir in self._link_ends(host):
            self.exec_(ns, ["tc", "qdisc", "del", "dev", dev, "root"], check=False)

    def qdisc_stats(self, host):
        """``{"tx": {...}, "rx": {...}}`` of ``host``'s link: the root qdisc's ``kind`` and its counters
        ``sent_bytes``, ``sent_packets``, ``dropped``, ``overlimits`` (tx: what the host sent, rx: what it got)."""
        out = {}
        for ns, dev, direction in self._link_ends(host):
            r = self.exec_(ns, ["tc", "-s", "qdisc", "show", "dev", dev, "root"])
            out[direction] = parse_qdisc_stats(r.stdout)
        return out

    def counters(self, hosts=None):
        """``{host: {tx_bytes, rx_bytes, tx_packets, rx_packets}}`` of each host's ``eth0``,
        read from ``/sys/class/net/eth0/statistics`` inside its namespace."""
        out = {}
        files = [f"/sys/class/net/{IFACE}/statistics/{c}" for c in COUNTERS]
        for host in (self.hosts if hosts is None else hosts):
            r = self.exec_(self.ns(host), ["cat", *files])
            vals = [int(v) for v in r.stdout.split()]
            if len(vals) != len(COUNTERS):
                raise LabError(f"{host}: unreadable counters {r.stdout!r}")
            out[host] = dict(zip(COUNTERS, vals))
        return out

    def stop(self, grace=3.0):
        """SIGTERM every process group we started, wait up to ``grace`` s for all, then SIGKILL the rest."""
        self.processes.stop(grace)
        self.processes = Processes()

    def close(self):
        if self._closed:
            return
        self._closed = True
        handlers = getattr(self, "_old_handlers", {})
        for sig in handlers:                 # a second SIGTERM must not cut the clean-up short
            try:
                signal.signal(sig, signal.SIG_IGN)
            except (ValueError, OSError):
                pass
        try:
            self.stop()
        finally:
            for ns in reversed(self.made):
                delete_namespace(ns)
            self.made = []
            try:
                atexit.unregister(self.close)
            except Exception:
                pass
            for sig, old in handlers.items():
                try:
                    signal.signal(sig, old)
                except (ValueError, OSError, TypeError):
                    pass
            self._old_handlers = {}

    def leftovers(self):
        """Our namespaces that still exist (should be none after close)."""
        return [ns for ns in list_namespaces() if ns.startswith(self.prefix)]


_QDISC = re.compile(r"qdisc (\S+) .*?Sent (\d+) bytes (\d+) pkt \(dropped (\d+), overlimits (\d+)", re.S)


def parse_qdisc_stats(text):
    """Counters of the first qdisc in ``tc -s qdisc show`` output (zeros when none is shown)."""
    m = _QDISC.search(text)
    if not m:
        return {"kind": None, "sent_bytes": 0, "sent_packets": 0, "dropped": 0, "overlimits": 0}
    kind, sent, pkts, dropped, over = m.groups()
    return {"kind": kind, "sent_bytes": int(sent), "sent_packets": int(pkts), "dropped": int(dropped),
            "overlimits": int(over)}


def delta(before, after):
    return {h: {c: after[h][c] - before[h][c] for c in COUNTERS} for h in after}


# ---------------------------------------------------------------- plain Zenoh probes (harness self-test)
def _zenoh_config(mode, listen=(), connect=()):
    import json
    import zenoh
    cfg = {"mode": mode, "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    if listen:
        cfg["listen"] = {"endpoints": list(listen)}
    if connect:
        cfg["connect"] = {"endpoints": list(connect)}
    return zenoh.Config.from_json5(json.dumps(cfg))


def _probe_main(argv):
    """``zenoh router ENDPOINT`` | ``zenoh sub ENDPOINT KEY N`` | ``zenoh pub ENDPOINT KEY N SIZE``."""
    import zenoh
    role, endpoint = argv[0], argv[1]
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    if role == "router":
        s = zenoh.open(_zenoh_config("router", listen=[endpoint]))
        print("ready", flush=True)
        try:
            while not stop:
                time.sleep(0.05)
        finally:
            s.close()
        return 0
    key, n = argv[2], int(argv[3])
    s = zenoh.open(_zenoh_config("client", connect=[endpoint]))
    try:
        if role == "sub":
            got = []
            sub = s.declare_subscriber(key, lambda sample: got.append(len(sample.payload.to_bytes())))
            # announce readiness with a liveliness token, so the publisher waits for us
            token = s.liveliness().declare_token(key + "/ready")
            deadline = time.monotonic() + 20.0
            while len(got) < n and time.monotonic() < deadline and not stop:
                time.sleep(0.01)
            print(f"received {len(got)} {sum(got)}", flush=True)
            token.undeclare()
            sub.undeclare()
            return 0 if len(got) >= n else 1
        if role == "pub":
            size = int(argv[4])
            deadline = time.monotonic() + 20.0
            while not list(s.liveliness().get(key + "/ready", timeout=1.0)):
                if time.monotonic() > deadline:
                    print("no subscriber", flush=True)
                    return 1
                time.sleep(0.1)
            pub = s.declare_publisher(key)
            for k in range(n):
                pub.put(bytes([k % 256]) * size)
                time.sleep(0.005)
            time.sleep(0.5)
            pub.undeclare()
            print(f"sent {n} {n * size}", flush=True)
            return 0
    finally:
        s.close()
    return 2


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "zenoh":
        sys.exit(_probe_main(sys.argv[2:]))
    print(__doc__)
    sys.exit(2)
