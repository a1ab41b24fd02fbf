"""A capture folder's samples.csv read as the pose table is (calibrate/csv_text.py): spreadsheet
variants read to the same poses, and every bad file names the file, the line and the fix."""

import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.samples_csv import read_samples_csv, write_samples_csv

HEADER = "sample,group,x,y,z,rx,ry,rz"
ROWS = ["0,0,0.41,-0.12,0.35,0.1,3.0,0.2",
        "1,0,0.45,-0.10,0.33,0.2,2.9,0.1",
        "2,1,0.38,0.05,0.40,-0.1,3.1,0.3"]


def _write(tmp_path, data: bytes):
    p = tmp_path / "samples.csv"
    p.write_bytes(data)
    return p


def _text(lines, end="\n") -> bytes:
    return (end.join(lines) + end).encode()


def _expected():
    rows = [r.split(",") for r in ROWS]
    return {int(v[0]): (int(v[1]), tf.T_from_pose6(np.array([float(x) for x in v[2:]]))) for v in rows}


@pytest.mark.parametrize("data", [
    _text([HEADER, *ROWS], end="\r"),                                     # classic Mac line ends
    _text([HEADER, *ROWS], end="\r\n"),
    _text([HEADER + ",", *(r + "," for r in ROWS)]),                       # a spreadsheet's trailing commas
    _text([HEADER + ",,", ROWS[0] + ",,", *ROWS[1:]]),
    b"# caf\xe9 (a Latin-1 note)\n" + _text([HEADER, *ROWS]),             # a comment may hold any bytes
    b"\xef\xbb\xbf" + _text([HEADER.upper(), *(", ".join(r.split(",")) for r in ROWS)]),
], ids=["cr", "crlf", "trailing-comma", "trailing-commas", "latin1-comment", "bom-spaces-upper"])
def test_spreadsheet_variants_read_the_same_poses(tmp_path, data):
    table = read_samples_csv(_write(tmp_path, data))
    want = _expected()
    assert sorted(table.samples) == sorted(want) and not table.joints
    for s, (g, A) in want.items():
        assert table.samples[s][0] == g
        np.testing.assert_allclose(table.samples[s][1], A, atol=1e-15)


def _mm(row: str) -> str:
    v = row.split(",")
    return ",".join(v[:2] + [repr(float(x) * 1000) for x in v[2:5]] + v[5:])


@pytest.mark.parametrize("data, pattern", [
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", r"samples\.csv is a binary file, not a text CSV.*header sample,group"),
    (_text([HEADER, ROWS[0]]) + b"1,0,0.45,-0.10,\xb5.33,0.2,2.9,0.1\n",
     r"samples\.csv, line 3: is not UTF-8 text \(byte 0xb5 at column 16\)"),
    (_text([HEADER, ROWS[0], HEADER, *ROWS[1:]]), r"samples\.csv, line 3: repeats the header row"),
    (_text([HEADER, ROWS[0], _mm(ROWS[1]), _mm(ROWS[2])]),
     r"samples\.csv, line 3: the translation x,y,z is 566\.9 m away: are these millimetres or centimetres\? "
     r"samples\.csv is in metres"),
    (_text([HEADER, *ROWS, ROWS[1]]), r"samples\.csv: 1 row\(s\) repeat an earlier row exactly \(line 5 = line 3\)"),
    (_text([HEADER, ROWS[0] + ",,", ROWS[1] + ",", ROWS[2][:-4] + ",,"]), r"line 4: column 'rz' is ''"),
    (_text([HEADER, ROWS[0], "1,0,0.45,-0.10,abc,0.2,2.9,0.1"]), r"line 3: column 'z' is 'abc', which is not a number"),
    (_text([HEADER, "0,0.5,0.41,-0.12,0.35,0.1,3.0,0.2"]), r"line 2: column 'group' is '0\.5'; it must be an integer"),
    (_text([HEADER, "-1,0,0.41,-0.12,0.35,0.1,3.0,0.2"]), r"line 2: column 'sample' is '-1'; .*non-negative"),
    (_text([HEADER, "0,0,0.41,-0.12,nan,0.1,3.0,0.2"]), r"line 2: column 'z' is 'nan'; NaN and infinity"),
    (_text([HEADER, "0,0,0.41,-0.12,0.35,1e300,3.0,0.2"]), r"line 2: column 'rx' is '1e300', far out of range"),
    (_text([HEADER]), r"samples\.csv, line 1: has a header but no samples"),
    (b"# nothing yet\n\n", r"samples\.csv is empty"),
], ids=["binary", "non-utf8", "repeated-header", "millimetres", "repeated-row", "missing-last-value", "text",
        "group", "sample", "nan", "huge", "no-samples", "empty"])
def test_bad_samples_csv_names_the_line_and_the_fix(tmp_path, data, pattern):
    p = _write(tmp_path, data)
    with pytest.raises(CalibrationInputError, match=pattern) as exc:
        read_samples_csv(p)
    assert str(p) in str(exc.value) and "integers" not in str(exc.value)


def test_a_repeated_header_is_not_called_a_bad_number(tmp_path):
    """Two logs pasted together: the second header is named, not taken for a sample that is no integer."""
    p = _write(tmp_path, _text([HEADER + ",q1,q2,q3,q4,q5,q6", ROWS[0] + ",0,0,0,0,0,0",
                                HEADER + ",q1,q2,q3,q4,q5,q6", ROWS[1] + ",0,0,0,0,0,1"]))
    with pytest.raises(CalibrationInputError, match=r"line 3: repeats the header row.*one header at the top"):
        read_samples_csv(p)


def test_the_same_pose_in_two_samples_is_not_a_repeated_row(tmp_path):
    """Two captures at one arm pose (a 'home' pose per board pose) are two samples with different images."""
    p = _write(tmp_path, _text([HEADER, ROWS[0], "1" + ROWS[0][1:], "2,1" + ROWS[0][3:]]))
    table = read_samples_csv(p)
    assert sorted(table.samples) == [0, 1, 2] and table.samples[2][0] == 1
    np.testing.assert_array_equal(table.samples[0][1], table.samples[2][1])


def test_write_then_read_round_trips_with_joints(tmp_path):
    rng = np.random.default_rng(4)
    samples = {s: (s // 2, tf.T_from_pose6(np.r_[rng.uniform(-0.8, 0.8, 3), rng.uniform(-2, 2, 3)])) for s in range(5)}
    joints = {s: rng.uniform(-6, 6, 6) for s in samples}
    p = tmp_path / "samples.csv"
    write_samples_csv(p, samples, joints)
    table = read_samples_csv(p)
    for s, (g, A) in samples.items():
        assert table.samples[s][0] == g
        np.testing.assert_allclose(table.samples[s][1], A, atol=1e-10)
        np.testing.assert_allclose(table.joints[s], joints[s], atol=1e-10)
