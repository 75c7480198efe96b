"""Helpers for the tests that run docker-compose.yml on a real Docker engine (tests/test_compose_live.py).

Every stack gets its own compose project name (so runs never collide, here or with anyone else's),
publishes its router on a free loopback port only, and is always taken down with ``down -v``.
"""
from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from formation import launch

ROOT = Path(__file__).resolve().parents[1]
COMPOSE_FILE = ROOT / "docker-compose.yml"
LOCAL_BASE = "formation-base:local"
# One image tag per worktree: the layer cache is shared, the tag never races with another checkout's.
IMAGE = "formation:ci-" + hashlib.sha1(str(ROOT).encode()).hexdigest()[:8]


def sh(argv, timeout=120, check=True, **kw):
    p = subprocess.run([str(a) for a in argv], capture_output=True, text=True, timeout=timeout, **kw)
    if check and p.returncode != 0:
        raise AssertionError(f"`{' '.join(map(str, argv))}` exited {p.returncode}:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p


def engine_problem():
    """None when a Docker engine answers, else why not (one line)."""
    if shutil.which("docker") is None:
        return "no docker command"
    try:
        p = subprocess.run(["docker", "info", "--format", "{{.ServerVersion}}"], capture_output=True,
                           text=True, timeout=30)
    except subprocess.TimeoutExpired:
        return "`docker info` timed out"
    if p.returncode != 0 or not p.stdout.strip():
        return "`docker info` failed: " + (p.stderr.strip().splitlines() or ["no engine"])[-1]
    return None


def compose_tool():
    """argv prefix of a Compose implementation that works here: ``docker compose`` (v2) if the
    plugin answers, else the ``docker-compose`` command (v1, Debian's package); None if neither."""
    if shutil.which("docker"):
        r = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True, timeout=30)
        if r.returncode == 0:
            return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    return None


def base_image():
    """The base image to build on: FORMATION_BASE_IMAGE if the caller set one (e.g. python:3.11-slim
    with internet access), else formation-base:local, built (or found up to date) by tools/base_image.py."""
    given = os.environ.get("FORMATION_BASE_IMAGE")
    if given:
        return given
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "base_image.py")], capture_output=True, text=True,
                       timeout=1200)
    if p.returncode != 0:
        raise AssertionError(f"make base-image failed:\n{p.stdout}\n{p.stderr}")
    return LOCAL_BASE


def build_image(base, offline=True):
    """docker build of the repository on ``base``; with ``offline`` the build has no network at all."""
    argv = ["docker", "build", "-q", "--build-arg", f"BASE_IMAGE={base}", "-t", IMAGE]
    if offline:
        argv += ["--network", "none"]
    t = time.monotonic()
    sh([*argv, str(ROOT)], timeout=1200)
    return time.monotonic() - t


def share_dir(prefix):
    """A host directory the containers' non-root user can read (bind-mounted into them)."""
    d = Path(tempfile.mkdtemp(prefix=prefix))
    d.chmod(0o755)
    return d


class Stack:
    """One compose project of docker-compose.yml (plus optional override YAML text)."""

    def __init__(self, tool, base, label, override=None, fleet=None):
        self.tool = tool
        self.project = f"fci{label}{os.getpid()}{secrets.token_hex(3)}".lower()
        self.port = launch.free_port()
        # secure by default: a `keys` service makes the keys into a volume and the roles speak TLS
        self.secure = "\n  keys:" in COMPOSE_FILE.read_text()
        self.endpoint = f"{'tls' if self.secure else 'tcp'}/127.0.0.1:{self.port}"
        self.host_keys = None
        self.files = [COMPOSE_FILE]
        self.tmp = share_dir(f"{self.project}-")
        if override:
            path = self.tmp / "override.yml"
            path.write_text(override)
            self.files.append(path)
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("FORMATION_")}
        self.env.update(FORMATION_BASE_IMAGE=base, FORMATION_IMAGE=IMAGE,
                        FORMATION_ROUTER_PUBLISH=f"127.0.0.1:{self.port}")
        if fleet:
            self.env["FORMATION_FLEET"] = fleet
        self.volume = f"{self.project}_results"
        self.network = f"{self.project}_default"

    def compose(self, *args, timeout=300, check=True):
        argv = [*self.tool, "-p", self.project, "--project-directory", str(ROOT)]
        for f in self.files:
            argv += ["-f", str(f)]
        return sh([*argv, *args], timeout=timeout, check=check, env=self.env, cwd=ROOT)

    def container(self, service):
        p = sh(["docker", "ps", "-aq", "--no-trunc", "--filter", f"label=com.docker.compose.project={self.project}",
                "--filter", f"label=com.docker.compose.service={service}"])
        ids = p.stdout.split()
        assert len(ids) == 1, f"{service}: expected one container, got {ids}"
        return ids[0]

    def containers(self):
        """{service: full container id} of the running containers of this project."""
        p = sh(["docker", "ps", "--no-trunc", "--filter", f"label=com.docker.compose.project={self.project}",
                "--format", '{{.ID}} {{.Label "com.docker.compose.service"}}'])
        return {s: i for i, s in (line.split() for line in p.stdout.splitlines() if line.strip())}

    def health(self, service):
        p = sh(["docker", "inspect", "--format", "{{if .State.Health}}{{.State.Health.Status}}{{end}}",
                self.container(service)], check=False)
        return p.stdout.strip()

    def wait_healthy(self, services, timeout=120):
        t_end = time.monotonic() + timeout
        while True:
            states = {s: self.health(s) for s in services}
            if all(v == "healthy" for v in states.values()):
                return
            if time.monotonic() > t_end:
                raise AssertionError(f"not healthy within {timeout} s: {states}\n{self.logs()}")
            time.sleep(1.0)

    def wait_exit(self, service, timeout):
        p = sh(["docker", "wait", self.container(service)], timeout=timeout)
        return int(p.stdout.strip())

    def read(self, path):
        """A file of the results volume, as bytes (read with the image itself, as the docs say)."""
        p = subprocess.run(["docker", "run", "--rm", "--network", "none", "-v", f"{self.volume}:/results:ro",
                            "--entrypoint", "cat", IMAGE, path], capture_output=True, timeout=60)
        assert p.returncode == 0, f"cannot read {path} from {self.volume}: {p.stderr.decode()[-500:]}"
        return p.stdout

    def keys(self):
        """The stack's keys folder copied out of its volume to the host (for the host-side observer)."""
        if not self.secure:
            return None
        if self.host_keys is None:
            p = subprocess.run(["docker", "run", "--rm", "--network", "none", "-v", f"{self.project}_keys:/keys:ro",
                                "--entrypoint", "tar", IMAGE, "-C", "/keys", "-c", "."], capture_output=True, timeout=60)
            assert p.returncode == 0, f"cannot read the keys volume: {p.stderr.decode()[-500:]}"
            d = self.tmp / "keys"
            d.mkdir(mode=0o700)
            subprocess.run(["tar", "-x", "-C", str(d)], input=p.stdout, check=True, timeout=60)
            self.host_keys = d
        return self.host_keys

    def host_env(self):
        """Environment for a host-side probe of this stack (python -m formation.health ...)."""
        env = {k: v for k, v in os.environ.items() if not k.startswith("FORMATION_")}
        if self.secure:
            env["FORMATION_KEYS"] = str(self.keys())
        return env

    def logs(self, tail=40):
        p = self.compose("logs", "--no-color", "--tail", str(tail), check=False, timeout=60)
        return p.stdout[-8000:]

    def down(self):
        self.compose("down", "-v", "--remove-orphans", "--timeout", "5", check=False, timeout=180)
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.down()


class Observer:
    """tests/compose_observer.py on the host, connected to the stack's published router port."""

    def __init__(self, stack: Stack, fleet):
        self.path = stack.tmp / "observer.jsonl"
        keys = stack.keys()
        self.proc = subprocess.Popen([sys.executable, str(ROOT / "tests" / "compose_observer.py"),
                                      "--connect", stack.endpoint, "--fleet", fleet, "--out", str(self.path),
                                      *(["--keys", str(keys)] if keys else [])],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
        self.wait_for(lambda e: e["ev"] == "ready", 30, "the observer to connect")

    def events(self):
        if not self.path.exists():
            return []
        out = []
        for line in self.path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                pass                           # a line being written
        return out

    def wait_for(self, pred, timeout, what):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            for e in self.events():
                if pred(e):
                    return e
            if self.proc.poll() is not None:
                raise AssertionError(f"observer exited {self.proc.returncode}: {self.proc.stderr.read().decode()}")
            time.sleep(0.1)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.events()


class MemorySampler:
    """Peak memory of each service's container (cgroup v1 or v2 of the engine on this host)."""

    def __init__(self, stack: Stack):
        self.stack = stack
        self.peak_rss = {}
        self.peak_usage = {}

    @staticmethod
    def _read(cid):
        for base in (f"/sys/fs/cgroup/memory/docker/{cid}", f"/sys/fs/cgroup/system.slice/docker-{cid}.scope"):
            stat = Path(base, "memory.stat")
            if stat.exists():
                fields = dict(line.split() for line in stat.read_text().splitlines() if len(line.split()) == 2)
                rss = int(fields.get("total_rss", fields.get("rss", fields.get("anon", 0))))
                for name in ("memory.max_usage_in_bytes", "memory.peak", "memory.usage_in_bytes", "memory.current"):
                    f = Path(base, name)
                    if f.exists():
                        return rss, int(f.read_text().split()[0])
                return rss, rss
        return None

    def sample(self):
        for service, cid in self.stack.containers().items():
            got = self._read(cid)
            if got is None:
                continue
            rss, usage = got
            self.peak_rss[service] = max(self.peak_rss.get(service, 0), rss)
            self.peak_usage[service] = max(self.peak_usage.get(service, 0), usage)
