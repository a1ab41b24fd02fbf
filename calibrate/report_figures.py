"""The report's figures: the charts as SVG text the browser draws (:mod:`calibrate.report_svg`,
from the report's own data: no plotting library), the view drawings as JPEG bytes (OpenCV).
Inputs are :class:`calibrate.report_data.ReportData` / ``ViewResidual``."""

from __future__ import annotations

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.report_svg import Panel, colors, figure, span
from hybrid_handeye.recordings.model import group_number

MAGNIFY = 20.0  # error vectors in the view drawings when a view has no error to scale by
MAX_VIEW_WIDTH = 960
LEFT, RIGHT, TOP, BOTTOM = 62, 16, 22, 44  # chart margins (px): tick labels, axis labels, titles


def _group_bounds(data) -> list[float]:
    pairs = sorted(data.samples.items())
    return [s - 0.5 for (s, (g, _)), (_, (g0, _)) in zip(pairs[1:], pairs[:-1]) if g != g0]


def residuals_per_view(data) -> str | None:
    if not data.views:
        return None
    cams = list(data.result.cameras)
    col = colors(cams)
    W, H = 900, 320
    p = Panel(LEFT, TOP, W - LEFT - RIGHT, H - TOP - BOTTOM, xlim=span([v.sample for v in data.views], 0.02),
              ylim=span([v.rms_px for v in data.views], 0.08, floor=0.0))
    p.axes("sample", "reprojection RMS (px)", integer_x=True)
    for x in _group_bounds(data):
        p.vline(x)
    for name in cams:
        vs = [v for v in data.views if v.camera == name]
        if vs:
            p.line([v.sample for v in vs], [v.rms_px for v in vs], col[name], 0.8)
            p.points([v.sample for v in vs], [v.rms_px for v in vs], col[name], 2.5)
            bad = [v for v in vs if v.outlier]
            p.points([v.sample for v in bad], [v.rms_px for v in bad], "red", 7, hollow=True)
    p.legend([(n, col[n]) for n in cams if any(v.camera == n for v in data.views)])
    return figure(W, H, [p])


def residual_distribution(data) -> str | None:
    cams = [c for c in data.result.cameras if any(v.camera == c for v in data.views)]
    if not cams:
        return None
    col = colors(list(data.result.cameras))
    size, gap = 250, 80
    panels = []
    for k, name in enumerate(cams):
        vs = [v for v in data.views if v.camera == name and not v.outlier]
        d = np.concatenate([v.detected_px - v.reprojected_px for v in vs]) if vs else np.zeros((0, 2))
        lim = max(0.5, float(np.percentile(np.abs(d), 99.5)) * 1.1) if len(d) else 1.0
        rms = float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) if len(d) else float("nan")
        p = Panel(LEFT + k * (size + gap), TOP + 6, size, size, xlim=(-lim, lim), ylim=(-lim, lim), yflip=True)
        p.axes("du (px)", "dv (px)", title=f"{name}: {len(d)} corners, RMS {rms:.3f} px")
        p.points(d[:, 0], d[:, 1], col[name], 1.3, opacity=0.5)
        panels.append(p)
    return figure(LEFT + len(cams) * (size + gap) - gap + RIGHT, TOP + 6 + size + BOTTOM, panels)


def _nice(v: float) -> float:
    """The largest 1, 2 or 5 x 10^k not above ``v`` (a scale a reader can read off)."""
    if not np.isfinite(v) or v <= 0:
        return 1.0
    e = 10.0 ** np.floor(np.log10(v))
    return float(max(m for m in (1.0, 2.0, 5.0, 10.0) if m * e <= v * (1 + 1e-9)) * e)


def error_magnification(errors_px, width_px: int, scale: float = 1.0) -> float:
    """How much the error lines are magnified: the view's largest error is drawn ~6 % of the
    drawing's width long (sub-0.2 px residuals stay visible), rounded down to 1, 2 or 5 x 10^k."""
    err = float(np.max(errors_px)) * scale if len(errors_px) else 0.0
    if err <= 0:
        return MAGNIFY
    return max(1.0, _nice(0.06 * width_px / err))


def draw_view(view, size: tuple[int, int] | None) -> bytes | None:
    """JPEG bytes: the view's image (or a blank canvas of the camera's size) with detected corners
    (green circles), reprojected corners (red crosses) and the error vectors magnified."""
    import cv2

    img = None
    if view.load_image is not None:
        try:
            img = view.load_image()
        except Exception:  # a missing or unreadable stored image: draw on a blank canvas
            img = None
    if img is None:
        w, h = size or (int(view.detected_px[:, 0].max()) + 50, int(view.detected_px[:, 1].max()) + 50)
        img = np.full((h, w, 3), 235, np.uint8)
        cv2.putText(img, "no stored image", (20, 40), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (120, 120, 120), 2, cv2.LINE_AA)
    else:
        img = np.asarray(img)
        if img.dtype != np.uint8:
            img = np.clip(img / (256.0 if img.dtype == np.uint16 else 1.0), 0, 255).astype(np.uint8)
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        elif img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
        img = img.copy()
    h, w = img.shape[:2]
    scale = min(1.0, MAX_VIEW_WIDTH / w)
    if scale < 1.0:
        img = cv2.resize(img, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
    r = max(3, round(4 * max(img.shape[:2]) / 1000))
    mag = error_magnification(view.errors_px, img.shape[1], scale)
    for d, p in zip(view.detected_px * scale, view.reprojected_px * scale):
        dp = tuple(int(round(x)) for x in d)
        tip = tuple(int(round(x)) for x in d + mag * (p - d))
        cv2.line(img, dp, tip, (0, 0, 255), 1, cv2.LINE_AA)
        cv2.circle(img, dp, r, (0, 170, 0), 1, cv2.LINE_AA)
        pp = tuple(int(round(x)) for x in p)
        cv2.drawMarker(img, pp, (0, 0, 255), cv2.MARKER_CROSS, 2 * r, 1, cv2.LINE_AA)
    label = (f"{view.camera} sample {view.sample} group {group_number(view.group)}: RMS {view.rms_px:.3f} px; "
             f"error lines x{mag:g}")
    H, W = img.shape[:2]
    cv2.rectangle(img, (0, H - 30), (W, H), (40, 40, 40), -1)
    cv2.putText(img, label, (8, H - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    # the scale, top right: a red bar as long as an error of `ref` px is drawn
    ref = _nice(float(np.sqrt(np.mean(view.errors_px ** 2))) if len(view.errors_px) else 1.0)
    bar = int(round(ref * mag * scale))
    text = f"= {ref:g} px error"
    (tw, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
    x0 = max(0, W - tw - bar - 30)
    cv2.rectangle(img, (x0, 0), (W, 26), (40, 40, 40), -1)
    cv2.line(img, (x0 + 8, 13), (x0 + 8 + bar, 13), (80, 80, 255), 2, cv2.LINE_AA)
    cv2.putText(img, text, (x0 + 16 + bar, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    # JPEG: camera images (sensor noise) make PNGs of ~0.7 MB each
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    return buf.tobytes() if ok else None


def pose_residuals(data) -> str | None:
    pr = data.pose_residuals
    if not pr:
        return None
    W, H, h = 900, 400, 140
    s_ = [p.sample for p in pr]
    panels = []
    for k, (vals, label) in enumerate((([p.rotation_deg for p in pr], "rotation (deg)"),
                                       ([p.translation_mm for p in pr], "translation (mm)"))):
        p = Panel(LEFT, TOP + k * (h + 40), W - LEFT - RIGHT, h, xlim=span(s_, 0.02), ylim=span(vals, 0.08, 0.0))
        p.axes("sample" if k else "", label, integer_x=True)
        for x in _group_bounds(data):
            p.vline(x)
        p.line(s_, vals, "#1f77b4", 0.8)
        p.points(s_, vals, "#1f77b4", 2.5)
        bad = [(q.sample, v) for q, v in zip(pr, vals) if q.outlier]
        p.points([b[0] for b in bad], [b[1] for b in bad], "red", 7, hollow=True)
        panels.append(p)
    return figure(W, H, panels)


def groups(data) -> str | None:
    from hybrid_handeye.calibrate.report_data import group_rows

    rows = group_rows(data)
    if not rows:
        return None
    cams = list(data.result.cameras)
    col = colors(cams)
    W, H = max(420, 45 * len(rows) + 200), 300
    if data.views:
        series = {c: [(r["per_camera"].get(c) or {}).get("rms_px") or 0.0 for r in rows] for c in cams}
        ylabel = "reprojection RMS (px)"
    else:
        series = {"AXB = YC": [r.get("pose_t_mm") or 0.0 for r in rows]}
        col = {"AXB = YC": "#1f77b4"}
        ylabel = "pose residual RMS (mm)"
    top = max((v for vals in series.values() for v in vals), default=1.0) or 1.0
    p = Panel(LEFT, TOP, W - LEFT - RIGHT, H - TOP - BOTTOM, xlim=(-0.6, len(rows) - 0.4), ylim=(0.0, 1.12 * top))
    p.axes("group", ylabel, xticks=[(k, str(group_number(r["group"]))) for k, r in enumerate(rows)])
    width = 0.8 / max(1, len(series))
    for j, (name, vals) in enumerate(series.items()):
        for k, v in enumerate(vals):
            p.bar(k + (j - (len(series) - 1) / 2) * width, width, v, col[name])
    if data.views:
        p.legend([(c, col[c]) for c in cams])
    return figure(W, H, [p])


def convergence_points(costs, round_iterations=()) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """``(x, cost, round starts)``: each round's costs at the iteration numbers counted over the
    whole solve (a round starts where the last ended; its first cost is re-evaluated after outliers
    were dropped or the loss rescaled), so the last x is the reported iteration count."""
    costs = np.asarray(costs, dtype=float)
    steps = [int(n) for n in round_iterations]
    if not steps or sum(steps) + len(steps) != len(costs):
        return np.arange(len(costs), dtype=float), costs, []
    x, starts, at = [], [], 0
    for n in steps:
        starts.append(float(at))
        x += list(range(at, at + n + 1))
        at += n
    return np.asarray(x, dtype=float), costs, starts[1:]


def convergence(costs, round_iterations=()) -> str | None:
    """The cost per iteration (log scale when it falls by more than 10x), each new round dashed."""
    x, costs, starts = convergence_points(costs, round_iterations)
    if len(costs) == 0:
        return None
    W, H = 560, 300
    log = bool(np.all(costs > 0) and costs.max() > 10 * costs.min())
    ylim = (float(costs.min()) / 1.15, float(costs.max()) * 1.15) if log else span(costs, 0.08)
    p = Panel(LEFT + 10, TOP, W - LEFT - 10 - RIGHT, H - TOP - BOTTOM, xlim=span(x, 0.03), ylim=ylim, ylog=log)
    p.axes("iteration" + (" (dashed: a new round)" if starts else ""), "cost", integer_x=True)
    for s_ in starts:
        p.vline(s_)
    p.line(x, costs, "#1f77b4", 1.2)
    p.points(x, costs, "#1f77b4", 2.2)
    return figure(W, H, [p])


def _rig_items(data):
    """What the rig picture shows, in the base frame: ``[(kind, name, points (N, 3))]``."""
    L = 0.08
    items = [("axes", "base", np.eye(4), 2 * L)]
    As = [A for _, (_, A) in sorted(data.samples.items())]
    if As:
        items.append(("tcp", "", np.array([A[:3, 3] for A in As]), None))
        items += [("axes", "", A, 0.5 * L) for A in As[::max(1, len(As) // 12)]]
    for name, cam in data.result.cameras.items():
        if cam.mount == "wrist" and As:
            C = [A @ cam.T for A in As]
            items.append(("wrist", name, np.array([c[:3, 3] for c in C]),
                          np.array([c[:3, 3] + 0.6 * L * c[:3, 2] for c in C])))
        elif cam.mount == "fixed":
            items += [("axes", "", cam.T, L), ("fixed", name, cam.T[:3, 3][None], None)]
    if data.board_size_m is not None:
        w, h = data.board_size_m
        outline = np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0], [0, 0, 0]])
        boards = list(data.board_poses.items())
        if data.T_tcp_board is not None:
            boards = [(None, A @ data.T_tcp_board) for A in As[:: max(1, len(As) // 10)]]
        items += [("board", "" if g is None else f"g{group_number(g)}", tf.transform_points(Tb, outline), None)
                  for g, Tb in boards]
    else:
        items += [("axes", "", Tb, L) for Tb in data.board_poses.values()]
    return items


def rig(data) -> str | None:
    """The rig in the base frame seen from above (x, y) and from the side (x, z): base axes, tcp
    positions (grey) with some tcp axes, wrist camera centres and optical axes, fixed cameras with
    their axes, the board in each group."""
    items = _rig_items(data)
    pts = [np.atleast_2d(it[2])[:, :3] if it[0] != "axes" else it[2][:3, 3][None] for it in items]
    P = np.vstack(pts)
    lo, hi = P.min(axis=0), P.max(axis=0)
    c, r = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 0.1) * 1.1
    size, gap = 380, 90
    col = colors(list(data.result.cameras))
    panels = []
    for k, (i, j, title) in enumerate(((0, 1, "from above: x, y (m)"), (0, 2, "from the side: x, z (m)"))):
        p = Panel(LEFT + k * (size + gap), TOP + 6, size, size, xlim=(c[i] - r, c[i] + r), ylim=(c[j] - r, c[j] + r))
        p.axes("x (m)", "y (m)" if j == 1 else "z (m)", title=title)
        for kind, name, v, extra in items:
            if kind == "axes":
                for a, color in enumerate(("red", "green", "blue")):
                    e = v[:3, 3] + extra * v[:3, a]
                    p.line([v[i, 3], e[i]], [v[j, 3], e[j]], color, 2.0 if name else 0.8)
                if name:
                    p.text(v[i, 3], v[j, 3], name)
            elif kind == "tcp":
                p.points(v[:, i], v[:, j], "#888", 1.6)
            elif kind == "wrist":
                for a, b in zip(v, extra):
                    p.line([a[i], b[i]], [a[j], b[j]], col[name], 0.7)
                p.points(v[:, i], v[:, j], col[name], 2.4)
            elif kind == "fixed":
                p.squares(v[:, i], v[:, j], col[name])
                p.text(v[0, i], v[0, j], name)
            elif kind == "board":
                p.line(v[:, i], v[:, j], "black", 1.0)
                if name:
                    p.text(v[2, i], v[2, j], name, 9)
        if k == 0:
            p.legend([(f"{n} ({cam.mount})", col[n]) for n, cam in data.result.cameras.items()])
        panels.append(p)
    return figure(LEFT + 2 * size + gap + RIGHT, TOP + 6 + size + BOTTOM, panels)
