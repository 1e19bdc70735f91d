"""Results as labelled arrays (issue 34): results.nc against results.npz and meta.json, read by
plain xarray in a process where ukjax cannot be imported; ukjax.load for sweep, simulate and
tune folders; the explorer's embedded table against results.npz; ukjax explore."""
import base64
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import ukjax
from ukjax import cli
from ukjax import sweep as core
from ukjax.app import explore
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
k_c = [2.0, 5000.0]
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
mask = "U_peak > 24"
best = "min"
mark = { k_a = 2.0, k_b = 0.1, label = "the paper's gains" }
"""


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A small sweep (3 x 2 x 2 grid x 2 samples = 24 rollouts; k_c = 5000 diverges at dt = 1 ms)."""
    d = tmp_path_factory.mktemp("ds")
    (d / "spec.toml").write_text(SPEC)
    res = app_sweep.run_spec(str(d / "spec.toml"), str(d / "out"), chunk=4, progress=False)
    return str(d / "out"), res


#: run in a fresh interpreter in which `import ukjax` fails: what plain xarray reads
_READER = r"""
import json, sys
sys.modules["ukjax"] = None  # ukjax cannot be imported here
import numpy as np, xarray as xr
ds = xr.open_dataset(sys.argv[1])
out = {"dims": {v: list(ds[v].dims) for v in ds.data_vars}, "dtype": {v: str(ds[v].dtype) for v in ds.data_vars},
       "attrs": {k: (v if isinstance(v, str) else float(v)) for k, v in ds.attrs.items()},
       "units": {v: ds[v].attrs.get("units") for v in list(ds.data_vars) + list(ds.coords)},
       "long_name": {v: ds[v].attrs.get("long_name") for v in list(ds.data_vars) + list(ds.coords)},
       "coords": {c: ds[c].values.tolist() for c in ds.coords}}
np.savez(sys.argv[2], **{v: ds[v].values for v in ds.data_vars})
print(json.dumps(out))
"""


def test_results_nc_is_results_npz_labelled(done, tmp_path):
    out, res = done
    p = subprocess.run([sys.executable, "-c", _READER, os.path.join(out, "results.nc"), str(tmp_path / "read.npz")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    with np.load(os.path.join(out, "results.npz")) as z:
        npz = {k: z[k] for k in z.files}
    with np.load(tmp_path / "read.npz") as z:
        read = {k: z[k] for k in z.files}
    axes = npz["axes"].tolist()
    assert axes == ["k_a", "k_b", "k_c", "sample"]
    outputs = core.output_names(npz)
    assert set(read) == set(outputs)  # every output, nothing else as a data variable
    for k in outputs:
        assert info["dims"][k] == axes, k
        assert read[k].shape == npz[k].shape and read[k].dtype == npz[k].dtype, k
        np.testing.assert_array_equal(read[k], npz[k], err_msg=k)  # bit for bit (NaN where NaN)
    for f in ("diverged", "lost", "chattering"):
        assert info["dtype"][f] == "bool" and npz[f].dtype == bool
    assert npz["diverged"].any() and not npz["diverged"].all()  # the test has both kinds
    for a in ("k_a", "k_b", "k_c"):
        np.testing.assert_array_equal(info["coords"][a], npz[a])
    assert info["coords"]["sample"] == [0, 1]
    np.testing.assert_array_equal(info["coords"]["dm"], npz["dm"])
    assert info["units"]["e_rms"] == "m" and info["units"]["U_rms"] == "V" and info["units"]["k_b"] == "1/s"
    assert info["units"]["k_a"] == "-" and info["units"]["dm"] == "kg" and info["units"]["diverged"] is None
    assert info["long_name"]["e_rms"] == core.METRIC_TEXT["e_rms"]
    assert info["long_name"]["e_max"] == "max |e| after t_s"
    meta = json.load(open(os.path.join(out, "meta.json")))
    attrs = info["attrs"]
    assert json.loads(attrs["spec"]) == meta["spec"]
    assert json.loads(attrs["versions"]) == meta["versions"]
    assert attrs["fingerprint"] == meta["fingerprint"] and attrs["dtype"] == "float64"
    assert attrs["n_diverged"] == meta["n_diverged"] == int(npz["diverged"].sum())
    assert attrs["spec_toml"] == SPEC
    assert json.loads(attrs["log_axes"]) == list(res.spec.log_axes) == ["k_a", "k_b", "k_c"]


def test_load_sweep_is_results_nc_and_reduces_like_the_core(done):
    out, res = done
    ds = ukjax.load(out)
    assert list(ds["e_max"].dims) == ["k_a", "k_b", "k_c", "sample"]
    # a labelled selection is the same cell as positional indexing of results.npz
    v = ds["e_rms"].sel(k_a=res.spec.grid["k_a"][2], k_b=0.1, k_c=2.0, sample=1).item()
    assert v == res.arrays["e_rms"][2, 1, 0, 1]
    # the heatmap's reduction (max over k_c and sample, diverged left out) with xarray's words
    want, _, _ = core.reduce_map(res.spec, res.arrays, "e_max", "k_a", "k_b", "max")
    got = ds["e_max"].where(~ds["diverged"]).max(dim=["k_c", "sample"]).transpose("k_b", "k_a").values
    np.testing.assert_array_equal(got, want)


def test_load_of_an_older_sweep_without_results_nc(done, tmp_path):
    out, res = done
    import shutil
    old = tmp_path / "old"
    shutil.copytree(out, old)
    os.remove(old / "results.nc")
    a, b = ukjax.load(old), ukjax.load(out)
    assert set(a.data_vars) == set(b.data_vars)
    for k in b.data_vars:
        np.testing.assert_array_equal(a[k].values, b[k].values)


def test_load_simulate_and_tune_folders(tmp_path, capsys):
    sim, tune = tmp_path / "sim", tmp_path / "tune"
    assert cli.main(["simulate", "--T", "0.3", "--set", "t_s=0.1", "--out", str(sim)]) == 0
    assert cli.main(["tune", "--T", "0.3", "--set", "t_s=0.1", "--steps", "1", "--out", str(tune)]) == 0
    capsys.readouterr()
    ds = ukjax.load(sim)
    with np.load(sim / "trajectory.npz") as z:
        rec = {k: z[k] for k in z.files}
    np.testing.assert_array_equal(ds["time"].values, rec["t"])
    np.testing.assert_array_equal(ds["U"].values, rec["U"])
    assert ds["U"].dims == ("time", "wheel") and ds["wheel"].values.tolist() == ["A", "B", "C"]
    assert ds["q"].dims == ("time", "coordinate") and ds["U"].attrs["units"] == "V"
    metrics = json.load(open(sim / "metrics.json"))
    assert json.loads(ds.attrs["metrics"]) == {k: v for k, v in metrics.items() if k != "config"}
    assert ds.attrs["metric_e_rms"] == metrics["e_rms"]
    h = ukjax.load(tune)
    import csv
    rows = list(csv.DictReader(open(tune / "history.csv")))
    assert h["step"].values.tolist() == [int(r["step"]) for r in rows]
    np.testing.assert_array_equal(h["objective"].values, [float(r["objective"]) for r in rows])
    assert h["skipped"].dtype == bool
    assert json.loads(h.attrs["gains"]) == json.load(open(tune / "gains.json"))


def test_load_refuses_what_is_not_results(tmp_path):
    with pytest.raises(ValueError, match="holds no ukjax results"):
        ukjax.load(tmp_path)
    (tmp_path / "chunks").mkdir()
    with pytest.raises(ValueError, match="no finished sweep"):
        ukjax.load(tmp_path)


def test_explorer_table_is_results_npz(done):
    out, res = done
    html = open(os.path.join(out, "explore.html"), encoding="utf-8").read()
    start = html.index('<script type="application/json" id="ukjax-data">') + len('<script type="application/json" id="ukjax-data">')
    data = json.loads(html[start:html.index("</script>", start)])
    names = [m["name"] for m in data["metrics"]]
    assert names == [k for k in core.output_names(res.arrays) if k not in core.FLAGS]
    vals = np.frombuffer(base64.b64decode(data["values"]), "<f4").reshape(len(names), -1)
    for i, k in enumerate(names):
        np.testing.assert_array_equal(vals[i], res.arrays[k].reshape(-1).astype(np.float32), err_msg=k)
    bits = np.frombuffer(base64.b64decode(data["flags"]), np.uint8)
    for i, f in enumerate(data["flag_names"]):
        np.testing.assert_array_equal((bits >> i) & 1, res.arrays[f].reshape(-1), err_msg=f)
    assert data["shape"] == list(res.spec.shape)
    (h,) = data["heatmaps"]
    assert h["mask"]["text"] == "U_peak > 24 V" and h["best"] == "min" and h["mark"]["x"] == 2.0
    # once: the table is embedded one time, plotly.js inline, nothing fetched
    assert html.count('id="ukjax-data"') == 1 and "plotly.js v" in html
    assert "<script src=" not in html and "https://" not in html.split('id="ukjax-data"')[1]


def test_explore_rewrites_the_page_and_refuses_what_is_not_a_finished_sweep(done, tmp_path, capsys):
    out, _ = done
    page = os.path.join(out, "explore.html")
    before = open(page, "rb").read()
    os.remove(page)
    assert cli.main(["explore", out]) == 0
    assert open(page, "rb").read() == before  # the same bytes for the same results
    marker = json.load(open(os.path.join(out, ".ukjax-run.json")))
    assert "explore.html" in marker["files"] and marker["complete"]
    capsys.readouterr()
    # not finished: chunks only (no meta.json); an empty folder; a missing folder; a simulate folder
    half = tmp_path / "half"
    (half / "chunks").mkdir(parents=True)
    sim = tmp_path / "sim"
    sim.mkdir()
    (sim / "metrics.json").write_text("{}")
    for d in (half, tmp_path / "empty", tmp_path / "nope", sim):
        if d.name == "empty":
            d.mkdir()
        listing = sorted(os.listdir(d)) if d.exists() else None
        assert cli.main(["explore", str(d)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "ukjax explore: error:" in err, err
        assert (sorted(os.listdir(d)) if d.exists() else None) == listing  # nothing written
