"""The supervisor process: runs experiments on the distributed system.

Inputs:  ``stats/**`` (ready, perturb-ack, done, stats), ``alive/**`` (liveliness),
         ``truth``, ``robot/*/cmd`` (the record).
Outputs: ``run`` (prepare / start / end / abort), ``perturb``; queryable ``config``.

One run: wait until the tracker and agents 1..m are alive; prepare (the
resolved config travels in the message) until all are ready; hand the tracker
the perturbations; start; record; end; collect every agent's counters; write
``summary.json``, the record and the figures. The participants stay up for the
next run.
"""
from __future__ import annotations

import os
import sys
import time
import uuid

from formation import node, results, scenario, topology, wire

from .recorder import Recorder, percentiles

WAIT_ALIVE = float(os.environ.get("FORMATION_WAIT_ALIVE", "60"))   # s for participants to show up
PREPARE_TIMEOUT = 20.0       # s for every participant to acknowledge a run
IDLE_TIMEOUT = 20.0          # s without progress before a lockstep run is declared dead
RESEND = 0.5                 # s between repeats of an unacknowledged control message
STATS_TIMEOUT = 5.0          # s to collect the agents' counters after a run


class RunFailed(RuntimeError):
    pass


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
        self.subs = [self.inbox.subscribe(session, f"{root}/stats/**", "stats"),
                     self.inbox.subscribe(session, wire.truth_key(fleet), "truth"),
                     self.inbox.subscribe(session, f"{root}/robot/*/cmd", "cmd"),
                     self.inbox.watch_liveliness(session, f"{root}/alive/**", "alive")]
        self.queryable = session.declare_queryable(wire.config_key(fleet), self._serve_config)
        self.t_run = None
        self.mcap = False                    # --mcap: run.mcap next to each record
        self.live = None                     # --foxglove: a formation.live.LiveView

    def close(self):
        node.close_quietly(*self.subs, self.queryable, self.run_pub, self.perturb_pub)
        if self.live is not None:
            self.live.close()

    def _serve_config(self, query):
        cur = self.current
        query.reply(wire.config_key(self.fleet), wire.pack({"r": cur[0] if cur else "", "cfg": cur[1] if cur else None}))

    def reject(self, why):
        self.rejected[why] = self.rejected.get(why, 0) + 1

    # ------------------------------------------------------------ events
    def pump(self, timeout):
        """Handle one event (or none within timeout); returns the event tag."""
        ev = self.inbox.get(timeout)
        if ev is None:
            return None
        tag, key, payload = ev
        if tag == "signal":
            raise KeyboardInterrupt
        if tag == "alive":
            who = tuple(key.split("/")[-2:])
            ident = (who[0], int(who[1])) if who[1].isdigit() else who
            t = None if self.t_run is None else round(time.perf_counter() - self.t_run, 3)
            if payload:
                self.alive.add(ident)
            else:
                self.alive.discard(ident)
                if self.run is not None:
                    self.events.append({"wall_s": t, "event": f"{ident[0]} {ident[1]} lost (liveliness token gone)"})
            return "alive"
        if self.run is None:
            return tag
        if tag == "stats":
            try:
                msg = wire.decode_control(payload)
            except wire.Reject as r:
                self.reject(str(r))
                return tag
            if msg["r"] != self.run:
                return tag
            who = (msg.get("role"), msg.get("id"))
            msg["_t"] = time.perf_counter()
            self.replies.setdefault(who, {})[msg.get("op")] = msg
        elif tag == "truth":
            try:
                k, q, z, ok, _ts, c, ca = wire.decode_truth(payload, self.run, self.recorder.sc.m)
            except wire.Reject as r:
                self.reject(str(r))
                return tag
            rec = self.recorder
            why = rec.on_truth(k, q, z, ok, c, ca)
            if why:
                self.reject(why)
            if why != "stale" and self.live is not None:
                self.live.on_truth(rec.rec, k, self.events)
                for i in range(rec.sc.m):            # commands that came before their frame's truth
                    if rec.have_cmd[k, i]:
                        self.live.on_cmd(rec.rec, i, k)
        elif tag == "cmd":
            try:
                i, k, v, w, p, x, _ts = wire.decode_cmd_on(key, payload, self.run, self.recorder.sc.m)
            except wire.Reject as r:
                self.reject(str(r))
                return tag
            why = self.recorder.on_cmd(i, k, v, w, p, x)
            if why:
                self.reject(why)
            if why != "stale" and self.live is not None:
                self.live.on_cmd(self.recorder.rec, i, k)
        return tag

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
                and "error" in r and now - r["error"]["_t"] >= settle]

    def _check_errors(self, needed):
        bad = self._refusals(needed)
        if bad:
            raise RunFailed("; ".join(str(b) for b in bad))

    # ------------------------------------------------------------ one run
    def _handshake(self, run, cfg, needed):
        """Prepare (until every participant is ready), then hand the tracker the perturbations."""
        prepare = wire.pack({"r": run, "op": "prepare", "cfg": cfg})
        self._wait(lambda: not self._missing(needed, "ready") or self._refusals(needed, 3 * RESEND),
                   PREPARE_TIMEOUT, lambda: "ready from " + self._names(self._missing(needed, "ready")),
                   resend=lambda: self.run_pub.put(prepare))
        self._check_errors(needed)
        seq = uuid.uuid4().hex[:6]          # the tracker answers each perturb message by its seq
        perturb = wire.pack({"r": run, "op": "perturb", "seq": seq, "list": cfg["perturbation"]})
        self._wait(lambda: self._perturb_answer(seq) is not None, PREPARE_TIMEOUT,
                   lambda: "the tracker to take the perturbations", resend=lambda: self.perturb_pub.put(perturb))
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
        needed = [("tracker", 0)] + [("agent", i) for i in range(1, m + 1)]
        absent = lambda: (self._names([w for w in needed if w not in self.alive])  # noqa: E731
                          + f" (alive on fleet {self.fleet!r} through the same router?)")
        self._wait(lambda: all(w in self.alive for w in needed), wait_alive, absent)

        run = uuid.uuid4().hex[:8]
        self.run, self.current, self.replies, self.rejected, self.events = run, (run, cfg), {}, {}, []
        self.recorder = Recorder(sc)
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
            self.run_pub.put(wire.pack({"r": run, "op": "start"}))
            tracker_done = self._record(sc, needed, realtime)
            if tracker_done.get("error"):
                error = tracker_done["error"]
        except RunFailed as exc:
            error = str(exc)
            self.run_pub.put(wire.pack({"r": run, "op": "abort", "why": error}))
        except KeyboardInterrupt:
            interrupted = True
            error = "interrupted: the supervisor was stopped by a signal"
            self.run_pub.put(wire.pack({"r": run, "op": "abort", "why": error}))
        wall = time.perf_counter() - self.t_run if self.t_run else None

        # end of run: collect every agent's counters (what is there within the timeout)
        self.run_pub.put(wire.pack({"r": run, "op": "end"}))
        agents = [w for w in needed if w[0] == "agent"]
        try:
            self._wait(lambda: not self._missing([a for a in agents if a in self.alive], "stats"),
                       1.0 if interrupted else STATS_TIMEOUT,
                       lambda: "counters from " + self._names(self._missing(agents, "stats")))
        except (RunFailed, KeyboardInterrupt) as exc:
            self.events.append({"wall_s": None, "event": str(exc) or "interrupted"})
        summary = self._summary(sc, needed, tracker_done, error, wall, time.perf_counter() - t_wall)
        results.write_all(out_dir, self.recorder.rec, summary, mcap=self.mcap)   # whatever happened, keep the record
        if self.live is not None:
            self.live.end(summary)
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
        tracker = self.replies.setdefault(("tracker", 0), {})
        while "done" not in tracker:
            self.pump(0.2)
            now = time.perf_counter()
            if now < t_check:
                continue
            t_check = now + 0.2                    # the checks below, five times a second
            if now > t_end:
                raise RunFailed("the tracker did not finish the realtime run in time")
            lost = [w for w in needed if w not in self.alive]
            if lost and not realtime:
                raise RunFailed(f"{self._names(lost)} lost during a lockstep run (liveliness token gone)")
            n = int(rec.have_truth.sum())
            if now >= t_say:
                self.log(f"frame {n}/{sc.frames} ({100.0 * n / sc.frames:.0f}%)")
                t_say = now + 2.0
            if n != last_progress[1]:
                last_progress = (now, n)
            elif now - last_progress[0] > IDLE_TIMEOUT:
                raise RunFailed(f"no progress for {IDLE_TIMEOUT:g} s at frame {n}")
        done = tracker["done"]
        # drain what is still in flight
        t_drain = time.perf_counter() + (0.5 if realtime else 5.0)
        while time.perf_counter() < t_drain and not rec.complete():
            self.pump(0.05)
        t_quiet = time.perf_counter() + 0.05
        while time.perf_counter() < t_quiet:
            if self.pump(0.02) is None:
                break
        return done

    def _summary(self, sc, needed, done, error, wall, total):
        agent_stats = {w[1]: self.replies.get(w, {}).get("stats", {}) for w in needed if w[0] == "agent"}
        rejected = dict(self.rejected)
        by_who = {"supervisor": dict(self.rejected)}
        for w in needed:
            got = (self.replies.get(w, {}).get("stats") if w[0] == "agent" else done) or {}
            counts = got.get("rejected") or {}
            by_who[f"{w[0]} {w[1]}"] = counts
            for why, n in counts.items():
                rejected[why] = rejected.get(why, 0) + n
        processes = [{k: self.replies[w]["ready"][k] for k in ("role", "id", "pid", "host")}
                     for w in needed if "ready" in self.replies.get(w, {})]
        processes.append(node.identity("supervisor", 0))
        lat_err = [x for s in agent_stats.values() for x in s.get("lat_err_ms", [])]
        ind = self.recorder.indicators()
        out = dict(ind)
        out.update({
            "frames": int(self.recorder.have_truth.sum()),
            "frames_planned": sc.frames,
            "robots": sc.m,
            "frame_period": sc.dt,
            "mode": sc.cfg["experiment"]["mode"],
            "run_id": self.run,
            "error": error,
            "topology": {"label": scenario.topology_label(sc.cfg), "edges": topology.edges(sc.A)},
            "bandwidth": self.recorder.bandwidth(agent_stats),
            "published_fraction": self.recorder.published_fraction(agent_stats),
            "latency_ms": {"pose_to_command": percentiles(done.get("lat_cmd_ms")),
                           "error_delivery": percentiles(lat_err)},
            "rejected_messages": int(sum(rejected.values())),
            "rejected_by_reason": rejected,
            "rejected_by_process": by_who,
            "lost_messages": int(sum(s.get("lost", 0) for s in agent_stats.values())),
            "commands_not_as_applied": self.recorder.cmd_not_applied,
            "tracker": {k: done.get(k) for k in ("frames_done", "late_frames", "missing_cmds", "watchdog_stops",
                                                  "perturbations_applied", "loop_wall_s") if k in done},
            "events": self.events,
            "processes": processes,
            "wall_time_s": wall,
            "total_time_s": total,
            "frames_per_s": sc.frames / wall if wall and not error else None,
            "config": sc.cfg,
        })
        return results.finish_summary(out)


def main(args):
    from formation import config as config_mod
    from formation.cli import print_indicators

    raw = config_mod.read_raw(args.config)
    if "sweep" in raw:
        from formation import sweep
        base, specs = sweep.load_sweep(args.config)
        cfgs = [base] + [s.cfg for s in specs]
    else:
        cfg = config_mod.resolve(raw)
        cfgs = [cfg]
    fleet = _override_fleet(cfgs, getattr(args, "fleet", None))
    results.prepare_out(args.out)
    session = node.open_session(connect=args.connect, keys=getattr(args, "keys", None), name="supervisor")
    sup = None
    try:
        sup = Supervisor(session, fleet)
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
            print_indicators(summary)
            _print_run_facts(summary)
            if summary["error"]:
                print(f"formation supervisor: run failed: {summary['error']}", file=sys.stderr)
                return 1
            return 0
        return run_sweep_specs(sup, base, specs, args.out, args.wait)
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
        from formation import config as config_mod
        try:
            config_mod.resolve({"experiment": {"fleet": fleet}})
        except config_mod.ConfigError as exc:
            raise config_mod.ConfigError(f"--fleet: {str(exc).split(': ', 1)[1]}") from None
        for c in cfgs:
            c["experiment"]["fleet"] = fleet
    return cfgs[0]["experiment"]["fleet"]


def _print_run_facts(summary):
    lat = summary["latency_ms"]
    fps = summary.get("frames_per_s")
    wall = summary["wall_time_s"]
    print((f"wall {wall:.2f} s" if wall is not None else "not started") + (f", {fps:.0f} frames/s" if fps else "")
          + f", rejected {summary['rejected_messages']} message(s)")
    for name in ("pose_to_command", "error_delivery"):
        p = lat.get(name)
        if p:
            print(f"latency {name.replace('_', ' ')}: p50 {p['p50']:.2f} ms, p90 {p['p90']:.2f} ms, "
                  f"p99 {p['p99']:.2f} ms, max {p['max']:.2f} ms (n={p['n']})")
    for ev in summary.get("events") or []:
        print(f"event: {ev['event']}")


def run_sweep_specs(sup, base, specs, out_dir, wait):
    from formation import sweep
    rows, dirs = [], []
    bar = sweep.ProgressBar(len(specs))
    failed = 0
    for n, spec in enumerate(specs):
        d = os.path.join(out_dir, "runs", spec.name)
        summary = sup.run_config(spec.cfg, d, wait_alive=wait)
        if summary["error"]:
            failed += 1
            sup.log(f"run {spec.name} failed: {summary['error']}")
        rows.append(sweep.row(spec, summary))
        dirs.append(d)
        bar.update(n + 1, spec.name)
    bar.close()
    sweep.write_outputs(out_dir, rows, dirs)
    print(sweep.format_table(rows))
    return 1 if failed else 0

