"""explore.html in a real browser (issue 34): headless Chromium (Debian's chromium package,
driven by playwright with executable_path), every network request blocked, opened from a
file:// URL. The test moves a slider, switches the output and the reduction, and checks the
values the heatmap shows (its trace's values and hover text) against results.nc reduced by
ukjax/sweep.py (reduce_map, heatmap_panels: mask, flags, best cell), and that the page logged
no error. Without chromium or playwright the test fails under CI (env CI set; .ci/run installs
chromium) and is skipped elsewhere, saying why."""
import os
import shutil
import time

import numpy as np
import pytest

from ukjax import sweep as core
from ukjax.app import sweep as app_sweep

SPEC = """
[sweep]
trajectory = "circle"
controller = "arc"
T = 0.5
dt = 1e-3
[fixed]
t_s = 0.25
[grid]
k_a = { start = 0.5, stop = 8.0, num = 3, scale = "log" }
k_b = [0.01, 0.1]
k_c = [2.0, 6.0, 5000.0]
[random]
n = 2
seed = 3
dm = { uniform = [0.0, 2.0] }
[[heatmap]]
name = "emax"
x = "k_a"
y = "k_b"
metric = "e_max"
reduce = "max"
mask = "U_rms > 27"
best = "min"
mark = { k_a = 2.0, k_b = 0.1, label = "the paper's gains" }
"""


def chromium():
    """The chromium executable, or fail (CI) / skip (elsewhere) saying what is missing."""
    path = os.environ.get("UKJAX_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    why = None
    if not path:
        why = "no chromium on PATH (Debian: apt-get install chromium; .ci/run installs it)"
    else:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError:
            why = "playwright is not installed (pip install -e '.[test]')"
    if why:
        if os.environ.get("CI"):
            pytest.fail(f"the browser test cannot run under CI: {why}")
        pytest.skip(why)
    return path


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    d = tmp_path_factory.mktemp("explore")
    (d / "spec.toml").write_text(SPEC)
    res = app_sweep.run_spec(str(d / "spec.toml"), str(d / "out"), chunk=4, progress=False)
    return str(d / "out"), res


def _nc_arrays(out):
    """results.nc as {name: array} in results.npz's layout (what the page must show)."""
    import xarray as xr
    with xr.open_dataset(os.path.join(out, "results.nc")) as ds:
        return {k: ds[k].values for k in ds.data_vars}


def _shown(page):
    """The heatmap as drawn: its trace's raw values (customdata; None where no value), hover text."""
    return page.evaluate("""() => {
        const gd = document.getElementById('heat');
        const t = gd.data[0];
        return {values: t.customdata, text: t.text, type: t.type, names: gd.data.map((d) => d.name),
                title: gd.layout.title.text, view: window.ukjaxExplorer.view()};
    }""")


def _check(shown, spec, arrays, metric, reduce, at, h=None):
    want, ndiv, ntot = core.reduce_map(spec, arrays, metric, "k_a", "k_b", reduce, at)
    got = np.array([[np.nan if v is None else v for v in row] for row in shown["values"]], float)
    assert got.shape == want.shape
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[~np.isnan(want)], want[~np.isnan(want)], rtol=2e-7)  # float32 copies
    unit = core.UNITS.get(metric)
    for i in range(want.shape[0]):
        for j in range(want.shape[1]):
            lines = shown["text"][i][j].replace("<b>", "").replace("</b>", "").split("<br>")
            line = next(s for s in lines if s.startswith(metric + ": "))
            number = line[len(metric) + 2:].split(" ")[0]
            if np.isnan(want[i, j]):
                assert number == "nan"
            else:
                assert float(number) == pytest.approx(want[i, j], rel=1e-3)
                assert line.endswith(f" {unit}") or unit in (None, "-")
            if ndiv[i, j]:
                assert f"{ndiv[i, j]} of {ntot[i, j]} diverged" in shown["text"][i][j]
    if h is not None:  # the static heatmap's panel: mask + flags and the best cell
        (p,) = core.heatmap_panels(spec, arrays, h, [metric])
        assert shown["view"]["masked"] == [int(x) for x in np.asarray(p["masked"]).reshape(-1)]
        assert (None if p["best"] is None else list(p["best"])) == shown["view"]["best"]
    return want


def test_explorer_in_headless_chromium(done):
    exe = chromium()
    from playwright.sync_api import sync_playwright
    out, res = done
    spec, arrays = res.spec, _nc_arrays(out)
    url = "file://" + os.path.abspath(os.path.join(out, "explore.html"))
    errors, requests, blocked = [], [], []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, headless=True,
                                     args=["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"])
        try:
            context = browser.new_context(offline=True, viewport={"width": 1300, "height": 1000})

            def route(r):
                requests.append(r.request.url)
                if r.request.url.startswith("file://"):
                    r.continue_()
                else:
                    blocked.append(r.request.url)
                    r.abort()
            context.route("**/*", route)
            page = context.new_page()
            page.on("console", lambda m: errors.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
            t0 = time.perf_counter()
            page.goto(url)
            page.wait_for_function("window.ukjaxExplorer && window.ukjaxExplorer.ready", timeout=60000)
            load_s = time.perf_counter() - t0
            # the first view is the spec's [[heatmap]]: e_max, max over k_c and sample, mask, best, mark
            (h,) = spec.heatmaps
            shown = _shown(page)
            assert shown["type"] == "heatmap"
            _check(shown, spec, arrays, "e_max", "max", {}, h)  # every cell flagged here (k_c = 5000 diverged)
            assert "the paper's gains" in shown["names"] and "no cell left by the mask" in shown["title"]
            # fix k_c with its checkbox (index 0), move the slider one step right (k_c = 6)
            page.check("#fix-k_c")
            page.focus("#at-k_c")
            page.keyboard.press("ArrowRight")
            assert page.text_content("#atv-k_c") == "6"
            at = {"k_c": 1}
            shown = _shown(page)
            _check(shown, spec, arrays, "e_max", "max", at, dict(h, at=at))
            assert shown["view"]["best"] is not None and "best cell the mask leaves" in shown["names"]
            assert 0 < sum(shown["view"]["masked"]) < len(shown["view"]["masked"])  # the mask hides some cells
            # switch the output and the reduction (over the samples)
            page.select_option("#metric", "U_rms")
            page.select_option("#reduce", "mean")
            shown = _shown(page)
            _check(shown, spec, arrays, "U_rms", "mean", at)
            assert "k_c = 6" in shown["title"] and "mean over sample" in shown["title"]
            # the slider to k_c = 5000: every rollout diverged, every cell marked
            page.focus("#at-k_c")
            page.keyboard.press("ArrowRight")
            shown = _shown(page)
            want = _check(shown, spec, arrays, "U_rms", "mean", {"k_c": 2})
            assert np.isnan(want).all() and "all rollouts diverged" in shown["names"]
            # a sample fixed as well
            page.focus("#at-k_c")
            page.keyboard.press("ArrowLeft")
            page.check("#fix-sample")
            page.focus("#at-sample")
            page.keyboard.press("ArrowRight")
            _check(_shown(page), spec, arrays, "U_rms", "mean", {"k_c": 1, "sample": 1})
            # the parallel coordinates: every rollout that did not diverge, one axis per grid axis and metric
            page.click("#par-draw")
            page.wait_for_function("document.getElementById('par').data !== undefined", timeout=60000)
            par = page.evaluate("() => { const t = document.getElementById('par').data[0];"
                                " return {type: t.type, n: t.dimensions.length, lines: t.dimensions[0].values.length}; }")
            assert par["type"] == "parcoords"
            assert par["lines"] == int((~arrays["diverged"]).sum())
            shown_metrics = {"e_max", "e_rms", "e_ss_rms", "U_rms", "U_peak", "alpha_max", "objective"}
            assert par["n"] == len(spec.axes) + len(shown_metrics)
            page.wait_for_timeout(300)  # any late error of a redraw
        finally:
            browser.close()
    assert not errors, errors
    assert not blocked, blocked  # nothing but the file itself: plotly.js and the data are inline
    assert requests and all(u.startswith("file://") for u in requests)
    print(f"explore.html ({os.path.getsize(os.path.join(out, 'explore.html')) / 1e6:.2f} MB) ready in {load_s:.2f} s")
