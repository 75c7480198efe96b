"""Emulated error exchange (share_every, delay_frames, loss) and the control law it feeds."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import resolved

from formation import controller, exchange, scenario, simulation
from formation.exchange import lost, publishes, wanted_frame


# ------------------------------------------------------------------ the rules
def test_publishes():
    assert [publishes(k, 1) for k in range(4)] == [True] * 4
    assert [k for k in range(12) if publishes(k, 4)] == [0, 4, 8]


def test_wanted_frame_hand_table():
    assert [wanted_frame(k, 1, 0) for k in range(5)] == [0, 1, 2, 3, 4]
    assert [wanted_frame(k, 3, 0) for k in range(8)] == [0, 0, 0, 3, 3, 3, 6, 6]
    assert [wanted_frame(k, 1, 2) for k in range(5)] == [-1, -1, 0, 1, 2]
    # n = 3, d = 2: s(k) = 3 floor((k - 2) / 3)
    assert [wanted_frame(k, 3, 2) for k in range(9)] == [-1, -1, 0, 0, 0, 3, 3, 3, 6]


@pytest.mark.parametrize("n,d", [(1, 0), (2, 0), (3, 1), (5, 7), (1, 4)])
def test_wanted_frame_is_newest_published_frame_not_later_than_k_minus_d(n, d):
    for k in range(60):
        s = wanted_frame(k, n, d)
        published = [f for f in range(k + 1) if publishes(f, n) and f <= k - d]
        assert s == (max(published) if published else -1)


def test_lost_deterministic_vectorised_and_rate():
    recv = np.arange(200)[:, None]
    frames = np.arange(1000)[None, :]
    a = lost(7, recv, 3, frames, 0.1)
    b = lost(7, recv, 3, frames, 0.1)
    assert a.shape == (200, 1000) and a.dtype == bool
    np.testing.assert_array_equal(a, b)
    assert a.mean() == pytest.approx(0.1, abs=0.005)          # 200,000 draws: sd 0.0007
    for p in (0.02, 0.5, 0.9):
        assert lost(1, recv, 0, frames, p).mean() == pytest.approx(p, abs=0.01)
    # scalar calls agree with the vectorised ones
    assert bool(lost(7, 5, 3, 17, 0.1)) == bool(a[5, 17])
    # no loss: nothing lost
    assert not lost(7, recv, 3, frames, 0.0).any()
    assert lost(7, recv, 3, frames, 0.0).shape == (200, 1000)


def test_lost_depends_on_seed_link_and_frame():
    f = np.arange(20000)
    base = lost(1, 0, 1, f, 0.5)
    for other in (lost(2, 0, 1, f, 0.5), lost(1, 1, 0, f, 0.5), lost(1, 0, 2, f, 0.5), lost(1, 0, 1, f + 1, 0.5)):
        agree = np.mean(base == other)
        assert agree == pytest.approx(0.5, abs=0.02)          # independent draws, not a copy
    # monotone in the loss level for the same draws: lost at p implies lost at p' > p
    lo, hi = lost(3, 0, 1, f, 0.2), lost(3, 0, 1, f, 0.6)
    assert np.all(hi[lo])


# ------------------------------------------------------------------ in the loop
def _reconstruct(sc, rec):
    """Recompute every command from the recorded xi with the exchange rules, independently of
    simulation.ErrorExchange: held_ij = newest arrived xi_j(s) with s = wanted_frame(k)."""
    n, d, p = sc.comm["share_every"], sc.comm["delay_frames"], sc.comm["loss"]
    m, l = sc.m, rec.t.shape[0]
    held = {}
    for k in range(l):
        s = wanted_frame(k, n, d)
        if s >= 0 and (k == 0 or s != wanted_frame(k - 1, n, d)):
            for i, j in zip(sc.receivers, sc.senders):
                if not lost(sc.seed, i, j, s, p):
                    held[(i, j)] = rec.xi[s, j]
        csum = np.zeros((m, 4))
        for i, j in zip(sc.receivers, sc.senders):
            if (i, j) in held:
                csum[i] += rec.xi[k, i] - held[(i, j)]
        _, _, rdd = sc.reference.at(rec.t[k])
        u = controller.coupled_input(rec.xi[k], csum, rdd, sc.gains)
        v, w, zeta_next = controller.compensator(u, rec.pose_meas[k, :, 2], rec.zeta[k], sc.dt)
        np.testing.assert_allclose(rec.cmd[k, :, 0], v, rtol=0, atol=1e-13, err_msg=f"v at frame {k}")
        np.testing.assert_allclose(rec.cmd[k, :, 1], w, rtol=1e-12, atol=1e-12, err_msg=f"omega at frame {k}")
        if k + 1 < l:
            np.testing.assert_allclose(rec.zeta[k + 1], zeta_next, rtol=0, atol=1e-13)


@pytest.mark.parametrize("comm", [
    {},                                                     # exact loop: xi_j(k)
    {"share_every": 3},
    {"delay_frames": 4},
    {"share_every": 2, "delay_frames": 3, "loss": 0.3},
    {"loss": 0.5},
])
def test_loop_uses_neighbour_errors_by_the_exchange_rules(comm):
    raw = {"experiment": {"duration": 2.0, "seed": 5}, "topology": {"preset": "B"}, "communication": comm,
           "initial": [{"robot": 1, "offset": [-0.1, 0.05, 0.2]}, {"robot": 4, "offset": [0.0, -0.05, -0.1]}]}
    sc = scenario.build(resolved(raw))
    rec = simulation.simulate(sc)
    _reconstruct(sc, rec)
    # the published counts follow share_every; delivered follows loss and the 12 edges of B
    n = comm.get("share_every", 1)
    assert rec.published_msgs == sc.m * len([k for k in range(60) if publishes(k, n)])
    if not comm.get("loss"):
        wanted = {wanted_frame(k, n, comm.get("delay_frames", 0)) for k in range(60)} - {-1}
        np.testing.assert_array_equal(rec.link_msgs, len(wanted))


def test_exchange_changes_the_run():
    base = {"experiment": {"duration": 2.0}, "topology": {"preset": "B"},
            "initial": [{"robot": 1, "offset": [-0.1, 0.05, 0.2]}]}
    a = simulation.simulate(scenario.build(resolved(base)))
    b = simulation.simulate(scenario.build(resolved(dict(base, communication={"delay_frames": 5}))))
    assert np.max(np.abs(a.cmd - b.cmd)) > 1e-3
    # with delay, robots 2-4 get no coupling and stay exactly on their references for d = 5 frames
    assert np.max(np.abs(b.xi[:6, 1:])) < 1e-12
    assert np.max(np.abs(a.cmd[1, 1:, 1])) > 1e-3          # without delay they react at frame 0


# ------------------------------------------------------------------ the control law pieces
def test_tracking_error_hand_example():
    pose = np.array([[1.0, 2.0, np.pi / 2]])                # heading +y
    r = np.array([[1.5, 1.0]])
    rd = np.array([[0.1, 0.2]])
    xi = controller.tracking_error(pose, np.array([0.3]), r, rd)
    # e = r - h = (0.5, -1); e' = r' - zeta (cos, sin) = (0.1 - 0, 0.2 - 0.3)
    np.testing.assert_allclose(xi, [[0.5, -1.0, 0.1, -0.1]], atol=1e-15)


def test_coupled_input_and_coupling_sums_hand_example():
    g = controller.Gains(np.array([1.0, 2.0]), np.array([3.0, 4.0]), np.array([5.0, 6.0]), np.array([7.0, 8.0]))
    xi = np.array([[1.0, 2.0, 3.0, 4.0], [0.0, 1.0, 0.0, 1.0], [2.0, 0.0, 1.0, 0.0]])
    # robot 1 receives 2 and 3: sum (xi_1 - xi_j) = (1,1,3,3) + (-1,2,2,4) = (0,3,5,7)
    csum1 = controller.coupling_row(xi[0].tolist(), xi[1:].tolist(), [True, True])
    np.testing.assert_array_equal(csum1, [0, 3, 5, 7])
    recv, send = np.array([0, 0, 2]), np.array([1, 2, 0])   # 2->1, 3->1, 1->3
    cs = controller.fleet_coupling(xi, recv, send)
    np.testing.assert_array_equal(cs, [[0, 3, 5, 7], [0, 0, 0, 0], [1, -2, -2, -4]])
    # mask drops the edge 3->1; neighbour_xi overrides the value used on an edge
    cs = controller.fleet_coupling(xi, recv, send, mask=np.array([True, False, True]))
    np.testing.assert_array_equal(cs[0], xi[0] - xi[1])
    cs = controller.fleet_coupling(xi, recv, send, neighbour_xi=np.zeros((3, 4)))
    np.testing.assert_array_equal(cs[0], 2 * xi[0])
    np.testing.assert_array_equal(controller.fleet_coupling(xi, np.array([], int), np.array([], int)), 0)
    rdd = np.array([[0.5, -0.5]] * 3)
    w = controller.coupled_input(xi, controller.fleet_coupling(xi, recv, send), rdd, g)
    # robot 1, x: 0.5 + kd 3 + kp 1 + kd_c 5 + kp_c 0 = 0.5 + 3*3 + 1*1 + 7*5 + 5*0 = 45.5
    # robot 1, y: -0.5 + 4*4 + 2*2 + 8*7 + 6*3 = 93.5
    np.testing.assert_allclose(w[0], [45.5, 93.5], atol=1e-13)
    # robot 2 (no neighbours), x: 0.5 + 3*0 + 1*0 = 0.5; y: -0.5 + 4*1 + 2*1 = 5.5
    np.testing.assert_allclose(w[1], [0.5, 5.5], atol=1e-13)


def test_compensator_rotation_and_guard():
    # heading +y: u1 (forward) = w_y, u2 (lateral, left) = -w_x
    w = np.array([[1.0, 2.0], [1.0, 2.0], [0.0, 0.3], [0.0, 0.3]])
    theta = np.array([np.pi / 2, 0.0, 0.0, 0.0])
    zeta = np.array([0.1, 0.1, 0.0, -0.0005])
    v, om, zn = controller.compensator(w, theta, zeta, 0.01)
    np.testing.assert_allclose(v, zeta, atol=0)
    np.testing.assert_allclose(zn[:2], [0.1 + 0.01 * 2.0, 0.1 + 0.01 * 1.0], atol=1e-15)
    np.testing.assert_allclose(om[:2], [-1.0 / 0.1, 2.0 / 0.1], atol=1e-12)
    # |zeta| < 1e-3: divide by +-1e-3 with the sign of zeta, + for 0
    np.testing.assert_allclose(om[2:], [0.3 / 1e-3, -0.3 / 1e-3], rtol=1e-12)
    np.testing.assert_array_equal(controller.guarded([0.0, 5e-4, -5e-4, 0.002, -0.002]),
                                  [1e-3, 1e-3, -1e-3, 0.002, -0.002])
    np.testing.assert_allclose(controller.initial_zeta(np.array([[0.03, 0.04]])), [0.05], atol=1e-16)
    assert exchange.publishes(0, 5)
