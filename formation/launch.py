"""Starting and stopping OS processes: the one launcher of the project.

:class:`Processes` starts every child of ``formation run``, of the tests' live
systems (:class:`LocalFleet`) and of the network-namespace lab
(``tools/netns_lab.py``, which wraps each command in ``ip netns exec``). Each
child gets its own process group (so a terminal's Ctrl-C reaches only the
launcher, which decides the order of shutdown) and SIGTERM if the launcher
dies (``PR_SET_PDEATHSIG``), so nothing is left orphaned; :meth:`Processes.stop`
sends SIGTERM to every group, waits a bounded grace time, then SIGKILLs what
is left. Children are started with ``subprocess`` (never by forking a process
that has a Zenoh session open).

``formation run`` (:func:`run_system`) starts a router on a free loopback
port, the tracker (the ROS 2 bridge when ``arena.source = "ros2"``), one agent
per robot and the supervisor (with ``--mcap``/``--foxglove`` as given, and
``--keys`` for every role with ``--secure``), waits for the
supervisor, then stops everything. It stops at once when any child dies: the
supervisor is told to stop (it writes what it recorded, within
SUPERVISOR_GRACE), the tracker and agents are stopped at the same time, the
run's summary gets ``error`` naming the child (e.g. ``agent 2 exited with
signal SIGKILL``) and the exit status is 1. Ctrl-C or SIGTERM stop the run the same way (exit
status 130). Role logs go to ``OUT/logs/<role>.log``.
"""
from __future__ import annotations

import ctypes
import glob
import json
import os
import signal
import socket
import subprocess
import sys
import time

from . import config as config_mod
from . import results, sweep

STOP_GRACE = 3.0            # s between SIGTERM and SIGKILL (formation run)
SUPERVISOR_GRACE = 60.0     # s for a stopped supervisor to write what it recorded (record, figures, summary)
ROUTER_TIMEOUT = 10.0       # s for the router to accept connections
POLL = 0.1                  # s between looks at the children

_libc = None


def _die_with_parent():
    global _libc
    try:
        _libc = _libc or ctypes.CDLL("libc.so.6", use_errno=True)
        _libc.prctl(1, signal.SIGTERM)        # PR_SET_PDEATHSIG
    except OSError:
        pass


def formation_argv(*args) -> list[str]:
    """The command line of ``formation ARGS`` with this interpreter."""
    return [sys.executable, "-m", "formation.cli", *map(str, args)]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port, timeout, proc, host="127.0.0.1"):
    """Wait until ``host:port`` accepts TCP connections (RuntimeError if ``proc`` exits or time runs out)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise RuntimeError(f"the router {exit_text(proc.returncode)}")
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"the router did not listen on port {port} within {timeout:g} s")


def exit_text(code) -> str:
    """``exited with code 1`` / ``exited with signal SIGKILL`` for a Popen return code."""
    if code is not None and code < 0:
        try:
            return f"exited with signal {signal.Signals(-code).name}"
        except ValueError:
            return f"exited with signal {-code}"
    return f"exited with code {code}"


def role_label(name) -> str:
    """``agent3`` -> ``agent 3`` (the way summaries name participants)."""
    stem = name.rstrip("0123456789")
    return f"{stem} {name[len(stem):]}" if stem != name else name


class Processes:
    """Named child processes, each in its own process group, stopped together."""

    def __init__(self, log_dir=None, cwd=None):
        self.log_dir = None if log_dir is None else str(log_dir)
        if self.log_dir:
            os.makedirs(self.log_dir, exist_ok=True)
        self.cwd = None if cwd is None else str(cwd)
        self.procs: dict[str, subprocess.Popen] = {}

    def log_path(self, name):
        return os.path.join(self.log_dir, f"{name}.log")

    def spawn(self, name, argv, log=True, env=None, stdout=None, stderr=None, text=None):
        """Start ``argv`` as child ``name``.

        ``log``: True writes stdout+stderr to ``<log_dir>/<name>.log``, a path writes them there,
        False leaves ``stdout``/``stderr`` as given (inherited by default).
        """
        out = None
        if log:
            out = open(self.log_path(name) if log is True else log, "wb")
            stdout, stderr = out, subprocess.STDOUT
        try:
            p = subprocess.Popen([str(a) for a in argv], stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL,
                                 cwd=self.cwd, env=env, start_new_session=True, preexec_fn=_die_with_parent,
                                 text=text)
        finally:
            if out:
                out.close()
        self.procs[name] = p
        return p

    def __getitem__(self, name):
        return self.procs[name]

    def dead(self, exclude=()):
        """``[(name, returncode)]`` of the children that have exited."""
        return [(n, p.returncode) for n, p in self.procs.items() if n not in exclude and p.poll() is not None]

    def send(self, name, sig):
        """Send ``sig`` to child ``name``'s process group."""
        p = self.procs[name]
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass

    def kill(self, name, sig=signal.SIGKILL, timeout=10.0):
        """Signal child ``name`` (its process only) and wait for it."""
        p = self.procs[name]
        p.send_signal(sig)
        return p.wait(timeout)

    def stop(self, grace=STOP_GRACE, only=None) -> dict:
        """Stop every child (or those named in ``only``): SIGTERM to each group, SIGKILL to what is
        left after ``grace`` s.

        The first child started (the router, which the others connect to) is stopped last, once the
        others have gone (each stage within ``grace`` s), so the clients close their sessions while
        it is still up. Returns ``{name: returncode}``.
        """
        names = [n for n in self.procs if only is None or n in only]
        first = next(iter(self.procs), None)
        codes = {}
        for stage in ([n for n in names if n != first], [n for n in names if n == first]):
            codes.update(self._stop_group(stage, grace))
        return {n: codes[n] for n in names}

    def _stop_group(self, names, grace):
        for name in names:
            self.send(name, signal.SIGTERM)
        t_end = time.monotonic() + grace
        codes = {}
        for name in names:
            try:
                codes[name] = self.procs[name].wait(max(0.01, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                codes[name] = None
        for name in names:
            p = self.procs[name]
            try:
                os.killpg(p.pid, signal.SIGKILL)     # what is left of the group, leader or not
            except (ProcessLookupError, PermissionError):
                pass
            try:
                got = p.wait(3.0)
            except subprocess.TimeoutExpired:
                got = None
            if codes[name] is None:
                codes[name] = got
        return codes


class LocalFleet(Processes):
    """A router on a free loopback port, the tracker (or the ROS 2 bridge) and agents 1..m, started
    with the role commands."""

    def __init__(self, log_dir, agents, fleet, cwd=None, keys=None, lab="tracker"):
        """``keys``: a folder made by ``formation keys``; every role then speaks mutual TLS.
        ``lab``: ``"tracker"``, or ``"bridge"`` for ``arena.source = "ros2"`` (its ROS 2 domain from
        FORMATION_ROS_DOMAIN in the environment)."""
        super().__init__(log_dir, cwd)
        if lab not in ("tracker", "bridge"):
            raise ValueError(f"lab: tracker or bridge, not {lab!r}")
        self.lab = lab
        self.port = free_port()
        self.endpoint = f"{'tls' if keys else 'tcp'}/127.0.0.1:{self.port}"
        self.fleet = fleet
        self.keys = ["--keys", str(keys)] if keys else []
        try:
            router = self.spawn("router", formation_argv("router", "--listen", self.endpoint, *self.keys))
            wait_port(self.port, ROUTER_TIMEOUT, router)
            self.spawn(lab, formation_argv(lab, "--connect", self.endpoint, "--fleet", fleet, *self.keys))
            for i in range(1, agents + 1):
                self.add_agent(i)
        except BaseException:
            self.stop()
            raise

    def add_agent(self, i):
        return self.spawn(f"agent{i}", formation_argv("agent", "--id", i, "--connect", self.endpoint,
                                                      "--fleet", self.fleet, *self.keys))

    def supervisor_argv(self, config, out, wait=30, mcap=False, foxglove=None):
        return formation_argv("supervisor", "--config", config, "--out", out, "--connect", self.endpoint,
                              "--fleet", self.fleet, "--wait", wait, *self.keys, *(["--mcap"] if mcap else []),
                              *(["--foxglove", foxglove] if foxglove else []))


def robots_needed(path) -> tuple[int, dict]:
    """Robots to launch and the fleet, from a run or sweep file (validated here, before anything starts)."""
    raw = config_mod.read_raw(path)
    if "sweep" in raw:
        base, specs = sweep.load_sweep(path)
        return max(s.cfg["trajectory"]["robots"] for s in specs), base
    cfg = config_mod.resolve(raw)
    return cfg["trajectory"]["robots"], cfg


def _summaries(out_dir):
    return [os.path.join(out_dir, "summary.json")] + sorted(glob.glob(os.path.join(out_dir, "runs", "*",
                                                                                  "summary.json")))


def mark_stopped(out_dir, why, since):
    """Put ``why`` as the ``error`` of every failed summary under ``out_dir`` written after ``since``.

    The supervisor was stopped because a child died; it wrote what it recorded with its own
    view of the end ("interrupted" or "agent 3 lost"), which stays in ``events``.
    """
    for path in _summaries(out_dir):
        try:
            if os.path.getmtime(path) < since:
                continue
            with open(path) as f:
                s = json.load(f)
        except (OSError, ValueError):
            continue
        if s.get("error") is None:
            continue
        s.setdefault("events", []).append({"wall_s": None, "event": f"supervisor: {s['error']}"})
        s["error"] = why
        s["complete"] = False
        results.write_summary(os.path.dirname(path), s)


def run_system(config_path, out_dir, stream=sys.stderr, mcap=False, foxglove=None, secure=False) -> int:
    """Launch everything for a run or sweep file; returns the exit status.

    ``secure``: throwaway keys (removed afterwards) and every role over mutual TLS.
    """
    m, cfg = robots_needed(config_path)
    if secure and cfg["arena"]["source"] == "ros2":
        raise config_mod.ConfigError("--secure: throwaway keys would leave the ROS 2 robots (arena.source = \"ros2\") "
                                     "without identities; make a keys folder with `formation keys` and start the "
                                     "roles with --keys, the robots with `formation ros2-session` configs")
    results.prepare_out(out_dir)
    fleet = cfg["experiment"]["fleet"]
    keys_dir = None
    if secure:
        import shutil
        import tempfile

        from . import security
        keys_dir = tempfile.mkdtemp(prefix="formation-keys-")
        try:
            security.make_keys(keys_dir, m)
        except BaseException:
            shutil.rmtree(keys_dir, ignore_errors=True)
            raise
    interrupted = []

    def on_signal(signum, _frame):
        interrupted.append(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    system = None
    try:
        # ros2: the bridge drives the robots in place of the tracker (domain from FORMATION_ROS_DOMAIN)
        lab = "bridge" if cfg["arena"]["source"] == "ros2" else "tracker"
        system = LocalFleet(os.path.join(out_dir, "logs"), m, fleet, keys=keys_dir, lab=lab)
        print(f"formation run: router {system.endpoint}, {lab}, {m} agent(s), supervisor "
              f"(logs in {system.log_dir}){', mutual TLS with throwaway keys' if secure else ''}",
              file=stream, flush=True)
        sup = system.spawn("supervisor", system.supervisor_argv(config_path, out_dir, mcap=mcap, foxglove=foxglove),
                           log=False)
        t_all_alive = time.time()
        while sup.poll() is None:
            if interrupted:
                print("formation run: interrupted, stopping everything", file=stream, flush=True)
                _stop_supervisor(sup, signal.SIGINT)
                return 130
            dead = system.dead(exclude=("supervisor",))
            if dead:
                break
            t_all_alive = time.time()
            time.sleep(POLL)
        dead = system.dead(exclude=("supervisor",))
        if not dead:
            return sup.returncode
        name, code = dead[0]
        why = f"{role_label(name)} {exit_text(code)}"
        print(f"formation run: error: {why} (see {system.log_path(name)}); stopping everything",
              file=stream, flush=True)
        sup.send_signal(signal.SIGTERM)             # it stops recording and writes what it has
        system.stop(only=[n for n in system.procs if n not in ("router", "supervisor")])
        _stop_supervisor(sup, signal.SIGTERM)
        mark_stopped(out_dir, why, t_all_alive - 1.0)
        return 1
    finally:
        if system is not None:
            system.stop()
        for s, h in old.items():
            signal.signal(s, h)
        if keys_dir:
            import shutil
            shutil.rmtree(keys_dir, ignore_errors=True)


def _stop_supervisor(sup, sig):
    """Ask the supervisor to stop (it writes what it recorded), SIGKILL it after SUPERVISOR_GRACE s."""
    if sup.poll() is None:
        sup.send_signal(sig)
    try:
        sup.wait(SUPERVISOR_GRACE)
    except subprocess.TimeoutExpired:
        sup.kill()
        sup.wait()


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
