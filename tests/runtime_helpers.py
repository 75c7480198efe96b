"""Helpers for tests that start real processes on loopback (bounded in time, always cleaned up)."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from formation import launch

ROOT = Path(__file__).resolve().parent.parent


def formation_cmd(*argv):
    return [sys.executable, "-m", "formation.cli", *map(str, argv)]


def write_config(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def run_cli(*argv, timeout=120, check=True):
    p = subprocess.run(formation_cmd(*argv), capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    if check and p.returncode != 0:
        raise AssertionError(f"formation {' '.join(map(str, argv))} exited {p.returncode}\n{p.stdout}\n{p.stderr}")
    return p


def summary(out_dir) -> dict:
    with open(Path(out_dir) / "summary.json") as f:
        return json.load(f)


class LiveSystem:
    """Router, tracker and n agents as separate processes, started with the per-role commands."""

    def __init__(self, tmp: Path, agents: int, fleet: str):
        self.port = launch.free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.fleet = fleet
        self.logs = tmp / f"logs-{fleet}"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs = {}
        self._spawn("router", "router", "--listen", self.endpoint)
        launch.wait_port(self.port, 10, self.procs["router"])
        self._spawn("tracker", "tracker", "--connect", self.endpoint, "--fleet", fleet)
        for i in range(1, agents + 1):
            self._spawn(f"agent{i}", "agent", "--id", i, "--connect", self.endpoint, "--fleet", fleet)

    def _spawn(self, name, *argv):
        log = open(self.logs / f"{name}.log", "wb")
        self.procs[name] = subprocess.Popen(formation_cmd(*argv), stdout=log, stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL, cwd=ROOT)
        log.close()

    def supervisor(self, config, out, timeout=120, wait=30):
        p = subprocess.run(formation_cmd("supervisor", "--config", config, "--out", out,
                                         "--connect", self.endpoint, "--wait", wait),
                           capture_output=True, text=True, timeout=timeout, cwd=ROOT)
        return p

    def supervisor_async(self, config, out, wait=30):
        return subprocess.Popen(formation_cmd("supervisor", "--config", config, "--out", out,
                                              "--connect", self.endpoint, "--wait", wait),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)

    def kill(self, name, sig=signal.SIGKILL):
        self.procs[name].send_signal(sig)
        self.procs[name].wait(10)

    def stop(self):
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        t_end = time.monotonic() + 15      # closing sessions can be slow on a loaded 2-core machine
        codes = {}
        for name, p in self.procs.items():
            try:
                codes[name] = p.wait(max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = p.wait()
        return codes
