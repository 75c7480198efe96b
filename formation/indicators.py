"""Performance indicators of the paper, eqs. (27)-(30).

Over the l frames of a run::

    P_ind  = sum_i sqrt( (1/l) sum_k |xi_i(k)|^2 )                       (m and m/s mixed, as in the paper)
    P_form = sum_{i<j} sqrt( (1/l) sum_k delta_ij(k)^2 ),
             delta_ij = |r_i - r_j| - |z_i - z_j|                          (m)
    P_total = mu_ind P_ind + mu_form P_form
"""
from __future__ import annotations

import numpy as np


def p_ind(xi):
    """``(P_ind, per_robot)`` from ``xi`` ``(l, m, 4)``; per_robot is ``(m,)``."""
    xi = np.asarray(xi, dtype=float)
    per_robot = np.sqrt(np.mean(np.sum(xi * xi, axis=2), axis=0))
    return float(per_robot.sum()), per_robot


def pair_distances(pos):
    """``|p_i - p_j|`` for i < j: ``(l, P)`` from ``(l, m, 2)``, pairs in ``np.triu_indices`` order."""
    pos = np.asarray(pos, dtype=float)
    i, j = np.triu_indices(pos.shape[1], k=1)
    d = pos[:, i, :] - pos[:, j, :]
    return np.hypot(d[..., 0], d[..., 1])


def p_form(ref_pos, meas_pos, chunk_elements=4_000_000):
    """``(P_form, per_pair)`` from references and measured positions, each ``(l, m, 2)``.

    Frames are taken in chunks so that large fleets (m(m-1)/2 pairs) fit in memory.
    """
    ref_pos = np.asarray(ref_pos, dtype=float)
    meas_pos = np.asarray(meas_pos, dtype=float)
    l, m = ref_pos.shape[:2]
    pairs = m * (m - 1) // 2
    acc = np.zeros(pairs)
    step = max(1, chunk_elements // max(pairs, 1))
    for a in range(0, l, step):
        delta = pair_distances(ref_pos[a:a + step]) - pair_distances(meas_pos[a:a + step])
        acc += np.sum(delta * delta, axis=0)
    per_pair = np.sqrt(acc / l)
    return float(per_pair.sum()), per_pair


def p_total(pind, pform, mu_ind=1.0, mu_form=1.0):
    """``mu_ind P_ind + mu_form P_form``."""
    return mu_ind * pind + mu_form * pform
