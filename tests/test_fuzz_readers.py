"""Malformed content thrown at every reader. Garbage: only our own errors may come out (never a traceback).
Tables built cell by cell: the reader either refuses with our error, or returns exactly what the cells say;
an oracle written from the format's meaning (not from the reader) decides which, so a reader that silently
accepts a bad cell, or reads a good one wrongly, fails."""

import json
import math
import string
from pathlib import Path

import numpy as np

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.geometry import calibration_io
from core import tables
from core.capture.camera import read_timestamps
from core.errors import AnkleCamError
from core.geometry.rig import load_rig, rig_from_dict
from core.analysis.video_analysis import MARKER_LOG_COLUMNS, read_marker_log

FUZZ = settings(max_examples=80, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])

csv_text = st.text(alphabet=string.printable + "éß\x00", max_size=400)
csv_like = st.lists(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                                       st.integers(-5, 5).map(str), st.text(max_size=5), st.just("")),
                             min_size=0, max_size=7), max_size=12).map(
    lambda rows: "\n".join(",".join(r) for r in rows))
json_values = st.recursive(st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.text(max_size=8)),
                           lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner,
                                                                                        max_size=5), max_leaves=30)


def _only_our_errors(fn, *args, **kw):
    """For garbage without a structure to check a parse against: a refusal must be ours."""
    try:
        fn(*args, **kw)
    except AnkleCamError:
        pass


@FUZZ
@given(text=st.one_of(csv_text, csv_like))
@pytest.mark.slow
def test_table_readers(tmp_path, text):
    path = tmp_path / "f.csv"
    path.write_text(text, encoding="utf-8", errors="surrogateescape")
    for reader in (tables.read_angle_record, tables.read_calibration_points, tables.read_image_points,
                   read_timestamps, calibration_io.read_dlt_csv, read_marker_log):
        _only_our_errors(reader, path)


# ---- tables built cell by cell, against an oracle ------------------------------------------------------------

cell = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-3, 40).map(str),
                 st.sampled_from(["", " ", "nan", "NA", "2.5", "-1", "1e30", " 7 ", "1e400", "0x10"]),
                 st.text(alphabet=string.ascii_letters, min_size=1, max_size=4))
finite = st.floats(allow_nan=False, allow_infinity=False, width=32).map(repr)
VALID = {  # a good cell of each kind for row i (times and indices increase, ids are unique)
    "time": lambda i: st.just(f"{1000 + i / 30:.6f}"),
    "index": lambda i: st.just(str(2 * i)),
    "number": lambda i: finite,
    "value": lambda i: st.one_of(finite, st.sampled_from(["", "nan", "NA"])),
    "count": lambda i: st.integers(0, 9).map(str),
    "id": lambda i: st.just(f"p{i}"),
}


@st.composite
def table(draw, kinds: list[str]):
    """Rows of cells, mostly good, with one cell in eight anything at all and now and then a short row."""
    rows = []
    for i in range(draw(st.integers(0, 8))):
        row = [draw(cell) if draw(st.integers(0, 7)) == 0 else draw(VALID[kind](i)) for kind in kinds]
        if draw(st.integers(0, 9)) == 0:
            row = row[: draw(st.integers(1, len(row)))]
        rows.append(row)
    return rows


def _number(text: str) -> float | None:
    """The cell as a number, or None when it is none (empty, missing or not a number)."""
    text = text.strip()
    if text == "" or text.lower() in ("nan", "na"):
        return None
    try:
        return float(text)
    except ValueError:
        return None


def _missing(text: str) -> bool:
    return text.strip() == "" or text.strip().lower() in ("nan", "na")


def _finite(text: str) -> bool:
    v = _number(text)
    return v is not None and math.isfinite(v)


def _whole(text: str) -> bool:
    """A frame index or a count: a non-negative whole number, written as one."""
    t = text.strip()
    return t.isdigit() and int(t) < 2 ** 62


# The headed tables skip blank lines (a line of only commas is a row of empty cells); the timestamp sidecar skips
# rows whose cells are all blank.
def _padded(rows, width):
    return [(r + [""] * width)[:width] for r in rows]


def _write(tmp_path, header: list[str], rows) -> Path:
    path = tmp_path / "t.csv"
    path.write_text("\n".join(",".join(r) for r in [header] + rows) + "\n", encoding="utf-8")
    return path


def _refused(reader, path) -> None:
    with pytest.raises(AnkleCamError):
        reader(path)


def _increasing(values) -> bool:
    return all(b > a for a, b in zip(values, values[1:]))


@FUZZ
@given(data=st.data(), omega=st.booleans())
def test_angle_records_are_read_exactly_or_refused(tmp_path, data, omega):
    header = ["t_s", "theta_rad"] + (["omega_rad_s"] if omega else [])
    rows = data.draw(table(["time"] + ["value"] * (len(header) - 1)))
    path = _write(tmp_path, header, rows)
    cells = _padded([r for r in rows if ",".join(r).strip()], len(header))
    good = (bool(cells) and all(_finite(r[0]) for r in cells)
            and all(_finite(c) or _missing(c) for r in cells for c in r[1:])
            and _increasing([float(r[0]) for r in cells]))
    if not good:
        return _refused(tables.read_angle_record, path)
    t, y, has_omega = tables.read_angle_record(path)
    assert has_omega == omega
    np.testing.assert_array_equal(t, [float(r[0]) for r in cells])
    expected = [[float(c) if _finite(c) else np.nan for c in r[1:]] for r in cells]
    np.testing.assert_array_equal(y, np.array(expected).reshape(len(cells), len(header) - 1))


@FUZZ
@given(rows=table(["id", "number", "number", "number", "number", "number"]))
def test_calibration_points_are_read_exactly_or_refused(tmp_path, rows):
    path = _write(tmp_path, ["point", "X", "Y", "Z", "x", "y"], rows)
    cells = _padded([r for r in rows if ",".join(r).strip()], 6)
    names = [r[0].strip() for r in cells]
    good = (bool(cells) and all(names) and len(set(names)) == len(names)
            and all(_finite(c) for r in cells for c in r[1:]))
    if not good:
        return _refused(tables.read_calibration_points, path)
    got_ids, X, x = tables.read_calibration_points(path)
    assert got_ids == names
    np.testing.assert_array_equal(np.column_stack([X, x]), [[float(c) for c in r[1:]] for r in cells])


@FUZZ
@given(rows=table(["id", "value", "value"]))
def test_image_points_are_read_exactly_or_refused(tmp_path, rows):
    path = _write(tmp_path, ["point", "x", "y"], rows)
    cells = _padded([r for r in rows if ",".join(r).strip()], 3)
    names = [r[0].strip() for r in cells]
    good = (bool(cells) and all(names) and len(set(names)) == len(names)
            and all(_finite(c) or _missing(c) for r in cells for c in r[1:]))
    if not good:
        return _refused(tables.read_image_points, path)
    got_ids, x = tables.read_image_points(path)
    assert got_ids == names
    np.testing.assert_array_equal(x, [[float(c) if _finite(c) else np.nan for c in r[1:]] for r in cells])


@FUZZ
@given(rows=table(["index", "time"]))
def test_timestamp_files_are_read_exactly_or_refused(tmp_path, rows):
    path = _write(tmp_path, ["index", "t_capture_s"], rows)
    cells = [r for r in _padded(rows, 2) if "".join(r).strip()]
    good = (bool(cells) and all(_whole(r[0]) and _finite(r[1]) for r in cells)
            and _increasing([int(r[0]) for r in cells]) and _increasing([float(r[1]) for r in cells]))
    # frames more than 1 s apart (median) are times in ms, not a webcam's
    good = good and (len(cells) < 3 or np.median(np.diff([float(r[1]) for r in cells])) <= 1.0)
    if not good:
        return _refused(read_timestamps, path)
    idx, t = read_timestamps(path)
    np.testing.assert_array_equal(idx, [int(r[0]) for r in cells])
    np.testing.assert_array_equal(t, [float(r[1]) for r in cells])


@FUZZ
@given(rows=table(["index", "time", "value", "value", "value", "value", "count"]))
def test_marker_logs_are_read_exactly_or_refused(tmp_path, rows):
    path = _write(tmp_path, MARKER_LOG_COLUMNS, rows)
    cells = _padded([r for r in rows if ",".join(r).strip()], 7)
    if len(cells) > 1 and cells[-1][6].strip() == "":
        cells = cells[:-1]  # the last row of a recording cut off mid-write is not part of it
    good = (bool(cells) and all(_whole(r[0]) and _finite(r[1]) and _whole(r[6]) for r in cells)
            and all(_finite(c) or _missing(c) for r in cells for c in r[2:6])
            and _increasing([float(r[1]) for r in cells]) and _increasing([int(r[0]) for r in cells]))
    if not good:
        return _refused(read_marker_log, path)
    track = read_marker_log(path)
    np.testing.assert_array_equal(track.index, [int(r[0]) for r in cells])
    np.testing.assert_array_equal(track.t_s, [float(r[1]) for r in cells])
    np.testing.assert_array_equal(track.candidates, [int(r[6]) for r in cells])
    np.testing.assert_array_equal(track.positions.reshape(-1, 4),
                                  [[float(c) if _finite(c) else np.nan for c in r[2:6]] for r in cells])


@FUZZ
@given(doc=json_values)
def test_calibration_json(tmp_path, doc):
    _only_our_errors(calibration_io.calibration_from_json, doc, "fuzz")
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    _only_our_errors(calibration_io.load_calibration, path)


@FUZZ
@given(doc=json_values, boards=st.lists(json_values, max_size=3))
def test_rig_files(tmp_path, doc, boards):
    _only_our_errors(rig_from_dict, doc, "fuzz")
    _only_our_errors(rig_from_dict, {"format": "anklecam-rig", "format_version": 1, "boards": boards}, "fuzz")
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    _only_our_errors(load_rig, path)


@FUZZ
@given(data=st.binary(max_size=300))
def test_binary_garbage(tmp_path, data):
    for name, reader in (("a.csv", tables.read_angle_record), ("c.json", calibration_io.load_calibration),
                         ("r.json", load_rig), ("t.csv", read_timestamps), ("m.csv", read_marker_log)):
        path = tmp_path / name
        path.write_bytes(data)
        _only_our_errors(reader, path)


@pytest.mark.parametrize("content", [b"", b"SQLite format 3\x00" + b"\x00" * 200, b"garbage" * 50])
def test_study_database_garbage(tmp_path, content):
    from core.study.store import Study
    folder = tmp_path / "s"
    folder.mkdir()
    (folder / "study.sqlite").write_bytes(content)
    try:
        Study(folder).close()
    except AnkleCamError:
        pass


# ---- hostile inputs that once crashed, hung or gave a meaningless number (issue 15) ------------------------------

def _fit(tmp_path, capsys, text: str, *extra):
    from app.cli import main
    path = tmp_path / "rec.csv"
    path.write_text(text, encoding="utf-8")
    code = main(["fit", str(path), *(extra or ("--inertia", "100"))])
    return code, capsys.readouterr().err


def _record(times, theta):
    return "t_s,theta_rad\n" + "".join(f"{float(t)!r},{float(th)!r}\n" for t, th in zip(times, theta))


@pytest.mark.parametrize("case, match", [
    ("milliseconds", "must be in seconds"),
    ("mistyped_end", "mistyped time"),
    ("gap", "a gap of"),
    ("constant", "no motion to fit"),
    ("zeros", "no motion to fit"),
])
def test_meaningless_records_are_refused_at_once(tmp_path, capsys, case, match):
    t = np.arange(0, 9, 0.1)
    theta = 0.1 * np.exp(-t / 3) * np.cos(2 * t)
    if case == "milliseconds":
        t = t * 1000
    elif case == "mistyped_end":
        t = np.append(t[:-1], 1e6)
    elif case == "gap":
        t = np.concatenate([t[:40], t[40:] + 30])
    elif case == "constant":
        theta = np.full_like(t, 0.05)
    elif case == "zeros":
        theta = np.zeros_like(t)
    code, err = _fit(tmp_path, capsys, _record(t, theta))
    assert code == 2 and match in err and err.count("\n") == 1, err


def test_an_absurd_inertia_is_refused(tmp_path, capsys):
    t = np.arange(0, 9, 0.1)
    code, err = _fit(tmp_path, capsys, _record(t, 0.1 * np.exp(-t / 3) * np.cos(2 * t)), "--inertia", "1e-300")
    assert code == 2 and "inertia" in err


@pytest.mark.parametrize("doc", ["[" * 100000 + "]" * 100000, '{"format": ' + "9" * 5000 + "}"])
def test_json_that_no_real_file_holds_is_refused(tmp_path, doc):
    path = tmp_path / "c.json"
    path.write_text(doc, encoding="utf-8")
    for reader in (calibration_io.load_calibration, load_rig):
        with pytest.raises(AnkleCamError, match="JSON|nests too deeply"):
            reader(path)


def test_a_csv_field_over_the_limit_is_refused(tmp_path):
    path = tmp_path / "big.csv"
    path.write_text("t_s,theta_rad\n0," + "1" * 200_000 + "\n", encoding="utf-8")
    with pytest.raises(AnkleCamError, match="not a CSV table"):
        tables.read_angle_record(path)
    quoted = tmp_path / "quoted.csv"
    quoted.write_text('t_s,theta_rad\n0,"0.1\n', encoding="utf-8")
    _only_our_errors(tables.read_angle_record, quoted)


def _dlt_csv(tmp_path, columns):
    path = tmp_path / "coefs.csv"
    path.write_text("\n".join(",".join(repr(float(c[i])) for c in columns) for i in range(11)) + "\n")
    return path


def test_dlt_files_that_describe_no_camera_pair_are_refused(tmp_path):
    from core.sim.virtual_lab import paper_cameras
    good = [c.as_dlt_camera().dlt for c in paper_cameras()]
    with pytest.raises(AnkleCamError, match="singular matrix"):
        calibration_io.load_calibration(_dlt_csv(tmp_path, [np.zeros(11), good[1]]))
    with pytest.raises(AnkleCamError, match="are the same camera"):
        calibration_io.load_calibration(_dlt_csv(tmp_path, [good[0], good[0]]))
    assert len(calibration_io.load_calibration(_dlt_csv(tmp_path, good)).cameras) == 2


def test_a_calibration_whose_loo_figures_are_not_numbers_loads_without_them(tmp_path):
    from core.sim.virtual_lab import paper_cameras
    cal = calibration_io.Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()],
                                     loo={"mean": 0.6, "sd": 0.3, "max": 1.7, "n": 280}, source="test")
    doc = calibration_io.calibration_to_json(cal)
    doc["loo"]["mean"] = None
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    loaded = calibration_io.load_calibration(path)
    assert loaded.loo is None and "no LOO figure" in loaded.summary()


def test_images_and_points_that_show_no_rig_are_refused(tmp_path):
    from core.geometry import dlt
    from core.geometry.rig_calibration import calibrate_from_images
    tiny = np.zeros((2, 2, 3), np.uint8)
    with pytest.raises(AnkleCamError, match="too small to show a rig"):
        calibrate_from_images([tiny, tiny], load_rig())
    X = np.random.default_rng(4).uniform(0, 1000, (20, 3))
    for x in (np.full((20, 2), 5.0), np.column_stack([np.linspace(0, 600, 20), np.full(20, 7.0)])):
        with pytest.raises(AnkleCamError, match="image points lie on one"):
            dlt.fit_dlt(X, x)
