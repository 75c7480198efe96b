"""The per-frame record of a run: what the supervisor records and ``formation reference`` returns.

Leading axis is the frame k = 0..l-1, second the robot. Written to ``record.npz`` by
:mod:`formation.results`; filled by :class:`formation.supervisor.recorder.Recorder`.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np


@dataclass
class Record:
    """Per-frame record of a run; leading axis is the frame k = 0..l-1."""

    t: np.ndarray            # (l,) s
    pose_true: np.ndarray    # (l, m, 3) true pose at t_k (after perturbations)
    pose_meas: np.ndarray    # (l, m, 3) pose the agent used (measurement, or estimate on dropout)
    valid: np.ndarray        # (l, m) robot seen by the camera in frame k
    ref: np.ndarray          # (l, m, 2) r_i(t_k)
    xi: np.ndarray           # (l, m, 4) published tracking errors
    cmd: np.ndarray          # (l, m, 2) commanded (v, omega)
    zeta: np.ndarray         # (l, m) compensator state at frame k
    published_msgs: int = 0
    published_bytes: int = 0
    lost_msgs: int = 0                     # error messages lost by the emulated loss
    link_msgs: np.ndarray | None = None    # (E,) error messages delivered per edge
    link_bytes: np.ndarray | None = None   # (E,) payload bytes delivered per edge
    published_frames: np.ndarray | None = None   # (m,) frames at which each robot published its error
    hold_msgs: int = 0                           # hold markers sent (event trigger, lockstep)
    hold_bytes: int = 0
    link_hold_msgs: np.ndarray | None = None     # (E,) hold markers delivered per edge
    link_hold_bytes: np.ndarray | None = None

    @classmethod
    def unfilled(cls, l, m):
        """A record of l frames and m robots whose arrays are allocated and not yet written (their
        memory is not touched: :meth:`fill_unset` or :class:`FillAhead` give them their values)."""
        return cls(**{name: np.empty((l, *shape(m)), dtype) for name, (shape, dtype, _v) in ARRAYS.items()})

    @classmethod
    def empty(cls, l, m):
        """A record with nothing recorded: NaN everywhere, ``valid`` False, ``t`` 0."""
        rec = cls.unfilled(l, m)
        rec.fill_unset(0, l)
        return rec

    def fill_unset(self, a, b, names=None):
        """Frames ``[a, b)`` of the arrays ``names`` (None: all) to their unrecorded values."""
        for name in ARRAYS if names is None else names:
            getattr(self, name)[a:b] = ARRAYS[name][2]


#: the per-frame arrays of a Record: name -> (shape after the frame axis, from m; dtype; unrecorded value)
ARRAYS = {
    "t": (lambda m: (), float, 0.0),
    "pose_true": (lambda m: (m, 3), float, np.nan),
    "pose_meas": (lambda m: (m, 3), float, np.nan),
    "valid": (lambda m: (m,), bool, False),
    "ref": (lambda m: (m, 2), float, np.nan),
    "xi": (lambda m: (m, 4), float, np.nan),
    "cmd": (lambda m: (m, 2), float, np.nan),
    "zeta": (lambda m: (m,), float, np.nan),
}

#: frames per block that :class:`FillAhead` fills (1000 robots: about 26 MB).
FILL_BLOCK_FRAMES = 250


class FillAhead:
    """Gives an :meth:`Record.unfilled` record its unrecorded values (:meth:`Record.fill_unset`)
    block of frames by block of frames on a thread of its own, ahead of the loop that records.

    A large record is mostly the cost of touching fresh memory the first time (1000 robots x
    10,000 frames: 1.2 GB); done here, it runs beside the loop instead of before it. The loop calls
    :meth:`wait` ``(k)`` before it writes frame k; ``names`` are the arrays to fill (the others are
    written whole before the loop). :meth:`stop` ends the thread early (a failed run).
    """

    def __init__(self, rec: Record, names, block=None):
        self.rec = rec
        self.names = tuple(names)
        self.frames = rec.valid.shape[0]
        self.block = max(1, int(FILL_BLOCK_FRAMES if block is None else block))
        self.filled = 0                     # frames 0..filled-1 have their values
        self._cond = threading.Condition()
        self._stopped = False
        self.error = None
        self._thread = threading.Thread(target=self._work, name="record fill", daemon=True)
        self._thread.start()

    def _work(self):
        try:
            for a in range(0, self.frames, self.block):
                if self._stopped:
                    return
                b = min(a + self.block, self.frames)
                self.rec.fill_unset(a, b, self.names)
                with self._cond:
                    self.filled = b
                    self._cond.notify_all()
        except BaseException as exc:        # handed to wait()
            with self._cond:
                self.error = exc
                self._cond.notify_all()

    def wait(self, k):
        """Return once frame k has its values (at once for k past the last frame)."""
        if k < self.filled or k >= self.frames:
            return
        with self._cond:
            while self.filled <= k and self.error is None:
                self._cond.wait()
        if self.error is not None:
            raise self.error

    def stop(self):
        self._stopped = True
        self._thread.join()
