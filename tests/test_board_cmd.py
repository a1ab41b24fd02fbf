"""``handeye board``: exact print scale in PDF and PNG, and the drawn board is detectable."""

from __future__ import annotations

import re
import struct

import cv2
import numpy as np
import pytest
from hybrid_handeye.acquire.cli import main
from hybrid_handeye.calibrate import board_cmd
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.recordings.rig import BoardSpec

RIG = """\
board: {{type: {type}, squares: [{nx}, {ny}], square_length_m: {sq}, marker_length_m: {mk},
        dictionary: {dic}, legacy_pattern: {legacy}}}
cameras: {{wrist: {{mount: wrist, driver: opencv}}}}
"""


def _rig(tmp_path, type="charuco", nx=7, ny=5, sq=0.04, mk=0.03, dic="DICT_5X5_100", legacy="false"):
    p = tmp_path / "rig.yaml"
    p.write_text(RIG.format(type=type, nx=nx, ny=ny, sq=sq, mk=mk, dic=dic, legacy=legacy))
    return p


def _png_dpi(data: bytes) -> float:
    """Read the pHYs chunk of a PNG (pixels per metre) as dots per inch."""
    pos = 8
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        if kind == b"pHYs":
            ppx, ppy, unit = struct.unpack(">IIB", data[pos + 8:pos + 17])
            assert unit == 1 and ppx == ppy
            return ppx * 0.0254
        pos += 12 + n
    raise AssertionError("no pHYs chunk")


def _charuco(spec: BoardSpec):
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    b = cv2.aruco.CharucoBoard(spec.squares, spec.square_length_m, spec.marker_length_m, d)
    if spec.legacy_pattern:
        b.setLegacyPattern(True)
    return b


def _detect_all(img: np.ndarray, spec: BoardSpec):
    corners, ids, _, _ = cv2.aruco.CharucoDetector(_charuco(spec)).detectBoard(img)
    n = (spec.squares[0] - 1) * (spec.squares[1] - 1)
    assert ids is not None and len(ids) == n, f"found {0 if ids is None else len(ids)} of {n} corners"
    order = np.argsort(ids.ravel())
    return corners.reshape(-1, 2)[order]


@pytest.mark.parametrize("dpi", [150, 203])
def test_png_is_at_print_scale_and_detected(tmp_path, dpi, capsys):
    out = tmp_path / "board.png"
    assert main(["board", "--rig", str(_rig(tmp_path)), "--out", str(out), "--dpi", str(dpi)]) == 0
    assert "check the 100 mm scale bar" in capsys.readouterr().out
    data = out.read_bytes()
    assert _png_dpi(data) == pytest.approx(dpi, abs=0.02)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    # auto paper: 280 x 200 mm does not fit A4 with margins, A3 landscape does.
    assert img.shape == (round(297 * dpi / 25.4), round(420 * dpi / 25.4))
    c = _detect_all(img, BoardSpec()).reshape(4, 6, 2)  # rows of 6 inner corners
    expected = 0.04 * dpi / 0.0254
    dx = np.linalg.norm(np.diff(c, axis=1), axis=2)
    dy = np.linalg.norm(np.diff(c, axis=0), axis=2)
    assert np.all(np.abs(dx - expected) < 1.0) and np.all(np.abs(dy - expected) < 1.0)
    # the whole corner grid spans 5 x 3 squares: no accumulated drift
    assert abs(np.linalg.norm(c[0, -1] - c[0, 0]) - 5 * expected) < 1.0
    assert abs(np.linalg.norm(c[-1, 0] - c[0, 0]) - 3 * expected) < 1.0


# Pixel sizes chosen so that marker edges and cells fall on whole pixels in OpenCV's rendering too.
@pytest.mark.parametrize("squares,legacy,dic,marker,px", [
    ((7, 5), False, "DICT_5X5_100", 0.035, 80),  # marker 56 px, 8 px per cell, 12 px white border
    ((6, 4), True, "DICT_4X4_50", 0.03, 70),  # marker 42 px, 7 px per cell
    ((5, 6), False, "DICT_6X6_250", 0.035, 80),  # marker 56 px, 7 px per cell
])
def test_rectangles_match_opencvs_own_board_image(squares, legacy, dic, marker, px):
    spec = BoardSpec(type="charuco", squares=squares, square_length_m=0.05, marker_length_m=marker,
                     dictionary=dic, legacy_pattern=legacy)
    img = np.full((squares[1] * px, squares[0] * px), 255, np.uint8)
    k = px / 50.0
    for r in board_cmd.board_rectangles(spec):
        img[round(r.y * k):round((r.y + r.h) * k), round(r.x * k):round((r.x + r.w) * k)] = 0
    ref = _charuco(spec).generateImage((squares[0] * px, squares[1] * px), marginSize=0, borderBits=1)
    assert np.mean(img != ref) < 0.002
    _detect_all(np.pad(img, 40, constant_values=255), spec)


def _pdf_parts(data: bytes):
    # every xref entry points at its object
    xref = int(re.search(rb"startxref\n(\d+)\n%%EOF", data).group(1))
    assert data[xref:xref + 4] == b"xref"
    offsets = [int(m) for m in re.findall(rb"(\d{10}) 00000 n ", data[xref:])]
    for i, off in enumerate(offsets, start=1):
        assert data[off:].startswith(f"{i} 0 obj".encode())
    media = [float(v) for v in re.search(rb"/MediaBox \[([^\]]+)\]", data).group(1).split()]
    length = int(re.search(rb"/Length (\d+)", data).group(1))
    start = data.index(b"stream\n") + len(b"stream\n")
    stream = data[start:start + length].decode()
    assert data[start + length:].startswith(b"endstream")
    board = stream[stream.index("/Board BMC"):stream.index("EMC")]
    rects = np.array([[float(v) for v in m] for m in re.findall(r"(\S+) (\S+) (\S+) (\S+) re", board)])
    return media, rects


def test_pdf_page_and_board_are_at_exact_scale(tmp_path):
    out = tmp_path / "board.pdf"
    assert main(["board", "--rig", str(_rig(tmp_path, nx=5, ny=4, sq=0.03, mk=0.022)), "--out", str(out),
                 "--paper", "a4"]) == 0
    media, rects = _pdf_parts(out.read_bytes())
    pt = 72 / 25.4
    assert media[:2] == [0, 0]
    np.testing.assert_allclose(media[2:], [297 * pt, 210 * pt], atol=1e-3)  # A4, landscape like the board
    x0, y0 = rects[:, 0].min(), rects[:, 1].min()
    x1, y1 = (rects[:, 0] + rects[:, 2]).max(), (rects[:, 1] + rects[:, 3]).max()
    np.testing.assert_allclose([x1 - x0, y1 - y0], [150 * pt, 120 * pt], atol=1e-3)
    sq = rects[np.isclose(rects[:, 2], rects[:, 3]) & (rects[:, 2] > 20 * pt)]
    np.testing.assert_allclose(sq[:, 2], 30 * pt, atol=1e-3)
    assert len(sq) == 10  # 20 squares, the 10 black ones (the others hold markers)
    # Rasterise the PDF's own rectangles (y up in PDF) and detect the board in them.
    k = 4.0  # px per pt
    img = np.full((round(media[3] * k), round(media[2] * k)), 255, np.uint8)
    for x, y, w, h in rects:
        r0, r1 = round((media[3] - y - h) * k), round((media[3] - y) * k)
        img[r0:r1, round(x * k):round((x + w) * k)] = 0
    spec = BoardSpec(squares=(5, 4), square_length_m=0.03, marker_length_m=0.022)
    _detect_all(img, spec)


def test_page_too_small_is_refused_naming_the_smallest_page_that_fits(tmp_path, capsys):
    out = tmp_path / "b.pdf"
    assert main(["board", "--rig", str(_rig(tmp_path, nx=9, ny=7, sq=0.05, mk=0.04)), "--out", str(out),
                 "--paper", "letter"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "does not fit on LETTER" in err and "--paper ansi-c" in err and not out.exists()
    assert main(["board", "--rig", str(_rig(tmp_path)), "--out", str(out), "--paper", "a4"]) == 2  # 7 x 5 x 40 mm
    err = " ".join(capsys.readouterr().err.split())
    assert "does not fit on A4" in err and "--paper a3" in err and not out.exists()
    assert main(["board", "--rig", str(_rig(tmp_path)), "--out", str(out), "--paper", "a3"]) == 0
    media, rects = _pdf_parts(out.read_bytes())
    np.testing.assert_allclose(sorted(media[2:]), [297 * 72 / 25.4, 420 * 72 / 25.4], atol=1e-3)
    assert board_cmd.plan_layout(BoardSpec(), "auto").paper_name == "a3"
    small = BoardSpec(squares=(5, 4), square_length_m=0.02, marker_length_m=0.015)
    lay = board_cmd.plan_layout(small, "auto")
    assert lay.paper_name == "a4" and not lay.warnings and lay.scale_bar_mm == 100.0


def test_chessboard_png_is_found_by_findChessboardCornersSB(tmp_path):
    out = tmp_path / "c.png"
    assert main(["board", "--rig", str(_rig(tmp_path, type="chessboard", nx=8, ny=6, sq=0.025)),
                 "--out", str(out), "--dpi", "100"]) == 0
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    ok, corners = cv2.findChessboardCornersSB(img, (7, 5))
    assert ok and len(corners) == 35
    d = np.linalg.norm(np.diff(corners.reshape(5, 7, 2), axis=1), axis=2)
    assert np.all(np.abs(d - 0.025 * 100 / 0.0254) < 1.0)


def test_bad_input_exits_2(tmp_path, capsys):
    assert main(["board", "--rig", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "b.pdf")]) == 2
    assert "missing.yaml" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("board: {type: charuco, squares: [7], square_length_m: 0.04}\ncameras: {w: {mount: wrist}}\n")
    assert main(["board", "--rig", str(bad), "--out", str(tmp_path / "b.pdf")]) == 2
    assert "board.squares" in capsys.readouterr().err
    assert main(["board", "--rig", str(_rig(tmp_path)), "--out", str(tmp_path / "b.svg")]) == 2
    assert ".pdf" in capsys.readouterr().err
    assert main(["board", "--rig", str(_rig(tmp_path, dic="DICT_NOPE")), "--out", str(tmp_path / "b.pdf")]) == 2
    assert "dictionary" in capsys.readouterr().err
    assert main(["board", "--rig", str(_rig(tmp_path)), "--out", str(tmp_path / "b.png"), "--dpi", "10"]) == 2
    assert "--dpi" in capsys.readouterr().err
    too_many = _rig(tmp_path, nx=30, ny=20, sq=0.05, mk=0.04)  # 300 markers
    assert main(["board", "--rig", str(too_many), "--out", str(tmp_path / "b.pdf")]) == 2
    assert "needs 300 markers but board.dictionary DICT_5X5_100 holds 100" in capsys.readouterr().err
    big = _rig(tmp_path, nx=30, ny=20, sq=0.05, mk=0.04, dic="DICT_5X5_1000")  # A0 at 2400 dpi: ~7 gigapixels
    assert main(["board", "--rig", str(big), "--out", str(tmp_path / "b.png"), "--dpi", "2400"]) == 2
    assert "megapixels" in capsys.readouterr().err and not (tmp_path / "b.png").exists()
    assert main(["board", "--rig", str(_rig(tmp_path)), "--out", str(tmp_path / "no" / "b.pdf")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_a_page_too_small_suggests_the_largest_square_that_fits_and_that_size_prints(tmp_path, capsys):
    out = tmp_path / "b.pdf"
    for paper, nx, ny, sq, mk in (("a4", 7, 5, 0.04, 0.03), ("letter", 9, 7, 0.05, 0.04), ("a4", 12, 10, 0.04, 0)):
        assert main(["board", "--rig", str(_rig(tmp_path, nx=nx, ny=ny, sq=sq, mk=mk or 0.03,
                                                type="charuco" if mk else "chessboard")),
                     "--out", str(out), "--paper", paper]) == 2
        err = " ".join(capsys.readouterr().err.split())
        m = re.search(r"keep the (\d+) x (\d+) squares at ([\d.]+) mm, the largest that fits on (\w+): set board "
                      r"square_length_m: ([\d.]+)(?:, marker_length_m: ([\d.]+))?", err)
        assert m, err
        side = float(m.group(3))
        assert (int(m.group(1)), int(m.group(2))) == (nx, ny) and m.group(4) == paper.upper()
        assert float(m.group(5)) == pytest.approx(side / 1e3)
        if mk:
            assert float(m.group(6)) == pytest.approx(side * mk / sq / 1e3, abs=5e-4)
        # the suggestion prints on that paper, and half a millimetre more would not
        fit = _rig(tmp_path, nx=nx, ny=ny, sq=side / 1e3, mk=float(m.group(6) or 0.75 * side / 1e3),
                   type="charuco" if mk else "chessboard")
        assert main(["board", "--rig", str(fit), "--out", str(out), "--paper", paper]) == 0, capsys.readouterr().err
        bigger = BoardSpec(squares=(nx, ny), square_length_m=(side + 0.5) / 1e3, marker_length_m=0.75 * side / 1e3,
                           type="charuco" if mk else "chessboard")
        with pytest.raises(CalibrationInputError):
            board_cmd.plan_layout(bigger, paper)
        capsys.readouterr()
