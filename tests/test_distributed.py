"""Several processes (``--distributed``, issue 11): two local processes on CPU, gloo collectives,
a localhost coordinator on a free port, checked against one process.

Every process is a real ``ukjax`` command line in its own interpreter (jax.distributed can start
once per process). Horizons are tiny (T = 0.2 s): the time goes into starting JAX and compiling.
"""
import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from ukjax import cli
from ukjax.app import sweep as app_sweep

SPEC = """
[sweep]
T = 0.2
[fixed]
t_s = 0.1
k_c = 6.0
[grid]
k_a = {start = 0.5, stop = 8.0, num = 3, scale = "log"}
k_b = [0.01, 1.0]
[random]
n = 2
seed = 3
dm = {uniform = [0.0, 2.0]}
[[heatmap]]
x = "k_a"
y = "k_b"
metric = "e_rms"
"""
TUNE = ["tune", "--controller", "pid", "--robust", "2", "--steps", "2", "--T", "0.2", "--set", "t_s=0.1"]
UKJAX = [sys.executable, "-c", "import sys; from ukjax.cli import main; sys.exit(main())"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env():
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)  # the CLI sets one host device per process from --devices
    env.update(JAX_PLATFORMS="cpu", MPLBACKEND="Agg", PYTHONUNBUFFERED="1")
    return env


def _launch(args, n=2, port=None, cwd=None):
    """Start ``n`` processes of ``ukjax ARGS --devices 1 --distributed ...`` (one device each)."""
    port = port or _free_port()
    return [subprocess.Popen(UKJAX + list(args) + ["--devices", "1", "--distributed", "--coordinator",
                                                   f"127.0.0.1:{port}", "--num-processes", str(n),
                                                   "--process-id", str(i)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=cwd)
            for i in range(n)]


def _wait(procs, timeout=240):
    out = []
    for p in procs:
        try:
            o, e = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise AssertionError("a process hung")
        out.append((p.returncode, o, e))
    return out


def _error_lines(err, cmd):
    return [line for line in err.splitlines() if line.startswith(f"ukjax {cmd}:")]


def _arrays(folder):
    with np.load(os.path.join(folder, "results.npz"), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


#: after its sweep, each process runs a 2-step robust tune (the library's, one compile: the CLI's
#: evaluations before and after add four more, see the slow test below) and process 0 saves it
DRIVER = """
import json, sys
from ukjax import cli
code = cli.main(sys.argv[2:])
if code:
    sys.exit(code)
import jax
from ukjax import tune
from ukjax.params import default_params
from ukjax.sim import Config
assert jax.process_count() == 2 and jax.device_count() == 2
res = tune.tune(*TUNE_ARGS, **TUNE_KW)
if jax.process_index() == 0:
    json.dump({"theta": res.theta.tolist(), "objective": res.history.objective.tolist()}, open(sys.argv[1], "w"))
"""
TUNE_ARGS = """(Config(trajectory="circle", controller="pid", T=0.2, dt=1e-3),
 default_params("circle", t_s=0.1), tune.DEFAULT_TUNED["pid"], 2, 0.05,
 tune.sample_plants(jax.random.PRNGKey(5), default_params("circle", t_s=0.1), 2), "mean")"""
TUNE_KW = "dict(remat_every=20)"  # reverse mode's checkpoints: chunks of 20 steps


def test_two_processes_match_one_sweep_and_robust_tune(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    two = str(tmp_path / "two")
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER.replace("TUNE_ARGS", TUNE_ARGS).replace("TUNE_KW", TUNE_KW))
    port = _free_port()
    procs = [subprocess.Popen([sys.executable, str(driver), str(tmp_path / "tune2.json"), "sweep", str(spec),
                               "--out", two, "--chunk", "2", "--no-progress", "--devices", "1", "--distributed",
                               "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(i)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
             for i in range(2)]
    res = _wait(procs)
    for rc, out, err in res:
        assert rc == 0, err
    assert "12 rollouts" in res[0][1] and "on 2 processes" in res[0][1] and len(res[0][1].splitlines()) == 1
    assert res[1][1] == "" and _error_lines(res[1][2], "sweep") == []  # one voice, and no gloo chatter on stdout
    meta = json.load(open(os.path.join(two, "meta.json")))
    # the work was split, not repeated: 3 chunks of 4 rows, 2 rows on each process's device
    assert meta["processes"] == 2 and meta["n_devices"] == 2 and meta["n_chunks"] == 3
    assert meta["rollouts_per_process"] == [6, 6]
    assert [p["mesh_devices"] for p in meta["per_process"]] == [1, 1]
    # one process (this one: 2 devices, another chunk size): the same bits
    one = app_sweep.run_spec(str(spec), str(tmp_path / "one"), chunk=3, progress=False)
    got = _arrays(two)
    assert sorted(got) == sorted(one.arrays)
    for k, v in one.arrays.items():
        np.testing.assert_array_equal(got[k], v, err_msg=k)
    # chunks do not depend on who computed them: one process resumes the two-process folder
    again = app_sweep.run_spec(str(spec), two, progress=False, resume=True)
    assert again.meta["computed_rollouts"] == 0 and again.meta["processes"] == 1
    np.testing.assert_array_equal(again.arrays["e_rms"], one.arrays["e_rms"])

    # robust tuning: the 2 plants split over the processes, the loss and gradient reduced across them
    import jax
    from ukjax import tune
    from ukjax.params import default_params
    from ukjax.sim import Config
    ref = tune.tune(*eval(TUNE_ARGS), **eval(TUNE_KW))
    two_t = json.load(open(tmp_path / "tune2.json"))
    np.testing.assert_allclose(two_t["theta"], ref.theta, rtol=1e-12, atol=0)
    np.testing.assert_allclose(two_t["objective"], ref.history.objective, rtol=1e-12, atol=0)
    assert len(two_t["objective"]) == 3 and two_t["objective"][-1] < two_t["objective"][0]


@pytest.mark.slow
def test_two_processes_tune_command_matches_one(tmp_path):
    res = _wait(_launch(TUNE + ["--out", str(tmp_path / "t2")]))
    for rc, out, err in res:
        assert rc == 0, err
    assert res[1][1] == "" and "wrote" in res[0][1]
    assert cli.main(TUNE + ["--out", str(tmp_path / "t1")]) == 0
    g1 = json.load(open(tmp_path / "t1" / "gains.json"))["params"]
    g2 = json.load(open(tmp_path / "t2" / "gains.json"))["params"]
    assert sorted(g1) == sorted(g2)
    for k in g1:
        assert g2[k] == pytest.approx(g1[k], rel=1e-12, abs=0), k
    h1 = np.genfromtxt(tmp_path / "t1" / "history.csv", delimiter=",", names=True)
    h2 = np.genfromtxt(tmp_path / "t2" / "history.csv", delimiter=",", names=True)
    np.testing.assert_allclose(h2["objective"], h1["objective"], rtol=1e-12, atol=0)
    run2 = json.load(open(tmp_path / "t2" / "run.json"))
    assert run2["processes"] == {"processes": 2, "devices": 2, "plants_per_process": [1, 1]}


def test_refusal_of_process_0_stops_every_process_with_the_same_line(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("mine")  # a folder holding no ukjax run: process 0 refuses it
    res = _wait(_launch(["sweep", str(spec), "--out", str(out), "--no-progress"]), timeout=120)
    lines = [_error_lines(err, "sweep") for _, _, err in res]
    assert [rc for rc, _, _ in res] == [2, 2]
    assert len(lines[0]) == 1 and lines[0] == lines[1] and "is not empty" in lines[0][0]
    assert sorted(os.listdir(out)) == ["notes.txt"]  # refused: not even a lock file is left
    res = _wait(_launch(TUNE + ["--out", str(out)]), timeout=120)
    lines = [_error_lines(err, "tune") for _, _, err in res]
    assert [rc for rc, _, _ in res] == [2, 2]
    assert len(lines[0]) == 1 and lines[0] == lines[1] and "is not empty" in lines[0][0]
    assert sorted(os.listdir(out)) == ["notes.txt"]  # refused: not even a lock file is left


def test_unreachable_coordinator_is_one_line_within_the_timeout(tmp_path):
    port = _free_port()  # nothing listens there
    t0 = time.perf_counter()
    p = subprocess.run(UKJAX + ["sweep", "fig8_9.toml", "--out", str(tmp_path / "o"), "--distributed",
                                "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", "1",
                                "--init-timeout", "2"], capture_output=True, text=True, env=_env(), timeout=120)
    wall = time.perf_counter() - t0
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("ukjax sweep: error: --distributed: process 1 of 2 could not connect")
    assert f"127.0.0.1:{port} within 2 s (--init-timeout)" in lines[0]
    assert wall < 2 + 30  # the timeout plus starting Python and JAX
    assert not (tmp_path / "o").exists()


def test_launch_flags_need_distributed(tmp_path, capsys):
    assert cli.main(["sweep", "fig8_9.toml", "--out", str(tmp_path / "o"), "--num-processes", "2"]) == 2
    assert "--num-processes needs --distributed" in capsys.readouterr().err
    assert cli.main(["sweep", "fig8_9.toml", "--out", str(tmp_path / "o"), "--distributed",
                     "--coordinator", "nohost"]) == 2
    assert "--coordinator must be HOST:PORT" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def _long_spec(tmp_path, T=2.0, n=40):
    spec = tmp_path / "long.toml"
    spec.write_text(f"[sweep]\nT = {T}\n[fixed]\nt_s = 0.1\n[grid]\n"
                    f"k_a = {{start = 0.5, stop = 8.0, num = {n}, scale = \"log\"}}\n")
    return spec


def _wait_for_start(folder, proc, timeout=240):
    """Until process 0 holds the folder (chunks/state.json): every process has started (JAX's
    preemption service catches SIGTERM from then on) and no chunk has finished compiling."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        if os.path.exists(os.path.join(folder, "chunks", "state.json")):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    raise AssertionError("the sweep did not start")


def _wait_for_chunks(folder, n, proc, timeout=240):
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        d = os.path.join(folder, "chunks")
        if os.path.isdir(d) and len([f for f in os.listdir(d) if f.startswith("chunk_")]) >= n:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("no chunk appeared")


def _resume_command(line):
    cmd = shlex.split(line.split("resume with: ", 1)[1])
    assert cmd[0] == "ukjax" and "--resume" in cmd
    return cmd[1:]


def test_sigterm_keeps_finished_chunks_and_prints_the_resume_command(tmp_path):
    spec = _long_spec(tmp_path, T=10.0, n=100)  # 50 chunks of 2 x 10000 steps: a second or more after the first
    out = str(tmp_path / "o")
    p = subprocess.Popen(UKJAX + ["sweep", str(spec), "--out", out, "--chunk", "1", "--no-progress"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(_env(), XLA_FLAGS=""))
    _wait_for_chunks(out, 1, p)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 143, err
    lines = [line for line in _error_lines(err, "sweep") if "first chunk" not in line]
    assert len(lines) == 1 and lines[0].startswith("ukjax sweep: terminated (SIGTERM); "), err
    kept = sorted(f for f in os.listdir(os.path.join(out, "chunks")) if f.startswith("chunk_"))
    assert f"{len(kept)} finished chunk" in lines[0] and 1 <= len(kept) < 50  # 2 devices: 50 chunks
    assert not os.path.exists(os.path.join(out, "meta.json"))
    cmd = _resume_command(lines[0])
    assert cmd == ["sweep", str(spec), "--out", out, "--resume", "--chunk", "1"]
    assert cli.main(cmd + ["--no-progress"]) == 0
    meta = json.load(open(os.path.join(out, "meta.json")))
    assert meta["resumed_chunks"] == len(kept) and meta["rollouts"] == 100


@pytest.mark.slow
def test_sigterm_to_one_of_two_processes_stops_both_then_one_process_resumes(tmp_path):
    spec = _long_spec(tmp_path)
    out = str(tmp_path / "o")
    procs = _launch(["sweep", str(spec), "--out", out, "--chunk", "1", "--no-progress"])
    _wait_for_start(out, procs[0])  # before the first chunk: a fast machine cannot finish first
    procs[1].send_signal(signal.SIGTERM)  # a scheduler may signal one task first: both stop together
    res = _wait(procs, timeout=120)
    assert [rc for rc, _, _ in res] == [143, 143], res
    chunks = os.path.join(out, "chunks")
    kept = sorted(f for f in os.listdir(chunks) if f.startswith("chunk_")) if os.path.isdir(chunks) else []
    for i, (_, _, err) in enumerate(res):
        (line,) = [x for x in _error_lines(err, "sweep") if "first chunk" not in x]
        if not kept:  # stopped before any chunk finished: the folder it created is gone (issue 35)
            assert "nothing kept" in line and not os.path.exists(out)
            continue
        assert f"{len(kept)} finished chunk" in line and f"--process-id {i}" in line
        assert "--resume" in _resume_command(line)
    # resume with another number of processes (one): the same bits as one uninterrupted process
    res = app_sweep.run_spec(str(spec), out, progress=False, resume=True)
    assert res.meta["resumed_chunks"] == len(kept)
    ref = app_sweep.run_spec(str(spec), str(tmp_path / "ref"), progress=False)
    for k, v in ref.arrays.items():
        np.testing.assert_array_equal(res.arrays[k], v, err_msg=k)


@pytest.mark.slow
def test_a_process_killed_mid_sweep_leaves_the_chunks_and_resume_completes(tmp_path):
    spec = _long_spec(tmp_path, T=20.0, n=200)  # 100 chunks of 2 x 20000 steps: seconds after the first
    out = str(tmp_path / "o")
    procs = _launch(["sweep", str(spec), "--out", out, "--chunk", "1", "--no-progress"])
    _wait_for_chunks(out, 1, procs[0])
    procs[1].kill()
    res = _wait(procs, timeout=200)
    rc, _, err = res[0]
    assert rc == 3, err
    (line,) = [x for x in _error_lines(err, "sweep") if "first chunk" not in x]
    assert "lost contact with another process" in line and "resume with:" in line
    kept = sorted(f for f in os.listdir(os.path.join(out, "chunks")) if f.startswith("chunk_"))
    assert f"{len(kept)} finished chunk" in line and 1 <= len(kept) < 100
    res = app_sweep.run_spec(str(spec), out, progress=False, resume=True)
    assert res.meta["resumed_chunks"] == len(kept) and res.meta["rollouts"] == 200
