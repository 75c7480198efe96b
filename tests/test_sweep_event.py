"""[[sweep.comm]] variants (periodic against event-triggered sharing) and experiments/comm-event.toml."""
from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from formation import plots, sweep
from formation.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]
BASE = '[experiment]\nduration = 1.0\nfleet = "t"\n'


def expand(text):
    return sweep.expand(tomllib.loads(text))


def test_comm_variants_expand_with_topologies_and_axes():
    _, specs = expand(BASE + """
[sweep]
topologies = ["B", "C"]
delay_frames = [0, 2]
[[sweep.comm]]
share_every = 5
[[sweep.comm]]
trigger = "event"
event_c0 = 0.002
[[sweep.comm]]
label = "decay"
trigger = "event"
event_c0 = 0.001
event_c1 = 0.02
event_alpha = 0.5
""")
    assert [s.name for s in specs[:6]] == ["B-share5-delay0", "B-share5-delay2", "B-ev-c0_0.002-delay0",
                                           "B-ev-c0_0.002-delay2", "B-decay-delay0", "B-decay-delay2"]
    assert len(specs) == 2 * 3 * 2
    s = specs[3]
    assert s.comm == {"trigger": "event", "event_c0": 0.002, "delay_frames": 2}
    c = s.cfg["communication"]
    assert (c["trigger"], c["event_c0"], c["share_every"], c["delay_frames"]) == ("event", 0.002, 1, 2)
    assert specs[0].cfg["communication"]["trigger"] == "periodic" and specs[0].cfg["communication"]["share_every"] == 5
    assert specs[4].cfg["communication"]["event_alpha"] == 0.5


@pytest.mark.parametrize("snippet,message", [
    ('[sweep]\ncomm = 3\n', "sweep.comm: expected an array of tables"),
    ('[[sweep.comm]]\nshare = 2\n', "sweep.comm[0].share: unknown key"),
    ('[[sweep.comm]]\ntrigger = "event"\nshare_every = 2\n', "sweep.comm[0].share_every: must be 1"),
    ('[[sweep.comm]]\nevent_c0 = -1\n', "sweep.comm[0].event_c0: must be >= 0"),
    ('[[sweep.comm]]\nshare_every = 2\n[[sweep.comm]]\nshare_every = 2\n', "sweep.comm[1]: duplicate variant 'share2'"),
    ('[[sweep.comm]]\nlabel = "a b"\nshare_every = 2\n', "sweep.comm[0].label: expected letters"),
])
def test_comm_variant_errors_name_the_entry(snippet, message):
    with pytest.raises(ConfigError) as exc:
        expand(BASE + snippet)
    assert message in str(exc.value), str(exc.value)


def test_comm_event_experiment_runs_and_draws_the_pareto_figures(tmp_path):
    """The shipped sweep file expands to B, C, E x periodic and event variants; a shortened version of it
    runs on the reference and writes the Pareto figures and the trigger columns of the table."""
    raw = tomllib.loads((ROOT / "experiments" / "comm-event.toml").read_text())
    _, specs = sweep.expand(raw)
    assert sorted({s.topology for s in specs}) == ["B", "C", "E"]
    triggers = [s.cfg["communication"]["trigger"] for s in specs]
    assert triggers.count("event") >= 3 * 6 and triggers.count("periodic") >= 3 * 6
    raw["experiment"]["duration"] = 3.0
    raw["sweep"]["topologies"] = ["B"]
    raw["sweep"]["comm"] = [{"share_every": 1}, {"share_every": 5}, {"trigger": "event", "event_c0": 0.002},
                            {"trigger": "event", "event_c0": 0.01}]
    _, specs = sweep.expand(raw)
    summaries = sweep.run_sweep_reference(specs, tmp_path, figures=False)
    rows = [sweep.row(s, summ) for s, summ in zip(specs, summaries)]
    assert [r["trigger"] for r in rows] == ["periodic", "periodic", "event", "event"]
    assert rows[0]["published_fraction"] == 1.0 and rows[1]["published_fraction"] == pytest.approx(18 / 90)
    # a higher threshold sends less
    assert 0 < rows[3]["published_fraction"] < rows[2]["published_fraction"] < 1
    written = sweep.write_outputs(tmp_path, rows, sweep.run_dirs(tmp_path, specs))
    names = {Path(p).name for p in written}
    assert {"pareto-event-msgs.png", "pareto-event-bytes.png", "tradeoff-share.png"} <= names
    assert all(Path(p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in written if p.endswith(".png"))
    table = sweep.format_table(rows)
    assert "sent %" in table and "hold B/s" in table and "event_c0" in table
    assert "sent %" not in sweep.format_table(rows[:2])
    assert plots.pareto_figures is not None
