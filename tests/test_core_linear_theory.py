"""The reference loop against the linear theory of the closed loop (docs/design.md, "The control law" and "The discrete loop").

With noise and wheel limits off, the feedback linearisation is exact in continuous time (h'' = w), so
each axis of the tracking error obeys

    e'' + (kd I + kd_c L) e' + (kp I + kp_c L) e = 0,   x = (e, e'),  x(t) = expm(M t) x(0),
    M = [[0, I], [-(kp I + kp_c L), -(kd I + kd_c L)]].

The sampled loop differs from it by O(dt) (held commands, Euler compensator), so at 1000 Hz the
recorded xi(k) must match expm(M t_k) xi(0) to well within 1 % of the initial error.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import expm, resolved

from formation import scenario, simulation, topology

PAPER = dict(kp=1.0, kd=2.0, kp_c=4.0, kd_c=1.0)
DISPLACED = [{"robot": 1, "offset": [-0.05, 0.02, 0.0]},
             {"robot": 3, "offset": [0.0, 0.03, 0.2]}]


def closed_loop(L, kp, kd, kp_c, kd_c):
    m = L.shape[0]
    I = np.eye(m)
    return np.block([[np.zeros((m, m)), I], [-(kp * I + kp_c * L), -(kd * I + kd_c * L)]])


def run(topo, kind="circle", rate=1000.0, duration=3.0, gains=None, initial=DISPLACED):
    raw = {"experiment": {"duration": duration},
           "arena": {"camera_rate": rate, "wheel_speed_max": 0.0},
           "topology": topo, "trajectory": {"kind": kind}, "initial": initial}
    if gains:
        raw["gains"] = gains
    sc = scenario.build(resolved(raw))
    return sc, simulation.simulate(sc)


def theory_error(rec, L, axis_gains, every=5):
    """max |xi_sim - xi_theory| over frames (every ``every``-th), robots, components; and max |xi(0)|."""
    x0 = rec.xi[0]
    scale = float(np.max(np.abs(x0)))
    worst = 0.0
    for ax, g in enumerate(axis_gains):
        M = closed_loop(L, *g)
        X0 = np.concatenate([x0[:, ax], x0[:, 2 + ax]])
        for k in range(0, rec.t.shape[0], every):
            X = expm(M * rec.t[k]) @ X0
            sim = np.concatenate([rec.xi[k, :, ax], rec.xi[k, :, 2 + ax]])
            worst = max(worst, float(np.max(np.abs(X - sim))))
    return worst, scale


def paper_axes(**kw):
    g = dict(PAPER, **kw)
    return [(g["kp"], g["kd"], g["kp_c"], g["kd_c"])] * 2


@pytest.mark.parametrize("topo,kind", [
    ({"preset": "F"}, "circle"),                  # directed ring
    ({"preset": "B"}, "circle"),                  # complete graph
    ({"preset": "D"}, "circle"),                  # directed chain (defective M: Jordan blocks)
    ({"preset": "F"}, "platoon-rectangle"),       # first straight lasts 5.56 s > 3 s
    ({"edges": ["2->1", "4->1", "1->3"]}, "circle"),
])
def test_errors_follow_linear_theory(topo, kind):
    sc, rec = run(topo, kind)
    L = topology.laplacian(sc.A)
    worst, scale = theory_error(rec, L, paper_axes())
    assert scale > 0.02                       # robots really were displaced
    assert worst < 0.01 * scale, f"sim deviates from theory by {worst / scale:.2%} of the initial error"
    # the errors did evolve a lot over the run (a trivially small motion could not pass by accident)
    assert np.max(np.abs(rec.xi[-1] - rec.xi[0])) > 0.3 * scale


def test_initial_error_is_the_initial_offset():
    sc, rec = run({"preset": "F"}, duration=0.01)
    r0, rd0, _ = sc.reference.at(0.0)
    v0 = np.hypot(*rd0[0])
    xi0 = rec.xi[0]
    # e(0) = r - h = -offset; e'(0) = r'(0) - |r'(0)| (cos th0, sin th0), th0 = heading of r' + dtheta
    np.testing.assert_allclose(xi0[0, :2], [0.05, -0.02], atol=1e-15)
    np.testing.assert_allclose(xi0[2, :2], [0.0, -0.03], atol=1e-15)
    np.testing.assert_allclose(xi0[[1, 3]], 0.0, atol=1e-15)
    np.testing.assert_allclose(xi0[0, 2:], 0.0, atol=1e-15)
    np.testing.assert_allclose(xi0[2, 2:], [v0 - v0 * math.cos(0.2), -v0 * math.sin(0.2)], atol=1e-15)


def test_theory_check_discriminates_wrong_models():
    """The 1 % criterion is sharp: a transposed graph, a wrong factor or a wrong sign all fail it."""
    sc, rec = run({"preset": "F"})
    L = topology.laplacian(sc.A)
    ok, scale = theory_error(rec, L, paper_axes(), every=25)
    assert ok < 0.01 * scale
    for wrong_L, axes in [(L.T, paper_axes()),                 # edge direction swapped
                          (L, paper_axes(kp_c=2.0)),           # coupling gain halved
                          (L, paper_axes(kd_c=2.0)),           # derivative coupling doubled
                          (-L, paper_axes()),                  # coupling sign flipped
                          (np.zeros_like(L), paper_axes())]:   # no coupling at all
        bad, _ = theory_error(rec, wrong_L, axes, every=25)
        assert bad > 0.03 * scale


def test_per_axis_gains_follow_per_axis_theory():
    gains = {"kp": [1.0, 2.0], "kd": [2.0, 3.0], "kp_coupling": [4.0, 1.0], "kd_coupling": [1.0, 0.5]}
    sc, rec = run({"preset": "E"}, gains=gains)
    L = topology.laplacian(sc.A)
    axes = [(1.0, 2.0, 4.0, 1.0), (2.0, 3.0, 1.0, 0.5)]
    worst, scale = theory_error(rec, L, axes)
    assert worst < 0.01 * scale
    bad, _ = theory_error(rec, L, axes[::-1])            # axes swapped: must not match
    assert bad > 0.03 * scale


def test_discretisation_error_is_first_order():
    """Halving the frame period halves the deviation from continuous theory (held commands, Euler)."""
    devs = []
    for rate in (250.0, 500.0):
        sc, rec = run({"preset": "B"}, rate=rate, duration=2.0)
        worst, scale = theory_error(rec, topology.laplacian(sc.A), paper_axes(), every=1)
        devs.append(worst / scale)
    assert devs[0] / devs[1] == pytest.approx(2.0, rel=0.15)


# ------------------------------------------------------------------ robots on their references
def _on_reference(kind, duration, rate=30.0, preset="B"):
    raw = {"experiment": {"duration": duration}, "arena": {"camera_rate": rate},     # e-puck wheel limits
           "topology": {"preset": preset}, "trajectory": {"kind": kind}}
    sc = scenario.build(resolved(raw))
    return sc, simulation.simulate(sc)


def test_on_reference_circle_stays_exact_for_a_lap():
    """Constant curvature, no segment joins: feedforward + exact arc integration keep e = 0 exactly."""
    lap = 2 * math.pi * 0.5 / 0.09
    sc, rec = _on_reference("circle", lap)
    assert sc.cfg["arena"]["wheel_speed_max"] == 0.129
    assert np.max(np.abs(rec.xi)) < 1e-12
    np.testing.assert_allclose(rec.pose_true[:, :, :2], rec.ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rec.cmd[:, :, 0], 0.09, atol=1e-12)
    np.testing.assert_allclose(rec.cmd[:, :, 1], -0.09 / 0.5, atol=1e-12)      # omega = psi' = -v/R


def test_on_reference_rectangle_exact_until_the_first_segment_join():
    sc, rec = _on_reference("platoon-rectangle", 51.0)
    t_join = (1.0 / 2) / 0.09                                 # end of the first straight, 5.556 s
    k_join = int(math.ceil(t_join * 30.0))                    # first frame after it: 167
    assert k_join == 167
    assert np.max(np.abs(rec.xi[:k_join])) < 1e-12
    np.testing.assert_allclose(rec.pose_true[:k_join, :, :2], rec.ref[:k_join], rtol=0, atol=1e-12)


def test_on_reference_rectangle_defect_at_a_join_is_the_one_frame_geometry():
    """Frame 166 -> 167 straddles the straight->arc join: the held command (omega = 0, from r'' = 0 at
    t_166) drives straight, while the reference turns onto the arc for tau = t_167 - t_join. So at
    frame 167, exactly: e = (R sin(v tau/R) - v tau, -R (1 - cos(v tau/R))),
    e' = v (cos(v tau/R) - 1, -sin(v tau/R))."""
    sc, rec = _on_reference("platoon-rectangle", 6.0)
    v, R = 0.09, 0.25
    tau = 167 / 30.0 - 0.5 / v
    ph = v * tau / R
    expect = np.array([R * math.sin(ph) - v * tau, -R * (1 - math.cos(ph)), v * (math.cos(ph) - 1), -v * math.sin(ph)])
    for i in range(4):
        np.testing.assert_allclose(rec.xi[167, i], expect, rtol=1e-9, atol=1e-15)


def test_on_reference_rectangle_full_lap_errors_stay_at_the_join_defect_level():
    """What does hold over the lap: the errors never exceed the one-frame join defect
    (|e'| <= v^2/R dt, |e| <= v^2/R dt / e)."""
    sc, rec = _on_reference("platoon-rectangle", 51.0)
    v, R, dt = 0.09, 0.25, 1 / 30.0
    assert np.max(np.hypot(rec.xi[..., 2], rec.xi[..., 3])) <= v * v / R * dt * (1 + 1e-9)
    # with all errors equal the coupling terms vanish and each robot is the critically damped
    # kp = 1, kd = 2 loop: a kick delta in e' peaks at |e| = max_t delta t exp(-t) = delta / e
    assert np.max(np.hypot(rec.xi[..., 0], rec.xi[..., 1])) <= v * v / R * dt / math.e
    # all four robots see the same defect (rigid, non-rotating formation; same body for all)
    np.testing.assert_allclose(rec.xi, rec.xi[:, :1].repeat(4, axis=1), atol=1e-12)
    # no wheel saturates: on arcs v_R, v_L = v -+ (v/R) b/2 = 0.0805, 0.0995 < 0.129
    vr = rec.cmd[..., 0] + rec.cmd[..., 1] * 0.0265
    vl = rec.cmd[..., 0] - rec.cmd[..., 1] * 0.0265
    assert max(np.max(np.abs(vr)), np.max(np.abs(vl))) < 0.11
