"""The ``front`` command: flags -> ukjax.front.front_and_evaluate -> front.csv, points/<id>.json,
front.png, summary.json, run.json (issue 32). ``ukjax compare`` of front folders: front_compare.py."""
from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import sys

from .. import front as core
from .. import tune as tune_core
from ..params import default_params
from ..sim import Config, check_run
from . import files, messages
from .common import resolve_hardware, resolve_run
from .report import hardware_dict

CMD = "front"
POINTS_DIR = "points"
ROW_BYTES = 8192  # memory budget per rollout of a generation's batch (not measured: a generous bound)
POINT_RE = re.compile(files.KNOWN_OUTPUTS["points"][0])  # points/pNN.json
#: the flag of each front_and_evaluate argument, for core messages (SettingError)
FLAGS = {"objectives": "--objectives", "generations": "--generations", "runs": "--runs",
         "population": "--population", "box": "--box", "points": "--points", "n_plants": "--robust",
         "noise_seeds": "--noise-seeds", "names": "--params", "reference": "--reference"}


def _flagged(err: tune_core.SettingError) -> ValueError:
    return ValueError(err.render(FLAGS))


def point_id(i: int, n: int) -> str:
    """'p00', 'p01', ... (two digits at least, more for a front of 100 points or more)."""
    return f"p{i:0{max(2, len(str(n - 1)))}d}"


def run(out, objectives=None, trajectory="circle", controller=None, gains=None, set=None, T=20.0, dt=None,
        x32=False, params=None, generations=core.GENERATIONS, runs=None, population=core.POPULATION,
        box=None, points=core.POINTS, robust=None, noise_seeds=None, seed=0, tuned=None,
        control_period=None, delay=None, saturation=None, anti_windup=None, overwrite=False, no_progress=False):
    """``ukjax front``: check everything (bad objectives first), search, write the outputs into out.

    Returns None. Raises ValueError/OSError (one line) for bad input, before any compute."""
    box = tune_core.BOX if box is None else box
    job = _checks(out, objectives, trajectory, controller, gains, set, T, dt, params, generations, runs,
                  population, box, points, robust, noise_seeds, seed, tuned, control_period, delay,
                  saturation, anti_windup)
    cfg, base = job["cfg"], job["base"]
    with files.locked_output(out, CMD, job["fp"], overwrite=overwrite) as folder:
        for msg in job["warnings"]:
            messages.warn(CMD, msg)
        bar = _Bar(generations, not no_progress)
        try:
            rep = core.front_and_evaluate(cfg, base, job["names"], job["objectives"], generations, runs, population,
                                          box, points, robust, noise_seeds, seed, progress=bar)
        except tune_core.SettingError as err:
            raise _flagged(err) from None
        finally:
            bar.close()
        marks = _marks(cfg, base, job, rep)
        with folder.staging() as stage:
            summary = _write_outputs(stage, out, rep, cfg, job, marks, x32)
            with folder.staging() as trash:
                extra = _old_points_aside(out, stage, trash)
                folder.commit(stage, extra=extra)
    _report(out, rep, summary, cfg, points)
    return None


def _old_points_aside(out: str, stage: str, trash: str) -> list:
    """Before the staged files move into place: the point files of the folder's previous run of
    this command (points/pNN.json, ukjax's) go to ``trash``. An emptied points/ is removed, so the
    staged one is renamed into place; one that still holds other files (not ukjax's, kept) gets
    the new point files moved into it instead. Returns commit's extra names."""
    old = os.path.join(out, POINTS_DIR)
    if not os.path.isdir(old) or os.path.islink(old):
        return []
    for name in os.listdir(old):
        if POINT_RE.fullmatch(name) and os.path.isfile(os.path.join(old, name)):
            os.replace(os.path.join(old, name), os.path.join(trash, name))
    if not os.listdir(old):
        os.rmdir(old)
        return []
    new = os.path.join(stage, POINTS_DIR)
    for name in sorted(os.listdir(new)):
        os.replace(os.path.join(new, name), os.path.join(old, name))
    os.rmdir(new)
    return [POINTS_DIR]


class _Bar:
    """A tqdm bar on stderr (generations), only when stderr is a terminal."""

    def __init__(self, total: int, enabled: bool = True):
        from .progress import tqdm_bar
        self.bar = tqdm_bar(total, CMD, "gen", enabled)

    def __call__(self, g: int, n_ok: int) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(f"feasible={n_ok}", refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _checks(out, objectives, trajectory, controller, gains, set, T, dt, params, generations, runs, population,
            box, points, robust, noise_seeds, seed, tuned, control_period, delay, saturation, anti_windup) -> dict:
    """Every check of the flags before any compute (ValueError / OSError, one line)."""
    try:
        objectives = core.parse_objectives(objectives)  # first: a bad --objectives is the likeliest mistake
        core.check_settings(generations, runs, population, box, points)
    except tune_core.SettingError as err:
        raise _flagged(err) from None
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 63:
        raise ValueError(f"--seed must be an integer in 0..2^63-1, got {seed!r}")
    if robust is not None and robust < 1:
        raise ValueError(f"--robust must be >= 1, got {robust}")
    warnings = []
    ctrl, base = resolve_run(CMD, trajectory, controller, gains, set, warnings=warnings)
    try:
        names = tune_core.tuned_names(common_params(params), ctrl)
        tune_core.check_noise_seeds(noise_seeds, base)
    except tune_core.SettingError as err:
        raise _flagged(err) from None
    hw = resolve_hardware(gains, control_period=control_period, delay=delay, saturation=saturation,
                          anti_windup=anti_windup)
    cfg = Config(trajectory=trajectory, controller=ctrl, T=T, dt=dt, **hw)
    check_run(cfg, base)
    tune_core.check_start(base, names)
    tuned_p = None
    label = "--tuned"
    if tuned is None:  # the shipped tune result of this very setting, when there is one
        tuned = _shipped_tuned(trajectory, ctrl, hw, base)
        label = f"shipped {tuned}"
    if tuned is not None:  # tune's single-objective result, marked on front.png
        t_ctrl, t_p = resolve_run(CMD, trajectory, None, tuned, None, warn_unused=False)
        if t_ctrl != ctrl:
            raise ValueError(f"--tuned {tuned!r} is a {t_ctrl} gains file, but the front is for {ctrl}")
        tuned_p = base._replace(**{n: getattr(t_p, n) for n in tune_core.TUNABLE[ctrl]})
        tuned = os.path.abspath(tuned) if os.path.exists(tuned) else tuned
    files.check_writable(out)
    from . import budget
    budget.check_steps(cfg.n_steps, CMD)
    # a generation's rollouts run as one batch: a carry per row and its temporaries (a margin of
    # ROW_BYTES / CARRY_BYTES = 32 over tune's per-step carry bound), and the nominal record
    n_rows = len(core.scalarisation_weights(len(objectives), runs)) * population * (robust or 1) * (noise_seeds or 1)
    budget.check(f"front ({n_rows} rollouts per generation)",
                 memory=n_rows * (ROW_BYTES + tune_core.DELAY_BYTES * int(cfg.delay))
                 + budget.simulate_bytes(cfg.n_steps, 10),
                 hint="fewer --runs, --population, --robust or --noise-seeds")
    from .report import _fingerprint, config_dict
    fp = _fingerprint({"config": config_dict(cfg, base), "params": list(names), "objectives": list(objectives),
                       "generations": generations, "runs": runs, "population": population, "box": box,
                       "points": points, "robust": robust, "noise_seeds": noise_seeds, "seed": seed,
                       "tuned": tuned})
    return {"cfg": cfg, "base": base, "names": names, "ctrl": ctrl, "objectives": objectives,
            "warnings": warnings, "fp": fp, "tuned": tuned, "tuned_p": tuned_p, "tuned_label": label, "robust": robust,
            "noise_seeds": noise_seeds, "seed": seed, "generations": generations, "runs": runs,
            "population": population, "box": box, "points": points}


def _shipped_tuned(trajectory, ctrl, hw, base):
    """The name of the shipped gains file (ukjax/gains, `ukjax tune` results) tuned for this
    trajectory, controller, hardware, voltage limit and noise, or None: marked by default."""
    from .. import specs
    for path in sorted(specs._gains_folder().glob("*.json")):
        try:
            with open(path, encoding="utf-8") as f:
                g = json.load(f)
            params = g.get("params", {})
            same = (g.get("controller") == ctrl and g.get("trajectory") == trajectory
                    and g.get("hardware") == {**hw, "control_period": float(hw["control_period"])}
                    and all(float(params.get(k, getattr(default_params(trajectory), k))) == float(getattr(base, k))
                            for k in ("U_max", "noise_q", "noise_v")))
        except (OSError, ValueError, TypeError, AttributeError):
            continue
        if same:
            return path.stem
    return None


def common_params(spec):
    """--params 'k_c, k_a' -> ('k_c', 'k_a'); None: the controller's default gains (as tune)."""
    from .tune import parse_params
    return parse_params(spec)


def _marks(cfg, base, job, rep) -> list:
    """The reference gain sets drawn on front.png and placed in summary.json, [(label, metrics)]:
    the start (the default gains, or the --gains / --set ones), the default gains when the start
    is not them, for ARC the paper's gains (params' ARC defaults are the paper's), and tune's
    single-objective result (--tuned). Each keeps the run's plant and hardware."""
    ref = default_params(cfg.trajectory_name)
    gains = tune_core.TUNABLE[cfg.controller]
    is_default = all(float(getattr(base, n)) == float(getattr(ref, n)) for n in gains)
    paper = "paper's gains" if cfg.controller == "arc" else None
    if is_default:
        out = [("default = " + paper if paper else "default gains", rep.start)]
    else:
        p = base._replace(**{n: getattr(ref, n) for n in gains})
        out = [("start (--gains / --set)", rep.start),
               ("default = " + paper if paper else "default gains", core.nominal_metrics(cfg, p))]
    if job["tuned_p"] is not None:
        out.append((f"tune's result ({job['tuned_label']})", core.nominal_metrics(cfg, job["tuned_p"])))
    return out


def front_csv(rep, objectives) -> str:
    """front.csv: point, the gains, every metric of the nominal run under its own name, mean_*
    (over the training batch) when there is one, rank."""
    from ..sim import METRIC_NAMES
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    metrics = ["objective", *METRIC_NAMES]
    means = ([f"mean_{o}" for o in objectives] + ["mean_chattering", "mean_lost"]) if rep.mean is not None else []
    w.writerow(["point", *rep.names, *metrics, *means, "rank"])
    n = len(rep.points)
    for i, (p, m) in enumerate(zip(rep.points, rep.nominal)):
        row = [point_id(i, n), *(repr(float(getattr(p, g))) for g in rep.names)]
        row += [int(m[k]) if isinstance(m[k], bool) else repr(float(m[k])) for k in metrics]
        if rep.mean is not None:
            row += [repr(float(v)) for v in rep.mean[i]] + [repr(float(v)) for v in rep.mean_flags[i]]
        w.writerow(row + [int(rep.ranks[i])])
    return buf.getvalue()


def _with_unit(name: str) -> str:
    """'e_ss_rms [m]' (the units of sweep.UNITS); a name without one stays as it is."""
    from ..sweep import UNITS
    unit = UNITS.get(name)
    return f"{name} [{unit.replace('$^2$', '^2')}]" if unit and unit != "-" else name


def _write_outputs(stage, out, rep, cfg, job, marks, x32) -> dict:
    from . import plots
    from .tune import gains_file
    objectives = rep.objectives
    path = lambda name: os.path.join(stage, name)  # noqa: E731
    n = len(rep.points)
    ids = [point_id(i, n) for i in range(n)]
    files.write_text(path("front.csv"), front_csv(rep, objectives))
    os.mkdir(path(POINTS_DIR))
    for pid, p in zip(ids, rep.points):
        files.write_json(os.path.join(stage, POINTS_DIR, f"{pid}.json"), gains_file(cfg, p, rep.names))
    front_vals = rep.values
    placed = []
    for label, m in marks:
        v = [float(m[o]) for o in objectives]
        feasible = not (m["chattering"] or m["lost"] or m["diverged"])
        placed.append({"label": label, "values": dict(zip(objectives, v)), "chattering": bool(m["chattering"]),
                       "lost": bool(m["lost"]), "objective": float(m["objective"]),
                       "position": core.position(v, front_vals, feasible) if n else "no front"})
    knee = ids[rep.knee] if n else None
    summary = {
        "objectives": list(objectives), "points": n, "ids": ids,
        "hypervolume": rep.hypervolume,
        "reference": dict(zip(objectives, map(float, rep.reference))),
        "reference_rule": (f"{core.REF_MARGIN:g} x the largest value of each objective over the front's points "
                           "and the start's nominal run (chattering or not); the hypervolume is the volume "
                           "the front dominates below it, in the objectives' own units"),
        "knee": knee, "knee_values": dict(zip(objectives, map(float, rep.values[rep.knee]))) if n else None,
        "knee_rule": "the point closest to the ideal point once each objective's log is scaled to [0, 1] over the front",
        "marks": placed,
        "search": {"candidates": int(len(rep.archive.violation)), "feasible": rep.n_feasible,
                   "nondominated_feasible": rep.archive_front, "dropped_on_nominal_rerun": rep.dropped,
                   "rollouts": rep.rollouts, "rollouts_per_candidate": rep.n_rows,
                   "seconds": rep.archive.seconds},
        "front_by": ("the nominal objectives" if rep.mean is None else
                     "the mean objectives over the training batch (mean_* columns); rank: Pareto rank of "
                     "the nominal columns among the points"),
    }
    files.write_json(path("summary.json"), summary)
    run_info = {"command": CMD, "trajectory": cfg.trajectory_name, "controller": cfg.controller,
                "gains_searched": list(rep.names), "objectives": list(objectives),
                "T": cfg.n_steps * cfg.step, "dt": cfg.step, "dtype": "float32" if x32 else "float64",
                "generations": job["generations"], "runs": int(rep.weights.shape[0]),
                "population": job["population"], "box": job["box"], "points_asked": job["points"],
                "robust": job["robust"], "noise_seeds": job["noise_seeds"], "seed": job["seed"],
                "tuned": job["tuned"], "weights": rep.weights,
                "method": (f"{rep.weights.shape[0]} evosax CMA_ES runs (population {job['population']} each) "
                           f"evaluated as one batch per generation, run k minimising sum_i w_ki log(max(f_i, "
                           f"{core.FLOOR:g})) over log(gains) - log(start) within +-log(box) = "
                           f"+-{math.log(job['box']):.4g}; chattering, lost or diverged candidates ranked last "
                           f"({core.INFEASIBLE:g} + how far from feasible)"),
                "start": {g: float(getattr(rep.base, g)) for g in rep.names},
                "hardware": hardware_dict(cfg),
                "plant_distribution": tune_core.PlantDistribution()._asdict() if job["robust"] else None}
    files.write_json(path("run.json"), run_info)
    what = (f"{cfg.controller.upper()} on the {cfg.trajectory_name}"
            + (f", U_max {float(rep.base.U_max):g} V" if math.isfinite(float(rep.base.U_max)) else "")
            + (f", Tc {1e3 * cfg.control_period:g} ms, delay {cfg.delay}" if cfg.sampled else ""))
    fig = plots.front_figure([(what, rep.values, ids, knee)], [_with_unit(o) for o in objectives],
                             marks=[(m["label"], [m["values"][o] for o in objectives], m["position"]) for m in placed],
                             title=f"Pareto front: {what} ({n} points)")
    files.save_figure(fig, path("front.png"))
    return summary


def _report(out, rep, summary, cfg, points=core.POINTS) -> None:
    objs = rep.objectives
    n = summary["points"]
    if n:
        kv = ", ".join(f"{o}={summary['knee_values'][o]:.4g}" for o in objs)
        pos = "; ".join(f"{m['label']}: {m['position']}" + (" (chattering)" if m["chattering"] else "")
                        + (" (lost)" if m["lost"] else "") for m in summary["marks"])
        print(f"front of {n} points ({', '.join(objs)}): hypervolume {rep.hypervolume:.4g} (reference "
              + ", ".join(f"{v:.4g}" for v in rep.reference) + f"), knee {summary['knee']} ({kv}); {pos}; "
              f"wrote {os.path.join(out, 'front.csv')}")
    else:
        print(f"front: no feasible candidate (all {len(rep.archive.violation)} chattered, were lost or diverged); "
              f"wrote {os.path.join(out, 'front.csv')}")
    want = min(points, core.MIN_POINTS)
    if n < want:
        messages.warn(CMD, f"only {n} non-dominated feasible point{'s' if n != 1 else ''} found (asked for "
                           f"{points}); try more --generations or a larger --box")
