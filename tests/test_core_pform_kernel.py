"""The compiled P_form kernel against the numpy path and against a direct formula."""
from __future__ import annotations

import numpy as np
import pytest

from formation import indicators

pytest.importorskip("numba")


def _case(m, l, rigid, seed=0):
    rng = np.random.default_rng(seed)
    ref = np.zeros((l, m, 2))
    ref[:, :, 0] = np.arange(m) * 0.1
    ref += np.linspace(0.0, 1.0, l)[:, None, None]
    if not rigid:                                   # a formation that breathes: distances change per frame
        ref[:, :, 1] += np.sin(np.linspace(0, 3, l))[:, None] * np.arange(m)[None, :] * 0.01
    meas = ref + rng.normal(0.0, 1e-3, (l, m, 2))
    return ref, meas


def _direct(ref, meas):
    i, j = np.triu_indices(ref.shape[1], k=1)
    dr = np.linalg.norm(ref[:, i] - ref[:, j], axis=2)
    dz = np.linalg.norm(meas[:, i] - meas[:, j], axis=2)
    per = np.sqrt(np.mean((dr - dz) ** 2, axis=0))
    return per.sum(), per


@pytest.mark.parametrize("m", [2, 3, 8, 9, 31])
@pytest.mark.parametrize("rigid", [True, False])
def test_kernel_equals_numpy_and_direct(m, rigid):
    ref, meas = _case(m, 257, rigid, seed=m)
    P_np, per_np = indicators.p_form(ref, meas, kernel=False)
    P_k, per_k = indicators.p_form(ref, meas, kernel=True)
    P_d, per_d = _direct(ref, meas)
    np.testing.assert_allclose(per_k, per_d, rtol=1e-12)
    np.testing.assert_allclose(per_k, per_np, rtol=1e-12)
    assert P_k == pytest.approx(P_np, rel=1e-13)


def test_kernel_propagates_nan_like_numpy():
    ref, meas = _case(5, 40, True)
    meas[7, 2, 0] = np.nan                      # robot 3 missing in frame 7
    per_np = indicators.p_form(ref, meas, kernel=False)[1]
    per_k = indicators.p_form(ref, meas, kernel=True)[1]
    assert np.array_equal(np.isnan(per_np), np.isnan(per_k))
    assert np.isnan(per_k).sum() == 4           # the four pairs with robot 3
    ok = ~np.isnan(per_np)
    np.testing.assert_allclose(per_k[ok], per_np[ok], rtol=1e-12)


def test_large_work_picks_the_kernel(monkeypatch):
    calls = []
    from formation import pform_kernel
    real = pform_kernel.sum_squared_deltas
    monkeypatch.setattr(pform_kernel, "sum_squared_deltas", lambda *a: calls.append(1) or real(*a))
    monkeypatch.setattr(indicators, "KERNEL_MIN_WORK", 1000)
    ref, meas = _case(10, 30, True)                # 45 pairs x 30 frames = 1350 >= 1000
    indicators.p_form(ref, meas)
    assert calls == [1]
    ref, meas = _case(4, 30, True)                 # 6 x 30 = 180 < 1000: numpy
    indicators.p_form(ref, meas)
    assert calls == [1]
