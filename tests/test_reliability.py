"""Reliability on real processes (loopback, every wait bounded): hostile messages, a flood, the fuzz,
an agent restarted mid-run, a router restarted mid-run, two supervisors on one fleet, a tracker
restarted between the runs of a sweep.

The drills live in tools/reliability.py (``measure`` prints the same figures for the README).
"""
from __future__ import annotations

import os
import sys
import time

import pytest

from formation import launch, node, wire
from runtime_helpers import ROOT

sys.path.insert(0, str(ROOT / "tools"))
import reliability as drills  # noqa: E402

RSS_MAX_MB = 150.0
#: realtime frames (of 300 per robot) the other robots may miss while agent 3 restarts under heavy load
REALTIME_MISSING_MAX = 30


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    f = drills.Fleet(tmp_path_factory.mktemp("rel"), agents=4, fleet=f"rel{os.getpid()}", env=drills.LIVE_ENV)
    yield f
    f.stop()


def test_hostile_messages_flood_and_fuzz_leave_lockstep_bit_identical(fleet, tmp_path):
    r = drills.drill_hostile(fleet, tmp_path)
    assert r["supervisor_exit"] == 0, r
    assert r["bit_identical"], r
    assert all(r["alive"].values()), r["alive"]
    assert r["fuzz_messages"] >= 10_000
    reasons = r["rejected_by_reason"]
    # (junk over a key's size limit stops at the router now: formation/router_limits.py, tested below)
    for why in ("bad liveliness key", "bad lat_cmd_ms", "bad role", "bad seq", "bad perturbation", "busy",
                "beyond the run"):
        assert reasons.get(why), (why, reasons)
    assert all(mb is not None and mb < RSS_MAX_MB for mb in r["rss_mb"].values()), r["rss_mb"]
    assert r["complete"] is False and any(d.startswith("rejected") for d in r["degraded"])
    # the 900 kB junk on robot/1/pose stopped at the router: agent 1 never had to take one in
    assert r["sent"]["flood 900 kB on robot/1/pose"] >= 100, r["sent"]
    assert not r["rejected_by_process"]["agent 1"].get("oversized"), r["rejected_by_process"]["agent 1"]


def test_hostile_messages_cost_no_command_in_realtime(fleet, tmp_path):
    """No frame without a command caused by the hostile messages themselves: the hostile run misses no
    more than the same run without them, on the same fleet just before, except frames whose command
    came late after a delivery stall (CPU contention on 2 loaded cores, which the fuzzers add to:
    the command still reaches the tracker, after its frame, counted in ``late_commands``). A message
    that silences a robot (the 2^62 pose did: 457 frames), junk that evicts or delays a real message,
    or a real one rejected, would cost frames whose command never comes."""
    clean = drills.drill_hostile(fleet, tmp_path, realtime=True, hostile=False)
    r = drills.drill_hostile(fleet, tmp_path, realtime=True)
    assert clean["supervisor_exit"] == 0 and r["supervisor_exit"] == 0, (clean, r)
    assert r["fuzz_messages"] >= 10_000 and r["rejected_messages"] >= 10_000
    caused = sum(r["missing_frames"].values()) - sum(clean["missing_frames"].values())
    assert caused <= r["late_commands"], {"fuzzed": r["missing_frames"], "clean": clean["missing_frames"],
                                          "load": r["load"], "late": (r["late_commands"], clean["late_commands"])}
    assert "overflow" not in r["rejected_by_reason"], r["rejected_by_reason"]   # junk never fills a queue
    assert all(r["alive"].values()), r["alive"]
    assert all(mb < RSS_MAX_MB for mb in r["rss_mb"].values()), r["rss_mb"]


def test_restarted_agent_rejoins_within_a_second(fleet, tmp_path):
    r = drills.drill_agent_restart(fleet, tmp_path)
    assert r["error"] is None, r
    ev = r["events"]
    assert "agent 3 lost (liveliness token gone)" in ev and "agent 3 rejoined (liveliness token back)" in ev, ev
    assert r["resume_s"] is not None and r["resume_s"] < 1.0, r["resume_s"]
    missing = r["missing_frames"]
    assert missing["3"] >= 30, missing                                 # the second it was down
    assert all(n <= REALTIME_MISSING_MAX for i, n in missing.items() if i != "3"), missing
    assert r["summary"]["reliability"]["rejoined"] == [3]
    assert r["summary"]["complete"] is False


def test_router_restart_in_lockstep_only_pauses_the_run(fleet, tmp_path):
    r = drills.drill_router_restart(fleet, tmp_path, realtime=False)
    assert r["error"] is None and r["supervisor_exit"] == 0, r
    assert r["bit_identical"], r
    assert r["reliability"]["resent_frames"] >= 1
    assert any("tracker 0 rejoined" in e for e in r["events"]), r["events"]


def test_router_restart_in_realtime_loses_no_truth_frame(fleet, tmp_path):
    r = drills.drill_router_restart(fleet, tmp_path, realtime=True)
    assert r["error"] is None and r["supervisor_exit"] == 0, r
    assert r["truth_frames_missing"] == 0, r["summary"]["degraded"]
    assert r["reliability"]["recovered_truth_frames"] > 0
    assert r["summary"]["tracker"]["watchdog_stops"] >= 1          # the bodies stopped during the outage
    assert r["resume_s"] is not None and r["resume_s"] < 1.0, (r["resume_s"], r["events"])


def test_realtime_run_that_ends_while_the_router_is_away_is_still_recorded(fleet, tmp_path):
    """A 4 s realtime run, its router killed 2 s in and back 3 s later (after the run's end): the tracker's
    "done" went out to no one, and is said again when the supervisor's token comes back; the outage
    (longer than the tracker's 6 s supervisor grace under load) does not count as a killed supervisor
    while the tracker itself has no router. Before, the supervisor failed: "no progress for 20 s"."""
    r = drills.drill_router_restart(fleet, tmp_path, realtime=True, outage=3.0, duration=4.0)
    assert r["error"] is None and r["supervisor_exit"] == 0, r
    assert r["truth_frames_missing"] == 0, r["summary"]["degraded"]
    assert r["reliability"]["recovered_truth_frames"] > 0
    assert r["summary"]["complete"] is False and r["summary"]["missing_frames"], r["summary"]


def test_second_supervisor_is_refused_and_the_first_unaffected(fleet, tmp_path):
    r = drills.drill_two_supervisors(fleet, tmp_path)
    assert r["second_exit"] == 1
    assert f"fleet {fleet.fleet!r} already has a supervisor: run " in r["second_stderr"][0], r
    assert r["first_bit_identical"]


def test_tracker_restarted_between_sweep_runs_is_picked_up(fleet, tmp_path):
    r = drills.drill_tracker_restart_in_sweep(fleet, tmp_path)
    assert r["supervisor_exit"] == 0, r
    assert r["killed_before_second"], r                     # the kill fell between the two runs
    first, second = r["runs"]["F"], r["runs"]["A"]
    assert first["tracker_pid"] == r["old_tracker"] and second["tracker_pid"] == r["new_tracker"], r
    assert first["agent_pids"] == second["agent_pids"]      # the agents served both runs
    for run in (first, second):
        assert run["error"] is None and run["bit_identical"], r
        assert run["complete"] and run["degraded"] == [], run   # a restart between runs loses nothing
        assert not any("lost" in e for e in run["events"]), run["events"]


def test_router_drops_oversized_messages_on_the_fleet_keys():
    """The router's per-key size limits (formation/router_limits.py): a message over its key's limit is
    not routed, one at the limit is, and the link goes on after a drop."""
    ep = f"tcp/127.0.0.1:{launch.free_port()}"
    router = node.open_session(listen=[ep], mode="router")
    rx, tx = node.open_session(connect=[ep]), node.open_session(connect=[ep])
    got = []
    sub = rx.declare_subscriber("formation/**", lambda s: got.append((str(s.key_expr), len(s.payload))))
    try:
        time.sleep(0.3)
        sent = [(wire.pose_key("f", 1), wire.DATA_MAX), (wire.pose_key("f", 1), wire.DATA_MAX + 1),
                (wire.error_key("f", 2), wire.DATA_MAX + 1), (wire.cmd_key("f", 3), 900 * 1024),
                (wire.cmd_key("f", 3), 200), (wire.truth_key("f"), 900 * 1024),
                (wire.stats_key("f", "agent", 1), wire.STATS_MAX), (wire.stats_key("f", "agent", 1), wire.STATS_MAX + 1),
                (wire.pose_key("f", 1), 100)]
        for key, n in sent:
            tx.put(key, b"x" * n)
        want = [(k, n) for k, n in sent if n <= (wire.DATA_MAX if k.rsplit("/", 1)[1] in ("pose", "error", "cmd")
                                                  else wire.STATS_MAX)]
        t_end = time.monotonic() + 10
        while len(got) < len(want) and time.monotonic() < t_end:
            time.sleep(0.05)
        time.sleep(0.3)                          # anything dropped would have come by now
        assert got == want
    finally:
        sub.undeclare()
        rx.close()
        tx.close()
        router.close()


def test_killed_supervisor_leaves_no_lock(tmp_path):
    r = drills.drill_supervisor_killed(tmp_path)
    assert r["second_exit"] == 0 and r["second_error"] is None, r
    assert r["bit_identical"], r
    assert all(r["alive"].values()), r["alive"]
