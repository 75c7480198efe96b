"""The exact discrete-time loop (docs/design.md, "The discrete loop"), in one process.

This is the oracle the distributed runtime is checked against. It drives the
objects the processes run, so both compute every frame the same way:

* the lab (:class:`formation.tracker.lab.Lab`, the tracker's logic): bodies and camera;
* one robot brain over all m rows (:class:`formation.agents.robot.RobotBrain`, an
  agent's logic on one row each);
* the recorder (:class:`formation.supervisor.recorder.Recorder`, the supervisor's).

Frame period ``dt = 1/camera_rate``; at frame k, ``t_k = k dt``:

1. apply perturbations due (first frame with t_k >= t_p); measure ``z(k)``   (lab);
2. ``xi(k)`` from ``z(k)``, ``zeta(k)`` and ``r, r', r''`` at t_k             (brain.sense);
3. who publishes (periodic or event trigger), then the neighbour errors per
   :mod:`formation.exchange` (by default ``xi_j(k)``)                         (in memory here);
4. ``w``, ``(v, omega) = (zeta, u2/zeta)``, ``zeta(k+1) = zeta(k) + dt u1``  (brain.act);
5. wheel limits and exact unicycle integration over dt                      (lab.step).

The only part done differently from the processes is step 3: here every
robot's xi(k) is handed over in memory (:class:`formation.exchange.InProcessDelivery`),
there it travels on the wire (:class:`formation.exchange.WireDelivery`).
"""
from __future__ import annotations

import time

from formation.agents.robot import RobotBrain
from formation.supervisor.recorder import Recorder
from formation.tracker.lab import Lab

from .exchange import InProcessDelivery
from .record import Record
from .scenario import Scenario


def run(sc: Scenario, progress=None, recorder: Recorder | None = None, on_frames=None) -> Recorder:
    """Run the loop for ``sc.frames`` frames; returns the recorder. ``progress(k, l)`` now and then.

    ``recorder``: the :class:`Recorder` to fill (None: a new one). ``on_frames(n)`` after every
    frame: frames ``0..n-1`` of the record are final (:class:`formation.results.RecordStream`).
    """
    lab = Lab(sc)
    brain = RobotBrain(sc, range(sc.m))
    delivery = InProcessDelivery(brain.neighbours, holds=brain.sharing.holds(sc.cfg["experiment"]["mode"] == "lockstep"))
    if recorder is None:
        recorder = Recorder(sc)
    l = sc.frames
    tick = time.monotonic()
    for k in range(l):
        q, z, ok = lab.frame(k)
        recorder.on_truth(k, q, z, ok)
        xi = brain.sense(k, z, ok)
        delivery.deliver(k, xi, brain.sharing.decide(k, xi))
        _, z_used, xi, v, omega = brain.act()
        recorder.on_cmd(brain.rows, k, v, omega, z_used, xi)
        lab.step(v, omega)
        if on_frames is not None:
            on_frames(k + 1)
        if progress is not None and time.monotonic() - tick > 1.0:
            tick = time.monotonic()
            progress(k, l)
    recorder.count_exchange(delivery.published_msgs, delivery.published_bytes,
                            delivery.link_msgs, delivery.link_bytes, brain.sharing.published.copy(),
                            (delivery.hold_msgs, delivery.hold_bytes, delivery.link_hold_msgs, delivery.link_hold_bytes),
                            lost_msgs=delivery.lost_msgs)
    return recorder


def simulate(sc: Scenario, progress=None) -> Record:
    """The record of :func:`run`."""
    return run(sc, progress).rec
