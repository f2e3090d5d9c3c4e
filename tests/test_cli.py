import json
import subprocess
import sys

import numpy as np
import pytest

from core.cli import main
from core.pendulum import paper_synthetic_record
from core.rig import load_rig
from core.virtual_lab import paper_cameras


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
    proc = subprocess.run([sys.executable, "-m", "core.cli", "fit", str(tmp_path / "x.csv"), "--inertia", "1"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.startswith("anklecam: error:")


def test_demo_recovers_the_virtual_lab_truth(tmp_path, capsys):
    code, out, err = run(capsys, "demo", "--out", str(tmp_path / "d"), "--json")
    assert code == 0, err
    rep = json.loads(out)
    assert rep["simulated"] is True
    assert rep["calibration"]["loo_mean_mm"] < 1.0
    est, tr = rep["estimate"], rep["truth"]
    assert abs(est["k"] - tr["k"]) < 3 * est["k_se"] and abs(est["k"] - tr["k"]) / tr["k"] < 0.03
    assert abs(est["b"] - tr["b"]) < 3 * est["b_se"]
    assert est["h_m"] == pytest.approx(tr["h_m"], abs=0.005)
    for name in ("calibration.json", "frames.csv", "result.json"):
        assert (tmp_path / "d" / name).exists()


def test_demo_over_damped_says_why_no_fft(tmp_path, capsys):
    code, out, err = run(capsys, "demo", "--out", str(tmp_path / "d"), "--zeta", "1.2", "--sway-deg", "-60",
                         "--json")
    assert code == 0, err
    est, tr = json.loads(out)["estimate"], json.loads(out)["truth"]
    assert est["k_freq"] is None and "over-damped" in est["k_freq_reason"]
    assert abs(est["k_s"] - tr["k_s"]) < 3 * est["k_s_se"]
    assert abs(est["b"] - tr["b"]) < 3 * est["b_se"]
