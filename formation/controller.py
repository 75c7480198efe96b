"""The control law: dynamic compensator plus coupled PD (paper section III, corrected).

All functions are pure. The ``*_terms`` functions take each quantity as its own
argument and use element-wise operations only, so they run on ``(n,)`` columns
(the reference simulation's whole fleet) and on Python floats (an agent's own
robot) alike, and round the same way in both: the array functions below call
them column by column, an agent's one-row brain calls them on floats
(:mod:`formation.agents.robot`), without numpy's per-call cost on 1-element
arrays. Units: m, s, rad.

Per robot, with compensator state ``zeta`` (forward speed, m/s) and measured
pose ``(x, y, theta)``::

    h' = zeta (cos theta, sin theta)                      (velocity from the compensator)
    e  = r - h,   e' = r' - h',   xi = (e_x, e_y, e'_x, e'_y)
    w  = r'' + kd e' + kp e + kd_c sum_j (e'_i - e'_j) + kp_c sum_j (e_i - e_j)   (per axis, m/s^2)
    u1 = w1 cos theta + w2 sin theta                      (m/s^2)
    u2 = -w1 sin theta + w2 cos theta                     (m/s^2)
    v  = zeta,   omega = u2 / zeta,   zeta+ = zeta + dt u1

so that the output obeys ``h'' = w`` and, with the sums over j in N_i (the robots
i receives from), each axis closes as
``e'' + (kd I + kd_c L) e' + (kp I + kp_c L) e = 0``.
Where ``|zeta| < ZETA_MIN`` the division uses ``+-ZETA_MIN`` with the sign of
zeta (+ when zeta is 0).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: smallest |zeta| (m/s) the compensator divides by.
ZETA_MIN = 1e-3


@dataclass(frozen=True)
class Gains:
    """PD gains per axis, each a ``(2,)`` array ``[x, y]``.

    ``kp`` (1/s^2) and ``kd`` (1/s) act on the robot's own error; ``kp_c``
    (1/s^2) and ``kd_c`` (1/s) on its differences with each neighbour.
    """

    kp: np.ndarray
    kd: np.ndarray
    kp_c: np.ndarray
    kd_c: np.ndarray

    @classmethod
    def from_config(cls, g) -> "Gains":
        return cls(*(np.asarray(g[k], dtype=float) for k in ("kp", "kd", "kp_coupling", "kd_coupling")))


def heading(theta):
    """``(cos theta, sin theta)`` of the measured heading (rad): what :func:`error_terms` and
    :func:`compensator_terms` take, computed once per frame for both."""
    return np.cos(theta), np.sin(theta)


def error_terms(x, y, c, s, zeta, rx, ry, rdx, rdy):
    """``(e_x, e_y, e'_x, e'_y) = (r - h, r' - zeta (c, s))`` (m, m/s), term by term; ``(c, s)`` is
    :func:`heading` of theta."""
    return rx - x, ry - y, rdx - zeta * c, rdy - zeta * s


def tracking_error(pose, zeta, r, rd, cs=None):
    """``xi = (r - h, r' - h')`` as ``(n, 4)``, with ``h' = zeta (cos theta, sin theta)``.

    ``pose`` ``(n, 3)`` measured; ``zeta`` ``(n,)``; ``r`` ``(n, 2)``; ``rd`` ``(n, 2)`` or ``(1, 2)``;
    ``cs``: :func:`heading` of ``pose[:, 2]`` when already computed.
    """
    pose = np.asarray(pose, dtype=float)
    c, s = heading(pose[:, 2]) if cs is None else cs
    xi = np.empty((pose.shape[0], 4))
    xi[:, 0], xi[:, 1], xi[:, 2], xi[:, 3] = error_terms(pose[:, 0], pose[:, 1], c, s, zeta,
                                                         r[:, 0], r[:, 1], rd[:, 0], rd[:, 1])
    return xi


def coupling_row(xi_self, xi_neighbours, has):
    """``sum_j (xi_i - xi_j)`` for one robot on Python floats: 4 floats from 4 floats and rows of 4.

    Rows whose ``has`` is false (no data yet) add nothing. Summed in the order given from 0.0,
    as :func:`fleet_coupling` sums (``np.bincount`` adds each robot's edges in order from 0.0,
    and adding its 0.0 for a masked edge leaves a sum that starts at +0.0 unchanged), so it rounds
    the same.
    """
    s0 = s1 = s2 = s3 = 0.0
    a0, a1, a2, a3 = xi_self
    for (b0, b1, b2, b3), h in zip(xi_neighbours, has):
        if h:
            s0 += a0 - b0
            s1 += a1 - b1
            s2 += a2 - b2
            s3 += a3 - b3
    return s0, s1, s2, s3


#: in-degree up to which :func:`edge_slots` lays the edges out per robot (beyond it: ``np.bincount``)
SLOTS_MAX = 8


def edge_slots(receivers, m):
    """``(m, d)`` edge indices per robot in edge order, padded with ``E`` (a row of zeros), for
    :func:`fleet_coupling`; None when some robot has more than :data:`SLOTS_MAX` in-edges."""
    receivers = np.asarray(receivers, dtype=np.int64)
    deg = np.bincount(receivers, minlength=m)
    d = int(deg.max()) if len(receivers) else 0
    if d == 0 or d > SLOTS_MAX:
        return None
    slots = np.full((m, d), len(receivers), np.int64)
    first = np.concatenate([[0], np.cumsum(deg)[:-1]])
    for e, r in enumerate(receivers.tolist()):
        slots[r, e - first[r]] = e
    return slots


def fleet_coupling(xi, receivers, senders, mask=None, neighbour_xi=None, slots=None):
    """``sum_{j in N_i} (xi_i - xi_j)`` for every robot, ``(m, 4)``.

    ``receivers``/``senders`` are the edge arrays (edge ``senders[e] -> receivers[e]``)
    sorted by receiver then sender. ``neighbour_xi`` ``(E, 4)`` overrides the
    value of ``xi_j`` used on each edge (delayed or held data); ``mask`` ``(E,)``
    drops edges that have no data yet. Each robot's terms are added in edge order from 0.0
    (as ``np.bincount`` adds them); with ``slots`` (:func:`edge_slots` of ``receivers``) that is
    done column by column on the robots' edges laid side by side, and a padding slot adds 0.0,
    which leaves a sum that starts at +0.0 unchanged: the same bits, a fraction of the calls.
    """
    m = xi.shape[0]
    if len(receivers) == 0:
        return np.zeros((m, 4))
    other = xi[senders] if neighbour_xi is None else neighbour_xi
    masked = mask is not None and not mask.all()
    if slots is not None and slots.size == len(receivers):
        # every robot has exactly d in-edges, so robot i's are rows i*d .. i*d + d - 1 (sorted by
        # receiver): xi_i broadcast against them, no gather of xi[receivers] nor of the slots
        d = slots.shape[1]
        terms = xi[:, None, :] - other.reshape(m, d, 4)               # (m, d, 4)
        if masked:
            terms = np.where(mask.reshape(m, d)[:, :, None], terms, 0.0)
    else:
        diff = xi[receivers] - other
        if masked:
            diff = np.where(mask[:, None], diff, 0.0)
        if slots is None:
            out = np.empty((m, 4))
            for c in range(4):
                out[:, c] = np.bincount(receivers, weights=diff[:, c], minlength=m)
            return out
        terms = np.concatenate([diff, np.zeros((1, 4))])[slots]      # (m, d, 4)
    out = 0.0 + terms[:, 0]
    for c in range(1, terms.shape[1]):
        out += terms[:, c]
    return out


def input_term(rdd, e, ed, c, cd, kp, kd, kp_c, kd_c):
    """One axis of ``w = r'' + kd e' + kp e + kd_c C_e' + kp_c C_e`` (m/s^2), summed left to right.

    ``e``, ``ed`` the robot's error and its rate on that axis; ``c``, ``cd`` the coupling sums
    of both; the gains of that axis.
    """
    return rdd + kd * ed + kp * e + kd_c * cd + kp_c * c


def coupled_input(xi, csum, rdd, gains: Gains):
    """``w = r'' + kd e' + kp e + kd_c C_e' + kp_c C_e`` (m/s^2), ``(n, 2)``.

    ``csum`` is the coupling sum ``(n, 4)`` from :func:`fleet_coupling` (one robot on floats:
    :func:`coupling_row`).
    """
    w = np.empty((xi.shape[0], 2))
    for a in (0, 1):
        w[:, a] = input_term(rdd[:, a], xi[:, a], xi[:, 2 + a], csum[:, a], csum[:, 2 + a],
                             gains.kp[a], gains.kd[a], gains.kp_c[a], gains.kd_c[a])
    return w


def guarded(zeta):
    """zeta with ``|zeta| < ZETA_MIN`` replaced by ``+-ZETA_MIN`` (sign of zeta, + for 0; NaN stays)."""
    if isinstance(zeta, float):
        return (-ZETA_MIN if zeta < 0 else ZETA_MIN) if abs(zeta) < ZETA_MIN else zeta
    zeta = np.asarray(zeta, dtype=float)
    small = np.abs(zeta) < ZETA_MIN
    return np.where(small, np.where(zeta < 0, -ZETA_MIN, ZETA_MIN), zeta)


def compensator_terms(w1, w2, c, s, zeta, dt):
    """Dynamic compensator (paper 10-12) term by term: ``(v, omega, zeta_next)``; ``(c, s)`` is
    :func:`heading` of theta.

    ``u1 = w1 cos theta + w2 sin theta``, ``u2 = -w1 sin theta + w2 cos theta`` (m/s^2);
    ``v = zeta`` (m/s), ``omega = u2 / zeta`` (rad/s, guarded), ``zeta_next = zeta + dt u1``.
    """
    u1 = w1 * c + w2 * s
    u2 = -w1 * s + w2 * c
    return zeta, u2 / guarded(zeta), zeta + dt * u1


def compensator(w, theta, zeta, dt, cs=None):
    """Dynamic compensator (paper 10-12) on ``(n, 2)`` inputs: returns ``(v, omega, zeta_next)``.
    ``cs``: :func:`heading` of ``theta`` when already computed."""
    c, s = heading(theta) if cs is None else cs
    _, omega, zeta_next = compensator_terms(w[:, 0], w[:, 1], c, s, zeta, dt)
    return np.array(zeta, dtype=float), omega, zeta_next


def initial_zeta(rd0):
    """``zeta(0) = |r'(0)|`` (m/s), ``(n,)`` from ``(n, 2)``."""
    return np.hypot(rd0[:, 0], rd0[:, 1])
