"""Event-triggered sharing (communication.trigger = "event"): the rule, the held values, the config."""
from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import resolved

from formation import exchange, scenario, simulation, wire
from formation.config import ConfigError

# camera 10 Hz (dt = 0.1 s); threshold c0 + c1 exp(-alpha k dt) = 0.15 + 0.4 * 2^-k
C0, C1, ALPHA = 0.15, 0.4, 10.0 * math.log(2.0)
THRESHOLDS = [0.55, 0.35, 0.25, 0.2, 0.175, 0.1625, 0.15625, 0.153125, 0.1515625, 0.15078125, 0.150390625]
FRAMES = 11


def _xi_hand():
    """Robot 1 ramps e_x by 0.1 per frame; robot 2 holds still, jumps by 0.5 in (e'_x, e'_y) at frame 4."""
    xi = np.zeros((FRAMES, 2, 4))
    xi[:, 0, 0] = 0.1 * np.arange(FRAMES)
    xi[:, 1, 1] = 0.5
    xi[4:, 1, 2:] = (0.3, 0.4)
    return xi


# Robot 1: distance to the last published value is 0.1 k' (k' frames since then):
#   k=1: 0.1 < 0.35   k=2: 0.2 < 0.25   k=3: 0.3 > 0.2 (publish)   k=4: 0.1 < 0.175
#   k=5: 0.2 > 0.1625 (publish)   k=6: 0.1   k=7: 0.2 > 0.15625 (publish)   ... every other frame.
PUB1 = [0, 3, 5, 7, 9]
# Robot 2: nothing moves but at frame 4 (distance 0.5 > 0.175).
PUB2 = [0, 4]


def test_threshold_and_distance():
    got = [float(exchange.event_threshold(k, 0.1, C0, C1, ALPHA)) for k in range(FRAMES)]
    assert got == pytest.approx(THRESHOLDS, rel=1e-12)
    d = exchange.error_distance(np.array([[3.0, 0.0, 0.0, 4.0], [1.0, 1.0, 1.0, 1.0]]), np.zeros((2, 4)))
    assert d.tolist() == [5.0, 2.0]
    # a row alone gives the same bits as the row among others (agents vs the reference)
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(50, 4)), rng.normal(size=(50, 4))
    whole = exchange.error_distance(a, b)
    assert all(exchange.error_distance(a[i:i + 1], b[i:i + 1])[0] == whole[i] for i in range(50))


def test_sharing_publishes_at_the_hand_computed_frames():
    xi = _xi_hand()
    sh = exchange.Sharing({"trigger": "event", "share_every": 1, "event_c0": C0, "event_c1": C1,
                           "event_alpha": ALPHA}, 0.1, 2)
    pub = np.array([sh.decide(k, xi[k]) for k in range(FRAMES)])
    assert np.flatnonzero(pub[:, 0]).tolist() == PUB1
    assert np.flatnonzero(pub[:, 1]).tolist() == PUB2
    assert sh.published.tolist() == [len(PUB1), len(PUB2)]
    np.testing.assert_array_equal(sh.last, xi[[9, 4], [0, 1]])
    # robots decided one at a time (as the agents do) publish at the same frames
    for r, want in ((0, PUB1), (1, PUB2)):
        one = exchange.Sharing({"trigger": "event", "share_every": 1, "event_c0": C0, "event_c1": C1,
                                "event_alpha": ALPHA}, 0.1, 1)
        assert [k for k in range(FRAMES) if one.decide(k, xi[k, r:r + 1])[0]] == want
    # periodic sharing through the same object
    per = exchange.Sharing({"share_every": 3}, 0.1, 2)
    assert [bool(per.decide(k, xi[k])[0]) for k in range(7)] == [True, False, False, True, False, False, True]
    assert not per.holds(True) and sh.holds(True) and not sh.holds(False)


def _two_robot_exchange(loss, seed, delay, mode="lockstep"):
    cfg = resolved({"experiment": {"seed": seed, "duration": FRAMES / 10.0, "mode": mode},
                    "arena": {"camera_rate": 10.0},
                    "trajectory": {"robots": 2}, "topology": {"edges": ["1->2", "2->1"]},
                    "communication": {"trigger": "event", "event_c0": C0, "event_c1": C1, "event_alpha": ALPHA,
                                      "delay_frames": delay, "loss": loss}})
    return simulation.ErrorExchange(scenario.build(cfg))


def test_held_values_with_delay_and_loss_hand_table():
    """delay 2, loss 0.3, seed 134: the draws lose robot 1's frame 5 on 1->2 and robot 2's frame 4 on 2->1
    (and nothing else that is published). Receiver i at frame k holds j's newest xi_j(n) with n <= k - 2,
    published and not lost."""
    seed, loss = 134, 0.3
    assert [n for n in PUB1 if exchange.lost(seed, 1, 0, n, loss)] == [5]
    assert [n for n in PUB2 if exchange.lost(seed, 0, 1, n, loss)] == [4]
    xi = _xi_hand()
    ex = _two_robot_exchange(loss, seed, delay=2)
    assert ex.recv.tolist() == [0, 1] and ex.send.tolist() == [1, 0]       # edge 0: 2->1, edge 1: 1->2
    # frame of the sender's value held at frame k (-1: none yet), per edge, by hand:
    #   1->2: published 0,3,5,7,9; 5 lost; wants n <= k-2
    held_from_1 = [-1, -1, 0, 0, 0, 3, 3, 3, 3, 7, 7]
    #   2->1: published 0,4; 4 lost -> robot 1 keeps xi_2(0) for good
    held_from_2 = [-1, -1, 0, 0, 0, 0, 0, 0, 0, 0, 0]
    for k in range(FRAMES):
        held, has = ex.update(k, xi[k])
        for e, (want, sender) in enumerate(((held_from_2[k], 1), (held_from_1[k], 0))):
            assert bool(has[e]) == (want >= 0), (k, e)
            if want >= 0:
                np.testing.assert_array_equal(held[e], xi[want, sender], err_msg=f"frame {k} edge {e}")
    # counters: published errors, delivered = consumed and not lost, hold markers for every other frame
    assert ex.published_msgs == len(PUB1) + len(PUB2)
    assert ex.sharing.published.tolist() == [5, 2]
    consumed = FRAMES - 2                                        # frames 0..8 were wanted
    assert ex.link_msgs.tolist() == [1, 3]                      # 2->1: frame 0; 1->2: 0, 3, 7
    assert ex.link_hold_msgs.tolist() == [consumed - 2, consumed - 4]   # 2->1: all but 0, 4; 1->2: all but 0,3,5,7
    assert ex.hold_msgs == 2 * FRAMES - len(PUB1) - len(PUB2)
    assert ex.hold_bytes == sum(wire.hold_size("00000000", k) for k in range(FRAMES) for pubs in (PUB1, PUB2)
                                if k not in pubs)
    assert ex.link_bytes.tolist() == [wire.error_size("00000000", 0),
                                      sum(wire.error_size("00000000", n) for n in (0, 3, 7))]


def test_realtime_config_sends_no_hold_markers():
    xi = _xi_hand()
    ex = _two_robot_exchange(0.0, 1, delay=0, mode="realtime")
    for k in range(FRAMES):
        ex.update(k, xi[k])
    assert ex.hold_msgs == 0 and ex.link_hold_msgs.sum() == 0
    assert ex.link_msgs.tolist() == [len(PUB2), len(PUB1)]


def test_hold_marker_wire_format():
    p = wire.encode_hold("abcdefgh", 42, 3)
    assert wire.decode_exchange(p, "abcdefgh", 3) == (42, None, None)
    assert len(p) == wire.hold_size("abcdefgh", 42) < wire.error_size("abcdefgh", 42) / 3
    e = wire.encode_error("abcdefgh", 42, 3, (1.0, 2.0, 3.0, 4.0), 5.0)
    assert wire.decode_exchange(e, "abcdefgh", 3) == (42, [1.0, 2.0, 3.0, 4.0], 5.0)
    for bad in (wire.pack({"r": "abcdefgh", "k": 42, "i": 3, "y": 1}), wire.pack({"r": "abcdefgh", "k": 1})):
        with pytest.raises(wire.Reject):
            wire.decode_exchange(bad, "abcdefgh", 3)
    with pytest.raises(wire.Reject, match="other run"):
        wire.decode_exchange(p, "zzzzzzzz", 3)
    with pytest.raises(wire.Reject, match="wrong robot"):
        wire.decode_exchange(p, "abcdefgh", 2)


# ------------------------------------------------------------------ configuration
@pytest.mark.parametrize("comm,key,text", [
    ({"trigger": "sometimes"}, "communication.trigger", '"periodic" or "event"'),
    ({"trigger": 1}, "communication.trigger", "expected a string"),
    ({"trigger": "event", "share_every": 5}, "communication.share_every", "must be 1"),
    ({"event_c0": -0.1}, "communication.event_c0", ">= 0"),
    ({"event_c1": float("nan")}, "communication.event_c1", "finite"),
    ({"event_alpha": -1.0}, "communication.event_alpha", ">= 0"),
    ({"event_alpha": "fast"}, "communication.event_alpha", "expected a number"),
    ({"event_c2": 0.1}, "communication.event_c2", "unknown key"),
])
def test_event_config_errors_name_the_key(comm, key, text):
    with pytest.raises(ConfigError) as exc:
        resolved({"communication": comm})
    msg = str(exc.value)
    assert msg.startswith(key + ":") and text in msg and "\n" not in msg, msg


def test_event_config_defaults():
    c = resolved({})["communication"]
    assert (c["trigger"], c["event_c0"], c["event_c1"], c["event_alpha"]) == ("periodic", 0.0, 0.0, 0.0)
    c = resolved({"communication": {"trigger": "event", "event_c0": 1, "event_alpha": 2}})["communication"]
    assert (c["trigger"], c["event_c0"], c["event_alpha"], c["share_every"]) == ("event", 1.0, 2.0, 1)


def test_reference_summary_reports_published_fraction_and_markers():
    from formation import results
    cfg = resolved({"experiment": {"duration": 5.0}, "topology": {"preset": "B"},
                    "initial": [{"robot": 1, "offset": [0.05, 0.08, -0.2]}],
                    "communication": {"trigger": "event", "event_c0": 0.002}})
    sc = scenario.build(cfg)
    rec = simulation.simulate(sc)
    s = results.summarize(rec, sc)
    pf, bw = s["published_fraction"], s["bandwidth"]
    n = rec.published_frames
    assert pf["per_robot"] == [x / sc.frames for x in n] and pf["total"] == pytest.approx(n.sum() / (4 * sc.frames))
    assert 0 < pf["total"] < 0.5
    T = sc.frames * sc.dt
    assert bw["error_msgs_per_s"] * T == pytest.approx(n.sum())
    assert bw["hold_msgs_per_s"] * T == pytest.approx(4 * sc.frames - n.sum())
    # every frame of every edge delivers exactly one of: an error, a lost error, a hold marker
    assert (rec.link_msgs + rec.link_hold_msgs).tolist() == [sc.frames] * 12
    assert bw["exchange_delivered_bytes_per_s"] == pytest.approx(
        bw["error_delivered_bytes_per_s"] + bw["hold_delivered_bytes_per_s"])
    # periodic sharing reports its fraction too
    sp = results.summarize(*(lambda sc2: (simulation.simulate(sc2), sc2))(scenario.build(
        resolved({"experiment": {"duration": 2.0}, "communication": {"share_every": 4}}))))
    assert sp["published_fraction"]["total"] == pytest.approx(15 / 60) and sp["bandwidth"]["hold_msgs_per_s"] == 0


def test_stability_says_it_does_not_cover_event_trigger(tmp_path):
    import subprocess
    import sys
    cfg = tmp_path / "ev.toml"
    cfg.write_text('[topology]\npreset = "B"\n[communication]\ntrigger = "event"\nevent_c0 = 0.001\n')
    p = subprocess.run([sys.executable, "-m", "formation.cli", "stability", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "does not cover event-triggered sharing" in p.stdout
    cfg.write_text('[topology]\npreset = "B"\n')
    p = subprocess.run([sys.executable, "-m", "formation.cli", "stability", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=60)
    assert "event-triggered" not in p.stdout


def test_robot_brain_lockstep_waits_for_error_or_hold_and_rejects_unexpected_holds():
    from agents.robot import RobotBrain
    base = {"topology": {"edges": ["2->1"]}, "trajectory": {"robots": 2}}
    ev = scenario.build(resolved({**base, "communication": {"trigger": "event", "event_c0": 1.0}}))
    b = RobotBrain(ev, 0, realtime=False)
    out, why = b.on_pose(0, [0.0, 0.0, 0.0], True)
    assert why is None and [o[0] for o in out] == ["error"]              # frame 0 always publishes
    assert b.waiting_for() == [1]                                         # waits for robot 2's frame 0
    out, why = b.on_error(1, 0, [0.01, 0.0, 0.0, 0.0], 69)
    assert why is None and [o[0] for o in out] == ["cmd"]
    out, why = b.on_pose(1, [0.0, 0.0, 0.0], True)
    assert [o[0] for o in out] == ["hold"]                                # below c0 = 1: a marker
    out, why = b.on_error(1, 1, None, 18)                                 # robot 2 sent nothing new either
    assert why is None and [o[0] for o in out] == ["cmd"]
    assert b.held[1].tolist() == [0.01, 0.0, 0.0, 0.0]                    # still holds xi_2(0)
    assert (b.link_msgs[1], b.hold_msgs[1], b.hold_bytes[1]) == (1, 1, 18)
    # periodic sharing, or realtime: a hold marker is counted as bad input and dropped
    for sc, rt in ((scenario.build(resolved(base)), False), (ev, True)):
        b = RobotBrain(sc, 0, realtime=rt)
        b.on_pose(0, [0.0, 0.0, 0.0], True)
        assert b.on_error(1, 0, None, 18) == ([], "unexpected hold")


def test_foxglove_link_schedule_follows_the_event_trigger():
    """The /links channel of run.mcap and the live view: with the event trigger, the per-frame deliveries
    recomputed from the recorded errors add up to the reference's per-link counts."""
    pytest.importorskip("foxglove")
    from formation import foxglove_view
    cfg = resolved({"experiment": {"duration": 4.0, "seed": 5}, "topology": {"preset": "E"},
                    "initial": [{"robot": 2, "offset": [0.05, -0.05, 0.2]}],
                    "communication": {"trigger": "event", "event_c0": 0.003, "delay_frames": 2, "loss": 0.2}})
    sc = scenario.build(cfg)
    rec = simulation.simulate(sc)
    msgs, nbytes = foxglove_view.link_schedule(sc, None, rec.xi)
    assert msgs.sum(axis=0).tolist() == rec.link_msgs.tolist()
    assert nbytes.sum(axis=0).tolist() == rec.link_bytes.tolist()
    assert 0 < msgs.sum() < 0.5 * sc.frames * len(sc.receivers)
    with pytest.raises(ValueError):
        foxglove_view.link_schedule(sc)
