"""The TOML configuration (docs/design.md, "Configuration"): defaults, and every kind of bad input rejected with its key."""
from __future__ import annotations

import pytest
from conftest import resolved, run_formation

from formation import cli, config
from formation.config import ConfigError

DESIGN_EXAMPLE = """
[experiment]
name = "paper-1"
duration = 60.0          # s of experiment time
mode = "lockstep"        # or "realtime"
seed = 1
fleet = "demo"           # key namespace, so several runs can share a router
mu_ind = 1.0
mu_form = 1.0

[arena]
camera_rate = 30.0       # Hz = control rate
noise_position = 0.0     # m, std
noise_heading = 0.0      # rad, std
latency = 0.0            # s, camera delay (realtime)
dropout = 0.0            # probability a robot is missing from a frame
wheel_speed_max = 0.129  # m/s; 0 = no limit
axle_length = 0.053

[gains]
kp = 1.0
kd = 2.0
kp_coupling = 4.0
kd_coupling = 1.0

[topology]
preset = "B"             # A..F for four robots, or:
# edges = ["1->2", "2->3"]   # robot 2 receives from robot 1, ...

[trajectory]
kind = "platoon-rectangle"
robots = 4
speed = 0.09
length_x = 1.0
length_y = 0.5
corner_radius = 0.25
spacing = 0.1

[[initial]]              # robots not listed start exactly on their reference
robot = 1
offset = [-0.15, 0.0, 0.0]   # dx, dy (m, world frame), dtheta (rad)

[[perturbation]]
t = 20.0
robot = 2
offset = [0.0, 0.1, 0.0]     # or pose = [x, y, theta]
"""


def test_design_example_resolves(write_toml):
    cfg = config.load(write_toml(DESIGN_EXAMPLE))
    assert cfg["experiment"]["duration"] == 60.0 and cfg["experiment"]["mode"] == "lockstep"
    assert cfg["gains"] == {"kp": [1.0, 1.0], "kd": [2.0, 2.0], "kp_coupling": [4.0, 4.0], "kd_coupling": [1.0, 1.0]}
    assert cfg["topology"]["preset"] == "B"
    assert cfg["initial"] == [{"robot": 1, "offset": [-0.15, 0.0, 0.0]}]
    assert cfg["perturbation"] == [{"t": 20.0, "robot": 2, "offset": [0.0, 0.1, 0.0], "pose": None}]


def test_defaults_are_the_design_values():
    cfg = resolved({})
    assert cfg["arena"]["camera_rate"] == 30.0
    assert cfg["arena"]["wheel_speed_max"] == 0.129 and cfg["arena"]["axle_length"] == 0.053
    assert cfg["gains"]["kp"] == [1.0, 1.0] and cfg["gains"]["kd"] == [2.0, 2.0]
    assert cfg["gains"]["kp_coupling"] == [4.0, 4.0] and cfg["gains"]["kd_coupling"] == [1.0, 1.0]
    t = cfg["trajectory"]
    assert (t["kind"], t["robots"], t["speed"], t["length_x"], t["length_y"], t["corner_radius"], t["spacing"]) == \
        ("platoon-rectangle", 4, 0.09, 1.0, 0.5, 0.25, 0.1)
    assert cfg["experiment"]["mu_ind"] == 1.0 and cfg["experiment"]["mu_form"] == 1.0
    assert cfg["initial"] == [] and cfg["perturbation"] == []


def test_per_axis_gains_ints_and_perturbation_order():
    cfg = resolved({"gains": {"kp": [1, 2]}, "arena": {"camera_rate": 50},
                    "perturbation": [{"t": 9.0, "robot": 1, "pose": [0, 0, 0]},
                                     {"t": 2, "robot": 2, "offset": [0, 0.1, 0]}]})
    assert cfg["gains"]["kp"] == [1.0, 2.0]
    assert cfg["arena"]["camera_rate"] == 50.0 and isinstance(cfg["arena"]["camera_rate"], float)
    assert [p["t"] for p in cfg["perturbation"]] == [2.0, 9.0]


# each bad configuration, and the key its one-line error must name
BAD = [
    ("unknown-table", "[bogus]\nx = 1\n", "bogus"),
    ("unknown-key", "[gains]\nkpp = 1.0\n", "gains.kpp"),
    ("unknown-initial-key", "[[initial]]\nrobot = 1\noffset = [0.0, 0.0, 0.0]\nspeed = 1\n", "initial[0].speed"),
    ("string-for-number", '[gains]\nkp = "1"\n', "gains.kp"),
    ("bool-for-number", "[arena]\ncamera_rate = true\n", "arena.camera_rate"),
    ("bool-for-integer", "[trajectory]\nrobots = true\n", "trajectory.robots"),
    ("float-for-integer", "[trajectory]\nrobots = 4.0\n", "trajectory.robots"),
    ("array-for-number", "[experiment]\nduration = [60.0]\n", "experiment.duration"),
    ("date-for-number", "[experiment]\nduration = 1979-05-27\n", "experiment.duration"),
    ("string-for-robot", '[[initial]]\nrobot = "1"\noffset = [0.0, 0.0, 0.0]\n', "initial[0].robot"),
    ("initial-robot-5-of-4", "[[initial]]\nrobot = 5\noffset = [0.0, 0.0, 0.0]\n", "initial[0].robot"),
    ("initial-robot-0", "[[initial]]\nrobot = 0\noffset = [0.0, 0.0, 0.0]\n", "initial[0].robot"),
    ("perturbation-robot-5-of-4", "[[perturbation]]\nt = 1.0\nrobot = 5\noffset = [0.0, 0.0, 0.0]\n",
     "perturbation[0].robot"),
    ("edge-robot-9", '[topology]\nedges = ["1->2", "9->1"]\n', "topology.edges[1]"),
    ("edge-self-loop", '[topology]\nedges = ["2->2"]\n', "topology.edges[0]"),
    ("edge-syntax", '[topology]\nedges = ["1=>2"]\n', "topology.edges[0]"),
    ("negative-gain", "[gains]\nkd_coupling = -0.5\n", "gains.kd_coupling"),
    ("negative-axis-gain", "[gains]\nkp = [1.0, -1.0]\n", "gains.kp[1]"),
    ("three-axis-gain", "[gains]\nkp = [1.0, 1.0, 1.0]\n", "gains.kp"),
    ("inf", "[arena]\nnoise_position = inf\n", "arena.noise_position"),
    ("nan", "[experiment]\nduration = nan\n", "experiment.duration"),
    ("nan-gain", "[gains]\nkp = nan\n", "gains.kp"),
    ("minus-inf-offset", "[[initial]]\nrobot = 1\noffset = [0.0, -inf, 0.0]\n", "initial[0].offset[1]"),
    ("nan-perturbation-time", "[[perturbation]]\nt = nan\nrobot = 1\noffset = [0.0, 0.0, 0.0]\n",
     "perturbation[0].t"),
    ("overflowing-frame-count", "[experiment]\nduration = 1e308\n", "experiment.duration"),
    ("zero-rate", "[arena]\ncamera_rate = 0.0\n", "arena.camera_rate"),
    ("dropout-one", "[arena]\ndropout = 1.0\n", "arena.dropout"),
    ("bad-mode", '[experiment]\nmode = "fast"\n', "experiment.mode"),
    ("bad-preset", '[topology]\npreset = "G"\n', "topology.preset"),
    ("bad-generator", '[topology]\ngenerator = "lattice"\n', "topology.generator"),
    ("two-topologies", '[topology]\npreset = "B"\nedges = ["1->2"]\n', "topology"),
    ("bad-kind", '[trajectory]\nkind = "spiral"\n', "trajectory.kind"),
    ("bad-fleet", '[experiment]\nfleet = "a/b"\n', "experiment.fleet"),
    ("offset-and-pose", "[[perturbation]]\nt = 1.0\nrobot = 1\noffset = [0.0, 0.0, 0.0]\npose = [0.0, 0.0, 0.0]\n",
     "perturbation[0]"),
    ("neither-offset-nor-pose", "[[perturbation]]\nt = 1.0\nrobot = 1\n", "perturbation[0]"),
    ("short-offset", "[[initial]]\nrobot = 1\noffset = [0.0, 0.0]\n", "initial[0].offset"),
    ("duplicate-initial", "[[initial]]\nrobot = 2\noffset = [0.0, 0.0, 0.0]\n"
                          "[[initial]]\nrobot = 2\noffset = [0.1, 0.0, 0.0]\n", "initial[1].robot"),
    ("initial-not-array", "[initial]\nrobot = 1\n", "initial"),
    ("too-short", "[experiment]\nduration = 0.01\n", "experiment.duration"),
    ("bad-toml", "[gains\nkp = 1.0\n", "not valid TOML"),
    ("bad-toml-value", "[gains]\nkp = 1.0.0\n", "not valid TOML"),
]


@pytest.mark.parametrize("name,text,key", BAD, ids=[b[0] for b in BAD])
def test_bad_config_rejected_naming_the_key(name, text, key, write_toml):
    path = write_toml(text)
    with pytest.raises(ConfigError) as exc:
        config.load(path)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(key) or (key == "not valid TOML" and key in msg), msg
    # the same through the CLI, in process: exit 2, one line on stderr
    assert cli.main(["stability", "--config", path]) == 2


CLI_CASES = [b for b in BAD if b[0] in {
    "unknown-table", "unknown-key", "string-for-number", "bool-for-number", "initial-robot-5-of-4",
    "perturbation-robot-5-of-4", "edge-robot-9", "negative-gain", "inf", "nan", "bad-mode", "bad-preset",
    "offset-and-pose", "duplicate-initial", "bad-toml", "overflowing-frame-count"}]


@pytest.mark.parametrize("name,text,key", CLI_CASES, ids=[b[0] for b in CLI_CASES])
def test_cli_reports_bad_config_in_one_line(name, text, key, write_toml, tmp_path):
    path = write_toml(text)
    out = tmp_path / "out"
    p = run_formation(["reference", "--config", path, "--out", str(out)])
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = p.stderr.splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("formation: error: ")
    assert key in lines[0]
    assert "Traceback" not in p.stderr and p.stdout == ""
    assert not out.exists()                         # nothing started, nothing written


def test_cli_names_gains_kp(write_toml):
    p = run_formation(["stability", "--config", write_toml('[gains]\nkp = "fast"\n')])
    assert p.returncode == 2
    assert p.stderr.startswith("formation: error: gains.kp: ")


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        config.load(str(tmp_path / "nope.toml"))
