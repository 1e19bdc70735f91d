"""The explorer of a sweep (issue 34): explore.html, one self-contained page.

The page holds plotly.js inline (the copy the plotly package ships: no server, no network,
works from a file:// URL) and the results once, as one table: every float output of
results.npz (metrics, objective, sensitivities) as float32 in row order (the flattened grid,
C order, as results.npz and results.csv), and the flags (settled, chattering, lost, hardware,
diverged) as one bit mask per rollout; base64 in a JSON block. Its script (explore.js, beside
this module) slices and reduces that table as ukjax/sweep.py does for the static heatmaps:

* a heatmap of any output over any two grid axes; every other axis is fixed at a slider's value
  or reduced with min, mean or max over the rollouts that did not diverge (reduce_map);
* the colour scale of the static heatmaps (log for the tracking errors whenever positive and for
  any positive output spanning more than a factor 20; a diverging scale centred on 0 for a
  sensitivity), units in the axis and colour bar titles;
* cells whose rollouts all diverged (x), some diverged (dot), masked and flagged cells (chattering
  or lost rollouts: hatched, never best; mask_map, flag_map), the best cell (star, best_cell),
  the spec's mark (ring); hover text with every output of the cell, reduced the same way;
* the spec's [[heatmap]] tables as presets (the view of each static PNG), and a
  parallel-coordinates view of every rollout that did not diverge, coloured by the heatmap's
  output.

``write_explorer(spec, out_dir, arrays, meta)`` writes it (every sweep does, after the
heatmaps); ``run(folder)`` is ``ukjax explore DIR``, which rewrites it for a finished sweep.
The page is the same bytes for the same results (no times, no random names).
"""
from __future__ import annotations

import base64
import json
import os

import numpy as np

from .. import sweep as core
from . import dataset, files

CMD = "explore"
NAME = "explore.html"
_HERE = os.path.dirname(os.path.abspath(__file__))


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _heatmap_preset(spec: core.Spec, h: dict, checks: dict) -> dict:
    mask = None
    if h.get("mask"):
        m, op, v = h["mask"]
        mask = {"metric": m, "op": op, "value": float(v), "text": core.mask_text(h)}
    mark = h.get("mark")
    return {"name": h["name"], "x": h["x"], "y": h["y"], "metric": h["metric"], "reduce": h["reduce"],
            "at": {a: int(i) for a, i in h["at"].items()}, "mask": mask, "best": h.get("best"),
            "mark": None if not mark else {"x": float(mark["x"]), "y": float(mark["y"]),
                                           "label": dataset.plain_text(mark["label"])},
            "moved": core.dt_check_text(checks.get(h["name"])),
            "moved_index": (checks.get(h["name"]) or {}).get("index")}


def explorer_data(spec: core.Spec, arrays: dict, meta: dict) -> dict:
    """The table and the presets the page's script reads (JSON-able)."""
    names = [k for k in core.output_names(arrays) if k not in core.FLAGS]
    flags = [f for f in core.FLAGS if f in arrays]
    values = np.stack([np.asarray(arrays[k], np.float64).reshape(-1) for k in names]).astype("<f4")
    bits = np.zeros(spec.n, np.uint8)
    for i, f in enumerate(flags):
        bits |= np.asarray(arrays[f], bool).reshape(-1).astype(np.uint8) << i
    axes = []
    for a, n in zip(spec.axes, spec.shape):
        vals = np.asarray(spec.grid[a] if a in spec.grid else np.arange(n), float)
        # an axis with a value of no position (U_max = inf: no limit) is drawn by index
        indexed = not np.isfinite(vals).all()
        axes.append({"name": a, "unit": dataset._unit(a), "log": a in spec.log_axes and not indexed,
                     "grid": a in spec.grid, "indexed": bool(indexed),
                     "values": [float(i) for i in range(n)] if indexed else [float(v) for v in vals],
                     "text": [f"{v:.4g}" for v in vals], "long_name": dataset._long_name(a)})
    shape = list(spec.shape)
    if len(axes) == 1:  # a sweep of one axis: a strip, over a second axis of one value
        axes.append({"name": "(none)", "unit": "-", "log": False, "grid": False, "indexed": True, "values": [0.0], "text": [""],
                     "long_name": "no second axis"})
        shape.append(1)
    metrics = []
    for k in names:
        signed = k.startswith("d_")
        title = f"{k}: {dataset.plain_text(core.METRIC_TEXT[k])}" if k in core.METRIC_TEXT else dataset._long_name(k)
        metrics.append({"name": k, "unit": dataset._unit(k), "title": title, "signed": signed,
                        "log_colour": k in core.LOG_COLOUR_METRICS})
    checks = {c.get("heatmap"): c for c in meta.get("dt_check") or ()}
    sw = spec.resolved["sweep"]
    title = (f"{sw['trajectory']}, {spec.cfg.controller.upper()}, T = {spec.cfg.T:g} s: "
             + " x ".join(f"{a} ({n})" for a, n in zip(spec.axes, spec.shape)) + f" = {spec.n} rollouts")
    return {"format": 1, "title": title, "fingerprint": meta.get("fingerprint"), "shape": shape,
            "axes": axes, "metrics": metrics, "values": _b64(values), "flag_names": flags, "flags": _b64(bits),
            "flagged": list(core.FLAGGED), "heatmaps": [_heatmap_preset(spec, h, checks) for h in spec.heatmaps]}


def page(data: dict) -> str:
    """explore.html: plotly.js, the data block and the explorer's script, inline."""
    from plotly.offline import get_plotlyjs
    with open(os.path.join(_HERE, "explore.js"), encoding="utf-8") as f:
        script = f.read()
    with open(os.path.join(_HERE, "explore.css"), encoding="utf-8") as f:
        css = f.read()
    blob = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    title = data["title"].replace("&", "&amp;").replace("<", "&lt;")
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>ukjax explorer: {title}</title>\n<style>\n{css}</style>\n"
            f"<script>{get_plotlyjs()}</script>\n</head>\n<body>\n"
            f"<h1>ukjax sweep explorer</h1>\n<p id=\"subtitle\">{title}</p>\n"
            "<div id=\"app\"><div id=\"controls\"></div><div id=\"heat\"></div></div>\n"
            "<h2>Parallel coordinates: every rollout that did not diverge</h2>\n"
            "<button id=\"par-draw\" type=\"button\">draw the parallel coordinates</button>\n"
            "<label><input type=\"checkbox\" id=\"par-all\"> of every output (else the heatmaps' and e_rms, "
            "e_ss_rms, e_max, U_rms, U_peak, alpha_max, objective)</label>\n<div id=\"par\"></div>\n"
            f"<script type=\"application/json\" id=\"ukjax-data\">{blob}</script>\n"
            f"<script>\n{script}</script>\n</body>\n</html>\n")


def write_explorer(spec: core.Spec, out_dir: str, arrays: dict, meta: dict) -> str:
    """explore.html of a finished sweep; returns its path."""
    path = os.path.join(out_dir, NAME)
    files.write_text(path, page(explorer_data(spec, arrays, meta)))
    return path


def run(folder):
    """``ukjax explore DIR``: rewrite DIR/explore.html from DIR's results.npz and meta.json.

    DIR must hold a finished sweep (meta.json, written last, and results.npz); the folder is held
    (files.locked_output) as the sweep that wrote it, and explore.html joins its run marker.
    Anything else: one line (ValueError / OSError), nothing written.
    """
    d = str(folder)
    if not os.path.isdir(d):
        raise ValueError(f"{d!r} is not a folder")
    arrays, meta = dataset.read_sweep(d)
    spec = dataset.spec_of_folder(meta, d)
    missing = [k for k in ("diverged",) + tuple(spec.grid) if k not in arrays]
    if missing or any(np.asarray(arrays[k]).shape != spec.shape for k in core.output_names(arrays)):
        raise ValueError(f"{d!r} is not a finished sweep: results.npz does not fit its meta.json")
    with files.locked_output(d, "sweep", meta["fingerprint"], prefix="explore: ") as held:
        write_explorer(spec, d, arrays, meta)
        held.finish(sorted(set(held.previous) | {NAME}))
    print(f"wrote {os.path.join(d, NAME)}")
