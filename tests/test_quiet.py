"""Issue 35, item 8: a normal run says nothing on stderr. simulate, sweep, tune, bounds and
compare, each a short normal run of the `ukjax` command as its own process (so that what JAX,
XLA, matplotlib or a progress bar might print is seen too), with stderr a pipe, not a
terminal: stderr is empty and stdout holds the summary."""
import os
import subprocess
import sys

import pytest
from tiny import TINY_SPEC

LAUNCH = [sys.executable, "-m", "_ukjax_launch"]
SPEC = TINY_SPEC  # tests/tiny.py
RUNS = {
    "simulate": ["simulate", "--T", "0.1", "--set", "t_s=0.05", "--out", "sim"],
    "sweep": ["sweep", "spec.toml", "--chunk", "1", "--devices", "1", "--out", "sw"],
    "tune": ["tune", "--T", "0.1", "--set", "t_s=0.05", "--steps", "3", "--out", "tu"],
    "bounds": ["bounds"],
    "compare": ["compare", "sim", "pid", "--out", "cmp"],
}


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("quiet")
    (d / "spec.toml").write_text(SPEC)
    return d


def _run(argv, cwd):
    env = dict(os.environ)
    env.pop("MPLCONFIGDIR", None)
    return subprocess.run(LAUNCH + argv, cwd=cwd, capture_output=True, text=True, timeout=300, env=env)


@pytest.mark.parametrize("cmd", list(RUNS))
def test_a_normal_run_prints_nothing_on_stderr(work, cmd):
    if cmd == "compare":
        for name in ("sim", "pid"):
            if not (work / name / "metrics.json").exists():
                extra = ["--controller", "pid"] if name == "pid" else []
                assert _run(["simulate", "--T", "0.1", "--set", "t_s=0.05", *extra, "--out", name], work).returncode == 0
    r = _run(RUNS[cmd], work)
    assert r.returncode == 0, r.stderr
    assert r.stderr == "", r.stderr
    assert r.stdout.strip(), "no summary"
