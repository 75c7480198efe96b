"""The command line keeps its promises: one-line errors, --version, plain help, environment variables."""
from __future__ import annotations

import os
import re
import socket
import subprocess
import sys

import pytest

from formation import cli
from formation.supervisor.inject import describe
from runtime_helpers import ROOT

SUBCOMMANDS = ["reference", "stability", "run", "sweep", "router", "tracker", "agent", "supervisor", "perturb"]


def _formation(*argv, env=None, timeout=30):
    return subprocess.run([sys.executable, "-m", "formation.cli", *argv], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=env)


def test_version_is_the_packages():
    from importlib import metadata
    p = _formation("--version")
    assert p.returncode == 0 and p.stdout.strip() == f"formation {metadata.version('formation')}"


@pytest.mark.parametrize("argv", [[], *[[c] for c in SUBCOMMANDS]])
def test_help_has_no_markup(argv):
    p = _formation(*argv, "--help")
    assert p.returncode == 0
    assert "``" not in p.stdout and ":func:" not in p.stdout and ":class:" not in p.stdout, p.stdout


@pytest.mark.parametrize("argv", [["tracker", "--connect", "127.0.0.1:7447"],
                                  ["router", "--listen", "localhost:7447"],
                                  ["agent", "--id", "1", "--connect", "tcp/127.0.0.1:1", "--connect", "nope"]])
def test_endpoint_without_protocol_is_one_line(argv):
    p = _formation(*argv)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("formation: error: --"), p.stderr
    assert "<protocol>/<address>" in p.stderr


def test_port_in_use_is_one_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        p = _formation("router", "--listen", f"tcp/127.0.0.1:{port}")
    assert p.returncode == 1
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("formation: error: zenoh: "), p.stderr
    assert "Address already in use" in p.stderr and ".rs:" not in p.stderr


def test_zenoh_error_line_drops_source_locations():
    text = "Can not bind [x: in use (os error 98) at /root/.cargo/a/tcp.rs:61.] at /root/b/unicast.rs:338."
    assert cli.zenoh_error_line(text) == "Can not bind [x: in use (os error 98)]"


def test_perturb_says_when_it_applies():
    assert describe({"t": 7.0, "robot": 2, "offset": [0.0, 0.1, 0.0]}).startswith(
        "robot 2 moved by [0.0, 0.1, 0.0] at the first frame with t >= 7 s")
    assert describe({"t": 0.0, "robot": 1, "pose": [0.1, 0.2, 0.3]}) == "robot 1 put at [0.1, 0.2, 0.3] at the next frame"


# the environment variables of docs/deployment.md's table, each checked against the real parser
def _env_table():
    text = (ROOT / "docs" / "deployment.md").read_text()
    return re.findall(r"^\| `(--[a-z-]+)` \| `(FORMATION_[A-Z_]+)` \|", text, re.M)


def _parse(argv, env):
    old = dict(os.environ)
    os.environ.update(env)
    try:
        return cli.build_parser().parse_args(argv)
    finally:
        os.environ.clear()
        os.environ.update(old)


def test_documented_variables_are_the_ones_the_parser_reads():
    table = dict(_env_table())
    assert table == {"--listen": "FORMATION_LISTEN", "--connect": "FORMATION_CONNECT", "--fleet": "FORMATION_FLEET",
                     "--id": "FORMATION_ID", "--config": "FORMATION_CONFIG", "--out": "FORMATION_OUT",
                     "--wait": "FORMATION_WAIT_ALIVE", "--keys": "FORMATION_KEYS"}
    # every variable a --help names is in the table, and no other flag has one
    named = set()
    for c in SUBCOMMANDS:
        named |= set(re.findall(r"\[(FORMATION_[A-Z_]+)", _formation(c, "--help").stdout))
    assert named == set(table.values())


@pytest.mark.parametrize("argv,var,value,attr,want", [
    (["router"], "FORMATION_LISTEN", "tcp/127.0.0.1:9", "listen", ["tcp/127.0.0.1:9"]),
    (["tracker"], "FORMATION_CONNECT", "tcp/a:1,tcp/b:2", "connect", ["tcp/a:1", "tcp/b:2"]),
    (["agent"], "FORMATION_ID", "3", "id", 3),
    (["agent", "--id", "1"], "FORMATION_FLEET", "lab1", "fleet", "lab1"),
    (["supervisor", "--out", "d"], "FORMATION_CONFIG", "c.toml", "config", "c.toml"),
    (["supervisor", "--config", "c"], "FORMATION_OUT", "o", "out", "o"),
    (["supervisor", "--config", "c", "--out", "d"], "FORMATION_FLEET", "lab1", "fleet", "lab1"),
    (["supervisor", "--config", "c", "--out", "d"], "FORMATION_WAIT_ALIVE", "7", "wait", 7.0),
    (["run", "--out", "d"], "FORMATION_CONFIG", "c.toml", "config", "c.toml"),
    (["perturb", "--robot", "1", "--offset", "0", "0", "0"], "FORMATION_FLEET", "lab1", "fleet", "lab1"),
])
def test_each_variable_reaches_its_flag(argv, var, value, attr, want):
    assert getattr(_parse(argv, {var: value}), attr) == want


def test_supervisor_fleet_overrides_the_config(tmp_path):
    from formation.supervisor.process import _override_fleet
    from formation import config
    cfg = config.resolve({"experiment": {"fleet": "scenario1"}})
    assert _override_fleet([cfg], "lab1") == "lab1" and cfg["experiment"]["fleet"] == "lab1"
    assert _override_fleet([cfg], None) == "lab1"
    with pytest.raises(config.ConfigError, match="--fleet"):
        _override_fleet([cfg], "a/b")
