"""The exact discrete-time loop of DESIGN section 3, in one process.

This is the oracle the distributed runtime is checked against. Frame period
``dt = 1/camera_rate``; at frame k, ``t_k = k dt``:

1. apply perturbations due (first frame with t_k >= t_p); measure ``z(k)``;
2. ``xi(k)`` from ``z(k)``, ``zeta(k)`` and ``r, r', r''`` at t_k;
3. neighbour errors per :mod:`formation.exchange` (by default ``xi_j(k)``);
4. ``w``, ``(v, omega) = (zeta, u2/zeta)``, ``zeta(k+1) = zeta(k) + dt u1``;
5. wheel limits and exact unicycle integration over dt.

A robot missing from a camera frame (dropout) is dead-reckoned by its agent
from its previous pose estimate and its previous command through the same
body model [choice].
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import controller, exchange, unicycle, wire
from .camera import Camera
from .scenario import Scenario


#: a run id of the length the runtime uses, so the reference counts the same payload bytes.
RUN_ID_TEMPLATE = "00000000"


@dataclass
class Record:
    """Per-frame record of a run; leading axis is the frame k = 0..l-1."""

    t: np.ndarray            # (l,) s
    pose_true: np.ndarray    # (l, m, 3) true pose at t_k (after perturbations)
    pose_meas: np.ndarray    # (l, m, 3) pose the agent used (measurement, or estimate on dropout)
    valid: np.ndarray        # (l, m) robot seen by the camera in frame k
    ref: np.ndarray          # (l, m, 2) r_i(t_k)
    xi: np.ndarray           # (l, m, 4) published tracking errors
    cmd: np.ndarray          # (l, m, 2) commanded (v, omega)
    zeta: np.ndarray         # (l, m) compensator state at frame k
    published_msgs: int = 0
    published_bytes: int = 0
    lost_msgs: int = 0                     # error messages lost by the emulated loss
    link_msgs: np.ndarray | None = None    # (E,) error messages delivered per edge
    link_bytes: np.ndarray | None = None   # (E,) payload bytes delivered per edge
    published_frames: np.ndarray | None = None   # (m,) frames at which each robot published its error
    hold_msgs: int = 0                           # hold markers sent (event trigger, lockstep)
    hold_bytes: int = 0
    link_hold_msgs: np.ndarray | None = None     # (E,) hold markers delivered per edge
    link_hold_bytes: np.ndarray | None = None

    @classmethod
    def empty(cls, l, m):
        return cls(t=np.zeros(l), pose_true=np.full((l, m, 3), np.nan), pose_meas=np.full((l, m, 3), np.nan),
                   valid=np.zeros((l, m), bool), ref=np.full((l, m, 2), np.nan),
                   xi=np.full((l, m, 4), np.nan), cmd=np.full((l, m, 2), np.nan),
                   zeta=np.full((l, m), np.nan))

    def arrays(self) -> dict:
        return dict(self.__dict__)


class ErrorExchange:
    """Held neighbour errors per edge, updated by the exchange rules (vectorised over edges)."""

    def __init__(self, scenario: Scenario):
        self.recv, self.send = scenario.receivers, scenario.senders
        c = scenario.comm
        self.n, self.d, self.loss = c["share_every"], c["delay_frames"], c["loss"]
        self.seed = scenario.seed
        self.held = np.zeros((len(self.recv), 4))
        self.has = np.zeros(len(self.recv), bool)
        self.history = {}
        self.last = -1
        self.run_id = RUN_ID_TEMPLATE
        self.published_msgs = 0
        self.published_bytes = 0
        self.lost_msgs = 0
        self.link_msgs = np.zeros(len(self.recv), np.int64)
        self.link_bytes = np.zeros(len(self.recv), np.int64)
        self.sharing = exchange.Sharing(c, scenario.dt, scenario.m)
        self.holds = self.sharing.holds(scenario.cfg["experiment"]["mode"] == "lockstep")
        self.hold_msgs = 0
        self.hold_bytes = 0
        self.link_hold_msgs = np.zeros(len(self.recv), np.int64)
        self.link_hold_bytes = np.zeros(len(self.recv), np.int64)

    def update(self, k, xi):
        """Record xi(k) as published, take in what is wanted at frame k; returns ``(held, has)``."""
        pub = self.sharing.decide(k, xi)
        n_pub = int(pub.sum())
        if n_pub:
            self.history[k] = (xi, pub)
            self.published_msgs += n_pub
            self.published_bytes += n_pub * wire.error_size(self.run_id, k)
        if self.holds and n_pub < len(pub):
            self.history.setdefault(k, (xi, pub))
            self.hold_msgs += len(pub) - n_pub
            self.hold_bytes += (len(pub) - n_pub) * wire.hold_size(self.run_id, k)
        s = exchange.wanted_frame(k, self.n, self.d)
        if s >= 0 and s != self.last and s in self.history:
            self.last = s
            sent, sent_pub = self.history[s]
            dropped = exchange.lost(self.seed, self.recv, self.send, s, self.loss)
            arrive = sent_pub[self.send] & ~dropped
            self.held[arrive] = sent[self.send[arrive]]
            self.has |= arrive
            self.lost_msgs += int((sent_pub[self.send] & dropped).sum())
            self.link_msgs += arrive
            self.link_bytes += arrive * wire.error_size(self.run_id, s)
            if self.holds:
                marked = ~sent_pub[self.send]
                self.link_hold_msgs += marked
                self.link_hold_bytes += marked * wire.hold_size(self.run_id, s)
            for old in [f for f in self.history if f < s]:
                del self.history[old]
        return self.held, self.has


def simulate(sc: Scenario, progress=None) -> Record:
    """Run the loop for ``sc.frames`` frames; ``progress(k, l)`` is called now and then."""
    m, dt, l = sc.m, sc.dt, sc.frames
    a = sc.cfg["arena"]
    wmax, axle = sc.limits
    cam = Camera(m, a["noise_position"], a["noise_heading"], a["dropout"], sc.latency_frames, sc.seed)
    ex = ErrorExchange(sc)
    rec = Record.empty(l, m)
    q = sc.pose0.copy()
    _, rd0, _ = sc.reference.at(0.0)
    zeta = controller.initial_zeta(rd0)
    est = None
    v = np.zeros(m)
    w = np.zeros(m)
    due = sorted(sc.perturbations, key=lambda p: p.frame)
    di = 0
    tick = time.monotonic()
    for k in range(l):
        t = k * dt
        while di < len(due) and due[di].frame <= k:
            p = due[di]
            q[p.robot] = p.apply(q[p.robot])
            di += 1
        z, ok = cam.measure(k, q)
        if est is not None and not ok.all():
            guess, _, _ = unicycle.step(est, v, w, dt, wmax, axle)
            z = np.where(ok[:, None], z, guess)
        est = z
        r, rd, rdd = sc.reference.at(t)
        xi = controller.tracking_error(z, zeta, r, rd)
        held, has = ex.update(k, xi)
        csum = controller.fleet_coupling(xi, sc.receivers, sc.senders, mask=has, neighbour_xi=held)
        u = controller.coupled_input(xi, csum, rdd, sc.gains)
        v, w, zeta_next = controller.compensator(u, z[:, 2], zeta, dt)
        rec.t[k] = t
        rec.pose_true[k] = q
        rec.pose_meas[k] = z
        rec.valid[k] = ok
        rec.ref[k] = r
        rec.xi[k] = xi
        rec.cmd[k, :, 0] = v
        rec.cmd[k, :, 1] = w
        rec.zeta[k] = zeta
        q, _, _ = unicycle.step(q, v, w, dt, wmax, axle)
        zeta = zeta_next
        if progress is not None and time.monotonic() - tick > 1.0:
            tick = time.monotonic()
            progress(k, l)
    rec.published_msgs, rec.published_bytes = ex.published_msgs, ex.published_bytes
    rec.link_msgs, rec.link_bytes = ex.link_msgs, ex.link_bytes
    rec.lost_msgs = ex.lost_msgs
    rec.published_frames = ex.sharing.published.copy()
    rec.hold_msgs, rec.hold_bytes = ex.hold_msgs, ex.hold_bytes
    rec.link_hold_msgs, rec.link_hold_bytes = ex.link_hold_msgs, ex.link_hold_bytes
    return rec
