"""Emulated communication on the error exchange: sharing rate, delay and loss.

This kernel has no netem, so the effects are applied in the application, and
seeded, so lockstep stays deterministic. With ``share_every = n``,
``delay_frames = d`` and ``loss = p``:

* robot j publishes ``xi_j(k)`` only on frames with ``k % n == 0``;
* at frame k robot i wants neighbour j's newest message of frame
  ``s(k) = n * floor((k - d) / n)`` (none while ``k < d``);
* that message is dropped on arrival with probability p, decided by
  :func:`lost` from ``(seed, i, j, s)`` alone, so every process agrees;
* robot i then uses the newest message it holds; a neighbour it holds nothing
  from yet contributes no coupling term [choice].

The defaults ``n = 1, d = 0, p = 0`` are the exact loop of DESIGN section 3.
"""
from __future__ import annotations

import numpy as np

_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def publishes(k, share_every):
    """Whether a robot publishes its error at frame k."""
    return k % share_every == 0


def wanted_frame(k, share_every, delay_frames):
    """Frame of the neighbour message wanted at frame k, or -1 when none is due yet."""
    s = k - delay_frames
    if s < 0:
        return -1
    return s - s % share_every


def _splitmix64(x):
    x = (x + np.uint64(0x9E3779B97F4A7C15)) & _M64
    x = ((x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & _M64
    x = ((x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & _M64
    return x ^ (x >> np.uint64(31))


def lost(seed, receiver, sender, frame, loss):
    """Deterministic loss draw for link ``sender -> receiver`` (0-based) at a frame.

    Vectorised over ``receiver``/``sender``/``frame`` arrays. Returns a bool (array).
    """
    if loss <= 0:
        return np.zeros(np.broadcast(np.asarray(receiver), np.asarray(sender), np.asarray(frame)).shape, bool)
    with np.errstate(over="ignore"):
        h = _splitmix64(np.uint64(seed & 0xFFFFFFFF) * np.uint64(0x100000001B3))
        h = _splitmix64(h ^ np.asarray(receiver, dtype=np.uint64) * np.uint64(0x9E3779B1))
        h = _splitmix64(h ^ np.asarray(sender, dtype=np.uint64) * np.uint64(0x85EBCA77))
        h = _splitmix64(h ^ np.asarray(frame, dtype=np.uint64))
    u = (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)
    return u < loss
