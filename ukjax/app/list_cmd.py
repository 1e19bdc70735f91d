"""The `ukjax list` command: what ships with ukjax and can be named from any folder: the sweep
specs (`ukjax sweep NAME`) and the gains files (`--gains NAME`), each with what it holds, read
from the files themselves."""
from __future__ import annotations

import json
import math
import os

from .. import specs
from .. import sweep as core


def spec_rows() -> list:
    """One dict per shipped spec: name, path, trajectory, controller, T, axes {name: size}, rollouts."""
    rows = []
    for fname in specs.known_specs():
        path = specs.spec_file(fname)
        with open(path, encoding="utf-8") as f:
            spec = core.parse_toml(f.read(), source=f"spec {fname!r}")
        axes = {k: len(v) for k, v in spec.grid.items()}
        if spec.random:
            axes["sample"] = int(spec.random["n"])
        rows.append({"name": os.path.splitext(fname)[0], "path": path, "trajectory": spec.cfg.trajectory.name,
                     "controller": spec.cfg.controller, "T": spec.cfg.T, "axes": axes, "rollouts": spec.n})
    return rows


def gains_rows() -> list:
    """One dict per shipped gains file: name, path, controller, trajectory, U_max, hardware, tuned."""
    rows = []
    for fname in specs.known_gains():
        path = specs.gains_file(fname)
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
        params = data.get("params", {})
        rows.append({"name": os.path.splitext(fname)[0], "path": path, "controller": data.get("controller"),
                     "trajectory": data.get("trajectory"), "U_max": params.get("U_max"),
                     "noise": {k: params[k] for k in ("noise_q", "noise_v") if params.get(k)},
                     "hardware": data.get("hardware", {}), "tuned": list(data.get("tuned", []))})
    return rows


def _spec_line(r) -> str:
    axes = " x ".join(f"{k} {n}" for k, n in r["axes"].items())
    return f"{r['name']:<10} {r['trajectory']} {r['controller']}, T {r['T']:g} s, {axes}: {r['rollouts']} rollouts"


def _gains_line(r) -> str:
    hw = r["hardware"]
    bits = [f"{r['controller']} on the {r['trajectory']}"]
    u = r["U_max"]
    bits.append("no voltage limit" if u is None or u == math.inf else f"U_max {u:g} V")
    if hw.get("control_period"):
        bits.append(f"Tc {hw['control_period'] * 1e3:g} ms, delay {hw.get('delay', 0)}")
    if r["noise"]:
        bits.append("noise " + " ".join(f"{k[6:]} {v:g}" for k, v in r["noise"].items()))
    if hw.get("anti_windup", "none") != "none":
        bits.append(f"anti-windup {hw['anti_windup']}")
    return f"{r['name']:<22} " + ", ".join(bits) + f"; tuned: {' '.join(r['tuned']) or '-'}"


def run(as_json=False):
    """``ukjax list``: the shipped specs and gains files (with --json: their fields and paths)."""
    s, g = spec_rows(), gains_rows()
    if as_json:
        for r in g:
            r["U_max"] = None if r["U_max"] in (None, math.inf) else r["U_max"]
        print(json.dumps({"specs": s, "gains": g}, indent=1))
        return 0
    out = ["Sweep specs (ukjax sweep NAME --out DIR):"] + ["  " + _spec_line(r) for r in s]
    out += ["", "Gains files (ukjax simulate --gains NAME --out DIR; also tune and bounds):"]
    out += ["  " + _gains_line(r) for r in g]
    out += ["", "Copy a file from `ukjax list --json`'s paths to edit it; a file of the same name in "
            "the current folder wins over the shipped one."]
    print("\n".join(out))
    return 0
