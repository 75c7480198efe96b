"""Draw a run.mcap as docs/foxglove-layout.json lays it out, at one instant (no Foxglove app needed).

    .venv/bin/formation reference --config experiments/paper-F.toml --out results/paper-F --mcap
    .venv/bin/python tools/mcap_view.py results/paper-F/run.mcap --at 4 --out docs/figures/foxglove-view.png

Everything drawn is read back from the MCAP with the independent `mcap` reader and
`mcap-protobuf-support` (test extras, installed by `make install`): the /scene message at the
chosen time (robots as arrows, references as dots, edges in the scene's colours, reference
paths), the trails of /robot/<i>/pose up to then, the /robot/<i>/error plots, /indicators,
the /links table and /events.
"""
from __future__ import annotations

import argparse
import json
import math
import textwrap
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_protobuf.decoder import DecoderFactory  # noqa: E402


def read(path):
    factory, decoders, out = DecoderFactory(), {}, defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                msg = json.loads(message.data)
            else:
                if schema.name not in decoders:
                    decoders[schema.name] = factory.decoder_for("protobuf", schema)
                msg = decoders[schema.name](message.data)
            out[channel.topic].append((message.log_time / 1e9, msg))
        f.seek(0)
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    return out, meta


def at(series, t):
    """The last message at or before t."""
    best = series[0]
    for item in series:
        if item[0] > t + 1e-9:
            break
        best = item
    return best[1]


def rgba(c):
    return (c.r, c.g, c.b, c.a)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mcap")
    ap.add_argument("--at", type=float, default=4.0, help="experiment time (s) of the 3D view and the table")
    ap.add_argument("--out", default="docs/figures/foxglove-view.png")
    args = ap.parse_args()
    msgs, meta = read(args.mcap)
    summary = json.loads(meta["summary"]["json"])
    m = summary["robots"]
    fig = plt.figure(figsize=(13, 7.2), facecolor="#15171c")
    grid = fig.add_gridspec(4, 5, width_ratios=[1, 1, 1, 1.1, 1.1], hspace=0.55, wspace=0.5)
    dark = dict(facecolor="#1f2229")

    ax = fig.add_subplot(grid[:, :3], **dark)
    ax.set_title(f"3D panel, /scene (top view) at t = {args.at:g} s", color="w", fontsize=10)
    paths_drawn = False
    scene_at = at(msgs["/scene"], args.at)
    for _t, upd in msgs["/scene"]:                 # paths are sent once a second: the latest before t
        if _t > args.at + 1e-9:
            break
        if any(e.id.startswith("path/") for e in upd.entities):
            paths = upd
    for e in paths.entities:
        if e.id.startswith("path/"):
            ln = e.lines[0]
            ax.plot([p.x for p in ln.points], [p.y for p in ln.points], "-", lw=0.8, color=rgba(ln.color))
            paths_drawn = True
    box = []
    for i in range(1, m + 1):
        trail = [(p.pose.position.x, p.pose.position.y) for t, p in msgs[f"/robot/{i}/pose"] if t <= args.at + 1e-9]
        ax.plot(*zip(*trail), "-", lw=1.4, color="w", alpha=0.5)
        box += trail
    colour = {}
    for e in scene_at.entities:
        if e.id == "edges":
            ln = e.lines[0]
            for a, b, ca, cb in zip(ln.points[::2], ln.points[1::2], ln.colors[::2], ln.colors[1::2]):
                xm, ym = (a.x + b.x) / 2, (a.y + b.y) / 2
                ax.plot([a.x, xm], [a.y, ym], "-", lw=2.5, color=rgba(ca))
                ax.plot([xm, b.x], [ym, b.y], "-", lw=2.5, color=rgba(cb))
        elif e.id.startswith("reference/"):
            s = e.spheres[0]
            ax.plot(s.pose.position.x, s.pose.position.y, "o", ms=7, color=rgba(s.color), mec="none")
            box.append((s.pose.position.x, s.pose.position.y))
        elif e.id.startswith("robot/"):
            a = e.arrows[0]
            th = 2 * math.atan2(a.pose.orientation.z, a.pose.orientation.w)
            L = a.shaft_length + a.head_length
            ax.arrow(a.pose.position.x, a.pose.position.y, L * math.cos(th), L * math.sin(th), width=0.012,
                     head_width=0.035, head_length=a.head_length, length_includes_head=True,
                     color=rgba(a.color), zorder=5)
            colour[int(e.id.split("/")[1])] = rgba(a.color)
            txt = e.texts[0]
            ax.text(txt.pose.position.x, txt.pose.position.y + 0.02, txt.text, color="w", fontsize=9, ha="center")
    xs, ys = [x for x, _ in box], [y for _, y in box]
    half = max(max(xs) - min(xs), (max(ys) - min(ys)) * 1.15) / 2 + 0.1
    cx, cy = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half / 1.15, cy + half / 1.15)
    ax.set_aspect("equal")
    ax.tick_params(colors="#aaa", labelsize=8)
    ax.set_xlabel("x [m] (frame world)", color="#aaa", fontsize=8)
    ax.set_ylabel("y [m]", color="#aaa", fontsize=8)
    assert paths_drawn

    ax = fig.add_subplot(grid[:2, 3:], **dark)
    ax.set_title("/robot/<i>/error: e_x (solid), e_y (dashed) [m]", color="w", fontsize=9)
    for i in range(1, m + 1):
        ser = msgs[f"/robot/{i}/error"]
        ax.plot([t for t, _ in ser], [e["e_x"] for _, e in ser], "-", lw=1, label=f"robot {i}", color=colour.get(i))
        ax.plot([t for t, _ in ser], [e["e_y"] for _, e in ser], "--", lw=1, color=colour.get(i))
    ax.axvline(args.at, color="#888", lw=0.8)
    ax.legend(fontsize=7, facecolor="#1f2229", labelcolor="w", ncol=2)

    ax = fig.add_subplot(grid[2, 3:], **dark)
    ax.set_title("/indicators (running)", color="w", fontsize=9)
    ind = msgs["/indicators"]
    for k in ("P_ind", "P_form", "P_total"):
        ax.plot([t for t, _ in ind], [x[k] for _, x in ind], lw=1, label=k)
    ax.axvline(args.at, color="#888", lw=0.8)
    ax.legend(fontsize=7, facecolor="#1f2229", labelcolor="w", ncol=3)
    for a in fig.axes[1:]:
        a.tick_params(colors="#aaa", labelsize=7)
        a.set_xlabel("t [s]", color="#aaa", fontsize=7)

    ax = fig.add_subplot(grid[3, 3], **dark)
    ax.axis("off")
    w = at(msgs["/links"], args.at)
    rows = [[x["link"], f"{x['msgs_per_s']:.0f}", f"{x['bytes_per_s']:.0f}"] for x in w["links"]] or [["-", "", ""]]
    table = ax.table(cellText=rows, colLabels=["link", "msg/s", "B/s"], loc="upper center", cellLoc="right")
    table.auto_set_font_size(False)
    table.set_fontsize(7)
    for cell in table.get_celld().values():
        cell.set_facecolor("#1f2229")
        cell.set_edgecolor("#444")
        cell.get_text().set_color("w")
    ax.set_title(f"/links [{w['t0']:g}, {w['t1']:g}) s", color="w", fontsize=9)

    ax = fig.add_subplot(grid[3, 4], **dark)
    ax.axis("off")
    ax.set_title("/events", color="w", fontsize=9)
    lines = [textwrap.fill(f"{t:.2f} s  {e.message}", 34, subsequent_indent="  ")
             for t, e in msgs["/events"]][:6] or ["(none)"]
    ax.text(0, 1, "\n".join(lines), color="w", fontsize=7, va="top", family="monospace", transform=ax.transAxes)
    cfg = json.loads(meta["config"]["json"])
    fig.suptitle(f"run.mcap of {cfg['experiment']['name']!r}: topology {summary['topology']['label']}, "
                 f"{m} robots, {summary['frames']} frames; P_total {summary['P_total']:.4f}", color="w", fontsize=11)
    fig.savefig(args.out, dpi=100, facecolor=fig.get_facecolor())
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
