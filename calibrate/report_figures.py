"""The report's figures, each returned as PNG bytes (matplotlib Agg, no pyplot state; the view
drawings with OpenCV). Inputs are :class:`calibrate.report_data.ReportData` / ``ViewResidual``."""

from __future__ import annotations

import io

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.recordings.model import group_number

DPI = 90
MAGNIFY = 20.0  # error vectors in the view drawings when a view has no error to scale by
MAX_VIEW_WIDTH = 960


def _figure(w_in: float, h_in: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _margins(fig, left=0.8, right=0.2, bottom=0.55, top=0.35, wspace=0.45, hspace=0.35) -> None:
    """Fixed margins in inches (room for the tick labels, axis labels and titles): the layout
    engines (tight_layout) draw every figure once more to measure it, half of its time."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h, wspace=wspace,
                        hspace=hspace)


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def _colors(names):
    palette = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22"]
    return {n: palette[i % len(palette)] for i, n in enumerate(names)}


def _group_bounds(data) -> list[float]:
    pairs = sorted(data.samples.items())
    return [s - 0.5 for (s, (g, _)), (_, (g0, _)) in zip(pairs[1:], pairs[:-1]) if g != g0]


def residuals_per_view(data) -> bytes | None:
    if not data.views:
        return None
    cams = list(data.result.cameras)
    col = _colors(cams)
    fig = _figure(10, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    for name in cams:
        vs = [v for v in data.views if v.camera == name]
        if not vs:
            continue
        ax.plot([v.sample for v in vs], [v.rms_px for v in vs], "o-", ms=3.5, lw=0.8, color=col[name], label=name)
        bad = [v for v in vs if v.outlier]
        if bad:
            ax.plot([v.sample for v in bad], [v.rms_px for v in bad], "o", ms=10, mfc="none", mec="red", mew=1.5)
    for x in _group_bounds(data):
        ax.axvline(x, color="0.6", ls="--", lw=0.7)
    ax.set_xlabel("sample")
    ax.set_ylabel("reprojection RMS (px)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    _margins(fig)
    return _png(fig)


def residual_distribution(data) -> bytes | None:
    cams = [c for c in data.result.cameras if any(v.camera == c for v in data.views)]
    if not cams:
        return None
    col = _colors(list(data.result.cameras))
    fig = _figure(3.4 * len(cams) + 0.6, 3.4)
    for k, name in enumerate(cams):
        ax = fig.add_subplot(1, len(cams), k + 1)
        vs = [v for v in data.views if v.camera == name and not v.outlier]
        d = np.concatenate([v.detected_px - v.reprojected_px for v in vs]) if vs else np.zeros((0, 2))
        ax.plot(d[:, 0], d[:, 1], ".", ms=2, alpha=0.5, color=col[name])
        lim = max(0.5, float(np.percentile(np.abs(d), 99.5)) * 1.1) if len(d) else 1.0
        ax.set_xlim(-lim, lim)
        ax.set_ylim(lim, -lim)
        ax.set_aspect("equal")
        rms = float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) if len(d) else float("nan")
        ax.set_title(f"{name}: {len(d)} corners, RMS {rms:.3f} px", fontsize=9)
        ax.set_xlabel("du (px)")
        ax.set_ylabel("dv (px)")
        ax.grid(alpha=0.3)
    _margins(fig, left=0.7, top=0.4, wspace=0.35)
    return _png(fig)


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


def pose_residuals(data) -> bytes | None:
    pr = data.pose_residuals
    if not pr:
        return None
    fig = _figure(10, 4.4)
    s = [p.sample for p in pr]
    for k, (vals, label) in enumerate((([p.rotation_deg for p in pr], "rotation (deg)"),
                                       ([p.translation_mm for p in pr], "translation (mm)"))):
        ax = fig.add_subplot(2, 1, k + 1)
        ax.plot(s, vals, "o-", ms=3, lw=0.8)
        bad = [(p.sample, v) for p, v in zip(pr, vals) if p.outlier]
        if bad:
            ax.plot(*zip(*bad), "o", ms=9, mfc="none", mec="red", mew=1.5)
        for x in _group_bounds(data):
            ax.axvline(x, color="0.6", ls="--", lw=0.7)
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    ax.set_xlabel("sample")
    _margins(fig, hspace=0.25)
    return _png(fig)


def groups(data) -> bytes | None:
    from hybrid_handeye.calibrate.report_data import group_rows

    rows = group_rows(data)
    if not rows:
        return None
    cams = list(data.result.cameras)
    col = _colors(cams)
    fig = _figure(max(5.0, 0.5 * len(rows) + 3), 3.2)
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(rows))
    if data.views:
        width = 0.8 / max(1, len(cams))
        for k, c in enumerate(cams):
            vals = [(r["per_camera"].get(c) or {}).get("rms_px") for r in rows]
            ax.bar(x + (k - (len(cams) - 1) / 2) * width, [v if v is not None else 0 for v in vals], width,
                   color=col[c], label=c)
        ax.set_ylabel("reprojection RMS (px)")
        ax.legend(fontsize=8)
    else:
        ax.bar(x, [r.get("pose_t_mm") or 0 for r in rows], 0.6)
        ax.set_ylabel("pose residual RMS (mm)")
    ax.set_xticks(x, [str(group_number(r["group"])) for r in rows])
    ax.set_xlabel("group")
    ax.grid(alpha=0.3, axis="y")
    _margins(fig)
    return _png(fig)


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


def convergence(costs, round_iterations=()) -> bytes | None:
    fig = convergence_figure(costs, round_iterations)
    return None if fig is None else _png(fig)


def convergence_figure(costs, round_iterations=()):
    from matplotlib.ticker import FuncFormatter, MaxNLocator, NullFormatter

    x, costs, starts = convergence_points(costs, round_iterations)
    if len(costs) == 0:
        return None
    fig = _figure(5.5, 3.2)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(x, costs, "o-", ms=3)
    for s in starts:
        ax.axvline(s, color="0.6", ls="--", lw=0.7)
    if np.all(costs > 0) and costs.max() > 10 * costs.min():
        ax.set_yscale("log")
        ax.yaxis.set_minor_formatter(NullFormatter())  # minor labels read "2.975x10^2"
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.4g}"))
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("iteration" + (" (dashed: a new round)" if starts else ""))
    ax.set_ylabel("cost")
    ax.grid(alpha=0.3, which="both")
    _margins(fig, left=0.85)
    return fig


def _axes(ax, T, length, lw=1.5, alpha=1.0):
    o = T[:3, 3]
    for k, c in enumerate(("r", "g", "b")):
        e = o + length * T[:3, k]
        ax.plot([o[0], e[0]], [o[1], e[1]], [o[2], e[2]], color=c, lw=lw, alpha=alpha)


def rig_3d(data) -> bytes | None:
    fig = _figure(7.5, 6.5)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    pts = [np.zeros(3)]
    L = 0.08
    _axes(ax, np.eye(4), 2 * L, lw=2.5)
    ax.text(0, 0, -0.04, "base", fontsize=8)
    As = [A for _, (_, A) in sorted(data.samples.items())]
    if As:
        P = np.array([A[:3, 3] for A in As])
        ax.plot(P[:, 0], P[:, 1], P[:, 2], ".", color="0.5", ms=3)
        step = max(1, len(As) // 12)
        for A in As[::step]:
            _axes(ax, A, 0.5 * L, lw=0.8, alpha=0.6)
        pts += list(P)
    col = _colors(list(data.result.cameras))
    for name, cam in data.result.cameras.items():
        if cam.mount == "wrist":
            C = [A @ cam.T for A in As]
            if not C:
                continue
            Pc = np.array([c[:3, 3] for c in C])
            ax.plot(Pc[:, 0], Pc[:, 1], Pc[:, 2], "o", ms=3, color=col[name], label=f"{name} (wrist)")
            for c in C:
                e = c[:3, 3] + 0.6 * L * c[:3, 2]
                ax.plot([c[0, 3], e[0]], [c[1, 3], e[1]], [c[2, 3], e[2]], color=col[name], lw=0.7)
            pts += list(Pc)
        else:
            T = cam.T
            _axes(ax, T, L, lw=2.0)
            ax.plot([T[0, 3]], [T[1, 3]], [T[2, 3]], "s", ms=7, color=col[name], label=f"{name} (fixed)")
            ax.text(T[0, 3], T[1, 3], T[2, 3] + 0.03, name, fontsize=8)
            pts.append(T[:3, 3])
    if data.board_size_m is not None:
        w, h = data.board_size_m
        outline = np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0], [0, 0, 0]])
        boards = list(data.board_poses.items())
        if data.T_tcp_board is not None:
            boards = [(s, A @ data.T_tcp_board) for s, A in enumerate(As[:: max(1, len(As) // 10)])]
        for g, Tb in boards:
            Q = tf.transform_points(Tb, outline)
            ax.plot(Q[:, 0], Q[:, 1], Q[:, 2], "-", color="k", lw=1.0)
            if data.T_tcp_board is None:
                ax.text(*Q[2], f"g{group_number(g)}", fontsize=7)
            pts += list(Q)
    elif data.board_poses:
        for Tb in data.board_poses.values():
            _axes(ax, Tb, L, lw=1.0)
            pts.append(Tb[:3, 3])
    P = np.array(pts)
    lo, hi = P.min(axis=0), P.max(axis=0)
    c, r = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 0.1) * 1.1
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="upper left")
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.02, top=0.98)
    return _png(fig)
