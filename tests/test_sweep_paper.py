"""Sweep numbers against theory and against the paper's findings (section IV), on the reference loop.

What is asserted about the paper's findings is what the reference loop actually shows for the
scenario files in experiments/ (docs/results.md lists what does not hold, with the command).
"""
from __future__ import annotations

import os

import pytest

from formation import config, reference, stability, sweep
from formation.scenario import frame_count

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def experiment(name):
    return os.path.join(REPO, "experiments", name)


def run_all(specs):
    rows = {}
    for spec in specs:
        summary, _ = reference.run(spec.cfg)
        rows[(spec.topology, spec.case) + tuple(spec.comm.values())] = summary
    return rows


# ---------------------------------------------------------------- bandwidth theory
@pytest.fixture(scope="module")
def bandwidth_sweep():
    _, specs = sweep.expand({"experiment": {"duration": 2.0},
                             "sweep": {"topologies": ["A", "B", "C", "D", "E", "F"], "share_every": [1, 4, 7]}})
    return specs, [reference.run(s.cfg)[0] for s in specs]


@pytest.mark.parametrize("topology, edges", [("A", 0), ("B", 12), ("C", 6), ("D", 3), ("E", 8), ("F", 4)])
def test_delivered_equals_published_times_edges_over_m_with_full_sharing(bandwidth_sweep, topology, edges):
    """share_every = 1, no delay or loss: every error reaches each receiver once, so the bytes
    delivered are those published times (edges / m), per link exactly 1/m of what is published."""
    specs, summaries = bandwidth_sweep
    spec, s = next((sp, s) for sp, s in zip(specs, summaries)
                   if sp.topology == topology and sp.comm["share_every"] == 1)
    bw, m = s["bandwidth"], spec.cfg["trajectory"]["robots"]
    assert bw["edges"] == edges
    assert bw["error_delivered_bytes_per_s"] == pytest.approx(bw["error_payload_bytes_per_s"] * edges / m, rel=1e-12)
    assert bw["error_msgs_per_s"] == pytest.approx(m * spec.cfg["arena"]["camera_rate"], rel=1e-12)
    assert bw["error_delivered_msgs_per_s"] == pytest.approx(edges * spec.cfg["arena"]["camera_rate"], rel=1e-12)
    for link in bw["per_link"]:
        assert link["bytes_per_s"] == pytest.approx(bw["error_payload_bytes_per_s"] / m, rel=1e-12)
    if topology == "A":
        assert bw["error_delivered_bytes_per_s"] == 0.0


@pytest.mark.parametrize("n", [4, 7])
def test_sharing_every_nth_frame_divides_the_traffic(bandwidth_sweep, n):
    specs, summaries = bandwidth_sweep
    for spec, s in zip(specs, summaries):
        if spec.comm["share_every"] != n:
            continue
        l, m = frame_count(spec.cfg), spec.cfg["trajectory"]["robots"]
        T = l / spec.cfg["arena"]["camera_rate"]
        sent = -(-l // n)                                   # frames 0, n, 2n, ... < l
        bw = s["bandwidth"]
        assert bw["error_msgs_per_s"] == pytest.approx(m * sent / T, rel=1e-12)
        assert bw["error_delivered_msgs_per_s"] == pytest.approx(bw["edges"] * sent / T, rel=1e-12)
        assert bw["error_delivered_bytes_per_s"] == pytest.approx(
            bw["error_payload_bytes_per_s"] * bw["edges"] / m, rel=1e-12)


# ---------------------------------------------------------------- the paper's findings
@pytest.fixture(scope="module")
def scenario1():
    _, specs = sweep.load_sweep(experiment("scenario1.toml"))
    assert len(specs) == 6 * 4
    return run_all(specs)


@pytest.fixture(scope="module")
def scenario2():
    _, specs = sweep.load_sweep(experiment("scenario2.toml"))
    assert len(specs) == 6 and all(len(s.cfg["perturbation"]) == 3 and not s.cfg["initial"] for s in specs)
    return run_all(specs)


TOPOLOGIES = "ABCDEF"


def _by(rows, case, key):
    return {t: rows[(t, case)][key] for t in TOPOLOGIES}


def _best(d):
    return min(d, key=d.get)


def _worst(d):
    return max(d, key=d.get)


@pytest.mark.parametrize("case", ["ic1", "ic2", "ic3", "ic4"])
def test_scenario1_no_communication_tracks_best_and_totals_best(scenario1, case):
    """Paper fig. 5a: the best P_ind with topology A (no coupling), whatever the initial condition.
    With equal weights the best P_total is also A's in every case here (the paper found the best
    total with different topologies per case: that part does not hold)."""
    assert _best(_by(scenario1, case, "P_ind")) == "A"
    assert _best(_by(scenario1, case, "P_total")) == "A"


@pytest.mark.parametrize("case", ["ic1", "ic2", "ic3"])
def test_scenario1_full_communication_tracks_worst(scenario1, case):
    """Paper fig. 5a: the worst P_ind with B (complete graph). Holds for ic1-ic3; in ic4 the
    directed chain D is worse (robot 1, displaced, listens to nobody and drags 2, 3, 4 after it)."""
    assert _worst(_by(scenario1, case, "P_ind")) == "B"


def test_scenario1_ic4_exception_is_the_directed_chain(scenario1):
    assert _worst(_by(scenario1, "ic4", "P_ind")) == "D"


@pytest.mark.parametrize("case", ["ic1", "ic3", "ic4"])
def test_scenario1_full_communication_keeps_formation_best(scenario1, case):
    """Paper fig. 5b: the best P_form with B. Not in ic2 (robots 1 and 4, the two ends of the
    platoon, displaced sideways), where the chain C is best and B only fourth."""
    assert _best(_by(scenario1, case, "P_form")) == "B"


def test_scenario1_all_displaced_every_coupling_beats_none_on_formation(scenario1):
    """Paper fig. 5b: the worst P_form with A. It holds when every robot is displaced (ic3), where
    any coupling improves formation keeping, and in ic2; with only robot 1 (ic1) or robots 1-2 (ic4)
    displaced, partial graphs can do worse than none (C in ic1, D in ic4): the coupling spreads the
    displaced robot's error into pairs that were exact."""
    pform = _by(scenario1, "ic3", "P_form")
    assert all(pform[t] < pform["A"] for t in "BCDEF")
    assert _worst(_by(scenario1, "ic2", "P_form")) == "A"
    assert _worst(_by(scenario1, "ic1", "P_form")) == "C"
    assert _worst(_by(scenario1, "ic4", "P_form")) == "D"


def test_scenario1_neighbour_topologies_are_a_good_trade(scenario1):
    """Paper: C or E keep a meaningful formation for less bandwidth than B. Here the ring E is within
    5 % of B's P_form in ic2-ic4 for two thirds of the bytes (not in ic1, where it is about 20 %
    worse), and both C and E improve on A when every robot is displaced (ic3)."""
    for case in ("ic2", "ic3", "ic4"):
        r = {t: scenario1[(t, case)] for t in "BE"}
        assert r["E"]["P_form"] < 1.05 * r["B"]["P_form"]
        assert r["E"]["bandwidth"]["error_delivered_bytes_per_s"] == pytest.approx(
            r["B"]["bandwidth"]["error_delivered_bytes_per_s"] * 8 / 12, rel=1e-12)
    assert scenario1[("E", "ic1")]["P_form"] > 1.15 * scenario1[("B", "ic1")]["P_form"]
    pform = _by(scenario1, "ic3", "P_form")
    assert pform["C"] < pform["A"] and pform["E"] < pform["A"]


def test_scenario1_bandwidth_follows_the_number_of_links(scenario1):
    bw = {t: scenario1[(t, "ic1")]["bandwidth"]["error_delivered_bytes_per_s"] for t in TOPOLOGIES}
    assert sorted(bw, key=bw.get) == ["A", "D", "F", "C", "E", "B"]      # 0, 3, 4, 6, 8, 12 links


def test_scenario2_paper_findings_hold(scenario2):
    """Paper fig. 7: best P_ind with A and worst with B; best P_form with B and worst with A;
    best P_total with A (the paper: 'with a very small difference' to B, C, D; here C is next)."""
    p = {k: {t: scenario2[(t, "base")][k] for t in TOPOLOGIES} for k in ("P_ind", "P_form", "P_total")}
    assert (_best(p["P_ind"]), _worst(p["P_ind"])) == ("A", "B")
    assert (_best(p["P_form"]), _worst(p["P_form"])) == ("B", "A")
    assert _best(p["P_total"]) == "A"
    assert sorted(p["P_total"], key=p["P_total"].get)[1] == "C"


# ---------------------------------------------------------------- the communication experiment files
@pytest.mark.parametrize("name, runs, axis", [("comm-share.toml", 15, "share_every"),
                                              ("comm-delay.toml", 40, "delay_frames"),
                                              ("comm-loss.toml", 18, "loss"),
                                              ("comm-latency.toml", 18, "latency")])
def test_communication_files_expand(name, runs, axis):
    _, specs = sweep.load_sweep(experiment(name))
    assert len(specs) == runs
    assert all(list(s.comm) == [axis] for s in specs)
    assert len({s.name for s in specs}) == runs


def test_comm_delay_sweep_reaches_past_every_predicted_critical_delay():
    """The critical delays stated in experiments/comm-delay.toml (kp_c = 8): F 3, E 10, C 14, B 23."""
    from formation import scenario
    from formation.controller import Gains
    _, specs = sweep.load_sweep(experiment("comm-delay.toml"))
    delays = sorted({s.comm["delay_frames"] for s in specs})
    first = {s.topology: s.cfg for s in specs if s.comm["delay_frames"] == 0}
    got = {t: stability.critical_delay_swept(first[t], delays) for t in "FEC"}
    assert got == {"F": 3, "E": 10, "C": 14}
    for t in "FE":          # the refinement between swept delays agrees with the exhaustive search
        cfg = first[t]
        assert stability.critical_delay(scenario.adjacency(cfg), Gains.from_config(cfg["gains"]),
                                        scenario.frame_period(cfg), max(delays)) == got[t]
    # B: stable at 22 frames, unstable at 23 (searching B from 0 exhaustively is slow for a unit test)
    b = [stability.predict(config.with_overrides(first["B"], communication={"delay_frames": d}))["stable"]
         for d in (21, 22, 23)]
    assert b == [True, True, False]
    assert max(delays) > 23
