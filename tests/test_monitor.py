"""formation monitor: a passive subscriber's rates, bytes, latencies and liveness.

During a realtime run `formation monitor --once --json` reports rates within 10% of what the
summary reports afterwards; a lockstep run watched by a monitor all along is bit-identical to
`formation reference`.
"""
from __future__ import annotations

import json
import select
import signal
import subprocess
import time

import numpy as np
import pytest

from formation import monitor, wire
from runtime_helpers import ROOT, LiveSystem, formation_cmd, run_cli, summary, write_config

REALTIME = """
[experiment]
name = "monitor-rt"
duration = 8.0
mode = "realtime"
fleet = "{fleet}"
[topology]
preset = "D"
[[initial]]
robot = 3
offset = [-0.1, 0.05, 0.0]
"""

LOCKSTEP = """
[experiment]
name = "monitor-lock"
duration = 30.0
fleet = "{fleet}"
[topology]
preset = "B"
[[initial]]
robot = 1
offset = [-0.12, 0.04, 0.1]
[[perturbation]]
t = 5.0
robot = 4
offset = [0.0, 0.1, 0.0]
"""


# ---------------------------------------------------------------- the pure meter
def _payload(k, i, ts):
    return wire.encode_error("run1", k, i, (0.0, 0.0, 0.0, 0.0), ts)


def test_meter_rates_latency_robots_links():
    m = monitor.Meter("f", window=2.0)
    m.edges = [(1, 2)]
    t0 = 1000.0
    m.add("formation/f/robot/1/error", t0 - 5.0, _payload(0, 1, t0 - 5.0))        # older than the window
    for n in range(40):                            # 20 Hz over the 2 s window, 3 ms and 5 ms late
        t = t0 + 0.05 * n
        m.add("formation/f/robot/1/error", t + (0.003 if n % 2 else 0.005), _payload(n, 1, t))
    m.liveliness("formation/f/alive/agent/1", True)
    m.liveliness("formation/f/alive/agent/2", True)
    m.liveliness("formation/f/alive/agent/2", False)
    snap = m.snapshot(now=t0 + 1.99)
    key = {k["key"]: k for k in snap["keys"]}["robot/1/error"]
    size = len(_payload(10, 1, t0))
    assert key["msgs_per_s"] == pytest.approx(20.0)
    assert key["bytes_per_s"] == pytest.approx(20.0 * size, rel=0.02)      # frame numbers change the size a little
    assert key["latency_ms"]["p50"] == pytest.approx(4.0, abs=1.01)
    assert key["latency_ms"]["p99"] == pytest.approx(5.0, abs=1e-6)
    assert snap["links"] == [{"link": "1->2", **{k: key[k] for k in ("msgs_per_s", "bytes_per_s", "latency_ms")}}]
    assert [(r["robot"], r["alive"]) for r in snap["robots"]] == [(1, True)]
    assert snap["alive"] == ["agent 1"]
    # a key heard for the first time half a second ago is measured over its own samples
    for n in range(11):
        m.add("formation/f/robot/2/cmd", t0 + 1.5 + 0.05 * n, b"\x80")
    row = {k["key"]: k for k in m.snapshot(now=t0 + 2.0)["keys"]}["robot/2/cmd"]
    assert row["msgs_per_s"] == pytest.approx(20.0)
    assert row["latency_ms"] is None                          # no ts in a garbage payload: no latency


def test_sender_ts_fast_path_equals_full_decode():
    for payload, key in ((wire.encode_pose("r", 3, 1, (0.1, 0.2, 0.3), True, 1234.5), "robot/1/pose"),
                         (wire.encode_error("r", 300, 2, (1.0, 2.0, 3.0, 4.0), 99.25), "robot/2/error"),
                         (wire.encode_cmd("r", 70000, 3, 0.1, 0.2, (0, 0, 0), (0, 0, 0, 0), 5.5), "robot/3/cmd")):
        assert monitor.sender_ts(key, payload) == wire.unpack(payload)["ts"]
    assert monitor.sender_ts("robot/1/pose", wire.pack({"ts": 7.0, "k": 1})) == 7.0      # ts not last: full decode
    assert monitor.sender_ts("robot/1/pose", b"garbage") is None
    assert monitor.sender_ts("run", wire.pack({"ts": 1.0})) is None                      # control plane: no latency


def test_format_table_lists_keys_robots_and_links():
    m = monitor.Meter("f", window=1.0)
    m.edges = [(2, 1)]
    m.add("formation/f/robot/2/error", 10.0, _payload(0, 2, 9.999))
    m.liveliness("formation/f/alive/tracker/0", True)
    text = monitor.format_table(m.snapshot(now=10.5))
    assert "alive: tracker 0" in text and "robot/2/error" in text and "2->1" in text


def test_once_without_a_router_is_one_line():
    p = subprocess.run(formation_cmd("monitor", "--connect", "tcp/127.0.0.1:1", "--once"),
                       capture_output=True, text=True, timeout=40, cwd=ROOT)
    assert p.returncode == 1
    assert p.stderr.strip().splitlines() == ["formation monitor: error: no router at tcp/127.0.0.1:1 within 10 s"]


# ---------------------------------------------------------------- during real runs
def _wait_for_line(proc, needle, timeout):
    """Read the supervisor's stderr until a line holds ``needle`` (bounded)."""
    t_end = time.monotonic() + timeout
    seen = []
    while time.monotonic() < t_end:
        ready, _, _ = select.select([proc.stderr], [], [], 0.2)
        if ready:
            line = proc.stderr.readline()
            if not line:
                break
            seen.append(line)
            if needle in line:
                return seen
    raise AssertionError(f"no {needle!r} from the supervisor within {timeout} s: {''.join(seen)}")


def test_monitor_once_json_matches_the_summary(tmp_path):
    fleet = "mon-rt"
    cfg = write_config(tmp_path / "rt.toml", REALTIME.format(fleet=fleet))
    system = LiveSystem(tmp_path, agents=4, fleet=fleet)
    try:
        sup = system.supervisor_async(cfg, tmp_path / "out")
        try:
            _wait_for_line(sup, "frame ", 60)        # the run is under way
            p = subprocess.run(formation_cmd("monitor", "--connect", system.endpoint, "--fleet", fleet,
                                             "--once", "--json", "--window", "2"),
                               capture_output=True, text=True, timeout=30, cwd=ROOT)
            sup.communicate(timeout=60)
        finally:
            if sup.poll() is None:
                sup.kill()
                sup.wait()
    finally:
        system.stop()
    assert p.returncode == 0, p.stderr
    snap = json.loads(p.stdout)
    s = summary(tmp_path / "out")
    assert s["complete"] and s["error"] is None
    assert snap["run"] == s["run_id"]
    assert {"tracker 0", "agent 1", "agent 2", "agent 3", "agent 4"} <= set(snap["alive"])
    keys = {k["key"]: k for k in snap["keys"]}
    bw = s["bandwidth"]
    for i in range(1, 5):
        err = keys[f"robot/{i}/error"]
        assert err["msgs_per_s"] == pytest.approx(bw["error_msgs_per_s"] / 4, rel=0.10)
        assert err["bytes_per_s"] == pytest.approx(bw["error_payload_bytes_per_s"] / 4, rel=0.10)
        assert keys[f"robot/{i}/pose"]["msgs_per_s"] == pytest.approx(1.0 / s["frame_period"], rel=0.10)
        assert err["latency_ms"]["n"] > 30 and 0 < err["latency_ms"]["p50"] <= err["latency_ms"]["p99"]
    links = {e["link"]: e for e in snap["links"]}
    assert set(links) == {e["link"] for e in bw["per_link"]}
    for e in bw["per_link"]:
        assert links[e["link"]]["msgs_per_s"] == pytest.approx(e["msgs"] / bw["experiment_time_s"], rel=0.10)
        assert links[e["link"]]["bytes_per_s"] == pytest.approx(e["bytes_per_s"], rel=0.10)
    assert [r["robot"] for r in snap["robots"]] == [1, 2, 3, 4] and all(r["alive"] for r in snap["robots"])


def test_lockstep_watched_by_a_monitor_is_bit_identical(tmp_path):
    fleet = "mon-lock"
    cfg = write_config(tmp_path / "lock.toml", LOCKSTEP.format(fleet=fleet))
    run_cli("reference", "--config", cfg, "--out", tmp_path / "ref", "--no-figures")
    system = LiveSystem(tmp_path, agents=4, fleet=fleet)
    log = open(tmp_path / "monitor.jsonl", "w")         # a file, not a pipe that could fill up
    mon = subprocess.Popen(formation_cmd("monitor", "--connect", system.endpoint, "--fleet", fleet, "--json",
                                         "--interval", "0.5"),
                           stdout=log, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        p = system.supervisor(cfg, tmp_path / "dist", timeout=180)
        assert p.returncode == 0, p.stderr
        time.sleep(0.6)
    finally:
        mon.send_signal(signal.SIGINT)
        _, err = mon.communicate(timeout=20)
        log.close()
        system.stop()
    out = (tmp_path / "monitor.jsonl").read_text()
    assert mon.returncode == 0, err
    snaps = [json.loads(line) for line in out.splitlines() if line.strip()]
    seen = max(s["messages_seen"] for s in snaps)
    frames = summary(tmp_path / "dist")["frames"]
    assert seen >= frames * (4 * 3 + 1)            # pose, error and cmd per robot and truth, every frame
    ref, dist = summary(tmp_path / "ref"), summary(tmp_path / "dist")
    for k in ("P_ind", "P_form", "P_total"):
        assert dist[k] == ref[k], k                 # bit-identical
    a, b = np.load(tmp_path / "ref" / "record.npz"), np.load(tmp_path / "dist" / "record.npz")
    for name in ("pose_true", "pose_meas", "xi", "cmd"):
        assert np.array_equal(a[name], b[name]), name
