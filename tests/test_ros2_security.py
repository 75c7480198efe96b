"""A secured ROS 2 fleet: the bridge's and the monitor's identities, the ROS 2 robots' side, forgeries.

The router enforces mutual TLS and the access control of ``formation keys``; the bridge speaks as
``bridge``, the monitor as ``monitor`` (read-only), each stand-in ROS 2 robot (tests/ros2_robot.py,
on zenoh-ros2-sdk, no project code) as ``ros2-robot-<i>`` through the rmw_zenoh session config of
``formation ros2-session``. What is dropped is counted where it would have arrived: at a listener
that may hear everything (the router's own identity), at the stand-ins (every Twist they get is
logged) and at the bridge (every pose it rejects is counted in the run's summary).
"""
from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

from formation import launch, node, ros2_wire, security, wire

from runtime_helpers import ROOT, formation_cmd, run_cli, summary

pytest.importorskip("zenoh_ros2_sdk", reason="zenoh-ros2-sdk not installed (pip install -e '.[test]')")
from test_ros2_bridge import _config, kill_bridge_and_check_zero, roslab  # noqa: E402,F401  (roslab: the fixture)

FORGER = ROOT / "tests" / "ros2_forger.py"
MARK = (12.25, -6.5)           # the forger's Twist (tests/ros2_forger.py)


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("ros2sec") / "keys"
    run_cli("keys", "--out", d, "--robots", 4)
    return d


def _table(acl, permission):
    out = {}
    for pol in acl["policies"]:
        for rid in pol["rules"]:
            rule = next(r for r in acl["rules"] if r["id"] == rid)
            if rule["permission"] != permission or "ingress" not in rule["flows"]:
                continue
            for who in pol["subjects"]:
                for kind in rule["messages"]:
                    out.setdefault((who, kind), set()).update(rule["key_exprs"])
    return out


# ---------------------------------------------------------------- the policy
def test_policy_of_the_bridge_the_monitor_and_the_ros2_robots():
    acl = security.access_control(security.identities(2))
    allow, deny = _table(acl, "allow"), _table(acl, "deny")
    twist = f"*/**/{ros2_wire.TWIST.dds}/*"
    # the bridge: the tracker's poses and run control, Twists out, poses in; no truth, no run, no perturb
    assert allow[("bridge", "put")] == {"formation/*/robot/*/pose", "formation/*/stats/bridge/0", twist}
    assert allow[("bridge", "declare_subscriber")] == {"formation/*/run", "formation/*/robot/*/cmd",
                                                       f"*/**/{ros2_wire.POSE_STAMPED.dds}/*",
                                                       f"*/**/{ros2_wire.ODOMETRY.dds}/*"}
    assert ("bridge", "declare_queryable") not in allow and ("bridge", "query") not in allow
    # the monitor reads: it may not put, delete, reply, declare a queryable or a token, anywhere
    assert {k for (who, k) in allow if who == "monitor"} == {"declare_subscriber", "query",
                                                            "declare_liveliness_subscriber", "liveliness_query"}
    assert allow[("monitor", "query")] == {"formation/*/config"}
    # a robot's ROS 2 side: its own namespace, and never a Twist (deny wins over its namespace's allow)
    assert allow[("ros2-robot-2", "put")] == {"*/robot2/**"}
    assert deny[("ros2-robot-2", "put")] == {twist}
    assert allow[("ros2-robot-2", "liveliness_token")] == {"@ros2_lv/*/*/*/*/*/*/%robot2/**"}
    # nobody but the bridge (and a relaying router) may put a Twist
    assert {who for (who, kind), ks in allow.items() if kind == "put" and twist in ks} == {"bridge"}
    assert {who for (who, kind), ks in allow.items() if kind == "put" and "**" in ks} == {"router"}
    # the router delivers the ROS 2 graph too: '@ros2_lv' is a verbatim chunk, which '**' does not match
    deliver = next(r for r in acl["rules"] if r["id"] == "deliver")
    assert set(deliver["key_exprs"]) == {"**", "@ros2_lv/**"}


def test_keys_complete_an_old_folder_with_the_new_identities(tmp_path):
    d = tmp_path / "k"
    run_cli("keys", "--out", d, "--robots", 1)
    for name in ("bridge", "monitor", "ros2-robot-1"):          # a folder made before these existed
        os.remove(d / f"{name}.pem")
        os.remove(d / f"{name}.key")
    ca = (d / "ca.pem").read_bytes()
    p = run_cli("keys", "--out", d, "--robots", 1)
    assert "created bridge, monitor, ros2-robot-1;" in p.stdout
    assert (d / "ca.pem").read_bytes() == ca
    acl = json.loads((d / "access_control.json").read_text())
    assert {s["id"] for s in acl["subjects"]} >= {"bridge", "monitor", "ros2-robot-1", "agent-1"}


def test_ros2_session_config_for_a_robot(keys, tmp_path):
    out = tmp_path / "robot3.json5"
    p = run_cli("ros2-session", "--keys", keys, "--robot", 3, "--connect", "tcp/10.0.0.5:7447", "--out", out)
    assert f"ZENOH_SESSION_CONFIG_URI={out}" in p.stdout and "RMW_IMPLEMENTATION=rmw_zenoh_cpp" in p.stdout
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o600
    conf = json.loads(out.read_text())
    assert conf["mode"] == "client" and conf["connect"]["endpoints"] == ["tls/10.0.0.5:7447"]
    assert conf["listen"]["endpoints"] == [] and conf["scouting"]["multicast"]["enabled"] is False
    tls = conf["transport"]["link"]["tls"]
    assert tls["connect_certificate"] == str(keys / "ros2-robot-3.pem") and tls["enable_mtls"] is True
    assert tls["root_ca_certificate"] == str(keys / "ca.pem") and tls["verify_name_on_connect"] is True
    assert conf["transport"]["link"]["protocols"] == ["tls"]
    p = run_cli("ros2-session", "--keys", keys, "--robot", 2, "--connect", "tls/r:7447", "--key-dir", "/etc/robot")
    assert json.loads(p.stdout)["transport"]["link"]["tls"]["connect_private_key"] == "/etc/robot/ros2-robot-2.key"
    for argv, msg in ((["--robot", 9, "--connect", "tls/r:1"], "ros2-robot-9"),
                      (["--robot", 1, "--connect", "udp/r:1"], "only tls/HOST:PORT")):
        p = run_cli("ros2-session", "--keys", keys, *argv, check=False, timeout=30)
        assert p.returncode == 2 and msg in p.stderr and p.stderr.strip().count("\n") == 0, p.stderr


@pytest.mark.parametrize("argv", [["bridge", "--connect", "tcp/127.0.0.1:9"],
                                  ["monitor", "--once", "--connect", "tcp/127.0.0.1:9"]], ids=["bridge", "monitor"])
def test_bridge_and_monitor_refuse_missing_keys_in_one_line(tmp_path, argv):
    p = run_cli(*argv, "--keys", tmp_path / "nowhere", check=False, timeout=30)
    assert p.returncode == 2 and p.stderr.strip().count("\n") == 0 and "formation keys" in p.stderr, p.stderr


# ---------------------------------------------------------------- what reaches whom, live
def test_the_router_drops_what_an_identity_may_not_send(keys):
    """Each identity puts on the same keys and declares the same graph tokens; a listener with the router's
    identity (it may hear everything) counts what arrives from whom, in bytes. Then who may eavesdrop."""
    port = launch.free_port()
    ep = f"tls/127.0.0.1:{port}"
    router = subprocess.Popen(formation_cmd("router", "--listen", ep, "--keys", keys), cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    twist1 = ros2_wire.topic_key(0, "/robot1/cmd_vel", ros2_wire.TWIST)
    keys_put = {"twist1": twist1,
                "pose1": ros2_wire.topic_key(0, "/robot1/pose", ros2_wire.POSE_STAMPED),
                "other1": "0/robot1/battery",
                "twist2": ros2_wire.topic_key(3, "/robot2/cmd_vel", ros2_wire.TWIST),
                "fleet_pose1": wire.pose_key("t", 1), "fleet_cmd1": wire.cmd_key("t", 1),
                "fleet_run": wire.run_key("t"), "fleet_truth": "formation/t/truth"}
    names = ["bridge", "monitor", "agent-1", "tracker", "supervisor", "ros2-robot-1", "ros2-robot-2"]
    expected = {"bridge": {"twist1", "twist2", "fleet_pose1"}, "monitor": set(), "agent-1": {"fleet_cmd1"},
                "tracker": {"fleet_pose1", "fleet_truth"}, "supervisor": {"fleet_run"},
                "ros2-robot-1": {"pose1", "other1"}, "ros2-robot-2": set()}
    expected_tokens = {"bridge": {"bridge_node"}, "ros2-robot-1": {"robot1_node"}}
    sessions = []
    try:
        launch.wait_port(port, 10, router)
        listen = node.open_session(connect=[ep], keys=keys, name="router")
        sessions.append(listen)
        got, tokens = {}, set()
        subs = [listen.declare_subscriber("**", lambda s: got.setdefault(
                    (s.payload.to_bytes().decode(), str(s.key_expr)), []).append(len(s.payload.to_bytes()))),
                listen.liveliness().declare_subscriber("@ros2_lv/**", lambda s: tokens.add(str(s.key_expr)))]
        time.sleep(0.5)
        repeats = 3
        live = []
        for who in names:
            s = node.open_session(connect=[ep], keys=keys, name=who)
            sessions.append(s)
            zid = str(s.info.zid())
            lv = s.liveliness()
            live += [(who, "bridge_node", lv.declare_token(ros2_wire.node_token(0, zid, 0, "/", "formation_bridge"))),
                     (who, "robot1_node", lv.declare_token(ros2_wire.node_token(0, zid, 0, "/robot1", "robot1_driver")))]
            for _ in range(repeats):
                for key in keys_put.values():
                    s.put(key, who.encode())
        time.sleep(1.5)
        for who in names:
            arrived = {name for name, key in keys_put.items() if (who, key) in got}
            assert arrived == expected[who], (who, arrived)
            nbytes = sum(sum(got.get((who, key), [])) for key in keys_put.values())
            assert nbytes == repeats * len(who) * len(expected[who]), (who, nbytes)
            zid = str(sessions[1 + names.index(who)].info.zid())
            declared = {what for what, node_name in (("bridge_node", "formation_bridge"), ("robot1_node", "robot1_driver"))
                        if any(t.split("/")[2] == zid and t.endswith("/" + node_name) for t in tokens)}
            assert declared == expected_tokens.get(who, set()), (who, declared, tokens)
        # eavesdropping: only robot 1's own side hears its cmd_vel; the monitor hears the fleet's keys only
        heard = {}
        by_name = dict(zip(names, sessions[1:]))
        for who in ("ros2-robot-1", "ros2-robot-2", "monitor", "agent-1"):
            subs.append(by_name[who].declare_subscriber(twist1, lambda s, w=who: heard.setdefault(w, []).append(1)))
        subs.append(by_name["monitor"].declare_subscriber("formation/t/**",
                                                          lambda s: heard.setdefault("monitor fleet", []).append(1)))
        time.sleep(0.5)
        for _ in range(5):
            by_name["bridge"].put(twist1, ros2_wire.ZERO_TWIST)
            by_name["agent-1"].put(wire.cmd_key("t", 1), b"x")
        time.sleep(1.0)
        assert {w: len(v) for w, v in heard.items()} == {"ros2-robot-1": 5, "monitor fleet": 5}, heard
        node.close_quietly(*subs, *(t for _w, _what, t in live))
    finally:
        for s in sessions:
            s.close()
        router.terminate()
        try:
            router.wait(15)
        except subprocess.TimeoutExpired:
            router.kill()


# ---------------------------------------------------------------- a secured fleet, end to end
def _forge(lab, keys, names, seconds, *extra):
    return subprocess.Popen([sys.executable, str(FORGER), lab.endpoint, str(keys), ",".join(names), str(lab.domain),
                             str(lab.m), str(seconds), *map(str, extra)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT)


def _marked(rows, v=MARK[0]):
    return [r for r in rows if (r["v"], r["w"]) == (v, MARK[1])]


def test_secured_ros2_fleet_runs_and_forgeries_are_dropped(tmp_path, keys, roslab):
    """Router with mTLS and access control, stand-ins as ros2-robot-<i>, bridge, agents and supervisor with
    --keys; forgers with four valid identities that are not the bridge put Twists on every cmd_vel and poses on
    every pose topic all through the run; the monitor watches with its own identity. (P_total against the
    simulated lab is test_ros2_bridge's: the keys change no value, and a load stall of either run moves it.)"""
    fleet = "ros2sec"
    cfg = _config(tmp_path, fleet, "ros2", 20.0)
    lab = roslab(fleet, cfg, keys=keys)
    sup = lab.supervisor_async(cfg, tmp_path / "run")
    forgers = names = monitor = None
    try:
        lab.wait_moving()                              # the run has started: the robots are driven over TLS
        names = ["agent-1", "ros2-robot-1", "ros2-robot-2", "monitor"]
        forgers = _forge(lab, keys, names, 15.0, "--fleet", fleet)
        monitor = subprocess.Popen(formation_cmd("monitor", "--connect", lab.endpoint, "--fleet", fleet, "--keys",
                                                 keys, "--once", "--json", "--window", 2),
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        m_out, m_err = monitor.communicate(timeout=60)
        f_out, f_err = forgers.communicate(timeout=60)
        out, err = sup.communicate(timeout=120)
    finally:
        for p in (sup, forgers, monitor):
            if p is not None and p.poll() is None:
                p.kill()
    assert sup.returncode == 0, out + err
    assert forgers.returncode == 0, f_out + f_err
    forged = json.loads(f_out.strip().splitlines()[-1])
    # the forgers were in (valid certificates, connected to the router) and put hundreds of messages each
    assert all(forged[n]["connected"] for n in names), forged
    assert all(forged[n]["puts"] > 1000 for n in names), forged
    print(f"forged puts (dropped at the router): {forged}")

    # the monitor watched the secured fleet with its read-only identity
    assert monitor.returncode == 0, m_out + m_err
    snap = json.loads(m_out)
    rates = {k["key"]: k["msgs_per_s"] for k in snap["keys"]}
    for i in range(1, 5):
        assert rates.get(f"robot/{i}/pose", 0) > 5 and rates.get(f"robot/{i}/cmd", 0) > 5, rates
    assert {"bridge 0", "agent 1", "agent 4"} <= set(snap["alive"]), snap["alive"]
    assert snap["run"] is not None                      # it asked the supervisor's config (a query, allowed)

    s = summary(tmp_path / "run")
    assert s["error"] is None and s["truth"].startswith("none"), s["error"]
    b = s["bridge"]
    frames = s["frames"]
    # the robots were driven over TLS; a machine stalled for over 0.5 s (load) makes every robot missing
    # for a moment, in the open run as here, which is not what this test is about
    assert min(b["poses_in"]) >= 0.8 * frames and min(b["twists_out"]) >= 0.8 * frames, b
    # nothing forged reached the bridge (it would count the malformed and attachment-less poses: honest
    # robots send neither) or the agents (junk on the fleet's pose and run keys)
    bad = s["rejected_by_process"].get("bridge 0", {})
    assert not {"malformed", "bad attachment", "not CDR"} & set(bad), bad
    assert not any(s["rejected_by_process"][f"agent {i}"] for i in range(1, 5)), s["rejected_by_process"]
    with np.load(tmp_path / "run" / "record.npz") as z:
        meas, rec_cmd = z["pose_meas"], z["cmd"]
    assert not (np.abs(meas[..., :2] - 9.0) < 1.0).any()        # no forged (9, 9) pose was ever measured
    lat = s["latency_ms"]["pose_to_command"]
    print(f"secured: P_total {s['P_total']:.4f}; pose to command p50 {lat['p50']:.1f} ms p99 {lat['p99']:.1f} ms; "
          f"bridge rejected {bad}")
    lab.stop()
    for i in range(1, 5):
        rows, summ = lab.twists(i)
        assert summ["bad_attachment"] == 0 and not _marked(rows), (i, summ, _marked(rows)[:2])
        moving = [r for r in rows if r["v"] or r["w"]]
        assert len(moving) >= 0.8 * frames, i
        # the Twists the robot got are its agent's commands, to the bit
        cmd = rec_cmd[:, i - 1]
        ok = ~np.isnan(cmd[:, 0])
        got = {(r["v"], r["w"]) for r in moving}
        assert sum((float(v), float(w)) in got for v, w in cmd[ok]) >= 0.95 * ok.sum(), i
        assert rows[-1]["v"] == 0.0 and rows[-1]["w"] == 0.0


def test_the_same_forged_twists_drive_a_robot_with_the_bridge_identity(tmp_path, keys, roslab):
    """The control case: the forger's Twists do reach the stand-ins when sent as `bridge` (so the secured run's
    zero is the router's doing, not a forger that never sent), while `ros2-robot-1` alongside still cannot."""
    fleet = "ros2ctl"
    cfg = _config(tmp_path, fleet, "ros2", 2.0)
    lab = roslab(fleet, cfg, keys=keys)
    time.sleep(1.0)                                      # the stand-ins' subscriptions are routed
    p = _forge(lab, keys, ["bridge"], 1.0, "--twists-only")
    q = _forge(lab, keys, ["ros2-robot-1"], 1.0, "--twists-only", "--mark-v", 13.25)
    reports = {}
    for f in (p, q):
        o, e = f.communicate(timeout=60)
        assert f.returncode == 0, o + e
        reports.update(json.loads(o.strip().splitlines()[-1]))
    assert all(r["connected"] and r["puts"] > 10 * lab.m for r in reports.values()), reports
    lab.stop()
    per_robot = reports["bridge"]["puts"] // lab.m          # the bridge identity's marked Twists per robot
    for i in range(1, 5):
        rows, _ = lab.twists(i)
        print(f"control: robot {i} got {len(_marked(rows))} of the {per_robot} Twists sent as bridge, "
              f"{len(_marked(rows, 13.25))} of the {reports['ros2-robot-1']['puts'] // lab.m} sent as ros2-robot-1")
        # the bridge identity's Twists arrive (a put may drop under load), none of robot 1's own identity
        assert 0.9 * per_robot <= len(_marked(rows)) <= per_robot, (i, len(_marked(rows)), per_robot)
        assert not _marked(rows, 13.25), i


def test_secured_guard_stops_every_robot_when_the_bridge_is_killed(tmp_path, keys, roslab):
    """SIGKILL of a bridge with --keys: its guard, speaking as `bridge` (the only identity the router lets put a
    Twist), still sends every stand-in a zero Twist within 0.5 s, and nothing moves it afterwards."""
    fleet = "ros2seckill"
    cfg = _config(tmp_path, fleet, "ros2", 30.0)
    lab = roslab(fleet, cfg, keys=keys)
    kill_bridge_and_check_zero(lab, lab.supervisor_async(cfg, tmp_path / "kill"), signal.SIGKILL, "secured SIGKILL")


_ROBOT_ROUTER = """
import signal, sys, threading, zenoh
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
s = zenoh.open(zenoh.Config.from_file(sys.argv[1]))
print("up", flush=True)
try:
    stop.wait()
finally:
    s.close()
"""


def test_a_robot_with_its_own_router_linked_as_its_identity(tmp_path, keys):
    """The other shape: robot 1 keeps a router of its own (as rmw_zenohd would, from the config of
    `formation ros2-session --router-listen`), its node a default peer on it over plain TCP; that router links
    to the fleet's secured router as ros2-robot-1. The bridge's Twists reach the robot and its poses the
    bridge; Twists put into the fleet router as ros2-robot-1 or ros2-robot-2 do not. Put straight into the
    robot's own router (no access control there) they do: that listener must stay on the robot."""
    port, lport = launch.free_port(), launch.free_port()
    ep = f"tls/127.0.0.1:{port}"
    conf = tmp_path / "robot1-router.json5"
    p = run_cli("ros2-session", "--keys", keys, "--robot", 1, "--connect", ep, "--router-listen",
                f"tcp/127.0.0.1:{lport}", "--out", conf)
    assert "ZENOH_ROUTER_CONFIG_URI=" in p.stdout
    c = json.loads(conf.read_text())
    assert c["mode"] == "router" and c["listen"]["endpoints"] == [f"tcp/127.0.0.1:{lport}"]
    assert c["transport"]["link"]["protocols"] == ["tls", "tcp"] and c["scouting"]["gossip"]["enabled"] is True
    log = tmp_path / "twists1.jsonl"
    procs, sessions = [], []
    try:
        procs.append(subprocess.Popen(formation_cmd("router", "--listen", ep, "--keys", keys), cwd=ROOT,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        launch.wait_port(port, 10, procs[0])
        procs.append(subprocess.Popen([sys.executable, "-c", _ROBOT_ROUTER, str(conf)], cwd=ROOT,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        launch.wait_port(lport, 10, procs[1])
        out = tmp_path / "robot1.log"
        with open(out, "wb") as f:
            robot = subprocess.Popen([sys.executable, str(ROOT / "tests" / "ros2_robot.py"), "--router",
                                      f"127.0.0.1:{lport}", "--domain", "0", "--robot", "1", "--log", str(log)],
                                     cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)
        procs.append(robot)
        t_end = time.monotonic() + 30
        while b": up" not in out.read_bytes():
            assert robot.poll() is None and time.monotonic() < t_end, out.read_text()
            time.sleep(0.05)
        bridge = node.open_session(connect=[ep], keys=keys, name="bridge")
        sessions.append(bridge)
        poses = []
        pose_sub = bridge.declare_subscriber(ros2_wire.topic_key(0, "/robot1/pose", ros2_wire.POSE_STAMPED),
                                             lambda s: poses.append(len(s.payload.to_bytes())))
        senders = {"bridge": (bridge, 0.05)}
        for name, v in (("ros2-robot-1", 12.25), ("ros2-robot-2", 13.25)):
            senders[name] = (node.open_session(connect=[ep], keys=keys, name=name), v)
            sessions.append(senders[name][0])
        local = node.open_session(connect=[f"tcp/127.0.0.1:{lport}"])          # on the robot's own network
        sessions.append(local)
        senders["robot's router, no key"] = (local, 14.25)
        time.sleep(1.5)
        key = ros2_wire.topic_key(0, "/robot1/cmd_vel", ros2_wire.TWIST)
        for n in range(20):
            for s, v in senders.values():
                s.put(key, ros2_wire.encode_twist(v, 0.1), attachment=ros2_wire.attachment(n + 1, time.time_ns(),
                                                                                           bytes(16)))
            time.sleep(0.02)
        time.sleep(1.0)
        node.close_quietly(pose_sub)
        robot.send_signal(signal.SIGTERM)
        robot.wait(15)
        rows = [json.loads(line) for line in log.read_text().splitlines()]
        got = {name: sum(1 for r in rows if r.get("v") == v) for name, (_s, v) in senders.items()}
        print(f"robot with its own router: Twists received by sender {got}, its poses at the bridge {len(poses)}")
        assert got == {"bridge": 20, "ros2-robot-1": 0, "ros2-robot-2": 0, "robot's router, no key": 20}, got
        assert len(poses) > 10 and set(poses) == {84}          # its PoseStamped (84 bytes) reach the bridge
    finally:
        for s in sessions:
            s.close()
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.terminate()
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
