"""Security: `formation keys`, mutual TLS, the router's access control, `formation run --secure`.

Real processes on loopback, every wait bounded. One keys folder serves every fleet of the module.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

from formation import launch, security
from runtime_helpers import ROOT, formation_cmd, run_cli, summary, write_config

SMOKE = """
[experiment]
name = "smoke"
duration = {duration}
fleet = "{fleet}"
[topology]
preset = "F"
[[initial]]
robot = 2
offset = [-0.1, 0.05, 0.0]
"""

# noise, dropouts, latency, sharing, delay, loss and a planned perturbation: every path of the loop
FIVE = """
[experiment]
name = "five"
duration = 4.0
seed = 11
fleet = "{fleet}"
[arena]
noise_position = 0.002
dropout = 0.05
latency = 0.034
[topology]
edges = ["1->2", "2->3", "3->4", "4->5", "5->1", "1->3"]
[trajectory]
robots = 5
[communication]
share_every = 2
delay_frames = 1
loss = 0.1
[[initial]]
robot = 1
offset = [-0.12, 0.03, 0.2]
[[perturbation]]
t = 1.0
robot = 3
offset = [0.0, 0.1, 0.5]
"""

RECORD_KEYS = ("pose_true", "pose_meas", "xi", "cmd", "zeta", "valid")


class SecureSystem:
    """Router (mutual TLS, access control), tracker and agents, each with its own identity."""

    def __init__(self, tmp, keys, fleet, agents=(1, 2, 3, 4), agent_keys=None, router=None):
        self.keys, self.fleet = keys, fleet
        self.logs = tmp / f"logs-{fleet}"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs = {}
        if router is None:
            self.port = launch.free_port()
            self.endpoint = f"tls/127.0.0.1:{self.port}"
            self.spawn("router", "router", "--listen", self.endpoint, "--keys", keys)
            launch.wait_port(self.port, 10, self.procs["router"])
        else:
            self.port, self.endpoint = router.port, router.endpoint
        self.spawn("tracker", "tracker", "--connect", self.endpoint, "--fleet", fleet, "--keys", keys)
        for i in agents:
            self.spawn(f"agent{i}", "agent", "--id", i, "--connect", self.endpoint, "--fleet", fleet,
                       "--keys", (agent_keys or {}).get(i, keys))

    def spawn(self, name, *argv):
        with open(self.logs / f"{name}.log", "wb") as log:
            self.procs[name] = subprocess.Popen(formation_cmd(*argv), stdout=log, stderr=subprocess.STDOUT,
                                                stdin=subprocess.DEVNULL, cwd=ROOT)

    def supervisor(self, config, out, wait=30, timeout=120):
        return subprocess.run(formation_cmd("supervisor", "--config", config, "--out", out, "--connect",
                                            self.endpoint, "--wait", wait, "--keys", self.keys),
                              capture_output=True, text=True, timeout=timeout, cwd=ROOT)

    def stop(self):
        for p in self.procs.values():
            if p.poll() is None:
                p.terminate()
        t_end = time.monotonic() + 15
        for p in self.procs.values():
            try:
                p.wait(max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("sec") / "keys"
    run_cli("keys", "--out", d, "--robots", 5)
    return d


@pytest.fixture(scope="module")
def secure(tmp_path_factory, keys):
    system = SecureSystem(tmp_path_factory.mktemp("secure"), keys, "sec1")
    yield system
    system.stop()


def _record(d):
    with np.load(d / "record.npz") as z:
        return {k: z[k] for k in RECORD_KEYS}


def _same_run(a_dir, b_dir):
    """Two runs bit for bit: indicators, per-robot terms and the whole record."""
    a, b = summary(a_dir), summary(b_dir)
    for key in ("P_ind", "P_form", "P_total", "per_robot", "frames"):
        assert a[key] == b[key], (key, a[key], b[key])
    ra, rb = _record(a_dir), _record(b_dir)
    for key in RECORD_KEYS:
        np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)


# ---------------------------------------------------------------- keys
def test_keys_are_private_signed_and_idempotent(tmp_path):
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec
    d = tmp_path / "k"
    p = run_cli("keys", "--out", d, "--robots", 2)
    assert ("created ca, router, tracker, supervisor, bridge, monitor, agent-1, agent-2, ros2-robot-1, "
            "ros2-robot-2;") in p.stdout
    assert stat.S_IMODE(os.stat(d).st_mode) == 0o700
    files = sorted(os.listdir(d))
    assert files == sorted(["ca.pem", "ca.key", "access_control.json"]
                           + [f"{n}.{e}" for n in security.identities(2) for e in ("pem", "key")])
    assert all(stat.S_IMODE(os.stat(d / f).st_mode) == 0o600 for f in files)
    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    for name in security.identities(2):
        cert = x509.load_pem_x509_certificate((d / f"{name}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value == name
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm))
    router = x509.load_pem_x509_certificate((d / "router.pem").read_bytes())
    sans = {str(n.value) for n in router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value}
    assert {"router", "localhost", "127.0.0.1", "::1"} <= sans
    agent = x509.load_pem_x509_certificate((d / "agent-1.pem").read_bytes())
    assert "127.0.0.1" not in {str(n.value) for n in
                               agent.extensions.get_extension_for_class(x509.SubjectAlternativeName).value}

    before = {f: (d / f).read_bytes() for f in files}
    p = run_cli("keys", "--out", d, "--robots", 3)                  # keeps everything, adds robot 3
    assert "created agent-3, ros2-robot-3;" in p.stdout
    assert all((d / f).read_bytes() == b for f, b in before.items() if f != "access_control.json")
    acl = json.loads((d / "access_control.json").read_text())
    assert {s["id"] for s in acl["subjects"]} >= {"agent-1", "agent-2", "agent-3", "ros2-robot-3", "bridge"}
    p = run_cli("keys", "--out", d, "--robots", 3, "--router-host", "10.9.8.7")   # only the router re-issued
    assert "created router;" in p.stdout
    assert (d / "ca.pem").read_bytes() == before["ca.pem"]
    p = run_cli("keys", "--out", d, "--robots", 2, "--force")
    assert (d / "ca.pem").read_bytes() != before["ca.pem"]


def test_policy_lets_an_agent_put_only_its_own_keys():
    acl = security.access_control(security.identities(3))
    assert acl["default_permission"] == "deny" and acl["enabled"] is True
    allowed = {}
    for pol in acl["policies"]:
        for rid in pol["rules"]:
            rule = next(r for r in acl["rules"] if r["id"] == rid)
            for who in pol["subjects"]:
                for kind in rule["messages"]:
                    if "ingress" in rule["flows"] and rule["permission"] == "allow":
                        allowed.setdefault((who, kind), set()).update(rule["key_exprs"])
    assert allowed[("agent-2", "put")] == {"formation/*/robot/2/error", "formation/*/robot/2/cmd",
                                           "formation/*/stats/agent/2"}
    assert allowed[("agent-2", "liveliness_token")] == {"formation/*/alive/agent/2"}
    assert ("agent-2", "declare_queryable") not in allowed
    assert allowed[("tracker", "put")] == {"formation/*/robot/*/pose", "formation/*/truth",
                                           "formation/*/stats/tracker/0"}
    assert allowed[("supervisor", "put")] == {"formation/*/run", "formation/*/perturb"}
    assert allowed[("supervisor", "declare_queryable")] == {"formation/*/config"}
    # nobody but the tracker puts truth, nobody but the tracker or the bridge (which stands in for it on a
    # ROS 2 fleet) poses, nobody but the supervisor run or perturb
    for (who, kind), keys in allowed.items():
        if kind == "put" and who not in ("tracker", "router"):
            assert not keys & {"formation/*/truth"} and (who == "bridge" or "formation/*/robot/*/pose" not in keys)
        if kind == "put" and who not in ("supervisor", "router"):
            assert not keys & {"formation/*/run", "formation/*/perturb"}


def test_missing_keys_are_one_line_errors(tmp_path):
    p = run_cli("tracker", "--connect", "tcp/127.0.0.1:9", "--keys", tmp_path / "nowhere", check=False, timeout=30)
    assert p.returncode == 2 and p.stderr.strip().count("\n") == 0
    assert "formation: error:" in p.stderr and "formation keys" in p.stderr
    p = run_cli("agent", "--id", 1, "--connect", "udp/127.0.0.1:9", "--keys", tmp_path, check=False, timeout=30)
    assert p.returncode == 2 and "only tls/HOST:PORT" in p.stderr


# ---------------------------------------------------------------- who may connect
_CLIENT = """
import json, sys, time, zenoh
ep, ca, cert, key = sys.argv[1:5]
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("connect/endpoints", json.dumps([ep]))
c.insert_json5("connect/timeout_ms", "3000")
if ca:
    tls = {"root_ca_certificate": ca, "enable_mtls": True}
    if cert:
        tls.update(connect_certificate=cert, connect_private_key=key)
    c.insert_json5("transport/link/tls", json.dumps(tls))
t0 = time.monotonic()
try:
    s = zenoh.open(c)
except Exception as exc:
    print(f"refused after {time.monotonic() - t0:.1f} s: {str(exc).splitlines()[0][:80]}")
    sys.exit(3)
s.close()
print("opened")
"""


def _client(endpoint, ca="", cert="", key=""):
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", _CLIENT, endpoint, str(ca), str(cert), str(key)],
                       capture_output=True, text=True, timeout=40, cwd=ROOT)
    return p, time.monotonic() - t0


def test_only_clients_with_a_certificate_from_the_ca_connect(secure, keys, tmp_path):
    tls, tcp = secure.endpoint, secure.endpoint.replace("tls/", "tcp/")
    ok, _ = _client(tls, keys / "ca.pem", keys / "agent-3.pem", keys / "agent-3.key")
    assert ok.returncode == 0 and "opened" in ok.stdout, ok.stdout + ok.stderr     # the control case
    for args in [(tls, keys / "ca.pem"),                                          # TLS, no certificate
                 (tcp,)]:                                                         # plain TCP
        p, took = _client(*args)
        assert p.returncode == 3 and "refused" in p.stdout, p.stdout + p.stderr
        assert took < 30
    other = tmp_path / "other"                                                    # another CA's certificate
    security.make_keys(other, 1)
    p, _ = _client(tls, keys / "ca.pem", other / "agent-1.pem", other / "agent-1.key")
    assert p.returncode == 3, p.stdout + p.stderr


# ---------------------------------------------------------------- what an identity may do
def _forge(endpoint, fleet, seconds, keys=None):
    argv = [sys.executable, str(ROOT / "tests" / "forger.py"), endpoint, fleet, str(seconds)]
    if keys is not None:
        argv += [str(keys), "agent-1"]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


def _attacked_run(system, cfg, out, forger_endpoint, keys):
    forger = _forge(forger_endpoint, system.fleet, 25, keys)
    try:
        p = system.supervisor(cfg, out, timeout=90)
        o, e = forger.communicate(timeout=60)
    finally:
        if forger.poll() is None:
            forger.kill()
    assert forger.returncode == 0, o + e
    return p, json.loads(o.strip().splitlines()[-1])


def test_forgeries_with_agent1_certificate_change_nothing(secure, keys, tmp_path):
    cfg = write_config(tmp_path / "s.toml", SMOKE.format(fleet=secure.fleet, duration=20.0))
    clean = secure.supervisor(cfg, tmp_path / "clean")
    assert clean.returncode == 0, clean.stdout + clean.stderr
    run_cli("reference", "--config", cfg, "--out", tmp_path / "ref", "--no-figures")
    _same_run(tmp_path / "clean", tmp_path / "ref")

    p, forged = _attacked_run(secure, cfg, tmp_path / "attacked", secure.endpoint, keys)
    assert p.returncode == 0, p.stdout + p.stderr
    # the forger was in: it read the run id from the config queryable and followed the frames
    assert forged["run"] == summary(tmp_path / "attacked")["run_id"]
    assert forged["errors_seen"] > 200 and forged["forged"] > 600, forged
    s = summary(tmp_path / "attacked")
    assert s["error"] is None and s["complete"] and s["tracker"]["perturbations_applied"] == []
    assert s["rejected_messages"] == 0, s["rejected_by_reason"]        # the router dropped them all
    _same_run(tmp_path / "attacked", tmp_path / "clean")


def test_the_same_forgeries_break_an_insecure_run(tmp_path):
    """The control case: without keys the forger's messages reach the roles (they act on them, or at
    least have to count and drop them), where behind a secured router they arrive nowhere."""
    from runtime_helpers import LiveSystem
    system = LiveSystem(tmp_path, agents=4, fleet="sec-open")
    try:
        cfg = write_config(tmp_path / "s.toml", SMOKE.format(fleet="sec-open", duration=20.0))
        p, forged = _attacked_run(system, cfg, tmp_path / "attacked", system.endpoint, None)
        assert forged["errors_seen"] > 0, forged
        s = summary(tmp_path / "attacked")
        reached = s["rejected_messages"] > 0 or s["error"] is not None or s["tracker"]["perturbations_applied"]
        assert reached, s
    finally:
        system.stop()


def test_agent2_with_agent1_keys_cannot_take_part(secure, keys, tmp_path):
    stolen = tmp_path / "stolen"
    stolen.mkdir(mode=0o700)
    shutil.copy(keys / "ca.pem", stolen / "ca.pem")
    shutil.copy(keys / "agent-1.pem", stolen / "agent-2.pem")
    shutil.copy(keys / "agent-1.key", stolen / "agent-2.key")
    # same router and keys, another fleet: one keys folder serves every fleet
    system = SecureSystem(tmp_path, keys, "sec2", agent_keys={2: stolen}, router=secure)
    try:
        cfg = write_config(tmp_path / "s.toml", SMOKE.format(fleet="sec2", duration=4.0))
        t0 = time.monotonic()
        p = system.supervisor(cfg, tmp_path / "out", wait=6, timeout=60)
        assert p.returncode == 1, p.stdout + p.stderr
        assert re.search(r"waiting for agent 2\b", p.stderr) and "agent 1" not in p.stderr, p.stderr
        assert time.monotonic() - t0 < 40
        # the impostor did connect (its certificate is valid) and is still running: the router
        # simply drops its liveliness token, errors and commands for robot 2
        assert system.procs["agent2"].poll() is None
        assert "formation agent 2" in (system.logs / "agent2.log").read_text()
        # and the fleet works once the real agent 2 joins
        system.spawn("agent2-real", "agent", "--id", 2, "--connect", system.endpoint, "--fleet", "sec2",
                     "--keys", keys)
        p = system.supervisor(cfg, tmp_path / "out2", wait=30)
        assert p.returncode == 0, p.stdout + p.stderr
    finally:
        system.stop()


def test_perturb_speaks_as_the_supervisor(secure, keys):
    p = run_cli("perturb", "--connect", secure.endpoint, "--fleet", secure.fleet, "--robot", 1,
                "--offset", 0, 0.1, 0, "--keys", keys, check=False, timeout=30)
    assert p.returncode == 1 and "no run in progress" in p.stderr, p.stdout + p.stderr


# ---------------------------------------------------------------- formation run --secure
def test_secure_run_equals_insecure_run_and_reference(tmp_path):
    cfg = write_config(tmp_path / "five.toml", FIVE.format(fleet="sec3"))
    p = run_cli("run", "--secure", "--config", cfg, "--out", tmp_path / "secure", timeout=90)
    assert "mutual TLS" in p.stderr
    run_cli("run", "--config", cfg, "--out", tmp_path / "open", timeout=90)
    run_cli("reference", "--config", cfg, "--out", tmp_path / "ref", "--no-figures")
    _same_run(tmp_path / "secure", tmp_path / "open")
    _same_run(tmp_path / "secure", tmp_path / "ref")
    s = summary(tmp_path / "secure")
    assert s["error"] is None and s["complete"] and s["commands_not_as_applied"] == 0
    log = (tmp_path / "secure" / "logs" / "router.log").read_text()
    assert log.startswith("formation router: listening on tls/127.0.0.1:")
    keys_dir = re.search(r"access control from (\S+)", log).group(1)
    assert not os.path.exists(keys_dir)                                  # throwaway keys are gone


# ---------------------------------------------------------------- the record follows the bodies
def test_record_keeps_the_command_the_tracker_applied():
    from formation import scenario, wire
    from formation.supervisor.recorder import Recorder
    from conftest import resolved
    sc = scenario.build(resolved({"experiment": {"duration": 0.1}}))       # 3 frames, 4 robots
    m = sc.m
    rec = Recorder(sc)
    q = np.zeros((m, 3))
    pose, xi = [0.1, 0.2, 0.3], [1.0, 2.0, 3.0, 4.0]
    # frame 0: robot 2's command message claims (9, 9); the tracker applied (0.5, 0.1)
    applied = np.array([[0.5, 0.1]] * m)
    assert rec.on_cmd(1, 0, 9.0, 9.0, pose, xi) is None
    payload = wire.encode_truth("r1", 0, q, q, [True] * m, 0.0, applied, [True] * m)
    k, qq, z, ok, _ts, c, ca = wire.decode_truth(payload, "r1", m)
    assert rec.on_truth(k, qq, z, ok, c, ca) == "cmd not as applied"
    assert rec.rec.cmd[0, 1].tolist() == [0.5, 0.1] and rec.rec.zeta[0, 1] == 0.5
    assert rec.rec.xi[0, 1].tolist() == xi                     # the agent's own xi stays its word
    # frame 1: the truth first, then a command message that differs: counted, the applied one stays
    rec.on_truth(1, q.ravel(), q.ravel(), [True] * m, applied.ravel(), [True] * m)
    assert rec.on_cmd(2, 1, 7.0, 7.0, pose, xi) == "cmd not as applied"
    assert rec.rec.cmd[1, 2].tolist() == [0.5, 0.1]
    # an honest command is not counted; a robot the tracker applied nothing for keeps its message
    assert rec.on_cmd(0, 1, 0.5, 0.1, pose, xi) is None
    none = [True, False, True, True]
    rec.on_truth(2, q.ravel(), q.ravel(), [True] * m, applied.ravel(), none)
    assert rec.on_cmd(1, 2, 0.25, 0.05, pose, xi) is None and rec.rec.cmd[2, 1].tolist() == [0.25, 0.05]
    assert rec.cmd_not_applied == 2
    # the truth message is strict about the applied commands
    bad = wire.pack({"r": "r1", "k": 0, "q": [0.0] * 3 * m, "z": [0.0] * 3 * m, "ok": [True] * m,
                     "c": [0.0] * (2 * m - 1), "ca": [True] * m, "ts": 0.0})
    with pytest.raises(wire.Reject):
        wire.decode_truth(bad, "r1", m)
