"""The ROS 2 bridge against stand-in ROS 2 robots built on an independent library.

Bytes: our CDR decodes with rosbags' Jazzy type store to the values sent (and rosbags' encoding
equals ours byte for byte); keys, attachments and liveliness tokens match the Jazzy formats, as
zenoh-ros2-sdk (an independent rmw_zenoh implementation) builds them.
End to end: 4 stand-ins (tests/ros2_robot.py, each its own process), the bridge, 4 agents and the
supervisor, realtime 20 s, topology B, against the same run with the simulated lab.
Safety: zero Twists on abort and on SIGKILL of the bridge within 0.5 s; a robot whose poses stop
is reported missing and not driven.
"""
from __future__ import annotations

import json
import math
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from formation import config, launch, ros2_wire, scenario, wire

from runtime_helpers import ROOT, formation_cmd, summary, write_config

rosbags = pytest.importorskip("rosbags.typesys", reason="rosbags not installed (pip install -e '.[test]')")
pytest.importorskip("zenoh_ros2_sdk", reason="zenoh-ros2-sdk not installed (pip install -e '.[test]')")
from rosbags.typesys import Stores, get_typestore  # noqa: E402

STANDIN = ROOT / "tests" / "ros2_robot.py"
JAZZY = get_typestore(Stores.ROS2_JAZZY)


# ---------------------------------------------------------------- bytes
@pytest.mark.parametrize("v,w", [(0.0, 0.0), (0.09, -1.25), (-0.129, 3.5e-7), (1e300, -1e-300)])
def test_twist_decodes_with_rosbags_to_the_values_sent(v, w):
    b = ros2_wire.encode_twist(v, w)
    assert len(b) == 52
    msg = JAZZY.deserialize_cdr(b, "geometry_msgs/msg/Twist")
    assert (msg.linear.x, msg.linear.y, msg.linear.z) == (v, 0.0, 0.0)
    assert (msg.angular.x, msg.angular.y, msg.angular.z) == (0.0, 0.0, w)
    assert bytes(JAZZY.serialize_cdr(msg, "geometry_msgs/msg/Twist")) == b


@pytest.mark.parametrize("stamp,x,y,th,frame", [(1765700000.123456789, 0.25, -0.5, 2.0, "world"),
                                                 (0.0, 0.0, 0.0, 0.0, ""), (12.5, -3.0, 4.0, -3.1, "map_long_name")])
def test_pose_stamped_decodes_with_rosbags_and_back(stamp, x, y, th, frame):
    b = ros2_wire.encode_pose_stamped(stamp, x, y, th, frame)
    msg = JAZZY.deserialize_cdr(b, "geometry_msgs/msg/PoseStamped")
    assert msg.header.frame_id == frame
    assert msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 == pytest.approx(stamp, abs=1e-9)
    assert (msg.pose.position.x, msg.pose.position.y, msg.pose.position.z) == (x, y, 0.0)
    o = msg.pose.orientation
    assert math.atan2(2 * o.w * o.z, 1 - 2 * o.z * o.z) == pytest.approx(th, abs=1e-12)
    again = bytes(JAZZY.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))
    assert again == b
    t, x2, y2, th2 = ros2_wire.decode_pose_stamped(again)
    assert (x2, y2) == (x, y) and th2 == pytest.approx(th, abs=1e-12) and t == pytest.approx(stamp, abs=1e-9)
    if frame == "world":
        assert len(b) == 84


def test_odometry_both_ways_with_rosbags():
    b = ros2_wire.encode_odometry(100.5, 1.0, -2.0, 0.7, v=0.08, omega=-0.3)
    msg = JAZZY.deserialize_cdr(b, "nav_msgs/msg/Odometry")
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
    assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == (1.0, -2.0)
    assert (msg.twist.twist.linear.x, msg.twist.twist.angular.z) == (0.08, -0.3)
    # an Odometry built by rosbags with a rotated quaternion and covariances decodes to its heading
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(-1.2), math.cos(-1.2)
    msg.pose.covariance = np.arange(36.0)
    t, x, y, th = ros2_wire.decode_odometry(bytes(JAZZY.serialize_cdr(msg, "nav_msgs/msg/Odometry")))
    assert (t, x, y) == (100.5, 1.0, -2.0) and th == pytest.approx(-2.4, abs=1e-12)


def test_type_hashes_are_rosbags_jazzy_hashes():
    for t in (ros2_wire.TWIST, ros2_wire.POSE_STAMPED, ros2_wire.ODOMETRY):
        assert t.hash == JAZZY.hash_rihs01(t.name)
        pkg, _msg, name = t.name.split("/")
        assert t.dds == f"{pkg}::msg::dds_::{name}_"


def test_keys_attachments_tokens_match_the_independent_sdk():
    from zenoh_ros2_sdk.attachment import Attachment
    from zenoh_ros2_sdk.entity import EndpointEntity, EntityKind, NodeEntity
    from zenoh_ros2_sdk.keyexpr import endpoint_liveliness_keyexpr, node_liveliness_keyexpr, topic_keyexpr
    from zenoh_ros2_sdk.qos import QosProfile

    key = ros2_wire.topic_key(0, "/robot1/cmd_vel", ros2_wire.TWIST)
    assert key == ("0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/"
                   "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a")
    assert key == topic_keyexpr(0, "/robot1/cmd_vel", ros2_wire.TWIST.dds, ros2_wire.TWIST.hash)
    assert ros2_wire.topic_key(42, "/a/b/", ros2_wire.POSE_STAMPED).startswith("42/a/b/geometry_msgs")

    gid = bytes(range(16))
    att = ros2_wire.attachment(7, 1_765_700_000_123_456_789, gid)
    assert len(att) == 33 and att[16] == 16 and att[17:] == gid
    assert struct.unpack_from("<qq", att) == (7, 1_765_700_000_123_456_789)
    other = Attachment.from_bytes(att)
    assert (other.sequence_id, other.timestamp_ns, other.gid) == (7, 1_765_700_000_123_456_789, gid)
    assert ros2_wire.parse_attachment(att) == (7, 1_765_700_000_123_456_789, gid)
    for bad in (None, att[:-1], att + b"\0", att[:16] + b"\x0f" + att[17:]):
        with pytest.raises(wire.Reject):
            ros2_wire.parse_attachment(bad)

    zid = "aac3178e146ba6f1fc6e6a4085e77f21"
    nd = NodeEntity(domain_id=3, session_id=zid, node_id=0, node_name="formation_bridge", namespace="/")
    assert ros2_wire.node_token(3, zid, 0, "/", "formation_bridge") == node_liveliness_keyexpr(nd) == \
        f"@ros2_lv/3/{zid}/0/0/NN/%/%/formation_bridge"
    qos = QosProfile(history_depth=10).encode()
    assert qos == ros2_wire.QOS_DEFAULT_10 == "::,10:,:,:,,"
    for kind, ek, topic, t in (("MP", EntityKind.PUBLISHER, "/robot2/cmd_vel", ros2_wire.TWIST),
                               ("MS", EntityKind.SUBSCRIPTION, "/robot2/pose", ros2_wire.POSE_STAMPED)):
        ep = EndpointEntity(node=nd, entity_id=5, kind=ek, name=topic, dds_type_name=t.dds, type_hash=t.hash, qos=qos)
        ours = ros2_wire.endpoint_token(3, zid, 0, 5, kind, "/", "formation_bridge", topic, t)
        assert ours == endpoint_liveliness_keyexpr(ep)
        assert ours == f"@ros2_lv/3/{zid}/0/5/{kind}/%/%/formation_bridge/{topic.replace('/', '%')}/{t.dds}/{t.hash}/{qos}"


@pytest.mark.parametrize("payload,why", [
    (b"", "malformed"), (b"\x00\x01\x00\x00" + b"\x00" * 10, "malformed"), (b"\x01\x02\x00\x00" + b"\x00" * 80, "not CDR"),
    (b"\x00" * 5000, "oversized"),
])
def test_bad_pose_payloads_are_rejected(payload, why):
    with pytest.raises(wire.Reject, match=why):
        ros2_wire.decode_pose_stamped(payload)


def test_bad_pose_values_are_rejected():
    good = ros2_wire.encode_pose_stamped(5.0, 1.0, 2.0, 0.5)
    nan = good[:-56] + struct.pack("<7d", math.nan, 0, 0, 0, 0, 0, 1)
    zero_q = good[:-56] + struct.pack("<7d", 1, 2, 0, 0, 0, 0, 0)
    long_str = good[:12] + struct.pack("<I", 10_000) + good[16:]
    for bad, why in ((nan, "non-finite"), (zero_q, "zero quaternion"), (long_str, "bad string"),
                     (good + b"\0" * 8, "trailing"), (good[:-1], "malformed")):
        with pytest.raises(wire.Reject, match=why):
            ros2_wire.decode_pose_stamped(bad)


def test_topic_templates_validated():
    assert ros2_wire.topic_name("/robot{i}/cmd_vel", 3) == "/robot3/cmd_vel"
    assert ros2_wire.topic_name("tb{i}/odom", 1) == "/tb1/odom"
    for bad in ("/cmd_vel", "/robot{j}/cmd_vel", "/robot{i}//cmd_vel", "/robot {i}/x", "/{i}/x"):
        with pytest.raises(ValueError):
            ros2_wire.check_topic_template(bad)


def test_config_ros2_source_rules():
    cfg = config.resolve({"arena": {"source": "ros2"}, "experiment": {"mode": "realtime"}})
    assert cfg["arena"]["source"] == "ros2"
    assert config.resolve({})["arena"]["source"] == "sim"
    for raw, msg in (({"arena": {"source": "ros2"}}, "realtime"), ({"arena": {"source": "gazebo"}}, "sim"),
                     ({"arena": {"source": "ros2"}, "experiment": {"mode": "realtime"},
                       "perturbation": [{"t": 1.0, "robot": 1, "offset": [0, 0, 0]}]}, "picked up")):
        with pytest.raises(config.ConfigError, match=msg):
            config.resolve(raw)


@pytest.mark.parametrize("argv,msg", [(["--ros-domain", "233"], "--ros-domain must be 0..232"),
                                      (["--cmd-topic", "/cmd_vel"], "--cmd-topic: topic template"),
                                      (["--pose-topic", "/r{i}/x y"], "--pose-topic: topic template")])
def test_bridge_flags_refused_in_one_line(argv, msg):
    from runtime_helpers import run_cli
    p = run_cli("bridge", "--connect", "tcp/127.0.0.1:1", *argv, timeout=30, check=False)
    assert p.returncode != 0 and msg in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_gate_frames_from_stamps():
    from formation.bridge.gate import Gate
    dt = 1 / 30
    g = Gate(2, dt, 10, t0_wall=1000.0, t0_mono=50.0)
    assert g.pose(0, 1000.0 + 0.4 * dt, 1000.1, 50.1) == (0, None)          # rounds to frame 0
    assert g.pose(0, 1000.0 + 0.45 * dt, 1000.1, 50.1) == (None, "stale pose")   # same frame, < dt/2 later
    assert g.pose(0, 1000.0 + 1.4 * dt, 1000.1, 50.1) == (1, None)
    assert g.pose(0, 1000.0 + 1.45 * dt + 0.5 * dt, 1000.1, 50.1) == (2, None)   # rounds to 1: takes the next
    assert g.pose(1, 1000.0 - dt, 1000.1, 50.1) == (None, None)              # before frame 0: outside
    assert g.pose(1, 1000.0 + 10 * dt, 1000.5, 50.1) == (None, None)         # after the last frame
    assert g.pose(1, 1002.0, 1000.5, 50.1) == (None, "future")
    assert g.outside == 2 and g.poses_in == [3, 0]
    assert g.missing_poses() == {"1": 7, "2": 10}


def test_gate_commands_missing_and_watchdog():
    from formation.bridge.gate import COMMAND_TIMEOUT, POSE_TIMEOUT, Gate
    dt = 0.1
    g = Gate(2, dt, 100, t0_wall=0.0, t0_mono=0.0)
    assert g.command(0, 0, 0.1, 0.0, 0.01) == "stale command"                # no pose of frame 0 yet
    g.pose(0, 0.0, 0.0, 0.0)
    g.pose(1, 0.0, 0.0, 0.0)
    assert g.command(0, 0, 0.1, 0.2, 0.01) is None
    assert g.command(0, 0, 0.1, 0.2, 0.02) == "stale command"                # a repeat
    assert g.check(0.2) == []
    # both keep their poses; robot 2 gets no command (it never moved: no watchdog stop)
    for k in range(1, 6):
        g.pose(0, k * dt, k * dt, k * dt)
        g.pose(1, k * dt, k * dt, k * dt)
    assert g.check(COMMAND_TIMEOUT + 0.05) == [0]                             # robot 1: moving, commands stale
    assert g.stops == {"missing": 0, "watchdog": 1} and g.check(0.56) == []
    assert g.check(0.5 + POSE_TIMEOUT + 0.01) == [0, 1]                       # then no pose from either
    assert g.missing == [True, True] and g.stops["missing"] == 2
    assert g.check(0.5 + POSE_TIMEOUT + 0.2) == []                            # reported once
    assert "robot 2" in g.events[-1]["event"] and "missing" in g.events[-1]["event"]
    assert g.command(0, 5, 0.1, 0.0, 1.2) == "robot missing"                  # missing: not driven
    g.pose(0, 1.2, 1.2, 1.2)                                                  # ... until a pose comes back
    assert g.missing == [False, True] and "robot 1: poses back at frame 12" == g.events[-1]["event"]
    assert g.command(0, 12, 0.1, 0.0, 1.2) is None


# ---------------------------------------------------------------- live helpers
CONFIG = """
[experiment]
name = "ros2-{fleet}"
duration = {duration}
mode = "realtime"
fleet = "{fleet}"

[arena]
source = "{source}"

[topology]
preset = "B"

[[initial]]
robot = 1
offset = [-0.15, 0.0, 0.0]

[[initial]]
robot = 3
offset = [0.0, 0.1, 0.3]
"""


def _config(tmp, fleet, source, duration):
    return write_config(tmp / f"{fleet}-{source}.toml", CONFIG.format(fleet=fleet, source=source, duration=duration))


class RosLab:
    """A router, m stand-in ROS 2 robots (own processes), the bridge and m agents."""

    def __init__(self, tmp: Path, fleet: str, cfg_path, domain=7, extra=None, tracker=False, bridge_args=(),
                 keys=None):
        """``keys``: a folder from ``formation keys``: the router enforces mutual TLS and access control,
        every role speaks as its identity, each stand-in as ``ros2-robot-<i>`` through the session
        config ``formation ros2-session`` writes for it (``--session-config``)."""
        self.tmp, self.fleet, self.domain = tmp, fleet, domain
        sc = scenario.build(config.load(cfg_path))
        self.m = sc.m
        self.port = launch.free_port()
        self.endpoint = f"{'tls' if keys else 'tcp'}/127.0.0.1:{self.port}"
        self.keys = ["--keys", str(keys)] if keys else []
        self.logs = tmp / f"logs-{fleet}"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs = {}
        self._spawn("router", formation_cmd("router", "--listen", self.endpoint, *self.keys))
        launch.wait_port(self.port, 10, self.procs["router"])
        self.twist_logs = {}
        for i in range(1, self.m + 1):
            log = self.logs / f"twists{i}.jsonl"
            self.twist_logs[i] = log
            x, y, th = sc.pose0[i - 1]
            session = []
            if keys:
                conf = self.logs / f"ros2-robot-{i}.json5"
                subprocess.run(formation_cmd("ros2-session", "--keys", keys, "--robot", i, "--connect", self.endpoint,
                                             "--out", conf), check=True, capture_output=True, timeout=60, cwd=ROOT)
                session = ["--session-config", str(conf)]
            self._spawn(f"robot{i}", [sys.executable, str(STANDIN), "--router", f"127.0.0.1:{self.port}",
                                      "--domain", str(domain), "--robot", str(i), "--pose", repr(float(x)),
                                      repr(float(y)), repr(float(th)), "--log", str(log), *session,
                                      *((extra or {}).get(i, []))])
        self.wait_up()
        self._spawn("bridge", formation_cmd("bridge", "--connect", self.endpoint, "--fleet", fleet,
                                            "--ros-domain", domain, *bridge_args, *self.keys))
        if tracker:                                  # the simulated lab too, on the same fleet
            self._spawn("tracker", formation_cmd("tracker", "--connect", self.endpoint, "--fleet", fleet, *self.keys))
        for i in range(1, self.m + 1):
            self._spawn(f"agent{i}", formation_cmd("agent", "--id", i, "--connect", self.endpoint, "--fleet", fleet,
                                                   *self.keys))

    def wait_up(self, timeout=30):
        """Until every stand-in says it is up (its session open, its endpoints declared)."""
        t_end = time.monotonic() + timeout
        for i in range(1, self.m + 1):
            log = self.logs / f"robot{i}.log"
            while b": up" not in log.read_bytes():
                if self.procs[f"robot{i}"].poll() is not None or time.monotonic() > t_end:
                    raise AssertionError(f"stand-in robot {i} did not come up:\n{log.read_text()}")
                time.sleep(0.05)

    def _spawn(self, name, cmd):
        with open(self.logs / f"{name}.log", "wb") as log:
            self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                                cwd=ROOT)

    def supervisor(self, cfg, out, timeout=120):
        return subprocess.run(formation_cmd("supervisor", "--config", cfg, "--out", out, "--connect", self.endpoint,
                                            "--wait", 30, *self.keys), capture_output=True, text=True, timeout=timeout,
                              cwd=ROOT)

    def supervisor_async(self, cfg, out):
        return subprocess.Popen(formation_cmd("supervisor", "--config", cfg, "--out", out, "--connect", self.endpoint,
                                              "--wait", 30, *self.keys), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, cwd=ROOT)

    def twists(self, i):
        """Every Twist robot i received: list of dicts (t, v, w, seq), and its summary if it exited."""
        rows, summ = [], None
        for line in self.twist_logs[i].read_text().splitlines():
            d = json.loads(line)
            if "summary" in d:
                summ = d["summary"]
            else:
                rows.append(d)
        return rows, summ

    def wait_moving(self, timeout=30):
        """Until every robot has received a non-zero Twist."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if all(any(r["v"] or r["w"] for r in self.twists(i)[0]) for i in range(1, self.m + 1)):
                return
            time.sleep(0.1)
        raise AssertionError("the robots were never driven")

    def stop(self):
        for name in reversed(list(self.procs)):
            p = self.procs[name]
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        t_end = time.monotonic() + 15
        for p in self.procs.values():
            try:
                p.wait(max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture
def roslab(tmp_path):
    labs = []

    def make(fleet, cfg, **kw):
        lab = RosLab(tmp_path, fleet, cfg, **kw)
        labs.append(lab)
        return lab
    yield make
    for lab in labs:
        lab.stop()


def _first_zero_after(rows, t):
    z = [r["t"] for r in rows if r["t"] >= t and r["v"] == 0.0 and r["w"] == 0.0]
    return min(z) - t if z else None


# ---------------------------------------------------------------- end to end
def test_e2e_four_ros2_robots_match_the_simulated_lab(tmp_path, roslab):
    """Bridge and tracker both up on one fleet: each takes only its own runs (same agents)."""
    cfg = _config(tmp_path, "ros2e2e", "ros2", 20.0)
    lab = roslab("ros2e2e", cfg, tracker=True)
    p = lab.supervisor(cfg, tmp_path / "ros2")
    assert p.returncode == 0, p.stdout + p.stderr
    # the same run on the simulated lab, with the same processes
    sim_cfg = _config(tmp_path, "ros2e2e", "sim", 20.0)
    t_sim = time.time()
    q = lab.supervisor(sim_cfg, tmp_path / "sim")
    t_sim_end = time.time()
    assert q.returncode == 0, q.stdout + q.stderr
    s = summary(tmp_path / "ros2")
    assert s["error"] is None and s["mode"] == "realtime"
    assert s["truth"].startswith("none")
    b = s["bridge"]
    assert b["distro"] == "jazzy" and b["pose_topics"][0] == "/robot1/pose"
    frames = s["frames"]
    assert frames == 600
    # nearly every frame had a pose and a command for every robot (a few may fall to scheduling)
    assert min(b["poses_in"]) >= 0.97 * frames and min(b["twists_out"]) >= 0.97 * frames, b
    assert sum(s["missing_frames"].values()) <= 0.03 * 4 * frames
    lab.stop()
    rec = np.load(tmp_path / "ros2" / "record.npz")
    assert np.isnan(rec["pose_true"]).all()          # there is no truth, and none is made up
    for i in range(1, 5):
        rows, summ = lab.twists(i)
        assert summ is not None and summ["bad_attachment"] == 0
        moving = [r for r in rows if r["v"] or r["w"]]
        assert len(moving) >= 0.97 * frames, (i, len(moving))
        seqs = [r["seq"] for r in rows]
        assert seqs == sorted(seqs)                   # rmw_zenoh sequence numbers, in order
        cmd = rec["cmd"][:, i - 1]
        ok = ~np.isnan(cmd[:, 0])
        # the Twists the robot got are the commands the agent sent, to the bit
        got = {(r["v"], r["w"]) for r in moving}
        assert sum((float(v), float(w)) in got for v, w in cmd[ok]) >= 0.97 * ok.sum()
        assert rows[-1]["v"] == 0.0 and rows[-1]["w"] == 0.0        # stopped at the end
        assert not [r for r in rows if t_sim < r["t"] < t_sim_end]     # the bridge sat out the sim run
    ref = summary(tmp_path / "sim")
    assert ref["truth"] == "simulated lab" and ref["bridge"] is None and ref["error"] is None
    assert s["processes"][0]["role"] == "bridge" and ref["processes"][0]["role"] == "tracker"
    print(f"P_total ros2 {s['P_total']:.4f} sim {ref['P_total']:.4f}")
    assert s["P_total"] == pytest.approx(ref["P_total"], rel=0.10)


# ---------------------------------------------------------------- safety
def test_abort_stops_every_robot_within_half_a_second(tmp_path, roslab):
    cfg = _config(tmp_path, "ros2ab", "ros2", 30.0)
    lab = roslab("ros2ab", cfg)
    sup = lab.supervisor_async(cfg, tmp_path / "ab")
    try:
        lab.wait_moving()
        time.sleep(1.0)
        t_abort = time.time()
        sup.send_signal(signal.SIGINT)                # the supervisor aborts the run
        sup.wait(30)
    finally:
        if sup.poll() is None:
            sup.kill()
    time.sleep(0.8)
    for i in range(1, 5):
        rows, _ = lab.twists(i)
        dt = _first_zero_after(rows, t_abort)
        print(f"abort: robot {i} zero Twist after {dt if dt is None else round(dt * 1000, 1)} ms")
        assert dt is not None and dt <= 0.5, (i, dt)
        after = [r for r in rows if r["t"] > t_abort + dt]
        assert not any(r["v"] or r["w"] for r in after), (i, after[:3])
    s = summary(tmp_path / "ab")
    assert s["error"] and "interrupted" in s["error"]


def kill_bridge_and_check_zero(lab, sup, sig, label):
    """Once the robots move, send the bridge ``sig``: every stand-in gets a zero Twist within 0.5 s of
    it and nothing moves it afterwards. The supervisor is stopped at the end, whatever happened."""
    try:
        lab.wait_moving()
        time.sleep(1.0)
        t_kill = time.time()
        lab.procs["bridge"].send_signal(sig)     # SIGKILL: nothing in the bridge runs, its guard must act
        lab.procs["bridge"].wait(10)
        time.sleep(1.0)
        for i in range(1, 5):
            rows, _ = lab.twists(i)
            dt = _first_zero_after(rows, t_kill)
            print(f"{label}: robot {i} zero Twist after {dt if dt is None else round(dt * 1000, 1)} ms")
            assert dt is not None and dt <= 0.5, (i, dt)
            assert not any(r["v"] or r["w"] for r in rows if r["t"] > t_kill + dt)
    finally:
        sup.send_signal(signal.SIGINT)
        try:
            sup.wait(30)
        except subprocess.TimeoutExpired:
            sup.kill()


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_killing_the_bridge_stops_every_robot_within_half_a_second(tmp_path, roslab, sig):
    fleet = f"ros2kill{int(sig)}"
    cfg = _config(tmp_path, fleet, "ros2", 30.0)
    lab = roslab(fleet, cfg)
    kill_bridge_and_check_zero(lab, lab.supervisor_async(cfg, tmp_path / "kill"), sig, sig.name)


def _junk(endpoint, domain, fleet, stop):
    """Bad input on the bridge's receivers: robot 1's pose topic and the fleet's command keys."""
    import threading

    import zenoh

    from formation import node

    def run():
        s = node.open_session(connect=[endpoint])
        pose_key = ros2_wire.topic_key(domain, "/robot1/pose", ros2_wire.POSE_STAMPED)
        att = ros2_wire.attachment(1, 0, bytes(16))
        good = ros2_wire.encode_pose_stamped(time.time(), 0.0, 0.0, 0.0)
        nan = good[:-56] + struct.pack("<7d", math.nan, 0, 0, 0, 0, 0, 1)
        junk = [(b"\x00\x01\x00\x00garbage", att), (good, None), (good, b"short"), (nan, att),
                (ros2_wire.encode_pose_stamped(time.time() + 3600, 0, 0, 0), att), (b"\x00" * 10_000, att)]
        enc = zenoh.Encoding(ros2_wire.ENCODING)
        try:
            while not stop.is_set():
                for payload, a in junk:
                    s.put(pose_key, payload, encoding=enc, attachment=a)
                s.put(wire.cmd_key(fleet, 2), b"\xc1not msgpack")
                s.put(wire.cmd_key(fleet, 9), wire.pack({"r": "x", "k": 0}))
                stop.wait(0.05)
        finally:
            s.close()
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_robot_whose_poses_stop_is_reported_missing_and_not_driven(tmp_path, roslab):
    """Also: bad input on the bridge's receivers all the while is counted and dropped."""
    import threading

    cfg = _config(tmp_path, "ros2miss", "ros2", 8.0)
    lab = roslab("ros2miss", cfg, extra={4: ["--stop-poses-after", "3"]})
    stop = threading.Event()
    junk = _junk(lab.endpoint, lab.domain, "ros2miss", stop)
    try:
        p = lab.supervisor(cfg, tmp_path / "miss")
    finally:
        stop.set()
        junk.join(10)
    assert p.returncode == 0, p.stdout + p.stderr
    s = summary(tmp_path / "miss")
    bad = s["rejected_by_process"]["bridge 0"]
    for why in ("malformed", "bad attachment", "non-finite pose", "future", "oversized"):
        assert bad.get(why, 0) >= 50, (why, bad)
    assert s["rejected_by_reason"]["wrong robot"] >= 50
    assert s["complete"] is False
    assert any("robot 4" in e["event"] and "missing" in e["event"] for e in s["events"]), s["events"]
    assert "4" in s["missing_frames"] and s["missing_frames"]["4"] >= 100
    # the others lose a frame now and then on a loaded machine, no more
    assert all(s["missing_frames"].get(str(i), 0) <= 0.05 * s["frames"] for i in (1, 2, 3)), s["missing_frames"]
    assert not any(f"robot {i}" in e["event"] for e in s["events"] for i in (1, 2, 3)), s["events"]
    assert "4" in s["bridge"]["missing_poses"] and s["bridge"]["zero_twists"]["missing"] == 1
    lab.stop()                                               # the stand-ins write their summaries
    rows, summ = lab.twists(4)
    t_stop = summ["last_pose_t"]                             # its last pose
    dt = _first_zero_after(rows, t_stop)
    # POSE_TIMEOUT (0.5 s) after its last pose, and a frame's check; slack for a loaded machine
    assert dt is not None and 0.5 <= dt <= 1.0, dt
    assert not any(r["v"] or r["w"] for r in rows if r["t"] > t_stop + dt)
    others = [lab.twists(i)[0] for i in (1, 2, 3)]
    assert all(sum(1 for r in rows_i if r["v"] or r["w"]) >= 0.9 * s["frames"] for rows_i in others)


def test_odometry_poses_drive_the_robots(tmp_path, roslab):
    """--pose-type odom: robots localised by nav_msgs/msg/Odometry on /robot{i}/odom (domain 42)."""
    cfg = _config(tmp_path, "ros2odom", "ros2", 5.0)
    lab = roslab("ros2odom", cfg, domain=42, extra={i: ["--odom"] for i in range(1, 5)},
                 bridge_args=("--pose-type", "odom", "--pose-topic", "/robot{i}/odom"))
    p = lab.supervisor(cfg, tmp_path / "odom")
    assert p.returncode == 0, p.stdout + p.stderr
    s = summary(tmp_path / "odom")
    b = s["bridge"]
    assert b["pose_type"] == "nav_msgs/msg/Odometry" and b["domain"] == 42
    assert b["pose_topics"] == [f"/robot{i}/odom" for i in range(1, 5)]
    assert min(b["poses_in"]) >= 0.95 * s["frames"] and min(b["twists_out"]) >= 0.95 * s["frames"], b
    bad = s["rejected_by_process"]["bridge 0"]                 # at most a few duplicate frames, from jitter under load
    assert set(bad) <= {"stale pose"} and sum(bad.values()) <= 0.05 * 4 * s["frames"], bad


def test_formation_run_starts_the_bridge_not_the_tracker(tmp_path):
    """`formation run` with arena.source = "ros2" and no robot on its router: every robot is missing."""
    from runtime_helpers import run_cli
    cfg = write_config(tmp_path / "run.toml", '[experiment]\nduration = 2.0\nmode = "realtime"\nfleet = "ros2run"\n'
                                              '[arena]\nsource = "ros2"\n')
    p = run_cli("run", "--config", cfg, "--out", tmp_path / "out", timeout=120, check=False)
    assert p.returncode == 0, p.stdout + p.stderr
    assert (tmp_path / "out" / "logs" / "bridge.log").exists()
    assert not (tmp_path / "out" / "logs" / "tracker.log").exists()
    s = summary(tmp_path / "out")
    assert s["processes"][0]["role"] == "bridge" and s["truth"].startswith("none")
    assert s["complete"] is False and s["bridge"]["poses_in"] == [0, 0, 0, 0]
    assert sum("missing" in e["event"] for e in s["events"]) == 4
    assert "truth: none" in p.stdout


def test_formation_run_secure_refuses_ros2_in_one_line(tmp_path):
    from runtime_helpers import run_cli
    cfg = write_config(tmp_path / "s.toml", '[experiment]\nmode = "realtime"\n[arena]\nsource = "ros2"\n')
    p = run_cli("run", "--secure", "--config", cfg, "--out", tmp_path / "out", timeout=60, check=False)
    assert p.returncode == 2 and "without identities" in p.stderr and "formation ros2-session" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr and p.stderr.strip().count("\n") == 0, p.stderr
