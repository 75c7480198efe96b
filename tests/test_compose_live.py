"""docker-compose.yml run for real on a Docker engine without a registry, and container faults.

`make compose-test` runs this file (and `make test` does, as part of the suite). Without a reachable
engine the whole file is skipped with one line. The image is built on ``formation-base:local``
(tools/base_image.py, Debian packages only; cached) with ``--network none``: the build needs nothing
from the network. FORMATION_BASE_IMAGE=python:3.11-slim (with internet access) builds on the official
image instead.

* ``test_compose_up_scenario1_equals_reference``: the documented command
  ``up --build --abort-on-container-exit --exit-code-from supervisor`` under a unique project name;
  scenario 1's sweep.json from the results volume equals ``formation sweep --runner reference``, run
  for run, to the last digit; every long-lived service was healthy; every container's peak memory
  fits its limit.
* The fault tests, each on its own project, realtime unless said otherwise, watched from the host by
  tests/compose_observer.py through the router's published (loopback) port.
"""
from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from compose_stack import IMAGE, ROOT, MemorySampler, Observer, Stack, base_image, build_image, compose_tool, \
    engine_problem, sh, share_dir

_why = engine_problem()
if _why:
    pytest.skip(f"no Docker engine reachable ({_why}): compose and container fault tests not run",
                allow_module_level=True)
TOOL = compose_tool()
if TOOL is None:
    pytest.skip("a Docker engine but no Compose tool (neither `docker compose` nor `docker-compose`)",
                allow_module_level=True)

LONG_LIVED = ["router", "tracker", "agent1", "agent2", "agent3", "agent4"]
DT = 1.0 / 30.0
FLEET = "faults"
TIMINGS = {}          # measured figures, printed at the end (pytest -s) for docs/deployment.md


@pytest.fixture(scope="module")
def base():
    """The base image and the offline image build (first build timed; later ones hit the cache)."""
    t = time.monotonic()
    b = base_image()
    TIMINGS["base_image_s"] = round(time.monotonic() - t, 1)
    TIMINGS["image_build_offline_s"] = round(build_image(b, offline=True), 1)
    return b


def teardown_module():
    if TIMINGS:
        print("\ncompose timings:", json.dumps(TIMINGS, sort_keys=True))


# ---------------------------------------------------------------- the documented run
def _reference_sweep(tmp):
    out = tmp / "ref"
    sh([ROOT / ".venv" / "bin" / "formation" if (ROOT / ".venv" / "bin" / "formation").exists() else "formation",
        "sweep", "--config", ROOT / "experiments" / "scenario1.toml", "--out", out, "--runner", "reference",
        "--no-figures", "--no-run-figures"], timeout=300, cwd=ROOT)
    return json.loads((out / "sweep.json").read_text())["runs"]


def test_compose_up_scenario1_equals_reference(base, tmp_path):
    with Stack(TOOL, base, "doc") as st:
        sampler = MemorySampler(st)
        healthy, limits = set(), {}
        t0 = time.monotonic()
        # the documented command; the v1 tool (docker-compose) also aborts when the one-shot `keys`
        # service exits, so there it is given the services to attach to (keys still starts first)
        attach = [*LONG_LIVED, "supervisor"] if st.secure and st.tool == ["docker-compose"] else []
        proc = subprocess.Popen([*st.tool, "-p", st.project, "--project-directory", str(ROOT), "-f", str(st.files[0]),
                                 "up", "--build", "--abort-on-container-exit", "--exit-code-from", "supervisor",
                                 *attach],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=st.env, cwd=ROOT)
        out = []
        reader = threading.Thread(target=lambda: out.extend(proc.stdout), daemon=True)
        reader.start()
        try:
            t_end = time.monotonic() + 900
            while proc.poll() is None:
                assert time.monotonic() < t_end, "docker compose up did not end within 900 s"
                sampler.sample()
                for service, cid in st.containers().items():
                    if service not in limits:
                        limits[service] = int(sh(["docker", "inspect", "--format", "{{.HostConfig.Memory}}", cid],
                                                 check=False).stdout.strip() or 0)
                    if service in LONG_LIVED and service not in healthy and st.health(service) == "healthy":
                        healthy.add(service)
                time.sleep(0.5)
        finally:
            if proc.poll() is None:           # a failed check: stop `up` before `down` removes the project
                proc.terminate()
                try:
                    proc.wait(60)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        reader.join(10)
        TIMINGS["compose_up_scenario1_s"] = round(time.monotonic() - t0, 1)
        log = "".join(out)
        assert proc.returncode == 0, f"`up` exited {proc.returncode}:\n{log[-6000:]}"
        got = json.loads(st.read("/results/scenario1/sweep.json"))["runs"]
        summary = json.loads(st.read("/results/scenario1/runs/A-ic1/summary.json"))
    want = _reference_sweep(tmp_path)
    assert [r["name"] for r in got] == [r["name"] for r in want] and len(got) == 24
    for a, b in zip(got, want):
        assert a["error"] is None, (a["name"], a["error"])
        assert a["mode"] == "lockstep" and b["mode"] == "reference"
        for key in sorted(set(a) | set(b)):
            if key in ("mode", "wall_time_s", "frames_per_s"):
                continue
            assert a.get(key) == b.get(key), f"{a['name']}: {key} differs: compose {a.get(key)!r}, reference {b.get(key)!r}"
    # the runs happened in the containers (their hostnames are the container ids, not this host's)
    hosts = {p["host"] for p in summary["processes"]}
    assert len(hosts) == 6, summary["processes"]
    assert healthy == set(LONG_LIVED), f"never healthy: {set(LONG_LIVED) - healthy}"
    TIMINGS["peak_rss_mib"] = {s: round(v / 2**20, 1) for s, v in sorted(sampler.peak_rss.items())}
    TIMINGS["peak_usage_mib"] = {s: round(v / 2**20, 1) for s, v in sorted(sampler.peak_usage.items())}
    TIMINGS["mem_limit_mib"] = {s: round(v / 2**20) for s, v in sorted(limits.items())}
    assert set(sampler.peak_rss) >= set(LONG_LIVED) | {"supervisor"}, sampler.peak_rss
    for service, peak in sampler.peak_usage.items():
        assert limits.get(service), f"{service} has no memory limit"
        assert peak < 0.8 * limits[service], f"{service}: peak memory {peak / 2**20:.0f} MiB is near its limit " \
                                             f"{limits[service] / 2**20:.0f} MiB"


# ---------------------------------------------------------------- fault runs
FAULT_CONFIG = f"""
[experiment]
name = "faults"
duration = {{duration}}
mode = "{{mode}}"
seed = 1
fleet = "{FLEET}"

[arena]
camera_rate = 30.0
wheel_speed_max = 0.129
axle_length = 0.053

[gains]
kp = 1.0
kd = 2.0
kp_coupling = 4.0
kd_coupling = 1.0

[topology]
preset = "B"

[trajectory]
kind = "platoon-rectangle"
robots = 4
speed = 0.09
length_x = 1.0
length_y = 0.5
corner_radius = 0.25
spacing = 0.1

[[initial]]                 # robot 1 starts off its reference: the coupling has work to do
robot = 1
offset = [-0.06, 0.04, 0.0]
"""


def _override(cfg_dir):
    return f"""
services:
  supervisor:
    command: ["supervisor", "--config", "/cfg/faults.toml", "--connect", "tcp/router:7447", "--out", "/results/faults"]
    environment:
      FORMATION_CONFIG: /cfg/faults.toml
      FORMATION_OUT: /results/faults
    volumes:
      - {cfg_dir}:/cfg:ro
"""


class FaultRun:
    """A stack whose supervisor runs one experiment (FAULT_CONFIG), with a host-side observer."""

    def __init__(self, base, label, mode="realtime", duration=14.0, observe=True):
        self.cfg_dir = share_dir("formation-faults-cfg-")
        self.cfg_text = FAULT_CONFIG.format(duration=duration, mode=mode)
        (self.cfg_dir / "faults.toml").write_text(self.cfg_text)
        (self.cfg_dir / "faults.toml").chmod(0o644)
        self.stack = Stack(TOOL, base, label, override=_override(self.cfg_dir), fleet=FLEET)
        self.observer = None
        self.observe = observe
        self.events = []

    def __enter__(self):
        st = self.stack
        try:
            st.compose("up", "-d", "--build", *LONG_LIVED, timeout=600)
            st.wait_healthy(LONG_LIVED)        # the healthchecks: every role alive on Zenoh
            if self.observe:
                self.observer = Observer(st, FLEET)
            st.compose("up", "-d", "--no-deps", "supervisor", timeout=300)
        except BaseException:
            self.__exit__()
            raise
        return self

    def wait_frame(self, k, timeout=60):
        return self.observer.wait_for(lambda e: e["ev"] == "truth" and e["k"] is not None and e["k"] >= k,
                                      timeout, f"frame {k}")

    def finish(self, timeout=120):
        code = self.stack.wait_exit("supervisor", timeout)
        self.events = self.observer.stop() if self.observer else []
        summary = json.loads(self.stack.read("/results/faults/summary.json"))
        return code, summary

    def __exit__(self, *exc):
        if self.observer is not None:
            self.observer.stop()
        self.stack.down()


def _truth(events):
    """[(t_arrival, k, q (m, 3))] of the observed truth messages, in frame order."""
    out = [(e["t"], e["k"], np.asarray(e["q"], float).reshape(-1, 3)) for e in events if e["ev"] == "truth"]
    return sorted(out, key=lambda x: x[1])


def _cmd_times(events, robot):
    return sorted(e["t"] for e in events if e["ev"] == "cmd" and e["i"] == robot)


def _stop_time(truth, robot, t_from, t_to):
    """Arrival time of the first frame after ``t_from`` from which robot's pose stays the same until ``t_to``."""
    i = robot - 1
    frames = [(t, q[i]) for t, _k, q in truth if t >= t_from - 1.0]
    for n in range(len(frames) - 1):
        t, q = frames[n]
        if t < t_from:
            continue
        rest = [p for tt, p in frames[n:] if tt <= t_to]
        if len(rest) >= 3 and all(np.array_equal(p, q) for p in rest):
            return t
    return None


def _moving_share(truth, robots, t_from, t_to):
    """Share of consecutive frame pairs in [t_from, t_to] in which each robot's pose changed."""
    seg = [q for t, _k, q in truth if t_from <= t <= t_to]
    out = {}
    for r in robots:
        moves = [not np.array_equal(a[r - 1], b[r - 1]) for a, b in zip(seg, seg[1:])]
        out[r] = sum(moves) / max(len(moves), 1)
    return out


def _rejoin_missing():
    """None when an agent started during a run joins it; else the missing capability (one line)."""
    from formation.agents import process as agent_process
    if not hasattr(agent_process.Agent, "rejoin"):
        return ("rejoin is missing (issue 8): a (re)started agent does not join the run in progress "
                "(no Agent.rejoin asking the supervisor's config queryable), so `docker start` cannot rejoin yet")
    return None


@pytest.fixture(scope="module")
def killed_agent(base):
    """Realtime run; at ~3 s `docker kill` agent2, 3 s later `docker start` it again."""
    with FaultRun(base, "kill") as run:
        run.wait_frame(90)
        cid = run.stack.container("agent2")
        t_kill = time.time()
        sh(["docker", "kill", cid])
        t_kill_done = time.time()
        run.observer.wait_for(lambda e: e["ev"] == "alive" and e["key"].endswith("/agent/2") and not e["up"],
                              10, "agent 2's liveliness token to go")
        time.sleep(max(0.0, t_kill + 3.0 - time.time()))
        t_start = time.time()
        sh(["docker", "start", cid])
        code, summary = run.finish()
        return {"code": code, "summary": summary, "events": run.events, "t_kill": t_kill, "t_kill_done": t_kill_done,
                "t_start": t_start,
                "logs": run.stack.logs()}


def test_docker_kill_agent_stops_its_body_and_the_others_finish(killed_agent):
    d = killed_agent
    truth = _truth(d["events"])
    summary = d["summary"]
    assert summary["frames"] == int(round(14.0 / DT))
    assert summary["tracker"]["frames_done"] == summary["frames"], summary["tracker"]
    # the body of the killed robot stops within 0.5 s of its agent's last command (watchdog). Seen from
    # the host: plus the delivery of the frame that shows it and the realtime loop's jitter under load,
    # up to two frame periods (measured 0.49-0.53 s on the loaded 2-core machine)
    last = [t for t in _cmd_times(d["events"], 2) if t < d["t_start"]][-1]
    assert last <= d["t_kill_done"], "robot 2 still sent commands after `docker kill` returned"
    t_stop = _stop_time(truth, 2, last, d["t_start"])
    assert t_stop is not None, "robot 2's body never stopped after its agent was killed"
    TIMINGS["kill_last_command_to_body_stopped_s"] = round(t_stop - last, 3)
    TIMINGS["kill_call_to_body_stopped_s"] = round(t_stop - d["t_kill"], 3)
    assert t_stop - last <= 0.5 + 2 * DT, f"robot 2 stopped {t_stop - last:.3f} s after its last command"
    # it had been moving under its agent until the kill
    before = _moving_share(truth, [2], d["t_kill"] - 2.0, d["t_kill"])
    assert before[2] > 0.9, before
    # the others keep moving under their agents' commands all through the fault, to the end
    during = _moving_share(truth, [1, 3, 4], d["t_kill"], truth[-1][0])
    assert all(v > 0.9 for v in during.values()), during
    for r in (1, 3, 4):
        cmds = _cmd_times(d["events"], r)
        assert len(cmds) >= 0.95 * summary["frames"], (r, len(cmds), summary["frames"])
        TIMINGS.setdefault("kill_others_max_cmd_gap_s", {})[r] = round(float(np.diff(cmds).max()), 3)
    lost = [e["event"] for e in summary["events"] if "agent 2" in e["event"] and "lost" in e["event"]]
    assert lost, f"the summary's events do not say agent 2 was lost: {summary['events']}"
    assert summary["tracker"].get("watchdog_stops", 0) >= 1, summary["tracker"]


def test_docker_start_agent_rejoins_within_1s(killed_agent):
    missing = _rejoin_missing()
    if missing:
        pytest.skip(missing)
    d = killed_agent
    ev = d["events"]
    back = [e["t"] for e in ev if e["ev"] == "alive" and e["key"].endswith("/agent/2") and e["up"]
            and e["t"] > d["t_start"]]
    assert back, "agent 2's liveliness token did not come back after `docker start`"
    resumed = [t for t in _cmd_times(ev, 2) if t > back[0]]
    assert resumed, f"robot 2 got no command after it came back:\n{d['logs']}"
    TIMINGS["start_to_alive_s"] = round(back[0] - d["t_start"], 3)
    TIMINGS["alive_to_commands_s"] = round(resumed[0] - back[0], 3)
    assert resumed[0] - back[0] <= 1.0, f"commands resumed {resumed[0] - back[0]:.3f} s after agent 2 came back"
    truth = _truth(ev)
    after = _moving_share(truth, [2], resumed[0] + 0.2, truth[-1][0])
    assert after[2] > 0.9, f"robot 2 does not move again under its agent: {after}"


# ---------------------------------------------------------------- network cut
def _record(stack, name="faults"):
    import io
    with np.load(io.BytesIO(stack.read(f"/results/{name}/record.npz"))) as z:
        return {k: z[k] for k in z.files}


def _frame_at(truth, t):
    """The frame the tracker published last before host time t."""
    ks = [k for tt, k, _q in truth if tt <= t]
    return max(ks) if ks else 0


def test_network_disconnect_agent_3s_stops_it_others_keep_formation_then_rejoins(base):
    with FaultRun(base, "cut") as run:
        run.wait_frame(90)
        cid = run.stack.container("agent3")
        t_cut = time.time()
        sh(["docker", "network", "disconnect", run.stack.network, cid])
        t_cut_done = time.time()
        time.sleep(max(0.0, t_cut + 3.0 - time.time()))
        t_back = time.time()
        sh(["docker", "network", "connect", run.stack.network, cid])
        code, summary = run.finish()
        rec = _record(run.stack)
        logs = run.stack.logs()
    ev = run.events
    truth = _truth(ev)
    assert code == 0 and summary["error"] is None, (summary["error"], logs)
    assert summary["tracker"]["frames_done"] == summary["frames"]
    # the cut robot is stopped by the watchdog within 0.5 s of its last command (slack as above:
    # two frame periods for delivery and jitter as seen from the host)
    last = [t for t in _cmd_times(ev, 3) if t < t_back][-1]
    assert t_cut - 0.5 <= last <= t_cut_done + 0.1, (t_cut, last, t_cut_done)
    t_stop = _stop_time(truth, 3, last, t_back)
    assert t_stop is not None, "robot 3 kept moving while its agent was cut off"
    TIMINGS["cut_last_command_to_body_stopped_s"] = round(t_stop - last, 3)
    TIMINGS["cut_call_to_body_stopped_s"] = round(t_stop - t_cut, 3)
    assert t_stop - last <= 0.5 + 2 * DT, f"robot 3 stopped {t_stop - last:.3f} s after its last command"
    # the others keep formation: commanded and moving all along, formation errors among them small
    during = _moving_share(truth, [1, 2, 4], t_cut, t_back)
    assert all(v > 0.9 for v in during.values()), during
    k0, k1 = _frame_at(truth, t_cut), _frame_at(truth, t_back)
    pos, ref = rec["pose_true"][:, :, :2], rec["ref"][:, :, :2]
    err = pos - ref                                   # tracking error of each robot, (frames, m, 2)
    def formation_error(k):                          # robots 1, 2, 4: max |(p_i - p_j) - (r_i - r_j)|
        return max(float(np.linalg.norm(err[k, a] - err[k, b])) for a, b in ((0, 1), (0, 3), (1, 3)))
    worst = max(formation_error(k) for k in range(k0, k1 + 1))
    start = formation_error(k0)
    cut3 = float(np.linalg.norm(err[k1, 2]))
    TIMINGS["cut_formation_error_others_m"] = [round(start, 5), round(worst, 5), round(formation_error(k1), 5)]
    TIMINGS["cut_robot3_tracking_error_m"] = round(cut3, 4)
    assert start > 0.0 and worst < 0.01, \
        f"robots 1, 2, 4 lost formation during the cut: {start:.4f} m at the cut, worst {worst:.4f} m"
    assert cut3 > 0.1, f"robot 3 was not stopped (tracking error {cut3:.3f} m at the reconnect)"
    # then it rejoins: commands resume and its body follows its reference again
    resumed = [t for t in _cmd_times(ev, 3) if t > t_back]
    assert resumed, f"robot 3 got no command after the reconnect:\n{logs}"
    TIMINGS["reconnect_to_commands_s"] = round(resumed[0] - t_back, 3)
    assert resumed[0] - t_back <= 3.0, f"commands resumed {resumed[0] - t_back:.2f} s after the reconnect"
    after = _moving_share(truth, [3], resumed[0] + 0.2, truth[-1][0])
    assert after[3] > 0.9, after
    # the summary's events say all of it: robot 3 stopped by the watchdog, then moving again
    texts = [e["event"] for e in summary["events"]]
    assert any("robot 3 stopped by the watchdog" in t for t in texts), texts
    assert any("robot 3 moving again" in t for t in texts), texts
    t_stop_exp = [e["t"] for e in summary["events"] if e["event"].startswith("robot 3 stopped")][0]
    t_move_exp = [e["t"] for e in summary["events"] if e["event"].startswith("robot 3 moving")][0]
    assert 2.0 < t_move_exp - t_stop_exp < 3.0 + 3.0, (t_stop_exp, t_move_exp)


# ---------------------------------------------------------------- router restart (lockstep)
def _resume_missing():
    """None when the roles resume a run by themselves after the router comes back; else what is missing."""
    from formation.tracker import process as tracker_process
    if not hasattr(tracker_process, "RESEND_AFTER"):
        return ("resuming after a router restart is missing (issue 8): the tracker does not resend a lockstep "
                "frame whose commands were lost with the router (no tracker RESEND_AFTER), so a router restart "
                "ends a lockstep run")
    return None


def _router_up(stack):
    p = subprocess.run([sys.executable, "-m", "formation.health", "router", "--timeout", "1"],
                       env={**stack.host_env(), "FORMATION_LISTEN": stack.endpoint}, capture_output=True, timeout=20,
                       cwd=ROOT)
    return p.returncode == 0


def test_docker_restart_router_lockstep_resumes_within_1s_and_is_bit_identical(base, tmp_path):
    missing = _resume_missing()
    if missing:
        pytest.skip(missing)
    with FaultRun(base, "rtr", mode="lockstep", duration=60.0) as run:
        run.wait_frame(300)
        k_before = _frame_at(_truth(run.observer.events()), time.time())
        sh(["docker", "restart", "--time", "1", run.stack.container("router")])
        t_end = time.monotonic() + 30
        while not _router_up(run.stack):
            assert time.monotonic() < t_end, "the router did not come back within 30 s"
            time.sleep(0.05)
        t_return = time.time()
        code, summary = run.finish(timeout=300)
        cfg = run.cfg_dir / "faults.toml"
        ref_out = tmp_path / "ref"
        sh([sys.executable, "-m", "formation.cli", "reference", "--config", cfg, "--out", ref_out, "--no-figures"],
           cwd=ROOT, timeout=300)
    truth = _truth(run.events)
    later = [t for t, k, _q in truth if t > t_return and k > k_before]
    assert later, "no frame after the router came back"
    TIMINGS["router_return_to_frames_s"] = round(later[0] - t_return, 3)
    assert later[0] - t_return <= 1.0, f"frames resumed {later[0] - t_return:.3f} s after the router's return"
    assert code == 0 and summary["error"] is None, summary["error"]
    want = json.loads((ref_out / "summary.json").read_text())
    for key in ("P_ind", "P_form", "P_total", "per_robot"):
        assert summary[key] == want[key], f"{key}: compose {summary[key]!r}, reference {want[key]!r}"


# ---------------------------------------------------------------- no keys, no say
def _security_missing():
    p = subprocess.run([sys.executable, "-m", "formation.cli", "keys", "--help"], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    if p.returncode != 0:
        return ("`formation keys` is missing (issue 9: keys, mutual TLS, router access control), so the compose "
                "stack is not secure by default yet")
    return None


ATTACKER = r"""
import json, sys, time, zenoh, msgpack
fleet = sys.argv[1]
report = {"connected": [], "published": 0, "run_ids": []}
t_end = time.time() + float(sys.argv[2])
while time.time() < t_end:
    for ep in ("tcp/router:7447", "tls/router:7447", "quic/router:7447"):
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([ep]))
        conf.insert_json5("connect/timeout_ms", "1000")
        conf.insert_json5("connect/exit_on_failure", "true")
        try:
            s = zenoh.open(conf)
        except Exception:
            continue
        if ep not in report["connected"]:
            report["connected"].append(ep)
        root = f"formation/{fleet}"
        runs = []
        for r in s.get(f"{root}/config", timeout=1.0):
            if r.ok is not None:
                try:
                    runs.append(msgpack.unpackb(r.ok.payload.to_bytes())["r"])
                except Exception:
                    pass
        report["run_ids"] = sorted(set(report["run_ids"]) | set(runs))
        for run in runs or ["x"]:
            for key, msg in ((f"{root}/run", {"r": run, "op": "abort", "why": "forged"}),
                             (f"{root}/perturb", {"r": run, "op": "perturb", "seq": "f0",
                                                 "list": [{"t": 0.0, "robot": 1, "offset": [0.5, 0.0, 0.0]}]})):
                s.put(key, msgpack.packb(msg))
                report["published"] += 1
        s.close()
    time.sleep(0.2)
print(json.dumps(report))
"""


def test_container_without_keys_cannot_publish_anything_accepted(base, tmp_path):
    missing = _security_missing()
    if missing:
        pytest.skip(missing)
    with FaultRun(base, "nokey", mode="lockstep", duration=60.0, observe=False) as run:
        attacker = subprocess.Popen(["docker", "run", "--rm", "--network", run.stack.network, "--entrypoint", "python",
                                     IMAGE, "-c", ATTACKER, FLEET, "25"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True)
        out, err = attacker.communicate(timeout=120)
        code, summary = run.finish(timeout=300)
        cfg = run.cfg_dir / "faults.toml"
        ref_out = tmp_path / "ref"
        sh([sys.executable, "-m", "formation.cli", "reference", "--config", cfg, "--out", ref_out, "--no-figures"],
           cwd=ROOT, timeout=300)
    report = json.loads(out.strip().splitlines()[-1])
    assert code == 0 and summary["error"] is None, (summary["error"], report)
    assert summary["tracker"].get("perturbations_applied") in ([], None), summary["tracker"]
    want = json.loads((ref_out / "summary.json").read_text())
    for key in ("P_ind", "P_form", "P_total", "per_robot"):
        assert summary[key] == want[key], f"{key} changed under a key-less container: {report}"
    assert not report["run_ids"], f"a key-less container read the run in progress: {report}"
