"""Emulated communication on the error exchange: sharing rate, delay and loss.

This kernel has no netem, so the effects are applied in the application, and
seeded, so lockstep stays deterministic. With ``share_every = n``,
``delay_frames = d`` and ``loss = p``:

* robot j publishes ``xi_j(k)`` only on frames with ``k % n == 0``;
* at frame k robot i wants neighbour j's newest message of frame
  ``s(k) = n * floor((k - d) / n)`` (none while ``k < d``);
* that message is dropped on arrival with probability p, decided by
  :func:`lost` from ``(seed, i, j, s)`` alone, so every process agrees;
* robot i then uses the newest message it holds; a neighbour it holds nothing
  from yet contributes no coupling term [choice].

The defaults ``n = 1, d = 0, p = 0`` are the exact loop of DESIGN section 3.

Event-triggered sharing (``trigger = "event"``, ``share_every`` must be 1): robot j
publishes ``xi_j(k)`` when k = 0 or

    ||xi_j(k) - xi_j(p)||_2 > c0 + c1 exp(-alpha t_k),      t_k = k dt,

with p the last frame j published at and ||.||_2 the Euclidean norm of the 4-vector
``(e_x, e_y, e_x', e_y')`` (m and m/s mixed, as in P_ind; c0, c1 in those units, alpha in
1/s). Receiver i uses from j the newest ``xi_j(n)`` published at a frame ``n <= k - d`` and
not lost on j -> i (the draw of :func:`lost` keyed by the publishing frame n); none yet: no
coupling term from j. In lockstep, where a receiver waits for frame ``k - d`` of every
neighbour, a robot that does not publish at frame n sends a *hold marker* for n instead
(``wire.encode_hold``: run, frame and robot only), so "nothing new at n" is told apart
from "the message of n is late". Markers are not subject to the emulated loss (they stand
for the lockstep synchronisation, not for data) and are counted apart from the error
payloads. Realtime receivers never wait, so nothing is sent on frames without a
publication.
"""
from __future__ import annotations

import numpy as np

_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


TRIGGERS = ("periodic", "event")


def publishes(k, share_every):
    """Whether a robot publishes its error at frame k."""
    return k % share_every == 0


def wanted_frame(k, share_every, delay_frames):
    """Frame of the neighbour message wanted at frame k, or -1 when none is due yet."""
    s = k - delay_frames
    if s < 0:
        return -1
    return s - s % share_every


def _splitmix64(x):
    x = (x + np.uint64(0x9E3779B97F4A7C15)) & _M64
    x = ((x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & _M64
    x = ((x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & _M64
    return x ^ (x >> np.uint64(31))


def lost(seed, receiver, sender, frame, loss):
    """Deterministic loss draw for link ``sender -> receiver`` (0-based) at a frame.

    Vectorised over ``receiver``/``sender``/``frame`` arrays. Returns a bool (array).
    """
    if loss <= 0:
        return np.zeros(np.broadcast(np.asarray(receiver), np.asarray(sender), np.asarray(frame)).shape, bool)
    with np.errstate(over="ignore"):
        h = _splitmix64(np.uint64(seed & 0xFFFFFFFF) * np.uint64(0x100000001B3))
        h = _splitmix64(h ^ np.asarray(receiver, dtype=np.uint64) * np.uint64(0x9E3779B1))
        h = _splitmix64(h ^ np.asarray(sender, dtype=np.uint64) * np.uint64(0x85EBCA77))
        h = _splitmix64(h ^ np.asarray(frame, dtype=np.uint64))
    u = (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)
    return u < loss


# ---------------------------------------------------------------- event-triggered sharing
def event_threshold(k, dt, c0, c1, alpha):
    """Trigger threshold ``c0 + c1 exp(-alpha k dt)`` at frame k (units of xi; dt in s, alpha in 1/s)."""
    return c0 + c1 * np.exp(-alpha * (k * dt))


def error_distance(xi, xi_last):
    """Row-wise Euclidean norm ``||xi - xi_last||_2`` of ``(rows, 4)`` arrays.

    Written out term by term (element-wise IEEE operations only), so a row gives the
    same bits whether it is computed alone (an agent) or with the whole fleet (the reference).
    """
    d = np.asarray(xi, dtype=float) - np.asarray(xi_last, dtype=float)
    return np.sqrt(((d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2]) + d[:, 3] * d[:, 3])


def event_due(k, xi, xi_last, threshold):
    """Bool per row: publish at frame k (``k == 0`` or the distance exceeds ``threshold``)."""
    if k == 0:
        return np.ones(len(xi), bool)
    return error_distance(xi, xi_last) > threshold


class Sharing:
    """Which rows (robots) publish their error at each frame, for either trigger.

    ``rows`` robots are decided together (the whole fleet in the reference, one row in an
    agent); :meth:`decide` must be called once per frame, in frame order. It keeps, per row,
    the last published error ``xi(p)`` and counts the frames published.
    """

    def __init__(self, comm: dict, dt: float, rows: int):
        self.trigger = comm.get("trigger", "periodic")
        self.share_every = comm["share_every"]
        self.dt = dt
        self.c0 = comm.get("event_c0", 0.0)
        self.c1 = comm.get("event_c1", 0.0)
        self.alpha = comm.get("event_alpha", 0.0)
        self.last = np.zeros((rows, 4))
        self.published = np.zeros(rows, np.int64)

    @property
    def event(self) -> bool:
        return self.trigger == "event"

    def holds(self, lockstep: bool) -> bool:
        """Whether frames without a publication send a hold marker (event trigger, lockstep)."""
        return self.event and lockstep

    def decide(self, k, xi):
        """Bool ``(rows,)``: who publishes ``xi(k)`` (``(rows, 4)``) at frame k."""
        if not self.event:
            pub = np.full(len(self.last), publishes(k, self.share_every))
        else:
            pub = event_due(k, xi, self.last, event_threshold(k, self.dt, self.c0, self.c1, self.alpha))
            self.last[pub] = xi[pub]
        self.published += pub
        return pub


def publications(comm: dict, dt: float, xi) -> np.ndarray:
    """Bool ``(l, m)``: who published at each frame, for errors ``xi`` ``(l, m, 4)`` in frame order
    (the same decisions as the run that produced them; a NaN row publishes only at k = 0)."""
    xi = np.asarray(xi, dtype=float)
    sharing = Sharing(comm, dt, xi.shape[1])
    return np.array([sharing.decide(k, xi[k]) for k in range(len(xi))], bool).reshape(len(xi), xi.shape[1])
