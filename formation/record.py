"""The per-frame record of a run: what the supervisor records and ``formation reference`` returns.

Leading axis is the frame k = 0..l-1, second the robot. Written to ``record.npz`` by
:mod:`formation.results`; filled by :class:`formation.supervisor.recorder.Recorder`.
"""
from __future__ import annotations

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
    def empty(cls, l, m):
        return cls(t=np.zeros(l), pose_true=np.full((l, m, 3), np.nan), pose_meas=np.full((l, m, 3), np.nan),
                   valid=np.zeros((l, m), bool), ref=np.full((l, m, 2), np.nan),
                   xi=np.full((l, m, 4), np.nan), cmd=np.full((l, m, 2), np.nan),
                   zeta=np.full((l, m), np.nan))
