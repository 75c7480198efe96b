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

Threads: commands are decoded, checked and taken on their subscriber's callback thread, under
the state lock (``node.Inbox.handle``); in lockstep the command that completes a frame also
publishes its truth, steps the bodies and publishes the next poses there, so a frame costs no
hand-off to the main thread, which watches the clock and the control plane.

Reliability: a command is taken once per robot and frame (repeats and stale ones are counted).
Lockstep: when no command has come for :data:`RESEND_AFTER` s, the frame's poses
are published again (at-least-once; agents answer a repeated pose with their
message again and everyone drops repeats by run id and frame), so a router outage
shorter than the lockstep timeout only pauses the run. Every truth message of the run
is kept (up to :data:`HISTORY_BYTES`) and served on ``truth/history``, so the
supervisor can collect the frames it missed (realtime) before writing the record.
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
SAMPLES_MAX = wire.SAMPLES_MAX
RESEND_AFTER = 0.5          # s without a command before a lockstep frame is published again
HISTORY_BYTES = 256 << 20   # truth payload bytes kept per run for the supervisor to collect
PERTURB_MESSAGES_MAX = 1000  # perturb messages taken per run (each holds at most 10,000 items)
#: s without any supervisor token after which a run whose supervisor is gone (killed) is stopped; longer
#: than a router restart may take (the supervisor's grace for lost participants, 0.6 x the lockstep timeout)
SUPERVISOR_GRACE = 1.2 * LOCKSTEP_TIMEOUT


class Stop(Exception):
    """The run ends early: abort from the supervisor or a signal."""


class _Lockstep:
    """The frame in progress of a lockstep run (read and written under the state lock)."""

    def __init__(self, m):
        self.m = m
        self.k = 0
        self.frame = None                   # (q, z, ok) of frame k
        self.poses = []                     # its pose payloads (re-sent when nothing comes)
        self.cmd = np.zeros((m, 2))         # (v, omega) of frame k, as they come
        self.v, self.omega = self.cmd[:, 0], self.cmd[:, 1]
        self.have = np.zeros(m, bool)
        self.n = 0
        self.lat = []
        self.t_pub = self.t_resend = self.t_end = 0.0
        self.finished = False


class _Realtime:
    """The state of a realtime run shared with the command callback (under the state lock)."""

    def __init__(self, m):
        self.got = np.zeros(m, bool)
        self.cmd = np.zeros((m, 2))         # the commands taken for frame last_k, for its truth
        self.applied_k = np.full(m, -1)
        self.t_pub = {}
        self.lat = []
        self.last_k = -1
        self.frame = None                   # (q, z, ok) of frame last_k
        self.t0 = 0.0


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
        self.run_pub = node.publisher(session, wire.run_key(fleet))
        self.stats_pub = node.publisher(session, wire.stats_key(fleet, "tracker", 0))
        self.history = []                   # truth payloads of the current (or last) run, by frame
        self.cmd_history = {}               # (k, robot0) -> payload of each command applied
        self.history_run = None
        self.history_bytes = 0
        self.resent_frames = self.late_commands = 0
        self.duplicates = 0
        self.subs = [self.inbox.subscribe(session, wire.run_key(fleet), "run",
                                          decode=lambda _k, b: wire.decode_run(b)),
                     self.inbox.subscribe(session, wire.perturb_key(fleet), "perturb",
                                          decode=lambda _k, b: wire.decode_perturb(b)),
                     self.inbox.handle(session, f"{wire.root(fleet)}/robot/*/cmd", self.on_cmd, cap=wire.DATA_MAX,
                                       decode=self._decode_cmd)]
        self.history_q = session.declare_queryable(wire.truth_history_key(fleet), self._serve_history)
        self.supervisors = set()            # supervisor tokens alive
        self.run_supervisor = None          # the one that prepared the current run (None: unknown)
        self.sup_gone_at = None             # when its token went
        self.done_msg = None                # the last run's "done" (said again if its supervisor comes back)
        self.subs.append(self.inbox.watch_liveliness(session, wire.alive_key(fleet, "supervisor", "*"), "sup"))
        self.token = session.liveliness().declare_token(wire.alive_key(fleet, "tracker", 0))
        self.rejected = {}
        self.cmd_handler = None             # the running mode's command handler (under the state lock)
        self.ls = self.rt = None            # the lockstep / realtime run's state shared with it

    def reject(self, why):
        self.rejected[why] = self.rejected.get(why, 0) + 1

    def send(self, op, run=None, **fields):
        self.stats_pub.put(wire.encode_stats(self.run if run is None else run, op, node.identity("tracker", 0),
                                             **fields))

    def _decode_cmd(self, key, payload):
        """On the callback's thread: ``(run, robot0, k, v, omega, payload)`` of a command of the current run."""
        run, sc = self.run, self.sc
        if run is None or sc is None:
            raise wire.Reject("no run")
        i, k, v, w, _p, _x, _ts = wire.decode_cmd_on(key, payload, run, sc.m, sc.frames)
        return run, i, k, v, w, payload

    def on_cmd(self, value):
        """A decoded command, on the callback's thread under the state lock: to the running mode."""
        handler = self.cmd_handler
        if handler is None:
            self.reject("no run")
        else:
            handler(value)

    def _serve_history(self, query):
        """On Zenoh's thread: reply with the kept truth messages of the frames asked for."""
        try:
            payload = query.payload
            if payload is None or len(payload) > 1024:
                return
            run, first, last, what = wire.decode_history_request(payload.to_bytes())
            if run != self.history_run:
                return
            key = wire.truth_history_key(self.fleet)
            if what == "truth":
                hist = self.history
                for k in range(first, min(last + 1, len(hist))):
                    if hist[k] is not None:
                        query.reply(key, hist[k])
            else:
                for (k, _i), cmd in list(self.cmd_history.items()):
                    if first <= k <= last:
                        query.reply(key, cmd)
        except Exception:               # a bad request gets no reply (and never reaches the main loop)
            self.inbox.count("bad history request")

    # ------------------------------------------------------------ control plane
    def prepare(self, run, cfg):
        """Set up a new run. A bad configuration is refused and leaves the current set-up alone."""
        try:
            sc = scenario.build(config.from_wire(cfg))
        except (ConfigError, ArithmeticError, ValueError, TypeError, KeyError) as exc:
            self.reject("bad config")
            self.send("error", run=run, why=f"tracker: bad configuration: {exc}")
            return
        if sc.cfg["arena"]["source"] != "sim":
            return                          # real robots (arena.source = "ros2"): the bridge's run, not ours
        self.inbox.take_dropped()
        self.done_msg = None
        self.resent_frames = self.duplicates = self.late_commands = 0
        self.history, self.history_run, self.history_bytes = [None] * sc.frames, run, 0
        self.cmd_history = {}
        self.sc, self.rejected, self.perturb_seqs = sc, {}, set()
        self.run = run
        self.lab = Lab(self.sc)
        self.lab.perturbations = []         # the supervisor hands them over on /perturb
        m = self.sc.m
        if len(self.pose_pubs) < m:
            self.pose_pubs += [node.publisher(self.s, wire.pose_key(self.fleet, i + 1))
                               for i in range(len(self.pose_pubs), m)]
        self.send("ready")

    def control(self, tag, msg, running):
        """Handle a decoded control-plane event; returns the start message when a run should begin."""
        if tag == "perturb":
            run, seq, items = msg
            if run != self.run or self.lab is None:
                self.reject("other run")
                return None
            if seq in self.perturb_seqs:     # a repeat of one already taken
                self.send("perturb-ack", n=0, seq=seq)
                return None
            if len(self.perturb_seqs) >= PERTURB_MESSAGES_MAX:
                self.reject("too many perturbations")
                self.send("perturb-error", why=f"at most {PERTURB_MESSAGES_MAX} perturbation messages a run", seq=seq)
                return None
            try:
                items = perturbations_from(items, self.sc)
            except (KeyError, TypeError, ValueError, ArithmeticError) as exc:
                self.reject("bad perturbation")
                self.send("perturb-error", why=str(exc), seq=seq)
                return None
            self.perturb_seqs.add(seq)
            self.lab.perturbations = sorted(self.lab.perturbations + items, key=lambda p: p.frame)
            self.send("perturb-ack", n=len(items), seq=seq)
            return None
        op, run = msg.op, msg.run
        if op == "prepare":
            if running:
                self.reject("busy")
                if run != self.run:
                    self.send("error", run=run, why=f"tracker: busy with run {self.run} (refusing run {run})", busy=True)
            elif run != self.run or self.lab is None:
                self.prepare(run, msg.cfg)
                if self.run == run:
                    self.run_supervisor = msg.supervisor
            else:
                self.send("ready")
        elif run != self.run:
            self.reject("other run")
        elif op == "start" and not running and self.lab is not None:
            return msg
        elif op == "abort" and running:
            raise Stop(msg.why or "aborted by the supervisor")
        return None

    # ------------------------------------------------------------ frames
    def publish_poses(self, k, z, ok):
        """Publish the measured poses of frame k; returns the payloads (lockstep re-sends them)."""
        ts = time.time()
        run = self.run
        pubs = self.pose_pubs
        zl, okl = z.tolist(), ok.tolist()   # Python floats and bools: the same bytes, no numpy scalars
        poses = [wire.encode_pose(run, k, i + 1, zl[i], okl[i], ts) for i in range(self.sc.m)]
        for i in range(self.sc.m):
            pubs[i].put(poses[i])
        return poses

    def publish_truth(self, k, q, z, ok, cmd, applied):
        """True and measured poses of frame k and the commands applied for it (``cmd`` ``(m, 2)``),
        kept for ``truth/history``."""
        truth = wire.encode_truth(self.run, k, q, z, ok, time.time(), cmd, applied)
        self.truth_pub.put(truth)
        if self.history_bytes < HISTORY_BYTES:
            self.history[k] = truth
            self.history_bytes += len(truth)

    def republish(self, poses):
        self.resent_frames += 1
        for pub, payload in zip(self.pose_pubs, poses):
            pub.put(payload)

    def decode_cmd(self, value):
        """``(robot0, k, v, omega)`` of a command of this run, or None (counted)."""
        if value[0] != self.run:
            self.reject("other run")
            return None
        return value[1:5]

    def keep_cmd(self, value):
        """Keep an applied command for the supervisor to collect if its copy was lost."""
        if self.history_bytes < HISTORY_BYTES:
            self.cmd_history[(value[2], value[1])] = value[5]
            self.history_bytes += len(value[5])

    def on_supervisor(self, key, alive):
        name = key.rsplit("/", 1)[-1]
        if alive:
            self.supervisors.add(name)
            if name == self.run_supervisor:
                self.sup_gone_at = None
                if self.done_msg is not None:
                    # back after an outage: the run's end may have gone out while no router was there
                    self.stats_pub.put(self.done_msg)
        else:
            self.supervisors.discard(name)
            if name == self.run_supervisor and self.sup_gone_at is None:
                self.sup_gone_at = time.perf_counter()

    def check_supervisor(self):
        """Stop a run whose supervisor is gone for good (killed), so the fleet is free for the next one.

        Only the time this tracker is itself connected counts: while its router is away (restarting)
        no token can be seen, and the grace starts again once a router or peer is back.
        """
        if self.sup_gone_at is None:
            return
        now = time.perf_counter()
        if not node.linked(self.s):
            self.sup_gone_at = now
        elif now - self.sup_gone_at > SUPERVISOR_GRACE:
            raise Stop(f"the supervisor is gone (its token for {SUPERVISOR_GRACE:g} s)")

    def handle(self, ev, running=True):
        """Non-command events during a run; raises Stop on abort or signal."""
        tag, _key, msg = ev
        if tag == "signal":
            self.quit = True
            raise Stop(f"tracker stopped by {_key}")
        if tag == "sup":
            self.on_supervisor(_key, msg)
            self.check_supervisor()
            return
        try:
            self.control(tag, msg, running)
        except Stop:
            raise
        except Exception as exc:                # never out of a handler: counted, the run goes on
            self.reject(f"handler {type(exc).__name__}")

    def run_lockstep(self):
        """Lockstep frames. The commands are taken on the callback's thread (:meth:`_lockstep_cmd`), and
        the command that completes frame k publishes its truth, steps the bodies and publishes the
        poses of k + 1 right there; this thread only watches the clock (re-send, timeout, the
        supervisor) and the control plane."""
        sc = self.sc
        m = sc.m
        st = self.ls = _Lockstep(m)
        get = self.inbox.get
        lock = self.inbox.lock
        t_start = time.perf_counter()
        with lock:
            if self.sup_gone_at is not None:
                self.check_supervisor()
            self._lockstep_frame(0)
            self.cmd_handler = self._lockstep_cmd
        try:
            while True:
                with lock:
                    if st.finished:
                        break
                    k, t_wake = st.k, min(st.t_pub + LOCKSTEP_TIMEOUT, st.t_resend)
                ev = get(max(t_wake - time.perf_counter(), 0.0))
                if ev is not None:
                    if ev[0] != "frames":
                        with lock:
                            self.handle(ev)
                    continue
                with lock:
                    if self.sup_gone_at is not None:
                        self.check_supervisor()
                    if st.finished or st.k != k:
                        continue
                    now = time.perf_counter()
                    if now < st.t_pub + LOCKSTEP_TIMEOUT:
                        if now >= st.t_resend:       # nothing for a while: lost on the way? say it again
                            self.republish(st.poses)
                            st.t_resend = now + RESEND_AFTER
                        continue
                    self.cmd_handler = None
                    self.publish_truth(k, *st.frame, st.cmd, np.zeros(m, bool))    # recorded; nothing applied
                    missing = [i + 1 for i in range(m) if not st.have[i]]
                break
        finally:
            with lock:
                self.cmd_handler = None
        if not st.finished:
            waiting = self.ask_who_waits(k, missing)
            return {"error": stall_message(k, LOCKSTEP_TIMEOUT, missing, waiting), "frames_done": k,
                    "missing_robots": missing, "waiting_robots": {str(i): on for i, on in waiting.items()},
                    "lat_cmd_ms": st.lat}
        return {"error": None, "frames_done": sc.frames, "lat_cmd_ms": st.lat, "loop_wall_s": st.t_end - t_start}

    def _lockstep_frame(self, k):
        """Measure and publish the poses of lockstep frame k (under the state lock)."""
        st = self.ls
        st.k = k
        st.frame = self.lab.frame(k)
        st.poses = self.publish_poses(k, st.frame[1], st.frame[2])
        st.t_pub = time.perf_counter()
        st.t_resend = st.t_pub + RESEND_AFTER
        st.have[:] = False
        st.n = 0

    def _lockstep_cmd(self, value):
        """A command in lockstep (on the callback's thread, under the state lock); the m-th of frame k
        publishes the truth of k, steps the bodies and starts frame k + 1."""
        st = self.ls
        c = self.decode_cmd(value)
        if c is None:
            return
        i, kc, v_i, omega_i = c
        k = st.k
        if st.have[i] and kc == k or kc == k - 1:
            self.duplicates += 1             # a repeat (answer to a re-sent pose)
            return
        if kc != k:
            self.reject("stale")
            return
        now = time.perf_counter()
        st.t_resend = now + RESEND_AFTER
        self.keep_cmd(value)
        st.have[i] = True
        st.v[i], st.omega[i] = v_i, omega_i
        st.n += 1
        if len(st.lat) < SAMPLES_MAX:
            st.lat.append(1000.0 * (now - st.t_pub))
        if st.n < st.m:
            return
        self.publish_truth(k, *st.frame, st.cmd, st.have)
        self.lab.step(st.v, st.omega)
        if k + 1 < self.sc.frames:
            self._lockstep_frame(k + 1)
        else:
            st.finished, st.t_end = True, time.perf_counter()
            self.cmd_handler = None
            self.inbox.q.put(("frames", None, None))     # wake the main thread

    def ask_who_waits(self, k, missing):
        """After a lockstep timeout: ``{robot: [robots whose error it waits for]}`` from the missing
        robots that answer a ``stall`` query within STALL_ASK s (see :mod:`formation.tracker.stall`)."""
        inbox = node.Inbox()
        sub = inbox.subscribe(self.s, f"{wire.root(self.fleet)}/stats/agent/*", "stats", cap=wire.STATS_MAX,
                              decode=lambda key, b: wire.decode_stats(b, key))
        waiting = {}
        try:
            self.s.put(wire.run_key(self.fleet), wire.encode_stall(self.run, k))
            t_end = time.perf_counter() + STALL_ASK
            while len(waiting) < len(missing) and (left := t_end - time.perf_counter()) > 0:
                ev = inbox.get(left)
                if ev is None:
                    break
                msg = ev[2]
                if msg["r"] == self.run and msg["op"] == "waiting" and msg["k"] == k and msg["id"] in missing:
                    waiting[msg["id"]] = msg["on"]
        finally:
            node.close_quietly(sub)
        return waiting

    def run_realtime(self):
        """Realtime frames on the wall clock. Commands are applied on the callback's thread as they
        arrive (:meth:`_realtime_cmd`); this thread publishes each frame at its time."""
        sc = self.sc
        dt, m = sc.dt, sc.m
        rt = self.rt = _Realtime(m)
        late = 0
        missing_cmds = 0
        get = self.inbox.get
        lock = self.inbox.lock
        rt.t0 = t0 = time.perf_counter() + START_LEAD
        with lock:
            self.cmd_handler = self._realtime_cmd
        try:
            for k in range(sc.frames + 1):       # the extra turn collects the last frame's commands
                deadline = t0 + k * dt
                while True:
                    now = time.perf_counter()
                    if now >= deadline:
                        break
                    ev = get(deadline - now)
                    if ev is not None:
                        with lock:
                            self.handle(ev)
                with lock:
                    if rt.last_k >= 0:
                        self.publish_truth(rt.last_k, *rt.frame, rt.cmd, rt.got)
                    if k == sc.frames:
                        missing_cmds += int(m - rt.got.sum())
                        break
                    if self.sup_gone_at is not None:
                        self.check_supervisor()
                    if time.perf_counter() - deadline > dt:
                        late += 1
                    if rt.last_k >= 0:
                        missing_cmds += int(m - rt.got.sum())
                    rt.got[:] = False
                    rt.cmd[:] = 0.0
                    self.lab.advance(k * dt)
                    rt.frame = self.lab.frame(k)
                    rt.t_pub[k] = time.perf_counter()
                    rt.t_pub.pop(k - 30, None)
                    rt.last_k = k
                    self.publish_poses(k, rt.frame[1], rt.frame[2])
        finally:
            with lock:
                self.cmd_handler = None
        return {"error": None, "frames_done": sc.frames, "lat_cmd_ms": rt.lat, "late_frames": late,
                "missing_cmds": missing_cmds, "watchdog_stops": self.lab.watchdog_stops,
                "watchdog_events": self.lab.watchdog_events,
                "loop_wall_s": time.perf_counter() - t0}

    def _realtime_cmd(self, value):
        """A command in realtime (on the callback's thread, under the state lock): it acts from now."""
        rt = self.rt
        c = self.decode_cmd(value)
        if c is None:
            return
        i, kc, v_i, omega_i = c
        if kc > rt.last_k or kc <= rt.applied_k[i]:
            self.reject("stale")
            return
        now = time.perf_counter()
        if kc < rt.last_k:           # after its frame (a delivery stall): it acts from now, counted
            self.late_commands += 1
        rt.applied_k[i] = kc
        self.lab.command(i, v_i, omega_i, now - rt.t0)
        self.keep_cmd(value)
        if kc == rt.last_k:
            rt.got[i] = True
            rt.cmd[i] = v_i, omega_i
        sent = rt.t_pub.get(kc)
        if sent is not None and len(rt.lat) < SAMPLES_MAX:
            rt.lat.append(1000.0 * (now - sent))

    def run_frames(self):
        sup = self.run_supervisor
        self.sup_gone_at = None if sup is None or sup in self.supervisors else time.perf_counter()
        try:
            if self.sc.cfg["experiment"]["mode"] == "realtime":
                result = self.run_realtime()
            else:
                result = self.run_lockstep()
        except Stop as stop:
            result = {"error": str(stop), "frames_done": None, "lat_cmd_ms": []}
            if str(stop).startswith("the supervisor is gone"):     # free the agents too
                self.run_pub.put(wire.encode_abort(self.run, str(stop)))
        with self.inbox.lock:
            result["perturbations_applied"] = self.lab.applied
            for why, n in self.inbox.take_dropped().items():
                self.rejected[why] = self.rejected.get(why, 0) + n
            result["rejected"] = dict(self.rejected)
            result.update(resent_frames=self.resent_frames, duplicates=self.duplicates,
                          late_commands=self.late_commands)
            self.lab = None
            self.done_msg = wire.encode_stats(self.run, "done", node.identity("tracker", 0), **result)
        self.stats_pub.put(self.done_msg)

    def loop(self):
        self.inbox.on_signals()
        while not self.quit:
            ev = self.inbox.get(1.0)
            if ev is None:
                continue
            tag = ev[0]
            if tag == "signal":
                break
            if tag == "frames":                 # a lockstep run's wake-up that came after its end
                continue
            with self.inbox.lock:
                if tag == "sup":
                    self.on_supervisor(ev[1], ev[2])
                    continue
                try:
                    start = self.control(tag, ev[2], running=False)
                except Exception as exc:        # never out of a handler: counted, the loop goes on
                    self.reject(f"handler {type(exc).__name__}")
                    continue
            if start is not None:
                self.run_frames()
        return 0

    def close(self):
        node.close_quietly(*self.subs, self.history_q, *self.pose_pubs, self.truth_pub, self.run_pub, self.stats_pub,
                           self.token)


def main(args):
    return node.serve(args.connect, lambda s: Tracker(s, args.fleet),
                      f"formation tracker: fleet {args.fleet!r}, connected to {', '.join(args.connect)}",
                      keys=getattr(args, "keys", None), name="tracker")
