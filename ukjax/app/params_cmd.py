"""The `ukjax params` command: every --set name with its unit, its default per trajectory and the
controller (or part of the model) that reads it. The numbers come from ukjax.params."""
from __future__ import annotations

import json
import math

from .. import control
from .. import params as P
from .. import system as S

TRAJECTORIES = tuple(P.DEFAULT_DT)  # the omni robot's: circle, square, unicycle


def used_by(name: str, system=None) -> str:
    """Which part reads the parameter: a controller's name (the registry's), or the model part."""
    for ctrl, spec in control.CONTROLLERS.items():
        if name in spec.gains:
            return ctrl
    if name in P.HARDWARE:
        return "hardware (both)"
    if name in P.METRIC_PARAMS:
        return "metrics"
    qs, vs = S.get(system or "omni").start
    if name in qs + vs:
        return "initial state"
    return "plant"


def table(system=None) -> list:
    """One dict per parameter of a system (default: the omni robot): name, unit, used_by,
    description, default per trajectory."""
    sys_ = S.get(system or "omni")
    trajectories = _trajectories(sys_)
    defaults = {tr: P.default_params(tr, system=sys_)._asdict() for tr in trajectories}
    info = P.param_info(sys_)
    rows = []
    for name in sys_.params._fields:
        unit, desc = info.get(name, ("?", ""))
        rows.append({"name": name, "unit": unit, "used_by": used_by(name, sys_), "description": desc,
                     "default": {tr: float(defaults[tr][name]) for tr in trajectories}})
    return rows


def _trajectories(sys_) -> tuple:
    return TRAJECTORIES if sys_.name == "omni" else tuple(sys_.trajectories)


def _fmt(v: float) -> str:
    return "inf" if v == math.inf else f"{v:.6g}"


def text(rows: list, system=None) -> str:
    """Fixed-width text: one line per name; one default column when the trajectories agree."""
    sys_ = S.get(system or "omni")
    trajectories = _trajectories(sys_)
    head = ("name", "unit", "used by", *trajectories, "description")
    body = [(r["name"], r["unit"], r["used_by"], *(_fmt(r["default"][t]) for t in trajectories), r["description"])
            for r in rows]
    widths = [max(len(x[i]) for x in [head] + body) for i in range(len(head) - 1)]

    def line(x):
        return "  ".join(c.ljust(w) for c, w in zip(x[:-1], widths)) + "  " + x[-1]
    dt = ", ".join(f"{t} {P.default_dt(t, sys_.name):g} s" for t in trajectories)
    out = ["Parameters for --set NAME=VALUE, gains files and sweep specs (defaults per trajectory)"
           + ("." if sys_.name == "omni" else f" of the system {sys_.name!r}."),
           f"The RK4 step is --dt, not a parameter (default: {dt}).", "",
           line(head), line(tuple("-" * w for w in widths) + ("-" * 11,))]
    return "\n".join(out + [line(x) for x in body])


def run(as_json=False, system=None):
    """``ukjax params``: print the table (or, with --json, a list of objects; inf is null);
    system: another registered system's parameters (default: the omni robot's)."""
    rows = table(system)
    if as_json:
        for r in rows:
            r["default"] = {k: (None if v == math.inf else v) for k, v in r["default"].items()}
        print(json.dumps(rows, indent=1))
    else:
        print(text(rows, system))
    return 0
