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
    cpu = res["cpu_ms_per_frame"]                 # every role's CPU over the frames, agents as mean and max
    assert {"router", "tracker", "supervisor", "agent_mean", "agent_max", "total"} <= set(cpu)
    assert 0 < cpu["agent_mean"] <= cpu["agent_max"] and cpu["total"] > cpu["router"] > 0


def test_floor_realtime_counts_every_command_of_every_frame():
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "floor.py"), "--robots", "3", "--frames", "60",
                        "--realtime", "--rate", "30", "--json"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["error"] is None and res["realtime"] and res["frames"] == 60
    assert 0 <= res["missing_cmds"] <= 3 * 60 and res["late_frames"] >= 0
    assert 0 < res["p50_ms"] <= res["p99_ms"] < 1000.0 / 30 * 60    # a command answers its own frame's pose
    assert res["wall_s"] >= 59 / 30                                  # frames on the wall clock, not as fast as possible


def test_cpu_split_reads_every_role_over_the_frames_only():
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "cpu_split.py"), "--robots", "3", "--duration", "60",
                        "--floor-frames", "120", "--json"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    project, bare = json.loads(p.stdout.strip().splitlines()[-1])
    assert (project["program"], bare["program"]) == ("formation", "floor")
    for res in (project, bare):
        cpu = res["cpu_ms_per_frame"]
        assert res["error"] is None and res["frames"] > 0
        assert all(cpu[r] > 0 for r in ("router", "tracker", "supervisor", "agent_mean"))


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
    frt = row["floor_realtime"]                   # the bare pattern in realtime, beside the project's
    assert frt["error"] is None and frt["missing_cmds"] >= 0 and frt["p99_ms"] > 0
    assert "| 4 |" in p.stdout
