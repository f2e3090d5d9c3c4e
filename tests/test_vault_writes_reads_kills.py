"""The vault, second pass (issue 36): every file is written through an exclusive temporary and a rename (a link at
the temporary's name is never written through, a failed write leaves nothing), every file of a study is read
without following links and only if it is a regular file (a FIFO never hangs a command), and a command killed
with -9, starved of disk or of a reader leaves a study that opens, with nothing half-done and no lock held.

Hangs and kills run in subprocesses with bounded timeouts: on the code before these fixes a FIFO hangs the
command (the timeout fails the test) and a killed batch leaves its workers holding the lock."""

import errno
import json
import os
import select
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from core.errors import DiskFullError, InputError, SessionError
from core.geometry.calibration_io import Calibration, save_calibration, write_dlt_csv
from core.sim.virtual_lab import paper_cameras
from core.study.report import write_subject_report
from core.study.report_pdf import write_subject_pdf
from core.study.store import IMPORT_INCOMPLETE, Study

REPO = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "app.cli"]
HANG_S = 30  # a command that takes longer than this on a FIFO hangs (the real ones take about a second)


def _cal():
    return Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()],
                       loo={"mean": 0.6, "sd": 0.3, "max": 1.7, "n": 280}, source="test")


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith("XDG_")}
    env.update(extra)
    return env


def _cli(*argv, timeout=HANG_S, **kw):
    return subprocess.run(CLI + [str(a) for a in argv], cwd=REPO, env=_env(), capture_output=True, text=True,
                          timeout=timeout, **kw)


def _python(code: str, *args, timeout=HANG_S, **kw):
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *map(str, args)], cwd=REPO, env=_env(),
                          capture_output=True, text=True, timeout=timeout, **kw)


FRAMES_CSV = "t_s,theta_rad,theta_model_rad,in_release_fit\n" + "".join(
    f"{i / 30:.4f},{0.02 * np.exp(-i / 30) * np.cos(i / 5):.6f},{0.02 * np.exp(-i / 30) * np.cos(i / 5):.6f},1\n"
    for i in range(90))


def _study_with_results(folder: Path, n: int = 2) -> Path:
    """A study with subject S01 and n accepted analysed trials, each with its result folder and frames.csv."""
    with Study(folder) as st:
        st.add_subject("S01", 75.0, 1.75)
        cal_id = st.add_calibration(_cal())
        for _ in range(n):
            t = st.new_trial("S01", calibration_id=cal_id)
            st.set_trial_state(t.id, "analysing", frames=90, drops=[0, 0])
            st.add_result(t.id, {"k": 1000.0, "k_se": 20.0, "k_s": 300.0, "k_s_se": 20.0, "b": 50.0, "b_se": 5.0,
                                    "h_m": 1.0, "frames": 90, "frames_missing": 0, "result_dir": "result"},
                          calibration_id=cal_id)
            st.review_trial(t.id, accepted=True)
            (Path(t.path) / "result").mkdir()
            (Path(t.path) / "result" / "frames.csv").write_text(FRAMES_CSV)
    return folder


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _tiny_video(path: Path, frames: int = 5) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    for i in range(frames):
        writer.write(np.full((48, 64, 3), 40 + i, np.uint8))
    writer.release()
    return path


# ---- writes -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["csv", "pdf"])
def test_a_report_never_writes_through_a_link_at_its_temporary_name(tmp_path, kind):
    study = _study_with_results(tmp_path / "S")
    video = Path(next((study / "trials" / "S01").iterdir())) / "cam0.avi"
    video.write_bytes(b"RIFF recorded frames")
    out = tmp_path / "out"
    out.mkdir()
    db_before = (study / "study.sqlite").read_bytes()
    target = out / f"r.{kind}"
    # the examples: r.csv.part -> the database, r.pdf.part -> a trial's video; and the old .tmp name
    (out / f"r.{kind}.part").symlink_to(study / "study.sqlite" if kind == "csv" else video)
    (out / f"r.{kind}.tmp").symlink_to(video)
    with Study(study, read_only=True) as st:
        (write_subject_report if kind == "csv" else write_subject_pdf)(st, "S01", target)
    assert (study / "study.sqlite").read_bytes() == db_before
    assert video.read_bytes() == b"RIFF recorded frames"
    assert (out / f"r.{kind}.part").is_symlink() and (out / f"r.{kind}.tmp").is_symlink()  # left as they were
    assert target.read_bytes().startswith(b"%PDF" if kind == "pdf" else "\ufeffAnkleCam".encode())
    assert _files(out) == sorted([f"r.{kind}", f"r.{kind}.part", f"r.{kind}.tmp"])  # no temporary left


@pytest.mark.parametrize("writer", ["calibration", "dlt-csv"])
def test_calibration_files_never_write_through_a_link_at_their_temporary_name(tmp_path, writer):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    path = tmp_path / ("cal.json" if writer == "calibration" else "cal.csv")
    path.with_name(path.name + ".tmp").symlink_to(victim)
    path.with_name(path.name + ".part").symlink_to(victim)
    if writer == "calibration":
        save_calibration(_cal(), path)
    else:
        write_dlt_csv(_cal(), path)
    assert victim.read_text() == "precious"
    assert path.stat().st_size > 100 and not path.is_symlink()
    assert len(list(tmp_path.iterdir())) == 4  # victim, the two links untouched, the file; no temporary


def test_a_failed_report_leaves_no_temporary(tmp_path, monkeypatch):
    study = _study_with_results(tmp_path / "S")
    out = tmp_path / "out"
    out.mkdir()
    from core.study import report

    def refuse(value):
        raise InputError("a cell that cannot be written")
    monkeypatch.setattr(report, "safe_cell", refuse)
    with Study(study, read_only=True) as st, pytest.raises(InputError, match="a cell that cannot be written"):
        write_subject_report(st, "S01", out / "r.csv")
    assert _files(out) == []


def test_a_refused_calibration_leaves_no_row_and_no_file(tmp_path):
    folder = tmp_path / "S"
    with Study(folder) as st:
        st.add_calibration(_cal())
        (folder / "calibrations" / "cal-0002.json").mkdir()  # where the next one goes: it cannot be written
        with pytest.raises(InputError, match="cannot write the calibration"):
            st.add_calibration(_cal())
        assert [r["id"] for r in st.db.execute("SELECT id FROM calibrations")] == [1]
    assert _files(folder / "calibrations") == ["cal-0001.json", "cal-0002.json"]  # no cal-0002.json.tmp


@pytest.mark.parametrize("bad", ["garbage", "image"])
def test_a_refused_analyze_into_a_study_files_no_calibration(tmp_path, capsys, bad):
    folder = tmp_path / "S"
    with Study(folder) as st:
        st.add_subject("S01", 75.0, 1.75)
    save_calibration(_cal(), tmp_path / "cal.json")
    videos = [tmp_path / "a.avi", tmp_path / "b.avi"]
    for v in videos:
        v.write_bytes(os.urandom(4000) if bad == "garbage" else b"\x89PNG\r\n\x1a\n" + bytes(100))
    for _ in range(2):
        code = main(["analyze", "--calibration", str(tmp_path / "cal.json"), "--video", str(videos[0]), "--video",
                     str(videos[1]), "--study", str(folder), "--subject", "S01"])
        assert code == 2
    with Study(folder) as st:
        assert st.trials() == [] and st.db.execute("SELECT count(*) FROM calibrations").fetchone()[0] == 0
    assert _files(folder / "calibrations") == [] and _files(folder / "trials" / "S01") == []


# ---- reads ------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_a_fifo_as_frames_csv_is_named_and_never_waited_on(tmp_path):
    study = _study_with_results(tmp_path / "S")
    for frames in (study / "trials" / "S01").glob("trial-*/result/frames.csv"):
        frames.unlink()
        os.mkfifo(frames)
    proc = _cli("report", "--study", study, "--subject", "S01", "--out", tmp_path / "r.csv")
    assert proc.returncode == 0, proc.stderr
    assert "frames.csv" in proc.stdout and "is a pipe (FIFO), not a regular file" in proc.stdout
    proc = _cli("report", "--study", study, "--subject", "S01", "--pdf", tmp_path / "r.pdf")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "r.pdf").read_bytes().startswith(b"%PDF")


@pytest.mark.slow
def test_a_fifo_as_a_studys_calibration_is_named_by_every_command(tmp_path):
    study = _study_with_results(tmp_path / "S", n=1)
    cal = study / "calibrations" / "cal-0001.json"
    cal.unlink()
    os.mkfifo(cal)
    trial = next((study / "trials" / "S01").iterdir())
    for name in ("cam0.avi", "cam1.avi"):
        _tiny_video(trial / name)
    proc = _cli("reanalyze", "--study", study, "--jobs", "1")  # the trial is skipped, saying why
    assert proc.returncode == 2 and "skipped: calibration file" in proc.stdout, proc.stdout + proc.stderr
    assert "cal-0001.json is a pipe (FIFO), not a regular file" in proc.stdout
    proc = _cli("report", "--study", study, "--subject", "S01", "--pdf", tmp_path / "r.pdf")
    assert proc.returncode == 0, proc.stderr
    code = _python("""
        import sys
        from core.study.store import Study
        with Study(sys.argv[1]) as st:
            st.calibration(1)
        """, study)
    assert code.returncode == 1 and "is a pipe (FIFO)" in code.stderr and "cal-0001.json" in code.stderr


@pytest.mark.slow
def test_a_fifo_given_as_a_calibration_or_video_is_refused(tmp_path):
    with Study(tmp_path / "S") as st:
        st.add_subject("S01", 75.0, 1.75)
    os.mkfifo(tmp_path / "cal.json")
    videos = [_tiny_video(tmp_path / "a.avi"), _tiny_video(tmp_path / "b.avi")]
    proc = _cli("analyze", "--calibration", tmp_path / "cal.json", "--video", videos[0], "--video", videos[1],
                "--study", tmp_path / "S", "--subject", "S01")
    assert proc.returncode == 2 and "cal.json is a pipe (FIFO), not a regular file" in proc.stderr, proc.stderr
    save_calibration(_cal(), tmp_path / "cal2.json")
    os.mkfifo(tmp_path / "c.avi")
    proc = _cli("analyze", "--calibration", tmp_path / "cal2.json", "--video", videos[0], "--video",
                tmp_path / "c.avi", "--study", tmp_path / "S", "--subject", "S01")
    assert proc.returncode == 2 and "not a regular file" in proc.stderr, proc.stderr
    with Study(tmp_path / "S") as st:
        assert st.trials() == []


def _recorded_trial(tmp_path):
    """A study with a trial recorded by the trial service (tiny videos, timestamps and marker logs), and the
    analysis request its stop handed over (live markers: its marker logs are read)."""
    from core.study.trials import TrialService

    study = Study(tmp_path / "S")
    study.add_subject("S01", 75.0, 1.75)
    study.add_calibration(_cal())
    service = TrialService(study)
    service.arm("S01")
    service.start_recording([((64, 48), 30.0)] * 2)
    request = service.stop_recording()
    folder = Path(service.trial.path)
    for k in range(2):
        _tiny_video(folder / f"cam{k}.avi")
        (folder / f"cam{k}.avi.timestamps.csv").write_text("index,t_capture_s\n" + "".join(
            f"{i},{i / 30:.4f}\n" for i in range(5)))
    return study, request, folder


@pytest.mark.parametrize("name", ["cam0.avi.markers.csv", "cam1.avi.timestamps.csv", "recording.json"])
@pytest.mark.slow
def test_a_fifo_in_a_trial_folder_is_named_not_waited_on(tmp_path, name):
    study, request, folder = _recorded_trial(tmp_path)
    study.close()
    (folder / name).unlink(missing_ok=True)
    os.mkfifo(folder / name)
    proc = _python("""
        import pickle, sys
        request = pickle.loads(bytes.fromhex(sys.argv[1]))
        request.run()
        """, __import__("pickle").dumps(request).hex())
    assert proc.returncode == 1 and f"{name} is a pipe (FIFO), not a regular file" in proc.stderr, proc.stderr


@pytest.mark.parametrize("name", ["cam0.avi", "cam1.avi.timestamps.csv", "cam0.avi.markers.csv"])
def test_a_link_in_a_trial_folder_is_refused_without_echoing_what_it_points_to(tmp_path, name):
    study, request, folder = _recorded_trial(tmp_path)
    study.close()
    outside = tmp_path / "outside"
    outside.mkdir()
    foreign = _tiny_video(outside / "other.avi") if name.endswith(".avi") else outside / "secret.csv"
    if not name.endswith(".avi"):
        foreign.write_text("root:x:0:0:root:/root:/bin/bash\n")
    (folder / name).unlink(missing_ok=True)
    (folder / name).symlink_to(foreign)
    with pytest.raises(InputError) as info:
        request.run()
    assert f"{name} is a symbolic link" in str(info.value) and "root:" not in str(info.value)
    assert not (request.out_dir).exists()  # nothing was analysed


def test_a_fifo_as_a_videos_timestamp_file_is_named_not_ignored(tmp_path):
    from core.capture.camera import VideoFileCamera

    video = _tiny_video(tmp_path / "cam0.avi")
    os.mkfifo(tmp_path / "cam0.avi.timestamps.csv")
    with pytest.raises(InputError, match="timestamps.csv is a pipe \\(FIFO\\), not a regular file"):
        VideoFileCamera(video).open()
    (tmp_path / "cam0.avi.timestamps.csv").unlink()
    (tmp_path / "cam0.avi.timestamps.csv").symlink_to(tmp_path / "gone.csv")
    with pytest.raises(InputError, match="timestamps.csv is a symbolic link to nothing"):
        VideoFileCamera(video).open()


# ---- killed, starved, locked ------------------------------------------------------------------------------


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _opens_within(folder: Path, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while True:
        try:
            Study(folder, create=False).close()
            return True
        except SessionError:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.2)


linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc; kills with signals")


@linux_only
@pytest.mark.slow
def test_a_forked_child_holds_no_copy_of_the_lock(tmp_path):
    """The mechanism under reanalyze's workers: a parent killed with -9 leaves no lock, however long the
    children it forked live on."""
    folder = tmp_path / "S"
    Study(folder).close()
    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        import os, sys, time
        from core.study.store import Study
        study = Study(sys.argv[1])
        if os.fork() == 0:
            time.sleep(60)
            os._exit(0)
        print("forked", flush=True)
        time.sleep(60)
        """), str(folder)], cwd=REPO, env=_env(), stdout=subprocess.PIPE, text=True)
    child = None
    try:
        assert proc.stdout.readline().strip() == "forked"
        child = _children(proc.pid)[0]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        assert _alive(child)  # the child lives on, yet holds nothing
        assert _opens_within(folder, 5)
    finally:
        if proc.poll() is None:
            proc.kill()
        if child is not None and _alive(child):
            os.kill(child, signal.SIGKILL)


@linux_only
def test_a_stale_lock_names_the_leftover_holding_it(tmp_path):
    folder = tmp_path / "S"
    Study(folder).close()
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        import fcntl, os, sys, time
        fd = os.open(sys.argv[1], os.O_RDWR)
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {sys.argv[2]}\\n".encode())  # as an older AnkleCam's orphaned worker holds it
        print("held", flush=True)
        time.sleep(60)
        """), str(folder / "study.lock"), str(gone.pid)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(SessionError) as info:
            Study(folder)
        message = str(info.value)
        assert f"AnkleCam process {gone.pid}, which is gone" in message and str(holder.pid) in message
        assert "nothing of the study is damaged" in message
    finally:
        holder.kill()
        holder.wait()
    assert _opens_within(folder, 5)


@pytest.fixture
def demo_trials(shared_demo):
    """Two virtual-lab recordings (videos, timestamps) and their calibration: the demo's (conftest)."""
    return shared_demo[0]


@pytest.mark.slow
@linux_only
def test_a_killed_reanalyze_leaves_the_study_unlocked_and_no_worker_behind(demo_trials, tmp_path):
    from core.geometry.calibration_io import load_calibration
    from core.study.trials import TrialService

    folder = tmp_path / "S"
    with Study(folder) as st:
        st.add_subject("S01", 75.0, 1.75)
        service = TrialService(st)
        for _ in range(2):
            request = service.import_recording("S01", [demo_trials / "cam0.avi", demo_trials / "cam1.avi"],
                                               load_calibration(demo_trials / "calibration.json"))
            service.analysis_failed(request, "not analysed yet")
            service.controller.next_trial()
    for attempt in range(2):  # the issue: 4 of 4 kills left the study locked for good
        proc = subprocess.Popen(CLI + ["reanalyze", "--study", str(folder), "--jobs", "2"], cwd=REPO, env=_env(),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        workers = []
        try:
            deadline = time.monotonic() + 120
            while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
                time.sleep(0.2)
                workers = [p for p in _children(proc.pid) if "python" in Path(f"/proc/{p}/comm").read_text()]
            assert len(workers) >= 2, "the batch never started its workers"
            time.sleep(1.0 + attempt)  # the workers are analysing
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
            assert _opens_within(folder, 10), "the killed batch left the study locked"
            deadline = time.monotonic() + 10
            while any(_alive(w) for w in workers) and time.monotonic() < deadline:
                time.sleep(0.2)
            assert not any(_alive(w) for w in workers), "the workers outlived the killed batch"
        finally:
            if proc.poll() is None:
                proc.kill()
            for w in workers:
                if _alive(w):
                    os.kill(w, signal.SIGKILL)
    with Study(folder) as st:
        assert [t.state for t in st.trials()] == ["failed", "failed"]  # nothing half-filed


KILL_AT = """
import os, signal, sys
from core.study import store
point = sys.argv[2]
if point == "migrate":
    def killed(self):
        os.kill(os.getpid(), signal.SIGKILL)
    store.Study._migrate = killed
elif point == "connect":
    real = store.sqlite3.connect
    def killed(*args, **kwargs):
        db = real(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGKILL)
    store.sqlite3.connect = killed
from app.cli import main
sys.exit(main(["subject", "add", "--study", sys.argv[1], "--id", "S01", "--mass-kg", "70", "--height-m", "1.7"]))
"""


@linux_only
@pytest.mark.parametrize("point", ["connect", "migrate"])
@pytest.mark.slow
def test_a_command_killed_while_it_creates_a_study_leaves_a_folder_that_opens(tmp_path, point):
    folder = tmp_path / "new study"
    proc = _python(KILL_AT, folder, point)
    assert proc.returncode == -signal.SIGKILL
    proc = _cli("subject", "add", "--study", folder, "--id", "S02", "--mass-kg", "70", "--height-m", "1.7")
    assert proc.returncode == 0, proc.stderr
    with Study(folder, create=False) as st:
        assert [s.id for s in st.subjects()] == ["S02"]
    assert sorted(p.name for p in folder.iterdir()) == ["study.lock", "study.sqlite"]  # no temporary left


@pytest.mark.parametrize("leftover", ["empty", "no tables"])
def test_a_database_that_never_held_data_is_built_again(tmp_path, leftover):
    """What an older AnkleCam left when killed while creating a study."""
    folder = tmp_path / "S"
    folder.mkdir()
    if leftover == "empty":
        (folder / "study.sqlite").write_bytes(b"")
    else:
        db = sqlite3.connect(folder / "study.sqlite")
        db.execute("PRAGMA journal_mode=WAL")
        db.close()
    with pytest.raises(InputError, match="no data were ever in it. Nothing is lost") if leftover == "empty" \
            else pytest.raises(InputError, match="not an AnkleCam study"):
        Study(folder, read_only=True)
    with Study(folder) as st:
        st.add_subject("S01", 70.0, 1.7)
    with Study(folder, read_only=True) as st:
        assert [s.id for s in st.subjects()] == ["S01"]


@linux_only
@pytest.mark.slow
def test_two_commands_creating_one_study_at_once_never_call_it_empty(tmp_path):
    for pair in range(3):
        folder = tmp_path / f"new-{pair}"
        procs = [subprocess.Popen(CLI + ["subject", "add", "--study", str(folder), "--id", sid, "--mass-kg", "70",
                                         "--height-m", "1.7"], cwd=REPO, env=_env(), stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True) for sid in ("S01", "S02")]
        results = [p.communicate(timeout=60) + (p.returncode,) for p in procs]
        added = {sid for sid, (_, err, code) in zip(("S01", "S02"), results) if code == 0}
        for _, err, code in results:
            assert code == 0 or "open in another AnkleCam window or process" in err, err
        with Study(folder, create=False) as st:
            assert {s.id for s in st.subjects()} == added and added


SLOW_CREATION = """
import os, sys, time
from core.study import store
real = store.sqlite3.connect
def slow(*args, **kwargs):  # paused right after the database file is made, before anything is in it
    db = real(*args, **kwargs)
    print("creating", flush=True)
    deadline = time.monotonic() + 60
    while not os.path.exists(sys.argv[2]) and time.monotonic() < deadline:  # a second command comes meanwhile
        time.sleep(0.05)
    store.sqlite3.connect = real
    return db
store.sqlite3.connect = slow
from app.cli import main
sys.exit(main(["subject", "add", "--study", sys.argv[1], "--id", "S01", "--mass-kg", "70", "--height-m", "1.7"]))
"""


@linux_only
@pytest.mark.slow
def test_a_second_command_while_a_study_is_being_created_is_told_to_wait_not_to_restore(tmp_path):
    folder = tmp_path / "new"
    go_on = tmp_path / "go on"
    first = subprocess.Popen([sys.executable, "-c", SLOW_CREATION, str(folder), str(go_on)], cwd=REPO, env=_env(),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert first.stdout.readline().strip() == "creating"
        second = _cli("subject", "add", "--study", folder, "--id", "S02", "--mass-kg", "70", "--height-m", "1.7")
        assert second.returncode == 2 and "open in another AnkleCam window or process" in second.stderr, \
            second.stderr
        go_on.touch()
        assert first.wait(timeout=60) == 0, first.stderr.read()
    finally:
        if first.poll() is None:
            first.kill()
    with Study(folder, create=False) as st:
        assert [s.id for s in st.subjects()] == ["S01"]


COPY_KILLED = """
import os, shutil, signal, sys
def half_then_killed(src, dst, *args, **kwargs):
    if hasattr(src, "read"):  # copyfileobj(source, destination)
        dst.write(src.read(1000))
        dst.flush()
    else:  # copyfile(source path, destination path)
        with open(src, "rb") as a, open(dst, "wb") as b:
            b.write(a.read(1000))
    os.kill(os.getpid(), signal.SIGKILL)
shutil.copyfileobj = half_then_killed
shutil.copyfile = half_then_killed
from app.cli import main
a, b = sys.argv[3], sys.argv[4]
sys.exit(main(["analyze", "--calibration", sys.argv[2], "--video", a, "--video", b, "--study", sys.argv[1],
               "--subject", "S01"]))
"""


@linux_only
@pytest.mark.slow
def test_a_command_killed_while_copying_videos_leaves_no_ghost_trial(tmp_path):
    folder = tmp_path / "S"
    with Study(folder) as st:
        st.add_subject("S01", 75.0, 1.75)
    save_calibration(_cal(), tmp_path / "cal.json")
    videos = [_tiny_video(tmp_path / "a.avi", 30), _tiny_video(tmp_path / "b.avi", 30)]
    proc = _python(COPY_KILLED, folder, tmp_path / "cal.json", *videos)
    assert proc.returncode == -signal.SIGKILL
    with Study(folder, read_only=True) as st:  # before any recovery: the row says what it is
        assert [(t.state, t.reason) for t in st.trials()] == [("recording", IMPORT_INCOMPLETE)]
    with Study(folder) as st:
        assert st.trials() == [] and st.recovered == []  # not a recording cut off: a copy that never finished
    assert _files(folder / "trials" / "S01") == []


def test_a_full_disk_at_filing_is_named_and_keeps_nothing_half_done(tmp_path):
    folder = tmp_path / "S"
    with Study(folder) as st:
        st.add_subject("S01", 75.0, 1.75)
        cal_id = st.add_calibration(_cal())
        trial = st.new_trial("S01", calibration_id=cal_id)
        st.set_trial_state(trial.id, "analysing")
        pages = st.db.execute("PRAGMA page_count").fetchone()[0]
        st.db.execute(f"PRAGMA max_page_count = {pages}")  # SQLite's own full disk: SQLITE_FULL
        summary = {"k": 1000.0, "error": None, "big": "x" * 200_000}
        with pytest.raises(DiskFullError) as info:
            st.add_result(trial.id, summary, calibration_id=cal_id)
        message = str(info.value)
        assert "is full" in message and "free some space" in message and "do not restore a backup" in message
        assert st.results_history(trial.id) == [] and st.trial(trial.id).state == "analysing"


def test_a_full_disk_while_copying_videos_is_named_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    import shutil

    folder = tmp_path / "S"
    with Study(folder) as st:
        st.add_subject("S01", 75.0, 1.75)
    save_calibration(_cal(), tmp_path / "cal.json")
    videos = [_tiny_video(tmp_path / "a.avi"), _tiny_video(tmp_path / "b.avi")]

    def no_space(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(shutil, "copyfileobj", no_space)
    monkeypatch.setattr(shutil, "copyfile", no_space)
    code = main(["analyze", "--calibration", str(tmp_path / "cal.json"), "--video", str(videos[0]), "--video",
                 str(videos[1]), "--study", str(folder), "--subject", "S01"])
    err = capsys.readouterr().err
    assert code == 2 and "is full" in err and "free some space" in err and "unexpected" not in err, err
    with Study(folder) as st:
        assert st.trials() == [] and st.db.execute("SELECT count(*) FROM calibrations").fetchone()[0] == 0
    assert _files(folder / "trials" / "S01") == [] and _files(folder / "calibrations") == []


WRITE_UNDER_LIMIT = """
import resource, sys
from core.study.store import Study
from core.study.report import write_subject_report
from core.study.report_pdf import write_subject_pdf
with Study(sys.argv[1], read_only=True) as st:
    resource.setrlimit(resource.RLIMIT_FSIZE, (2000, resource.RLIM_INFINITY))  # as a disk with 2 kB left
    (write_subject_pdf if sys.argv[3] == "pdf" else write_subject_report)(st, "S01", sys.argv[2])
"""


@linux_only
@pytest.mark.parametrize("kind", ["pdf", "csv"])
@pytest.mark.slow
def test_a_report_onto_a_full_disk_is_named_and_leaves_nothing(tmp_path, kind):
    study = _study_with_results(tmp_path / "S")
    out = tmp_path / "out"
    out.mkdir()
    proc = _python(WRITE_UNDER_LIMIT, study, out / f"r.{kind}", kind, timeout=120)
    assert proc.returncode == 1
    last = proc.stderr.strip().splitlines()[-1]
    assert "DiskFullError" in last and "is full" in last and "ulimit -f" in last, proc.stderr
    assert "Error -2" not in last
    assert _files(out) == []


@linux_only
@pytest.mark.slow
def test_a_read_only_command_on_a_full_disk_is_not_told_to_restore_a_backup(tmp_path):
    study = _study_with_results(tmp_path / "S")
    proc = subprocess.run(CLI + ["report", "--study", str(study), "--subject", "S01", "--out", str(tmp_path / "r.csv")],
                          cwd=REPO, env=_env(), capture_output=True, text=True, timeout=120,
                          preexec_fn=lambda: __import__("resource").setrlimit(
                              __import__("resource").RLIMIT_FSIZE, (0, __import__("resource").RLIM_INFINITY)))
    assert proc.returncode == 2
    assert "is full" in proc.stderr and "restore it from a backup" not in proc.stderr, proc.stderr
    assert not (tmp_path / "r.csv").exists()


@linux_only
@pytest.mark.slow
def test_a_blocked_output_holds_no_lock(tmp_path):
    folder = tmp_path / "S"
    with Study(folder) as st:
        for n in range(600):  # well over a pipe's 64 kB of listing
            st.add_subject(f"S{n:03d}", 70.0, 1.7, "a note of some length to fill the pipe " * 3)
    reader_never_reads = subprocess.Popen(CLI + ["subject", "list", "--study", str(folder), "--json"], cwd=REPO,
                                          env=_env(), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    try:
        ready, _, _ = select.select([reader_never_reads.stdout], [], [], 60)
        assert ready, "the listing never started"
        time.sleep(0.5)
        assert reader_never_reads.poll() is None  # still blocked on its output
        proc = _cli("subject", "add", "--study", folder, "--id", "T01", "--mass-kg", "70", "--height-m", "1.7")
        assert proc.returncode == 0, proc.stderr
    finally:
        reader_never_reads.kill()
        reader_never_reads.wait()
    proc = _cli("subject", "list", "--study", folder, "--json")
    assert len(json.loads(proc.stdout)["subjects"]) == 601


def test_a_full_disk_while_the_analysis_writes_its_result_leaves_no_half_result(tmp_path, monkeypatch):
    from core.study import trials as trials_module

    study, request, folder = _recorded_trial(tmp_path)

    def writes_half_then_full(calibration, videos, *, out_dir, **kwargs):
        Path(out_dir).mkdir()
        (Path(out_dir) / "frames.csv").write_text("t_s,theta_rad\n0,0\n")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(Path(out_dir) / "result.json"))
    monkeypatch.setattr(trials_module, "analyse_videos", writes_half_then_full)
    with pytest.raises(DiskFullError, match="the trial's result could not be written"):
        request.run()
    assert not request.out_dir.exists()
    study.close()


def test_a_full_disk_under_analyze_out_is_named_not_unexpected(tmp_path, capsys, monkeypatch):
    from core.analysis import video_analysis

    save_calibration(_cal(), tmp_path / "cal.json")
    videos = [_tiny_video(tmp_path / "a.avi"), _tiny_video(tmp_path / "b.avi")]

    def no_space(*args, out_dir, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(Path(out_dir) / "frames.csv"))
    monkeypatch.setattr(video_analysis, "analyse_videos", no_space)
    code = main(["analyze", "--calibration", str(tmp_path / "cal.json"), "--video", str(videos[0]), "--video",
                 str(videos[1]), "--mass", "75", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and "is full" in err and "frames.csv could not be written" in err, err
    assert "unexpected" not in err and "free some space" in err
