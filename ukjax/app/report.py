"""The `ukjax simulate` and `ukjax reproduce` commands: metrics, trajectories, figures, Table 2, report.

cli.py calls ``run_simulate_cmd`` and ``run_reproduce_cmd`` with the parsed flags; the writers
below (``run_simulate``, ``run_reproduce``) take resolved Config / Params and are usable from Python.
"""
from __future__ import annotations

import dataclasses
import os
import platform
import time

import jax
import numpy as np

from . import common, files, messages, signals
from ..params import Params, default_params
from ..sim import Config, check_run, simulate

#: The paper's Table 2 (circle only; the paper gives no table for the square).
PAPER_TABLE2 = {
    "arc": {"e_x_rms": 4.6946e-4, "e_y_rms": 1.3e-3, "e_max": 1.3513e-4,
            "U_A_rms": 12.9789, "U_B_rms": 12.7646, "U_C_rms": 13.5628},
    "pid": {"e_x_rms": 1.6e-3, "e_y_rms": 1.7e-3, "e_max": 1.5e-3,
            "U_A_rms": 15.3474, "U_B_rms": 14.3483, "U_C_rms": 17.0365},
}
TABLE_ROWS = [("e_x_rms", "e_x RMS [m]"), ("e_y_rms", "e_y RMS [m]"), ("e_rms", "e RMS [m]"),
              ("e_ss_rms", "e_ss RMS, t >= t_s [m]"), ("e_max", "e_max, t >= t_s [m]"),
              ("U_A_rms", "U_A RMS [V]"), ("U_B_rms", "U_B RMS [V]"), ("U_C_rms", "U_C RMS [V]"),
              ("alpha_max", "alpha_max [-]"), ("objective", "objective J [-]")]


def config_dict(cfg: Config, p: Params) -> dict:
    """Every resolved value of a run (for metrics.json and reports)."""
    extra = {}
    if cfg.system.name != "omni":  # the omni robot's runs keep the keys (and fingerprints) they had
        extra["system"] = cfg.system.name
    if cfg.law != "eq29":
        extra["law"] = cfg.law
    return {"trajectory": cfg.trajectory_name, "controller": cfg.controller, "gamma": cfg.gamma, **extra,
            "T": cfg.n_steps * cfg.step,
            "dt": cfg.step, "n_steps": cfg.n_steps, "integrator": "RK4 (fixed step)",
            "dtype": "float64" if jax.config.jax_enable_x64 else "float32",
            "hardware": hardware_dict(cfg),
            "params": {k: float(v) for k, v in p._asdict().items()}}


def hardware_dict(cfg: Config) -> dict:
    """The hardware settings of a run (issue 10), in a gains file's "hardware" form (the limit
    U_max and the noise are parameters: they are under "params")."""
    return {"control_period": float(cfg.control_period), "delay": int(cfg.delay),
            "saturation": cfg.saturation, "anti_windup": cfg.anti_windup}


def write_rollout_figures(out, records, cfg: Config, prefix="", numbers=None, note=None):
    """Figures of one trajectory's runs. records: {'arc': rec, 'pid': rec} (either may be absent).

    numbers: optional dict name -> figure number (paper numbering) used in file names; note:
    None, or a callback(file name) called after each figure is written (progress).
    """
    return draw_rollout_figures(out, records, cfg.trajectory_name, cfg.n_steps * cfg.step, prefix, numbers, note,
                                system=cfg.system)


def draw_rollout_figures(out, records, traj: str, T: float, prefix="", numbers=None, note=None, system=None):
    """write_rollout_figures from plain values (trajectory name, horizon T [s]); system: the
    System of the runs (None: the omni robot), whose inputs and tracked output are drawn."""
    from . import plots
    names = numbers or {"path": "path", "x": "x", "y": "y", "U": "voltages", "e": "error", "alpha": "alpha"}
    zoom = (0.0, 1.5) if T > 6 else None
    written = []

    def save(fig, key):
        if key not in names:
            return
        path = os.path.join(out, f"{prefix}{names[key]}.png")
        files.save_figure(fig, path)
        written.append(path)
        if note:
            note(os.path.basename(path))

    planar = system is None or tuple(system.errors) == ("x", "y")
    if planar:
        save(plots.path_figure(records, title=f"{traj}: trajectory of the robot centre"), "path")
        save(plots.axis_figure(records, 0, zoom=zoom, title=f"{traj}: X(t)"), "x")
        save(plots.axis_figure(records, 1, zoom=zoom, title=f"{traj}: Y(t)"), "y")
    else:  # the tracked output (e.g. the carts' s = x1 + x2) against its reference
        outs = {n: dict(r, q=r["x_d"] + r["e"]) for n, r in records.items()}
        for i, e in enumerate(system.errors[:2]):
            save(plots.axis_figure(outs, i, zoom=zoom, title=f"{traj}: {e}(t)", name=e), "xy"[i])
    if "U" in names:
        lim = next(iter(records.values())).get("U_max")  # the limit drawn as +-U_max (None or inf: none)
        if system is None or system.name == "omni":
            save(plots.voltage_figure(records, title=f"{traj}: wheel voltages", U_max=lim), "U")
        else:
            save(plots.voltage_figure(records, title=f"{traj}: inputs", U_max=lim, inputs=system.inputs,
                                      unit=system.input_unit), "U")
    save(plots.error_figure(records, title=f"{traj}: tracking error $\\|e(t)\\|$",
                            t_s=next(iter(records.values())).get("t_s")), "e")
    if "arc" in records and "alpha" in names:
        save(plots.alpha_figure(records["arc"], title=f"{traj}: adaptive parameter $\\tilde\\alpha(t)$"), "alpha")
    return written


def run_simulate(cfg: Config, p: Params, out: str, record_every: int | None = None, progress=None) -> dict:
    """`ukjax simulate`: one rollout; writes metrics.json, trajectory.npz and figures into out.

    progress: None, or a callback(text) called as each stage begins (app/progress.stages).
    Returns the metrics (with 'config' left out).
    """
    say = progress or (lambda text: None)
    say(f"simulating {cfg.n_steps * cfg.step:g} s ({cfg.n_steps} RK4 steps; compiling first)")
    if not cfg.record_every:
        cfg = dataclasses.replace(cfg, record_every=_record_every(None, cfg.n_steps, cfg.sampled and cfg.steps_per_sample))
    res = simulate(cfg, p)
    files.ensure_dir(out)
    files.write_npz(os.path.join(out, "trajectory.npz"), **res.record)
    rec = dict(res.record, t_s=float(p.t_s), U_max=float(p.U_max))
    say("drawing the figures")
    note = (lambda name: messages.info(f"ukjax simulate:       drew {name}")) if progress else None
    import warnings
    with warnings.catch_warnings(), np.errstate(all="ignore"):  # a diverged run's huge values draw quietly
        warnings.simplefilter("ignore", RuntimeWarning)
        write_rollout_figures(out, {cfg.controller: rec}, cfg, note=note)
    files.write_json(os.path.join(out, "metrics.json"), {**res.metrics, "config": config_dict(cfg, p)})
    return res.metrics


def _fingerprint(obj) -> str:
    """Identity of a run's outputs (the folder's run marker): a hash of its resolved configuration."""
    import hashlib
    import json
    return hashlib.sha256(json.dumps(files._jsonable(obj), sort_keys=True).encode()).hexdigest()[:16]


def _itemsize() -> int:
    return 8 if jax.config.jax_enable_x64 else 4


def _record_every(record_every, n_steps: int, steps_per_sample: int = 0) -> int:
    """--record-every checked against the run; None: every held sample of sampled control
    (steps_per_sample, so the record shows what the motor got), else 10, fewer for runs of under
    20 steps."""
    if record_every is None:
        if steps_per_sample and steps_per_sample < n_steps:
            return steps_per_sample
        return max(1, min(10, n_steps // 2))
    if isinstance(record_every, bool) or not isinstance(record_every, int) or record_every < 1:
        raise ValueError(f"--record-every must be an integer >= 1, got {record_every!r}")
    if record_every >= n_steps:
        raise ValueError(f"--record-every {record_every} must be smaller than the run's {n_steps} steps")
    return record_every


def run_simulate_cmd(out, trajectory="circle", controller=None, gains=None, set=None, T=20.0,
                     dt=None, x32=False, gamma="eq51", record_every=None, control_period=None,
                     delay=None, saturation=None, anti_windup=None, overwrite=False, no_progress=False,
                     system=None, law="eq29"):
    """``ukjax simulate``: resolve the flags, check the run, write the outputs, print the metrics.

    Args (the parsed flags): out folder; trajectory; controller (None: the gains file's, else
      arc); gains file; set ("NAME=VALUE" items); T, dt [s] (dt None: the trajectory's default);
      x32 (JAX is configured by cli.py before this runs); gamma; record_every;
      control_period [s], delay [periods], saturation, anti_windup (None: the gains file's
      "hardware" setting, else the default; common.resolve_hardware); overwrite (replace
      another run's outputs in out: files.locked_output); system (a registered system's name);
      law (ARC's adaptive law).
    Raises: ValueError / OSError with a one-line message, before anything is written (and
      before any compute: bad values, a folder held or holding another run, a run too big).
    Outputs appear together: they are written into a staging folder inside out and moved into
    place once all are written (files.OutputFolder.commit).
    """
    system, trajectory = common.resolve_system(system, trajectory, gains)
    # Config first (as before): bad names and numbers of the run are reported before the gains
    cfg = Config(trajectory=trajectory, controller=controller or common.DEFAULT_CONTROLLER, gamma=gamma,
                 T=T, dt=dt, system=system, law=law)
    cfg = dataclasses.replace(cfg, record_every=_record_every(record_every, cfg.n_steps))
    warnings = []  # printed once every check has passed
    ctrl, p = common.resolve_run("simulate", trajectory, controller, gains, set, warnings=warnings,
                                 system=system, law=law)
    hw = common.resolve_hardware(gains, control_period=control_period, delay=delay,
                                 saturation=saturation, anti_windup=anti_windup)
    cfg = dataclasses.replace(cfg, controller=ctrl, **hw)
    if record_every is None and cfg.sampled:  # every held sample by default
        cfg = dataclasses.replace(cfg, record_every=_record_every(None, cfg.n_steps, cfg.steps_per_sample))
    check_run(cfg, p)
    files.check_writable(out)
    from . import budget
    rec_bytes = budget.simulate_bytes(cfg.n_steps, cfg.record_every, _itemsize())
    budget.check(f"simulate ({cfg.n_steps:.3g} steps, a record every {cfg.record_every})", memory=rec_bytes,
                 disk=rec_bytes / budget.RECORD_COPIES, path=out, hint="raise --record-every or --dt, or shorten --T")
    budget.check_steps(cfg.n_steps, "simulate")
    fp = _fingerprint({"config": config_dict(cfg, p), "record_every": cfg.record_every})
    with files.locked_output(out, "simulate", fp, overwrite=overwrite) as folder:
        for msg in warnings:
            messages.warn("simulate", msg)
        with folder.staging() as stage:
            from . import progress
            signals.checkpoint("compute")
            metrics = run_simulate(cfg, p, stage, progress=progress.stages("simulate", 2, progress.wanted(no_progress)))
            folder.commit(stage)
    print(metrics_text(metrics))
    lost = common.lost_message(metrics, cfg, p)
    if lost:
        messages.warn("simulate", lost)
    return 0


#: simulate's summary on stdout: the metrics in groups, in this order (a metric not named here
#: goes under "other"); the units are sweep.UNITS' (the heatmaps' and compare's)
METRIC_GROUPS = (
    ("tracking", ("e_rms", "e_x_rms", "e_y_rms", "e_ss_rms", "e_max")),
    ("voltages", ("U_rms", "U_A_rms", "U_B_rms", "U_C_rms", "U_peak", "U_peak_ss", "U_cmd_peak", "U_tv",
                  "sat_frac", "U_excess2")),
    ("adaptation", ("alpha_max",)),
    ("settling", ("t_settle", "overshoot", "settled")),
    ("flags", ("chattering", "lost", "hardware", "diverged")),
    ("J", ("objective",)),
)


def metrics_text(metrics: dict) -> str:
    """The metrics as a few lines, one group each: ``group  name value unit  name value unit ...``
    (the names as in metrics.json; e_ss_rms and e_max are over t >= t_s)."""
    import re
    from ..sweep import unit_of
    # another system's per-error and per-input metrics (e_s_rms, U_F_rms) join their groups
    extra_e = tuple(k for k in metrics if re.fullmatch(r"e_\w+_rms", k) and k not in METRIC_GROUPS[0][1])
    extra_u = tuple(k for k in metrics if re.fullmatch(r"U_\w+_rms", k) and k not in METRIC_GROUPS[1][1])
    base = [(g, names + (extra_e if g == "tracking" else extra_u if g == "voltages" else ()))
            for g, names in METRIC_GROUPS]
    grouped = {n for _, names in base for n in names}
    groups = base + [("other", tuple(k for k in metrics if k not in grouped and k != "config"))]
    width = max(len(g) for g, _ in groups)
    lines = []
    for group, names in groups:
        cells = []
        for n in names:
            if n not in metrics:
                continue
            v = metrics[n]
            unit = (unit_of(n) or "").replace("$", "").replace("-", "")
            text = str(v) if isinstance(v, bool) or not isinstance(v, (int, float)) else f"{v:.4g}"
            cells.append(f"{n} {text}" + (f" {unit}" if unit and not isinstance(v, bool) else ""))
        if cells:
            lines.append(f"{group:<{width}}  " + "   ".join(cells))
    return "\n".join(lines)


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return str(v)
    return f"{v:.4g}" if abs(v) >= 1e-2 or v == 0 else f"{v:.3e}"


def table2_markdown(table: dict, T: float) -> str:
    """Our Table 2 beside the paper's (circle) and our square results."""
    lines = [f"## Table 2 (T = {T:g} s; paper's T not stated)", "",
             "| metric | ARC (ours) | ARC (paper) | PID (ours) | PID (paper) |", "|---|---|---|---|---|"]
    c = table["circle"]
    for key, label in TABLE_ROWS:
        lines.append(f"| {label} | {_fmt(c['arc'][key])} | {_fmt(PAPER_TABLE2['arc'].get(key))} | "
                     f"{_fmt(c['pid'][key])} | {_fmt(PAPER_TABLE2['pid'].get(key))} |")
    lines += ["", "Square trajectory (eq. 53; the paper gives figures only):", "",
              "| metric | ARC (ours) | PID (ours) |", "|---|---|---|"]
    s = table["square"]
    for key, label in TABLE_ROWS:
        lines.append(f"| {label} | {_fmt(s['arc'][key])} | {_fmt(s['pid'][key])} |")
    return "\n".join(lines) + "\n"


FIG_NUMBERS = {
    "circle": {"path": "fig02", "x": "fig03", "y": "fig04", "U": "fig05", "e": "fig06", "alpha": "fig07"},
    "square": {"path": "fig10", "x": "fig11", "y": "fig12", "e": "fig13"},
}
FIG_CAPTIONS = {
    "fig02": "Trajectory of the robot centre point (circle)", "fig03": "X-axis trajectory of the centre point",
    "fig04": "Y-axis trajectory of the centre point", "fig05": "Control input (wheel voltages)",
    "fig06": "Error comparison, ARC vs PID", "fig07": "Adaptive parameter alpha-tilde(t)",
    "fig08": "Effect of k_a and k_b on alpha_max (ring: the paper's k_a = 2, k_b = 0.1)",
    "fig09": "Effect of k_a and k_b on the tracking error: e_rms, e_ss_rms, e_max (ring: the paper's "
             "gains; star: the best cell)",
    "fig10": "Square trajectory tracking", "fig11": "X-axis trajectory (square)",
    "fig12": "Y-axis trajectory (square)", "fig13": "Tracking error (square)",
}


def reproduce_configs(T=20.0, dt=None):
    """The four runs of Table 2: {(trajectory, controller): (Config, Params)}, paper defaults.

    dt: RK4 step [s]; None takes params.default_dt per trajectory. Records every 10 ms.
    Raises ValueError (before any compute) for a bad T or dt, or t_s >= T.
    """
    runs = {}
    for traj in ("circle", "square"):
        for ctrl in ("arc", "pid"):
            cfg = Config(trajectory=traj, controller=ctrl, T=T, dt=dt)
            cfg = dataclasses.replace(cfg, record_every=max(1, int(round(0.01 / cfg.dt))))
            p = default_params(traj)
            check_run(cfg, p)
            runs[traj, ctrl] = (cfg, p)
    return runs


def reproduce_tables(T=20.0, dt=None, progress=None):
    """Run circle and square with ARC and PID (paper defaults). Returns (table, records, configs).

    dt: RK4 step [s]; None takes params.default_dt per trajectory. Records every 10 ms.
    """
    table, records, cfgs = {}, {}, {}
    runs = reproduce_configs(T, dt)
    for (traj, ctrl), (cfg, p) in runs.items():
        if progress:  # one line per stage on stderr (app/progress.py)
            progress(f"{traj}, {ctrl.upper()}: simulate {cfg.n_steps * cfg.step:g} s")
        res = simulate(cfg, p)
        table.setdefault(traj, {})[ctrl] = res.metrics
        records.setdefault(traj, {})[ctrl] = dict(res.record, t_s=float(p.t_s))
        cfgs[traj] = cfg
    return table, records, cfgs


def fig8_9_markdown(arrays: dict) -> str:
    """Words and numbers for Figs. 8-9 from the k_a x k_b sweep's arrays (axes k_a, k_b)."""
    ka, kb = np.asarray(arrays["k_a"]), np.asarray(arrays["k_b"])
    lines = ["## Figs. 8-9: the adaptive-law gains (sweeps/fig8_9.toml)", "",
             f"{len(ka)} x {len(kb)} grid, k_a in [{ka[0]:g}, {ka[-1]:g}], k_b in [{kb[0]:g}, {kb[-1]:g}] "
             "(log-spaced), circle, ARC. Corner values (k_a, k_b):", "",
             "| metric | (min, min) | (max, min) | (min, max) | (max, max) |", "|---|---|---|---|---|"]
    for name in ("alpha_max", "e_rms", "e_ss_rms", "e_max"):
        a = np.asarray(arrays[name])
        lines.append(f"| {name} | {_fmt(float(a[0, 0]))} | {_fmt(float(a[-1, 0]))} | "
                     f"{_fmt(float(a[0, -1]))} | {_fmt(float(a[-1, -1]))} |")
    a = np.asarray(arrays["alpha_max"])
    d_ka = np.nanmean(np.sign(np.diff(a, axis=0)))
    d_kb = np.nanmean(np.sign(np.diff(a, axis=1)))
    lines += ["", f"alpha_max {'rises' if d_ka > 0 else 'falls'} with k_a (sign agreement {abs(d_ka):.0%}) and "
              f"{'rises' if d_kb > 0 else 'falls'} with k_b (sign agreement {abs(d_kb):.0%}). The paper says "
              "larger k_b and smaller k_a raise alpha_max.", ""]
    return "\n".join(lines)


def run_reproduce_cmd(out, T=20.0, dt=None, x32=False, no_sweep=False, no_progress=False, overwrite=False):
    """``ukjax reproduce``: Table 2, the figures and report.md into ``out``; prints the report's path.

    Args (the parsed flags): out folder; T, dt [s] (dt None: per trajectory); x32 (JAX is
      configured by cli.py before this runs); no_sweep (skip Figs. 8-9).
    Raises: ValueError / OSError with a one-line message, before anything is written.
    """
    runs = reproduce_configs(T, dt)  # bad T, dt or t_s >= T: an error before any compute
    files.check_writable(out)
    from . import budget
    mem = sum(budget.simulate_bytes(c.n_steps, c.record_every, _itemsize()) for c, _ in runs.values())
    budget.check(f"reproduce (T = {T:g} s)", memory=mem, disk=mem / budget.RECORD_COPIES, path=out,
                 hint="shorten --T")
    for c, _ in runs.values():
        budget.check_steps(c.n_steps, "reproduce")
    from . import progress
    # 4 simulations, 2 figure sets, Theorem 1, 4 hardware runs, their figure and the report (+ the sweep)
    stages = progress.stages("reproduce", 12 + (not no_sweep), progress.wanted(no_progress))
    fp = _fingerprint({"T": T, "dt": dt, "dtype": "float64" if jax.config.jax_enable_x64 else "float32",
                       "sweep": not no_sweep})
    with files.locked_output(out, "reproduce", fp, overwrite=overwrite) as folder:
        with folder.staging() as stage:
            signals.checkpoint("compute")
            # the sweep keeps its own folder (its chunks resume); the rest appears together
            run_reproduce(stage, T=T, dt=dt, with_sweep=not no_sweep, progress=stages,
                          sweep_dir=os.path.join(out, "sweep_fig8_9"))
            folder.commit(stage, extra=["sweep_fig8_9"] if not no_sweep else [])
    print(f"wrote {os.path.join(out, 'report.md')}")
    return 0


#: the paper's figure numbers drawn from each trajectory's rollouts (progress lines)
FIG_RANGE = {"circle": "2-7", "square": "10-13"}


def run_reproduce(out: str, T: float = 20.0, dt: float | None = None, with_sweep: bool = True,
                  progress=None, sweep_dir: str | None = None) -> dict:
    """`ukjax reproduce`: Table 2, Figs. 2-7 and 10-13 (8-9 from the k_a x k_b sweep), report.md."""
    t0 = time.perf_counter()
    table, records, cfgs = reproduce_tables(T, dt, progress)
    files.ensure_dir(out)
    files.write_json(os.path.join(out, "table2.json"), table)
    md_table = table2_markdown(table, cfgs["circle"].n_steps * cfgs["circle"].step)
    files.write_text(os.path.join(out, "table2.md"), md_table)
    figs = []
    for traj in ("circle", "square"):
        if progress:
            progress(f"Table 2 and Figs. {FIG_RANGE[traj]} ({traj})" if traj == "circle" else f"Figs. {FIG_RANGE[traj]} ({traj})")
        c = cfgs[traj]
        draw_rollout_figures(out, records[traj], c.trajectory_name, c.n_steps * c.step, "", FIG_NUMBERS[traj])
        figs += list(FIG_NUMBERS[traj].values())
    extra_sections = []
    if with_sweep:
        from .sweep import figs_8_9  # the sweep shell (ukjax/app/sweep.py), imported only when used
        if progress:
            progress("Figs. 8-9: the k_a x k_b sweep")
        res = figs_8_9(out, T=T, dt=cfgs["circle"].step, sweep_dir=sweep_dir, progress=bool(progress))
        extra_sections.append(fig8_9_markdown(res["result"].arrays))
        figs += ["fig08", "fig09"]
    from .bounds import report_markdown as bounds_markdown
    if progress:
        progress("Theorem 1 (bounds --check)")
    extra_sections.append(bounds_markdown(default_params("circle"), "circle"))
    from . import hardware  # "On hardware limits": simulates the shipped tuned gains
    extra_sections.append(hardware.write(out, T=T, progress=progress))
    wall = time.perf_counter() - t0
    lines = ["# ukjax reproduction of Sun et al., UK adaptive robust control of an omnidirectional robot", "",
             f"Generated by `ukjax reproduce` in {wall:.1f} s on {platform.machine()} "
             f"({os.cpu_count()} cores, jax {jax.__version__}, "
             f"{'float64' if jax.config.jax_enable_x64 else 'float32'}), RK4 with dt = {cfgs['circle'].step:g} s "
             f"(circle) and {cfgs['square'].step:g} s (square).", "",
             "Defaults the paper does not give (docs/model.md): T1 = 1.5 N/V, T2 = 38 N s/m, lam = 4 1/s, t_s = 2 s; PID gains as in "
             "ukjax/params.py (chosen by `python -m ukjax.app.pid_tuning`).", "", md_table]
    lines += [s for s in extra_sections if s]
    lines += ["## Figures", ""]
    for f in sorted(figs):
        lines += [f"### {f}: {FIG_CAPTIONS[f]}", "", f"![{f}]({f}.png)", ""]
    files.write_text(os.path.join(out, "report.md"), "\n".join(lines))
    return table
