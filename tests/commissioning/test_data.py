"""Data segments: file round trip, digest, held-out split."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.commissioning.data import Segment, data_digest, load_segments, save_segments, split_holdout


def _seg(n, at_rest=False, t0=0.0):
    rng = np.random.default_rng(n)
    return Segment(t_s=t0 + np.arange(n + 1) * 200.0, readings_c=rng.normal(20, 1, (n + 1, 14)),
                   duties=rng.uniform(0, 1, (n, 20)), phase=("excitation",) * n, at_rest=at_rest)


def test_round_trip_and_digest(tmp_path):
    segs = [_seg(30, at_rest=True), _seg(12, t0=9000.0)]
    segs[0].readings_c[3, 7] = np.nan
    p = save_segments(tmp_path / "d.npz", segs)
    back = load_segments(p)
    assert [s.at_rest for s in back] == [True, False]
    for a, b in zip(segs, back, strict=True):
        np.testing.assert_array_equal(a.readings_c, b.readings_c)
        np.testing.assert_array_equal(a.duties, b.duties)
        assert a.phase == b.phase
    assert data_digest(back) == data_digest(segs)
    segs[1].duties[0, 0] += 1e-9
    assert data_digest(segs) != data_digest(back)


def test_load_refuses_other_files(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="x.npz"):
        load_segments(tmp_path / "x.npz")


def test_holdout_is_the_end_of_the_run():
    segs = [_seg(60, at_rest=True), _seg(20, t0=20000.0)]
    train, held = split_holdout(segs, 0.25, min_samples=5)
    assert sum(s.n_samples for s in held) == 20
    assert held[0].t_s[0] == 20000.0 and train[0].n_samples == 60 and train[0].at_rest
    train, held = split_holdout([_seg(80, at_rest=True)], 0.25, min_samples=5)
    assert train[0].n_samples == 60 and held[0].n_samples == 20
    assert not held[0].at_rest and train[0].at_rest
    np.testing.assert_array_equal(held[0].readings_c[0], train[0].readings_c[-1])
