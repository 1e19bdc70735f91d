"""Issue 28 in the sweep: a best cell is never chattering, lost or diverged (hatched with the
mask instead), the best cell re-run at dt/2 (meta.json, the title when it moved more than 1%),
the lost and chattering counts, the new metrics U_tv and U_rms as heatmap metrics with units."""
import json
import os

import jax
import numpy as np
import pytest

from ukjax import cli, sim, sweep
from ukjax.app import plots
from ukjax.app import sweep as app_sweep
from ukjax.params import default_params

GRID = {"k_a": [1.0, 2.0, 4.0, 8.0], "k_b": [0.1, 0.2, 0.3], "k_c": [4.0, 8.0]}


def _write(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def _spec(**heat):
    h = dict(x="k_a", y="k_b", metric="e_ss_rms", **heat)
    return sweep.parse_spec({"sweep": {}, "grid": GRID, "heatmap": [h],
                             "random": {"n": 3, "seed": 0, "dm": {"uniform": [0.0, 0.5]}}})


def _arrays(spec, seed=2):
    rng = np.random.default_rng(seed)
    shape = spec.shape  # (k_a, k_b, k_c, sample)
    return {"e_ss_rms": 10.0 ** rng.uniform(-6, -4, shape), "U_peak": rng.uniform(10, 40, shape),
            "diverged": np.zeros(shape, bool), "chattering": np.zeros(shape, bool), "lost": np.zeros(shape, bool)}


def _mean_map(arr, name, k_c=None):
    """(len(k_b), len(k_a)) mean over k_c (or at index k_c) and the samples, by hand."""
    v = arr[name] if k_c is None else arr[name][:, :, k_c:k_c + 1]
    return v.mean(axis=(2, 3)).T


# ---------------------------------------------------------------- the best cell avoids flagged cells

def test_the_star_skips_chattering_and_lost_cells_and_keeps_their_values():
    spec = _spec(best="min", mask="U_peak > 1000")  # a mask that hides nothing
    arr = _arrays(spec)
    e = _mean_map(arr, "e_ss_rms")
    order = np.argsort(e, axis=None)
    first, second, third = (np.unravel_index(k, e.shape) for k in order[:3])
    # (row, column) = (k_b, k_a): one rollout of the best cell chatters, one of the second is lost
    arr["chattering"][first[1], first[0], 1, 2] = True
    arr["lost"][second[1], second[0], 0, 0] = True
    (p,) = sweep.heatmap_panels(spec, arr, spec.heatmaps[0], ["e_ss_rms"])
    assert p["best"] == third
    flagged = np.zeros(e.shape, bool)
    flagged[first] = flagged[second] = True
    np.testing.assert_array_equal(p["flagged"], flagged)
    np.testing.assert_array_equal(p["masked"], flagged)
    np.testing.assert_allclose(p["values"], e, rtol=1e-12)  # flagged cells keep their values
    assert p["mask"] == "U_peak > 1000 V; chattering or lost"
    assert sweep.mask_map(spec, arr, spec.heatmaps[0]).sum() == 0  # the user's mask alone hides none
    # the drawing hatches exactly the flagged cells and names them in the legend
    fig = plots.sweep_heatmaps([p], **sweep.heatmap_axes(spec, "k_a", "k_b"), title="t")
    hatched = [r for r in fig.axes[0].patches if r.get_hatch()]
    assert len(hatched) == 2
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "masked: U_peak > 1000 V; chattering or lost" in legend
    plots.close(fig)


def test_flags_follow_the_at_slice_and_partial_divergence():
    spec = _spec(best="max", at={"k_c": 8.0})
    arr = _arrays(spec)
    e = _mean_map(arr, "e_ss_rms", k_c=1)
    i, j = np.unravel_index(np.argmax(e), e.shape)
    arr["lost"][j, i, 0, :] = True    # lost at k_c = 4: outside the panel's slice
    (p,) = sweep.heatmap_panels(spec, arr, spec.heatmaps[0], ["e_ss_rms"])
    assert p["best"] == (i, j) and p["masked"] is None and not p["flagged"].any()
    arr["diverged"][j, i, 1, 0] = True  # one rollout of the slice diverged: flagged, not best
    arr["lost"][j, i, 1, 0] = True      # (sim.py marks a diverged rollout lost)
    (p,) = sweep.heatmap_panels(spec, arr, spec.heatmaps[0], ["e_ss_rms"])
    assert p["flagged"][i, j] and p["flagged"].sum() == 1 and p["best"] != (i, j)
    assert p["mask"] == "diverged" and p["n_diverged"][i, j] == 1
    arr["diverged"][j, i, 1, :] = True  # all of it: no value, its own mark, not hatched
    (p,) = sweep.heatmap_panels(spec, arr, spec.heatmaps[0], ["e_ss_rms"])
    assert np.isnan(p["values"][i, j]) and not p["flagged"].any() and p["masked"] is None


def test_cell_rows_and_cell_value_are_the_maps():
    spec = _spec(reduce="max")
    arr = _arrays(spec)
    arr["diverged"][1, 2, 0, 1] = True
    for h in (dict(x="k_a", y="k_b", reduce="max", at={}), dict(x="k_c", y="k_a", reduce="mean", at={"k_b": 1}),
              dict(x="k_b", y="k_c", reduce="min", at={})):
        vals, _, ntot = sweep.reduce_map(spec, arr, "e_ss_rms", h["x"], h["y"], h["reduce"], h["at"])
        for i in range(vals.shape[0]):
            for j in range(vals.shape[1]):
                rows = sweep.cell_rows(spec, h, (i, j))
                assert rows.size == ntot[i, j] and len(set(rows.tolist())) == rows.size
                idx = np.unravel_index(rows, spec.shape)
                ax = list(spec.axes)
                assert (idx[ax.index(h["y"])] == i).all() and (idx[ax.index(h["x"])] == j).all()
                for a, k in h["at"].items():
                    assert (idx[ax.index(a)] == k).all()
                v = sweep.cell_value(arr["e_ss_rms"].reshape(-1)[rows], arr["diverged"].reshape(-1)[rows],
                                     h["reduce"])
                assert v == pytest.approx(vals[i, j], rel=1e-13)


# ---------------------------------------------------------------- the dt/2 check: records and titles

def test_dt_check_record_and_title_text():
    spec = _spec(best="min")
    arr = _arrays(spec)
    (plan,) = sweep.dt_check_plan(spec, arr)
    h = spec.heatmaps[0]
    (p,) = sweep.heatmap_panels(spec, arr, h, ["e_ss_rms"])
    assert tuple(plan["index"]) == p["best"] and plan["value_dt"] == pytest.approx(p["values"][p["best"]])
    i, j = p["best"]
    assert plan["cell"] == {"k_a": GRID["k_a"][j], "k_b": GRID["k_b"][i]} and plan["n_rollouts"] == 6
    assert json.loads(json.dumps(plan)) == plan  # JSON-able (meta.json, shared between processes)
    rows = np.asarray(plan["rows"])
    base = arr["e_ss_rms"].reshape(-1)[rows]
    for factor, moved in ((1.032, True), (0.995, False), (1.0, False)):
        out = {"e_ss_rms": base * factor, "diverged": np.zeros(rows.size, bool), "lost": np.zeros(rows.size, bool)}
        rec = sweep.dt_check_record(plan, out, dt_half=5e-4)
        assert "rows" not in rec and rec["dt_half"] == 5e-4 and rec["n_lost"] == 0
        assert rec["value_dt2"] == pytest.approx(plan["value_dt"] * factor, rel=1e-12)
        assert rec["rel_change"] == pytest.approx(abs(factor - 1), abs=1e-12) and rec["moved"] is moved
        (q,) = sweep.heatmap_panels(spec, arr, h, ["e_ss_rms"], check=rec)
        line = f"best cell: e_ss_rms moves {abs(factor - 1) * 100:.1f}% at dt/2"
        assert (line in q["title"]) is moved and (("dt/2" in q["title"]) is moved)
    # a record of another cell (e.g. stale) changes no title; nor does one for a diverged re-run
    assert "dt/2" not in sweep.heatmap_panels(spec, arr, h, ["e_ss_rms"], check=dict(rec, index=[9, 9],
                                                                                      moved=True))[0]["title"]
    gone = sweep.dt_check_record(plan, dict(out, diverged=np.ones(rows.size, bool)))
    assert gone["value_dt2"] is None and gone["rel_change"] is None and gone["moved"] is True
    assert "no value at dt/2" in sweep.dt_check_text(gone)
    skipped = sweep.dt_check_record(plan, skipped="dt/2 is not a valid step: ...")
    assert skipped["skipped"].startswith("dt/2") and sweep.dt_check_text(skipped) is None


def test_half_step_keeps_a_control_period_whole():
    cfg = sim.Config(T=1.0, dt=1e-3, control_period=0.005, voltage_limit=True)
    half = sweep.half_step(cfg)
    assert half.n_steps == 2 * cfg.n_steps and half.steps_per_sample == 2 * cfg.steps_per_sample == 10
    assert half.step == cfg.step / 2 and half.control_period == cfg.control_period
    with pytest.raises(ValueError, match="whole multiple of dt"):  # a dt that does not divide T is refused
        sim.Config(T=1.0, dt=0.3)


def test_new_metrics_are_heatmap_metrics_with_units():
    for m, unit in (("U_tv", "V/s"), ("U_rms", "V")):
        assert m in sweep.FLOAT_METRICS and sweep.UNITS[m] == unit and m in sweep.METRIC_TEXT
    spec = _spec(mask="U_tv > 500")
    assert sweep.mask_text(spec.heatmaps[0]) == "U_tv > 500 V/s"
    assert {"lost", "hardware", "chattering", "diverged"} <= set(sweep.FLAGS)
    assert "lost" not in sweep.FLOAT_METRICS


# ---------------------------------------------------------------- end to end

LOST = """
[sweep]
controller = "arc"
T = 1.0
dt = 1e-3
control_period = 0.005
[fixed]
t_s = 0.5
[grid]
U_max = [1.0, 24.0]
eps = [0.05, 0.1]
[[heatmap]]
x = "U_max"
y = "eps"
metric = "U_rms"
best = "min"
[[heatmap]]
x = "U_max"
y = "eps"
metric = "e_ss_rms"
best = "min"
mask = "U_peak > 30"
"""


def test_sweep_star_avoids_lost_cells_counts_them_and_checks_dt_half(tmp_path, capsys):
    """At 1 V the robot cannot follow the circle: those runs are lost and have the lowest
    voltages, so without the flags the U_rms star would sit on them."""
    out = tmp_path / "o"
    assert cli.main(["sweep", _write(tmp_path, LOST), "--out", str(out), "--no-progress"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    arrays, meta = app_sweep.read_results(str(out))
    for f in ("lost", "chattering", "hardware", "settled", "diverged"):
        assert arrays[f].dtype == bool, f
    n_lost = int(arrays["lost"].sum())
    assert n_lost > 0 and meta["n_lost"] == n_lost and meta["n_chattering"] == int(arrays["chattering"].sum())
    assert f"{n_lost} lost" in line and arrays["hardware"].all()
    assert ("chattering" in line) is (meta["n_chattering"] > 0)
    spec = app_sweep.load_spec(_write(tmp_path, LOST))
    assert arrays["lost"][0].all() and not arrays["lost"][1].any()  # U_max = 1 V: lost
    records = {r["heatmap"]: r for r in meta["dt_check"]}
    assert len(records) == 2
    for h in spec.heatmaps:
        (p,) = sweep.heatmap_panels(spec, arrays, h, [h["metric"]])
        naive = sweep.best_cell(p["values"], sweep.mask_map(spec, arrays, h), "min")
        bad = arrays["lost"] | arrays["chattering"] | arrays["diverged"]  # (U_max, eps)
        if h["metric"] == "U_rms":
            assert bad.T[naive]  # the test means something: the lowest U_rms is a lost cell
        assert p["best"] is not None and not bad.T[p["best"]]
        assert "lost" in p["mask"] and (p["mask"].startswith("U_peak > 30 V; ") is bool(h["mask"]))
        rec = records[h["name"]]
        i, j = p["best"]
        assert tuple(rec["index"]) == (i, j) and rec["cell"] == {"U_max": spec.grid["U_max"][j],
                                                                 "eps": spec.grid["eps"][i]}
        assert rec["value_dt"] == pytest.approx(p["values"][i, j], rel=1e-12)
        # the dt/2 value is a rollout at half the step, as simulate computes it
        cfg = sim.Config(controller="arc", T=1.0, dt=5e-4, control_period=0.005)
        m = sim.simulate(cfg, default_params("circle", t_s=0.5, U_max=spec.grid["U_max"][j],
                                             eps=spec.grid["eps"][i])).metrics
        assert rec["dt"] == 1e-3 and rec["dt_half"] == 5e-4 and rec["n_rollouts"] == 1
        assert rec["value_dt2"] == pytest.approx(m[h["metric"]], rel=1e-9)
        rel = abs(m[h["metric"]] - rec["value_dt"]) / abs(rec["value_dt"])
        assert rec["rel_change"] == pytest.approx(rel, rel=1e-6, abs=1e-12)
        assert rec["moved"] is (rel > 0.01)


COARSE = """
[sweep]
T = 1.0
dt = 0.05
[fixed]
t_s = 0.5
[grid]
k_a = [1.0, 2.0]
k_b = [0.05, 0.1]
[[heatmap]]
x = "k_a"
y = "k_b"
metric = "U_rms"
best = "min"
"""


def test_a_coarse_step_moves_the_best_cell_and_the_title_says_so(tmp_path, monkeypatch):
    drawn = []
    real = plots.sweep_heatmaps

    def spy(panels, **kw):
        drawn.append(panels)
        return real(panels, **kw)

    monkeypatch.setattr(plots, "sweep_heatmaps", spy)
    res = app_sweep.run_spec(_write(tmp_path, COARSE), str(tmp_path / "o"), progress=False)
    (rec,) = res.meta["dt_check"]
    (p,) = drawn[0]
    i, j = p["best"]
    k_a, k_b = res.spec.grid["k_a"][j], res.spec.grid["k_b"][i]
    at = [sim.simulate(sim.Config(T=1.0, dt=dt), default_params("circle", t_s=0.5, k_a=k_a, k_b=k_b)).metrics["U_rms"]
          for dt in (0.05, 0.025)]
    rel = abs(at[1] - at[0]) / at[0]
    assert rel > 0.01  # 20 RK4 steps: the step shows in the voltages
    assert rec["value_dt"] == pytest.approx(at[0], rel=1e-9) and rec["value_dt2"] == pytest.approx(at[1], rel=1e-9)
    assert rec["moved"] is True and rec["rel_change"] == pytest.approx(rel, rel=1e-6)
    assert f"best cell: U_rms moves {100 * rec['rel_change']:.1f}% at dt/2" in p["title"]
    on_disk = json.load(open(tmp_path / "o" / "meta.json"))
    assert on_disk["dt_check"] == res.meta["dt_check"] and on_disk["n_lost"] == 0
    assert os.path.exists(tmp_path / "o" / "heatmap_1_U_rms_k_b_vs_k_a.png")


def test_a_refused_half_step_is_recorded_not_fatal(tmp_path, monkeypatch):
    def refuse(cfg):
        raise ValueError("control_period must be a whole multiple of the step")

    monkeypatch.setattr(sweep, "half_step", refuse)
    res = app_sweep.run_spec(_write(tmp_path, COARSE), str(tmp_path / "o"), progress=False)
    (rec,) = res.meta["dt_check"]
    assert rec["skipped"].startswith("dt/2 is not a valid step: control_period") and "value_dt2" not in rec
    assert rec["value_dt"] is not None and os.path.exists(tmp_path / "o" / "meta.json")


NOISY = """
[sweep]
T = 0.5
dt = 1e-3
control_period = 0.005
[fixed]
t_s = 0.25
U_max = 24.0
eps = 0.05
noise_q = 1e-3
noise_v = 1e-2
[grid]
k_a = [1.0, 2.0]
k_b = [0.05, 0.1]
k_c = [6.0, 8.0]
[[heatmap]]
x = "k_b"
y = "k_c"
metric = "e_ss_rms"
best = "min"
"""


def test_dt_half_rerun_keeps_each_rollouts_noise(tmp_path):
    """The best cell's rollouts (k_a reduced: rows 4 apart) keep their global indices, which key
    their measurement noise: the dt/2 value is that of the same noise."""
    res = app_sweep.run_spec(_write(tmp_path, NOISY), str(tmp_path / "o"), progress=False)
    (rec,) = res.meta["dt_check"]
    spec = res.spec
    h = spec.heatmaps[0]
    rows = sweep.cell_rows(spec, h, tuple(rec["index"]))
    assert rows.size == 2 and rows[1] - rows[0] == 4
    cfg = sim.Config(T=0.5, dt=5e-4, control_period=0.005, voltage_limit=True, sensor_noise=True)
    one = jax.jit(lambda p, index: sim.rollout(cfg, p, index)[0]["e_ss_rms"])
    vals = sweep.values_at(spec, rows)
    got = []
    for r, v in zip(rows, vals):
        p = default_params("circle", **spec.fixed, **dict(zip(spec.swept, map(float, v))))
        got.append(float(one(p, int(r))))
    assert rec["value_dt2"] == pytest.approx(np.mean(got), rel=1e-9)
    # another index (other noise) gives another value: the check above can tell them apart
    p = default_params("circle", **spec.fixed, **dict(zip(spec.swept, map(float, vals[0]))))
    assert abs(float(one(p, int(rows[0]) + 1)) - got[0]) > 1e-9 * got[0]
