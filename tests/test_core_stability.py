"""Stability verdicts (docs/design.md, "Stability"): continuous Hurwitz test, sampled loop with delay, CLI."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import resolved, run_formation

from formation import cli, controller, scenario, simulation, stability, topology


def gains(kp=1.0, kd=2.0, kp_c=4.0, kd_c=1.0):
    f = lambda x: np.array([x, x], dtype=float)     # noqa: E731
    return controller.Gains(f(kp), f(kd), f(kp_c), f(kd_c))


DT = 1 / 30.0
F4 = topology.preset("F", 4)


def max_real_by_modes(A, kp, kd, kp_c, kd_c):
    """Independent of the module: for each eigenvalue lam of L the loop has the modes
    s^2 + (kd + kd_c lam) s + (kp + kp_c lam) = 0 (L is diagonalisable for these graphs)."""
    lam = np.linalg.eigvals(topology.laplacian(A))
    return max(max(np.roots([1.0, kd + kd_c * l_, kp + kp_c * l_]).real) for l_ in lam)


# ------------------------------------------------------------------ continuous time
def test_directed_ring_at_paper_gains_is_slower_than_minus_one():
    v = stability.analyse(F4, gains(), DT)
    assert v["continuous"]["max_real"] == pytest.approx(-0.827, abs=1e-3)
    assert v["continuous"]["max_real"] == pytest.approx(max_real_by_modes(F4, 1, 2, 4, 1), abs=1e-9)
    assert v["continuous"]["stable"] and v["stable"]
    assert v["continuous"]["time_constant_s"] == pytest.approx(1 / 0.8272724, rel=1e-5)
    # 8 eigenvalues per axis matrix (2m x 2m), reported once each
    assert len(v["continuous"]["eigenvalues"]) == 8


def test_directed_ring_unstable_at_kp_c_16():
    v = stability.analyse(F4, gains(kp_c=16.0), DT)
    assert v["continuous"]["max_real"] == pytest.approx(0.212, abs=1e-3)
    assert v["continuous"]["max_real"] == pytest.approx(max_real_by_modes(F4, 1, 2, 16, 1), abs=1e-9)
    assert not v["continuous"]["stable"] and not v["stable"]
    assert v["continuous"]["time_constant_s"] is None


def test_critical_coupling_of_directed_ring_is_6_plus_sqrt45():
    lo, hi = 4.0, 16.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if stability.analyse(F4, gains(kp_c=mid), DT)["continuous"]["max_real"] < 0:
            lo = mid
        else:
            hi = mid
    assert lo == pytest.approx(6 + math.sqrt(45), abs=1e-9)


@pytest.mark.parametrize("A", [topology.preset(p, 4) for p in "ABCE"]
                         + [topology.generate(g, 7) for g in ("complete", "path", "ring", "star")]
                         + [topology.generate("k-nearest", 9, k=3)])
def test_undirected_graphs_at_paper_gains_have_max_real_minus_one(A):
    # L symmetric, eigenvalues lam >= 0; lam = 0 gives (s+1)^2, lam > 0 gives Re s < -1
    v = stability.analyse(A, gains(), DT)
    assert v["continuous"]["max_real"] == pytest.approx(-1.0, abs=1e-6)
    assert v["continuous"]["stable"]


def test_continuous_matrix_blocks():
    L = topology.laplacian(F4)
    M = stability.continuous_matrix(L, 1.0, 2.0, 4.0, 1.0)
    I = np.eye(4)
    np.testing.assert_array_equal(M[:4, :4], 0)
    np.testing.assert_array_equal(M[:4, 4:], I)
    np.testing.assert_array_equal(M[4:, :4], -(I + 4 * L))
    np.testing.assert_array_equal(M[4:, 4:], -(2 * I + L))


def test_per_axis_gains_the_worse_axis_decides():
    g = controller.Gains(np.array([1.0, 1.0]), np.array([2.0, 2.0]), np.array([4.0, 16.0]), np.array([1.0, 1.0]))
    v = stability.analyse(F4, g, DT)
    assert v["continuous"]["max_real"] == pytest.approx(0.212, abs=1e-3)
    assert not v["stable"]


# ------------------------------------------------------------------ discrete time
def test_discrete_radius_below_one_when_stable():
    for A in (F4, topology.preset("B", 4), topology.preset("A", 4)):
        d = stability.analyse(A, gains(), DT)["discrete"]
        assert d["stable"] and d["spectral_radius"] < 1
        assert d["delay_frames"] == 0 and d["frame_period"] == DT
        assert d["spectral_radius"] == max(d["by_axis_model"].values())


def test_discrete_radius_tends_to_continuous_rate_as_dt_shrinks():
    # rho = exp(max_real dt) + O(dt^2): log(rho)/dt -> max_real (-0.827 for the directed ring)
    rates = [math.log(stability.analyse(F4, gains(), dt)["discrete"]["spectral_radius"]) / dt
             for dt in (1e-2, 1e-3, 1e-4)]
    errs = [abs(r + 0.8272724) for r in rates]
    assert errs[2] < 3e-4 and errs[1] < errs[0] and errs[2] < errs[1]


def test_discrete_radius_above_one_for_large_delay_or_large_gains():
    B = topology.preset("B", 4)
    late = stability.analyse(B, gains(), DT, delay=60)["discrete"]
    assert late["spectral_radius"] > 1 and not late["stable"] and late["delay_frames"] == 60
    assert stability.analyse(B, gains(), DT, delay=60)["continuous"]["stable"]     # delay is discrete-only
    stiff = stability.analyse(B, gains(kp=700.0, kd=70.0), DT)
    assert stiff["continuous"]["stable"] and stiff["discrete"]["spectral_radius"] > 1.3
    assert not stiff["stable"]
    # critical_delay is the first delay with rho > 1 (checked at 10 Hz, where it is cheap)
    d = stability.critical_delay(B, gains(), 0.1)
    assert d is not None and d > 1
    assert stability.analyse(B, gains(), 0.1, d)["discrete"]["spectral_radius"] > 1
    for below in range(d):
        assert stability.analyse(B, gains(), 0.1, below)["discrete"]["spectral_radius"] < 1
    assert stability.critical_delay(B, gains(), 0.1, max_delay=d - 1) is None


@pytest.mark.parametrize("delay", [0, 1, 4, 9])
def test_reported_radius_is_that_of_discrete_matrix(delay):
    rng = np.random.default_rng(delay)
    for _ in range(5):
        A = (rng.random((5, 5)) < 0.4).astype(np.int8)
        np.fill_diagonal(A, 0)
        kp, kd, kp_c, kd_c = rng.uniform(0.2, 8.0, 4)
        v = stability.analyse(A, gains(kp, kd, kp_c, kd_c), 0.05, delay)["discrete"]
        for name, hold in (("zoh", 0.5), ("euler", 0.0)):
            T = stability.discrete_matrix(A, kp, kd, kp_c, kd_c, 0.05, delay, hold)
            assert T.shape == (10 * (delay + 1),) * 2
            assert v["by_axis_model"][name] == pytest.approx(np.max(np.abs(np.linalg.eigvals(T))), rel=1e-9)


@pytest.mark.parametrize("preset,g,delay", [
    ("F", dict(), 0),
    ("F", dict(kp=4.0, kd=4.0, kp_coupling=20.0, kd_coupling=5.0), 0),
    ("B", dict(kp_coupling=60.0), 0),          # discretely unstable (rho = 1.033): still the same model
    ("B", dict(), 3),
    ("E", dict(kp=2.0, kd=3.0), 2),
])
def test_discrete_model_is_the_linearised_sampled_loop(preset, g, delay):
    """On a straight segment (heading +x: x forward, y lateral) with tiny errors, one step of the
    recorded loop x(k+1) = (Phi - Gam K1) x(k) + Gam K2 x(k-d), Gam = (hold dt^2, dt) with hold = 0
    (forward, Euler) and 1/2 (lateral, zero-order hold), as stability.discrete_matrix builds it.
    Before frame d no neighbour data is held, so the step has no coupling at all."""
    raw = {"experiment": {"duration": 3.0}, "arena": {"wheel_speed_max": 0.0},
           "gains": g, "topology": {"preset": preset}, "communication": {"delay_frames": delay},
           "initial": [{"robot": 1, "offset": [1e-7, 2e-7, 0.0]}, {"robot": 2, "offset": [-1e-7, 5e-8, 1e-6]}]}
    sc = scenario.build(resolved(raw))
    rec = simulation.simulate(sc)
    m, n = sc.m, 2 * sc.m
    for ax, hold in ((0, 0.0), (1, 0.5)):
        G = sc.gains
        T = stability.discrete_matrix(sc.A, G.kp[ax], G.kd[ax], G.kp_c[ax], G.kd_c[ax], sc.dt, delay, hold)
        T0 = stability.discrete_matrix(np.zeros_like(sc.A), G.kp[ax], G.kd[ax], 0, 0, sc.dt, 0, hold)
        X = np.concatenate([rec.xi[:, :, ax], rec.xi[:, :, 2 + ax]], axis=1)       # (l, 2m)
        scale = np.max(np.abs(X))
        worst = 0.0
        for k in range(len(rec.t) - 1):
            if k < delay:
                pred = T0 @ X[k]
            else:
                hist = np.concatenate([X[k - s] for s in range(delay + 1)])
                pred = (T @ hist)[:n]
            worst = max(worst, float(np.max(np.abs(pred - X[k + 1]))))
        assert worst < 1e-5 * scale, (ax, worst / scale)
        assert m == 4


# ------------------------------------------------------------------ the CLI
def _stability_cli(write_toml, text, *extra):
    path = write_toml(text)
    return run_formation(["stability", "--config", path, *extra])


def test_cli_stability_json_schema_and_exit_codes(write_toml):
    p = _stability_cli(write_toml, '[topology]\npreset = "F"\n', "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["stable"] is True
    assert out["continuous"]["max_real"] == pytest.approx(-0.827, abs=1e-3)
    assert out["continuous"]["stable"] is True
    assert set(out["discrete"]) >= {"spectral_radius", "delay_frames"}
    assert 0 < out["discrete"]["spectral_radius"] < 1 and out["discrete"]["delay_frames"] == 0
    p = _stability_cli(write_toml, '[topology]\npreset = "F"\n[gains]\nkp_coupling = 16.0\n', "--json")
    assert p.returncode == 1
    out = json.loads(p.stdout)
    assert out["stable"] is False and out["continuous"]["max_real"] == pytest.approx(0.212, abs=1e-3)


def test_cli_stability_delay_in_process(write_toml, capsys):
    path = write_toml('[topology]\npreset = "B"\n[communication]\ndelay_frames = 60\n')
    assert cli.main(["stability", "--config", path, "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["discrete"]["delay_frames"] == 60 and out["discrete"]["spectral_radius"] > 1
    assert out["continuous"]["stable"] is True and out["stable"] is False
    # --delay overrides the config's delay
    assert cli.main(["stability", "--config", path, "--json", "--delay", "0"]) == 0
    assert json.loads(capsys.readouterr().out)["discrete"]["delay_frames"] == 0
    # text mode
    assert cli.main(["stability", "--config", path, "--delay", "0"]) == 0
    assert "verdict: stable" in capsys.readouterr().out
