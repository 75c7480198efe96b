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


def test_controller_terms_on_floats_give_the_bits_of_the_array_functions():
    """An agent runs the controller on Python floats (controller.*_terms, coupling_row); the reference on
    (m,) columns of the same functions. Random states, including |zeta| < ZETA_MIN, zeta = 0 and
    negative, must give the same bits as the array functions."""
    from formation import controller
    rng = np.random.default_rng(5)
    n = 5000
    pose = np.column_stack([rng.normal(0, 1, n), rng.normal(0, 1, n), rng.uniform(-4, 4, n)])
    zeta = rng.normal(0.1, 0.1, n)
    zeta[::9] = rng.normal(0, 1e-3, len(zeta[::9]))
    zeta[::17] = 0.0
    r, rd, rdd = rng.normal(0, 1, (n, 2)), rng.normal(0, 0.1, (n, 2)), rng.normal(0, 0.1, (n, 2))
    gains = controller.Gains(*(rng.uniform(0.1, 5, 2) for _ in range(4)))
    xi = controller.tracking_error(pose, zeta, r, rd)
    nbr = rng.normal(0, 0.1, (n, 3, 4))
    has = rng.random((n, 3)) < 0.8
    # the fleet's coupling: robot i receives from 3 neighbours (edges sorted by receiver), some without data
    recv = np.repeat(np.arange(n), 3)
    csum = controller.fleet_coupling(xi, recv, recv, mask=has.ravel(), neighbour_xi=nbr.reshape(-1, 4))
    w = controller.coupled_input(xi, csum, rdd, gains)
    v, omega, zeta_next = controller.compensator(w, pose[:, 2], zeta, 1 / 30)
    g = [(float(gains.kp[a]), float(gains.kd[a]), float(gains.kp_c[a]), float(gains.kd_c[a])) for a in (0, 1)]
    for i in range(0, n):
        x, y, th = pose[i].tolist()
        c, s = (float(t) for t in controller.heading(th))
        e = list(controller.error_terms(x, y, c, s, float(zeta[i]), *r[i].tolist(), *rd[i].tolist()))
        assert e == xi[i].tolist()
        cp = controller.coupling_row(e, nbr[i].tolist(), has[i].tolist())
        assert list(cp) == csum[i].tolist()
        w1 = controller.input_term(float(rdd[i, 0]), e[0], e[2], cp[0], cp[2], *g[0])
        w2 = controller.input_term(float(rdd[i, 1]), e[1], e[3], cp[1], cp[3], *g[1])
        assert [w1, w2] == w[i].tolist()
        vi, oi, zi = controller.compensator_terms(w1, w2, c, s, float(zeta[i]), 1 / 30)
        assert (vi, oi, zi) == (v[i], omega[i], zeta_next[i])


@pytest.mark.parametrize("graph", ["ring", "directed-path", "directed-ring", "k-nearest"])
def test_coupling_on_edge_slots_gives_the_bits_of_bincount(graph):
    """The reference sums each robot's coupling terms on its edges laid side by side
    (controller.edge_slots); np.bincount is the definition. Random errors with -0.0 and masked edges,
    a robot without in-edges (directed path), and the in-degree limit (a star hub: bincount)."""
    from formation import controller, topology
    rng = np.random.default_rng(9)
    m = 40
    A = topology.generate(graph, m) if graph != "k-nearest" else topology.generate(graph, m, k=3)
    recv, send = np.nonzero(A)                       # A[i, j]: i receives from j
    order = np.lexsort((send, recv))
    recv, send = recv[order], send[order]
    slots = controller.edge_slots(recv, m)
    assert slots is not None
    # a regular graph (every robot the same in-degree) takes the broadcast path, the others the padded one
    assert (slots.size == len(recv)) == (graph in ("ring", "directed-ring"))
    for n in range(21):
        xi = rng.normal(0, 1, (m, 4))
        held = rng.normal(0, 1, (len(recv), 4))
        held[rng.random(held.shape) < 0.1] = -0.0
        xi[rng.random(xi.shape) < 0.1] = -0.0
        held[::5] = xi[recv[::5]]                    # exact cancellations
        mask = [rng.random(len(recv)) < 0.8, np.ones(len(recv), bool), None][n % 3]
        want = controller.fleet_coupling(xi, recv, send, mask=mask, neighbour_xi=held)
        got = controller.fleet_coupling(xi, recv, send, mask=mask, neighbour_xi=held, slots=slots)
        assert got.tobytes() == want.tobytes()       # the same bits, the sign of every zero included
    assert controller.edge_slots(np.repeat(np.arange(2), controller.SLOTS_MAX + 1), 2) is None
