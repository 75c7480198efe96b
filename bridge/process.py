"""The ROS 2 bridge process: real robots over rmw_zenoh in place of the simulated lab.

Inputs:  ``formation/<fleet>/run``, ``robot/*/cmd``; on the ROS side each robot's pose topic
         (``geometry_msgs/msg/PoseStamped`` or ``nav_msgs/msg/Odometry``).
Outputs: ``robot/<i>/pose`` (the robot's measured pose as its camera frame), ``stats/bridge/0``;
         on the ROS side each robot's ``cmd_vel`` (``geometry_msgs/msg/Twist``, linear.x = v,
         angular.z = omega); liveliness ``alive/bridge/0`` and the ROS graph tokens of one node
         ``/formation_bridge`` with a publisher and a subscription per robot.

A run with ``[arena] source = "ros2"`` (realtime only) is timed like the tracker's: frame k of the
run is at ``t0 + k dt`` on the wall clock, and a pose stamped ``s`` (its header stamp, seconds since
the epoch) becomes frame ``k = round((s - t0) / dt)``, so the agents run unchanged. A robot is
sent a zero Twist when the run ends, is aborted or the bridge stops, when its poses stop for
:data:`gate.POSE_TIMEOUT` (it is reported missing and not driven until they come back), and when
its commands stop for :data:`gate.COMMAND_TIMEOUT` (watchdog). The logic is :class:`gate.Gate`.
``formation.bridge.guard`` sends the zero Twists if this process dies without doing so (SIGKILL).
With ``--keys`` both speak mutual TLS as identity ``bridge`` (:mod:`formation.security`).
"""
from __future__ import annotations

import os
import subprocess
import sys
import time

import zenoh

from formation import config, node, ros2_wire, scenario, wire
from formation.config import ConfigError

from .gate import Gate

START_LEAD = 0.2            # s between "start" and frame 0, as the tracker
SAMPLES_MAX = 200_000
NODE_NAME = "formation_bridge"
POSE_MAX = 4096             # bytes: a CDR PoseStamped or Odometry is far smaller


class Stop(Exception):
    """The run ends early: abort from the supervisor or a signal."""


class RobotLink:
    """One robot's ROS endpoints: the cmd_vel publisher (with its gid and sequence) and pose subscriber."""

    def __init__(self, bridge, i):
        b = bridge
        self.cmd_topic = ros2_wire.topic_name(b.cmd_template, i)
        self.pose_topic = ros2_wire.topic_name(b.pose_template, i)
        self.cmd_key = ros2_wire.topic_key(b.domain, self.cmd_topic, ros2_wire.TWIST)
        self.pose_key = ros2_wire.topic_key(b.domain, self.pose_topic, b.pose_type)
        eid_pub, eid_sub = 2 * i - 1, 2 * i            # entity ids after the node's own 0
        mp = ros2_wire.endpoint_token(b.domain, b.zid, 0, eid_pub, "MP", "/", NODE_NAME, self.cmd_topic,
                                      ros2_wire.TWIST)
        ms = ros2_wire.endpoint_token(b.domain, b.zid, 0, eid_sub, "MS", "/", NODE_NAME, self.pose_topic,
                                      b.pose_type)
        self.gid = ros2_wire.gid_of(mp)
        self.seq = 0
        self.pub = b.s.declare_publisher(self.cmd_key, encoding=zenoh.Encoding(ros2_wire.ENCODING),
                                         congestion_control=zenoh.CongestionControl.BLOCK)
        # events ("pose", key, (i, payload, attachment)), i 1-based; bounded like every subscription
        self.sub = b.inbox.subscribe(b.s, self.pose_key, "pose", cap=POSE_MAX, attachment=True,
                                     decode=lambda _k, v: (i, *v))
        lv = b.s.liveliness()
        self.tokens = [lv.declare_token(mp), lv.declare_token(ms)]

    def send(self, v, w):
        self.seq += 1
        self.pub.put(ros2_wire.encode_twist(v, w),
                     attachment=ros2_wire.attachment(self.seq, time.time_ns(), self.gid))

    def close(self):
        node.close_quietly(self.sub, self.pub, *self.tokens)


class Bridge:
    def __init__(self, session, fleet, domain, cmd_template, pose_template, pose_type, guard=None):
        self.s = session
        self.fleet = fleet
        self.domain = domain
        self.cmd_template = cmd_template
        self.pose_template = pose_template
        self.pose_kind = pose_type
        self.pose_type = ros2_wire.POSE_TYPES[pose_type]
        self.decode_pose = ros2_wire.POSE_DECODERS[pose_type]
        self.guard = guard
        self.zid = str(session.info.zid())
        self.inbox = node.Inbox()
        self.run = None
        self.sc = None
        self.quit = False
        self.links = []
        self.rejected = {}
        self.pose_pubs = []
        self.stats_pub = node.publisher(session, wire.stats_key(fleet, "bridge", 0))
        self.subs = [self.inbox.subscribe(session, wire.run_key(fleet), "run",
                                          decode=lambda _k, b: wire.decode_run(b)),
                     self.inbox.subscribe(session, f"{wire.root(fleet)}/robot/*/cmd", "cmd", cap=wire.DATA_MAX)]
        lv = session.liveliness()
        self.tokens = [lv.declare_token(wire.alive_key(fleet, "bridge", 0)),
                       lv.declare_token(ros2_wire.node_token(domain, self.zid, 0, "/", NODE_NAME))]

    def reject(self, why):
        self.rejected[why] = self.rejected.get(why, 0) + 1

    def send(self, op, run=None, **fields):
        self.stats_pub.put(wire.encode_stats(self.run if run is None else run, op, node.identity("bridge", 0),
                                             **fields))

    def ensure_robots(self, m):
        """ROS endpoints for robots 1..m (kept across runs, like the tracker's publishers)."""
        while len(self.links) < m:
            i = len(self.links) + 1
            link = RobotLink(self, i)
            self.links.append(link)
            self.pose_pubs.append(node.publisher(self.s, wire.pose_key(self.fleet, i)))
            if self.guard is not None:
                try:
                    self.guard.write(f"{link.cmd_key}\n".encode())
                    self.guard.flush()
                except OSError:
                    self.guard = None

    def stop_robots(self, robots=None):
        """Zero Twist to the given robots (0-based), default all."""
        for i in range(len(self.links)) if robots is None else robots:
            self.links[i].send(0.0, 0.0)

    # ------------------------------------------------------------ control plane
    def prepare(self, run, cfg):
        try:
            cfg = config.from_wire(cfg)
            sc = scenario.build(cfg)
        except ConfigError as exc:
            self.reject("bad config")
            self.send("error", run=run, why=f"bridge: bad configuration: {exc}")
            return
        if cfg["arena"]["source"] != "ros2":
            return                          # a simulated-lab run: not ours
        self.run, self.sc, self.rejected = run, sc, {}
        self.ensure_robots(sc.m)
        self.send("ready")

    def control(self, msg, running):
        """A decoded run-key message (:class:`wire.RunMsg`); returns True when this run should start."""
        op, run = msg.op, msg.run
        if op == "prepare":
            if running:
                self.reject("busy")
            elif run != self.run or self.sc is None:
                self.prepare(run, msg.cfg)
            else:
                self.send("ready")
        elif run != self.run:
            if op not in ("end", "abort"):
                self.reject("other run")
        elif op == "start" and not running and self.sc is not None:
            return True
        elif op == "abort" and running:
            raise Stop(msg.why or "aborted by the supervisor")
        elif op in ("end", "abort"):
            self.stop_robots()
        return False

    # ------------------------------------------------------------ one run
    def run_realtime(self):
        """One run on the wall clock around :class:`Gate`; zero Twists to all at the end, whatever happens."""
        sc = self.sc
        m, dt, frames = sc.m, sc.dt, sc.frames
        run = self.run
        get = self.inbox.get
        links = self.links
        t0 = time.perf_counter() + START_LEAD
        gate = Gate(m, dt, frames, time.time() + START_LEAD, t0)
        fwd = [(-1, 0.0)] * m            # (k, perf time) of each robot's last forwarded pose
        lat = []

        def on_pose(i, payload, att, now):
            try:
                ros2_wire.parse_attachment(att)
                stamp, x, y, th = self.decode_pose(payload)
            except wire.Reject as r:
                self.reject(str(r))
                return
            k, why = gate.pose(i, stamp, time.time(), now)
            if k is None:
                if why:
                    self.reject(why)
                return
            fwd[i] = (k, now)
            self.pose_pubs[i].put(wire.encode_pose(run, k, i + 1, (x, y, th), True, time.time()))

        def on_cmd(key, payload, now):
            try:
                i, k, v, w = wire.decode_cmd_on(key, payload, run, m)[:4]
            except wire.Reject as r:
                self.reject(str(r))
                return
            why = gate.command(i, k, v, w, now)
            if why:
                self.reject(why)
                return
            links[i].send(v, w)
            if fwd[i][0] == k and len(lat) < SAMPLES_MAX:
                lat.append(1000.0 * (now - fwd[i][1]))

        error = None
        t_end = t0 + frames * dt
        t_check = t0 + dt
        try:
            while True:
                now = time.perf_counter()
                if now >= t_end:
                    break
                if now >= t_check:
                    self.stop_robots(gate.check(now))
                    t_check = now + dt
                ev = get(min(t_check, t_end) - now)
                if ev is None:
                    continue
                tag = ev[0]
                if tag == "pose":
                    i, payload, att = ev[2]
                    if i <= m:                       # links of robots beyond this run's m stay idle
                        on_pose(i - 1, payload, att, time.perf_counter())
                elif tag == "cmd":
                    on_cmd(ev[1], ev[2], time.perf_counter())
                elif tag == "signal":
                    self.quit = True
                    raise Stop(f"bridge stopped by {ev[1]}")
                else:
                    self.control(ev[2], running=True)
        except Stop as stop:
            error = str(stop)
        finally:
            self.stop_robots()
        gate.finish(time.perf_counter())
        return {"error": error, "frames_done": None if error else frames, "lat_cmd_ms": lat,
                "missing_cmds": int(sum(frames - n for n in gate.twists_out)),
                "watchdog_stops": gate.stops["watchdog"], "loop_wall_s": time.perf_counter() - t0,
                "events": gate.events,
                "bridge": {"distro": ros2_wire.DISTRO, "rmw": ros2_wire.RMW_RELEASE, "domain": self.domain,
                           "pose_type": self.pose_type.name,
                           "cmd_topics": [ln.cmd_topic for ln in links[:m]],
                           "pose_topics": [ln.pose_topic for ln in links[:m]],
                           "poses_in": gate.poses_in, "twists_out": gate.twists_out,
                           "poses_outside_run": gate.outside, "missing_poses": gate.missing_poses(),
                           "zero_twists": {"end": m, **gate.stops}}}

    def run_frames(self):
        result = self.run_realtime()
        for why, n in self.inbox.take_dropped().items():
            self.rejected[why] = self.rejected.get(why, 0) + n
        result["rejected"] = self.rejected
        self.send("done", **result)
        self.sc = None

    def loop(self):
        self.inbox.on_signals()
        while not self.quit:
            ev = self.inbox.get(1.0)
            if ev is None:
                continue
            tag = ev[0]
            if tag == "signal":
                break
            if tag == "pose":
                continue                     # a robot's localization runs between runs too: not an error
            if tag == "cmd":
                self.reject("no run")
                continue
            if self.control(ev[2], running=False):
                self.run_frames()
        return 0

    def close(self):
        try:
            self.stop_robots()               # a real robot must not keep driving
        finally:
            for link in self.links:
                link.close()
            node.close_quietly(*self.subs, *self.pose_pubs, self.stats_pub, *self.tokens)


def start_guard(connect, keys=None):
    """The guard process (before any session is open here: no fork after a session); with ``keys`` it
    speaks as ``bridge`` too (the only identity the router lets put a Twist)."""
    try:
        return subprocess.Popen([sys.executable, "-m", "formation.bridge.guard", "--connect", ",".join(connect),
                                 *(["--keys", str(keys)] if keys else [])],
                                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=None,
                                start_new_session=True)
    except OSError as exc:
        print(f"formation bridge: warning: no guard process ({exc}); a SIGKILL would leave robots driving",
              file=sys.stderr)
        return None


def main(args):
    if not 0 <= args.ros_domain <= 232:
        raise SystemExit(f"formation bridge: error: --ros-domain must be 0..232, got {args.ros_domain}")
    for flag, tpl in (("--cmd-topic", args.cmd_topic), ("--pose-topic", args.pose_topic)):
        try:
            ros2_wire.check_topic_template(tpl)
        except ValueError as exc:
            raise SystemExit(f"formation bridge: error: {flag}: {exc}")
    keys = getattr(args, "keys", None)
    if keys:
        from formation import security
        security.tls_section(keys, security.BRIDGE)       # missing keys: one line, before the guard starts
    guard = None if os.environ.get("FORMATION_BRIDGE_NO_GUARD") else start_guard(args.connect, keys)
    try:
        return node.serve(args.connect,
                          lambda s: Bridge(s, args.fleet, args.ros_domain, args.cmd_topic, args.pose_topic,
                                           args.pose_type, guard.stdin if guard else None),
                          f"formation bridge: fleet {args.fleet!r}, ROS 2 {args.distro} domain {args.ros_domain} "
                          f"({ros2_wire.RMW_RELEASE}), {args.cmd_topic} <- commands, {args.pose_topic} "
                          f"({args.pose_type}) -> poses, connected to {', '.join(args.connect)}"
                          + (f", mutual TLS as bridge ({keys})" if keys else ""),
                          keys=keys, name="bridge")
    finally:
        if guard is not None:
            try:
                guard.stdin.close()          # EOF: the guard sends its zero Twists and exits
                guard.wait(5)
            except (OSError, subprocess.TimeoutExpired):
                guard.kill()
