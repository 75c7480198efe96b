"""A run seen in Foxglove's schemas: the channels shared by the MCAP recording and the live view.

One set of topics, frame ``world`` (x, y in m; heading theta about +z in rad, as the
quaternion ``(0, 0, sin(theta/2), cos(theta/2))``); ``<i>`` is the 1-based robot id::

    /robot/<i>/pose       foxglove.PoseInFrame  true pose q_i(k)
    /robot/<i>/measured   foxglove.PoseInFrame  pose the agent used z_i(k) (camera, or dead reckoning)
    /robot/<i>/reference  foxglove.PoseInFrame  r_i(t_k), heading atan2(r'_y, r'_x)
    /robot/<i>/error      JSON  {k, t, e_x, e_y, de_x, de_y}: xi_i(k) in m and m/s
    /robot/<i>/cmd        JSON  {k, t, v, omega, zeta}: m/s, rad/s, m/s
    /scene                foxglove.SceneUpdate: robots (arrows), references (spheres), edges (lines)
    /links                JSON  per link j->i: messages/s and payload B/s over one second of
                          experiment time
    /indicators           JSON  running P_ind(k), P_form(k), P_total(k) over frames 0..k
    /events               foxglove.Log: perturbations, losses, rejoins, rejections, failures

This module is imported only when ``--mcap`` or ``--foxglove`` asks for it (it imports
``foxglove``). The builders are pure functions of the run's arrays.
"""
from __future__ import annotations

import json
import math

import foxglove
import numpy as np
from foxglove import channels as fch
from foxglove import messages as fm

from . import exchange, wire

FRAME = "world"
ROBOT_SIZE = 0.07          # m, e-puck diameter: arrow length on the 3D scene
PATH_POINTS = 200          # points per robot of the reference paths drawn on /scene (once a second)

ERROR_SCHEMA = {
    "title": "formation.TrackingError", "type": "object",
    "description": "xi_i(k) = (e_x, e_y, de_x, de_y), e = r - h (m), de = r' - h' (m/s)",
    "properties": {"k": {"type": "integer"}, "t": {"type": "number"}, "e_x": {"type": "number"},
                   "e_y": {"type": "number"}, "de_x": {"type": "number"}, "de_y": {"type": "number"}},
    "required": ["k", "t", "e_x", "e_y", "de_x", "de_y"],
}
CMD_SCHEMA = {
    "title": "formation.Command", "type": "object",
    "description": "command of frame k: v (m/s), omega (rad/s), compensator state zeta (m/s)",
    "properties": {"k": {"type": "integer"}, "t": {"type": "number"}, "v": {"type": "number"},
                   "omega": {"type": "number"}, "zeta": {"type": "number"}},
    "required": ["k", "t", "v", "omega", "zeta"],
}
LINKS_SCHEMA = {
    "title": "formation.Links", "type": "object",
    "description": "error messages delivered per link over [t0, t1) of experiment time",
    "properties": {"t0": {"type": "number"}, "t1": {"type": "number"},
                   "total_msgs_per_s": {"type": "number"}, "total_bytes_per_s": {"type": "number"},
                   "links": {"type": "array", "items": {"type": "object", "properties": {
                       "link": {"type": "string"}, "msgs_per_s": {"type": "number"},
                       "bytes_per_s": {"type": "number"}}}}},
}
INDICATORS_SCHEMA = {
    "title": "formation.Indicators", "type": "object",
    "description": "P_ind, P_form, P_total over frames 0..k (the summary's values at the last frame)",
    "properties": {"k": {"type": "integer"}, "t": {"type": "number"}, "P_ind": {"type": "number"},
                   "P_form": {"type": "number"}, "P_total": {"type": "number"}},
}

#: edge colours: a pair linked both ways, and a one-way edge (sender end, receiver end)
BOTH_WAYS = (0.2, 0.6, 1.0, 0.9)
ONE_WAY_FROM = (1.0, 0.55, 0.1, 0.9)
ONE_WAY_TO = (0.6, 0.1, 0.1, 0.9)


def ns(t: float) -> int:
    """Seconds -> integer nanoseconds (log times)."""
    return int(round(t * 1e9))


def robot_topics(i: int) -> list[str]:
    return [f"/robot/{i}/{c}" for c in ("pose", "measured", "reference", "error", "cmd")]


def robot_colour(i, m):
    """RGBA of robot i (0-based) of m: evenly spaced hues."""
    import colorsys
    r, g, b = colorsys.hsv_to_rgb((i / max(m, 1)) * 0.83, 0.75, 0.9)
    return r, g, b


def _quat(theta):
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))


def _pose(x, y, theta, z=0.0):
    return fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=z), orientation=_quat(float(theta)))


def _stamp(t_ns):
    return fm.Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def pose_in_frame(t_ns, x, y, theta):
    return fm.PoseInFrame(timestamp=_stamp(t_ns), frame_id=FRAME, pose=_pose(x, y, theta))


def heading_of(rd):
    """Reference heading ``atan2(r'_y, r'_x)`` per robot from ``rd`` ``(m, 2)``."""
    rd = np.asarray(rd, dtype=float)
    return np.arctan2(rd[..., 1], rd[..., 0])


def error_msg(k, t, xi):
    return {"k": int(k), "t": float(t), "e_x": float(xi[0]), "e_y": float(xi[1]),
            "de_x": float(xi[2]), "de_y": float(xi[3])}


def cmd_msg(k, t, v, omega, zeta):
    return {"k": int(k), "t": float(t), "v": float(v), "omega": float(omega), "zeta": float(zeta)}


def _colour(rgba):
    return fm.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def scene_update(t_ns, q, ref, ref_heading, receivers, senders, paths=None):
    """The 3D scene at one frame.

    ``q`` ``(m, 3)`` true poses (NaN rows are left out), ``ref`` ``(m, 2)`` and ``ref_heading``
    ``(m,)`` the references, edge arrays ``receivers``/``senders`` (0-based, j -> i means i
    receives j's error). A line is drawn per linked pair between the true positions: blue when
    linked both ways, orange to dark red (sender to receiver) when one way. ``paths`` (optional,
    ``(n, m, 2)``) adds each robot's reference path as a thin line.
    """
    m = q.shape[0]
    stamp = _stamp(t_ns)
    ents = []
    for i in range(m):
        r, g, b = robot_colour(i, m)
        if np.all(np.isfinite(q[i])):
            ents.append(fm.SceneEntity(
                timestamp=stamp, frame_id=FRAME, id=f"robot/{i + 1}",
                arrows=[fm.ArrowPrimitive(pose=_pose(q[i, 0] - 0.5 * ROBOT_SIZE * math.cos(q[i, 2]),
                                                     q[i, 1] - 0.5 * ROBOT_SIZE * math.sin(q[i, 2]), q[i, 2], 0.01),
                                          shaft_length=0.6 * ROBOT_SIZE, shaft_diameter=0.03,
                                          head_length=0.4 * ROBOT_SIZE, head_diameter=0.05,
                                          color=fm.Color(r=r, g=g, b=b, a=1.0))],
                texts=[fm.TextPrimitive(pose=_pose(q[i, 0], q[i, 1] + 0.05, 0.0, 0.02), billboard=True,
                                        font_size=12.0, scale_invariant=True,
                                        color=fm.Color(r=1.0, g=1.0, b=1.0, a=1.0), text=str(i + 1))]))
        ents.append(fm.SceneEntity(
            timestamp=stamp, frame_id=FRAME, id=f"reference/{i + 1}",
            spheres=[fm.SpherePrimitive(pose=_pose(ref[i, 0], ref[i, 1], ref_heading[i]),
                                        size=fm.Vector3(x=0.025, y=0.025, z=0.025),
                                        color=fm.Color(r=r, g=g, b=b, a=0.45))]))
    linked = set(zip(receivers.tolist(), senders.tolist()))
    pts, cols = [], []
    for i, j in sorted(linked):
        both = (j, i) in linked
        if both and j > i:
            continue                     # the pair is drawn once, from its lower receiver
        if not (np.all(np.isfinite(q[i, :2])) and np.all(np.isfinite(q[j, :2]))):
            continue
        pts += [fm.Point3(x=float(q[j, 0]), y=float(q[j, 1]), z=0.005),
                fm.Point3(x=float(q[i, 0]), y=float(q[i, 1]), z=0.005)]
        cols += [_colour(BOTH_WAYS), _colour(BOTH_WAYS)] if both else [_colour(ONE_WAY_FROM), _colour(ONE_WAY_TO)]
    if pts:
        ents.append(fm.SceneEntity(timestamp=stamp, frame_id=FRAME, id="edges", lines=[fm.LinePrimitive(
            type=fm.LinePrimitiveLineType.LineList, thickness=0.006, points=pts, colors=cols)]))
    if paths is not None:
        for i in range(m):
            r, g, b = robot_colour(i, m)
            ents.append(fm.SceneEntity(timestamp=stamp, frame_id=FRAME, id=f"path/{i + 1}", lines=[fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineStrip, thickness=0.002,
                points=[fm.Point3(x=float(x), y=float(y), z=0.0) for x, y in paths[:, i]],
                color=fm.Color(r=r, g=g, b=b, a=0.35))]))
    return fm.SceneUpdate(entities=ents)


def link_schedule(sc, run_id=None, xi=None):
    """Error messages delivered per edge at each frame by the exchange rules: ``(msgs, bytes)``.

    Both ``(l, E)`` int arrays; edges in the scenario's order (``sc.receivers``/``sc.senders``).
    At frame k receiver i takes sender j's message of frame ``s = wanted_frame(k)`` when s is new
    and the message is not lost (:mod:`formation.exchange`); its payload is
    ``wire.error_size(run_id, s)`` bytes. This is what a lockstep run delivers, exactly; a
    realtime run delivers it up to timing. With ``trigger = "event"`` who published depends on the
    errors: ``xi`` ``(n, m, 4)`` (the record's, frames 0..n-1) gives the schedule of those n frames
    (hold markers are not error messages and are not counted).
    """
    run_id = run_id or "00000000"
    c = sc.comm
    E = len(sc.receivers)
    event = c.get("trigger") == "event"
    if event and xi is None:
        raise ValueError("link_schedule: the event trigger needs the errors xi")
    pub = exchange.publications(c, sc.dt, xi) if event else None
    frames = len(pub) if event else sc.frames
    msgs = np.zeros((frames, E), np.int64)
    nbytes = np.zeros((frames, E), np.int64)
    last = -1
    for k in range(frames):
        s = exchange.wanted_frame(k, c["share_every"], c["delay_frames"])
        if s < 0 or s == last:
            continue
        last = s
        arrive = ~exchange.lost(sc.seed, sc.receivers, sc.senders, s, c["loss"])
        if event:
            arrive &= pub[s][sc.senders]
        msgs[k] = arrive
        nbytes[k] = arrive * wire.error_size(run_id, s)
    return msgs, nbytes


def frames_per_window(sc) -> int:
    """Frames in one second of experiment time (at least 1)."""
    return max(1, int(round(1.0 / sc.dt)))


def links_msg(sc, k0, k1, msgs, nbytes):
    """/links for frames ``[k0, k1)`` from per-edge sums ``msgs``/``nbytes`` ``(E,)`` over them."""
    span = (k1 - k0) * sc.dt
    links = [{"link": f"{j + 1}->{i + 1}", "msgs_per_s": float(n) / span, "bytes_per_s": float(b) / span}
             for i, j, n, b in zip(sc.receivers.tolist(), sc.senders.tolist(), msgs, nbytes)]
    return {"t0": k0 * sc.dt, "t1": k1 * sc.dt, "total_msgs_per_s": float(np.sum(msgs)) / span,
            "total_bytes_per_s": float(np.sum(nbytes)) / span, "links": links}


def running_indicators(xi, ref, meas, mu_ind=1.0, mu_form=1.0):
    """``(P_ind(k), P_form(k), P_total(k))``, each ``(l,)``, over frames 0..k (eqs. 27-30).

    ``xi`` ``(l, m, 4)``, ``ref`` and ``meas`` ``(l, m, 2)``, all complete (no NaN).
    """
    l = xi.shape[0]
    n = np.arange(1, l + 1, dtype=float)
    pind = np.sqrt(np.cumsum(np.sum(xi * xi, axis=2), axis=0) / n[:, None]).sum(axis=1)
    i, j = np.triu_indices(xi.shape[1], k=1)
    dr = ref[:, i] - ref[:, j]
    dz = meas[:, i] - meas[:, j]
    delta = np.hypot(dr[..., 0], dr[..., 1]) - np.hypot(dz[..., 0], dz[..., 1])
    pform = np.sqrt(np.cumsum(delta * delta, axis=0) / n[:, None]).sum(axis=1)
    return pind, pform, mu_ind * pind + mu_form * pform


def indicators_msg(k, t, pind, pform, ptotal):
    return {"k": int(k), "t": float(t), "P_ind": float(pind), "P_form": float(pform), "P_total": float(ptotal)}


def log_msg(t_ns, level, text):
    levels = {"info": fm.LogLevel.Info, "warning": fm.LogLevel.Warning, "error": fm.LogLevel.Error}
    return fm.Log(timestamp=_stamp(t_ns), level=levels[level], message=text, name="formation")


def run_events(summary, sc):
    """``[(t, level, text)]`` of a finished run, from its summary, in time order.

    Perturbations at their frame (the tracker's list when it reported one, else the config's);
    losses and rejoins at their wall-clock offset from the start (clipped to the run); rejected
    and lost messages, missing frames and a failure at the end.
    """
    T = max(sc.frames - 1, 0) * sc.dt
    out = []
    applied = (summary.get("tracker") or {}).get("perturbations_applied")
    if applied is not None:
        for p in applied:
            out.append((float(p["t"]), "info", f"perturbation: robot {p['robot']} put at "
                        + ", ".join(f"{x:.4f}" for x in p["pose"])))
    else:
        for p in sc.perturbations:
            how = (f"moved by {list(map(float, p.offset))}" if p.offset is not None
                   else f"put at {list(map(float, p.pose))}")
            out.append((p.frame * sc.dt, "info", f"perturbation: robot {p.robot + 1} {how}"))
    for ev in summary.get("events") or []:
        wall = ev.get("wall_s")
        t = T if wall is None else min(max(float(wall), 0.0), T)
        out.append((t, "warning", str(ev.get("event"))))
    rejected = summary.get("rejected_messages") or 0
    if rejected:
        why = ", ".join(f"{k}: {v}" for k, v in (summary.get("rejected_by_reason") or {}).items())
        out.append((T, "warning", f"rejected {rejected} message(s) ({why})"))
    lost = summary.get("lost_messages") or 0
    if lost:
        out.append((T, "info", f"{lost} error message(s) lost by the emulated link loss"))
    missing = summary.get("missing_frames") or {}
    if missing:
        out.append((T, "warning", "missing frames: " + ", ".join(f"robot {i}: {n}" for i, n in missing.items())))
    if summary.get("error"):
        out.append((T, "error", f"run failed: {summary['error']}"))
    return sorted(out, key=lambda e: e[0])


class Channels:
    """The typed and JSON channels of a run, on one :class:`foxglove.Context`; robots added as needed."""

    def __init__(self, context):
        self.ctx = context
        self.robots = []                     # per robot: (pose, measured, reference, error, cmd)
        self.scene = fch.SceneUpdateChannel("/scene", context=context)
        self.links = foxglove.Channel("/links", schema=LINKS_SCHEMA, context=context)
        self.indicators = foxglove.Channel("/indicators", schema=INDICATORS_SCHEMA, context=context)
        self.events = fch.LogChannel("/events", context=context)

    def robot(self, i):
        """Channels of robot i (0-based)."""
        while len(self.robots) <= i:
            n = len(self.robots) + 1
            c = self.ctx
            self.robots.append((fch.PoseInFrameChannel(f"/robot/{n}/pose", context=c),
                                fch.PoseInFrameChannel(f"/robot/{n}/measured", context=c),
                                fch.PoseInFrameChannel(f"/robot/{n}/reference", context=c),
                                foxglove.Channel(f"/robot/{n}/error", schema=ERROR_SCHEMA, context=c),
                                foxglove.Channel(f"/robot/{n}/cmd", schema=CMD_SCHEMA, context=c)))
        return self.robots[i]

    def close(self):
        for group in self.robots:
            for ch in group:
                ch.close()
        for ch in (self.scene, self.links, self.indicators, self.events):
            ch.close()


def json_metadata(obj) -> dict[str, str]:
    """MCAP metadata (string to string) for a JSON document: ``{"json": ...}``."""
    from .results import _jsonable
    return {"json": json.dumps(_jsonable(obj))}
