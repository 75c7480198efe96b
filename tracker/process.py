"""The tracker process: the lab. A loop over events around :class:`Lab`.

Inputs:  ``formation/<fleet>/run``, ``perturb``, ``robot/*/cmd``.
Outputs: ``robot/<i>/pose`` for every robot, ``truth``, ``stats/tracker/0``;
         liveliness token ``alive/tracker/0``.

Lockstep: publish the poses of frame k, wait (with a timeout) for the command of
frame k from every robot, publish the truth of frame k with the commands it is
about to apply, step the bodies, next frame. Realtime: frames on the wall clock,
never waiting; each command acts from its arrival, and the truth of frame k goes
out at frame k+1 with the commands of frame k taken by then. So the supervisor
records what the bodies lived, not what a command message claimed.
"""
from __future__ import annotations

import os
import time

import numpy as np

from formation import config, node, scenario, wire
from formation.config import ConfigError

from .lab import Lab, perturbations_from
from .stall import stall_message

LOCKSTEP_TIMEOUT = float(os.environ.get("FORMATION_LOCKSTEP_TIMEOUT", "5.0"))   # s per frame
STALL_ASK = 1.0             # s to collect the agents' answers after a lockstep timeout
START_LEAD = 0.2            # s between "start" and frame 0 in realtime
SAMPLES_MAX = 200_000


class Stop(Exception):
    """The run ends early: abort from the supervisor or a signal."""


class Tracker:
    def __init__(self, session, fleet):
        self.s = session
        self.fleet = fleet
        self.inbox = node.Inbox()
        self.run = None
        self.sc = None
        self.lab = None
        self.quit = False
        self.pose_pubs = []
        self.truth_pub = node.publisher(session, wire.truth_key(fleet))
        self.stats_pub = node.publisher(session, wire.stats_key(fleet, "tracker", 0))
        self.subs = [self.inbox.subscribe(session, wire.run_key(fleet), "run"),
                     self.inbox.subscribe(session, wire.perturb_key(fleet), "perturb"),
                     self.inbox.subscribe(session, f"{wire.root(fleet)}/robot/*/cmd", "cmd")]
        self.token = session.liveliness().declare_token(wire.alive_key(fleet, "tracker", 0))
        self.rejected = {}

    def reject(self, why):
        self.rejected[why] = self.rejected.get(why, 0) + 1

    def send(self, op, **fields):
        self.stats_pub.put(wire.pack({"r": self.run, "op": op, **node.identity("tracker", 0), **fields}))

    # ------------------------------------------------------------ control plane
    def prepare(self, run, cfg):
        """Set up a new run. A bad configuration is refused and leaves the current set-up alone."""
        try:
            sc = scenario.build(config.from_wire(cfg))
        except ConfigError as exc:
            self.reject("bad config")
            self.stats_pub.put(wire.pack({"r": run, "op": "error", **node.identity("tracker", 0),
                                          "why": f"tracker: bad configuration: {exc}"}))
            return
        self.run, self.sc, self.rejected, self.perturb_seqs = run, sc, {}, set()
        self.lab = Lab(self.sc)
        self.lab.perturbations = []         # the supervisor hands them over on /perturb
        m = self.sc.m
        if len(self.pose_pubs) < m:
            self.pose_pubs += [node.publisher(self.s, wire.pose_key(self.fleet, i + 1))
                               for i in range(len(self.pose_pubs), m)]
        self.send("ready")

    def control(self, tag, payload, running):
        """Handle a control-plane event; returns the start message when a run should begin."""
        try:
            msg = wire.decode_control(payload)
        except wire.Reject as r:
            self.reject(str(r))
            return None
        op, run = msg.get("op"), msg["r"]
        if tag == "perturb":
            if run != self.run or self.lab is None:
                self.reject("other run")
                return None
            seq = msg.get("seq")
            if seq is not None and seq in self.perturb_seqs:     # a repeat of one already taken
                self.send("perturb-ack", n=0, seq=seq)
                return None
            try:
                items = perturbations_from(msg.get("list") or [], self.sc)
            except (KeyError, TypeError, ValueError) as exc:
                self.reject("bad perturbation")
                self.send("perturb-error", why=str(exc), seq=msg.get("seq"))
                return None
            self.perturb_seqs.add(seq)
            self.lab.perturbations = sorted(self.lab.perturbations + items, key=lambda p: p.frame)
            self.send("perturb-ack", n=len(items), seq=msg.get("seq"))
            return None
        if op == "prepare":
            if running:
                self.reject("busy")
            elif run != self.run or self.lab is None:
                self.prepare(run, msg.get("cfg"))
            else:
                self.send("ready")
        elif run != self.run:
            self.reject("other run")
        elif op == "start" and not running and self.lab is not None:
            return msg
        elif op == "abort" and running:
            raise Stop(msg.get("why", "aborted by the supervisor"))
        return None

    # ------------------------------------------------------------ frames
    def publish_poses(self, k, z, ok):
        ts = time.time()
        run = self.run
        pubs = self.pose_pubs
        for i in range(self.sc.m):
            pubs[i].put(wire.encode_pose(run, k, i + 1, z[i], ok[i], ts))

    def publish_truth(self, k, q, z, ok, cmd, applied):
        """True and measured poses of frame k and the commands applied for it (``cmd`` ``(m, 2)``)."""
        self.truth_pub.put(wire.encode_truth(self.run, k, q, z, ok, time.time(), cmd, applied))

    def decode_cmd(self, key, payload):
        """``(robot0, k, v, omega)`` of a command, or None (counted)."""
        try:
            return wire.decode_cmd_on(key, payload, self.run, self.sc.m)[:4]
        except wire.Reject as r:
            self.reject(str(r))
            return None

    def handle(self, ev, running=True):
        """Non-command events during a run; raises Stop on abort or signal."""
        tag, _key, payload = ev
        if tag == "signal":
            self.quit = True
            raise Stop(f"tracker stopped by {_key}")
        self.control(tag, payload, running)

    def run_lockstep(self):
        sc, lab = self.sc, self.lab
        m = sc.m
        lat = []
        cmd = np.zeros((m, 2))
        v, w = cmd[:, 0], cmd[:, 1]
        have = np.zeros(m, bool)
        get = self.inbox.get
        t_start = time.perf_counter()
        for k in range(sc.frames):
            q, z, ok = lab.frame(k)
            self.publish_poses(k, z, ok)
            t_pub = time.perf_counter()
            have[:] = False
            n = 0
            deadline = t_pub + LOCKSTEP_TIMEOUT
            while n < m:
                ev = get(deadline - time.perf_counter())
                if ev is None:
                    self.publish_truth(k, q, z, ok, cmd, np.zeros(m, bool))    # recorded; nothing applied
                    missing = [i + 1 for i in range(m) if not have[i]]
                    waiting = self.ask_who_waits(k, missing)
                    return {"error": stall_message(k, LOCKSTEP_TIMEOUT, missing, waiting), "frames_done": k,
                            "missing_robots": missing, "waiting_robots": {str(i): on for i, on in waiting.items()},
                            "lat_cmd_ms": lat}
                if ev[0] != "cmd":
                    self.handle(ev)
                    continue
                c = self.decode_cmd(ev[1], ev[2])
                if c is None:
                    continue
                i, kc, vi, wi = c
                if kc != k or have[i]:
                    self.reject("stale")
                    continue
                have[i] = True
                v[i], w[i] = vi, wi
                n += 1
                if len(lat) < SAMPLES_MAX:
                    lat.append(1000.0 * (time.perf_counter() - t_pub))
            self.publish_truth(k, q, z, ok, cmd, have)
            lab.step(v, w)
        wall = time.perf_counter() - t_start
        return {"error": None, "frames_done": sc.frames, "lat_cmd_ms": lat, "loop_wall_s": wall}

    def ask_who_waits(self, k, missing):
        """After a lockstep timeout: ``{robot: [robots whose error it waits for]}`` from the missing
        robots that answer a ``stall`` query within STALL_ASK s (see :mod:`formation.tracker.stall`)."""
        inbox = node.Inbox()
        sub = inbox.subscribe(self.s, f"{wire.root(self.fleet)}/stats/agent/*", "stats")
        waiting = {}
        try:
            self.s.put(wire.run_key(self.fleet), wire.pack({"r": self.run, "op": "stall", "k": k}))
            t_end = time.perf_counter() + STALL_ASK
            while len(waiting) < len(missing) and (left := t_end - time.perf_counter()) > 0:
                ev = inbox.get(left)
                if ev is None:
                    break
                try:
                    msg = wire.decode_control(ev[2])
                except wire.Reject:
                    continue
                on = msg.get("on")
                if (msg["r"] == self.run and msg.get("op") == "waiting" and msg.get("k") == k
                        and msg.get("id") in missing and isinstance(on, list)):
                    waiting[msg["id"]] = [j for j in on if isinstance(j, int)]
        finally:
            node.close_quietly(sub)
        return waiting

    def run_realtime(self):
        sc, lab = self.sc, self.lab
        dt, m = sc.dt, sc.m
        lat = []
        t_pub = {}
        late = 0
        missing_cmds = 0
        got = np.zeros(m, bool)
        cmd = np.zeros((m, 2))              # the commands taken for frame last_k, for its truth
        applied_k = np.full(m, -1)
        get = self.inbox.get
        t0 = time.perf_counter() + START_LEAD
        last_k = -1

        def on_cmd(ev, now):
            c = self.decode_cmd(ev[1], ev[2])
            if c is None:
                return
            i, kc, vi, wi = c
            if kc > last_k or kc <= applied_k[i]:
                self.reject("stale")
                return
            applied_k[i] = kc
            lab.command(i, vi, wi, now - t0)
            if kc == last_k:
                got[i] = True
                cmd[i] = vi, wi
            sent = t_pub.get(kc)
            if sent is not None and len(lat) < SAMPLES_MAX:
                lat.append(1000.0 * (now - sent))

        for k in range(sc.frames + 1):       # the extra turn collects the last frame's commands
            deadline = t0 + k * dt
            while True:
                now = time.perf_counter()
                if now >= deadline:
                    break
                ev = get(deadline - now)
                if ev is None:
                    continue
                if ev[0] == "cmd":
                    on_cmd(ev, time.perf_counter())
                else:
                    self.handle(ev)
            if last_k >= 0:
                self.publish_truth(last_k, *frame, cmd, got)
            if k == sc.frames:
                break
            if time.perf_counter() - deadline > dt:
                late += 1
            if last_k >= 0:
                missing_cmds += int(m - got.sum())
            got[:] = False
            cmd[:] = 0.0
            lab.advance(k * dt)
            frame = lab.frame(k)
            t_pub[k] = time.perf_counter()
            t_pub.pop(k - 30, None)
            last_k = k
            self.publish_poses(k, frame[1], frame[2])
        missing_cmds += int(m - got.sum())
        return {"error": None, "frames_done": sc.frames, "lat_cmd_ms": lat, "late_frames": late,
                "missing_cmds": missing_cmds, "watchdog_stops": lab.watchdog_stops,
                "loop_wall_s": time.perf_counter() - t0}

    def run_frames(self):
        try:
            if self.sc.cfg["experiment"]["mode"] == "realtime":
                result = self.run_realtime()
            else:
                result = self.run_lockstep()
        except Stop as stop:
            result = {"error": str(stop), "frames_done": None, "lat_cmd_ms": []}
        result["perturbations_applied"] = self.lab.applied
        result["rejected"] = self.rejected
        self.send("done", **result)
        self.lab = None

    def loop(self):
        self.inbox.on_signals()
        while not self.quit:
            ev = self.inbox.get(1.0)
            if ev is None:
                continue
            tag = ev[0]
            if tag == "signal":
                break
            if tag == "cmd":
                self.reject("no run")
                continue
            if self.control(tag, ev[2], running=False) is not None:
                self.run_frames()
        return 0

    def close(self):
        node.close_quietly(*self.subs, *self.pose_pubs, self.truth_pub, self.stats_pub, self.token)


def main(args):
    return node.serve(args.connect, lambda s: Tracker(s, args.fleet),
                      f"formation tracker: fleet {args.fleet!r}, connected to {', '.join(args.connect)}",
                      keys=getattr(args, "keys", None), name="tracker")
