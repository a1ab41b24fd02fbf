"""Crash safety: a writer killed with SIGKILL, and a file cut at (nearly) every byte offset."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hybrid_handeye.recordings.errors import RecordingError
from hybrid_handeye.recordings.model import Sample
from hybrid_handeye.recordings.reader import open_recording
from hybrid_handeye.recordings.writer import RecordingWriter, copy_recording

from tests.support.synthetic_recordings import synthetic_meta, synthetic_sample
from tests.test_recordings import assert_sample_equal

ROOT = Path(__file__).resolve().parents[1]

CHILD = textwrap.dedent("""
    import sys
    import numpy as np
    from tests.support.synthetic_recordings import synthetic_meta, synthetic_sample
    from hybrid_handeye.recordings.writer import RecordingWriter

    meta = synthetic_meta(("wrist", "fixed"), size=(32, 24))
    rng = np.random.default_rng(11)
    w = RecordingWriter(sys.argv[1], meta)
    i = 0
    while True:  # never finishes: only the kill ends it
        group = i // 4
        if i % 4 == 0:
            w.begin_group(group)
        w.write_sample(synthetic_sample(i, group, meta, rng))
        print(f"sample {i}", flush=True)
        if i % 4 == 3:
            w.end_group(group)
        i += 1
""")


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_sigkill_mid_session_keeps_every_completed_sample(tmp_path):
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True,
                            env=env, cwd=str(ROOT))
    try:
        announced = []
        while len(announced) < 6:
            line = proc.stdout.readline()
            assert line, "the writer exited before writing 6 samples"
            announced.append(int(line.split()[1]))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    rec = open_recording(path)
    assert not rec.complete
    assert rec.warnings and "handeye recover" in rec.warnings[0]
    got = rec.samples()
    assert len(got) >= len(announced)  # every announced sample was durable; one more may have made it
    meta = synthetic_meta(("wrist", "fixed"), size=(32, 24))
    rng = np.random.default_rng(11)
    for k, s in enumerate(got):
        assert_sample_equal(s, synthetic_sample(k, k // 4, meta, rng))
    assert rec.groups()[0] == [0, 1, 2, 3] and rec.groups()[1][:2] == [4, 5]
    kinds = [e.kind for e in rec.events]
    assert kinds[:3] == ["group_start", "group_end", "group_start"]
    # and the repair gives a finished file with the same samples
    report = copy_recording(path, tmp_path / "fixed.mcap")
    assert report.samples == len(got) and not report.source_complete
    assert open_recording(tmp_path / "fixed.mcap").complete


def _small_recording(path):
    """A small file, and the byte size of the file after each sample was flushed."""
    meta = synthetic_meta(("wrist", "fixed"), size=(8, 6))
    rng = np.random.default_rng(4)
    samples, durable = [], []
    w = RecordingWriter(path, meta)
    head = path.stat().st_size
    for i in range(5):
        s = synthetic_sample(i, i // 3, meta, rng, image_format="png" if i % 2 else "jpeg")
        w.write_sample(s)
        samples.append(s)
        durable.append(path.stat().st_size)
        if i == 2:
            w.end_group(0)
    w.close()
    return samples, head, durable


@pytest.mark.parametrize("chunk_size,stride", [(None, 47), (1024, 131)])
def test_reader_returns_a_prefix_at_every_cut(tmp_path, monkeypatch, chunk_size, stride):
    """With chunk_size=1024 a sample spans several chunks: a cut between them must not yield a
    sample with some of its views missing."""
    if chunk_size:
        import hybrid_handeye.recordings.writer as writer_mod

        monkeypatch.setattr(writer_mod, "CHUNK_SIZE", chunk_size)
    full = tmp_path / "full.mcap"
    samples, head, durable = _small_recording(full)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    # every offset through the MCAP header and around the end of the session metadata, of each
    # sample and of the file (summary, footer, magic); every 7th byte of the metadata, every
    # `stride`-th elsewhere (prime strides: the cuts fall at every position within the records' fields)
    offsets = set(range(0, 80)) | set(range(80, head, 7)) | set(range(head, len(data) + 1, stride))
    for d in [head] + durable + [len(data)]:
        offsets |= set(range(max(0, d - 16), min(len(data), d + 16) + 1))
    offsets |= set(range(len(data) - 200, len(data) + 1))
    cut.write_bytes(data)
    following = len(samples)  # what the next longer cut returned
    too_short = 0
    for off in sorted(offsets, reverse=True):  # shrink the file in place, longest cut first
        with open(cut, "r+b") as f:
            f.truncate(off)
        try:
            rec = open_recording(cut)
        except RecordingError as exc:
            assert off < head, f"cut at {off} of {len(data)}: {exc}"
            too_short += 1
            continue
        got = rec.samples()
        k = len(got)
        for a, b in zip(got, samples):
            assert_sample_equal(a, b)
        assert k <= following, f"cut at {off}: {k} samples, more than a longer cut gave ({following})"
        following = k
        expected_at_least = sum(1 for d in durable if d <= off)
        assert k >= expected_at_least, f"cut at {off}: {k} samples, {expected_at_least} were durable"
        if off < len(data):
            assert not rec.complete and rec.warnings, f"cut at {off}"
        else:
            assert k == len(samples) and rec.complete and rec.warnings == []
        # events are a prefix too
        assert [e.group for e in rec.events if e.kind == "group_end"] in ([], [0])
    assert too_short > 0 and following == 0
    final = open_recording(full)
    assert final.complete and final.warnings == []


def test_a_damaged_byte_never_crashes_and_never_invents_a_sample(tmp_path):
    """A flipped byte: the reader returns samples that equal the written ones, in order (a prefix,
    or, when the damage is inside a finished file, every sample but the damaged chunk's), and
    warns whenever one is missing."""
    full = tmp_path / "full.mcap"
    samples, head, durable = _small_recording(full)
    by_index = {s.index: s for s in samples}
    data = bytearray(full.read_bytes())
    bad = tmp_path / "bad.mcap"
    rng = np.random.default_rng(0)
    for pos in rng.integers(head, len(data), 60):
        flipped = bytearray(data)
        flipped[pos] ^= 0xFF
        bad.write_bytes(bytes(flipped))
        rec = open_recording(bad)
        got = rec.samples()
        assert [a.index for a in got] == sorted({a.index for a in got})
        for a in got:
            assert isinstance(a, Sample)
            assert_sample_equal(a, by_index[a.index])
        if not rec.damaged:
            assert [a.index for a in got] == [b.index for b in samples[:len(got)]]
        if len(got) < len(samples):
            assert rec.warnings
