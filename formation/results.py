"""Run outputs (docs/design.md, "Outputs"): summary.json, the per-frame record and figures.

``OUT/summary.json``: the keys of :data:`SUMMARY_SCHEMA`, the same for the reference
and the distributed runs: among them ``bandwidth`` (error payloads and, apart, event-trigger
hold markers) and ``published_fraction`` (per robot and in total: frames at which an error was
published).
``OUT/record.npz``: the arrays of :class:`formation.record.Record`.
``OUT/frames.csv``: the same, one row per frame and robot (small runs only).
``OUT/paths.png``, ``OUT/errors.png``: paths against references, errors over time.
``OUT/run.mcap`` (``--mcap``): the same run for Foxglove, see :mod:`formation.mcap_record`.
"""
from __future__ import annotations

import csv
import json
import os
import queue
import threading

import numpy as np

from . import indicators, topology
from .config import ConfigError
from .npz_stream import NpzStream
from .record import Record
from .scenario import Scenario, topology_label

CSV_MAX_ROWS = 200_000
PLOT_MAX_ROBOTS = 64
RECORD_ARRAYS = ("t", "pose_true", "pose_meas", "valid", "ref", "xi", "cmd", "zeta")


def bandwidth(sc: Scenario, published_msgs, published_bytes, link_msgs, link_bytes, holds=None) -> dict:
    """Bandwidth of the error exchange per second of experiment time (``l dt`` seconds).

    ``error_*`` count error payloads only. ``holds`` = ``(sent_msgs, sent_bytes, link_msgs (E,),
    link_bytes (E,))`` of the hold markers (event trigger, lockstep), reported as ``hold_*``;
    ``exchange_delivered_bytes_per_s`` is errors plus markers delivered.
    """
    T = sc.frames * sc.dt
    E = len(sc.receivers)
    h_msgs, h_bytes, h_link_msgs, h_link_bytes = holds if holds is not None else (0, 0, [0] * E, [0] * E)
    links = [{"link": f"{j + 1}->{i + 1}", "msgs": int(n), "bytes": int(b), "bytes_per_s": float(b) / T,
              "hold_msgs": int(hn), "hold_bytes": int(hb)}
             for i, j, n, b, hn, hb in zip(sc.receivers, sc.senders, link_msgs, link_bytes, h_link_msgs, h_link_bytes)]
    delivered = float(np.sum(link_bytes))
    hold_delivered = float(np.sum(h_link_bytes))
    return {
        "error_msgs_per_s": published_msgs / T,
        "error_payload_bytes_per_s": published_bytes / T,
        "error_delivered_bytes_per_s": delivered / T,
        "error_delivered_msgs_per_s": float(np.sum(link_msgs)) / T,
        "hold_msgs_per_s": h_msgs / T,
        "hold_bytes_per_s": h_bytes / T,
        "hold_delivered_msgs_per_s": float(np.sum(h_link_msgs)) / T,
        "hold_delivered_bytes_per_s": hold_delivered / T,
        "exchange_delivered_bytes_per_s": (delivered + hold_delivered) / T,
        "edges": len(links),
        "experiment_time_s": T,
        "per_link": links,
    }


def published_fraction(published_frames, frames) -> dict:
    """Fraction of the frames at which each robot published its error, and over the fleet."""
    n = np.asarray(published_frames, dtype=float)
    return {"per_robot": [float(x) / frames for x in n], "total": float(n.sum()) / (frames * len(n))}


def per_pair_terms(m, per_pair) -> dict | None:
    """``{"i-j": term}`` of P_form for i < j (1-based), or None past PLOT_MAX_ROBOTS robots."""
    if m > PLOT_MAX_ROBOTS:
        return None
    return {f"{i + 1}-{j + 1}": float(x) for (i, j), x in zip(zip(*np.triu_indices(m, 1)), per_pair)}


# The one schema of summary.json, written by `formation reference` (and the reference sweep runner)
# and by the supervisor of the distributed runs: key -> (what it is, its value in the reference).
# A value of NA marks a key that has no meaning for the in-process reference; there it is the
# default shown (null or empty). Both writers go through finish_summary, and a test checks that
# their key sets equal SUMMARY_SCHEMA's.
NA = "no meaning in the reference"
SUMMARY_SCHEMA = {
    "P_ind": ("sum of the robots' RMS tracking errors (m)", None),
    "P_form": ("sum of the pairs' RMS formation errors (m)", None),
    "P_total": ("mu_ind P_ind + mu_form P_form", None),
    "frames": ("frames recorded (the truth of that many frames is in the record; with no truth, "
               "frames with a command)", None),
    "frames_planned": ("l = round(duration * camera_rate), the frames the run was to have", None),
    "robots": ("m", None),
    "frame_period": ("s, 1 / camera_rate", None),
    "per_robot": ("each robot's RMS term of P_ind", None),
    "per_pair": ("{'i-j': term} of P_form, or null past 64 robots", None),
    "missing_frames": ("{robot: frames without its command}; empty when complete", None),
    "complete": ("every frame of every robot recorded, nothing failed, lost or rejected", None),
    "degraded": ("why the run is not clean and complete, one reason per entry; empty when it is",
                 ("empty: the reference loses nothing", [])),
    "mode": ("lockstep, realtime, or reference", None),
    "run_id": ("the run's id on the wire", (NA, None)),
    "error": ("why the run failed or stopped; null when it succeeded", None),
    "topology": ("{label, edges}", None),
    "bandwidth": ("error exchange per second of experiment time", None),
    "published_fraction": ("{per_robot, total}: fraction of frames at which an error was published", None),
    "latency_ms": ("{pose_to_command, error_delivery} percentiles", (NA, None)),
    "rejected_messages": ("messages counted and dropped", (NA, 0)),
    "rejected_by_reason": ("{reason: count}", (NA, {})),
    "rejected_by_process": ("{'role id': {reason: count}}", (NA, {})),
    "lost_messages": ("error messages lost by the emulated loss", None),
    "commands_not_as_applied": ("command messages that differ from what the tracker applied", (NA, 0)),
    "tracker": ("the tracker's report: late frames, missing commands, watchdog stops, perturbations",
                (NA, None)),
    "events": ("what happened during the run (participants lost, ...)", (NA, [])),
    "processes": ("role, id, pid and host of every participant", (NA, [])),
    "truth": ("where the true poses come from: the simulated lab, or none (arena.source = \"ros2\")", None),
    "bridge": ("the ROS 2 bridge's report (ROS 2 runs only)", (NA, None)),
    "reliability": ("truth frames and commands recovered, repeats dropped, frames re-sent, rejoined robots",
                    (NA, None)),
    "wall_time_s": ("s of wall time of the frame loop", None),
    "total_time_s": ("s of wall time of the whole run, set-up and outputs included", None),
    "frames_per_s": ("frames / wall_time_s; null for a failed run", None),
    "config": ("the fully resolved configuration", None),
}


def finish_summary(fields: dict) -> dict:
    """``fields`` in the order of SUMMARY_SCHEMA, with the keys that have no value filled in
    (null or empty, as the schema says); keys outside the schema are kept, at the end."""
    out = {}
    for key, (_what, na) in SUMMARY_SCHEMA.items():
        if key in fields:
            out[key] = fields[key]
        elif na is not None:
            out[key] = na[1]
        else:
            raise KeyError(f"summary: no value for {key!r}")
    out.update({k: v for k, v in fields.items() if k not in out})
    return out


def summarize(rec: Record, sc: Scenario, present=None, **extra) -> dict:
    """The summary of a recorded run (all SUMMARY_SCHEMA keys), for ``formation reference`` and the
    supervisor alike.

    ``present`` ``(l, m)`` bool marks the robot-frames recorded (None: all, as in the reference);
    the indicators are then computed over the frames present (:mod:`formation.indicators`) and
    ``missing_frames`` counts the others per robot. The bandwidth and the lost messages come from
    the record's counters. ``extra`` keys are added as given (and win); ``frames`` defaults to the
    record's length, ``mode`` to ``"reference"`` and the timings to null (not timed).
    """
    e = sc.cfg["experiment"]
    pind, per_robot = indicators.p_ind(rec.xi, present)
    pform, per_pair = indicators.p_form(rec.ref, rec.pose_meas[:, :, :2], present)
    missing = {} if present is None else {str(i + 1): int((~present[:, i]).sum()) for i in range(sc.m)
                                          if not present[:, i].all()}
    out = {
        "P_ind": pind,
        "P_form": pform,
        "P_total": indicators.p_total(pind, pform, e["mu_ind"], e["mu_form"]),
        "frames": int(rec.t.shape[0]),
        "frames_planned": sc.frames,
        "robots": sc.m,
        "frame_period": sc.dt,
        "per_robot": [float(x) for x in per_robot],
        "per_pair": per_pair_terms(sc.m, per_pair),
        "missing_frames": missing,
        "complete": not missing,
        "error": None,
        "truth": "simulated lab",
    "topology": {"label": topology_label(sc.cfg), "edges": topology.edges(sc.A)},
        "bandwidth": bandwidth(sc, rec.published_msgs, rec.published_bytes, rec.link_msgs, rec.link_bytes,
                               (rec.hold_msgs, rec.hold_bytes, rec.link_hold_msgs, rec.link_hold_bytes)),
        "published_fraction": published_fraction(rec.published_frames, rec.t.shape[0]),
        "lost_messages": int(rec.lost_msgs),
        "config": sc.cfg,
    }
    out.update(extra)
    out.setdefault("mode", "reference")
    out.setdefault("wall_time_s", None)         # not timed by this caller
    out.setdefault("frames_per_s", None)
    out.setdefault("total_time_s", out["wall_time_s"])
    return finish_summary(out)


def jsonable(x):
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def prepare_out(out_dir):
    """Create the output folder up front, so an unwritable one fails before a run, not after."""
    try:
        os.makedirs(out_dir, exist_ok=True)
        probe = os.path.join(out_dir, ".write-test")
        with open(probe, "w"):
            pass
        os.remove(probe)
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot write there: {exc.strerror}") from None


def write_summary(out_dir, summary: dict):
    os.makedirs(out_dir, exist_ok=True)
    tmp = os.path.join(out_dir, "summary.json.tmp")
    with open(tmp, "w") as f:
        json.dump(jsonable(summary), f, indent=2)
        f.write("\n")
    os.replace(tmp, os.path.join(out_dir, "summary.json"))


#: frames per block that :class:`RecordStream` hands to its writer thread (1000 robots: 60 MB).
STREAM_BLOCK_FRAMES = 500


class RecordStream:
    """``OUT/record.npz`` of a run written while the run goes on, on a thread of its own.

    The file is :func:`write_record`'s (:mod:`formation.npz_stream`: numpy.savez's bytes), built
    from ``rec``'s arrays in place: :meth:`frames_done` ``(n)`` says frames ``0..n-1`` are final
    (none of their values changes any more), and every ``block`` frames (None: STREAM_BLOCK_FRAMES)
    the writer thread copies them to the file (``os.pwrite``, which releases the GIL) while the
    loop computes the next ones; the last frames go as soon as they are final. :meth:`close` waits
    for the writer and finishes the file (zip headers and directory); :meth:`abort` drops it.
    """

    def __init__(self, out_dir, rec: Record, block=None):
        os.makedirs(out_dir, exist_ok=True)
        self.npz = NpzStream(os.path.join(out_dir, "record.npz"), {k: getattr(rec, k) for k in RECORD_ARRAYS})
        self.block = max(1, int(STREAM_BLOCK_FRAMES if block is None else block))
        self.queued = 0
        self.error = None
        self._todo = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._work, name="record.npz writer", daemon=True)
        self._thread.start()

    def frames_done(self, n):
        """Frames ``0..n-1`` of the record are final."""
        if n - self.queued >= self.block or (n >= self.npz.rows and n > self.queued):
            self.queued = n
            self._todo.put(n)

    def _work(self):
        while (n := self._todo.get()) is not None:
            if self.error is None:
                try:
                    self.npz.write_rows(n)
                except BaseException as exc:       # handed to close()
                    self.error = exc

    def _stop(self):
        self._todo.put(None)
        self._thread.join()

    def close(self):
        """Every frame is final: write what is left, the zip headers and directory; record.npz is there."""
        self._stop()
        if self.error is not None:
            self.npz.abort()
            raise self.error
        self.npz.close()

    def abort(self):
        """The run failed: stop the writer and remove the unfinished file."""
        self._stop()
        self.npz.abort()


def write_record(out_dir, rec: Record, npz=True):
    """``record.npz`` (unless ``npz`` is False: already written by a :class:`RecordStream`) and, for
    small runs, ``frames.csv``."""
    os.makedirs(out_dir, exist_ok=True)
    if npz:
        np.savez(os.path.join(out_dir, "record.npz"), **{k: getattr(rec, k) for k in RECORD_ARRAYS})
    l, m = rec.valid.shape
    if l * m > CSV_MAX_ROWS:
        return
    with open(os.path.join(out_dir, "frames.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["k", "t", "robot", "x", "y", "theta", "x_meas", "y_meas", "theta_meas", "seen",
                    "x_ref", "y_ref", "e_x", "e_y", "de_x", "de_y", "v", "omega", "zeta"])
        for k in range(l):
            for i in range(m):
                w.writerow([k, repr(float(rec.t[k])), i + 1, *map(float, rec.pose_true[k, i]),
                            *map(float, rec.pose_meas[k, i]), int(rec.valid[k, i]), *map(float, rec.ref[k, i]),
                            *map(float, rec.xi[k, i]), *map(float, rec.cmd[k, i]), float(rec.zeta[k, i])])


def write_figures(out_dir, rec: Record, title=""):
    """paths.png and errors.png (first PLOT_MAX_ROBOTS robots)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = min(rec.valid.shape[1], PLOT_MAX_ROBOTS)
    colors = plt.cm.viridis(np.linspace(0, 0.9, m))
    fig, ax = plt.subplots(figsize=(7, 5))
    # with no truth (arena.source = "ros2") the paths are the measured poses
    no_truth = bool(np.isnan(rec.pose_true).all())
    paths = rec.pose_meas if no_truth else rec.pose_true
    for i in range(m):
        ax.plot(rec.ref[:, i, 0], rec.ref[:, i, 1], "--", color=colors[i], lw=0.8)
        ax.plot(paths[:, i, 0], paths[:, i, 1], "-", color=colors[i], lw=1.2, label=f"robot {i + 1}")
        ax.plot(*paths[0, i, :2], "o", color=colors[i])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{title}: {'measured paths' if no_truth else 'paths'} (solid) and references (dashed)")
    if m <= 8:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "paths.png"), dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for i in range(m):
        axes[0].plot(rec.t, np.hypot(rec.xi[:, i, 0], rec.xi[:, i, 1]), color=colors[i], label=f"robot {i + 1}")
        axes[1].plot(rec.t, np.hypot(rec.xi[:, i, 2], rec.xi[:, i, 3]), color=colors[i])
    axes[0].set_ylabel("|e| [m]")
    axes[1].set_ylabel("|e'| [m/s]")
    axes[1].set_xlabel("t [s]")
    axes[0].set_title(f"{title}: tracking errors")
    if m <= 8:
        axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "errors.png"), dpi=110)
    plt.close(fig)


def write_all(out_dir, rec: Record, summary: dict, figures=True, mcap=False, npz=True):
    """record.npz (and frames.csv), the figures, run.mcap when ``mcap``, and summary.json last.
    ``npz`` False: record.npz is already written (streamed during the run, :class:`RecordStream`)."""
    write_record(out_dir, rec, npz=npz)
    if figures:
        write_figures(out_dir, rec, summary["config"]["experiment"]["name"])
    if mcap:
        from . import mcap_record          # imports foxglove: only when asked for
        mcap_record.write(out_dir, rec, summary)
    write_summary(out_dir, summary)
