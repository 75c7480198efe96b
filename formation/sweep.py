"""Sweeps: one configuration file, many runs (topologies x cases x communication settings).

A sweep file is a normal run configuration (DESIGN section 6) plus a ``[sweep]`` table::

    [sweep]
    topologies = ["A", "B", "C"]     # preset letters, generator names ("ring", "star", ...),
                                     # edge lists (["1->2", "2->3"]) or tables
                                     # {label = "pair", edges = ["1->2"]} / {generator = "k-nearest", k = 2}
    share_every  = [1, 5]            # optional communication axes (full cross product):
    delay_frames = [0, 10]           #   [communication] share_every / delay_frames / loss
    loss         = [0.0, 0.2]
    latency      = [0.0, 0.1]        #   [arena] latency (s)

    [[sweep.comm]]                   # optional communication variants (a further axis, before the
    label = "ev2"                    #   ones above): each a partial [communication] table, e.g.
    trigger = "event"                #   periodic {share_every = 5} against event-triggered sharing;
    event_c0 = 0.002                 #   label optional (default from the keys: "share5", "ev-c0_0.002")

    [[sweep.case]]                   # optional; without cases there is one case, "base"
    name = "ic1"
    description = "robot 1 starts behind"          # optional, for figure titles
    initial = [{robot = 1, offset = [-0.15, 0.0, 0.0]}]     # replaces the top-level [[initial]]
    perturbation = [{t = 5.0, robot = 2, offset = [0.0, 0.1, 0.0]}]   # replaces [[perturbation]]

Each run is a :class:`RunSpec` whose ``cfg`` is a fully resolved configuration with
``experiment.name`` set to the run's name, e.g. ``B-ic1`` or ``B-ic1-share5``.
Runs are ordered case, then topology, then the communication axes (last axis fastest).

Outputs (:func:`write_outputs`) of a sweep in ``D``: ``D/runs/<name>/`` (summary.json and
record.npz of each run, written by whoever ran it), ``D/sweep.json`` (``{"runs": [row, ...]}``,
one :func:`row` per run), ``D/sweep.csv`` and the figures of :mod:`formation.plots`.

The command ``formation sweep --config F --out D [--runner distributed|reference]`` is
registered by :func:`add_sweep_parser`.
"""
from __future__ import annotations

import copy
import csv
import itertools
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field

from . import config, topology
from .config import ConfigError

#: communication axes: sweep key -> (table, key in that table, validation kind, run-name prefix).
AXES = {
    "share_every": ("communication", "share_every", "int+", "share"),
    "delay_frames": ("communication", "delay_frames", "int0", "delay"),
    "loss": ("communication", "loss", "prob", "loss"),
    "latency": ("arena", "latency", "float0", "lat"),
}
SWEEP_KEYS = ("topologies", "case", "comm", *AXES)
#: event-trigger keys a row carries (they vary through [[sweep.comm]] variants).
EVENT_KEYS = ("trigger", "event_c0", "event_c1", "event_alpha")
CASE_KEYS = ("name", "description", "initial", "perturbation")
TOPOLOGY_TABLE_KEYS = ("label", "preset", "edges", "generator", "k")
MAX_RUNS = 10_000
#: rows compute the stability verdict of the delayed sampled loop up to this delay (frames);
#: the eigenvalue problem grows as 8 (d + 1) (about 0.3 s at 120 frames, on one BLAS thread).
STABILITY_MAX_DELAY = 120
_SAFE = re.compile(r"^[A-Za-z0-9_.\-]+$")


@dataclass
class RunSpec:
    """One run of a sweep."""

    topology: str            # label: preset letter, generator name, or the given / derived label
    case: str                # case name ("base" when the file has no [[sweep.case]])
    comm: dict               # the swept communication values of this run, e.g. {"share_every": 5}
    name: str                # filesystem-safe unique run name, e.g. "B-ic1-share5"
    cfg: dict = field(repr=False)   # fully resolved configuration (experiment.name == name)


# ---------------------------------------------------------------- loading and expansion
def load_sweep(path):
    """``(base_cfg, specs)`` from a sweep file; ConfigError (one line naming the key) on any problem.

    A file without a ``[sweep]`` table is a sweep of one run.
    """
    return expand(config.read_raw(path))


def expand(raw: dict):
    """``(base_cfg, specs)`` from a parsed TOML document (see :func:`load_sweep`)."""
    base = config.resolve(raw, extra_tables=("sweep",))
    sw = raw.get("sweep", {})
    if not isinstance(sw, dict):
        raise ConfigError(f"sweep: expected a table [sweep], got {sw!r}")
    for key in sw:
        if key not in SWEEP_KEYS:
            raise ConfigError(f"sweep.{key}: unknown key (known: {', '.join(SWEEP_KEYS)})")
    topologies = _topologies(sw, base)
    cases = _cases(sw, base)
    axes = _axes(sw)
    variants = _comm_variants(sw, base)
    combos = list(itertools.product(*(values for _, values in axes)))
    total = len(topologies) * len(cases) * len(combos) * len(variants)
    if total > MAX_RUNS:
        raise ConfigError(f"sweep: {total} runs in the cross product; at most {MAX_RUNS}")
    specs, names = [], set()
    for case in cases:
        for label, slug, ttable in topologies:
            for (vlabel, variant), combo in itertools.product(variants, combos):
                comm = {key: value for (key, _), value in zip(axes, combo)}
                name = _run_name(slug, case["name"] if case["named"] else None, axes, comm)
                if vlabel is not None:
                    name = f"{slug}-{case['name']}-{vlabel}" if case["named"] else f"{slug}-{vlabel}"
                    name += name_tail if (name_tail := _run_name("", None, axes, comm)) else ""
                if name in names:
                    raise ConfigError(f"sweep: two runs would both be named {name!r}; rename a case or topology")
                names.add(name)
                overrides = {"topology": copy.deepcopy(ttable), "experiment": {"name": name},
                             "communication": dict(variant), "arena": {}}
                for key, value in comm.items():
                    table, k = AXES[key][0], AXES[key][1]
                    overrides[table][k] = value
                comm = {**variant, **comm}
                for lst in ("initial", "perturbation"):
                    if case[lst] is not None:
                        overrides[lst] = copy.deepcopy(case[lst])
                cfg = config.with_overrides(base, **overrides)
                specs.append(RunSpec(topology=label, case=case["name"], comm=comm, name=name, cfg=cfg))
    return base, specs


def _slug(text):
    return re.sub(r"[^A-Za-z0-9_.\-]+", "_", text.replace("->", "to")).strip("_") or "t"


def _fmt(value):
    return f"{value:g}" if isinstance(value, float) else str(value)


def _run_name(slug, case, axes, comm):
    parts = [slug] + ([case] if case else [])
    for key, values in axes:
        if len(values) > 1:
            parts.append(AXES[key][3] + _fmt(comm[key]))
    return "-".join(parts)


def _topologies(sw, base):
    """``[(label, slug, topology_table)]``; the base config's topology when none are listed."""
    from .scenario import topology_label
    if "topologies" not in sw:
        t = {k: v for k, v in base["topology"].items() if v is not None}
        label = topology_label(base)
        return [(label, _slug(label), t)]
    items = sw["topologies"]
    if not isinstance(items, list) or not items:
        raise ConfigError(f"sweep.topologies: expected a non-empty list, got {items!r}")
    out, seen = [], {}
    for n, item in enumerate(items):
        where = f"sweep.topologies[{n}]"
        label = None
        if isinstance(item, str):
            if item in topology.PRESETS:
                t = {"preset": item}
            elif item in topology.GENERATORS:
                t = {"generator": item}
            else:
                raise ConfigError(f"{where}: unknown topology {item!r}; expected a preset "
                                  f"({', '.join(sorted(topology.PRESETS))}), a generator "
                                  f"({', '.join(topology.GENERATORS)}), a list of \"j->i\" edges or a table")
        elif isinstance(item, list):
            t = {"edges": item}
        elif isinstance(item, dict):
            for key in item:
                if key not in TOPOLOGY_TABLE_KEYS:
                    raise ConfigError(f"{where}.{key}: unknown key (known: {', '.join(TOPOLOGY_TABLE_KEYS)})")
            t = {k: v for k, v in item.items() if k != "label"}
            if "label" in item:
                label = item["label"]
                if not isinstance(label, str) or not label.strip():
                    raise ConfigError(f"{where}.label: expected a non-empty string, got {label!r}")
            if not any(k in t for k in ("preset", "edges", "generator")):
                raise ConfigError(f"{where}: give one of preset, edges, generator")
        else:
            raise ConfigError(f"{where}: expected a preset letter, generator name, edge list or table, got {item!r}")
        try:
            cfg = config.with_overrides(base, topology=t)
        except ConfigError as exc:
            raise ConfigError(_topology_error(where, item, str(exc))) from None
        if label is None:
            label = topology_label(cfg)
        if label in seen:
            raise ConfigError(f"{where}: duplicate topology {label!r} (also sweep.topologies[{seen[label]}])")
        seen[label] = n
        out.append((label, _slug(label), {k: v for k, v in cfg["topology"].items() if v is not None}))
    slugs = [s for _, s, _ in out]
    for n, s in enumerate(slugs):
        if s in slugs[:n]:
            raise ConfigError(f"sweep.topologies[{n}]: its run-name part {s!r} clashes with "
                              f"sweep.topologies[{slugs.index(s)}]; give it a label")
    return out


def _topology_error(where, item, msg):
    """Re-address a ``topology...`` message of config.resolve to the sweep entry at fault."""
    if isinstance(item, list) and msg.startswith("topology.edges"):
        return where + msg[len("topology.edges"):]          # "[1]: edge ..." or ": expected ..."
    if msg.startswith("topology."):
        return f"{where}.{msg[len('topology.'):]}"
    return f"{where}: {msg.removeprefix('topology: ')}"


def _cases(sw, base):
    """``[{"name", "description", "initial", "perturbation", "named"}]`` (lists raw, validated)."""
    if "case" not in sw:
        return [{"name": "base", "description": "", "initial": None, "perturbation": None, "named": False}]
    items = sw["case"]
    if not isinstance(items, list) or not items:
        raise ConfigError(f"sweep.case: expected an array of tables [[sweep.case]], got {items!r}")
    out, seen = [], {}
    for n, item in enumerate(items):
        where = f"sweep.case[{n}]"
        if not isinstance(item, dict):
            raise ConfigError(f"{where}: expected a table, got {item!r}")
        for key in item:
            if key not in CASE_KEYS:
                raise ConfigError(f"{where}.{key}: unknown key (known: {', '.join(CASE_KEYS)})")
        if "name" not in item:
            raise ConfigError(f"{where}: needs a name")
        name = item["name"]
        if not isinstance(name, str) or not _SAFE.match(name):
            raise ConfigError(f"{where}.name: expected a name of letters, digits, '.', '_' or '-' "
                              f"(it becomes part of a folder name), got {name!r}")
        if name in seen:
            raise ConfigError(f"{where}.name: duplicate case name {name!r} (also sweep.case[{seen[name]}])")
        seen[name] = n
        desc = item.get("description", "")
        if not isinstance(desc, str):
            raise ConfigError(f"{where}.description: expected a string, got {desc!r}")
        case = {"name": name, "description": desc, "initial": None, "perturbation": None, "named": True}
        for lst in ("initial", "perturbation"):
            if lst in item:
                check = config._initial if lst == "initial" else config._perturbations
                try:
                    check(copy.deepcopy(item[lst]), base["trajectory"]["robots"])
                except ConfigError as exc:
                    raise ConfigError(f"{where}.{exc}") from None
                case[lst] = copy.deepcopy(item[lst])
        out.append(case)
    return out


def _variant_label(v):
    if v.get("trigger") == "event":
        parts = ["ev"] + [f"{short}_{_fmt(v[k])}" for k, short in (("event_c0", "c0"), ("event_c1", "c1"),
                                                                   ("event_alpha", "a")) if k in v]
    else:
        parts = [AXES[k][3] + _fmt(v[k]) for k in ("share_every", "delay_frames", "loss") if k in v]
    parts += [f"{k}{_fmt(x)}" for k, x in v.items() if k not in AXES and k not in EVENT_KEYS]
    return _slug("-".join(parts) or "base")


def _comm_variants(sw, base):
    """``[(label, partial [communication] table)]`` of ``[[sweep.comm]]``; ``[(None, {})]`` without it."""
    if "comm" not in sw:
        return [(None, {})]
    items = sw["comm"]
    if not isinstance(items, list) or not items:
        raise ConfigError(f"sweep.comm: expected an array of tables [[sweep.comm]], got {items!r}")
    known = list(config.SCHEMA["communication"])
    out, seen = [], {}
    for n, item in enumerate(items):
        where = f"sweep.comm[{n}]"
        if not isinstance(item, dict):
            raise ConfigError(f"{where}: expected a table, got {item!r}")
        for key in item:
            if key != "label" and key not in known:
                raise ConfigError(f"{where}.{key}: unknown key (known: label, {', '.join(known)})")
        variant = {k: v for k, v in item.items() if k != "label"}
        try:
            resolved = config.with_overrides(base, communication=variant)["communication"]
        except ConfigError as exc:
            msg = str(exc)
            raise ConfigError(f"{where}.{msg[len('communication.'):]}" if msg.startswith("communication.")
                              else f"{where}: {msg}") from None
        variant = {k: resolved[k] for k in variant}
        label = item.get("label", _variant_label(variant))
        if not isinstance(label, str) or not _SAFE.match(label):
            raise ConfigError(f"{where}.label: expected letters, digits, '.', '_' or '-' "
                              f"(it becomes part of a folder name), got {label!r}")
        if label in seen:
            raise ConfigError(f"{where}: duplicate variant {label!r} (also sweep.comm[{seen[label]}]); give it a label")
        seen[label] = n
        out.append((label, variant))
    return out


def _axes(sw):
    """``[(key, [values])]`` of the communication axes given, in AXES order."""
    out = []
    for key, (_table, _k, kind, _prefix) in AXES.items():
        if key not in sw:
            continue
        values = sw[key]
        if not isinstance(values, list) or not values:
            raise ConfigError(f"sweep.{key}: expected a non-empty list of values, got {values!r}")
        checked = []
        for n, v in enumerate(values):
            v = config._value(f"sweep.{key}[{n}]", kind, v)
            if v in checked:
                raise ConfigError(f"sweep.{key}[{n}]: duplicate value {_fmt(v)}")
            checked.append(v)
        out.append((key, checked))
    return out


# ---------------------------------------------------------------- running (reference) and rows
def run_reference(spec: RunSpec, progress=None):
    """Run one spec in this process with the reference loop: ``(summary, record)``.

    The summary is :func:`formation.results.summarize`'s, as ``formation reference`` writes it.
    ``progress(k, l)`` is passed on to :func:`formation.simulation.simulate`.
    """
    from . import results, scenario, simulation
    sc = scenario.build(spec.cfg)
    t0 = time.perf_counter()
    rec = simulation.simulate(sc, progress=progress)
    wall = time.perf_counter() - t0
    summary = results.summarize(rec, sc, mode="reference", wall_time_s=wall,
                                frames_per_s=sc.frames / wall if wall > 0 else None)
    return summary, rec


_stability_cache: dict = {}
_blas = []


def _blas_threads():
    """``(get, set)`` of numpy's bundled OpenBLAS thread count, or None (best effort, via ctypes)."""
    if not _blas:
        found = None
        try:
            import ctypes
            import glob
            import numpy
            for lib in glob.glob(os.path.join(os.path.dirname(numpy.__file__) + ".libs", "*openblas*.so*")):
                handle = ctypes.CDLL(lib)
                for prefix in ("scipy_openblas", "openblas"):
                    for suffix in ("64_", ""):
                        get = getattr(handle, f"{prefix}_get_num_threads{suffix}", None)
                        put = getattr(handle, f"{prefix}_set_num_threads{suffix}", None)
                        if get is not None and put is not None:
                            put.argtypes = [ctypes.c_int]
                            found = (get, put)
                            break
                    if found:
                        break
                if found:
                    break
        except Exception:
            found = None
        _blas.append(found)
    return _blas[0]


class _OneBlasThread:
    """Run small eigenvalue problems on one OpenBLAS thread: on a machine whose cores are busy (the
    supervisor shares them with the tracker and agents) a threaded 200 x 200 eig is 10-50 times slower."""

    def __enter__(self):
        self.api, self.old = _blas_threads(), None
        if self.api:
            try:
                self.old = int(self.api[0]())
                self.api[1](1)
            except Exception:
                self.api = None
        return self

    def __exit__(self, *exc):
        if self.api and self.old:
            self.api[1](self.old)
        return False


def predicted_stability(cfg) -> dict | None:
    """Verdict of :func:`formation.stability.analyse` for a run's graph, gains, frame period and delay.

    The model covers ``delay_frames`` only (share_every 1, no loss, no camera latency). None beyond
    :data:`STABILITY_MAX_DELAY` frames (too slow to compute per row).
    """
    from . import scenario, stability
    from .controller import Gains
    delay = cfg["communication"]["delay_frames"]
    if delay > STABILITY_MAX_DELAY or cfg["trajectory"]["robots"] > 64:
        return None
    A = scenario.adjacency(cfg)
    g = cfg["gains"]
    dt = scenario.frame_period(cfg)
    key = (A.tobytes(), A.shape, tuple(tuple(g[k]) for k in ("kp", "kd", "kp_coupling", "kd_coupling")), dt, delay)
    if key not in _stability_cache:
        with _OneBlasThread():
            v = stability.analyse(A, Gains.from_config(g), dt, delay)
        _stability_cache[key] = {"delay_frames": delay, "stable": v["stable"],
                                 "continuous_stable": v["continuous"]["stable"],
                                 "spectral_radius": v["discrete"]["spectral_radius"]}
    return dict(_stability_cache[key])


def critical_delay(cfg, delays) -> int | None:
    """Smallest delay (frames) at which :func:`formation.stability.analyse` says the sampled loop
    is unstable, searched up to ``max(delays)``: the swept delays first, then every delay between
    the last stable swept one and the first unstable one. Equal to
    :func:`formation.stability.critical_delay` whenever the loop is stable at every unswept delay
    below the last stable swept one (spectral radius grows with delay for the graphs used here)."""
    swept = sorted(set(int(d) for d in delays))
    lo = -1
    for d in swept:
        v = predicted_stability(config.with_overrides(cfg, communication={"delay_frames": d}))
        if v is None:
            return None
        if not v["stable"]:
            for e in range(lo + 1, d):
                w = predicted_stability(config.with_overrides(cfg, communication={"delay_frames": e}))
                if w is not None and not w["stable"]:
                    return e
            return d
        lo = d
    return None


def row(spec: RunSpec, summary: dict) -> dict:
    """One run's row of sweep.json: identity, communication values, indicators, bandwidth, stability."""
    cfg = spec.cfg
    bw = summary.get("bandwidth") or {}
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
        "predicted": predicted_stability(cfg),
    }


def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# ---------------------------------------------------------------- outputs
CSV_COLUMNS = ("name", "topology", "case", "share_every", "delay_frames", "loss", "latency",
               "P_ind", "P_form", "P_total", "frames", "edges",
               "error_msgs_per_s", "error_payload_bytes_per_s", "error_delivered_bytes_per_s",
               "error_delivered_msgs_per_s", "predicted_stable", "spectral_radius", "mode", "error",
               *EVENT_KEYS, "published_fraction", "hold_msgs_per_s", "hold_delivered_bytes_per_s",
               "exchange_delivered_bytes_per_s")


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
    from .results import _jsonable
    os.makedirs(out_dir, exist_ok=True)
    rows = list(rows)
    run_dirs = [str(d) for d in run_dirs]
    if len(run_dirs) != len(rows):
        raise ValueError(f"write_outputs: {len(rows)} rows but {len(run_dirs)} run folders")
    written = []
    path = os.path.join(out_dir, "sweep.json")
    with open(path + ".tmp", "w") as f:
        json.dump(_jsonable({"runs": rows}), f, indent=2)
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
        from . import plots
        written += plots.sweep_figures(out_dir, rows, run_dirs)
    return written


def varied_axes(rows) -> list[str]:
    """Communication axes that take more than one value across the rows."""
    return [k for k in AXES if len({r[k] for r in rows}) > 1]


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
        cells = [str(r["topology"]), str(r["case"]), *(_fmt(r[a]) for a in axes), *(_fmt(r.get(k)) for k in ekeys)]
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
        cells = [str(r["topology"]), str(r["case"]), *(_fmt(r[a]) for a in axes), *(_fmt(r.get(k)) for k in ekeys)]
        cells += ["-" if r.get(k) is None else f"{r[k]:.4f}" for k in ("P_ind", "P_form", "P_total")]
        cells.append("-" if bw is None else f"{bw:.0f}")
        cells += _event_cells(r, eextra)
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


# ---------------------------------------------------------------- progress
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


# ---------------------------------------------------------------- the subcommand


def run_dirs(out_dir, specs):
    return [os.path.join(str(out_dir), "runs", s.name) for s in specs]


def run_sweep_reference(specs, out_dir, progress=None, figures=True, mcap=False):
    """Every spec with :func:`run_reference`, written to ``D/runs/<name>/``; returns the summaries."""
    from . import results
    from .scenario import frame_count
    summaries = []
    total = len(specs)
    for n, (spec, d) in enumerate(zip(specs, run_dirs(out_dir, specs))):
        if progress is not None:
            progress(n, spec.name, 0, frame_count(spec.cfg))
        hook = (lambda k, l, _n=n, _s=spec: progress(_n, _s.name, k + 1, l)) if progress is not None else None
        summary, rec = run_reference(spec, progress=hook)
        results.write_all(d, rec, summary, figures=figures, mcap=mcap)
        summaries.append(summary)
        if progress is not None:
            progress(n + 1, spec.name)
    assert len(summaries) == total
    return summaries


def _distributed(args):
    """The sweep on the Zenoh system: :func:`formation.launch.run_sweep` starts router, tracker and
    agents once, and the supervisor runs every spec, writing ``D/runs/<name>/`` and the sweep
    outputs itself. Returns its exit code."""
    from . import launch
    return launch.run_sweep(args.config, args.out, mcap=args.mcap, secure=getattr(args, "secure", False))


def cmd_sweep(args):
    base, specs = load_sweep(args.config)
    print(f"sweep {args.config}: {len(specs)} run(s), runner {args.runner}, output {args.out}",
          file=sys.stderr, flush=True)
    if args.runner == "distributed":
        return _distributed(args)
    bar = ProgressBar(len(specs))
    try:
        summaries = run_sweep_reference(specs, args.out, bar, figures=not args.no_run_figures, mcap=args.mcap)
    finally:
        bar.close()
    rows = [row(s, summ) for s, summ in zip(specs, summaries)]
    write_outputs(args.out, rows, run_dirs(args.out, specs), figures=not args.no_figures)
    print(format_table(rows))
    print(f"wrote {os.path.join(args.out, 'sweep.json')}, sweep.csv and figures", file=sys.stderr)
    return 1 if any(r.get("error") for r in rows) else 0


def add_sweep_parser(sub):
    """Register ``formation sweep`` on an argparse subparsers object; returns the parser."""
    p = sub.add_parser("sweep", help="run every combination of a sweep file (topologies x cases x communication)")
    p.add_argument("--config", required=True, help="sweep file: a run configuration plus a [sweep] table")
    p.add_argument("--out", required=True, help="output folder D (D/runs/<name>/, D/sweep.json, D/sweep.csv, figures)")
    p.add_argument("--runner", choices=("distributed", "reference"), default="distributed",
                   help="distributed: the Zenoh system (formation.launch); reference: in-process oracle")
    p.add_argument("--no-figures", action="store_true", help="skip the sweep figures")
    p.add_argument("--secure", action="store_true",
                   help="distributed runner: throwaway keys, every role over mutual TLS with access control")
    p.add_argument("--no-run-figures", action="store_true",
                   help="skip each run's paths.png / errors.png (reference runner)")
    p.add_argument("--mcap", action="store_true", help="also write D/runs/<name>/run.mcap for every run")
    p.set_defaults(func=cmd_sweep)
    return p


def main(argv=None):
    """``python -m formation.sweep ...`` (same as ``formation sweep ...``)."""
    import argparse
    parser = argparse.ArgumentParser(prog="formation sweep")
    sub = parser.add_subparsers(dest="command", required=True)
    add_sweep_parser(sub)
    args = parser.parse_args(["sweep", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"formation: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
