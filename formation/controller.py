"""The control law: dynamic compensator plus coupled PD (paper section III, corrected).

All functions are pure and vectorised over n robots (the reference simulation
passes the whole fleet, an agent process passes its own row). Units: m, s, rad.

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


def tracking_error(pose, zeta, r, rd):
    """``xi = (r - h, r' - h')`` as ``(n, 4)``, with ``h' = zeta (cos theta, sin theta)``.

    ``pose`` ``(n, 3)`` measured; ``zeta`` ``(n,)``; ``r`` ``(n, 2)``; ``rd`` ``(n, 2)`` or ``(1, 2)``.
    """
    pose = np.asarray(pose, dtype=float)
    th = pose[:, 2]
    xi = np.empty((pose.shape[0], 4))
    xi[:, 0:2] = r - pose[:, 0:2]
    xi[:, 2] = rd[:, 0] - zeta * np.cos(th)
    xi[:, 3] = rd[:, 1] - zeta * np.sin(th)
    return xi


def coupling_sum(xi_self, xi_neighbours):
    """``sum_j (xi_i - xi_j)`` for one robot: ``(4,)`` from ``(4,)`` and ``(k, 4)``.

    Summed in the order given. The runtime uses :func:`fleet_coupling` for any number of
    rows (a robot brain of one row or of the whole fleet); it sums each robot's neighbours in
    increasing id, starting from 0, so it rounds exactly as this sum in that order does.
    """
    acc = np.zeros(4)
    for row in xi_neighbours:
        acc += xi_self - row
    return acc


def fleet_coupling(xi, receivers, senders, mask=None, neighbour_xi=None):
    """``sum_{j in N_i} (xi_i - xi_j)`` for every robot, ``(m, 4)``.

    ``receivers``/``senders`` are the edge arrays (edge ``senders[e] -> receivers[e]``)
    sorted by receiver then sender. ``neighbour_xi`` ``(E, 4)`` overrides the
    value of ``xi_j`` used on each edge (delayed or held data); ``mask`` ``(E,)``
    drops edges that have no data yet.
    """
    m = xi.shape[0]
    if len(receivers) == 0:
        return np.zeros((m, 4))
    other = xi[senders] if neighbour_xi is None else neighbour_xi
    diff = xi[receivers] - other
    if mask is not None:
        diff = np.where(mask[:, None], diff, 0.0)
    out = np.empty((m, 4))
    for c in range(4):
        out[:, c] = np.bincount(receivers, weights=diff[:, c], minlength=m)
    return out


def coupled_input(xi, csum, rdd, gains: Gains):
    """``w = r'' + kd e' + kp e + kd_c C_e' + kp_c C_e`` (m/s^2), ``(n, 2)``.

    ``csum`` is the coupling sum ``(n, 4)`` from :func:`coupling_sum` or
    :func:`fleet_coupling`.
    """
    return (rdd + gains.kd * xi[:, 2:4] + gains.kp * xi[:, 0:2]
            + gains.kd_c * csum[:, 2:4] + gains.kp_c * csum[:, 0:2])


def guarded(zeta):
    """zeta with ``|zeta| < ZETA_MIN`` replaced by ``+-ZETA_MIN`` (sign of zeta, + for 0)."""
    zeta = np.asarray(zeta, dtype=float)
    small = np.abs(zeta) < ZETA_MIN
    return np.where(small, np.where(zeta < 0, -ZETA_MIN, ZETA_MIN), zeta)


def compensator(w, theta, zeta, dt):
    """Dynamic compensator (paper 10-12): returns ``(v, omega, zeta_next)``.

    ``v = zeta`` (m/s), ``omega = u2 / zeta`` (rad/s), ``zeta_next = zeta + dt u1``.
    """
    c, s = np.cos(theta), np.sin(theta)
    u1 = w[:, 0] * c + w[:, 1] * s
    u2 = -w[:, 0] * s + w[:, 1] * c
    v = np.array(zeta, dtype=float)
    omega = u2 / guarded(zeta)
    return v, omega, zeta + dt * u1


def initial_zeta(rd0):
    """``zeta(0) = |r'(0)|`` (m/s), ``(n,)`` from ``(n, 2)``."""
    return np.hypot(rd0[:, 0], rd0[:, 1])
