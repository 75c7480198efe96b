"""``--foxglove [HOST:]PORT``: the running experiment, live, over the Foxglove WebSocket protocol.

The supervisor feeds a :class:`LiveView` from its event loop: each true-pose frame and each
command it records is also sent on the channels of :mod:`formation.foxglove_view` (the same
topics and schemas as ``run.mcap``). Log times are the wall clock at the run's start plus
experiment time, ``t0 + t_k`` (ns), so the live timeline moves forward across the runs of a
sweep. A lockstep run produces frames faster than anyone can watch, so at most ``LIVE_RATE``
frames per wall-clock second are sent (a realtime run at 30 Hz: every frame); ``/links`` and
``/indicators`` once per second of experiment time; ``/events`` when they happen.

Nothing is built while no client is subscribed to a channel (``has_sinks``), and the record
never depends on this module: it only reads the :class:`formation.simulation.Record`.
Imported only when ``--foxglove`` is given.
"""
from __future__ import annotations

import time

import foxglove
import numpy as np

from . import foxglove_view as fv
from .config import ConfigError

LIVE_RATE = 60.0       # frames per wall-clock second, at most
SHOWN_KEEP = 256       # frames remembered as shown, for their commands arriving later


def parse_address(text: str) -> tuple[str, int]:
    """``"[HOST:]PORT"`` -> ``(host, port)``; host defaults to 127.0.0.1 (port 0: any free port)."""
    host, _, port = text.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConfigError(f"--foxglove {text}: expected [HOST:]PORT with PORT in 0..65535")
    return host, int(port)


class LiveView:
    def __init__(self, address: str, name="formation"):
        host, port = parse_address(address)
        self.ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.ctx)
        except Exception as exc:            # the SDK raises its own error types (address in use, ...)
            raise ConfigError(f"--foxglove {address}: cannot serve there: {exc}") from None
        self.host, self.port = host, self.server.port
        self.ch = fv.Channels(self.ctx)
        self.sc = None

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def app_url(self) -> str:
        return self.server.app_url() or ""

    def begin(self, sc, run_id):
        """A new run of scenario ``sc`` starts now."""
        self.sc = sc
        self.t0 = time.time_ns()
        self.robots = [self.ch.robot(i) for i in range(sc.m)]
        self.run_id = run_id
        # the event trigger's deliveries depend on the errors: computed from the record as it fills
        self.msgs, self.nbytes = (None, None) if sc.comm["trigger"] == "event" else fv.link_schedule(sc, run_id)
        self.F = fv.frames_per_window(sc)
        self.shown = {}
        self.t_last = 0.0
        self.pert = sorted(((p.frame, p.robot) for p in sc.perturbations))
        self.events_seen = 0
        self.window = -1

    def _ns(self, k):
        return self.t0 + fv.ns(k * self.sc.dt)

    def on_truth(self, rec, k, events=()):
        """Frame k's true poses are in ``rec``; ``events`` the supervisor's event list so far."""
        if self.sc is None:
            return
        sc, t_ns = self.sc, self._ns(k)
        while self.pert and self.pert[0][0] <= k:
            _, i = self.pert.pop(0)
            self.ch.events.log(fv.log_msg(t_ns, "info", f"perturbation: robot {i + 1}"), log_time=t_ns)
        for ev in list(events)[self.events_seen:]:
            self.ch.events.log(fv.log_msg(t_ns, "warning", str(ev.get("event"))), log_time=t_ns)
        self.events_seen = len(events)
        w = k // self.F
        if w > self.window:                     # a new second of experiment time: the last one's figures
            self.window = w
            if w > 0:
                self._second(rec, (w - 1) * self.F, w * self.F, t_ns)
        now = time.monotonic()
        if now - self.t_last < 1.0 / LIVE_RATE:
            return
        self.t_last = now
        self.shown[k] = True
        if len(self.shown) > SHOWN_KEEP:
            del self.shown[min(self.shown)]
        q = rec.pose_true[k]
        rd = sc.reference.at(k * sc.dt)[1]
        heading = fv.heading_of(rd)
        for i, (pose, _meas, ref, _err, _cmd) in enumerate(self.robots):
            if pose.has_sinks():
                pose.log(fv.pose_in_frame(t_ns, *q[i]), log_time=t_ns)
            if ref.has_sinks():
                ref.log(fv.pose_in_frame(t_ns, rec.ref[k, i, 0], rec.ref[k, i, 1], heading[i]), log_time=t_ns)
        if self.ch.scene.has_sinks():
            paths = rec.ref[::max(1, sc.frames // fv.PATH_POINTS)] if k % self.F == 0 else None
            self.ch.scene.log(fv.scene_update(t_ns, q, rec.ref[k], heading, sc.receivers, sc.senders, paths=paths),
                              log_time=t_ns)

    def on_cmd(self, rec, i, k):
        """Robot i's command of frame k is in ``rec``."""
        if self.sc is None or k not in self.shown:
            return
        t_ns = self._ns(k)
        _pose, meas, _ref, err, cmd = self.robots[i]
        if meas.has_sinks():
            meas.log(fv.pose_in_frame(t_ns, *rec.pose_meas[k, i]), log_time=t_ns)
        if err.has_sinks():
            err.log(fv.error_msg(k, k * self.sc.dt, rec.xi[k, i]), log_time=t_ns)
        if cmd.has_sinks():
            cmd.log(fv.cmd_msg(k, k * self.sc.dt, rec.cmd[k, i, 0], rec.cmd[k, i, 1], rec.zeta[k, i]), log_time=t_ns)

    def _second(self, rec, k0, k1, t_ns):
        sc = self.sc
        if self.ch.links.has_sinks():
            msgs, nbytes = (self.msgs, self.nbytes) if self.msgs is not None else \
                fv.link_schedule(sc, self.run_id, rec.xi[:k1])
            self.ch.links.log(fv.links_msg(sc, k0, k1, msgs[k0:k1].sum(axis=0), nbytes[k0:k1].sum(axis=0)),
                              log_time=t_ns)
        if self.ch.indicators.has_sinks():
            xi, meas = rec.xi[:k1], rec.pose_meas[:k1, :, :2]
            rows = np.all(np.isfinite(xi), axis=(1, 2)) & np.all(np.isfinite(meas), axis=(1, 2))
            if rows.any():
                e = sc.cfg["experiment"]
                pind, pform, ptot = fv.running_indicators(xi[rows], rec.ref[:k1][rows], meas[rows],
                                                          e["mu_ind"], e["mu_form"])
                self.ch.indicators.log(fv.indicators_msg(k1 - 1, (k1 - 1) * sc.dt, pind[-1], pform[-1], ptot[-1]),
                                       log_time=t_ns)

    def end(self, summary):
        """The run is over: its remaining events (rejections, losses, a failure) on /events."""
        if self.sc is None:
            return
        t_ns = self._ns(self.sc.frames)
        rest = dict(summary, events=(summary.get("events") or [])[self.events_seen:])
        for _t, level, text in fv.run_events(rest, self.sc):
            if not text.startswith("perturbation"):
                self.ch.events.log(fv.log_msg(t_ns, level, text), log_time=t_ns)
        self.sc = None

    def close(self):
        self.ch.close()
        self.server.stop()
