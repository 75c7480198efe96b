"""``formation reference`` and ``formation sweep --runner reference``: runs in this process.

:func:`run` is one configuration through :func:`formation.simulation.run` (the exact loop,
driving the processes' own logic), timed, with the summary the supervisor would write
(:meth:`formation.supervisor.recorder.Recorder.summary`, ``mode = "reference"``; the keys of
:data:`formation.results.SUMMARY_SCHEMA`): ``wall_time_s`` the frame loop, ``frames_per_s``,
``total_time_s`` the whole call (scenario build and summary included).
"""
from __future__ import annotations

import time

from formation.supervisor.recorder import Recorder

from . import results, scenario, simulation
from .record import FillAhead, Record
from .results import RECORD_ARRAYS
from .sweep import run_dirs


def run(cfg, progress=None, out_dir=None):
    """One resolved configuration: ``(summary, record)``. ``progress(k, l)`` now and then.

    ``out_dir``: also write ``out_dir/record.npz`` while the loop runs
    (:class:`formation.results.RecordStream`, finished before this returns); then
    :func:`formation.results.write_all` is called with ``npz=False``. The record's start values
    (NaN, as :meth:`formation.record.Record.empty`) are filled in ahead of the loop by a thread
    (:class:`formation.record.FillAhead`), the record itself written while the loop goes.
    """
    t_all = time.perf_counter()
    sc = scenario.build(cfg)
    t0 = time.perf_counter()
    rec = Record.unfilled(sc.frames, sc.m)
    # the loop writes every entry of every frame; its NaN/False start values go in ahead of it
    ahead = FillAhead(rec, [name for name in RECORD_ARRAYS if name not in ("t", "ref")])
    stream = None
    try:
        recorder = Recorder(sc, rec)                 # writes t and ref
        if out_dir is not None:
            stream = results.RecordStream(out_dir, rec)

        def on_frames(n):                            # frames 0..n-1 are final; frame n comes next
            ahead.wait(n)
            if stream is not None:
                stream.frames_done(n)

        ahead.wait(0)
        simulation.run(sc, progress=progress, recorder=recorder, on_frames=on_frames)
        wall = time.perf_counter() - t0
        summary = recorder.summary(mode="reference", wall_time_s=wall,
                                   frames_per_s=sc.frames / wall if wall > 0 else None,
                                   total_time_s=time.perf_counter() - t_all)
    except BaseException:
        ahead.stop()
        if stream is not None:
            stream.abort()
        raise
    ahead.stop()
    if stream is not None:
        stream.close()                  # the writer had the last block as soon as the loop ended
    return summary, rec


def run_sweep(specs, out_dir, progress=None, figures=True, mcap=False):
    """Every :class:`formation.sweep.RunSpec`, written to ``D/runs/<name>/``; returns the summaries.

    ``progress(done, name, frame=None, frames=None)`` as :class:`formation.report.ProgressBar`;
    ``mcap`` also writes each run's ``run.mcap``.
    """
    summaries = []
    for n, (spec, d) in enumerate(zip(specs, run_dirs(out_dir, specs))):
        if progress is not None:
            progress(n, spec.name, 0, scenario.frame_count(spec.cfg))
        hook = (lambda k, l, _n=n, _s=spec: progress(_n, _s.name, k + 1, l)) if progress is not None else None
        summary, rec = run(spec.cfg, progress=hook, out_dir=d)
        results.write_all(d, rec, summary, figures=figures, mcap=mcap, npz=False)
        summaries.append(summary)
        if progress is not None:
            progress(n + 1, spec.name)
    return summaries
