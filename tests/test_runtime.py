"""The distributed runtime, with real processes on loopback (every wait bounded)."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

from runtime_helpers import ROOT, LiveSystem, run_cli, summary, write_config

SMOKE = """
[experiment]
name = "smoke"
duration = 4.0
fleet = "{fleet}"
[topology]
preset = "F"
[[initial]]
robot = 2
offset = [-0.1, 0.05, 0.0]
"""

# five robots, a directed cycle plus a chord, and every effect the loop has: noise, dropouts,
# camera latency, wheel limits, perturbations (offset and absolute), sharing, delay and loss.
FIVE = """
[experiment]
name = "five"
duration = 5.0
seed = 7
fleet = "{fleet}"
[arena]
noise_position = 0.002
noise_heading = 0.01
dropout = 0.05
latency = 0.034
[topology]
edges = ["1->2", "2->3", "3->4", "4->5", "5->1", "1->3"]
[trajectory]
robots = 5
[communication]
share_every = 2
delay_frames = 1
loss = 0.1
[[initial]]
robot = 1
offset = [-0.12, 0.03, 0.2]
[[initial]]
robot = 4
offset = [0.05, -0.08, -0.3]
[[perturbation]]
t = 1.0
robot = 3
offset = [0.0, 0.1, 0.5]
[[perturbation]]
t = 2.5
robot = 5
pose = [0.1, 0.6, 3.0]
"""


def _smoke(fleet, duration=4.0, realtime=False):
    """SMOKE for a fleet, with another duration and, if asked, in realtime."""
    text = SMOKE.replace("duration = 4.0", f"duration = {duration}")
    if realtime:
        text = text.replace('name = "smoke"\n', 'name = "smoke"\nmode = "realtime"\n')
    return text.format(fleet=fleet)


def _close(a, b, rel=1e-9):
    return abs(a - b) <= rel * max(abs(b), 1e-300)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    system = LiveSystem(tmp_path_factory.mktemp("live"), agents=5, fleet="t1")
    yield system
    codes = system.stop()
    # every role exits cleanly on SIGTERM
    assert all(c == 0 for c in codes.values()), codes


def _run(live, tmp_path, text, name):
    cfg = write_config(tmp_path / f"{name}.toml", text.format(fleet=live.fleet))
    p = live.supervisor(cfg, tmp_path / name)
    assert p.returncode == 0, p.stdout + p.stderr
    ref = run_cli("reference", "--config", cfg, "--out", tmp_path / f"{name}-ref", "--no-figures")
    assert ref.returncode == 0
    return summary(tmp_path / name), summary(tmp_path / f"{name}-ref"), p


@pytest.mark.parametrize("text,name", [(SMOKE, "smoke"), (FIVE, "five")])
def test_lockstep_equals_reference(live, tmp_path, text, name):
    got, ref, _ = _run(live, tmp_path, text, name)
    assert got["error"] is None and got["complete"]
    assert got["frames"] == ref["frames"]
    for key in ("P_ind", "P_form", "P_total"):
        assert _close(got[key], ref[key]), (key, got[key], ref[key])
    for a, b in zip(got["per_robot"], ref["per_robot"]):
        assert _close(a, b)
    # the emulated exchange counted the same messages and bytes as the reference
    assert got["bandwidth"]["error_payload_bytes_per_s"] == ref["bandwidth"]["error_payload_bytes_per_s"]
    assert got["bandwidth"]["error_delivered_bytes_per_s"] == ref["bandwidth"]["error_delivered_bytes_per_s"]
    assert got["lost_messages"] == (0 if name == "smoke" else got["lost_messages"])
    roles = sorted((p["role"], p["id"]) for p in got["processes"])
    m = got["robots"]
    assert roles == sorted([("tracker", 0), ("supervisor", 0)] + [("agent", i) for i in range(1, m + 1)])
    assert len({p["pid"] for p in got["processes"]}) == m + 2          # all separate OS processes


@pytest.mark.parametrize("preset,edges", [("A", 0), ("B", 12), ("D", 3)])
def test_delivered_bytes_follow_topology(live, tmp_path, preset, edges):
    text = SMOKE.replace('preset = "F"', f'preset = "{preset}"').replace("duration = 4.0", "duration = 2.0")
    got, ref, _ = _run(live, tmp_path, text, f"bw{preset}")
    bw = got["bandwidth"]
    m = got["robots"]
    assert bw["edges"] == edges
    assert bw["error_msgs_per_s"] == pytest.approx(m * 30.0)
    # each agent subscribes only to its in-neighbours: delivered = published x edges / m, exactly
    assert bw["error_delivered_bytes_per_s"] == pytest.approx(bw["error_payload_bytes_per_s"] * edges / m, rel=1e-12)
    assert sorted(l["link"] for l in bw["per_link"]) == sorted(ref["topology"]["edges"])
    for link in bw["per_link"]:
        assert link["msgs"] == got["frames"]


def test_garbage_on_every_key_is_counted_and_dropped(live, tmp_path):
    cfg = write_config(tmp_path / "g.toml", _smoke(live.fleet, 12.0))
    chaos = subprocess.Popen([sys.executable, str(ROOT / "tests" / "chaos.py"), live.endpoint, live.fleet, "8", "4"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        p = live.supervisor(cfg, tmp_path / "g")
        out, err = chaos.communicate(timeout=30)
    finally:
        if chaos.poll() is None:
            chaos.kill()
    assert chaos.returncode == 0, err
    assert int(out.strip()) > 1000
    assert p.returncode == 0, p.stdout + p.stderr
    run_cli("reference", "--config", cfg, "--out", tmp_path / "g-ref", "--no-figures")
    got, ref = summary(tmp_path / "g"), summary(tmp_path / "g-ref")
    assert got["rejected_messages"] > 100, got["rejected_by_reason"]
    for key in ("P_ind", "P_form", "P_total"):
        assert _close(got[key], ref[key]), (key, got[key], ref[key])
    reasons = got["rejected_by_reason"]
    assert {"malformed", "other run"} <= set(reasons), reasons
    assert any(r.startswith("non-finite") for r in reasons), reasons
    # every process saw and survived garbage
    assert all(got["rejected_by_process"][f"agent {i}"] for i in range(1, 5))
    assert got["rejected_by_process"]["tracker 0"]
    for name, proc in live.procs.items():
        assert proc.poll() is None, f"{name} died"


def test_missing_agent_is_named_and_never_hangs(tmp_path):
    system = LiveSystem(tmp_path, agents=3, fleet="t2")
    try:
        cfg = write_config(tmp_path / "m.toml", _smoke("t2"))
        t0 = time.monotonic()
        p = system.supervisor(cfg, tmp_path / "m", wait=3, timeout=30)
        assert p.returncode == 1
        assert "agent 4" in p.stderr and time.monotonic() - t0 < 20
        # now start agent 4, then kill agent 2 in the middle of a lockstep run
        system.add_agent(4)
        long = write_config(tmp_path / "l.toml", _smoke("t2", 600.0))
        sup = system.supervisor_async(long, tmp_path / "l")
        time.sleep(4.0)
        system.kill("agent2")
        out, err = sup.communicate(timeout=40)
        assert sup.returncode == 1, out + err
        s = summary(tmp_path / "l")
        assert "agent 2" in s["error"], s["error"]
        assert any("agent 2" in e["event"] for e in s["events"])
        assert s["frames_planned"] == 18000 and 0 < s["frames"] < 18000 and not s["complete"]
    finally:
        system.stop()


def test_realtime_close_to_lockstep_and_reports_latency(tmp_path):
    cfg_rt = write_config(tmp_path / "rt.toml", _smoke("t3", 6.0, realtime=True))
    cfg_ls = write_config(tmp_path / "ls.toml", _smoke("t3", 6.0))
    t0 = time.monotonic()
    run_cli("run", "--config", cfg_rt, "--out", tmp_path / "rt", timeout=60)
    elapsed = time.monotonic() - t0
    run_cli("reference", "--config", cfg_ls, "--out", tmp_path / "ls", "--no-figures")
    rt, ls = summary(tmp_path / "rt"), summary(tmp_path / "ls")
    assert rt["mode"] == "realtime" and rt["error"] is None
    assert 6.0 <= rt["wall_time_s"] < 7.5, rt["wall_time_s"]
    assert elapsed < 20
    for key in ("P_ind", "P_form", "P_total"):
        assert rt[key] == pytest.approx(ls[key], rel=0.10), (key, rt[key], ls[key])
    lat = rt["latency_ms"]
    assert lat["pose_to_command"]["n"] >= 0.95 * 4 * rt["frames"]
    assert 0 < lat["pose_to_command"]["p50"] < 33.3
    assert 0 < lat["error_delivery"]["p50"] < 33.3


def test_realtime_killed_agent_others_finish(tmp_path):
    system = LiveSystem(tmp_path, agents=4, fleet="t4")
    try:
        cfg = write_config(tmp_path / "k.toml", _smoke("t4", 6.0, realtime=True))
        sup = system.supervisor_async(cfg, tmp_path / "k")
        time.sleep(4.0)                    # ~2.5 s into the run after start-up
        system.kill("agent3")
        out, err = sup.communicate(timeout=40)
        assert sup.returncode == 0, out + err
        s = summary(tmp_path / "k")
        assert any("agent 3" in e["event"] for e in s["events"]), s["events"]
        assert not s["complete"]
        missing = s["missing_frames"]
        assert int(missing["3"]) > 30 and set(missing) == {"3"}, missing
        assert s["tracker"]["watchdog_stops"] >= 1           # robot 3 was stopped when its commands ceased
        assert s["P_ind"] > 0 and s["P_form"] > 0
    finally:
        system.stop()


def test_run_rejects_bad_config_before_starting(tmp_path):
    cfg = write_config(tmp_path / "bad.toml", "[gains]\nkp = -1.0\n")
    p = run_cli("run", "--config", cfg, "--out", tmp_path / "bad", check=False, timeout=30)
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0 and "gains.kp" in p.stderr
    assert not (tmp_path / "bad" / "logs").exists()


def test_live_perturbation_in_realtime(tmp_path):
    """`formation perturb` moves a robot during a realtime run; the tracker applies it at once."""
    system = LiveSystem(tmp_path, agents=4, fleet="t5")
    try:
        cfg = write_config(tmp_path / "p.toml", _smoke("t5", 5.0, realtime=True))
        idle = run_cli("perturb", "--connect", system.endpoint, "--fleet", "t5", "--robot", "2",
                       "--offset", "0", "0.15", "0", check=False, timeout=30)
        assert idle.returncode == 1 and "no run in progress" in idle.stderr
        sup = system.supervisor_async(cfg, tmp_path / "p")
        time.sleep(3.5)
        p = run_cli("perturb", "--connect", system.endpoint, "--fleet", "t5", "--robot", "2",
                    "--offset", "0", "0.15", "0", timeout=30)
        assert "robot 2 moved by [0.0, 0.15, 0.0]" in p.stdout
        out, err = sup.communicate(timeout=40)
        assert sup.returncode == 0, out + err
        s = summary(tmp_path / "p")
        applied = s["tracker"]["perturbations_applied"]
        assert [a["robot"] for a in applied] == [2]
        import numpy as np
        rec = np.load(tmp_path / "p" / "record.npz")
        k = applied[0]["frame"]
        jump = rec["pose_true"][k, 1] - rec["pose_true"][k - 1, 1]
        assert 0.14 < jump[1] < 0.16 and 0 < k < s["frames"]          # y moved by 0.15 m at that frame
    finally:
        system.stop()
