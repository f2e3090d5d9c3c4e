"""Pairing two unsynchronised streams by timestamp."""

import numpy as np
import pytest

from core.errors import InputError
from core.capture.sync import LivePairer, pair_streams, stream_stats


def test_pairs_two_offset_streams():
    t0 = 10.0 + np.arange(90) / 30.0
    t1 = 10.011 + np.arange(90) / 30.0
    p = pair_streams(t0, t1)
    assert len(p.pairs) == 90 and p.unpaired == (0, 0)
    assert np.allclose(p.skew_s, 0.011)
    assert p.as_dict()["skew_median_s"] == pytest.approx(0.011)


def test_drops_are_counted_and_left_unpaired():
    rng = np.random.default_rng(0)
    t0 = np.arange(300) / 30.0 + rng.normal(0, 0.001, 300)
    t1 = np.arange(300) / 30.0 + 0.005
    keep = np.ones(300, bool)
    keep[[50, 51, 200]] = False
    p = pair_streams(t0, t1[keep])
    assert p.streams[1].drops == 3 and p.streams[0].drops == 0
    assert len(p.pairs) == 297 and p.unpaired == (3, 0)
    assert p.streams[0].fps == pytest.approx(30.0, rel=0.01)


def test_skew_limit():
    p = pair_streams(np.arange(10) / 30.0, np.arange(10) / 30.0 + 0.02, max_skew_s=0.01)
    assert len(p.pairs) == 0 and p.unpaired == (10, 10)


def test_bad_timestamps_are_refused():
    with pytest.raises(InputError, match="increasing"):
        pair_streams([0.0, 0.1, 0.05], [0.0, 0.1, 0.2])
    with pytest.raises(InputError, match="finite"):
        pair_streams([0.0, np.nan], [0.0, 0.1])


def test_stream_stats_index_gaps():
    s = stream_stats(np.arange(5) / 30.0, index=np.array([0, 1, 2, 5, 6]))
    assert s.drops == 2


def test_live_pairer_matches_the_offline_pairing():
    rng = np.random.default_rng(1)
    t0 = np.arange(100) / 30.0 + rng.normal(0, 0.001, 100)
    t1 = np.arange(100) / 30.0 + 0.012 + rng.normal(0, 0.001, 100)
    t1 = np.delete(t1, [10, 40])
    live = LivePairer(max_skew_s=1 / 60)
    got = []
    events = sorted([(t, 0, i) for i, t in enumerate(t0)] + [(t, 1, i) for i, t in enumerate(t1)])
    for t, cam, i in events:
        got.extend(live.push(cam, i, t))
    offline = pair_streams(t0, t1)
    assert got == [tuple(p) for p in offline.pairs.tolist()]
    assert live.unpaired == list(offline.unpaired)


def test_real_frame_rates_and_the_drift_between_two_cameras_are_measured():
    rng = np.random.default_rng(2)
    n = 1800  # a minute at 30 fps
    t0 = 5.0 + np.arange(n) / 30.0 + rng.normal(0, 0.002, n)
    t1 = 5.01 + np.arange(n) / (30.0 * (1 + 1e-4)) + rng.normal(0, 0.002, n)  # 100 ppm faster
    keep = np.ones(n, bool)
    keep[[100, 101, 900]] = False  # three frames lost by camera 1: counted, not taken for a slower rate
    p = pair_streams(t0, t1[keep], index0=np.arange(n), index1=np.arange(n)[keep])
    assert p.streams[0].real_fps == pytest.approx(30.0, rel=1e-5)
    assert p.streams[1].real_fps == pytest.approx(30.003, rel=1e-5)
    assert p.drift_ms_per_min == pytest.approx(6.0, abs=1.2)  # 2 ms of jitter: about 0.35 ms/min of SE
    assert p.as_dict()["drift_ms_per_min"] == p.drift_ms_per_min
    # without frame numbers the lost frames are found from the gaps
    q = pair_streams(t0, t1[keep])
    assert q.streams[1].real_fps == pytest.approx(30.003, rel=1e-5)
