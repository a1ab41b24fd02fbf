"""``handeye calibrate INPUT --out DIR [--method M] [--initial-guess FILE]``.

INPUT is a pose table ``.csv`` (solved here, pose level), an ``.mcap`` recording or a capture
folder (image level: calibrate.pipeline). Writes ``DIR/calibration.yaml`` (cameras ``wrist``
and ``fixed`` for pose tables) and prints a short summary in mm and degrees.
"""

from __future__ import annotations

from pathlib import Path

from hybrid_handeye.calibrate import bag_options
from hybrid_handeye.calibrate.methods import AUTO, METHODS


def add_arguments(parser) -> None:
    parser.add_argument("input", metavar="INPUT",
                        help="an .mcap recording, a pose table .csv or a capture folder")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder for calibration.yaml")
    parser.add_argument("--method", default=AUTO, choices=METHODS,
                        help="solver (default auto: the most accurate the input allows: for recordings, capture "
                             "folders and bags, bundle adjustment over every corner; for pose tables, ml). ml "
                             "(closed form + maximum-likelihood refinement), paper, two-step and closed-form work "
                             "on poses (PnP board poses of the first wrist and fixed camera for image inputs)")
    parser.add_argument("--initial-guess", metavar="FILE", default=None,
                        help="YAML with X and Y as 4x4 matrices in metres (the paper method's start)")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress on stderr (board detection per view, solver iterations); the summary "
                             "is printed")
    parser.add_argument("--no-report", action="store_true",
                        help="write only calibration.yaml (no report.html, figures or exports; with --force an "
                             "earlier result's report and exports are removed, as they would describe it)")
    parser.add_argument("--force", action="store_true",
                        help="replace an earlier result in --out (its calibration.yaml, report and exports, swapped "
                             "only once the new result is complete; other files are left alone)")
    parser.add_argument("--frame-name", action="append", default=[], metavar="OURS=THEIRS",
                        help="frame name to use in the ROS 2 / URDF exports, e.g. tcp=tool0 (repeatable; the "
                             "defaults are the contract's names tcp, base and the camera names)")
    parser.add_argument("--handeye-method", default=None,
                        choices=("park", "tsai", "horaud", "andreff", "daniilidis"),
                        help="OpenCV AX=XB method used by --method two-step (default park)")
    _add_image_options(parser.add_argument_group("image-level options (.mcap recordings and capture folders)"))
    bag_options.add_arguments(parser)  # ROS 2 bags as INPUT (docs/ROS2.md)


def _add_image_options(img) -> None:
    img.add_argument("--refine-intrinsics", action="store_true",
                     help="also refine fx, fy, cx, cy and k1..k3 of every camera (needs many varied views)")
    img.add_argument("--board-mount", choices=("static", "tool"), default=None,
                     help="static: the board stands still within each group (default); tool: the board is "
                          "fixed to the tool and only fixed cameras see it")
    img.add_argument("--workers", type=int, default=None, metavar="N",
                     help="board detection worker processes (default: all cores)")
    img.add_argument("--detector-param", action="append", default=[], metavar="KEY=VALUE",
                     help="an OpenCV aruco/ChArUco detector parameter (repeatable), or refine_window=PX")
    img.add_argument("--use-recorded-detections", action="store_true",
                     help="use the detections stored in the recording instead of re-detecting the images")
    img.add_argument("--use-rejected-views", action="store_true",
                     help="also use views the acquisition rejected (blur, high reprojection error)")
    img.add_argument("--min-corners", type=int, default=None, metavar="N",
                     help="ignore views with fewer corners (default 4)")
    img.add_argument("--loss", choices=("huber", "cauchy", "linear"), default=None,
                     help="robust loss on the reprojection errors (default huber)")
    img.add_argument("--loss-scale-px", type=float, default=None, metavar="PX",
                     help="robust loss scale in pixels (default: estimated from the residuals)")
    img.add_argument("--no-board-scale-check", action="store_true",
                     help="solve even when the arm's motion puts the board at another size than the rig file says "
                          "(default: a warning beyond 0.2 %%, an error beyond 1 %%)")
    img.add_argument("--estimate-board-scale", action="store_true",
                     help="estimate the board's size (a scale factor with its 1-sigma) from the arm's motion instead "
                          "of trusting board.square_length_m")
    img.add_argument("--no-robot-error", action="store_true",
                     help="take the arm's poses (T_base_tcp) as exact; default: each is an observation whose noise "
                          "(robot translation and rotation) is estimated with the pixel noise")
    img.add_argument("--arm-model", choices=("choose", "exact", "errors-in-variables", "smooth"), default=None,
                     help="the arm's error model: choose (exact or errors-in-variables, by each one's jackknife "
                          "prediction of the samples it left out), exact "
                          "(= --no-robot-error), errors-in-variables (default: each arm pose an observation) or "
                          "smooth (beside that, an error field smooth over the workspace, no joints needed)")
    img.add_argument("--arm-noise", choices=("auto", "pooled", "per-axis"), default=None,
                     help="the arm's noise levels with errors in variables: one for translation and one for "
                          "rotation (pooled), one per tool axis (per-axis), or auto (default: one per kind until "
                          "the data tell its tool axes apart)")
    img.add_argument("--kinematics", choices=("auto", "estimate", "consider", "off"), default=None,
                     help="the robot's kinematic error, from the recorded joints: estimate small DH corrections "
                          "(prior: robot.kinematic_accuracy), consider (only widen the 1-sigma by it), off, or auto "
                          "(default: estimate where the data support it, else consider)")
    img.add_argument("--no-empirical-sigma", action="store_true",
                     help="skip the empirical 1-sigma (a jackknife of the solve) reported beside the model's")
    img.add_argument("--no-cache", action="store_true",
                     help="detect and solve from scratch: read and write neither the detection cache beside the "
                          "input nor the solve cache (a second run of the same input, options and software reuses "
                          "both; docs/CALIBRATE.md)")
    img.add_argument("--validate", type=int, default=None, metavar="K",
                     help="hold K samples out of the solve (spread over the groups) and report how well the result "
                          "predicts their board corners from their arm poses (px, mm at the board) beside what its "
                          "1-sigma predicts; the result written is the solve without them")
    img.add_argument("--validate-seed", type=int, default=None, metavar="N",
                     help="which samples --validate holds out (default 0; the same seed picks the same samples)")
    img.add_argument("--outlier-factor", type=float, default=None, metavar="F",
                     help="flag views whose RMS exceeds F times the median view RMS (default 3)")


def run(args) -> int:
    from hybrid_handeye.calibrate.errors import CalibrationInputError
    from hybrid_handeye.calibrate.output import claim_output, earlier_result, refuse_earlier_result
    from hybrid_handeye.calibrate.result import load_initial_guess
    from hybrid_handeye.calibrate.solve_options import SolveOptions
    from hybrid_handeye.recordings.calibration_file import CALIBRATION_FILE

    path = Path(args.input)
    out_dir = Path(args.out)
    options = SolveOptions.from_args(args)
    guess = load_initial_guess(args.initial_guess) if args.initial_guess else None
    suffix = path.suffix.lower()
    if not path.exists():
        raise CalibrationInputError(f"{path} does not exist. INPUT must be an .mcap recording made by 'handeye "
                                    "acquire', a pose table .csv or a capture folder.")
    if not (suffix in (".csv", ".mcap") or path.is_dir()):
        raise CalibrationInputError(
            f"{path}: unknown input type '{path.suffix or '(no extension)'}'. INPUT must be an .mcap recording, "
            "a pose table .csv or a capture folder (a directory with rig.yaml, samples.csv and images/).")
    check_output_dir(out_dir)
    refuse_earlier_result(out_dir, bool(getattr(args, "force", False)))
    gone = [n for n in earlier_result(out_dir) if n != CALIBRATION_FILE]
    if gone and not options.report:
        print(f"--no-report: the earlier result's {', '.join(gone)} in {out_dir} will be removed once the new "
              "calibration.yaml is in, as they describe the earlier result.")
    with claim_output(out_dir):
        result, report = _solve_into(path, suffix, out_dir, args, options, guess)
    print(summary(result, out_dir / CALIBRATION_FILE))
    if report is not None:
        print(f"  report: {report}")
    return 0


def _solve_into(path: Path, suffix: str, out_dir: Path, args, options, guess):
    """Solve ``path`` and write the result into ``out_dir`` (calibrate.pipeline, every input kind);
    returns it and the report's path (or None)."""
    from hybrid_handeye.calibrate import pipeline
    from hybrid_handeye.calibrate.progress import Progress

    pose_table = suffix == ".csv" and not path.is_dir()
    if pose_table:
        refuse_image_options(args, path)
    progress = None if pose_table else Progress(quiet=bool(getattr(args, "quiet", False)))
    try:
        result = pipeline.calibrate_path(path, out_dir, method=args.method, initial_guess=guess, options=options,
                                         progress=progress, guess_source=args.initial_guess)
    except OSError as exc:
        if not pose_table:
            raise
        raise _out_error(out_dir, exc) from None
    finally:
        if progress is not None:
            progress.finish()
    report = out_dir / "report.html" if options.report and (out_dir / "report.html").exists() else None
    return result, report


IMAGE_OPTIONS = ("refine_intrinsics", "board_mount", "workers", "detector_param", "use_recorded_detections",
                 "use_rejected_views", "min_corners", "loss", "loss_scale_px", "no_board_scale_check",
                 "outlier_factor", "estimate_board_scale", "no_robot_error", "no_empirical_sigma", "kinematics",
                 "validate", "validate_seed", "arm_model", "arm_noise", "no_cache")


def refuse_image_options(args, path: Path) -> None:
    """The image-level options do nothing on a pose table: name them rather than ignore them."""
    from hybrid_handeye.calibrate.errors import CalibrationInputError

    given = ["--" + n.replace("_", "-") for n in IMAGE_OPTIONS if getattr(args, n, None) not in (None, False, [])]
    if given:
        raise CalibrationInputError(
            f"{', '.join(given)} {'applies' if len(given) == 1 else 'apply'} to images (.mcap recordings and "
            f"capture folders), but {path} is a pose table, which holds board poses only. Leave "
            f"{'it' if len(given) == 1 else 'them'} out, or give the recording or capture folder instead.")


def check_output_dir(out_dir: Path) -> None:
    """Fail before any work when ``--out`` cannot hold ``calibration.yaml``: an existing file, a
    ``calibration.yaml`` that is a folder, or a folder that cannot be created or written."""
    import os

    from hybrid_handeye.calibrate.errors import CalibrationInputError
    from hybrid_handeye.recordings.calibration_file import CALIBRATION_FILE

    if out_dir.exists() and not out_dir.is_dir():
        raise CalibrationInputError(f"--out {out_dir} is an existing file, not a folder. Give a folder for "
                                    "calibration.yaml and the report (it is created if missing).")
    target = out_dir / CALIBRATION_FILE
    if target.is_dir():
        raise CalibrationInputError(f"--out {out_dir}: {target} is a folder, so the result cannot be written "
                                    "there. Remove or rename it, or give another --out folder.")
    # Nothing is created until there is a result to write: find where the folder would be made.
    base = out_dir
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise CalibrationInputError(f"--out {out_dir} cannot be created: {base} is a file, not a folder. Give "
                                    "a folder for calibration.yaml and the report.")
    if not os.access(base, os.W_OK | os.X_OK):
        raise CalibrationInputError(f"--out {out_dir} is not writable ({base} is read-only for you). Give a "
                                    "folder you can write to.")


def _out_error(out_dir: Path, exc: OSError):
    from hybrid_handeye.calibrate.errors import CalibrationInputError

    why = exc.strerror or str(exc)
    where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(out_dir) else ""
    return CalibrationInputError(f"--out {out_dir}: cannot write the result there: {why}{where}. Give a folder "
                                 "you can write to (it is created if missing).")


def verdict_lines(result) -> list[str]:
    """The terminal's opening: the verdict and its reasons (calibration.yaml's ``verdict``)."""
    from hybrid_handeye.calibrate.verdict import judge

    v = result.extra.get("verdict") or judge(result).to_dict()
    return [f"verdict: {v['answer'].upper()}"] + [f"  {r}" for r in v["reasons"]]


def deploy_line(result, written: Path | None) -> str:
    """Which transform to deploy and where it went (``written`` None: nothing written yet)."""
    from hybrid_handeye.calibrate.export import EXPORT_FILES

    names = ", ".join(f"T_{c.parent}_{n}" for n, c in result.cameras.items())
    exports = [n for n in EXPORT_FILES if (written.parent / n).exists()] if written is not None else []
    line = f"deploy: each camera's matrix ({names})" + (f" in {written}" if written is not None else "") + (
        f", the same in {', '.join(exports)} beside it" if exports else "")
    if any(c.T_physical is not None for c in result.cameras.values()):
        line += ("; they go with the TCP poses the controller reports (the physical transforms beside them need "
                 "the arm's kinematic corrections applied: docs/CALIBRATE.md)")
    return line


def summary(result, written: Path) -> str:
    """A few labelled lines: each camera's pose (mm, degrees) and 1-sigma, residuals, warnings."""
    import numpy as np
    from hybrid_handeye import transforms as tf
    from hybrid_handeye.calibrate.result import inflation_text

    lines = verdict_lines(result)
    lines.append(f"calibration ({result.method}, {result.samples_used} samples) -> {written}")
    lines.append(deploy_line(result, written))
    for name, c in result.cameras.items():
        T = np.asarray(c.T)
        t = T[:3, 3] * 1e3
        w = tf.log_so3(T[:3, :3])
        ang = float(np.degrees(np.linalg.norm(w)))
        axis = w / np.linalg.norm(w) if ang > 0 else np.zeros(3)
        line = (f"  {name:<8} T_{c.parent}_{name}: translation [{t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}] mm, "
                f"rotation {ang:.3f} deg about [{axis[0]:.3f}, {axis[1]:.3f}, {axis[2]:.3f}]")
        if c.sigma_rotation_deg is not None and c.sigma_translation_mm is not None:
            line += f"  (1-sigma {c.sigma_translation_mm:.3f} mm, {c.sigma_rotation_deg:.4f} deg"
            emp = c.extra.get("sigma_empirical")
            kin = c.extra.get("sigma_robot_kinematics")
            if kin:
                line += f"; robot kinematics' share {kin['translation_mm']:.3f} mm, {kin['rotation_deg']:.4f} deg"
            if emp:
                line += f"; empirical {emp['translation_mm']:.3f} mm, {emp['rotation_deg']:.4f} deg"
            inflated = inflation_text({q: f["factor"] for q, f in (c.extra.get("sigma_inflation") or {}).items()})
            if inflated:
                line += f"; inflated: {inflated}"
            line += ")"
        lines.append(line)
    noise = result.extra.get("noise") or {}
    if "robot_translation_mm" in noise:
        lv = noise.get("robot_levels") or {}
        how = (f"; translation {lv['translation']}, rotation {lv['rotation']}" if lv else "")
        lines.append(f"  noise estimated: corners {noise['pixel_px']:.3f} px, arm "
                     f"{noise['robot_translation_mm']:.3f} mm / {noise['robot_rotation_deg']:.4f} deg per axis "
                     f"(RMS over the tool axes{how})")
    choice = result.extra.get("arm_model_choice")
    if choice:
        lines.append(f"  arm model: {choice['chosen']}, chosen because {choice['why']}")
    kin = result.extra.get("robot_kinematics") or {}
    if kin:
        scale = kin.get("prior_scale") or {}
        field = kin.get("model") == "pose field"
        terms, prior = ("the pose field", "its prior") if field else ("DH corrections", "robot.kinematic_accuracy")
        what = ((f"estimated ({terms}" + (f", prior {scale['factor']:.2f}x {prior}"
                                          if scale.get("estimated") else "") + ")") if kin.get("applied") else
                "in the 1-sigma, not estimated" if kin.get("mode") not in (None, "off") else "not modelled")
        lines.append(f"  robot kinematics: {what}" + (f", through {kin['model_note']}" if kin.get("model_note") else "")
                     + (f": {kin['why']}" if kin.get("why") else ""))
    loop = result.record.loop if result.record is not None else None
    if loop is not None:
        lines.append(f"  residual AXB vs YC: RMS {loop.translation_mm_rms:.3f} mm, {loop.rotation_deg_rms:.4f} deg "
                     f"(max {loop.translation_mm_max:.3f} mm, {loop.rotation_deg_max:.4f} deg)")
    lines.extend(validation_lines(result.extra.get("cross_validation")))
    lines.extend(validation_lines(result.extra.get("validation")))
    for w in result.warnings:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)


def validation_lines(val: dict | None) -> list[str]:
    """The held-out prediction (calibrate.validation) in the summary: per camera, measured RMS
    beside what the 1-sigma predicts."""
    if not val:
        return []
    if "folds" in val:  # the cross-validation of calibrate.validation.cross_validated
        out = [f"  prediction of new views (cross-validated: each sample predicted by one of {val['folds']} "
               "jackknife solves that left it out, from its reported arm pose):"]
    else:
        out = [f"  held-out prediction ({len(val['held_out_samples'])} samples the solve did not use: "
               f"{', '.join(map(str, val['held_out_samples']))}):"]
    for name, c in val["cameras"].items():
        line = f"    {name:<8} {c['views']} views: RMS {c['rms_px']:.3f} px, {c['rms_mm']:.3f} mm at the board"
        if c.get("predicted_rms_px") is not None:
            line += (f"; the 1-sigma predicts {c['predicted_rms_px']:.3f} px, {c['predicted_rms_mm']:.3f} mm "
                     f"(ratio {c['ratio']:.2f})")
        if c.get("worst_view"):
            line += f"; worst: sample {c['worst_view']['sample']} at {c['worst_view']['rms_px']:.3f} px"
        out.append(line)
    if val.get("unpredicted_views"):
        out.append(f"    {val['unpredicted_views']} held-out view(s) had no board pose to predict from")
    return out
