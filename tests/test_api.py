"""The public API (core.api) and its runnable example, examples/quickstart.py, as a scientist runs them."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core import api
from core.errors import CalibrationError, InputError

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_the_quickstart_example_runs_and_recovers_the_simulated_trial():
    run = subprocess.run([sys.executable, str(REPO / "examples" / "quickstart.py")], capture_output=True, text=True,
                         timeout=300, cwd=REPO.parent)  # from anywhere, not only the repository
    assert run.returncode == 0, run.stderr
    k = float(re.search(r"k = (\d+) \+/- (\d+) N m/rad", run.stdout).group(1))
    zeta = float(re.search(r"damping ratio ([\d.]+)", run.stdout).group(1))
    assert k == pytest.approx(1000.0, rel=0.03) and zeta == pytest.approx(0.30, abs=0.03)
    assert run.stdout.startswith("2 cameras; 360 frames; ankle-COG distance ")


def test_triangulate_returns_world_points_and_names_a_wrong_shape():
    cal = api.load_calibration(REPO / "examples" / "calibration.json")
    X = np.array([[90.0, 90.0, 250.0], [300.0, -100.0, 1200.0]])
    px = np.stack([cam.project(X) for cam in cal.cameras])
    np.testing.assert_allclose(api.triangulate(cal, px), X, atol=1e-6)
    px[1, 0] = np.nan  # one camera only: no point
    tri = api.triangulation(cal, px)
    assert np.isnan(tri.points_3d[0]).all() and tri.n_cameras.tolist() == [1, 2]
    with pytest.raises(InputError, match=r"\(cameras, points, 2\) with 2 cameras"):
        api.triangulate(cal, px[:1])


def test_load_calibration_says_what_is_wrong(tmp_path):
    bad = tmp_path / "cal.json"
    bad.write_text("{not json", encoding="utf-8")
    with pytest.raises(CalibrationError, match="calibration file"):
        api.load_calibration(bad)


def test_estimate_angle_from_a_sway_angle_record():
    from core.analysis.pendulum import damping_for_ratio, simulate_hold_release
    t = np.arange(0.0, 12.0, 1 / 30)
    states, _ = simulate_hold_release(t, mass_kg=75.0, h_m=1.0, k=1000.0, b=damping_for_ratio(0.3, 1000.0, 75.0, 1.0))
    theta = states[:, 0] + np.random.default_rng(2).normal(0.0, 2e-4, t.size)
    result = api.estimate_angle(t, theta, mass_kg=75.0, h_m=1.0)
    assert result.k == pytest.approx(1000.0, rel=0.03)
    assert result.as_dict()["estimator"] == "release model"
    with pytest.raises(InputError, match="mass"):
        api.estimate_angle(t, theta, mass_kg=5000.0, h_m=1.0)
