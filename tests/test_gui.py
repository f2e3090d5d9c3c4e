"""The desktop app on the virtual lab, driven as a user would: calibrate through the wizard, add a subject,
record a trial, get a result within tolerance of the truth, export the report; nothing left running.
Screenshots of each main screen go to a temporary folder; `make screenshots` writes them into docs/screenshots/
on purpose (looked at when the GUI changes), so a test run never rewrites tracked files."""

import csv
import os
import re
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6")

from PySide6.QtCore import Qt  # noqa: E402
from PySide6.QtGui import QTextDocument  # noqa: E402
from PySide6.QtWidgets import QFileDialog, QWizard  # noqa: E402

from app.main_window import MainWindow  # noqa: E402
from core.study.formatting import trial_figures  # noqa: E402
from core.study.records import result_from_summary  # noqa: E402
from core.sim.lab import DEFAULT_TIMING, VirtualLab  # noqa: E402
from core.sim.lab_process import ProcessLabCamera  # noqa: E402
from core.study.session import State  # noqa: E402
from core.study.store import Study  # noqa: E402

SHOTS = Path(os.environ.get("ANKLECAM_SCREENSHOTS") or Path(tempfile.gettempdir()) / "anklecam-screenshots")

# alone, not beside other tests: the virtual cameras render at a lower priority than the app (as a webcam
# costs the host nothing), so a busy neighbour starves them and the app waits for frames that do not come
pytestmark = [pytest.mark.slow, pytest.mark.alone]
# The virtual cameras at 15 fps: two renderers at 30 fps beside the app overload a busy 2-core machine and their
# missed exposures would fail the trials for a reason that is the simulator's, not the app's. The 30 fps load
# is measured by benchmarks/soak_live.py.
GUI_TEST_TIMING = tuple(replace(t, fps=15.0) for t in DEFAULT_TIMING)
TARGET_WORDS = ("needed", "push", "let go", "far enough")  # what the release guidance said; the hold reading does not


def _true_calibration(lab, **kw):
    """The virtual lab's own cameras as a calibration: for tests of the app around a calibration, not of the
    calibration (which test_rig_calibration and the whole flow's wizard measure), saving its 13 s fit."""
    from core.geometry.calibration_io import Calibration
    return Calibration(cameras=[c.as_dlt_camera() for c in lab.cameras],
                       loo={"mean": 0.5, "sd": 0.1, "max": 1.0, "n": 10}, **kw)


class SteppedClock:
    """The trial service's clock in a test: monotonic time, moved forward at once when the test says (a
    recording's seconds pass without waiting for them)."""

    def __init__(self):
        self.offset_s = 0.0

    def __call__(self) -> float:
        return time.monotonic() + self.offset_s

    def advance(self, s: float) -> None:
        self.offset_s += s


def _wait_for_frames(qtbot, window, n, timeout=30000):
    """Until each camera has delivered n more frames: the frames' events, not a fixed wait."""
    qtbot.waitUntil(window.rig.ready, timeout=timeout)
    start = [f[0].index for f in window.rig.newest]
    qtbot.waitUntil(lambda: all(f[0].index >= i + n for f, i in zip(window.rig.newest, start)), timeout=timeout)


def _recorded_frames(window) -> int:
    """Frames each camera's recorder has written so far in the trial recording (the fewest)."""
    sinks = window.service.sinks
    return min((s.recorder.frames_written for s in sinks), default=0)


def _click_tab(qtbot, tabs, title):
    bar = tabs.tabBar()
    index = next(i for i in range(tabs.count()) if tabs.tabText(i) == title)
    qtbot.mouseClick(bar, Qt.LeftButton, pos=bar.tabRect(index).center())
    assert tabs.currentIndex() == index


def _click_row(qtbot, table, row):
    rect = table.visualItemRect(table.item(row, 0))
    qtbot.mouseClick(table.viewport(), Qt.LeftButton, pos=rect.center())
    assert table.currentRow() == row


def _shot(widget, name):
    """widget as it is on screen once the layout has taken in what just changed (its posted events handled)."""
    from PySide6.QtWidgets import QApplication

    for _ in range(3):  # a relayout posts the resizes of the widgets it moves
        QApplication.processEvents()
    SHOTS.mkdir(parents=True, exist_ok=True)
    widget.grab().save(str(SHOTS / f"{name}.png"))


def _add_subject(qtbot, window, subject_id, mass_kg, height_m):
    """Add subject..., typed into the dialog and OK clicked, as a clinician does."""
    qtbot.mouseClick(window.subject_button, Qt.LeftButton)
    qtbot.waitUntil(window.trial.subject_dialog.isVisible, timeout=3000)
    qtbot.keyClicks(window.trial.subject_dialog.id_edit, subject_id)
    qtbot.keyClicks(window.trial.subject_dialog.mass, mass_kg)
    qtbot.keyClicks(window.trial.subject_dialog.height, height_m)
    qtbot.mouseClick(window.trial.subject_dialog.ok_button, Qt.LeftButton)
    assert window.trial.subject_combo.currentText() == subject_id, window.trial.subject_dialog.error.text()


@pytest.fixture
def app_window(qtbot, tmp_path, no_thread_left):
    study = Study(tmp_path / "study with spaces")
    lab = VirtualLab(seed=5, timing=GUI_TEST_TIMING)
    window = MainWindow([ProcessLabCamera(lab, k) for k in range(2)], study, lab=lab,
                        auto_stop_s=13.0)
    qtbot.addWidget(window)
    window.resize(1500, 950)
    window.show()
    yield window, study, lab
    window.shutdown()
    study.close()


def test_whole_flow_on_the_virtual_lab(app_window, qtbot, tmp_path, monkeypatch):
    window, study, lab = app_window
    qtbot.waitUntil(lambda: all(n is not None for n in window.rig.newest), timeout=30000)
    assert window.findChild(type(window.trial.state_label), "simulatedBanner").text().startswith("SIMULATED")
    assert "No calibration" in window.calibration_label.text()
    qtbot.mouseClick(window.trial.arm_button, Qt.LeftButton)  # refused: nothing is calibrated yet
    assert window.service.state == State.IDLE and "calibrate" in window.trial.message.text()

    # calibration wizard: rig page -> capture and fit -> results -> finish
    qtbot.waitUntil(window.calibrate_button.isEnabled, timeout=3000)
    qtbot.mouseClick(window.calibrate_button, Qt.LeftButton)
    wiz = window.wizard
    qtbot.waitUntil(lambda: wiz.isVisible(), timeout=3000)
    assert wiz.rig is not None
    _shot(wiz, "wizard-1-rig")
    check = wiz.rig_page.check.text()  # the camera check, before the first calibration
    assert "camera 0</b>" not in check and "camera 0: simulated (640x480" in check and "camera 1: simulated" in check
    rig_views = [lab._rig_image(k).astype(np.float32) for k in range(2)]  # what the cameras will show
    qtbot.mouseClick(wiz.button(QWizard.NextButton), Qt.LeftButton)
    # the rig comes into the virtual cameras' view (rendered in their processes, first one takes a moment)
    qtbot.waitUntil(lambda: all(np.abs(n[0].image - rig_views[k]).mean() < 8 for k, n in enumerate(window.rig.newest)),
                    timeout=90000)  # generous: a loaded machine renders slowly
    _wait_for_frames(qtbot, window, 4)  # the rig at rest
    stages = []

    def fitted_or_refused():  # and note each stage the fit says it is at (issue 11: the fit shows progress)
        text = wiz.capture_page.status.text()
        if "finding and naming" in text or "boards measured" in text or "leave-one-out" in text:
            stages.append(text.split("...")[0])
        return wiz.result is not None or "Not calibrated" in text

    for _attempt in range(2):  # a capture that caught the rig coming into view is refused: capture again
        qtbot.mouseClick(wiz.capture_page.capture_button, Qt.LeftButton)
        # the fit runs in the analysis process, at the lowest priority: a loaded 2-core machine takes minutes
        qtbot.waitUntil(fitted_or_refused, timeout=300000)
        if wiz.result is not None:
            break
        _wait_for_frames(qtbot, window, 8)
    assert wiz.result is not None, wiz.capture_page.status.text()
    assert "both cameras: finding and naming the 8 boards" in stages, stages
    assert any(s.startswith("leave-one-out check") for s in stages), stages
    _shot(wiz, "wizard-2-capture")
    qtbot.mouseClick(wiz.button(QWizard.NextButton), Qt.LeftButton)
    _shot(wiz, "wizard-3-results")
    assert wiz.currentPage().text.text().startswith("<b style='color:#2e7d32'>Good</b>: LOO mean")
    shown = QTextDocument()
    shown.setHtml(wiz.currentPage().text.text())  # what the label shows: its thresholds, not swallowed as a tag
    assert "LOO mean" in shown.toPlainText() and "mm <= 2 mm; LOO worst point" in shown.toPlainText()
    outlines = [list(c.getData()[0]) for c in wiz.currentPage().plot.getPlotItem().listDataItems()]
    assert [0, 640, 640, 0, 0] in outlines  # the residuals drawn within the image's edges
    qtbot.mouseClick(wiz.button(QWizard.FinishButton), Qt.LeftButton)
    assert window.calibration is not None and window.calibration.loo["mean"] < 1.0
    assert "LOO" in window.calibration_label.text() and ">good</b>" in window.calibration_label.text()
    assert "<= 2 mm" in window.calibration_label.toolTip()  # the thresholds it used
    assert lab.scene == "subject"

    # a subject, then a trial
    _add_subject(qtbot, window, "S01", "75", "1.75")
    assert study.subject("S01").mass_kg == 75.0
    _wait_for_frames(qtbot, window, 20)
    _shot(window, "main-live")
    done = []
    window.trial_finished.connect(done.append)
    qtbot.mouseClick(window.trial.arm_button, Qt.LeftButton)
    assert window.service.state == State.ARMED
    qtbot.mouseClick(window.trial.record_button, Qt.LeftButton)
    assert window.service.state == State.RECORDING
    qtbot.waitUntil(lambda: _recorded_frames(window) >= 35, timeout=30000)  # the push, on screen
    _shot(window, "main-recording")
    qtbot.waitUntil(lambda: bool(done), timeout=60000)
    analysis = done[0]
    assert window.service.state == State.DONE, window.trial.message.text()
    truth = lab.truth
    est = analysis.summary()
    diag = (f"k {est['k']:.1f}+-{est['k_se']:.1f} (true {truth.k}), b {est['b']:.1f} (true {truth.b:.1f}), h "
            f"{est['h_m']:.4f}, k_s {est['k_s']:.1f} (true {truth.k_s:.1f}), LOO {window.calibration.loo['mean']:.2f}, "
            f"frames "
            f"{est['frames']}, missing {est['frames_missing']}, sync {est['sync']}, recoil {est['t_recoil_s']}")
    assert abs(est["k"] / truth.k - 1) < 0.03, diag
    assert abs(est["b"] / truth.b - 1) < 0.15, diag
    assert est["marker_source"] == "live", est["warnings"]  # the recorded live detection, no second pass
    # the paper's EKF's b and k_s along the recoil, beside the reported values and their intervals (issue 32)
    view = window.results.result_view
    assert view.ekf_plots.isVisible() and not view.ekf_note.isVisible()
    assert view.ekf_key.isVisible() and "the paper's EKF" in view.ekf_key.text()  # beside the plots, not over them
    for name in ("b", "k_s"):
        panel = view.ekf_panels[name]
        assert len(panel.track.getData()[0]) > 20 and panel.reported.isVisible()
        assert panel.reported.value() == pytest.approx(
            float(trial_figures(result_from_summary(est)).estimates[name].shown.value))
    assert "paper's EKF: b " in view.label.text()
    assert window.trial.message.text().startswith("trial 1 of S01 analysed: Accept or Reject below act on it")
    assert window.trial.accept_button.text() == "Accept trial 1"
    assert window.trial.reject_button.text() == "Reject trial 1"
    _shot(window, "main-result")
    qtbot.keyClicks(window.trial.note_edit, "=cmd|' /C calc'!A0")  # a note that a spreadsheet would run
    qtbot.mouseClick(window.trial.accept_button, Qt.LeftButton)
    assert window.trial.note_edit.text() == "", "a note belongs to its trial (issue 11, bug 2)"
    assert study.trials("S01")[0].note == "=cmd|' /C calc'!A0"

    # the subject's trials: the one just accepted is listed with its note
    _click_tab(qtbot, window.results.tabs, "Subject's trials")
    history = window.results.history
    assert history.table.rowCount() == 1 and history.table.item(0, 3).text() == "yes"
    assert history.table.item(0, 8).text() == "=cmd|' /C calc'!A0"
    # Analyse again, by clicks: the earlier result is kept, the new one shown
    _click_row(qtbot, history.table, 0)
    done.clear()
    qtbot.mouseClick(history.reanalyse_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: bool(done), timeout=120000)
    history_rows = study.results_history(study.trials("S01")[0].id)
    assert len(history_rows) == 2
    # analysed again from the same data (the live fixes it was filed from): the same numbers, said so, and the
    # accepted trial is not asked to be reviewed again (issue 32)
    first, again = (past.result for past in history_rows)
    assert [past.current for past in history_rows] == [False, True]
    assert again.marker_source == "live"
    assert [getattr(again, q) for q in ("k", "k_s", "b", "k_ci95")] == [getattr(first, q) for q in
                                                                         ("k", "k_s", "b", "k_ci95")]
    assert again.k == pytest.approx(est["k"], rel=1e-12)
    assert window.results.tabs.currentWidget() is window.results.result_view
    assert window.trial.message.text().startswith("trial 1 analysed again from the same data: k ")
    assert "as before; still accepted" in window.trial.message.text()
    # and all of the subject's trials, one after the other, with progress
    _click_tab(qtbot, window.results.tabs, "Subject's trials")
    done.clear()
    qtbot.mouseClick(history.reanalyse_all_button, Qt.LeftButton)
    assert history.message.text() == "analysing again: 0 of 1 done..."
    qtbot.waitUntil(lambda: history.message.text().startswith("1 trial analysed again"), timeout=120000)
    assert len(study.results_history(study.trials("S01")[0].id)) == 3

    # Export CSV... opens the save dialog and writes what the clinician named (issue 11, bug 1)
    _click_tab(qtbot, window.results.tabs, "Subject's trials")
    report = tmp_path / "réport S01.csv"
    asked = []
    monkeypatch.setattr(QFileDialog, "getSaveFileName",
                        staticmethod(lambda *a, **k: (asked.append(a) or str(report), "CSV (*.csv)")))
    qtbot.mouseClick(history.csv_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: report.is_file(), timeout=60000)
    qtbot.waitUntil(lambda: "report written" in window.trial.message.text(), timeout=10000)
    assert asked
    rows = list(csv.reader(open(report, encoding="utf-8-sig")))
    header = next(r for r in rows if r and r[0] == "subject" and len(r) > 5)
    trial_row = rows[rows.index(header) + 1]
    record = dict(zip(header, trial_row))
    # the current result, rounded by the one formatter's rule, as the screen shows it
    shown_k = trial_figures(study.trials("S01")[0]).estimates["k"]
    assert record["k_Nm_per_rad"] == str(shown_k.shown.value)
    assert record["accepted"] == "yes"
    assert record["note"].startswith("'=")  # neutralised
    # the screen and the report count frames alike (issue 11, bug 6)
    label = window.results.result_view.label.text()
    assert "&plusmn;" not in label and f"{shown_k.shown.value} N m/rad" in label
    assert f"(95 % CI {shown_k.shown.interval_text()})" in label
    assert f"frames {record['frames_analysed']} analysed, {record['frames_missing']} without a 3D position" in label
    lost = [int(record["lost_cam0"]), int(record["lost_cam1"])]
    assert (f"lost {lost[0]} / {lost[1]}" in label) == any(lost)
    assert int(record["recorder_drops_cam0"]) <= lost[0] and int(record["recorder_drops_cam1"]) <= lost[1]
    trials = study.trials("S01")
    assert trials[0].state == "done" and trials[0].calibration_id == window.calibration_id
    assert (Path(trials[0].path) / "cam0.avi").stat().st_size > 100000


def test_calibrate_waits_for_both_cameras(app_window, qtbot):
    """Calibrate... clicked before the cameras deliver would capture nothing (issue 11, bug 5): it opens once
    both cameras show frames, and says why until then."""
    window, _, _ = app_window
    assert window.rig.newest == [None, None]  # no event has been processed yet: no frame has reached the window
    assert not window.calibrate_button.isEnabled()
    assert "waiting for both cameras" in window.calibrate_button.toolTip()
    qtbot.mouseClick(window.calibrate_button, Qt.LeftButton)
    assert getattr(window, "wizard", None) is None
    qtbot.waitUntil(lambda: all(n is not None for n in window.rig.newest), timeout=20000)
    qtbot.waitUntil(window.calibrate_button.isEnabled, timeout=2000)
    assert window.calibrate_button.toolTip() == ""


def test_subjects_are_added_and_edited_by_clicks_and_mass_and_height_are_never_defaulted(app_window, qtbot):
    window, study, _ = app_window
    qtbot.mouseClick(window.subject_button, Qt.LeftButton)
    dlg = window.trial.subject_dialog
    qtbot.waitUntil(dlg.isVisible, timeout=3000)
    assert dlg.mass.text() == "" and dlg.height.text() == ""  # nothing filled in for the clinician
    qtbot.keyClicks(dlg.id_edit, "S02")
    qtbot.mouseClick(dlg.ok_button, Qt.LeftButton)
    assert dlg.isVisible() and dlg.error.text() == "enter the subject's mass in kg" and study.subjects() == []
    qtbot.keyClicks(dlg.mass, "300")
    qtbot.keyClicks(dlg.height, "1.8")
    qtbot.mouseClick(dlg.ok_button, Qt.LeftButton)
    assert dlg.isVisible() and "outside 20-250 kg" in dlg.error.text() and study.subjects() == []
    _shot(dlg, "subject-range-error")
    dlg.mass.setFocus()
    qtbot.keyClick(dlg.mass, Qt.Key_End)
    for _ in range(3):
        qtbot.keyClick(dlg.mass, Qt.Key_Backspace)
    qtbot.keyClicks(dlg.mass, "7")
    assert "outside" in dlg.error.text()  # 7 kg: still out of range, said as it is typed
    qtbot.keyClicks(dlg.mass, "2,5")  # a decimal comma is read too
    assert dlg.error.text() == ""  # corrected: the error goes at once (issue 34, item 3)
    qtbot.mouseClick(dlg.ok_button, Qt.LeftButton)
    assert not dlg.isVisible() and window.trial.subject_combo.currentText() == "S02"
    assert study.subject("S02").mass_kg == 72.5
    qtbot.mouseClick(window.edit_subject_button, Qt.LeftButton)
    edit = window.trial.subject_dialog
    assert edit.id_edit.isReadOnly() and edit.mass.text() == "72.5" and edit.height.text() == "1.8"
    edit.mass.clear()
    qtbot.keyClicks(edit.mass, "74")
    qtbot.keyClicks(edit.notes, "left ankle")
    qtbot.mouseClick(edit.ok_button, Qt.LeftButton)
    assert not edit.isVisible() and study.subject("S02").mass_kg == 74.0
    assert study.subject("S02").notes == "left ankle" and "74 kg, 1.8 m saved" in window.trial.message.text()


def test_camera_failure_interrupts_the_trial_and_keeps_frames(qtbot, tmp_path, no_thread_left):
    study = Study(tmp_path / "s")
    lab = VirtualLab(seed=6, timing=GUI_TEST_TIMING)
    cams = [ProcessLabCamera(lab, 0, fail_after_frames=60), ProcessLabCamera(lab, 1)]
    study.add_calibration(_true_calibration(lab))
    study.add_subject("S01", 70.0, 1.7)
    window = MainWindow(cams, study, lab=lab)
    qtbot.addWidget(window)
    window.resize(1500, 950)  # as the app opens it
    window.show()
    assert window.trial.subject_combo.currentText() == "S01"  # the study's subject, listed at start
    qtbot.waitUntil(lambda: all(n is not None for n in window.rig.newest), timeout=30000)
    qtbot.mouseClick(window.trial.arm_button, Qt.LeftButton)
    qtbot.mouseClick(window.trial.record_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: window.service.state == State.INTERRUPTED, timeout=20000)
    assert "camera 0" in window.trial.message.text() and "kept" in window.trial.message.text()
    _shot(window, "main-camera-failed")
    trial = study.trials("S01")[0]
    assert trial.state == "interrupted" and trial.frames > 10
    assert (Path(trial.path) / "cam0.avi.timestamps.csv").read_text().count("\n") > 10
    # plugged back in: reconnect, and frames flow again
    assert window.reconnect_button.isVisibleTo(window)
    qtbot.mouseClick(window.reconnect_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: all(n is not None for n in window.rig.newest), timeout=30000)
    assert "reconnected" in window.trial.message.text()
    qtbot.mouseClick(window.trial.arm_button, Qt.LeftButton)
    assert window.service.state == State.ARMED
    window.shutdown()
    study.close()


def test_click_a_marker_to_tune_its_colour(app_window, qtbot):
    window, _, lab = app_window
    qtbot.waitUntil(lambda: window.rig.newest[0] is not None, timeout=30000)
    view = window.views[0].frame
    qtbot.waitExposed(view)
    _wait_for_frames(qtbot, window, 5)  # a few frames on screen
    frame = window.rig.newest[0][0]
    x, y = lab.true_marker_pixels(0, frame.t_capture_s - lab.wall_origin())[1]
    qtbot.mouseClick(view, Qt.LeftButton, pos=view.to_widget(x, y).toPoint())
    assert "marker colour set" in window.trial.message.text()
    qtbot.mouseClick(view, Qt.LeftButton, pos=view.to_widget(20.0, 20.0).toPoint())  # the wall
    assert "not a coloured marker" in window.trial.message.text()
    assert frame.image.shape == (480, 640, 3)


def test_missing_xcb_libraries_are_named(monkeypatch, capsys):
    import app.launcher as launcher
    import app.cli as cli
    monkeypatch.setattr(launcher.platform, "system", lambda: "Linux")
    monkeypatch.setenv("QT_QPA_PLATFORM", "xcb")
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(launcher.ctypes.util, "find_library", lambda name: None)
    code = cli.main(["gui", "--simulate"])
    err = capsys.readouterr().err
    assert code == 2 and "apt-get install" in err and "libxcb-cursor0" in err


def test_a_study_that_cannot_be_opened_is_a_dialog_and_one_line(tmp_path, monkeypatch, capsys, no_thread_left):
    import app.launcher as launcher
    import app.cli as cli
    from PySide6.QtWidgets import QMessageBox
    shown = []
    monkeypatch.setattr(QMessageBox, "exec", lambda box: shown.append(box.text()) or 0)
    first = Study(tmp_path / "busy study")  # another instance has it open
    try:
        code = cli.main(["gui", "--simulate", "--study", str(tmp_path / "busy study")])
    finally:
        first.close()
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "busy study" in err
    assert len(shown) == 1 and "cannot be opened" in shown[0] and "busy study" in shown[0]
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "study.sqlite").write_bytes(b"not a database at all" * 50)
    code = cli.main(["gui", "--simulate", "--study", str(broken)])
    assert code == 2 and len(shown) == 2 and "broken" in shown[1]


def test_a_camera_of_another_size_than_calibrated_is_said_and_blocks_recording(qtbot, tmp_path, monkeypatch,
                                                                               no_thread_left):
    from dataclasses import replace
    from core.geometry.calibration_io import Calibration
    said = []
    monkeypatch.setattr(MainWindow, "notice", lambda self, title, text: said.append((title, text)))
    study = Study(tmp_path / "s")
    lab = VirtualLab(seed=6, timing=GUI_TEST_TIMING)
    study.add_calibration(Calibration(cameras=[replace(c.as_dlt_camera(), image_size=(1280, 720))
                                               for c in lab.cameras]))
    study.add_subject("S01", 70.0, 1.7)
    window = MainWindow([ProcessLabCamera(lab, k) for k in range(2)], study, lab=lab)
    qtbot.addWidget(window)
    assert window.trial.subject_combo.currentText() == "S01"
    qtbot.waitUntil(lambda: len(window.rig.camera_info) == 2, timeout=20000)
    assert said and said[0][0] == "Camera format"
    assert "gives 640x480 images but was calibrated at 1280x720" in said[-1][1]
    qtbot.mouseClick(window.trial.arm_button, Qt.LeftButton)
    assert window.service.state == State.IDLE
    assert "calibrated at 1280x720" in window.trial.message.text()
    window.shutdown()
    study.close()


def test_sigterm_closes_the_app_in_order(tmp_path):
    """A logout's SIGTERM: the app quits the orderly way, its camera and analysis processes end with it and
    no shared memory is left behind."""
    import signal
    import subprocess
    import sys
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "gui", "--simulate", "--study",
                             str(tmp_path / "study")], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=Path(__file__).resolve().parents[1])
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not _both_cameras_delivering(proc.pid):
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()
        children = _descendants(proc.pid)  # the analysis worker is the forkserver's child, the app's grandchild
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "leaked" not in err and "Traceback" not in err, err
    if sys.platform.startswith("linux"):
        assert len(children) >= 4  # two cameras, the analysis worker, its forkserver (and multiprocessing's tracker)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(Path(f"/proc/{pid}").exists() for pid in children):
            time.sleep(0.2)
        assert not [pid for pid in children if Path(f"/proc/{pid}").exists()]


def _both_cameras_delivering(pid: int) -> bool:
    """The app has its camera and analysis processes and both cameras' frame rings are written: each ring is a
    shared-memory segment the app maps, and a camera process's CPU time grows as it renders frames into it."""
    try:
        maps = Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False
    rings = {line.split()[-1] for line in maps.splitlines() if "/dev/shm/" in line}
    children, busy = _children(pid), 0
    for child in children:
        try:
            fields = Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        busy += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK") > 0.5  # user + system CPU, s
    return len(children) >= 3 and len(rings) >= 2 and busy >= 2


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        kids = _children(todo.pop())
        out += kids
        todo += kids
    return out


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def test_a_trial_without_an_estimate_shows_its_record_and_nothing_of_the_last_estimate(app_window, tmp_path, qtbot):
    from core.sim.lab import SubjectSpec, record_trial
    from core.study.trials import TrialService

    window, study, lab = app_window
    calibration = _true_calibration(lab)
    _add_subject(qtbot, window, "S01", "75", "1.75")
    analyses = []
    for duration_s, seed in ((9.0, 31), (6.0, 32)):  # a good trial, then one stopped during the recoil
        # at the GUI tests' 15 fps: half the rendering and tracking, beside the window's own cameras
        videos, _ = record_trial(VirtualLab(subject=SubjectSpec(duration_s=duration_s), seed=seed,
                                            timing=GUI_TEST_TIMING), tmp_path / f"t{seed}")
        service = TrialService(study)  # filed as anklecam analyze --study files one, behind the window's back
        request = service.import_recording("S01", videos, calibration)
        analysis = request.run()
        service.analysis_finished(request, analysis)
        analyses.append(analysis)
    good, cut = analyses
    assert good.result is not None and cut.result is None
    view = window.results.result_view
    _click_tab(qtbot, window.results.tabs, "Subject's trials")  # lists what was filed meanwhile
    history = window.results.history
    assert history.table.rowCount() == 2
    _click_row(qtbot, history.table, 0)
    qtbot.mouseClick(history.show_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: window.results.tabs.currentWidget() is view, timeout=10000)
    assert len(view.theta_estimated.getData()[0]) > 0 and view.fitted_region.isVisible()
    assert len(view.residual_curve.getData()[0]) > 0 and view.residual_plot.isVisible()
    _click_tab(qtbot, window.results.tabs, "Subject's trials")
    _click_row(qtbot, history.table, 1)
    qtbot.mouseClick(history.show_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: window.results.tabs.currentWidget() is view, timeout=10000)
    x, y = view.theta_measured.getData()
    assert len(x) == len(cut.t_s) and np.nanmax(np.abs(y)) > 3.0  # the record, in degrees
    assert view.theta_estimated.getData()[0] is None or len(view.theta_estimated.getData()[0]) == 0
    # no b and k_s plot without an estimate: the reason instead of empty axes
    assert not view.ekf_plots.isVisible() and view.ekf_note.text().startswith("no b and k_s plot: no estimate")
    assert not view.ekf_key.isVisible()
    assert view.residual_curve.getData()[0] is None or len(view.residual_curve.getData()[0]) == 0
    assert not view.fitted_region.isVisible() and not view.residual_plot.isVisible()
    assert "No estimate" in view.label.text() and "still moving" in view.label.text()
    _shot(window, "main-no-estimate")


def test_space_presses_in_a_burst_never_make_an_empty_trial_and_ctrl_q_quits(qtbot, tmp_path, no_thread_left):
    """Eight quick presses of Space once gave a failed trial with 0 frames and used up a trial number (issue 11,
    bugs 7 and 9): a burst arms and records one trial; Ctrl+Q closes the app, keeping that trial as interrupted.
    The burst is 0.15 s a press on the trial service's clock (core's Space policy), with no wait."""
    clock = SteppedClock()
    window, study = _calibrated_window(qtbot, tmp_path, VirtualLab(seed=5, timing=GUI_TEST_TIMING),
                                       auto_stop_s=13.0, clock=clock)
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication, QMessageBox

    try:
        window.activateWindow()
        qtbot.waitExposed(window)
        for _ in range(8):
            qtbot.keyClick(window, Qt.Key_Space)
            clock.advance(0.15)
        assert window.service.state == State.RECORDING, window.trial.message.text()  # not stopped by the same burst
        assert window.trial.message.text() == "recording: Space stops it after 2 s (or press Stop)"
        qtbot.waitUntil(lambda: _recorded_frames(window) > 10, timeout=20000)

        # closing mid-recording asks first: No keeps recording, Yes closes and keeps the trial as interrupted
        def answer(button):
            QTimer.singleShot(400, lambda: qtbot.mouseClick(window.close_question.button(button), Qt.LeftButton))

        answer(QMessageBox.No)
        qtbot.keyClick(window, Qt.Key_Q, Qt.ControlModifier)
        assert "is recording. Close AnkleCam anyway?" in window.close_question.text()
        assert window.isVisible() and window.service.state == State.RECORDING
        first_question = window.close_question
        answer(QMessageBox.Yes)
        window.activateWindow()  # the question had the focus
        qtbot.waitUntil(lambda: QApplication.activeWindow() is window, timeout=5000)
        qtbot.keyClick(window, Qt.Key_Q, Qt.ControlModifier)
        assert window.close_question is not first_question
        qtbot.waitUntil(lambda: not window.isVisible(), timeout=10000)
        trials = study.trials("S01")
        assert len(trials) == 1 and trials[0].number == 1
        assert trials[0].state == "interrupted" and trials[0].frames > 10, trials[0]
    finally:
        window.shutdown()
        study.close()


def test_a_trial_cut_off_last_time_is_said_at_start(qtbot, tmp_path, no_thread_left):
    """The app closed (or the computer stopped) mid-recording: at the next start the clinician is told which
    trial was cut off and that its frames are kept (issue 11, bug 9)."""
    with Study(tmp_path / "s") as study:
        study.add_subject("S01", 70.0, 1.7)
        study.new_trial("S01", calibration_id=None)  # recording when everything stopped
    study = Study(tmp_path / "s")
    lab = VirtualLab(seed=7, timing=GUI_TEST_TIMING)
    window = MainWindow([ProcessLabCamera(lab, k) for k in range(2)], study, lab=lab)
    qtbot.addWidget(window)
    try:
        text = window.trial.message.text()
        assert "AnkleCam stopped during trial 1 of S01 last time" in text and "interrupted" in text
        assert study.trial(1).state == "interrupted"
        window.resize(1500, 950)
        _shot(window, "main-interrupted-last-time")
    finally:
        window.shutdown()
        study.close()


def _window_on(qtbot, study, lab):
    """For a fixture: the app shown on `study` with `lab`'s cameras, (window, study) yielded, then both closed."""
    window = MainWindow([ProcessLabCamera(lab, k) for k in range(2)], study, lab=lab)
    qtbot.addWidget(window)
    window.resize(1500, 950)
    window.show()
    yield window, study
    window.shutdown()
    study.close()


@pytest.fixture
def window_with_history(qtbot, tmp_path, no_thread_left):
    """The app opened on a study that already holds a subject's three analysed trials (written by
    tests/worlds.py and filed as the app files them): two accepted, one rejected."""
    from core.analysis.trial import analyse_markers
    from test_subject_stats import _file_trial
    from worlds import hold_release_trial

    study = Study(tmp_path / "study")
    study.add_subject("P01", 72.0, 1.75, "left ankle")
    for i, accepted in enumerate([True, True, False]):
        t, ankle, cog, m, _ = hold_release_trial(90 + i, zeta=0.45, reaction_nm=0.0, push=0.06 + 0.01 * i)
        _file_trial(study, "P01", analyse_markers(t, ankle, cog, mass_kg=m), t, accepted=accepted,
                    day=f"2026-06-0{i + 1}")
    lab = VirtualLab(seed=5, timing=GUI_TEST_TIMING)
    yield from _window_on(qtbot, study, lab)


def test_past_trials_are_looked_at_reviewed_reported_and_printed_by_clicks(window_with_history, qtbot, tmp_path,
                                                                           monkeypatch):
    import app.reports_presenter as reports_module
    from PySide6.QtWidgets import QDialog

    window, study = window_with_history
    history = window.results.history
    cover = window.findChild(type(window.trial.message), "noTrialYet")  # no empty plot before there is a trial
    assert window.results.tabs.currentWidget() is window.results.result_view and cover.isVisible()
    assert cover.text().startswith("No trial yet") and cover.geometry() == window.results.result_view.rect()
    _click_tab(qtbot, window.results.tabs, "Subject's trials")
    assert history.table.rowCount() == 3
    assert [history.table.item(r, 3).text() for r in range(3)] == ["yes", "yes", "no"]
    # Analyse all again: trials filed without a calibration are skipped, each said, and nothing is counted as
    # analysed again (the window's own queue once said "3 trials analysed again")
    qtbot.mouseClick(history.reanalyse_all_button, Qt.LeftButton)
    text = history.message.text()
    assert text.startswith("0 trials analysed again (the earlier results are kept); skipped: trial 1: it has no "
                           "calibration"), text
    assert "trial 3: it has no calibration" in text and window.service.state == State.IDLE
    assert "95 % CI" not in history.table.item(0, 4).text() and " to " in history.table.item(0, 4).text()
    # the subject's summary: n, mean +- SD, CV, and the pooled estimate once its fit comes back
    qtbot.waitUntil(lambda: "pooled</b>" in history.summary.text(), timeout=60000)
    assert "2</b> of 3 trials accepted" in history.summary.text() and "CV" in history.summary.text()
    _shot(window, "main-subject-trials")

    # restore the rejected trial, reject another with a note: nothing is deleted, the figures follow
    _click_row(qtbot, history.table, 2)
    assert history.accept_button.isEnabled() and not history.reject_button.isEnabled()
    qtbot.mouseClick(history.accept_button, Qt.LeftButton)
    _click_row(qtbot, history.table, 0)
    history.note_edit.clear()
    qtbot.keyClicks(history.note_edit, "subject stepped")
    qtbot.mouseClick(history.reject_button, Qt.LeftButton)
    trials = study.trials("P01")
    assert [t.accepted for t in trials] == [0, 1, 1] and trials[0].note == "subject stepped"
    assert trials[0].result.k is not None  # rejected, not deleted
    qtbot.waitUntil(lambda: "pooled</b>" in history.summary.text(), timeout=60000)
    assert "2</b> of 3 trials accepted" in history.summary.text()

    # a past trial shown as after its recording
    _click_row(qtbot, history.table, 1)
    qtbot.mouseClick(history.show_button, Qt.LeftButton)
    view = window.results.result_view
    assert window.results.tabs.currentWidget() is view and view.title().startswith("Trial 2 of P01, 2026-06-02")
    assert len(view.theta_estimated.getData()[0]) > 100 and len(view.residual_curve.getData()[0]) > 100
    assert trial_figures(trials[1]).estimates["k"].text().replace(" (95", " <span style='color:#555'>(95") \
        in view.label.text()
    assert view.ekf_plots.isVisible() and len(view.ekf_panels["k_s"].track.getData()[0]) > 20
    assert "residual RMS" in view.label.text() and "% from k" in view.label.text()
    assert not cover.isVisible()
    # the left panel says which trial is shown and where it is reviewed (issue 34, item 3)
    assert window.trial.message.text().startswith("Showing trial 2 of P01 (2026-06-02, done): accept or reject it in "
                                            "the Subject's trials tab"), window.trial.message.text()
    assert window.trial.accept_button.text() == "Accept" and not window.trial.accept_button.isEnabled()
    flags_tip = history.table.horizontalHeaderItem(7).toolTip()
    assert "LOST: frames are missing" in flags_tip and "_" not in flags_tip.replace("k_s", "")  # no field names
    _shot(window, "main-past-trial")

    # Export PDF... and Print... (the dialogs answered as a person would)
    _click_tab(qtbot, window.results.tabs, "Subject's trials")
    pdf = tmp_path / "P01 report.pdf"
    monkeypatch.setattr(QFileDialog, "getSaveFileName", staticmethod(lambda *a, **k: (str(pdf), "PDF (*.pdf)")))
    qtbot.mouseClick(history.pdf_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: "report written" in history.message.text(), timeout=60000)
    assert pdf.read_bytes().startswith(b"%PDF")
    printed = tmp_path / "printed.pdf"

    class PrintDialog:  # the print dialog, answered OK with a printer that prints to a file
        def __init__(self, printer, parent=None):
            self.printer = printer

        def exec(self):
            self.printer.setOutputFormat(self.printer.OutputFormat.PdfFormat)
            self.printer.setOutputFileName(str(printed))
            return QDialog.Accepted

    monkeypatch.setattr(reports_module, "QPrintDialog", PrintDialog)
    qtbot.mouseClick(history.print_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: "sent to the printer" in history.message.text(), timeout=60000)
    assert printed.stat().st_size > 10000


@pytest.fixture
def window_with_recordings(qtbot, tmp_path, no_thread_left):
    """The app opened on a study with three recorded trials of one subject, each with its two videos: one short
    virtual-lab recording filed three times, as `anklecam analyze --study` files videos recorded elsewhere."""
    from core.sim.lab import SubjectSpec, record_trial
    from core.study.trials import TrialService

    lab = VirtualLab(subject=SubjectSpec(duration_s=8.0), seed=4, timing=GUI_TEST_TIMING)
    videos, _ = record_trial(lab, tmp_path / "recorded elsewhere")
    study = Study(tmp_path / "study")
    study.add_subject("R01", 75.0, 1.75)
    for _ in range(3):
        service = TrialService(study)  # as each `anklecam analyze --study` does
        request = service.import_recording("R01", videos, _true_calibration(lab))
        service.analysis_finished(request, request.run(plots=False))
    yield from _window_on(qtbot, study, lab)


def test_analyse_all_again_is_stopped_by_a_click_and_keeps_what_it_filed(window_with_recordings, qtbot):
    window, study = window_with_recordings
    history = window.results.history
    _click_tab(qtbot, window.results.tabs, "Subject's trials")
    assert history.table.rowCount() == 3 and not history.stop_batch_button.isVisible()
    results_before = [len(study.results_history(t.id)) for t in study.trials("R01")]
    qtbot.mouseClick(history.reanalyse_all_button, Qt.LeftButton)
    assert history.stop_batch_button.isVisible() and not history.reanalyse_all_button.isVisible()
    _shot(window, "main-analyse-all-again-stop")
    qtbot.mouseClick(history.stop_batch_button, Qt.LeftButton)
    # the trials under way are finished and filed, the others never started (how many the analysis process had
    # taken on when Stop came depends on its queue)
    qtbot.waitUntil(lambda: "analysed again (the earlier results are kept)" in history.message.text(), timeout=120000)
    text = history.message.text()
    stopped = re.search(r"(\d+) trials? analysed again .*; stopped, (\d+) not started", text)
    assert stopped, text
    filed, not_started = int(stopped.group(1)), int(stopped.group(2))
    assert not_started >= 1 and filed + not_started == 3, text
    results_after = [len(study.results_history(t.id)) for t in study.trials("R01")]
    assert sum(a - b for a, b in zip(results_after, results_before)) == filed
    assert results_after[-1] == results_before[-1]  # the last in the queue was never started
    assert not history.stop_batch_button.isVisible() and history.reanalyse_all_button.isVisible()
    assert window.service.state != State.ANALYSING  # the batch is over: a trial can be recorded


def test_file_open_study_switches_to_another_folder_and_remembers_it(app_window, qtbot, tmp_path, monkeypatch):
    from app.study_menu import recent_studies

    window, study, _ = app_window
    assert str(study.folder.resolve()) in recent_studies()
    not_a_folder = tmp_path / "notes.txt"
    not_a_folder.write_text("x")
    monkeypatch.setattr(QFileDialog, "getExistingDirectory", staticmethod(lambda *a, **k: str(not_a_folder)))
    switched = []
    window.study_switch_requested.connect(switched.append)
    window.activateWindow()
    qtbot.keyClick(window, Qt.Key_O, Qt.ControlModifier)
    assert not switched and window.isVisible()
    assert "cannot be opened as a study" in window.last_notice.text() and "is a file" in window.last_notice.text()
    other = tmp_path / "other study"
    Study(other).close()  # a study made elsewhere (anklecam subject add, another session)
    monkeypatch.setattr(QFileDialog, "getExistingDirectory", staticmethod(lambda *a, **k: str(other)))
    qtbot.keyClick(window, Qt.Key_O, Qt.ControlModifier)
    assert switched == [str(other)] and not window.isVisible()
    Study(other).close()  # opened, and let go: the app's next window can take it
    assert recent_studies()[0] == str(other.resolve())


def test_a_camera_moved_since_its_calibration_is_said_at_start(qtbot, tmp_path, no_thread_left):
    import cv2

    from core.capture.camera import CameraInfo
    from core.capture.view_check import camera_record
    from core.sim.lab import VirtualLabCamera

    with VirtualLabCamera(VirtualLab(seed=5), 0) as cam:  # what camera 0 showed when it was calibrated...
        view = cam.read().image
    knocked = cv2.warpAffine(view, np.float32([[1, 0, 10], [0, 1, 0]]), (640, 480), borderMode=cv2.BORDER_REPLICATE)
    info = CameraInfo(name="virtual camera 0", width=640, height=480, fps=15.0, fourcc="MJPG")
    study = Study(tmp_path / "study")
    study.add_calibration(_true_calibration(VirtualLab(seed=5), hardware=(camera_record(info, knocked), None)))
    lab = VirtualLab(seed=5, timing=GUI_TEST_TIMING)  # ...and 10 px to the left of where it looks now
    window = MainWindow([ProcessLabCamera(lab, k) for k in range(2)], study, lab=lab)
    qtbot.addWidget(window)
    window.show()
    try:
        qtbot.waitUntil(lambda: "view has moved" in window.trial.message.text(), timeout=30000)
        text = window.trial.message.text()
        assert text.startswith("camera 0's view has moved by 10 px") and text.endswith("calibrate again")
        assert window.last_notice.windowTitle() == "Camera changed since calibration"
        assert "camera 1" not in window.last_notice.text()  # no record of camera 1: nothing claimed
    finally:
        window.shutdown()
        study.close()


def test_camera_settings_are_set_live_read_back_and_remembered(qtbot, tmp_path, no_thread_left):
    from app.camera_settings import remembered_settings
    from core.capture.camera import VideoRecorder
    from core.capture.webcam import OpenCvCamera
    from core.sim.lab import VirtualLabCamera
    from fake_capture import FakeClock, device, jpeg_frames

    video = tmp_path / "webcam.avi"
    with VirtualLabCamera(VirtualLab(seed=6), 0) as cam, VideoRecorder(video) as rec:
        for _ in range(10):
            rec.write(cam.read())
    frames = jpeg_frames(video)
    sources = []
    for k in range(2):  # two "webcams": OpenCvCamera on fake V4L2 devices that run in real time
        clock = FakeClock()
        sources.append(OpenCvCamera(k, k, capture=device(frames=frames, clock=clock, realtime=True), clock=clock,
                                    warm_up_s=0.1))
    study = Study(tmp_path / "study")
    window = MainWindow(sources, study)
    qtbot.addWidget(window)
    window.show()
    try:
        qtbot.waitUntil(lambda: all(n is not None for n in window.rig.newest), timeout=20000)
        assert all(a.isEnabled() for a in window.camera_settings_actions)
        qtbot.waitUntil(lambda: "lost 0 by the camera" in window.views[0].stats.text(), timeout=5000)
        window.activateWindow()
        qtbot.keyClick(window, Qt.Key_1, Qt.ControlModifier | Qt.ShiftModifier)
        dialog = window.camera_settings
        qtbot.waitUntil(dialog.isVisible, timeout=5000)
        qtbot.waitUntil(lambda: dialog.mask_count.text().startswith("marker pixels: "), timeout=5000)
        assert int(dialog.mask_count.text().split(": ")[1]) > 20  # the markers light up in the mask
        start = dialog.exposure.value()
        dialog.exposure.setFocus()
        qtbot.keyClick(dialog.exposure, Qt.Key_PageUp)
        assert dialog.exposure.value() == start + 99
        qtbot.waitUntil(lambda: f"exposure {start + 99}" in dialog.read_back.text(), timeout=5000)
        qtbot.mouseClick(dialog.remember_button, Qt.LeftButton)
        assert remembered_settings("camera 0", "").exposure == start + 99
        _shot(dialog, "camera-settings")
        dialog.reject()
        # the wizard's first page checks each webcam live before the calibration
        qtbot.waitUntil(window.calibrate_button.isEnabled, timeout=5000)
        qtbot.mouseClick(window.calibrate_button, Qt.LeftButton)
        wizard = window.wizard
        qtbot.waitUntil(lambda: "jitter" in wizard.rig_page.check.text(), timeout=5000)
        check = wizard.rig_page.check.text()
        assert "<b>camera 0</b>: 640x480 MJPG" in check and "records its own JPEG frames" in check
        assert "timed by the driver" in check and "0 frames lost" in check
        _shot(wizard, "wizard-1-camera-check")
        wizard.reject()
    finally:
        window.shutdown()
        study.close()


def _click_menu(qtbot, window, *path):
    """File > Recent studies > ...: each menu opened by a click on its title, the last entry clicked."""
    bar = window.menuBar()
    action = next(a for a in bar.actions() if a.text().replace("&", "") == path[0])
    qtbot.mouseClick(bar, Qt.LeftButton, pos=bar.actionGeometry(action).center())
    menu = action.menu()
    qtbot.waitUntil(menu.isVisible, timeout=3000)
    for name in path[1:]:
        action = next(a for a in menu.actions() if a.text().replace("&", "").startswith(name))
        qtbot.mouseClick(menu, Qt.LeftButton, pos=menu.actionGeometry(action).center())
        if action.menu() is not None:
            menu = action.menu()
            qtbot.waitUntil(menu.isVisible, timeout=3000)
    return action


def _calibrated_window(qtbot, tmp_path, lab, **kw):
    """(window, study): a study with the lab's calibration and subject S01, the window at 1280x720 with both
    cameras delivering."""
    study = Study(tmp_path / "s")
    study.add_calibration(_true_calibration(lab))
    study.add_subject("S01", 75.0, 1.75)
    window = MainWindow([ProcessLabCamera(lab, k) for k in range(2)], study, lab=lab, **kw)
    qtbot.addWidget(window)
    window.resize(1280, 720)
    window.show()
    qtbot.waitUntil(lambda: all(n is not None for n in window.rig.newest), timeout=30000)
    return window, study


def test_frames_a_camera_loses_are_said_at_once_while_recording_and_drawn_as_gaps(qtbot, tmp_path, no_thread_left):
    """Camera 1 drops 15 % of its frames (issue 34, item 1): the line under its view counts them, in red, and
    during the recording the left panel says so at once, with the cause and what to do; the live plot shows
    the missing pairs as gaps, not as a line across them."""
    timing = (GUI_TEST_TIMING[0], replace(GUI_TEST_TIMING[1], drop_probability=0.15))
    window, study = _calibrated_window(qtbot, tmp_path, VirtualLab(seed=8, timing=timing), auto_stop_s=30.0)
    try:
        qtbot.waitUntil(lambda: "by the camera" in window.views[1].stats.text(), timeout=10000)
        qtbot.mouseClick(window.trial.arm_button, Qt.LeftButton)
        qtbot.mouseClick(window.trial.record_button, Qt.LeftButton)
        warning = window.findChild(type(window.trial.message), "lossWarning")
        qtbot.waitUntil(warning.isVisible, timeout=15000)
        assert window.service.state == State.RECORDING
        text = warning.text()
        assert text.startswith("Camera 1 has lost") and "% of this trial's frames" in text, text
        assert "the simulated camera drops frames itself" in text and "press Stop and repeat trial" in text
        assert "Camera 0" not in text
        qtbot.waitUntil(lambda: "#c62828" in window.views[1].stats.text(), timeout=5000)
        assert "#c62828" not in window.views[0].stats.text()
        lost = int(window.views[1].stats.text().split("lost ")[1].split(" by the camera")[0])
        assert lost > 0

        def a_gap_is_drawn():
            y = window.live.curve.getData()[1]
            return y is not None and bool(np.isnan(np.asarray(y, float)).any())

        qtbot.waitUntil(a_gap_is_drawn, timeout=10000)
        _shot(window, "main-recording-frames-lost")
        qtbot.mouseClick(window.trial.stop_button, Qt.LeftButton)  # stopped at once, to be recorded again
        assert window.service.state == State.ANALYSING
        assert window.trial.message.text().startswith("analysing trial 1 of S01..."), window.trial.message.text()
        assert warning.isVisible()  # still there after the stop, until the next trial is armed
    finally:
        window.shutdown()
        study.close()


def test_a_trial_losing_frames_is_stopped_and_repeated_at_once_keeping_what_it_recorded(qtbot, tmp_path,
                                                                                         no_thread_left):
    """The loss warning's "Stop and repeat trial" (issue 34, item 1): clicked while camera 1 loses frames, the
    trial ends without an analysis, its videos stay in its folder and it is listed as interrupted and rejected
    with the warning as its reason; the next trial is armed at once."""
    timing = (GUI_TEST_TIMING[0], replace(GUI_TEST_TIMING[1], drop_probability=0.15))
    window, study = _calibrated_window(qtbot, tmp_path, VirtualLab(seed=8, timing=timing), auto_stop_s=30.0)
    try:
        repeat = window.findChild(type(window.trial.arm_button), "repeatTrial")
        assert not repeat.isVisible()  # only while a recording loses frames
        hold = window.findChild(type(window.trial.message), "holdReading")
        assert hold.text() == "hold: shown while a trial records"
        qtbot.mouseClick(window.trial.arm_button, Qt.LeftButton)
        qtbot.mouseClick(window.trial.record_button, Qt.LeftButton)
        # issue 34, item 7: while held, the marker jitter, and no target angle to push to (the evidence does not
        # support one: docs/release-guidance.md); the first trial's plane of sway is found during the push, so
        # how far back the hold is from the quiet stance is not known in it
        qtbot.waitUntil(lambda: hold.text().startswith("held "), timeout=20000)
        text = hold.text()
        assert text.startswith("held how far back is not known (the quiet stance was not seen); marker jitter "), text
        assert not any(word in text for word in TARGET_WORDS), text
        assert "No target angle" in hold.toolTip()
        qtbot.waitUntil(repeat.isVisible, timeout=15000)
        first = window.service.trial
        _shot(window, "main-recording-stop-and-repeat")
        qtbot.mouseClick(repeat, Qt.LeftButton)
        assert window.service.state == State.ARMED
        qtbot.waitUntil(lambda: hold.text() == "hold: shown while a trial records", timeout=3000)
        assert not repeat.isVisible() and not window.findChild(type(window.trial.message), "lossWarning").isVisible()
        stopped = next(t for t in study.trials("S01") if t.id == first.id)
        assert stopped.state == "interrupted" and stopped.accepted == 0
        assert stopped.reason.startswith("stopped to be repeated") and "Camera 1 has lost" in stopped.reason
        assert stopped.frames > 0 and stopped.result is None  # kept, never analysed
        folder = Path(study.trial(first.id).path)
        assert (folder / "cam0.avi").stat().st_size > 0 and (folder / "cam1.avi").stat().st_size > 0
        text = window.trial.message.text()
        assert text.startswith(f"trial {first.number} of S01 stopped to be repeated") and "Record" in text, text
        qtbot.mouseClick(window.trial.record_button, Qt.LeftButton)  # the repeat is the next trial
        assert window.service.state == State.RECORDING
        assert window.service.trial.number == first.number + 1
        # the plane of sway now known from the start, the hold reads how far back it is from the quiet stance (on
        # a loaded machine the live angle may skip the quiet stance's frames: then it says so, as in trial 1)
        qtbot.waitUntil(lambda: hold.text().startswith("held "), timeout=20000)
        text = hold.text()
        assert re.fullmatch(r"held (\d+\.\d deg back from the quiet stance|how far back is not known \(the quiet "
                            r"stance was not seen\)); marker jitter \d\.\d{3} deg", text), text
        _shot(window, "main-recording-held")
    finally:
        window.shutdown()
        study.close()


def test_a_missing_recent_study_is_refused_with_its_path_and_never_created(app_window, qtbot, tmp_path):
    from PySide6.QtCore import QSettings

    from app.camera_picker import SETTINGS

    window, study, _ = app_window
    gone = tmp_path / "unplugged drive" / "clinic study"
    QSettings(*SETTINGS).setValue("recent_studies", [str(study.folder.resolve()), str(gone)])
    switched = []
    window.study_switch_requested.connect(switched.append)
    _click_menu(qtbot, window, "File", "Recent studies", str(gone))
    qtbot.waitUntil(lambda: "not found" in window.trial.message.text(), timeout=3000)
    assert window.trial.message.text().startswith(f"{gone}: not found: is the drive connected?")
    assert not gone.exists() and not gone.parent.exists() and not switched and window.isVisible()
    assert window.last_notice.windowTitle() == "Study not found"


def test_file_new_study_makes_one_and_open_study_never_does(app_window, qtbot, tmp_path, monkeypatch):
    from PySide6.QtCore import QSettings

    from app.camera_picker import SETTINGS
    from app.study_menu import recent_studies

    window, study, _ = app_window
    QSettings(*SETTINGS).remove("last_folder")  # as on a first start
    switched = []
    window.study_switch_requested.connect(switched.append)
    plain = tmp_path / "holiday photos"
    plain.mkdir()
    asked = []
    monkeypatch.setattr(QFileDialog, "getExistingDirectory",
                        staticmethod(lambda parent, title, start: asked.append(start) or str(plain)))
    _click_menu(qtbot, window, "File", "Open study...")
    assert not switched and "not an AnkleCam study" in window.last_notice.text()
    assert "File > New study" in window.last_notice.text() and not (plain / "study.sqlite").exists()
    new = tmp_path / "new clinic study"
    monkeypatch.setattr(QFileDialog, "getSaveFileName",
                        staticmethod(lambda parent, title, start, *a: asked.append(start) or (str(new), "")))
    _click_menu(qtbot, window, "File", "New study...")
    assert switched == [str(new)] and (new / "study.sqlite").is_file()
    assert asked == [str(study.folder.parent), str(tmp_path)]  # the second starts where the first was answered
    Study(new, create=False).close()  # a real study, and let go: the app's next window takes it
    assert recent_studies()[0] == str(new.resolve())


def test_closing_during_a_recording_ends_it_interrupted_as_the_question_says(qtbot, tmp_path, no_thread_left):
    """Yes to "close anyway?" keeps the trial as interrupted with its CUT flag, even when the recording would
    have stopped by itself while the question was open (it was then analysed, or half-analysed, and listed as
    failed)."""
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication, QMessageBox

    from core.study.report import flag_codes

    clock = SteppedClock()
    window, study = _calibrated_window(qtbot, tmp_path, VirtualLab(seed=9, timing=GUI_TEST_TIMING), auto_stop_s=3.0,
                                       clock=clock)
    try:
        qtbot.mouseClick(window.trial.arm_button, Qt.LeftButton)
        qtbot.mouseClick(window.trial.record_button, Qt.LeftButton)
        answered = []

        def answer_yes_later():  # once the recording's 3 s have passed with the question open, and a frame since
            box = QApplication.activeModalWidget()
            if isinstance(box, QMessageBox) and not answered:
                clock.advance(4.0)  # the 3 s pass at once
                answered.append(window.service.last_point)
            if not answered or window.service.last_point is answered[0] or _recorded_frames(window) <= 10:
                QTimer.singleShot(50, answer_yes_later)
                return
            answered.append(box.text())
            qtbot.mouseClick(box.button(QMessageBox.Yes), Qt.LeftButton)

        QTimer.singleShot(50, answer_yes_later)
        window.close()
        assert "listed as interrupted" in answered[1]
        trial = study.trials("S01")[0]
        assert trial.state == "interrupted" and trial.frames > 10, trial
        assert "CUT" in flag_codes(trial)
    finally:
        window.shutdown()
        study.close()


def test_the_virtual_labs_next_day_stamps_the_subjects_next_trials_a_day_later(qtbot, tmp_path, no_thread_left):
    """Virtual lab > Next day (issue 34, item 6): the trials recorded after it are the next day's, so that a
    study's test-retest can be tried in the app; refused during a trial, which stays today's."""
    import datetime as dt

    from core.sim.lab import PERSON_LIKE

    window, study = _calibrated_window(qtbot, tmp_path, VirtualLab(seed=9, timing=GUI_TEST_TIMING,
                                                                    variation=PERSON_LIKE), auto_stop_s=9.0)
    try:
        tomorrow = (dt.datetime.now(dt.timezone.utc) + dt.timedelta(days=1)).date().isoformat()
        _click_menu(qtbot, window, "Virtual lab", "Next day")
        assert window.trial.message.text().startswith(f"the virtual lab's next day, {tomorrow}"), \
            window.trial.message.text()
        qtbot.mouseClick(window.trial.arm_button, Qt.LeftButton)
        qtbot.mouseClick(window.trial.record_button, Qt.LeftButton)
        assert window.service.state == State.RECORDING
        assert window.service.trial.started_utc.startswith(tomorrow)
        _click_menu(qtbot, window, "Virtual lab", "Next day")
        assert window.trial.message.text().startswith("not during a trial (recording)")
    finally:
        window.shutdown()
        study.close()


@pytest.mark.loads_the_machine
def test_a_busy_computer_is_said_at_once_while_recording_with_what_to_do(qtbot, tmp_path, no_thread_left):
    """Four CPU-bound programs per core start beside the app during a recording (issue 34, item 1): the virtual
    cameras' renderers, which yield to them as the app's analysis does, fall behind (one per core was not enough
    on a fast machine: the renderers kept up on the share a nice process keeps), and the left panel says at once
    that this computer is too busy to keep up, what to do, and offers Stop and repeat trial."""
    import subprocess
    import sys

    hog = "import os\nparent = os.getppid()\nwhile os.getppid() == parent:\n    pass\n"  # gone with the test
    window, study = _calibrated_window(qtbot, tmp_path, VirtualLab(seed=10, timing=GUI_TEST_TIMING),
                                       auto_stop_s=30.0)
    hogs = []
    try:
        warning = window.findChild(type(window.trial.message), "lossWarning")
        repeat = window.findChild(type(window.trial.arm_button), "repeatTrial")
        qtbot.mouseClick(window.trial.arm_button, Qt.LeftButton)
        qtbot.mouseClick(window.trial.record_button, Qt.LeftButton)
        assert window.service.state == State.RECORDING and not warning.isVisible()
        hogs = [subprocess.Popen([sys.executable, "-c", hog]) for _ in range(4 * (os.cpu_count() or 2))]
        qtbot.waitUntil(warning.isVisible, timeout=30000)
        assert "the computer is too busy to keep up with it" in warning.text(), warning.text()
        assert "Close other programs" in warning.text() and repeat.isVisible()
    finally:
        for proc in hogs:
            proc.kill()
            proc.wait()
        window.shutdown()
        study.close()
