"""The agent process: one robot. A loop over events around :class:`RobotBrain`.

Inputs:  ``formation/<fleet>/run`` (prepare/start/end/abort), ``robot/<i>/pose``,
         ``robot/<j>/error`` for each j the robot receives from (this run's topology).
Outputs: ``robot/<i>/error`` (errors, and hold markers with the event trigger in lockstep), ``robot/<i>/cmd``, ``stats/agent/<i>``; liveliness
         token ``alive/agent/<i>``.

Threads: poses and neighbour errors are decoded, checked and handled at once on their
subscribers' callback threads, under the state lock (``node.Inbox.handle``); the main thread
handles the control plane (``run``) under the same lock.

Reliability: a pose or error is accepted only for a frame this robot can use (below the run's length; lockstep: the frame
expected, or the one just done, which a re-sent pose asks again, and errors no further ahead
than that; realtime: no further ahead than the wall clock allows since the first pose). A new
prepare while a run is in progress is refused (answered with an error, the run unaffected)
until that run has been idle for :data:`RUN_IDLE` s. Started while a realtime run is in
progress (a restarted agent), it fetches the running configuration from the supervisor's
``config`` queryable and rejoins at once.
"""
from __future__ import annotations

import time
from collections import deque

import numpy as np

from formation import config, controller, node, scenario, wire
from formation.config import ConfigError

from .robot import RobotBrain

LATENCY_SAMPLES_MAX = wire.SAMPLES_MAX
RUN_IDLE = 10.0        # s without a pose after which a run in progress no longer blocks a new prepare
REALTIME_AHEAD = 15    # realtime: frames a pose or error may be ahead of the agent's wall-clock estimate


class Agent:
    def __init__(self, session, fleet, robot_id):
        self.s = session
        self.fleet = fleet
        self.id = robot_id
        self.inbox = node.Inbox()
        self.run = None
        self.brain = None
        self.err_subs = []
        self.err_pub = node.publisher(session, wire.error_key(fleet, robot_id))
        self.cmd_pub = node.publisher(session, wire.cmd_key(fleet, robot_id))
        self.stats_pub = node.publisher(session, wire.stats_key(fleet, "agent", robot_id))
        self.frames = 0                      # frames of the current run (bounds every frame number)
        self.t_activity = 0.0
        self.rejoined = False
        self.first_frame = None
        self.clock = None                    # realtime: (k, time) of the first pose accepted
        self.sent_errors = deque()           # lockstep: recent error payloads, re-sent when asked
        self.sent_cmd = None                 # lockstep: (k, payload) of the last command
        self.closing = []                    # subscriptions to undeclare once the state lock is free
        self.subs = [self.inbox.subscribe(session, wire.run_key(fleet), "run", decode=self._decode_run),
                     self.inbox.handle(session, wire.pose_key(fleet, robot_id), self.on_pose, cap=wire.DATA_MAX,
                                       decode=self._decode_pose)]
        self.token = session.liveliness().declare_token(wire.alive_key(fleet, "agent", robot_id))
        self._reset_counters()

    def _reset_counters(self):
        self.rejected = {}
        self.published_msgs = 0
        self.published_bytes = 0
        self.duplicates = 0
        self.hold_msgs = 0
        self.hold_bytes = 0
        self.lat_err = []
        self.inbox.take_dropped()

    def reject(self, why):
        self.rejected[why] = self.rejected.get(why, 0) + 1

    # ------------------------------------------------------------ decoders (on the callbacks' threads)
    @staticmethod
    def _decode_run(_key, payload):
        return wire.decode_run(payload)

    def _decode_pose(self, _key, payload):
        run = self.run
        if run is None:
            raise wire.Reject("no run")
        k, p, ok, ts = wire.decode_pose(payload, run, self.id, self.frames)
        return run, k, p, ok, ts

    def _error_decoder(self, j):
        def decode(_key, payload):
            run = self.run
            if run is None:
                raise wire.Reject("no run")
            return run, wire.decode_exchange(payload, run, j + 1, self.frames), len(payload)
        return decode

    def rejoin(self):
        """Started during a realtime run (a restarted agent): take part in it at once."""
        try:
            for reply in self.s.get(wire.config_key(self.fleet), timeout=1.0):
                if reply.ok is None:
                    continue
                try:
                    found = wire.decode_config_reply(reply.ok.payload.to_bytes())
                except wire.Reject as r:
                    self.reject(str(r))
                    continue
                if found is None or found[0] == self.run:
                    continue
                run, cfg = found
                if isinstance(cfg.get("experiment"), dict) and cfg["experiment"].get("mode") == "realtime":
                    self.prepare(run, cfg)
                    self.rejoined = self.brain is not None
        except Exception as exc:               # no supervisor, or a reply that does not decode: no run to join
            self.reject(f"rejoin: {type(exc).__name__}")

    # ------------------------------------------------------------ control plane
    def busy(self):
        """A run is in progress (prepared and not idle for RUN_IDLE s)."""
        return self.run is not None and time.monotonic() - self.t_activity < RUN_IDLE

    def on_run(self, msg):
        op, run = msg.op, msg.run
        if op == "prepare":
            if run != self.run:
                if self.busy():
                    self.reject("busy")
                    self.ack(run, f"agent {self.id}: busy with run {self.run} (refusing run {run})", busy=True)
                else:
                    self.prepare(run, msg.cfg)
            elif self.brain is not None:
                self.ack(run, None)
        elif run != self.run:
            if op not in ("end", "abort"):
                self.reject("other run")
        elif op == "end":
            self.publish_stats()
            self.teardown()
        elif op == "abort":
            self.teardown()
        elif op == "stall" and self.brain is not None:      # the tracker asks who waits on whom
            b = self.brain
            self.stats_pub.put(wire.encode_stats(run, "waiting", node.identity("agent", self.id),
                                                 k=b.pending[0] if b.pending is not None else b.next_k,
                                                 on=[j + 1 for j in b.waiting_for()]))

    def prepare(self, run, cfg):
        """Take part in a new run. A bad configuration is refused and leaves any current run alone."""
        try:
            cfg = config.from_wire(cfg)
            sc = scenario.build(cfg)
        except (ConfigError, ArithmeticError, ValueError, TypeError, KeyError) as exc:
            self.reject("bad config")
            self.ack(run, f"agent {self.id}: bad configuration: {exc}")
            return
        self.teardown()
        self._reset_counters()
        self.rejoined = False
        if self.id > sc.m:
            return                          # not part of this run
        self.brain = RobotBrain(sc, self.id - 1, cfg["experiment"]["mode"] == "realtime")
        self.frames = sc.frames
        self.t_activity = time.monotonic()
        self.first_frame = None
        self.clock = None
        self.sent_errors = deque(maxlen=sc.comm["delay_frames"] + sc.comm["share_every"] + 1)
        self.sent_cmd = None
        self.run = run
        for j in self.brain.nbrs:           # only the robots this one receives from
            self.err_subs.append(self.inbox.handle(self.s, wire.error_key(self.fleet, j + 1),
                                                   lambda value, j=j: self.on_error(j, value),
                                                   cap=wire.DATA_MAX, decode=self._error_decoder(j)))
        self.ack(run, None)

    def ack(self, run, error, busy=False):
        ident = node.identity("agent", self.id)
        if error is None:
            self.stats_pub.put(wire.encode_stats(run, "ready", ident))
        else:
            self.stats_pub.put(wire.encode_stats(run, "error", ident, why=error, busy=busy))

    def teardown(self):
        """Leave the run; its error subscriptions are undeclared by :meth:`close_pending` (outside the lock)."""
        self.closing += self.err_subs
        self.err_subs = []
        self.brain = None
        self.run = None

    def publish_stats(self):
        b = self.brain
        if b is None:
            return
        for why, n in self.inbox.take_dropped().items():
            self.rejected[why] = self.rejected.get(why, 0) + n
        self.stats_pub.put(wire.encode_stats(
            self.run, "stats", node.identity("agent", self.id),
            published_msgs=self.published_msgs, published_bytes=self.published_bytes,
            links=[[j + 1, b.link_msgs[j], b.link_bytes[j]] for j in b.nbrs],
            lost=b.lost_msgs, rejected=self.rejected,
            frames=b.next_k if not b.realtime else b.last_pose_k + 1,
            hold_msgs=self.hold_msgs, hold_bytes=self.hold_bytes,
            hold_links=[[j + 1, b.hold_msgs[j], b.hold_bytes[j]] for j in b.nbrs],
            lat_err_ms=self.lat_err, duplicates=self.duplicates,
            rejoined=self.rejoined, first_frame=self.first_frame))

    # ------------------------------------------------------------ data plane
    def emit(self, outputs):
        ts = time.time()
        for out in outputs:
            if out[0] == "error":
                payload = wire.encode_error(self.run, out[1], self.id, out[2], ts)
                self.err_pub.put(payload)
                self.published_msgs += 1
                self.published_bytes += len(payload)
                self.sent_errors.append(payload)
            elif out[0] == "hold":
                payload = wire.encode_hold(self.run, out[1], self.id)
                self.err_pub.put(payload)
                self.hold_msgs += 1
                self.hold_bytes += len(payload)
                self.sent_errors.append(payload)     # a waiting neighbour may need the marker again
            else:
                _, k, v, omega, pose, xi = out
                payload = wire.encode_cmd(self.run, k, self.id, v, omega, pose, xi, ts)
                self.cmd_pub.put(payload)
                self.sent_cmd = (k, payload)

    def resend(self, k):
        """Lockstep: the tracker re-sent the pose of frame k, which this robot has (or is) working on.

        Its recent errors go out again (a neighbour may wait for one), and its command of k if done.
        """
        self.duplicates += 1
        for payload in self.sent_errors:
            self.err_pub.put(payload)
        if self.sent_cmd is not None and self.sent_cmd[0] == k:
            self.cmd_pub.put(self.sent_cmd[1])

    def close_pending(self):
        closing, self.closing = self.closing, []
        node.close_quietly(*closing)

    def on_pose(self, value):
        """A decoded pose (on the pose callback's thread, under the state lock)."""
        b = self.brain
        run, k, p, ok, _ts = value
        if b is None or run != self.run:
            self.reject("no run" if b is None else "other run")
            return
        if not b.realtime:
            if k != b.next_k or b.pending is not None:
                # a repeated pose of the frame in progress or of the one just done: the tracker heard
                # nothing for a while, so say again what this robot sent for it
                if k == b.next_k or (k == b.next_k - 1 and b.pending is None):
                    self.resend(k)
                else:
                    self.reject("stale")
                return
        else:
            now = time.monotonic()
            if self.clock is None:
                if b.last_pose_k < 0:
                    self.clock = (k, now)
            elif k > self.clock[0] + (now - self.clock[1]) / b.sc.dt + REALTIME_AHEAD:
                self.reject("ahead of the clock")
                return
        if self.first_frame is None:
            self.first_frame = k
            if self.rejoined:                 # joining late: the compensator starts from the reference speed now
                rd = b.sc.reference.at_rows(k * b.sc.dt, b.rows)[1]
                b.zeta = controller.initial_zeta(np.broadcast_to(rd, (1, 2)))
        self.t_activity = time.monotonic()
        outputs, why = b.on_pose(k, p, ok)
        if why:
            self.reject(why)
        self.emit(outputs)

    def on_error(self, j, value):
        """Neighbour j's decoded error or hold marker (on its callback's thread, under the state lock)."""
        b = self.brain
        run, (k, xi, ts), size = value
        if b is None or run != self.run:
            return
        if b.wire.seen(j, k):
            self.duplicates += 1                # a re-sent one (lockstep), or a repeat
            return
        # the newest frame this robot can use: lockstep the one it works on; realtime its newest pose,
        # plus a little jitter
        if not b.realtime:
            limit = b.next_k
        else:
            limit = b.last_pose_k
            if self.clock is not None:
                limit = max(limit, self.clock[0] + int((time.monotonic() - self.clock[1]) / b.sc.dt))
            limit += 2
        if k > limit:
            self.reject("future")
            return
        if ts is not None and len(self.lat_err) < LATENCY_SAMPLES_MAX:
            self.lat_err.append(1000.0 * (time.time() - ts))
        outputs, why = b.on_error(j, k, xi, size)
        if why:
            self.reject(why)
        self.emit(outputs)

    def loop(self):
        """The control plane (the data plane is handled on the callbacks' threads)."""
        self.inbox.on_signals()
        with self.inbox.lock:
            self.rejoin()
        self.close_pending()
        get = self.inbox.get
        while True:
            ev = get(1.0)
            if ev is None:
                continue
            tag, _key, value = ev
            if tag == "signal":
                return 0
            with self.inbox.lock:
                try:
                    if tag == "run":
                        self.on_run(value)
                except Exception as exc:       # never out of a handler: counted, the loop goes on
                    self.reject(f"handler {type(exc).__name__}")
            self.close_pending()

    def close(self):
        with self.inbox.lock:
            self.teardown()
        self.close_pending()
        node.close_quietly(*self.subs, self.err_pub, self.cmd_pub, self.stats_pub, self.token)


def main(args):
    return node.serve(args.connect, lambda s: Agent(s, args.fleet, args.id),
                      f"formation agent {args.id}: fleet {args.fleet!r}, connected to {', '.join(args.connect)}",
                      keys=getattr(args, "keys", None), name=f"agent-{args.id}")
