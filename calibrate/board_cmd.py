"""``handeye board --rig RIG.yaml --out FILE [--dpi N] [--paper P]``: the rig's board at exact print scale.

The board is described as black rectangles in millimetres (:func:`board_rectangles`): the
black chessboard squares, and for ChArUco every black cell of every marker (the marker bits
come from OpenCV's dictionary, the marker places from OpenCV's board, so the legacy pattern
is honoured). Both outputs draw exactly those rectangles:

- PDF: one page whose MediaBox is the paper size, the board as vector rectangles at 1 mm =
  72 / 25.4 pt, the catalog asking viewers to print without scaling (``/PrintScaling /None``).
- PNG: the page rasterised at ``--dpi`` (rectangle edges rounded to the nearest pixel), with the
  physical resolution stored in the PNG's pHYs chunk so that image viewers print it at size.

The margin below the board lists the parameters (type, squares, square and marker length,
dictionary, legacy pattern) and carries a 100 mm scale bar to check the print with a ruler.
A ``--paper`` too small for the board is an error naming the smallest page of its family that
fits (``auto`` picks that page itself).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from hybrid_handeye.calibrate.errors import CalibrationInputError

MM_PER_INCH = 25.4
PT_PER_MM = 72.0 / MM_PER_INCH
MARGIN_MM = 10.0  # white border around the board and the text
TEXT_BAND_MM = 34.0  # below the board: parameter lines and the scale bar
MAX_PNG_PIXELS = 250e6

# Portrait sizes (width, height) in mm; each family is ordered small to large.
PAPERS = {
    "a4": (210.0, 297.0), "a3": (297.0, 420.0), "a2": (420.0, 594.0), "a1": (594.0, 841.0),
    "a0": (841.0, 1189.0),
    "letter": (215.9, 279.4), "tabloid": (279.4, 431.8), "ansi-c": (431.8, 558.8),
    "ansi-d": (558.8, 863.6), "ansi-e": (863.6, 1117.6),
}
FAMILIES = {"iso": ("a4", "a3", "a2", "a1", "a0"), "us": ("letter", "tabloid", "ansi-c", "ansi-d", "ansi-e")}
PAPER_CHOICES = ("auto", *PAPERS)


def add_arguments(p) -> None:
    p.add_argument("--rig", required=True, metavar="RIG.yaml", help="rig file whose 'board' section to render")
    p.add_argument("--out", required=True, metavar="FILE", help="output file: .pdf (vector) or .png")
    p.add_argument("--dpi", type=int, default=300, help="PNG resolution in dots per inch (default 300)")
    p.add_argument("--paper", default="auto", choices=PAPER_CHOICES,
                   help="page size (default auto: the smallest ISO page the board fits on)")


def run(args) -> int:
    from hybrid_handeye.recordings.rig import load_rig

    rig = load_rig(args.rig)
    out = Path(args.out)
    layout = render_board(rig.board, out, dpi=args.dpi, paper=args.paper, rig_name=str(args.rig))
    for w in layout.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"wrote {out}: {layout.board_w_mm:.1f} x {layout.board_h_mm:.1f} mm board on the "
          f"{layout.paper_name.upper()} page ({layout.page_w_mm:.1f} x {layout.page_h_mm:.1f} mm)"
          + (f" at {args.dpi} dpi" if out.suffix.lower() == ".png" else "")
          + ". Print at 100 % (no 'fit to page') and check the 100 mm scale bar with a ruler.")
    return 0


# ---------------------------------------------------------------- geometry ------------------------------
@dataclass(frozen=True)
class Rect:
    x: float  # mm, board frame (x right, y down from the board's top-left corner)
    y: float
    w: float
    h: float


def board_size_mm(spec) -> tuple[float, float]:
    return spec.squares[0] * spec.square_length_m * 1e3, spec.squares[1] * spec.square_length_m * 1e3


def board_rectangles(spec) -> list[Rect]:
    """Every black area of the board as rectangles in mm (board frame)."""
    import numpy as np

    nx, ny = spec.squares
    s = spec.square_length_m * 1e3
    rects: list[Rect] = []
    if spec.type == "chessboard":
        for j in range(ny):
            for i in range(nx):
                if (i + j) % 2 == 0:
                    rects.append(Rect(i * s, j * s, s, s))
        return rects
    if spec.type != "charuco":
        raise CalibrationInputError(f"board.type {spec.type!r} is not supported; use charuco or chessboard.")
    import cv2
    from hybrid_handeye.calibrate.board import make_board

    board = make_board(spec)
    dictionary = board.getDictionary()
    ids = np.asarray(board.getIds()).ravel()
    if len(ids) and int(ids.max()) >= int(dictionary.bytesList.shape[0]):
        raise CalibrationInputError(
            f"board.squares {list(spec.squares)} needs {len(ids)} markers but board.dictionary {spec.dictionary} "
            f"holds {int(dictionary.bytesList.shape[0])}; use a larger dictionary (e.g. "
            f"DICT_{spec.dictionary.split('_')[1]}_1000) or fewer squares.")
    n = int(dictionary.markerSize) + 2  # the marker's bits plus a one-cell black border
    white_squares = set()
    markers = []
    for mid, corners in zip(ids, board.getObjPoints()):
        c = np.asarray(corners, dtype=float).reshape(4, 3)[:, :2] * 1e3  # tl, tr, br, bl
        if not (np.isclose(c[0, 1], c[1, 1]) and np.isclose(c[0, 0], c[3, 0])):
            raise CalibrationInputError("the board's markers are not axis-aligned; cannot render it.")
        centre = c.mean(axis=0)
        white_squares.add((int(centre[0] // s), int(centre[1] // s)))
        markers.append((int(mid), c))
    for j in range(ny):
        for i in range(nx):
            if (i, j) not in white_squares:
                rects.append(Rect(i * s, j * s, s, s))
    for mid, c in markers:
        cells = cv2.aruco.generateImageMarker(dictionary, mid, n, borderBits=1) < 128  # True = black
        x0, y0 = c[0]
        cw, ch = (c[1, 0] - c[0, 0]) / n, (c[3, 1] - c[0, 1]) / n
        for r in range(n):
            col = 0
            while col < n:  # merge runs of black cells in a row
                if not cells[r, col]:
                    col += 1
                    continue
                start = col
                while col < n and cells[r, col]:
                    col += 1
                rects.append(Rect(x0 + start * cw, y0 + r * ch, (col - start) * cw, ch))
    return rects


def describe_board(spec) -> list[str]:
    nx, ny = spec.squares
    s = spec.square_length_m * 1e3
    if spec.type == "charuco":
        head = (f"ChArUco board, {nx} x {ny} squares, square {s:.3f} mm, marker {spec.marker_length_m * 1e3:.3f} mm, "
                f"dictionary {spec.dictionary}, legacy pattern: {'yes' if spec.legacy_pattern else 'no'}")
    else:
        head = f"Chessboard, {nx} x {ny} squares ({nx - 1} x {ny - 1} inner corners), square {s:.3f} mm"
    return [head, "Board frame: origin at the top-left corner of the board, x right, y down, z into the board."]


@dataclass
class Layout:
    paper_name: str
    page_w_mm: float
    page_h_mm: float
    board_x_mm: float  # the board's top-left corner on the page (from the page's top-left, y down)
    board_y_mm: float
    board_w_mm: float
    board_h_mm: float
    scale_bar_mm: float
    warnings: list[str]


def _fits(board_w: float, board_h: float, page_w: float, page_h: float) -> bool:
    return board_w + 2 * MARGIN_MM <= page_w + 1e-9 and board_h + 2 * MARGIN_MM + TEXT_BAND_MM <= page_h + 1e-9


def _oriented(name: str, bw: float, bh: float) -> tuple[float, float] | None:
    w, h = PAPERS[name]
    for pw, ph in ((w, h), (h, w)) if bw <= bh else ((h, w), (w, h)):
        if _fits(bw, bh, pw, ph):
            return pw, ph
    return None


def largest_square_mm(spec, paper: str) -> float:
    """The largest square side (mm, down to 0.5 mm) at which ``spec``'s squares fit on ``paper``
    with the margins and the text band, in either orientation."""
    nx, ny = spec.squares
    w, h = PAPERS[paper]
    best = max(min((pw - 2 * MARGIN_MM) / nx, (ph - 2 * MARGIN_MM - TEXT_BAND_MM) / ny) for pw, ph in ((w, h), (h, w)))
    return max(0.0, float(int(best * 2.0)) / 2.0)


def smaller_squares(spec, paper: str) -> str:
    """The fix that keeps the board's squares: the rig file's lengths at the largest square that fits."""
    side = largest_square_mm(spec, paper)
    nx, ny = spec.squares
    if side < 5.0:
        return f"a board with fewer squares ({nx} x {ny} cannot be printed legibly on {paper.upper()})."
    keys = f"square_length_m: {side / 1e3:g}"
    if spec.type == "charuco" and spec.marker_length_m:
        marker = side * spec.marker_length_m / spec.square_length_m
        keys += f", marker_length_m: {float(int(marker * 2.0)) / 2e3:g}"
    return (f"keep the {nx} x {ny} squares at {side:g} mm, the largest that fits on {paper.upper()}: set board "
            f"{keys} in the rig file (a smaller board suits a closer camera: see docs/BOARD_AND_MOUNT.md), or "
            "use fewer squares.")


def plan_layout(spec, paper: str = "auto") -> Layout:
    """The page and where the board goes on it."""
    bw, bh = board_size_mm(spec)
    warnings: list[str] = []
    if paper == "auto":
        candidates = FAMILIES["iso"]
    elif paper in PAPERS:
        family = FAMILIES["iso"] if paper in FAMILIES["iso"] else FAMILIES["us"]
        candidates = family[family.index(paper):]
    else:
        raise CalibrationInputError(f"paper {paper!r} is not one of {', '.join(PAPER_CHOICES)}.")
    chosen = None
    for name in candidates:
        size = _oriented(name, bw, bh)
        if size is not None:
            chosen = (name, *size)
            break
    if chosen is None:
        pw, ph = bw + 2 * MARGIN_MM, bh + 2 * MARGIN_MM + TEXT_BAND_MM
        chosen = ("custom", pw, ph)
    if paper != "auto" and chosen[0] != paper:
        # a page other than the one asked for would be printed 'fit to page': the scale error
        # the board exists to avoid. The user chooses the page.
        fits = (f"--paper {chosen[0]} ({chosen[1]:.0f} x {chosen[2]:.0f} mm), the smallest "
                f"{'ISO' if paper in FAMILIES['iso'] else 'US'} page it fits on" if chosen[0] != "custom"
                else f"--paper auto (a {chosen[1]:.0f} x {chosen[2]:.0f} mm page)")
        raise CalibrationInputError(f"the {bw:.0f} x {bh:.0f} mm board (plus {MARGIN_MM:g} mm margins and the "
                                    f"text band) does not fit on {paper.upper()}; use {fits}, or "
                                    f"{smaller_squares(spec, paper)}")
    name, pw, ph = chosen
    x = (pw - bw) / 2.0
    y = max(MARGIN_MM, (ph - bh - TEXT_BAND_MM) / 2.0)
    bar = 100.0 if pw - 2 * MARGIN_MM >= 100.0 else 50.0
    return Layout(name, pw, ph, x, y, bw, bh, bar, warnings)


def _margin_lines(spec, layout: Layout, rig_name: str | None) -> list[str]:
    lines = describe_board(spec)
    lines.append(f"Print at 100 % (actual size, no 'fit to page'). The bar below must measure "
                 f"{layout.scale_bar_mm:.0f} mm and each square {spec.square_length_m * 1e3:.3f} mm.")
    if rig_name:
        lines.append(f"hybrid-handeye board for rig file {rig_name}")
    return lines


# ---------------------------------------------------------------- output --------------------------------
def render_board(spec, out: str | Path, *, dpi: int = 300, paper: str = "auto", rig_name: str | None = None) -> Layout:
    """Write the board to ``out`` (.pdf or .png); returns the layout used."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".pdf", ".png"):
        raise CalibrationInputError(f"--out {out}: the file name must end in .pdf (vector, best for printing) "
                                    "or .png.")
    layout = plan_layout(spec, paper)
    rects = board_rectangles(spec)
    lines = _margin_lines(spec, layout, rig_name)
    if out.parent and not out.parent.exists():
        raise CalibrationInputError(f"--out {out}: the folder {out.parent} does not exist; create it first.")
    if suffix == ".pdf":
        out.write_bytes(_pdf_bytes(layout, rects, lines))
    else:
        if dpi < 50 or dpi > 2400:
            raise CalibrationInputError(f"--dpi {dpi} is outside 50..2400; use e.g. 300 or 600.")
        px = (layout.page_w_mm * dpi / MM_PER_INCH) * (layout.page_h_mm * dpi / MM_PER_INCH)
        if px > MAX_PNG_PIXELS:
            raise CalibrationInputError(f"a {layout.paper_name.upper()} page at {dpi} dpi is {px / 1e6:.0f} "
                                        "megapixels; lower --dpi or write a .pdf instead.")
        _write_png(out, _raster(layout, rects, lines, dpi), dpi)
    return layout


def _pdf_text(s: str) -> str:
    s = s.encode("latin-1", "replace").decode("latin-1")
    return s.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)")


def _f(v: float) -> str:
    return f"{v:.4f}".rstrip("0").rstrip(".") or "0"


def _pdf_bytes(layout: Layout, rects: list[Rect], lines: list[str]) -> bytes:
    H = layout.page_h_mm

    def rect_op(x_mm: float, y_mm: float, w_mm: float, h_mm: float) -> str:
        # page mm (y down from the top) -> PDF points (y up from the bottom)
        return (f"{_f(x_mm * PT_PER_MM)} {_f((H - y_mm - h_mm) * PT_PER_MM)} "
                f"{_f(w_mm * PT_PER_MM)} {_f(h_mm * PT_PER_MM)} re")

    ops = ["/Board BMC", "0 g"]
    ops += [rect_op(layout.board_x_mm + r.x, layout.board_y_mm + r.y, r.w, r.h) for r in rects]
    ops += ["f", "EMC"]
    # Parameter lines.
    ty = layout.board_y_mm + layout.board_h_mm + 6.0
    size_pt = 8.0
    for line in lines:
        ops.append(f"BT /F1 {_f(size_pt)} Tf {_f(MARGIN_MM * PT_PER_MM)} {_f((H - ty) * PT_PER_MM)} Td "
                   f"({_pdf_text(line)}) Tj ET")
        ty += 4.2
    # Scale bar: a 1 mm-high bar with 10 mm ticks, labelled.
    by = ty + 2.0
    bar = ["/ScaleBar BMC", "0 g", rect_op(MARGIN_MM, by, layout.scale_bar_mm, 1.0)]
    for k in range(int(layout.scale_bar_mm // 10) + 1):
        bar.append(rect_op(MARGIN_MM + 10.0 * k - 0.15, by - 2.0, 0.3, 2.0))
    bar += ["f", "EMC",
            f"BT /F1 {_f(size_pt)} Tf {_f((MARGIN_MM + layout.scale_bar_mm + 3.0) * PT_PER_MM)} "
            f"{_f((H - by - 1.0) * PT_PER_MM)} Td ({_f(layout.scale_bar_mm)} mm) Tj ET"]
    content = "\n".join(ops + bar).encode("ascii") + b"\n"

    W_pt, H_pt = _f(layout.page_w_mm * PT_PER_MM), _f(layout.page_h_mm * PT_PER_MM)
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R /ViewerPreferences << /PrintScaling /None >> >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {W_pt} {H_pt}] "
        f"/Resources << /Font << /F1 4 0 R >> >> /Contents 5 0 R >>".encode("ascii"),
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>",
        f"<< /Length {len(content)} >>\nstream\n".encode("ascii") + content + b"endstream",
        b"<< /Title (Calibration board) /Creator (hybrid-handeye) >>",
    ]
    buf = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for i, body in enumerate(objects, start=1):
        offsets.append(len(buf))
        buf += f"{i} 0 obj\n".encode("ascii") + body + b"\nendobj\n"
    xref = len(buf)
    buf += f"xref\n0 {len(objects) + 1}\n0000000000 65535 f \n".encode("ascii")
    for off in offsets:
        buf += f"{off:010d} 00000 n \n".encode("ascii")
    buf += (f"trailer\n<< /Size {len(objects) + 1} /Root 1 0 R /Info {len(objects)} 0 R >>\n"
            f"startxref\n{xref}\n%%EOF\n").encode("ascii")
    return bytes(buf)


def _raster(layout: Layout, rects: list[Rect], lines: list[str], dpi: int):
    import cv2
    import numpy as np

    ppm = dpi / MM_PER_INCH
    W, H = round(layout.page_w_mm * ppm), round(layout.page_h_mm * ppm)
    img = np.full((H, W), 255, dtype=np.uint8)

    def fill(x_mm: float, y_mm: float, w_mm: float, h_mm: float) -> None:
        x0, x1 = round(x_mm * ppm), round((x_mm + w_mm) * ppm)
        y0, y1 = round(y_mm * ppm), round((y_mm + h_mm) * ppm)
        img[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)] = 0

    for r in rects:
        fill(layout.board_x_mm + r.x, layout.board_y_mm + r.y, r.w, r.h)
    # Text: Hershey simplex scaled to a ~2.2 mm cap height.
    font = cv2.FONT_HERSHEY_SIMPLEX
    (_, cap_px), _ = cv2.getTextSize("H", font, 1.0, 1)
    scale = 2.2 * ppm / cap_px
    thick = max(1, round(0.25 * ppm))
    ty = layout.board_y_mm + layout.board_h_mm + 6.0
    for line in lines:
        cv2.putText(img, line, (round(MARGIN_MM * ppm), round(ty * ppm)), font, scale, 0, thick, cv2.LINE_AA)
        ty += 4.2
    by = ty + 2.0
    fill(MARGIN_MM, by, layout.scale_bar_mm, 1.0)
    for k in range(int(layout.scale_bar_mm // 10) + 1):
        fill(MARGIN_MM + 10.0 * k - 0.15, by - 2.0, 0.3, 2.0)
    cv2.putText(img, f"{layout.scale_bar_mm:.0f} mm", (round((MARGIN_MM + layout.scale_bar_mm + 3.0) * ppm),
                round((by + 1.0) * ppm)), font, scale, 0, thick, cv2.LINE_AA)
    return img


def png_with_phys(png: bytes, dpi: float) -> bytes:
    """Insert a pHYs chunk (pixels per metre, both axes) right after a PNG's IHDR chunk."""
    import struct
    import zlib

    if png[:8] != b"\x89PNG\r\n\x1a\n" or png[12:16] != b"IHDR":
        raise ValueError("not a PNG stream")
    ihdr_end = 8 + 8 + struct.unpack(">I", png[8:12])[0] + 4
    ppm = round(dpi / 0.0254)
    data = struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", len(data)) + b"pHYs" + data + struct.pack(">I", zlib.crc32(b"pHYs" + data))
    return png[:ihdr_end] + chunk + png[ihdr_end:]


def _write_png(path: Path, img, dpi: int) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"could not encode {path}")
    path.write_bytes(png_with_phys(buf.tobytes(), dpi))
