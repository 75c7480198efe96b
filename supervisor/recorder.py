"""What the supervisor records during a run, and the summary it makes of it (no I/O).

Truth messages fill the true poses and the commands the tracker applied;
each agent's command message fills the pose it used and its published xi_i(k)
(and the command, until the tracker's word for that frame arrives: where the
two differ the tracker's stands, and the difference is counted). References come from the
scenario. Missing entries (a lost robot in realtime) stay NaN and are left out
of the indicators, which are then computed over the frames present and marked
incomplete. ``formation reference`` records through the same object, all robots
at once.
"""
from __future__ import annotations

import numpy as np

from formation import results
from formation.record import Record
from formation.scenario import Scenario


def percentiles(samples) -> dict | None:
    if not samples:
        return None
    a = np.asarray(samples, dtype=float)
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {"n": int(a.size), "p50": float(p50), "p90": float(p90), "p99": float(p99),
            "max": float(a.max()), "mean": float(a.mean())}


class Recorder:
    """The :class:`~formation.record.Record` of one run, filled as truth and commands arrive."""

    def __init__(self, sc: Scenario, rec: Record | None = None):
        """``rec``: the record to fill, of ``sc.frames`` frames and ``sc.m`` robots, its ``t`` and
        ``ref`` written here (``formation reference`` hands one that a thread fills ahead of its loop,
        :class:`formation.record.FillAhead`); None: :meth:`Record.empty`."""
        self.sc = sc
        #: with arena.source = "ros2" there is no truth: pose_true stays NaN, frames count by command
        self.truth = sc.cfg["arena"]["source"] == "sim"
        l, m = sc.frames, sc.m
        if rec is not None and rec.valid.shape != (l, m):
            raise ValueError(f"recorder: a record of {rec.valid.shape} frames x robots, the run has {(l, m)}")
        self.rec = Record.empty(l, m) if rec is None else rec
        self.rec.t[:] = np.arange(l) * sc.dt
        sc.reference.positions([k * sc.dt for k in range(l)], out=self.rec.ref)
        self.have_truth = np.zeros(l, bool)
        self.have_cmd = np.zeros((l, m), bool)
        self.have_applied = np.zeros((l, m), bool)
        self.cmd_not_applied = 0            # command messages that differ from what the tracker applied

    def on_truth(self, k, q, z, ok, cmd=None, applied=None):
        """Frame k's true poses ``q`` (``(m, 3)`` or 3m numbers) and camera validity ``ok``, and ``cmd``
        (2m list) where ``applied`` (m list): what the bodies got."""
        if k >= self.sc.frames:
            return "stale"
        if self.have_truth[k]:
            return "duplicate"
        m = self.sc.m
        r = self.rec
        r.pose_true[k] = np.asarray(q, dtype=float).reshape(m, 3)
        r.valid[k] = ok
        self.have_truth[k] = True
        if cmd is None:
            return None
        c = np.asarray(cmd, dtype=float).reshape(m, 2)
        a = np.asarray(applied, dtype=bool)
        had = self.have_cmd[k]
        differ = None
        # robots whose command message came first and differs from what was applied; the per-robot
        # arrays only when the row differs at all (equal as lists: every element equal)
        if had.any() and r.cmd[k].ravel().tolist() != c.ravel().tolist():
            differ = a & had & np.any(r.cmd[k] != c, axis=1)
        if a.all():
            r.cmd[k] = c
            r.zeta[k] = c[:, 0]
        else:
            r.cmd[k, a] = c[a]
            r.zeta[k, a] = c[a, 0]
        self.have_applied[k] = a
        if differ is not None and differ.any():
            self.cmd_not_applied += int(differ.sum())
            return "cmd not as applied"
        return None

    def on_cmd(self, i, k, v, omega, p, x):
        """Command ``(v, omega)`` of frame k, with the pose used and xi(k), of robot i (0-based) or,
        with arrays, of the robots ``i`` (a slice: the reference, which records no applied command)."""
        if k >= self.sc.frames:
            return "stale"
        one = type(i) is int                    # one robot: plain element checks (per message, the supervisor)
        if self.have_cmd[k, i] if one else self.have_cmd[k, i].any():
            return "duplicate"
        r = self.rec
        why = None
        if not (self.have_applied[k, i] if one else self.have_applied[k, i].any()):
            r.cmd[k, i, 0] = v
            r.cmd[k, i, 1] = omega
            r.zeta[k, i] = v                    # v = zeta (the compensator's state at frame k)
        elif r.cmd[k, i, 0] != v or r.cmd[k, i, 1] != omega:
            self.cmd_not_applied += 1
            why = "cmd not as applied"
        r.pose_meas[k, i] = p
        r.xi[k, i] = x
        self.have_cmd[k, i] = True
        return why

    def complete(self) -> bool:
        return bool((self.have_truth.all() or not self.truth) and self.have_cmd.all())

    def frames_seen(self) -> int:
        """Frames recorded so far (for progress): by truth, or by any command when there is none."""
        return int(self.have_truth.sum() if self.truth else self.have_cmd.any(axis=1).sum())

    def count_exchange(self, published_msgs, published_bytes, link_msgs, link_bytes, published_frames,
                       holds=(0, 0, None, None), lost_msgs=0):
        """The error exchange's counters: published in all, delivered per edge (``(E,)``), the frames
        each robot published at (``(m,)``), ``holds`` = (sent msgs, sent bytes, delivered msgs
        (E,), delivered bytes (E,)) of the event trigger's hold markers, and the messages the
        emulated loss dropped."""
        r, E = self.rec, len(self.sc.receivers)
        r.published_msgs, r.published_bytes = int(published_msgs), int(published_bytes)
        r.lost_msgs = int(lost_msgs)
        r.link_msgs, r.link_bytes = np.asarray(link_msgs, np.int64), np.asarray(link_bytes, np.int64)
        r.published_frames = np.asarray(published_frames, np.int64)
        h_msgs, h_bytes, h_link_msgs, h_link_bytes = holds
        r.hold_msgs, r.hold_bytes = int(h_msgs), int(h_bytes)
        r.link_hold_msgs = np.zeros(E, np.int64) if h_link_msgs is None else np.asarray(h_link_msgs, np.int64)
        r.link_hold_bytes = np.zeros(E, np.int64) if h_link_bytes is None else np.asarray(h_link_bytes, np.int64)

    def count_agents(self, agent_stats: dict):
        """:meth:`count_exchange` from the agents' own counters (``{robot id: stats message}``)."""
        sc = self.sc
        per_link = {}
        for rid, s in agent_stats.items():
            for j, msgs, nbytes in s.get("links", []):
                per_link[(rid - 1, j - 1)] = (msgs, nbytes)
        got = [per_link.get((i, j), (0, 0)) for i, j in zip(sc.receivers, sc.senders)]
        holds = {(rid - 1, j - 1): (n, b) for rid, s in agent_stats.items() for j, n, b in s.get("hold_links", [])}
        held = [holds.get((i, j), (0, 0)) for i, j in zip(sc.receivers, sc.senders)]
        # a robot without counters counts as publishing nothing
        frames = [agent_stats.get(i + 1, {}).get("published_msgs", 0) for i in range(sc.m)]
        self.count_exchange(sum(s.get("published_msgs", 0) for s in agent_stats.values()),
                            sum(s.get("published_bytes", 0) for s in agent_stats.values()),
                            [g[0] for g in got], [g[1] for g in got], frames,
                            (sum(s.get("hold_msgs", 0) for s in agent_stats.values()),
                             sum(s.get("hold_bytes", 0) for s in agent_stats.values()),
                             [h[0] for h in held], [h[1] for h in held]),
                            sum(s.get("lost", 0) for s in agent_stats.values()))

    def summary(self, **extra) -> dict:
        """:func:`formation.results.summarize` of what was recorded (``extra`` added as given):
        ``frames`` is the frames recorded (:meth:`frames_seen`), ``frames_planned`` l."""
        extra.setdefault("frames", self.frames_seen())
        return results.summarize(self.rec, self.sc, present=self.have_cmd, complete=self.complete(), **extra)
