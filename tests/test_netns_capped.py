"""The capped-wire lab (tools/netns_capped.py): realtime runs with each agent host's link capped by a
token-bucket filter (tc tbf) in its own network namespace. Needs root, `ip netns` and the tbf qdisc;
skipped with the reason otherwise. Namespaces and processes are always removed."""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"
sys.path.insert(0, str(TOOLS))
import netns_capped  # noqa: E402
import netns_lab  # noqa: E402

_WHY = netns_lab.unavailable_reason()
if _WHY is None:
    _WHY = netns_lab.tbf_unavailable_reason()
pytestmark = pytest.mark.skipif(_WHY is not None, reason=f"capped-wire netns test skipped: {_WHY}")

BUDGET_S = 150.0


def test_parse_qdisc_stats():
    text = ("qdisc tbf 8001: root refcnt 2 rate 24Kbit burst 3028b lat 50ms \n"
            " Sent 123456 bytes 789 pkt (dropped 12, overlimits 345 requeues 0) \n backlog 0b 0p requeues 0\n")
    assert netns_lab.parse_qdisc_stats(text) == {"kind": "tbf", "sent_bytes": 123456, "sent_packets": 789,
                                                 "dropped": 12, "overlimits": 345}


def test_cap_puts_tbf_on_both_ends_and_uncap_removes_it():
    prefix = f"{netns_lab.FAMILY}{os.getpid()}-capq-"
    with netns_lab.Lab({"a": 1, "b": 2}, prefix=prefix) as lab:
        cap = lab.cap("a", 200_000, latency_s=0.02)
        assert cap == {"rate_bit": 200_000, "burst_bytes": 3028, "latency_s": 0.02}
        st = lab.qdisc_stats("a")
        assert st["tx"]["kind"] == "tbf" and st["rx"]["kind"] == "tbf"
        assert lab.qdisc_stats("b")["tx"]["kind"] != "tbf"
        shown = lab.exec_(lab.ns("a"), ["tc", "qdisc", "show", "dev", "eth0"]).stdout
        assert "rate 200Kbit" in shown and "lat 20ms" in shown, shown
        lab.uncap("a")
        assert lab.qdisc_stats("a")["tx"]["kind"] != "tbf" and lab.qdisc_stats("a")["rx"]["kind"] != "tbf"
        with pytest.raises(netns_lab.LabError):
            lab.cap("a", 0)
    assert not [ns for ns in netns_lab.list_namespaces() if ns.startswith(prefix)]


def test_capped_wire_far_above_matches_uncapped_far_below_degrades(tmp_path):
    """Topology B in realtime: capped at 20 Mbit/s (100x the need) the result is the uncapped one within 10%;
    capped at 16 kbit/s (a tenth of the need) the run's own summary reports the degradation."""
    t0 = time.monotonic()
    prefix = f"{netns_lab.FAMILY}{os.getpid()}-capr-"
    report = netns_capped.measure(["B"], [None, 20_000, 16], duration=5.0, workdir=tmp_path / "runs",
                                  lab_prefix=prefix, log=print)
    print(netns_capped.markdown(report))
    (tmp_path / "capped.json").write_text(json.dumps(report, indent=2))
    assert report["leftover_namespaces"] == []
    base, high, low = report["runs"]
    assert base["cap_kbit"] is None and high["cap_kbit"] == 20_000 and low["cap_kbit"] == 16
    assert base["complete"] and base["error"] is None and base["filter_dropped_packets"] == 0
    # the uncapped need is well inside the high cap and well above the low one
    need_kbit = report["cases"]["B"]["uncapped_robot_wire_kbit"]
    assert 16 * 4 < need_kbit < 20_000 / 10, need_kbit
    # far above the need: the same result within 10%, nothing dropped by the filters
    assert high["complete"] and high["error"] is None
    assert abs(high["P_total"] - base["P_total"]) <= 0.10 * base["P_total"], (high["P_total"], base["P_total"])
    assert high["filter_dropped_packets"] == 0
    # far below: the filters drop packets and the run's summary says what was lost
    s = json.loads(Path(low["summary"]).read_text())
    assert low["filter_dropped_packets"] > 0
    degraded = (not s["complete"]) or s["missing_frames"] or s["tracker"]["missing_cmds"] > 0.5 * s["frames"] * 4
    assert degraded, {k: s.get(k) for k in ("complete", "missing_frames", "tracker", "error")}
    assert s["tracker"]["missing_cmds"] > base["late_cmds"]
    assert low["holds"] is False and high["holds"] in (True, False)
    assert time.monotonic() - t0 < BUDGET_S
