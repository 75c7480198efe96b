"""References r_i(t), r'_i, r''_i: finite differences, platoon-rectangle geometry (docs/design.md, "References and topologies")."""
from __future__ import annotations

import math

import numpy as np
import pytest

from formation import trajectory
from formation.trajectory import CentrePath, Reference, formation_offsets

V, A_LEN, B_LEN, R = 0.09, 1.0, 0.5, 0.25


def rect(**kw):
    args = dict(kind="platoon-rectangle", speed=V, length_x=A_LEN, length_y=B_LEN, corner_radius=R)
    args.update(kw)
    return CentrePath(**args)


def joins(path):
    """Times of the segment ends of the rounded rectangle (first lap)."""
    return np.array(path._starts) / path.speed


def sample_times(path, n=400, keep_away=1e-3, seed=0):
    """Times over two laps, at least ``keep_away`` s from every segment join."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(-0.3 * path.lap_time, 2 * path.lap_time, n)
    if path.kind == "platoon-rectangle":
        j = joins(path)
        j = np.concatenate([j + q * path.lap_time for q in range(-1, 3)])
        t = t[np.min(np.abs(t[:, None] - j[None, :]), axis=1) > keep_away]
    return t


PATHS = {
    "platoon-rectangle": rect(),
    "circle": CentrePath(kind="circle", speed=V, radius=0.5),
    "figure-eight": CentrePath(kind="figure-eight", speed=V, length_x=A_LEN, length_y=B_LEN),
}


# ------------------------------------------------------------------ derivatives
@pytest.mark.parametrize("kind", sorted(PATHS))
def test_velocity_and_acceleration_match_finite_differences(kind):
    path = PATHS[kind]
    h = 1e-5
    ts = sample_times(path)
    assert len(ts) > 300
    for t in ts:
        c, cd, cdd = path.at(t)
        cp, cdp, _ = path.at(t + h)
        cm, cdm, _ = path.at(t - h)
        # central differences: truncation ~h^2 |r'''| ~ 1e-12, rounding ~ eps |r| / h ~ 1e-11
        np.testing.assert_allclose((cp - cm) / (2 * h), cd, rtol=0, atol=1e-9)
        np.testing.assert_allclose((cdp - cdm) / (2 * h), cdd, rtol=0, atol=1e-8)
        # second difference of the position itself (independent of the analytic velocity)
        h2 = 1e-3
        c2p, _, _ = path.at(t + h2)
        c2m, _, _ = path.at(t - h2)
        np.testing.assert_allclose((c2p - 2 * c + c2m) / h2 ** 2, cdd, rtol=0, atol=1e-6)


@pytest.mark.parametrize("kind", sorted(PATHS))
def test_fleet_reference_is_centre_plus_rigid_offsets(kind):
    path = PATHS[kind]
    m, spacing = 5, 0.1
    ref = Reference(path, m, spacing)
    for t in (0.0, 3.3, 17.0, 41.2):
        c, cd, cdd = path.at(t)
        r, rd, rdd = ref.at(t)
        assert r.shape == rd.shape == rdd.shape == (m, 2)
        for i in range(1, m + 1):
            d_i = ((m + 1) / 2 - i) * spacing
            np.testing.assert_allclose(r[i - 1], c + [d_i, 0.0], atol=1e-15)
            np.testing.assert_array_equal(rd[i - 1], cd)
            np.testing.assert_array_equal(rdd[i - 1], cdd)


@pytest.mark.parametrize("kind", sorted(PATHS))
def test_positions_over_many_times_are_the_per_time_floats(kind):
    """Reference.positions (the recorder's references of a whole run, one array operation) gives
    the same bits as at_rows at each frame time, as the robot brain computes them."""
    ref = Reference(PATHS[kind], 7, 0.1)
    dt = 1 / 30.0
    times = [k * dt for k in range(2000)]                  # several laps and segment joins
    out = np.full((len(times), 7, 2), np.nan)
    got = ref.positions(times, out=out)
    assert got is out
    want = np.array([ref.at_rows(t, slice(None))[0] for t in times])
    assert np.array_equal(got, want)
    assert ref.positions([]).shape == (0, 7, 2)


def test_formation_offsets_values():
    # m = 4, spacing 0.1: d = (1.5, 0.5, -0.5, -1.5) * 0.1; robot 1 right-most
    np.testing.assert_allclose(formation_offsets(4, 0.1), [[0.15, 0], [0.05, 0], [-0.05, 0], [-0.15, 0]], atol=1e-15)
    # m = 3: d = (1, 0, -1) * spacing
    np.testing.assert_allclose(formation_offsets(3, 0.2)[:, 0], [0.2, 0.0, -0.2], atol=1e-15)
    np.testing.assert_array_equal(formation_offsets(1, 0.1), [[0.0, 0.0]])


def test_pair_distances_constant_and_robot_one_rightmost():
    path = rect()
    ref = Reference(path, 4, 0.1)
    r0, _, _ = ref.at(0.0)
    d0 = np.linalg.norm(r0[:, None] - r0[None, :], axis=2)
    for t in np.linspace(0, path.lap_time, 97):
        r, _, _ = ref.at(t)
        assert np.all(np.diff(r[:, 0]) < 0), "robot 1 must be right-most, robot m left-most"
        np.testing.assert_allclose(np.linalg.norm(r[:, None] - r[None, :], axis=2), d0, atol=1e-12)
        np.testing.assert_allclose(r[:, 1], r[0, 1], atol=1e-15)      # formation never rotates


# ------------------------------------------------------------------ platoon-rectangle geometry
def test_rectangle_start_heading_and_lap_time():
    path = rect()
    c, cd, cdd = path.at(0.0)
    np.testing.assert_allclose(c, [0.0, B_LEN / 2 + R], atol=1e-15)
    np.testing.assert_allclose(cd, [V, 0.0], atol=1e-15)          # heading +x
    np.testing.assert_allclose(cdd, [0.0, 0.0], atol=1e-15)       # on a straight
    expected = (2 * A_LEN + 2 * B_LEN + 2 * math.pi * R) / V
    assert path.lap_time == pytest.approx(expected, rel=1e-12)
    assert path.lap_time == pytest.approx(50.79, abs=0.01)
    # periodic: one lap later it is back at the start with the same velocity
    c1, cd1, _ = path.at(path.lap_time)
    np.testing.assert_allclose(c1, c, atol=1e-12)
    np.testing.assert_allclose(cd1, cd, atol=1e-12)
    # the pose of a fleet reference at t = 0 heads along +x
    np.testing.assert_allclose(Reference(path, 4, 0.1).pose0()[:, 2], 0.0, atol=1e-15)


def test_rectangle_is_at_distance_R_from_the_box_and_clockwise():
    path = rect()
    ts = np.linspace(0.0, path.lap_time, 2001)[:-1]
    pts = np.array([path.at(t)[0] for t in ts])
    # distance from the box [-a/2, a/2] x [-b/2, b/2] is exactly R everywhere
    dx = np.maximum(np.abs(pts[:, 0]) - A_LEN / 2, 0.0)
    dy = np.maximum(np.abs(pts[:, 1]) - B_LEN / 2, 0.0)
    np.testing.assert_allclose(np.hypot(dx, dy), R, atol=1e-12)
    # it reaches every side of the bounding box
    assert pts[:, 0].max() == pytest.approx(A_LEN / 2 + R, abs=1e-5)
    assert pts[:, 0].min() == pytest.approx(-A_LEN / 2 - R, abs=1e-5)
    assert pts[:, 1].min() == pytest.approx(-B_LEN / 2 - R, abs=1e-5)
    # clockwise: negative signed (shoelace) area, equal in size to the rounded rectangle's area
    x, y = pts[:, 0], pts[:, 1]
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    true_area = (A_LEN + 2 * R) * (B_LEN + 2 * R) - (4 - math.pi) * R * R
    assert area < 0
    assert -area == pytest.approx(true_area, rel=1e-4)
    # first quarter second: moving right along the top; first corner turns downwards (clockwise)
    t_corner = (A_LEN / 2 + math.pi * R / 4) / V      # middle of the first arc
    c, cd, _ = path.at(t_corner)
    assert cd[0] > 0 and cd[1] < 0
    assert c[0] > A_LEN / 2 and c[1] > B_LEN / 2


def test_rectangle_speed_and_curvature():
    path = rect()
    for t in sample_times(path, n=600, seed=3):
        c, cd, cdd = path.at(t)
        assert np.hypot(*cd) == pytest.approx(V, rel=1e-12)
        n_left = np.array([-cd[1], cd[0]]) / V
        on_arc = abs(c[0]) > A_LEN / 2 + 1e-9 and abs(c[1]) > B_LEN / 2 + 1e-9
        psi_dot = -V / R if on_arc else 0.0
        np.testing.assert_allclose(cdd, V * psi_dot * n_left, atol=1e-14)


def test_rectangle_velocity_continuous_and_acceleration_jumps_at_joins():
    path = rect()
    js = joins(path)[1:]                     # the 8 interior segment ends of the first lap
    assert len(js) == 8
    eps = 1e-9
    for n, tj in enumerate(js):
        _, cd_before, cdd_before = path.at(tj - eps)
        _, cd_after, cdd_after = path.at(tj + eps)
        np.testing.assert_allclose(cd_before, cd_after, atol=1e-8)           # r' continuous
        # r'' jumps between 0 (straight) and v^2/R (arc); straights and arcs alternate
        jump = abs(np.hypot(*cdd_after) - np.hypot(*cdd_before))
        assert jump == pytest.approx(V * V / R, rel=1e-6)
        entering_arc = n % 2 == 0          # segment 0 is a straight, then arc, straight, ...
        assert (np.hypot(*cdd_after) > 0) == entering_arc


def test_rectangle_segment_join_times():
    path = rect()
    arc = math.pi * R / 2
    lengths = [A_LEN / 2, arc, B_LEN, arc, A_LEN, arc, B_LEN, arc, A_LEN / 2]
    np.testing.assert_allclose(joins(path), np.concatenate([[0], np.cumsum(lengths)[:-1]]) / V, atol=1e-12)


# ------------------------------------------------------------------ circle, figure-eight
def test_circle_geometry():
    rad = 0.5
    path = CentrePath(kind="circle", speed=V, radius=rad)
    assert path.lap_time == pytest.approx(2 * math.pi * rad / V, rel=1e-12)
    c, cd, _ = path.at(0.0)
    np.testing.assert_allclose(c, [0, rad], atol=1e-15)
    np.testing.assert_allclose(cd, [V, 0], atol=1e-15)
    for t in np.linspace(0, 40, 37):
        c, cd, cdd = path.at(t)
        assert np.hypot(*c) == pytest.approx(rad, rel=1e-12)
        assert np.hypot(*cd) == pytest.approx(V, rel=1e-12)
        np.testing.assert_allclose(cdd, -(V / rad) ** 2 * c, atol=1e-14)       # centripetal
        assert c[0] * cd[1] - c[1] * cd[0] < 0                                  # clockwise


def test_figure_eight_mean_speed_and_never_stops():
    path = CentrePath(kind="figure-eight", speed=V, length_x=A_LEN, length_y=B_LEN)
    T = path.lap_time
    ts = np.linspace(0, T, 20001)
    speeds = np.array([np.hypot(*path.at(t)[1]) for t in ts])
    length = np.sum(0.5 * (speeds[1:] + speeds[:-1]) * np.diff(ts))
    assert length / T == pytest.approx(V, rel=1e-6)
    assert speeds.min() > 0.2 * V
    np.testing.assert_allclose(path.at(T)[0], path.at(0.0)[0], atol=1e-12)
    np.testing.assert_allclose(path.at(0.0)[0], [0.0, 0.0], atol=1e-15)
    # its x-extent is +-a/2, its y-extent +-b/2
    xs = np.array([path.at(t)[0] for t in ts[::10]])
    assert xs[:, 0].max() == pytest.approx(A_LEN / 2, abs=1e-6)
    assert xs[:, 1].max() == pytest.approx(B_LEN / 2, abs=1e-6)


def test_unknown_kind_and_from_config():
    with pytest.raises(ValueError, match="unknown trajectory kind"):
        CentrePath(kind="spiral", speed=V)
    traj = {"kind": "circle", "speed": 0.05, "length_x": 1.0, "length_y": 0.5, "corner_radius": 0.25,
            "spacing": 0.2, "robots": 3, "radius": 0.7}
    ref = trajectory.from_config(traj)
    r, rd, _ = ref.at(0.0)
    np.testing.assert_allclose(r, [[0.2, 0.7], [0.0, 0.7], [-0.2, 0.7]], atol=1e-15)
    np.testing.assert_allclose(rd, [[0.05, 0.0]] * 3, atol=1e-15)
