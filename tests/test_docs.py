"""The documentation tells the truth: its runnable blocks run, and what it quotes is what they print.

A fenced block of README.md or docs/*.md is runnable when the line before its opening fence is

    <!-- doctest: run [root] [docker] [slow] [exit=N] [timing="REGEX"] [port=P] [timeout=S] -->

* In a block with ``$ `` prompts, each prompt line is one command, and the lines after it (up to
  the next prompt) are its quoted standard output, compared line by line. A line matching
  ``timing`` is machine-dependent (a wall time, a latency): it must be there, with the same first
  word, but its numbers are not compared. A quoted ``...`` line stands for any number of lines.
  Every other number, line and word must be exactly what the command prints: indicators, stability
  figures and message sizes are deterministic.
* A block without prompts is a script: its lines run in one bash, in order (``set -e``), and it
  must exit with status 0.
* ``exit=N``: every command of the block must exit with status N (default 0). ``port=P``: every ``P`` in the commands is
  replaced by a free port (so the docs can say 7447 and tests can run beside others).
* Each block runs in a fresh temporary directory holding links to the repository's files (so
  ``experiments/...``, ``tools/...`` and ``.venv/...`` work and outputs such as ``results/...``
  land in the temporary directory), with ``.venv/bin`` first on PATH, in its own process group,
  killed at the end, within ``timeout`` seconds (default 120).
* ``root``, ``docker`` and ``slow`` blocks run only where they can: as root, with a reachable
  Docker engine, and with ``FORMATION_DOCTEST_SLOW=1`` (they take minutes). Otherwise the test is
  skipped with the reason, which ``pytest -ra`` (as ``make test`` runs it) lists.

The result tables of the README are checked too: a table preceded by ``<!-- doctest: table NAME -->``
must equal the table that ``tools/readme_tables.py`` prints for that sweep, run here with the
reference runner (which gives the distributed system's numbers to every digit, as tests/test_sweep.py
checks).
"""
from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from formation import launch

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
VENV_BIN = Path(sys.executable).parent
MARK = re.compile(r"^<!--\s*doctest:\s*(.*?)\s*-->\s*$")
FENCE = re.compile(r"^(```+|~~~+)")
SKIP_LINKS = {".git", "results", ".pytest_cache", "__pycache__"}


# ---------------------------------------------------------------- parsing the docs
def parse_marker(text):
    """``run root exit=1 timing="^wall"`` -> ``({"run", "root"}, {"exit": "1", "timing": "^wall"})``."""
    flags, opts = set(), {}
    for tok in shlex.split(text):
        if "=" in tok:
            k, v = tok.split("=", 1)
            opts[k] = v
        else:
            flags.add(tok)
    return flags, opts


def blocks(path):
    """``(line number, flags, opts, lines)`` of every marked block of one file."""
    lines = Path(path).read_text().splitlines()
    out = []
    n = 0
    while n < len(lines):
        m = MARK.match(lines[n])
        if m and n + 1 < len(lines) and FENCE.match(lines[n + 1]):
            fence = FENCE.match(lines[n + 1]).group(1)
            body, j = [], n + 2
            while j < len(lines) and not lines[j].startswith(fence):
                body.append(lines[j])
                j += 1
            flags, opts = parse_marker(m.group(1))
            out.append((n + 2, flags, opts, body))
            n = j
        elif m and m.group(1).split()[0] != "table":
            raise AssertionError(f"{path}:{n + 1}: a doctest marker must be right before a fence")
        n += 1
    return out


def tables(path):
    """``(line number, name, table lines)`` of every marked markdown table."""
    lines = Path(path).read_text().splitlines()
    out = []
    for n, line in enumerate(lines):
        m = MARK.match(line)
        if m and m.group(1).split()[0] == "table":
            name = m.group(1).split()[1]
            j = n + 1
            while j < len(lines) and not lines[j].strip():
                j += 1
            rows = []
            while j < len(lines) and lines[j].startswith("|"):
                rows.append(lines[j].rstrip())
                j += 1
            out.append((n + 1, name, rows))
    return out


def commands(body):
    """``[(command, expected output lines or None)]``: prompt blocks give pairs, scripts give one."""
    joined, cur = [], ""
    for line in body:
        if line.endswith("\\"):
            cur += line[:-1] + " "
            continue
        joined.append(cur + line)
        cur = ""
    if not any(line.startswith("$ ") for line in joined):
        return [("\n".join(joined), None)]
    cmds = []
    for line in joined:
        if line.startswith("$ "):
            cmds.append((line[2:], []))
        elif cmds:
            cmds[-1][1].append(line)
    return cmds


def _all_blocks():
    for path in DOCS:
        for lineno, flags, opts, body in blocks(path):
            yield pytest.param(path, lineno, flags, opts, body, id=f"{path.name}:{lineno}")


def _all_tables():
    for path in DOCS:
        for lineno, name, rows in tables(path):
            yield pytest.param(name, rows, id=f"{path.name}:{lineno}:{name}")


# ---------------------------------------------------------------- running
def _docker_reason():
    if shutil.which("docker") is None:
        return "no docker client"
    try:
        r = subprocess.run(["docker", "info", "--format", "{{.ServerVersion}}"], capture_output=True,
                           text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"docker info failed: {exc}"
    return None if r.returncode == 0 else "no reachable Docker engine"


def skip_reason(flags):
    """Why a block cannot run here (None when it can): every unmet need, named."""
    if "run" not in flags:
        return f"marker without 'run': {sorted(flags)}"
    why = []
    if "root" in flags and os.geteuid() != 0:
        why.append("needs root")
    if "docker" in flags:
        no_docker = _docker_reason()
        if no_docker:
            why.append(f"needs a Docker engine ({no_docker})")
    if "slow" in flags and os.environ.get("FORMATION_DOCTEST_SLOW") != "1":
        why.append("takes minutes: run with FORMATION_DOCTEST_SLOW=1")
    return "; ".join(why) or None


def sandbox():
    """A temporary directory with links to every top-level entry of the repository."""
    d = Path(tempfile.mkdtemp(prefix="doctest-"))
    for entry in ROOT.iterdir():
        if entry.name not in SKIP_LINKS:
            (d / entry.name).symlink_to(entry)
    return d


def run_in(workdir, script, timeout):
    """Run ``script`` with bash in its own process group; everything it started is stopped after.

    Output goes to files, not pipes, so a background job of the block that is slow to exit cannot
    hold the test: bash is waited for, then the whole group gets SIGTERM and, after 3 s, SIGKILL.
    """
    env = dict(os.environ, PATH=f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}", OPENBLAS_NUM_THREADS="1",
               PYTHONUNBUFFERED="1")
    procs = launch.Processes(cwd=workdir)
    out_path, err_path = Path(workdir) / ".doctest-stdout", Path(workdir) / ".doctest-stderr"
    with open(out_path, "w") as out_f, open(err_path, "w") as err_f:
        p = procs.spawn("block", ["bash", "-c", script], log=False, env=env, stdout=out_f, stderr=err_f)
    try:
        code = p.wait(timeout)
    except subprocess.TimeoutExpired:
        code = None
    finally:
        procs.stop(grace=3.0)                        # background jobs of the block, the whole group
    out, err = out_path.read_text(errors="replace"), err_path.read_text(errors="replace")
    if code is None:
        raise AssertionError(f"did not finish within {timeout} s:\n{script}\n{out[-2000:]}\n{err[-2000:]}")
    return code, out, err


def _words(line):
    return line.split()[:1]


def compare(expected, got, timing):
    """Quoted lines against printed lines; returns a list of differences (empty when they agree)."""
    got = [g.rstrip() for g in got]
    diffs = []
    gi = 0
    for n, want in enumerate(expected):
        want = want.rstrip()
        if want == "...":
            nxt = expected[n + 1].rstrip() if n + 1 < len(expected) else None
            while gi < len(got) and (nxt is None or not _line_ok(nxt, got[gi], timing)):
                gi += 1
            continue
        if gi >= len(got):
            diffs.append(f"missing line: {want!r}")
            continue
        if not _line_ok(want, got[gi], timing):
            diffs.append(f"quoted {want!r}\n printed {got[gi]!r}")
        gi += 1
    if gi < len(got) and (not expected or expected[-1].rstrip() != "..."):
        diffs.append(f"printed more than quoted: {got[gi:]}")
    return diffs


def _line_ok(want, got, timing):
    if timing and re.search(timing, want):
        return _words(want) == _words(got)
    return want == got


@pytest.mark.parametrize("path,lineno,flags,opts,body", list(_all_blocks()))
def test_runnable_block(path, lineno, flags, opts, body):
    why = skip_reason(flags)
    if why:
        pytest.skip(f"{path.name}:{lineno}: {why}")
    timeout = float(opts.get("timeout", 120))
    want_exit = int(opts.get("exit", 0))
    timing = opts.get("timing")
    workdir = sandbox()
    try:
        cmds = commands(body)
        port = str(launch.free_port())           # one free port for the whole block
        for cmd, expected in cmds:
            if "port" in opts:
                cmd = cmd.replace(opts["port"], port)
            assert not re.search(r"(^|\s)sudo\s", cmd), f"{path.name}:{lineno}: root commands need no sudo here"
            script = cmd if expected is not None else "set -e\n" + cmd
            code, out, err = run_in(workdir, script, timeout)
            assert code == want_exit, (
                f"{path.name}:{lineno}: `{cmd}` exited {code}\n--- stdout\n{out[-3000:]}\n--- stderr\n{err[-3000:]}")
            if expected is not None:
                diffs = compare(expected, out.splitlines(), timing)
                assert not diffs, f"{path.name}:{lineno}: `{cmd}` does not print what the docs quote:\n" + \
                    "\n".join(diffs)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


# ---------------------------------------------------------------- result tables
SWEEPS = {"scenario1": ("experiments/scenario1.toml", "wide", None),
          "scenario2": ("experiments/scenario2.toml", "simple", None),
          "comm-share": ("experiments/comm-share.toml", "simple", "share_every"),
          "comm-delay": ("experiments/comm-delay.toml", "delay", None)}


@pytest.fixture(scope="module")
def sweep_tables(tmp_path_factory):
    """Each sweep of SWEEPS run with the reference runner, rendered by tools/readme_tables.py."""
    sys.path.insert(0, str(ROOT / "tools"))
    import readme_tables
    from formation import reference, sweep, sweep_rows
    out = {}
    base = tmp_path_factory.mktemp("tables")
    for name, (cfg, kind, axis) in SWEEPS.items():
        _, specs = sweep.load_sweep(str(ROOT / cfg))
        summaries = reference.run_sweep(specs, base / name, figures=False)
        runs = [sweep_rows.row(s, summ) for s, summ in zip(specs, summaries)]
        out[name] = readme_tables.render(runs, kind, axis).splitlines()
    return out


@pytest.mark.parametrize("name,rows", list(_all_tables()))
def test_result_table(sweep_tables, name, rows):
    assert name in sweep_tables, f"no sweep for table {name!r} (known: {sorted(sweep_tables)})"
    assert rows == sweep_tables[name], "\n".join(["quoted:", *rows, "computed:", *sweep_tables[name]])


# ---------------------------------------------------------------- statements that must be single
def test_every_doc_is_parsed_and_blocks_exist():
    found = [(p.name, n) for p in DOCS for n, *_ in blocks(p)]
    assert len(found) >= 8, found
    assert {name for _, name, _ in (t for p in DOCS for t in tables(p))} == set(SWEEPS)


def test_message_sizes_are_stated_once():
    """No prose size of an error message ("69-byte", "70 B error") outside the computed statement."""
    bad = []
    for path in DOCS:
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if re.search(r"\b\d{2,3}-byte\b", line):
                bad.append(f"{path.name}:{n}: {line.strip()}")
    assert not bad, "quote the sizes from `python -m formation.wire` instead:\n" + "\n".join(bad)


def _key_tree(text):
    """``{"a", "b": {"c"}}`` (the README's notation for JSON keys) -> ``{"a": None, "b": {"c": None}}``."""
    py = re.sub(r'"(\w+)"(?!\s*:)', r'"\1": None', text)
    return eval(py, {"__builtins__": {}}, {"None": None})      # a literal of dicts, strings and None


def _shape(obj, like):
    """``obj``'s keys, as deep as ``like`` spells them out."""
    if not isinstance(like, dict) or not isinstance(obj, dict):
        return None
    return {k: _shape(v, like.get(k)) for k, v in obj.items()}


def test_stability_json_keys_are_the_documented_ones():
    import json
    text = (ROOT / "README.md").read_text()
    m = re.search(r"`--json` prints\n`(\{.*?\})`", text, re.S)
    assert m, "README: the `--json` key list is gone"
    documented = _key_tree(m.group(1))
    p = subprocess.run([str(VENV_BIN / "formation"), "stability", "--config", "experiments/paper-F.toml", "--json"],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    assert _shape(got, documented) == documented


def test_wire_table_sizes_are_the_encoders():
    """The bytes column of the README's key table is what the encoders produce (k < 128, m = 4)."""
    import numpy as np
    from formation import wire
    run, z = wire.SAMPLE_RUN, np.zeros((4, 3))
    want = {"pose": len(wire.encode_pose(run, 0, 1, (0.0, 0.0, 0.0), True, 0.0)),
            "error": wire.error_size(run, 0),
            "cmd": len(wire.encode_cmd(run, 0, 1, 0.0, 0.0, (0.0, 0.0, 0.0), (0.0,) * 4, 0.0)),
            "truth": len(wire.encode_truth(run, 0, z, z, [True] * 4, 0.0, np.zeros((4, 2)), [True] * 4))}
    want["hold marker"] = wire.hold_size(run, 0)
    text = (ROOT / "README.md").read_text()
    got = {}
    for row in re.findall(r"^\| `formation/<fleet>/.*\| \d+(?: \(m=4\))? \|$", text, re.M):
        key = re.match(r"\| `formation/<fleet>/(?:robot/<i>/)?(\w+)`", row).group(1)
        size = int(re.search(r"\| (\d+)(?: \(m=4\))? \|$", row).group(1))
        got["hold marker" if "hold marker" in row else key] = size
    assert got == want
