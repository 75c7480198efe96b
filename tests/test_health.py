"""`python -m formation.health ROLE`: the container healthcheck answers "alive on Zenoh", not "port open".

On loopback with real processes: each probe is unhealthy before its role is up (and for a role that is
not there, e.g. another robot id or a plain TCP listener instead of a router), healthy once it is.
"""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time


from formation import launch
from runtime_helpers import ROOT, LiveSystem


def probe(role, **env):
    e = {k: v for k, v in os.environ.items() if not k.startswith("FORMATION_")}
    e.update(env)
    return subprocess.run([sys.executable, "-m", "formation.health", role, "--timeout", "2"],
                          capture_output=True, text=True, timeout=30, env=e, cwd=ROOT)


def wait_healthy(role, timeout=20, **env):
    t_end = time.monotonic() + timeout
    while True:
        p = probe(role, **env)
        if p.returncode == 0 or time.monotonic() > t_end:
            return p
        time.sleep(0.3)


def test_router_probe_needs_a_zenoh_router_not_an_open_port():
    with socket.socket() as srv:                    # a TCP port that accepts, but is no Zenoh router
        srv.bind(("127.0.0.1", 0))
        srv.listen(8)
        p = probe("router", FORMATION_LISTEN=f"tcp/0.0.0.0:{srv.getsockname()[1]}")
    assert p.returncode == 1 and "unhealthy" in p.stderr, p.stderr


def test_role_probes_follow_the_roles(tmp_path):
    fleet = f"health{os.getpid()}"
    sys_ = LiveSystem(tmp_path, agents=1, fleet=fleet)
    try:
        env = {"FORMATION_CONNECT": sys_.endpoint, "FORMATION_FLEET": fleet}
        assert wait_healthy("router", FORMATION_LISTEN=f"tcp/0.0.0.0:{sys_.port}").returncode == 0
        p = wait_healthy("agent", FORMATION_ID="1", **env)
        assert p.returncode == 0, p.stderr
        assert wait_healthy("tracker", **env).returncode == 0
        p = probe("agent", FORMATION_ID="2", **env)                 # no agent 2 in this fleet
        assert p.returncode == 1 and "alive/agent/2" in p.stderr, p.stderr
        p = probe("agent", FORMATION_ID="1", FORMATION_CONNECT=sys_.endpoint, FORMATION_FLEET="other")
        assert p.returncode == 1, "an agent of another fleet must not count"
        sys_.kill("agent1")                                          # the process dies: unhealthy
        t_end = time.monotonic() + 15
        while (p := probe("agent", FORMATION_ID="1", **env)).returncode == 0 and time.monotonic() < t_end:
            time.sleep(0.3)
        assert p.returncode == 1, "agent 1 still healthy after its process was killed"
    finally:
        sys_.stop()
    p = probe("router", FORMATION_LISTEN=f"tcp/0.0.0.0:{sys_.port}")
    assert p.returncode == 1 and "unhealthy" in p.stderr


def test_supervisor_probe_asks_its_config_queryable(tmp_path):
    port = launch.free_port()
    cfg = tmp_path / "run.toml"
    fleet = f"hsup{os.getpid()}"
    cfg.write_text(f'[experiment]\nname = "h"\nduration = 1.0\nfleet = "{fleet}"\n')
    env = {"FORMATION_CONNECT": f"tcp/127.0.0.1:{port}", "FORMATION_CONFIG": str(cfg)}
    router = subprocess.Popen([sys.executable, "-m", "formation.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    sup = None
    try:
        launch.wait_port(port, 10, router)
        assert probe("supervisor", **env).returncode == 1           # no supervisor yet
        sup = subprocess.Popen([sys.executable, "-m", "formation.cli", "supervisor", "--config", str(cfg),
                                "--out", str(tmp_path / "out"), "--connect", f"tcp/127.0.0.1:{port}", "--wait", "60"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
        p = wait_healthy("supervisor", **env)
        assert p.returncode == 0, p.stderr
    finally:
        for proc in (sup, router):
            if proc is not None:
                proc.terminate()
                try:
                    proc.wait(15)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
