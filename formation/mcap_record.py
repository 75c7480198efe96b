"""``--mcap``: a run's record as ``OUT/run.mcap``, for Foxglove and other MCAP tools.

Written after the run from the same :class:`formation.simulation.Record` and summary as
``record.npz`` and ``summary.json`` (:func:`formation.results.write_all` calls :func:`write`).
Log times are experiment time, ``t_k = k dt`` in nanoseconds from the run's start. The channels
are those of :mod:`formation.foxglove_view`; per frame k it writes, for every robot i,
``/robot/<i>/pose``, ``measured``, ``reference``, ``error`` and ``cmd`` (frames x robots
messages each, fewer only for entries a realtime run lost), one ``/scene`` and one
``/indicators``; ``/links`` once per second of experiment time; ``/events`` as they happened.
The resolved config and the summary are MCAP metadata records ``config`` and ``summary``
(``{"json": ...}``), plus ``indicators`` (P_ind, P_form, P_total, frames, mode as strings).
"""
from __future__ import annotations

import os

import foxglove
import numpy as np
from foxglove.mcap import MCAPWriteOptions

from . import foxglove_view as fv
from . import scenario
from .simulation import Record

FILENAME = "run.mcap"


def write(out_dir, rec: Record, summary: dict) -> str:
    """Write ``out_dir/run.mcap``; returns its path."""
    path = os.path.join(out_dir, FILENAME)
    tmp = path + ".tmp"
    sc = scenario.build(summary["config"])
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(tmp, allow_overwrite=True, context=ctx,
                                writer_options=MCAPWriteOptions(compression_threads=0))
    try:
        ch = fv.Channels(ctx)
        _write_messages(ch, rec, summary, sc)
        writer.write_metadata("config", fv.json_metadata(summary["config"]))
        writer.write_metadata("summary", fv.json_metadata(summary))
        writer.write_metadata("indicators", {k: str(summary.get(k)) for k in
                                             ("P_ind", "P_form", "P_total", "frames", "robots", "mode", "run_id")})
        ch.close()
    except BaseException:
        writer.close()
        os.remove(tmp)
        raise
    writer.close()
    os.replace(tmp, path)
    return path


def _write_messages(ch, rec, summary, sc):
    l, m = rec.valid.shape
    heading = np.array([fv.heading_of(sc.reference.at(float(t))[1]) for t in rec.t]) if l else np.zeros((0, m))
    robots = [ch.robot(i) for i in range(m)]
    xi_ok = np.all(np.isfinite(rec.xi), axis=2)
    cmd_ok = np.all(np.isfinite(rec.cmd), axis=2) & np.isfinite(rec.zeta)
    meas_ok = np.all(np.isfinite(rec.pose_meas), axis=2)
    true_ok = np.all(np.isfinite(rec.pose_true), axis=2)
    rows = xi_ok.all(axis=1) & meas_ok.all(axis=1)
    e = sc.cfg["experiment"]
    running = fv.running_indicators(rec.xi[rows], rec.ref[rows], rec.pose_meas[rows][:, :, :2],
                                    e["mu_ind"], e["mu_form"]) if rows.any() else None
    r_of_k = np.cumsum(rows) - 1                 # index into the running arrays of the complete frames
    link_msgs, link_bytes = fv.link_schedule(sc, summary.get("run_id"), rec.xi)
    F = fv.frames_per_window(sc)
    events = fv.run_events(summary, sc)
    ei = 0
    paths = rec.ref[::max(1, l // fv.PATH_POINTS)] if l else rec.ref
    for k in range(l):
        t = float(rec.t[k])
        t_ns = fv.ns(t)
        while ei < len(events) and events[ei][0] <= t:
            ch.events.log(fv.log_msg(t_ns, events[ei][1], events[ei][2]), log_time=t_ns)
            ei += 1
        for i, (pose, meas, ref, err, cmd) in enumerate(robots):
            if true_ok[k, i]:
                pose.log(fv.pose_in_frame(t_ns, *rec.pose_true[k, i]), log_time=t_ns)
            if meas_ok[k, i]:
                meas.log(fv.pose_in_frame(t_ns, *rec.pose_meas[k, i]), log_time=t_ns)
            ref.log(fv.pose_in_frame(t_ns, rec.ref[k, i, 0], rec.ref[k, i, 1], heading[k, i]), log_time=t_ns)
            if xi_ok[k, i]:
                err.log(fv.error_msg(k, t, rec.xi[k, i]), log_time=t_ns)
            if cmd_ok[k, i]:
                cmd.log(fv.cmd_msg(k, t, rec.cmd[k, i, 0], rec.cmd[k, i, 1], rec.zeta[k, i]), log_time=t_ns)
        ch.scene.log(fv.scene_update(t_ns, rec.pose_true[k], rec.ref[k], heading[k], sc.receivers, sc.senders,
                                     paths=paths if k % F == 0 else None), log_time=t_ns)
        if running is not None and rows[k]:
            j = r_of_k[k]
            ch.indicators.log(fv.indicators_msg(k, t, running[0][j], running[1][j], running[2][j]), log_time=t_ns)
        if (k + 1) % F == 0 or k == l - 1:
            k0 = (k // F) * F
            ch.links.log(fv.links_msg(sc, k0, k + 1, link_msgs[k0:k + 1].sum(axis=0),
                                      link_bytes[k0:k + 1].sum(axis=0)), log_time=t_ns)
    t_end = fv.ns(float(rec.t[-1])) if l else 0
    for _, level, text in events[ei:]:
        ch.events.log(fv.log_msg(t_end, level, text), log_time=t_end)
