"""The run configuration (DESIGN section 6): load, validate, resolve defaults.

``load(path)`` returns the resolved configuration as a plain dict (every key
present, JSON- and msgpack-serialisable), which is what travels to the other
processes and into ``summary.json``. Every problem raises :class:`ConfigError`
with one line naming the key at fault, before anything starts.
"""
from __future__ import annotations

import copy
import math
import re
import tomllib

from . import topology, trajectory, unicycle


class ConfigError(ValueError):
    """A configuration problem; the message names the key at fault."""


_FLEET = re.compile(r"^[A-Za-z0-9_\-]+$")

# table -> key -> (kind, default). kinds: float+ (>0), float0 (>=0), prob (0<=p<1), int+, int0, str,
# mode, gain (>=0, scalar or [x, y]), seed, fleet, kind, trigger ("periodic" or "event").
SCHEMA = {
    "experiment": {
        "name": ("str", "experiment"),
        "duration": ("float+", 60.0),
        "mode": ("mode", "lockstep"),
        "seed": ("int0", 1),
        "fleet": ("fleet", "demo"),
        "mu_ind": ("float0", 1.0),
        "mu_form": ("float0", 1.0),
    },
    "arena": {
        "camera_rate": ("float+", 30.0),
        "noise_position": ("float0", 0.0),
        "noise_heading": ("float0", 0.0),
        "latency": ("float0", 0.0),
        "dropout": ("prob", 0.0),
        "wheel_speed_max": ("float0", unicycle.WHEEL_SPEED_MAX),
        "axle_length": ("float+", unicycle.AXLE_LENGTH),
    },
    "gains": {
        "kp": ("gain", 1.0),
        "kd": ("gain", 2.0),
        "kp_coupling": ("gain", 4.0),
        "kd_coupling": ("gain", 1.0),
    },
    "topology": {
        "preset": ("str", None),
        "edges": ("edges", None),
        "generator": ("str", None),
        "k": ("int+", 1),
    },
    "trajectory": {
        "kind": ("kind", "platoon-rectangle"),
        "robots": ("int+", 4),
        "speed": ("float+", 0.09),
        "length_x": ("float0", 1.0),
        "length_y": ("float0", 0.5),
        "corner_radius": ("float+", 0.25),
        "spacing": ("float0", 0.1),
        "radius": ("float+", 0.5),
    },
    "communication": {
        "share_every": ("int+", 1),
        "delay_frames": ("int0", 0),
        "loss": ("prob", 0.0),
        "trigger": ("trigger", "periodic"),
        "event_c0": ("float0", 0.0),
        "event_c1": ("float0", 0.0),
        "event_alpha": ("float0", 0.0),
    },
}
TABLES = set(SCHEMA) | {"initial", "perturbation"}
MAX_ROBOTS = 100_000
#: frames x robots of one run; the per-frame record holds ~20 float64 per robot and frame (8 GB here).
MAX_FRAME_ROBOTS = 50_000_000


def _is_number(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _number(where, x, kind):
    if not _is_number(x):
        raise ConfigError(f"{where}: expected a number, got {x!r}")
    if not math.isfinite(x):
        raise ConfigError(f"{where}: must be finite, got {x!r}")
    x = float(x)
    if kind == "float+" and x <= 0:
        raise ConfigError(f"{where}: must be > 0, got {x!r}")
    if kind in ("float0", "gain") and x < 0:
        raise ConfigError(f"{where}: must be >= 0, got {x!r}" + (" (negative gain)" if kind == "gain" else ""))
    if kind == "prob" and not 0 <= x < 1:
        raise ConfigError(f"{where}: must be a probability in [0, 1), got {x!r}")
    return x


def _integer(where, x, minimum):
    if isinstance(x, bool) or not isinstance(x, int):
        raise ConfigError(f"{where}: expected an integer, got {x!r}")
    if x < minimum:
        raise ConfigError(f"{where}: must be >= {minimum}, got {x!r}")
    return x


def _value(where, kind, x):
    if kind in ("float+", "float0", "prob"):
        return _number(where, x, kind)
    if kind == "int+":
        return _integer(where, x, 1)
    if kind == "int0":
        return _integer(where, x, 0)
    if kind == "gain":
        if isinstance(x, list):
            if len(x) != 2:
                raise ConfigError(f"{where}: a per-axis gain is [x, y], got {len(x)} values")
            return [_number(f"{where}[{n}]", v, "gain") for n, v in enumerate(x)]
        v = _number(where, x, "gain")
        return [v, v]
    if kind in ("str", "mode", "fleet", "kind", "trigger"):
        if not isinstance(x, str):
            raise ConfigError(f"{where}: expected a string, got {x!r}")
        if kind == "mode" and x not in ("lockstep", "realtime"):
            raise ConfigError(f"{where}: must be \"lockstep\" or \"realtime\", got {x!r}")
        if kind == "trigger" and x not in ("periodic", "event"):
            raise ConfigError(f"{where}: must be \"periodic\" or \"event\", got {x!r}")
        if kind == "fleet" and not _FLEET.match(x):
            raise ConfigError(f"{where}: must be letters, digits, '-' or '_' (it is a Zenoh key part), got {x!r}")
        if kind == "kind" and x not in trajectory.KINDS:
            raise ConfigError(f"{where}: unknown trajectory kind {x!r}; expected one of {list(trajectory.KINDS)}")
        return x
    if kind == "edges":
        if not isinstance(x, list) or not all(isinstance(e, str) for e in x):
            raise ConfigError(f"{where}: expected a list of \"j->i\" strings, got {x!r}")
        return list(x)
    raise AssertionError(kind)


def _pose3(where, x):
    if not isinstance(x, list) or len(x) != 3:
        raise ConfigError(f"{where}: expected three numbers [x, y, theta], got {x!r}")
    out = []
    for n, v in enumerate(x):
        if not _is_number(v) or not math.isfinite(v):
            raise ConfigError(f"{where}[{n}]: expected a finite number, got {v!r}")
        out.append(float(v))
    return out


def _robot(where, x, m):
    if isinstance(x, bool) or not isinstance(x, int):
        raise ConfigError(f"{where}: expected a robot id (integer), got {x!r}")
    if not 1 <= x <= m:
        raise ConfigError(f"{where}: robot {x} does not exist (robots are 1..{m})")
    return x


def _table(name, raw):
    if not isinstance(raw, dict):
        raise ConfigError(f"{name}: expected a table, got {raw!r}")
    out = {}
    for key in raw:
        if key not in SCHEMA[name]:
            raise ConfigError(f"{name}.{key}: unknown key (known: {', '.join(SCHEMA[name])})")
    for key, (kind, default) in SCHEMA[name].items():
        if key in raw:
            out[key] = _value(f"{name}.{key}", kind, raw[key])
        else:
            out[key] = _value(f"{name}.{key}", kind, default) if default is not None else None
    return out


def _topology(t, m):
    given = [k for k in ("preset", "edges", "generator") if t[k] is not None]
    if len(given) > 1:
        raise ConfigError(f"topology: give one of preset, edges, generator, not {' and '.join(given)}")
    if not given:
        t["preset"] = "A"
    if t["preset"] is not None and t["preset"] not in topology.PRESETS:
        raise ConfigError(f"topology.preset: unknown preset {t['preset']!r}; expected one of {sorted(topology.PRESETS)}")
    if t["generator"] is not None and t["generator"] not in topology.GENERATORS:
        raise ConfigError(f"topology.generator: unknown generator {t['generator']!r}; "
                          f"expected one of {list(topology.GENERATORS)}")
    if t["edges"] is not None:
        for n, e in enumerate(t["edges"]):
            try:
                topology.parse_edge(e, m)
            except ValueError as exc:
                raise ConfigError(f"topology.edges[{n}]: {exc}") from None
    return t


def _initial(raw, m):
    if not isinstance(raw, list):
        raise ConfigError(f"initial: expected an array of tables [[initial]], got {raw!r}")
    out, seen = [], set()
    for n, item in enumerate(raw):
        where = f"initial[{n}]"
        if not isinstance(item, dict):
            raise ConfigError(f"{where}: expected a table, got {item!r}")
        for key in item:
            if key not in ("robot", "offset"):
                raise ConfigError(f"{where}.{key}: unknown key (known: robot, offset)")
        if "robot" not in item or "offset" not in item:
            raise ConfigError(f"{where}: needs both robot and offset")
        robot = _robot(f"{where}.robot", item["robot"], m)
        if robot in seen:
            raise ConfigError(f"{where}.robot: robot {robot} is listed twice")
        seen.add(robot)
        out.append({"robot": robot, "offset": _pose3(f"{where}.offset", item["offset"])})
    return out


def _perturbations(raw, m):
    if not isinstance(raw, list):
        raise ConfigError(f"perturbation: expected an array of tables [[perturbation]], got {raw!r}")
    out = []
    for n, item in enumerate(raw):
        where = f"perturbation[{n}]"
        if not isinstance(item, dict):
            raise ConfigError(f"{where}: expected a table, got {item!r}")
        for key in item:
            if key not in ("t", "robot", "offset", "pose"):
                raise ConfigError(f"{where}.{key}: unknown key (known: t, robot, offset, pose)")
        for key in ("t", "robot"):
            if key not in item:
                raise ConfigError(f"{where}: needs {key}")
        has = [k for k in ("offset", "pose") if k in item]
        if len(has) != 1:
            raise ConfigError(f"{where}: give exactly one of offset or pose")
        entry = {"t": _number(f"{where}.t", item["t"], "float0"),
                 "robot": _robot(f"{where}.robot", item["robot"], m),
                 "offset": None, "pose": None}
        entry[has[0]] = _pose3(f"{where}.{has[0]}", item[has[0]])
        out.append(entry)
    out.sort(key=lambda p: p["t"])
    return out


def resolve(raw: dict, extra_tables=()) -> dict:
    """Validate a parsed TOML document and fill every default. Raises ConfigError."""
    if not isinstance(raw, dict):
        raise ConfigError("configuration: expected a table")
    for key in raw:
        if key not in TABLES and key not in extra_tables:
            raise ConfigError(f"{key}: unknown table (known: {', '.join(sorted(TABLES))})")
    cfg = {name: _table(name, raw.get(name, {})) for name in SCHEMA}
    m = cfg["trajectory"]["robots"]
    if m > MAX_ROBOTS:
        raise ConfigError(f"trajectory.robots: at most {MAX_ROBOTS}, got {m}")
    if cfg["trajectory"]["kind"] == "figure-eight" and min(cfg["trajectory"]["length_x"], cfg["trajectory"]["length_y"]) <= 0:
        raise ConfigError("trajectory.length_x: a figure-eight needs length_x > 0 and length_y > 0")
    cfg["topology"] = _topology(cfg["topology"], m)
    c = cfg["communication"]
    if c["trigger"] == "event" and c["share_every"] != 1:
        raise ConfigError(f"communication.share_every: must be 1 with communication.trigger = \"event\" "
                          f"(the trigger decides when to publish), got {c['share_every']}")
    cfg["initial"] = _initial(raw.get("initial", []), m)
    cfg["perturbation"] = _perturbations(raw.get("perturbation", []), m)
    dt = 1.0 / cfg["arena"]["camera_rate"]
    ratio = cfg["experiment"]["duration"] / dt
    if not math.isfinite(ratio):          # e.g. duration = 1e308: round() would raise OverflowError
        raise ConfigError(f"experiment.duration: {cfg['experiment']['duration']!r} s at arena.camera_rate "
                          f"{cfg['arena']['camera_rate']!r} Hz is not a finite number of frames")
    frames = int(round(ratio))
    if frames < 1:
        raise ConfigError("experiment.duration: shorter than one camera frame")
    if frames * m > MAX_FRAME_ROBOTS:
        raise ConfigError(f"experiment.duration: {frames} frames x {m} robots is more than the "
                          f"{MAX_FRAME_ROBOTS:,} robot-frames one run records")
    return cfg


def parse_text(text: str, source: str = "<config>") -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None


def read_raw(path) -> dict:
    """The parsed TOML document of a file (not yet validated); ConfigError if unreadable."""
    try:
        with open(path, "rb") as f:
            text = f.read().decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text") from None
    return parse_text(text, str(path))


def load(path, extra_tables=()) -> dict:
    """Read, validate and resolve a TOML configuration file."""
    return resolve(read_raw(path), extra_tables)


def from_wire(obj) -> dict:
    """A configuration received in a message, validated again: any problem is a ConfigError."""
    if not isinstance(obj, dict):
        raise ConfigError("the message carries no configuration")
    try:
        return with_overrides(obj)
    except ConfigError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ConfigError(f"malformed configuration: {exc!r}") from None


def with_overrides(cfg: dict, **tables) -> dict:
    """A deep copy of a resolved config with some tables' keys replaced, re-validated."""
    raw = copy.deepcopy(cfg)
    for table, values in tables.items():
        if table != "topology" and isinstance(values, dict) and isinstance(raw.get(table), dict):
            raw[table].update(values)
        else:
            raw[table] = values
    if not isinstance(raw, dict):
        raise ConfigError("configuration: expected a table")
    if isinstance(raw.get("topology"), dict):
        raw["topology"] = {k: v for k, v in raw["topology"].items() if v is not None}
    for p in raw.get("perturbation") or []:
        if isinstance(p, dict):
            for k in ("offset", "pose"):
                if p.get(k) is None:
                    p.pop(k, None)
    return resolve(raw)
