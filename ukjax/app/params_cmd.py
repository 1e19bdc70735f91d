"""The `ukjax params` command: every --set name with its unit, its default per trajectory and the
controller (or part of the model) that reads it. The numbers come from ukjax.params."""
from __future__ import annotations

import json
import math

from .. import params as P

TRAJECTORIES = tuple(P.DEFAULT_DT)  # circle, square, unicycle


def used_by(name: str) -> str:
    """Which part reads the parameter: a controller's name, or the model part."""
    for ctrl, gains in P.CONTROLLER_PARAMS.items():
        if name in gains:
            return ctrl
    if name in P.HARDWARE:
        return "hardware (both)"
    if name in ("t_s", "settle_band"):
        return "metrics"
    if name in ("x0", "y0", "theta0", "vx0", "vy0", "omega0"):
        return "initial state"
    return "plant"


def table() -> list:
    """One dict per parameter: name, unit, used_by, description, default per trajectory."""
    defaults = {tr: dict(P.Params()._asdict(), **P.INITIAL_STATE[tr]) for tr in TRAJECTORIES}
    rows = []
    for name in P.PARAM_NAMES:
        unit, desc = P.PARAM_INFO.get(name, ("?", ""))
        rows.append({"name": name, "unit": unit, "used_by": used_by(name), "description": desc,
                     "default": {tr: float(defaults[tr][name]) for tr in TRAJECTORIES}})
    return rows


def _fmt(v: float) -> str:
    return "inf" if v == math.inf else f"{v:.6g}"


def text(rows: list) -> str:
    """Fixed-width text: one line per name; one default column when the trajectories agree."""
    head = ("name", "unit", "used by", *TRAJECTORIES, "description")
    body = [(r["name"], r["unit"], r["used_by"], *(_fmt(r["default"][t]) for t in TRAJECTORIES), r["description"])
            for r in rows]
    widths = [max(len(x[i]) for x in [head] + body) for i in range(len(head) - 1)]

    def line(x):
        return "  ".join(c.ljust(w) for c, w in zip(x[:-1], widths)) + "  " + x[-1]
    dt = ", ".join(f"{t} {P.default_dt(t):g} s" for t in TRAJECTORIES)
    out = ["Parameters for --set NAME=VALUE, gains files and sweep specs (defaults per trajectory).",
           f"The RK4 step is --dt, not a parameter (default: {dt}).", "",
           line(head), line(tuple("-" * w for w in widths) + ("-" * 11,))]
    return "\n".join(out + [line(x) for x in body])


def run(as_json=False):
    """``ukjax params``: print the table (or, with --json, a list of objects; inf is null)."""
    rows = table()
    if as_json:
        for r in rows:
            r["default"] = {k: (None if v == math.inf else v) for k, v in r["default"].items()}
        print(json.dumps(rows, indent=1))
    else:
        print(text(rows))
    return 0
