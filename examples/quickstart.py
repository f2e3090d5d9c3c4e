"""AnkleCam from Python: load a calibration, triangulate the two markers, estimate the trial.

    .venv/bin/python examples/quickstart.py

The calibration is examples/calibration.json (the virtual lab's two webcams, exactly). The record is made up
here: a simulated hold-and-release (k = 1000 N m/rad, damping ratio 0.3, a 75 kg subject whose COG is 1 m above
the ankle) seen through those cameras with 0.3 px of detector noise. With your own data, the pixels are the
marker centres each camera's detector found (the app's `cam0.avi.markers.csv`, or your own tracker's).
"""

from pathlib import Path

import numpy as np

from core import api
from core.analysis.pendulum import damping_for_ratio, simulate_hold_release

HERE = Path(__file__).resolve().parent
MASS_KG, H_M, K_TRUE = 75.0, 1.0, 1000.0


def made_up_pixels(cal: api.Calibration, rng: np.random.Generator):
    """t_s (N,), ankle_px and cog_px (C, N, 2): a simulated trial at 30 frames a second, as the cameras see it."""
    t_s = np.arange(0.0, 12.0, 1 / 30)
    b = damping_for_ratio(0.3, K_TRUE, MASS_KG, H_M)
    states, _ = simulate_hold_release(t_s, mass_kg=MASS_KG, h_m=H_M, k=K_TRUE, b=b)
    theta = states[:, 0]
    ankle_mm = np.tile([90.0, 90.0, 250.0], (t_s.size, 1))
    cog_mm = ankle_mm + 1000.0 * H_M * np.column_stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)])
    seen = [np.stack([cam.project(p) for cam in cal.cameras]) for p in (ankle_mm, cog_mm)]
    return t_s, *(p + rng.normal(0.0, 0.3, p.shape) for p in seen)


def main() -> dict:
    cal = api.load_calibration(HERE / "calibration.json")
    t_s, ankle_px, cog_px = made_up_pixels(cal, np.random.default_rng(1))
    ankle_mm, cog_mm = api.triangulate(cal, ankle_px), api.triangulate(cal, cog_px)
    result = api.estimate_markers(t_s, ankle_mm, cog_mm, mass_kg=MASS_KG)
    print(f"{len(cal.cameras)} cameras; {len(t_s)} frames; ankle-COG distance "
          f"{np.median(np.linalg.norm(cog_mm - ankle_mm, axis=1)):.1f} mm")
    print(f"k = {result.k:.0f} +/- {result.k_se:.0f} N m/rad (simulated {K_TRUE:.0f}), "
          f"b = {result.fit.b:.1f} N m s/rad, damping ratio {result.fit.zeta:.2f} (simulated 0.30)")
    return {"k": result.k, "b": result.fit.b, "zeta": result.fit.zeta}


if __name__ == "__main__":
    main()
