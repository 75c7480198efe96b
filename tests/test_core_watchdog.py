"""The lab's realtime watchdog: a robot without fresh commands is stopped no later than
COMMAND_TIMEOUT after its last command, and the stop and the restart are recorded as events."""
from __future__ import annotations

import numpy as np

from conftest import resolved
from formation import scenario
from formation.tracker.lab import COMMAND_TIMEOUT, Lab


def test_watchdog_stops_within_timeout_and_records_stop_and_restart():
    sc = scenario.build(resolved({"experiment": {"duration": 3.0, "mode": "realtime"}}))
    lab = Lab(sc)
    dt = sc.dt
    for i in range(sc.m):
        lab.command(i, 0.05, 0.1, 0.0)
    t_last = 0.1
    lab.command(1, 0.05, 0.1, t_last)               # robot 2's last command for a while
    stopped_at = None
    for k in range(1, 50):
        t = k * dt
        if k <= 30:                                  # the others keep being commanded every frame
            for i in (0, 2, 3):
                lab.command(i, 0.05, 0.1, t - 0.001)
        lab.advance(t)
        if stopped_at is None and lab.v[1] == 0.0:
            stopped_at = t
    assert stopped_at is not None
    assert stopped_at - t_last <= COMMAND_TIMEOUT + 1e-12          # never later than the timeout
    assert stopped_at - t_last > COMMAND_TIMEOUT - dt - 1e-12      # and not a frame earlier than needed
    ev = [e for e in lab.watchdog_events if e["robot"] == 2]
    assert ev == [{"t": round(stopped_at, 4), "robot": 2, "event": "stopped"}]
    # robots 1, 3, 4 ran out of commands after frame 30 and were stopped then, each once
    for r in (1, 3, 4):
        assert [e["event"] for e in lab.watchdog_events if e["robot"] == r] == ["stopped"]
    assert lab.watchdog_stops == 4
    q = lab.q.copy()
    lab.advance(50 * dt)
    assert np.array_equal(lab.q, q)                                # stopped bodies stay put
    lab.command(1, 0.05, 0.0, 50 * dt + 0.01)                      # robot 2's agent is back
    assert lab.watchdog_events[-1] == {"t": round(50 * dt + 0.01, 4), "robot": 2, "event": "moving"}
    lab.advance(51 * dt)
    assert not np.array_equal(lab.q[1], q[1])
