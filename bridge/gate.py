"""The bridge's logic for one run, free of I/O: poses to frames, commands to Twists, stops.

Frame k of the run is at wall time ``t0 + k dt`` (s). A pose stamped ``s`` (s since the epoch)
belongs to frame::

    k = round((s - t0) / dt)

and when two poses of one robot round onto the same frame, the later one takes the next frame if
it is more than dt/2 younger, else it is a duplicate ("stale pose"). Poses stamped before frame 0
or after the last frame are counted apart (not errors). A robot without a pose for
:data:`POSE_TIMEOUT` s is *missing*: it gets one zero Twist and its commands are dropped until its
poses come back. A moving robot without a command for :data:`COMMAND_TIMEOUT` s gets a zero Twist
(watchdog). Times ``now`` are a monotonic clock (s) whose value at frame 0 is ``t0_mono``.
"""
from __future__ import annotations

POSE_TIMEOUT = 0.5          # s without a pose before a robot is reported missing and stopped
COMMAND_TIMEOUT = 0.5       # s without a command before a moving robot is stopped
FUTURE_STAMP = 1.0          # s: a pose stamped further ahead of the bridge's clock is rejected


class Gate:
    def __init__(self, m: int, dt: float, frames: int, t0_wall: float, t0_mono: float):
        self.m, self.dt, self.frames = m, dt, frames
        self.t0_wall, self.t0 = t0_wall, t0_mono
        self.last_k = [-1] * m
        self.last_stamp = [0.0] * m
        self.last_pose = [t0_mono] * m       # monotonic time of each robot's last pose
        self.last_cmd = [t0_mono] * m
        self.applied_k = [-1] * m
        self.moving = [False] * m
        self.missing = [False] * m
        self.poses_in = [0] * m
        self.twists_out = [0] * m
        self.outside = 0
        self.stops = {"missing": 0, "watchdog": 0}
        self.events = []

    def _event(self, now, text):
        self.events.append({"wall_s": round(now - self.t0, 3), "event": text})

    def pose(self, i: int, stamp: float, now_wall: float, now: float):
        """Robot i's (0-based) pose stamped ``stamp``: ``(frame, None)`` to forward, or ``(None, why)``.

        ``why`` is a reject reason, or None for a pose outside the run (counted in ``outside``).
        """
        if stamp > now_wall + FUTURE_STAMP:
            return None, "future"
        k = int(round((stamp - self.t0_wall) / self.dt))
        if k < 0:
            self.outside += 1
            return None, None
        if k <= self.last_k[i]:
            if stamp <= self.last_stamp[i] + 0.5 * self.dt:
                return None, "stale pose"
            k = self.last_k[i] + 1
        if k >= self.frames:
            self.outside += 1
            return None, None
        self.last_k[i], self.last_stamp[i], self.last_pose[i] = k, stamp, now
        self.poses_in[i] += 1
        if self.missing[i]:
            self.missing[i] = False
            self._event(now, f"robot {i + 1}: poses back at frame {k}")
        return k, None

    def command(self, i: int, k: int, v: float, w: float, now: float):
        """Robot i's command of frame k: None to send it as a Twist, or a reject reason."""
        if k <= self.applied_k[i] or k > self.last_k[i]:
            return "stale command"
        if self.missing[i]:
            return "robot missing"
        self.applied_k[i] = k
        self.twists_out[i] += 1
        self.last_cmd[i] = now
        self.moving[i] = v != 0.0 or w != 0.0
        return None

    def check(self, now: float):
        """Robots (0-based) to send a zero Twist now: those just gone missing or timed out."""
        stop = []
        for i in range(self.m):
            if not self.missing[i] and now - self.last_pose[i] > POSE_TIMEOUT:
                self.missing[i] = True
                self.moving[i] = False
                self.stops["missing"] += 1
                stop.append(i)
                self._event(now, f"robot {i + 1}: no pose for {POSE_TIMEOUT:g} s (last frame {self.last_k[i]}): "
                                 f"reported missing, sent a zero Twist, not driven until its poses come back")
            elif self.moving[i] and now - self.last_cmd[i] > COMMAND_TIMEOUT:
                self.moving[i] = False
                self.stops["watchdog"] += 1
                stop.append(i)
        return stop

    def finish(self, now: float):
        """End of the run: a last event for robots that never had a pose."""
        lost = [i + 1 for i in range(self.m) if self.poses_in[i] == 0]
        if lost:
            self._event(now, f"robot(s) {lost}: no pose at all during the run")

    def missing_poses(self) -> dict:
        return {str(i + 1): self.frames - n for i, n in enumerate(self.poses_in) if n < self.frames}
