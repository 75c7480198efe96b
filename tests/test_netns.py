"""Multi-host test: every role in its own Linux network namespace, joined by a bridge.

Hosts (namespaces ``fmt<pid>-<tag>-<host>``), on a bridge in a dedicated switch namespace, on the
private test subnet 10.77.0.0/24 that exists only inside them:

    router 10.77.0.1, tracker .2, supervisor .3, agent1..4 .11-.14

started only with the role commands (``ip netns exec NS <venv>/bin/formation agent --id 2 --connect
tcp/10.77.0.1:7447 ...``). For topologies A and B (10 s of experiment time, lockstep) the result must
equal ``formation reference`` on the same config, and each host's interface byte counters are read
before and after the run: the report (real wire bytes next to the error payload the supervisor
counted) goes to ``<tmp>/netns_report.json`` and is printed (``pytest -s`` shows it).
``tools/netns_report.py`` runs the same measurement standalone.

Needs root and ``ip netns`` (CI runs as root); skipped with the reason otherwise. Namespaces and
processes are always removed, also on failure or Ctrl-C; leftovers of crashed runs are removed first.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"
sys.path.insert(0, str(TOOLS))
import netns_lab  # noqa: E402
import netns_report  # noqa: E402

_WHY = netns_lab.unavailable_reason()
pytestmark = pytest.mark.skipif(_WHY is not None, reason=f"multi-host netns test skipped: {_WHY}")

TOL = 1e-9
TOTAL_BUDGET_S = 90.0


@pytest.fixture
def lab_prefix(request):
    """A fresh namespace prefix for this test; afterwards nothing with it may be left."""
    removed = netns_lab.cleanup_stale()
    if removed:
        print(f"removed stale namespaces of earlier crashed runs: {removed}")
    tag = "".join(c for c in request.node.name if c.isalnum())[-6:].lower()
    prefix = f"{netns_lab.FAMILY}{os.getpid()}-{tag}-"
    yield prefix
    left = [ns for ns in netns_lab.list_namespaces() if ns.startswith(prefix)]
    for ns in left:                       # belt and braces: the Lab removes them itself
        netns_lab.delete_namespace(ns)
    assert not left, f"namespaces left behind: {left}"


def test_harness_plain_zenoh(lab_prefix, tmp_path):
    """The harness itself, with plain Zenoh sessions: router, publisher and subscriber in three
    namespaces; messages cross the bridge and show in the interface counters."""
    py = sys.executable
    probe = str(TOOLS / "netns_lab.py")
    n, size = 200, 100
    with netns_lab.Lab({"router": 1, "pub": 21, "sub": 22}, prefix=lab_prefix) as lab:
        ep = f"tcp/{lab.ip('router')}:7447"
        before = lab.counters()
        router = lab.spawn("router", [py, probe, "zenoh", "router", ep], log=tmp_path / "router.log")
        deadline = time.monotonic() + 15
        while not lab.exec_(lab.ns("router"), ["ss", "-Hltn", "sport = :7447"], check=False).stdout.strip():
            assert router.poll() is None, (tmp_path / "router.log").read_text()
            assert time.monotonic() < deadline, "plain Zenoh router did not listen within 15 s"
            time.sleep(0.1)
        sub = lab.spawn("sub", [py, probe, "zenoh", "sub", ep, "probe/x", str(n)], log=tmp_path / "sub.log")
        pub = lab.spawn("pub", [py, probe, "zenoh", "pub", ep, "probe/x", str(n), str(size)],
                        log=tmp_path / "pub.log")
        for who, p in (("router", router), ("pub", pub), ("sub", sub)):
            if p.poll() is None:
                assert lab.pid_netns_inode(p.pid) == lab.netns_inode(who), f"{who} is not in its namespace"
        try:
            assert pub.wait(timeout=30) == 0, (tmp_path / "pub.log").read_text()
            assert sub.wait(timeout=30) == 0, (tmp_path / "sub.log").read_text()
        except subprocess.TimeoutExpired:
            pytest.fail("plain Zenoh probe did not finish within 30 s")
        after = lab.counters()
        d = netns_lab.delta(before, after)
    assert (tmp_path / "sub.log").read_text().split() == ["received", str(n), str(n * size)]
    assert d["pub"]["tx_bytes"] > n * size and d["sub"]["rx_bytes"] > n * size, d
    assert d["router"]["rx_bytes"] >= d["pub"]["tx_bytes"] * 0.9, d
    print(json.dumps({"plain_zenoh_wire": d, "payload_bytes": n * size}))


def _runtime_missing():
    exe = Path(sys.executable).parent / "formation"
    if not exe.exists():
        return f"no console script {exe}"
    for role in ("router", "tracker", "agent", "supervisor"):
        r = subprocess.run([str(exe), role, "--help"], capture_output=True, text=True, timeout=60)
        if r.returncode != 0:
            return f"`formation {role}` is not available: {r.stderr.strip().splitlines()[-1:]}"
    return None


def test_netns_topologies_A_B_wire_vs_payload(lab_prefix, tmp_path):
    t0 = time.monotonic()
    missing = _runtime_missing()
    assert missing is None, f"the distributed runtime's role commands are needed: {missing}"
    report = netns_report.measure(("A", "B"), duration=10.0, workdir=tmp_path / "runs",
                                  run_timeout=30.0, lab_prefix=lab_prefix)
    elapsed = time.monotonic() - t0
    out = tmp_path / "netns_report.json"
    out.write_text(json.dumps(report, indent=2))
    print()
    print(netns_report.format_table(report))
    print(f"report: {out}")
    summary = {t: {"wire_tx_bytes_per_s": e["wire"]["total_tx_bytes_per_s"],
                   "robot_wire_bytes_per_s": e["wire"]["agent_mean_bytes_per_s"],
                   "error_payload_bytes_per_s": e["bandwidth"]["error_payload_bytes_per_s"],
                   "error_delivered_bytes_per_s": e["bandwidth"]["error_delivered_bytes_per_s"],
                   "ratio_wire_per_delivered": e["ratio"]["total_wire_per_error_delivered"],
                   "marginal": e.get("marginal_vs_A")} for t, e in report["topologies"].items()}
    print(json.dumps(summary, indent=2))

    assert report["leftover_namespaces"] == [], report["leftover_namespaces"]
    started = report["started"]
    for topo, e in report["topologies"].items():
        # lockstep over the network equals the in-process oracle
        for k in ("P_ind", "P_form", "P_total"):
            assert e["rel_err"][k] <= TOL, (f"{topo}: {k} distributed {e['indicators'][k]!r} vs reference "
                                           f"{e['reference'][k]!r} (rel err {e['rel_err'][k]:.3e})")
        assert e["frames"] == 300, e["frames"]
        # every role ran in its own namespace, as the process the harness started there
        for host, ns in e["host_netns"].items():
            assert ns["netns_inode"] == ns["expected_netns_inode"], f"{topo}: {host} not in its namespace"
        assert e["supervisor"]["netns_inode"] == e["supervisor"]["expected_netns_inode"]
        assert len(e["host_netns"]) == 6, f"{topo}: a role died during the run: {sorted(e['host_netns'])}"
        pids = {(p["role"], p["id"]): p["pid"] for p in e["processes"]}
        want = {("tracker", 0): started["tracker"]["pid"], ("supervisor", 0): e["supervisor"]["pid"],
                **{("agent", i): started[f"agent{i}"]["pid"] for i in range(1, 5)}}
        assert pids == want, f"{topo}: summary processes {pids} are not the processes started in the namespaces {want}"
        # the counters saw the run on every link
        for host, d in e["wire"]["per_host"].items():
            assert d["tx_bytes"] > 0 and d["rx_bytes"] > 0, f"{topo}: no traffic on {host}: {d}"
        bw = e["bandwidth"]
        dlv = bw["error_delivered_bytes_per_s"] * e["experiment_s"]
        assert e["wire"]["total_tx_bytes"] > dlv, f"{topo}: less on the wire than the payload delivered"
    a, b = report["topologies"]["A"], report["topologies"]["B"]
    assert a["bandwidth"]["error_delivered_bytes_per_s"] == 0 and len(a["bandwidth"]["per_link"]) == 0
    assert len(b["bandwidth"]["per_link"]) == 12
    # the complete graph moves 3 more error messages per robot per frame: the robots' links carry more
    assert b["wire"]["agent_mean_bytes_per_s"] > a["wire"]["agent_mean_bytes_per_s"]
    marg = b["marginal_vs_A"]
    assert marg["wire_per_error_delivered"] is not None and marg["wire_per_error_delivered"] > 1.0, marg
    assert elapsed < TOTAL_BUDGET_S, f"took {elapsed:.1f} s (budget {TOTAL_BUDGET_S:g} s)"


def test_netns_two_sites_router_to_router(lab_prefix, tmp_path):
    """Two sites, one router each, linked router-to-router (`formation router --listen ... --connect
    tcp/OTHER_SITE:7447`): robots 3 and 4 only know the site-2 router; the tracker, supervisor and
    robots 1 and 2 only the site-1 router. Topology B needs every error at both sites."""
    missing = _runtime_missing()
    assert missing is None, f"the distributed runtime's role commands are needed: {missing}"
    t0 = time.monotonic()
    exe = netns_report.formation_exe()
    hosts = {"router1": 1, "router2": 2, "tracker": 3, "supervisor": 4,
             **{f"agent{i}": 10 + i for i in range(1, 5)}}
    fleet = f"sites{os.getpid()}"
    cfg = netns_report.write_config(tmp_path / "two-sites.toml", "B", 5.0, fleet)
    with netns_lab.Lab(hosts, prefix=lab_prefix) as lab:
        ep1, ep2 = f"tcp/{lab.ip('router1')}:7447", f"tcp/{lab.ip('router2')}:7447"
        procs = {}

        def spawn(host, *argv):
            procs[host] = (lab.spawn(host, [exe, *argv], log=tmp_path / f"{host}.log"), tmp_path / f"{host}.log")

        spawn("router1", "router", "--listen", ep1)
        netns_report._wait_listening(lab, "router1", 7447, *procs["router1"], timeout=15.0)
        spawn("router2", "router", "--listen", ep2, "--connect", ep1)
        netns_report._wait_listening(lab, "router2", 7447, *procs["router2"], timeout=15.0)
        spawn("tracker", "tracker", "--connect", ep1, "--fleet", fleet)
        for i in range(1, 5):
            spawn(f"agent{i}", "agent", "--id", str(i), "--connect", ep1 if i <= 2 else ep2, "--fleet", fleet)
        before = lab.counters()
        sup = lab.spawn("supervisor", [exe, "supervisor", "--config", str(cfg), "--connect", ep1,
                                       "--out", str(tmp_path / "run")], log=tmp_path / "supervisor.log")
        try:
            rc = sup.wait(timeout=40)
        except subprocess.TimeoutExpired:
            pytest.fail("two-site supervisor still running after 40 s:\n"
                        + netns_report._tail(tmp_path / "supervisor.log"))
        after = lab.counters()
        netns_report._check_alive(procs)
        peers = {}
        for h in ("agent1", "agent3", "router2"):
            out = lab.exec_(lab.ns(h), ["ss", "-Htn", "state", "established"]).stdout.split("\n")
            peers[h] = sorted({line.split()[-1] for line in out if line.strip()})
    assert rc == 0, netns_report._tail(tmp_path / "supervisor.log")
    got = json.loads((tmp_path / "run" / "summary.json").read_text())
    r = subprocess.run([exe, "reference", "--config", str(cfg), "--out", str(tmp_path / "ref"), "--no-figures"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    ref = json.loads((tmp_path / "ref" / "summary.json").read_text())
    for k in ("P_ind", "P_form", "P_total"):
        assert netns_report.rel_err(got[k], ref[k]) <= TOL, (k, got[k], ref[k])
    ip = lambda h: f"{lab.ip(h)}:7447"  # noqa: E731
    assert peers["agent1"] == [ip("router1")] and peers["agent3"] == [ip("router2")], peers
    assert ip("router1") in peers["router2"], f"router2 has no link to router1: {peers}"
    d = netns_lab.delta(before, after)
    # site 2's robots reach everything through router2: it relays their traffic both ways
    site2 = d["agent3"]["tx_bytes"] + d["agent4"]["tx_bytes"]
    assert d["router2"]["tx_bytes"] > site2 and d["router2"]["rx_bytes"] > site2, d
    print(json.dumps({"two_sites_wire": d, "frames": got["frames"]}))
    assert time.monotonic() - t0 < TOTAL_BUDGET_S
