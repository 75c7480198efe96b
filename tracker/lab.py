"""The lab, free of I/O: the robots' bodies and the camera.

Lockstep: :meth:`Lab.frame` then :meth:`Lab.step` per frame, exactly DESIGN
section 3 steps 1 and 5. Realtime: commands act from their arrival
(zero-order hold): :meth:`Lab.command` integrates the robot up to the arrival
time with the old command, then switches; :meth:`Lab.advance` brings every
robot to a frame time.
"""
from __future__ import annotations

import numpy as np

from formation import unicycle
from formation.camera import Camera
from formation.scenario import Perturbation, Scenario, first_frame_at_or_after

#: realtime: a robot is stopped no later than this (s) after its last command arrived: at the last
#: frame before its command would be older than this (frames are checked once per frame period).
COMMAND_TIMEOUT = 0.5


def perturbations_from(items, sc: Scenario):
    """Perturbation objects from the config form ``{t, robot, offset|pose}`` (validated)."""
    out = []
    if not isinstance(items, list):
        raise ValueError("perturbations must be a list")
    for p in items:
        robot, t = p["robot"], p["t"]
        if type(robot) is not int or not 1 <= robot <= sc.m:
            raise ValueError(f"perturbation robot {robot!r} does not exist")
        if type(t) not in (int, float) or not np.isfinite(t) or t < 0:
            raise ValueError(f"perturbation time {t!r} is not a finite time >= 0")
        off, pose = p.get("offset"), p.get("pose")
        if (off is None) == (pose is None):
            raise ValueError("a perturbation gives exactly one of offset or pose")
        vec = off if off is not None else pose
        if (not isinstance(vec, list) or len(vec) != 3
                or not all(type(x) in (int, float) and np.isfinite(x) for x in vec)):
            raise ValueError(f"perturbation offset/pose {vec!r} is not three finite numbers")
        out.append(Perturbation(first_frame_at_or_after(float(p["t"]), sc.dt), robot - 1,
                                None if off is None else np.asarray(off, dtype=float),
                                None if pose is None else np.asarray(pose, dtype=float)))
    out.sort(key=lambda x: x.frame)
    return out


class Lab:
    def __init__(self, sc: Scenario):
        a = sc.cfg["arena"]
        self.sc = sc
        self.q = sc.pose0.copy()
        self.cam = Camera(sc.m, a["noise_position"], a["noise_heading"], a["dropout"], sc.latency_frames, sc.seed)
        self.wmax, self.axle = sc.limits
        self.perturbations = list(sc.perturbations)
        self.applied = []
        # realtime state
        self.v = np.zeros(sc.m)
        self.w = np.zeros(sc.m)
        self.t_robot = np.zeros(sc.m)      # experiment time each robot is integrated to
        self.t_cmd = np.zeros(sc.m)        # experiment time of each robot's last command
        self.watchdog_stops = 0
        self.watchdog_events = []          # {"t", "robot", "event": "stopped" | "moving"}, experiment time
        self.stopped = np.zeros(sc.m, bool)

    def frame(self, k):
        """Apply perturbations due at frame k, then measure: ``(q copy, z, valid)``."""
        while self.perturbations and self.perturbations[0].frame <= k:
            p = self.perturbations.pop(0)
            self.q[p.robot] = p.apply(self.q[p.robot])
            self.applied.append({"frame": k, "t": k * self.sc.dt, "robot": p.robot + 1,
                                 "pose": self.q[p.robot].tolist()})
        z, ok = self.cam.measure(k, self.q)
        return self.q.copy(), z, ok

    def step(self, v, w):
        """Lockstep: one frame of every body with commands ``v``, ``w`` ``(m,)``."""
        self.q, _, _ = unicycle.step(self.q, v, w, self.sc.dt, self.wmax, self.axle)

    # ------------------------------------------------------------ realtime
    def _integrate(self, idx, t):
        dt = np.maximum(t - self.t_robot[idx], 0.0)      # per-robot interval, exact arcs
        self.q[idx], _, _ = unicycle.step(self.q[idx], self.v[idx], self.w[idx], dt, self.wmax, self.axle)
        self.t_robot[idx] += dt

    def command(self, i, v, w, t):
        """Realtime: robot i's command arrives at experiment time t (s)."""
        self._integrate(np.array([i]), t)
        self.v[i], self.w[i], self.t_cmd[i] = v, w, t
        if self.stopped[i]:
            self.stopped[i] = False
            self.watchdog_events.append({"t": round(float(t), 4), "robot": i + 1, "event": "moving"})

    def advance(self, t):
        """Realtime: integrate every robot up to t; stop robots whose command is stale."""
        stale = (t + self.sc.dt - self.t_cmd > COMMAND_TIMEOUT) & ((self.v != 0) | (self.w != 0))
        self._integrate(np.arange(self.sc.m), t)
        if np.any(stale):
            self.watchdog_stops += int(stale.sum())
            self.stopped |= stale
            self.watchdog_events += [{"t": round(float(t), 4), "robot": int(i) + 1, "event": "stopped"}
                                     for i in np.flatnonzero(stale)]
            self.v[stale] = 0.0
            self.w[stale] = 0.0
