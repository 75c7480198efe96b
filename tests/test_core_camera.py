"""The camera model: seeded noise, dropout (never in frame 0), latency in frames, heading wrap."""
from __future__ import annotations

import math

import numpy as np
import pytest

from formation.camera import Camera


def poses(m, k):
    """Distinct, frame-dependent true poses (so latency is visible)."""
    q = np.zeros((m, 3))
    q[:, 0] = np.arange(m) + 0.001 * k
    q[:, 1] = -0.5 * np.arange(m) + 0.002 * k
    q[:, 2] = 0.01 * k
    return q


def run(cam, frames, m):
    zs, oks = [], []
    for k in range(frames):
        z, ok = cam.measure(k, poses(m, k))
        zs.append(z)
        oks.append(ok)
    return np.array(zs), np.array(oks)


def test_no_noise_is_exact_and_a_copy():
    cam = Camera(3)
    q = poses(3, 5)
    z, ok = cam.measure(0, q)
    np.testing.assert_array_equal(z, q)
    assert ok.all() and ok.shape == (3,)
    z[0, 0] = 99.0
    assert q[0, 0] != 99.0


def test_same_seed_same_noise_and_documented_draw_order():
    m, frames = 5, 50
    a = run(Camera(m, 0.01, 0.02, 0.3, seed=42), frames, m)
    b = run(Camera(m, 0.01, 0.02, 0.3, seed=42), frames, m)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = run(Camera(m, 0.01, 0.02, 0.3, seed=43), frames, m)
    assert not np.array_equal(a[0], c[0])
    # the stream is default_rng(seed): per frame noise (m, 3) then dropout (m,)
    rng = np.random.default_rng(42)
    sigma = np.array([0.01, 0.01, 0.02])
    for k in range(frames):
        z = poses(m, k) + rng.standard_normal((m, 3)) * sigma
        z[:, 2] = np.pi - np.mod(np.pi - z[:, 2], 2 * np.pi)
        ok = rng.random(m) >= 0.3
        if k == 0:
            ok[:] = True
        np.testing.assert_allclose(a[0][k], z, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(a[1][k], ok)


def test_noise_statistics():
    m, frames = 200, 100                           # 20,000 samples per component
    sp, sh = 0.01, 0.05
    zs, _ = run(Camera(m, sp, sh, seed=7), frames, m)
    truth = np.array([poses(m, k) for k in range(frames)])
    n = zs - truth
    for c, s in ((0, sp), (1, sp), (2, sh)):
        assert n[..., c].std() == pytest.approx(s, rel=0.1)
        assert abs(n[..., c].mean()) < 0.05 * s
    # x and y noise independent
    assert abs(np.corrcoef(n[..., 0].ravel(), n[..., 1].ravel())[0, 1]) < 0.05
    # heading-only noise leaves positions exact
    zs, _ = run(Camera(m, 0.0, sh, seed=7), 3, m)
    truth = np.array([poses(m, k) for k in range(3)])
    np.testing.assert_array_equal(zs[..., :2], truth[..., :2])


def test_heading_wrapped_after_noise():
    cam = Camera(2000, 0.0, 0.1, seed=1)
    q = np.zeros((2000, 3))
    q[:, 2] = math.pi - 1e-3
    z, _ = cam.measure(0, q)
    assert np.all(z[:, 2] <= math.pi) and np.all(z[:, 2] > -math.pi)
    assert np.sum(z[:, 2] < 0) > 500                       # many wrapped past pi to near -pi


def test_dropout_never_in_frame_zero_and_rate():
    m, frames, p = 50, 400, 0.2
    for seed in range(20):
        _, ok = run(Camera(m, dropout=0.95, seed=seed), 2, m)
        assert ok[0].all()
        assert ok[1].sum() < m / 2
    _, ok = run(Camera(m, dropout=p, seed=3), frames, m)
    missing = 1.0 - ok[1:].mean()
    assert missing == pytest.approx(p, abs=0.01)            # 20,000 draws: sd 0.003
    _, ok = run(Camera(m, seed=3), 5, m)
    assert ok.all()                                         # no dropout configured


@pytest.mark.parametrize("d", [1, 3])
def test_latency_frames_delay_measurements(d):
    m, frames = 3, 10
    zs, _ = run(Camera(m, latency_frames=d), frames, m)
    for k in range(frames):
        np.testing.assert_array_equal(zs[k], poses(m, max(0, k - d)))


def test_latency_with_noise_reports_the_old_pose_plus_fresh_noise():
    m = 4
    a, _ = run(Camera(m, 0.01, 0.0, latency_frames=2, seed=9), 6, m)
    b, _ = run(Camera(m, 0.01, 0.0, latency_frames=0, seed=9), 6, m)
    # same noise stream; the true part is two frames old
    for k in range(6):
        shift = poses(m, max(0, k - 2)) - poses(m, k)
        np.testing.assert_allclose(a[k, :, :2], b[k, :, :2] + shift[:, :2], atol=1e-15)
