"""app/aside.py: figure jobs in a second process (ukjax reproduce draws its rollout figures there)."""
import os
import time

import pytest

from ukjax.app import aside, report
from ukjax.params import default_params
from ukjax.sim import Config, simulate


# jobs: module-level, so that the spawned worker can import them
def _append(path, i):
    with open(path, "a", encoding="utf-8") as f:
        f.write(f"{os.getpid()} {i}\n")


def _fail(message):
    raise ValueError(message)


def _sleep(seconds):
    time.sleep(seconds)


def _die_in_worker(parent, path):
    if os.getpid() != parent:
        os._exit(3)  # the worker process dies (as if killed): the Drawer draws the job itself
    _append(path, "here")


def _lines(path):
    return [line.split() for line in open(path, encoding="utf-8").read().splitlines()]


def test_jobs_run_in_one_other_process_in_order_and_are_done_on_exit(tmp_path):
    path = tmp_path / "log"
    with aside.Drawer() as d:
        assert not d.in_process
        for i in range(5):
            d.submit(_append, str(path), i)
    rows = _lines(path)
    assert [r[1] for r in rows] == ["0", "1", "2", "3", "4"]
    pids = {r[0] for r in rows}
    assert len(pids) == 1 and pids != {str(os.getpid())}


def test_wait_finishes_the_jobs_so_far(tmp_path):
    path = tmp_path / "log"
    with aside.Drawer() as d:
        d.submit(_append, str(path), 0)
        d.wait()
        assert [r[1] for r in _lines(path)] == ["0"]
        d.submit(_append, str(path), 1)
    assert [r[1] for r in _lines(path)] == ["0", "1"]


def test_a_jobs_own_error_is_raised():
    with pytest.raises(ValueError, match="no such figure"):
        with aside.Drawer() as d:
            d.submit(_fail, "no such figure")


def test_an_error_in_the_block_stops_the_worker_without_waiting(tmp_path):
    path = tmp_path / "log"
    t0 = time.perf_counter()
    with pytest.raises(RuntimeError, match="stop"):
        with aside.Drawer() as d:
            d.submit(_append, str(path), 0)
            d.wait()
            d.submit(_sleep, 60)
            d.submit(_append, str(path), 1)  # cancelled: never runs
            raise RuntimeError("stop")
    assert time.perf_counter() - t0 < 30
    worker = int(_lines(path)[0][0])
    with pytest.raises(ProcessLookupError):  # ended and reaped
        os.kill(worker, 0)
    assert [r[1] for r in _lines(path)] == ["0"]


def test_a_dead_worker_s_job_is_done_here(tmp_path):
    path = tmp_path / "log"
    with aside.Drawer() as d:
        d.submit(_die_in_worker, os.getpid(), str(path))
    assert _lines(path) == [[str(os.getpid()), "here"]]


def test_inline_runs_each_job_when_submitted(tmp_path):
    path = tmp_path / "log"
    with aside.Drawer(inline=True) as d:
        assert d.in_process
        d.submit(_append, str(path), 0)
        assert _lines(path) == [[str(os.getpid()), "0"]]


def test_rollout_figures_drawn_aside_are_the_same_files(tmp_path):
    """What reproduce's worker writes is what drawing them here writes: the same bytes."""
    cfg = Config(T=1.0, record_every=10)
    p = default_params("circle", t_s=0.5)
    records = {"arc": simulate(cfg, p).record, "pid": simulate(Config(controller="pid", T=1.0, record_every=10), p).record}
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir()
    there.mkdir()
    numbers = report.FIG_NUMBERS["circle"]
    report.write_rollout_figures(str(here), records, cfg, numbers=numbers)
    with aside.Drawer() as d:
        d.submit(report.draw_rollout_figures, str(there), records, cfg.trajectory_name, 1.0, "", numbers)
    names = sorted(os.listdir(here))
    assert names == sorted(os.listdir(there)) and len(names) == len(numbers)
    for n in names:
        assert (here / n).read_bytes() == (there / n).read_bytes(), n


class _Main:
    def __init__(self, file=None, spec=None):
        if file is not None:
            self.__file__ = file
        self.__spec__ = spec


def test_safe_main_only_for_mains_a_worker_may_import():
    import types
    assert aside.safe_main(_Main("/venv/bin/ukjax")) and aside.safe_main(_Main("C:/venv/Scripts/ukjax.exe"))
    assert aside.safe_main(_Main("/venv/bin/pytest")) and aside.safe_main(_Main())  # python -c
    assert aside.safe_main(_Main(spec=types.SimpleNamespace(name="pytest.__main__")))
    assert not aside.safe_main(_Main("/home/me/my_study.py"))  # a user's script: run inline
    assert not aside.safe_main(_Main(spec=types.SimpleNamespace(name="my_study")))
    assert aside.safe_main()  # this test run's own (pytest, or an xdist worker)


def test_a_job_that_cannot_be_sent_is_done_here(tmp_path):
    path = tmp_path / "log"
    with aside.Drawer() as d:
        d.submit(_append, str(path), 0)
        d.submit(lambda: _append(str(path), "lambda"))  # a lambda does not pickle
    rows = _lines(path)
    assert [r[1] for r in rows] == ["0", "lambda"]
    assert rows[0][0] != str(os.getpid()) and rows[1][0] == str(os.getpid())
