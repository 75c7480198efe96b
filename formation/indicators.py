"""Performance indicators of the paper, eqs. (27)-(30).

Over the l frames of a run::

    P_ind  = sum_i sqrt( (1/l) sum_k |xi_i(k)|^2 )                       (m and m/s mixed, as in the paper)
    P_form = sum_{i<j} sqrt( (1/l) sum_k delta_ij(k)^2 ),
             delta_ij = |r_i - r_j| - |z_i - z_j|                          (m)
    P_total = mu_ind P_ind + mu_form P_form

A run that lost frames (a robot gone in realtime) is measured over the frames
present: each robot's term of P_ind over its own frames, P_form over the frames
in which every robot is present (docs/design.md, "Indicators").
"""
from __future__ import annotations

import warnings

import numpy as np


def p_ind(xi, present=None):
    """``(P_ind, per_robot)`` from ``xi`` ``(l, m, 4)``; per_robot is ``(m,)``.

    ``present`` ``(l, m)`` bool marks the entries recorded (the others are NaN); None means all.
    A robot with no frame at all has a NaN term, left out of the sum.
    """
    xi = np.asarray(xi, dtype=float)
    if present is None or present.all():
        l = xi.shape[0]
        per_robot = np.sqrt(np.einsum("kic,kic->i", xi, xi) / l) if l else np.full(xi.shape[1], np.nan)
        return float(per_robot.sum()), per_robot
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)      # robots with no frame at all
        per_robot = np.sqrt(np.nanmean(np.sum(xi ** 2, axis=2), axis=0))
    return float(np.nansum(per_robot)), per_robot


def pair_distances(pos):
    """``|p_i - p_j|`` for i < j: ``(l, P)`` from ``(l, m, 2)``, pairs in ``np.triu_indices`` order."""
    pos = np.asarray(pos, dtype=float)
    i, j = np.triu_indices(pos.shape[1], k=1)
    d = pos[:, i, :] - pos[:, j, :]
    return np.hypot(d[..., 0], d[..., 1])


#: a reference whose positions relative to robot 1 move by at most this (m) over the run is rigid.
RIGID_TOLERANCE = 1e-13
#: values per block of frames of the rigidity check (bounds its temporaries: 8 MB).
RIGID_BLOCK_ELEMENTS = 1 << 20


def _rigid_distances(ref_pos):
    """Pair distances ``(P,)`` of frame 0 when the reference is a rigid translation, else None.

    Every kind in :mod:`formation.trajectory` is ``c(t) + d_i``, so ``r_i - r_1`` is the same in
    every frame up to rounding (a few 1e-16 m); then ``|r_i - r_j|`` is constant and need not be
    recomputed for every frame. The check is ``O(l m)``, over blocks of frames.
    """
    l, m = ref_pos.shape[:2]
    rel0 = ref_pos[0] - ref_pos[0, :1]
    # in blocks of frames (about RIGID_BLOCK_ELEMENTS values each), so a large record is not
    # copied three times over (1000 robots x 10,000 frames: 160 MB per temporary)
    step = max(1, RIGID_BLOCK_ELEMENTS // max(1, 2 * m))
    for a in range(0, l, step):
        rel = ref_pos[a:a + step] - ref_pos[a:a + step, :1, :]
        np.subtract(rel, rel0, out=rel)
        np.abs(rel, out=rel)
        if not np.all(rel <= RIGID_TOLERANCE):
            return None
    return pair_distances(ref_pos[:1])[0]


#: above this many pair distances (l * m(m-1)/2) P_form runs in the compiled kernel of
#: :mod:`formation.pform_kernel` (numba, both cores); below it, in numpy (no compile, no import).
KERNEL_MIN_WORK = 20_000_000


def p_form(ref_pos, meas_pos, present=None, chunk_elements=1 << 16, kernel=None):
    """``(P_form, per_pair)`` from references and measured positions, each ``(l, m, 2)``.

    ``present`` ``(l, m)`` bool as for :func:`p_ind`: only the frames in which every robot is
    present count; with none, every term is NaN and P_form is 0.

    ``kernel``: None picks the compiled kernel for large work (``KERNEL_MIN_WORK``) when numba
    is installed, True/False forces it on/off. Both give the same result to ~1e-14 relative
    (summation order); one run always takes one path, so a distributed run and the reference
    on the same arrays agree to the bit.

    ``per_pair`` is ``(P,)``, ``P = m(m-1)/2``, pairs in ``np.triu_indices`` order. The work is
    ``O(l m^2)``; it is done row by row of the pair triangle (robot i against robots j > i) over
    blocks of frames, with preallocated buffers of about ``chunk_elements`` values each, so large
    fleets need little memory and stay in cache (1000 robots x 10,000 frames: ~5e9 pair
    distances). The result does not depend on ``chunk_elements`` beyond rounding.
    """
    ref_pos = np.asarray(ref_pos, dtype=float)
    meas_pos = np.asarray(meas_pos, dtype=float)
    if present is not None and not present.all():
        frames = present.all(axis=1)
        if not frames.any():
            m = ref_pos.shape[1]
            return 0.0, np.full(m * (m - 1) // 2, np.nan)
        pform, per_pair = p_form(ref_pos[frames], meas_pos[frames], chunk_elements=chunk_elements, kernel=kernel)
        return float(np.nansum(per_pair)), per_pair
    l, m = ref_pos.shape[:2]
    pairs = m * (m - 1) // 2
    acc = np.zeros(pairs)
    if pairs == 0 or l == 0:
        per_pair = np.sqrt(acc / l) if l else np.full(pairs, np.nan)
        return float(per_pair.sum()), per_pair
    rigid = _rigid_distances(ref_pos)
    if kernel is None:
        kernel = l * pairs >= KERNEL_MIN_WORK and _have_kernel()
    if kernel:
        from . import pform_kernel
        acc = pform_kernel.sum_squared_deltas(ref_pos, meas_pos, rigid)
        per_pair = np.sqrt(acc / l)
        return float(per_pair.sum()), per_pair
    row_start = np.concatenate([[0], np.cumsum(np.arange(m - 1, 0, -1))])
    block = max(1, min(l, int(chunk_elements) // (m - 1)))
    b_dx, b_dy = np.empty((m - 1, block)), np.empty((m - 1, block))
    b_ref = np.empty((m - 1, block)) if rigid is None else b_dx
    for a in range(0, l, block):
        f = min(block, l - a)
        # robot-major copies of this block of frames: rows are robots, columns frames
        xz = np.ascontiguousarray(meas_pos[a:a + f, :, 0].T)
        yz = np.ascontiguousarray(meas_pos[a:a + f, :, 1].T)
        if rigid is None:
            xr = np.ascontiguousarray(ref_pos[a:a + f, :, 0].T)
            yr = np.ascontiguousarray(ref_pos[a:a + f, :, 1].T)
        for i in range(m - 1):
            n, s = m - i - 1, row_start[i]
            dx, dy, dr = b_dx[:n, :f], b_dy[:n, :f], b_ref[:n, :f]
            if rigid is None:                                  # |r_i - r_j| per frame
                np.subtract(xr[i + 1:], xr[i], out=dx)
                np.subtract(yr[i + 1:], yr[i], out=dy)
                np.multiply(dx, dx, out=dx)
                np.multiply(dy, dy, out=dy)
                np.add(dx, dy, out=dr)
                np.sqrt(dr, out=dr)
                ref_d = dr
            else:
                ref_d = rigid[s:s + n, None]
            np.subtract(xz[i + 1:], xz[i], out=dx)             # |z_i - z_j| per frame
            np.subtract(yz[i + 1:], yz[i], out=dy)
            np.multiply(dx, dx, out=dx)
            np.multiply(dy, dy, out=dy)
            np.add(dx, dy, out=dx)
            np.sqrt(dx, out=dx)
            np.subtract(ref_d, dx, out=dx)                     # delta_ij(k)
            np.multiply(dx, dx, out=dx)
            acc[s:s + n] += dx.sum(axis=1)
    per_pair = np.sqrt(acc / l)
    return float(per_pair.sum()), per_pair


def _have_kernel() -> bool:
    import importlib.util
    return importlib.util.find_spec("numba") is not None


def p_total(pind, pform, mu_ind=1.0, mu_form=1.0):
    """``mu_ind P_ind + mu_form P_form``."""
    return mu_ind * pind + mu_form * pform
