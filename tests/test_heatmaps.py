"""[[heatmap]] mask / best / mark (issue 13): parsing, the masked cells and the best cell against a
reduction done here by hand with NumPy, the drawing (hatches, star, ring, units, colour scale,
ticks), the log-or-linear choice of listed axes, and a bad key as one line with exit 2."""
import numpy as np
import pytest

from ukjax import cli, sweep
from ukjax.app import plots

GRID = {"k_a": [1.0, 2.0, 4.0, 8.0], "k_b": [0.1, 0.2, 0.3]}


def _spec(**heat):
    h = dict(x="k_a", y="k_b", metric="e_ss_rms", **heat)
    return sweep.parse_spec({"sweep": {}, "grid": GRID, "heatmap": [h],
                             "random": {"n": 3, "seed": 0, "dm": {"uniform": [0.0, 0.5]}}})


def _arrays(spec, seed=1):
    """Synthetic results shaped like the grid (4 x 3 x 3 samples), some rollouts diverged."""
    rng = np.random.default_rng(seed)
    shape = spec.shape
    arr = {"e_ss_rms": 10.0 ** rng.uniform(-6, -4, shape), "U_peak": rng.uniform(10, 40, shape),
           "diverged": np.zeros(shape, bool)}
    arr["diverged"][0, 0, :] = True   # a cell with every rollout diverged
    arr["diverged"][1, 2, 0] = True   # one with some
    arr["e_ss_rms"][arr["diverged"]] = 1e300
    return arr


def _flagged_by_hand(arr):
    """(len(k_b), len(k_a)): cells with some (not all) rollouts diverged, chattering or lost."""
    bad = arr["diverged"] | arr.get("chattering", False) | arr.get("lost", False)
    return (bad.any(axis=-1) & ~arr["diverged"].all(axis=-1)).T


def _by_hand(arr, name, reduce):
    """(len(k_b), len(k_a)) map of ``name``: reduce over the samples that did not diverge."""
    v = np.where(arr["diverged"], np.nan, arr[name])
    f = {"mean": np.nanmean, "min": np.nanmin, "max": np.nanmax}[reduce]
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):  # the all-diverged cell
        return f(v, axis=-1).T


@pytest.mark.parametrize("reduce", ["mean", "max"])
@pytest.mark.parametrize("op,how", [(">", "min"), ("<=", "max")])
def test_mask_and_best_follow_the_reduction(reduce, op, how):
    arr = _arrays(_spec())
    U = _by_hand(arr, "U_peak", reduce)
    e = _by_hand(arr, "e_ss_rms", reduce)
    thr = round(float(np.nanmedian(U)), 3)  # some cells on each side
    spec = _spec(mask=f"U_peak {op} {thr}", best=how, reduce=reduce)
    h = spec.heatmaps[0]
    assert h["mask"] == ("U_peak", op, thr) and h["best"] == how
    expect = (U > thr if op == ">" else U <= thr) | np.isnan(U)
    assert 2 < expect.sum() < expect.size - 2
    got = sweep.mask_map(spec, arr, h)
    np.testing.assert_array_equal(got, expect)
    assert got[0, 0]  # no value: masked
    (p,) = sweep.heatmap_panels(spec, arr, h, ["e_ss_rms"])
    np.testing.assert_allclose(p["values"], e, rtol=1e-12)
    flagged = _flagged_by_hand(arr)  # the cell with one of its three rollouts diverged
    assert flagged.sum() == 1 and flagged[2, 1]
    np.testing.assert_array_equal(p["masked"], expect | flagged)
    left = np.where(expect | flagged, np.nan, e)
    k = np.nanargmin(left) if how == "min" else np.nanargmax(left)
    assert p["best"] == np.unravel_index(k, e.shape)
    assert p["mask"] == f"U_peak {op} {thr:g} V; diverged" and p["log_colour"] is True and p["unit"] == "m"


def test_best_without_mask_and_nothing_left():
    spec = _spec(best="max")
    arr = _arrays(spec)
    (p,) = sweep.heatmap_panels(spec, arr, spec.heatmaps[0], ["e_ss_rms"])
    e = _by_hand(arr, "e_ss_rms", "mean")
    flagged = _flagged_by_hand(arr)  # no mask: the flagged cells alone are hatched
    np.testing.assert_array_equal(p["masked"], flagged)
    assert p["mask"] == "diverged" and p["values"][2, 1] == pytest.approx(e[2, 1])  # value kept
    assert p["best"] == np.unravel_index(np.nanargmax(np.where(flagged, np.nan, e)), e.shape)
    clean = dict(arr, diverged=np.zeros(spec.shape, bool))  # nothing flagged: no hatching at all
    (p,) = sweep.heatmap_panels(spec, clean, spec.heatmaps[0], ["e_ss_rms"])
    assert p["masked"] is None and p["mask"] is None and not p["flagged"].any()
    spec = _spec(mask="U_peak > 0", best="min")  # masks every cell
    (p,) = sweep.heatmap_panels(spec, arr, spec.heatmaps[0], ["e_ss_rms"])
    assert p["masked"].all() and p["best"] is None
    # a sensitivity panel gets the hatches but no best cell
    arr["d_e_ss_rms_d_k_a"] = np.ones(spec.shape)
    q = sweep.heatmap_panels(spec, arr, spec.heatmaps[0], ["e_ss_rms", "d_e_ss_rms_d_k_a"])[1]
    assert q["masked"].all() and q["best"] is None


@pytest.mark.parametrize("heat,words", [
    (dict(mask="U_peak >> 24"), 'mask must be "METRIC OP NUMBER"'),
    (dict(mask="U_peak > 24 V"), 'mask must be "METRIC OP NUMBER"'),
    (dict(mask="U_peak == 24"), 'mask must be "METRIC OP NUMBER"'),
    (dict(mask=24), 'mask must be "METRIC OP NUMBER"'),
    (dict(mask="volts > 24"), "mask: unknown metric 'volts'"),
    (dict(mask="diverged > 0"), "mask: unknown metric 'diverged'"),
    (dict(best="smallest"), 'best must be "min" or "max"'),
    (dict(mark={"k_a": 2.0}), "mark needs 'k_b'"),
    (dict(mark={"k_a": 2.0, "k_b": 0.1, "k_c": 1.0}), "mark.k_c: not the heatmap's x (k_a), y (k_b) or label"),
    (dict(mark={"k_a": 20.0, "k_b": 0.1}), "mark.k_a = 20 is outside the grid (1 to 8)"),
    (dict(mark={"k_a": 2.0, "k_b": "x"}), "mark.k_b must be a number"),
    (dict(mark={"k_a": 2.0, "k_b": 0.1, "label": ""}), "mark.label must be a non-empty string"),
    (dict(mark=[2.0, 0.1]), "mark must be a table"),
])
def test_bad_keys_are_one_line(heat, words):
    with pytest.raises(ValueError) as err:
        _spec(**heat)
    msg = str(err.value)
    assert words in msg and "\n" not in msg and msg.startswith("[[heatmap]] 1:"), msg


def test_bad_mask_on_the_command_line_exits_2(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('[sweep]\nT = 0.2\n[fixed]\nt_s = 0.1\n[grid]\nk_a = [1.0, 2.0]\nk_b = [0.1, 0.2]\n'
                    '[[heatmap]]\nx = "k_a"\ny = "k_b"\nmetric = "e_rms"\nmask = "U_peak => 24"\n')
    out = tmp_path / "never"
    assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'mask must be "METRIC OP NUMBER"' in err[0], err
    assert not out.exists()


def test_mark_default_label_and_resolved_spec():
    spec = _spec(mark={"k_a": 2.0, "k_b": 0.1})
    assert spec.heatmaps[0]["mark"] == {"x": 2.0, "y": 0.1, "label": "k_a = 2, k_b = 0.1"}
    assert spec.resolved["heatmap"][0]["mark"]["label"] == "k_a = 2, k_b = 0.1"


def test_drawing_hatches_star_ring_units_and_colour_scale():
    spec = _spec(mask="U_peak > 25", best="min", mark={"k_a": 2.0, "k_b": 0.2, "label": "paper"})
    arr = _arrays(spec)
    h = spec.heatmaps[0]
    (p,) = sweep.heatmap_panels(spec, arr, h, ["e_ss_rms"])
    fig = plots.sweep_heatmaps([p], **sweep.heatmap_axes(spec, "k_a", "k_b"), title="t")
    ax, cax = fig.axes
    hatched = [r for r in ax.patches if r.get_hatch()]
    allbad = p["n_diverged"] == p["n_total"]
    assert len(hatched) == int((p["masked"] & ~allbad).sum())
    xs = sorted((round(r.get_x(), 9), round(r.get_y(), 9)) for r in hatched)
    assert len(set(xs)) == len(xs)
    lines = {ln.get_marker(): np.column_stack(ln.get_data()) for ln in ax.lines}
    i, j = p["best"]
    np.testing.assert_allclose(lines["*"], [[GRID["k_a"][j], GRID["k_b"][i]]])
    np.testing.assert_allclose(lines["o"], [[2.0, 0.2]])
    # e_ss_rms of 1e-6..1e-4 m reads in um; the colour scale is log (a tracking error)
    assert cax.get_ylabel() == r"e_ss_rms [$\mu$m]"
    mesh = ax.collections[0]
    assert type(mesh.norm).__name__ == "LogNorm"
    fin = p["values"][np.isfinite(p["values"])]
    assert mesh.norm.vmin == pytest.approx(fin.min() * 1e6) and mesh.norm.vmax == pytest.approx(fin.max() * 1e6)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "masked: U_peak > 25 V; diverged" in legend and "paper" in legend and "all rollouts diverged" in legend
    assert "e_ss_rms" in ax.get_title() and "min" in ax.get_title()
    plots.close(fig)


def test_short_ranges_stay_readable():
    """A short log axis is labelled at its grid values (no run-together minor labels); a
    tracking error spanning 2% is still drawn log (the same scale as everywhere), in mm."""
    x = np.geomspace(2.0, 6.0, 5)
    y = np.array([0.1, 0.2])
    v = np.linspace(5.57e-3, 5.69e-3, 10).reshape(2, 5)
    p = dict(values=v, n_diverged=np.zeros((2, 5)), n_total=np.ones((2, 5)), label="e_rms [m]", signed=False,
             name="e_rms", unit="m", log_colour=True)
    fig = plots.sweep_heatmaps([p], x=x, y=y, xlabel="k_a [-]", ylabel="k_b [1/s]", xlog=True)
    fig.canvas.draw()
    ax, cax = fig.axes
    shown = [t.get_text() for t in ax.get_xticklabels(minor=False) if t.get_text()]
    assert shown == [f"{t:.4g}" for t in x]
    assert not [t.get_text() for t in ax.get_xticklabels(minor=True) if t.get_text()]
    # full colour over a 2% spread says so on the colour bar
    assert cax.get_ylabel() == "e_rms [mm]\n(spread only 2.1% of the max)"
    assert type(ax.collections[0].norm).__name__ == "LogNorm"
    labels = [t.get_text() for t in cax.get_yticklabels() if t.get_text()]
    assert len(labels) >= 2 and all(5.5 <= float(s) <= 5.7 for s in labels), labels
    plots.close(fig)


def test_three_panels_wrap_into_two_columns():
    p = dict(values=np.ones((2, 2)), n_diverged=np.zeros((2, 2)), n_total=np.ones((2, 2)), label="U_peak [V]",
             signed=False)
    fig = plots.sweep_heatmaps([p, p, p], x=[1.0, 2.0], y=[1.0, 2.0], xlabel="a", ylabel="b", title="Fig. 9")
    w, h = fig.get_size_inches()
    assert 0.8 < w / h < 1.6  # not a 3.6:1 strip
    assert sum(a.get_visible() for a in fig.axes) == 6  # three maps and their colourbars
    plots.close(fig)


@pytest.mark.parametrize("vals,log", [
    ([0.001, 0.002, 0.005], True), ([1.0, 2.0, 4.0], True), ([0.01, 0.05, 0.1, 0.5, 1.0], True),
    ([1e-3, 1e-2, 1e-1], True), ([1.0, 10.0], True), ([1.0, 5.0], False), ([1.0, 2.0, 3.0], False),
    ([12.0, 18.0, 24.0, 36.0, 48.0], False), ([0.0, 1.0, 10.0], False), ([-1.0, 1.0, 10.0], False),
    ([1.0, 1.1, 100.0], False),
])
def test_listed_axis_is_log_only_when_positive_and_geometric(vals, log):
    assert sweep._looks_log(vals) is log


def test_shipped_specs_mark_the_papers_point_on_the_grid():
    from ukjax.app.sweep import load_spec, spec_path
    spec = load_spec(spec_path("fig8_9.toml"))
    for h in spec.heatmaps:  # Figs. 8-9: every map rings k_a = 2, k_b = 0.1, a grid point
        assert (h["mark"]["x"], h["mark"]["y"]) == (2.0, 0.1)
        assert np.isclose(spec.grid["k_a"], 2.0).any() and np.isclose(spec.grid["k_b"], 0.1).any()
    assert {h["metric"]: h["best"] for h in spec.heatmaps} == {"alpha_max": None, "e_rms": "min",
                                                               "e_ss_rms": "min", "e_max": "min"}
    hw = load_spec(spec_path("hardware.toml"))
    assert hw.heatmaps[0]["mask"] == ("U_peak", ">", 24.0) and hw.heatmaps[0]["best"] == "min"


def test_log_colour_bars_label_both_ends_and_wide_spreads_carry_no_note():
    """A log bar whose first 1-2-5 tick is far above its minimum gets the minimum as a label
    (grid4d's bars started unlabelled); a spread of more than 5% gets no note."""
    lo, hi = 2.1e-6, 117e-6
    ticks = plots._log_ticks(lo, hi)
    assert ticks[0] == pytest.approx(lo) and ticks[-1] == pytest.approx(100e-6)
    assert list(ticks[1:]) == pytest.approx([5e-6, 10e-6, 20e-6, 50e-6, 100e-6])
    assert plots._log_ticks(1.0, 1e3)[0] == 1.0  # a decade tick at the bottom: nothing added
    v = np.geomspace(lo, hi, 10).reshape(2, 5)
    p = dict(values=v, n_diverged=np.zeros((2, 5)), n_total=np.ones((2, 5)), label="e_ss_rms [m]", signed=False,
             name="e_ss_rms", unit="m", log_colour=True)
    fig = plots.sweep_heatmaps([p], x=np.arange(5.0), y=np.array([0.1, 0.2]), xlabel="k_a [-]", ylabel="k_b [1/s]")
    fig.canvas.draw()
    cax = fig.axes[1]
    assert cax.get_ylabel() == "e_ss_rms [$\\mu$m]", cax.get_ylabel()
    labels = [t.get_text() for t in cax.get_yticklabels() if t.get_text()]
    assert labels[0] == "2.1", labels
    assert plots.spread_note([1.0, 1.2]) == "" and plots.spread_note([1.0, 1.01]) == "spread only 0.99% of the max"
    plots.close(fig)
