"""A lockstep stall names the robot that went silent, apart from those that only wait on its error."""
from __future__ import annotations

import signal
import time

from formation.tracker.stall import stall_message
from runtime_helpers import LiveSystem, summary, write_config

STALL = """
[experiment]
name = "stall"
duration = 600.0
fleet = "{fleet}"
[topology]
preset = "{preset}"
"""


def test_stall_message_separates_silent_from_waiting():
    msg = stall_message(120, 5.0, [1, 2, 3, 4], {1: [3], 2: [3], 4: [3]})
    assert "robot 3 went silent" in msg
    assert "robots 1, 2, 4 only wait for the error of robot 3" in msg
    assert "robot 1 went silent" not in msg and msg.count("\n") == 0
    assert stall_message(7, 5.0, [2], {}).endswith("robot 2 went silent (no command, no answer)")


def _stop_agent_mid_run(tmp_path, monkeypatch, fleet, preset, attempts=3):
    """Freeze agent 3 (SIGSTOP) in the middle of a lockstep run; the run's error.

    The tracker is frozen first, for long enough that every agent finishes the frame in hand and
    waits for the next pose; agent 3 is frozen there, and the tracker goes on, so agent 3 never sends
    the next frame's error. (Freezing agent 3 alone lands, under load, between its error and its
    command of a frame often enough that only robot 3 misses its command.) If the tracker happened
    to stop in the middle of a frame's poses, the others may still finish that frame; the run is
    then repeated on a fresh system (at most ``attempts`` times).
    """
    monkeypatch.setenv("FORMATION_LOCKSTEP_TIMEOUT", "2")      # inherited by the tracker
    cfg = write_config(tmp_path / "s.toml", STALL.format(fleet=fleet, preset=preset))
    for n in range(attempts):
        system = LiveSystem(tmp_path / f"try{n}", agents=4, fleet=fleet)
        try:
            sup = system.supervisor_async(cfg, tmp_path / f"s{n}")
            time.sleep(4.0)                                    # frames are running
            system["tracker"].send_signal(signal.SIGSTOP)
            try:
                time.sleep(0.5)                                # every agent waits for a pose
                system["agent3"].send_signal(signal.SIGSTOP)
            finally:
                system["tracker"].send_signal(signal.SIGCONT)
            try:
                out, err = sup.communicate(timeout=60)
            finally:
                system["agent3"].send_signal(signal.SIGCONT)
        finally:
            system.stop()
        assert sup.returncode == 1, out + err
        error = summary(tmp_path / f"s{n}")["error"]
        if "from robot(s) [3]" not in error:
            break
    return error


def test_lockstep_stall_names_the_silent_robot(tmp_path, monkeypatch):
    """Topology B, agent 3 frozen (SIGSTOP): everyone misses its command, only robot 3 is silent."""
    err = _stop_agent_mid_run(tmp_path, monkeypatch, "st1", "B")
    assert "from robot(s) [1, 2, 3, 4]" in err, err
    assert "robot 3 went silent" in err, err
    assert "robots 1, 2, 4 only wait for the error of robot 3" in err, err
