"""Text for people: the run summary, the sweep table and the sweep progress bar.

Used by the command line (:mod:`formation.cli`) and the supervisor alike, so neither
imports the other to print.
"""
from __future__ import annotations

import sys
import time

from .sweep import EVENT_KEYS, format_value, varied_axes


def print_indicators(summary, file=None):
    """P_ind, P_form, P_total and frames, then the error exchange's bandwidth."""
    file = file or sys.stdout
    print(f"{'P_ind':>10} {'P_form':>10} {'P_total':>10} {'frames':>7}", file=file)
    ind = [f"{x:10.6f}" if x is not None else f"{'null':>10}" for x in (summary[k] for k in ("P_ind", "P_form", "P_total"))]
    print(f"{' '.join(ind)} {summary['frames']:7d}", file=file)
    bw = summary.get("bandwidth")
    if bw:
        print(f"error exchange: {bw['error_msgs_per_s']:.1f} msg/s, {bw['error_payload_bytes_per_s']:.0f} B/s "
              f"published, {bw['error_delivered_bytes_per_s']:.0f} B/s delivered over {bw['edges']} edges",
              file=file)
        pf = summary.get("published_fraction") or {}
        if bw.get("hold_msgs_per_s") or (pf.get("total") is not None and pf["total"] < 1.0):
            print(f"published at {100.0 * pf.get('total', 0.0):.1f}% of the frames; hold markers "
                  f"{bw.get('hold_msgs_per_s', 0.0):.1f} msg/s, {bw.get('hold_delivered_bytes_per_s', 0.0):.0f} B/s "
                  f"delivered", file=file)


def print_run_facts(summary, file=None):
    """A distributed run's wall time, rejected messages, latencies and events."""
    file = file or sys.stdout
    lat = summary["latency_ms"]
    fps = summary.get("frames_per_s")
    wall = summary["wall_time_s"]
    print((f"wall {wall:.2f} s" if wall is not None else "not started") + (f", {fps:.0f} frames/s" if fps else "")
          + f", rejected {summary['rejected_messages']} message(s)", file=file)
    for name in ("pose_to_command", "error_delivery"):
        p = lat.get(name)
        if p:
            print(f"latency {name.replace('_', ' ')}: p50 {p['p50']:.2f} ms, p90 {p['p90']:.2f} ms, "
                  f"p99 {p['p99']:.2f} ms, max {p['max']:.2f} ms (n={p['n']})", file=file)
    if summary.get("bridge"):
        print(f"truth: {summary['truth']}", file=file)
    for ev in summary.get("events") or []:
        print(f"event: {ev['event']}", file=file)


def _event_columns(rows):
    """Trigger columns of the tables when event-triggered runs are present: the varied event keys,
    the published fraction and the hold-marker bytes/s delivered."""
    if not any(r.get("trigger") == "event" for r in rows):
        return [], []
    keys = [k for k in EVENT_KEYS if len({r.get(k) for r in rows}) > 1]
    return keys, ["sent %", "hold B/s"]


def _event_cells(r, extra):
    """The "sent %" and "hold B/s" cells of a row (none when ``extra`` is empty)."""
    cells = []
    if extra:
        pf = r.get("published_fraction")
        hold = (r.get("bandwidth") or {}).get("hold_delivered_bytes_per_s")
        cells += ["-" if pf is None else f"{100 * pf:.1f}", "-" if hold is None else f"{hold:.0f}"]
    return cells


def format_table(rows) -> str:
    """Plain-text table: topology, case, the varied communication axes, P_ind, P_form, P_total, B/s."""
    rows = list(rows)
    axes = varied_axes(rows)
    ekeys, eextra = _event_columns(rows)
    head = ["topology", "case", *axes, *ekeys, "P_ind", "P_form", "P_total", "delivered B/s", *eextra]
    body = []
    for r in rows:
        bw = (r.get("bandwidth") or {}).get("error_delivered_bytes_per_s")
        cells = [str(r["topology"]), str(r["case"]), *(format_value(r[a]) for a in axes),
                 *(format_value(r.get(k)) for k in ekeys)]
        cells += ["-" if r.get(k) is None else f"{r[k]:.4f}" for k in ("P_ind", "P_form", "P_total")]
        cells.append("-" if bw is None else f"{bw:.0f}")
        cells += _event_cells(r, eextra)
        if r.get("error"):
            cells[-1] += "  (failed)"
        body.append(cells)
    widths = [max(len(h), *(len(c[n]) for c in body)) if body else len(h) for n, h in enumerate(head)]
    numeric = set(range(2, len(head)))
    def line(cells):
        return "  ".join(c.rjust(w) if n in numeric else c.ljust(w) for n, (c, w) in enumerate(zip(cells, widths)))
    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(c) for c in body])


def markdown_table(rows) -> str:
    """The same table in Markdown (for docs)."""
    rows = list(rows)
    axes = varied_axes(rows)
    ekeys, eextra = _event_columns(rows)
    head = ["topology", "case", *axes, *ekeys, "P_ind", "P_form", "P_total", "delivered B/s", *eextra]
    out = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(head) - 2)) + "|"]
    for r in rows:
        bw = (r.get("bandwidth") or {}).get("error_delivered_bytes_per_s")
        cells = [str(r["topology"]), str(r["case"]), *(format_value(r[a]) for a in axes),
                 *(format_value(r.get(k)) for k in ekeys)]
        cells += ["-" if r.get(k) is None else f"{r[k]:.4f}" for k in ("P_ind", "P_form", "P_total")]
        cells.append("-" if bw is None else f"{bw:.0f}")
        cells += _event_cells(r, eextra)
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


class ProgressBar:
    """Sweep progress on stderr: one line redrawn with ``\\r`` on a TTY, else one line per finished run.

    The progress hook of a sweep runner: ``bar(done, name, frame=None, frames=None)`` (same as
    :meth:`update`), ``done`` = runs finished so far, ``name`` = the run just finished or in progress,
    ``frame``/``frames`` the optional progress inside that run. :meth:`close` ends the line.
    """

    def __init__(self, total, stream=None, width=30, label="sweep"):
        self.total = max(int(total), 0)
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.label = label
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self.done = 0
        self._drawn = False
        self._last_len = 0

    def update(self, done, name="", frame=None, frames=None):
        self.done = int(done)
        elapsed = time.monotonic() - self.t0
        if self.tty:
            frac = self.done / self.total if self.total else 1.0
            if frame is not None and frames and self.total:
                frac = min(1.0, (self.done + frame / frames) / self.total)
            fill = int(round(frac * self.width))
            text = (f"{self.label} [{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} "
                    f"{elapsed:5.0f} s  {name}")
            if frame is not None and frames:
                text += f" (frame {frame}/{frames})"
            pad = max(0, self._last_len - len(text))
            self.stream.write("\r" + text + " " * pad)
            self._last_len = len(text)
            self._drawn = True
        elif frame is None:
            self.stream.write(f"{self.label}: {self.done}/{self.total} {name} done ({elapsed:.1f} s)\n")
        self.stream.flush()

    __call__ = update

    def close(self):
        if self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False



