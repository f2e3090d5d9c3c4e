"""Malformed content thrown at every reader: only our own errors may come out (never a traceback)."""

import json
import string

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.geometry import calibration_io
from core import tables
from core.capture.camera import read_timestamps
from core.errors import AnkleCamError
from core.geometry.rig import load_rig, rig_from_dict
from core.analysis.video_analysis import read_marker_log

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

csv_text = st.text(alphabet=string.printable + "éß\x00", max_size=400)
csv_like = st.lists(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                                       st.integers(-5, 5).map(str), st.text(max_size=5), st.just("")),
                             min_size=0, max_size=7), max_size=12).map(
    lambda rows: "\n".join(",".join(r) for r in rows))
json_values = st.recursive(st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.text(max_size=8)),
                           lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner,
                                                                                        max_size=5), max_leaves=30)


def _only_our_errors(fn, *args, **kw):
    try:
        fn(*args, **kw)
    except AnkleCamError:
        pass


@FUZZ
@given(text=st.one_of(csv_text, csv_like))
def test_table_readers(tmp_path, text):
    path = tmp_path / "f.csv"
    path.write_text(text, encoding="utf-8", errors="surrogateescape")
    for reader in (tables.read_angle_record, tables.read_calibration_points, tables.read_image_points,
                   read_timestamps, calibration_io.read_dlt_csv, read_marker_log):
        _only_our_errors(reader, path)


@FUZZ
@given(header=st.sampled_from(["t_s,theta_rad", "t_s,theta_rad,omega_rad_s", "point,X,Y,Z,x,y", "point,x,y",
                               "index,t_capture_s", "index,t_capture_s,ankle_x,ankle_y,cog_x,cog_y,candidates"]),
       body=csv_like)
def test_table_readers_with_a_valid_header(tmp_path, header, body):
    path = tmp_path / "g.csv"
    path.write_text(header + "\n" + body, encoding="utf-8")
    for reader in (tables.read_angle_record, tables.read_calibration_points, tables.read_image_points,
                   read_timestamps, read_marker_log):
        _only_our_errors(reader, path)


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
