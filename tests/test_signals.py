"""Issue 35, item 4: Ctrl-C (SIGINT) and SIGTERM at many points of simulate, sweep, tune,
reproduce and compare, sent to the `ukjax` command (python -m _ukjax_launch, its console
script's entry point) as a separate process.

Deterministic points: UKJAX_TEST_PAUSE (ukjax/app/signals.py's checkpoint) makes the command
wait at a named stage (flags parsed, folder held, before a compute, a file written under its
temporary name but not yet renamed, every output staged) and say so in a file; the test waits
for that file and sends the signal there. Points in between (loading ukjax, compiling, running):
the signal is sent at fixed times after the start, whatever the process is doing then.

The contract everywhere: exit 130 (SIGINT) or 143 (SIGTERM), exactly one line on stderr
("ukjax CMD: interrupted" / "ukjax CMD: terminated (SIGTERM)", a sweep adds what it kept and
the command that resumes it), no traceback, no temporary file, staging folder or lock left; a
folder that held nothing is left as it was (gone, when the command created it), a sweep keeps
its finished chunks, and --resume then gives the results of an uninterrupted run bit for bit;
a folder holding the same run's finished outputs keeps them unchanged.
"""
import os
import shlex
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from ukjax.app import files
from ukjax.cli import main
from tiny import TINY_SPEC

LAUNCH = [sys.executable, "-m", "_ukjax_launch"]
SIM = ["simulate", "--T", "0.1", "--set", "t_s=0.05", "--record-every", "5"]
TUNE = ["tune", "--T", "0.1", "--set", "t_s=0.05", "--steps", "3", "--method", "gradient"]
SPEC = TINY_SPEC  # tests/tiny.py
SWEEP_FLAGS = ["--chunk", "1", "--devices", "1", "--no-progress"]
WORDS = {signal.SIGINT: (130, "interrupted"), signal.SIGTERM: (143, "terminated (SIGTERM)")}


def _env(**extra):
    env = dict(os.environ, **extra)
    env.pop("MPLCONFIGDIR", None)
    return env


def _paused(argv, stage, sig, cwd, timeout=180):
    """Run `ukjax ARGV` until it waits at ``stage``, send ``sig``; (returncode, stdout, stderr)."""
    mark = cwd / f".paused-{stage.replace(':', '-')}-{sig}"
    p = subprocess.Popen(LAUNCH + argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=_env(UKJAX_TEST_PAUSE=stage, UKJAX_TEST_PAUSE_FILE=str(mark)))
    try:
        t0 = time.monotonic()
        while not mark.exists():
            if p.poll() is not None:
                out, err = p.communicate()
                pytest.fail(f"ended ({p.returncode}) before reaching {stage}:\n{err[-3000:]}")
            if time.monotonic() - t0 > timeout:
                pytest.fail(f"never reached {stage}")
            time.sleep(0.02)
        p.send_signal(sig)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    mark.unlink()
    return p.returncode, out, err


def _stopped(rc, err, sig, cmd):
    """The contract of a stopped command; returns its one line."""
    code, words = WORDS[sig]
    lines = err.strip().splitlines()
    assert rc == code and len(lines) == 1 and "Traceback" not in err, (rc, err)
    assert lines[0].startswith(f"ukjax {cmd}: {words}"), lines[0]
    return lines[0]


def _leftovers(folder):
    """ukjax's temporary files, staging folders and lock files anywhere under ``folder``."""
    bad = []
    for root, dirs, names in os.walk(folder):
        for n in dirs + names:
            if files.TEMP_RE.fullmatch(n) or files.STAGING_RE.fullmatch(n) or n == files.LOCK_NAME:
                bad.append(os.path.relpath(os.path.join(root, n), folder))
    return bad


def _contents(folder):
    return {n: (folder / n).read_bytes() for n in sorted(os.listdir(folder)) if (folder / n).is_file()}


# ---------------------------------------------------------------- simulate

@pytest.mark.parametrize("stage,sig", [
    ("start", signal.SIGINT), pytest.param("locked", signal.SIGTERM, marks=pytest.mark.slow),
    ("compute", signal.SIGINT), pytest.param("written:trajectory.npz", signal.SIGTERM, marks=pytest.mark.slow),
    pytest.param("written:voltages.png", signal.SIGINT, marks=pytest.mark.slow),
    ("written:metrics.json", signal.SIGTERM), ("commit", signal.SIGINT),
])
def test_simulate_stopped_anywhere_leaves_nothing(tmp_path, stage, sig):
    rc, out, err = _paused(SIM + ["--out", "run"], stage, sig, tmp_path)
    _stopped(rc, err, sig, "simulate")
    assert out == ""
    assert not (tmp_path / "run").exists()  # created by the run, so gone again: no lock, marker or staging
    assert _leftovers(tmp_path) == []


def test_simulate_stopped_over_its_own_finished_run_keeps_it(tmp_path):
    out = tmp_path / "run"
    assert main(SIM + ["--out", str(out)]) == 0
    before = _contents(out)
    for stage, sig in (("commit", signal.SIGTERM), ("written:metrics.json", signal.SIGINT)):
        rc, _, err = _paused(SIM + ["--out", "run"], stage, sig, tmp_path)
        _stopped(rc, err, sig, "simulate")
        now = _contents(out)
        ours = (files.MARK_NAME, files.LOCK_NAME)  # the marker says a rerun started; the lock names its pid
        assert {k: v for k, v in now.items() if k not in ours} == {k: v for k, v in before.items() if k not in ours}
        assert [n for n in os.listdir(out) if files.TEMP_RE.fullmatch(n) or files.STAGING_RE.fullmatch(n)] == []


def test_a_user_folder_is_left_as_it_was(tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    rc, _, err = _paused(SIM + ["--out", "mine"], "compute", signal.SIGTERM, tmp_path)
    _stopped(rc, err, signal.SIGTERM, "simulate")
    assert os.listdir(mine) == []  # an empty folder of the user's stays, empty


# ---------------------------------------------------------------- sweep

@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("sig_ref")
    (d / "spec.toml").write_text(SPEC)
    assert main(["sweep", str(d / "spec.toml"), "--out", str(d / "out"), *SWEEP_FLAGS]) == 0
    return dict(np.load(d / "out" / "results.npz"))


def _resume_and_compare(line, tmp_path, reference):
    cmd = shlex.split(line.split("resume with: ", 1)[1])
    assert cmd[:2] == ["ukjax", "sweep"] and "--resume" in cmd
    here = os.getcwd()
    os.chdir(tmp_path)  # the command as printed, from where it was run
    try:
        assert main(cmd[1:] + ["--no-progress"]) == 0
    finally:
        os.chdir(here)
    got = dict(np.load(tmp_path / "out" / "results.npz"))
    for k in reference:
        if k != "axes":
            np.testing.assert_array_equal(got[k], reference[k], err_msg=k)
    assert _leftovers(tmp_path / "out") == [files.LOCK_NAME] or _leftovers(tmp_path / "out") == []


@pytest.mark.parametrize("stage,sig", [pytest.param("locked", signal.SIGINT, marks=pytest.mark.slow),
                                       ("compute:1", signal.SIGTERM)])
def test_sweep_stopped_before_any_chunk_keeps_nothing(tmp_path, stage, sig):
    (tmp_path / "spec.toml").write_text(SPEC)
    rc, _, err = _paused(["sweep", "spec.toml", "--out", "out", *SWEEP_FLAGS], stage, sig, tmp_path)
    line = _stopped(rc, err, sig, "sweep")
    assert "nothing kept" in line and "resume" not in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("stage,sig,kept", [
    ("compute:3", signal.SIGINT, 2),
    ("written:chunk_000001.npz", signal.SIGTERM, 1),   # between the chunk's write and its rename
    pytest.param("written:results.npz", signal.SIGINT, 4, marks=pytest.mark.slow),
    pytest.param("written:meta.json", signal.SIGTERM, 4, marks=pytest.mark.slow),
])
def test_sweep_stopped_keeps_finished_chunks_and_resumes_bit_for_bit(tmp_path, reference, stage, sig, kept):
    (tmp_path / "spec.toml").write_text(SPEC)
    rc, _, err = _paused(["sweep", "spec.toml", "--out", "out", *SWEEP_FLAGS], stage, sig, tmp_path)
    line = _stopped(rc, err, sig, "sweep")
    assert f"{kept} finished chunk{'s' if kept > 1 else ''} kept" in line and "resume with: ukjax sweep" in line
    out = tmp_path / "out"
    chunks = sorted(n for n in os.listdir(out / "chunks") if files.CHUNK_RE.fullmatch(n))
    assert chunks == [f"chunk_{i:06d}.npz" for i in range(kept)]
    assert _leftovers(out) == [files.LOCK_NAME]  # the lock file stays with the resumable folder
    for name in ("results.npz", "results.csv", "map.png", "meta.json", "spec.toml"):
        assert not (out / name).exists(), name  # no result of a sweep that did not finish
    _resume_and_compare(line, tmp_path, reference)


# ---------------------------------------------------------------- tune, reproduce, compare

@pytest.mark.parametrize("stage,sig", [pytest.param("locked", signal.SIGTERM, marks=pytest.mark.slow),
                                       ("compute:2", signal.SIGINT),
                                       pytest.param("written:gains.json", signal.SIGTERM, marks=pytest.mark.slow),
                                       ("commit", signal.SIGINT)])
def test_tune_stopped_anywhere_leaves_nothing(tmp_path, stage, sig):
    rc, out, err = _paused(TUNE + ["--out", "tuned"], stage, sig, tmp_path)
    _stopped(rc, err, sig, "tune")
    assert out == "" and not (tmp_path / "tuned").exists()


@pytest.mark.parametrize("stage,sig", [pytest.param("locked", signal.SIGINT, marks=pytest.mark.slow),
                                       ("compute", signal.SIGTERM)])
def test_reproduce_stopped_leaves_nothing(tmp_path, stage, sig):
    rc, _, err = _paused(["reproduce", "--T", "2.5", "--no-progress", "--out", "rep"], stage, sig, tmp_path)
    _stopped(rc, err, sig, "reproduce")
    assert not (tmp_path / "rep").exists()


@pytest.mark.slow
def test_reproduce_stopped_while_writing_leaves_nothing(tmp_path):
    rc, _, err = _paused(["reproduce", "--T", "2.5", "--no-progress", "--out", "rep"], "written:table2.md",
                         signal.SIGTERM, tmp_path, timeout=600)
    _stopped(rc, err, signal.SIGTERM, "reproduce")
    assert not (tmp_path / "rep").exists()


def test_compare_stopped_leaves_nothing_and_its_inputs_alone(tmp_path):
    for name, extra in (("a", []), ("b", ["--controller", "pid"])):
        assert main(SIM + extra + ["--out", str(tmp_path / name)]) == 0
    before = [_contents(tmp_path / n) for n in "ab"]
    for stage, sig in (("written:compare.csv", signal.SIGINT), ("commit", signal.SIGTERM)):
        rc, _, err = _paused(["compare", "a", "b", "--out", "cmp"], stage, sig, tmp_path)
        _stopped(rc, err, sig, "compare")
        assert not (tmp_path / "cmp").exists()
    assert [_contents(tmp_path / n) for n in "ab"] == before


# ---------------------------------------------------------------- at fixed times, whatever is running

def _caught(pid) -> bool:
    """Whether the process catches SIGTERM yet (Linux: /proc/PID/status, SigCgt): the launcher's
    first act. Before it, Python itself is starting up (its site module), where no program can
    catch anything; elsewhere (no /proc) the test just waits a moment."""
    try:
        with open(f"/proc/{pid}/status") as f:
            mask = next(int(line.split()[1], 16) for line in f if line.startswith("SigCgt:"))
    except (OSError, StopIteration):
        time.sleep(0.5)
        return True
    return bool(mask & (1 << (signal.SIGTERM - 1)))


def _timed(argv, delay, sig, cwd):
    """Send ``sig`` ``delay`` seconds after the command took its signals."""
    p = subprocess.Popen(LAUNCH + argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=_env())
    while not _caught(p.pid) and p.poll() is None:
        time.sleep(0.002)
    time.sleep(delay)
    p.send_signal(sig)
    out, err = p.communicate(timeout=120)
    return p.returncode, out, err


def _whole_or_nothing(rc, err, sig, cmd, out_dir, names):
    if rc == 0:  # it finished before the signal: every output is there
        assert err == "", err
        for n in names:
            assert (out_dir / n).is_file(), n
        return "finished"
    _stopped(rc, err, sig, cmd)
    assert not out_dir.exists() or cmd == "sweep"
    return "stopped"


TIMES = [0.0, 0.4, 1.5]  # loading ukjax, importing JAX, compiling or running (a loaded machine: later)


def test_simulate_at_fixed_times(tmp_path):
    """Loading ukjax (where only the launcher can catch a signal), parsing, compiling, running:
    one line and the status at every one of these instants, or a whole run."""
    seen = []
    for i, delay in enumerate(TIMES):
        sig = (signal.SIGINT, signal.SIGTERM)[i % 2]
        out = tmp_path / f"run{i}"
        rc, _, err = _timed(SIM + ["--out", out.name], delay, sig, tmp_path)
        seen.append(_whole_or_nothing(rc, err, sig, "simulate", out, ["metrics.json", "trajectory.npz"]))
        assert _leftovers(tmp_path) == [] or seen[-1] == "finished"
    assert "stopped" in seen


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sweep_and_tune_at_many_times(tmp_path, reference, sig):
    (tmp_path / "spec.toml").write_text(SPEC)
    for i, delay in enumerate([0.0, 0.3, 0.8, 1.5, 2.5, 4.0]):
        d = tmp_path / f"s{i}"
        d.mkdir()
        (d / "spec.toml").write_text(SPEC)
        rc, _, err = _timed(["sweep", "spec.toml", "--out", "out", *SWEEP_FLAGS], delay, sig, d)
        if rc != 0:
            line = _stopped(rc, err, sig, "sweep")
            if "resume with" in line:
                _resume_and_compare(line, d, reference)
            else:
                assert not (d / "out").exists()
        rc, _, err = _timed(TUNE + ["--out", "tuned"], delay, sig, d)
        if rc != 0:
            _stopped(rc, err, sig, "tune")
            assert not (d / "tuned").exists()
        else:
            assert (d / "tuned" / "gains.json").is_file()


def test_deferred_holds_a_signal_until_the_section_ends():
    from ukjax.app import signals
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with signals.handled():
        done = []
        with pytest.raises(KeyboardInterrupt):
            with signals.deferred():
                signal.raise_signal(signal.SIGINT)
                done.append("rest of the section")
        assert done == ["rest of the section"]
        with pytest.raises(signals.Terminated):
            with signals.deferred():
                signal.raise_signal(signal.SIGTERM)
        with signals.deferred(drop=True):
            signal.raise_signal(signal.SIGINT)  # forgotten
    assert {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} == before  # put back
