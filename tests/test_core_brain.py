"""The robot brain on one row per robot, fed as the agents feed it, equals the reference loop (no Zenoh).

`formation reference` drives one RobotBrain over all m rows, with the neighbour errors handed over in
memory (exchange.InProcessDelivery). Each agent drives a 1-row brain, with the errors arriving one by
one (exchange.WireDelivery, through RobotBrain.on_pose / on_error). Here m 1-row brains get exactly
what the agents get (poses and errors as lists of floats, errors in a shuffled order), around the same
Lab; every command, pose used, xi and counter must equal the reference's bit for bit.
"""
from __future__ import annotations

import random

import numpy as np
import pytest
from conftest import resolved

from formation import scenario, simulation, wire
from formation.agents.robot import RobotBrain
from formation.tracker.lab import Lab

FIVE = {
    "experiment": {"duration": 5.0, "seed": 7},
    "arena": {"noise_position": 0.002, "noise_heading": 0.01, "dropout": 0.05, "latency": 0.034},
    "topology": {"edges": ["1->2", "2->3", "3->4", "4->5", "5->1", "1->3"]},
    "trajectory": {"robots": 5},
    "communication": {"share_every": 2, "delay_frames": 1, "loss": 0.1},
    "initial": [{"robot": 1, "offset": [-0.12, 0.03, 0.2]}, {"robot": 4, "offset": [0.05, -0.08, -0.3]}],
    "perturbation": [{"t": 1.0, "robot": 3, "offset": [0.0, 0.1, 0.5]},
                     {"t": 2.5, "robot": 5, "pose": [0.1, 0.6, 3.0]}],
}


def _lockstep_on_one_row_brains(sc, seed):
    """The agents' lockstep protocol without the wire: returns (cmd, pose used, xi, brains)."""
    rng = random.Random(seed)
    m, l = sc.m, sc.frames
    lab = Lab(sc)
    brains = [RobotBrain(sc, i, realtime=False) for i in range(m)]
    cmd, used, xis = np.full((l, m, 2), np.nan), np.full((l, m, 3), np.nan), np.full((l, m, 4), np.nan)
    size = wire.error_size("00000000", 0)
    for k in range(l):
        _q, z, ok = lab.frame(k)
        outputs = []
        for i in range(m):
            out, why = brains[i].on_pose(k, [float(x) for x in z[i]], bool(ok[i]))
            assert why is None
            outputs += [(i, o) for o in out]
        errors = [(i, o) for i, o in outputs if o[0] == "error"]
        rng.shuffle(errors)                           # arrival order must not matter
        for j, (_, kj, x) in errors:
            for i in range(m):
                if j in brains[i].nbrs:
                    out, why = brains[i].on_error(j, kj, [float(v) for v in x], wire.error_size("00000000", kj))
                    assert why is None
                    outputs += [(i, o) for o in out]
        for i, o in outputs:
            if o[0] == "cmd":
                _, kc, v, omega, p, x = o
                assert kc == k
                cmd[k, i], used[k, i], xis[k, i] = (v, omega), p, x
        assert not np.isnan(cmd[k]).any(), f"frame {k}: a robot is still waiting"
        lab.step(cmd[k, :, 0], cmd[k, :, 1])
    assert size == 69
    return cmd, used, xis, brains


@pytest.mark.parametrize("seed", [0, 1])
def test_one_row_brains_fed_like_agents_equal_the_reference(seed):
    sc = scenario.build(resolved(FIVE))
    rec = simulation.simulate(sc)
    cmd, used, xis, brains = _lockstep_on_one_row_brains(sc, seed)
    np.testing.assert_array_equal(cmd, rec.cmd)
    np.testing.assert_array_equal(used, rec.pose_meas)
    np.testing.assert_array_equal(xis, rec.xi)
    assert not rec.valid.all()                      # dropouts happened, so dead reckoning was used
    # the agents' counters add up to the reference's: delivered per edge, and the losses
    got = {(i, j): (brains[i].link_msgs[j], brains[i].link_bytes[j]) for i in range(sc.m) for j in brains[i].nbrs}
    want = {(int(i), int(j)): (int(n), int(b))
            for i, j, n, b in zip(sc.receivers, sc.senders, rec.link_msgs, rec.link_bytes)}
    assert got == want
    assert sum(b.lost_msgs for b in brains) > 0


def test_reference_brain_is_one_brain_over_all_rows():
    """The vectorised brain: rows of a 5-row brain equal 1-row brains fed the same frame."""
    sc = scenario.build(resolved(dict(FIVE, communication={})))
    lab = Lab(sc)
    _q, z, ok = lab.frame(0)
    whole = RobotBrain(sc, range(sc.m))
    xi = whole.sense(0, z, ok)
    for i in range(sc.m):
        one = RobotBrain(sc, i)
        np.testing.assert_array_equal(one.sense(0, z[i:i + 1], ok[i:i + 1]), xi[i:i + 1])
    assert whole.neighbours.held.shape == (6, 4) and list(whole.neighbours.local) == list(sc.receivers)
