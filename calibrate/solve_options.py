"""The ``calibrate`` command's options, parsed once from the command line into :class:`SolveOptions`;
the library (calibrate.pipeline, calibrate.dataset, calibrate.export) takes that object or its
parts, never the argparse namespace.

Every default lives in the dataclass that uses it: how views are read in
:class:`calibrate.dataset.LoadOptions`, the image-level solve in
:class:`calibrate.bundle.BundleOptions`, the rest here. The command line's flags default to
"not given" so that nothing restates them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hybrid_handeye.calibrate.bag_options import BagOptions
from hybrid_handeye.calibrate.bundle import BundleOptions
from hybrid_handeye.calibrate.dataset import LoadOptions
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.export import FrameNames
from hybrid_handeye.calibrate.solvers.two_step import DEFAULT_HANDEYE_METHOD


@dataclass(frozen=True)
class SolveOptions:
    """``load.min_corners`` holds for the solve too (calibrate.pipeline passes it to the bundle
    adjustment), so the fewest corners a view needs is set in one place."""

    load: LoadOptions = field(default_factory=LoadOptions)
    bundle: BundleOptions = field(default_factory=BundleOptions)
    handeye_method: str = DEFAULT_HANDEYE_METHOD  # OpenCV's AX = XB method for the two-step solver
    frames: FrameNames = field(default_factory=FrameNames)  # the exports' frame names
    # the arm's error model (calibrate/bundle/model_choice.py): choose by cross-validated prediction,
    # or one of its candidates by name (errors-in-variables: bundle.robot_error; exact: not)
    arm_model: str = "errors-in-variables"
    report: bool = True  # also report.html, the figures and the exports
    validate: int = 0  # samples held out of the solve and predicted from the result (calibrate.validation)
    validate_seed: int = 0  # which ones: deterministic for a seed
    solve_cache: bool = True  # reuse the result of an identical earlier solve (calibrate.solve_cache)

    @classmethod
    def from_args(cls, args) -> SolveOptions:
        """The options of ``handeye calibrate`` (an argparse namespace; a flag left out or None
        keeps its default). Raises CalibrationInputError naming the flag of an impossible value."""
        _check_values(args)

        def given(*names) -> dict:
            return {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}

        cache = not getattr(args, "no_cache", False)
        load = LoadOptions(detector_params=parse_detector_params(getattr(args, "detector_param", None)),
                           bag=BagOptions.from_args(args), detection_cache=cache,
                           **given("workers", "use_recorded_detections", "use_rejected_views", "min_corners"))
        arm_model = "exact" if getattr(args, "no_robot_error", False) else getattr(args, "arm_model", None)
        arm_model = arm_model or cls.arm_model
        bundle = BundleOptions(**given("board_mount", "refine_intrinsics", "loss", "loss_scale_px", "outlier_factor",
                                       "kinematics", "arm_noise"),
                               check_board_scale=not getattr(args, "no_board_scale_check", False),
                               estimate_board_scale=bool(getattr(args, "estimate_board_scale", False)),
                               robot_error=arm_model != "exact", pose_field=arm_model == "smooth",
                               empirical_sigma=not getattr(args, "no_empirical_sigma", False))
        return cls(load=load, bundle=bundle, frames=FrameNames.parse(getattr(args, "frame_name", None)),
                   report=not getattr(args, "no_report", False), arm_model=arm_model, solve_cache=cache,
                   **given("handeye_method", "validate", "validate_seed"))


_CHECKS = (
    ("workers", "--workers", lambda v: v >= 1, "at least 1"),
    ("min_corners", "--min-corners", lambda v: v >= 4, "at least 4 (PnP needs four corners)"),
    ("loss_scale_px", "--loss-scale-px", lambda v: v > 0, "a positive number of pixels"),
    ("outlier_factor", "--outlier-factor", lambda v: v > 1, "greater than 1"),
    ("validate", "--validate", lambda v: v >= 1, "at least 1 held-out sample"),
)


def _check_values(args) -> None:
    for name, flag, ok, need in _CHECKS:
        value = getattr(args, name, None)
        if value is not None and not ok(value):
            raise CalibrationInputError(f"{flag} {value} is not allowed: it must be {need}.")


def parse_detector_params(items) -> dict:
    """``["minMarkers=2", "adaptiveThreshWinSizeMax=31"]`` -> ``{"minMarkers": 2, ...}`` (numbers
    parsed as int or float; ``true``/``false`` as bool; other words, such as OpenCV constant names
    like ``CORNER_REFINE_SUBPIX``, kept as text for the detector to resolve)."""
    out = {}
    for item in items or []:
        if "=" not in str(item):
            raise CalibrationInputError(f"detector setting {item!r} must be KEY=VALUE, e.g. "
                                        "--detector-param adaptiveThreshWinSizeMax=31.")
        key, value = (s.strip() for s in str(item).split("=", 1))
        low = value.lower()
        if low in ("true", "false"):
            out[key] = low == "true"
            continue
        if not key or not value:
            raise CalibrationInputError(f"detector setting {item!r} must be KEY=VALUE with both parts, e.g. "
                                        "--detector-param adaptiveThreshWinSizeMax=31.")
        try:
            out[key] = int(value, 0)
        except ValueError:
            try:
                out[key] = float(value)
            except ValueError:
                out[key] = value
    return out
