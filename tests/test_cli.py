"""End-to-end CLI: outputs of simulate and reproduce, bad input (one line, exit 2, nothing written),
float32 vs float64."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from ukjax.cli import main


def _run_main(argv, capsys):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_simulate_writes_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    code, _, err = _run_main(["simulate", "--T", "1", "--set", "k_c=6", "--set", "t_s=0.5", "--out", str(out)], capsys)
    assert code == 0, err
    m = json.loads((out / "metrics.json").read_text())
    for k in ("e_x_rms", "e_y_rms", "e_rms", "e_ss_rms", "e_max", "U_A_rms", "U_B_rms", "U_C_rms",
              "alpha_max", "diverged", "objective", "config"):
        assert k in m
    assert m["config"]["params"]["k_c"] == 6.0 and m["config"]["T"] == 1.0
    tr = np.load(out / "trajectory.npz", allow_pickle=False)
    assert tr["q"].shape[1] == 3 and tr["t"][0] == 0.0 and abs(tr["t"][-1] - 1.0) < 1e-12
    assert (out / "path.png").stat().st_size > 1000
    assert not [f for f in os.listdir(out) if ".tmp" in f]


def test_gains_file_and_set_order(tmp_path, capsys):
    g = tmp_path / "g.json"
    g.write_text(json.dumps({"controller": "arc", "params": {"k_a": 3.0, "k_b": 0.2}}))
    out = tmp_path / "o"
    code, _, err = _run_main(["simulate", "--T", "0.5", "--gains", str(g), "--set", "k_b=0.3", "--set", "t_s=0.2", "--out", str(out)], capsys)
    assert code == 0, err
    p = json.loads((out / "metrics.json").read_text())["config"]["params"]
    assert p["k_a"] == 3.0 and p["k_b"] == 0.3


BAD = [
    (["--trajectory", "triangle"], "unknown trajectory"),
    (["--controller", "lqr"], "unknown controller"),
    (["--set", "kc=3"], "unknown parameter 'kc'"),
    (["--set", "k_c"], "NAME=VALUE"),
    (["--set", "k_c=abc"], "not a number"),
    (["--set", "eps=0"], "eps must be > 0"),
    (["--set", "k_a=-1"], "k_a must be > 0"),
    (["--set", "k_b=0"], "k_b must be > 0"),
    (["--set", "k_c=0"], "k_c must be > 0"),
    (["--set", "Omega=-1"], "Omega must be > 0"),
    (["--set", "m=0"], "m must be > 0"),
    (["--set", "I=0"], "I must be > 0"),
    (["--set", "L=-0.3"], "L must be > 0"),
    (["--set", "T1=0"], "T1 must be > 0"),
    (["--set", "k_c=nan"], "must be finite"),
    (["--set", "x0=inf"], "must be finite"),
    (["--dt", "0"], "dt must be"),
    (["--dt=-1e-3"], "dt must be"),
    (["--bogus"], "unrecognized arguments"),
    (["--T", "0"], "T must be"),
    (["--T", "nan"], "T must be"),
    (["--T", "0.01", "--dt", "0.01"], "dt must be smaller than T"),
    (["--set", "t_s=0.2"], "t_s must be smaller than T"),
    (["--set", "t_s=5"], "t_s must be smaller than T"),
    # issue 35: nonsense that used to pass
    (["--control-period", "1e9"], "not one control sample"),
    (["--saturation", "smooth"], "needs a voltage limit"),
    (["--dt", "0.0007"], "T must be a whole multiple of dt"),
    (["--control-period", "0.001", "--delay", "1000000000"], "delay must be smaller than the run's 200"),
]


@pytest.mark.parametrize("extra,msg", BAD)
def test_bad_input_one_line_exit_2(tmp_path, capsys, extra, msg):
    out = tmp_path / "never"
    try:
        code, _, err = _run_main(["simulate", "--T", "0.2", "--set", "t_s=0.1"] + extra + ["--out", str(out)], capsys)
    except SystemExit as exc:  # argparse's own errors
        code, err = exc.code, capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and msg in lines[0], err
    assert "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("argv,msg", [
    (["tune", "--seed", "-1"], "--seed must be an integer in 0..2^63-1"),
    (["tune", "--seed", "1180591620717411303424"], "--seed must be an integer in 0..2^63-1"),
    (["sweep", "fig8_9", "--distributed", "--coordinator", "127.0.0.1:1", "--num-processes", "2",
      "--process-id", "0", "--init-timeout", "inf"], "--init-timeout must be a positive number"),
    (["sweep", "fig8_9", "--distributed", "--coordinator", "127.0.0.1:1", "--num-processes", "2",
      "--process-id", "0", "--init-timeout", "1e300"], "--init-timeout must be a positive number"),
])
def test_seeds_and_timeouts_out_of_range_are_one_line(tmp_path, capsys, argv, msg):
    out = tmp_path / "never"
    code, _, err = _run_main(argv + ["--out", str(out)], capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and msg in lines[0] and "Traceback" not in err, err
    assert not out.exists()


def test_misspelled_top_level_key_of_a_gains_file_is_an_error(tmp_path, capsys):
    g = tmp_path / "g.json"
    g.write_text(json.dumps({"controller": "arc", "params": {"k_c": 5.0}, "hardwre": {"control_period": 0.002}}))
    out = tmp_path / "never"
    code, _, err = _run_main(["simulate", "--T", "0.2", "--set", "t_s=0.1", "--gains", str(g), "--out", str(out)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "unknown top-level key 'hardwre'" in err and "hardware" in err
    assert not out.exists()


def test_bad_files(tmp_path, capsys):
    out = tmp_path / "never"
    cases = []
    missing = tmp_path / "missing.json"
    cases.append((["--gains", str(missing)], "cannot read gains file"))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    cases.append((["--gains", str(bad)], "not valid JSON"))
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"k_q": 1}))
    cases.append((["--gains", str(wrong)], "unknown parameter"))
    pid = tmp_path / "pid.json"
    pid.write_text(json.dumps({"controller": "pid", "params": {"Kp": 1.0}}))
    cases.append((["--gains", str(pid), "--controller", "arc"], "is for controller 'pid'"))
    for extra, msg in cases:
        code, _, err = _run_main(["simulate", "--T", "0.2", "--set", "t_s=0.1"] + extra + ["--out", str(out)], capsys)
        assert code == 2 and msg in err and len(err.strip().splitlines()) == 1, err
        assert not out.exists()
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    code, _, err = _run_main(["simulate", "--T", "0.2", "--set", "t_s=0.1", "--out", str(blocker / "sub")], capsys)
    assert code == 2 and "not a writable folder" in err and len(err.strip().splitlines()) == 1


def test_gains_file_names_its_controller(tmp_path, capsys):
    """A PID gains file runs the PID without --controller (the file says which controller)."""
    g = tmp_path / "pid.json"
    g.write_text(json.dumps({"controller": "pid", "params": {"Kp": 100.0}}))
    out = tmp_path / "o"
    code, _, err = _run_main(["simulate", "--T", "0.5", "--set", "t_s=0.2", "--gains", str(g), "--out", str(out)], capsys)
    assert code == 0, err
    cfg = json.loads((out / "metrics.json").read_text())["config"]
    assert cfg["controller"] == "pid" and cfg["params"]["Kp"] == 100.0


def test_unused_parameter_is_one_warning_after_validation(tmp_path, capsys):
    out = tmp_path / "o"
    code, _, err = _run_main(["simulate", "--T", "0.5", "--set", "t_s=0.2", "--controller", "pid",
                              "--set", "k_c=3", "--out", str(out)], capsys)
    assert code == 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "warning" in lines[0] and "k_c" in lines[0] and "pid" in lines[0], err
    # an invalid value is the one line (the error), not a warning followed by it
    code, _, err = _run_main(["simulate", "--T", "0.5", "--controller", "pid", "--set", "k_c=-3",
                              "--out", str(tmp_path / "p")], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "k_c must be > 0" in err, err


def _cli(args, tmp):
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    return subprocess.run([sys.executable, "-m", "ukjax.cli"] + args, capture_output=True, text=True, env=env, cwd=tmp)


@pytest.mark.slow  # moved out of CI for its time (CI neared 15 min); runs with -m slow
def test_x32_agrees_with_x64_within_1_percent(tmp_path):
    """The default case (circle, ARC, T = 20 s) in float32 and float64."""
    r64 = _cli(["simulate", "--out", str(tmp_path / "a"), "--record-every", "1000"], tmp_path)
    r32 = _cli(["simulate", "--x32", "--out", str(tmp_path / "b"), "--record-every", "1000"], tmp_path)
    assert r64.returncode == 0 and r32.returncode == 0, r64.stderr + r32.stderr
    m64 = json.loads((tmp_path / "a" / "metrics.json").read_text())
    m32 = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert m64["config"]["dtype"] == "float64" and m32["config"]["dtype"] == "float32"
    for k in ("e_x_rms", "e_y_rms", "e_rms", "e_ss_rms", "e_max", "U_A_rms", "U_B_rms", "U_C_rms", "alpha_max"):
        assert abs(m32[k] / m64[k] - 1) < 0.01, (k, m32[k], m64[k])


@pytest.mark.slow  # reproduce also runs from the wheel in test_install
def test_reproduce_short(tmp_path, capsys):
    out = tmp_path / "rep"
    code, _, err = _run_main(["reproduce", "--T", "2.5", "--no-sweep", "--out", str(out)], capsys)
    assert code == 0, err
    table = json.loads((out / "table2.json").read_text())
    assert set(table) == {"circle", "square"} and set(table["circle"]) == {"arc", "pid"}
    for f in ("table2.md", "report.md", "fig02.png", "fig05.png", "fig07.png", "fig10.png", "fig13.png"):
        assert (out / f).exists(), f
    assert "ARC (paper)" in (out / "table2.md").read_text()


def test_cache_dir_follows_the_environment(tmp_path):
    from ukjax.cli import cache_dir
    home = os.path.join(os.path.expanduser("~"), ".cache", "ukjax", "xla")
    assert cache_dir({}) == home
    assert cache_dir({"XDG_CACHE_HOME": "/x"}) == os.path.join("/x", "ukjax", "xla")
    assert cache_dir({"UKJAX_CACHE_DIR": str(tmp_path)}) == str(tmp_path)
    for off in ("", "off", "0", "None"):
        assert cache_dir({"UKJAX_CACHE_DIR": off}) is None
    assert cache_dir({"JAX_COMPILATION_CACHE_DIR": "/j", "UKJAX_CACHE_DIR": str(tmp_path)}) is None  # JAX's own


def test_compilation_cache_is_filled_and_changes_no_number(tmp_path):
    """A second identical run loads its programs from the cache (the first compiled them, as a
    run without a cache does); every metric is bit-identical between the two."""
    cache = tmp_path / "cache"
    args = ["simulate", "--T", "0.5", "--set", "t_s=0.25", "--record-every", "100"]
    runs = {}
    for name in ("cold", "warm"):
        env = dict(os.environ, UKJAX_CACHE_DIR=str(cache))
        env.pop("XLA_FLAGS", None)
        r = subprocess.run([sys.executable, "-m", "ukjax.cli"] + args + ["--out", str(tmp_path / name)],
                           capture_output=True, text=True, env=env, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        runs[name] = json.loads((tmp_path / name / "metrics.json").read_text())
        # the whole summary, its last line (J) included: flushed before the fast exit
        assert r.stdout.endswith(f"J           objective {runs[name]['objective']:.4g}\n"), r.stdout[-200:]
        if name == "cold":
            entries = sorted(p.name for p in cache.iterdir())
            assert entries, "the first run left nothing in the cache"
    assert sorted(p.name for p in cache.iterdir()) == entries  # the warm run compiled nothing new
    assert runs["cold"] == runs["warm"]
