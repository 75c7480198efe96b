"""One robot's guidance and controller for one run, free of any I/O.

The agent process feeds it camera poses and neighbour errors; it answers with
what to publish. It runs exactly the core functions the reference simulation
runs, on a single row, so lockstep results equal ``formation reference``.

Lockstep (DESIGN section 3): at frame k the error ``xi_i(k)`` is published at
once, and the command waits until the wanted message of every neighbour (see
:mod:`formation.exchange`) is in. Realtime: the command is computed at once
from the newest neighbour errors held.
"""
from __future__ import annotations

import numpy as np

from formation import controller, exchange, unicycle
from formation.scenario import Scenario

HORIZON = 64          # neighbour frames further ahead than this are rejected as "future"


class RobotBrain:
    def __init__(self, sc: Scenario, robot: int, realtime: bool):
        self.sc = sc
        self.i = robot                       # 0-based
        self.realtime = realtime
        self.nbrs = sc.in_neighbours(robot)  # increasing ids, as the reference sums them
        c = sc.comm
        self.share, self.delay, self.loss = c["share_every"], c["delay_frames"], c["loss"]
        self.wmax, self.axle = sc.limits
        self.zeta = controller.initial_zeta(sc.reference.at_robot(0.0, robot)[1])
        self.est = None
        self.last_cmd = (np.zeros(1), np.zeros(1))
        self.next_k = 0                      # lockstep: the frame expected next
        self.last_pose_k = -1
        self.pending = None                  # (k, z (1,3), xi (1,4), rdd (1,2))
        self.buf = {j: {} for j in self.nbrs}
        self.used = {j: -1 for j in self.nbrs}
        self.held = {j: None for j in self.nbrs}
        self.link_msgs = {j: 0 for j in self.nbrs}
        self.link_bytes = {j: 0 for j in self.nbrs}
        self.lost_msgs = 0
        self.sharing = exchange.Sharing(c, sc.dt, 1)          # when this robot publishes (either trigger)
        self.holds = self.sharing.holds(not realtime)
        self.hold_msgs = {j: 0 for j in self.nbrs}            # hold markers received per neighbour
        self.hold_bytes = {j: 0 for j in self.nbrs}

    # ------------------------------------------------------------ inputs
    def on_pose(self, k, p, ok):
        """Camera pose of frame k. Returns ``(outputs, reject_reason)``.

        Outputs are tuples ``("error", k, xi4)``, ``("hold", k)`` (event trigger, lockstep: nothing
        published at k) and ``("cmd", k, v, w, pose3, xi4)``.
        """
        if self.realtime:
            if k <= self.last_pose_k:
                return [], "stale"
        elif k != self.next_k or self.pending is not None:
            return [], "stale"
        self.last_pose_k = k
        sc = self.sc
        z = np.array([p], dtype=float)
        if not ok and self.est is not None:
            z, _, _ = unicycle.step(self.est, self.last_cmd[0], self.last_cmd[1], sc.dt, self.wmax, self.axle)
        self.est = z
        r, rd, rdd = sc.reference.at_robot(k * sc.dt, self.i)
        xi = controller.tracking_error(z, self.zeta, r, rd)
        out = []
        if self.sharing.decide(k, xi)[0]:
            out.append(("error", k, xi[0]))
        elif self.holds:
            out.append(("hold", k))
        self.pending = (k, z, xi, rdd)
        if self.realtime:
            self._take_newest(k)
        cmd = self._try_command()
        if cmd:
            out.append(cmd)
        return out, None

    def on_error(self, j, k, xi, size):
        """Neighbour j's error of frame k (``size`` payload bytes), or its hold marker (``xi`` None).
        Returns ``(outputs, reject_reason)``."""
        if j not in self.buf:
            return [], "wrong robot"
        if xi is None and not self.holds:
            return [], "unexpected hold"     # only the event trigger in lockstep sends hold markers
        if k <= self.used[j] or k in self.buf[j]:
            return [], "stale"
        if k > max(self.next_k, self.last_pose_k) + self.delay + self.share + HORIZON:
            return [], "future"
        self.buf[j][k] = (None if xi is None else np.asarray(xi, dtype=float), size)
        if self.realtime:
            self._count(j, xi is None, size, +1)     # realtime: delivered on arrival
            return [], None
        cmd = self._try_command()
        return ([cmd] if cmd else []), None

    # ------------------------------------------------------------ logic
    def _consume(self, j, s):
        x, size = self.buf[j].pop(s)
        self.used[j] = s
        for old in [f for f in self.buf[j] if f < s]:
            del self.buf[j][old]
        if x is None:                        # hold marker: j published nothing at s, keep what is held
            if not self.realtime:
                self._count(j, True, size, +1)
            return
        if exchange.lost(self.sc.seed, self.i, j, s, self.loss):
            self.lost_msgs += 1
            if self.realtime:
                self._count(j, False, size, -1)
        else:
            self.held[j] = x
            if not self.realtime:
                self._count(j, False, size, +1)

    def _count(self, j, hold, size, sign):
        """Delivered counters of link j -> i: lockstep counts what the wanted frames delivered (as the
        reference does, whatever else arrives before the run ends), realtime what arrived, less the lost."""
        if hold:
            self.hold_msgs[j] += sign
            self.hold_bytes[j] += sign * size
        else:
            self.link_msgs[j] += sign
            self.link_bytes[j] += sign * size

    def _take_newest(self, k):
        limit = k - self.delay
        for j in self.nbrs:
            ready = [f for f, (x, _size) in self.buf[j].items() if f <= limit and x is not None]
            if ready:
                self._consume(j, max(ready))

    def _try_command(self):
        if self.pending is None:
            return None
        k, z, xi, rdd = self.pending
        if not self.realtime:
            s = exchange.wanted_frame(k, self.share, self.delay)
            if s >= 0:
                need = [j for j in self.nbrs if self.used[j] < s]
                if any(s not in self.buf[j] for j in need):
                    return None
                for j in need:
                    self._consume(j, s)
        rows = [self.held[j] for j in self.nbrs if self.held[j] is not None]
        csum = controller.coupling_sum(xi[0], rows)[None, :]
        u = controller.coupled_input(xi, csum, rdd, self.sc.gains)
        v, w, zeta_next = controller.compensator(u, z[:, 2], self.zeta, self.sc.dt)
        self.zeta = zeta_next
        self.last_cmd = (v, w)
        self.pending = None
        self.next_k = k + 1
        return ("cmd", k, float(v[0]), float(w[0]), z[0], xi[0])

    def waiting_for(self):
        """Neighbours (0-based) whose message the pending lockstep frame still waits for."""
        if self.pending is None or self.realtime:
            return []
        s = exchange.wanted_frame(self.pending[0], self.share, self.delay)
        return [j for j in self.nbrs if s >= 0 and self.used[j] < s and s not in self.buf[j]]
