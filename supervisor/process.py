"""The supervisor process: runs experiments on the distributed system.

Inputs:  ``stats/**`` (ready, perturb-ack, done, stats), ``alive/**`` (liveliness),
         ``truth``, ``robot/*/cmd`` (the record).
Outputs: ``run`` (prepare / start / end / abort), ``perturb``; queryable ``config``.

One run: wait until the tracker and agents 1..m are alive; prepare (the
resolved config travels in the message) until all are ready; hand the tracker
the perturbations; start; record; end; collect every agent's counters; write
``summary.json``, the record and the figures. The participants stay up for the
next run.

Reliability: one supervisor per fleet (it holds the liveliness token
``alive/supervisor/<start>``; a second one exits naming the run in progress, and
the token goes with the process, so a killed supervisor leaves no lock behind).
Every message is validated on its callback's thread before it is queued (bounded); truth and
commands are recorded right there, under the state lock (``node.Inbox.handle``). A
participant lost during a lockstep run fails it only when it has not come back
within :data:`LOST_GRACE` s (a router restart); lost and rejoined participants are
listed in ``events``. Truth frames the record misses at the end (realtime outage)
are collected from the tracker's ``truth/history`` before the outputs are written.
"""
from __future__ import annotations

import os
import sys
import time
import uuid

from formation import config, node, report, results, scenario, sweep, sweep_rows, wire

from . import health
from .recorder import Recorder, percentiles

WAIT_ALIVE = float(os.environ.get("FORMATION_WAIT_ALIVE", "60"))   # s for participants to show up
PREPARE_TIMEOUT = 20.0       # s for every participant to acknowledge a run
IDLE_TIMEOUT = 20.0          # s without progress before a lockstep run is declared dead
RESEND = 0.5                 # s between repeats of an unacknowledged control message
STATS_TIMEOUT = 5.0          # s to collect the agents' counters after a run
#: s a participant may be gone during a lockstep run (a router restart) before the run fails; shorter
#: than the tracker's lockstep timeout, so a dead agent is named here first
LOST_GRACE = 0.6 * float(os.environ.get("FORMATION_LOCKSTEP_TIMEOUT", "5.0"))
CLAIM_SETTLE = 0.3           # s for a just-declared supervisor token to reach the other supervisors


class FleetBusy(RuntimeError):
    """Another supervisor runs this fleet."""


class RunFailed(RuntimeError):
    pass


def lab_role(cfg):
    """Who measures the poses: the tracker (simulated lab) or the ROS 2 bridge (arena.source)."""
    return ("tracker", 0) if cfg["arena"]["source"] == "sim" else ("bridge", 0)


class Supervisor:
    def __init__(self, session, fleet, log=None):
        self.s = session
        self.fleet = fleet
        self.log = log or (lambda msg: print(f"formation supervisor: {msg}", file=sys.stderr, flush=True))
        self.inbox = node.Inbox()
        self.alive = set()
        self.events = []
        self.current = None                  # (run id, cfg) served on the config queryable
        self.run = None
        self.recorder = None
        self.replies = {}                    # (role, id) -> {op: msg} for the current run
        self.rejected = {}
        self.run_pub = node.publisher(session, wire.run_key(fleet))
        self.perturb_pub = node.publisher(session, wire.perturb_key(fleet))
        root = wire.root(fleet)
        self.token = None
        self.name = None                     # in the token alive/supervisor/<name>, once claimed
        self.lost_since = {}                 # participant -> perf_counter when its token went
        self.rejoining = set()               # robots (0-based) back after a loss, until their first command
        self.recovered_truth = 0
        self.recovered_cmds = 0
        self.duplicates = 0
        self.subs = [self.inbox.subscribe(session, f"{root}/stats/**", "stats", cap=wire.STATS_MAX,
                                          decode=lambda k, b: wire.decode_stats(b, k)),
                     self.inbox.handle(session, wire.truth_key(fleet), self._recorded("truth"),
                                       decode=self._decode_truth),
                     self.inbox.handle(session, f"{root}/robot/*/cmd", self._recorded("cmd"), cap=wire.DATA_MAX,
                                       decode=self._decode_cmd),
                     self.inbox.watch_liveliness(session, f"{root}/alive/**", "alive")]
        self.queryable = session.declare_queryable(wire.config_key(fleet), self._serve_config)
        self.recording = False               # truth and commands go into the record (under the state lock)
        self.t_run = None
        self.mcap = False                    # --mcap: run.mcap next to each record
        self.live = None                     # --foxglove: a formation.live.LiveView

    def close(self):
        node.close_quietly(*self.subs, self.queryable, self.run_pub, self.perturb_pub, self.token)
        if self.live is not None:
            self.live.close()

    def claim(self):
        """Become this fleet's only supervisor, or raise FleetBusy naming the run in progress."""
        pattern = wire.alive_key(self.fleet, "supervisor", "*")
        if self._supervisors(pattern):
            raise FleetBusy(self._busy_message())
        me = f"{time.time_ns():020d}{uuid.uuid4().hex[:8]}"
        self.token = self.s.liveliness().declare_token(wire.alive_key(self.fleet, "supervisor", me))
        self.name = me
        time.sleep(CLAIM_SETTLE)
        earlier = [o for o in self._supervisors(pattern) if o < me]
        if earlier:                          # started together: the earlier one keeps the fleet
            node.close_quietly(self.token)
            self.token = self.name = None
            raise FleetBusy(self._busy_message())

    def _supervisors(self, pattern):
        out = []
        for reply in self.s.liveliness().get(pattern, timeout=1.0):
            if reply.ok is not None:
                who = wire.participant_of_key(str(reply.ok.key_expr))
                if who is not None and who[0] == "supervisor":
                    out.append(who[1])
        return out

    def _busy_message(self):
        run = None
        try:
            for reply in self.s.get(wire.config_key(self.fleet), timeout=1.0):
                if reply.ok is not None:
                    found = wire.decode_config_reply(reply.ok.payload.to_bytes())
                    if found:
                        run = f"run {found[0]} ({found[1]['experiment'].get('name')!r}) in progress"
        except Exception:
            pass
        return (f"fleet {self.fleet!r} already has a supervisor"
                + (f": {run}" if run else " (between runs)") + "; one supervisor per fleet")

    def _serve_config(self, query):
        cur = self.current
        try:
            query.reply(wire.config_key(self.fleet), wire.encode_config_reply(*(cur if cur else ("", None))))
        except Exception:
            self.inbox.count("config reply failed")

    # ------------------------------------------------------------ decoders (on the callbacks' threads)
    def _decode_truth(self, _key, payload):
        run, rec = self.run, self.recorder
        if run is None or rec is None:
            raise wire.Reject("no run")
        return wire.decode_truth(payload, run, rec.sc.m, rec.sc.frames)

    def _decode_cmd(self, key, payload):
        run, rec = self.run, self.recorder
        if run is None or rec is None:
            raise wire.Reject("no run")
        return wire.decode_cmd_on(key, payload, run, rec.sc.m, rec.sc.frames)

    def _recorded(self, tag):
        """The handler of the truth or the commands, on the callback's thread under the state lock."""
        def handler(value):
            if self.recording:
                self._handle(tag, None, value)
        return handler

    def reject(self, why):
        self.rejected[why] = self.rejected.get(why, 0) + 1

    # ------------------------------------------------------------ events
    def pump(self, timeout):
        """Handle one event (or none within timeout); returns the event tag."""
        ev = self.inbox.get(timeout)
        if ev is None:
            return None
        tag, key, value = ev
        if tag == "signal":
            raise KeyboardInterrupt
        with self.inbox.lock:
            try:
                self._handle(tag, key, value)
            except Exception as exc:           # never out of a handler: counted, the run goes on
                self.reject(f"handler {type(exc).__name__}")
        return tag

    def _event(self, text, **extra):
        t = None if self.t_run is None else round(time.perf_counter() - self.t_run, 3)
        n = int(self.recorder.have_truth.sum()) if self.recorder is not None else None
        self.events.append({"wall_s": t, "event": text, "epoch_s": time.time(), "frames_recorded": n, **extra})

    def _handle(self, tag, key, value):
        if tag == "alive":
            ident = wire.participant_of_key(key)
            if ident is None:
                self.reject("bad liveliness key")
                return
            if value:
                self.alive.add(ident)
                if ident in self.lost_since:
                    del self.lost_since[ident]
                    if self.run is not None:
                        self._event(f"{ident[0]} {ident[1]} rejoined (liveliness token back)")
                        if ident[0] == "agent":
                            self.rejoining.add(ident[1] - 1)
            else:
                self.alive.discard(ident)
                if self.run is not None and ident[0] != "supervisor":
                    if self.t_run is None:
                        self._gone_before_start(ident)
                    else:
                        self.lost_since[ident] = time.perf_counter()
                        self._event(f"{ident[0]} {ident[1]} lost (liveliness token gone)")
            return
        if self.run is None:
            return
        if tag == "cmd":
            i, k, v, w, p, x, _ts = value
            why = self.recorder.on_cmd(i, k, v, w, p, x)
            if why == "duplicate":
                self.duplicates += 1
                return
            if why:
                self.reject(why)            # "stale", or "cmd not as applied" (recorded as applied)
                if why == "stale":
                    return
            if self.live is not None:
                self.live.on_cmd(self.recorder.rec, i, k)
            if self.rejoining and i in self.rejoining:
                self.rejoining.discard(i)
                self._event(f"robot {i + 1} commands resumed at frame {k}", frame=k)
        elif tag == "truth":
            k, q, z, ok, _ts, c, ca = value
            rec = self.recorder
            why = rec.on_truth(k, q, z, ok, c, ca)
            if why == "duplicate":
                self.duplicates += 1
                return
            if why:
                self.reject(why)
                if why == "stale":
                    return
            if self.live is not None:
                self.live.on_truth(rec.rec, k, self.events)
                for i in range(rec.sc.m):            # commands that came before their frame's truth
                    if rec.have_cmd[k, i]:
                        self.live.on_cmd(rec.rec, i, k)
        elif tag == "stats":
            msg = value
            if msg["r"] != self.run:
                return
            who = (msg["role"], msg["id"])
            if msg["role"] == "agent" and msg["id"] > self.recorder.sc.m:
                self.reject("not in this run")
                return
            msg["_t"] = time.perf_counter()
            self.replies.setdefault(who, {})[msg["op"]] = msg

    def _gone_before_start(self, ident):
        """A participant's token went during the handshake (restarted between runs of a sweep): what it
        answered no longer counts, so the run waits for its successor to be ready; the run has not
        started, so nothing of it is lost."""
        self.replies.pop(ident, None)
        self._event(f"{ident[0]} {ident[1]} went away before the start (liveliness token gone); "
                    "the run waits for it to be ready again")

    def _settle(self, most=10_000):
        """Handle the events already queued (a participant that went away between runs), without waiting."""
        for _ in range(most):
            if self.pump(0) is None:
                return

    def _wait(self, done, timeout, what, resend=None):
        """Pump events until ``done()`` or timeout (RunFailed naming ``what()``)."""
        t_end = time.perf_counter() + timeout
        t_resend = time.perf_counter()
        t_say = time.perf_counter() + 5.0
        while not done():
            now = time.perf_counter()
            if now > t_end:
                raise RunFailed(f"timed out after {timeout:g} s waiting for {what()}")
            if resend is not None and now >= t_resend:
                resend()
                t_resend = now + RESEND
            if now >= t_say:
                self.log(f"still waiting for {what()}")
                t_say = now + 5.0
            self.pump(min(0.1, max(t_end - now, 0.0)))

    def _missing(self, needed, op):
        return [w for w in needed if op not in self.replies.get(w, {})]

    @staticmethod
    def _names(who):
        return ", ".join(f"{r} {i}" for r, i in who) or "nobody"

    def _refusals(self, needed, settle=0.0):
        """Participants that refused the run (an error reply, no ready, for ``settle`` s).

        A forged prepare with the run's id can draw an error before the real one
        arrives; the resent prepare then draws the ready, so an error counts only
        once it has stood unanswered for a while.
        """
        now = time.perf_counter()
        return [r["error"].get("why", "refused") for w in needed if "ready" not in (r := self.replies.get(w, {}))
                and "error" in r and not r["error"].get("busy") and now - r["error"]["_t"] >= settle]

    def _busy(self, needed):
        """Why participants that have not said ready are busy (another run, e.g. of a killed supervisor)."""
        return [r["error"]["why"] for w in needed if "ready" not in (r := self.replies.get(w, {}))
                and "error" in r and r["error"].get("busy")]

    def _check_errors(self, needed):
        bad = self._refusals(needed)
        if bad:
            raise RunFailed("; ".join(str(b) for b in bad))

    # ------------------------------------------------------------ one run
    def _handshake(self, run, cfg, needed):
        """Prepare (until every participant is ready), then hand the tracker the perturbations."""
        prepare = wire.encode_prepare(run, cfg, self.name)
        lab = needed[0]
        while True:
            self._wait(lambda: not self._missing(needed, "ready") or self._refusals(needed, 3 * RESEND),
                       PREPARE_TIMEOUT, lambda: "ready from " + self._names(self._missing(needed, "ready"))
                       + "".join(f" ({b})" for b in self._busy(needed)[:3]),
                       resend=lambda: self.run_pub.put(prepare))
            self._check_errors(needed)
            if lab != ("tracker", 0):
                return                      # the bridge: real robots take no perturbations
            seq = uuid.uuid4().hex[:6]      # the tracker answers each perturb message by its seq
            perturb = wire.encode_perturb(run, seq, cfg["perturbation"])
            self._wait(lambda: self._perturb_answer(seq) is not None or self._missing([lab], "ready"),
                       PREPARE_TIMEOUT, lambda: "the tracker to take the perturbations",
                       resend=lambda: self.perturb_pub.put(perturb))
            if not self._missing([lab], "ready"):
                break
            # the tracker went away before it took them (_gone_before_start): prepare its successor
        answer = self._perturb_answer(seq)
        if answer["op"] == "perturb-error":
            raise RunFailed(f"tracker refused the perturbations: {answer.get('why')}")

    def _perturb_answer(self, seq):
        got = self.replies.get(("tracker", 0), {})
        for op in ("perturb-ack", "perturb-error"):
            if op in got and got[op].get("seq") == seq:
                return got[op]
        return None

    def run_config(self, cfg, out_dir, wait_alive=WAIT_ALIVE):
        """Run one resolved config on the live system; writes out_dir; returns the summary."""
        sc = scenario.build(cfg)
        m = sc.m
        realtime = cfg["experiment"]["mode"] == "realtime"
        needed = [lab_role(cfg)] + [("agent", i) for i in range(1, m + 1)]
        absent = lambda: (self._names([w for w in needed if w not in self.alive])  # noqa: E731
                          + f" (alive on fleet {self.fleet!r} through the same router?)")
        self._settle()                       # who went away since the last run
        self._wait(lambda: all(w in self.alive for w in needed), wait_alive, absent)

        run = uuid.uuid4().hex[:8]
        self.replies, self.rejected, self.events = {}, {}, []
        self.lost_since, self.rejoining, self.recovered_truth, self.duplicates = {}, set(), 0, 0
        self.recovered_cmds = 0
        with self.inbox.lock:
            self.recorder = Recorder(sc)
            self.inbox.take_dropped()
            self.run, self.current = run, (run, cfg)
            self.recording = True
        if self.live is not None:
            self.live.begin(sc, run)
        t_wall = time.perf_counter()
        error = None
        tracker_done = {}
        interrupted = False
        try:
            self._handshake(run, cfg, needed)
            time.sleep(0.05)                 # let subscriptions settle everywhere before frame 0
            self.t_run = time.perf_counter()
            self.run_pub.put(wire.encode_start(run))
            tracker_done = self._record(sc, needed, realtime)
            if tracker_done.get("error"):
                error = tracker_done["error"]
        except RunFailed as exc:
            error = str(exc)
            self.run_pub.put(wire.encode_abort(run, error))
        except KeyboardInterrupt:
            interrupted = True
            error = "interrupted: the supervisor was stopped by a signal"
            self.run_pub.put(wire.encode_abort(run, error))
        with self.inbox.lock:                # the record is complete: from here on only this thread writes it
            self.recording = False
        wall = time.perf_counter() - self.t_run if self.t_run else None
        if not interrupted:
            try:
                self.collect_truth(run)
                self.collect_cmds(run)
            except Exception as exc:
                self.events.append({"wall_s": None, "event": f"collecting missed truth failed: {exc!r}"})

        # end of run: collect every agent's counters (what is there within the timeout)
        end = wire.encode_end(run)
        agents = [w for w in needed if w[0] == "agent"]
        try:                                 # "end" is repeated until every agent has answered
            self._wait(lambda: not self._missing([a for a in agents if a in self.alive], "stats"),
                       1.0 if interrupted else STATS_TIMEOUT,
                       lambda: "counters from " + self._names(self._missing(agents, "stats")),
                       resend=lambda: self.run_pub.put(end))
        except (RunFailed, KeyboardInterrupt) as exc:
            self.events.append({"wall_s": None, "event": str(exc) or "interrupted"})
        try:
            summary = self._summary(sc, needed, tracker_done, error, wall, time.perf_counter() - t_wall)
        except Exception as exc:             # a bug in the reporting must not cost the record
            summary = {"error": error or f"summary failed: {exc!r}", "summary_error": repr(exc), "run_id": run,
                       "complete": False, "degraded": [f"the summary could not be made: {exc!r}"],
                       "P_ind": None, "P_form": None, "P_total": None, "frames": sc.frames, "robots": sc.m,
                       "mode": cfg["experiment"]["mode"], "events": self.events, "rejected_messages": None,
                       "config": cfg}
        try:
            results.write_all(out_dir, self.recorder.rec, summary, mcap=self.mcap)   # whatever happened, keep the record
        except Exception as exc:             # e.g. the figures failed: the record and the summary still go out
            summary.setdefault("degraded", []).append(f"writing the outputs failed: {exc!r}")
            summary["complete"] = False
            results.write_record(out_dir, self.recorder.rec)
            results.write_summary(out_dir, summary)
        if self.live is not None:
            try:
                self.live.end(summary)
            except Exception as exc:
                self.events.append({"wall_s": None, "event": f"live view end failed: {exc!r}"})
        with self.inbox.lock:
            self.run, self.current, self.recorder, self.t_run = None, None, None, None
        if interrupted:
            raise KeyboardInterrupt
        return summary

    def _record(self, sc, needed, realtime):
        """Pump until the tracker reports done (and, in lockstep, every command is in)."""
        rec = self.recorder
        t_end = time.perf_counter() + (sc.frames * sc.dt + 15.0 if realtime else float("inf"))
        last_progress = (time.perf_counter(), -1)
        t_say = time.perf_counter() + 2.0
        t_check = 0.0
        tracker = self.replies.setdefault(needed[0], {})       # the tracker, or the ROS 2 bridge
        start = wire.encode_start(self.run)
        t_start = time.perf_counter() + RESEND
        while "done" not in tracker:
            self.pump(0.2)
            now = time.perf_counter()
            if now < t_check:
                continue
            if now >= t_start and not rec.frames_seen():     # the start may have been lost: say it again
                self.run_pub.put(start)
                t_start = now + RESEND
            t_check = now + 0.2                    # the checks below, five times a second
            if now > t_end:
                raise RunFailed("the tracker did not finish the realtime run in time")
            lost = [w for w in needed if w not in self.alive]
            if lost and not realtime:
                gone = [w for w in lost if now - self.lost_since.get(w, now) > LOST_GRACE or w not in self.lost_since]
                if gone:
                    raise RunFailed(f"{self._names(gone)} lost during a lockstep run (liveliness token gone "
                                    f"for more than {LOST_GRACE:g} s)")
            n = rec.frames_seen()
            if now >= t_say:
                self.log(f"frame {n}/{sc.frames} ({100.0 * n / sc.frames:.0f}%)")
                t_say = now + 2.0
            if n != last_progress[1]:
                last_progress = (now, n)
            elif now - last_progress[0] > IDLE_TIMEOUT:
                raise RunFailed(f"no progress for {IDLE_TIMEOUT:g} s at frame {n}")
        done = tracker["done"]
        self.events += [e for e in done.get("events") or [] if isinstance(e, dict)]    # the bridge's
        # drain what is still in flight
        t_drain = time.perf_counter() + (0.5 if realtime else 5.0)
        while time.perf_counter() < t_drain and not rec.complete():
            self.pump(0.05)
        t_quiet = time.perf_counter() + 0.05
        while time.perf_counter() < t_quiet:
            if self.pump(0.02) is None:
                break
        return done

    def collect_truth(self, run):
        """Ask the tracker for the truth frames the record misses (lost on the way), and record them."""
        rec = self.recorder
        missing = (~rec.have_truth).nonzero()[0]
        if missing.size == 0 or not rec.truth:        # a ROS 2 run has no truth to collect
            return
        m, frames = rec.sc.m, rec.sc.frames
        # contiguous ranges of missing frames
        starts = [0] + [n for n in range(1, missing.size) if missing[n] != missing[n - 1] + 1]
        ends = starts[1:] + [missing.size]
        decode = lambda b: wire.decode_truth(b, run, m, frames)  # noqa: E731
        for a, b in zip(starts, ends):
            for k, q, z, ok, _ts, c, ca in self._history(run, int(missing[a]), int(missing[b - 1]), "truth", decode):
                if rec.on_truth(k, q, z, ok, c, ca) is None:
                    self.recovered_truth += 1
        if self.recovered_truth:
            self.events.append({"wall_s": None, "event": f"{self.recovered_truth} truth frame(s) missed on the wire "
                                                         "were collected from the tracker"})

    def _history(self, run, first, last, what, decode):
        """The tracker's kept ``what`` messages ("truth" or "cmd") of frames first..last, decoded
        (rejected ones counted), asked in chunks of at most HISTORY_MAX_FRAMES frames."""
        key = wire.truth_history_key(self.fleet)
        for a in range(first, last + 1, wire.HISTORY_MAX_FRAMES):
            b = min(last, a + wire.HISTORY_MAX_FRAMES - 1)
            # one reply per frame on one key: no consolidation, or Zenoh keeps only the last
            for reply in self.s.get(key, payload=wire.encode_history_request(run, a, b, what), timeout=5.0,
                                    consolidation=node.zenoh.ConsolidationMode.NONE):
                if reply.ok is None:
                    continue
                try:
                    yield decode(reply.ok.payload.to_bytes())
                except wire.Reject as r:
                    self.reject(str(r))

    def collect_cmds(self, run):
        """Ask the tracker for the commands it applied that the record misses (lost on the way here)."""
        rec = self.recorder
        rows = (~rec.have_cmd).any(axis=1).nonzero()[0]
        if rows.size == 0:
            return
        m, frames = rec.sc.m, rec.sc.frames
        got = 0
        decode = lambda b: wire.decode_cmd_any(b, run, m, frames)  # noqa: E731
        for i, k, v, w, p, x, _ts in self._history(run, int(rows[0]), int(rows[-1]), "cmd", decode):
            if rec.on_cmd(i, k, v, w, p, x) is None:
                got += 1
        self.recovered_cmds += got
        if got:
            self.events.append({"wall_s": None, "event": f"{got} command(s) missed on the wire were collected "
                                                         "from the tracker"})

    def _summary(self, sc, needed, done, error, wall, total):
        agent_stats = {w[1]: self.replies.get(w, {}).get("stats", {}) for w in needed if w[0] == "agent"}
        for why, n in self.inbox.take_dropped().items():
            self.rejected[why] = self.rejected.get(why, 0) + n
        rejected = dict(self.rejected)
        by_who = {"supervisor": dict(self.rejected)}
        for w in needed:
            got = (self.replies.get(w, {}).get("stats") if w[0] == "agent" else done) or {}
            counts = got.get("rejected") or {}
            by_who[f"{w[0]} {w[1]}"] = counts
            for why, n in counts.items():
                rejected[why] = rejected.get(why, 0) + n
        processes = [{k: self.replies[w]["ready"].get(k) for k in ("role", "id", "pid", "host")}
                     for w in needed if "ready" in self.replies.get(w, {})]
        processes.append(node.identity("supervisor", 0))
        lat_err = [x for s in agent_stats.values() for x in s.get("lat_err_ms", [])]
        self.events += watchdog_events(done)
        self.recorder.count_agents(agent_stats)
        out = self.recorder.summary(
            mode=sc.cfg["experiment"]["mode"],
            run_id=self.run,
            error=error,
            latency_ms={"pose_to_command": percentiles(done.get("lat_cmd_ms")),
                        "error_delivery": percentiles(lat_err)},
            rejected_messages=int(sum(rejected.values())),
            rejected_by_reason=rejected,
            rejected_by_process=by_who,
            commands_not_as_applied=self.recorder.cmd_not_applied,
            tracker={k: done.get(k) for k in ("frames_done", "late_frames", "missing_cmds", "watchdog_stops",
                                               "perturbations_applied", "loop_wall_s") if k in done},
            events=self.events,
            processes=processes,
            wall_time_s=wall,
            total_time_s=total,
            frames_per_s=sc.frames / wall if wall and not error else None,
            truth=("none: arena.source = \"ros2\", the poses are the robots' own localization"
                   if not self.recorder.truth else "simulated lab"),
            bridge=done.get("bridge") if not self.recorder.truth else None,
            reliability={"recovered_truth_frames": self.recovered_truth,
                         "recovered_commands": self.recovered_cmds,
                         "duplicates_dropped": self.duplicates + int(done.get("duplicates") or 0)
                         + sum(int(s.get("duplicates") or 0) for s in agent_stats.values()),
                         "resent_frames": done.get("resent_frames"),
                         "late_commands": int(done.get("late_commands") or 0),
                         "rejoined": sorted(i for i, s in agent_stats.items() if s.get("rejoined"))},
        )
        out = health.null_empty(out, self.recorder.have_cmd)
        out["degraded"] = health.degraded(out, self.recorder.have_truth if self.recorder.truth else None)
        out["complete"] = bool(out["complete"]) and not out["degraded"]
        return out


def watchdog_events(done):
    """The tracker's watchdog stops and restarts (realtime) as summary events, in experiment time."""
    out = []
    for e in done.get("watchdog_events") or []:
        try:
            t, robot, what = float(e["t"]), int(e["robot"]), e["event"]
        except (KeyError, TypeError, ValueError):
            continue
        text = ("stopped by the watchdog (no fresh command)" if what == "stopped"
                else "moving again (commands resumed)" if what == "moving" else None)
        if text:
            out.append({"wall_s": None, "t": t, "event": f"robot {robot} {text} at t = {t:.2f} s"})
    return out


def main(args):
    raw = config.read_raw(args.config)
    if "sweep" in raw:
        base, specs = sweep.load_sweep(args.config)
        cfgs = [base] + [s.cfg for s in specs]
    else:
        cfg = config.resolve(raw)
        cfgs = [cfg]
    fleet = _override_fleet(cfgs, getattr(args, "fleet", None))
    results.prepare_out(args.out)
    session = node.open_session(connect=args.connect, keys=getattr(args, "keys", None), name="supervisor")
    sup = None
    try:
        sup = Supervisor(session, fleet)
        try:
            sup.claim()
        except FleetBusy as exc:
            print(f"formation supervisor: error: {exc}", file=sys.stderr)
            return 1
        sup.inbox.on_signals()
        sup.mcap = args.mcap
        if args.foxglove:
            from formation import live
            sup.live = live.LiveView(args.foxglove)
            sup.log(f"Foxglove live view on {sup.live.url} (Foxglove: open connection, Foxglove WebSocket)")
        if "sweep" not in raw:
            sup.log(f"run {cfg['experiment']['name']!r}: {scenario.frame_count(cfg)} frames, "
                    f"{cfg['trajectory']['robots']} robots, {cfg['experiment']['mode']}")
            summary = sup.run_config(cfg, args.out, wait_alive=args.wait)
            report.print_indicators(summary)
            report.print_run_facts(summary)
            if summary["error"]:
                print(f"formation supervisor: run failed: {summary['error']}", file=sys.stderr)
                return 1
            return 0
        return run_sweep_specs(sup, specs, args.out, args.wait)
    except RunFailed as exc:
        print(f"formation supervisor: error: {exc}", file=sys.stderr)
        return 1
    finally:
        if sup is not None:
            sup.close()
        session.close()


def _override_fleet(cfgs, fleet):
    """The run's fleet: ``--fleet`` (FORMATION_FLEET) if given, written into every config, else the config's."""
    if fleet:
        try:
            config.resolve({"experiment": {"fleet": fleet}})
        except config.ConfigError as exc:
            raise config.ConfigError(f"--fleet: {str(exc).split(': ', 1)[1]}") from None
        for c in cfgs:
            c["experiment"]["fleet"] = fleet
    return cfgs[0]["experiment"]["fleet"]


def run_sweep_specs(sup, specs, out_dir, wait):
    """Every spec of a sweep on the live system, then the sweep's rows, outputs and table."""
    rows, dirs = [], sweep.run_dirs(out_dir, specs)
    bar = report.ProgressBar(len(specs))
    failed = 0
    for n, (spec, d) in enumerate(zip(specs, dirs)):
        summary = sup.run_config(spec.cfg, d, wait_alive=wait)
        if summary["error"]:
            failed += 1
            sup.log(f"run {spec.name} failed: {summary['error']}")
        rows.append(sweep_rows.row(spec, summary))
        bar.update(n + 1, spec.name)
    bar.close()
    sweep_rows.write_outputs(out_dir, rows, dirs)
    print(report.format_table(rows))
    return 1 if failed else 0
