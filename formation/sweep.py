"""Sweeps: one configuration file, many runs (topologies x cases x communication settings).

A sweep file is a normal run configuration (docs/design.md, "Configuration") plus a ``[sweep]`` table::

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

This module only reads and expands sweep files. Who does the rest:

* :mod:`formation.reference` runs specs in this process (``--runner reference``); the
  supervisor runs them on the distributed system (:mod:`formation.supervisor.process`);
* :mod:`formation.sweep_rows` makes one row per run and writes ``D/sweep.json``,
  ``D/sweep.csv`` and the figures (:mod:`formation.plots`, which only draws);
* :mod:`formation.stability` predicts each row's stability;
* :mod:`formation.report` prints the table and the progress bar;
* :mod:`formation.cli` has the command ``formation sweep``.
"""
from __future__ import annotations

import copy
import itertools
import os
import re
from dataclasses import dataclass, field

from . import config, topology
from .config import ConfigError
from .scenario import topology_label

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
_SAFE = re.compile(r"^[A-Za-z0-9_.\-]+$")


@dataclass
class RunSpec:
    """One run of a sweep."""

    topology: str            # label: preset letter, generator name, or the given / derived label
    case: str                # case name ("base" when the file has no [[sweep.case]])
    comm: dict               # the swept communication values of this run, e.g. {"share_every": 5}
    name: str                # filesystem-safe unique run name, e.g. "B-ic1-share5"
    cfg: dict = field(repr=False)   # fully resolved configuration (experiment.name == name)
    axes: dict = field(default_factory=dict, repr=False)   # every swept axis and its values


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
    config.check_keys("sweep", sw, SWEEP_KEYS)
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
                specs.append(RunSpec(topology=label, case=case["name"], comm=comm, name=name, cfg=cfg,
                                     axes=dict(axes)))
    return base, specs


def _slug(text):
    return re.sub(r"[^A-Za-z0-9_.\-]+", "_", text.replace("->", "to")).strip("_") or "t"


def format_value(value):
    """A swept value as it appears in run names and tables (floats by ``:g``)."""
    return f"{value:g}" if isinstance(value, float) else str(value)


def _run_name(slug, case, axes, comm):
    parts = [slug] + ([case] if case else [])
    for key, values in axes:
        if len(values) > 1:
            parts.append(AXES[key][3] + format_value(comm[key]))
    return "-".join(parts)


def _topologies(sw, base):
    """``[(label, slug, topology_table)]``; the base config's topology when none are listed."""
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
            config.check_keys(where, item, TOPOLOGY_TABLE_KEYS)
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
        config.check_keys(where, item, CASE_KEYS)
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
                check = config.initial if lst == "initial" else config.perturbations
                try:
                    check(copy.deepcopy(item[lst]), base["trajectory"]["robots"])
                except ConfigError as exc:
                    raise ConfigError(f"{where}.{exc}") from None
                case[lst] = copy.deepcopy(item[lst])
        out.append(case)
    return out


def _variant_label(v):
    if v.get("trigger") == "event":
        parts = ["ev"] + [f"{short}_{format_value(v[k])}" for k, short in (("event_c0", "c0"), ("event_c1", "c1"),
                                                                   ("event_alpha", "a")) if k in v]
    else:
        parts = [AXES[k][3] + format_value(v[k]) for k in ("share_every", "delay_frames", "loss") if k in v]
    parts += [f"{k}{format_value(x)}" for k, x in v.items() if k not in AXES and k not in EVENT_KEYS]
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
        config.check_keys(where, item, ["label", *known])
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
            v = config.value(f"sweep.{key}[{n}]", kind, v)
            if v in checked:
                raise ConfigError(f"sweep.{key}[{n}]: duplicate value {format_value(v)}")
            checked.append(v)
        out.append((key, checked))
    return out


def varied_axes(rows) -> list[str]:
    """Communication axes that take more than one value across the rows (or specs' ``comm``)."""
    return [k for k in AXES if len({r[k] for r in rows}) > 1]


def run_dirs(out_dir, specs):
    """``D/runs/<name>`` of each spec."""
    return [os.path.join(str(out_dir), "runs", s.name) for s in specs]
