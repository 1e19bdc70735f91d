"""The shell of simulate, reproduce and bounds (ukjax/app/report.py, bounds.py, files.py):
file modes under the user's umask, atomic writes, flag resolution, bad input before any file."""
import json
import os
import stat

import numpy as np
import pytest

from ukjax import bounds as core_bounds
from ukjax import default_params
from ukjax.app import bounds as app_bounds
from ukjax.app import files, report


@pytest.fixture
def umask():
    """Set the process umask for one test and restore it after."""
    old = os.umask(0o022)
    os.umask(old)
    yield lambda mask: os.umask(mask)
    os.umask(old)


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def _write_all(d):
    """One file from each atomic writer; returns their paths."""
    import matplotlib.pyplot as plt
    paths = [os.path.join(d, n) for n in ("a.txt", "b.json", "c.npz", "d.png")]
    files.write_text(paths[0], "x\n")
    files.write_json(paths[1], {"k": 1.0, "nan": float("nan")})
    files.write_npz(paths[2], t=np.arange(3.0))
    fig = plt.figure()
    files.save_figure(fig, paths[3])
    return paths


@pytest.mark.parametrize("mask,mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_files_follow_the_umask(tmp_path, umask, mask, mode):
    umask(mask)
    paths = _write_all(str(tmp_path))
    for p in paths:
        assert _mode(p) == mode, (p, oct(_mode(p)))
    assert sorted(os.listdir(tmp_path)) == ["a.txt", "b.json", "c.npz", "d.png"]  # no temp files
    assert json.loads((tmp_path / "b.json").read_text()) == {"k": 1.0, "nan": None}
    assert np.load(tmp_path / "c.npz")["t"].tolist() == [0.0, 1.0, 2.0]


def test_rewrite_takes_the_umask_and_replaces_atomically(tmp_path, umask):
    path = str(tmp_path / "r.txt")
    umask(0o077)
    files.write_text(path, "old")
    umask(0o022)
    with pytest.raises(RuntimeError):
        with files.atomic_path(path) as tmp:
            with open(tmp, "w") as f:
                f.write("half")
            raise RuntimeError("crash while writing")
    assert open(path).read() == "old" and os.listdir(tmp_path) == ["r.txt"]
    files.write_text(path, "new")
    assert open(path).read() == "new" and _mode(path) == 0o644


# --- bounds ---

def test_bounds_run_prints_the_core_json(capsys):
    p = default_params("circle", t_s=1.0)
    assert app_bounds.run(T=1.5, set=["t_s=1"], check=True, as_json=True) == 0
    out = json.loads(capsys.readouterr().out)
    ref = json.loads(json.dumps(core_bounds.compute_bounds(p, "circle", T=1.5, check=True)))
    assert out == ref
    th = out["theorem_1"]
    for key in ("kappa_1", "kappa_2", "kappa_3", "R", "d_r", "xi_1", "xi_2", "T_d_bar_r", "d_bar", "r"):
        assert isinstance(th[key], float), key
    assert out["dt"] == 1e-3
    assert out["assumption_3"]["rho_c"] == pytest.approx(60 / 60.5 - 1, abs=1e-12)
    assert out["assumption_4"]["empirical"] is True
    assert th["d_bar"] == pytest.approx(2 * th["R"])
    assert out["check"]["ub_holds"]


def test_bounds_note_names_the_flag_in_the_shell_only():
    core = {"theorem_1": {"T_note": "the default d_bar = 2 R is not above underline-d: x"}}
    assert app_bounds._for_the_command_line(core)["theorem_1"]["T_note"].endswith("; pass --d-bar")
    assert app_bounds._for_the_command_line({"theorem_1": None}) == {"theorem_1": None}


@pytest.mark.parametrize("kw,words", [
    (dict(set=["bogus=1"]), "unknown parameter"),
    (dict(set=["k_a=-1"]), "k_a must be > 0"),
    (dict(d_bar=1e-6), "underline-d"),
    (dict(d_bar=-1.0), "positive"),
    (dict(T=2.0), "t_s must be smaller than T"),
    (dict(dt=0.0), "dt must be"),
])
def test_bounds_bad_input(capsys, kw, words):
    with pytest.raises(ValueError, match=words):
        app_bounds.run(**{"T": 2.5, **kw})
    assert capsys.readouterr().out == ""


def test_bounds_refuses_a_pid_gains_file(tmp_path):
    g = tmp_path / "pid.json"
    g.write_text(json.dumps({"controller": "pid", "params": {"Kp": 1.0}}))
    with pytest.raises(ValueError, match="is for controller 'pid'"):
        app_bounds.run(T=2.5, gains=str(g))


def test_report_markdown_has_the_numbers():
    p = default_params("circle", t_s=1.0)
    md = app_bounds.report_markdown(p, "circle", T=1.5, dt=1e-3)
    b = core_bounds.compute_bounds(p, "circle", T=1.5, dt=1e-3, check=True)
    assert md.startswith("## Theorem 1")
    assert f"{b['assumption_3']['rho_c']:.4g}" in md and f"{b['theorem_1']['d_r']:.4g}" in md
    assert "empirical" in md


# --- simulate ---

def test_simulate_writes_readable_outputs(tmp_path, capsys, umask):
    umask(0o022)
    out = tmp_path / "run"
    assert report.run_simulate_cmd(str(out), T=1.0, set=["k_c=6", "t_s=0.5"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    m = json.loads((out / "metrics.json").read_text())
    # grouped, with units: every metric once, its value as in metrics.json
    groups = {ln.split()[0]: ln for ln in lines}
    assert list(groups)[:2] == ["tracking", "voltages"] and f"objective {m['objective']:.4g}" in groups["J"]
    assert f"e_x_rms {m['e_x_rms']:.4g} m" in groups["tracking"] and f"U_A_rms {m['U_A_rms']:.4g} V" in groups["voltages"]
    assert f"U_tv {m['U_tv']:.4g} V/s" in groups["voltages"] and f"diverged {m['diverged']}" in groups["flags"]
    shown = [w for ln in lines for w in ln.split()]
    assert sorted(k for k in m if k != "config") == sorted(w for w in shown if w in m)
    assert m["config"]["controller"] == "arc" and m["config"]["params"]["k_c"] == 6.0
    assert m["config"]["dt"] == 1e-3 and "objective" in m
    for f in os.listdir(out):
        assert _mode(out / f) == 0o644, f
        assert ".tmp" not in f
    assert (out / "path.png").exists() and (out / "trajectory.npz").exists()


def test_simulate_takes_the_gains_files_controller(tmp_path, capsys):
    g = tmp_path / "pid.json"
    g.write_text(json.dumps({"controller": "pid", "params": {"Kp": 100.0}}))
    out = tmp_path / "o"
    assert report.run_simulate_cmd(str(out), T=1.0, gains=str(g), set=["t_s=0.5"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["config"]["controller"] == "pid" and m["config"]["params"]["Kp"] == 100.0
    with pytest.raises(ValueError, match="is for controller 'pid'"):
        report.run_simulate_cmd(str(tmp_path / "never"), controller="arc", T=1.0, gains=str(g))
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("kw,words", [
    (dict(T=2.0), "t_s must be smaller than T"),
    (dict(T=1.0, controller="lqr"), "unknown controller"),
    (dict(T=1.0, gamma="eq99"), "unknown gamma"),
    (dict(T=1.0, set=["k_c=0"]), "k_c must be > 0"),
])
def test_simulate_bad_input_writes_nothing(tmp_path, capsys, kw, words):
    out = tmp_path / "never"
    with pytest.raises(ValueError, match=words):
        report.run_simulate_cmd(str(out), **kw)
    assert not out.exists() and capsys.readouterr().out == ""


def test_simulate_warns_about_an_unused_gain(tmp_path, capsys):
    assert report.run_simulate_cmd(str(tmp_path / "o"), controller="pid", T=1.0, set=["k_c=3", "t_s=0.5"]) == 0
    err = capsys.readouterr().err
    assert "ukjax simulate: warning: k_c is not used by the pid controller" in err


# --- reproduce ---

def test_reproduce_checks_t_s_before_compute(tmp_path, capsys):
    out = tmp_path / "never"
    with pytest.raises(ValueError, match="t_s must be smaller than T"):
        report.run_reproduce_cmd(str(out), T=1.5)
    assert not out.exists()


def test_reproduce_configs_resolve_dt_in_one_place():
    from ukjax.params import default_dt
    runs = report.reproduce_configs(T=2.5)
    assert {k: cfg.dt for k, (cfg, _) in runs.items()} == {
        (tr, c): default_dt(tr) for tr in ("circle", "square") for c in ("arc", "pid")}
    assert runs["square", "arc"][0].record_every == 40 and runs["circle", "pid"][0].record_every == 10


@pytest.mark.slow
def test_reproduce_short(tmp_path, capsys, umask):
    umask(0o022)
    out = tmp_path / "rep"
    assert report.run_reproduce_cmd(str(out), T=2.5, no_sweep=True) == 0
    assert capsys.readouterr().out.strip() == f"wrote {os.path.join(str(out), 'report.md')}"
    table = json.loads((out / "table2.json").read_text())
    assert set(table) == {"circle", "square"} and set(table["circle"]) == {"arc", "pid"}
    for f in ("table2.md", "report.md", "fig02.png", "fig05.png", "fig07.png", "fig10.png", "fig13.png"):
        assert _mode(out / f) == 0o644, f
    assert "## Theorem 1, computed" in (out / "report.md").read_text()
