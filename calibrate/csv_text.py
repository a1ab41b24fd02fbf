"""The text of the pose files (the pose table, a capture folder's ``samples.csv``): lines into
fields, and the checks both files share.

Reading refuses a missing, unreadable or binary file (UTF-16 / UTF-32 text is named, with its
fix); drops a UTF-8 byte-order mark; takes LF, CRLF and CR line ends; skips blank lines and
lines starting with ``#`` (which may hold any bytes, a spreadsheet's Latin-1 note); refuses a
data line that is not UTF-8, naming its line and byte; trims the trailing commas of spreadsheet
exports; and refuses a repeat of the header row. Every problem is a CalibrationInputError naming
the file, the line and the fix.
"""

from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.input_file import read_bytes

MAX_TRANSLATION_M = 10.0  # farther poses (beyond any arm's reach or camera's board range) are mm or cm
MAX_VALUE = 1e6  # any number beyond this is a typo or garbage (and would overflow the unit checks)
BINARY_PROBE_BYTES = 65536  # a NUL byte in the first 64 KiB: an image, a spreadsheet's .xlsx, not text

Row = tuple[int, list[str]]  # (line number from 1, stripped fields)


def _wide_encoding(raw: bytes) -> str | None:
    """``UTF-16LE`` / ``UTF-16BE`` / ``UTF-32LE`` / ``UTF-32BE`` when the bytes are text in that
    encoding (its byte-order mark, or ASCII text with a NUL beside every character), else None."""
    for bom, name in ((b"\xff\xfe\x00\x00", "UTF-32LE"), (b"\x00\x00\xfe\xff", "UTF-32BE"),
                      (b"\xff\xfe", "UTF-16LE"), (b"\xfe\xff", "UTF-16BE")):
        if raw.startswith(bom):
            return name
    head = raw[:4096]
    if len(head) >= 8 and len(head) % 2 == 0:
        even, odd = head[0::2], head[1::2]
        if not odd.strip(b"\x00") and b"\x00" not in even:
            return "UTF-16LE"
        if not even.strip(b"\x00") and b"\x00" not in odd:
            return "UTF-16BE"
    return None


@dataclass(frozen=True)
class CsvFile:
    """``what``: what the file is, as messages name it ("pose table", "samples.csv");
    ``header``: its expected header, as messages quote it."""

    path: Path
    what: str
    header: str

    @property
    def _where(self) -> str:
        return str(self.path) if self.path.name == self.what else f"{self.what} {self.path}"

    @property
    def noun(self) -> str:
        """How a sentence names the file: "the pose table", "samples.csv"."""
        return self.what if self.path.name == self.what else f"the {self.what}"

    def error(self, line: int | None, msg: str) -> CalibrationInputError:
        at = f", line {line}" if line is not None else ""
        return CalibrationInputError(f"{self._where}{at}: {msg}")

    def read(self, check_header: Callable[[int, list[str]], None]) -> tuple[Row, list[Row]]:
        """The header row and the data rows. ``check_header(line, fields)`` raises (through
        :meth:`error`) when the first row is not the header; the rows below it are checked only after."""
        rows = self._rows()
        if not rows:
            raise CalibrationInputError(f"{self._where} is empty (no header, no samples). The first line must be "
                                        f"{self.header}, then one row per sample.")
        header = rows[0]
        check_header(*header)
        if len(rows) == 1:
            raise self.error(header[0], "has a header but no samples. Add one row per sample below the header.")
        lower = [h.lower() for h in header[1]]
        for lineno, fields in rows[1:]:
            if [f.lower() for f in fields] == lower:
                raise self.error(lineno, "repeats the header row (two tables pasted together?). Remove this "
                                         "line; one header at the top is enough.")
        return header, rows[1:]

    def _rows(self) -> list[Row]:
        path = self.path
        raw = read_bytes(path, self._where, f"Check the path; the file is a CSV with the header {self.header}.",
                         CalibrationInputError, directory="is a directory, not a .csv file")
        wide = _wide_encoding(raw)
        if wide:
            raise CalibrationInputError(f"{self._where} is {wide} text, not UTF-8 (a spreadsheet's 'Unicode text' "
                                        f"export). Save {self.noun} as 'CSV UTF-8' (or plain ASCII) comma-separated "
                                        f"text, or convert it: iconv -f {wide} -t UTF-8 {path.name} > "
                                        f"{path.stem}_utf8.csv")
        if b"\x00" in raw[:BINARY_PROBE_BYTES]:
            raise CalibrationInputError(f"{self._where} is a binary file, not a text CSV. Give {self.noun} as "
                                        f"comma-separated text with the header {self.header}.")
        if raw.startswith(b"\xef\xbb\xbf"):
            raw = raw[3:]
        rows: list[Row] = []
        for lineno, line_raw in enumerate(raw.replace(b"\r\n", b"\n").replace(b"\r", b"\n").split(b"\n"), start=1):
            s = line_raw.decode("utf-8", errors="replace").strip()
            if not s or s.startswith("#"):
                continue
            if "\ufffd" in s:
                try:
                    line_raw.decode("utf-8")
                except UnicodeDecodeError as exc:
                    raise self.error(lineno, f"is not UTF-8 text (byte 0x{line_raw[exc.start]:02x} at column "
                                             f"{exc.start + 1}). Save {self.noun} as UTF-8 (or plain ASCII) "
                                             "comma-separated text.") from None
            fields = [f.strip() for f in next(csv.reader([s]))]
            # trailing commas (spreadsheet exports): the header's all, a data row's beyond the header's width
            width = len(rows[0][1]) if rows else 0
            while len(fields) > width and not fields[-1]:
                fields.pop()
            rows.append((lineno, fields))
        return rows

    def number(self, line: int, column: str, text: str, units: str) -> float:
        """A finite number within MAX_VALUE; ``units`` says in the fix what the file's numbers are in."""
        try:
            v = float(text)
        except ValueError:
            raise self.error(line, f"column '{column}' is {text!r}, which is not a number. Use a decimal number "
                                   f"({units}).") from None
        if not np.isfinite(v):
            raise self.error(line, f"column '{column}' is {text!r}; NaN and infinity are not allowed. Remove the "
                                   "sample or give its measured value.")
        if abs(v) > MAX_VALUE:
            raise self.error(line, f"column '{column}' is {text!r}, far out of range for a pose ({units}). Fix the "
                                   "value or remove the sample.")
        return v

    def refuse_far_translations(self, t: np.ndarray, lines: list[int], names: str) -> None:
        """``t`` (n, 3) in metres; a row farther than MAX_TRANSLATION_M is in millimetres or centimetres."""
        tn = np.linalg.norm(t, axis=1)
        bad = np.flatnonzero(tn > MAX_TRANSLATION_M)
        if bad.size:
            raise self.error(lines[bad[0]], f"the translation {names} is {tn[bad[0]]:.4g} m away: are these "
                                            f"millimetres or centimetres? {_sentence_start(self.noun)} is in metres.")

    def refuse_repeated_rows(self, values: np.ndarray, lines: list[int]) -> None:
        """A sample given twice counts twice: it shrinks the 1-sigma without adding information."""
        first: dict[bytes, int] = {}
        repeats: list[tuple[int, int]] = []
        for i, row in enumerate(values):
            key = row.tobytes()
            if key in first:
                repeats.append((lines[i], lines[first[key]]))
            else:
                first[key] = i
        if repeats:
            shown = ", ".join(f"line {a} = line {b}" for a, b in repeats[:5]) + (" ..." if len(repeats) > 5 else "")
            raise self.error(None, f"{len(repeats)} row(s) repeat an earlier row exactly ({shown}). A sample given "
                                   "twice counts twice and makes the 1-sigma look smaller than it is. Remove the "
                                   "repeated rows (two exports pasted together?).")


def _sentence_start(noun: str) -> str:
    """"the pose table" -> "The pose table"; a file name stays as it is spelt."""
    return "T" + noun[1:] if noun.startswith("the ") else noun
