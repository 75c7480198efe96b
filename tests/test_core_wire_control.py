"""The control plane's strict decoders, the bounded inbox and the bounds of config and perturbations."""
from __future__ import annotations

import math

import msgpack
import pytest

from conftest import resolved
from formation import config, node, scenario, wire
from formation.config import ConfigError
from formation.tracker.lab import perturbations_from

IDENT = {"role": "agent", "id": 2, "pid": 123, "host": "h"}


def test_run_messages_round_trip_and_reject_junk():
    cfg = resolved()
    assert wire.decode_run(wire.encode_prepare("abcd", cfg, "sup1")) == ("prepare", "abcd", cfg, None, "sup1")
    assert wire.decode_run(wire.encode_start("abcd")) == ("start", "abcd", None, None, None)
    assert wire.decode_run(wire.encode_end("abcd")).op == "end"
    assert wire.decode_history_request(wire.encode_history_request("r1", 3, 9, "cmd")) == ("r1", 3, 9, "cmd")
    assert wire.decode_run(wire.encode_abort("abcd", "why")).why == "why"
    for bad in ({"r": "a", "op": "prepare"}, {"r": "a", "op": "prepare", "cfg": [1]}, {"r": 1, "op": "start"},
                {"r": "a", "op": "jump"}, {"r": "a" * 65, "op": "end"}, {"r": "a", "op": "abort", "why": 3}):
        with pytest.raises(wire.Reject):
            wire.decode_run(msgpack.packb(bad))


def test_stall_question_and_waiting_answer():
    msg = wire.decode_run(wire.encode_stall("abcd", 130))
    assert msg == ("stall", "abcd", None, None, None) and msg.k == 130
    assert wire.decode_run(wire.encode_start("abcd")).k is None
    for bad in ({"r": "a", "op": "stall"}, {"r": "a", "op": "stall", "k": -1}, {"r": "a", "op": "stall", "k": 1.0}):
        with pytest.raises(wire.Reject):
            wire.decode_run(msgpack.packb(bad))
    ans = wire.decode_stats(wire.encode_stats("r1", "waiting", IDENT, k=130, on=[1, 3]), "f/stats/agent/2")
    assert (ans["op"], ans["k"], ans["on"]) == ("waiting", 130, [1, 3])
    for fields in ({"k": 130}, {"on": [1]}, {"k": 130, "on": [-1]}, {"k": "x", "on": []}):
        with pytest.raises(wire.Reject):
            wire.decode_stats(msgpack.packb({"r": "r1", "op": "waiting", **IDENT, **fields}))
    done = wire.decode_stats(wire.encode_stats("r1", "done", dict(IDENT, role="tracker", id=0),
                                               waiting_robots={"1": [3], "2": []}))
    assert done["waiting_robots"] == {"1": [3], "2": []}
    with pytest.raises(wire.Reject):
        wire.decode_stats(msgpack.packb({"r": "r1", "op": "done", **dict(IDENT, role="tracker", id=0),
                                         "waiting_robots": {"1": ["x"]}}))


def test_perturb_decoder_rejects_unhashable_seq():
    assert wire.decode_perturb(wire.encode_perturb("r1", "s1", [{"t": 0.0}])) == ("r1", "s1", [{"t": 0.0}])
    for bad in ({"r": "r1", "op": "perturb", "seq": [1], "list": []},
                {"r": "r1", "op": "perturb", "seq": "s", "list": "x"},
                {"r": "r1", "op": "perturb", "seq": "s", "list": [1]}):
        with pytest.raises(wire.Reject):
            wire.decode_perturb(msgpack.packb(bad))


def test_stats_decoder_checks_every_field():
    msg = wire.decode_stats(wire.encode_stats("r1", "stats", IDENT, published_msgs=3, lat_err_ms=[0.5, 1],
                                              rejected={"stale": 2}, links=[[1, 4, 400]]),
                            key="formation/f/stats/agent/2")
    assert msg["published_msgs"] == 3 and msg["links"] == [[1, 4, 400]] and msg["role"] == "agent"
    base = {"r": "r1", "op": "done", "role": "tracker", "id": 0, "pid": 1, "host": "h"}
    for field, value in (("lat_cmd_ms", "oops"), ("lat_cmd_ms", [math.nan]), ("frames_done", -1),
                         ("rejected", {"x": "y"}), ("perturbations_applied", [{"frame": 1}])):
        with pytest.raises(wire.Reject, match=f"bad {field}"):
            wire.decode_stats(msgpack.packb({**base, field: value}))
    for bad in ({**base, "role": [1]}, {**base, "id": 7}, {**base, "role": "agent", "id": 0}, {**base, "op": "x"}):
        with pytest.raises(wire.Reject):
            wire.decode_stats(msgpack.packb(bad))
    with pytest.raises(wire.Reject, match="wrong sender"):
        wire.decode_stats(msgpack.packb(base), key="formation/f/stats/agent/1")
    with pytest.raises(ValueError, match="unknown field"):
        wire.encode_stats("r1", "ready", IDENT, surprise=1)


def test_liveliness_keys_name_participants_or_nothing():
    assert wire.participant_of_key("formation/f/alive/agent/3") == ("agent", 3)
    assert wire.participant_of_key("formation/f/alive/tracker/0") == ("tracker", 0)
    assert wire.participant_of_key("formation/f/alive/supervisor/0001abc") == ("supervisor", "0001abc")
    for bad in ("formation/f/alive/agent/\u00b2", "formation/f/alive/agent/0", "formation/f/alive/robot/1",
                "formation/f/alive/tracker/1", "formation/f/alive/agent/99999999", "alive"):
        assert wire.participant_of_key(bad) is None, bad


def test_data_frames_are_bounded_by_the_run():
    payload = wire.encode_pose("r1", 2 ** 62, 1, (0.0, 0.0, 0.0), True, 0.0)
    assert wire.decode_pose(payload, "r1", 1)[0] == 2 ** 62          # unbounded when no run length is given
    with pytest.raises(wire.Reject, match="beyond the run"):
        wire.decode_pose(payload, "r1", 1, frames=120)
    assert wire.decode_config_reply(wire.encode_config_reply("", None)) is None
    assert wire.decode_config_reply(wire.encode_config_reply("r1", {"a": 1})) == ("r1", {"a": 1})
    with pytest.raises(wire.Reject):
        wire.decode_pose(b"\x00" * (wire.DATA_MAX + 1), "r1", 1)


def test_config_rejects_perturbations_after_the_run_and_absurd_offsets():
    with pytest.raises(ConfigError, match=r"^perturbation\.t: 1e\+308 s"):
        resolved({"experiment": {"duration": 2.0}, "perturbation": [{"t": 1e308, "robot": 1, "offset": [0, 0, 0]}]})
    with pytest.raises(ConfigError, match=r"initial\[0\]\.offset\[0\]"):
        resolved({"initial": [{"robot": 1, "offset": [1e300, 0, 0]}]})
    sc = scenario.build(resolved({"experiment": {"duration": 2.0}}))
    with pytest.raises(ValueError, match="after the run ends"):
        perturbations_from([{"t": 1e308, "robot": 1, "offset": [0.0, 0.1, 0.0]}], sc)
    with pytest.raises(ValueError, match=r"perturbation\[0\]\.offset\[0\]: 1e\+306 is beyond 10000"):
        perturbations_from([{"t": 0.5, "robot": 1, "offset": [1e306, 0.1, 0.0]}], sc)
    assert config.MAX_POSITION == 1e4


class _Bytes:
    def __init__(self, b):
        self.b = b

    def __len__(self):
        return len(self.b)

    def to_bytes(self):
        return self.b


class _Sample:
    def __init__(self, key, payload):
        self.key_expr = key
        self.payload = _Bytes(payload)


class _Session:
    """Stands in for a Zenoh session: keeps the subscriber callback so the test can call it."""

    def declare_subscriber(self, key, cb):
        self.cb = cb
        return None


def test_fifo_subscription_is_bounded_and_a_flood_of_junk_never_queues():
    inbox, s = node.Inbox(), _Session()
    inbox.subscribe(s, "k", "run", decode=lambda _k, b: wire.decode_run(b), bound=3)
    for _ in range(1000):
        s.cb(_Sample("k", b"junk"))
    for n in range(5):
        s.cb(_Sample("k", wire.encode_end(f"r{n}")))
    got = []
    while (ev := inbox.get(0)) is not None:
        got.append(ev[2].run)
    assert got == ["r0", "r1", "r2"]
    assert inbox.take_dropped() == {"malformed": 1000, "overflow": 2}
    assert inbox.q.qsize() == 0


def _pose_decoder(_key, payload):
    k, p, ok, ts = wire.decode_pose(payload, "r1", 1, 100)
    return k, k


def test_handled_subscription_runs_the_handler_under_the_state_lock_and_counts_what_it_drops():
    """The data plane's direct handling: checked like a queued message, handled at once under the
    state lock, nothing queued for the main thread; junk and a failing handler are counted."""
    inbox, s = node.Inbox(), _Session()
    seen = []

    def handler(key, value):
        assert inbox.lock.locked()                        # the main thread is kept out meanwhile
        if value == 13:
            raise RuntimeError("boom")
        seen.append((key, value))
    inbox.handle(s, "k", handler, cap=wire.DATA_MAX, decode=lambda k, b: _pose_decoder(k, b)[0], keyed=True)
    pose = lambda k: wire.encode_pose("r1", k, 1, (0.0, 0.0, 0.0), True, 0.0)  # noqa: E731
    s.cb(_Sample("formation/f/robot/1/pose", pose(12)))
    s.cb(_Sample("formation/f/robot/1/pose", pose(13)))   # the handler raises: counted, not raised
    s.cb(_Sample("formation/f/robot/1/pose", pose(2 ** 62)))
    s.cb(_Sample("formation/f/robot/1/pose", b"junk"))
    s.cb(_Sample("formation/f/robot/1/pose", b"\x00" * 2000))
    s.cb(_Sample("formation/f/robot/1/pose", wire.encode_pose("r1", 14, 1, (0.0, float("nan"), 0.0), True, 0.0)))
    s.cb(_Sample("formation/f/robot/1/pose", pose(15)))
    assert seen == [("formation/f/robot/1/pose", 12), ("formation/f/robot/1/pose", 15)]
    assert inbox.take_dropped() == {"handler RuntimeError": 1, "beyond the run": 1, "malformed": 1,
                                    "oversized": 1, "non-finite p": 1}
    assert inbox.get(0) is None and not inbox.lock.locked()


def test_fast_number_checks_keep_every_rejection_reason():
    """wire._floats / _bools check in C first; what the fast path cannot accept gets the loop's verdict."""
    ok = {"x": [1.0, 2, -3.5]}
    assert wire._floats(ok, "x", 3) == [1.0, 2, -3.5]
    assert wire._floats({"x": [1e308, 1e308]}, "x", 2) == [1e308, 1e308]     # finite; only the sum overflows
    for bad, why in (([1.0, float("inf")], "non-finite x"), ([float("nan")], "non-finite x"),
                     ([float("inf"), float("-inf")], "non-finite x"), ([True, 1.0], "bad x"),
                     (["1.0", 2.0], "bad x"), ([None], "bad x"), ([1.0], "bad x")):
        with pytest.raises(wire.Reject, match=why):
            wire._floats({"x": bad}, "x", 2 if why == "bad x" and bad == [1.0] else len(bad))
    assert wire._bools({"b": [True, False]}, "b", 2) == [True, False]
    for bad in ([True, 1], [0, 1], [True]):
        with pytest.raises(wire.Reject, match="bad b"):
            wire._bools({"b": bad}, "b", 2)
