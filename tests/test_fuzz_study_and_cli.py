"""Hypothesis against the study database's rows and the CLI's arguments (issue 15). A value of any type in any
column of a real study (SQLite stores whatever it is given), then everything that reads a study: only our own
errors may come out, nothing is written outside the study, and what is not damaged reads back as stored.
Argument lists built from each command's own options with hostile values and files: exit 0 or our one-line
error (exit 2), never a traceback or an "unexpected error"."""

import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.cli import main
from core.errors import AnkleCamError
from core.geometry.calibration_io import Calibration
from core.sim.virtual_lab import paper_cameras
from core.study.report import subject_report
from core.study.store import Study
from core.study.trials import TrialService

FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])

COLUMNS = {
    "subjects": ["id", "mass_kg", "height_m", "notes", "created_utc"],
    "calibrations": ["created_utc", "source", "loo_mean_mm", "path"],
    "trials": ["subject_id", "number", "state", "folder", "calibration_id", "started_utc", "frames", "drops",
               "simulated", "accepted", "note", "reason"],
    "results": ["created_utc", "calibration_id", "method", "current", "k", "k_se", "k_s", "b", "zeta", "frames",
                "error", "summary"],
    "meta": ["value"],
}
hostile = st.one_of(
    st.none(), st.booleans(), st.integers(-2 ** 63, 2 ** 63 - 1), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=30), st.binary(max_size=30),
    st.sampled_from(["../outside", "../../outside", "trials/../../outside", "../../escaped", "/etc/passwd", "trials/S01/../../../x", "..", "", " ", "S01/../..",
                     "done", "recording", "analysing", "interrupted", "{\"k\": 1}", "[1, -2]", "[]", "null",
                     "{", "1e999", "nan", "2", "-1", "S01", "calibrations/cal-0001.json", "trials/S01/trial-001"]))


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """A study with a subject, a calibration, a finished trial with a result and an interrupted one."""
    folder = tmp_path_factory.mktemp("template") / "S"
    with Study(folder) as study:
        study.add_subject("S01", 75.0, 1.75, "notes")
        cal_id = study.add_calibration(Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()],
                                                   loo={"mean": 0.6, "sd": 0.3, "max": 1.7, "n": 28}))
        trial = study.new_trial("S01", calibration_id=cal_id)
        study.set_trial_state(trial.id, "analysing", frames=450, drops=[0, 1])
        study.add_result(trial.id, {"k": 1000.0, "k_se": 5.0, "k_s": 264.0, "k_s_se": 5.0, "b": 112.0,
                                       "b_se": 2.0, "h_m": 1.0, "zeta": 0.4, "frames": 450, "frames_missing": 0,
                                       "sway_direction_xy": [1.0, 0.0]}, calibration_id=cal_id)
        study.set_trial_state(trial.id, "done")
        study.new_trial("S01", calibration_id=cal_id)
    return folder


def _everything_that_reads(folder: Path) -> dict:
    with Study(folder) as study:
        subjects = study.subjects()
        trials = study.trials()
        for t in trials:
            study.trial(t.id)
            study.results_history(t.id)
        study.latest_calibration()
        study.latest_sway_direction()
        for s in subjects:
            subject_report(study, s.id)
        TrialService(study).stored_requests()
        seen = {"subjects": [s.id for s in subjects], "trials": len(trials)}
        # and what writes where the database says: a new trial's folder, an import undone (its folder deleted)
        study.new_trial("S01", calibration_id=None)
        study.discard_import(trials[-1].id)
        return seen


@FUZZ
@given(table_column=st.sampled_from([(t, c) for t, cols in COLUMNS.items() for c in cols]), value=hostile)
@pytest.mark.slow
def test_a_study_row_holding_anything(tmp_path, template, table_column, value):
    table, column = table_column
    work = tmp_path / "w"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    folder = work / "S"
    shutil.copytree(template, folder)
    db = sqlite3.connect(folder / "study.sqlite")
    db.execute("PRAGMA foreign_keys=OFF")
    where = " WHERE key='schema_version'" if table == "meta" else ""
    try:
        db.execute(f"UPDATE {table} SET {column}=?{where}", (value,))
        db.commit()
    except sqlite3.IntegrityError:  # a constraint (NOT NULL, UNIQUE) refuses it: SQLite keeps the study whole
        pass
    finally:
        db.close()
    (work / "outside").mkdir()
    (work / "outside" / "keep.txt").write_text("not the study's")
    before = sorted(str(p.relative_to(work)) for p in work.rglob("*") if "S" != p.relative_to(work).parts[0])
    try:
        seen = _everything_that_reads(folder)
    except AnkleCamError:
        seen = None
    after = sorted(str(p.relative_to(work)) for p in work.rglob("*") if "S" != p.relative_to(work).parts[0])
    assert after == before, "something outside the study was written or deleted"
    untouched = (table, column) not in {("subjects", "id"), ("trials", "subject_id"), ("meta", "value")}
    if seen is not None and untouched:  # what the hostile value did not touch reads back as stored
        assert seen == {"subjects": ["S01"], "trials": 2}


# ---- the CLI's argument paths --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Files an argument can name: good ones of every kind the CLI takes (so arguments get past the parser
    into the readers and the science), garbage, a folder, a device, a missing path."""
    from core.capture.camera import Frame, VideoRecorder
    from core.geometry.calibration_io import save_calibration

    root = tmp_path_factory.mktemp("files")
    t = np.arange(0, 6, 0.05)
    (root / "record.csv").write_text("t_s,theta_rad\n" + "".join(
        f"{ti:.3f},{0.05 * np.exp(-0.5 * ti) * np.cos(3 * ti):.6f}\n" for ti in t))
    cams = paper_cameras()
    rng = np.random.default_rng(3)
    X = rng.uniform([-400, -400, 0], [400, 400, 1600], (20, 3))
    for k, cam in enumerate(cams):
        x = cam.project(X)
        (root / f"cal{k}.csv").write_text("point,X,Y,Z,x,y\n" + "".join(
            f"p{i},{a:.2f},{b:.2f},{c:.2f},{u:.3f},{v:.3f}\n" for i, ((a, b, c), (u, v)) in enumerate(zip(X, x))))
        (root / f"img{k}.csv").write_text("point,x,y\n" + "".join(
            f"p{i},{u:.3f},{v:.3f}\n" for i, (u, v) in enumerate(x[:3])))
        rec = VideoRecorder(root / f"cam{k}.avi")
        for i in range(20):
            rec.write(Frame(k, i, 10 + i / 30, np.full((480, 640, 3), 90, np.uint8)))
        rec.close()
    save_calibration(Calibration(cameras=[c.as_dlt_camera() for c in cams]), root / "cal.json")
    import cv2
    cv2.imwrite(str(root / "image.png"), np.full((480, 640, 3), 90, np.uint8))
    (root / "garbage.csv").write_bytes(bytes(range(256)) * 4)
    (root / "empty.csv").write_text("")
    (root / "folder").mkdir()
    with Study(root / "study") as study:
        study.add_subject("S01", 75.0, 1.75)
    return root


FILES = ["record.csv", "cal0.csv", "cal1.csv", "img0.csv", "img1.csv", "cam0.avi", "cam1.avi", "cal.json",
         "image.png", "garbage.csv", "empty.csv", "folder", "study", "missing", "study/study.sqlite"]
WORDS = ["", "-1", "0", "nan", "inf", "1e400", "75", "1.75", "S01", "../x", "0,0,0,0,0,0", "35,85,80,255,60,255",
         "a,b", "-", "\x00", "/dev/null", "top-left", "bottom-left", "paper", "best", "theta", "theta+omega", "2"]


def _value(files: Path, out: Path):
    return st.one_of(st.sampled_from(FILES).map(lambda name: str(files / name)), st.sampled_from(WORDS),
                     st.sampled_from(["out.json", "outdir", "study/study.sqlite", "x/y/z.csv"]).map(
                         lambda name: str(out / name)), st.text(max_size=6))


# command: [(option or None for a positional, how many values, required)]
COMMANDS = {
    "calibrate": [("--points", 2, True), ("--out", 1, False), ("--dlt-csv", 1, False), ("--distortion", 0, False),
                  ("--image-origin", 1, False), ("--image-height", 1, False)],
    "triangulate": [("--calibration", 1, True), ("--points2d", 2, True), ("--image-origin", 1, False)],
    "fit": [(None, 1, True), ("--inertia", 1, False), ("--mass", 1, False), ("--h-m", 1, False),
            ("--measure", 1, False), ("--method", 1, False)],
    "markers": [(None, 1, True), ("--hsv", 1, False)],
    "report": [("--study", 1, True), ("--subject", 1, True), ("--out", 1, True), ("--pdf", 1, False)],
    "subject": [(None, 1, True), ("--study", 1, True), ("--id", 1, False), ("--mass-kg", 1, False),
                ("--height-m", 1, False), ("--notes", 1, False)],
    "reanalyze": [("--study", 1, True), ("--calibration", 1, False), ("--jobs", 1, False)],
    "boards": [("--out", 1, True), ("--rig", 1, False)],
    "analyze": [("--calibration", 1, True), ("--video", 2, True), ("--mass", 1, False), ("--hsv", 1, False),
                ("--study", 1, False), ("--subject", 1, False), ("--out", 1, False)],
}


# the right kind of value for each argument (file names in `files`, "OUT/" in the output folder), so most lists
# get past the parser into the readers and the science before a hostile value meets them
GOOD = {
    ("calibrate", "--points"): ["cal0.csv", "cal1.csv"], ("calibrate", "--out"): ["OUT/cal.json"],
    ("calibrate", "--dlt-csv"): ["OUT/dlt.csv"], ("calibrate", "--image-origin"): ["bottom-left"],
    ("calibrate", "--image-height"): ["480"],
    ("triangulate", "--calibration"): ["cal.json"], ("triangulate", "--points2d"): ["img0.csv", "img1.csv"],
    ("triangulate", "--image-origin"): ["top-left"],
    ("fit", None): ["record.csv"], ("fit", "--inertia"): ["100"], ("fit", "--mass"): ["75"],
    ("fit", "--h-m"): ["1.0"], ("fit", "--measure"): ["theta"], ("fit", "--method"): ["paper"],
    ("markers", None): ["image.png"], ("markers", "--hsv"): ["35,85,80,255,60,255"],
    ("report", "--study"): ["study"], ("report", "--subject"): ["S01"], ("report", "--out"): ["OUT/report.csv"],
    ("report", "--pdf"): ["OUT/report.pdf"], ("subject", None): ["list"], ("subject", "--study"): ["study"],
    ("subject", "--id"): ["S01"], ("subject", "--mass-kg"): ["70"], ("subject", "--height-m"): ["1.7"],
    ("reanalyze", "--study"): ["study"], ("reanalyze", "--calibration"): ["cal.json"], ("reanalyze", "--jobs"): ["1"],
    ("boards", "--out"): ["OUT/boards"], ("boards", "--rig"): ["missing"],
    ("analyze", "--calibration"): ["cal.json"], ("analyze", "--video"): ["cam0.avi", "cam1.avi"],
    ("analyze", "--mass"): ["75"], ("analyze", "--hsv"): ["35,85,80,255,60,255"], ("analyze", "--study"): ["study"],
    ("analyze", "--subject"): ["S01"], ("analyze", "--out"): ["OUT/trial"],
}


def _good(name: str, files: Path, out: Path) -> str:
    if name.startswith("OUT/"):
        return str(out / name[4:])
    return str(files / name) if (files / name).exists() or name == "missing" else name


@st.composite
def argv(draw, files: Path, out: Path):
    """A command with its required arguments and some optional ones; each value is the right kind two times in
    three, else anything from another file to garbage; now and then a value is left out, so the parser's own
    refusals are in the mix."""
    command = draw(st.sampled_from(sorted(COMMANDS)))
    args = [command]
    for option, count, required in COMMANDS[command]:
        if not required and not draw(st.booleans()):
            continue
        good = GOOD.get((command, option), [])
        values = [(_good(good[i], files, out) if i < len(good) and draw(st.integers(0, 2)) else
                   draw(_value(files, out))) for i in range(count)]
        if count and draw(st.integers(0, 15)) == 0:
            values = values[:-1]
        if option is None:
            args += values
        elif count == 0:
            args.append(option)
        else:
            for v in values:
                args += [option, v]
    if draw(st.booleans()):
        args.append("--json")
    return args


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
@pytest.mark.slow
def test_any_argument_list_ends_in_a_result_or_our_one_line_error(files, tmp_path, capsys, data, monkeypatch):
    monkeypatch.chdir(tmp_path)  # anything written by default goes here, not into the repository
    arguments = data.draw(argv(files, tmp_path))
    code = main(arguments)
    out, err = capsys.readouterr()
    assert code in (0, 2), (arguments, code, err)
    assert "unexpected error" not in err and "Traceback" not in err, (arguments, err)
    if code == 2:
        assert err.startswith("anklecam: error: ") and err.count("\n") <= 2, (arguments, err)
