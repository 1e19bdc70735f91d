"""The sweep: core (ukjax/sweep.py: spec validation, grids, reductions) and shell (ukjax/app/sweep.py:
files, resume, heatmaps, the command). Any grid point == simulate, resume == an uninterrupted run,
diverged rollouts excluded from reductions and marked, CLI bad input, unused parameters, t_s >= T,
the default dt is simulate's."""
import hashlib
import json
import os

import numpy as np
import pytest

from ukjax import batch, cli, sweep
from ukjax.app import plots
from ukjax.app import sweep as app_sweep
from ukjax.params import default_dt, default_params
from ukjax.sim import METRIC_NAMES, Config, simulate

SPEC = """
[sweep]
trajectory = "circle"
controller = "arc"
T = 0.5
dt = 1e-3
[fixed]
k_c = 6.0
t_s = 0.25
[grid]
k_a = { start = 0.5, stop = 8.0, num = 3, scale = "log" }
k_b = [0.01, 0.1, 1.0]
[random]
n = 2
seed = 3
dm = { uniform = [0.0, 2.0] }
[[heatmap]]
x = "k_a"
y = "k_b"
metric = "alpha_max"
reduce = "max"
"""


def _write(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """One small sweep (3 x 3 grid x 2 samples = 18 rollouts, chunks of 2 x 2 devices)."""
    d = tmp_path_factory.mktemp("sweep")
    path = _write(d, SPEC)
    res = app_sweep.run_spec(path, str(d / "out"), chunk=2, progress=False)
    return path, str(d / "out"), res


# ---------------------------------------------------------------- spec parsing

def test_grid_values():
    spec = sweep.parse_spec({"sweep": {}, "grid": {"k_a": {"start": 0.1, "stop": 10.0, "num": 5, "scale": "log"},
                                                  "lam": {"start": 0.0, "stop": 1.0, "num": 3},
                                                  "eps": [1e-3, 1e-2, 1e-1], "k_b": [1.0, 2.0, 3.0]}})
    np.testing.assert_allclose(spec.grid["k_a"], 10.0 ** np.array([-1, -0.5, 0, 0.5, 1]), rtol=1e-14)
    np.testing.assert_allclose(spec.grid["lam"], [0.0, 0.5, 1.0])
    assert spec.shape == (5, 3, 3, 3) and spec.n == 135
    assert set(spec.log_axes) == {"k_a", "eps"}  # log range and a log-spaced list; not lam, k_b
    one = sweep.parse_spec({"sweep": {}, "grid": {"k_a": {"start": 2.0, "stop": 9.0, "num": 1}}})
    assert one.grid["k_a"].tolist() == [2.0]


def test_rows_follow_the_flattened_grid():
    spec = sweep.parse_spec({"sweep": {}, "grid": {"k_a": [1.0, 2.0], "k_b": [0.1, 0.2, 0.3]},
                            "random": {"n": 2, "seed": 0, "dm": {"normal": [0.5, 0.1]}}})
    rows = sweep.row_values(spec, 0, spec.n)
    dm = np.random.default_rng(0).normal(0.5, 0.1, 2)
    expect = [[a, b, d] for a in (1.0, 2.0) for b in (0.1, 0.2, 0.3) for d in dm]
    np.testing.assert_array_equal(rows, expect)
    np.testing.assert_array_equal(sweep.row_values(spec, 5, 9), np.array(expect)[5:9])


BAD = [
    ("[sweep\n", "not valid TOML"),
    ("[sweep]\n[grid]\nk_a=[1.0]\n[extra]\n", "unknown table"),
    ("[grid]\nk_a=[1.0]\n", "missing \\[sweep\\]"),
    ("[sweep]\nfoo=1\n[grid]\nk_a=[1.0]\n", "unknown key 'foo'"),
    ("[sweep]\ntrajectory='oval'\n[grid]\nk_a=[1.0]\n", "unknown trajectory"),
    ("[sweep]\n[grid]\nk_z=[1.0]\n", "unknown parameter 'k_z'"),
    ("[sweep]\n[fixed]\nk_q=1.0\n[grid]\nk_a=[1.0]\n", "unknown parameter 'k_q'"),
    ("[sweep]\n[grid]\nk_a=[]\n", "empty list"),
    ("[sweep]\n[grid]\nk_a={start=1.0, stop=2.0, num=0}\n", "num must be >= 1"),
    ("[sweep]\n[grid]\nk_a={start=1.0, stop=2.0, num=2.5}\n", "num must be an integer"),
    ("[sweep]\n[grid]\nk_a={start=0.0, stop=2.0, num=3, scale='log'}\n", "log range"),
    ("[sweep]\n[grid]\nk_a={start=1.0, stop=2.0}\n", "needs 'num'"),
    ("[sweep]\n[grid]\nk_a=[1.0, 'x']\n", "must be a number"),
    ("[sweep]\n[grid]\nk_a=[1.0, -2.0]\n", "k_a must be > 0"),
    ("[sweep]\n[fixed]\nk_a=2.0\n[grid]\nk_a=[1.0]\n", "both fixed and gridded"),
    ("[sweep]\n[grid]\n", "at least one parameter"),
    ("[sweep]\n[grid]\nk_a=[1.0]\n[random]\nn=0\ndm={uniform=[0.0, 1.0]}\n", "n must be >= 1"),
    ("[sweep]\n[grid]\nk_a=[1.0]\n[random]\nn=4\nk_a={uniform=[0.0, 1.0]}\n", "both random and gridded"),
    ("[sweep]\n[grid]\nk_a=[1.0]\n[random]\nn=4\ndm={beta=[0.0, 1.0]}\n", "unknown distribution"),
    ("[sweep]\n[grid]\nk_a=[1.0]\n[random]\nn=4\ndm={uniform=[0.0, 100.0]}\n", "dm"),
    ("[sweep]\n[grid]\nk_a=[1.0]\nk_b=[1.0]\n[[heatmap]]\nx='k_a'\ny='k_b'\nmetric='speed'\n", "unknown metric"),
    ("[sweep]\n[grid]\nk_a=[1.0]\nk_b=[1.0]\n[[heatmap]]\nx='k_a'\ny='eps'\nmetric='e_rms'\n", "not a grid axis"),
    ("[sweep]\n[grid]\nk_a=[1.0]\nk_b=[1.0]\n[[heatmap]]\nx='k_a'\ny='k_a'\nmetric='e_rms'\n", "must differ"),
    ("[sweep]\n[grid]\nk_a=[1.0]\nk_b=[1.0]\nk_c=[1.0]\n[[heatmap]]\nx='k_a'\ny='k_b'\nmetric='e_rms'\nat={k_c=2.0}\n",
     "not a value of the grid"),
    ("[sweep]\n[grid]\nk_a=[1.0]\nk_b=[1.0]\n[[heatmap]]\nx='k_a'\ny='k_b'\nmetric='e_rms'\nreduce='median'\n", "reduce"),
]


@pytest.mark.parametrize("text,match", BAD)
def test_bad_specs(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        app_sweep.load_spec(_write(tmp_path, text))


def test_missing_spec_file(tmp_path):
    with pytest.raises(ValueError, match="cannot read spec"):
        app_sweep.load_spec(str(tmp_path / "nope.toml"))


def test_shipped_specs_are_valid():
    sizes = {}
    for name in ("fig8_9.toml", "kc_eps.toml", "grid4d.toml", "mc_plant.toml", "hardware.toml"):
        spec = app_sweep.load_spec(app_sweep.spec_path(name))
        sizes[name] = spec.n
        assert spec.heatmaps, name
    assert sizes["grid4d.toml"] >= 4096
    assert len(app_sweep.load_spec(app_sweep.spec_path("grid4d.toml")).grid) == 4
    assert app_sweep.load_spec(app_sweep.spec_path("mc_plant.toml")).random is not None
    with pytest.raises(ValueError, match="unknown spec"):
        app_sweep.spec_path("no_such_spec.toml")
    hw = app_sweep.load_spec(app_sweep.spec_path("hardware.toml"))
    assert hw.static == ("control_period",) and len(hw.groups) == 3
    assert all(c.delay == 1 and c.voltage_limit and c.sensor_noise for c in hw.groups)


def test_specs_without_hardware_keep_their_config_and_fingerprint():
    """Issue 10 leaves sweeps without hardware settings as they were: the plain Config (no
    actuator or noise stage compiled in) and a fingerprint without the hardware keys."""
    spec = app_sweep.load_spec(app_sweep.spec_path("fig8_9.toml"))
    assert spec.cfg == Config(trajectory="circle", controller="arc", T=spec.cfg.T, dt=spec.cfg.dt)
    assert spec.static == () and spec.groups == (spec.cfg,) and spec.swept == tuple(spec.grid)
    key = {k: v for k, v in spec.resolved.items() if k != "heatmap"}
    key["sweep"] = {k: v for k, v in key["sweep"].items() if k not in sweep.HARDWARE_DEFAULTS
                    and k not in ("voltage_limit", "sensor_noise")}
    key.update(dtype=sweep.dtype_name(), sensitivity=False)
    assert sweep.fingerprint(spec, False) == hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def test_flag_metrics_are_not_heatmap_metrics():
    assert "chattering" not in sweep.FLOAT_METRICS and "diverged" not in sweep.FLOAT_METRICS
    from ukjax.metrics import FLAG_METRICS
    assert set(sweep.FLAGS) == set(FLAG_METRICS) >= {"chattering", "diverged"}
    for m in ("U_peak_ss", "U_cmd_peak", "sat_frac", "U_excess2"):
        assert m in sweep.FLOAT_METRICS and m in sweep.UNITS


def test_grid_axis_of_an_unused_parameter_is_an_error():
    with pytest.raises(ValueError, match=r"\[grid\] Kp: not used by the arc controller"):
        sweep.parse_spec({"sweep": {}, "grid": {"k_a": [1.0, 2.0], "Kp": [10.0, 20.0]}})
    with pytest.raises(ValueError, match=r"\[grid\] k_a: not used by the pid controller"):
        sweep.parse_spec({"sweep": {"controller": "pid"}, "grid": {"k_a": [1.0, 2.0]}})
    assert sweep.parse_spec({"sweep": {"controller": "pid"}, "grid": {"Kp": [10.0, 20.0]}}).warnings == ()


def test_fixed_unused_parameter_is_a_warning(tmp_path, capsys):
    spec = sweep.parse_spec({"sweep": {}, "fixed": {"Kd": 3.0, "k_c": 5.0}, "grid": {"k_a": [1.0]},
                             "random": {"n": 2, "Ki": {"uniform": [1.0, 2.0]}}})
    assert spec.warnings == ("[fixed] Kd is not used by the arc controller (set, but ignored)",
                             "[random] Ki is not used by the arc controller (set, but ignored)")
    text = "[sweep]\nT = 0.2\n[fixed]\nt_s = 0.1\nKp = 1.0\nKi = 2.0\n[grid]\nk_a = [1.0]\n"
    assert cli.main(["sweep", _write(tmp_path, text), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["ukjax sweep: warning: [fixed] Kp, Ki are not used by the arc controller (set, but ignored)"]


@pytest.mark.parametrize("extra,match", [
    ({}, "t_s must be smaller than T, got t_s=2, T=1"),                       # the default t_s
    ({"fixed": {"t_s": 1.0}}, "t_s must be smaller than T"),
    ({"grid": {"k_a": [1.0], "t_s": [0.5, 1.5]}}, "t_s=1.5"),                  # any grid value
    ({"random": {"n": 8, "t_s": {"uniform": [0.2, 1.2]}}}, "t_s must be smaller than T"),
])
def test_settling_time_not_before_T_is_an_error(extra, match):
    data = {"sweep": {"T": 1.0}, "grid": {"k_a": [1.0]}}
    data.update(extra)
    with pytest.raises(ValueError, match=match):
        sweep.parse_spec(data)
    with pytest.raises(ValueError, match="t_s must be smaller"):  # also through an override of T
        sweep.parse_spec({"sweep": {}, "grid": {"k_a": [1.0]}}, T=2.0)


def test_default_dt_is_simulates(tmp_path):
    for traj in ("circle", "square"):
        spec = sweep.parse_spec({"sweep": {"trajectory": traj, "T": 0.5}, "fixed": {"t_s": 0.2},
                                 "grid": {"k_a": [1.0, 2.0]}})
        assert spec.cfg.dt == Config(trajectory=traj).dt == default_dt(traj)
        assert spec.resolved["sweep"]["dt"] == default_dt(traj)
    assert default_dt("square") == 2.5e-4
    # and the numbers are simulate's at its default step (the named defect: the sweep ran at 1e-3)
    text = "[sweep]\ntrajectory = 'square'\nT = 0.3\n[fixed]\nt_s = 0.1\n[grid]\nk_a = [2.0]\n"
    res = app_sweep.run_spec(_write(tmp_path, text), str(tmp_path / "sq"), progress=False)
    m = simulate(Config(trajectory="square", T=0.3), default_params("square", t_s=0.1)).metrics
    for k in METRIC_NAMES:
        assert res.arrays[k][0] == pytest.approx(m[k], rel=1e-12, abs=0), k
    assert res.meta["n_steps"] == 1200


def test_shipped_spec_by_name_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert app_sweep.load_spec("fig8_9.toml").n == 289
    with pytest.raises(ValueError, match="cannot read spec 'nope.toml'"):
        app_sweep.load_spec("nope.toml")


def test_core_is_pure():
    """The core module imports no file, print, progress or plotting machinery, nor the shell."""
    import ast
    tree = ast.parse(open(sweep.__file__, encoding="utf-8").read())
    body = list(tree.body)
    names = set()
    for node in (n for top in body for n in ast.walk(top)):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.add(node.module.split(".")[0])
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("app"):
            names.add("app (shell)")
        elif isinstance(node, ast.Call) and getattr(node.func, "id", None) in ("print", "open"):
            names.add(node.func.id + "()")
    bad = names & {"os", "sys", "pathlib", "tqdm", "matplotlib", "argparse", "shutil", "tempfile", "print()", "open()", "app (shell)"}
    assert not bad, bad


# ---------------------------------------------------------------- results

def test_results_files(done):
    _, out, res = done
    with np.load(os.path.join(out, "results.npz"), allow_pickle=False) as z:
        assert z["axes"].tolist() == ["k_a", "k_b", "sample"]
        np.testing.assert_allclose(z["k_a"], np.geomspace(0.5, 8.0, 3))
        np.testing.assert_array_equal(z["k_b"], [0.01, 0.1, 1.0])
        np.testing.assert_array_equal(z["dm"], np.random.default_rng(3).uniform(0.0, 2.0, 2))
        for k in METRIC_NAMES:
            assert z[k].shape == (3, 3, 2), k
        assert z["diverged"].dtype == bool
    csv = np.genfromtxt(os.path.join(out, "results.csv"), delimiter=",", names=True)
    assert len(csv) == 18
    assert list(csv.dtype.names[:4]) == ["k_a", "k_b", "sample", "dm"]
    # tidy rows: row r is grid point unravel_index(r) of the npz arrays
    i, j, s = np.unravel_index(np.arange(18), (3, 3, 2))
    np.testing.assert_allclose(csv["e_rms"], res.arrays["e_rms"][i, j, s], rtol=1e-9)
    np.testing.assert_allclose(csv["dm"], res.arrays["dm"][s], rtol=1e-9)
    meta = json.load(open(os.path.join(out, "meta.json")))
    for k in ("spec", "versions", "dtype", "devices", "chunk", "wall_s", "rollouts", "rollout_steps_per_s", "n_diverged",
              "n_lost", "n_chattering"):
        assert k in meta, k
    assert meta["n_lost"] == int(res.arrays["lost"].sum()) and meta["dt_check"] == []  # no best cell asked for
    assert meta["rollouts"] == 18 and meta["n_devices"] == 2 and meta["dtype"] == "float64"
    assert meta["chunk"] == 2 and meta["n_chunks"] == 5
    assert os.path.exists(os.path.join(out, "spec.toml"))
    assert open(os.path.join(out, "spec.toml")).read() == SPEC
    assert os.path.exists(os.path.join(out, "heatmap_1_alpha_max_k_b_vs_k_a.png"))


def test_any_grid_point_equals_simulate(done):
    _, _, res = done
    spec = res.spec
    cfg = Config(trajectory="circle", controller="arc", T=0.5, dt=1e-3)
    for (i, j, s) in [(0, 0, 0), (2, 1, 1), (1, 2, 0)]:
        p = default_params("circle", k_c=6.0, t_s=0.25, k_a=spec.grid["k_a"][i], k_b=spec.grid["k_b"][j],
                           dm=res.arrays["dm"][s])
        m = simulate(cfg, p).metrics
        for k in METRIC_NAMES:
            assert res.arrays[k][i, j, s] == pytest.approx(m[k], rel=1e-12, abs=0), (k, i, j, s)


def test_resume_gives_identical_results(done, tmp_path, monkeypatch):
    path, _, full = done
    out = str(tmp_path / "resumed")
    real = batch.run_chunk
    calls = {"n": 0}

    def interrupted(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(batch, "run_chunk", interrupted)
    with pytest.raises(KeyboardInterrupt):
        app_sweep.run_spec(path, out, chunk=2, progress=False)
    kept = sorted(f for f in os.listdir(os.path.join(out, "chunks")) if f.startswith("chunk_"))
    assert kept == ["chunk_000000.npz", "chunk_000001.npz"]  # finished chunks survive Ctrl-C
    assert not os.path.exists(os.path.join(out, "results.npz"))
    monkeypatch.setattr(batch, "run_chunk", real)
    res = app_sweep.run_spec(path, out, chunk=2, progress=False, resume=True)
    assert res.meta["resumed_chunks"] == 2 and res.meta["computed_rollouts"] == 18 - 8
    for k in METRIC_NAMES:
        np.testing.assert_array_equal(res.arrays[k], full.arrays[k], err_msg=k)
    # resuming a finished sweep runs nothing and changes nothing
    again = app_sweep.run_spec(path, out, chunk=2, progress=False, resume=True)
    assert again.meta["computed_rollouts"] == 0
    np.testing.assert_array_equal(again.arrays["e_rms"], full.arrays["e_rms"])


def test_resume_refuses_another_spec(done, tmp_path):
    _, out, _ = done
    other = _write(tmp_path, SPEC.replace("k_c = 6.0", "k_c = 7.0"))
    def stamps():  # the lock file records its holder at every try: not an output
        return {f: os.path.getmtime(os.path.join(out, f)) for f in os.listdir(out)
                if os.path.isfile(os.path.join(out, f)) and f != ".ukjax.lock"}
    before = stamps()
    with pytest.raises(ValueError, match="different spec"):
        app_sweep.run_spec(other, out, chunk=2, progress=False, resume=True)
    after = stamps()
    assert before == after


# ---------------------------------------------------------------- reductions and heatmaps

def _toy_spec():
    return sweep.parse_spec({"sweep": {}, "grid": {"k_a": [1.0, 2.0], "k_b": [0.1, 0.2, 0.3], "k_c": [4.0, 8.0]}})


def test_reduce_map_excludes_diverged():
    spec = _toy_spec()
    rng = np.random.default_rng(1)
    vals = rng.uniform(1, 2, (2, 3, 2))
    div = np.zeros((2, 3, 2), bool)
    div[0, 0, 1] = True            # one of the two k_c values diverged
    div[1, 2, :] = True            # both diverged
    vals[div] = 1e300              # what a frozen, diverged rollout might hold
    arrays = {"e_rms": vals, "diverged": div}
    for red, f in (("mean", np.mean), ("min", np.min), ("max", np.max)):
        out, nd, nt = sweep.reduce_map(spec, arrays, "e_rms", x="k_a", y="k_b", reduce=red)
        assert out.shape == (3, 2)  # (len(y), len(x))
        for i in range(2):
            for j in range(3):
                ok = ~div[i, j]
                expect = f(vals[i, j][ok]) if ok.any() else np.nan
                np.testing.assert_equal(out[j, i], expect)
        assert nd[0, 0] == 1 and nd[2, 1] == 2 and nt.max() == 2
    out, nd, _ = sweep.reduce_map(spec, arrays, "e_rms", x="k_a", y="k_b", at={"k_c": 1})
    np.testing.assert_equal(out[:, 0], [np.nan, vals[0, 1, 1], vals[0, 2, 1]])


def test_heatmap_marks_diverged_cells_and_log_axes():
    spec = sweep.parse_spec({"sweep": {}, "grid": {"k_a": {"start": 0.1, "stop": 10.0, "num": 3, "scale": "log"},
                                                  "k_b": [0.1, 0.2]}})
    vals = np.array([[1.0, 2.0, np.nan], [3.0, 4.0, 5.0]])
    nd = np.array([[0, 0, 1], [0, 1, 0]])
    nt = np.array([[1, 1, 1], [2, 2, 2]])
    fig = plots.sweep_heatmaps([dict(values=vals, n_diverged=nd, n_total=nt, label="e_rms [m]", signed=False)],
                               x=spec.grid["k_a"], y=spec.grid["k_b"], xlabel="k_a [-]", ylabel="k_b [1/s]",
                               xlog=True, ylog=False)
    ax = fig.axes[0]
    assert ax.get_xscale() == "log" and ax.get_yscale() == "linear"
    assert ax.get_xlabel() == "k_a [-]"
    marks = {ln.get_marker(): np.column_stack(ln.get_data()) for ln in ax.lines}
    np.testing.assert_allclose(marks["x"], [[10.0, 0.1]])   # all diverged
    np.testing.assert_allclose(marks["."], [[1.0, 0.2]])    # some diverged
    assert len(fig.axes) == 2  # the colourbar


def test_sweep_with_divergence_and_sensitivity(tmp_path):
    text = """
[sweep]
T = 0.3
max_state = 3.0
[fixed]
t_s = 0.1
[grid]
x0 = [1.05, 5.0]
k_a = [1.0, 2.0]
[[heatmap]]
x = "x0"
y = "k_a"
metric = "e_rms"
"""
    res = app_sweep.run_spec(_write(tmp_path, text), str(tmp_path / "o"), progress=False, sensitivity=True)
    assert res.arrays["diverged"].tolist() == [[False, False], [True, True]]
    assert res.meta["n_diverged"] == 2
    # a diverged run is lost too (metrics.py); meta counts the lost runs beside the diverged
    lost = res.arrays["lost"]
    assert lost.dtype == bool and lost[res.arrays["diverged"]].all() and res.meta["n_lost"] == int(lost.sum())
    for k in METRIC_NAMES:
        assert np.all(np.isfinite(res.arrays[k].astype(float))), k
    assert res.arrays["d_e_rms_d_k_a"].shape == (2, 2)
    names = sorted(os.path.basename(p) for p in res.figures)
    assert names == ["heatmap_1_e_rms_k_a_vs_x0.png", "heatmap_1_e_rms_k_a_vs_x0_d_k_a.png",
                     "heatmap_1_e_rms_k_a_vs_x0_d_x0.png"]
    csv = open(tmp_path / "o" / "results.csv").readline().strip().split(",")
    assert "d_e_rms_d_x0" in csv and "diverged" in csv


# ---------------------------------------------------------------- CLI

def test_cli_sweep_and_bad_input(tmp_path, capsys):
    path = _write(tmp_path, SPEC)
    out = tmp_path / "cli"
    assert cli.main(["sweep", path, "--out", str(out), "--chunk", "4", "--no-progress"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert "18 rollouts" in line and "rollout-steps/s" in line and "s wall" in line
    bad = _write(tmp_path, "[sweep]\n[grid]\nk_a=[]\n", "bad.toml")
    target = tmp_path / "never"
    assert cli.main(["sweep", bad, "--out", str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "empty list" in err[0]
    assert not target.exists()
    for flag, value, words in (("--chunk", "0", "--chunk must be an integer >= 1, got 0"),
                               ("--devices", "9", "--devices must be between 1 and 2")):
        assert cli.main(["sweep", path, "--out", str(target), flag, value]) == 2
        assert words in capsys.readouterr().err
        assert not target.exists()
    # --resume onto a folder of another spec: refused, nothing overwritten
    other = _write(tmp_path, SPEC.replace("seed = 3", "seed = 4"), "other.toml")
    mtime = os.path.getmtime(out / "results.npz")
    assert cli.main(["sweep", other, "--out", str(out), "--resume", "--no-progress"]) == 2
    assert "different spec" in capsys.readouterr().err
    assert os.path.getmtime(out / "results.npz") == mtime


def test_interrupted_sweep_names_what_is_kept_and_the_resume_command(tmp_path, monkeypatch, capsys):
    from ukjax import cli
    spec = tmp_path / "s.toml"
    spec.write_text('[sweep]\nT = 0.3\n[fixed]\nt_s = 0.1\n[grid]\nk_a = [1.0, 2.0]\n')
    out = tmp_path / "o"
    os.makedirs(out / "chunks")
    (out / "chunks" / "chunk_000000.npz").write_bytes(b"")

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(app_sweep, "run_spec", interrupted)
    assert cli.main(["sweep", str(spec), "--out", str(out), "--chunk", "1"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "1 finished chunk kept" in err[0]
    assert f"resume with: ukjax sweep {spec} --out {out} --resume --chunk 1" in err[0], err


def test_a_fresh_run_removes_only_files_of_the_chunks_exact_name(done, tmp_path):
    """Issue 35: a fresh (not resumed) run of the same sweep clears its old chunks by their exact
    name, chunk_NNNNNN.npz; a user's file that only looks alike stays."""
    path, _, full = done
    out = tmp_path / "again"
    app_sweep.run_spec(path, str(out), chunk=2, progress=False)
    chunks = out / "chunks"
    for name in ("chunk_notes.npz", "chunk_000001.npz.bak", "mychunk_000001.npz"):
        (chunks / name).write_text("mine")
    (chunks / "chunk_999999.npz").mkdir()  # a folder of that name is not a chunk file
    res = app_sweep.run_spec(path, str(out), chunk=2, progress=False)
    for name in ("chunk_notes.npz", "chunk_000001.npz.bak", "mychunk_000001.npz"):
        assert (chunks / name).read_text() == "mine", name
    assert (chunks / "chunk_999999.npz").is_dir()
    for k in full.arrays:
        np.testing.assert_array_equal(res.arrays[k], full.arrays[k], err_msg=k)
