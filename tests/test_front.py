"""`ukjax front` (issue 32): the NumPy numerics of a front (non-domination, hypervolume, thinning,
knee) against independent brute-force references; the command at a short horizon: its front
non-dominated in front.csv's nominal columns (checked with NumPy), every point re-simulated by
`simulate --gains` to 1e-9, reproducible with --seed, its summary's hypervolume and marks
recomputed; bad objectives refused in one line with exit 2 before anything is created; `compare`
of an ARC and a PID front folder."""
import csv
import itertools
import json
import os

import numpy as np
import pytest

from ukjax import cli
from ukjax import front as F

#: the short setting of every CLI test: 24 V, Tc 5 ms, delay 1, T = 1 s (the paper's gains chatter there)
HW = ["--T", "1", "--set", "t_s=0.5", "--set", "U_max=24", "--control-period", "0.005", "--delay", "1"]
SMALL = ["--generations", "3", "--population", "8", "--points", "8"]


def _brute_nondominated(v):
    v = np.asarray(v, float)
    return np.array([not any(np.all(v[j] <= v[i]) and np.any(v[j] < v[i]) for j in range(len(v)) if j != i)
                     for i in range(len(v))])


def _brute_hypervolume(v, ref):
    """The union of the boxes [v_i, ref] by cells of the grid of every coordinate (exact)."""
    v = np.asarray(v, float)
    v = v[np.all(v < ref, axis=1)]
    axes = [np.unique(np.concatenate([v[:, m], [ref[m]]])) for m in range(v.shape[1])]
    total = 0.0
    for cell in itertools.product(*[range(len(a) - 1) for a in axes]):
        lo = np.array([axes[m][c] for m, c in enumerate(cell)])
        hi = np.array([axes[m][c + 1] for m, c in enumerate(cell)])
        if np.any(np.all(v <= lo, axis=1)):
            total += float(np.prod(hi - lo))
    return total


def test_nondominated_and_ranks_match_a_brute_force_check():
    rng = np.random.default_rng(0)
    for M in (2, 3):
        v = rng.random((300, M)) ** 2
        v[5] = v[7]  # equal rows do not dominate each other
        v[11, 0] = np.nan  # never non-dominated
        ref = _brute_nondominated(np.nan_to_num(v, nan=np.inf))
        got = F.nondominated(v, chunk=64)
        np.testing.assert_array_equal(got, ref)
        r = F.pareto_ranks(v[np.all(np.isfinite(v), axis=1)])
        w = v[np.all(np.isfinite(v), axis=1)]
        for k in range(1, r.max() + 1):  # layer k is the non-dominated set once layers < k are gone
            np.testing.assert_array_equal(r[r >= k] == k, _brute_nondominated(w[r >= k]))
    assert F.dominates([1, 2], [1, 3]) and not F.dominates([1, 2], [1, 2]) and not F.dominates([0, 3], [1, 2])


def test_hypervolume_exact_in_two_and_three_objectives():
    rng = np.random.default_rng(1)
    # a closed form: one point (1, 2) against (3, 5) covers 2 x 3
    assert F.hypervolume([[1.0, 2.0]], [3.0, 5.0]) == pytest.approx(6.0, rel=1e-15)
    assert F.hypervolume([[1.0, 2.0, 3.0]], [2.0, 4.0, 7.0]) == pytest.approx(8.0, rel=1e-15)
    assert F.hypervolume([[4.0, 1.0]], [3.0, 5.0]) == 0.0  # beyond the reference: nothing
    for M, n in ((2, 40), (3, 12)):
        v = rng.random((n, M))
        ref = np.full(M, 0.95)
        assert F.hypervolume(v, ref) == pytest.approx(_brute_hypervolume(v, ref), rel=1e-12)
        # dominated points add nothing
        nd = F.nondominated(v)
        assert F.hypervolume(v[nd], ref) == pytest.approx(F.hypervolume(v, ref), rel=1e-12)


def test_weights_thin_and_knee():
    for M, K in ((2, 8), (3, 10), (2, 3)):
        w = F.scalarisation_weights(M, K)
        assert w.shape == (K, M) and np.all(w >= 0) and np.allclose(w.sum(axis=1), 1.0)
        assert np.any(np.all(w == np.eye(M)[0], axis=1))  # a run of the first objective alone
        assert len(np.unique(w, axis=0)) == K
    # a front on y = 1/x: thinning keeps both extremes and the number asked for
    x = np.geomspace(1e-3, 1.0, 50)
    v = np.stack([x, 1 / x], axis=1)
    keep = F.thin(v, 8)
    assert len(keep) == 8 and 0 in keep and 49 in keep and np.all(np.diff(v[keep, 0]) > 0)
    # knee: closest to the ideal point in log-unit coordinates, here the middle of a symmetric front
    assert F.knee(v) in (24, 25)
    bent = np.array([[0.0, 1.0], [0.1, 0.1], [1.0, 0.0]]) + 1.0
    assert F.knee(bent) == 1


@pytest.mark.parametrize("spec, words", [
    ("e_ss_rms", "needs 2 or 3 metrics"),
    ("e_ss_rms,U_rms,U_tv,e_max", "needs 2 or 3 metrics"),
    ("e_ss_rms,volts", "unknown metric 'volts'"),
    ("e_ss_rms,chattering", "a flag"),
    ("U_rms,U_rms", "given twice"),
    ("e_ss_rms,", "empty name"),
])
def test_bad_objectives_one_line_exit_2_nothing_created(tmp_path, capsys, spec, words):
    out = tmp_path / "never"
    rc = cli.main(["front", "--objectives", spec, *HW, "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.strip().splitlines()) == 1 and words in err and "--objectives" in err, err
    assert not out.exists()


def test_bad_settings_refused_before_compute(tmp_path, capsys):
    for extra, words in ((["--generations", "0"], "--generations"), (["--points", "1"], "--points"),
                         (["--box", "1"], "--box"), (["--runs", "1"], "--runs"),
                         (["--noise-seeds", "2"], "needs measurement noise")):
        out = tmp_path / "never"
        rc = cli.main(["front", "--objectives", "e_ss_rms,U_rms", *HW, *extra, "--out", str(out)])
        _, err = capsys.readouterr()
        assert rc == 2 and len(err.strip().splitlines()) == 1 and words in err, (extra, err)
        assert not out.exists()


def _rows(d):
    with open(os.path.join(d, "front.csv"), encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _load(d, name):
    with open(os.path.join(d, name), encoding="utf-8") as f:
        return json.load(f)


@pytest.fixture(scope="module")
def arc_front(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("front") / "arc")
    rc = cli.main(["front", "--controller", "arc", "--objectives", "e_ss_rms,U_rms", *HW, *SMALL,
                   "--seed", "3", "--out", out])
    assert rc == 0
    return out


def test_front_is_nondominated_feasible_and_summarised(arc_front):
    rows, s = _rows(arc_front), _load(arc_front, "summary.json")
    objs = ["e_ss_rms", "U_rms"]
    v = np.array([[float(r[o]) for o in objs] for r in rows])
    assert len(rows) == 8 and s["points"] == 8 and [r["point"] for r in rows] == s["ids"]
    assert np.all(_brute_nondominated(v)), v
    assert all(r["rank"] == "1" for r in rows)
    assert all(r["chattering"] == "0" and r["lost"] == "0" and r["diverged"] == "0" for r in rows)
    ref = np.array([s["reference"][o] for o in objs])
    assert s["hypervolume"] == pytest.approx(_brute_hypervolume(v, ref), rel=1e-12)
    assert s["hypervolume"] > 0 and s["knee"] in s["ids"]
    # the marks: the default (= the paper's) gains chatter at 24 V, Tc 5 ms: excluded from the front
    m = s["marks"][0]
    assert m["label"].startswith("default = paper's gains")
    expected = "excluded" if (m["chattering"] or m["lost"]) else (
        "dominated" if any(np.all(f <= [m["values"][o] for o in objs]) and np.any(f < [m["values"][o] for o in objs])
                           for f in v) else "non-dominated")
    assert m["position"] == expected
    run = _load(arc_front, "run.json")
    assert run["command"] == "front" and run["runs"] == 8 and s["search"]["rollouts"] == 8 * 8 * 3
    box = np.exp(3.0)
    start = np.array([run["start"][g] for g in run["gains_searched"]])
    g = np.array([[float(r[n]) for n in run["gains_searched"]] for r in rows])
    assert np.all(g <= start * box * (1 + 1e-12)) and np.all(g >= start / box * (1 - 1e-12))
    assert os.path.getsize(os.path.join(arc_front, "front.png")) > 0


def _simulate_gains_metrics(path):
    """What `ukjax simulate --gains PATH --T 1 --set t_s=0.5` computes, without its figures: the
    same resolution of the file (app.common) and the same Config (report.run_simulate_cmd's)."""
    import dataclasses

    from ukjax.app import common
    from ukjax.app.report import _record_every
    from ukjax.sim import Config, simulate
    ctrl, p = common.resolve_run("simulate", "circle", None, path, ["t_s=0.5"])
    cfg = dataclasses.replace(Config(controller=ctrl, T=1.0), **common.resolve_hardware(path))
    cfg = dataclasses.replace(cfg, record_every=_record_every(None, cfg.n_steps, cfg.steps_per_sample))
    return simulate(cfg, p).metrics


def _check_point(m, r):
    for k in ("objective", "e_ss_rms", "U_rms", "U_tv", "e_max", "e_rms"):
        assert m[k] == pytest.approx(float(r[k]), rel=1e-9, abs=0), (r["point"], k)
    assert m["chattering"] is False and m["lost"] is False


def test_every_point_resimulated_by_simulate_gains(arc_front, tmp_path, capsys):
    """Every point's gains file, resolved and run as `simulate --gains` runs it, gives front.csv's
    nominal metrics to 1e-9; the first and the last point through the CLI itself (figures and
    all: about 4 s each on a shared 2-core machine; every point so: test_..._cli_every_point, slow)."""
    rows = _rows(arc_front)
    for r in rows:
        _check_point(_simulate_gains_metrics(os.path.join(arc_front, "points", r["point"] + ".json")), r)
    for r in (rows[0], rows[-1]):
        sim_out = str(tmp_path / r["point"])
        rc = cli.main(["simulate", "--gains", os.path.join(arc_front, "points", r["point"] + ".json"),
                       "--T", "1", "--set", "t_s=0.5", "--out", sim_out])
        assert rc == 0, capsys.readouterr().err
        _check_point(_load(sim_out, "metrics.json"), r)


@pytest.mark.slow
def test_every_point_resimulated_by_simulate_gains_cli_every_point(arc_front, tmp_path, capsys):
    for r in _rows(arc_front):
        sim_out = str(tmp_path / r["point"])
        rc = cli.main(["simulate", "--gains", os.path.join(arc_front, "points", r["point"] + ".json"),
                       "--T", "1", "--set", "t_s=0.5", "--out", sim_out])
        assert rc == 0, capsys.readouterr().err
        _check_point(_load(sim_out, "metrics.json"), r)


def test_same_seed_same_front_other_seed_other_front(arc_front, tmp_path):
    again = str(tmp_path / "again")
    assert cli.main(["front", "--controller", "arc", "--objectives", "e_ss_rms,U_rms", *HW, *SMALL,
                     "--seed", "3", "--out", again]) == 0
    with open(os.path.join(arc_front, "front.csv")) as a, open(os.path.join(again, "front.csv")) as b:
        assert a.read() == b.read()
    other = str(tmp_path / "other")
    assert cli.main(["front", "--controller", "arc", "--objectives", "e_ss_rms,U_rms", *HW, *SMALL,
                     "--seed", "4", "--out", other]) == 0
    assert _rows(other) != _rows(arc_front)
    # a rerun of the same run into its folder keeps one points/ of this run
    assert cli.main(["front", "--controller", "arc", "--objectives", "e_ss_rms,U_rms", *HW, *SMALL,
                     "--seed", "3", "--out", again]) == 0
    assert sorted(os.listdir(os.path.join(again, "points"))) == [f"p{i:02d}.json" for i in range(8)]


@pytest.mark.slow  # moved out of CI for its time (CI neared 15 min); runs with -m slow
def test_three_objectives_and_compare_of_arc_and_pid_fronts(arc_front, tmp_path, capsys):
    pid = str(tmp_path / "pid")
    assert cli.main(["front", "--controller", "pid", "--objectives", "e_ss_rms,U_rms", *HW, *SMALL,
                     "--anti-windup", "freeze", "--out", pid]) == 0
    assert np.all(_brute_nondominated([[float(r["e_ss_rms"]), float(r["U_rms"])] for r in _rows(pid)]))
    cmp_out = str(tmp_path / "cmp")
    capsys.readouterr()
    assert cli.main(["compare", arc_front, pid, "--labels", "ARC,PID", "--out", cmp_out]) == 0
    with open(os.path.join(cmp_out, "compare.csv")) as f:
        rows = list(csv.DictReader(f))
    assert {r["run"] for r in rows} == {"ARC", "PID"} and len(rows) == len(_rows(arc_front)) + len(_rows(pid))
    md = open(os.path.join(cmp_out, "compare.md")).read()
    assert "| ARC | arc |" in md and "| PID | pid |" in md
    assert os.path.getsize(os.path.join(cmp_out, "compare.png")) > 0
    # three objectives: non-dominated in all three nominal columns
    three = str(tmp_path / "three")
    assert cli.main(["front", "--objectives", "e_ss_rms,U_rms,U_tv", *HW, "--generations", "2",
                     "--population", "4", "--points", "8", "--out", three]) == 0
    v = np.array([[float(r[o]) for o in ("e_ss_rms", "U_rms", "U_tv")] for r in _rows(three)])
    assert len(v) >= 2 and np.all(_brute_nondominated(v))
    s = _load(three, "summary.json")
    ref = np.array([s["reference"][o] for o in ("e_ss_rms", "U_rms", "U_tv")])
    assert s["hypervolume"] == pytest.approx(_brute_hypervolume(v, ref), rel=1e-12)
    # a front and a simulate folder are not compared
    rc = cli.main(["compare", arc_front, three, "--out", str(tmp_path / "mixed")])
    assert rc == 2 and "same objectives" in capsys.readouterr().err


def test_robust_front_has_mean_columns_and_nominal_ranks(tmp_path):
    """--robust 2 --noise-seeds 2 (with noise): the runs minimise the mean over 2 plants x 2 seeds;
    front.csv keeps the nominal run's values under the metrics' names, the means in mean_*
    columns (the mean_* pair non-dominated among the points: the front is chosen by them), and
    rank is each point's Pareto rank in the nominal columns (recomputed here with NumPy)."""
    out = str(tmp_path / "robust")
    assert cli.main(["front", "--objectives", "e_ss_rms,U_rms", *HW, "--set", "noise_q=1e-4", "--robust", "2",
                     "--noise-seeds", "2", "--generations", "2", "--population", "4", "--points", "6",
                     "--out", out]) == 0
    rows = _rows(out)
    assert rows and {"mean_e_ss_rms", "mean_U_rms", "mean_chattering", "mean_lost"} <= set(rows[0])
    mean = np.array([[float(r["mean_e_ss_rms"]), float(r["mean_U_rms"])] for r in rows])
    assert np.all(_brute_nondominated(mean))
    nominal = np.array([[float(r["e_ss_rms"]), float(r["U_rms"])] for r in rows])
    np.testing.assert_array_equal([int(r["rank"]) for r in rows], F.pareto_ranks(nominal))
    s = _load(out, "summary.json")
    assert s["search"]["rollouts_per_candidate"] == 4 and s["search"]["rollouts"] == 8 * 4 * 2 * 4


def test_overwrite_replaces_the_point_files_and_keeps_foreign_ones(arc_front, tmp_path):
    """--overwrite of a front folder by another run: the old points/pNN.json are gone, the new
    ones there, and a file the user put in points/ stays."""
    import shutil
    out = str(tmp_path / "copy")
    shutil.copytree(arc_front, out)
    note = os.path.join(out, "points", "notes.txt")
    with open(note, "w") as f:
        f.write("mine")
    args = ["front", "--objectives", "e_ss_rms,U_rms", *HW, "--generations", "2", "--population", "4",
            "--points", "3", "--seed", "9", "--out", out]
    assert cli.main(args) == 2  # another run's folder: refused without --overwrite
    assert cli.main(args + ["--overwrite"]) == 0
    ids = [r["point"] for r in _rows(out)]
    assert sorted(os.listdir(os.path.join(out, "points"))) == sorted([i + ".json" for i in ids] + ["notes.txt"])
    assert open(note).read() == "mine"
    for i in ids:
        assert _load(os.path.join(out, "points"), i + ".json")["params"]


def test_an_oversized_batch_is_refused_before_compute(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("UKJAX_MEMORY_BYTES", "1e8")
    out = tmp_path / "never"
    rc = cli.main(["front", "--objectives", "e_ss_rms,U_rms", *HW, "--robust", "100000", "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "of memory" in err, err
    assert not out.exists()


def test_the_shipped_tune_result_of_the_same_setting_is_marked_by_default():
    """Without --tuned, the shipped `ukjax tune` result tuned for the same trajectory, controller,
    hardware, limit and noise is the one marked; another setting has none."""
    from ukjax.app import front as A
    from ukjax.app.common import resolve_hardware, resolve_run
    noisy = ["U_max=24", "noise_q=1e-4", "noise_v=1e-3"]
    for ctrl, tc, aw, sets, want in (("arc", 0.005, None, noisy, "circle_arc_24V_tc5ms"),
                                     ("pid", 0.001, "freeze", noisy, "circle_pid_24V_tc1ms"),
                                     ("pid", 0.001, None, noisy, None),        # the shipped PID froze
                                     ("arc", 0.002, None, noisy, None),        # no 2 ms file
                                     ("arc", 0.005, None, ["U_max=24"], None)):  # no noise
        c, base = resolve_run("front", "circle", ctrl, None, sets)
        hw = resolve_hardware(None, control_period=tc, delay=1, anti_windup=aw)
        assert A._shipped_tuned("circle", c, hw, base) == want, (ctrl, tc, aw, sets)
