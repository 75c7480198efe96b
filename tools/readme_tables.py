"""Print the README's result tables from the sweep outputs of `make demo`.

    .venv/bin/python tools/readme_tables.py [results]

Reads results/{scenario1,scenario2,comm-share,comm-delay}/sweep.json, and comm-event and
comm-event-noise when present. tests/test_docs.py renders the same tables (with the reference
runner) and checks the README's against them.
"""
import json
import os
import sys


def load(root, name):
    with open(os.path.join(root, name, "sweep.json")) as f:
        return json.load(f)["runs"]


def _line(cells):
    return "| " + " | ".join(cells) + " |"


def wide(runs):
    """Topologies down, indicator x case across (scenario 1)."""
    cases = list(dict.fromkeys(r["case"] for r in runs))
    topos = list(dict.fromkeys(r["topology"] for r in runs))
    by = {(r["topology"], r["case"]): r for r in runs}
    head = ["topology", "edges", "delivered B/s"] + [f"{k} {c}" for k in ("P_ind", "P_form", "P_total") for c in cases]
    out = [_line(head), "|---|" + "|".join(["---:"] * (len(head) - 1)) + "|"]
    for t in topos:
        first = by[(t, cases[0])]
        cells = [t, str(first["bandwidth"]["edges"]), f"{first['bandwidth']['error_delivered_bytes_per_s']:.0f}"]
        for k in ("P_ind", "P_form", "P_total"):
            for c in cases:
                cells.append(f"{by[(t, c)][k]:.4f}")
        out.append(_line(cells))
    return "\n".join(out)


def simple(runs, axis=None):
    """One row per run (scenario 2, the sharing sweep)."""
    head = ["topology"] + ([axis] if axis else []) + ["P_ind", "P_form", "P_total", "delivered B/s"]
    out = [_line(head), "|---|" + "|".join(["---:"] * (len(head) - 1)) + "|"]
    for r in runs:
        cells = [r["topology"]] + ([str(r[axis])] if axis else [])
        cells += [f"{r[k]:.4f}" for k in ("P_ind", "P_form", "P_total")]
        cells.append(f"{r['bandwidth']['error_delivered_bytes_per_s']:.0f}")
        out.append(_line(cells))
    return "\n".join(out)


def delay(runs):
    """P_total, topologies down, delay across (the delay sweep)."""
    delays = list(dict.fromkeys(r["delay_frames"] for r in runs))
    out = ["| topology | " + " | ".join(f"d = {d}" for d in delays) + " |",
           "|---|" + "|".join(["---:"] * len(delays)) + "|"]
    for t in dict.fromkeys(r["topology"] for r in runs):
        out.append(f"| {t} | " + " | ".join(f"{r['P_total']:.4f}" for r in runs if r["topology"] == t) + " |")
    return "\n".join(out)


def render(runs, kind, axis=None):
    """The table of one sweep: ``kind`` is wide, simple, delay or event."""
    if kind == "wide":
        return wide(runs)
    if kind == "simple":
        return simple(runs, axis)
    if kind == "delay":
        return delay(runs)
    if kind == "event":
        return event(runs)
    raise ValueError(f"unknown table kind {kind!r}")


def sharing_label(r):
    if r.get("trigger") != "event":
        return f"periodic n = {r['share_every']}"
    label = f"event c0 = {1000 * r['event_c0']:g} mm"
    if r.get("event_c1"):
        label += f" + {100 * r['event_c1']:g} cm·e^(−{r['event_alpha']:g} t)"
    return label


def event(runs):
    """Periodic against event-triggered sharing: published fraction, indicators, error and marker bytes."""
    out = ["| topology | sharing | sent | P_ind | P_form | P_total | error B/s | + markers B/s |",
           "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in runs:
        bw = r["bandwidth"]
        pf = r.get("published_fraction")
        out.append(f"| {r['topology']} | {sharing_label(r)} | {'-' if pf is None else f'{100 * pf:.1f}%'} | "
                   + " | ".join(f"{r[k]:.4f}" for k in ("P_ind", "P_form", "P_total"))
                   + f" | {bw['error_delivered_bytes_per_s']:.0f} | {bw.get('hold_delivered_bytes_per_s', 0):.0f} |")
    return "\n".join(out)


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else "results"
    print("## scenario1\n")
    print(wide(load(root, "scenario1")))
    print("\n## scenario2\n")
    print(simple(load(root, "scenario2")))
    print("\n## comm-share\n")
    print(simple(load(root, "comm-share"), "share_every"))
    print("\n## comm-delay (P_total)\n")
    print(delay(load(root, "comm-delay")))
    for name in ("comm-event", "comm-event-noise"):
        if os.path.exists(os.path.join(root, name, "sweep.json")):
            print(f"\n## {name}\n")
            print(event(load(root, name)))


if __name__ == "__main__":
    main()
