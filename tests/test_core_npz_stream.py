"""record.npz written while the run goes on (formation.npz_stream, results.RecordStream): the same
file numpy.savez writes, byte for byte, and the same record and summary as the loop without it; the
record's start values filled in ahead of the loop (record.FillAhead) are Record.empty's."""
from __future__ import annotations

import os
import zipfile

import numpy as np
import pytest

from formation import config, reference, results, scenario, simulation
from formation.npz_stream import NpzStream
from formation.record import Record


def _arrays(l=57, m=5, seed=1):
    rng = np.random.default_rng(seed)
    rec = Record.empty(l, m)
    rec.t[:] = np.arange(l) / 30.0
    for name in ("pose_true", "pose_meas", "ref", "xi", "cmd", "zeta"):
        getattr(rec, name)[...] = rng.standard_normal(getattr(rec, name).shape)
    rec.valid[...] = rng.random((l, m)) > 0.3
    rec.xi[3, 2] = np.nan                                   # NaN payloads are bytes like any other
    return {k: getattr(rec, k) for k in results.RECORD_ARRAYS}


@pytest.mark.parametrize("steps", [[], [1], [7, 14, 15, 40, 57], list(range(1, 58))])
def test_rows_in_blocks_give_numpy_savez_bytes(tmp_path, steps):
    arrays = _arrays()
    np.savez(tmp_path / "savez.npz", **arrays)
    s = NpzStream(tmp_path / "stream.npz", arrays)
    for n in steps:
        s.write_rows(n)
    assert not (tmp_path / "stream.npz").exists()           # built under .tmp until closed
    s.close()
    assert (tmp_path / "stream.npz").read_bytes() == (tmp_path / "savez.npz").read_bytes()
    assert s.size == os.path.getsize(tmp_path / "stream.npz")
    assert not (tmp_path / "stream.npz.tmp").exists()
    with np.load(tmp_path / "stream.npz") as d:
        assert list(d.keys()) == list(arrays)
        for k, a in arrays.items():
            assert d[k].dtype == a.dtype and d[k].shape == a.shape
            np.testing.assert_array_equal(d[k], a)


def test_zip64_records_as_numpy_writes_them(tmp_path, monkeypatch):
    """Past ZIP64_LIMIT (2 GiB; lowered here so a small file crosses it) sizes and offsets move to
    zip64 extras and the zip64 end records are written: the same bytes as numpy.savez again."""
    monkeypatch.setattr(zipfile, "ZIP64_LIMIT", 1000)
    arrays = _arrays()
    np.savez(tmp_path / "savez.npz", **arrays)
    s = NpzStream(tmp_path / "stream.npz", arrays)
    s.write_rows(20)
    s.close()
    data = (tmp_path / "stream.npz").read_bytes()
    assert b"PK\x06\x06" in data                            # the zip64 end record is there
    assert data == (tmp_path / "savez.npz").read_bytes()


def test_bad_input_and_abort(tmp_path):
    with pytest.raises(ValueError, match="C-contiguous"):
        NpzStream(tmp_path / "x.npz", {"a": np.zeros((4, 3))[:, ::2]})
    with pytest.raises(ValueError, match="rows"):
        NpzStream(tmp_path / "x.npz", {"a": np.zeros(4), "b": np.zeros(5)})
    s = NpzStream(tmp_path / "x.npz", {"a": np.zeros(4)})
    s.write_rows(2)
    s.abort()
    assert not os.listdir(tmp_path)
    s = NpzStream(tmp_path / "y.npz", {"a": np.zeros(4)})
    s.close()
    with pytest.raises(ValueError, match="closed"):
        s.close()


REF_TOML = """
[experiment]
duration = 20.0
[arena]
noise_position = 0.002
noise_heading = 0.01
dropout = 0.05
[topology]
preset = "F"
[[perturbation]]
t = 4.0
robot = 2
offset = [0.0, 0.1, 0.0]
"""


def test_reference_streamed_equals_record_written_after(tmp_path, write_toml, monkeypatch):
    """`formation reference` streams record.npz during the loop (in blocks of a few frames here):
    the file is write_record's (numpy.savez) of the finished record, and the summary is the one of
    the loop run without a stream."""
    cfg = config.load(write_toml(REF_TOML))
    plain = simulation.run(scenario.build(cfg))
    monkeypatch.setattr(results, "STREAM_BLOCK_FRAMES", 37)    # many blocks, a short last one (600 frames)
    summary, rec = reference.run(cfg, out_dir=str(tmp_path / "stream"))
    results.write_record(str(tmp_path / "after"), plain.rec)
    streamed = (tmp_path / "stream" / "record.npz").read_bytes()
    assert streamed == (tmp_path / "after" / "record.npz").read_bytes()
    s0 = plain.summary(mode="reference")
    for key in ("P_ind", "P_form", "P_total", "per_robot", "bandwidth", "published_fraction", "lost_messages"):
        assert summary[key] == s0[key], key


def test_stream_aborted_on_failure(tmp_path, write_toml, monkeypatch):
    cfg = config.load(write_toml(REF_TOML))

    def fail(sc, progress=None, recorder=None, on_frames=None):
        for n in range(1, 200):
            on_frames(n)
        raise RuntimeError("loop failed")

    monkeypatch.setattr(simulation, "run", fail)
    with pytest.raises(RuntimeError, match="loop failed"):
        reference.run(cfg, out_dir=str(tmp_path / "out"))
    assert os.listdir(tmp_path / "out") == []             # no record.npz, no record.npz.tmp


def test_fill_ahead_gives_the_empty_record_and_waits_for_it():
    from formation.record import FillAhead
    l, m = 1003, 3
    rec = Record.unfilled(l, m)
    rec.t[:] = 1.5                                  # written before the loop: not filled
    ahead = FillAhead(rec, [n for n in results.RECORD_ARRAYS if n != "t"], block=10)
    for k in (0, 9, 10, 500, l - 1):
        ahead.wait(k)
        assert ahead.filled > k
        assert np.isnan(rec.xi[k]).all() and not rec.valid[k].any()
    ahead.wait(l)                                   # past the last frame: at once
    ahead.stop()
    empty = Record.empty(l, m)
    for name in results.RECORD_ARRAYS:
        if name != "t":
            np.testing.assert_array_equal(getattr(rec, name), getattr(empty, name))
            assert getattr(rec, name).dtype == getattr(empty, name).dtype
    assert (rec.t == 1.5).all()


def test_fill_ahead_error_reaches_the_loop():
    from formation.record import FillAhead
    rec = Record.unfilled(40, 2)
    ahead = FillAhead(rec, ["xi", "no_such_array"], block=10)
    with pytest.raises(KeyError):
        ahead.wait(5)
    ahead.stop()
