"""Helpers for tests that start real processes on loopback (bounded in time, always cleaned up)."""
from __future__ import annotations

import json
import subprocess
import sys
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


class LiveSystem(launch.LocalFleet):
    """Router, tracker and n agents as separate processes (formation.launch), plus supervisors on demand."""

    def __init__(self, tmp: Path, agents: int, fleet: str):
        super().__init__(tmp / f"logs-{fleet}", agents, fleet, cwd=ROOT)

    def supervisor(self, config, out, timeout=120, wait=30):
        return subprocess.run(self.supervisor_argv(config, out, wait), capture_output=True, text=True,
                              timeout=timeout, cwd=ROOT)

    def supervisor_async(self, config, out, wait=30):
        return subprocess.Popen(self.supervisor_argv(config, out, wait), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, cwd=ROOT)

    def stop(self, grace=15.0):      # closing sessions can be slow on a loaded 2-core machine
        return super().stop(grace)
