"""The calibration report's pages: ``DIR/report.html`` (self-contained, figures embedded) and
``DIR/report.md`` with the figures beside it in ``DIR/report_files/``, from a
:class:`calibrate.report_data.ReportData`. Figures are drawn by :mod:`calibrate.report_figures`.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from hybrid_handeye.calibrate.report_data import (
    ReportData,
    camera_rows,
    derived_warnings,
    disagreement_remarks,
    fallback_views,
    group_remarks,
    group_rows,
    truth_remarks,
    uncertainty_rows,
    worst_views,
)
from hybrid_handeye.recordings.model import group_number

REPORT_FILES = "report_files"


def _fmt(v, spec=".3f", none="-") -> str:
    return none if v is None else format(v, spec)


def _vec(v, spec=".2f") -> str:
    return "[" + ", ".join(format(float(x), spec) for x in v) + "]"


def render_report(data: ReportData, out: Path, export_files: list[str] | None = None) -> Path:
    """Draw the figures and write ``report.html`` and ``report.md``; returns the HTML path."""
    from hybrid_handeye.calibrate import report_figures as figs

    files_dir = out / REPORT_FILES
    files_dir.mkdir(parents=True, exist_ok=True)
    figures: list[tuple[str, str, str]] = []  # (section, file name, caption)

    def add(section: str, name: str, draw: Callable[[], bytes | str | None], caption: str) -> None:
        # A figure that cannot be drawn costs the figure, not the report (calibration.yaml is
        # already written when the report is made).
        try:
            png = draw()
        except Exception as exc:
            data.warnings.append(f"report figure {name} could not be drawn ({type(exc).__name__}: {exc}).")
            return
        if png:
            if isinstance(png, str):  # an SVG chart
                (files_dir / name).write_text(png, encoding="utf-8")
            else:
                (files_dir / name).write_bytes(png)
            figures.append((section, name, caption))

    if data.views:
        add("residuals", "residuals_per_view.svg", lambda: figs.residuals_per_view(data),
            "Reprojection RMS of every view, per camera; the solver's outliers circled. Dashed lines separate groups.")
        add("residuals", "residual_distribution.svg", lambda: figs.residual_distribution(data),
            "Per-corner reprojection error (detected minus reprojected), per camera.")
        for k, v in enumerate(worst_views(data), start=1):
            add("worst", f"worst_view_{k}.jpg", lambda v=v: figs.draw_view(v, data.image_sizes.get(v.camera)),
                f"{v.camera}, sample {v.sample}, group {group_number(v.group)}: RMS {v.rms_px:.3f} px over "
                f"{len(v.ids)} corners"
                f"{' (outlier)' if v.outlier else ''}.")
    if data.pose_residuals:
        add("residuals", "pose_residuals.svg", lambda: figs.pose_residuals(data),
            "AXB = YC residual of every sample: rotation (deg) and translation (mm) of (A X B)^-1 (Y C).")
    add("groups", "groups.svg", lambda: figs.groups(data), "Residual per group (board pose) and camera.")
    if data.convergence.costs:
        info = data.convergence.facts()
        text = "; ".join(f"{k.replace('_', ' ')}: {v:.4g}" if isinstance(v, float) else f"{k.replace('_', ' ')}: {v}"
                         for k, v in info.items())
        rounds = data.convergence.round_iterations
        add("convergence", "convergence.svg", lambda: figs.convergence(list(data.convergence.costs), rounds),
            "Solver cost per iteration" + (f" ({text})." if text else ".")
            + (" Each round after the first starts again (dashed line) once outlier views were dropped or the "
               "robust loss rescaled." if len(rounds) > 1 else ""))
    add("rig", "rig.svg", lambda: figs.rig(data),
        "The rig in the base frame, from above and from the side: base axes, tcp poses (grey) and some tcp axes, "
        "wrist camera centres and optical axes, fixed cameras, the board in each group.")

    md = _markdown(data, figures, export_files or [])
    (out / "report.md").write_text(md, encoding="utf-8")
    page = _html(data, figures, files_dir, export_files or [])
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path


def _summary_lines(data: ReportData) -> list[tuple[str, str]]:
    r = data.result
    items = [("method", r.method), ("samples used", str(r.samples_used))]
    if data.source:
        items.insert(0, ("input", data.source))
    if data.board_text:
        items.append(("board", data.board_text))
    if data.views:
        items.append(("views", f"{len(data.views)} ({sum(v.outlier for v in data.views)} flagged as outliers)"))
    items.append(("written", _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")))
    return items


CAMERA_HEADER = ["camera", "mount", "T", "translation (mm)", "rotation (deg about axis)", "roll, pitch, yaw (deg)",
                 "1-sigma rot (deg)", "1-sigma trans (mm)", "views (outliers)", "reproj. RMS (px)"]


def _camera_table(data: ReportData, rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    """The cameras table; the per-view columns only when there are views (image level)."""
    n = len(CAMERA_HEADER) if data.views else len(CAMERA_HEADER) - 2
    return CAMERA_HEADER[:n], [_camera_cells(r)[:n] for r in rows]


def _camera_cells(r: dict) -> list[str]:
    return [r["camera"], r["mount"], f"T_{r['parent']}_{r['camera']}", _vec(r["t_mm"], ".3f"),
            f"{r['angle_deg']:.4f} about {_vec(r['axis'], '.4f')}", _vec(r["rpy_deg"], ".4f"),
            _fmt(r["sigma_rot_deg"], ".4f"), _fmt(r["sigma_t_mm"], ".3f"), f"{r['views']} ({r['outliers']})",
            _fmt(r["rms_px"], ".3f")]


TRUTH_HEADER = ["camera", "rotation error (deg)", "1-sigma rot (deg)", "translation error (mm)",
                "1-sigma trans (mm)", "error / 1-sigma (rot, trans)"]


def _ratio(err: float, sigma: float | None) -> str:
    return "-" if sigma is None or sigma <= 0 else f"{err / sigma:.2f}"


def _truth_cells(r: dict) -> list[str]:
    return [r["camera"], f"{r['err_rot_deg']:.4f}", _fmt(r["sigma_rot_deg"], ".4f"), f"{r['err_t_mm']:.3f}",
            _fmt(r["sigma_t_mm"], ".3f"),
            f"{_ratio(r['err_rot_deg'], r['sigma_rot_deg'])}, {_ratio(r['err_t_mm'], r['sigma_t_mm'])}"]


UNCERTAINTY_HEADER = ["camera", "model 1-sigma trans (mm)", "empirical 1-sigma trans (mm)", "empirical / model trans",
                      "model 1-sigma rot (deg)", "empirical 1-sigma rot (deg)", "empirical / model rot",
                      "jackknife over", "agree within 2x", "reported 1-sigma trans (mm), rot (deg)"]
UNCERTAINTY_TEXT = ("Beside the model's 1-sigma (from the noise levels below and the geometry of the views), an "
                    "empirical one: a delete-one jackknife of the solve over the units named (groups of board "
                    "poses, or blocks of samples). The model's 1-sigma in this table is the part a jackknife can "
                    "see: a kinematic error common to the whole session moves every unit alike, so its share is "
                    "left out here (calibration.yaml: sigma_empirical.model_seen; the whole model's is "
                    "sigma_model). About equal: the noise model explains the scatter of the answer. Empirical "
                    "well above the model: an error the model leaves out (pose-dependent robot kinematics, "
                    "intrinsics, a board that moved); trust the empirical value. Well below: the model "
                    "over-states a noise level, or too few units to tell. Beyond 2x either way the solve warns "
                    "(listed below). Where the jackknife exceeds the model beyond what its few units explain (a "
                    "chi-square test at 95 %), the reported 1-sigma (calibration.yaml's sigma) is inflated to "
                    "it; the last column then names the factor per quantity (reported over the model's 1-sigma, "
                    "calibration.yaml's sigma_inflation.<quantity>.factor), as the terminal's warning does.")


def _uncertainty_cells(r: dict) -> list[str]:
    return [r["camera"], _fmt(r["model_t_mm"], ".3f"), f"{r['emp_t_mm']:.3f}", _fmt(r["ratio_t"], ".2f"),
            _fmt(r["model_rot_deg"], ".4f"), f"{r['emp_rot_deg']:.4f}", _fmt(r["ratio_rot"], ".2f"),
            f"{r['units']} {r['by']}", "no: see the warning below" if r["disagree"] else "yes",
            f"{_fmt(r['reported_t_mm'], '.3f')}, {_fmt(r['reported_rot_deg'], '.4f')}"
            + (f" (inflated: {r['inflated']})" if r["inflated"] else "")]


NOISE_HEADER = ["noise level", "estimate", "per tool axis x, y, z"]


VALIDATION_HEADER = ["camera", "held-out views", "RMS px", "RMS mm at the board", "1-sigma predicts px",
                     "1-sigma predicts mm", "ratio"]


def _prediction_rows(val: dict) -> list[list[str]]:
    """Per camera of a ``validation`` or ``cross_validation`` section: its row of VALIDATION_HEADER."""
    def f(v, fmt=".3f"):
        return "-" if v is None else format(v, fmt)

    return [[n, str(c["views"]), f(c["rms_px"]), f(c["rms_mm"]), f(c["predicted_rms_px"]), f(c["predicted_rms_mm"]),
             f(c["ratio"], ".2f")] for n, c in val["cameras"].items()]


def _prediction_section(data: ReportData, key: str) -> Section | None:
    """How well the result predicts views it did not see: ``validation`` (``--validate K``: the
    samples held out of the solve) or ``cross_validation`` (every sample, by a jackknife solve
    that left it out: calibrate.validation.cross_validated)."""
    val = data.result.extra.get(key)
    if not val:
        return None
    beside = ("beside what the 1-sigma, the arm's and the corners' noise predict (ratio about 1: the 1-sigma is "
              "honest).")
    if key == "validation":
        return Section("validation", "Held-out prediction",
                       text=f"Samples {', '.join(map(str, val['held_out_samples']))} were left out of the solve; their "
                            "board corners predicted from their reported arm poses and this result (the board fitted "
                            f"on the other views), against the detected ones, {beside}",
                       table=(VALIDATION_HEADER, _prediction_rows(val)))
    return Section("cross-validation", "Prediction of new views (cross-validated)",
                   text=f"Each sample's board corners predicted from its reported arm pose by one of the "
                        f"{val['folds']} jackknife solves that left it out (the board fitted on that solve's "
                        f"views), against the detected ones: how well this result predicts views it has not seen, "
                        f"{beside}",
                   table=(VALIDATION_HEADER[:1] + ["views"] + VALIDATION_HEADER[2:], _prediction_rows(val)))


def _noise_section(data: ReportData) -> Section | None:
    """The noise levels the solve rests on, as calibration.yaml's ``noise`` has them."""
    nz = data.noise
    if not nz or "pixel_px" not in nz:
        return None
    rows = [["corner (pixel)", f"{nz['pixel_px']:.3f} px", "-"]]
    if "robot_translation_mm" in nz:
        rows.append(["robot translation (per sample)", f"{nz['robot_translation_mm']:.4f} mm",
                     _vec(nz.get("robot_translation_mm_tool_xyz", []), ".4f")])
        rows.append(["robot rotation (per sample)", f"{nz['robot_rotation_deg']:.5f} deg",
                     _vec(nz.get("robot_rotation_deg_tool_xyz", []), ".5f")])
        text = ("Estimated from the data (variance components): the scatter of the detected corners about the "
                "solution, and the error of the arm's reported pose T_base_tcp per sample (RMS over the tool "
                "axes), each treated as a measurement with its own noise. They set how much the images and the "
                "arm's poses each count, and the model's 1-sigma rests on them. A robot level near zero: the "
                "arm's poses agree with the images to within the pixel noise (the solve is the plain bundle "
                "adjustment). Tenths of a millimetre or hundredths of a degree and more: the arm's poses carry "
                "error the images see (its kinematics, reading noise), and the answer and its 1-sigma account "
                "for it.")
        levels = nz.get("robot_levels")
        if levels:
            text += (f" The arm's levels: translation {levels['translation']}, rotation {levels['rotation']} "
                     "(one level per kind unless the data tell the tool axes apart).")
    else:
        text = ("Estimated from the data: the scatter of the detected corners about the solution. The arm's "
                "reported poses were taken as exact (robot error not modelled), so the 1-sigma leaves the "
                "robot's share out.")
    return Section("noise", "Noise levels", text=text, table=(NOISE_HEADER, rows))


KINEMATICS_HEADER = ["DH parameter", "correction", "1-sigma", "prior 1-sigma", "correction / 1-sigma"]


def _kinematics_section(data: ReportData) -> Section | None:
    """How the arm's kinematic error was handled (calibration.yaml's ``robot_kinematics``): the DH
    table and why, the mode and why, the prior's scale, each camera's kinematic share of its
    1-sigma and, when estimated, the corrections the data determine (the others stay at their
    prior: the data cannot see them)."""
    k = data.kinematics
    if not k or not k.get("mode"):
        return None
    if not k.get("model") and not k.get("applied"):
        return Section("kinematics", "Robot kinematics", text=f"Not modelled: {k.get('why') or 'off'}. The 1-sigma "
                       "then leaves out a kinematic error common to the whole session.")
    applied = bool(k.get("applied"))
    text = [f"Arm: {k.get('model_note') or 'the ' + str(k['model']) + ' DH table'}.",
            f"Mode {k['mode']}: " + ("DH corrections estimated with the cameras" if applied else
                                     "the stated accuracy enters the 1-sigma only (no correction)")
            + (f" ({k['why']})" if k.get("why") else "") + "."]
    scale = k.get("prior_scale") or {}
    if scale:
        text.append(f"Prior: robot.kinematic_accuracy x {scale.get('factor', 1.0):.2f}"
                    + (f" (estimated from the data, 1-sigma {scale['sigma']:.2f})" if scale.get("estimated") else "")
                    + (f"; {scale['why']}" if scale.get("why") else "") + ".")
    if applied:
        text.append("The cameras' matrices (and every export) are the transforms that go with the TCP poses the "
                    "controller reports: deploy those. The physical transforms, valid only with the corrections "
                    "below applied to the robot description, are beside them (calibration.yaml "
                    "cameras.<name>.physical, calibration.json's physical, a commented line in the ROS and URDF "
                    "files).")
    items = tuple(f"{n}: the arm's kinematic share of the 1-sigma {s['translation_mm']:.3f} mm, "
                  f"{s['rotation_deg']:.4f} deg" for n, s in (k.get("sigma_share") or {}).items())
    factor = float(scale.get("factor", 1.0))
    rows = []
    for name, c in (k.get("correction") or {}).items():
        prior = float((k.get("prior_sigma") or {}).get(name, 0.0)) * factor
        if prior > 0 and c["sigma"] < 0.9 * prior:  # what the data determine better than the prior
            unit, spec = ("deg", ".4f") if name.startswith(("alpha", "theta0")) else ("mm", ".3f")
            cells = [name] + [f"{v:{spec}} {unit}" for v in (c["value"], c["sigma"], prior)]
            rows.append((abs(c["value"]) / c["sigma"], cells + [f"{c['value'] / c['sigma']:+.2f}"]))
    table = (KINEMATICS_HEADER, [r for _, r in sorted(rows, key=lambda r: -r[0])]) if rows else None
    return Section("kinematics", "Robot kinematics", text=" ".join(text), table=table, items=items)


INTRINSICS_HEADER = ["camera", "source", "size (px)", "fx", "fy", "cx", "cy", "dist"]


def _intrinsics_rows(data: ReportData) -> list[list[str]]:
    rows = []
    for name, (K, dist, size, refined, sigma) in data.intrinsics.items():
        def val(v, key, sigma=sigma):
            sd = (sigma or {}).get(key)
            return f"{v:.2f}" + (f" +- {sd:.2f}" if isinstance(sd, int | float) else "")

        rows.append([name, "refined" if refined else "given", f"{size[0]} x {size[1]}", val(K[0, 0], "fx"),
                     val(K[1, 1], "fy"), val(K[0, 2], "cx"), val(K[1, 2], "cy"),
                     "[" + ", ".join(f"{d:.5g}" for d in dist) + "]"])
    return rows


def _group_table(data: ReportData) -> tuple[list[str], list[list[str]]]:
    rows = group_rows(data)
    cams = list(data.result.cameras)
    header = ["group", "samples"]
    if data.views:
        header += [f"{c}: views (outliers), RMS px" for c in cams]
    if data.pose_residuals:
        header += ["pose residual rot (deg)", "pose residual trans (mm)"]
    header.append("board position in base (mm)")
    body = []
    for r in rows:
        cells = [str(group_number(r["group"])), str(r["samples"])]
        if data.views:
            for c in cams:
                pc = r["per_camera"].get(c)
                cells.append("-" if pc is None else f"{pc['views']} ({pc['outliers']}), {_fmt(pc['rms_px'], '.3f')}")
        if data.pose_residuals:
            cells += [_fmt(r.get("pose_rot_deg"), ".4f"), _fmt(r.get("pose_t_mm"), ".3f")]
        cells.append(_vec(r["board_t_mm"], ".1f") if "board_t_mm" in r else "-")
        body.append(cells)
    return header, body


def _outlier_rows(data: ReportData) -> list[list[str]]:
    rows = [[v.camera, str(v.sample), str(group_number(v.group)), f"{v.rms_px:.3f}", str(len(v.ids))]
            for v in data.views if v.outlier]
    rows += [["(pose)", str(p.sample), str(group_number(p.group)),
              f"{p.rotation_deg:.4f} deg / {p.translation_mm:.3f} mm", "-"]
             for p in data.pose_residuals if p.outlier]
    return rows


OUTLIER_HEADER = ["camera", "sample", "group", "RMS (px)", "corners"]
FALLBACK_HEADER = ["camera", "sample", "group", "found by"]


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    esc = [[c.replace("|", "\\|") for c in row] for row in [header, *rows]]
    lines = ["| " + " | ".join(esc[0]) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in esc[1:]]
    return "\n".join(lines)


FIGURE_SECTIONS = [("residuals", "Residuals"), ("worst", "Worst views"), ("groups", "Groups"),
                   ("convergence", "Convergence"), ("rig", "The rig")]
INTROS = {"worst": "Each camera's views with the largest reprojection RMS. Green circles: detected corners; red "
                   "crosses: the corners reprojected through the result; red lines: the error, magnified by the "
                   "factor in the image's label (the bar at the top right is drawn as long as the error it names)."}


@dataclass(frozen=True)
class Section:
    """One section of the report, as both pages show it: an optional paragraph, table and bullet
    list, then its figures ``(file name, caption)``."""

    key: str  # the HTML anchor
    title: str
    text: str | None = None
    table: tuple[list[str], list[list[str]]] | None = None
    items: tuple[str, ...] = ()
    figures: tuple[tuple[str, str], ...] = ()
    warn: bool = False  # the list is of warnings


def verdict_of(result):
    """The result's verdict as calibration.yaml has it (``{answer, reasons}``), judged here for a
    result that was not finished (calibrate.verdict)."""
    from hybrid_handeye.calibrate.verdict import judge

    return result.extra.get("verdict") or judge(result).to_dict()


def deploy_text(result, export_files) -> str:
    """Which transform to deploy and where it went."""
    names = ", ".join(f"T_{c.parent}_{n}" for n, c in result.cameras.items())
    text = (f"Deploy each camera's matrix ({names}): calibration.yaml cameras.<name>.matrix"
            + (f", and the same transforms in {', '.join(export_files)}" if export_files else "") + ".")
    if any(c.T_physical is not None for c in result.cameras.values()):
        text += (" These go with the TCP poses the controller reports. The physical transforms beside them "
                 "(cameras.<name>.physical) hold only with the arm's kinematic corrections applied to the robot "
                 "description (see Robot kinematics).")
    return text


OPENING = 2  # the verdict and the deploy sections come before the summary list


def _opening(data: ReportData, export_files) -> list[Section]:
    v = verdict_of(data.result)
    return [Section("verdict", f"Verdict: {v['answer']}", items=tuple(v["reasons"]), warn=v["answer"] != "use it"),
            Section("deploy", "Deploy", text=deploy_text(data.result, export_files))]


def sections(data: ReportData, figures, export_files) -> list[Section]:
    """What the report says, in order: cameras, the model's and the empirical 1-sigma, the noise
    levels, intrinsics, errors against the truth, warnings, outliers, the figure sections (groups
    with its table), the files written."""
    rows = camera_rows(data)
    out = [*_opening(data, export_files), Section("cameras", "Cameras", table=_camera_table(data, rows))]
    unc = uncertainty_rows(data)
    if unc:
        out.append(Section("uncertainty", "Uncertainty: the model's and the empirical 1-sigma", text=UNCERTAINTY_TEXT,
                           table=(UNCERTAINTY_HEADER, [_uncertainty_cells(r) for r in unc]),
                           items=tuple(disagreement_remarks(data)), warn=True))
    for extra in (_prediction_section(data, "cross_validation"), _prediction_section(data, "validation"),
                  _noise_section(data), _kinematics_section(data)):
        if extra is not None:
            out.append(extra)
    if data.intrinsics:
        out.append(Section("intrinsics", "Intrinsics", table=(INTRINSICS_HEADER, _intrinsics_rows(data))))
    if data.truth:
        out.append(Section("truth", "Errors against the truth",
                           table=(TRUTH_HEADER, [_truth_cells(r) for r in rows if "err_t_mm" in r]),
                           items=tuple(truth_remarks(data)), warn=True))
    warn = derived_warnings(data)
    out.append(Section("warnings", "Warnings", text=None if warn else "None.", items=tuple(warn), warn=True))
    outl = _outlier_rows(data)
    out.append(Section("outliers", "Outliers", text=None if outl else "None flagged.",
                       table=(OUTLIER_HEADER, outl) if outl else None))
    fb = fallback_views(data)
    if fb:
        out.append(Section("detectors", "Views found by a fallback detector",
                           text=f"{data.primary_detector} (the configured detector) did not find the board in these "
                                "views; the detector named found it.",
                           table=(FALLBACK_HEADER, [[v.camera, str(v.sample), str(group_number(v.group)), v.detector]
                                                    for v in fb])))
    for key, title in FIGURE_SECTIONS:
        here = tuple((n, c) for k, n, c in figures if k == key)
        if key == "groups":
            out.append(Section(key, title, table=_group_table(data), items=tuple(group_remarks(data)), warn=True,
                               figures=here))
        elif here:
            out.append(Section(key, title, text=INTROS.get(key), figures=here))
    if export_files:
        out.append(Section("files", "Files", items=("calibration.yaml (the result)", *export_files)))
    return out


def _markdown(data: ReportData, figures, export_files) -> str:
    out = ["# Hand-eye calibration report", ""]
    for i, sec in enumerate(sections(data, figures, export_files)):
        if i == OPENING:
            out += [f"- **{k}**: {v}" for k, v in _summary_lines(data)] + [""]
        out += [f"## {sec.title}", ""]
        if sec.text is not None:
            out += [sec.text, ""]
        if sec.table is not None:
            out += [_md_table(*sec.table), ""]
        if sec.items:
            out += [f"- {item}" for item in sec.items] + [""]
        out += [f"![{n}]({REPORT_FILES}/{n})\n\n{c}\n" for n, c in sec.figures]
    return "\n".join(out) + "\n"


def _html_table(header: list[str], rows: list[list[str]]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>"


_CSS = """body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1200px;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:.9em}th,td{border:1px solid #ccc;padding:.3em .6em;
text-align:right}th{background:#f2f2f2}td:first-child,th:first-child{text-align:left}
figure{margin:1em 0}figure img,figure svg{max-width:100%;height:auto;border:1px solid #ddd}
figcaption{font-size:.85em;color:#555}
.warn li{color:#8a4b00}dl{display:grid;grid-template-columns:max-content auto;gap:.2em 1em}dt{font-weight:600}"""


def _html(data: ReportData, figures, files_dir: Path, export_files) -> str:
    def fig_html(name: str, caption: str) -> str:
        if name.endswith(".svg"):  # drawn by the browser, inline
            return (f"<figure>{(files_dir / name).read_text(encoding='utf-8')}"
                    f"<figcaption>{html.escape(caption)}</figcaption></figure>")
        b64 = base64.b64encode((files_dir / name).read_bytes()).decode("ascii")
        mime = "image/jpeg" if name.endswith(".jpg") else "image/png"
        return (f"<figure><img alt='{html.escape(name, quote=True)}' src='data:{mime};base64,{b64}'>"
                f"<figcaption>{html.escape(caption)}</figcaption></figure>")

    parts = ["<!DOCTYPE html><html><head><meta charset='utf-8'><title>Hand-eye calibration report</title>",
             f"<style>{_CSS}</style></head><body><h1>Hand-eye calibration report</h1>"]
    for i, sec in enumerate(sections(data, figures, export_files)):
        if i == OPENING:
            parts.append("<dl>" + "".join(f"<dt>{html.escape(k)}</dt><dd>{html.escape(v)}</dd>"
                                          for k, v in _summary_lines(data)) + "</dl>")
        parts.append(f"<h2 id='{sec.key}'>{html.escape(sec.title)}</h2>")
        if sec.text is not None:
            parts.append(f"<p>{html.escape(sec.text)}</p>")
        if sec.table is not None:
            parts.append(_html_table(*sec.table))
        if sec.items:
            parts.append(("<ul class='warn'>" if sec.warn else "<ul>")
                         + "".join(f"<li>{html.escape(item)}</li>" for item in sec.items) + "</ul>")
        parts += [fig_html(n, c) for n, c in sec.figures]
    parts.append("</body></html>\n")
    return "\n".join(parts)
