"""Reliability on real processes (loopback, every wait bounded): hostile messages, a flood, the fuzz,
an agent restarted mid-run, a router restarted mid-run, two supervisors on one fleet.

The drills live in tools/reliability.py (``measure`` prints the same figures for the README).
"""
from __future__ import annotations

import os
import sys

import pytest

from runtime_helpers import ROOT

sys.path.insert(0, str(ROOT / "tools"))
import reliability as drills  # noqa: E402

RSS_MAX_MB = 150.0
#: realtime frames (of 300 per robot) a robot may miss while a fuzz, a flood and the injectors share the
#: 2 cores with it: 0 on a quiet machine, 12-14 measured under heavy load from parallel work; a message
#: that silences a robot (the 2^62 pose did) costs hundreds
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
    for why in ("bad liveliness key", "bad lat_cmd_ms", "bad role", "bad seq", "bad perturbation", "busy",
                "beyond the run", "oversized"):
        assert reasons.get(why), (why, reasons)
    assert all(mb is not None and mb < RSS_MAX_MB for mb in r["rss_mb"].values()), r["rss_mb"]
    assert r["complete"] is False and any(d.startswith("rejected") for d in r["degraded"])


def test_hostile_messages_cost_no_command_in_realtime(fleet, tmp_path):
    r = drills.drill_hostile(fleet, tmp_path, realtime=True)
    assert r["supervisor_exit"] == 0, r
    assert all(n <= REALTIME_MISSING_MAX for n in r["missing_frames"].values()), r["missing_frames"]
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


def test_second_supervisor_is_refused_and_the_first_unaffected(fleet, tmp_path):
    r = drills.drill_two_supervisors(fleet, tmp_path)
    assert r["second_exit"] == 1
    assert f"fleet {fleet.fleet!r} already has a supervisor: run " in r["second_stderr"][0], r
    assert r["first_bit_identical"]


def test_killed_supervisor_leaves_no_lock(tmp_path):
    r = drills.drill_supervisor_killed(tmp_path)
    assert r["second_exit"] == 0 and r["second_error"] is None, r
    assert r["bit_identical"], r
    assert all(r["alive"].values()), r["alive"]
