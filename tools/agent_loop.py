"""An agent's Python work per frame in a hot loop, with no Zenoh: the wire decoders, its brain and
the wire encoders.

    .venv/bin/python tools/agent_loop.py [--robots 4] [--frames 5000] [--preset E | --generator ring] [--json]

Every robot's :class:`agents.robot.RobotBrain` of the scenario `tools/floor.py --work` runs (one
robot displaced) is driven in one process through lockstep frames: each pose is encoded as the
tracker does and decoded as the agent does (:func:`formation.wire.decode_pose`), the brain's error
is encoded and decoded by each neighbour (:func:`formation.wire.decode_exchange`), and the command
is encoded. The poses are the brains' own estimates moved by their commands through the body model,
so the control law runs on a moving fleet. Prints the microseconds per agent-frame of each step:
what an agent costs when its code and data stay in the caches. `README.md` ("The ladder") compares
it with what the same code costs in the fleet.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import types
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import floor  # noqa: E402

STEPS = ("decode_pose", "on_pose", "encode_error", "decode_error", "on_error", "encode_cmd")


def measure(robots=4, frames=5000, preset=None, generator="ring") -> dict:
    """``{"us_per_agent_frame": {step: us}, "total_us", "commands", "frames", "robots"}``."""
    from agents.robot import RobotBrain
    from formation import unicycle, wire
    a = types.SimpleNamespace(preset=preset, generator=None if preset else generator, frames=frames,
                              robots=robots, realtime=False)
    sc = floor._scenario(a)
    m, run, pc = sc.m, floor.WIRE_RUN, time.perf_counter
    brains = [RobotBrain(sc, i) for i in range(m)]
    poses = sc.pose0.copy()
    spent = dict.fromkeys(STEPS, 0.0)
    commands = 0
    v, omega = [0.0] * m, [0.0] * m
    for k in range(frames):
        ts = time.time()
        sent = [wire.encode_pose(run, k, i + 1, p, True, ts) for i, p in enumerate(poses.tolist())]
        errors = {}
        for i, b in enumerate(brains):
            t0 = pc()
            kk, p, ok, _ts = wire.decode_pose(sent[i], run, i + 1, sc.frames)
            t1 = pc()
            out, _why = b.on_pose(kk, p, ok)
            t2 = pc()
            for o in out:
                if o[0] == "error":
                    errors[i] = wire.encode_error(run, o[1], i + 1, o[2], ts)
            spent["decode_pose"] += t1 - t0
            spent["on_pose"] += t2 - t1
            spent["encode_error"] += pc() - t2
        for i, b in enumerate(brains):
            for j in b.nbrs:
                payload = errors.get(j)
                if payload is None:
                    continue
                t0 = pc()
                kk, x, _ts = wire.decode_exchange(payload, run, j + 1, sc.frames)
                t1 = pc()
                out, _why = b.on_error(j, kk, x, len(payload))
                t2 = pc()
                for o in out:
                    if o[0] == "cmd":
                        wire.encode_cmd(run, o[1], i + 1, o[2], o[3], o[4], o[5], ts)
                        v[i], omega[i] = o[2], o[3]
                        commands += 1
                spent["decode_error"] += t1 - t0
                spent["on_error"] += t2 - t1
                spent["encode_cmd"] += pc() - t2
        poses, _, _ = unicycle.step(poses, v, omega, sc.dt, *sc.limits)
    per = {s: 1e6 * t / (frames * m) for s, t in spent.items()}
    return {"robots": m, "frames": frames, "commands": commands, "us_per_agent_frame": per,
            "total_us": sum(per.values())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--frames", type=int, default=5000)
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--preset", default=None, help="topology preset A..F (4 robots)")
    g.add_argument("--generator", default="ring", help="topology generator (default ring)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = measure(a.robots, a.frames, a.preset, a.generator)
    if a.json:
        print(json.dumps(res))
        return 0
    print(f"agent_loop: {res['robots']} robots, {res['frames']} frames, {res['commands']} commands")
    for step, us in res["us_per_agent_frame"].items():
        print(f"  {step:14s} {us:6.2f} us per agent-frame")
    print(f"  {'total':14s} {res['total_us']:6.2f} us per agent-frame")
    return 0


if __name__ == "__main__":
    sys.exit(main())
