"""Unicycle body: exact arc integration, e-puck wheel limits, heading wrap (docs/design.md, "The discrete loop", step 5)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from formation import unicycle
from formation.unicycle import integrate, step, wheel_limits, wrap_angle


def euler(pose, v, omega, dt, n):
    """Fine forward-Euler integration of x' = v cos th, y' = v sin th, th' = omega (vectorised)."""
    p = np.array(pose, dtype=float)
    h = dt / n
    for _ in range(n):
        th = p[:, 2].copy()
        p[:, 0] += h * v * np.cos(th)
        p[:, 1] += h * v * np.sin(th)
        p[:, 2] += h * omega
    return p


def test_exact_integration_matches_fine_euler():
    rng = np.random.default_rng(7)
    n = 64
    pose = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(-math.pi, math.pi, n)])
    v = rng.uniform(-0.2, 0.2, n)
    omega = rng.uniform(-6.0, 6.0, n)
    omega[:4] = [0.0, 1e-12, -3e-10, 1e-7]              # straight-line branch and just outside it
    dt = 0.2
    exact = integrate(pose, v, omega, dt)
    ref = euler(pose, v, omega, dt, 20000)
    # Euler's global error here is ~ dt * h * v * omega / 2 ~ 1e-6 m at most
    np.testing.assert_allclose(exact[:, :2], ref[:, :2], rtol=0, atol=2e-6)
    dth = wrap_angle(exact[:, 2] - ref[:, 2])
    np.testing.assert_allclose(dth, 0.0, atol=1e-9)
    # and it is a rigid arc: the chord length is 2 (v/omega) sin(omega dt / 2)
    chord = np.hypot(*(exact[:, :2] - pose[:, :2]).T)
    t = np.abs(omega) > 1e-6
    expected = np.abs(2 * v[t] / omega[t] * np.sin(omega[t] * dt / 2))
    np.testing.assert_allclose(chord[t], expected, rtol=1e-9)


def test_arc_hand_example_quarter_circle():
    # start at the origin heading +x, v = 0.1, omega = +pi/2 over 1 s: a left quarter circle of radius
    # 0.2/pi, ending at (R, R) heading +y.
    p = integrate(np.array([[0.0, 0.0, 0.0]]), 0.1, math.pi / 2, 1.0)
    r = 0.1 / (math.pi / 2)
    np.testing.assert_allclose(p[0], [r, r, math.pi / 2], atol=1e-15)
    # clockwise (omega < 0): ends at (R, -R) heading -y
    p = integrate(np.array([0.0, 0.0, 0.0]), 0.1, -math.pi / 2, 1.0)
    np.testing.assert_allclose(p, [r, -r, -math.pi / 2], atol=1e-15)


def test_straight_line_branch():
    pose = np.array([[1.0, 2.0, 0.3], [1.0, 2.0, 0.3], [0.0, 0.0, -2.0]])
    omega = np.array([0.0, 0.9e-9, -0.5e-9])
    p = integrate(pose, 0.5, omega, 0.1)
    expect = pose[:, :2] + 0.05 * np.column_stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])])
    np.testing.assert_array_equal(p[:, :2], expect)          # exactly the straight formula
    np.testing.assert_allclose(p[:, 2], pose[:, 2] + omega * 0.1, atol=0)
    # just above the threshold the arc formula is used and agrees to first order
    q = integrate(pose[:1], 0.5, 2e-9, 0.1)
    np.testing.assert_allclose(q[0, :2], expect[0], atol=1e-9)


def test_integrate_single_pose_and_broadcast_and_wrap():
    p = integrate(np.array([0.0, 0.0, 3.0]), 0.0, 1.0, 1.0)
    assert p.shape == (3,)
    assert p[2] == pytest.approx(4.0 - 2 * math.pi, abs=1e-15)
    poses = np.zeros((3, 3))
    q = integrate(poses, 0.2, 0.0, 0.5)
    np.testing.assert_allclose(q, [[0.1, 0.0, 0.0]] * 3, atol=1e-15)


# ------------------------------------------------------------------ wheel limits
def test_wheel_limits_hand_examples():
    wmax, b = 0.129, 0.053
    half = b / 2
    # within limits: unchanged
    v, w = wheel_limits(0.09, -0.36, wmax, b)
    assert v == pytest.approx(0.09, abs=1e-15) and w == pytest.approx(-0.36, abs=1e-14)
    # straight, too fast: both wheels clamp to 0.129
    v, w = wheel_limits(0.2, 0.0, wmax, b)
    assert v == pytest.approx(0.129) and w == pytest.approx(0.0, abs=1e-15)
    v, w = wheel_limits(-0.2, 0.0, wmax, b)
    assert v == pytest.approx(-0.129) and w == pytest.approx(0.0, abs=1e-15)
    # v = 0.1, omega = 2: v_R = 0.1 + 0.053 = 0.153 -> 0.129, v_L = 0.1 - 0.053 = 0.047 (free)
    #   v = (0.129 + 0.047) / 2 = 0.088, omega = (0.129 - 0.047) / 0.053 = 1.5471698...
    v, w = wheel_limits(0.1, 2.0, wmax, b)
    assert v == pytest.approx(0.088, abs=1e-12)
    assert w == pytest.approx(0.082 / 0.053, abs=1e-12)
    # turning right: v_L clamps instead
    v, w = wheel_limits(0.1, -2.0, wmax, b)
    assert v == pytest.approx(0.088, abs=1e-12)
    assert w == pytest.approx(-0.082 / 0.053, abs=1e-12)
    # spin on the spot, omega = 10: v_R = 0.265 -> 0.129, v_L = -0.265 -> -0.129: v = 0, omega = 0.258 / b
    v, w = wheel_limits(0.0, 10.0, wmax, b)
    assert v == pytest.approx(0.0, abs=1e-15) and w == pytest.approx(0.258 / b, rel=1e-12)
    # both wheels clamp: v = 0.3, omega = 1: v_R = 0.3265, v_L = 0.2735, both -> 0.129: v = 0.129, omega = 0
    v, w = wheel_limits(0.3, 1.0, wmax, b)
    assert v == pytest.approx(0.129) and w == pytest.approx(0.0, abs=1e-12)
    assert half == pytest.approx(0.0265)


def test_wheel_limits_vectorised_and_disabled():
    rng = np.random.default_rng(1)
    v = rng.uniform(-0.5, 0.5, 1000)
    w = rng.uniform(-20, 20, 1000)
    ve, we = wheel_limits(v, w, 0.129, 0.053)
    vr, vl = ve + we * 0.0265, ve - we * 0.0265
    assert np.all(np.abs(vr) <= 0.129 + 1e-12) and np.all(np.abs(vl) <= 0.129 + 1e-12)
    # each wheel is the clamp of its own unlimited speed
    np.testing.assert_allclose(vr, np.clip(v + w * 0.0265, -0.129, 0.129), atol=1e-12)
    np.testing.assert_allclose(vl, np.clip(v - w * 0.0265, -0.129, 0.129), atol=1e-12)
    v0, w0 = wheel_limits(v, w, 0.0, 0.053)                # 0 = no limit
    np.testing.assert_array_equal(v0, v)
    np.testing.assert_array_equal(w0, w)


def test_step_applies_limits_then_integrates():
    pose = np.array([[0.0, 0.0, 0.0]])
    new, ve, we = step(pose, np.array([1.0]), np.array([0.0]), 1.0)   # defaults: e-puck limits
    assert ve[0] == pytest.approx(unicycle.WHEEL_SPEED_MAX)
    np.testing.assert_allclose(new, [[0.129, 0.0, 0.0]], atol=1e-15)
    new, ve, we = step(pose, np.array([1.0]), np.array([0.0]), 1.0, wheel_speed_max=0.0)
    np.testing.assert_allclose(new, [[1.0, 0.0, 0.0]], atol=1e-15)
    assert unicycle.AXLE_LENGTH == 0.053 and unicycle.DIAMETER == 0.07


# ------------------------------------------------------------------ heading wrap
def test_wrap_angle_half_open_interval():
    assert wrap_angle(math.pi) == math.pi                 # pi stays pi
    assert wrap_angle(-math.pi) == math.pi                # -pi maps to pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi, abs=1e-15)
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(-1.5 * math.pi) == pytest.approx(0.5 * math.pi, abs=1e-15)
    assert wrap_angle(1.5 * math.pi) == pytest.approx(-0.5 * math.pi, abs=1e-15)
    assert wrap_angle(7.0) == pytest.approx(7.0 - 2 * math.pi, abs=1e-15)
    x = np.random.default_rng(2).uniform(-50, 50, 10000)
    y = wrap_angle(x)
    assert np.all(y > -math.pi) and np.all(y <= math.pi)
    k = (x - y) / (2 * math.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)
    np.testing.assert_array_equal(wrap_angle(np.array([-math.pi, math.pi])), [math.pi, math.pi])


@pytest.mark.parametrize("wheel_speed_max", [unicycle.WHEEL_SPEED_MAX, 0.0])
@pytest.mark.parametrize("dt", [1 / 30, 0.0, 0.0123])
def test_step_one_on_floats_gives_the_bits_of_a_row_of_step(wheel_speed_max, dt):
    """The realtime tracker (one body per command) and the lockstep lab of a few bodies step on floats:
    the same bits as the array step, on arcs, straight lines (|omega| < OMEGA_STRAIGHT, 0), clipped
    wheels and zero speed."""
    rng = np.random.default_rng(11)
    n = 20000
    q = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-4, 4, n)])
    v = rng.uniform(-0.3, 0.3, n)
    w = rng.uniform(-8, 8, n)
    w[::7] = rng.normal(0, 1e-9, len(w[::7]))
    w[::11] = 0.0
    v[::13] = 0.0
    want, v_eff, w_eff = step(q, v, w, dt, wheel_speed_max, unicycle.AXLE_LENGTH)
    got = [unicycle.step_one(q[i].tolist(), float(v[i]), float(w[i]), dt, wheel_speed_max, unicycle.AXLE_LENGTH)
           for i in range(n)]
    assert [g[0] for g in got] == want.tolist()
    assert [g[1] for g in got] == v_eff.tolist() and [g[2] for g in got] == w_eff.tolist()
    assert (np.abs(w) < unicycle.OMEGA_STRAIGHT).sum() > 1000     # both branches were taken
    if wheel_speed_max:
        assert (np.abs(v_eff) < np.abs(v) - 1e-12).sum() > 1000  # and the wheel limit cut in
