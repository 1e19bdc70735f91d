"""`ukjax reproduce`, section "On hardware limits": ARC against PID, default and tuned on the same
objective, at U_max = 24 V with Tc = 1 ms and 5 ms, one sample of delay and encoder-like noise.

The tuned gains are not tuned here (that takes minutes): they ship as ukjax/gains/*.json with the
commands that made them (ukjax/gains/COMMANDS.md); reproduce only simulates them.
"""
from __future__ import annotations

import dataclasses
import os

from .. import specs
from ..metrics import CHATTER_FLOOR_V, CHATTER_FRACTION, LOST_FRACTION
from ..params import default_params
from ..sim import Config, simulate
from . import common, files

U_MAX = 24.0
NOISE = dict(noise_q=1e-4, noise_v=1e-3)   # encoder-like: 0.1 mm, 1 mm/s
PERIODS = (1e-3, 5e-3)
DELAY = 1
ROWS = [("e_rms", "e RMS [m]"), ("e_ss_rms", "e_ss RMS [m]"), ("e_max", "e_max [m]"),
        ("U_A_rms", "U_A RMS [V]"), ("U_rms", "U_rms [V]"), ("U_peak", "U peak (applied) [V]"),
        ("U_cmd_peak", "U_cmd peak [V]"), ("U_tv", "U_tv [V/s]"), ("sat_frac", "saturated periods"),
        ("alpha_max", "alpha_max"), ("chattering", "chattering"), ("lost", "lost"), ("objective", "J")]
#: The runs of fig_hw_voltages.png at Tc = PERIODS[-1], one panel per controller: the default ARC
#: and each controller's tuned gains (the default PID winds up: see the table).
FIGURE_RUNS = {"ARC": (("arc", "default"), ("arc", "tuned")),
               "PID": (("pid", "tuned+freeze"), ("pid", "default+freeze"))}


def tuned_name(controller: str, Tc: float) -> str:
    return f"circle_{controller}_24V_tc{Tc * 1e3:g}ms"


def _tuned(controller: str, Tc: float):
    """The shipped tuned gains for (controller, Tc) and the hardware settings they were tuned
    under, or None if none ships."""
    try:
        path = specs.gains_file(tuned_name(controller, Tc))
    except ValueError:
        return None
    ctrl, values = common.read_gains(path)
    return values, common.resolve_hardware(path)


def runs(T: float = 20.0, progress=None) -> dict:
    """{(Tc, controller, kind): simulate's Result} on the circle; kind 'default' (the paper's ARC
    gains, our PID defaults), 'default+freeze' (the same with the freeze anti-windup) or 'tuned'
    (the shipped gains); plus the unlimited continuous defaults under (0.0, controller, 'default')."""
    groups = [(None, [((0.0, c, "default"), Config(trajectory="circle", controller=c, T=T, record_every=10),
                       default_params("circle")) for c in ("arc", "pid")])]
    for Tc in PERIODS:
        for c in ("arc", "pid"):
            cfg = Config(trajectory="circle", controller=c, T=T, control_period=Tc, delay=DELAY,
                         record_every=max(1, int(round(Tc / 1e-3))))
            hw = dict(U_max=U_MAX, **NOISE)
            jobs = [((Tc, c, "default"), cfg, default_params("circle", **hw)),
                    ((Tc, c, "default+freeze"), dataclasses.replace(cfg, anti_windup="freeze"),
                     default_params("circle", **hw))]
            tuned = _tuned(c, Tc)
            if tuned is not None:
                values, settings = tuned
                if (settings["control_period"], settings["delay"]) != (Tc, DELAY):
                    raise ValueError(f"shipped gains {tuned_name(c, Tc)} were tuned under other settings: {settings}")
                cfg_t = dataclasses.replace(cfg, saturation=settings["saturation"], anti_windup=settings["anti_windup"])
                kind = "tuned" + ("+freeze" if settings["anti_windup"] == "freeze" else "")
                jobs.append(((Tc, c, kind), cfg_t, default_params("circle", **dict(values, **hw))))
            groups.append((f"hardware limits: {c.upper()}, Tc = {Tc * 1e3:g} ms", jobs))
    out = {}
    for what, jobs in groups:
        if progress and what:
            progress(what)
        out.update({k: simulate(cfg, p) for k, cfg, p in jobs})
    return out


def _fmt(v):
    if isinstance(v, bool):
        return str(v)
    return f"{v:.3g}" if abs(v) < 1e-2 or abs(v) >= 1e3 else f"{v:.4g}"


def markdown(res: dict, T: float) -> str:
    order = {"default": 0, "default+freeze": 1, "tuned": 2, "tuned+freeze": 3}
    runs_ = sorted(res, key=lambda k: (k[0], k[1], order[k[2]]))
    head = ["control", "controller", "gains"] + [label for _, label in ROWS]
    lines = [f"## On hardware limits (circle, T = {T:g} s)", "",
             f"U_max = {U_MAX:g} V per wheel, sampled control with one sample of delay, measurement noise "
             f"{NOISE['noise_q']:g} m / rad and {NOISE['noise_v']:g} m/s / rad/s (noise seed 0). 'tuned': the "
             "shipped gains of ukjax/gains/ (the commands are in ukjax/gains/COMMANDS.md), tuned by `ukjax tune` "
             "under exactly these settings on the same objective J, which includes the penalty on the command "
             "beyond the limit; 'default+freeze': the defaults with the freeze anti-windup. The first two rows "
             "are the unlimited continuous loop of Table 2.", "",
             "U_tv is the voltage activity: the total variation of the applied wheel voltages after t_s per "
             "second, mean over the wheels; U_rms the RMS applied voltage over the three wheels. A run is "
             "'chattering' when after t_s its voltages move on average by more than "
             f"{CHATTER_FRACTION:.0%} of their peak (at least {CHATTER_FLOOR_V:g} V) at every control update, "
             "reversing across much of their range every few updates: a chattering row's numbers depend on "
             "rounding (a single run and the same run in a batch can differ). 'lost': the largest error "
             f"after t_s exceeds {LOST_FRACTION:.0%} of the path's size (the run left the path).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k in runs_:
        Tc, c, kind = k
        where = "continuous, no limit" if Tc == 0 else f"Tc = {Tc * 1e3:g} ms, 24 V"
        lines.append("| " + " | ".join([where, c.upper(), kind] + [_fmt(res[k].metrics[m]) for m, _ in ROWS]) + " |")
    lines += ["", "![wheel voltages against the limit](fig_hw_voltages.png)", ""]
    return "\n".join(lines)


def figure_runs(res: dict):
    """(records, metrics, panels) of fig_hw_voltages.png from runs(): FIGURE_RUNS at Tc = PERIODS[-1]
    (those that ran), named "ARC default" and so on, and {controller: [names]}."""
    recs, mets, panels = {}, {}, {}
    for panel, keys in FIGURE_RUNS.items():
        for c, kind in keys:
            r = res.get((PERIODS[-1], c, kind))
            if r is not None:
                name = f"{c.upper()} {kind}"
                recs[name], mets[name] = r.record, r.metrics
                panels.setdefault(panel, []).append(name)
    return recs, mets, panels


def write(out: str, T: float = 20.0, progress=None) -> str:
    """Run the section, write hardware.json and fig_hw_voltages.png into ``out``; return markdown."""
    from . import plots
    res = runs(T, progress)
    files.write_json(os.path.join(out, "hardware.json"),
                     {f"Tc={Tc:g} {c} {kind}": r.metrics for (Tc, c, kind), r in res.items()})
    if progress:
        progress("hardware limits: the voltage figure; report.md")
    recs, mets, panels = figure_runs(res)
    files.save_figure(plots.limited_voltage_figure(recs, U_MAX, title="wheel A voltage", panels=panels,
                                                   Tc=PERIODS[-1], delay=DELAY, metrics=mets),
                      os.path.join(out, "fig_hw_voltages.png"))
    return markdown(res, T)
