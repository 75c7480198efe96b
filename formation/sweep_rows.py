"""The rows of a sweep, and its outputs: ``D/sweep.json``, ``D/sweep.csv`` and the figures.

One :func:`row` per run (:class:`formation.sweep.RunSpec` plus its summary): identity, the
communication values, indicators, bandwidth, and what :mod:`formation.stability` predicts
(including, in a delay sweep, the critical delay of the run's group), so that
:mod:`formation.plots` only draws. :func:`write_outputs` writes them in ``D``, next to
``D/runs/<name>/`` (summary.json and record.npz of each run, written by whoever ran it).
"""
from __future__ import annotations

import csv
import json
import math
import os

from . import plots, stability
from .results import jsonable
from .sweep import EVENT_KEYS, RunSpec

CSV_COLUMNS = ("name", "topology", "case", "share_every", "delay_frames", "loss", "latency",
               "P_ind", "P_form", "P_total", "frames", "edges",
               "error_msgs_per_s", "error_payload_bytes_per_s", "error_delivered_bytes_per_s",
               "error_delivered_msgs_per_s", "predicted_stable", "spectral_radius", "mode", "error",
               *EVENT_KEYS, "published_fraction", "hold_msgs_per_s", "hold_delivered_bytes_per_s",
               "exchange_delivered_bytes_per_s")


def row(spec: RunSpec, summary: dict) -> dict:
    """One run's row of sweep.json: identity, communication values, indicators, bandwidth, stability.

    ``predicted`` is :func:`formation.stability.predict` of the run (None when out of its range);
    in a sweep over ``delay_frames`` it also holds ``critical_delay``, the first delay the analysis
    predicts unstable for this run's topology, case and other axes, searched up to the largest
    swept delay (:func:`formation.stability.critical_delay_swept`).
    """
    cfg = spec.cfg
    bw = summary.get("bandwidth") or {}
    predicted = stability.predict(cfg)
    if predicted is not None and len(spec.axes.get("delay_frames", ())) > 1:
        predicted["critical_delay"] = stability.critical_delay_swept(cfg, spec.axes["delay_frames"])
    return {
        "name": spec.name,
        "topology": spec.topology,
        "case": spec.case,
        "comm": dict(spec.comm),
        "share_every": cfg["communication"]["share_every"],
        "delay_frames": cfg["communication"]["delay_frames"],
        "loss": cfg["communication"]["loss"],
        "latency": cfg["arena"]["latency"],
        **{k: cfg["communication"][k] for k in EVENT_KEYS},
        "published_fraction": (summary.get("published_fraction") or {}).get("total"),
        "P_ind": _num(summary.get("P_ind")),
        "P_form": _num(summary.get("P_form")),
        "P_total": _num(summary.get("P_total")),
        "frames": summary.get("frames"),
        "per_robot": summary.get("per_robot"),
        "edges": (summary.get("topology") or {}).get("edges"),
        "bandwidth": bw,
        "mode": summary.get("mode"),
        "error": summary.get("error"),
        "wall_time_s": summary.get("wall_time_s"),
        "frames_per_s": summary.get("frames_per_s"),
        "predicted": predicted,
    }


def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def csv_record(r: dict) -> dict:
    """The flat CSV columns of a row (per-robot terms as P_ind_robot<i>)."""
    bw = r.get("bandwidth") or {}
    pred = r.get("predicted") or {}
    out = {k: r.get(k) for k in ("name", "topology", "case", "share_every", "delay_frames", "loss", "latency",
                                 "P_ind", "P_form", "P_total", "frames", "mode", "error",
                                 *EVENT_KEYS, "published_fraction")}
    out["edges"] = bw.get("edges", len(r.get("edges") or []))
    for k in ("error_msgs_per_s", "error_payload_bytes_per_s", "error_delivered_bytes_per_s",
              "error_delivered_msgs_per_s", "hold_msgs_per_s", "hold_delivered_bytes_per_s",
              "exchange_delivered_bytes_per_s"):
        out[k] = bw.get(k)
    out["predicted_stable"] = pred.get("stable")
    out["spectral_radius"] = pred.get("spectral_radius")
    for i, x in enumerate(r.get("per_robot") or []):
        out[f"P_ind_robot{i + 1}"] = x
    return out


def write_outputs(out_dir, rows, run_dirs, figures=True):
    """``D/sweep.json``, ``D/sweep.csv`` and the sweep figures; returns the list of files written.

    ``rows`` are :func:`row` dicts in run order, ``run_dirs`` the matching ``D/runs/<name>``
    folders (their ``record.npz`` feeds the path figures).
    """
    os.makedirs(out_dir, exist_ok=True)
    rows = list(rows)
    run_dirs = [str(d) for d in run_dirs]
    if len(run_dirs) != len(rows):
        raise ValueError(f"write_outputs: {len(rows)} rows but {len(run_dirs)} run folders")
    written = []
    path = os.path.join(out_dir, "sweep.json")
    with open(path + ".tmp", "w") as f:
        json.dump(jsonable({"runs": rows}), f, indent=2)
        f.write("\n")
    os.replace(path + ".tmp", path)
    written.append(path)
    flat = [csv_record(r) for r in rows]
    cols = list(CSV_COLUMNS)
    for rec in flat:
        cols += [k for k in rec if k not in cols]
    path = os.path.join(out_dir, "sweep.csv")
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for rec in flat:
            w.writerow({k: ("" if rec.get(k) is None else rec.get(k)) for k in cols})
    written.append(path)
    if figures:
        written += plots.sweep_figures(out_dir, rows, run_dirs)
    return written
