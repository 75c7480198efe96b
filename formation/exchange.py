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

The defaults ``n = 1, d = 0, p = 0`` are the exact loop (docs/design.md, "The
discrete loop").

What a robot holds of its neighbours is one :class:`NeighbourErrors` table per
robot brain. How messages reach it is the one place where the reference and
the distributed runtime differ:

* :class:`InProcessDelivery` (``formation reference``): every robot's xi(k) is
  handed over in memory, and the wanted message of every edge is taken at once;
* :class:`WireDelivery` (an agent process): messages arrive one by one from
  the wire, are buffered per neighbour, and are taken when wanted (lockstep:
  once all are in; realtime: the newest one due).

Both apply the same rules (:func:`publishes`, :func:`wanted_frame`,
:func:`lost`) through :meth:`NeighbourErrors.take`.
"""
from __future__ import annotations

import numpy as np

from . import wire

#: a run id of the length the runtime uses, so the reference counts the same payload bytes.
RUN_ID_TEMPLATE = "00000000"
#: neighbour frames further ahead than this are rejected as "future".
HORIZON = 64

_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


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


class NeighbourErrors:
    """The neighbour errors held by a set of robots, one row per in-edge (vectorised over edges).

    ``receivers``/``senders`` (0-based robot ids) are the in-edges of the robots ``robots``
    (a ``range``), sorted by receiver then sender as in :class:`formation.scenario.Scenario`;
    ``local`` is each edge's receiver as a row of that set. ``held`` ``(E, 4)`` is the newest
    xi_j taken on each edge, ``has`` ``(E,)`` whether there is one yet, ``used`` ``(E,)`` the
    frame it was published at (-1: none).
    """

    def __init__(self, sc, robots: range):
        lo, hi = np.searchsorted(sc.receivers, [robots.start, robots.stop])
        self.receivers = sc.receivers[lo:hi]
        self.senders = sc.senders[lo:hi]
        self.local = self.receivers - robots.start
        c = sc.comm
        self.share_every, self.delay_frames, self.loss = c["share_every"], c["delay_frames"], c["loss"]
        self.seed = sc.seed
        n = len(self.receivers)
        self.held = np.zeros((n, 4))
        self.has = np.zeros(n, bool)
        self.used = np.full(n, -1, np.int64)
        self._every = np.ones(n, bool)

    def take(self, edges: slice, s, xi):
        """Take the messages of frame s on the edges ``edges`` (a slice) with values ``xi`` ``(n, 4)``.

        Each is lost or kept by :func:`lost`; returns the ``(n,)`` mask of those kept.
        """
        if self.loss <= 0:                          # nothing is lost: skip the draw
            arrive = self._every[edges]
        else:
            arrive = ~lost(self.seed, self.receivers[edges], self.senders[edges], s, self.loss)
        if arrive.all():
            self.held[edges] = xi
            self.has[edges] = True
        else:
            held = self.held[edges]                 # a view: writes go to the table
            held[arrive] = xi[arrive]
            self.has[edges] |= arrive
        self.used[edges] = s
        return arrive


class InProcessDelivery:
    """The exchange inside one process (the reference): every robot's xi(k) is in memory.

    Counts what the distributed runtime counts: messages and payload bytes published, and
    per edge the messages and bytes that arrived (not lost).
    """

    def __init__(self, table: NeighbourErrors):
        self.table = table
        self.history = {}
        self.last = -1
        self.published_msgs = 0
        self.published_bytes = 0
        self.link_msgs = np.zeros(len(table.receivers), np.int64)
        self.link_bytes = np.zeros(len(table.receivers), np.int64)
        self._sizes = {}                             # frame -> error message size (bytes)

    def _size(self, k):
        size = self._sizes.get(k)
        if size is None:
            size = self._sizes[k] = wire.error_size(RUN_ID_TEMPLATE, k)
        return size

    def deliver(self, k, xi):
        """Publish every robot's ``xi`` ``(m, 4)`` of frame k (when due), take what is wanted at k."""
        t = self.table
        if publishes(k, t.share_every):
            self.history[k] = xi
            self.published_msgs += len(xi)
            self.published_bytes += len(xi) * self._size(k)
        s = wanted_frame(k, t.share_every, t.delay_frames)
        if s >= 0 and s != self.last:
            self.last = s
            arrive = t.take(slice(None), s, self.history[s][t.senders])
            self.link_msgs += arrive
            self.link_bytes += arrive * self._size(s)
            for old in [f for f in self.history if f < s]:
                del self.history[old]
                self._sizes.pop(old, None)


class WireDelivery:
    """The exchange of one agent process: neighbour messages arrive one at a time.

    :meth:`receive` buffers a message (or says why it is refused); :meth:`take_wanted`
    (lockstep) takes the wanted frame's message from every edge once all are in;
    :meth:`take_newest` (realtime) takes the newest message due on each edge. Counters per
    edge: messages and payload bytes that arrived, less those then lost.
    """

    def __init__(self, table: NeighbourErrors):
        self.table = table
        self.edge_of = {int(j): e for e, j in enumerate(table.senders)}
        self.buf = [{} for _ in table.senders]
        self.link_msgs = [0] * len(table.senders)
        self.link_bytes = [0] * len(table.senders)
        self.lost_msgs = 0

    def receive(self, j, k, xi, size, newest_k):
        """Buffer neighbour j's xi of frame k (``size`` payload bytes); returns a reject reason or None.

        ``newest_k`` is the newest frame the robot itself is at (for the "future" check).
        """
        e = self.edge_of.get(j)
        if e is None:
            return "wrong robot"
        t = self.table
        if k <= t.used[e] or k in self.buf[e]:
            return "stale"
        if k > newest_k + t.delay_frames + t.share_every + HORIZON:
            return "future"
        self.buf[e][k] = (np.asarray(xi, dtype=float), size)
        self.link_msgs[e] += 1
        self.link_bytes[e] += size
        return None

    def _take(self, e, s):
        x, size = self.buf[e].pop(s)
        for old in [f for f in self.buf[e] if f < s]:
            del self.buf[e][old]
        if not self.table.take(slice(e, e + 1), s, x[None, :])[0]:
            self.lost_msgs += 1
            self.link_msgs[e] -= 1
            self.link_bytes[e] -= size

    def missing(self, k):
        """Edges whose wanted message for frame k has not arrived yet (lockstep)."""
        t = self.table
        s = wanted_frame(k, t.share_every, t.delay_frames)
        if s < 0:
            return []
        return [e for e in range(len(self.buf)) if t.used[e] < s and s not in self.buf[e]]

    def take_wanted(self, k):
        """Lockstep: take frame k's wanted message on every edge if all are in; returns whether ready."""
        t = self.table
        s = wanted_frame(k, t.share_every, t.delay_frames)
        if s < 0:
            return True
        need = [e for e in range(len(self.buf)) if t.used[e] < s]
        if any(s not in self.buf[e] for e in need):
            return False
        for e in need:
            self._take(e, s)
        return True

    def take_newest(self, k):
        """Realtime: on every edge take the newest buffered message published at or before k - d."""
        limit = k - self.table.delay_frames
        for e, buf in enumerate(self.buf):
            ready = [f for f in buf if f <= limit]
            if ready:
                self._take(e, max(ready))
