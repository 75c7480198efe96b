"""The agent process: one robot. A loop over events around :class:`RobotBrain`.

Inputs:  ``formation/<fleet>/run`` (prepare/start/end/abort), ``robot/<i>/pose``,
         ``robot/<j>/error`` for each j the robot receives from (this run's topology).
Outputs: ``robot/<i>/error`` (errors, and hold markers with the event trigger in lockstep), ``robot/<i>/cmd``, ``stats/agent/<i>``; liveliness
         token ``alive/agent/<i>``.
"""
from __future__ import annotations

import time

from formation import config, node, scenario, wire
from formation.config import ConfigError

from .robot import RobotBrain

LATENCY_SAMPLES_MAX = 200_000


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
        self.subs = [self.inbox.subscribe(session, wire.run_key(fleet), "run"),
                     self.inbox.subscribe(session, wire.pose_key(fleet, robot_id), "pose")]
        self.token = session.liveliness().declare_token(wire.alive_key(fleet, "agent", robot_id))
        self._reset_counters()

    def _reset_counters(self):
        self.rejected = {}
        self.published_msgs = 0
        self.published_bytes = 0
        self.hold_msgs = 0
        self.hold_bytes = 0
        self.lat_err = []

    def reject(self, why):
        self.rejected[why] = self.rejected.get(why, 0) + 1

    # ------------------------------------------------------------ control plane
    def on_run(self, payload):
        try:
            msg = wire.decode_control(payload)
        except wire.Reject as r:
            self.reject(str(r))
            return
        op, run = msg.get("op"), msg["r"]
        if op == "prepare":
            if run != self.run:
                self.prepare(run, msg.get("cfg"))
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
            self.stats_pub.put(wire.pack({"r": run, "op": "waiting", **node.identity("agent", self.id),
                                          "k": b.pending[0] if b.pending is not None else b.next_k,
                                          "on": [j + 1 for j in b.waiting_for()]}))

    def prepare(self, run, cfg):
        """Take part in a new run. A bad configuration is refused and leaves any current run alone."""
        try:
            cfg = config.from_wire(cfg)
            sc = scenario.build(cfg)
        except ConfigError as exc:
            self.reject("bad config")
            self.ack(run, f"agent {self.id}: bad configuration: {exc}")
            return
        self.teardown()
        self._reset_counters()
        if self.id > sc.m:
            return                          # not part of this run
        self.run = run
        self.brain = RobotBrain(sc, self.id - 1, cfg["experiment"]["mode"] == "realtime")
        for j in self.brain.nbrs:           # only the robots this one receives from
            self.err_subs.append(self.inbox.subscribe(self.s, wire.error_key(self.fleet, j + 1), j))
        self.ack(run, None)

    def ack(self, run, error):
        msg = {"r": run, "op": "ready" if error is None else "error", **node.identity("agent", self.id)}
        if error:
            msg["why"] = error
        self.stats_pub.put(wire.pack(msg))

    def teardown(self):
        node.close_quietly(*self.err_subs)
        self.err_subs = []
        self.brain = None
        self.run = None

    def publish_stats(self):
        b = self.brain
        if b is None:
            return
        self.stats_pub.put(wire.pack({
            "r": self.run, "op": "stats", **node.identity("agent", self.id),
            "published_msgs": self.published_msgs, "published_bytes": self.published_bytes,
            "links": [[j + 1, b.link_msgs[j], b.link_bytes[j]] for j in b.nbrs],
            "hold_msgs": self.hold_msgs, "hold_bytes": self.hold_bytes,
            "hold_links": [[j + 1, b.hold_msgs[j], b.hold_bytes[j]] for j in b.nbrs],
            "lost": b.lost_msgs, "rejected": self.rejected,
            "frames": b.next_k if not b.realtime else b.last_pose_k + 1,
            "lat_err_ms": self.lat_err,
        }))

    # ------------------------------------------------------------ data plane
    def emit(self, outputs):
        ts = time.time()
        for out in outputs:
            if out[0] == "error":
                payload = wire.encode_error(self.run, out[1], self.id, out[2], ts)
                self.err_pub.put(payload)
                self.published_msgs += 1
                self.published_bytes += len(payload)
            elif out[0] == "hold":
                payload = wire.encode_hold(self.run, out[1], self.id)
                self.err_pub.put(payload)
                self.hold_msgs += 1
                self.hold_bytes += len(payload)
            else:
                _, k, v, w, pose, xi = out
                self.cmd_pub.put(wire.encode_cmd(self.run, k, self.id, v, w, pose, xi, ts))

    def on_pose(self, payload):
        if self.brain is None:
            self.reject("no run")
            return
        try:
            k, p, ok, _ts = wire.decode_pose(payload, self.run, self.id)
        except wire.Reject as r:
            self.reject(str(r))
            return
        outputs, why = self.brain.on_pose(k, p, ok)
        if why:
            self.reject(why)
        self.emit(outputs)

    def on_error(self, j, payload):
        if self.brain is None:
            return
        try:
            k, xi, ts = wire.decode_exchange(payload, self.run, j + 1)
        except wire.Reject as r:
            self.reject(str(r))
            return
        if ts is not None and len(self.lat_err) < LATENCY_SAMPLES_MAX:
            self.lat_err.append(1000.0 * (time.time() - ts))
        outputs, why = self.brain.on_error(j, k, xi, len(payload))
        if why:
            self.reject(why)
        self.emit(outputs)

    def loop(self):
        self.inbox.on_signals()
        get = self.inbox.get
        while True:
            ev = get(1.0)
            if ev is None:
                continue
            tag, _key, payload = ev
            if tag == "pose":
                self.on_pose(payload)
            elif type(tag) is int:
                self.on_error(tag, payload)
            elif tag == "run":
                self.on_run(payload)
            elif tag == "signal":
                return 0

    def close(self):
        self.teardown()
        node.close_quietly(*self.subs, self.err_pub, self.cmd_pub, self.stats_pub, self.token)


def main(args):
    return node.serve(args.connect, lambda s: Agent(s, args.fleet, args.id),
                      f"formation agent {args.id}: fleet {args.fleet!r}, connected to {', '.join(args.connect)}",
                      keys=getattr(args, "keys", None), name=f"agent-{args.id}")
