"""Where each process spends its time in a lockstep frame: CPU per role and a py-spy breakdown.

    .venv/bin/python tools/profile_roles.py [--robots 4] [--duration 20] [--rate 250] [--json OUT]

Starts a router, the tracker and the agents with the per-role commands (as `tools/cpu_split.py`),
attaches `py-spy record` (non-blocking, Python frames only; `pip install py-spy`) to the router,
the tracker, agent 1 and the supervisor, runs one lockstep supervisor (ring E, one robot
displaced) and prints, per process, its CPU ms per frame (from /proc, the whole process:
Python and Zenoh's native threads) and how its sampled Python time splits into categories:

    wait           a thread blocked in a queue, event or sleep (py-spy may sample it as busy): not CPU
    zenoh cb       zenoh-python's callback thread in native code (taking a sample, the GIL)
    zenoh put      a line calling ``.put(`` (the publish, into Zenoh's native code)
    decode         formation/wire.py decoders and validation
    encode         formation/wire.py encoders (msgpack)
    hand-off       formation/node.py Inbox (the callback's filter and queue) and queue/threading
    control        the robot brain and its core (formation/controller, exchange, unicycle, trajectory,
                   agents/robot.py) and numpy under them
    lab            tracker/lab.py (bodies, camera)
    record         supervisor/recorder.py
    loop           the role's own event loop and handlers (agents/, tracker/, supervisor/ process.py)
    other          anything else (imports at start-up, zenoh session set-up, ...)

py-spy counts a sample for every thread not waiting, so ms per frame of a category is
``samples / rate / frames``. Numbers are CPU on a shared machine: compare runs side by side.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from formation.launch import LocalFleet  # noqa: E402

sys.path.insert(0, str(ROOT / "tools"))
from cpu_split import cpu_seconds  # noqa: E402

CATEGORIES = ("wait", "zenoh cb", "zenoh put", "decode", "encode", "hand-off", "control", "lab", "record", "loop", "other")
_lines = {}


def _line(path, n):
    if path not in _lines:
        try:
            _lines[path] = Path(path).read_text().splitlines()
        except OSError:
            _lines[path] = []
    src = _lines[path]
    return src[n - 1] if 0 < n <= len(src) else ""


def _frame(text):
    """``func (path:line)`` -> (func, path, line)."""
    func, _, rest = text.partition(" (")
    path, _, line = rest.rstrip(")").rpartition(":")
    try:
        return func, path, int(line)
    except ValueError:
        return func, path, 0


WAITS = ("get (", "wait (", "sleep (", "_wait_for_tstate_lock (")


def classify(stack: list[str]) -> str:
    """The category of one sampled stack (outermost first), from its innermost project frame."""
    if stack and stack[-1].startswith(WAITS) or stack and "inbox.get(" in _line(*_frame(stack[-1])[1:]):
        return "wait"
    if len(stack) <= 3 and stack and _frame(stack[-1])[1].endswith("/threading.py"):
        return "zenoh cb"
    for text in reversed(stack):
        func, path, line = _frame(text)
        if not path.startswith(str(ROOT)) or "/.venv/" in path:
            if path.endswith(("/queue.py", "/threading.py")):
                return "hand-off"
            continue
        rel = os.path.relpath(path, ROOT)
        if ".put(" in _line(path, line):
            return "zenoh put"
        if rel == "formation/wire.py":
            return "encode" if func.startswith(("encode", "pack")) else "decode"
        if rel == "formation/node.py":
            return "hand-off"
        if rel in ("formation/controller.py", "formation/exchange.py", "formation/unicycle.py",
                   "formation/trajectory.py", "agents/robot.py", "formation/scenario.py"):
            return "control"
        if rel.startswith("tracker/lab"):
            return "lab"
        if rel == "supervisor/recorder.py":
            return "record"
        if rel in ("agents/process.py", "tracker/process.py", "supervisor/process.py"):
            return "loop"
        return "other"
    return "other"


def breakdown(raw_path) -> Counter:
    out = Counter()
    try:
        text = Path(raw_path).read_text()
    except OSError:
        return out
    for row in text.splitlines():
        stack, _, n = row.rpartition(" ")
        if not stack or not n.isdigit():
            continue
        frames = stack.split(";")
        out[classify(frames)] += int(n)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--duration", type=float, default=20.0, help="s of experiment time (30 frames/s)")
    ap.add_argument("--rate", type=int, default=100, help="py-spy samples per second")
    ap.add_argument("--json", default=None, help="write the figures here too")
    ap.add_argument("--raw", default=None, help="keep py-spy's raw stacks in this folder")
    args = ap.parse_args()
    pyspy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    tmp = Path(tempfile.mkdtemp(prefix="profile-roles-"))
    cfg = tmp / "run.toml"
    cfg.write_text(f'[experiment]\nduration = {args.duration}\nfleet = "prof"\n[topology]\npreset = "E"\n'
                   f'[trajectory]\nrobots = {args.robots}\n[[initial]]\nrobot = 1\noffset = [-0.1, 0.05, 0.0]\n')
    system = LocalFleet(tmp / "logs", args.robots, "prof")
    spies = {}
    out = ""
    try:
        time.sleep(2.0 + 0.05 * args.robots)
        watched = {n: p for n, p in system.procs.items() if n in ("router", "tracker", "agent1")}
        before = {name: cpu_seconds(p.pid) for name, p in system.procs.items()}
        sup = subprocess.Popen(system.supervisor_argv(cfg, tmp / "out"), stdout=subprocess.PIPE, text=True)
        watched["supervisor"] = sup
        for name, p in watched.items():
            spies[name] = subprocess.Popen([pyspy, "record", "--nonblocking", "--full-filenames", "-r", str(args.rate), "-f", "raw",
                                            "-o", str(tmp / f"{name}.txt"), "--pid", str(p.pid)],
                                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t0 = time.perf_counter()
        sup_before = None
        while sup_before is None and sup.poll() is None:
            try:
                sup_before = cpu_seconds(sup.pid)
            except OSError:
                time.sleep(0.01)
        out, _ = sup.communicate()
        wall = time.perf_counter() - t0
        after = {name: cpu_seconds(p.pid) for name, p in system.procs.items()}
        for name, spy in spies.items():
            if spy.poll() is None:
                spy.send_signal(signal.SIGINT)
        for spy in spies.values():
            try:
                spy.wait(20)
            except subprocess.TimeoutExpired:
                spy.kill()
                spy.wait()
        if args.raw:
            os.makedirs(args.raw, exist_ok=True)
            for name in spies:
                if (tmp / f"{name}.txt").exists():
                    shutil.copy(tmp / f"{name}.txt", Path(args.raw) / f"{name}.txt")
        frames = round(args.duration * 30)
        result = {"robots": args.robots, "frames": frames, "supervisor_wall_s": wall,
                  "run": next((ln for ln in out.splitlines() if ln.startswith("wall")), ""), "roles": {}}
        agents_cpu = [after[n] - before[n] for n in before if n.startswith("agent")]
        for name in ("router", "tracker", "agent1", "supervisor"):
            if name == "supervisor":
                cpu = None
            else:
                cpu = after[name] - before[name]
            counts = breakdown(tmp / f"{name}.txt")
            result["roles"][name] = {"cpu_ms_per_frame": None if cpu is None else 1000 * cpu / frames,
                                     "py_ms_per_frame": {c: 1000 * counts[c] / args.rate / frames
                                                         for c in CATEGORIES}}
        result["agents_cpu_ms_per_frame_mean"] = 1000 * sum(agents_cpu) / len(agents_cpu) / frames
    finally:
        for spy in spies.values():
            if spy.poll() is None:
                spy.kill()
        system.stop()
        shutil.rmtree(tmp, ignore_errors=True)
    print(result["run"])
    print(f"agents: mean {result['agents_cpu_ms_per_frame_mean']:.2f} CPU ms per frame")
    head = f"{'process':10s} {'cpu ms/f':>8s} " + " ".join(f"{c:>9s}" for c in CATEGORIES)
    print(head)
    for name, r in result["roles"].items():
        cpu = "-" if r["cpu_ms_per_frame"] is None else f"{r['cpu_ms_per_frame']:.3f}"
        print(f"{name:10s} {cpu:>8s} " + " ".join(f"{r['py_ms_per_frame'][c]:9.3f}" for c in CATEGORIES))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
