"""Indicators P_ind, P_form, P_total (paper eqs. 27-30, docs/design.md "Indicators") on hand-computed examples."""
from __future__ import annotations

import math

import numpy as np
import pytest

from formation import indicators
from formation.indicators import p_form, p_ind, p_total


def naive_p_form(ref, meas):
    """The formula as written: sum over i<j of sqrt(mean_k (|r_i-r_j| - |z_i-z_j|)^2), all at once."""
    l, m = ref.shape[:2]
    per = []
    for i in range(m):
        for j in range(i + 1, m):
            d = np.linalg.norm(ref[:, i] - ref[:, j], axis=1) - np.linalg.norm(meas[:, i] - meas[:, j], axis=1)
            per.append(math.sqrt(float(np.sum(d * d)) / l))
    return sum(per), np.array(per)


def test_p_ind_hand_example():
    # l = 2 frames, m = 3 robots, xi = (e_x, e_y, e'_x, e'_y)
    xi = np.zeros((2, 3, 4))
    xi[0, 0] = [3, 4, 0, 0]        # robot 1: |xi|^2 = 25 then 0    -> sqrt(25/2) = 5/sqrt(2)
    xi[:, 1] = [1, 1, 1, 1]        # robot 2: |xi|^2 = 4 both frames -> sqrt(4)   = 2
    xi[0, 2] = [0, 0, 0, 2]        # robot 3: |xi|^2 = 4 then 0     -> sqrt(4/2)  = sqrt(2)
    P, per = p_ind(xi)
    np.testing.assert_allclose(per, [5 / math.sqrt(2), 2.0, math.sqrt(2)], rtol=1e-15)
    assert P == pytest.approx(5 / math.sqrt(2) + 2 + math.sqrt(2), rel=1e-15)
    assert per.sum() == pytest.approx(P, rel=1e-15)


def test_p_ind_mean_is_over_frames_not_sum():
    # the same error in every frame gives the same P_ind whatever the run length
    for l in (1, 10, 1000):
        xi = np.full((l, 2, 4), 0.5)           # |xi| = 1 for both robots
        assert p_ind(xi)[0] == pytest.approx(2.0, rel=1e-14)


def test_p_form_hand_example():
    # references (constant): r1 = (0,0), r2 = (1,0), r3 = (0,1): |r12| = 1, |r13| = 1, |r23| = sqrt(2)
    ref = np.array([[[0, 0], [1, 0], [0, 1]]] * 2, dtype=float)
    meas = ref.copy()
    meas[1, 1] = [2, 0]                        # frame 1: robot 2 is 1 m too far right
    # frame 0: all deltas 0. frame 1: |z12| = 2 -> delta12 = -1; |z13| = 1 -> 0; |z23| = sqrt(5)
    P, per = p_form(ref, meas)
    expect = [1 / math.sqrt(2), 0.0, (math.sqrt(5) - math.sqrt(2)) / math.sqrt(2)]
    np.testing.assert_allclose(per, expect, rtol=1e-14, atol=1e-15)
    assert P == pytest.approx(sum(expect), rel=1e-14)


def test_p_form_translation_and_rotation_invariant_but_not_scale():
    rng = np.random.default_rng(3)
    ref = rng.uniform(-1, 1, (5, 4, 2))
    # a rigidly moved and rotated copy of the reference has exactly the desired distances
    c, s = math.cos(0.7), math.sin(0.7)
    meas = ref @ np.array([[c, s], [-s, c]]) + [3.0, -2.0]
    assert p_form(ref, meas)[0] == pytest.approx(0.0, abs=1e-13)
    # scaling by 1.1 makes every delta -0.1 |r_ij|: per_pair = 0.1 rms_k |r_ij|
    P, per = p_form(ref, 1.1 * ref)
    _, dref = naive_p_form(ref, np.zeros_like(ref))
    np.testing.assert_allclose(per, 0.1 * dref, rtol=1e-12)


def test_p_total_weights():
    assert p_total(2.0, 3.0) == 5.0                        # mu = 1 by default
    assert p_total(2.0, 3.0, 0.5, 2.0) == pytest.approx(0.5 * 2 + 2 * 3, rel=1e-15)
    assert p_total(2.0, 3.0, 0.0, 1.0) == 3.0
    assert p_total(2.0, 3.0, 1.0, 0.0) == 2.0


@pytest.mark.parametrize("rigid", [False, True])
@pytest.mark.parametrize("chunk", [1, 7, 64, 1000, 10 ** 9])
def test_p_form_chunking_matches_unchunked_formula(rigid, chunk):
    rng = np.random.default_rng(11)
    l, m = 37, 9
    if rigid:       # c(t) + d_i, like every kind in formation.trajectory (the fast path)
        ref = rng.uniform(-1, 1, (1, m, 2)) + rng.uniform(-2, 2, (l, 1, 2))
    else:           # a reference whose shape changes: pair distances recomputed per frame
        ref = rng.uniform(-1, 1, (l, m, 2))
    meas = ref + rng.normal(0, 0.01, ref.shape)
    assert (indicators._rigid_distances(ref) is not None) == rigid      # both code paths covered
    P0, per0 = naive_p_form(ref, meas)
    P, per = p_form(ref, meas, chunk_elements=chunk)
    assert per.shape == (m * (m - 1) // 2,)
    np.testing.assert_allclose(per, per0, rtol=1e-10)
    assert P == pytest.approx(P0, rel=1e-12)


def test_p_form_pair_order_is_triu():
    # only robot 3 of 4 is off: pairs (1,3), (2,3), (3,4) nonzero, in triu order indices 1, 3, 5
    ref = np.zeros((3, 4, 2))
    ref[:, :, 0] = [0, 1, 2, 3]
    meas = ref.copy()
    meas[:, 2, 1] = 0.5
    _, per = p_form(ref, meas)
    i, j = np.triu_indices(4, 1)
    assert list(zip(i[per > 0] + 1, j[per > 0] + 1)) == [(1, 3), (2, 3), (3, 4)]
    # pair (2,3): |r| = 1, |z| = sqrt(1.25)
    assert per[3] == pytest.approx(math.sqrt(1.25) - 1, rel=1e-14)


def test_p_form_single_robot_and_pair_distances():
    P, per = p_form(np.zeros((5, 1, 2)), np.zeros((5, 1, 2)))
    assert P == 0.0 and per.shape == (0,)
    pos = np.array([[[0, 0], [3, 4], [0, 1]]], dtype=float)
    np.testing.assert_allclose(indicators.pair_distances(pos), [[5.0, 1.0, math.sqrt(9 + 9)]], rtol=1e-15)
