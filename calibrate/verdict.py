"""The answer a result opens with: **use it**, **use it with care** or **do not use it**, and why.

:func:`judge` applies four checks to a finished :class:`calibrate.result.CalibrationResult` (the
solver's typed record and the per-camera figures calibration.yaml holds); the verdict is the
worst of them. The rules (docs/CALIBRATE.md, "The verdict"):

- **coverage**: board poses (groups) the solve used and each camera's views. Fewer than
  :data:`MIN_GROUPS` groups where a fixed camera sees a static board (a wrist camera, or a board
  on the tool, gets a new viewpoint from every arm pose), or a camera with fewer than
  :data:`MIN_VIEWS` views: care; a camera
  of the rig that was not calibrated, or fewer than :data:`MIN_SAMPLES` samples: do not use.
- **agreement** of the model's 1-sigma and the jackknife's (the solve's disagreement warning's
  test: beyond :data:`calibrate.bundle.empirical.DISAGREE` either way): care. No 1-sigma at all
  (the pose-level methods closed-form, paper, two-step): care, nothing says how good it is.
- **residuals**: a camera's reprojection RMS above :data:`HIGH_RMS_PX`: care; above
  :data:`BAD_RMS_PX`: do not use (pose level: the AXB = YC loop RMS above :data:`HIGH_LOOP_MM`
  or :data:`HIGH_LOOP_DEG`: care).
- **outliers**: the share of views (pose level: samples) flagged above :data:`OUTLIER_CARE`:
  care; above :data:`OUTLIER_REJECT`: do not use.

:func:`result_warnings` are the warnings that follow from the same figures (views with a large
residual, a camera without a 1-sigma or without views); :func:`finish` adds them to the result's
warnings and the verdict to ``result.extra["verdict"]`` before calibration.yaml is written, so
the terminal, the file and the report say the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

USE, CARE, REJECT = "use it", "use it with care", "do not use it"
ANSWERS = (USE, CARE, REJECT)  # by level: 0, 1, 2

MIN_SAMPLES = 6  # fewer samples used: do not use
MIN_GROUPS = 3  # fewer board poses: care
MIN_VIEWS = 10  # a camera with fewer views used: care
HIGH_RMS_PX = 1.0  # a camera's (or a kept view's) reprojection RMS above this: care (a warning per view)
BAD_RMS_PX = 3.0  # a camera's reprojection RMS above this: do not use
HIGH_LOOP_MM, HIGH_LOOP_DEG = 2.0, 0.2  # pose level: the AXB = YC loop RMS above these: care
OUTLIER_CARE, OUTLIER_REJECT = 0.10, 0.25  # share of views (samples) flagged


@dataclass(frozen=True)
class Check:
    name: str  # coverage | agreement | residuals | outliers
    level: int  # 0: use it, 1: with care, 2: do not use it
    text: str


@dataclass(frozen=True)
class Verdict:
    checks: tuple[Check, ...]

    @property
    def level(self) -> int:
        return max((c.level for c in self.checks), default=0)

    @property
    def answer(self) -> str:
        return ANSWERS[self.level]

    def reasons(self) -> list[str]:
        """Every check as ``"name: text"``, the ones that decided the answer first."""
        return [f"{c.name}: {c.text}" for c in sorted(self.checks, key=lambda c: -c.level)]

    def to_dict(self) -> dict:
        """calibration.yaml's ``verdict``: ``{answer, reasons}``."""
        return {"answer": self.answer, "reasons": self.reasons()}

    def line(self) -> str:
        """The terminal's and the report's first line."""
        return f"verdict: {self.answer.upper()}"


def _used_views(result) -> list:
    rec = result.record
    return [] if rec is None else [v for v in rec.views if v.rms_px is not None]


def _coverage(result, cameras) -> Check:
    views = _used_views(result)
    kept = [v for v in views if not v.outlier]
    groups = {v.group for v in kept} if kept else set((result.record.board_poses if result.record else {}) or ())
    missing = [n for n in (cameras or ()) if n not in result.cameras]
    per_cam = {n: sum(v.camera == n for v in kept) for n in result.cameras} if views else {}
    few = [f"{n} ({k})" for n, k in per_cam.items() if k < MIN_VIEWS]
    # board poses matter where a fixed camera sees a static board (each group is one view of it);
    # a wrist camera (or a board on the tool) gets a new viewpoint from every arm pose
    static_fixed = any(c.mount == "fixed" for c in result.cameras.values()) and (
        result.record is None or result.record.T_tcp_board is None)
    n_g = len(groups)
    text = f"{result.samples_used} samples" + (f" in {n_g} board pose{'' if n_g == 1 else 's'}" if groups else "")
    if per_cam:
        text += ", views used per camera " + ", ".join(f"{n} {k}" for n, k in per_cam.items())
    if missing or result.samples_used < MIN_SAMPLES:
        why = (f"camera {', '.join(missing)} not calibrated" if missing else
               f"fewer than {MIN_SAMPLES} samples")
        return Check("coverage", 2, f"{text}: {why}")
    if (static_fixed and groups and n_g < MIN_GROUPS) or few:
        why = (f"fewer than {MIN_GROUPS} board poses for a fixed camera" if static_fixed and groups and n_g < MIN_GROUPS
               else
               f"fewer than {MIN_VIEWS} views for {', '.join(few)}")
        return Check("coverage", 1, f"{text}: {why}; record more for a trustworthy 1-sigma")
    return Check("coverage", 0, text)


def jackknife_ratios(cam) -> tuple[float, float] | None:
    """``(translation, rotation)`` of the camera's empirical 1-sigma over the model's it is compared
    with (``sigma_empirical.model_seen``, else ``sigma_model``, else the reported), or None."""
    emp = (cam.extra or {}).get("sigma_empirical")
    if not emp:
        return None
    model = emp.get("model_seen") or cam.extra.get("sigma_model") or {
        "translation_mm": cam.sigma_translation_mm, "rotation_deg": cam.sigma_rotation_deg}
    return tuple(float(emp[k]) / float(model[k]) if model.get(k) else float("nan")
                 for k in ("translation_mm", "rotation_deg"))


def _agreement(result) -> Check:
    from hybrid_handeye.calibrate.bundle.empirical import DISAGREE

    if all(c.sigma_translation_mm is None for c in result.cameras.values()):
        return Check("agreement", 1, f"method {result.method} gives no 1-sigma, so nothing says how good the "
                                     "answer is; --method auto gives one")
    parts, off = [], []
    for name, cam in result.cameras.items():
        r = jackknife_ratios(cam)
        if r is None:
            continue
        parts.append(f"{name} x{r[0]:.2f} / x{r[1]:.2f}")
        if max(r) > DISAGREE or min(r) < 1 / DISAGREE:
            off.append(name)
    if not parts:
        return Check("agreement", 0, "no jackknife (too few groups or samples to compare the 1-sigma with)")
    text = "the jackknife's 1-sigma over the model's (translation / rotation): " + ", ".join(parts)
    if off:
        return Check("agreement", 1, f"{text}: {', '.join(off)} beyond {DISAGREE:g}x, so the model misses an error "
                                     "(see the warnings)")
    return Check("agreement", 0, f"{text}, within {DISAGREE:g}x")


def _residuals(result) -> Check:
    rms = {n: c.extra.get("reprojection_rms_px") for n, c in result.cameras.items()}
    rms = {n: float(v) for n, v in rms.items() if v is not None and np.isfinite(v)}
    if rms:
        text = "reprojection RMS " + ", ".join(f"{n} {v:.3f} px" for n, v in rms.items())
        worst = max(rms.values())
        if worst > BAD_RMS_PX:
            return Check("residuals", 2, f"{text}: above {BAD_RMS_PX:g} px, the model does not fit the images "
                                         "(intrinsics, board size, a camera that moved)")
        if worst > HIGH_RMS_PX:
            return Check("residuals", 1, f"{text}: above {HIGH_RMS_PX:g} px (focus, motion blur, the intrinsics)")
        return Check("residuals", 0, text)
    loop = result.record.loop if result.record is not None else None
    if loop is None:
        return Check("residuals", 0, "no residuals to judge")
    text = f"AXB = YC loop RMS {loop.translation_mm_rms:.3f} mm, {loop.rotation_deg_rms:.4f} deg"
    if loop.translation_mm_rms > HIGH_LOOP_MM or loop.rotation_deg_rms > HIGH_LOOP_DEG:
        return Check("residuals", 1, f"{text}: above {HIGH_LOOP_MM:g} mm or {HIGH_LOOP_DEG:g} deg")
    return Check("residuals", 0, text)


def _outliers(result) -> Check:
    views = _used_views(result)
    if views:
        n, of, what = sum(v.outlier for v in views), len(views), "views"
    else:
        n = len(result.record.outlier_samples) if result.record is not None else 0
        of, what = max(int(result.samples_used), 1), "samples"
    share = n / max(of, 1)
    text = f"{n} of {of} {what} flagged" if n else f"none of {of} {what} flagged"
    level = 2 if share > OUTLIER_REJECT else 1 if share > OUTLIER_CARE else 0
    if level:
        text += f" (over {100 * (OUTLIER_REJECT if level == 2 else OUTLIER_CARE):.0f} %: check the board, the " \
                "intrinsics and that nothing moved)"
    return Check("outliers", level, text)


def judge(result, cameras=None) -> Verdict:
    """The verdict of ``result`` (``cameras``: the rig's camera names, to see one left out)."""
    return Verdict((_coverage(result, cameras), _agreement(result), _residuals(result), _outliers(result)))


def result_warnings(result) -> list[str]:
    """Warnings that follow from the result's own figures: kept views whose reprojection RMS is
    above HIGH_RMS_PX (the solver's per-view residuals), a camera without a 1-sigma."""
    out = []
    high = sorted((v for v in _used_views(result) if not v.outlier and v.rms_px > HIGH_RMS_PX),
                  key=lambda v: -v.rms_px)
    if high:
        names = ", ".join(f"{v.camera}:{v.sample}" for v in high[:8])
        out.append(f"{len(high)} views kept in the solve have a reprojection RMS above {HIGH_RMS_PX:.1f} px "
                   f"({names}{', ...' if len(high) > 8 else ''}): check focus, motion blur and the board's flatness.")
    for name, cam in result.cameras.items():
        if cam.sigma_translation_mm is None and cam.covariance is None:
            out.append(f"camera '{name}': no 1-sigma was estimated by method {result.method}.")
    return out


def finish(result, cameras=None) -> Verdict:
    """Add :func:`result_warnings` to ``result.warnings`` and the verdict to
    ``result.extra["verdict"]`` (calibration.yaml's ``verdict``); returns the verdict."""
    result.warnings.extend(w for w in result_warnings(result) if w not in result.warnings)
    verdict = judge(result, cameras)
    result.extra = {"verdict": verdict.to_dict(), **{k: v for k, v in result.extra.items() if k != "verdict"}}
    return verdict
