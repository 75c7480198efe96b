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

import math

import numpy as np

from . import controller, wire

#: a run id of the length the runtime uses, so the reference counts the same payload bytes.
RUN_ID_TEMPLATE = "00000000"
#: neighbour frames further ahead than this are rejected as "future".
HORIZON = 64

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

    def decide_row(self, k, xi):
        """:meth:`decide` for a one-row sharing (an agent) on 4 floats ``xi(k)``: publish or not.

        The same operations as :func:`error_distance` on a row (``math.sqrt`` is correctly rounded,
        as ``np.sqrt`` is), with the same threshold, so the same decision bit for bit.
        """
        if not self.event:
            pub = publishes(k, self.share_every)
        elif k == 0:
            pub = True
        else:
            l0, l1, l2, l3 = self.last[0].tolist()
            d0, d1, d2, d3 = xi[0] - l0, xi[1] - l1, xi[2] - l2, xi[3] - l3
            pub = math.sqrt(((d0 * d0 + d1 * d1) + d2 * d2) + d3 * d3) > event_threshold(
                k, self.dt, self.c0, self.c1, self.alpha)
        if pub:
            if self.event:
                self.last[0] = xi
            self.published[0] += 1
        return bool(pub)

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


class NeighbourErrors:
    """The neighbour errors held by a set of robots, one row per in-edge (vectorised over edges).

    ``receivers``/``senders`` (0-based robot ids) are the in-edges of the robots ``robots``
    (a ``range``), sorted by receiver then sender as in :class:`formation.scenario.Scenario`;
    ``local`` is each edge's receiver as a row of that set. ``held`` ``(E, 4)`` is the newest
    xi_j taken on each edge, ``has`` ``(E,)`` whether there is one yet, ``used`` ``(E,)`` the
    frame last taken (-1: none).
    """

    def __init__(self, sc, robots: range):
        lo, hi = np.searchsorted(sc.receivers, [robots.start, robots.stop])
        self.receivers = sc.receivers[lo:hi]
        self.senders = sc.senders[lo:hi]
        self.local = self.receivers - robots.start
        #: the edges laid out per robot for the coupling sum (controller.edge_slots), for a brain of many rows
        self.slots = controller.edge_slots(self.local, len(robots)) if len(robots) > 1 else None
        c = sc.comm
        self.share_every, self.delay_frames, self.loss = c["share_every"], c["delay_frames"], c["loss"]
        self.seed = sc.seed
        n = len(self.receivers)
        self.held = np.zeros((n, 4))
        self.has = np.zeros(n, bool)
        self.used = np.full(n, -1, np.int64)
        self._every = np.ones(n, bool)

    def take(self, edges: slice, s, xi, published=None):
        """Take the messages of frame s on the edges ``edges`` (a slice) with values ``xi`` ``(n, 4)``.

        ``published`` ``(n,)`` marks the edges whose sender published at s (None: all; the others
        carried a hold marker and leave what is held). Each message is lost or kept by
        :func:`lost`; returns the ``(n,)`` mask of those kept.
        """
        if self.loss <= 0:                          # nothing is lost: skip the draw
            arrive = self._every[edges]
        else:
            arrive = ~lost(self.seed, self.receivers[edges], self.senders[edges], s, self.loss)
        if published is not None:
            arrive = published & arrive
        if arrive.all():
            self.held[edges] = xi
            self.has[edges] = True
        else:
            held = self.held[edges]                 # a view: writes go to the table
            held[arrive] = xi[arrive]
            self.has[edges] |= arrive
        self.used[edges] = s
        return arrive

    def take_one(self, e, s, xi):
        """:meth:`take` on the one edge ``e`` (an agent's), with ``xi`` 4 floats; returns whether kept."""
        if self.loss <= 0:
            arrive = True
        else:
            arrive = not lost(self.seed, int(self.receivers[e]), int(self.senders[e]), s, self.loss)
        if arrive:
            self.held[e] = xi
            self.has[e] = True
        self.used[e] = s
        return arrive


class InProcessDelivery:
    """The exchange inside one process (the reference): every robot's xi(k) is in memory.

    Counts what the distributed runtime counts: messages and payload bytes published, and
    per edge the messages and bytes delivered by the wanted frames (not lost), the published
    messages of the wanted frames that the emulated loss dropped (``lost_msgs``, as the agents
    count them); hold markers (event trigger, lockstep) apart. A wanted frame that every robot
    published and that reached every edge (the default exchange, every frame) is counted once
    for all edges (``link_msgs``/``link_bytes`` add it up when read) instead of edge by edge.
    """

    def __init__(self, table: NeighbourErrors, holds=False):
        self.table = table
        self.holds = holds
        self.history = {}                            # frame -> (xi (m, 4), pub (m,))
        self.last = -1
        self.published_msgs = 0
        self.published_bytes = 0
        self.lost_msgs = 0
        n = len(table.receivers)
        self._link_msgs = np.zeros(n, np.int64)
        self._link_bytes = np.zeros(n, np.int64)
        self._whole_msgs = 0                         # wanted frames delivered on every edge
        self._whole_bytes = 0                        # their payload bytes (per edge)
        self.hold_msgs = 0
        self.hold_bytes = 0
        self.link_hold_msgs = np.zeros(n, np.int64)
        self.link_hold_bytes = np.zeros(n, np.int64)
        self._sizes = {}                             # frame -> error message size (bytes)

    @property
    def link_msgs(self) -> np.ndarray:
        """Error messages delivered per edge ``(E,)``."""
        return self._link_msgs + self._whole_msgs

    @property
    def link_bytes(self) -> np.ndarray:
        """Payload bytes delivered per edge ``(E,)``."""
        return self._link_bytes + self._whole_bytes

    def _size(self, k):
        size = self._sizes.get(k)
        if size is None:
            size = self._sizes[k] = wire.error_size(RUN_ID_TEMPLATE, k)
        return size

    def deliver(self, k, xi, pub):
        """Publish the rows ``pub`` ``(m,)`` of every robot's ``xi`` ``(m, 4)`` at frame k (the others
        send a hold marker when ``holds``), then take what is wanted at frame k."""
        t = self.table
        n_pub = int(np.count_nonzero(pub))
        if n_pub:
            self.history[k] = (xi, pub)
            self.published_msgs += n_pub
            self.published_bytes += n_pub * self._size(k)
        if self.holds and n_pub < len(pub):
            self.history.setdefault(k, (xi, pub))
            self.hold_msgs += len(pub) - n_pub
            self.hold_bytes += (len(pub) - n_pub) * wire.hold_size(RUN_ID_TEMPLATE, k)
        s = wanted_frame(k, t.share_every, t.delay_frames)
        if s >= 0 and s != self.last and s in self.history:
            self.last = s
            sent, sent_pub = self.history[s]
            on_edge = None if sent_pub.all() else sent_pub[t.senders]   # None: every sender published at s
            arrive = t.take(slice(None), s, sent.take(t.senders, axis=0), on_edge)
            if on_edge is None and arrive.all():     # the common case: one count for every edge
                self._whole_msgs += 1
                self._whole_bytes += self._size(s)
            else:
                self.lost_msgs += int(np.count_nonzero(~arrive if on_edge is None else on_edge & ~arrive))
                self._link_msgs += arrive
                self._link_bytes += arrive * self._size(s)
            if self.holds and on_edge is not None:
                marked = ~on_edge
                self.link_hold_msgs += marked
                self.link_hold_bytes += marked * wire.hold_size(RUN_ID_TEMPLATE, s)
            for old in [f for f in self.history if f < s]:
                del self.history[old]
                self._sizes.pop(old, None)


class WireDelivery:
    """The exchange of one agent process: neighbour messages arrive one at a time.

    :meth:`receive` buffers a message, an error or a hold marker (``xi`` None), or says why it is
    refused; :meth:`take_wanted` (lockstep) takes the wanted frame's message from every edge once
    all are in; :meth:`take_newest` (realtime) takes the newest error due on each edge. Counters
    per edge: lockstep counts what the wanted frames delivered (as the reference does, whatever
    else arrives before the run ends), realtime what arrived, less what was then lost; hold
    markers apart.
    """

    def __init__(self, table: NeighbourErrors, realtime: bool, holds: bool):
        self.table = table
        self.realtime = realtime
        self.holds = holds
        self.edge_of = {int(j): e for e, j in enumerate(table.senders)}
        n = len(table.senders)
        self.taken = table.used.tolist()     # table.used as Python ints (read per message)
        self.buf = [{} for _ in range(n)]
        self.link_msgs = [0] * n
        self.link_bytes = [0] * n
        self.hold_msgs = [0] * n
        self.hold_bytes = [0] * n
        self.lost_msgs = 0

    def receive(self, j, k, xi, size, newest_k):
        """Buffer neighbour j's xi of frame k (``size`` payload bytes; ``xi`` None: a hold marker);
        returns a reject reason or None. ``newest_k``: the newest frame the robot itself is at."""
        e = self.edge_of.get(j)
        if e is None:
            return "wrong robot"
        if xi is None and not self.holds:
            return "unexpected hold"     # only the event trigger in lockstep sends hold markers
        t = self.table
        if k <= self.taken[e] or k in self.buf[e]:
            return "stale"
        if k > newest_k + t.delay_frames + t.share_every + HORIZON:
            return "future"
        self.buf[e][k] = (xi, size)
        if self.realtime:
            self._count(e, xi is None, size, +1)     # realtime: delivered on arrival
        return None

    def seen(self, j, k) -> bool:
        """Whether neighbour j's message of frame k was already taken or is buffered (a repeat)."""
        e = self.edge_of.get(j)
        return e is not None and (k <= self.taken[e] or k in self.buf[e])

    def _count(self, e, hold, size, sign):
        if hold:
            self.hold_msgs[e] += sign
            self.hold_bytes[e] += sign * size
        else:
            self.link_msgs[e] += sign
            self.link_bytes[e] += sign * size

    def _take(self, e, s):
        buf = self.buf[e]
        x, size = buf.pop(s)
        if buf:
            for old in [f for f in buf if f < s]:
                del buf[old]
        self.taken[e] = s
        if x is None:                        # hold marker: j published nothing at s, keep what is held
            self.table.used[e] = s
            if not self.realtime:
                self._count(e, True, size, +1)
            return
        if self.table.take_one(e, s, x):
            if not self.realtime:
                self._count(e, False, size, +1)
        else:
            self.lost_msgs += 1
            if self.realtime:
                self._count(e, False, size, -1)

    def missing(self, k):
        """Edges whose wanted message for frame k has not arrived yet (lockstep)."""
        t = self.table
        s = wanted_frame(k, t.share_every, t.delay_frames)
        if s < 0:
            return []
        return [e for e, taken in enumerate(self.taken) if taken < s and s not in self.buf[e]]

    def take_wanted(self, k):
        """Lockstep: take frame k's wanted message on every edge if all are in; returns whether ready."""
        t = self.table
        s = wanted_frame(k, t.share_every, t.delay_frames)
        if s < 0:
            return True
        need = [e for e, taken in enumerate(self.taken) if taken < s]
        buf = self.buf
        for e in need:
            if s not in buf[e]:
                return False
        for e in need:
            self._take(e, s)
        return True

    def take_newest(self, k):
        """Realtime: on every edge take the newest buffered error published at or before k - d."""
        limit = k - self.table.delay_frames
        for e, buf in enumerate(self.buf):
            ready = [f for f, (x, _size) in buf.items() if f <= limit and x is not None]
            if ready:
                self._take(e, max(ready))
