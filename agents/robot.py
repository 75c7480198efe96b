"""The robots' guidance and controller for one run, free of any I/O.

:class:`RobotBrain` runs the compensator and the coupled law for a set of robot
rows, vectorised (Robotarium-style arrays): an agent process drives a 1-row
brain, ``formation reference`` one brain over all m rows. Per frame k
(docs/design.md, "The discrete loop")::

    sense(k, z, valid)   the pose used (the camera's, or dead reckoning on a dropout), xi(k)
    sharing.decide(k,xi) who publishes xi(k) (periodic or event trigger, formation.exchange)
    ...                  neighbour errors taken into brain.neighbours (formation.exchange)
    act()                coupling, w, (v, omega) and zeta(k+1)

Each core function is called here, once. How neighbour errors reach
``brain.neighbours`` is the one difference between the two uses, and lives in
:mod:`formation.exchange`: in memory for the reference
(:class:`~formation.exchange.InProcessDelivery`), from the wire for an agent
(:class:`~formation.exchange.WireDelivery`, driven by :meth:`RobotBrain.on_pose`
and :meth:`RobotBrain.on_error`).

An agent's brain has one row, and its frame step (:meth:`RobotBrain.on_pose`, then the
command) runs on Python floats, not on 1-element arrays, which cost numpy's per-call
overhead many times over: the same controller functions (``controller.*_terms``,
``coupling_row``, ``Sharing.decide_row``), in the same order, so the same bits as the rows
of :meth:`sense` and :meth:`act` (``tests/test_core_brain.py``). The pending frame is then
held as floats.

Agent, lockstep: at frame k the error ``xi_i(k)`` is published at once, and
the command waits until the wanted message of every neighbour is in.
Realtime: the command is computed at once from the newest neighbour errors held.
"""
from __future__ import annotations

import numpy as np

from formation import controller, exchange, unicycle
from formation.scenario import Scenario


class RobotBrain:
    """Guidance and controller of the robots ``robots`` (a ``range`` of 0-based ids, or one id)."""

    def __init__(self, sc: Scenario, robots: range | int, realtime: bool = False):
        if isinstance(robots, int):          # one robot (an agent process)
            robots = range(robots, robots + 1)
        self.sc = sc
        self.robots = robots
        self.rows = slice(robots.start, robots.stop)
        self.realtime = realtime
        self.wheel_speed_max, self.axle = sc.limits
        rd0 = np.broadcast_to(sc.reference.at_rows(0.0, self.rows)[1], (len(robots), 2))
        self.zeta = controller.initial_zeta(rd0)   # (n,) m/s
        self.est = None                      # pose estimate of the last frame (n, 3); 3 floats on the row path
        self.v = np.zeros(len(robots))       # last command (m/s, rad/s)
        self.omega = np.zeros(len(robots))
        self.pending = None                  # (k, z (n,3), xi (n,4), rdd (n,2), (cos, sin) of z's heading) sensed, not yet acted on
        self.neighbours = exchange.NeighbourErrors(sc, robots)
        self.sharing = exchange.Sharing(sc.comm, sc.dt, len(robots))   # who publishes when (either trigger)
        self.holds = self.sharing.holds(not realtime)                 # event trigger, lockstep: hold markers
        # agent process only (one row): the neighbour messages from the wire, and frame bookkeeping
        self.wire = exchange.WireDelivery(self.neighbours, realtime, self.holds)
        self.nbrs = [int(j) for j in self.neighbours.senders]   # increasing ids
        self.next_k = 0                      # lockstep: the frame expected next
        self.last_pose_k = -1
        if len(robots) == 1:                 # the one-row (agent) step on floats: its constants as floats
            self._offset = sc.reference.offsets[robots.start].tolist()
            g = sc.gains
            self._gains = [(float(g.kp[a]), float(g.kd[a]), float(g.kp_c[a]), float(g.kd_c[a])) for a in (0, 1)]

    # ------------------------------------------------------------ the frame step (any number of rows)
    def sense(self, k, z, valid):
        """Camera poses ``z`` ``(n, 3)`` of frame k, ``valid`` ``(n,)``: returns ``xi(k)`` ``(n, 4)``.

        A robot missing from the frame is dead-reckoned from its previous estimate and its
        previous command through the body model [choice].
        """
        sc = self.sc
        if self.est is not None and not valid.all():
            guess, _, _ = unicycle.step(self.est, self.v, self.omega, sc.dt, self.wheel_speed_max, self.axle)
            z = np.where(valid[:, None], z, guess)
        self.est = z
        r, rd, rdd = sc.reference.at_rows(k * sc.dt, self.rows)
        cs = controller.heading(z[:, 2])
        xi = controller.tracking_error(z, self.zeta, r, rd, cs)
        self.pending = (k, z, xi, rdd, cs)
        return xi

    def act(self):
        """The command of the sensed frame from the neighbour errors held:
        ``(k, z used, xi, v, omega)``; advances zeta to frame k + 1."""
        k, z, xi, rdd, cs = self.pending
        nb = self.neighbours
        csum = controller.fleet_coupling(xi, nb.local, nb.senders, mask=nb.has, neighbour_xi=nb.held, slots=nb.slots)
        u = controller.coupled_input(xi, csum, rdd, self.sc.gains)
        v, omega, zeta_next = controller.compensator(u, z[:, 2], self.zeta, self.sc.dt, cs)
        self.zeta = zeta_next
        self.v, self.omega = v, omega
        self.pending = None
        self.next_k = k + 1
        return k, z, xi, v, omega

    # ------------------------------------------------------------ agent process (one row, from the wire)
    def on_pose(self, k, p, ok):
        """Camera pose ``p`` (3 numbers) of frame k. Returns ``(outputs, reject_reason)``.

        Outputs are tuples ``("error", k, xi4)``, ``("hold", k)`` (event trigger, lockstep: nothing
        published at k) and ``("cmd", k, v, omega, pose3, xi4)``.
        """
        if self.realtime:
            if k <= self.last_pose_k:
                return [], "stale"
        elif k != self.next_k or self.pending is not None:
            return [], "stale"
        self.last_pose_k = k
        xi = self._sense_row(k, p, ok)
        out = []
        if self.sharing.decide_row(k, xi):
            out.append(("error", k, xi))
        elif self.holds:
            out.append(("hold", k))
        if self.realtime:
            self.wire.take_newest(k)
        cmd = self._try_command()
        if cmd:
            out.append(cmd)
        return out, None

    def on_error(self, j, k, xi, size):
        """Neighbour j's error of frame k (``size`` payload bytes), or its hold marker (``xi`` None).
        Returns ``(outputs, reject_reason)``."""
        why = self.wire.receive(j, k, xi, size, max(self.next_k, self.last_pose_k))
        if why or self.realtime:
            return [], why
        cmd = self._try_command()
        return ([cmd] if cmd else []), None

    def _try_command(self):
        if self.pending is None:
            return None
        if not self.realtime and not self.wire.take_wanted(self.pending[0]):
            return None
        return self._act_row()

    def _sense_row(self, k, p, ok):
        """:meth:`sense` of a one-row brain on floats; returns ``xi(k)`` as 4 floats.

        The pending frame is kept as ``(k, [x, y, theta], xi, [r''_x, r''_y], (cos, sin))`` (floats). A dropout
        after the first frame (dead reckoning through the body model) takes :meth:`sense` itself.
        """
        if not ok and self.est is not None:
            if isinstance(self.est, list):         # the row path keeps it as 3 floats
                self.est = np.array([self.est])
            self.sense(k, np.array([p], dtype=float), np.array([ok]))
            k, z, xi, rdd, (c, s) = self.pending
            self.pending = (k, z[0].tolist(), xi[0].tolist(), rdd[0].tolist(), (float(c[0]), float(s[0])))
            return self.pending[2]
        sc = self.sc
        x, y, th = float(p[0]), float(p[1]), float(p[2])
        self.est = [x, y, th]                      # the pose estimate (an array only when dead reckoning needs it)
        (cx, cy), (rdx, rdy), cdd = sc.reference.path.at_floats(k * sc.dt)   # at_rows: offsets + c
        c, s = controller.heading(th)
        c, s = float(c), float(s)
        ex, ey, edx, edy = controller.error_terms(x, y, c, s, float(self.zeta[0]), self._offset[0] + cx,
                                                  self._offset[1] + cy, rdx, rdy)
        xi = [ex, ey, edx, edy]
        self.pending = (k, [x, y, th], xi, cdd, (c, s))
        return xi

    def _act_row(self):
        """:meth:`act` of a one-row brain on floats: ``("cmd", k, v, omega, pose used, xi)``."""
        k, z, xi, rdd, (c, s) = self.pending
        nb = self.neighbours
        c0, c1, c2, c3 = controller.coupling_row(xi, nb.held.tolist(), nb.has.tolist())
        w1 = controller.input_term(rdd[0], xi[0], xi[2], c0, c2, *self._gains[0])
        w2 = controller.input_term(rdd[1], xi[1], xi[3], c1, c3, *self._gains[1])
        v, omega, zeta_next = controller.compensator_terms(w1, w2, c, s, float(self.zeta[0]), self.sc.dt)
        self.zeta[0] = zeta_next
        self.v[0], self.omega[0] = v, omega
        self.pending = None
        self.next_k = k + 1
        return ("cmd", k, v, omega, z, xi)

    def waiting_for(self):
        """Neighbours (0-based) whose message the pending lockstep frame still waits for."""
        if self.pending is None or self.realtime:
            return []
        return [self.nbrs[e] for e in self.wire.missing(self.pending[0])]

    @property
    def held(self) -> dict:
        """The neighbour error held from each neighbour j (0-based): ``(4,)``, or None before any."""
        nb = self.neighbours
        return {j: (nb.held[e].copy() if nb.has[e] else None) for e, j in enumerate(self.nbrs)}

    @property
    def link_msgs(self) -> dict:
        """Error messages delivered from each neighbour j (0-based)."""
        return dict(zip(self.nbrs, self.wire.link_msgs))

    @property
    def link_bytes(self) -> dict:
        """Payload bytes delivered from each neighbour j (0-based)."""
        return dict(zip(self.nbrs, self.wire.link_bytes))

    @property
    def hold_msgs(self) -> dict:
        """Hold markers delivered from each neighbour j (0-based)."""
        return dict(zip(self.nbrs, self.wire.hold_msgs))

    @property
    def hold_bytes(self) -> dict:
        return dict(zip(self.nbrs, self.wire.hold_bytes))

    @property
    def lost_msgs(self) -> int:
        return self.wire.lost_msgs
