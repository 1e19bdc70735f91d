"""Issue 35, item 6: a full disk, for real. The outputs go to a tmpfs of 16 MiB mounted for the
test (as root with CAP_SYS_ADMIN; elsewhere the test is skipped and test_reliability.py's
patched-writer tests stand in: their writer raises ENOSPC, no file system is filled).

A sweep fills the disk after its second chunk (a filler file takes the space that is left): the
next chunk cannot be written, the command says so in one line (exit 2), the finished chunks stay
and no temporary file is left; once the filler is gone, --resume finishes with the results of an
uninterrupted run, bit for bit. simulate and tune into a nearly full disk: one line, exit 2, and
no folder left (a run that created its folder takes it back)."""
import errno
import os
import subprocess

import numpy as np
import pytest

from ukjax.app import files
from ukjax.cli import main
from tiny import TINY_SPEC_NO_MAP

SPEC = TINY_SPEC_NO_MAP  # tests/tiny.py
FLAGS = ["--chunk", "1", "--devices", "1", "--no-progress"]


@pytest.fixture
def disk(tmp_path):
    """A 16 MiB tmpfs at tmp_path/disk, unmounted afterwards (room for a sweep's explore.html,
    about 5 MB of it plotly.js, once the filler is removed)."""
    d = tmp_path / "disk"
    d.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root; the patched-writer tests of test_reliability.py stand in")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m,mode=0755", "tmpfs", str(d)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip()}); the patched-writer tests stand in")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def _fill(folder, leave=0):
    """Fill the file system of ``folder`` up to ``leave`` bytes (about) with one filler file."""
    path = os.path.join(folder, "filler")
    block = b"\0" * 65536
    with open(path, "wb") as f:
        try:
            while True:
                free = os.statvfs(folder).f_bavail * os.statvfs(folder).f_frsize
                if free <= leave + len(block):
                    f.write(b"\0" * max(0, free - leave))
                    f.flush()
                    break
                f.write(block)
                f.flush()
        except OSError as err:
            assert err.errno == errno.ENOSPC
    return path


def _one_error_line(err, *words):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def test_sweep_on_a_full_disk_keeps_its_chunks_and_resumes_bit_for_bit(disk, tmp_path, monkeypatch, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    ref = tmp_path / "ref"
    assert main(["sweep", str(spec), "--out", str(ref), *FLAGS]) == 0
    capsys.readouterr()
    out = disk / "out"
    real = files.write_npz
    filler = []

    def write_then_fill(path, **arrays):
        real(path, **arrays)
        if os.path.basename(path) == "chunk_000001.npz":
            filler.append(_fill(disk))  # the disk is full from here on
    monkeypatch.setattr(files, "write_npz", write_then_fill)
    code = main(["sweep", str(spec), "--out", str(out), *FLAGS])
    err = capsys.readouterr().err
    assert code == 2 and filler, err
    _one_error_line(err, "chunk_000002.npz", "No space left")
    chunks = sorted(os.listdir(out / "chunks"))
    assert chunks == ["chunk_000000.npz", "chunk_000001.npz", "state.json"]  # no temporary file either
    assert not [n for n in os.listdir(out) if files.TEMP_RE.fullmatch(n) or files.STAGING_RE.fullmatch(n)]
    assert not (out / "results.npz").exists() and not (out / "meta.json").exists()
    os.remove(filler[0])
    monkeypatch.undo()
    code = main(["sweep", str(spec), "--out", str(out), "--resume", *FLAGS])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "2 of 4 chunks already done" in err
    a, b = dict(np.load(ref / "results.npz")), dict(np.load(out / "results.npz"))
    for k in a:
        if k != "axes":
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.parametrize("argv", [
    ["simulate", "--T", "0.1", "--set", "t_s=0.05", "--record-every", "5"],
    ["tune", "--T", "0.1", "--set", "t_s=0.05", "--steps", "2", "--method", "gradient"],
])
def test_a_run_into_a_nearly_full_disk_is_one_line_and_leaves_no_folder(disk, capsys, argv):
    _fill(disk, leave=48 * 1024)  # room for the marker and the small files, not for the figures
    out = disk / "out"
    code = main(argv + ["--out", str(out)])
    cap = capsys.readouterr()
    assert code == 2, cap.err
    line = _one_error_line(cap.err, "No space left", str(out))
    assert files.STAGING_PREFIX not in line  # the file's own name, not the staging folder's
    assert not out.exists()
    assert cap.out == ""  # no summary of outputs that are not there
