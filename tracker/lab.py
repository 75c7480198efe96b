"""The lab, free of I/O: the robots' bodies and the camera.

Lockstep: :meth:`Lab.frame` then :meth:`Lab.step` per frame, exactly steps 1
and 5 of the discrete loop (docs/design.md); the tracker process and
``formation reference`` both drive it. Realtime: commands act from their arrival
(zero-order hold): :meth:`Lab.command` integrates the robot up to the arrival
time with the old command, then switches; :meth:`Lab.advance` brings every
robot to a frame time.
"""
from __future__ import annotations

import numpy as np

from formation import config, scenario, unicycle
from formation.camera import Camera
from formation.config import ConfigError
from formation.scenario import Scenario

#: realtime: a robot is stopped no later than this (s) after its last command arrived: at the last
#: frame before its command would be older than this (frames are checked once per frame period).
COMMAND_TIMEOUT = 0.5
#: lockstep: up to this many bodies are stepped one by one on floats, more on arrays (the same bits,
#: tests/test_core_unicycle.py). Measured here (load 6): 4 bodies 17 against 58 us a frame, 16 bodies
#: 101 against 112, 24 bodies 194 against 122.
ONE_BY_ONE_MAX = 16


def perturbations_from(items, sc: Scenario):
    """Perturbation objects from the config form ``{t, robot, offset|pose}``, validated as the
    config's ``[[perturbation]]`` is (a ConfigError names the entry at fault), and due within the run."""
    checked = config.perturbations(items, sc.m)
    end = sc.frames * sc.dt
    for n, p in enumerate(checked):
        if p["t"] > end:
            raise ConfigError(f"perturbation[{n}].t: {p['t']!r} s is after the run ends ({end:g} s)")
    return scenario.perturbations(checked, sc.dt)


class Lab:
    """The bodies ``q`` ``(m, 3)`` (m, m, rad) and the camera of one run."""

    def __init__(self, sc: Scenario):
        a = sc.cfg["arena"]
        self.sc = sc
        self.q = sc.pose0.copy()
        self.cam = Camera(sc.m, a["noise_position"], a["noise_heading"], a["dropout"], sc.latency_frames, sc.seed)
        self.wmax, self.axle = sc.limits
        self.perturbations = list(sc.perturbations)
        self.applied = []
        # realtime state
        self.v = np.zeros(sc.m)            # m/s
        self.omega = np.zeros(sc.m)        # rad/s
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

    def step(self, v, omega):
        """Lockstep: one frame of every body with commands ``v`` (m/s), ``omega`` (rad/s), ``(m,)``.

        Up to :data:`ONE_BY_ONE_MAX` bodies one at a time on floats (``unicycle.step_one``, the same
        bits as the array step, cheaper for a few bodies), else on the arrays.
        """
        if self.sc.m <= ONE_BY_ONE_MAX:
            dt, wmax, axle = self.sc.dt, self.wmax, self.axle
            vl, wl = np.asarray(v, dtype=float).tolist(), np.asarray(omega, dtype=float).tolist()
            self.q = np.array([unicycle.step_one(p, vi, wi, dt, wmax, axle)[0]
                               for p, vi, wi in zip(self.q.tolist(), vl, wl)])
        else:
            self.q, _, _ = unicycle.step(self.q, v, omega, self.sc.dt, self.wmax, self.axle)

    # ------------------------------------------------------------ realtime
    def _integrate(self, idx, t):
        dt = np.maximum(t - self.t_robot[idx], 0.0)      # per-robot interval, exact arcs
        self.q[idx], _, _ = unicycle.step(self.q[idx], self.v[idx], self.omega[idx], dt, self.wmax, self.axle)
        self.t_robot[idx] += dt

    def command(self, i, v, omega, t):
        """Realtime: robot i's command ``(v, omega)`` arrives at experiment time t (s)."""
        dt = max(t - float(self.t_robot[i]), 0.0)       # robot i alone, on floats (unicycle.step_one)
        self.q[i], _, _ = unicycle.step_one(self.q[i].tolist(), float(self.v[i]), float(self.omega[i]), dt,
                                            self.wmax, self.axle)
        self.t_robot[i] += dt
        self.v[i], self.omega[i], self.t_cmd[i] = v, omega, t
        if self.stopped[i]:
            self.stopped[i] = False
            self.watchdog_events.append({"t": round(float(t), 4), "robot": i + 1, "event": "moving"})

    def advance(self, t):
        """Realtime: integrate every robot up to t; stop robots whose command is stale."""
        stale = (t + self.sc.dt - self.t_cmd > COMMAND_TIMEOUT) & ((self.v != 0) | (self.omega != 0))
        self._integrate(np.arange(self.sc.m), t)
        if np.any(stale):
            self.watchdog_stops += int(stale.sum())
            self.stopped |= stale
            self.watchdog_events += [{"t": round(float(t), 4), "robot": int(i) + 1, "event": "stopped"}
                                     for i in np.flatnonzero(stale)]
            self.v[stale] = 0.0
            self.omega[stale] = 0.0
