"""Where the wall time of ``formation reference`` goes, step by step, in one process.

    .venv/bin/python tools/reference_split.py [--config experiments/bench/reference-1000.toml]
                                              [--out /tmp/reference-split] [--at-end]
    .venv/bin/python tools/reference_split.py --steps 3000

Runs the steps of ``formation reference --no-figures`` (formation.reference.run, then
formation.results.write_all) one after the other and prints the wall time of each, the load
average and the peak RSS. By default the steps are today's: the record's start values filled in
ahead of the loop (record.FillAhead) and record.npz written during it (results.RecordStream).
``--at-end`` runs them as before that change: Record.empty before the loop, numpy.savez after the
summary. P_form is computed twice (the first call also loads the compiled kernel); the summary's
is the second.

``--steps N`` instead times each call of the loop's body over its first N frames (the lab, the
recorder, the robot brain, the exchange; the first 100 frames left out) and prints the fastest
and the median microseconds per frame of each.
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

T_START = time.perf_counter()
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from formation import config, indicators, results, scenario, simulation  # noqa: E402
from formation.agents.robot import RobotBrain  # noqa: E402
from formation.exchange import InProcessDelivery  # noqa: E402
from formation.record import FillAhead, Record  # noqa: E402
from formation.supervisor.recorder import Recorder  # noqa: E402
from formation.tracker.lab import Lab  # noqa: E402


def per_step(sc, frames):
    """Microseconds per call of each step of the loop of formation.simulation.run: name -> list."""
    lab, brain, rec = Lab(sc), RobotBrain(sc, range(sc.m)), Recorder(sc)
    delivery = InProcessDelivery(brain.neighbours, holds=brain.sharing.holds(sc.cfg["experiment"]["mode"] == "lockstep"))
    times = {}

    def tm(name, f):
        t = time.perf_counter()
        out = f()
        times.setdefault(name, []).append(1e6 * (time.perf_counter() - t))
        return out

    for k in range(min(frames, sc.frames)):
        q, z, ok = tm("lab.frame", lambda: lab.frame(k))
        tm("recorder.on_truth", lambda: rec.on_truth(k, q, z, ok))
        xi = tm("brain.sense", lambda: brain.sense(k, z, ok))
        pub = tm("brain.sharing.decide", lambda: brain.sharing.decide(k, xi))
        tm("delivery.deliver", lambda: delivery.deliver(k, xi, pub))
        _, z_used, xi, v, omega = tm("brain.act", brain.act)
        tm("recorder.on_cmd", lambda: rec.on_cmd(brain.rows, k, v, omega, z_used, xi))
        tm("lab.step", lambda: lab.step(v, omega))
    return {name: sorted(v[100:]) or sorted(v) for name, v in times.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="experiments/bench/reference-1000.toml")
    ap.add_argument("--out", default="/tmp/reference-split")
    ap.add_argument("--at-end", action="store_true", help="the steps as before: record.npz written at the end")
    ap.add_argument("--steps", type=int, metavar="N", help="time each call of the loop's body over N frames")
    a = ap.parse_args(argv)
    if a.steps:
        sc = scenario.build(config.load(a.config))
        load0 = os.getloadavg()
        res = per_step(sc, a.steps)
        print(f"loop body, {sc.m} robots, frames 100..{min(a.steps, sc.frames) - 1}: microseconds per frame")
        for name, v in res.items():
            print(f"  {name:22s} fastest {v[0]:8.1f}   median {v[len(v) // 2]:8.1f}")
        best = sum(v[0] for v in res.values())
        print(f"  {'sum':22s} fastest {best:8.1f}   median {sum(v[len(v) // 2] for v in res.values()):8.1f}"
              f"   (fastest x {sc.frames} frames: {best * sc.frames / 1e6:.2f} s)")
        print(f"load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} at the start, "
              f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} at the end")
        return 0
    steps = {"imports (formation, numpy)": time.perf_counter() - T_START}
    load0 = os.getloadavg()
    sc = scenario.build(config.load(a.config))
    results.prepare_out(a.out)

    def timed(name, f):
        t = time.perf_counter()
        out = f()
        steps[name] = steps.get(name, 0.0) + time.perf_counter() - t
        return out

    if a.at_end:
        recorder = timed("record set-up (Record.empty, t, ref)", lambda: Recorder(sc))
        timed("loop", lambda: simulation.run(sc, recorder=recorder))
        rec, ahead, stream = recorder.rec, None, None
    else:
        rec = Record.unfilled(sc.frames, sc.m)
        ahead = FillAhead(rec, [n for n in results.RECORD_ARRAYS if n not in ("t", "ref")])
        recorder = timed("record set-up (t, ref)", lambda: Recorder(sc, rec))
        stream = results.RecordStream(a.out, rec)

        def on_frames(n):
            ahead.wait(n)
            stream.frames_done(n)

        timed("loop", lambda: (ahead.wait(0), simulation.run(sc, recorder=recorder, on_frames=on_frames)))
    timed("P_ind", lambda: indicators.p_ind(rec.xi, recorder.have_cmd))
    timed("numba import, kernel load", lambda: __import__("formation.pform_kernel"))
    timed("P_form, first call", lambda: indicators.p_form(rec.ref, rec.pose_meas[:, :, :2], recorder.have_cmd))
    summary = timed("summary (P_form again)", lambda: recorder.summary(mode="reference"))
    if a.at_end:
        timed("record.npz (numpy.savez)", lambda: results.write_record(a.out, rec))
    else:
        timed("record.npz (what is left, headers)", lambda: (ahead.stop(), stream.close()))
    timed("summary.json", lambda: results.write_summary(a.out, summary))
    total = time.perf_counter() - T_START
    print(f"formation reference steps, {sc.m} robots x {sc.frames} frames"
          f" ({'record.npz at the end' if a.at_end else 'record.npz during the loop'}):")
    for name, s in steps.items():
        print(f"  {name:40s} {s:6.2f} s")
    print(f"  {'total (P_form twice)':40s} {total:6.2f} s")
    print(f"P_form {summary['P_form']!r}; peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss} kB; "
          f"load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} at the start, "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
