"""`formation run` stops everything it started: on Ctrl-C, and at once when any child dies."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import time

import pytest

from runtime_helpers import ROOT, formation_cmd, summary, write_config

LONG = """
[experiment]
name = "long"
duration = 600.0
mode = "{mode}"
fleet = "{fleet}"
[topology]
preset = "E"
[[initial]]
robot = 1
offset = [-0.1, 0.05, 0.0]
"""


def _children_of_port(port):
    """PIDs of live processes whose command line names this endpoint's port."""
    out = subprocess.run(["pgrep", "-f", f"127.0.0.1:{port}"], capture_output=True, text=True).stdout
    pids = []
    for pid in map(int, out.split()):
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] != "Z":
                    pids.append(pid)
        except OSError:
            pass
    return pids


def _start(tmp_path, fleet, mode="lockstep"):
    cfg = write_config(tmp_path / "long.toml", LONG.format(fleet=fleet, mode=mode))
    p = subprocess.Popen(formation_cmd("run", "--config", cfg, "--out", tmp_path / "out"), cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    port = None
    t_end = time.monotonic() + 30
    line = ""
    while time.monotonic() < t_end and port is None:
        line = p.stderr.readline()
        m = re.search(r"router tcp/127\.0\.0\.1:(\d+)", line)
        if m:
            port = int(m.group(1))
    assert port, f"no router line: {line!r}"
    while time.monotonic() < t_end:          # wait until frames are running
        if re.search(r"frame \d+/\d+", p.stderr.readline()):    # the supervisor's progress line
            break
    return p, port


def test_ctrl_c_stops_everything_and_keeps_the_record(tmp_path):
    p, port = _start(tmp_path, "l1")
    assert len(_children_of_port(port)) >= 6           # router, tracker, 4 agents, supervisor
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=30)
    assert p.returncode == 130
    assert _children_of_port(port) == []
    s = summary(tmp_path / "out")
    assert s["error"].startswith("interrupted") and not s["complete"]
    import numpy as np
    rec = np.load(tmp_path / "out" / "record.npz")
    xi = rec["xi"]
    recorded = int(np.isfinite(xi).all(axis=(1, 2)).sum())
    assert 0 < recorded < 18000                         # what was recorded before Ctrl-C is kept
    assert s["missing_frames"]["1"] == 18000 - int(np.isfinite(xi[:, 0]).all(axis=1).sum())
    # frames: what was recorded, not what was planned
    assert s["frames_planned"] == 18000
    assert s["frames"] == int(np.isfinite(rec["pose_true"]).all(axis=(1, 2)).sum())
    # the truth of frame k follows its commands (the tracker sends it once they are in): at the stop the
    # commands of the frame in flight may be recorded without its truth, or its truth without some commands
    assert abs(recorded - s["frames"]) <= 1 and s["frames"] < 18000


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_dead_child_stops_the_run_at_once(tmp_path, mode):
    """SIGKILL agent 2 in the middle of a 600 s run: everything stops within seconds, exit status 1,
    one line naming the child, and the summary (error naming it, frames recorded) and record are kept."""
    p, port = _start(tmp_path, f"l2{mode[0]}", mode)
    agent = next(pid for pid in _children_of_port(port)
                 if "--id 2 " in open(f"/proc/{pid}/cmdline").read().replace("\0", " "))
    t_kill = time.monotonic()
    os.kill(agent, signal.SIGKILL)
    _, err = p.communicate(timeout=60)
    stopped_after = time.monotonic() - t_kill
    assert p.returncode == 1, err
    assert stopped_after < 60, stopped_after             # the supervisor writes the record, then all is gone
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1 and "formation run: error: agent 2 exited with signal SIGKILL" in lines[0], err
    assert _children_of_port(port) == []
    s = summary(tmp_path / "out")
    assert s["error"] == "agent 2 exited with signal SIGKILL"
    assert not s["complete"] and s["frames_planned"] == 18000 and 0 < s["frames"] < 18000
    if mode == "realtime":          # it did not carry on: far less than the 600 s were recorded
        assert s["frames"] < 30 * 120, s["frames"]
    assert any(e["event"].startswith("supervisor: ") for e in s["events"])
    assert (tmp_path / "out" / "record.npz").exists()
