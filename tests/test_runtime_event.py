"""Event-triggered sharing on the distributed runtime (real processes on loopback, lockstep):
bit-identical to `formation reference`, same published fractions and delivered bytes."""
from __future__ import annotations

import os

import pytest

from runtime_helpers import LiveSystem, run_cli, summary, write_config

FOUR_B = """
[experiment]
name = "event-B"
duration = 6.0
fleet = "{fleet}"
[topology]
preset = "B"
[communication]
trigger = "event"
event_c0 = 0.002
event_c1 = 0.02
event_alpha = 0.5
[[initial]]
robot = 1
offset = [0.05, 0.08, -0.2]
[[initial]]
robot = 2
offset = [-0.03, -0.10, 0.4]
[[initial]]
robot = 3
offset = [0.04, 0.12, -0.3]
[[initial]]
robot = 4
offset = [-0.10, -0.06, 0.25]
"""

# five robots on a directed cycle, with camera noise and dropouts, a perturbation, delay and loss
FIVE_CYCLE = """
[experiment]
name = "event-cycle"
duration = 5.0
seed = 11
fleet = "{fleet}"
[arena]
noise_position = 0.0005
dropout = 0.03
[topology]
edges = ["1->2", "2->3", "3->4", "4->5", "5->1"]
[trajectory]
robots = 5
[communication]
trigger = "event"
event_c0 = 0.003
event_c1 = 0.01
event_alpha = 1.0
delay_frames = 3
loss = 0.2
[[initial]]
robot = 1
offset = [-0.12, 0.03, 0.2]
[[initial]]
robot = 4
offset = [0.05, -0.08, -0.3]
[[perturbation]]
t = 2.0
robot = 3
offset = [0.0, 0.1, 0.5]
"""


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    system = LiveSystem(tmp_path_factory.mktemp("live-event"), agents=5, fleet=f"ev{os.getpid()}")
    yield system
    codes = system.stop()
    assert all(c == 0 for c in codes.values()), codes


@pytest.mark.parametrize("text,name", [(FOUR_B, "fourB"), (FIVE_CYCLE, "fivecycle")])
def test_event_trigger_lockstep_equals_reference_bit_for_bit(live, tmp_path, text, name):
    cfg = write_config(tmp_path / f"{name}.toml", text.format(fleet=live.fleet))
    p = live.supervisor(cfg, tmp_path / name)
    assert p.returncode == 0, p.stdout + p.stderr
    run_cli("reference", "--config", cfg, "--out", tmp_path / f"{name}-ref", "--no-figures")
    got, ref = summary(tmp_path / name), summary(tmp_path / f"{name}-ref")
    assert got["error"] is None and got["complete"] and got["frames"] == ref["frames"]
    for key in ("P_ind", "P_form", "P_total"):
        assert got[key] == ref[key], (key, got[key], ref[key])            # to the last digit
    assert got["per_robot"] == ref["per_robot"]
    # the trigger really skipped frames, and the fractions agree robot by robot
    assert got["published_fraction"] == ref["published_fraction"]
    assert 0.0 < got["published_fraction"]["total"] < 0.6
    # error payloads and hold markers, published and delivered per link, counted alike
    gb, rb = got["bandwidth"], ref["bandwidth"]
    for k in ("error_msgs_per_s", "error_payload_bytes_per_s", "error_delivered_bytes_per_s",
              "error_delivered_msgs_per_s", "hold_msgs_per_s", "hold_bytes_per_s",
              "hold_delivered_msgs_per_s", "hold_delivered_bytes_per_s", "exchange_delivered_bytes_per_s"):
        assert gb[k] == rb[k], (k, gb[k], rb[k])
    assert gb["per_link"] == rb["per_link"]
    assert gb["hold_msgs_per_s"] > 0
    if name == "fivecycle":
        assert got["lost_messages"] > 0
    assert got["rejected_messages"] == 0, got["rejected_by_reason"]
