"""The `anklecam` command line. Every command takes --json and then prints one JSON object on stdout.
Errors: exit status 2 and one line on stderr naming the problem; never a traceback.

Start-up is part of the interface: this module imports only the standard library, and each command imports
what it needs when it runs (`anklecam --help` loads no numpy; `anklecam fit` no OpenCV, Qt or the study).
The `gui` command imports Qt only when it runs (app.launcher).
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import os
import sys
import unicodedata
from pathlib import Path
from typing import Callable

from core.errors import AnkleCamError, InputError

EXIT_ERROR = 2
# the parser's choices, without importing the modules that own them (tests hold them equal)
IMAGE_ORIGINS = ("top-left", "bottom-left")  # core.geometry.calibration_io.IMAGE_ORIGINS
METHODS = ("paper", "best")  # core.analysis.estimation.METHODS
MASS_RANGE_KG = (20.0, 250.0)  # core.analysis.terms.MASS_RANGE_KG
HEIGHT_RANGE_M = (0.8, 2.3)  # core.study.store.HEIGHT_RANGE_M
MAX_JOBS = 64
MAX_SEED = 2 ** 32 - 1  # numpy's legacy seeds, which the virtual lab's OpenCV noise takes too
# bidi controls reorder what a terminal shows (a false figure); line and paragraph separators break lines
_TERMINAL_FORMAT = frozenset("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069"
                             "\u2028\u2029")


class OutputLost(AnkleCamError):
    """The command did its work but could not print what it says (standard output closed, a full disk)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as for every other error
        raise InputError(f"{self.prog}: {message} (see {self.prog} --help)")


def terminal_text(text: str, *, lines: bool = True) -> str:
    """Text made inert for a terminal: control characters (escape sequences, CR, backspace, DEL, C1) and the
    format characters that reorder or break lines are shown as escapes (\\x1b, \\u202e); lines=False escapes
    newlines too (one field, one message line)."""
    keep = "\n\t" if lines else "\t"
    return "".join(ch if ch in keep or not (unicodedata.category(ch) == "Cc" or ch in _TERMINAL_FORMAT)
                   else ascii(ch)[1:-1] for ch in text)


def _write_out(text: str) -> None:
    """Write and flush standard output; OutputLost when it cannot be (closed, a full disk, a closed pipe)."""
    stream = sys.stdout
    try:
        if stream is None:  # started with standard output closed (`>&-`)
            raise OSError(errno.EBADF, "standard output is closed")
        stream.write(text)
        stream.flush()
    except (OSError, ValueError) as exc:
        _drop_pending_output()
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        first = text.strip().splitlines()[0] if text.strip() else ""
        raise OutputLost(f"the command was done, but its output could not be written ({reason}); it said: "
                         f"{first[:300]}") from None


def _drop_pending_output() -> None:
    """What is left in standard output's buffer goes nowhere, so no second error comes at exit."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError, AttributeError):
        pass


def say(text: str) -> None:
    """A line (or progress) on standard error; nothing when it is closed: the exit status says what happened."""
    try:
        sys.stderr.write(text)
        sys.stderr.flush()
    except (OSError, ValueError, AttributeError):
        pass


def emit(result: dict, as_json: bool, text: str) -> None:
    if as_json:
        from core.jsonutil import jsonable

        _write_out(json.dumps(jsonable(result)) + "\n")  # ASCII, every control character escaped
    else:
        _write_out(terminal_text(text.rstrip("\n")) + "\n")


def _number(name: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{name} must be a finite number, got {text}")
    return v


def positive(name: str, lo: float = 0.0, hi: float = math.inf) -> Callable[[str], float]:
    def parse(text: str) -> float:
        v = _number(name, text)
        if not (lo < v <= hi):
            raise argparse.ArgumentTypeError(f"{name} must be in ({lo:g}, {hi:g}], got {text}")
        return v
    return parse


def within(name: str, unit: str, lo: float, hi: float) -> Callable[[str], float]:
    """A number in [lo, hi], said as the limit it is ("mass 0 kg is outside 20-250 kg")."""
    def parse(text: str) -> float:
        v = _number(name, text)
        if not (lo <= v <= hi):
            raise argparse.ArgumentTypeError(f"{name} {text} {unit} is outside {lo:g}-{hi:g} {unit}")
        return v
    return parse


def finite(name: str) -> Callable[[str], float]:
    return lambda text: _number(name, text)


def whole(name: str, lo: int, hi: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        t = text.strip()
        if not (t.isascii() and t.lstrip("+-").isdigit()) or len(t) > 20:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number from {lo} to {hi}, got {text!r}")
        v = int(t)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number from {lo} to {hi}, got {text}")
        return v
    return parse


MASS = within("mass", "kg", *MASS_RANGE_KG)
HEIGHT_M = positive("h (m)", 0.0, 3.0)
INERTIA = positive("inertia (kg m^2)", 1.0, 2000.0)  # a standing adult: about 10-200 kg m^2


# --- calibrate ---------------------------------------------------------------------------------------------


def cmd_calibrate(args) -> int:
    import numpy as np

    from core.geometry import calibration_io
    from core.geometry.point_tables import calibrate_from_point_files

    made = calibrate_from_point_files(args.points, distortion=args.distortion)
    cal, loo = made.calibration, made.loo
    doc = calibration_io.calibration_to_json(cal)
    if args.out:
        calibration_io.save_calibration(cal, args.out)
        doc["out"] = str(args.out)
    if args.dlt_csv:
        calibration_io.write_dlt_csv(cal, args.dlt_csv, image_origin=args.image_origin,
                                     image_height=args.image_height)
        doc["dlt_csv"] = str(args.dlt_csv)
    lines = [f"camera {i}: RMS {f.rms_px:.3f} px, centre {np.round(c['center'], 1).tolist()} mm"
             for i, (f, c) in enumerate(zip(made.fits, doc["cameras"]))]
    if loo:
        lines.append(f"leave-one-out 3D error: mean {loo['mean']:.3f}, SD {loo['sd']:.3f}, max {loo['max']:.3f} "
                     f"(n = {loo['n']}, world units)")
    if args.out:
        lines.append(f"saved {args.out}")
    emit(doc, args.json, "\n".join(lines))
    return 0


# --- triangulate ---------------------------------------------------------------------------------------------


def cmd_triangulate(args) -> int:
    from core.geometry import calibration_io
    from core.geometry.point_tables import triangulate_point_files

    cal = calibration_io.load_calibration(args.calibration, image_origin=args.image_origin,
                                          image_height=args.image_height)
    points = triangulate_point_files(cal, args.points2d)
    text = "\n".join(f"{p.point}: " + (f"{p.X_mm[0]:.2f} {p.X_mm[1]:.2f} {p.X_mm[2]:.2f}  (residual "
                                         f"{p.residual_px:.2f} px)" if p.triangulated else
                                         f"not triangulated (seen by {p.cameras} camera(s), need 2)")
                     for p in points)
    emit({"points": [p.as_dict() for p in points]}, args.json, text)
    return 0


# --- fit -------------------------------------------------------------------------------------------------


def cmd_fit(args) -> int:
    """An angle record fitted by the one estimator a trial's videos get (core.analysis.trial.analyse_angle:
    the release model, the paper's EKF beside it) when the subject's mass and COG height are given; --method
    paper gives the paper's II.F; with only --inertia there is no reaction bound nor k, and the free-recoil
    output-error fit from the first sample is used, said so (core.analysis.trial.fit_angle_record)."""
    from core import tables
    from core.analysis.trial import fit_angle_record
    from core.study.formatting import record_fit_lines

    t, y, has_omega = tables.read_angle_record(args.angle_csv)
    if args.measure == "theta+omega" and not has_omega:
        raise InputError(f"{args.angle_csv} has no omega_rad_s column; use --measure theta")
    if args.measure == "auto":  # what the file has: a measured omega is information, never ignored
        args.measure = "theta+omega" if has_omega else "theta"
    if args.inertia is None and (args.mass is None or args.h_m is None):
        raise InputError("give --inertia KGM2, or --mass KG with --h-m M (then I = m h^2)")
    if (args.mass is None) != (args.h_m is None):
        raise InputError("--mass and --h-m go together (k = k_s + m g h needs both)")
    record = fit_angle_record(t, y if args.measure == "theta+omega" else y[:, 0], measure=args.measure,
                              method=args.method, mass_kg=args.mass, h_m=args.h_m, inertia_kgm2=args.inertia)
    emit(record.summary, args.json, "\n".join(record_fit_lines(record)))
    return 0


# --- images and videos ----------------------------------------------------------------------------------


def _read_image(path: Path):
    from core.capture.images import read_image

    return read_image(path)


def _hsv_range(text: str):
    from core.markers.detection import HsvRange

    parts = text.split(",")
    if len(parts) != 6:
        raise InputError(f"--hsv takes six numbers h_lo,h_hi,s_lo,s_hi,v_lo,v_hi (OpenCV scale), got {text!r}")
    try:
        values = [int(p) for p in parts]
    except ValueError:
        raise InputError(f"--hsv takes whole numbers, got {text!r}") from None
    return HsvRange(*values)


def _detector_settings(args):
    from core.markers.detection import DetectorSettings

    return DetectorSettings(hsv=_hsv_range(args.hsv)) if args.hsv else DetectorSettings()


def cmd_markers(args) -> int:
    from core.markers.detection import detect_markers

    image = _read_image(args.image)
    settings = _detector_settings(args)
    blobs = detect_markers(image, settings)
    out = {"image": str(args.image), "width": int(image.shape[1]), "height": int(image.shape[0]),
           "hsv": settings.hsv.as_dict(), "markers": [b.as_dict() for b in blobs]}
    lines = [f"{len(blobs)} green marker(s) in {args.image}"]
    lines += [f"  x {b.x:8.2f}  y {b.y:8.2f}  area {b.area_px:6d} px" for b in blobs]
    emit(out, args.json, "\n".join(lines))
    return 0


def cmd_analyze(args) -> int:
    from core.geometry import calibration_io
    from core.analysis.terms import check_mass
    from core.analysis.video_analysis import analyse_videos

    if (args.study is None) != (args.subject is None):
        raise InputError("--study and --subject go together (the trial is filed under that subject)")
    cal = calibration_io.load_calibration(args.calibration, image_origin=args.image_origin,
                                          image_height=args.image_height)
    settings = _detector_settings(args)
    trial = None
    if args.study is not None:
        from core.study.store import Study
        from core.study.trials import TrialService

        with Study(args.study) as study:  # filed as the app files a trial, through the trial service
            request, analysis, trial = TrialService(study).import_and_analyse(
                args.subject, args.video, cal, mass_kg=args.mass, method=args.method, settings=settings)
        out_dir = request.out_dir
    else:
        if args.mass is None:
            raise InputError("give --mass KG (or --study and --subject, whose mass is on file)")
        check_mass(args.mass)
        out_dir = args.out
        analysis = analyse_videos(cal, args.video, mass_kg=args.mass, out_dir=out_dir, method=args.method,
                                  settings=settings)
    out = analysis.summary()
    out["files"] = analysis.files
    if trial is not None:
        out["trial"] = {"subject": trial.subject_id, "number": trial.number, "folder": trial.path}
    if analysis.result is None:
        raise InputError(f"no estimate from these videos: {analysis.error}")
    from core.study.formatting import analysis_lines
    from core.study.records import result_from_summary

    lines = analysis_lines(result_from_summary(out), out.get("slow_error"), out.get("theta_distortion"))
    # the text says what the JSON says
    lines += [f"warning: {terminal_text(w, lines=False)}" for w in out.get("warnings") or []]
    if trial is not None:
        lines.append(f"filed as trial {trial.number} of subject {trial.subject_id} in the study {args.study}")
    if analysis.files:
        lines.append(f"files: {', '.join(Path(p).name for p in analysis.files.values())} in {out_dir}")
    emit(out, args.json, "\n".join(lines))
    return 0


def cmd_report(args) -> int:
    from core.study.report import write_subject_report
    from core.study.store import Study
    from core.study.subject_stats import shared_error_text

    if args.out is None and args.pdf is None:
        raise InputError("give --out FILE.csv, --pdf FILE.pdf or both: where the report goes")
    with Study(args.study, read_only=True) as study:  # an archived, read-only study can be reported
        if args.out is not None:
            written = write_subject_report(study, args.subject, args.out)
        if args.pdf is not None:
            from core.study.report_pdf import write_subject_pdf

            written = write_subject_pdf(study, args.subject, args.pdf)
    summary = {**written.summary.as_dict(), "out": [str(p) for p in (args.out, args.pdf) if p is not None]}
    from core.study.formatting import subject_lines

    lines = subject_lines(written.summary, shared_error_text(written.summary.pooled))
    lines.append("written " + ", ".join(summary["out"]))
    emit(summary, args.json, "\n".join(lines))
    return 0


def _subject_text(s) -> str:
    # a note's own line breaks would print as lines of the list (false subjects, false counts)
    return f"{s.id}: {s.mass_kg:g} kg, {s.height_m:g} m" + (f", {terminal_text(s.notes, lines=False)}" if s.notes
                                                           else "")


def cmd_subject(args) -> int:
    """subject add|list|edit: build and script a study's subjects without the GUI."""
    from core.study.store import Study

    if args.action != "list" and not args.id:
        raise InputError(f"subject {args.action} needs --id: the subject's pseudonymous ID")
    with Study(args.study, create=args.action == "add") as study:
        if args.action == "list":
            subjects = study.subjects()
            counts = study.trial_counts()
            listing = ({"subjects": [{**s.__dict__, "trials": counts[s.id].trials, "accepted": counts[s.id].accepted}
                                     for s in subjects]},
                       "\n".join(f"{_subject_text(s)}; {counts[s.id].trials} trials, {counts[s.id].accepted} accepted"
                                 for s in subjects)
                       or f"no subjects in {study.folder} yet; add one with `anklecam subject add`")
        elif args.action == "add":
            if args.mass_kg is None or args.height_m is None:
                raise InputError("a new subject needs --mass-kg and --height-m (they set the inertia and m g h: "
                                 "there is no default)")
            subject = study.add_subject(args.id, args.mass_kg, args.height_m, args.notes or "")
            verb = "added"
        else:
            old = study.subject(args.id)
            subject = study.update_subject(args.id, args.mass_kg if args.mass_kg is not None else old.mass_kg,
                                           args.height_m if args.height_m is not None else old.height_m,
                                           args.notes if args.notes is not None else old.notes)
            verb = "updated (trials analysed before keep their results; `anklecam reanalyze` uses the new " \
                   "values)" if (subject.mass_kg, subject.height_m) != (old.mass_kg, old.height_m) else "updated"
    if args.action == "list":  # printed with the study closed: an output nobody reads holds no lock
        emit(listing[0], args.json, listing[1])
        return 0
    emit({"subject": subject.__dict__, "study": str(args.study)}, args.json, f"{_subject_text(subject)} {verb}")
    return 0


def cmd_reanalyze(args) -> int:
    from core.geometry import calibration_io
    from core.study.batch import BatchReanalysis, dask_executor, local_executor
    from core.study.store import Study
    from core.study.trials import TrialService

    with Study(args.study, create=False) as study:
        service = TrialService(study)
        cal_id = None
        if args.calibration is not None:
            cal_id = study.add_calibration(calibration_io.load_calibration(args.calibration))
        requests, skipped = service.stored_requests(calibration_id=cal_id, method=args.method)
        batch = BatchReanalysis(service, requests)
        executor = dask_executor(args.scheduler) if args.scheduler else \
            local_executor(max(1, min(args.jobs, len(requests) or 1)))

        def show(progress) -> None:
            if not args.json:
                say(f"\r[{'#' * int(30 * progress.done / progress.total):<30s}] {progress.done}/{progress.total} "
                    "trials")

        with executor:
            try:  # each result is filed as it comes, so an interrupted batch keeps what it finished
                progress = batch.run(executor, on_progress=show)
            except KeyboardInterrupt:  # the trials not yet started are not started
                say(f"\n{batch.progress.done} of {len(requests)} trials were re-analysed and filed before the "
                    "interruption\n")
                raise
        if not args.json and requests:
            say("\n")
    done, failed = progress.done, list(progress.failed)
    out = {"trials": len(requests) + len(skipped), "reanalysed": done - len(failed),
           "failed": [f.as_dict() for f in failed], "skipped": [s.as_dict() for s in skipped]}
    emit(out, args.json,
         f"re-analysed {done - len(failed)} of {len(requests) + len(skipped)} trials (earlier results kept)" +
         "".join(f"\n  trial {f.trial_id}: failed: {terminal_text(f.error, lines=False)}" for f in failed) +
         "".join(f"\n  trial {s.number} of {s.subject_id}: skipped: {terminal_text(s.reason, lines=False)}"
                 for s in skipped))
    if failed or skipped:
        say(f"anklecam: error: {len(failed) + len(skipped)} trial(s) were not re-analysed (listed above, with "
            "the reason)\n")
        return EXIT_ERROR
    return 0


def cmd_calibrate_rig(args) -> int:
    from core.geometry import calibration_io
    from core.geometry.rig import load_rig
    from core.geometry.rig_calibration import calibrate_from_images

    rig = load_rig(args.rig) if args.rig else load_rig()
    views = [[_read_image(p) for p in paths] for paths in args.camera]
    result = calibrate_from_images(views, rig, distortion=args.distortion,
                                   source="anklecam calibrate-rig " + " ".join(str(p) for ps in args.camera
                                                                                for p in ps))
    calibration_io.save_calibration(result.calibration, args.out)
    doc = calibration_io.calibration_to_json(result.calibration)
    doc["out"] = str(args.out)
    doc["boards_found"] = [d.boards_found for d in result.detections]
    doc["boards_missing"] = [d.boards_missing for d in result.detections]
    emit(doc, args.json, "\n".join(result.summary_lines() + [f"saved {args.out}"]))
    return 0


def cmd_boards(args) -> int:
    from core.geometry.printable import write_boards
    from core.geometry.rig import load_rig

    rig = load_rig(args.rig) if args.rig else load_rig()
    paths = write_boards(rig, args.out)
    emit({"files": [str(p) for p in paths]}, args.json,
         "\n".join([f"wrote {p}" for p in paths] + ["print at 100 % and check the 100 mm bar with a ruler"]))
    return 0


# --- demo ----------------------------------------------------------------------------------------------


def cmd_demo(args) -> int:
    from core.sim.demo import demo_study_text, demo_text, run_demo, run_demo_study

    if args.study is not None:  # a simulated study over two days, through the app's own trial flow
        report = run_demo_study(args.study, seed=args.seed)
        emit(report, args.json, demo_study_text(report))
        return 0
    report = run_demo(args.out, seed=args.seed, zeta=args.zeta, sway_deg=args.sway_deg)
    emit(report, args.json, demo_text(report))
    return 0


# --- parser ----------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="anklecam", description="Ankle stiffness and damping from two webcams.")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    as_json = _Parser(add_help=False)
    as_json.add_argument("--json", action="store_true", help="print the result as JSON")
    dlt_csv_origin = _Parser(add_help=False)  # the commands that read or write a DLT coefficient CSV
    dlt_csv_origin.add_argument("--image-origin", choices=IMAGE_ORIGINS, default="top-left",
                                help="image origin of a DLT coefficient CSV (DLTdv8 and Argus: bottom-left); "
                                     "AnkleCam's own image points are always top-left")
    dlt_csv_origin.add_argument("--image-height", type=positive("image height (px)", 0, 1e5),
                                help="image height in px, needed for a bottom-left DLT CSV")

    p = sub.add_parser("calibrate", help="fit a DLT camera per points CSV (point,X,Y,Z,x,y) and the LOO error",
                       parents=[dlt_csv_origin, as_json])
    p.add_argument("--points", action="append", required=True, type=Path, metavar="CAM.csv",
                   help="one CSV per camera, header point,X,Y,Z,x,y (mm, px); repeat per camera")
    p.add_argument("--distortion", action="store_true", help="also fit radial distortion k1, k2")
    p.add_argument("--out", type=Path, metavar="CAL.json", help="write the calibration file")
    p.add_argument("--dlt-csv", type=Path, metavar="COEFS.csv",
                   help="also write the 11-row DLT coefficient CSV that DLTdv and Argus read")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("triangulate", help="3D points from 2D points (point,x,y) in 2 or more cameras",
                       parents=[dlt_csv_origin, as_json])
    p.add_argument("--calibration", required=True, type=Path, metavar="CAL",
                   help="AnkleCam calibration JSON or DLT coefficient CSV (11 rows x cameras)")
    p.add_argument("--points2d", action="append", required=True, type=Path, metavar="CAM.csv")
    p.set_defaults(func=cmd_triangulate)

    p = sub.add_parser("fit", parents=[as_json],
                       help="b and k_s from an angle record (t_s,theta_rad[,omega_rad_s])")
    p.add_argument("angle_csv", type=Path, metavar="ANGLE.csv")
    p.add_argument("--inertia", type=INERTIA, metavar="KGM2", help="I_h in kg m^2 (default m h^2)")
    p.add_argument("--mass", type=MASS, metavar="KG")
    p.add_argument("--h-m", type=HEIGHT_M, metavar="M", help="ankle to COG marker distance in m")
    p.add_argument("--method", choices=METHODS, default="best")
    p.add_argument("--measure", choices=("auto", "theta", "theta+omega"), default="auto",
                   help="auto (default): theta and omega when the file has an omega_rad_s column, else theta")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("demo", parents=[as_json],
                       help="the whole pipeline on the simulated virtual lab, true vs estimated")
    p.add_argument("--out", type=Path, default=Path("demo-output"), metavar="DIR")
    p.add_argument("--seed", type=whole("--seed", 0, MAX_SEED), default=1)
    p.add_argument("--zeta", type=positive("zeta", 0.0, 5.0), default=0.4, help="true damping ratio")
    p.add_argument("--sway-deg", type=finite("--sway-deg"), default=135.0,
                   help="sway direction in world XY, degrees (135: side-on to both cameras)")
    p.add_argument("--study", type=Path, metavar="DIR",
                   help="instead: a SIMULATED study in DIR, two person-like subjects measured on two days, with "
                        "each subject's CV and pooled estimate and the study's test-retest (a few minutes)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("markers", parents=[as_json],
                       help="green markers in one image: sub-pixel centroids and areas")
    p.add_argument("image", type=Path, metavar="IMAGE")
    p.add_argument("--hsv", metavar="H1,H2,S1,S2,V1,V2", help="HSV range, OpenCV scale (default: green)")
    p.set_defaults(func=cmd_markers)

    p = sub.add_parser("analyze", help="k, k_s and b from two videos of a hold-and-release trial",
                       parents=[dlt_csv_origin, as_json])
    p.add_argument("--calibration", required=True, type=Path, metavar="CAL",
                   help="AnkleCam calibration JSON or DLT coefficient CSV")
    p.add_argument("--video", action="append", required=True, type=Path, metavar="CAM.avi",
                   help="one video per camera, in the calibration's order (timestamps from CAM.avi.timestamps.csv)")
    p.add_argument("--mass", type=MASS, metavar="KG", help="subject mass (default: the study's, with --study)")
    p.add_argument("--out", type=Path, metavar="DIR", help="write frames.csv, result.json, PNG plots, C3D here")
    p.add_argument("--study", type=Path, metavar="DIR", help="file the trial (videos and result) into this study")
    p.add_argument("--subject", metavar="ID", help="the study's subject this trial belongs to")
    p.add_argument("--method", choices=METHODS, default="best")
    p.add_argument("--hsv", metavar="H1,H2,S1,S2,V1,V2", help="marker HSV range, OpenCV scale")
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser("calibrate-rig", parents=[as_json],
                       help="calibrate the cameras from images of the checkerboard rig")
    p.add_argument("--camera", action="append", nargs="+", required=True, type=Path, metavar="IMAGE",
                   help="one or more still images of the rig from one camera (averaged); repeat per camera")
    p.add_argument("--rig", type=Path, metavar="RIG.json", help="rig file (default: the paper's rig)")
    p.add_argument("--distortion", action="store_true", help="also fit radial lens distortion")
    p.add_argument("--out", required=True, type=Path, metavar="CAL.json")
    p.set_defaults(func=cmd_calibrate_rig)

    p = sub.add_parser("report", parents=[as_json],
                       help="per-subject CSV and PDF report (every trial, mean, SD, CV, pooled estimate, "
                            "test-retest)")
    p.add_argument("--study", required=True, type=Path, metavar="DIR")
    p.add_argument("--subject", required=True, metavar="ID")
    p.add_argument("--out", type=Path, metavar="FILE.csv", help="the CSV report")
    p.add_argument("--pdf", type=Path, metavar="FILE.pdf", help="the printable PDF report")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("subject", parents=[as_json],
                       help="add, list or edit a study's subjects (ID, mass, height, notes)")
    p.add_argument("action", choices=("add", "list", "edit"))
    p.add_argument("--study", required=True, type=Path, metavar="DIR")
    p.add_argument("--id", metavar="ID", help="the subject's pseudonymous ID (add, edit)")
    p.add_argument("--mass-kg", type=MASS, metavar="KG")
    p.add_argument("--height-m", type=within("height", "m", *HEIGHT_RANGE_M), metavar="M")
    p.add_argument("--notes", metavar="TEXT")
    p.set_defaults(func=cmd_subject)

    p = sub.add_parser("reanalyze", parents=[as_json],
                       help="re-run every stored trial of a study (earlier results are kept)")
    p.add_argument("--study", required=True, type=Path, metavar="DIR")
    p.add_argument("--calibration", type=Path, metavar="CAL", help="use this calibration instead of each trial's")
    p.add_argument("--jobs", type=whole("--jobs", 1, MAX_JOBS), default=2, metavar="N",
                   help=f"parallel processes, 1 to {MAX_JOBS} (default 2)")
    p.add_argument("--method", choices=METHODS, default="best")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="analyse on the Dask cluster whose scheduler is here (tcp://host:8786; every worker sees the "
                        "study at the same path): pip install 'anklecam[cluster]'")
    p.set_defaults(func=cmd_reanalyze)

    p = sub.add_parser("boards", parents=[as_json],
                       help="printable SVG boards of a rig, at exact scale with a 100 mm check bar")
    p.add_argument("--rig", type=Path, metavar="RIG.json")
    p.add_argument("--out", required=True, type=Path, metavar="DIR")
    p.set_defaults(func=cmd_boards)

    p = sub.add_parser("gui", help="the desktop app (--simulate: the virtual lab)")
    p.add_argument("--simulate", action="store_true",
                   help="use the virtual lab (two simulated cameras and a subject) instead of webcams")
    p.add_argument("--study", type=Path, default=Path("anklecam-study"), metavar="DIR",
                   help="study folder (created if absent; default ./anklecam-study)")
    p.add_argument("--camera", type=int, action="append", metavar="INDEX",
                   help="webcam device index, twice (default 0 and 1); see `anklecam cameras`")
    p.set_defaults(func=cmd_gui)

    p = sub.add_parser("cameras", parents=[as_json],
                       help="list the webcams OpenCV can open, with the backend and format each delivers "
                            "(--check: what each really does, and what to change)")
    p.add_argument("--check", action="store_true",
                   help="read each camera for a while: backend and delivered format, measured frame rate, lost "
                        "frames, timestamp jitter, which settings could be locked, whether its own compressed "
                        "frames can be recorded, and what to change (another port or controller, more light)")
    p.add_argument("--seconds", type=positive("seconds", 0.0, 600.0), default=10.0, metavar="S",
                   help="how long --check reads each camera (default 10)")
    p.set_defaults(func=cmd_cameras)
    return parser


def quiet_libraries() -> None:
    """The CLI's promise of one line on stderr: OpenCV's and FFmpeg's own log lines (a damaged video, a missing
    camera) and numpy's RuntimeWarnings (from any module) never reach the terminal; what matters comes back as our errors. Set
    before cv2 is imported (the variables are read then); a user's own settings win."""
    import os
    import warnings

    os.environ.setdefault("OPENCV_LOG_LEVEL", "OFF")
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET
    os.environ.setdefault("OPENCV_VIDEOIO_DEBUG", "0")
    # Windows: Media Foundation's hardware transforms make a webcam take many seconds to open
    os.environ.setdefault("OPENCV_VIDEOIO_MSMF_ENABLE_HW_TRANSFORMS", "0")
    # OpenCV's bound on any image it decodes (read as cv2 loads): the same as core.capture.images'
    os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", "50000000")
    warnings.simplefilter("ignore", RuntimeWarning)  # numpy's; a result they touch is checked, and said
    private_matplotlib_folder()


TEXT_ARGUMENTS = ("notes", "id", "subject")  # text kept in the study, not paths


def readable_argument(arg: str) -> str:
    """A text argument as it was typed: under the C locale Python reads non-ASCII bytes as lone surrogates,
    which no database stores; they are read as UTF-8 (what terminals send), and what is not shows as U+FFFD."""
    if not any("\udc80" <= ch <= "\udcff" for ch in arg):
        return arg
    return os.fsencode(arg).decode("utf-8", errors="replace")


def inert_streams() -> None:
    """A character the terminal's encoding lacks (an 'e' with an accent under LC_ALL=C or
    PYTHONIOENCODING=ascii) is printed as an escape instead of failing the command."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.reconfigure(errors="backslashreplace")
        except (AttributeError, OSError, ValueError):  # closed, or not a text stream of ours
            pass


def _writable_folder(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return False
    return os.path.isdir(path) and os.access(path, os.W_OK | os.X_OK)


def private_matplotlib_folder() -> None:
    """matplotlib warns on every command when its config or cache folder cannot be written (an unwritable
    HOME) and makes a new temporary one each time: it is given a private temporary folder of this user's
    instead (0700, not a link, ours), as numba's cache is. A user's MPLCONFIGDIR wins."""
    if os.environ.get("MPLCONFIGDIR"):
        return
    home = os.path.expanduser("~")
    config = os.environ.get("XDG_CONFIG_HOME") or os.path.join(home, ".config")
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(home, ".cache")
    if sys.platform.startswith(("linux", "freebsd")):
        wanted = [os.path.join(config, "matplotlib"), os.path.join(cache, "matplotlib")]
    else:
        wanted = [os.path.join(home, ".matplotlib")]
    if all(_writable_folder(p) for p in wanted):
        return
    from core.private_folder import private_temp_folder

    folder = private_temp_folder("anklecam-matplotlib")
    if folder is not None:
        os.environ["MPLCONFIGDIR"] = folder


def cmd_gui(args) -> int:
    from app.launcher import run_gui

    return run_gui(args)


def cmd_cameras(args) -> int:
    from core.capture.webcam import list_cameras

    cams = list_cameras()
    if not cams:
        emit({"cameras": []}, args.json, NO_WEBCAM_TEXT)
        return 0
    if not args.check:
        emit({"cameras": [c.__dict__ for c in cams]}, args.json,
             "\n".join(f"{c.name} ({c.backend}): {c.width}x{c.height} at {c.fps:g} fps ({c.fourcc})" for c in cams))
        return 0
    from core.capture.webcam import OpenCvCamera, check_camera

    checks = [check_camera(OpenCvCamera(int(c.name.split()[-1]), k), args.seconds) for k, c in enumerate(cams)]
    emit({"cameras": [c.as_dict() for c in checks]}, args.json, "\n".join(c.text() for c in checks))
    return 0


NO_WEBCAM_TEXT = ("no webcam found: connect two UVC webcams by USB (each on its own USB controller if you can), "
                  "see the README's \"Setting up two webcams\"; or run `anklecam gui --simulate`")


def main(argv: list[str] | None = None) -> int:
    import multiprocessing

    multiprocessing.freeze_support()  # the camera and analysis processes, should the app ever be frozen
    quiet_libraries()
    inert_streams()
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = build_parser().parse_args(argv)
        for name in TEXT_ARGUMENTS:  # paths stay as the bytes they were, to be found again
            if isinstance(getattr(args, name, None), str):
                setattr(args, name, readable_argument(getattr(args, name)))
        if getattr(args, "func", None) is None:
            build_parser().print_help()
            return 0
        return int(args.func(args) or 0)
    except AnkleCamError as exc:
        say(f"anklecam: error: {terminal_text(str(exc), lines=False)}\n")
        return EXIT_ERROR
    except KeyboardInterrupt:
        say("anklecam: interrupted\n")
        return 130
    except Exception as exc:  # the CLI promises one line, never a traceback
        from core.files import NO_ROOM_ERRNOS, disk_full_error

        if isinstance(exc, OSError) and exc.errno in NO_ROOM_ERRNOS and exc.filename:  # a file, not the stdout
            full = disk_full_error(Path(exc.filename).parent, exc.filename)
            say(f"anklecam: error: {terminal_text(str(full), lines=False)}\n")
            return EXIT_ERROR
        say(f"anklecam: unexpected error ({type(exc).__name__}: {terminal_text(str(exc), lines=False)}); please "
            "report it\n")
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
