"""The lab's two-camera localization, as a seeded measurement model.

At frame k the camera reports, for every robot, ``z_i(k) = q_i(k - d) + n``
where ``d = latency_frames`` (camera latency quantised to frames, the pose of
frame 0 before that), ``n ~ N(0, diag(s_p^2, s_p^2, s_h^2))`` (m, m, rad) and
the heading is wrapped to (-pi, pi]. Each robot is missing from a frame with
probability ``dropout``, except in frame 0, which is always complete so every
agent starts from a measurement [choice].

The random stream is ``numpy.random.default_rng(seed)``, drawn in a fixed order
every frame (noise ``(m, 3)`` then dropout ``(m,)``, each only when its level is
non-zero), so the in-process reference and the tracker process see the same
numbers for the same seed.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from .unicycle import wrap_angle


class Camera:
    """Measurement model for m robots; ``measure(k, q)`` -> ``(z (m,3), valid (m,))``."""

    def __init__(self, robots, noise_position=0.0, noise_heading=0.0, dropout=0.0,
                 latency_frames=0, seed=0):
        self.m = robots
        self.sigma = np.array([noise_position, noise_position, noise_heading], dtype=float)
        self.noisy = bool(np.any(self.sigma > 0))
        self.dropout = float(dropout)
        self.latency = int(latency_frames)
        self.rng = np.random.default_rng(seed)
        self._history = deque(maxlen=self.latency + 1)

    def measure(self, k, q):
        """Measure true poses ``q`` ``(m, 3)`` of frame k (frames must come in order)."""
        self._history.append(np.array(q, dtype=float))
        seen = self._history[0]
        if self.noisy:
            z = seen + self.rng.standard_normal((self.m, 3)) * self.sigma
            z[:, 2] = wrap_angle(z[:, 2])
        else:
            z = seen.copy()
        if self.dropout > 0:
            valid = self.rng.random(self.m) >= self.dropout
            if k == 0:
                valid[:] = True
        else:
            valid = np.ones(self.m, dtype=bool)
        return z, valid
