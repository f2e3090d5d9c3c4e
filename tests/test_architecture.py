"""core/ is pure (no Qt, no pyqtgraph, no app), its stages import one way and never the simulator (import-linter
contracts in pyproject.toml); the CLI starts without numpy, Qt or OpenCV."""

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def test_import_contract_holds():
    exe = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(exe), "--config", str(REPO / "pyproject.toml")], cwd=REPO, capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for contract in ("core is pure", "never imports the simulator", "data flows one way", "shared helpers"):
        assert contract in proc.stdout
    assert "4 kept, 0 broken" in proc.stdout


def test_core_does_not_load_qt():
    code = ("import sys, app.cli, core.analysis.estimation, core.geometry.dlt, core.study.store; "
            "sys.exit(any(m.startswith(('PySide6','pyqtgraph')) for m in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO).returncode == 0


def test_cli_loads_only_the_standard_library_until_a_command_runs():
    code = ("import sys, app.cli; app.cli.build_parser(); "
            "heavy = [m for m in ('numpy', 'cv2', 'scipy', 'numba', 'PySide6', 'sqlite3') if m in sys.modules]; "
            "print(heavy); sys.exit(bool(heavy))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_an_analysis_or_a_report_does_not_import_scipy_signal_or_stats():
    """With scipy 1.17 importing scipy.signal or scipy.stats parses hundreds of docstrings: 0.7 s of every
    command's and every analysis process's start-up, for one filter and one quantile written out instead."""
    code = ("import sys, core.analysis.trial, core.analysis.video_analysis, core.study.report_pdf, "
            "core.study.subject_stats, core.study.batch, core.analysis.pooled; "
            "heavy = [m for m in ('scipy.signal', 'scipy.stats') if m in sys.modules]; "
            "print(heavy); sys.exit(bool(heavy))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_a_study_command_or_a_csv_report_loads_no_analysis():
    """The study's store took the mass range from the analysis, and with it scipy.optimize and numba: 0.8 s of
    `anklecam subject add` (1.1 s in all). A study's subjects, trials and CSV report need neither; the pooled
    fit is imported when a fit is due."""
    code = ("import sys, core.study.store, core.study.report, app.cli; "
            "heavy = [m for m in ('scipy', 'numba', 'core.analysis.trial', 'core.analysis.pooled') "
            "if m in sys.modules]; print(heavy); sys.exit(bool(heavy))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_virtual_cameras_process_renders_without_scipy():
    """A virtual camera's process (two per app start) renders the subject, a trial its parent started and the
    rig with numpy and OpenCV: scipy's optimize and linalg, which only the DLT's fit needs, took half a second
    of each one's start. Seen from the outside: no scipy library is mapped into the camera's process."""
    code = ("import os, pathlib; from core.sim.lab import VirtualLab; from core.sim.lab_process import ProcessLabCamera\n"
            "lab = VirtualLab(seed=2); cam = ProcessLabCamera(lab, 0); cam.open(); cam.read()\n"
            "lab.start_trial(lab.scene_now() + 0.05); [cam.read() for _ in range(5)]; lab.set_scene('rig'); cam.read()\n"
            "kids = [p.parent for p in pathlib.Path('/proc').glob('[0-9]*/stat')\n"
            "        if p.read_text().rsplit(')', 1)[1].split()[1] == str(os.getpid())]\n"
            "mapped = [m for k in kids for m in (k / 'maps').read_text().splitlines() if '/scipy/' in m]\n"
            "cam.close(); print(len(kids), mapped[:3]); raise SystemExit(bool(mapped) or not kids)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_parser_choices_are_the_cores():
    import app.cli
    from core.analysis.estimation import METHODS
    from core.geometry.calibration_io import IMAGE_ORIGINS

    assert app.cli.METHODS == METHODS and app.cli.IMAGE_ORIGINS == IMAGE_ORIGINS


def test_every_stage_is_a_package_with_a_docstring():
    stages = ["capture", "markers", "geometry", "sway", "analysis", "study", "sim"]
    for stage in stages:
        init = REPO / "core" / stage / "__init__.py"
        assert init.is_file() and init.read_text().startswith('"""'), stage
    loose = sorted(p.stem for p in (REPO / "core").glob("*.py") if p.stem != "__init__")
    assert loose == ["api", "compiled", "errors", "files", "jsonutil", "private_folder", "processes", "tables"], loose


def test_the_tests_run_alone_are_the_gui_tests_that_make_test_runs_alone():
    """make test's second part runs `-m alone` in tests/test_gui.py only (collecting the whole suite again
    would cost seconds), several at a time but for the ones marked loads_the_machine, which run last by themselves:
    a test marked alone anywhere else would run in neither part, and one that loads the machine anywhere else
    would run beside the others."""
    import re
    elsewhere = [p.name for p in (REPO / "tests").glob("*.py")
                 if p.name != "test_gui.py" and re.search(r"mark\.alone\b", p.read_text(encoding="utf-8"))]
    assert not elsewhere, f"{elsewhere} mark tests alone: move them to tests/test_gui.py or widen the Makefile"
    makefile = (REPO / "Makefile").read_text(encoding="utf-8")
    assert '-m "alone and not loads_the_machine"' in makefile and '-m "alone and loads_the_machine" tests/test_gui.py' \
        in makefile
    hogs = [p.name for p in (REPO / "tests").glob("*.py")
            if p.name != "test_gui.py" and re.search(r"mark\.loads_the_machine\b", p.read_text(encoding="utf-8"))]
    assert not hogs, f"{hogs} mark tests loads_the_machine outside tests/test_gui.py: make test runs them beside others"
