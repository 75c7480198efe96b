"""``formation run``: the whole system on this machine, each role its own OS process.

Starts a router on a free loopback port, the tracker, one agent per robot and
the supervisor (all through ``subprocess``, never fork after a Zenoh session),
waits for the supervisor, then stops everything it started: also on Ctrl-C,
SIGTERM, or when a child dies. Children get SIGTERM if this process dies
(PR_SET_PDEATHSIG), so nothing is left orphaned. Role logs go to
``OUT/logs/<role>.log``.
"""
from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import sys
import time

from . import config as config_mod
from . import results

STOP_GRACE = 3.0       # s between SIGTERM and SIGKILL
ROUTER_TIMEOUT = 10.0  # s for the router to accept connections

_libc = None


def _die_with_parent():
    global _libc
    try:
        _libc = _libc or ctypes.CDLL("libc.so.6", use_errno=True)
        _libc.prctl(1, signal.SIGTERM)        # PR_SET_PDEATHSIG
    except OSError:
        pass


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port, timeout, proc):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise RuntimeError(f"the router exited with code {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"the router did not listen on port {port} within {timeout:g} s")


def robots_needed(path) -> tuple[int, dict]:
    """Robots to launch and the fleet, from a run or sweep file (validated here, before anything starts)."""
    raw = config_mod.read_raw(path)
    if "sweep" in raw:
        from . import sweep
        base, specs = sweep.load_sweep(path)
        return max(s.cfg["trajectory"]["robots"] for s in specs), base
    cfg = config_mod.resolve(raw)
    return cfg["trajectory"]["robots"], cfg


class System:
    """The child processes of one embedded system."""

    def __init__(self, out_dir):
        self.procs = []
        self.logs = os.path.join(out_dir, "logs")
        os.makedirs(self.logs, exist_ok=True)

    def spawn(self, name, argv, log=True):
        cmd = [sys.executable, "-m", "formation.cli", *argv]
        out = open(os.path.join(self.logs, f"{name}.log"), "wb") if log else None
        p = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT if log else None,
                             stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)
        if out:
            out.close()
        self.procs.append((name, p))
        return p

    def dead(self):
        return [(n, p.returncode) for n, p in self.procs if p.poll() is not None]

    def stop(self):
        for _, p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        t_end = time.monotonic() + STOP_GRACE
        for _, p in self.procs:
            try:
                p.wait(max(0.0, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def run_system(config_path, out_dir, stream=sys.stderr, mcap=False, foxglove=None, secure=False) -> int:
    """Launch everything for a run or sweep file; returns the supervisor's exit code.

    ``secure``: throwaway keys (removed afterwards) and every role over mutual TLS.
    """
    m, cfg = robots_needed(config_path)
    results.prepare_out(out_dir)
    fleet = cfg["experiment"]["fleet"]
    port = free_port()
    endpoint = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    keys = []
    if secure:
        import shutil
        import tempfile

        from . import security
        keys_dir = tempfile.mkdtemp(prefix="formation-keys-")
        cleanup_keys = lambda: shutil.rmtree(keys_dir, ignore_errors=True)  # noqa: E731
        try:
            security.make_keys(keys_dir, m)
        except BaseException:
            cleanup_keys()
            raise
        keys = ["--keys", keys_dir]
    system = System(out_dir)
    interrupted = []

    def on_signal(signum, _frame):
        interrupted.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        router = system.spawn("router", ["router", "--listen", endpoint, *keys])
        wait_port(port, ROUTER_TIMEOUT, router)
        system.spawn("tracker", ["tracker", "--connect", endpoint, "--fleet", fleet, *keys])
        for i in range(1, m + 1):
            system.spawn(f"agent{i}", ["agent", "--id", str(i), "--connect", endpoint, "--fleet", fleet, *keys])
        print(f"formation run: router {endpoint}, tracker, {m} agent(s), supervisor "
              f"(logs in {system.logs}){', mutual TLS with throwaway keys' if secure else ''}",
              file=stream, flush=True)
        sup = system.spawn("supervisor", ["supervisor", "--config", str(config_path), "--out", str(out_dir),
                                          "--connect", endpoint, "--wait", "30", *keys,
                                          *(["--mcap"] if mcap else []),
                                          *(["--foxglove", foxglove] if foxglove else [])], log=False)
        reported = set()
        while sup.poll() is None:
            if interrupted:
                print("formation run: interrupted, stopping everything", file=stream, flush=True)
                sup.send_signal(signal.SIGINT)
                try:
                    sup.wait(10)
                except subprocess.TimeoutExpired:
                    sup.kill()
                return 130
            for name, code in system.dead():
                if name != "supervisor" and name not in reported:
                    reported.add(name)
                    print(f"formation run: {name} exited with code {code} (see {system.logs}/{name}.log)",
                          file=stream, flush=True)
                    if name == "router":
                        sup.send_signal(signal.SIGTERM)
            time.sleep(0.1)
        return sup.returncode
    finally:
        system.stop()
        for s, h in old.items():
            signal.signal(s, h)
        if secure:
            cleanup_keys()


def main(args):
    if args.foxglove:
        from . import live
        live.parse_address(args.foxglove)      # a bad address fails before anything starts
    try:
        return run_system(args.config, args.out, mcap=args.mcap, foxglove=args.foxglove,
                          secure=getattr(args, "secure", False))
    except RuntimeError as exc:
        print(f"formation run: error: {exc}", file=sys.stderr)
        return 1


def run_sweep(config_path, out_dir, mcap=False, secure=False):
    """``formation sweep`` on the distributed system: the supervisor runs every spec."""
    return run_system(config_path, out_dir, mcap=mcap, secure=secure)
