"""`formation reference` outputs (docs/design.md, "Outputs") and perturbations ("The discrete loop")."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import resolved, run_formation

from formation import config, controller, scenario, simulation, unicycle, wire
from formation.scenario import first_frame_at_or_after

RUN_TOML = """
[experiment]
name = "core-test"
duration = 10.01          # 300.3 frames at 30 Hz -> l = 300
mu_ind = 0.5
mu_form = 2.0

[arena]
noise_position = 0.002
noise_heading = 0.01

[topology]
preset = "F"

[[initial]]
robot = 1
offset = [-0.15, 0.0, 0.0]

[[initial]]
robot = 3
offset = [0.0, 0.1, 0.3]

[[perturbation]]
t = 4.0
robot = 2
offset = [0.0, 0.1, 0.0]
"""
L_FRAMES = 300
M = 4


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref")
    cfg_path = d / "cfg.toml"
    cfg_path.write_text(RUN_TOML)
    out = d / "out"
    p = run_formation(["reference", "--config", str(cfg_path), "--out", str(out)])
    assert p.returncode == 0, p.stderr
    return cfg_path, out, p


def test_summary_fields(run_dir):
    cfg_path, out, p = run_dir
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == L_FRAMES == round(10.01 * 30.0)
    assert len(s["per_robot"]) == M
    assert sum(s["per_robot"]) == pytest.approx(s["P_ind"], rel=1e-12)
    assert s["P_total"] == pytest.approx(0.5 * s["P_ind"] + 2.0 * s["P_form"], rel=1e-12)
    assert s["P_ind"] > 0 and s["P_form"] > 0
    # config as resolved (every default filled in), identical to loading the file
    assert s["config"] == json.loads(json.dumps(config.load(str(cfg_path))))
    assert s["config"]["gains"]["kp"] == [1.0, 1.0] and s["config"]["arena"]["camera_rate"] == 30.0
    # bandwidth per second of experiment time T = l dt = 10 s: 4 robots publish 30 errors/s each;
    # preset F has 4 edges, so each message is delivered once
    bw = s["bandwidth"]
    T = L_FRAMES / 30.0
    size = wire.error_size("00000000", 0)
    assert bw["error_msgs_per_s"] == pytest.approx(M * 30.0, rel=1e-12)
    assert bw["error_payload_bytes_per_s"] == pytest.approx(
        sum(M * wire.error_size("00000000", k) for k in range(L_FRAMES)) / T, rel=1e-12)
    assert bw["error_delivered_bytes_per_s"] == pytest.approx(bw["error_payload_bytes_per_s"], rel=1e-12)
    assert bw["error_payload_bytes_per_s"] >= M * 30.0 * size
    for key in ("latency_ms", "rejected_messages"):
        assert key in s
    assert (out / "paths.png").stat().st_size > 0 and (out / "errors.png").stat().st_size > 0
    assert "P_ind" in p.stdout


def test_record_arrays_and_indicators_recomputed(run_dir):
    cfg_path, out, _ = run_dir
    s = json.loads((out / "summary.json").read_text())
    rec = np.load(out / "record.npz")
    l, m = L_FRAMES, M
    shapes = {"t": (l,), "pose_true": (l, m, 3), "pose_meas": (l, m, 3), "valid": (l, m), "ref": (l, m, 2),
              "xi": (l, m, 4), "cmd": (l, m, 2), "zeta": (l, m)}
    for name, shape in shapes.items():
        assert rec[name].shape == shape, name
        assert np.all(np.isfinite(rec[name])), name
    np.testing.assert_allclose(rec["t"], np.arange(l) / 30.0, rtol=0, atol=1e-12)
    # P_ind from the published xi, P_form from references and measured positions
    xi = rec["xi"]
    per_robot = np.sqrt(np.mean(np.sum(xi ** 2, axis=2), axis=0))
    np.testing.assert_allclose(per_robot, s["per_robot"], rtol=1e-12)
    assert per_robot.sum() == pytest.approx(s["P_ind"], rel=1e-12)
    ref, z = rec["ref"], rec["pose_meas"][:, :, :2]
    pform = 0.0
    for i in range(m):
        for j in range(i + 1, m):
            d = np.linalg.norm(ref[:, i] - ref[:, j], axis=1) - np.linalg.norm(z[:, i] - z[:, j], axis=1)
            pform += math.sqrt(np.mean(d * d))
    assert pform == pytest.approx(s["P_form"], rel=1e-10)
    # the record is self-consistent with the control law
    sc = scenario.build(config.load(str(cfg_path)))
    for k in (0, 1, 150, l - 1):
        r, rd, _ = sc.reference.at(rec["t"][k])
        np.testing.assert_allclose(rec["ref"][k], r, atol=1e-15)
        np.testing.assert_allclose(xi[k], controller.tracking_error(rec["pose_meas"][k], rec["zeta"][k], r, rd),
                                   atol=1e-15)
    np.testing.assert_array_equal(rec["cmd"][:, :, 0], rec["zeta"])          # v = zeta
    np.testing.assert_allclose(rec["zeta"][0], 0.09, atol=1e-15)              # zeta(0) = |r'(0)|
    np.testing.assert_allclose(rec["pose_true"][0], sc.pose0, atol=0)
    # measured = true + noise of the configured size (2 mm, 0.01 rad)
    noise = rec["pose_meas"][:, :, :2] - rec["pose_true"][:, :, :2]
    assert 0.0015 < noise.std() < 0.0025


def test_reference_no_figures(tmp_path, write_toml):
    path = write_toml('[experiment]\nduration = 1.0\n[topology]\npreset = "B"\n')
    p = run_formation(["reference", "--config", path, "--out", str(tmp_path / "o"), "--no-figures"])
    assert p.returncode == 0, p.stderr
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["frames"] == 30
    # robots that start on their references on a straight: everything exactly 0
    assert s["P_ind"] < 1e-12 and s["P_form"] < 1e-12
    # complete graph: each of the 4 errors is delivered to 3 receivers
    bw = s["bandwidth"]
    assert bw["error_delivered_bytes_per_s"] == pytest.approx(3 * bw["error_payload_bytes_per_s"], rel=1e-12)
    assert not (tmp_path / "o" / "paths.png").exists()


# ------------------------------------------------------------------ perturbations
def _first_frame(t, dt):
    k = 0
    while k * dt < t:
        k += 1
    return k


@pytest.mark.parametrize("t,rate", [(2.0, 30.0), (3.01, 30.0), (0.1, 30.0), (1.0, 7.0), (0.0, 30.0), (2.5, 20.0)])
def test_first_frame_at_or_after(t, rate):
    dt = 1.0 / rate
    k = first_frame_at_or_after(t, dt)
    assert k == _first_frame(t, dt)
    assert k * dt >= t and (k == 0 or (k - 1) * dt < t)


def _sim(perturbations, initial=(), duration=5.0, **arena):
    raw = {"experiment": {"duration": duration}, "arena": arena, "topology": {"preset": "B"},
           "initial": list(initial), "perturbation": perturbations}
    sc = scenario.build(resolved(raw))
    return sc, simulation.simulate(sc)


def _body_step(sc, rec, k):
    """The true pose of frame k+1 as the body model makes it from frame k (no perturbation)."""
    wmax, axle = sc.limits
    q, _, _ = unicycle.step(rec.pose_true[k], rec.cmd[k, :, 0], rec.cmd[k, :, 1], sc.dt, wmax, axle)
    return q


def test_offset_perturbation_jumps_at_exactly_the_first_frame_at_or_after_t():
    t_p = 3.01                                     # between frames 90 (3.0 s) and 91 (3.0333 s)
    sc, rec = _sim([{"t": t_p, "robot": 2, "offset": [0.05, -0.1, 0.4]}])
    k_p = _first_frame(t_p, sc.dt)
    assert k_p == 91
    for k in range(rec.t.shape[0] - 1):
        expect = _body_step(sc, rec, k)
        if k + 1 == k_p:
            expect[1] += [0.05, -0.1, 0.4]         # robot 2 (index 1) moved by the offset
        np.testing.assert_allclose(rec.pose_true[k + 1], expect, rtol=0, atol=1e-14, err_msg=f"frame {k + 1}")
    # before it, everyone was exactly on the reference (started there, straight segment)
    assert np.max(np.abs(rec.xi[:k_p])) < 1e-12
    # at k_p the agent sees it at once: e = -offset (position), and the coupling spreads it
    np.testing.assert_allclose(rec.xi[k_p, 1, :2], [-0.05, 0.1], atol=1e-12)
    assert np.all(np.abs(rec.xi[k_p + 1, [0, 2, 3], :2]).max(axis=1) > 0)


def test_absolute_pose_perturbation_and_heading_wrap():
    t_p = 2.0
    pose = [0.3, -0.2, 3.5]                         # heading beyond pi: stored wrapped
    sc, rec = _sim([{"t": t_p, "robot": 4, "pose": pose}])
    k_p = _first_frame(t_p, sc.dt)
    np.testing.assert_allclose(rec.pose_true[k_p, 3], [0.3, -0.2, 3.5 - 2 * math.pi], atol=1e-15)
    np.testing.assert_allclose(rec.pose_true[k_p, :3], _body_step(sc, rec, k_p - 1)[:3], atol=1e-14)
    np.testing.assert_allclose(rec.pose_true[k_p - 1, 3], _body_step(sc, rec, k_p - 2)[3], atol=1e-14)


def test_offset_is_from_current_pose_not_from_reference():
    # robot 1 starts displaced; the later offset adds to wherever it is at that frame
    sc, rec = _sim([{"t": 1.0, "robot": 1, "offset": [0.0, 0.05, 0.0]}],
                   initial=[{"robot": 1, "offset": [-0.1, 0.0, 0.0]}])
    k_p = _first_frame(1.0, sc.dt)
    before = _body_step(sc, rec, k_p - 1)[0]
    np.testing.assert_allclose(rec.pose_true[k_p, 0], before + [0.0, 0.05, 0.0], atol=1e-14)
    assert abs(before[0] - rec.ref[k_p, 0, 0]) > 0.01          # it was not on its reference


def test_two_perturbations_same_frame_and_order():
    sc, rec = _sim([{"t": 1.0, "robot": 3, "offset": [0.1, 0.0, 0.0]},
                    {"t": 1.0, "robot": 3, "offset": [0.0, 0.1, 0.0]},
                    {"t": 0.5, "robot": 1, "pose": [0.0, 0.0, 0.0]}])
    k1 = _first_frame(1.0, sc.dt)
    np.testing.assert_allclose(rec.pose_true[k1, 2], _body_step(sc, rec, k1 - 1)[2] + [0.1, 0.1, 0.0], atol=1e-14)
    k0 = _first_frame(0.5, sc.dt)
    np.testing.assert_allclose(rec.pose_true[k0, 0], [0.0, 0.0, 0.0], atol=0)


def test_initial_offsets_are_applied_to_the_reference_pose():
    sc, rec = _sim([], initial=[{"robot": 2, "offset": [0.01, -0.02, -4.0]}], duration=0.1)
    r0 = sc.reference.pose0()
    np.testing.assert_allclose(rec.pose_true[0, 1], r0[1] + [0.01, -0.02, -4.0 + 2 * math.pi], atol=1e-15)
    np.testing.assert_array_equal(rec.pose_true[0, [0, 2, 3]], r0[[0, 2, 3]])
