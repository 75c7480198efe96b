"""Exact stability test of the linearised closed loop (DESIGN section 2).

With the feedback linearisation exact (``h'' = w``) every axis closes as::

    e'' + (kd I + kd_c L) e' + (kp I + kp_c L) e = 0

so the loop is stable iff the ``2m x 2m`` matrix
``M = [[0, I], [-(kp I + kp_c L), -(kd I + kd_c L)]]`` is Hurwitz, for each axis.
The paper's Theorem 2 (any nonnegative coupling gains) is false for directed
cycles: the directed 4-ring at kp=1, kd=2, kd_c=1 is stable only for
``kp_c < 6 + sqrt(45)``.

Discrete time: frame period ``dt`` (s), neighbour errors ``d`` frames late. The
acceleration ``a(k) = -K1 x(k) + K2 x(k-d)`` with ``x = (e, e')``,
``K1 = [kp I + kp_c D, kd I + kd_c D]``, ``K2 = [kp_c A, kd_c A]`` is held over
the frame. The heading turns along the arc, so the lateral axis samples as a
zero-order-hold double integrator (``e += dt e' + dt^2/2 a``) while the forward
axis updates the speed at the frame end (``e += dt e'``, forward Euler, as
``zeta(k+1) = zeta(k) + dt u1``). The spectral radius reported is the larger
of the two [choice]; stable iff it is < 1.
"""
from __future__ import annotations

import numpy as np

from .topology import laplacian


#: ``formation stability`` prints this for ``trigger = "event"``: the verdict is that of periodic sharing.
EVENT_TRIGGER_NOTE = (
    "this analysis does not cover event-triggered sharing (communication.trigger = \"event\"); the verdict "
    "above is for errors shared every frame. Known result (Seyboth, Dimarogonas & Johansson 2013): with "
    "event_c0 > 0 the errors only converge to a ball whose size grows with event_c0; with event_c0 = 0 and "
    "event_alpha below the algebraic connectivity they converge.")


def continuous_matrix(L, kp, kd, kp_c, kd_c):
    """``[[0, I], [-(kp I + kp_c L), -(kd I + kd_c L)]]`` for one axis."""
    m = L.shape[0]
    I = np.eye(m)
    return np.block([[np.zeros((m, m)), I], [-(kp * I + kp_c * L), -(kd * I + kd_c * L)]])


def _sampled_blocks(A, kp, kd, kp_c, kd_c, dt, hold):
    """``(Phi, Gam, K1, K2)`` of one axis: ``x(k+1) = Phi x + Gam a``, ``a = -K1 x(k) + K2 x(k-d)``."""
    A = np.asarray(A, dtype=float)
    m = A.shape[0]
    I = np.eye(m)
    D = np.diag(A.sum(axis=1))
    K1 = np.hstack([kp * I + kp_c * D, kd * I + kd_c * D])
    K2 = np.hstack([kp_c * A, kd_c * A])
    Phi = np.block([[I, dt * I], [np.zeros((m, m)), I]])
    Gam = np.vstack([hold * dt * dt * I, dt * I])
    return Phi, Gam, K1, K2


def discrete_matrix(A, kp, kd, kp_c, kd_c, dt, delay=0, hold=0.5):
    """Sampled loop of one axis with neighbour errors ``delay`` frames late.

    State ``[x(k), x(k-1), ..., x(k-delay)]``, ``x = (e, e')``; ``hold`` is the
    ``dt^2`` factor of the position update (1/2 zero-order hold, 0 forward Euler).
    """
    Phi, Gam, K1, K2 = _sampled_blocks(A, kp, kd, kp_c, kd_c, dt, hold)
    n = Phi.shape[0]
    size = n * (delay + 1)
    T = np.zeros((size, size))
    T[:n, :n] = Phi - Gam @ K1
    T[:n, delay * n:(delay + 1) * n] += Gam @ K2
    for s in range(1, delay + 1):
        T[s * n:(s + 1) * n, (s - 1) * n:s * n] = np.eye(n)
    return T


def _spectral_radius(A, kp, kd, kp_c, kd_c, dt, delay=0, hold=0.5):
    """Spectral radius of :func:`discrete_matrix`, from a smaller realisation of the same loop.

    Only the coupling input ``q(k) = K2 x(k)`` (m values) enters ``d`` frames late, so the state
    ``[x(k), q(k-1), ..., q(k-d)]`` (``2m + m d``) carries the same dynamics as the full
    ``[x(k), ..., x(k-d)]`` (``2m (d+1)``) up to eigenvalues at 0: the spectral radius is the same,
    and the eigenvalue problem is ~(2(d+1)/(d+2))^3, i.e. up to 8 times, cheaper.
    """
    if delay == 0:
        return float(np.max(np.abs(np.linalg.eigvals(discrete_matrix(A, kp, kd, kp_c, kd_c, dt, 0, hold)))))
    Phi, Gam, K1, K2 = _sampled_blocks(A, kp, kd, kp_c, kd_c, dt, hold)
    n = Phi.shape[0]
    m = n // 2
    size = n + m * delay
    T = np.zeros((size, size))
    T[:n, :n] = Phi - Gam @ K1
    T[:n, n + (delay - 1) * m:] = Gam                 # x(k+1) += Gam q(k-d)
    T[n:n + m, :n] = K2                               # q(k) enters the first slot
    for s in range(1, delay):
        T[n + s * m:n + (s + 1) * m, n + (s - 1) * m:n + s * m] = np.eye(m)
    return float(np.max(np.abs(np.linalg.eigvals(T))))


def analyse(A, gains, dt, delay=0) -> dict:
    """Verdict for adjacency ``A`` and :class:`~formation.controller.Gains` at frame period dt."""
    L = laplacian(A)
    cont_eigs, rho = [], {"zoh": 0.0, "euler": 0.0}
    done = {}
    for axis in range(2):
        g = (gains.kp[axis], gains.kd[axis], gains.kp_c[axis], gains.kd_c[axis])
        cont_eigs.append(np.linalg.eigvals(continuous_matrix(L, *g)))
        for name, hold in (("zoh", 0.5), ("euler", 0.0)):
            key = (g, hold)
            if key not in done:             # both axes alike (the usual case): compute once
                done[key] = _spectral_radius(A, *g, dt, delay, hold)
            rho[name] = max(rho[name], done[key])
    eigs = np.concatenate(cont_eigs)
    slow = eigs[np.argmax(eigs.real)]
    max_real = float(slow.real)
    radius = max(rho.values())
    cont = {
        "stable": bool(max_real < 0),
        "max_real": max_real,
        "slowest_mode": [float(slow.real), float(abs(slow.imag))],
        "time_constant_s": float(-1.0 / max_real) if max_real < 0 else None,
        "eigenvalues": sorted(([float(e.real), float(e.imag)] for e in np.unique(np.round(eigs, 12))),
                              key=lambda p: (-p[0], p[1])),
    }
    disc = {
        "stable": bool(radius < 1),
        "spectral_radius": radius,
        "delay_frames": int(delay),
        "frame_period": dt,
        "by_axis_model": rho,
    }
    return {"stable": cont["stable"] and disc["stable"], "continuous": cont, "discrete": disc}


def critical_delay(A, gains, dt, max_delay=90):
    """Smallest delay (frames) at which the sampled loop is unstable, or None up to max_delay."""
    for d in range(max_delay + 1):
        if not analyse(A, gains, dt, d)["discrete"]["stable"]:
            return d
    return None
