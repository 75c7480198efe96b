"""--mcap: run.mcap read back with the independent `mcap` reader (and mcap-protobuf-support).

Per channel, frames x robots messages; /robot/<i>/pose equals record.npz's pose_true, the error
and command channels equal xi and cmd, the metadata equal summary.json, /links add up to the
summary's per-link counts, and the last /indicators equal the summary's indicators: for the
reference, a lockstep run on the distributed system, and a sweep.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import Counter, defaultdict

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from runtime_helpers import ROOT, LiveSystem, run_cli, summary, write_config

CONFIG = """
[experiment]
name = "mcap"
duration = 3.0
fleet = "{fleet}"
[topology]
preset = "D"
[[initial]]
robot = 2
offset = [-0.1, 0.05, 0.2]
[[perturbation]]
t = 1.5
robot = 3
offset = [0.0, 0.08, 0.0]
"""

SWEEP = CONFIG + """
[sweep]
topologies = ["B", "E"]
share_every = [1, 3]
"""

PER_ROBOT = ("pose", "measured", "reference", "error", "cmd")


def read_mcap(path):
    """``(topic -> [(log_time, decoded)], metadata name -> dict, channel info)`` with the mcap reader."""
    out = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f)
        info = {c.topic: (c.message_encoding, reader.get_summary().schemas[c.schema_id].name)
                for c in reader.get_summary().channels.values()}
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                msg = json.loads(message.data)
            else:
                msg = _decode_pb(schema, message.data)
            out[channel.topic].append((message.log_time, msg))
        f.seek(0)
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    return out, meta, info


_factory = DecoderFactory()
_decoders = {}


def _decode_pb(schema, data):
    """Protobuf messages decoded by mcap-protobuf-support from the schema stored in the file."""
    if schema.name not in _decoders:
        _decoders[schema.name] = _factory.decoder_for("protobuf", schema)
    return _decoders[schema.name](data)


def supervise(system, cfg, out, *extra, timeout=180):
    """`formation supervisor` on a LiveSystem with extra flags; returns the finished process."""
    return subprocess.run([sys.executable, "-m", "formation.cli", "supervisor", "--config", str(cfg), "--out",
                           str(out), "--connect", system.endpoint, "--wait", "30", *extra],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def theta_of(q):
    return 2.0 * math.atan2(q.z, q.w)


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def check_run(d, robots):
    """Everything the recording promises, against record.npz and summary.json in ``d``."""
    rec = np.load(d / "record.npz")
    summ = summary(d)
    msgs, meta, info = read_mcap(d / "run.mcap")
    l = rec["t"].shape[0]
    assert l == summ["frames"]
    counts = Counter({t: len(v) for t, v in msgs.items()})
    for i in range(1, robots + 1):
        for c in PER_ROBOT:
            assert counts[f"/robot/{i}/{c}"] == l, (i, c, counts)
    assert counts["/scene"] == l and counts["/indicators"] == l
    assert info["/robot/1/pose"] == ("protobuf", "foxglove.PoseInFrame")
    assert info["/scene"] == ("protobuf", "foxglove.SceneUpdate")
    assert info["/events"] == ("protobuf", "foxglove.Log")
    assert info["/robot/1/error"][0] == "json" and info["/robot/1/cmd"][0] == "json"
    t_ns = np.round(rec["t"] * 1e9).astype(np.int64)
    for i in range(robots):
        got = msgs[f"/robot/{i + 1}/pose"]
        assert [lt for lt, _ in got] == t_ns.tolist()              # log time = t_k in ns
        xy = np.array([[m.pose.position.x, m.pose.position.y] for _, m in got])
        th = np.array([theta_of(m.pose.orientation) for _, m in got])
        assert np.array_equal(xy, rec["pose_true"][:, i, :2])       # float64 positions, bit for bit
        assert np.max(np.abs(wrap(th - rec["pose_true"][:, i, 2]))) < 1e-12
        assert all(m.frame_id == "world" for _, m in got)
        meas = msgs[f"/robot/{i + 1}/measured"]
        assert np.array_equal(np.array([[m.pose.position.x, m.pose.position.y] for _, m in meas]),
                              rec["pose_meas"][:, i, :2])
        err = msgs[f"/robot/{i + 1}/error"]
        assert np.array_equal(np.array([[e["e_x"], e["e_y"], e["de_x"], e["de_y"]] for _, e in err]), rec["xi"][:, i])
        assert [e["k"] for _, e in err] == list(range(l))
        cmd = msgs[f"/robot/{i + 1}/cmd"]
        assert np.array_equal(np.array([[c["v"], c["omega"]] for _, c in cmd]), rec["cmd"][:, i])
        ref = msgs[f"/robot/{i + 1}/reference"]
        assert np.array_equal(np.array([[m.pose.position.x, m.pose.position.y] for _, m in ref]), rec["ref"][:, i])
    # scene: one arrow per robot at the true pose, the edges of the topology
    first = msgs["/scene"][0][1]
    ids = {e.id for e in first.entities}
    assert {f"robot/{i + 1}" for i in range(robots)} <= ids and "edges" in (ids if summ["topology"]["edges"] else {"edges"})
    # metadata: the resolved config and the summary, as written to summary.json
    assert json.loads(meta["config"]["json"]) == summ["config"]
    assert json.loads(meta["summary"]["json"]) == summ
    # running indicators end on the summary's values
    last = msgs["/indicators"][-1][1]
    for key in ("P_ind", "P_form", "P_total"):
        assert abs(last[key] - summ[key]) <= 1e-12 * max(1.0, abs(summ[key])), key
    # /links: one second of experiment time each, adding up to the summary's per-link counts
    links = msgs["/links"]
    assert len(links) == math.ceil(l * summ["frame_period"] - 1e-9)
    total = defaultdict(float)
    for _, w in links:
        span = w["t1"] - w["t0"]
        for item in w["links"]:
            total[item["link"]] += item["msgs_per_s"] * span
    for item in summ["bandwidth"]["per_link"]:
        assert abs(total[item["link"]] - item["msgs"]) < 1e-6, item
    # events: the perturbation at its frame
    ev = [(lt, m.message) for lt, m in msgs["/events"]]
    assert any("perturbation: robot 3" in text and lt == t_ns[45] for lt, text in ev), ev
    return msgs, summ


def test_reference_mcap(tmp_path):
    cfg = write_config(tmp_path / "c.toml", CONFIG.format(fleet="mcap-ref"))
    run_cli("reference", "--config", cfg, "--out", tmp_path / "ref", "--no-figures", "--mcap")
    check_run(tmp_path / "ref", 4)


def test_no_mcap_without_the_flag(tmp_path):
    cfg = write_config(tmp_path / "c.toml", CONFIG.format(fleet="mcap-none"))
    run_cli("reference", "--config", cfg, "--out", tmp_path / "ref", "--no-figures")
    assert (tmp_path / "ref" / "summary.json").exists() and not (tmp_path / "ref" / "run.mcap").exists()


def test_lockstep_mcap_equals_reference_mcap(tmp_path):
    """A lockstep run on the distributed system with --mcap: the same checks, and the same poses as
    the reference's recording (lockstep is bit-identical)."""
    fleet = "mcap-lock"
    cfg = write_config(tmp_path / "c.toml", CONFIG.format(fleet=fleet))
    run_cli("reference", "--config", cfg, "--out", tmp_path / "ref", "--no-figures", "--mcap")
    system = LiveSystem(tmp_path, agents=4, fleet=fleet)
    try:
        p = supervise(system, cfg, tmp_path / "dist", "--mcap")
        assert p.returncode == 0, p.stderr
    finally:
        system.stop()
    dist, summ = check_run(tmp_path / "dist", 4)
    ref = read_mcap(tmp_path / "ref" / "run.mcap")[0]
    for i in range(1, 5):
        a = [(m.pose.position.x, m.pose.position.y, m.pose.orientation.z) for _, m in dist[f"/robot/{i}/pose"]]
        b = [(m.pose.position.x, m.pose.position.y, m.pose.orientation.z) for _, m in ref[f"/robot/{i}/pose"]]
        assert a == b
    assert summ["run_id"] and summ["mode"] == "lockstep"


def test_sweep_mcap_one_per_run(tmp_path):
    """`formation sweep --mcap` (reference runner and the distributed supervisor): D/runs/<name>/run.mcap."""
    fleet = "mcap-sweep"
    cfg = write_config(tmp_path / "s.toml", SWEEP.format(fleet=fleet))
    run_cli("sweep", "--config", cfg, "--out", tmp_path / "ref", "--runner", "reference", "--no-figures",
            "--no-run-figures", "--mcap")
    names = sorted(p.name for p in (tmp_path / "ref" / "runs").iterdir())
    assert names == ["B-share1", "B-share3", "E-share1", "E-share3"]
    for n in names:
        check_run(tmp_path / "ref" / "runs" / n, 4)
    system = LiveSystem(tmp_path, agents=4, fleet=fleet)
    try:
        p = supervise(system, cfg, tmp_path / "dist-mcap", "--mcap")
        assert p.returncode == 0, p.stderr
    finally:
        system.stop()
    for n in names:
        msgs, _ = check_run(tmp_path / "dist-mcap" / "runs" / n, 4)
        ref, _, _ = read_mcap(tmp_path / "ref" / "runs" / n / "run.mcap")
        assert ([m.pose.position.x for _, m in msgs["/robot/2/pose"]]
                == [m.pose.position.x for _, m in ref["/robot/2/pose"]])


def test_nothing_of_it_is_imported_when_off(tmp_path):
    """Without --mcap/--foxglove no process of the system imports foxglove or these modules."""
    cfg = write_config(tmp_path / "c.toml", CONFIG.format(fleet="mcap-off"))
    code = f"""
import sys
from formation import cli, launch, sweep, roles, results
import formation.supervisor.process, formation.agents.process, formation.tracker.process
cli.build_parser().parse_args(["run", "--config", "x", "--out", "y"])
assert cli.main(["reference", "--config", {str(cfg)!r}, "--out", {str(tmp_path / 'o')!r}, "--no-figures"]) == 0
bad = [m for m in ("foxglove", "mcap", "websockets", "formation.mcap_record", "formation.live",
                   "formation.foxglove_view", "formation.monitor") if m in sys.modules]
print("IMPORTED", bad)
assert not bad, bad
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "IMPORTED []" in p.stdout


def test_layout_file_is_current_and_names_recorded_topics(tmp_path):
    """docs/foxglove-layout.json is what tools/foxglove_layout.py builds, and every topic it shows is in run.mcap."""
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import foxglove_layout
    finally:
        sys.path.pop(0)
    committed = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    assert committed == foxglove_layout.build(4)
    text = json.dumps(committed)
    import re
    shown = {m.split(".")[0] for m in re.findall(r'"(/[a-z0-9_/]+(?:\.[a-z_A-Z.]+)?)"', text)}
    cfg = write_config(tmp_path / "c.toml", CONFIG.format(fleet="mcap-layout"))
    run_cli("reference", "--config", cfg, "--out", tmp_path / "ref", "--no-figures", "--mcap")
    msgs, _, _ = read_mcap(tmp_path / "ref" / "run.mcap")
    assert shown and shown <= set(msgs), shown - set(msgs)
    assert {"/scene", "/indicators", "/links", "/events", "/robot/4/error"} <= shown
    fields = {"e_x", "e_y"} | {"P_ind", "P_form", "P_total"}
    for path in re.findall(r'"/[a-z0-9_/]+\.([A-Za-z_]+)"', text):
        assert path in fields | {"links"}, path
    assert "links" in msgs["/links"][0][1]


def test_a_run_that_lost_a_robot_records_what_it_has_and_says_so(tmp_path):
    """Entries a realtime run lost are left out (nothing invented); /events names the loss."""
    from formation import config, mcap_record, results, scenario, simulation
    cfg = config.resolve(__import__("tomllib").loads(CONFIG.format(fleet="mcap-lost")))
    sc = scenario.build(cfg)
    rec = simulation.simulate(sc)
    summ = results.summarize(rec, sc, mode="realtime", run_id="abcd1234")
    lost_from = 40
    for name in ("pose_meas", "xi", "cmd", "zeta"):
        getattr(rec, name)[lost_from:, 2] = np.nan
    summ.update(events=[{"wall_s": lost_from * sc.dt, "event": "agent 3 lost (liveliness token gone)"}],
                missing_frames={"3": sc.frames - lost_from}, complete=False)
    mcap_record.write(tmp_path, rec, summ)
    msgs, meta, _ = read_mcap(tmp_path / "run.mcap")
    for c in ("measured", "error", "cmd"):
        assert len(msgs[f"/robot/3/{c}"]) == lost_from
        assert len(msgs[f"/robot/1/{c}"]) == sc.frames
    assert len(msgs["/robot/3/pose"]) == sc.frames            # the tracker still saw the body
    assert len(msgs["/indicators"]) == lost_from              # only frames with every robot
    events = [m.message for _, m in msgs["/events"]]
    assert any("agent 3 lost" in e for e in events) and any("missing frames: robot 3" in e for e in events)
    assert json.loads(meta["summary"]["json"])["complete"] is False
