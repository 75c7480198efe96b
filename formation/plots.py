"""Figures of a sweep (matplotlib, Agg backend, PNG), from the rows of :func:`formation.sweep.row`.

Written into the sweep folder ``D`` by :func:`sweep_figures`:

``paths-<case>.png``        (paper figures 4 and 6) every topology's panel: the robots' true paths
                            (solid) against their references (dashed) for one case; start points
                            numbered, the references' starts circled, perturbations marked
                            (square: where the robot was, star: where it was put).
``paths-<case>-start.png``  the first START_WINDOW seconds of the same, zoomed, when robots start
                            off their references.
``indicators-<case>.png``   (paper figures 5 and 7) three panels P_ind, P_form, P_total, one bar
                            per topology.
``indicators.png``          the same with the cases side by side (grouped bars), when there are
                            several cases.
``bandwidth.png``           delivered error bytes/s against P_ind and P_form, points labelled by
                            topology.
``tradeoff-share.png``      when share_every varies: P_form and P_ind against delivered bytes/s,
                            one line per topology through its sharing rates.
``pareto-event-msgs.png``, ``pareto-event-bytes.png``  when event-triggered runs are present
                            (``[[sweep.comm]]``): per topology, P_ind, P_form, P_total against
                            delivered error messages/s, or delivered bytes/s; periodic sharing (solid,
                            one point per share_every) and event-triggered sharing (dashed, one point
                            per threshold; dotted: the same without the lockstep hold markers) on
                            the same axes; the other figures then use the periodic runs only.
``delay.png``               when delay_frames varies: P_T against the delay, points the linear
                            analysis (:mod:`formation.stability`) predicts unstable marked with a red
                            cross and the predicted critical delay as a dotted line.
``loss.png``, ``latency.png``  when those axes vary: P_T against them.

Only the rows of the *baseline* communication setting (the first value of every swept axis)
enter the path and bar figures; the others use every row.
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

START_WINDOW = 8.0    # s shown by the zoomed start-up figure paths-<case>-start.png
PATH_JUMP = 0.01      # m moved within one frame that counts as a perturbation (teleport), not driving


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _unique(seq):
    out = []
    for x in seq:
        if x not in out:
            out.append(x)
    return out


def _colours(labels):
    plt = _plt()
    cmap = plt.get_cmap("tab10")
    return {lab: cmap(n % 10) for n, lab in enumerate(labels)}


def _ok(x):
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def _delivered(r):
    return (r.get("bandwidth") or {}).get("error_delivered_bytes_per_s")


def _save(fig, path):
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def _read_summary(run_dir):
    try:
        with open(os.path.join(run_dir, "summary.json")) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def sweep_figures(out_dir, rows, run_dirs) -> list[str]:
    """Every figure that applies to these rows; returns the paths written."""
    from .sweep import varied_axes
    rows = list(rows)
    if not rows:
        return []
    dirs = dict(zip((r["name"] for r in rows), run_dirs))
    baseline = rows[0]["comm"]
    base_rows = [r for r in rows if r["comm"] == baseline]
    cases = _unique(r["case"] for r in rows)
    topologies = _unique(r["topology"] for r in rows)
    colours = _colours(topologies)
    written = []
    for case in cases:
        sel = [r for r in base_rows if r["case"] == case]
        p = paths_figure(os.path.join(out_dir, f"paths-{case}.png"), sel, dirs, colours, case, baseline)
        if p:
            written.append(p)
            if any(starts_off_reference(dirs[r["name"]]) for r in sel if r["name"] in dirs):
                written.append(paths_figure(os.path.join(out_dir, f"paths-{case}-start.png"), sel, dirs,
                                            colours, case, baseline, start_window=START_WINDOW))
        written.append(bars_figure(os.path.join(out_dir, f"indicators-{case}.png"), sel, [case], colours,
                                   baseline))
    if len(cases) > 1:
        written.append(bars_figure(os.path.join(out_dir, "indicators.png"), base_rows, cases, colours, baseline))
    written.append(bandwidth_figure(os.path.join(out_dir, "bandwidth.png"), rows, colours))
    if any(r.get("trigger") == "event" for r in rows):
        written += pareto_figures(out_dir, rows, colours)
        rows = [r for r in rows if r.get("trigger") != "event"]
    axes = varied_axes(rows)
    if "share_every" in axes:
        written.append(tradeoff_figure(os.path.join(out_dir, "tradeoff-share.png"), rows, colours, axes))
    if "delay_frames" in axes:
        written.append(axis_figure(os.path.join(out_dir, "delay.png"), rows, colours, axes, "delay_frames",
                                   "neighbour-error delay [frames]", dirs=dirs, stability=True))
    if "loss" in axes:
        written.append(axis_figure(os.path.join(out_dir, "loss.png"), rows, colours, axes, "loss",
                                   "error-message loss probability"))
    if "latency" in axes:
        written.append(axis_figure(os.path.join(out_dir, "latency.png"), rows, colours, axes, "latency",
                                   "camera latency [s]"))
    return written


def _comm_text(comm):
    return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in comm.items())


def _segments(xy):
    """Split a path ``(l, 2)`` where it jumps (perturbations): list of ``(l_s, 2)`` pieces and jump indices."""
    step = np.hypot(*np.diff(xy, axis=0).T)
    jumps = np.nonzero(step > PATH_JUMP)[0]
    pieces, start = [], 0
    for j in jumps:
        pieces.append(xy[start:j + 1])
        start = j + 1
    pieces.append(xy[start:])
    return pieces, jumps


def _load_paths(rows, dirs):
    panels = []
    for r in rows:
        d = dirs.get(r["name"])
        f = os.path.join(d, "record.npz") if d else None
        if f and os.path.exists(f):
            with np.load(f) as z:
                panels.append((r, z["pose_true"].copy(), z["ref"].copy(), z["t"].copy()))
    return panels


def paths_figure(path, rows, dirs, colours, case, comm, start_window=None):
    """One panel per topology: true paths against references for one case; None if no records.

    ``start_window`` (s): draw only the first seconds, zoomed (the start-up transient).
    """
    plt = _plt()
    panels = _load_paths(rows, dirs)
    if not panels:
        return None
    n = len(panels)
    ncols = min(3, n)
    nrows = int(math.ceil(n / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols, 3.6 * nrows + 0.5), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    handles = []
    for ax, (r, pose, ref, t) in zip(axes.ravel(), panels):
        if start_window is not None:
            keep = t <= t[0] + start_window
            pose, ref = pose[keep], ref[keep]
        m = pose.shape[1]
        rc = plt.get_cmap("viridis")(np.linspace(0, 0.85, m))
        handles = []
        for i in range(m):
            ax.plot(ref[:, i, 0], ref[:, i, 1], "--", color=rc[i], lw=0.8, alpha=0.7)
            pieces, jumps = _segments(pose[:, i, :2])
            for piece in pieces:
                h, = ax.plot(piece[:, 0], piece[:, 1], "-", color=rc[i], lw=1.3)
                if piece is pieces[0]:
                    h.set_label(f"robot {i + 1}")
                    handles.append(h)
            for j in jumps:
                ax.plot(*pose[j, i, :2], "s", mfc="none", mec="k", ms=6)
                ax.plot(*pose[j + 1, i, :2], "*", color="k", ms=9)
            ax.plot(*ref[0, i], "o", mfc="none", mec=rc[i], ms=8)
            ax.plot(*pose[0, i, :2], ".", color=rc[i], ms=6)
            ax.annotate(str(i + 1), pose[0, i, :2], xytext=(3, 3), textcoords="offset points", fontsize=8,
                        color=rc[i])
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"topology {r['topology']}: P_ind {r['P_ind']:.3f}, P_form {r['P_form']:.3f}"
                     if _ok(r["P_ind"]) and _ok(r["P_form"]) else f"topology {r['topology']}", fontsize=9)
        ax.set_xlabel("x [m]", fontsize=8)
        ax.set_ylabel("y [m]", fontsize=8)
        ax.tick_params(labelsize=7)
    if len(handles) <= 8:
        fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    sub = f"case {case}" + (f" ({_comm_text(comm)})" if comm else "")
    when = f"first {start_window:g} s" if start_window is not None else "whole run"
    fig.suptitle(f"paths (solid) and references (dashed), {sub}, {when}; numbers: robots' starts, "
                 f"circles: reference starts, square/star: perturbed from/to", fontsize=9)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return _save(fig, path)


def starts_off_reference(run_dir, tol=1e-9) -> bool:
    f = os.path.join(run_dir, "record.npz")
    if not os.path.exists(f):
        return False
    with np.load(f) as z:
        return bool(np.max(np.abs(z["pose_true"][0, :, :2] - z["ref"][0])) > tol)


def bars_figure(path, rows, cases, colours, comm):
    """Three panels P_ind, P_form, P_total; bars per topology (grouped by case when several)."""
    plt = _plt()
    topologies = _unique(r["topology"] for r in rows)
    by = {(r["topology"], r["case"]): r for r in rows}
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    width = 0.8 / max(1, len(cases))
    hatches = ["", "//", "..", "xx", "\\\\", "++", "oo", "--"]
    x = np.arange(len(topologies))
    for ax, key, title in zip(axes, ("P_ind", "P_form", "P_total"),
                              ("(a) $P_T^{ind}$", "(b) $P_T^{form}$", "(c) $P_T^{total}$")):
        for c, case in enumerate(cases):
            vals = [by.get((t, case), {}).get(key) for t in topologies]
            h = [v if _ok(v) else 0.0 for v in vals]
            off = (c - (len(cases) - 1) / 2) * width
            ax.bar(x + off, h, width * 0.95, color=[colours[t] for t in topologies],
                   hatch=hatches[c % len(hatches)], edgecolor="k", linewidth=0.5,
                   label=case if len(cases) > 1 else None)
        ax.set_xticks(x)
        ax.set_xticklabels(topologies)
        ax.set_xlabel("topology")
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
        if len(cases) > 1:
            ax.legend(fontsize=7, title="case", title_fontsize=7)
    what = f"case {cases[0]}" if len(cases) == 1 else "all cases"
    fig.suptitle(f"performance indicators per topology, {what}" + (f" ({_comm_text(comm)})" if comm else ""),
                 fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def bandwidth_figure(path, rows, colours):
    """Delivered error bytes/s against P_ind (left) and P_form (right), points labelled by topology."""
    plt = _plt()
    cases = _unique(r["case"] for r in rows)
    markers = "osD^vP*Xh<>"
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, key in zip(axes, ("P_ind", "P_form")):
        for r in rows:
            bw = _delivered(r)
            if not (_ok(bw) and _ok(r[key])):
                continue
            ax.plot(bw, r[key], markers[cases.index(r["case"]) % len(markers)], color=colours[r["topology"]],
                    ms=6, mec="k", mew=0.4)
            ax.annotate(r["topology"], (bw, r[key]), xytext=(4, 2), textcoords="offset points", fontsize=7)
        ax.set_xlabel("delivered error bytes/s")
        ax.set_ylabel(key)
        ax.grid(alpha=0.3)
    if len(cases) > 1:
        for c, case in enumerate(cases):
            axes[1].plot([], [], markers[c % len(markers)], color="grey", label=case)
        axes[1].legend(fontsize=7, title="case", title_fontsize=7)
    fig.suptitle("bandwidth of the error exchange against the indicators", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _groups(rows, axes, along):
    """Rows grouped by everything but ``along``: ``{(topology, case, other axes...): [rows sorted]}``."""
    others = [a for a in axes if a != along]
    groups = {}
    for r in rows:
        key = (r["topology"], r["case"], *((a, r[a]) for a in others))
        groups.setdefault(key, []).append(r)
    for g in groups.values():
        g.sort(key=lambda r: r[along])
    return groups


def _group_label(key, ncases):
    topo, case, *others = key
    parts = [topo] + ([case] if ncases > 1 else []) + [f"{a}={v:g}" if isinstance(v, float) else f"{a}={v}"
                                                        for a, v in others]
    return " ".join(parts)


def tradeoff_figure(path, rows, colours, axes):
    """P_form and P_ind against delivered bytes/s across sharing rates (one line per topology)."""
    plt = _plt()
    groups = _groups(rows, axes, "share_every")
    ncases = len(_unique(r["case"] for r in rows))
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.2))
    styles = ["-", "--", ":", "-."]
    for g, (key, grp) in enumerate(groups.items()):
        style = styles[(g // max(1, len(colours))) % len(styles)]
        for ax, k in zip(axs, ("P_form", "P_ind")):
            pts = [(_delivered(r), r[k], r["share_every"]) for r in grp if _ok(_delivered(r)) and _ok(r[k])]
            if not pts:
                continue
            xs, ys, ns = zip(*pts)
            ax.plot(xs, ys, style, marker="o", color=colours[key[0]], label=_group_label(key, ncases))
            for x, y, n in pts:
                ax.annotate(f"n={n}", (x, y), xytext=(3, 3), textcoords="offset points", fontsize=6)
    for ax, k in zip(axs, ("P_form", "P_ind")):
        ax.set_xlabel("delivered error bytes/s")
        ax.set_ylabel(k)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=7)
    fig.suptitle("trade-off: formation keeping and tracking against bandwidth "
                 "(n = share_every: errors shared every n-th frame)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def axis_figure(path, rows, colours, axes, along, xlabel, dirs=None, stability=False):
    """P_form, P_ind and P_total against one communication axis, one line per topology (and others)."""
    plt = _plt()
    groups = _groups(rows, axes, along)
    ncases = len(_unique(r["case"] for r in rows))
    fig, axs = plt.subplots(1, 3, figsize=(14, 4.2))
    critical = {}
    if stability:
        from . import sweep
        for key, grp in groups.items():
            summ = _read_summary(dirs.get(grp[0]["name"])) if dirs else None
            cfg = (summ or {}).get("config")
            if cfg:
                try:
                    critical[key] = sweep.critical_delay(cfg, [r[along] for r in grp])
                except Exception:          # a figure must not fail the sweep
                    critical[key] = None
    vals_all = []
    for key, grp in groups.items():
        c = colours[key[0]]
        for ax, k in zip(axs, ("P_form", "P_ind", "P_total")):
            pts = [(r[along], r[k], r) for r in grp if _ok(r[k])]
            if not pts:
                continue
            xs, ys, rs = zip(*pts)
            vals_all += list(ys)
            label = _group_label(key, ncases)
            if stability and key in critical:
                label += f" (critical d = {critical[key]})" if critical[key] is not None else " (stable)"
            ax.plot(xs, ys, "-o", color=c, ms=4, label=label)
            if stability:
                bad = [(x, y) for x, y, r in pts if (r.get("predicted") or {}).get("stable") is False]
                if bad:
                    ax.plot(*zip(*bad), "x", color="red", ms=10, mew=2)
                d = critical.get(key)
                if d is not None:
                    ax.axvline(d, color=c, ls=":", lw=1.2)
    pos = [v for v in vals_all if v > 0]
    for ax, k in zip(axs, ("P_form", "P_ind", "P_total")):
        ax.set_xlabel(xlabel)
        ax.set_ylabel(k)
        ax.grid(alpha=0.3)
        if pos and max(pos) / min(pos) > 30:
            ax.set_yscale("log")
    if stability:
        axs[0].plot([], [], "x", color="red", ms=8, mew=2, label="predicted unstable")
        axs[0].plot([], [], ":", color="grey", label="predicted critical delay")
    axs[0].legend(fontsize=7)
    note = (" (red x: formation.stability predicts the sampled loop unstable at that delay)"
            if stability else "")
    fig.suptitle(f"indicators against {xlabel}{note}", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _event_label(r):
    parts = [f"c0={r['event_c0']:g}"]
    if r.get("event_c1"):
        parts.append(f"c1={r['event_c1']:g}")
    if r.get("event_alpha"):
        parts.append(f"a={r['event_alpha']:g}")
    return ",".join(parts)


def pareto_figures(out_dir, rows, colours) -> list[str]:
    """``pareto-event-msgs.png`` and ``pareto-event-bytes.png`` (see :func:`pareto_figure`)."""
    return [pareto_figure(os.path.join(out_dir, "pareto-event-msgs.png"), rows, colours, "msgs"),
            pareto_figure(os.path.join(out_dir, "pareto-event-bytes.png"), rows, colours, "bytes")]


def pareto_figure(path, rows, colours, x="msgs"):
    """Periodic against event-triggered sharing: one row of panels (P_ind, P_form, P_total) per topology.

    ``x = "msgs"``: against delivered error messages/s; ``x = "bytes"``: against delivered bytes/s,
    the event runs drawn twice: with the lockstep hold markers (dashed) and without them (dotted,
    what a realtime wire carries). Periodic sharing solid, points labelled ``n=share_every``; event
    points labelled with their threshold. Log x axis.
    """
    plt = _plt()
    bw = lambda r, k: (r.get("bandwidth") or {}).get(k)  # noqa: E731
    if x == "msgs":
        xlabel, lines = "delivered error messages/s", {False: [("error_delivered_msgs_per_s", "-")],
                                                       True: [("error_delivered_msgs_per_s", "--")]}
    else:
        xlabel, lines = "delivered bytes/s", {False: [("exchange_delivered_bytes_per_s", "-")],
                                              True: [("exchange_delivered_bytes_per_s", "--"),
                                                     ("error_delivered_bytes_per_s", ":")]}
    panels = _unique((r["topology"], r["case"]) for r in rows)
    ncases = len(_unique(r["case"] for r in rows))
    fig, axs = plt.subplots(len(panels), 3, figsize=(13, 3.1 * len(panels)), squeeze=False)
    for p_n, (topo, case) in enumerate(panels):
        for event in (False, True):
            grp = [r for r in rows if (r["topology"], r["case"]) == (topo, case) and (r.get("trigger") == "event") == event]
            for key_x, style in lines[event]:
                for col, key in enumerate(("P_ind", "P_form", "P_total")):
                    pts = sorted((bw(r, key_x), r[key], r) for r in grp if _ok(bw(r, key_x)) and _ok(r[key]))
                    pts = [p for p in pts if p[0] > 0]
                    if not pts:
                        continue
                    ax = axs[p_n, col]
                    label = ("event" + (" (no hold markers)" if style == ":" else "")) if event else "periodic"
                    ax.plot([q[0] for q in pts], [q[1] for q in pts], style, marker="^" if event else "o", ms=4,
                            color=colours[topo] if not event else "k", alpha=1.0 if style != ":" else 0.5,
                            label=label)
                    if style != ":":
                        for px, py, r in pts:
                            txt = _event_label(r) if event else f"n={r['share_every']}"
                            ax.annotate(txt, (px, py), xytext=(2, 3 if event else -8), textcoords="offset points",
                                        fontsize=5, color="k" if event else colours[topo])
        for col, key in enumerate(("P_ind", "P_form", "P_total")):
            ax = axs[p_n, col]
            ax.set_xscale("log")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(key)
            ax.set_title(topo + (f" {case}" if ncases > 1 else ""), fontsize=8)
            ax.grid(alpha=0.3, which="both")
        axs[p_n, 2].legend(fontsize=6)
    fig.suptitle("periodic sharing (solid, n = share_every) against event-triggered sharing "
                 "(dashed, c0 / c1 / alpha thresholds)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)
