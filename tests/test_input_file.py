"""The one preflight of a file the user names (``input_file``): each problem is the caller's
error class with a message naming the file, the problem and the fix."""

from __future__ import annotations

import pytest
from hybrid_handeye import input_file


class LayerError(Exception):
    pass


FIX = "Give a rig YAML file."


def test_a_missing_file_names_itself_and_the_fix(tmp_path):
    p = tmp_path / "nope.yaml"
    for read in (input_file.check_file, input_file.read_bytes, input_file.read_text, input_file.open_file):
        with pytest.raises(LayerError) as e:
            read(p, f"rig file {p}", FIX, LayerError)
        assert str(e.value) == f"rig file {p} does not exist. {FIX}"


def test_a_directory_is_named_as_the_caller_says(tmp_path):
    with pytest.raises(LayerError, match=r"is a directory, not an \.mcap file\. Give a rig"):
        input_file.read_bytes(tmp_path, "recording", FIX, LayerError, directory="is a directory, not an .mcap file")
    with pytest.raises(LayerError, match=r"^x is a directory\. Give"):
        input_file.read_text(tmp_path, "x", FIX, LayerError)


def test_text_that_is_not_utf8_is_refused_and_bytes_are_not(tmp_path):
    p = tmp_path / "latin1.yaml"
    p.write_bytes("board: m\xb5\n".encode("latin-1"))
    with pytest.raises(LayerError, match=r"latin1\.yaml is not UTF-8 text\. Give a rig"):
        input_file.read_text(p, f"rig file {p}", FIX, LayerError)
    assert input_file.read_bytes(p, "f", FIX, LayerError) == b"board: m\xb5\n"


def test_text_has_universal_line_ends(tmp_path):
    p = tmp_path / "crlf.yaml"
    p.write_bytes(b"a: 1\r\nb: 2\rc: 3\n")
    assert input_file.read_text(p, "f", FIX, LayerError) == "a: 1\nb: 2\nc: 3\n"
    with input_file.open_file(p, "f", FIX, LayerError) as f:
        assert f.read() == b"a: 1\r\nb: 2\rc: 3\n"


def test_an_unreadable_file_says_to_check_its_permissions(tmp_path, monkeypatch):
    p = tmp_path / "locked.yaml"
    p.write_text("a: 1\n")

    def denied(self, *a, **k):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(type(p), "read_bytes", denied)  # (as root, chmod would not stop the read)
    monkeypatch.setattr(type(p), "read_text", denied)
    for read in (input_file.read_bytes, input_file.read_text):
        with pytest.raises(LayerError) as e:
            read(p, "rig file locked.yaml", FIX, LayerError)
        assert str(e.value) == f"rig file locked.yaml cannot be read: Permission denied. {input_file.UNREADABLE_FIX}"
