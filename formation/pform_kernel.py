"""The compiled kernel of P_form for large fleets (numba, parallel over both cores).

For every pair i < j it accumulates, over the l frames,

    S_ij = sum_k ( |r_i(k) - r_j(k)| - |z_i(k) - z_j(k)| )^2          (m^2)

over robot-major copies of the positions, block of :data:`BLOCK_FRAMES` frames by block, with
no other temporaries: the work of ``indicators.p_form`` for 1000 robots x 10,000 frames (5e9
pair distances) without its ~10 numpy passes per block. A block of every robot's positions
(1000 robots: 4 MB, 8 MB with moving references) stays in the cache while all pairs use it,
instead of every pair streaming whole 80 KB rows from memory. Rows of the pair triangle are
handed out in pairs (i, m-2-i) so both threads get the same number of pairs. The reduction may
be reassociated (vectorised, and summed block by block); NaNs propagate as in numpy. Compiled on
first use and cached beside this file.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

_FLAGS = {"reassoc", "contract", "nsz"}       # vectorise the sum; keep NaN/inf semantics
#: frames per block (1000 robots: 4 MB of positions a block)
BLOCK_FRAMES = 256


@njit(fastmath=_FLAGS, cache=True)
def _row(i, x, y, xr, yr, rigid, c, acc):
    m, l = x.shape
    s = i * (2 * m - i - 1) // 2
    for j in range(i + 1, m):
        a = 0.0
        if rigid:
            cij = c[s + j - i - 1]
            for k in range(l):
                dx = x[j, k] - x[i, k]
                dy = y[j, k] - y[i, k]
                d = cij - np.sqrt(dx * dx + dy * dy)
                a += d * d
        else:
            for k in range(l):
                dx = x[j, k] - x[i, k]
                dy = y[j, k] - y[i, k]
                rx = xr[j, k] - xr[i, k]
                ry = yr[j, k] - yr[i, k]
                d = np.sqrt(rx * rx + ry * ry) - np.sqrt(dx * dx + dy * dy)
                a += d * d
        acc[s + j - i - 1] += a


@njit(parallel=True, cache=True)
def _triangle(x, y, xr, yr, rigid, c, acc):
    """Add one block's sums to ``acc`` (every pair's row of the triangle)."""
    m = x.shape[0]
    for h in prange(m // 2):
        _row(h, x, y, xr, yr, rigid, c, acc)
        if m - 2 - h > h:
            _row(m - 2 - h, x, y, xr, yr, rigid, c, acc)


def warm() -> float:
    """Compile the kernel into numba's cache now (``make install`` calls it), so that the first large
    run does not pay the compilation (about 2 s here); returns the seconds it took."""
    import time
    t = time.perf_counter()
    pos = np.random.default_rng(0).random((3, 4, 2))
    sum_squared_deltas(pos, pos)
    return time.perf_counter() - t


def sum_squared_deltas(ref_pos, meas_pos, rigid_distances=None):
    """``S_ij`` ``(P,)`` in ``np.triu_indices`` order, from ``(l, m, 2)`` references and measurements.

    ``rigid_distances`` ``(P,)``: the constant ``|r_i - r_j|`` of a rigid reference (then
    ``ref_pos`` is not read per frame).
    """
    l, m = meas_pos.shape[:2]
    acc = np.zeros(m * (m - 1) // 2)
    rigid = rigid_distances is not None
    c = np.ascontiguousarray(rigid_distances, dtype=float) if rigid else np.zeros(0)
    for k0 in range(0, l, BLOCK_FRAMES):
        blk = slice(k0, min(k0 + BLOCK_FRAMES, l))
        x = np.ascontiguousarray(meas_pos[blk, :, 0].T)
        y = np.ascontiguousarray(meas_pos[blk, :, 1].T)
        if rigid:
            _triangle(x, y, x, y, True, c, acc)
        else:
            _triangle(x, y, np.ascontiguousarray(ref_pos[blk, :, 0].T), np.ascontiguousarray(ref_pos[blk, :, 1].T),
                      False, c, acc)
    return acc
