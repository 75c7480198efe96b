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


def _floor(*args):
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "floor.py"), *args, "--json"], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_floor_wire_and_work_rungs_carry_real_messages_and_do_the_projects_work(tmp_path):
    """--wire: every role decodes (checks) real wire messages, or the run stalls; --work: the bodies end
    where `formation reference` puts them, bit for bit, so the rung does the project's whole pure work."""
    import types

    import numpy as np

    sys.path.insert(0, str(ROOT / "tools"))
    import floor

    from formation import reference
    wired = _floor("--robots", "3", "--frames", "90", "--generator", "complete", "--wire")
    assert wired["error"] is None and wired["frames"] == 90 and "q_last" not in wired
    worked = _floor("--robots", "3", "--frames", "90", "--generator", "complete", "--work")
    assert worked["error"] is None and worked["frames"] == 90
    sc = floor._scenario(types.SimpleNamespace(preset=None, generator="complete", frames=90, robots=3,
                                               realtime=False))
    _summary, rec = reference.run(sc.cfg, out_dir=str(tmp_path / "ref"))
    q = np.array(worked["q_last"])
    assert np.array_equal(q, rec.pose_true[90]) and not np.array_equal(q, rec.pose_true[89])


def test_floor_work_is_lockstep_only():
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "floor.py"), "--work", "--realtime"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "lockstep only" in p.stderr


def test_agent_loop_runs_every_brain_through_lockstep_frames():
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "agent_loop.py"), "--robots", "5", "--frames", "40",
                        "--json"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["commands"] == 5 * 40                 # every robot's command of every frame, exactly once
    per = res["us_per_agent_frame"]
    assert all(per[s] > 0 for s in ("decode_pose", "on_pose", "decode_error", "on_error", "encode_cmd"))
    assert abs(sum(per.values()) - res["total_us"]) < 1e-9


def test_cpu_split_medians_of_repeated_runs():
    sys.path.insert(0, str(ROOT / "tools"))
    import cpu_split
    runs = [{"frames_per_s": f, "cpu_ms_per_frame": {"router": c, "total": 3 * c}, "error": None}
            for f, c in ((300.0, 1.0), (100.0, 3.0), (200.0, 2.0))] + [{"error": "stalled"}]
    med = cpu_split.median_row(runs)
    assert med["frames_per_s"] == 200.0 and med["cpu_ms_per_frame"] == {"router": 2.0, "total": 6.0}
    assert med["runs"] == 3 and sorted(med["frames_per_s_all"]) == [100.0, 200.0, 300.0]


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
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "cpu_split.py"), "--robots", "3", "--duration", "150",
                        "--floor-frames", "120", "--json"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stdout + p.stderr
    project, bare = json.loads(p.stdout.strip().splitlines()[-1])
    assert (project["program"], bare["program"]) == ("formation", "floor")
    # 4500 frames: at least two progress lines (every 2 s) unless the run beats 1000 frames/s
    assert project["window"] == "frames" and 0 < project["frames"] < 4500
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


def test_reference_split_runs_both_ways_to_the_same_record(tmp_path):
    """tools/reference_split.py on a small case, with the record written during the loop and at the
    end: the same P_form and the same record.npz bytes, as `formation reference` writes them."""
    outs = {}
    for mode in ("during", "at-end"):
        out = tmp_path / mode
        p = subprocess.run([sys.executable, str(ROOT / "tools" / "reference_split.py"), "--config",
                            str(ROOT / "experiments" / "bench" / "reference-4.toml"), "--out", str(out)]
                           + (["--at-end"] if mode == "at-end" else []),
                           capture_output=True, text=True, timeout=300, cwd=ROOT)
        assert p.returncode == 0, p.stderr
        assert "  loop " in p.stdout and "peak RSS" in p.stdout
        outs[mode] = (out, [ln for ln in p.stdout.splitlines() if ln.startswith("P_form")][0].split(";")[0])
    assert outs["during"][1] == outs["at-end"][1]
    ref = tmp_path / "cli"
    p = subprocess.run([str(Path(sys.executable).parent / "formation"), "reference", "--config",
                        str(ROOT / "experiments" / "bench" / "reference-4.toml"), "--out", str(ref), "--no-figures"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    for out, _ in outs.values():
        assert (out / "record.npz").read_bytes() == (ref / "record.npz").read_bytes()
    assert json.loads((ref / "summary.json").read_text())["P_form"] == float(outs["during"][1].split()[1])


def test_reference_split_times_every_step_of_the_loop():
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "reference_split.py"), "--config",
                        str(ROOT / "experiments" / "bench" / "reference-4.toml"), "--steps", "150"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    for step in ("lab.frame", "recorder.on_truth", "brain.sense", "brain.sharing.decide", "delivery.deliver",
                 "brain.act", "recorder.on_cmd", "lab.step"):
        assert f"  {step} " in p.stdout
