"""The study as a vault (issue 15): what the database or the folder says is checked before it is used as a path,
links are never followed, nothing of the study is overwritten, and only AnkleCam studies are opened."""

import os
import sqlite3

import pytest

from core.errors import AnkleCamError, InputError
from core.geometry.calibration_io import Calibration
from core.sim.virtual_lab import paper_cameras
from core.study.report import safe_cell, write_subject_report
from core.study.store import Study


def _cal():
    return Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()],
                       loo={"mean": 0.6, "sd": 0.3, "max": 1.7, "n": 280}, source="test")


@pytest.fixture
def study_dir(tmp_path):
    folder = tmp_path / "S"
    with Study(folder) as st:
        st.add_subject("S01", 75.0, 1.75)
        cal_id = st.add_calibration(_cal())
        st.new_trial("S01", calibration_id=cal_id)
    return folder


def _sql(folder, statement, *args):
    db = sqlite3.connect(folder / "study.sqlite")
    db.execute(statement, args)
    db.commit()
    db.close()


@pytest.mark.parametrize("statement, match", [
    ("UPDATE trials SET folder='/etc'", "leads outside the study"),
    ("UPDATE trials SET folder='trials/../../escaped'", "leads outside the study"),
    ("UPDATE calibrations SET path='/etc/passwd'", "leads outside the study"),
    ("UPDATE trials SET drops='not json'", "drop counts"),
    ("UPDATE meta SET value='abc' WHERE key='schema_version'", "schema version reads 'abc'"),
    ("UPDATE trials SET accepted=5", "accepted = 5"),
])
def test_paths_and_rows_read_back_are_checked(study_dir, statement, match):
    _sql(study_dir, statement)
    with pytest.raises(InputError, match=match):
        with Study(study_dir) as st:
            st.trials()
            st.calibration(1)


def test_a_subject_id_read_back_that_could_escape_is_refused(study_dir):
    _sql(study_dir, "PRAGMA foreign_keys=OFF")
    db = sqlite3.connect(study_dir / "study.sqlite")
    db.execute("UPDATE subjects SET id='../../escaped'")
    db.execute("UPDATE trials SET subject_id='../../escaped'")
    db.commit()
    db.close()
    with Study(study_dir) as st:
        with pytest.raises(InputError, match="not a valid ID"):
            st.trials()
        with pytest.raises(InputError, match="not a valid ID"):
            st.new_trial("../../escaped", calibration_id=None)
    assert not (study_dir.parent / "escaped").exists()


def test_links_are_not_followed(study_dir, tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    lock = study_dir / "study.lock"
    lock.unlink()
    lock.symlink_to(victim)
    with pytest.raises(InputError, match="study lock .* is a symbolic link"):
        Study(study_dir, create=False)
    assert victim.read_text() == "precious"
    lock.unlink()
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (study_dir / "trials" / "S01").rename(tmp_path / "moved")
    (study_dir / "trials" / "S01").symlink_to(outside, target_is_directory=True)
    with Study(study_dir) as st:
        with pytest.raises(InputError, match="symbolic link"):
            st.new_trial("S01", calibration_id=None)
        with pytest.raises(InputError, match="symbolic link"):
            st.trials()
    assert list(outside.iterdir()) == []


def test_a_new_trial_never_reuses_a_folder(study_dir):
    first = study_dir / "trials" / "S01" / "trial-001"
    (first / "cam0.avi").write_bytes(b"the only copy of a recording")
    _sql(study_dir, "DELETE FROM trials")  # the database restored from a backup older than the trial
    with Study(study_dir) as st:
        trial = st.new_trial("S01", calibration_id=None)
    assert trial.number == 2 and trial.path.endswith("trial-002")
    assert (first / "cam0.avi").read_bytes() == b"the only copy of a recording"


@pytest.mark.parametrize("name", ["study.sqlite", "study.sqlite-wal", "study.lock", "calibrations/cal-0001.json",
                                  "trials/S01/trial-001/cam0.avi"])
def test_a_report_never_replaces_a_study_file(study_dir, name):
    target = study_dir / name
    before = target.read_bytes() if target.exists() else None
    with Study(study_dir) as st:
        with pytest.raises(InputError, match="a file of the study itself"):
            write_subject_report(st, "S01", target)
        write_subject_report(st, "S01", study_dir / "reports-S01.csv")  # beside the study's own files: fine
    if name.startswith("study.sqlite"):  # the database itself changes as it is used: it must still be the study
        with Study(study_dir) as st:
            assert [s.id for s in st.subjects()] == ["S01"] and len(st.trials()) == 1
    else:
        assert (target.read_bytes() if target.exists() else None) == before


def test_only_anklecam_studies_are_opened(tmp_path):
    empty = tmp_path / "empty"
    (empty / "calibrations").mkdir(parents=True)
    (empty / "calibrations" / "cal-0001.json").write_text("{}")  # it held a study: the database was lost
    (empty / "study.sqlite").write_bytes(b"")
    with pytest.raises(InputError, match="empty \\(0 bytes\\).*Restore it from a backup"):
        Study(empty)
    assert (empty / "study.sqlite").read_bytes() == b""
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    db = sqlite3.connect(foreign / "study.sqlite")
    db.execute("CREATE TABLE patients (name TEXT)")
    db.execute("INSERT INTO patients VALUES ('someone')")
    db.commit()
    db.close()
    for create in (True, False):
        with pytest.raises(InputError, match="not an AnkleCam study"):
            Study(foreign, create=create)
    db = sqlite3.connect(foreign / "study.sqlite")
    assert [r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")] == ["patients"]
    db.close()
    with Study(tmp_path / "new") as st:  # where asked, a study is created
        assert st.subjects() == []


@pytest.mark.parametrize("note", ["\x00=1+1", " =1+1", "\t=HYPERLINK(x)", "\uff1dcmd", "\uff0b1", "\uff0d1",
                                  "\uff20SUM(A1)", "\u3000=1", "\r\n@x", "=1"])
def test_formula_guard_covers_what_spreadsheets_skip(note):
    assert safe_cell(note).startswith("'")


@pytest.mark.parametrize("note", ["fine", "1 = 1", "k went up", "", "\u00e9t\u00e9"])
def test_plain_notes_stay_as_they_are(note):
    assert safe_cell(note) == note


def test_the_old_schema_is_migrated_with_its_states(tmp_path):
    folder = tmp_path / "old"
    with Study(folder) as st:
        st.add_subject("S01", 75.0, 1.75)
        a = st.new_trial("S01", calibration_id=None)
        b = st.new_trial("S01", calibration_id=None)
    db = sqlite3.connect(folder / "study.sqlite")
    db.execute("UPDATE trials SET state='analysed' WHERE id=?", (a.id,))
    db.execute("UPDATE trials SET state='recorded' WHERE id=?", (b.id,))
    db.execute("UPDATE meta SET value='1' WHERE key='schema_version'")
    db.execute("DELETE FROM meta WHERE key='format'")
    db.commit()
    db.close()
    with Study(folder) as st:
        states = [t.state for t in st.trials("S01")]
    # analysed -> done; recorded -> analysing, and one left analysing without a result is said as failed
    assert states == ["done", "failed"]


def test_errors_are_ours(tmp_path):
    assert issubclass(InputError, AnkleCamError)
    folder = tmp_path / "f"
    folder.mkdir()
    os.symlink(tmp_path / "nowhere.sqlite", folder / "study.sqlite")
    with pytest.raises(InputError, match="symbolic link"):
        Study(folder)
