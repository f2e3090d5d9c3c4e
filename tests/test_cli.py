import json
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from app.cli import main
from core.errors import InputError
from oracles import paper_synthetic_record
from core.geometry.rig import load_rig
from core.sim.virtual_lab import paper_cameras


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def points_csvs(tmp_path):
    rng = np.random.default_rng(11)
    X, ids = load_rig().corners()
    paths, p2d = [], []
    for c, cam in enumerate(paper_cameras()):
        x = cam.project(X) + rng.normal(0, 0.1, (len(X), 2))
        path = tmp_path / f"cam{c}.csv"
        path.write_text("point,X,Y,Z,x,y\n" + "".join(
            f"{i},{a},{b},{z},{u},{v}\n" for i, (a, b, z), (u, v) in zip(ids, X, x)))
        paths.append(path)
        p = tmp_path / f"p{c}.csv"
        p.write_text("point,x,y\n" + "".join(f"{i},{u},{v}\n" for i, (u, v) in zip(ids[:5], x[:5])) +
                     ("ghost,,\n" if c == 0 else ""))
        p2d.append(p)
    return paths, p2d, X


@pytest.mark.slow
def test_calibrate_and_triangulate(points_csvs, tmp_path, capsys):
    paths, p2d, X = points_csvs
    out_file = tmp_path / "cal.json"
    code, out, err = run(capsys, "calibrate", "--points", str(paths[0]), "--points", str(paths[1]),
                         "--out", str(out_file), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert len(doc["cameras"]) == 2 and len(doc["cameras"][0]["dlt"]) == 11
    assert doc["cameras"][0]["rms_px"] < 0.2 and doc["loo"]["mean"] < 1.0 and doc["loo"]["n"] == 468
    assert out_file.exists()
    code, out, err = run(capsys, "triangulate", "--calibration", str(out_file), "--points2d", str(p2d[0]),
                         "--points2d", str(p2d[1]), "--json")
    assert code == 0, err
    pts = json.loads(out)["points"]
    got = np.array([[p["X"], p["Y"], p["Z"]] for p in pts[:5]])
    np.testing.assert_allclose(got, X[:5], atol=3.0)
    assert pts[5]["point"] == "ghost" and pts[5]["X"] is None
    # the same through a DLTdv-style (bottom-left) coefficient CSV
    csv_file = tmp_path / "coefs.csv"
    code, _, err = run(capsys, "calibrate", "--points", str(paths[0]), "--points", str(paths[1]),
                       "--dlt-csv", str(csv_file), "--image-origin", "bottom-left", "--image-height", "480")
    assert code == 0, err
    # --image-origin describes the coefficient file; image points stay in AnkleCam's top-left convention
    code, out, err = run(capsys, "triangulate", "--calibration", str(csv_file), "--image-origin", "bottom-left",
                         "--image-height", "480", "--points2d", str(p2d[0]), "--points2d", str(p2d[1]),
                         "--json")
    assert code == 0, err
    got2 = np.array([[p["X"], p["Y"], p["Z"]] for p in json.loads(out)["points"][:5]])
    np.testing.assert_allclose(got2, got, atol=1e-6)


def test_fit_json(tmp_path, capsys):
    t, y, truth = paper_synthetic_record(0, 0.002)
    path = tmp_path / "angle.csv"
    path.write_text("t_s,theta_rad,omega_rad_s\n" + "".join(f"{a},{b},{c}\n" for a, (b, c) in zip(t, y)))
    code, out, err = run(capsys, "fit", str(path), "--inertia", "100", "--mass", "80", "--h-m", "1",
                         "--measure", "theta+omega", "--json")
    assert code == 0, err
    r = json.loads(out)
    for key in ("b", "b_se", "k_s", "k_s_se", "theta_f", "zeta", "omega_n", "iterations", "converged", "k",
                "k_freq", "k_freq_corrected"):
        assert key in r
    assert r["k"] == pytest.approx(1000, rel=0.01)


@pytest.mark.parametrize("argv, match", [
    (["fit", "missing.csv", "--inertia", "100"], "does not exist"),
    (["fit", "{angle}", "--mass", "-5", "--h-m", "1"], "mass"),
    (["fit", "{angle}"], "--inertia"),
    (["fit", "{angle}", "--mass", "80"], "--h-m"),
    (["fit", "{backwards}", "--inertia", "100"], "backwards"),
    (["fit", "{nan_time}", "--inertia", "100"], "line 3: 't_s' holds 'nan'"),
    (["fit", "{angle}", "--inertia", "100", "--measure", "theta+omega"], "omega"),
    (["calibrate", "--points", "{few}"], "at least 6"),
    (["calibrate", "--points", "{coplanar}"], "coplanar"),
    (["triangulate", "--calibration", "{broken}", "--points2d", "{few}"], "JSON|rows"),
    (["nonsense"], "invalid choice"),
])
def test_errors_exit_2_with_one_line(tmp_path, capsys, argv, match):
    files = {
        "angle": "t_s,theta_rad\n" + "".join(f"{i * 0.1},{0.1 * np.exp(-i / 20)}\n" for i in range(40)),
        "backwards": "t_s,theta_rad\n0,0.1\n0.2,0.1\n0.1,0.1\n",
        "nan_time": "t_s,theta_rad\n0,0.1\nnan,0.1\n0.2,0.1\n",
        "few": "point,X,Y,Z,x,y\n" + "".join(f"{i},{i},{i * i},{i ** 3},{i},{i}\n" for i in range(4)),
        "coplanar": "point,X,Y,Z,x,y\n" + "".join(f"{i},{i % 3},{i // 3},0,{i},{i * 2 % 7}\n" for i in range(9)),
        "broken": "{\"format\": ",
    }
    args = []
    for a in argv:
        if a.startswith("{"):
            name = a.strip("{}")
            p = tmp_path / f"{name}.csv"
            p.write_text(files[name])
            a = str(p)
        args.append(a)
    code, out, err = run(capsys, *args)
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert __import__("re").search(match, err), err


def test_console_script_runs_as_a_process(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "app.cli", "fit", str(tmp_path / "x.csv"), "--inertia", "1"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.startswith("anklecam: error:")


@pytest.fixture
def demo_run(shared_demo):
    """`anklecam demo --out DIR --json`: the folder and the report it printed (made once per run, conftest)."""
    return shared_demo


@pytest.mark.slow
def test_demo_recovers_the_virtual_lab_truth(demo_run):
    out, rep = demo_run
    assert rep["simulated"] is True
    assert rep["calibration"]["loo_mean_mm"] < 1.0
    assert rep["calibration"]["boards_found"] == [8, 8]
    est, tr = rep["estimate"], rep["truth"]
    assert abs(est["k"] / tr["k"] - 1) < 0.01
    assert abs(est["k_s"] / tr["k_s"] - 1) < 0.05 and abs(est["b"] / tr["b"] - 1) < 0.05
    assert abs(est["b"] - tr["b"]) < 3 * est["b_se"]
    assert est["h_m"] == pytest.approx(tr["h_m"], abs=0.005)
    for name in ("calibration.json", "frames.csv", "result.json", "theta.png", "passes.png", "cam0.avi",
                 "cam1.avi", "cam0.avi.timestamps.csv", "truth.json", "demo.json"):
        assert (out / name).exists(), name


@pytest.mark.slow
def test_analyze_the_demo_videos(demo_run, capsys, tmp_path):
    out, rep = demo_run
    code, text, err = run(capsys, "analyze", "--calibration", str(out / "calibration.json"), "--video",
                          str(out / "cam0.avi"), "--video", str(out / "cam1.avi"), "--mass", "75", "--out",
                          str(tmp_path / "again"), "--json")
    assert code == 0, err
    res = json.loads(text)
    for key in ("k", "k_s", "b", "k_se", "k_s_se", "b_se", "h_m", "inertia_kgm2", "theta_f", "zeta", "omega_n",
                "k_freq", "t_recoil_s", "frames", "frames_missing"):
        assert key in res
    assert res["k"] == pytest.approx(rep["estimate"]["k"], rel=1e-9)
    # camera 1's track is interpolated to camera 0's times, which correlates the angle's error over about a
    # frame: the fit models it and says so
    assert 0.1 < res["slow_error"]["slow_fraction"] < 1 and 0 < res["slow_error"]["time_constant_s"] < 0.1
    assert (tmp_path / "again" / "frames.csv").exists()
    # the angle's MJPG error tied to the angle is allowed for in the intervals, and the text says so as the JSON does
    code, printed, err = run(capsys, "analyze", "--calibration", str(out / "calibration.json"), "--video",
                             str(out / "cam0.avi"), "--video", str(out / "cam1.avi"), "--mass", "75")
    tau = res["theta_distortion"]["tau_mrad"]
    assert 0 < tau <= 1.0 and f"angle error tied to the angle itself (video compression): SD {tau:.2f} mrad" in printed
    # the trial's own angle record through `fit`: the same estimator, the same b and k_s (issue 32); frames.csv
    # keeps 6 significant digits of theta
    code, text, err = run(capsys, "fit", str(tmp_path / "again" / "frames.csv"), "--mass", "75", "--h-m",
                          repr(res["h_m"]), "--json")
    assert code == 0, err
    fitted = json.loads(text)
    assert fitted["estimator"] == res["estimator"] == "release model"
    for q in ("b", "k_s", "k"):
        assert fitted[q] == pytest.approx(res[q], rel=2e-3), q


@pytest.mark.slow
def test_analyze_error_paths(capsys, tmp_path, demo_run):
    out, _ = demo_run
    code, _, err = run(capsys, "analyze", "--calibration", str(out / "calibration.json"), "--video",
                       str(tmp_path / "none.avi"), "--video", str(out / "cam1.avi"), "--mass", "75")
    assert code == 2 and "does not exist" in err
    code, _, err = run(capsys, "analyze", "--calibration", str(out / "calibration.json"), "--video",
                       str(out / "cam0.avi"), "--video", str(out / "cam1.avi"), "--mass", "-3")
    assert code == 2 and "mass" in err
    code, _, err = run(capsys, "analyze", "--calibration", str(out / "calibration.json"), "--video",
                       str(out / "cam0.avi"), "--video", str(out / "cam1.avi"), "--mass", "300")
    assert code == 2 and "outside 20-250 kg" in err
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"\x00" * 5000)
    code, _, err = run(capsys, "analyze", "--calibration", str(out / "calibration.json"), "--video", str(junk),
                       "--video", str(out / "cam1.avi"), "--mass", "75")
    assert code == 2 and "not a video" in err


def test_markers_command(capsys, tmp_path):
    import cv2
    from core.sim.lab import VirtualLab, VirtualLabCamera
    with VirtualLabCamera(VirtualLab(seed=2), 0) as cam:
        frame = cam.read()
    path = tmp_path / "frame one.png"
    cv2.imwrite(str(path), frame.image)
    code, out, err = run(capsys, "markers", str(path), "--json")
    assert code == 0, err
    markers = json.loads(out)["markers"]
    assert len(markers) == 2 and {"x", "y", "area_px"} <= set(markers[0])
    code, out, err = run(capsys, "markers", str(path), "--hsv", "1,2,3")
    assert code == 2 and "six numbers" in err
    code, out, err = run(capsys, "markers", str(tmp_path / "nope.png"))
    assert code == 2 and "does not exist" in err
    (tmp_path / "text.png").write_text("not an image")
    code, out, err = run(capsys, "markers", str(tmp_path / "text.png"))
    assert code == 2 and "not an image" in err


@pytest.mark.slow
def test_calibrate_rig_from_images(capsys, tmp_path, rig_views):
    import cv2
    lab, views = rig_views
    args = ["calibrate-rig"]
    for c, frames in enumerate(views):
        paths = []
        for i, img in enumerate(frames[:2]):
            p = tmp_path / f"cam{c}_{i}.png"
            cv2.imwrite(str(p), img)
            paths.append(str(p))
        args += ["--camera", *paths]
    code, out, err = run(capsys, *args, "--out", str(tmp_path / "cal.json"), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["loo"]["mean"] < 1.0 and doc["boards_missing"] == [[], []]
    code, out, err = run(capsys, "calibrate-rig", "--camera", args[2], "--out", str(tmp_path / "c2.json"))
    assert code == 2 and "two cameras" in err


def test_boards_command(capsys, tmp_path):
    code, out, err = run(capsys, "boards", "--out", str(tmp_path / "print"), "--json")
    assert code == 0, err
    files = json.loads(out)["files"]
    assert len(files) == 1  # all eight boards of the paper's rig share one design
    svg = open(files[0], encoding="utf-8").read()
    assert 'width="' in svg and "mm" in svg and "100 mm" in svg
    assert svg.count("<rect") == 1 + 24 + 1  # page, 24 black squares of 6x8, the check bar


@pytest.mark.slow
def test_study_from_the_cli(demo_run, capsys, tmp_path):
    from core.analysis.c3d_export import read_c3d_points
    from core.study.store import Study
    from test_trc_export import read_trc
    out, rep = demo_run
    study = tmp_path / "my study"
    with Study(study) as st:
        st.add_subject("S01", 75.0, 1.75)
    code, text, err = run(capsys, "analyze", "--calibration", str(out / "calibration.json"), "--video",
                          str(out / "cam0.avi"), "--video", str(out / "cam1.avi"), "--study", str(study),
                          "--subject", "S01", "--json")
    assert code == 0, err
    filed = json.loads(text)
    assert filed["trial"]["number"] == 1
    rate, labels, pts = read_c3d_points(filed["files"]["c3d"])
    assert labels == ["ANKLE", "COG"] and rate == pytest.approx(30.0, rel=0.02) and len(pts) == filed["frames"]
    header, names, _, _, xyz = read_trc(Path(filed["files"]["trc"]))  # the same markers, for OpenSim
    assert names == labels and float(header["DataRate"]) == pytest.approx(rate, rel=1e-5)
    seen = pts[..., 3] >= 0
    np.testing.assert_allclose(xyz[seen], pts[..., :3][seen], rtol=1e-5, atol=1e-3)
    assert np.isnan(xyz[~seen]).all()
    code, text, err = run(capsys, "reanalyze", "--study", str(study), "--jobs", "1", "--json")
    assert code == 0, err
    assert json.loads(text)["reanalysed"] == 1
    code, text, err = run(capsys, "report", "--study", str(study), "--subject", "S01", "--out",
                          str(tmp_path / "r.csv"), "--json")
    assert code == 0, err
    assert json.loads(text)["trials"] == 1
    code, text, err = run(capsys, "report", "--study", str(study), "--subject", "S01", "--pdf",
                          str(tmp_path / "r.pdf"))
    assert code == 0, err
    assert (tmp_path / "r.pdf").read_bytes().startswith(b"%PDF")
    assert "pooled over accepted trials: a pooled estimate needs 2 or more accepted trials" in text
    assert f"written {tmp_path / 'r.pdf'}" in text
    with Study(study) as st:
        assert len(st.results_history(1)) == 2
    code, text, err = run(capsys, "report", "--study", str(tmp_path / "none"), "--subject", "S01", "--out",
                          str(tmp_path / "r2.csv"))
    assert code == 2 and "does not exist" in err
    code, text, err = run(capsys, "analyze", "--calibration", str(out / "calibration.json"), "--video",
                          str(out / "cam0.avi"), "--video", str(out / "cam1.avi"), "--study", str(study))
    assert code == 2 and "go together" in err
    # the text says where the trial went (it once said "in None") and gives the intervals
    code, text, err = run(capsys, "analyze", "--calibration", str(out / "calibration.json"), "--video",
                          str(out / "cam0.avi"), "--video", str(out / "cam1.avi"), "--study", str(study),
                          "--subject", "S01")
    assert code == 0, err
    assert f"filed as trial 2 of subject S01 in the study {study}" in text and "None" not in text
    assert "95 % CI" in text and text.startswith("effective stiffness from hold-and-release")
    assert "% of it correlated over time (time constant 0.0" in text and "fitted with the model" in text
    report = (tmp_path / "r.csv").read_text(encoding="utf-8-sig")
    assert "k_ci95_low_Nm_per_rad,k_ci95_high_Nm_per_rad" in report and "determined" in report


@pytest.mark.slow
@pytest.mark.parametrize("bad", ["empty", "image", "missing", "folder"])
def test_a_refused_analyze_into_a_study_leaves_no_trial(demo_run, capsys, tmp_path, bad):
    from core.study.store import Study
    out, _ = demo_run
    study = tmp_path / "st"
    with Study(study) as st:
        st.add_subject("S01", 75.0, 1.75)
    video = tmp_path / "cam1.avi"
    if bad == "empty":
        video.write_bytes(b"")
    elif bad == "image":
        import cv2
        cv2.imwrite(str(tmp_path / "x.png"), np.zeros((48, 64, 3), np.uint8))
        (tmp_path / "x.png").rename(video)
    elif bad == "folder":
        video.mkdir()
    code, text, err = run(capsys, "analyze", "--calibration", str(out / "calibration.json"), "--video",
                          str(out / "cam0.avi"), "--video", str(video), "--study", str(study), "--subject", "S01")
    assert code == 2 and err.count("\n") == 1 and "error" in err, err
    with Study(study) as st:
        assert st.trials() == []
    assert not (study / "trials" / "S01" / "trial-001").exists()


def test_the_same_input_twice_is_refused(points_csvs, capsys, tmp_path):
    first = points_csvs[0][0]
    code, text, err = run(capsys, "calibrate", "--points", str(first), "--points", str(first))
    assert code == 2 and "the same image points" in err and err.count("\n") == 1, err
    from core.analysis.video_analysis import analyse_videos
    from core.geometry.calibration_io import Calibration
    from core.sim.virtual_lab import paper_cameras
    cal = Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()])
    video = tmp_path / "cam0.avi"
    video.write_bytes(b"x")
    with pytest.raises(InputError, match="same video was given for two cameras"):
        analyse_videos(cal, [video, tmp_path / "." / "cam0.avi"], mass_kg=75.0)


def test_library_noise_stays_off_the_terminal():
    """`anklecam cameras` probes devices that are not there; OpenCV's own WARN lines (16 of them without a webcam)
    must not reach the terminal, whatever the answer."""
    import os
    env = {k: v for k, v in os.environ.items() if not k.startswith("OPENCV_")}
    proc = subprocess.run([sys.executable, "-m", "app.cli", "cameras"], capture_output=True, text=True, env=env,
                          cwd=Path(__file__).resolve().parents[1], timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "WARN" not in proc.stdout + proc.stderr and proc.stderr == "", proc.stderr


@pytest.mark.slow
def test_a_damaged_video_gives_one_line_not_the_decoders_noise(tmp_path):
    """FFmpeg's decoder prints a line per damaged frame (67 for one corrupted trial) unless it is quietened;
    the CLI's answer is one line of its own."""
    from core.capture.camera import Frame, VideoRecorder
    from core.geometry.calibration_io import Calibration, save_calibration
    rng = np.random.default_rng(8)
    for k in range(2):
        rec = VideoRecorder(tmp_path / f"cam{k}.avi")
        for i in range(60):
            rec.write(Frame(k, i, 5 + i / 30, rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)))
        rec.close()
    data = bytearray((tmp_path / "cam0.avi").read_bytes())
    for i in rng.integers(20_000, len(data), 4000):
        data[i] = rng.integers(0, 256)
    (tmp_path / "cam0.avi").write_bytes(bytes(data))
    save_calibration(Calibration(cameras=[c.as_dlt_camera() for c in paper_cameras()]), tmp_path / "cal.json")
    env = {k: v for k, v in __import__("os").environ.items() if not k.startswith("OPENCV_")}
    proc = subprocess.run([sys.executable, "-m", "app.cli", "analyze", "--calibration", str(tmp_path / "cal.json"),
                           "--mass", "75", "--video", str(tmp_path / "cam0.avi"), "--video", str(tmp_path / "cam1.avi")],
                          capture_output=True, text=True, env=env, cwd=Path(__file__).resolve().parents[1], timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.startswith("anklecam: error: ") and proc.stderr.count("\n") == 1, proc.stderr


def test_fit_uses_the_omega_column_when_the_record_has_one(tmp_path, capsys):
    """--measure auto (the default) takes theta and omega when the file has both, and says so; the result is
    the one --measure theta+omega gives, not the theta-only one."""
    t, y, _ = paper_synthetic_record(3, 0.02)
    path = tmp_path / "angle.csv"
    path.write_text("t_s,theta_rad,omega_rad_s\n" + "".join(f"{a},{b},{c}\n" for a, (b, c) in zip(t, y)))
    code, out, err = run(capsys, "fit", str(path), "--inertia", "100")
    assert code == 0, err
    assert "measured theta and omega" in out
    auto = json.loads(run(capsys, "fit", str(path), "--inertia", "100", "--json")[1])
    both = json.loads(run(capsys, "fit", str(path), "--inertia", "100", "--measure", "theta+omega", "--json")[1])
    alone = json.loads(run(capsys, "fit", str(path), "--inertia", "100", "--measure", "theta", "--json")[1])
    assert auto["measure"] == "theta+omega" and auto["b"] == both["b"] and auto["b"] != alone["b"]
    assert auto["b_ci95"][0] < auto["b"] < auto["b_ci95"][1]


def test_subjects_are_added_listed_and_edited_from_the_command_line(tmp_path, capsys):
    study = tmp_path / "clinic study"
    code, text, err = run(capsys, "subject", "add", "--study", str(study), "--id", "S01", "--mass-kg", "72.5",
                          "--height-m", "1.78", "--notes", "left ankle")
    assert code == 0, err
    assert text.strip() == "S01: 72.5 kg, 1.78 m, left ankle added"
    code, text, err = run(capsys, "subject", "add", "--study", str(study), "--id", "S02", "--mass-kg", "80")
    assert code == 2 and "needs --mass-kg and --height-m" in err and "no default" in err
    code, text, err = run(capsys, "subject", "add", "--study", str(study), "--id", "S01", "--mass-kg", "80",
                          "--height-m", "1.7")
    assert code == 2 and "already exists" in err
    code, text, err = run(capsys, "subject", "add", "--study", str(study), "--id", "../x", "--mass-kg", "80",
                          "--height-m", "1.7")
    assert code == 2 and "ID" in err
    code, text, err = run(capsys, "subject", "edit", "--study", str(study), "--id", "S01", "--mass-kg", "74")
    assert code == 0, err
    assert "74 kg, 1.78 m, left ankle updated" in text and "reanalyze" in text
    code, text, err = run(capsys, "subject", "edit", "--study", str(study), "--id", "S09", "--notes", "x")
    assert code == 2 and "no subject 'S09'" in err
    code, text, err = run(capsys, "subject", "edit", "--study", str(study), "--mass-kg", "70")
    assert code == 2 and "needs --id" in err
    code, text, err = run(capsys, "subject", "list", "--study", str(study), "--json")
    assert code == 0, err
    assert json.loads(text)["subjects"] == [{"id": "S01", "mass_kg": 74.0, "height_m": 1.78, "notes": "left ankle",
                                             "trials": 0, "accepted": 0}]
    code, text, err = run(capsys, "subject", "list", "--study", str(tmp_path / "absent"))
    assert code == 2 and "does not exist" in err and not (tmp_path / "absent").exists()
    code, text, err = run(capsys, "report", "--study", str(study), "--subject", "S01")
    assert code == 2 and "give --out FILE.csv, --pdf FILE.pdf or both" in err


@pytest.mark.slow
def test_swapped_tampered_and_one_camera_inputs_are_said(demo_run, capsys, tmp_path):
    """Issue 36: the demo's videos in each other's place are refused (its mirror-image cameras gave k +2.8 %,
    h 1.021 m unsaid); a trial whose calibration, timestamps or videos changed after its result is skipped by
    reanalyze and flagged by the report; the PDF never shows an edited calibration's figure; a one-camera
    calibration says two cameras are needed. Nothing refused is filed."""
    import csv as csv_module

    from core.geometry.calibration_io import load_calibration_json, save_calibration
    from core.study.report_pdf import subject_report_pages
    from core.study.store import Study
    from test_reports import _texts

    out, _ = demo_run
    cal = str(out / "calibration.json")
    study = tmp_path / "st"
    with Study(study) as st:
        st.add_subject("S01", 75.0, 1.75)
    swapped = ["--video", str(out / "cam1.avi"), "--video", str(out / "cam0.avi")]
    for where in (["--mass", "75"], ["--study", str(study), "--subject", "S01"]):
        code, _, err = run(capsys, "analyze", "--calibration", cal, *swapped, *where)
        assert code == 2 and "in each other's place" in err and "calibration's order" in err, err
    one = tmp_path / "one.json"
    full = load_calibration_json(out / "calibration.json")
    save_calibration(type(full)(cameras=full.cameras[:1]), one)
    code, _, err = run(capsys, "analyze", "--calibration", str(one), "--video", str(out / "cam0.avi"), "--study",
                       str(study), "--subject", "S01")
    assert code == 2 and "has 1 camera; measuring the markers in 3D needs two" in err, err
    with Study(study) as st:
        assert st.trials() == []
    code, text, err = run(capsys, "analyze", "--calibration", cal, "--video", str(out / "cam0.avi"), "--video",
                          str(out / "cam1.avi"), "--study", str(study), "--subject", "S01", "--json")
    assert code == 0, err
    kept = json.loads(text)["sources"]
    assert {"cam0.avi", "cam1.avi", "cam0.avi.timestamps.csv", "cam1.avi.timestamps.csv",
            "calibration"} <= set(kept)
    with Study(study) as st:
        trial = st.trials("S01")[0]
        cal_file = st.calibration_file(trial.result.calibration_id)
    folder = Path(trial.path)

    def tampered(path: Path, new: bytes, said: str):
        original = path.read_bytes()
        path.write_bytes(new)
        try:
            code, text, err = run(capsys, "reanalyze", "--study", str(study), "--jobs", "1")
            assert code == 2 and said in text and "changed since this result was computed" in text, text
            run(capsys, "report", "--study", str(study), "--subject", "S01", "--out", str(tmp_path / "r.csv"))
            rows = list(csv_module.reader(open(tmp_path / "r.csv", encoding="utf-8-sig")))
            header = next(r for r in rows if r and r[0] == "subject" and len(r) > 5)
            row = dict(zip(header, rows[rows.index(header) + 1]))
            assert "W" in row["flags"].split() and said in row["flag_details"]
        finally:
            path.write_bytes(original)

    doc = json.loads(cal_file.read_text())
    doc["cameras"][0]["dlt"][0] *= 1.02
    tampered(cal_file, json.dumps(doc).encode(), "the calibration file")
    stamps = folder / "cam0.avi.timestamps.csv"
    lines = stamps.read_text().splitlines()
    stretched = [lines[0]] + [f"{i},{float(t) * 1.1:.6f}" for i, t in (ln.split(",") for ln in lines[1:])]
    tampered(stamps, ("\n".join(stretched) + "\n").encode(), "cam0.avi.timestamps.csv")
    tampered(folder / "cam0.avi", (folder / "cam1.avi").read_bytes(), "cam0.avi")
    # an edited LOO mean: the PDF shows the study's filed figure (the CSV's) and says the file changed
    doc = json.loads(cal_file.read_text())
    filed = doc["loo"]["mean"]
    doc["loo"]["mean"] = 0.0123
    original = cal_file.read_bytes()
    cal_file.write_text(json.dumps(doc))
    try:
        with Study(study, read_only=True) as st:
            texts = _texts(subject_report_pages(st, "S01")[0])
        assert "0.01" not in texts and f"{filed:.2f} / -" in texts and "file changed since filed" in texts
    finally:
        cal_file.write_bytes(original)
    code, text, err = run(capsys, "reanalyze", "--study", str(study), "--jobs", "1", "--json")
    assert code == 0 and json.loads(text)["reanalysed"] == 1, err
