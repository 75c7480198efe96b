"""The wire format: Zenoh keys and msgpack payloads, with validation.

Keys (docs/design.md, "Keys and payloads"), ``<i>`` the 1-based robot id::

    formation/<fleet>/robot/<i>/pose     tracker -> agent i      POSE
    formation/<fleet>/robot/<i>/error    agent i -> receivers    ERROR  xi_i(k), or HOLD (event trigger,
                                                                 lockstep): nothing published at frame k
    formation/<fleet>/robot/<i>/cmd      agent i -> tracker      CMD    (v, omega), and for the
                                                                 record the pose used and xi_i(k)
    formation/<fleet>/truth              tracker -> supervisor   TRUTH  true and measured poses, and
                                                                 the commands the tracker applied
    formation/<fleet>/config             supervisor queryable: the current run's resolved config
    formation/<fleet>/run                supervisor -> all: prepare / start / end / abort
    formation/<fleet>/perturb            supervisor -> tracker: perturbations to apply
    formation/<fleet>/stats/<role>/<id>  participants -> supervisor: ready, counters, samples
    formation/<fleet>/alive/<role>/<id>  liveliness tokens

Every payload is a msgpack map with short keys. Data messages carry ``r``
(run id), ``k`` (frame), ``i`` (robot id) and their values; ``ts`` is the
sender's wall clock (s since the epoch) for latency figures. Decoders return
the validated fields or raise :class:`Reject`, which receivers count and drop.
"""
from __future__ import annotations

import math

import msgpack

MAX_PAYLOAD = 1 << 20          # bytes; larger payloads are rejected unread
DATA_MAX = 1024                # bytes; a pose, error or command message is ~100 bytes
STATS_MAX = 8 << 20            # bytes; counters and up to SAMPLES_MAX latency samples (~9 bytes each)
SAMPLES_MAX = 200_000          # latency samples one process reports per run
ID_MAX = 100_000               # robot ids are 1..ID_MAX (config.MAX_ROBOTS)
RUN_ID_MAX = 64                # characters of a run id
TEXT_MAX = 4096                # characters of a reason or host name
_packer = msgpack.Packer(use_bin_type=True)


class Reject(ValueError):
    """A received message that is malformed, non-finite, for another run/robot, or stale."""


# ---------------------------------------------------------------- keys
def root(fleet):
    return f"formation/{fleet}"


def pose_key(fleet, i):
    return f"formation/{fleet}/robot/{i}/pose"


def error_key(fleet, i):
    return f"formation/{fleet}/robot/{i}/error"


def cmd_key(fleet, i):
    return f"formation/{fleet}/robot/{i}/cmd"


def truth_key(fleet):
    return f"formation/{fleet}/truth"


def config_key(fleet):
    return f"formation/{fleet}/config"


def run_key(fleet):
    return f"formation/{fleet}/run"


def perturb_key(fleet):
    return f"formation/{fleet}/perturb"


def stats_key(fleet, role, ident):
    return f"formation/{fleet}/stats/{role}/{ident}"


def alive_key(fleet, role, ident):
    return f"formation/{fleet}/alive/{role}/{ident}"


def robot_of_key(key: str) -> int:
    """The robot id in ``formation/<fleet>/robot/<i>/...`` (or -1)."""
    parts = key.split("/")
    try:
        return int(parts[3]) if len(parts) >= 5 and parts[2] == "robot" else -1
    except ValueError:
        return -1


# ---------------------------------------------------------------- encode
def pack(obj) -> bytes:
    return _packer.pack(obj)


def encode_pose(run, k, i, pose, ok, ts):
    return _packer.pack({"r": run, "k": k, "i": i, "p": [float(pose[0]), float(pose[1]), float(pose[2])],
                         "ok": bool(ok), "ts": ts})


def encode_error(run, k, i, xi, ts):
    return _packer.pack({"r": run, "k": k, "i": i,
                         "x": [float(xi[0]), float(xi[1]), float(xi[2]), float(xi[3])], "ts": ts})


def encode_hold(run, k, i):
    """Hold marker of frame k on ``robot/<i>/error``: robot i published no error at k (event trigger,
    lockstep only; see :mod:`formation.exchange`). Just ``r``, ``k`` and ``i``."""
    return _packer.pack({"r": run, "k": k, "i": i})


def encode_cmd(run, k, i, v, omega, pose, xi, ts):
    """Command ``(v, omega)`` (m/s, rad/s) of frame k, with the pose the agent used and its own
    xi(k) for the record. The turn rate travels under the short key ``w``."""
    return _packer.pack({"r": run, "k": k, "i": i, "v": float(v), "w": float(omega),
                         "p": [float(pose[0]), float(pose[1]), float(pose[2])],
                         "x": [float(xi[0]), float(xi[1]), float(xi[2]), float(xi[3])], "ts": ts})


def _bool_list(a):
    """Python bools of a sequence (a numpy bool array in one call)."""
    return a.tolist() if getattr(a, "dtype", None) == bool else [bool(b) for b in a]


def encode_truth(run, k, q, z, ok, ts, cmd, applied):
    """``q``/``z`` are ``(m, 3)`` arrays (true / measured), ``ok`` ``(m,)`` bools; ``cmd`` ``(m, 2)``
    the (v, omega) the tracker applied for frame k where ``applied`` ``(m,)`` (0 elsewhere)."""
    return _packer.pack({"r": run, "k": k, "q": q.ravel().tolist(), "z": z.ravel().tolist(),
                         "ok": _bool_list(ok), "c": cmd.ravel().tolist(),
                         "ca": _bool_list(applied), "ts": ts})


def error_size(run, k) -> int:
    """Exact payload size (bytes) of an error message of frame k (floats are always float64)."""
    return len(encode_error(run, k, 1, (0.0, 0.0, 0.0, 0.0), 0.0))


def hold_size(run, k, i=1) -> int:
    """Exact payload size (bytes) of a hold marker of frame k from robot i."""
    return len(encode_hold(run, k, i))


# ---------------------------------------------------------------- decode
def unpack(payload, limit=MAX_PAYLOAD) -> dict:
    """msgpack map from bytes, or Reject."""
    if len(payload) > limit:
        raise Reject("oversized")
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception:
        raise Reject("malformed") from None
    if not isinstance(obj, dict):
        raise Reject("not a map")
    return obj


def _int(obj, key):
    v = obj.get(key)
    if type(v) is not int:
        raise Reject(f"bad {key}")
    return v


def _float(obj, key):
    v = obj.get(key)
    if type(v) is float or type(v) is int:
        if math.isfinite(v):
            return float(v)
        raise Reject(f"non-finite {key}")
    raise Reject(f"bad {key}")


_NUMBER = {float, int}
_BOOL = {bool}


def _floats(obj, key, n):
    v = obj.get(key)
    if type(v) is not list or len(v) != n:
        raise Reject(f"bad {key}")
    # fast path, in C: only numbers, and a finite exact sum (an inf or nan in v makes it inf, nan or
    # raise); anything else (or finite numbers whose sum overflows) goes through the loop below
    try:
        if set(map(type, v)) <= _NUMBER and math.isfinite(math.fsum(v)):
            return v
    except (OverflowError, ValueError):
        pass
    for x in v:
        if not (type(x) is float or type(x) is int) or not math.isfinite(x):
            raise Reject(f"non-finite {key}" if type(x) is float else f"bad {key}")
    return v


def _header(obj, run, robot, frames=None):
    """The frame k of a data message for ``run`` (and ``robot``), with ``0 <= k < frames``."""
    if obj.get("r") != run:
        raise Reject("other run")
    k = _int(obj, "k")
    if k < 0:
        raise Reject("bad k")
    if frames is not None and k >= frames:
        raise Reject("beyond the run")
    if robot is not None and obj.get("i") != robot:
        raise Reject("wrong robot")
    return k


def decode_pose(payload, run, robot, frames=None):
    """-> ``(k, [x, y, theta], ok, ts)``; ``frames`` bounds k when given."""
    obj = unpack(payload, DATA_MAX)
    k = _header(obj, run, robot, frames)
    p = _floats(obj, "p", 3)
    ok = obj.get("ok")
    if type(ok) is not bool:
        raise Reject("bad ok")
    return k, p, ok, _float(obj, "ts")


def decode_error(payload, run, robot, frames=None):
    """-> ``(k, [ex, ey, ex', ey'], ts)``."""
    obj = unpack(payload, DATA_MAX)
    k = _header(obj, run, robot, frames)
    return k, _floats(obj, "x", 4), _float(obj, "ts")


def decode_exchange(payload, run, robot, frames=None):
    """A message on ``robot/<i>/error``: an error or a hold marker.

    -> ``(k, xi4, ts)`` for an error, ``(k, None, None)`` for a hold marker (exactly r, k, i).
    """
    obj = unpack(payload, DATA_MAX)
    k = _header(obj, run, robot, frames)
    if "x" not in obj and len(obj) == 3:
        return k, None, None
    return k, _floats(obj, "x", 4), _float(obj, "ts")


def decode_cmd(payload, run, robot, frames=None):
    """-> ``(k, v, omega, pose3, xi4, ts)``."""
    obj = unpack(payload, DATA_MAX)
    k = _header(obj, run, robot, frames)
    return (k, _float(obj, "v"), _float(obj, "w"), _floats(obj, "p", 3), _floats(obj, "x", 4),
            _float(obj, "ts"))


def decode_cmd_on(key, payload, run, m, frames=None):
    """A command received on ``robot/<i>/cmd`` by a wildcard subscriber, for m robots.

    -> ``(i - 1, k, v, omega, pose3, xi4, ts)``; Reject when the key's robot does not exist.
    """
    robot = robot_of_key(key)
    if not 1 <= robot <= m:
        raise Reject("wrong robot")
    return (robot - 1, *decode_cmd(payload, run, robot, frames))


def _bools(obj, key, n):
    v = obj.get(key)
    if type(v) is not list or len(v) != n or not set(map(type, v)) <= _BOOL:
        raise Reject(f"bad {key}")
    return v


def truth_max(m) -> int:
    """Largest valid truth payload (bytes) for m robots: 8m float64 (9 bytes each: true and measured
    poses, applied commands), 2m bools, header."""
    return 256 + 80 * m


def decode_truth(payload, run, m, frames=None):
    """-> ``(k, q (3m list), z (3m list), ok (m list), ts, cmd (2m list), applied (m list))``."""
    obj = unpack(payload, truth_max(m))
    k = _header(obj, run, None, frames)
    q = _floats(obj, "q", 3 * m)
    z = _floats(obj, "z", 3 * m)
    ok = _bools(obj, "ok", m)
    return k, q, z, ok, _float(obj, "ts"), _floats(obj, "c", 2 * m), _bools(obj, "ca", m)


# ---------------------------------------------------------------- control plane
#
# Every control message is a msgpack map with the run id ``r`` and an ``op``:
#
#   run      supervisor -> all      prepare {cfg} | start | end | abort {why}
#            tracker -> agents      stall {k} (lockstep timeout at frame k: who waits on whom?)
#   perturb  supervisor -> tracker  perturb {seq, list}
#   stats    participant -> sup.    ready | error {why} (answers to prepare, with role/id/pid/host),
#                                   stats {agent counters}, done {tracker result},
#                                   perturb-ack {n, seq} | perturb-error {why, seq},
#                                   waiting {k, on} (an agent's answer to stall)
#   config   queryable reply        {r, cfg} ("" and None when no run is in progress)
#
# Decoders check every field they return (type, range, length) and raise Reject otherwise;
# fields a decoder does not know are left out of what it returns (add new ones to the schema).

RUN_OPS = ("prepare", "start", "end", "abort", "stall")
ROLES = ("agent", "tracker", "bridge")      # the bridge (ROS 2 robots) stands in for the tracker


class RunMsg(tuple):
    """``(op, run, cfg, why, supervisor)`` of a message on ``run``: ``cfg`` and ``supervisor`` (the
    name in its liveliness token, or None) only for prepare, ``why`` for abort. The frame ``k``
    of a stall is the attribute ``.k`` (None for the other ops), outside the tuple."""

    def __new__(cls, fields, k=None):
        self = super().__new__(cls, fields)
        self.k = k
        return self

    op = property(lambda self: self[0])
    run = property(lambda self: self[1])
    cfg = property(lambda self: self[2])
    why = property(lambda self: self[3])
    supervisor = property(lambda self: self[4])


def _run_id(obj):
    r = obj.get("r")
    if type(r) is not str or len(r) > RUN_ID_MAX:
        raise Reject("bad r")
    return r


def _text(obj, key, optional=True):
    v = obj.get(key)
    if v is None and optional:
        return None
    if type(v) is not str:
        raise Reject(f"bad {key}")
    return v[:TEXT_MAX]


def encode_prepare(run, cfg, supervisor=None):
    return _packer.pack({"r": run, "op": "prepare", "cfg": cfg, "s": supervisor})


def encode_start(run):
    return _packer.pack({"r": run, "op": "start"})


def encode_end(run):
    return _packer.pack({"r": run, "op": "end"})


def encode_abort(run, why):
    return _packer.pack({"r": run, "op": "abort", "why": str(why)[:TEXT_MAX]})


def encode_stall(run, k):
    """The tracker's question after a lockstep timeout at frame k: which errors does each agent
    still wait for? Agents answer with a ``waiting`` stats message (see :mod:`tracker.stall`)."""
    return _packer.pack({"r": run, "op": "stall", "k": int(k)})


def decode_run(payload) -> RunMsg:
    """A message on ``run`` -> :class:`RunMsg`; the config of a prepare is validated by the receiver."""
    obj = unpack(payload)
    run = _run_id(obj)
    op = obj.get("op")
    if op not in RUN_OPS:
        raise Reject("bad op")
    cfg = obj.get("cfg") if op == "prepare" else None
    if op == "prepare" and type(cfg) is not dict:
        raise Reject("bad cfg")
    sup = obj.get("s") if op == "prepare" else None
    if sup is not None and (type(sup) is not str or len(sup) > RUN_ID_MAX):
        raise Reject("bad s")
    k = None
    if op == "stall":
        k = _int(obj, "k")
        if k < 0:
            raise Reject("bad k")
    return RunMsg((op, run, cfg, _text(obj, "why") if op == "abort" else None, sup), k)


def encode_perturb(run, seq, items):
    """Perturbations ``[{t, robot, offset|pose}]`` for the tracker; ``seq`` names the message in the ack."""
    return _packer.pack({"r": run, "op": "perturb", "seq": seq, "list": list(items)})


def decode_perturb(payload):
    """-> ``(run, seq, items)``; the items are validated against the run by the tracker."""
    obj = unpack(payload)
    run = _run_id(obj)
    if obj.get("op") != "perturb":
        raise Reject("bad op")
    seq = obj.get("seq")
    if type(seq) is not str or len(seq) > RUN_ID_MAX:
        raise Reject("bad seq")
    items = obj.get("list")
    if items is None:
        items = []
    if type(items) is not list or len(items) > 10_000 or any(type(p) is not dict for p in items):
        raise Reject("bad list")
    return run, seq, items


def encode_config_reply(run, cfg):
    return _packer.pack({"r": run or "", "cfg": cfg})


def decode_config_reply(payload):
    """-> ``(run, cfg)`` of the run in progress, or ``None`` when there is none."""
    obj = unpack(payload)
    run = _run_id(obj)
    cfg = obj.get("cfg")
    if not run or cfg is None:
        return None
    if type(cfg) is not dict:
        raise Reject("bad cfg")
    return run, cfg


# stats messages: per op, field -> kind (checked by _check). Kinds:
#   int0 (integer >= 0), int0? (or None), float (finite), float? (or None), text, text?, floats (list of
#   finite numbers, at most SAMPLES_MAX), counts ({str: int >= 0}), links ([[j, msgs, bytes], ...]),
#   applied ([{frame, t, robot, pose}]), intlist ([int >= 0, ...]), intlists ({str: [int >= 0, ...]})
_IDENTITY = {"pid": "int0", "host": "text"}
STATS_SCHEMA = {
    "ready": {**_IDENTITY},
    "error": {**_IDENTITY, "why": "text", "busy": "bool"},     # busy: in another run, ask again later
    "stats": {**_IDENTITY, "published_msgs": "int0", "published_bytes": "int0", "links": "links",
              "lost": "int0", "rejected": "counts", "frames": "int0", "lat_err_ms": "floats",
              "duplicates": "int0", "rejoined": "bool", "first_frame": "int0?",
              "hold_msgs": "int0", "hold_bytes": "int0", "hold_links": "links"},
    "done": {**_IDENTITY, "error": "text?", "frames_done": "int0?", "lat_cmd_ms": "floats",
             "loop_wall_s": "float?", "late_frames": "int0", "missing_cmds": "int0", "watchdog_stops": "int0",
             "missing_robots": "intlist", "perturbations_applied": "applied", "rejected": "counts",
             "resent_frames": "int0", "duplicates": "int0", "late_commands": "int0",
             "events": "events", "bridge": "map",                # these two: the ROS 2 bridge's
             "watchdog_events": "watchdog",
             "waiting_robots": "intlists"},                      # lockstep stall: who waited on whom
    "perturb-ack": {**_IDENTITY, "n": "int0", "seq": "text?"},
    "perturb-error": {**_IDENTITY, "why": "text", "seq": "text?"},
    "waiting": {**_IDENTITY, "k": "int0", "on": "intlist"},     # robots (1-based) whose error it waits for
}
REQUIRED = {"ready": ("pid", "host"), "error": ("why",), "stats": (), "done": (), "perturb-ack": ("n",),
            "perturb-error": ("why",), "waiting": ("k", "on")}


def _num_ok(x):
    return (type(x) is float or type(x) is int) and math.isfinite(x)


def _check(kind, v):
    """The value v of a stats field of this kind, or raise Reject (caller names the field)."""
    if kind.endswith("?"):
        if v is None:
            return None
        kind = kind[:-1]
    if kind == "int0":
        if type(v) is int and v >= 0:
            return v
    elif kind == "float":
        if _num_ok(v):
            return float(v)
    elif kind == "bool":
        if type(v) is bool:
            return v
    elif kind == "text":
        if type(v) is str:
            return v[:TEXT_MAX]
    elif kind == "floats":
        if type(v) is list and len(v) <= SAMPLES_MAX and all(_num_ok(x) for x in v):
            return v
    elif kind == "intlist":
        if type(v) is list and len(v) <= ID_MAX and all(type(x) is int and x >= 0 for x in v):
            return v
    elif kind == "intlists":
        if type(v) is dict and len(v) <= ID_MAX and all(
                type(a) is str and len(a) <= 200 and type(x) is list and len(x) <= ID_MAX
                and all(type(j) is int and j >= 0 for j in x) for a, x in v.items()):
            return v
    elif kind == "counts":
        if type(v) is dict and len(v) <= 1000 and all(type(a) is str and len(a) <= 200 and type(n) is int
                                                      and n >= 0 for a, n in v.items()):
            return v
    elif kind == "links":
        if type(v) is list and len(v) <= ID_MAX and all(
                type(x) is list and len(x) == 3 and all(type(n) is int and n >= 0 for n in x) for x in v):
            return v
    elif kind == "events":
        if type(v) is list and len(v) <= 10_000 and all(
                type(e) is dict and type(e.get("event")) is str and len(e["event"]) <= TEXT_MAX for e in v):
            return v
    elif kind == "watchdog":
        if type(v) is list and len(v) <= 10_000 and all(
                type(e) is dict and _num_ok(e.get("t")) and type(e.get("robot")) is int and e["robot"] >= 1
                and e.get("event") in ("stopped", "moving") for e in v):
            return v
    elif kind == "map":
        if type(v) is dict and all(type(a) is str for a in v):
            return v
    elif kind == "applied":
        if type(v) is list and len(v) <= 10_000 and all(
                type(a) is dict and type(a.get("frame")) is int and _num_ok(a.get("t"))
                and type(a.get("robot")) is int and type(a.get("pose")) is list and len(a["pose"]) == 3
                and all(_num_ok(x) for x in a["pose"]) for a in v):
            return v
    raise Reject("bad")


def identity_fields(ident):
    """The role/id/pid/host part of a stats message from :func:`formation.node.identity`."""
    return {"role": ident["role"], "id": ident["id"], "pid": ident["pid"], "host": str(ident["host"])}


def encode_stats(run, op, ident, **fields):
    """A message on ``stats/<role>/<id>``: ``op`` one of :data:`STATS_SCHEMA`, fields as listed there."""
    if op not in STATS_SCHEMA:
        raise ValueError(f"unknown stats op {op!r}")
    schema = STATS_SCHEMA[op]
    unknown = [f for f in fields if f not in schema]
    if unknown:
        raise ValueError(f"stats {op}: unknown field(s) {unknown} (add them to wire.STATS_SCHEMA)")
    return _packer.pack({"r": run, "op": op, **identity_fields(ident), **fields})


def decode_stats(payload, key=None) -> dict:
    """A message on ``stats/<role>/<id>`` -> dict with ``r``, ``op``, ``role``, ``id`` and the op's fields.

    The role and id must be a participant's (agent 1..ID_MAX, tracker 0) and, when ``key`` is
    given, the ones in the key. Every field present is checked against :data:`STATS_SCHEMA`.
    """
    obj = unpack(payload, STATS_MAX)
    run = _run_id(obj)
    op = obj.get("op")
    if op not in STATS_SCHEMA:
        raise Reject("bad op")
    role, ident = obj.get("role"), obj.get("id")
    if role not in ROLES:
        raise Reject("bad role")
    if type(ident) is not int or not ((role != "agent" and ident == 0) or (role == "agent" and 1 <= ident <= ID_MAX)):
        raise Reject("bad id")
    if key is not None and not key.endswith(f"/stats/{role}/{ident}"):
        raise Reject("wrong sender")
    out = {"r": run, "op": op, "role": role, "id": ident}
    for field, kind in STATS_SCHEMA[op].items():
        if field in obj:
            try:
                out[field] = _check(kind, obj[field])
            except Reject:
                raise Reject(f"bad {field}") from None
    for field in REQUIRED[op]:
        if field not in out:
            raise Reject(f"bad {field}")
    return out


def participant_of_key(key: str):
    """``(role, id)`` of a liveliness key ``.../alive/<role>/<id>``, or None when it names no participant."""
    parts = key.rsplit("/", 2)
    if len(parts) != 3 or parts[0].rsplit("/", 1)[-1] != "alive":
        return None
    role, ident = parts[1], parts[2]
    if role == "supervisor":
        return (role, ident) if 0 < len(ident) <= RUN_ID_MAX and ident.isascii() else None
    if role not in ROLES or not (ident.isascii() and ident.isdigit() and len(ident) <= 6):
        return None
    n = int(ident)
    if (role != "agent" and n != 0) or (role == "agent" and not 1 <= n <= ID_MAX):
        return None
    return role, n


def truth_history_key(fleet):
    """Tracker queryable: the truth messages of the current (or last) run, by frame."""
    return f"formation/{fleet}/truth/history"


HISTORY_MAX_FRAMES = 10_000    # frames one history request may ask for


def encode_history_request(run, first, last, what="truth"):
    """Ask the tracker for the ``truth`` messages (or the ``cmd`` messages it applied) of frames
    ``first..last`` (inclusive) of a run."""
    return _packer.pack({"r": run, "from": int(first), "to": int(last), "what": what})


def decode_history_request(payload):
    """-> ``(run, first, last, what)`` with ``0 <= first <= last < first + HISTORY_MAX_FRAMES``."""
    obj = unpack(payload, 1024)
    run = _run_id(obj)
    first, last = _int(obj, "from"), _int(obj, "to")
    if not 0 <= first <= last < first + HISTORY_MAX_FRAMES:
        raise Reject("bad range")
    what = obj.get("what", "truth")
    if what not in ("truth", "cmd"):
        raise Reject("bad what")
    return run, first, last, what


def decode_cmd_any(payload, run, m, frames=None):
    """A command whose robot is named only in the payload (a history reply) -> as :func:`decode_cmd_on`."""
    obj = unpack(payload, DATA_MAX)
    robot = obj.get("i")
    if type(robot) is not int or not 1 <= robot <= m:
        raise Reject("wrong robot")
    return (robot - 1, *decode_cmd(payload, run, robot, frames))


# ---------------------------------------------------------------- sizes (`python -m formation.wire`)
SAMPLE_RUN = "a1b2c3d4"        # run ids are 8 hex characters


def error_size_steps(run=SAMPLE_RUN) -> list[tuple[int, int]]:
    """``[(first frame, bytes)]``: where the error message's size changes (msgpack integers are
    variable-length: k < 128 is one byte, then 2, 3, 5, 9 bytes)."""
    steps = []
    for k in (0, 128, 256, 65_536, 1 << 32):
        steps.append((k, error_size(run, k)))
    return steps


def size_statement(m=4, run=SAMPLE_RUN) -> str:
    """The payload sizes of the data plane, computed from the encoders (robot ids < 128)."""
    import numpy as np
    z = np.zeros((m, 3))
    steps = error_size_steps(run)
    err = ", ".join(f"{b} B from k = {k:,}" for k, b in steps[1:-1])
    return "\n".join([
        f"pose   {len(encode_pose(run, 0, 1, (0.0, 0.0, 0.0), True, 0.0))} B (k < 128)",
        f"error  {steps[0][1]} B for k < 128, {err}",
        f"hold   {hold_size(run, 0)} B (k < 128): the marker an event-triggered robot sends instead, in lockstep",
        f"cmd    {len(encode_cmd(run, 0, 1, 0.0, 0.0, (0.0, 0.0, 0.0), (0.0,) * 4, 0.0))} B (k < 128)",
        f"truth  {len(encode_truth(run, 0, z, z, [True] * m, 0.0, np.zeros((m, 2)), [True] * m))} B (k < 128, m = {m})",
    ])


if __name__ == "__main__":
    print(size_statement())
