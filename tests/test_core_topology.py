"""Topology as data: presets A-F (docs/design.md, "References and topologies"), edge lists, generators, Laplacian.

Convention: edge j -> i means robot i receives robot j's error, A[i, j] = 1 (0-based indices).
"""
from __future__ import annotations

import numpy as np
import pytest

from formation import topology
from formation.topology import edges, from_edges, generate, laplacian, parse_edge, preset

# the six topologies of the paper for four robots, written out by hand (row = receiver)
PRESETS_4 = {
    "A": [[0, 0, 0, 0],
          [0, 0, 0, 0],
          [0, 0, 0, 0],
          [0, 0, 0, 0]],
    "B": [[0, 1, 1, 1],
          [1, 0, 1, 1],
          [1, 1, 0, 1],
          [1, 1, 1, 0]],
    "C": [[0, 1, 0, 0],          # undirected chain 1-2-3-4
          [1, 0, 1, 0],
          [0, 1, 0, 1],
          [0, 0, 1, 0]],
    "D": [[0, 0, 0, 0],          # directed chain 1->2->3->4: 2 receives 1, 3 receives 2, 4 receives 3
          [1, 0, 0, 0],
          [0, 1, 0, 0],
          [0, 0, 1, 0]],
    "E": [[0, 1, 0, 1],          # undirected ring 1-2-3-4-1
          [1, 0, 1, 0],
          [0, 1, 0, 1],
          [1, 0, 1, 0]],
    "F": [[0, 0, 0, 1],          # directed ring 1->2->3->4->1: 1 receives 4
          [1, 0, 0, 0],
          [0, 1, 0, 0],
          [0, 0, 1, 0]],
}
EDGES_4 = {
    "A": [],
    "D": ["1->2", "2->3", "3->4"],
    "F": ["4->1", "1->2", "2->3", "3->4"],
}


@pytest.mark.parametrize("letter", sorted(PRESETS_4))
def test_presets_for_four_robots(letter):
    A = preset(letter, 4)
    np.testing.assert_array_equal(A, PRESETS_4[letter])
    assert A.shape == (4, 4) and np.all(np.diag(A) == 0)


@pytest.mark.parametrize("letter", sorted(EDGES_4))
def test_preset_edge_lists(letter):
    assert edges(preset(letter, 4)) == EDGES_4[letter]
    np.testing.assert_array_equal(from_edges(EDGES_4[letter], 4), PRESETS_4[letter])


def test_directed_presets_are_not_symmetric_and_undirected_are():
    for letter in "ABCE":
        A = preset(letter, 4)
        np.testing.assert_array_equal(A, A.T)
    for letter in "DF":
        A = preset(letter, 4)
        assert not np.array_equal(A, A.T)


def test_unknown_preset_and_generator():
    with pytest.raises(ValueError, match="preset"):
        preset("G", 4)
    with pytest.raises(ValueError, match="generator"):
        generate("lattice", 4)
    with pytest.raises(ValueError, match="k >= 1"):
        generate("k-nearest", 5, k=0)


# ------------------------------------------------------------------ edge lists
def test_parse_edge():
    assert parse_edge("1->2", 4) == (1, 0)        # robot 2 (index 1) receives from robot 1 (index 0)
    assert parse_edge(" 4 -> 1 ", 4) == (0, 3)
    A = from_edges(["1->2", "3->2", "2->4"], 4)
    assert topology.in_neighbours(A, 1) == [0, 2]
    assert topology.out_neighbours(A, 1) == [3]
    assert topology.in_neighbours(A, 0) == []
    np.testing.assert_array_equal(A, [[0, 0, 0, 0], [1, 0, 1, 0], [0, 0, 0, 0], [0, 1, 0, 0]])


@pytest.mark.parametrize("text,match", [
    ("1-2", "not of the form"),
    ("1->", "not of the form"),
    ("a->b", "not of the form"),
    ("1->2->3", "not of the form"),
    ("-1->2", "not of the form"),
    ("", "not of the form"),
    (12, "not of the form"),
    ("9->1", "robot 9"),
    ("1->5", "robot 5"),
    ("0->1", "robot 0"),
    ("2->2", "self-loop"),
])
def test_parse_edge_errors(text, match):
    with pytest.raises(ValueError, match=match):
        parse_edge(text, 4)


def test_edges_roundtrip_on_random_graphs():
    rng = np.random.default_rng(5)
    for _ in range(20):
        A = (rng.random((7, 7)) < 0.3).astype(np.int8)
        np.fill_diagonal(A, 0)
        np.testing.assert_array_equal(from_edges(edges(A), 7), A)


# ------------------------------------------------------------------ generators for m robots
@pytest.mark.parametrize("m", [1, 2, 3, 6, 11])
def test_generators(m):
    I = np.eye(m, dtype=int)
    ids = np.arange(m)
    comp = generate("complete", m)
    np.testing.assert_array_equal(comp, 1 - I)
    np.testing.assert_array_equal(generate("none", m), np.zeros((m, m)))
    # directed path: i receives from i-1 only
    dp = generate("directed-path", m)
    expect = np.zeros((m, m), int)
    expect[ids[1:], ids[1:] - 1] = 1
    np.testing.assert_array_equal(dp, expect)
    np.testing.assert_array_equal(generate("path", m), expect + expect.T)
    # directed ring: i receives from i-1 (mod m); robot 1 from robot m
    dr = generate("directed-ring", m)
    if m >= 2:
        expect_ring = np.zeros((m, m), int)
        expect_ring[ids, (ids - 1) % m] = 1
        np.fill_diagonal(expect_ring, 0)
        np.testing.assert_array_equal(dr, expect_ring)
        ring = generate("ring", m)
        np.testing.assert_array_equal(ring, np.minimum(expect_ring + expect_ring.T, 1))
        assert ring.sum(axis=1).tolist() == ([1] * m if m == 2 else [2] * m)
    else:
        assert dr.sum() == 0 and generate("ring", m).sum() == 0
    # star: robot 1 is the hub, both ways
    st = generate("star", m)
    assert st[0, 1:].tolist() == [1] * (m - 1) and st[1:, 0].tolist() == [1] * (m - 1)
    assert st[1:, 1:].sum() == 0 and st[0, 0] == 0
    for A in (comp, dp, dr, st):
        assert np.all(np.diag(A) == 0)


def test_k_nearest():
    A = generate("k-nearest", 6, k=2)
    # robot i linked both ways to i +- 1 and i +- 2
    expect = np.zeros((6, 6), int)
    for i in range(6):
        for j in range(6):
            if 1 <= abs(i - j) <= 2:
                expect[i, j] = 1
    np.testing.assert_array_equal(A, expect)
    np.testing.assert_array_equal(generate("k-nearest", 6, k=1), generate("path", 6))
    np.testing.assert_array_equal(generate("k-nearest", 4, k=10), generate("complete", 4))


def test_presets_generalise_to_m_robots():
    for letter, name in topology.PRESETS.items():
        np.testing.assert_array_equal(preset(letter, 7), generate(name, 7))


# ------------------------------------------------------------------ Laplacian
def test_laplacian_of_presets():
    # L_ii = |N_i| (number received from), L_ij = -1 for j in N_i; rows sum to zero
    L = laplacian(preset("F", 4))
    np.testing.assert_array_equal(L, [[1, 0, 0, -1], [-1, 1, 0, 0], [0, -1, 1, 0], [0, 0, -1, 1]])
    L = laplacian(preset("D", 4))
    np.testing.assert_array_equal(L, [[0, 0, 0, 0], [-1, 1, 0, 0], [0, -1, 1, 0], [0, 0, -1, 1]])
    L = laplacian(preset("B", 4))
    np.testing.assert_array_equal(L, 4 * np.eye(4) - np.ones((4, 4)))
    for letter in PRESETS_4:
        L = laplacian(preset(letter, 4))
        np.testing.assert_array_equal(L.sum(axis=1), 0)
    # spectra: complete graph {0, 4, 4, 4}; undirected 4-ring {0, 2, 2, 4}; directed 4-ring 1 - i^k
    np.testing.assert_allclose(np.sort(np.linalg.eigvalsh(laplacian(preset("B", 4)))), [0, 4, 4, 4], atol=1e-12)
    np.testing.assert_allclose(np.sort(np.linalg.eigvalsh(laplacian(preset("E", 4)))), [0, 2, 2, 4], atol=1e-12)
    ev = np.linalg.eigvals(laplacian(preset("F", 4)))
    expect = 1 - np.exp(2j * np.pi * np.arange(4) / 4)
    np.testing.assert_allclose(np.sort_complex(np.round(ev, 12)), np.sort_complex(np.round(expect, 12)), atol=1e-12)
