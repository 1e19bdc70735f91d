"""Issue 14, one test (or a few) per class: concurrent writers, reused folders, missing or damaged
sweep state, unsorted and repeated axes, non-finite metrics, malformed JSON and TOML values,
oversized requests, late output failures and a full disk, negative values given as flags.

The contract checked everywhere: exit 2, exactly one line on stderr naming the problem (no
warning before it, no traceback), and nothing half-written left in the folder."""
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ukjax import sweep as core
from ukjax.app import files
from ukjax.app import sweep as app_sweep
from ukjax.cli import main

FAST = ["--T", "0.2", "--set", "t_s=0.1"]
SPEC = textwrap.dedent("""
    [sweep]
    T = 0.3
    dt = 1e-3
    [fixed]
    t_s = 0.1
    [grid]
    k_a = [2.0, 1.0]
    k_b = [0.1, 0.2]
    [[heatmap]]
    x = "k_a"
    y = "k_b"
    metric = "e_rms"
    name = "map"
""")


def _main(argv, capsys):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _one_error_line(err, *words):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "error:" in lines[0] and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], err
    return lines[0]


def _visible(folder):
    """What a user sees in a folder: every entry but ukjax's lock and run marker."""
    return sorted(n for n in os.listdir(folder) if n not in (files.LOCK_NAME, files.MARK_NAME))


# ---------------------------------------------------------------- concurrent writers

HOLD = textwrap.dedent("""
    import sys, time
    from ukjax.app import files
    with files.locked_output(sys.argv[1], "sweep", "fp"):
        print("held", flush=True)
        time.sleep(60)
""")


def _holder(folder):
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def test_a_second_writer_is_refused_naming_the_holder(tmp_path, capsys):
    out = tmp_path / "out"
    p = _holder(out)
    try:
        code, _, err = _main(["simulate", *FAST, "--out", str(out)], capsys)
        assert code == 2
        _one_error_line(err, "in use by", f"pid {p.pid}", "ukjax sweep")
        assert _visible(out) == []
        # the sweep and reproduce take the same lock, before any compute
        spec = tmp_path / "s.toml"
        spec.write_text(SPEC)
        code, _, err = _main(["sweep", str(spec), "--out", str(out), "--no-progress"], capsys)
        assert code == 2 and "in use by" in _one_error_line(err)
        code, _, err = _main(["reproduce", "--T", "2.5", "--out", str(out)], capsys)
        assert code == 2 and "in use by" in _one_error_line(err)
    finally:
        p.kill()
        p.wait()


def test_the_kernel_releases_the_lock_of_a_killed_process(tmp_path):
    out = tmp_path / "out"
    p = _holder(out)
    with pytest.raises(OSError, match="in use by"):
        with files.locked_output(str(out), "sweep", "fp"):
            pass
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    with files.locked_output(str(out), "sweep", "fp"):  # no stale lock
        pass


# ---------------------------------------------------------------- reused folders

def test_a_folder_of_another_run_is_refused_and_overwrite_removes_only_ukjax_files(tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = _main(["simulate", *FAST, "--out", str(out)], capsys)
    assert code == 0, err
    first = _visible(out)
    assert "metrics.json" in first and not [n for n in first if "tmp" in n or "staging" in n]
    # the same run again: allowed (replaced)
    code, _, err = _main(["simulate", *FAST, "--out", str(out)], capsys)
    assert code == 0, err
    # another configuration, and another command: refused, nothing changed
    (out / "notes.txt").write_text("mine")
    code, _, err = _main(["simulate", "--T", "0.3", "--set", "t_s=0.1", "--out", str(out)], capsys)
    assert code == 2 and "another configuration" in _one_error_line(err)
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    code, _, err = _main(["sweep", str(spec), "--out", str(out), "--no-progress"], capsys)
    assert code == 2 and "`ukjax simulate`" in _one_error_line(err)
    assert _visible(out) == sorted(first + ["notes.txt"])
    # --overwrite: the simulate files go, the user's file stays
    files._remove_owned(str(out))
    assert _visible(out) == ["notes.txt"]


def test_a_folder_of_foreign_files_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "data.csv").write_text("1,2\n")
    (out / "metrics.json").write_text("{}")  # a name ukjax writes, but no run recorded it
    with pytest.raises(ValueError, match="unrecorded run"):
        with files.locked_output(str(out), "simulate", "fp"):
            pass
    with files.locked_output(str(out), "simulate", "fp", overwrite=True):
        pass
    # without a run marker nothing is proven ukjax's: --overwrite writes over, deletes nothing
    assert _visible(out) == ["data.csv", "metrics.json"]


def test_nothing_is_deleted_before_the_ownership_check_or_by_a_pattern(tmp_path):
    """Issue 35: a user's dot-files that look like temporary names, and a folder named like a
    staging folder, survive a refused run; a folder holding only a dot-file is another's."""
    out = tmp_path / "D"
    out.mkdir()
    for name in ("thesis.tex", ".notes.tmp.txt", ".results.csv.0123abcd.tmp.csv"):
        (out / name).write_text("mine")
    (out / ".ukjax-staging-mine").mkdir()
    (out / ".ukjax-staging-0123abcd").mkdir()
    with pytest.raises(ValueError, match="unrecorded run.*deletes nothing"):
        with files.locked_output(str(out), "simulate", "fp"):
            pass
    kept = sorted(os.listdir(out))
    for name in ("thesis.tex", ".notes.tmp.txt", ".results.csv.0123abcd.tmp.csv", ".ukjax-staging-mine",
                 ".ukjax-staging-0123abcd"):
        assert name in kept, name
    assert files.LOCK_NAME not in kept and files.MARK_NAME not in kept  # refused: nothing added either
    only = tmp_path / "E"
    only.mkdir()
    (only / ".draft.tmpl").write_text("mine")
    with pytest.raises(ValueError, match="not empty"):
        with files.locked_output(str(only), "simulate", "fp"):
            pass
    assert (only / ".draft.tmpl").read_text() == "mine"
    assert sorted(os.listdir(only)) == [".draft.tmpl"]


def test_a_marker_listing_a_pattern_is_damaged_and_deletes_nothing(tmp_path):
    out = tmp_path / "D"
    with files.locked_output(str(out), "sweep", "fp") as folder:
        folder.mark(["results.npz"], complete=True)
    (out / "thesis.pdf").write_text("mine")
    marker = json.loads((out / files.MARK_NAME).read_text())
    marker["files"] = ["*"]
    (out / files.MARK_NAME).write_text(json.dumps(marker))
    for overwrite in (False, True):
        with pytest.raises(ValueError, match="damaged run marker"):
            with files.locked_output(str(out), "sweep", "other", overwrite=overwrite):
                pass
    assert (out / "thesis.pdf").read_text() == "mine"


def test_leftovers_of_our_own_run_are_removed_and_only_those(tmp_path):
    out = tmp_path / "D"
    with files.locked_output(str(out), "simulate", "fp") as folder:
        folder.mark([], complete=False)
    (out / ".metrics.json.0123abcd.tmp").write_text("partial")   # ours: atomic_path's form
    (out / ".ukjax-staging-89abcdef").mkdir()                    # ours: a staging folder
    with files.locked_output(str(out), "simulate", "fp"):
        pass
    assert sorted(os.listdir(out)) == sorted([files.LOCK_NAME, files.MARK_NAME])


def test_a_heatmap_name_with_a_glob_character_is_refused():
    from ukjax import sweep as core
    for bad in ("*", "a?b", "[ab]", "x y", ".hidden", "a/b"):
        spec = {"sweep": {"T": 0.1}, "fixed": {"t_s": 0.05}, "grid": {"k_c": [1.0, 2.0], "k_a": [1.0, 2.0]},
                "heatmap": [{"x": "k_c", "y": "k_a", "metric": "e_rms", "name": bad}]}
        with pytest.raises(ValueError, match="name must be a plain file name"):
            core.parse_spec(spec)


# ---------------------------------------------------------------- sweep state: missing, damaged

@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    d = tmp_path_factory.mktemp("swept")
    spec = d / "spec.toml"
    spec.write_text(SPEC)
    out = d / "out"
    res = app_sweep.run_spec(str(spec), str(out), chunk=1, progress=False)
    return spec, out, res.arrays


def _same(a, b):
    for k in a:
        if k != "axes":
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _copy(out, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(out, dst)
    return dst


def test_resume_without_state_rebuilds_it_and_deletes_nothing(swept, tmp_path, capsys):
    spec, out, ref = swept
    d = _copy(out, tmp_path)
    os.remove(d / "chunks" / "state.json")
    chunks = sorted(os.listdir(d / "chunks"))
    code, _, err = _main(["sweep", str(spec), "--out", str(d), "--resume", "--chunk", "1", "--no-progress"], capsys)
    assert code == 0, err
    assert "rebuilt from the 2 chunks" in err and "2 of 2 chunks already done" in err
    _same(ref, dict(np.load(d / "results.npz")))
    assert set(chunks) <= set(os.listdir(d / "chunks"))


@pytest.mark.parametrize("state", [{"fingerprint": "x"}, {"chunk_rows": 0}, "garbage"])
def test_resume_over_a_damaged_state(swept, tmp_path, capsys, state):
    spec, out, ref = swept
    d = _copy(out, tmp_path)
    (d / "chunks" / "state.json").write_text(state if isinstance(state, str) else json.dumps(state))
    code, _, err = _main(["sweep", str(spec), "--out", str(d), "--resume", "--no-progress"], capsys)
    assert code == 0, err
    assert "--chunk" not in err and "rebuilt" in err
    _same(ref, dict(np.load(d / "results.npz")))


def test_damaged_chunks_are_found_on_resume_and_run_again(swept, tmp_path, capsys):
    spec, out, ref = swept
    d = _copy(out, tmp_path)
    c0, c1 = d / "chunks" / "chunk_000000.npz", d / "chunks" / "chunk_000001.npz"
    b = bytearray(c0.read_bytes())
    b[len(b) // 2] ^= 0x01  # one flipped byte
    c0.write_bytes(bytes(b))
    c1.write_bytes(b"")     # a 0-byte chunk
    code, _, err = _main(["sweep", str(spec), "--out", str(d), "--resume", "--no-progress"], capsys)
    assert code == 0, err
    damaged = [l for l in err.splitlines() if "warning:" in l]
    assert len(damaged) == 2 and "chunk_000000" in damaged[0] and "chunk_000001" in damaged[1], err
    _same(ref, dict(np.load(d / "results.npz")))
    for garbage in (b"PK\x03\x04garbage", c0.read_bytes()[:200], b""):  # garbage, truncated, empty
        bad = tmp_path / "bad.npz"
        bad.write_bytes(garbage)
        arrays, why = app_sweep._read_chunk(str(bad))
        assert arrays is None and why


def test_chunks_are_written_durably(tmp_path, monkeypatch):
    synced = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: synced.append(fd) or real(fd))
    files.write_npz(str(tmp_path / "c.npz"), a=np.arange(3))
    assert len(synced) == 2  # the file before the rename, the folder after


# ---------------------------------------------------------------- axes, non-finite metrics

def test_unsorted_axes_are_sorted_and_keep_their_results(swept):
    spec, out, arrays = swept  # k_a = [2.0, 1.0] in the spec
    np.testing.assert_array_equal(arrays["k_a"], [1.0, 2.0])
    from ukjax.params import default_params
    from ukjax.sim import Config, simulate
    p = default_params("circle", t_s=0.1, k_a=2.0, k_b=0.2)
    m = simulate(Config(T=0.3, dt=1e-3), p).metrics
    assert arrays["e_rms"][1, 1] == pytest.approx(m["e_rms"], rel=1e-9)


@pytest.mark.parametrize("grid", ["k_a = [1.0, 2.0, 1.0]", "k_a = [2.0, 2.0]",
                                  "k_a = {start = 1.0, stop = 1.0, num = 3}"])
def test_a_repeated_axis_value_is_refused(tmp_path, capsys, grid):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC.replace("k_a = [2.0, 1.0]", grid))
    out = tmp_path / "out"
    code, _, err = _main(["sweep", str(spec), "--out", str(out), "--no-progress"], capsys)
    assert code == 2 and "more than once" in _one_error_line(err, "[grid] k_a")
    assert not out.exists()


@pytest.mark.parametrize("override", [{"x0": 1e300}, {"k_c": 1e300}])
def test_diverged_metrics_stay_finite(override):
    from ukjax.params import default_params
    from ukjax.sim import Config, simulate
    m = simulate(Config(T=0.05, dt=1e-3), default_params("circle", t_s=0.01, **override)).metrics
    assert bool(m["diverged"])
    for k, v in m.items():
        assert np.isfinite(float(v)), k


# ---------------------------------------------------------------- malformed JSON and TOML values

@pytest.mark.parametrize("text,words", [
    ('{"params": [1, 2]}', "'params' must be an object"),
    ('{"params": null}', "'params' must be an object"),
    ('{"params": {"k_a": "x"}}', "k_a"),
    ('{"params": {"k_a": true}}', "k_a"),
    ('{"params": {"k_a": %s}}' % ("9" * 400), "k_a"),
    ('{"params": {"k_a": %s}}' % ("9" * 5000), "too many digits"),
    ('{"controller": [1]}', "'controller' must be a string"),
    ('{"controller": "lqr"}', "unknown controller"),
    ('[1, 2]', "JSON object"),
    ('{"hardware": 3}', "'hardware' must be an object"),
    ("[" * 100000, "gains file"),
    (b"\xff\xfe\x00", "not UTF-8"),
])
def test_malformed_gains_files(tmp_path, capsys, text, words):
    g = tmp_path / "g.json"
    g.write_bytes(text if isinstance(text, bytes) else text.encode())
    out = tmp_path / "out"
    code, _, err = _main(["simulate", *FAST, "--gains", str(g), "--out", str(out)], capsys)
    assert code == 2
    _one_error_line(err, words, "g.json")
    assert not out.exists()


@pytest.mark.parametrize("change,words", [
    (("T = 0.3", 'T = "a"'), "[sweep] T must be a number"),
    (("k_a = [2.0, 1.0]", 'k_a = [1.0, "x"]'), "[grid] k_a entry"),
    (("k_a = [2.0, 1.0]", "k_a = {start = 1, stop = 2, num = 2.5}"), "num must be an integer"),
    (("[fixed]", "[random]\nn = 1000000000000000000000000000000\nm = {uniform = [9, 10]}\n[fixed]"), "rollouts"),
    (("[fixed]", "[random]\nn = -3\nm = {uniform = [9, 10]}\n[fixed]"), "[random] n"),
    (('name = "map"', 'name = "m\\u0000p"'), "plain file name"),
    (('name = "map"', 'name = "%s"' % ("m" * 300)), "too long"),
])
def test_malformed_specs(tmp_path, capsys, change, words):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC.replace(*change))
    out = tmp_path / "out"
    code, _, err = _main(["sweep", str(spec), "--out", str(out), "--no-progress"], capsys)
    assert code == 2
    _one_error_line(err, words)
    assert not out.exists()


def test_repeated_values_are_warned_after_validation(tmp_path, capsys):
    g = tmp_path / "g.json"
    g.write_text('{"params": {"k_a": 2, "k_a": 3}}')
    out = tmp_path / "out"
    code, _, err = _main(["simulate", *FAST, "--set", "k_c=5", "--set", "k_c=6", "--gains", str(g),
                          "--out", str(out)], capsys)
    assert code == 0, err
    assert "k_a more than once" in err and "--set k_c given more than once" in err
    assert json.loads((out / "metrics.json").read_text())["config"]["params"]["k_c"] == 6.0
    # bad input: the error alone
    code, _, err = _main(["simulate", *FAST, "--set", "k_c=5", "--set", "k_c=-1", "--out", str(out)], capsys)
    assert code == 2 and "k_c must be > 0" in _one_error_line(err)


# ---------------------------------------------------------------- negative values given as flags

@pytest.mark.parametrize("argv,words", [
    (["simulate", *FAST, "--dt", "-1e-3"], "dt must be"),
    (["simulate", "--T", "-1", "--out"], "T must be"),
    (["simulate", *FAST, "--record-every", "-5"], "--record-every must be"),
    (["simulate", *FAST, "--record-every", "1000"], "smaller than the run's"),
    (["simulate", *FAST, "--control-period", "-.5"], "control_period"),
    (["sweep", "SPEC", "--devices=-1"], "--devices must be between 1 and"),
    (["sweep", "SPEC", "--devices", "1000"], "--devices must be between 1 and"),
    (["sweep", "SPEC", "--chunk", "-2"], "--chunk must be"),
])
def test_negative_and_impossible_flag_values(tmp_path, capsys, argv, words):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out"
    argv = [str(spec) if a == "SPEC" else a for a in argv]
    argv = argv + [str(out)] if argv[-1] == "--out" else argv + ["--out", str(out)]
    code, _, err = _main(argv, capsys)
    assert code == 2
    _one_error_line(err, words)
    assert not out.exists()


def test_short_runs_record_without_being_asked(tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = _main(["simulate", "--T", "0.01", "--set", "t_s=0.002", "--out", str(out)], capsys)
    assert code == 0, err


# ---------------------------------------------------------------- oversized requests

@pytest.mark.parametrize("argv,words", [
    (["simulate", "--T", "5", "--dt", "1e-9"], "simulate"),
    (["simulate", "--T", "1e6", "--set", "t_s=1"], "simulate"),
    (["reproduce", "--T", "1e6"], "reproduce"),
    (["bounds", "--T", "1e5"], "bounds"),
    (["sweep", "GRID"], "the sweep (1e+09 rollouts"),
    (["sweep", "RANDOM"], "the sweep (1e+09 rollouts"),
])
def test_oversized_requests_are_refused_before_compute(tmp_path, capsys, monkeypatch, argv, words):
    monkeypatch.setenv("UKJAX_MEMORY_BYTES", "8e9")
    spec = tmp_path / "s.toml"
    if "GRID" in argv:
        spec.write_text(SPEC.replace("k_a = [2.0, 1.0]\nk_b = [0.1, 0.2]",
                                     "k_a = {start = 1, stop = 2, num = 1000}\nk_b = {start = 0.1, stop = 1, num = 1000}\n"
                                     "k_c = {start = 1, stop = 9, num = 1000}"))
    else:
        spec.write_text(SPEC.replace("[fixed]", "[random]\nn = 250000000\nm = {uniform = [9, 10]}\n[fixed]"))
    out = tmp_path / "out"
    argv = [str(spec) if a in ("GRID", "RANDOM") else a for a in argv]
    if argv[0] != "bounds":
        argv += ["--out", str(out)]
    code, _, err = _main(argv, capsys)
    assert code == 2
    line = _one_error_line(err, words)
    assert "GB of memory" in line or "free" in line
    assert not out.exists()


# ---------------------------------------------------------------- late failures, full disk

def _enospc_on(name, monkeypatch):
    real = files._fsync_file

    def fsync(path):
        if os.path.basename(path).startswith(f".{name}."):
            raise OSError(errno.ENOSPC, "No space left on device")
        real(path)
    monkeypatch.setattr(files, "_fsync_file", fsync)


def test_full_disk_in_simulate_leaves_nothing_and_names_the_file(tmp_path, capsys, monkeypatch):
    _enospc_on("metrics.json", monkeypatch)  # the last file: figures and trajectory are already written
    out = tmp_path / "out"
    code, _, err = _main(["simulate", *FAST, "--out", str(out)], capsys)
    assert code == 2
    _one_error_line(err, "metrics.json", "No space left")
    assert not out.exists()  # a folder the run created goes again: no lock, no marker, nothing half-written


def test_full_disk_at_the_end_of_a_sweep_leaves_no_partial_results(swept, tmp_path, capsys, monkeypatch):
    spec, out, ref = swept
    d = _copy(out, tmp_path)
    _enospc_on("meta.json", monkeypatch)
    code, _, err = _main(["sweep", str(spec), "--out", str(d), "--resume", "--no-progress"], capsys)
    assert code == 2
    # after a compute, its progress lines may stand before the one error line
    _one_error_line("\n".join(l for l in err.splitlines() if "resuming" not in l), "meta.json", "No space left")
    assert _visible(d) == ["chunks"]  # the chunks stay for --resume; no results without meta.json
    monkeypatch.undo()
    code, _, err = _main(["sweep", str(spec), "--out", str(d), "--resume", "--no-progress"], capsys)
    assert code == 0, err
    _same(ref, dict(np.load(d / "results.npz")))
    assert (d / "meta.json").exists()


def test_output_names_are_checked_before_compute(tmp_path):
    with pytest.raises(ValueError, match="too long"):
        files.check_name(str(tmp_path), "x" * 300 + ".png")
    with pytest.raises(ValueError, match="control character"):
        files.check_name(str(tmp_path), "a\x01b.png")
    with pytest.raises(ValueError, match="plain file name"):
        core.parse_spec({"sweep": {"T": 0.3}, "fixed": {"t_s": 0.1}, "grid": {"k_a": [1.0, 2.0], "k_b": [0.1, 0.2]},
                         "heatmap": [{"x": "k_a", "y": "k_b", "metric": "e_rms", "name": "a\x00b"}]})


def test_an_unwritable_out_fails_before_compute(capsys):
    code, _, err = _main(["simulate", "--T", "1e4", "--out", "/proc/x"], capsys)
    assert code == 2 and "/proc/x" in _one_error_line(err)


def test_a_lock_file_removed_while_it_was_taken_is_taken_again(tmp_path, monkeypatch):
    """Issue 35: a run that fails in a folder that held nothing removes its lock file; a process
    that opened that file just before holds a lock on nothing. _take_lock sees that the file it
    locked is no longer the folder's (another inode) and takes the new one."""
    import fcntl
    out = tmp_path / "D"
    out.mkdir()
    lock = out / files.LOCK_NAME
    lock.write_text("")
    real, calls = fcntl.flock, []

    def flock(fd, op):
        real(fd, op)
        calls.append(fd)
        if len(calls) == 1:  # the holder's clean-up, then a newcomer's file, right after our flock
            os.remove(lock)
            lock.write_text("")
    monkeypatch.setattr(fcntl, "flock", flock)
    fd, created = files._take_lock(str(out), str(lock), "simulate")
    try:
        assert len(calls) == 2 and os.path.samestat(os.fstat(fd), os.stat(lock))
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    finally:
        os.close(fd)
