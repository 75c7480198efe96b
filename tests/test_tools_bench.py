"""The floor and the benchmark run end to end on a small case (no timing assertions)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_floor_runs_the_message_pattern_to_the_end():
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "floor.py"), "--robots", "3", "--frames", "90",
                        "--generator", "complete", "--json"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["error"] is None and res["frames"] == 90 and res["frames_per_s"] > 0


def test_bench_reports_lockstep_against_the_floor_and_realtime(tmp_path):
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "bench.py"), "--robots", "4", "--duration", "2",
                        "--floor-frames", "60", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    (row,) = json.loads((tmp_path / "bench.json").read_text())
    assert row["robots"] == 4 and row["floor_frames_per_s"] > 0
    assert row["lockstep"]["frames"] == 60 and row["lockstep"]["complete"] is True
    assert row["ratio"] == row["lockstep"]["frames_per_s"] / row["floor_frames_per_s"]
    rt = row["realtime"]
    assert rt["frames"] == 60 and rt["late_frames"] is not None and rt["p99_ms"] > 0
    assert {"tracker", "router", "supervisor"} <= set(rt["rss_mb"]) and rt["rss_mb"]["agent_max"] > 10
    assert "| 4 |" in p.stdout
