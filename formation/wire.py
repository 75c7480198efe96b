"""The wire format: Zenoh keys and msgpack payloads, with validation.

Keys (DESIGN section 8), ``<i>`` the 1-based robot id::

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


def encode_cmd(run, k, i, v, w, pose, xi, ts):
    """Command of frame k, with the pose the agent used and its own xi(k) for the record."""
    return _packer.pack({"r": run, "k": k, "i": i, "v": float(v), "w": float(w),
                         "p": [float(pose[0]), float(pose[1]), float(pose[2])],
                         "x": [float(xi[0]), float(xi[1]), float(xi[2]), float(xi[3])], "ts": ts})


def encode_truth(run, k, q, z, ok, ts, cmd, applied):
    """``q``/``z`` are ``(m, 3)`` arrays (true / measured), ``ok`` ``(m,)`` bools; ``cmd`` ``(m, 2)``
    the (v, omega) the tracker applied for frame k where ``applied`` ``(m,)`` (0 elsewhere)."""
    return _packer.pack({"r": run, "k": k, "q": q.ravel().tolist(), "z": z.ravel().tolist(),
                         "ok": [bool(b) for b in ok], "c": cmd.ravel().tolist(),
                         "ca": [bool(b) for b in applied], "ts": ts})


def error_size(run, k) -> int:
    """Exact payload size (bytes) of an error message of frame k (floats are always float64)."""
    return len(encode_error(run, k, 1, (0.0, 0.0, 0.0, 0.0), 0.0))


def hold_size(run, k, i=1) -> int:
    """Exact payload size (bytes) of a hold marker of frame k from robot i."""
    return len(encode_hold(run, k, i))


# ---------------------------------------------------------------- decode
def unpack(payload) -> dict:
    """msgpack map from bytes, or Reject."""
    if len(payload) > MAX_PAYLOAD:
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


def _floats(obj, key, n):
    v = obj.get(key)
    if type(v) is not list or len(v) != n:
        raise Reject(f"bad {key}")
    for x in v:
        if not (type(x) is float or type(x) is int) or not math.isfinite(x):
            raise Reject(f"non-finite {key}" if type(x) is float else f"bad {key}")
    return v


def _header(obj, run, robot):
    if obj.get("r") != run:
        raise Reject("other run")
    k = _int(obj, "k")
    if k < 0:
        raise Reject("bad k")
    if robot is not None and obj.get("i") != robot:
        raise Reject("wrong robot")
    return k


def decode_pose(payload, run, robot):
    """-> ``(k, [x, y, theta], ok, ts)``."""
    obj = unpack(payload)
    k = _header(obj, run, robot)
    p = _floats(obj, "p", 3)
    ok = obj.get("ok")
    if type(ok) is not bool:
        raise Reject("bad ok")
    return k, p, ok, _float(obj, "ts")


def decode_error(payload, run, robot):
    """-> ``(k, [ex, ey, ex', ey'], ts)``."""
    obj = unpack(payload)
    k = _header(obj, run, robot)
    return k, _floats(obj, "x", 4), _float(obj, "ts")


def decode_exchange(payload, run, robot):
    """A message on ``robot/<i>/error``: an error or a hold marker.

    -> ``(k, xi4, ts)`` for an error, ``(k, None, None)`` for a hold marker (exactly r, k, i).
    """
    obj = unpack(payload)
    k = _header(obj, run, robot)
    if "x" not in obj and len(obj) == 3:
        return k, None, None
    return k, _floats(obj, "x", 4), _float(obj, "ts")


def decode_cmd(payload, run, robot):
    """-> ``(k, v, omega, pose3, xi4, ts)``."""
    obj = unpack(payload)
    k = _header(obj, run, robot)
    return (k, _float(obj, "v"), _float(obj, "w"), _floats(obj, "p", 3), _floats(obj, "x", 4),
            _float(obj, "ts"))


def decode_cmd_on(key, payload, run, m):
    """A command received on ``robot/<i>/cmd`` by a wildcard subscriber, for m robots.

    -> ``(i - 1, k, v, omega, pose3, xi4, ts)``; Reject when the key's robot does not exist.
    """
    robot = robot_of_key(key)
    if not 1 <= robot <= m:
        raise Reject("wrong robot")
    return (robot - 1, *decode_cmd(payload, run, robot))


def _bools(obj, key, n):
    v = obj.get(key)
    if type(v) is not list or len(v) != n or any(type(b) is not bool for b in v):
        raise Reject(f"bad {key}")
    return v


def decode_truth(payload, run, m):
    """-> ``(k, q (3m list), z (3m list), ok (m list), ts, cmd (2m list), applied (m list))``."""
    obj = unpack(payload)
    k = _header(obj, run, None)
    q = _floats(obj, "q", 3 * m)
    z = _floats(obj, "z", 3 * m)
    ok = _bools(obj, "ok", m)
    return k, q, z, ok, _float(obj, "ts"), _floats(obj, "c", 2 * m), _bools(obj, "ca", m)


def decode_control(payload) -> dict:
    """Control-plane message (run, perturb, stats): a map with a string ``r``."""
    obj = unpack(payload)
    if not isinstance(obj.get("r"), str):
        raise Reject("bad r")
    return obj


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
