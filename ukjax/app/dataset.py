"""Results as labelled arrays (issue 34): results.nc of a sweep, and ``ukjax.load(DIR)``.

A sweep folder's results.nc is an xarray Dataset written with the h5netcdf engine (netCDF-4 /
HDF5): its dimensions are the result axes of results.npz (the grid axes, then ``sample`` when
the spec has a [random] table), each with its coordinate values, ``units`` and ``long_name``;
every output of results.npz (metrics, objective, sensitivities d_M_d_P, the flags settled,
chattering, lost, hardware and diverged as booleans) is a variable of the same name, shape and
dimension order; the sampled values of a [random] table are coordinates along ``sample``. The
attributes hold the resolved spec (JSON), the spec's TOML text, the versions (JSON), the
fingerprint, the float type and the counts of flagged rollouts: nothing that changes from one
run of the same sweep to the next (no times), so that a merged sweep writes the same bytes.

It opens with ``xarray.open_dataset(path)`` wherever xarray and h5netcdf (or netCDF4) are
installed, without ukjax. Booleans are stored the way xarray stores them (int8 with a dtype
attribute) and come back as bool.

``load(DIR)``: the Dataset of a sweep folder (results.nc; or built from results.npz and
meta.json for a folder written before results.nc existed), of a ``ukjax simulate`` folder (the
time series of trajectory.npz along ``time``, metrics and configuration as attributes) or of a
``ukjax tune`` folder (history.csv along ``step``, gains, run and summary as attributes).
"""
from __future__ import annotations

import csv
import json
import os
import re

import numpy as np

from .. import sweep as core
from ..params import PARAM_INFO
from . import files

#: the netCDF engine results.nc is written with (stores bool and int64 as they are read back)
ENGINE = "h5netcdf"
#: the attributes of results.nc that come from meta.json (deterministic: no times, no hosts)
META_ATTRS = ("fingerprint", "dtype", "sensitivity", "rollouts", "n_steps", "n_diverged", "n_lost",
              "n_chattering")


def plain_unit(unit) -> str:
    """A unit of core.UNITS without mathtext: 'kg m$^2$' -> 'kg m^2', 'V$^2$' -> 'V^2'."""
    u = str(unit or "-")
    return re.sub(r"[${}\\]", "", u)


#: mathtext of core.METRIC_TEXT and core.UNITS in plain words
_MATHTEXT = ((r"\tilde\alpha", "alpha tilde"), (r"\|e\|", "|e|"), (r"U_{\max}", "U_max"))


def plain_text(text: str) -> str:
    """core.METRIC_TEXT without mathtext: 'max $\\|e\\|$ after $t_s$' -> 'max |e| after t_s'."""
    for a, b in _MATHTEXT:
        text = text.replace(a, b)
    return re.sub(r"[${}\\]", "", text)


def _long_name(name: str) -> str:
    if name in core.METRIC_TEXT:
        return plain_text(core.METRIC_TEXT[name])
    if name.startswith("d_"):
        metric, _, param = name[2:].partition("_d_")
        return f"d {metric} / d {param}"
    if name in PARAM_INFO:
        return PARAM_INFO[name][1]
    flags = {"settled": "the error settled within the band", "chattering": "the voltages chatter after t_s",
             "lost": "the run left the path (or diverged)", "hardware": "hardware stages were simulated",
             "diverged": "the state left the bound (rollout diverged)", "sample": "Monte Carlo sample index",
             "control_period": "control period (sampled-data control)", "delay": "measurement delay"}
    return flags.get(name, name)


def _unit(name: str) -> str:
    if name.startswith("d_"):
        metric, _, param = name[2:].partition("_d_")
        return f"{plain_unit(core.unit_of(metric))} / {plain_unit(core.unit_of(param))}"
    if name in core.FLAGS or name == "sample":
        return "1"
    return plain_unit(core.unit_of(name, PARAM_INFO.get(name, ("-",))[0]))


def sweep_dataset(spec: core.Spec, arrays: dict, meta: dict):
    """The xarray Dataset of a finished sweep (what results.nc holds)."""
    import xarray as xr
    dims = tuple(spec.axes)
    coords = {}
    for k, v in spec.grid.items():
        coords[k] = (k, np.asarray(v), {"units": _unit(k), "long_name": _long_name(k),
                                        "scale": "log" if k in spec.log_axes else "linear"})
    if spec.random:
        coords["sample"] = ("sample", np.asarray(arrays["sample"], np.int64),
                            {"units": "1", "long_name": _long_name("sample")})
        for k, (kind, a, b) in spec.random["dists"].items():
            coords[k] = ("sample", np.asarray(arrays[k]), {"units": _unit(k), "long_name": _long_name(k),
                                                          "distribution": f"{kind}({a:g}, {b:g})"})
    data = {}
    for k in core.output_names(arrays):
        v = np.asarray(arrays[k])
        attrs = {"units": _unit(k), "long_name": _long_name(k)}
        if k in core.FLAGS:
            v = v.astype(bool)
            attrs.pop("units")
        data[k] = (dims, v, attrs)
    sw = spec.resolved["sweep"]
    grid = " x ".join(f"{k} ({n})" for k, n in zip(dims, spec.shape))
    attrs = {"title": f"ukjax sweep: {sw['trajectory']}, {spec.cfg.controller.upper()}, T = {spec.cfg.T:g} s; {grid}",
             "Conventions": "CF-1.8", "source": "ukjax sweep", "axes": json.dumps(list(dims)),
             "spec": json.dumps(files._jsonable(spec.resolved), sort_keys=True),  # as meta.json: inf -> null
             "log_axes": json.dumps(list(spec.log_axes)),
             "versions": json.dumps(files._jsonable(meta.get("versions", {})), sort_keys=True)}
    if spec.text is not None:
        attrs["spec_toml"] = spec.text
    for k in META_ATTRS:
        v = meta.get(k)
        if v is not None:
            attrs[k] = int(v) if isinstance(v, bool) else v
    return xr.Dataset(data, coords=coords, attrs=attrs)


def write_nc(path: str, ds) -> None:
    """Write a Dataset atomically (files.atomic_path) with the ENGINE."""
    with files.atomic_path(path, suffix=".nc") as tmp:
        ds.to_netcdf(tmp, engine=ENGINE)


def write_sweep_nc(spec: core.Spec, out_dir: str, arrays: dict, meta: dict) -> str:
    """results.nc of a finished sweep; returns its path."""
    path = os.path.join(out_dir, "results.nc")
    write_nc(path, sweep_dataset(spec, arrays, meta))
    return path


# ---------------------------------------------------------------- ukjax.load

def _open(path):
    import xarray as xr
    with xr.open_dataset(path, engine=ENGINE) as ds:
        return ds.load()


def read_sweep(d: str) -> tuple:
    """(arrays, meta) of a finished sweep folder (results.npz, meta.json; as app/sweep.read_results);
    ValueError (one line) when meta.json, written last, is missing or either file is unreadable."""
    meta_path = os.path.join(d, "meta.json")
    if not os.path.exists(meta_path):
        raise ValueError(f"{d!r} holds no finished sweep (no meta.json); finish it with --resume")
    try:
        meta = _read_json(meta_path)
        with np.load(os.path.join(d, "results.npz"), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, RecursionError) as err:
        raise ValueError(f"{d!r} holds no readable sweep results "
                         f"({str(err).splitlines()[0] if str(err) else type(err).__name__})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{d!r}: meta.json is damaged")
    return arrays, meta


def _sweep_from_npz(d: str):
    """The Dataset of a sweep folder without results.nc (written before it existed)."""
    arrays, meta = read_sweep(d)
    return sweep_dataset(spec_of_folder(meta, d), arrays, meta)


def _spec_tables(resolved: dict) -> dict:
    """A spec dict (parse_spec's input) from meta.json's resolved spec."""
    sw = {k: v for k, v in resolved["sweep"].items() if k in core.SWEEP_KEYS and v is not None}
    out = {"sweep": sw, "fixed": resolved.get("fixed", {}), "grid": resolved.get("grid", {})}
    if resolved.get("random"):
        r = resolved["random"]
        out["random"] = {"n": r["n"], "seed": r["seed"], **{k: {v[0]: [v[1], v[2]]} for k, v in r["dists"].items()}}
    heat = []
    for h in resolved.get("heatmap") or ():
        t = {k: h[k] for k in ("x", "y", "metric", "reduce", "at", "name") if k in h}
        if h.get("best"):
            t["best"] = h["best"]
        if h.get("mask"):
            m, op, v = h["mask"]
            t["mask"] = f"{m} {op} {float(v)!r}"
        if h.get("mark"):
            t["mark"] = {h["x"]: h["mark"]["x"], h["y"]: h["mark"]["y"], "label": h["mark"]["label"]}
        heat.append(t)
    out["heatmap"] = heat
    return out


def spec_from_meta(meta: dict, where: str = "", text: str | None = None) -> core.Spec:
    """The Spec of a finished sweep (meta.json) or shard (shard.json), checked against its
    fingerprint and resolved spec (ValueError, one line, when it cannot be rebuilt).

    text: the spec copy's TOML (spec.toml beside it), parsed with the resolved T, dt and hardware
    settings as the command's overrides; without it (a spec given as a dict) the spec is rebuilt
    from the resolved tables (which cannot hold an infinite value: JSON has none)."""
    name = where or "the folder"
    try:
        resolved = meta["spec"]
        if text is not None:
            sw = resolved["sweep"]
            hardware = {k: sw[k] for k in core.HARDWARE_KEYS if k in sw}
            if sw.get("system"):  # a --system flag's choice (resolved names a system other than omni)
                hardware["system"] = sw["system"]
            spec = core.parse_toml(text, source=f"{name!r}: spec.toml", T=sw.get("T"), dt=sw.get("dt"),
                                   hardware=hardware)
        else:
            spec = core.parse_spec(_spec_tables(resolved))
            spec = spec._replace(log_axes=tuple(resolved.get("log_axes") or ()))
        fp = core.fingerprint(spec, bool(meta.get("sensitivity")), meta.get("dtype"))
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as err:
        raise ValueError(f"{name!r}: the spec of its results cannot be rebuilt "
                         f"({str(err).splitlines()[0] if str(err) else type(err).__name__})") from None
    if fp != meta.get("fingerprint") or files._jsonable(spec.resolved) != files._jsonable(resolved):
        raise ValueError(f"{name!r}: its spec copy and meta data do not give its fingerprint "
                         f"({fp} against {meta.get('fingerprint')}); the folder is damaged")
    return spec


def spec_of_folder(meta: dict, d: str) -> core.Spec:
    """spec_from_meta with the folder's spec.toml, when it has one."""
    path = os.path.join(d, "spec.toml")
    text = None
    if os.path.exists(path):
        try:
            with open(path, encoding="utf-8") as f:
                text = f.read()
        except (OSError, UnicodeDecodeError) as err:
            raise ValueError(f"cannot read {path!r}: {getattr(err, 'strerror', None) or err}") from None
    return spec_from_meta(meta, d, text)


def _read_json(path):
    with open(path, encoding="utf-8") as f:
        return json.load(f)


#: the components of the time series of trajectory.npz (second dimension, with its name)
TRAJECTORY_COMPONENTS = {"q": ("coordinate", ["x", "y", "theta"]), "q_dot": ("coordinate", ["x", "y", "theta"]),
                         "U": ("wheel", ["A", "B", "C"]), "e": ("direction", ["x", "y"]),
                         "x_d": ("direction", ["x", "y"])}
TRAJECTORY_TEXT = {"q": ("position x, y [m] and heading theta [rad]", "m, rad"),
                   "q_dot": ("velocity [m/s] and turn rate [rad/s]", "m/s, rad/s"),
                   "alpha": ("adaptive parameter alpha tilde", "1"), "U": ("wheel voltage", "V"),
                   "e": ("tracking error", "m"), "x_d": ("desired position", "m")}


def simulate_dataset(d: str):
    """The Dataset of a ``ukjax simulate`` folder: trajectory.npz along ``time``."""
    import xarray as xr
    with np.load(os.path.join(d, "trajectory.npz"), allow_pickle=False) as z:
        rec = {k: z[k] for k in z.files}
    metrics = _read_json(os.path.join(d, "metrics.json")) if os.path.exists(os.path.join(d, "metrics.json")) else {}
    coords = {"time": ("time", rec.pop("t"), {"units": "s", "long_name": "time"})}
    data = {}
    for k, v in rec.items():
        text, unit = TRAJECTORY_TEXT.get(k, (k, "-"))
        if v.ndim == 1:
            dims = ("time",)
        else:
            dim, names = TRAJECTORY_COMPONENTS.get(k, (f"{k}_index", None))
            if names is None or len(names) != v.shape[1]:
                dim, names = f"{k}_index", list(range(v.shape[1]))
            dims = ("time", dim)
            coords.setdefault(dim, (dim, np.asarray(names)))
        data[k] = (dims, v, {"units": unit, "long_name": text})
    config = metrics.pop("config", None)
    attrs = {"source": "ukjax simulate", "metrics": json.dumps(metrics, sort_keys=True)}
    for k, v in metrics.items():
        if isinstance(v, (bool, int, float)) or v is None:
            attrs[f"metric_{k}"] = int(v) if isinstance(v, bool) else (float("nan") if v is None else v)
    if config is not None:
        attrs["config"] = json.dumps(config, sort_keys=True)
    return xr.Dataset(data, coords=coords, attrs=attrs)


def tune_dataset(d: str):
    """The Dataset of a ``ukjax tune`` folder: history.csv along ``step``."""
    import xarray as xr
    with open(os.path.join(d, "history.csv"), encoding="utf-8", newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    cols = {h: [r[i] for r in body] for i, h in enumerate(head)}
    step = np.array([int(s) for s in cols.pop("step")], np.int64)
    data = {}
    for h, vals in cols.items():
        if h == "note":
            data[h] = ("step", np.array(vals, dtype=object).astype(str), {"long_name": "what happened at the step"})
        elif h == "skipped":
            data[h] = ("step", np.array([v == "1" for v in vals]), {"long_name": "step skipped (unusable gradient)"})
        elif h == "diverged":
            data[h] = ("step", np.array([int(v) for v in vals], np.int64),
                       {"units": "1", "long_name": "training rollouts left out of the loss"})
        else:
            unit = "s" if h == "time_s" else ("1" if h in ("objective", "grad_norm") else _unit(h))
            data[h] = ("step", np.array([float(v) for v in vals]), {"units": unit, "long_name": _long_name(h)})
    attrs = {"source": "ukjax tune"}
    for name in ("gains.json", "run.json", "summary.json"):
        p = os.path.join(d, name)
        if os.path.exists(p):
            attrs[name[:-5]] = json.dumps(_read_json(p), sort_keys=True)
    return xr.Dataset(data, coords={"step": ("step", step, {"long_name": "optimiser step"})}, attrs=attrs)


def load(path):
    """The labelled results of a ukjax output folder as an xarray Dataset.

    A sweep folder (meta.json): results.nc (dimensions = the grid axes and ``sample``); a
    simulate folder (trajectory.npz): the time series along ``time``; a tune folder
    (history.csv): the history along ``step``. Raises ValueError (one line) for anything else.
    """
    d = os.fspath(path)
    if not os.path.isdir(d):
        raise ValueError(f"{d!r} is not a folder of ukjax results")
    has = lambda name: os.path.exists(os.path.join(d, name))  # noqa: E731
    if has("meta.json") and has("results.npz"):
        return _open(os.path.join(d, "results.nc")) if has("results.nc") else _sweep_from_npz(d)
    if has("trajectory.npz"):
        return simulate_dataset(d)
    if has("history.csv"):
        return tune_dataset(d)
    if has("results.npz") or has("chunks"):
        raise ValueError(f"{d!r} holds no finished sweep (no meta.json); finish it with --resume")
    raise ValueError(f"{d!r} holds no ukjax results (no meta.json of a sweep, trajectory.npz of a simulate, "
                     "history.csv of a tune)")
