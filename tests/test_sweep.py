"""Sweeps (formation.sweep): expansion, validation, outputs and the `formation sweep` command.

Everything here runs on the in-process reference loop (run_reference / --runner reference), with
short runs, so it is fast.
"""
from __future__ import annotations

import csv
import io
import json
import os
import tomllib

import numpy as np
import pytest

from conftest import run_formation
from formation import config, sweep
from formation.config import ConfigError

PNG = b"\x89PNG\r\n\x1a\n"

BASE = """
[experiment]
duration = 1.0
fleet = "t"
[[initial]]
robot = 1
offset = [-0.1, 0.0, 0.0]
[[perturbation]]
t = 0.5
robot = 2
offset = [0.0, 0.05, 0.0]
"""


def expand(text):
    return sweep.expand(tomllib.loads(text))


# ---------------------------------------------------------------- expansion
def test_cross_product_counts_names_and_values():
    base, specs = expand(BASE + """
[sweep]
topologies = ["A", "B", "C"]
share_every = [1, 5]
delay_frames = [0, 2]
loss = [0.0]
latency = [0.0, 0.1]
[[sweep.case]]
name = "ic1"
[[sweep.case]]
name = "ic2"
""")
    assert len(specs) == 3 * 2 * 2 * 2 * 1 * 2
    names = [s.name for s in specs]
    assert len(set(names)) == len(names)
    assert all(s.cfg["experiment"]["name"] == s.name for s in specs)
    assert all(sweep._SAFE.match(n) for n in names)
    # order: case, topology, then the axes with the last fastest; single-valued axes stay out of names
    assert names[:4] == ["A-ic1-share1-delay0-lat0", "A-ic1-share1-delay0-lat0.1",
                         "A-ic1-share1-delay2-lat0", "A-ic1-share1-delay2-lat0.1"]
    s = next(s for s in specs if s.name == "C-ic2-share5-delay2-lat0.1")
    assert (s.topology, s.case) == ("C", "ic2")
    assert s.comm == {"share_every": 5, "delay_frames": 2, "loss": 0.0, "latency": 0.1}
    assert s.cfg["communication"] == {"share_every": 5, "delay_frames": 2, "loss": 0.0, "trigger": "periodic",
                                      "event_c0": 0.0, "event_c1": 0.0, "event_alpha": 0.0}
    assert s.cfg["arena"]["latency"] == 0.1
    assert s.cfg["topology"]["preset"] == "C"
    assert "sweep" not in base and "sweep" not in s.cfg
    # every spec is a valid resolved config in its own right (what travels to the runtime)
    for s in specs[:3]:
        assert config.with_overrides(json.loads(json.dumps(s.cfg))) == s.cfg


def test_no_cases_no_axes_and_no_sweep_table():
    _, specs = expand(BASE + '[sweep]\ntopologies = ["B", "D"]\n')
    assert [(s.name, s.case, s.comm) for s in specs] == [("B", "base", {}), ("D", "base", {})]
    _, specs = expand(BASE + '[topology]\npreset = "E"\n')
    assert [(s.name, s.topology) for s in specs] == [("E", "E")]


def test_generators_edge_lists_and_tables():
    _, specs = expand(BASE + """
[sweep]
topologies = ["ring", ["1->2", "2->3"], {label = "pair", edges = ["1->2"]},
              {generator = "k-nearest", k = 2}, {preset = "F"}]
""")
    labels = [s.topology for s in specs]
    assert labels == ["ring", "edges:1->2,2->3", "pair", "k-nearest(k=2)", "F"]
    assert [s.name for s in specs] == ["ring", "edges_1to2_2to3", "pair", "k-nearest_k_2", "F"]
    assert specs[1].cfg["topology"]["edges"] == ["1->2", "2->3"]
    assert specs[3].cfg["topology"]["k"] == 2


def test_case_replaces_only_the_lists_it_gives():
    _, specs = expand(BASE + """
[sweep]
topologies = ["A"]
[[sweep.case]]
name = "init-only"
initial = [{robot = 3, offset = [0.0, 0.1, 0.2]}]
[[sweep.case]]
name = "pert-only"
perturbation = [{t = 0.2, robot = 4, pose = [0.0, 0.0, 1.0]}, {t = 0.1, robot = 1, offset = [0.1, 0.0, 0.0]}]
[[sweep.case]]
name = "neither"
[[sweep.case]]
name = "cleared"
initial = []
perturbation = []
""")
    by = {s.case: s.cfg for s in specs}
    top_init = [{"robot": 1, "offset": [-0.1, 0.0, 0.0]}]
    top_pert = [{"t": 0.5, "robot": 2, "offset": [0.0, 0.05, 0.0], "pose": None}]
    assert by["init-only"]["initial"] == [{"robot": 3, "offset": [0.0, 0.1, 0.2]}]
    assert by["init-only"]["perturbation"] == top_pert
    assert by["pert-only"]["initial"] == top_init
    assert [(p["t"], p["robot"]) for p in by["pert-only"]["perturbation"]] == [(0.1, 1), (0.2, 4)]
    assert by["pert-only"]["perturbation"][1]["pose"] == [0.0, 0.0, 1.0]
    assert by["neither"]["initial"] == top_init and by["neither"]["perturbation"] == top_pert
    assert by["cleared"]["initial"] == [] and by["cleared"]["perturbation"] == []


@pytest.mark.parametrize("snippet, message", [
    ('[sweep]\nbogus = 1\n', "sweep.bogus: unknown key"),
    ('[sweep]\ntopologies = []\n', "sweep.topologies: expected a non-empty list"),
    ('[sweep]\ntopologies = ["A", "Z"]\n', "sweep.topologies[1]: unknown topology 'Z'"),
    ('[sweep]\ntopologies = ["B", "B"]\n', "sweep.topologies[1]: duplicate topology 'B'"),
    ('[sweep]\ntopologies = [["1->2", "9->1"]]\n', "sweep.topologies[0][1]: edge '9->1' names robot 9"),
    ('[sweep]\ntopologies = [{preset = "Q"}]\n', "sweep.topologies[0].preset: unknown preset 'Q'"),
    ('[sweep]\ntopologies = [{preset = "A", edges = ["1->2"]}]\n', "sweep.topologies[0]: give one of preset"),
    ('[sweep]\ntopologies = [{colour = "red"}]\n', "sweep.topologies[0].colour: unknown key"),
    ('[sweep]\ntopologies = [7]\n', "sweep.topologies[0]: expected a preset letter"),
    ('[sweep]\nshare_every = [1, 0]\n', "sweep.share_every[1]: must be >= 1"),
    ('[sweep]\nshare_every = [2, 2]\n', "sweep.share_every[1]: duplicate value 2"),
    ('[sweep]\ndelay_frames = [1.5]\n', "sweep.delay_frames[0]: expected an integer"),
    ('[sweep]\ndelay_frames = 3\n', "sweep.delay_frames: expected a non-empty list"),
    ('[sweep]\nloss = [0.1, 1.0]\n', "sweep.loss[1]: must be a probability"),
    ('[sweep]\nlatency = [-0.1]\n', "sweep.latency[0]: must be >= 0"),
    ('[sweep]\nlatency = [nan]\n', "sweep.latency[0]: must be finite"),
    ('[sweep.case]\nname = "x"\n', "sweep.case: expected an array of tables"),
    ('[[sweep.case]]\ninitial = []\n', "sweep.case[0]: needs a name"),
    ('[[sweep.case]]\nname = "a b"\n', "sweep.case[0].name: expected a name"),
    ('[[sweep.case]]\nname = "a"\n[[sweep.case]]\nname = "a"\n', "sweep.case[1].name: duplicate case name 'a'"),
    ('[[sweep.case]]\nname = "a"\noffset = [0, 0, 0]\n', "sweep.case[0].offset: unknown key"),
    ('[[sweep.case]]\nname = "a"\n[[sweep.case]]\nname = "b"\ninitial = [{robot = 7, offset = [0, 0, 0]}]\n',
     "sweep.case[1].initial[0].robot: robot 7 does not exist"),
    ('[[sweep.case]]\nname = "a"\ninitial = [{robot = 1, offset = [0, 0]}]\n',
     "sweep.case[0].initial[0].offset: expected three numbers"),
    ('[[sweep.case]]\nname = "a"\nperturbation = [{robot = 1, offset = [0, 0, 0]}]\n',
     "sweep.case[0].perturbation[0]: needs t"),
    ('[[sweep.case]]\nname = "a"\nperturbation = {t = 1}\n', "sweep.case[0].perturbation: expected an array"),
    ('[gains]\nkp = -1.0\n[sweep]\ntopologies = ["A"]\n', "gains.kp: must be >= 0"),
    ('[sweeps]\ntopologies = ["A"]\n', "sweeps: unknown table"),
])
def test_validation_errors_name_the_key(snippet, message):
    with pytest.raises(ConfigError) as exc:
        expand("[experiment]\nduration = 1.0\n" + snippet)
    text = str(exc.value)
    assert message in text, text
    assert "\n" not in text


def test_too_many_runs_rejected_before_expanding():
    with pytest.raises(ConfigError, match=r"^sweep: \d+ runs"):
        expand(BASE + "[sweep]\ntopologies = ['A', 'B']\nshare_every = [%s]\ndelay_frames = [%s]\n"
               % (",".join(map(str, range(1, 101))), ",".join(map(str, range(60)))))


def test_load_sweep_reads_files_and_reports_unreadable(write_toml, tmp_path):
    path = write_toml(BASE + '[sweep]\ntopologies = ["A", "B"]\n')
    base, specs = sweep.load_sweep(path)
    assert base["experiment"]["fleet"] == "t" and len(specs) == 2
    with pytest.raises(ConfigError, match="cannot read"):
        sweep.load_sweep(str(tmp_path / "missing.toml"))


# ---------------------------------------------------------------- outputs
SMALL = """
[experiment]
duration = 1.5
fleet = "t"
[[initial]]
robot = 1
offset = [-0.1, 0.05, 0.0]
[sweep]
topologies = ["A", "B", "E"]
share_every = [1, 3]
[[sweep.case]]
name = "c1"
[[sweep.case]]
name = "c2"
initial = [{robot = 2, offset = [0.0, 0.1, 0.3]}]
perturbation = [{t = 0.8, robot = 3, offset = [0.0, -0.1, 0.0]}]
"""


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    _, specs = sweep.expand(tomllib.loads(SMALL))
    calls = []
    summaries = sweep.run_sweep_reference(specs, out, progress=lambda *a: calls.append(a), figures=False)
    rows = [sweep.row(s, m) for s, m in zip(specs, summaries)]
    written = sweep.write_outputs(out, rows, sweep.run_dirs(out, specs))
    return out, specs, summaries, rows, written, calls


def test_sweep_json_matches_the_run_summaries(small_sweep):
    out, specs, summaries, rows, _, _ = small_sweep
    doc = json.loads((out / "sweep.json").read_text())
    assert list(doc) == ["runs"]
    runs = doc["runs"]
    assert [r["name"] for r in runs] == [s.name for s in specs]
    for r, spec in zip(runs, specs):
        for key in ("topology", "case", "P_ind", "P_form", "P_total", "bandwidth", "name", "comm",
                    "share_every", "delay_frames", "loss", "latency"):
            assert key in r
        on_disk = json.loads((out / "runs" / spec.name / "summary.json").read_text())
        assert (r["topology"], r["case"], r["comm"]) == (spec.topology, spec.case, spec.comm)
        for key in ("P_ind", "P_form", "P_total", "frames", "per_robot"):
            assert r[key] == on_disk[key]
        assert r["bandwidth"] == on_disk["bandwidth"]
        assert r["share_every"] == on_disk["config"]["communication"]["share_every"] == spec.comm["share_every"]
        assert on_disk["config"]["experiment"]["name"] == spec.name
        assert r["predicted"]["stable"] is True


def test_sweep_csv_has_one_flat_row_per_run(small_sweep):
    out, specs, _, rows, _, _ = small_sweep
    with open(out / "sweep.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(specs)
    for line, r in zip(table, rows):
        assert line["name"] == r["name"] and line["topology"] == r["topology"] and line["case"] == r["case"]
        assert int(line["share_every"]) == r["share_every"]
        for key in ("P_ind", "P_form", "P_total"):
            assert float(line[key]) == pytest.approx(r[key], rel=1e-12)
        for key in ("error_delivered_bytes_per_s", "error_payload_bytes_per_s", "error_msgs_per_s"):
            assert float(line[key]) == pytest.approx(r["bandwidth"][key], rel=1e-12)
        assert int(line["edges"]) == r["bandwidth"]["edges"]
        assert float(line["P_ind_robot1"]) == pytest.approx(r["per_robot"][0], rel=1e-12)


def test_figures_are_written_and_are_pngs(small_sweep):
    out, _, _, _, written, _ = small_sweep
    expected = {"paths-c1.png", "paths-c1-start.png", "paths-c2.png", "paths-c2-start.png",
                "indicators-c1.png", "indicators-c2.png", "indicators.png", "bandwidth.png", "tradeoff-share.png"}
    names = {os.path.basename(p) for p in written if p.endswith(".png")}
    assert names == expected
    for name in expected:
        data = (out / name).read_bytes()
        assert data[:8] == PNG and len(data) > 10_000, name
    assert not (out / "delay.png").exists()        # delay_frames does not vary here


def test_progress_hook_is_called_per_run(small_sweep):
    _, specs, _, _, _, calls = small_sweep
    finished = [c for c in calls if len(c) == 2]
    assert [c for c, _ in finished] == list(range(1, len(specs) + 1))
    assert [n for _, n in finished] == [s.name for s in specs]


def test_format_table(small_sweep):
    _, specs, _, rows, _, _ = small_sweep
    text = sweep.format_table(rows)
    lines = text.splitlines()
    assert lines[0].split() == ["topology", "case", "share_every", "P_ind", "P_form", "P_total", "delivered", "B/s"]
    assert len(lines) == 2 + len(specs)
    first = lines[2].split()
    assert first[:3] == ["A", "c1", "1"] and first[-1] == "0"
    assert float(first[3]) == pytest.approx(rows[0]["P_ind"], abs=6e-5)
    md = sweep.markdown_table(rows)
    assert md.count("\n") == 1 + len(specs) and md.startswith("| topology | case | share_every |")


def test_delay_figure_marks_predicted_instability(tmp_path):
    """kp_c = 8 makes the directed ring unstable from 3 frames of neighbour delay on."""
    from formation import scenario, stability
    from formation.controller import Gains
    _, specs = expand("""
[experiment]
duration = 1.0
[gains]
kp_coupling = 8.0
[[initial]]
robot = 1
offset = [0.05, 0.05, 0.0]
[sweep]
topologies = ["F"]
delay_frames = [0, 2, 4]
""")
    summaries = sweep.run_sweep_reference(specs, tmp_path, figures=False)
    rows = [sweep.row(s, m) for s, m in zip(specs, summaries)]
    assert [r["predicted"]["stable"] for r in rows] == [True, True, False]
    cfg = specs[0].cfg
    expected = stability.critical_delay(scenario.adjacency(cfg), Gains.from_config(cfg["gains"]),
                                        scenario.frame_period(cfg), 4)
    assert expected == 3 and sweep.critical_delay(cfg, [0, 2, 4]) == 3
    sweep.write_outputs(tmp_path, rows, sweep.run_dirs(tmp_path, specs))
    assert (tmp_path / "delay.png").read_bytes()[:8] == PNG


# ---------------------------------------------------------------- progress bar
class _Stream(io.StringIO):
    def __init__(self, tty):
        super().__init__()
        self._tty = tty

    def isatty(self):
        return self._tty


def test_progress_bar_line_per_run_when_not_a_tty():
    s = _Stream(False)
    bar = sweep.ProgressBar(3, stream=s)
    bar(0, "A", 10, 100)            # within-run progress: silent without a TTY
    bar.update(1, "A")
    bar(2, "B")
    bar.close()
    lines = s.getvalue().splitlines()
    assert len(lines) == 2 and lines[0].startswith("sweep: 1/3 A done") and "\r" not in s.getvalue()


def test_progress_bar_redraws_one_line_on_a_tty():
    s = _Stream(True)
    bar = sweep.ProgressBar(4, stream=s, width=8)
    bar(0, "A", 50, 100)
    bar(2, "B")
    bar.close()
    text = s.getvalue()
    assert text.count("\r") == 2 and text.endswith("\n") and text.count("\n") == 1
    assert "[#.......] 0/4" in text and "[####....] 2/4" in text and "(frame 50/100)" in text


# ---------------------------------------------------------------- the command
def test_command_reference_runner(write_toml, tmp_path, capsys):
    path = write_toml(SMALL.replace("duration = 1.5", "duration = 0.5"))
    out = tmp_path / "out"
    rc = sweep.main(["--config", path, "--out", str(out), "--runner", "reference", "--no-run-figures"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert printed.splitlines()[0].split()[:3] == ["topology", "case", "share_every"]
    assert len(printed.splitlines()) == 2 + 12
    runs = json.loads((out / "sweep.json").read_text())["runs"]
    assert len(runs) == 12
    for r in runs:
        assert (out / "runs" / r["name"] / "summary.json").is_file()
        assert (out / "runs" / r["name"] / "record.npz").is_file()
        assert not (out / "runs" / r["name"] / "paths.png").exists()
    with np.load(out / "runs" / runs[0]["name"] / "record.npz") as z:
        assert z["xi"].shape == (15, 4, 4)


def test_command_reports_bad_sweep_in_one_line(write_toml, tmp_path, capsys):
    path = write_toml("[sweep]\nshare_every = [0]\n")
    rc = sweep.main(["--config", path, "--out", str(tmp_path / "o"), "--runner", "reference"])
    err = capsys.readouterr().err
    assert rc == 2 and err.strip() == "formation: error: sweep.share_every[0]: must be >= 1, got 0"
    assert not (tmp_path / "o").exists()


def test_add_sweep_parser_registers_the_subcommand():
    import argparse
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    sweep.add_sweep_parser(sub)
    args = p.parse_args(["sweep", "--config", "f.toml", "--out", "d"])
    assert (args.command, args.runner, args.func) == ("sweep", "distributed", sweep.cmd_sweep)
    assert p.parse_args(["sweep", "--config", "f", "--out", "d", "--runner", "reference"]).runner == "reference"
    with pytest.raises(SystemExit):
        p.parse_args(["sweep", "--config", "f", "--out", "d", "--runner", "magic"])


def test_distributed_sweep_reuses_processes_and_equals_reference(write_toml, tmp_path):
    """`formation sweep` on the Zenoh system: one set of processes for every run, every run equal
    to the reference runner (lockstep), and the same sweep.json rows."""
    text = BASE.replace("duration = 1.0", "duration = 2.0").replace('fleet = "t"', 'fleet = "sweeptest"')
    path = write_toml(text + '[sweep]\ntopologies = ["A", "F"]\nshare_every = [1, 3]\n'
                             '[[sweep.case]]\nname = "c1"\n[[sweep.case]]\nname = "c2"\n'
                             'initial = [{robot = 4, offset = [0.05, 0.05, 0.2]}]\n')
    dist, ref = tmp_path / "dist", tmp_path / "ref"
    p = run_formation(["sweep", "--config", path, "--out", str(dist)], timeout=180)
    assert p.returncode == 0, p.stdout + p.stderr
    assert run_formation(["sweep", "--config", path, "--out", str(ref), "--runner", "reference",
                          "--no-figures", "--no-run-figures"]).returncode == 0
    got = json.loads((dist / "sweep.json").read_text())["runs"]
    want = json.loads((ref / "sweep.json").read_text())["runs"]
    assert [r["name"] for r in got] == [r["name"] for r in want] and len(got) == 8
    for a, b in zip(got, want):
        for key in ("P_ind", "P_form", "P_total"):
            assert a[key] == pytest.approx(b[key], rel=1e-9, abs=0), (a["name"], key)
        assert a["bandwidth"]["error_delivered_bytes_per_s"] == b["bandwidth"]["error_delivered_bytes_per_s"]
    # the same agent processes served every run
    pids = {json.dumps(sorted((q["role"], q["pid"]) for q in json.loads((dist / "runs" / r["name"] / "summary.json")
                                                                       .read_text())["processes"]
                              if q["role"] != "supervisor")) for r in got}
    assert len(pids) == 1
    assert (dist / "sweep.csv").exists() and any(dist.glob("*.png"))
