"""markers.trc as OpenSim reads it: read back by a TRC reader written here from OpenSim's description of the
format (header keys and values on lines 2-3, marker names on line 4 over three columns each, X1 Y1 Z1 ... on
line 5, a blank line, then Frame# Time X Y Z ...; a blank cell is a missing coordinate)."""

import numpy as np
import pytest

from core.analysis.trc_export import write_trc
from core.errors import InputError


def read_trc(path):
    """(header dict, marker names, frame numbers (N,), t_s (N,), xyz (N, markers, 3) with NaN where blank)."""
    lines = path.read_text(encoding="ascii").split("\n")
    first = lines[0].split("\t")
    assert first[:3] == ["PathFileType", "4", "(X/Y/Z)"]
    header = dict(zip(lines[1].split("\t"), lines[2].split("\t"), strict=True))
    names_row = lines[3].split("\t")
    assert names_row[:2] == ["Frame#", "Time"]
    names = [names_row[i] for i in range(2, len(names_row), 3)]
    assert all(c == "" for i, c in enumerate(names_row[2:]) if i % 3)  # each name over its three columns
    labels = lines[4].split("\t")
    assert labels[:2] == ["", ""]
    assert labels[2:] == [f"{a}{m + 1}" for m in range(len(names)) for a in "XYZ"]
    assert lines[5] == ""
    rows = [r.split("\t") for r in lines[6:] if r != ""]
    assert all(len(r) == 2 + 3 * len(names) for r in rows)
    frames = np.array([int(r[0]) for r in rows])
    t = np.array([float(r[1]) for r in rows])
    xyz = np.array([[float(c) if c != "" else np.nan for c in r[2:]] for r in rows]).reshape(len(rows), -1, 3)
    return header, names, frames, t, xyz


def test_trc_reads_back_as_written(tmp_path):
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.030, 0.037, 50))  # a webcam's uneven frame times, about 30 fps
    ankle = rng.normal([0.0, 0.0, 80.0], 2.0, (50, 3))
    cog = rng.normal([10.0, 5.0, 1000.0], 20.0, (50, 3))
    ankle[7] = np.nan
    cog[20:23] = np.nan
    path = write_trc(tmp_path / "markers.trc", t, ankle, cog)
    header, names, frames, t_back, xyz = read_trc(path)
    assert path.read_text(encoding="ascii").split("\n")[0].split("\t")[3] == "markers.trc"
    assert list(header) == ["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                            "OrigDataStartFrame", "OrigNumFrames"]
    assert float(header["DataRate"]) == pytest.approx(1.0 / np.median(np.diff(t)), rel=1e-5)
    assert header["CameraRate"] == header["DataRate"] == header["OrigDataRate"]
    assert (header["NumFrames"], header["OrigNumFrames"], header["NumMarkers"]) == ("50", "50", "2")
    assert header["Units"] == "mm" and header["OrigDataStartFrame"] == "1"
    assert names == ["ANKLE", "COG"]
    np.testing.assert_array_equal(frames, np.arange(1, 51))
    np.testing.assert_allclose(t_back, t, atol=1e-6)
    np.testing.assert_allclose(xyz[:, 0], ankle, atol=1e-6)  # NaN where NaN: assert_allclose holds NaN equal
    np.testing.assert_allclose(xyz[:, 1], cog, atol=1e-6)
    assert np.isnan(xyz[7, 0]).all() and np.isfinite(xyz[7, 1]).all()


def test_trc_refuses_what_it_cannot_write_and_leaves_nothing(tmp_path):
    t = np.arange(5) / 30.0
    ok = np.zeros((5, 3))
    with pytest.raises(InputError, match="at least two frames"):
        write_trc(tmp_path / "a.trc", t[:1], ok[:1], ok[:1])
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        write_trc(tmp_path / "a.trc", t, ok[:, :2], ok)
    with pytest.raises(InputError, match="finite time"):
        write_trc(tmp_path / "a.trc", np.array([0.0, np.nan, 0.1, 0.2, 0.3]), ok, ok)
    with pytest.raises(InputError, match="increase"):
        write_trc(tmp_path / "a.trc", np.zeros(5), ok, ok)
    with pytest.raises(InputError, match="TRC marker file"):
        write_trc(tmp_path / "no such folder" / "a.trc", t, ok, ok)
    assert list(tmp_path.iterdir()) == []
