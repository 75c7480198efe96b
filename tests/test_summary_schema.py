"""One summary schema: `formation reference` and the distributed runs write the same keys."""
from __future__ import annotations

import re

from formation import results
from runtime_helpers import ROOT, run_cli, summary, write_config

LOSSY = """
[experiment]
name = "schema"
duration = 2.0
fleet = "schema1"
[topology]
preset = "E"
[communication]
loss = 0.2
[[initial]]
robot = 1
offset = [-0.1, 0.05, 0.0]
"""


def test_reference_and_distributed_write_one_schema(tmp_path):
    cfg = write_config(tmp_path / "lossy.toml", LOSSY)
    run_cli("reference", "--config", cfg, "--out", tmp_path / "ref", "--no-figures")
    run_cli("run", "--config", cfg, "--out", tmp_path / "run", timeout=90)
    ref, run = summary(tmp_path / "ref"), summary(tmp_path / "run")
    assert set(ref) == set(run) == set(results.SUMMARY_SCHEMA)
    assert list(ref) == list(run) == list(results.SUMMARY_SCHEMA)            # and in the same order
    # what the reference cannot know is null or empty, as documented
    assert ref["run_id"] is None and ref["latency_ms"] is None and ref["tracker"] is None
    assert ref["processes"] == [] and ref["events"] == [] and ref["rejected_by_process"] == {}
    assert ref["error"] is None and ref["complete"] is True and ref["missing_frames"] == {}
    assert ref["frames"] == ref["frames_planned"] == run["frames"] == run["frames_planned"] == 60
    # the emulated loss is counted the same way by the reference and by the agents
    assert run["lost_messages"] == ref["lost_messages"] > 0
    assert run["P_total"] == ref["P_total"]
    assert isinstance(run["run_id"], str) and run["processes"]


def test_every_key_is_documented_in_the_readme():
    text = (ROOT / "README.md").read_text()
    start = text.index("\n## Outputs")
    outputs = text[start:text.index("\n## ", start + 1)]
    documented = set(re.findall(r"`([A-Za-z_]+)`", outputs))
    missing = [k for k in results.SUMMARY_SCHEMA if k not in documented]
    assert not missing, f"README's Outputs section does not name {missing}"


def test_finish_summary_fills_only_what_has_no_meaning():
    full = {k: 1 for k, (_w, na) in results.SUMMARY_SCHEMA.items() if na is None}
    out = results.finish_summary(full)
    assert list(out) == list(results.SUMMARY_SCHEMA)
    del full["P_ind"]
    try:
        results.finish_summary(full)
    except KeyError as exc:
        assert "P_ind" in str(exc)
    else:
        raise AssertionError("a summary without P_ind must not pass")
