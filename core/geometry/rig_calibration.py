"""Calibrating the cameras from images of the rig: detect and name the corners in each camera, fit the DLT
(optionally with radial distortion), and the leave-one-out report (II.D)."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from core.geometry import boards, dlt
from core.geometry.calibration_io import Calibration
from core.errors import AnkleCamError, CalibrationError
from core.geometry.rig import Rig

POOR_LOO_MM = 5.0


@dataclass(frozen=True)
class RigCalibration:
    calibration: Calibration
    detections: list[boards.RigDetection]
    fits: list[dlt.DltFit]
    loo: dlt.LooReport

    def summary_lines(self) -> list[str]:
        lines = []
        for c, (det, fit) in enumerate(zip(self.detections, self.fits)):
            cam = fit.camera
            centre = cam.decompose().center
            lines.append(f"camera {c}: {len(det.boards_found)}/{len(det.boards_found) + len(det.boards_missing)} "
                         f"boards, {len(det.ids)} corners, RMS {fit.rms_px:.3f} px, centre "
                         f"{np.round(centre).astype(int).tolist()} mm" +
                         (f", k1 {cam.k1:+.4f} k2 {cam.k2:+.4f}" if cam.has_distortion else ""))
            if det.boards_missing:
                lines.append(f"  not measured: {', '.join(det.boards_missing)}")
        centres = [f.camera.decompose().center for f in self.fits]
        if len(centres) >= 2:
            lines.append(f"distance between the cameras: {np.linalg.norm(centres[0] - centres[1]):.0f} mm")
        lines.append(f"leave-one-out 3D error: mean {self.loo.mean:.2f} mm, SD {self.loo.sd:.2f}, "
                     f"max {self.loo.max:.2f} (n = {self.loo.n})")
        worst = ", ".join(f"{pid} {e:.2f}" for pid, e in self.loo.worst(3))
        lines.append(f"worst points: {worst}")
        return lines


def calibrate_from_images(views: list, rig: Rig, *, distortion: bool = False, source: str = "",
                          max_loo_mm: float | None = POOR_LOO_MM, progress=None) -> RigCalibration:
    """views[c]: camera c's image of the rig, or a list of still frames of it (averaged). progress(text), when
    given, hears each stage as it starts or ends (the boards being found, each camera's boards measured, the
    leave-one-out check); it may be called from the threads that measure the cameras.

    Raises CalibrationError naming the camera and what to change when a camera does not see the rig well
    enough, or when the result is poor (LOO mean over max_loo_mm; None = accept anything)."""
    if len(views) < 2:
        raise CalibrationError("calibration needs the rig seen by two cameras")
    say = progress or (lambda _text: None)

    def measure(c: int):
        view = views[c]
        try:
            det = boards.detect_rig(view, rig, distortion=distortion)
            # the detection's own fit (its corners were refined through it), with the image size it was taken at
            fit = replace(det.fit, camera=replace(det.fit.camera, image_size=_image_size(view)))
            if not boards.camera_is_plausible(fit.camera, det.points_3d):
                raise CalibrationError("the fit gives no real camera (its centre is not in front of the rig within "
                                       "50 m); capture again with the whole rig in view")
        except AnkleCamError as exc:
            raise CalibrationError(f"camera {c}: {exc}") from exc
        say(f"camera {c} of {len(views)}: {len(det.boards_found)} boards measured (RMS {fit.rms_px:.2f} px)")
        return det, fit

    # the cameras side by side: OpenCV's board detectors and numpy's solvers let go of the GIL, and the
    # board search is most of the wizard's wait
    say(f"{'both' if len(views) == 2 else len(views)} cameras: finding and naming the {len(rig.boards)} boards")
    with ThreadPoolExecutor(max_workers=max(1, min(len(views), os.cpu_count() or 1))) as pool:
        futures = [pool.submit(measure, c) for c in range(len(views))]
        results = [f.result() for f in futures]  # the first camera's refusal first, as the cameras are numbered
    detections = [det for det, _ in results]
    fits = [fit for _, fit in results]
    say(f"leave-one-out check over {sum(len(d.ids) for d in detections)} corners")
    loo = dlt.leave_one_out([d.points_3d for d in detections], [d.points_2d for d in detections],
                            [d.ids for d in detections], distortion=distortion)
    cal = Calibration(cameras=[f.camera for f in fits], rms_px=[f.rms_px for f in fits],
                      n_points=[len(d.ids) for d in detections], loo=loo.as_dict(), rig=rig.as_dict(),
                      source=source or f"rig images ({rig.name})")
    result = RigCalibration(calibration=cal, detections=detections, fits=fits, loo=loo)
    if max_loo_mm is not None and loo.mean > max_loo_mm:
        raise CalibrationError(
            f"the calibration is poor: leave-one-out mean {loo.mean:.1f} mm (limit {max_loo_mm:g} mm). Check that "
            "the rig file matches the rig, that the rig did not move between frames and that the cameras are "
            "in focus; try --distortion for a wide-angle lens")
    return result


def _image_size(view) -> tuple[int, int]:
    img = view[0] if isinstance(view, (list, tuple)) else view
    h, w = np.asarray(img).shape[:2]
    return (w, h)
