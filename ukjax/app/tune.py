"""The ``tune`` command: flags -> ukjax.tune.tune_and_evaluate -> gains.json, history.csv,
loss.png, compare.png/.csv/.md (app/compare.py's, before and after), summary.json, run.json; the progress bar; the comparison table of several
tune runs (``python -m ukjax.app.tune OUT RUN_DIR...``)."""
from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
from typing import Optional, Sequence

import numpy as np

from .. import tune as core
from ..objective import Weights, describe
from ..params import Params, default_params
from ..sim import Config, check_run
from . import common, compare, files, messages, signals
from .common import resolve_hardware, resolve_run, resolve_system
from .report import hardware_dict

CMD = "tune"
#: the flag of each tune_and_evaluate argument, for core messages (SettingError)
FLAGS = {"steps": "--steps", "lr": "--lr", "n_plants": "--robust", "flavour": "--worst",
         "mode": "--grad", "names": "--params", "method": "--method", "population": "--population",
         "box": "--box", "noise_seeds": "--noise-seeds"}


def parse_params(spec: Optional[str]) -> Optional[tuple]:
    """--params 'k_c, k_a' -> ('k_c', 'k_a'); None stays None (the controller's default gains)."""
    if spec is None:
        return None
    return tuple(s.strip() for s in spec.split(",") if s.strip())


def _flagged(err: core.SettingError) -> ValueError:
    return ValueError(err.render(FLAGS))


def gains_file(cfg: Config, p: Params, names: Sequence[str]) -> dict:
    """gains.json: the controller's gains and every value that differs from the defaults.

    Loadable by ``ukjax simulate --gains``; the non-default plant or initial-state values (from
    --set or --gains) are included so simulate runs the same plant.
    """
    traj = cfg.trajectory_name
    ref = default_params(traj, system=cfg.system)
    keep = {f: float(v) for f, v in p._asdict().items()
            if f in core.TUNABLE[cfg.controller] or float(v) != float(getattr(ref, f))}
    extra = {} if cfg.system.name == "omni" else {"system": cfg.system.name}
    return {"controller": cfg.controller, "trajectory": traj, **extra, "params": keep,
            "tuned": list(names), "T": cfg.n_steps * cfg.step, "dt": cfg.step, "hardware": hardware_dict(cfg)}


def history_csv(hist: core.History, names: Sequence[str]) -> str:
    """history.csv: one row per evaluated step (diverged: training rollouts left out of the loss)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["step", "objective", *names, "grad_norm", "skipped", "diverged", "time_s", "note"])
    for i in range(len(hist.step)):
        w.writerow([int(hist.step[i]), repr(float(hist.objective[i])),
                    *(repr(float(v)) for v in hist.theta[i]), repr(float(hist.grad_norm[i])),
                    int(bool(hist.skipped[i])), int(hist.diverged[i]), f"{hist.time_s[i]:.3f}", hist.note[i]])
    return buf.getvalue()


def summary_dict(rep: core.TuneReport) -> dict:
    """summary.json: before/after metrics, the gradient at the start, the objective, the
    training rollouts left out of the loss per step (diverged), the gradient check
    (gradient_informative and its measurements), the method that ran and why, and the tuning's
    rollout budget."""
    h = rep.result.history
    check = rep.gradient_check
    return {
        "before": {"nominal": rep.before.nominal, "held_out": rep.before.held_out},
        "after": {"nominal": rep.after.nominal, "held_out": rep.after.held_out},
        "gradient": {n: float(g) for n, g in zip(rep.names, rep.gradient)},
        "objective": describe(Weights()),
        "diverged": {"plants": _training_rollouts(rep), "per_step": [int(d) for d in h.diverged],
                     "steps_with_diverged": int(np.sum(np.asarray(h.diverged) > 0))},
        # the flags of the nominal run, and the fraction of held-out plants flagged
        "flags": {when: {f: {"nominal": bool(ev.nominal[f]), "held_out_fraction": float(ev.held_out[f])}
                         for f in ("lost", "chattering")}
                  for when, ev in (("before", rep.before), ("after", rep.after))},
        "gradient_informative": None if check is None else bool(check.informative),
        "gradient_check": None if check is None else check.as_dict(),
        "method": rep.method,
        "method_reason": rep.method_reason,
        "rollouts": int(rep.rollouts),
    }


def _training_rollouts(rep: core.TuneReport) -> int:
    """Rollouts per evaluation of the training loss: plants x noise seeds."""
    return (rep.n_plants or 1) * (rep.noise_seeds or 1)


def run_dict(rep: core.TuneReport, cfg: Config, x32: bool, steps: int, lr: float, worst: str, seed: int) -> dict:
    """run.json: the settings and how the run went."""
    res = rep.result
    theta0 = [float(getattr(rep.base, n)) for n in rep.names]
    extra = {} if cfg.system.name == "omni" else {"system": cfg.system.name}
    if cfg.law != "eq29":
        extra["law"] = cfg.law
    run = {"trajectory": cfg.trajectory_name, "controller": cfg.controller, **extra, "tuned": list(rep.names),
           "T": cfg.n_steps * cfg.step, "dt": cfg.step, "dtype": "float32" if x32 else "float64",
           "steps": steps, "steps_run": int(res.history.step[-1]), "lr": lr,
           "robust": rep.n_plants, "worst": worst if rep.n_plants else None, "seed": seed,
           "gradient_mode": rep.mode, "best_step": res.best_step, "stop_reason": res.stop_reason,
           "skipped_steps": int(np.sum(res.history.skipped)),
           "method": rep.method, "population": rep.population, "box": rep.box,
           "optimizer": (f"optax.apply_if_finite(chain(clip_by_global_norm({core.CLIP_NORM}), adam(lr)), "
                         f"max_consecutive_errors={core.MAX_BAD_STEPS}) on log(gains)" if rep.method == "gradient" else
                         f"evosax CMA_ES(population_size={rep.population}) on log(gains) - log(start) within "
                         f"+-log(box) = +-{math.log(rep.box):.4g} (outside: J at the clipped point + "
                         f"(|J_start| + 1) |z - clip(z)|^2), initial std {core.CMA_SIGMA:.4g} log(box)"),
           "remat_every": core.remat_for(cfg, rep.mode, _training_rollouts(rep)),  # as tune ran it
           "noise_seeds": rep.noise_seeds,
           "plant_distribution": rep.dist._asdict(), "sampled": list(core.sampled_fields(rep.base)),
           "held_out": core.N_HELD_OUT, "cvar_fraction": core.CVAR_FRACTION,
           "start": {n: v for n, v in zip(rep.names, theta0)},
           "seconds": float(res.history.time_s[-1]), "hardware": hardware_dict(cfg)}
    run["dt_check"] = rep.dt_check
    # not part of J (RMS voltages hide short spikes): the peak wheel voltage on the nominal plant,
    # from the recorded grid (every RECORD_EVERY steps)
    run["U_peak"] = {name: float(np.max(np.abs(ev.record["U"]))) if ev.record is not None else None
                     for name, ev in (("before", rep.before), ("after", rep.after))}
    return run


class _Bar:
    """A tqdm bar on stderr, only when stderr is a terminal (and tqdm is installed)."""

    def __init__(self, total: int, enabled: bool = True):
        from .progress import tqdm_bar
        self.bar = tqdm_bar(total, CMD, "step", enabled)

    def write(self, text: str) -> None:
        """A progress line above the bar (only while the bar is shown)."""
        if self.bar is not None:
            self.bar.write(f"ukjax {CMD}: {text}", file=sys.stderr)

    def __call__(self, k: int, loss: float) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(f"J={loss:.4g}", refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run(out, trajectory="circle", controller=None, gains=None, set=None, T=20.0, dt=None, x32=False,
        params=None, steps=100, lr=0.05, robust=None, worst="mean", grad="auto", seed=0,
        method="auto", population=None, box=None, noise_seeds=None,
        control_period=None, delay=None, saturation=None, anti_windup=None, overwrite=False,
        no_progress=False, devices=None, distributed=False, coordinator=None, num_processes=None,
        process_id=None, init_timeout=None, system=None, law="eq29"):
    """``ukjax tune``: check everything, tune, write the outputs into ``out``.

    The arguments are the parsed flags (controller None: the gains file's, else arc; dt None:
    the trajectory's default; the hardware settings None: the gains file's, else the defaults,
    common.resolve_hardware; system, law: the registered system and ARC's adaptive law).
    gains.json records the hardware it was tuned under.

    Returns None, or 1 when tuning stopped before any usable step (nothing was tuned).
    Raises ValueError/OSError (one line) for bad input, before anything is written.

    devices: CPU host devices per process (set by cli.py before JAX starts; checked here).
    distributed: one of several processes running this same command (app/distributed.py): the
    --robust plants are split over the devices of every process and the loss (so the gradient)
    is reduced across them; process 0 alone holds the folder and writes; a refusal of any
    process stops every process with the same line. SIGTERM stops the run (nothing written, 143).
    """
    import contextlib

    from . import distributed as dist

    dist.check_flags(distributed, coordinator, num_processes, process_id, init_timeout)
    with dist.on_sigterm(distributed), contextlib.ExitStack() as stack:
        if distributed:
            dist.initialize(CMD, coordinator, num_processes, process_id, init_timeout=init_timeout)
        writer = dist.process_index() == 0
        err = folder = job = None
        try:
            box = core.BOX if box is None else box
            job = _checks(out, trajectory, controller, gains, set, T, dt, params, steps, lr, robust, worst, grad,
                          seed, control_period, delay, saturation, anti_windup, devices, distributed, writer,
                          method, population, box, noise_seeds, system, law)
            if writer:
                folder = stack.enter_context(files.locked_output(out, CMD, job["fp"], overwrite=overwrite))
        except (ValueError, OSError) as e:
            err = e
        dist.settle(err)  # every process goes on, or every process stops with the same line
        cfg, base, names, ctrl = job["cfg"], job["base"], job["names"], job["ctrl"]
        for msg in job["warnings"] if writer else ():
            messages.warn(CMD, msg)
        bar = _Bar(steps + 1, writer and not no_progress)

        def progress(k, loss):
            signals.checkpoint("compute")
            bar(k, loss)
            if k == 1 and writer:
                _import_aside("ukjax.app.plots")
            if dist.preempted(k):  # SIGTERM in any process: every process stops at this step
                raise dist.Terminated("nothing written")

        try:
            rep = core.tune_and_evaluate(cfg, base, names, steps, lr, robust, worst, grad, seed, progress=progress,
                                         method=method, population=population, box=box, noise_seeds=noise_seeds,
                                         stage=bar.write)
        except (ValueError, RuntimeError) as e:
            if not distributed or isinstance(e, dist.PeerLost):
                raise
            dist.abandon(f"ukjax {CMD}: error: lost contact with another process ({messages.one_line(e)}); "
                         "nothing written")
        finally:
            bar.close()
        res = rep.result
        check = rep.gradient_check  # a start with no finite J: the line below says so, alone
        if writer and check is not None and not check.informative and math.isfinite(check.objective):
            messages.warn(CMD, f"the gradient is not informative here: {rep.gradient_check.reason}; "
                               + ("tuned with CMA-ES" if rep.method == "cmaes" else "following it anyway (--method gradient)")
                               + " (summary.json: gradient_check)")
        finite_steps = int(np.sum(~np.asarray(res.history.skipped, bool)[1:]))
        tried = len(res.history.step) > 1  # --steps 0 only evaluates the start: that is not a failure
        if res.best_step == 0 and (res.stop_reason or (tried and not finite_steps)):  # nothing usable came out
            why = res.stop_reason or f"no step after the start was usable ({len(res.history.step) - 1} skipped)"
            print(f"ukjax {CMD}: {why}; the start J = {rep.before.nominal['objective']:.5g} "
                  "was not improved and no gains were written", file=sys.stderr)
            return 1
        err = None
        if writer:
            if bar.bar is not None:
                messages.info(f"ukjax {CMD}: writing gains.json, history.csv, summary.json and the figures")
            try:
                with folder.staging() as stage:
                    report = _write_outputs(stage, out, rep, cfg, ctrl, names, x32, steps, lr, robust, worst, seed,
                                            job["processes"])
                    folder.commit(stage)
                report()  # "wrote ...": once it is so
            except (ValueError, OSError) as e:
                err = e
        dist.settle(err)
    return None


#: the most --steps and --population taken: far beyond any tune that ends
MAX_STEPS = 10 ** 6
MAX_POPULATION = 2 ** 16


def _checks(out, trajectory, controller, gains, set, T, dt, params, steps, lr, robust, worst, grad, seed,
            control_period, delay, saturation, anti_windup, devices, distributed, writer,
            method="auto", population=None, box=core.BOX, noise_seeds=None, system="omni", law="eq29") -> dict:
    """Every check of the flags before anything is written (ValueError / OSError, one line); the
    folder's checks and the memory budget on the writing process only."""
    import jax
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 63:
        raise ValueError(f"--seed must be an integer in 0..2^63-1, got {seed!r}")
    if isinstance(steps, int) and steps > MAX_STEPS:
        raise ValueError(f"--steps must be at most {MAX_STEPS}, got {steps}")
    if isinstance(population, int) and population > MAX_POPULATION:
        raise ValueError(f"--population must be at most {MAX_POPULATION} candidates, got {population}")
    try:
        core.check_settings(steps, lr, robust, worst, grad, method, population, box)
    except core.SettingError as err:
        raise _flagged(err) from None
    warnings = []  # printed once every check has passed
    system, trajectory = resolve_system(system, trajectory, gains)
    ctrl, base = resolve_run(CMD, trajectory, controller, gains, set, warnings=warnings, system=system, law=law)
    try:
        names = core.tuned_names(parse_params(params), ctrl)
        core.check_noise_seeds(noise_seeds, base)
    except core.SettingError as err:
        raise _flagged(err) from None
    hw = resolve_hardware(gains, control_period=control_period, delay=delay, saturation=saturation,
                          anti_windup=anti_windup)
    cfg = Config(trajectory=trajectory, controller=ctrl, T=T, dt=dt, system=system, law=law,
                 **hw)  # reverse mode: core.remat_steps
    check_run(cfg, base)
    core.check_start(base, names)
    local = jax.local_devices()
    if devices is not None and not (1 <= devices <= len(local) and (devices == len(local) or local[0].platform == "cpu")):
        raise ValueError(f"--devices must be between 1 and {len(local)} (the devices of this process), got {devices}")
    n_dev = jax.device_count()
    if distributed and method == "cmaes":
        raise ValueError("--distributed runs the gradient only: CMA-ES (and the gradient check) run in one process")
    if distributed and robust is None:
        raise ValueError("--distributed needs --robust N: the nominal plant alone is one rollout, nothing to split")
    if distributed and robust % n_dev:
        raise ValueError(f"--distributed: --robust {robust} must be a multiple of the {n_dev} devices of all "
                         "processes, so that every device holds as many plants")
    from . import budget
    from .report import _fingerprint, config_dict
    if writer:
        files.check_writable(out)
        # a checkpointed reverse pass keeps a carry per step or chunk and training plant
        # (core.remat_bytes, with a margin of 4; forward mode keeps none), plus the record of the
        # nominal evaluation (as simulate)
        n_train = (robust or 1) * (noise_seeds or 1)
        kept = 0 if core.grad_mode(grad, robust) == "forward" else 4 * core.remat_bytes(cfg, n_train)
        budget.check(f"tune --robust {robust}" if robust else "tune",
                     memory=kept + budget.simulate_bytes(cfg.n_steps, core.RECORD_EVERY),
                     hint="fewer --robust plants or a shorter --T")
    budget.check_steps(cfg.n_steps, "tune")
    fp = _fingerprint({"config": config_dict(cfg, base), "params": list(names), "steps": steps, "lr": lr,
                       "robust": robust, "worst": worst, "grad": grad, "seed": seed,
                       "method": method, "population": population, "box": box, "noise_seeds": noise_seeds})
    split = robust is not None and n_dev > 1 and robust % n_dev == 0
    processes = {"processes": jax.process_count(), "devices": n_dev,
                 "plants_per_process": ([robust * jax.local_device_count() // n_dev] * jax.process_count()
                                        if split else [robust] * jax.process_count())}
    return {"cfg": cfg, "base": base, "names": names, "ctrl": ctrl, "warnings": warnings, "fp": fp,
            "processes": processes}


def _import_aside(module: str) -> None:
    """Import ``module`` (matplotlib, 0.5-0.9 s) in a daemon thread while the tuning steps run:
    they hold the GIL only between XLA calls, so the import costs the critical path little; a
    later ``import`` waits for it (the import lock)."""
    import importlib
    import threading
    threading.Thread(target=importlib.import_module, args=(module,), name="ukjax-import", daemon=True).start()


def _write_outputs(stage, out, rep, cfg, ctrl, names, x32, steps, lr, robust, worst, seed, processes=None):
    """Write the outputs into the staging folder; returns what prints the summary line and the
    warnings (after the commit: "wrote" is said of files in place)."""
    from . import plots
    res = rep.result
    run_info = run_dict(rep, cfg, x32, steps, lr, worst, seed)
    if processes is not None:  # how the training plants were split (several processes: the evidence)
        run_info["processes"] = processes
    path = lambda name: os.path.join(stage, name)  # noqa: E731
    files.write_text(path("history.csv"), history_csv(res.history, names))
    what = (f"{ctrl} on the {cfg.trajectory_name}" + (f", {robust} plants ({worst})" if robust is not None else "")
            + (f", {rep.noise_seeds} noise seeds" if rep.noise_seeds else ""))
    files.save_figure(plots.tune_loss_figure(res.history.step, res.history.objective, res.history.skipped,
                                             res.best_step, title=f"tuning {what}"), path("loss.png"), crop=False)
    # before and after, as `ukjax compare` draws and tabulates runs: compare.png, .csv, .md
    compare.write_files(stage, compare.tune_report_runs(rep, cfg), title=f"{what}: before and after tuning",
                        heading=f"Before and after tuning: {what} (nominal plant)")
    files.write_json(path("run.json"), run_info)
    files.write_json(path("gains.json"), gains_file(cfg, rep.params, names))
    summary = summary_dict(rep)
    files.write_json(path("summary.json"), summary)
    return lambda: _report(out, rep, cfg, res, run_info, summary)


def _report(out, rep, cfg, res, run_info, summary):
    """The summary line and the warnings of a tune, once its outputs are in place."""
    b, a = summary["before"], summary["after"]
    peak = run_info["U_peak"]["after"]
    print(f"objective nominal {b['nominal']['objective']:.5g} -> {a['nominal']['objective']:.5g}, "
          f"held-out {b['held_out']['objective']:.5g} -> {a['held_out']['objective']:.5g} "
          f"({rep.method}: best {'generation' if rep.method == 'cmaes' else 'step'} {res.best_step} of "
          f"{run_info['steps_run']}"
          + ((f"; peak wheel voltage {peak:.4g} V" if cfg.system.input_unit == "V"
              else f"; peak input {peak:.4g} {cfg.system.input_unit}") if peak is not None else "")
          + ("; no step improved on the start: gains.json holds the starting gains"
             if res.best_step == 0 and len(res.history.step) > 1 else "")
          + f"); wrote {os.path.join(out, 'gains.json')}")
    n_div = summary["diverged"]["steps_with_diverged"]
    if n_div:
        messages.warn(CMD, f"in {n_div} of {len(res.history.step)} steps some training rollouts diverged and "
                           f"were left out of the loss (the diverged column of history.csv)")
    rel = rep.dt_check["after"]["rel_diff"]
    if rel > core.DT_CHECK_TOL:
        messages.warn(CMD, f"the tuned objective changes by {100 * rel:.2g}% when dt is halved: the gains are "
                           f"close to what RK4 at dt = {cfg.step:g} s can resolve (see run.json)")
    if res.stop_reason:
        messages.warn(CMD, f"{res.stop_reason} (see the note column of history.csv)")
    lost = common.lost_message(a["nominal"], cfg, rep.params)
    if lost:
        messages.warn(CMD, f"with the tuned gains {lost}")
    if not math.isfinite(float(rep.params.U_max)) and a["nominal"]["U_peak"] > common.UNLIMITED_PEAK_WARN_V:
        messages.warn(CMD, f"the tuned gains peak at {a['nominal']['U_peak']:.4g} V on a wheel and the run has no "
                           f"voltage limit; to tune for a real motor add --set U_max=V")


# --- tuned ARC vs tuned PID (README table and figure) ---

COMPARE_KEYS = ("objective", "e_rms", "e_ss_rms", "e_max", "U_A_rms", "U_B_rms", "U_C_rms", "alpha_max")


def _read_json(path: str):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except OSError as err:
        raise OSError(f"cannot read {path!r}: {err.strerror or err}") from None
    except ValueError as err:
        raise ValueError(f"{path!r} is not valid JSON: {str(err).splitlines()[0]}") from None


def comparison_rows_from(runs) -> list:
    """(label, nominal metrics, held-out metrics) for each (summary, run) pair of tune outputs:
    its untuned start ('before') and its result ('after'); a start shared by several runs is
    listed once."""
    rows, seen = [], set()
    for s, r in runs:
        what = f"{r['trajectory']} {r['controller'].upper()}"
        robust = f", robust {r['robust']} {r['worst']}" if r.get("robust") else ""
        key = (r["trajectory"], r["controller"], json.dumps(s["before"]["nominal"], sort_keys=True))
        if key not in seen:
            seen.add(key)
            rows.append((f"{what} default", s["before"]["nominal"], s["before"]["held_out"]))
        rows.append((f"{what} tuned{robust}", s["after"]["nominal"], s["after"]["held_out"]))
    return rows


def comparison_rows(run_dirs: Sequence[str]) -> list:
    """comparison_rows_from the summary.json and run.json of each tune output folder."""
    return comparison_rows_from([(_read_json(os.path.join(d, "summary.json")), _read_json(os.path.join(d, "run.json")))
                                 for d in run_dirs])


def comparison_markdown(rows) -> str:
    """A markdown table of comparison rows (nominal plant; last column: held-out mean J)."""
    head = ["run", "J", "e RMS [m]", "e_ss RMS [m]", "e_max [m]", "U_A [V]", "U_B [V]", "U_C [V]",
            "alpha_max", "J held-out"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    fmt = lambda v: f"{v:.4g}" if abs(v) >= 1e-2 or v == 0 else f"{v:.2e}"  # noqa: E731
    for label, m, h in rows:
        lines.append("| " + " | ".join([label] + [fmt(m[k]) for k in COMPARE_KEYS] + [fmt(h["objective"])]) + " |")
    return "\n".join(lines) + "\n"


def write_comparison(run_dirs: Sequence[str], out: str) -> str:
    """comparison.md and comparison.png in ``out`` from several tune output folders."""
    rows = comparison_rows(run_dirs)
    files.ensure_dir(out)
    md = comparison_markdown(rows)
    files.write_text(os.path.join(out, "comparison.md"), md)
    from . import plots
    files.save_figure(plots.tune_comparison_figure([(lbl, m) for lbl, m, _ in rows]),
                      os.path.join(out, "comparison.png"))
    return md


if __name__ == "__main__":  # python -m ukjax.app.tune OUT RUN_DIR... (the README's comparison)
    if len(sys.argv) < 3:
        sys.exit("usage: python -m ukjax.app.tune OUT_DIR TUNE_RUN_DIR...")
    print(write_comparison(sys.argv[2:], sys.argv[1]), end="")
