"""What the supervisor records during a run, and the summary it makes of it (no I/O).

Truth messages fill the true poses and the commands the tracker applied;
each agent's command message fills the pose it used and its published xi_i(k)
(and the command, until the tracker's word for that frame arrives: where the
two differ the tracker's stands, and the difference is counted). References come from the
scenario. Missing entries (a lost robot in realtime) stay NaN and are left out
of the indicators, which are then computed over the frames present and marked
incomplete.
"""
from __future__ import annotations

import warnings

import numpy as np

from formation import indicators, results
from formation.scenario import Scenario
from formation.simulation import Record


def percentiles(samples) -> dict | None:
    if not samples:
        return None
    a = np.asarray(samples, dtype=float)
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {"n": int(a.size), "p50": float(p50), "p90": float(p90), "p99": float(p99),
            "max": float(a.max()), "mean": float(a.mean())}


class Recorder:
    def __init__(self, sc: Scenario):
        self.sc = sc
        l, m = sc.frames, sc.m
        self.rec = Record.empty(l, m)
        self.rec.t[:] = np.arange(l) * sc.dt
        for k in range(l):
            self.rec.ref[k] = sc.reference.at(k * sc.dt)[0]
        self.have_truth = np.zeros(l, bool)
        self.have_cmd = np.zeros((l, m), bool)
        self.have_applied = np.zeros((l, m), bool)
        self.cmd_not_applied = 0            # command messages that differ from what the tracker applied

    def on_truth(self, k, q, z, ok, cmd=None, applied=None):
        """Frame k's poses, and ``cmd`` (2m list) where ``applied`` (m list): what the bodies got."""
        if k >= self.sc.frames or self.have_truth[k]:
            return "stale"
        m = self.sc.m
        r = self.rec
        r.pose_true[k] = np.asarray(q, dtype=float).reshape(m, 3)
        r.valid[k] = ok
        self.have_truth[k] = True
        if cmd is None:
            return None
        c = np.asarray(cmd, dtype=float).reshape(m, 2)
        a = np.asarray(applied, dtype=bool)
        differ = a & self.have_cmd[k] & np.any(r.cmd[k] != c, axis=1)
        r.cmd[k, a] = c[a]
        r.zeta[k, a] = c[a, 0]
        self.have_applied[k] = a
        if differ.any():
            self.cmd_not_applied += int(differ.sum())
            return "cmd not as applied"
        return None

    def on_cmd(self, i, k, v, w, p, x):
        if k >= self.sc.frames or self.have_cmd[k, i]:
            return "stale"
        r = self.rec
        why = None
        if not self.have_applied[k, i]:
            r.cmd[k, i] = (v, w)
            r.zeta[k, i] = v
        elif r.cmd[k, i, 0] != v or r.cmd[k, i, 1] != w:
            self.cmd_not_applied += 1
            why = "cmd not as applied"
        r.pose_meas[k, i] = p
        r.xi[k, i] = x
        self.have_cmd[k, i] = True
        return why

    def complete(self) -> bool:
        return bool(self.have_truth.all() and self.have_cmd.all())

    def indicators(self) -> dict:
        """P_ind, P_form, P_total over the frames present (all l frames when complete)."""
        r, sc = self.rec, self.sc
        e = sc.cfg["experiment"]
        if self.have_cmd.all():
            pind, per_robot = indicators.p_ind(r.xi)
            pform, per_pair = indicators.p_form(r.ref, r.pose_meas[:, :, :2])
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)      # robots with no frame at all
                per_robot = np.sqrt(np.nanmean(np.sum(r.xi ** 2, axis=2), axis=0))
            rows = self.have_cmd.all(axis=1)
            if rows.any():
                _, per_pair = indicators.p_form(r.ref[rows], r.pose_meas[rows][:, :, :2])
            else:
                per_pair = np.full(sc.m * (sc.m - 1) // 2, np.nan)
            pind, pform = float(np.nansum(per_robot)), float(np.nansum(per_pair))
        return {"P_ind": pind, "P_form": pform,
                "P_total": indicators.p_total(pind, pform, e["mu_ind"], e["mu_form"]),
                "per_robot": [float(x) for x in per_robot],
                "per_pair": results.per_pair_terms(sc.m, per_pair),
                "missing_frames": {str(i + 1): int((~self.have_cmd[:, i]).sum()) for i in range(sc.m)
                                   if not self.have_cmd[:, i].all()},
                "complete": self.complete()}

    def bandwidth(self, agent_stats: dict) -> dict:
        """From the agents' own counters: published by each, delivered per link at the receivers."""
        sc = self.sc
        pub_msgs = sum(s.get("published_msgs", 0) for s in agent_stats.values())
        pub_bytes = sum(s.get("published_bytes", 0) for s in agent_stats.values())
        per_link = {}
        for rid, s in agent_stats.items():
            for j, msgs, nbytes in s.get("links", []):
                per_link[(rid - 1, j - 1)] = (msgs, nbytes)
        msgs = [per_link.get((i, j), (0, 0))[0] for i, j in zip(sc.receivers, sc.senders)]
        nbytes = [per_link.get((i, j), (0, 0))[1] for i, j in zip(sc.receivers, sc.senders)]
        holds = {(rid - 1, j - 1): (n, b) for rid, s in agent_stats.items() for j, n, b in s.get("hold_links", [])}
        hold = (sum(s.get("hold_msgs", 0) for s in agent_stats.values()),
                sum(s.get("hold_bytes", 0) for s in agent_stats.values()),
                [holds.get((i, j), (0, 0))[0] for i, j in zip(sc.receivers, sc.senders)],
                [holds.get((i, j), (0, 0))[1] for i, j in zip(sc.receivers, sc.senders)])
        return results.bandwidth(sc, pub_msgs, pub_bytes, msgs, nbytes, hold)

    def published_fraction(self, agent_stats: dict) -> dict:
        """Frames at which each robot published its error, from the agents' counters (a robot
        without counters counts as publishing nothing), over the run's frames."""
        n = [agent_stats.get(i + 1, {}).get("published_msgs", 0) for i in range(self.sc.m)]
        return results.published_fraction(n, self.sc.frames)
