"""Unicycle body: e-puck wheel limits and exact integration over one frame.

State is a plain ``(m, 3)`` array of poses ``[x, y, theta]`` (m, m, rad).
The kinematics (paper eq. 1) are::

    x' = v cos(theta),  y' = v sin(theta),  theta' = omega

With ``(v, omega)`` held over a frame of ``dt`` seconds the motion is an arc,
integrated exactly (docs/design.md, "The discrete loop", step 5)::

    theta+ = theta + omega dt
    x+     = x + (v / omega) (sin theta+ - sin theta)
    y+     = y - (v / omega) (cos theta+ - cos theta)

(evaluated in the equivalent, cancellation-free form
``(x, y)+ = (x, y) + v dt sinc(omega dt/2) (cos, sin)(theta + omega dt/2)``)
and a straight line where ``|omega| < OMEGA_STRAIGHT``.
"""
from __future__ import annotations

import numpy as np

#: e-puck wheel speed limit, m/s (0 disables the limit).
WHEEL_SPEED_MAX = 0.129
#: e-puck axle length (distance between the wheels), m.
AXLE_LENGTH = 0.053
#: e-puck body diameter, m.
DIAMETER = 0.07
#: below this |omega| (rad/s) a frame is integrated as a straight line.
OMEGA_STRAIGHT = 1e-9

_EPS = float(np.finfo(float).eps)   # what np.sinc divides by at 0


def wrap_angle(theta):
    """Wrap angles (rad) to the half-open interval (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(theta, dtype=float), 2.0 * np.pi)


def wheel_limits(v, omega, wheel_speed_max=WHEEL_SPEED_MAX, axle_length=AXLE_LENGTH):
    """Apply the wheel speed limit to unicycle commands.

    ``v_R = v + omega b/2`` and ``v_L = v - omega b/2`` are each clamped to
    ``+-wheel_speed_max`` (m/s); the effective command is
    ``v = (v_R + v_L)/2`` (m/s), ``omega = (v_R - v_L)/b`` (rad/s).
    ``wheel_speed_max <= 0`` means no limit. Returns ``(v, omega)`` arrays.
    """
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    if wheel_speed_max <= 0:
        return v, omega
    half = 0.5 * axle_length
    v_r = np.clip(v + omega * half, -wheel_speed_max, wheel_speed_max)
    v_l = np.clip(v - omega * half, -wheel_speed_max, wheel_speed_max)
    return 0.5 * (v_r + v_l), (v_r - v_l) / axle_length


def integrate(pose, v, omega, dt):
    """Exact unicycle motion over ``dt`` s with ``(v, omega)`` held.

    ``pose`` is ``(m, 3)`` (or ``(3,)``); ``v`` (m/s) and ``omega`` (rad/s)
    broadcast against its rows. Returns a new pose array, heading wrapped to
    (-pi, pi].
    """
    pose = np.asarray(pose, dtype=float)
    x, y, th = pose[..., 0], pose[..., 1], pose[..., 2]
    v = np.broadcast_to(np.asarray(v, dtype=float), th.shape)
    omega = np.broadcast_to(np.asarray(omega, dtype=float), th.shape)
    th_new = th + omega * dt
    straight = np.abs(omega) < OMEGA_STRAIGHT
    # The arc, written without cancellation: sin th+ - sin th = 2 cos(th + h) sin h and
    # cos th+ - cos th = -2 sin(th + h) sin h with h = omega dt / 2, so the displacement is
    # v dt (sin h / h) (cos(th + h), sin(th + h)). Algebraically the same as (v/omega)(...), but
    # (v/omega)(sin th+ - sin th) loses ~eps v/|omega| m to cancellation (1e-9 m per frame at
    # |omega| ~ 1e-9 rad/s, where it should agree with the straight line to 1e-13 m).
    half = 0.5 * omega * dt
    chord = v * dt * np.sinc(half / np.pi)          # np.sinc(x) = sin(pi x) / (pi x)
    mid = th + half
    x_new = x + chord * np.cos(mid)
    y_new = y + chord * np.sin(mid)
    if straight.any():                             # the straight line only where it applies (rare)
        x_new = np.where(straight, x + v * dt * np.cos(th), x_new)
        y_new = np.where(straight, y + v * dt * np.sin(th), y_new)
    out = np.empty_like(pose)
    out[..., 0] = x_new
    out[..., 1] = y_new
    out[..., 2] = wrap_angle(th_new)
    return out


def step(pose, v, omega, dt, wheel_speed_max=WHEEL_SPEED_MAX, axle_length=AXLE_LENGTH):
    """One frame of the body: wheel limits, then exact integration.

    Returns ``(new_pose, v_effective, omega_effective)``.
    """
    v_eff, omega_eff = wheel_limits(v, omega, wheel_speed_max, axle_length)
    return integrate(pose, v_eff, omega_eff, dt), v_eff, omega_eff


def step_one(pose, v, omega, dt, wheel_speed_max=WHEEL_SPEED_MAX, axle_length=AXLE_LENGTH):
    """:func:`step` for one body on Python floats: ``pose`` 3 floats, ``v``, ``omega``, ``dt`` floats.

    Returns ``([x, y, theta], v_effective, omega_effective)``. The operations of
    :func:`wheel_limits` and :func:`integrate`, in the same order, on floats (``np.sin``, ``np.cos``
    and ``np.mod`` on a float round as on an array), so the same bits as a row of :func:`step`
    (``tests/test_core_unicycle.py``) without numpy's per-call cost on 1-element arrays: the
    realtime tracker integrates one body per command that arrives.
    """
    x, y, th = pose
    if wheel_speed_max > 0:
        half = 0.5 * axle_length
        v_r = min(max(v + omega * half, -wheel_speed_max), wheel_speed_max)
        v_l = min(max(v - omega * half, -wheel_speed_max), wheel_speed_max)
        v, omega = 0.5 * (v_r + v_l), (v_r - v_l) / axle_length
    th_new = th + omega * dt
    if abs(omega) < OMEGA_STRAIGHT:
        x_new = x + v * dt * float(np.cos(th))
        y_new = y + v * dt * float(np.sin(th))
    else:
        half = 0.5 * omega * dt
        a = np.pi * (half / np.pi) or _EPS         # np.sinc(h / pi): sin(pi x) / (pi x), x = h / pi (eps at 0)
        chord = v * dt * (float(np.sin(a)) / a)
        mid = th + half
        x_new = x + chord * float(np.cos(mid))
        y_new = y + chord * float(np.sin(mid))
    th_wrapped = np.pi - float(np.mod(np.pi - th_new, 2.0 * np.pi))
    return [x_new, y_new, th_wrapped], v, omega
